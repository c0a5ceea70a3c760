"""`offline-rl check 2`: the learner's cql_alpha sweep against the solution's.

1. `u_shape` on made-up return tables, against the solution's answer (exact: it is arithmetic).
2. `train_and_evaluate` and `sweep` on a small seeded budget (alphas 0, 1 and 20, one seed): the
   learner's curve must match the solution's curve point by point, and show the behaviour the
   solution shows at this budget: alpha = 0 fails like naive DQN, a conservative alpha balances far
   longer. (Whether the full sweep is U-shaped is for the learner to measure and report; on the
   default data it is not, see the README's results.)
"""

from __future__ import annotations

from types import ModuleType

import numpy as np

from offline_rl.course import CheckResult, call_learner

ALPHAS = [0.0, 1.0, 20.0]
BUDGET = dict(steps=400, batch_size=128, eval_episodes=4)  # a few seconds per run on one core
SEEDS = [0]


def _call(items: list, name: str, fn, *args, **kwargs):
    return call_learner(items, name, "ex2_cql_alpha_sweep.py", fn, *args, **kwargs)


def check(learner: ModuleType, solution: ModuleType) -> CheckResult:
    items: list[tuple[str, bool, str]] = []

    # u_shape: made-up tables with a known answer (3 seeds x 5 alphas).
    alphas = [0.0, 0.1, 1.0, 5.0, 20.0]
    tables = {"an interior peak": np.array([[10, 60, 300, 200, 50], [12, 80, 280, 150, 45], [9, 40, 320, 190, 60.0]]),
              "a monotone curve": np.array([[10, 20, 30, 40, 50.0]] * 3),
              "a peak at the end": np.array([[100, 20, 30, 40, 50.0], [120, 10, 30, 40, 50.0], [90, 20, 30, 40, 50]])}
    ok_u = True
    for what, table in tables.items():
        got, ok = _call(items, "u_shape", learner.u_shape, alphas, table)
        if not ok:
            ok_u = False
            break
        want = solution.u_shape(alphas, table)
        same = isinstance(got, dict) and all(k in got for k in want) and got["is_u"] == want["is_u"] and all(
            np.isclose(float(got[k]), want[k]) for k in ("best_alpha", "best_return", "ends_return"))
        if not same:
            ok_u = False
            items.append(("u_shape", False, f"on {what}: got {got}, expected {want}"))
            break
    if ok_u:
        items.append(("u_shape", True, "finds the best alpha of the seed means and tells an interior peak from "
                                       "a monotone curve or a peak at an end"))

    # The sweep itself, on the check's budget, against the solution's.
    res, ok = _call(items, "sweep", learner.sweep, ALPHAS, SEEDS, **BUDGET)
    if not ok:
        return CheckResult(items)
    shape_ok = (isinstance(res, dict) and {"return", "q_max"} <= set(res)
                and all(np.shape(res[k]) == (len(SEEDS), len(ALPHAS)) for k in ("return", "q_max")))
    items.append(("sweep returns (seeds, alphas) arrays", shape_ok,
                  "ok" if shape_ok else f"expected {{'return', 'q_max'}} arrays of shape {(len(SEEDS), len(ALPHAS))}"))
    if not shape_ok:
        return CheckResult(items)
    ref = solution.sweep(ALPHAS, SEEDS, **BUDGET)
    ret, q = np.asarray(res["return"], float)[0], np.asarray(res["q_max"], float)[0]
    ref_ret, ref_q = ref["return"][0], ref["q_max"][0]
    # Same seeds, same agent, same data: a correct answer reproduces the solution up to float rounding.
    # Q is a smooth function of the weights, so 5% is generous; a return is a count of steps until the
    # pole falls, where a rounding difference can change an episode, so allow 25% or 25 steps.
    q_match = bool(np.all(np.abs(q - ref_q) <= 0.05 * np.abs(ref_q) + 1e-3))
    r_match = bool(np.all(np.abs(ret - ref_ret) <= np.maximum(25.0, 0.25 * ref_ret)))
    items.append(("peak q_max per alpha matches the solution", q_match,
                  f"yours {np.round(q, 3).tolist()} vs the solution's {np.round(ref_q, 3).tolist()} (alphas {ALPHAS})"))
    items.append(("return per alpha matches the solution", r_match,
                  f"yours {np.round(ret, 1).tolist()} vs the solution's {np.round(ref_ret, 1).tolist()}"))
    # The behaviour at this budget (measured with the solution over 3 seeds; see bench/README.md and the
    # README's results table): alpha = 0 is naive DQN with a target network and its greedy policy falls
    # at once (10 steps on seed 0), while alpha = 1 already balances for about 300.
    items.append(("conservatism rescues the policy", ret[1] > ret[0] + 50,
                  f"return at alpha=1 {ret[1]:.1f} vs alpha=0 {ret[0]:.1f} (must be at least 50 higher)"))
    return CheckResult(items)
