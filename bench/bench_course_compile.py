"""Does compiling pay for the course's runs? (issue 30, "the course on it" and "cold compile paid once").

For every kind of run the course trains many of (lesson 6's six methods at their lesson-6 settings; lesson 3's
IQL, exercise 2's CQL and lesson 1's naive DQN with a target network as `cartpole.run` builds them), each agent
built exactly as its lesson builds it, on its lesson's data:

- the eager `train_step` rate and the compiled one (`offline_rl.updaters.compile_agent`, what `train --compile`
  applies) in interleaved rounds on one pinned core (`--core`), steps per CPU-second (`time.process_time`);
- the first call's cost, cold (a process on a fresh `TORCHINDUCTOR_CACHE_DIR`) and warm (a new process on the
  same folder: what every later run of a lesson pays; Dynamo and AOTAutograd still trace): the CPU seconds of the
  compiled run's first 11 calls less those of the eager run's first 11 (`first_calls`), so a recompile on the
  second call is counted too.

From these, per kind: the break-even steps of a run, overhead / (1/eager - 1/compiled) (none when compiling is
not faster), and per lesson (its runs, budgets and methods read from the lesson files and course modules: the
`jobs` each lesson hands to `run_parallel`, `lesson_jobs`) the CPU seconds saved or lost if every run compiled,
against the lesson's recorded full time (bench/results/lessonN_*_time.txt, read by bench/time_lessons.py). A
lesson's first run on a machine pays one cold compile per kind (run_parallel's workers inherit the environment
and so share Inductor's default cache folder, checked here with two workers); later runs pay the warm one.
The verdict: "pays" only where the saving predicted from every round, on a lesson's first run, exceeds
`PAYS_FRACTION` of its full CPU time; else "does not pay", with the numbers.

    python bench/bench_course_compile.py              # every kind, 3 rounds of 500 steps (23 min at load 5-10)
    python bench/bench_course_compile.py --update --kinds lesson6:iql   # measure one kind again, keep the others
    python bench/bench_course_compile.py --kinds lesson6:bc --steps 20 --rounds 1 --out /tmp/x.json   # smoke

The Decision Transformer trains with AdamW and a gradient clip, so `compile_agent` compiles its loss only; every
other kind runs the whole update as one compiled function (`FunctionalStep`). The cost of a compile in a lesson's
unpinned worker, where Inductor starts compile workers of its own, is measured once (`--lesson-worker-kind`) and
the difference (`lesson_worker_extra_s`) added to every kind's overheads in the predictions and the sweep's numbers.

Writes bench/results/course_compile.json (no machine path in it).
"""

from __future__ import annotations

import argparse
import ast
import json
import os
import platform
import resource
import statistics
import subprocess
import sys
import tempfile
import time
import types
from pathlib import Path
from typing import Any, Callable, Mapping, Sequence

import torch
from bench_jax_iql import cpu_model  # the bench scripts' CPU description (model, AVX2, AVX-512)
from time_lessons import read_full  # a lesson's full run from its /usr/bin/time -v record

from offline_rl import runs
from offline_rl.arguments import int_at_least
from offline_rl.course import REPO_ROOT, cartpole
from offline_rl.course import which_method as wm
from offline_rl.course.exercise_runs import ex2
from offline_rl.functional_step import FunctionalStep
from offline_rl.parallel import run_parallel
from offline_rl.updaters import compile_agent
from offline_rl.utils import StrictParser, read_json, write_record

RECORD = REPO_ROOT / "bench" / "results" / "course_compile.json"
PAYS_FRACTION = 0.10  # "pays": the predicted saving is more than a tenth of the lesson's full CPU time
FIRST_CALLS = 11  # the first call and 10 more: a recompile on the second call is part of the warm-up
# cartpole.run's own arguments: the rest of a `cartpole.run_job` job are the agent's config fields
RUN_ARGUMENTS = ("algo", "seed", "steps", "data", "batch_size", "log_every", "eval_episodes", "device", "keep_agent",
                 "extra_policies")
# The lessons whose runs are these kinds (the full records bench/time_lessons.py reads), by lesson number.
LESSONS = ("1", "2", "3", "6")


