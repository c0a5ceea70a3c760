"""Exercise 2 — the cql_alpha sweep and its U-shape (reference solution).

The task is in exercises/ex2_cql_alpha_sweep.py; the experiment these functions are handed to is
offline_rl/course/exercise_runs/ex2.py. The recorded result of the full run (`offline-rl solution 2`, 7 alphas x 5
seeds, 3000 steps, 2026-12-25), in bench/results/ex2_sweep.json (figure bench/results/ex2_sweep.png): mean return 190.5,
279.4, 228.6, 312.5, 62.0, 44.9, 42.3 at alphas 0, 0.3, 1, 3, 10, 30, 100 (behaviour 44.6 ± 1.2, BC 42.6 ± 3.9, %BC
51.8 ± 6.2: it clones 25-27 of each seed's 100 episodes, of mean return 61-68), peak q_max 3797 at alpha 0 falling to 42
at 100. The best alpha, 3, beats BC and %BC in every seed, by 171-404 (both claims hold, with the 25-point effect); the
offline choice, the smallest alpha whose mean peak q_max stays within 100, is the same alpha 3 (33.7 below each seed's
own best alpha on average), so it beats both as well. The right end is below the best alpha beyond the spread
(270.2 ± 83.2), the left end is not (121.9 ± 129.2: in seed 0, alpha 0 returned 391, more than alpha 3's 346), so the
sweep shows no U beyond the seed spread on this design (`is_u` false).
Run:   offline-rl solution 2 [--quick]
"""

from __future__ import annotations

import numpy as np

from offline_rl.course import cartpole
from offline_rl.course.exercise_runs import ex2 as experiment
from offline_rl.course.exercise_runs.ex2 import CQL, DATA


def train_and_evaluate(alpha: float, seed: int = 0, steps: int = 3000, batch_size: int = 256,
                       eval_episodes: int = 10) -> dict[str, float]:
    """One CQL run on `cartpole.dataset(seed=seed, **DATA)`:
    {"return": final greedy return, "q_max": peak logged q_max}."""
    ds = cartpole.dataset(seed=seed, **DATA)
    r = cartpole.run("cql", ds, steps, seed=seed, batch_size=batch_size, eval_episodes=eval_episodes, cql_alpha=alpha,
                     **CQL)
    return {"return": r.final_return, "q_max": r.peak("q_max")}


def u_shape(alphas, returns: np.ndarray) -> dict:
    """The best alpha of the seed means, and whether both ends are below it by more than the seed spread."""
    returns = np.asarray(returns, dtype=np.float64)  # (seeds, alphas)
    i = int(np.argmax(returns.mean(0)))
    left, right = returns[:, i] - returns[:, 0], returns[:, i] - returns[:, -1]  # per-seed gaps to each end
    out = {"best_alpha": float(alphas[i]), "best_return": float(returns[:, i].mean()),
           "left_gap": float(left.mean()), "left_spread": float(left.std()),
           "right_gap": float(right.mean()), "right_spread": float(right.std())}
    out["is_u"] = bool(0 < i < len(alphas) - 1 and out["left_gap"] > out["left_spread"]
                       and out["right_gap"] > out["right_spread"])
    return out


if __name__ == "__main__":
    experiment.main(train_and_evaluate=train_and_evaluate, u_shape=u_shape)  # the provided sweep, with the reference
