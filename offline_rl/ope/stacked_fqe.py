"""FQE for K policies at once: K copies of `FittedQ` stacked into (K, ...) weights and fitted as one.

`fit_fqe` fits Q^pi of one policy. Lesson 7 evaluates ~25 candidate policies on each log, and K sequential
fits pay K times for what is the same work at the same sizes: one (64, 64) MLP step on a batch of 256. Here
every (out, in) matrix of the K copies becomes one (K, in, out) tensor (`offline_rl.networks.EnsembleLinear`),
so a step of all K fits is one batched forward (`torch.baddbmm`), one backward, one Adam and one Polyak call.

Why estimate k equals `fit_fqe(policies[k], dataset, config)` to float round-off (tests/test_stacked_fqe.py):
- every copy starts from fit_fqe's initialisation: the network built after `torch.manual_seed(config.seed)`,
  copied K times;
- every step uses fit_fqe's batch: the one `EpochSampler(data, batch_size, seed=config.seed)`, shared by the
  K copies (the same indices, so the same (s, a, r, s') rows);
- copy k's target uses policy k's own pi_k(. | s') (or pi_k(s')), computed once before the loop as fit_fqe
  does, by `fqe_target`:   y_k = r + gamma (1 - terminal) sum_a' pi_k(a' | s') Q'_k(s', a') (a policy with
  `on_log`, the DT, answers there along the log's history: `fqe.answers_for_fqe`);
- the copies share no weight, so in the gradient of sum_k L_k slice k is exactly the gradient of L_k, and
  Adam and Polyak averaging act element by element: one over the stacked tensors is K of them.
The batched matmul sums the same products in another order than nn.Linear's, so the results agree to
round-off, not bit for bit; training amplifies that round-off with the steps (a relative gap of ~1e-7 in the first
loss window grows to ~1e-3 in the values after 2000 steps on CartPole: bench/results/stacked_fqe.json, which also
records the time against K sequential fits). fit_fqe's options (LayerNorm, clipped targets, reward_scale, the
gradient-norm clip, each copy clipped by its own norm) are followed step for step.

Divergence: `fit_fqe` raises FloatingPointError when the TD loss becomes non-finite. Here one policy's
divergence (a policy that leaves the log's states can drive its Q to inf) must not end the other K - 1 fits:
the copies share no number, so the others go on unchanged, and the diverged policy's estimate comes back with
value NaN, `diverged_at` = the step whose window first showed the non-finite loss, and its loss curve up to
there. The exercise-4 `target_fn` hook of fit_fqe is not offered here (it is one learner's one policy).

    estimates = fit_fqe_stacked([policy_from_agent(a) for a in agents], dataset, FQEConfig(steps=5000))
    print([e.value for e in estimates])
"""

from __future__ import annotations

import copy
import math
import time
from typing import Any, Sequence

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F

from offline_rl.data import EpochSampler, OfflineDataset
from offline_rl.networks import EnsembleLinear, ObsNormalizer, make_adam, polyak_update_tensors
from offline_rl.ope.fqe import (
    FittedQ,
    FQEConfig,
    FQEEstimate,
    answers_for_fqe,
    bootstrap_interval,
    check_log,
    fqe_target,
)
from offline_rl.ope.policy import TargetPolicy, check_policy_kind
from offline_rl.stacked import clip_grad_norm_per_copy
from offline_rl.utils import get_device, progress_bar

WHERE = "fit_fqe_stacked"


