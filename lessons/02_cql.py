# %% [markdown]
# # Lesson 2 — Conservative Q-learning: the penalty that grounds Q, and what it costs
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
# CQL also uses a target network (a Polyak average of Q) for y, and Adam 3e-4. To see which part does the
# work we also train **CQL with cql_alpha = 0**: the same agent, target network, learning rate and budget,
# no penalty. Lesson 1 showed that on this data a target network alone does not stop the overestimation,
# so this control *can* fail: if the penalty did nothing, alpha = 0 and alpha = 1 would look alike.
#
# **A target that lets Q converge.** A target network moving at Polyak rate $\tau$ propagates value with a
# time constant of about $1/(\tau(1-\gamma))$ steps: $dQ/dt \approx \tau\,(r - (1-\gamma)Q)$. At CQL's default
# $\tau = 0.005$ that is 20,000 steps, and after this lesson's 3000 steps Q could reach at most
# $100\,(1 - e^{-0.15}) \approx 14$ whatever the penalty did: a claim that Q stays under 100 could not fail.
# Here every CQL agent uses $\tau = 0.1$: a time constant of 1000 steps, so 3000 steps bring Q within 5% of
# its fixed point, and exercise 2 uses the same. (Exercise 1 uses 0.05, a time constant of 2000 steps over
# its 1500: faster than the default so that the naive run can blow up in its budget, not converged.)
#
# **Two datasets.** The narrow data has the phenomenon CQL is for: actions the data hardly ever took. But
# on it the most frequent action in every state is the heuristic's, so copying the data (behavioral
# cloning, BC) is already good, and CQL's penalty, a softmax cross-entropy with Q as logits, is itself a
# classifier of the data's actions. So every "beats" claim is also made against **BC** on the same data,
# budget and action rule (argmax), and the lesson has a second dataset, the **misleading** one, where
# imitation is wrong: 200 episodes of a behaviour that takes the good heuristic's *opposite* in 60% of the
# steps (return about 16). Both actions are well covered there, and the most frequent one is bad.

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
TAU = 0.1  # the CQL agents' target rate: a time constant of 1 / (TAU (1 - gamma)) = 1000 steps
BATCH = 128 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 50 if args.quick else 100
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)
DATA = {"narrow": cartpole.NARROW, "misleading": cartpole.MISLEADING}  # seed s collects each dataset with seed s
facts = {d: {s: cartpole.dataset_facts(cartpole.dataset(seed=s, **kw)) for s in SEEDS} for d, kw in DATA.items()}
behaviour = {d: [facts[d][s]["behaviour_return_mean"] for s in SEEDS] for d in DATA}
mc_max = {d: [facts[d][s]["mc_return_max"] for s in SEEDS] for d in DATA}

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
# ## Five agents on two datasets, five seeds each (two with `--quick`)
# naive DQN (lesson 1: no target network, Adam 1e-3), CQL with cql_alpha = 0, 1 (the default) and 10, and
# BC (lesson 0b's `BehavioralCloning`, raw observations as in lesson 6, where that was the stronger
# baseline), each trained on every seed's own datasets in worker processes. Why alpha = 10 as well: the
# penalty is of the size of the gap between actions, while the TD loss grows with the square of Q's errors,
# and Q here is of the order of 100. Exercise 2 sweeps alpha.

# %%
AGENTS = {"naive DQN": ("naive-dqn", {}), "CQL alpha=0": ("cql", {"cql_alpha": 0.0, "target_tau": TAU}),
          "CQL alpha=1": ("cql", {"cql_alpha": 1.0, "target_tau": TAU}),
          "CQL alpha=10": ("cql", {"cql_alpha": 10.0, "target_tau": TAU}), "BC": ("bc", {"normalize_obs": False})}
jobs = [dict(algo=algo, seed=s, data=DATA[d], **kw, **common) for d in DATA for algo, kw in AGENTS.values()
        for s in SEEDS]
