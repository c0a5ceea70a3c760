"""One representation of an offline dataset, its validation, samplers, and Minari I/O.

A dataset is a flat table of N transitions (s, a, r, s', terminated, truncated) held as tensors on one
device, plus episode boundaries. `terminated` (the MDP ended: no bootstrap) and `truncated` (a time-out:
the state still had a future) are kept apart, because treating a time-out as terminal biases Q down.
"""

from __future__ import annotations

import copy
import math
import os
import shutil
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterable, Mapping

import gymnasium as gym
import minari
import numpy as np
import torch
from minari.data_collector import EpisodeBuffer

from offline_rl import gridworld  # noqa: F401 - registers offline_rl/GridWorld-v0 and the chain, which data may name
from offline_rl.utils import did_you_mean

_FIELDS = ("observations", "actions", "rewards", "terminations", "truncations")
PROFILE_QUANTILES = (0.0, 0.1, 0.25, 0.5, 0.75, 0.9, 1.0)  # the return quantiles `OfflineDataset.profile` gives


class DatasetNotFoundError(FileNotFoundError):
    """A Minari dataset id that is neither stored locally nor downloadable."""


@dataclass
class Batch:
    """A batch of transitions, every field a tensor with leading dimension B."""

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    terminations: torch.Tensor  # float 0/1: 1 means no bootstrap from s'

    def __len__(self) -> int:
        return self.rewards.shape[0]


def _bad_index(arr: np.ndarray) -> int | None:
    """First flat row index with a non-finite value, or None."""
    if not np.issubdtype(arr.dtype, np.number) and arr.dtype != np.bool_:
        return -1
    if arr.dtype == np.bool_ or np.issubdtype(arr.dtype, np.integer):
        return None
    bad = ~np.isfinite(arr.reshape(arr.shape[0], -1)).all(axis=1) if arr.ndim > 1 else ~np.isfinite(arr)
    idx = np.flatnonzero(bad)
    return int(idx[0]) if idx.size else None


def _as_array(value: Any, name: str, episode: int) -> np.ndarray:
    try:
        arr = np.asarray(value)
    except Exception as e:  # noqa: BLE001 - ragged lists etc.
        raise ValueError(f"episode {episode}: field '{name}' cannot be read as an array ({e})") from None
    if arr.dtype == object or not (np.issubdtype(arr.dtype, np.number) or arr.dtype == np.bool_):
        raise ValueError(f"episode {episode}: field '{name}' has dtype {arr.dtype}; expected numbers")
    if arr.ndim == 0:
        raise ValueError(f"episode {episode}: field '{name}' is a scalar; expected one entry per step")
    return arr


def validate_episode(ep: Mapping[str, Any], i: int, observation_space: gym.Space | None = None,
                     action_space: gym.Space | None = None) -> dict[str, np.ndarray]:
    """Check one episode; return its arrays. Raises ValueError naming the field, episode and step.

    `ep["observations"]` has T+1 rows (the last is the final next-observation, Minari's layout) or T rows
    with `ep["next_observations"]` of T rows; the other fields have T rows.
    """
    for name in _FIELDS:
        if name not in ep:
            raise ValueError(f"episode {i}: field '{name}' is missing")
    arrs = {name: _as_array(ep[name], name, i) for name in _FIELDS}
    T = arrs["rewards"].shape[0]
    if T == 0:
        raise ValueError(f"episode {i} is empty (0 steps); drop it or record at least one step")
    obs = arrs["observations"]
    if "next_observations" in ep and ep["next_observations"] is not None:
        nxt = _as_array(ep["next_observations"], "next_observations", i)
        if obs.shape[0] != T or nxt.shape[0] != T:
            raise ValueError(f"episode {i}: 'observations' has {obs.shape[0]} rows and 'next_observations' "
                             f"{nxt.shape[0]}, but 'rewards' has {T}; they must match")
        arrs["next_observations"] = nxt
    else:
        if obs.shape[0] != T + 1:
            raise ValueError(f"episode {i}: 'observations' has {obs.shape[0]} rows but 'rewards' has {T}; "
                             f"expected {T + 1} (one per step plus the final observation)")
        arrs["observations"], arrs["next_observations"] = obs[:-1], obs[1:]
    for name in ("actions", "terminations", "truncations"):
        if arrs[name].shape[0] != T:
            raise ValueError(f"episode {i}: '{name}' has {arrs[name].shape[0]} rows but 'rewards' has {T}")
    if arrs["rewards"].ndim != 1:
        raise ValueError(f"episode {i}: 'rewards' must be 1-D, got shape {arrs['rewards'].shape}")
    for name in ("observations", "next_observations", "actions", "rewards"):
        bad = _bad_index(arrs[name])
        if bad is not None:
            raise ValueError(f"episode {i}, step {bad}: field '{name}' holds NaN or inf; "
                             "clean the data (drop or repair those steps) before training")
    for name in ("terminations", "truncations"):
        a = arrs[name]
        if a.ndim != 1 or not np.isin(a, (0, 1)).all():
            step = int(np.flatnonzero(~np.isin(a.reshape(T, -1)[:, 0], (0, 1)))[0]) if a.ndim == 1 else 0
            raise ValueError(f"episode {i}, step {step}: field '{name}' must be 1-D booleans (0/1)")
    done = arrs["terminations"].astype(bool) | arrs["truncations"].astype(bool)
    if not done[-1]:
        raise ValueError(f"episode {i}, step {T - 1}: the episode ends with neither a termination nor a "
                         "truncation; mark its last step truncated=True if it was cut off")
    if done[:-1].any():
        step = int(np.flatnonzero(done[:-1])[0])
        raise ValueError(f"episode {i}, step {step}: 'terminations'/'truncations' is set before the last "
                         "step; split the episode there")
    if observation_space is not None and isinstance(observation_space, gym.spaces.Box):
        if arrs["observations"].shape[1:] != observation_space.shape:
            raise ValueError(f"episode {i}: field 'observations' has per-step shape {arrs['observations'].shape[1:]}"
                             f", the environment's observation space has {observation_space.shape}")
    if action_space is not None:
        act = arrs["actions"]
        if isinstance(action_space, gym.spaces.Discrete):
            if act.ndim == 2 and act.shape[1] == 1:
                act = act[:, 0]
            if act.ndim != 1:
                raise ValueError(f"episode {i}: field 'actions' has shape {act.shape}; a Discrete action "
                                 "space needs one integer per step")
            if not np.all(np.equal(np.mod(act, 1), 0)):
                step = int(np.flatnonzero(np.mod(act, 1) != 0)[0])
                raise ValueError(f"episode {i}, step {step}: field 'actions' is not an integer action")
            outside = (act < action_space.start) | (act >= action_space.start + action_space.n)
            if outside.any():
                raise ValueError(f"episode {i}, step {int(np.flatnonzero(outside)[0])}: field 'actions' = "
                                 f"{act[outside][0]} is outside Discrete({action_space.n})")
            arrs["actions"] = act.astype(np.int64)
        elif isinstance(action_space, gym.spaces.Box):
            if act.shape[1:] != action_space.shape:
                raise ValueError(f"episode {i}: field 'actions' has per-step shape {act.shape[1:]}, the "
                                 f"environment's action space has {action_space.shape}")
    return arrs


