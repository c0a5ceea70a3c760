"""Training speed of IQL on the Adroit pen against TorchRL, and against its own limit (the matmul floor).

Everything runs in ONE process on one torch thread, in alternating blocks, so every variant sees the same
load on a shared machine; each block's rate is divided by the TorchRL block of the same round, and the
median over rounds is reported, per wall-second and per CPU-second (`time.process_time`, which
time-slicing by other jobs distorts less). Variants (all the tutorial preset, [128, 128], batch 256):

- `torchrl`: bench/torchrl_iql_baseline.py's stack (TorchRL 0.15 IQLLoss, ReLU MLPs, SoftUpdate, Adam,
  MinariExperienceReplay + SamplerWithoutReplacement): the reference, 1x;
- `eager`: our `train_step` on `make_sampler`'s batches (EpochSampler), what `offline-rl train iql` runs (goal a);
- `old` (with --old-rev REV): the continuous IQL file of git revision REV (the flat-parameter, private
  fused-Adam version) on the same batches: is there a regression from removing it?;
- `compiled`: `offline_rl.updaters.compile_agent` (what `train --compile` applies; goal b);
- `compiled_whole_step` (with --whole-step): torch.compile over a function doing the whole update (loss,
  backward, Adam, Polyak), to see whether compiling more than the loss buys anything;
- `stacked_K`: K seeds in one process (`offline_rl.stacked`, what `train --seeds` runs), reported per seed
  as K x stacked steps/s (goal c);
- `stacked_compiled_K` (with --stack-compiled K ...): the same K stacked tensors updated by
  `functional_step.StackedFunctionalStep`, the vmapped loss, the gradient of the K losses' sum, Adam and Polyak
  as one pure function under torch.compile(fullgraph=True) (issue 30); `stacked_compiled_pergrad_K` (with
  --per-seed-grad K) the same with the gradient taken inside vmap.
The cold compile of each compiled form (seconds to its first step, with an empty Inductor cache of the run's
own unless --warm-cache) is in the record's `compile_seconds_by_variant`; pin the process to one core with
`taskset -c 0` (the record names the cores it ran on, `cores`).

The limit: torch.profiler sums the self time of the matrix products (aten::mm/addmm/bmm/baddbmm) of one
step; their sum is the fp32 floor of a step on this core, `floor it/s` its inverse, and `fraction of
floor` = floor time / measured CPU time per step. Evaluation: our `evaluate` (8 envs, batched policy
calls) in env steps per CPU-second against raw MuJoCo, `mj_step(model, data, nstep=frame_skip)` (one env
step of physics, nothing else), per CPU-second. `--compile-check` trains an eager and a compiled agent
from the same weights on the same batches and records the largest parameter difference along the way.

    python bench/bench_speed.py --minari-path ../shared/data/minari --whole-step --stack 4 8 16 --update-readme
    taskset -c 0 python bench/bench_speed.py --stack 4 8 16 --stack-compiled 4 8 --per-seed-grad 4 --update-readme
(`--old-rev REV` also times the continuous IQL of an older revision; dd6f272, the one the 2026-12-15 table
used, no longer imports since the refactor removed its PackedSampler.)
Writes bench/results/speed.json; `--update-readme` rewrites the table between the speed markers in
bench/README.md, and the pen rows between the pen-speed-readme markers of docs/benchmarks.md, from that file
(`--table-only` does that from an existing speed.json, running nothing).
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MATMULS = ("aten::mm", "aten::addmm", "aten::bmm", "aten::baddbmm")
START, END = "<!-- speed-table:start (bench/bench_speed.py --update-readme writes this) -->", "<!-- speed-table:end -->"


def _load_old_iql(rev: str):
    """offline_rl/algos/iql_continuous.py as it was at git revision `rev`, imported as its own module."""
    src = subprocess.run(["git", "-C", str(ROOT), "show", f"{rev}:offline_rl/algos/iql_continuous.py"],
                         check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp()) / "old_iql_continuous.py"
    path.write_text(src)
    spec = importlib.util.spec_from_file_location("old_iql_continuous", path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod  # (dataclasses look their module up there)
    spec.loader.exec_module(mod)
    return mod


def _sync(metrics: dict) -> None:
    import torch

    torch.stack([v.reshape(-1)[0] for v in metrics.values()]).tolist()  # the loop's one sync per log window


def matmul_profile(step, n: int) -> dict:
    """Profile `n` calls of `step`: matmul self time and all self time per step (ms)."""
    from torch.profiler import ProfilerActivity, profile

    for _ in range(5):
        step()
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for _ in range(n):
            step()
    ev = prof.key_averages()
    by = {e.key: e.self_cpu_time_total / n / 1000.0 for e in ev if e.key in MATMULS}
    total = sum(e.self_cpu_time_total for e in ev) / n / 1000.0
    calls = sum(e.count for e in ev if e.key in MATMULS) / n
    return {"matmul_ms": sum(by.values()), "matmul_ms_by_op": by, "profiled_total_ms": total,
            "matmul_calls_per_step": calls}


def matmul_calls(step) -> list[tuple[str, list, list]]:
    """The matrix products one call of `step` makes: (op, input shapes, input strides), from torch.profiler."""
    from torch.profiler import ProfilerActivity, profile

    step()
    with profile(activities=[ProfilerActivity.CPU], record_shapes=True) as prof:
        step()
    return [(e.name, [list(x) for x in e.input_shapes[:3]], [list(x) for x in e.structured_input_strides[:3]])
            for e in prof.events() if e.name in MATMULS]


class MatmulReplay:
    """The same matrix products (shapes and strides as recorded), alone: the fp32 floor of a step."""

    def __init__(self, calls):
        import torch

        self.calls = []
        for name, shapes, strides in calls:
            n_in = 3 if name in ("aten::addmm", "aten::baddbmm") else 2
            ts = [torch.randn(1 + sum((n - 1) * k for n, k in zip(sh, st))).as_strided(sh, st)
                  for sh, st in zip(shapes[:n_in], strides[:n_in])]  # (strides 0 of broadcast biases included)
            self.calls.append((getattr(torch.ops.aten, name.split("::")[1]).default, ts))

    def cpu_seconds_per_step(self, n: int) -> float:
        for _ in range(2):
            self._once()
        c0 = time.process_time()
        for _ in range(n):
            self._once()
        return (time.process_time() - c0) / n

    def _once(self) -> None:
        for op, ts in self.calls:
            op(*ts)


def run(args) -> dict:
    import torch

    sys.path.insert(0, str(HERE))
    import torchrl_iql_baseline as trl

    from offline_rl.data import DatasetSpec, OfflineDataset
    from offline_rl.functional_step import StackedFunctionalStep
    from offline_rl.networks import polyak_update
    from offline_rl.runs import build
    from offline_rl.updaters import compile_agent, make_updater
    from offline_rl.utils import seed_everything, versions

    torch.set_num_threads(1)
    result = {"dataset": args.dataset, "threads": torch.get_num_threads(), "load_average_start": os.getloadavg(),
              "command": "python bench/bench_speed.py " + " ".join(sys.argv[1:]), "versions": versions(),
              "started": time.strftime("%Y-%m-%d %H:%M:%S"), "cores": sorted(os.sched_getaffinity(0)),
              "inductor_cache": "the machine's Inductor cache, warm" if args.warm_cache else
              "cold, a fresh Inductor cache of this run's own"}
    ds = OfflineDataset.from_minari(args.dataset, minari_path=args.minari_path)
    spec = DatasetSpec.from_dataset(ds)

    # ---- the variants, each a `block(n) -> (steps/s wall, steps per CPU-s, seed-steps per step)`
    torch.manual_seed(0)
    rb, env, actor, loss, updater, opt = trl.build(args.dataset, args.minari_path, tempfile.mkdtemp(), None, 0)

    def torchrl_step():
        out = loss(rb.sample())
        total = out["loss_actor"] + out["loss_qvalue"] + out["loss_value"]
        opt.zero_grad()
        total.backward()
        opt.step()
        updater.step()

    def agent_and_sampler(seed: int):
        return build("iql", ds, seed)  # seed_everything(seed), the tutorial preset, its sampler

    steppers: dict[str, tuple] = {}  # name -> (step function returning metrics or None, seed-steps per call)
    eager, eager_sampler = agent_and_sampler(0)
    steppers["eager"] = (lambda: eager.train_step(eager_sampler.sample()), 1)
    if args.old_rev:
        old_mod = _load_old_iql(args.old_rev)
        _, old_sampler = build("iql", ds, 0)  # seed 0's batches, as the eager agent's
        seed_everything(0)
        old = old_mod.make_agent(spec)  # the old revision's own agent (its module, not this package's build)
        steppers["old"] = (lambda: old.train_step(old_sampler.sample()), 1)
    comp, comp_sampler = agent_and_sampler(0)
    compile_agent(comp)
    t0 = time.perf_counter()
    comp.train_step(comp_sampler.sample())
    result["compile_seconds"] = time.perf_counter() - t0
    result["compile_seconds_by_variant"] = {"compiled": result["compile_seconds"]}
    steppers["compiled"] = (lambda: comp.train_step(comp_sampler.sample()), 1)
    if args.whole_step:  # torch.compile over the whole update (loss, backward, Adam, Polyak), for comparison
        whole, whole_sampler = agent_and_sampler(0)

        def update(batch):
            loss, metrics = whole.loss(batch)
            loss.backward()
            whole.optimizer.step()
            whole.optimizer.zero_grad(set_to_none=True)
            polyak_update(whole.q_target, whole.q, whole.config.target_tau)
            return metrics

        update = torch.compile(update, dynamic=False)
        steppers["compiled_whole_step"] = (lambda: update(whole_sampler.sample()), 1)
    for k in args.stack:  # K seeds built one by one, stacked as `train --seeds` stacks them
        built = [agent_and_sampler(s) for s in range(k)]
        st, ss = make_updater([a for a, _ in built], [s for _, s in built])
        steppers[f"stacked_{k}"] = ((lambda st=st, ss=ss: st.train_step(ss.sample())), k)
    for k in args.stack_compiled:  # issue 30: the same stacked tensors, one compiled pure function
        for per_seed_grad in (False, True) if k in args.per_seed_grad else (False,):
            name = f"stacked_compiled_{'pergrad_' if per_seed_grad else ''}{k}"
            built = [agent_and_sampler(s) for s in range(k)]
            st, ss = make_updater([a for a, _ in built], [s for _, s in built])
            st.train_step = StackedFunctionalStep(st, per_seed_grad=per_seed_grad)
            t0 = time.perf_counter()
            st.train_step(ss.sample())
            result["compile_seconds_by_variant"][name] = time.perf_counter() - t0
            print(f"{name}: compiled in {result['compile_seconds_by_variant'][name]:.0f} s", flush=True)
            steppers[name] = ((lambda st=st, ss=ss: st.train_step(ss.sample())), k)
    print(f"compiled in {result['compile_seconds']:.0f} s; variants: torchrl, {', '.join(steppers)}", flush=True)

    def block(fn, n: int) -> tuple[float, float]:
        c0, t0 = time.process_time(), time.perf_counter()
        m = None
        for _ in range(n):
            m = fn()
        if m is not None:
            _sync(m)
        return n / (time.perf_counter() - t0), n / (time.process_time() - c0)

    for _ in range(10):  # warm-up: allocator, first kernels
        torchrl_step()
        for fn, _ in steppers.values():
            fn()
    names = ["torchrl", *steppers]
    wall = {k: [] for k in names}
    cpu = {k: [] for k in names}
    loads = []
    replays = {name: MatmulReplay(matmul_calls(steppers[name][0])) for name in ("eager", "compiled", *[
        f"stacked_{k}" for k in args.stack], *[n for n in steppers if n.startswith("stacked_compiled")])}
    floor_cpu: dict[str, list[float]] = {k: [] for k in replays}
    for r in range(args.rounds):
        w, c = block(torchrl_step, args.torchrl_iters)
        wall["torchrl"].append(w)
        cpu["torchrl"].append(c)
        for name, (fn, per) in steppers.items():
            n = max(1, args.ours_iters // per)
            w, c = block(fn, n)
            wall[name].append(w * per)  # seed-steps per second
            cpu[name].append(c * per)
        # the limit in the same round (same load): the step's matrix products alone, per seed-step
        for name, rep in replays.items():
            floor_cpu[name].append(rep.cpu_seconds_per_step(max(4, args.ours_iters // 4 // steppers[name][1]))
                                   / steppers[name][1])
        loads.append(os.getloadavg()[0])
        print(f"round {r + 1}/{args.rounds}: " + ", ".join(f"{k} {wall[k][-1]:.0f}" for k in names) +
              f" seed-steps/s; matmuls alone {1000 * floor_cpu['eager'][-1]:.2f} ms/step (load {loads[-1]:.1f})",
              flush=True)
    ratio_wall = {k: statistics.median(w / t for w, t in zip(wall[k], wall["torchrl"])) for k in steppers}
    ratio_cpu = {k: statistics.median(c / t for c, t in zip(cpu[k], cpu["torchrl"])) for k in steppers}
    result.update({"rounds": args.rounds, "seed_steps_per_s": wall, "seed_steps_per_cpu_s": cpu,
                   "ratio_to_torchrl_wall": ratio_wall, "ratio_to_torchrl_cpu": ratio_cpu,
                   "load_average_per_round": loads})
    # issue 30's question: does the compiled stacked step beat the eager stacked one at the same K (per round)?
    result["stacked_compiled_over_eager_cpu"] = {
        name: statistics.median(c / e for c, e in zip(cpu[name], cpu[f"stacked_{name.rsplit('_', 1)[1]}"]))
        for name in steppers if name.startswith("stacked_compiled") and f"stacked_{name.rsplit('_', 1)[1]}" in cpu}
    if "old" in steppers:
        result["new_over_old_cpu"] = statistics.median(a / b for a, b in zip(cpu["eager"], cpu["old"]))
        result["old_rev"] = args.old_rev

    # ---- the limit: the eager step's matrix products alone, in CPU seconds (median over rounds) -> floor it/s;
    # a variant's fraction of the floor = floor seconds per seed-step x its seed-steps per CPU-second (per round)
    floors = floor_cpu["eager"]
    result["floor"] = {
        "matmul_cpu_ms_per_step": 1000 * statistics.median(floors), "matmul_cpu_ms_rounds": [1000 * f for f in floors],
        "matmul_calls_per_step": len(replays["eager"].calls),
        "own_matmul_cpu_ms_per_seed_step": {k: 1000 * statistics.median(v) for k, v in floor_cpu.items()},
        "floor_it_per_cpu_s": 1 / statistics.median(floors),
        "floor_over_torchrl_cpu": statistics.median(1 / f / t for f, t in zip(floors, cpu["torchrl"])),
        "fraction_of_floor": {k: statistics.median(c * f for c, f in zip(cpu[k], floors)) for k in names}}
    # where the rest goes: one profiled step of each (self time by op; the profiler adds its own overhead)
    result["profile"] = {"torchrl": matmul_profile(torchrl_step, args.profile_steps)}
    for name in ("eager", *[f"stacked_{k}" for k in args.stack]):
        fn, per = steppers[name]
        result["profile"][name] = matmul_profile(fn, max(4, args.profile_steps // per))
    if args.compile_check:
        result["compile_check"] = compile_check(spec, ds, args.compile_check)
    result["evaluation"] = eval_vs_mujoco(eager, spec, args.eval_rounds)
    result["vmap_costs"] = vmap_costs()
    result["load_average_end"] = os.getloadavg()
    return result


def vmap_costs(k: int = 4, n: int = 300) -> dict:
    """What vmap adds to two operators of a stacked step, per call, in CPU microseconds at K seeds: a hidden
    layer (F.linear of a (K, 256, 128) batch) against the batched product written by hand, and a reduction
    to one number per seed (a metric such as q_max) against the direct reduction."""
    import torch
    import torch.nn.functional as F
    from torch.func import vmap

    def t(fn) -> float:
        for _ in range(10):
            fn()
        c0 = time.process_time()
        for _ in range(n):
            fn()
        return (time.process_time() - c0) / n * 1e6

    x, w, b = torch.randn(k, 256, 128), torch.randn(k, 128, 128), torch.randn(k, 128)
    q = torch.randn(k, 2, 256)
    return {"k": k, "linear_vmap_us": t(lambda: vmap(F.linear)(x, w, b)),
            "linear_baddbmm_us": t(lambda: torch.baddbmm(b[:, None], x, w.transpose(1, 2))),
            "max_vmap_us": t(lambda: vmap(lambda z: z.max())(q)), "max_direct_us": t(lambda: q.flatten(1).amax(1))}


def compile_check(spec, ds, steps: int) -> dict:
    """Eager and compiled agents from the same weights on the same batches: max |parameter difference| after
    N steps; and, as the yardstick of round-off, two eager agents whose batches hold the same rows in another
    order (the same mathematics, sums in another order)."""
    import torch

    from offline_rl.data import Batch
    from offline_rl.runs import build
    from offline_rl.updaters import compile_agent

    built = [build("iql", ds, 0) for _ in range(3)]  # three agents of the same weights, each with seed 0's batches
    agents, samplers = [agent for agent, _ in built], [sampler for _, sampler in built]
    compile_agent(agents[1])
    perm = torch.randperm(agents[0].config.batch_size, generator=torch.Generator().manual_seed(1))
    fields = ("observations", "actions", "rewards", "next_observations", "terminations")

    from offline_rl.algos.protocol import trained_parameters

    def diff(a, b) -> float:
        return max((p - q).abs().max().item() for p, q in zip(trained_parameters(a), trained_parameters(b)))

    marks = sorted({m for m in (1, 10, 50, 100, 200) if m < steps} | {steps})
    compiled, reordered, done = {}, {}, 0
    for mark in marks:
        while done < mark:
            for i, (a, s) in enumerate(zip(agents, samplers)):
                b = s.sample()
                a.train_step(Batch(*(getattr(b, f)[perm] for f in fields)) if i == 2 else b)
            done += 1
        compiled[str(mark)], reordered[str(mark)] = diff(agents[0], agents[1]), diff(agents[0], agents[2])
    print(f"max |parameter difference| after N steps: compiled vs eager {compiled}; eager vs eager on reordered "
          f"rows {reordered}", flush=True)
    scale = max(p.abs().max().item() for p in trained_parameters(agents[0]))
    return {"max_abs_param_diff_after_steps": compiled, "eager_reordered_rows_diff_after_steps": reordered,
            "max_abs_param": scale}


def eval_vs_mujoco(agent, spec, rounds: int) -> dict:
    """Our evaluation's env steps per CPU-second against MuJoCo's own mj_step for one env step of physics."""
    import mujoco

    from offline_rl.evaluation import evaluate

    env = spec.make_env()
    env.reset(seed=0)
    model, data, frame_skip = env.unwrapped.model, env.unwrapped.data, env.unwrapped.frame_skip
    raw, ours = [], []
    policy = agent.policy()
    for i in range(rounds):
        c0 = time.process_time()
        n = 2000
        for _ in range(n):
            mujoco.mj_step(model, data, nstep=frame_skip)
        raw.append(n / (time.process_time() - c0))
        c0 = time.process_time()
        res = evaluate(policy, spec.make_env, episodes=16, num_envs=8, seed=100 + i)
        ours.append(float(res.lengths.sum()) / (time.process_time() - c0))
    return {"raw_mujoco_env_steps_per_cpu_s": raw, "ours_env_steps_per_cpu_s": ours, "frame_skip": frame_skip,
            "ratio_median": statistics.median(o / r for o, r in zip(ours, raw)),
            "episode_steps": spec.max_episode_steps}


# ---------------------------------------------------------------------- the README table, from the JSON
def stacked_label(name: str, short: bool = False) -> str:
    """The words of a stacked variant's row: `stacked_K`, `stacked_compiled_K`, `stacked_compiled_pergrad_K`."""
    k = name.rsplit("_", 1)[1]
    if "compiled" not in name:
        return (f"... {k} seeds stacked in one process (`--seeds`), per seed" if short else
                f"ours, {k} seeds stacked in one process (`train --seeds`), per seed")
    how = "the gradient inside vmap" if "pergrad" in name else "the gradient of the seeds' summed loss"
    return (f"... {k} seeds stacked, one compiled pure function ({how}), per seed" if short else
            f"ours, {k} seeds stacked as one compiled pure function (`StackedFunctionalStep`, {how}), per seed")


