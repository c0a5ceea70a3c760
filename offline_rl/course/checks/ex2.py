"""`offline-rl check 2`: the learner's cql_alpha sweep against the solution's.

1. `u_shape` on made-up return tables, against the solution's answer (exact: it is arithmetic). The tables
   include a U whose left end is below the peak only because of one seed: it is not a U beyond the spread.
2. `train_and_evaluate` on a small seeded budget (alphas 0 and 100, seed 0): it must reproduce the
   solution's run (same data, seed and agent).
3. The learner's full sweep, read from `results/exercise_02/sweep.json` (what running the exercise
   writes, in the folder the check runs from): the same alphas, seeds and budget as the solution's record
   (`bench/results/ex2_sweep.json`), a mean return per alpha that matches the record, and the U-shape, by
   the solution's `u_shape`: both ends lower than the best alpha by more than the seed spread.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from offline_rl.course import REPO_ROOT, CheckResult, call_learner
from offline_rl.utils import read_json

SMALL_ALPHAS = [0.0, 100.0]
SMALL_BUDGET = dict(steps=200, batch_size=64, eval_episodes=2)  # a few seconds per run on one core
SMALL_SEED = 0
LEARNER_SWEEP = Path("results") / "exercise_02" / "sweep.json"  # relative to where the check runs
RECORD = REPO_ROOT / "bench" / "results" / "ex2_sweep.json"  # the solution's full sweep, for the record


def _call(items: list, name: str, fn, *args, **kwargs):
    return call_learner(items, name, "ex2_cql_alpha_sweep.py", fn, *args, **kwargs)


# 5 seeds x 7 alphas, made up so that each asks one question of u_shape.
_ALPHAS = [0.0, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0]
_U = np.array([[100, 200, 300, 280, 150, 60, 30], [120, 210, 320, 250, 140, 50, 35], [90, 190, 280, 300, 160, 70, 40],
               [110, 230, 310, 260, 130, 55, 25], [95, 205, 290, 270, 150, 65, 30.0]])
_ONE_SEED_LEFT = _U.copy()
_ONE_SEED_LEFT[:, 0] = _U[:, 2] - np.array([900, 0, -30, 5, -20.0]) / 4  # the left "gap" is one seed's doing
TABLES = {"a U beyond the spread": _U,
          "a monotone curve": np.tile(np.arange(7, dtype=np.float64) * 10, (5, 1)),
          "a peak at the first alpha": np.array([300, 250, 200, 150, 100, 80, 60.0]) + np.arange(5.0)[:, None],
          "a U whose left end is low in one seed only": _ONE_SEED_LEFT}


def _check_u_shape(items: list, learner: ModuleType, solution: ModuleType) -> None:
    for what, table in TABLES.items():
        got, ok = _call(items, "u_shape", learner.u_shape, _ALPHAS, table)
        if not ok:
            return
        want = solution.u_shape(_ALPHAS, table)
        keys = ("best_alpha", "best_return", "left_gap", "left_spread", "right_gap", "right_spread")
        same = (isinstance(got, dict) and all(k in got for k in want) and bool(got["is_u"]) == want["is_u"]
                and all(np.isclose(float(got[k]), want[k]) for k in keys))
        if not same:
            items.append(("u_shape", False, f"on {what}: got {got}, expected {want}"))
            return
    items.append(("u_shape", True, "finds the best alpha of the seed means, the per-seed gaps to both ends and their "
                                   "spread, and tells a U beyond the spread from a monotone curve, a peak at an end, "
                                   "and a U one seed makes"))


def _check_small_runs(items: list, learner: ModuleType, solution: ModuleType) -> None:
    mine, want = [], []
    for alpha in SMALL_ALPHAS:
        got, ok = _call(items, "train_and_evaluate", learner.train_and_evaluate, alpha, seed=SMALL_SEED,
                        **SMALL_BUDGET)
        if not ok:
            return
        if not (isinstance(got, dict) and {"return", "q_max"} <= set(got)):
            items.append(("train_and_evaluate", False, f"must return {{'return': ..., 'q_max': ...}}, got {got!r}"))
            return
        mine.append(got)
        want.append(solution.train_and_evaluate(alpha, seed=SMALL_SEED, **SMALL_BUDGET))
    q, ref_q = np.array([m["q_max"] for m in mine], float), np.array([w["q_max"] for w in want], float)
    r, ref_r = np.array([m["return"] for m in mine], float), np.array([w["return"] for w in want], float)
    # Same seed, agent and data: only float rounding can differ. Q is a smooth function of the weights (5%);
    # a return counts steps until the pole falls, where rounding can change an episode (25% or 25 steps).
    ok = bool(np.all(np.abs(q - ref_q) <= 0.05 * np.abs(ref_q) + 1e-3)
              and np.all(np.abs(r - ref_r) <= np.maximum(25.0, 0.25 * ref_r)))
    items.append(("train_and_evaluate reproduces the solution", ok,
                  f"alphas {SMALL_ALPHAS}, seed {SMALL_SEED}, {SMALL_BUDGET['steps']} steps: returns "
                  f"{np.round(r, 1).tolist()} vs the solution's {np.round(ref_r, 1).tolist()}, peak q_max "
                  f"{np.round(q, 2).tolist()} vs {np.round(ref_q, 2).tolist()}"))


def _check_full_sweep(items: list, solution: ModuleType) -> None:
    path = Path.cwd() / LEARNER_SWEEP
    if not path.exists():
        items.append(("your full sweep", False,
                      f"no {LEARNER_SWEEP} here: run `offline-rl exercise 2` (the full sweep, {len(solution.ALPHAS)} "
                      f"alphas x {solution.SEEDS} seeds; several minutes on 2 cores) from this folder first"))
        return
    if not RECORD.exists():
        items.append(("your full sweep", False, f"the solution's record {RECORD} is missing from this checkout"))
        return
    try:
        mine, record = read_json(path), read_json(RECORD)
    except ValueError as e:
        items.append(("your full sweep", False, str(e)))
        return
    design = ("alphas", "seeds", "steps", "batch_size", "eval_episodes", "data", "cql")
    differs = [k for k in design if mine.get(k) != record.get(k)]
    if differs:
        items.append(("your full sweep", False,
                      f"{path} was not made with the exercise's full design: {', '.join(differs)} differ from the "
                      f"solution's record ({ {k: record.get(k) for k in differs} }); run it without --quick and "
                      f"without changing ALPHAS, SEEDS, DATA, CQL or FULL"))
        return
    ret, ref = np.asarray(mine["return"], float), np.asarray(record["return"], float)
    m, rm = ret.mean(0), ref.mean(0)
    match = bool(np.all(np.abs(m - rm) <= np.maximum(25.0, 0.25 * rm)))
    items.append(("your sweep matches the solution's record", match,
                  f"mean return per alpha {np.round(m, 1).tolist()} vs the record's {np.round(rm, 1).tolist()} "
                  f"(alphas {record['alphas']}; within 25 steps or 25% each)"))
    shape, want = solution.u_shape(record["alphas"], ret), record["u_shape"]
    items.append(("your sweep's U-shape verdict is the record's", shape["is_u"] == want["is_u"],
                  f"yours: best alpha {shape['best_alpha']:g} (return {shape['best_return']:.1f}); the first alpha is "
                  f"{shape['left_gap']:.1f} +- {shape['left_spread']:.1f} below it and the last "
                  f"{shape['right_gap']:.1f} +- {shape['right_spread']:.1f} (per-seed gaps, mean +- std; a U needs "
                  f"each gap above its spread): {'a U' if shape['is_u'] else 'no U'}; the record: "
                  f"{'a U' if want['is_u'] else 'no U'} (best alpha {want['best_alpha']:g}, left gap "
                  f"{want['left_gap']:.1f} +- {want['left_spread']:.1f}). A measured verdict, true or false, is the "
                  f"answer: the check asks that yours is the same one"))


def check(learner: ModuleType, solution: ModuleType) -> CheckResult:
    items: list[tuple[str, bool, str]] = []
    _check_u_shape(items, learner, solution)
    if not all(ok for _, ok, _ in items):
        return CheckResult(items)
    _check_small_runs(items, learner, solution)
    if not all(ok for _, ok, _ in items):
        return CheckResult(items)
    _check_full_sweep(items, solution)
    return CheckResult(items)