def check_top_fraction(value: Any) -> float:
    """`value` as a share of episodes to keep, a float in (0, 1]; a clear ValueError otherwise (0, 1.5, NaN)."""
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and 0.0 < value <= 1.0  # NaN fails too
    if not ok:
        raise ValueError(f"top_fraction must be a number in (0, 1], the share of the episodes (best return first) "
                         f"that filtered BC clones, e.g. 0.1 or 0.25 (1.0 keeps them all: plain BC); got {value!r}")
    return float(value)


@dataclass
class OfflineDataset:
    """N transitions as tensors on `device`, with episode boundaries.

    Fields (N rows each): observations, actions (long for discrete, float for continuous), rewards,
    next_observations, terminations, truncations (float 0/1), episode_ids, timesteps (step within the
    episode), returns_to_go (undiscounted sum of rewards from this step to the end of the episode).
    `episode_starts` and `episode_lengths` (E,) locate each episode in the table.
    """

    observations: torch.Tensor
    actions: torch.Tensor
    rewards: torch.Tensor
    next_observations: torch.Tensor
    terminations: torch.Tensor
    truncations: torch.Tensor
    episode_starts: torch.Tensor
    episode_lengths: torch.Tensor
    discrete: bool
    n_actions: int | None = None
    observation_space: gym.Space | None = None
    action_space: gym.Space | None = None
    metadata: dict = field(default_factory=dict)
    episode_ids: torch.Tensor = field(init=False)
    timesteps: torch.Tensor = field(init=False)
    returns_to_go: torch.Tensor = field(init=False)

    def __post_init__(self) -> None:
        dev = self.rewards.device
        E = self.episode_lengths.shape[0]
        self.episode_ids = torch.repeat_interleave(torch.arange(E, device=dev), self.episode_lengths)
        self.timesteps = torch.arange(len(self), device=dev) - self.episode_starts[self.episode_ids]
        # Suffix sums per episode: total of the episode minus the cumulative sum before step t.
        csum = torch.cumsum(self.rewards.double(), 0)
        ep_end = csum[self.episode_starts + self.episode_lengths - 1]
        before = csum - self.rewards.double()
        self.returns_to_go = (ep_end[self.episode_ids] - before).float()

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_episodes(cls, episodes: Iterable[Mapping[str, Any]], observation_space: gym.Space | None = None,
                      action_space: gym.Space | None = None, device: str | torch.device = "cpu",
                      metadata: dict | None = None, clip_actions: bool = False) -> "OfflineDataset":
        """Validate and concatenate episodes (dicts of arrays, Minari's layout: T+1 observations)."""
        eps = [validate_episode(ep, i, observation_space, action_space) for i, ep in enumerate(episodes)]
        if not eps:
            raise ValueError("the dataset has no episodes")
        first = eps[0]
        for i, ep in enumerate(eps[1:], start=1):
            for name in ("observations", "actions"):
                if ep[name].shape[1:] != first[name].shape[1:]:
                    raise ValueError(f"episode {i}: field '{name}' has per-step shape {ep[name].shape[1:]}, "
                                     f"episode 0 has {first[name].shape[1:]}")
        cat = {k: np.concatenate([ep[k] for ep in eps]) for k in first}
        if action_space is not None:
            discrete = isinstance(action_space, gym.spaces.Discrete)
        else:
            discrete = np.issubdtype(cat["actions"].dtype, np.integer) and cat["actions"].ndim == 1
        n_actions = None
        if discrete:
            n_actions = int(action_space.n) if action_space is not None else int(cat["actions"].max()) + 1
            actions = torch.as_tensor(cat["actions"].astype(np.int64))
        else:
            act = cat["actions"].astype(np.float32)
            if act.ndim == 1:
                act = act[:, None]
            if isinstance(action_space, gym.spaces.Box):
                lo, hi = action_space.low.astype(np.float32), action_space.high.astype(np.float32)
                outside = ((act < lo) | (act > hi)).any(axis=1)
                if outside.any():
                    frac = outside.mean()
                    warnings.warn(f"{frac:.1%} of the actions lie outside the action space "
                                  f"[{lo.min()}, {hi.max()}]" + ("; clipping them" if clip_actions else
                                                                  "; pass clip_actions=True to clip them"),
                                  stacklevel=2)
                    if clip_actions:
                        act = np.clip(act, lo, hi)
            actions = torch.as_tensor(act)
        lengths = torch.as_tensor([ep["rewards"].shape[0] for ep in eps], dtype=torch.long)
        starts = torch.cumsum(lengths, 0) - lengths
        f32 = lambda x: torch.as_tensor(np.asarray(x, dtype=np.float32))  # noqa: E731 - float32 throughout
        ds = cls(observations=f32(cat["observations"]), actions=actions, rewards=f32(cat["rewards"]),
                 next_observations=f32(cat["next_observations"]), terminations=f32(cat["terminations"]),
                 truncations=f32(cat["truncations"]), episode_starts=starts, episode_lengths=lengths,
                 discrete=discrete, n_actions=n_actions, observation_space=observation_space,
                 action_space=action_space, metadata=dict(metadata or {}))
        return ds.to(device)

    @classmethod
    def from_arrays(cls, observations, actions, rewards, next_observations, terminations, truncations,
                    **kwargs) -> "OfflineDataset":
        """Build from flat arrays of N transitions; episodes end where terminations or truncations is set."""
        arrays = {"observations": observations, "actions": actions, "rewards": rewards,
                  "next_observations": next_observations, "terminations": terminations,
                  "truncations": truncations}
        arrs = {k: _as_array(v, k, 0) for k, v in arrays.items()}
        n = arrs["rewards"].shape[0]
        for k, v in arrs.items():
            if v.shape[0] != n:
                raise ValueError(f"field '{k}' has {v.shape[0]} rows but 'rewards' has {n}; they must match")
        done = np.flatnonzero(arrs["terminations"].astype(bool) | arrs["truncations"].astype(bool))
        ends = list(done + 1)
        if not ends or ends[-1] != n:
            ends.append(n)  # the trailing unfinished piece is validated (and rejected) as an episode
        eps, start = [], 0
        for end in ends:
            eps.append({k: v[start:end] for k, v in arrs.items()})
            start = end
        return cls.from_episodes(eps, **kwargs)

    # ------------------------------------------------------------------ views
    def __len__(self) -> int:
        return int(self.rewards.shape[0])

    @property
    def n_episodes(self) -> int:
        return int(self.episode_lengths.shape[0])

    @property
    def device(self) -> torch.device:
        return self.rewards.device

    @property
    def obs_dim(self) -> int:
        return int(np.prod(self.observations.shape[1:]))

    @property
    def action_dim(self) -> int:
        return 1 if self.discrete else int(self.actions.shape[1])

    def to(self, device: str | torch.device) -> "OfflineDataset":
        device = torch.device(device)
        if self.rewards.device == device:
            return self
        t = lambda x: x.to(device)  # noqa: E731
        moved = OfflineDataset(t(self.observations), t(self.actions), t(self.rewards), t(self.next_observations),
                              t(self.terminations), t(self.truncations), t(self.episode_starts),
                              t(self.episode_lengths), self.discrete, self.n_actions, self.observation_space,
                              self.action_space, dict(self.metadata))
        if hasattr(self, "_minari"):
            moved._minari = self._minari
        return moved

    def episode_returns(self) -> torch.Tensor:
        """Undiscounted return of each episode, shape (E,)."""
        return self.returns_to_go[self.episode_starts]

    def top_episode_mask(self, fraction: float) -> tuple[torch.Tensor, float]:
        """(kept (E,) bool, R_(k)): which episodes are in the best `fraction` by return, by `top_episodes`' rule
        (k = max(1, floor(fraction * E)), every episode with a return >= the k-th highest R_(k) kept)."""
        fraction = check_top_fraction(fraction)
        returns = self.episode_returns()
        k = max(1, math.floor(round(fraction * self.n_episodes, 9)))
        threshold = torch.sort(returns, descending=True).values[k - 1]
        return returns >= threshold, float(threshold)

    def top_episodes(self, fraction: float) -> "OfflineDataset":
        """The episodes whose return is in the best `fraction` of them: the data of filtered BC (%BC).

        Ranked by the undiscounted return (`episode_returns`). With E episodes, k = max(1, floor(fraction * E))
        (CORL's rounding; `fraction * E` is first rounded to 9 decimals, so 0.29 * 100 keeps 29, not 28), and
        the result holds every episode whose return is >= R_(k), the k-th highest return. Ties at that
        threshold are all kept: which episodes are kept depends on the returns alone, never on their order in
        the file, so the result may hold more than k episodes but never fewer. `fraction` 1.0 keeps them all.
        The kept episodes keep their order; `metadata["episode_filter"]` records what was kept (counts, the
        threshold). A dataset is not changed after it is built, so the result is cached per fraction: the
        samplers of several seeds share one filtered dataset, as stacked training (`offline_rl.stacked`) needs.
        """
        fraction = check_top_fraction(fraction)
        cache = self.__dict__.setdefault("_top_episodes_cache", {})
        if fraction in cache:
            return cache[fraction]
        returns = self.episode_returns()
        kept, threshold = self.top_episode_mask(fraction)
        sub = self.episodes_where(kept)
        sub.metadata["episode_filter"] = {
            "top_fraction": fraction, "episodes_kept": int(kept.sum()), "episodes_total": self.n_episodes,
            "transitions_kept": len(sub), "transitions_total": len(self), "return_threshold": float(threshold),
            "kept_return_mean": float(returns[kept].double().mean()),
            "return_mean": float(returns.double().mean())}
        cache[fraction] = sub
        return sub

    def episodes_where(self, kept: torch.Tensor) -> "OfflineDataset":
        """The episodes where `kept` (E,) bool is True, in their order, as a dataset of their own (the same
        spaces and metadata; `recover_environment` still works)."""
        kept = torch.as_tensor(kept, dtype=torch.bool, device=self.device)
        if kept.shape != (self.n_episodes,):
            raise ValueError(f"episodes_where: kept must be one bool per episode, shape ({self.n_episodes},), got "
                             f"{tuple(kept.shape)}")
        rows = kept[self.episode_ids]  # (N,): the transitions of the kept episodes
        lengths = self.episode_lengths[kept]
        sub = OfflineDataset(self.observations[rows], self.actions[rows], self.rewards[rows],
                             self.next_observations[rows], self.terminations[rows], self.truncations[rows],
                             torch.cumsum(lengths, 0) - lengths, lengths, self.discrete, self.n_actions,
                             self.observation_space, self.action_space, dict(self.metadata))
        if hasattr(self, "_minari"):
            sub._minari = self._minari
        return sub

    def split_episodes(self, heldout_fraction: float, seed: int = 0) -> tuple["OfflineDataset", "OfflineDataset"]:
        """(training part, held-out part): whole episodes, drawn at random (seeded), never a split inside one.

        The held-out part has k = max(1, round(heldout_fraction * E)) of the E episodes, the training part the
        other E - k (at least one); both keep the episodes' order. A loss on the held-out episodes, which the
        model never trained on, measures whether it learned the behaviour or remembered its episodes.
        `metadata["holdout"]` of both records the split (fraction, seed, held-out episode indices).
        """
        if not 0.0 < float(heldout_fraction) < 1.0:
            raise ValueError(f"heldout_fraction must be in (0, 1), the share of the episodes held out; got "
                             f"{heldout_fraction}")
        if self.n_episodes < 2:
            raise ValueError(f"split_episodes needs at least 2 episodes to hold some out; this dataset has "
                             f"{self.n_episodes}")
        k = min(self.n_episodes - 1, max(1, round(float(heldout_fraction) * self.n_episodes)))
        order = torch.randperm(self.n_episodes, generator=torch.Generator().manual_seed(int(seed)))
        held = torch.zeros(self.n_episodes, dtype=torch.bool)
        held[order[:k]] = True
        record = {"heldout_fraction": float(heldout_fraction), "seed": int(seed), "episodes_heldout": k,
                  "episodes_total": self.n_episodes, "heldout_episodes": torch.nonzero(held).flatten().tolist()}
        train, heldout = self.episodes_where(~held), self.episodes_where(held)
        for part in (train, heldout):
            part.metadata["holdout"] = record
        return train, heldout

    def discounted_returns(self, gamma: float) -> torch.Tensor:
        """Monte-Carlo discounted return from every transition to its episode's end, shape (N,).

        This is what Q(s, a) of the behaviour policy should be on the data (for terminated episodes);
        computed backwards over time, all episodes at once.
        """
        n = len(self)
        r = self.rewards.double().cpu().numpy()
        ends = (self.episode_starts + self.episode_lengths - 1).cpu().numpy()
        is_end = np.zeros(n, dtype=bool)
        is_end[ends] = True
        g = np.zeros(n)
        acc = 0.0
        for i in range(n - 1, -1, -1):  # one pass over time; vectorising a scan buys nothing here
            acc = r[i] + (0.0 if is_end[i] else gamma * acc)
            g[i] = acc
        return torch.as_tensor(g, dtype=torch.float32, device=self.device)

    def episode(self, i: int) -> dict[str, torch.Tensor]:
        s, n = int(self.episode_starts[i]), int(self.episode_lengths[i])
        sl = slice(s, s + n)
        return {"observations": self.observations[sl], "actions": self.actions[sl],
                "rewards": self.rewards[sl], "next_observations": self.next_observations[sl],
                "terminations": self.terminations[sl], "truncations": self.truncations[sl]}

    def obs_stats(self, eps: float = 1e-3) -> tuple[torch.Tensor, torch.Tensor]:
        """Mean and std of the observations (std + eps, so constant features do not divide by zero)."""
        return self.observations.mean(0), self.observations.std(0) + eps

    def batch(self, idx: torch.Tensor) -> Batch:
        return Batch(self.observations[idx], self.actions[idx], self.rewards[idx], self.next_observations[idx],
                     self.terminations[idx])

    def describe(self) -> dict[str, Any]:
        ret = self.episode_returns().double().cpu().numpy()
        return {"episodes": self.n_episodes, "steps": len(self),
                "return_mean": float(ret.mean()), "return_std": float(ret.std()),
                "return_min": float(ret.min()), "return_max": float(ret.max()),
                "episode_length_mean": float(self.episode_lengths.double().mean()),
                "terminated_episodes": int(self.terminations.sum().item()),
                "truncated_episodes": int(self.truncations.sum().item()),
                "observation_space": str(self.observation_space), "action_space": str(self.action_space),
                "discrete": self.discrete,
                **{k: self.metadata[k] for k in ("dataset_id", "env_id", "max_episode_steps",
                                                 "ref_min_score", "ref_max_score") if k in self.metadata}}

    def profile(self, quantiles: tuple[float, ...] = PROFILE_QUANTILES) -> dict[str, Any]:
        """The data's shape, which lesson 6's rule is keyed on (`offline-rl dataset info` prints it).

        - `return_quantiles`: {q: the q-quantile of the episodes' (undiscounted) returns};
        - `best_quarter`: the episodes that filtered BC keeps at `top_fraction` 0.25 (`top_episode_mask`), their
          mean return against the mean of the rest, and their share of the transitions;
        - `episode_length`: min, median, mean, max steps;
        - `actions`: discrete, the count of each action; continuous, each dimension's min, max and mean.
        """
        ret = self.episode_returns().double().cpu().numpy()
        lengths = self.episode_lengths.cpu().numpy()
        kept, threshold = self.top_episode_mask(0.25)
        kept = kept.cpu().numpy()
        rest = ret[~kept]
        if self.discrete:
            counts = torch.bincount(self.actions.flatten(), minlength=self.n_actions or 0).cpu().tolist()
            actions: dict[str, Any] = {"counts": counts}
        else:
            act = self.actions.double().cpu().numpy()
            actions = {"min": act.min(0).tolist(), "max": act.max(0).tolist(), "mean": act.mean(0).tolist()}
        return {"return_mean": float(ret.mean()), "return_std": float(ret.std()),
                "return_quantiles": {float(q): float(np.quantile(ret, q)) for q in quantiles},
                "best_quarter": {"episodes": int(kept.sum()), "threshold": threshold,
                                 "return_mean": float(ret[kept].mean()),
                                 "rest_return_mean": float(rest.mean()) if rest.size else None,
                                 "transition_share": float(lengths[kept].sum() / lengths.sum())},
                "episode_length": {"min": int(lengths.min()), "median": float(np.median(lengths)),
                                   "mean": float(lengths.mean()), "max": int(lengths.max())},
                "actions": actions}

    def value_bounds(self, gamma: float) -> dict[str, float]:
        """What a value Q(s, a) can be, for `gamma`, given the data's rewards, and what the data's returns are.

        An episode of k >= 1 more steps with rewards in [r_min, r_max] has a discounted return in
        [r_min (1 - gamma^k) / (1 - gamma), r_max (1 - gamma^k) / (1 - gamma)]; over every k that is
            lower = min(r_min, r_min / (1 - gamma)),   upper = max(r_max, r_max / (1 - gamma))
        (k = 1 or k -> inf, by the signs). A Q outside [lower, upper] is one no return allows (lessons 1-2's
        warning sign); the Monte-Carlo discounted returns of the data (`discounted_returns`) are what the
        behaviour's own Q is, so a Q far above their maximum claims more than any logged episode got.
        """
        if not 0.0 <= gamma < 1.0:
            raise ValueError(f"gamma must be in [0, 1) for a bounded value, got {gamma}")
        r_min, r_max = float(self.rewards.min()), float(self.rewards.max())
        mc = self.discounted_returns(gamma).double()
        return {"gamma": float(gamma), "reward_min": r_min, "reward_max": r_max,
                "lower": min(r_min, r_min / (1.0 - gamma)), "upper": max(r_max, r_max / (1.0 - gamma)),
                "data_discounted_return_min": float(mc.min()), "data_discounted_return_mean": float(mc.mean()),
                "data_discounted_return_max": float(mc.max())}

    # ------------------------------------------------------------------ Minari
    @classmethod
    def from_minari(cls, dataset_id: str, minari_path: str | os.PathLike | None = None,
                    download: bool = True, device: str | torch.device = "cpu",
                    clip_actions: bool = False) -> "OfflineDataset":
        """Load a Minari dataset (from `minari_path`, $MINARI_DATASETS_PATH or ~/.minari; else download)."""
        mds = load_minari(dataset_id, minari_path=minari_path, download=download)
        meta = dict(mds.storage.metadata)
        env_spec = mds.spec.env_spec
        info = {"dataset_id": dataset_id, "env_id": env_spec.id if env_spec else None,
                "max_episode_steps": env_spec.max_episode_steps if env_spec else None}
        for k in ("ref_min_score", "ref_max_score"):
            if meta.get(k) is not None:
                info[k] = float(meta[k])
        if minari_path is not None:
            info["minari_path"] = str(Path(minari_path).resolve())
        if not isinstance(mds.observation_space, gym.spaces.Box):
            raise ValueError(f"{dataset_id}: observation space {mds.observation_space} is not a flat Box; "
                             "offline-rl supports Box observations only")
        path = _minari_data_file(dataset_id)

        def episodes():
            try:
                for ep in mds.iterate_episodes():
                    yield {"observations": ep.observations, "actions": ep.actions, "rewards": ep.rewards,
                           "terminations": ep.terminations, "truncations": ep.truncations}
            except (OSError, KeyError, RuntimeError) as e:
                raise ValueError(f"could not read the episodes of {dataset_id} from {path}: {e}. "
                                 "The file is corrupt or incomplete; delete it and recreate or re-download "
                                 "the dataset") from None

        ds = cls.from_episodes(episodes(), mds.observation_space, mds.action_space, device=device,
                               metadata=info, clip_actions=clip_actions)
        ds._minari = mds  # kept for recover_environment()
        return ds

    def recover_environment(self, **kwargs) -> gym.Env:
        """The evaluation env recorded with the dataset (Minari's spec: its episode length included)."""
        mds = getattr(self, "_minari", None)
        if mds is not None:
            return mds.recover_environment(**kwargs)
        if self.metadata.get("env_id"):
            return gym.make(self.metadata["env_id"], max_episode_steps=self.metadata.get("max_episode_steps"),
                            **kwargs)
        raise ValueError("this dataset has no recorded environment; pass an env to evaluate in")

    def to_minari(self, dataset_id: str, env: str | gym.Env | gym.envs.registration.EnvSpec | None = None,
                  minari_path: str | os.PathLike | None = None, algorithm_name: str | None = None,
                  description: str | None = None, author: str = "offline-rl",
                  ref_min_score: float | None = None, ref_max_score: float | None = None):
        """Store as a Minari dataset (create_dataset_from_buffers + EpisodeBuffer; no jax needed)."""
        episodes = []
        for i in range(self.n_episodes):
            ep = {k: v.cpu().numpy() for k, v in self.episode(i).items()}
            obs = np.concatenate([ep["observations"], ep["next_observations"][-1:]])
            acts = ep["actions"]
            if self.observation_space is not None:
                obs = obs.astype(self.observation_space.dtype)
            if self.action_space is not None:
                acts = acts.astype(self.action_space.dtype)
            episodes.append({"observations": obs, "actions": acts, "rewards": ep["rewards"],
                             "terminations": ep["terminations"].astype(bool),
                             "truncations": ep["truncations"].astype(bool)})
        if env is None and self.metadata.get("env_id"):
            env = self.recover_environment().spec if hasattr(self, "_minari") else self.metadata["env_id"]
        return write_minari(dataset_id, episodes, env=env, minari_path=minari_path,
                            observation_space=self.observation_space, action_space=self.action_space,
                            algorithm_name=algorithm_name, description=description, author=author,
                            ref_min_score=ref_min_score, ref_max_score=ref_max_score)


