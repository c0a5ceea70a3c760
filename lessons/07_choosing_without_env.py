# %% [markdown]
# # Lesson 7 — Choosing without the environment: off-policy evaluation, scored against the truth
#
# Every verdict so far came from rolling policies out in the simulator: lesson 6 picked its methods, and its
# budgets, by their online returns. A learner's own log comes with no simulator. Offline RL exists for the
# case where no policy may be tried before it is chosen ("improve the policy offline, evaluate it carefully,
# and only then let it near real users"), so the choice itself (which method, which budget, which
# hyper-parameter) has to be made from the log. This lesson measures how well that works.
#
# **The candidates** are lesson 6's CartPole policies: BC, %BC, naive DQN, CQL and IQL on its three datasets
# (default, weak, few_expert), 3 seeds each, at every budget of their curves (250 to 4000 steps): 5 methods x
# 5 budgets = 25 candidates per log, 225 in all. Lesson 6 keeps their networks (`OUT/runs/`); this lesson reads
# them, and trains the same runs when they are not there. The Decision Transformer is not among them: it acts on
# the episode so far, not on the observation, and is scored along the log's own histories in a section of its own
# (the last one before the take-away), so that these 225 candidates' numbers are what they were without it.
#
# **The truth**: each candidate's return in lesson 6's online evaluation (20 episodes). The estimators never see
# it; it is read only to score them. It has noise of its own (20 episodes of returns between 9 and 500).
#
# **The estimators**, each computed from the log a candidate trained on (`offline_rl.ope`):
# - **FQE**, fitted Q evaluation (exercise 4): regress $Q^\pi$ on the log with the target
#   $y = r + \gamma (1 - d) \sum_{a'} \pi(a' \mid s') Q'(s', a')$, the next action from the evaluated policy,
#   its own target network, no max; the estimate is the mean of $V^\pi(s_0)$ over the log's initial states.
#   All 25 candidates of a log are fitted at once, as one stacked network (`fit_fqe_stacked`). An estimate
#   outside every value the rewards allow is not a number to rank by: such a candidate is never picked.
# - **Per-decision weighted importance sampling** (WIS) with the behaviour $\mu$ fitted by BC on the log (the
#   few-expert log mixes two behaviours, and a learner's log names none): re-weight the log's rewards by
#   $\rho_t = \prod_{k \le t} \pi(a_k \mid s_k) / \mu(a_k \mid s_k)$. With the candidates' own argmax policies,
#   and with a softened target, $\pi(a \mid s) = \mathrm{softmax}(\text{score}(s, \cdot))_a$, which keeps every
#   weight above zero but evaluates a different, noisier policy than the one deployed.
# - **The proxies a learner tries first**, as controls: the agent's own Q at the initial states (value-based
#   candidates), its TD error on held-out episodes (a second log of the same behaviour; lower is better), and
#   how often its action agrees with the log's.
# - **Two pickers without an estimator**: "IQL at its largest budget" (lesson 6's value-based choice with the
#   package's defaults, the most budget) and a random pick (its expected regret).
#
# **What is scored**, per estimator and log (then mean ± std over the 3 seeds of a dataset): the rank
# correlation (Spearman) of its scores with the true returns; **regret@1**, the best true return among the
# log's candidates minus the true return of the estimator's pick (in return, and in % of the best); and whether
# the pick's true return beats BC's and %BC's at their largest budgets, the baselines of every claim.
# The goal the course aims the estimators at: on every dataset, a pick within 10% of the best return and a
# rank correlation of at least 0.6.

# %%
import dataclasses
from pathlib import Path

import numpy as np

