"""Networks shared by every algorithm: MLPs, Q-networks, a batched twin Q, the two policy heads, the
observation normalizer every agent and its evaluation policy use, and the optimizer they train with."""

from __future__ import annotations

import math
from typing import Sequence

import torch
import torch.nn as nn
import torch.nn.functional as F


def mlp(in_dim: int, out_dim: int, hidden: Sequence[int] = (256, 256), activation: type[nn.Module] = nn.ReLU,
        dropout: float = 0.0, output_activation: type[nn.Module] | None = None,
        layer_norm: bool = False) -> nn.Sequential:
    """in -> [Linear, (LayerNorm), activation, (Dropout)] * len(hidden) -> Linear -> out."""
    layers: list[nn.Module] = []
    d = in_dim
    for h in hidden:
        layers += [nn.Linear(d, h), nn.LayerNorm(h), activation()] if layer_norm else [nn.Linear(d, h), activation()]
        if dropout > 0:
            layers.append(nn.Dropout(dropout))
        d = h
    layers.append(nn.Linear(d, out_dim))
    if output_activation is not None:
        layers.append(output_activation())
    return nn.Sequential(*layers)


class ObsNormalizer(nn.Module):
    """x -> (x - mean) / std with the dataset's statistics, or the identity when `enabled` is False.

    The statistics are buffers, so they travel in the agent's state_dict and `offline-rl evaluate` acts on
    exactly the inputs the networks were trained on. Training and acting call the same module.
    """

    def __init__(self, mean: torch.Tensor | Sequence[float], std: torch.Tensor | Sequence[float],
                 enabled: bool = True):
        super().__init__()
        mean = torch.as_tensor(mean, dtype=torch.float32)
        std = torch.as_tensor(std, dtype=torch.float32)
        if mean.shape != std.shape:
            raise ValueError(f"ObsNormalizer: mean has shape {tuple(mean.shape)}, std {tuple(std.shape)}")
        if not bool((std > 0).all()):
            raise ValueError("ObsNormalizer: every std must be > 0 (add a small epsilon to constant features)")
        self.enabled = bool(enabled)
        self.register_buffer("mean", mean.clone())
        self.register_buffer("std", std.clone())

    @classmethod
    def identity(cls, dim: int) -> "ObsNormalizer":
        return cls(torch.zeros(dim), torch.ones(dim), enabled=False)

    @classmethod
    def for_data(cls, dim: int, mean: torch.Tensor | Sequence[float] | None, std: torch.Tensor | Sequence[float] | None,
                 enabled: bool) -> "ObsNormalizer":
        """An agent's normalizer: the data's statistics when given (else 0 and 1, which a checkpoint's state
        then replaces), on when `enabled` (the agent's `config.normalize_obs`)."""
        if mean is None:
            mean, std = torch.zeros(dim), torch.ones(dim)
        return cls(mean, std, enabled=enabled)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return (obs - self.mean) / self.std if self.enabled else obs


def make_adam(params, lr: float, decoupled: bool = False, fused: bool = True, **kwargs) -> torch.optim.Adam:
    """Adam (AdamW with `decoupled` weight decay) with the fused kernel (one kernel for all parameters, on CPU
    and CUDA since torch 2.4) unless `fused` is False; the plain one on an older torch or another device.
    `kwargs` go to the optimizer (betas, weight_decay, ...)."""
    params = list(params)  # a generator would be spent by the first attempt
    cls = torch.optim.AdamW if decoupled else torch.optim.Adam
    if fused:
        try:
            return cls(params, lr=lr, fused=True, **kwargs)
        except (RuntimeError, TypeError):  # an older torch, or a device without a fused kernel
            pass
    return cls(params, lr=lr, **kwargs)


