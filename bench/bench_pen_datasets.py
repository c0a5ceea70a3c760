"""BC, filtered BC and IQL on three pen datasets, one question: when does offline RL beat (filtered) imitation?

The datasets (../shared/data/README.md): expert episodes only (imitation is optimal), `dapg/pen/mixed-v0`
(whole episodes expert or medium: filtering by return can find the good ones) and `dapg/pen/switch-v0`
(every episode alternates expert and medium segments: the return cannot tell good steps from bad ones).
The methods, one set of hyper-parameters each on all three datasets: BC (preset `tutorial`), %BC (the same BC
on the best `--top-fraction` of the episodes by return, `--set top_fraction=F`, the Decision Transformer
paper's filtered BC) and IQL (preset `tutorial`). Every run is `offline-rl train ...` through
`offline_rl.recorded_runs.train_run` at the tutorial's protocol (50k iterations, 20 evaluation episodes every
1,000, 100 final episodes); seed S evaluates on the same episodes whatever the method (`training.eval_seed`).
Runs whose summary.json exists are reused, interrupted ones resume, so the script continues where it stopped.

    python bench/bench_pen_datasets.py --minari-path ../shared/data/minari    # -> bench/results/pen_datasets.json
    python bench/bench_pen_datasets.py --minari-path DIR --steps 2000 --seeds 0 --runs /tmp/pd --json /tmp/pd.json
    python bench/bench_pen_datasets.py --markdown          # the table of the record, nothing trained
    python bench/bench_pen_datasets.py --extend --minari-path DIR --datasets dapg/pen/mixed-v0 --methods DT \
        --dt-steps 3000      # more runs (here the DT at another budget) added to the record, its rows kept
    python bench/bench_pen_datasets.py --markdown --update-readme   # ... and into bench/README.md and docs/results.md

The record holds every run's row (`recorded_runs.record_row`, read from its summary.json) and, per dataset and method,
the final normalized score's mean +- std over seeds (ddof 0) with the per-seed values. `--extend` trains more runs
into an existing record (another budget, more seeds): its rows are kept as they are, the new ones added (a row of
the same dataset, method, budget and seed replaced), `summary` and `comparisons` recomputed from the rows, and the
command, versions and load of the addition kept in `extended_by`. The rows at the record's own budgets (`protocol`,
`dt_protocol`) make `summary`; the others make `other_budgets` (labelled "METHOD at N steps", compared with every
method of their dataset), so the record's readers see the same table whatever was added.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

from offline_rl.pen_protocol import DT_STEPS, PROTOCOL

HERE = Path(__file__).resolve().parent
START = "<!-- pen-datasets:start (bench/bench_pen_datasets.py --update-readme writes this) -->"
END = "<!-- pen-datasets:end -->"
DATASETS = ("dapg/pen/expert-25ep-v0", "dapg/pen/mixed-v0", "dapg/pen/switch-v0")
METHODS = {  # name -> (algo, preset, config overrides); top_fraction is filled in from --top-fraction
    "BC": ("bc", "tutorial", {}),
    "%BC": ("bc", "tutorial", {"top_fraction": None}),
    "IQL": ("iql", "tutorial", {}),
    "DT": ("dt", "small", {}),  # its own budget: --dt-steps, or chosen by the held-out loss (--dt-holdout)
}
HOLDOUT = 0.2  # the DT's held-out share of the episodes when its budget is chosen
DEFAULT_STEPS = {"BC": PROTOCOL["steps"], "%BC": PROTOCOL["steps"], "IQL": PROTOCOL["steps"], "DT": DT_STEPS}


def dt_budget(holdout_rows: list[dict]) -> int:
    """The DT's training steps from its held-out runs (one per dataset): the median over the datasets of the
    step where the held-out action loss was lowest, rounded to 100 steps (one budget on every dataset)."""
    best = sorted(r["holdout"]["best_step"] for r in holdout_rows)
    return max(100, int(round(float(np.median(best)) / 100.0)) * 100)


def holdout_jobs(args) -> list[tuple[str, dict]]:
    """One DT run per dataset (seed 0) with HOLDOUT of the episodes held out, --dt-holdout-steps long."""
    return [("DT", {"algo": "dt", "dataset": d, "out": str(Path(args.runs) / f"{d.split('/')[-1]}_DT_holdout"),
                    "seed": 0, "preset": METHODS["DT"][1], "minari_path": args.minari_path,
                    "steps": args.dt_holdout_steps, "eval_every": 0, "eval_episodes": args.eval_episodes,
                    "final_episodes": 0, "overrides": {}, "holdout": HOLDOUT}) for d in args.datasets]


def jobs(args) -> list[tuple[str, dict]]:
    """(method, `recorded_runs.train_run` job) per (seed, dataset, method), seed by seed (a partial record is whole
    seeds)."""
    out = []
    for seed in args.seeds:
        for dataset in args.datasets:
            for method in args.methods:
                algo, preset, overrides = METHODS[method]
                overrides = {k: (args.top_fraction if v is None else v) for k, v in overrides.items()}
                dt = method == "DT"  # the DT: its own budget, no evaluation during training
                steps = args.dt_steps if dt else args.steps
                budget = "" if steps == DEFAULT_STEPS[method] else f"_{steps}steps"  # another budget: its own folder
                name = f"{dataset.split('/')[-1]}_{method.replace('%', 'pct')}{budget}_s{seed}"
                out.append((method, {"algo": algo, "dataset": dataset, "out": str(Path(args.runs) / name), "seed": seed,
                            "preset": preset, "minari_path": args.minari_path,
                            "steps": steps, "eval_every": 0 if dt else args.eval_every,
                            "eval_episodes": args.eval_episodes, "final_episodes": args.final_episodes,
                            "overrides": overrides}))
    return out


def budget_label(row: dict, record: dict) -> str | None:
    """None for a row at the record's own budget of its method (`protocol`'s steps, the DT's `dt_protocol`'s),
    else its label in `other_budgets`: "METHOD at N steps"."""
    own = (record.get("dt_protocol") or {}).get("steps") if row["method"] == "DT" else record["protocol"]["steps"]
    return None if row["steps"] == own else f"{row['method']} at {row['steps']} steps"


def summarize(rows: list[dict]) -> dict[str, dict[str, dict]]:
    """{dataset: {method: {"mean", "std", "n", "values"}}} of the final normalized scores (by seed order)."""
    from offline_rl.runs import aggregate

    table: dict[str, dict[str, list[dict]]] = {}
    for row in rows:
        table.setdefault(row["dataset"], {}).setdefault(row.get("label") or row["method"], []).append(row)
    return {d: {m: aggregate([r["final_normalized_score"] for r in sorted(v, key=lambda r: r["seed"])])
                for m, v in ms.items()} for d, ms in table.items()}


def row_key(row: dict) -> tuple:
    """What makes a row one run of the record: its dataset, method, budget, seed and config overrides."""
    return row["dataset"], row["method"], row["steps"], row["seed"], json.dumps(row.get("overrides") or {},
                                                                                  sort_keys=True)


def extend_record(record: dict, new_rows: list[dict], addition: dict) -> dict:
    """`record` with `new_rows` added (a row of the same `row_key` replaced; every other row kept as it is),
    `summary` and `comparisons` recomputed from the rows at the record's own budgets, `other_budgets` from the
    rest (each compared with every method of its dataset), and `addition` (its command, versions, load) appended
    to `extended_by`."""
    replaced = {row_key(r) for r in new_rows}
    rows = [r for r in record["runs"] if row_key(r) not in replaced] + list(new_rows)
    out = dict(record, runs=rows, extended_by=[*record.get("extended_by", []),
                                               dict(addition, replaced=sum(row_key(r) in replaced
                                                                           for r in record["runs"]))])
    out["seeds"] = sorted({r["seed"] for r in rows if budget_label(r, record) is None})
    out["summary"] = summarize([r for r in rows if budget_label(r, record) is None])
    out["comparisons"] = comparisons(out["summary"])
    others = summarize([dict(r, label=budget_label(r, record)) for r in rows if budget_label(r, record)])
    out["other_budgets"] = {
        "summary": others,
        "comparisons": {d: {k: v for k, v in comparisons({d: {**out["summary"].get(d, {}), **ms}}).get(d, {}).items()
                            if any(k.startswith(m + " beats") or k.endswith("beats " + m) for m in ms)}
                        for d, ms in others.items()}}
    return out


def comparisons(summary: dict[str, dict[str, dict]]) -> dict[str, dict[str, bool]]:
    """Per dataset, "A beats B" for every ordered pair of methods: mean(A) - std(A) > mean(B) + std(B) over the
    seeds (the one-std bands do not overlap; `which_method.beats_unpaired`'s rule); pairs with a method of fewer
    than 2 seeds are left out (one seed has no spread)."""
    out: dict[str, dict[str, bool]] = {}
    for dataset, ms in summary.items():
        for a in ms:
            for b in ms:
                if a != b and ms[a] and ms[b] and min(ms[a]["n"], ms[b]["n"]) >= 2:
                    out.setdefault(dataset, {})[f"{a} beats {b}"] = bool(
                        ms[a]["mean"] - ms[a]["std"] > ms[b]["mean"] + ms[b]["std"])
    return out


def markdown(record: dict) -> str:
    methods = [m for m in METHODS if any(m in ms for ms in record["summary"].values())]
    lines = ["| data | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    for dataset, ms in record["summary"].items():
        cells = [f"{ms[m]['mean']:.1f} ± {ms[m]['std']:.1f} (n={ms[m]['n']})" if ms.get(m) else "-" for m in methods]
        lines.append(f"| `{dataset}` | " + " | ".join(cells) + " |")
    p = record["protocol"]
    lines.append(f"\nFinal normalized score (D4RL scale), {p['final_episodes']} episodes after {p['steps']} steps, "
                 f"mean ± std over seeds {record['seeds']}; %BC keeps the best {record['top_fraction']:g} of the "
                 f"episodes by return."
                 + (f" The DT (preset `small`) trains {record['dt_protocol']['steps']} steps, the budget where its "
                    f"held-out loss was lowest ({record['dt_protocol']['chosen_by']}; "
                    f"{100 * record['dt_protocol']['holdout_fraction']:.0f}% of the episodes held out)."
                    if record.get("dt_protocol") else ""))
    others = (record.get("other_budgets") or {}).get("summary") or {}
    if others:
        lines.append("At other budgets (`--extend`): " + "; ".join(
            f"`{d}`: " + ", ".join(f"{m} {c['mean']:.1f} ± {c['std']:.1f} (n={c['n']})" for m, c in ms.items())
            for d, ms in others.items()) + ".")
    holds = [f"`{d}`: " + ", ".join(k for k, v in c.items() if v) for d, c in record["comparisons"].items()]
    lines.append("Beyond the seed spread (mean - std of one above mean + std of the other): "
                 + ("; ".join(h if not h.endswith(": ") else h + "none" for h in holds) or "not measured (< 2 seeds)")
                 + ".")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minari-path", default=os.environ.get("MINARI_DATASETS_PATH"),
                   help="a folder of Minari datasets holding the three (e.g. ../shared/data/minari)")
    p.add_argument("--datasets", nargs="*", default=list(DATASETS))
    p.add_argument("--methods", nargs="*", default=list(METHODS), choices=list(METHODS))
    p.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--top-fraction", type=float, default=0.25)
    p.add_argument("--dt-steps", type=int, default=None,
                   help="the DT's training steps (default: chosen by its held-out loss, see --dt-holdout-steps)")
    p.add_argument("--dt-holdout-steps", type=int, default=5000,
                   help="the length of the DT's held-out runs that choose its budget (one per dataset, seed 0)")
    p.add_argument("--workers", type=int, default=1, help="runs trained at once (one process, one thread each)")
    p.add_argument("--runs", default=str(HERE / "runs" / "pen_datasets"), help="the run folders")
    p.add_argument("--json", default=str(HERE / "results" / "pen_datasets.json"))
    p.add_argument("--markdown", action="store_true", help="print the record's table; train nothing")
    p.add_argument("--update-readme", action="store_true",
                   help="also write the table between its markers in bench/README.md, docs/results.md")
    p.add_argument("--extend", action="store_true",
                   help="add the runs asked for to the record at --json (its rows kept, summary and comparisons "
                        "recomputed, this command kept in its extended_by); the DT needs --dt-steps")
    args = p.parse_args(argv)
    command = "python bench/bench_pen_datasets.py " + " ".join(sys.argv[1:] if argv is None else argv)
    if args.markdown:
        record = json.loads(Path(args.json).read_text())
        text = markdown(record) + f"\n\nRecord: `bench/results/pen_datasets.json` (`{record['command']}`)."
        sys.path.insert(0, str(HERE))
        from bench_speed import print_markdown

        return print_markdown(text, args.update_readme, START, END)  # into every README holding the markers
    if not args.minari_path:
        p.error("--minari-path DIR (a folder of Minari datasets holding the pen sets) is required")
    if args.extend and not Path(args.json).is_file():
        p.error(f"--extend adds runs to an existing record, and there is none at {args.json}; run without --extend "
                "first, or pass --json FILE")
    if args.extend and "DT" in args.methods and args.dt_steps is None:
        p.error("--extend with the DT needs --dt-steps N (the held-out runs that choose its budget are the record's)")
    from offline_rl.best_episodes import dataset_facts
    from offline_rl.data import OfflineDataset
    from offline_rl.parallel import run_parallel
    from offline_rl.recorded_runs import train_run
    from offline_rl.utils import versions, write_record

    t0, load_start = time.perf_counter(), os.getloadavg()
    holdout_rows = []
    if "DT" in args.methods and args.dt_steps is None:  # the DT's budget from its held-out loss
        todo = holdout_jobs(args)
        got = run_parallel(train_run, [job for _, job in todo], workers=args.workers, desc="DT held-out runs")
        holdout_rows = [{**row, "dataset": job["dataset"], "method": "DT"} for (_, job), row in zip(todo, got)]
        args.dt_steps = dt_budget(holdout_rows)
        print(f"DT budget: {args.dt_steps} steps (lowest held-out loss at steps "
              f"{[r['holdout']['best_step'] for r in holdout_rows]})")
    todo = jobs(args)
    got = run_parallel(train_run, [job for _, job in todo], workers=args.workers, desc="pen runs")
    rows = [{**row, "dataset": job["dataset"], "method": method} for (method, job), row in zip(todo, got)]
    if args.extend:
        addition = {"command": command, "datasets": args.datasets, "methods": args.methods, "seeds": args.seeds,
                    "protocol": {k: getattr(args, k) for k in ("steps", "eval_every", "eval_episodes",
                                                               "final_episodes")},
                    "dt_protocol": {"steps": args.dt_steps, "eval_every": 0, "final_episodes": args.final_episodes}
                    if "DT" in args.methods else None,
                    "rows": [f"{r['dataset']} {r['method']} {r['steps']} steps seed {r['seed']}" for r in rows],
                    "workers": args.workers, "bench_seconds": time.perf_counter() - t0,
                    "load_average_start": load_start, "load_average_end": os.getloadavg(), "versions": versions(),
                    "date": time.strftime("%Y-%m-%d", time.gmtime())}
        record = extend_record(json.loads(Path(args.json).read_text()), rows, addition)
        write_record(args.json, record)
        print(markdown(record))
        print(f"record: {args.json} ({len(rows)} runs added)")
        return 0
    data = {d: dataset_facts(OfflineDataset.from_minari(d, minari_path=args.minari_path), args.top_fraction)
            for d in args.datasets}
    record = {"datasets": args.datasets, "methods": args.methods, "seeds": args.seeds,
              "top_fraction": args.top_fraction, "data": data,
              "protocol": {k: getattr(args, k) for k in ("steps", "eval_every", "eval_episodes", "final_episodes")},
              "dt_protocol": {"steps": args.dt_steps, "eval_every": 0, "final_episodes": args.final_episodes,
                              "holdout_fraction": HOLDOUT, "holdout_steps": args.dt_holdout_steps,
                              "chosen_by": "median over the datasets of the step of lowest held-out loss"
                              if holdout_rows else "--dt-steps"} if "DT" in args.methods else None,
              "dt_holdout_runs": holdout_rows,
              "presets": {m: {"algo": a, "preset": pr, "overrides": o} for m, (a, pr, o) in METHODS.items()
                          if m in args.methods},
              "summary": summarize(rows), "runs": rows, "workers": args.workers,
              "bench_seconds": time.perf_counter() - t0, "load_average_start": load_start,
              "load_average_end": os.getloadavg(), "versions": versions(),
              "command": command}
    record["comparisons"] = comparisons(record["summary"])
    write_record(args.json, record)
    print(markdown(record))
    print(f"record: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
