"""Which route gets a fast fp32 sgemm for the pen IQL step on this CPU (issue 30, "the matmul fast path").

oneMKL picks its kernels by CPU vendor: on an AMD CPU with AVX-512 it runs a slower (non-AVX-512) sgemm. This
script times the matrix products of one eager IQL update (the tutorial preset on the pen's sizes: 45
observations, 24 actions, [128, 128], batch 256; recorded with torch.profiler and replayed alone by
bench/bench_speed.py's `MatmulReplay`, forward and backward products alike) under each candidate route, every
route in its own fresh process (the routes are process-wide settings), in interleaved rounds on one pinned
core, per CPU-second:

- `native`: nothing set (oneMKL's own dispatch);
- `mkl_enable_instructions`: `MKL_ENABLE_INSTRUCTIONS=AVX512`, oneMKL's documented cap on its instruction set;
- `mkl_cbwr`: `MKL_CBWR=AVX512`, oneMKL's documented Conditional Numerical Reproducibility branch;
- `mkldnn_fp32_ieee`: `torch.backends.mkldnn.matmul.fp32_precision = "ieee"`, torch's public oneDNN matmul
  setting at full fp32 precision; `onednn_calls` counts the products oneDNN ran (ONEDNN_VERBOSE), to show
  whether ATen routed any fp32 matmul to oneDNN at all (its "tf32" and "bf16" settings would, but they are not
  fp32 and would change results);
- `inductor_cpp_gemm`: Inductor's own C++ GEMM template (`max_autotune` with `max_autotune_gemm_backends="CPP"`,
  which dispatches by instruction set, not vendor) on a linear layer's forward and backward: whether it
  compiles a training graph at all (it needs weights that are constants: inference with freezing);
- `inductor_cpp_bmm`: the same template where a training graph allows it, the batched products (`bmm`,
  `baddbmm`: the twin Q's, and every product of K stacked seeds, `offline_rl.stacked`): the products of one
  step and of a 4-seed stacked step (shapes and strides as recorded) in one Inductor graph autotuned between the
  template and ATen's oneMKL call (`max_autotune_gemm_backends="CPP,ATEN"`), against the same graph compiled
  without autotuning (oneMKL for every product), in the same process;
- `mkl_shim` (the ceiling, bench only): oneMKL's vendor check answered "Intel" by a shared library with one
  function, `int mkl_serv_intel_cpu_true(void) { return 1; }`, built with gcc into a temporary folder at run
  time and loaded with LD_PRELOAD. It replaces a function inside the vendor's library: a measured finding,
  never a default.

    python bench/bench_matmul_path.py --update-readme   # about 2 minutes on an idle machine
Writes bench/results/matmul_path.json (with the 1-minute load average of every round); `--update-readme`
rewrites the section between the matmul-path markers of bench/README.md from it (`--table-only`: from an
existing record, running nothing).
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
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
SHIM_SOURCE = "int mkl_serv_intel_cpu_true(void) { return 1; }\n"
START = "<!-- matmul-path:start (bench/bench_matmul_path.py --update-readme writes this) -->"
END = "<!-- matmul-path:end -->"
LABELS = {"native": "native (nothing set)", "mkl_enable_instructions": "`MKL_ENABLE_INSTRUCTIONS=AVX512`",
          "mkl_cbwr": "`MKL_CBWR=AVX512`",
          "mkldnn_fp32_ieee": "`torch.backends.mkldnn.matmul.fp32_precision = \"ieee\"`",
          "inductor_cpp_gemm": "Inductor's C++ GEMM template (`max_autotune_gemm_backends=\"CPP\"`)",
          "inductor_cpp_bmm": "the same template on the batched products (where training allows it)",
          "mkl_shim": "the LD_PRELOAD shim (ceiling; bench only)"}
ROUTES = {"native": {}, "mkl_enable_instructions": {"MKL_ENABLE_INSTRUCTIONS": "AVX512"},
          "mkl_cbwr": {"MKL_CBWR": "AVX512"}, "mkldnn_fp32_ieee": {}, "inductor_cpp_gemm": {}, "inductor_cpp_bmm": {},
          "mkl_shim": {}}
ONCE = ("inductor_cpp_gemm", "inductor_cpp_bmm")  # findings that compile: measured in the first round only
BATCHED = ("aten::bmm", "aten::baddbmm")


def build_shim(folder: Path) -> Path:
    """The one-function shim, compiled with gcc into `folder`."""
    (folder / "shim.c").write_text(SHIM_SOURCE)
    subprocess.run(["gcc", "-shared", "-fPIC", "-O2", "-o", str(folder / "shim.so"), str(folder / "shim.c")],
                   check=True)
    return folder / "shim.so"


def pen_step_matmuls() -> list:
    """The matrix products of one eager continuous-IQL update at the pen's sizes (shapes and strides)."""
    import torch

    sys.path.insert(0, str(HERE))
    from bench_speed import matmul_calls

    from offline_rl.algos.iql_continuous import IQLContinuousAgent
    from offline_rl.data import Batch

    torch.manual_seed(0)
    agent = IQLContinuousAgent(45, 24, normalize_obs=False)
    n = 256
    batch = Batch(torch.randn(n, 45), torch.rand(n, 24) * 2 - 1, torch.randn(n), torch.randn(n, 45), torch.zeros(n))
    return matmul_calls(lambda: agent.train_step(batch))