from offline_rl.course import (
    LessonReport,
    claims,
    lesson_args,
    lesson_options,
    lesson_out_dir,
    record_path,
    show_source,
)
from offline_rl.course import choosing as ch
from offline_rl.course import which_method as wm
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
RUNS_FROM = "auto"  # lesson 6's runs: "auto" (results/lesson_06/runs when it is there, else OUT/runs), a folder
PEN_FROM = "auto"  # the pen record: "auto" (bench/results/select_pen.json, not read under --quick), a file, "none"
EX2_FROM = "auto"  # exercise 2's selection record: "auto" (bench/results/select_ex2.json, not under --quick), a file,
# or "none"
ARGS = ""  # any other option, as on the command line (all of them: offline-rl lesson 7 --help)
args = lesson_args(7, quick=QUICK, options=lesson_options.choosing_options(RUNS_FROM, PEN_FROM, EX2_FROM),
                   first_cell=ARGS)
report = LessonReport(args)
opts = args.options
BUDGET = wm.QUICK if args.quick else wm.FULL
SEEDS = [args.seed + i for i in range(1 if args.quick else 3)]
FQE = ch.FQE_QUICK if args.quick else ch.FQE_FULL
print(f"{'quick' if args.quick else 'full'} run: {BUDGET}; seeds {SEEDS}; FQE {FQE}")

# %% [markdown]
# ## The candidates: lesson 6's runs, read back
# The same jobs as lesson 6 (`wm.run_job`), so its finished runs are read back from its folder; a run it
# has not kept (or kept without its networks) is trained here, into the same folder.

# %%
lesson6_runs = lesson_out_dir(6, args.quick) / "runs"
cache_dir = (lesson6_runs if lesson6_runs.is_dir() else args.out / "runs") if opts.runs_from == "auto" \
    else Path(opts.runs_from)
jobs = ch.candidate_jobs(BUDGET, SEEDS, cache_dir, args.quick, args.device)
runs = run_parallel(wm.run_job, jobs, workers=opts.workers or (1 if args.quick else None), desc="candidate runs")
n_reused = sum(bool(r.get("reused")) for r in runs)
print(f"{n_reused} of {len(runs)} runs read back from {cache_dir}, {len(runs) - n_reused} trained here")
candidates = ch.candidates_of(runs, cache_dir)
print(f"{len(candidates)} candidates: {len(ch.CANDIDATE_METHODS)} methods x {len(BUDGET.steps)} budgets x "
      f"{len(wm.DATASETS)} datasets x {len(SEEDS)} seeds")

# %% [markdown]
# ## The code that scores one log
# For one log (dataset, seed): load its candidates, fit FQE for all of them at once, fit the behaviour by BC for
# importance sampling, and compute each proxy. Nothing here reads a true return.

# %%
show_source(ch.score_log, ch.log_metrics)

# %%
log_jobs = [dict(dataset=d, seed=s,
                 candidates=[dataclasses.asdict(c) for c in candidates if c.dataset == d and c.seed == s],
                 fqe=FQE, behaviour_steps=ch.BEHAVIOUR_STEPS["quick" if args.quick else "full"], quick=args.quick,
                 device=args.device, batch_size=BUDGET.batch_size)
            for d in wm.DATASETS for s in SEEDS]
logs = run_parallel(ch.score_log, log_jobs, workers=opts.workers or (1 if args.quick else None), desc="logs scored")
for x in logs:
    print(f"{x['dataset']:10s} seed {x['seed']}: {len(x['rows'])} candidates scored in {x['seconds']['total']:.0f} s "
          f"(FQE {x['seconds']['fqe']:.0f} s); the fitted behaviour agrees with the log's actions on "
          f"{x['behaviour_agreement']:.0%} of steps; {sum(r['fqe_possible'] for r in x['rows'])} FQE estimates "
          f"within the value bounds [{x['value_bounds']['lower']:.0f}, {x['value_bounds']['upper']:.0f}]")

# %% [markdown]
# ## How each estimator did
# One row per dataset and picker. The oracle's row gives the best true return (its regret is 0 by definition);
# the random pick's, what choosing blindly costs on average.

