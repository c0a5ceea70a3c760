"""Exercise 2's experiment: the learner's CQL run (`train_and_evaluate`) for every cql_alpha in ALPHAS and every
seed, in worker processes; BC and filtered BC (%BC, the best quarter of the episodes) on the same data, seeds and
budget as the controls (`imitation`); the learner's `u_shape` verdict; the claims that the best alpha (read from
the online returns) and the offline choice beat BC and %BC, with three verdicts; the table, the figure
(`alpha_sweep.png`) and the numbers (`sweep.json`, which `offline-rl check 2` compares with the solution's record,
bench/results/ex2_sweep.json).

The design: the weak behaviour's CartPole log (DATA, 100 episodes per seed), CQL at target rate 0.1 (CQL), 5 seeds
of 3000 steps (FULL); `--quick`: 3 seeds of 400 steps (QUICK).
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from offline_rl import plotting
from offline_rl.course import REPO_ROOT, cartpole
from offline_rl.course.exercise_runs import exercise_args, file_function, imitation
from offline_rl.parallel import run_parallel
from offline_rl.utils import write_json

ALPHAS = [0.0, 0.3, 1.0, 3.0, 10.0, 30.0, 100.0]
SEEDS = 5
DATA = {"behaviour": "weak", "random_fraction": 0.1}  # the poor heuristic, 10% random actions, 100 episodes
# A target network fast enough for Q to converge within the budget: at Polyak rate tau, value propagates with a time
# constant of 1 / (tau (1 - gamma)) steps, 1000 at tau = 0.1 (3 of them in 3000 steps), 20,000 at CQL's default
# 0.005 (where Q cannot pass about 14 in 3000 steps, whatever alpha: no over-estimation could show).
CQL = {"target_tau": 0.1}  # CQL's defaults otherwise (Adam 3e-4)
FULL = dict(steps=3000, batch_size=256, eval_episodes=20)
QUICK = dict(steps=400, batch_size=128, eval_episodes=4)
DEFAULT_OUT = Path("results") / "exercise_02"
RECORD = REPO_ROOT / "bench" / "results" / "ex2_sweep.json"  # the solution's full sweep

# train_and_evaluate(alpha, seed, steps, batch_size, eval_episodes) -> {"return", "q_max"} (the learner's)
TrainAndEvaluate = Callable[..., dict]
# u_shape(alphas, returns (seeds, alphas)) -> {"best_alpha", ..., "is_u"} (the learner's)
UShape = Callable[[Sequence[float], np.ndarray], dict]


def bc_returns(seeds, steps: int, batch_size: int, eval_episodes: int) -> dict[str, list[float]]:
    """The controls: BC and %BC on the same data and budget (raw observations, as lesson 6's), the final greedy
    return per seed: {"BC": [...], "%BC": [...]}. A conservatism that only copies the data's majority action gets
    BC's; %BC clones the best quarter of the episodes."""
    return imitation.imitation_returns(seeds, steps, DATA, batch_size, eval_episodes)


def sweep(train_and_evaluate: TrainAndEvaluate, alphas, seeds, workers: int | None = None,
          **kwargs) -> dict[str, np.ndarray]:
    """The learner's train_and_evaluate for every (seed, alpha), one worker process per core (each loads the
    learner's file again): {"return": array (seeds, alphas), "q_max": array (seeds, alphas)}."""
    jobs = [dict(**file_function(train_and_evaluate), alpha=a, seed=s, **kwargs) for s in seeds for a in alphas]
    cells = run_parallel(cartpole.call_file_function, jobs, workers=workers, desc="alpha x seed")
    grid = np.array(cells, dtype=object).reshape(len(seeds), len(alphas))
    return {k: np.array([[cell[k] for cell in row] for row in grid], dtype=np.float64) for k in ("return", "q_max")}


def plot_sweep(alphas, res: dict[str, np.ndarray], behaviour, path, bc=None, filtered_bc=None) -> Path:
    """Final return and peak q_max against alpha: the seed mean as a line, every seed as a dot. Q on a log axis
    with the ceiling 1/(1 - gamma) = 100: a linear axis would magnify differences of a few tenths."""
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
    if filtered_bc is not None:
        ax[0].axhline(np.mean(filtered_bc), ls="-.", color="C5", label="%BC, same data (mean)")
    ax[1].axhline(cartpole.Q_POSSIBLE_MAX, ls="--", color="k", label="1/(1-gamma) = 100")
    ax[1].set_yscale("log")
    ax[0].set_ylim(0, 520)
    ax[0].set_title("return against conservatism")
    ax[1].set_title("how high Q went")
    for k in range(2):  # below the panels: the dots may fill any corner
        ax[k].legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=3)
    return plotting.save(fig, path)


def offline_pick(alphas: Sequence[float], returns: np.ndarray, q_max: np.ndarray,
                 bound: float = cartpole.Q_POSSIBLE_MAX) -> dict:
    """The alpha a learner without a simulator can choose: the least conservative one whose Q stays within what the
    rewards allow (peak q_max <= 1/(1 - gamma), lessons 1-2's warning sign), chosen on the seeds' mean peak q_max
    (the largest alpha when none stays within); with, as its online check, its true return per seed and the regret
    against each seed's best alpha. `returns` and `q_max`: (seeds, alphas). Read from Q alone, it can point the
    wrong way where a grounded Q goes with a poor policy (lesson 2's misleading data: alpha 10 keeps Q at 17-32
    and returns 78, alpha 0 overshoots and returns 390)."""
    mean_q = np.asarray(q_max, dtype=np.float64).mean(0)
    within = [j for j in range(len(alphas)) if mean_q[j] <= bound]
    j = within[0] if within else len(alphas) - 1
    returns = np.asarray(returns, dtype=np.float64)
    regret = returns.max(1) - returns[:, j]
    return {"alpha": float(alphas[j]), "criterion": f"the smallest alpha whose mean peak q_max <= {bound:g}",
            "returns": returns[:, j].tolist(), "regret_per_seed": regret.tolist(), "regret_mean": float(regret.mean()),
            "online_best_alpha": float(alphas[int(returns.mean(0).argmax())])}


