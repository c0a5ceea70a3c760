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
# steps (return about 16). Both actions are well covered there, and the most frequent one is bad. Its
# episodes differ in quality by chance (returns from 8 to 37-79 per seed), so there the strongest simple
# baseline is **filtered BC** (%BC, lesson 6's): BC on the best quarter of the episodes by return, and CQL is
# measured against it too.

# %%
from typing import Sequence

import numpy as np

from offline_rl import plotting
from offline_rl.algos.cql import CQLAgent, cql_penalty
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.course.which_method import RETURN_EFFECT, TOP_FRACTION
from offline_rl.networks import polyak_update
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(2, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(2 if args.quick else 5)]  # --quick: 2 seeds, to see that it runs
NEED = claims.seeds_needed(len(SEEDS))  # per-seed thresholds: "in at least NEED of the seeds", 4 of 5 (2 of 2 quick)
# The smallest gaps that matter, stated with every claim that compares two agents (claims.paired_verdict: "a beats b"
# holds if a is higher in every seed, fails if the per-seed differences' mean + std is under the effect, else it is
# not resolved and names the smallest gap the seeds could have detected). RETURN_EFFECT is lesson 6's CartPole
# effect, 25 return points (5% of the largest return, 500); for the greedy choice, 10 points of the data's states.
SHARE_EFFECT = 0.10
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
# ## Five agents on both datasets, and %BC on the misleading one; five seeds each (two with `--quick`)
# naive DQN (lesson 1: no target network, Adam 1e-3), CQL with cql_alpha = 0, 1 (the default) and 10, and
# BC (lesson 0b's `BehavioralCloning`, raw observations as in lesson 6, where that was the stronger
# baseline), each trained on every seed's own datasets in worker processes; on the misleading data also %BC
# (the same BC on the best quarter of the episodes by return, ties kept: lesson 6's `TOP_FRACTION`). Not on the
# narrow data: there 13-19 of each seed's 20 episodes reach 500 and tie for the best quarter, so %BC would keep
# 70-97% of the transitions, nearly BC. Why alpha = 10 as well: the penalty is of the size of the gap between
# actions, while the TD loss grows with the square of Q's errors, and Q here is of the order of 100. Exercise 2
# sweeps alpha.

# %%
AGENTS = {"naive DQN": ("naive-dqn", {}), "CQL alpha=0": ("cql", {"cql_alpha": 0.0, "target_tau": TAU}),
          "CQL alpha=1": ("cql", {"cql_alpha": 1.0, "target_tau": TAU}),
          "CQL alpha=10": ("cql", {"cql_alpha": 10.0, "target_tau": TAU}), "BC": ("bc", {"normalize_obs": False}),
          "%BC": ("bc", {"normalize_obs": False, "top_fraction": TOP_FRACTION})}
IMITATORS = ("BC", "%BC")  # no Q-function: no Q curve, no greedy choice
AGENTS_ON = {"narrow": [k for k in AGENTS if k != "%BC"], "misleading": list(AGENTS)}
runs_of = [(d, name, s) for d in DATA for name in AGENTS_ON[d] for s in SEEDS]  # one job per (data, agent, seed)
jobs = [dict(algo=AGENTS[name][0], seed=s, data=DATA[d], **AGENTS[name][1], **common) for d, name, s in runs_of]
jobs.append(dict(algo="cql", seed=SEEDS[0], data=cartpole.NARROW, cql_alpha=1.0, target_tau=0.0, **common))  # frozen
# Full runs: one fresh worker process per run, on every core. --quick: the tiny runs one after another in this
# process (starting a worker costs more than a short run).
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
by_data = {d: {name: [r for (dd, nn, _), r in zip(runs_of, results) if (dd, nn) == (d, name)] for name in names}
           for d, names in AGENTS_ON.items()}
runs, frozen = by_data["narrow"], results[-1]
# What %BC clones: the best quarter of each seed's misleading episodes (the same rule as BC's `training_data`)
kept = [cartpole.dataset(seed=s, **cartpole.MISLEADING).top_episodes(TOP_FRACTION) for s in SEEDS]
filtered = {"episodes": [k.n_episodes for k in kept],
            "of_episodes": [facts["misleading"][s]["episodes"] for s in SEEDS],
            "return_mean": [float(k.episode_returns().double().mean()) for k in kept]}


