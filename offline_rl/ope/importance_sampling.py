"""Per-decision (weighted) importance sampling: re-weight the log's rewards by how much more likely pi was to act so.

Episode i of the log took actions a_0, a_1, ... under the behaviour policy mu. The per-decision weight of its
step t is the product of the ratios of the steps up to t:

    rho_{i,t} = prod_{k <= t} pi(a_k | s_k) / mu(a_k | s_k)

Per-decision importance sampling (PDIS, Precup et al. 2000) is unbiased for V^pi when mu is right and mu > 0
wherever pi > 0:

    V_PDIS = (1 / n) sum_i sum_t gamma^t rho_{i,t} r_{i,t}

The weighted version (WIS) divides by the weights' mean at each step instead of by n, trading a bias of order
1/n for a much smaller variance (its weights at each step sum to one, so the estimate stays within the range of
the rewards):

    V_WIS = sum_t gamma^t sum_i w_{i,t} r_{i,t},     w_{i,t} = rho_{i,t} / sum_j rho_{j,t}

An episode that has ended keeps its last weight and earns reward 0 afterwards. Three things to read off it:
- **A deterministic (argmax) target**: pi(a | s) is 1 at the argmax and 0 elsewhere, so rho_{i,t} = 0 from the
  first step where episode i left the argmax, for ever after. On CartPole's 70%-random log an episode follows
  the argmax for about 1 / 0.35 ~ 3 steps: past a few steps no episode keeps a weight, and WIS sums the rewards
  of almost none (0/0 counts as 0 here: `alive_episodes` says how many kept a weight).
- **A softened target** (softmax of the scores at temperature T, `policy_from_agent(agent, temperature=T)`)
  keeps every weight above zero, at the price of evaluating a different, noisier policy than the one deployed.
- **The horizon**: the weights are products of t ratios, so their spread grows about exponentially with t. The
  effective sample size ESS_t = (sum_i rho_{i,t})^2 / sum_i rho_{i,t}^2 (n when all weights are equal, 1 when
  one episode carries them all) shows it falling step by step (`ess_by_step`).

A policy of the episode so far (`on_log`, offline_rl.ope.policy: the Decision Transformer) gives pi(a_k | h_k)
with the log's own history h_k, the one it would have had, had it taken the logged actions: the same weights,
exact for it too.

The behaviour policy is known for the collectors of `offline_rl.collect` (`collector_behaviour_probs`: the
random fraction plus the heuristic), or fitted by behaviour cloning on the log (`fitted_behaviour_probs`).
Importance sampling needs discrete actions here: a deterministic continuous policy puts density 0 on almost
every logged action, so its ratios are 0 or undefined; FQE evaluates it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np
import torch

from offline_rl import runs
from offline_rl.collect import HEURISTICS, OPPOSITE_ACTIONS
from offline_rl.data import OfflineDataset
from offline_rl.ope.fqe import answers_at_rows, check_log
from offline_rl.training import train
from offline_rl.utils import rng_state, set_rng_state


@dataclass
class ISEstimate:
    """Importance-sampling estimates of one policy's value from one log."""

    value: float  # per-decision weighted IS (WIS)
    ordinary: float  # per-decision IS with 1/n (unbiased; high variance)
    ess: float  # effective sample size of the whole-episode weights rho_{i, T_i}: (sum w)^2 / sum w^2
    alive_episodes: int  # episodes whose whole-episode weight is above 0
    n_episodes: int
    episode_weights: np.ndarray  # rho_{i, T_i}, (E,)
    ess_by_step: np.ndarray  # ESS_t for t = 0 .. T_max - 1
    ci_low: float = math.nan  # bootstrap over episodes (95%) of the WIS value; NaN without bootstrap
    ci_high: float = math.nan

    def summary(self) -> dict[str, Any]:
        return {"value": self.value, "ordinary": self.ordinary, "ess": self.ess, "alive_episodes": self.alive_episodes,
                "n_episodes": self.n_episodes, "ci_low": self.ci_low, "ci_high": self.ci_high}


def episode_table(values: torch.Tensor, dataset: OfflineDataset, fill: float = 0.0) -> torch.Tensor:
    """The per-transition `values` (N,) laid out as (E, T_max): row i holds episode i's steps, padded with `fill`."""
    table = torch.full((dataset.n_episodes, int(dataset.episode_lengths.max())), fill, dtype=values.dtype,
                       device=values.device)
    table[dataset.episode_ids, dataset.timesteps] = values
    return table


def step_weights(ratios: torch.Tensor, dataset: OfflineDataset) -> torch.Tensor:
    """rho_{i,t} = prod_{k <= t} ratio_{i,k} as (E, T_max), from the per-transition ratios pi/mu (N,); an ended
    episode keeps its last weight (its padded steps have ratio 1)."""
    return torch.cumprod(episode_table(ratios.double(), dataset, fill=1.0), dim=1)