# %%
summary = ch.summarize(logs)
headers, rows = ch.summary_rows(summary)
report.table(headers, rows)
report.figure(ch.plot_estimates(logs, args.out / "fqe_vs_truth.png"),
              "whether the candidates FQE ranks high are the ones with high true returns, dataset by dataset; a "
              "hollow dot at the right edge is an estimate outside the value bounds")
report.figure(ch.plot_spearman(summary, args.out / "rank_correlation.png"),
              "which offline signal ranks the candidates in the order of their true returns (above the dashed "
              "goal), and which ranks them in no order or backwards")
for d, s in summary.items():
    gains = s["budget_gain_per_seed"]
    print(f"{d:10s} FQE picking each run's budget, against its largest budget: {np.mean(gains):+.0f} return "
          f"(per seed {np.round(gains, 0).tolist()}); WIS with an argmax target keeps a weight on "
          f"{np.mean(s['wis_greedy_alive_share']):.1%} of the episodes")

# %% [markdown]
# ## The claims, measured
# Each claim names its statistic; the seeds of a dataset are its unit (mean ± std over them), so a claim holds
# only when the whole band is on its side, fails when the whole band is on the other, and is otherwise not
# resolved, with the smallest gap the spread could have resolved.

# %% tags=["harness"]
report.add("budget", {"steps": list(BUDGET.steps), "eval_episodes": BUDGET.eval_episodes,
                      "batch_size": BUDGET.batch_size or "each method's default"})
report.add("fqe", FQE)
report.add("seeds", SEEDS)
report.add("runs_read_back", n_reused)
report.add("summary", summary)
report.add("logs", logs)
value_rho = {e: [r for s in summary.values() for r in s["value_based_spearman"][e]] for e in ("fqe", "own_q")}
report.claim("fqe_ranks_better_than_own_q",
             claims.gap_verdict(*claims.mean_std(value_rho["fqe"]), *claims.mean_std(value_rho["own_q"]), effect=0.2),
             f"over the value-based candidates of every log (naive DQN, CQL, IQL at every budget; "
             f"{len(value_rho['fqe'])} logs), Spearman with the true return: FQE "
             f"{claims.mean_pm_std(value_rho['fqe'], 2)} against the agents' own Q "
             f"{claims.mean_pm_std(value_rho['own_q'], 2)}; holds if FQE is higher beyond the spread over logs, "
             "fails if it cannot be 0.2 higher even at the edge of the spreads")
for d, s in summary.items():
    fq = s["pickers"]["fqe"]
    regret_pct = [m["regret_pct"] for m in fq["per_seed"]]
    rho = [m["spearman"] for m in fq["per_seed"]]
    report.claim(f"fqe_meets_the_goal_on_{d}",
                 claims.all_of([claims.bound_verdict(regret_pct, 10.0, below=True),
                                claims.bound_verdict(rho, 0.6, below=False)]),
                 f"{d}: FQE's pick is {claims.mean_pm_std(regret_pct)}% below the best true return (goal: under "
                 f"10%) and its Spearman with the truth is {claims.mean_pm_std(rho, 2)} (goal: at least 0.6), "
                 "mean ± std over seeds; holds if both bands are on the goal's side")
    picks = [m["pick_return"] for m in fq["per_seed"]]
    bc = [ch.reference_return(x["rows"], "bc") for x in logs if x["dataset"] == d]
    report.claim(f"fqe_pick_beats_bc_on_{d}", claims.gap_verdict(*claims.mean_std(picks), *claims.mean_std(bc),
                                                                 effect=25.0),
                 f"{d}: the true return of FQE's pick {claims.mean_pm_std(picks)} against BC at its largest budget "
                 f"{claims.mean_pm_std(bc)}; holds beyond the seed spreads, fails if the pick cannot be 25 points "
                 "ahead even at their edges")
    report.claim(f"fqe_budget_beats_largest_on_{d}",
                 claims.gap_verdict(*claims.mean_std(s["budget_gain_per_seed"]), 0.0, 0.0, effect=25.0),
                 f"{d}: for each run, the budget FQE picks among its {len(BUDGET.steps)} against its largest "
                 f"budget: true return {claims.mean_pm_std(s['budget_gain_per_seed'])} higher (mean over the "
                 "5 methods, then over seeds); holds if above 0 beyond the spread, fails if it cannot be 25 points")
