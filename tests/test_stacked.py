"""Stacked seeds (offline_rl.stacked): K seeds in one process are the K single runs, to float round-off."""

from __future__ import annotations

import json

import pytest
import torch
from roundoff import assert_close_after_steps, roundoff_tolerance

from offline_rl import algos
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.functional_step import StackedFunctionalStep
from offline_rl.loop_config import LoopConfig
from offline_rl.stacked import StackedAgents, StackedSampler, why_not_stackable
from offline_rl.training import train_agents
from offline_rl.updaters import compile_agent, make_updater, why_not_stacked
from offline_rl.utils import seed_everything


@pytest.fixture(scope="module")
def cartpole():
    from offline_rl.course.cartpole import dataset

    ds = dataset(seed=0, episodes=10)
    return ds, DatasetSpec.from_dataset(ds)


@pytest.fixture(scope="module")
def pen(tmp_path_factory):
    from offline_rl.collect import make_tiny_pen_dataset

    root = tmp_path_factory.mktemp("minari")
    make_tiny_pen_dataset("tiny/pen/noise-v0", root, episodes=3, steps=20, seed=0)
    ds = OfflineDataset.from_minari("tiny/pen/noise-v0", minari_path=root, download=False)
    return ds, DatasetSpec.from_dataset(ds)


def _build(name, ds, spec, seed, **overrides):
    """An agent and its sampler exactly as `offline-rl train --seed` builds them."""
    algo = algos.get_algo(name)
    seed_everything(seed)
    agent = algo.make_agent(spec, dataset=ds, **{"hidden": (32, 32), "batch_size": 16, **overrides})
    sampler = algos.sampler_for(algo, ds, agent, seed)
    return agent, sampler


def _tensors(state, prefix=""):
    if torch.is_tensor(state):
        yield prefix, state
    elif isinstance(state, dict):
        for k, v in state.items():
            yield from _tensors(v, f"{prefix}.{k}")
    elif isinstance(state, (list, tuple)):
        for i, v in enumerate(state):
            yield from _tensors(v, f"{prefix}.{i}")


def _assert_stacked_equals_singles(name, ds, spec, seeds, steps, **overrides):
    """Stacked training of `seeds` for `steps` steps gives each seed's single run, to round-off (batched and
    plain matmuls sum in different orders: tests/roundoff.py)."""
    tol = roundoff_tolerance(torch.float32, steps)
    singles = [_build(name, ds, spec, s, **overrides) for s in seeds]
    single_metrics = [[a.train_step(smp.sample()) for _ in range(steps)] for a, smp in singles]
    built = [_build(name, ds, spec, s, **overrides) for s in seeds]
    stacked = StackedAgents([a for a, _ in built])
    sampler = StackedSampler([smp for _, smp in built])
    stacked_metrics = [stacked.train_step(sampler.sample()) for _ in range(steps)]
    stacked.sync_agents()
    for k, ((a, _), (b, _)) in enumerate(zip(singles, built)):
        ta, tb = dict(_tensors(a.state_dict())), dict(_tensors(b.state_dict()))
        assert ta.keys() == tb.keys() and ta
        for key in ta:  # weights, target nets, Adam moments and step, normalizer
            assert torch.allclose(ta[key].float(), tb[key].float(), atol=tol, rtol=tol), f"{name} seed {k}: {key}"
        lrs = [g["lr"] for g in a.optimizer.param_groups], [g["lr"] for g in b.optimizer.param_groups]
        assert lrs[0] == pytest.approx(lrs[1])
        for t in range(steps):
            assert set(single_metrics[k][t]) == set(stacked_metrics[t])
            for m, v in single_metrics[k][t].items():
                assert stacked_metrics[t][m][k].item() == pytest.approx(v.item(), rel=tol, abs=tol), (name, t, m)
    # the seeds really differ (different initial weights and batches), so agreement is not trivial
    first = [dict(_tensors(a.state_dict())) for a, _ in singles]
    assert any(not torch.equal(first[0][k], first[1][k]) for k in first[0])