def fmt(values):
    return [float(f"{v:.3g}") for v in values]


for d, agents in by_data.items():
    for name, rs in agents.items():
        q = f"peak q_max {fmt([r.peak('q_max') for r in rs])}, " if name not in IMITATORS else ""
        print(f"{d:10s} {name:12s} {q}return {cartpole.mean_pm_std([r.final_return for r in rs])}")
print(f"%BC on the misleading data clones {filtered['episodes']} of {filtered['of_episodes']} episodes, of mean "
      f"return {fmt(filtered['return_mean'])} (all episodes: {fmt(behaviour['misleading'])})")
print(f"CQL alpha=1 with the target never updated (seed {SEEDS[0]}): final q_mean {frozen.final('q_mean'):.2f}, "
      f"peak q_max {frozen.peak('q_max'):.2f}, return {frozen.final_return:.1f}")

# %% [markdown]
# ## Q over training, and what each greedy policy earns
# Top row, the narrow data: q_max on a log scale with the honest ceiling $1/(1-\gamma) = 100$ and the data's
# best discounted Monte-Carlo return; where each greedy policy falls on the data's states (the share that
# picks the action the behaviour rarely took); rollout returns (20 episodes per seed; dots are seeds)
# against the behaviour policy and BC. Bottom row, the same on the misleading data (there the "rarely taken"
# action is the good heuristic's, 40% of the data), with %BC beside BC.

# %%
COLORS = {name: f"C{i}" for i, name in enumerate(AGENTS)}  # one colour per agent in every panel
fig, ax = plotting.new_figure(ncols=3, nrows=2, width=4.6, height=3.8)
wrap = {k: k.replace(" ", "\n") for k in AGENTS}  # two-line bar labels: the panels are narrow
bar_colors = {"behaviour": "gray", **{wrap[k]: c for k, c in COLORS.items()}}
for row, (d, agents) in zip(ax.reshape(2, 3), by_data.items()):
    q_runs = {k: v for k, v in agents.items() if k not in IMITATORS}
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
              "in the top left, which lines leave the 1/(1-gamma) = 100 line by decades and which stay near it; top "
              "middle, whether the penalty moves the greedy choice towards the data's own share; on the right, each "
              "agent's returns against BC's (and, on the misleading data, %BC's) seed by seed")

# %% [markdown]
# ## The claims, measured
# Every claim that compares two agents is paired by seed (seed k of both trained on the same data and evaluated
# on the same episodes) and gets one of three verdicts (`claims.paired_verdict`): it **holds** when the first is
# higher in every seed; it **fails** when the first cannot be ahead by the gap that matters (25 return points,
# or 10 points of the data's states for the greedy choice) even at the edge of the per-seed differences' spread
# (mean + std); otherwise it is **not resolved**, and the line names the smallest gap these seeds could have
# detected. The claims on Q's size are per-seed thresholds (peak q_max above or below twice the 100 CartPole can
# pay) that hold in at least 4 of the 5 seeds (2 of 2 with `--quick`) and fail otherwise: such a test decides
# either way. The detail gives the per-seed numbers.

# %% tags=["harness"]
ret = {d: {k: [r.final_return for r in v] for k, v in a.items()} for d, a in by_data.items()}
peak = {d: {k: [r.peak("q_max") for r in v] for k, v in a.items() if k not in IMITATORS} for d, a in by_data.items()}
qdata = {k: [r.final("q_mean") for r in v] for k, v in runs.items() if k not in IMITATORS}
rare = {k: [r.diagnostics["coverage"]["greedy_rare_fraction"] for r in v] for k, v in runs.items()
        if k not in IMITATORS}
