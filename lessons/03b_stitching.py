# %% [markdown]
# # Lesson 3b — Where the expectile matters: stitching a path no episode walked
#
# Lesson 3 found that IQL's expectile made no difference on CartPole, not even on the misleading data
# where imitation is wrong. That is what the theory predicts there. With $\tau = 0.5$, V is the mean of Q
# over the data's actions, the behaviour's own value. The advantage-weighted policy is then one step of
# policy improvement over the behaviour: at each state it prefers the action that is best *if the behaviour
# takes over afterwards*. On CartPole that action is already the good one, so a higher $\tau$ has
# nothing left to add.
#
# A higher $\tau$ pays where one step of improvement is not enough: where an action is good only if
# good actions follow it, and the log holds those good actions in *other* episodes. This lesson builds
# that situation on purpose, as a chain (`offline_rl.gridworld.ChainEnv`):
# - at the start, action 0 takes a sure **exit** (reward 3, the end); action 1 enters a **corridor** of
#   9 states;
# - in the corridor, action 1 moves on and action 0 steps off (reward 0, the end); moving on from the
#   last state reaches the **goal** (reward 10). The best return from the start is 10, through 9 moves on.
#
# The log was gathered by a behaviour that enters with probability 0.3 and moves on with probability 0.6,
# starting each episode from a state drawn anywhere on the chain: 300 episodes. Many of them reach the
# goal from inside the corridor, and about 30 begin at the start. Almost none of those can reach the goal
# ($0.3 \times 0.6^9 \approx 0.3\%$ each; the first claim checks that none does). So the good
# action at the start *is* in the log (30% of its starts), and so are the good actions after it, but in
# different episodes: to find the path, a method has to stitch them.
#
# What each method should do, before any training:
# - **BC** copies the most frequent action in each state: the exit at the start (70%). Return 3.
# - **%BC** (the best quarter of the episodes by return): about 16% of the episodes reach the goal, all from
#   inside the corridor, so the quarter also holds the exits (return 3) and no entering from the start. Return 3.
# - **IQL** backs the goal's value up along the corridor through $V$. With moving on at 60% of the corridor's
#   logged actions, the $\tau$-expectile of $\{Q(s, \text{on}), 0\}$ is $c\,Q(s, \text{on})$, with
#   $c = \tau p / (\tau p + (1 - \tau)(1 - p))$ and $p = 0.6$. The goal's 10 reaches the start as
#   $10\, c^9 \gamma^8$: 0.09 at $\tau = 0.5$, 0.96 at $\tau = 0.7$, 4.85 at $\tau = 0.9$. Only at 0.9 does
#   entering beat the exit's 3. The value leaks away at every state where the log also steps off, and a higher
#   expectile lets less of it leak.
# - **Naive DQN** backs up $\max_a Q(s', a)$, the full max, with nothing else: the control. Both actions are
#   logged in every state of the chain, so the max never reaches an action the data lacks, and it should enter.
# - **CQL** backs up the same full max and should enter too (its penalty pulls Q towards the logged actions but
#   does not forbid a logged one).
# - **The DT**, asked for the log's best return (10) at the start, has never seen that return there. Whether it
#   enters depends on how it generalizes from the corridor, where a return-to-go of 10 always goes with moving on.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.course import LessonReport, claims, lesson_args, show_source
from offline_rl.course import stitching as st
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds), for a first look; `--quick` sets it too
args = lesson_args("3b", quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3 if args.quick else 5)]  # 5 seeds; --quick: 3
NEED = claims.seeds_needed(len(SEEDS))  # "in at least NEED of the seeds": 4 of 5 (quick: 3 of 3)
STEPS, DT_STEPS = (100, 50) if args.quick else (1000, 500)
print(f"{'quick' if args.quick else 'full'} run: {STEPS} steps (the DT {DT_STEPS}); seeds {SEEDS}")

# "A beats B" is paired by seed (both trained on seed k's log, both evaluated from the start of the same chain) and
# gets one of three verdicts (claims.paired_verdict): it holds if A's return is higher in every seed; it fails if
# A cannot be RETURN_EFFECT ahead even at the edge of the per-seed differences' spread (mean + std); otherwise it
# is not resolved, with the smallest gap these seeds could have detected. A policy's return here is 10 (the
# corridor), 3 (the exit) or 0 (stepping off): taking the corridor where the other exits gains 7, so
# RETURN_EFFECT = 3.5 is that gain in half the seeds, the smallest lead that says "A stitches more often than B".
RETURN_EFFECT = (st.GOAL_REWARD - st.EXIT_REWARD) / 2

