"""Exercise 3's plumbing: the package's Decision Transformer, trained and run with the learner's four parts.

The learner writes the places where the episode's DT sketch was wrong (exercises/ex3_return_dial.py):
1. `window_returns_to_go(episode_rewards, start, length)`: the returns-to-go of a window of one episode;
2. `action_loss(token_logits, actions, mask)`: which output is compared with which action;
3. `next_return_to_go(returns_to_go, rewards, dones, target_return)`: the target while acting;
4. `causal_mask(n_tokens)`: which tokens each token's output may use.
Here they replace, one for one, what `offline_rl.algos.decision_transformer` does (its sampler's returns-to-go,
`action_loss` at the state tokens, `next_return_to_go` in `DTPolicy`, `causal_mask` in the model's attention,
in training and in acting); everything else (model, optimizer, training loop, evaluator) is the package's.
`parts` is any object with the four functions: the learner's module or the solution's.

The data (`dial_dataset`) is lesson 4's: mixed CartPole without heuristic-only episodes, so its best episode
lies below CartPole's cap of 500 and "the achieved return stops at the data's best" is a claim that can fail.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable, Sequence

import numpy as np
import torch

from offline_rl import runs
from offline_rl.algos import decision_transformer as dt
from offline_rl.algos import make_config
from offline_rl.course import cartpole
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.training import train

PART_NAMES = ("window_returns_to_go", "action_loss", "next_return_to_go", "causal_mask")
# Lesson 4's mix: random fractions 1.0 (return ~20) to 0.5 (up to ~300), no heuristic-only episodes (return 500).
DIAL_RANDOM_FRACTIONS = (1.0, 0.9, 0.7, 0.5)


def dial_dataset(episodes_per_fraction: int, seed: int = 0, device: str | torch.device = "cpu") -> OfflineDataset:
    """Mixed CartPole data whose best episode is below the cap (see `return_cap`): the exercise's and the check's."""
    return cartpole.mixed_quality_dataset(episodes_per_fraction, DIAL_RANDOM_FRACTIONS, seed=seed, device=device)


def return_cap(dataset: OfflineDataset) -> float:
    """The highest return an episode can have: CartPole pays 1 per step, so its step limit (500)."""
    limit = DatasetSpec.from_dataset(dataset).max_episode_steps
    if not limit:
        raise ValueError("the dataset records no max_episode_steps, so its return cap is unknown")
    return float(limit)


def learner_rtg_table(dataset: OfflineDataset, context: int, window_returns_to_go) -> torch.Tensor:
    """(N, K) returns-to-go of the window that ends at each transition, computed by the learner's part 1.

    The window ending at row e covers steps max(episode start, e - K + 1) .. e of e's episode; it is
    right-aligned in its row (left-padding is 0), as `TrajectorySampler.window` lays windows out.
    """
    N, K = len(dataset), int(context)
    table = torch.zeros(N, K)
    rewards = dataset.rewards.float().cpu()
    for ep in range(dataset.n_episodes):
        s, n = int(dataset.episode_starts[ep]), int(dataset.episode_lengths[ep])
        ep_rewards = rewards[s:s + n]
        for t in range(n):  # the window that ends at step t of this episode
            start = max(0, t - K + 1)
            length = t - start + 1
            out = torch.as_tensor(window_returns_to_go(ep_rewards.clone(), start, length), dtype=torch.float32)
            if out.shape != (length,):
                raise ValueError(f"window_returns_to_go(rewards of an episode of {n} steps, start={start}, "
                                 f"length={length}) returned shape {tuple(out.shape)}; expected ({length},)")
            table[s + t, K - length:] = out
    return table.to(dataset.device)


class LearnerSampler(dt.TrajectorySampler):
    """The package's window sampler, with the returns-to-go of the learner's part 1."""

    def __init__(self, dataset: OfflineDataset, context: int, batch_size: int, rtg_scale: float, max_timestep: int,
                 window_returns_to_go, seed: int = 0):
        super().__init__(dataset, context, batch_size, rtg_scale, max_timestep, seed=seed)
        self.rtg_windows = learner_rtg_table(dataset, context, window_returns_to_go) / self.rtg_scale

    def window(self, end: torch.Tensor) -> dt.TrajectoryBatch:
        batch = super().window(end)
        batch.returns_to_go = self.rtg_windows[end] * batch.mask
        return batch


def learner_causal_mask(causal_mask: Callable) -> Callable:
    """The model's `causal_mask(n_tokens, device)` from the learner's `causal_mask(n_tokens)` (part 4)."""

    def mask_on(n_tokens: int, device: str | torch.device | None = None) -> torch.Tensor:
        allowed = torch.as_tensor(causal_mask(n_tokens))
        if allowed.shape != (n_tokens, n_tokens) or allowed.dtype != torch.bool:
            raise ValueError(f"causal_mask({n_tokens}) returned a {allowed.dtype} tensor of shape "
                             f"{tuple(allowed.shape)}; expected bool of shape ({n_tokens}, {n_tokens})")
        return allowed.to(device)

    return mask_on


class LearnerAgent(dt.DecisionTransformerAgent):
    """The package's Decision Transformer trained on the learner's part 2 (fed the outputs at all 3K tokens)."""

    learner_action_loss: Callable | None = None  # action_loss(token_logits, actions, mask) -> loss

    def loss(self, batch: dt.TrajectoryBatch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        token_logits = self.predict(batch, all_tokens=True)  # (B, 3K, n_actions): R_1, s_1, a_1, R_2, ...
        loss = self.learner_action_loss(token_logits, batch.actions, batch.mask)
        return loss, {"loss_action": loss.detach()}


@dataclass(frozen=True)
class LearnerDT:
    """Exercise 3's algorithm for `runs.build`: the package's Decision Transformer (its config, presets and fields)
    as a LearnerAgent with the learner's parts 2 and 4, trained on a LearnerSampler with part 1. `parts`: any object
    with the four functions."""

    parts: Any

    def make_agent(self, spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
                   dataset: OfflineDataset | None = None, **overrides) -> LearnerAgent:
        """`dt.make_agent`'s agent, as a LearnerAgent: the learner's `action_loss`, and `causal_mask` in the model
        (in training and in acting)."""
        agent = LearnerAgent.from_spec(spec, make_config(dt.DTConfig, preset, dt.PRESETS, overrides, "dt"), device)
        agent.learner_action_loss = self.parts.action_loss
        agent.model.causal_mask = learner_causal_mask(self.parts.causal_mask)
        return agent

    def make_sampler(self, dataset: OfflineDataset, agent: LearnerAgent, seed: int = 0) -> LearnerSampler:
        """`dt.make_sampler`'s windows, with the returns-to-go of the learner's `window_returns_to_go`."""
        c = agent.config
        return LearnerSampler(dataset.to(agent.device), c.context, c.batch_size, c.rtg_scale, c.max_timestep,
                              self.parts.window_returns_to_go, seed=seed)


def train_with_parts(parts: Any, dataset: OfflineDataset, steps: int, seed: int = 0, device: str = "cpu",
                     preset: str | None = "tiny", **overrides) -> LearnerAgent:
    """A Decision Transformer trained for `steps` updates with the learner's parts 1, 2 and 4 (4 stays its mask
    when acting), built by `runs.build` (seed, agent, sampler) and trained by the shared loop."""
    if not dataset.discrete:
        raise ValueError("exercise 3 uses discrete actions (CartPole)")
    agent, sampler = runs.build(LearnerDT(parts), dataset, seed, preset, overrides, device=device)
    train(agent, sampler, steps, seed=seed, progress=False)
    return agent


def policy_with_parts(agent: dt.DecisionTransformerAgent, parts: Any, target_return: float) -> dt.DTPolicy:
    """The package's acting policy, with the learner's part 3 updating the requested return."""
    policy = agent.policy(target_return=target_return)
    policy.rtg_update = parts.next_return_to_go
    return policy


def dial_targets(best_return: float) -> list[float]:
    """Requested returns from 5% of the data's best to twice it (7 of the 9 at or below the best)."""
    return [float(best_return * f) for f in (0.05, 0.1, 0.2, 0.4, 0.6, 0.8, 1.0, 1.5, 2.0)]


def return_dial(agent: dt.DecisionTransformerAgent, parts: Any, env, targets: Sequence[float], episodes: int = 10,
                seed: int = 0) -> np.ndarray:
    """Achieved returns, (len(targets), episodes), on the same evaluation episodes for every target."""
    return np.stack([evaluate(policy_with_parts(agent, parts, g), env, episodes=episodes,
                              num_envs=min(episodes, 10), seed=seed).returns for g in targets])
