"""Lesson 3b's chain: the environment, the log, the exact expectile backup against independent references, and a
trained IQL against the exact backup."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from offline_rl.course import stitching as st
from offline_rl.gridworld import ChainEnv


def test_chain_pays_the_exit_at_the_start_and_the_goal_after_the_corridor():
    env = ChainEnv(length=4)
    obs, _ = env.reset(seed=0)
    assert obs.tolist() == [1, 0, 0, 0]
    assert env.step(0)[1:3] == (3.0, True)  # the exit
    env.reset()
    rewards = [env.step(1)[1] for _ in range(3)]
    assert rewards == [0.0, 0.0, 0.0] and env._obs().tolist() == [0, 0, 0, 1]
    assert env.step(1)[1:3] == (10.0, True)  # the goal
    env.reset()
    env.step(1)
    assert env.step(0)[1:3] == (0.0, True)  # off the corridor: nothing
    anywhere = ChainEnv(length=4, start=None)
    starts = {int(anywhere.reset(seed=s)[0].argmax()) for s in range(50)}
    assert starts == {0, 1, 2, 3}
    with pytest.raises(ValueError, match="length >= 2"):
        ChainEnv(length=1)
    with pytest.raises(ValueError, match="start must be"):
        ChainEnv(length=4, start=4)
    assert gym.make(st.ENV_ID).spec.max_episode_steps == 100


def test_the_log_holds_the_goal_but_never_from_the_start():
    ds = st.dataset(0)
    f = st.data_facts(ds)
    assert f["episodes"] == st.EPISODES and f["episodes_reaching_goal"] > 20 and f["episodes_from_start"] > 10
    assert f["from_start_reaching_goal"] == 0
    again = st.dataset(0)
    assert np.array_equal(ds.actions.numpy(), again.actions.numpy())  # seeded
    starts = ds.observations[ds.episode_starts].argmax(1).numpy()
    actions_at_start = ds.actions.numpy()[ds.observations.argmax(1).numpy() == 0]
    assert 0.15 < actions_at_start.mean() < 0.45 and len(set(starts.tolist())) == st.LENGTH  # enter ~ ENTER_P


def test_weighted_expectile_minimizes_the_expectile_loss():
    """Against a brute-force minimum of sum_i w_i |tau - 1(x_i < m)| (x_i - m)^2 on a fine grid."""
    rng = np.random.default_rng(0)
    x, w = rng.normal(size=7), rng.uniform(0.5, 2.0, size=7)
    grid = np.linspace(x.min(), x.max(), 200_001)
    for tau in (0.5, 0.7, 0.9, 0.99):
        u = x[None, :] - grid[:, None]
        loss = (w * np.abs(tau - (u < 0)) * u ** 2).sum(axis=1)
        assert st.weighted_expectile(x, w, tau) == pytest.approx(grid[loss.argmin()], abs=1e-4)
    assert st.weighted_expectile(x, w, 0.5) == pytest.approx(np.average(x, weights=w))


def test_exact_backup_matches_the_closed_form_and_enters_only_at_high_tau():
    ds = st.dataset(1)
    for tau in st.TAUS:
        tab = st.tabular_iql(ds, tau)
        # the closed form assumes the behaviour's probabilities; the log's frequencies differ by sampling noise
        assert tab["q"][0, 1] == pytest.approx(st.expectile_threshold(tau), rel=0.25)
        assert tab["q"][0, 0] == st.EXIT_REWARD and tab["v"][0] <= max(tab["q"][0])
        assert tab["action_at_start"] == (1 if tau == 0.9 else 0)
        assert tab["return_from_start"] == (st.GOAL_REWARD if tau == 0.9 else st.EXIT_REWARD)
    # at tau = 0.5 V is the mean of Q over the logged actions: the behaviour's value under the log's frequencies
    tab = st.tabular_iql(ds, 0.5)
    c = tab["counts"]
    assert tab["v"] == pytest.approx((c * np.nan_to_num(tab["q"])).sum(1) / c.sum(1))
    assert st.expectile_threshold(0.99) > st.expectile_threshold(0.9) > st.EXIT_REWARD > st.expectile_threshold(0.7)


def test_return_from_start_walks_the_policy():
    assert st.return_from_start([0] + [1] * 9) == st.EXIT_REWARD
    assert st.return_from_start([1] * 10) == st.GOAL_REWARD
    assert st.return_from_start([1, 1, 0] + [1] * 7) == 0.0


def test_trained_iql_learns_the_exact_backup_and_enters():
    """The network against the table: IQL at tau 0.9, 800 steps, on seed 0's log."""
    r = st.run_job("iql_0.9", seed=0, steps=800, dt_steps=1, eval_episodes=1)
    exact = st.tabular_iql(st.dataset(0), 0.9)
    assert np.abs(np.array(r["v"]) - exact["v"]).max() < 0.5
    assert r["actions"] == [1] * st.LENGTH and r["return"] == st.GOAL_REWARD
    with pytest.raises(ValueError, match="unknown method"):
        st.run_job("sac", seed=0, steps=1, dt_steps=1)