jobs.append(dict(algo="cql", seed=SEEDS[0], data=cartpole.NARROW, cql_alpha=1.0, target_tau=0.0, **common))  # frozen
# Full runs: one fresh worker process per run, on every core. --quick: the tiny runs one after another in this
# process (starting a worker costs more than a short run).
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
n = len(SEEDS)
by_data = {d: {name: results[(i * len(AGENTS) + j) * n:(i * len(AGENTS) + j + 1) * n] for j, name in enumerate(AGENTS)}
           for i, d in enumerate(DATA)}
runs, frozen = by_data["narrow"], results[-1]


def fmt(values):
    return [float(f"{v:.3g}") for v in values]


for d, agents in by_data.items():
    for name, rs in agents.items():
        q = f"peak q_max {fmt([r.peak('q_max') for r in rs])}, " if name != "BC" else ""
        print(f"{d:10s} {name:12s} {q}return {cartpole.mean_pm_std([r.final_return for r in rs])}")
print(f"CQL alpha=1 with the target never updated (seed {SEEDS[0]}): final q_mean {frozen.final('q_mean'):.2f}, "
      f"peak q_max {frozen.peak('q_max'):.2f}, return {frozen.final_return:.1f}")

# %% [markdown]
# ## Q over training, and what each greedy policy earns
# Top row, the narrow data: q_max on a log scale with the honest ceiling $1/(1-\gamma) = 100$ and the data's
# best discounted Monte-Carlo return; where each greedy policy falls on the data's states (the share that
# picks the action the behaviour rarely took); rollout returns (20 episodes per seed; dots are seeds)
# against the behaviour policy and BC. Bottom row, the same on the misleading data (there the "rarely taken"
# action is the good heuristic's, 40% of the data).

# %%
COLORS = {name: f"C{i}" for i, name in enumerate(AGENTS)}  # one colour per agent in every panel
fig, ax = plotting.new_figure(ncols=3, nrows=2, width=4.6, height=3.8)
wrap = {k: k.replace(" ", "\n") for k in AGENTS}  # two-line bar labels: the panels are narrow
bar_colors = {"behaviour": "gray", **{wrap[k]: c for k, c in COLORS.items()}}
for row, (d, agents) in zip(ax.reshape(2, 3), by_data.items()):
    q_runs = {k: v for k, v in agents.items() if k != "BC"}  # BC has no Q
    cartpole.plot_q_curves(row[0], q_runs, "q_max", title=f"max Q on the batch ({d} data)", colors=COLORS,
                           hlines={"1/(1-gamma) = 100": cartpole.Q_POSSIBLE_MAX,
                                   "the data's best MC return": float(np.mean(mc_max[d]))})
    greedy_rare = {wrap[k]: [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in v] for k, v in q_runs.items()}
    share = float(np.mean([r.diagnostics["coverage"]["data_rare_fraction"] for r in agents["CQL alpha=1"]]))
    plotting.bars(row[1], greedy_rare, ylabel="share of the data's states", limits=(0.0, 1.0), colors=bar_colors,
                  title=f"greedy choice on the rarely taken action ({d})", hlines={"the data's own share": share})
    returns = {"behaviour": behaviour[d], **{wrap[k]: [r.final_return for r in v] for k, v in agents.items()}}
    plotting.bars(row[2], returns, ylabel=f"episode return ({EVAL_EPISODES} episodes)", limits=(0.0, 500.0),
                  title=f"CartPole return ({d} data, {STEPS} steps)", colors=bar_colors)
    for a in row[1:]:
        a.tick_params(axis="x", labelsize=7)
    row[1].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.25))  # below: the bars fill the panel
report.figure(plotting.save(fig, args.out / "cql_vs_naive.png"),
              "in the top left, which lines leave the 1/(1-gamma) = 100 line by decades (alpha 0, and alpha 1 in some "
              "seeds) and which stay at it (alpha 10); top right, CQL at best level with BC on the narrow data; "
              "bottom right, BC far below every Q-learner on the misleading data, and alpha 10 below alpha 0 and 1")

