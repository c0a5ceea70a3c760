"""Exercises 1 and 2's imitation baselines (BC and %BC on the same data and budget) and their three-verdict claims
(offline_rl/course/exercise_runs/imitation.py), and the claim line the lessons and the exercises share."""

from __future__ import annotations

import json
import math

from offline_rl.course import cartpole, claims
from offline_rl.course.exercise_runs import ex1, ex2, imitation
from offline_rl.course.which_method import TOP_FRACTION

TINY = dict(steps=30, batch_size=32, eval_episodes=1)


def test_bc_is_the_call_the_exercises_made_and_filtered_bc_clones_the_best_quarter():
    seeds = [0, 1]
    got = imitation.imitation_returns(seeds, TINY["steps"], cartpole.NARROW, TINY["batch_size"],
                                      TINY["eval_episodes"], workers=1)
    assert list(got) == ["BC", "%BC"] and all(len(v) == len(seeds) for v in got.values())
    # exercise 1's BC before %BC was added: the same run, so the same number
    bc = [cartpole.run_job("bc", s, TINY["steps"], data=cartpole.NARROW, batch_size=TINY["batch_size"],
                           eval_episodes=TINY["eval_episodes"], normalize_obs=False).final_return for s in seeds]
    filtered = [cartpole.run_job("bc", s, TINY["steps"], data=cartpole.NARROW, batch_size=TINY["batch_size"],
                                 eval_episodes=TINY["eval_episodes"], normalize_obs=False,
                                 top_fraction=TOP_FRACTION).final_return for s in seeds]
    assert got["BC"] == bc and got["%BC"] == filtered


def test_what_filtered_bc_keeps_is_the_best_quarter_by_return_with_ties():
    kept = imitation.filtered_bc_kept([0], ex2.DATA)[0]
    ds = cartpole.dataset(seed=0, **ex2.DATA)
    returns = ds.episode_returns()
    threshold = float(returns.sort(descending=True).values[math.floor(TOP_FRACTION * ds.n_episodes) - 1])
    assert kept["episodes_kept"] == int((returns >= threshold).sum()) >= math.floor(TOP_FRACTION * ds.n_episodes)
    assert kept["episodes_total"] == ds.n_episodes and kept["return_threshold"] == threshold
    assert kept["kept_return_mean"] >= kept["return_mean"]
    assert "of the episodes by return" in imitation.kept_text([kept])


def test_claims_are_three_valued_with_the_detectable_gap_and_recorded(tmp_path, capsys):
    record = tmp_path / "record.json"
    record.write_text(json.dumps({"verdicts": {"a_beats_b": "holds", "c_beats_d": "holds"}}))
    out = imitation.ExerciseClaims(record, quick=True)
    assert out.beats("a_beats_b", [10.0, 20.0, 30.0], [5.0, 15.0, 25.0], "a vs b").outcome == claims.HOLDS
    # a lead of 1 point against an effect of 25: fails
    assert out.beats("c_beats_d", [11.0, 21.0, 31.0], [10.0, 20.0, 32.0], "c vs d").outcome == claims.FAILS
    # one seed far ahead, one behind: the spread is too wide either way
    v = out.beats("e_beats_f", [500.0, 10.0], [10.0, 20.0], "e vs f")
    assert v.outcome == claims.NOT_RESOLVED and out.detectable_gaps["e_beats_f"] == v.detectable_gap
    printed = capsys.readouterr().out
    assert "[holds] a_beats_b" in printed and "(full run: holds)" in printed
    assert "[DOES NOT HOLD] c_beats_d" in printed and "DIFFERS" in printed
    assert "not in the full-run record" in printed and "could detect only a gap above" in printed
    fields = out.fields()
    assert fields["verdicts"] == {"a_beats_b": "holds", "c_beats_d": "fails", "e_beats_f": "not resolved"}
    assert fields["claims"] == {"a_beats_b": True, "c_beats_d": False, "e_beats_f": False}
    assert fields["differs_from_record"] == ["c_beats_d", "e_beats_f"]
    assert fields["return_effect"] == imitation.RETURN_EFFECT
    assert "1/3 claims hold, 1 fail, 1 not resolved" in out.summary_line()
    full = imitation.ExerciseClaims(record, quick=False)  # a full run is the record: nothing shown beside
    full.beats("a_beats_b", [2.0], [1.0], "a vs b")
    assert "full run" not in capsys.readouterr().out and "differs_from_record" not in full.fields()


def test_claim_line_is_a_lessons_format():
    detail, line = claims.claim_line("x", claims.Verdict(claims.NOT_RESOLVED, detectable_gap=12.5), "d", {"x": "fails"})
    assert detail == "d; not resolved: the test could detect only a gap above 12.5"
    assert line == f"  [NOT RESOLVED] x: {detail} (full run: fails - DIFFERS)"
    assert claims.claim_line("y", claims.Verdict(claims.HOLDS), "d")[1] == "  [holds] y: d"
    assert "cannot test it" in claims.claim_line("z", claims.Verdict(claims.NOT_RESOLVED, math.inf), "d")[0]


def test_exercise_1_claims_the_conservative_run_against_naive_bc_and_filtered_bc(tmp_path, monkeypatch):
    monkeypatch.setattr(ex1, "RECORD", tmp_path / "none.json")
    returns = {"naive": [9.0, 9.5], "conservative": [400.0, 450.0], "BC": [500.0, 480.0], "%BC": [300.0, 500.0]}
    got = ex1.claims_of(returns, quick=False).fields()["verdicts"]
    assert got == {"conservative_beats_naive": "holds", "conservative_beats_bc": "fails",
                   "conservative_beats_filtered_bc": "not resolved"}


def test_exercise_2_claims_the_best_and_the_offline_alpha_against_bc_and_filtered_bc(tmp_path, monkeypatch):
    monkeypatch.setattr(ex2, "RECORD", tmp_path / "none.json")
    pick = {"alpha": 1.0, "returns": [40.0, 45.0]}
    got = ex2.claims_of(3.0, [300.0, 250.0], pick, {"BC": [42.0, 44.0], "%BC": [50.0, 60.0]}, quick=False)
    assert got.fields()["verdicts"] == {"best_alpha_beats_bc": "holds", "best_alpha_beats_filtered_bc": "holds",
                                        "offline_pick_beats_bc": "fails", "offline_pick_beats_filtered_bc": "fails"}
