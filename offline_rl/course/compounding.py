"""Lesson 0b's compounding-error experiment: behavioral cloning and DAgger in the slippery corridor.

The experiment (which corridors, which budgets, which seeds, which statistic) is written out in
`lessons/00b_recap_bc.py`; the world is `offline_rl.gridworld.SlipperyCorridor`, DAgger is
`offline_rl.algos.dagger`, the learner is the package's `BehavioralCloning` (through `recap.clone`). What
lives here: one seed of the experiment (`corridor_seed`, a module-level function so that `run_parallel` can
run seeds in worker processes), its claims and its figure.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import gymnasium as gym
import numpy as np
import torch

from offline_rl.algos.dagger import dagger
from offline_rl.course import LessonReport, claims, recap
from offline_rl.data import OfflineDataset
from offline_rl.gridworld import SlipperyCorridor
from offline_rl.utils import configure_threads

POLICIES = ("expert", "BC", "DAgger")
# The gaps that matter in the corridor's claims, in their own units:
SMALL_ERROR = 0.05  # "a good clone by the supervised measure": it disagrees with the expert on at most 5% of its states
ERROR_EFFECT = 0.01  # one step in a hundred: about BC's whole error on the expert's states (0.002-0.008)
# Success over 2000 episodes has a standard error of about 0.005 near 0.95, so a difference of two such rates about
# 0.007: 0.02 is three of those, and the expert's own failure rate at L = 32 (0.01) twice over.
SUCCESS_EFFECT = 0.02


def labelled_dataset(features: np.ndarray, states: np.ndarray, actions: np.ndarray) -> OfflineDataset:
    """(state, expert action) pairs as a dataset BC can train on: the features of each state and its label.
    Only observations and actions are read by BC; the pairs are stored as one episode without rewards."""
    obs = features[states]
    n = len(states)
    return OfflineDataset.from_episodes(
        [{"observations": np.concatenate([obs, obs[-1:]]), "actions": np.asarray(actions, dtype=np.int64),
          "rewards": np.zeros(n, dtype=np.float32), "terminations": np.zeros(n, dtype=bool),
          "truncations": np.eye(1, n, n - 1, dtype=bool)[0]}],
        gym.spaces.Box(0.0, 1.0, (features.shape[1],), np.float32), gym.spaces.Discrete(4))


def corridor_length(seed: int, length: int, width: int, slip: float, labels_per_column: int, rounds: int,
                    bc_steps: int, eval_episodes: int, horizon_per_column: int = 3) -> dict[str, Any]:
    """One seed and one corridor length L of lesson 0b's experiment.

    The expert (value iteration, slip included); BC trained on `labels_per_column * L` expert labels from
    whole demonstrations; DAgger with the same number of labels over `rounds` rounds; each policy's success
    rate over `eval_episodes` episodes of `horizon_per_column * L` steps, the same seeded slips for all three;
    and each learner's per-step disagreement with the expert on fresh expert states and on its own states.
    """
    env = SlipperyCorridor(length, width, slip)
    horizon = horizon_per_column * length
    expert = env.expert()
    features = env.features()
    rng = np.random.default_rng([seed, length])

    def fit(states: np.ndarray, actions: np.ndarray) -> np.ndarray:
        agent, _ = recap.clone(labelled_dataset(features, states, actions), bc_steps, seed=seed,
                               normalize_obs=False)  # one-hots: a never-seen row must stay an input of 0
        with torch.inference_mode():
            return agent.act(torch.as_tensor(features)).cpu().numpy()  # the learner as an action per cell

    labels = labels_per_column * length
    demos = env.states_until(expert, labels, horizon, rng)
    policies = {"expert": expert, "BC": fit(demos, expert[demos])}
    policies["DAgger"] = dagger(lambda n: env.states_until(expert, n, horizon, rng),
                                lambda policy, n: env.states_until(policy, n, horizon, rng),
                                lambda states: expert[states], fit, labels, rounds).policy
    # the same slips for every policy: one generator seed per (seed, L) and purpose
    success = {name: float(env.run(policy, eval_episodes, horizon, np.random.default_rng([seed, length, 1]))[0].mean())
               for name, policy in policies.items()}
    on_expert = env.states_until(expert, 50 * length, horizon, np.random.default_rng([seed, length, 2]))
    error_expert, error_own = {}, {}
    for name in POLICIES[1:]:
        own = env.states_until(policies[name], 50 * length, horizon, np.random.default_rng([seed, length, 3]))
        error_expert[name] = float((policies[name][on_expert] != expert[on_expert]).mean())
        error_own[name] = float((policies[name][own] != expert[own]).mean())
    return {"success": success, "error_on_expert_states": error_expert, "error_on_own_states": error_own,
            "labels": labels}


def corridor_seed(seed: int, lengths: Sequence[int], **design: Any) -> dict[str, Any]:
    """`corridor_length` for every L in `lengths` (one worker process per seed in the lesson): the results
    as {"seed", "lengths", "labels": [per L], key: {policy: [per L]}}."""
    configure_threads()
    per_length = [corridor_length(seed, length, **design) for length in lengths]
    out: dict[str, Any] = {"seed": seed, "lengths": list(lengths), "labels": [r["labels"] for r in per_length]}
    for key in ("success", "error_on_expert_states", "error_on_own_states"):
        out[key] = {name: [r[key][name] for r in per_length] for name in per_length[0][key]}
    return out


def gather(results: Sequence[dict[str, Any]], key: str) -> dict[str, np.ndarray]:
    """{policy: (seeds, lengths)} of `key` ("success", "error_on_expert_states", "error_on_own_states")."""
    return {p: np.array([r[key][p] for r in results]) for p in results[0][key]}


def compounds_verdict(success: dict[str, np.ndarray], lengths: Sequence[int]) -> claims.Verdict:
    """"BC's error compounds": its excess failure per column, (expert's success - BC's) / L, is larger at the
    longest L than at the shortest, paired by seed (`claims.paired_verdict`; a constant per-step error gives a
    constant excess per column). The effect: a rise worth SUCCESS_EFFECT of success over the longest corridor."""
    per_column = (success["expert"] - success["BC"]) / np.asarray(lengths, dtype=np.float64)
    return claims.paired_verdict(per_column[:, -1], per_column[:, 0], effect=SUCCESS_EFFECT / lengths[-1])


def corridor_verdicts(success: dict[str, np.ndarray], on_expert: dict[str, np.ndarray],
                      on_own: dict[str, np.ndarray], lengths: Sequence[int]) -> dict[str, claims.Verdict]:
    """The verdicts of the corridor's claims from its measurements, each {policy: (seeds, lengths)} as `gather`
    returns them (success rates; per-step disagreement with the expert on fresh expert states and on the policy's
    own). Comparisons are paired by seed (`claims.paired_verdict`: the same seed's expert, data and slips on both
    sides), the clone's error on the expert's states is a bound on its mean (`claims.bound_verdict`):

    - clone_small_error_on_expert_states: BC's error on expert states is under SMALL_ERROR at every L;
    - clone_errs_more_on_its_own_states: at the longest L, BC's error on its own states exceeds twice its error on
      the expert's (ERROR_EFFECT);
    - clone_error_compounds: BC's excess failure per column (the expert's success minus BC's, over L) is larger at
      the longest L than at the shortest (effect: SUCCESS_EFFECT of success over the longest corridor);
    - dagger_beats_bc_same_labels: DAgger's success exceeds BC's at the longest L (SUCCESS_EFFECT);
    - dagger_errs_less_on_its_own_states: DAgger's error on its own states is under BC's there (ERROR_EFFECT).
    """
    return {
        "clone_small_error_on_expert_states": claims.all_of(
            [claims.bound_verdict(on_expert["BC"][:, i], SMALL_ERROR, below=True) for i in range(len(lengths))]),
        "clone_errs_more_on_its_own_states": claims.paired_verdict(on_own["BC"][:, -1], 2 * on_expert["BC"][:, -1],
                                                                   effect=ERROR_EFFECT),
        "clone_error_compounds": compounds_verdict(success, lengths),
        "dagger_beats_bc_same_labels": claims.paired_verdict(success["DAgger"][:, -1], success["BC"][:, -1],
                                                             effect=SUCCESS_EFFECT),
        "dagger_errs_less_on_its_own_states": claims.paired_verdict(on_own["BC"][:, -1], on_own["DAgger"][:, -1],
                                                                    effect=ERROR_EFFECT),
    }


def report_corridor(report: LessonReport, results: Sequence[dict[str, Any]],
                    control: Sequence[dict[str, Any]]) -> dict[str, np.ndarray]:
    """The claims of the corridor experiment (see the lesson for their statements); returns the success arrays.

    `results`: `corridor_seed` per seed at the lesson's slip; `control`: the same at slip 0, where the claims'
    statistic must not hold (nothing leaves the expert's path)."""
    lengths = results[0]["lengths"]
    n = len(results)
    success, on_expert, on_own = gather(results, "success"), gather(results, "error_on_expert_states"), \
        gather(results, "error_on_own_states")
    excess = success["expert"] - success["BC"]  # (seeds, lengths): BC's failures beyond the expert's
    per_column = excess / np.array(lengths)  # excess failure per column of corridor
    growth_effect = SUCCESS_EFFECT / lengths[-1]  # per column: a rise worth SUCCESS_EFFECT over the longest corridor
    verdict = corridor_verdicts(success, on_expert, on_own, lengths)

    report.claim("clone_small_error_on_expert_states", verdict["clone_small_error_on_expert_states"],
                 f"BC's per-step disagreement with the expert on fresh expert states, mean ± std over {n} seeds, "
                 f"L = {lengths}: {[claims.mean_pm_std(x, 3) for x in on_expert['BC'].T]} (holds if the whole band "
                 f"is under {SMALL_ERROR} at every L, fails if it is above at one)")
    own_bc = np.round(on_own["BC"][:, -1], 3).tolist()
    report.claim("clone_errs_more_on_its_own_states", verdict["clone_errs_more_on_its_own_states"],
                 f"at L = {lengths[-1]}, BC's disagreement on its own states {own_bc} vs twice its disagreement on the "
                 f"expert's {np.round(2 * on_expert['BC'][:, -1], 3).tolist()} per seed (holds if above twice in "
                 f"every seed; fails if own minus twice the expert's has mean + std under {ERROR_EFFECT:g}, one step "
                 f"in a hundred)")
    growth = per_column[:, -1] - per_column[:, 0]
    report.claim("clone_error_compounds", verdict["clone_error_compounds"],
                 f"BC's excess failure (expert's success minus BC's) per column of corridor, L = {lengths}, mean "
                 f"over seeds: {np.round(per_column.mean(0), 4).tolist()}; longest minus shortest per seed "
                 f"{np.round(growth, 4).tolist()} (holds if it grows in every seed: a per-step error that costs "
                 f"more per step the longer the horizon; fails if the growth's mean + std is under "
                 f"{growth_effect:.2g} per column, {SUCCESS_EFFECT:g} of success over the longest corridor)")
    control_excess = gather(control, "success")
    control_per_column = (control_excess["expert"] - control_excess["BC"]) / np.array(control[0]["lengths"])
    control_growth = control_per_column[:, -1] - control_per_column[:, 0]
    report.demonstration("control_no_slip_no_compounding",
                         compounds_verdict(control_excess, control[0]["lengths"]).outcome != claims.HOLDS,
                         f"the same statistic with slip 0 (the learner never leaves the expert's path): longest "
                         f"minus shortest per seed {np.round(control_growth, 4).tolist()}",
                         "with no slip a clone that matches the expert on its path never leaves it, so the excess is "
                         "0 in every seed; it shows the statistic reads 0 where nothing compounds")
    gain = success["DAgger"][:, -1] - success["BC"][:, -1]
    report.claim("dagger_beats_bc_same_labels", verdict["dagger_beats_bc_same_labels"],
                 f"at L = {lengths[-1]} with {results[0]['labels'][-1]} expert labels each: DAgger "
                 f"{claims.mean_pm_std(success['DAgger'][:, -1], 3)} vs BC "
                 f"{claims.mean_pm_std(success['BC'][:, -1], 3)} success (expert "
                 f"{claims.mean_pm_std(success['expert'][:, -1], 3)}); DAgger minus BC per seed "
                 f"{np.round(gain, 3).tolist()} (holds if DAgger is higher in every seed; fails if the gain's mean + "
                 f"std is under {SUCCESS_EFFECT:g})")
    report.claim("dagger_errs_less_on_its_own_states", verdict["dagger_errs_less_on_its_own_states"],
                 f"at L = {lengths[-1]}, disagreement with the expert on the learner's own states: DAgger "
                 f"{np.round(on_own['DAgger'][:, -1], 3).tolist()} vs BC {own_bc} per seed (holds if DAgger is lower "
                 f"in every seed; fails if BC minus DAgger has mean + std under {ERROR_EFFECT:g})")
    report.add("corridor", {"lengths": lengths, "success": {k: v.tolist() for k, v in success.items()},
                            "error_on_expert_states": {k: v.tolist() for k, v in on_expert.items()},
                            "error_on_own_states": {k: v.tolist() for k, v in on_own.items()},
                            "labels": results[0]["labels"],
                            "control_slip0_success": {k: v.tolist() for k, v in control_excess.items()},
                            "effects": {"small_error": SMALL_ERROR, "error": ERROR_EFFECT, "success": SUCCESS_EFFECT,
                                        "growth_per_column": growth_effect}})
    return success


def plot_corridor(results: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Left: failure rate (1 - success) against corridor length (mean and seed spread) for the expert, BC and
    DAgger, from 0 up (a success axis from 0 to 1 would hide failures of a few percent); right:
    the learners' per-step disagreement with the expert, on the expert's states and on their own."""
    from offline_rl import plotting  # here: see cartpole.plot_q_curves (workers import this module)

    lengths = np.array(results[0]["lengths"])
    success, on_expert, on_own = gather(results, "success"), gather(results, "error_on_expert_states"), \
        gather(results, "error_on_own_states")
    colours = {"expert": "black", "BC": "tab:red", "DAgger": "tab:blue"}
    fig, axes = plotting.new_figure(ncols=2, width=5.2, height=3.8)
    for name, s in success.items():
        axes[0].errorbar(lengths, 1 - s.mean(0), yerr=s.std(0), marker="o", capsize=3, color=colours[name],
                         label=name)
    axes[0].set(xlabel="corridor length L (horizon 3L)", ylabel="failure rate (1 - success)", ylim=(0, None),
                title=f"failing to reach the goal ({len(results)} seeds; BC, DAgger: same labels)")
    axes[0].legend()
    for name in ("BC", "DAgger"):
        axes[1].plot(lengths, on_expert[name].mean(0), marker="o", ls="--", color=colours[name],
                     label=f"{name}, on the expert's states")
        axes[1].plot(lengths, on_own[name].mean(0), marker="s", color=colours[name],
                     label=f"{name}, on its own states")
    axes[1].set(xlabel="corridor length L", ylabel="per-step disagreement with the expert", ylim=(0, None),
                title="where the learner errs")
    axes[1].legend(fontsize=8)
    return plotting.save(fig, path)
