"""bench/bench_jax_iql.py's JAX IQL is the same update as IQLContinuousAgent.train_step: one update from the same
weights on the same batch gives the same losses, gradients and parameters to float32 round-off (the check the
benchmark runs on the pen data, here on a tiny random batch). Skipped without jax and optax (the bench extra)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest
import torch

from offline_rl.algos.protocol import trained_parameters

INSTALL = "needs jax and optax: pip install 'jax[cpu]' optax (or pip install -e '.[bench]')"
pytest.importorskip("jax", reason=INSTALL)
pytest.importorskip("optax", reason=INSTALL)

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_jax_iql  # noqa: E402

from offline_rl.algos.iql_continuous import IQLContinuousAgent  # noqa: E402
from offline_rl.data import Batch  # noqa: E402


def _agent_and_batch(normalized: bool, n: int = 32, obs_dim: int = 7, action_dim: int = 3):
    torch.manual_seed(0)
    low, high = torch.tensor([-2.0, -1.0, 0.0]), torch.tensor([2.0, 1.0, 0.5])
    kwargs = {"obs_mean": torch.randn(obs_dim), "obs_std": torch.rand(obs_dim) + 0.5, "action_low": low.tolist(),
              "action_high": high.tolist(), "normalize_obs": True} if normalized else {}
    agent = IQLContinuousAgent(obs_dim, action_dim, hidden=(32, 32), **kwargs)
    if not normalized:
        low, high = -torch.ones(action_dim), torch.ones(action_dim)
    batch = Batch(observations=torch.randn(n, obs_dim), actions=low + (high - low) * torch.rand(n, action_dim),
                  rewards=torch.randn(n), next_observations=torch.randn(n, obs_dim),
                  terminations=(torch.rand(n) < 0.2).float())
    return agent, batch


@pytest.mark.parametrize("normalized", [False, True], ids=["tutorial", "normalized-obs-scaled-actions"])
def test_jax_update_equals_train_step_to_roundoff(normalized):
    agent, batch = _agent_and_batch(normalized)
    before = [p.detach().clone() for p in trained_parameters(agent)]
    check = bench_jax_iql.equality_check(agent, batch, bench_jax_iql.roundoff_tolerance_one_step())
    assert check["ok"], check["worst"]
    # the parameters did move (by about the learning rate), so equal parameters are not just the initial ones
    moved = max(float((p.detach() - b).abs().max()) for p, b in zip(trained_parameters(agent), before))
    assert moved > 100 * check["bounds"]["params"]
    assert len(check["max_param_diff"]) == 2 * (3 + 3 + 3 + 3)  # W and b of 3 layers of V, Q, Q_target, actor


def test_the_check_sees_a_different_loss():
    """A changed hyper-parameter (beta of the advantage weights) moves the JAX actor loss far beyond round-off."""
    import jax.numpy as jnp

    agent, batch = _agent_and_batch(normalized=False)
    hp = bench_jax_iql.hyperparameters(agent)
    params, q_target, _ = bench_jax_iql.init_state(agent)
    jbatch = {k: jnp.asarray(getattr(batch, k).numpy()) for k in
              ("observations", "actions", "rewards", "next_observations", "terminations")}
    ours = agent.losses(batch)["loss_pi"].item()
    same = float(bench_jax_iql.iql_losses(params, q_target, jbatch, hp)[1]["loss_pi"])
    other = float(bench_jax_iql.iql_losses(params, q_target, jbatch, {**hp, "beta": hp["beta"] + 1.0})[1]["loss_pi"])
    tol = bench_jax_iql.roundoff_tolerance_one_step() * (1 + abs(ours))
    assert abs(same - ours) <= tol
    assert abs(other - ours) > 1000 * tol


class _FixedBatches:
    """A sampler of hand-made batches, one after another (the same sequence for every copy)."""

    def __init__(self, normalized: bool):
        self.batches = [_agent_and_batch(normalized)[1] for _ in range(8)]
        for k, b in enumerate(self.batches):  # different batches: each draws on its own seed
            torch.manual_seed(k + 1)
            b.rewards = torch.randn_like(b.rewards)
        self.i = 0

    def sample(self) -> Batch:
        self.i += 1
        return self.batches[(self.i - 1) % len(self.batches)]


def test_steps_per_call_equals_single_updates(monkeypatch):
    """4 updates in one call (bench only) leave the agent where single FunctionalStep calls do, learning rates and
    step counter included; the check fails when a call takes its batches in another order."""
    def agent_and_sampler():
        return _agent_and_batch(False)[0], _FixedBatches(False)

    check = bench_jax_iql.steps_per_call_check(agent_and_sampler)
    assert check["ok"], check
    assert check["updates"] == 2 * bench_jax_iql.STEPS_PER_CALL

    original = bench_jax_iql.steps_per_call

    def rotated(step, n=bench_jax_iql.STEPS_PER_CALL, compile=True):
        inner = original(step, n, compile)
        return lambda batches: inner(batches[1:] + batches[:1])

    monkeypatch.setattr(bench_jax_iql, "steps_per_call", rotated)
    broken = bench_jax_iql.steps_per_call_check(agent_and_sampler)
    assert not broken["ok"], broken