# %% [markdown]
# ## The claims, measured
# Each holds when it holds in at least 4 of the 5 seeds (2 of 2 with `--quick`); the detail gives the
# per-seed numbers. Comparisons between agents are paired by seed (same data, same seed); a "beats" claim also
# needs the mean difference over seeds to exceed its spread (`claims.beats`).

# %% tags=["harness"]
ret = {d: {k: [r.final_return for r in v] for k, v in a.items()} for d, a in by_data.items()}
peak = {d: {k: [r.peak("q_max") for r in v] for k, v in a.items() if k != "BC"} for d, a in by_data.items()}
qdata = {k: [r.final("q_mean") for r in v] for k, v in runs.items() if k != "BC"}
rare = {k: [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in v] for k, v in runs.items() if k != "BC"}
CQL, ZERO, STRONG, MAX = "CQL alpha=1", "CQL alpha=0", "CQL alpha=10", cartpole.Q_POSSIBLE_MAX
r_n, r_m = ret["narrow"], ret["misleading"]
flags = claims.exceeds(peak["narrow"][ZERO], MAX)
report.claim("alpha0_q_exceeds_possible_max", claims.in_at_least(flags, NEED),
             f"the control (alpha = 0: target network, no penalty) can fail and does: peak q_max "
             f"{fmt(peak['narrow'][ZERO])} > {MAX:.0f} in {claims.k_of_n(flags)} (at least {NEED} required)")
GROUNDED = 2 * MAX  # "grounded": Q of the order CartPole can pay, not decades past it (a margin of 2)
for name, agent in (("cql_q_grounded", CQL), ("strong_penalty_q_grounded", STRONG)):
    flags = claims.within(peak["narrow"][agent], GROUNDED)
    report.claim(name, claims.in_at_least(flags, NEED),
                 f"{agent}: peak q_max over training {fmt(peak['narrow'][agent])} <= {GROUNDED:.0f} (twice "
                 f"1/(1-gamma)) in {claims.k_of_n(flags)}; final mean Q at the data's actions {fmt(qdata[agent])} "
                 f"(the data's best Monte-Carlo return {fmt(mc_max['narrow'])}; target time constant "
                 f"{1 / (TAU * (1 - cartpole.GAMMA)):.0f} steps, {STEPS} steps of training)")
flags = claims.paired_greater(rare[ZERO], rare[CQL])
report.claim("penalty_moves_greedy_choice_to_data_actions", claims.in_at_least(flags, NEED),
             f"the share of the data's states where the greedy action is the rarely taken one: {fmt(rare[CQL])} with "
             f"the penalty vs {fmt(rare[ZERO])} without (lower with it in {claims.k_of_n(flags)})")
for d, r_d in (("narrow", r_n), ("misleading", r_m)):
    tag = "" if d == "narrow" else "misleading_"
    for agent, other, name in ((CQL, ZERO, "penalty_improves_return"), (CQL, "naive DQN", "cql_beats_naive"),
                               (CQL, "BC", "cql_beats_bc"), (STRONG, "BC", "strong_penalty_beats_bc"),
                               (ZERO, STRONG, "strong_penalty_costs_return")):
        diff = np.subtract(r_d[agent], r_d[other])
        report.claim(f"{tag}{name}", claims.beats(r_d[agent], r_d[other], NEED),
                     f"{d} data: {agent} return {fmt(r_d[agent])} vs {other} {fmt(r_d[other])} (higher in "
                     f"{claims.k_of_n(claims.paired_greater(r_d[agent], r_d[other]))}; mean difference "
                     f"{diff.mean():.1f} ± {diff.std():.1f})")
flags = claims.paired_greater(behaviour["misleading"], r_m["BC"])
report.claim("misleading_bc_copies_the_bad_action", claims.in_at_least(flags, NEED),
             f"on the misleading data BC returns {fmt(r_m['BC'])}, below the behaviour's own mean "
             f"{fmt(behaviour['misleading'])} in {claims.k_of_n(flags)} (it takes the frequent, bad action every "
             f"time; on the narrow data BC returns {fmt(r_n['BC'])})")
