"""Lesson 3b's experiment: where IQL's expectile matters, on data whose good parts must be stitched.

The world is `offline_rl.gridworld.ChainEnv`: at the start, a sure exit (reward `EXIT_REWARD`) or a corridor
of `LENGTH - 1` states to a goal (`GOAL_REWARD`); stepping off the corridor ends the episode with nothing.
The log (`dataset`) was gathered by a behaviour that rarely enters (`ENTER_P`) and often steps off
(1 - `FORWARD_P`), from states drawn anywhere along the chain: many episodes reach the goal from inside the
corridor, almost none from the start. So the best action at the start is in the data, and so are the good
actions after it, but in different episodes: a method has to stitch them.

- `dataset(seed)`, `data_facts(ds)`: the log and what it holds (episodes from the start, and how many of them
  reach the goal: the claim that no logged episode crosses the chain is checked, not assumed);
- `tabular_iql(ds, tau)`: IQL's two backups solved exactly on the data's own states and actions (no network):
  the value the expectile lets through, and which action the advantage-weighted policy takes at the start;
- `expectile_threshold(...)`: the same in closed form for the behaviour's own probabilities;
- `run_job(method, seed, ...)`: one method trained on the log of `seed` through the shared loop, with what it
  learned at every state (V and Q for the value-based methods) and its return from the start;
- `plot_values` / `plot_returns`: the lesson's figure.
"""

from __future__ import annotations

import time
from typing import Any, Mapping, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl import runs
from offline_rl.collect import collect
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.gridworld import ChainEnv  # noqa: F401 - registers offline_rl/Chain-v0
from offline_rl.training import train
from offline_rl.utils import configure_threads

ENV_ID = "offline_rl/Chain-v0"
LENGTH = 10  # the start and 9 corridor states: 9 moves on from the start to the goal
EXIT_REWARD, GOAL_REWARD = 3.0, 10.0
ENTER_P = 0.3  # the behaviour enters the corridor at the start with this probability (else it exits)
FORWARD_P = 0.6  # and moves on inside it with this one (else it steps off)
EPISODES = 300  # starts drawn uniformly over the 10 states: about 30 from the start
GAMMA = 0.99  # every agent's default discount
BETA = 3.0  # IQL's default inverse temperature of exp(beta * A)
TARGET_TAU = 0.1  # every Q-learner's Polyak rate, as in lessons 1-3
TAUS = (0.5, 0.7, 0.9)
# Method key -> (the `offline-rl train` algorithm, its settings, label).
METHODS: dict[str, tuple[str, dict[str, Any], str]] = {
    "bc": ("bc", {"normalize_obs": False}, "BC"),
    "filtered_bc": ("bc", {"normalize_obs": False, "top_fraction": 0.25}, "%BC"),
    "naive_dqn": ("naive-dqn", {"target_tau": TARGET_TAU}, "naive DQN"),  # the full max, no penalty: the control
    "cql": ("cql", {"target_tau": TARGET_TAU}, "CQL"),
    **{f"iql_{t}": ("iql", {"expectile": t, "target_tau": TARGET_TAU}, f"IQL tau={t}") for t in TAUS},
    "dt": ("dt", {"preset": "small", "context": LENGTH, "sample_actions": False}, "DT"),
}

COLORS = {m: f"C{i}" for i, m in enumerate(METHODS)}  # one colour per method in both panels


def behaviour(obs: np.ndarray, rng: np.random.Generator) -> int:
    """The logging policy: at the start enter with probability ENTER_P; in the corridor move on with FORWARD_P."""
    state = int(np.argmax(obs))
    return int(rng.random() < (ENTER_P if state == 0 else FORWARD_P))


def dataset(seed: int = 0, episodes: int = EPISODES, device: str | torch.device = "cpu") -> OfflineDataset:
    """The log: `episodes` episodes of `behaviour`, each from a uniformly drawn state (`ChainEnv(start=None)`).
    Its metadata names the task (`offline_rl/Chain-v0`, every episode from the start), which is what the
    agents are evaluated on."""
    c = collect(ENV_ID, episodes=episodes, policy="heuristic", seed=seed, env_kwargs={"start": None},
                act_fn=behaviour)
    env = gym.make(ENV_ID)
    meta = {"env_id": ENV_ID, "max_episode_steps": env.spec.max_episode_steps, "seed": seed,
            "behaviour_policy": f"enter {ENTER_P:g}, move on {FORWARD_P:g}, starts anywhere on the chain"}
    ds = OfflineDataset.from_episodes(c.episodes, env.observation_space, env.action_space, device=device, metadata=meta)
    env.close()
    return ds


