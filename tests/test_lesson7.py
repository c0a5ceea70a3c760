"""Lesson 7 (choosing without the environment): the scoring of the estimators on hand-made candidates, the
policies lesson 6 keeps, and the quick lesson end to end."""

import dataclasses
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from offline_rl.course import choosing as ch
from offline_rl.course import which_method as wm

REPO = Path(__file__).resolve().parents[1]


def row(method, step, truth, largest=False, **est):
    base = {"method": method, "dataset": "default", "seed": 0, "step": step, "true_return": truth, "path": "",
            "largest": largest, "fqe": 0.0, "fqe_possible": True, "wis_soft": 0.0, "wis_greedy": 0.0,
            "own_q": math.nan, "heldout_td": math.nan, "agreement": 0.0, "wis_greedy_alive": 0, "n_episodes": 10}
    return {**base, **est}


def hand_log():
    """BC (true 300) and %BC (200) at their largest budget; IQL at two budgets (100, then 500 at the largest)."""
    return [row("bc", 1000, 300.0, True, fqe=50.0, agreement=0.9),
            row("filtered_bc", 1000, 200.0, True, fqe=40.0, agreement=0.8),
            row("iql", 500, 100.0, False, fqe=99.0, fqe_possible=False, own_q=10.0, heldout_td=5.0, agreement=0.1),
            row("iql", 1000, 500.0, True, fqe=60.0, own_q=1.0, heldout_td=1.0, agreement=0.2)]


def test_log_metrics_picks_regret_and_baselines():
    rows = hand_log()
    fqe = ch.log_metrics(rows, "fqe")
    # the impossible estimate (99, outside the bounds) is never picked: IQL@1000 (60) is
    assert fqe["pick"] == "iql@1000" and fqe["regret"] == 0.0 and fqe["beats_bc"] == 1.0
    assert fqe["n_scored"] == 3 and fqe["spearman"] == pytest.approx(1.0)  # 50, 40, 60 against 300, 200, 500
    own = ch.log_metrics(rows, "own_q")  # value-based candidates only: IQL@500 claims more and is worse
    assert own["pick"] == "iql@500" and own["regret"] == 400.0 and own["n_scored"] == 2
    assert own["spearman"] == pytest.approx(-1.0) and own["beats_bc"] == 0.0 and own["beats_filtered_bc"] == 0.0
    td = ch.log_metrics(rows, "heldout_td")  # lower is better
    assert td["pick"] == "iql@1000" and td["spearman"] == pytest.approx(1.0)
    agree = ch.log_metrics(rows, "agreement")
    assert agree["pick"] == "bc@1000" and agree["regret"] == 200.0 and agree["regret_pct"] == pytest.approx(40.0)
    assert ch.log_metrics(rows, "largest_budget")["pick"] == "iql@1000"
    assert ch.log_metrics(rows, "oracle")["regret"] == 0.0
    rnd = ch.log_metrics(rows, "random")  # the mean of 200, 300, 400, 0
    assert rnd["regret"] == pytest.approx(225.0) and rnd["beats_bc"] == pytest.approx(0.25)


def test_budget_choice_compares_fqe_budget_with_the_largest():
    rows = hand_log()
    rows[2]["fqe_possible"] = True  # now FQE prefers IQL@500 (99), a worse budget than the largest
    iql = next(b for b in ch.budget_choices(rows) if b["method"] == "iql")
    assert iql["fqe_step"] == 500 and iql["largest_step"] == 1000 and iql["gain"] == -400.0


def test_summarize_and_table_over_seeds():
    logs = [{"dataset": "default", "seed": s, "rows": hand_log()} for s in (0, 1)]
    s = ch.summarize(logs)["default"]
    assert s["pickers"]["fqe"]["regret_pct_mean"] == 0.0 and s["budget_gain_per_seed"] == [0.0, 0.0]
    assert s["value_based_spearman"]["own_q"] == [pytest.approx(-1.0)] * 2
    headers, rows = ch.summary_rows(ch.summarize(logs))
    assert len(rows) == len(ch.PICKERS) and rows[1][1] == "FQE" and rows[1][5] == "2/2"


def test_discounted_value_of_cartpole_returns():
    # every step pays 1: an episode of return R is worth sum_{t < R} gamma^t
    assert ch.discounted_value([1.0, 2.0], gamma=0.5) == pytest.approx((1.0 + 1.5) / 2)
    assert ch.discounted_value([500.0]) == pytest.approx(sum(0.99 ** t for t in range(500)))