# %% [markdown]
# ## The code this lesson runs
# The behaviour and the log, the exact backup that says what IQL should learn on it, and one training run.
# The exact backup is IQL's two equations solved on a table of the logged states and actions, with no network:
# $Q(s, a) = r + \gamma (1 - d) V(s')$ and $V(s)$ = the $\tau$-expectile of the logged $Q(s, \cdot)$, repeated
# until nothing changes. It is the independent reference the trained networks are checked against.

# %%
show_source(st.behaviour, st.weighted_expectile, st.tabular_iql, st.run_job)

# %% [markdown]
# ## The log, and what the exact backup predicts

# %%
data = {s: st.dataset(s) for s in SEEDS}
facts = {s: st.data_facts(ds) for s, ds in data.items()}
for s, f in facts.items():
    print(f"seed {s}: {f['episodes']} episodes, {f['transitions']} transitions, mean return {f['return_mean']:.2f}; "
          f"{f['episodes_reaching_goal']} reach the goal ({f['share_reaching_goal']:.0%}); "
          f"{f['episodes_from_start']} begin at the start, {f['from_start_reaching_goal']} of them reach the goal")
tabular = {t: {s: st.tabular_iql(ds, t) for s, ds in data.items()} for t in st.TAUS}
report.table(["tau", "closed form Q(start, enter)", "exact backup on the log: Q(start, enter), per seed",
              "action at the start (exit = 0)"],
             [[t, f"{st.expectile_threshold(t):.2f}",
               ", ".join(f"{x['q'][0, 1]:.2f}" for x in tabular[t].values()),
               ", ".join(str(x["action_at_start"]) for x in tabular[t].values())] for t in st.TAUS],
             title=f"the exit pays {st.EXIT_REWARD:g}: entering wins where Q(start, enter) is above it")

# %% [markdown]
# ## Eight methods, five seeds (three in a quick run)
# BC, %BC, naive DQN, CQL, IQL at $\tau$ = 0.5, 0.7, 0.9 and the DT on each seed's log, each from the package
# (`offline-rl train ALGO` with these settings), every Q-learner with the Polyak rate 0.1 of lessons 1-3. All
# are evaluated from the start; the chain is deterministic, so each policy has one return.

# %%
jobs = [dict(method=m, seed=s, steps=STEPS, dt_steps=DT_STEPS, device=args.device) for m in st.METHODS for s in SEEDS]
results = run_parallel(st.run_job, jobs, workers=1 if args.quick else None, desc="runs")
runs = {m: [r for r in results if r["method"] == m] for m in st.METHODS}
returns = {m: [r["return"] for r in rs] for m, rs in runs.items()}
for m, (_, _, label) in st.METHODS.items():
    print(f"{label:12s} return from the start per seed {returns[m]}   mean training time "
          f"{np.mean([r['train_seconds'] for r in runs[m]]):.0f} s")
learned_v = {t: [r["v"] for r in runs[f"iql_{t}"]] for t in st.TAUS}
for t in st.TAUS:
    gap = np.abs(np.array(learned_v[t]) - np.array([x["v"] for x in tabular[t].values()])).max(axis=1)
    print(f"IQL tau={t}: trained V(start) {np.round([v[0] for v in learned_v[t]], 2).tolist()}, exact "
          f"{np.round([x['v'][0] for x in tabular[t].values()], 2).tolist()}; largest gap over the states per seed "
          f"{np.round(gap, 2).tolist()}")

fig, ax = plotting.new_figure(ncols=2, width=6.0, height=4.8)
st.plot_values(ax[0], learned_v, {t: np.mean([x["v"] for x in tabular[t].values()], axis=0) for t in st.TAUS})
label = {m: st.METHODS[m][2].replace(" tau=", "\ntau=") for m in st.METHODS}
plotting.bars(ax[1], {label[m]: v for m, v in returns.items()}, colors={label[m]: st.COLORS[m] for m in st.METHODS},
              ylabel="return from the start", title=f"return ({STEPS} steps, the DT {DT_STEPS}; {len(SEEDS)} seeds)",
              hlines={"the exit": st.EXIT_REWARD, "the goal": st.GOAL_REWARD}, limits=(0.0, st.GOAL_REWARD))