# ---------------------------------------------------------------------- the lessons' runs, read from their files
def lesson_file(number: str) -> Path:
    """lessons/NN_*.py of lesson `number` ("3" -> lessons/03_iql.py)."""
    found = sorted((REPO_ROOT / "lessons").glob(f"{int(number):02d}_*.py"))
    if not found:
        raise FileNotFoundError(f"no lessons/{int(number):02d}_*.py")
    return found[0]


def _names_assigned(stmt: ast.stmt) -> set[str]:
    """The top-level names a statement binds or mutates (`x = ...`, `x += ...`, `x.append(...)`)."""
    if isinstance(stmt, (ast.Assign, ast.AnnAssign, ast.AugAssign)):
        targets = stmt.targets if isinstance(stmt, ast.Assign) else [stmt.target]
        return {n.id for t in targets for n in ast.walk(t) if isinstance(n, ast.Name)}
    if (isinstance(stmt, ast.Expr) and isinstance(stmt.value, ast.Call) and isinstance(stmt.value.func, ast.Attribute)
            and isinstance(stmt.value.func.value, ast.Name)):
        return {stmt.value.func.value.id}
    return set()


def _names_read(node: ast.AST) -> set[str]:
    return {n.id for n in ast.walk(node) if isinstance(n, ast.Name) and isinstance(n.ctx, ast.Load)}


def _is_run_parallel(stmt: ast.stmt) -> ast.Call | None:
    for node in ast.walk(stmt):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "run_parallel":
            return node
    return None


def lesson_jobs(path: str | Path) -> list[tuple[Callable, list[dict[str, Any]]]]:
    """(function, jobs) of every top-level `run_parallel(function, jobs, ...)` of a lesson's full run, read from its
    file: the lesson's imports and only the top-level statements those arguments depend on are run (its data,
    training and figures are not), with `args` a full run's (quick off, seed 0, on the CPU)."""
    tree = ast.parse(Path(path).read_text(), filename=str(path))
    out = []
    for i, stmt in enumerate(tree.body):
        call = _is_run_parallel(stmt)
        if call is None or len(call.args) < 2:
            continue
        needed, chosen = _names_read(call.args[0]) | _names_read(call.args[1]), []
        for earlier in reversed(tree.body[:i]):
            bound = _names_assigned(earlier)
            if isinstance(earlier, (ast.Import, ast.ImportFrom)) or (bound & needed and "args" not in bound):
                chosen.append(earlier)
                needed |= _names_read(earlier)
        args = types.SimpleNamespace(quick=False, seed=0, device="cpu", out=Path("results") / "lesson",
                                     options=types.SimpleNamespace(workers=None))
        namespace: dict[str, Any] = {"args": args, "__name__": "lesson_jobs"}
        exec(compile(ast.Module(body=list(reversed(chosen)), type_ignores=[]), str(path), "exec"), namespace)
        fn = eval(compile(ast.Expression(call.args[0]), str(path), "eval"), namespace)
        jobs = eval(compile(ast.Expression(call.args[1]), str(path), "eval"), namespace)
        out.append((fn, [dict(j) for j in jobs]))
    return out


def kind_of_job(fn: Callable, job: Mapping[str, Any]) -> str | None:
    """The measured kind whose step costs what this job's step costs, or None (not measured).

    A step's work is set by the algorithm, its networks, its batch and (naive DQN) whether it has a target network;
    the expectile, cql_alpha, target rate, observation normalization and %BC's episode filter change numbers, not
    work. So lesson 3's CQL is exercise 2's kind and lessons 1-3's BC and naive DQN are lesson 6's."""
    if fn is wm.run_job:
        return None if job.get("batch_size") is not None else f"lesson6:{job['method']}"
    if fn is cartpole.run_job:
        if int(job.get("batch_size", 256)) != 256:
            return None
        algo = job["algo"]
        if algo == "bc":
            return "lesson6:filtered_bc" if float(job.get("top_fraction", 1.0)) < 1.0 else "lesson6:bc"
        if algo == "naive-dqn":
            return "lesson1:naive_dqn_target" if job.get("target_network") else "lesson6:naive_dqn"
        return {"iql": "lesson3:iql", "cql": "exercise2:cql"}.get(algo)
    return None


