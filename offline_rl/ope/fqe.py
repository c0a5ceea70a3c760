"""Fitted Q evaluation (FQE): the value of a policy pi, learned from a log that another policy wrote.

FQE is the TD regression of Q-learning with the one change that makes it *evaluation*: the next action comes
from the evaluated policy pi, never from the log and never from a max. With its own Polyak target network Q':

    discrete:    y = r + gamma * (1 - terminal) * sum_a' pi(a' | s') Q'(s', a')
    continuous:  y = r + gamma * (1 - terminal) * Q'(s', pi(s'))
    L(Q) = E_(s,a,r,s')~D [ (Q(s, a) - y)^2 ],          Q' <- (1 - tau) Q' + tau Q after each step

A policy of the episode so far (`on_log`, offline_rl.ope.policy: the Decision Transformer) answers pi(. | h'_t)
with the log's history up to s'_t in the target, and at s0 with its first-row answer. Q^pi is then not Markov
in truth, and the fit is the approximation that module describes.

Its fixed point is Q^pi = r + gamma P^pi Q^pi on the (s, a) the log covers: the expected discounted return of
taking a in s and following pi afterwards. The estimate of pi's value is the mean over the log's initial
states (the first observation of every episode) of

    V^pi(s0) = sum_a pi(a | s0) Q(s0, a)       (continuous: Q(s0, pi(s0)))

and its 95% interval is a bootstrap over episodes: resample the E initial values with replacement, take the
mean, read the 2.5% and 97.5% percentiles of those means. It measures how much the estimate depends on which
start states the log happened to hold; it does not contain the error of the fitted Q itself (a biased Q gives
a narrow interval around a wrong value), which only refitting on resampled logs would show.

Compared with the algorithms' TD losses (offline_rl.algos.naive_dqn: y = r + gamma * max_a' Q'(s', a')):
- a max there makes Q the value of the greedy policy of Q itself (Q-learning), not of pi;
- the logged next action a'_log there gives SARSA on the log: the value of the behaviour policy;
- the terminal mask (1 - terminal) stops the bootstrap where the episode ended (a time-out is not terminal);
- without Q' the target moves with every step of Q, which the fitted evaluation is meant to hold still.

The policy is fixed, so pi(. | s') (or pi(s')) is computed once for every transition before the loop; the loop
then touches only tensors on the device, and syncs with the host once per `log_every` steps for the bar.

    estimate = fit_fqe(policy_from_agent(agent), dataset, FQEConfig(steps=5000))
    print(estimate.value, estimate.ci_low, estimate.ci_high)
"""

from __future__ import annotations

import copy
import math
import time
from dataclasses import dataclass, field
from typing import Any, Callable, Sequence

import numpy as np
import torch
import torch.nn as nn

from offline_rl.data import EpochSampler, OfflineDataset
from offline_rl.networks import ObsNormalizer, make_adam, mlp, polyak_update
from offline_rl.ope.policy import LogAnswers, check_continuous_actions, check_discrete_probs, check_policy_kind
from offline_rl.utils import get_device, progress_bar

POLICY_CHUNK = 8192  # observations per call of the policy when its outputs are computed before the loop