# ---------------------------------------------------------------------- Minari helpers
def _with_minari_path(minari_path):
    class _Ctx:
        def __enter__(self):
            self.old = os.environ.get("MINARI_DATASETS_PATH")
            if minari_path is not None:
                os.environ["MINARI_DATASETS_PATH"] = str(Path(minari_path).resolve())

        def __exit__(self, *exc):
            if minari_path is not None:
                if self.old is None:
                    os.environ.pop("MINARI_DATASETS_PATH", None)
                else:
                    os.environ["MINARI_DATASETS_PATH"] = self.old

    return _Ctx()


def _minari_root() -> Path:
    p = os.environ.get("MINARI_DATASETS_PATH")
    return Path(p) if p else Path.home() / ".minari" / "datasets"


def _minari_data_file(dataset_id: str) -> Path:
    return _minari_root() / dataset_id / "data" / "main_data.hdf5"


# The top-level namespaces of the datasets on Minari's server (hf://farama-minari; minari.farama.org lists them).
# Only an id in one of them is worth a download attempt: any other id is local or mistyped, and no network
# call (which can hang offline) is made for it.
REMOTE_NAMESPACES = ("D4RL", "mujoco", "atari", "minigrid")
DOWNLOAD_HINT = 'pip install -e ".[download]"'


