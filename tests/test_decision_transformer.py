"""The Decision Transformer: each test fails on one of the episode sketch's bugs (lesson 4's box lists them).

Sketch bug -> test: unmasked memory (future leaks) -> test_prediction_at_t_ignores_later_tokens (and
test_the_sketchs_decoder_memory_leaks_the_future: the same check catches the sketch's construction);
pred[:, :-1] vs actions[:, 1:] -> test_loss_compares_prediction_at_s_t_with_a_t and test_tiny_model_overfits;
RTG inside the window -> test_window_returns_to_go_are_suffix_sums_to_episode_end;
zero batches when the batch size exceeds the episode count -> test_batch_larger_than_the_episode_count;
MSE on discrete actions -> test_discrete_action_loss_is_the_cross_entropy_at_the_data_action_not_an_mse;
short episodes dropped -> test_short_episodes_are_sampled_left_padded; padding must not change anything ->
test_padding_gives_the_same_predictions_as_the_short_episode; constant target ->
test_target_decreases_by_the_rewards / test_target_decreases_in_evaluate.
"""

from __future__ import annotations

import dataclasses
import math

import gymnasium as gym
import numpy as np
import pytest
import torch
import torch.nn.functional as F

from offline_rl.algos import decision_transformer as dt
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.evaluation import evaluate

torch.set_num_threads(1)


def _model(discrete=True, K=5, obs_dim=3, **kw) -> dt.DecisionTransformer:
    torch.manual_seed(0)
    m = dt.DecisionTransformer(obs_dim, 1 if discrete else 2, discrete, 3 if discrete else None, embed_dim=32,
                               n_layers=2, n_heads=2, context=K, dropout=0.0, max_timestep=50, **kw)
    return m.eval()


def _inputs(B=4, K=5, obs_dim=3, discrete=True, seed=0):
    g = torch.Generator().manual_seed(seed)
    rtg = torch.rand(B, K, generator=g) * 5
    states = torch.randn(B, K, obs_dim, generator=g)
    actions = torch.randint(3, (B, K), generator=g) if discrete else torch.rand(B, K, 2, generator=g) * 2 - 1
    timesteps = torch.arange(K).repeat(B, 1) + torch.randint(10, (B, 1), generator=g)
    return rtg, states, actions, timesteps


def _dataset(lengths, obs_dim=3, seed=0, discrete=True, action_fn=None) -> OfflineDataset:
    """Episodes of random states/rewards with the given lengths (actions random or action_fn(obs))."""
    rng = np.random.default_rng(seed)
    eps = []
    for T in lengths:
        obs = rng.normal(size=(T + 1, obs_dim)).astype(np.float32)
        if action_fn is not None:
            act = action_fn(obs[:-1])
        elif discrete:
            act = rng.integers(3, size=T)
        else:
            act = rng.uniform(-1, 1, size=(T, 2)).astype(np.float32)
        term = np.zeros(T, bool)
        term[-1] = True
        eps.append({"observations": obs, "actions": act, "rewards": rng.uniform(0, 2, size=T),
                    "terminations": term, "truncations": np.zeros(T, bool)})
    obs_space = gym.spaces.Box(-np.inf, np.inf, (obs_dim,), np.float32)
    act_space = gym.spaces.Discrete(3) if discrete else gym.spaces.Box(-1, 1, (2,), np.float32)
    return OfflineDataset.from_episodes(eps, obs_space, act_space)


# ---------------------------------------------------------------------- causality
@pytest.mark.parametrize("discrete", [True, False])
def test_prediction_at_t_ignores_later_tokens(discrete):
    K = 6
    m = _model(discrete, K)
    rtg, s, a, ts = _inputs(K=K, discrete=discrete)
    base = m(rtg, s, a, ts)
    for t in range(K):
        # Change every token after s_t: a_t, and R, s, a of all later steps.
        rtg2, s2, a2 = rtg.clone(), s.clone(), a.clone()
        rtg2[:, t + 1:] += 3.0
        s2[:, t + 1:] += torch.randn_like(s2[:, t + 1:])
        a2[:, t:] = (a2[:, t:] + 1) % 3 if discrete else -a2[:, t:]
        out = m(rtg2, s2, a2, ts)
        torch.testing.assert_close(out[:, : t + 1], base[:, : t + 1], atol=1e-5, rtol=1e-5)
        if t + 1 < K:  # and the later predictions do depend on them (the test can see a leak)
            assert (out[:, t + 1:] - base[:, t + 1:]).abs().max() > 1e-4
    # The prediction at s_t does depend on R_t and s_t themselves.
    s3 = s.clone()
    s3[:, 2] += 1.0
    assert (m(rtg, s3, a, ts)[:, 2] - base[:, 2]).abs().max() > 1e-4


