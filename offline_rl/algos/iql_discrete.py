"""Implicit Q-Learning for discrete actions (Kostrikov, Nair & Levine, 2021).

Three networks, three losses, and not one of them evaluates Q at an action the data did not take:

    L_V  = E_(s,a)~D [ L2_tau( Q_target(s, a) - V(s) ) ]            expectile regression, tau = 0.7
    L_Q  = E_(s,a,r,s')~D [ ( r + gamma * V(s') * (1 - terminal) - Q(s, a) )^2 ]
    L_pi = -E_(s,a)~D [ min(exp(beta * (Q_target(s, a) - V(s))), 100) * log pi(a | s) ]   (AWR)

V(s) is the tau-expectile of Q over the actions the data took in s: tau = 0.5 gives their mean (the
behaviour's value, SARSA-like), tau -> 1 their maximum (Q-learning restricted to the data). Q
bootstraps from V(s'), so no `max` over unseen actions ever enters a target. The policy is then
extracted by advantage-weighted regression: behaviour cloning that copies good actions (A > 0) more.
For comparison, `policy_extraction="greedy"` acts with argmax_a Q(s, a) instead.

The three losses touch disjoint parameters (V(s') in L_Q, Q_target in L_V and the weights in L_pi are
all detached), so summing them and taking one Adam step over all parameters is the same update as
three separate optimizers (Adam's statistics are per parameter) with a third of the kernel launches.
The shared pieces (`expectile_loss`, `advantage_weights`) live in offline_rl.algos.iql.
"""

from __future__ import annotations

import copy
import dataclasses
import itertools
from dataclasses import dataclass
from typing import Any, Sequence

import torch

from offline_rl.algos.config import make_config
from offline_rl.algos.heldout import heldout_losses
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.algos.protocol import agent_state, load_agent_state, total_loss
from offline_rl.data import Batch, DatasetSpec, OfflineDataset
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import CategoricalActor, DiscreteQ, ObsNormalizer, make_adam, mlp, polyak_update
from offline_rl.utils import get_device

EXTRACTIONS = ("awr", "greedy")


@dataclass
class IQLDiscreteConfig:
    """Every hyper-parameter of discrete IQL."""

    hidden: tuple[int, ...] = (256, 256)
    lr: float = 3e-4
    gamma: float = 0.99
    batch_size: int = 256
    expectile: float = 0.7  # tau: 0.5 = mean of in-data Q, -> 1 = its maximum
    beta: float = 3.0  # inverse temperature of the advantage weights exp(beta * A)
    max_weight: float = 100.0  # clip on exp(beta * A), as in the IQL paper
    target_tau: float = 0.005  # Polyak rate of Q_target
    policy_extraction: str = "awr"  # "awr": argmax of pi; "greedy": argmax of Q
    normalize_obs: bool = True


PRESETS: dict[str, dict[str, Any]] = {
    "greedy": {"policy_extraction": "greedy"},
    "sarsa": {"expectile": 0.5},
    "course": {"target_tau": 0.1},  # the course's target rate (naive_dqn's "course" preset says why)
}


