"""Check for exercise 3 (the return dial): train the learner's DT on a small seeded budget, sweep the
learner's targets, and test the curve.

Properties (with why each tolerance is what it is):
- targets: at least 6, from <= 0.2 x best to >= 1.5 x best, at least 4 at or below the best, so the
  curve has a range to rise over and a part beyond the data to stay flat on.
- rises: Spearman's rank correlation of mean achieved vs requested over the targets <= best is at least
  0.7. With ~5-7 in-range targets and episode noise (CartPole returns vary by ~100 between episodes,
  so target means carry standard errors of ~30), a real rise gives 0.85-1.0 in the solution's runs;
  a flat dial (an argmax policy, or targets that never reach the model) gives ~0 +- 0.4.
- ceiling: the mean achieved at the targets beyond the best is not above the mean at the target
  nearest the best by more than two standard errors of that difference (a one-sided test at ~2.5%),
  plus 5% of the best (the curve still rounds off near the top). A dial that kept climbing past the
  data would fail it.
The dataset is always the solution's mixed CartPole data, so a learner cannot change what is measured.
"""

from __future__ import annotations

import math
import time
import traceback

import numpy as np

from offline_rl.course import CheckResult

CHECK_SEED = 0
CHECK_STEPS = 400
CHECK_EPISODES = 10
CHECK_CONFIG = {"preset": "tiny", "precision": "fp32"}  # fp32: the same numbers on every CPU
EPISODES_PER_FRACTION = 5
MIN_RANK_CORRELATION = 0.7


def spearman(x: np.ndarray, y: np.ndarray) -> float:
    """Rank correlation (average ranks for ties); nan when either side is constant."""
    def ranks(v):
        v = np.asarray(v, dtype=np.float64)
        order = np.argsort(v, kind="mergesort")
        r = np.empty(len(v))
        r[order] = np.arange(len(v), dtype=np.float64)
        for val in np.unique(v):  # ties share their mean rank
            r[v == val] = r[v == val].mean()
        return r

    rx, ry = ranks(x), ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return float("nan")
    return float(np.corrcoef(rx, ry)[0, 1])


def _stub(e: BaseException, name: str) -> str:
    if isinstance(e, NotImplementedError):
        return (f"`{name}` still raises NotImplementedError: replace its `# YOUR CODE HERE` part (see the "
                "task at the top of exercises/ex3_return_dial.py; `offline-rl solution 3` runs the reference)")
    return f"`{name}` raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"


def evaluate_dial(targets, runs: np.ndarray, best: float) -> list[tuple[str, bool, str]]:
    """The curve's two properties, from targets (T,) and achieved returns (T, episodes)."""
    items = []
    targets = np.asarray(targets, dtype=np.float64)
    means = runs.mean(1)
    inside = targets <= best + 1e-9
    rho = spearman(targets[inside], means[inside])
    curve = ", ".join(f"{g:.0f}->{a:.0f}" for g, a in zip(targets, means))
    items.append(("achieved return rises with the requested return (within the data's range)",
                  bool(np.isfinite(rho) and rho >= MIN_RANK_CORRELATION),
                  f"Spearman rank correlation {rho:.2f} over {int(inside.sum())} targets <= best {best:.0f} "
                  f"(need >= {MIN_RANK_CORRELATION}); requested->achieved: {curve}"))
    ref = int(np.argmin(np.where(inside, np.abs(targets - best), np.inf)))
    beyond = runs[~inside].ravel()
    at_best = runs[ref]
    gain = float(beyond.mean() - at_best.mean())
    se = math.sqrt(beyond.var(ddof=1) / len(beyond) + at_best.var(ddof=1) / len(at_best))
    tol = 2 * se + 0.05 * best
    items.append(("no gain beyond the data's best return",
                  gain <= tol,
                  f"mean achieved beyond the best {beyond.mean():.0f} vs {at_best.mean():.0f} at target "
                  f"{targets[ref]:.0f}: gain {gain:+.0f}, allowed <= {tol:.0f} (2 standard errors + 5% of best)"))
    return items


def check(learner, solution) -> CheckResult:
    from offline_rl.course import cartpole
    from offline_rl.data import DatasetSpec
    from offline_rl.utils import configure_threads, seed_everything

    configure_threads()  # one torch thread (or $OFFLINE_RL_THREADS): many threads stall on a busy laptop
    seed_everything(CHECK_SEED)
    items: list[tuple[str, bool, str]] = []
    data = cartpole.mixed_quality_dataset(EPISODES_PER_FRACTION, seed=CHECK_SEED)
    best = float(data.episode_returns().max())
    spec = DatasetSpec.from_dataset(data)

    try:
        targets = [float(g) for g in learner.dial_targets(best)]
    except BaseException as e:  # noqa: BLE001 - report any failure of the learner's code
        return CheckResult([("dial_targets(best_return)", False, _stub(e, "dial_targets"))])
    arr = np.asarray(targets)
    ok = (len(arr) >= 6 and arr.min() <= 0.2 * best and arr.max() >= 1.5 * best and (arr <= best).sum() >= 4)
    items.append(("dial_targets spans low to beyond the best", bool(ok),
                  f"{len(arr)} targets from {arr.min():.0f} to {arr.max():.0f} (best {best:.0f}); need >= 6, "
                  f"min <= {0.2 * best:.0f}, max >= {1.5 * best:.0f}, >= 4 at or below the best"))
    if not ok:
        return CheckResult(items)

    t0 = time.perf_counter()
    try:
        agent = learner.train_dt(data, CHECK_STEPS, seed=CHECK_SEED, **CHECK_CONFIG)
    except BaseException as e:  # noqa: BLE001
        return CheckResult(items + [("train_dt(dataset, steps, seed, **config)", False, _stub(e, "train_dt"))])
    if not hasattr(agent, "policy"):
        return CheckResult(items + [("train_dt returns an agent", False,
                                     f"train_dt returned {type(agent).__name__}; return the agent")])
    try:
        runs = np.asarray(learner.return_dial(agent, spec.make_env, targets, episodes=CHECK_EPISODES,
                                              seed=10_000 + CHECK_SEED), dtype=np.float64)
    except BaseException as e:  # noqa: BLE001
        return CheckResult(items + [("return_dial(agent, env, targets, episodes, seed)", False,
                                     _stub(e, "return_dial"))])
    if runs.shape != (len(targets), CHECK_EPISODES):
        return CheckResult(items + [("return_dial's shape", False,
                                     f"got shape {runs.shape}; return one row of {CHECK_EPISODES} episode "
                                     f"returns per target: ({len(targets)}, {CHECK_EPISODES})")])
    items.append(("return_dial returns (targets, episodes) returns", True,
                  f"trained {CHECK_STEPS} steps and swept {len(targets)} targets in {time.perf_counter() - t0:.0f}s"))
    items += evaluate_dial(targets, runs, best)
    return CheckResult(items)
