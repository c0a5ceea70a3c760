"""Runs for a record: train a run folder once (or reuse it), read it back as one row of the record, and
write and read the record (the pen's `bench/results/pen_*.json`, lesson 5's tables).

A run here *is* the documented command `offline-rl train ALGO --dataset D ...`: `train_run` calls
`offline_rl.runs.train_run`, which the command calls too, so a lesson, a benchmark and a user typing the
command train exactly the same thing. What this module adds is the cache of finished runs a record is built
from: a folder that already holds the run (same dataset, preset, budget, seed, evaluation protocol and config
overrides) is read back, one that holds a checkpoint of it is resumed. `train_run` is a module-level job for
`offline_rl.parallel.run_parallel`: seeds spread over the cores.

- `run_config` / `train_argv`: one run's `RunConfig` and its `offline-rl train` command (the pen's
  `PROTOCOL` by default: 50k iterations, 20 evaluation episodes every 1,000, 100 final episodes);
- `train_run`: train (or reuse, or resume) one run, return its `record_row`;
- `record_row`: the numbers of one run, read from its folder's summary.json (never typed in);
- `select`, `merge_seeds`, `select_all`: a record's rows of one setting.

Torch-free at import (`runs` loads torch when it trains), like `offline_rl.pen_protocol`.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path
from typing import Any, Sequence

from offline_rl import runs
from offline_rl.pen_protocol import PROTOCOL
from offline_rl.runs import RunConfig


# ---------------------------------------------------------------------- one run = one `offline-rl train`
def run_config(algo: str, dataset: str, out: str | os.PathLike, seed: int = 0, preset: str | None = None,
               minari_path: str | os.PathLike | None = None, steps: int = PROTOCOL["steps"],
               eval_every: int = PROTOCOL["eval_every"], eval_episodes: int = PROTOCOL["eval_episodes"],
               final_episodes: int = PROTOCOL["final_episodes"], overrides: dict[str, Any] | None = None,
               device: str = "cpu", checkpoint_every: int = 5000, holdout: float = 0.0) -> RunConfig:
    """One run of the lesson (what `train_run` trains; `.argv()` is the `offline-rl train` command of it)."""
    return RunConfig(algo, dataset, out=str(out), steps=steps, seed=seed, preset=preset, overrides=overrides or {},
                     minari_path=minari_path, eval_every=eval_every, eval_episodes=eval_episodes,
                     final_episodes=final_episodes, device=device, checkpoint_every=min(checkpoint_every, steps),
                     holdout=holdout)


def train_argv(*args: Any, **kwargs: Any) -> list[str]:
    """The `offline-rl train` arguments of one run (`run_config(...).argv()`: what the record shows)."""
    return run_config(*args, **kwargs).argv()


def _same_run(run_args: dict, argv_args: dict) -> bool:
    """Whether a folder's recorded options (run.json's "args", summary.json's "run_args") are the wanted run's."""
    keys = ("dataset", "preset", "steps", "seed", "eval_every", "eval_episodes", "final_episodes")
    return (all(run_args.get(k) == argv_args.get(k) for k in keys)
            and run_args.get("holdout", 0.0) == argv_args.get("holdout", 0.0))  # older run.json: none held out


def train_run(algo: str, dataset: str, out: str, seed: int = 0, preset: str | None = None,
              minari_path: str | None = None, steps: int = PROTOCOL["steps"], eval_every: int = PROTOCOL["eval_every"],
              eval_episodes: int = PROTOCOL["eval_episodes"], final_episodes: int = PROTOCOL["final_episodes"],
              overrides: dict[str, Any] | None = None, device: str = "cpu", reuse: bool = True,
              holdout: float = 0.0) -> dict[str, Any]:
    """Train one run (`offline_rl.runs.train_run`, what `offline-rl train` runs) into `out` and return its
    `record_row`.

    With `reuse`, a folder that already holds this run's summary.json (same dataset, preset, steps, seed,
    evaluation protocol and config overrides) is not retrained, and one that holds a checkpoint of it is
    resumed (`runs.resume`, which ends with the parameters of an uninterrupted run); anything else is
    overwritten. A module-level function, so `run_parallel` can run it in a worker process.
    """
    out_path = Path(out)
    config = run_config(algo, dataset, out, seed, preset, minari_path, steps, eval_every, eval_episodes,
                        final_episodes, overrides, device, holdout=holdout)
    config.overwrite = True
    wanted = {"dataset": dataset, "preset": preset, "steps": steps, "seed": seed, "eval_every": eval_every,
              "eval_episodes": eval_episodes, "final_episodes": final_episodes, "holdout": holdout}
    summary, run_file = out_path / "summary.json", out_path / "run.json"
    done = False
    if reuse and summary.exists():
        s = json.loads(summary.read_text())
        done = _same_run(s.get("run_args", {}), wanted) and _overrides_hold(s.get("config", {}), overrides)
    t0 = time.perf_counter()
    if not done:
        resumable = False
        if reuse and run_file.exists() and (out_path / "checkpoint.pt").exists():
            r = json.loads(run_file.read_text())
            resumable = _same_run(r.get("args", {}), wanted) and _overrides_hold(r.get("config", {}), overrides)
        try:
            result = runs.resume(out_path, device=device) if resumable else runs.train_run(config)
        except Exception as e:  # noqa: BLE001 - after summary.json only the curves' PNG is left to write
            s = json.loads(summary.read_text()) if summary.exists() else {}
            if not (s and _same_run(s.get("run_args", {}), wanted) and _overrides_hold(s.get("config", {}), overrides)):
                raise
            print(f"warning: {out_path}: the run finished (summary.json written) but then raised "
                  f"{type(e).__name__}: {e}")
        else:
            if not result.ok:
                raise RuntimeError(f"offline-rl {' '.join(config.argv())} diverged: {result.diverged}")
        (out_path / "wall.json").write_text(json.dumps({"wall_seconds": time.perf_counter() - t0,
                                                        "load_average": os.getloadavg()}))
    return record_row(out_path, algo, preset, overrides)


def _overrides_hold(config: dict, overrides: dict | None) -> bool:
    """Whether a folder's agent config holds every wanted override (a tuple and its JSON list count as equal)."""
    def same(a: Any, b: Any) -> bool:
        return list(a) == list(b) if isinstance(a, (list, tuple)) else a == b

    return all(k in config and same(config[k], v) for k, v in (overrides or {}).items())


