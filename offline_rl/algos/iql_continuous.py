"""Implicit Q-Learning for continuous actions (Kostrikov, Nair & Levine, 2021), top to bottom.

Three networks and one target, all trained from the same batch (s, a, r, s', terminal) of the data:
    V(s)               L_V  = E[ L2_tau( min_i Q_target_i(s, a) - V(s) ) ]              (expectile tau)
    Q_1, Q_2(s, a)     L_Q  = E[ sum_i ( r + gamma * (1 - terminal) * V(s') - Q_i(s, a) )^2 ]
    pi(a | s)          L_pi = -E[ min(exp(beta * (min_i Q_target_i(s, a) - V(s))), 100) * log pi(a | s) ]
    Q_target <- (1 - target_tau) * Q_target + target_tau * Q                          (Polyak, every step)
Only dataset actions are ever fed to Q: no out-of-distribution action is queried, so nothing can be
overestimated the way naive Q-learning's max does. The actor is a tanh-Normal (TanhNormalActor:
location, scale >= 0.1, log-prob with the tanh Jacobian); evaluation takes its mode tanh(mu(s)).

The same names as the discrete agent (offline_rl.algos.iql_discrete): `q`, `q_target`, `v`, `actor`,
`expectile`, `beta`, `target_tau`, and `losses(batch)`. What differs: two critics (`q` is an EnsembleQ
evaluating both in one batched matmul, and V and the weights use their minimum), the actor, and actions
that are vectors.

The three losses touch disjoint parameters (V's target is the detached Q_target, Q's target a detached
V(s'), the weights are detached), so one backward of their sum gives the same gradients as three.

    agent = IQLContinuousAgent(obs_dim=45, action_dim=24)             # the tutorial's networks and losses
    agent = IQLContinuousAgent.from_spec(spec, expectile=0.9, beta=10.0)

Presets: `tutorial` (the default; Minari's TorchRL IQL tutorial: [128, 128], expectile 0.7, beta 3) and
`corl` (CORL's pen config: 2x256, expectile 0.8, beta 3, actor dropout 0.1, normalized observations,
cosine actor learning-rate schedule). CORL's actor is a Gaussian with a tanh mean and a state-independent
log-std; here both presets keep the tanh-Normal actor.
"""

from __future__ import annotations

import copy
import dataclasses
import math
from dataclasses import dataclass
from typing import Any, Sequence

import torch
import torch.nn as nn

from offline_rl.algos.config import make_config
from offline_rl.algos.heldout import heldout_losses
from offline_rl.algos.iql_losses import EXP_ADV_MAX, advantage_weights, expectile_loss
from offline_rl.algos.protocol import agent_state, load_agent_state, total_loss
from offline_rl.data import Batch, DatasetSpec, EpochSampler, OfflineDataset
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import EnsembleQ, ObsNormalizer, TanhNormalActor, make_adam, mlp, polyak_update
from offline_rl.utils import get_device


@dataclass
class IQLContinuousConfig:
    """Every hyper-parameter of continuous IQL (defaults: the reference TorchRL/Minari tutorial's, except
    `normalize_obs`, on as in every agent; the `tutorial` preset, `make_agent`'s default, turns it off)."""

    hidden: tuple[int, ...] = (128, 128)  # MLP widths of V, both Qs and the actor (ReLU)
    expectile: float = 0.7                # tau of the expectile loss; > 0.5 makes V an upper expectile of Q
    beta: float = 3.0                     # inverse temperature of the advantage weights exp(beta * A)
    max_weight: float = EXP_ADV_MAX       # clip of the advantage weights (100, as in the paper)
    gamma: float = 0.99                   # discount
    target_tau: float = 0.005             # Polyak rate of Q_target
    lr: float = 3e-4                      # Adam learning rate of V and Q
    actor_lr: float = 3e-4                # Adam learning rate of the actor
    batch_size: int = 256                 # transitions per step, sampled without replacement
    n_critics: int = 2                    # twin Q; V's target and the weights use their minimum
    actor_dropout: float = 0.0            # dropout in the actor's hidden layers (CORL: 0.1)
    scale_lb: float = 0.1                 # lower bound of the actor's scale sigma(s)
    normalize_obs: bool = True            # train and act on (s - mean) / std of the dataset (tutorial: off)
    actor_schedule: str = "constant"      # "constant" or "cosine" (actor lr decays to 0 over schedule_steps)
    schedule_steps: int = 50_000          # horizon of the cosine schedule (set it to the number of steps)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)  # JSON gives a list back
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile}")
        if self.actor_schedule not in ("constant", "cosine"):
            raise ValueError(f"actor_schedule must be 'constant' or 'cosine', got '{self.actor_schedule}'")


