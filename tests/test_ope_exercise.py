"""Exercise 4 (FQE's target): the check passes the solution, names each planted mistake, and the experiment runs."""

from __future__ import annotations

import importlib.util
import itertools
from types import SimpleNamespace

import pytest
import torch

from offline_rl import course
from offline_rl.course.checks import ex4
from offline_rl.course.exercise_runs import ex4 as experiment

SOLUTION = course.REPO_ROOT / "solutions" / "ex4_fqe_target.py"
EXERCISE = course.REPO_ROOT / "exercises" / "ex4_fqe_target.py"


def _load(path, name):
    spec = importlib.util.spec_from_file_location(name, path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def solution():
    return _load(SOLUTION, "solution_ex4_test")


def _expected(q, pi, r, d, gamma):
    return r + gamma * (1 - d) * (pi * q).sum(-1)


# Each planted mistake: (the learner's function, a phrase its message must contain).
MISTAKES = {
    "logged next action": (lambda q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards,
                           terminations, gamma: rewards + gamma * (1 - terminations) * q_next_target.gather(
                               1, next_logged_actions.view(-1, 1)).squeeze(1), "the value of the behaviour policy"),
    "max over actions": (lambda q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards,
                         terminations, gamma: rewards + gamma * (1 - terminations) * q_next_target.max(-1).values,
                         "Q-learning"),
    "no terminal mask": (lambda q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards,
                         terminations, gamma: rewards + gamma * (next_policy_probs * q_next_target).sum(-1),
                         "no terminal mask"),
    "no target network": (lambda q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards,
                          terminations, gamma: _expected(q_next_online, next_policy_probs, rewards, terminations,
                                                         gamma), "no target network"),
    "max and online": (lambda q_next_online, q_next_target, next_policy_probs, next_logged_actions, rewards,
                       terminations, gamma: rewards + gamma * (1 - terminations) * q_next_online.max(-1).values,
                       "Q-learning's target, the value of the greedy policy of Q itself, not of pi (and offline the "
                       "max picks the actions the log lacks); average over pi(a' | s') instead; and it reads Q(s', .) "
                       "from the network being trained"),
}


@pytest.mark.parametrize("mistake", list(MISTAKES))
def test_the_check_names_each_planted_mistake(mistake, solution):
    fn, phrase = MISTAKES[mistake]
    result = ex4.check(SimpleNamespace(fqe_target=fn), solution)
    assert not result.ok
    name, ok, why = result.items[0]
    assert not ok and phrase in why, why
    assert "run once the target holds" in result.report()  # no end-to-end run on a wrong target


def test_the_check_passes_the_solution_end_to_end(solution):
    result = ex4.check(solution, solution)
    assert result.ok, result.report()
    assert "the solution's estimates" in result.items[2][0]
    if ex4.RECORD.exists():  # the recorded full run, once the answer holds
        assert result.items[3][0] == "the solution's full run, for comparison" and "heuristic" in result.items[3][2]


def test_the_stub_is_named_a_stub(solution):
    result = ex4.check(_load(EXERCISE, "learner_ex4_test"), solution)
    assert not result.ok and "still a stub" in result.items[0][2]


def test_every_planted_variant_gives_its_own_numbers_on_the_hand_batch():
    t = ex4._tensors(ex4.HAND)
    targets = ex4.variants(t, ex4.HAND_GAMMA)
    for (a, ya), (b, yb) in itertools.combinations(targets.items(), 2):
        assert not torch.allclose(ya, yb, atol=0.05), (a, b)  # so the diagnosis is never ambiguous
    right = targets[("expectation", "target", True)]
    assert torch.allclose(right, _expected(t["q_next_target"], t["next_policy_probs"], t["rewards"],
                                           t["terminations"], ex4.HAND_GAMMA))


def test_the_experiments_online_values_are_discounted_returns():
    values = experiment.online_values(experiment.policies()["random"], episodes=3, seed=0)
    gamma = experiment.GAMMA
    assert 0 < values["discounted_return"] <= min(values["return"], 1 / (1 - gamma))  # reward 1 per step
    probs = experiment.policies()["behaviour"].probs(torch.tensor([[0.0, 0.0, 0.1, 0.0], [0.0, 0.0, -0.1, 0.0]]))
    assert torch.allclose(probs, torch.tensor([[0.35, 0.65], [0.65, 0.35]]))  # the log's 70/30 behaviour
