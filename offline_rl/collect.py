"""Collect offline datasets with a deliberately mediocre behaviour policy.

The behaviour policy mixes uniformly random actions with a half-decent heuristic: with probability
`random_fraction` (default 0.7) a random action, otherwise the heuristic's. The result is the kind of log
offline RL is for: broad coverage, mediocre returns.
- CartPole heuristic: push the cart towards where the pole is falling, `a = 1 if theta + 0.5*theta_dot > 0`.
- Gridworld heuristic: step right or down (towards the goal in the bottom-right corner).

`policy="misleading"` (CartPole) is a log where imitation is wrong: with probability `wrong_fraction` (default
0.6) the heuristic's *opposite* action, otherwise the heuristic's. In every state the data's most frequent action
is then the bad one, which is what behavioural cloning copies, while the good action is still taken in 40% of
the steps, often enough for a value-based method to learn that it is worth more.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from offline_rl.data import OfflineDataset, write_minari


def cartpole_heuristic(obs: np.ndarray, rng: np.random.Generator) -> int:
    return int(obs[2] + 0.5 * obs[3] > 0)


def gridworld_heuristic(obs: np.ndarray, rng: np.random.Generator) -> int:
    n = obs.shape[0]
    size = int(round(np.sqrt(n)))
    r, c = divmod(int(np.argmax(obs)), size)
    moves = ([1] if r < size - 1 else []) + ([3] if c < size - 1 else [])  # down, right
    return int(rng.choice(moves)) if moves else int(rng.integers(4))


HEURISTICS: dict[str, Callable[[np.ndarray, np.random.Generator], int]] = {
    "CartPole-v1": cartpole_heuristic,
    "offline_rl/GridWorld-v0": gridworld_heuristic,
}
POLICIES = ("mixed", "random", "heuristic", "misleading")
OPPOSITE_ACTIONS: dict[str, Callable[[int], int]] = {"CartPole-v1": lambda a: 1 - a}  # push the other way


@dataclass
class Collection:
    episodes: list[dict[str, np.ndarray]]
    random_mask: np.ndarray  # per step: True where the random branch chose the action
    env_id: str

    @property
    def returns(self) -> np.ndarray:
        return np.array([ep["rewards"].sum() for ep in self.episodes])


def collect(env_id: str = "CartPole-v1", episodes: int = 100, policy: str = "mixed",
            random_fraction: float = 0.7, seed: int = 0, env_kwargs: dict | None = None,
            act_fn: Callable[[np.ndarray, np.random.Generator], int] | None = None,
            wrong_fraction: float = 0.6) -> Collection:
    """Roll out the behaviour policy for `episodes` episodes; reproducible by `seed`.

    `policy`: "mixed" (random with probability `random_fraction`, else the heuristic), "random",
    "heuristic", or "misleading" (the heuristic's opposite with probability `wrong_fraction`, else the
    heuristic; `random_mask` then marks the wrong steps); `act_fn(obs, rng)` replaces the heuristic (any
    other policy, e.g. a trained agent's).
    """
    if policy not in POLICIES:
        raise ValueError(f"unknown behaviour policy '{policy}'; choose from {', '.join(POLICIES)}")
    if not 0.0 <= random_fraction <= 1.0:
        raise ValueError(f"random_fraction must be in [0, 1], got {random_fraction}")
    if not 0.0 <= wrong_fraction <= 1.0:
        raise ValueError(f"wrong_fraction must be in [0, 1], got {wrong_fraction}")
    if policy == "misleading" and env_id not in OPPOSITE_ACTIONS:
        raise ValueError(f"--policy misleading needs an environment whose heuristic has an opposite action "
                         f"({', '.join(OPPOSITE_ACTIONS)}), not {env_id}")
    heuristic = act_fn or HEURISTICS.get(env_id)
    if heuristic is None and policy != "random":
        raise ValueError(f"no heuristic for {env_id}; known: {', '.join(HEURISTICS)} (or use --policy random)")
    p_random = {"mixed": random_fraction, "random": 1.0, "heuristic": 0.0, "misleading": 0.0}[policy]
    p_wrong = wrong_fraction if policy == "misleading" else 0.0
    opposite = OPPOSITE_ACTIONS.get(env_id)
    env = gym.make(env_id, **(env_kwargs or {}))
    rng = np.random.default_rng(seed)
    env.action_space.seed(seed)
    out, mask = [], []
    try:
        for i in range(episodes):
            obs, _ = env.reset(seed=seed * 100_003 + i)
            ep = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
            while True:
                if p_wrong:  # misleading: the opposite of the heuristic, else the heuristic (`mask`: the wrong steps)
                    rand = rng.random() < p_wrong
                    a = opposite(heuristic(obs, rng)) if rand else heuristic(obs, rng)
                else:
                    rand = rng.random() < p_random
                    a = int(rng.integers(env.action_space.n)) if rand else heuristic(obs, rng)
                obs, r, term, trunc, _ = env.step(a)
                mask.append(rand)
                for k, v in (("observations", obs), ("actions", a), ("rewards", r), ("terminations", term),
                             ("truncations", trunc)):
                    ep[k].append(v)
                if term or trunc:
                    break
            out.append({"observations": np.asarray(ep["observations"], dtype=np.float32),
                        "actions": np.asarray(ep["actions"], dtype=np.int64),
                        "rewards": np.asarray(ep["rewards"], dtype=np.float64),
                        "terminations": np.asarray(ep["terminations"], dtype=bool),
                        "truncations": np.asarray(ep["truncations"], dtype=bool)})
    finally:
        env.close()
    return Collection(out, np.asarray(mask), env_id)


def collect_dataset(env_id: str = "CartPole-v1", episodes: int = 100, policy: str = "mixed",
                    random_fraction: float = 0.7, seed: int = 0, device: str = "cpu",
                    env_kwargs: dict | None = None, wrong_fraction: float = 0.6) -> OfflineDataset:
    """`collect(...)` as an OfflineDataset (in memory; see `save_collection` to store it in Minari)."""
    c = collect(env_id, episodes, policy, random_fraction, seed, env_kwargs, wrong_fraction=wrong_fraction)
    env = gym.make(env_id, **(env_kwargs or {}))
    meta = {"env_id": env_id, "max_episode_steps": env.spec.max_episode_steps if env.spec else None,
            "behaviour_policy": policy, "random_fraction": random_fraction, "seed": seed}
    if policy == "misleading":
        meta["wrong_fraction"] = wrong_fraction
    ds = OfflineDataset.from_episodes(c.episodes, env.observation_space, env.action_space, device=device,
                                      metadata=meta)
    env.close()
    return ds


def save_collection(collection: Collection, dataset_id: str, minari_path=None, description: str | None = None,
                    env_kwargs: dict | None = None):
    """Store a collection as a Minari dataset (written only once every episode is in memory)."""
    env = gym.make(collection.env_id, **(env_kwargs or {}))
    try:
        return write_minari(dataset_id, collection.episodes, env=env.spec, minari_path=minari_path,
                            observation_space=env.observation_space, action_space=env.action_space,
                            algorithm_name="offline-rl behaviour policy", description=description)
    finally:
        env.close()


def make_tiny_pen_dataset(dataset_id: str, minari_path, episodes: int = 4, steps: int = 20, seed: int = 0,
                          noise: float = 0.3) -> None:
    """Write a small Minari dataset of `AdroitHandPen-v1` with `steps`-step episodes (its env spec says so).

    Actions are a fixed random pose plus Gaussian noise, clipped to [-1, 1]: nothing an agent should do
    well on, only real pen transitions with D4RL's pen reference scores, so the whole pipeline (Minari,
    recover_environment, normalized scores) runs anywhere in seconds, with no dataset to download.
    """
    import gymnasium_robotics  # noqa: F401 - registers the Adroit envs

    spec = copy.deepcopy(gym.spec("AdroitHandPen-v1"))
    spec.max_episode_steps = steps
    env = gym.make(spec)
    rng = np.random.default_rng(seed)
    pose = rng.uniform(-0.5, 0.5, env.action_space.shape)
    eps = []
    for i in range(episodes):
        obs, _ = env.reset(seed=seed * 1000 + i)
        o, a, r, te, tr = [obs], [], [], [], []
        while True:
            act = np.clip(pose + noise * rng.standard_normal(pose.shape), -1, 1).astype(np.float32)
            obs, rew, term, trunc, _ = env.step(act)
            o.append(obs), a.append(act), r.append(rew), te.append(term), tr.append(trunc)
            if term or trunc:
                break
        eps.append({"observations": np.array(o), "actions": np.array(a), "rewards": np.array(r),
                    "terminations": np.array(te), "truncations": np.array(tr)})
    write_minari(dataset_id, eps, env=spec, minari_path=minari_path, observation_space=env.observation_space,
                 action_space=env.action_space, algorithm_name="fixed pose + noise",
                 description=f"{episodes} tiny {steps}-step pen episodes for tests",
                 ref_min_score=96.262799, ref_max_score=3076.8331017826877)
    env.close()
