# %% [markdown]
# # Lesson 3 — Implicit Q-learning: expectiles, never querying unseen actions
#
# CQL lets Q be evaluated at any action and then pushes the unseen ones down. IQL never asks Q about
# an action the data did not take. It learns a state value V by *expectile regression* on Q at the
# data's actions, bootstraps Q from V, and only at the end extracts a policy. With the expectile loss
# $L_2^\tau(u) = |\tau - \mathbb{1}(u < 0)|\,u^2$ and $d = 1$ where the episode ended by failure:
#
# $$L_V = \mathbb{E}_{(s,a)\sim D}\big[L_2^\tau\big(Q_{\bar\theta}(s, a) - V(s)\big)\big]$$
#
# $$L_Q = \mathbb{E}_{(s,a,r,s')\sim D}\big[\big(r + \gamma\,(1 - d)\,V(s') - Q(s, a)\big)^2\big]$$
#
# $$L_\pi = -\mathbb{E}_{(s,a)\sim D}\big[\min\big(e^{\beta A(s,a)}, 100\big) \log \pi(a \mid s)\big],
# \qquad A(s, a) = Q_{\bar\theta}(s, a) - V(s)$$
#
# ($Q_{\bar\theta}$ is the target network). The expectile loss weighs errors above V by $\tau$ and below
# by $1 - \tau$. $\tau = 0.5$ is plain regression: V is the *mean* of Q over the data's actions (the
# behaviour's value). As $\tau \to 1$, V moves up to the *maximum* over the data's actions: Q-learning's
# max, restricted to what was actually done. Q never needs an action the data lacks: its target is
# $V(s')$, not $\max_{a'} Q(s', a')$. The policy is advantage-weighted regression (AWR): copy the data's
# actions with weights $\exp(\beta A)$, the ones with $A > 0$ more.
#
# **Where the newsletter's sketch was wrong.** Its IQL learned V and Q and stopped there: it had no policy
# extraction at all, so it never said how to act. The tempting shortcut, $\mathrm{argmax}_a\, Q(s, a)$, brings back
# the `max` over actions that IQL was built to avoid; the last section measures it beside the AWR policy.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.algos.iql_discrete import IQLAgent
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(3, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3 if args.quick else 5)]  # 5 seeds, as lessons 1 and 2; --quick: 3
NEED = claims.seeds_needed(len(SEEDS))  # "in at least NEED of the seeds": 4 of 5 (quick: 3 of 3)
TARGET_TAU = 0.1  # every Q-learner's target rate: a time constant of 1000 steps, so Q converges in 3000 (lesson 2)
TAUS = (0.5, 0.7, 0.9)
STEPS = 300 if args.quick else 3000
BATCH = 64 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 25 if args.quick else 100
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)
DATA = {"broad": {}, "misleading": cartpole.MISLEADING}  # lesson 1's broad data; lesson 2's misleading data
datasets = {s: cartpole.dataset(seed=s) for s in SEEDS}
facts = {d: {s: cartpole.dataset_facts(cartpole.dataset(seed=s, **kw)) for s in SEEDS} for d, kw in DATA.items()}
behaviour = [facts["broad"][s]["behaviour_return_mean"] for s in SEEDS]

# %% [markdown]
# ## The code this lesson runs
# The two pieces IQL adds to Q-learning (shared with the continuous IQL of lesson 5), the three losses of
# one batch, and the two ways of turning the result into a policy.
#
# > **What the newsletter's sketch got wrong: no target network.** Its IQL had none: $L_V$ regressed V on
# > the *online* Q, the network the same step is updating. V chases Q, Q bootstraps from V, and nothing
# > holds either still: the feedback loop a target network is there to slow down in DQN. Here $L_V$ and
# > the advantage of $L_\pi$ read $Q_{\bar\theta}$, a Polyak average of Q
# > ($\bar\theta \leftarrow (1 - \tau_{\mathrm{target}})\,\bar\theta + \tau_{\mathrm{target}}\,\theta$ after
# > every step; here $\tau_{\mathrm{target}} = 0.1$, as in lesson 2). Tests, in `tests/test_dqn_cql_iql.py`:
# > `test_iql_value_regresses_on_the_target_network` (V's loss and the advantage are computed from a target
# > network made to differ from the online one, and the online one gives another loss) and
# > `test_iql_target_network_is_a_polyak_average_of_q`.

