"""Exercise 1 — naive fails, conservative saves it.

Task. On a frozen CartPole-v1 log where the `max` of Q-learning meets actions the data hardly ever took
(the collector's heuristic with 10% random actions, 20 episodes per seed: in every state the other action
was taken 5% of the time), train a Q-network twice with the *same* code and your loss. The two runs
differ in one thing only, the conservative penalty:
  - naive:        alpha = 0;
  - conservative: alpha = 1;
  - both: a Polyak target network (rate 0.05), Adam 3e-4, the same batch size and number of steps.
Log the maximum predicted Q during training, and ask of the two runs: does a Q pass the largest return the
environment can pay, 1 / (1 - gamma) = 100? Does its greedy policy balance the pole, and for how long?

Why this data, and not the newsletter's 70/30 mix (70% random actions, 30% the heuristic)? In that log both
actions are common in every state (at least 35% each), so the max never meets an action the data lacks,
yet lesson 1's Q-network with a target network still passes 100 on it (peaks of 261-2830 in its record).
Both runs here have that target network, so on the 70/30 mix what the penalty is for would be mixed with what
a target network does not fix (this exercise does not measure that mix). The narrow log is where the max meets
the action the data hardly ever took: the failure the penalty is for.

Why a target rate of 0.05, when CQL's default is 0.005 (and lesson 2 uses 0.1)? A Polyak target passes value
on with a time constant of about 1 / (tau (1 - gamma)) steps: 1 / (0.005 * 0.01) = 20,000 steps at the default,
1 / (0.05 * 0.01) = 2,000 here, 1,000 in lesson 2 (whose 3000 steps are 3 time constants: Q converges there).
A Q that tracks r + gamma * Q_target, starting near 0, can therefore reach at most about
100 (1 - exp(-steps / 2,000)) from the rewards alone: about 53 after this exercise's 1500 steps and 26 after
600 (--quick). At the default rate the bound would be 7 and 3: no run could over-estimate in this budget.
Read the bound both ways. A naive Q above 100 within 1500 steps is far more than the rewards can have carried
by then: it is over-estimation. A conservative Q below 100 proves little, since the lag alone keeps an honest
Q under about 53 (26 with --quick; the logged peak q_max may sit a little above it, as it is a maximum over a
batch and the penalty lifts the data's action): this exercise shows the penalty's effect on the max, not a
converged Q. Lesson 2 runs the converged version, and there alpha = 1 diverges in 3 of 5 seeds, which is why it
also trains alpha = 10.

You write three functions (marked YOUR CODE HERE in exercises/ex1_naive_vs_conservative.py):
  td_target(q_next, rewards, terminations, gamma)  y = r + gamma * max_a' Q(s', a') * (1 - terminal)
  conservative_penalty(q_all, actions)             mean_B( logsumexp_a Q(s, a) - Q(s, a_data) )
  q_loss(q_all, q_next, batch, gamma, alpha)       mean_B (Q(s, a_data) - y)^2 + alpha * penalty

What your functions receive (B = batch size, A = 2 actions for CartPole):
  q_all   (B, A) float32  Q(s, .) from the network being trained (with gradient)
  q_next  (B, A) float32  Q(s', .) from the target network (no gradient)
  batch   an offline_rl.data.Batch, every field a tensor with B rows:
    batch.observations       (B, 4) float32  s (cart position, cart velocity, pole angle, pole angular velocity)
    batch.actions            (B,)   int64    a, the action the data took in s (0 = push left, 1 = push right)
    batch.rewards            (B,)   float32  r (1.0 for every CartPole step)
    batch.next_observations  (B, 4) float32  s'
    batch.terminations       (B,)   float32  1.0 where the episode ended by failure in s' (no bootstrap);
                                             0.0 otherwise, also at the 500-step time limit (s' had a future)
Everything else (data, network, target network, training loop, evaluation, the figure and the numbers) is
provided: offline_rl/course/exercise_runs/ex1.py, the experiment that the last lines of this file hand your
q_loss to. It also trains behavioral cloning, and filtered BC (%BC: BC on the best quarter of the episodes by
return, ties kept), on the same data, seeds and budget: the controls every "beats" needs. Its claims (the
conservative run beats the naive one, BC and %BC) get three verdicts: holds, fails, or not resolved with the smallest
gap the seeds could have detected. Before you look at the figure, say which of the four you expect to balance
longest, and why.
Run:   offline-rl exercise 1 [--quick]     (or python exercises/ex1_naive_vs_conservative.py)
Check: offline-rl check 1
"""

from __future__ import annotations

import torch

from offline_rl.course.exercise_runs import ex1 as experiment
from offline_rl.course.exercise_runs.ex1 import GAMMA


def td_target(q_next: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + gamma * max_a' Q(s', a') * (1 - terminal), with no gradient. q_next: (B, A); others (B,)."""
    # YOUR CODE HERE. y is a fixed regression target: no gradient may flow into it (torch.no_grad() or .detach()).
    # Where the episode ended by failure (terminal 1.0) nothing follows s': y is the reward alone.
    raise NotImplementedError("td_target: return r + gamma * max_a' Q(s', a') * (1 - terminal), detached")


def conservative_penalty(q_all: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data). q_all: (B, A); actions: (B,) long."""
    # YOUR CODE HERE. The logsumexp runs over the actions (the last dimension), one value per row; Q(s, a_data) picks
    # each row's entry at the data's action (gather). Then the mean over the batch.
    raise NotImplementedError("conservative_penalty: mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data)")


def q_loss(q_all: torch.Tensor, q_next: torch.Tensor, batch, gamma: float = GAMMA, alpha: float = 0.0) -> torch.Tensor:
    """The TD loss mean (Q(s, a_data) - y)^2, plus alpha times the conservative penalty."""
    # YOUR CODE HERE. The TD error is Q at the action the data took in s (batch.actions), not at the best action.
    raise NotImplementedError("q_loss: mean (Q(s, a_data) - td_target)^2 + alpha * conservative_penalty "
                              "(it uses td_target and conservative_penalty: write those first; "
                              "`offline-rl check 1` checks each of the three)")


if __name__ == "__main__":
    experiment.main(q_loss=q_loss)  # the provided experiment, with your loss