def is_remote_dataset(dataset_id: str) -> bool:
    """Whether `dataset_id` names a dataset on Minari's server: by its namespace ("D4RL/pen/human-v2"), or a
    full remote path ("hf://farama-minari/D4RL/door/human-v2")."""
    return "://" in dataset_id or ("/" in dataset_id and dataset_id.split("/", 1)[0] in REMOTE_NAMESPACES)


def local_dataset_ids(root: Path | None = None) -> list[str]:
    """The ids of the Minari datasets stored under `root` (default: the Minari folder), sorted.

    A dataset is a folder holding data/metadata.json; its id is its path below `root` ("cartpole/mixed-v0").
    Read from the folder tree only (minari.list_local_datasets opens every dataset).
    """
    root = _minari_root() if root is None else Path(root)
    if not root.is_dir():
        return []
    return sorted(p.parent.parent.relative_to(root).as_posix() for p in root.glob("**/data/metadata.json"))


def _not_found_message(dataset_id: str, reason: str) -> str:
    """What to do about a dataset id that is not stored locally: the close local ids for a typo, the datasets
    that are there, and (for a dataset of Minari's server only) how to download it."""
    root = _minari_root()
    ids = local_dataset_ids(root)
    listed = ", ".join(ids[:20]) + (f", ... ({len(ids)} in all)" if len(ids) > 20 else "")
    there = f"the datasets there: {listed}" if ids else "it holds no datasets"
    text = f"no Minari dataset '{dataset_id}' under {root}{did_you_mean(dataset_id, ids)} ({there})."
    elsewhere = (f"give --minari-path (or MINARI_DATASETS_PATH) a folder of Minari datasets that holds it (as "
                 f"{dataset_id}/data/main_data.hdf5)")
    if is_remote_dataset(dataset_id):
        return (f"{text} '{dataset_id}' is on Minari's server but was not downloaded ({reason}): install the "
                f"download extra ({DOWNLOAD_HINT}) and run when online (or `minari download {dataset_id}`), or "
                f"{elsewhere}.")
    return (f"{text} To use another folder, {elsewhere}; to make it, `offline-rl dataset collect ENV --id "
            f"{dataset_id}`. Only ids of Minari's server ({', '.join(n + '/...' for n in REMOTE_NAMESPACES)}) are "
            "downloaded.")


