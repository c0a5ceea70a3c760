"""Run independent jobs (seeds, settings) over every core: one fresh process per job, one torch thread each.

    results = run_parallel(offline_rl.course.cartpole.run_job, [{"algo": "cql", "seed": s} for s in range(5)])

Why processes, and why fresh ones:
- torch's OpenMP threads busy-spin; several multi-threaded trainings on a 2-core machine stall each other,
  while one thread per process trains small networks as fast and uses every core;
- each worker is a new interpreter that imports only the package (`python -m offline_rl.parallel`), so a
  lesson or notebook that calls `run_parallel` is never re-executed in the workers (what
  multiprocessing's spawn does with an unguarded script), and no forked torch state is shared.

`fn` must be importable by name (a module-level function of an installed module), its keyword arguments
and result picklable. Every job seeds itself, so a job gives the same result in a worker as in-process
(`workers=1` runs them in this process, one after another).

Beyond one machine, `executor="ray"` runs the same jobs as Ray tasks (one CPU and one torch thread each),
on a local Ray instance or on the cluster at `ray_address` (`pip install -e ".[ray]"`; nothing else in the
package needs Ray). A task runs on whichever node Ray picks: give it everything it needs in its arguments
and bring back what it makes in its result, not in files on that node (`offline_rl.sweep` does so).
"""

from __future__ import annotations

import importlib
import os
import pickle
import subprocess
import sys
import tempfile
import threading
import traceback
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any, Callable, Sequence

import torch

import offline_rl
from offline_rl.utils import progress_bar


class JobFailed(RuntimeError):
    """A job raised in its worker; the message holds the job's arguments and the worker's error output."""


