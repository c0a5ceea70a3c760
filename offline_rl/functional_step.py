"""An agent's whole update as one pure function, compiled whole: the speed layer of `offline-rl train --compile`.

`agent.train_step(batch)` is `loss(batch)` -> `backward()` -> Adam -> Polyak of the target networks, three
pieces that torch.compile sees apart when only the loss is compiled (`updaters.compile_agent`'s other form):
the fused Adam kernel and Polyak's `_foreach_lerp_` run eagerly between graphs, and autograd's engine walks
the compiled backward node. Here the same update is written as one function of tensors,

    g          = grad_theta L(theta; batch)                  L: the agent's OWN `loss(batch)`, through
                                                             torch.func.functional_call, so no equation is copied
    m          <- beta1 m + (1 - beta1) g                    Adam (torch.optim.Adam's update, element by element)
    v          <- beta2 v + (1 - beta2) g^2
    theta      <- theta - lr / (1 - beta1^t) * m / (sqrt(v / (1 - beta2^t)) + eps)
    theta_targ <- theta_targ + tau (theta_online - theta_targ)     Polyak, for every pair of `target_networks()`

with the gradient from `torch.func.grad` and Adam and Polyak from the public `torch._foreach_*` ops, and the
whole function goes through `torch.compile(fullgraph=True)`: one graph of forward, backward, Adam and Polyak.

The tensors it works on are the agent's own: the parameters (aliased, updated in place), Adam's moments and
step counts (the tensors in `agent.optimizer.state`, created as the optimizer would on its first step) and the
target networks. So the agent's `state_dict()`, checkpoints, resume, evaluation and `stacked.StackedAgents`
see exactly what an eager `train_step` would have left, and the two updates agree to float round-off
(tests/test_functional_step.py checks 20 steps).

What fits (`why_not_functional`): an agent whose update is `loss(batch)` -> backward -> `torch.optim.Adam`
(no weight decay, no amsgrad) -> Polyak of its `target_networks()` at `config.target_tau`, with its
`learning_rates()` schedule and no gradient clip, i.e. the shape `stacked.py` stacks: continuous and discrete
IQL, naive DQN, CQL, and BC without `grad_clip` or `weight_decay`. `updaters.compile_agent` (what `offline-rl
train --compile` applies) uses it for every agent that fits. Dropout is allowed (its masks then come from the
compiled graph's random stream, as under the loss-only compile).

    step = FunctionalStep(agent)                 # compiles on the first call (tens of seconds on a CPU)
    metrics = step(sampler.sample())             # = agent.train_step(batch), to round-off

K stacked seeds (`stacked.StackedAgents`) on the same path: `StackedFunctionalStep` is the stacked update as one
such function, StackedAgents' vmapped `_one_loss`, the gradient of the K losses' sum, and the same Adam and
Polyak (`adam_and_polyak_`, which both forms call) on the stacked tensors and the stacked optimizer's state;
`updaters.make_updater(..., compile=True)` uses it for K > 1 (`offline-rl train --seeds --compile`), since at 4
pen seeds it runs faster per seed-step than the eager stacked step (bench/bench_speed.py,
bench/results/speed.json); tests/test_functional_step.py checks it against `StackedAgents.train_step`.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch.func import functional_call, vmap

from offline_rl.algos import protocol
from offline_rl.data import Batch
from offline_rl.stacked import StackedAgents, _Nets, why_not_stackable


def why_not_functional(agent: Any) -> str | None:
    """None when `agent`'s update can run as one compiled pure function (`FunctionalStep`); else why not."""
    if not callable(getattr(agent, "loss", None)) or not hasattr(agent, "optimizer"):
        return f"{type(agent).__name__} has no loss(batch) and optimizer"
    optimizer = agent.optimizer
    if type(optimizer) is not torch.optim.Adam:
        return f"its optimizer is {type(optimizer).__name__}, not torch.optim.Adam"
    for group in optimizer.param_groups:
        if group.get("weight_decay", 0.0) or group.get("amsgrad") or group.get("maximize"):
            return "its Adam has weight decay, amsgrad or maximize"
    if protocol.max_grad_norm(agent) is not None:
        return "it clips its gradient norm"
    reason = why_not_stackable(agent)  # the same update shape (loss, backward, elementwise optimizer, Polyak)
    if reason and "dropout" not in reason:
        return reason
    return None


