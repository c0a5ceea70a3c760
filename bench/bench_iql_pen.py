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

Mixed-quality data (`--mixed`, lesson 5's record): IQL (tutorial), BC (tutorial) and the Decision Transformer
(preset `small`, 3,000 steps, no evaluation during training; its seeds `--dt-seeds`, default `--seeds`) on
`dapg/pen/mixed-v0` over seeds, the tutorial
protocol for IQL and BC; then IQL's beta x expectile sweep (beta 0.03, 0.3, 3 x tau 0.7, 0.9, and BC) at a shorter
budget (`--sweep-steps`, `--sweep-seeds`). Every run is `offline-rl train ...` through
`offline_rl.course.pen.train_run`, spread over `--workers` processes (one torch thread each); runs whose
summary.json exists are reused, interrupted ones resume from their checkpoint. For each IQL run the record
also holds how much of the actor's advantage weight falls on the best quarter of the episodes.

    python bench/bench_iql_pen.py --mixed --minari-path DIR     # -> bench/results/pen_mixed.json
    python bench/bench_iql_pen.py --mixed --minari-path DIR --stages table   # the table only
    python bench/bench_iql_pen.py --mixed --markdown            # the README's pen tables, from the record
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

    from offline_rl.algos.iql_continuous import make_agent, make_sampler
    from offline_rl.data import DatasetSpec, OfflineDataset
    from offline_rl.evaluation import evaluate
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

    agents = {"ours": make_agent(spec)}
    if args.compile_ab:  # what `offline-rl train --compile` applies
        agents["ours_compiled"] = compile_agent(make_agent(spec))
    sampler = make_sampler(ds, agents["ours"], seed=0)  # what `offline-rl train iql` samples with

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


def run_mixed(args) -> dict:
    """IQL, BC and DT on mixed-quality data over seeds, then the beta x expectile sweep: the record that
    lesson 5 (and lesson 6) read. Written after each stage, so a bench cut short keeps what finished."""
    from offline_rl.course import pen
    from offline_rl.data import OfflineDataset
    from offline_rl.parallel import run_parallel

    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)
    protocol = {k: getattr(args, k) for k in ("steps", "eval_every", "eval_episodes", "final_episodes")}
    dt_protocol = dict(protocol, steps=args.dt_steps, eval_every=0)
    args.dt_preset = None if args.dt_preset in (None, "none", "default") else args.dt_preset
    sweep_protocol = dict(pen.SWEEP_PROTOCOL, steps=args.sweep_steps, final_episodes=args.sweep_final_episodes)
    runs = Path(args.runs)
    common = {"dataset": args.dataset, "minari_path": args.minari_path, "device": args.device}

    def job(algo, preset, seed, proto, overrides=None, tag=""):
        name = f"{algo}_{preset or 'default'}{tag}_s{seed}"
        return dict(algo=algo, preset=preset, seed=seed, out=str(runs / name), overrides=overrides or {},
                    **common, **proto)

    order = [x for x in args.stages.split(",") if x]
    unknown = set(order) - {"table", "dt", "sweep"}
    if unknown:
        raise SystemExit(f"--stages: unknown stage(s) {', '.join(sorted(unknown))}; choose from table, dt, sweep")
    tag = f"_{args.sweep_steps // 1000}k"
    sweep = [job("iql", "tutorial", s, sweep_protocol, {"beta": b, "expectile": t}, tag=f"{tag}_b{b:g}_t{t:g}")
             for s in args.sweep_seeds for t in pen.SWEEP_EXPECTILES for b in pen.SWEEP_BETAS]
    sweep += [job("bc", "tutorial", s, sweep_protocol, tag=tag) for s in args.sweep_seeds]
    by_stage = {"table": [j for s in args.seeds for j in (job("iql", "tutorial", s, protocol),
                                                          job("bc", "tutorial", s, protocol))],
                "dt": [job("dt", args.dt_preset, s, dt_protocol) for s in
                       (args.seeds if args.dt_seeds is None else args.dt_seeds)],
                "sweep": sweep}
    stages = [(name, by_stage[name]) for name in order]
    command = "python bench/bench_iql_pen.py " + " ".join(sys.argv[1:])
    extra = {"dataset_facts": pen.dataset_facts(ds), "dt_protocol": dt_protocol, "dt_preset": args.dt_preset,
             "sweep_protocol": sweep_protocol,
             "seeds": args.seeds, "sweep_seeds": args.sweep_seeds, "workers": args.workers,
             "dt_seeds": args.seeds if args.dt_seeds is None else args.dt_seeds,
             "threads": int(_env()["OFFLINE_RL_THREADS"]), "load_average_start": os.getloadavg()}
    rows: list[dict] = []
    t0 = time.perf_counter()
    for stage, jobs in stages:
        print(f"{stage}: {len(jobs)} runs over {args.workers} workers", flush=True)
        for j in jobs:
            print("  $ offline-rl " + " ".join(pen.train_argv(j["algo"], j["dataset"], j["out"], j["seed"],
                                                               j["preset"], j["minari_path"], j["steps"],
                                                               j["eval_every"], j["eval_episodes"],
                                                               j["final_episodes"], j["overrides"])), flush=True)
        os.environ.update({k: v for k, v in _env().items() if k in ("MUJOCO_GL",)})
        got = run_parallel(pen.train_run, jobs, workers=args.workers, desc=stage)
        for r in got:
            r["stage"] = stage
            if r["algo"] == "iql":  # where the actor's weight goes: the best quarter of the episodes vs the rest
                w = pen.weight_stats_of_run(r["dir"], ds)
                r["top_weight_share"] = w["top_weight_share"]
                r["weights"] = w
            print(f"  {r['algo']} {r['overrides'] or ''} seed {r['seed']} ({r['steps']} steps): normalized "
                  f"{r['final_normalized_score']:.1f}" + (f", best quarter's weight share {r['top_weight_share']:.2f}"
                                                           if "top_weight_share" in r else ""), flush=True)
        rows += got
        extra.update(load_average_end=os.getloadavg(), bench_seconds=time.perf_counter() - t0,
                     summary=summarize_mixed(rows))
        pen.write_record(args.json, args.dataset, protocol, rows, command, **extra)
        print(f"  record written to {args.json}", flush=True)
    print_mixed(json.loads(Path(args.json).read_text()))
    return extra


