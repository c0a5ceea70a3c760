"""Helpers of lessons 0 and 0b (the recap of inverse RL and of behavioral cloning).

The experiments themselves (which policies, which jolts, which seeds, which statistic) are written out in
`lessons/00_recap_irl.py` and `lessons/00b_recap_bc.py`; the algorithms are in `offline_rl.algos` (`irl.py`,
`bc.py`, `reinforce.py`).
What lives here is what the lesson, its tests and its worker processes share:

- grid helpers: `optimal_action_sets`, `pearson`, `spearman`, `mean_pairwise_corr`, `tie_uniform_expert`,
  `maxent_train` (rounds of MaxEnt IRL on the grid), `maxent_runs` (lesson 0's three runs of each seed),
  `maxent_fresh_rewards` (fresh networks on any mask of observed cells);
- the CartPole expert (`cartpole_expert`, a cached REINFORCE run), its demonstrations (`expert_episodes`,
  `episodes_dataset`), a behavioral clone (`clone`);
- the two jolts: `JoltState` moves the simulator's start *state*; `JoltFirstObservation` is the newsletter's
  version, which only adds the noise to the first *observation* the policy sees;
- `bc_cliff_seed`, one seed of the cliff experiment (a module-level function, so `run_parallel` can run
  the seeds in worker processes), and the plots.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl import runs
from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.irl import MaxEntIRL, MaxEntIRLConfig, soft_value_iteration, state_visitation
from offline_rl.algos.reinforce import ReinforceResult, cached_expert, train_expert
from offline_rl.collect import collect
from offline_rl.course.claims import spearman  # noqa: F401 - part of the grid helpers lesson 0 calls
from offline_rl.data import OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.gridworld import ACTION_NAMES, GridWorld
from offline_rl.training import train
from offline_rl.utils import configure_threads

DEFAULT_CACHE = Path("results") / "cache"  # trained CartPole experts (a cache only: a fresh run trains them);
# lesson 0 passes its output folder's cache/ instead, so that `--out X` writes nothing outside X
ENV_ID = "CartPole-v1"


# ====================================================================== grid helpers (sections 1 and 3)
def pearson(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson's correlation (0 when either side is constant)."""
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.std() == 0 or b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def mean_pairwise_corr(rows: np.ndarray) -> float:
    """Mean Pearson correlation over all pairs of rows (seeds)."""
    n = rows.shape[0]
    return float(np.mean([pearson(rows[i], rows[j]) for i in range(n) for j in range(i + 1, n)]))


