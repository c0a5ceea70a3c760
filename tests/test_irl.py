"""LinearIRL (projection method) and MaxEntIRL on the 5x5 grid."""

import numpy as np
import torch

from offline_rl.algos.irl import (
    LinearIRL,
    LinearIRLConfig,
    MaxEntIRL,
    MaxEntIRLConfig,
    projection_step,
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


def test_projection_step_is_the_closest_point_of_the_line():
    # mu_bar = (0, 0), mu_i = (2, 0), mu_E = (1, 1): the closest point of the line through them is (1, 0).
    np.testing.assert_allclose(projection_step(np.zeros(2), np.array([2.0, 0.0]), np.ones(2)), [1.0, 0.0])
    # Beyond mu_i along the line when mu_E projects there, and no move when mu_i = mu_bar.
    np.testing.assert_allclose(projection_step(np.zeros(2), np.array([1.0, 0.0]), np.array([3.0, 1.0])), [3.0, 0.0])
    np.testing.assert_allclose(projection_step(np.ones(2), np.ones(2), np.zeros(2)), [1.0, 1.0])


def test_reward_fn_with_action_0_reads_the_cell_above():
    """The episode printed the recovered reward as reward_fn(s, 0) = w . phi(s, 0): with phi the one-hot of the
    cell you land in and action 0 = up, that is the reward of the cell above s, a map shifted by one row."""
    grid, expert, irl, w = _projection_on(24, (0, 2, 10, 20), seed=0)
    eye = np.eye(grid.n_states)
    reward_fn = lambda s, a: w @ eye[grid.next_state[s, a]]  # noqa: E731 - the episode's one-liner
    shown = np.array([reward_fn(s, 0) for s in range(grid.n_states)])
    np.testing.assert_allclose(shown[5:], w[:-5])  # row r shows row r - 1
    np.testing.assert_allclose(shown[:5], w[:5])  # the top row bumps into the wall: itself
    assert shown.argmax() != grid.goal and w.argmax() == grid.goal  # the goal's reward is shown nowhere
    assert not np.allclose(shown, w)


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


def _maxent(seed, observed, rounds=40, irl=None):
    grid = GridWorld()
    start = np.where(np.arange(25) != grid.goal, 1 / 24, 0.0)
    d_expert = state_visitation(grid.next_state, recap.tie_uniform_expert(grid), start, 12)
    irl = irl or MaxEntIRL(MaxEntIRLConfig(feature_dim=25, hidden=(64, 64), lr=0.005, seed=seed))
    reward, _, corrs = recap.maxent_train(irl, grid, d_expert, start, observed, rounds, report_every=8)
    return irl, reward, corrs


def test_maxent_correlation_climbs_and_blind_spot_seeds_disagree():
    everything, top = np.ones(25, bool), np.arange(25) < 10
    for seed in (0, 1):
        _, _, corrs = _maxent(seed, everything, rounds=16)
        assert corrs[-1] > corrs[0] + 0.5, corrs
    tops = np.array([_maxent(seed, top)[1] for seed in (0, 1, 2)])
    tops = tops - tops[:, top].mean(1, keepdims=True)
    assert recap.mean_pairwise_corr(tops[:, top]) > 0.5 > recap.mean_pairwise_corr(tops[:, ~top])


def test_maxent_sabotage_needs_a_fresh_network():
    """The episode's sabotage went on training the network already fitted on the whole grid: the never-seen
    cells keep what it learned before the cut, so the blind spot looks far smaller than it is."""
    grid, top = GridWorld(), np.arange(25) < 10
    blind = ~top
    fresh, continued = [], []
    for seed in (0, 1, 2):
        net, _, _ = _maxent(seed, np.ones(25, bool))
        continued.append(recap.pearson(_maxent(seed, top, irl=net)[1][blind], grid.reward[blind]))
        fresh.append(recap.pearson(_maxent(seed, top)[1][blind], grid.reward[blind]))
    assert np.mean(continued) > 0.5 > np.mean(fresh), (continued, fresh)


def test_recap_statistics_on_hand_made_numbers():
    optimal = np.array([[True, True], [False, True], [True, False]])
    assert recap.states_matching(optimal, np.array([0, 0, 0]), np.array([True, True, True])) == 2
    assert recap.states_matching(optimal, np.array([0, 0, 0]), np.array([True, False, True])) == 2
    assert recap.states_matching(optimal, np.array([1, 1, 1]), np.array([True, True, True])) == 2
    assert recap.max_scaled_difference(np.array([0.0, 2.0]), np.array([0.0, 1.0])) == 0.0  # same up to scale
    assert recap.max_scaled_difference(np.array([-2.0, 1.0]), np.array([0.0, 1.0])) == 1.0
    assert recap.unique_argmax_is(np.array([0, 3, 1]), 1) and not recap.unique_argmax_is(np.array([3, 3, 1]), 0)
    assert recap.correlation_climbs([[0.0, 0.5, 0.9], [-0.1, 0.4, 0.8]])
    assert not recap.correlation_climbs([[0.0, 0.5, 0.9], [-0.1, 0.4, 0.3]])  # one seed falls back
    assert recap.spearman(np.array([1, 2, 3]), np.array([10, 20, 30])) == 1.0
    assert recap.pearson(np.ones(3), np.arange(3)) == 0.0  # constant: no correlation, not nan
    assert abs(recap.mean_pairwise_corr(np.array([[1, 2, 3], [2, 4, 6], [3, 2, 1.0]])) + 1 / 3) < 1e-12
