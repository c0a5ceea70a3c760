"""Lesson 5's harness (the Adroit pen): its options, its runs' commands, the score table merged from this
lesson's runs and the bench record, the figures' drawing, and the claims with their wording.

The lesson's cells call these with what it measured, so its page reads as prose plus the calls that make
its numbers; the figures are drawn here and shown by the lesson (`report.figure(path, look_at)`). Every
`report_*` function records its claims and numbers on the lesson's `LessonReport` (names as in
`summary.json`). What the pen benchmarks share with it is in the library: the protocol
(`offline_rl.pen_protocol`), the runs and the record (`offline_rl.recorded_runs`), the best quarter's advantage
weights (`offline_rl.best_episodes`); the lesson's own readings of the data are `offline_rl.course.pen`.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Sequence

import numpy as np
import torch

from offline_rl import best_episodes, plotting, recorded_runs
from offline_rl.course import REPO_ROOT, LessonReport, claims, pen, record_path
from offline_rl.data import DatasetNotFoundError, EpochSampler, OfflineDataset
from offline_rl.evaluation import evaluate
from offline_rl.pen_protocol import (
    DT_PRESET,
    DT_STEPS,
    EXPERT_ID,
    HUMAN_ID,
    MIXED_ID,
    PROTOCOL,
    SCORE_EFFECT,
    SWEEP_PROTOCOL,
    SWITCH_ID,
    TOP_FRACTION,
    TUTORIAL_SCORE,
    WEIGHT_BETAS,
)
from offline_rl.training import eval_seed
from offline_rl.utils import versions


# ---------------------------------------------------------------------- options and protocols
def headless_rendering() -> None:
    """Render MuJoCo without a display (MUJOCO_GL=egl) unless the environment already says how; call it before
    the first environment is made."""
    os.environ.setdefault("MUJOCO_GL", "egl")


def protocols(quick: bool, steps: int | None) -> tuple[dict[str, int], dict[str, int]]:
    """(the protocol of this lesson's IQL and BC runs, the DT's).

    Quick: `steps` (default 300) with 3 evaluations of 2 episodes and 4 final ones. Else the bench's sweep
    protocol (10,000 iterations, no evaluation during training, 100 final episodes), so the lesson's IQL and
    BC are the record's sweep runs of the tutorial's beta and tau; with `steps`, the tutorial's protocol (an
    evaluation every 1,000) at `steps` iterations. The DT: as bench/bench_iql_pen.py, no evaluation during
    training."""
    if quick:
        protocol = {"steps": steps or 300, "eval_every": max((steps or 300) // 3, 1), "eval_episodes": 2,
                    "final_episodes": 4}
    else:
        protocol = dict(PROTOCOL, steps=steps) if steps else dict(SWEEP_PROTOCOL)
    dt_steps = 60 if quick else DT_STEPS
    return protocol, dict(protocol, steps=dt_steps, eval_every=0)


# ---------------------------------------------------------------------- sections 1 and 2: the data, the buffer
def print_data(dataset_id: str, source: str, facts: dict[str, Any], env: Any) -> None:
    """Print the data's size, the environment it recorded (spaces, episode length) and its episode returns,
    normalized: their mean, the best quarter's and the rest's (`facts`: `best_episodes.dataset_facts` of the data)."""
    print(f"dataset {dataset_id} ({source}): {facts['episodes']} episodes, {facts['steps']} transitions")
    print(f"environment {env.spec.id}: observations {env.observation_space.shape}, actions {env.action_space}, "
          f"episodes of {env.spec.max_episode_steps} steps")
    print(f"episode returns, normalized: mean {facts['normalized_mean']:.1f}; best quarter (return >= "
          f"{facts['top_threshold_return']:.0f}) {facts['top_normalized_mean']:.1f}; the rest "
          f"{facts['rest_normalized_mean']:.1f}")


def report_data(report: LessonReport, dataset_id: str, source: str, env: Any, spec: Any, ds: OfflineDataset,
                facts: dict[str, Any], protocol: dict[str, int]) -> None:
    """Record the data, its facts and the protocol; claim the evaluation env has the data's episode length."""
    for k in ("dataset", "dataset_source"):
        report.add(k, dataset_id if k == "dataset" else source)
    report.add("episode_steps", env.spec.max_episode_steps)
    report.add("dataset_return_mean", facts["return_mean"])
    report.add("dataset_facts", facts)
    report.add("protocol", protocol)
    report.claim("evaluation env uses the dataset's episode length",
                 env.spec.max_episode_steps == spec.max_episode_steps == ds.metadata["max_episode_steps"],
                 f"recover_environment() gives {env.spec.max_episode_steps}-step episodes, as recorded with the data")


def report_sampler(report: LessonReport, ds: OfflineDataset, sampler: EpochSampler) -> EpochSampler:
    """Claim one epoch of the lesson's sampler (`runs.build`'s, an `EpochSampler` of `ds`) draws every transition
    once, and the data is float32. The sampler is first rewound to the start of its epoch (the lesson drew a batch
    from it), as it was built; returns it one epoch in (the lesson draws its next batch from it)."""
    sampler.load_state_dict({**sampler.state_dict(), "pos": 0, "epoch": 0})
    n_batches = len(ds) // sampler.batch_size
    seen = torch.cat([sampler.sample_indices() for _ in range(n_batches)])
    report.claim("batches are drawn without replacement", len(torch.unique(seen)) == len(seen),
                 f"{n_batches} batches of {sampler.batch_size}: {len(torch.unique(seen))} distinct of {len(seen)}")
    report.claim("the data is float32", ds.observations.dtype == torch.float32 and ds.actions.dtype == torch.float32,
                 f"observations {ds.observations.dtype}, actions {ds.actions.dtype}")
    report.add("batches_per_epoch", n_batches)
    return sampler


def iql_overrides(preset: str, protocol: dict[str, int]) -> dict[str, Any]:
    """IQL's config overrides for `preset`: the "corl" preset's learning-rate schedule spans the run's steps."""
    return {"schedule_steps": protocol["steps"]} if preset == "corl" else {}


def print_losses(m: dict[str, torch.Tensor]) -> None:
    """One line: the agent's three losses and its mean advantage weight on a batch (`agent.losses(batch)`)."""
    print(f"before training: L_V {m['loss_v'].item():.4g}, L_Q {m['loss_q'].item():.4g}, "
          f"L_pi {m['loss_pi'].item():.4g}, mean weight {m['weight_mean'].item():.3g}")


