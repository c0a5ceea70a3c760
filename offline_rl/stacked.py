"""Several seeds of one agent trained together in one process, as one set of stacked (K, ...) tensors.

K agents built with K seeds are K copies of the same networks with different numbers in them. Here every
weight of the K copies is stacked into one tensor with a leading seed dimension (a (out, in) matrix becomes
(K, out, in)), so one step of all K seeds is one batched forward, one backward and one optimizer call
instead of K of each: the matrix products become batched products (fewer, larger kernels) and the Python
and dispatch overhead of a step is paid once for K seeds.

Why the K stacked seeds are the K single runs (to float round-off; tests/test_stacked.py checks it):
- the loss is the agent's own `loss(batch)`, called for every seed's weights on that seed's batch by
  `torch.func.vmap(functional_call(...))`: slice k of every tensor only ever meets seed k's data;
- the seeds share no weight, so in the gradient of the *sum* of the K losses, slice k is exactly
  seed k's gradient;
- Adam (and Polyak averaging) act element by element, so one Adam over the stacked tensors, with the same
  learning rates, betas and step count, is K Adams;
- each seed keeps its own sampler (same seed, same batches as its single run) and its own initial weights
  (the agent built after `seed_everything(seed)`, as `offline-rl train` builds it).

What stacks: an agent following the agent protocol (`offline_rl.algos.protocol`) whose update is
`loss(batch)` -> backward -> one elementwise optimizer step (Adam, AdamW or SGD) -> Polyak of its
`target_networks()` at `config.target_tau`, with no dropout (vmap would draw the K seeds' masks from one
random stream, so the seeds would not repeat their single runs). The rest of an update comes from the agent's
protocol hooks, not from special cases here: its `learning_rates()` schedule (continuous IQL's cosine actor
learning rate) and its `max_grad_norm()` (behavioral cloning's `grad_clip`, clipped per seed).
`why_not_stackable(agent)` says why an agent does not stack; `offline-rl train --seeds` then trains the seeds
one after another.
The training loop (`offline_rl.training.train_agents`) is the one of a single run, driving a StackedAgents as its
updater; `offline_rl.updaters` decides whether seeds stack. With `--compile` the same stacked tensors and optimizer
state are updated by `functional_step.StackedFunctionalStep` (this update as one compiled pure function).

    stacked = StackedAgents([make_agent(spec) for seed in seeds])     # each built after seed_everything(seed)
    sampler = StackedSampler([EpochSampler(ds, 256, seed=s) for s in seeds])
    metrics = stacked.train_step(sampler.sample())                    # {name: (K,) tensor}
    stacked.sync_agents()                                             # write each seed back into its agent
"""

from __future__ import annotations

import dataclasses
from typing import Any, Sequence

import torch
import torch.nn as nn
from torch.func import functional_call, vmap

from offline_rl.algos import protocol
from offline_rl.data import Batch
from offline_rl.networks import polyak_update_tensors

ELEMENTWISE_OPTIMIZERS = (torch.optim.Adam, torch.optim.AdamW, torch.optim.SGD)


class _Nets(nn.Module):
    """The agent's networks (and buffers) as one module whose forward is the agent's loss, so that
    `functional_call` can swap in one seed's tensors while the agent's own code runs unchanged."""

    def __init__(self, agent: Any):
        super().__init__()
        for name, value in vars(agent).items():  # an agent holds its networks as attributes (algos.protocol)
            if isinstance(value, nn.Module):
                self.add_module(name, value)
        object.__setattr__(self, "_loss", agent.loss)

    def forward(self, batch: Batch):
        return self._loss(batch)


def why_not_stackable(agent: Any) -> str | None:
    """None when `agent`'s seeds can be trained stacked; else the reason, in words."""
    if not callable(getattr(agent, "loss", None)) or not hasattr(agent, "optimizer"):
        return f"{type(agent).__name__} has no loss(batch) and optimizer to stack"
    if not isinstance(agent.optimizer, ELEMENTWISE_OPTIMIZERS):
        return f"its optimizer {type(agent.optimizer).__name__} is not one that acts element by element"
    if hasattr(agent, "scheduler"):
        return "it has a learning-rate scheduler"
    if "loss" in getattr(agent, "__dict__", {}):  # its method replaced on the instance (`updaters.compile_agent`)
        return "its loss is not its class's own (a compiled loss, `updaters.compile_agent`, inside vmap)"
    nets = _Nets(agent)
    if not any(True for _ in nets.parameters()):
        return f"{type(agent).__name__} holds no networks as attributes"
    for m in nets.modules():
        if isinstance(m, nn.Dropout) and m.p > 0:
            return ("it uses dropout, whose masks vmap would draw from one random stream for all seeds "
                    "(the seeds would not repeat their single runs)")
    return None


