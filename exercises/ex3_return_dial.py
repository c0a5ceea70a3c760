# %% [markdown]
# # Exercise 3 — the Decision Transformer's return dial
#
# A Decision Transformer is told the return it should obtain: R_1 = target, then R_{t+1} = R_t - r_t.
# Trained on data of mixed quality, a higher requested return should give a higher achieved return ...
# but only up to about the best return in the data: the model imitates trajectories it has seen, and no
# trajectory in the data earns more than the best one. This exercise measures that curve.
#
# You write three functions (the `# YOUR CODE HERE` parts below; each raises NotImplementedError until
# you do):
# 1. `train_dt(dataset, steps, seed, **config)`: a Decision Transformer trained on `dataset` with the
#    toolbox (`decision_transformer.make_agent`, `make_sampler`, `offline_rl.training.train`).
# 2. `dial_targets(best_return)`: at least 6 target returns from low (<= 0.2 x best) to beyond the
#    dataset's best (>= 1.5 x best), with at least 4 of them at or below the best.
# 3. `return_dial(agent, env, targets, episodes, seed)`: the achieved episode returns at each target,
#    an array of shape (len(targets), episodes), via `offline_rl.evaluation.evaluate`.
#
# Then run it (`offline-rl exercise 3`), look at the plot, and check it (`offline-rl check 3`): the check
# trains your DT on a small seeded budget and tests the curve (rank correlation of achieved vs requested
# within the data's range, and no significant gain beyond it).
#
# Things to try once it passes: pass `sample_actions=False` (argmax acting) to `train_dt` and see what
# becomes of the dial; build data without the heuristic episodes (`random_fractions=(1.0, 0.9, 0.7, 0.5)`
# in `cartpole.mixed_quality_dataset`) and see where the ceiling moves.

# %%
from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from offline_rl import plotting
from offline_rl.algos import decision_transformer as dt
from offline_rl.course import cartpole, lesson_args
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate  # noqa: F401 - for return_dial
from offline_rl.training import train  # noqa: F401 - for train_dt
from offline_rl.utils import write_json


def train_dt(dataset: OfflineDataset, steps: int, seed: int = 0, device: str = "cpu",
             **config) -> dt.DecisionTransformerAgent:
    """Train a Decision Transformer on `dataset` for `steps` updates; `config` goes to make_agent
    (e.g. preset="tiny", lr=1e-3)."""
    # YOUR CODE HERE: build the agent with dt.make_agent(spec, device, dataset=dataset, **config) from
    # DatasetSpec.from_dataset(dataset), its sampler with dt.make_sampler(dataset, agent, seed=seed), run
    # offline_rl.training.train(agent, sampler, steps, seed=seed, progress=False), return the agent.
    raise NotImplementedError("train_dt")


def dial_targets(best_return: float) -> list[float]:
    """Requested returns from well below the data's best to twice it."""
    # YOUR CODE HERE: at least 6 targets, the lowest <= 0.2 * best_return, the highest >= 1.5 * best_return,
    # at least 4 of them <= best_return.
    raise NotImplementedError("dial_targets")


def return_dial(agent: dt.DecisionTransformerAgent, env, targets: list[float], episodes: int = 10,
                seed: int = 0) -> np.ndarray:
    """Achieved returns, (len(targets), episodes): the same evaluation episodes for every target."""
    # YOUR CODE HERE: for each target g, evaluate agent.policy(target_return=g) in `env` for `episodes`
    # episodes (offline_rl.evaluation.evaluate, with the same seed for every target so the targets are
    # compared on the same start states); stack the `.returns` into (len(targets), episodes).
    raise NotImplementedError("return_dial")


def plot_dial(targets, achieved: np.ndarray, best_return: float, path: Path) -> Path:
    """Achieved (mean +- std over seeds) against requested, with the diagonal and the data's best."""
    fig, ax = plotting.new_figure()
    plotting.sweep(ax, targets, achieved, xlabel="requested return (target)", ylabel="achieved return",
                   title="The return dial", label=f"DT (n={achieved.shape[0]} seeds)")
    hi = max(targets)
    ax.plot([0, hi], [0, hi], ls=":", color="gray", label="achieved = requested")
    ax.axhline(best_return, ls="--", color="C3", lw=1, label=f"best return in the data ({best_return:.0f})")
    ax.axvline(best_return, ls="--", color="C3", lw=0.5)
    ax.legend(fontsize=8)
    return plotting.save(fig, path)


# %%
if __name__ == "__main__":
    argv = sys.argv[1:]
    if "--out" not in argv:
        argv += ["--out", str(Path("results") / "ex3_return_dial")]
    args = lesson_args(3, argv)
    quick = args.quick
    seeds = [args.seed + i for i in range(3)]
    steps, episodes = (300, 8) if quick else (1000, 10)
    config = dict(preset="tiny") if quick else dict(preset="small")
    achieved, best = [], None
    try:
        runs_by_seed = []
        for seed in seeds:
            data = cartpole.mixed_quality_dataset(4 if quick else 10, seed=seed)
            best = float(data.episode_returns().max())
            agent = train_dt(data, steps, seed=seed, device=args.device, **config)
            targets = dial_targets(best)
            runs_by_seed.append(return_dial(agent, DatasetSpec.from_dataset(data).make_env, targets,
                                            episodes=episodes, seed=10_000 + seed))
            print(f"seed {seed}: " + ", ".join(f"{g:.0f}->{a:.0f}" for g, a in zip(targets, runs_by_seed[-1].mean(1))))
    except NotImplementedError as e:
        sys.exit(f"{e} is not written yet: fill in its `# YOUR CODE HERE` part, then run this again")
    achieved = [runs.mean(1) for runs in runs_by_seed]
    achieved = np.array(achieved)
    path = plot_dial(targets, achieved, best, args.out / "return_dial.png")
    write_json(args.out / "return_dial.json", {"targets": targets, "achieved": achieved, "best_return": best,
                                               "seeds": seeds, "steps": steps, "episodes": episodes})
    print(f"figure saved: {path}")
