"""Inverse reinforcement learning: recover a reward that explains expert behaviour.

Two methods, both from scratch:

1. `LinearIRL` - apprenticeship learning by the *projection method* (Abbeel & Ng, 2004). The reward is
   linear in features, R(s, a) = w . phi(s, a). The expert is summarised by its feature expectations
       mu_E = (1/m) sum_trajectories sum_t gamma^t phi(s_t, a_t).
   Each iteration solves the RL problem for the current w (any solver), measures the new policy's
   feature expectations mu_i, and projects mu_E onto the line through the previous projection:
       mu_bar_i = mu_bar_(i-1) + [(mu_i - mu_bar_(i-1)) . (mu_E - mu_bar_(i-1))]
                                 / ||mu_i - mu_bar_(i-1)||^2 * (mu_i - mu_bar_(i-1))
       w_(i+1)  = mu_E - mu_bar_i,      t_(i+1) = ||w_(i+1)||   (the margin; -> 0 as we match the expert)

2. `MaxEntIRL` - maximum-entropy IRL (Ziebart et al., 2008) with a reward *network* over state features.
   The demonstrations' log-likelihood under pi(tau) ~ exp(sum_t r(s_t)) has the gradient
       grad_theta L = E_expert-visits[grad r_theta(s)] - E_policy-visits[grad r_theta(s)],
   the difference between the expert's state visitation and that of the soft-optimal policy of the
   current reward. `update(expert_states, policy_states)` takes one Adam step on it.

`soft_value_iteration` and `state_visitation` compute, for a small tabular MDP given by its
`next_state[s, a]` table (deterministic, reward for the state you land in, as in `offline_rl.gridworld`),
the soft-optimal policy and its expected visitation that MaxEnt needs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import torch
import torch.nn as nn

from offline_rl.networks import mlp
from offline_rl.utils import get_device

Trajectory = Sequence[tuple]  # a list of (s, a, r, s') steps, as GridWorld.rollout returns


# ---------------------------------------------------------------------- the projection method
@dataclass
class LinearIRLConfig:
    gamma: float = 0.9  # discount of the feature expectations (match the solver's)
    n_iterations: int = 30
    epsilon: float = 1e-8  # stop once the margin t = ||mu_E - mu_bar|| falls below this
    seed: int = 0  # the random initial reward w_0 (whose optimal policy is pi_0)


@dataclass
class LinearIRLHistory:
    margins: list[float] = field(default_factory=list)  # t_i = ||mu_E - mu_bar_(i-1)||, one per iteration
    weights: list[np.ndarray] = field(default_factory=list)  # w_i handed to the solver
    feature_expectations: list[np.ndarray] = field(default_factory=list)  # mu_i of each solved policy
    policies: list = field(default_factory=list)
    gaps: list[float] = field(default_factory=list)  # ||mu_E - mu_i||, filled in at the end


def projection_step(mu_bar: np.ndarray, mu_i: np.ndarray, mu_e: np.ndarray) -> np.ndarray:
    """The projection method's update: the point of the line from mu_bar towards mu_i closest to mu_E,

        mu_bar' = mu_bar + [(mu_i - mu_bar) . (mu_E - mu_bar) / ||mu_i - mu_bar||^2] (mu_i - mu_bar).

    The next reward is w = mu_E - mu_bar', and its norm (the margin) never grows.
    """
    d = mu_i - mu_bar
    dd = float(d @ d)
    if dd == 0:  # the new policy has the same feature expectations: nothing to project onto
        return mu_bar
    return mu_bar + (float(d @ (mu_e - mu_bar)) / dd) * d


class LinearIRL:
    """Apprenticeship learning via the projection method, with a pluggable RL solver."""

    def __init__(self, config: LinearIRLConfig | None = None):
        self.config = config or LinearIRLConfig()
        self.history = LinearIRLHistory()
        self.mu_expert: np.ndarray | None = None

    def feature_expectations(self, trajectories: Sequence[Trajectory],
                             feature_fn: Callable[[int, int], np.ndarray]) -> np.ndarray:
        """mu = (1/m) sum_j sum_t gamma^t phi(s_t, a_t), over m trajectories of (s, a, ...) steps."""
        total = None
        for traj in trajectories:
            disc = self.config.gamma ** np.arange(len(traj))
            phis = np.stack([np.asarray(feature_fn(step[0], step[1]), dtype=np.float64) for step in traj])
            mu = disc @ phis
            total = mu if total is None else total + mu
        return total / len(trajectories)

    def learn_reward(self, expert_trajs: Sequence[Trajectory], feature_fn: Callable[[int, int], np.ndarray],
                     solver: Callable[[np.ndarray], tuple[object, Sequence[Trajectory]]],
                     n_iterations: int | None = None) -> np.ndarray:
        """Run up to `n_iterations` projection steps; return the w whose policy best matches mu_E.

        `solver(w)` solves the MDP for the reward w . phi and returns (policy, trajectories of that policy
        from the expert's start states); only the trajectories are used (for mu_i).
        """
        n_iterations = self.config.n_iterations if n_iterations is None else n_iterations
        mu_e = self.feature_expectations(expert_trajs, feature_fn)
        self.mu_expert = mu_e
        rng = np.random.default_rng(self.config.seed)
        w = rng.normal(size=mu_e.shape)  # pi_0: optimal for a random reward
        policy, trajs = solver(w)
        mu = self.feature_expectations(trajs, feature_fn)
        self.history.weights.append(w)
        self.history.policies.append(policy)
        self.history.feature_expectations.append(mu)
        mu_bar = mu
        w = mu_e - mu_bar
        for _ in range(n_iterations):
            t = float(np.linalg.norm(w))
            self.history.margins.append(t)
            if t < self.config.epsilon:
                break
            policy, trajs = solver(w)
            mu = self.feature_expectations(trajs, feature_fn)
            self.history.weights.append(w)
            self.history.policies.append(policy)
            self.history.feature_expectations.append(mu)
            mu_bar = projection_step(mu_bar, mu, mu_e)
            w = mu_e - mu_bar
        # The answer is the reward whose optimal policy came closest to the expert (the last w is
        # mu_E - mu_bar, which is 0 once a policy matches the expert exactly).
        gaps = [float(np.linalg.norm(mu_e - m)) for m in self.history.feature_expectations]
        self.best_iteration = int(np.argmin(gaps))
        self.history.gaps = gaps
        self.w = self.history.weights[self.best_iteration]
        return self.w


# ---------------------------------------------------------------------- maximum-entropy IRL
@dataclass
class MaxEntIRLConfig:
    feature_dim: int
    hidden: tuple[int, ...] = (32,)
    lr: float = 0.05
    seed: int = 0


class MaxEntIRL:
    """A reward network r_theta(features) -> scalar, trained by the MaxEnt visitation-matching gradient."""

    def __init__(self, config: MaxEntIRLConfig, device: str | torch.device | None = "cpu"):
        self.config = config
        self.device = get_device(device)
        gen_state = torch.random.get_rng_state()
        torch.manual_seed(config.seed)  # the init depends on the seed only, not on the global RNG
        self.reward_net: nn.Module = mlp(config.feature_dim, 1, config.hidden).to(self.device)
        torch.random.set_rng_state(gen_state)
        self.optimizer = torch.optim.Adam(self.reward_net.parameters(), lr=config.lr)

    def reward(self, features: torch.Tensor) -> torch.Tensor:
        """r_theta for a batch of feature vectors (B, feature_dim) -> (B,)."""
        return self.reward_net(features.to(self.device)).squeeze(-1)

    def update(self, expert_states: torch.Tensor, policy_states: torch.Tensor,
               expert_weights: torch.Tensor | None = None,
               policy_weights: torch.Tensor | None = None) -> dict[str, torch.Tensor]:
        """One Adam step on L = -(E_expert[r(s)] - E_policy[r(s)]).

        Without weights, each row is one visited state (a sample) and E is the mean over rows. With
        weights (e.g. expected visit counts per distinct state), E is the weighted sum, so the gradient
        is exactly sum_s (D_expert(s) - D_policy(s)) grad r(s).
        """
        r_e = self.reward(expert_states)
        r_p = self.reward(policy_states)
        e = r_e.mean() if expert_weights is None else (r_e * expert_weights.to(self.device)).sum()
        p = r_p.mean() if policy_weights is None else (r_p * policy_weights.to(self.device)).sum()
        loss = -(e - p)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        self.optimizer.step()
        return {"loss_maxent": loss.detach(), "expert_reward": e.detach(), "policy_reward": p.detach()}

    def state_dict(self) -> dict:
        return {"reward_net": self.reward_net.state_dict(), "optimizer": self.optimizer.state_dict()}

    def load_state_dict(self, state: dict) -> None:
        self.reward_net.load_state_dict(state["reward_net"])
        self.optimizer.load_state_dict(state["optimizer"])


def soft_value_iteration(next_state: np.ndarray, reward: np.ndarray, gamma: float = 0.9, tol: float = 1e-8,
                         max_iterations: int = 10_000) -> tuple[np.ndarray, np.ndarray]:
    """Soft-optimal policy of a deterministic tabular MDP (reward for the state you land in).

    Q(s, a) = r[s'] + gamma * V(s'),   V(s) = log sum_a exp Q(s, a),   pi(a | s) = exp(Q(s, a) - V(s)).
    Returns (pi of shape (S, A), V of shape (S,)).
    """
    r = np.asarray(reward, dtype=np.float64)
    v = np.zeros(next_state.shape[0])
    for _ in range(max_iterations):
        q = r[next_state] + gamma * v[next_state]
        qmax = q.max(1, keepdims=True)
        v_new = (qmax + np.log(np.exp(q - qmax).sum(1, keepdims=True))).squeeze(1)  # stable logsumexp
        if np.max(np.abs(v_new - v)) < tol:
            v = v_new
            break
        v = v_new
    q = r[next_state] + gamma * v[next_state]
    logits = q - q.max(1, keepdims=True)
    pi = np.exp(logits)
    return pi / pi.sum(1, keepdims=True), v  # normalised exactly, so visitation mass is conserved


def state_visitation(next_state: np.ndarray, policy: np.ndarray, start_dist: np.ndarray,
                     horizon: int) -> np.ndarray:
    """Expected visits of each state *landed in* over `horizon` steps, starting from `start_dist`.

    d_0 = start_dist;  d_(t+1)(s') = sum_(s, a: next(s, a) = s') d_t(s) pi(a | s);  returns sum_(t=1..H) d_t.
    """
    n_states = next_state.shape[0]
    d = np.asarray(start_dist, dtype=np.float64)
    total = np.zeros(n_states)
    for _ in range(horizon):
        flow = d[:, None] * policy  # (S, A) probability mass moving along each (s, a)
        d = np.bincount(next_state.ravel(), weights=flow.ravel(), minlength=n_states)
        total += d
    return total
