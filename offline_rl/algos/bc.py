"""Behavioral cloning: supervised learning of the logged actions, pi = argmax_pi E_(s,a)~D [log pi(a | s)].

- Discrete actions: an MLP classifier from observation to action logits, cross-entropy
      L = -E[log softmax(f(s))_a];  evaluation acts with argmax_a f(s)_a.
- Continuous actions: the toolbox's tanh-squashed Gaussian (TanhNormalActor), Gaussian log-likelihood
      L = -E[log pi(a | s)],  log pi(a|s) = log N(atanh(a); mu, sigma) - sum log(1 - a^2)
  (dataset actions at exactly +-1 are clamped inside atanh so the loss stays finite), or, with
  `continuous_loss="mse"`, L = E[ ||max_action * tanh(mu(s)) - a||^2 ]. Evaluation acts with
  max_action * tanh(mu(s)) in both cases.

BC never asks what an action is *worth*; it only copies. It is the baseline every offline RL method must
beat, and on expert data it is hard to beat. This module is the `bc` entry of `offline-rl train`.
Presets: `tutorial` (the reference IQL tutorial's BC baseline) and `corl` (CORL's BC).

Filtered BC (%BC, `top_fraction` < 1) is the Decision Transformer paper's control (Chen et al. 2021,
section 5.1, "Percentile Behavior Cloning"): behaviour cloning on only the best X% of the data, ordered by
episode return. The paper counts X% of the timesteps (whole episodes, best first); CORL's `10%BC` counts
X% of the episodes, as here; the two agree when the episodes have one length (the pen's 100 steps). It keeps
the episodes whose return is in the best `top_fraction` of them (`OfflineDataset.top_episodes`:
k = max(1, floor(top_fraction * E)) episodes, ties at the k-th return all kept) and clones those with BC's
networks, loss and evaluation; `top_fraction=1.0` is plain BC, exactly. It is a field of `bc`, not an
algorithm of its own, because nothing but the data changes: presets, checkpoints and `offline-rl evaluate`
stay BC's, and one sweep compares it with plain BC (`offline-rl sweep bc --set top_fraction=0.1,0.25,1.0`).
With `normalize_obs`, the statistics are those of the kept episodes, the inputs the network is trained on
(CORL's any_percent_bc.py filters, then normalizes; the DT code normalizes on all the data). Filtering by
return helps where whole episodes differ in quality; where good and bad actions share an episode, the
return cannot tell them apart (Kumar et al. 2022).
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, Sequence

import torch
import torch.nn.functional as F

from offline_rl.algos.config import make_config
from offline_rl.algos.heldout import heldout_losses
from offline_rl.algos.protocol import action_bound, agent_state, load_agent_state, total_loss
from offline_rl.data import Batch, DatasetSpec, EpochSampler, OfflineDataset, check_top_fraction
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import CategoricalActor, ObsNormalizer, TanhNormalActor, make_adam
from offline_rl.utils import get_device


@dataclass
class BCConfig:
    """Every hyper-parameter of behavioral cloning."""

    hidden: tuple[int, ...] = (256, 256)
    actor_dropout: float = 0.0  # dropout in the actor's hidden layers (CORL: 0.1)
    lr: float = 3e-4
    weight_decay: float = 0.0
    batch_size: int = 256
    normalize_obs: bool = True  # (s - mean) / std with the data's statistics (kept in the state_dict), as every agent
    scale_lb: float = 0.1  # continuous: sigma >= scale_lb (TanhNormalActor)
    continuous_loss: str = "nll"  # "nll" (Gaussian log-likelihood) or "mse" (on tanh(mu))
    grad_clip: float | None = None
    # Filtered BC (%BC): clone only the episodes whose undiscounted return is in the best top_fraction of them,
    # k = max(1, floor(top_fraction * E)) episodes, ties at the k-th return all kept (OfflineDataset.top_episodes);
    # in (0, 1], 1.0 = plain BC on all the data.
    top_fraction: float = 1.0

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        self.top_fraction = check_top_fraction(self.top_fraction)
        if self.continuous_loss not in ("nll", "mse"):
            raise ValueError(f"continuous_loss must be 'nll' or 'mse', got {self.continuous_loss!r}")


PRESETS: dict[str, dict[str, Any]] = {
    # The reference tutorial's BC baseline for IQL on the Adroit pen: no normalization, no dropout.
    "tutorial": {"hidden": (128, 128), "scale_lb": 0.1, "lr": 3e-4, "batch_size": 256, "normalize_obs": False,
                 "actor_dropout": 0.0},
    # CORL's BC: larger actor, observations normalized by the dataset, dropout 0.1.
    "corl": {"hidden": (256, 256), "lr": 3e-4, "batch_size": 256, "normalize_obs": True, "actor_dropout": 0.1},
    # The course's BC (lessons 5-6): raw observations, the stronger baseline on lesson 6's CartPole data
    # (bench/results/bc_normalization.json; offline_rl.course.which_method.METHOD_SETTINGS).
    "course": {"normalize_obs": False},
}


class BehavioralCloning:
    """A BC agent following the agent protocol (`offline_rl.algos.protocol`).

        agent = BehavioralCloning(obs_dim=4, n_actions=2)                    # discrete actions
        agent = BehavioralCloning(obs_dim=45, action_dim=24)                 # continuous, in [-1, 1]
        agent = BehavioralCloning.from_spec(spec, BCConfig(hidden=(128, 128)))
    """

    def __init__(self, obs_dim: int, n_actions: int | None = None, action_dim: int | None = None,
                 config: BCConfig | None = None, device: str | torch.device | None = "cpu",
                 obs_mean: Sequence[float] | torch.Tensor | None = None,
                 obs_std: Sequence[float] | torch.Tensor | None = None, action_low: Sequence[float] | None = None,
                 action_high: Sequence[float] | None = None, **hyperparameters: Any):
        if (n_actions is None) == (action_dim is None):
            raise ValueError("BehavioralCloning needs exactly one of n_actions (discrete actions) or action_dim "
                             "(continuous actions in the box [action_low, action_high], default [-1, 1])")
        config = config or BCConfig()
        self.config = c = dataclasses.replace(config, **hyperparameters) if hyperparameters else config
        self.device = get_device(device)
        self.discrete = n_actions is not None
        if self.discrete:
            self.actor = CategoricalActor(obs_dim, n_actions, c.hidden, dropout=c.actor_dropout)
        else:
            self.actor = TanhNormalActor(obs_dim, action_dim, c.hidden, dropout=c.actor_dropout, scale_lb=c.scale_lb,
                                         max_action=action_bound(action_low, action_high))
        self.actor.to(self.device)
        self.optimizer = make_adam(self.actor.parameters(), lr=c.lr, weight_decay=c.weight_decay)
        # Observation statistics are learned from the dataset, so they live in the state_dict.
        self.normalizer = ObsNormalizer.for_data(obs_dim, obs_mean, obs_std, c.normalize_obs).to(self.device)
        self.step = 0

    @classmethod
    def from_spec(cls, spec: DatasetSpec, config: BCConfig | None = None, device: str | torch.device = "cpu",
                  dataset: OfflineDataset | None = None, **hyperparameters: Any) -> "BehavioralCloning":
        """The agent for a dataset: its sizes and action range, and the observation statistics of what BC trains
        on (`training_data(dataset)`, the kept episodes under %BC, when `dataset` is given; else the spec's)."""
        c = config or BCConfig()
        c = dataclasses.replace(c, **hyperparameters) if hyperparameters else c
        if dataset is not None:
            mean, std = training_data(dataset, c).obs_stats()
        else:
            mean, std = spec.obs_stats(get_device(device))
        if spec.discrete:
            return cls(spec.obs_dim, n_actions=spec.n_actions, config=c, device=device, obs_mean=mean, obs_std=std)
        return cls(spec.obs_dim, action_dim=spec.action_dim, config=c, device=device, obs_mean=mean, obs_std=std,
                   action_low=spec.action_low, action_high=spec.action_high)

    def losses(self, batch: Batch) -> dict[str, torch.Tensor]:
        """The BC loss on a batch (with its graph), and side metrics (detached 0-d tensors)."""
        c = self.config
        obs, actions = self.normalizer(batch.observations), batch.actions
        if self.discrete:
            logits = self.actor(obs)
            loss = F.cross_entropy(logits, actions.long().view(-1))
            acc = (logits.argmax(-1) == actions.long().view(-1)).float().mean()
            return {"loss_bc": loss, "action_accuracy": acc.detach()}
        if c.continuous_loss == "mse":
            mse = (self.actor.act(obs, deterministic=True) - actions).pow(2).sum(-1).mean()
            return {"loss_bc": mse, "action_mse": mse.detach()}
        loss = -self.actor.log_prob(obs, actions).mean()
        with torch.no_grad():  # a side metric: how far the evaluation action max_action * tanh(mu) is
            mse = (self.actor.act(obs, deterministic=True) - actions).pow(2).sum(-1).mean()
        return {"loss_bc": loss, "action_mse": mse}

    def loss(self, batch: Batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The BC loss and the metrics."""
        return total_loss(self.losses(batch))

    def max_grad_norm(self) -> float | None:
        """The gradient-norm clip of an update (`config.grad_clip`), or None."""
        return self.config.grad_clip

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        self.actor.train()
        loss, metrics = self.loss(batch)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.config.grad_clip is not None:
            torch.nn.utils.clip_grad_norm_(self.actor.parameters(), self.config.grad_clip)
        self.optimizer.step()
        self.step += 1
        return metrics

    @torch.no_grad()
    def act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic actions for a batch of raw observations: argmax (discrete) or tanh(mu)."""
        self.actor.eval()
        return self.actor.act(self.normalizer(obs.to(self.device)), deterministic=True)

    def policy(self) -> TorchPolicy:
        """The evaluation policy; normalization (if any) happens inside `act`."""
        return TorchPolicy(self.act, device=self.device)

    heldout_key = "heldout_loss_bc"  # the held-out metric `train bc --holdout F` names the lowest of

    def heldout_metrics(self, dataset: OfflineDataset) -> dict[str, float]:
        """{"heldout_loss_bc": BC's own loss on every transition of held-out episodes}, as it trains (dropout off;
        `offline_rl.algos.heldout.heldout_losses`): discrete -mean log softmax(f(s))_a, continuous
        -mean log pi(a | s) ("nll") or mean ||max_action * tanh(mu(s)) - a||^2 ("mse"). Under %BC
        (`top_fraction` < 1) on the best `top_fraction` of the held-out episodes (`training_data`), the kind of
        episode BC clones."""
        return heldout_losses(self, training_data(dataset, self.config))

    @torch.no_grad()
    def action_accuracy(self, observations: torch.Tensor, actions: torch.Tensor) -> float:
        """Fraction of the given (discrete) actions the greedy policy reproduces."""
        return float((self.act(observations.to(self.device)) == actions.to(self.device).long().view(-1))
                     .float().mean())

    _NETS = ("actor", "normalizer")

    def state_dict(self) -> dict[str, Any]:
        return agent_state(self, self._NETS)

    def load_state_dict(self, state: dict[str, Any]) -> None:
        load_agent_state(self, state, self._NETS)


def training_data(dataset: OfflineDataset, config: BCConfig) -> OfflineDataset:
    """What BC clones: the whole `dataset`, or with `top_fraction` < 1 its best episodes (%BC).

    Pass the whole dataset: the filter is applied here (filtering a filtered dataset would keep less).
    """
    return dataset if config.top_fraction == 1.0 else dataset.top_episodes(config.top_fraction)


def make_sampler(dataset: OfflineDataset, agent: BehavioralCloning, seed: int = 0) -> EpochSampler:
    """What `offline-rl train bc` samples with: epochs over `training_data` (every kept transition once each)."""
    return EpochSampler(training_data(dataset, agent.config), agent.config.batch_size, seed=seed)


def make_agent(spec: DatasetSpec, device: str | torch.device | None = "cpu", preset: str | None = None,
               dataset: OfflineDataset | None = None, **overrides: Any) -> BehavioralCloning:
    """BC for `spec`'s action space; config = defaults < preset < overrides (every BCConfig field).

    With `normalize_obs`, the statistics come from `training_data(dataset)` (the kept episodes, under %BC)
    when `dataset` is given, else from the spec (the whole data's); `offline-rl evaluate` then overwrites
    them from the checkpoint's state_dict.
    """
    config = make_config(BCConfig, preset, PRESETS, overrides, "bc")
    return BehavioralCloning.from_spec(spec, config, device=device, dataset=dataset)