ax[1].tick_params(axis="x", labelsize=7)
ax[1].set_ylim(0, st.GOAL_REWARD * 1.35)
report.figure(plotting.save(fig, args.out / "stitching.png"),
              "on the left, how far back the goal's value reaches for each tau (lines: the exact backup; dots: the "
              "trained IQL); on the right, which methods take the corridor (10) and which the exit (3)")

# %% [markdown]
# ## The claims, measured
# Three kinds of claim, each decided either way or left open with its reason:
# - **the log and the exact backup**: facts about each seed's log (no episode from the start reaches the goal) and
#   what the exact backup does on it, true or false in every seed;
# - **the trained IQL against the exact backup**: per-seed thresholds (V within 0.5, 5% of the goal's reward, at
#   every state; the same action at the start) that hold in at least 4 of the 5 seeds (3 of 3 with `--quick`) and
#   fail otherwise;
# - **"A beats B"** on the return from the start, paired by seed: it **holds** when A is higher in every seed,
#   **fails** when A cannot be 3.5 ahead (the corridor's gain of 7 over the exit, in half the seeds) even at the
#   edge of the per-seed differences' spread, and is otherwise **not resolved**, with the smallest gap these
#   seeds could have detected.

# %% tags=["harness"]
report.add("design", {"length": st.LENGTH, "exit_reward": st.EXIT_REWARD, "goal_reward": st.GOAL_REWARD,
                      "enter_p": st.ENTER_P, "forward_p": st.FORWARD_P, "episodes": st.EPISODES, "steps": STEPS,
                      "dt_steps": DT_STEPS, "seeds": SEEDS, "return_effect": RETURN_EFFECT,
                      "methods": {m: [a, kw] for m, (a, kw, _) in st.METHODS.items()}})
report.add("data_facts", facts)
report.add("returns", returns)
report.add("tabular", {str(t): {str(s): {"v": x["v"].tolist(), "q_start": x["q"][0].tolist(),
                                         "action_at_start": x["action_at_start"]} for s, x in by.items()}
                       for t, by in tabular.items()})
report.add("closed_form_q_start_enter", {str(t): st.expectile_threshold(t) for t in st.TAUS})
report.add("runs", results)
report.claim("no_logged_episode_crosses_the_chain",
             all(f["from_start_reaching_goal"] == 0 and f["episodes_reaching_goal"] > 0 for f in facts.values()),
             "in every seed episodes reach the goal, none of them from the start: "
             + "; ".join(f"{f['episodes_reaching_goal']} reach it, {f['from_start_reaching_goal']} of the "
                         f"{f['episodes_from_start']} from the start" for f in facts.values()))
predicted = {t: [x["action_at_start"] for x in tabular[t].values()] for t in st.TAUS}
report.claim("exact_backup_enters_only_at_the_highest_tau",
             all(a == 0 for t in st.TAUS[:-1] for a in predicted[t]) and all(a == 1 for a in predicted[st.TAUS[-1]]),
             f"the exact backup's action at the start per tau and seed (1 = enter): {predicted}")
V_TOLERANCE = 0.5  # 5% of the goal's reward: "the network learned the exact backup" at every state
for t in st.TAUS:
    gap = np.abs(np.array(learned_v[t]) - np.array([x["v"] for x in tabular[t].values()])).max(axis=1)
    report.claim(f"iql_{t}_learns_the_exact_backup", claims.in_at_least(gap < V_TOLERANCE, NEED),
                 f"largest |V_trained(s) - V_exact(s)| over the 10 states per seed {np.round(gap, 2).tolist()}; "
                 f"holds if below {V_TOLERANCE} in at least {NEED} seeds")
    trained = [r["actions"][0] for r in runs[f"iql_{t}"]]
    same = [a == b for a, b in zip(trained, predicted[t])]
    report.claim(f"iql_{t}_acts_as_the_exact_backup", claims.in_at_least(same, NEED),
                 f"trained IQL tau={t}'s action at the start {trained} vs the exact backup's {predicted[t]}: the same "
                 f"in {claims.k_of_n(same)} (holds in at least {NEED})")




