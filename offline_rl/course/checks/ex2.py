"""`offline-rl check 2`: the learner's cql_alpha sweep against the solution's.

1. `u_shape` on made-up return tables, against the solution's answer (exact: it is arithmetic). The tables
   include a U whose left end is below the peak only because of one seed: it is not a U beyond the spread.
   A wrong answer is matched against the likely mistakes (the mean over alphas, not seeds; the index for the
   alpha; gaps of the wrong sign; the spread of the end's returns, or with ddof=1, in place of the std of the
   paired gaps; a verdict that ignores the spread or lets an end be the peak), and the message names the one.
2. `train_and_evaluate` on a small seeded budget (alphas 0 and 100, seed 1): it must reproduce the
   solution's run (same data, seed and agent). Where it does not, the likely mistakes are run and named
   (alpha not passed; the CQL settings or DATA left out; the seed left out of the data or the run; the keys
   swapped).
3. The learner's full sweep, read from `results/exercise_02/sweep.json` (what running the exercise
   writes, in the folder the check runs from): the same alphas, seeds and budget as the solution's record
   (`bench/results/ex2_sweep.json`), a mean return per alpha that matches the record, and the U-shape, by
   the solution's `u_shape`: both ends lower than the best alpha by more than the seed spread.
"""

from __future__ import annotations

from pathlib import Path
from types import ModuleType

import numpy as np

from offline_rl.course import CheckResult, call_learner, cartpole
from offline_rl.course.exercise_runs import ex2 as experiment
from offline_rl.utils import read_json

SMALL_ALPHAS = [0.0, 100.0]
SMALL_BUDGET = dict(steps=200, batch_size=64, eval_episodes=2)  # a few seconds per run on one core
SMALL_SEED = 1  # not 0: a seed left out (the default 0) must show
LEARNER_SWEEP = Path("results") / "exercise_02" / "sweep.json"  # relative to where the check runs
RECORD = experiment.RECORD  # the solution's full sweep, bench/results/ex2_sweep.json


def _call(items: list, name: str, fn, *args, **kwargs):
    return call_learner(items, name, "ex2_cql_alpha_sweep.py", fn, *args, **kwargs)


# 5 seeds x 7 alphas, made up so that each asks one question of u_shape.
_ALPHAS = list(experiment.ALPHAS)  # 0 ... 100, 7 alphas
_U = np.array([[100, 200, 300, 280, 150, 60, 30], [120, 210, 320, 250, 140, 50, 35], [90, 190, 280, 300, 160, 70, 40],
               [110, 230, 310, 260, 130, 55, 25], [95, 205, 290, 270, 150, 65, 30.0]])
_ONE_SEED_LEFT = _U.copy()
_ONE_SEED_LEFT[:, 0] = _U[:, 2] - np.array([900, 0, -30, 5, -20.0]) / 4  # the left "gap" is one seed's doing
TABLES = {"a U beyond the spread": _U,
          "a monotone curve": np.tile(np.arange(7, dtype=np.float64) * 10, (5, 1)),
          "a peak at the first alpha": np.array([300, 250, 200, 150, 100, 80, 60.0]) + np.arange(5.0)[:, None],
          "a U whose left end is low in one seed only": _ONE_SEED_LEFT}


KEYS = ("best_alpha", "best_return", "left_gap", "left_spread", "right_gap", "right_spread")


