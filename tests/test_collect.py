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