def summarize_mixed(rows: list[dict]) -> dict:
    """Mean +- std over seeds for each (algo, overrides, steps) setting."""
    groups: dict[str, list[dict]] = {}
    for r in rows:
        over = ",".join(f"{k}={v:g}" if isinstance(v, (int, float)) else f"{k}={v}"
                        for k, v in sorted((r.get("overrides") or {}).items()))
        groups.setdefault(f"{r['algo']}/{r['preset'] or 'default'}/{r['steps']}" + (f"/{over}" if over else ""),
                          []).append(r)
    out = {}
    for g, rs in groups.items():
        out[g] = {k: _agg(rs, k) for k in ("final_normalized_score", "final_return_mean", "best_eval_normalized",
                                           "train_seconds", "wall_seconds", "top_weight_share")}
        out[g]["seeds"] = [r["seed"] for r in rs]
    return out


def print_mixed(rec: dict) -> None:
    f = rec["dataset_facts"]
    print(f"\n{rec['dataset']}: data mean {f['normalized_mean']:.1f}, best quarter {f['top_normalized_mean']:.1f}, "
          f"rest {f['rest_normalized_mean']:.1f} (normalized); load average {rec['load_average_start'][0]:.1f} -> "
          f"{rec['load_average_end'][0]:.1f}")
    print(f"{'setting':<44} {'final normalized':>26} {'best eval':>22} {'weight share':>14}")
    for g, q in rec["summary"].items():
        fn, be, ws = q["final_normalized_score"], q["best_eval_normalized"], q["top_weight_share"]
        print(f"{g:<44} {fn['mean']:>8.1f} +- {fn['std']:5.1f} (n={fn['n']}) "
              + (f"{be['mean']:>12.1f} +- {be['std']:5.1f}" if be else f"{'-':>22}")
              + (f"{ws['mean']:>14.2f}" if ws else f"{'-':>14}"))


