"""Implicit Q-Learning (Kostrikov, Nair & Levine, 2021): `offline-rl train iql` for either action space.

IQL never evaluates Q at actions outside the data:
    L_V  = E_(s,a)~D [ L2_tau( Q_target(s, a) - V(s) ) ],   L2_tau(u) = |tau - 1(u < 0)| * u^2
    L_Q  = E_(s,a,r,s')~D [ ( r + gamma * (1 - terminal) * V(s') - Q(s, a) )^2 ]
    L_pi = -E_(s,a)~D [ min(exp(beta * (Q_target(s, a) - V(s))), 100) * log pi(a | s) ]
With tau > 0.5, V(s) is an upper expectile of Q over the *data's* actions: a soft max over what was
actually done, instead of the max over every action that naive Q-learning takes.

`offline-rl train iql` picks the discrete agent (iql_discrete) or the continuous one (iql_continuous)
from the dataset's action space; the losses they share are in offline_rl.algos.iql_losses.
"""

from __future__ import annotations

from offline_rl.algos import iql_continuous, iql_discrete
from offline_rl.data import EpochSampler


def make_agent(spec, device="cpu", preset: str | None = None, dataset=None, **overrides):
    """The discrete or continuous IQL agent, chosen from the dataset's action space."""
    module = iql_discrete if spec.discrete else iql_continuous
    return module.make_agent(spec, device=device, preset=preset, dataset=dataset, **overrides)


def make_sampler(dataset, agent, seed: int = 0):
    """The sampler of the chosen agent: its module's `make_sampler` if it has one, else an EpochSampler."""
    module = iql_discrete if dataset.discrete else iql_continuous
    if hasattr(module, "make_sampler"):
        return module.make_sampler(dataset, agent, seed)
    return EpochSampler(dataset, agent.config.batch_size, seed=seed)
