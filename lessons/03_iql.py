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
# the `max` over actions that IQL was built to avoid; the last section measures it beside the AWR policy, on data
# where both actions are common and on data where one of them is rare.

# %%
import numpy as np

from offline_rl import plotting
from offline_rl.algos.iql_discrete import IQLAgent
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.course import LessonReport, cartpole, claims, lesson_args, show_source
from offline_rl.course.which_method import RETURN_EFFECT, TOP_FRACTION
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
args = lesson_args(3, quick=QUICK)
report = LessonReport(args)
SEEDS = [args.seed + i for i in range(3 if args.quick else 5)]  # 5 seeds, as lessons 1 and 2; --quick: 3
# "A beats B" (claims.paired_verdict, paired by seed): holds if A is higher in every seed; fails if A cannot be
# RETURN_EFFECT = 25 return points (5% of CartPole's 500, lesson 6's effect) ahead even at the edge of the per-seed
# differences' spread; otherwise not resolved, with the smallest gap the seeds could have detected.
V_EFFECT = 1.0  # "V rises with tau" counts a rise of 1 in mean V (1% of the 100 that CartPole can pay)
TARGET_TAU = 0.1  # every Q-learner's target rate: a time constant of 1000 steps, so Q converges in 3000 (lesson 2)
TAUS = (0.5, 0.7, 0.9)
STEPS = 300 if args.quick else 3000
BATCH = 64 if args.quick else 256
EVAL_EPISODES = 4 if args.quick else 20
LOG_EVERY = 25 if args.quick else 100
common = dict(steps=STEPS, batch_size=BATCH, log_every=LOG_EVERY, eval_episodes=EVAL_EPISODES, device=args.device)
# lesson 1's broad data (70% random actions) and narrow data (10% random: the heuristic's action 95% of the time in
# every state, the other one 5%); lesson 2's misleading data (the bad action 60% of the time)
DATA = {"broad": {}, "narrow": cartpole.NARROW, "misleading": cartpole.MISLEADING}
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
          "BC": ("bc", {"normalize_obs": False}),  # BC with raw observations, as in lessons 2 and 6
          # filtered BC: BC on the episodes whose return is in the best quarter (lesson 6's %BC)
          "%BC": ("bc", {"normalize_obs": False, "top_fraction": TOP_FRACTION})}
ON = {"broad": ["IQL tau=0.5", "IQL tau=0.7", "IQL tau=0.9", "CQL", "naive DQN", "BC"],
      "narrow": ["IQL tau=0.7", "BC"],
      "misleading": [f"IQL tau={t}" for t in TAUS] + ["BC", "%BC"]}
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
# argmax_a Q(s, a); CQL with cql_alpha = 1 and BC on the same data and budget. The two IQL policies are evaluated
# on the same episodes, so their difference in a seed is the extraction's alone. Two of lesson 1's datasets ask two
# different questions of it:
# - on the **broad** data (70% random actions) both actions occur in every state, so the argmax is over actions the
#   data took often: does acting on Q's own ranking of two well-covered actions do as well as the
#   advantage-weighted imitation of the data's good actions?
# - on the **narrow** data (10% random actions, 20 episodes) the heuristic's action is taken in 95% of every
#   state's visits and the other one in 5%. Wherever Q ranks that rarely taken action first, the argmax takes it;
#   AWR only reweights the actions the data holds, in the proportions it holds them. BC is the baseline there.
#
# On the misleading data, where the most frequent action is the bad one, the strongest simple baseline is not BC
# but **%BC**, BC on the best quarter of the episodes (lesson 6's filtered BC): if the better episodes took the good
# action more often, filtering finds it without any value function.

# %%
def returns_of(d: str, name: str) -> list[float]:
    """The final evaluation return of agent `name` on dataset `d`, one per seed."""
    return [r.final_return for r in runs[(d, name)]]


def greedy_of(d: str) -> list[float]:
    """The greedy argmax_a Q(s, a) of the same IQL tau=0.7 networks on dataset `d`, on the same episodes."""
    return [r.extra_returns["greedy"] for r in runs[(d, "IQL tau=0.7")]]


def behaviour_of(d: str) -> list[float]:
    """The data's own mean episode return (the behaviour policy's) on dataset `d`, one per seed."""
    return [facts[d][s]["behaviour_return_mean"] for s in SEEDS]


