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
"""

from __future__ import annotations

import dataclasses
from typing import Any

import torch
from torch.func import functional_call

from offline_rl.algos import protocol
from offline_rl.data import Batch
from offline_rl.stacked import _Nets, why_not_stackable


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


class FunctionalStep:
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
        betas = {tuple(g["betas"]) for g in optimizer.param_groups}
        eps = {g["eps"] for g in optimizer.param_groups}
        if len(betas) != 1 or len(eps) != 1:
            raise ValueError("FunctionalStep needs one (betas, eps) for all of Adam's groups")
        (self.beta1, self.beta2), self.eps = betas.pop(), eps.pop()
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
        """Adam's (exp_avg, exp_avg_sq, step) of every parameter: the optimizer's own state tensors, created
        (zeros, step 0) as `torch.optim.Adam` creates them on its first step when the agent has not stepped.
        Read at every call: loading a checkpoint (resume, a divergence rollback) replaces these tensors."""
        state, params = self.agent.optimizer.state, self._trained_parameters
        for p in params:
            if not state.get(p):
                state[p] = {"step": torch.tensor(0.0, dtype=torch.float32, device=p.device),
                            "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                            "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format)}
        return ([state[p]["exp_avg"] for p in params], [state[p]["exp_avg_sq"] for p in params],
                [state[p]["step"] for p in params])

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
        beta1, beta2 = self.beta1, self.beta2
        with torch.no_grad():
            torch._foreach_add_(steps, 1.0)
            # m <- m + (1 - beta1) (g - m);  v <- beta2 v + (1 - beta2) g^2
            torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
            torch._foreach_mul_(exp_avg_sqs, beta2)
            torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1.0 - beta2)
            # theta <- theta - lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
            bias1 = torch._foreach_pow(beta1, steps)
            bias2 = torch._foreach_pow(beta2, steps)
            torch._foreach_neg_(bias1)
            torch._foreach_add_(bias1, 1.0)
            torch._foreach_neg_(bias2)
            torch._foreach_add_(bias2, 1.0)
            torch._foreach_sqrt_(bias2)
            denominators = torch._foreach_sqrt(exp_avg_sqs)
            torch._foreach_div_(denominators, bias2)
            torch._foreach_add_(denominators, self.eps)
            step_sizes = torch._foreach_div([lrs[g] for g in self.group], bias1)
            torch._foreach_neg_(step_sizes)
            updates = torch._foreach_div(exp_avgs, denominators)
            torch._foreach_mul_(updates, step_sizes)
            torch._foreach_add_(params, updates)
            if self.polyak_pairs:  # theta_target <- theta_target + tau (theta - theta_target)
                torch._foreach_lerp_([fixed[i] for i, _ in self.polyak_pairs],
                                     [params[j] for _, j in self.polyak_pairs], self.tau)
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


__all__ = ["FunctionalStep", "why_not_functional"]