def _changes_before(fn, K=6, d=16) -> bool:
    """True if changing the tokens after position i changes fn's output at some position <= i."""
    torch.manual_seed(0)
    x = torch.randn(2, 3 * K, d)
    base = fn(x)
    for i in range(3 * K - 1):
        x2 = x.clone()
        x2[:, i + 1:] += torch.randn_like(x2[:, i + 1:])
        if not torch.allclose(fn(x2)[:, : i + 1], base[:, : i + 1], atol=1e-5):
            return True
    return False


def test_the_sketchs_decoder_memory_leaks_the_future():
    """The episode passed the tokens to nn.TransformerDecoder as target (causally masked) *and* memory (not
    masked): cross-attention then reads every later token. The causality check above catches it; our
    model's attention blocks pass it."""
    torch.manual_seed(0)
    d, L = 16, 18
    layer = torch.nn.TransformerDecoderLayer(d, 2, 32, dropout=0.0, batch_first=True)
    decoder = torch.nn.TransformerDecoder(layer, 1).eval()
    causal = torch.nn.Transformer.generate_square_subsequent_mask(L)
    with torch.no_grad():
        assert _changes_before(lambda x: decoder(x, x, tgt_mask=causal))  # the sketch: it leaks
        block = dt.Block(d, 2, 0.0).eval()
        mask = torch.zeros(L, L).masked_fill_(~torch.ones(L, L, dtype=torch.bool).tril(), float("-inf"))[None, None]
        assert not _changes_before(lambda x: block(x, mask))  # ours: it does not


# ---------------------------------------------------------------------- the loss's alignment
def test_loss_compares_prediction_at_s_t_with_a_t():
    ds = _dataset([12, 9])
    sampler = dt.TrajectorySampler(ds, 5, 16, 1.0, max_timestep=50, seed=0)
    batch = sampler.sample()
    # Logits that put all mass on a_t at step t: the aligned loss is ~0; the shifted one would not be.
    pred = 50.0 * F.one_hot(batch.actions, 3).float()
    assert dt.action_loss(pred, batch, discrete=True) < 1e-6
    # Against a manual per-step cross-entropy over the valid steps only.
    logits = torch.randn(16, 5, 3)
    ce = F.cross_entropy(logits[batch.mask], batch.actions[batch.mask])
    torch.testing.assert_close(dt.action_loss(logits, batch, True), ce)
    # The sketch's pred[:, :-1] vs actions[:, 1:] pairs the logits for a_t with a_{t+1}: high loss.
    shifted = F.cross_entropy(pred[:, :-1].reshape(-1, 3), batch.actions[:, 1:].reshape(-1))
    assert shifted > 1.0


