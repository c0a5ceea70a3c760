"""Exercise 4 — FQE's target (reference solution).

The task is in exercises/ex4_fqe_target.py; the experiment this function is handed to is
offline_rl/course/exercise_runs/ex4.py, and the package's own FQE (offline_rl/ope/fqe.py, `fqe_target`) computes the
same target. The expectation over pi's next actions, from the target network, masked where the episode ended:
the logged next action would evaluate the behaviour policy (SARSA on the log), a max would make it Q-learning, no
mask would bootstrap past the pole's fall, and the online network would chase its own moving output.
The recorded result of the full run (`offline-rl solution 4`, 3 seeds, 6000 FQE steps each, 2026-12-25), in
bench/results/ex4_full_summary.json, FQE against the online discounted return (gamma 0.99): heuristic 93.3 +- 8.3
(87.8, 87.0, 105.0) against 99.3; behaviour 39.3 +- 0.2 against 39.3 +- 5.7; random 19.6 +- 0.0 against 19.3 +- 0.4.
FQE orders the three as the environment does in every seed. The two policies the log covers are estimated to
within the online spread; the heuristic, which keeps the pole up for 500 steps in states the 70%-random log
rarely reaches, is the one FQE gets least right: 12% low in two seeds, and in the third 105, above the
1 / (1 - gamma) = 100 that no policy can earn, with a TD loss still at 6.7-65 where the other two settle below 0.4.
Run:   offline-rl solution 4 [--quick]
"""

from __future__ import annotations

import torch

from offline_rl.course.exercise_runs import ex4 as experiment


def fqe_target(q_next_online: torch.Tensor, q_next_target: torch.Tensor, next_policy_probs: torch.Tensor,
               next_logged_actions: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor,
               gamma: float) -> torch.Tensor:
    """y = r + gamma * (1 - terminal) * V'(s'), V'(s') the value of s' under the evaluated policy pi. (B,)."""
    v_next = (next_policy_probs * q_next_target).sum(dim=-1)  # E_{a' ~ pi(.|s')} Q'(s', a')
    return rewards + gamma * (1.0 - terminations) * v_next


if __name__ == "__main__":
    experiment.main(fqe_target=fqe_target)  # the provided experiment, with the reference target
