"""The REINFORCE expert trainer: it improves CartPole quickly, repeats with its seed, and caches."""

import numpy as np

from offline_rl.algos.reinforce import Reinforce, ReinforceConfig, cached_expert, load_expert, save_expert


def test_reinforce_improves_cartpole_within_a_small_budget():
    res = Reinforce(ReinforceConfig(seed=0, max_iterations=20, check_from=1e9)).train()
    r = np.array(res.batch_returns)
    assert len(r) == 20
    assert r[-3:].mean() > 2 * r[:3].mean() and r[-3:].mean() > 50, r.round(1)  # ~23 -> ~70 at seed 0


def test_reinforce_is_repeatable_by_seed():
    a = Reinforce(ReinforceConfig(seed=3, max_iterations=4, check_from=1e9)).train()
    b = Reinforce(ReinforceConfig(seed=3, max_iterations=4, check_from=1e9)).train()
    c = Reinforce(ReinforceConfig(seed=4, max_iterations=4, check_from=1e9)).train()
    assert a.batch_returns == b.batch_returns
    assert a.batch_returns != c.batch_returns


def test_expert_save_load_and_cache(tmp_path):
    cfg = dict(max_iterations=3, check_from=1e9, seed=1)
    res, trained = cached_expert(tmp_path / "e.pt", **cfg)
    assert trained and (tmp_path / "e.pt").exists()
    again, trained_again = cached_expert(tmp_path / "e.pt", **cfg)
    assert not trained_again
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    np.testing.assert_array_equal(res.policy().act(obs), again.policy().act(obs))
    _, retrained = cached_expert(tmp_path / "e.pt", **{**cfg, "max_iterations": 2})  # another config
    assert retrained
    save_expert(res, tmp_path / "f.pt")
    assert load_expert(tmp_path / "f.pt").config == res.config
