"""FQE on the pen, side by side: which settings keep the fit stable (issue 26).

FQE with its CartPole defaults (FQEConfig()) diverged on `dapg/pen/switch-v0` (bench/results/select_pen_switch.json:
estimates of -77228 and -11043 for values the rewards bound to [-617, 6098], TD losses up to 1e12). Here every
setting below fits Q^pi of the same trained runs (default: the BC, %BC and IQL runs of runs/select_pen, 20k steps
each, seed 0) on the whole log, and the record keeps, per setting and run, what a learner can see offline:

- the TD-loss trend over the last quarter of the fit (`offline_rl.ope.fqe.td_loss_trend`: the mean loss of its
  second half over its first half; above `RISING` the loss is still climbing) and the final TD loss;
- whether the estimate lies within the values the rewards allow (`OfflineDataset.value_bounds`);
- the estimate, its bootstrap interval and the seconds of the fit;
and, only to check the choice afterwards, each run's online normalized score (its summary.json).
A setting is *stable* when every run's fit settles and lands within the bounds.

    python bench/bench_fqe_pen_stability.py --minari-path ../shared/data/minari  # -> results/fqe_pen_stability.json
    python bench/bench_fqe_pen_stability.py --minari-path DIR --steps 200 --json /tmp/fs.json   # the pipeline

The record is rewritten after every setting, and a rerun with the same dataset, runs and steps keeps the settings
it holds. The follow-up on three candidates whose fits still rose at PEN_FQE's 20000 steps (bench/bench_select_pen.py)
is `--runs R/pct_bc/10000 R/iql/10000 R/iql_t0_9_b10/20000 --settings 'layer norm + steps x4,layer norm + steps x8'
--json bench/results/fqe_pen_stability_unsettled.json`, R = runs/select_pen_candidates/switch_v0.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import shlex
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
RISING = 1.1  # td_loss_trend above this: the TD loss rose by more than 10% over the last quarter's two halves
# name -> FQEConfig overrides (steps are `--steps` unless a setting names its own multiple of them)
SETTINGS: dict[str, dict[str, Any]] = {  # in the order they run (the record is rewritten after each)
    "defaults (CartPole)": {},
    "clip y to bounds": {"clip_target": True},
    "layer norm": {"layer_norm": True},
    "reward scale 0.01": {"reward_scale": 0.01},
    "lr 3e-4": {"lr": 3e-4},
    "tau 0.005": {"target_tau": 0.005},
    "grad norm 1": {"max_grad_norm": 1.0},
    "layer norm + clip y": {"layer_norm": True, "clip_target": True},
    "layer norm + steps x2": {"layer_norm": True, "steps_factor": 2},
    "layer norm + clip y + steps x2": {"layer_norm": True, "clip_target": True, "steps_factor": 2},
    "layer norm + tau 0.2": {"layer_norm": True, "target_tau": 0.2},
    "layer norm + steps x4": {"layer_norm": True, "steps_factor": 4},
    "layer norm + steps x8": {"layer_norm": True, "steps_factor": 8},
    "layer norm + tau 0.2 + steps x2": {"layer_norm": True, "target_tau": 0.2, "steps_factor": 2},
    "layer norm + clip y + reward scale 0.01": {"layer_norm": True, "clip_target": True, "reward_scale": 0.01},
    "lr 1e-4": {"lr": 1e-4},
    "layer norm + clip y + lr 3e-4": {"layer_norm": True, "clip_target": True, "lr": 3e-4},
    "hidden 256x256": {"hidden": (256, 256)},
    "tau 0.01": {"target_tau": 0.01},
    "steps x4": {"steps_factor": 4},
    "layer norm + clip y + steps x4": {"layer_norm": True, "clip_target": True, "steps_factor": 4},
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minari-path", required=True, help="the folder holding the dataset (../shared/data/minari)")
    p.add_argument("--dataset", default="dapg/pen/switch-v0")
    p.add_argument("--runs", nargs="+", default=["runs/select_pen/bc", "runs/select_pen/pct_bc", "runs/select_pen/iql"],
                   help="trained run folders of that dataset (bench/bench_select_pen.py's)")
    p.add_argument("--steps", type=int, default=5000, help="FQE steps of a setting (5000, FQEConfig's default)")
    p.add_argument("--settings", default=None, help="comma-separated names of SETTINGS to run (default: all)")
    p.add_argument("--json", default=str(HERE / "results" / "fqe_pen_stability.json"))
    args = p.parse_args(argv)
    if args.steps < 1:
        p.error(f"--steps must be >= 1, got {args.steps}")
    names = list(SETTINGS) if args.settings is None else [n.strip() for n in args.settings.split(",")]
    unknown = [n for n in names if n not in SETTINGS]
    if unknown:
        p.error(f"--settings: unknown {unknown}; choose from {list(SETTINGS)}")
    if not Path(args.minari_path).is_dir():
        p.error(f"--minari-path {args.minari_path} is not a folder")

    from offline_rl.data import OfflineDataset
    from offline_rl.ope import FQEConfig, fit_fqe, policy_from_agent
    from offline_rl.ope.fqe import td_loss_trend
    from offline_rl.runs import load_run
    from offline_rl.utils import configure_threads, read_json, versions, write_record

    configure_threads()
    load_start = os.getloadavg()
    dataset = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)
    gamma = FQEConfig().gamma
    bounds = dataset.value_bounds(gamma)
    policies = {}
    for run_dir in args.runs:
        agent, _spec, run = load_run(run_dir)
        if run["args"]["dataset"] != args.dataset:
            p.error(f"{run_dir} was trained on {run['args']['dataset']}, not {args.dataset}")
        summary = read_json(Path(run_dir) / "summary.json")
        policies[run_dir] = (policy_from_agent(agent), summary["final_normalized_score"])
    rows = []
    done = read_json(args.json) if Path(args.json).is_file() else {}
    labels = {run_dir: Path(os.path.relpath(run_dir)).as_posix() for run_dir in args.runs}  # as the record names it
    if done.get("dataset") == args.dataset and done.get("runs") == list(labels.values()) and \
            done.get("steps") == args.steps:  # the same study: keep the settings it measured, run the others
        rows = [r for r in done["settings"] if r["setting"] in names]
        names = [n for n in names if n not in {r["setting"] for r in rows}]
        print(f"kept {len(rows)} settings from {args.json}; running {len(names)}")
    for name in names:
        overrides = dict(SETTINGS[name])
        steps = args.steps * overrides.pop("steps_factor", 1)
        config = FQEConfig(steps=steps, **overrides)
        fits = []
        for run_dir, (policy, online) in policies.items():
            t0 = time.perf_counter()
            try:
                est = fit_fqe(policy, dataset, config, progress=False)
            except FloatingPointError as e:
                fits.append({"run": labels[run_dir], "error": str(e), "settled": False, "within_bounds": False,
                             "seconds": time.perf_counter() - t0, "online_normalized": online})
                continue
            trend = td_loss_trend(est.td_loss_curve)
            within = bounds["lower"] <= est.value <= bounds["upper"]
            fits.append({"run": labels[run_dir], "value": est.value, "ci": [est.ci_low, est.ci_high],
                         "final_td_loss": est.final_td_loss, "td_loss_trend": trend, "settled": trend <= RISING,
                         "within_bounds": bool(within), "seconds": est.seconds, "online_normalized": online,
                         "td_loss_curve": est.td_loss_curve[::max(1, len(est.td_loss_curve) // 20)]})
            print(f"{name:34s} {labels[run_dir]:46s} V {est.value:10.1f} [{est.ci_low:9.1f}, {est.ci_high:9.1f}] "
                  f"TD {est.final_td_loss:10.4g} trend {trend:6.3f} {'in' if within else 'OUT'} "
                  f"{est.seconds:5.1f}s (online {online:.1f})", flush=True)
        rows.append({"setting": name, "config": {k: v for k, v in dataclasses.asdict(config).items() if k != "device"},
                     "stable": all(f["settled"] and f["within_bounds"] for f in fits), "fits": fits})
        record = {"dataset": args.dataset, "runs": list(labels.values()), "steps": args.steps,
                  "value_bounds": bounds, "rising_threshold": RISING,
                  "stable_means": "every run's TD loss settles (td_loss_trend <= rising_threshold) and its estimate "
                                  "lies within value_bounds", "settings": rows,
                  "load_average_start": load_start, "load_average_end": os.getloadavg(), "versions": versions(),
                  "command": shlex.join(["python", "bench/bench_fqe_pen_stability.py",
                                         *(argv if argv is not None else sys.argv[1:])])}
        write_record(args.json, record)  # after every setting: an interrupted study keeps what it measured
    print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
