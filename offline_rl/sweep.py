"""Seeds and settings over every core, or over a Ray cluster: `offline-rl sweep` and `train --seeds`.

    offline-rl sweep cql --dataset cartpole/mixed-v0 --seeds 0-4 --set cql_alpha=0,1,5 --steps 3000
    offline-rl sweep iql --dataset D4RL/pen/human-v2 --seeds 0-2 --set expectile=0.7,0.9 --executor ray \\
        --ray-address auto

Every combination of the seeds and the `--set FIELD=V1,V2,...` values is one ordinary `offline-rl train`
run (the same command, the same run folder: `offline-rl evaluate` works on each), written to
`OUT/<setting>/seed_N/`. The runs go to local worker processes with one torch thread each
(`offline_rl.parallel.run_parallel`; `--workers` defaults to the core count) or, with `--executor ray`, to
Ray tasks. A run's result depends only on its command, not on where it ran: a sweep repeats the runs started
one by one, and the Ray executor gives the same `sweep.json` as the local one. With `--stack`, the seeds of
one setting train together in one process (`offline_rl.stacked`: K seeds for less than K times the cost of
one; equal to the single runs to float round-off rather than bit for bit).

What a sweep writes in OUT:
- `sweep.json`: the command's settings, every run's final return (and D4RL-normalized score), and per
  setting their mean +- std over seeds (std over seeds, ddof 0); nothing in it depends on timing or on the
  executor, so two sweeps of one command give the same file;
- `sweep.csv`: one row per setting (mean +- std, and each seed's value);
- `sweep.png`: the final return per setting, a point per seed, the mean +- std beside them;
- `sweep_timing.json`: executor, workers, wall time, each run's train steps/s, load averages.

Every job is a `offline_rl.runs.RunConfig` (with `--stack`, a RunConfig and its seeds), run by
`runs.train_run` or `runs.train_seeds`. `train_seeds` is also what `offline-rl train ALGO ... --seeds 0,1,2,3`
runs: the seeds stacked in one process where the algorithm allows it (naive DQN, CQL, IQL and BC without dropout; see
`offline_rl.stacked.why_not_stackable`), otherwise one `train` after another; `DIR/seed_N/` run folders
and a `DIR/summary.json` with the per-seed results, their mean +- std and `train_seed_steps_per_s`
(seeds x steps per second of training).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import itertools
import json
import os
import re
import shutil
import sys
import tempfile
import time
from pathlib import Path
from typing import Any, Sequence

import numpy as np

from offline_rl import runs, train_log
from offline_rl.arguments import LOOP_OPTIONS, DefaultsHelpFormatter, add_loop_options, int_at_least
from offline_rl.runs import RunConfig, aggregate
from offline_rl.utils import TeeStream, atomic_write_bytes, prepare_out_dir, versions, write_json

# `offline-rl --help` imports this module (for the sweep command's parser), so what imports torch (algos, data,
# parallel, training) or matplotlib (plotting) is imported inside the functions that run or plot a sweep.

# ---------------------------------------------------------------------- parsing the command line


def parse_seeds(text: str | Sequence[int]) -> list[int]:
    """"0,1,2,3", "0-4" (inclusive: five seeds) or "0-2,7" -> a list of distinct seeds, in order."""
    if not isinstance(text, str):
        return [int(s) for s in text]
    seeds: list[int] = []
    for part in text.replace(" ", "").split(","):
        m = re.fullmatch(r"(\d+)-(\d+)", part)
        if m:
            lo, hi = int(m.group(1)), int(m.group(2))
            if hi < lo:
                raise ValueError(f"--seeds: '{part}' is an empty range (write low-high, e.g. 0-4)")
            seeds += range(lo, hi + 1)
        elif re.fullmatch(r"\d+", part):
            seeds.append(int(part))
        else:
            raise ValueError(f"--seeds expects seeds like 0,1,2 or 0-4, got '{text}'")
    if len(set(seeds)) != len(seeds):
        raise ValueError(f"--seeds lists a seed twice: '{text}'")
    return seeds


def seeds_option(text: str) -> str:
    """An argparse type for `--seeds`: the text as given, once `parse_seeds` has read it (a bad one is a usage
    error while parsing, before anything runs)."""
    try:
        parse_seeds(text)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e).removeprefix("--seeds: ").removeprefix("--seeds ")) from None
    return text


def split_values(text: str) -> list[str]:
    """Split "V1,V2,..." at the commas outside brackets: "[64,64],[256,256]" -> ["[64,64]", "[256,256]"]."""
    out, depth, cur = [], 0, ""
    for ch in text:
        depth += ch in "[{(" and 1 or 0
        depth -= ch in "]})" and 1 or 0
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    if any(v.strip() == "" for v in out):
        raise ValueError(f"--set: an empty value in '{text}'")
    return [v.strip() for v in out]


def parse_grid(items: Sequence[str]) -> dict[str, list[str]]:
    """`--set cql_alpha=0,1,5 --set hidden=[64,64]` -> {"cql_alpha": ["0", "1", "5"], "hidden": ["[64,64]"]}.

    Values stay text here; each run's `train --set FIELD=VALUE` reads them (as JSON, else as a string).
    """
    grid: dict[str, list[str]] = {}
    for item in items:
        key, sep, raw = item.partition("=")
        key = key.strip().replace("-", "_")
        if not sep or not key or not raw:
            raise ValueError(f"--set expects FIELD=V1,V2,... (a config field and its values), got '{item}'")
        if key in grid:
            raise ValueError(f"--set {key} is given twice; list all its values in one --set {key}=V1,V2")
        grid[key] = split_values(raw)
    return grid


def _value(raw: str) -> Any:
    try:
        return json.loads(raw)
    except json.JSONDecodeError:
        return raw


def _text(v: Any) -> str:
    return "x".join(str(x) for x in v) if isinstance(v, list) else str(v)


def _label(setting: dict[str, str]) -> str:
    """A folder name for a setting: "cql_alpha=1,hidden=64x64"."""
    parts = [f"{k}={_text(_value(raw))}" for k, raw in setting.items()]
    return re.sub(r"[^A-Za-z0-9._=,+-]", "_", ",".join(parts))


# ---------------------------------------------------------------------- one job, anywhere
def _run_captured(run, target: Path, pack: bool) -> dict[str, Any]:
    """Call `run()` (-> a RunResult or SeedsResult) with stderr teed; {"rc", "error"} and, with `pack`,
    `target`'s files. A run that cannot start or whose data is missing fails its job, not the sweep."""
    err = TeeStream(sys.stderr, max_parts=400)
    old_err, sys.stderr = sys.stderr, err
    try:
        rc = 0 if run().ok else 1
    except (ValueError, FileExistsError, FileNotFoundError) as e:  # RunSetupError, DatasetNotFoundError
        print(f"offline-rl: error: {e}", file=sys.stderr)
        rc = 1
    finally:
        sys.stderr = old_err
    res: dict[str, Any] = {"rc": rc, "error": None if rc == 0 else err.tail()}
    if pack:
        res["files"] = _pack(target)
        shutil.rmtree(target, ignore_errors=True)
    return res


