"""Every agent of `offline-rl train` follows the one agent protocol (offline_rl.algos.protocol): the same
constructor, losses, update, acting, state layout and hooks, checked by the same code for each of them."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch
import torch.nn as nn

from offline_rl import algos
from offline_rl.algos import protocol
from offline_rl.algos.config_fields import METRIC_MEANINGS, _tiny_datasets
from offline_rl.data import DatasetSpec
from offline_rl.utils import seed_everything

DATA = _tiny_datasets()
CASES = [(algo, kind) for algo in algos.ALGOS for kind in DATA if not (algo in ("naive-dqn", "cql")
                                                                       and kind == "continuous")]


def _agent(algo: str, kind: str, **overrides):
    seed_everything(0)
    ds = DATA[kind]
    spec = DatasetSpec.from_dataset(ds)
    module = algos.get_algo(algo)
    small = {"preset": "tiny"} if algo == "dt" else {}
    agent = module.make_agent(spec, dataset=ds, batch_size=8, **small, **overrides)
    return agent, algos.sampler_for(module, ds, agent, 0), spec, ds


def _same_state(a, b) -> bool:
    if isinstance(a, torch.Tensor):
        return isinstance(b, torch.Tensor) and torch.equal(a, b)
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same_state(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return len(a) == len(b) and all(_same_state(x, y) for x, y in zip(a, b))
    return a == b


@pytest.mark.parametrize("algo,kind", CASES, ids=[f"{a}-{k}" for a, k in CASES])
def test_every_agent_follows_the_protocol(algo, kind):
    agent, sampler, spec, ds = _agent(algo, kind)
    assert isinstance(agent, protocol.Agent) and not isinstance(agent, nn.Module)
    assert dataclasses.is_dataclass(agent.config) and isinstance(agent.device, torch.device)
    # from_spec(spec, config) rebuilds the same hyper-parameters
    assert type(agent).from_spec(spec, agent.config).config == agent.config

    batch = sampler.sample()
    losses = agent.losses(batch)
    terms = {k: v for k, v in losses.items() if k.startswith("loss_")}
    assert terms and all(v.requires_grad and v.dim() == 0 for v in terms.values()), sorted(losses)
    assert all(not v.requires_grad and v.dim() == 0 for k, v in losses.items() if k not in terms)
    total, metrics = agent.loss(batch)
    assert total.requires_grad and total.dim() == 0
    assert set(losses) <= set(metrics) and all(not v.requires_grad for v in metrics.values())

    step = agent.step
    out = agent.train_step(batch)
    assert agent.step == step + 1
    assert all(v.dim() == 0 and v.device.type == agent.device.type for v in out.values())
    assert not [m for m in out if m not in METRIC_MEANINGS], "a metric docs/config_and_metrics.md does not define"
    assert "q_max" not in out or spec.discrete  # the maximum over every action exists for discrete actions only

    # one state layout, and a rebuilt agent that loads it is the same agent
    state = agent.state_dict()
    assert {"nets", "optimizer", "step"} <= set(state) and state["step"] == agent.step
    rebuilt = _agent(algo, kind)[0]
    rebuilt.load_state_dict(state)
    assert _same_state(rebuilt.state_dict(), state)

    # the hooks the loop reads (offline_rl.stacked applies them to stacked seeds)
    for target, online in protocol.target_networks(agent):
        assert isinstance(target, nn.Module) and isinstance(online, nn.Module) and target is not online
        assert not any(p.requires_grad for p in target.parameters())
    rates = protocol.learning_rates(agent)
    assert rates is None or len(rates) == len(agent.optimizer.param_groups)
    assert protocol.max_grad_norm(agent) is None or protocol.max_grad_norm(agent) > 0


MARKOV = [(a, k) for a, k in CASES if a != "dt"]  # the DT acts on the episode so far, through policy()


@pytest.mark.parametrize("algo,kind", MARKOV, ids=[f"{a}-{k}" for a, k in MARKOV])
def test_act_takes_raw_observations_and_normalizes_inside(algo, kind):
    agent, sampler, spec, ds = _agent(algo, kind, normalize_obs=True)
    agent.normalizer.mean.add_(0.5)  # statistics far from the identity, so normalizing matters
    agent.normalizer.std.mul_(3.0)
    raw = ds.observations[:16]
    acted = agent.act(raw)
    np.testing.assert_array_equal(agent.policy().act(raw.numpy()), acted.cpu().numpy())  # what evaluation runs
    by_hand = agent.normalizer(raw)
    agent.normalizer.enabled = False
    assert torch.equal(agent.act(by_hand), acted)  # act(raw) = the networks on (raw - mean) / std
    assert not torch.equal(agent.act(raw), acted) or spec.discrete  # (continuous actions: the statistics mattered)


def test_the_stacked_update_reads_the_hooks_not_the_algorithm():
    """A toy agent with a schedule, a clip and a target under other names stacks through its hooks alone."""
    from offline_rl.stacked import StackedAgents

    class Toy:
        def __init__(self):
            self.config = type("C", (), {"target_tau": 0.5})()
            self.online, self.slow = nn.Linear(2, 1), nn.Linear(2, 1).requires_grad_(False)
            self.optimizer = torch.optim.SGD(self.online.parameters(), lr=1.0)
            self.step = 0

        def loss(self, batch):
            out = self.online(batch.observations).pow(2).mean()
            return out, {"loss_toy": out.detach()}

        def target_networks(self):
            return [(self.slow, self.online)]

        def learning_rates(self):
            return [0.1 * (self.step + 1)]

        def max_grad_norm(self):
            return 1e-3

    from offline_rl.data import Batch

    toys = [Toy(), Toy()]
    slow_before = toys[0].slow.weight.detach().clone()
    stacked = StackedAgents(toys)
    obs = torch.ones(2, 4, 2)
    batch = Batch(obs, torch.zeros(2, 4, 1), torch.zeros(2, 4), obs, torch.zeros(2, 4))
    stacked.train_step(batch)
    assert stacked.optimizer.param_groups[0]["lr"] == pytest.approx(0.1)  # the schedule at step 0
    stacked.train_step(batch)
    assert stacked.optimizer.param_groups[0]["lr"] == pytest.approx(0.2)
    grad_norm = torch.cat([p.grad[0].reshape(-1) for p in stacked.params.values()]).norm()
    assert float(grad_norm) == pytest.approx(1e-3, rel=1e-3)  # clipped per seed
    stacked.sync_agents()
    assert not torch.equal(toys[0].slow.weight, slow_before)  # Polyak moved the target named "slow"
