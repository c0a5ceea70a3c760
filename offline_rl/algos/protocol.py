"""The agent protocol: what every agent of `offline_rl.algos` is, written down once.

An agent is a plain object (not an nn.Module) that holds its networks as attributes:

    agent = Agent(obs_dim, <action size>, config=None, device="cpu", obs_mean=None, obs_std=None,
                  [action_low=None, action_high=None,] **fields)   # the action box: continuous actions only
    agent = Agent.from_spec(spec, config=None, device="cpu", **fields)   # a dataset's sizes and statistics
    agent.config            # a dataclass of every hyper-parameter (keyword `fields` replace single ones)
    agent.normalizer        # ObsNormalizer: (s - mean) / std when config.normalize_obs, else the identity
    agent.optimizer         # one torch optimizer over every trained parameter
    agent.losses(batch)     # {"loss_*": each loss term with its graph, other names: detached 0-d metrics}
    agent.loss(batch)       # (the total loss to minimise, {name: detached 0-d metric})
    agent.train_step(batch) # one update; returns the metrics, still on the device (the loop syncs once a window)
    agent.act(raw_obs)      # deterministic actions for a batch of raw observations (normalized inside)
    agent.policy()          # the evaluation policy (`offline_rl.evaluation.Policy`)
    agent.state_dict()      # {"nets": {name: module state}, "optimizer": ..., "step": int} (`agent_state`)
    agent.load_state_dict(state)

The Decision Transformer follows all of it but `act`: its actions depend on the episode so far (returns-to-go,
the last `context` steps), so it acts through `policy()` (a `DTPolicy` that keeps that history).

Hooks that the training loop reads from an agent, so that no algorithm is a special case of the loop (each has
a default here for agents without it):
- `target_networks(agent)`: the (target, online) module pairs Polyak moves by `config.target_tau` after each
  update (`agent.target_networks()`; default: none);
- `learning_rates(agent)`: the learning rate of each optimizer parameter group at the agent's current `step`,
  a schedule (`agent.learning_rates()`; default: None, constant rates);
- `max_grad_norm(agent)`: the gradient-norm clip of an update (`agent.max_grad_norm()`; default: None).
`offline_rl.stacked.StackedAgents` applies exactly these to K stacked seeds; each agent's own `train_step`
applies them to one.

Metric names mean one thing everywhere (docs/config_and_metrics.md lists them all): `q_mean` is the mean of
Q at the data's actions, `q_data_max` its maximum, and `q_max` / `q_min` the extremes of Q over *every* action
of the batch's states (discrete actions only: a continuous agent cannot take that maximum, so it logs no
`q_max`); `v_mean` is V(s) (for DQN-style agents max_a Q(s, a)), `adv_mean` the data action's advantage.
"""

from __future__ import annotations

from typing import Any, Protocol, Sequence, runtime_checkable

import torch
import torch.nn as nn


@runtime_checkable
class Agent(Protocol):
    """See the module docstring: the attributes and methods every agent has."""

    config: Any
    device: torch.device
    optimizer: torch.optim.Optimizer

    def losses(self, batch: Any) -> dict[str, torch.Tensor]: ...

    def loss(self, batch: Any) -> tuple[torch.Tensor, dict[str, torch.Tensor]]: ...

    def train_step(self, batch: Any) -> dict[str, torch.Tensor]: ...

    def policy(self) -> Any: ...

    def state_dict(self) -> dict[str, Any]: ...

    def load_state_dict(self, state: dict[str, Any]) -> None: ...


def total_loss(losses: dict[str, torch.Tensor], weights: dict[str, float] | None = None
               ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
    """`loss(batch)` from `losses(batch)`: sum_k w_k * loss_k over the `loss_*` terms (w_k = 1 unless given),
    and every entry detached as a metric."""
    weights = weights or {}
    terms = [weights.get(k, 1.0) * v for k, v in losses.items() if k.startswith("loss_")]
    return sum(terms[1:], terms[0]), {k: v.detach() for k, v in losses.items()}  # ((l1 + l2) + l3): no extra op


def agent_state(agent: Any, nets: Sequence[str], **extra: Any) -> dict[str, Any]:
    """The one state layout: {"nets": {name: module state (None for an absent module)}, "optimizer": ...,
    "step": int, **extra} (`extra`: e.g. a scheduler's state)."""
    modules = {name: getattr(agent, name) for name in nets}
    return {"nets": {name: m.state_dict() if m is not None else None for name, m in modules.items()},
            "optimizer": agent.optimizer.state_dict(), "step": int(getattr(agent, "step", 0)), **extra}


def load_agent_state(agent: Any, state: dict[str, Any], nets: Sequence[str]) -> None:
    """Load `agent_state`'s layout into the agent's modules, optimizer and step counter."""
    if "nets" not in state:
        raise ValueError(f"this {type(agent).__name__} state has the keys {sorted(state)}, not the layout "
                         "{nets, optimizer, step} of offline_rl.algos.protocol.agent_state (an older checkpoint?)")
    for name in nets:
        module, saved = getattr(agent, name), state["nets"].get(name)
        if module is not None and saved is not None:
            module.load_state_dict(saved)
    agent.optimizer.load_state_dict(state["optimizer"])
    if hasattr(agent, "step"):
        agent.step = int(state.get("step", 0))


def action_bound(action_low: Sequence[float] | None, action_high: Sequence[float] | None) -> float:
    """max_i max(|low_i|, |high_i|) of a box of actions (1.0 when none is given): the bound of the symmetric
    actors max_action * tanh(.) of BC and the Decision Transformer (continuous IQL maps the box affinely)."""
    bounds = [abs(float(x)) for x in (*(action_low or ()), *(action_high or ()))]
    return max(bounds) if bounds else 1.0


def trained_parameters(agent: Any) -> list[torch.Tensor]:
    """Every parameter the agent's optimizer trains, in its groups' order."""
    return [p for group in agent.optimizer.param_groups for p in group["params"]]


def target_networks(agent: Any) -> list[tuple[nn.Module, nn.Module]]:
    """The agent's (target, online) pairs that Polyak averaging moves; none when it has no such hook."""
    hook = getattr(agent, "target_networks", None)
    return list(hook()) if callable(hook) else []


def learning_rates(agent: Any) -> list[float] | None:
    """The optimizer groups' learning rates at the agent's current step (a schedule), or None (constant)."""
    hook = getattr(agent, "learning_rates", None)
    return list(hook()) if callable(hook) else None


def max_grad_norm(agent: Any) -> float | None:
    """The gradient-norm clip of the agent's update, or None."""
    hook = getattr(agent, "max_grad_norm", None)
    value = hook() if callable(hook) else None
    return None if value is None else float(value)


__all__ = ["Agent", "action_bound", "agent_state", "learning_rates", "load_agent_state", "max_grad_norm",
           "target_networks", "total_loss", "trained_parameters"]