class StackedFittedQ(nn.Module):
    """K copies of a `FittedQ` with their weights stacked: Q_k(s, .) or Q_k(s, a) for k = 1..K in one batched
    forward. Observations are shared by the K copies ((B, obs_dim), raw, normalised by the one shared
    normaliser); what differs between copies (their actions at s', their pi(. | s')) carries a leading K.
    The template's network is `mlp`'s: Linear, (LayerNorm), ReLU, ..., Linear; Q = net / reward_scale."""

    def __init__(self, template: FittedQ, k: int):
        super().__init__()
        self.k, self.discrete, self.normalizer = int(k), template.discrete, template.normalizer
        self.reward_scale = float(getattr(template, "reward_scale", 1.0))
        if not all(isinstance(m, (nn.Linear, nn.LayerNorm, nn.ReLU)) for m in template.net):
            raise ValueError("StackedFittedQ: the template's network must be offline_rl.networks.mlp's Linear, "
                             "LayerNorm and ReLU layers (no dropout)")
        self.layers = nn.ModuleList()
        self.norms = nn.ModuleList()  # one per hidden layer: the K copies' LayerNorm gains and shifts, (K, 1, h)
        with torch.no_grad():
            for m in template.net:  # nn.Linear holds W (out, in); EnsembleLinear holds W^T per copy, (K, in, out)
                if isinstance(m, nn.Linear):
                    layer = EnsembleLinear(self.k, m.in_features, m.out_features).to(m.weight.device)
                    layer.weight.copy_(m.weight.t().unsqueeze(0).expand_as(layer.weight))
                    layer.bias.copy_(m.bias.view(1, 1, -1).expand_as(layer.bias))
                    self.layers.append(layer)
                elif isinstance(m, nn.LayerNorm):
                    norm = nn.Module()
                    norm.weight = nn.Parameter(m.weight.detach().view(1, 1, -1).repeat(self.k, 1, 1))
                    norm.bias = nn.Parameter(m.bias.detach().view(1, 1, -1).repeat(self.k, 1, 1))
                    norm.eps = m.eps
                    self.norms.append(norm)
        self.layer_norm = len(self.norms) > 0

    def net(self, x: torch.Tensor) -> torch.Tensor:
        """The K MLPs on (K, B, in) inputs -> (K, B, out): Linear, (LayerNorm), ReLU, ..., Linear (as `mlp`)."""
        for i, layer in enumerate(self.layers):
            x = layer(x)
            if i < len(self.layers) - 1:
                if self.layer_norm:  # (x - mean) / sqrt(var + eps) over the features, then copy k's gain and shift
                    norm = self.norms[i]
                    x = torch.addcmul(norm.bias, F.layer_norm(x, x.shape[-1:], eps=norm.eps), norm.weight)
                x = F.relu(x)
        return x

    def _shared(self, obs: torch.Tensor) -> torch.Tensor:
        """Normalised observations (B, obs_dim) as a (K, B, obs_dim) view, without copying them K times."""
        return self.normalizer(obs).unsqueeze(0).expand(self.k, -1, -1)

    def q_all(self, obs: torch.Tensor) -> torch.Tensor:
        """Q_k(s, .) of shape (K, B, A) (discrete only), for shared observations (B, obs_dim)."""
        return self.net(self._shared(obs)) / self.reward_scale

    def q(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q_k(s, a) of shape (K, B): at shared actions ((B,) long, or (B, act_dim)), or at each copy's own
        ((K, B) long, or (K, B, act_dim) float)."""
        if self.discrete:
            index = actions.long().expand(self.k, -1) if actions.ndim == 1 else actions.long()
            return self.q_all(obs).gather(2, index.unsqueeze(-1)).squeeze(-1)
        actions = actions.expand(self.k, -1, -1) if actions.ndim == 2 else actions
        return self.net(torch.cat([self._shared(obs), actions], -1)).squeeze(-1) / self.reward_scale

    def value(self, obs: torch.Tensor, pi: torch.Tensor) -> torch.Tensor:
        """V^pi_k(s) of shape (K, B): sum_a pi_k(a | s) Q_k(s, a) given (K, B, A) probabilities, or
        Q_k(s, pi_k(s)) given (K, B, act_dim) actions."""
        return (pi * self.q_all(obs)).sum(-1) if self.discrete else self.q(obs, pi)

    @torch.no_grad()
    def unstacked(self, k: int, template: FittedQ) -> FittedQ:
        """Copy k as an ordinary FittedQ of the template's architecture (for doubly robust, diagnostics)."""
        q = copy.deepcopy(template)
        linears = [m for m in q.net if isinstance(m, nn.Linear)]
        for lin, layer in zip(linears, self.layers):
            lin.weight.copy_(layer.weight[k].t())
            lin.bias.copy_(layer.bias[k, 0])
        for ln, norm in zip([m for m in q.net if isinstance(m, nn.LayerNorm)], self.norms):
            ln.weight.copy_(norm.weight[k, 0])
            ln.bias.copy_(norm.bias[k, 0])
        return q.eval()


def policy_label(k: int, policy: Any) -> str:
    """'policy k (its name)', for the errors and notes about one of the K policies."""
    return f"policy {k} ({getattr(policy, 'name', type(policy).__name__)})"


def stacked_answers_for_fqe(policies: Sequence[Any], data: OfflineDataset) -> tuple[torch.Tensor, torch.Tensor]:
    """Every policy's checked answers for FQE (`fqe.answers_for_fqe`: at every row's next state, and at every
    episode's initial state; along the log's histories for a policy with `on_log`), stacked: (K, N, ...) and
    (K, E, ...). A ValueError names the policy (index and name) whose answer is wrong."""
    next_parts, initial_parts = [], []
    for k, policy in enumerate(policies):
        where = f"{WHERE}: {policy_label(k, policy)}"
        try:
            check_policy_kind(policy, data.discrete)
        except ValueError as e:
            raise ValueError(f"{where}: {e}") from None
        at_next, at_initial = answers_for_fqe(policy, data, where)
        next_parts.append(at_next)
        initial_parts.append(at_initial)
    return torch.stack(next_parts), torch.stack(initial_parts)


def fit_fqe_stacked(policies: Sequence[TargetPolicy], dataset: OfflineDataset, config: FQEConfig | None = None,
                    progress: bool = True) -> list[FQEEstimate]:
    """Fit Q^pi of every policy in `policies` on the log by FQE, all K at once (the module docstring), and
    return one FQEEstimate per policy, in order: each equal to `fit_fqe(policy, dataset, config)` to round-off.

    A policy whose TD loss becomes non-finite does not stop the others: its estimate has value NaN (interval
    and initial values NaN, no q_function) and `diverged_at` = the step of the first non-finite window.
    `seconds` of each estimate is its share of the joint fit (the total time / K).
    """
    config = config or FQEConfig()
    policies = list(policies)
    if not policies:
        raise ValueError(f"{WHERE}: no policies to evaluate; pass a list of one or more TargetPolicy")
    check_log(dataset, WHERE)
    t0 = time.perf_counter()
    c, k_count = config, len(policies)
    device = get_device(c.device)
    data = dataset.to(device)
    # Every pi_k is fixed: its answer at every s' (and s0) is computed once, before the loop.
    next_pi, initial_pi = stacked_answers_for_fqe(policies, data)  # (K, N, A) or (K, N, act_dim); (K, E, ...)
    initial_obs = data.observations[data.episode_starts]
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(c.seed)  # fit_fqe's initialisation (the same calls in the same order), copied K times
        mean, std = data.obs_stats()
        normalizer = ObsNormalizer(mean, std, enabled=c.normalize_obs)
        template = FittedQ(data.obs_dim, data.discrete, data.n_actions, data.action_dim, c.hidden, normalizer,
                           layer_norm=c.layer_norm, reward_scale=c.reward_scale)
        template = template.to(device)
        # K copies of that initialisation (EnsembleLinear draws its own init first, here on the forked stream)
        q = StackedFittedQ(template, k_count)
        q_target = StackedFittedQ(template, k_count).requires_grad_(False)
    online, targets = list(q.parameters()), list(q_target.parameters())  # the same order: Polyak pairs them
    optimizer = make_adam(online, c.lr)
    sampler = EpochSampler(data, c.batch_size, seed=c.seed)  # fit_fqe's batches, shared by the K copies
    bounds = data.value_bounds(c.gamma) if c.clip_target else None  # no return lies outside them
    curves: list[list[tuple[int, float]]] = [[] for _ in policies]
    diverged_at: list[int | None] = [None] * k_count
    window_sum, window_steps = torch.zeros(k_count, device=device), 0
    bar = progress_bar(total=c.steps, desc=f"FQE x{k_count}", dynamic_ncols=True, mininterval=1.0) if progress \
        else None
    try:
        for step in range(1, c.steps + 1):
            idx = sampler.sample_indices()
            obs, next_obs = data.observations[idx], data.next_observations[idx]
            rewards, terminations = data.rewards[idx], data.terminations[idx]
            with torch.no_grad():
                if data.discrete:  # y_k = r + gamma (1 - d) sum_a' pi_k(a'|s') Q'_k(s', a')
                    y = fqe_target(q_target.q_all(next_obs), next_pi[:, idx], rewards, terminations, c.gamma)
                else:  # y_k = r + gamma (1 - d) Q'_k(s', pi_k(s'))
                    y = fqe_target(q_target.q(next_obs, next_pi[:, idx]), None, rewards, terminations, c.gamma)
                if bounds is not None:  # y = clip(y, lower, upper): a target no return allows is extrapolation
                    y = y.clamp(bounds["lower"], bounds["upper"])
            # (K,): each copy's own TD loss, in the net's units (net - reward_scale y)^2, as fit_fqe's
            losses = (q.q(obs, data.actions[idx]) - y).mul(c.reward_scale).pow(2).mean(-1)
            optimizer.zero_grad(set_to_none=True)
            losses.sum().backward()  # slice k of every gradient: L_k's alone (the copies share no weight)
            if c.max_grad_norm is not None:
                clip_grad_norm_per_copy(online, c.max_grad_norm)
            optimizer.step()
            polyak_update_tensors(targets, online, c.target_tau)  # Q'_k <- (1 - tau) Q'_k + tau Q_k, all k at once
            # The window's sum of TD losses, in place: a small tensor kept for a whole window per step would sit
            # between the step's large freed blocks and grow the heap (glibc keeps what it cannot trim).
            window_sum.add_(losses.detach())
            window_steps += 1
            if step % c.log_every == 0 or step == c.steps:
                # the mean TD loss of the window in the log's units; one sync per window
                means = (window_sum / (window_steps * c.reward_scale ** 2)).tolist()
                window_sum.zero_()
                window_steps = 0
                for k, m in enumerate(means):
                    if diverged_at[k] is not None:
                        continue
                    curves[k].append((step, m))
                    if not math.isfinite(m):
                        diverged_at[k] = step
                if bar is not None:
                    finite = [m for k, m in enumerate(means) if diverged_at[k] is None]
                    bar.update(step - bar.n)
                    bar.set_postfix(td_loss=f"{np.mean(finite):.4g}" if finite else "nan",
                                    diverged=k_count - len(finite), refresh=False)
    finally:
        if bar is not None:
            bar.close()
    with torch.no_grad():
        initial_values = q.value(initial_obs, initial_pi).double().cpu().numpy()  # (K, E)
    share = (time.perf_counter() - t0) / k_count
    estimates = []
    for k in range(k_count):
        curve = curves[k]
        if diverged_at[k] is not None:
            values = np.full(initial_values.shape[1], math.nan)
            estimates.append(FQEEstimate(value=math.nan, ci_low=math.nan, ci_high=math.nan, initial_values=values,
                                         steps=c.steps, final_td_loss=curve[-1][1], seconds=share, gamma=c.gamma,
                                         td_loss_curve=curve, q_function=None, diverged_at=diverged_at[k]))
            continue
        low, high = bootstrap_interval(initial_values[k], c.bootstrap, c.seed)
        estimates.append(FQEEstimate(value=float(initial_values[k].mean()), ci_low=low, ci_high=high,
                                     initial_values=initial_values[k], steps=c.steps, final_td_loss=curve[-1][1],
                                     seconds=share, gamma=c.gamma, td_loss_curve=curve,
                                     q_function=q.unstacked(k, template)))
    return estimates


def diverged_note(estimates: Sequence[FQEEstimate], policies: Sequence[Any]) -> str:
    """One line naming the policies whose fit diverged and at which step ("" when none did)."""
    parts = [f"{policy_label(k, p)} at step {e.diverged_at}" for k, (e, p) in enumerate(zip(estimates, policies))
             if e.diverged_at is not None]
    return ("FQE's TD loss became non-finite for " + "; ".join(parts)) if parts else ""


__all__ = ["StackedFittedQ", "diverged_note", "fit_fqe_stacked", "stacked_answers_for_fqe"]