def table(r: dict) -> str:
    """bench/README.md's speed section, every number from the result `r` (bench/results/speed.json)."""
    med = statistics.median
    cpu, wall, floor = r["seed_steps_per_cpu_s"], r["seed_steps_per_s"], r["floor"]

    def rounds(key: str, base: str = "torchrl") -> str:
        xs = [a / b for a, b in zip(cpu[key], cpu[base])]
        return f"{min(xs):.2f}-{max(xs):.2f}"

    packed = "packed_over_epoch_sampler_cpu" in r  # a record from while PackedSampler existed
    label = {"eager": "ours, eager, PackedSampler batches (since removed)" if packed else
             "ours, eager (`offline-rl train iql`)",
             "old": f"ours before the clean-up (git {r.get('old_rev')}: flat parameters, private fused Adam)",
             "eager_epoch": "ours, eager, EpochSampler batches (what `train iql` runs since PackedSampler went)",
             "compiled": "ours, `compile_agent` (`offline-rl train --compile`)",
             "compiled_whole_step": "ours, torch.compile over the whole update (loss, backward, Adam, Polyak)"}
    sys.path.insert(0, str(HERE))
    from bench_jax_iql import load_words  # "on otherwise idle cores" or "under load", as the JAX table says it

    lines = [f"Measured {r['started']}: {r['rounds']} interleaved rounds, one torch thread, "
             f"{load_words(r['load_average_start'][0], list(r['load_average_per_round']))}, "
             f"{r['load_average_end'][0]:.1f} at the end" +
             (f", pinned to core(s) {r['cores']}" if "cores" in r else "") + f"; `{r['command']}`.", "",
             "| variant | seed-steps/s | per CPU-second | ratio to TorchRL per CPU-second (rounds) | per wall-second "
             "| fraction of the matmul floor |",
             "|---|---|---|---|---|---|",
             f"| TorchRL 0.15 tutorial stack (ReLU MLPs) | {med(wall['torchrl']):.0f} | {med(cpu['torchrl']):.0f} | 1 "
             f"| 1 | {floor['fraction_of_floor']['torchrl']:.0%} |"]
    for k in r["ratio_to_torchrl_cpu"]:
        name = label.get(k) or stacked_label(k)
        lines.append(f"| {name} | {med(wall[k]):.0f} | {med(cpu[k]):.0f} | **{r['ratio_to_torchrl_cpu'][k]:.2f}x** "
                     f"({rounds(k)}) | {r['ratio_to_torchrl_wall'][k]:.2f}x | {floor['fraction_of_floor'][k]:.0%} |")

    def verdict(name: str, key: str, target: float) -> str:
        c, w = r["ratio_to_torchrl_cpu"][key], r["ratio_to_torchrl_wall"][key]
        return (f"- {name}: **{'holds' if c >= target else 'does not hold'}** at the median, {c:.2f}x per "
                f"CPU-second (rounds {rounds(key)}; {w:.2f}x per wall-second), "
                f"{floor['fraction_of_floor'][key]:.0%} of the matmul floor.")

    lines += ["", "Goals (medians over the rounds, per CPU-second, the ratio time-slicing distorts least):",
              verdict("(a) single-seed eager training >= 2x TorchRL", "eager", 2.0)]
    if "new_over_old_cpu" in r:
        x = r["new_over_old_cpu"]
        lines.append(f"- (a) no regression from removing the flat parameters and the private fused-Adam call: "
                     f"**{'holds' if x >= 1.0 else 'does not hold'}**: the plain step runs {x:.2f}x the old one per "
                     f"CPU-second (rounds {rounds('eager', 'old')})" +
                     ("." if x >= 1.0 else f", {1 - x:.0%} slower."))
    lines.append(verdict("(b) `--compile` >= 2.6x TorchRL", "compiled", 2.6))
    for k in [k for k in r["ratio_to_torchrl_cpu"] if k.startswith("stacked_")]:
        form = (", one compiled pure function" + (" (gradient inside vmap)" if "pergrad" in k else "")
                if "compiled" in k else "")
        lines.append(verdict(f"(c) {k.rsplit('_', 1)[1]} seeds in one process{form} >= 3x TorchRL per seed", k, 3.0))

    p, own = r["profile"], floor["own_matmul_cpu_ms_per_seed_step"]
    lines += ["", f"The limit: the {floor['matmul_calls_per_step']} matrix products of one eager step, replayed alone "
              f"with their shapes and strides, take {floor['matmul_cpu_ms_per_step']:.2f} ms of CPU (median of the "
              f"rounds: {', '.join(f'{x:.2f}' for x in floor['matmul_cpu_ms_rounds'])}): a floor of "
              f"{floor['floor_it_per_cpu_s']:.0f} steps per CPU-second, {floor['floor_over_torchrl_cpu']:.1f}x "
              f"TorchRL. The fraction column is that time over a variant's CPU time per seed-step in the same round. "
              f"Under the profiler the matrix products are {p['eager']['matmul_ms']:.2f} ms of the eager step's "
              f"{p['eager']['profiled_total_ms']:.2f} ms (the profiler slows the small operators most)."]
    for k in [k for k in own if k != "eager"]:
        lines.append(f"- {k}: its own matrix products alone take {own[k]:.2f} ms per seed-step "
                     f"(eager: {own['eager']:.2f}).")
    if "vmap_costs" in r:
        v = r["vmap_costs"]
        lines.append(f"- What vmap costs a stacked step ({v['k']} seeds, CPU per call): a hidden layer takes "
                     f"{v['linear_vmap_us']:.0f} us through vmap against {v['linear_baddbmm_us']:.0f} us as one "
                     f"`baddbmm`, a reduction to one number per seed (a metric) {v['max_vmap_us']:.0f} us against "
                     f"{v['max_direct_us']:.0f} us.")
    if "packed_over_epoch_sampler_cpu" in r:  # records made while PackedSampler existed
        xs = [a / b for a, b in zip(cpu["eager"], cpu["eager_epoch"])]
        lines.append(f"- PackedSampler against EpochSampler, both in the eager step: "
                     f"{r['packed_over_epoch_sampler_cpu']:.3f}x per CPU-second "
                     f"(rounds {rounds('eager', 'eager_epoch')}): "
                     + ("**it pays** (faster in every round)." if min(xs) > 1.0 else
                        "**it does not pay** (not faster in every round: one gather instead of five is lost in a step "
                        "of ~250 operators)."))
        lines.append("  PackedSampler was removed after this measurement; `offline-rl train iql` now samples with "
                     "EpochSampler (the row 'EpochSampler batches').")
    for name, x in r.get("stacked_compiled_over_eager_cpu", {}).items():
        k = name.rsplit("_", 1)[1]
        xs = [a / b for a, b in zip(cpu[name], cpu[f"stacked_{k}"])]
        lines.append(f"- {stacked_label(name)[len('ours, '):]}: {x:.2f}x the eager stacked step at {k} seeds per "
                     f"CPU-second (median of the rounds' ratios; rounds {min(xs):.2f}-{max(xs):.2f}): "
                     + ("**it pays**." if x > 1.0 else "**it does not pay**."))
    by_variant = r.get("compile_seconds_by_variant")
    if by_variant:
        cache = r.get("inductor_cache", "the Inductor cache as the machine had it")
        lines.append(f"- Compile, seconds to the first step ({cache}): "
                     + ", ".join(f"{k} {v:.0f} s" for k, v in by_variant.items()) + ".")
    else:
        lines.append(f"- `torch.compile` took {r['compile_seconds']:.0f} s before the first compiled step (the "
                     f"inductor cache as this machine had it).")
    if "compile_check" in r:
        cc = r["compile_check"]["max_abs_param_diff_after_steps"]
        line = ("- Compiled against eager, from the same weights on the same batches: the largest parameter "
                "difference after N steps is " + ", ".join(f"{v:.1e} ({n})" for n, v in cc.items()) +
                f" (the largest parameter is {r['compile_check']['max_abs_param']:.2f})")
        ro = r["compile_check"].get("eager_reordered_rows_diff_after_steps")
        if ro:
            line += ("; two eager runs whose batches hold the same rows in another order (round-off only) differ by "
                     + ", ".join(f"{v:.1e} ({n})" for n, v in ro.items()) + ": training amplifies round-off "
                     "(Adam divides by the root of tiny second moments), compiled or not")
        lines.append(line + ".")
    e = r["evaluation"]
    lines.append(f"- Evaluation: {med(e['ours_env_steps_per_cpu_s']):.0f} env steps per CPU-second (8 envs, one "
                 f"batched policy call per step) against {med(e['raw_mujoco_env_steps_per_cpu_s']):.0f} per "
                 f"CPU-second for MuJoCo alone (`mj_step` x {e['frame_skip']}, one env step of physics): ratio "
                 f"**{e['ratio_median']:.2f}**.")
    return "\n".join(lines)