# %%
show_source(expectile_loss, advantage_weights, IQLAgent.losses, IQLAgent.act)

# %% [markdown]
# ## An expectile on real numbers first
# Every CartPole episode starts near the same upright state, so the discounted returns the behaviour
# policy obtained from its first step are samples of "what can follow from s0". Their tau-expectile,
# found by gradient descent on the expectile loss exactly as IQL fits V, slides from their mean
# (tau = 0.5) towards their maximum.

# %%
ds0 = datasets[SEEDS[0]]
g0 = ds0.discounted_returns(cartpole.GAMMA)[ds0.episode_starts].float().cpu()
taus_toy = (0.5, 0.7, 0.9, 0.99)
toy = {tau: float(cartpole.fit_expectile(g0[None, :], tau, steps=2000, lr=0.5)[0]) for tau in taus_toy}
fig, ax = plotting.new_figure(ncols=2)
ax[0].hist(g0.numpy(), bins=20, color="lightgray", edgecolor="gray")
for i, (tau, v) in enumerate(toy.items()):
    ax[0].axvline(v, color=f"C{i}", label=f"tau={tau}: {v:.1f}")
ax[0].axvline(float(g0.mean()), color="k", ls=":", label=f"mean {float(g0.mean()):.1f}")
ax[0].axvline(float(g0.max()), color="k", ls="--", label=f"max {float(g0.max()):.1f}")
ax[0].set_xlabel("discounted return from the first step")
ax[0].set_ylabel("episodes")
ax[0].set_title("expectiles of the data's returns from s0")
ax[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.22), ncol=2)  # below the axes, off the data
report.add("toy_expectiles", {str(k): v for k, v in toy.items()})

# %% [markdown]
# ## IQL with tau = 0.5, 0.7, 0.9, five seeds each (three with `--quick`)
# After training we measure, over every state of the dataset, V(s) and what V regresses onto: the
# target Q at the data's action (its mean is what tau = 0.5 aims at) and max_a Q_target(s, a) (with 70%
# random actions both actions occur all over the data, so this max is over in-data actions). The plot
# shows where V sits between them, (V - mean) / (max - mean): 0 at the mean, 1 at the max. The
# higher tau, the higher V should sit — and, since Q bootstraps from V(s'), the more
# optimistic the whole backup becomes (from the behaviour's value towards Q-learning's). If V lies
# *below* the mean, it has not caught up with Q yet within this budget: the two are learned together.

# %%
AGENTS = {**{f"IQL tau={t}": ("iql", {"expectile": t, "target_tau": TARGET_TAU, "extra_policies": ("greedy",)})
             for t in TAUS},
          "CQL": ("cql", {"target_tau": TARGET_TAU}), "naive DQN": ("naive-dqn", {}),
          "BC": ("bc", {"normalize_obs": False})}  # BC with raw observations, as in lessons 2 and 6
ON = {"broad": list(AGENTS), "misleading": [f"IQL tau={t}" for t in TAUS] + ["BC"]}
keys = [(d, name) for d in DATA for name in ON[d]]
jobs = [dict(algo=AGENTS[name][0], seed=s, data=DATA[d], **AGENTS[name][1], **common)
        for d, name in keys for s in SEEDS]
# one fresh worker process per run, on every core (--quick: one after another here)
results = run_parallel(cartpole.run_job, jobs, workers=1 if args.quick else None, desc="runs")
runs = {key: results[i * len(SEEDS):(i + 1) * len(SEEDS)] for i, key in enumerate(keys)}
iql = {t: runs[("broad", f"IQL tau={t}")] for t in TAUS}
positions = {tau: [r.diagnostics["expectile_position"] for r in rs] for tau, rs in iql.items()}
for tau in TAUS:
    p = positions[tau]
    print(f"tau={tau}: V {cartpole.mean_pm_std([x['v_mean'] for x in p], 3)}, mean Q_target(s,a_data) "
          f"{cartpole.mean_pm_std([x['q_data_mean'] for x in p], 3)}, mean max_a Q_target "
          f"{cartpole.mean_pm_std([x['q_max_mean'] for x in p], 3)}, "
          f"(V - mean)/(max - mean) {cartpole.mean_pm_std([x['position'] for x in p])}")
