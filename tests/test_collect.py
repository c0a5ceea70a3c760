import numpy as np
import pytest

from offline_rl.collect import collect, collect_dataset


@pytest.mark.parametrize("fraction", [0.7, 0.3])
def test_random_fraction_matches_setting_within_sampling_error(fraction):
    c = collect("CartPole-v1", episodes=40, random_fraction=fraction, seed=1)
    n = len(c.random_mask)
    se = np.sqrt(fraction * (1 - fraction) / n)
    assert abs(c.random_mask.mean() - fraction) < 4 * se, (c.random_mask.mean(), n)


def test_collection_is_reproducible_by_seed():
    a = collect("CartPole-v1", episodes=5, seed=3)
    b = collect("CartPole-v1", episodes=5, seed=3)
    c = collect("CartPole-v1", episodes=5, seed=4)
    for x, y in zip(a.episodes, b.episodes):
        np.testing.assert_array_equal(x["actions"], y["actions"])
        np.testing.assert_array_equal(x["observations"], y["observations"])
    assert any(len(x["actions"]) != len(y["actions"]) or (x["actions"] != y["actions"]).any()
               for x, y in zip(a.episodes, c.episodes))


def test_heuristic_beats_random_and_mixture_sits_between():
    r = {p: collect("CartPole-v1", episodes=20, policy=p, seed=0).returns.mean()
         for p in ("random", "mixed", "heuristic")}
    assert r["random"] < r["mixed"] < r["heuristic"]


def test_gridworld_dataset_has_terminal_goal_transitions():
    ds = collect_dataset("offline_rl/GridWorld-v0", episodes=20, seed=0)
    assert ds.discrete and ds.n_actions == 4 and ds.obs_dim == 25
    ends = ds.terminations.bool()
    assert ends.sum() > 0 and (ds.next_observations[ends].argmax(1) == 24).all()


def test_bad_policy_name_is_a_clear_error():
    with pytest.raises(ValueError, match="unknown behaviour policy"):
        collect("CartPole-v1", episodes=1, policy="expert")


def test_misleading_policy_makes_the_wrong_action_the_most_frequent_one():
    """--policy misleading: the heuristic's opposite in `wrong_fraction` of the steps, the heuristic otherwise,
    so argmax imitation (what BC copies) is the opposite of the heuristic while the good action stays common."""
    from offline_rl.collect import cartpole_heuristic

    c = collect("CartPole-v1", episodes=60, policy="misleading", wrong_fraction=0.6, seed=2)
    n = len(c.random_mask)
    assert abs(c.random_mask.mean() - 0.6) < 4 * np.sqrt(0.6 * 0.4 / n), (c.random_mask.mean(), n)
    obs = np.concatenate([e["observations"][:-1] for e in c.episodes])
    actions = np.concatenate([e["actions"] for e in c.episodes])
    good = np.array([cartpole_heuristic(o, None) for o in obs])
    np.testing.assert_array_equal(actions == good, ~c.random_mask)  # a step is wrong exactly where it is marked
    assert c.returns.mean() < collect("CartPole-v1", episodes=60, policy="random", seed=2).returns.mean()
    ds = collect_dataset("CartPole-v1", episodes=3, policy="misleading", wrong_fraction=0.7, seed=0)
    assert ds.metadata["behaviour_policy"] == "misleading" and ds.metadata["wrong_fraction"] == 0.7
    with pytest.raises(ValueError, match="opposite action"):
        collect("offline_rl/GridWorld-v0", episodes=1, policy="misleading")