def adam_settings(optimizer: torch.optim.Optimizer) -> tuple[float, float, float]:
    """(beta1, beta2, eps) of an Adam whose groups share them (they may differ in their learning rates only)."""
    betas = {tuple(g["betas"]) for g in optimizer.param_groups}
    eps = {g["eps"] for g in optimizer.param_groups}
    if len(betas) != 1 or len(eps) != 1:
        raise ValueError("a pure-function update needs one (betas, eps) for all of Adam's groups")
    (beta1, beta2), eps_value = betas.pop(), eps.pop()
    return float(beta1), float(beta2), float(eps_value)


def adam_state(optimizer: torch.optim.Optimizer, params: list[torch.Tensor]) -> tuple[list, list, list]:
    """`optimizer`'s (exp_avg, exp_avg_sq, step) tensors of each of `params`, created (zeros, step 0) as
    `torch.optim.Adam` creates them on its first step where it has not stepped yet: the optimizer's own state,
    so its `state_dict()` (and `StackedAgents.sync_agents`) sees what the pure-function update leaves."""
    state = optimizer.state
    for p in params:
        if not state.get(p):
            state[p] = {"step": torch.tensor(0.0, dtype=torch.float32, device=p.device),
                        "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                        "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
    return ([state[p]["exp_avg"] for p in params], [state[p]["exp_avg_sq"] for p in params],
            [state[p]["step"] for p in params])


@torch.no_grad()
def adam_and_polyak_(params: list[torch.Tensor], grads: list[torch.Tensor], exp_avgs: list[torch.Tensor],
                     exp_avg_sqs: list[torch.Tensor], steps: list[torch.Tensor], lrs: list[torch.Tensor],
                     beta1: float, beta2: float, eps: float, targets: list[torch.Tensor],
                     onlines: list[torch.Tensor], tau: float) -> None:
    """One `torch.optim.Adam` step (no weight decay) of `params` with their `grads`, in place on the optimizer's
    state tensors, then Polyak averaging of each of `targets` towards its online tensor in `onlines`; every
    operation a public `torch._foreach_*` op, element by element (so (K, ...) stacked seeds are K Adams), for
    the one graph of a pure-function update. `lrs`: each parameter's learning rate, a 0-d tensor."""
    torch._foreach_add_(steps, 1.0)
    # m <- m + (1 - beta1) (g - m);  v <- beta2 v + (1 - beta2) g^2
    torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
    torch._foreach_mul_(exp_avg_sqs, beta2)
    torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1.0 - beta2)
    # theta <- theta - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps), the bias corrections in
    # float64 as torch.optim.Adam computes them (Python floats): in float32, 1 - beta2^t at small t keeps only about
    # four digits (0.999 is not exact), an error of 1e-5 in every early update that training then amplifies
    steps64 = [t.double() for t in steps]
    bias1 = torch._foreach_pow(beta1, steps64)
    bias2 = torch._foreach_pow(beta2, steps64)
    torch._foreach_neg_(bias1)
    torch._foreach_add_(bias1, 1.0)
    torch._foreach_neg_(bias2)
    torch._foreach_add_(bias2, 1.0)
    torch._foreach_sqrt_(bias2)
    step_sizes64 = torch._foreach_div([lr.double() for lr in lrs], bias1)
    torch._foreach_neg_(step_sizes64)
    step_sizes = [x.float() for x in step_sizes64]  # then float32, as Adam's float scalars meet float32 tensors
    bias2_sqrt = [x.float() for x in bias2]
    denominators = torch._foreach_sqrt(exp_avg_sqs)
    torch._foreach_div_(denominators, bias2_sqrt)
    torch._foreach_add_(denominators, eps)
    updates = torch._foreach_div(exp_avgs, denominators)
    torch._foreach_mul_(updates, step_sizes)
    torch._foreach_add_(params, updates)
    if targets:  # theta_target <- theta_target + tau (theta - theta_target)
        torch._foreach_lerp_(targets, onlines, tau)