@dataclass
class FQEConfig:
    """Every setting of fitted Q evaluation.

    `target_tau`: Polyak rate of Q'. Value travels through the target with a time constant of about
    1 / (tau (1 - gamma)) steps (2000 at tau 0.05 and gamma 0.99), so `steps` should be a few of those.
    `hidden=()` is a linear Q, exact on one-hot (tabular) observations. The defaults are the ones measured on
    CartPole's 70/30 log (exercise 4). There the behaviour policy's TD loss settles (~0.3) at these settings and
    its estimate is right (39.5 against the log's 38.4), while for the heuristic, a policy that leaves the log's
    states, the TD loss keeps climbing (47 -> 65 over the last 2000 of 6000 steps; to ~180 at the lessons' tau 0.1
    with (256, 256) and lr 3e-4). Watch `td_loss_curve`: a TD loss that keeps rising is FQE extrapolating.

    Options for logs where the defaults diverge (all off by default, so CartPole's fits are unchanged; measured on
    the pen's switch-v0 log, three trained policies, bench/results/fqe_pen_stability.json):
    `layer_norm` normalises every hidden layer of Q, which bounds how far its output can extrapolate to actions
    the log never took (the last layer's input has a fixed norm): with it the pen's fits stay within the value
    bounds (TD loss ~3e3 instead of up to 1e12), and at 20000 steps their TD loss settles (`PEN_FQE`).
    `clip_target` clips y to the values the rewards allow (`OfflineDataset.value_bounds`); alone it pins the
    estimates at the upper bound (5717 and 6082 of 6098) instead of fixing the fit. `reward_scale` (Q = net /
    reward_scale) and `max_grad_norm` change the optimisation's scale; reward_scale 0.01 diverged faster.
    """

    gamma: float = 0.99
    steps: int = 5000
    batch_size: int = 256
    lr: float = 1e-3
    target_tau: float = 0.05
    hidden: tuple[int, ...] = (64, 64)
    normalize_obs: bool = True  # (s - mean) / std with the log's statistics, inside Q
    bootstrap: int = 1000  # resamples of the episodes for the interval (0: no interval)
    seed: int = 0
    device: str = "cpu"
    log_every: int = 100  # steps between syncs with the host: the bar's TD loss, the loss curve
    layer_norm: bool = False  # LayerNorm after every hidden Linear of Q (before its ReLU)
    clip_target: bool = False  # y clipped to [lower, upper] of the log's `value_bounds(gamma)`
    reward_scale: float = 1.0  # Q = net(s, a) / reward_scale: the net fits values of rewards times reward_scale
    max_grad_norm: float | None = None  # clip the gradient's global norm to this (None: no clipping)

    def __post_init__(self) -> None:
        self.hidden = tuple(int(h) for h in self.hidden)
        checks = [("gamma", 0.0 <= self.gamma < 1.0, "a number in [0, 1), e.g. 0.99"),
                  ("steps", isinstance(self.steps, int) and self.steps >= 1, "a whole number >= 1"),
                  ("batch_size", isinstance(self.batch_size, int) and self.batch_size >= 1, "a whole number >= 1"),
                  ("lr", self.lr > 0 and math.isfinite(self.lr), "a number > 0, e.g. 3e-4"),
                  ("target_tau", 0.0 < self.target_tau <= 1.0, "a number in (0, 1], e.g. 0.1 (1: no averaging)"),
                  ("bootstrap", isinstance(self.bootstrap, int) and self.bootstrap >= 0, "a whole number >= 0"),
                  ("log_every", isinstance(self.log_every, int) and self.log_every >= 1, "a whole number >= 1"),
                  ("layer_norm", isinstance(self.layer_norm, bool), "True or False"),
                  ("clip_target", isinstance(self.clip_target, bool), "True or False"),
                  ("reward_scale", self.reward_scale > 0 and math.isfinite(self.reward_scale),
                   "a number > 0, e.g. 0.01 (1: the log's own units)"),
                  ("max_grad_norm", self.max_grad_norm is None or (
                      self.max_grad_norm > 0 and math.isfinite(self.max_grad_norm)), "a number > 0, or None")]
        for name, ok, what in checks:
            if not ok:
                raise ValueError(f"FQEConfig.{name} must be {what}; got {getattr(self, name)!r}")


# FQE on continuous control with long horizons (the Adroit pen: 45-dim observations, 24-dim actions, rewards up to
# 61, gamma 0.99, time-outs bootstrapped): layer norm in Q, and 20000 steps, 10 of the target's time constants.
# Measured on switch-v0 (bench/results/fqe_pen_stability.json): for three trained policies every fit's TD loss
# settles (last-quarter trend 1.00-1.04) within the value bounds; at the CartPole defaults two of three estimates
# left them (-77228, -11043). Not enough for every policy: of 24 pen candidates (bench/results/select_pen.json)
# all 24 estimates stay within the bounds but only 12 fits settle; 40000 steps settle 2 of 3 of the rest
# (bench/results/fqe_pen_stability_unsettled.json). Check `td_loss_trend` of every fit.
PEN_FQE = FQEConfig(layer_norm=True, steps=20_000)