plotting.sweep(ax[1], TAUS, np.array([[x["position"] for x in positions[t]] for t in TAUS]).T,
               xlabel="expectile tau", ylabel="(V - mean Q) / (max Q - mean Q)",
               title="trained IQL: where V sits (0 = mean, 1 = max)")
ax[1].axhline(0, color="k", ls=":", lw=1)
ax[1].axhline(1, color="k", ls="--", lw=1)
path = plotting.save(fig, args.out / "expectiles.png")
report.figure(path, "on the left, the expectile lines moving from the mean of the data's returns towards their "
                    "maximum as tau grows; on the right, whether the trained V sits higher between the mean (0) and "
                    "the max (1) for a higher tau")

# %% [markdown]
# ## IQL against CQL, BC and the behaviour policy, and the policy the sketch did not have
# IQL (tau = 0.7, AWR policy, beta = 3) and, from the very same trained networks, the greedy
# argmax_a Q(s, a); CQL with cql_alpha = 1 and BC on the same data and budget. With 70% random actions both
# actions occur in every state of this data, so the greedy argmax is not over unseen actions here; what
# it measures is whether acting on Q's own ranking of the two actions does as well as the
# advantage-weighted imitation of the data's good actions. The two are evaluated on the same episodes.

# %%
ret = {"behaviour": behaviour, "BC": [r.final_return for r in runs[("broad", "BC")]],
       "naive DQN": [r.final_return for r in runs[("broad", "naive DQN")]],
       "CQL": [r.final_return for r in runs[("broad", "CQL")]], "IQL (AWR)": [r.final_return for r in iql[0.7]],
       "IQL (greedy Q)": [r.extra_returns["greedy"] for r in iql[0.7]]}
mis = {"behaviour": [facts["misleading"][s]["behaviour_return_mean"] for s in SEEDS],
       "BC": [r.final_return for r in runs[("misleading", "BC")]],
       **{f"IQL tau={t}": [r.final_return for r in runs[("misleading", f"IQL tau={t}")]] for t in TAUS}}
for name, table in (("broad", ret), ("misleading", mis)):
    for k, v in table.items():
        print(f"{name:10s} {k:15s} return {cartpole.mean_pm_std(v)}")
awr_minus_greedy = np.array(ret["IQL (AWR)"]) - np.array(ret["IQL (greedy Q)"])
n_awr_better = int((awr_minus_greedy > 0).sum())
print(f"AWR policy minus greedy argmax Q, per seed: {awr_minus_greedy.round(1)}: AWR ahead in {n_awr_better} of "
      f"{len(SEEDS)} seeds (same networks, same evaluation episodes)")
fig, ax = plotting.new_figure(ncols=2, width=6.5, height=4.0)
for k, (name, table) in enumerate((("broad", ret), ("misleading", mis))):
    plotting.bars(ax[k], {label.replace(" (", "\n("): v for label, v in table.items()}, ylabel="episode return",
                  title=f"CartPole return, {name} data ({STEPS} steps, {len(SEEDS)} seeds)", limits=(0.0, 500.0))
    ax[k].tick_params(axis="x", labelsize=7)
path = plotting.save(fig, args.out / "iql_returns.png")
report.figure(path, "on the left, the IQL bars against the behaviour's, BC's and naive DQN's, and whether the AWR "
                    "policy and the greedy argmax Q of the same networks earn the same; on the right, BC below the "
                    "behaviour on the misleading data, and whether a higher expectile earns more there")

# %% [markdown]
# ## The claims, measured

# %% tags=["harness"]
for k, v in ret.items():
    report.add(f"{k} return", v)
report.add("expectile_positions", {str(t): positions[t] for t in TAUS})
report.add("iql_tau_returns", {str(t): [r.final_return for r in iql[t]] for t in TAUS})
report.add("misleading_returns", mis)
report.add("design", {"steps": STEPS, "seeds": SEEDS, "target_tau": TARGET_TAU, "data": DATA, "agents": ON})
report.add("steps", STEPS)
v_by_tau = np.array([[x["v_mean"] for x in positions[t]] for t in TAUS])  # (taus, seeds)
report.claim("v_increases_with_tau", bool((np.diff(v_by_tau, axis=0) > 0).all()),
             f"mean V(s) over the data per tau {dict(zip(TAUS, [cartpole.mean_pm_std(v, 3) for v in v_by_tau]))}; "
             "increasing in tau on every seed")
