"""Lesson 5 (the Adroit pen): it picks mixed-v0 when a local folder holds it and falls back as before, and
its helpers (offline_rl.course.pen, offline_rl.recorded_runs, offline_rl.best_episodes) measure what they say.
Tiny data is generated here: nothing needs ../shared."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from offline_rl import best_episodes, recorded_runs
from offline_rl.course import pen
from offline_rl.data import OfflineDataset
from offline_rl.pen_protocol import DT_STEPS, EXPERT_ID, HUMAN_ID, MIXED_ID, SWEEP_BETAS, SWEEP_EXPECTILES, SWITCH_ID
from offline_rl.utils import portable_paths

ROOT = Path(__file__).resolve().parent.parent


def _env(tmp_path):
    env = dict(os.environ, OFFLINE_RL_THREADS="1", MPLBACKEND="Agg", MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"))
    env["MINARI_DATASETS_PATH"] = str(tmp_path / "empty_minari")  # no D4RL/pen/human-v2 here
    (tmp_path / "empty_minari").mkdir(exist_ok=True)
    return env


def _tiny(folder: Path, dataset_id: str, episodes: int = 8, steps: int = 20, seed: int = 0) -> None:
    from offline_rl.collect import make_tiny_pen_dataset

    make_tiny_pen_dataset(dataset_id, folder, episodes=episodes, steps=steps, seed=seed)


@pytest.fixture(scope="module")
def tiny_minari(tmp_path_factory):
    """A Minari folder holding a tiny `dapg/pen/mixed-v0` (8 noise episodes of 20 steps): the id, not the data."""
    folder = tmp_path_factory.mktemp("minari")
    _tiny(folder, MIXED_ID)
    return folder


# ---------------------------------------------------------------------- the lesson end to end
def _fake_runs(protocol: dict, sweep_steps: int, dt_steps: tuple[int, ...]) -> list[dict]:
    """The runs on mixed-v0 of a record in bench/results/pen_datasets.json's format: 3 seeds of IQL, BC and %BC at
    `protocol`, of the DT at each of `dt_steps`, and a sweep at `sweep_steps` (with BC) whose runs at one tau share
    their critic (q_mean_final), as real ones do."""
    def row(method, algo, seed, score, steps, overrides=None, share=None, q_end=None):
        return {"dataset": MIXED_ID, "method": method, "algo": algo, "preset": "tutorial", "overrides": overrides or {},
                "seed": seed, "final_normalized_score": score, "final_return_mean": 96.262799 + score * 29.8,
                "best_eval_normalized": None, "train_seconds": 1.0, "steps": steps, "top_weight_share": share,
                "q_mean_final": q_end}

    rows = [row("IQL", "iql", s, 50.0 + s, protocol["steps"]) for s in (0, 1, 2)]
    rows += [row("BC", "bc", s, 10.0 + s, protocol["steps"]) for s in (0, 1, 2)]
    rows += [row("%BC", "bc", s, 60.0 + s, protocol["steps"], {"top_fraction": 0.25}) for s in (0, 1, 2)]
    rows += [row("DT", "dt", s, 40.0 + 30 * i + 5 * s, n) for i, n in enumerate(dt_steps) for s in (0, 1, 2)]
    rows.append(row("BC", "bc", 0, 5.0, sweep_steps))
    for tau in SWEEP_EXPECTILES:
        for i, beta in enumerate(SWEEP_BETAS):
            rows.append(row("IQL", "iql", 0, 20.0 + 5 * i, sweep_steps, {"beta": beta, "expectile": tau},
                            0.3 + 0.1 * i, q_end=100.0 * tau))
    return rows


def _fake_datasets_record(path: Path, ds: OfflineDataset | None = None, runs: list[dict] | None = None,
                          protocol: dict | None = None) -> dict:
    """bench/results/pen_datasets.json's format: per dataset and method the scores over 3 seeds, made up so that
    every prediction of the lesson holds except 'switch-v0: IQL beats %BC' (there the bands overlap) and, on
    mixed-v0, 'DT beats IQL' (not resolved); the DT also at 3000 steps on mixed-v0 (`other_budgets`), where it beats
    IQL and %BC. With `ds`, mixed-v0's facts are its own and `runs` (`_fake_runs`) the record's runs on it, at
    `protocol`, as `bench_pen_datasets.py --extend` leaves them."""
    from offline_rl.runs import aggregate

    scores = {EXPERT_ID: {"BC": [95, 100, 105], "%BC": [30, 40, 50], "IQL": [96, 101, 106], "DT": [90, 95, 100]},
              MIXED_ID: {"BC": [10, 14, 18], "%BC": [55, 60, 65], "IQL": [38, 42, 46], "DT": [40, 45, 50]},
              SWITCH_ID: {"BC": [55, 58, 61], "%BC": [50, 59, 68], "IQL": [55, 64, 73], "DT": [40, 45, 50]}}
    summary = {d: {m: aggregate([float(x) for x in v]) for m, v in ms.items()} for d, ms in scores.items()}
    data = {d: {"normalized_mean": 48.0, "top_normalized_mean": 110.0} for d in scores}
    if ds is not None:
        data[MIXED_ID] = best_episodes.dataset_facts(ds)
    rec = {"datasets": list(scores), "methods": ["BC", "%BC", "IQL", "DT"], "seeds": [0, 1, 2], "top_fraction": 0.25,
           "data": data, "protocol": protocol or {"steps": 50000, "eval_every": 1000, "eval_episodes": 20,
                                                  "final_episodes": 100},
           "dt_protocol": {"steps": 900, "holdout_fraction": 0.2}, "summary": summary, "command": "a test record",
           "runs": runs or [],
           "other_budgets": {"summary": {MIXED_ID: {"DT at 3000 steps": aggregate([70.0, 75.0, 80.0])}}},
           "extended_by": [{"command": "a test extension", "rows": [f"{MIXED_ID} DT 3000 steps seed {s}"
                                                                     for s in (0, 1, 2)],
                            "versions": {"torch": "another"}}]}
    path.write_text(json.dumps(rec))
    return rec


def _fake_sweep_record(path: Path) -> dict:
    """bench/results/pen_sweep.json's format: 2 betas x 2 taus, 3 seeds; the runs at one tau and seed share their
    critic (q_mean_final), as real ones do; (10, 0.9) beats the tutorial's (3, 0.7) beyond the spread."""
    from offline_rl.runs import aggregate

    values = {(3.0, 0.7): [40, 42, 44], (10.0, 0.7): [38, 43, 48], (3.0, 0.9): [35, 41, 47], (10.0, 0.9): [50, 52, 54]}
    cells, runs = {}, []
    for (beta, tau), v in values.items():
        cells[f"beta={beta:g},expectile={tau:g}"] = {"beta": beta, "expectile": tau, **aggregate([float(x) for x in v]),
                                                     "seeds": [0, 1, 2], "top_weight_share": 0.5}
        runs += [{"overrides": {"beta": beta, "expectile": tau}, "seed": s, "q_mean_final": 100.0 * tau + s}
                 for s in (0, 1, 2)]
    comparisons = {f"{a} beats {b}": cells[a]["mean"] - cells[a]["std"] > cells[b]["mean"] + cells[b]["std"]
                   for a in cells for b in cells if a != b}
    rec = {"dataset": MIXED_ID, "protocol": {"steps": 50000, "eval_every": 0, "final_episodes": 100},
           "cells": cells, "comparisons": comparisons, "runs": runs, "command": "a test sweep"}
    path.write_text(json.dumps(rec))
    return rec