@pytest.mark.parametrize("name,overrides", [
    ("naive-dqn", {"target_network": True}), ("cql", {}), ("iql", {}), ("bc", {"grad_clip": 0.05}),
])
def test_stacked_discrete_seeds_match_their_single_runs(cartpole, name, overrides):
    ds, spec = cartpole
    _assert_stacked_equals_singles(name, ds, spec, [0, 1, 2], steps=8, **overrides)


@pytest.mark.parametrize("name,overrides", [
    ("iql", {"actor_schedule": "cosine", "schedule_steps": 5, "normalize_obs": True}), ("bc", {}),
])
def test_stacked_continuous_seeds_match_their_single_runs(pen, name, overrides):
    ds, spec = pen
    _assert_stacked_equals_singles(name, ds, spec, [0, 3], steps=6, **overrides)


def test_what_does_not_stack_says_why(pen, cartpole):
    ds, spec = pen
    agent, _ = _build("iql", ds, spec, 0, actor_dropout=0.1)
    assert "dropout" in why_not_stackable(agent)
    with pytest.raises(ValueError, match="cannot be trained stacked: it uses dropout"):
        StackedAgents([agent])
    cds, cspec = cartpole
    dt = algos.get_algo("dt").make_agent(cspec, dataset=cds, dropout=0.0)
    assert "scheduler" in why_not_stackable(dt)
    compiled, sampler = _build("cql", cds, cspec, 0)
    assert why_not_stackable(compiled) is None
    compile_agent(compiled, whole_step=False, backend="eager")  # (torch.compile compiles on the first call only)
    assert "compiled loss" in why_not_stackable(compiled)  # read from the agent itself, not from a flag
    assert "compiled loss" in why_not_stacked([compiled, compiled], [sampler, sampler], compile=True)
    a0, _ = _build("cql", cds, cspec, 0)
    a1, _ = _build("cql", cds, cspec, 1, hidden=(16, 16))
    with pytest.raises(ValueError, match="differ in their names or shapes"):
        StackedAgents([a0, a1])


def test_a_diverging_seed_stops_alone_and_the_others_stay_on_their_single_run(cartpole, tmp_path):
    ds, spec = cartpole
    ref, ref_sampler = _build("cql", ds, spec, 1)
    for _ in range(30):
        ref.train_step(ref_sampler.sample())
    built = [_build("cql", ds, spec, s) for s in (0, 1)]
    with torch.no_grad():
        built[0][0].q.net[0].weight[0, 0] = float("nan")  # seed 0 is broken from the start
    res = train_agents(*make_updater([a for a, _ in built], [s for _, s in built]),
                       LoopConfig(steps=30, log_every=10, checkpoint_every=10, eval_every=0, final_episodes=0),
                       seeds=[0, 1], out_dirs=[tmp_path / "s0", tmp_path / "s1"], progress=False)
    assert res[0]["diverged"] and "step 1" in res[0]["diverged"] and res[0]["final"] is None
    assert not (tmp_path / "s0" / "checkpoint.pt").exists()  # no good checkpoint to keep
    assert res[1]["diverged"] is None and res[1]["steps_done"] == 30
    a, b = ref.state_dict(), built[1][0].state_dict()
    # NaN in seed 0's slice reaches no other seed: seed 1 is finite and is its own single run. The stacked step
    # runs batched matmuls and the single run plain ones, so they agree to round-off, not bit for bit (on an
    # AVX2 CPU they differ by about 1e-8 after 30 steps): see tests/roundoff.py.
    for k in a["nets"]["q"]:
        assert torch.isfinite(b["nets"]["q"][k]).all(), k
        assert_close_after_steps(b["nets"]["q"][k], a["nets"]["q"][k], steps=30, what=f"seed 1 {k}")
    assert json.dumps(res[1]["log"])  # curves as plain numbers


