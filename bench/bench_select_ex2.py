"""Choosing exercise 2's cql_alpha without the environment: lesson 7's estimators on the alpha sweep, scored
against the sweep's online truth.

Exercise 2 trains CQL at every cql_alpha of `ex2.ALPHAS` on one weak behaviour's CartPole log per seed (`ex2.DATA`,
`ex2.CQL`, the `ex2.FULL` budget, `ex2.SEEDS` seeds) and reads its "best alpha" from the online returns. Here the
same runs are trained (`offline_rl.course.choosing.ex2_train_job`, the solution's `cartpole.run` call, keeping
each run's networks), in worker processes, with BC and %BC on the same log and budget as the baselines. Then,
per seed (one log), the alphas are scored from the log alone as lesson 7 scores lesson 6's candidates
(`choosing.score_ex2_log`): FQE stacked over the alphas, per-decision WIS with the behaviour known exactly (the
log's collector: the weak heuristic with 10% random actions) under an argmax and a softened target, the weighted
doubly robust estimate, the agents' own Q at the initial states, the held-out TD error and the agreement with the
log; beside them exercise 2's own offline rule (the smallest alpha whose peak q_max stays within 1/(1 - gamma)),
the default alpha, the oracle (the best alpha by the truth) and a random pick. The truth is each run's online
return (the exercise's 20 final episodes, its seeds), which the estimators never see.

The record, bench/results/select_ex2.json: per picker and seed its rank correlation with the truth, its alpha,
regret@1 (return and % of the best) and whether it beats BC and %BC; the three-valued verdicts of
`choosing.ex2_claims` (FQE's pick beats BC / %BC, its regret is below a random pick's, the goal, FQE against own
Q); the truth compared with the solution's record of the same runs (bench/results/ex2_sweep.json).

    python bench/bench_select_ex2.py                # -> bench/results/select_ex2.json (28 min on 2 loaded cores)
    python bench/bench_select_ex2.py --quick --json /tmp/q.json   # 2 alphas x 1 seed, 40 steps: the pipeline
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any, Mapping, Sequence

from offline_rl.arguments import int_at_least
from offline_rl.course import choosing as ch
from offline_rl.course.exercise_runs import ex2
from offline_rl.parallel import run_parallel
from offline_rl.utils import StrictParser, configure_threads, cpu_model, read_json, versions, write_record

HERE = Path(__file__).resolve().parent
DEFAULT_RUNS = Path("runs") / "select_ex2"


def design(quick: bool) -> dict[str, Any]:
    """The alphas, seeds, budget and FQE settings: exercise 2's full design and lesson 7's full FQE, or the smoke."""
    if quick:
        return {"alphas": list(ch.EX2_QUICK["alphas"]), "seeds": list(range(ch.EX2_QUICK["seeds"])),
                "budget": dict(ch.EX2_QUICK["budget"]), "fqe": dict(ch.FQE_QUICK)}
    return {"alphas": list(ex2.ALPHAS), "seeds": list(range(ex2.SEEDS)), "budget": dict(ex2.FULL),
            "fqe": dict(ch.FQE_FULL)}


def train_jobs(d: Mapping[str, Any], runs_dir: Path) -> list[dict[str, Any]]:
    """Every run: CQL at each alpha, BC and %BC, for each seed (`choosing.ex2_train_job`'s arguments)."""
    common = dict(cache_dir=str(runs_dir), **d["budget"])
    return ([dict(method="cql", seed=s, alpha=float(a), **common) for s in d["seeds"] for a in d["alphas"]]
            + [dict(method=b, seed=s, **common) for s in d["seeds"] for b in ch.EX2_BASELINES])


def logs_of(runs: Sequence[Mapping[str, Any]], seeds: Sequence[int]) -> list[dict[str, Any]]:
    """Per seed: the CQL candidates (sorted by alpha) and the baselines' true returns."""
    out = []
    for s in seeds:
        cands = sorted((r for r in runs if r["method"] == "cql" and r["seed"] == s), key=lambda r: r["alpha"])
        baselines = {r["method"]: r["true_return"] for r in runs if r["method"] in ch.EX2_BASELINES and r["seed"] == s}
        out.append({"seed": s, "candidates": cands, "baselines": baselines})
    return out


def compare_with_sweep(runs: Sequence[Mapping[str, Any]], sweep: Mapping[str, Any]) -> dict[str, Any]:
    """The truth here against the solution's record of the same design (ex2_sweep.json: "return" (seeds, alphas)
    and "bc_return" per seed): per run the recorded return, this one and their difference, for the runs the record
    holds (same seed, alpha, steps and episodes); the largest absolute difference."""
    same_budget = all(sweep.get(k) == ex2.FULL[k] for k in ex2.FULL)
    cells = []
    for r in runs:
        if r["seed"] not in sweep["seeds"] or not same_budget:
            continue
        i = sweep["seeds"].index(r["seed"])
        if r["method"] == "cql" and r["alpha"] in sweep["alphas"]:
            recorded = sweep["return"][i][sweep["alphas"].index(r["alpha"])]
        elif r["method"] == "bc":
            recorded = sweep["bc_return"][i]
        else:
            continue
        cells.append({"method": r["method"], "alpha": r["alpha"], "seed": r["seed"], "recorded": recorded,
                      "here": r["true_return"], "difference": r["true_return"] - recorded})
    worst = max((abs(c["difference"]) for c in cells), default=float("nan"))
    return {"record": "bench/results/ex2_sweep.json", "compared_runs": len(cells), "max_abs_difference": worst,
            "same_returns": bool(cells) and worst == 0.0, "runs": cells}


def main(argv: Sequence[str] | None = None) -> int:
    p = StrictParser(prog="bench_select_ex2.py", description=__doc__.split("\n")[0])
    p.add_argument("--workers", type=int_at_least(1), default=None, help="worker processes (default: every core)")
    p.add_argument("--quick", action="store_true", help="2 alphas x 1 seed, a few steps: the pipeline, not verdicts")
    p.add_argument("--runs", default=str(DEFAULT_RUNS), help=f"where the runs are kept and reused ({DEFAULT_RUNS})")
    p.add_argument("--json", default=str(HERE / "results" / "select_ex2.json"), help="the record to write")
    a = p.parse_args(argv)
    d = design(a.quick)
    runs_dir = Path(a.runs) / ("quick" if a.quick else "full")
    configure_threads()
    t0, load_start = time.perf_counter(), os.getloadavg()
    runs = run_parallel(ch.ex2_train_job, train_jobs(d, runs_dir), workers=a.workers, desc="runs")
    t_train = time.perf_counter()
    per_seed = logs_of(runs, d["seeds"])
    jobs = [dict(seed=x["seed"], candidates=x["candidates"], fqe=d["fqe"], batch_size=d["budget"]["batch_size"])
            for x in per_seed]
    scored = run_parallel(ch.score_ex2_log, jobs, workers=a.workers, desc="logs scored")
    logs = [{**x, "baselines": y["baselines"]} for x, y in zip(scored, per_seed)]
    t_score = time.perf_counter()
    summary = ch.ex2_summarize(logs)
    claims = [{"name": name, "verdict": v.outcome, "detectable_gap": v.detectable_gap, "detail": detail}
              for name, v, detail in ch.ex2_claims(summary)]
    sweep_path = ch.EX2_SWEEP_RECORD
    truth_check = compare_with_sweep(runs, read_json(sweep_path)) if sweep_path.is_file() and not a.quick else None
    record = {
        "what": "exercise 2's cql_alpha sweep: each seed's alphas scored offline by lesson 7's estimators and pick "
                "rules, against their online returns",
        "quick": a.quick,
        "design": {**d, "data": ex2.DATA, "cql": ex2.CQL, "baselines": ch.EX2_BASELINES,
                   "default_alpha": ch.EX2_DEFAULT_ALPHA, "gamma": ch.GAMMA, "wis_temperature": ch.WIS_TEMPERATURE},
        "truth": f"each run's final online return: the mean of {d['budget']['eval_episodes']} episodes "
                 "(cartpole.run's final evaluation, the exercise's seeds)",
        "behaviour": f"known exactly: mu(a | s) = f / 2 + (1 - f) [a = weak_heuristic(s)], f = "
                     f"{ex2.DATA['random_fraction']} (choosing.score_ex2_log)",
        "heldout_log": f"the held-out TD error's episodes: the same behaviour's log collected with seed "
                       f"{ch.HELDOUT_SEED} + seed",
        "pick_rules": {p_: ch.ex2_picker_label(p_) for p_ in ch.EX2_PICKERS},
        "runs": runs, "logs": logs, "summary": summary, "claims": claims,
        "truth_against_ex2_sweep": truth_check,
        "seconds": {"training": t_train - t0, "scoring": t_score - t_train, "total": time.perf_counter() - t0,
                    "per_log": [x["seconds"] for x in scored]},
        "runs_reused": sum(bool(r.get("reused")) for r in runs), "workers": a.workers,
        "cpu": cpu_model(), "load_average_start": load_start, "load_average_end": os.getloadavg(),
        "versions": versions(),
        "command": "python bench/bench_select_ex2.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    write_record(a.json, record)
    headers, rows = ch.ex2_rows(summary)
    print(" | ".join(headers))
    for row in rows:
        print(" | ".join(str(c) for c in row))
    for c in claims:
        gap = "" if c["detectable_gap"] is None else f" (detectable gap {c['detectable_gap']:.3g})"
        print(f"{c['name']}: {c['verdict']}{gap}")
    if truth_check is not None:
        print(f"truth against bench/results/ex2_sweep.json: {truth_check['compared_runs']} runs, largest difference "
              f"{truth_check['max_abs_difference']:.3g}")
    print(f"wrote {a.json} ({record['seconds']['total']:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