def _states(ds: OfflineDataset) -> np.ndarray:
    return ds.observations.argmax(dim=1).cpu().numpy()


def data_facts(ds: OfflineDataset) -> dict[str, float]:
    """Episodes, returns, and the two numbers stitching is about: how many episodes start at the start, and how
    many of those reach the goal (none, for the experiment to be about stitching)."""
    ret = ds.episode_returns().double().cpu().numpy()
    first = _states(ds)[ds.episode_starts.cpu().numpy()]
    from_start = first == 0
    return {"transitions": len(ds), "episodes": ds.n_episodes, "return_mean": float(ret.mean()),
            "return_max": float(ret.max()), "episodes_from_start": int(from_start.sum()),
            "from_start_reaching_goal": int((from_start & (ret >= GOAL_REWARD)).sum()),
            "episodes_reaching_goal": int((ret >= GOAL_REWARD).sum()),
            "share_reaching_goal": float((ret >= GOAL_REWARD).mean())}


def weighted_expectile(values: np.ndarray, weights: np.ndarray, tau: float, iters: int = 100) -> float:
    """The tau-expectile m of a discrete distribution: sum_i w_i |tau - 1(x_i < m)| (x_i - m) = 0, the minimum
    of IQL's expectile loss. Solved by its fixed point m = sum_i w'_i x_i / sum_i w'_i with w'_i = w_i tau above
    m and w_i (1 - tau) below (a weighted mean whose weights stop changing once m is between the same x's)."""
    m = float(np.average(values, weights=weights))
    for _ in range(iters):
        w = weights * np.where(values >= m, tau, 1.0 - tau)
        new = float(np.average(values, weights=w))
        if abs(new - m) < 1e-12:
            break
        m = new
    return m


def tabular_iql(ds: OfflineDataset, tau: float, gamma: float = GAMMA, beta: float = BETA, sweeps: int = 200
                ) -> dict[str, Any]:
    """IQL's backups solved exactly on the log, a table instead of networks: the reference the trained agents are
    checked against.

    For every logged (s, a): Q(s, a) = r + gamma (1 - d) V(s') (the chain is deterministic, so one logged
    transition per (s, a) is the model); V(s) = the tau-expectile of Q(s, a) over the logged actions at s,
    weighted by how often each was logged; repeated until nothing changes. The advantage-weighted policy at s
    is pi(a | s) ~ n(s, a) min(exp(beta (Q(s, a) - V(s))), 100): its most likely action is what the trained
    policy should learn. Returns {"v": (LENGTH,), "q": (LENGTH, 2) (nan where an action was never logged),
    "counts", "action_at_start", "return_from_start"}.
    """
    s, a = _states(ds), ds.actions.cpu().numpy().astype(int)
    s2, r = ds.next_observations.argmax(dim=1).cpu().numpy(), ds.rewards.double().cpu().numpy()
    d = ds.terminations.cpu().numpy().astype(bool)
    n = ds.observations.shape[1]
    counts = np.zeros((n, 2))
    np.add.at(counts, (s, a), 1.0)
    # the chain is deterministic: every logged transition of an (s, a) is the same, so any one is its model
    reward, nxt, done = np.zeros((n, 2)), np.zeros((n, 2), dtype=int), np.ones((n, 2), dtype=bool)
    reward[s, a], nxt[s, a], done[s, a] = r, s2, d
    v = np.zeros(n)
    for _ in range(sweeps):
        q = np.where(counts > 0, reward + gamma * np.where(done, 0.0, v[nxt]), np.nan)
        new = np.array([weighted_expectile(q[i][counts[i] > 0], counts[i][counts[i] > 0], tau)
                        if counts[i].any() else 0.0 for i in range(n)])
        if np.abs(new - v).max() < 1e-12:
            break
        v = new
    weight = counts * np.minimum(np.exp(beta * np.nan_to_num(q - v[:, None], nan=-np.inf)), 100.0)
    actions = np.argmax(weight, axis=1)
    return {"v": v, "q": q, "counts": counts, "actions": actions, "action_at_start": int(actions[0]),
            "return_from_start": return_from_start(actions)}


def return_from_start(actions: Sequence[int]) -> float:
    """The return of the deterministic policy with `actions[s]` at state s, from the start."""
    if actions[0] == 0:
        return EXIT_REWARD
    return GOAL_REWARD if all(int(a) == 1 for a in actions[1:]) else 0.0