def test_dt_metrics_rank_error_and_joined_pick():
    rows = hand_log()
    dt_rows = [row("dt", 125, 600.0, False, fqe=70.0, agreement=0.5, wis_greedy=3.0),
               row("dt", 250, 400.0, True, fqe=65.0, agreement=0.5, wis_greedy=1.0, wis_greedy_alive=1)]
    truths = {ch.truth_key(r["method"], "default", 0, r["step"]): r["fqe"] - 2.0 for r in rows}  # off by 2
    truths.update({ch.truth_key("dt", "default", 0, 125): 80.0, ch.truth_key("dt", "default", 0, 250): 60.0})
    m = ch.dt_log_metrics(dt_rows, rows, truths)
    assert m["spearman_fqe"] == pytest.approx(1.0) and m["spearman_wis_greedy"] == pytest.approx(1.0)
    assert m["fqe_error_dt"] == pytest.approx((10.0 + 5.0) / 2) and m["fqe_error_others"] == pytest.approx(2.0)
    assert m["fqe_bias_dt"] == pytest.approx((-10.0 + 5.0) / 2) and m["fqe_bias_others"] == pytest.approx(2.0)
    # without the DT FQE picks IQL@1000 (the best of the 4); with it, DT@125 (70), now the best of the 6
    assert (m["pick_without"], m["regret_pct_without"]) == ("iql@1000", 0.0)
    assert (m["pick_with"], m["regret_pct_with"], m["best_with"], m["dt_is_best"]) == ("dt@125", 0.0, 600.0, True)
    assert m["wis_greedy_alive_share"] == pytest.approx(0.05) and m["n_others"] == 4
    logs = [{"dataset": "default", "seed": s, "rows": rows} for s in (0, 1)]
    dt_logs = [{"dataset": "default", "seed": s, "rows": dt_rows} for s in (0, 1)]
    dt = ch.dt_summarize(dt_logs, logs, truths)
    assert dt["fqe_error_dt"] == [pytest.approx(7.5)] * 2 and len(dt["per_log"]) == 2
    verdicts = {name: v.outcome for name, v, _ in ch.dt_claims(dt)}
    assert verdicts["dt_fqe_ranks_its_budgets"] == "holds"  # 1.0 in both logs
    assert verdicts["dt_fqe_further_off_than_on_the_others"] == "holds"  # 7.5 against 2 in both
    assert verdicts["dt_joining_raises_fqe_regret"] == "fails"  # 0 against 0: it cannot be 5 points higher
    assert verdicts["dt_wis_argmax_keeps_almost_no_episode"] == "not resolved"  # 5% exactly, no spread
    headers, table = ch.dt_rows_table(dt)
    assert len(table) == 2 and len(table[0]) == len(headers)


def test_td_trend_says_when_the_loss_still_rises():
    assert ch.td_trend([(i, 1.0) for i in range(8)]) == pytest.approx(1.0)
    assert ch.td_trend([(i, float(i)) for i in range(1, 9)]) > 1.0


def test_kept_policy_acts_as_the_trained_agent(tmp_path):
    out = wm.run_job("cql", "default", 0, budgets=[5, 10], eval_episodes=1, quick=True, batch_size=32,
                     cache_dir=str(tmp_path), keep_policies=True)
    for step in (5, 10):
        assert wm.policy_path(tmp_path, "cql", "default", 0, step).is_file()
    again = wm.run_job("cql", "default", 0, budgets=[5, 10], eval_episodes=1, quick=True, batch_size=32,
                       cache_dir=str(tmp_path), keep_policies=True)
    assert again.get("reused") and again["final_return"] == out["final_return"]
    agent = wm.load_policy(wm.policy_path(tmp_path, "cql", "default", 0, 10), "cql", "default", 0, quick=True,
                           batch_size=32)
    obs = wm.make_dataset("default", 0).observations[:50]
    fresh = wm.build_agent("cql", "default", 0, quick=True, batch_size=32)
    assert not torch.equal(agent.q_values(obs), fresh.q_values(obs))  # the saved networks, not a new init
    # FQE alone of the run's candidates, per setting (bench/bench_fqe_gamma.py's job)
    cands = [dataclasses.asdict(c) for c in ch.candidates_of([out], tmp_path)]
    fits = ch.fqe_of_log("default", 0, cands, {"short": {"steps": 20}, "longer horizon": {"steps": 20, "gamma": 0.998}})
    assert set(fits["fits"]) == {"short", "longer horizon"}
    assert all(len(f["values"]) == len(cands) == 2 and len(f["possible"]) == 2 for f in fits["fits"].values())
    # removing a kept policy makes the run train again
    wm.policy_path(tmp_path, "cql", "default", 0, 5).unlink()
    assert not wm.run_job("cql", "default", 0, budgets=[5, 10], eval_episodes=1, quick=True, batch_size=32,
                          cache_dir=str(tmp_path), keep_policies=True).get("reused")
    with pytest.raises(ValueError, match="cache_dir"):
        wm.run_job("cql", "default", 0, budgets=[5], eval_episodes=1, keep_policies=True)


