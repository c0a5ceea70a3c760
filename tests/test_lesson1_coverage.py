"""Lesson 1's gridworld experiment (the mechanism alone): its exact Q*, its two versions of one log, its in-sample max
and its error measures, read from the lesson file and run here without running the lesson (its quick run is
tests/test_lessons_1_3.py's; whether its claims hold is the record's to say, bench/results/lesson_01_summary.json)."""

from __future__ import annotations

import ast
import types
from pathlib import Path

import numpy as np
import pytest
import torch

from offline_rl.algos.naive_dqn import td_target

LESSON = Path(__file__).resolve().parent.parent / "lessons" / "01_distribution_shift.py"
# The lesson's definitions this test needs: its gridworld, Q*, the log and its fitting and measuring functions.
NAMES = {"GRID", "GRID_GAMMA", "Q_STAR", "GRID_EPISODES", "RARE_PROBABILITY", "GRID_STEPS", "GRID_TAU", "GridLog",
         "grid_log", "main_actions_only", "logged_actions", "grid_features", "in_sample_next_values", "fit_grid_q",
         "q_errors"}


def _defined_names(node: ast.stmt) -> set[str]:
    if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
        return {node.name}
    if isinstance(node, ast.Assign):
        return {t.id for t in node.targets if isinstance(t, ast.Name)}
    return set()


@pytest.fixture(scope="module")
def lesson():
    """The lesson's imports and the definitions in NAMES, executed on their own (a quick budget's constants)."""
    tree = ast.parse(LESSON.read_text())
    keep = [n for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom)) or _defined_names(n) & NAMES]
    found = set().union(*(_defined_names(n) for n in keep))
    assert NAMES <= found, f"lesson 1 no longer defines {sorted(NAMES - found)}"
    namespace = {"__name__": "lesson1_grid", "args": types.SimpleNamespace(quick=True)}
    exec(compile(ast.Module(body=keep, type_ignores=[]), str(LESSON), "exec"), namespace)  # noqa: S102
    return types.SimpleNamespace(**{k: namespace[k] for k in NAMES})


def test_value_iteration_gives_the_known_q_star(lesson):
    """Q*(s, a) = gamma^(moves from s'(s, a) to the goal): landing on the goal pays 1, each further move costs a
    factor gamma; the goal itself is absorbing (0)."""
    grid, gamma = lesson.GRID, lesson.GRID_GAMMA
    distance = grid.manhattan_to_goal()  # no walls inside the grid: the shortest path is the Manhattan distance
    expected = gamma ** distance[grid.next_state].astype(np.float64)
    expected[grid.goal] = 0.0
    np.testing.assert_allclose(lesson.Q_STAR, expected, rtol=0, atol=1e-9)
    assert grid.goal == 24 and lesson.Q_STAR.shape == (49, 4)


def test_the_log_follows_the_grid_and_its_main_action_is_optimal(lesson):
    log = lesson.grid_log(seed=3, episodes=60)
    s_next, r = lesson.GRID.step(log.states, log.actions)
    np.testing.assert_array_equal(log.next_states, s_next)
    np.testing.assert_array_equal(log.rewards, r)
    np.testing.assert_array_equal(log.terminals, (log.next_states == lesson.GRID.goal).astype(float))
    assert not (log.states == lesson.GRID.goal).any()  # an episode ends on reaching the goal
    cells = np.flatnonzero(np.arange(lesson.GRID.n_states) != lesson.GRID.goal)
    best = lesson.Q_STAR[cells].max(axis=1)
    np.testing.assert_allclose(lesson.Q_STAR[cells, log.main_action[cells]], best)
    rare_share = float(np.mean(log.actions != log.main_action[log.states]))
    assert 0.1 < rare_share < 0.5  # about RARE_PROBABILITY = 0.3: the rare actions are in the log


