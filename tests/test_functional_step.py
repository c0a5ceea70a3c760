"""The pure-function update (offline_rl.functional_step): the agent's own loss, torch.func.grad, Adam and Polyak
in `_foreach` ops, one function under torch.compile(fullgraph=True), equal to the agent's `train_step` to
round-off (different kernels sum in other orders: tests/roundoff.py).

The compiled test pays a cold Inductor compile (about 40 CPU-seconds on a 2-core AMD EPYC, 15 s with a warm
FX graph cache), so it is marked slow; the same function run eagerly checks the update's arithmetic in
under a second."""

from __future__ import annotations

import copy

import pytest
import test_stacked
import torch
from roundoff import assert_close_after_steps

from offline_rl import algos
from offline_rl.functional_step import FunctionalStep, StackedFunctionalStep, adam_and_polyak_, why_not_functional
from offline_rl.networks import polyak_update_tensors
from offline_rl.stacked import StackedAgents, StackedSampler
from offline_rl.utils import seed_everything

STEPS = 20
# tests/test_stacked.py's two datasets (module-scoped fixtures) and its walk over a state's tensors
cartpole, pen, _tensors = test_stacked.cartpole, test_stacked.pen, test_stacked._tensors


def _build(name, ds, spec, **overrides):
    """An agent and its sampler as `offline-rl train` builds them (seed 0), small networks."""
    algo = algos.get_algo(name)
    seed_everything(0)
    agent = algo.make_agent(spec, dataset=ds, **{"hidden": (32, 32), "batch_size": 16, **overrides})
    return agent, algos.sampler_for(algo, ds, agent, 0)


def _assert_functional_equals_train_step(name, ds, spec, steps=STEPS, compile=False, **overrides):
    """`steps` updates by FunctionalStep and by the agent's own train_step, on the same batches from the same
    weights: every tensor of the two agents' states (weights, targets, Adam moments and step counts) and every
    metric agree to round-off, and so do the learning rates and step counters."""
    eager, sampler = _build(name, ds, spec, **overrides)
    functional = copy.deepcopy(eager)
    step = FunctionalStep(functional, compile=compile)
    for i in range(steps):
        batch = sampler.sample()
        expected, got = eager.train_step(batch), step(batch)
        assert set(got) == set(expected)
        for k in expected:
            assert_close_after_steps(got[k], expected[k], i + 1, f"step {i}: metric {k}")
    a, b = eager.state_dict(), functional.state_dict()
    named_a, named_b = dict(_tensors(a)), dict(_tensors(b))
    assert named_a.keys() == named_b.keys()
    for key, value in named_a.items():
        assert_close_after_steps(named_b[key], value, steps, key)
    assert functional.step == eager.step == steps
    assert [g["lr"] for g in a["optimizer"]["param_groups"]] == [g["lr"] for g in b["optimizer"]["param_groups"]]
    return eager, functional, sampler, step


@pytest.mark.parametrize("overrides", [{}, {"actor_schedule": "cosine", "schedule_steps": STEPS, "actor_lr": 1e-3}],
                         ids=["constant", "cosine-actor-lr"])
def test_functional_update_equals_train_step_continuous_iql(pen, overrides):
    _assert_functional_equals_train_step("iql", *pen, **overrides)


@pytest.mark.parametrize("name", ["iql", "naive-dqn", "cql", "bc"])
def test_functional_update_equals_train_step_discrete(cartpole, name):
    _assert_functional_equals_train_step(name, *cartpole)


def test_functional_update_follows_a_reloaded_checkpoint(pen):
    """Loading a state (resume, a divergence rollback) replaces the optimizer's state tensors: the functional
    step must update the loaded ones, as train_step does, not stale copies."""
    eager, functional, sampler, step = _assert_functional_equals_train_step("iql", *pen, steps=3)
    saved = copy.deepcopy(eager.state_dict())
    for agent in (eager, functional):
        agent.load_state_dict(copy.deepcopy(saved))
    for _ in range(3):
        batch = sampler.sample()
        eager.train_step(batch)
        step(batch)
    for key, value in _tensors(eager.state_dict()):
        assert_close_after_steps(dict(_tensors(functional.state_dict()))[key], value, 6, key)


def test_why_not_functional_names_what_does_not_fit(pen, cartpole):
    assert why_not_functional(_build("iql", *pen)[0]) is None
    assert why_not_functional(_build("iql", *pen, actor_dropout=0.1)[0]) is None  # dropout is allowed
    assert "clips" in why_not_functional(_build("bc", *cartpole, grad_clip=1.0)[0])
    assert "weight decay" in why_not_functional(_build("bc", *cartpole, weight_decay=1e-4)[0])
    assert why_not_functional(object()) is not None
    with pytest.raises(ValueError, match="cannot run as one pure function"):
        FunctionalStep(_build("bc", *cartpole, grad_clip=1.0)[0], compile=False)


