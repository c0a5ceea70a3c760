# %% [markdown]
# # Lesson 1 — Distribution shift: naive offline DQN overestimates and fails
#
# We hand a DQN a frozen log of CartPole-v1 and never let it touch the environment while it learns.
# DQN's target is
#
# $$y = r + \gamma\,(1 - d)\,\max_{a'} Q(s', a'),$$
#
# with $d = 1$ where the episode ended by failure in $s'$. Online, if $Q(s', a')$ is too high the agent
# eventually *tries* $a'$, sees what really happens and the error is corrected. Offline nothing corrects
# it: where the data never (or hardly ever) took $a'$, $Q(s', a')$ is whatever the network extrapolates,
# the `max` picks exactly the actions whose values are most wrong upwards, and bootstrapping copies that
# error into every state that leads to $s'$.
#
# How high can Q honestly be? CartPole pays reward 1 per step, so no discounted return exceeds
#
# $$\sum_{t=0}^{\infty} \gamma^t = \frac{1}{1 - \gamma} = 100 \qquad (\gamma = 0.99),$$
#
# and the data itself tells us what the behaviour policy actually got: its Monte-Carlo discounted
# returns $G_t = \sum_k \gamma^k r_{t+k}$.
#
# **Two causes, one symptom.** Q can run away for a second reason: the newsletter's naive DQN has no target
# network, so y is computed with the very network being trained (bootstrapping, function approximation
# and off-policy data together: the "deadly triad"). That can blow Q up even when every action is in the data. To
# see which cause does what, we train two agents on three datasets (5 seeds each; 2 with `--quick`):
#
# | | **narrow**: heuristic, 10% random | **short narrow**: weak heuristic, 10% random | **broad**: 70% random |
# |---|---|---|---|
# | **naive DQN** (no target network, the newsletter's) | both causes | both causes | the missing target only |
# | **naive DQN + target network** (Polyak, rate 0.1) | unseen actions only | unseen actions only | neither |
#
# The short narrow data is there because the narrow and the broad data differ in more than coverage (next
# section): it has the narrow data's thin coverage and the broad data's short episodes that all end in
# failure. The target network moves at rate $\tau = 0.1$: value then propagates with a time constant of
# $1/(\tau(1-\gamma))$ = 1000 steps, so the 3000 steps let Q reach its fixed point. (At the default 0.005
# the constant is 20,000 steps and an honest Q could not pass about 14 in this budget: a claim that Q stays
# low could not fail.)

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.algos.naive_dqn import NaiveDQN, td_target
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(1, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(2 if args.quick else 5)]  # each seed collects its own data and trains once
NEED = claims.seeds_needed(len(SEEDS))  # claims hold "in at least NEED of the seeds": 4 of 5 (2 of 2 with --quick)
STEPS = 300 if args.quick else 3000
BATCH = 64 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 25 if args.quick else 100

# %% [markdown]
# ## The data
# - **narrow**: 20 episodes of the collector's good heuristic (push the cart towards where the pole is
#   falling) with 10% uniformly random actions. In every state the behaviour takes the heuristic's action
#   with probability 0.95 and the other one with 0.05: the `max` over actions always meets an action the
#   data hardly ever took there.
# - **broad**: 100 episodes with 70% random actions (the course's default log): in every state both
#   actions are common (at least 35% each).
# - **short narrow**: 100 episodes of a weak heuristic (push towards the side the pole leans to, ignoring
#   its angular velocity) with 10% random actions: coverage as thin as the narrow data's (95% / 5% in every
#   state), episodes as short as the broad data's (about 44 steps), and every one ends in failure.
#
# The narrow and the broad data differ in how long their episodes last and how they end: the narrow ones
# mostly run into the 500-step time limit, the broad ones all fail within a few dozen steps (the take-away
# gives the numbers). The short narrow data differs from the broad data in coverage, not in that.
#
# `cartpole.action_coverage` measures, on the data's own states, the share of each action, the share of
# the behaviour's rarely chosen action, and, for a trained Q, where its greedy choice falls.