def exercise2_jobs() -> list[tuple[str, int]]:
    """Exercise 2's full runs as (kind, steps): the learner's CQL (the solution's `cartpole.run("cql", ...)`) for
    every alpha and seed, and the BC control per seed, at `ex2.FULL`'s budget."""
    steps = int(ex2.FULL["steps"])
    return [("exercise2:cql", steps)] * (len(ex2.ALPHAS) * ex2.SEEDS) + [("lesson6:bc", steps)] * ex2.SEEDS


def course_runs() -> dict[str, list[tuple[str | None, int]]]:
    """Every lesson's (and exercise 2's) full runs as (kind, training steps), read from the course."""
    out: dict[str, list[tuple[str | None, int]]] = {}
    for number in LESSONS:
        runs = []
        for fn, jobs in lesson_jobs(lesson_file(number)):
            for job in jobs:
                steps = max(job["budgets"]) if fn is wm.run_job else int(job["steps"])
                runs.append((kind_of_job(fn, job), steps))
        out[f"lesson {number}"] = runs
    out["exercise 2"] = exercise2_jobs()
    return out


def representative_jobs() -> dict[str, tuple[str, dict[str, Any]]]:
    """One job of each kind, as its lesson hands it to run_parallel: kind -> ("which_method" | "cartpole", job)."""
    out: dict[str, tuple[str, dict[str, Any]]] = {}
    for number in ("6", "3", "1"):
        for fn, jobs in lesson_jobs(lesson_file(number)):
            for job in jobs:
                kind = kind_of_job(fn, job)
                if kind is not None and kind not in out and job.get("seed", 0) == 0 and job.get("dataset") in (
                        None, "default"):
                    out[kind] = ("which_method" if fn is wm.run_job else "cartpole", job)
    alpha = ex2.ALPHAS[len(ex2.ALPHAS) // 2]  # the solution's train_and_evaluate: cartpole.run("cql", ...)
    out["exercise2:cql"] = ("cartpole", dict(algo="cql", seed=0, data=ex2.DATA, batch_size=ex2.FULL["batch_size"],
                                             steps=ex2.FULL["steps"], cql_alpha=alpha, **ex2.CQL))
    return dict(sorted(out.items()))


# ---------------------------------------------------------------------- the predictions (pure functions)
def seconds_saved_per_step(eager_rate: float, compiled_rate: float) -> float:
    """CPU seconds one step saves compiled: 1/eager - 1/compiled (negative where compiling is slower)."""
    if eager_rate <= 0 or compiled_rate <= 0:
        raise ValueError(f"rates must be positive steps per second, got {eager_rate} and {compiled_rate}")
    return 1.0 / eager_rate - 1.0 / compiled_rate


def break_even_steps(overhead_s: float, eager_rate: float, compiled_rate: float) -> float | None:
    """Steps after which a compiled run has paid its compile: overhead / (1/eager - 1/compiled); None (never)
    where compiling is not faster; 0 where it costs nothing up front."""
    gain = seconds_saved_per_step(eager_rate, compiled_rate)
    if gain <= 0:
        return None
    return max(0.0, overhead_s) / gain


def predict_saving(runs: Sequence[tuple[str | None, int]], kinds: Mapping[str, Mapping[str, float]],
                   first_run: bool = True) -> dict[str, Any]:
    """CPU seconds saved (negative: lost) if every run of `runs` ((kind, steps), kind None: not measured) compiled.

    `kinds[kind]`: {"eager", "compiled"} (steps per CPU-second), "warm_overhead_s" and "cold_overhead_s" (a run's
    extra first-call CPU seconds with a warm and a cold Inductor cache). Each run pays the warm overhead and saves
    steps * (1/eager - 1/compiled); with `first_run` (a lesson's first run on a machine: the cache is empty) each
    kind pays the cold compile once, cold - warm more. Runs of an unmeasured kind are counted apart."""
    by_kind: dict[str, dict[str, float]] = {}
    unmeasured = 0
    for kind, steps in runs:
        if kind is None or kind not in kinds:
            unmeasured += 1
            continue
        k = kinds[kind]
        row = by_kind.setdefault(kind, {"runs": 0, "steps": 0, "steps_saved_s": 0.0, "compile_s": 0.0})
        if first_run and row["runs"] == 0:
            row["compile_s"] += float(k["cold_overhead_s"]) - float(k["warm_overhead_s"])
        row["runs"] += 1
        row["steps"] += int(steps)
        row["steps_saved_s"] += int(steps) * seconds_saved_per_step(k["eager"], k["compiled"])
        row["compile_s"] += float(k["warm_overhead_s"])
    for row in by_kind.values():
        row["net_s"] = row["steps_saved_s"] - row["compile_s"]
    return {"saved_s": sum(r["net_s"] for r in by_kind.values()), "by_kind": by_kind, "unmeasured_runs": unmeasured,
            "first_run": first_run}


def verdict(saved_per_round: Sequence[float], full_cpu_s: float, fraction: float = PAYS_FRACTION) -> dict[str, Any]:
    """"pays" when the saving predicted from every round (the least of them: beyond the rounds' spread) exceeds
    `fraction` of the lesson's full CPU seconds; else "does not pay"."""
    if not saved_per_round or full_cpu_s <= 0:
        raise ValueError(f"need at least one round and a positive full time, got {list(saved_per_round)} and "
                         f"{full_cpu_s}")
    low, high = min(saved_per_round), max(saved_per_round)
    return {"verdict": "pays" if low > fraction * full_cpu_s else "does not pay",
            "saved_s_median": statistics.median(saved_per_round), "saved_s_low": low, "saved_s_high": high,
            "threshold_s": fraction * full_cpu_s, "saved_fraction_median": statistics.median(saved_per_round)
            / full_cpu_s}


# ---------------------------------------------------------------------- one kind, in its own pinned process
def build(builder: str, job: Mapping[str, Any]) -> tuple[Any, Any]:
    """(agent, sampler) of a job, built as its lesson builds them: `which_method.run_job`'s (`build_run`), or
    `cartpole.run`'s (its dataset, then `runs.build(algo, dataset, seed, overrides={"batch_size": ...,
    **overrides})`)."""
    if builder == "which_method":
        return wm.build_run(job["method"], job["dataset"], job["seed"], batch_size=job["batch_size"])
    ds = cartpole.dataset(seed=job["seed"], **(job.get("data") or {}))
    overrides = {k: v for k, v in job.items() if k not in RUN_ARGUMENTS}
    return runs.build(job["algo"], ds, job["seed"], overrides={"batch_size": job["batch_size"], **overrides},
                      device="cpu")  # as cartpole.run builds them


def _cpu() -> float:
    """CPU seconds of this process and its finished children (Inductor's compile workers, if any)."""
    children = os.times()
    return time.process_time() + children.children_user + children.children_system


def _block(agent: Any, sampler: Any, steps: int) -> dict[str, float]:
    """`steps` training steps: their CPU and wall seconds (a metric read at the end, as the loop does)."""
    c0, w0 = _cpu(), time.perf_counter()
    for _ in range(steps):
        metrics = agent.train_step(sampler.sample())
    float(next(iter(metrics.values())))
    return {"cpu_s": _cpu() - c0, "wall_s": time.perf_counter() - w0}


def measure_kind(builder: str, job: Mapping[str, Any], steps: int, rounds: int, eager_only: bool = False
                 ) -> dict[str, Any]:
    """In this (pinned) process: the first FIRST_CALLS calls eager and compiled, then `rounds` interleaved blocks of
    `steps` eager and `steps` compiled (the order alternating by round). `eager_only`: the eager calls alone (the
    baseline of a process-tree comparison)."""
    torch.set_num_threads(1)
    eager, eager_sampler = build(builder, job)
    first = {"eager": _block(eager, eager_sampler, FIRST_CALLS)}
    if eager_only:
        return {"first_calls": first}
    compiled, compiled_sampler = build(builder, job)
    compile_agent(compiled)
    first["compiled"] = _block(compiled, compiled_sampler, FIRST_CALLS)
    out: dict[str, Any] = {
        "agent": type(compiled).__name__, "batch_size": int(getattr(compiled.config, "batch_size", 0)),
        "compiled_form": ("the whole update (FunctionalStep)" if isinstance(compiled.train_step, FunctionalStep)
                          else "the loss only"),
        "compile_threads": int(torch._inductor.config.compile_threads),
        "first_calls": first, "overhead_cpu_s": first["compiled"]["cpu_s"] - first["eager"]["cpu_s"],
        "overhead_wall_s": first["compiled"]["wall_s"] - first["eager"]["wall_s"], "rounds": []}
    for r in range(rounds):
        load = os.getloadavg()
        order = ("eager", "compiled") if r % 2 == 0 else ("compiled", "eager")
        blocks = {name: _block(*((eager, eager_sampler) if name == "eager" else (compiled, compiled_sampler)), steps)
                  for name in order}
        out["rounds"].append({"load_1_5_15": [round(x, 2) for x in load], "order": list(order),
                              **{f"{name}_steps_per_cpu_s": steps / b["cpu_s"] for name, b in blocks.items()},
                              **{f"{name}_steps_per_wall_s": steps / b["wall_s"] for name, b in blocks.items()}})
    return out


def run_worker(spec: dict[str, Any], core: int | None, cache_dir: Path) -> dict[str, Any]:
    """`measure_kind` in a fresh process pinned to `core` (None: on every core, as a lesson's worker), one torch
    thread, Inductor's caches in `cache_dir`; with `process_tree_cpu_s`, the CPU seconds of the process and all it
    started (imports, data, Inductor's compile workers), as the parent's getrusage sees them."""
    env = {**os.environ, "TORCHINDUCTOR_CACHE_DIR": str(cache_dir), "OFFLINE_RL_THREADS": "1", "OMP_NUM_THREADS": "1",
           "MKL_NUM_THREADS": "1", "MPLBACKEND": "Agg"}
    env.pop("TORCHINDUCTOR_COMPILE_THREADS", None)  # Inductor's own choice (1 on one pinned core)
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    proc = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", json.dumps(spec)], env=env,
                          capture_output=True, text=True,
                          preexec_fn=None if core is None else lambda: os.sched_setaffinity(0, {core}))
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode != 0:
        raise RuntimeError(f"worker for {spec['kind']} failed (exit {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    out["process_tree_cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return out


def lesson_worker_overhead(builder: str, job: Mapping[str, Any], cache_dir: Path) -> dict[str, Any]:
    """A warm compile as a lesson's worker pays it (every core, Inductor's own compile-thread choice): the process
    tree's CPU seconds of a worker that compiles and takes FIRST_CALLS steps, less one that takes them eagerly."""
    spec = {"kind": "lesson worker", "builder": builder, "job": job, "steps": 10, "rounds": 0}
    compiled = run_worker(spec, None, cache_dir)
    eager = run_worker({**spec, "eager_only": True}, None, cache_dir)
    return {"compile_threads": compiled["compile_threads"], "compiled_process_cpu_s": compiled["process_tree_cpu_s"],
            "eager_process_cpu_s": eager["process_tree_cpu_s"],
            "overhead_cpu_s": compiled["process_tree_cpu_s"] - eager["process_tree_cpu_s"],
            "in_process_overhead_cpu_s": compiled["overhead_cpu_s"]}


def inductor_cache_folder() -> str:
    """Inductor's cache folder in this process (run in run_parallel's workers by the cache check)."""
    from torch._inductor.runtime.cache_dir_utils import cache_dir  # private; a bench check only

    return cache_dir()


def check_shared_cache() -> dict[str, Any]:
    """Whether run_parallel's worker processes (two of them, the lessons' default environment: no
    TORCHINDUCTOR_CACHE_DIR) use one Inductor cache folder, the default one of this process."""
    if "TORCHINDUCTOR_CACHE_DIR" in os.environ:
        return {"checked": False, "why": "TORCHINDUCTOR_CACHE_DIR is set here: not the lessons' default"}
    from torch._inductor.runtime.cache_dir_utils import default_cache_dir

    jobs = [dict(path=str(Path(__file__).resolve()), function="inductor_cache_folder") for _ in range(2)]
    folders = run_parallel(cartpole.call_file_function, jobs, workers=2, progress=False)
    default = os.path.abspath(default_cache_dir())
    return {"checked": True, "workers": 2, "one_folder": len(set(folders)) == 1, "the_default_folder": set(folders)
            == {default}, "folder": os.path.relpath(default, tempfile.gettempdir()) + " in the temporary folder"}


# ---------------------------------------------------------------------- the record
def kind_rates(kind_result: Mapping[str, Any], round_index: int | None = None, worker_extra_s: float = 0.0
               ) -> dict[str, float]:
    """A kind's numbers for `predict_saving`: the rates of one round (None: medians over rounds) and overheads,
    each plus `worker_extra_s` (what a lesson's unpinned worker pays beyond the pinned process: Inductor's compile
    workers, `lesson_worker_extra_s`)."""
    rounds = kind_result["warm"]["rounds"]
    pick = (lambda key: rounds[round_index][key]) if round_index is not None else (
        lambda key: statistics.median(r[key] for r in rounds))
    return {"eager": pick("eager_steps_per_cpu_s"), "compiled": pick("compiled_steps_per_cpu_s"),
            "warm_overhead_s": kind_result["warm"]["overhead_cpu_s"] + worker_extra_s,
            "cold_overhead_s": kind_result["cold"]["overhead_cpu_s"] + worker_extra_s}


def lesson_worker_extra_s(kinds: Mapping[str, Mapping[str, Any]]) -> float:
    """CPU seconds a lesson's worker pays for a warm compile beyond what the pinned process measured (its compile
    workers), from the kind measured both ways (0 when none was, or when it came out lower)."""
    for k in kinds.values():
        if "lesson_worker" in k:
            return max(0.0, k["lesson_worker"]["overhead_cpu_s"] - k["lesson_worker"]["in_process_overhead_cpu_s"])
    return 0.0


def full_cpu_seconds(lesson: str) -> tuple[float | None, str]:
    """A lesson's recorded full-run CPU seconds (user + system) and where from; None where no record exists."""
    number = lesson.split()[-1]
    if lesson.startswith("lesson"):
        full = read_full(number)
        return full["cpu_s"], f"{full['record']} ({full['conditions']})"
    return None, "no full-run time record"


def lesson_predictions(kinds: Mapping[str, Mapping[str, Any]], runs_by_lesson: Mapping[str, Sequence],
                       rounds: int) -> dict[str, Any]:
    """Per lesson: the predicted saving on its first run (cold once per kind) and on a later one, per round and at
    the medians, against its full CPU time, and the verdict."""
    out = {}
    extra = lesson_worker_extra_s(kinds)
    for lesson, lesson_runs in runs_by_lesson.items():
        measured = {k: kind_rates(v, None, extra) for k, v in kinds.items()}
        per_round = [predict_saving(lesson_runs, {k: kind_rates(v, r, extra) for k, v in kinds.items()})["saved_s"]
                     for r in range(rounds)]
        first, later = predict_saving(lesson_runs, measured, True), predict_saving(lesson_runs, measured, False)
        full_s, source = full_cpu_seconds(lesson)
        eager_train_s = sum(steps / measured[k]["eager"] for k, steps in lesson_runs if k in measured)
        if full_s is None:  # exercise 2: against its eager training seconds alone, a lower bound of its full time
            full_s, source = eager_train_s, "no full-run record: its runs' eager training CPU seconds predicted here"
        row = {"runs": len(lesson_runs), "steps_per_run": sorted({s for _, s in lesson_runs}), "full_cpu_s": full_s,
               "full_time_from": source, "eager_training_cpu_s_predicted": eager_train_s,
               "first_run": first, "later_run_saved_s": later["saved_s"], "first_run_saved_s_per_round": per_round}
        row.update(verdict(per_round, full_s))
        out[lesson] = row
    return out


def summary_lines(record: Mapping[str, Any]) -> list[str]:
    """The record in words: per kind and per lesson."""
    lines = []
    for kind, k in record["kinds"].items():
        r = kind_rates(k)
        be = k["break_even_steps"]
        lines.append(f"{kind:26s} eager {r['eager']:6.0f}  compiled {r['compiled']:6.0f} steps/CPU-s  "
                     f"({k['warm']['compiled_form']}); first calls +{k['cold']['overhead_cpu_s']:.1f} s cold, "
                     f"+{k['warm']['overhead_cpu_s']:.1f} s warm; break-even "
                     + ("never" if be is None else f"{be:.0f} steps"))
    for lesson, row in record["lessons"].items():
        lines.append(f"{lesson:11s} {row['runs']:3d} runs: first run saves {row['saved_s_median']:+.0f} CPU-s "
                     f"(rounds {row['saved_s_low']:+.0f} to {row['saved_s_high']:+.0f}), a later run "
                     f"{row['later_run_saved_s']:+.0f}, of {row['full_cpu_s']:.0f}: {row['verdict']}")
    return lines


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    p = StrictParser(prog="bench_course_compile.py", description=__doc__.split("\n")[0])
    p.add_argument("--rounds", type=int_at_least(1), default=3, help="interleaved eager/compiled rounds per kind")
    p.add_argument("--steps", type=int_at_least(10), default=500, help="training steps per block of a round")
    p.add_argument("--core", type=int_at_least(0), default=1, help="the core every measurement is pinned to")
    p.add_argument("--kinds", nargs="+", default=None, metavar="KIND", help="measure only these kinds")
    p.add_argument("--out", default=str(RECORD), help="the record to write")
    p.add_argument("--update", action="store_true",
                   help="measure only --kinds again and keep the record's other kinds (same --steps/--rounds/--core)")
    p.add_argument("--lesson-worker-kind", default="lesson6:cql", metavar="KIND",
                   help="the kind whose warm compile is also measured as a lesson's unpinned worker pays it")
    p.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.worker is not None:  # one kind, in this pinned process
        spec = json.loads(a.worker)
        print(json.dumps(measure_kind(spec["builder"], spec["job"], spec["steps"], spec["rounds"],
                                      bool(spec.get("eager_only")))))
        return 0
    if a.core not in os.sched_getaffinity(0):
        p.error(f"--core {a.core} is not one of this process's cores {sorted(os.sched_getaffinity(0))}")
    jobs = representative_jobs()
    unknown = sorted(set(a.kinds or []) - set(jobs))
    if unknown:
        p.error(f"--kinds: unknown {', '.join(unknown)}; choose from {', '.join(jobs)}")
    runs_by_lesson = course_runs()
    record: dict[str, Any] = {
        "written_by": "bench/bench_course_compile.py",
        "command": " ".join(["python bench/bench_course_compile.py", *(w if not os.path.isabs(w) else
                                                                       Path(w).name for w in argv)]),
        "date": time.strftime("%Y-%m-%d", time.gmtime()), "cpu": cpu_model(),
        "torch_cpu_capability": torch.backends.cpu.get_cpu_capability(), "versions": {
            "python": platform.python_version(), "torch": torch.__version__}, "core": a.core, "steps": a.steps,
        "rounds": a.rounds, "rates": "steps per CPU-second of one pinned core (time.process_time), one torch thread",
        "overhead": f"CPU seconds of the compiled run's first {FIRST_CALLS} calls less the eager run's first "
                    f"{FIRST_CALLS}", "kinds": {}}
    if a.update:  # the other kinds from the record, measured with the same settings; these kinds again
        old = read_json(a.out) if Path(a.out).is_file() else p.error(f"--update: no record {a.out} to update")
        if (old.get("steps"), old.get("rounds"), old.get("core")) != (a.steps, a.rounds, a.core):
            p.error(f"--update: {a.out} was measured with --steps {old.get('steps')} --rounds {old.get('rounds')} "
                    f"--core {old.get('core')}; give the same")
        record["kinds"] = {k: v for k, v in old["kinds"].items() if k not in (a.kinds or [])}
        record["command"] = old["command"]
        replaced = {k: {"warm_overhead_cpu_s": v["warm"]["overhead_cpu_s"], "cold_overhead_cpu_s":
                        v["cold"]["overhead_cpu_s"], "median_rates": kind_rates(v)}
                    for k, v in old["kinds"].items() if k in (a.kinds or [])}
        record["updated"] = [*old.get("updated", []), {
            "command": " ".join(["python bench/bench_course_compile.py", *argv]), "date": record["date"],
            "replaced": replaced}]
    with tempfile.TemporaryDirectory(prefix="inductor_course_") as tmp:
        for kind, (builder, job) in jobs.items():
            if (a.kinds or a.update) and kind not in (a.kinds or []):  # --update without --kinds: recompute only
                continue
            cache = Path(tmp) / kind.replace(":", "_")  # fresh per kind: its first process compiles cold
            spec = {"kind": kind, "builder": builder, "job": job, "steps": a.steps}
            print(f"{kind}: cold ...", end=" ", flush=True)
            try:
                cold = run_worker({**spec, "rounds": 0}, a.core, cache)
                print(f"+{cold['overhead_cpu_s']:.1f} CPU-s; warm and {a.rounds} rounds ...", end=" ", flush=True)
                warm = run_worker({**spec, "rounds": a.rounds}, a.core, cache)
            except RuntimeError as e:  # one kind that cannot compile does not lose the others' measurements
                record.setdefault("kinds_failed", {})[kind] = str(e).replace(str(REPO_ROOT), ".")[-2000:]
                print(f"FAILED: {str(e).splitlines()[0]}", flush=True)
                continue
            entry = {"builder": builder, "job": {k: v for k, v in job.items() if k != "cache_dir"}, "cold": cold,
                     "warm": warm}
            r = kind_rates(entry)
            entry["break_even_steps"] = break_even_steps(r["warm_overhead_s"], r["eager"], r["compiled"])
            record["kinds"][kind] = entry
            print(f"+{warm['overhead_cpu_s']:.1f} CPU-s; eager {r['eager']:.0f}, compiled {r['compiled']:.0f}",
                  flush=True)
            if kind == a.lesson_worker_kind:
                entry["lesson_worker"] = lesson_worker_overhead(builder, job, cache)
                print(f"{kind} as a lesson's worker: +{entry['lesson_worker']['overhead_cpu_s']:.1f} CPU-s warm "
                      f"(process tree)", flush=True)
            write_record(a.out, {"complete": False, **record})  # as it goes: an interrupted run keeps what it measured
    record["lesson_worker_extra_s"] = lesson_worker_extra_s(record["kinds"])
    record["lessons"] = lesson_predictions(record["kinds"], runs_by_lesson, a.rounds)
    record["shared_cache"] = check_shared_cache()
    extra = record["lesson_worker_extra_s"]
    record["sweep"] = {kind: {"each_run_pays_cpu_s": k["warm"]["overhead_cpu_s"] + extra,
                              "break_even_steps": break_even_steps(k["warm"]["overhead_cpu_s"] + extra,
                                                                   *(kind_rates(k)[x] for x in ("eager", "compiled"))),
                              "first_run_pays_cpu_s": k["cold"]["overhead_cpu_s"] + extra}
                       for kind, k in record["kinds"].items()}
    record["sweep_note"] = ("`offline-rl sweep ALGO --compile`: each run calls compile_agent in its own worker process "
                            "(runs.train_run), so the sweep's first run of an algorithm pays the cold compile and "
                            "every later one the warm overhead of its kind (the workers share the default cache "
                            "folder, `shared_cache`), both with `lesson_worker_extra_s` for Inductor's compile workers "
                            "in an unpinned worker; a run pays off after `break_even_steps`. Ray workers on other "
                            "machines have their own caches.")
    record["summary"] = summary_lines(record)
    record["complete"] = True
    write_record(a.out, {"complete": False, **record})
    print("\n".join(record["summary"]))
    print(f"wrote {os.path.relpath(a.out, REPO_ROOT) if Path(a.out).resolve().is_relative_to(REPO_ROOT) else a.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