def load_minari(dataset_id: str, minari_path: str | os.PathLike | None = None, download: bool = True):
    """`minari.load_dataset` with a clear error when the dataset is missing offline or corrupt.

    An id that is not stored locally is downloaded only when it is one of Minari's server
    (`is_remote_dataset`); otherwise DatasetNotFoundError lists the local datasets and the close ids.
    """
    if minari_path is not None and not Path(minari_path).is_dir():
        raise DatasetNotFoundError(f"--minari-path {minari_path} is not a directory")
    with _with_minari_path(minari_path):
        local = (_minari_root() / dataset_id / "data" / "metadata.json").exists()
        if not local and not is_remote_dataset(dataset_id):
            raise DatasetNotFoundError(_not_found_message(dataset_id, "not a dataset of Minari's server"))
        if not local and not download:
            raise DatasetNotFoundError(_not_found_message(dataset_id, "download=False, or --no-download, was given"))
        try:
            return minari.load_dataset(dataset_id, download=download and not local)
        except DatasetNotFoundError:
            raise
        except Exception as e:  # noqa: BLE001 - minari/h5py/network errors become one clear message
            if not local:
                raise DatasetNotFoundError(_not_found_message(dataset_id, f"{type(e).__name__}: {e}")) from None
            raise ValueError(f"could not open Minari dataset '{dataset_id}' at {_minari_data_file(dataset_id)}: "
                             f"{type(e).__name__}: {e}. The file is corrupt or incomplete; delete "
                             f"{_minari_root() / dataset_id} and recreate or re-download it") from None