def clip_grad_norm_per_copy(params: Any, max_norm: float) -> None:
    """torch.nn.utils.clip_grad_norm_ for each of the K stacked copies on its own: the gradients of (K, ...)
    tensors scaled, slice k by min(1, max_norm / (||g_k|| + 1e-6)) with ||g_k|| the norm over all of copy k's."""
    grads = [p.grad for p in params if p.grad is not None]
    norms = torch.stack([g.pow(2).flatten(1).sum(1) for g in grads]).sum(0).sqrt()  # (K,)
    scale = (max_norm / (norms + 1e-6)).clamp(max=1.0)
    for g in grads:
        g.mul_(scale.view(-1, *([1] * (g.dim() - 1))))


class StackedAgents:
    """K agents of one kind (built with K seeds) trained as one: see the module docstring.

    `agents` may be freshly built or restored from checkpoints (their weights and optimizer states are
    stacked as they are). After `train_step`s, `sync_agents()` writes every seed's weights, optimizer state
    and step counter back into its agent, whose `state_dict()`, `policy()` and checkpoints are then those
    of an ordinary single run.
    """

    def __init__(self, agents: Sequence[Any]):
        self.agents = list(agents)
        if not self.agents:
            raise ValueError("StackedAgents needs at least one agent")
        reason = why_not_stackable(self.agents[0])
        if reason:
            raise ValueError(f"{type(self.agents[0]).__name__} cannot be trained stacked: {reason}")
        if len({type(a) for a in self.agents}) != 1:
            raise ValueError("StackedAgents needs agents of one class")
        self.k = len(self.agents)
        self.template = self.agents[0]
        self.load_agents()

    def load_agents(self) -> None:
        """Stack the agents' current tensors, optimizer states and step count (the constructor's work, again after
        a checkpoint was loaded into the agents: the training loop's resume)."""
        self._nets = [_Nets(a) for a in self.agents]
        named = [self._named_tensors(n) for n in self._nets]
        if any(list(t) != list(named[0]) or any(t[n].shape != named[0][n].shape for n in t) for t in named):
            raise ValueError("the agents' networks differ in their names or shapes; stack agents of one config")
        self._per_seed = named
        optimizer = self.template.optimizer
        trained = {id(p): i for i, g in enumerate(optimizer.param_groups) for p in g["params"]}
        names = list(named[0])
        self.trained = [n for n in names if id(named[0][n]) in trained]
        fixed = [n for n in names if id(named[0][n]) not in trained]
        # The stacked tensors: the trained ones are the optimizer's leaves, the rest (targets, buffers) are not.
        self.params = {n: torch.stack([t[n].detach() for t in named]).requires_grad_(True) for n in self.trained}
        # Buffers the seeds share (the data's observation statistics, the action range) go in once; the other
        # untrained tensors (the target networks, which Polyak moves) are stacked like the weights.
        buffers = {n for n, _ in self._nets[0].named_buffers(remove_duplicate=False)}
        self.shared = {n: named[0][n].detach() for n in fixed
                       if n in buffers and all(torch.equal(t[n], named[0][n]) for t in named)}
        self.fixed = {n: torch.stack([t[n].detach() for t in named]) for n in fixed if n not in self.shared}
        # One optimizer of the agent's class over the stacked tensors, group by group with the same settings.
        groups = [{**{k: v for k, v in g.items() if k != "params"},
                   "params": [self.params[n] for n in self.trained if trained[id(named[0][n])] == i]}
                  for i, g in enumerate(optimizer.param_groups)]
        self.optimizer = type(optimizer)(groups, **optimizer.defaults)
        self._stack_optimizer_state()
        # The agent's hooks (offline_rl.algos.protocol): its Polyak pairs, learning-rate schedule, gradient clip.
        name_of = {id(t): n for n, t in named[0].items()}
        self.targets: list[tuple[torch.Tensor, torch.Tensor]] = []
        for target, online in protocol.target_networks(self.template):
            for t, o in zip(target.parameters(), online.parameters()):
                self.targets.append((self.fixed[name_of[id(t)]], self.params[name_of[id(o)]]))
        self.tau = float(getattr(self.template.config, "target_tau", 0.0))
        self.grad_clip = protocol.max_grad_norm(self.template)
        self.steps = int(getattr(self.template, "step", 0))
        self._loss = vmap(self._one_loss, in_dims=(0, 0, None, 0), randomness="error")

    @staticmethod
    def _named_tensors(nets: _Nets) -> dict[str, torch.Tensor]:
        out = dict(nets.named_parameters(remove_duplicate=False))
        out.update(dict(nets.named_buffers(remove_duplicate=False)))
        return out

    def _one_loss(self, params: dict, fixed: dict, shared: dict, fields: tuple) -> tuple[torch.Tensor, dict]:
        """One seed's loss: the template agent's own `loss`, with that seed's tensors swapped in."""
        return functional_call(self._nets[0], (params, fixed, shared), (Batch(*fields),))

    def _stack_optimizer_state(self) -> None:
        """Stack the agents' optimizer states (empty for fresh agents; Adam moments after a resume)."""
        for n in self.trained:
            states = [a.optimizer.state.get(t[n]) for a, t in zip(self.agents, self._per_seed)]
            if not all(states):
                continue
            p = self.params[n]
            self.optimizer.state[p] = {
                key: (torch.stack([s[key] for s in states]) if torch.is_tensor(v) and v.shape == p.shape[1:]
                      else (v.clone() if torch.is_tensor(v) else v))
                for key, v in states[0].items()}

    def _set_learning_rates(self) -> None:
        """An agent with a learning-rate schedule (`learning_rates()`, e.g. continuous IQL's cosine actor lr)
        gets the rates of the current step, as its own train_step sets them."""
        self.template.step = self.steps
        rates = protocol.learning_rates(self.template)
        for group, lr in zip(self.optimizer.param_groups, rates or []):
            group["lr"] = lr

    def train_step(self, batch: Batch) -> dict[str, torch.Tensor]:
        """One update of all K seeds; `batch` fields are (K, B, ...). Returns {metric: (K,) tensor}."""
        self._set_learning_rates()
        self._nets[0].train()  # as the agents' train_step (evaluation may have left a net in eval mode)
        fields = tuple(getattr(batch, f.name) for f in dataclasses.fields(batch))
        losses, metrics = self._loss(self.params, self.fixed, self.shared, fields)  # (K,) and {name: (K,)}
        self.optimizer.zero_grad(set_to_none=True)
        losses.sum().backward()  # slice k of each gradient: seed k's loss alone (the seeds share nothing)
        if self.grad_clip is not None:
            self._clip_per_seed(self.grad_clip)
        self.optimizer.step()
        if self.targets:
            polyak_update_tensors([t for t, _ in self.targets], [s for _, s in self.targets], self.tau)
        self.steps += 1
        return {k: v.detach() for k, v in metrics.items()}

    def _clip_per_seed(self, max_norm: float) -> None:
        """torch.nn.utils.clip_grad_norm_ for each seed's own gradient norm."""
        clip_grad_norm_per_copy(self.params.values(), max_norm)

    @torch.no_grad()
    def sync_agents(self) -> None:
        """Write every seed's tensors, optimizer state, learning rates and step count into its agent."""
        for k, (agent, tensors) in enumerate(zip(self.agents, self._per_seed)):
            for n, t in {**self.params, **self.fixed}.items():
                tensors[n].copy_(t[k])
            for i, g in enumerate(self.optimizer.param_groups):
                agent.optimizer.param_groups[i]["lr"] = g["lr"]
            for n in self.trained:
                state = self.optimizer.state.get(self.params[n])
                if state:
                    agent.optimizer.state[tensors[n]] = {
                        key: (v[k].clone() if torch.is_tensor(v) and v.shape == self.params[n].shape
                              else (v.clone() if torch.is_tensor(v) else v)) for key, v in state.items()}
            if hasattr(agent, "step"):
                agent.step = self.steps


class StackedSampler:
    """K samplers of one dataset drawn together: batch fields of shape (K, B, ...), seed k's rows from sampler k
    (so each seed sees exactly the batches of its single run)."""

    def __init__(self, samplers: Sequence[Any]):
        self.samplers = list(samplers)
        self.dataset = self.samplers[0].dataset
        if any(s.dataset is not self.dataset for s in self.samplers):
            raise ValueError("StackedSampler needs samplers of one dataset")
        if any(not hasattr(s, "sample_indices") for s in self.samplers):
            raise ValueError("StackedSampler needs transition samplers (UniformSampler, EpochSampler)")

    def sample(self) -> Batch:
        return self.dataset.batch(torch.stack([s.sample_indices() for s in self.samplers]))

    def state_dict(self) -> dict:
        return {"samplers": [s.state_dict() for s in self.samplers]}

    def load_state_dict(self, state: dict) -> None:
        for s, st in zip(self.samplers, state["samplers"]):
            s.load_state_dict(st)


__all__ = ["StackedAgents", "StackedSampler", "why_not_stackable", "ELEMENTWISE_OPTIMIZERS"]