alive = [a for s in summary.values() for a in s["wis_greedy_alive_share"]]
report.claim("wis_argmax_target_keeps_almost_no_episode", claims.bound_verdict(alive, 0.05, below=True),
             f"the share of the log's episodes whose WIS weight stays above 0 under a candidate's argmax policy: "
             f"{claims.mean_pm_std([100 * a for a in alive])}% (mean over candidates, then ± std over the "
             f"{len(alive)} logs); holds if under 5%: WIS then averages the rewards of almost no episode")

# %% [markdown]
# ## The pen, from the benchmark's record
# Without `--quick`, the lesson reads the pen candidates (BC, %BC and IQL at several budgets and settings on
# `switch-v0` and `mixed-v0`) scored the same way from `bench/results/select_pen.json`, written by
# `bench/bench_select_pen.py`: training and evaluating them costs far more than this lesson's budget.

# %%
pen_path = record_path(opts.pen_from, ch.PEN_RECORD, args.quick)
pen = ch.read_pen_record(pen_path) if pen_path else None
report.add("pen_record", pen)
if pen is None:
    print("no pen record read (--quick, or --pen-from none)")
else:
    for line in ch.pen_lines(pen):
        print(line)
    for name, verdict, detail in ch.pen_claims(pen):
        report.claim(name, verdict, detail)

# %% [markdown]
# ## Exercise 2's alpha, chosen from the log, from the benchmark's record
# Exercise 2 picks its "best alpha" by the online returns, which a learner with a log and no simulator does not
# have. Without `--quick`, the lesson reads its sweep scored the way this lesson scores lesson 6's candidates
# (`bench/results/select_ex2.json`, written by `bench/bench_select_ex2.py`): the 7 alphas of each of its 5 seeds
# (one weak log each, CQL at 3000 steps, the solution's runs) are the candidates, their truth the exercise's own
# online return (20 episodes), and BC and %BC on the same log and budget the baselines. The behaviour is known
# exactly here (the log's collector: the weak heuristic with 10% random actions), so importance sampling uses the
# true $\mu$, and the weighted doubly robust estimate adds FQE's Q as its control variate. Beside the estimators:
# exercise 2's own offline rule (the smallest alpha whose peak training `q_max` stays within $1/(1-\gamma) = 100$),
# the package's default alpha, and a random alpha.

# %%
ex2_path = record_path(opts.ex2_from, ch.EX2_RECORD, args.quick)
ex2_record = ch.read_ex2_record(ex2_path) if ex2_path else None
report.add("ex2_record", None if ex2_record is None else
           {k: ex2_record.get(k) for k in ("command", "design", "summary", "claims", "truth_against_ex2_sweep",
                                           "seconds", "cpu", "load_average_start", "load_average_end")})
if ex2_record is None:
    print("no record of exercise 2's selection read (--quick, or --ex2-from none)")
else:
    ex2_summary = ex2_record["summary"]
    print(f"exercise 2's alphas, {len(ex2_summary['seeds'])} seeds, from {ex2_record['command']}; BC "
          f"{claims.mean_pm_std(ex2_summary['baselines']['bc'])}, %BC "
          f"{claims.mean_pm_std(ex2_summary['baselines']['filtered_bc'])} on the same logs")
    report.table(*ch.ex2_rows(ex2_summary), title="exercise 2: choosing cql_alpha per seed, scored against its truth")
    for name, verdict, detail in ch.ex2_claims(ex2_summary):
        report.claim(name, verdict, detail + "; read from exercise 2's selection record")