def write_minari(dataset_id: str, episodes: list[dict[str, np.ndarray]], env=None, minari_path=None,
                 observation_space=None, action_space=None, algorithm_name: str | None = None,
                 description: str | None = None, author: str = "offline-rl",
                 ref_min_score: float | None = None, ref_max_score: float | None = None,
                 seeds: list[int] | None = None, code_permalink: str = "offline-rl"):
    """Write episodes (Minari layout) as a Minari dataset; a failure midway leaves nothing behind.

    `seeds`: the env reset seed of each episode (stored as the episode's `seed` attribute), when known.
    """
    with _with_minari_path(minari_path):
        target = _minari_root() / dataset_id
        for i, ep in enumerate(episodes):  # Minari itself would store a malformed episode silently
            validate_episode(ep, i, observation_space, action_space)
        if target.exists():
            raise FileExistsError(f"Minari dataset '{dataset_id}' already exists at {target}; delete it "
                                  "(minari.delete_dataset) or choose another id")
        if seeds is not None and len(seeds) != len(episodes):
            raise ValueError(f"{len(seeds)} seeds for {len(episodes)} episodes: give one reset seed per episode")
        buffers = [EpisodeBuffer(id=i, seed=None if seeds is None else int(seeds[i]),
                                 observations=list(ep["observations"]), actions=list(ep["actions"]),
                                 rewards=list(np.asarray(ep["rewards"], dtype=np.float64)),
                                 terminations=list(ep["terminations"]), truncations=list(ep["truncations"]))
                   for i, ep in enumerate(episodes)]
        try:
            return minari.create_dataset_from_buffers(
                dataset_id=dataset_id, buffer=buffers, env=env, eval_env=env,
                algorithm_name=algorithm_name or "offline-rl",
                author=author, author_email="offline-rl@example.invalid", code_permalink=code_permalink,
                observation_space=observation_space, action_space=action_space,
                description=description or f"written by offline-rl ({len(episodes)} episodes)",
                ref_min_score=ref_min_score, ref_max_score=ref_max_score, data_format="hdf5")
        except BaseException:
            shutil.rmtree(target, ignore_errors=True)  # never leave a half-written dataset
            raise