# %%
DATA = {"narrow": cartpole.NARROW, "short narrow": {"behaviour": "weak", "random_fraction": 0.1}, "broad": {}}
facts = {name: {s: cartpole.dataset_facts(cartpole.dataset(seed=s, **kw)) for s in SEEDS} for name, kw in DATA.items()}
behaviour = {name: [facts[name][s]["behaviour_return_mean"] for s in SEEDS] for name in DATA}
mc_max = {name: [facts[name][s]["mc_return_max"] for s in SEEDS] for name in DATA}
for name in DATA:
    f0 = facts[name][SEEDS[0]]
    print(f"{name:6s}: {f0['transitions']} transitions (seed {SEEDS[0]}), behaviour return "
          f"{cartpole.mean_pm_std(behaviour[name])} over seeds, best Monte-Carlo return {max(mc_max[name]):.1f}")
report.add("dataset", {name: {str(s): f for s, f in fs.items()} for name, fs in facts.items()})

# %% [markdown]
# ## The agent and its loss
# Q-network 2x256 ReLU on normalized observations, Adam 1e-3, gamma 0.99, MSE TD loss. Without a target
# network, s and s' go through the same network (one forward pass) and Q(s', .) is detached. The code:

# %%
show_source(td_target, NaiveDQN.td_loss, NaiveDQN.train_step)

# %% [markdown]
# ## Train the six (agent, data) pairs, five seeds each (two with `--quick`)
# One run per (agent, data, seed) in worker processes (one torch thread each). The training loop logs
# `q_max` (the largest Q(s, a) over the batch and both actions) and `q_mean` (Q at the data's actions)
# every `LOG_EVERY` steps. We do *not* stop a run when Q passes 100: the point is to see it.

# %%
AGENTS = {"naive DQN": {}, "naive DQN + target network": {"target_network": True, "target_tau": 0.1}}
SHORT = {"naive DQN": "naive", "naive DQN + target network": "target"}  # for crowded axis labels
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)
keys = [(agent, data) for agent in AGENTS for data in DATA]
jobs = [dict(algo="naive-dqn", seed=s, data=DATA[data], **AGENTS[agent], **common)
        for agent, data in keys for s in SEEDS]
# Full runs: one fresh worker process per run, on every core. --quick: the tiny runs one after another in this
# process (starting a worker costs more than a 300-step run).
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
runs = {key: results[i * len(SEEDS):(i + 1) * len(SEEDS)] for i, key in enumerate(keys)}

# %% [markdown]
# ## Per seed: Q at the data's action against Q at the other one, and where the greedy choice falls
# `q_data` is mean Q(s, a_data) over the data's states, `q_other` mean Q at the action the data did not
# take there; `rare` is the share of the data on the behaviour's rarely chosen action, `greedy->rare` the
# share of the data's states where argmax Q picks that action.

# %%
for (agent, data), rs in runs.items():
    print(f"\n{agent} on {data} data")
    for r in rs:
        c = r.diagnostics["coverage"]
        print(f"  seed {r.seed}: peak q_max {r.peak('q_max'):9.3g}  q_data {c['q_data']:9.3g}  q_other "
              f"{c['q_other']:9.3g}  actions {np.round(c['data_action_fraction'], 2).tolist()}  rare "
              f"{c['data_rare_fraction']:.3f}  greedy->rare {c['greedy_rare_fraction']:.2f}  return "
              f"{r.final_return:6.1f} (behaviour {r.diagnostics['data']['behaviour_return_mean']:.1f})")

# %% [markdown]
# ## Q against training steps
# A log scale, one line per seed. The honest ceiling (100) is the black line.