@pytest.mark.slow
def test_compiled_functional_update_equals_train_step(pen, tmp_path, monkeypatch):
    """The whole update under torch.compile(fullgraph=True) (Inductor's kernels) equals train_step over 20 steps
    (a one-layer network keeps the cold compile short).

    A cache of its own: CI runs this test twice, with ATEN_CPU_CAPABILITY=avx2 and natively, and on an AVX-512 CPU
    the native run aborted inside the kernels Inductor's FX graph cache had kept from the AVX2 run (torch 2.13:
    that setting is not part of the cache key). Each run compiles cold here."""
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    _assert_functional_equals_train_step("iql", *pen, compile=True, hidden=(16,))


def test_compile_agent_compiles_the_whole_update_where_it_fits(pen, cartpole):
    """`offline-rl train --compile` (updaters.compile_agent): the whole-update form for an agent that fits, captured
    by Dynamo as one full graph (backend "eager": the capture without code generation, so the test takes seconds),
    equal to train_step to round-off; the loss-only form for one that does not (a gradient clip)."""
    import torch._dynamo

    from offline_rl.updaters import compile_agent

    eager, sampler = _build("iql", *pen)
    compiled = compile_agent(copy.deepcopy(eager), backend="eager")
    assert isinstance(compiled.train_step, FunctionalStep) and compiled.train_step.compiled
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    for i in range(5):
        batch = sampler.sample()
        expected, got = eager.train_step(batch), compiled.train_step(batch)
        assert_close_after_steps(got["loss_q"], expected["loss_q"], i + 1, "loss_q")
    assert 1 <= torch._dynamo.utils.counters["stats"]["unique_graphs"] <= 2  # captured once, not once per step
    for key, value in _tensors(eager.state_dict()):
        assert_close_after_steps(dict(_tensors(compiled.state_dict()))[key], value, 5, key)
    clipped = compile_agent(_build("bc", *cartpole, grad_clip=1.0)[0], backend="eager")
    assert not isinstance(clipped.train_step, FunctionalStep) and "loss" in vars(clipped)  # the loss, compiled


def test_adam_and_polyak_is_torch_optim_adams_step():
    """The one Adam step both pure-function forms call equals torch.optim.Adam's, step by step, to a few units of
    round-off of each update: 1e-6 of the larger learning rate, the size of one update (parameters start at 0, so their
    ulps are those of the updates). In float32 the bias correction 1 - beta2^t at small t is off by 1e-5 relative,
    1e-5 of every early update (the error this test was written against); Adam computes it in Python floats."""
    generator = torch.Generator().manual_seed(0)
    shapes = [(8, 5), (5,), (3, 2, 4)]
    eager = [torch.zeros(s, requires_grad=True) for s in shapes]
    optimizer = torch.optim.Adam([{"params": eager[:2], "lr": 1e-3}, {"params": eager[2:], "lr": 3e-4}])
    params = [torch.zeros(s) for s in shapes]
    exp_avgs, exp_avg_sqs = [torch.zeros(s) for s in shapes], [torch.zeros(s) for s in shapes]
    steps = [torch.tensor(0.0) for _ in shapes]
    lrs = [torch.tensor(1e-3), torch.tensor(1e-3), torch.tensor(3e-4)]
    targets, eager_targets = [torch.ones(s) for s in shapes], [torch.ones(s) for s in shapes]
    for _ in range(10):
        grads = [torch.randn(s, generator=generator) * 10.0 ** torch.randint(-6, 2, s, generator=generator)
                 for s in shapes]
        for p, g in zip(eager, grads):
            p.grad = g.clone()
        optimizer.step()
        polyak_update_tensors(eager_targets, [p.detach() for p in eager], 0.005)
        adam_and_polyak_(params, grads, exp_avgs, exp_avg_sqs, steps, lrs, 0.9, 0.999, 1e-8, targets, params, 0.005)
        for p, q, t, u in zip(params, eager, targets, eager_targets):
            torch.testing.assert_close(p, q.detach(), rtol=1e-6, atol=1e-6 * 1e-3)
            torch.testing.assert_close(t, u, rtol=1e-6, atol=1e-6 * 1e-3)
    state = optimizer.state[eager[0]]
    torch.testing.assert_close(exp_avg_sqs[0], state["exp_avg_sq"], rtol=1e-6, atol=0.0)
    assert steps[0].item() == state["step"].item() == 10


# ---- K stacked seeds as one pure function (functional_step.StackedFunctionalStep, issue 30)
def _stacked(name, ds, spec, seeds, **overrides):
    """StackedAgents of `seeds` built as `offline-rl train --seeds` builds them, and their stacked sampler."""
    built = [test_stacked._build(name, ds, spec, s, **overrides) for s in seeds]
    return StackedAgents([a for a, _ in built]), StackedSampler([s for _, s in built])


