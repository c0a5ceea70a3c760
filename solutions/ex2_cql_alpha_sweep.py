"""Exercise 2 — the cql_alpha sweep and its U-shape (reference solution).

Task. On a frozen CartPole-v1 log of a *weak* behaviour policy that rarely tries anything else (a poor
heuristic that pushes towards the side the pole leans to, ignoring its angular velocity, about 45 steps
per episode, with only 10% random actions: in every state the data took the heuristic's action 95% of
the time, 100 episodes per seed), train the package's CQL agent with cql_alpha in
[0, 0.3, 1, 3, 10, 30, 100], 5 seeds (each seed collects its own dataset), and plot the final rollout
return against alpha. The textbook picture is a U turned upside down in return (a U in regret):
  - too little conservatism and the greedy policy follows the errors of Q on the actions the data
    hardly ever took;
  - too much and Q can only rank the data's own actions: the policy copies the behaviour's majority
    action, the poor heuristic's.
"U-shaped" is a measured statement: both ends of the sweep must be lower than the best alpha by more
than the seed spread. Per seed, the gap is return(best alpha) - return(end) (the same seed's data on both
sides); an end is lower "beyond the spread" when the mean gap over seeds exceeds the gap's std over seeds.

You write two functions (marked YOUR CODE HERE in exercises/ex2_cql_alpha_sweep.py):
  train_and_evaluate(alpha, seed, steps, batch_size, eval_episodes) -> {"return", "q_max"}
      CQL with `cql_alpha=alpha` (and the CQL settings below) on `cartpole.dataset(seed=seed, **DATA)`
      through `cartpole.run("cql", ds, steps, seed=seed, batch_size=..., eval_episodes=...,
      cql_alpha=alpha, **CQL)`;
      "return" is the run's final greedy return (`final_return`), "q_max" its peak logged q_max
      (`peak("q_max")`).
  u_shape(alphas, returns) -> {"best_alpha", "best_return", "left_gap", "left_spread", "right_gap",
                               "right_spread", "is_u"}
      `returns` is an array (seeds, alphas). best = the alpha with the largest mean over seeds; for each
      end (the first and the last alpha) the per-seed gaps return[:, best] - return[:, end], their mean
      (`*_gap`) and std over seeds (`*_spread`, numpy's default std); is_u is True when the best alpha is
      neither end and both gaps exceed their spreads.
Provided: `sweep` runs your train_and_evaluate for every (seed, alpha) in worker processes (one per
core), `bc_returns` the control (behavioral cloning on the same data and budget: where the best alpha does
not beat it, conservatism only bought imitation), and `main` prints the table, saves the figure and the
numbers (results/exercise_02/sweep.json). The Q panel has a log axis and the ceiling 1/(1 - gamma) = 100:
with the target fast enough to converge (CQL below), the left arm of the U is Q above what CartPole can pay.
Run:   python exercises/ex2_cql_alpha_sweep.py [--quick]     (the full sweep: 35 runs + 5 of BC, ~11 CPU-minutes:
                                                               ~6 min on 2 free cores)
Check: offline-rl check 2     (it reads the sweep.json of your full run and compares it with the
                               solution's record, bench/results/ex2_sweep.json)
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from offline_rl.course import cartpole, claims
from offline_rl.parallel import run_parallel

ALPHAS = [0.0, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0]
SEEDS = 5
DATA = {"behaviour": "weak", "random_fraction": 0.1}  # the poor heuristic, 10% random actions, 100 episodes
# A target network fast enough for Q to converge within the budget: at Polyak rate tau, value propagates with a time
# constant of 1 / (tau (1 - gamma)) steps, 1000 at tau = 0.1 (3 of them in 3000 steps), 20,000 at CQL's default
# 0.005 (where Q cannot pass about 14 in 3000 steps, whatever alpha: no over-estimation could show).
CQL = {"target_tau": 0.1}  # CQL's defaults otherwise (Adam 3e-4)
FULL = dict(steps=3000, batch_size=256, eval_episodes=20)
QUICK = dict(steps=400, batch_size=128, eval_episodes=4)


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


# ---------------------------------------------------------------------- provided: the sweep, the table, the figure
def bc_returns(seeds, steps: int, batch_size: int, eval_episodes: int) -> list[float]:
    """The control: behavioral cloning on the same data and budget (raw observations, as lesson 6's BC), the
    final greedy return per seed. A conservatism that only copies the data's majority action gets this."""
    jobs = [dict(algo="bc", seed=s, steps=steps, data=DATA, batch_size=batch_size, eval_episodes=eval_episodes,
                 normalize_obs=False) for s in seeds]
    return [r.final_return for r in run_parallel(cartpole.run_job, jobs, desc="BC")]


def sweep(alphas, seeds, workers: int | None = None, **kwargs) -> dict[str, np.ndarray]:
    """train_and_evaluate (of this file) for every (seed, alpha), one worker process per core:
    {"return": array (seeds, alphas), "q_max": array (seeds, alphas)}."""
    jobs = [dict(path=__file__, function="train_and_evaluate", alpha=a, seed=s, **kwargs)
            for s in seeds for a in alphas]
    cells = run_parallel(cartpole.call_file_function, jobs, workers=workers, desc="alpha x seed")
    grid = np.array(cells, dtype=object).reshape(len(seeds), len(alphas))
    return {k: np.array([[cell[k] for cell in row] for row in grid], dtype=np.float64) for k in ("return", "q_max")}


def plot_sweep(alphas, res: dict[str, np.ndarray], behaviour, path, bc=None) -> Path:
    """Final return and peak q_max against alpha: the seed mean as a line, every seed as a dot. Q on a log axis
    with the ceiling 1/(1 - gamma) = 100: a linear axis would magnify differences of a few tenths."""
    from offline_rl import plotting

    fig, ax = plotting.new_figure(ncols=2)
    x = np.arange(len(alphas))  # alphas on an even axis: 0 has no logarithm
    n = res["return"].shape[0]
    for k, (key, label) in enumerate((("return", "final return"), ("q_max", "peak q_max"))):
        ax[k].plot(x, res[key].mean(0), marker="o", color="C0", label=f"CQL, mean of {n} seeds")
        ax[k].scatter(np.repeat(x[None], n, 0), res[key], color="C0", s=10, alpha=0.5, label="seeds")
        ax[k].set_xticks(x, [f"{v:g}" for v in alphas])
        ax[k].set_xlabel("cql_alpha")
        ax[k].set_ylabel(label)
        ax[k].grid(alpha=0.3)
    ax[0].axhline(np.mean(behaviour), ls="--", color="gray", label="behaviour (mean)")
    if bc is not None:
        ax[0].axhline(np.mean(bc), ls=":", color="C3", label="BC, same data (mean)")
    ax[1].axhline(cartpole.Q_POSSIBLE_MAX, ls="--", color="k", label="1/(1-gamma) = 100")
    ax[1].set_yscale("log")
    ax[0].set_ylim(0, 520)
    ax[0].set_title("return against conservatism")
    ax[1].set_title("how high Q went")
    for k in range(2):  # below the panels: the dots may fill any corner
        ax[k].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3)
    return plotting.save(fig, path)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="3 seeds, a tiny budget: to see that it runs")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/exercise_02")
    a, _ = p.parse_known_args(argv)
    budget = QUICK if a.quick else FULL
    seeds = [a.seed + i for i in range(3 if a.quick else SEEDS)]
    res = sweep(ALPHAS, seeds, **budget)
    behaviour = [cartpole.dataset_facts(cartpole.dataset(seed=s, **DATA))["behaviour_return_mean"] for s in seeds]
    for j, alpha in enumerate(ALPHAS):
        print(f"alpha {alpha:5.1f}: return {cartpole.mean_pm_std(res['return'][:, j])}, peak q_max "
              f"{cartpole.mean_pm_std(res['q_max'][:, j])}")
    print(f"behaviour   : return {cartpole.mean_pm_std(behaviour)}")
    bc = bc_returns(seeds, **budget)
    print(f"BC          : return {cartpole.mean_pm_std(bc)}")
    shape = u_shape(ALPHAS, res["return"])
    print(f"best alpha {shape['best_alpha']} (return {shape['best_return']:.1f}); below it at alpha {ALPHAS[0]} "
          f"by {shape['left_gap']:.1f} +- {shape['left_spread']:.1f} and at alpha {ALPHAS[-1]} by "
          f"{shape['right_gap']:.1f} +- {shape['right_spread']:.1f} (mean +- std over seeds of the per-seed gaps): "
          + ("a U-shape" if shape["is_u"] else "no U-shape beyond the seed spread"))
    best = res["return"][:, ALPHAS.index(shape["best_alpha"])]
    shape["best_beats_bc"] = claims.beats(best, bc, claims.seeds_needed(len(seeds)))
    print(f"the best alpha against BC on the same data: {cartpole.mean_pm_std(best)} vs {cartpole.mean_pm_std(bc)}: "
          + ("beats it" if shape["best_beats_bc"] else "does not beat it beyond the seed spread"))

    from offline_rl.utils import write_json

    out = Path(a.out)
    write_json(out / "sweep.json", {"alphas": ALPHAS, "seeds": seeds, **budget, **res, "data": DATA, "cql": CQL,
                                    "behaviour_return": behaviour, "bc_return": bc, "u_shape": shape,
                                    "quick": a.quick})
    path = plot_sweep(ALPHAS, res, behaviour, out / "alpha_sweep.png", bc)  # the numbers are saved first
    print(f"figure: {path}; numbers: {out / 'sweep.json'}")


if __name__ == "__main__":
    main()
