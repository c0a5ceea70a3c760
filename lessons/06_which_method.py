# %% [markdown]
# # Lesson 6 — Which method when: BC, %BC, naive DQN, CQL, IQL and DT on the same data
#
# Lessons 0-5 met one method at a time, each on the data that shows it best. The newsletter issue ends with a
# verdict: "the Decision Transformer often beats value-based methods". This lesson puts every method on
# the *same* datasets, with the same budgets, the same seeds, the same action rule and the same evaluation
# episodes, and checks that statement, and each method against the two imitation baselines, in whatever
# direction the numbers fall.
#
# The methods, each with its package defaults (what `offline-rl train ALGO` uses):
# - **BC** copies the data's actions (lesson 0b); a baseline, so it gets its stronger setting, raw
#   observations (`--set normalize_obs=false`; `wm.METHOD_SETTINGS` says why);
# - **%BC**, filtered BC, the Decision Transformer paper's own control: BC on the episodes whose return is in
#   the best quarter (`offline-rl train bc --set top_fraction=0.25 --set normalize_obs=false`; the same fraction
#   as lesson 5's pen record). Where the data's quality varies between episodes, it is the baseline to beat;
# - **naive DQN** is Q-learning on the log (lesson 1), **CQL** adds the conservative penalty (lesson 2),
#   **IQL** never queries unseen actions and extracts an advantage-weighted policy (lesson 3): the
#   value-based methods, each with lessons 1-3's target rate (Polyak 0.1, a time constant of
#   $1/(0.1\,(1-\gamma)) = 1000$ steps; the package default 0.005 would hold Q far below its fixed point for
#   20,000 steps, longer than any budget here);
# - **DT** is the return-conditioned sequence model of lesson 4, asked for the best return in its data.
#
# One action rule for all: every method acts by its most likely action (argmax). The DT's package default
# samples from its softmax (lesson 4's dial does); here `sample_actions=False`, so no method is helped or hurt
# by the noise of sampling. (An earlier version of this lesson let the DT sample while the others took the
# argmax.)
#
# The datasets (CartPole-v1, seed k of every method trains on the data collected with seed k):
# - **default**: lessons 1-3's mix, 70% random actions and 30% a good heuristic. Its most frequent action
#   in every state is the heuristic's: a setting that favours anything that imitates the mode;
# - **weak**: 70% random, 30% a poor heuristic (it ignores the pole's velocity): the mode is poor too;
# - **few_expert**: 4 episodes of the good heuristic alone (return 500) among 200 of the weak mix: 2% of
#   the episodes, about a fifth of the transitions. The situation return filtering and the DT's return
#   conditioning are made for, and one where copying the average behaviour should not be enough.
# And the Adroit pen's three datasets of lesson 5 (expert, `mixed-v0`: quality varying between episodes,
# `switch-v0`: within them) for BC, %BC, IQL and the DT, read from the pen benchmark's record
# (`bench/results/pen_datasets.json`, made by `bench/bench_pen_datasets.py`): its protocol (50k iterations a
# run) costs far more than this lesson's budget, so this lesson does not train on the pen itself.
#
# The budgets: one budget chosen from one method's convergence favours that method, so every run is evaluated
# at several budgets, each twice the last: 250 to 4000 gradient steps of 256 transitions for BC, %BC,
# naive DQN, CQL and IQL; 125 to 1000 steps of 64 windows of 10 steps for the DT (a DT step costs several
# times an MLP step; the training time of every method is printed below). The claims use the largest budget of
# each method, and each claim says whether its verdict is the same at the smaller ones. `--quick` cuts every
# budget to a few dozen steps (the pipeline, not the verdicts).
#
# How the claims are decided (3 seeds), each with three verdicts: on CartPole, "A beats B" holds when A's
# return is higher than B's in every seed, seed by seed, $R_A^{(k)} > R_B^{(k)}$ for every seed $k$ (paired:
# seed $k$ of both trained on the same data and evaluated on the same episodes); it fails when A cannot be 25
# points ahead (5% of CartPole's 500) even at the edge of the spread of the per-seed differences
# $d_k = R_A^{(k)} - R_B^{(k)}$, $\bar d + \sigma_d < 25$; otherwise it is not resolved, with the smallest gap
# the seeds could have detected. On the pen, where the record's seeds share one dataset, it holds when
# $\bar R_A - \sigma_A > \bar R_B + \sigma_B$, with $\bar R$ the mean and $\sigma$ the std over seeds, and fails
# when A cannot be 10 normalized points ahead at the edge of the spreads.

