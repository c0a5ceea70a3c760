"""Continuous IQL: the pieces against hand computations, and a short run end to end on a tiny pen dataset."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import torch

from offline_rl.algos.iql_continuous import make_agent
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.algos.protocol import trained_parameters
from offline_rl.collect import make_tiny_pen_dataset
from offline_rl.data import DatasetSpec, EpochSampler, OfflineDataset
from offline_rl.networks import TanhNormalActor


@pytest.fixture(scope="module")
def pen(tmp_path_factory):
    """A tiny pen dataset (4 episodes of 20 steps) in a private Minari folder, and its spec."""
    root = tmp_path_factory.mktemp("minari")
    make_tiny_pen_dataset("tiny/pen/noise-v0", root, episodes=4, steps=20, seed=0)
    ds = OfflineDataset.from_minari("tiny/pen/noise-v0", minari_path=root, download=False)
    return root, ds, DatasetSpec.from_dataset(ds)


def test_tanh_normal_log_prob_matches_numerical_change_of_variables():
    torch.manual_seed(0)
    actor = TanhNormalActor(3, 2, hidden=(16,), scale_lb=0.1).double()
    obs = torch.randn(5, 3, dtype=torch.float64)
    loc, scale = actor.distribution(obs)
    a = torch.tanh(loc + scale * torch.randn_like(loc)).clamp(-0.999, 0.999)
    # p_A(a) = p_U(atanh a) / |d tanh(u)/du|, the derivative taken numerically (central difference).
    u = torch.atanh(a)
    h = 1e-6
    dtanh = (torch.tanh(u + h) - torch.tanh(u - h)) / (2 * h)
    normal = torch.distributions.Normal(loc, scale)
    expected = (normal.log_prob(u) - torch.log(dtanh)).sum(-1)
    assert torch.allclose(actor.log_prob(obs, a), expected, atol=1e-6)
    # ... and the density integrates to 1 over (-1, 1) (one dimension, fine grid).
    actor1 = TanhNormalActor(3, 1, hidden=(16,)).double()
    grid = torch.linspace(-1 + 1e-7, 1 - 1e-7, 400_001, dtype=torch.float64)[:, None]
    dens = actor1.log_prob(obs[:1].expand(len(grid), 3), grid).exp()
    assert abs(torch.trapezoid(dens, grid[:, 0]).item() - 1.0) < 2e-3


def test_expectile_loss_on_a_hand_computed_batch():
    diff = torch.tensor([2.0, -1.0, 0.5, -3.0])  # u = Q - V
    # weights tau for u >= 0 and 1 - tau for u < 0: (0.7*4 + 0.3*1 + 0.7*0.25 + 0.3*9) / 4
    assert expectile_loss(diff, 0.7).item() == pytest.approx((2.8 + 0.3 + 0.175 + 2.7) / 4)
    assert expectile_loss(diff, 0.5).item() == pytest.approx(0.5 * diff.pow(2).mean().item())
    # tau > 0.5 pulls the minimiser above the mean: V is an upper expectile of the targets.
    targets = torch.tensor([0.0, 0.0, 0.0, 10.0])
    v = torch.zeros((), requires_grad=True)
    opt = torch.optim.SGD([v], lr=0.5)
    for _ in range(500):
        opt.zero_grad()
        expectile_loss(targets - v, 0.9).backward()
        opt.step()
    # the 0.9-expectile m solves 0.9 * (10 - m) = 0.1 * 3 m  ->  m = 9 / 1.2 = 7.5
    assert v.item() == pytest.approx(7.5, abs=1e-3)


def test_advantage_weights_are_clipped_and_detached():
    adv = torch.tensor([-1.0, 0.0, 0.5, 10.0], requires_grad=True)
    w = advantage_weights(adv, 3.0)
    assert not w.requires_grad and w.grad_fn is None
    assert torch.allclose(w[:3], torch.exp(3.0 * adv[:3].detach()))
    assert w[3].item() == 100.0


def _batch(ds, n=64, seed=0):
    return EpochSampler(ds, n, seed=seed).sample()


def test_value_is_regressed_on_the_target_q_not_the_online_q(pen):
    _, ds, spec = pen
    agent = make_agent(spec, hidden=(32, 32))
    with torch.no_grad():
        agent.q.out.bias.add_(50.0)  # online Q now far from the target Q
    b = _batch(ds)
    m = agent.losses(b)
    loss_v, loss_pi = m["loss_v"], m["loss_pi"]
    v = agent.v(b.observations).squeeze(-1)
    q_target = agent.q_target(b.observations, b.actions).min(0).values
    q_online = agent.q(b.observations, b.actions).min(0).values
    assert loss_v.item() == pytest.approx(expectile_loss(q_target - v, 0.7).item(), rel=1e-6)
    assert abs(loss_v.item() - expectile_loss(q_online - v, 0.7).item()) > 1.0
    # The advantage uses the target Q too, and the weights reach neither V nor Q.
    assert m["adv_mean"].item() == pytest.approx((q_target - v).mean().item(), rel=1e-5, abs=1e-6)
    grads = torch.autograd.grad(loss_pi, [*agent.v.parameters(), *agent.q.parameters()],
                                allow_unused=True)
    assert all(g is None or not g.any() for g in grads)


def test_one_backward_of_the_sum_equals_three_separate_gradients(pen):
    _, ds, spec = pen
    agent = make_agent(spec, hidden=(32, 32))
    b = _batch(ds)
    params = [p for m in (agent.v, agent.q, agent.actor) for p in m.parameters()]
    out = agent.losses(b)
    losses = [out["loss_v"], out["loss_q"], out["loss_pi"]]
    summed = torch.autograd.grad(sum(losses), params, retain_graph=True)
    separate = [torch.zeros_like(p) for p in params]
    for loss in losses:
        for acc, g in zip(separate, torch.autograd.grad(loss, params, retain_graph=True, allow_unused=True)):
            if g is not None:
                acc += g
    for g1, g2 in zip(summed, separate):
        assert torch.allclose(g1, g2, atol=1e-6)
    # ... and each loss touches its own net only (V loss: V; Q loss: Q; actor loss: actor).
    owners = [agent.v, agent.q, agent.actor]
    for loss, owner in zip(losses, owners):
        for other in owners:
            if other is owner:
                continue
            gs = torch.autograd.grad(loss, list(other.parameters()), retain_graph=True, allow_unused=True)
            assert all(g is None or not g.any() for g in gs)


def test_target_moves_by_exactly_tau_per_update(pen):
    _, ds, spec = pen
    agent = make_agent(spec, hidden=(32, 32), target_tau=0.05)
    s = EpochSampler(ds, 64, seed=0)
    for _ in range(3):
        agent.train_step(s.sample())
    before = [p.detach().clone() for p in agent.q_target.parameters()]
    online_before = [p.detach().clone() for p in agent.q.parameters()]
    agent.train_step(s.sample())
    for t_old, t_new, q_old, q_new in zip(before, agent.q_target.parameters(), online_before,
                                          agent.q.parameters()):
        assert not torch.equal(q_old, q_new)  # the online critic did move
        assert torch.allclose(t_new, 0.95 * t_old + 0.05 * q_new, atol=1e-7)


def test_fused_adam_matches_plain_torch_adam(pen):
    """The agent's fused Adam gives torch.optim.Adam's (unfused) parameters."""
    _, ds, spec = pen
    flats = []
    for plain in (False, True):
        torch.manual_seed(0)
        agent = make_agent(spec, preset="corl", hidden=(32, 32), schedule_steps=10)
        if plain:  # the same two parameter groups in an ordinary, unfused Adam
            agent.optimizer = torch.optim.Adam([{"params": g["params"], "lr": g["lr"]}
                                                for g in agent.optimizer.param_groups], foreach=False)
        s = EpochSampler(ds, 32, seed=0)
        for _ in range(12):
            agent.train_step(s.sample())
        flats.append(torch.cat([p.detach().reshape(-1) for p in trained_parameters(agent)]))
        assert agent.optimizer.param_groups[-1]["lr"] == pytest.approx(0.0, abs=1e-12)  # cosine reached 0
    assert torch.allclose(flats[0], flats[1], atol=1e-6)


def test_the_agent_is_built_from_plain_dimensions_too():
    from offline_rl.algos.iql_continuous import IQLContinuousAgent

    agent = IQLContinuousAgent(obs_dim=5, action_dim=3, expectile=0.9, beta=10.0)
    assert (agent.config.expectile, agent.config.beta, agent.config.hidden) == (0.9, 10.0, (128, 128))
    g = torch.Generator().manual_seed(0)
    from offline_rl.data import Batch

    b = Batch(torch.randn(8, 5, generator=g), torch.rand(8, 3, generator=g) * 2 - 1, torch.randn(8, generator=g),
              torch.randn(8, 5, generator=g), torch.zeros(8))
    metrics = agent.train_step(b)
    assert all(torch.isfinite(v) for v in metrics.values())
    assert agent.policy().act(np.zeros((2, 5), np.float32)).shape == (2, 3)


def test_corl_policy_normalizes_observations_like_training(pen):
    _, ds, spec = pen
    agent = make_agent(spec, preset="corl")
    assert agent.config.hidden == (256, 256) and agent.config.expectile == 0.8 and agent.config.normalize_obs
    obs = ds.observations[:7].numpy()
    mean, std = ds.obs_stats()
    agent.actor.eval()
    expected = agent.actor.act((torch.as_tensor(obs) - mean) / std)
    assert np.allclose(agent.policy().act(obs), expected.detach().numpy(), atol=1e-6)
    # the statistics live in the state_dict: a fresh agent without the data acts the same after loading
    fresh = make_agent(DatasetSpec(**{**spec.__dict__, "obs_mean": [0.0] * spec.obs_dim,
                                      "obs_std": [1.0] * spec.obs_dim}), preset="corl")
    fresh.load_state_dict(agent.state_dict())
    assert np.allclose(fresh.policy().act(obs), agent.policy().act(obs), atol=1e-6)


def test_short_run_writes_summary_and_checkpoint_and_evaluate_replays_it(pen, tmp_path):
    from offline_rl.cli import main

    root, _, _ = pen
    out = tmp_path / "run"
    rc = main(["train", "iql", "--dataset", "tiny/pen/noise-v0", "--minari-path", str(root), "--steps", "120",
               "--eval-every", "60", "--eval-episodes", "2", "--final-episodes", "4", "--seed", "1",
               "--out", str(out), "--device", "cpu", "--log-every", "20"])
    assert rc == 0
    s = json.loads((out / "summary.json").read_text())
    for key in ("final_return_mean", "final_return_std", "final_normalized_score", "train_steps_per_s",
                "eval_episodes_per_s", "eval_steps_per_s", "curves", "config"):
        assert s[key] is not None, key
    assert s["max_episode_steps"] == 20  # the dataset's env spec, not gymnasium-robotics' 200
    assert s["final_normalized_score"] == pytest.approx(
        100 * (s["final_return_mean"] - 96.262799) / (3076.8331017826877 - 96.262799))
    assert s["curves"]["eval_steps"] == [60, 120]
    assert set(s["curves"]["metrics"]) >= {"loss_v", "loss_q", "loss_pi", "q_mean", "q_data_max", "v_mean", "adv_mean",
                                          "weight_mean"}
    assert all(math.isfinite(x) for x in s["curves"]["metrics"]["loss_q"])
    assert (out / "checkpoint.pt").stat().st_size > 10_000 and (out / "training_curves.png").exists()
    assert s["config"]["hidden"] == [128, 128] and s["config"]["expectile"] == 0.7

    assert main(["evaluate", str(out), "--episodes", "4"]) == 0
    again = json.loads((out / "evaluate_4ep.json").read_text())
    assert again["return_mean"] == pytest.approx(s["final_return_mean"], rel=1e-9, abs=1e-9)
    assert again["returns"] == pytest.approx(s["final_returns"])


def test_unknown_preset_and_field_are_refused(pen):
    _, _, spec = pen
    with pytest.raises(ValueError, match="preset"):
        make_agent(spec, preset="nope")
    with pytest.raises(ValueError, match="unknown iql config"):
        make_agent(spec, expectiles=0.7)
