"""The pen stand-in datasets: local Minari sets rebuilt from the DAPG expert's public weights.

The real `D4RL/pen/*-v2` sets need a download. These four local sets (not public Minari datasets: the ids
are ours) stand in for them, and this module rebuilds them from `data_files/pen_expert_dapg.npz`, the weights
of the DAPG pen policy (aravindr93/hand_dapg `dapg/policies/pen-v0.pickle`, Apache-2.0; see
`data_files/NOTICE.md`), in gymnasium-robotics' `AdroitHandPen-v1` with 100-step episodes (as D4RL's pen
sets use). The recipe:

- the **expert**: the tanh MLP `mean(o) = W2 tanh(W1 tanh(W0 o + b0) + b1) + b2`, acting with its *sampled*
  action `a = clip(mean(o) + exp(log_std) * eps, -1, 1)`, `eps ~ N(0, I)` (what D4RL's expert data used);
- the **medium** policy: the same network with every weight matrix perturbed by half of its layer's weight
  standard deviation, `W_l + 0.5 std(W_l) * N(0, I)` (biases and log_std kept), sampled the same way. It
  visits the expert's states and acts worse in them. One fixed draw (`MEDIUM_SEED`) serves every set;
- `dapg/pen/expert-25ep-v0` (25 expert episodes, the size of pen-human) and `dapg/pen/expert-250ep-v0` (250);
- `dapg/pen/mixed-v0`: 25 expert and 75 medium episodes, shuffled (quality mixed *between* episodes);
- `dapg/pen/switch-v0`: 100 episodes in which control alternates between the expert and the medium policy in
  segments of 5 to 20 steps, the first segment's controller drawn at random (quality mixed *within* episodes).

Everything random (the action noise, the shuffle, the segments, the env reset seeds) follows from one
`seed`: a set built twice with the same seed is the same, array for array. `../shared/data/minari` holds
copies built once by an unrecorded generator; `tests/test_pen_standins.py` checks that the rebuilt sets match
them in episodes, steps and return distribution (not bit for bit: their random streams are unknown).

No rendering: MUJOCO_GL is not needed. Build them with `offline-rl dataset build-pen --out DIR`.
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
import zlib
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Callable, Sequence

import gymnasium as gym
import gymnasium_robotics  # noqa: F401 - registers the Adroit envs (imported first: its warning precedes our lines)
import numpy as np
from tqdm.auto import tqdm

from offline_rl.data import write_minari
from offline_rl.pen_protocol import EXPERT_250_ID, EXPERT_ID, MIXED_ID, SWITCH_ID  # the sets' ids, declared there

ENV_ID = "AdroitHandPen-v1"
EPISODE_STEPS = 100  # D4RL's pen episodes (gym.make gives gymnasium-robotics' 200)
REF_MIN_SCORE, REF_MAX_SCORE = 96.262799, 3076.8331017826877  # D4RL's pen reference scores (random, expert)
EXPERT_WEIGHTS_FILE = "pen_expert_dapg.npz"
EXPERT_SOURCE = "https://github.com/aravindr93/hand_dapg"
MEDIUM_SCALE = 0.5  # the medium policy: each weight matrix + MEDIUM_SCALE * its std * N(0, I)
# The one perturbation draw used for the medium policy. Draws differ a lot: over seeds 0-11, the medium policies'
# mean returns on the same 75 goals ranged from 252 to 1928 (standard error about 170 each). This is the draw
# whose mean (913) came closest to that of the shared mixed-v0's 75 medium episodes on their own goals (849; its
# medium episodes are the ones whose actions lie far from the expert's mean), so that the rebuilt mixed and switch
# sets are like the shared copies. A calibration, stated as one: it is fixed, not a function of `seed`, since
# every set shares one medium policy.
MEDIUM_SEED = 6
SEGMENT_STEPS = (5, 20)  # switch-v0: the length of each controller's segment, uniform on [5, 20] steps
SECONDS_PER_STEP = 1.0e-3  # about what one env step + two MLP calls took on a 2-core EPYC (for the ETA line)
RESET_SEED_STRIDE = 10_000_000  # `seed` s shifts every reset seed by s * this (seed 0: the shared copies' seeds)

LOCAL_NOTE = ("A local stand-in set built by offline-rl (`offline-rl dataset build-pen`) from the public DAPG "
              "pen expert's weights; not a public Minari dataset.")


@dataclass(frozen=True)
class StandinRecipe:
    """One stand-in set: its id, size, how its episodes are controlled, and its Minari metadata."""

    dataset_id: str
    episodes: int
    controller: str  # "expert", "mixed" (`expert_episodes` expert episodes, the rest medium) or "switch"
    reset_seed_base: int  # episode i resets the env with seed reset_seed_base + i (the shared copies' scheme)
    algorithm_name: str
    description: str
    expert_episodes: int = 0  # "mixed" only

    @property
    def steps(self) -> int:
        return self.episodes * EPISODE_STEPS


STANDIN_SETS: dict[str, StandinRecipe] = {r.dataset_id: r for r in (
    StandinRecipe(EXPERT_ID, 25, "expert", 100_000, "DAPG expert (hand_dapg pen-v0), sampled actions",
                  "25 episodes of the DAPG pen expert with sampled actions (the size of D4RL pen-human)"),
    StandinRecipe(EXPERT_250_ID, 250, "expert", 200_000, "DAPG expert (hand_dapg pen-v0), sampled actions",
                  "250 episodes of the DAPG pen expert with sampled actions"),
    StandinRecipe(MIXED_ID, 100, "mixed", 1_100_000, "DAPG expert (hand_dapg pen-v0) + medium controller",
                  "25 DAPG-expert episodes and 75 of a medium policy (the expert with perturbed weights) that "
                  "visits the same states, shuffled", expert_episodes=25),
    StandinRecipe(SWITCH_ID, 100, "switch", 1_100_000, "DAPG expert (hand_dapg pen-v0) + switch controller",
                  "100 episodes in which the controller alternates between the DAPG expert and a medium policy in "
                  "segments of 5-20 steps: every episode holds both, and episode returns say little about which "
                  "actions were good"),
)}


# ---------------------------------------------------------------------- the policies
class GaussianMLPPolicy:
    """hand_dapg's Gaussian policy: a tanh MLP mean and a state-independent log std (numpy, float64)."""

    LAYERS = ("W0", "W1", "W2")

    def __init__(self, weights: dict[str, np.ndarray]):
        missing = {"W0", "b0", "W1", "b1", "W2", "b2", "log_std"} - set(weights)
        if missing:
            raise ValueError(f"policy weights lack {sorted(missing)}: expected W0 b0 W1 b1 W2 b2 log_std")
        self.weights = {k: np.asarray(v, dtype=np.float64) for k, v in weights.items()}
        self.std = np.exp(self.weights["log_std"])

    def mean(self, obs: np.ndarray) -> np.ndarray:
        """mean(o) = W2 tanh(W1 tanh(W0 o + b0) + b1) + b2."""
        w = self.weights
        h = np.tanh(w["W0"] @ obs + w["b0"])
        h = np.tanh(w["W1"] @ h + w["b1"])
        return w["W2"] @ h + w["b2"]

    def sample(self, obs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The sampled action clip(mean(o) + exp(log_std) * eps, -1, 1), eps ~ N(0, I), as float32."""
        noisy = self.mean(obs) + self.std * rng.standard_normal(self.std.shape)
        return np.clip(noisy, -1.0, 1.0).astype(np.float32)

    def perturbed(self, scale: float = MEDIUM_SCALE, seed: int = MEDIUM_SEED) -> GaussianMLPPolicy:
        """The medium policy: every weight matrix W_l + scale * std(W_l) * N(0, I); biases and log_std kept."""
        rng = np.random.default_rng(seed)
        weights = dict(self.weights)
        for name in self.LAYERS:
            w = weights[name]
            weights[name] = w + scale * w.std() * rng.standard_normal(w.shape)
        return GaussianMLPPolicy(weights)


def expert_weights_path() -> Path:
    """The packaged DAPG expert weights (offline_rl/data_files/pen_expert_dapg.npz)."""
    return Path(str(resources.files("offline_rl") / "data_files" / EXPERT_WEIGHTS_FILE))


def load_expert(path: str | os.PathLike | None = None) -> GaussianMLPPolicy:
    """The DAPG pen expert, from `path` or the packaged weights."""
    path = Path(path) if path is not None else expert_weights_path()
    if not path.is_file():
        raise FileNotFoundError(f"no expert weights at {path}: reinstall the package (`pip install -e .`), whose "
                                f"offline_rl/data_files/{EXPERT_WEIGHTS_FILE} they are")
    with np.load(path) as arrays:
        return GaussianMLPPolicy({k: arrays[k] for k in arrays.files})


# ---------------------------------------------------------------------- the episodes
def make_env() -> gym.Env:
    """AdroitHandPen-v1 with D4RL's 100-step episodes (its spec is what recover_environment() gives back)."""
    return gym.make(ENV_ID, max_episode_steps=EPISODE_STEPS)


def rollout(env: gym.Env, controller: Sequence[GaussianMLPPolicy], reset_seed: int,
            rng: np.random.Generator) -> dict[str, np.ndarray]:
    """One episode in Minari's layout; `controller[t]` acts at step t (the episode ends at the time limit)."""
    obs, _ = env.reset(seed=reset_seed)
    observations, actions, rewards, terminations, truncations = [obs], [], [], [], []
    for policy in controller:
        action = policy.sample(obs, rng)
        obs, reward, terminated, truncated, _ = env.step(action)
        observations.append(obs), actions.append(action), rewards.append(reward)
        terminations.append(terminated), truncations.append(truncated)
        if terminated or truncated:
            break
    return {"observations": np.asarray(observations, dtype=np.float64), "actions": np.asarray(actions),
            "rewards": np.asarray(rewards, dtype=np.float64), "terminations": np.asarray(terminations, dtype=bool),
            "truncations": np.asarray(truncations, dtype=bool)}


def switch_controller(expert: GaussianMLPPolicy, medium: GaussianMLPPolicy, steps: int,
                      rng: np.random.Generator) -> list[GaussianMLPPolicy]:
    """switch-v0's controller for one episode: expert and medium alternate in segments of 5-20 steps (uniform),
    the first segment's controller chosen with probability 1/2."""
    controller: list[GaussianMLPPolicy] = []
    current = expert if rng.random() < 0.5 else medium
    while len(controller) < steps:
        controller += [current] * int(rng.integers(SEGMENT_STEPS[0], SEGMENT_STEPS[1] + 1))
        current = medium if current is expert else expert
    return controller[:steps]


def set_rng(recipe: StandinRecipe, seed: int) -> np.random.Generator:
    """The set's random stream: one per (seed, dataset id), so each set is reproducible on its own."""
    return np.random.default_rng([seed, zlib.crc32(recipe.dataset_id.encode())])


def build_episodes(recipe: StandinRecipe, seed: int = 0, expert: GaussianMLPPolicy | None = None,
                   progress: Callable[[int], None] | None = None) -> tuple[list[dict[str, np.ndarray]], list[int]]:
    """The set's episodes and the env reset seed of each, in the order they are stored.

    `progress(1)` is called after every episode (a tqdm bar's `update`).
    """
    expert = expert or load_expert()
    medium = expert.perturbed()
    rng = set_rng(recipe, seed)
    base = recipe.reset_seed_base + seed * RESET_SEED_STRIDE
    if recipe.controller == "expert":
        controllers = [[expert] * EPISODE_STEPS for _ in range(recipe.episodes)]
    elif recipe.controller == "mixed":
        controllers = [[expert if i < recipe.expert_episodes else medium] * EPISODE_STEPS
                       for i in range(recipe.episodes)]
    elif recipe.controller == "switch":
        controllers = [switch_controller(expert, medium, EPISODE_STEPS, rng) for _ in range(recipe.episodes)]
    else:
        raise ValueError(f"unknown controller {recipe.controller!r}: expert, mixed or switch")
    reset_seeds = [base + i for i in range(recipe.episodes)]
    env = make_env()
    try:
        episodes = []
        for controller, reset_seed in zip(controllers, reset_seeds):
            episodes.append(rollout(env, controller, reset_seed, rng))
            if progress is not None:
                progress(1)
    finally:
        env.close()
    if recipe.controller == "mixed":  # unlabelled: the expert episodes must not sit first
        order = rng.permutation(recipe.episodes)
        episodes, reset_seeds = [episodes[i] for i in order], [reset_seeds[i] for i in order]
    return episodes, reset_seeds


def build_standin(dataset_id: str, minari_path: str | os.PathLike, seed: int = 0,
                  expert: GaussianMLPPolicy | None = None, progress: Callable[[int], None] | None = None,
                  recipe: StandinRecipe | None = None):
    """Build one stand-in set into the Minari folder `minari_path` (the returned MinariDataset is that set).

    `recipe` replaces the set's own (a smaller one in tests); its id must be `dataset_id`.
    """
    recipe = recipe or recipe_of(dataset_id)
    if recipe.dataset_id != dataset_id:
        raise ValueError(f"recipe {recipe.dataset_id} given for {dataset_id}")
    episodes, reset_seeds = build_episodes(recipe, seed, expert, progress)
    env = make_env()
    try:
        return write_minari(dataset_id, episodes, env=env.spec, minari_path=minari_path,
                            observation_space=env.observation_space, action_space=env.action_space,
                            algorithm_name=recipe.algorithm_name,
                            description=f"{recipe.description}. {LOCAL_NOTE} Seed {seed}.",
                            author="offline-rl", ref_min_score=REF_MIN_SCORE, ref_max_score=REF_MAX_SCORE,
                            seeds=reset_seeds, code_permalink=EXPERT_SOURCE)
    finally:
        env.close()


def recipe_of(dataset_id: str) -> StandinRecipe:
    """The recipe of a stand-in id, or a ValueError naming the ids there are."""
    try:
        return STANDIN_SETS[dataset_id]
    except KeyError:
        raise ValueError(f"{dataset_id!r} is not a pen stand-in set: choose from {', '.join(STANDIN_SETS)}") from None


def build_standins(out: str | os.PathLike, dataset_ids: Sequence[str] | None = None, seed: int = 0,
                   progress_bar: bool = True) -> dict[str, float]:
    """Build several stand-in sets (default: all four) into the Minari folder `out`; the seconds each took.

    A set already in `out` is an error (FileExistsError, before anything is built): delete it first.
    """
    recipes = [recipe_of(i) for i in (dataset_ids or list(STANDIN_SETS))]
    out = Path(out)
    for r in recipes:
        if (out / r.dataset_id).exists():
            raise FileExistsError(f"{out / r.dataset_id} exists already: delete it, or build into another --out")
    expert = load_expert()
    seconds: dict[str, float] = {}
    for r in recipes:
        t0 = time.perf_counter()
        with tqdm(total=r.episodes, desc=r.dataset_id, unit="episode", disable=not progress_bar) as bar:
            build_standin(r.dataset_id, out, seed, expert, bar.update)
        seconds[r.dataset_id] = time.perf_counter() - t0
    return seconds


# ---------------------------------------------------------------------- the cache (lesson 5 on a fresh machine)
def default_cache_dir() -> Path:
    """Where sets built on demand live: $XDG_CACHE_HOME/offline-rl/pen-standins (default ~/.cache/...)."""
    root = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(root) / "offline-rl" / "pen-standins"


def ensure_standin(dataset_id: str, cache_dir: str | os.PathLike | None = None, seed: int = 0) -> Path:
    """The Minari folder holding `dataset_id`, built into `cache_dir` (default `default_cache_dir()`) if missing.

    A build prints one line: what, where, the time it should take and the time it took. It is written into a
    temporary folder inside the cache and moved into place whole, so an interrupted build leaves no half set.
    """
    recipe = recipe_of(dataset_id)
    cache = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    if (cache / dataset_id / "data" / "metadata.json").is_file():
        return cache
    cache.mkdir(parents=True, exist_ok=True)
    print(f"{dataset_id} is not stored here: building it from the DAPG expert's weights into {cache} (once, about "
          f"{recipe.steps * SECONDS_PER_STEP:.0f} s) ...", end="", flush=True)
    t0 = time.perf_counter()
    staging = Path(tempfile.mkdtemp(prefix=".building-", dir=cache))
    try:
        build_standin(dataset_id, staging, seed)
        move_dataset(staging, cache, dataset_id)
    finally:
        shutil.rmtree(staging, ignore_errors=True)
    print(f" built in {time.perf_counter() - t0:.1f} s")
    return cache


def move_dataset(source_root: Path, target_root: Path, dataset_id: str) -> None:
    """Move one Minari dataset between Minari folders, with its namespaces' metadata files (kept if there)."""
    target = target_root / dataset_id
    parts = Path(dataset_id).parts
    for depth in range(1, len(parts)):  # "dapg", "dapg/pen": Minari's namespace_metadata.json in each
        namespace = Path(*parts[:depth])
        meta = source_root / namespace / "namespace_metadata.json"
        (target_root / namespace).mkdir(parents=True, exist_ok=True)
        if meta.is_file() and not (target_root / namespace / meta.name).exists():
            shutil.copy2(meta, target_root / namespace / meta.name)
    if not target.exists():  # (another process may have finished the same set meanwhile)
        os.replace(source_root / dataset_id, target)
