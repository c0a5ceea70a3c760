"""IQL on the Adroit pen: quality over seeds (IQL tutorial / corl presets, BC) and speed against TorchRL.

Quality: each run is the documented command
    offline-rl train {iql|bc} --dataset D --minari-path P --preset X --steps 50000 --eval-every 1000 \
        --eval-episodes 20 --final-episodes 100 --seed S --out bench/runs/iql_pen/<algo>_<preset>_s<S>
run as a subprocess (one torch thread); a run whose summary.json exists is not rerun, so the script
resumes where it stopped. Reported: final 100-episode normalized score (x100, D4RL ref scores), its raw
return, the best of the 20-episode evaluations during training ("best"), mean +- std over seeds.

Speed, in the same benchmark run (the CPU is shared: numbers are noisy, ratios fairer than rates):
- `ab`: training iterations/s of our IQL step and TorchRL's (IQLLoss + MinariExperienceReplay), in ONE
  process, alternating blocks, so both see the same load; and evaluation episodes/s alternating our
  evaluate() (8 envs stepped together, as `offline-rl train`; the dataset's 100-step episodes) and the
  tutorial's one-rollout-per-episode evaluation (200-step episodes): per episode and per env step;
- `protocol`: wall time of the whole tutorial protocol (training, the evaluations every 1000 steps, the
  final 100 episodes) for our stack (the IQL tutorial seed-0 run above) and for TorchRL
  (bench/torchrl_iql_baseline.py with --torchrl-steps; below 50k its protocol time is extrapolated from
  its measured rates, and the table says so).

    python bench/bench_iql_pen.py --minari-path DIR        # the full protocol (DIR: a folder of Minari datasets)
    python bench/bench_iql_pen.py --steps 2000 --seeds 0 --torchrl-steps 1000     # a smoke run
Writes bench/results/iql_pen.json and prints a table.

DIR is a folder of Minari datasets holding the dataset (default $MINARI_DATASETS_PATH).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _env() -> dict:
    env = dict(os.environ)
    env.setdefault("OFFLINE_RL_THREADS", "1")
    env.setdefault("OMP_NUM_THREADS", env["OFFLINE_RL_THREADS"])
    env.setdefault("MUJOCO_GL", "egl")
    return env


def run_quality(args, algo: str, preset: str, seed: int) -> dict:
    out = Path(args.runs) / f"{algo}_{preset}_s{seed}"
    summary = out / "summary.json"
    wall = None
    if not summary.exists() and args.no_run:
        return {"algo": algo, "preset": preset, "seed": seed, "failed": "not run (--no-run)"}
    if not summary.exists():
        cmd = [sys.executable, "-m", "offline_rl.cli", "train", algo, "--dataset", args.dataset, "--preset", preset,
               "--steps", str(args.steps), "--eval-every", str(args.eval_every), "--eval-episodes",
               str(args.eval_episodes), "--final-episodes", str(args.final_episodes), "--seed", str(seed),
               "--out", str(out), "--overwrite", "--device", args.device, "--checkpoint-every", "0"]
        if args.minari_path:
            cmd += ["--minari-path", args.minari_path]
        print("$", " ".join(cmd), flush=True)
        t0 = time.perf_counter()
        with open(Path(args.runs) / f"{algo}_{preset}_s{seed}.log", "w") as log:
            rc = subprocess.run(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT).returncode
        wall = time.perf_counter() - t0
        if rc != 0:
            print(f"  FAILED (rc {rc}); see {log.name}", flush=True)
            return {"algo": algo, "preset": preset, "seed": seed, "failed": rc}
        (out / "bench_wall.json").write_text(json.dumps({"wall_seconds": wall}))
    s = json.loads(summary.read_text())
    wall_file = out / "bench_wall.json"
    if wall is None and wall_file.exists():
        wall = json.loads(wall_file.read_text())["wall_seconds"]
    curves = s["curves"]
    best = max(curves["eval_normalized_mean"]) if curves.get("eval_normalized_mean") else None
    row = {"algo": algo, "preset": preset, "seed": seed, "final_normalized_score": s["final_normalized_score"],
           "final_return_mean": s["final_return_mean"], "final_return_std": s["final_return_std"],
           "best_eval_normalized": best, "train_steps_per_s": s["train_steps_per_s"],
           "eval_episodes_per_s": s["eval_episodes_per_s"], "eval_steps_per_s": s["eval_steps_per_s"],
           "max_episode_steps": s["max_episode_steps"], "protocol_wall_seconds": wall, "steps": s["steps"],
           "dir": str(out)}
    print(f"  {algo}/{preset} seed {seed}: normalized {row['final_normalized_score']:.1f} (best {best}), "
          f"return {row['final_return_mean']:.1f}, {row['train_steps_per_s']:.0f} it/s", flush=True)
    return row


def _agg(rows: list[dict], key: str) -> dict | None:
    vals = [r[key] for r in rows if r.get(key) is not None]
    if not vals:
        return None
    return {"mean": float(np.mean(vals)), "std": float(np.std(vals)), "n": len(vals), "values": vals}


def speed_ab(args) -> dict:
    """Both stacks in one process, alternating blocks: training it/s and evaluation episodes/s."""
    import torch

    sys.path.insert(0, str(HERE))
    import torchrl_iql_baseline as trl

    from offline_rl.data import DatasetSpec, OfflineDataset
    from offline_rl.evaluation import evaluate
    from offline_rl.runs import build
    from offline_rl.utils import configure_threads

    configure_threads(int(_env()["OFFLINE_RL_THREADS"]))
    torch.manual_seed(0)
    rb, env, actor, loss, updater, opt = trl.build(args.dataset, args.minari_path, tempfile.mkdtemp(), None, 0)

    cpu = {}  # CPU seconds per iteration (time.process_time): less sensitive to time-slicing on a shared box

    def torchrl_block(n: int) -> float:
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            out = loss(rb.sample())
            total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
            opt.zero_grad()
            total.backward()
            opt.step()
            updater.step()
        cpu.setdefault("torchrl", []).append(n / (time.process_time() - c0))
        return n / (time.perf_counter() - t0)

    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)
    spec = DatasetSpec.from_dataset(ds)
    from offline_rl.updaters import compile_agent

    ours, sampler = build("iql", ds, seed=0)  # what `offline-rl train iql` builds and samples with
    agents = {"ours": ours}
    if args.compile_ab:  # what `offline-rl train --compile` applies (to an agent built the same way)
        agents["ours_compiled"] = compile_agent(build("iql", ds, seed=0)[0])

    def ours_block(agent, n: int, name: str = "") -> float:
        c0, t0 = time.process_time(), time.perf_counter()
        for _ in range(n):
            m = agent.train_step(sampler.sample())
        torch.stack(list(m.values())).tolist()  # what the shared loop does once per log window
        if name:
            cpu.setdefault(name, []).append(n / (time.process_time() - c0))
        return n / (time.perf_counter() - t0)

    torchrl_block(20)
    for a in agents.values():
        ours_block(a, 30)  # warm-up (and compilation)
    cpu.clear()
    rates = {"torchrl": [], **{k: [] for k in agents}}
    for _ in range(args.ab_blocks):
        rates["torchrl"].append(torchrl_block(args.ab_torchrl_iters))
        for k, a in agents.items():
            rates[k].append(ours_block(a, args.ab_ours_iters, k))
    ratios = {k: [o / t for o, t in zip(v, rates["torchrl"])] for k, v in rates.items() if k != "torchrl"}

    # Evaluation: alternate the tutorial's rollout evaluation and ours, same trained-for-a-while nets.
    ev = {"torchrl_eps_per_s": [], "torchrl_steps_per_s": [], "ours_eps_per_s": [], "ours_steps_per_s": []}
    policy = agents["ours"].policy()
    for i in range(args.ab_eval_blocks):
        rets, n, s = trl.evaluate(env, actor, args.ab_torchrl_episodes)
        ev["torchrl_eps_per_s"].append(len(rets) / s)
        ev["torchrl_steps_per_s"].append(n / s)
        res = evaluate(policy, spec.make_env, episodes=args.eval_episodes, num_envs=args.num_envs, seed=1000 + i)
        ev["ours_eps_per_s"].append(res.episodes_per_s)
        ev["ours_steps_per_s"].append(res.steps_per_s)
    med = {k: statistics.median(v) for k, v in ev.items()}
    # The whole tutorial protocol (steps, an evaluation of E episodes every K steps, F final episodes) at
    # the rates measured side by side: each stack with its own episodes (ours 100 steps, tutorial 200).
    n_episodes = (args.steps // args.eval_every if args.eval_every else 0) * args.eval_episodes + args.final_episodes
    protocol = {k: args.steps / statistics.median(rates[k]) + n_episodes / med["ours_eps_per_s"] for k in agents}
    protocol["torchrl"] = args.steps / statistics.median(rates["torchrl"]) + n_episodes / med["torchrl_eps_per_s"]
    return {"protocol_seconds_estimate": protocol,
            "protocol_ratio_estimate": {k: protocol["torchrl"] / protocol[k] for k in agents},
            "train_it_per_s": rates, "train_ratio": ratios, "train_it_per_cpu_s": cpu,
            "train_ratio_cpu_median": {k: statistics.median(cpu[k]) / statistics.median(cpu["torchrl"])
                                       for k in agents},
            "train_ratio_median": {k: statistics.median(v) for k, v in ratios.items()},
            "eval": ev, "eval_median": med,
            "eval_episode_ratio": med["ours_eps_per_s"] / med["torchrl_eps_per_s"],
            "eval_env_step_ratio": med["ours_steps_per_s"] / med["torchrl_steps_per_s"],
            "episode_steps": {"ours": spec.max_episode_steps, "torchrl": 200}}


def torchrl_protocol(args) -> dict:
    out = Path(args.runs) / f"torchrl_{args.torchrl_steps}.json"
    if not out.exists() and args.no_run:
        return {"failed": "not run (--no-run)"}
    if not out.exists():
        cmd = [sys.executable, str(HERE / "torchrl_iql_baseline.py"), "--dataset", args.dataset, "--steps",
               str(args.torchrl_steps), "--eval-every", str(args.eval_every), "--eval-episodes",
               str(args.eval_episodes), "--final-episodes", str(args.final_episodes), "--json", str(out)]
        if args.minari_path:
            cmd += ["--minari-path", args.minari_path]
        print("$", " ".join(cmd), flush=True)
        with open(Path(args.runs) / "torchrl.log", "w") as log:
            rc = subprocess.run(cmd, env=_env(), stdout=log, stderr=subprocess.STDOUT).returncode
        if rc != 0:
            return {"failed": rc}
    r = json.loads(out.read_text())
    # The whole tutorial protocol at its measured rates (exact when torchrl_steps == steps).
    n_evals = args.steps // args.eval_every if args.eval_every else 0
    episodes = n_evals * args.eval_episodes + args.final_episodes
    r["protocol_seconds_at_full_budget"] = (args.steps / r["train_steps_per_s"]
                                           + episodes / r["eval_episodes_per_s"])
    r["protocol_extrapolated"] = args.torchrl_steps != args.steps
    return r


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="dapg/pen/expert-25ep-v0")
    p.add_argument("--minari-path", default=os.environ.get("MINARI_DATASETS_PATH"),
                   help="a folder of Minari datasets holding --dataset (default $MINARI_DATASETS_PATH)")
    p.add_argument("--steps", type=int, default=50_000)
    p.add_argument("--eval-every", type=int, default=1000)
    p.add_argument("--eval-episodes", type=int, default=20)
    p.add_argument("--final-episodes", type=int, default=100)
    p.add_argument("--seeds", type=int, nargs="*", default=[0, 1, 2], help="seeds of IQL tutorial and BC")
    p.add_argument("--corl-seeds", type=int, nargs="*", default=None, help="seeds of IQL corl (default --seeds)")
    p.add_argument("--no-bc", action="store_true")
    p.add_argument("--device", default="cpu")
    p.add_argument("--torchrl-steps", type=int, default=None, help="TorchRL protocol budget (default --steps; "
                   "0 skips it); below --steps its protocol time is extrapolated from its rates")
    p.add_argument("--no-ab", action="store_true", help="skip the interleaved speed comparison")
    p.add_argument("--compile-ab", action="store_true", help="also time our step under torch.compile")
    p.add_argument("--ab-blocks", type=int, default=4)
    p.add_argument("--ab-torchrl-iters", type=int, default=150)
    p.add_argument("--ab-ours-iters", type=int, default=600)
    p.add_argument("--ab-eval-blocks", type=int, default=2)
    p.add_argument("--ab-torchrl-episodes", type=int, default=4)
    p.add_argument("--num-envs", type=int, default=8,
                   help="envs stepped together in our `ab` evaluation (8, as the CLI)")
    p.add_argument("--runs", default=str(HERE / "runs" / "iql_pen"))
    p.add_argument("--json", default=str(HERE / "results" / "iql_pen.json"))
    p.add_argument("--order", default="quality,ab,torchrl", help="which parts, in which order")
    p.add_argument("--no-run", action="store_true", help="quality: only collect the runs that exist")
    p.add_argument("--reuse-ab", default=None, metavar="JSON", help="take the `ab` part from an earlier result")
    args = p.parse_args(argv)
    if args.torchrl_steps is None:
        args.torchrl_steps = args.steps
    corl_seeds = args.seeds if args.corl_seeds is None else args.corl_seeds
    Path(args.runs).mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    result = {"dataset": args.dataset, "protocol": {k: getattr(args, k) for k in (
        "steps", "eval_every", "eval_episodes", "final_episodes")}, "seeds": args.seeds, "corl_seeds": corl_seeds,
        "threads": int(_env()["OFFLINE_RL_THREADS"]), "load_average_start": os.getloadavg()}
    plan = []  # seed by seed, so a benchmark cut short still has matched IQL/BC pairs
    for s in sorted(set(args.seeds) | set(corl_seeds)):
        plan += [("iql", "tutorial", s)] if s in args.seeds else []
        plan += [("bc", "tutorial", s)] if s in args.seeds and not args.no_bc else []
    plan += [("iql", "corl", s) for s in corl_seeds]
    for part in args.order.split(","):
        if part == "quality":
            rows = [run_quality(args, *x) for x in plan]
            result["runs"] = rows
            groups = {}
            for r in rows:
                if "failed" not in r:
                    groups.setdefault(f"{r['algo']}/{r['preset']}", []).append(r)
            result["quality"] = {g: {k: _agg(rs, k) for k in ("final_normalized_score", "final_return_mean",
                                                              "best_eval_normalized", "train_steps_per_s",
                                                              "eval_episodes_per_s", "protocol_wall_seconds")}
                                 for g, rs in groups.items()}
        elif part == "ab" and args.reuse_ab:
            result["ab"] = json.loads(Path(args.reuse_ab).read_text())["ab"]
            result["ab"]["reused_from"] = args.reuse_ab
        elif part == "ab" and not args.no_ab:
            print("interleaved speed comparison ...", flush=True)
            result["ab"] = speed_ab(args)
        elif part == "torchrl" and args.torchrl_steps:
            result["torchrl_protocol"] = torchrl_protocol(args)
    result["load_average_end"] = os.getloadavg()
    result["bench_seconds"] = time.perf_counter() - t_start
    from offline_rl.utils import versions, write_record

    result["versions"] = versions()
    write_record(args.json, result)
    print_table(result)
    print(f"\nwritten to {args.json}")
    return 0


def print_table(r: dict) -> None:
    def f(a, digits=1):
        return "-" if a is None else f"{a['mean']:.{digits}f} +- {a['std']:.{digits}f} (n={a['n']})"

    print(f"\nIQL on {r['dataset']} ({r['protocol']['steps']} steps, final {r['protocol']['final_episodes']} "
          f"episodes, load average {r['load_average_start'][0]:.1f} -> {r['load_average_end'][0]:.1f})")
    if "quality" in r:
        print(f"{'run':<14} {'final normalized':>24} {'final return':>26} {'best eval (20 ep)':>24} {'it/s':>16}")
        for g, q in r["quality"].items():
            print(f"{g:<14} {f(q['final_normalized_score']):>24} {f(q['final_return_mean']):>26} "
                  f"{f(q['best_eval_normalized']):>24} {f(q['train_steps_per_s'], 0):>16}")
    if "ab" in r:
        ab = r["ab"]
        for k, v in ab["train_ratio_median"].items():
            print(f"training it/s, {k} / torchrl (interleaved, median of {len(ab['train_ratio'][k])}): {v:.2f}x  "
                  f"(ours {statistics.median(ab['train_it_per_s'][k]):.0f}, torchrl "
                  f"{statistics.median(ab['train_it_per_s']['torchrl']):.0f} it/s)")
        for k, v in ab["train_ratio_cpu_median"].items():
            c = ab["train_it_per_cpu_s"]
            print(f"training it per CPU-second, {k} / torchrl: {v:.2f}x (ours {statistics.median(c[k]):.0f}, "
                  f"torchrl {statistics.median(c['torchrl']):.0f} it per CPU-s)")
        m = ab["eval_median"]
        print(f"evaluation: ours {m['ours_eps_per_s']:.2f} episodes/s ({ab['episode_steps']['ours']} steps), "
              f"torchrl {m['torchrl_eps_per_s']:.2f} episodes/s (200 steps): {ab['eval_episode_ratio']:.2f}x per "
              f"episode, {ab['eval_env_step_ratio']:.2f}x per env step ({m['ours_steps_per_s']:.0f} vs "
              f"{m['torchrl_steps_per_s']:.0f} steps/s)")
        for k, v in ab["protocol_ratio_estimate"].items():
            print(f"whole protocol at these rates: {k} {ab['protocol_seconds_estimate'][k]:.0f} s, torchrl "
                  f"{ab['protocol_seconds_estimate']['torchrl']:.0f} s: {v:.2f}x")
    tp = r.get("torchrl_protocol")
    if tp and "failed" not in tp:
        ours = (r.get("quality", {}).get("iql/tutorial") or {}).get("protocol_wall_seconds")
        print(f"TorchRL protocol: {tp['train_steps_per_s']:.0f} it/s, {tp['eval_episodes_per_s']:.2f} episodes/s, "
              f"final return {tp['final']['return_mean'] if tp.get('final') else float('nan'):.1f} "
              f"({tp['steps']} steps, 200-step episodes); whole protocol "
              f"{tp['protocol_seconds_at_full_budget']:.0f} s" + (" (extrapolated)" if tp["protocol_extrapolated"]
                                                                  else ""))
        if ours:
            print(f"our whole protocol (IQL tutorial, wall incl. start-up): {ours['mean']:.0f} s -> "
                  f"{tp['protocol_seconds_at_full_budget'] / ours['mean']:.2f}x faster")


if __name__ == "__main__":
    sys.exit(main())
