"""The three experiments of lesson 0 (the recap of inverse RL and behavioral cloning), as functions.

`lessons/00_recap_irl_bc.py` and the three scripts `solutions/recap_*.py` call these, so each experiment
is written once. Every function returns plain numbers plus `claims`: {name: (holds, detail)}, each
claim measured over the seeds it was given.

1. `tiny_irl`      - projection IRL recovers an expert-equivalent (but different) reward on the 5x5 grid.
2. `bc_cliff`      - a CartPole behavioral clone is fine from normal starts and falls off a cliff when the
                     starts are jolted off the expert's distribution.
3. `maxent_grid`   - MaxEnt IRL's correlation with the true reward climbs; trained on the top of the grid
                     only, the reward of the never-seen cells is left to the network's inductive bias.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl.algos.bc import BCConfig, BehavioralCloning
from offline_rl.algos.irl import (
    LinearIRL,
    LinearIRLConfig,
    MaxEntIRL,
    MaxEntIRLConfig,
    soft_value_iteration,
    state_visitation,
)
from offline_rl.algos.reinforce import ReinforceResult, cached_expert
from offline_rl.collect import collect
from offline_rl.data import EpochSampler, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.gridworld import GridWorld
from offline_rl.training import train

DEFAULT_CACHE = Path("results") / "cache"  # trained CartPole experts (a cache only: a fresh run trains them)


def _claim(holds: bool, detail: str) -> tuple[bool, str]:
    return bool(holds), detail


def print_claims(claims: dict[str, tuple[bool, str]]) -> int:
    """Print each claim as the lesson does; return how many do not hold."""
    for name, (holds, detail) in claims.items():
        print(f"  [{'holds' if holds else 'DOES NOT HOLD'}] {name}: {detail}")
    return sum(not h for h, _ in claims.values())


def solution_args(description: str, argv: Sequence[str] | None = None):
    """Options shared by the three `solutions/recap_*.py` scripts (one torch thread, seeded)."""
    import argparse

    from offline_rl.utils import configure_threads

    p = argparse.ArgumentParser(description=description)
    p.add_argument("--quick", action="store_true", help="the lesson's --quick budget")
    p.add_argument("--seeds", type=int, nargs="+", default=None, help="seeds to measure the claims over")
    p.add_argument("--out", default=str(Path("results") / "recap"), help="where the figure goes")
    a, _ = p.parse_known_args(argv)
    a.out = Path(a.out)
    a.out.mkdir(parents=True, exist_ok=True)
    configure_threads()
    return a


def _ranks(x: np.ndarray) -> np.ndarray:
    """Ranks with ties averaged (for Spearman's correlation without scipy)."""
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, kind="mergesort")
    ranks = np.empty(len(x))
    ranks[order] = np.arange(len(x))
    for v in np.unique(x):  # average the ranks of tied values
        tie = x == v
        ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.corrcoef(_ranks(a), _ranks(b))[0, 1])


def pearson(a: np.ndarray, b: np.ndarray) -> float:
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.std() == 0 or b.std() == 0:
        return 0.0
    return float(np.corrcoef(a, b)[0, 1])


def optimal_action_sets(q: np.ndarray, tol: float = 1e-6) -> np.ndarray:
    """(S, A) booleans: action a is optimal in s when Q(s, a) >= max_a' Q(s, a') - tol * max|Q(s, .)|."""
    scale = np.maximum(np.abs(q).max(1, keepdims=True), 1e-12)
    return q >= q.max(1, keepdims=True) - tol * scale