class _PureUpdate:
    """What both pure-function forms share: Adam and Polyak on their lists of tensors (`adam_and_polyak_`), from
    `group` (each parameter's optimizer group), `beta1`, `beta2`, `eps`, `polyak_pairs` ((index in fixed, index
    in params) of each target and its online tensor) and `tau`, which each form sets."""

    group: list[int]
    beta1: float
    beta2: float
    eps: float
    polyak_pairs: list[tuple[int, int]]
    tau: float

    def _adam_and_polyak_(self, params: list[torch.Tensor], fixed: list[torch.Tensor], grads: list[torch.Tensor],
                          exp_avgs: list[torch.Tensor], exp_avg_sqs: list[torch.Tensor], steps: list[torch.Tensor],
                          lrs: torch.Tensor) -> None:
        adam_and_polyak_(params, grads, exp_avgs, exp_avg_sqs, steps, [lrs[g] for g in self.group], self.beta1,
                         self.beta2, self.eps, [fixed[i] for i, _ in self.polyak_pairs],
                         [params[j] for _, j in self.polyak_pairs], self.tau)


class FunctionalStep(_PureUpdate):
    """`agent.train_step` as one compiled pure function of the agent's tensors (see the module docstring).

    Calling it does what `agent.train_step(batch)` does: one update (the learning rates of the agent's current
    step, from its `learning_rates()` hook), `agent.step += 1`, and the metrics (detached) returned.
    `compile=False` runs the same function eagerly (for tests); `compile_kwargs` go to torch.compile.
    """

    def __init__(self, agent: Any, compile: bool = True, **compile_kwargs: Any):
        reason = why_not_functional(agent)
        if reason:
            raise ValueError(f"{type(agent).__name__}'s update cannot run as one pure function: {reason}")
        self.agent = agent
        self._nets = _Nets(agent)
        optimizer = agent.optimizer
        named = dict(self._nets.named_parameters(remove_duplicate=False))
        named.update(dict(self._nets.named_buffers(remove_duplicate=False)))
        group_of = {id(p): i for i, g in enumerate(optimizer.param_groups) for p in g["params"]}
        self.trained = [n for n, t in named.items() if id(t) in group_of]
        self.fixed = [n for n, t in named.items() if id(t) not in group_of]
        # Detached aliases: the in-place updates below write into the agent's own parameters and targets.
        self.params = [named[n].detach() for n in self.trained]
        self.fixed_tensors = [named[n].detach() for n in self.fixed]
        self.group = [group_of[id(named[n])] for n in self.trained]
        self._trained_parameters = [named[n] for n in self.trained]
        self.beta1, self.beta2, self.eps = adam_settings(optimizer)
        # One learning-rate tensor per group, refilled before each call (a schedule recompiles nothing).
        self.lrs = torch.tensor([g["lr"] for g in optimizer.param_groups], dtype=torch.float32,
                                device=self._trained_parameters[0].device)
        position = {n: i for i, n in enumerate(self.trained)}
        fixed_position = {n: i for i, n in enumerate(self.fixed)}
        name_of = {id(t): n for n, t in named.items()}
        self.polyak_pairs: list[tuple[int, int]] = []  # (index in fixed, index in params)
        for target, online in protocol.target_networks(agent):
            for t, o in zip(target.parameters(), online.parameters()):
                self.polyak_pairs.append((fixed_position[name_of[id(t)]], position[name_of[id(o)]]))
        self.tau = float(getattr(agent.config, "target_tau", 0.0))
        self.compiled = compile
        self._update = (torch.compile(self.update, **{"fullgraph": True, "dynamic": False, **compile_kwargs})
                        if compile else self.update)

    def _adam_state(self) -> tuple[list, list, list]:
        """Adam's (exp_avg, exp_avg_sq, step) of every parameter: the optimizer's own state tensors (`adam_state`).
        Read at every call: loading a checkpoint (resume, a divergence rollback) replaces these tensors."""
        return adam_state(self.agent.optimizer, self._trained_parameters)

    def _loss(self, params: list[torch.Tensor], fixed: list[torch.Tensor],
              fields: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The agent's own `loss(batch)` with `params` and `fixed` swapped into its networks."""
        tensors = {**dict(zip(self.trained, params)), **dict(zip(self.fixed, fixed))}
        return functional_call(self._nets, tensors, (Batch(*fields),))

    def update(self, params: list[torch.Tensor], fixed: list[torch.Tensor], exp_avgs: list[torch.Tensor],
               exp_avg_sqs: list[torch.Tensor], steps: list[torch.Tensor], lrs: torch.Tensor,
               fields: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]:
        """One update, in place on the given tensors (the pure function torch.compile compiles whole)."""
        grads, metrics = torch.func.grad(self._loss, has_aux=True)(params, fixed, fields)
        self._adam_and_polyak_(params, fixed, grads, exp_avgs, exp_avg_sqs, steps, lrs)
        return {k: v.detach() for k, v in metrics.items()}

    def __call__(self, batch: Batch) -> dict[str, torch.Tensor]:
        """`agent.train_step(batch)`: one update at the current step's learning rates, then step += 1."""
        agent = self.agent
        rates = protocol.learning_rates(agent)
        if rates is not None:
            self.lrs.copy_(torch.tensor(rates, dtype=torch.float32))
            for group, lr in zip(agent.optimizer.param_groups, rates):  # as the agent's own train_step leaves it
                group["lr"] = lr
        self._nets.train()
        fields = tuple(getattr(batch, f.name) for f in dataclasses.fields(batch))
        exp_avgs, exp_avg_sqs, steps = self._adam_state()
        metrics = self._update(self.params, self.fixed_tensors, exp_avgs, exp_avg_sqs, steps, self.lrs, fields)
        if hasattr(agent, "step"):
            agent.step += 1
        return metrics


class StackedFunctionalStep(_PureUpdate):
    """`StackedAgents.train_step` as one compiled pure function of the stacked tensors: K seeds' update in one graph.

    The tensors are the StackedAgents' own: its stacked parameters (aliased, updated in place), its stacked
    targets and shared buffers, and its optimizer's state tensors (`adam_state`: (K, ...) moments and one step
    count), so `sync_agents()`, checkpoints and resume see what `StackedAgents.train_step` would have left:

        losses_k, metrics = vmap(_one_loss)(theta, theta_targ, shared, batch)   the agent's OWN loss per seed
                                                                                 (StackedAgents._one_loss)
        g = grad_theta sum_k losses_k          slice k: seed k's gradient alone (the seeds share no weight)
        Adam and Polyak (`adam_and_polyak_`)   element by element, so one step over (K, ...) tensors is K steps

    in one function under torch.compile(fullgraph=True). `per_seed_grad=True` takes the gradient inside vmap
    instead (vmap(grad(loss))): the same numbers, another graph. Calling it does what `stacked.train_step(batch)`
    does: the learning rates of the current step (`StackedAgents._set_learning_rates`: the agent's
    `learning_rates()` schedule), one update, `stacked.steps += 1`, and the metrics ({name: (K,)}) returned.
    What does not fit is refused with the reason (`why_not_functional`: a gradient clip, an optimizer other than
    Adam, weight decay; dropout, which StackedAgents refuses itself).

        stacked = StackedAgents(agents)
        stacked.train_step = StackedFunctionalStep(stacked)     # what `updaters.make_updater(compile=True)` does
    """

    def __init__(self, stacked: StackedAgents, compile: bool = True, per_seed_grad: bool = False,
                 **compile_kwargs: Any):
        reason = why_not_functional(stacked.template)
        if reason:
            raise ValueError(f"{type(stacked.template).__name__}'s stacked update cannot run as one pure function: "
                             f"{reason}")
        self.stacked = stacked
        self.beta1, self.beta2, self.eps = adam_settings(stacked.optimizer)
        self.tau = stacked.tau
        self.per_seed_grad = per_seed_grad
        self.compiled = compile
        self._source: tuple | None = None  # the stacked tensors the aliases below were made from
        self._update = (torch.compile(self.update, **{"fullgraph": True, "dynamic": False, **compile_kwargs})
                        if compile else self.update)

    def _aliases(self) -> None:
        """Detached aliases of the stacked tensors, the learning rate of each, the Polyak pairs as indices; made
        again when `StackedAgents.load_agents` (a resume) has stacked new tensors."""
        stacked = self.stacked
        source = (stacked.params, stacked.fixed, stacked.optimizer)
        if self._source is not None and all(a is b for a, b in zip(source, self._source)):
            return
        self._source = source
        self.trained, self.fixed_names, self.shared_names = list(stacked.params), list(stacked.fixed), \
            list(stacked.shared)
        self._parameters = [stacked.params[n] for n in self.trained]
        self.params = [p.detach() for p in self._parameters]
        self.fixed = [stacked.fixed[n] for n in self.fixed_names]
        self.shared = [stacked.shared[n] for n in self.shared_names]
        group_of = {id(p): i for i, g in enumerate(stacked.optimizer.param_groups) for p in g["params"]}
        self.group = [group_of[id(p)] for p in self._parameters]
        self.lrs = torch.zeros(len(stacked.optimizer.param_groups), dtype=torch.float32,
                               device=self._parameters[0].device)
        param_index = {id(p): i for i, p in enumerate(self._parameters)}
        fixed_index = {id(t): i for i, t in enumerate(self.fixed)}
        self.polyak_pairs = [(fixed_index[id(t)], param_index[id(o)]) for t, o in stacked.targets]

    def _summed_loss(self, params: list[torch.Tensor], fixed: list[torch.Tensor], shared: list[torch.Tensor],
                     fields: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """sum_k of seed k's own loss (StackedAgents' vmap of `_one_loss`), and the (K,) metrics."""
        losses, metrics = self._seed_losses(params, fixed, shared, fields)
        return losses.sum(), metrics

    def _seed_losses(self, params: list[torch.Tensor], fixed: list[torch.Tensor], shared: list[torch.Tensor],
                     fields: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """The (K,) losses and metrics: StackedAgents' own vmap of `_one_loss` over the seeds (`stacked._loss`)."""
        return self.stacked._loss(dict(zip(self.trained, params)), dict(zip(self.fixed_names, fixed)),
                                  dict(zip(self.shared_names, shared)), fields)

    def _one_seed_loss(self, params: list[torch.Tensor], fixed: list[torch.Tensor], shared: list[torch.Tensor],
                       fields: tuple[torch.Tensor, ...]) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """One seed's loss (`StackedAgents._one_loss`), for the gradient taken inside vmap (`per_seed_grad`)."""
        return self.stacked._one_loss(dict(zip(self.trained, params)), dict(zip(self.fixed_names, fixed)),
                                      dict(zip(self.shared_names, shared)), fields)

    def update(self, params: list[torch.Tensor], fixed: list[torch.Tensor], shared: list[torch.Tensor],
               exp_avgs: list[torch.Tensor], exp_avg_sqs: list[torch.Tensor], steps: list[torch.Tensor],
               lrs: torch.Tensor, fields: tuple[torch.Tensor, ...]) -> dict[str, torch.Tensor]:
        """One update of the K seeds, in place on the given tensors (the pure function torch.compile compiles)."""
        if self.per_seed_grad:
            grads, metrics = vmap(torch.func.grad(self._one_seed_loss, has_aux=True), in_dims=(0, 0, None, 0),
                                  randomness="error")(params, fixed, shared, fields)
        else:
            grads, metrics = torch.func.grad(self._summed_loss, has_aux=True)(params, fixed, shared, fields)
        self._adam_and_polyak_(params, fixed, grads, exp_avgs, exp_avg_sqs, steps, lrs)
        return {k: v.detach() for k, v in metrics.items()}

    def __call__(self, batch: Batch) -> dict[str, torch.Tensor]:
        """`stacked.train_step(batch)`: one update of all K seeds (batch fields (K, B, ...)); {metric: (K,)}."""
        stacked = self.stacked
        self._aliases()
        stacked._set_learning_rates()
        self.lrs.copy_(torch.tensor([g["lr"] for g in stacked.optimizer.param_groups], dtype=torch.float32))
        stacked._nets[0].train()  # as StackedAgents.train_step
        fields = tuple(getattr(batch, f.name) for f in dataclasses.fields(batch))
        exp_avgs, exp_avg_sqs, steps = adam_state(stacked.optimizer, self._parameters)
        metrics = self._update(self.params, self.fixed, self.shared, exp_avgs, exp_avg_sqs, steps, self.lrs, fields)
        stacked.steps += 1
        return metrics


__all__ = ["FunctionalStep", "StackedFunctionalStep", "adam_and_polyak_", "adam_settings", "adam_state",
           "why_not_functional"]