# %%
import numpy as np

from offline_rl.course import LessonReport, claims, lesson_args, lesson_options, record_path, show_source
from offline_rl.course import which_method as wm
from offline_rl.parallel import run_parallel
from offline_rl.pen_protocol import SCORE_EFFECT  # the gap in normalized score a pen claim counts

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
PEN_FROM = "auto"  # the pen record: "auto" (bench/results/pen_datasets.json, not read under --quick), a file, "none"
ARGS = ""  # any other option, as on the command line: e.g. "--workers 1" (all of them: offline-rl lesson 6 --help)
# the lesson's own options, beside --quick/--seed/--out: --pen-from, --workers
args = lesson_args(6, quick=QUICK, options=lesson_options.which_method_options(PEN_FROM), first_cell=ARGS)
report = LessonReport(args)
opts = args.options
BUDGET = wm.QUICK if args.quick else wm.FULL
SEEDS = [args.seed + i for i in range(3)]
print(f"{'quick' if args.quick else 'full'} run: {BUDGET}; seeds {SEEDS}")

# %% [markdown]
# ## The code each run executes
# One (method, dataset, seed) job: build the agent the way `offline-rl train` does, train it with the
# shared loop, evaluate it at every budget of its curve on episodes that depend only on (dataset, seed). The
# few-expert data is built from the collector's two behaviours.

# %%
show_source(wm.run_job, wm.few_expert_dataset, wm.beats_paired)

# %% [markdown]
# ## 54 runs over every core
# 6 methods x 3 datasets x 3 seeds, each in its own worker process with one torch thread
# (`offline_rl.parallel.run_parallel`); the slow DT runs first so the cores stay busy.

# %%
# Each finished run is kept in OUT/runs/ (one JSON file per run, and its networks at every budget, which
# lesson 7 evaluates without the environment): a lesson stopped half-way resumes there, and a rerun with
# another --pen-from only rebuilds the tables. Delete that folder to train everything again.
cache_dir = args.out / "runs"
jobs = [dict(method=m, dataset=d, seed=s, budgets=BUDGET.of(m), eval_episodes=BUDGET.eval_episodes,
             quick=args.quick, device=args.device, batch_size=BUDGET.batch_size, cache_dir=str(cache_dir),
             keep_policies=True)
        for m in sorted(wm.METHODS, key=lambda m: m != "dt") for d in wm.DATASETS for s in SEEDS]
# --quick runs them one after another in this process: a worker's start (importing torch) costs more than
# a quick job. The results are the same either way (each job seeds itself).
runs = run_parallel(wm.run_job, jobs, workers=opts.workers or (1 if args.quick else None), desc="lesson 6 runs")
n_reused = sum(bool(r.get("reused")) for r in runs)
if n_reused:
    print(f"{n_reused} of {len(runs)} runs READ BACK from {cache_dir} (finished earlier with the same settings; "
          "delete that folder to train them again)")
results = {d: {m: [] for m in wm.METHODS} for d in wm.DATASETS}  # dataset -> method -> return per seed
facts_per_seed = {d: {} for d in wm.DATASETS}
for r in sorted(runs, key=lambda r: r["seed"]):
    results[r["dataset"]][r["method"]].append(r["final_return"])
    facts_per_seed[r["dataset"]][r["seed"]] = r["data"]
curves = wm.curves(runs)
facts = {d: {k: float(np.mean([f[k] for f in fs.values()])) for k in next(iter(fs.values()))}
         for d, fs in facts_per_seed.items()}