# %% [markdown]
# ## The Decision Transformer, asked along the log's own histories
# The DT's action depends on its history $h_t$: the returns-to-go $R_t = R - \sum_{k<t} r_k$ counted down from the
# target $R$ it is evaluated with (the best return in its log, as in lesson 6), and its last 10 steps. It has no
# $\pi(a \mid s)$, but along a logged episode its history is defined by the log itself: had it taken the logged
# actions, it would have seen exactly the logged states and rewards. So the estimators ask it along the log
# (`offline_rl.ope.policy.DTLogPolicy`: its greedy action given the logged context window ending at every row,
# all windows built as tensors, the training windows with these returns-to-go):
# - **per-decision WIS** needs $\pi(a_t \mid h_t)$ only along the logged trajectories, where $h_t$ is the log's:
#   its weights $\rho_t = \prod_{k \le t} \pi(a_k \mid h_k) / \mu(a_k \mid s_k)$ are exact for the DT;
# - **FQE** regresses a Markov $Q^\pi(s, a)$, with the target's next action $\pi(\cdot \mid h')$ taken given the
#   log's history up to $s'$. The DT's own episodes make other histories (other returns-to-go, other last steps),
#   so this is an approximation. How far off it is can be measured: on CartPole every step pays 1, so a policy's
#   true discounted value, what FQE estimates, is $(1 - \gamma^R) / (1 - \gamma)$ averaged over its online
#   episodes' returns $R$, for the DT and for the 25 candidates of the observation alike.
#
# The DT's policies are its run's 4 budgets (125 to 1000 steps) on each of the 9 logs: 36 policies. The claims,
# stated before the numbers (the 9 logs are the unit, mean ± std over them):
# - `dt_fqe_ranks_its_budgets`: FQE ranks the DT's budgets of a log with a Spearman of at least 0.6 (the goal);
# - `dt_fqe_further_off_than_on_the_others`: FQE's absolute error against the discounted truth is larger on the
#   DT's policies than on the log's 25 policies of the observation (by 5, in a value between 1 and 100, or it fails);
# - `dt_joining_raises_fqe_regret`: with the DT's policies among each log's candidates, FQE's regret@1 (in % of the
#   best true return, now over 29 candidates) is higher than without them (by 5 points, or it fails);
# - `dt_wis_argmax_keeps_almost_no_episode`: as for the others, WIS with the DT's greedy rule keeps a weight on
#   under 5% of the episodes.

# %%
show_source(ch.score_dt_log)
dt_jobs = ch.candidate_jobs(BUDGET, SEEDS, cache_dir, args.quick, args.device, methods=(ch.DT_METHOD,))
dt_runs = run_parallel(wm.run_job, dt_jobs, workers=opts.workers or (1 if args.quick else None), desc="DT runs")
dt_reused = sum(bool(r.get("reused")) for r in dt_runs)
dt_candidates = ch.candidates_of(dt_runs, cache_dir)
print(f"{dt_reused} of {len(dt_runs)} DT runs read back from {cache_dir}, {len(dt_runs) - dt_reused} trained here: "
      f"{len(dt_candidates)} DT policies")
dt_log_jobs = [dict(dataset=d, seed=s,
                    candidates=[dataclasses.asdict(c) for c in dt_candidates if c.dataset == d and c.seed == s],
                    fqe=FQE, behaviour_steps=ch.BEHAVIOUR_STEPS["quick" if args.quick else "full"],
                    quick=args.quick, device=args.device)
               for d in wm.DATASETS for s in SEEDS]
dt_logs = run_parallel(ch.score_dt_log, dt_log_jobs, workers=opts.workers or (1 if args.quick else None),
                       desc="DT policies scored")
dt = ch.dt_summarize(dt_logs, logs, ch.discounted_truths([*runs, *dt_runs]))
report.table(*ch.dt_rows_table(dt), title="the DT's policies, per log: FQE and WIS along the log's histories, and "
             "FQE's pick without and with them among the candidates")
