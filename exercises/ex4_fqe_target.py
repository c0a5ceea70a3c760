"""Exercise 4 — FQE's target: the value of a policy that never acted, from a log that another policy wrote.

Task. Fitted Q evaluation (FQE) estimates how good a policy pi is without ever running it: it fits Q^pi(s, a),
the expected discounted return of taking a in s and following pi afterwards, by regression on the log's
transitions (s, a, r, s'), and reads the value of pi at the log's start states,
V^pi(s0) = sum_a pi(a | s0) Q^pi(s0, a). Everything but one line is the TD regression you know from lesson 1:
the loss (Q(s, a) - y)^2 on the logged (s, a), a Polyak-averaged copy Q' of the network, Adam. The one line is
the regression target y, and it is yours to write:

    y = r + gamma * (1 - terminal) * (the value of s' *under pi*, read from the target network)

Write `fqe_target` below. Four things decide whether the number FQE returns is pi's value or something else:
  - which action follows s': pi's (it is pi that is evaluated), or the one the log took next?
  - how its value is read: Q' averaged over pi(a' | s'), or its largest entry?
  - what follows a terminal s' (the pole fell: nothing), and what follows a time-out (the state had a future)?
  - which network gives Q(s', .): the one being trained, or its slowly moving copy?
One of the wrong answers to each is a method you have met; the check tells you which one yours looks like.

What your function receives (B = batch size, A = 2 actions for CartPole); every tensor has no gradient:
  q_next_online        (B, A) float32  Q(s', .) of the network being trained
  q_next_target        (B, A) float32  Q'(s', .) of its Polyak-averaged copy (the target network)
  next_policy_probs    (B, A) float32  pi(a' | s') of the evaluated policy; each row sums to 1 (a greedy policy's
                                       rows are one-hot)
  next_logged_actions  (B,)   int64    a'_log, the action the log took at s' (its behaviour policy's)
  rewards              (B,)   float32  r
  terminations         (B,)   float32  1.0 where the episode ended by failure at s' (no bootstrap); 0.0
                                       otherwise, also at the 500-step time limit (s' had a future)
  gamma                float           the discount, 0.99
It returns y, a (B,) float tensor.

The experiment (offline_rl/course/exercise_runs/ex4.py) runs the package's FQE (offline_rl.ope.fit_fqe) with your
target on CartPole's 70/30 log (70% random actions, 30% the collector's heuristic) for three policies: the
heuristic itself, the log's own behaviour policy, and the uniformly random policy. It sets each estimate beside
the policy's measured online discounted return and asks whether FQE orders them as the environment does.
Things to try once it passes: put one mistake back and watch the three estimates (with the logged next action, do
the three policies still differ?); compare the behaviour's estimate with the log's own discounted returns from its
start states (`log.discounted_returns(0.99)[log.episode_starts].mean()`); evaluate the weak heuristic of
offline_rl.course.cartpole (push towards the lean, ignoring the angular velocity), a policy that leaves the log's
states, and compare with its online value.
Run:   offline-rl exercise 4 [--quick]     (or python exercises/ex4_fqe_target.py)
Check: offline-rl check 4
"""

from __future__ import annotations

import torch

from offline_rl.course.exercise_runs import ex4 as experiment


def fqe_target(q_next_online: torch.Tensor, q_next_target: torch.Tensor, next_policy_probs: torch.Tensor,
               next_logged_actions: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor,
               gamma: float) -> torch.Tensor:
    """y = r + gamma * (1 - terminal) * V'(s'), V'(s') the value of s' under the evaluated policy pi. (B,)."""
    # YOUR CODE HERE. The value of s' under pi is an expectation over the actions pi takes at s' (weighted by
    # next_policy_probs, one value per row). Not every input is needed: some are there because a common mistake
    # uses them.
    raise NotImplementedError("fqe_target: return the (B,) target y = r + gamma * (1 - terminal) * V'(s') under pi")

if __name__ == "__main__":
    experiment.main(fqe_target=fqe_target)  # the provided experiment, with your target
