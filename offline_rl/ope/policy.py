"""The policy an off-policy estimator evaluates: what it must answer, and how a trained agent answers it.

Every estimator of `offline_rl.ope` asks the evaluated ("target") policy pi one question about a batch of
RAW observations (as stored in the dataset; an agent normalises inside, as its `act` does):
- discrete actions: `probs(obs)` -> (B, n_actions), pi(a | s) for every action, each row summing to 1;
- continuous actions: `actions(obs)` -> (B, act_dim), the action pi takes in s (a deterministic policy).
FQE needs E_{a'~pi(.|s')} Q(s', a') = sum_a' pi(a'|s') Q(s', a'), importance sampling needs pi(a_t | s_t) of
the logged action: both come from `probs`.

A trained agent acts greedily (argmax). As a target of FQE that is fine; as a target of importance sampling
it gives pi(a | s) in {0, 1}, so every episode that leaves the argmax once gets weight 0 (see
`offline_rl.ope.importance_sampling`). `policy_from_agent(agent, temperature=T)` softens it into
pi(a | s) = softmax(score(s, .) / T)_a, from the same scores whose argmax the agent acts with (Q-values, or
the actor's logits), which keeps the greedy action the most likely one; T -> 0 gives the argmax back.

A policy of the episode so far, pi(a_t | h_t) with h_t = (s_0, a_0, r_0, ..., s_t) (the Decision Transformer: its
returns-to-go and its last K steps), cannot answer for an observation alone. It can answer along the log, where
h_t is the log's own history; such a policy has the optional method `on_log(dataset) -> LogAnswers`, and every
estimator uses it instead of `probs` / `actions` when it is there (a policy without it is evaluated as before):
- `at_rows[t]`: pi(. | h_t), its answer at every row's state s_t given the logged history up to s_t. Along a
  logged episode that is exactly the history the policy would have had, had it taken the logged actions, so
  per-decision importance sampling, rho_t = prod_{k <= t} pi(a_k | h_k) / mu(a_k | s_k), is exact for it (as
  for a Markov policy: the ratios are only ever needed along the logged trajectories). The estimate at the
  initial states reads `at_rows` at the episodes' first rows (h_0 = s_0).
- `at_next[t]`: pi(. | h_t, a_t, r_t, s'_t), its answer at every row's next state given the log's history up to
  s'_t. FQE regresses a Markov Q^pi(s, a); a history-dependent policy has none (its value at s depends on how s
  was reached), and FQE's target y = r + gamma (1 - d) sum_a' pi(a' | h') Q'(s', a') uses the log's history at
  s', where the policy's own trajectories would make other histories (other returns-to-go, other last steps).
  That is an approximation: FQE then fits the value of "act as the policy would after the log's history", and
  its estimate is only as good as that is for the policy's own episodes (lesson 7 measures how far off it is).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Protocol, runtime_checkable

import numpy as np
import torch
import torch.nn.functional as F

from offline_rl.algos.decision_transformer import DecisionTransformerAgent, greedy_actions_on_log
from offline_rl.networks import CategoricalActor, DiscreteQ


@runtime_checkable
class TargetPolicy(Protocol):
    """A policy to evaluate off-policy. `discrete` says which of the two methods it has:
    `probs(obs) -> (B, n_actions)` (discrete actions) or `actions(obs) -> (B, act_dim)` (continuous)."""

    discrete: bool


@dataclass
class LogAnswers:
    """A history-dependent policy's answers along a log (`on_log(dataset)`; the module docstring): discrete,
    (N, A) probabilities; continuous, (N, act_dim) actions. Row t of both is the log's row t."""

    at_rows: torch.Tensor  # pi(. | h_t): at s_t, given the log's history up to s_t
    at_next: torch.Tensor  # pi(. | h'_t): at s'_t, given the log's history up to s'_t (a_t and r_t included)


@dataclass
class DiscretePolicy:
    """pi(. | s) over `n_actions` actions from a function of a batch of raw observations, (B, obs_dim) ->
    (B, n_actions) probabilities."""

    probs_fn: Callable[[torch.Tensor], torch.Tensor]
    n_actions: int
    name: str = "policy"
    discrete: bool = True

    def probs(self, obs: torch.Tensor) -> torch.Tensor:
        return self.probs_fn(obs)


@dataclass
class ContinuousPolicy:
    """A deterministic continuous policy from a function (B, obs_dim) raw observations -> (B, act_dim)."""

    actions_fn: Callable[[torch.Tensor], torch.Tensor]
    action_dim: int
    name: str = "policy"
    discrete: bool = False

    def actions(self, obs: torch.Tensor) -> torch.Tensor:
        return self.actions_fn(obs)


class SampledActions:
    """A TargetPolicy as an environment policy (`offline_rl.evaluation.Policy`): numpy observations in, actions
    out, drawn from pi(. | s) with a seeded generator (discrete), or pi(s) itself (continuous). For the online
    check of an estimate: the simulator luxury the estimators do without."""

    def __init__(self, policy: Any, seed: int = 0, device: str | torch.device = "cpu"):
        self.policy, self.device = policy, torch.device(device)
        self.generator = torch.Generator(device=self.device).manual_seed(seed)

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            if not self.policy.discrete:
                return self.policy.actions(x).cpu().numpy()
            return torch.multinomial(self.policy.probs(x), 1, generator=self.generator).squeeze(1).cpu().numpy()