print(f"FQE's estimates of the DT within the value bounds: {sum(m['fqe_possible_dt'] for m in dt['per_log'])} of "
      f"{sum(m['n_dt'] for m in dt['per_log'])}; logs where a DT policy is the best candidate: "
      f"{sum(m['dt_is_best'] for m in dt['per_log'])} of {len(dt['per_log'])}")

# %% tags=["harness"]
report.add("dt_runs_read_back", dt_reused)
report.add("dt_summary", dt)
report.add("dt_logs", dt_logs)
for name, verdict, detail in ch.dt_claims(dt):
    report.claim(name, verdict, detail)
report.save()

# %% [markdown]
# ## What to take away
# What the recorded full run says (`bench/results/lesson7_full_summary.json`, 2026-12-25, 3 seeds x 3 CartPole
# datasets, 25 candidates per log; the pen from `bench/results/select_pen.json`, one seed, 12 candidates per
# dataset; exercise 2's alphas from `bench/results/select_ex2.json`, 5 seeds, 7 alphas per log). It ran in 7 min
# 10 s on 2 otherwise idle cores after lesson 6, reading back lesson 6's 45 runs and its 9 DT runs from a full run of
# lesson 6 (FQE 39-55 s per log for its 25 candidates, 16-23 s per log for the DT's section); its lesson-6 numbers
# are the lesson 6 record's, to the last digit, and every number before the DT's section is the one recorded before
# that section was added.
# - **The agent's own Q ranks backwards.** Over the value-based candidates, its Spearman with the true return is
#   -0.17 ± 0.23 over the 9 logs, and FQE's 0.75 ± 0.14 (`fqe_ranks_better_than_own_q` holds). Lessons 1-2's
#   warning in numbers: the policies that claim the most are the ones whose Q ran away.
# - **FQE is the only signal positively correlated with the truth on every CartPole dataset** (0.42 ± 0.14 on the
#   default mix, 0.69 ± 0.07 on the weak one, 0.65 ± 0.14 on few_expert), and still **its pick misses the goal**:
#   39 ± 15%, 31 ± 18% and 8 ± 4% below the best candidate. The goal (within 10% and a rank correlation of at
#   least 0.6) fails on the default and weak mixes and is not resolved on few_expert. Its pick beats BC where BC
#   is weak (weak mix, few_expert) and not on the default mix (307 against BC's 470); it beats %BC in 1 of 3
#   seeds or fewer on every dataset.
# - **Choosing each run's budget by FQE** beat taking the largest budget on few_expert (+46 ± 21 return),
#   not on the weak mix (-5 ± 26: fails) and not resolved on the default mix (-7 ± 63).
# - **The picker with no estimator did as well.** "IQL at its largest budget", the lessons' settings, was 0%,
#   35 ± 21% and 4 ± 2% below the best: a lower mean regret than FQE's pick on two datasets, about the same on
#   the weak mix. A random pick costs 34%, 56% and 28% on average.
# - **The other signals**: the held-out TD error picks nearly the worst candidate everywhere (97-98% below the
#   best: in every seed of every dataset it picks IQL at 250 steps, a policy that has barely trained, and whose Q
#   fits its own target best); agreement with the log's actions ranks
#   well only where the log's mode is good (0.48 on the default mix, 0.01 on the weak one); importance sampling
#   with the candidates' argmax policies keeps a weight on no episode at all (`wis_argmax_target_keeps_almost_no_
#   episode` holds: 0.0%), so what it sums are the first steps before each episode leaves the argmax; softened
#   (T = 1), WIS ranks about as well as FQE (0.62-0.68) but evaluates a noisier policy than the one deployed.
# - **The pen**: FQE with layer norm (the setting under which its fits stay within the value bounds there) ranks
#   the 12 candidates at -0.15 on `switch-v0` and 0.45 on `mixed-v0`, and its picks are 16.2 and 56.7 normalized
#   points below the best: the goal fails on both. No rule of the record was good on both: the log-likelihood
#   picked the best on `switch-v0` (and 59.4 below it on `mixed-v0`), the own Q the best on `mixed-v0` (30.6 below
#   on `switch-v0`); IQL's defaults at 20k were 7.8 and 31.9 below; a random pick 19.8 and 45.9.
# - **Exercise 2's alpha** (7 alphas x 5 seeds, the solution's runs: their online returns equal
#   `bench/results/ex2_sweep.json`'s in every run): FQE ranks each seed's alphas at 0.62 ± 0.27 and picks alpha 0 or
#   0.3, 24 ± 22% below the seed's best alpha. The pick beats BC and %BC in every seed (258 ± 93 against 42.6 ± 3.9
#   and 51.8 ± 6.2: `ex2_fqe_pick_beats_bc` and `ex2_fqe_pick_beats_filtered_bc` hold), but on this weak log
#   every rule's pick except the agreement's beats BC in every seed. Its regret, 88 ± 101, is below a random
#   alpha's 180 ± 58 in 4 seeds of 5 (`ex2_fqe_regret_below_random` is not resolved: only a gap above 71 could
#   show), and the goal is not resolved.
#   Why it misses: FQE's estimates of alpha 3 (the best alpha in 3 seeds) and alpha 1 are above 100, more than
#   CartPole's rewards allow, in every seed (107-213), so it never picks them. Here the agents' own Q ranks
#   better, 0.76 ± 0.10 (`ex2_fqe_ranks_better_than_own_q` fails), only because alpha orders Q: it picks alpha 0,
#   the least conservative, in every seed (45% below). The best rule was exercise 2's own, read from the training
#   log: the smallest alpha whose peak `q_max` stays within 100 picks alpha 3 in every seed, 9 ± 11% below the
#   best; the default alpha (1) was 35 ± 8% below, the doubly robust estimate 35 ± 8%, WIS with an argmax target
#   82 ± 4%, a random alpha 51 ± 6%.
# - **The Decision Transformer, asked along the log's histories** (its 4 budgets on each of the 9 logs, 36
#   policies; 33 of its 36 FQE estimates within the value bounds). WIS with its greedy rule keeps a weight on no
#   episode (`dt_wis_argmax_keeps_almost_no_episode` holds: 0.0%), as with every other argmax policy. FQE ranks its
#   4 budgets at 0.24 ± 0.62 per log (`dt_fqe_ranks_its_budgets` not resolved), where the DT's true returns at its
#   budgets are close together (on the default mix 214, 182, 181 and 185 in seed 0). FQE's approximation for it
#   (the next action from the log's history, not the DT's own) is not resolved as costing more:
#   its absolute error against the discounted truth is 12.9 ± 7.8 on the DT's policies against 11.9 ± 3.5 on the
#   log's 25 others (`dt_fqe_further_off_than_on_the_others` not resolved: only a gap above 7 could show). The
#   error is of another kind, though: on the 25 others FQE is below the truth in every log (by 9.5 ± 2.9 on
#   average), on the DT's it is above in 5 of 9 logs (every weak log and two default ones, by up to 24.5) and
#   below on few_expert.
#   Among each log's candidates the DT adds no best policy (0 of 9 logs), but its overestimates make FQE pick it
#   in 2 logs (DT at 250 steps on the default mix's seed 2, at 500 on the weak mix's seed 2), each time a worse pick
#   than without it (63% and 73% below the best, against 40% and 41%): regret@1 31.9 ± 25.9% with the DT against
#   25.9 ± 18.9% without (`dt_joining_raises_fqe_regret` not resolved: only a gap above 11.5 could show).
#
# So, read from these records: **on CartPole FQE does better than what a learner would try first (the agent's
# own Q and the held-out TD error did worse than a random pick), but no offline criterion finds the best
# policy**: with 3 seeds on CartPole and one on the pen, none met the goal on every dataset (FQE's means meet it
# on few_expert only, 7.9% and 0.65, within its seeds' spread), and the most reliable choice was the lessons'
# settings at the largest budget, the rule lesson 6 gives. For one method's hyper-parameter (exercise 2's alpha),
# the best offline choice was no estimator either, but the warning sign of lessons 1-2 read as a rule: the least
# conservatism whose Q stays within what the rewards allow. One suspect, tested: FQE estimates the discounted
# value (gamma 0.99), under which a policy that lasts 300 steps and one that lasts 500 are worth 95.1 and 99.3,
# 4.2 apart, so an error of a few points in a fit reorders them. Refitting at gamma 0.998 (worth 225.8 and 316.2;
# target rate 0.2 and 10000 steps, the same target time constant) made it worse, not better: only 1-10 of a log's
# 25 estimates stayed within the value bounds, and the picks were 84%, 64% and 54% below the best
# (`bench/results/fqe_gamma.json`, `python bench/bench_fqe_gamma.py --runs results/lesson_06/runs`). Check any
# pick online where you can; `offline-rl select` ranks a learner's own runs the same way, with an interval, and
# says so.

