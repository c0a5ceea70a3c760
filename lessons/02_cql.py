# %% [markdown]
# # Lesson 2 — Conservative Q-learning keeps Q grounded
#
# Same frozen CartPole logs as lesson 1's narrow data (the heuristic with 10% random actions: in every
# state the data hardly ever took the other action), same budget. CQL keeps DQN's Bellman loss and adds
# one term:
#
# $$
# L(\theta) = \mathbb{E}_{(s,a)\sim D}\big[(Q(s, a) - y)^2\big]
#   + \alpha\,\mathbb{E}_{(s,a)\sim D}\Big[\log\sum_{a'} \exp Q(s, a') - Q(s, a)\Big],
# $$
#
# with $y$ lesson 1's target and $\alpha$ the option `cql_alpha`. $\log\sum\exp$ (`logsumexp`) is a soft
# maximum over actions. The penalty is large exactly when some action the data
# did *not* take in s looks better than the one it did, so it presses down the out-of-distribution
# values that naive DQN's `max` feeds on, and lifts the data's action. It is >= 0, and 0 only when Q
# puts all its softmax mass on the data's action: a large alpha turns CQL into "copy the data".
#
# CQL also uses a target network (a Polyak average of Q, rate 0.005) for y, and Adam 3e-4. To see which
# part does the work we also train **CQL with cql_alpha = 0**: the same agent, target network, learning
# rate and budget, no penalty. Lesson 1 showed that on this data a target network alone does not stop
# the overestimation, so this control *can* fail: if the penalty did nothing, alpha = 0 and alpha = 1
# would look alike.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.algos.cql import CQLAgent, cql_penalty
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.networks import polyak_update
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(2, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(2 if args.quick else 5)]  # --quick: 2 seeds, to see that it runs
NEED = claims.seeds_needed(len(SEEDS))  # claims hold "in at least NEED of the seeds": 4 of 5 (2 of 2 with --quick)
STEPS = 600 if args.quick else 3000
BATCH = 128 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 50 if args.quick else 100
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device,
              data=cartpole.NARROW)
facts = {s: cartpole.dataset_facts(cartpole.dataset(seed=s, **cartpole.NARROW)) for s in SEEDS}
behaviour = [facts[s]["behaviour_return_mean"] for s in SEEDS]
mc_max = [facts[s]["mc_return_max"] for s in SEEDS]

# %% [markdown]
# ## The code that runs
# The penalty, CQL's two loss terms and their sum (naive DQN's TD loss plus alpha times the penalty;
# `CQLAgent` is a `NaiveDQN`), and the training step that moves the target network after every update.

# %%
show_source(cql_penalty, CQLAgent.losses, CQLAgent.loss, polyak_update)

# %% [markdown]
# > **Where the newsletter's sketch went wrong: a target network that is never updated.** The newsletter's CQL
# > made a copy of the Q-network as its target and never moved it. Then $y = r + \gamma \max_{a'} Q_0(s', a')$
# > with $Q_0$ the random initial network, forever: Q learns one step of reward plus noise (about 1 here,
# > against honest values near 99) and nothing propagates. It looks "grounded" for the wrong reason.
# > Here the target follows Q by Polyak averaging after every step (`NaiveDQN.train_step` calls
# > `polyak_update`). Test: `tests/test_dqn_cql_iql.py::test_the_target_network_follows_q_and_a_frozen_one_does_not`.
# > Below, one extra run of the first seed with the target frozen (`target_tau = 0`) shows the number.

# %% [markdown]
# ## Three agents, five seeds each (two with `--quick`)
# naive DQN (lesson 1: no target network, Adam 1e-3), CQL with cql_alpha = 0 and CQL with cql_alpha = 1
# (the default), each trained on every seed's own dataset in worker processes.

# %%
AGENTS = {"naive DQN": ("naive-dqn", {}), "CQL alpha=0": ("cql", {"cql_alpha": 0.0}),
          "CQL alpha=1": ("cql", {"cql_alpha": 1.0})}