def stacked_step_matmuls(k: int = 4) -> list:
    """The matrix products of one eager update of `k` stacked seeds (`offline_rl.stacked`) at the pen's sizes."""
    import torch

    sys.path.insert(0, str(HERE))
    from bench_speed import matmul_calls

    from offline_rl.algos.iql_continuous import IQLContinuousAgent
    from offline_rl.data import Batch
    from offline_rl.stacked import StackedAgents

    agents = []
    for seed in range(k):
        torch.manual_seed(seed)
        agents.append(IQLContinuousAgent(45, 24, normalize_obs=False))
    n = 256
    batch = Batch(torch.randn(k, n, 45), torch.rand(k, n, 24) * 2 - 1, torch.randn(k, n), torch.randn(k, n, 45),
                  torch.zeros(k, n))
    stacked = StackedAgents(agents)
    return matmul_calls(lambda: stacked.train_step(batch))


def inductor_cpp_bmm(steps: int) -> dict[str, Any]:
    """CPU microseconds per step of the batched products (of one step, and of a 4-seed stacked step) in one
    Inductor graph: autotuned between the C++ template and oneMKL, and compiled without autotuning (oneMKL)."""
    import torch

    sys.path.insert(0, str(HERE))
    from bench_speed import MatmulReplay

    out: dict[str, Any] = {}
    for name, calls in (("one_step", pen_step_matmuls()), ("stacked_4", stacked_step_matmuls(4))):
        replay = MatmulReplay([c for c in calls if c[0] in BATCHED])
        if not replay.calls:
            continue

        def products(*tensors, calls=replay.calls):
            args, outs = list(tensors), []
            for op, ts in calls:
                outs.append(op(*args[:len(ts)]))
                args = args[len(ts):]
            return outs

        flat = [t for _, ts in replay.calls for t in ts]
        timed = {}
        for form, options in (("autotuned", {"max_autotune": True, "max_autotune_gemm_backends": "CPP,ATEN"}),
                              ("mkl", {})):
            compiled = torch.compile(products, options=options)
            try:
                t0 = time.perf_counter()
                got = compiled(*flat)
                timed[f"{form}_compile_seconds"] = time.perf_counter() - t0
            except Exception as e:  # the lowering error is the finding
                timed[f"{form}_result"] = f"{type(e).__name__}: {str(e).strip().splitlines()[0][:300]}"
                continue
            timed[f"{form}_max_abs_diff"] = max(float((a - b).abs().max()) for a, b in zip(got, products(*flat)))
            for _ in range(2):
                compiled(*flat)
            c0 = time.process_time()
            for _ in range(steps):
                compiled(*flat)
            timed[f"{form}_cpu_us"] = (time.process_time() - c0) / steps * 1e6
            torch._dynamo.reset()  # the next form compiles afresh
        out[name] = {"products": len(replay.calls), **timed}
    parts = []
    for n, v in out.items():
        if "autotuned_cpu_us" in v and "mkl_cpu_us" in v:
            parts.append(f"{n}: {v['products']} batched products, autotuned {v['autotuned_cpu_us']:.0f} us vs "
                         f"oneMKL {v['mkl_cpu_us']:.0f} us ({v['mkl_cpu_us'] / v['autotuned_cpu_us']:.2f}x)")
        else:
            parts.append(f"{n}: " + "; ".join(str(x) for k, x in v.items() if k.endswith("_result")))
    return {**out, "result": "; ".join(parts)}