def run_job(config: RunConfig, pack: bool = False) -> dict[str, Any]:
    """One sweep job: `runs.train_run(config)` in this process.

    Returns {"rc", "error"} (the last lines the run wrote to stderr, when it failed) and, with `pack`
    (Ray tasks, which may run on another machine), the run folder's files as {relative path: bytes}: the
    run trains into a temporary folder here and the driver writes the files into `config.out` on its side.
    """
    target = Path(tempfile.mkdtemp(prefix="offline_rl_run_")) if pack else config.run_dir()
    return _run_captured(lambda: runs.train_run(dataclasses.replace(config, out=str(target))), target, pack)


def seeds_job(config: RunConfig, seeds: list[int], pack: bool = False) -> dict[str, Any]:
    """The seeds of one setting trained together (`runs.train_seeds`): what a `sweep --stack` job runs."""
    target = Path(tempfile.mkdtemp(prefix="offline_rl_seeds_")) if pack else Path(config.out)
    return _run_captured(lambda: runs.train_seeds(dataclasses.replace(config, out=str(target)), seeds), target, pack)


def _pack(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def _unpack(files: dict[str, bytes], folder: Path) -> None:
    for rel, data in files.items():
        atomic_write_bytes(folder / rel, data)


# ---------------------------------------------------------------------- offline-rl sweep
def _run_config(args: argparse.Namespace, setting: dict[str, str], seed: int | None, out: Path) -> RunConfig:
    """The run of one (setting, seed) of the sweep (`seed` None: a stacked job's seeds come apart)."""
    return RunConfig(algo=args.algo, dataset=args.dataset, out=str(out), seed=seed or 0, preset=args.preset,
                     overrides={k: _value(raw) for k, raw in setting.items()}, batch=args.batch,
                     minari_path=args.minari_path, device=args.device, compile=args.compile, overwrite=args.overwrite,
                     **{name: getattr(args, name) for name in LOOP_OPTIONS})


def _check_settings(args, settings: list[dict[str, str]]) -> None:
    """Build one agent per setting before any run starts: an unknown field or a bad value fails here."""
    from offline_rl import algos
    from offline_rl.data import DatasetNotFoundError, DatasetSpec, OfflineDataset

    algo = algos.get_algo(args.algo)
    try:
        # Locally, download here once (not in every run at the same time); a Ray cluster's nodes fetch their own.
        ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path,
                                        download=args.executor == "local")
    except DatasetNotFoundError:
        if args.executor == "ray":  # the cluster's nodes may hold data this machine does not
            print(f"note: {args.dataset} is not on this machine; the settings are checked by the runs themselves")
            return
        raise
    spec = DatasetSpec.from_dataset(ds)
    for setting in settings:
        overrides = {"batch_size": args.batch} if args.batch else {}
        overrides.update({k: _value(raw) for k, raw in setting.items()})
        try:
            algo.make_agent(spec, device="cpu", preset=args.preset, dataset=ds, **overrides)
        except (TypeError, ValueError) as e:
            raise ValueError(f"setting {_label(setting)}: {e}") from None


