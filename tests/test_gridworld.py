import numpy as np
import pytest

from offline_rl.gridworld import GridWorld, GridWorldEnv


def test_value_iteration_greedy_policy_takes_shortest_path_from_every_cell():
    g = GridWorld(size=5, terminal_goal=True)
    vi = g.value_iteration(gamma=0.9)
    dist = g.manhattan_to_goal()
    for s in range(g.n_states):
        assert g.steps_to_goal(vi.policy, s) == dist[s], f"cell {s}"


def test_value_iteration_matches_closed_form_values():
    # Reward 1 on landing in the absorbing goal: V(s) = gamma^(d(s)-1) for d >= 1.
    g = GridWorld(size=5, terminal_goal=True)
    vi = g.value_iteration(gamma=0.9)
    d = g.manhattan_to_goal()
    expected = np.where(d > 0, 0.9 ** (d - 1.0), 0.0)
    np.testing.assert_allclose(vi.values, expected, atol=1e-8)


def test_non_terminal_goal_collects_reward_forever():
    g = GridWorld(size=5)  # staying in the goal (moving into the wall) earns 1 every step
    vi = g.value_iteration(gamma=0.9)
    assert vi.values[24] == pytest.approx(1 / (1 - 0.9), rel=1e-6)
    assert all(g.steps_to_goal(vi.policy, s) == g.manhattan_to_goal()[s] for s in range(25))


def test_walls_clip_moves():
    g = GridWorld(size=5)
    assert g.next_state[0, 0] == 0 and g.next_state[0, 2] == 0  # up/left from the corner stay put
    assert g.next_state[0, 1] == 5 and g.next_state[0, 3] == 1
    assert g.next_state[24, 1] == 24 and g.next_state[24, 3] == 24


def test_env_episode_reaches_goal_and_terminates():
    env = GridWorldEnv(start=20)
    obs, info = env.reset(seed=0)
    assert obs.argmax() == 20 and info["state"] == 20
    total, steps = 0.0, 0
    for _ in range(4):
        obs, r, term, trunc, _ = env.step(3)
        total += r
        steps += 1
    assert term and not trunc and total == 1.0 and obs.argmax() == 24


def test_env_truncates_at_time_limit():
    env = GridWorldEnv(start=0, max_steps=3)
    env.reset(seed=0)
    for _ in range(3):
        *_, term, trunc, _ = env.step(0)
    assert trunc and not term