class IQLAgent:
    """Discrete IQL: Q(s, .), its Polyak target, V(s), and a categorical policy pi(a | s).

        agent = IQLAgent(obs_dim=4, n_actions=2, expectile=0.9)     # plain dimensions and hyper-parameters
        agent = IQLAgent.from_spec(spec)                             # a dataset's sizes and statistics
    """

    def __init__(self, obs_dim: int, n_actions: int, config: IQLDiscreteConfig | None = None,
                 device: str | torch.device = "cpu", obs_mean: Sequence[float] | torch.Tensor | None = None,
                 obs_std: Sequence[float] | torch.Tensor | None = None, **hyperparameters: Any):
        config = config or IQLDiscreteConfig()
        self.config = c = dataclasses.replace(config, **hyperparameters) if hyperparameters else config
        if c.policy_extraction not in EXTRACTIONS:
            raise ValueError(f"policy_extraction must be one of {EXTRACTIONS}, got '{c.policy_extraction}'")
        if not 0.0 < c.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {c.expectile}")
        self.device = get_device(str(device))
        self.normalizer = ObsNormalizer.for_data(obs_dim, obs_mean, obs_std, c.normalize_obs).to(self.device)
        self.q = DiscreteQ(obs_dim, n_actions, c.hidden).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.v = mlp(obs_dim, 1, c.hidden).to(self.device)
        self.actor = CategoricalActor(obs_dim, n_actions, c.hidden).to(self.device)
        params = itertools.chain(self.q.parameters(), self.v.parameters(), self.actor.parameters())
        self.optimizer = make_adam(params, c.lr)
        self.step = 0

    @classmethod
    def from_spec(cls, spec: DatasetSpec, config: IQLDiscreteConfig | None = None,
                  device: str | torch.device = "cpu", **hyperparameters: Any) -> "IQLAgent":
        """The agent for a dataset: its sizes and its observation statistics."""
        if not spec.discrete:
            raise ValueError("this IQLAgent is for discrete actions; use offline_rl.algos.iql for continuous ones")
        return cls(spec.obs_dim, spec.n_actions, config, device, spec.obs_mean, spec.obs_std, **hyperparameters)

    def losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The three losses (with graphs) and the metrics (detached), on one batch."""
        c = self.config
        obs, next_obs = self.normalizer(batch.observations), self.normalizer(batch.next_observations)
        a = batch.actions.view(-1, 1)
        # V(s) and V(s') in one forward pass.
        v_both = self.v(torch.cat([obs, next_obs])).squeeze(-1)
        B = obs.shape[0]
        v, v_next = v_both[:B], v_both[B:].detach()
        with torch.no_grad():
            q_target_data = self.q_target(obs).gather(1, a).squeeze(1)  # the *target* Q at the data's action
        loss_v = expectile_loss(q_target_data - v, c.expectile)
        q_all = self.q(obs)
        q_data = q_all.gather(1, a).squeeze(1)
        y = batch.rewards + c.gamma * (1.0 - batch.terminations) * v_next
        loss_q = (q_data - y).pow(2).mean()
        adv = q_target_data - v.detach()
        weights = advantage_weights(adv, c.beta, c.max_weight)
        loss_pi = -(weights * self.actor.log_prob(obs, batch.actions)).mean()
        q_det = q_all.detach()
        return {"loss_v": loss_v, "loss_q": loss_q, "loss_pi": loss_pi,
                "q_mean": q_data.detach().mean(), "q_data_max": q_data.detach().max(), "q_max": q_det.max(),
                "q_min": q_det.min(),
                "v_mean": v.detach().mean(), "adv_mean": adv.mean(), "weight_mean": weights.mean()}

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_V + L_Q + L_pi (one backward gives each network its own gradient) and the detached metrics."""
        return total_loss(self.losses(batch))

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        polyak_update(self.q_target, self.q, self.config.target_tau)
        self.step += 1
        return metrics

    def target_networks(self) -> list[tuple[torch.nn.Module, torch.nn.Module]]:
        """(Q_target, Q), which Polyak moves after each update."""
        return [(self.q_target, self.q)]

    heldout_key = "heldout_loss_q"  # the held-out metric `train iql --holdout F` names the lowest of

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """IQL's three losses on every transition of held-out episodes, with its own targets
        (`offline_rl.algos.heldout.heldout_losses`):
            heldout_loss_q  = mean ( r + gamma * (1 - terminal) * V(s') - Q(s, a) )^2      (its TD error)
            heldout_loss_v  = mean L2_tau( Q_target(s, a) - V(s) )                        (the expectile loss)
            heldout_loss_pi = -mean min(exp(beta * (Q_target(s, a) - V(s))), 100) log pi(a | s)   (AWR)"""
        return heldout_losses(self, dataset)

    def q_values(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) for raw (unnormalized) observations, no gradient."""
        with torch.no_grad():
            return self.q(self.normalizer(obs.to(self.device)))

    def values(self, obs: torch.Tensor) -> torch.Tensor:
        """V(s) for raw observations, no gradient."""
        with torch.no_grad():
            return self.v(self.normalizer(obs.to(self.device))).squeeze(-1)

    def act(self, obs: torch.Tensor, extraction: str | None = None) -> torch.Tensor:
        """Deterministic actions for a batch of raw observations: argmax pi(a|s) (AWR) or argmax Q(s, a)
        ("greedy"); default `config.policy_extraction`."""
        extraction = self._extraction(extraction)
        with torch.no_grad():
            x = self.normalizer(obs.to(self.device))
            return (self.actor(x) if extraction == "awr" else self.q(x)).argmax(-1)

    def policy(self, extraction: str | None = None) -> TorchPolicy:
        """The deterministic evaluation policy (`act`)."""
        extraction = self._extraction(extraction)
        return TorchPolicy(lambda x: self.act(x, extraction), self.device)

    def _extraction(self, name: str | None) -> str:
        name = name or self.config.policy_extraction
        if name not in EXTRACTIONS:
            raise ValueError(f"extraction must be one of {EXTRACTIONS}, got '{name}'")
        return name

    _NETS = ("q", "q_target", "v", "actor", "normalizer")

    def state_dict(self) -> dict[str, Any]:
        return agent_state(self, self._NETS)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_agent_state(self, state, self._NETS)


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset=None, **overrides) -> IQLAgent:
    """Called by offline_rl.algos.iql.make_agent for discrete datasets (`offline-rl train iql`)."""
    return IQLAgent.from_spec(spec, make_config(IQLDiscreteConfig, preset, PRESETS, overrides, "iql"), device)