def expectile_threshold(tau: float, length: int = LENGTH, gamma: float = GAMMA, p: float = FORWARD_P) -> float:
    """Q(start, enter) in closed form, for a log whose corridor actions come in the behaviour's proportions
    (moving on p, stepping off 1 - p): moving on is the higher value, so V(s) = c Q(s, on) + (1 - c) 0 with
    c = tau p / (tau p + (1 - tau)(1 - p)), and Q(s, on) = gamma V(s + 1), Q(last, on) = GOAL_REWARD. The
    goal's value reaches the start as GOAL_REWARD c^(L-1) gamma^(L-2); the start's choice flips from the exit
    to the corridor when that passes EXIT_REWARD."""
    c = tau * p / (tau * p + (1.0 - tau) * (1.0 - p))
    return float(GOAL_REWARD * c ** (length - 1) * gamma ** (length - 2))


def run_job(method: str, seed: int, steps: int, dt_steps: int, eval_episodes: int = 5,
            device: str = "cpu") -> dict[str, Any]:
    """Train `method` on the log of `seed`, evaluate it from the start; a plain, picklable result with the
    return, the action its policy takes at every state, and (value-based methods) V and Q at every state."""
    if method not in METHODS:
        raise ValueError(f"unknown method '{method}'; choose from {', '.join(METHODS)}")
    configure_threads()
    ds = dataset(seed, device=device)
    spec = DatasetSpec.from_dataset(ds)
    algo, settings, _ = METHODS[method]
    settings = dict(settings)
    # seeded, then the agent, then its sampler
    agent, sampler = runs.build(algo, ds, seed, settings.pop("preset", None), settings, device=device)
    n_steps = dt_steps if method == "dt" else steps
    t0 = time.perf_counter()
    train(agent, sampler, n_steps, seed=seed, log_every=max(n_steps // 10, 1), progress=False)
    seconds = time.perf_counter() - t0
    ev = evaluate(agent.policy(), spec.make_env, episodes=eval_episodes, num_envs=1, seed=10_000 + seed)
    out = {"method": method, "seed": seed, "steps": n_steps, "return": ev.mean, "train_seconds": seconds,
           "data": data_facts(ds)}
    states = torch.eye(LENGTH, device=agent.device)
    if hasattr(agent, "q_values"):
        with torch.no_grad():
            out["q"] = agent.q_values(states).cpu().double().numpy().tolist()
            if hasattr(agent, "values"):
                out["v"] = agent.values(states).cpu().double().numpy().reshape(-1).tolist()
    if method != "dt":  # an MLP policy acts on the state alone: its action at every state
        with torch.no_grad():
            out["actions"] = agent.act(states).cpu().numpy().astype(int).tolist()
    return out


def optimal_values(length: int = LENGTH, gamma: float = GAMMA) -> np.ndarray:
    """V*(s) of the task: the goal's discounted value from every state (the exit pays less from the start)."""
    return GOAL_REWARD * gamma ** (length - 1 - np.arange(length, dtype=np.float64))


def plot_values(ax, learned: Mapping[float, Sequence[Sequence[float]]], tabular: Mapping[float, np.ndarray]) -> None:
    """IQL's V(s) along the chain per tau (mean over seeds, dots per seed), the exact tabular backup as a
    line, V* dotted and the exit's reward dashed: how far back along the corridor the goal's value travels."""
    x = np.arange(LENGTH)
    for tau in learned:
        v = np.asarray(learned[tau], dtype=np.float64)
        color = COLORS[f"iql_{tau}"]
        ax.plot(x, tabular[tau], color=color, lw=1.0, label=f"tau={tau}: exact backup on the log")
        ax.scatter(np.repeat(x[None, :], len(v), axis=0).ravel(), v.ravel(), color=color, s=8, alpha=0.6,
                   label=f"tau={tau}: trained IQL (each seed)")
    # the same line styles as the return panel's levels: the goal dotted, the exit dashed
    ax.plot(x, optimal_values(), "k:", lw=1.0, label="V* (the goal's value)")
    ax.axhline(EXIT_REWARD, color="dimgray", ls="--", lw=1.0, label=f"the exit's reward ({EXIT_REWARD:g})")
    ax.set_xlabel("state (0 = the start; 1-9 the corridor)")
    ax.set_ylabel("V(s)")
    ax.set_title("how far the goal's value travels back", fontsize=9)
    ax.set_xticks(x)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=6, loc="upper center", bbox_to_anchor=(0.5, -0.2), ncol=2)  # below the axes, off the data
