"""Naive offline DQN: ordinary Q-learning on a frozen dataset, which is exactly what goes wrong.

    y(s, a)  = r + gamma * max_a' Q(s', a') * (1 - terminal)          (no gradient through y)
    L_td     = E_(s,a,r,s')~D [ (Q(s, a) - y)^2 ]

Online, an overestimated Q(s', a') gets corrected: the agent tries a', sees the real outcome and
lowers it. Offline nobody ever tries a' when a' is missing from the data, so `max_a'` keeps picking
the actions whose values are most wrong upwards and the error is bootstrapped back into every state:
Q climbs past anything the environment can pay (with reward 1 per step, 1 / (1 - gamma)).

By default there is no target network (as in the newsletter's sketch): y is computed with the very network being
trained, which makes the feedback loop tighter. `target_network=True` adds a Polyak-averaged copy.

CQL (offline_rl.algos.cql) is this agent with one more term in `loss`.

    agent = NaiveDQN(obs_dim=4, n_actions=2)                 # plain dimensions, default hyper-parameters
    agent = NaiveDQN(obs_dim=4, n_actions=2, lr=3e-4, target_network=True)
    agent = NaiveDQN.from_spec(spec)                          # sizes and observation statistics of a dataset
"""

from __future__ import annotations

import copy
import dataclasses
from dataclasses import dataclass
from typing import Any, Sequence

import torch

from offline_rl.algos.config import make_config
from offline_rl.algos.heldout import heldout_losses
from offline_rl.algos.protocol import agent_state, load_agent_state, total_loss
from offline_rl.data import Batch, DatasetSpec, OfflineDataset
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import DiscreteQ, ObsNormalizer, make_adam, polyak_update
from offline_rl.utils import get_device


@dataclass
class NaiveDQNConfig:
    """Every hyper-parameter of naive offline DQN."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 1e-3
    gamma: float = 0.99
    batch_size: int = 256
    target_network: bool = False  # off, as in the newsletter's sketch: y uses the online network itself
    target_tau: float = 0.005  # Polyak rate of the target network, when there is one
    normalize_obs: bool = True  # (s - mean) / std with the dataset's statistics, in training and acting

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)  # JSON gives a list back


PRESETS: dict[str, dict[str, Any]] = {
    "target": {"target_network": True},
    # The course's target rate (lessons 1-3, 6): Polyak 0.1, a value time constant of 1 / (0.1 (1 - gamma)) =
    # 1000 steps where the default 0.005 gives 20,000 (offline_rl.course.which_method.TARGET_TAU says why).
    "course": {"target_tau": 0.1},
}


def td_target(q_next: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor,
              gamma: float) -> torch.Tensor:
    """y = r + gamma * max_a' Q(s', a') * (1 - terminal), detached. q_next: (B, A)."""
    return (rewards + gamma * (1.0 - terminations) * q_next.max(-1).values).detach()


def q_metrics(q_all: torch.Tensor, q_data: torch.Tensor) -> dict[str, torch.Tensor]:
    """What a learner watches, as 0-d tensors: Q at the data's actions (mean, max), the extremes over every
    action, V(s) = max_a Q(s, a) (what the greedy policy believes it gets) and the data action's advantage."""
    q_all, q_data = q_all.detach(), q_data.detach()
    v = q_all.max(-1).values
    return {"q_mean": q_data.mean(), "q_data_max": q_data.max(), "q_max": q_all.max(), "q_min": q_all.min(),
            "v_mean": v.mean(), "adv_mean": (q_data - v).mean()}


