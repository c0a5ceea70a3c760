"""Does FQE rank lesson 6's CartPole policies better with a longer horizon? Lesson 7's FQE estimates the value
discounted at gamma 0.99, under which a policy lasting 300 steps and one lasting 500 are worth 95.1 and 99.3:
4.2 apart, so a fit's error of a few points can reorder the best candidates. At gamma 0.998 they are worth 225.8
and 316.2. This script refits lesson 7's FQE on its 9 logs at each (gamma, target_tau, steps) setting given and
scores each setting as lesson 7 does (Spearman with the true return, regret@1 of the pick), from lesson 6's kept
policies and their online returns.

    python bench/bench_fqe_gamma.py --runs results/lesson_06/runs

Records bench/results/fqe_gamma.json (every setting's per-log metrics and seconds). The value time constant of
FQE's target is 1 / (tau (1 - gamma)) steps: 2000 at (0.99, 0.05); at gamma 0.998 a tau of 0.2 keeps it at 2500.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
import time
from pathlib import Path

import numpy as np

from offline_rl.course import choosing as ch
from offline_rl.course import which_method as wm
from offline_rl.parallel import run_parallel
from offline_rl.utils import read_json, versions, write_record

HERE = Path(__file__).resolve().parent
SETTINGS = {"gamma 0.99, tau 0.05, 5000 steps (lesson 7)": {"gamma": 0.99, "target_tau": 0.05, "steps": 5000},
            "gamma 0.998, tau 0.2, 10000 steps": {"gamma": 0.998, "target_tau": 0.2, "steps": 10000}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--runs", required=True, help="lesson 6's runs folder (its OUT/runs), with the kept policies")
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    p.add_argument("--workers", type=int, default=None)
    p.add_argument("--json", default=str(HERE / "results" / "fqe_gamma.json"))
    a = p.parse_args(argv)
    runs_dir = Path(a.runs)
    if not runs_dir.is_dir():
        p.error(f"--runs {runs_dir} is not a folder (run `offline-rl lesson 6` first)")
    jobs, truth = [], {}
    for d in wm.DATASETS:
        for s in a.seeds:
            runs = []
            for m in ch.CANDIDATE_METHODS:
                cache = runs_dir / f"{m}_{d}_seed{s}.json"
                if not cache.is_file():
                    p.error(f"{cache} is missing: run `offline-rl lesson 6` (full) into that folder first")
                runs.append(read_json(cache)["result"])
            cands = [dataclasses.asdict(c) for c in ch.candidates_of(runs, runs_dir)]
            truth[(d, s)] = cands
            jobs.append(dict(dataset=d, seed=s, candidates=cands, settings=SETTINGS))
    t0, load0 = time.perf_counter(), os.getloadavg()
    fitted = run_parallel(ch.fqe_of_log, jobs, workers=a.workers, desc="logs")
    per_setting = {}
    for name in SETTINGS:
        rows_by_dataset = {}
        for f in fitted:
            rows = [{**c, "fqe": v, "fqe_possible": ok}
                    for c, v, ok in zip(truth[(f["dataset"], f["seed"])], f["fits"][name]["values"],
                                        f["fits"][name]["possible"])]
            m = ch.log_metrics(rows, "fqe")
            rows_by_dataset.setdefault(f["dataset"], []).append(
                {"seed": f["seed"], "spearman": m["spearman"], "regret_pct": m["regret_pct"], "pick": m["pick"],
                 "possible": int(sum(f["fits"][name]["possible"])), "seconds": f["fits"][name]["seconds"]})
        per_setting[name] = {d: {"per_seed": v, "spearman_mean": float(np.mean([x["spearman"] for x in v])),
                                 "spearman_std": float(np.std([x["spearman"] for x in v])),
                                 "regret_pct_mean": float(np.mean([x["regret_pct"] for x in v])),
                                 "regret_pct_std": float(np.std([x["regret_pct"] for x in v]))}
                             for d, v in rows_by_dataset.items()}
    record = {"what": "lesson 7's FQE on lesson 6's 225 CartPole policies at each setting: Spearman with the true "
                      "return and regret@1 of the pick (% of the best candidate), per log, mean ± std over seeds",
              "settings": SETTINGS, "results": per_setting, "seconds": time.perf_counter() - t0,
              "load_average_start": load0, "load_average_end": os.getloadavg(), "versions": versions(),
              "command": "python bench/bench_fqe_gamma.py " + " ".join(argv if argv is not None else sys.argv[1:])}
    write_record(a.json, record)
    for name, by in per_setting.items():
        print(name)
        for d, r in by.items():
            print(f"  {d:10s} Spearman {r['spearman_mean']:.2f} ± {r['spearman_std']:.2f}; regret "
                  f"{r['regret_pct_mean']:.0f} ± {r['regret_pct_std']:.0f}% of the best")
    print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
