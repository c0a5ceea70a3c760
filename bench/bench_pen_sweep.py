"""IQL's beta x expectile on `dapg/pen/mixed-v0` at the tutorial's budget, 3 seeds a cell: lesson 5's sweep record.

Every cell is one `offline-rl sweep` command (the seeds of a cell stacked in one process, `--stack`; 50,000
iterations, no evaluation during training, 100 final episodes; seed S evaluates on the same episodes in every
cell), written to `--out`; finished runs are reused, so the script continues where it stopped. The betas include
the IQL paper's Adroit value 0.5 (its kitchen/Adroit config: expectile 0.7, beta 0.5, actor dropout 0.1; here the
tutorial's network without dropout, to change one thing at a time), the tutorial's 3 and 10; the expectiles the
tutorial's 0.7 and 0.9.

    python bench/bench_pen_sweep.py --minari-path ../shared/data/minari --out bench/runs/pen_sweep
    python bench/bench_pen_sweep.py --minari-path DIR --out /tmp/ps --steps 500 --seeds 0-1 --json /tmp/ps.json
    python bench/bench_pen_sweep.py --collect-only --minari-path DIR --out DIR2   # the record of the runs done

Writes bench/results/pen_sweep.json: every run's row (`record_row`, with its q_mean at the end and the share
of the actor's advantage weight on the best quarter of the episodes), per cell the final normalized score's mean
+- std over seeds (ddof 0) with the per-seed values, and which cells beat which beyond the seed spread (mean - std
of one above mean + std of the other).
"""

from __future__ import annotations

import argparse
import itertools
import json
import os
import subprocess
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
DATASET = "dapg/pen/mixed-v0"


def cell_label(beta: float, expectile: float) -> str:
    """The folder `offline-rl sweep --set beta=B --set expectile=T` writes a cell's seeds to."""
    return f"beta={beta:g},expectile={expectile:g}"


def sweep_command(args, beta: float, expectile: float) -> list[str]:
    return [sys.executable, "-m", "offline_rl.cli", "sweep", "iql", "--dataset", args.dataset, "--minari-path",
            args.minari_path, "--seeds", args.seeds, "--stack", "--workers", "1", "--steps", str(args.steps),
            "--eval-every", "0", "--checkpoint-every", "0",  # (sweep's default was 0: the record's protocol)
            "--final-episodes", str(args.final_episodes), "--preset", "tutorial", "--out",
            args.out, "--resume", "--set", f"beta={beta:g}", "--set", f"expectile={expectile:g}"]  # --resume: keep
    # the finished runs of --out (a cell at a time, so the folder holds the other cells' runs)


def collect(args) -> list[dict]:
    """The rows of every finished run of the grid in --out (cells or seeds not run yet are left out)."""
    from offline_rl.best_episodes import weight_stats_of_run
    from offline_rl.data import OfflineDataset
    from offline_rl.recorded_runs import record_row

    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)
    rows = []
    for beta, expectile in itertools.product(args.betas, args.expectiles):
        for seed_dir in sorted((Path(args.out) / cell_label(beta, expectile)).glob("seed_*")):
            summary = seed_dir / "summary.json"
            if not summary.exists():
                continue
            s = json.loads(summary.read_text())
            if s["steps"] != args.steps:
                continue
            row = record_row(seed_dir, "iql", "tutorial", {"beta": beta, "expectile": expectile})
            row["top_weight_share"] = weight_stats_of_run(seed_dir, ds)["top_weight_share"]
            rows.append(row)
    return rows


def cells(rows: list[dict]) -> dict[str, dict]:
    """{label: {"beta", "expectile", "mean", "std", "n", "values", "seeds", "top_weight_share"}}."""
    from offline_rl.runs import aggregate

    out: dict[str, dict] = {}
    for r in rows:
        o = r["overrides"]
        c = out.setdefault(cell_label(o["beta"], o["expectile"]), {"beta": o["beta"], "expectile": o["expectile"],
                                                                  "rows": []})
        c["rows"].append(r)
    for c in out.values():
        rs = c.pop("rows")
        c.update(aggregate([r["final_normalized_score"] for r in rs]), seeds=[r["seed"] for r in rs],
                 top_weight_share=aggregate([r["top_weight_share"] for r in rs])["mean"])
    return out


def comparisons(grid: dict[str, dict]) -> dict[str, bool]:
    """"A beats B" for every ordered pair of cells with 2 seeds or more: the one-std bands do not overlap."""
    return {f"{a} beats {b}": bool(grid[a]["mean"] - grid[a]["std"] > grid[b]["mean"] + grid[b]["std"])
            for a in grid for b in grid if a != b and min(grid[a]["n"], grid[b]["n"]) >= 2}


