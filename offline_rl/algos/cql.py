"""Conservative Q-Learning for discrete actions (Kumar, Zhou, Tucker & Levine, 2020).

CQL is naive offline DQN (offline_rl.algos.naive_dqn) plus one term, and that is literally how this file
is written: `CQLAgent` is a `NaiveDQN` whose `loss` adds the penalty.

    L = L_td + cql_alpha * E_(s,a)~D [ logsumexp_a' Q(s, a') - Q(s, a) ]

`logsumexp` is a soft maximum over actions, so the penalty is large exactly when some action the data
did not take looks better than the one it did: the out-of-distribution values naive DQN's `max` feeds
on are pressed down, the values of what was actually done are not. Its gradient with respect to
Q(s, a') is softmax(Q(s, .))(a') - 1(a' = a): down on every action by its softmax weight, up on the
data's. It is >= 0 (logsumexp >= any single entry) and 0 only when the softmax puts all its mass on
the data's action, so with a large alpha the policy clings to the behaviour's own choices.

Unlike the naive agent's default, CQL uses a target network (Polyak-averaged) for y, and a smaller
learning rate. With `cql_alpha = 0` the loss is exactly naive DQN's with the same settings.

    agent = CQLAgent(obs_dim=4, n_actions=2, cql_alpha=1.0)
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import torch

from offline_rl.algos.config import make_config
from offline_rl.algos.heldout import heldout_losses
from offline_rl.algos.naive_dqn import NaiveDQN, NaiveDQNConfig, q_metrics
from offline_rl.data import Batch, DatasetSpec, OfflineDataset


@dataclass
class CQLConfig(NaiveDQNConfig):
    """Every hyper-parameter of discrete CQL: naive DQN's, other defaults, and the penalty's weight."""

    lr: float = 3e-4
    target_network: bool = True  # Polyak-averaged target for y
    cql_alpha: float = 1.0  # weight of the conservative penalty; 0 gives naive DQN (with these settings)


PRESETS: dict[str, dict[str, Any]] = {
    "naive": {"cql_alpha": 0.0},
    "strong": {"cql_alpha": 5.0},
    "course": {"target_tau": 0.1},  # the course's target rate (naive_dqn's "course" preset says why)
}


def cql_penalty(q_all: torch.Tensor, q_data: torch.Tensor) -> torch.Tensor:
    """mean_B( logsumexp_a Q(s, a) - Q(s, a_data) ): q_all (B, A), q_data (B,)."""
    return (torch.logsumexp(q_all, dim=-1) - q_data).mean()


class CQLAgent(NaiveDQN):
    """Discrete CQL: naive DQN's network, target and greedy policy; the loss gains `cql_alpha * penalty`."""

    Config = CQLConfig

    def losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """L_td and the penalty (with their graphs), and the metrics."""
        loss_td, q_all, q_data = self.td_loss(batch)
        return {"loss_td": loss_td, "loss_cql": cql_penalty(q_all, q_data), **q_metrics(q_all, q_data)}

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_td + alpha * penalty, and the metrics (loss terms detached)."""
        out = self.losses(batch)
        loss = out["loss_td"] + self.config.cql_alpha * out["loss_cql"]
        return loss, {"loss": loss.detach(), **{k: v.detach() for k, v in out.items()}}

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """CQL's losses on every transition of held-out episodes (`offline_rl.algos.heldout.heldout_losses`):
            heldout_loss_td  = mean ( Q(s, a) - r - gamma * (1 - terminal) * max_a' Q_target(s', a') )^2
            heldout_loss_cql = mean ( logsumexp_a' Q(s, a') - Q(s, a) )
            heldout_loss     = heldout_loss_td + cql_alpha * heldout_loss_cql   (the total it minimises)
        `heldout_key` stays naive DQN's `heldout_loss_td`, the Bellman error."""
        out = heldout_losses(self, dataset)
        return {**out, "heldout_loss": out["heldout_loss_td"] + self.config.cql_alpha * out["heldout_loss_cql"]}


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset=None, **overrides) -> CQLAgent:
    """The `offline-rl train cql` entry point (see offline_rl.algos)."""
    return CQLAgent.from_spec(spec, make_config(CQLConfig, preset, PRESETS, overrides, "cql"), device)