def test_discrete_action_loss_is_the_cross_entropy_at_the_data_action_not_an_mse():
    """The sketch regressed discrete actions with a mean-squared error. The loss of a categorical head is
    -log softmax(logits)[a_t]: written out here on hand-built logits, against F.cross_entropy and against the
    MSE to the one-hot of a_t, which gives another number and punishes a confident, right prediction."""
    logits = torch.tensor([[[2.0, 0.0, -1.0], [0.5, 0.5, 3.0], [1.0, -2.0, 0.0]],
                           [[9.0, 9.0, 9.0], [0.0, 4.0, 1.0], [-1.0, 0.0, 2.0]]])  # (B=2, K=3, 3 actions)
    actions = torch.tensor([[0, 2, 1], [0, 1, 2]])
    mask = torch.tensor([[True, True, True], [False, True, True]])  # the first step of window 2 is padding
    batch = dt.TrajectoryBatch(returns_to_go=torch.zeros(2, 3), states=torch.zeros(2, 3, 1), actions=actions,
                               timesteps=torch.zeros(2, 3, dtype=torch.long), mask=mask)
    by_hand = [-(float(logits[b, k, actions[b, k]]) - math.log(sum(math.exp(float(x)) for x in logits[b, k])))
               for b in range(2) for k in range(3) if mask[b, k]]
    loss = dt.action_loss(logits, batch, discrete=True)
    assert loss.item() == pytest.approx(sum(by_hand) / len(by_hand), rel=1e-6)
    torch.testing.assert_close(loss, F.cross_entropy(logits[mask], actions[mask]))
    mse_one_hot = (logits[mask] - F.one_hot(actions[mask], 3).float()).pow(2).mean()
    assert abs(mse_one_hot.item() - loss.item()) > 0.1 * loss.item()
    # Raising the right logit lowers the cross-entropy; the MSE to the one-hot rises as the logit passes 1.
    confident = logits.clone()
    confident[0, 0, 0] += 5.0  # step (0, 0): the data's action 0 already had the largest logit
    assert dt.action_loss(confident, batch, True) < loss
    assert (confident[mask] - F.one_hot(actions[mask], 3).float()).pow(2).mean() > mse_one_hot


def test_tiny_model_overfits_a_tiny_dataset():
    """a_t depends on s_t only; a model reading a_t at s_t can fit it, one predicting a_{t+1} cannot."""
    ds = _dataset([8, 8, 6, 10], action_fn=lambda o: (o[:, 0] > 0).astype(np.int64) + (o[:, 1] > 0.5))
    spec = DatasetSpec.from_dataset(ds)
    torch.manual_seed(0)
    agent = dt.make_agent(spec, "cpu", preset="tiny", lr=3e-3, batch_size=32, context=4, precision="fp32")
    sampler = dt.make_sampler(ds, agent, seed=0)
    for _ in range(400):
        m = agent.train_step(sampler.sample())
    assert float(m["loss_action"]) < 0.05, float(m["loss_action"])
    assert float(m["action_accuracy"]) == 1.0


# ---------------------------------------------------------------------- trajectory windows
def test_window_returns_to_go_are_suffix_sums_to_episode_end():
    ds = _dataset([30, 7, 25])
    scale = 10.0
    sampler = dt.TrajectorySampler(ds, 6, 64, scale, max_timestep=50, seed=1)
    rewards = ds.rewards.double().numpy()
    starts, lengths = ds.episode_starts.numpy(), ds.episode_lengths.numpy()
    end = torch.arange(len(ds))
    batch = sampler.window(end)
    for i in range(len(ds)):
        e = int(ds.episode_ids[i])
        ep_end = starts[e] + lengths[e]
        for k in range(6):
            j = i - 5 + k
            if j < starts[e]:
                assert not batch.mask[i, k] and batch.returns_to_go[i, k] == 0
            else:
                assert batch.mask[i, k]
                # to the end of the *episode*, not of the window (the window ends at i)
                assert batch.returns_to_go[i, k].item() * scale == pytest.approx(rewards[j:ep_end].sum(), rel=1e-5)
                assert batch.timesteps[i, k] == j - starts[e]


def test_short_episodes_are_sampled_left_padded():
    ds = _dataset([3, 40])  # the first episode is shorter than the context
    K = 10
    sampler = dt.TrajectorySampler(ds, K, 4300, 1.0, max_timestep=50, seed=0)
    # The windows ending at the short episode's steps: left-padded, its states right-aligned.
    b = sampler.window(torch.arange(3))
    for t in range(3):
        assert b.mask[t].tolist() == [False] * (K - t - 1) + [True] * (t + 1)
        torch.testing.assert_close(b.states[t, K - t - 1:], sampler.states[: t + 1])
        assert (b.states[t, : K - t - 1] == 0).all()
    # Sampling reaches it: windows whose last state is one of its 3 states come up ~3/43 of the time.
    b = sampler.sample()
    last = b.states[:, -1]
    from_short = (last[:, None, :] == sampler.states[None, :3]).all(-1).any(-1).float().mean()
    assert 0.04 < from_short < 0.10, float(from_short)
    assert (b.mask.long().diff(dim=1) >= 0).all() and b.mask[:, -1].all()  # left-padding only