START = "<!-- pen-sweep:start (bench/bench_pen_sweep.py --update-readme writes this) -->"
END = "<!-- pen-sweep:end -->"


def markdown(record: dict) -> str:
    """The record as a beta x tau table (mean +- std over seeds, the per-seed values) and what differs."""
    cells = {(c["beta"], c["expectile"]): c for c in record["cells"].values()}
    betas, taus = sorted({b for b, _ in cells}), sorted({t for _, t in cells})
    lines = ["| beta | " + " | ".join(f"tau {t:g}" for t in taus) + " |", "|---|" + "---|" * len(taus)]
    for b in betas:
        row = [f"{cells[(b, t)]['mean']:.1f} ± {cells[(b, t)]['std']:.1f} "
               f"({', '.join(f'{v:.1f}' for v in cells[(b, t)]['values'])}; weight on the best quarter "
               f"{cells[(b, t)]['top_weight_share']:.2f})" if (b, t) in cells else "not run" for t in taus]
        lines.append(f"| {b:g} | " + " | ".join(row) + " |")
    p = record["protocol"]
    apart = [k for k, v in record["comparisons"].items() if v]
    lines.append(f"\nIQL (`tutorial` preset but beta and tau) on `{record['dataset']}`: final normalized score, "
                 f"{p['final_episodes']} episodes after {p['steps']} iterations, mean ± std over seeds "
                 f"{record['seeds']} (ddof 0), the seeds of a cell stacked in one process. Cells apart beyond the seed "
                 f"spread (mean - std of one above mean + std of the other): {', '.join(apart) if apart else 'none'}.")
    lines.append(f"\nRecord: `bench/results/pen_sweep.json` (`{record['command']}`).")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minari-path", default=os.environ.get("MINARI_DATASETS_PATH"),
                   help="a folder of Minari datasets holding dapg/pen/mixed-v0 (e.g. ../shared/data/minari)")
    p.add_argument("--dataset", default=DATASET)
    p.add_argument("--betas", type=float, nargs="*", default=[0.5, 3.0, 10.0])
    p.add_argument("--expectiles", type=float, nargs="*", default=[0.7, 0.9])
    p.add_argument("--seeds", default="0-2", help="as `offline-rl sweep --seeds` takes them")
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--out", default=str(HERE / "runs" / "pen_sweep"), help="the sweep's folder")
    p.add_argument("--json", default=str(HERE / "results" / "pen_sweep.json"))
    p.add_argument("--collect-only", action="store_true", help="train nothing; write the record of the runs done")
    p.add_argument("--markdown", action="store_true", help="print the record's table; train nothing")
    p.add_argument("--update-readme", action="store_true",
                   help="--markdown: also write it between its markers in bench/README.md, docs/results.md")
    args = p.parse_args(argv)
    if args.markdown:
        text = markdown(json.loads(Path(args.json).read_text()))
        sys.path.insert(0, str(HERE))
        from bench_speed import print_markdown

        return print_markdown(text, args.update_readme, START, END)  # into every README holding the markers
    if not args.minari_path:
        p.error("--minari-path DIR (a folder of Minari datasets holding the pen sets) is required")
    from offline_rl.utils import versions, write_record

    t0, load_start = time.perf_counter(), os.getloadavg()
    env = {**os.environ, "OFFLINE_RL_THREADS": os.environ.get("OFFLINE_RL_THREADS", "1"),
           "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    for beta, expectile in [] if args.collect_only else itertools.product(args.betas, args.expectiles):
        cmd = sweep_command(args, beta, expectile)
        print("$", " ".join(cmd[1:]), flush=True)
        subprocess.run(cmd, check=True, env=env)
    rows = collect(args)
    grid = cells(rows)
    record = {"dataset": args.dataset, "algo": "iql", "preset": "tutorial",
              "protocol": {"steps": args.steps, "eval_every": 0, "final_episodes": args.final_episodes,
                           "stacked_seeds": True},
              "betas": args.betas, "expectiles": args.expectiles, "seeds": args.seeds, "cells": grid,
              "comparisons": comparisons(grid), "runs": rows, "bench_seconds": time.perf_counter() - t0,
              "load_average_start": load_start, "load_average_end": os.getloadavg(), "versions": versions(),
              "command": "python bench/bench_pen_sweep.py " + " ".join(sys.argv[1:] if argv is None else argv)}
    write_record(args.json, record)
    for label, c in grid.items():
        print(f"{label:<26} {c['mean']:6.1f} +- {c['std']:4.1f} (n={c['n']}: "
              f"{', '.join(f'{v:.1f}' for v in c['values'])}); best quarter's weight share {c['top_weight_share']:.2f}")
    print(f"record: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
