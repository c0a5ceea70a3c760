"""The three-valued statistics of lessons 0 and 0b on hand-made numbers: each verdict (holds, fails, not resolved)
is reachable, and each effect means what its comment says. No test here asserts an experimental outcome."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from offline_rl.course import LessonReport, claims, compounding, lesson_args, recap, recap_claims
from offline_rl.gridworld import GridWorld

H, F, N = claims.HOLDS, claims.FAILS, claims.NOT_RESOLVED


# ---------------------------------------------------------------------- claims.at_least_verdict
def test_at_least_verdict_counts_the_held_and_the_open_ones():
    held, failed = claims.Verdict(H), claims.Verdict(F)
    open_small, open_large = claims.Verdict(N, detectable_gap=0.1), claims.Verdict(N, detectable_gap=0.3)
    assert claims.at_least_verdict([held, held, failed], 2).outcome == H
    assert claims.at_least_verdict([held, failed, failed], 2).outcome == F  # no open one could make it two
    v = claims.at_least_verdict([held, failed, open_large, open_small], 2)  # one more needed: the smaller gap
    assert v.outcome == N and v.detectable_gap == 0.1
    v = claims.at_least_verdict([open_large, open_small, failed], 2)  # both open ones needed: the larger gap
    assert v.outcome == N and v.detectable_gap == 0.3
    for k in (0, 4):
        with pytest.raises(ValueError, match="1 <= k <= 3"):
            claims.at_least_verdict([held, held, failed], k)


# ---------------------------------------------------------------------- lesson 0b: the BC cliff
def _lengths(drops: np.ndarray, normal: float = 500.0) -> np.ndarray:
    """(seeds, jolts) mean lengths with relative drops `drops` (jolt 0 first, drop 0 there)."""
    return normal * (1.0 - np.asarray(drops, dtype=np.float64))


def test_degrade_verdict_holds_fails_and_stays_open():
    expert = _lengths(np.tile([0.0, 0.1, 0.2, 0.3], (5, 1)))
    # a larger drop by 0.15-0.22 of the episode, beyond the seed spread, at all three jolts: holds
    clone = _lengths(np.tile([0.0, 0.25, 0.4, 0.5], (5, 1)) + np.linspace(0, 0.02, 5)[:, None] * [0, 1, 1, 1])
    verdict, per_jolt = recap_claims.degrade_verdict(clone, expert)
    assert verdict.outcome == H and [v.outcome for v in per_jolt] == [H, H, H]
    # a hundredth more, and behind in one seed: short of the effect at every jolt, fails
    tiny = np.tile([0.0, 0.11, 0.21, 0.31], (5, 1))
    tiny[0, 1:] -= 0.02
    verdict, per_jolt = recap_claims.degrade_verdict(_lengths(tiny), expert)
    assert verdict.outcome == F and [v.outcome for v in per_jolt] == [F, F, F]
    # large on average but with seeds on both sides: not resolved, with the gap the seeds could detect
    wide = np.tile([0.0, 0.1, 0.2, 0.3], (5, 1)) + np.array([0.0, 0.4, 0.4, 0.4])[None] * [[1], [1], [-0.2], [1], [0]]
    verdict, per_jolt = recap_claims.degrade_verdict(_lengths(wide), expert)
    assert verdict.outcome == N and all(v.outcome == N for v in per_jolt)
    excess = claims.excess_drop(_lengths(wide), expert)[:, 1]
    assert verdict.detectable_gap == pytest.approx(excess.std())
    # a consistent excess of a few hundredths, larger in every seed: real but small, not a cliff
    small = np.tile([0.0, 0.13, 0.23, 0.33], (5, 1)) + np.linspace(0, 0.01, 5)[:, None]
    assert recap_claims.degrade_verdict(_lengths(small), expert)[0].outcome == F


def test_observation_jolt_verdict_compares_with_a_quarter_of_the_state_jolt():
    state = np.array([0.4, 0.5, 0.6, 0.45, 0.55])
    assert recap_claims.observation_jolt_verdict(state, np.zeros(5)).outcome == H
    assert recap_claims.observation_jolt_verdict(state, state).outcome == F  # as large as the state jolt's
    spread = recap_claims.observation_jolt_verdict(state, np.array([0.0, 0.3, 0.0, 0.25, 0.0]))
    assert spread.outcome == N and spread.detectable_gap > 0


# ---------------------------------------------------------------------- lesson 0b: the corridor
def _corridor_seed(seed: int, bc_success_long: float, dagger_success_long: float, bc_own: float,
                   dagger_own: float) -> dict:
    """A `corridor_seed` result at L = 8, 32 with the expert at 0.99, BC's success at L = 8 0.99 - 0.001 * 8."""
    return {"seed": seed, "lengths": [8, 32], "labels": [80, 320],
            "success": {"expert": [0.99, 0.99], "BC": [0.99 - 0.008, bc_success_long],
                        "DAgger": [0.99, dagger_success_long]},
            "error_on_expert_states": {"BC": [0.004, 0.008], "DAgger": [0.004, 0.006]},
            "error_on_own_states": {"BC": [0.01, bc_own], "DAgger": [0.01, dagger_own]}}


