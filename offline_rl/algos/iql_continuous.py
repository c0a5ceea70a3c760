"""Implicit Q-Learning for continuous actions (Kostrikov, Nair & Levine, 2021), top to bottom.

Three networks and one target, all trained from the same batch (s, a, r, s', terminal) of the data:
    V(s)               value:   L_V  = E[ L2_tau( min_i Qtarget_i(s, a) - V(s) ) ]        (expectile tau)
    Q_1, Q_2(s, a)     critics: L_Q  = E[ sum_i ( r + gamma * (1 - terminal) * V(s') - Q_i(s, a) )^2 ]
    pi(a | s)          actor:   L_pi = -E[ min(exp(beta * (min_i Qtarget_i(s, a) - V(s))), 100) * log pi(a|s) ]
    Qtarget  <- (1 - 0.005) * Qtarget + 0.005 * Q                                       (Polyak, after each step)
Only dataset actions are ever fed to Q: no out-of-distribution action is queried, so nothing can
overestimate. The actor is a tanh-Normal (TanhNormalActor: location, scale >= 0.1, log-prob with the
tanh Jacobian); evaluation takes its deterministic mode tanh(mu(s)).

Speed (the matrix work of one step is ~0.2 GFLOP; the rest is overhead, so it is removed):
- the twin critics are one `EnsembleQ` (one batched matmul per layer for both critics);
- one fused Adam over every parameter, and ONE backward of L_V + L_Q + L_pi. The three losses touch
  disjoint parameters (the V target is the detached target Q; the Q target uses a detached V(s'); the
  weights are detached), so the gradient of the sum equals the three separate gradients;
- V(s) and V(s') in one forward when cheaper, no `.item()` anywhere (metrics stay 0-d tensors);
- `torch.compile` of the loss is available (`compile=True`) and measured in bench/bench_iql_pen.py;
  the plain path is the default.

Presets: `tutorial` (the default; Minari's TorchRL IQL tutorial: [128, 128], expectile 0.7, beta 3) and
`corl` (CORL's pen config: 2x256, expectile 0.8, beta 3, actor dropout 0.1, normalized observations,
cosine actor learning-rate schedule). CORL's actor is a Gaussian with a tanh mean and a state-independent
log-std; here both presets keep the tanh-Normal actor.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from typing import Any

import torch
import torch.nn as nn

from offline_rl.algos import make_config
from offline_rl.algos.iql_losses import EXP_ADV_MAX, advantage_weights, expectile_loss
from offline_rl.data import Batch, DatasetSpec, OfflineDataset, PackedSampler
from offline_rl.evaluation import TorchPolicy
from offline_rl.networks import EnsembleQ, TanhNormalActor, mlp, polyak_update

# The private kernel behind torch.optim.Adam(fused=True); called directly in `_adam_step` (a torch
# without it, or with another signature, falls back to optimizer.step()).
_fused_adam_kernel = getattr(torch, "_fused_adam_", None)


@dataclass
class IQLContinuousConfig:
    """Every hyper-parameter of continuous IQL (defaults: the reference TorchRL/Minari tutorial)."""

    hidden: tuple[int, ...] = (128, 128)  # MLP widths of V, both Qs and the actor (ReLU)
    expectile: float = 0.7                # tau of the expectile loss; > 0.5 makes V an upper expectile of Q
    temperature: float = 3.0              # beta (an inverse temperature): weights exp(beta * advantage)
    max_weight: float = EXP_ADV_MAX       # clip of the advantage weights (100, as in the paper)
    gamma: float = 0.99                   # discount
    tau: float = 0.005                    # Polyak rate of the target Q
    lr: float = 3e-4                      # Adam learning rate of V and Q
    actor_lr: float = 3e-4                # Adam learning rate of the actor
    batch_size: int = 256                 # transitions per step, sampled without replacement (EpochSampler)
    n_critics: int = 2                    # twin Q; the V and actor targets use their minimum
    actor_dropout: float = 0.0            # dropout in the actor's hidden layers (CORL: 0.1)
    scale_lb: float = 0.1                 # lower bound of the actor's scale sigma(s)
    normalize_obs: bool = False           # train and act on (s - mean) / std of the dataset
    actor_schedule: str = "constant"      # "constant" or "cosine" (actor lr decays to 0 over schedule_steps)
    schedule_steps: int = 50_000          # horizon of the cosine schedule (set it to the number of steps)
    fused_adam: bool = True               # one fused Adam kernel over all parameters (CPU and CUDA)
    compile: bool = False                 # torch.compile the loss computation (measure before trusting it)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)  # JSON gives a list back
        if not 0.0 < self.expectile < 1.0:
            raise ValueError(f"expectile must be in (0, 1), got {self.expectile}")
        if self.actor_schedule not in ("constant", "cosine"):
            raise ValueError(f"actor_schedule must be 'constant' or 'cosine', got '{self.actor_schedule}'")


PRESETS: dict[str, dict[str, Any]] = {
    "tutorial": {},
    "corl": {"hidden": (256, 256), "expectile": 0.8, "temperature": 3.0, "actor_dropout": 0.1,
             "normalize_obs": True, "actor_schedule": "cosine", "schedule_steps": 50_000},
}
# CORL anneals the actor lr over its whole run (1e6 steps); here over the 50k steps of the tutorial protocol.


def flatten_parameters_(module: nn.Module) -> nn.Parameter:
    """Move every parameter of `module` into ONE contiguous tensor; the module's parameters (and their
    .grad) become views of it. Adam, zero_grad and Polyak then act on a few long tensors instead of
    dozens of small ones (fewer kernels, far less Python); the forward pass is unchanged.
    Gradients accumulate in place into the views, so zero them with `flat.grad.zero_()`, never set_to_none.
    """
    named = list(module.named_parameters())
    flat = nn.Parameter(torch.cat([p.detach().reshape(-1) for _, p in named]),
                        requires_grad=any(p.requires_grad for _, p in named))
    flat.grad = torch.zeros_like(flat)
    offset = 0
    for name, p in named:
        *path, leaf = name.split(".")
        view = nn.Parameter(flat.data[offset:offset + p.numel()].view_as(p), requires_grad=p.requires_grad)
        view.grad = flat.grad[offset:offset + p.numel()].view_as(p)
        module.get_submodule(".".join(path))._parameters[leaf] = view
        offset += p.numel()
    return flat


class IQLContinuousAgent(nn.Module):
    """V, twin Q (+ target) and a tanh-Normal actor, trained by `train_step` (see the module docstring)."""

    def __init__(self, spec: DatasetSpec, config: IQLContinuousConfig, device: str | torch.device = "cpu"):
        super().__init__()
        if spec.discrete:
            raise ValueError("IQLContinuousAgent needs a Box action space; use offline_rl.algos.iql_discrete")
        self.config, self.spec = config, spec
        c, obs_dim, act_dim = config, spec.obs_dim, spec.action_dim
        self.value = mlp(obs_dim, 1, c.hidden)
        self.critic = EnsembleQ(obs_dim, act_dim, c.hidden, n=c.n_critics)
        self.critic_target = copy.deepcopy(self.critic).requires_grad_(False)
        self.actor = TanhNormalActor(obs_dim, act_dim, c.hidden, dropout=c.actor_dropout, scale_lb=c.scale_lb)
        # Learned from the data, so they live in the state_dict (`offline-rl evaluate` has no dataset).
        mean, std = spec.obs_stats()
        self.register_buffer("obs_mean", mean)
        self.register_buffer("obs_std", std)
        # Dataset actions are mapped affinely from [low, high] to the actor's (-1, 1).
        low = torch.tensor(spec.action_low if spec.action_low is not None else [-1.0] * act_dim)
        high = torch.tensor(spec.action_high if spec.action_high is not None else [1.0] * act_dim)
        self.register_buffer("action_loc", (high + low) / 2)
        self.register_buffer("action_scale", (high - low) / 2)
        self._unit_actions = bool(torch.all(low == -1) and torch.all(high == 1))
        self.to(device)
        self.device = torch.device(device)
        self.step = 0
        # One flat tensor per net (kept out of the module registry: a plain tuple), so the optimizer
        # updates 3 tensors and Polyak is one lerp; `_ParamHolder` lets the toolbox's polyak_update see it.
        self._flat = tuple(flatten_parameters_(m) for m in (self.critic, self.value, self.actor))
        self._polyak = (_ParamHolder(flatten_parameters_(self.critic_target)), _ParamHolder(self._flat[0]))
        critic_flat, value_flat, actor_flat = self._flat
        if c.actor_lr == c.lr and c.actor_schedule == "constant":
            groups = [{"params": list(self._flat), "lr": c.lr}]  # one group: the fewest kernel launches
        else:
            groups = [{"params": [critic_flat, value_flat], "lr": c.lr}, {"params": [actor_flat], "lr": c.actor_lr}]
        self.optimizer = torch.optim.Adam(groups, lr=c.lr, fused=c.fused_adam, foreach=not c.fused_adam)
        self._grads = [f.grad for f in self._flat]
        if c.fused_adam:  # create Adam's state now (torch's own layout), so `_adam_step` can call the kernel
            for f in self._flat:
                self.optimizer.state[f] = {"step": torch.zeros((), device=self.device),
                                           "exp_avg": torch.zeros_like(f), "exp_avg_sq": torch.zeros_like(f)}
        self._adam_lists = None
        self._fast_adam = True  # call the fused kernel directly (see _adam_step); off if this torch lacks it
        self._losses = torch.compile(self._compute_losses, dynamic=False) if c.compile else self._compute_losses

    # ------------------------------------------------------------------ the three losses
    def _compute_losses(self, obs: torch.Tensor, actions: torch.Tensor, rewards: torch.Tensor,
                        next_obs: torch.Tensor, terminals: torch.Tensor) -> tuple[torch.Tensor, ...]:
        """(L_V, L_Q, L_pi, metrics) on one batch; the three losses keep their graphs."""
        c = self.config
        if c.normalize_obs:
            obs = (obs - self.obs_mean) / self.obs_std
            next_obs = (next_obs - self.obs_mean) / self.obs_std
        if not self._unit_actions:
            actions = (actions - self.action_loc) / self.action_scale
        with torch.no_grad():
            # min over the twin *target* critics at the data's actions: the target of V and of the weights.
            q_target = self.critic_target(obs, actions).min(0).values
            next_v = self.value(next_obs).squeeze(-1)  # V(s') for the TD target, no gradient
        v = self.value(obs).squeeze(-1)
        # L_V: expectile regression of V(s) on min Qtarget(s, a).
        loss_v = expectile_loss(q_target - v, c.expectile)
        # L_Q: each critic regressed on r + gamma (1 - terminal) V(s'); summed over the critics.
        td_target = rewards + c.gamma * (1.0 - terminals) * next_v
        q = self.critic(obs, actions)  # (n_critics, B)
        loss_q = (q - td_target).pow(2).mean(1).sum()
        # L_pi: advantage-weighted log-likelihood of the data's actions (weights detached and clipped).
        adv = q_target - v.detach()
        w = advantage_weights(adv, c.temperature, c.max_weight)
        loss_pi = -(w * self.actor.log_prob(obs, actions)).mean()
        metrics = {"loss_v": loss_v.detach(), "loss_q": loss_q.detach(), "loss_pi": loss_pi.detach(),
                   "q_mean": q.detach().mean(), "q_max": q.detach().max(), "v_mean": v.detach().mean(),
                   "adv_mean": adv.mean(), "weight_mean": w.mean()}
        return loss_v, loss_q, loss_pi, metrics

    def _actor_lr(self) -> float:
        c = self.config
        if c.actor_schedule == "constant":
            return c.actor_lr
        t = min(self.step, c.schedule_steps) / max(c.schedule_steps, 1)
        return c.actor_lr * 0.5 * (1.0 + math.cos(math.pi * t))  # cosine annealing to 0

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One update of V, Q and the actor (one backward of the summed losses), then Polyak of Qtarget."""
        loss_v, loss_q, loss_pi, metrics = self._losses(batch.observations, batch.actions, batch.rewards,
                                                        batch.next_observations, batch.terminations)
        if self.config.actor_schedule != "constant":
            self.optimizer.param_groups[-1]["lr"] = self._actor_lr()
        torch._foreach_zero_(self._grads)  # zero the flat gradients in place (their views must survive)
        (loss_v + loss_q + loss_pi).backward()  # disjoint parameters: the same gradients as three backwards
        if self.config.fused_adam and self._fast_adam:
            try:
                self._adam_step()
            except (AttributeError, RuntimeError, TypeError):  # a torch whose private kernel differs
                self._fast_adam = False
                self.optimizer.step()
        else:
            self.optimizer.step()
        polyak_update(*self._polyak, self.config.tau)  # one lerp over the flat critic
        self.step += 1
        return metrics

    def _adam_step(self) -> None:
        """torch.optim.Adam(fused=True).step() without its per-call Python bookkeeping (~0.2-0.4 ms here,
        as long as the whole matrix work of a V layer): the same kernel on the same state tensors."""
        if self._adam_lists is None:
            self._adam_lists = [([p for p in g["params"]], [p.grad for p in g["params"]],
                                 [self.optimizer.state[p]["exp_avg"] for p in g["params"]],
                                 [self.optimizer.state[p]["exp_avg_sq"] for p in g["params"]],
                                 [self.optimizer.state[p]["step"] for p in g["params"]], g)
                                for g in self.optimizer.param_groups]
        for params, grads, exp_avgs, exp_avg_sqs, steps, g in self._adam_lists:
            torch._foreach_add_(steps, 1)
            beta1, beta2 = g["betas"]
            try:
                _fused_adam_kernel(params, grads, exp_avgs, exp_avg_sqs, [], steps, amsgrad=False, lr=g["lr"],
                                   beta1=beta1, beta2=beta2, weight_decay=g["weight_decay"], eps=g["eps"],
                                   maximize=False)
            except (AttributeError, RuntimeError, TypeError):
                torch._foreach_sub_(steps, 1)  # leave the state as it was; train_step falls back to Adam.step
                raise

    # ------------------------------------------------------------------ acting and saving
    def _act(self, obs: torch.Tensor) -> torch.Tensor:
        """Deterministic action tanh(mu(s)) in the env's action range; obs already normalized if asked."""
        was_training = self.actor.training
        self.actor.eval()  # no dropout when acting
        a = self.actor.act(obs, deterministic=True)
        self.actor.train(was_training)
        return a if self._unit_actions else a * self.action_scale + self.action_loc

    def policy(self) -> TorchPolicy:
        """The evaluation policy: the same observation transform as in training, then the mode."""
        if self.config.normalize_obs:
            return TorchPolicy(self._act, self.device, lambda x: (x - self.obs_mean) / self.obs_std)
        return TorchPolicy(self._act, self.device)

    def state_dict(self, *args, **kwargs) -> dict[str, Any]:  # type: ignore[override]
        nets = super().state_dict()
        return {"nets": {k: v.detach().clone() for k, v in nets.items()},
                "optimizer": self.optimizer.state_dict(), "step": self.step}

    def load_state_dict(self, state: dict[str, Any], strict: bool = True):  # type: ignore[override]
        super().load_state_dict(state["nets"], strict=strict)
        if "optimizer" in state:
            self.optimizer.load_state_dict(state["optimizer"])
            self._adam_lists = None  # load_state_dict made new state tensors
        self.step = int(state.get("step", 0))


class _ParamHolder(nn.Module):
    """A module holding one (flat) parameter, so `polyak_update(target, source, tau)` can act on it."""

    def __init__(self, flat: nn.Parameter):
        super().__init__()
        self.flat = flat


def make_sampler(dataset: OfflineDataset, agent: IQLContinuousAgent, seed: int = 0) -> PackedSampler:
    """What `offline-rl train iql` samples with: without replacement, one gather per batch."""
    return PackedSampler(dataset, agent.config.batch_size, seed=seed)


def make_agent(spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
               dataset: OfflineDataset | None = None, **overrides) -> IQLContinuousAgent:
    """The agent for `spec` with a named preset (default `tutorial`) and any config field overridden.

    `dataset` is not needed: the observation statistics come from `spec` and are stored in the agent.
    """
    config = make_config(IQLContinuousConfig, preset or "tutorial", PRESETS, overrides, "iql")
    return IQLContinuousAgent(spec, config, device=device)


# ---------------------------------------------------------------------- a tiny pen dataset (tests, --quick)
__all__ = ["IQLContinuousConfig", "IQLContinuousAgent", "PRESETS", "make_agent", "make_sampler"]
