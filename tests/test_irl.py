"""LinearIRL (projection method) and MaxEntIRL on the 5x5 grid."""

import numpy as np
import torch

from offline_rl.algos.irl import (
    LinearIRL,
    LinearIRLConfig,
    MaxEntIRL,
    MaxEntIRLConfig,
    soft_value_iteration,
    state_visitation,
)
from offline_rl.course import recap
from offline_rl.gridworld import GridWorld


def test_feature_expectations_are_discounted_sums():
    irl = LinearIRL(LinearIRLConfig(gamma=0.5))
    eye = np.eye(3)
    trajs = [[(0, 0), (1, 0)], [(2, 0)]]  # (s, a) steps; phi(s, a) = one-hot(s)
    mu = irl.feature_expectations(trajs, lambda s, a: eye[s])
    np.testing.assert_allclose(mu, (np.array([1, 0.5, 0]) + np.array([0, 0, 1])) / 2)


def _projection_on(goal: int, starts, seed: int):
    grid = GridWorld(size=5, goal=goal)
    expert = grid.value_iteration(0.9)
    eye = np.eye(grid.n_states)
    expert_trajs = [grid.rollout(expert.policy, s, 12) for s in starts]

    def solver(w):
        pol = grid.value_iteration(0.9, reward=w).policy
        return pol, [grid.rollout(pol, s, 12) for s in starts]

    irl = LinearIRL(LinearIRLConfig(gamma=0.9, seed=seed))
    w = irl.learn_reward(expert_trajs, lambda s, a: eye[grid.next_state[s, a]], solver, 30)
    return grid, expert, irl, w


def test_projection_irl_recovers_expert_equivalent_policy():
    # A goal the lesson does not use, so the test does not just replay the lesson's numbers.
    for goal, starts in ((24, (0, 2, 10, 20)), (12, (0, 4, 20, 24))):
        grid, expert, irl, w = _projection_on(goal, starts, seed=1)
        greedy = grid.value_iteration(0.9, reward=w).policy
        optimal = recap.optimal_action_sets(expert.q)
        non_goal = np.arange(grid.n_states) != goal
        assert optimal[np.arange(grid.n_states), greedy][non_goal].all(), goal
        assert np.argmax(w) == goal
        assert np.all(np.diff(irl.history.margins) <= 1e-9)  # the projection margin never grows
        assert not np.allclose(w / np.abs(w).max(), grid.reward)  # a different reward, same behaviour


def test_tiny_irl_claims_hold_on_three_seeds():
    res = recap.tiny_irl(seeds=(0, 1, 2))
    assert all(holds for holds, _ in res["claims"].values()), res["claims"]


def test_maxent_update_moves_reward_towards_expert_cells():
    irl = MaxEntIRL(MaxEntIRLConfig(feature_dim=25, lr=0.01, seed=0))
    feats = torch.eye(25)
    expert_w = torch.zeros(25)
    expert_w[[3, 8]] = 0.5  # the expert visits cells 3 and 8, the policy cells 7 and 12
    policy_w = torch.zeros(25)
    policy_w[[7, 12]] = 0.5
    before = irl.reward(feats).detach()
    for _ in range(20):
        irl.update(feats, feats, expert_w, policy_w)
    change = irl.reward(feats).detach() - before
    assert change[[3, 8]].min() > 0 > change[[7, 12]].max()
    others = np.setdiff1d(np.arange(25), [3, 8, 7, 12])
    assert change[[3, 8]].min() > change[others].max()  # relative to the unvisited cells too


def test_maxent_unweighted_update_uses_sample_means():
    irl = MaxEntIRL(MaxEntIRLConfig(feature_dim=4, hidden=(), lr=0.1, seed=0))
    e = torch.eye(4)[[0, 0, 1]]
    p = torch.eye(4)[[2, 3]]
    m = irl.update(e, p)
    assert m["loss_maxent"].shape == () and torch.isfinite(m["loss_maxent"])
    w = irl.reward_net[0].weight.detach().view(-1)
    b0 = MaxEntIRL(MaxEntIRLConfig(feature_dim=4, hidden=(), lr=0.1, seed=0)).reward_net[0].weight.detach().view(-1)
    assert (w[:2] > b0[:2]).all() and (w[2:] < b0[2:]).all()


def test_soft_value_iteration_and_visitation():
    grid = GridWorld()
    pi, v = soft_value_iteration(grid.next_state, grid.reward, 0.9)
    np.testing.assert_allclose(pi.sum(1), 1.0, atol=1e-9)
    assert pi[0, [1, 3]].min() > pi[0, [0, 2]].max()  # towards the goal is more likely than into the wall
    start = np.full(25, 1 / 25)
    d = state_visitation(grid.next_state, pi, start, 12)
    assert abs(d.sum() - 12) < 1e-9
    assert d.argmax() == grid.goal


def test_maxent_correlation_climbs_and_blind_spot_seeds_disagree():
    runs = [recap.maxent_grid(s, rounds=16, report_every=8) for s in (0, 1)]
    for r in runs:
        c = r["correlations"]
        assert c[-1] > c[0] + 0.5, c
    res = recap.maxent_blind_spot(seeds=(0, 1, 2), rounds=40)
    assert res["seed_agreement_seen"] > 0.5 > res["seed_agreement_blind"]