def default_workers() -> int:
    """The number of cores this process may use."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # not Linux
        return max(1, os.cpu_count() or 1)


def _name_of(fn: Callable) -> str:
    mod, qual = getattr(fn, "__module__", None), getattr(fn, "__qualname__", "")
    if not mod or mod == "__main__" or "<" in qual:
        raise ValueError(f"run_parallel needs a function importable by name (module-level, in an installed module); "
                         f"{fn!r} is defined in {mod or 'no module'}: move it into a module, or pass workers=1")
    return f"{mod}:{qual}"


def _resolve(name: str) -> Callable:
    mod, _, qual = name.partition(":")
    obj: Any = importlib.import_module(mod)
    for part in qual.split("."):
        obj = getattr(obj, part)
    return obj


class _Workers:
    """The worker processes of one run_parallel call: started one by one, killed all at once on Ctrl-C."""

    def __init__(self) -> None:
        self.lock, self.procs, self.stopped = threading.Lock(), set(), False

    def run(self, command: list[str], env: dict[str, str]) -> tuple[int, str]:
        """Run a worker to its end: (exit status, its output). Refused once `kill_all` was called."""
        with self.lock:
            if self.stopped:
                raise JobFailed("not started: run_parallel was stopped")
            proc = subprocess.Popen(command, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
            self.procs.add(proc)
        try:
            output, _ = proc.communicate()
        finally:
            with self.lock:
                self.procs.discard(proc)
        return proc.returncode, output

    def kill_all(self) -> None:
        """Kill the running workers (their results are no longer wanted), wait for them, start no more."""
        with self.lock:
            self.stopped, procs = True, list(self.procs)
        for proc in procs:
            proc.kill()
        for proc in procs:
            proc.wait()


def _run_in_worker(name: str, job: dict[str, Any], threads: int, workers: _Workers) -> Any:
    with tempfile.TemporaryDirectory(prefix="offline_rl_job_") as tmp:
        job_file, out_file = Path(tmp) / "job.pkl", Path(tmp) / "result.pkl"
        job_file.write_bytes(pickle.dumps((name, job)))
        # The worker imports what this process can import (its sys.path), on `threads` torch threads.
        path = os.pathsep.join(p for p in sys.path if p and Path(p).exists())
        env = {**os.environ, "PYTHONPATH": path, **_thread_env(threads)}
        returncode, output = workers.run([sys.executable, "-m", "offline_rl.parallel", str(job_file), str(out_file)],
                                         env)
        if returncode != 0 or not out_file.exists():
            tail = "\n".join(output.strip().splitlines()[-25:])
            raise JobFailed(f"job {name}({job}) failed in its worker (exit status {returncode}):\n{tail}")
        ok, value = pickle.loads(out_file.read_bytes())
        if not ok:
            raise JobFailed(f"job {name}({job}) raised in its worker:\n{value}")
        return value


def run_parallel(fn: Callable, jobs: Sequence[dict[str, Any]], workers: int | None = None, threads: int = 1,
                 progress: bool = True, desc: str = "runs", executor: str = "local",
                 ray_address: str | None = None) -> list[Any]:
    """`[fn(**job) for job in jobs]`, the jobs spread over `workers` processes (default: every core).

    Results come back in the order of `jobs`. A job that fails raises JobFailed (naming the job) once the
    jobs already started have finished; Ctrl-C kills the workers and starts no further job. `executor="ray"`
    runs the jobs as Ray tasks instead (on the cluster at `ray_address`, else on a local Ray instance of
    `workers` CPUs).
    """
    jobs = [dict(j) for j in jobs]
    if executor not in ("local", "ray"):
        raise ValueError(f"executor must be 'local' or 'ray', got '{executor}'")
    workers = default_workers() if workers is None else int(workers)
    if workers < 1:
        raise ValueError(f"workers must be >= 1, got {workers}")
    bar = None
    if progress and len(jobs) > 1:
        bar = progress_bar(total=len(jobs), desc=desc, dynamic_ncols=True)
    try:
        if executor == "ray":
            return _run_ray(fn, jobs, workers, threads, ray_address, bar)
        if workers == 1 or len(jobs) <= 1:
            out = []
            for job in jobs:
                out.append(fn(**job))
                if bar is not None:
                    bar.update(1)
            return out
        name, running = _name_of(fn), _Workers()
        with ThreadPoolExecutor(max_workers=min(workers, len(jobs))) as pool:
            futures = [pool.submit(_run_in_worker, name, job, threads, running) for job in jobs]
            if bar is not None:
                for f in futures:
                    f.add_done_callback(lambda f: bar.update(1) if not f.cancelled() and f.exception() is None
                                        else None)  # a job done, not a job stopped
            try:
                return [f.result() for f in futures]
            except KeyboardInterrupt:  # Ctrl-C: the workers die too, and no job still waiting starts
                for f in futures:
                    f.cancel()
                running.kill_all()
                raise
    finally:
        if bar is not None:
            bar.close()


def _thread_env(threads: int) -> dict[str, str]:
    return {"OFFLINE_RL_THREADS": str(threads), "OMP_NUM_THREADS": str(threads), "MKL_NUM_THREADS": str(threads),
            "MPLBACKEND": "Agg"}


def _ray_task(name: str, job: dict[str, Any], threads: int) -> tuple[bool, Any]:
    """What a Ray task runs: one job on `threads` torch threads; (ok, result or traceback)."""
    torch.set_num_threads(threads)  # Ray reuses its worker processes: set it for every task
    try:
        return True, _resolve(name)(**job)
    except BaseException:  # noqa: BLE001 - reported to the driver with the job that raised it
        return False, traceback.format_exc()


def _run_ray(fn: Callable, jobs: list[dict[str, Any]], workers: int, threads: int, address: str | None,
             bar) -> list[Any]:
    """The jobs as Ray tasks of one CPU each; results in job order (see run_parallel)."""
    try:
        import ray
    except ImportError:
        raise ValueError("executor 'ray' needs Ray, an optional extra: pip install -e \".[ray]\" "
                         "(or pip install 'ray[default]'); or use the local executor") from None
    name = _name_of(fn)
    started = not ray.is_initialized()
    if started:
        runtime_env: dict[str, Any] = {"env_vars": _thread_env(threads)}
        if address is not None:  # a cluster: ship this package's code to its nodes with the tasks
            runtime_env["py_modules"] = [offline_rl]
        ray.init(address=address, num_cpus=workers if address is None else None, runtime_env=runtime_env,
                 include_dashboard=False, log_to_driver=False, configure_logging=False)
    try:
        task = ray.remote(num_cpus=1)(_ray_task)
        refs = [task.remote(name, job, threads) for job in jobs]
        pending = list(refs)
        while pending:
            done, pending = ray.wait(pending, num_returns=1)
            if bar is not None:
                bar.update(len(done))
        results = ray.get(refs)
    finally:
        if started:
            ray.shutdown()
    failed = [(job, value) for job, (ok, value) in zip(jobs, results) if not ok]
    if failed:
        job, value = failed[0]
        raise JobFailed(f"job {name}({job}) raised in its Ray task:\n{value}")
    return [value for _, value in results]


def _worker_main(job_file: str, out_file: str) -> int:
    """Entry point of a worker: run one pickled job, pickle (ok, result or traceback) to `out_file`."""
    name, job = pickle.loads(Path(job_file).read_bytes())
    try:
        result = (True, _resolve(name)(**job))
    except BaseException:  # noqa: BLE001 - reported to the parent with the job that raised it
        result = (False, traceback.format_exc())
    Path(out_file).write_bytes(pickle.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(_worker_main(sys.argv[1], sys.argv[2]))
