"""Lesson 0's claims (tiny IRL, the BC cliff, MaxEnt IRL): each statement, its statistic, the numbers behind it.

The lesson's harness cells call these with what the lesson measured, so its page shows one call per section
and the claims' wording lives here, beside the statistic that decides each one. The `report_*` functions
record claims and numbers on the lesson's `LessonReport` (names as in `summary.json`); the others turn what
an experiment returned into the records the claims read (`tiny_irl_run`, `cliff_lengths`, `maxent_blind_spot`,
...) and print the lesson's per-seed lines and small tables; `plot_tiny_irl` and `plot_maxent` hand those
records to `recap`'s figures.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from offline_rl.algos.irl import LinearIRL
from offline_rl.course import LessonReport, claims, recap
from offline_rl.gridworld import GridWorld

# the three MaxEnt runs whose rewards are compared on the never-seen cells (keys of `corr_blind_cells`)
FULL, FRESH, CONTINUED = "whole grid", "top rows, fresh network", "top rows, the newsletter's continued network"

# Tiny IRL's thresholds. A recovered reward "differs from the true one" when some cell is off by more than
# DIFFERENCE_EFFECT of the largest reward (both scaled to max |w| = 1): a tenth of the scale, well above round-off.
# It "rises towards the goal" when its rank correlation with minus the distance to the goal passes what 25 cells
# give by chance at the one-sided 5% level, z_0.95 / sqrt(n - 1) (Spearman's rho under no association is about
# normal with variance 1 / (n - 1)): 1.645 / sqrt(24) = 0.34 on the 5x5 grid.
DIFFERENCE_EFFECT = 0.1
Z_ONE_SIDED_5_PERCENT = 1.645


def rise_effect(n_cells: int) -> float:
    """The Spearman correlation `n_cells` cells pass by chance with probability 5% (one-sided, normal approximation
    of rho's null distribution, variance 1 / (n - 1))."""
    if n_cells < 3:
        raise ValueError(f"a rank correlation over {n_cells} cells says nothing: give at least 3")
    return Z_ONE_SIDED_5_PERCENT / float(np.sqrt(n_cells - 1))


# MaxEnt's correlation with the true reward "climbs" from one report to the next when it rises by CLIMB_EFFECT in
# Pearson (a twentieth of the way from 0 to a perfect match), paired by seed; a reward "finds" the true one where
# their Pearson passes MATCH_LEVEL (a strong correlation by Cohen's convention); the newsletter's continued network
# "hides" the blind spot when it beats a fresh network's Pearson on the never-seen cells by HIDE_EFFECT.
CLIMB_EFFECT = 0.05
MATCH_LEVEL = 0.5
HIDE_EFFECT = 0.3

# The BC cliff's effects, in units of a policy's relative drop 1 - L(j)/L(0) (the share of its normal episode length
# a jolt costs it). A clone "degrades more than the expert" when a jolt costs it DROP_EFFECT more of its length
# than it costs the expert from the same starts: a tenth of the episode, 50 of CartPole's 500 steps, the smallest
# excess that would start to look like the newsletter's cliff. A consistent excess of a few hundredths is a real
# but small effect, not a cliff, so the threshold is on the size, not only the sign. It must show at DEGRADE_JOLTS
# jolts of the sweep or more: a range off the manifold, not one lucky jolt.
DROP_EFFECT = 0.1
DEGRADE_JOLTS = 2
# The newsletter's first-observation jolt "barely perturbs" when it costs a policy under a quarter of what the same
# noise on the state costs it.
OBSERVATION_SHARE = 0.25


# ====================================================================== section 1: tiny IRL
def tiny_irl_run(grid: GridWorld, gamma: float, seed: int, irl: LinearIRL, w: np.ndarray,
                 optimal: np.ndarray) -> dict[str, Any]:
    """One seed of tiny IRL as the record `report_tiny_irl` reads, printed as one line: the greedy policy of
    the recovered reward `w` (value iteration at `gamma`), in how many non-goal states its action is in
    `optimal` (the true reward's optimal action sets), the largest difference from the true reward (both
    scaled to max |w| = 1), Pearson with it, Spearman with minus the distance to the goal, and whether the
    goal is the unique argmax. `irl`: the fitted `LinearIRL` (its projection steps and best iteration)."""
    non_goal = np.arange(grid.n_states) != grid.goal
    greedy = grid.value_iteration(gamma, reward=w).policy
    run = {"seed": seed, "w": w, "policy": greedy, "iterations_run": len(irl.history.margins),
           "best_iteration": irl.best_iteration, "states_matching": recap.states_matching(optimal, greedy, non_goal),
           "max_scaled_difference": recap.max_scaled_difference(w, grid.reward),
           "pearson_true": recap.pearson(w, grid.reward),
           "spearman_closeness": recap.spearman(w, -grid.manhattan_to_goal()),
           "goal_is_argmax": recap.unique_argmax_is(w, grid.goal)}
    print(f"seed {seed}: {run['iterations_run']} projection steps, best at {irl.best_iteration}; greedy "
          f"action optimal in {run['states_matching']} of {int(non_goal.sum())} non-goal states")
    return run


def report_tiny_irl(report: LessonReport, irl_runs: Sequence[dict[str, Any]], seeds: Sequence[int],
                    n_states: int) -> None:
    """Tiny IRL's three claims, each required in every seed: the recovered reward's greedy policy is an expert
    policy in all `n_states` non-goal states; the reward differs from the true one (some cell more than
    DIFFERENCE_EFFECT off, scaled to max |w| = 1); and it rises towards the goal (unique maximum there, Spearman
    with minus the distance to the goal above `rise_effect`, chance's one-sided 5% level). `irl_runs`: one dict
    per seed, as lesson 0 builds them."""
    every = len(seeds)
    report.claim("irl_policy_matches_expert",
                 claims.in_at_least([r["states_matching"] == n_states for r in irl_runs], every),
                 f"in every seed, the recovered reward's greedy action is among the true-reward optimal actions in "
                 f"all {n_states} non-goal states: {[r['states_matching'] for r in irl_runs]} (seeds {list(seeds)})")
    largest = [r["max_scaled_difference"] for r in irl_runs]
    report.claim("irl_reward_differs_from_true", claims.in_at_least(claims.exceeds(largest, DIFFERENCE_EFFECT), every),
                 f"in every seed some cell of the recovered reward (scaled to max |w| = 1) is more than "
                 f"{DIFFERENCE_EFFECT:g} from the true one: largest differences {np.round(largest, 2).tolist()}; "
                 f"Pearson with the true reward {[round(r['pearson_true'], 2) for r in irl_runs]}: reward ambiguity")
    rise = rise_effect(n_states + 1)  # over every cell, the goal's included
    rises = [r["goal_is_argmax"] and r["spearman_closeness"] > rise for r in irl_runs]
    report.claim("irl_reward_rises_towards_goal", claims.in_at_least(rises, every),
                 f"in every seed the goal holds the unique largest recovered reward "
                 f"({sum(r['goal_is_argmax'] for r in irl_runs)} of {every}) and Spearman(w, -distance to goal) "
                 f"> {rise:.2f}, what {n_states + 1} cells pass by chance one time in 20: "
                 f"{[round(r['spearman_closeness'], 2) for r in irl_runs]} ({claims.k_of_n(rises)} pass both)")
    report.add("tiny_irl", {k: [r[k] for r in irl_runs] for k in ("seed", "iterations_run", "best_iteration",
                                                                     "states_matching", "max_scaled_difference",
                                                                     "pearson_true", "spearman_closeness")})
    report.add("tiny_irl_recovered_reward_first_seed", irl_runs[0]["w"].tolist())


def plot_tiny_irl(run: dict[str, Any], grid: GridWorld, path: str | Path) -> Path:
    """`recap.plot_tiny_irl` of one seed's record (`tiny_irl_run`): the true reward beside the recovered one,
    with its greedy policy as arrows."""
    return recap.plot_tiny_irl(run["w"], grid.reward, run["policy"], run["seed"], path)


def report_shifted_reward(report: LessonReport, w: np.ndarray, feature_fn: Callable[[int, int], np.ndarray],
                          size: int) -> None:
    """Print the recovered reward per cell `w` and the newsletter's `shifted = reward_fn(s, 0)`, which is
    `w @ feature_fn(s, 0)`, on the `size` x `size` grid, both scaled by max |w|, and record
    `reward_fn_s0_is_cell_above`: whether every row of `shifted` is the row of `w` above it (row 0 its own)."""
    shifted = np.array([w @ feature_fn(s, 0) for s in range(size * size)])  # the newsletter's reward_fn(s, 0)
    print("w per cell (scaled to max |w| = 1):\n", (w / np.abs(w).max()).reshape(size, size).round(2))
    print("the newsletter's reward_fn(s, 0), same scale:\n", (shifted / np.abs(w).max()).reshape(size, size).round(2))
    report.add("reward_fn_s0_is_cell_above",
               bool(np.allclose(shifted[size:], w[:-size]) and np.allclose(shifted[:size], w[:size])))


# ====================================================================== section 2: the BC cliff
def cliff_lengths(cliff: Sequence[dict[str, Any]], jolts: Sequence[float]) -> dict[str, dict[str, np.ndarray]]:
    """Stack the seeds' results of `recap.bc_cliff_seed` into `lengths[where][policy]`, a (seeds, jolts) array
    of mean episode lengths (where = "state" or "observation"; policies in the order the seeds ran them,
    "expert" first). Prints each seed's expert and clones, then the mean length per jolt of the state jolt."""
    policies = cliff[0]["policies"]  # "expert", "clone 1 ep", "clone 5 ep", "clone 25 ep"
    lengths = {where: {p: np.array([c["lengths"][where][p] for c in cliff]) for p in policies}
               for where in ("state", "observation")}
    for r in cliff:
        print(f"seed {r['seed']}: expert {r['expert_return_20ep']:.1f} on 20 fresh episodes "
              f"({'trained now' if r['expert_trained_now'] else 'cached'}); clones reproduce "
              f"{[round(c['train_accuracy'], 3) for c in r['clones'].values()]} of their data's actions")
    print(f"\nmean episode length over {len(cliff)} seeds, the state jolted by j in {list(jolts)}:")
    for p in policies:
        print(f"  {p:12s} {np.round(lengths['state'][p].mean(0), 1).tolist()}")
    return lengths


def report_bc_cliff(report: LessonReport, cliff: Sequence[dict[str, Any]], lengths: dict[str, dict[str, np.ndarray]],
                    jolts: Sequence[float], seeds: Sequence[int], need: int,
                    design: dict[str, Any]) -> tuple[dict[str, np.ndarray], dict[str, claims.Verdict]]:
    """The BC cliff's claims: every expert averages >= 475; each clone lasts >= 90% of the expert from normal
    starts (in at least `need` seeds); and each clone degrades more than the expert off the manifold
    (`degrade_verdict`: an excess relative drop above DROP_EFFECT beyond the seed spread, at two jolts or more).

    `lengths[where][policy]`: (seeds, jolts) mean episode lengths, where = "state" or "observation";
    `design`: one seed's keyword arguments of `recap.bc_cliff_seed`, whose settings of the sweep (demonstrations,
    evaluation episodes, BC steps) are recorded with the numbers. Returns (excess drop per clone, (seeds, jolts);
    each clone's degrades verdict)."""
    design = {"demo_episodes": list(design["demo_episodes"]), "eval_episodes": design["eval_episodes"],
              "observation_episodes": design["observation_episodes"], "bc_steps": design["bc_steps"]}
    policies = list(lengths["state"])  # "expert" first, then the clones
    expert_check = [r["expert_return_20ep"] for r in cliff]
    report.claim("expert_reaches_475", claims.in_at_least(claims.exceeds(expert_check, 475 - 1e-9), len(seeds)),
                 f"REINFORCE experts average {np.round(expert_check, 1).tolist()} over 20 fresh episodes (>= 475 in "
                 f"every seed)")
    L_expert = lengths["state"]["expert"]
    excess, degrades = {}, {}
    for p in policies[1:]:
        L_clone = lengths["state"][p]
        name = p.replace(" ", "_")
        on_manifold = claims.exceeds(L_clone[:, 0], 0.9 * L_expert[:, 0] - 1e-9)
        report.claim(f"{name}_on_manifold", claims.in_at_least(on_manifold, need),
                     f"from normal starts the {p} clone lasts {np.round(L_clone[:, 0], 1).tolist()} vs the expert's "
                     f"{np.round(L_expert[:, 0], 1).tolist()}: >= 90% of it in {claims.k_of_n(on_manifold)} "
                     f"(at least {need} required)")
        excess[p] = claims.excess_drop(L_clone, L_expert)  # (seeds, jolts)
        degrades[p], per_jolt = degrade_verdict(L_clone, L_expert)
        held_at = [j for j, v in zip(jolts[1:], per_jolt) if v.outcome == claims.HOLDS]
        report.claim(
            f"{name}_degrades_more_than_expert", degrades[p],
            f"excess relative drop (clone's 1 - L(j)/L(0) minus the expert's, same starts) at jolts "
            f"{list(jolts)}: mean {np.round(excess[p].mean(0), 2).tolist()}, std over seeds "
            f"{np.round(excess[p].std(0), 2).tolist()}; per jolt j > 0 {[v.outcome for v in per_jolt]}: mean - std "
            f"above {DROP_EFFECT:g} (a tenth of the episode) at j = {held_at or 'none'} (holds at {DEGRADE_JOLTS} "
            f"jolts or more; a jolt fails when mean + std is under {DROP_EFFECT:g}, and the claim when fewer than "
            f"{DEGRADE_JOLTS} jolts could still hold)")
    as_lists = {where: {p: v.tolist() for p, v in by_policy.items()} for where, by_policy in lengths.items()}
    report.add("bc_cliff", {"seeds": list(seeds), **design, "jolts": list(jolts), "policies": policies,
                            "lengths_state_jolt": as_lists["state"],
                            "lengths_first_observation_jolt": as_lists["observation"],
                            "excess_drop": {p: v.tolist() for p, v in excess.items()},
                            "expert_return_20ep": expert_check,
                            "effects": {"drop": DROP_EFFECT, "degrade_jolts": DEGRADE_JOLTS,
                                        "observation_share": OBSERVATION_SHARE},
                            "clones": [{str(n): c for n, c in r["clones"].items()} for r in cliff]})
    return excess, degrades


def degrade_verdict(clone_lengths: np.ndarray, expert_lengths: np.ndarray) -> tuple[claims.Verdict,
                                                                                     list[claims.Verdict]]:
    """"The clone degrades more than the expert off the manifold", from mean episode lengths of shape (seeds,
    jolts), jolt 0 first, both from the same starts: at each jolt j > 0 the excess drop (the clone's relative drop
    1 - L(j)/L(0) minus the expert's, paired by seed) against DROP_EFFECT (`claims.bound_verdict`: holds when its
    band mean ± std over seeds is above the effect, fails when below, else not resolved), and the claim holds when
    that holds at DEGRADE_JOLTS jolts or more (`claims.at_least_verdict`). Returns (the verdict, per jolt j > 0)."""
    excess = claims.excess_drop(clone_lengths, expert_lengths)
    per_jolt = [claims.bound_verdict(excess[:, j], DROP_EFFECT, below=False) for j in range(1, excess.shape[1])]
    return claims.at_least_verdict(per_jolt, min(DEGRADE_JOLTS, len(per_jolt))), per_jolt


def observation_jolt_verdict(state_drop: np.ndarray, obs_drop: np.ndarray) -> claims.Verdict:
    """"The first-observation jolt barely perturbs" one policy: per seed, its relative drop with the first observation
    jolted minus OBSERVATION_SHARE of its drop with the state jolted (the same noise) is below 0 across the seeds'
    spread (`claims.bound_verdict`: holds when the whole band mean ± std is below 0, fails when it is above)."""
    return claims.bound_verdict(np.asarray(obs_drop) - OBSERVATION_SHARE * np.asarray(state_drop), 0.0, below=True)


def drops_at_largest_jolt(lengths: dict[str, dict[str, np.ndarray]],
                          jolts: Sequence[float]) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """Each policy's relative drop 1 - L(j)/L(0) per seed at the largest jolt, with the state jolted and with
    the newsletter's first-observation jolt; prints their means over seeds. Returns (state, observation)."""
    state_drop = {p: claims.relative_drop(v)[:, -1] for p, v in lengths["state"].items()}
    obs_drop = {p: claims.relative_drop(v)[:, -1] for p, v in lengths["observation"].items()}
    for p in state_drop:
        print(f"  {p:12s} relative drop at j = {jolts[-1]}: state jolt {state_drop[p].mean():.2f}, "
              f"first-observation jolt {obs_drop[p].mean():.2f}")
    return state_drop, obs_drop


def report_observation_jolt(report: LessonReport, state_drop: dict[str, np.ndarray], obs_drop: dict[str, np.ndarray],
                            jolt: float) -> None:
    """`observation_jolt_barely_perturbs`: at `jolt` (the largest), every policy's relative drop with the first
    observation jolted is under a quarter of its drop with the state jolted (`observation_jolt_verdict`, all
    policies); records both per seed."""
    barely = {p: observation_jolt_verdict(state_drop[p], obs_drop[p]) for p in state_drop}
    report.claim("observation_jolt_barely_perturbs", claims.all_of(list(barely.values())),
                 f"at j = {jolt}, each policy's relative drop with the newsletter's jolt (first observation only) "
                 f"against a quarter of its drop with the state jolted by the same noise (means over seeds): first "
                 f"observation { {p: round(float(obs_drop[p].mean()), 3) for p in state_drop} }, state "
                 f"{ {p: round(float(state_drop[p].mean()), 3) for p in state_drop} }; per policy "
                 f"{ {p: v.outcome for p, v in barely.items()} } (holds for a policy when the first-observation drop "
                 f"minus a quarter of the state drop is below 0 across the seeds' mean ± std, fails when above)")
    report.add("relative_drop_at_largest_jolt", {"jolt": jolt, "state": {p: v.tolist() for p, v in state_drop.items()},
                                                  "first_observation": {p: v.tolist() for p, v in obs_drop.items()}})


def print_cliff_verdicts(excess: dict[str, np.ndarray], degrades: dict[str, claims.Verdict],
                         jolts: Sequence[float]) -> None:
    """One line per clone: its degrades verdict, and its largest mean excess drop and where."""
    for p in excess:
        m = excess[p].mean(0)
        verdict = {claims.HOLDS: f"degrades more than the expert by {DROP_EFFECT:g} of the episode or more, beyond "
                                 "the seed spread, at two jolts or more",
                   claims.FAILS: f"does NOT degrade more than the expert by {DROP_EFFECT:g} of the episode",
                   claims.NOT_RESOLVED: "is NOT shown either way: the seeds spread too wide "
                                        f"(the test could detect only an excess above "
                                        f"{degrades[p].detectable_gap or 0:.2f})"}[degrades[p].outcome]
        print(f"{p:12s} {verdict}; largest mean excess drop {m.max():.2f} at j = {jolts[int(m.argmax())]}")


# ====================================================================== section 3: MaxEnt IRL
def maxent_correlations(full_runs: Sequence[tuple[np.ndarray, list[int], list[float]]],
                        seeds: Sequence[int]) -> tuple[list[int], np.ndarray]:
    """The whole-grid runs' (`recap.maxent_train` results, one per seed) Pearson with the true reward:
    (the rounds reported, a (seeds, reports) array), each seed's printed."""
    corr_rounds = full_runs[0][1]
    corr = np.array([r[2] for r in full_runs])  # (seeds, reports)
    for seed, c in zip(seeds, corr):
        print(f"seed {seed}: Pearson(recovered, true reward) at rounds {corr_rounds}: {np.round(c, 3).tolist()}")
    return corr_rounds, corr


@dataclass
class MaxEntBlindSpot:
    """The MaxEnt rewards (seeds, cells) of the three runs, and what the claims compare about them."""

    full: np.ndarray  # fitted on the whole grid
    top: np.ndarray  # fresh networks fitted on the observed (top-rows) cells, each shifted to mean 0 there
    continued: np.ndarray  # the whole-grid networks trained on, on the observed cells (the newsletter's sabotage)
    observed: np.ndarray  # bool per cell: the cells the top-rows data records
    agree_seen: float  # mean pairwise Pearson across seeds of `top` on the observed cells
    agree_blind: float  # the same on the never-seen cells
    corr_blind: dict[str, list[float]]  # per run (FULL, FRESH, CONTINUED): Pearson with the true reward, never-seen
    goal_best: list[bool]  # per seed: the goal is the unique argmax of `full`

    @property
    def blind_offset_mean(self) -> float:
        """The mean of `top` on the never-seen cells (each seed's reward shifted to mean 0 on the seen ones)."""
        return float(self.top[:, ~self.observed].mean())


def maxent_blind_spot(grid: GridWorld, full_runs: Sequence[tuple], top_runs: Sequence[tuple],
                      continued: Sequence[np.ndarray], observed: np.ndarray) -> MaxEntBlindSpot:
    """Gather the rewards of the whole-grid runs, the top-rows runs (`recap.maxent_train` results) and the
    continued networks' rewards, shift each top-rows reward by its mean over the `observed` cells (rewards are
    defined up to a constant), and measure the seeds' agreement and the correlations on the never-seen cells."""
    blind = ~observed
    R_full = np.array([r[0] for r in full_runs])
    R_top = np.array([r[0] for r in top_runs])
    R_top = R_top - R_top[:, observed].mean(1, keepdims=True)
    R_cont = np.array(continued)
    true_blind = grid.reward[blind]
    corr_blind = {FULL: [recap.pearson(r[blind], true_blind) for r in R_full],
                  FRESH: [recap.pearson(r[blind], true_blind) for r in R_top],
                  CONTINUED: [recap.pearson(r[blind], true_blind) for r in R_cont]}
    return MaxEntBlindSpot(full=R_full, top=R_top, continued=R_cont, observed=observed,
                           agree_seen=recap.mean_pairwise_corr(R_top[:, observed]),
                           agree_blind=recap.mean_pairwise_corr(R_top[:, blind]), corr_blind=corr_blind,
                           goal_best=[recap.unique_argmax_is(r, grid.goal) for r in R_full])


def plot_maxent(corr_rounds: Sequence[int], corr: np.ndarray, spot: MaxEntBlindSpot, top_rows: int,
                path: str | Path) -> Path:
    """`recap.plot_maxent`: the correlation over rounds (`corr`, (seeds, reports)), then the seeds' mean
    rewards of the whole-grid and the top-rows runs, with how well the seeds agree above and below the line."""
    return recap.plot_maxent(corr_rounds, corr, spot.full.mean(0), spot.top.mean(0), top_rows, spot.agree_seen,
                             spot.agree_blind, path)


def climb_verdict(corr: np.ndarray) -> claims.Verdict:
    """"The correlation with the true reward climbs": corr (seeds, reports) rises from round 0 to the first report
    and from there to the last, each step paired by seed (`claims.paired_verdict` with CLIMB_EFFECT), both required
    (`claims.all_of`)."""
    c = np.atleast_2d(np.asarray(corr, dtype=np.float64))
    if c.shape[1] < 3:
        raise ValueError(f"a climb needs round 0, a first report and a last one: got {c.shape[1]} reports")
    return claims.all_of([claims.paired_verdict(c[:, 1], c[:, 0], effect=CLIMB_EFFECT),
                          claims.paired_verdict(c[:, -1], c[:, 1], effect=CLIMB_EFFECT)])


# Why a never-seen cell's reward says nothing (the demonstrations `maxent_blind_spot_unconstrained` and
# `goal_visible_blind_cells_unconstrained`): both visitations are 0 there, so the first layer's weights of that cell's
# one-hot input get no gradient and Adam leaves them at their initial values; its reward is the seed's random
# initialisation read through the trained layers, and independent seeds can only agree there by chance.
BLIND_CELLS_WHY = ("a never-seen cell's one-hot input weights get no gradient (both visitations are 0 there) and keep "
                   "their random initial values, so independent seeds cannot agree there except by chance; the seen "
                   "cells' agreement is the contrast")


def report_maxent(report: LessonReport, corr_rounds: Sequence[int], corr: np.ndarray, seeds: Sequence[int],
                  spot: MaxEntBlindSpot, top_rows: int) -> None:
    """MaxEnt IRL's two claims and two demonstrations: the correlation with the true reward climbs over rounds
    (`climb_verdict`); with the whole grid observed the goal holds the largest reward and the rows below `top_rows`
    correlate > MATCH_LEVEL in every seed. Shown, not claimed (they hold by construction): observing only the top
    rows, a fresh network's reward below them does not find the hidden goal, and the seeds agree on the observed
    cells but not on the never-seen ones.

    `corr`: (seeds, reports) Pearson at `corr_rounds`; `spot`: the three runs' rewards and what is compared
    about them (`maxent_blind_spot`)."""
    n = len(seeds)
    corr_blind = spot.corr_blind
    report.claim("maxent_correlation_climbs", climb_verdict(corr),
                 f"Pearson(recovered, true reward) at rounds {list(corr_rounds)}, mean over {n} seeds: "
                 f"{np.round(corr.mean(0), 3).tolist()}; round 0 -> {corr_rounds[1]} -> {corr_rounds[-1]} per seed "
                 f"{np.round(corr[:, [0, 1, -1]], 3).tolist()} (each step, paired by seed, holds if higher in every "
                 f"seed and fails if its rise's mean + std is under {CLIMB_EFFECT:g})")
    report.claim("maxent_full_data_finds_goal",
                 all(spot.goal_best) and claims.in_at_least(claims.exceeds(corr_blind[FULL], MATCH_LEVEL), n),
                 f"with the whole grid observed the goal holds the largest reward in {sum(spot.goal_best)} of {n} "
                 f"seeds, and within rows {top_rows}-4 Pearson with the true reward is "
                 f"{np.round(corr_blind[FULL], 2).tolist()} (> {MATCH_LEVEL:g} in every seed required)")
    report.demonstration("maxent_blind_spot_loses_goal", np.mean(corr_blind[FRESH]) < MATCH_LEVEL,
                         f"observing the top {top_rows} rows only, a fresh network's reward on the never-seen rows "
                         f"has Pearson {np.round(corr_blind[FRESH], 2).tolist()} with the true one there (the "
                         f"whole-grid run gets {np.mean(corr_blind[FULL]):.2f})",
                         "the mask hides the goal, the only cell below the line whose true reward is not 0, and no "
                         "reward learned from data that never shows it can single it out; the goal_visible claims "
                         "are the fair test")
    report.demonstration("maxent_blind_spot_unconstrained", spot.agree_seen > 0.5 and spot.agree_blind < 0.5,
                         f"across {n} seeds the top-rows rewards agree on the observed cells (mean pairwise Pearson "
                         f"{spot.agree_seen:.2f}) but not on the never-seen cells ({spot.agree_blind:.2f})",
                         BLIND_CELLS_WHY)
    report.add("maxent", {"seeds": list(seeds), "rounds": corr_rounds[-1], "corr_rounds": list(corr_rounds),
                          "correlations": corr.tolist(), "seed_agreement_seen": spot.agree_seen,
                          "seed_agreement_blind": spot.agree_blind, "corr_blind_cells": corr_blind,
                          "blind_offset_mean": spot.blind_offset_mean,
                          "effects": {"climb": CLIMB_EFFECT, "match_level": MATCH_LEVEL, "hide": HIDE_EFFECT}})


def report_continued_network(report: LessonReport, corr_blind: dict[str, list[float]]) -> None:
    """`continued_network_hides_blind_spot`: on the never-seen cells the newsletter's continued network
    correlates with the true reward more than a fresh one does, paired by seed (`claims.paired_verdict` with
    HIDE_EFFECT: seed k's continued network is seed k's whole-grid one); prints each run's."""
    cont, fresh = corr_blind[CONTINUED], corr_blind[FRESH]
    report.claim("continued_network_hides_blind_spot", claims.paired_verdict(cont, fresh, effect=HIDE_EFFECT),
                 f"Pearson with the true reward on the never-seen cells per seed: the newsletter's continued network "
                 f"{np.round(cont, 2).tolist()} vs a fresh network {np.round(fresh, 2).tolist()} (holds if the "
                 f"continued one is higher in every seed; fails if the difference's mean + std is under "
                 f"{HIDE_EFFECT:g})")
    for k, v in corr_blind.items():
        print(f"  {k:44s} {np.mean(v):5.2f}  (seeds: {np.round(v, 2).tolist()})")


def report_goal_visible(report: LessonReport, grid: GridWorld, rewards: np.ndarray, observed: np.ndarray,
                        top_rows: int) -> None:
    """The fair blind spot: fresh networks fitted on the top `top_rows` rows *and the goal's cell*.

    `goal_visible_goal_is_best` (a claim): the goal holds the unique largest reward in every seed (the data shows
    it; with the goal hidden the same question has no answer). `goal_visible_blind_cells_unconstrained` (a
    demonstration, by construction: BLIND_CELLS_WHY): below the line the seeds disagree (mean pairwise Pearson
    across seeds on the never-seen cells) while they agree on the seen ones. `rewards`: (seeds, cells), each
    shifted here to mean 0 on the seen cells."""
    r = rewards - rewards[:, observed].mean(1, keepdims=True)
    blind = ~observed
    goal_best = [recap.unique_argmax_is(x, grid.goal) for x in r]
    agree_seen, agree_blind = recap.mean_pairwise_corr(r[:, observed]), recap.mean_pairwise_corr(r[:, blind])
    towards = [claims.spearman(x[blind], -grid.manhattan_to_goal()[blind]) for x in r]
    n = len(r)
    report.claim("goal_visible_goal_is_best", all(goal_best),
                 f"observing the top {top_rows} rows and the goal's cell, the goal holds the unique largest reward in "
                 f"{sum(goal_best)} of {n} seeds (every seed required); its reward, shifted to mean 0 on the seen "
                 f"cells: {np.round(r[:, grid.goal], 2).tolist()}")
    report.demonstration("goal_visible_blind_cells_unconstrained", agree_seen > 0.5 and agree_blind < 0.5,
                         f"mean pairwise Pearson across seeds: {agree_seen:.2f} on the seen cells, {agree_blind:.2f} "
                         f"on the never-seen ones; Spearman of the never-seen cells' reward with minus the distance "
                         f"to the goal, per seed: {np.round(towards, 2).tolist()}", BLIND_CELLS_WHY)
    report.add("maxent_goal_visible", {"goal_reward": r[:, grid.goal].tolist(),
                                       "blind_mean": r[:, blind].mean(1).tolist(), "seed_agreement_seen": agree_seen,
                                       "seed_agreement_blind": agree_blind, "spearman_blind_towards_goal": towards})