def optimal_action_sets(q: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """(S, A) booleans: action a is optimal in s when Q(s, a) >= max_a' Q(s, a') - tol * max|Q(s, .)|."""
    scale = np.maximum(np.abs(q).max(1, keepdims=True), 1e-12)
    return q >= q.max(1, keepdims=True) - tol * scale


def states_matching(optimal: np.ndarray, policy: np.ndarray, states: np.ndarray) -> int:
    """In how many of `states` (a boolean mask) the table `policy` picks one of the `optimal` actions."""
    ok = optimal[np.arange(len(policy)), policy]
    return int(ok[states].sum())


def max_scaled_difference(w: np.ndarray, true_reward: np.ndarray) -> float:
    """max_s |w(s) / max|w| - R(s)|: how far a recovered reward, scaled to max |w| = 1, is from the true one."""
    w = np.asarray(w, dtype=np.float64)
    return float(np.abs(w / np.abs(w).max() - true_reward).max())


def unique_argmax_is(values: np.ndarray, index: int) -> bool:
    """True when `values` is largest at `index` and nowhere else."""
    values = np.asarray(values)
    return bool(np.argmax(values) == index and np.sum(values == values.max()) == 1)


def tie_uniform_expert(grid: GridWorld, gamma: float = 0.9, tol: float = 1e-6) -> np.ndarray:
    """pi_E(a | s): uniform over the actions optimal for the true reward (ties within tol)."""
    opt = optimal_action_sets(grid.value_iteration(gamma).q, tol).astype(np.float64)
    return opt / opt.sum(1, keepdims=True)


def maxent_train(irl: MaxEntIRL, grid: GridWorld, d_expert: np.ndarray, start: np.ndarray, observed: np.ndarray,
                 rounds: int, gamma: float = 0.9, horizon: int = 12,
                 report_every: int = 8) -> tuple[np.ndarray, list[int], list[float]]:
    """`rounds` MaxEnt updates of `irl` (one-hot cell features); returns (reward, report rounds, Pearson
    with the true reward at those rounds).

    Each round: soft value iteration for the current reward, the soft-optimal policy's expected visits
    over `horizon` steps from `start`, and one Adam step on sum_s (D_expert(s) - D_policy(s)) grad r(s).
    Both visitations are multiplied by `observed`: a cell the data does not record gives no gradient.
    """
    S = grid.n_states
    feats = torch.eye(S)
    observed = np.asarray(observed, dtype=bool)
    d_e = torch.as_tensor(np.asarray(d_expert) * observed, dtype=torch.float32)
    corr_rounds, corrs = [], []
    for k in range(rounds + 1):
        with torch.no_grad():
            r = irl.reward(feats).double().cpu().numpy()
        if k % report_every == 0 or k == rounds:
            corr_rounds.append(k)
            corrs.append(pearson(r, grid.reward))
        if k == rounds:
            break
        pi, _ = soft_value_iteration(grid.next_state, r, gamma)
        d_policy = state_visitation(grid.next_state, pi, start, horizon) * observed
        irl.update(feats, feats, d_e, torch.as_tensor(d_policy, dtype=torch.float32))
    return r, corr_rounds, corrs


def expert_visitation(grid: GridWorld, gamma: float = 0.9, horizon: int = 12) -> tuple[np.ndarray, np.ndarray]:
    """(the start distribution, uniform over the non-goal cells; the expected visits over `horizon` steps of
    the expert that picks uniformly among the optimal actions): the data of lesson 0's MaxEnt runs."""
    non_goal = np.arange(grid.n_states) != grid.goal
    start = np.where(non_goal, 1.0 / non_goal.sum(), 0.0)
    return start, state_visitation(grid.next_state, tie_uniform_expert(grid, gamma), start, horizon)


def fresh_maxent(grid: GridWorld, seed: int) -> MaxEntIRL:
    """Lesson 0's reward network: an MLP 25 -> 64 -> 64 -> 1 on the cell's one-hot, Adam at lr 0.005."""
    return MaxEntIRL(MaxEntIRLConfig(feature_dim=grid.n_states, hidden=(64, 64), lr=0.005, seed=seed))


def maxent_fresh_rewards(grid: GridWorld, seeds: Sequence[int], rounds: int, observed: np.ndarray,
                         gamma: float = 0.9, horizon: int = 12) -> np.ndarray:
    """(seeds, cells): the reward of a fresh network per seed after `rounds` rounds on the `observed` cells."""
    start, d_expert = expert_visitation(grid, gamma, horizon)
    return np.array([maxent_train(fresh_maxent(grid, seed), grid, d_expert, start, observed, rounds, gamma,
                                  horizon, rounds)[0] for seed in seeds])


def maxent_runs(grid: GridWorld, seeds: Sequence[int], rounds: int, gamma: float = 0.9, horizon: int = 12,
                report_every: int = 8,
                top_rows: int = 2) -> tuple[list[tuple], list[tuple], list[np.ndarray], np.ndarray]:
    """Lesson 0's three MaxEnt runs per seed, each `rounds` rounds of `maxent_train`.

    The expert picks uniformly among the optimal actions (`tie_uniform_expert`) from every non-goal cell;
    its visitation over `horizon` steps is the data. Per seed: a fresh network (MLP 25 -> 64 -> 64 -> 1,
    Adam at lr 0.005) fitted on the whole grid; a fresh network fitted on the data of the top `top_rows` rows
    only; and the newsletter's sabotage: the *same* network, already fitted on the whole grid, trained
    further on the top rows. Returns (whole-grid results, top-rows results, the continued networks' rewards, the
    mask of the observed top-rows cells)."""
    start, d_expert = expert_visitation(grid, gamma, horizon)
    everything = np.ones(grid.n_states, dtype=bool)
    top = np.arange(grid.n_states) < top_rows * grid.size
    full_runs, top_runs, continued = [], [], []
    for seed in seeds:
        net = fresh_maxent(grid, seed)
        full_runs.append(maxent_train(net, grid, d_expert, start, everything, rounds, gamma, horizon, report_every))
        top_runs.append(maxent_train(fresh_maxent(grid, seed), grid, d_expert, start, top, rounds, gamma, horizon,
                                     report_every))
        # The newsletter's sabotage: keep training the *same* network (already fitted on the whole grid) on the
        # top rows.
        continued.append(maxent_train(net, grid, d_expert, start, top, rounds, gamma, horizon, report_every)[0])
    return full_runs, top_runs, continued, top


# ====================================================================== the CartPole expert and its clones
class JoltState(gym.Wrapper):
    """CartPole whose start *state* is jolted: after reset, state += U(-jolt, jolt) on every component
    (cart position and velocity, pole angle and angular velocity); the first observation is that state.

    The noise comes from the env's own seeded RNG, so `evaluate(..., seed=...)` repeats exactly, and two
    policies evaluated with the same seed start from the very same jolted states.
    """

    def __init__(self, env: gym.Env, jolt: float):
        super().__init__(env)
        self.jolt = float(jolt)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.jolt > 0:
            base = self.env.unwrapped
            state = np.asarray(base.state, dtype=np.float64)
            base.state = state + base.np_random.uniform(-self.jolt, self.jolt, size=state.shape)
            obs = np.array(base.state, dtype=np.float32)
        return obs, info


class JoltFirstObservation(gym.Wrapper):
    """The newsletter's jolt: U(-jolt, jolt) is added to the first *observation* only; the simulator's state is
    left as reset made it. The policy acts once on a wrong picture, then sees the true state again.

    Same RNG draws as `JoltState`, so the two jolts of one seed use the same noise.
    """

    def __init__(self, env: gym.Env, jolt: float):
        super().__init__(env)
        self.jolt = float(jolt)

    def reset(self, **kwargs):
        obs, info = self.env.reset(**kwargs)
        if self.jolt > 0:
            noise = self.env.unwrapped.np_random.uniform(-self.jolt, self.jolt, size=np.shape(obs))
            obs = (np.asarray(obs, dtype=np.float64) + noise).astype(np.float32)
        return obs, info


JOLTS = {"state": JoltState, "observation": JoltFirstObservation}


def jolted_env_fn(jolt: float, where: str = "state", env_id: str = ENV_ID):
    """An env factory for `evaluate`: CartPole with its start jolted in the `state` or the first `observation`."""
    if where not in JOLTS:
        raise ValueError(f"where must be one of {sorted(JOLTS)}, got {where!r}")
    wrapper = JOLTS[where]
    return lambda: wrapper(gym.make(env_id), jolt)


def cartpole_expert(seed: int = 0, cache_dir: str | Path | None = DEFAULT_CACHE,
                    retrain: bool = False) -> tuple[ReinforceResult, bool]:
    """The REINFORCE CartPole expert for `seed` (cached in `cache_dir`; None: always train)."""
    if cache_dir is None:
        return train_expert(seed=seed), True
    return cached_expert(Path(cache_dir) / f"cartpole_expert_seed{seed}.pt", seed=seed, retrain=retrain)


def expert_episodes(expert: ReinforceResult, episodes: int, seed: int = 0) -> list[dict[str, np.ndarray]]:
    """`episodes` greedy expert episodes of CartPole-v1 (episode i starts from reset seed seed*100003 + i, so
    the first n of them are the same whatever `episodes` is: clones from 1, 5 and 25 episodes are nested)."""
    actor = expert.actor.cpu().eval()

    def act(obs: np.ndarray, _rng) -> int:
        with torch.inference_mode():
            return int(actor(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax(-1))

    return collect(ENV_ID, episodes=episodes, policy="heuristic", act_fn=act, seed=seed).episodes


def episodes_dataset(episodes: Sequence[dict[str, np.ndarray]]) -> OfflineDataset:
    """CartPole episodes as an OfflineDataset."""
    env = gym.make(ENV_ID)
    ds = OfflineDataset.from_episodes(list(episodes), env.observation_space, env.action_space,
                                      metadata={"env_id": ENV_ID, "max_episode_steps": 500})
    env.close()
    return ds


def clone(dataset: OfflineDataset, steps: int = 2000, seed: int = 0, hidden: tuple[int, ...] = (64, 64),
          lr: float = 1e-3, batch_size: int = 256, device: str | torch.device = "cpu",
          normalize_obs: bool = False) -> tuple[BehavioralCloning, dict]:
    """Behavioral cloning (cross-entropy on the expert's actions), built by `runs.build("bc", ...)` and trained by
    the shared loop. The clones see the raw observations (CartPole's are of order 1; the corridor's one-hots must
    stay 0 where never seen); `normalize_obs` scales them by the data's statistics instead."""
    agent, sampler = runs.build("bc", dataset, seed, overrides={"hidden": hidden, "lr": lr, "batch_size": batch_size,
                                                                "normalize_obs": normalize_obs}, device=device)
    res = train(agent, sampler, steps, seed=seed, log_every=max(steps // 10, 1), progress=False)
    return agent, res


def mean_length(policy, jolt: float, episodes: int, seed: int, where: str = "state") -> float:
    """Mean episode length (500 at most) of `policy` from starts jolted by `jolt` in the `state` or `observation`."""
    res = evaluate(policy, jolted_env_fn(jolt, where), episodes=episodes, num_envs=min(10, episodes), seed=seed)
    return float(res.lengths.mean())


def bc_cliff_seed(seed: int, demo_episodes: Sequence[int], jolts: Sequence[float], eval_episodes: int,
                  bc_steps: int, observation_episodes: int | None = None,
                  cache_dir: str | Path | None = DEFAULT_CACHE, device: str = "cpu") -> dict[str, Any]:
    """One seed of lesson 0's cliff experiment.

    The seed's expert (REINFORCE, cached), `max(demo_episodes)` of its greedy episodes, one clone per entry
    of `demo_episodes` trained on the first n of them, then every policy's mean episode length over
    `eval_episodes` starts jolted in the state by each of `jolts`, and over `observation_episodes` (default:
    the same number) with the newsletter's jolt of the first observation only. All policies of a seed are
    evaluated on the same seeded starts. Returns plain numbers:
    {"lengths": {"state"|"observation": {policy: [length per jolt]}}, facts about the data and clones}.
    """
    configure_threads()
    expert, trained_now = cartpole_expert(seed, cache_dir)
    expert_policy = expert.policy()
    check = evaluate(expert_policy, ENV_ID, episodes=20, num_envs=10, seed=5_000_000 + seed)
    episodes = expert_episodes(expert, max(demo_episodes), seed=seed)
    policies, clones = {"expert": expert_policy}, {}
    for n in demo_episodes:
        ds = episodes_dataset(episodes[:n])
        agent, res = clone(ds, bc_steps, seed=seed, device=device)
        policies[f"clone {n} ep"] = agent.policy()
        clones[n] = {"transitions": len(ds), "train_accuracy": agent.action_accuracy(ds.observations, ds.actions),
                     "final_loss": float(res["log"]["metrics"]["loss_bc"][-1]),
                     "pole_angle_std": float(ds.observations[:, 2].std()),
                     "pole_angle_absmax": float(ds.observations[:, 2].abs().max())}
    ev_seed = 7_000_000 + 1000 * seed  # the same episodes (and jolts) for every policy of this seed
    episodes_for = {"state": eval_episodes, "observation": observation_episodes or eval_episodes}
    lengths = {where: {name: [mean_length(p, j, episodes_for[where], ev_seed, where) for j in jolts]
                       for name, p in policies.items()} for where in JOLTS}
    return {"seed": seed, "expert_trained_now": trained_now, "expert_seconds": expert.seconds,
            "expert_iterations": expert.iterations, "expert_return_20ep": check.mean, "clones": clones,
            "policies": list(policies), "jolts": list(jolts), "lengths": lengths}


# ====================================================================== plots
def plot_tiny_irl(w: np.ndarray, true_reward: np.ndarray, policy: np.ndarray, seed: int, path: str | Path) -> Path:
    """The true reward and one seed's recovered reward with its greedy policy as arrows."""
    from offline_rl import plotting  # here: as in cartpole.plot_q_curves, workers that run jobs do not plot

    fig, axes = plotting.new_figure(ncols=2, width=4.6, height=4.0)
    plotting.heatmap(axes[0], np.asarray(true_reward).reshape(5, 5), title="true reward (+1 landing in (4,4))")
    plotting.heatmap(axes[1], np.asarray(w).reshape(5, 5), title=f"recovered w (seed {seed}) and its greedy policy")
    arrows = {0: (0, -0.3), 1: (0, 0.3), 2: (-0.3, 0), 3: (0.3, 0)}
    for s, a in enumerate(policy):
        r, c = divmod(s, 5)
        dx, dy = arrows[int(a)]
        axes[1].annotate("", xy=(c + dx, r + dy + 0.25), xytext=(c, r + 0.25),
                         arrowprops={"arrowstyle": "->", "color": "red", "lw": 1})
    for ax in axes:
        ax.set_ylabel("grid row")
    axes[0].set_xlabel("grid column")
    axes[1].set_xlabel("grid column; arrows: " + "/".join(ACTION_NAMES))
    return plotting.save(fig, path)


def plot_bc_cliff(jolts: Sequence[float], lengths: dict[str, dict[str, np.ndarray]], path: str | Path,
                  episodes: dict[str, int]) -> Path:
    """Mean episode length against jolt size, one line per policy (seeds as dots): the state jolt (left) and
    the newsletter's first-observation jolt (right)."""
    from offline_rl import plotting

    titles = {"state": "jolting the start state", "observation": "the newsletter's jolt: first observation only"}
    fig, axes = plotting.new_figure(ncols=2, width=5.0, height=3.8)
    x = np.asarray(jolts, dtype=np.float64)
    for ax, where in zip(axes, ("state", "observation")):
        for i, (name, L) in enumerate(lengths[where].items()):
            L = np.asarray(L, dtype=np.float64)  # (seeds, jolts)
            offset = (i - (len(lengths[where]) - 1) / 2) * 0.006  # seeds of different policies side by side
            ax.plot(x, L.mean(0), marker="o", color=f"C{i}", label=f"{name} (mean of {L.shape[0]} seeds)")
            ax.scatter(np.repeat(x[None] + offset, L.shape[0], 0), L, color=f"C{i}", s=8, alpha=0.5)
        ax.axhline(500, color="k", ls=":", lw=1, label="time limit (500 steps)")
        ax.set_ylim(0, 520)
        ax.set_xlabel("jolt size j (start + U(-j, j) on every component)")
        ax.set_ylabel(f"mean episode length ({episodes[where]} episodes)")
        ax.set_title(titles[where])
        ax.grid(alpha=0.3)
    axes[1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return plotting.save(fig, path)


def plot_maxent(corr_rounds: Sequence[int], correlations: np.ndarray, full_mean: np.ndarray, top_mean: np.ndarray,
                top_rows: int, agree_seen: float, agree_blind: float, path: str | Path) -> Path:
    """MaxEnt's correlation with the true reward over rounds, and the mean rewards with and without the blind spot."""
    from offline_rl import plotting

    fig, axes = plotting.new_figure(ncols=3, width=4.4, height=3.8)
    c = np.asarray(correlations, dtype=np.float64)
    for k, row in enumerate(c):
        axes[0].plot(corr_rounds, row, color="C0", alpha=0.4, lw=1, marker=".",
                     label=f"MaxEnt IRL, whole grid ({len(c)} seeds)" if k == 0 else None)
    axes[0].plot(corr_rounds, c.mean(0), color="C0", lw=2, label="mean over seeds")
    axes[0].set_ylim(-1.05, 1.05)
    axes[0].set_xlabel("round")
    axes[0].set_ylabel("Pearson(recovered, true reward)")
    axes[0].set_title("recovered reward vs the true one")
    axes[0].legend(fontsize=7, loc="lower right")
    axes[0].grid(alpha=0.3)
    plotting.heatmap(axes[1], np.asarray(full_mean).reshape(5, 5), title="whole grid observed: mean reward")
    plotting.heatmap(axes[2], np.asarray(top_mean).reshape(5, 5), title=f"top {top_rows} rows observed: mean reward")
    axes[2].axhline(top_rows - 0.5, color="red", lw=2)
    for ax in axes[1:]:
        ax.set_ylabel("grid row")
    axes[1].set_xlabel("grid column")
    axes[2].set_xlabel(f"below the red line: never seen. Seeds agree above\n(r = {agree_seen:.2f}), "
                       f"not below (r = {agree_blind:.2f})", fontsize=8)
    return plotting.save(fig, path)