for d, agents in by_data.items():
    for k in agents:
        report.add(f"{d}/{k}", {"seeds": SEEDS, "return": ret[d][k], "peak_q_max": peak[d].get(k),
                                "final_q_mean": None if k == "BC" else [r.final("q_mean") for r in agents[k]],
                                "coverage": [r.diagnostics.get("coverage") for r in agents[k]]})
report.add("frozen_target_seed0", {"seed": SEEDS[0], "final_q_mean": frozen.final("q_mean"),
                                   "peak_q_max": frozen.peak("q_max"), "return": frozen.final_return})
report.add("behaviour_return", behaviour)
report.add("mc_return_max", mc_max)
report.add("dataset", {d: {str(s): f for s, f in fd.items()} for d, fd in facts.items()})
report.add("design", {"steps": STEPS, "batch_size": BATCH, "eval_episodes": EVAL_EPISODES, "target_tau": TAU,
                      "data": DATA, "grounded_below": GROUNDED})
report.save()

# %% [markdown]
# ## Take-away
# What the recorded full run says (`bench/results/lesson_02_summary.json`, 2026-12-18, 5 seeds; the claims
# above say the same for your run):
#
# - **The control fails where it can.** Without the penalty the same agent, with the same target network
#   and budget, values the actions the narrow data hardly ever took above the ones it took and its Q runs
#   to 4e5-9e5, against 100 that CartPole can pay.
# - **alpha = 1 is not enough here.** With a target fast enough for Q to converge, Q diverges in 3 of 5
#   seeds anyway (to 5e5-1.2e6), and those seeds fall over (return 9). Two of its claims were `true` in
#   earlier records only because the slow default target (Polyak 0.005) could not let Q pass about 14 in
#   3000 steps: the newsletter's sketch of a target that never moves, by a subtler route.
# - **alpha = 10 grounds Q**: peak 108-113, the mean Q at the data's actions 98-106, next to what the data's
#   returns say (99.3), and a return of 500 in every seed. So does plain imitation: BC also returns 500 in
#   every seed, so on this data CQL does not beat BC. Its penalty is a classifier of the data's actions,
#   and where the data's frequent action is good, imitation is all it needs.
# - **On the misleading data the roles change.** BC copies the frequent, bad action and returns 9, below
#   even the behaviour it learned from (16). Every Q-learner does better, because the good action is in the
#   data often enough for its value to be learned: CQL alpha = 1 returns 274 ± 134, beyond BC and naive
#   DQN (109 ± 21) in every seed. The penalty is no help there: alpha = 0 returns 390 ± 138 and alpha = 10
#   only 78 ± 69, because the penalty pulls Q towards the data's frequent action, which is the bad one. And
#   no Q here is grounded (alpha 0 and 1 peak at 400-1600): both actions are covered, so the penalty has
#   little to press down, and a max over noisy estimates from 3,000 transitions still inflates.
#
# How much pessimism is right depends on the data: exercise 2 sweeps alpha.

# %% [markdown]
# ## Now try exercises 1 and 2
# **Exercise 1** (`offline-rl exercise 1`, then `offline-rl check 1`): write this lesson's TD target,
# conservative penalty and loss yourself, and train the same Q-network naive ($\alpha = 0$) and conservative
# ($\alpha = 1$) on the narrow log, beside BC. **Exercise 2** (`offline-rl exercise 2`, then
# `offline-rl check 2`): sweep `cql_alpha` from 0 to 100 on a weak behaviour's data and test whether the return
# against $\alpha$ is a U beyond the seed spread. Your files, `exercises/ex1_naive_vs_conservative.py` and
# `exercises/ex2_cql_alpha_sweep.py`, hold only the functions you write; the experiment around them is provided.