kept = {d: [r["kept"] for r in runs if r["method"] == "filtered_bc" and r["dataset"] == d] for d in wm.DATASETS}
for d in wm.DATASETS:
    f = facts[d]
    print(f"{d}: {wm.DATASETS[d]}\n  data: return {f['behaviour_return_mean']:.1f} mean, "
          f"{f['behaviour_return_max']:.0f} best (means over seeds); {f['transitions']:.0f} transitions, "
          f"{f['transitions_in_episodes_at_500']:.0%} of them in episodes of return 500; %BC keeps "
          + ", ".join(f"{k['episodes']} of {k['of_episodes']} episodes (mean return {k['return_mean']:.0f})"
                      for k in kept[d]))
    for m, (_, label) in wm.METHODS.items():
        c = curves[d][m]
        print(f"  {label:10s} {wm.mean_pm_std(results[d][m]):>16s}   seeds {np.round(results[d][m], 1).tolist()}"
              f"   curve (mean at {c['steps']} steps): {np.round(c['returns'].mean(axis=0), 0).tolist()}")
train_seconds = {m: float(np.mean([r["train_seconds"] for r in runs if r["method"] == m])) for m in wm.METHODS}
print("mean training time per run at the largest budget (s): "
      + ", ".join(f"{wm.METHODS[m][1]} {t:.0f}" for m, t in train_seconds.items()))

# %% [markdown]
# ## The pen, from the benchmark's record
# Without `--quick`, the lesson reads BC, %BC, IQL and the DT's final normalized scores on the three pen
# datasets from `bench/results/pen_datasets.json` (written by `bench/bench_pen_datasets.py`, the same record as
# lesson 5's section 5); it does not rerun them. Every cell of a pen row has the same protocol: BC, %BC and IQL
# the tutorial's 50k iterations, the DT the budget where its held-out loss was lowest, each seed evaluated on
# the same 100 episodes by every method. Naive DQN and CQL are discrete-action methods in this package and
# have no pen runs.

# %%
pen_path = record_path(opts.pen_from, wm.PEN_RECORD, args.quick)  # "auto": the record, unless --quick
pen = wm.read_pen_record(pen_path) if pen_path else None
print("\n".join(wm.pen_lines(pen)))

# %% [markdown]
# ## The table and the figures
# The table holds every method at its largest budget; the first figure the same with the data's levels (on the
# pen also the expert reference, 100 by the normalization's definition); the second figure the budget curves.

# %%
report.table(*wm.table_rows(results, facts, pen))
table = wm.table_markdown(results, facts, pen)
(args.out / "table.md").write_text(table + "\n")
report.add("table_markdown", table)
report.figure(wm.plot_comparison(results, facts, pen, args.out / "which_method.png", BUDGET),
              "on each dataset, which method's dots sit above the dotted line (the data's mean) and which reach the "
              "dashed one (its best episode; on the pen, its best quarter); BC and %BC are the bars to beat")
report.figure(wm.plot_budget_curves(curves, facts, args.out / "budget_curves.png"),
              "whether a ranking depends on the budget: a method that peaks early and falls (or still rises at "
              "the right edge) would rank differently at another budget")

# %% [markdown]
# ## The claims, measured
# First, that the few-expert data holds the situation it is named for. Then, on each dataset, the newsletter's
# statement (the DT against the *best* value-based method there, picked by its mean over seeds) and each
# method against BC and %BC. Each CartPole claim also says whether it holds at every budget of the curve.

# %% tags=["harness"]
report.add("budget", {"steps": list(BUDGET.steps), "dt_steps": list(BUDGET.dt_steps),
                      "eval_episodes": BUDGET.eval_episodes, "batch_size": BUDGET.batch_size or "each method's default",
                      "dt_settings": wm.DT_QUICK_SETTINGS if args.quick else wm.DT_SETTINGS,
                      "top_fraction": wm.TOP_FRACTION})
report.add("runs_read_back", n_reused)
report.add("pen_record", pen)  # None: none read
report.add("seeds", SEEDS)
report.add("train_seconds_mean", train_seconds)
report.add("returns", results)
report.add("curves", {d: {m: {"steps": c["steps"], "returns": c["returns"].tolist()} for m, c in by.items()}
                      for d, by in curves.items()})