def test_lesson7_quick_end_to_end(tmp_path):
    out = tmp_path / "l7"
    p = subprocess.run([sys.executable, "lessons/07_choosing_without_env.py", "--quick", "--out", str(out),
                        "--workers", "1"], cwd=REPO, capture_output=True, text=True, timeout=600,
                       env={**os.environ, "MPLBACKEND": "Agg", "OFFLINE_RL_THREADS": "1"})
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["quick"] is True and (out / "fqe_vs_truth.png").is_file() and (out / "rank_correlation.png").is_file()
    logs = s["numbers"]["logs"]
    assert {x["dataset"] for x in logs} == set(wm.DATASETS)
    rows = [r for x in logs for r in x["rows"]]
    assert len(rows) == 3 * len(ch.CANDIDATE_METHODS) * len(wm.QUICK.steps)
    assert all(np.isfinite(r["fqe"]) and np.isfinite(r["wis_soft"]) for r in rows)
    assert all((r["own_q"] is None) == (r["method"] not in wm.VALUE_BASED) for r in rows)  # NaN is null in JSON
    dt_rows = [r for x in s["numbers"]["dt_logs"] for r in x["rows"]]  # the DT's budgets, along the log
    assert len(dt_rows) == 3 * len(wm.QUICK.dt_steps) and all(r["method"] == "dt" for r in dt_rows)
    assert all(np.isfinite(r["fqe"]) and 0.0 <= r["agreement"] <= 1.0 for r in dt_rows)
    for name in ("fqe_ranks_better_than_own_q", "wis_argmax_target_keeps_almost_no_episode",
                 *(f"fqe_meets_the_goal_on_{d}" for d in wm.DATASETS), "dt_fqe_ranks_its_budgets",
                 "dt_fqe_further_off_than_on_the_others", "dt_joining_raises_fqe_regret",
                 "dt_wis_argmax_keeps_almost_no_episode"):
        assert s["verdicts"][name] in ("holds", "fails", "not resolved")
    # a second run reads the candidate runs back
    p2 = subprocess.run([sys.executable, "lessons/07_choosing_without_env.py", "--quick", "--out", str(out),
                         "--workers", "1", "--runs-from", str(out / "runs")], cwd=REPO, capture_output=True,
                        text=True, timeout=600,
                        env={**os.environ, "MPLBACKEND": "Agg", "OFFLINE_RL_THREADS": "1"})
    assert p2.returncode == 0, p2.stderr[-3000:]
    assert "15 of 15 runs read back" in p2.stdout


def test_exercise2_selection_record_is_what_its_logs_and_claims_say():
    """bench/results/select_ex2.json (when recorded): its summary is `ex2_summarize` of its own logs, and its stored
    verdicts are `ex2_claims` of that summary (what lesson 7 registers from it), so the lesson and the record agree."""
    if not ch.EX2_RECORD.is_file():
        pytest.skip("no bench/results/select_ex2.json (python bench/bench_select_ex2.py writes it)")
    rec = ch.read_ex2_record(ch.EX2_RECORD)
    again = ch.ex2_summarize(rec["logs"])
    for p in ch.EX2_PICKERS:
        for stored, recomputed in zip(rec["summary"]["pickers"][p]["per_seed"], again["pickers"][p]["per_seed"]):
            assert stored["alpha"] == recomputed["alpha"]
            stored_regret = math.nan if stored["regret"] is None else stored["regret"]  # NaN is null in JSON
            assert stored_regret == pytest.approx(recomputed["regret"], nan_ok=True)
    assert {c["name"]: c["verdict"] for c in rec["claims"]} == \
        {name: v.outcome for name, v, _ in ch.ex2_claims(rec["summary"])}
    assert len(rec["summary"]["seeds"]) == len(rec["design"]["seeds"])
    assert all(len(x["rows"]) == len(rec["design"]["alphas"]) for x in rec["logs"])