def cmd_sweep(args: argparse.Namespace) -> int:
    """`offline-rl sweep`: every (setting, seed) combination, then sweep.json / sweep.csv / sweep.png."""
    from offline_rl.parallel import default_workers, run_parallel

    seeds = parse_seeds(args.seeds)
    grid = parse_grid(args.set)
    settings = [dict(zip(grid, combo)) for combo in itertools.product(*grid.values())] if grid else [{}]
    if args.tensorboard and not train_log.tensorboard_available():
        raise ValueError(train_log.TENSORBOARD_MISSING)
    out = Path(args.out or Path("runs") / f"sweep_{args.algo}_{args.dataset.replace('/', '_')}")
    if out.exists() and any(out.iterdir()) and not (args.overwrite or args.resume):
        raise FileExistsError(f"{out} already holds a sweep; pass --overwrite to replace it, --resume to keep its "
                              "finished runs and train the rest, or choose another --out")
    prepare_out_dir(out, overwrite=args.overwrite and not args.resume, resume=True)
    args.run_dir = str(out)  # the folder a Ctrl-C message names (cli.interrupted_message)
    _check_settings(args, settings)
    workers = args.workers or default_workers()
    pack = args.executor == "ray"
    rows: list[dict[str, Any]] = []  # one per (setting, seed), in a fixed order
    jobs, job_rows = [], []
    for setting in settings:
        sdir = out / _label(setting) if grid else out
        todo = []
        for s in seeds:
            row = {"setting": {k: _value(v) for k, v in setting.items()}, "label": _label(setting) if grid else "",
                   "seed": s, "dir": str((sdir / f"seed_{s}").relative_to(out))}
            rows.append(row)
            if not (args.resume and (out / row["dir"] / "summary.json").exists()):
                todo.append((s, row))
        if not todo:
            continue
        if args.stack:
            jobs.append({"config": _run_config(args, setting, None, sdir), "seeds": [s for s, _ in todo],
                         "pack": pack})
            job_rows.append([r for _, r in todo])
        else:
            for s, row in todo:  # with --resume, a run stopped before its summary.json trains again from step 0
                config = _run_config(args, setting, s, out / row["dir"])
                config.overwrite = config.overwrite or (args.resume and (out / row["dir"]).exists())
                jobs.append({"config": config, "pack": pack})
                job_rows.append([row])
    print(f"sweep: {len(settings)} setting(s) x {len(seeds)} seed(s) = {len(rows)} runs of {args.algo} on "
          f"{args.dataset} ({len(rows) - sum(map(len, job_rows))} already done); {len(jobs)} job(s) on "
          f"{'Ray' if pack else f'{min(workers, max(len(jobs), 1))} local worker(s)'}" +
          (", seeds stacked per setting" if args.stack else ""), flush=True)
    t0, load_start = time.perf_counter(), os.getloadavg()
    fn = seeds_job if args.stack else run_job
    results = run_parallel(fn, jobs, workers=workers, executor=args.executor, ray_address=args.ray_address,
                           desc="sweep") if jobs else []
    wall = time.perf_counter() - t0
    for job, res, job_row in zip(jobs, results, job_rows):
        if pack:
            _unpack(res.pop("files"), Path(job["config"].out))
        for row in job_row:
            row["_job"] = res
    timing_runs = []
    for row in rows:
        res = row.pop("_job", None)
        folder = out / row["dir"]
        summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").exists() else None
        if summary is not None:
            row.update({"status": "ok", "final_return_mean": summary.get("final_return_mean"),
                        "final_return_std": summary.get("final_return_std"),
                        "final_normalized_score": summary.get("final_normalized_score")})
            timing_runs.append({"dir": row["dir"], "train_steps_per_s": summary.get("train_steps_per_s"),
                                "train_seconds": summary.get("train_seconds")})
        else:
            row.update({"status": "failed", "final_return_mean": None, "final_return_std": None,
                        "final_normalized_score": None,
                        "error": (res or {}).get("error") or "no summary.json (the run failed or diverged)"})
    record = sweep_record(args, seeds, grid, settings, rows)
    write_json(out / "sweep.json", record)
    write_csv(out / "sweep.csv", record)
    plot_sweep(out / "sweep.png", record)
    write_json(out / "sweep_timing.json", {
        "executor": args.executor, "ray_address": args.ray_address, "workers": workers, "stack": args.stack,
        "jobs": len(jobs), "wall_seconds": wall, "load_average_start": load_start, "load_average_end": os.getloadavg(),
        "runs": timing_runs, "versions": versions()})
    _print_table(record)
    failed = [r for r in rows if r["status"] != "ok"]
    for r in failed:
        print(f"  {r['dir']}: {r['error']}", file=sys.stderr)
    print(f"sweep.json, sweep.csv, sweep.png in {out}")
    return 1 if failed else 0


