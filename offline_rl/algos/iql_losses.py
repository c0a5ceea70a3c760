"""The two pieces of Implicit Q-Learning that both action spaces share (offline_rl.algos.iql_discrete and
offline_rl.algos.iql_continuous): the expectile loss of V and the advantage weights of the policy.

    L2_tau(u) = |tau - 1(u < 0)| * u^2,          u = Q_target(s, a) - V(s)
    w(s, a)   = min(exp(beta * (Q_target(s, a) - V(s))), 100)
"""

from __future__ import annotations

import torch

EXP_ADV_MAX = 100.0  # the clip on advantage weights, as in the IQL paper


def expectile_loss(diff: torch.Tensor, tau: float) -> torch.Tensor:
    """mean(|tau - 1(u < 0)| * u^2) with u = Q - V: positive errors weigh tau, negative 1 - tau."""
    weight = torch.where(diff < 0, 1.0 - tau, tau)
    return (weight * diff.pow(2)).mean()


def advantage_weights(advantage: torch.Tensor, beta: float, max_weight: float = EXP_ADV_MAX) -> torch.Tensor:
    """exp(beta * A), detached (the policy loss must not move Q or V) and clipped at `max_weight`."""
    return torch.exp(beta * advantage.detach()).clamp(max=max_weight)
