"""Evaluate a policy for K episodes, several environments stepped together with batched policy calls.

A policy is anything with `act(obs_batch: np.ndarray) -> np.ndarray` (one action per env). Optional:
`reset(n_envs)` before the first step, and `observe(rewards, dones)` after every step (a sequence model
such as the Decision Transformer uses it to decrement its target return and to clear the history of
an env whose episode just ended). `TorchPolicy` wraps a torch function and runs it under
`torch.inference_mode()`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any, Callable, Protocol

import gymnasium as gym
import numpy as np
import torch

from offline_rl.utils import progress_bar


class Policy(Protocol):
    def act(self, obs: np.ndarray) -> np.ndarray: ...


class TorchPolicy:
    """Wrap `fn(obs_tensor) -> action_tensor` (batched) as a policy.

    `normalizer` (an `offline_rl.networks.ObsNormalizer`, or any module) is applied to the observations
    first: the same transform the agent's networks saw in training.
    """

    def __init__(self, fn: Callable[[torch.Tensor], torch.Tensor], device: str | torch.device = "cpu",
                 normalizer: Callable[[torch.Tensor], torch.Tensor] | None = None):
        self.fn, self.device, self.normalizer = fn, torch.device(device), normalizer

    def act(self, obs: np.ndarray) -> np.ndarray:
        with torch.inference_mode():
            x = torch.as_tensor(obs, dtype=torch.float32, device=self.device)
            if self.normalizer is not None:
                x = self.normalizer(x)
            return self.fn(x).cpu().numpy()


@dataclass
class EvalResult:
    returns: np.ndarray
    lengths: np.ndarray
    seconds: float
    normalized: np.ndarray | None = None  # x100 D4RL scale, when reference scores are known
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def mean(self) -> float:
        return float(self.returns.mean())

    @property
    def std(self) -> float:
        return float(self.returns.std())

    @property
    def episodes_per_s(self) -> float:
        return len(self.returns) / max(self.seconds, 1e-9)

    @property
    def steps_per_s(self) -> float:
        return float(self.lengths.sum()) / max(self.seconds, 1e-9)

    def summary(self) -> dict[str, Any]:
        out = {"return_mean": self.mean, "return_std": self.std, "returns": self.returns.tolist(),
               "length_mean": float(self.lengths.mean()), "episodes": len(self.returns),
               "episodes_per_s": self.episodes_per_s, "steps_per_s": self.steps_per_s}
        if self.normalized is not None:
            out["normalized_mean"] = float(self.normalized.mean())
            out["normalized_std"] = float(self.normalized.std())
        return out


def normalized_score(returns: np.ndarray | float, ref_min: float, ref_max: float) -> np.ndarray:
    """D4RL-normalized score x100: 100 * (R - ref_min) / (ref_max - ref_min); `minari.get_normalized_score`
    without the x100, from the reference scores the run recorded (DatasetSpec) rather than a loaded dataset
    (tests/test_evaluation.py checks the two agree)."""
    return 100.0 * (np.asarray(returns, dtype=np.float64) - ref_min) / (ref_max - ref_min)


def make_env_fn(env: str | Callable[[], gym.Env], **kwargs) -> Callable[[], gym.Env]:
    if callable(env):
        return env
    return lambda: gym.make(env, **kwargs)


def evaluate(policy: Policy, env: str | Callable[[], gym.Env], episodes: int = 10, num_envs: int = 8,
             seed: int = 0, ref_min_score: float | None = None, ref_max_score: float | None = None,
             progress: bool = False) -> EvalResult:
    """Run `policy` for exactly `episodes` episodes in `num_envs` environments stepped together.

    Episodes are assigned to environments up front (env i runs episodes i, i+n, ...), so the result
    does not favour short episodes; env i is seeded with `seed + i` and its later resets continue its
    own RNG, so the same seed and `num_envs` give the same episodes.
    """
    if episodes < 1:
        raise ValueError(f"episodes must be at least 1, got {episodes}")
    n = min(num_envs, episodes)
    env_fn = make_env_fn(env)
    venv = gym.vector.SyncVectorEnv([env_fn for _ in range(n)], autoreset_mode=gym.vector.AutoresetMode.SAME_STEP)
    quota = np.array([len(range(i, episodes, n)) for i in range(n)])
    done_count = np.zeros(n, dtype=int)
    ep_return = np.zeros(n)
    ep_len = np.zeros(n, dtype=int)
    returns: list[list[float]] = [[] for _ in range(n)]
    lengths: list[list[int]] = [[] for _ in range(n)]
    bar = None
    if progress:
        bar = progress_bar(total=episodes, desc="evaluate", leave=False)
    t0 = time.perf_counter()
    try:
        obs, _ = venv.reset(seed=seed)
        if hasattr(policy, "reset"):
            policy.reset(n)
        while (done_count < quota).any():
            actions = np.asarray(policy.act(obs))
            if isinstance(venv.single_action_space, gym.spaces.Discrete):
                actions = actions.astype(np.int64).reshape(n)
            obs, rew, term, trunc, _ = venv.step(actions)
            active = done_count < quota
            ep_return += rew * active
            ep_len += active
            ended = term | trunc
            if hasattr(policy, "observe"):
                policy.observe(rew, ended)
            for i in np.flatnonzero(ended & active):
                returns[i].append(float(ep_return[i]))
                lengths[i].append(int(ep_len[i]))
                done_count[i] += 1
                if bar is not None:
                    bar.update(1)
            ep_return[ended] = 0.0
            ep_len[ended] = 0
    finally:
        venv.close()
        if bar is not None:
            bar.close()
    seconds = time.perf_counter() - t0
    # Back to episode order i = env + n * k.
    order_r = [returns[i % n][i // n] for i in range(episodes)]
    order_l = [lengths[i % n][i // n] for i in range(episodes)]
    r = np.asarray(order_r)
    norm = None
    if ref_min_score is not None and ref_max_score is not None:
        norm = normalized_score(r, ref_min_score, ref_max_score)
    return EvalResult(returns=r, lengths=np.asarray(order_l), seconds=seconds, normalized=norm)