def inductor_cpp_gemm_compiles() -> str:
    """Compile a linear layer's forward and backward with Inductor's C++ GEMM template as the only GEMM choice:
    "compiles" or the error's first line."""
    import torch

    x = torch.randn(256, 128, requires_grad=True)
    w = torch.randn(128, 128, requires_grad=True)

    def forward_backward(x, w):
        return torch.autograd.grad(torch.nn.functional.linear(x, w).sum(), (x, w))

    compiled = torch.compile(forward_backward, options={"max_autotune": True, "max_autotune_gemm_backends": "CPP"})
    try:
        compiled(x, w)
    except Exception as e:  # Inductor's lowering error, reported as the finding
        return f"{type(e).__name__}: {str(e).strip().splitlines()[0][:300]}"
    return "compiles"


def measure(route: str, steps: int) -> dict[str, Any]:
    """In this (fresh) process: CPU microseconds per step of the replayed products under `route`."""
    import torch

    sys.path.insert(0, str(HERE))
    from bench_speed import MatmulReplay

    torch.set_num_threads(1)
    if route == "mkldnn_fp32_ieee":
        torch.backends.mkldnn.matmul.fp32_precision = "ieee"
    if route == "inductor_cpp_gemm":
        return {"result": inductor_cpp_gemm_compiles()}
    if route == "inductor_cpp_bmm":
        return inductor_cpp_bmm(steps)
    replay = MatmulReplay(pen_step_matmuls())
    out: dict[str, Any] = {"cpu_us_per_step": replay.cpu_seconds_per_step(steps) * 1e6, "products": len(replay.calls)}
    if route == "mkldnn_fp32_ieee":  # did any product go to oneDNN? (its verbose mode prints one line per call)
        code = ("import torch; torch.backends.mkldnn.matmul.fp32_precision = 'ieee'; "
                "torch.nn.functional.linear(torch.randn(256, 128), torch.randn(128, 128))")
        probe = subprocess.run([sys.executable, "-c", code], env={**os.environ, "ONEDNN_VERBOSE": "1"},
                               capture_output=True, text=True)
        out["onednn_calls"] = sum("exec" in line for line in probe.stdout.splitlines())
    return out


