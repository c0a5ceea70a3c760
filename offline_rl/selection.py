"""Choosing among trained runs without the environment: `offline-rl select RUN [RUN ...] --dataset ID`.

    from offline_rl.selection import select_runs
    from offline_rl.ope import FQEConfig

    result = select_runs(["runs/bc", "runs/iql"], "robot/log-v0", fqe=FQEConfig(steps=5000))
    result.ranked[0]["run"]            # the pick: the highest FQE estimate
    result.write("selection.json")     # the table, each run's estimate and interval; no absolute path inside

For each run folder (`offline_rl.runs.load_run`), fitted Q evaluation (`offline_rl.ope.fit_fqe`) learns
Q^pi of the run's greedy policy pi (`offline_rl.ope.policy_from_agent`) from the log alone, and estimates its
value at the log's initial states, V^pi(s0) = mean over episodes of sum_a pi(a | s0) Q^pi(s0, a), with a 95%
bootstrap interval over episodes. The runs are ranked by that estimate.

Which episodes: where every run held out episodes (`train --holdout F`), the episodes that none of them trained
on (the intersection of their held-out sets), so the estimate does not read the episodes a policy was fitted to;
otherwise all of the log. Every run must have been trained on the named dataset, with its observation and action
spaces: a run of another dataset is refused (`SelectionError`), because its policy is not a candidate for this
log's task. A Decision Transformer acts on the episode so far, not on the observation alone: its policy is read
along the log's own histories (`offline_rl.ope.DTLogPolicy`: its action at every logged state given the logged
context, returns-to-go from its target return), which makes FQE an approximation for it (the DT's own trajectories
make other histories; lesson 7 measures how far off it is), and the table says so.

FQE's interval covers which start states the log holds, not the error of the fitted Q: two runs whose intervals
overlap are not told apart by it, and the table says so. An estimate outside every value the rewards allow
(`OfflineDataset.value_bounds`) comes from a fit that has not settled or extrapolates to actions the log never
took: such runs rank below every run with a possible estimate, and a fit whose TD loss stops being finite ranks
last with no estimate. Check the pick online where you can.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from offline_rl.data import OfflineDataset
from offline_rl.ope import DTLogPolicy, FQEConfig, fit_fqe, policy_from_agent
from offline_rl.ope.fqe import PEN_FQE
from offline_rl.runs import RunSetupError, load_run, read_run
from offline_rl.utils import read_json, write_record


class SelectionError(ValueError):
    """Runs that cannot be compared on the named log (another dataset, other spaces, no checkpoint, a DT);
    raised before any fit. `offline-rl select` reports it as a usage error (exit status 2)."""


@dataclass
class Selection:
    """`select_runs`' result: the runs ranked by their FQE estimate (best first), the episodes it used."""

    dataset: str
    ranked: list[dict[str, Any]]
    episodes: dict[str, Any]
    fqe: dict[str, Any]
    behaviour_value: float  # the log's own mean discounted return from its initial states, for scale
    seconds: float
    value_bounds: dict[str, float] = field(default_factory=dict)  # `OfflineDataset.value_bounds` of the episodes
    notes: list[str] = field(default_factory=list)

    def record(self, folder: str | Path | None = None) -> dict[str, Any]:
        """selection.json: run folders relative to `folder` (where the file goes), no absolute path."""
        rows = [{**row, "run": _relative(row["run"], folder)} for row in self.ranked]
        return {"dataset": self.dataset, "ranked": rows, "pick": rows[0]["run"] if rows else None,
                "episodes": self.episodes, "fqe": self.fqe, "behaviour_value": self.behaviour_value,
                "seconds": self.seconds, "notes": self.notes, "value_bounds": self.value_bounds,
                "estimate": "FQE: mean over the evaluation episodes of V^pi(s0) = sum_a pi(a|s0) Q^pi(s0, a) "
                            "(continuous: Q^pi(s0, pi(s0))), discounted by gamma; 95% bootstrap over episodes"}

    def write(self, path: str | Path) -> Path:
        """Write selection.json to `path` (`utils.write_record`: every path portable)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        write_record(path, self.record(path.parent))
        return path


def _relative(run: str, folder: str | Path | None) -> str:
    """A run folder as selection.json names it: relative to `folder` (else to the current folder)."""
    base = Path(folder) if folder is not None else Path.cwd()
    try:
        return Path(os.path.relpath(Path(run).resolve(), base.resolve())).as_posix()
    except ValueError:  # another drive (Windows): the folder's own name
        return Path(run).name


def check_runs(run_dirs: Sequence[str | Path], dataset_id: str, dataset: OfflineDataset) -> list[dict[str, Any]]:
    """run.json of each run folder, after checking that it can be compared on `dataset` (its id
    `dataset_id`): trained on that dataset id, with its observation size and action space, finished (a
    checkpoint). SelectionError naming the run and the fix otherwise."""
    if not run_dirs:
        raise SelectionError("select needs at least one run folder (the --out of `offline-rl train`)")
    seen, runs = set(), []
    for run_dir in run_dirs:
        key = Path(run_dir).resolve()
        if key in seen:
            raise SelectionError(f"{run_dir} is named twice; name each run once")
        seen.add(key)
        try:
            run = read_run(run_dir)
        except RunSetupError as e:
            raise SelectionError(str(e)) from None
        trained_on, spec = run["args"]["dataset"], run["spec"]
        if trained_on != dataset_id:
            raise SelectionError(f"{run_dir} was trained on {trained_on}, not {dataset_id}: select compares runs on "
                                 f"the log they were trained on; leave it out, or select with --dataset {trained_on}")
        if spec["obs_dim"] != dataset.obs_dim:
            raise SelectionError(f"{run_dir} takes observations of {spec['obs_dim']} numbers, {dataset_id} here has "
                                 f"{dataset.obs_dim}: it was trained on another version of this dataset; retrain it "
                                 "on this one, or point --minari-path at the one it was trained on")
        if bool(spec["discrete"]) != dataset.discrete or (
                dataset.discrete and spec["n_actions"] != dataset.n_actions) or (
                not dataset.discrete and spec["action_dim"] != dataset.action_dim):
            ours = f"{dataset.n_actions} discrete" if dataset.discrete else f"{dataset.action_dim} continuous"
            theirs = f"{spec['n_actions']} discrete" if spec["discrete"] else f"{spec['action_dim']} continuous"
            raise SelectionError(f"{run_dir} acts with {theirs} actions, {dataset_id} here has {ours}: retrain it on "
                                 "this dataset")
        if not (Path(run_dir) / "checkpoint.pt").is_file():
            raise SelectionError(f"{run_dir} holds no checkpoint.pt (it stopped before its first step): train it "
                                 f"first, `offline-rl train --resume {run_dir}`")
        runs.append(run)
    return runs


def evaluation_episodes(runs: Sequence[dict[str, Any]], dataset: OfflineDataset) -> tuple[OfflineDataset, dict]:
    """The episodes FQE is fitted and evaluated on: those every run held out (`train --holdout F`, the split
    `OfflineDataset.split_episodes(F, seed)` redrawn from run.json), when every run held some out and they
    share at least one; else all of them. (dataset part, its record)."""
    held_sets = []
    for run in runs:
        fraction = run["args"].get("holdout") or 0.0
        if not fraction:
            held_sets = None
            break
        _, held = dataset.split_episodes(fraction, seed=run["args"]["seed"])
        held_sets.append(set(held.metadata["holdout"]["heldout_episodes"]))
    common = sorted(set.intersection(*held_sets)) if held_sets else []
    if common:
        kept = torch.zeros(dataset.n_episodes, dtype=torch.bool)
        kept[common] = True
        part = dataset.episodes_where(kept)
        return part, {"which": "held out by every run", "episodes": len(common), "of_episodes": dataset.n_episodes,
                      "transitions": len(part), "indices": common}
    why = ("some runs trained on every episode" if held_sets is None else
           "the runs held out no episode in common")
    return dataset, {"which": f"all ({why})", "episodes": dataset.n_episodes, "of_episodes": dataset.n_episodes,
                     "transitions": len(dataset)}


def default_fqe(discrete: bool) -> FQEConfig:
    """FQE's settings for a log: `FQEConfig()` (measured on CartPole) for discrete actions; for continuous ones
    `PEN_FQE` (layer norm in Q and 20000 steps: the setting under which FQE stayed within the value bounds and its
    TD loss settled on the pen, where the CartPole defaults diverged; bench/results/fqe_pen_stability.json)."""
    return FQEConfig() if discrete else PEN_FQE


def select_runs(run_dirs: Sequence[str | Path], dataset_id: str, minari_path: str | None = None,
                fqe: FQEConfig | None = None, all_episodes: bool = False, device: str | None = None,
                progress: bool = True, log=print, fqe_overrides: dict[str, Any] | None = None) -> Selection:
    """Rank trained runs by FQE on the log `dataset_id` (the module docstring): checks every run first
    (`check_runs`, SelectionError), then fits one FQE per run with `fqe` (default `default_fqe` of the log's
    actions; every run the same settings and seed), on the held-out episodes the runs share unless
    `all_episodes`; `fqe_overrides` replace fields of it (the command line's --gamma, --fqe-steps, ...). `log`
    gets one line per fit. Ctrl-C (KeyboardInterrupt) propagates, with nothing written."""
    t0 = time.perf_counter()
    dataset = OfflineDataset.from_minari(dataset_id, minari_path=minari_path,
                                         device=device or (fqe.device if fqe else "cpu"))
    fqe = dataclasses.replace(fqe or default_fqe(dataset.discrete), **(fqe_overrides or {}))
    if device is not None:
        fqe = dataclasses.replace(fqe, device=device)
    runs = check_runs(run_dirs, dataset_id, dataset)
    if all_episodes:
        part, episodes = dataset, {"which": "all (asked for)", "episodes": dataset.n_episodes,
                                   "of_episodes": dataset.n_episodes, "transitions": len(dataset)}
    else:
        part, episodes = evaluation_episodes(runs, dataset)
    log(f"FQE on {episodes['episodes']} of {episodes['of_episodes']} episodes of {dataset_id} ({episodes['which']}, "
        f"{episodes['transitions']} transitions), {fqe.steps} steps per run, gamma {fqe.gamma:g}")
    bounds = part.value_bounds(fqe.gamma)  # a value no return allows marks a fit that has not settled
    scale = max(abs(bounds["lower"]), abs(bounds["upper"]), 1.0)
    rows = []
    for i, (run_dir, run) in enumerate(zip(run_dirs, runs), start=1):
        agent, _spec, _ = load_run(run_dir, fqe.device)
        log(f"[{i}/{len(runs)}] {run_dir}: {run['algo']}, {run['args']['steps']} training steps")
        row = {"run": str(run_dir), "algo": run["algo"], "training_steps": run["args"]["steps"],
               "preset": run["args"].get("preset"), "seed": run["args"]["seed"],
               "online_return": _online_return(run_dir)}
        try:
            estimate = fit_fqe(target_policy(agent, run["algo"]), part, fqe, progress=progress)
        except FloatingPointError as e:  # the TD loss left the floats: no estimate for this run, the others go on
            log(f"  {e}")
            rows.append({**row, "value": math.nan, "ci_low": math.nan, "ci_high": math.nan, "possible": False,
                         "final_td_loss": math.nan, "fqe_steps": fqe.steps, "fqe_seconds": math.nan, "error": str(e)})
            continue
        possible = bounds["lower"] - 1e-3 * scale <= estimate.value <= bounds["upper"] + 1e-3 * scale
        rows.append({**row, "value": estimate.value, "ci_low": estimate.ci_low, "ci_high": estimate.ci_high,
                     "possible": bool(possible), "final_td_loss": estimate.final_td_loss, "fqe_steps": estimate.steps,
                     "fqe_seconds": estimate.seconds})
    # Best first among the estimates the rewards allow; then those no return allows (a fit known to be wrong is
    # never the pick), then the fits that failed.
    ranked = sorted(rows, key=lambda r: (not r["possible"], math.isnan(r["value"]),
                                         -r["value"] if not math.isnan(r["value"]) else 0.0))
    for rank, row in enumerate(ranked, start=1):
        row["rank"] = rank
        row["overlaps_best"] = bool(rank > 1 and np.isfinite(row["ci_high"]) and row["ci_high"] >= ranked[0]["ci_low"])
    mc = part.discounted_returns(fqe.gamma)[part.episode_starts].double()
    notes = []
    impossible = [r["run"] for r in ranked if not r["possible"]]
    if impossible:
        notes.append(f"the estimate of {', '.join(impossible)} lies outside [{bounds['lower']:.4g}, "
                     f"{bounds['upper']:.4g}], every value the rewards allow: its fit has not settled (more "
                     "--fqe-steps) or extrapolates to actions the log never took, so it ranks below every "
                     "possible estimate")
    along_log = [r["run"] for r in ranked if r["algo"] == "dt"]
    if along_log:
        notes.append(f"{', '.join(along_log)}: a Decision Transformer, evaluated along the log's own histories (its "
                     "action at each logged state given the logged context): an approximation of its value, since "
                     "its own trajectories make other histories (lesson 7 measures the error)")
    tied = [r["run"] for r in ranked if r["overlaps_best"]]
    if tied:
        notes.append(f"the interval of {', '.join(tied)} overlaps the pick's: FQE does not tell them apart from it")
    return Selection(dataset=dataset_id, ranked=ranked, episodes=episodes,
                     fqe={k: v for k, v in dataclasses.asdict(fqe).items() if k != "device"},
                     behaviour_value=float(mc.mean()), seconds=time.perf_counter() - t0, value_bounds=bounds,
                     notes=notes)


def target_policy(agent: Any, algo: str) -> Any:
    """The policy FQE evaluates for a run: the greedy policy of the observation (`policy_from_agent`), or, for a
    Decision Transformer, its greedy rule along the log's histories (`DTLogPolicy`, at its configured target)."""
    return DTLogPolicy(agent) if algo == "dt" else policy_from_agent(agent)


def _online_return(run_dir: str | Path) -> float | None:
    """The run's final evaluation return, where it had an environment (summary.json), for the online check."""
    summary = Path(run_dir) / "summary.json"
    return read_json(summary).get("final_return_mean") if summary.is_file() else None


__all__ = ["Selection", "SelectionError", "check_runs", "evaluation_episodes", "select_runs"]
