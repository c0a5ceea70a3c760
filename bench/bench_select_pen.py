"""Choosing a pen policy without the environment: FQE and two proxies against the candidates' online scores.

On each pen log (`dapg/pen/switch-v0` and `dapg/pen/mixed-v0`), seed 0, four methods are trained through
`offline_rl.recorded_runs.train_run` (what `offline-rl train` runs): BC, %BC (top_fraction 0.25), IQL with the
tutorial preset (expectile 0.7, beta 3) and IQL with expectile 0.9, beta 10. Each is kept at 5k, 10k and 20k
steps: the 5k run is trained, then a copy of its folder is resumed to 10k, and a copy of that to 20k
(`offline_rl.runs.resume`, which ends with the parameters of one uninterrupted run), so the three checkpoints
are one run's. Every candidate ends with `--final-episodes` (20) online episodes: its true score, the mean
D4RL-normalized return (what the training loop's final evaluation reports, `offline_rl.evaluation`), which
the selection never sees. The Decision Transformer is not a candidate: FQE evaluates a policy pi(a | s), and
the DT acts on the episode so far (its returns-to-go context).

Then, from the log alone, for every candidate: FQE (`offline_rl.ope.fit_fqe` with `PEN_FQE`, the settings
measured stable on the pen; see `offline_rl/ope/fqe.py`) with its bootstrap interval, its TD-loss trend and
whether the estimate lies within the values the rewards allow (`OfflineDataset.value_bounds`); the agent's own
Q at the initial states (`own_initial_q`, IQL only) and the log-likelihood of the log's actions
(`action_log_likelihood`). The record compares each signal's pick with the best online score: Spearman's rank
correlation of FQE with the truth, regret@1 in normalized points (best true score minus the pick's) of FQE's
pick, own-Q's pick, "the defaults at the largest budget" (IQL tutorial at 20k), and a random pick (its expected
regret: the mean over candidates), and whether each pick beats BC and %BC at 20k.

Resumable: a candidate whose folder holds its summary.json is not retrained, an interrupted one resumes, and a
candidate's FQE and proxies are kept in its folder's fqe_pen.json for the FQE settings they were fitted with.
`--train-only` trains and scores the candidates and stops (the FQE of one dataset can then run beside the
training of the other, with `--datasets`). FQE's pick is the highest estimate among the *trusted* fits (TD loss
settled, estimate within the value bounds: the offline criterion); the record also keeps the highest estimate
with no check.

    python bench/bench_select_pen.py --minari-path ../shared/data/minari           # -> bench/results/select_pen.json
    python bench/bench_select_pen.py --minari-path DIR --budgets 100,200,400 --final-episodes 2 --fqe-steps 100 \\
        --runs /tmp/sp --json /tmp/sp.json                                           # the pipeline in minutes

(The earlier version of this script, three runs on switch-v0 with FQE's CartPole defaults, wrote
bench/results/select_pen_switch.json; that record is kept as it was.)
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

HERE = Path(__file__).resolve().parent
DATASETS = ("dapg/pen/switch-v0", "dapg/pen/mixed-v0")
METHODS = {  # name -> (algo, preset, config overrides)
    "BC": ("bc", "tutorial", {}),
    "%BC": ("bc", "tutorial", {"top_fraction": 0.25}),
    "IQL": ("iql", "tutorial", {}),
    "IQL t0.9 b10": ("iql", "tutorial", {"expectile": 0.9, "beta": 10.0}),
}
DEFAULTS = "IQL"  # "the defaults": the tutorial's IQL, at the largest budget
BASELINES = ("BC", "%BC")  # what a pick should beat (at the largest budget)
COPIED = ("run.json", "checkpoint.pt", "metrics.csv")  # what a longer budget resumes from
RISING = 1.1  # td_loss_trend above this: the TD loss still rose by more than 10% over the last quarter of the fit


def slug(text: str) -> str:
    """A folder name for a dataset id or a method name."""
    return "".join(ch if ch.isalnum() else "_" for ch in text.replace("%", "pct_")).strip("_").lower()


def candidate_dir(runs: Path, dataset: str, method: str, steps: int) -> Path:
    return runs / slug(dataset.split("/")[-1]) / slug(method) / f"{steps}"


def train_candidates(dataset: str, method: str, budgets: list[int], runs: Path, minari_path: str, seed: int,
                     final_episodes: int) -> dict[int, dict[str, Any]]:
    """The method's run at every budget (ascending), each one's `recorded_runs.record_row`; trains what is missing."""
    from offline_rl import runs as runs_api
    from offline_rl.recorded_runs import record_row, train_run
    from offline_rl.utils import read_json, write_json

    algo, preset, overrides = METHODS[method]
    rows, previous = {}, None
    for steps in budgets:
        out = candidate_dir(runs, dataset, method, steps)
        summary = out / "summary.json"
        done = summary.is_file() and read_json(summary).get("steps") == steps
        if not done:
            print(f"training {method} on {dataset} to {steps} steps into {out}", flush=True)
        if previous is None:  # the first budget: a fresh run (recorded_runs.train_run reuses or resumes it when it can)
            train_run(algo, dataset, str(out), seed=seed, preset=preset, minari_path=minari_path, steps=steps,
                      eval_every=0, final_episodes=final_episodes, overrides=overrides)
        elif not done:
            resumable = (out / "checkpoint.pt").is_file() and (out / "run.json").is_file() and \
                read_json(out / "run.json")["args"]["steps"] == steps
            if not resumable:  # start from the shorter budget's checkpoint: the same run, continued
                if out.exists():
                    shutil.rmtree(out)
                out.mkdir(parents=True)
                for name in COPIED:
                    shutil.copy2(previous / name, out / name)
            t0 = time.perf_counter()
            result = runs_api.resume(out, steps=steps, minari_path=minari_path)
            if not result.ok:
                raise RuntimeError(f"{out} diverged: {result.diverged}")
            write_json(out / "wall.json", {"wall_seconds": time.perf_counter() - t0, "load_average": os.getloadavg()})
        rows[steps] = record_row(out, algo, preset, overrides)
        previous = out
    return rows


def fit_candidate(folder: Path, dataset: Any, config: Any, bounds: dict[str, float]) -> dict[str, Any]:
    """FQE and the two proxies of one candidate on `dataset` (the log it trained on), cached in the folder's
    fqe_pen.json for these FQE settings (a rerun reuses it)."""
    from offline_rl.ope import action_log_likelihood, fit_fqe, own_initial_q, policy_from_agent
    from offline_rl.ope.fqe import td_loss_trend
    from offline_rl.runs import load_run
    from offline_rl.utils import read_json, write_json

    settings = {k: v for k, v in dataclasses.asdict(config).items() if k != "device"}
    cache = folder / "fqe_pen.json"
    if cache.is_file():
        cached = read_json(cache)
        if cached.get("fqe") == json_ready(settings):  # JSON keeps NaN as null: read it back as NaN
            result = cached["result"]
            return {**result, **{k: math.nan for k in ("fqe_value", "td_loss_trend") if result.get(k) is None},
                    "fqe_ci": [math.nan if x is None else x for x in result["fqe_ci"]]}
    agent, _spec, run = load_run(folder)
    policy = policy_from_agent(agent)
    result: dict[str, Any] = {"algo": run["algo"]}
    try:
        est = fit_fqe(policy, dataset, config, progress=False)
    except FloatingPointError as e:  # the TD loss left the floats: no estimate
        result.update(fqe_value=math.nan, fqe_ci=[math.nan, math.nan], within_bounds=False, error=str(e))
    else:
        result.update(fqe_value=est.value, fqe_ci=[est.ci_low, est.ci_high], fqe_seconds=est.seconds,
                      final_td_loss=est.final_td_loss, td_loss_trend=td_loss_trend(est.td_loss_curve),
                      within_bounds=bool(bounds["lower"] <= est.value <= bounds["upper"]),
                      td_loss_curve=est.td_loss_curve[::max(1, len(est.td_loss_curve) // 10)])
    result["own_initial_q"] = own_initial_q(agent, dataset) if run["algo"] == "iql" else None  # BC has no Q
    result["action_log_likelihood"] = action_log_likelihood(policy, dataset)["log_likelihood"]
    write_json(cache, {"fqe": settings, "result": result})
    return result


def json_ready(obj: Any) -> Any:
    """`obj` as it reads back from JSON (tuples as lists), to compare a cache with the settings."""
    return json.loads(json.dumps(obj))


def regret(truth: dict[str, float], pick: str | None) -> float:
    """regret@1 in normalized points: the best true score minus the pick's (NaN when there is no pick)."""
    return max(truth.values()) - truth[pick] if pick is not None else math.nan