jobs = [dict(algo=algo, seed=s, **kw, **common) for algo, kw in AGENTS.values() for s in SEEDS]
jobs.append(dict(algo="cql", seed=SEEDS[0], cql_alpha=1.0, target_tau=0.0, **common))  # the newsletter's frozen target
# Full runs: one fresh worker process per run, on every core. --quick: the tiny runs one after another in this
# process (starting a worker costs more than a short run).
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
runs = {name: results[i * len(SEEDS):(i + 1) * len(SEEDS)] for i, name in enumerate(AGENTS)}
frozen = results[-1]


def fmt(values):
    return [float(f"{v:.3g}") for v in values]


for name, rs in runs.items():
    print(f"{name:12s} peak q_max {fmt([r.peak('q_max') for r in rs])}, "
          f"return {cartpole.mean_pm_std([r.final_return for r in rs])}")
print(f"CQL alpha=1 with the target never updated (seed {SEEDS[0]}): final q_mean {frozen.final('q_mean'):.2f}, "
      f"peak q_max {frozen.peak('q_max'):.2f}, return {frozen.final_return:.1f}")

# %% [markdown]
# ## Q over training, and what each greedy policy earns
# Left: q_max on a log scale with the honest ceiling $1/(1-\gamma) = 100$. Middle: where each greedy policy
# falls, on the data's states: the share that picks the action the behaviour rarely took. Right: rollout
# returns (20 episodes per seed; dots are seeds) against the behaviour policy.

# %%
COLORS = {name: f"C{i}" for i, name in enumerate(runs)}  # one colour per agent in every panel
fig, ax = plotting.new_figure(ncols=3, width=4.6, height=3.8)
cartpole.plot_q_curves(ax[0], runs, "q_max", title="max Q on the batch",
                       hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=COLORS)
wrap = {k: k.replace(" ", "\n") for k in runs}  # two-line bar labels: the panels are narrow
bar_colors = {"behaviour": "gray", **{wrap[k]: c for k, c in COLORS.items()}}
greedy_rare = {wrap[k]: [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in v] for k, v in runs.items()}
data_rare = float(np.mean([r.diagnostics["coverage"]["data_rare_fraction"] for r in runs["CQL alpha=1"]]))
plotting.bars(ax[1], greedy_rare, ylabel="share of the data's states", title="greedy choice on the rarely taken action",
              hlines={"the data's own share": data_rare}, limits=(0.0, 1.0), colors=bar_colors)
plotting.bars(ax[2], {"behaviour": behaviour, **{wrap[k]: [r.final_return for r in v] for k, v in runs.items()}},
              ylabel=f"episode return ({EVAL_EPISODES} episodes)", title="CartPole return", limits=(0.0, 500.0),
              colors=bar_colors)
for a in ax[1:]:
    a.tick_params(axis="x", labelsize=7)
ax[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25))  # below: the bars fill the panel
report.figure(plotting.save(fig, args.out / "cql_vs_naive.png"),
              "on the left, which q_max lines stay under the black 1/(1-gamma) = 100 line (CQL) and which pass it "
              "(no penalty); in the middle, the penalty moving the greedy choice off the rarely taken action; on "
              "the right, the returns against the behaviour's bar")

# %% [markdown]
# ## The claims, measured
# Each holds when it holds in at least 4 of the 5 seeds (2 of 2 with `--quick`); the detail gives the
# per-seed numbers. Comparisons between agents are paired by seed (same data, same seed).