# %% [markdown]
# ## Closing: where offline RL earns its keep, and what this course measured of it
# The settings that motivate offline RL share three things: a fixed log, a behaviour whose quality varies, and
# nobody who lets you try a policy before it is chosen. Each lesson measured one of those ingredients; what a
# real log of each kind would need is read from those records, not from new experiments.
#
# - **Treatment records** (the newsletter's hospital that "cannot explore"): decisions by many clinicians, good
#   and bad ones mixed within the same patient's course, and no trial of a new policy allowed. Mixed quality
#   within episodes is the case where imitation cannot help and a value-based method can: lesson 3b's chain,
#   where no logged episode crosses the chain, is crossed by CQL and naive DQN in every seed, and by IQL only at
#   the expectile its exact backup asks for (`exact_backup_enters_only_at_the_highest_tau`). The part no lesson
#   solves is the last one: choosing without trying. This lesson's FQE picked 8-39% below the best candidate,
#   so a deployment there needs a careful online check (a small supervised trial, or the policy run in shadow
#   beside the clinicians) after the offline choice, never instead of it.
# - **Driving logs and teleoperation** (D4RL's `pen/human` data, the source of lesson 5's task, are 25
#   demonstrations by a person in a sensor glove; lesson 5's stand-ins come from an expert policy instead):
#   mostly competent behaviour. There the baseline to beat is imitation:
#   on lesson 5's expert set IQL scored 102.9 ± 12.7 against BC's 96.8 ± 6.1, and whether any method beats BC by
#   10 points is not resolved (its 3 seeds could detect only a gap above 18.8). CORL's published pen table
#   (`../shared/references.md`) has BC within 8 points of IQL on pen-human. Where a
#   few good episodes sit among poor ones (lesson 6's few_expert), %BC is the method to beat: no value-based method
#   was resolved above it there.
# - **Dialogue and recommendation logs**: long episodes, sparse or delayed rewards, huge action spaces that the
#   log covers thinly. Thin coverage is where the `max` meets actions the data never took (lesson 1) and where
#   CQL's penalty or IQL's in-sample backup is needed (lessons 2-3); the agent's own Q is then the number least to
#   be trusted (it ranked lesson 6's candidates backwards: `fqe_ranks_better_than_own_q`).
#
# **Pre-train, then adapt.** Where some interaction is allowed later, an offline policy is a starting point for
# online fine-tuning rather than the end product. This course does not measure fine-tuning: it has no lesson that
# lets the agent collect more data after its offline phase (lesson 0b's DAgger, which queries an expert online, is
# the imitation side of the idea). The published record it can point to is CORL's offline-to-online table in
# `../shared/references.md` (pen-cloned: IQL 84.2 offline, 102.0 after online fine-tuning; CQL near zero before and
# after). Taking that step is where this course ends and an online RL course begins.