report.add("filtered_bc_kept", kept)
report.add("data_facts", facts_per_seed)
report.add("runs", [{k: v for k, v in r.items() if k != "data"} for r in runs])
fe = facts_per_seed["few_expert"].values()
report.claim("few_expert_data_is_mostly_poor",
             all(f["episodes_at_500"] >= 1 and f["transitions_in_episodes_at_500"] < 0.3
                 and f["behaviour_return_mean"] < 100 for f in fe),
             "in every seed the few-expert data holds episodes of return 500, but they are under 30% of its "
             "transitions and its mean return is below 100: "
             + "; ".join(f"{f['episodes_at_500']} at 500, {f['transitions_in_episodes_at_500']:.0%} of transitions, "
                         f"mean {f['behaviour_return_mean']:.0f}" for f in fe))


def paired_claim(name: str, d: str, a: str, b: str) -> claims.Verdict:
    """A beats B on CartPole dataset d at the largest budget: holds if higher in every seed, fails if A cannot be
    wm.RETURN_EFFECT ahead even at the edge of the per-seed differences' spread, else not resolved; with whether A
    is higher in every seed at each smaller budget."""
    verdict = claims.paired_verdict(results[d][a], results[d][b], effect=wm.RETURN_EFFECT)
    _, wins = wm.beats_paired(results[d][a], results[d][b])
    _, losses = wm.beats_paired(results[d][b], results[d][a])
    at = wm.beats_at_each_budget(curves[d][a], curves[d][b])
    budgets = "/".join(f"{x}-{y}" if x != y else str(x) for x, y in wm.aligned_budgets(curves[d][a], curves[d][b]))
    report.claim(name, verdict,
                 f"{wm.METHODS[a][1]} {wm.mean_pm_std(results[d][a])} vs {wm.METHODS[b][1]} "
                 f"{wm.mean_pm_std(results[d][b])}: higher in {wins} of {len(SEEDS)} seeds, lower in {losses} (holds "
                 f"if higher in every seed; fails if the per-seed differences' mean + std is under "
                 f"{wm.RETURN_EFFECT:g}); higher in every seed at budgets {budgets} steps: "
                 + ", ".join("yes" if v else "no" for v in at))
    return verdict


dt_wins_on = []  # the verdict of "the DT beats the best value-based method" per dataset
for d in wm.DATASETS:
    best_v = max(wm.VALUE_BASED, key=lambda m: np.mean(results[d][m]))
    dt_wins_on.append(paired_claim(f"dt_beats_best_value_based_on_{d}", d, "dt", best_v))
    for m in ("filtered_bc", *wm.VALUE_BASED, "dt"):
        paired_claim(f"{m}_beats_bc_on_{d}", d, m, "bc")
    for m in ("cql", "iql", "dt"):
        paired_claim(f"{m}_beats_filtered_bc_on_{d}", d, m, "filtered_bc")
for d, row in (pen["rows"] if pen is not None else {}).items():
    sc = row["scores"]
    if {"dt", "iql"} <= set(sc):
        # the pen record's seeds share one dataset: the gap of the means against the two seed spreads, with the
        # 10 normalized points that matter (lesson 5's effect): holds, fails, or not resolved
        verdict = claims.gap_verdict(np.mean(sc["dt"]), np.std(sc["dt"]), np.mean(sc["iql"]), np.std(sc["iql"]),
                                     effect=SCORE_EFFECT)
        dt_wins_on.append(verdict)
        report.claim(f"dt_beats_best_value_based_on_{wm.pen_name(d)}", verdict,
                     f"{d}: DT {wm.mean_pm_std(sc['dt'])} vs IQL {wm.mean_pm_std(sc['iql'])} normalized (the only "
                     f"value-based method on the pen), read from {pen['path']}; holds if mean - std of the DT > mean + "
                     f"std of IQL over the record's seeds, fails if the DT cannot be {SCORE_EFFECT:g} points "
                     "ahead even at the edge of the spreads")