CQL, ZERO, STRONG, MAX = "CQL alpha=1", "CQL alpha=0", "CQL alpha=10", cartpole.Q_POSSIBLE_MAX
GROUNDED = 2 * MAX  # "grounded": Q of the order CartPole can pay, not decades past it (a margin of 2)
K_OF_N = f"a per-seed threshold: holds in at least {NEED} of the {len(SEEDS)} seeds, else fails"
r_n, r_m = ret["narrow"], ret["misleading"]
flags = claims.exceeds(peak["narrow"][ZERO], GROUNDED)
report.claim("alpha0_q_exceeds_possible_max", claims.in_at_least(flags, NEED),
             f"the control (alpha = 0: target network, no penalty) can fail: peak q_max "
             f"{fmt(peak['narrow'][ZERO])} > {GROUNDED:.0f} (twice 1/(1-gamma)) in {claims.k_of_n(flags)} ({K_OF_N})")
for name, agent in (("cql_q_grounded", CQL), ("strong_penalty_q_grounded", STRONG)):
    flags = claims.within(peak["narrow"][agent], GROUNDED)
    report.claim(name, claims.in_at_least(flags, NEED),
                 f"{agent}: peak q_max over training {fmt(peak['narrow'][agent])} <= {GROUNDED:.0f} (twice "
                 f"1/(1-gamma)) in {claims.k_of_n(flags)} ({K_OF_N}); final mean Q at the data's actions "
                 f"{fmt(qdata[agent])} (the data's best Monte-Carlo return {fmt(mc_max['narrow'])}; target time "
                 f"constant {1 / (TAU * (1 - cartpole.GAMMA)):.0f} steps, {STEPS} steps of training)")


def paired_claim(name: str, a: Sequence[float], b: Sequence[float], effect: float, what: str) -> None:
    """Claim "a beats b" (paired by seed) with its three-way verdict, its effect and the per-seed numbers."""
    diff = np.subtract(a, b)
    report.claim(name, claims.paired_verdict(a, b, effect=effect),
                 f"{what}: {fmt(a)} vs {fmt(b)} (higher in {claims.k_of_n(claims.paired_greater(a, b))}; mean "
                 f"difference {diff.mean():.3g} ± {diff.std():.3g}; holds if higher in every seed, fails if the "
                 f"difference's mean + std is under {effect:g}, the smallest gap that matters)")


paired_claim("penalty_moves_greedy_choice_to_data_actions", rare[ZERO], rare[CQL], SHARE_EFFECT,
             "the share of the narrow data's states where the greedy action is the rarely taken one, without the "
             "penalty (alpha 0) vs with it (alpha 1)")
COMPARISONS = [(CQL, ZERO, "penalty_improves_return"), (CQL, "naive DQN", "cql_beats_naive"),
               (CQL, "BC", "cql_beats_bc"), (STRONG, "BC", "strong_penalty_beats_bc"),
               (ZERO, STRONG, "strong_penalty_costs_return")]
for d, r_d in (("narrow", r_n), ("misleading", r_m)):
    tag = "" if d == "narrow" else "misleading_"
    extra = [(CQL, "%BC", "cql_beats_filtered_bc"), (STRONG, "%BC", "strong_penalty_beats_filtered_bc")]
    for agent, other, name in COMPARISONS + (extra if "%BC" in r_d else []):
        paired_claim(f"{tag}{name}", r_d[agent], r_d[other], RETURN_EFFECT,
                     f"{d} data, return of {agent} vs {other}")
flags = claims.paired_greater(behaviour["misleading"], r_m["BC"])
report.claim("misleading_bc_copies_the_bad_action", claims.in_at_least(flags, NEED),
             f"on the misleading data BC returns {fmt(r_m['BC'])}, below the behaviour's own mean "
             f"{fmt(behaviour['misleading'])} in {claims.k_of_n(flags)} ({K_OF_N}; it takes the frequent, bad "
             f"action; %BC returns {fmt(r_m['%BC'])}; on the narrow data BC returns {fmt(r_n['BC'])})")
for d, agents in by_data.items():
    for k in agents:
        report.add(f"{d}/{k}", {"seeds": SEEDS, "return": ret[d][k], "peak_q_max": peak[d].get(k),
                                "final_q_mean": None if k in IMITATORS else [r.final("q_mean") for r in agents[k]],
                                "coverage": [r.diagnostics.get("coverage") for r in agents[k]]})
report.add("filtered_bc_kept", filtered)
report.add("frozen_target_seed0", {"seed": SEEDS[0], "final_q_mean": frozen.final("q_mean"),
                                   "peak_q_max": frozen.peak("q_max"), "return": frozen.final_return})
