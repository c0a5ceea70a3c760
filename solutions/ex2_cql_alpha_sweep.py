"""Exercise 2 — the cql_alpha sweep and its U-shape (reference solution).

Task. On the setup of exercise 1 (the frozen CartPole-v1 log of the 70%-random behaviour policy,
one dataset per seed), train the package's CQL agent with cql_alpha in [0.0, 0.1, 1.0, 5.0, 20.0]
and plot the final rollout return against alpha. The textbook picture is a U turned upside down in
return (a U in regret): too little conservatism and the greedy policy exploits overestimated Q; too
much and Q can only rank the data's own actions, so the policy clings to the behaviour. Measure it
over 3 seeds and say what you see; it may not come out cleanly, and that is a result too.

You write three functions (marked YOUR CODE HERE in exercises/ex2_cql_alpha_sweep.py):
  train_and_evaluate(alpha, seed, steps, batch_size, eval_episodes, behaviour) -> {"return", "q_max"}
      CQL with `cql_alpha=alpha` on `cartpole.dataset(seed=seed, behaviour=behaviour)` through
      `cartpole.run("cql", ...)` (pass it seed, batch_size and eval_episodes too);
      "return" is the final greedy return, "q_max" the peak logged q_max.
  sweep(alphas, seeds, **kwargs) -> {"return": array (seeds, alphas), "q_max": array (seeds, alphas)}
  u_shape(alphas, returns) -> {"best_alpha", "best_return", "ends_return", "is_u"} on the seed means:
      is_u is True when the best alpha is neither the first nor the last and beats both ends.
Run:   python exercises/ex2_cql_alpha_sweep.py [--quick]
Check: offline-rl check 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from offline_rl.course import cartpole

ALPHAS = [0.0, 0.1, 1.0, 5.0, 20.0]


def train_and_evaluate(alpha: float, seed: int = 0, steps: int = 3000, batch_size: int = 256,
                       eval_episodes: int = 10, behaviour: str = "mixed") -> dict[str, float]:
    """One CQL run on `cartpole.dataset(seed=seed, behaviour=behaviour)`:
    {"return": final greedy return, "q_max": peak logged q_max}."""
    ds = cartpole.dataset(seed=seed, behaviour=behaviour)
    r = cartpole.run("cql", ds, steps, seed=seed, batch_size=batch_size, eval_episodes=eval_episodes, cql_alpha=alpha)
    return {"return": r.final_return, "q_max": r.peak("q_max")}


def sweep(alphas, seeds, **kwargs) -> dict[str, np.ndarray]:
    """train_and_evaluate for every (seed, alpha): arrays of shape (len(seeds), len(alphas))."""
    res = [[train_and_evaluate(a, seed=s, **kwargs) for a in alphas] for s in seeds]
    return {k: np.array([[cell[k] for cell in row] for row in res]) for k in ("return", "q_max")}


def u_shape(alphas, returns: np.ndarray) -> dict:
    """Where the seed-mean return peaks, and whether that peak is an interior one above both ends."""
    mean = np.asarray(returns, dtype=np.float64).mean(0)
    i = int(np.argmax(mean))
    ends = float(max(mean[0], mean[-1]))
    return {"best_alpha": float(alphas[i]), "best_return": float(mean[i]), "ends_return": ends,
            "is_u": bool(0 < i < len(alphas) - 1 and mean[i] > ends)}


# ---------------------------------------------------------------------- provided: run and plot
def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/exercise_02")
    p.add_argument("--behaviour", default="mixed", choices=sorted(cartpole.BEHAVIOURS),
                   help="mixed: the collector's 70%% random + good heuristic; weak: 70%% random + a poor heuristic")
    a, _ = p.parse_known_args(argv)
    steps, batch, episodes = (400, 128, 4) if a.quick else (3000, 256, 20)
    seeds = [a.seed + i for i in range(3)]
    res = sweep(ALPHAS, seeds, steps=steps, batch_size=batch, eval_episodes=episodes, behaviour=a.behaviour)
    behaviour = [cartpole.dataset_facts(cartpole.dataset(seed=s, behaviour=a.behaviour))["behaviour_return_mean"]
                 for s in seeds]
    for j, alpha in enumerate(ALPHAS):
        print(f"alpha {alpha:5.1f}: return {cartpole.mean_std(res['return'][:, j])}, peak q_max "
              f"{cartpole.mean_std(res['q_max'][:, j])}")
    print(f"behaviour   : return {cartpole.mean_std(behaviour)}")
    shape = u_shape(ALPHAS, res["return"])
    best = ALPHAS.index(shape["best_alpha"])
    noise = float(res["return"][:, best].std())
    print(f"best alpha {shape['best_alpha']} ({shape['best_return']:.1f}) vs the better end "
          f"{shape['ends_return']:.1f}: " + ("a U-shape" if shape["is_u"] else "no U-shape at this budget")
          + f" (gap {shape['best_return'] - shape['ends_return']:.1f}; std over seeds at the best alpha {noise:.1f})")

    from offline_rl import plotting

    fig, ax = plotting.new_figure(ncols=2)
    plotting.sweep(ax[0], ALPHAS, res["return"], xlabel="cql_alpha", ylabel="final return", logx=True,
                   title="return against conservatism", label="CQL")
    ax[0].axhline(np.mean(behaviour), ls="--", color="gray", label="behaviour")
    ax[0].legend(fontsize=8)
    plotting.sweep(ax[1], ALPHAS, res["q_max"], xlabel="cql_alpha", ylabel="peak q_max", logx=True,
                   title="how high Q went")
    path = plotting.save(fig, Path(a.out) / "alpha_sweep.png")
    from offline_rl.utils import write_json

    write_json(Path(a.out) / "sweep.json", {"alphas": ALPHAS, "seeds": seeds, "steps": steps, **res,
                                            "behaviour": a.behaviour,
                                            "behaviour_return": behaviour, "u_shape": shape})
    print(f"figure: {path}; numbers: {Path(a.out) / 'sweep.json'}")


if __name__ == "__main__":
    main()