def claims_of(best_alpha: float, best: Sequence[float], pick: dict, imitators: dict[str, list[float]],
              quick: bool) -> imitation.ExerciseClaims:
    """The claims against imitation, paired by seed (every run of seed k on seed k's log, evaluated on the same
    episodes): the best alpha (read from the online returns, so its lead carries the winner's curse) and the offline
    choice (`offline_pick`) each beat BC and %BC."""
    out = imitation.ExerciseClaims(RECORD, quick)
    print("claims (paired by seed; a quick run shows the solution's full-run verdict beside each):")
    for label, name in (("BC", "bc"), ("%BC", "filtered_bc")):
        out.beats(f"best_alpha_beats_{name}", best, imitators[label],
                  f"return of the best alpha by online return ({best_alpha:g}) vs {label} on the same data and budget")
    for label, name in (("BC", "bc"), ("%BC", "filtered_bc")):
        out.beats(f"offline_pick_beats_{name}", pick["returns"], imitators[label],
                  f"return of the offline choice (alpha {pick['alpha']:g}) vs {label} on the same data and budget")
    return out


def main(train_and_evaluate: TrainAndEvaluate, u_shape: UShape, argv: Sequence[str] | None = None) -> None:
    """The sweep with the learner's train_and_evaluate, BC and %BC, the learner's u_shape verdict, the claims against
    imitation, sweep.json, the figure."""
    a = exercise_args(2, "Exercise 2: the cql_alpha sweep and its U-shape", DEFAULT_OUT, argv)
    budget = QUICK if a.quick else FULL
    seeds = [a.seed + i for i in range(3 if a.quick else SEEDS)]
    # Both functions once, tiny, before the worker processes start: a stub stops here in seconds, with its message
    # (in the workers it would stop only after every job had failed). Their results are not used.
    train_and_evaluate(ALPHAS[0], seed=seeds[0], steps=1, batch_size=2, eval_episodes=1)
    u_shape(ALPHAS, np.zeros((len(seeds), len(ALPHAS))))
    res = sweep(train_and_evaluate, ALPHAS, seeds, **budget)
    behaviour = [cartpole.dataset_facts(cartpole.dataset(seed=s, **DATA))["behaviour_return_mean"] for s in seeds]
    for j, alpha in enumerate(ALPHAS):
        print(f"alpha {alpha:5.1f}: return {cartpole.mean_pm_std(res['return'][:, j])}, peak q_max "
              f"{cartpole.mean_pm_std(res['q_max'][:, j])}")
    print(f"behaviour   : return {cartpole.mean_pm_std(behaviour)}")
    imitators = bc_returns(seeds, **budget)
    bc, filtered_bc = imitators["BC"], imitators["%BC"]
    kept = imitation.filtered_bc_kept(seeds, DATA)
    print(f"BC          : return {cartpole.mean_pm_std(bc)}")
    print(f"%BC         : return {cartpole.mean_pm_std(filtered_bc)} ({imitation.kept_text(kept)})")
    shape = u_shape(ALPHAS, res["return"])
    print(f"best alpha {shape['best_alpha']} (return {shape['best_return']:.1f}); below it at alpha {ALPHAS[0]} "
          f"by {shape['left_gap']:.1f} +- {shape['left_spread']:.1f} and at alpha {ALPHAS[-1]} by "
          f"{shape['right_gap']:.1f} +- {shape['right_spread']:.1f} (mean +- std over seeds of the per-seed gaps): "
          + ("a U-shape" if shape["is_u"] else "no U-shape beyond the seed spread"))
    # The best alpha above is read from online returns (a simulator luxury, and its comparison with BC carries the
    # winner's curse). The choice the log alone allows, with those returns as its check:
    pick = offline_pick(ALPHAS, res["return"], res["q_max"])
    print(f"offline choice ({pick['criterion']}): alpha {pick['alpha']:g}, return "
          f"{cartpole.mean_pm_std(pick['returns'])}; online check: {pick['regret_mean']:.1f} below each seed's best "
          f"alpha on average (per seed {np.round(pick['regret_per_seed'], 1).tolist()}); the best alpha by online "
          f"return was {pick['online_best_alpha']:g}")
    best = res["return"][:, ALPHAS.index(shape["best_alpha"])]
    verdicts = claims_of(shape["best_alpha"], best, pick, imitators, a.quick)
    print(verdicts.summary_line())

    out = Path(a.out)
    write_json(out / "sweep.json", {"alphas": ALPHAS, "seeds": seeds, **budget, **res, "data": DATA, "cql": CQL,
                                    "behaviour_return": behaviour, "bc_return": bc, "filtered_bc_return": filtered_bc,
                                    "top_fraction": imitation.TOP_FRACTION, "filtered_bc_kept": kept,
                                    "u_shape": shape, "offline_pick": pick, **verdicts.fields(), "quick": a.quick})
    path = plot_sweep(ALPHAS, res, behaviour, out / "alpha_sweep.png", bc, filtered_bc)  # the numbers first
    print(f"figure: {path}; numbers: {out / 'sweep.json'}")