# ---------------------------------------------------------------------- section 4: the runs
def train_jobs(seeds: Sequence[int], runs_dir: Path, common: dict[str, Any], iql_preset: str,
               iql_over: dict[str, Any], with_dt: bool, dt_protocol: dict[str, int]) -> list[dict[str, Any]]:
    """The `recorded_runs.train_run` jobs: IQL and BC of each seed (and the DT, `with_dt`); prints each one's
    command."""
    jobs = []
    for s in seeds:
        jobs.append(dict(algo="iql", preset=iql_preset, seed=s, out=str(runs_dir / f"iql_{iql_preset}_s{s}"),
                         overrides=iql_over, **common))
        jobs.append(dict(algo="bc", preset="tutorial", seed=s, out=str(runs_dir / f"bc_tutorial_s{s}"), **common))
    if with_dt:
        jobs += [dict(algo="dt", preset=DT_PRESET, seed=s, out=str(runs_dir / f"dt_{DT_PRESET}_s{s}"),
                      **dict(common, **dt_protocol)) for s in seeds]
    for j in jobs:
        print("$ offline-rl " + " ".join(recorded_runs.train_argv(
            j["algo"], j["dataset"], j["out"], j["seed"], j["preset"], j["minari_path"], j["steps"], j["eval_every"],
            j["eval_episodes"], j["final_episodes"], j.get("overrides"))))
    return jobs


def report_runs(report: LessonReport, rows_here: Sequence[dict]) -> tuple[Path, dict, list[dict]]:
    """Print and record the runs trained here; returns (the first IQL run's folder, its summary, the BC runs'
    summaries)."""
    for r in rows_here:
        print(f"  {r['algo']:>3} seed {r['seed']}: final normalized {r['final_normalized_score']:.1f} "
              f"(return {r['final_return_mean']:.0f} +- {r['final_return_std']:.0f} over {r['final_episodes']} "
              f"episodes), {r['train_steps_per_s']:.0f} it/s")
    report.add("runs_here", rows_here)
    iql_dir = Path(next(r["dir"] for r in rows_here if r["algo"] == "iql"))
    iql_summary = json.loads((iql_dir / "summary.json").read_text())
    bc_summaries = [json.loads((Path(r["dir"]) / "summary.json").read_text()) for r in rows_here if r["algo"] == "bc"]
    return iql_dir, iql_summary, bc_summaries


def curve_arrays(log: dict[str, Any], n_critics: int) -> tuple[np.ndarray, dict[str, np.ndarray], np.ndarray]:
    """A run's logged windows as arrays: (iterations, metrics by name, relative TD error), the last being
    sqrt(L_Q / n_critics) / |q_mean|, the critic's error relative to the value."""
    steps_x = np.asarray(log["steps"])
    mt = {k: np.asarray(v) for k, v in log["metrics"].items()}
    return steps_x, mt, np.sqrt(mt["loss_q"] / n_critics) / np.maximum(np.abs(mt["q_mean"]), 1e-8)


def plot_curves(path: Path, refs: dict[str, float], iql_summary: dict, bc_summaries: list[dict],
                facts: dict[str, Any], spec: Any, protocol: dict[str, int], n_critics: int) -> Path:
    """The IQL run's losses, Q and V against the data's returns, the relative TD error, the mean weight (its
    summary's logged `curves`), and its evaluations (or, with none during training, its final episodes) beside
    BC's; saved to `path`."""
    log = iql_summary["curves"]
    steps_x, mt, rel_td = curve_arrays(log, n_critics)
    fig, axes = plotting.new_figure(ncols=3, nrows=2, width=4.6, height=3.4)
    for k in ("loss_v", "loss_q"):
        axes[0].plot(steps_x, np.maximum(mt[k], 1e-12), label=k)
    axes[0].set_yscale("log")
    axes[0].set(xlabel="iteration", ylabel="loss (log scale)", title="critic losses L_V, L_Q")
    axes[0].legend(fontsize=8)
    axes[1].plot(steps_x, mt["loss_pi"], color="C2", label="loss_pi")
    axes[1].set(xlabel="iteration", ylabel="weighted negative log-likelihood", title="actor loss L_pi")
    axes[1].legend(fontsize=8)
    axes[2].plot(steps_x, mt["q_mean"], label="q_mean (batch)")
    axes[2].plot(steps_x, mt["v_mean"], label="v_mean (batch)")
    axes[2].axhline(refs["mc_mean"], ls="--", color="gray", label="data: discounted return to episode end")
    axes[2].axhline(refs["bootstrapped_mean"], ls=":", color="k", label="data: same + tail past the time limit")
    axes[2].set(xlabel="iteration", ylabel="value", title="Q and V grow to the return scale")
    axes[2].legend(fontsize=7)
    axes[3].plot(steps_x, rel_td, color="C3", label="sqrt(L_Q / 2) / q_mean")
    axes[3].set_yscale("log")
    axes[3].set(xlabel="iteration", ylabel="relative TD error (log scale)", title="the critic's error, relative")
    axes[3].legend(fontsize=8)
    axes[4].plot(steps_x, mt["weight_mean"], color="C4", label="mean advantage weight (batch)")
    axes[4].set(xlabel="iteration", ylabel="mean weight", title="actor weights exp(beta A), clipped at 100")
    axes[4].legend(fontsize=8)
    if log["eval_steps"]:
        axes[5].plot(log["eval_steps"], log["eval_normalized_mean"], label=f"IQL seed {iql_summary['seed']}")
        for s in bc_summaries[:1]:
            if s["curves"]["eval_steps"]:
                axes[5].plot(s["curves"]["eval_steps"], s["curves"]["eval_normalized_mean"],
                             label=f"BC seed {s['seed']}")
        axes[5].axhline(facts["normalized_mean"], ls="--", color="gray", label="data's mean episode")
        axes[5].set(xlabel="iteration", ylabel="normalized score (x100)",
                    title=f"evaluation ({protocol['eval_episodes']} episodes)")
    else:  # no evaluation during training: the final episodes, one by one (the pen succeeds or drops)
        finals = {f"IQL seed {iql_summary['seed']}": iql_summary}
        finals.update({f"BC seed {s['seed']}": s for s in bc_summaries[:1]})
        final_scores = {name: best_episodes.normalized(np.asarray(s["final_returns"]), spec)
                        for name, s in finals.items()}
        every = np.concatenate(list(final_scores.values()))
        edges = np.linspace(every.min(), every.max() + 1e-9, 21)
        for j, (name, v) in enumerate(final_scores.items()):
            axes[5].hist(v, bins=edges, alpha=0.6, color=f"C{j}", label=name)
        axes[5].axvline(facts["normalized_mean"], ls="--", color="gray", label="data's mean episode")
        axes[5].set(xlabel="episode return, normalized (x100)", ylabel="episodes",
                    title=f"the final {iql_summary['final_episodes']} episodes")
    axes[5].legend(fontsize=7)
    return plotting.save(fig, path)


