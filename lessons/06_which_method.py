# %% [markdown]
# # Lesson 6 — Which method when: BC, naive DQN, CQL, IQL and DT on the same data
#
# Lessons 0-5 met one method at a time, each on the data that shows it best. The newsletter issue ends with a
# verdict: "the Decision Transformer often beats value-based methods". This lesson puts every method on
# the *same* datasets, with the same budget, the same seeds and the same evaluation episodes, and checks
# that statement (and each method against plain behavioral cloning) in whatever direction the numbers fall.
#
# The methods, each with its package defaults (what `offline-rl train ALGO` uses):
# - **BC** copies the data's actions (lesson 0b); it is the baseline, so it gets its stronger setting, raw
#   observations (`--set normalize_obs=false`; `wm.METHOD_SETTINGS` says why);
# - **naive DQN** is Q-learning on the log (lesson 1), **CQL** adds the conservative penalty (lesson 2),
#   **IQL** never queries unseen actions and extracts an advantage-weighted policy (lesson 3): the
#   value-based methods;
# - **DT** is the return-conditioned sequence model of lesson 4, asked for the best return in its data.
#
# The datasets (CartPole-v1, seed k of every method trains on the data collected with seed k):
# - **default**: lessons 1-3's mix, 70% random actions and 30% a good heuristic. Its most frequent action
#   in every state is the heuristic's: a setting that favours anything that imitates the mode;
# - **weak**: 70% random, 30% a poor heuristic (it ignores the pole's velocity): the mode is poor too;
# - **few_expert**: 4 episodes of the good heuristic alone (return 500) among 200 of the weak mix: 2% of
#   the episodes, about a fifth of the transitions. The situation the DT's return conditioning is made
#   for, and one where copying the average behaviour should not be enough.
# And the Adroit pen's `dapg/pen/mixed-v0` (25 expert among 75 medium episodes) for BC, IQL and DT,
# read from the pen benchmark's record: its protocol (50k iterations per run) costs far more than this
# lesson's budget, so this lesson does not train on the pen itself.
#
# The budgets: 2000 gradient steps of 256 transitions for BC, naive DQN, CQL and IQL; 500 steps of 64
# windows of 10 steps for the DT, about IQL's compute (a DT step costs several times more; the training
# time of every method is printed below, so you can see what each was given). At half the budget IQL was
# still far from converged on the weak and few-expert data: a comparison at too small a budget measures
# how fast a method learns, not what it learns (`bench/results/lesson6_budget_1000_steps_summary.json`).
# `--quick` cuts both to a few dozen steps (the pipeline, not the verdicts).
#
# How the claims are decided (3 seeds): on CartPole, "A beats B" means A's return is higher than B's in
# every seed, seed by seed, $R_A^{(k)} > R_B^{(k)}$ for every seed $k$ (paired: seed $k$ of both trained on
# the same data). On the pen, where the record's seeds share one dataset, it means
# $\bar R_A - \sigma_A > \bar R_B + \sigma_B$, with $\bar R$ the mean and $\sigma$ the std over seeds.

# %%
import argparse

import numpy as np

from offline_rl.course import LessonReport, lesson_args, show_source
from offline_rl.course import which_method as wm
from offline_rl.parallel import run_parallel

QUICK = False  # True: a small budget (seconds to a minute), for a first look; `--quick` sets it too
PEN_RECORD = None  # e.g. "bench/results/pen_mixed.json" (what `--from FILE` sets)
extra = argparse.ArgumentParser(add_help=False)  # the lesson's own options, beside --quick/--seed/--out
extra.add_argument("--from", dest="pen_record", default=PEN_RECORD,
                   help="the pen benchmark's record (bench/results/pen_mixed.json) to read BC, IQL and DT from")
extra.add_argument("--workers", type=int, default=None, help="processes for the runs (default: every core)")
ARGS = ""  # any other option, as on the command line: e.g. "--workers 1"
args = lesson_args(6, quick=QUICK, options=extra, first_cell=ARGS)
report = LessonReport(args)
opts = args.options
BUDGET = wm.QUICK if args.quick else wm.FULL
SEEDS = [args.seed + i for i in range(3)]
print(f"{'quick' if args.quick else 'full'} run: {BUDGET}; seeds {SEEDS}")

# %% [markdown]
# ## The code each run executes
# One (method, dataset, seed) job: build the agent the way `offline-rl train` does, train it with the
# shared loop, evaluate it on episodes that depend only on (dataset, seed). The few-expert data is built
# from the collector's two behaviours.

# %%
show_source(wm.run_job, wm.few_expert_dataset, wm.beats_paired)

