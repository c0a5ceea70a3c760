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
from roundoff import assert_close_after_steps

from offline_rl import algos
from offline_rl.functional_step import FunctionalStep, why_not_functional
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