# ====================================================================== 1. tiny IRL on the 5x5 grid
def tiny_irl_single(seed: int = 0, n_iterations: int = 30, gamma: float = 0.9,
                    starts: Sequence[int] = (0, 2, 10, 20), length: int = 12, tol: float = 1e-6) -> dict[str, Any]:
    """Projection IRL with one-hot 'cell you land in' features; the seed picks the initial policy."""
    grid = GridWorld(size=5)
    expert = grid.value_iteration(gamma)  # true reward: +1 for landing in (4, 4)
    expert_trajs = [grid.rollout(expert.policy, s, length) for s in starts]
    eye = np.eye(grid.n_states)

    def feature_fn(s: int, a: int) -> np.ndarray:
        return eye[grid.next_state[s, a]]  # phi(s, a) = one-hot of s'

    def solver(w: np.ndarray):
        # The RL solver: value iteration for R(s, a) = w[s'], then the greedy policy's trajectories.
        pol = grid.value_iteration(gamma, reward=w).policy
        return pol, [grid.rollout(pol, s, length) for s in starts]

    irl = LinearIRL(LinearIRLConfig(gamma=gamma, n_iterations=n_iterations, seed=seed))
    w = irl.learn_reward(expert_trajs, feature_fn, solver, n_iterations)
    recovered = grid.value_iteration(gamma, reward=w)
    # Expert-equivalent: in every non-goal state the recovered reward's greedy action is one of the
    # actions optimal under the TRUE reward (ties within tol are all optimal).
    optimal = optimal_action_sets(expert.q, tol)
    non_goal = np.arange(grid.n_states) != grid.goal
    ok = optimal[np.arange(grid.n_states), recovered.policy]
    w_scaled = w / np.abs(w).max()
    closeness = -grid.manhattan_to_goal()
    return {"seed": seed, "w": w, "true_reward": grid.reward.copy(), "policy": recovered.policy,
            "expert_policy": expert.policy, "states_matching": int(ok[non_goal].sum()),
            "non_goal_states": int(non_goal.sum()), "iterations_run": len(irl.history.margins),
            "best_iteration": irl.best_iteration, "margins": irl.history.margins, "gaps": irl.history.gaps,
            "max_abs_diff_scaled": float(np.abs(w_scaled - grid.reward).max()),
            "nonzero_non_goal_cells": int((np.abs(w_scaled[non_goal]) > 0.05).sum()),
            "pearson_true": pearson(w, grid.reward), "spearman_closeness": spearman(w, closeness),
            "goal_is_argmax": bool(np.argmax(w) == grid.goal and np.sum(w == w.max()) == 1)}


def tiny_irl(seeds: Sequence[int] = (0, 1, 2), n_iterations: int = 30, tol: float = 1e-6) -> dict[str, Any]:
    """Experiment 1 over several initial policies (seeds), with its claims."""
    runs = [tiny_irl_single(s, n_iterations=n_iterations, tol=tol) for s in seeds]
    match = [r["states_matching"] for r in runs]
    n = runs[0]["non_goal_states"]
    diffs = [r["max_abs_diff_scaled"] for r in runs]
    sp = [r["spearman_closeness"] for r in runs]
    claims = {
        "irl_policy_matches_expert": _claim(
            all(m == n for m in match),
            f"greedy action of the recovered reward is among the true-reward optimal actions (ties within "
            f"relative tol {tol}) in {match} of {n} non-goal states, seeds {list(seeds)}"),
        "irl_reward_differs_from_true": _claim(
            all(d > 0.1 for d in diffs),
            f"recovered reward (scaled to max |w| = 1) differs from the true one by up to "
            f"{[round(d, 2) for d in diffs]} in some cell (> 0.1 required); Pearson with the true reward "
            f"{[round(r['pearson_true'], 2) for r in runs]}: reward ambiguity"),
        "irl_reward_rises_towards_goal": _claim(
            all(r["goal_is_argmax"] for r in runs) and all(s > 0 for s in sp),
            f"the goal cell holds the largest recovered reward in {sum(r['goal_is_argmax'] for r in runs)}/"
            f"{len(runs)} seeds, and Spearman(recovered reward, -distance to goal) = {[round(s, 2) for s in sp]} "
            f"(> 0 required)"),
    }
    return {"runs": runs, "seeds": list(seeds), "claims": claims}


