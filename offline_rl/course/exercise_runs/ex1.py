"""Exercise 1's experiment: a Q-network trained with the learner's `q_loss`, naive (alpha 0) and conservative
(alpha 1), on the narrow CartPole log; BC and filtered BC (%BC, the best quarter of the episodes) on the same data,
seeds and budget as the controls (`imitation`).

The two runs differ in alpha only (SHARED: a Polyak target network at rate 0.05, Adam 3e-4, the same batch and
steps). Full run: 5 seeds, 1500 steps, batch 256, 20 evaluation episodes; `--quick`: 3 seeds, 600 steps, batch
128, 4 episodes. The claims (conservative beats naive, BC and %BC) get three verdicts. Writes
`naive_vs_conservative.png` and `summary.json` (the solution's full run is the record
bench/results/ex1_full_summary.json, its figure bench/results/ex1_naive_vs_conservative.png).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.course import REPO_ROOT, cartpole
from offline_rl.course.exercise_runs import exercise_args, imitation
from offline_rl.data import Batch
from offline_rl.utils import write_json

GAMMA = 0.99
SHARED = dict(target_network=True, target_tau=0.05, lr=3e-4)  # the same for both runs
NAIVE = dict(alpha=0.0)
CONSERVATIVE = dict(alpha=1.0)
FULL = dict(steps=1500, batch_size=256, eval_episodes=20, seeds=5)
QUICK = dict(steps=600, batch_size=128, eval_episodes=4, seeds=3)
DEFAULT_OUT = Path("results") / "exercise_01"
RECORD = REPO_ROOT / "bench" / "results" / "ex1_full_summary.json"  # the solution's full run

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


def claims_of(returns: dict[str, list[float]], quick: bool) -> imitation.ExerciseClaims:
    """The exercise's claims on the final greedy returns per seed (paired: every agent of seed k trained on seed k's
    data, evaluated on the same episodes): the conservative run beats the naive one, and BC, and %BC."""
    out = imitation.ExerciseClaims(RECORD, quick)
    print("claims (paired by seed; a quick run shows the solution's full-run verdict beside each):")
    out.beats("conservative_beats_naive", returns["conservative"], returns["naive"],
              "return of the conservative run (alpha 1) vs the naive one (alpha 0)")
    for label, name in (("BC", "bc"), ("%BC", "filtered_bc")):
        out.beats(f"conservative_beats_{name}", returns["conservative"], returns[label],
                  f"return of the conservative run vs {label} on the same data and budget")
    return out


def main(q_loss: QLoss, argv: Sequence[str] | None = None) -> None:
    """Naive and conservative runs with the learner's `q_loss`, BC and %BC, the claims, the figure and summary.json."""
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
    # The controls of any "conservative beats ..." reading: BC and %BC on the same data and budget (lessons 2, 6),
    # one after another in this process (BC first: its runs are the calls this experiment made before %BC).
    imitators = imitation.imitation_returns(seeds, steps, cartpole.NARROW, batch, episodes, workers=1)
    bc = imitators["BC"]
    print(f"BC           return {cartpole.mean_pm_std(bc)} (the control: imitation of the data's actions, same data "
          "and budget)")
    kept = imitation.filtered_bc_kept(seeds, cartpole.NARROW)
    print(f"%BC          return {cartpole.mean_pm_std(imitators['%BC'])} ({imitation.kept_text(kept)})")

    colors = {"behaviour": "gray", "naive": "C0", "conservative": "C1", "BC": "C4", "%BC": "C5"}  # both panels
    fig, ax = plotting.new_figure(ncols=2)
    cartpole.plot_q_curves(ax[0], runs, "q_max", title="max Q during training (only alpha differs)",
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=colors)
    returns = {"behaviour": behaviour, **{k: [r.final_return for r in v] for k, v in runs.items()}, **imitators}
    plotting.bars(ax[1], returns,
                  ylabel="episode return", title="greedy policy return", limits=(0.0, 500.0), colors=colors)
    path = plotting.save(fig, Path(a.out) / "naive_vs_conservative.png")
    print(f"figure: {path}")
    print(f"mean return: naive {np.mean([r.final_return for r in runs['naive']]):.1f}, "
          f"conservative {np.mean([r.final_return for r in runs['conservative']]):.1f}")
    verdicts = claims_of(returns, a.quick)
    print(verdicts.summary_line())
    record = Path(a.out) / "summary.json"
    write_json(record, {
        "quick": a.quick, "seeds": seeds, "steps": steps, "batch_size": batch, "eval_episodes": episodes,
        "returns": returns, "peak_q_max": {k: [r.peak("q_max") for r in v] for k, v in runs.items()},
        "q_possible_max": cartpole.Q_POSSIBLE_MAX, "top_fraction": imitation.TOP_FRACTION, "filtered_bc_kept": kept,
        **verdicts.fields()})
    print(f"numbers: {record}")