def _u_shape_mistakes(alphas, table: np.ndarray, want: dict) -> list[tuple[str, float, str]]:
    """(key, the value that mistake gives, what the mistake is), for the first key where the answer differs."""
    i = int(np.argmax(table.mean(0)))
    left, right = table[:, i] - table[:, 0], table[:, i] - table[:, -1]
    j = int(np.argmax(table.mean(1)))  # an index over seeds, where the mean over alphas was taken
    return [
        ("best_alpha", float(i), "it is the index of the best alpha, not the alpha itself (alphas[i])"),
        ("best_alpha", float(alphas[min(j, len(alphas) - 1)]),
         "the mean was taken over the alphas (axis 1): returns is (seeds, alphas), the seed mean is axis 0"),
        ("left_gap", -float(left.mean()), "the gap has the wrong sign: return(best) - return(end), positive when "
                                          "the end is lower"),
        ("left_spread", float(table[:, 0].std()), "it is the spread of the end's returns: use the std of the "
                                                  "per-seed gaps return[:, best] - return[:, end]"),
        ("left_spread", float(left.std(ddof=1)), "the std with ddof=1: use numpy's default std (ddof=0)"),
        ("left_spread", float(np.sqrt(table[:, i].var() + table[:, 0].var())),
         "the spreads of the two alphas added as if independent: the gaps are paired (the same seed's data on both "
         "sides), so take the std of the per-seed gaps"),
        ("right_spread", float(right.std(ddof=1)), "the std with ddof=1: use numpy's default std (ddof=0)"),
    ]


def _is_u_difference(alphas, want: dict) -> str:
    """Why the verdict is want["is_u"], in the table's own numbers."""
    ends = {"left": want["left_gap"] > want["left_spread"], "right": want["right_gap"] > want["right_spread"]}
    if want["is_u"]:
        return (f"the best alpha {want['best_alpha']:g} lies inside the sweep and both ends are below it by more than "
                f"their spread (left {want['left_gap']:.1f} > {want['left_spread']:.1f}, right {want['right_gap']:.1f}"
                f" > {want['right_spread']:.1f}): a U")
    if want["best_alpha"] in (alphas[0], alphas[-1]):
        return f"the best alpha {want['best_alpha']:g} is an end of the sweep: a U's peak lies inside it"
    side = next(s for s, beyond in ends.items() if not beyond)
    return (f"the {side} end's gap {want[side + '_gap']:.1f} is not above its spread {want[side + '_spread']:.1f}: "
            "each end's gap must exceed its spread")


def _u_shape_difference(alphas, table: np.ndarray, got, want: dict) -> str | None:
    """Why the learner's u_shape answer differs from the solution's, or None when it does not."""
    if not isinstance(got, dict):
        return f"u_shape returned {type(got).__name__}; return a dict with the keys {', '.join(KEYS)} and is_u"
    missing = [k for k in (*KEYS, "is_u") if k not in got]
    if missing:
        return f"the answer lacks the key(s) {', '.join(missing)}"
    try:
        wrong = next((k for k in KEYS if not np.isclose(float(got[k]), want[k])), None)
    except (TypeError, ValueError) as e:
        return f"a value is not a number ({e}): return plain floats"
    if wrong is None and bool(got["is_u"]) == want["is_u"]:
        return None
    if wrong is None:
        return f"is_u is {bool(got['is_u'])}, expected {want['is_u']}: {_is_u_difference(alphas, want)}"
    why = next((msg for k, value, msg in _u_shape_mistakes(alphas, table, want)
                if k == wrong and np.isclose(float(got[k]), value)), None)
    return f"{wrong} is {got[wrong]}, expected {want[wrong]}" + (f": {why}" if why else "")


def _check_u_shape(items: list, learner: ModuleType, solution: ModuleType) -> None:
    for what, table in TABLES.items():
        got, ok = _call(items, "u_shape", learner.u_shape, _ALPHAS, table)
        if not ok:
            return
        want = solution.u_shape(_ALPHAS, table)
        why = _u_shape_difference(_ALPHAS, table, got, want)
        if why:
            items.append(("u_shape", False, f"on {what} (a made-up (5 seeds, 7 alphas) table, alphas {_ALPHAS}): "
                                            f"{why}"))
            return
    items.append(("u_shape", True, "finds the best alpha of the seed means, the per-seed gaps to both ends and their "
                                   "spread, and tells a U beyond the spread from a monotone curve, a peak at an end, "
                                   "and a U one seed makes"))


