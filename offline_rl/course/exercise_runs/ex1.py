"""Exercise 1's experiment: a Q-network trained with the learner's `q_loss`, naive (alpha 0) and conservative
(alpha 1), on the narrow CartPole log; behavioral cloning on the same data and budget as the control.

The two runs differ in alpha only (SHARED: a Polyak target network at rate 0.05, Adam 3e-4, the same batch and
steps). Full run: 5 seeds, 1500 steps, batch 256, 20 evaluation episodes; `--quick`: 3 seeds, 600 steps, batch
128, 4 episodes. Writes `naive_vs_conservative.png` and `summary.json` (the solution's full run is the record
bench/results/ex1_full_summary.json).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.course import cartpole
from offline_rl.course.exercise_runs import exercise_args
from offline_rl.data import Batch
from offline_rl.utils import write_json

GAMMA = 0.99
SHARED = dict(target_network=True, target_tau=0.05, lr=3e-4)  # the same for both runs
NAIVE = dict(alpha=0.0)
CONSERVATIVE = dict(alpha=1.0)
FULL = dict(steps=1500, batch_size=256, eval_episodes=20, seeds=5)
QUICK = dict(steps=600, batch_size=128, eval_episodes=4, seeds=3)
DEFAULT_OUT = Path("results") / "exercise_01"

# q_loss(q_all, q_next, batch, gamma, alpha) -> the scalar loss (the learner's function)
QLoss = Callable[[torch.Tensor, torch.Tensor, Batch, float, float], torch.Tensor]


def train(q_loss: QLoss, alpha: float, seed: int = 0, steps: int = 3000, batch_size: int = 256,
          eval_episodes: int = 10, log_every: int = 100) -> cartpole.CartPoleRun:
    """Train a Q-network with `q_loss(..., GAMMA, alpha)` and the SHARED settings on the seed's narrow CartPole
    log; log q_max; evaluate the greedy policy."""
    ds = cartpole.dataset(seed=seed, **cartpole.NARROW)
    return cartpole.run_loss_fn(lambda q_all, q_next, batch: q_loss(q_all, q_next, batch, GAMMA, alpha), ds, steps,
                                seed=seed, eval_episodes=eval_episodes, log_every=log_every,
                                batch_size=batch_size, **SHARED)


def main(q_loss: QLoss, argv: Sequence[str] | None = None) -> None:
    """Naive and conservative runs with the learner's `q_loss`, BC, the figure and summary.json."""
    a = exercise_args(1, "Exercise 1: naive fails, conservative saves it", DEFAULT_OUT, argv)
    budget = QUICK if a.quick else FULL
    steps, batch, episodes = budget["steps"], budget["batch_size"], budget["eval_episodes"]
    seeds = [a.seed + i for i in range(budget["seeds"])]  # 5 seeds as lessons 1-3; --quick: 3
    runs = {name: [train(q_loss, seed=s, steps=steps, batch_size=batch, eval_episodes=episodes,
                         log_every=max(steps // 30, 1), **cfg) for s in seeds]
            for name, cfg in (("naive", NAIVE), ("conservative", CONSERVATIVE))}
    behaviour = [cartpole.dataset_facts(cartpole.dataset(seed=s, **cartpole.NARROW))["behaviour_return_mean"]
                 for s in seeds]
    for name, rs in runs.items():
        print(f"{name:12s} peak q_max per seed {[round(r.peak('q_max'), 1) for r in rs]}, "
              f"return {cartpole.mean_pm_std([r.final_return for r in rs])}")
    print(f"behaviour    return {cartpole.mean_pm_std(behaviour)}")
    # The control of any "conservative beats ..." reading: behavioral cloning on the same data and budget (lesson 2).
    bc = [cartpole.run_job("bc", s, steps, data=cartpole.NARROW, batch_size=batch, eval_episodes=episodes,
                           normalize_obs=False).final_return for s in seeds]
    print(f"BC           return {cartpole.mean_pm_std(bc)} (the control: imitation of the data's actions, same data "
          "and budget)")

    colors = {"behaviour": "gray", "naive": "C0", "conservative": "C1", "BC": "C4"}  # the same in both panels
    fig, ax = plotting.new_figure(ncols=2)
    cartpole.plot_q_curves(ax[0], runs, "q_max", title="max Q during training (only alpha differs)",
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=colors)
    returns = {"behaviour": behaviour, **{k: [r.final_return for r in v] for k, v in runs.items()}, "BC": bc}
    plotting.bars(ax[1], returns,
                  ylabel="episode return", title="greedy policy return", limits=(0.0, 500.0), colors=colors)
    path = plotting.save(fig, Path(a.out) / "naive_vs_conservative.png")
    print(f"figure: {path}")
    print(f"mean return: naive {np.mean([r.final_return for r in runs['naive']]):.1f}, "
          f"conservative {np.mean([r.final_return for r in runs['conservative']]):.1f}")
    record = Path(a.out) / "summary.json"
    write_json(record, {
        "quick": a.quick, "seeds": seeds, "steps": steps, "batch_size": batch, "eval_episodes": episodes,
        "returns": returns, "peak_q_max": {k: [r.peak("q_max") for r in v] for k, v in runs.items()},
        "q_possible_max": cartpole.Q_POSSIBLE_MAX})
    print(f"numbers: {record}")
