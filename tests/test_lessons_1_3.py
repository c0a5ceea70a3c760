"""Lessons 1-3 --quick: each runs as a script, writes its figures and measures its claims over 3 seeds."""

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent

EXPECTED = {
    1: {"naive_q_exceeds_possible_max", "naive_q_exceeds_data_returns", "naive_policy_worse_than_behaviour"},
    2: {"naive_q_exceeds_possible_max", "cql_q_within_possible_max", "cql_q_within_data_returns",
        "penalty_improves_return", "cql_beats_naive", "cql_beats_behaviour"},
    3: {"v_increases_with_tau", "toy_expectile_moves_to_max", "iql_beats_behaviour", "iql_beats_naive",
        "cql_beats_behaviour"},
}
# Measured and reported, but not required to hold at the --quick budget: a naive greedy policy can rank
# actions well despite inflated Q (one seed of the full lesson 1 does, see the README), and after 300
# steps V differs between expectiles by a few thousandths only.
MEASURED_NOT_REQUIRED = {"naive_policy_worse_than_behaviour", "v_increases_with_tau"}
FILES = {1: "01_distribution_shift.py", 2: "02_cql.py", 3: "03_iql.py"}


@pytest.mark.parametrize("number", [1, 2, 3])
def test_lesson_quick_runs_and_its_claims_hold(number, tmp_path):
    out = tmp_path / "out"
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "lessons" / FILES[number]), "--quick", "--out", str(out)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["lesson"] == number and summary["quick"] is True
    assert set(summary["claims"]) == EXPECTED[number]
    failing = {k for k, v in summary["claims"].items() if not v and k not in MEASURED_NOT_REQUIRED}
    assert not failing, {k: summary["claim_details"][k] for k in failing}
    assert summary["figures"]
    for fig in summary["figures"]:
        assert Path(fig).stat().st_size > 10_000


def test_offline_rl_lesson_runs_the_same_file(tmp_path, monkeypatch):
    from offline_rl.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["lesson", "1", "--quick", "--out", str(tmp_path / "l1")]) == 0
    assert (tmp_path / "l1" / "summary.json").exists()