report.add("behaviour_return", behaviour)
report.add("mc_return_max", mc_max)
report.add("dataset", {d: {str(s): f for s, f in fd.items()} for d, fd in facts.items()})
report.add("design", {"steps": STEPS, "batch_size": BATCH, "eval_episodes": EVAL_EPISODES, "target_tau": TAU,
                      "data": DATA, "grounded_below": GROUNDED, "top_fraction": TOP_FRACTION,
                      "return_effect": RETURN_EFFECT, "share_effect": SHARE_EFFECT})
report.save()

# %% [markdown]
# ## Take-away
# This quotes the recorded full run (`bench/results/lesson_02_summary.json`, 2026-12-25, 5 seeds, 3000 steps), not
# your run: a `--quick` run shows each claim's recorded verdict beside its own, and at its budget many differ. Of
# the 17 claims, 8 hold, 4 fail and 5 are not resolved.
#
# - **The control fails where it can.** Without the penalty the same agent, with the same target network
#   and budget, runs its Q on the narrow data to 4.3e5-9.4e5 in 5 of 5 seeds, against the 100 CartPole can pay,
#   and its greedy action is the rarely taken one in 0.50-0.55 of the data's states (the data's own share: 0.05-0.06):
#   it no longer tells the two actions apart. It returns 9.8 ± 1.1, as naive DQN (9.4 ± 0.2).
# - **alpha = 1 is not enough here** (`cql_q_grounded` fails): its Q stays near 100 in 2 of 5 seeds (peak 110 and
#   118) and diverges in 3 (5.4e5-1.2e6). The two grounded seeds return 482 and 401 and pick the rare action in
#   0.08 and 0.13 of the states; the three others return 9 and pick it in 0.50-0.59. So whether alpha = 1 improves
#   on alpha = 0, beats naive DQN or moves the greedy choice is **not resolved**: the seeds split, and only gaps
#   above 214 return points (0.2 of the states for the greedy choice) could have shown. It does not beat BC
#   (fails: lower in 5 of 5 seeds). Two of its claims were `true` in earlier records only because the slow
#   default target (Polyak 0.005) could not let Q pass about 14 in 3000 steps.
# - **alpha = 10 grounds Q**: peak 108-113 in 5 of 5 seeds, the mean Q at the data's actions 98-106, next to
#   what the data's returns say (99.3), the greedy action on the rare one in 0.03-0.04 of the states, and a return
#   of 500 in every seed. So does plain imitation: BC also returns 500 in every seed, so "alpha 10 beats BC" fails
#   (a tie, 0 ± 0, cannot be 25 points ahead). Its penalty is a classifier of the data's actions, and where the
#   data's frequent action is good, imitation is all it needs. There the penalty costs nothing: alpha 0 is 490
#   below it.
# - **On the misleading data the roles change.** BC copies the frequent, bad action and returns 9.0 ± 0.1, below
#   the behaviour it learned from (16.0) in 5 of 5 seeds. %BC, trained on the best quarter of the episodes (51-59
#   of 200, mean return 23-25), returns 25.0 ± 6.6: the level of the episodes it kept. Every Q-learner does better,
#   because the good action is in the data often enough (40%) for its value to be learned: CQL alpha = 1 returns
#   274 ± 134 and beats naive DQN (109 ± 21), BC and %BC in every seed; alpha = 10 returns 78 ± 69 and beats BC and
#   %BC in every seed too (by as little as 5 points over %BC in one seed). alpha = 0 has the highest mean,
#   390 ± 138, but against it neither "alpha 1 improves on alpha 0" (lower in 3 of 5 seeds, equal in one) nor
#   "alpha 10 costs return" (lower in 4 of 5) is resolved by 5 seeds: only gaps above 148 and 194 could have shown.
#   Only alpha 10 keeps Q under 100 here (peak 17.6-31.9, below or near the data's best Monte-Carlo returns of
#   31-55), and it returns the least of the three: a grounded Q does not make a good policy when the data's
#   frequent action is bad. alpha 0 and 1 peak at 398-1580, naive DQN at 1e4-9.8e4.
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