def test_corridor_verdicts_hold_fail_and_stay_open_on_made_up_runs():
    lengths = [8, 32]
    compounding_runs = [_corridor_seed(s, 0.90 + 0.01 * s, 0.97, 0.05, 0.01) for s in range(5)]
    g = {k: compounding.gather(compounding_runs, k) for k in ("success", "error_on_expert_states",
                                                              "error_on_own_states")}
    v = compounding.corridor_verdicts(g["success"], g["error_on_expert_states"], g["error_on_own_states"], lengths)
    assert {k: x.outcome for k, x in v.items()} == {k: H for k in v}
    # no compounding (BC's excess per column the same at both L), DAgger and BC alike, own errors no larger
    flat = [_corridor_seed(s, 0.99 - 0.032 + 0.001 * (s % 2), 0.99 - 0.032, 0.016, 0.016) for s in range(5)]
    g = {k: compounding.gather(flat, k) for k in ("success", "error_on_expert_states", "error_on_own_states")}
    v = compounding.corridor_verdicts(g["success"], g["error_on_expert_states"], g["error_on_own_states"], lengths)
    assert v["clone_error_compounds"].outcome == F and v["dagger_beats_bc_same_labels"].outcome == F
    assert v["clone_errs_more_on_its_own_states"].outcome == F and v["dagger_errs_less_on_its_own_states"].outcome == F
    # DAgger far ahead in four seeds and behind in one: not resolved
    mixed = [_corridor_seed(s, 0.90, 0.97 if s else 0.85, 0.05, 0.01 if s else 0.09) for s in range(5)]
    g = {k: compounding.gather(mixed, k) for k in ("success", "error_on_expert_states", "error_on_own_states")}
    v = compounding.corridor_verdicts(g["success"], g["error_on_expert_states"], g["error_on_own_states"], lengths)
    assert v["dagger_beats_bc_same_labels"].outcome == N and v["dagger_errs_less_on_its_own_states"].outcome == N
    # a clone that errs on 6% of the expert's states: no longer "a small error"
    worse = {"BC": g["error_on_expert_states"]["BC"] + 0.06}
    v = compounding.corridor_verdicts(g["success"], worse, g["error_on_own_states"], lengths)
    assert v["clone_small_error_on_expert_states"].outcome == F


def test_report_corridor_writes_each_claim_with_its_verdict_and_the_control_as_a_demonstration(tmp_path):
    report = LessonReport(lesson_args("0b", ["--out", str(tmp_path / "l0b")]))
    runs = [_corridor_seed(s, 0.90 + 0.01 * s, 0.97, 0.05, 0.01) for s in range(3)]
    control = [_corridor_seed(s, 0.99, 0.99, 0.0, 0.0) for s in range(3)]
    for c in control:
        c["success"]["BC"] = [0.99, 0.99]  # no slip: BC never leaves the expert's path
    compounding.report_corridor(report, runs, control)
    summary = json.loads(report.save().read_text())
    assert set(summary["verdicts"]) == {"clone_small_error_on_expert_states", "clone_errs_more_on_its_own_states",
                                        "clone_error_compounds", "dagger_beats_bc_same_labels",
                                        "dagger_errs_less_on_its_own_states"}
    assert summary["numbers"]["demonstrations"]["control_no_slip_no_compounding"]["shown"] is True
    assert summary["numbers"]["corridor"]["effects"]["success"] == compounding.SUCCESS_EFFECT


# ---------------------------------------------------------------------- lesson 0: tiny IRL and MaxEnt
def test_rise_effect_is_chances_one_sided_five_percent_level():
    """Against Spearman's rho of random rewards with the grid's distances (ties included): 5% pass it."""
    grid = GridWorld(size=5)
    closeness = -grid.manhattan_to_goal()
    rng = np.random.default_rng(0)
    rho = np.array([claims.spearman(rng.normal(size=grid.n_states), closeness) for _ in range(4000)])
    level = recap_claims.rise_effect(grid.n_states)
    assert np.mean(rho > level) == pytest.approx(0.05, abs=0.015)
    with pytest.raises(ValueError, match="at least 3"):
        recap_claims.rise_effect(2)


def test_climb_verdict_needs_each_step_in_every_seed():
    climbing = np.array([[0.0, 0.8, 0.95], [-0.1, 0.85, 0.97], [0.05, 0.7, 0.9]])
    assert recap_claims.climb_verdict(climbing).outcome == H
    flat = np.array([[0.0, 0.8, 0.8], [-0.1, 0.85, 0.84], [0.05, 0.7, 0.71]])  # the second step: no rise
    assert recap_claims.climb_verdict(flat).outcome == F
    mixed = np.array([[0.0, 0.6, 0.95], [-0.1, 0.85, 0.75], [0.05, 0.7, 0.9]])  # up 0.35 twice, down 0.1 once
    v = recap_claims.climb_verdict(mixed)
    assert v.outcome == N and v.detectable_gap > 0
    with pytest.raises(ValueError, match="got 2 reports"):
        recap_claims.climb_verdict(climbing[:, :2])


def test_a_never_seen_cells_input_weights_keep_their_init():
    """Why the blind cells' disagreement is a demonstration: MaxEnt on the top rows never moves the first layer's
    weights of a never-seen cell's one-hot (both visitations are 0 there), and does move a seen cell's."""
    grid = GridWorld(size=5)
    observed = np.arange(grid.n_states) < 2 * grid.size
    irl = recap.fresh_maxent(grid, seed=0)
    first = next(m for m in irl.reward_net.modules() if isinstance(m, torch.nn.Linear))
    before = first.weight.detach().clone()
    start, d_expert = recap.expert_visitation(grid)
    recap.maxent_train(irl, grid, d_expert, start, observed, rounds=5)
    after = first.weight.detach()
    assert torch.equal(after[:, ~torch.as_tensor(observed)], before[:, ~torch.as_tensor(observed)])
    assert (after[:, torch.as_tensor(observed)] - before[:, torch.as_tensor(observed)]).abs().max() > 1e-4