README_START = "<!-- pen-speed-readme:start (bench/bench_speed.py --update-readme writes this) -->"
README_END = "<!-- pen-speed-readme:end -->"


def readme_rows(r: dict) -> str:
    """The pen rows of docs/benchmarks.md's speed table (medians per CPU-second, from the same record)."""
    med = statistics.median
    cpu, ratio, e = r["seed_steps_per_cpu_s"], r["ratio_to_torchrl_cpu"], r["evaluation"]
    trl = med(cpu["torchrl"])
    targets = {"eager": 2.0, "compiled": 2.6}
    names = {"eager": "pen IQL training per CPU-second, single seed, eager (`offline-rl train iql`, EpochSampler), "
                      "vs the TorchRL 0.15 tutorial stack (ReLU)", "compiled": "... with `--compile`"}
    rows = []
    for k in [k for k in ratio if k in names or k.startswith("stacked_")]:
        target = targets.get(k, 3.0)
        name = names.get(k) or stacked_label(k, short=True)
        rows.append(f"| {name} | {med(cpu[k]):.0f} | {trl:.0f} | {ratio[k]:.2f}x | {target:g}x "
                    f"({'met' if ratio[k] >= target else 'not met'}) |")
    rows.append(f"| pen evaluation env steps per CPU-second vs MuJoCo's own `mj_step` (the limit) | "
                f"{med(e['ours_env_steps_per_cpu_s']):.0f} | {med(e['raw_mujoco_env_steps_per_cpu_s']):.0f} | "
                f"{e['ratio_median']:.2f} | - |")
    return "\n".join(rows)