def paired_claim(name: str, a: str, b: str) -> None:
    """Claim "`a` beats `b`" on the return from the start, paired by seed (`claims.paired_verdict`, RETURN_EFFECT)."""
    diff = np.subtract(returns[a], returns[b])
    report.claim(name, claims.paired_verdict(returns[a], returns[b], effect=RETURN_EFFECT),
                 f"{st.METHODS[a][2]} {returns[a]} vs {st.METHODS[b][2]} {returns[b]}: higher in "
                 f"{claims.k_of_n(claims.paired_greater(returns[a], returns[b]))}, mean difference "
                 f"{diff.mean():.2f} ± {diff.std():.2f} (holds if higher in every seed; fails if the difference's "
                 f"mean + std is under {RETURN_EFFECT:g}, the corridor's gain of 7 in half the seeds)")


top = f"iql_{st.TAUS[-1]}"
paired_claim("high_expectile_beats_mean", top, "iql_0.5")
paired_claim("high_expectile_beats_bc", top, "bc")
paired_claim("high_expectile_beats_filtered_bc", top, "filtered_bc")
paired_claim("cql_beats_bc", "cql", "bc")
paired_claim("naive_dqn_beats_bc", "naive_dqn", "bc")
paired_claim("dt_beats_filtered_bc", "dt", "filtered_bc")
report.save()

# %% [markdown]
# ## Take-away
# What follows reads the recorded full run, whose numbers close this section; a `--quick` run trains too briefly
# for its IQL to follow the exact backup. Stitching here needs a backup that carries the goal's value past the
# states where the log stepped off. Any full-max backup does that: naive DQN and CQL back up
# $\max_a Q(s', a)$, and on this chain, where both actions are logged in every state, the max is safe. The
# expectile is IQL's way to approach that max without asking Q about actions the data lacks, and it stitches
# only when $\tau$ is high enough for the log's branching: at $\tau = 0.5$ (and at the standard 0.7) the goal's
# value leaks away at every corridor state where the log also stepped off, and the start sees a corridor worth
# less than the exit. At 0.9 the expectile sits close to the better logged action, enough of the goal's value
# reaches the start, and the advantage-weighted policy enters a corridor that no logged episode walked from the
# start. The exact backup predicted the threshold before any training, from the log alone, and the trained
# networks are checked against it state by state: its closed form, $10\,c^9\gamma^8$ with $c$ from $\tau$ and
# the log's moving-on rate, is how to choose $\tau$ from a log without trying policies in the environment.
#
# Two limits are worth keeping next to lesson 3's CartPole result. The expectile never reaches the max:
# with a longer corridor, or with moving on rarer in the log, 0.9 would not be enough either (the closed form
# says how much is needed). And the filters, BC and %BC, cannot stitch: the best quarter of the episodes never
# enters from the start, because no good episode does. The DT's row shows what return conditioning does
# with a return it never saw at that state.
#
# What the recorded full run says (`bench/results/lesson3b_full_summary.json`, 2026-12-25, 5 seeds, 1000 steps, the
# DT 500; not your run: a `--quick` run, at 100 steps, shows each claim's recorded verdict beside its own, and its
# IQL has not yet learned what the exact backup predicts). Of its 14 claims, 12 hold, 1 fails and 1 is not
# resolved. No logged episode crosses the chain in any seed (23-34 of each log's 300 begin at the start, none of
# them reaches the goal). The exact backup enters only at tau 0.9 (Q(start, enter) 4.62-4.93 per seed, against
# 0.85-1.04 at 0.7 and 0.08-0.11 at 0.5; the closed form says 4.85, 0.96 and 0.09), and the trained IQL does what
# it predicts in every seed: 3 at tau 0.5 and 0.7, 10 at 0.9. Its V is within 0.07 of the exact one at every
# state for tau 0.5 and 0.7; at 0.9 within 0.30-0.51, so `iql_0.9_learns_the_exact_backup` (below 0.5 in 4 of 5
# seeds) fails by two seeds at 0.50 and 0.51, while the action it takes is right. Naive DQN, the full max with
# nothing else, and CQL return 10 in every seed, BC and %BC 3 in every seed: any full-max backup stitches here, and
# IQL only at the tau the exact backup asks for (its 0.9 beats tau 0.5, BC and %BC in every seed). The DT returns
# 10 in 3 of 5 seeds and 3 in the others: `dt_beats_filtered_bc` is not resolved (a mean lead of 4.2 ± 3.4 over
# %BC, neither ahead in every seed nor short of the 3.5 that matters): the return token of 10, seen only inside
# the corridor, sometimes carries over to the start.