class DTLogPolicy:
    """The Decision Transformer as a target policy along a log (`on_log`, the module docstring): its greedy rule
    (the argmax of its prediction, as lesson 6 evaluates it; a continuous DT's action) at every row's context
    window, with the returns-to-go its `policy(target_return)` would have had, had it taken the logged actions
    (`offline_rl.algos.decision_transformer.greedy_actions_on_log`). It has no answer for an observation alone."""

    def __init__(self, agent: DecisionTransformerAgent, target_return: float | None = None, name: str = "DT"):
        self.agent, self.target_return, self.name = agent, target_return, name
        self.discrete = bool(agent.discrete)
        self._last: tuple[Any, LogAnswers] | None = None  # (the log, its answers): several estimators ask one log

    def on_log(self, dataset: Any) -> LogAnswers:
        if self._last is not None and self._last[0] is dataset:
            return self._last[1]
        at_rows, at_next = greedy_actions_on_log(self.agent, dataset, self.target_return)
        if not self.discrete:
            answers = LogAnswers(at_rows.float(), at_next.float())
        else:
            n_actions = int(self.agent.n_actions)
            answers = LogAnswers(greedy_probs(at_rows, n_actions), greedy_probs(at_next, n_actions))
        self._last = (dataset, answers)
        return answers

    def _no_markov_answer(self, obs: torch.Tensor) -> torch.Tensor:
        raise ValueError(f"{self.name} acts on the episode so far: it answers along a log only (on_log(dataset)), "
                         "not for observations alone; pass the log to the estimator, or evaluate it online")

    probs = actions = _no_markov_answer


def tabular_policy(table: torch.Tensor, name: str = "tabular") -> DiscretePolicy:
    """pi(a | s) = table[s, a] for one-hot observations of S states (the gridworld, the chain):
    the state is argmax of the observation. `table`: (S, A), rows summing to 1."""
    table = torch.as_tensor(table, dtype=torch.float32)
    if table.ndim != 2:
        raise ValueError(f"tabular_policy: table must be (states, actions), got shape {tuple(table.shape)}")
    return DiscretePolicy(lambda obs: table.to(obs.device)[obs.argmax(-1)], int(table.shape[1]), name)


def greedy_probs(actions: torch.Tensor, n_actions: int) -> torch.Tensor:
    """The one-hot pi(. | s) of a deterministic policy that takes `actions` (B,): 1 at the action, 0 elsewhere."""
    return F.one_hot(actions.long().view(-1), n_actions).float()


def softened_probs(scores: torch.Tensor, temperature: float) -> torch.Tensor:
    """pi(a | s) = exp(score_a / T) / sum_b exp(score_b / T): the softmax of the scores at temperature T > 0."""
    return torch.softmax(scores / temperature, dim=-1)


def _discrete_scores(agent: Any) -> Callable[[torch.Tensor], torch.Tensor] | None:
    """The function raw obs -> (B, A) scores whose argmax is the agent's action, or None when it has none:
    the actor's logits (BC, IQL with AWR extraction), else Q(s, .) (DQN, CQL, IQL with greedy extraction)."""
    uses_actor = getattr(getattr(agent, "config", None), "policy_extraction", "awr") == "awr"
    actor = getattr(agent, "actor", None)
    if actor is not None and uses_actor and getattr(agent, "discrete", True):
        def actor_logits(obs: torch.Tensor) -> torch.Tensor:
            actor.eval()  # no dropout when acting (as BC's `act`)
            with torch.no_grad():
                return actor(agent.normalizer(obs.to(agent.device)))
        return actor_logits
    if hasattr(agent, "q_values"):
        return agent.q_values
    return None


def _n_actions(agent: Any) -> int | None:
    """The number of discrete actions of an agent (its attribute, or the width of its Q-network's or
    categorical actor's output), or None for a continuous one."""
    if getattr(agent, "discrete", True) is False:
        return None
    if getattr(agent, "n_actions", None) is not None:
        return int(agent.n_actions)
    for name in ("q", "actor"):
        net = getattr(agent, name, None)
        if isinstance(net, (DiscreteQ, CategoricalActor)):
            return int(net.net[-1].out_features)
    return None