# ---------------------------------------------------------------------- samplers
class UniformSampler:
    """Batches of B transition indices drawn uniformly *with* replacement, on the dataset's device."""

    def __init__(self, dataset: OfflineDataset, batch_size: int, seed: int = 0):
        self.dataset, self.batch_size = dataset, batch_size
        self.generator = torch.Generator(device=dataset.device).manual_seed(seed)

    def sample_indices(self) -> torch.Tensor:
        return torch.randint(len(self.dataset), (self.batch_size,), generator=self.generator,
                             device=self.dataset.device)

    def sample(self) -> Batch:
        return self.dataset.batch(self.sample_indices())

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state()}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])


class EpochSampler(UniformSampler):
    """Without replacement: a stream of random permutations, cut into batches of B.

    Every consecutive N indices of the stream are one permutation, so each transition appears exactly once
    per epoch; a batch that straddles two epochs takes the tail of one and the head of the next.
    """

    def __init__(self, dataset: OfflineDataset, batch_size: int, seed: int = 0):
        super().__init__(dataset, batch_size, seed)
        self._perm = self._new_perm()
        self._pos = 0
        self.epoch = 0

    def _new_perm(self) -> torch.Tensor:
        return torch.randperm(len(self.dataset), generator=self.generator, device=self.dataset.device)

    def sample_indices(self) -> torch.Tensor:
        n, need, parts = len(self.dataset), self.batch_size, []
        while need > 0:
            take = min(need, n - self._pos)
            parts.append(self._perm[self._pos:self._pos + take])
            self._pos += take
            need -= take
            if self._pos == n:
                self._perm, self._pos = self._new_perm(), 0
                self.epoch += 1
        return parts[0] if len(parts) == 1 else torch.cat(parts)

    def state_dict(self) -> dict:
        return {"generator": self.generator.get_state(), "perm": self._perm.cpu(), "pos": self._pos,
                "epoch": self.epoch}

    def load_state_dict(self, state: dict) -> None:
        self.generator.set_state(state["generator"])
        self._perm = state["perm"].to(self.dataset.device)
        self._pos, self.epoch = int(state["pos"]), int(state["epoch"])


