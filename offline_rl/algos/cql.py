"""Conservative Q-Learning for discrete actions (Kumar, Zhou, Tucker & Levine, 2020).

The naive Bellman loss plus a penalty that pushes Q down on every action and up on the data's action:

    L = L_td + cql_alpha * E_(s,a)~D [ logsumexp_a' Q(s, a') - Q(s, a) ]

`logsumexp` is a soft maximum over actions, so the penalty is large exactly when some action the data
did not take looks better than the one it did: the out-of-distribution values naive DQN's `max` feeds
on are pressed down, the values of what was actually done are not: its gradient with respect to
Q(s, a') is softmax(Q(s, .))(a') - 1(a' = a), down on every action by its softmax weight, up on the
data's. It is >= 0 (logsumexp >= any single entry) and 0 only when the softmax puts all its mass on
the data's action, so with a large alpha the policy clings to the behaviour's own choices. With
`cql_alpha = 0` the loss is exactly naive DQN's (`offline_rl.algos.naive_dqn.bellman_loss`).

Unlike the naive agent, CQL uses a target network (Polyak-averaged) for y.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Any

import torch

from offline_rl.algos import make_config
from offline_rl.algos.naive_dqn import bellman_loss, make_adam, q_metrics
from offline_rl.data import Batch, DatasetSpec
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import DiscreteQ, polyak_update
from offline_rl.utils import get_device


@dataclass
class CQLConfig:
    """Every hyper-parameter of discrete CQL."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    gamma: float = 0.99
    batch_size: int = 256
    cql_alpha: float = 1.0  # weight of the conservative penalty; 0 gives naive DQN with a target network
    target_tau: float = 0.005  # Polyak rate of the target network
    normalize_obs: bool = True


PRESETS: dict[str, dict[str, Any]] = {
    "naive": {"cql_alpha": 0.0},
    "strong": {"cql_alpha": 5.0},
}


def cql_penalty(q_all: torch.Tensor, q_data: torch.Tensor) -> torch.Tensor:
    """mean_B( logsumexp_a Q(s, a) - Q(s, a_data) ): q_all (B, A), q_data (B,)."""
    return (torch.logsumexp(q_all, dim=-1) - q_data).mean()


class CQLAgent:
    """Discrete CQL: one Q-network, a Polyak target, greedy `argmax_a Q(s, a)` policy."""

    def __init__(self, spec: DatasetSpec, config: CQLConfig | None = None, device: str | torch.device = "cpu"):
        if not spec.discrete:
            raise ValueError("CQLAgent (discrete CQL) needs a discrete action space; this dataset's is continuous")
        self.config = config or CQLConfig()
        self.device = get_device(str(device))
        self.spec = spec
        self.obs_mean, self.obs_std = spec.obs_stats(self.device)
        if not self.config.normalize_obs:
            self.obs_mean, self.obs_std = torch.zeros_like(self.obs_mean), torch.ones_like(self.obs_std)
        self.q = DiscreteQ(spec.obs_dim, spec.n_actions, self.config.hidden).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.optimizer = make_adam(self.q.parameters(), self.config.lr)

    def _norm(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.obs_mean) / self.obs_std

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_td + alpha * penalty, and the metrics (loss terms detached)."""
        c = self.config
        loss_td, q_all, q_data = bellman_loss(self.q, self.q_target, self._norm(batch.observations), batch.actions,
                                              batch.rewards, self._norm(batch.next_observations),
                                              batch.terminations, c.gamma)
        loss_cql = cql_penalty(q_all, q_data)
        loss = loss_td + c.cql_alpha * loss_cql
        return loss, {"loss": loss.detach(), "loss_td": loss_td.detach(), "loss_cql": loss_cql.detach(),
                      **q_metrics(q_all, q_data)}

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        polyak_update(self.q_target, self.q, self.config.target_tau)
        return metrics

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) for raw (unnormalized) observations, no gradient."""
        with torch.no_grad():
            return self.q(self._norm(obs.to(self.device)))

    def policy(self) -> TorchPolicy:
        return TorchPolicy(lambda x: self.q(x).argmax(-1), self.device, self.obs_mean, self.obs_std)

    def state_dict(self) -> dict[str, Any]:
        return {"q": self.q.state_dict(), "q_target": self.q_target.state_dict(),
                "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.q.load_state_dict(state["q"])
        self.q_target.load_state_dict(state["q_target"])
        self.optimizer.load_state_dict(state["optimizer"])


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset=None, **overrides) -> CQLAgent:
    """The `offline-rl train cql` entry point (see offline_rl.algos)."""
    return CQLAgent(spec, make_config(CQLConfig, preset, PRESETS, overrides, "cql"), device)