PRESETS: dict[str, dict[str, Any]] = {
    "tutorial": {"normalize_obs": False},  # the TorchRL tutorial feeds the pen's observations as they are
    "course": {"normalize_obs": False},    # lesson 5's pen runs: the tutorial preset
    "corl": {"hidden": (256, 256), "expectile": 0.8, "beta": 3.0, "actor_dropout": 0.1,
             "normalize_obs": True, "actor_schedule": "cosine", "schedule_steps": 50_000},
}
# CORL anneals the actor lr over its whole run (1e6 steps); here over the 50k steps of the tutorial protocol.


class IQLContinuousAgent:
    """V, twin Q (+ target) and a tanh-Normal actor, trained by `train_step` (see the module docstring).

    `action_low` / `action_high` give the env's action range (default [-1, 1]): dataset actions are
    mapped affinely onto the actor's (-1, 1) and its actions back. `obs_mean` / `obs_std` are the
    dataset's observation statistics, used when `normalize_obs`.
    """

    def __init__(self, obs_dim: int, action_dim: int, config: IQLContinuousConfig | None = None,
                 device: str | torch.device = "cpu", obs_mean: Sequence[float] | torch.Tensor | None = None,
                 obs_std: Sequence[float] | torch.Tensor | None = None, action_low: Sequence[float] | None = None,
                 action_high: Sequence[float] | None = None, **hyperparameters: Any):
        config = config or IQLContinuousConfig()
        self.config = c = dataclasses.replace(config, **hyperparameters) if hyperparameters else config
        self.device = get_device(str(device))
        self.v = mlp(obs_dim, 1, c.hidden).to(self.device)
        self.q = EnsembleQ(obs_dim, action_dim, c.hidden, n=c.n_critics).to(self.device)
        self.q_target = copy.deepcopy(self.q).requires_grad_(False)
        self.actor = TanhNormalActor(obs_dim, action_dim, c.hidden, dropout=c.actor_dropout,
                                     scale_lb=c.scale_lb).to(self.device)
        self.normalizer = ObsNormalizer.for_data(obs_dim, obs_mean, obs_std, c.normalize_obs).to(self.device)
        low = torch.tensor(action_low if action_low is not None else [-1.0] * action_dim, dtype=torch.float32)
        high = torch.tensor(action_high if action_high is not None else [1.0] * action_dim, dtype=torch.float32)
        # The env's action range (fixed by the spec, not learned): a = loc + scale * (actor's action in (-1, 1)).
        self.action_loc, self.action_scale = ((high + low) / 2).to(self.device), ((high - low) / 2).to(self.device)
        self.step = 0
        self.optimizer = make_adam([{"params": [*self.q.parameters(), *self.v.parameters()], "lr": c.lr},
                                    {"params": list(self.actor.parameters()), "lr": c.actor_lr}], lr=c.lr)

    @classmethod
    def from_spec(cls, spec: DatasetSpec, config: IQLContinuousConfig | None = None,
                  device: str | torch.device = "cpu", **hyperparameters: Any) -> "IQLContinuousAgent":
        """The agent for a dataset: its sizes, action range and observation statistics."""
        if spec.discrete:
            raise ValueError("IQLContinuousAgent needs a Box action space; use offline_rl.algos.iql_discrete")
        return cls(spec.obs_dim, spec.action_dim, config, device, spec.obs_mean, spec.obs_std,
                   spec.action_low, spec.action_high, **hyperparameters)

    # ------------------------------------------------------------------ the three losses
    def losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """L_V, L_Q and L_pi (with their graphs) and the metrics (detached), on one batch."""
        c = self.config
        obs, next_obs = self.normalizer(batch.observations), self.normalizer(batch.next_observations)
        actions = (batch.actions - self.action_loc) / self.action_scale  # into the actor's (-1, 1)
        with torch.no_grad():
            # min over the twin *target* critics at the data's actions: the target of V and of the weights.
            q_target = self.q_target(obs, actions).min(0).values
            next_v = self.v(next_obs).squeeze(-1)
        v = self.v(obs).squeeze(-1)
        loss_v = expectile_loss(q_target - v, c.expectile)
        # Each critic regressed on r + gamma (1 - terminal) V(s'); the squared errors summed over critics.
        td_target = batch.rewards + c.gamma * (1.0 - batch.terminations) * next_v
        q = self.q(obs, actions)  # (n_critics, B)
        loss_q = (q - td_target).pow(2).mean(1).sum()
        # Advantage-weighted log-likelihood of the data's actions (weights detached and clipped).
        adv = q_target - v.detach()
        weights = advantage_weights(adv, c.beta, c.max_weight)
        loss_pi = -(weights * self.actor.log_prob(obs, actions)).mean()
        return {"loss_v": loss_v, "loss_q": loss_q, "loss_pi": loss_pi,
                "q_mean": q.detach().mean(), "q_data_max": q.detach().max(), "v_mean": v.detach().mean(),
                "adv_mean": adv.mean(), "weight_mean": weights.mean()}

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """L_V + L_Q + L_pi (one backward gives each network its own gradient) and the detached metrics."""
        return total_loss(self.losses(batch))

    def actor_lr(self) -> float:
        """The actor's learning rate at the current step: constant, or cosine-annealed to 0."""
        c = self.config
        if c.actor_schedule == "constant":
            return c.actor_lr
        t = min(self.step, c.schedule_steps) / max(c.schedule_steps, 1)
        return c.actor_lr * 0.5 * (1.0 + math.cos(math.pi * t))

    def learning_rates(self) -> list[float]:
        """The optimizer groups' learning rates at the current step: (V and Q, the actor)."""
        return [self.config.lr, self.actor_lr()]

    def target_networks(self) -> list[tuple[nn.Module, nn.Module]]:
        """(Q_target, Q), which Polyak moves after each update."""
        return [(self.q_target, self.q)]

    heldout_key = "heldout_loss_q"  # the held-out metric `train iql --holdout F` names the lowest of

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """IQL's three losses on every transition of held-out episodes, with its own targets and the actor's
        dropout off (`offline_rl.algos.heldout.heldout_losses`; a the data's action mapped into (-1, 1)):
            heldout_loss_q  = mean sum_i ( r + gamma * (1 - terminal) * V(s') - Q_i(s, a) )^2   (summed over critics)
            heldout_loss_v  = mean L2_tau( min_i Q_target_i(s, a) - V(s) )
            heldout_loss_pi = -mean min(exp(beta * (min_i Q_target_i(s, a) - V(s))), 100) log pi(a | s)   (AWR)"""
        return heldout_losses(self, dataset)

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One Adam step on V, Q and the actor, then Polyak of Q_target."""
        self.optimizer.param_groups[1]["lr"] = self.actor_lr()
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        polyak_update(self.q_target, self.q, self.config.target_tau)
        self.step += 1
        return metrics

    # ------------------------------------------------------------------ acting and saving
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions tanh(mu(s)) in the env's action range, for raw observations (the training
        transform is applied here)."""
        was_training = self.actor.training
        self.actor.eval()  # no dropout when acting
        with torch.no_grad():
            a = self.actor.act(self.normalizer(obs.to(self.device)), deterministic=True)
        self.actor.train(was_training)
        return a * self.action_scale + self.action_loc

    def policy(self) -> TorchPolicy:
        """The evaluation policy: the mode of the actor, in the env's action range."""
        return TorchPolicy(self.act, self.device)

    _NETS = ("v", "q", "q_target", "actor", "normalizer")

    def state_dict(self) -> dict[str, Any]:
        return agent_state(self, self._NETS)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_agent_state(self, state, self._NETS)


def make_sampler(dataset: OfflineDataset, agent: IQLContinuousAgent, seed: int = 0) -> EpochSampler:
    """What `offline-rl train iql` samples with: without replacement (an epoch visits every transition once),
    like the tutorial's SamplerWithoutReplacement."""
    return EpochSampler(dataset, agent.config.batch_size, seed=seed)


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset: OfflineDataset | None = None, **overrides) -> IQLContinuousAgent:
    """The agent for `spec` with a named preset (default `tutorial`) and any config field overridden.

    `dataset` is not needed: the observation statistics come from `spec` and are stored in the agent.
    """
    config = make_config(IQLContinuousConfig, preset or "tutorial", PRESETS, overrides, "iql")
    return IQLContinuousAgent.from_spec(spec, config, device=device)


__all__ = ["IQLContinuousConfig", "IQLContinuousAgent", "PRESETS", "make_agent", "make_sampler"]
