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
    """The episode read the reward of a cell as reward_fn(s, 0) = w . phi(s, 0) (in its solver, `GridSolver.solve`):
    with phi the one-hot of the cell you land in and action 0 = up, that is the reward of the cell above s, a map
    shifted by one row."""
    grid, expert, irl, w = _projection_on(24, (0, 2, 10, 20), seed=0)
    eye = np.eye(grid.n_states)
    reward_fn = lambda s, a: w @ eye[grid.next_state[s, a]]  # noqa: E731 - the episode's one-liner
    shown = np.array([reward_fn(s, 0) for s in range(grid.n_states)])
    np.testing.assert_allclose(shown[5:], w[:-5])  # row r shows row r - 1
    np.testing.assert_allclose(shown[:5], w[:5])  # the top row bumps into the wall: itself
    assert shown.argmax() != grid.goal and w.argmax() == grid.goal  # the goal's reward is shown nowhere
    assert not np.allclose(shown, w)


def test_a_solver_that_reads_reward_fn_s_0_solves_the_wrong_reward():
    """The episode's IRL inner loop (`GridSolver.solve`) built its per-cell reward with reward_fn(s, 0), so every
    solve optimised the map shifted by one row. Solved for that map, the recovered reward's policy is no longer an
    expert policy, while solved for w itself (as the lesson's solver does) it is, in every state."""
    for seed in (0, 1, 2):
        grid, expert, irl, w = _projection_on(24, (0, 2, 10, 20), seed=seed)
        eye = np.eye(grid.n_states)
        shifted = np.array([w @ eye[grid.next_state[s, 0]] for s in range(grid.n_states)])
        optimal, non_goal = recap.optimal_action_sets(expert.q), np.arange(grid.n_states) != grid.goal
        right = grid.value_iteration(0.9, reward=w).policy
        wrong = grid.value_iteration(0.9, reward=shifted).policy
        assert recap.states_matching(optimal, right, non_goal) == non_goal.sum(), seed
        assert recap.states_matching(optimal, wrong, non_goal) < non_goal.sum(), seed


def _first_and_last_optimal_actions(optimal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Two deterministic optimal policies: in each state the lowest and the highest optimal action."""
    n_actions = optimal.shape[1]
    return optimal.argmax(1), n_actions - 1 - optimal[:, ::-1].argmax(1)


def test_array_equal_of_argmax_policies_breaks_on_ties_and_the_course_check_does_not():
    """The episode judged "the same policy as the expert" by np.array_equal of two argmax tables. The grid is
    full of ties ((0, 0): down and right are both optimal), so two optimal policies that differ only in how they
    break ties are called different. The course's check (`recap.optimal_action_sets` + `states_matching`) asks
    that each action be one of the optimal ones, the set `recap.tie_uniform_expert` spreads its mass over."""
    grid = GridWorld()
    expert = grid.value_iteration(0.9)
    optimal, non_goal = recap.optimal_action_sets(expert.q), np.arange(grid.n_states) != grid.goal
    first, last = _first_and_last_optimal_actions(optimal)
    tied = optimal.sum(1) > 1
    assert tied[non_goal].any()
    np.testing.assert_array_equal(first != last, tied)  # they differ exactly where there is a tie
    assert not np.array_equal(first, last)
    for policy in (first, last):
        assert recap.states_matching(optimal, policy, non_goal) == non_goal.sum()
        assert (recap.tie_uniform_expert(grid)[np.arange(grid.n_states), policy] > 0).all()
    # The real case: the recovered reward's greedy policy is an expert policy, yet not array_equal to expert.policy.
    _, _, _, w = _projection_on(24, (0, 2, 10, 20), seed=0)
    greedy = grid.value_iteration(0.9, reward=w).policy
    assert recap.states_matching(optimal, greedy, non_goal) == non_goal.sum()
    assert not np.array_equal(greedy, expert.policy)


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


def _visitation_by_matrix_powers(next_state: np.ndarray, pi: np.ndarray, start: np.ndarray, horizon: int):
    """sum_(t=1..H) start P^t with P[s, s'] = sum_a pi(a | s) 1[next(s, a) = s']: the same quantity as
    `state_visitation`, written as a Markov chain."""
    n_states, n_actions = next_state.shape
    P = np.zeros((n_states, n_states))
    for s in range(n_states):
        for a in range(n_actions):
            P[s, next_state[s, a]] += pi[s, a]
    d, total = np.asarray(start, dtype=np.float64), np.zeros(n_states)
    for _ in range(horizon):
        d = d @ P
        total += d
    return total


def test_maxent_round_uses_the_soft_optimal_visitation_not_the_greedy_one():
    """The episode's MaxEnt solution took D_theta from the *greedy* policy of the current reward. MaxEnt's gradient
    needs the soft-optimal one, pi(a | s) = exp(Q(s, a) - V(s)) with V = log sum_a exp Q. Here it is recomputed
    independently (torch's logsumexp, a transition matrix) on a 3x3 grid and compared with what `maxent_train`
    hands to `MaxEntIRL.update`; the greedy policy's visitation is measurably different."""
    grid, gamma, horizon = GridWorld(size=3), 0.9, 6
    start = np.full(grid.n_states, 1.0 / grid.n_states)
    irl = MaxEntIRL(MaxEntIRLConfig(feature_dim=grid.n_states, hidden=(), lr=0.1, seed=0))
    with torch.no_grad():
        reward = irl.reward(torch.eye(grid.n_states)).double()
    seen = []
    update = irl.update
    irl.update = lambda e, p, ew, pw: seen.append(pw.double().numpy()) or update(e, p, ew, pw)
    d_expert = state_visitation(grid.next_state, recap.tie_uniform_expert(grid, gamma), start, horizon)
    recap.maxent_train(irl, grid, d_expert, start, np.ones(grid.n_states, bool), rounds=1, gamma=gamma,
                       horizon=horizon)
    ns = torch.as_tensor(grid.next_state)
    v = torch.zeros(grid.n_states, dtype=torch.float64)
    for _ in range(2000):  # soft Bellman backup to its fixed point (gamma^2000 is nothing)
        v = torch.logsumexp(reward[ns] + gamma * v[ns], dim=1)
    q = reward[ns] + gamma * v[ns]
    soft_pi = torch.softmax(q, dim=1).numpy()
    d_soft = _visitation_by_matrix_powers(grid.next_state, soft_pi, start, horizon)
    greedy = grid.value_iteration(gamma, reward=reward.numpy()).policy
    d_greedy = _visitation_by_matrix_powers(grid.next_state, np.eye(4)[greedy], start, horizon)
    assert len(seen) == 1
    np.testing.assert_allclose(seen[0], d_soft, rtol=1e-5, atol=1e-6)  # float32 weights
    assert np.abs(d_greedy - d_soft).max() > 100 * np.abs(seen[0] - d_soft).max()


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
    assert recap.spearman(np.array([1, 2, 3]), np.array([10, 20, 30])) == 1.0
    assert recap.pearson(np.ones(3), np.arange(3)) == 0.0  # constant: no correlation, not nan
    assert abs(recap.mean_pairwise_corr(np.array([[1, 2, 3], [2, 4, 6], [3, 2, 1.0]])) + 1 / 3) < 1e-12
