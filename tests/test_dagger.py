"""The slippery corridor and DAgger (lesson 0b): the world does what its docstring says, the expert is the
optimal policy of that world, and DAgger labels the learner's states, not the expert's, within its budget."""

import numpy as np
import pytest

from offline_rl.algos.dagger import dagger
from offline_rl.course import compounding
from offline_rl.gridworld import SlipperyCorridor


def test_corridor_layout_and_features():
    env = SlipperyCorridor(length=5, width=7, slip=0.1)
    assert env.n_states == 35 and env.start == 3 * 5
    assert env.lava[:5].all() and env.lava[-5:].all() and not env.lava[5:30].any()
    assert env.goal.sum() == 5 and all(env.goal[r * 5 + 4] for r in range(1, 6))
    f = env.features()
    assert f.shape == (35, 12) and (f.sum(1) == 2).all()
    assert f[2 * 5 + 3, 2] == 1 and f[2 * 5 + 3, 7 + 3] == 1  # row 2, column 3
    assert env.next_state[env.start, 2] == env.start  # left from the first column: a wall
    assert env.lava[env.next_state[5, 0]]  # up from row 1: lava


def test_corridor_without_slip_is_deterministic_and_the_expert_walks_straight():
    env = SlipperyCorridor(length=6, width=7, slip=0.0)
    expert = env.expert()
    reached, states = env.run(expert, episodes=4, horizon=18, rng=np.random.default_rng(0))
    assert reached.all()
    assert all(list(s) == list(range(env.start, env.start + 5)) for s in states)  # 5 moves right, then the goal


def test_slip_is_the_probability_of_a_random_move():
    env = SlipperyCorridor(length=40, width=41, slip=0.3)
    always_right = np.full(env.n_states, 3)
    _, states = env.run(always_right, episodes=4000, horizon=2, rng=np.random.default_rng(2))
    second = np.array([s[1] for s in states])  # where the first move went (no lava within reach)
    # right unless it slipped to one of the other 3 moves: probability 1 - 0.3 * 3/4
    assert abs(np.mean(second == env.start + 1) - (1 - 0.3 * 0.75)) < 0.03


def test_the_expert_is_optimal_against_one_step_deviations():
    """Policy evaluation of the expert, then no single-state change of action does better (by Monte Carlo it
    would be noisy; here exactly, with the same transition model written independently)."""
    env = SlipperyCorridor(length=6, width=7, slip=0.2)
    gamma = 0.95
    expert = env.expert(gamma)

    def values(policy):
        S = env.n_states
        P = np.zeros((S, S))
        R = np.zeros(S)
        for s in range(S):
            if env.terminal[s]:
                continue
            for a2 in range(4):
                p = (1 - env.slip) * (a2 == policy[s]) + env.slip / 4
                s2 = env.next_state[s, a2]
                R[s] += p * env.goal[s2]
                if not env.terminal[s2]:
                    P[s, s2] += p * gamma
        return np.linalg.solve(np.eye(S) - P, R)

    v = values(expert)
    for s in np.flatnonzero(~env.terminal):
        for a in range(4):
            other = expert.copy()
            other[s] = a
            assert values(other)[s] <= v[s] + 1e-9
    assert expert[3 * 6] == 3 and expert[1 * 6 + 2] == 1  # right in the middle row, down (away from lava) in row 1


def test_dagger_labels_the_learners_states_within_the_budget():
    calls = []

    def demonstrate(n):
        calls.append(("expert", n))
        return np.zeros(n, dtype=int)  # the expert only ever visits state 0

    def run_learner(policy, n):
        calls.append(("learner", n))
        return np.full(n, 1 + len(calls))  # each learner round visits a state of its own

    fits = []

    def fit(states, actions):
        fits.append(len(states))
        return {"trained_on": set(states.tolist())}

    res = dagger(demonstrate, run_learner, lambda s: s % 4, fit, labels=10, rounds=3)
    assert calls == [("expert", 4), ("learner", 3), ("learner", 3)] and res.new_per_round == [4, 3, 3]
    assert len(res.states) == 10 and fits == [4, 7, 10]
    assert res.policy["trained_on"] == {0, 3, 4}  # the learner's states are in the last fit's data
    assert (res.labels == res.states % 4).all()
    bc = dagger(demonstrate, run_learner, lambda s: s % 4, fit, labels=10, rounds=1)  # one round: BC
    assert bc.new_per_round == [10] and bc.policy["trained_on"] == {0}
    with pytest.raises(ValueError, match="at least one label per round"):
        dagger(demonstrate, run_learner, lambda s: s, fit, labels=2, rounds=3)


def test_corridor_length_gives_dagger_and_bc_the_same_labels():
    r = compounding.corridor_length(seed=0, length=6, width=7, slip=0.1, labels_per_column=4, rounds=2,
                                    bc_steps=20, eval_episodes=50)
    assert r["labels"] == 24
    assert set(r["success"]) == {"expert", "BC", "DAgger"} and all(0 <= v <= 1 for v in r["success"].values())
    again = compounding.corridor_length(seed=0, length=6, width=7, slip=0.1, labels_per_column=4, rounds=2,
                                        bc_steps=20, eval_episodes=50)
    assert again["success"] == r["success"]  # seeded: the same run twice
