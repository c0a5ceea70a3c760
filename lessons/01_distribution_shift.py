# %% [markdown]
# # Lesson 1 — Distribution shift: naive offline DQN overestimates and fails
#
# We hand a DQN a frozen log of CartPole-v1 and never let it touch the environment while it learns.
# The log comes from a deliberately mediocre behaviour policy: 70% uniformly random actions, 30% a
# heuristic. DQN's target is
#
#     y = r + gamma * max_a' Q(s', a') * (1 - terminal)
#
# Online, if Q(s', a') is too high the agent eventually *tries* a', sees what really happens and the
# error is corrected. Offline nothing corrects it: the `max` picks exactly the actions whose values are
# most wrong upwards, and bootstrapping copies that error into every state that leads to s'. With no
# target network (as here) each gradient step is a new Bellman iteration on its own output, so the
# loop runs fast.
#
# How high can Q honestly be? CartPole pays reward 1 per step, so no discounted return exceeds
#
#     sum_t gamma^t = 1 / (1 - gamma) = 100      (gamma = 0.99)
#
# and the data itself tells us what the behaviour policy actually got: its Monte-Carlo discounted
# returns. Watch Q climb past both, then see what its greedy policy does in the real environment.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.course import LessonReport, cartpole, lesson_args

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(1, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3)]  # three seeds: each collects its own dataset and trains once
STEPS = 300 if args.quick else 3000
BATCH = 64 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 25 if args.quick else 100

# %% [markdown]
# ## The data
# 100 episodes of the behaviour policy per seed (about 5,000 transitions). Its returns are what an
# offline learner should at least match; its Monte-Carlo discounted returns G_t = sum_k gamma^k r_{t+k}
# are what Q(s, a) of the behaviour policy equals on the data.

# %%
datasets = {s: cartpole.dataset(seed=s) for s in SEEDS}
facts = {s: cartpole.dataset_facts(ds) for s, ds in datasets.items()}
behaviour = [facts[s]["behaviour_return_mean"] for s in SEEDS]
mc_max = max(facts[s]["mc_return_max"] for s in SEEDS)
for s in SEEDS:
    f = facts[s]
    print(f"seed {s}: {f['transitions']} transitions, behaviour return {f['behaviour_return_mean']:.1f} "
          f"+- {f['behaviour_return_std']:.1f}, Monte-Carlo return max {f['mc_return_max']:.1f}")
report.add("dataset", facts)

# %% [markdown]
# ## Train naive DQN on the frozen data
# Q-network 2x256 ReLU, Adam 1e-3, gamma 0.99, no target network, MSE TD loss. The shared training
# loop logs `q_max` (the largest Q(s, a) over the batch and both actions) and `q_mean` (Q at the data's
# actions) every `LOG_EVERY` steps. We do *not* stop it when Q passes 100: the point is to see it.

# %%
naive = [cartpole.run("naive-dqn", datasets[s], STEPS, seed=s, batch_size=BATCH, log_every=LOG_EVERY,
               eval_episodes=EVAL_EPISODES, device=args.device) for s in SEEDS]
for r in naive:
    print(f"seed {r.seed}: q_max {r.final('q_max'):.3g}, q_mean {r.final('q_mean'):.3g}, "
          f"greedy return {r.final_return:.1f}")

# %% [markdown]
# ## Q against training steps
# A log scale, one line per seed: the honest ceiling (100) and the data's best Monte-Carlo return are
# the black lines.
# Naive Q does not settle near them; it keeps climbing, because every overestimate feeds the next target.

# %%
fig, ax = plotting.new_figure(ncols=2)
cartpole.plot_q_curves(ax[0], {"naive DQN q_max": naive}, "q_max", title="naive offline DQN: Q over training",
                hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX, "data's best Monte-Carlo return": mc_max})
plotting.bars(ax[1], {"behaviour (data)": behaviour, "naive DQN": [r.final_return for r in naive]},
              ylabel="episode return", title="CartPole return (mean over seeds)")
path = plotting.save(fig, args.out / "naive_q.png")
report.figure(path)

# %% [markdown]
# ## What the measurements say
# Each claim is checked on every seed (a claim that fails is printed as such, not hidden).

# %%
q_max_final = [r.final("q_max") for r in naive]
q_mean_final = [r.final("q_mean") for r in naive]
naive_ret = [r.final_return for r in naive]
report.add("naive_q_max_final", q_max_final)
report.add("naive_q_mean_final", q_mean_final)
report.add("naive_return", naive_ret)
report.add("behaviour_return", behaviour)
report.add("steps", STEPS)
report.claim("naive_q_exceeds_possible_max", all(q > cartpole.Q_POSSIBLE_MAX for q in q_max_final),
             f"final q_max per seed {[f'{q:.3g}' for q in q_max_final]} vs the possible maximum "
             f"{cartpole.Q_POSSIBLE_MAX:.0f}")
report.claim("naive_q_exceeds_data_returns",
             all(q > facts[s]["mc_return_max"] for q, s in zip(q_mean_final, SEEDS)),
             f"final mean Q at the data's actions {[f'{q:.3g}' for q in q_mean_final]} vs each dataset's best "
             f"Monte-Carlo return {[round(facts[s]['mc_return_max'], 1) for s in SEEDS]}")
report.claim("naive_policy_worse_than_behaviour", np.mean(naive_ret) < np.mean(behaviour),
             f"naive greedy return {cartpole.mean_std(naive_ret)} vs behaviour {cartpole.mean_std(behaviour)} "
             f"({EVAL_EPISODES} episodes per seed)")
report.save()

# %% [markdown]
# ## Take-away
# Q-learning's `max` over actions is an optimizer, and offline it optimizes against the errors of Q
# on actions the data never tried. Lesson 2 (CQL) and lesson 3 (IQL) are two ways to stop that.
#
# Look at the seeds one by one, too. Inflated Q is not always a wrong *ranking*: when the error is
# about the same for both actions, argmax Q can still pick well, and a seed may balance for hundreds
# of steps with Q in the tens of thousands (one of the three seeds of the full run does). Nothing in
# the training signal tells you which case you are in — the Q values themselves are no longer
# evidence of anything — and that is the real problem with naive offline Q-learning.