class NaiveDQN:
    """DQN trained only on the dataset's transitions; greedy `argmax_a Q(s, a)` policy.

    `config` holds every hyper-parameter; keyword arguments replace single fields of it. `obs_mean` and
    `obs_std` are the dataset's observation statistics (`from_spec` passes them); without them the
    observations go in as they are.
    """

    Config = NaiveDQNConfig

    def __init__(self, obs_dim: int, n_actions: int, config: NaiveDQNConfig | None = None,
                 device: str | torch.device = "cpu", obs_mean: Sequence[float] | torch.Tensor | None = None,
                 obs_std: Sequence[float] | torch.Tensor | None = None, **hyperparameters: Any):
        config = config or self.Config()
        self.config = c = dataclasses.replace(config, **hyperparameters) if hyperparameters else config
        self.device = get_device(str(device))
        self.obs_dim, self.n_actions = int(obs_dim), int(n_actions)
        self.normalizer = ObsNormalizer.for_data(self.obs_dim, obs_mean, obs_std, c.normalize_obs).to(self.device)
        self.q = DiscreteQ(self.obs_dim, self.n_actions, c.hidden).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False) if c.target_network else None
        self.optimizer = make_adam(self.q.parameters(), c.lr)
        self.step = 0

    @classmethod
    def from_spec(cls, spec: DatasetSpec, config: NaiveDQNConfig | None = None, device: str | torch.device = "cpu",
                  **hyperparameters: Any):
        """The agent for a dataset: its sizes and its observation statistics."""
        if not spec.discrete:
            raise ValueError(f"{cls.__name__} needs a discrete action space; this dataset's actions are continuous")
        return cls(spec.obs_dim, spec.n_actions, config, device, spec.obs_mean, spec.obs_std, **hyperparameters)

    # ------------------------------------------------------------------ the loss
    def td_loss(self, batch: Batch) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """(L_td, Q(s, .) of shape (B, A), Q(s, a_data) of shape (B,)).

        Without a target network, s and s' go through the network in one forward pass (one set of kernels
        instead of two); Q(s', .) is then detached, so the gradient is still that of the TD loss.
        """
        obs, next_obs = self.normalizer(batch.observations), self.normalizer(batch.next_observations)
        B = obs.shape[0]
        if self.q_target is None:
            q_both = self.q(torch.cat([obs, next_obs]))
            q_all, q_next = q_both[:B], q_both[B:].detach()
        else:
            q_all = self.q(obs)
            with torch.no_grad():
                q_next = self.q_target(next_obs)
        y = td_target(q_next, batch.rewards, batch.terminations, self.config.gamma)
        q_data = q_all.gather(1, batch.actions.view(-1, 1)).squeeze(1)
        return (q_data - y).pow(2).mean(), q_all, q_data

    def losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """L_td (with its graph) and the metrics (detached 0-d tensors)."""
        loss_td, q_all, q_data = self.td_loss(batch)
        return {"loss_td": loss_td, **q_metrics(q_all, q_data)}

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The loss to minimise (here L_td alone) and the metrics."""
        return total_loss(self.losses(batch))

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        if self.q_target is not None:
            polyak_update(self.q_target, self.q, self.config.target_tau)
        self.step += 1
        return metrics

    heldout_key = "heldout_loss_td"  # the held-out metric `train naive-dqn --holdout F` names the lowest of

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """{"heldout_loss_td": L_td on every transition of held-out episodes} with the agent's own target
        (`offline_rl.algos.heldout.heldout_losses`):
            mean_(s,a,r,s') ( Q(s, a) - r - gamma * (1 - terminal) * max_a' Q'(s', a') )^2,
        Q' the target network when there is one, else Q itself (the default). CQL adds its penalty's."""
        return heldout_losses(self, dataset)

    def target_networks(self) -> list[tuple[torch.nn.Module, torch.nn.Module]]:
        """(Q_target, Q), which Polyak moves after each update; none without a target network."""
        return [(self.q_target, self.q)] if self.q_target is not None else []

    # ------------------------------------------------------------------ acting and saving
    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) for raw (unnormalized) observations, no gradient."""
        with torch.no_grad():
            return self.q(self.normalizer(obs.to(self.device)))

    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """The greedy actions argmax_a Q(s, a) for a batch of raw observations."""
        return self.q_values(obs).argmax(-1)

    def policy(self) -> TorchPolicy:
        return TorchPolicy(self.act, self.device)

    _NETS = ("q", "q_target", "normalizer")

    def state_dict(self) -> dict[str, Any]:
        return agent_state(self, self._NETS)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_agent_state(self, state, self._NETS)


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset=None, **overrides) -> NaiveDQN:
    """The `offline-rl train naive-dqn` entry point (see offline_rl.algos)."""
    return NaiveDQN.from_spec(spec, make_config(NaiveDQNConfig, preset, PRESETS, overrides, "naive-dqn"), device)