# ---------------------------------------------------------------------- what a trained agent needs to know
@dataclass
class DatasetSpec:
    """What an agent and its evaluation need to know about the data, without the data itself.

    Saved with every run (run.json), so `offline-rl evaluate DIR` rebuilds the agent and its env.
    """

    obs_dim: int
    discrete: bool
    n_actions: int | None
    action_dim: int
    action_low: list[float] | None
    action_high: list[float] | None
    obs_mean: list[float]
    obs_std: list[float]
    env_spec_json: str | None
    env_id: str | None
    max_episode_steps: int | None
    dataset_id: str | None
    minari_path: str | None
    ref_min_score: float | None
    ref_max_score: float | None
    return_max: float
    return_mean: float
    episode_length_max: int

    @classmethod
    def from_dataset(cls, ds: OfflineDataset, env_spec=None) -> "DatasetSpec":
        mean, std = ds.obs_stats()
        box = isinstance(ds.action_space, gym.spaces.Box)
        if env_spec is None and getattr(ds, "_minari", None) is not None:
            env_spec = ds._minari.spec.env_spec
        if env_spec is None and ds.metadata.get("env_id"):
            try:
                env_spec = gym.spec(ds.metadata["env_id"])
                if ds.metadata.get("max_episode_steps"):
                    env_spec = copy.deepcopy(env_spec)
                    env_spec.max_episode_steps = ds.metadata["max_episode_steps"]
            except gym.error.Error:
                env_spec = None
        ret = ds.episode_returns()
        return cls(obs_dim=ds.obs_dim, discrete=ds.discrete, n_actions=ds.n_actions, action_dim=ds.action_dim,
                   action_low=ds.action_space.low.tolist() if box else None,
                   action_high=ds.action_space.high.tolist() if box else None,
                   obs_mean=mean.cpu().tolist(), obs_std=std.cpu().tolist(),
                   env_spec_json=env_spec.to_json() if env_spec is not None else None,
                   env_id=env_spec.id if env_spec is not None else ds.metadata.get("env_id"),
                   max_episode_steps=env_spec.max_episode_steps if env_spec is not None else None,
                   dataset_id=ds.metadata.get("dataset_id"), minari_path=ds.metadata.get("minari_path"),
                   ref_min_score=ds.metadata.get("ref_min_score"), ref_max_score=ds.metadata.get("ref_max_score"),
                   return_max=float(ret.max()), return_mean=float(ret.mean()),
                   episode_length_max=int(ds.episode_lengths.max()))

    def make_env(self, **kwargs) -> gym.Env:
        """The evaluation environment recorded with the data (its episode length included)."""
        if self.env_spec_json is None:
            raise ValueError("this run has no recorded environment spec; cannot build an evaluation env")
        spec = gym.envs.registration.EnvSpec.from_json(self.env_spec_json)
        return gym.make(spec, **kwargs)

    def obs_stats(self, device="cpu") -> tuple[torch.Tensor, torch.Tensor]:
        return (torch.tensor(self.obs_mean, dtype=torch.float32, device=device),
                torch.tensor(self.obs_std, dtype=torch.float32, device=device))
