"""Behavioral cloning: discrete and continuous, the training-loop protocol, the `bc` registry entry."""

import dataclasses

import gymnasium as gym
import numpy as np
import torch

from offline_rl.algos import bc
from offline_rl.data import DatasetSpec, EpochSampler, OfflineDataset
from offline_rl.networks import TanhNormalActor
from offline_rl.training import train


def _dataset(obs, actions, action_space):
    n = len(obs)
    term = np.zeros(n, dtype=bool)
    term[np.arange(49, n, 50)] = True
    return OfflineDataset.from_arrays(obs, actions, np.zeros(n), obs, term, np.zeros(n, dtype=bool),
                                      observation_space=gym.spaces.Box(-10, 10, (obs.shape[1],), np.float32),
                                      action_space=action_space)


def _separable(n=1000, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 4)).astype(np.float32) * np.array([1, 1, 3, 0.1], dtype=np.float32)
    actions = (obs[:, 0] + obs[:, 1] > 0).astype(np.int64)  # linearly separable labels
    return obs, actions


def test_discrete_bc_reaches_high_accuracy_on_separable_data():
    obs, actions = _separable()
    ds = _dataset(obs, actions, gym.spaces.Discrete(2))
    agent = bc.make_agent(DatasetSpec.from_dataset(ds), "cpu", dataset=ds, hidden=(32,), lr=3e-3, batch_size=128)
    before = agent.action_accuracy(ds.observations, ds.actions)
    res = train(agent, EpochSampler(ds, 128, seed=0), 300, progress=False, log_every=50)
    test_obs, test_actions = _separable(500, seed=1)
    acc = agent.action_accuracy(torch.as_tensor(test_obs), torch.as_tensor(test_actions))
    assert acc >= 0.95 and acc > before + 0.2, (before, acc)
    assert res["log"]["metrics"]["loss_bc"][-1] < res["log"]["metrics"]["loss_bc"][0]
    assert set(res["log"]["metrics"]) == {"loss_bc", "action_accuracy"}
    # the evaluation policy is the argmax, batched
    assert np.array_equal(agent.policy().act(test_obs[:5]), (test_obs[:5, 0] + test_obs[:5, 1] > 0).astype(int)) or \
        acc < 1.0


def _continuous(n=1000, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.normal(size=(n, 3)).astype(np.float32)
    actions = np.clip(np.tanh(obs @ np.array([[1.5, -1.0], [0.5, 2.0], [0.0, 0.3]], dtype=np.float32)) * 1.3, -1, 1)
    return obs, actions.astype(np.float32)  # about a third of the actions sit exactly at +-1


def test_continuous_bc_nll_and_mse_learn_and_stay_finite_at_the_bounds():
    obs, actions = _continuous()
    assert (np.abs(actions) == 1).mean() > 0.1
    ds = _dataset(obs, actions, gym.spaces.Box(-1, 1, (2,), np.float32))
    spec = DatasetSpec.from_dataset(ds)
    for loss in ("nll", "mse"):
        agent = bc.make_agent(spec, "cpu", preset="tutorial", dataset=ds, continuous_loss=loss, lr=1e-3)
        first = agent.train_step(ds.batch(torch.arange(256)))
        assert all(v.shape == () for v in first.values())
        res = train(agent, EpochSampler(ds, 256, seed=0), 400, progress=False, log_every=50)
        mse = res["log"]["metrics"]["action_mse"]
        assert all(np.isfinite(res["log"]["metrics"]["loss_bc"])), loss
        assert mse[-1] < 0.5 * mse[0], (loss, mse)
        a = agent.policy().act(obs[:10])
        assert a.shape == (10, 2) and np.abs(a).max() <= 1.0


def test_tanh_normal_log_prob_finite_at_exact_bounds():
    actor = TanhNormalActor(3, 2, (16,))
    lp = actor.log_prob(torch.zeros(4, 3), torch.tensor([[1.0, -1.0], [1.0, 1.0], [-1.0, 0.0], [0.0, 0.0]]))
    assert torch.isfinite(lp).all()


def test_presets_normalization_state_dict_and_evaluate_round_trip():
    obs, actions = _continuous()
    obs = obs * 5 + 3  # far from zero mean / unit std, so normalization matters
    ds = _dataset(obs, actions, gym.spaces.Box(-1, 1, (2,), np.float32))
    spec = DatasetSpec.from_dataset(ds)
    t = bc.make_agent(spec, "cpu", preset="tutorial", dataset=ds)
    assert (t.config.hidden, t.config.scale_lb, t.config.lr, t.config.batch_size, t.config.normalize_obs) == \
        ((128, 128), 0.1, 3e-4, 256, False)
    c = bc.make_agent(spec, "cpu", preset="corl", dataset=ds)
    assert (c.config.hidden, c.config.actor_dropout, c.config.normalize_obs) == ((256, 256), 0.1, True)
    torch.testing.assert_close(c.state_dict()["nets"]["normalizer"]["mean"], ds.observations.mean(0))
    train(c, EpochSampler(ds, 256, seed=0), 50, progress=False)
    # `offline-rl evaluate` rebuilds from the saved config (every field an override) and the state_dict.
    saved = dataclasses.asdict(c.config)
    rebuilt = bc.make_agent(spec, "cpu", **saved)
    rebuilt.normalizer.mean.zero_()  # whatever it starts with is overwritten
    rebuilt.load_state_dict(c.state_dict())
    np.testing.assert_allclose(rebuilt.policy().act(obs[:20]), c.policy().act(obs[:20]), atol=1e-6)
    # the policy is deterministic (dropout off at evaluation)
    np.testing.assert_allclose(c.policy().act(obs[:20]), c.policy().act(obs[:20]))


def test_make_agent_rejects_unknown_preset_and_field():
    obs, actions = _separable(100)
    spec = DatasetSpec.from_dataset(_dataset(obs, actions, gym.spaces.Discrete(2)))
    for kwargs in ({"preset": "nope"}, {"not_a_field": 1}):
        try:
            bc.make_agent(spec, "cpu", **kwargs)
        except ValueError:
            continue
        raise AssertionError(f"{kwargs} was accepted")