# %% [markdown]
# ## 45 runs over every core
# 5 methods x 3 datasets x 3 seeds, each in its own worker process with one torch thread
# (`offline_rl.parallel.run_parallel`); the slow DT runs first so the cores stay busy.

# %%
# Each finished run is kept in OUT/runs/ (one JSON file per run): a lesson stopped half-way resumes there, and
# a rerun with another --from only rebuilds the table. Delete that folder to train everything again.
cache_dir = args.out / "runs"
jobs = [dict(method=m, dataset=d, seed=s, steps=BUDGET.steps, dt_steps=BUDGET.dt_steps,
             eval_episodes=BUDGET.eval_episodes, quick=args.quick, device=args.device, batch_size=BUDGET.batch_size,
             cache_dir=str(cache_dir))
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
facts = {d: {k: float(np.mean([f[k] for f in fs.values()])) for k in next(iter(fs.values()))}
         for d, fs in facts_per_seed.items()}
for d in wm.DATASETS:
    f = facts[d]
    print(f"{d}: {wm.DATASETS[d]}\n  data: return {f['behaviour_return_mean']:.1f} mean, "
          f"{f['behaviour_return_max']:.0f} best (means over seeds); {f['transitions']:.0f} transitions, "
          f"{f['transitions_in_episodes_at_500']:.0%} of them in episodes of return 500")
    for m, (_, label) in wm.METHODS.items():
        print(f"  {label:10s} {wm.mean_pm_std(results[d][m]):>16s}   seeds {np.round(results[d][m], 1).tolist()}")
train_seconds = {m: float(np.mean([r["train_seconds"] for r in runs if r["method"] == m])) for m in wm.METHODS}
print("mean training time per run (s, on a shared machine): "
      + ", ".join(f"{wm.METHODS[m][1]} {t:.0f}" for m, t in train_seconds.items()))

# %% [markdown]
# ## The pen, from the benchmark's record
# Given `--from bench/results/pen_mixed.json` (written by `bench/bench_iql_pen.py`), the lesson reads BC,
# IQL and DT's final normalized scores from it; it does not rerun them. Naive DQN and CQL are
# discrete-action methods in this package and have no pen runs.

# %%
pen = wm.read_pen_record(opts.pen_record) if opts.pen_record else None
print("\n".join(wm.pen_lines(pen)))

# %% [markdown]
# ## One table, one figure

# %%
report.table(*wm.table_rows(results, facts, pen))
table = wm.table_markdown(results, facts, pen)
(args.out / "table.md").write_text(table + "\n")
report.add("table_markdown", table)
report.figure(wm.plot_comparison(results, facts, pen, args.out / "which_method.png"),
              "on each dataset, which method's dots sit above the dotted line (the data's mean return) and which "
              "reach the dashed one (its best episode); on the pen panel, if there is one, the same question")

# %% [markdown]
# ## The claims, measured
# First, that the datasets hold the situations they are named for. Then, on each dataset, the newsletter's
# statement (the DT against the *best* value-based method there, picked by its mean over seeds) and each
# method against BC.

# %% tags=["harness"]
report.add("budget", {"steps": BUDGET.steps, "dt_steps": BUDGET.dt_steps, "eval_episodes": BUDGET.eval_episodes,
                      "batch_size": BUDGET.batch_size or "each method's default",
                      "dt_settings": wm.DT_QUICK_SETTINGS if args.quick else wm.DT_SETTINGS})
report.add("runs_read_back", n_reused)
report.add("pen_record", pen)  # None: no --from given
report.add("seeds", SEEDS)
report.add("train_seconds_mean", train_seconds)
report.add("returns", results)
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
dt_wins_on = []
for d in wm.DATASETS:
    best_v = max(wm.VALUE_BASED, key=lambda m: np.mean(results[d][m]))
    holds, wins = wm.beats_paired(results[d]["dt"], results[d][best_v])
    _, losses = wm.beats_paired(results[d][best_v], results[d]["dt"])
    dt_wins_on.append(holds)
    report.claim(f"dt_beats_best_value_based_on_{d}", holds,
                 f"DT {wm.mean_pm_std(results[d]['dt'])} vs the best value-based method here, {wm.METHODS[best_v][1]} "
                 f"{wm.mean_pm_std(results[d][best_v])}: DT higher in {wins} of {len(SEEDS)} seeds, lower in {losses} "
                 "(holds if higher in every seed)")
    for m in (*wm.VALUE_BASED, "dt"):
        holds, wins = wm.beats_paired(results[d][m], results[d]["bc"])
        _, losses = wm.beats_paired(results[d]["bc"], results[d][m])
        report.claim(f"{m}_beats_bc_on_{d}", holds,
                     f"{wm.METHODS[m][1]} {wm.mean_pm_std(results[d][m])} vs BC {wm.mean_pm_std(results[d]['bc'])}: "
                     f"higher in {wins} of {len(SEEDS)} seeds, lower in {losses} (holds if higher in every seed)")
pen_scores = pen["scores"] if pen is not None else {}
if {"dt", "iql"} <= set(pen_scores):
    holds = wm.beats_unpaired(pen_scores["dt"], pen_scores["iql"])
    dt_wins_on.append(holds)
    report.claim("dt_beats_best_value_based_on_pen", holds,
                 f"DT {wm.mean_pm_std(pen_scores['dt'])} vs IQL {wm.mean_pm_std(pen_scores['iql'])} normalized (the "
                 f"only value-based method on the pen), read from {pen['path']}; holds if mean - std of DT > mean + "
                 "std of IQL over the record's seeds")
for m in ("iql", "dt"):
    if {m, "bc"} <= set(pen_scores):
        report.claim(f"{m}_beats_bc_on_pen", wm.beats_unpaired(pen_scores[m], pen_scores["bc"]),
                     f"{wm.METHODS[m][1]} {wm.mean_pm_std(pen_scores[m])} vs BC {wm.mean_pm_std(pen_scores['bc'])} "
                     f"normalized, read from {pen['path']}; holds if mean - std of {wm.METHODS[m][1]} > "
                     "mean + std of BC")
missing = sorted(set(wm.PEN_METHODS) - set(pen_scores))
if pen is not None and missing:
    print(f"the pen record lacks {', '.join(missing)}: no pen claim that needs {'it' if len(missing) == 1 else 'them'}")
n_data = len(dt_wins_on)
if pen is None:
    where = "CartPole x3; no pen record given"
elif n_data == 4:
    where = "CartPole x3 and the pen"
else:
    where = "CartPole x3; the pen record lacks " + ", ".join(m for m in ("dt", "iql") if m in missing)
report.claim("dt_often_beats_value_based", sum(dt_wins_on) * 2 >= n_data,
             f"the newsletter's statement, read as 'on at least half of the datasets': the DT beats the best "
             f"value-based method on {sum(dt_wins_on)} of {n_data} datasets ({where})")
report.save()

# %% [markdown]
# ## What to take away
# Which method wins depends on the data more than on the method's reputation. The ranking printed below is
# this run's, from the table; the claims above say which differences hold in every seed. Things to read off it:
# - The DT imitates what it is told to: asked for the data's best return, it can at most replay the best
#   episodes it has seen (lesson 4's ceiling). Where the data's best episode is mediocre (the default and
#   weak mixes: the dashed line of the figure), a value-based method that stitches good pieces of several
#   episodes together has room to do better than any episode in the log; where a few whole episodes are
#   excellent (few_expert), the return conditioning has something good to copy. Compare the DT's row with
#   the dashed lines before reading anything else into it.
# - BC copies the data's most frequent action in each state: strong where that action is good (the
#   default mix, 30% of a good heuristic), weak where it is not (the weak mix).
# - Naive DQN is the control: the same data with no protection against its own over-estimation (lesson 1).
#   Whether it works depends on the data and the seed; read its spread, not only its mean.
# - The newsletter's "the DT often beats value-based methods" is `dt_often_beats_value_based`, decided by the
#   per-dataset claims `dt_beats_best_value_based_on_*`; the last line printed below states the verdict of
#   this run. A budget, a model size or a dataset can change a ranking: the claims are about these.

# %%
for d in wm.DATASETS:
    order = sorted(wm.METHODS, key=lambda m: -np.mean(results[d][m]))
    print(f"{d:11s} ranking by mean return: " + " > ".join(f"{wm.METHODS[m][1]} {np.mean(results[d][m]):.0f}"
                                                            for m in order))
if pen is not None and pen["scores"]:
    order = sorted(pen["scores"], key=lambda m: -np.mean(pen["scores"][m]))
    print("pen         ranking by mean normalized score (from the record): "
          + " > ".join(f"{wm.METHODS[m][1]} {np.mean(pen['scores'][m]):.1f}" for m in order))
verdict = "HOLDS" if report.claims["dt_often_beats_value_based"] else "DOES NOT HOLD"
print(f"\nThe newsletter's 'the DT often beats value-based methods' {verdict} in this run: the DT beats the best "
      f"value-based method on {sum(dt_wins_on)} of {n_data} datasets ({where}).")
