"""Exercise 4's experiment: fitted Q evaluation (offline_rl.ope.fqe) with the learner's `fqe_target`, on CartPole's
70/30 log, for three policies whose true order is known; their estimates beside their measured online values.

The policies: the collector's heuristic (it balances the pole for the whole 500 steps), the log's own behaviour
policy (70% random actions, else the heuristic's: about 40 steps; the control, whose value the log's own discounted
returns also give) and the uniformly random policy (about 20 steps). FQE estimates V^pi(s0) with gamma 0.99, so
each estimate is set beside the online *discounted* return, sum_t gamma^t r_t = (1 - gamma^L) / (1 - gamma) for an
episode of L steps, and the undiscounted return. Full run: 3 seeds (log and FQE), FQE_FULL; `--quick`: 1 seed,
FQE_QUICK. Writes `fqe_estimates.png` and `summary.json`.
"""

from __future__ import annotations

from pathlib import Path
from typing import Callable, Sequence

import numpy as np
import torch

from offline_rl import plotting
from offline_rl.course import cartpole
from offline_rl.course.exercise_runs import exercise_args
from offline_rl.evaluation import evaluate
from offline_rl.ope import DiscretePolicy, FQEConfig, FQEEstimate, fit_fqe, greedy_probs
from offline_rl.ope.policy import SampledActions
from offline_rl.utils import configure_threads, write_json

GAMMA = 0.99
DATA = dict(episodes=100, random_fraction=0.7)  # the newsletter's 70/30 mix: both actions common in every state
FQE_FULL = dict(steps=6000, target_tau=0.05, lr=1e-3, hidden=(64, 64), batch_size=256)
FQE_QUICK = dict(steps=1500, target_tau=0.05, lr=1e-3, hidden=(64, 64), batch_size=256)
FULL = dict(seeds=3, eval_episodes=20)
QUICK = dict(seeds=1, eval_episodes=5)
DEFAULT_OUT = Path("results") / "exercise_04"

# fqe_target(q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards, terminations, gamma)
# -> the (B,) target y (the learner's function; offline_rl.ope.fit_fqe calls it with these keywords)
FQETarget = Callable[..., torch.Tensor]


def _heuristic(obs: torch.Tensor) -> torch.Tensor:
    return greedy_probs(obs[:, 2] + 0.5 * obs[:, 3] > 0, 2)  # offline_rl.collect.cartpole_heuristic, batched


def _behaviour(obs: torch.Tensor) -> torch.Tensor:
    """The log's own policy: a random action with probability 0.7 (each 0.35), else the heuristic's."""
    f = DATA["random_fraction"]
    return f / 2 + (1 - f) * _heuristic(obs)


def _uniform(obs: torch.Tensor) -> torch.Tensor:
    return torch.full((obs.shape[0], 2), 0.5, device=obs.device)


def policies() -> dict[str, DiscretePolicy]:
    """The three evaluated policies, best first (their true order, which the online check measures)."""
    return {"heuristic": DiscretePolicy(_heuristic, 2, "heuristic"),
            "behaviour": DiscretePolicy(_behaviour, 2, "behaviour"),
            "random": DiscretePolicy(_uniform, 2, "random")}


def log(seed: int):
    """The seed's CartPole log (the collector's 70/30 mix), which none of the three policies wrote."""
    return cartpole.dataset(seed=seed, **DATA)


def estimate(fqe_target: FQETarget, policy: DiscretePolicy, seed: int, fqe: dict | None = None,
             progress: bool = False) -> FQEEstimate:
    """FQE of `policy` on the seed's log with the learner's target (`fit_fqe(target_fn=fqe_target)`)."""
    config = FQEConfig(gamma=GAMMA, seed=seed, bootstrap=200, **(fqe or FQE_FULL))
    return fit_fqe(policy, log(seed), config, progress=progress, target_fn=fqe_target)


def online_values(policy: DiscretePolicy, episodes: int, seed: int) -> dict[str, float]:
    """The policy's measured values in CartPole itself (the simulator luxury the estimate must do without):
    mean return and mean discounted return (1 - gamma^L) / (1 - gamma) over `episodes` seeded episodes."""
    res = evaluate(SampledActions(policy, seed=seed), cartpole.ENV_ID, episodes=episodes,
                   num_envs=min(8, episodes), seed=10_000 + seed)
    discounted = (1.0 - GAMMA ** res.lengths.astype(np.float64)) / (1.0 - GAMMA)  # reward 1 per step
    return {"return": float(res.returns.mean()), "discounted_return": float(discounted.mean())}


def main(fqe_target: FQETarget, argv: Sequence[str] | None = None) -> None:
    """FQE with the learner's target for the three policies, beside their online values; the figure and record."""
    a = exercise_args(4, "Exercise 4: FQE's target", DEFAULT_OUT, argv)
    configure_threads()
    budget, fqe = (QUICK, FQE_QUICK) if a.quick else (FULL, FQE_FULL)
    seeds = [a.seed + i for i in range(budget["seeds"])]
    rows: dict[str, dict[str, list[float]]] = {}
    for name, policy in policies().items():
        ests = [estimate(fqe_target, policy, s, fqe, progress=True) for s in seeds]
        online = [online_values(policy, budget["eval_episodes"], s) for s in seeds]
        rows[name] = {"fqe": [e.value for e in ests], "ci_low": [e.ci_low for e in ests],
                      "ci_high": [e.ci_high for e in ests], "final_td_loss": [e.final_td_loss for e in ests],
                      "online_discounted": [o["discounted_return"] for o in online],
                      "online_return": [o["return"] for o in online]}
        print(f"{name:10s} FQE {cartpole.mean_pm_std(rows[name]['fqe'])}  online discounted "
              f"{cartpole.mean_pm_std(rows[name]['online_discounted'])}  (return "
              f"{cartpole.mean_pm_std(rows[name]['online_return'])})")
    by_fqe = sorted(rows, key=lambda n: -np.mean(rows[n]["fqe"]))
    by_online = sorted(rows, key=lambda n: -np.mean(rows[n]["online_discounted"]))
    print(f"order by FQE: {' > '.join(by_fqe)};  true order (online): {' > '.join(by_online)}"
          f"{'  (the same)' if by_fqe == by_online else '  (NOT the same)'}")

    values, colors = {}, {}
    for name in rows:  # each policy's estimate beside its online value, in one colour per kind
        for key, kind, color in (("fqe", "FQE", "C0"), ("online_discounted", "online", "gray")):
            values[f"{name}\n{kind}"] = rows[name][key]
            colors[f"{name}\n{kind}"] = color
    fig, ax = plotting.new_figure(width=6.5)
    plotting.bars(ax, values, ylabel="value from the start state (gamma 0.99)",
                  title="FQE with your target vs the online discounted return",
                  hlines={"1/(1-gamma)": 1.0 / (1.0 - GAMMA)}, colors=colors)
    path = plotting.save(fig, Path(a.out) / "fqe_estimates.png")
    print(f"figure: {path}")
    record = Path(a.out) / "summary.json"
    write_json(record, {"quick": a.quick, "seeds": seeds, "data": DATA, "fqe": {k: list(v) if isinstance(v, tuple)
                                                                                else v for k, v in fqe.items()},
                        "gamma": GAMMA, "policies": rows, "order_by_fqe": by_fqe, "order_online": by_online})
    print(f"numbers: {record}")
