"""The offline signals a learner tries first, kept as controls for the estimators: each is cheap, and each can
point the wrong way (lesson 2's record: CQL alpha 10 keeps Q at 17-32 and returns 78, alpha 0 has Q of 700-1600
and returns 390).

- `own_initial_q`: the agent's own belief about its policy, mean over the log's initial states of
  Q(s0, pi(s0)) (discrete: the Q of its greedy action; continuous IQL: the minimum over its twin critics, as its
  losses take). An over-estimating Q scores high; a conservative one scores low, whatever the returns.
- `heldout_td_error`: the agent's own Q against its own policy's Bellman target on episodes it never trained
  on, mean_(s,a,r,s') (Q(s, a) - r - gamma (1 - terminal) Q(s', pi(s')))^2: how self-consistent Q is, not how
  high the return is. It takes the policy's action at s' whatever the agent trains with; the agent's own losses
  with its own targets (CQL's target network max, IQL's V(s')) are `agent.heldout_metrics(heldout)`
  (offline_rl.algos.heldout, what `train --holdout F` logs). For naive DQN without a target network the two agree.
- `action_log_likelihood`: mean_t log pi(a_t | s_t) of the log's actions under the target policy (with the
  share of steps where its most likely action is the logged one): how much pi looks like the behaviour, which is
  what BC maximises, and which says nothing about whether the behaviour was good.
"""

from __future__ import annotations

import math
from typing import Any, Callable

import torch

from offline_rl.data import OfflineDataset
from offline_rl.ope.fqe import answers_at_rows, check_log
from offline_rl.ope.policy import policy_from_agent


def agent_q_function(agent: Any) -> Callable[[torch.Tensor, torch.Tensor], torch.Tensor]:
    """The agent's own Q as a function (raw obs (B, obs_dim), actions) -> (B,), or a ValueError when it has none
    (BC, the Decision Transformer). Discrete agents: Q(s, a) of `q_values`; continuous IQL: the minimum over its
    critics, at the action mapped into the actor's (-1, 1) as its losses do."""
    if hasattr(agent, "q_values"):
        def discrete_q(obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            q_all = agent.q_values(obs)
            return q_all.gather(1, actions.to(q_all.device).long().view(-1, 1)).squeeze(1)
        return discrete_q
    if hasattr(agent, "q") and hasattr(agent, "action_scale"):
        def continuous_q(obs: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
            with torch.no_grad():
                x = agent.normalizer(obs.to(agent.device))
                scaled = (actions.to(agent.device) - agent.action_loc) / agent.action_scale
                return agent.q(x, scaled).min(0).values
        return continuous_q
    raise ValueError(f"{type(agent).__name__} has no Q-function; the proxies of its own Q apply to value-based agents "
                     "(naive DQN, CQL, IQL)")


def _greedy_actions(agent: Any, obs: torch.Tensor) -> torch.Tensor:
    with torch.no_grad():
        return agent.act(obs)


def own_initial_q(agent: Any, dataset: OfflineDataset) -> float:
    """mean over the log's initial states of the agent's Q(s0, pi(s0)), pi its own deterministic policy."""
    check_log(dataset, "own_initial_q")
    q = agent_q_function(agent)
    s0 = dataset.observations[dataset.episode_starts]
    return float(q(s0, _greedy_actions(agent, s0)).double().mean())


def heldout_td_error(agent: Any, heldout: OfflineDataset, gamma: float) -> float:
    """mean over the held-out transitions of (Q(s, a) - r - gamma (1 - terminal) Q(s', pi(s')))^2, with the agent's
    own Q and deterministic policy pi (the log's actions a at s; pi's at s')."""
    check_log(heldout, "heldout_td_error")
    q = agent_q_function(agent)
    obs, next_obs = heldout.observations, heldout.next_observations
    q_data = q(obs, heldout.actions).double()
    q_next = q(next_obs, _greedy_actions(agent, next_obs)).double()
    device = q_data.device
    target = heldout.rewards.double().to(device) + gamma * (1.0 - heldout.terminations.double().to(device)) * q_next
    return float((q_data - target).pow(2).mean())


def action_log_likelihood(policy: Any, dataset: OfflineDataset, min_prob: float = 1e-6) -> dict[str, float]:
    """How well the target policy predicts the log's actions.

    Discrete: {"log_likelihood": mean_t log max(pi(a_t | s_t), min_prob), "agreement": share of steps with
    argmax_a pi(a | s_t) = a_t}; a greedy policy has pi in {0, 1}, so its log-likelihood counts each disagreement
    as log(min_prob). Continuous (a deterministic pi): {"log_likelihood": mean_t -||pi(s_t) - a_t||^2 / 2, the
    log-density of a unit Gaussian around pi(s_t) up to its constant, "agreement": NaN}.
    `policy`: a TargetPolicy, or an agent (its greedy policy).
    """
    check_log(dataset, "action_log_likelihood")
    if not (hasattr(policy, "probs") or hasattr(policy, "actions")):  # an agent, not a TargetPolicy
        policy = policy_from_agent(policy)
    out = answers_at_rows(policy, dataset, "action_log_likelihood")
    if dataset.discrete:
        logged = out.gather(1, dataset.actions.view(-1, 1)).squeeze(1).double()
        return {"log_likelihood": float(logged.clamp_min(min_prob).log().mean()),
                "agreement": float((out.argmax(-1) == dataset.actions).double().mean())}
    sq = (out.double() - dataset.actions.double()).pow(2).sum(-1)
    return {"log_likelihood": float((-0.5 * sq).mean()), "agreement": math.nan}


__all__ = ["action_log_likelihood", "agent_q_function", "heldout_td_error", "own_initial_q"]
