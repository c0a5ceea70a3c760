"""Exercise 3's experiment: the return dial of a Decision Transformer trained and run with the learner's four parts.

For each of 3 seeds: lesson 4's mixed data without heuristic-only episodes (`dt_exercise.dial_dataset`, 10 episodes
per random fraction; `--quick`: 4), a DT trained with the parts (preset small, 1000 steps; `--quick`: tiny, 300),
then the achieved return at requested returns from 5% to twice the data's best (10 episodes each; `--quick`: 8).
Writes `return_dial.png` and `return_dial.json` (default folder results/ex3_return_dial).
"""

from __future__ import annotations

import sys
from pathlib import Path
from types import SimpleNamespace
from typing import Callable, Sequence

import numpy as np

from offline_rl import plotting
from offline_rl.course import dt_exercise, lesson_args
from offline_rl.data import DatasetSpec
from offline_rl.utils import write_json

DEFAULT_OUT = Path("results") / "ex3_return_dial"


def plot_dial(targets, achieved: np.ndarray, best_return: float, path: Path) -> Path:
    """Achieved (mean +- std over seeds, clipped to CartPole's [0, 500]) against requested."""
    fig, ax = plotting.new_figure(width=6.5)
    m, s = achieved.mean(0), achieved.std(0)
    ax.fill_between(targets, np.clip(m - s, 0, 500), np.clip(m + s, 0, 500), alpha=0.2, color="C0")
    ax.plot(targets, m, "o-", color="C0", label=f"DT with your parts (mean of {achieved.shape[0]} seeds, +- std)")
    hi = max(targets)
    ax.plot([0, hi], [0, hi], ls=":", color="gray", label="achieved = requested")
    ax.axhline(best_return, ls="--", color="C3", lw=1, label=f"best return in the data ({best_return:.0f})")
    ax.set_xlabel("requested return (target)")
    ax.set_ylabel("achieved return")
    ax.set_ylim(0, 520)
    ax.set_title("The return dial")
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3)
    return plotting.save(fig, path)


def main(window_returns_to_go: Callable, action_loss: Callable, next_return_to_go: Callable, causal_mask: Callable,
         argv: Sequence[str] | None = None) -> None:
    """The dial over 3 seeds with the learner's four parts (see `dt_exercise` for where each one goes)."""
    argv = list(sys.argv[1:] if argv is None else argv)
    if "--out" not in argv:
        argv += ["--out", str(DEFAULT_OUT)]
    args = lesson_args(3, argv)
    parts = SimpleNamespace(window_returns_to_go=window_returns_to_go, action_loss=action_loss,
                            next_return_to_go=next_return_to_go, causal_mask=causal_mask)
    seeds = [args.seed + i for i in range(3)]
    steps, episodes = (300, 8) if args.quick else (1000, 10)
    config = dict(preset="tiny") if args.quick else dict(preset="small")
    try:
        runs_by_seed, best = [], None
        for seed in seeds:
            data = dt_exercise.dial_dataset(4 if args.quick else 10, seed=seed)  # best below the cap
            best = float(data.episode_returns().max())
            agent = dt_exercise.train_with_parts(parts, data, steps, seed=seed, device=args.device, **config)
            targets = dt_exercise.dial_targets(best)
            runs_by_seed.append(dt_exercise.return_dial(agent, parts, DatasetSpec.from_dataset(data).make_env,
                                                        targets, episodes=episodes, seed=10_000 + seed))
            print(f"seed {seed}: " + ", ".join(f"{g:.0f}->{a:.0f}" for g, a in zip(targets, runs_by_seed[-1].mean(1))))
    except NotImplementedError as e:
        sys.exit(f"{e} is not written yet: fill in its `# YOUR CODE HERE` part (`offline-rl check 3` checks each "
                 "part on its own), then run this again")
    achieved = np.array([runs.mean(1) for runs in runs_by_seed])
    path = plot_dial(targets, achieved, best, args.out / "return_dial.png")
    write_json(args.out / "return_dial.json", {"targets": targets, "achieved": achieved, "best_return": best,
                                               "seeds": seeds, "steps": steps, "episodes": episodes})
    print(f"figure saved: {path}")