# %%
COLORS = {a: f"C{i}" for i, a in enumerate(AGENTS)}  # one colour per agent in every panel
bar_colors = {**{f"behaviour\n{d}": "gray" for d in DATA}, **{f"{SHORT[a]}\n{d}": COLORS[a] for a, d in keys}}
fig, ax = plotting.new_figure(ncols=4, width=4.6, height=3.8)
for k, data in enumerate(DATA):
    cartpole.plot_q_curves(ax[k], {a: runs[(a, data)] for a in AGENTS}, "q_max", title=f"Q on the {data} data",
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX}, colors=COLORS)
greedy_rare = {f"{SHORT[a]}\n{d}": [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in runs[(a, d)]]
               for a, d in keys}
plotting.bars(ax[3], greedy_rare, ylabel="share of the data's states",
              title="greedy choice on the rarely taken action",
              hlines={"narrow data's own share": float(np.mean([r.diagnostics["coverage"]["data_rare_fraction"]
                                                                for r in runs[("naive DQN", "narrow")]]))},
              limits=(0.0, 1.0), colors=bar_colors)
ax[3].tick_params(axis="x", labelsize=6)
ax[3].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25))  # below: the bars fill the panel
report.figure(plotting.save(fig, args.out / "naive_q.png"),
              "the blue naive-DQN lines climbing past the black 1/(1-gamma) = 100 line on every dataset, and the "
              "orange target-network lines: decades higher on the narrow data than on the short narrow and the broad "
              "data; on the right, how often the greedy choice falls on the rarely taken action, against the data's "
              "own share (the line)")

fig, ax = plotting.new_figure(ncols=1, width=8.0, height=3.6)
plotting.bars(ax, {**{f"behaviour\n{d}": behaviour[d] for d in DATA},
                   **{f"{SHORT[a]}\n{d}": [r.final_return for r in runs[(a, d)]] for a, d in keys}},
              ylabel="episode return", title=f"what each greedy policy earns ({EVAL_EPISODES} episodes per seed)",
              limits=(0.0, 500.0), colors=bar_colors)
ax.tick_params(axis="x", labelsize=7)
report.figure(plotting.save(fig, args.out / "returns.png"),
              "the naive policies' bars on the narrow data against the behaviour's bar beside them: a Q that "
              "overestimates earns less than the data it learned from")

# %% [markdown]
# ## What the measurements say
# Every claim is counted over seeds: it holds when it holds in at least 4 of the 5 seeds (2 of 2 with
# `--quick`). Its detail gives the per-seed numbers.

# %% tags=["harness"]
def per_seed(agent, data, what):
    rs = runs[(agent, data)]
    if what == "peak":
        return [r.peak("q_max") for r in rs]
    if what == "q_mean":
        return [r.final("q_mean") for r in rs]
    if what == "return":
        return [r.final_return for r in rs]
    return [r.diagnostics["coverage"][what] for r in rs]


def fmt(values):
    return [float(f"{v:.3g}") for v in values]


NAIVE, TARGET, MAX = "naive DQN", "naive DQN + target network", cartpole.Q_POSSIBLE_MAX
flags = claims.exceeds(per_seed(NAIVE, "narrow", "peak"), MAX)
report.claim("naive_q_exceeds_possible_max", claims.in_at_least(flags, NEED),
             f"naive DQN on the narrow data: peak q_max per seed {fmt(per_seed(NAIVE, 'narrow', 'peak'))} > "
             f"{MAX:.0f} in {claims.k_of_n(flags)} (at least {NEED} required)")
flags = claims.exceeds(per_seed(NAIVE, "narrow", "q_mean"), mc_max["narrow"])
report.claim("naive_q_exceeds_data_returns", claims.in_at_least(flags, NEED),
             f"naive DQN on the narrow data: final mean Q at the data's actions "
             f"{fmt(per_seed(NAIVE, 'narrow', 'q_mean'))} > each dataset's best Monte-Carlo return "
             f"{fmt(mc_max['narrow'])} in {claims.k_of_n(flags)}")
flags = claims.exceeds(behaviour["narrow"], per_seed(NAIVE, "narrow", "return"))
report.claim("naive_policy_worse_than_behaviour", claims.in_at_least(flags, NEED),
             f"naive DQN's greedy return {fmt(per_seed(NAIVE, 'narrow', 'return'))} < the behaviour's "
             f"{fmt(behaviour['narrow'])} on the same seed's data in {claims.k_of_n(flags)}")