def test_lesson5_picks_mixed_data_and_reads_the_table_from_the_record(tmp_path, tiny_minari):
    """As the full lesson: its own runs at a shorter budget than the record's table, which it reads whole
    (and says so); its runs are set beside the record's runs of the same budget and config (the sweep)."""
    ds = OfflineDataset.from_minari(MIXED_ID, minari_path=tiny_minari)
    steps = 40
    record = tmp_path / "datasets.json"  # the one pen record: the three-dataset table and the runs on mixed-v0
    protocol = {"steps": 120, "eval_every": 40, "eval_episodes": 2, "final_episodes": 4}
    _fake_datasets_record(record, ds, _fake_runs(protocol, sweep_steps=steps, dt_steps=(900, 3000)), protocol)
    out = tmp_path / "out"
    _fake_sweep_record(tmp_path / "sweep.json")
    proc = subprocess.run([sys.executable, "-m", "offline_rl.cli", "lesson", "5", "--quick", "--out", str(out),
                           "--steps", str(steps), "--minari-path", str(tiny_minari), "--datasets-from", str(record),
                           "--sweep-from", str(tmp_path / "sweep.json")],
                          env=_env(tmp_path), cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    s = json.loads((out / "summary.json").read_text())
    n = s["numbers"]
    # what every quick run must say and show (the noise-data fallback itself: test_choose_dataset_...)
    assert "1872.69" in proc.stdout and "these numbers mean nothing" in proc.stdout
    assert "def losses" in proc.stdout and "def expectile_loss" in proc.stdout  # the code it runs is shown
    assert {r["algo"] for r in n["runs_here"]} == {"iql", "bc"} and n["final_normalized_score"] is not None
    for png in ("iql_pen_curves.png", "advantage_weights.png", "pen_scores.png"):
        assert (out / png).stat().st_size > 1000, png
    if "video_error" not in n:
        assert (out / "iql_pen_episode.gif").stat().st_size > 1000
    assert n["dataset"] == MIXED_ID and "mixed-quality" in n["dataset_source"]
    # summary.json names the record as another machine can read it (utils.write_record)
    assert n["record"] == portable_paths(str(record), folder=out) and n["table_protocol"]["steps"] == 120
    # the table is the record's (seeds 0-2 at 120 iterations); the 40-iteration runs here are not in it
    for algo in ("iql", "bc", "pct_bc"):
        assert n["scores"][algo]["seeds"] == [0, 1, 2] and n["scores"][algo]["read_from_record"] == [0, 1, 2]
        assert n["scores"][algo]["steps"] == 120
    assert n["scores"]["pct_bc"]["mean"] == pytest.approx(61.0)  # %BC: BC's rows with top_fraction, not BC's
    # the DT at both of its budgets in the record, each over its own 3 seeds
    assert n["scores"]["dt"]["steps"] == 900 and n["scores"]["dt"]["mean"] == pytest.approx(45.0)
    assert n["scores"]["dt_3000"]["steps"] == 3000 and n["scores"]["dt_3000"]["mean"] == pytest.approx(75.0)
    assert "read from" in proc.stdout and str(record) in proc.stdout and "are not in it" in proc.stdout
    # this lesson's IQL (beta 3, tau 0.7) and BC found their twins in the record (made up: not the same)
    assert n["reproduces_record_iql_s0"] is False and n["reproduces_record_bc_s0"] is False
    # section 5: the three-dataset claims follow the record's numbers, the false one included
    c, v = s["claims"], s["verdicts"]
    assert v["expert-25ep-v0: no method beats BC by 10 points or more (3 seeds)"] == "holds"
    assert v["mixed-v0: %BC beats BC beyond the seed spread"] == "holds"
    assert v["mixed-v0: IQL does not beat %BC by 10 points or more"] == "holds"
    # 64 +- 7.3 against 59 +- 7.3: the spread (14.7) is too wide for either answer
    assert v["switch-v0: IQL beats %BC beyond the seed spread"] == "not resolved"
    assert c["switch-v0: IQL beats %BC beyond the seed spread"] is False
    assert abs(s["detectable_gaps"]["switch-v0: IQL beats %BC beyond the seed spread"] - 2 * 9 * (2 / 3) ** 0.5) < 1e-6
    assert v["switch-v0: DT does not beat %BC by 10 points or more"] == "holds"
    # the DT against its two comparators on mixed-v0, at the record's budget and at 3000 steps: three verdicts
    assert v["mixed-v0: DT beats IQL beyond the seed spread"] == "not resolved"  # 45 +- 4.1 vs 42 +- 3.3
    assert v["mixed-v0: DT at 3000 steps beats IQL beyond the seed spread"] == "holds"
    assert v["mixed-v0: DT at 3000 steps does not beat %BC by 10 points or more"] == "fails"  # 75 +- 4.1 vs 60 +- 4.1
    assert n["best_beyond_spread_mixed-v0"] == "%BC" and n["best_beyond_spread_switch-v0"] is None
    # section 7: the sweep from its record; (10, 0.9) beats the tutorial's cell, so that claim fails
    assert len(n["sweep"]) == 4
    assert v["no (beta, tau) cell beats the tutorial's (3, 0.7) by 10 points or more"] == "fails"
    assert c["beta only moves the actor: the sweep's runs at one tau and seed end with the same q_mean"]
    assert (out / "beta_tau_sweep.png").stat().st_size > 1000
    for k in ("the final evaluation replays exactly with its seed", "batches are drawn without replacement"):
        assert s["claims"][k], s["claim_details"][k]


def test_merge_seeds_joins_only_the_same_protocol():
    def row(algo, seed, steps, score):
        return {"algo": algo, "overrides": {}, "seed": seed, "steps": steps, "final_normalized_score": score}

    here = [row("iql", 0, 100, 1.0)]
    rec = [row("iql", s, 100, 10.0 + s) for s in (0, 1, 2)] + [row("iql", 0, 50, 99.0), row("bc", 1, 100, 5.0)]
    rows, read = recorded_runs.merge_seeds(here, rec, "iql", {}, 100, joins=True)
    assert [r["final_normalized_score"] for r in rows] == [1.0, 11.0, 12.0] and read == [1, 2]
    rows, read = recorded_runs.merge_seeds(here, rec, "iql", {}, 100, joins=False)  # another protocol here: all read
    assert [r["final_normalized_score"] for r in rows] == [10.0, 11.0, 12.0] and read == [0, 1, 2]
    assert recorded_runs.merge_seeds(here, rec, "bc", {}, 100, joins=True) == ([rec[-1]], [1])
    assert recorded_runs.merge_seeds(here, [], "iql", {"beta": 1.0}, 100, joins=True) == ([], [])


# ---------------------------------------------------------------------- which data
def test_choose_dataset_prefers_mixed_then_expert_then_noise(tmp_path, tiny_minari):
    chosen = pen.choose_dataset(None, tiny_minari, quick=False)
    assert chosen[1] == MIXED_ID and chosen[2] == str(tiny_minari)
    only_expert = tmp_path / "expert_only"
    _tiny(only_expert, EXPERT_ID, episodes=2, steps=10)
    assert pen.choose_dataset(None, only_expert, quick=False)[1] == EXPERT_ID  # falls back as before
    assert pen.choose_dataset(EXPERT_ID, only_expert, quick=False)[3] == "given with --dataset"
    empty = tmp_path / "empty"
    empty.mkdir()
    # without building the stand-ins (choose_dataset builds them by default: tests/test_pen_standins.py)
    assert pen.choose_dataset(None, empty, quick=False, build=False) is None  # then exit 2 with NO_DATA_MESSAGE
    for name in (HUMAN_ID, MIXED_ID, EXPERT_ID, "--minari-path", "MINARI_DATASETS_PATH", "--quick"):
        assert name in pen.NO_DATA_MESSAGE, name
    assert "shared" not in pen.NO_DATA_MESSAGE  # users have no ../shared folder
    noise = pen.choose_dataset(None, empty, quick=True, build=False)  # --quick: tiny noise data, 25-step episodes
    assert noise[1] == "tiny/pen/noise-v0" and "generated" in noise[3]
    assert noise[0].n_episodes == 8 and int(noise[0].episode_lengths.max()) == 25


# ---------------------------------------------------------------------- what the helpers measure
def _two_episode_dataset() -> OfflineDataset:
    """Two truncated 3-step episodes with rewards (1, 2, 3) and (10, 10, 10)."""
    import gymnasium as gym

    eps = []
    for rewards in ((1.0, 2.0, 3.0), (10.0, 10.0, 10.0)):
        eps.append({"observations": np.zeros((4, 2)), "actions": np.zeros((3, 1), dtype=np.float32),
                    "rewards": np.array(rewards), "terminations": np.zeros(3, bool),
                    "truncations": np.array([False, False, True])})
    box = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    return OfflineDataset.from_episodes(eps, gym.spaces.Box(-np.inf, np.inf, (2,)), box,
                                        metadata={"ref_min_score": 0.0, "ref_max_score": 100.0})


def test_value_references_by_hand():
    ds = _two_episode_dataset()
    g = 0.5
    refs = pen.value_references(ds, gamma=g)
    mc = [1 + g * 2 + g * g * 3, 2 + g * 3, 3, 10 + g * 10 + g * g * 10, 10 + g * 10, 10]
    assert math.isclose(refs["mc_mean"], np.mean(mc), rel_tol=1e-6)
    # the tail past the time limit: gamma^(T - t) * (mean of the last rewards) / (1 - gamma)
    tail = [g ** k * 2.0 / (1 - g) for k in (3, 2, 1)] + [g ** k * 10.0 / (1 - g) for k in (3, 2, 1)]
    assert math.isclose(refs["bootstrapped_mean"], np.mean(np.add(mc, tail)), rel_tol=1e-6)


def test_top_episodes_and_weight_split():
    ds = _two_episode_dataset()
    ep_top, top, threshold = best_episodes.top_episodes(ds, top_fraction=0.5)
    assert ep_top.tolist() == [False, True] and top.tolist() == [False] * 3 + [True] * 3 and threshold == 30.0
    w = np.array([1.0, 1.0, 2.0, 100.0, 50.0, 46.0])
    s = best_episodes.weight_split(w, top, max_weight=100.0)
    assert math.isclose(s["top_weight_share"], 196.0 / 200.0) and s["top_fraction_of_data"] == 0.5
    assert math.isclose(s["clipped_fraction"], 1 / 6) and s["top_weight_median"] == 50.0
    facts = best_episodes.dataset_facts(ds, top_fraction=0.5)
    assert facts["top_normalized_mean"] == 30.0 and facts["rest_normalized_mean"] == 6.0
    with pytest.raises(ValueError, match="top_fraction"):
        best_episodes.top_episodes(ds, top_fraction=1.0)


def test_advantage_weights_on_data_match_the_agent_loss(tiny_minari):
    """The per-transition weights are the ones the actor loss uses: their mean over a batch is weight_mean."""
    from offline_rl.algos.iql_continuous import make_agent
    from offline_rl.data import DatasetSpec

    ds = OfflineDataset.from_minari(MIXED_ID, minari_path=tiny_minari)
    torch.manual_seed(0)
    agent = make_agent(DatasetSpec.from_dataset(ds), beta=3.0)
    aw = best_episodes.advantage_weights_on_data(agent, ds, chunk=37)  # chunks must not change anything
    full = agent.losses(ds.batch(torch.arange(len(ds))))
    assert aw["weight"].shape == (len(ds),)
    assert math.isclose(float(aw["weight"].mean()), float(full["weight_mean"]), rel_tol=1e-5)
    assert math.isclose(float(aw["advantage"].mean()), float(full["adv_mean"]), rel_tol=1e-4, abs_tol=1e-6)


def test_weights_at_betas_grade_then_switch():
    """Small beta: graded weights (BC-like, nothing clipped); large beta: a 0-or-100 switch on the sign of A."""
    rng = np.random.default_rng(0)
    adv = rng.normal(0.0, 60.0, 4000)  # the spread of the pen's advantages
    top = np.zeros(4000, bool)
    top[:1000] = True
    adv[top] += 10.0  # the best quarter's actions are a little better
    by = pen.weights_at_betas(adv, top, betas=(0.001, 3.0, 10.0))
    assert by[0.001]["clipped_fraction"] == 0.0 and by[0.001]["effective_sample_fraction"] > 0.95
    assert by[3.0]["switch_fraction"] > 0.95 and by[10.0]["switch_fraction"] > by[3.0]["switch_fraction"] - 1e-12
    assert abs(by[3.0]["clipped_fraction"] - np.mean(adv > np.log(100) / 3)) < 1e-9
    assert by[3.0]["top_weight_share"] > 0.25 and by[0.001]["top_weight_share"] < by[3.0]["top_weight_share"]


def test_record_rows_are_selected_by_setting_and_seed():
    rows = [{"algo": "iql", "preset": "tutorial", "overrides": {}, "seed": s, "final_normalized_score": float(s),
             "final_return_mean": 1.0, "best_eval_normalized": None, "train_seconds": 1.0, "steps": 10}
            for s in (2, 0, 1)]
    assert [r["seed"] for r in recorded_runs.select(rows, "iql", steps=10)] == [0, 1, 2]
    assert recorded_runs.select(rows, "iql", {"beta": 1.0}) == []
    assert recorded_runs.select(rows, "iql", steps=5) == []


def test_train_run_is_the_cli_and_reuses_finished_runs(tmp_path, tiny_minari):
    kw = dict(dataset=MIXED_ID, minari_path=str(tiny_minari), steps=20, eval_every=0, eval_episodes=2,
              final_episodes=2, preset="tutorial")
    out = tmp_path / "iql"
    row = recorded_runs.train_run("iql", out=str(out), seed=0, **kw)
    assert row["steps"] == 20 and row["dir"] == str(out) and row["final_normalized_score"] is not None
    summary = json.loads((out / "summary.json").read_text())
    assert summary["run_args"]["preset"] == "tutorial" and summary["config"]["beta"] == 3.0
    mtime = (out / "summary.json").stat().st_mtime_ns
    assert recorded_runs.train_run("iql", out=str(out), seed=0, **kw) == row  # reused, not retrained
    assert (out / "summary.json").stat().st_mtime_ns == mtime
    again = recorded_runs.train_run("iql", out=str(out), seed=0, overrides={"beta": 1.0}, **kw)  # retrained
    assert json.loads((out / "summary.json").read_text())["config"]["beta"] == 1.0
    assert again["overrides"] == {"beta": 1.0}


def test_the_pen_dt_budget_is_the_records_held_out_choice():
    """DT_STEPS (the DT budget lesson 5 trains with --with-dt) is the one bench_pen_datasets chose from the
    held-out losses, and that choice is the rule applied to the record's held-out runs."""
    record = ROOT / "bench" / "results" / "pen_datasets.json"
    if not record.exists():
        pytest.skip("no pen_datasets.json record")
    rec = json.loads(record.read_text())
    sys.path.insert(0, str(ROOT / "bench"))
    from bench_pen_datasets import dt_budget

    assert rec["dt_protocol"]["steps"] == DT_STEPS == dt_budget(rec["dt_holdout_runs"])
    for row in rec["dt_holdout_runs"]:
        curve = row["heldout_curve"]
        low = min(curve["heldout_loss_action"])
        assert row["holdout"]["best_step"] == curve["steps"][curve["heldout_loss_action"].index(low)]


def test_bench_pen_sweep_writes_a_record_the_lesson_reads(tmp_path, tiny_minari):
    """bench/bench_pen_sweep.py end to end on tiny data (2 betas x 1 tau, 2 stacked seeds, 20 steps): a row per
    run, a cell per setting with the per-seed values, and the critic the same whatever beta (it only enters
    the actor's loss): what lesson 5's `beta only moves the actor` claim reads."""
    out, record = tmp_path / "sweep", tmp_path / "pen_sweep.json"
    env = {**_env(tmp_path), "PYTHONPATH": str(ROOT)}
    proc = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_pen_sweep.py"), "--minari-path",
                           str(tiny_minari), "--out", str(out), "--json", str(record), "--betas", "0.5", "3",
                           "--expectiles", "0.7", "--seeds", "0-1", "--steps", "20", "--final-episodes", "2"],
                          env=env, cwd=tmp_path, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-2000:] + proc.stderr[-2000:]
    rec = json.loads(record.read_text())
    assert len(rec["runs"]) == 4 and set(rec["cells"]) == {"beta=0.5,expectile=0.7", "beta=3,expectile=0.7"}
    for cell in rec["cells"].values():
        assert cell["n"] == 2 and len(cell["values"]) == 2 and cell["seeds"] == [0, 1]
        assert cell["mean"] == pytest.approx(float(np.mean(cell["values"])))
    by_seed: dict[int, list[float]] = {}
    for r in rec["runs"]:
        by_seed.setdefault(r["seed"], []).append(r["q_mean_final"])
    assert all(len(v) == 2 and v[0] == pytest.approx(v[1], rel=1e-6, abs=1e-9) for v in by_seed.values())
    # the lesson reads it: the same claim, from the record
    from offline_rl.course import pen_lesson

    class Report:  # what pen_lesson's report_* functions call on a LessonReport
        def __init__(self):
            self.claims, self.numbers = {}, {}

        def claim(self, name, holds, detail=""):
            self.claims[name] = holds

        def add(self, name, value):
            self.numbers[name] = value

    report = Report()
    grid, sweep = pen_lesson.read_sweep(report, str(record), quick=True)
    pen_lesson.report_sweep_claims(report, grid, sweep)
    assert report.claims["beta only moves the actor: the sweep's runs at one tau and seed end with the same q_mean"]