def policy_from_agent(agent: Any, *, temperature: float | None = None) -> DiscretePolicy | ContinuousPolicy:
    """The target policy of a trained agent (`offline_rl.algos`): raw observations in, as `agent.act`.

    - `temperature=None`: the agent's own greedy policy; discrete pi(. | s) is the one-hot of `agent.act(s)`.
    - `temperature=T > 0` (discrete only): pi(a | s) = softmax(score(s, .) / T), the scores being those the
      agent takes the argmax of (the actor's logits for BC and IQL-AWR, Q(s, .) for DQN, CQL, IQL-greedy).
    The Decision Transformer is refused: its action depends on the episode so far (returns-to-go, the last
    steps), not on the observation alone; `DTLogPolicy(agent)` evaluates it along the log's own histories.
    """
    if isinstance(agent, DecisionTransformerAgent):
        raise ValueError("the Decision Transformer acts on the episode so far (returns-to-go and its context), not on "
                         "the observation alone; evaluate it along the log's histories with "
                         "offline_rl.ope.policy.DTLogPolicy(agent), or online (`offline-rl evaluate`)")
    if not hasattr(agent, "act"):
        raise ValueError(f"{type(agent).__name__} has no act(obs) method; policy_from_agent needs an agent of "
                         "offline_rl.algos")
    if temperature is not None and not (isinstance(temperature, (int, float)) and temperature > 0):
        raise ValueError(f"temperature must be a number > 0 (or None for the greedy policy), got {temperature!r}")
    name = type(agent).__name__
    n_actions = _n_actions(agent)
    if n_actions is None:
        if temperature is not None:
            raise ValueError(f"{name} has continuous actions: a temperature softens discrete scores only; "
                             "evaluate its deterministic policy (temperature=None)")
        action_dim = getattr(agent, "action_scale", None)
        dim = int(action_dim.numel()) if action_dim is not None else int(agent.actor.net[-1].out_features) // 2
        return ContinuousPolicy(lambda obs: agent.act(obs).float(), dim, name)
    if temperature is None:
        return DiscretePolicy(lambda obs: greedy_probs(agent.act(obs), n_actions), n_actions, f"{name} (greedy)")
    scores = _discrete_scores(agent)
    if scores is None:
        raise ValueError(f"{name} has no action scores (Q-values or logits) to soften; use temperature=None")
    return DiscretePolicy(lambda obs: softened_probs(scores(obs).float(), float(temperature)), n_actions,
                          f"{name} (softmax, T={temperature:g})")


# ---------------------------------------------------------------------- what every estimator checks first
def check_discrete_probs(probs: Any, n_rows: int, n_actions: int, where: str) -> torch.Tensor:
    """`probs` as a (n_rows, n_actions) float tensor of probabilities; a ValueError saying what is wrong otherwise
    (another shape, another action count, NaN, negative entries, rows not summing to 1)."""
    if not isinstance(probs, torch.Tensor):
        raise ValueError(f"{where}: the policy's probs() returned {type(probs).__name__}; return a tensor (B, "
                         f"{n_actions})")
    if probs.ndim != 2 or probs.shape[0] != n_rows:
        raise ValueError(f"{where}: the policy's probs() returned shape {tuple(probs.shape)}; expected ({n_rows}, "
                         f"{n_actions}), one row of action probabilities per observation")
    if probs.shape[1] != n_actions:
        raise ValueError(f"{where}: the policy gives probabilities over {probs.shape[1]} actions, the log has "
                         f"{n_actions}; evaluate a policy trained on this dataset's action space")
    probs = probs.float()
    if not bool(torch.isfinite(probs).all()):
        raise ValueError(f"{where}: the policy's probabilities hold NaN or inf")
    if bool((probs < 0).any()) or not torch.allclose(probs.sum(-1), torch.ones_like(probs[:, 0]), atol=1e-4):
        raise ValueError(f"{where}: the policy's probabilities must be >= 0 with rows summing to 1 (a softmax, or "
                         "a one-hot for a greedy policy)")
    return probs


def check_continuous_actions(actions: Any, n_rows: int, action_dim: int, where: str) -> torch.Tensor:
    """`actions` as a (n_rows, action_dim) finite float tensor; a ValueError saying what is wrong otherwise."""
    if not isinstance(actions, torch.Tensor) or actions.shape != (n_rows, action_dim):
        shape = tuple(actions.shape) if isinstance(actions, torch.Tensor) else type(actions).__name__
        raise ValueError(f"{where}: the policy's actions() returned {shape}; expected ({n_rows}, {action_dim}), "
                         "one action of the log's action space per observation")
    if not bool(torch.isfinite(actions).all()):
        raise ValueError(f"{where}: the policy's actions hold NaN or inf")
    return actions.float()


def check_policy_kind(policy: Any, discrete: bool) -> None:
    """A ValueError when the policy's kind (discrete or continuous) is not the log's."""
    kind = getattr(policy, "discrete", None)
    if kind is None:
        raise ValueError(f"{type(policy).__name__} is not a TargetPolicy: it needs `discrete` and probs(obs) or "
                         "actions(obs) (see offline_rl.ope.policy; policy_from_agent wraps a trained agent)")
    if bool(kind) != bool(discrete):
        raise ValueError(f"the policy has {'discrete' if kind else 'continuous'} actions, the log "
                         f"{'discrete' if discrete else 'continuous'} ones; evaluate a policy of this dataset")


__all__ = ["ContinuousPolicy", "DTLogPolicy", "DiscretePolicy", "LogAnswers", "SampledActions", "TargetPolicy",
           "check_continuous_actions",
           "check_discrete_probs", "check_policy_kind", "greedy_probs", "policy_from_agent", "softened_probs",
           "tabular_policy"]
