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

POLICIES = ("expert", "BC", "DAgger")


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
    from offline_rl.utils import configure_threads

    configure_threads()
    per_length = [corridor_length(seed, length, **design) for length in lengths]
    out: dict[str, Any] = {"seed": seed, "lengths": list(lengths), "labels": [r["labels"] for r in per_length]}
    for key in ("success", "error_on_expert_states", "error_on_own_states"):
        out[key] = {name: [r[key][name] for r in per_length] for name in per_length[0][key]}
    return out


def gather(results: Sequence[dict[str, Any]], key: str) -> dict[str, np.ndarray]:
    """{policy: (seeds, lengths)} of `key` ("success", "error_on_expert_states", "error_on_own_states")."""
    return {p: np.array([r[key][p] for r in results]) for p in results[0][key]}


def report_corridor(report: LessonReport, results: Sequence[dict[str, Any]], control: Sequence[dict[str, Any]],
                    need: int) -> dict[str, np.ndarray]:
    """The claims of the corridor experiment (see the lesson for their statements); returns the success arrays.

    `results`: `corridor_seed` per seed at the lesson's slip; `control`: the same at slip 0, where the claims'
    statistic must not hold (nothing leaves the expert's path)."""
    lengths = results[0]["lengths"]
    n = len(results)
    success, on_expert, on_own = gather(results, "success"), gather(results, "error_on_expert_states"), \
        gather(results, "error_on_own_states")
    excess = success["expert"] - success["BC"]  # (seeds, lengths): BC's failures beyond the expert's
    per_column = excess / np.array(lengths)  # excess failure per column of corridor

    def grows(per_col: np.ndarray) -> bool:
        return bool(claims.beyond_spread((per_col[:, -1] - per_col[:, 0])[:, None])[0])  # seeds are the rows

    report.claim("clone_small_error_on_expert_states", bool((on_expert["BC"].mean(0) <= 0.05).all()),
                 f"BC's per-step disagreement with the expert on fresh expert states, mean over {n} seeds, "
                 f"L = {lengths}: {np.round(on_expert['BC'].mean(0), 3).tolist()} (<= 0.05 at every L required)")
    own_bc, expert_bc = np.round(on_own["BC"][:, -1], 3).tolist(), np.round(on_expert["BC"][:, -1], 3).tolist()
    report.claim("clone_errs_more_on_its_own_states",
                 claims.in_at_least(on_own["BC"][:, -1] > 2 * on_expert["BC"][:, -1], need),
                 f"at L = {lengths[-1]}, BC's disagreement on its own states {own_bc} "
                 f"vs on the expert's {expert_bc} per seed (own > 2x the "
                 f"expert's in at least {need} of {n} seeds required)")
    report.claim("clone_error_compounds", grows(per_column),
                 f"BC's excess failure (expert's success minus BC's) per column of corridor, L = {lengths}, mean "
                 f"over seeds: {np.round(per_column.mean(0), 4).tolist()}; longest minus shortest per seed "
                 f"{np.round(per_column[:, -1] - per_column[:, 0], 4).tolist()} (beyond the seed spread required: a "
                 f"per-step error that costs more per step the longer the horizon)")
    control_excess = gather(control, "success")
    control_per_column = (control_excess["expert"] - control_excess["BC"]) / np.array(control[0]["lengths"])
    report.demonstration("control_no_slip_no_compounding", not grows(control_per_column),
                         f"the same statistic with slip 0 (the learner never leaves the expert's path): longest "
                         f"minus shortest per seed "
                         f"{np.round(control_per_column[:, -1] - control_per_column[:, 0], 4).tolist()}",
                         "with no slip a clone that matches the expert on its path never leaves it, so the excess is "
                         "0 in every seed; it shows the statistic reads 0 where nothing compounds")
    gain = success["DAgger"][:, -1] - success["BC"][:, -1]
    report.claim("dagger_beats_bc_same_labels", claims.beats(success["DAgger"][:, -1], success["BC"][:, -1], need),
                 f"at L = {lengths[-1]} with {results[0]['labels'][-1]} expert labels each: DAgger "
                 f"{claims.mean_pm_std(success['DAgger'][:, -1], 3)} vs BC "
                 f"{claims.mean_pm_std(success['BC'][:, -1], 3)} success (expert "
                 f"{claims.mean_pm_std(success['expert'][:, -1], 3)}); DAgger minus BC per seed "
                 f"{np.round(gain, 3).tolist()} (beyond the seed spread, and > 0 in at least {need} of {n} seeds, "
                 f"required)")
    report.claim("dagger_errs_less_on_its_own_states",
                 claims.in_at_least(on_own["DAgger"][:, -1] < on_own["BC"][:, -1], need),
                 f"at L = {lengths[-1]}, disagreement with the expert on the learner's own states: DAgger "
                 f"{np.round(on_own['DAgger'][:, -1], 3).tolist()} vs BC {own_bc} per seed (DAgger lower in at "
                 f"least {need} of {n} seeds required)")
    report.add("corridor", {"lengths": lengths, "success": {k: v.tolist() for k, v in success.items()},
                            "error_on_expert_states": {k: v.tolist() for k, v in on_expert.items()},
                            "error_on_own_states": {k: v.tolist() for k, v in on_own.items()},
                            "labels": results[0]["labels"],
                            "control_slip0_success": {k: v.tolist() for k, v in control_excess.items()}})
    return success


def plot_corridor(results: Sequence[dict[str, Any]], path: str | Path) -> Path:
    """Left: failure rate (1 - success) against corridor length (mean and seed spread) for the expert, BC and
    DAgger, from 0 up (a success axis from 0 to 1 would hide failures of a few percent); right:
    the learners' per-step disagreement with the expert, on the expert's states and on their own."""
    from offline_rl import plotting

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