class EnsembleLinear(nn.Module):
    """`n` independent linear layers applied in one batched matmul: (n, B, in) -> (n, B, out)."""

    def __init__(self, n: int, in_dim: int, out_dim: int):
        super().__init__()
        self.weight = nn.Parameter(torch.empty(n, in_dim, out_dim))
        self.bias = nn.Parameter(torch.empty(n, 1, out_dim))
        # Same init as n separate nn.Linear layers (kaiming-uniform with a=sqrt(5), i.e. U(+-1/sqrt(in))).
        bound = 1.0 / math.sqrt(in_dim)
        nn.init.uniform_(self.weight, -bound, bound)
        nn.init.uniform_(self.bias, -bound, bound)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class EnsembleQ(nn.Module):
    """`n` critics Q_i(s, a) (continuous actions) evaluated together; forward returns (n, B)."""

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256), n: int = 2):
        super().__init__()
        self.n = n
        dims = [obs_dim + action_dim, *hidden]
        self.layers = nn.ModuleList(EnsembleLinear(n, a, b) for a, b in zip(dims[:-1], dims[1:]))
        self.out = EnsembleLinear(n, dims[-1], 1)

    def forward(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        x = torch.cat([obs, action], -1).unsqueeze(0).expand(self.n, -1, -1)
        for layer in self.layers:
            x = F.relu(layer(x))
        return self.out(x).squeeze(-1)


class DiscreteQ(nn.Module):
    """Q(s, .) for discrete actions: an MLP from observation to one value per action."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (256, 256)):
        super().__init__()
        self.net = mlp(obs_dim, n_actions, hidden)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)


class CategoricalActor(nn.Module):
    """pi(a | s) over discrete actions: logits from an MLP."""

    def __init__(self, obs_dim: int, n_actions: int, hidden: Sequence[int] = (256, 256), dropout: float = 0.0):
        super().__init__()
        self.net = mlp(obs_dim, n_actions, hidden, dropout=dropout)

    def forward(self, obs: torch.Tensor) -> torch.Tensor:
        return self.net(obs)

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        return torch.log_softmax(self(obs), -1).gather(-1, actions.long().view(-1, 1)).squeeze(-1)

    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        logits = self(obs)
        if deterministic:
            return logits.argmax(-1)
        return torch.distributions.Categorical(logits=logits).sample()


_LOG2 = math.log(2.0)


class TanhNormalActor(nn.Module):
    """A tanh-squashed Normal policy: u ~ N(mu(s), sigma(s)), a = tanh(u), actions in (-1, 1).

    sigma(s) = scale_lb + softplus(raw) keeps the scale above `scale_lb` (0.1 in the reference tutorial).
    log pi(a|s) = log N(u; mu, sigma) - sum_i log(1 - tanh(u_i)^2)   (change of variables)
    with log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), numerically stable for large |u|.
    The deterministic action (evaluation) is tanh(mu(s)).
    """

    def __init__(self, obs_dim: int, action_dim: int, hidden: Sequence[int] = (256, 256), dropout: float = 0.0,
                 scale_lb: float = 0.1, max_action: float = 1.0):
        super().__init__()
        self.net = mlp(obs_dim, 2 * action_dim, hidden, dropout=dropout)
        self.scale_lb = scale_lb
        self.max_action = max_action

    def distribution(self, obs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        loc, raw_scale = self.net(obs).chunk(2, -1)
        return loc, self.scale_lb + F.softplus(raw_scale)

    @staticmethod
    def _atanh(a: torch.Tensor, eps: float = 1e-6) -> torch.Tensor:
        a = a.clamp(-1 + eps, 1 - eps)
        return 0.5 * (torch.log1p(a) - torch.log1p(-a))

    def log_prob(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """log pi(a|s) summed over action dimensions, for dataset actions a in [-1, 1]."""
        loc, scale = self.distribution(obs)
        u = self._atanh(actions / self.max_action)
        normal_lp = -0.5 * ((u - loc) / scale) ** 2 - torch.log(scale) - 0.5 * math.log(2 * math.pi)
        log_det = 2.0 * (_LOG2 - u - F.softplus(-2.0 * u))  # log(1 - tanh(u)^2)
        return (normal_lp - log_det).sum(-1) - actions.shape[-1] * math.log(self.max_action)

    def act(self, obs: torch.Tensor, deterministic: bool = True) -> torch.Tensor:
        loc, scale = self.distribution(obs)
        u = loc if deterministic else loc + scale * torch.randn_like(loc)
        return self.max_action * torch.tanh(u)

    forward = act


@torch.no_grad()
def polyak_update(target: nn.Module, source: nn.Module, tau: float) -> None:
    """target <- (1 - tau) * target + tau * source, for every parameter, in one fused call."""
    polyak_update_tensors(list(target.parameters()), list(source.parameters()), tau)


@torch.no_grad()
def polyak_update_tensors(targets: list[torch.Tensor], sources: list[torch.Tensor], tau: float) -> None:
    """targets[i] <- (1 - tau) * targets[i] + tau * sources[i], in one fused call, without autograd: an in-place
    lerp from parameters that require gradients, run outside no_grad, would chain every step's target to the
    last one's graph (memory growing with every step)."""
    torch._foreach_lerp_(targets, sources, tau)
