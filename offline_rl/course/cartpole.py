"""Shared experiment code for lessons 1-3, exercises 1-2 and their checks: datasets and multi-seed runs.

Everything here is built from the toolbox (collector, OfflineDataset, the shared training loop, the
batched evaluator) and the agents in offline_rl.algos; lessons call these functions rather than
repeating them, so a lesson, a solution and a check measure exactly the same thing.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl import runs
from offline_rl.algos import make_config, naive_dqn
from offline_rl.algos.iql_losses import expectile_loss
from offline_rl.algos.naive_dqn import NaiveDQN, NaiveDQNConfig, q_metrics
from offline_rl.collect import collect
from offline_rl.course.claims import mean_pm_std  # noqa: F401 - lessons print cartpole.mean_pm_std(...)
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.training import eval_seed, smooth, train
from offline_rl.utils import configure_threads

ENV_ID = "CartPole-v1"
GAMMA = 0.99
Q_POSSIBLE_MAX = 1.0 / (1.0 - GAMMA)  # reward 1 per step: no discounted return exceeds sum_t gamma^t = 100


def weak_heuristic(obs: np.ndarray, rng: np.random.Generator) -> int:
    """A poor CartPole controller: push towards the side the pole leans to, ignoring its angular
    velocity (about 40 steps on its own, against 500 for the collector's heuristic)."""
    return int(obs[2] > 0)


BEHAVIOURS: dict[str, Callable | None] = {
    "mixed": None,  # the collector's default: 70% random, 30% the good heuristic
    "weak": weak_heuristic,  # 70% random, 30% the poor heuristic: the mode of the data is mediocre too
    "misleading": None,  # the collector's `misleading`: the good heuristic's opposite in WRONG_FRACTION of the steps
}
WRONG_FRACTION = 0.6  # "misleading": in every state the most frequent action (60%) is the bad one
# The non-random part of each behaviour, for a whole (N, 4) array of observations at once (the same rules as
# `offline_rl.collect.cartpole_heuristic` and `weak_heuristic`; tests/test_cartpole_course.py checks they agree).
HEURISTIC_ACTIONS: dict[str, Callable[[np.ndarray], np.ndarray]] = {
    "mixed": lambda obs: obs[:, 2] + 0.5 * obs[:, 3] > 0,
    "weak": lambda obs: obs[:, 2] > 0,
}
HEURISTIC_ACTIONS["misleading"] = lambda obs: ~HEURISTIC_ACTIONS["mixed"](obs)  # its frequent action: the opposite

# Lessons 2-3: data where imitation is wrong. 200 episodes of the misleading behaviour (return about 16): in every
# state the most frequent action is the bad one (60%), and the good one is there 40% of the time, often enough
# to learn its value. Seeds are collection seeds as well as training seeds.
MISLEADING = {"episodes": 200, "behaviour": "misleading"}

# Lessons 1-2 and exercise 1: the good heuristic with only 10% random actions, 20 episodes (~9,700 steps).
# In every state the data holds the heuristic's action (95%) and only rarely the other one (5%): the `max`
# of Q-learning meets an action the data hardly ever took, in every state.
NARROW = {"episodes": 20, "random_fraction": 0.1}


@functools.lru_cache(maxsize=16)
def _cartpole_episodes(behaviour: str, episodes: int, random_fraction: float, seed: int):
    if behaviour not in BEHAVIOURS:
        raise ValueError(f"unknown behaviour '{behaviour}'; choose from {', '.join(BEHAVIOURS)}")
    if behaviour == "misleading":
        return collect(ENV_ID, episodes=episodes, policy="misleading", wrong_fraction=WRONG_FRACTION, seed=seed)
    return collect(ENV_ID, episodes=episodes, random_fraction=random_fraction, seed=seed,
                   act_fn=BEHAVIOURS[behaviour])


def dataset(seed: int = 0, episodes: int = 100, random_fraction: float = 0.7, behaviour: str = "mixed",
                     device: str | torch.device = "cpu") -> OfflineDataset:
    """A CartPole-v1 log of the mediocre behaviour policy (random with probability `random_fraction`,
    otherwise a heuristic), as an OfflineDataset. Reproducible by `seed`; cached in memory."""
    c = _cartpole_episodes(behaviour, episodes, float(random_fraction), seed)
    env = gym.make(ENV_ID)
    meta = {"env_id": ENV_ID, "max_episode_steps": env.spec.max_episode_steps, "behaviour_policy": behaviour,
            "random_fraction": random_fraction, "seed": seed}
    if behaviour == "misleading":  # no random actions: the rare one (the good heuristic's) has probability 0.4
        meta.update(random_fraction=0.0, wrong_fraction=WRONG_FRACTION, rare_probability=1.0 - WRONG_FRACTION)
    ds = OfflineDataset.from_episodes(c.episodes, env.observation_space, env.action_space, device=device,
                                      metadata=meta)
    env.close()
    return ds


MIXED_RANDOM_FRACTIONS = (1.0, 0.9, 0.7, 0.5, 0.3, 0.0)


def mixed_quality_dataset(episodes_per_fraction: int = 10, random_fractions=MIXED_RANDOM_FRACTIONS,
                          seed: int = 0, device: str | torch.device = "cpu") -> OfflineDataset:
    """CartPole-v1 episodes of genuinely mixed quality (lesson 4, exercise 3): the collector's behaviour
    policy at several random fractions (1.0: uniformly random, return ~20; 0.0: the heuristic alone,
    return 500), concatenated. Returns range from ~10 to 500, so a return-conditioned policy has room to dial.
    """
    episodes = []
    for i, f in enumerate(random_fractions):
        episodes += _cartpole_episodes("mixed", episodes_per_fraction, float(f), seed * 1000 + i).episodes
    env = gym.make(ENV_ID)
    meta = {"env_id": ENV_ID, "max_episode_steps": env.spec.max_episode_steps,
            "behaviour_policy": f"mixed, random fractions {list(random_fractions)}", "seed": seed}
    ds = OfflineDataset.from_episodes(episodes, env.observation_space, env.action_space, device=device,
                                      metadata=meta)
    env.close()
    return ds


def mixed_quality_loss_floor(ds: OfflineDataset, episodes_per_fraction: int,
                             random_fractions=MIXED_RANDOM_FRACTIONS,
                             episode_indices: Sequence[int] | None = None) -> float:
    """The lowest cross-entropy (nats per step) with which anything can predict the actions of
    `mixed_quality_dataset`'s fresh episodes from the state and the episode's random fraction f: a random action
    is the heuristic's one with probability 1/2, so the logged action is the heuristic's with probability
    1 - f/2; per step that costs the binary entropy H(f/2), here averaged over the steps of `ds` (episode i has
    the fraction random_fractions[i // episodes_per_fraction]). A model that also reads the returns-to-go
    can know a little more (a low return-to-go says the episode ends soon, after bad actions), so this bounds
    an honest state-only predictor; a training loss far below it is the model remembering the episodes.
    `episode_indices`: the indices in the collection of `ds`'s episodes, when it holds some of them only (the
    held-out part of `OfflineDataset.split_episodes`: its metadata["holdout"]["heldout_episodes"])."""
    lengths = ds.episode_lengths.double().cpu().numpy()
    idx = np.arange(len(lengths)) if episode_indices is None else np.asarray(episode_indices, dtype=np.int64)
    f = np.asarray(random_fractions, dtype=np.float64)[idx // episodes_per_fraction] / 2
    with np.errstate(divide="ignore", invalid="ignore"):
        h = np.nan_to_num(-(f * np.log(f) + (1 - f) * np.log(1 - f)))  # H(0) = 0 (the heuristic alone)
    return float((h * lengths).sum() / lengths.sum())


def dataset_facts(ds: OfflineDataset, gamma: float = GAMMA) -> dict[str, float]:
    """What the data itself says: its returns (the behaviour policy's) and Monte-Carlo discounted returns."""
    ret = ds.episode_returns().double().cpu().numpy()
    mc = ds.discounted_returns(gamma).double().cpu().numpy()
    return {"transitions": len(ds), "episodes": ds.n_episodes, "behaviour_return_mean": float(ret.mean()),
            "behaviour_return_std": float(ret.std()), "behaviour_return_max": float(ret.max()),
            "mc_return_mean": float(mc.mean()), "mc_return_max": float(mc.max()),
            "q_possible_max": 1.0 / (1.0 - gamma)}


@dataclass
class CartPoleRun:
    """One course training run (`run`): the logged curves, the final evaluation, and the trained agent (kept in
    memory; `offline_rl.runs.RunResult` is a run written to a folder by `offline-rl train`)."""

    algo: str
    seed: int
    steps: list[int]
    metrics: dict[str, list[float]]
    final_return: float
    final_returns: list[float]
    steps_per_s: float | None
    config: dict[str, Any]
    extra_returns: dict[str, float] = field(default_factory=dict)  # e.g. IQL's greedy-Q policy
    diagnostics: dict[str, Any] = field(default_factory=dict)  # e.g. `action_coverage` of the final Q
    agent: Any = None

    def final(self, name: str) -> float:
        """The last logged value of a metric."""
        return self.metrics[name][-1]

    def peak(self, name: str) -> float:
        """The largest logged value of a metric (window means, every `log_every` steps)."""
        return float(np.max(self.metrics[name]))


def evaluate_policy(policy, ds: OfflineDataset, episodes: int, seed: int) -> np.ndarray:
    """Returns of `episodes` CartPole episodes (the data's env, its 500-step limit), seeded."""
    spec = DatasetSpec.from_dataset(ds)
    return evaluate(policy, spec.make_env, episodes=episodes, num_envs=min(8, episodes), seed=seed).returns


def run(algo: str, ds: OfflineDataset, steps: int, seed: int = 0, batch_size: int = 256, log_every: int = 100,
        eval_episodes: int = 10, device: str | torch.device = "cpu", keep_agent: bool = False,
        extra_policies: Sequence[str] = (), **overrides) -> CartPoleRun:
    """Train `algo` ("naive-dqn", "cql", "iql", "bc"; %BC is "bc" with `top_fraction` < 1, trained on the best
    episodes of `ds`, normalized by their statistics under `normalize_obs`) on `ds` through the shared loop;
    evaluate the final policy.

    `extra_policies` names other extractions to evaluate too (IQL: "greedy"), on the same episodes.
    """
    configure_threads()  # one torch thread unless $OFFLINE_RL_THREADS says otherwise
    # built as `offline-rl train` builds them: seed_everything(seed), the agent, then its sampler (epochs over the
    # agent's own data; under %BC, its best episodes)
    agent, sampler = runs.build(algo, ds, seed, overrides={"batch_size": batch_size, **overrides}, device=device)
    spec = DatasetSpec.from_dataset(ds)
    res = train(agent, sampler, steps, eval_env=spec.make_env, final_episodes=eval_episodes, seed=seed,
                log_every=log_every, progress=False)
    extra = {}
    for name in extra_policies:
        extra[name] = float(evaluate(agent.policy(name), spec.make_env, episodes=eval_episodes,
                                     num_envs=min(8, eval_episodes), seed=eval_seed(seed, steps + 1)).mean)
    final = res["final"]
    return CartPoleRun(algo=algo, seed=seed, steps=res["log"]["steps"], metrics=res["log"]["metrics"],
                     final_return=final["return_mean"], final_returns=final["returns"],
                     steps_per_s=res["train_steps_per_s"], config=dataclasses.asdict(agent.config),
                     extra_returns=extra, agent=agent if keep_agent else None)


def run_seeds(algo: str, seeds: Sequence[int], steps: int, dataset_kwargs: dict | None = None,
              **run_kwargs) -> list[CartPoleRun]:
    """`run` once per seed; seed k trains on the dataset collected with seed k (data and training vary)."""
    return [run(algo, dataset(seed=s, **(dataset_kwargs or {})), steps, seed=s, **run_kwargs)
            for s in seeds]


def behaviour_actions(ds: OfflineDataset) -> torch.Tensor:
    """The behaviour's most frequent action in each of the data's states, (N,) long: its heuristic's.

    With probability 1 - random_fraction the behaviour took exactly this action, otherwise a uniformly
    random one: the other action was taken with probability random_fraction / 2 (the "rarely seen" one).
    For "misleading" data it is the good heuristic's opposite (taken 60% of the time; the good one is "rare").
    """
    behaviour = ds.metadata.get("behaviour_policy", "mixed")
    if behaviour not in HEURISTIC_ACTIONS:
        raise ValueError(f"this dataset's behaviour policy is '{behaviour}'; behaviour_actions knows "
                         f"{', '.join(HEURISTIC_ACTIONS)} (datasets made by cartpole.dataset)")
    return torch.as_tensor(HEURISTIC_ACTIONS[behaviour](ds.observations.cpu().numpy()), dtype=torch.long)


def action_coverage(q_values: torch.Tensor, ds: OfflineDataset) -> dict[str, Any]:
    """Where a Q-function's greedy choice falls, against what the data covers, on the data's own states.

    `q_values`: Q(s, .) for every state of `ds` (N, A). Returns plain numbers:
    - `data_action_fraction`: the share of each action in the data (the coverage of each action);
    - `data_rare_fraction`: the share of transitions on the behaviour's rarely chosen action (not the
      heuristic's), and `behaviour_rare_probability` = random_fraction / 2, what it is per state;
    - `q_data` / `q_other`: mean Q at the data's action / at the action the data did not take;
    - `q_heuristic` / `q_rare`: mean Q at the heuristic's action / at the rarely chosen one;
    - `greedy_rare_fraction`: the share of states where argmax Q is the rarely chosen action.
    """
    q = q_values.detach().double().cpu()
    a = ds.actions.cpu().long()
    if q.shape[0] != len(a) or q.shape[1] != 2:
        raise ValueError(f"q_values must be (N, 2) for the dataset's N = {len(a)} states, got {tuple(q.shape)}")
    h = behaviour_actions(ds)
    rare = 1 - h
    at = lambda idx: q.gather(1, idx.view(-1, 1)).squeeze(1)  # noqa: E731 - Q at one action per state
    rf = float(ds.metadata.get("random_fraction", float("nan")))
    return {"data_action_fraction": [float((a == k).double().mean()) for k in range(q.shape[1])],
            "data_rare_fraction": float((a != h).double().mean()),
            "behaviour_rare_probability": float(ds.metadata.get("rare_probability", rf / 2)),
            "q_data": float(at(a).mean()), "q_other": float(at(1 - a).mean()),
            "q_heuristic": float(at(h).mean()), "q_rare": float(at(rare).mean()),
            "greedy_rare_fraction": float((q.argmax(1) == rare).double().mean())}


def expectile_position(agent: Any, ds: OfflineDataset) -> dict[str, float]:
    """Where a trained discrete IQL's V sits over the data's states: against the mean of the target Q at the
    data's actions (what expectile 0.5 aims at) and the mean of max_a Q_target(s, a); `position` is
    (V - mean) / (max - mean), 0 at the mean and 1 at the max (lesson 3)."""
    obs, actions = ds.observations.to(agent.device), ds.actions.to(agent.device)
    with torch.no_grad():
        q_all = agent.q_target(agent.normalizer(obs))
        q_data = q_all.gather(1, actions.view(-1, 1)).squeeze(1)
        v = agent.values(obs)
    mean_q, max_q, v_mean = float(q_data.mean()), float(q_all.max(-1).values.mean()), float(v.mean())
    return {"q_data_mean": mean_q, "q_max_mean": max_q, "v_mean": v_mean,
            "position": (v_mean - mean_q) / max(max_q - mean_q, 1e-8)}


def run_job(algo: str, seed: int, steps: int, data: dict | None = None, **run_kwargs) -> CartPoleRun:
    """One run for `offline_rl.parallel.run_parallel`: collect `dataset(seed=seed, **data)`, train `algo` on it
    with `run`, and add the final Q's `action_coverage` on the data (agents with `q_values`) and, for IQL, its
    `expectile_position`, as diagnostics."""
    ds = dataset(seed=seed, **(data or {}))
    r = run(algo, ds, steps, seed=seed, keep_agent=True, **run_kwargs)
    if hasattr(r.agent, "q_values"):
        r.diagnostics["coverage"] = action_coverage(r.agent.q_values(ds.observations), ds)
    if hasattr(r.agent, "values") and hasattr(r.agent, "q_target"):
        r.diagnostics["expectile_position"] = expectile_position(r.agent, ds)
    r.diagnostics["data"] = dataset_facts(ds)
    r.agent = None  # results travel back from worker processes; the agent stays there
    return r


def call_file_function(path: str, function: str, **kwargs) -> Any:
    """Load the Python file at `path` as a module and return `function(**kwargs)` from it.

    A job function for `offline_rl.parallel.run_parallel` when the code to run lives in a learner's file
    (exercise 2's `train_and_evaluate`), which worker processes cannot import by module name. The file's
    `if __name__ == "__main__":` part does not run.
    """
    path = str(Path(path).resolve())
    name = "_offline_rl_file_" + hashlib.sha1(path.encode()).hexdigest()[:12]
    spec = importlib.util.spec_from_file_location(name, path)
    if spec is None or spec.loader is None:
        raise FileNotFoundError(f"cannot load {path} as a Python file")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return getattr(module, function)(**kwargs)


def curves(results: Sequence[CartPoleRun], name: str) -> np.ndarray:
    """(seeds, log points) array of one metric."""
    return np.array([r.metrics[name] for r in results], dtype=np.float64)


# ---------------------------------------------------------------------- V as an expectile (lesson 3)
def fit_expectile(q_samples: torch.Tensor, tau: float, steps: int = 500, lr: float = 0.1) -> torch.Tensor:
    """The tau-expectile of each row of `q_samples` (S, K), found the way IQL finds V: by gradient descent
    on the expectile loss (offline_rl.algos.iql.expectile_loss), one scalar v per row."""
    v = q_samples.mean(1).clone().requires_grad_(True)
    opt = torch.optim.Adam([v], lr=lr)
    for _ in range(steps):
        loss = expectile_loss(q_samples - v[:, None], tau)
        opt.zero_grad()
        loss.backward()
        opt.step()
    return v.detach()


# ---------------------------------------------------------------------- exercise harness
class LossFnAgent(NaiveDQN):
    """A Q-learning agent whose loss is supplied by the caller (the learner's code in exercise 1).

    `loss_fn(q_all, q_next, batch) -> loss` gets Q(s, .) (with gradient), Q(s', .) (from the target
    network if `target_network`, else from the online network, detached) and the batch. Everything else
    (network, optimizer, target network, greedy policy) is NaiveDQN's, with a NaiveDQNConfig.
    """

    def __init__(self, spec: DatasetSpec, loss_fn: Callable, config: NaiveDQNConfig | None = None,
                 device: str | torch.device = "cpu"):
        super().__init__(spec.obs_dim, spec.n_actions, config, device, spec.obs_mean, spec.obs_std)
        self.loss_fn = loss_fn

    def loss(self, batch) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        obs, next_obs = self.normalizer(batch.observations), self.normalizer(batch.next_observations)
        q_all = self.q(obs)
        with torch.no_grad():
            q_next = (self.q_target if self.q_target is not None else self.q)(next_obs)
        loss = self.loss_fn(q_all, q_next, batch)
        q_data = q_all.gather(1, batch.actions.view(-1, 1)).squeeze(1)
        return loss, {"loss": loss.detach(), **q_metrics(q_all, q_data)}


@dataclass(frozen=True)
class LossFnAlgo:
    """Exercise 1's algorithm for `runs.build`: a LossFnAgent with the learner's `loss_fn`, configured as
    `naive-dqn` is (its presets and fields) and, having no `make_sampler`, trained on epochs of transitions."""

    loss_fn: Callable

    def make_agent(self, spec: DatasetSpec, device: str | torch.device = "cpu", preset: str | None = None,
                   dataset: OfflineDataset | None = None, **overrides) -> LossFnAgent:
        """The algorithm protocol's `make_agent` (`dataset` is not needed: the statistics are the spec's)."""
        config = make_config(NaiveDQNConfig, preset, naive_dqn.PRESETS, overrides, "naive-dqn")
        return LossFnAgent(spec, self.loss_fn, config, device)


def run_loss_fn(loss_fn: Callable, ds: OfflineDataset, steps: int, seed: int = 0, eval_episodes: int = 10,
                log_every: int = 50, **config) -> CartPoleRun:
    """Train a LossFnAgent with `loss_fn` on `ds` through the shared loop; evaluate its greedy policy."""
    configure_threads()
    agent, sampler = runs.build(LossFnAlgo(loss_fn), ds, seed, overrides=config)  # NaiveDQN's epochs of transitions
    spec = DatasetSpec.from_dataset(ds)
    res = train(agent, sampler, steps, eval_env=spec.make_env, final_episodes=eval_episodes, seed=seed,
                log_every=log_every, progress=False)
    final = res["final"]
    return CartPoleRun(algo="custom", seed=seed, steps=res["log"]["steps"], metrics=res["log"]["metrics"],
                     final_return=final["return_mean"], final_returns=final["returns"],
                     steps_per_s=res["train_steps_per_s"], config=dataclasses.asdict(agent.config))


# ---------------------------------------------------------------------- plots of Q spanning decades
def plot_q_curves(ax, runs: dict[str, Sequence[CartPoleRun]], metric: str = "q_max", title: str = "",
                  hlines: dict[str, float] | None = None, colors: dict[str, str] | None = None) -> None:
    """One thin line per seed (a colour per agent) on a log axis: Q spans 1 to 10^7 here, and a
    mean +- std band over seeds that differ by decades would hide more than it shows. `colors`: a colour
    per agent name (`plotting.label_colors`), the same the figure's other panels use."""
    # Here, not at the top: run_parallel's fresh worker processes import this module for `run_job`, and
    # matplotlib would add 0.35-0.5 s to each (54 workers in lesson 6); only the lesson's own process plots.
    from offline_rl import plotting

    for color, (name, rs) in zip(plotting.label_colors(list(runs), colors), runs.items()):
        for j, r in enumerate(rs):
            ax.plot(r.steps, np.maximum(np.asarray(r.metrics[metric]), 1e-3), color=color, lw=1.2, alpha=0.8,
                    label=f"{name} ({len(rs)} seeds)" if j == 0 else None)
    for k, (label, y) in enumerate((hlines or {}).items()):
        ax.axhline(y, color="k", ls=("--", ":", "-.")[k % 3], lw=1, label=label)
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel(metric)
    if title:
        ax.set_title(title)
    # Below the panel: Q curves that span decades leave no free corner inside it.
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=1)
    ax.grid(alpha=0.3)


def dt_dial(models: dict[int, Any], datasets: dict[int, OfflineDataset], best: dict[int, float],
            targets: dict[str, float], seeds: Sequence[int], episodes: int) -> tuple[dict[str, list[float]],
                                                                                 dict[str, list[list[float]]]]:
    """Lesson 4's return dial: each seed's DT asked for f x its data's best return, for every (name, f) of
    `targets`, on the same `episodes` evaluation episodes per seed (seed 50,000 + seed). Returns (per target
    each seed's mean achieved return, per target each seed's episode returns)."""
    means: dict[str, list[float]] = {name: [] for name in targets}
    returns: dict[str, list[list[float]]] = {name: [] for name in targets}
    for seed in seeds:
        env_fn = DatasetSpec.from_dataset(datasets[seed]).make_env
        for name, f in targets.items():
            r = evaluate(models[seed].policy(target_return=f * best[seed]), env_fn, episodes=episodes,
                         num_envs=episodes, seed=50_000 + seed).returns
            means[name].append(float(r.mean()))
            returns[name].append(r.tolist())
    return means, returns


def dial_rises(means: dict[str, list[float]], names: Sequence[str]) -> tuple[bool, str]:
    """Whether the mean achieved return rises over the first three targets (low < medium < at the best) and is
    higher at the best than at the low target in every seed; and the numbers, as a sentence."""
    mean = {k: float(np.mean(v)) for k, v in means.items()}
    per_seed = np.array([means[k] for k in names[:3]])  # (3 targets up to the best, seeds)
    ok = bool(mean[names[0]] < mean[names[1]] < mean[names[2]] and (per_seed[2] > per_seed[0]).all())
    return ok, (f"mean achieved over {per_seed.shape[1]} seeds: low {mean[names[0]]:.0f}, medium "
                f"{mean[names[1]]:.0f}, at the best {mean[names[2]]:.0f}; at the best vs low per seed "
                f"{per_seed[2].round(0)} vs {per_seed[0].round(0)}")


def plot_dt_dial(path, targets: dict[str, float], means: dict[str, dict[str, list[float]]], best: dict[int, float],
                 seeds: Sequence[int], episodes: int) -> Any:
    """Lesson 4's return dial: achieved against requested return, both in units of each seed's data best, a
    point per seed and a mean line per model (`means`: {"kept": dt_dial's means, "last": ...})."""
    from offline_rl import plotting

    fig, ax = plotting.new_figure(width=7.5)
    xs = np.array(list(targets.values()))
    bests = np.array([best[s] for s in seeds])
    for model, per_target in means.items():
        ys = np.array([per_target[k] for k in targets]).T / bests[:, None]  # (seeds, targets)
        for i, s in enumerate(seeds):
            ax.plot(xs, ys[i], "o" if model == "kept" else "x", color=f"C{i}", alpha=0.8, ms=5,
                    label=f"seed {s}, the {model} model (data's best {best[s]:.0f})")
        ax.plot(xs, ys.mean(0), "-" if model == "kept" else "--", color="k", lw=1.5,
                label=f"the {model} model: mean over {len(seeds)} seeds")
    ax.plot([0, xs.max()], [0, xs.max()], ls=":", color="gray", label="achieved = requested")
    ax.axhline(1.0, ls="--", color="C3", lw=1.2, label="the data's best return")
    ax.set_xlabel("requested return / the data's best return")
    ax.set_ylabel("achieved return / the data's best return")
    ax.set_ylim(0, 2.1)
    ax.set_title(f"Requested vs achieved ({episodes} episodes a point)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3)
    return plotting.save(fig, path)


def plot_dt_losses(logs: dict[int, dict], floor: dict[int, float], chosen: dict[int, int],
                   loss_fresh: dict[str, dict[int, float]], path) -> Any:
    """Lesson 4's loss figure: each seed's training-batch loss (smoothed over 3 windows, solid) and its loss on
    the held-out episodes (dashed, dropout off), the step where that was lowest (a triangle: the model kept),
    log 2, the floor of the held-out episodes (`mixed_quality_loss_floor`, mean over seeds), and the loss on
    fresh episodes of the kept model and of the last one (`loss_fresh["kept"]`, `["last"]`: circles, crosses)."""
    from offline_rl import plotting  # here: see plot_q_curves

    fig, ax = plotting.new_figure(width=7.0)
    seeds = list(logs)
    steps = logs[seeds[0]]["steps"]
    for i, s in enumerate(seeds):
        m = logs[s]["metrics"]
        ax.plot(steps, smooth(m["loss_action"], 3), color=f"C{i}", lw=1.2, label=f"seed {s}: training batches")
        ax.plot(steps, m["heldout_loss_action"], color=f"C{i}", lw=1.2, ls="--", label=f"seed {s}: held-out episodes")
        k = steps.index(chosen[s])
        ax.plot([chosen[s]], [m["heldout_loss_action"][k]], "v", color=f"C{i}", ms=8)
    ax.plot([], [], "v", color="gray", label="lowest held-out loss: the model kept")
    ax.axhline(float(np.log(2)), ls="--", lw=1, color="gray", label="log 2 (a coin flip)")
    ax.axhline(float(np.mean(list(floor.values()))), ls=":", lw=1.2, color="k", label="floor on held-out episodes")
    colors = [f"C{i}" for i in range(len(seeds))]
    ax.scatter([chosen[s] for s in seeds], [loss_fresh["kept"][s] for s in seeds], color=colors, marker="o",
               facecolors="none", zorder=4, label="fresh episodes, the model kept")
    ax.scatter([steps[-1]] * len(seeds), [loss_fresh["last"][s] for s in seeds], color=colors, marker="x", zorder=4,
               label="fresh episodes, the last model")
    ax.set_xlabel("training step")
    ax.set_ylabel("action loss (cross-entropy, nats)")
    ax.set_title(f"DT loss: training vs held out ({steps[-1]} steps)")
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.grid(alpha=0.3)
    return plotting.save(fig, path)
