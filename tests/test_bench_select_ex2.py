"""bench/bench_select_ex2.py and lesson 7's scoring of exercise 2's alphas: the picks, regrets and verdicts on
hand-made candidates, the runs against the solution's own run, and the --quick pipeline end to end."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from offline_rl.course import cartpole
from offline_rl.course import choosing as ch
from offline_rl.course.claims import FAILS, HOLDS, NOT_RESOLVED
from offline_rl.course.exercise_runs import ex2
from offline_rl.utils import read_json, write_json

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))
import bench_select_ex2  # noqa: E402


def cand(alpha, truth, q_max=50.0, **est):
    base = {"method": "cql", "alpha": alpha, "seed": 0, "true_return": truth, "q_max": q_max, "path": "",
            "fqe": 0.0, "fqe_possible": True, "wis_soft": 0.0, "wis_greedy": 0.0, "dr_greedy": 0.0, "own_q": 0.0,
            "heldout_td": 0.0, "agreement": 0.0, "wis_greedy_alive": 0, "n_episodes": 10}
    return {**base, **est}


def hand_log(seed=0, bc=100.0, filtered_bc=250.0):
    """Four alphas (true 200, 400, 300, 50); FQE's highest estimate (99) is outside the bounds, so it picks alpha 1
    (60, true 400); own Q ranks them backwards; q_max leaves the bound until alpha 1."""
    rows = [cand(0.0, 200.0, q_max=3000.0, fqe=99.0, fqe_possible=False, own_q=900.0, heldout_td=9.0, agreement=0.1),
            cand(1.0, 400.0, q_max=150.0, fqe=60.0, own_q=300.0, heldout_td=1.0, agreement=0.2),
            cand(3.0, 300.0, q_max=90.0, fqe=50.0, own_q=60.0, heldout_td=2.0, agreement=0.5),
            cand(10.0, 50.0, q_max=40.0, fqe=10.0, own_q=40.0, heldout_td=3.0, agreement=0.9)]
    return {"seed": seed, "rows": rows, "baselines": {"bc": bc, "filtered_bc": filtered_bc}}


def test_pick_outcome_regret_beats_and_the_random_pick():
    truth = np.array([200.0, 400.0, 300.0, 50.0])
    out = ch.pick_outcome(truth, 2, {"bc": 100.0, "filtered_bc": 350.0})
    assert out["pick_return"] == 300.0 and out["regret"] == 100.0 and out["regret_pct"] == pytest.approx(25.0)
    assert out["beats_bc"] == 1.0 and out["beats_filtered_bc"] == 0.0
    rnd = ch.pick_outcome(truth, None, {"bc": 100.0})  # the expected values over the four
    assert rnd["regret"] == pytest.approx((200 + 0 + 100 + 350) / 4) and rnd["beats_bc"] == pytest.approx(0.75)


def test_each_rule_picks_its_alpha():
    rows = hand_log()["rows"]
    assert ch.ex2_pick(rows, "oracle") == 1
    assert ch.ex2_pick(rows, "fqe") == 1  # the impossible estimate (alpha 0) is never picked
    assert ch.ex2_pick(rows, "own_q") == 0
    assert ch.ex2_pick(rows, "heldout_td") == 1  # lower is better
    assert ch.ex2_pick(rows, "agreement") == 3
    assert ch.ex2_pick(rows, "q_within_bound") == 2  # the smallest alpha with peak q_max <= 100
    assert rows[ch.ex2_pick(rows, "default_alpha")]["alpha"] == ch.EX2_DEFAULT_ALPHA
    assert ch.ex2_pick(rows, "random") is None
    none_within = [dict(r, q_max=500.0) for r in rows]  # none within the bound: the largest alpha, as ex2's rule
    assert ch.ex2_pick(none_within, "q_within_bound") == 3
    assert ch.ex2_pick([dict(r, alpha=r["alpha"] + 0.5) for r in rows], "default_alpha") is None


def test_log_metrics_rank_correlation_and_regret():
    log = hand_log()
    fqe = ch.ex2_log_metrics(log, "fqe")  # 60, 50, 10 against 400, 300, 50: the same order
    assert fqe["spearman"] == pytest.approx(1.0) and fqe["n_scored"] == 3 and fqe["alpha"] == 1.0
    assert fqe["regret"] == 0.0 and fqe["beats_bc"] == 1.0 and fqe["beats_filtered_bc"] == 1.0
    own = ch.ex2_log_metrics(log, "own_q")
    assert own["spearman"] == pytest.approx(ch.spearman([900, 300, 60, 40], [200, 400, 300, 50]))
    assert own["regret"] == 200.0 and own["regret_pct"] == pytest.approx(50.0)
    assert math.isnan(ch.ex2_log_metrics(log, "oracle")["spearman"])
    nothing = {**log, "rows": [dict(r, fqe_possible=False) for r in log["rows"]]}
    assert ch.ex2_log_metrics(nothing, "fqe")["alpha"] is None
    assert math.isnan(ch.ex2_log_metrics(nothing, "fqe")["regret"])


def test_summary_claims_and_table():
    logs = [hand_log(seed=s, bc=100.0 + s) for s in range(3)]
    summary = ch.ex2_summarize(logs)
    assert summary["seeds"] == [0, 1, 2] and summary["baselines"]["bc"] == [100.0, 101.0, 102.0]
    assert summary["pickers"]["fqe"]["regret_mean"] == 0.0 and summary["pickers"]["fqe"]["spearman_std"] == 0.0
    verdicts = {name: v for name, v, _ in ch.ex2_claims(summary)}
    assert verdicts["ex2_fqe_pick_beats_bc"].outcome == HOLDS  # 400 against about 100 in every seed
    assert verdicts["ex2_fqe_pick_beats_filtered_bc"].outcome == HOLDS
    assert verdicts["ex2_fqe_regret_below_random"].outcome == HOLDS  # 0 against 162.5 in every seed
    assert verdicts["ex2_fqe_meets_the_goal"].outcome == HOLDS
    assert verdicts["ex2_fqe_ranks_better_than_own_q"].outcome == HOLDS
    # the other way round: FQE picks alpha 10 (true 50) in every seed
    bad = [{**x, "rows": [dict(r, fqe=-r["fqe"], fqe_possible=True) for r in x["rows"]]} for x in logs]
    verdicts = {name: v for name, v, _ in ch.ex2_claims(ch.ex2_summarize(bad))}
    assert verdicts["ex2_fqe_pick_beats_bc"].outcome == FAILS
    assert verdicts["ex2_fqe_regret_below_random"].outcome == FAILS  # 350 against 162.5
    assert verdicts["ex2_fqe_meets_the_goal"].outcome == FAILS
    # a lead in two seeds of three, with a spread wider than the effect: not resolved, with its gap
    mixed = [hand_log(seed=0, bc=100.0), hand_log(seed=1, bc=100.0), hand_log(seed=2, bc=900.0)]
    v = dict((n, v) for n, v, _ in ch.ex2_claims(ch.ex2_summarize(mixed)))["ex2_fqe_pick_beats_bc"]
    assert v.outcome == NOT_RESOLVED and v.detectable_gap > 0
    headers, rows = ch.ex2_rows(summary)
    assert len(rows) == len(ch.EX2_PICKERS) and all(len(r) == len(headers) for r in rows)
    assert rows[1][0] == "FQE" and rows[1][2] == "1, 1, 1" and rows[1][5] == "3/3"


def test_table_and_claims_read_a_summary_back_from_json(tmp_path):
    """As lesson 7 reads the record: NaN (the oracle's Spearman, a rule that picked nothing) is null in JSON."""
    logs = [hand_log(seed=s, bc=100.0 + s) for s in range(3)]
    logs[0]["rows"] = [dict(r, fqe_possible=False) for r in logs[0]["rows"]]  # FQE picks nothing in seed 0
    summary = ch.ex2_summarize(logs)
    write_json(tmp_path / "s.json", summary)
    back = read_json(tmp_path / "s.json")
    assert back["pickers"]["oracle"]["spearman_mean"] is None
    assert ch.ex2_rows(back) == ch.ex2_rows(summary)
    assert [(n, v) for n, v, _ in ch.ex2_claims(back)] == [(n, v) for n, v, _ in ch.ex2_claims(summary)]


def test_compare_with_sweep_finds_the_recorded_cells():
    sweep = {"seeds": [0, 1], "alphas": [0.0, 1.0], "return": [[10.0, 20.0], [30.0, 40.0]], "bc_return": [5.0, 6.0],
             **ex2.FULL}
    runs = [{"method": "cql", "alpha": 1.0, "seed": 1, "true_return": 40.0},
            {"method": "cql", "alpha": 0.0, "seed": 0, "true_return": 12.5},
            {"method": "bc", "alpha": None, "seed": 0, "true_return": 5.0},
            {"method": "filtered_bc", "alpha": None, "seed": 0, "true_return": 7.0},  # not in the sweep's record
            {"method": "cql", "alpha": 3.0, "seed": 0, "true_return": 1.0}]  # neither
    out = bench_select_ex2.compare_with_sweep(runs, sweep)
    assert out["compared_runs"] == 3 and out["max_abs_difference"] == 2.5 and not out["same_returns"]
    assert bench_select_ex2.compare_with_sweep(runs, {**sweep, "steps": 1})["compared_runs"] == 0


def test_train_job_is_the_solutions_run_and_keeps_its_networks(tmp_path):
    budget = dict(steps=30, batch_size=32, eval_episodes=2)
    out = ch.ex2_train_job("cql", 0, str(tmp_path), alpha=3.0, **budget)
    solution = cartpole.call_file_function(str(REPO / "solutions" / "ex2_cql_alpha_sweep.py"), "train_and_evaluate",
                                           alpha=3.0, seed=0, **budget)
    assert out["true_return"] == pytest.approx(solution["return"]) and out["q_max"] == pytest.approx(solution["q_max"])
    agent = ch.ex2_load_cql(out["path"], 3.0, 0, budget["batch_size"])
    ds = cartpole.dataset(seed=0, **ex2.DATA)
    again = cartpole.run("cql", ds, budget["steps"], seed=0, batch_size=budget["batch_size"],
                         eval_episodes=budget["eval_episodes"], keep_agent=True, cql_alpha=3.0, **ex2.CQL)
    obs = ds.observations[:64]
    torch.testing.assert_close(agent.q_values(obs), again.agent.q_values(obs))  # the trained networks, read back
    assert ch.ex2_train_job("cql", 0, str(tmp_path), alpha=3.0, **budget).get("reused")
    bc = ch.ex2_train_job("filtered_bc", 0, str(tmp_path), **budget)
    assert bc["path"] is None and math.isfinite(bc["true_return"])
    with pytest.raises(ValueError, match="cql_alpha"):
        ch.ex2_train_job("cql", 0, str(tmp_path), **budget)
    with pytest.raises(ValueError, match="unknown method"):
        ch.ex2_run_settings("iql", None)


def test_quick_bench_end_to_end(tmp_path, capsys):
    record = tmp_path / "select_ex2.json"
    assert bench_select_ex2.main(["--quick", "--workers", "1", "--runs", str(tmp_path / "runs"),
                                  "--json", str(record)]) == 0
    rec = ch.read_ex2_record(record)
    assert rec["quick"] is True and rec["summary"]["seeds"] == [0]
    rows = rec["logs"][0]["rows"]
    assert [r["alpha"] for r in rows] == sorted(ch.EX2_QUICK["alphas"])
    assert all(math.isfinite(r["fqe"]) and math.isfinite(r["wis_soft"]) and math.isfinite(r["own_q"]) for r in rows)
    assert {c["name"] for c in rec["claims"]} == {name for name, _, _ in ch.ex2_claims(rec["summary"])}
    assert all(c["verdict"] in (HOLDS, FAILS, NOT_RESOLVED) for c in rec["claims"])
    text = record.read_text()
    assert str(tmp_path) not in text and "cpu" in rec and rec["command"].startswith("python bench/bench_select_ex2.py")
    json.loads(text)


@pytest.mark.parametrize("argv", [["--workers", "0"], ["--workers", "two"], ["--quik"]])
def test_bad_options_are_one_line_and_exit_2(argv, capsys):
    with pytest.raises(SystemExit) as e:
        bench_select_ex2.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "error" in err


def test_read_ex2_record_refuses_another_file(tmp_path):
    with pytest.raises(FileNotFoundError, match="bench_select_ex2"):
        ch.read_ex2_record(tmp_path / "none.json")
    other = tmp_path / "other.json"
    other.write_text(json.dumps({"datasets": []}))
    with pytest.raises(ValueError, match="exercise 2's selection record"):
        ch.read_ex2_record(other)