def test_padding_gives_the_same_predictions_as_the_short_episode():
    K, T = 8, 3
    m = _model(True, K)
    rtg, s, a, ts = _inputs(B=2, K=T)
    ts = torch.arange(T).repeat(2, 1)
    short = m(rtg, s, a, ts)  # no padding at all: a length-3 sequence
    pad = K - T
    mask = torch.cat([torch.zeros(2, pad, dtype=torch.bool), torch.ones(2, T, dtype=torch.bool)], 1)
    # Garbage in the padded slots must not matter.
    rtg_p = torch.cat([torch.randn(2, pad), rtg], 1)
    s_p = torch.cat([torch.randn(2, pad, 3), s], 1)
    a_p = torch.cat([torch.randint(3, (2, pad)), a], 1)
    ts_p = torch.cat([torch.randint(50, (2, pad)), ts], 1)
    padded = m(rtg_p, s_p, a_p, ts_p, mask)
    torch.testing.assert_close(padded[:, pad:], short, atol=1e-5, rtol=1e-5)
    assert torch.isfinite(padded).all()


def test_batch_larger_than_the_episode_count():
    """The sketch batched whole episodes (n_episodes // batch_size batches: zero for 3 episodes and batch 64).
    Windows are drawn per step, so 3 episodes fill a batch of 64 and training proceeds."""
    ds = _dataset([12, 9, 15])
    agent = dt.make_agent(DatasetSpec.from_dataset(ds), "cpu", preset="tiny", batch_size=64, precision="fp32")
    sampler = dt.make_sampler(ds, agent, seed=0)
    batch = sampler.sample()
    assert len(batch) == 64 and batch.mask.any(1).all()
    before = [p.detach().clone() for p in agent.model.parameters()]
    m = agent.train_step(batch)
    assert torch.isfinite(m["loss_action"])
    assert any(not torch.equal(a, b.detach()) for a, b in zip(before, agent.model.parameters()))


# ---------------------------------------------------------------------- acting
def _cartpole_agent(**kw):
    env = gym.make("CartPole-v1")
    spec = DatasetSpec(obs_dim=4, discrete=True, n_actions=2, action_dim=1, action_low=None, action_high=None,
                       obs_mean=[0.0] * 4, obs_std=[1.0] * 4, env_spec_json=env.spec.to_json(),
                       env_id="CartPole-v1", max_episode_steps=500, dataset_id=None, minari_path=None,
                       ref_min_score=None, ref_max_score=None, return_max=500.0, return_mean=100.0,
                       episode_length_max=500)
    torch.manual_seed(0)
    return dt.make_agent(spec, "cpu", preset="tiny", **kw), spec


def test_target_decreases_by_the_rewards():
    agent, _ = _cartpole_agent(context=4)
    pol = agent.policy(target_return=100.0)
    pol.reset(2)
    obs = np.zeros((2, 4), np.float32)
    pol.act(obs)
    pol.observe(np.array([1.0, 2.5]), np.array([False, False]))
    pol.act(obs)
    assert pol.returns_to_go[:, -1].tolist() == [99.0, 97.5]
    assert pol.returns_to_go[:, -2].tolist() == [100.0, 100.0]
    assert pol.timesteps[:, -1].tolist() == [1, 1]
    pol.observe(np.array([1.0, 1.0]), np.array([True, False]))  # env 0's episode ended
    pol.act(obs)
    assert pol.returns_to_go[:, -1].tolist() == [100.0, 96.5]
    assert pol.timesteps[:, -1].tolist() == [0, 2]
    assert pol.mask[0].tolist() == [False] * 3 + [True]  # its old history is forgotten
    assert pol.mask[1].tolist() == [False, True, True, True]
    for _ in range(5):  # only the last K steps are kept
        pol.observe(np.array([1.0, 1.0]), np.array([False, False]))
        pol.act(obs)
    assert pol.mask.all() and pol.timesteps[1].tolist() == [4, 5, 6, 7]