flags = claims.exceeds(per_seed(TARGET, "narrow", "peak"), MAX)
report.claim("unseen_actions_alone_inflate_q", claims.in_at_least(flags, NEED),
             f"with a target network on the narrow data: peak q_max "
             f"{fmt(per_seed(TARGET, 'narrow', 'peak'))} > {MAX:.0f} in {claims.k_of_n(flags)}")
# An effect, not a rounding: the rarely taken action's Q must exceed the data action's by RARE_Q_MARGIN of it
# (a 0.15% gap, as an earlier version of this claim passed on, says nothing about where the max looks).
RARE_Q_MARGIN = 0.10
q_other, q_data = np.array(per_seed(TARGET, "narrow", "q_other")), np.array(per_seed(TARGET, "narrow", "q_data"))
flags = claims.exceeds(q_other, q_data * (1 + RARE_Q_MARGIN))
report.claim("rarely_taken_actions_valued_above_data_actions", claims.in_at_least(flags, NEED),
             f"with a target network on the narrow data, mean Q at the action the data did not take "
             f"{fmt(list(q_other))} vs at the data's action {fmt(list(q_data))}: relative gap "
             f"{fmt(list(q_other / q_data - 1))}, above {RARE_Q_MARGIN:.0%} in {claims.k_of_n(flags)}")
rare_share = per_seed(TARGET, "narrow", "data_rare_fraction")
flags = claims.exceeds(per_seed(TARGET, "narrow", "greedy_rare_fraction"), 0.5)
report.claim("greedy_prefers_rarely_taken_actions", claims.in_at_least(flags, NEED),
             f"with a target network on the narrow data, the greedy policy picks the behaviour's rarely taken action "
             f"in {fmt(per_seed(TARGET, 'narrow', 'greedy_rare_fraction'))} of the data's states (> 0.5 required) "
             f"while the data took it in {fmt(rare_share)}: in {claims.k_of_n(flags)}; its return "
             f"{fmt(per_seed(TARGET, 'narrow', 'return'))} vs the behaviour's {fmt(behaviour['narrow'])}")
flags = claims.within(per_seed(TARGET, "broad", "peak"), mc_max["broad"])
report.claim("broad_data_keeps_target_network_q_grounded", claims.in_at_least(flags, NEED),
             f"the same agent on the broad data (both actions common everywhere): peak q_max "
             f"{fmt(per_seed(TARGET, 'broad', 'peak'))} <= the data's best Monte-Carlo return {fmt(mc_max['broad'])} "
             f"in {claims.k_of_n(flags)}; greedy choice on the less frequent action "
             f"{fmt(per_seed(TARGET, 'broad', 'greedy_rare_fraction'))} (the data: "
             f"{fmt(per_seed(TARGET, 'broad', 'data_rare_fraction'))})")
flags = claims.exceeds(per_seed(TARGET, "short narrow", "peak"), MAX)
report.claim("thin_coverage_inflates_q_with_short_failing_episodes", claims.in_at_least(flags, NEED),
             f"with a target network on the short narrow data (the broad data's short episodes that all fail, the "
             f"narrow data's thin coverage): peak q_max {fmt(per_seed(TARGET, 'short narrow', 'peak'))} > {MAX:.0f} "
             f"in {claims.k_of_n(flags)}; the data's best Monte-Carlo return {fmt(mc_max['short narrow'])}")
short, broad = np.log10(per_seed(TARGET, "short narrow", "peak")), np.log10(per_seed(TARGET, "broad", "peak"))
report.claim("thin_coverage_inflates_q_beyond_broad_coverage", claims.beats(short, broad, NEED),
             f"with a target network, the data matched on episode length and failures, only coverage differing: "
             f"log10 peak q_max on the short narrow data {np.round(short, 2).tolist()} vs on the broad data "
             f"{np.round(broad, 2).tolist()} (higher in {claims.k_of_n(claims.paired_greater(short, broad))}; "
             f"mean difference {np.mean(short - broad):.2f} ± {np.std(short - broad):.2f} decades)")