def sweep_record(args, seeds: list[int], grid: dict[str, list[str]], settings: list[dict[str, str]],
                 rows: list[dict]) -> dict[str, Any]:
    """sweep.json: the command, every run, and per setting mean +- std over seeds (nothing timing-dependent)."""
    per_setting = []
    for setting in settings:
        label = _label(setting) if grid else ""
        mine = [r for r in rows if r["label"] == label]
        ok = [r for r in mine if r["status"] == "ok"]
        per_setting.append({"label": label or "default", "setting": {k: _value(v) for k, v in setting.items()},
                            "seeds": [r["seed"] for r in mine], "n_ok": len(ok),
                            "final_return": aggregate([r["final_return_mean"] for r in ok]),
                            "final_normalized": aggregate([r["final_normalized_score"] for r in ok])})
    return {"algo": args.algo, "dataset": args.dataset, "seeds": seeds,
            "grid": {k: [_value(v) for v in vs] for k, vs in grid.items()}, "preset": args.preset,
            "train": {k: getattr(args, k) for k in ("steps", "eval_every", "eval_episodes", "final_episodes",
                                                    "batch", "log_every", "checkpoint_every", "max_abs_q")},
            "stack": bool(args.stack), "compile": bool(args.compile), "settings": per_setting, "runs": rows}


def write_csv(path: Path, record: dict) -> None:
    fields = list(record["grid"])
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["setting", *fields, "n_seeds", "n_ok", "final_return_mean", "final_return_std",
                    "final_normalized_mean", "final_normalized_std", "final_return_per_seed"])
        for s in record["settings"]:
            fr, fn = s["final_return"] or {}, s["final_normalized"] or {}
            per_seed = {r["seed"]: r["final_return_mean"] for r in record["runs"]
                        if r["label"] == (s["label"] if fields else "")}
            w.writerow([s["label"], *[json.dumps(s["setting"][k]) for k in fields], len(s["seeds"]), s["n_ok"],
                        fr.get("mean"), fr.get("std"), fn.get("mean"), fn.get("std"),
                        ";".join(f"{seed}:{v}" for seed, v in per_seed.items())])