def test_target_decreases_in_evaluate():
    """Through the shared evaluator (SAME_STEP autoreset): R_t = target - (sum of rewards so far)."""
    agent, spec = _cartpole_agent(context=5)
    seen = []

    class Recording(dt.DTPolicy):
        def act(self, obs):
            out = super().act(obs)
            seen.append((self.returns_to_go[:, -1].clone(), self.timesteps[:, -1].clone()))
            return out

    res = evaluate(Recording(agent, 200.0), spec.make_env, episodes=4, num_envs=2, seed=0)
    rtg = torch.stack([r for r, _ in seen])
    t = torch.stack([s for _, s in seen])
    torch.testing.assert_close(rtg, 200.0 - t.float())  # CartPole pays 1 per step
    assert int((t == 0).sum()) >= 4  # every episode restarted at t = 0
    assert res.lengths.sum() > 0


# ---------------------------------------------------------------------- agent plumbing
def test_make_agent_round_trip_and_continuous_head():
    ds = _dataset([20, 15], discrete=False)
    spec = DatasetSpec.from_dataset(ds)
    agent = dt.make_agent(spec, "cpu", preset="tiny")
    assert agent.config.rtg_scale == 10.0 and agent.config.target_return == pytest.approx(spec.return_max)
    sampler = dt.make_sampler(ds, agent, seed=0)
    for _ in range(3):
        agent.train_step(sampler.sample())
    # `offline-rl evaluate` rebuilds from the saved config alone (no dataset) and loads the state dict.
    again = dt.make_agent(spec, "cpu", **dataclasses.asdict(agent.config))
    again.load_state_dict(agent.state_dict())
    obs = np.random.default_rng(0).normal(size=(3, 3)).astype(np.float32)
    p1, p2 = agent.policy(), again.policy()
    p1.reset(3)
    p2.reset(3)
    a1, a2 = p1.act(obs), p2.act(obs)
    np.testing.assert_allclose(a1, a2)
    assert a1.shape == (3, 2) and np.abs(a1).max() <= 1.0
    with pytest.raises(ValueError, match="unknown dt config field"):
        dt.make_agent(spec, "cpu", embedding=3)


def test_sampler_is_seeded_and_resumable():
    ds = _dataset([20, 15])
    mk = lambda: dt.TrajectorySampler(ds, 5, 8, 1.0, max_timestep=50, seed=3)  # noqa: E731
    s1, s2 = mk(), mk()
    s1.sample()
    state = s1.state_dict()
    b1 = s1.sample()
    s2.load_state_dict(state)
    b2 = s2.sample()
    assert torch.equal(b1.states, b2.states) and torch.equal(b1.actions, b2.actions)


