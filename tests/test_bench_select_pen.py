"""bench/bench_select_pen.py's verdicts: each rule's pick, regret@1 and the random pick's expected regret, from a
made-up table of candidates (no training, no data)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_select_pen  # noqa: E402

BOUNDS = {"lower": -600.0, "upper": 6000.0}


def candidate_rows(truth: dict[str, dict[int, float]]) -> dict[str, dict[int, dict]]:
    """`train_candidates`' shape: method -> budget -> the run's record row."""
    return {m: {steps: {"final_normalized_score": score, "final_normalized_std": 1.0, "final_episodes": 20,
                        "dir": f"runs/{m}/{steps}"} for steps, score in by_budget.items()}
            for m, by_budget in truth.items()}


def fit(value: float, trend: float = 1.0, own_q: float | None = None, loglik: float = -1.0) -> dict:
    return {"algo": "iql" if own_q is not None else "bc", "fqe_value": value, "fqe_ci": [value - 1, value + 1],
            "td_loss_trend": trend, "within_bounds": BOUNDS["lower"] <= value <= BOUNDS["upper"],
            "own_initial_q": own_q, "action_log_likelihood": loglik}


def test_picks_regrets_and_the_offline_check():
    truth = {"BC": {10: 40.0, 20: 50.0}, "%BC": {10: 45.0, 20: 55.0}, "IQL": {10: 60.0, 20: 70.0}}
    fits = {"BC @ 10": fit(100.0), "BC @ 20": fit(9000.0),  # outside the bounds: never the pick
            "%BC @ 10": fit(800.0, trend=1.5),  # the highest in bounds, but its TD loss still rises
            "%BC @ 20": fit(300.0, loglik=-0.1),
            "IQL @ 10": fit(500.0, own_q=900.0), "IQL @ 20": fit(200.0, own_q=100.0)}
    table = bench_select_pen.dataset_record("d", candidate_rows(truth), fits, [10, 20], BOUNDS)
    picks = table["picks"]
    assert picks["fqe"]["candidate"] == "IQL @ 10" and picks["fqe"]["regret"] == pytest.approx(10.0)
    assert picks["fqe_highest_estimate"]["candidate"] == "BC @ 20"
    assert picks["own_q"]["candidate"] == "IQL @ 10"  # among the IQL candidates only
    assert picks["log_likelihood"]["candidate"] == "%BC @ 20"
    assert picks["defaults_at_largest_budget"]["candidate"] == "IQL @ 20" and picks["oracle"]["regret"] == 0.0
    assert picks["fqe"]["beats_BC_at_20"] and picks["fqe"]["beats_pct_BC_at_20"]
    assert not picks["log_likelihood"]["beats_pct_BC_at_20"]  # a tie is not a win
    scores = [40.0, 50.0, 45.0, 55.0, 60.0, 70.0]
    assert table["random_pick_expected_regret"] == pytest.approx(70.0 - sum(scores) / len(scores))
    assert table["fits_within_bounds"] == 5 and table["fits_settled"] == 5 and table["fits_trusted"] == 4
    assert -1.0 <= table["spearman_fqe_vs_truth"] <= 1.0


def test_no_pick_without_a_finite_estimate():
    assert bench_select_pen.best_of({"a": math.nan, "b": None}) is None
    assert math.isnan(bench_select_pen.regret({"a": 1.0}, None))