flags = claims.exceeds(per_seed(NAIVE, "broad", "peak"), MAX)
report.claim("missing_target_network_inflates_q_with_full_coverage", claims.in_at_least(flags, NEED),
             f"naive DQN (no target network) on the broad data: peak q_max {fmt(per_seed(NAIVE, 'broad', 'peak'))} > "
             f"{MAX:.0f} in {claims.k_of_n(flags)}: the deadly triad, with no unseen action needed")
report.add("runs", {f"{a} | {d}": {"seeds": SEEDS, "peak_q_max": per_seed(a, d, "peak"),
                                   "final_q_mean": per_seed(a, d, "q_mean"), "return": per_seed(a, d, "return"),
                                   "coverage": [r.diagnostics["coverage"] for r in runs[(a, d)]]} for a, d in keys})
report.add("behaviour_return", behaviour)
report.add("mc_return_max", mc_max)
report.add("design", {"steps": STEPS, "batch_size": BATCH, "eval_episodes": EVAL_EPISODES, "data": DATA,
                      "agents": AGENTS})
report.save()

# %% [markdown]
# ## Take-away
# Read the table of runs against the claims; the numbers below are the recorded full run's
# (`bench/results/lesson_01_summary.json`, 2026-12-18, 5 seeds), your run's are in its claims.
#
# - **Without a target network Q runs away on every dataset** (peak q_max 3e4 to 5e7, against 100 that
#   CartPole can pay), and on the narrow data the greedy policy falls over (return 9-10 where the
#   behaviour gets about 478). That is the deadly triad: a second cause of the symptom, which needs no
#   unseen action.
# - **With a target network that lets Q converge** (Polyak 0.1), Q still passes 100 on all three datasets.
#   On the narrow data it reaches 1e7, and both actions are inflated alike: the action the data hardly ever
#   took is valued within 0.05-0.33% of the one it took (`rarely_taken_actions_valued_above_data_actions`
#   asks for a 10% gap and fails), and the greedy choice is a coin flip between two inflated values (0.50 of
#   the states). So this run does not show the max picking out the unseen action's value; it shows Q
#   bootstrapping its own errors along the long narrow episodes (next bullet).
#   On the broad data, where both actions are common, it reaches 261 to 2830: not grounded either (the
#   earlier record's "grounded" 15.6-19.1 was the slow default target, Polyak 0.005, whose time constant of
#   20,000 steps lets an honest Q reach only about 14 in 3000 steps).
# - **What the narrow-versus-broad contrast was made of.** The narrow episodes last 478 steps on average,
#   81 of the 100 narrow episodes of seeds 0-4 are cut by the 500-step time limit, and a seed's 9,200-9,800
#   transitions hold only 1 to 7 failures (d = 1, the one place y does not bootstrap); the broad episodes
#   last 54 steps and every one ends in failure. The short narrow data has the narrow coverage and the
#   broad episodes (about 44 steps, all failing): there Q reaches 380 to 2690, the same decades as on the
#   broad data (`thin_coverage_inflates_q_beyond_broad_coverage` says whether it is higher beyond the seed
#   spread). So at this budget most of the gap between 1e7 and 1e3 comes from the long episodes without
#   failures, along which the max's errors are bootstrapped hundreds of steps without an anchor; thin
#   coverage gives the `max` its wrong values to pick, and the episode structure decides how far they are
#   carried.
#
# Offline RL's own problem is the first part of that: Q-learning's `max` is an optimizer, and offline it
# optimizes against the errors of Q on the actions the data never tried. Lesson 2 (CQL) and lesson 3 (IQL)
# are two ways to stop that. The Q values themselves are no evidence: nothing in the training signal tells
# you that 150 is wrong when the data's honest values are around 99. Compare Q with $1/(1-\gamma)$ and with
# the data's own returns.