def effective_sample_size(weights: torch.Tensor) -> torch.Tensor:
    """(sum_i w_i)^2 / sum_i w_i^2 along the first dimension; 0 where every weight is 0."""
    total, squares = weights.sum(0), weights.pow(2).sum(0)
    return torch.where(squares > 0, total.pow(2) / squares.clamp_min(1e-300), torch.zeros_like(total))


def pdis_values(weights: torch.Tensor, discounted_rewards: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(WIS, ordinary PDIS) from rho (..., E, T) and gamma^t r_{i,t} (..., E, T): the module docstring's sums.
    At a step where every weight is 0, WIS adds 0 (no episode says anything about pi there)."""
    n = weights.shape[-2]
    total = weights.sum(-2, keepdim=True)
    normalised = torch.where(total > 0, weights / total.clamp_min(1e-300), torch.zeros_like(weights))
    wis = (normalised * discounted_rewards).sum((-2, -1))
    ordinary = (weights * discounted_rewards).sum((-2, -1)) / n
    return wis, ordinary


def check_behaviour_probs(behaviour_probs: torch.Tensor, dataset: OfflineDataset, where: str) -> torch.Tensor:
    """mu(a_t | s_t) as (N,) float64 on the log's device; a ValueError unless there is one per transition in (0, 1]."""
    mu = torch.as_tensor(behaviour_probs, dtype=torch.float64, device=dataset.device).view(-1)
    if mu.shape[0] != len(dataset):
        raise ValueError(f"{where}: behaviour_probs has {mu.shape[0]} entries, the log {len(dataset)} "
                         "transitions; give mu(a_t | s_t) of every logged action")
    if not bool(torch.isfinite(mu).all()) or bool((mu <= 0).any()) or bool((mu > 1).any()):
        raise ValueError(f"{where}: behaviour_probs must lie in (0, 1]: the behaviour took every logged "
                         "action, so its probability cannot be 0 (clip a fitted one, e.g. min_prob)")
    return mu


def per_decision_wis(target: Any, behaviour_probs: torch.Tensor, dataset: OfflineDataset, gamma: float,
                     bootstrap: int = 0, seed: int = 0) -> ISEstimate:
    """Per-decision weighted importance sampling of `target` (a discrete TargetPolicy) on the log.

    `behaviour_probs` (N,): mu(a_t | s_t) of each logged action (`collector_behaviour_probs`,
    `fitted_behaviour_probs`). `bootstrap` > 0 adds a 95% interval by resampling the episodes.
    """
    check_log(dataset, "per_decision_wis")
    if not dataset.discrete:
        raise ValueError("per_decision_wis: importance sampling needs discrete actions here (a deterministic "
                         "continuous policy has density 0 at almost every logged action); use FQE (fit_fqe)")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"per_decision_wis: gamma must be in [0, 1], got {gamma}")
    mu = check_behaviour_probs(behaviour_probs, dataset, "per_decision_wis")
    pi = answers_at_rows(target, dataset, "per_decision_wis")
    pi_logged = pi.gather(1, dataset.actions.view(-1, 1)).squeeze(1).double()
    weights = step_weights(pi_logged / mu, dataset)  # (E, T)
    discounts = gamma ** dataset.timesteps.double()
    discounted_rewards = episode_table(discounts * dataset.rewards.double(), dataset)
    wis, ordinary = pdis_values(weights, discounted_rewards)
    final = weights[:, -1]
    low, high = math.nan, math.nan
    if bootstrap > 0:
        low, high = bootstrap_wis(weights, discounted_rewards, bootstrap, seed)
    return ISEstimate(value=float(wis), ordinary=float(ordinary), ess=float(effective_sample_size(final)),
                      alive_episodes=int((final > 0).sum()), n_episodes=dataset.n_episodes,
                      episode_weights=final.cpu().numpy(), ess_by_step=effective_sample_size(weights).cpu().numpy(),
                      ci_low=low, ci_high=high)


def bootstrap_wis(weights: torch.Tensor, discounted_rewards: torch.Tensor, resamples: int, seed: int = 0,
                  chunk: int = 32) -> tuple[float, float]:
    """The 95% percentile interval of WIS over `resamples` resamplings of the episodes (with replacement), a
    `chunk` of resamples at a time as one (chunk, E, T) tensor."""
    n = weights.shape[0]
    g = torch.Generator().manual_seed(seed)
    values = []
    for start in range(0, resamples, chunk):
        idx = torch.randint(n, (min(chunk, resamples - start), n), generator=g).to(weights.device)
        values.append(pdis_values(weights[idx], discounted_rewards[idx])[0])
    means = torch.cat(values).cpu().numpy()
    low, high = np.quantile(means, [0.025, 0.975])
    return float(low), float(high)