def plot_tiny_irl(result: dict[str, Any], path: str | Path) -> Path:
    from offline_rl import plotting
    from offline_rl.gridworld import ACTION_NAMES

    run = result["runs"][0]
    fig, axes = plotting.new_figure(ncols=2, width=4.6, height=4.0)
    plotting.heatmap(axes[0], run["true_reward"].reshape(5, 5), title="true reward (+1 landing in (4,4))")
    plotting.heatmap(axes[1], run["w"].reshape(5, 5),
                     title=f"recovered w (seed {run['seed']}), greedy policy arrows")
    arrows = {0: (0, -0.3), 1: (0, 0.3), 2: (-0.3, 0), 3: (0.3, 0)}
    for s, a in enumerate(run["policy"]):
        r, c = divmod(s, 5)
        dx, dy = arrows[int(a)]
        axes[1].annotate("", xy=(c + dx, r + dy + 0.25), xytext=(c, r + 0.25),
                         arrowprops={"arrowstyle": "->", "color": "red", "lw": 1})
    axes[1].set_xlabel("arrows: " + "/".join(ACTION_NAMES) + " of the recovered reward's greedy policy")
    return plotting.save(fig, path)


# ====================================================================== 2. the compounding-error cliff
class JoltedStart(gym.Wrapper):
    """CartPole whose start state is jolted: state = reset state + U(-jolt, jolt) on every component.

    The noise comes from the env's own seeded RNG, so `evaluate(..., seed=...)` repeats exactly.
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


def jolted_env_fn(jolt: float, env_id: str = "CartPole-v1"):
    return lambda: JoltedStart(gym.make(env_id), jolt)


def cartpole_expert(seed: int = 0, cache_dir: str | Path | None = DEFAULT_CACHE,
                    retrain: bool = False) -> tuple[ReinforceResult, bool]:
    """The REINFORCE CartPole expert for `seed` (cached in `cache_dir`; None: always train)."""
    if cache_dir is None:
        from offline_rl.algos.reinforce import train_expert

        return train_expert(seed=seed), True
    return cached_expert(Path(cache_dir) / f"cartpole_expert_seed{seed}.pt", seed=seed, retrain=retrain)


def expert_dataset(expert: ReinforceResult, episodes: int = 50, seed: int = 0) -> OfflineDataset:
    """`episodes` greedy expert episodes of CartPole-v1, as an OfflineDataset."""
    actor = expert.actor.cpu().eval()

    def act(obs: np.ndarray, _rng) -> int:
        with torch.inference_mode():
            return int(actor(torch.as_tensor(obs, dtype=torch.float32)[None]).argmax(-1))

    col = collect("CartPole-v1", episodes=episodes, policy="heuristic", act_fn=act, seed=seed)
    env = gym.make("CartPole-v1")
    ds = OfflineDataset.from_episodes(col.episodes, env.observation_space, env.action_space,
                                      metadata={"env_id": "CartPole-v1", "max_episode_steps": 500})
    env.close()
    return ds


def clone(dataset: OfflineDataset, steps: int = 2000, seed: int = 0, hidden: tuple[int, ...] = (64, 64),
          lr: float = 1e-3, batch_size: int = 256,
          device: str | torch.device = "cpu") -> tuple[BehavioralCloning, dict]:
    """Behavioral cloning (cross-entropy) with the shared training loop."""
    torch.manual_seed(seed)
    dataset = dataset.to(device)
    agent = BehavioralCloning(BCConfig(obs_dim=dataset.obs_dim, discrete=True, n_actions=dataset.n_actions,
                                       hidden=hidden, lr=lr, batch_size=batch_size), device=device)
    res = train(agent, EpochSampler(dataset, batch_size, seed=seed), steps, seed=seed, log_every=max(steps // 10, 1),
                progress=False)
    return agent, res


def mean_length(policy, jolt: float, episodes: int, seed: int) -> float:
    res = evaluate(policy, jolted_env_fn(jolt), episodes=episodes, num_envs=min(10, episodes), seed=seed)
    return float(res.lengths.mean())


def bc_cliff(seeds: Sequence[int] = (0, 1, 2), data_episodes: int = 50, eval_episodes: int = 50,
             jolt: float = 0.15, sweep: Sequence[float] = (0.0, 0.05, 0.1, 0.15, 0.2, 0.25, 0.3),
             bc_steps: int = 2000, cache_dir: str | Path | None = DEFAULT_CACHE, verbose: bool = False,
             device: str | torch.device = "cpu") -> dict:
    """Experiment 2: clone a CartPole expert, then evaluate it from normal and from jolted starts.

    The expert is trained on the CPU (whole episodes, one small batch per step); `device` is the clone's.
    """
    out: dict[str, Any] = {"seeds": list(seeds), "jolt": jolt, "sweep": list(sweep), "data_episodes": data_episodes,
                           "eval_episodes": eval_episodes, "bc_steps": bc_steps, "per_seed": []}
    for seed in seeds:
        expert, trained_now = cartpole_expert(seed, cache_dir)
        exp_pol = expert.policy()
        expert_check = evaluate(exp_pol, "CartPole-v1", episodes=20, num_envs=10, seed=5_000_000 + seed)
        ds = expert_dataset(expert, data_episodes, seed=seed)
        agent, res = clone(ds, bc_steps, seed=seed, device=device)
        ev_seed = 7_000_000 + 1000 * seed  # the same episodes (and jolts) for the clone and the expert
        jolts = sorted({0.0, float(jolt), *map(float, sweep)})
        clone_len = {j: mean_length(agent.policy(), j, eval_episodes, ev_seed) for j in jolts}
        expert_len = {j: mean_length(exp_pol, j, eval_episodes, ev_seed) for j in jolts}
        row = {"seed": seed, "expert_trained_now": trained_now, "expert_train_seconds": expert.seconds,
               "expert_iterations": expert.iterations, "expert_return_20ep": expert_check.mean,
               "data_transitions": len(ds), "data_pole_angle_std": float(ds.observations[:, 2].std()),
               "data_pole_angle_absmax": float(ds.observations[:, 2].abs().max()),
               "bc_train_accuracy": agent.accuracy(ds.observations, ds.actions),
               "bc_final_loss": res["log"]["metrics"]["loss_bc"][-1],
               "clone_normal": clone_len[0.0], "clone_jolted": clone_len[float(jolt)],
               "expert_jolted": expert_len[float(jolt)],
               "sweep_clone": [clone_len[float(j)] for j in sweep],
               "sweep_expert": [expert_len[float(j)] for j in sweep]}
        if verbose:
            print(f"  seed {seed}: expert {row['expert_return_20ep']:.1f} ({'trained' if trained_now else 'cached'}"
                  f", {expert.seconds:.1f}s); clone normal {row['clone_normal']:.1f}, jolted {row['clone_jolted']:.1f}"
                  f"; expert jolted {row['expert_jolted']:.1f}")
        out["per_seed"].append(row)
    ps = out["per_seed"]
    normal = np.array([r["clone_normal"] for r in ps])
    jolted = np.array([r["clone_jolted"] for r in ps])
    expert_ret = np.array([r["expert_return_20ep"] for r in ps])
    sweep_clone = np.array([r["sweep_clone"] for r in ps])
    sweep_expert = np.array([r["sweep_expert"] for r in ps])
    out.update(sweep_clone_mean=sweep_clone.mean(0), sweep_expert_mean=sweep_expert.mean(0))
    out.update(data_pole_angle_std=float(np.mean([r["data_pole_angle_std"] for r in ps])),
               bc_train_accuracy=[r["bc_train_accuracy"] for r in ps])
    out.update(clone_normal_mean=float(normal.mean()), clone_jolted_mean=float(jolted.mean()),
               expert_jolted_mean=float(np.mean([r["expert_jolted"] for r in ps])),
               expert_return_mean=float(expert_ret.mean()))
    out["claims"] = {
        "expert_reaches_475": _claim(
            bool((expert_ret >= 475).all()),
            f"REINFORCE experts average {np.round(expert_ret, 1).tolist()} over 20 fresh episodes (>= 475 each)"),
        "clone_normal_near_500": _claim(
            normal.mean() >= 475,
            f"clone from {data_episodes} expert episodes lasts {np.round(normal, 1).tolist()} steps from normal "
            f"starts ({eval_episodes} episodes per seed; mean {normal.mean():.1f}, >= 475 required)"),
        "clone_jolted_clearly_shorter": _claim(
            bool((jolted < normal).all()) and jolted.mean() <= 0.8 * normal.mean(),
            f"from starts jolted by U(+-{jolt}) it lasts {np.round(jolted, 1).tolist()} (mean {jolted.mean():.1f}"
            f" = {jolted.mean() / normal.mean():.0%} of normal; shorter in every seed and <= 80% required); "
            f"the expert itself lasts {out['expert_jolted_mean']:.1f} from the same jolted starts"),
        "clone_cliff_at_largest_jolt": _claim(
            bool((sweep_clone[:, -1] <= 0.8 * sweep_clone[:, 0]).all()),
            f"sweeping the jolt over {list(sweep)}, the clone's mean length goes "
            f"{np.round(sweep_clone.mean(0), 1).tolist()} (expert: {np.round(sweep_expert.mean(0), 1).tolist()}); "
            f"at j = {sweep[-1]} it is <= 80% of its j = {sweep[0]} length in every seed: "
            f"{np.round(sweep_clone[:, -1] / sweep_clone[:, 0], 2).tolist()}"),
    }
    return out


def plot_bc_cliff(result: dict[str, Any], path: str | Path) -> Path:
    from offline_rl import plotting

    fig, axes = plotting.new_figure(ncols=2, width=4.8, height=3.6)
    ps = result["per_seed"]
    plotting.bars(axes[0], {"clone\nnormal": [r["clone_normal"] for r in ps],
                            f"clone\njolt {result['jolt']}": [r["clone_jolted"] for r in ps],
                            f"expert\njolt {result['jolt']}": [r["expert_jolted"] for r in ps]},
                  ylabel="mean episode length", title=f"CartPole, {result['eval_episodes']} episodes per seed",
                  hlines={"500 (time limit)": 500})
    sweep = result["sweep"]
    plotting.sweep(axes[1], sweep, np.array([r["sweep_clone"] for r in ps]), "jolt size j (start + U(-j, j))",
                   "mean episode length", title="the cliff: length against jolt size", label="BC clone")
    plotting.sweep(axes[1], sweep, np.array([r["sweep_expert"] for r in ps]), "jolt size j (start + U(-j, j))",
                   "mean episode length", title="the cliff: length against jolt size", label="expert")
    axes[1].legend(fontsize=8)
    return plotting.save(fig, path)


# ====================================================================== 3. MaxEnt IRL and its blind spot
TOP_ROWS = 2  # "the top half": the data records only the top two rows (cells 0-9)


def tie_uniform_expert(grid: GridWorld, gamma: float = 0.9, tol: float = 1e-6) -> np.ndarray:
    """pi_E(a | s): uniform over the actions optimal for the true reward (ties within tol)."""
    opt = optimal_action_sets(grid.value_iteration(gamma).q, tol).astype(np.float64)
    return opt / opt.sum(1, keepdims=True)


def maxent_grid(seed: int = 0, rounds: int = 40, report_every: int = 8, observed: np.ndarray | None = None,
                gamma: float = 0.9, horizon: int = 12, lr: float = 0.005,
                hidden: tuple[int, ...] = (64, 64)) -> dict:
    """MaxEnt IRL on the grid with one-hot state features; `observed` masks the cells the data records.

    Expert visitation: the expected visits (cell landed in, `horizon` steps) of the expert that picks
    uniformly among optimal actions, from every non-goal start. Policy visitation: the same for the
    soft-optimal policy of the current reward. Both are restricted to `observed` cells.
    """
    grid = GridWorld(size=5)
    S = grid.n_states
    observed = np.ones(S, dtype=bool) if observed is None else np.asarray(observed, dtype=bool)
    start = np.zeros(S)
    start[np.arange(S) != grid.goal] = 1.0 / (S - 1)
    d_expert = state_visitation(grid.next_state, tie_uniform_expert(grid, gamma), start, horizon) * observed
    feats = torch.eye(S)
    irl = MaxEntIRL(MaxEntIRLConfig(feature_dim=S, hidden=hidden, lr=lr, seed=seed))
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
        irl.update(feats, feats, torch.as_tensor(d_expert, dtype=torch.float32),
                   torch.as_tensor(d_policy, dtype=torch.float32))
    return {"seed": seed, "reward": r, "corr_rounds": corr_rounds, "correlations": corrs, "observed": observed,
            "true_reward": grid.reward.copy(), "expert_visits": d_expert}


def maxent_blind_spot(seeds: Sequence[int] = (0, 1, 2, 3, 4), rounds: int = 40, report_every: int = 8,
                      verbose: bool = False) -> dict[str, Any]:
    """Experiment 3: MaxEnt on the whole grid, then on the top rows only; claims over `seeds`."""
    S = 25
    top = np.arange(S) < TOP_ROWS * 5
    full_runs = [maxent_grid(s, rounds, report_every) for s in seeds]
    top_runs = [maxent_grid(s, rounds, report_every, observed=top) for s in seeds]
    if verbose:
        for r in full_runs:
            print(f"  seed {r['seed']}: correlation with the true reward at rounds {r['corr_rounds']}: "
                  f"{[round(c, 3) for c in r['correlations']]}")
    corr = np.array([r["correlations"] for r in full_runs])  # (seeds, reports)
    # "Climbs": round 0 < first report < last report in every seed (monotone at every report is noted too).
    climbs = bool(((corr[:, 1] > corr[:, 0]) & (corr[:, -1] > corr[:, 1])).all())
    monotone = bool((np.diff(corr, axis=1) > 0).all())
    # The blind spot. Rewards are defined up to a constant, so each seed's reward is shifted by its mean
    # over the observed cells. (a) The spread across seeds, cell by cell, of observed vs never-seen cells.
    # (b) Whether the seeds agree on the *pattern* of the reward: mean pairwise Pearson across seeds of the
    # observed cells' rewards, and of the never-seen cells' rewards.
    blind = ~top
    R_top = np.array([r["reward"] for r in top_runs])
    R_top = R_top - R_top[:, top].mean(1, keepdims=True)
    spread = R_top.std(0)
    spread_seen, spread_blind = float(spread[top].mean()), float(spread[blind].mean())
    agree_seen, agree_blind = _mean_pairwise_corr(R_top[:, top]), _mean_pairwise_corr(R_top[:, blind])
    R_full = np.array([r["reward"] for r in full_runs])
    goal = 24
    true_blind = np.eye(S)[goal][blind]
    corr_blind_top = [pearson(r[blind], true_blind) for r in R_top]
    corr_blind_full = [pearson(r[blind], true_blind) for r in R_full]
    goal_top_full = [bool(np.argmax(r) == goal) for r in R_full]
    goal_idx = int(np.flatnonzero(blind).tolist().index(goal))
    goal_top_top = [bool(np.argmax(r[blind]) == goal_idx) for r in R_top]
    out = {"seeds": list(seeds), "rounds": rounds, "corr_rounds": full_runs[0]["corr_rounds"],
           "correlations": corr, "correlation_monotone": monotone, "full_rewards": R_full,
           "top_rewards_shifted": R_top, "observed": top,
           "spread_seen": spread_seen, "spread_blind": spread_blind, "spread_ratio": spread_blind / spread_seen,
           "seed_agreement_seen": agree_seen, "seed_agreement_blind": agree_blind,
           "blind_offset_mean": float(R_top[:, blind].mean()),
           "corr_blind_cells_top_only": corr_blind_top, "corr_blind_cells_full": corr_blind_full}
    out["claims"] = {
        "maxent_correlation_climbs": _claim(
            climbs, f"Pearson(recovered, true reward) at rounds {out['corr_rounds']}, mean over {len(seeds)} seeds: "
                    f"{np.round(corr.mean(0), 3).tolist()}; round 0 < round {out['corr_rounds'][1]} < round "
                    f"{rounds} in every seed: {climbs} (rising at every report in every seed: {monotone})"),
        "maxent_full_data_finds_goal": _claim(
            all(goal_top_full) and min(corr_blind_full) > 0.5,
            f"with the whole grid observed, the goal holds the largest reward in {sum(goal_top_full)}/{len(seeds)}"
            f" seeds; within rows {TOP_ROWS}-4 Pearson with the true reward is "
            f"{[round(c, 2) for c in corr_blind_full]} (> 0.5 required)"),
        "maxent_blind_spot_loses_goal": _claim(
            float(np.mean(corr_blind_top)) < 0.5,
            f"observing the top {TOP_ROWS} rows only, the never-seen rows {TOP_ROWS}-4 (goal included) get a "
            f"reward whose Pearson with the true one there is {[round(c, 2) for c in corr_blind_top]} (mean "
            f"{np.mean(corr_blind_top):.2f}, < 0.5 required; chance level is 0, the whole-grid run gets "
            f"{np.mean(corr_blind_full):.2f}); the goal is the best never-seen cell in {sum(goal_top_top)}/"
            f"{len(seeds)} seeds (chance: 1 in {int(blind.sum())})"),
        "maxent_blind_spot_unconstrained": _claim(
            agree_seen > 0.5 and agree_blind < 0.5,
            f"across {len(seeds)} seeds the recovered rewards agree on the observed cells (mean pairwise Pearson "
            f"{agree_seen:.2f}, > 0.5 required) but not on the never-seen cells ({agree_blind:.2f}, < 0.5 "
            f"required); cell-by-cell spread across seeds: observed {spread_seen:.3f}, never seen "
            f"{spread_blind:.3f} (ratio {spread_blind / spread_seen:.2f}, not claimed: the never-seen level is "
            f"pushed up by the data, only its pattern is free)"),
    }
    return out


def _mean_pairwise_corr(rows: np.ndarray) -> float:
    """Mean Pearson correlation over all pairs of rows (seeds)."""
    n = rows.shape[0]
    return float(np.mean([pearson(rows[i], rows[j]) for i in range(n) for j in range(i + 1, n)]))


def plot_maxent(result: dict[str, Any], path: str | Path) -> Path:
    from offline_rl import plotting

    fig, axes = plotting.new_figure(ncols=3, width=4.4, height=3.8)
    plotting.curves_with_spread(axes[0], result["corr_rounds"], {"MaxEnt IRL, whole grid": result["correlations"]},
                                xlabel="round", ylabel="Pearson(recovered, true reward)",
                                title="recovered reward vs the true one")
    plotting.heatmap(axes[1], result["full_rewards"].mean(0).reshape(5, 5), title="whole grid: mean reward")
    top_mean = result["top_rewards_shifted"].mean(0).reshape(5, 5)
    plotting.heatmap(axes[2], top_mean, title=f"top {TOP_ROWS} rows observed: mean reward")
    axes[2].axhline(TOP_ROWS - 0.5, color="red", lw=2)
    axes[2].set_xlabel(f"below the red line: never seen. Seeds agree above (r = {result['seed_agreement_seen']:.2f}),"
                       f" not below (r = {result['seed_agreement_blind']:.2f})", fontsize=8)
    return plotting.save(fig, path)