ret = {"behaviour": behaviour, "BC": returns_of("broad", "BC"), "naive DQN": returns_of("broad", "naive DQN"),
       "CQL": returns_of("broad", "CQL"), "IQL (AWR)": returns_of("broad", "IQL tau=0.7"),
       "IQL (greedy Q)": greedy_of("broad")}
nar = {"behaviour": behaviour_of("narrow"), "BC": returns_of("narrow", "BC"),
       "IQL (AWR)": returns_of("narrow", "IQL tau=0.7"), "IQL (greedy Q)": greedy_of("narrow")}
mis = {"behaviour": behaviour_of("misleading"), "BC": returns_of("misleading", "BC"),
       "%BC": returns_of("misleading", "%BC"),
       **{f"IQL tau={t}": returns_of("misleading", f"IQL tau={t}") for t in TAUS}}
TABLES = {"broad": ret, "narrow": nar, "misleading": mis}
for name, table in TABLES.items():
    for k, v in table.items():
        print(f"{name:10s} {k:15s} return {cartpole.mean_pm_std(v)}")
awr_minus_greedy = {d: np.subtract(TABLES[d]["IQL (AWR)"], TABLES[d]["IQL (greedy Q)"]) for d in ("broad", "narrow")}
# where the argmax of the trained Q falls: the share of the data's states where it is the behaviour's rarely taken
# action (not the heuristic's), against that action's share of the data (cartpole.action_coverage)
coverage = {d: [r.diagnostics["coverage"] for r in runs[(d, "IQL tau=0.7")]] for d in ("broad", "narrow")}
for d, diff in awr_minus_greedy.items():
    print(f"{d}: AWR policy minus greedy argmax Q, per seed: {diff.round(1)} (same networks, same evaluation "
          f"episodes); the argmax takes the rarely taken action in "
          f"{cartpole.mean_pm_std([c['greedy_rare_fraction'] for c in coverage[d]], 2)} of the data's states, "
          f"where the data takes it in {cartpole.mean_pm_std([c['data_rare_fraction'] for c in coverage[d]], 2)}")
# what %BC's filter kept of each seed's misleading data (OfflineDataset.top_episodes, as the BC agent applies it)
kept = [cartpole.dataset(seed=s, **cartpole.MISLEADING).top_episodes(TOP_FRACTION).metadata["episode_filter"]
        for s in SEEDS]
print(f"%BC on the misleading data keeps {', '.join(str(k['episodes_kept']) for k in kept)} of "
      f"{kept[0]['episodes_total']} episodes (the best {TOP_FRACTION:.0%}): mean return "
      f"{cartpole.mean_pm_std([k['kept_return_mean'] for k in kept])} against "
      f"{cartpole.mean_pm_std([k['return_mean'] for k in kept])} for all of them")


def bar_label(label: str) -> str:
    """A bar's name on two lines ("IQL\n(AWR)", "IQL\ntau=0.7"): six bars share a panel's width."""
    return label.replace(" (", "\n(").replace("IQL tau=", "IQL\ntau=")


labels = list(dict.fromkeys(bar_label(label) for table in TABLES.values() for label in table))
colors = {label: f"C{i}" for i, label in enumerate(labels)}  # one colour per policy in all three panels
fig, ax = plotting.new_figure(ncols=3, width=4.6, height=4.0)
for k, (name, table) in enumerate(TABLES.items()):
    plotting.bars(ax[k], {bar_label(label): v for label, v in table.items()}, ylabel="episode return",
                  title=f"CartPole return, {name} data\n({STEPS} steps, {len(SEEDS)} seeds)", limits=(0.0, 500.0),
                  colors=colors)
    ax[k].tick_params(axis="x", labelsize=7)
path = plotting.save(fig, args.out / "iql_returns.png")
report.figure(path, "on the left, the IQL bars against the behaviour's, BC's and naive DQN's, and whether the AWR "
                    "policy and the greedy argmax Q of the same networks earn the same; in the middle, the same two "
                    "policies on the narrow data, where the argmax can pick the rarely taken action, against BC; on "
                    "the right, BC and %BC against IQL on the misleading data, and whether a higher expectile earns "
                    "more there")

# %% [markdown]
# ## The claims, measured

# %% tags=["harness"]
for k, v in ret.items():
    report.add(f"{k} return", v)