def record_row(run_dir: str | os.PathLike, algo: str, preset: str | None = None,
               overrides: dict[str, Any] | None = None) -> dict[str, Any]:
    """One run of the record, read from its folder's summary.json (never typed in)."""
    run_dir = Path(run_dir)
    s = json.loads((run_dir / "summary.json").read_text())
    evals = s["curves"].get("eval_normalized_mean") or []
    wall_file = run_dir / "wall.json"
    row = {"algo": algo, "preset": preset, "overrides": dict(overrides or {}), "seed": s["seed"],
           "final_normalized_score": s["final_normalized_score"], "final_return_mean": s["final_return_mean"],
           "best_eval_normalized": max(evals) if evals else None, "train_seconds": s["train_seconds"],
           "steps": s["steps"],
           # beyond the record's required fields:
           "final_return_std": s["final_return_std"], "final_normalized_std": s.get("final_normalized_std"),
           "final_episodes": s["final_episodes"], "max_episode_steps": s["max_episode_steps"],
           "train_steps_per_s": s["train_steps_per_s"], "eval_episodes_per_s": s["eval_episodes_per_s"],
           "q_mean_final": (s["curves"]["metrics"].get("q_mean") or [None])[-1],
           "wall_seconds": json.loads(wall_file.read_text())["wall_seconds"] if wall_file.exists() else None,
           "dir": str(run_dir)}
    if s.get("holdout"):  # trained with episodes held out (`train --holdout`): the split and the lowest loss
        row["holdout"] = {k: v for k, v in s["holdout"].items() if k != "heldout_episodes"}
        curves = s["curves"]["metrics"]
        row["heldout_curve"] = {"steps": s["curves"]["steps"],
                                **{k: v for k, v in curves.items() if k.startswith(("heldout_", "loss"))}}
    return row


def load_agent(run_dir: str | os.PathLike, device: str = "cpu"):
    """The trained agent of a run folder (and its DatasetSpec): what `offline-rl evaluate` loads."""
    agent, spec, _ = runs.load_run(run_dir, device)
    return agent, spec


# ---------------------------------------------------------------------- a record's rows
def select(rows: Sequence[dict], algo: str, overrides: dict | None = None, steps: int | None = None) -> list[dict]:
    """The rows of one setting (algorithm, config overrides, budget), sorted by seed, one per seed."""
    out = {}
    for r in rows:
        if r["algo"] == algo and (r.get("overrides") or {}) == (overrides or {}) and (steps is None
                                                                                     or r["steps"] == steps):
            out[r["seed"]] = r
    return [out[s] for s in sorted(out)]


def merge_seeds(here: Sequence[dict], record_rows: Sequence[dict], algo: str, overrides: dict | None, steps: int,
                joins: bool) -> tuple[list[dict], list[int]]:
    """The seeds of one setting (algorithm, config overrides) at `steps` iterations, for a table over seeds:
    the rows trained `here` when they ran the table's protocol (`joins`), plus the record's rows of the seeds
    not trained here. Returns (the rows sorted by seed, the seeds read from the record)."""
    mine = {r["seed"]: r for r in select(here, algo, overrides, steps=steps)} if joins else {}
    read = []
    for r in select(record_rows, algo, overrides, steps=steps):
        if r["seed"] not in mine:
            mine[r["seed"]] = r
            read.append(r["seed"])
    return [mine[s] for s in sorted(mine)], read


def select_all(rows: Sequence[dict], algo: str, steps: int | None = None) -> list[dict]:
    """Every row of `algo` (any config overrides, any seed) at `steps`."""
    return [r for r in rows if r["algo"] == algo and (steps is None or r["steps"] == steps)]


__all__ = ["load_agent", "merge_seeds", "record_row", "run_config", "select", "select_all", "train_argv", "train_run"]