def print_markdown(text: str, update: bool, start: str, end: str) -> int:
    """A record's markdown: printed, and with `update` written between the markers (`update_readmes`); 0."""
    print(text)
    if update:
        update_readmes(text, start, end)
    return 0


def update_readmes(text: str, start: str, end: str) -> None:
    """`update_readme` in each of bench/README.md, the repository's README.md and docs/*.md that holds the markers."""
    for readme in (HERE / "README.md", HERE.parent / "README.md", *sorted((HERE.parent / "docs").glob("*.md"))):
        if start in readme.read_text():
            update_readme(text, path=readme, start=start, end=end)
            print(f"{readme} updated")


def update_readme(text: str, path: Path = HERE / "README.md", start: str = START, end: str = END) -> None:
    """Replace what lies between the marker lines `start` and `end` of `path` by `text`."""
    doc = path.read_text()
    if start not in doc or end not in doc:
        raise SystemExit(f"{path} has no table markers ({start} ... {end})")
    head, rest = doc.split(start, 1)
    _, tail = rest.split(end, 1)
    path.write_text(f"{head}{start}\n{text}\n{end}{tail}")


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--dataset", default="dapg/pen/expert-25ep-v0")
    p.add_argument("--minari-path", default=str(ROOT.parent / "shared" / "data" / "minari"))
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--torchrl-iters", type=int, default=150)
    p.add_argument("--ours-iters", type=int, default=600, help="seed-steps per block of each of our variants")
    p.add_argument("--stack", type=int, nargs="*", default=[4, 8], help="K of the stacked variants")
    p.add_argument("--stack-compiled", type=int, nargs="*", default=[], help="K of the compiled stacked variants "
                   "(functional_step.StackedFunctionalStep)")
    p.add_argument("--per-seed-grad", type=int, nargs="*", default=[], help="K at which to time the compiled "
                   "stacked step with the gradient inside vmap too")
    p.add_argument("--warm-cache", action="store_true", help="compile with the machine's Inductor cache (default: "
                   "a fresh one, so the compile seconds are cold)")
    p.add_argument("--old-rev", default=None, help="also time the continuous IQL of this git revision")
    p.add_argument("--whole-step", action="store_true", help="also time torch.compile over the whole update")
    p.add_argument("--profile-steps", type=int, default=40)
    p.add_argument("--compile-check", type=int, default=300, help="steps of the compiled-vs-eager check (0: skip)")
    p.add_argument("--eval-rounds", type=int, default=3)
    p.add_argument("--json", default=str(HERE / "results" / "speed.json"))
    p.add_argument("--update-readme", action="store_true", help="rewrite the speed table in bench/README.md")
    p.add_argument("--table-only", action="store_true", help="print (and with --update-readme write) the table "
                   "of an existing --json; run nothing")
    args = p.parse_args(argv)
    if any(k < 2 for k in args.stack + args.stack_compiled):  # one seed is the eager variant, not a stack
        p.error(f"--stack and --stack-compiled take K >= 2 seeds, got {args.stack + args.stack_compiled}")
    from offline_rl.utils import read_json, write_record

    if args.table_only:
        r = read_json(args.json)
    else:
        os.environ.setdefault("OFFLINE_RL_THREADS", "1")
        if not args.warm_cache:  # (read when Inductor first compiles, after this)
            os.environ["TORCHINDUCTOR_CACHE_DIR"] = tempfile.mkdtemp(prefix="inductor-cold-")
        r = run(args)
        write_record(args.json, r)
        print(f"written to {args.json}")
    text = table(r)
    print("\n" + text)
    if args.update_readme:
        update_readme(text)
        update_readme(readme_rows(r), ROOT / "docs" / "benchmarks.md", README_START, README_END)
        print(f"\nbench/README.md and docs/benchmarks.md updated from {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