report.claim("toy_expectile_moves_to_max", toy[0.5] < toy[0.7] < toy[0.9] <= float(g0.max()) + 1e-3
             and abs(toy[0.5] - float(g0.mean())) < 0.05,
             f"expectiles {toy} vs mean {float(g0.mean()):.2f}, max {float(g0.max()):.2f}")


def beats_claim(name: str, table: dict, a: str, b: str, where: str) -> None:
    """`a` beats `b`: higher in at least NEED seeds (4 of 5; quick: 3 of 3) and the mean difference beyond its
    spread (`claims.beats`)."""
    diff = np.subtract(table[a], table[b])
    report.claim(name, claims.beats(table[a], table[b], NEED),
                 f"{where} data, {len(SEEDS)} seeds: {a} {cartpole.mean_pm_std(table[a])} vs {b} "
                 f"{cartpole.mean_pm_std(table[b])}; higher in "
                 f"{claims.k_of_n(claims.paired_greater(table[a], table[b]))}, mean difference {diff.mean():.1f} "
                 f"± {diff.std():.1f}")


beats_claim("iql_beats_bc", ret, "IQL (AWR)", "BC", "broad")
beats_claim("iql_beats_naive", ret, "IQL (AWR)", "naive DQN", "broad")
beats_claim("cql_beats_bc", ret, "CQL", "BC", "broad")
beats_claim("misleading_iql_beats_bc", mis, "IQL tau=0.7", "BC", "misleading")
best = max((f"IQL tau={t}" for t in TAUS[1:]), key=lambda k: np.mean(mis[k]))  # the better of tau 0.7 and 0.9
beats_claim("misleading_higher_expectile_beats_mean", mis, best, "IQL tau=0.5", "misleading")
report.add("iql_vs_cql", f"IQL {cartpole.mean_pm_std(ret['IQL (AWR)'])} vs CQL {cartpole.mean_pm_std(ret['CQL'])}")
report.add("awr_minus_greedy_per_seed", awr_minus_greedy.tolist())
report.add("awr_ahead_of_greedy_in_seeds", f"{n_awr_better} of {len(SEEDS)}")
report.save()

# %% [markdown]
# ## Take-away
# IQL's only "max" is the expectile, and it is taken over actions that exist in the data; there is
# nothing for the Q-function to exploit at unseen actions. The price: V can only be as good as the best
# *logged* behaviour from each state, stitched together across states. And V and Q are not yet a policy:
# the advantage-weighted extraction is the third loss, not an afterthought.
#
# What the recorded full run says (`bench/results/lesson3_full_summary.json`, 2026-12-18, 5 seeds, every
# target at Polyak 0.1 so that Q converges):
# - On the broad data IQL returns 500 in four seeds and 497 in the fifth, and **BC** comes close (482, 500,
#   470, 451, 465): the data's most frequent action in every state is the heuristic's, so imitation recovers
#   most of it. `iql_beats_bc` holds, by 26 +- 16 (higher in 4 of 5 seeds, tied in one); with the first 3
#   seeds alone it did not (an earlier record): the margin is small, and 5 seeds are what resolve it. CQL
#   does not beat BC (two seeds at 123 and 180).
# - **The expectile moves V as the theory says** (0.1, 0.5 and 0.9 of the way from the mean to the max of
#   Q at tau 0.5, 0.7, 0.9), and at tau 0.9 it brings the over-estimation back: mean V 467-711, against the
#   100 that CartPole can pay. A target slow enough to hide that (Polyak 0.005) hid it in earlier records.
# - On the misleading data, where imitation is wrong (BC returns 9), IQL returns 86-352 at every tau:
#   beyond BC in every seed, and the expectile makes no difference beyond the seed spread (tau 0.9 above
#   tau 0.5 in 3 of 5 seeds, by 7 +- 81). There, one step of improvement over the behaviour is enough. Data
#   where it is not, a path whose good parts were logged in different episodes, is lesson 3b's.
