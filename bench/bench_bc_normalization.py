"""Lesson 6's BC with and without observation normalization: which is the stronger baseline on its data?

Every agent's `normalize_obs` defaults to True; lesson 6 compares every method against BC, and a "beats BC"
claim must be against the strongest simple BC on the same data and budget. This runs lesson 6's BC jobs
(`offline_rl.course.which_method`: its three CartPole datasets, seed k on the data collected with seed k, 2000
steps, 20 evaluation episodes on the lesson's seeds) with `normalize_obs` False and True, and records each
seed's mean return.

    python bench/bench_bc_normalization.py          # -> bench/results/bc_normalization.json (about 4 CPU-minutes)
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2])
    p.add_argument("--steps", type=int, default=2000)
    p.add_argument("--json", default=str(HERE / "results" / "bc_normalization.json"))
    args = p.parse_args(argv)
    from offline_rl.course import which_method as wm
    from offline_rl.course.claims import mean_std
    from offline_rl.utils import versions, write_record

    returns: dict[str, dict[str, list[float]]] = {}
    for normalize in (False, True):
        for dataset in wm.DATASETS:
            for seed in args.seeds:
                r = wm.run_job("bc", dataset, seed, args.steps, args.steps, eval_episodes=20,
                               settings={"normalize_obs": normalize})
                returns.setdefault(f"normalize_obs={normalize}", {}).setdefault(dataset, []).append(r["final_return"])
                print(f"normalize_obs={normalize} {dataset} seed {seed}: {r['final_return']:.1f}", flush=True)
    summary = {k: {d: dict(zip(("mean", "std"), mean_std(v))) for d, v in by.items()} for k, by in returns.items()}
    write_record(args.json, {"seeds": args.seeds, "steps": args.steps, "returns": returns, "summary": summary,
                           "command": "python bench/bench_bc_normalization.py " + " ".join(argv or sys.argv[1:]),
                           "versions": versions()})
    for k, by in summary.items():
        print(k, "  ".join(f"{d}: {s['mean']:.1f} ± {s['std']:.1f}" for d, s in by.items()))
    print(f"record: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
