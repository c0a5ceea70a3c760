"""Exercise 1 — naive fails, conservative saves it (reference solution).

The task and its reasons are in exercises/ex1_naive_vs_conservative.py; the experiment these functions are handed to is
offline_rl/course/exercise_runs/ex1.py. The recorded result of the full run (`offline-rl solution 1`, 5 seeds, 1500
steps, 2026-12-25), in bench/results/ex1_full_summary.json (figure bench/results/ex1_naive_vs_conservative.png): naive
9.6 ± 0.3 with peak q_max 8.6e4-1.3e5; conservative 375.3 ± 184.8 with peak q_max 57-61 in four seeds and 120.6 in the
fifth (past 100: alpha = 1 does not hold Q down in every seed, as lesson 2 finds at convergence), where it returns 9.2;
BC 499.8 ± 0.5; %BC 499.9 ± 0.2 (on this data 13-19 of each seed's 20 episodes reach 500 and tie for the best quarter,
so %BC clones 71-97% of the transitions: nearly BC); behaviour 478.4 ± 11.4. Its three claims, paired by seed with the
25-point effect, are all not resolved, each with a detectable gap of 185 (the diverged seed's): the conservative run is
ahead of the naive one in 4 of 5 seeds, by 424-491, and both fail in the fifth (9.2 against 9.6), so "conservative saves
naive" holds in four seeds, not in every one; it is higher than BC and %BC in no seed (equal at 500 in seed 0, 10-491
below in the others), but the diverged seed spreads the differences (-124.5 ± 184.9) too wide for a fail. On this data
imitation is already good (its frequent action is the good heuristic's; lesson 2 has data where imitation is wrong), and
the penalty is itself a classifier of the data's actions.
Run:   offline-rl solution 1 [--quick]
"""

from __future__ import annotations

import torch

from offline_rl.course.exercise_runs import ex1 as experiment
from offline_rl.course.exercise_runs.ex1 import GAMMA


def td_target(q_next: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + gamma * max_a' Q(s', a') * (1 - terminal), with no gradient. q_next: (B, A); others (B,)."""
    return (rewards + gamma * (1.0 - terminations) * q_next.max(dim=-1).values).detach()


def conservative_penalty(q_all: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data). q_all: (B, A); actions: (B,) long."""
    q_data = q_all.gather(1, actions.long().view(-1, 1)).squeeze(1)
    return (torch.logsumexp(q_all, dim=-1) - q_data).mean()


def q_loss(q_all: torch.Tensor, q_next: torch.Tensor, batch, gamma: float = GAMMA, alpha: float = 0.0) -> torch.Tensor:
    """The TD loss mean (Q(s, a_data) - y)^2, plus alpha times the conservative penalty."""
    q_data = q_all.gather(1, batch.actions.long().view(-1, 1)).squeeze(1)
    y = td_target(q_next, batch.rewards, batch.terminations, gamma)
    return (q_data - y).pow(2).mean() + alpha * conservative_penalty(q_all, batch.actions)


if __name__ == "__main__":
    experiment.main(q_loss=q_loss)  # the provided experiment, with the reference loss