def report_curves(report: LessonReport, log: dict[str, Any], refs: dict[str, float], protocol: dict[str, int],
                  n_critics: int, quick: bool) -> float:
    """The losses stay finite; and (not `quick`) L_Q climbs while the relative TD error falls, and q_mean
    ends inside the data's discounted returns. Returns the run's final q_mean."""
    steps_x, mt, rel_td = curve_arrays(log, n_critics)
    finite = all(math.isfinite(x) for k in ("loss_v", "loss_q", "loss_pi") for x in log["metrics"][k])
    report.claim("the losses stay finite", finite, f"{len(log['steps'])} logged windows over {protocol['steps']} "
                 "iterations")
    early = max(1, len(steps_x) // 10)  # the 10% mark of training
    q_end, lq_ratio = float(mt["q_mean"][-1]), float(mt["loss_q"][-1] / max(mt["loss_q"][early], 1e-12))
    report.add("value_references", refs)
    report.add("q_mean_final", q_end)
    report.add("relative_td_error", {"at_10pct": float(rel_td[early]), "final": float(rel_td[-1])})
    print(f"L_Q grew {lq_ratio:.1f}x from the 10% mark to the end, q_mean reached {q_end:.0f} (data: discounted "
          f"return {refs['mc_mean']:.0f}, with the tail past the time limit {refs['bootstrapped_mean']:.0f}); the "
          f"relative TD error went {rel_td[early]:.3f} -> {rel_td[-1]:.3f}")
    if not quick:
        report.claim("L_Q climbs while the critic's relative error falls (from the 10% mark to the end)",
                     lq_ratio > 1 and rel_td[-1] < rel_td[early],
                     f"L_Q x{lq_ratio:.1f}; sqrt(L_Q/2)/q_mean {rel_td[early]:.3f} -> {rel_td[-1]:.3f}")
        # The data's own range, no padding: Q of the data's actions lies between the discounted return to the
        # episode's end (the time limit's tail left out) and that return with the tail bootstrapped.
        report.claim("q_mean ends inside the data's discounted returns (between the return to the episode end and "
                     "that return with the tail past the time limit)",
                     refs["mc_mean"] <= q_end <= refs["bootstrapped_mean"],
                     f"q_mean {q_end:.0f}; data {refs['mc_mean']:.0f} (to episode end), "
                     f"{refs['bootstrapped_mean']:.0f} (with the tail)")
    return q_end


# ---------------------------------------------------------------------- section 5: the scores over seeds
def made_by(rec: dict, row: dict) -> dict:
    """Which command of the pen record made `row`: the addition of its `extended_by` that lists the row
    (`bench_pen_datasets.py --extend`), else the record's own command; {"command", "versions"}."""
    label = f"{row.get('dataset')} {row.get('method')} {row['steps']} steps seed {row['seed']}"
    for addition in reversed(rec.get("extended_by") or []):
        if label in addition.get("rows", []):
            return addition
    return {"command": rec.get("command"), "versions": rec.get("versions") or {}}


def read_bench_record(report: LessonReport, rec: dict | None, dataset_id: str, facts: dict[str, Any]) -> dict | None:
    """The pen record's runs on this run's data (`rec`: the three-dataset record `read_datasets_record` read, its
    file as "file"; or None), used only when the record's facts of `dataset_id` are this data's (size, mean return):
    {"dataset", "protocol", "dt_protocol", "top_fraction", "runs", "source"}, where "source" is the record itself (for
    `made_by`). None when there is no record, or it holds other data."""
    record, path = None, (rec or {}).get("file")
    if rec is not None:
        rf = (rec.get("data") or {}).get(dataset_id, {})
        same_data = (rf.get("episodes") == facts["episodes"] and rf.get("steps") == facts["steps"]
                     and math.isclose(rf.get("return_mean", math.nan), facts["return_mean"], rel_tol=1e-6,
                                      abs_tol=1e-6))
        if same_data:
            record = {"dataset": dataset_id, "protocol": rec["protocol"], "dt_protocol": rec.get("dt_protocol"),
                      "top_fraction": rec.get("top_fraction", TOP_FRACTION),
                      "runs": [r for r in rec.get("runs", []) if r.get("dataset") == dataset_id], "source": rec}
            print(f"reading the runs on {dataset_id} from {path}: {len(record['runs'])} rows")
        else:
            print(f"not reading runs from {path}: its {dataset_id} ({rf or 'none'}) is not this data ({facts})")
    report.add("record", path if record else None)
    return record


def score_table(report: LessonReport, rows_here: Sequence[dict], record: dict | None, record_path: Path | None,
                protocol: dict[str, int], dt_protocol: dict[str, int], iql_preset: str,
                iql_over: dict[str, Any]) -> tuple[dict[str, dict], dict[str, int]]:
    """The table over seeds of BC, %BC, IQL and the DT at the record's protocol (this run's without a record),
    and the DT at every other budget the record holds (key "dt_N" for N steps): this lesson's runs join it only
    when they ran that protocol, the record gives the other seeds; printed with where each seed came from.
    Returns (the table by key, its protocol)."""
    table_protocol = dict(record["protocol"]) if record is not None else dict(protocol)
    joins = all(table_protocol.get(k) == v for k, v in protocol.items())  # do this lesson's runs join the table?
    table_dt_protocol = dict((record or {}).get("dt_protocol") or dt_protocol)
    table_dt_steps = table_dt_protocol["steps"]
    report.add("table_protocol", table_protocol)

    def merged(algo: str, overrides: dict | None = None, steps: int | None = None) -> tuple[list[dict], list[int]]:
        """The table's seeds of `algo` (at `steps`, default the table's): this lesson's runs when they ran its
        protocol, plus the record's other seeds; and which seeds were read from the record."""
        steps = steps or (table_dt_steps if algo == "dt" else table_protocol["steps"])
        join = (steps == dt_protocol["steps"] and all(table_dt_protocol.get(k) == v for k, v in dt_protocol.items())
                if algo == "dt" else joins)
        return recorded_runs.merge_seeds(rows_here, (record or {}).get("runs", []), algo, overrides, steps, join)

    table = {}
    top_fraction = (record or {}).get("top_fraction", TOP_FRACTION)  # %BC's share of the episodes
    dt_budgets = sorted({r["steps"] for r in recorded_runs.select_all((record or {}).get("runs", []), "dt")}
                        - {table_dt_steps})  # the DT's other budgets in the record
    methods = [("bc", "bc", {}, None, "BC tutorial"),
               ("pct_bc", "bc", {"top_fraction": top_fraction}, None, "%BC tutorial"),
               ("iql", "iql", iql_over, None, f"IQL {iql_preset}"),
               ("dt", "dt", {}, None, f"DT {DT_PRESET} {table_dt_steps}"),  # "DT small 700": the DT names its steps
               *[(f"dt_{n}", "dt", {}, n, f"DT {DT_PRESET} {n}") for n in dt_budgets]]
    not_in = "" if joins else f"; this lesson's own runs ({protocol['steps']} iterations) are not in it"
    print(f"the table: {table_protocol['steps']} iterations (DT {', '.join(map(str, [table_dt_steps, *dt_budgets]))}"
          f"), final {table_protocol['final_episodes']} episodes{not_in}")
    for key, algo, over, steps, name in methods:
        rows, read = merged(algo, over, steps)
        if not rows:
            continue
        scores = [r["final_normalized_score"] for r in rows]
        mu, sd = claims.mean_std(scores)
        best = [r["best_eval_normalized"] for r in rows if r["best_eval_normalized"] is not None]
        table[key] = {"name": name, "seeds": [r["seed"] for r in rows], "read_from_record": read, "scores": scores,
                      "mean": mu, "std": sd, "best_eval_mean": claims.mean_std(best)[0] if best else None,
                      "steps": rows[0]["steps"]}
        trained = sorted(set(table[key]["seeds"]) - set(read))
        src = ", ".join(([f"seeds {trained} trained here"] if trained else [])
                        + ([f"seeds {read} read from {record_path}"] if read else []))
        print(f"{name:<14} final normalized {mu:6.1f} +- {sd:4.1f} over {len(rows)} seeds "
              f"({', '.join(f'{x:.1f}' for x in scores)}); {src}")
    report.add("scores", table)
    return table, table_protocol


def record_twin(r: dict, record: dict | None) -> dict | None:
    """The record's run with this run's algorithm, seed, budget and config (the sweep names beta and tau)."""
    cfg = json.loads((Path(r["dir"]) / "summary.json").read_text())["config"]
    for x in recorded_runs.select_all((record or {}).get("runs", []), r["algo"], steps=r["steps"]):
        if x["seed"] == r["seed"] and all(cfg.get(k) == v for k, v in (x.get("overrides") or {}).items()) \
                and all((x.get("overrides") or {}).get(k, cfg.get(k)) == v for k, v in (r["overrides"] or {}).items()):
            return x
    return None


def compare_with_record(report: LessonReport, rows_here: Sequence[dict], record: dict | None) -> None:
    """This lesson's own runs beside the record's runs of the same budget and config (`record`:
    `read_bench_record`'s), and the versions that differ from those the record's run was made with (`made_by`).
    The same command with the same versions on the same CPU gives the same numbers (the evaluations during
    training use their own seeds, and the sampler its own generator); a difference means another version of the
    code, or another device or CPU kind, made it."""
    if record is None:
        return
    for r in rows_here:
        twin = record_twin(r, record)
        if twin is None:
            continue
        same = math.isclose(twin["final_return_mean"], r["final_return_mean"], rel_tol=1e-6, abs_tol=1e-6)
        report.add(f"reproduces_record_{r['algo']}_s{r['seed']}", same)
        source = made_by(record.get("source") or record, twin)
        print(f"{r['algo']} seed {r['seed']} at {r['steps']} iterations: normalized {r['final_normalized_score']:.1f} "
              f"here, {twin['final_normalized_score']:.1f} in the record (final return {r['final_return_mean']:.3f} vs "
              f"{twin['final_return_mean']:.3f}; the record's run: `{source['command']}`): "
              + ("the same run" if same else "NOT the same: another code version, device or CPU kind made the record "
                 "(AVX2 and AVX-512 kernels round differently, and the pen's contacts turn round-off into other "
                 "episodes; the difference is then one more seed's worth of noise, not an error)"))
        here, there = versions(), source.get("versions") or {}
        moved = {k: (there.get(k), v) for k, v in here.items() if k != "platform" and there.get(k) != v}
        report.add(f"versions_unlike_the_record_{r['algo']}_s{r['seed']}", moved)
        if moved:
            print("  what differs from the record's run (record -> here): "
                  + ", ".join(f"{k} {a} -> {b}" for k, (a, b) in moved.items()))


def data_levels(facts: dict[str, Any]) -> dict[str, float]:
    """The data's levels (normalized): its mean episode, the rest, the best quarter."""
    return {"data": facts["normalized_mean"], "rest": facts["rest_normalized_mean"],
            "top": facts["top_normalized_mean"]}


def report_scores(report: LessonReport, table: dict[str, dict], lo: dict[str, float], dataset_id: str,
                  minari_path: str | None, noise: bool) -> None:
    """How much of the expert part each method recovers (0: like the rest of the data, 1: like the expert); the
    claims about which method wins are the three-dataset table's (`report_datasets`)."""
    if not ("iql" in table and "bc" in table and not noise):
        return
    i, b = table["iql"], table["bc"]
    n = min(len(i["scores"]), len(b["scores"]))
    # How much of the expert part does each method recover? 0 = it acts like the rest of the data, 1 = like
    # the expert. The expert's level: its own episodes in expert-25ep-v0 when that set is in the same Minari
    # folder (the same expert recipe made mixed-v0's good episodes), else the best quarter of this data.
    expert_level, expert_src = lo["top"], "the best quarter of this data"
    if dataset_id == MIXED_ID:
        try:
            ex = OfflineDataset.from_minari(EXPERT_ID, minari_path=minari_path, download=False)
            expert_level = best_episodes.dataset_facts(ex)["normalized_mean"]
            expert_src = f"the expert's own episodes ({EXPERT_ID})"
        except DatasetNotFoundError:
            pass
    recovered = {k: (v["mean"] - lo["rest"]) / (expert_level - lo["rest"]) for k, v in table.items()}
    report.add("expert_level", {"normalized": expert_level, "from": expert_src})
    report.add("recovered_fraction", recovered)
    print(f"the data's levels (normalized): the rest {lo['rest']:.1f}, its mean episode {lo['data']:.1f}, its best "
          f"quarter {lo['top']:.1f}, the expert {expert_level:.1f} ({expert_src}). Share of the way from the rest to "
          "the expert: " + ", ".join(f"{table[k]['name']} {100 * g:.1f}%" for k, g in recovered.items()))
    if n < 3:
        print(f"({n} seed(s) of each here: section 5's three-dataset table has 3 of each)")


# ---------------------------------------------------------------------- section 5: three datasets, one question
DATASETS_RECORD = REPO_ROOT / "bench" / "results" / "pen_datasets.json"
METHOD_ORDER = ("BC", "%BC", "IQL", "DT")
# The lesson's rule, as claims fixed before the numbers: per dataset, the method it predicts no other beats,
# and the pairs it predicts (A, B, A beats B?). expert: imitation is optimal; mixed-v0: filtering whole episodes
# by return finds the good ones; switch-v0: only per-step credit assignment (a value function) can tell the
# good steps of an episode from its bad ones. The DT, asked for the best return, is a filter too: on mixed-v0 its
# comparators are named here, %BC (the other filter: not beaten by 10 points) and IQL (the value-based method the
# filters should beat), at each of its budgets in the record (`other_budgets`: the pairs whose A is the DT).
PREDICTIONS = {
    EXPERT_ID: {"unbeaten": "BC", "pairs": [("IQL", "BC", False), ("DT", "%BC", False)]},
    MIXED_ID: {"unbeaten": "%BC", "pairs": [("%BC", "BC", True), ("IQL", "%BC", False), ("DT", "%BC", False),
                                            ("DT", "IQL", True)]},
    SWITCH_ID: {"unbeaten": "IQL", "pairs": [("IQL", "%BC", True), ("DT", "%BC", False)]},
}


EFFECT = SCORE_EFFECT  # the smallest gap in normalized score a claim counts (10 points)


def beats(a: dict, b: dict) -> bool:
    """A beats B beyond the seed spread: mean(A) - std(A) > mean(B) + std(B) (the record's rule)."""
    return a["mean"] - a["std"] > b["mean"] + b["std"]


def beats_verdict(a: dict, b: dict, null: bool = False) -> claims.Verdict:
    """The verdict on "A beats B beyond the seed spread" (or, `null`, "A does not beat B by EFFECT or more"):
    `claims.gap_verdict` on the two scores' means and stds."""
    return claims.gap_verdict(a["mean"], a["std"], b["mean"], b["std"], EFFECT, null=null)


def _scores_text(ms: dict[str, dict], names: Sequence[str]) -> str:
    return ", ".join(f"{m} {ms[m]['mean']:.1f} +- {ms[m]['std']:.1f}" for m in names)


def read_datasets_record(report: LessonReport, option: str, quick: bool) -> dict | None:
    """The three-dataset record (`--datasets-from`; bench/results/pen_datasets.json, written by
    bench/bench_pen_datasets.py), with the file it was read from as "file" (`print_datasets_table` prints it); None
    when there is none to read (said, with how to make it)."""
    path = record_path(option, DATASETS_RECORD, quick)
    if path is None:
        print("(quick run: the three-dataset record is not read)" if quick and option == "auto" else
              f"no three-dataset record read ({DATASETS_RECORD} is made by `python bench/bench_pen_datasets.py "
              "--minari-path DIR`)")
        report.add("datasets_record", None)
        return None
    rec = json.loads(path.read_text())
    p, dp = rec["protocol"], rec.get("dt_protocol") or {}
    others = (rec.get("other_budgets") or {}).get("summary") or {}
    print(f"the pen record: {path} (`{rec['command']}`"
          + "".join(f"; then `{a['command']}`" for a in rec.get("extended_by") or []) + ")")
    report.add("datasets_record", {"file": str(path), "command": rec["command"], "summary": rec["summary"],
                                   "protocol": p, "dt_protocol": dp, "data": rec.get("data"),
                                   "other_budgets": others,
                                   "extended_by": [a["command"] for a in rec.get("extended_by") or []]})
    return dict(rec, file=str(path))


def print_datasets_table(rec: dict | None) -> None:
    """The three-dataset record's table (`read_datasets_record`'s record): each method's mean +- std over seeds per
    dataset, the data's levels, and the methods the record holds at other budgets."""
    if rec is None:
        return
    p, dp = rec["protocol"], rec.get("dt_protocol") or {}
    print(f"read from {rec['file']}: final normalized score, {p['final_episodes']} episodes after "
          f"{p['steps']} iterations (the DT: {dp.get('steps')} steps, the budget of its lowest held-out loss), mean "
          f"+- std over seeds {rec['seeds']}; %BC clones the best {rec['top_fraction']:g} of the episodes")
    for d, ms in rec["summary"].items():
        levels = rec.get("data", {}).get(d, {})
        print(f"  {d:<26}" + "".join(f" {m} {ms[m]['mean']:5.1f} +- {ms[m]['std']:4.1f} |" for m in METHOD_ORDER
                                     if m in ms)
              + (f" data mean {levels['normalized_mean']:.1f}, best quarter {levels['top_normalized_mean']:.1f}"
                 if levels else ""))
    for d, ms in ((rec.get("other_budgets") or {}).get("summary") or {}).items():
        print(f"  {d:<26}" + "".join(f" {m} {c['mean']:5.1f} +- {c['std']:4.1f} (n={c['n']}) |" for m, c in ms.items()))


def report_datasets(report: LessonReport, rec: dict | None) -> None:
    """Per dataset: the method no other beats (the best beyond the spread, when there is one) and the claims of
    `PREDICTIONS`, each with its numbers."""
    if rec is None:
        return
    for d, ms in rec["summary"].items():
        name = d.split("/")[-1]
        unbeaten = [m for m in ms if not any(beats(ms[o], ms[m]) for o in ms if o != m)]
        best = [m for m in ms if all(beats(ms[m], ms[o]) for o in ms if o != m)]
        print(f"{name}: not beaten by any other: {', '.join(unbeaten)}; best beyond the seed spread: "
              f"{best[0] if best else 'none'}")
        report.add(f"best_beyond_spread_{name}", best[0] if best else None)
        pred = PREDICTIONS.get(d)
        if pred is None:
            continue
        u = pred["unbeaten"]
        if u in ms:
            report.claim(f"{name}: no method beats {u} by {EFFECT:g} points or more ({ms[u]['n']} seeds)",
                         claims.all_of([beats_verdict(ms[o], ms[u], null=True) for o in ms if o != u]),
                         _scores_text(ms, [m for m in METHOD_ORDER if m in ms]))
        for a, b, expected in pred["pairs"]:
            if a in ms and b in ms:
                what = (f"beats {b} beyond the seed spread" if expected
                        else f"does not beat {b} by {EFFECT:g} points or more")
                report.claim(f"{name}: {a} {what}", beats_verdict(ms[a], ms[b], null=not expected),
                             _scores_text(ms, [a, b]) + _budget_text(rec, a))
        report_other_budgets(report, name, ms, (rec.get("other_budgets") or {}).get("summary", {}).get(d, {}),
                             pred["pairs"])


def _budget_text(rec: dict, method: str) -> str:
    """"; the DT after N steps" for the DT (its budget is not the others'), else ""."""
    return f"; the DT after {(rec.get('dt_protocol') or {}).get('steps')} steps" if method == "DT" else ""


def report_other_budgets(report: LessonReport, name: str, ms: dict[str, dict], others: dict[str, dict],
                         pairs: Sequence[tuple[str, str, bool]]) -> None:
    """The claims of `pairs` (A, B, A beats B?) for A at another budget (`others`: the record's `other_budgets`
    summary of one dataset, labels "A at N steps"; seeds of 2 or more only) against B at the record's own."""
    for label, cell in others.items():
        method = label.split(" at ")[0]
        if cell["n"] < 2:  # one seed has no spread
            continue
        for a, b, expected in pairs:
            if a == method and b in ms:
                what = (f"beats {b} beyond the seed spread" if expected
                        else f"does not beat {b} by {EFFECT:g} points or more")
                report.claim(f"{name}: {label} {what}", beats_verdict(cell, ms[b], null=not expected),
                             _scores_text({label: cell, **ms}, [label, b]))


def plot_datasets(path: Path, rec: dict) -> Path:
    """One panel per dataset: each method's final scores (a bar, a dot per seed) against the data's mean episode
    and its best quarter; the title names every bar's budget."""
    datasets = list(rec["summary"])
    fig, axes = plotting.new_figure(ncols=len(datasets), width=4.0)
    axes = np.atleast_1d(axes)
    others = (rec.get("other_budgets") or {}).get("summary") or {}
    for ax, d in zip(axes, datasets):
        ms, levels = rec["summary"][d], rec.get("data", {}).get(d, {})
        values = {m: ms[m]["values"] for m in METHOD_ORDER if m in ms}
        values.update({label.replace(" at ", " ").replace(" steps", ""): c["values"]  # "DT 3000"
                       for label, c in others.get(d, {}).items() if c["n"] >= 2})
        plotting.bars(ax, values, ylabel="final normalized score",
                      title=d.split("/")[-1],
                      hlines={"data's mean episode": levels["normalized_mean"],
                              "its best quarter": levels["top_normalized_mean"]} if levels else None)
    dp = rec.get("dt_protocol") or {}
    fig.suptitle(f"The pen, three datasets: BC, %BC, IQL after {rec['protocol']['steps']} iterations, the DT after "
                 f"{dp.get('steps')} steps (\"DT N\": after N); {len(rec['seeds'])} seeds (dots), bars at the mean "
                 "+- std; one y range for every panel", fontsize=9)
    levels = [v for d in datasets for k, v in rec.get("data", {}).get(d, {}).items()
              if k in ("normalized_mean", "top_normalized_mean")]
    top = max([max(max(v["values"]) for v in ms.values()) for ms in [*rec["summary"].values(), *others.values()]]
              + levels)
    for ax in axes:
        ax.set_ylim(min(0.0, ax.get_ylim()[0]), top * 1.35)  # headroom for the legend above the lines
        if ax.get_legend() is not None:  # each panel's own levels, inside it: the panels sit side by side
            ax.legend(fontsize=7, loc="upper right", framealpha=0.85)
    return plotting.save(fig, path)


# ---------------------------------------------------------------------- section 6: the advantage weights
@dataclass
class Weights:
    """IQL's advantage weights on every transition of the data, and what they do with the best quarter."""

    aw: dict[str, np.ndarray]  # `best_episodes.advantage_weights_on_data`: "advantage" and "weight" per transition
    ep_top: np.ndarray  # bool per episode: in the best quarter by return
    top: np.ndarray  # bool per transition: from a best-quarter episode
    split: dict[str, float]  # `best_episodes.weight_split` of the run's weights
    by_beta: dict[float, dict[str, float]]  # `pen.weights_at_betas` at each of `WEIGHT_BETAS`, one critic
    here: dict[str, float]  # the same at the run's beta
    max_w: float  # the clip of the weights
    beta_run: float  # the run's beta
    expectile: float  # the run's tau


def weights_on_data(report: LessonReport, ds: OfflineDataset, aw: dict[str, np.ndarray], config: Any,
                    q_end: float) -> Weights:
    """Split the weights `aw` of an IQL agent (its `config`: beta, tau, the clip) by the best quarter of the
    episodes and the rest, at the run's beta and at each of `WEIGHT_BETAS` (beta only enters the actor's
    loss, so one critic shows every beta); records and prints them (`record_weights`)."""
    ep_top, top, _threshold = best_episodes.top_episodes(ds)
    max_w, beta_run = config.max_weight, config.beta
    split = best_episodes.weight_split(aw["weight"], top, max_w)
    by_beta = pen.weights_at_betas(aw["advantage"], top, WEIGHT_BETAS, max_w)
    here = pen.weights_at_betas(aw["advantage"], top, (beta_run,), max_w)[beta_run]
    record_weights(report, aw, split, here, by_beta, q_end, max_w)
    return Weights(aw=aw, ep_top=ep_top, top=top, split=split, by_beta=by_beta, here=here, max_w=max_w,
                   beta_run=beta_run, expectile=config.expectile)


def record_weights(report: LessonReport, aw: dict[str, np.ndarray], split: dict[str, float],
                   here: dict[str, float], by_beta: dict[float, dict[str, float]], q_end: float, max_w: float) -> None:
    """Record and print the advantages' spread and what the weights do with the best quarter, at the run's
    beta (`split`, `here`) and at each of `by_beta`."""
    report.add("advantage_weights", {**split, "switch_fraction": here["switch_fraction"],
                                     "effective_sample_fraction": here["effective_sample_fraction"],
                                     "advantage_std": float(aw["advantage"].std())})
    report.add("weights_at_betas", {f"{b:g}": v for b, v in by_beta.items()})
    print(f"advantages: mean {aw['advantage'].mean():.1f}, std {aw['advantage'].std():.1f} (Q on the data ~"
          f"{q_end:.0f}); the best quarter of the episodes is {100 * split['top_fraction_of_data']:.0f}% of the "
          f"transitions and receives {100 * split['top_weight_share']:.0f}% of the actor's total weight; "
          f"{100 * split['clipped_fraction']:.0f}% of the weights are clipped at {max_w:.0f}, "
          f"{100 * here['switch_fraction']:.0f}% are a switch (at the clip or below 0.01)")
    for b_, v in by_beta.items():
        print(f"  beta {b_:>6g}: best quarter's share {100 * v['top_weight_share']:4.1f}%, clipped "
              f"{100 * v['clipped_fraction']:4.1f}%, effective sample size "
              f"{100 * v['effective_sample_fraction']:5.1f}% of the data")


def plot_weights(path: Path, ds: OfflineDataset, wts: Weights) -> Path:
    """The data's episodes by return, IQL's weights on the best quarter and the rest, and what every beta
    does with one critic (`wts`: `weights_on_data`)."""
    ep_top, top, aw, split, by_beta = wts.ep_top, wts.top, wts.aw, wts.split, wts.by_beta
    max_w, beta_run, expectile = wts.max_w, wts.beta_run, wts.expectile
    fig, axes = plotting.new_figure(ncols=3, width=4.6)
    ret_norm = best_episodes.normalized(ds.episode_returns().double().cpu().numpy(), ds)
    bins = np.linspace(ret_norm.min(), ret_norm.max(), 21)
    axes[0].hist(ret_norm[ep_top], bins=bins, color="C1", alpha=0.7, label="best quarter")
    axes[0].hist(ret_norm[~ep_top], bins=bins, color="C0", alpha=0.7, label="the rest")
    axes[0].set(xlabel="episode return, normalized (x100)", ylabel="episodes", title="the data's episodes")
    axes[0].legend(fontsize=8)
    logw = np.clip(np.log10(np.maximum(aw["weight"].astype(np.float64), 1e-300)), -6.0, math.log10(max_w))
    wbins = np.linspace(-6.0, math.log10(max_w), 33)
    for mask, color, label in ((top, "C1", "best-quarter transitions"), (~top, "C0", "other transitions")):
        axes[1].hist(logw[mask], bins=wbins, weights=np.full(int(mask.sum()), 1.0 / max(int(mask.sum()), 1)),
                     color=color, alpha=0.6, label=label)
    axes[1].set(xlabel="log10 advantage weight (below 1e-6 shown at -6)", ylabel="fraction of the group's transitions",
                title=f"IQL's weights, beta {beta_run:g}, tau {expectile:g}")
    axes[1].legend(fontsize=8)
    bs = list(by_beta)
    for key, label, color in (("top_weight_share", "weight on the best quarter", "C1"),
                              ("clipped_fraction", "weights clipped at 100", "C3"),
                              ("effective_sample_fraction", "effective sample size", "C2")):
        axes[2].plot(bs, [100 * by_beta[b_][key] for b_ in bs], marker="o", color=color, label=label)
    axes[2].axhline(100 * split["top_fraction_of_data"], ls=":", color="k", label="best quarter's share of the data")
    axes[2].axvline(beta_run, ls="--", color="gray", lw=1)
    axes[2].set_xscale("log")
    axes[2].set(xlabel="beta (log scale; dashed: the run's)", ylabel="% (of the weight, of the data)",
                title="one critic, every beta")
    axes[2].legend(fontsize=7)
    return plotting.save(fig, path)


TOP_WEIGHT_FACTOR = 1.5  # "more than its share" means at least 1.5 times it (37.5% of the weight on 25% of the data)


def report_weights(report: LessonReport, wts: Weights, quick: bool, noise: bool) -> None:
    """The weights' claims (`wts`: `weights_on_data`): the best quarter gets at least TOP_WEIGHT_FACTOR times its
    share (not on `noise` data); and (not `quick`) beta 1, 3 and 10 weigh the data alike, and at the run's beta the
    weights are a switch."""
    aw, split, here, by_beta, beta_run = wts.aw, wts.split, wts.here, wts.by_beta, wts.beta_run
    if not noise:
        # An effect, not a tie broken by noise: an actor that tells the best quarter's actions from the rest puts
        # clearly more than its share of the weight there (here: at least TOP_WEIGHT_FACTOR times its share).
        report.claim(f"the best quarter of the episodes gets at least {TOP_WEIGHT_FACTOR:g} times its share of the "
                     "actor's weight",
                     split["top_weight_share"] >= TOP_WEIGHT_FACTOR * split["top_fraction_of_data"],
                     f"{100 * split['top_weight_share']:.1f}% of the weight on "
                     f"{100 * split['top_fraction_of_data']:.0f}% of the transitions "
                     f"({split['top_weight_share'] / split['top_fraction_of_data']:.2f} times its share; "
                     f"{TOP_WEIGHT_FACTOR:g} required)")
    if not quick:
        alike = [by_beta[b_] for b_ in (1.0, 3.0, 10.0) if b_ in by_beta]
        spread = max(v["clipped_fraction"] for v in alike) - min(v["clipped_fraction"] for v in alike)
        report.claim("with one critic, beta 1, 3 and 10 weigh the data alike (clipped fractions within 5 points)",
                     spread < 0.05, ", ".join(f"beta {b_:g}: {100 * by_beta[b_]['clipped_fraction']:.1f}% clipped, "
                                              f"{100 * by_beta[b_]['top_weight_share']:.1f}% on the best quarter"
                                              for b_ in (1.0, 3.0, 10.0) if b_ in by_beta))
        report.claim(f"at beta {beta_run:g} the weights are a switch (at least 90% of them at the clip or below 0.01)",
                     here["switch_fraction"] >= 0.9,
                     f"{100 * here['switch_fraction']:.1f}% (advantage std {aw['advantage'].std():.1f})")


# ---------------------------------------------------------------------- section 7: the beta x tau sweep
SWEEP_RECORD = REPO_ROOT / "bench" / "results" / "pen_sweep.json"
TUTORIAL_CELL = (3.0, 0.7)  # the tutorial's (beta, tau)


def read_sweep(report: LessonReport, option: str, quick: bool
               ) -> tuple[dict[tuple[float, float], dict[str, Any]], dict | None]:
    """The sweep record (`--sweep-from`; bench/results/pen_sweep.json, written by bench/bench_pen_sweep.py): the
    grid {(beta, tau): cell} printed and recorded, and the record; ({}, None) when there is none to read."""
    path = record_path(option, SWEEP_RECORD, quick)
    if path is None:
        print("(quick run: the sweep record is not read)" if quick and option == "auto" else
              f"no sweep record read ({SWEEP_RECORD} is made by `python bench/bench_pen_sweep.py --minari-path DIR`)")
        return {}, None
    rec = json.loads(path.read_text())
    grid = {(c["beta"], c["expectile"]): c for c in rec["cells"].values()}
    p = rec["protocol"]
    print(f"the sweep, read from {path} (`{rec['command']}`): {rec['dataset']}, {p['steps']} iterations, "
          f"{p['final_episodes']} final episodes, the seeds of a cell stacked in one process:")
    for (beta, tau), c in sorted(grid.items()):
        print(f"  beta {beta:>4g}, tau {tau:g}: normalized {c['mean']:6.1f} +- {c['std']:4.1f} (seeds "
              f"{', '.join(f'{v:.1f}' for v in c['values'])}); best quarter's weight share "
              f"{100 * c['top_weight_share']:.0f}%")
    report.add("sweep", {f"beta={b:g},tau={t:g}": c for (b, t), c in grid.items()})
    report.add("sweep_protocol", {**p, "file": str(path), "command": rec["command"]})
    return grid, rec


def plot_sweep(path: Path, grid: dict[tuple[float, float], dict[str, Any]], rec: dict,
               bc_levels: dict[str, dict] | None, lo: dict[str, float], split: dict[str, float]) -> Path:
    """The sweep's final scores by beta for each tau, with BC and %BC at the same budget (the three-dataset
    record's, when given) and the data's mean; and the best quarter's share of the actor's weight."""
    betas, taus = sorted({b for b, _ in grid}), sorted({t for _, t in grid})
    fig, axes = plotting.new_figure(ncols=2, width=5.0)
    for j, tau in enumerate(taus):
        cells = [(b, grid[(b, tau)]) for b in betas if (b, tau) in grid]
        axes[0].errorbar([b for b, _ in cells], [c["mean"] for _, c in cells], yerr=[c["std"] for _, c in cells],
                         marker="o", capsize=3, color=f"C{j}", label=f"IQL, tau {tau:g} (mean +- std)")
        for b, c in cells:
            axes[0].scatter([b] * len(c["values"]), c["values"], color=f"C{j}", s=8, alpha=0.6)
        axes[1].plot([b for b, _ in cells], [100 * c["top_weight_share"] for _, c in cells], marker="o",
                     color=f"C{j}", label=f"tau {tau:g}")
    for (name, style) in (("BC", "--"), ("%BC", "-.")):
        if bc_levels and name in bc_levels:
            axes[0].axhline(bc_levels[name]["mean"], ls=style, color="gray", label=f"{name}, same budget")
    axes[0].axhline(lo["data"], ls=":", color="k", label="data's mean episode")
    axes[1].axhline(100 * split["top_fraction_of_data"], ls=":", color="k", label="its share of the transitions")
    steps = rec["protocol"]["steps"]
    axes[1].set_ylim(0, 100)  # the whole scale: the shares differ by points, and a zoom would make them look large
    for ax, ylabel, title in ((axes[0], "final normalized score", f"IQL after {steps} iterations, 3 seeds a cell"),
                              (axes[1], "% of the actor's total weight", "weight on the best quarter (0-100%)")):
        ax.set_xscale("log")
        ax.set_xticks(betas, [f"{b:g}" for b in betas])
        ax.minorticks_off()
        ax.set(xlabel="beta (inverse temperature, log scale)", ylabel=ylabel, title=title)
        ax.legend(fontsize=7)
    return plotting.save(fig, path)


def report_sweep_claims(report: LessonReport, grid: dict[tuple[float, float], dict[str, Any]], rec: dict) -> None:
    """Which cells differ beyond the seed spread; the claim that no cell beats the tutorial's; and the claim
    that beta only moves the actor (at one tau and seed the critic ends the same whatever beta; it can fail: a
    loss that let the actor's weights reach Q or V would show)."""
    apart = [k for k, v in rec["comparisons"].items() if v]
    print("cells apart beyond the seed spread: " + (", ".join(apart) if apart else "none: every difference is "
                                                   "inside the spread of 3 seeds"))
    report.add("sweep_apart", apart)
    best = max(grid, key=lambda k: grid[k]["mean"])
    report.add("sweep_best", {"beta": best[0], "expectile": best[1], **grid[best]})
    if TUTORIAL_CELL in grid:
        t = grid[TUTORIAL_CELL]
        beaten = [k for k, c in grid.items() if k != TUTORIAL_CELL and beats(c, t)]
        report.claim(f"no (beta, tau) cell beats the tutorial's (3, 0.7) by {EFFECT:g} points or more",
                     claims.all_of([beats_verdict(c, t, null=True) for k, c in grid.items() if k != TUTORIAL_CELL]),
                     f"tutorial {t['mean']:.1f} +- {t['std']:.1f}; best cell beta {best[0]:g}, tau {best[1]:g}: "
                     f"{grid[best]['mean']:.1f} +- {grid[best]['std']:.1f}"
                     + (f"; beating it: {beaten}" if beaten else ""))
    q_ends: dict[tuple[float, int], list[float]] = {}
    for r in rec["runs"]:
        if r.get("q_mean_final") is not None:
            q_ends.setdefault((r["overrides"]["expectile"], r["seed"]), []).append(r["q_mean_final"])
    groups = {k: v for k, v in q_ends.items() if len(v) > 1}
    if groups:
        same = all(max(v) - min(v) <= 1e-6 * max(1.0, abs(max(v))) for v in groups.values())
        report.claim("beta only moves the actor: the sweep's runs at one tau and seed end with the same q_mean",
                     same, "; ".join(f"tau {t:g} seed {s_}: q_mean {', '.join(f'{x:.4f}' for x in v)}"
                                     for (t, s_), v in sorted(groups.items())))


# ---------------------------------------------------------------------- section 8: the final score
def quick_note(noise: bool, spec: Any, protocol: dict[str, int]) -> str:
    """What a quick run is, said beside its numbers."""
    return (f"quick run on generated noise data with {spec.max_episode_steps}-step episodes" if noise else
            f"quick run ({protocol['steps']} iterations, {protocol['final_episodes']} final episodes)")


def warn_quick(quick: bool, note: str) -> None:
    """With `quick`, say that the scores above mean nothing, and why (`note`: `quick_note`)."""
    if quick:
        print(f"({note}: these scores mean nothing)")


def print_final_score(iql_summary: dict, spec: Any, quick_note: str | None) -> None:
    """The IQL run's final return and normalized score beside the tutorial's 1872.69 (a raw return over
    200-step episodes), and what that number would read through the 100-step normalization. `quick_note`:
    said beside the numbers of a quick run."""
    final_norm, final_ret = iql_summary["final_normalized_score"], iql_summary["final_return_mean"]
    warn = f" -- {quick_note}: these numbers mean nothing" if quick_note else ""
    print(f"IQL seed {iql_summary['seed']}: final return {final_ret:.1f} +- {iql_summary['final_return_std']:.1f} "
          f"over {iql_summary['final_episodes']} episodes of {spec.max_episode_steps} steps; normalized "
          f"{final_norm:.1f} (the tutorial: {TUTORIAL_SCORE} raw over 200-step episodes of pen-human){warn}")
    print(f"(the tutorial's 1872.69 put naively through the 100-step normalization would read "
          f"{float(best_episodes.normalized(TUTORIAL_SCORE, spec)):.1f}: a 200-step return, not comparable)")


def report_final(report: LessonReport, iql_summary: dict, policy: Any, spec: Any, protocol: dict[str, int],
                 table: dict[str, dict], dataset_id: str) -> None:
    """Record the IQL run's final numbers; claim its final evaluation replays exactly with its seed, and (the
    tutorial's protocol on its data or the expert stand-in) that IQL reaches a normalized score of 70."""
    final_ret = iql_summary["final_return_mean"]
    report.add("final_return_mean", final_ret)
    report.add("final_return_std", iql_summary["final_return_std"])
    report.add("final_normalized_score", iql_summary["final_normalized_score"])
    report.add("final_episodes", iql_summary["final_episodes"])
    report.add("train_steps_per_s", iql_summary["train_steps_per_s"])
    report.add("eval_episodes_per_s", iql_summary["eval_episodes_per_s"])
    again = evaluate(policy, spec.make_env, episodes=protocol["final_episodes"], num_envs=8,
                     seed=eval_seed(iql_summary["seed"], protocol["steps"] + 1))  # the final evaluation's seeds
    report.claim("the final evaluation replays exactly with its seed",
                 np.allclose(again.returns, iql_summary["final_returns"]),
                 f"{again.mean:.2f} vs {final_ret:.2f}")
    if dataset_id in (HUMAN_ID, EXPERT_ID) and table.get("iql", {}).get("steps", 0) >= 50_000:
        report.claim("IQL reaches a normalized score of at least 70 (the tutorial's protocol, mean over seeds)",
                     table["iql"]["mean"] >= 70, f"{table['iql']['mean']:.1f} over {len(table['iql']['scores'])} "
                     f"seed(s) on {dataset_id}")


def render_episode(policy: Any, spec: Any, out: Path, seed: int, quick: bool) -> tuple[Path, float, int]:
    """Record one episode of `policy` as `out`/iql_pen_episode.gif (120 x 120 pixels with `quick`, else 320 x 320),
    reset with `seed`; returns (the file, the episode's return, its length). Raises RuntimeError or ValueError
    where there is no OpenGL (or no writer)."""
    from offline_rl.video import record_episode_with_return

    return record_episode_with_return(policy, spec, out / "iql_pen_episode.gif", seed=seed,
                                      width=120 if quick else 320, height=120 if quick else 320)


def report_rendered_episode(report: LessonReport, policy: Any, spec: Any, ret: float, n: int, seed: int) -> None:
    """Claim the rendered episode (return `ret` over `n` steps, recorded with `seed`) is the one `evaluate`
    plays with the same seed: one episode, one environment."""
    one = evaluate(policy, spec.make_env, episodes=1, num_envs=1, seed=seed)
    report.claim("the rendered episode is the evaluated one", abs(one.mean - ret) < 1e-6 * max(1.0, abs(ret)),
                 f"rendered return {ret:.2f} over {n} steps, evaluate() {one.mean:.2f}")