def best_of(scores: dict[str, float | None]) -> str | None:
    """The candidate with the highest finite score (None when none has one)."""
    finite = {k: v for k, v in scores.items() if v is not None and math.isfinite(v)}
    return max(finite, key=finite.get) if finite else None


def dataset_record(dataset_id: str, trained: dict[str, dict[int, dict[str, Any]]], fits: dict[str, dict[str, Any]],
                   budgets: list[int], bounds: dict[str, float]) -> dict[str, Any]:
    """One dataset's table and verdicts: every candidate's signals and truth, each rule's pick and regret@1."""
    from offline_rl.course.claims import spearman

    rows, truth = [], {}
    for method, by_budget in trained.items():
        for steps, row in by_budget.items():
            name = f"{method} @ {steps}"
            truth[name] = row["final_normalized_score"]
            rows.append({"candidate": name, "method": method, "steps": steps, "run": row["dir"],
                         "true_normalized": row["final_normalized_score"],
                         "true_normalized_std": row["final_normalized_std"], "final_episodes": row["final_episodes"],
                         **fits[name]})
    for r in rows:  # the offline criterion: the TD loss no longer rising, the estimate one the rewards allow
        r["settled"] = bool(r.get("td_loss_trend", math.nan) <= RISING)
        r["trusted"] = r["settled"] and r["within_bounds"]
    fqe = {r["candidate"]: r["fqe_value"] for r in rows}
    within = {r["candidate"]: r["fqe_value"] for r in rows if r["within_bounds"]}
    trusted = {r["candidate"]: r["fqe_value"] for r in rows if r["trusted"]}
    largest = budgets[-1]
    picks = {"fqe": best_of(trusted) or best_of(within) or best_of(fqe),  # an untrusted fit only when no other
             "fqe_highest_estimate": best_of(fqe),  # the same estimates with no offline check
             "own_q": best_of({r["candidate"]: r["own_initial_q"] for r in rows}),  # among the IQL candidates
             "log_likelihood": best_of({r["candidate"]: r["action_log_likelihood"] for r in rows}),
             "defaults_at_largest_budget": f"{DEFAULTS} @ {largest}", "oracle": best_of(truth)}
    baselines = {b: truth[f"{b} @ {largest}"] for b in BASELINES}
    finite = [r for r in rows if math.isfinite(r["fqe_value"])]
    return {
        "dataset": dataset_id, "value_bounds": bounds, "candidates": rows,
        "spearman_fqe_vs_truth": spearman([r["fqe_value"] for r in finite], [r["true_normalized"] for r in finite])
        if len(finite) >= 2 else math.nan,
        "spearman_log_likelihood_vs_truth": spearman([r["action_log_likelihood"] for r in rows],
                                                     [r["true_normalized"] for r in rows]),
        "spearman_own_q_vs_truth_iql_only": spearman(
            [r["own_initial_q"] for r in rows if r["own_initial_q"] is not None],
            [r["true_normalized"] for r in rows if r["own_initial_q"] is not None]),
        "spearman_fqe_vs_truth_trusted_fits": spearman([fqe[k] for k in trusted], [truth[k] for k in trusted])
        if len(trusted) >= 2 else math.nan,
        "fits_within_bounds": len(within), "fits_settled": sum(r["settled"] for r in rows),
        "fits_trusted": len(trusted), "candidates_count": len(rows),
        "picks": {rule: {"candidate": pick, "true_normalized": truth.get(pick), "regret": regret(truth, pick),
                         **{f"beats_{b.replace('%', 'pct_')}_at_{largest}": (truth[pick] > v if pick else None)
                            for b, v in baselines.items()}}
                  for rule, pick in picks.items()},
        "random_pick_expected_regret": float(np.mean([regret(truth, c) for c in truth])),
        "random_pick_beats": {f"{b.replace('%', 'pct_')}_at_{largest}": float(np.mean([truth[c] > v for c in truth]))
                              for b, v in baselines.items()},
    }


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minari-path", required=True, help="the folder holding dapg/pen/* (../shared/data/minari)")
    p.add_argument("--datasets", default=",".join(DATASETS), help="comma-separated dataset ids")
    p.add_argument("--budgets", default="5000,10000,20000", help="training steps kept, comma-separated, ascending")
    p.add_argument("--final-episodes", type=int, default=20, help="online episodes of each candidate's score (20)")
    p.add_argument("--fqe-steps", type=int, default=None, help="FQE steps per candidate (default: PEN_FQE's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", default="runs/select_pen_candidates", help="where the run folders go (reused)")
    p.add_argument("--train-only", action="store_true", help="train (and score) the candidates, fit nothing")
    p.add_argument("--json", default=str(HERE / "results" / "select_pen.json"))
    args = p.parse_args(argv)
    try:
        budgets = [int(b) for b in args.budgets.split(",")]
    except ValueError:
        p.error(f"--budgets must be whole numbers separated by commas, got {args.budgets!r}")
    if not budgets or budgets != sorted(set(budgets)) or budgets[0] < 1:
        p.error(f"--budgets must be ascending whole numbers >= 1 without repeats, got {args.budgets!r}")
    if args.final_episodes < 1:
        p.error(f"--final-episodes must be >= 1, got {args.final_episodes}")
    if args.fqe_steps is not None and args.fqe_steps < 1:
        p.error(f"--fqe-steps must be >= 1, got {args.fqe_steps}")
    if not Path(args.minari_path).is_dir():
        p.error(f"--minari-path {args.minari_path} is not a folder")
    datasets = [d for d in args.datasets.split(",") if d]

    from offline_rl.utils import configure_threads

    configure_threads()
    t0, load_start = time.perf_counter(), os.getloadavg()
    trained = {d: {m: train_candidates(d, m, budgets, Path(args.runs), args.minari_path, args.seed,
                                       args.final_episodes) for m in METHODS} for d in datasets}
    train_seconds = time.perf_counter() - t0
    print(f"trained and scored every candidate ({train_seconds:.0f} s this call)", flush=True)
    if args.train_only:
        return 0

    from offline_rl.data import OfflineDataset
    from offline_rl.ope.fqe import PEN_FQE
    from offline_rl.utils import versions, write_record

    config = PEN_FQE if args.fqe_steps is None else dataclasses.replace(PEN_FQE, steps=args.fqe_steps)
    config = dataclasses.replace(config, seed=args.seed)
    t1 = time.perf_counter()
    tables = []
    for dataset_id in datasets:
        dataset = OfflineDataset.from_minari(dataset_id, minari_path=args.minari_path)
        bounds = dataset.value_bounds(config.gamma)
        fits = {}
        for method, by_budget in trained[dataset_id].items():
            for steps, row in by_budget.items():
                name = f"{method} @ {steps}"
                fits[name] = fit_candidate(Path(row["dir"]), dataset, config, bounds)
                f = fits[name]
                print(f"{dataset_id} {name:20s} FQE {f['fqe_value']:9.1f} [{f['fqe_ci'][0]:8.1f}, "
                      f"{f['fqe_ci'][1]:8.1f}] trend {f.get('td_loss_trend', math.nan):5.2f} "
                      f"{'in' if f['within_bounds'] else 'OUT'}; "
                      f"true {row['final_normalized_score']:6.1f}", flush=True)
        tables.append(dataset_record(dataset_id, trained[dataset_id], fits, budgets, bounds))
    fqe_seconds = time.perf_counter() - t1
    # A longer budget continues the shorter one, so a method's training time is its largest budget's (summary.json
    # keeps the training seconds of the whole run); the walls of its runs add the evaluations (and start-ups).
    seconds = {}
    for d in datasets:
        training = sum(m[budgets[-1]]["train_seconds"] for m in trained[d].values())
        wall = sum(r.get("wall_seconds") or 0.0 for m in trained[d].values() for r in m.values())
        seconds[d] = {"training": training, "evaluation_and_start_up": wall - training, "wall_of_runs": wall}
    record = {
        "what": "pen candidates (4 methods x budgets, seed 0) scored online and by FQE and two proxies offline",
        "not_candidates": "the Decision Transformer: FQE evaluates a policy pi(a | s), and the DT acts on the episode "
                          "so far (returns-to-go and its context), so no FQE estimate of it exists",
        "methods": {n: {"algo": a, "preset": pr, "overrides": ov} for n, (a, pr, ov) in METHODS.items()},
        "budgets": budgets, "seed": args.seed, "final_episodes": args.final_episodes,
        "truth": "mean D4RL-normalized return of the candidate's final online evaluation (final_episodes episodes)",
        "fqe": {k: v for k, v in dataclasses.asdict(config).items() if k != "device"},
        "settled_means": f"td_loss_trend <= {RISING} (the TD loss of the last quarter's second half over its first)",
        "fqe_pick_rule": "the highest FQE estimate among the trusted fits (settled and within value_bounds); else "
                         "among those within value_bounds; else among all",
        "fqe_highest_estimate_rule": "the highest FQE estimate, no offline check",
        "own_q_pick_rule": "the highest own_initial_q, among the IQL candidates (BC has no Q)",
        "random_pick_rule": "expected regret of a uniform pick: the mean regret over the candidates",
        "datasets": tables,
        "seconds": {"runs": seconds, "this_call_training": train_seconds, "this_call_fqe_and_proxies": fqe_seconds,
                    "fqe_fits": {t["dataset"]: sum(r.get("fqe_seconds") or 0.0 for r in t["candidates"])
                                 for t in tables}},
        "load_average_start": load_start, "load_average_end": os.getloadavg(), "versions": versions(),
        "command": "python bench/bench_select_pen.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    write_record(args.json, record)
    for t in tables:
        print(f"{t['dataset']}: Spearman(FQE, truth) {t['spearman_fqe_vs_truth']:.2f}; regret@1 "
              + ", ".join(f"{rule} {p['regret']:.1f} ({p['candidate']})" for rule, p in t["picks"].items())
              + f", random {t['random_pick_expected_regret']:.1f}")
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
