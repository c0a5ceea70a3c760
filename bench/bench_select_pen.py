"""`offline-rl select` on three pen runs of `dapg/pen/switch-v0`, its ranking against their online scores.

The runs: BC, %BC (the best quarter of the episodes by return) and IQL, preset `tutorial`, `--steps` (20k)
each, one seed, trained through `offline_rl.course.pen.train_run` (what `offline-rl train` runs; a run whose
summary.json exists is reused, an interrupted one resumes) with a final evaluation of `--final-episodes`
episodes: the online score the selection never sees. Then `offline_rl.selection.select_runs` (what `offline-rl
select` runs) fits FQE for each on the log alone, and the record compares the two rankings: Spearman's rank
correlation of the FQE estimates with the online normalized scores, the pick, the oracle's pick (the best online
score), and the regret of the pick in normalized points (the oracle's score minus the pick's).

    python bench/bench_select_pen.py --minari-path ../shared/data/minari     # -> bench/results/select_pen_switch.json
    python bench/bench_select_pen.py --minari-path DIR --steps 200 --fqe-steps 100 --final-episodes 2 \\
        --runs /tmp/sp --json /tmp/sp.json                                     # the pipeline in a minute
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
METHODS = {  # name -> (algo, preset, config overrides)
    "BC": ("bc", "tutorial", {}),
    "%BC": ("bc", "tutorial", {"top_fraction": 0.25}),
    "IQL": ("iql", "tutorial", {}),
}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--minari-path", required=True, help="the folder holding dapg/pen/switch-v0 (../shared/data/minari)")
    p.add_argument("--dataset", default="dapg/pen/switch-v0")
    p.add_argument("--steps", type=int, default=20_000, help="training steps of each run (20k)")
    p.add_argument("--final-episodes", type=int, default=40, help="episodes of each run's online score (40)")
    p.add_argument("--fqe-steps", type=int, default=5000, help="FQE steps per run (5000)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--runs", default="runs/select_pen", help="where the run folders go (reused when there)")
    p.add_argument("--json", default=str(HERE / "results" / "select_pen_switch.json"))
    args = p.parse_args(argv)
    for name in ("steps", "final_episodes", "fqe_steps"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")
    if not Path(args.minari_path).is_dir():
        p.error(f"--minari-path {args.minari_path} is not a folder")

    from offline_rl.course import pen
    from offline_rl.course.claims import spearman
    from offline_rl.ope import FQEConfig
    from offline_rl.selection import select_runs
    from offline_rl.utils import configure_threads, versions, write_record

    configure_threads()
    t0, load_start = time.perf_counter(), os.getloadavg()
    folders, online = {}, {}
    for name, (algo, preset, overrides) in METHODS.items():
        out = Path(args.runs) / name.replace("%", "pct_").lower()
        print(f"training {name} ({algo}, preset {preset}, {overrides or 'no overrides'}) into {out}", flush=True)
        row = pen.train_run(algo, args.dataset, str(out), seed=args.seed, preset=preset, minari_path=args.minari_path,
                            steps=args.steps, eval_every=0, final_episodes=args.final_episodes, overrides=overrides)
        folders[name], online[name] = str(out), row["final_normalized_score"]
    train_seconds = time.perf_counter() - t0
    selection = select_runs(list(folders.values()), args.dataset, minari_path=args.minari_path,
                            fqe=FQEConfig(steps=args.fqe_steps, seed=args.seed))
    name_of = {folder: name for name, folder in folders.items()}
    fqe_order = [name_of[r["run"]] for r in selection.ranked]
    online_order = sorted(online, key=lambda n: -online[n])
    estimates = {name_of[r["run"]]: r for r in selection.ranked}
    pick, oracle = fqe_order[0], online_order[0]
    record = {
        "dataset": args.dataset, "seed": args.seed, "steps": args.steps, "final_episodes": args.final_episodes,
        "fqe_steps": args.fqe_steps, "methods": {n: {"algo": a, "preset": pr, "overrides": ov}
                                                 for n, (a, pr, ov) in METHODS.items()},
        "rows": [{"method": n, "run": Path(folders[n]).name, "fqe_value": estimates[n]["value"],
                  "fqe_ci": [estimates[n]["ci_low"], estimates[n]["ci_high"]], "fqe_possible": estimates[n]["possible"],
                  "fqe_rank": fqe_order.index(n) + 1, "online_normalized": online[n],
                  "online_rank": online_order.index(n) + 1} for n in METHODS],
        "fqe_order": fqe_order, "online_order": online_order, "pick": pick, "oracle_pick": oracle,
        "regret_normalized": online[oracle] - online[pick],
        "spearman_fqe_vs_online": spearman([estimates[n]["value"] for n in METHODS], [online[n] for n in METHODS]),
        "selection": selection.record(Path(args.json).parent), "behaviour_value": selection.behaviour_value,
        "train_seconds": train_seconds, "select_seconds": selection.seconds,
        "load_average_start": load_start, "load_average_end": os.getloadavg(), "versions": versions(),
        "command": "python bench/bench_select_pen.py " + " ".join(argv if argv is not None else sys.argv[1:]),
    }
    write_record(args.json, record)
    for r in record["rows"]:
        print(f"{r['method']:4s} FQE {r['fqe_value']:8.3f} [{r['fqe_ci'][0]:.3f}, {r['fqe_ci'][1]:.3f}] (rank "
              f"{r['fqe_rank']}); online normalized {r['online_normalized']:6.1f} (rank {r['online_rank']})")
    print(f"pick {pick}, oracle {oracle}: regret {record['regret_normalized']:.1f} normalized points; Spearman "
          f"{record['spearman_fqe_vs_online']:.2f}; wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
