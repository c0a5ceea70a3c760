"""Exercise 1 — naive fails, conservative saves it.

Task. On a frozen CartPole-v1 log where the `max` of Q-learning meets actions the data hardly ever took
(the collector's heuristic with 10% random actions, 20 episodes per seed: in every state the other action
was taken 5% of the time), train a Q-network twice with the *same* code and your loss. The two runs
differ in one thing only, the conservative penalty:
  - naive:        alpha = 0;
  - conservative: alpha = 1;
  - both: a Polyak target network (rate 0.05), Adam 3e-4, the same batch size and number of steps.
Log the maximum predicted Q during training. Show that naive Q passes the largest return the environment
can pay, 1 / (1 - gamma) = 100, and that its greedy policy fails, while the conservative one stays
grounded and balances the pole longer.

Why this data, and not the newsletter's 70/30 mix (70% random actions, 30% the heuristic)? In that log both
actions are common in every state (at least 35% each), so the max never meets an action the data lacks,
and lesson 1 shows a Q-network with a target network staying low on it. Both runs here have that target
network, so on the 70/30 mix naive and conservative would look alike. The narrow log is where the max
meets the action the data hardly ever took: the failure the penalty is for.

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
Everything else (data, network, target network, training loop, evaluation) comes from the package. `main`
also trains behavioral cloning on the same data and budget, the control every "beats" needs: here it returns
more than the conservative run, because the data's frequent action is the good heuristic's (lesson 2 has data
where imitation is wrong). The full run, 5 seeds (2026-12-18): naive 9.6 +- 0.3 with peak q_max 8.6e4-1.3e5;
conservative 375.3 +- 184.8 with peak q_max 57-61 in four seeds and 120.6 in the fifth (past 100: alpha = 1
does not hold Q down in every seed, as lesson 2 finds at convergence); BC 499.8 +- 0.5. So "conservative
saves naive" holds; "conservative beats imitation" does not, on this data.
Run:   python exercises/ex1_naive_vs_conservative.py [--quick]
Check: offline-rl check 1
"""
from __future__ import annotations

import argparse

import numpy as np
import torch

from offline_rl.course import cartpole

GAMMA = 0.99
SHARED = dict(target_network=True, target_tau=0.05, lr=3e-4)  # the same for both runs
NAIVE = dict(alpha=0.0)
CONSERVATIVE = dict(alpha=1.0)


def td_target(q_next: torch.Tensor, rewards: torch.Tensor, terminations: torch.Tensor, gamma: float) -> torch.Tensor:
    """y = r + gamma * max_a' Q(s', a') * (1 - terminal), with no gradient. q_next: (B, A); others (B,)."""
    # YOUR CODE HERE
    raise NotImplementedError("td_target: return r + gamma * max_a' Q(s', a') * (1 - terminal), detached")


def conservative_penalty(q_all: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data). q_all: (B, A); actions: (B,) long."""
    # YOUR CODE HERE
    raise NotImplementedError("conservative_penalty: mean over the batch of logsumexp_a Q(s, a) - Q(s, a_data)")


def q_loss(q_all: torch.Tensor, q_next: torch.Tensor, batch, gamma: float = GAMMA, alpha: float = 0.0) -> torch.Tensor:
    """The TD loss mean (Q(s, a_data) - y)^2, plus alpha times the conservative penalty."""
    # YOUR CODE HERE
    raise NotImplementedError("q_loss: mean (Q(s, a_data) - td_target)^2 + alpha * conservative_penalty "
                              "(it uses td_target and conservative_penalty: write those first; "
                              "`offline-rl check 1` checks each of the three)")


# ---------------------------------------------------------------------- provided: the experiment
def train(alpha: float, seed: int = 0, steps: int = 3000, batch_size: int = 256, eval_episodes: int = 10,
          log_every: int = 100) -> cartpole.RunResult:
    """Train a Q-network with `q_loss(alpha)` and the SHARED settings on the seed's narrow CartPole log;
    log q_max; evaluate the greedy policy."""
    ds = cartpole.dataset(seed=seed, **cartpole.NARROW)
    return cartpole.run_loss_fn(lambda q_all, q_next, batch: q_loss(q_all, q_next, batch, GAMMA, alpha), ds, steps,
                                seed=seed, eval_episodes=eval_episodes, log_every=log_every,
                                batch_size=batch_size, **SHARED)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="results/exercise_01")
    # what `offline-rl exercise 1` passes as it does to every exercise and lesson; this one runs on the CPU
    p.add_argument("--device", default="cpu", choices=["cpu"], help="only cpu (the networks are tiny)")
    p.add_argument("--overwrite", action="store_true", help="(the figure is replaced anyway)")
    a = p.parse_args(argv)  # a mistyped option is an error, not ignored
    steps, batch, episodes = (600, 128, 4) if a.quick else (1500, 256, 20)
    seeds = [a.seed + i for i in range(3 if a.quick else 5)]  # 5 seeds as lessons 1-3; --quick: 3
    runs = {name: [train(seed=s, steps=steps, batch_size=batch, eval_episodes=episodes,
                         log_every=max(steps // 30, 1), **cfg) for s in seeds]
            for name, cfg in (("naive", NAIVE), ("conservative", CONSERVATIVE))}
    behaviour = [cartpole.dataset_facts(cartpole.dataset(seed=s, **cartpole.NARROW))["behaviour_return_mean"]
                 for s in seeds]
    for name, rs in runs.items():
        print(f"{name:12s} peak q_max per seed {[round(r.peak('q_max'), 1) for r in rs]}, "
              f"return {cartpole.mean_pm_std([r.final_return for r in rs])}")
    print(f"behaviour    return {cartpole.mean_pm_std(behaviour)}")
    # The control of any "conservative beats ..." reading: behavioral cloning on the same data and budget (lesson 2).
    bc = [cartpole.run_job("bc", s, steps, data=cartpole.NARROW, batch_size=batch, eval_episodes=episodes,
                           normalize_obs=False).final_return for s in seeds]
    print(f"BC           return {cartpole.mean_pm_std(bc)} (on this data the frequent action is the heuristic's: "
          "imitation is already good, and the penalty is itself a classifier of the data's actions)")

    from pathlib import Path

    from offline_rl import plotting

    colors = {"behaviour": "gray", "naive": "C0", "conservative": "C1", "BC": "C4"}  # the same in both panels
    fig, ax = plotting.new_figure(ncols=2)
    cartpole.plot_q_curves(ax[0], runs, "q_max", title="max Q during training (only alpha differs)",
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=colors)
    returns = {"behaviour": behaviour, **{k: [r.final_return for r in v] for k, v in runs.items()}, "BC": bc}
    plotting.bars(ax[1], returns,
                  ylabel="episode return", title="greedy policy return", limits=(0.0, 500.0), colors=colors)
    path = plotting.save(fig, Path(a.out) / "naive_vs_conservative.png")
    print(f"figure: {path}")
    print(f"mean return: naive {np.mean([r.final_return for r in runs['naive']]):.1f}, "
          f"conservative {np.mean([r.final_return for r in runs['conservative']]):.1f}")
    from offline_rl.utils import write_json

    record = Path(a.out) / "summary.json"
    write_json(record, {
        "quick": a.quick, "seeds": seeds, "steps": steps, "batch_size": batch, "eval_episodes": episodes,
        "returns": returns, "peak_q_max": {k: [r.peak("q_max") for r in v] for k, v in runs.items()},
        "q_possible_max": cartpole.Q_POSSIBLE_MAX})
    print(f"numbers: {record}")


if __name__ == "__main__":
    main()