def table(r: dict[str, Any]) -> str:
    """bench/README.md's section: the routes, their times and what each did, every number from the record."""
    med, speedup, found = r["median_cpu_us_per_step"], r["speedup_over_native"], r["findings"]
    loads = [x[0] for x in r["load_average_per_round"]]
    cpu = r["cpu"]
    lines = [f"Measured {r['started']} on {cpu['model']} ({cpu['logical_cpus']} logical CPUs, AVX-512 "
             f"{'on' if cpu.get('avx512f') else 'off'}), torch {r['versions']['torch']}, {r['rounds']} interleaved "
             f"rounds of {r['steps_per_round']} replayed steps per route, each route in a fresh process pinned to one "
             f"core, 1-minute load {min(loads):.1f}-{max(loads):.1f}; `{r['command']}`.", "",
             "| route | CPU us per step (the step's matmuls alone) | vs native (median of the rounds' ratios) | "
             "what it did |", "|---|---|---|---|"]
    for route, label in LABELS.items():
        note = found.get(route, {})
        what = note.get("result", "")
        if "onednn_calls" in note:
            what = f"oneDNN ran {note['onednn_calls']} of the probe's fp32 products (ATen kept them on oneMKL)"
        if route in med:
            lines.append(f"| {label} | {med[route]:.0f} | {speedup[route]:.2f}x | {what} |")
        else:
            lines.append(f"| {label} | | | {what} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--core", type=int, default=max(os.sched_getaffinity(0)), help="the one CPU core to run on")
    p.add_argument("--rounds", type=int, default=5)
    p.add_argument("--steps", type=int, default=300, help="replayed steps per route and round")
    p.add_argument("--json", default=str(HERE / "results" / "matmul_path.json"))
    p.add_argument("--update-readme", action="store_true", help="rewrite the matmul-path section of bench/README.md")
    p.add_argument("--table-only", action="store_true", help="print (with --update-readme: write) the section of "
                   "an existing --json; run nothing")
    p.add_argument("--measure", help=argparse.SUPPRESS)  # the child process: one route, JSON on stdout
    args = p.parse_args(argv)
    if args.measure:
        print(json.dumps(measure(args.measure, args.steps)))
        return 0
    if args.rounds < 1 or args.steps < 1:
        print("--rounds and --steps must be >= 1", file=sys.stderr)
        return 2
    sys.path.insert(0, str(HERE))
    from bench_jax_iql import cpu_model
    from bench_speed import update_readme

    from offline_rl.utils import read_json, versions, write_record

    if args.table_only:
        text = table(read_json(args.json))
        print(text)
        if args.update_readme:
            update_readme(text, start=START, end=END)
        return 0

    shim = build_shim(Path(tempfile.mkdtemp(prefix="mkl_shim_")))
    single = {"OFFLINE_RL_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
    rates: dict[str, list] = {r: [] for r in ROUTES}
    extra: dict[str, dict] = {}
    loads = []
    for i in range(args.rounds):
        for route, env in ROUTES.items():
            if route in ONCE and i > 0:
                continue  # a yes-or-no finding (and a compile): once
            env = {**os.environ, **single, **env, **({"LD_PRELOAD": str(shim)} if route == "mkl_shim" else {})}
            cmd = ["taskset", "-c", str(args.core), sys.executable, str(Path(__file__).resolve()), "--measure", route,
                   "--steps", str(args.steps)]
            got = json.loads(subprocess.run(cmd, env=env, check=True, capture_output=True, text=True,
                                            cwd=ROOT).stdout.splitlines()[-1])
            if "cpu_us_per_step" in got:
                rates[route].append(got.pop("cpu_us_per_step"))
            extra[route] = got
        loads.append(os.getloadavg())
        print(f"round {i + 1}/{args.rounds}: " + ", ".join(f"{r} {v[-1]:.0f} us" for r, v in rates.items() if v) +
              f" (load {loads[-1][0]:.1f})", flush=True)
    native = rates["native"]
    result = {
        "command": "python bench/bench_matmul_path.py " + " ".join(sys.argv[1:]),
        "started": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "cpu": cpu_model(), "versions": versions(),
        "what": "CPU microseconds per step of the pen IQL update's matrix products alone (forward and backward), "
                "one pinned core, each route in a fresh process, interleaved rounds",
        "rounds": args.rounds, "steps_per_round": args.steps, "load_average_per_round": loads,
        "cpu_us_per_step": {r: v for r, v in rates.items() if v},
        "median_cpu_us_per_step": {r: statistics.median(v) for r, v in rates.items() if v},
        "speedup_over_native": {r: statistics.median(n / x for n, x in zip(native, v)) for r, v in rates.items() if v},
        "findings": extra}
    write_record(args.json, result)
    text = table(result)
    print(text)
    if args.update_readme:
        update_readme(text, start=START, end=END)
        print("bench/README.md updated")
    return 0


if __name__ == "__main__":
    sys.exit(main())