def markdown_mixed(rec: dict) -> str:
    """The README's pen tables, from a record (never typed in): the seeds table and the sweep."""
    from offline_rl.course import pen

    f, proto, runs = rec["dataset_facts"], rec["protocol"], rec["runs"]

    def cell(rows, key, digits=1, values=True):
        v = [r[key] for r in rows if r.get(key) is not None]
        if not v:
            return "—"
        mu, sd = pen.mean_std(v)
        shown = f" ({', '.join(f'{x:.{digits}f}' for x in v)})" if values and len(v) > 1 else ""
        return f"{mu:.{digits}f} ± {sd:.{digits}f}{shown}" if len(v) > 1 else f"{mu:.{digits}f}"

    ep_steps = next((r["max_episode_steps"] for r in runs if r.get("max_episode_steps")), "?")
    lines = [f"`{rec['dataset']}`: {f['episodes']} episodes; normalized episode returns: mean "
             f"{f['normalized_mean']:.1f}, best quarter {f['top_normalized_mean']:.1f}, the rest "
             f"{f['rest_normalized_mean']:.1f}. IQL and BC: "
             f"{proto['steps']} iterations, {proto['eval_episodes']} evaluation episodes every {proto['eval_every']}, "
             f"final {proto['final_episodes']} episodes of {ep_steps} steps; "
             + (f"DT (preset `{rec.get('dt_preset')}`): {rec['dt_protocol']['steps']} steps, final "
                f"{rec['dt_protocol']['final_episodes']} episodes. " if pen.select_all(runs, "dt") else
                "no DT run in this record. ")
             + "Mean ± std over seeds (population std); per-seed values in brackets.", "",
             "| run | seeds | final normalized | final raw return | best 20-episode eval (online max, not an offline "
             "choice) | weight on the best quarter |"
             " train time per run |",
             "|---|---|---|---|---|---|---|"]
    for algo, steps, name in (("iql", proto["steps"], "IQL `tutorial`"), ("bc", proto["steps"], "BC `tutorial`"),
                              ("dt", rec["dt_protocol"]["steps"], f"DT `{rec.get('dt_preset') or 'default'}`")):
        rows = [r for r in pen.select(runs, algo, {}, steps=steps)]
        if not rows:
            continue
        share = cell(rows, "top_weight_share", 2, values=False)
        t = pen.mean_std([r["train_seconds"] for r in rows])[0]
        lines.append(f"| {name} | {', '.join(str(r['seed']) for r in rows)} | {cell(rows, 'final_normalized_score')} | "
                     f"{cell(rows, 'final_return_mean', 0, values=False)} | "
                     f"{cell(rows, 'best_eval_normalized', values=False)} | {share} | {t / 60:.0f} min |")
    sp = rec.get("sweep_protocol")
    grid = pen.sweep_grid(runs, sp["steps"]) if sp else {}
    if grid:
        bc = pen.select(runs, "bc", {}, steps=sp["steps"])
        lines += ["", f"IQL's beta x expectile sweep ({sp['steps']} iterations, final {sp['final_episodes']} episodes, "
                      f"seed(s) {', '.join(map(str, rec.get('sweep_seeds', [])))}): final normalized score "
                      "(weight on the best quarter)" + (f"; BC at the same budget {cell(bc, 'final_normalized_score')}"
                                                         if bc else ""), "",
                  "| beta | " + " | ".join(f"tau {t:g}" for t in pen.SWEEP_EXPECTILES) + " |",
                  "|---|" + "---|" * len(pen.SWEEP_EXPECTILES)]
        for b in pen.SWEEP_BETAS:
            cells = []
            for t in pen.SWEEP_EXPECTILES:
                g = grid.get((b, t))
                cells.append("—" if g is None else f"{g['mean']:.1f}" + (f" ± {g['std']:.1f}" if len(g["scores"]) > 1
                                                                          else "")
                             + (f" ({g['top_weight_share']:.2f})" if g["top_weight_share"] is not None else ""))
            lines.append(f"| {b:g} | " + " | ".join(cells) + " |")
    lines += ["", f"From `bench/results/pen_mixed.json` (`{rec['command']}`; load average "
                  f"{rec['load_average_start'][0]:.1f} -> {rec['load_average_end'][0]:.1f})."]
    return "\n".join(lines)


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
    p.add_argument("--mixed", action="store_true", help="the mixed-quality record instead (dataset dapg/pen/mixed-v0, "
                   "IQL/BC/DT over --seeds, then the beta x expectile sweep) -> bench/results/pen_mixed.json")
    p.add_argument("--workers", type=int, default=2, help="--mixed: runs trained at once (one process each)")
    p.add_argument("--markdown", action="store_true", help="--mixed: print the README tables of the record only")
    p.add_argument("--dt-steps", type=int, default=3000, help="--mixed: DT training steps")
    p.add_argument("--stages", default="table,dt,sweep", help="--mixed: which parts (table: IQL and BC over "
                   "--seeds; dt: the DT over --seeds; sweep: beta x expectile and BC over --sweep-seeds)")
    p.add_argument("--dt-seeds", type=int, nargs="*", default=None, help="--mixed: the DT's seeds (default --seeds)")
    p.add_argument("--sweep-steps", type=int, default=10_000)
    p.add_argument("--dt-preset", default="small", help="--mixed: the DT's preset (small: embedding 64, 2 layers; "
                   "'none': the default config)")
    p.add_argument("--sweep-final-episodes", type=int, default=100)
    p.add_argument("--sweep-seeds", type=int, nargs="*", default=[0])
    args = p.parse_args(argv)
    if args.mixed and args.markdown:
        print(markdown_mixed(json.loads(Path(args.json if "--json" in (sys.argv[1:] if argv is None else argv)
                                             else HERE / "results" / "pen_mixed.json").read_text())))
        return 0
    if args.mixed:
        argv_list = list(sys.argv[1:] if argv is None else argv)
        if "--dataset" not in argv_list:
            args.dataset = "dapg/pen/mixed-v0"
        if "--runs" not in argv_list:
            args.runs = str(HERE / "runs" / "pen_mixed")
        if "--json" not in argv_list:
            args.json = str(HERE / "results" / "pen_mixed.json")
        Path(args.runs).mkdir(parents=True, exist_ok=True)
        run_mixed(args)
        print(f"\nwritten to {args.json}")
        return 0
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