n_data = len(dt_wins_on)
n_wins = sum(v.outcome == claims.HOLDS for v in dt_wins_on)
n_open = [v for v in dt_wins_on if v.outcome == claims.NOT_RESOLVED]
where = "CartPole x3" + (f" and the pen x{n_data - 3}" if pen is not None else "; no pen record read")
often = (claims.Verdict(claims.HOLDS) if n_wins * 2 >= n_data else claims.Verdict(claims.FAILS)
         if (n_wins + len(n_open)) * 2 < n_data else
         claims.Verdict(claims.NOT_RESOLVED, detectable_gap=max(v.detectable_gap for v in n_open)))
report.claim("dt_often_beats_value_based", often,
             f"the newsletter's statement, read as 'on at least half of the datasets': the DT beats the best "
             f"value-based method on {n_wins} of {n_data} datasets ({where})"
             + (f", not resolved on {len(n_open)}" if n_open else ""))
which_headers, which_rows = wm.which_method_rows(results, pen)
report.add("which_method_when", [dict(zip(which_headers, r)) for r in which_rows])
report.save()

# %% [markdown]
# ## What to take away: which method when
# The table printed below is built from the measured rows, by the same statistics as the claims: on each
# dataset the method with the highest mean (mean ± std over seeds), whether it beats every other method, the
# methods it cannot be separated from (a tie or a spread too wide to tell, each with its mean ± std: a method in
# that column is not "as good", it is not resolved), and which methods beat BC and %BC. Things to read off it:
# - Imitating *actions* is not capped by the best *episode*. %BC copies the action its kept episodes take in
#   each state, and where that action is the good heuristic's it generalises far past every logged episode:
#   in the record %BC scores 347-405 on the default mix, whose best episodes return 171-262, and 195-421 on the
#   weak mix (best 92-154). The DT, asked for the data's best return, can go past it too: at 125 steps it did
#   in 3 of 3 seeds on the default mix (214, 338, 403 against 186, 262, 171), and fell back to about it as it
#   trained on (185, 240, 170 at 1000 steps). What caps an imitator is the quality of the actions it copies,
#   not the return of the episodes they came from.
# - BC copies the data's most frequent action in each state: strong where that action is good (the default
#   mix, 30% of a good heuristic; the pen's expert data), weak where it is not (the weak mix).
# - Naive DQN is the control: the same data with no protection against its own over-estimation (lesson 1).
#   Whether it works depends on the data and the seed (on the default mix 9, 500 and 10): read its spread, not
#   only its mean; with 3 seeds such a method is "not separated" from the best, never shown to equal it.
# - The budget curves say whether a verdict depends on the budget; a claim whose verdict changes along the
#   curve (its details say so) is about this budget, not about the method.
# - The newsletter's "the DT often beats value-based methods" is `dt_often_beats_value_based`, decided by the
#   per-dataset claims `dt_beats_best_value_based_on_*`; the last line printed below states this run's verdict.
#   On the pen's rows each claim has three outcomes: it holds beyond the seed spread, fails when the DT cannot
#   be 10 normalized points ahead even at the edge of the spreads, and is otherwise not resolved, with the
#   smallest gap the record's 3 seeds could detect. A budget, a model size or a dataset can change a ranking:
#   the claims are about these, with 3 seeds. Two equally good methods are "higher in every seed" one time in
#   eight by chance, so a win by a few points (as IQL's 318 against %BC's 303 on the weak mix) is weak evidence
#   even when its claim holds.
#
# What the recorded full run says (`bench/results/lesson6_full_summary.json`, rerun 2026-12-25 on an AVX-512 CPU,
# 3 seeds: every number as in the AVX2 run of 2026-12-18 but the DT's, which moved by a few points with the
# kernels; trained again later that day keeping every run's networks for lesson 7, with the same returns, and its
# claims then given three verdicts; the pen rows from `bench/results/pen_datasets.json`):
# - **default** (the data's most frequent action is the good heuristic's): BC 470 ± 34 and IQL 500 in every
#   seed; IQL beats BC and %BC in every seed at 4000 steps, but not at the smaller budgets (BC's curve wanders
#   between 329 and 470). %BC (370 ± 25) is below BC, a quarter of the data with the same mode, and still far
#   above the data's best episodes (171-262). The DT ends at 198 ± 30, about the best episode.
# - **weak** (the mode is poor, and so is every episode: the best returns 92-154): BC 105; %BC (303) and every
#   value-based method beat it (naive DQN 190, CQL 384, IQL 318). CQL and IQL peak at 1000-2000 steps (about
#   480 and 460, against %BC's 208-241 there) and fall by 4000, where only IQL is above %BC in every seed (by
#   4-31 points): a single budget would have told either story. The DT (97) stays near the best episode.
# - **few_expert** (4 whole expert episodes): %BC, CQL, IQL and the DT (465-484) all beat BC (334) in every
#   seed, and no method beats %BC: against it CQL, IQL and the DT are not resolved (3 seeds could tell only
#   gaps above 23-46 points).
# - **the pen**: expert data, BC, IQL and the DT are not separated (98-103) and %BC is lowest (it keeps 6 of 25
#   episodes); `mixed-v0`, %BC and the DT lead; `switch-v0`, no method is separated from the others beyond the
#   spread but the DT from BC. The DT beats IQL beyond the spread only on `mixed-v0` (63.9 ± 6.8 against
#   41.7 ± 5.5); on the expert and switch sets the spreads (15.9 and 14.4 points) are too wide to say it does not.
#   So the newsletter's statement holds on 1 of 6 datasets, fails on the 3 CartPole ones and is open on 2: with
#   those 2 it could reach half, so `dt_often_beats_value_based` is not resolved (it read `false` when an open
#   pen row counted as a loss).
#
# The rule these rows support, as far as 3 seeds and these budgets carry it: **expert data: BC. Whole good
# episodes among poor ones: filter (%BC, or the DT asked for the best return); offline RL ties on few_expert
# and falls below on the pen's `mixed-v0`. Data whose good actions are scattered over mediocre episodes, so
# that no episode is worth copying: a value-based method (here CQL or IQL); %BC can still do well there when
# the good actions are a consistent mode, and the DT stays near the best episode.** Lesson 3b's chain is the
# extreme case of the last. Every choice in this table was made from online returns, a simulator luxury a
# learner's log does not have. Lesson 7 measures the same choices made from the log alone, on these 225
# policies: the budget by FQE beat the largest budget on few_expert only (+46 ± 21 return; on the weak mix it
# fails, on the default mix it is not resolved), and no offline criterion found the best policy reliably, while
# IQL at its largest budget with these settings was 0%, 35% and 4% below the best candidate. So the offline
# criterion behind this rule's last branch is the plain one: **IQL, the lessons' settings, the largest budget**;
# the budget curves here are its online check.