# ---------------------------------------------------------------------- the behaviour policy
def collector_behaviour_probs(dataset: OfflineDataset,
                              heuristic: Callable[[np.ndarray, np.random.Generator], int] | None = None
                              ) -> torch.Tensor:
    """mu(a_t | s_t) of every logged action, exactly, for a log of `offline_rl.collect` (its metadata names the
    behaviour): with A actions and the heuristic's action h(s),

        "mixed" (and any other name with a `heuristic`): mu(a | s) = f / A + (1 - f) [a = h(s)],  f = random_fraction
        "random": 1 / A;  "heuristic": [a = h(s)];
        "misleading": mu(a | s) = w [a = opposite(h(s))] + (1 - w) [a = h(s)],  w = wrong_fraction.

    `heuristic(obs, rng) -> action` must be deterministic (CartPole's is); default: the collector's for the
    log's env (`offline_rl.collect.HEURISTICS`). Returns (N,) float64 on the log's device.
    """
    meta = dataset.metadata
    behaviour = meta.get("behaviour_policy")
    if behaviour is None or not dataset.discrete:
        raise ValueError("collector_behaviour_probs: this log does not say which collector wrote it (no "
                         "metadata['behaviour_policy'] for discrete actions); fit the behaviour instead "
                         "(fitted_behaviour_probs)")
    n_actions = int(dataset.n_actions)
    actions = dataset.actions.cpu().numpy()
    if behaviour == "random":
        return torch.full((len(dataset),), 1.0 / n_actions, dtype=torch.float64, device=dataset.device)
    env_id = meta.get("env_id")
    if heuristic is None:
        if behaviour not in ("mixed", "heuristic", "misleading") or env_id not in HEURISTICS:
            raise ValueError(f"collector_behaviour_probs: no known heuristic for behaviour '{behaviour}' on {env_id}; "
                             "pass heuristic=(obs, rng) -> action, the one the collector used")
        if env_id != "CartPole-v1":
            raise ValueError(f"collector_behaviour_probs: {env_id}'s heuristic draws among several moves, so its "
                             "probabilities are not 0/1; fit the behaviour instead (fitted_behaviour_probs)")
        heuristic = HEURISTICS[env_id]
    rng = np.random.default_rng(0)  # unused by a deterministic heuristic
    obs = dataset.observations.cpu().numpy()
    chosen = np.fromiter((heuristic(o, rng) for o in obs), dtype=np.int64, count=len(obs))
    is_heuristic = (actions == chosen).astype(np.float64)
    if behaviour == "misleading":
        wrong = float(meta.get("wrong_fraction", 0.6))
        opposite = np.array([OPPOSITE_ACTIONS[env_id](int(h)) for h in chosen]) if env_id in OPPOSITE_ACTIONS \
            else None
        if opposite is None:
            raise ValueError(f"collector_behaviour_probs: no opposite action is known for {env_id}")
        mu = wrong * (actions == opposite) + (1.0 - wrong) * is_heuristic
    else:
        if behaviour != "heuristic" and "random_fraction" not in meta:
            raise ValueError(f"collector_behaviour_probs: the log (behaviour '{behaviour}') does not record its "
                             "random_fraction (one per log); fit the behaviour instead (fitted_behaviour_probs)")
        f = 0.0 if behaviour == "heuristic" else float(meta["random_fraction"])
        mu = f / n_actions + (1.0 - f) * is_heuristic
    return torch.as_tensor(mu, dtype=torch.float64, device=dataset.device)


def fitted_behaviour_probs(dataset: OfflineDataset, steps: int = 2000, seed: int = 0, min_prob: float = 1e-3,
                           progress: bool = False, **bc_overrides: Any) -> tuple[torch.Tensor, Any]:
    """(mu(a_t | s_t) of every logged action, clipped to >= `min_prob`; the BC agent) with mu fitted by behaviour
    cloning (`offline_rl.algos.bc`, its defaults and `bc_overrides`) on the log, `steps` updates, seeded.

    Fitted and read on the same episodes, mu can be too confident on the logged actions (the ratios pi/mu
    then come out too small); the clip keeps a never-predicted action from dividing by ~0.
    """
    if not dataset.discrete:
        raise ValueError("fitted_behaviour_probs: discrete actions only (see per_decision_wis)")
    caller_rng = rng_state()  # built (seeded) as `offline-rl train bc` builds it; the caller's RNGs stay as they were
    agent, sampler = runs.build("bc", dataset, seed, overrides=bc_overrides)
    set_rng_state(caller_rng)
    train(agent, sampler, steps, seed=seed, progress=progress)
    agent.actor.eval()
    with torch.no_grad():
        log_mu = agent.actor.log_prob(agent.normalizer(dataset.observations), dataset.actions)
    return log_mu.double().exp().clamp(min_prob, 1.0), agent


def followed_argmax(target: Any, dataset: OfflineDataset) -> torch.Tensor:
    """(E,) bool: True for each episode whose every logged action is the target's most likely one. Under a
    deterministic (argmax) target these are the only episodes whose weight rho_{i, T_i} is not 0."""
    pi = answers_at_rows(target, dataset, "followed_argmax")
    on_argmax = (pi.argmax(-1) == dataset.actions).double()
    return episode_table(on_argmax, dataset, fill=1.0).prod(1) > 0


__all__ = ["ISEstimate", "bootstrap_wis", "check_behaviour_probs", "collector_behaviour_probs",
           "effective_sample_size", "episode_table", "fitted_behaviour_probs", "followed_argmax", "pdis_values",
           "per_decision_wis", "step_weights"]
