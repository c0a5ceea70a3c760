"""The speed layer above the training loop: what the loop's updater is, decided here once.

The loop (`offline_rl.training.train_agents`) takes a ready *updater* and its sampler and does not know how
the update is made. This module makes them:

- one agent: `training.OneAgent(agent)`, its own `train_step`, compiled first with `compile=True`
  (`compile_agent`: the whole update as one pure function, `functional_step.FunctionalStep`, where it fits,
  else the loss only);
- K seeds of one agent: `stacked.StackedAgents` (one vmapped update of all K) drawing from a
  `stacked.StackedSampler` of the seeds' samplers, where `why_not_stacked` finds nothing against it; with
  `compile=True` its update is `functional_step.StackedFunctionalStep`, the K seeds' loss, gradient, Adam and
  Polyak as one compiled pure function on the same stacked tensors (bench/bench_speed.py: faster per seed-step
  than the eager stacked step at 4 seeds; bench/results/speed.json); else the caller
  (`offline_rl.runs.train_seeds`) trains the seeds one after another, each as one agent.

    updater, sampler = updaters.make_updater(agents, samplers)      # K = len(agents) >= 1
    training.train_agents(updater, sampler, steps, seeds=seeds)
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import torch

from offline_rl.functional_step import FunctionalStep, StackedFunctionalStep, why_not_functional
from offline_rl.stacked import StackedAgents, StackedSampler, why_not_stackable
from offline_rl.training import OneAgent

COMPILED_RUNS_ONE_BY_ONE = ("--compile: compiled runs one after another (the stacked seeds' update does not fit one "
                            "compiled pure function: {reason})")


def why_not_stacked(agents: Sequence[Any], samplers: Sequence[Any], compile: bool = False) -> str | None:
    """None when the K seeds' `agents` (with their `samplers`) train stacked as one; else why not, in words.

    The agent must stack (`stacked.why_not_stackable`), its sampler draw transitions (`sample_indices`), and the
    seeds share one config; with `compile`, its update must also fit one pure function
    (`functional_step.why_not_functional`: Adam, no gradient clip; else `COMPILED_RUNS_ONE_BY_ONE`)."""
    reason = why_not_stackable(agents[0])
    if reason is None and not hasattr(samplers[0], "sample_indices"):
        reason = f"its sampler {type(samplers[0]).__name__} does not draw transitions"
    if reason is None and len({dataclasses.astuple(a.config) for a in agents}) > 1:
        reason = "the seeds' configs differ"
    if reason is None and compile:
        functional = why_not_functional(agents[0])
        return None if functional is None else COMPILED_RUNS_ONE_BY_ONE.format(reason=functional)
    return None if reason is None else f"{type(agents[0]).__name__} does not stack: {reason}"


def make_updater(agents: Sequence[Any], samplers: Sequence[Any], compile: bool = False) -> tuple[Any, Any]:
    """The loop's (updater, sampler) for `agents`, each with its sampler: one agent as itself (compiled in place
    with `compile`), K > 1 stacked as one, with `compile` its update one compiled pure function
    (`StackedFunctionalStep`; the caller has checked `why_not_stacked`; `StackedAgents` and `StackedFunctionalStep`
    refuse agents that do not fit, with the reason)."""
    if len(agents) != len(samplers) or not agents:
        raise ValueError(f"make_updater needs one sampler per agent, got {len(agents)} agents and "
                         f"{len(samplers)} samplers")
    if len(agents) == 1:
        if compile:
            compile_agent(agents[0])
        return OneAgent(agents[0]), samplers[0]
    stacked = StackedAgents(agents)
    if compile:  # an instance attribute: the loop calls updater.train_step; sync_agents and load_agents stay
        stacked.train_step = StackedFunctionalStep(stacked)
    return stacked, StackedSampler(samplers)


def compile_agent(agent: Any, whole_step: bool | None = None, **compile_kwargs: Any) -> Any:
    """Compile the agent's training step with torch.compile, in place; returns the agent.

    Two forms. The whole update (`whole_step`; the default wherever it fits, `functional_step.why_not_functional`:
    continuous and discrete IQL, naive DQN, CQL, BC without gradient clip or weight decay): `agent.train_step`
    becomes a `functional_step.FunctionalStep`, the agent's own loss, its gradient, Adam and Polyak as one pure
    function under torch.compile(fullgraph=True), on the agent's own tensors (its state_dict, checkpoints and
    resume are unchanged); bench/bench_jax_iql.py measures it against the loss-only form.

    The loss only (`whole_step=False`, and every other agent): `agent.loss(batch)` is replaced by its compiled
    version: one graph of the forward pass and, through
    AOTAutograd, of its backward, so `train_step` (zero_grad, `loss.backward()`, the optimizer, Polyak) runs
    compiled kernels for everything but two calls that already are one kernel each: the fused Adam step (which
    torch.compile deliberately leaves to PyTorch's own fused kernel) and the `_foreach_lerp_` of Polyak. The
    Python bookkeeping of `train_step` (learning-rate schedules, step counters) stays eager, so nothing
    recompiles as the step count grows. The first steps pay the compilation (tens of seconds on a CPU);
    the results equal eager ones to float round-off (bench/bench_speed.py measures both).
    """
    if not hasattr(agent, "loss"):
        raise ValueError(f"{type(agent).__name__} has no loss(batch) method; compile_agent compiles that")
    if whole_step is None:
        whole_step = why_not_functional(agent) is None
    if whole_step:  # an instance attribute: the loop's OneAgent finds it as agent.train_step
        agent.train_step = FunctionalStep(agent, **compile_kwargs)
        return agent
    kwargs = {"dynamic": False, **compile_kwargs}
    agent.loss = torch.compile(agent.loss, **kwargs)  # an instance attribute: train_step's self.loss finds it
    return agent


__all__ = ["COMPILED_RUNS_ONE_BY_ONE", "compile_agent", "make_updater", "why_not_stacked"]