# ---------------------------------------------------------------------- plain construction
def test_plain_constructor_trains_and_acts_like_from_spec():
    """Built from plain sizes (the episode's usage) or from a dataset spec: the same model and losses."""
    ds = _dataset([20, 15, 9])
    spec = DatasetSpec.from_dataset(ds)
    torch.manual_seed(0)
    plain = dt.DecisionTransformerAgent(obs_dim=3, n_actions=3, obs_mean=spec.obs_mean, obs_std=spec.obs_std,
                                        target_return=spec.return_max, max_timestep=spec.episode_length_max,
                                        **dt.PRESETS["tiny"])
    torch.manual_seed(0)
    from_spec = dt.DecisionTransformerAgent.from_spec(spec, preset_config := dt.DTConfig(**dt.PRESETS["tiny"]))
    assert plain.config == from_spec.config and preset_config.rtg_scale is None  # the caller's config is not mutated
    batch = dt.make_sampler(ds, plain, seed=0).sample()
    (l1, m1), (l2, _) = plain.loss(batch), from_spec.loss(batch)
    torch.testing.assert_close(l1, l2)
    assert set(m1) == {"loss_action", "action_accuracy"} and l1.requires_grad
    # One normalizer: the loss and the policy both read agent.normalizer.
    assert torch.allclose(plain.normalizer.mean, ds.observations.mean(0))
    pol = plain.policy()
    pol.reset(2)
    pol.act(np.ones((2, 3), np.float32))
    torch.testing.assert_close(pol.states[:, -1], plain.normalizer(torch.ones(2, 3)))
    # Without data: identity normalizer, rtg_scale from the target, and a clear error without a target.
    bare = dt.DecisionTransformerAgent(obs_dim=4, n_actions=2, embed_dim=32, n_layers=1, n_heads=2)
    x = torch.randn(2, 4)
    assert torch.equal(bare.normalizer(x), x) and bare.config.rtg_scale == 1.0 and bare.config.max_timestep == 1000
    assert dt.DecisionTransformerAgent(obs_dim=4, n_actions=2, target_return=500).config.rtg_scale == 100.0
    with pytest.raises(ValueError, match="target_return"):
        bare.policy()
    bare.policy(target_return=100.0).act(np.zeros((1, 4), np.float32))
    cont = dt.DecisionTransformerAgent(obs_dim=5, action_dim=2, action_low=[-2.0, -2.0],
                                       action_high=[2.0, 2.0], embed_dim=32, n_layers=1, n_heads=2)
    pol = cont.policy(target_return=10.0)
    pol.reset(3)
    a = pol.act(np.zeros((3, 5), np.float32))
    assert a.shape == (3, 2) and np.abs(a).max() <= 2.0
    with pytest.raises(ValueError, match="exactly one of n_actions"):
        dt.DecisionTransformerAgent(obs_dim=4)
    with pytest.raises(ValueError, match="exactly one of n_actions"):
        dt.DecisionTransformerAgent(obs_dim=4, n_actions=2, action_dim=2)


def test_policy_uses_its_rtg_update():
    """DTPolicy.observe goes through next_return_to_go (so exercise 3 can put the learner's in its place)."""
    agent, _ = _cartpole_agent(context=4)
    pol = agent.policy(target_return=50.0)
    assert pol.rtg_update is dt.next_return_to_go
    pol.reset(2)
    pol.act(np.zeros((2, 4), np.float32))
    pol.observe(np.array([1.0, 1.0]), np.array([False, True]))
    assert pol.target.tolist() == [49.0, 50.0]
    pol.rtg_update = lambda rtg, r, d, g: rtg  # the sketch: a constant target
    pol.observe(np.array([1.0, 1.0]), np.array([False, False]))
    assert pol.target.tolist() == [49.0, 50.0]


def test_dataset_loss_is_the_objective_on_every_window_and_the_floor_is_the_behaviours_entropy():
    from offline_rl.course import cartpole

    ds = cartpole.mixed_quality_dataset(2, (1.0, 0.5), seed=0)
    lengths = ds.episode_lengths.double().numpy()
    h = np.array([np.log(2)] * 2 + [-(0.25 * np.log(0.25) + 0.75 * np.log(0.75))] * 2)  # H(f/2) per episode
    assert cartpole.mixed_quality_loss_floor(ds, 2, (1.0, 0.5)) == pytest.approx((h * lengths).sum() / lengths.sum())
    heuristic_only = cartpole.mixed_quality_dataset(1, (0.0,), seed=0)
    assert cartpole.mixed_quality_loss_floor(heuristic_only, 1, (0.0,)) == 0.0
    torch.manual_seed(0)
    agent = dt.make_agent(DatasetSpec.from_dataset(ds), "cpu", preset="tiny", dataset=ds, dropout=0.3)
    sampler = dt.make_sampler(ds, agent, seed=0)
    for _ in range(5):
        agent.train_step(sampler.sample())
    chunked = dt.dataset_loss(agent, ds, batch_size=7)  # batches of windows, weighted by their real steps
    assert agent.model.training  # left as it was
    agent.model.eval()
    with torch.no_grad():
        whole = sampler.window(torch.arange(len(ds)))
        expected = float(dt.action_loss(agent.predict(whole), whole, discrete=True))
    assert chunked == pytest.approx(expected, rel=1e-5) and dt.dataset_loss(agent, ds) == pytest.approx(chunked)