def _assert_stacked_functional_equals_stacked_train_step(name, ds, spec, steps=STEPS, compile=False,
                                                         per_seed_grad=False, seeds=(0, 1, 2), **overrides):
    """`steps` updates of the same K seeds by StackedFunctionalStep and by StackedAgents.train_step: every metric
    at every step, and after `sync_agents()` every tensor of each seed's state (weights, targets, Adam moments
    and step count), its learning rates and step counter agree to round-off."""
    eager, eager_sampler = _stacked(name, ds, spec, seeds, **overrides)
    functional, functional_sampler = _stacked(name, ds, spec, seeds, **overrides)
    functional.train_step = StackedFunctionalStep(functional, compile=compile, per_seed_grad=per_seed_grad)
    for i in range(steps):
        expected, got = eager.train_step(eager_sampler.sample()), functional.train_step(functional_sampler.sample())
        assert set(got) == set(expected)
        for k in expected:
            assert got[k].shape == (len(seeds),), k
            assert_close_after_steps(got[k], expected[k], i + 1, f"step {i}: metric {k}")
    eager.sync_agents()
    functional.sync_agents()
    for seed, a, b in zip(seeds, eager.agents, functional.agents):
        named_a, named_b = dict(_tensors(a.state_dict())), dict(_tensors(b.state_dict()))
        assert named_a.keys() == named_b.keys() and any(".exp_avg_sq" in key for key in named_a)
        for key, value in named_a.items():
            assert_close_after_steps(named_b[key], value, steps, f"seed {seed}: {key}")
        assert a.step == b.step == steps
        assert [g["lr"] for g in a.optimizer.param_groups] == [g["lr"] for g in b.optimizer.param_groups]
    # the seeds differ (their own weights and batches), so agreeing slice by slice is not trivial
    first = [dict(_tensors(a.state_dict()["nets"])) for a in functional.agents[:2]]
    assert any(not torch.equal(first[0][k], first[1][k]) for k in first[0])
    return eager, functional, eager_sampler, functional_sampler


@pytest.mark.parametrize("per_seed_grad", [False, True], ids=["grad-of-sum", "grad-inside-vmap"])
def test_stacked_functional_update_equals_stacked_train_step_continuous_iql(pen, per_seed_grad):
    """Continuous IQL with its cosine actor learning rate (a schedule the pure function must follow) and the
    data's observation statistics (buffers the seeds share)."""
    _assert_stacked_functional_equals_stacked_train_step(
        "iql", *pen, per_seed_grad=per_seed_grad, actor_schedule="cosine", schedule_steps=STEPS, actor_lr=1e-3,
        normalize_obs=True)


@pytest.mark.parametrize("name", ["cql", "iql"])
def test_stacked_functional_update_equals_stacked_train_step_discrete(cartpole, name):
    _assert_stacked_functional_equals_stacked_train_step(name, *cartpole)


def test_stacked_functional_update_follows_a_resume(pen):
    """A resume loads checkpoints into the agents and `StackedAgents.load_agents()` stacks new tensors (and a new
    optimizer): the functional step must update those, as the eager stacked step does, not the old ones."""
    eager, functional, eager_sampler, functional_sampler = _assert_stacked_functional_equals_stacked_train_step(
        "iql", *pen, steps=3)
    saved = [copy.deepcopy(a.state_dict()) for a in eager.agents]
    for stacked in (eager, functional):
        for agent, state in zip(stacked.agents, saved):
            agent.load_state_dict(copy.deepcopy(state))
        stacked.load_agents()
    for _ in range(3):
        eager.train_step(eager_sampler.sample())
        functional.train_step(functional_sampler.sample())
    eager.sync_agents()
    functional.sync_agents()
    for a, b in zip(eager.agents, functional.agents):
        named_b = dict(_tensors(b.state_dict()))
        for key, value in _tensors(a.state_dict()):
            assert_close_after_steps(named_b[key], value, 6, key)
        assert b.step == 6


def test_stacked_functional_step_refuses_what_does_not_fit(cartpole):
    """A gradient clip and an optimizer other than Adam are refused with the reason (the eager stacked step
    handles both)."""
    clipped, _ = _stacked("bc", *cartpole, (0, 1), grad_clip=1.0)
    with pytest.raises(ValueError, match="cannot run as one pure function: it clips its gradient norm"):
        StackedFunctionalStep(clipped, compile=False)
    built = [test_stacked._build("cql", *cartpole, s) for s in (0, 1)]
    for agent, _ in built:
        agent.optimizer = torch.optim.SGD(agent.optimizer.param_groups[0]["params"], lr=1e-3)
    with pytest.raises(ValueError, match="its optimizer is SGD, not torch.optim.Adam"):
        StackedFunctionalStep(StackedAgents([a for a, _ in built]), compile=False)


@pytest.mark.slow
def test_compiled_stacked_functional_update_equals_stacked_train_step(pen, tmp_path, monkeypatch):
    """The K seeds' update under torch.compile(fullgraph=True) (Inductor's kernels) equals StackedAgents.train_step
    over 20 steps, with the cosine actor learning rate (one-layer networks keep the cold compile short; a cache of
    its own, as in test_compiled_functional_update_equals_train_step)."""
    monkeypatch.setenv("TORCHINDUCTOR_CACHE_DIR", str(tmp_path / "inductor"))
    _assert_stacked_functional_equals_stacked_train_step(
        "iql", *pen, compile=True, hidden=(16,), actor_schedule="cosine", schedule_steps=STEPS, actor_lr=1e-3)
