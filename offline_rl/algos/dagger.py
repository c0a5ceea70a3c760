"""DAgger (Ross, Gordon & Bagnell, 2011): imitation with an expert you may ask, on the learner's own states.

Behavioral cloning fits pi on the states the *expert* visits. Its few errors take it to states the expert
seldom visits, where nobody taught it, and it errs again: the error compounds. With a per-step error
epsilon on the expert's states, BC's cost can grow like epsilon T^2 over a horizon T (Ross & Bagnell, 2010);
DAgger's grows like epsilon T, because it is taught on the states its own policy reaches:

    D_0 = the expert's demonstrations;  pi_0 = fit(D_0)
    for i = 1 .. N-1:
        run pi_{i-1}, keep the states s it visits     (beta_i = 0: the learner alone drives, as in most uses)
        D_i = D_{i-1}  U  {(s, pi*(s))}                 (the expert labels them: one query per state)
        pi_i = fit(D_i)                                 (on everything aggregated so far)

A fair comparison gives BC and DAgger the same number of expert labels: `labels` in total here, split
evenly over the `rounds` (round 0 is demonstrations).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Generic, TypeVar

import numpy as np

Policy = TypeVar("Policy")


@dataclass
class DaggerResult(Generic[Policy]):
    policy: Policy  # the last round's learner
    states: np.ndarray  # every labelled state, in the order asked
    labels: np.ndarray  # the expert's action at each
    new_per_round: list[int] = field(default_factory=list)  # labels added by each round


def dagger(demonstrate: Callable[[int], np.ndarray], run_learner: Callable[[Policy, int], np.ndarray],
           label: Callable[[np.ndarray], np.ndarray], fit: Callable[[np.ndarray, np.ndarray], Policy],
           labels: int, rounds: int) -> DaggerResult[Policy]:
    """DAgger with `labels` expert labels over `rounds` rounds (`rounds = 1` is behavioral cloning).

    `demonstrate(n)`: the states of the expert's own episodes, n of them; `run_learner(policy, n)`: n states
    the learner visits when it acts; `label(states)`: the expert's actions there; `fit(states, actions)`: a
    fresh learner trained on them.
    """
    if rounds < 1 or labels < rounds:
        raise ValueError(f"need rounds >= 1 and at least one label per round, got labels={labels}, rounds={rounds}")
    per_round = [labels // rounds + (1 if i < labels % rounds else 0) for i in range(rounds)]
    states = demonstrate(per_round[0])
    actions = label(states)
    policy = fit(states, actions)
    for n in per_round[1:]:
        visited = run_learner(policy, n)  # where the learner goes, not where the expert goes
        states = np.concatenate([states, visited])
        actions = np.concatenate([actions, label(visited)])
        policy = fit(states, actions)
    return DaggerResult(policy=policy, states=states, labels=actions, new_per_round=per_round)