# %%
report.table(which_headers, which_rows)
for d in wm.DATASETS:
    order = sorted(wm.METHODS, key=lambda m: -np.mean(results[d][m]))
    print(f"{d:11s} ranking by mean return: " + " > ".join(f"{wm.METHODS[m][1]} {np.mean(results[d][m]):.0f}"
                                                            for m in order))
verdict = {"holds": "HOLDS", "fails": "DOES NOT HOLD", "not resolved": "IS NOT RESOLVED"}[
    report.verdicts["dt_often_beats_value_based"]]
print(f"\nThe newsletter's 'the DT often beats value-based methods' {verdict} in this run: the DT beats the best "
      f"value-based method on {n_wins} of {n_data} datasets ({where}).")

# %% [markdown]
# ## Now try exercise 4
# **Exercise 4** (`offline-rl exercise 4`, then `offline-rl check 4`): every choice in this lesson was made by
# rolling the policies out in the simulator, which a real log does not allow. Write the one line that turns the
# TD regression of lesson 1 into fitted Q evaluation (FQE), the value of a policy estimated from a log that
# another policy wrote: its target. The package's FQE (`offline_rl.ope`) then runs with yours on CartPole's 70/30
# log, for three policies whose online values are measured beside the estimates. Your file,
# `exercises/ex4_fqe_target.py`, holds only that function.