def test_stacked_run_resumes_to_the_uninterrupted_result(cartpole, tmp_path):
    from offline_rl.training import load_checkpoint

    ds, spec = cartpole

    def run(steps, out, resume=False):
        built = [_build("iql", ds, spec, s) for s in (0, 1)]
        if resume:
            torch.manual_seed(123)  # other global RNG states: the checkpoints restore them
        train_agents(*make_updater([a for a, _ in built], [s for _, s in built]),
                     LoopConfig(steps=steps, log_every=5, checkpoint_every=10, eval_every=0, final_episodes=0),
                     seeds=[0, 1], out_dirs=[out / "s0", out / "s1"], resume=resume, progress=False)

    run(20, tmp_path / "full")
    run(10, tmp_path / "part")
    run(20, tmp_path / "part", resume=True)
    for s in ("s0", "s1"):
        a, b = load_checkpoint(tmp_path / "full" / s / "checkpoint.pt"), load_checkpoint(tmp_path / "part" / s /
                                                                                           "checkpoint.pt")
        assert a["step"] == b["step"] == 20 and a["log"] == b["log"]
        ta, tb = dict(_tensors(a["agent"])), dict(_tensors(b["agent"]))
        assert all(torch.equal(ta[k], tb[k]) for k in ta), s


def test_compiled_seeds_stack_as_one_pure_function_where_they_fit(pen, cartpole):
    """`train --seeds --compile` (updaters): K seeds whose update fits one pure function train stacked, their update
    a compiled StackedFunctionalStep; a gradient clip sends compiled runs one after another, with the reason (the
    eager stacked step still stacks it)."""
    built = [_build("iql", *pen, s) for s in (0, 1)]
    agents, samplers = [a for a, _ in built], [s for _, s in built]
    assert why_not_stacked(agents, samplers, compile=True) is None
    updater, sampler = make_updater(agents, samplers, compile=True)
    assert isinstance(updater, StackedAgents) and isinstance(sampler, StackedSampler)
    assert isinstance(updater.train_step, StackedFunctionalStep) and updater.train_step.compiled
    clipped = [_build("bc", *cartpole, s, grad_clip=1.0) for s in (0, 1)]
    reason = why_not_stacked([a for a, _ in clipped], [s for _, s in clipped], compile=True)
    assert "compiled runs one after another" in reason and "clips its gradient norm" in reason
    assert why_not_stacked([a for a, _ in clipped], [s for _, s in clipped]) is None


def test_stacked_functional_run_checkpoints_and_resumes_as_the_eager_stacked_run(cartpole, tmp_path):
    """The training loop driving StackedAgents with the pure-function update (its eager form; the compiled one is
    the same function, tests/test_functional_step.py): each seed's checkpoint equals the eager stacked run's to
    round-off, and a resumed run (load_agents stacks new tensors) equals the uninterrupted one."""
    from offline_rl.training import load_checkpoint

    def run(steps, out, functional, resume=False):
        built = [_build("iql", *cartpole, s) for s in (0, 1)]
        updater, sampler = make_updater([a for a, _ in built], [s for _, s in built])
        if functional:
            updater.train_step = StackedFunctionalStep(updater, compile=False)
        train_agents(updater, sampler, LoopConfig(steps=steps, log_every=5, checkpoint_every=10, eval_every=0,
                                                  final_episodes=0),
                     seeds=[0, 1], out_dirs=[out / "s0", out / "s1"], resume=resume, progress=False)

    run(20, tmp_path / "eager", functional=False)
    run(20, tmp_path / "full", functional=True)
    run(10, tmp_path / "part", functional=True)
    run(20, tmp_path / "part", functional=True, resume=True)
    for s in ("s0", "s1"):
        eager, full, part = (load_checkpoint(tmp_path / d / s / "checkpoint.pt") for d in ("eager", "full", "part"))
        assert eager["step"] == full["step"] == part["step"] == 20
        te, tf, tp = (dict(_tensors(c["agent"])) for c in (eager, full, part))
        assert te.keys() == tf.keys() == tp.keys()
        for k in te:
            assert torch.equal(tf[k], tp[k]), (s, k)  # the same kernels in the same order: bit for bit
            assert_close_after_steps(tf[k].float(), te[k].float(), 20, f"{s} {k}")
