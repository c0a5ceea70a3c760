"""Lessons 1-3 --quick: each runs as a script, writes its figures and measures its claims (2-3 seeds); whether they
hold is the full-run record's to say (bench/results), not a test's."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

EXPECTED = {
    1: {"naive_q_exceeds_possible_max", "naive_q_exceeds_data_returns", "naive_policy_worse_than_behaviour",
        "target_network_q_exceeds_possible_max_on_narrow_data", "rarely_taken_actions_valued_above_data_actions",
        "greedy_prefers_rarely_taken_actions", "broad_data_keeps_target_network_q_grounded",
        "thin_coverage_inflates_q_with_short_failing_episodes", "thin_coverage_inflates_q_beyond_broad_coverage",
        "missing_target_network_inflates_q_with_full_coverage", "grid_q_error_larger_at_unseen_actions",
        "grid_removing_rare_actions_inflates_q_at_data_actions", "grid_in_sample_max_removes_the_over_estimation",
        "grid_in_sample_max_q_matches_q_star", "grid_removing_rare_actions_misleads_greedy"},
    2: {"alpha0_q_exceeds_possible_max", "cql_q_grounded", "strong_penalty_q_grounded",
        "penalty_moves_greedy_choice_to_data_actions", "misleading_bc_copies_the_bad_action"}
    | {f"{tag}{name}" for tag in ("", "misleading_") for name in (
        "penalty_improves_return", "cql_beats_naive", "cql_beats_bc", "strong_penalty_beats_bc",
        "strong_penalty_costs_return")}
    | {"misleading_cql_beats_filtered_bc", "misleading_strong_penalty_beats_filtered_bc"},
    3: {"v_increases_with_tau", "toy_expectile_moves_to_max", "iql_beats_bc", "iql_beats_naive", "cql_beats_bc",
        "misleading_iql_beats_bc", "misleading_higher_expectile_beats_mean"}
    | {"broad_awr_ties_greedy", "narrow_awr_beats_greedy", "narrow_iql_beats_bc", "misleading_iql_beats_filtered_bc"},
}
FILES = {1: "01_distribution_shift.py", 2: "02_cql.py", 3: "03_iql.py"}


def _assert_summary(out: Path, number: int) -> None:
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lesson"] == number and summary["quick"] is True
    assert set(summary["claims"]) == EXPECTED[number]
    # Every claim has a verdict and the numbers behind it; whether it holds at this budget is the record's to
    # say (a quick run's verdicts are shown beside the full run's), not a test's.
    assert set(summary["verdicts"]) == set(summary["claims"]), summary["claims"]
    assert set(summary["verdicts"].values()) <= {"holds", "fails", "not resolved"}
    assert all(summary["claim_details"][k].strip() for k in summary["claims"])
    assert summary["figures"]
    for fig in summary["figures"]:  # named relative to the summary's folder
        assert (out / fig).stat().st_size > 10_000


@pytest.mark.parametrize("number", [2, 3])
def test_lesson_quick_runs_and_measures_its_claims(number, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "lessons" / FILES[number]), "--quick", "--out", str(out)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    _assert_summary(out, number)


def test_offline_rl_lesson_1_runs_the_same_file_and_measures_its_claims(tmp_path, monkeypatch, capsys):
    """Lesson 1 through `offline-rl lesson` (the same file; one quick run serves all three questions): its claims,
    and that it reads like the notebook (its prose, a look-at line per figure)."""
    from test_terminal import assert_reads_like_the_notebook

    from offline_rl import course
    from offline_rl.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["lesson", "1", "--quick", "--out", str(tmp_path / "l1")]) == 0
    _assert_summary(tmp_path / "l1", 1)
    assert_reads_like_the_notebook(capsys.readouterr().out, course.find_lesson(1), tmp_path / "l1")
