"""Exercise 2 — the cql_alpha sweep and its U-shape.

Task. On a frozen CartPole-v1 log of a *weak* behaviour policy that rarely tries anything else (a poor
heuristic that pushes towards the side the pole leans to, ignoring its angular velocity, about 45 steps
per episode, with only 10% random actions: in every state the data took the heuristic's action 95% of
the time, 100 episodes per seed), train the package's CQL agent with cql_alpha in
[0, 0.3, 1, 3, 10, 30, 100], 5 seeds (each seed collects its own dataset), and plot the final rollout
return against alpha. The textbook picture is a U turned upside down in return (a U in regret):
  - too little conservatism and the greedy policy follows the errors of Q on the actions the data
    hardly ever took;
  - too much and Q can only rank the data's own actions: the policy copies the behaviour's majority
    action, the poor heuristic's.
"U-shaped" is a measured statement: both ends of the sweep must be lower than the best alpha by more
than the seed spread. Per seed, the gap is return(best alpha) - return(end) (the same seed's data on both
sides); an end is lower "beyond the spread" when the mean gap over seeds exceeds the gap's std over seeds.

You write two functions (marked YOUR CODE HERE in exercises/ex2_cql_alpha_sweep.py):
  train_and_evaluate(alpha, seed, steps, batch_size, eval_episodes) -> {"return", "q_max"}
      CQL with `cql_alpha=alpha` (and the CQL settings below) on `cartpole.dataset(seed=seed, **DATA)`
      through `cartpole.run("cql", ds, steps, seed=seed, batch_size=..., eval_episodes=...,
      cql_alpha=alpha, **CQL)`;
      "return" is the run's final greedy return (`final_return`), "q_max" its peak logged q_max
      (`peak("q_max")`).
  u_shape(alphas, returns) -> {"best_alpha", "best_return", "left_gap", "left_spread", "right_gap",
                               "right_spread", "is_u"}
      `returns` is an array (seeds, alphas). best = the alpha with the largest mean over seeds; for each
      end (the first and the last alpha) the per-seed gaps return[:, best] - return[:, end], their mean
      (`*_gap`) and std over seeds (`*_spread`, numpy's default std); is_u is True when the best alpha is
      neither end and both gaps exceed their spreads.
Provided (offline_rl/course/exercise_runs/ex2.py, the experiment the last lines of this file hand your two
functions to): the design (ALPHAS, SEEDS, DATA, CQL, the FULL and QUICK budgets), `sweep`, which runs your
train_and_evaluate for every (seed, alpha) in worker processes (one per core), `bc_returns`, the controls
(behavioral cloning on the same data and budget: where the best alpha does not beat it, conservatism only
bought imitation; and filtered BC, %BC, the same BC on the best quarter of the episodes by return), and `main`,
which prints the table, the claims that the best alpha and the offline choice beat BC and %BC (three verdicts:
holds, fails, or not resolved with the smallest gap the seeds could have detected), saves the figure and the
numbers (results/exercise_02/sweep.json). The Q panel has a log axis and the ceiling 1/(1 - gamma) = 100: where is Q
above what CartPole can pay, and what does the policy return there? Is the curve a U beyond the seed spread?
Say what you expect before the full run.
Run:   offline-rl exercise 2 [--quick]   (or python exercises/ex2_cql_alpha_sweep.py; the full sweep: 35 runs +
                                          5 each of BC and %BC, about 13 CPU-minutes: 19 min of wall time on 2
                                          cores shared with other jobs, bench/results/ex2_full_time.txt)
Check: offline-rl check 2     (it reads the sweep.json of your full run and compares it with the
                               solution's record, bench/results/ex2_sweep.json)
"""

from __future__ import annotations

import numpy as np

from offline_rl.course import cartpole  # noqa: F401 - for train_and_evaluate
from offline_rl.course.exercise_runs import ex2 as experiment
from offline_rl.course.exercise_runs.ex2 import CQL, DATA  # noqa: F401 - for train_and_evaluate


def train_and_evaluate(alpha: float, seed: int = 0, steps: int = 3000, batch_size: int = 256,
                       eval_episodes: int = 10) -> dict[str, float]:
    """One CQL run on `cartpole.dataset(seed=seed, **DATA)`:
    {"return": final greedy return, "q_max": peak logged q_max}."""
    # YOUR CODE HERE. The run: cartpole.run("cql", ds, steps, seed=seed, batch_size=batch_size,
    # eval_episodes=eval_episodes, cql_alpha=alpha, **CQL); its result has `final_return` and `peak("q_max")`.
    # Pass the seed to both the data and the run: each seed is its own dataset and its own network.
    raise NotImplementedError("train_and_evaluate: cartpole.run('cql', ..., cql_alpha=alpha); "
                              "return its final_return and peak('q_max')")


def u_shape(alphas, returns: np.ndarray) -> dict:
    """The best alpha of the seed means, and whether both ends are below it by more than the seed spread."""
    # YOUR CODE HERE. returns is (seeds, alphas): the mean over seeds is axis 0. The gaps are paired per seed
    # (return[:, best] - return[:, end], the same seed's data on both sides), then their mean and std (np.std).
    # An end alpha cannot be the peak of a U. Return plain floats and a bool.
    raise NotImplementedError("u_shape: the best alpha of the seed-mean return; per-seed gaps to each end, "
                              "their mean and std; is it an interior peak beyond the spread?")


if __name__ == "__main__":
    experiment.main(train_and_evaluate=train_and_evaluate, u_shape=u_shape)  # the provided sweep, with your two
