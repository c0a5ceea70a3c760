# %% [markdown]
# # Lesson 2 — Conservative Q-learning keeps Q grounded
#
# Same frozen CartPole logs, same budget as lesson 1. CQL keeps DQN's Bellman loss and adds one term:
#
#     L = E[(Q(s, a) - y)^2] + cql_alpha * E_(s,a)~D [ logsumexp_a' Q(s, a') - Q(s, a) ]
#
# `logsumexp` is a soft maximum over actions. The penalty is large exactly when some action the data
# did *not* take in s looks better than the one it did, so it presses down the out-of-distribution
# values that naive DQN's `max` feeds on, and lifts the data's action. It is >= 0, and 0 only when Q
# puts all its softmax mass on the data's action: a large alpha turns CQL into "copy the data".
#
# CQL also uses a target network (a Polyak average of Q) for y. To see which part does the work we
# also train CQL with cql_alpha = 0 — the same agent and target network, no penalty — which is exactly
# the naive Bellman loss with a target network.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.course import LessonReport, cartpole, lesson_args

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(2, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3)]
STEPS = 600 if args.quick else 3000
BATCH = 128 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 50 if args.quick else 100
common = dict(batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)

datasets = {s: cartpole.dataset(seed=s) for s in SEEDS}
facts = {s: cartpole.dataset_facts(ds) for s, ds in datasets.items()}
behaviour = [facts[s]["behaviour_return_mean"] for s in SEEDS]
mc_max = max(facts[s]["mc_return_max"] for s in SEEDS)

# %% [markdown]
# ## Three agents, three seeds each
# naive DQN (lesson 1: no target network), CQL with cql_alpha = 0 (target network, no penalty) and
# CQL with cql_alpha = 1 (the default; Adam 3e-4).

# %%
runs = {
    "naive DQN": [cartpole.run("naive-dqn", datasets[s], STEPS, seed=s, **common) for s in SEEDS],
    "CQL alpha=0": [cartpole.run("cql", datasets[s], STEPS, seed=s, cql_alpha=0.0, **common) for s in SEEDS],
    "CQL alpha=1": [cartpole.run("cql", datasets[s], STEPS, seed=s, cql_alpha=1.0, **common) for s in SEEDS],
}
for name, rs in runs.items():
    q_max = [round(r.final("q_max"), 1) for r in rs]
    print(f"{name:12s} final q_max {q_max}, return {cartpole.mean_std([r.final_return for r in rs])}")

# %% [markdown]
# ## Q over training, and what each greedy policy earns
# Left: q_max on a log scale with the honest ceiling 1/(1-gamma) = 100 and the data's best Monte-Carlo
# return. Right: rollout returns (20 episodes per seed; dots are seeds) against the behaviour policy.

# %%
fig, ax = plotting.new_figure(ncols=2)
cartpole.plot_q_curves(ax[0], runs, "q_max", title="max Q on the batch (same data, same budget)",
                hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX, "data's best Monte-Carlo return": mc_max})
plotting.bars(ax[1], {"behaviour": behaviour, **{k: [r.final_return for r in v] for k, v in runs.items()}},
              ylabel="episode return", title="CartPole return")
ax[1].tick_params(axis="x", labelsize=7)
path = plotting.save(fig, args.out / "cql_vs_naive.png")
report.figure(path)

# %% [markdown]
# ## The claims, measured

# %%
ret = {k: [r.final_return for r in v] for k, v in runs.items()}
peak = {k: [r.peak("q_max") for r in v] for k, v in runs.items()}
qdata = {k: [r.final("q_mean") for r in v] for k, v in runs.items()}
for k in runs:
    report.add(f"{k} return", ret[k])
    report.add(f"{k} peak q_max", peak[k])
    report.add(f"{k} final q_mean", qdata[k])
report.add("behaviour_return", behaviour)
report.add("dataset", facts)
report.add("steps", STEPS)
cql = "CQL alpha=1"
report.claim("naive_q_exceeds_possible_max", all(q > cartpole.Q_POSSIBLE_MAX for q in peak["naive DQN"]),
             f"naive peak q_max per seed {[f'{q:.3g}' for q in peak['naive DQN']]}")
report.claim("cql_q_within_possible_max", all(q <= cartpole.Q_POSSIBLE_MAX for q in peak[cql]),
             f"CQL peak q_max over training per seed {[f'{q:.3g}' for q in peak[cql]]} "
             f"vs {cartpole.Q_POSSIBLE_MAX:.0f}")
report.claim("cql_q_within_data_returns",
             all(q <= facts[s]["mc_return_max"] for q, s in zip(qdata[cql], SEEDS)),
             f"CQL final mean Q at the data's actions {[f'{q:.3g}' for q in qdata[cql]]} vs each dataset's best "
             f"Monte-Carlo return {[round(facts[s]['mc_return_max'], 1) for s in SEEDS]}")
report.claim("penalty_improves_return", np.mean(ret[cql]) > np.mean(ret["CQL alpha=0"]),
             f"return with the penalty {cartpole.mean_std(ret[cql])} vs the same agent without it "
             f"{cartpole.mean_std(ret['CQL alpha=0'])} (peak q_max {cartpole.mean_std(peak[cql])} vs "
             f"{cartpole.mean_std(peak['CQL alpha=0'])})")
report.claim("cql_beats_naive", np.mean(ret[cql]) > np.mean(ret["naive DQN"]),
             f"CQL return {cartpole.mean_std(ret[cql])} vs naive {cartpole.mean_std(ret['naive DQN'])}")
report.claim("cql_beats_behaviour", np.mean(ret[cql]) > np.mean(behaviour),
             f"CQL return {cartpole.mean_std(ret[cql])} vs behaviour {cartpole.mean_std(behaviour)}")
report.save()

# %% [markdown]
# ## Read the alpha = 0 curve before celebrating
# With a slowly moving target network (Polyak rate 0.005) Q can only climb as fast as the target
# follows: one Bellman backup per ~200 steps. Within this budget Q has therefore *not* converged —
# the values of a policy that balances for 500 steps approach 100 — and CQL with alpha = 0 sits as low
# as CQL with alpha = 1. So "CQL's Q stays below 100" is here as much the budget's doing as the
# penalty's; what the penalty clearly changes is *which* action looks best: the returns. (The README
# reports a single 20,000-step run of both to show where each goes with more time.)
#
# ## Take-away
# The penalty does not make Q *correct*; it makes Q pessimistic exactly where the data is silent, so
# the greedy policy prefers actions that were actually tried. How much pessimism is right is the
# subject of exercise 2 (the `cql_alpha` sweep).