def test_the_two_versions_hold_the_same_transitions_except_the_removed_ones(lesson):
    log = lesson.grid_log(seed=0, episodes=80)
    narrow = lesson.main_actions_only(log)
    main_rows = log.actions == log.main_action[log.states]
    assert 0 < len(narrow.states) == int(main_rows.sum()) < len(log.states)
    for field in ("states", "actions", "rewards", "next_states", "terminals"):  # the kept rows, in their order
        np.testing.assert_array_equal(getattr(narrow, field), getattr(log, field)[main_rows])
    np.testing.assert_array_equal(narrow.main_action, log.main_action)
    logged = lesson.logged_actions(narrow)
    assert (logged.sum(axis=1) <= 1).all()  # one action per cell is left ...
    visited = np.unique(narrow.states)
    np.testing.assert_array_equal(logged[visited].argmax(axis=1), log.main_action[visited])  # ... the main one
    assert lesson.logged_actions(log).sum() > logged.sum()


def test_the_in_sample_max_uses_only_the_logged_actions(lesson):
    q_next = torch.tensor([[1.0, 50.0, 2.0, -3.0],  # s' where the data took actions 0 and 2; 1 has a huge value
                           [7.0, 8.0, 9.0, 10.0]])  # s' = the goal: the data took nothing there
    logged_next = torch.tensor([[True, False, True, False], [False, False, False, False]])
    rewards, terminals = torch.tensor([0.0, 1.0]), torch.tensor([0.0, 1.0])
    masked = lesson.in_sample_next_values(q_next, logged_next)
    y = td_target(masked, rewards, terminals, 0.9)
    torch.testing.assert_close(y, torch.tensor([0.9 * 2.0, 1.0]))  # max over {0, 2}; no NaN at the goal
    y_full = td_target(q_next, rewards, terminals, 0.9)
    torch.testing.assert_close(y_full, torch.tensor([0.9 * 50.0, 1.0]))  # the usual max takes the unseen action


def test_the_in_sample_fit_refuses_a_cell_the_log_reaches_but_never_acts_in(lesson):
    log = lesson.grid_log(seed=1, episodes=40)
    cell = int(log.next_states[log.terminals == 0][0])
    cut = log.keep(log.states != cell)  # the log still steps into `cell`, and takes no action there
    with pytest.raises(ValueError, match="in-sample max is undefined"):
        lesson.fit_grid_q(cut, seed=0, steps=1, in_sample=True)
    q = lesson.fit_grid_q(cut, seed=0, steps=2, in_sample=False)  # the usual max needs no action there
    assert q.shape == (lesson.GRID.n_states, lesson.GRID.n_actions) and np.isfinite(q).all()


def test_q_errors_measure_against_q_star(lesson):
    log = lesson.grid_log(seed=2, episodes=80)
    exact = lesson.q_errors(lesson.Q_STAR.copy(), log)
    assert exact == {"over_estimation_data": 0.0, "abs_error_data": 0.0, "over_estimation_unseen": 0.0,
                     "abs_error_unseen": 0.0, "greedy_worse": 0.0}
    cells = np.flatnonzero(np.arange(lesson.GRID.n_states) != lesson.GRID.goal)
    unseen = ~lesson.logged_actions(lesson.main_actions_only(log))
    unseen[lesson.GRID.goal] = False
    q = lesson.Q_STAR.copy()
    q[cells, log.main_action[cells]] += 0.25  # every main action over-estimated by 0.25
    shifted = lesson.q_errors(q, log)
    assert shifted["over_estimation_data"] == pytest.approx(0.25)
    # a cell this short log never visited has its main action unseen too: only those count at the unseen actions
    never_visited = unseen[cells, log.main_action[cells]].sum()
    assert shifted["abs_error_unseen"] == pytest.approx(0.25 * never_visited / unseen.sum())
    q = lesson.Q_STAR.copy()
    worse = (lesson.Q_STAR[cells] < lesson.Q_STAR[cells].max(axis=1, keepdims=True) - 1e-9)
    first_cell = cells[worse.any(axis=1)][0]
    bad_action = int(np.flatnonzero(worse[list(cells).index(first_cell)])[0])
    q[first_cell, bad_action] = 5.0  # one cell's greedy choice moved onto a worse action
    moved = lesson.q_errors(q, log)
    assert moved["greedy_worse"] == pytest.approx(1 / len(cells)) and moved["abs_error_data"] == 0.0
    assert unseen[first_cell, bad_action]  # a worse action is never the main one
    assert moved["abs_error_unseen"] == pytest.approx((5.0 - lesson.Q_STAR[first_cell, bad_action]) / unseen.sum())
