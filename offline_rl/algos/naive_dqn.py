"""Naive offline DQN: ordinary Q-learning on a frozen dataset, which is exactly what goes wrong.

    y(s, a)  = r + gamma * max_a' Q(s', a') * (1 - terminal)          (no gradient through y)
    L_td     = E_(s,a,r,s')~D [ (Q(s, a) - y)^2 ]

Online, an overestimated Q(s', a') gets corrected: the agent tries a', sees the real outcome and
lowers it. Offline nobody ever tries a' when a' is missing from the data, so `max_a'` keeps picking
the actions whose values are most wrong upwards and the error is bootstrapped back into every state:
Q climbs past anything the environment can pay (with reward 1 per step, 1 / (1 - gamma)).

By default there is no target network (as in the episode): y is computed with the very network being
trained, which makes the feedback loop tighter. `target_network=True` adds a Polyak-averaged copy.

`bellman_loss` is shared with CQL (offline_rl.algos.cql), whose loss with `cql_alpha = 0` is this one.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn

from offline_rl.algos import make_config
from offline_rl.data import Batch, DatasetSpec
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import DiscreteQ, polyak_update
from offline_rl.utils import get_device


@dataclass
class NaiveDQNConfig:
    """Every hyper-parameter of naive offline DQN."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    gamma: float = 0.99
    batch_size: int = 256
    target_network: bool = False  # off, as in the episode: y uses the online network itself
    target_tau: float = 0.005  # Polyak rate of the target network, when there is one
    normalize_obs: bool = True  # (s - mean) / std with the dataset's statistics, in training and acting


PRESETS: dict[str, dict[str, Any]] = {
    "target": {"target_network": True},
}


def td_target(q_next: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """y = r + gamma * max_a' Q(s', a') * (1 - terminal), detached. q_next: (B, A)."""
    return (rewards + gamma * (1.0 - terminations) * q_next.max(-1).values).detach()


def bellman_loss(q: nn.Module, q_target: nn.Module | None, obs: torch.Tensor, actions: torch.Tensor,
                 rewards: torch.Tensor, next_obs: torch.Tensor, terminations: torch.Tensor,
                 gamma: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(L_td, Q(s, .) of shape (B, A), Q(s, a_data) of shape (B,)).

    Without a target network, s and s' go through the network in one forward pass (one set of kernels
    instead of two); Q(s', .) is then detached, so the gradient is still that of the TD loss.
    """
    B = obs.shape[0]
    if q_target is None:
        q_both = q(torch.cat([obs, next_obs]))
        q_all, q_next = q_both[:B], q_both[B:].detach()
    else:
        q_all = q(obs)
        with torch.no_grad():
            q_next = q_target(next_obs)
    y = td_target(q_next, rewards, terminations, gamma)
    q_data = q_all.gather(1, actions.view(-1, 1)).squeeze(1)
    return (q_data - y).pow(2).mean(), q_all, q_data


def q_metrics(q_all: torch.Tensor, q_data: torch.Tensor) -> dict[str, torch.Tensor]:
    """What a learner watches, as 0-d tensors: Q at the data's actions, the extremes over every action,
    V(s) = max_a Q(s, a) (what the greedy policy believes it gets) and the advantage of the data's action."""
    q_all, q_data = q_all.detach(), q_data.detach()
    v = q_all.max(-1).values
    return {"q_mean": q_data.mean(), "q_max": q_all.max(), "q_min": q_all.min(), "v_mean": v.mean(),
            "adv_mean": (q_data - v).mean()}


def make_adam(params, lr: float) -> torch.optim.Adam:
    """Adam with the fused kernel (one kernel for all parameters; it works on CPU and CUDA in torch 2.13)."""
    try:
        return torch.optim.Adam(params, lr=lr, fused=True)
    except (RuntimeError, TypeError):  # older torch without a fused CPU kernel
        return torch.optim.Adam(params, lr=lr)


class NaiveDQN:
    """DQN trained only on the dataset's transitions; greedy `argmax_a Q(s, a)` policy."""

    def __init__(self, spec: DatasetSpec, config: NaiveDQNConfig | None = None, device: str | torch.device = "cpu"):
        if not spec.discrete:
            raise ValueError("NaiveDQN needs a discrete action space; this dataset's actions are continuous")
        self.config = config or NaiveDQNConfig()
        self.device = get_device(str(device))
        self.spec = spec
        self.obs_mean, self.obs_std = spec.obs_stats(self.device)
        if not self.config.normalize_obs:
            self.obs_mean, self.obs_std = torch.zeros_like(self.obs_mean), torch.ones_like(self.obs_std)
        self.q = DiscreteQ(spec.obs_dim, spec.n_actions, self.config.hidden).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False) if self.config.target_network else None
        self.optimizer = make_adam(self.q.parameters(), self.config.lr)

    def _norm(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        c = self.config
        loss, q_all, q_data = bellman_loss(self.q, self.q_target, self._norm(batch.observations), batch.actions,
                                           batch.rewards, self._norm(batch.next_observations),
                                           batch.terminations, c.gamma)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.q_target is not None:
            polyak_update(self.q_target, self.q, c.target_tau)
        return {"loss_td": loss.detach(), **q_metrics(q_all, q_data)}

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) for raw (unnormalized) observations, no gradient."""
        with torch.no_grad():
            return self.q(self._norm(obs.to(self.device)))

    def policy(self) -> TorchPolicy:
        return TorchPolicy(lambda x: self.q(x).argmax(-1), self.device, self.obs_mean, self.obs_std)

    def state_dict(self) -> dict[str, Any]:
        return {"q": self.q.state_dict(), "optimizer": self.optimizer.state_dict(),
                "q_target": self.q_target.state_dict() if self.q_target is not None else None}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.optimizer.load_state_dict(state["optimizer"])
        if self.q_target is not None:
            self.q_target.load_state_dict(state["q_target"])


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset=None, **overrides) -> NaiveDQN:
    """The `offline-rl train naive-dqn` entry point (see offline_rl.algos)."""
    return NaiveDQN(spec, make_config(NaiveDQNConfig, preset, PRESETS, overrides, "naive-dqn"), device)