report.add("narrow_returns", nar)
report.add("expectile_positions", {str(t): positions[t] for t in TAUS})
report.add("iql_tau_returns", {str(t): [r.final_return for r in iql[t]] for t in TAUS})
report.add("misleading_returns", mis)
report.add("misleading_filtered_bc_kept", kept)
report.add("greedy_coverage", coverage)
report.add("design", {"steps": STEPS, "seeds": SEEDS, "target_tau": TARGET_TAU, "data": DATA, "agents": ON,
                      "top_fraction": TOP_FRACTION, "return_effect": RETURN_EFFECT, "v_effect": V_EFFECT})
report.add("steps", STEPS)
v_by_tau = np.array([[x["v_mean"] for x in positions[t]] for t in TAUS])  # (taus, seeds)
v_rises = [claims.paired_verdict(v_by_tau[i + 1], v_by_tau[i], effect=V_EFFECT) for i in range(len(TAUS) - 1)]
report.claim("v_increases_with_tau", claims.all_of(v_rises),
             f"mean V(s) over the data per tau {dict(zip(TAUS, [cartpole.mean_pm_std(v, 3) for v in v_by_tau]))}; "
             + "; ".join(f"higher at tau {TAUS[i + 1]} than at {TAUS[i]} in "
                         f"{claims.k_of_n(v_by_tau[i + 1] > v_by_tau[i])}" for i in range(len(TAUS) - 1))
             + f" (holds if higher in every seed at each step; fails if a step's per-seed rises have mean + std under "
               f"{V_EFFECT:g})")
# a deterministic computation on fixed numbers, exact either way: a true/false verdict
report.claim("toy_expectile_moves_to_max", claims.Verdict.of(
             toy[0.5] < toy[0.7] < toy[0.9] <= float(g0.max()) + 1e-3 and abs(toy[0.5] - float(g0.mean())) < 0.05),
             f"expectiles {toy} vs mean {float(g0.mean()):.2f}, max {float(g0.max()):.2f}")


def difference_text(table: dict, a: str, b: str) -> str:
    """The per-seed comparison behind a paired claim: both sides' mean ± std, how many seeds are higher and lower,
    and the mean ± std of the per-seed differences."""
    diff = np.subtract(table[a], table[b])
    return (f"{a} {cartpole.mean_pm_std(table[a])} vs {b} {cartpole.mean_pm_std(table[b])}; higher in "
            f"{claims.k_of_n(diff > 0)}, lower in {int((diff < 0).sum())}, per-seed differences {diff.round(1)}, "
            f"mean {diff.mean():.1f} ± {diff.std():.1f}")


def beats_claim(name: str, table: dict, a: str, b: str, where: str) -> None:
    """`a` beats `b` on `where` data, paired by seed (`claims.paired_verdict` with RETURN_EFFECT): holds if higher in
    every seed, fails if the per-seed differences' mean + std is under RETURN_EFFECT, else not resolved."""
    report.claim(name, claims.paired_verdict(table[a], table[b], effect=RETURN_EFFECT),
                 f"{where} data, {len(SEEDS)} seeds: {difference_text(table, a, b)} (holds if higher in every seed; "
                 f"fails if the differences' mean + std is under {RETURN_EFFECT:g} return points)")


beats_claim("iql_beats_bc", ret, "IQL (AWR)", "BC", "broad")
beats_claim("iql_beats_naive", ret, "IQL (AWR)", "naive DQN", "broad")
beats_claim("cql_beats_bc", ret, "CQL", "BC", "broad")
report.claim("broad_awr_ties_greedy",
             claims.paired_tie_verdict(ret["IQL (AWR)"], ret["IQL (greedy Q)"], effect=RETURN_EFFECT),
             f"broad data, {len(SEEDS)} seeds, the same networks on the same episodes: "
             f"{difference_text(ret, 'IQL (AWR)', 'IQL (greedy Q)')} (a tie holds if the differences' mean ± std "
             f"lies within ±{RETURN_EFFECT:g}; fails if it lies wholly beyond one side)")