# %% tags=["harness"]
ret = {k: [r.final_return for r in v] for k, v in runs.items()}
peak = {k: [r.peak("q_max") for r in v] for k, v in runs.items()}
qdata = {k: [r.final("q_mean") for r in v] for k, v in runs.items()}
rare = {k: [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in v] for k, v in runs.items()}
CQL, ZERO, MAX = "CQL alpha=1", "CQL alpha=0", cartpole.Q_POSSIBLE_MAX
flags = claims.exceeds(peak[ZERO], MAX)
report.claim("alpha0_q_exceeds_possible_max", claims.in_at_least(flags, NEED),
             f"the control (alpha = 0: target network, no penalty) can fail and does: peak q_max {fmt(peak[ZERO])} > "
             f"{MAX:.0f} in {claims.k_of_n(flags)} (at least {NEED} required)")
flags = claims.within(peak[CQL], MAX)
report.claim("cql_q_within_possible_max", claims.in_at_least(flags, NEED),
             f"CQL (alpha = 1) peak q_max over training {fmt(peak[CQL])} <= {MAX:.0f} in {claims.k_of_n(flags)}")
flags = claims.within(qdata[CQL], mc_max)
report.claim("cql_q_within_data_returns", claims.in_at_least(flags, NEED),
             f"CQL final mean Q at the data's actions {fmt(qdata[CQL])} <= each dataset's best Monte-Carlo return "
             f"{fmt(mc_max)} in {claims.k_of_n(flags)}")
flags = claims.paired_greater(rare[ZERO], rare[CQL])
report.claim("penalty_moves_greedy_choice_to_data_actions", claims.in_at_least(flags, NEED),
             f"the share of the data's states where the greedy action is the rarely taken one: {fmt(rare[CQL])} with "
             f"the penalty vs {fmt(rare[ZERO])} without (lower with it in {claims.k_of_n(flags)}; the data's own "
             f"share {data_rare:.3f})")
flags = claims.paired_greater(ret[CQL], ret[ZERO])
report.claim("penalty_improves_return", claims.in_at_least(flags, NEED),
             f"return with the penalty {fmt(ret[CQL])} vs the same agent without it {fmt(ret[ZERO])}: higher in "
             f"{claims.k_of_n(flags)}")
flags = claims.paired_greater(ret[CQL], ret["naive DQN"])
report.claim("cql_beats_naive", claims.in_at_least(flags, NEED),
             f"CQL return {fmt(ret[CQL])} vs naive DQN {fmt(ret['naive DQN'])}: higher in {claims.k_of_n(flags)}")
flags = claims.paired_greater(ret[CQL], behaviour)
report.claim("cql_beats_behaviour", claims.in_at_least(flags, NEED),
             f"CQL return {fmt(ret[CQL])} vs the behaviour policy's {fmt(behaviour)} on the same seed's data: higher "
             f"in {claims.k_of_n(flags)}")
for k in runs:
    report.add(k, {"seeds": SEEDS, "return": ret[k], "peak_q_max": peak[k], "final_q_mean": qdata[k],
                   "coverage": [r.diagnostics["coverage"] for r in runs[k]]})
report.add("frozen_target_seed0", {"seed": SEEDS[0], "final_q_mean": frozen.final("q_mean"),
                                   "peak_q_max": frozen.peak("q_max"), "return": frozen.final_return})
report.add("behaviour_return", behaviour)
report.add("mc_return_max", mc_max)
report.add("dataset", {str(s): f for s, f in facts.items()})
report.add("design", {"steps": STEPS, "batch_size": BATCH, "eval_episodes": EVAL_EPISODES, "data": cartpole.NARROW})
report.save()

# %% [markdown]
# ## Take-away
# The control failed where it could: without the penalty the same agent, with the same target network
# and budget, values the actions the data hardly ever took above the ones it took, picks them, and falls
# over. With the penalty, Q stays under what CartPole can pay and the greedy policy stays with actions the
# data actually tried.
#
# The penalty does not make Q *correct*. CQL's Q here is far *below* the data's honest values (near 99):
# the target network moves slowly, and the penalty pushes every value down. What it gets right is the
# *ranking* where the data is silent. How much pessimism is right is the subject of exercise 2 (the
# `cql_alpha` sweep): too much, and the policy can only copy the behaviour.