def plot_sweep(path: Path, record: dict) -> None:
    """The final return (normalized when the data has reference scores) per setting, a point per seed."""
    from offline_rl import plotting

    use_norm = any(r["final_normalized_score"] is not None for r in record["runs"])
    key = "final_normalized_score" if use_norm else "final_return_mean"
    settings = record["settings"]
    fig, ax = plotting.new_figure(width=max(5.0, 1.2 * len(settings) + 2.5))
    rng = np.random.default_rng(0)
    for i, s in enumerate(settings):
        label = s["label"] if record["grid"] else ""
        vals = [r[key] for r in record["runs"] if r["label"] == label and r[key] is not None]
        if not vals:
            continue
        x = i + rng.uniform(-0.12, 0.12, len(vals))
        ax.scatter(x, vals, s=18, color="C0", alpha=0.8, label="one seed" if i == 0 else None, zorder=3)
        ax.errorbar([i + 0.3], [np.mean(vals)], yerr=[np.std(vals)], fmt="o", color="C3", capsize=4,
                    label="mean +- std over seeds" if i == 0 else None, zorder=4)
    # Tick labels name the fields that vary (one per line); the fixed ones go into the title.
    varying = [k for k, vs in record["grid"].items() if len(vs) > 1]
    fixed = [f"{k}={_text(vs[0])}" for k, vs in record["grid"].items() if len(vs) == 1]
    ticks = ["\n".join(f"{k}={_text(s['setting'][k])}" for k in varying) or "default" for s in settings]
    ax.set_xticks(range(len(settings)))
    ax.set_xticklabels(ticks, rotation=30 if len(settings) > 6 else 0, ha="right" if len(settings) > 6 else "center",
                       fontsize=8)
    ax.set_xlim(-0.6, len(settings) - 0.4)
    ax.set_xlabel("setting")
    ax.set_ylabel("final normalized score" if use_norm else "final return")
    ax.set_title(f"{record['algo']} on {record['dataset']}: {len(record['seeds'])} seeds per setting" +
                 (f"\n({', '.join(fixed)})" if fixed else ""), fontsize=9)
    ax.grid(axis="y", alpha=0.3)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0)
    plotting.save(fig, path)


def _print_table(record: dict) -> None:
    print(f"\n{'setting':<32} {'seeds ok':>8} {'final return':>22} {'normalized':>18}")
    for s in record["settings"]:
        fr, fn = s["final_return"], s["final_normalized"]
        r = f"{fr['mean']:.1f} +- {fr['std']:.1f}" if fr else "-"
        n = f"{fn['mean']:.1f} +- {fn['std']:.1f}" if fn else "-"
        print(f"{s['label']:<32} {s['n_ok']:>4}/{len(s['seeds']):<3} {r:>22} {n:>18}")


class _SweepHelpFormatter(argparse.RawDescriptionHelpFormatter, DefaultsHelpFormatter):
    """The module docstring as written, and each option's default."""


def add_parser(sub) -> None:
    """The `sweep` subcommand (cli.build_parser calls this when the module exists)."""
    s = sub.add_parser("sweep", help="train every combination of seeds and settings over every core (or Ray)",
                       description=__doc__, formatter_class=_SweepHelpFormatter)
    s.add_argument("algo", help="naive-dqn, cql, iql, bc or dt")
    s.add_argument("--dataset", required=True, help="Minari dataset id")
    s.add_argument("--seeds", type=seeds_option, default="0-4", help="seeds: 0,1,2 or 0-4 (inclusive; default 0-4)")
    s.add_argument("--set", action="append", default=[], metavar="FIELD=V1,V2,...",
                   help="a config field and the values to sweep (repeatable: every combination runs); "
                        "lists in brackets, e.g. --set hidden=[64,64],[256,256]")
    s.add_argument("--workers", type=int_at_least(1), default=None,
                   help="local processes (default: the number of cores)")
    s.add_argument("--out", default=None, help="sweep folder (default runs/sweep_<algo>_<dataset>)")
    s.add_argument("--executor", default="local", choices=["local", "ray"],
                   help="local processes (default) or Ray tasks (pip install -e '.[ray]')")
    s.add_argument("--ray-address", default=None,
                   help="the Ray cluster to run on (e.g. auto, or ray://HEAD:10001); default: a local Ray instance")
    s.add_argument("--stack", action="store_true",
                   help="train the seeds of each setting together in one process (offline_rl.stacked)")
    s.add_argument("--compile", action="store_true", help="torch.compile each run's training step")
    add_loop_options(s, steps_default=RunConfig.steps)  # --steps --batch ... --tensorboard: as `train` has them
    s.add_argument("--preset", default=None, help="named hyper-parameter preset of the algorithm")
    s.add_argument("--minari-path", default=None, help="a folder of Minari datasets (default MINARI_DATASETS_PATH)")
    s.add_argument("--device", default=None, help="cpu or cuda (default: cuda when available)")
    s.add_argument("--overwrite", action="store_true", help="replace an earlier sweep in --out")
    s.add_argument("--resume", action="store_true", help="keep the finished runs in --out, train the others")
    s.set_defaults(fn=cmd_sweep)


__all__ = ["add_parser", "cmd_sweep", "parse_grid", "parse_seeds", "run_job", "seeds_job", "seeds_option"]