class FittedQ(nn.Module):
    """The Q^pi that FQE fits: Q(s, .) with one output per action (discrete), or Q(s, a) -> one value
    (continuous), on normalised observations. Takes RAW observations, as the policy does."""

    def __init__(self, obs_dim: int, discrete: bool, n_actions: int | None, action_dim: int,
                 hidden: Sequence[int], normalizer: ObsNormalizer, layer_norm: bool = False,
                 reward_scale: float = 1.0):
        super().__init__()
        self.discrete = discrete
        self.normalizer = normalizer
        self.reward_scale = float(reward_scale)  # Q = net / reward_scale: the net's outputs are in scaled units
        in_dim, out_dim = (obs_dim, n_actions) if discrete else (obs_dim + action_dim, 1)
        self.net = mlp(in_dim, out_dim, hidden, layer_norm=layer_norm)

    def q_all(self, obs: torch.Tensor) -> torch.Tensor:
        """Q(s, .) of shape (B, A) (discrete only)."""
        return self.net(self.normalizer(obs)) / self.reward_scale

    def q(self, obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
        """Q(s, a) of shape (B,): at the given actions ((B,) long, or (B, act_dim) float)."""
        if self.discrete:
            return self.q_all(obs).gather(1, actions.long().view(-1, 1)).squeeze(1)
        return self.net(torch.cat([self.normalizer(obs), actions], -1)).squeeze(-1) / self.reward_scale

    def value(self, obs: torch.Tensor, pi: torch.Tensor) -> torch.Tensor:
        """V^pi(s) of shape (B,): sum_a pi(a | s) Q(s, a) given pi's (B, A) probabilities, or Q(s, pi(s)) given
        pi's (B, act_dim) actions."""
        return (pi * self.q_all(obs)).sum(-1) if self.discrete else self.q(obs, pi)


@dataclass
class FQEEstimate:
    """FQE's estimate of a policy's value: the mean of V^pi(s0) over the log's episodes, with its bootstrap
    interval (95%, over episodes; NaN when `bootstrap` is 0)."""

    value: float
    ci_low: float
    ci_high: float
    initial_values: np.ndarray  # V^pi(s0) of each episode, (E,)
    steps: int
    final_td_loss: float  # mean TD loss of the last `log_every` steps
    seconds: float
    gamma: float = 0.99
    td_loss_curve: list[tuple[int, float]] = field(default_factory=list)  # (step, mean TD loss of its window)
    q_function: FittedQ | None = None  # the fitted Q^pi (for doubly robust estimates and diagnostics)
    diverged_at: int | None = None  # fit_fqe_stacked: the step whose TD loss was non-finite (value is then NaN)

    def summary(self) -> dict[str, Any]:
        """The numbers, as JSON-ready values (no arrays of the episodes, no network)."""
        return {"value": self.value, "ci_low": self.ci_low, "ci_high": self.ci_high,
                "episodes": int(len(self.initial_values)), "steps": self.steps, "final_td_loss": self.final_td_loss,
                "seconds": self.seconds, "gamma": self.gamma}


def fqe_target(q_next: torch.Tensor, next_pi: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor,
               gamma: float) -> torch.Tensor:
    """y = r + gamma * (1 - terminal) * V'(s'), with V'(s') = sum_a' pi(a' | s') Q'(s', a') for `q_next` (B, A)
    and `next_pi` (B, A) probabilities, or V'(s') = Q'(s', pi(s')) when `next_pi` is None and `q_next` is (B,)."""
    v_next = q_next if next_pi is None else (next_pi * q_next).sum(-1)
    return rewards + gamma * (1.0 - terminations) * v_next


def check_log(dataset: OfflineDataset, where: str) -> None:
    """A ValueError when the log cannot be evaluated on: no transitions, or NaN/inf in what the estimators read."""
    if len(dataset) == 0 or dataset.n_episodes == 0:
        raise ValueError(f"{where}: the log is empty (0 transitions); evaluate on a dataset with episodes")
    for name in ("observations", "next_observations", "rewards") + (() if dataset.discrete else ("actions",)):
        if not bool(torch.isfinite(getattr(dataset, name)).all()):
            raise ValueError(f"{where}: the log's '{name}' hold NaN or inf; clean the data (drop or repair those "
                             "steps) before evaluating on it")


def policy_outputs(policy: Any, observations: torch.Tensor, dataset: OfflineDataset, where: str) -> torch.Tensor:
    """pi's answer for every row of `observations`, checked: (N, A) probabilities (discrete) or (N, act_dim)
    actions (continuous), computed in chunks without gradients, on the log's device."""
    check_policy_kind(policy, dataset.discrete)
    parts = []
    with torch.no_grad():
        for chunk in observations.split(POLICY_CHUNK):
            out = policy.probs(chunk) if dataset.discrete else policy.actions(chunk)
            if dataset.discrete:
                out = check_discrete_probs(out, chunk.shape[0], int(dataset.n_actions), where)
            else:
                out = check_continuous_actions(out, chunk.shape[0], dataset.action_dim, where)
            parts.append(out.to(observations.device))
    return torch.cat(parts)


def checked_answers(out: torch.Tensor, dataset: OfflineDataset, where: str) -> torch.Tensor:
    """A policy's answers at every row of the log, checked as `policy_outputs` checks them."""
    if dataset.discrete:
        return check_discrete_probs(out, len(dataset), int(dataset.n_actions), where)
    return check_continuous_actions(out, len(dataset), dataset.action_dim, where)


def log_answers(policy: Any, dataset: OfflineDataset, where: str) -> LogAnswers | None:
    """The checked answers of a history-dependent policy along the log (`on_log`, offline_rl.ope.policy), or None
    for a policy without `on_log` (a policy of the observation, asked through `policy_outputs`)."""
    if not hasattr(policy, "on_log"):
        return None
    check_policy_kind(policy, dataset.discrete)
    with torch.no_grad():
        answers = policy.on_log(dataset)
    if not isinstance(answers, LogAnswers):
        raise ValueError(f"{where}: the policy's on_log(dataset) returned {type(answers).__name__}; return a "
                         "LogAnswers(at_rows, at_next), one answer per row of the log in each")
    for name in ("at_rows", "at_next"):
        out = getattr(answers, name)
        rows = out.shape[0] if isinstance(out, torch.Tensor) else None
        if rows != len(dataset):
            raise ValueError(f"{where}: the policy's on_log(...).{name} has {rows} rows, the log {len(dataset)}; "
                             "answer at every row of the log")
    return LogAnswers(checked_answers(answers.at_rows, dataset, where).to(dataset.device),
                      checked_answers(answers.at_next, dataset, where).to(dataset.device))


def answers_at_rows(policy: Any, dataset: OfflineDataset, where: str) -> torch.Tensor:
    """pi's answer at every row's state s_t (importance sampling's pi(a_t | .)): pi(. | s_t) of a policy of the
    observation, pi(. | h_t) along the log's history of one with `on_log`."""
    answers = log_answers(policy, dataset, where)
    return policy_outputs(policy, dataset.observations, dataset, where) if answers is None else answers.at_rows


def answers_for_fqe(policy: Any, dataset: OfflineDataset, where: str) -> tuple[torch.Tensor, torch.Tensor]:
    """(pi at every row's next state s', pi at every episode's initial state s_0): FQE's two questions. A policy
    with `on_log` answers with the log's history up to s' (the approximation offline_rl.ope.policy describes)
    and, at s_0, with its answer at the episode's first row."""
    answers = log_answers(policy, dataset, where)
    if answers is None:
        return (policy_outputs(policy, dataset.next_observations, dataset, where),
                policy_outputs(policy, dataset.observations[dataset.episode_starts], dataset, where))
    return answers.at_next, answers.at_rows[dataset.episode_starts]


def logged_next_actions(dataset: OfflineDataset) -> torch.Tensor:
    """The action the log took at s', for every transition (N,): the next row's action within the episode (at an
    episode's last step, where the log has none, its own action; the terminal mask or the time-out ends it)."""
    nxt = torch.arange(len(dataset), device=dataset.device) + 1
    last = dataset.timesteps == dataset.episode_lengths[dataset.episode_ids] - 1
    nxt = torch.where(last, nxt - 1, nxt)
    return dataset.actions[nxt]


TargetFn = Callable[..., torch.Tensor]  # a learner's target (exercise 4): keyword arguments, see `fit_fqe`


def fit_fqe(policy: Any, dataset: OfflineDataset, config: FQEConfig | None = None, progress: bool = True,
            target_fn: TargetFn | None = None) -> FQEEstimate:
    """Fit Q^pi on the log by FQE (the module docstring's equations) and estimate V^pi at the initial states.

    `policy`: a TargetPolicy (`offline_rl.ope.policy`) of the log's action space, taking raw observations.
    `target_fn` (discrete logs only; exercise 4) replaces `fqe_target`: it is called with the keyword arguments
    q_next_online (B, A) Q(s', .) of the network being trained (detached), q_next_target (B, A) Q'(s', .),
    next_policy_probs (B, A) pi(. | s'), next_logged_actions (B,) the log's action at s', rewards (B,),
    terminations (B,), gamma, and returns the (B,) target y.
    """
    config = config or FQEConfig()
    check_log(dataset, "fit_fqe")
    if target_fn is not None and not dataset.discrete:
        raise ValueError("fit_fqe: target_fn is for discrete logs (exercise 4); a continuous log uses fqe_target")
    t0 = time.perf_counter()
    device = get_device(config.device)
    data = dataset.to(device)
    c = config
    # pi is fixed: its answer at every s' (and s0) is computed once, before the loop.
    next_pi, initial_pi = answers_for_fqe(policy, data, "fit_fqe")
    initial_obs = data.observations[data.episode_starts]
    next_logged = logged_next_actions(data) if target_fn is not None else None
    with torch.random.fork_rng(devices=[device] if device.type == "cuda" else []):
        torch.manual_seed(c.seed)  # the networks' initialisation, without touching the caller's random state
        mean, std = data.obs_stats()
        normalizer = ObsNormalizer(mean, std, enabled=c.normalize_obs)
        q = FittedQ(data.obs_dim, data.discrete, data.n_actions, data.action_dim, c.hidden, normalizer,
                    layer_norm=c.layer_norm, reward_scale=c.reward_scale).to(device)
    q_target = copy.deepcopy(q).requires_grad_(False)
    optimizer = make_adam(q.net.parameters(), c.lr)
    sampler = EpochSampler(data, c.batch_size, seed=c.seed)
    bounds = data.value_bounds(c.gamma) if c.clip_target else None  # no return lies outside them
    curve: list[tuple[int, float]] = []
    window: list[torch.Tensor] = []
    bar = progress_bar(total=c.steps, desc="FQE", dynamic_ncols=True, mininterval=1.0) if progress else None
    try:
        for step in range(1, c.steps + 1):
            idx = sampler.sample_indices()
            obs, next_obs = data.observations[idx], data.next_observations[idx]
            rewards, terminations = data.rewards[idx], data.terminations[idx]
            with torch.no_grad():
                if not data.discrete:  # y = r + gamma (1 - d) Q'(s', pi(s'))
                    y = fqe_target(q_target.q(next_obs, next_pi[idx]), None, rewards, terminations, c.gamma)
                elif target_fn is None:  # y = r + gamma (1 - d) sum_a' pi(a'|s') Q'(s', a')
                    y = fqe_target(q_target.q_all(next_obs), next_pi[idx], rewards, terminations, c.gamma)
                else:
                    y = target_fn(q_next_online=q.q_all(next_obs), q_next_target=q_target.q_all(next_obs),
                                  next_policy_probs=next_pi[idx], next_logged_actions=next_logged[idx],
                                  rewards=rewards, terminations=terminations, gamma=c.gamma)
                if bounds is not None:  # y = clip(y, lower, upper): a target no return allows is extrapolation
                    y = y.clamp(bounds["lower"], bounds["upper"])
            # The loss in the net's units, (net - reward_scale y)^2: with reward_scale 1 the TD loss itself.
            loss = (q.q(obs, data.actions[idx]) - y).mul(c.reward_scale).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            if c.max_grad_norm is not None:
                torch.nn.utils.clip_grad_norm_(q.net.parameters(), c.max_grad_norm)
            optimizer.step()
            polyak_update(q_target, q, c.target_tau)
            window.append(loss.detach() / c.reward_scale ** 2)  # the TD loss in the log's units
            if step % c.log_every == 0 or step == c.steps:
                mean_loss = float(torch.stack(window).mean())  # one sync per window
                window = []
                curve.append((step, mean_loss))
                if not math.isfinite(mean_loss):
                    raise FloatingPointError(f"fit_fqe: the TD loss became {mean_loss} by step {step}; lower lr, "
                                             "or check the rewards' scale")
                if bar is not None:
                    bar.update(step - bar.n)
                    bar.set_postfix(td_loss=f"{mean_loss:.4g}", refresh=False)
    finally:
        if bar is not None:
            bar.close()
    with torch.no_grad():
        initial_values = q.value(initial_obs, initial_pi).double().cpu().numpy()
    low, high = bootstrap_interval(initial_values, c.bootstrap, c.seed)
    return FQEEstimate(value=float(initial_values.mean()), ci_low=low, ci_high=high, initial_values=initial_values,
                       steps=c.steps, final_td_loss=curve[-1][1], seconds=time.perf_counter() - t0, gamma=c.gamma,
                       td_loss_curve=curve, q_function=q.eval())


def td_loss_trend(curve: Sequence[tuple[int, float]], last: float = 0.25) -> float:
    """How the TD loss moved over the last `last` of a fit: the mean of the loss windows in the second half of
    that stretch divided by the mean in its first half (> 1: still rising, FQE extrapolating; about 1: settled).
    NaN when the curve has fewer than two windows there."""
    if not 0.0 < last <= 1.0:
        raise ValueError(f"td_loss_trend: last must be in (0, 1], got {last}")
    losses = np.asarray([loss for _, loss in curve], dtype=np.float64)
    tail = losses[len(losses) - max(int(round(last * len(losses))), 0):] if len(losses) else losses
    if len(tail) < 2:
        return math.nan
    half = len(tail) // 2
    return float(tail[half:].mean() / tail[:half].mean())


def bootstrap_interval(values: np.ndarray, resamples: int, seed: int = 0, level: float = 0.95
                       ) -> tuple[float, float]:
    """The percentile bootstrap interval of the mean of `values` (one per episode): resample them with
    replacement `resamples` times, and read the (1 - level)/2 and (1 + level)/2 quantiles of the means.
    (NaN, NaN) when `resamples` is 0."""
    values = np.asarray(values, dtype=np.float64)
    if resamples == 0:
        return math.nan, math.nan
    rng = np.random.default_rng(seed)
    means = values[rng.integers(len(values), size=(resamples, len(values)))].mean(1)
    low, high = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return float(low), float(high)


__all__ = ["PEN_FQE", "FQEConfig", "FQEEstimate", "FittedQ", "answers_at_rows", "answers_for_fqe",
           "bootstrap_interval", "check_log", "checked_answers", "fit_fqe", "fqe_target", "log_answers",
           "logged_next_actions", "policy_outputs", "td_loss_trend"]