beats_claim("narrow_awr_beats_greedy", nar, "IQL (AWR)", "IQL (greedy Q)", "narrow")
beats_claim("narrow_iql_beats_bc", nar, "IQL (AWR)", "BC", "narrow")
beats_claim("misleading_iql_beats_bc", mis, "IQL tau=0.7", "BC", "misleading")
beats_claim("misleading_iql_beats_filtered_bc", mis, "IQL tau=0.7", "%BC", "misleading")
best = max((f"IQL tau={t}" for t in TAUS[1:]), key=lambda k: np.mean(mis[k]))  # the better of tau 0.7 and 0.9
beats_claim("misleading_higher_expectile_beats_mean", mis, best, "IQL tau=0.5", "misleading")
report.add("iql_vs_cql", f"IQL {cartpole.mean_pm_std(ret['IQL (AWR)'])} vs CQL {cartpole.mean_pm_std(ret['CQL'])}")
report.add("awr_minus_greedy_per_seed", awr_minus_greedy["broad"].tolist())
report.add("awr_ahead_of_greedy_in_seeds", f"{int((awr_minus_greedy['broad'] > 0).sum())} of {len(SEEDS)}")
report.add("narrow_awr_minus_greedy_per_seed", awr_minus_greedy["narrow"].tolist())
report.save()

# %% [markdown]
# ## Take-away
# IQL's only "max" is the expectile, and it is taken over actions that exist in the data; Q's target never asks
# about an action the data lacks. The price: V can only be as good as the best *logged* behaviour from each state,
# stitched together across states. And V and Q are not yet a policy: how the policy is read off them matters, and
# the record shows where.
#
# What the recorded full run says (`bench/results/lesson3_full_summary.json`, 2026-12-25, 5 seeds, every target at
# Polyak 0.1 so that Q converges; "A beats B" holds when A is higher in every seed, fails when A cannot be 25
# return points ahead even at the edge of the per-seed differences' spread, and is otherwise not resolved):
# - **The expectile moves V as the theory says**: V sits 0.0, 0.5 and 0.9 of the way from the mean to the max of
#   the target Q at tau 0.5, 0.7 and 0.9 (`v_increases_with_tau` holds: higher at each larger tau in 5 of 5
#   seeds), and at tau 0.9 it brings the over-estimation back: mean V 467-711, against the 100 that CartPole can pay.
# - **Broad data** (70% random actions): IQL returns 500 in four seeds and 497 in the fifth, BC 451-500.
#   `iql_beats_bc` is not resolved: IQL is higher in 4 seeds and tied with BC at 500 in the fifth (by 25.8 ± 16.2),
#   and 5 seeds resolve only a gap above 16. IQL beats naive DQN (85 ± 150) in every seed; CQL against BC (123-500
#   against 451-500) is not resolved (the test could see only a gap above 168).
# - **AWR against the greedy argmax of the same networks, on the same episodes.** On the broad data they tie:
#   499.3 against 499.6, per-seed differences between -3.1 and 1.6 (`broad_awr_ties_greedy` holds within ±25);
#   there the argmax takes the heuristic's action in 86-91% of the data's states. On the **narrow** data (10% random
#   actions: the heuristic's action in 95% of every state's visits) the argmax meets the rarely taken action: Q
#   values it 0.5-0.8 above the heuristic's on average (both above the possible 100), the greedy policy takes it in
#   55-75% of the data's states, and it falls within about 9 steps (9.3 ± 0.7). The AWR policy returns 35-404,
#   ahead of the greedy argmax in every seed, by 25-393 (`narrow_awr_beats_greedy` holds). The extraction matters
#   where one action is rare, not where both are common.
# - On the narrow data **BC is far better than either**: 500 in every seed, against IQL's 174 ± 156
#   (`narrow_iql_beats_bc` fails: lower in 5 of 5 seeds, by 96-465). When the data is a good controller with a
#   little noise, copying it is the method to use. The record does not isolate why AWR falls short of BC; its
#   weights $e^{\beta A}$ come from the same Q, which values the rare action above the heuristic's on average.
# - **Misleading data** (the bad action 60% of the time): BC copies it (9.0). **%BC**, BC on the best quarter of
#   the episodes (51-59 of 200, mean return 23-26 against the data's 16), returns 25.0 ± 6.6 (17-37): the filter
#   finds the episodes that lasted longer, but cloning them earns little more. IQL returns 86-352 at every tau,
#   above BC and %BC in every seed (`misleading_iql_beats_filtered_bc` holds, by 62-308). The expectile makes no
#   difference that 5 seeds can see (tau 0.9 above tau 0.5 in 3 of 5 seeds, by 7 ± 81: not resolved, the test could
#   see only a gap above 81). There, one step of improvement over the behaviour is enough. Data where it is not, a
#   path whose good parts were logged in different episodes, is lesson 3b's.
