"""The CartPole course helpers of lessons 1-2 and exercises 1-2: the narrow data, action coverage, jobs."""

import numpy as np
import pytest
import torch

from offline_rl.collect import cartpole_heuristic
from offline_rl.course import cartpole


def test_vectorized_heuristics_agree_with_the_collector():
    obs = np.random.default_rng(0).normal(scale=0.2, size=(500, 4)).astype(np.float32)
    for name, scalar in (("mixed", cartpole_heuristic), ("weak", cartpole.weak_heuristic)):
        np.testing.assert_array_equal(cartpole.HEURISTIC_ACTIONS[name](obs).astype(int),
                                      [scalar(o, None) for o in obs])


def test_misleading_data_takes_the_bad_action_most_often_and_coverage_says_so():
    """The misleading data's most frequent action (behaviour_actions) is the good heuristic's opposite, taken in
    about 60% of the steps; action_coverage's "rare" action is then the good one, with probability 0.4."""
    ds = cartpole.dataset(seed=0, episodes=20, behaviour="misleading")
    obs = ds.observations.cpu().numpy()
    good = np.array([cartpole_heuristic(o, None) for o in obs])
    frequent = cartpole.behaviour_actions(ds).numpy()
    assert (frequent == 1 - good).all()
    share = float((ds.actions.cpu().numpy() == frequent).mean())
    assert 0.55 < share < 0.66, share  # WRONG_FRACTION = 0.6 in expectation
    cov = cartpole.action_coverage(torch.zeros(len(ds), 2), ds)
    assert cov["behaviour_rare_probability"] == pytest.approx(1 - cartpole.WRONG_FRACTION)
    assert abs(cov["data_rare_fraction"] - (1 - share)) < 1e-9


@pytest.fixture(scope="module")
def narrow():
    return cartpole.dataset(seed=0, episodes=3, random_fraction=0.1)


def test_narrow_data_rarely_takes_the_other_action(narrow):
    h = cartpole.behaviour_actions(narrow)
    rare = float((narrow.actions != h).float().mean())
    assert 0.02 < rare < 0.09  # random_fraction / 2 = 0.05 in expectation
    broad = cartpole.dataset(seed=0, episodes=10)
    assert 0.25 < float((broad.actions != cartpole.behaviour_actions(broad)).float().mean()) < 0.45  # 0.35


def test_action_coverage_on_hand_made_q(narrow):
    h = cartpole.behaviour_actions(narrow)
    n = len(narrow)
    prefers_heuristic = torch.nn.functional.one_hot(h, 2).float() * 10.0  # Q(s, h(s)) = 10, the other 0
    c = cartpole.action_coverage(prefers_heuristic, narrow)
    assert c["greedy_rare_fraction"] == 0.0 and c["q_heuristic"] == 10.0 and c["q_rare"] == 0.0
    a = narrow.actions
    assert c["q_data"] == pytest.approx(10.0 * float((a == h).float().mean()))
    assert c["q_data"] + c["q_other"] == pytest.approx(10.0)
    assert sum(c["data_action_fraction"]) == pytest.approx(1.0)
    assert c["behaviour_rare_probability"] == pytest.approx(0.05)
    c = cartpole.action_coverage(10.0 - prefers_heuristic, narrow)  # the opposite preference
    assert c["greedy_rare_fraction"] == 1.0 and c["q_rare"] > c["q_heuristic"]
    with pytest.raises(ValueError, match="q_values must be"):
        cartpole.action_coverage(torch.zeros(n - 1, 2), narrow)


def test_run_job_reports_coverage_and_the_data(tmp_path):
    r = cartpole.run_job("cql", seed=0, steps=20, data={"episodes": 3, "random_fraction": 0.1}, batch_size=32,
                         log_every=10, eval_episodes=1)
    assert r.agent is None and r.steps == [10, 20]
    assert set(r.diagnostics) == {"coverage", "data"} and 0.0 <= r.diagnostics["coverage"]["greedy_rare_fraction"] <= 1


def test_call_file_function_runs_a_function_of_a_file(tmp_path):
    f = tmp_path / "learner.py"
    f.write_text("def double(x):\n    return 2 * x\n\nif __name__ == '__main__':\n    raise SystemExit('not run')\n")
    assert cartpole.call_file_function(str(f), "double", x=21) == 42
    with pytest.raises(AttributeError):
        cartpole.call_file_function(str(f), "triple", x=1)
