"""Lessons 0 and 0b: the jolts move what they say they move, and the --quick runs write their claims (lesson 0b
on a fresh folder: the experts are trained, not loaded)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np

from offline_rl.course import recap

ROOT = Path(__file__).resolve().parent.parent


def _reset_state(env_or_wrapper, seed):
    obs, _ = env_or_wrapper.reset(seed=seed)
    return obs, np.array(env_or_wrapper.unwrapped.state, dtype=np.float64)


def test_state_jolt_moves_the_simulator_and_observation_jolt_does_not():
    """The episode jolted the first observation only: the simulator's state stayed where reset put it."""
    _, plain = _reset_state(gym.make("CartPole-v1"), 3)
    obs_s, state_s = _reset_state(recap.JoltState(gym.make("CartPole-v1"), 0.3), 3)
    obs_o, state_o = _reset_state(recap.JoltFirstObservation(gym.make("CartPole-v1"), 0.3), 3)
    assert np.abs(state_s - plain).max() > 0.05  # the state moved ...
    np.testing.assert_allclose(obs_s, state_s, atol=1e-6)  # ... and the policy sees it
    np.testing.assert_allclose(state_o, plain)  # the episode's jolt: the state did not move ...
    assert np.abs(obs_o - plain).max() > 0.05  # ... only the first observation did
    np.testing.assert_allclose(obs_o - plain, state_s - plain, atol=1e-6)  # with the very same noise
    # The next observation after the episode's jolt is the true (un-jolted) state's successor.
    env = recap.JoltFirstObservation(gym.make("CartPole-v1"), 0.3)
    ref = gym.make("CartPole-v1")
    env.reset(seed=3)
    ref.reset(seed=3)
    np.testing.assert_allclose(env.step(0)[0], ref.step(0)[0])
    # Jolt 0 is no jolt at all.
    _, state_0 = _reset_state(recap.JoltState(gym.make("CartPole-v1"), 0.0), 3)
    np.testing.assert_allclose(state_0, plain)


def test_same_seed_gives_every_policy_the_same_jolted_starts():
    starts = []
    for _ in range(2):
        env = recap.jolted_env_fn(0.2, "state")()
        starts.append([env.reset(seed=11 if i == 0 else None)[0] for i in range(3)])
    np.testing.assert_allclose(starts[0], starts[1])


def _run_quick(lesson_file: str, tmp_path: Path) -> tuple[subprocess.CompletedProcess, dict, Path]:
    out = tmp_path / "out"
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    proc = subprocess.run([sys.executable, str(ROOT / "lessons" / lesson_file), "--quick", "--out", str(out)],
                          cwd=tmp_path, env=env, capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    summary = json.loads((out / "summary.json").read_text())
    for fig in summary["figures"]:  # named relative to the summary's folder
        assert (out / fig).stat().st_size > 10_000
    # Every claim has a verdict and the numbers behind it; whether it holds at this budget is the record's to
    # say (a quick run's verdicts are shown beside the full run's), not a test's.
    assert set(summary["verdicts"]) == set(summary["claims"]), summary["claims"]
    assert set(summary["verdicts"].values()) <= {"holds", "fails", "not resolved"}
    assert all(summary["claim_details"][k].strip() for k in summary["claims"])
    return proc, summary, out


def test_lesson0_quick_writes_its_claims(tmp_path):
    _, summary, _ = _run_quick("00_recap_irl.py", tmp_path)
    assert summary["quick"] is True and summary["lesson"] == 0
    assert set(summary["claims"]) == {
        "irl_policy_matches_expert", "irl_reward_differs_from_true", "irl_reward_rises_towards_goal",
        "maxent_correlation_climbs", "maxent_full_data_finds_goal", "continued_network_hides_blind_spot",
        "goal_visible_goal_is_best"}
    assert summary["numbers"]["reward_fn_s0_is_cell_above"] is True
    # what holds by construction is shown as a demonstration, never counted as a claim
    assert set(summary["numbers"]["demonstrations"]) == {
        "maxent_blind_spot_loses_goal", "maxent_blind_spot_unconstrained", "goal_visible_blind_cells_unconstrained"}


def test_lesson0b_quick_writes_its_claims(tmp_path):
    proc, summary, out = _run_quick("00b_recap_bc.py", tmp_path)
    assert summary["quick"] is True and summary["lesson"] == "0b"
    expected = {"expert_reaches_475", "observation_jolt_barely_perturbs", "clone_small_error_on_expert_states",
                "clone_errs_more_on_its_own_states", "clone_error_compounds",
                "dagger_beats_bc_same_labels", "dagger_errs_less_on_its_own_states"}
    expected |= {f"clone_{n}_ep_{what}" for n in (1, 5, 25) for what in ("on_manifold", "degrades_more_than_expert")}
    assert set(summary["claims"]) == expected
    assert set(summary["numbers"]["demonstrations"]) == {"control_no_slip_no_compounding"}
    cliff = summary["numbers"]["bc_cliff"]
    assert len(cliff["seeds"]) == 2 and cliff["policies"] == ["expert", "clone 1 ep", "clone 5 ep", "clone 25 ep"]
    corridor = summary["numbers"]["corridor"]
    assert corridor["lengths"] == [8, 32] and corridor["labels"] == [80, 320]
    # a fresh folder: the experts were trained in this run, and cached under OUT/cache for the next; nothing
    # is written outside --out
    assert "trained now" in proc.stdout
    assert (out / "cache" / "cartpole_expert_seed0.pt").exists() and not (tmp_path / "results").exists()