def _run_like_the_solution(alpha: float, seed: int, steps: int, batch_size: int, eval_episodes: int,
                           data_seed: int | None = None, run_seed: int | None = None, data: dict | None = None,
                           cql: dict | None = None, with_alpha: bool = True) -> dict[str, float]:
    """The solution's run with one thing changed: a likely mistake, to name it where the learner's run matches it."""
    ds = cartpole.dataset(seed=seed if data_seed is None else data_seed, **(experiment.DATA if data is None else data))
    r = cartpole.run("cql", ds, steps, seed=seed if run_seed is None else run_seed, batch_size=batch_size,
                     eval_episodes=eval_episodes, **({"cql_alpha": alpha} if with_alpha else {}),
                     **(experiment.CQL if cql is None else cql))
    return {"return": r.final_return, "q_max": r.peak("q_max")}


# Each likely mistake of train_and_evaluate, as the changes to the solution's run that make it.
RUN_MISTAKES = {
    "cql_alpha=alpha is not passed to cartpole.run (the agent's default alpha for every alpha)": dict(
        with_alpha=False),
    "the CQL settings (**CQL: target_tau 0.1) are not passed: CQL's default rate 0.005 is too slow for this "
    "budget": dict(cql={}),
    "the data is not DATA (**DATA: the weak behaviour, 10% random actions)": dict(data={}),
    "the seed is not passed to cartpole.dataset: every seed would train on seed 0's data": dict(data_seed=0),
    "the seed is not passed to cartpole.run: every seed would start from seed 0's network": dict(run_seed=0),
}


def _matches(mine: list[dict], want: list[dict]) -> bool:
    q, ref_q = np.array([m["q_max"] for m in mine], float), np.array([w["q_max"] for w in want], float)
    r, ref_r = np.array([m["return"] for m in mine], float), np.array([w["return"] for w in want], float)
    # Same seed, agent and data: only float rounding can differ. Q is a smooth function of the weights (5%);
    # a return counts steps until the pole falls, where rounding can change an episode (25% or 25 steps).
    return bool(np.all(np.abs(q - ref_q) <= 0.05 * np.abs(ref_q) + 1e-3)
                and np.all(np.abs(r - ref_r) <= np.maximum(25.0, 0.25 * ref_r)))


def _which_mistake(mine: list[dict], want: list[dict]) -> str | None:
    """The first likely mistake whose run the learner's reproduces (each costs one small run per alpha)."""
    if _matches([{"return": m["q_max"], "q_max": m["return"]} for m in mine], want):
        return "the values of 'return' and 'q_max' are swapped"
    for what, change in RUN_MISTAKES.items():
        if _matches(mine, [_run_like_the_solution(a, SMALL_SEED, **SMALL_BUDGET, **change) for a in SMALL_ALPHAS]):
            return what
    return None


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
    ok = _matches(mine, want)
    why = None if ok else _which_mistake(mine, want)
    items.append(("train_and_evaluate reproduces the solution", ok,
                  f"alphas {SMALL_ALPHAS}, seed {SMALL_SEED}, {SMALL_BUDGET['steps']} steps: returns "
                  f"{np.round(r, 1).tolist()} vs the solution's {np.round(ref_r, 1).tolist()}, peak q_max "
                  f"{np.round(q, 2).tolist()} vs {np.round(ref_q, 2).tolist()}" + (f": {why}" if why else "")))


def _check_full_sweep(items: list, solution: ModuleType) -> None:
    path = Path.cwd() / LEARNER_SWEEP
    if not path.exists():
        items.append(("your full sweep", False,
                      f"no {LEARNER_SWEEP} here: run `offline-rl exercise 2` (the full sweep, {len(experiment.ALPHAS)} "
                      f"alphas x {experiment.SEEDS} seeds; several minutes on 2 cores) from this folder first"))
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
