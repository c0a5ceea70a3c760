"""The weighted doubly robust estimate (Jiang & Li 2016; Thomas & Brunskill 2016): importance sampling with a
fitted Q as its control variate.

With the per-decision weights of `offline_rl.ope.importance_sampling`, normalised at each step,
w_{i,t} = rho_{i,t} / sum_j rho_{j,t} (and w_{i,-1} = 1 / n), a model Q of Q^pi and V(s) = sum_a pi(a|s) Q(s, a):

    V_WDR = sum_i sum_t gamma^t [ w_{i,t} (r_{i,t} - Q(s_{i,t}, a_{i,t})) + w_{i,t-1} V(s_{i,t}) ]

Read it as the model's answer, mean_i V(s_{i,0}), corrected step by step by the weighted surprise of the log,
r_t + gamma V(s_{t+1}) - Q(s_t, a_t). If Q is exactly Q^pi in a deterministic world the corrections are all 0
and the estimate is the model's, whatever the weights; if the weights are right the estimate is WIS's with a
smaller variance. An ended episode keeps its last weight, with reward, Q and V all 0 after its end.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from offline_rl.data import OfflineDataset
from offline_rl.ope.fqe import FittedQ, answers_at_rows, check_log
from offline_rl.ope.importance_sampling import check_behaviour_probs, episode_table, step_weights


@dataclass
class DREstimate:
    """The weighted doubly robust value, and the model-only value it starts from (mean_i V(s_{i,0}))."""

    value: float
    model_value: float
    n_episodes: int


def weighted_doubly_robust(target, behaviour_probs: torch.Tensor, dataset: OfflineDataset, gamma: float,
                           q_function: FittedQ) -> DREstimate:
    """V_WDR of the module docstring for a discrete `target`, the logged actions' behaviour probabilities (N,),
    and a fitted Q^pi (`fit_fqe(...).q_function`, or any FittedQ)."""
    check_log(dataset, "weighted_doubly_robust")
    if not dataset.discrete:
        raise ValueError("weighted_doubly_robust: discrete actions only (its weights are importance sampling's)")
    mu = check_behaviour_probs(behaviour_probs, dataset, "weighted_doubly_robust")
    pi = answers_at_rows(target, dataset, "weighted_doubly_robust")
    pi_logged = pi.gather(1, dataset.actions.view(-1, 1)).squeeze(1).double()
    rho = step_weights(pi_logged / mu, dataset)  # (E, T)
    total = rho.sum(0, keepdim=True)
    w = torch.where(total > 0, rho / total.clamp_min(1e-300), torch.zeros_like(rho))
    w_before = torch.cat([torch.full_like(w[:, :1], 1.0 / dataset.n_episodes), w[:, :-1]], dim=1)  # w_{i,t-1}
    with torch.no_grad():
        q_logged = q_function.q(dataset.observations, dataset.actions).double()
        v = q_function.value(dataset.observations, pi).double()
    discount = gamma ** dataset.timesteps.double()
    table = lambda x: episode_table(discount * x, dataset)  # noqa: E731 - gamma^t x_{i,t} as (E, T), 0 after the end
    r, q_t, v_t = table(dataset.rewards.double()), table(q_logged), table(v)
    value = (w * (r - q_t) + w_before * v_t).sum()
    model_value = v[dataset.episode_starts].mean()
    return DREstimate(value=float(value), model_value=float(model_value), n_episodes=dataset.n_episodes)


__all__ = ["DREstimate", "weighted_doubly_robust"]
