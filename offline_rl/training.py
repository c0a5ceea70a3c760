"""The one training loop every trainer shares: batches, logging, evaluation, checkpoints, divergence.

An *agent* is any object with
- `config`: a dataclass holding every hyper-parameter (written to summary.json),
- `train_step(batch) -> dict[str, Tensor]`: one gradient update; metrics as 0-d tensors still on the
  device (`q_mean`, `q_max`, `v_mean`, `adv_mean`, losses...). Reading them is left to this loop, which
  syncs only once per `log_every` steps,
- `policy() -> Policy`: the deterministic evaluation policy (see `offline_rl.evaluation`),
- `state_dict()` / `load_state_dict()`: nets, target nets, optimizers and anything else it learns.

The loop writes `checkpoint.pt` atomically every `checkpoint_every` steps (and on SIGINT/SIGTERM), so
a run killed at any moment resumes from its last good checkpoint and ends with exactly the parameters
of an uninterrupted run on the CPU. While it runs it appends one row per log window to `metrics.csv`
(and, with `tensorboard=True`, the same scalars to TensorBoard events in `tb/`): see `ProgressFiles`.
"""

from __future__ import annotations

import copy
import csv
import dataclasses
import importlib.util
import math
import signal
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np
import torch

from offline_rl.checkpoints import CHECKPOINT_FORMAT, load_checkpoint, save_checkpoint
from offline_rl.evaluation import EvalResult, evaluate
from offline_rl.functional_step import FunctionalStep, why_not_functional
from offline_rl.stacked import StackedAgents, StackedSampler
from offline_rl.utils import progress_bar, rng_state, set_rng_state


class TrainingDiverged(RuntimeError):
    """A loss, metric or parameter became non-finite (or |Q| passed --max-abs-q)."""


class TrainingInterrupted(KeyboardInterrupt):
    """SIGINT/SIGTERM arrived; a checkpoint was written before stopping."""


def eval_seed(seed: int, step: int) -> int:
    """Evaluation env seed at a training step. It depends only on (seed, step), so a resumed run
    evaluates on exactly the same episodes, and `offline-rl evaluate` can replay the final evaluation
    (which uses step = steps + 1)."""
    return seed * 1_000_003 + step


def _non_finite_tensor(state: Any, prefix: str = "") -> str | None:
    """Name of the first non-finite floating tensor in a nested state dict, or None."""
    if isinstance(state, torch.Tensor):
        if state.is_floating_point() and not bool(torch.isfinite(state).all()):
            return prefix or "tensor"
        return None
    if isinstance(state, dict):
        items = state.items()
    elif isinstance(state, (list, tuple)):
        items = enumerate(state)
    else:
        return None
    for k, v in items:
        bad = _non_finite_tensor(v, f"{prefix}.{k}" if prefix else str(k))
        if bad:
            return bad
    return None


@dataclass
class TrainLog:
    """Curves logged by the loop: `metrics[name]` is one value per log window (the window's mean)."""

    steps: list[int] = field(default_factory=list)
    metrics: dict[str, list[float]] = field(default_factory=dict)
    eval_steps: list[int] = field(default_factory=list)
    eval_return_mean: list[float] = field(default_factory=list)
    eval_return_std: list[float] = field(default_factory=list)
    eval_normalized_mean: list[float] = field(default_factory=list)
    eval_episodes: list[int] = field(default_factory=list)  # episodes of each periodic evaluation

    def as_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    def last_eval(self) -> dict[str, Any] | None:
        """The last periodic evaluation: {step, episodes, return_mean, return_std, normalized_mean}, or None.
        Not the final evaluation, which has its own episodes (`final_episodes`) after the last step."""
        if not self.eval_steps:
            return None
        aligned = len(self.eval_episodes) == len(self.eval_steps)  # a log from before eval_episodes existed
        return {"step": self.eval_steps[-1], "episodes": self.eval_episodes[-1] if aligned else None,
                "return_mean": self.eval_return_mean[-1], "return_std": self.eval_return_std[-1],
                "normalized_mean": (self.eval_normalized_mean[-1]
                                    if len(self.eval_normalized_mean) == len(self.eval_steps) else None)}

    def row(self, i: int) -> dict[str, Any]:
        """Log window i as one metrics.csv row: step, its metrics, and the evaluation at that step (if any)."""
        step = self.steps[i]
        row: dict[str, Any] = {"step": step, **{k: v[i] for k, v in self.metrics.items()}}
        if step in self.eval_steps:  # evaluations happen at the end of a log window, so at a logged step
            j = self.eval_steps.index(step)
            row["eval_return_mean"], row["eval_return_std"] = self.eval_return_mean[j], self.eval_return_std[j]
            if len(self.eval_episodes) == len(self.eval_steps):
                row["eval_episodes"] = self.eval_episodes[j]
            if len(self.eval_normalized_mean) == len(self.eval_steps):
                row["eval_normalized_mean"] = self.eval_normalized_mean[j]
        return row


def eval_label(step: int, episodes: int | None) -> str:
    """How a periodic evaluation is named everywhere (progress bar, figure): "eval@3000 (10 ep)", which
    is not the final evaluation ("final (100 ep)", on other episodes after the last step)."""
    return f"eval@{step}" + (f" ({episodes} ep)" if episodes else "")


def tensorboard_available() -> bool:
    """Whether TensorBoard's package is installed (checked before a run writes anything)."""
    return importlib.util.find_spec("tensorboard") is not None


TENSORBOARD_MISSING = ("--tensorboard needs the tensorboard package, which is not installed: "
                       "pip install -e '.[tensorboard]' (or pip install tensorboard)")


class ProgressFiles:
    """What a run writes while it goes, one row per log window: `metrics.csv` and, optionally, TensorBoard.

    `metrics.csv` (the habit of CleanRL's and Spinning Up's progress files): the columns are `step`, the
    agent's metrics (the window's mean of each), then `eval_episodes`, `eval_return_mean`,
    `eval_return_std` (and `eval_normalized_mean` where the data has reference scores), empty in rows
    without an evaluation. Each row is flushed when written, so `tail -f RUN/metrics.csv` or
    `pandas.read_csv` follows the run. With `tensorboard`, the same scalars go to `RUN/tb/` (`train/NAME`,
    `eval/return_mean`, ...; `tensorboard --logdir RUN/tb`).

    On resume, metrics.csv is rewritten from the checkpoint's log (the rows a killed run wrote past its
    checkpoint are dropped: the loop writes them again), and TensorBoard purges the events past that step,
    so a resumed run ends with the rows of an uninterrupted one.
    """

    def __init__(self, out_dir: str | Path, log: TrainLog, normalized: bool = False, tensorboard: bool = False):
        self.path = Path(out_dir) / "metrics.csv"
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._eval_columns = ["eval_episodes", "eval_return_mean", "eval_return_std"] + (
            ["eval_normalized_mean"] if normalized else [])
        self._file = self._csv = None
        self._tb = None
        start = log.steps[-1] if log.steps else 0
        if tensorboard:
            try:
                from torch.utils.tensorboard import SummaryWriter
            except ImportError:
                raise ImportError(TENSORBOARD_MISSING) from None
            self._tb = SummaryWriter(str(Path(out_dir) / "tb"), purge_step=start + 1)
        if log.steps:
            self._open(list(log.metrics))
            for i in range(len(log.steps)):
                self._csv.writerow(log.row(i))
            self._file.flush()
        elif self.path.exists():  # a fresh start in a folder that held an earlier run's file
            self.path.unlink()

    def _open(self, metric_names: list[str]) -> None:
        self._file = open(self.path, "w", newline="")
        self._csv = csv.DictWriter(self._file, ["step", *metric_names, *self._eval_columns], restval="")
        self._csv.writeheader()

    def write_last(self, log: TrainLog) -> None:
        """Append the log's last window (and the evaluation at its step) and flush."""
        row = log.row(len(log.steps) - 1)
        if self._csv is None:
            self._open(list(log.metrics))
        self._csv.writerow(row)
        self._file.flush()
        if self._tb is not None:
            step = row["step"]
            for k, v in row.items():
                if k != "step" and v != "":
                    self._tb.add_scalar(f"eval/{k[5:]}" if k.startswith("eval_") else f"train/{k}", v, step)
            self._tb.flush()

    def write_final(self, final: EvalResult | None, step: int) -> None:
        """The final evaluation (TensorBoard only: metrics.csv holds the periodic ones)."""
        if self._tb is not None and final is not None:
            self._tb.add_scalar("final/return_mean", final.mean, step)
            self._tb.add_scalar("final/return_std", final.std, step)
            self._tb.flush()

    def close(self) -> None:
        if self._file is not None:
            self._file.close()
        if self._tb is not None:
            self._tb.close()


class TrainClock:
    """Seconds spent in training steps (evaluations and checkpoints left out), with this process's first log
    window apart: that window pays the warm-up (first allocations and, with torch.compile, the compilation,
    about a minute on a CPU), the windows after it are the steady state."""

    def __init__(self, seconds_before: float = 0.0, start_step: int = 0):
        self.seconds = seconds_before  # the whole run's, earlier (resumed) processes included
        self.start_step = self.warmup_end = self.last_step = start_step
        self.warmup_seconds: float | None = None
        self._steady_seconds = 0.0
        self._t0 = time.perf_counter()

    def start(self) -> None:
        self._t0 = time.perf_counter()

    def stop(self, step: int) -> None:
        """The steps up to `step` are done: add their seconds."""
        dt = time.perf_counter() - self._t0
        self.seconds += dt
        if self.warmup_seconds is None:
            self.warmup_seconds, self.warmup_end = dt, step
        else:
            self._steady_seconds += dt
        self.last_step = step

    def rates(self, steps: int) -> dict[str, Any]:
        """`train_steps_per_s`: the steady state (the steps after this process's first log window over their
        seconds; the overall rate when there was only one window), `train_steps_per_s_overall`: all `steps`
        over all training seconds, warm-up included, `warmup_seconds` / `warmup_steps`: the first window."""
        done = self.last_step > self.start_step
        overall = steps / self.seconds if self.seconds > 0 and done else None
        steady = ((self.last_step - self.warmup_end) / self._steady_seconds if self._steady_seconds > 0 else overall)
        return {"train_seconds": self.seconds, "train_steps_per_s": steady, "train_steps_per_s_overall": overall,
                "warmup_seconds": self.warmup_seconds, "warmup_steps": self.warmup_end - self.start_step}


class StopOnSignal:
    """Within `with StopOnSignal() as stop:`, SIGINT/SIGTERM only set `stop.signal` (their name), so the loop
    can write a checkpoint before it stops. Outside the main thread it installs nothing."""

    def __init__(self) -> None:
        self.signal: str | None = None
        self._old: dict = {}

    def _handler(self, signum, _frame) -> None:
        self.signal = signal.Signals(signum).name

    def __enter__(self) -> "StopOnSignal":
        try:
            for sig in (signal.SIGINT, signal.SIGTERM):
                self._old[sig] = signal.signal(sig, self._handler)
        except ValueError:  # not the main thread: no signal handling
            self._old = {}
        return self

    def __exit__(self, *exc) -> None:
        for sig, h in self._old.items():
            signal.signal(sig, h)


def window_values(window: list[dict[str, torch.Tensor]]) -> tuple[list[str], torch.Tensor]:
    """The metrics of a log window as (names, values) with values of shape (steps, names, ...), on the CPU:
    the loop's one host sync per window."""
    names = list(window[0])
    return names, torch.stack([torch.stack([m[k].detach().float() for k in names]) for m in window]).cpu()


def check_window(names: list[str], values: torch.Tensor, window_start: int, max_abs_q: float | None = None,
                 ckpt_path: Path | None = None) -> dict[str, float]:
    """The window's mean of each metric; raises TrainingDiverged, naming the metric and the step, when a
    value is not finite or |q_max|, |q_min| or |q_data_max| passed `max_abs_q`. `values`: (steps, names)."""
    kept = (f", the last good checkpoint ({ckpt_path}) was kept"
            if ckpt_path is not None and Path(ckpt_path).exists() else "")
    finite = torch.isfinite(values)
    if not bool(finite.all()):
        row, col = map(int, (~finite).nonzero()[0])
        raise TrainingDiverged(f"'{names[col]}' became {values[row, col].item()} at step {window_start + row + 1}; "
                               f"training stopped" + kept)
    if max_abs_q is not None:
        for qname in ("q_max", "q_min", "q_data_max"):
            if qname in names:
                col = names.index(qname)
                over = (values[:, col].abs() > max_abs_q).nonzero()
                if len(over):
                    row = int(over[0])
                    raise TrainingDiverged(f"'{qname}' = {values[row, col].item():.4g} passed --max-abs-q {max_abs_q} "
                                           f"at step {window_start + row + 1}; training stopped" + kept)
    return dict(zip(names, values.mean(0).tolist()))


def record_window(log: TrainLog, step: int, means: dict[str, float]) -> None:
    log.steps.append(step)
    for k, v in means.items():
        log.metrics.setdefault(k, []).append(v)


def record_eval(log: TrainLog, step: int, res: EvalResult) -> None:
    log.eval_steps.append(step)
    log.eval_episodes.append(len(res.returns))
    log.eval_return_mean.append(res.mean)
    log.eval_return_std.append(res.std)
    if res.normalized is not None:
        log.eval_normalized_mean.append(float(res.normalized.mean()))


def write_checkpoint(path: Path, agent: Any, sampler: Any, step: int, log: TrainLog, train_seconds: float,
                     extra: dict | None = None) -> None:
    """Nets, optimizers, sampler, RNG states, step and curves, atomically; refuses non-finite parameters."""
    state = agent.state_dict()
    bad = _non_finite_tensor(state)
    if bad:
        raise TrainingDiverged(f"parameter '{bad}' is not finite at step {step}; the last good "
                               f"checkpoint ({path}) was kept")
    save_checkpoint(path, {"format": CHECKPOINT_FORMAT, "agent": state, "sampler": sampler.state_dict(),
                           "rng": rng_state(), "step": step, "log": log.as_dict(),
                           "train_seconds": train_seconds, **(extra or {})})


def read_checkpoint_into(path: Path, agent: Any, sampler: Any) -> tuple[int, TrainLog, float]:
    """Load a checkpoint into `agent`, `sampler` and the global RNGs; (step, log, train_seconds)."""
    payload = load_checkpoint(path, map_location="cpu")
    agent.load_state_dict(payload["agent"])
    sampler.load_state_dict(payload["sampler"])
    set_rng_state(payload["rng"])
    return int(payload["step"]), TrainLog(**payload["log"]), float(payload.get("train_seconds", 0.0))


def train(agent: Any, sampler: Any, steps: int, *, out_dir: str | Path | None = None,
          eval_env: str | Callable | None = None, eval_every: int = 0, eval_episodes: int = 10,
          eval_num_envs: int = 8, final_episodes: int = 0, seed: int = 0, log_every: int = 100,
          checkpoint_every: int = 0, resume: bool = False, max_abs_q: float | None = None,
          ref_min_score: float | None = None, ref_max_score: float | None = None,
          extra_checkpoint: dict | None = None, progress: bool = True, tensorboard: bool = False,
          on_log: Callable[[int, dict[str, float]], None] | None = None,
          window_metrics: Callable[[Any], dict[str, float]] | None = None) -> dict[str, Any]:
    """Train `agent` for `steps` updates on batches from `sampler`; return the run's results.

    `train_agents` with one agent (the loop is the same for one seed and for K stacked seeds). With
    `out_dir`, writes `checkpoint.pt`, `metrics.csv` as the run goes (and TensorBoard events in `tb/` with
    `tensorboard`; see `ProgressFiles`). Returns a dict with `log` (TrainLog as a dict), `last_eval` (the
    last periodic evaluation, `TrainLog.last_eval`), `final` (the final evaluation's summary, on
    `final_episodes` other episodes, or None), `final_eval` (its EvalResult), `steps_done`, and the speed
    fields of `TrainClock.rates` (`train_steps_per_s`: steady state; `train_steps_per_s_overall`,
    `warmup_seconds`, `warmup_steps`, `train_seconds`). Raises TrainingDiverged (after keeping the last good
    checkpoint) and TrainingInterrupted (after writing one). `on_log(step, means)` is called after every
    log window; `window_metrics(agent)` (e.g. the loss on held-out episodes) adds its values to every log
    window's metrics, computed on the agent's weights at the window's end.
    """
    res = train_agents([agent], [sampler], steps, seeds=[seed], out_dirs=None if out_dir is None else [out_dir],
                       eval_env=eval_env, eval_every=eval_every, eval_episodes=eval_episodes,
                       eval_num_envs=eval_num_envs, final_episodes=final_episodes, log_every=log_every,
                       checkpoint_every=checkpoint_every, resume=resume, max_abs_q=max_abs_q,
                       ref_min_score=ref_min_score, ref_max_score=ref_max_score, extra_checkpoint=extra_checkpoint,
                       progress=progress, tensorboard=tensorboard, on_log=on_log,
                       window_metrics=window_metrics)[0]
    if res["diverged"]:
        raise TrainingDiverged(res["diverged"])
    del res["diverged"]
    return res


class KeepLowestHeldout:
    """`window_metrics` for `train`: the agent's loss on held-out episodes every log window
    (`agent.heldout_metrics(heldout)`), and a copy of the agent's state from the window where `key` was lowest:
    early stopping on episodes the model never trained on. After training, `restore(agent)` loads that state;
    `best_step` is its training step (the budget the held-out loss chose), `best_value` the loss there."""

    def __init__(self, heldout: Any, key: str = "heldout_loss_action"):
        self.heldout, self.key = heldout, key
        self.best_value, self.best_step, self.state = float("inf"), None, None

    def __call__(self, agent: Any) -> dict[str, float]:
        metrics = agent.heldout_metrics(self.heldout)
        if metrics[self.key] < self.best_value:
            self.best_value, self.best_step = float(metrics[self.key]), int(agent.step)
            self.state = copy.deepcopy(agent.state_dict())
        return metrics

    def restore(self, agent: Any) -> None:
        if self.state is None:
            raise RuntimeError("KeepLowestHeldout.restore: no log window was measured (train with window_metrics=it)")
        agent.load_state_dict(self.state)


class _OneAgent:
    """One agent as the loop drives K stacked ones (`stacked.StackedAgents`): its own `train_step`, metrics
    given a seed dimension of 1, and nothing to write back."""

    def __init__(self, agent: Any):
        self.train_step_of = agent.train_step

    def train_step(self, batch: Any) -> dict[str, torch.Tensor]:
        return self.train_step_of(batch)

    def sync_agents(self) -> None:
        pass


def train_agents(agents: Sequence[Any], samplers: Sequence[Any], steps: int, *, seeds: Sequence[int],
                 out_dirs: Sequence[str | Path] | None = None, eval_env: str | Callable | None = None,
                 eval_every: int = 0, eval_episodes: int = 10, eval_num_envs: int = 8, final_episodes: int = 0,
                 log_every: int = 100, checkpoint_every: int = 0, resume: bool = False,
                 max_abs_q: float | None = None, ref_min_score: float | None = None,
                 ref_max_score: float | None = None, extra_checkpoint: dict | None = None, progress: bool = True,
                 tensorboard: bool = False,
                 on_log: Callable[[int, dict[str, float]], None] | None = None,
                 window_metrics: Callable[[Any], dict[str, float]] | None = None) -> list[dict[str, Any]]:
    """The training loop, for K agents of one kind (K seeds; K = 1 is `train`): K > 1 are trained stacked,
    one vmapped update of all K per step (`offline_rl.stacked`), one agent by its own `train_step`.

    Each seed logs, evaluates (on `eval_seed(seeds[k], step)`, the episodes of its single run), checkpoints
    and writes its `metrics.csv` (and `tb/` with `tensorboard`) into `out_dirs[k]`, so each folder resumes
    and evaluates as a single run. The metrics stay on the device between log windows: one host sync per
    window. A seed whose loss or parameters stop being finite (or pass `max_abs_q`) stops there, keeping
    its last good checkpoint (its result's `diverged` is the message, else None); the other seeds go on.
    Returns one result per seed, as `train` returns (the speed fields are those of the steps every seed
    took); `on_log(step, means of seed 0)` after each log window. `window_metrics(agent)`, when given, is
    called on each seed's agent at the end of every log window (after syncing stacked weights back) and its
    values join that window's metrics (e.g. `heldout_loss_action`); it must not touch the training RNG.
    """
    k_seeds = len(agents)
    if not (len(samplers) == len(seeds) == k_seeds) or (out_dirs is not None and len(out_dirs) != k_seeds):
        raise ValueError("train_agents needs one sampler, seed (and out_dir) per agent")
    ckpts = [Path(d) / "checkpoint.pt" for d in out_dirs] if out_dirs is not None else [None] * k_seeds
    logs, start, train_seconds = [TrainLog() for _ in agents], 0, 0.0
    if resume:
        got = []
        for ckpt, agent, sampler in zip(ckpts, agents, samplers):
            if ckpt is None or not ckpt.exists():
                raise FileNotFoundError(f"--resume: no checkpoint at {ckpt}")
            got.append(read_checkpoint_into(ckpt, agent, sampler))
        if len({g[0] for g in got}) != 1:
            raise ValueError(f"--resume: the seeds' checkpoints are at different steps ({[g[0] for g in got]}); "
                             "resume each seed folder on its own with `offline-rl train ALGO --resume DIR/seed_N`")
        start, train_seconds = got[0][0], got[0][2]
        logs = [g[1] for g in got]
    clock = TrainClock(train_seconds, start)
    if k_seeds == 1:
        updater, sampler = _OneAgent(agents[0]), samplers[0]
    else:
        updater, sampler = StackedAgents(agents), StackedSampler(samplers)
    diverged: list[str | None] = [None] * k_seeds
    normalized = ref_min_score is not None and ref_max_score is not None

    def active() -> list[int]:
        return [k for k in range(k_seeds) if diverged[k] is None]

    def checkpoint(step: int, k: int) -> None:
        if ckpts[k] is not None:
            try:
                write_checkpoint(ckpts[k], agents[k], samplers[k], step, logs[k], clock.seconds, extra_checkpoint)
            except TrainingDiverged as e:
                diverged[k] = str(e)

    def run_eval(k: int, n_episodes: int, step: int) -> EvalResult:
        return evaluate(agents[k].policy(), eval_env, episodes=n_episodes, num_envs=eval_num_envs,
                        seed=eval_seed(seeds[k], step), ref_min_score=ref_min_score, ref_max_score=ref_max_score)

    files = [ProgressFiles(d, log, normalized=normalized, tensorboard=tensorboard)
             for d, log in zip(out_dirs, logs)] if out_dirs is not None else []
    bar = None
    if progress:
        bar = progress_bar(total=steps, initial=start, desc="train" if k_seeds == 1 else f"train {k_seeds} seeds "
                           "stacked", dynamic_ncols=True, mininterval=1.0)
    window: list[dict[str, torch.Tensor]] = []
    window_start = start
    finals: list[EvalResult | None] = [None] * k_seeds
    try:
        with StopOnSignal() as stop:
            clock.start()
            for step in range(start + 1, steps + 1):
                window.append(updater.train_step(sampler.sample()))  # metrics stay on the device: no sync here
                at_log = step % log_every == 0 or step == steps
                at_ckpt = checkpoint_every > 0 and step % checkpoint_every == 0
                at_eval = eval_every > 0 and eval_env is not None and step % eval_every == 0
                if not (at_log or at_ckpt or at_eval or stop.signal):
                    continue
                names, values = window_values(window)  # (steps, names, K); one agent's metrics have no K
                values = values.unsqueeze(-1) if k_seeds == 1 else values
                if window_metrics is not None:
                    updater.sync_agents()
                logged = []
                for k in active():
                    try:
                        means = check_window(names, values[..., k], window_start, max_abs_q, ckpts[k])
                        record_window(logs[k], step, {**means, **(window_metrics(agents[k]) if window_metrics
                                                                  else {})})
                        logged.append(k)
                    except TrainingDiverged as e:
                        diverged[k] = str(e)
                window, window_start = [], step
                clock.stop(step)
                if not active():
                    break
                if at_eval or at_ckpt or stop.signal:
                    updater.sync_agents()
                for k in active() if at_eval else []:
                    record_eval(logs[k], step, run_eval(k, eval_episodes, step))
                for k in logged if files else []:
                    files[k].write_last(logs[k])
                if on_log is not None and 0 in logged:
                    on_log(step, {n: v[-1] for n, v in logs[0].metrics.items()})
                for k in active() if (at_ckpt or stop.signal) else []:
                    checkpoint(step, k)
                if bar is not None:
                    bar.set_postfix(_bar_postfix(names, [logs[k] for k in active()], k_seeds,
                                                 evaluating=eval_env is not None), refresh=False)
                    bar.update(step - bar.n)
                if not active():
                    break
                if stop.signal:
                    raise TrainingInterrupted(f"{stop.signal} at step {step}: " + _saved_where(ckpts))
                clock.start()
        updater.sync_agents()
        for k in active():
            if final_episodes > 0 and eval_env is not None:
                finals[k] = run_eval(k, final_episodes, steps + 1)
                if files:
                    files[k].write_final(finals[k], steps)
            checkpoint(steps, k)
    finally:
        if bar is not None:
            bar.close()
        for f in files:
            f.close()
    rates = clock.rates(steps)
    results = []
    for k in range(k_seeds):
        if diverged[k] is not None:
            results.append({"diverged": diverged[k], "log": logs[k].as_dict(),
                            "last_eval": logs[k].last_eval(), "final": None, "final_eval": None, "steps_done": None,
                            **rates, "train_steps_per_s": None, "train_steps_per_s_overall": None})
            continue
        final = finals[k]
        results.append({"log": logs[k].as_dict(), "steps_done": steps, **rates, "last_eval": logs[k].last_eval(),
                        "final": final.summary() if final else None, "final_eval": final, "diverged": None})
    return results


def _saved_where(ckpts: Sequence[Path | None]) -> str:
    """What a stop signal leaves, for TrainingInterrupted's message."""
    if ckpts[0] is None:
        return "no output directory, nothing saved" if len(ckpts) == 1 else "no output directories, nothing saved"
    if len(ckpts) == 1:
        return f"checkpoint saved to {ckpts[0]}; continue with --resume {ckpts[0].parent}"
    return f"checkpoints saved to {', '.join(str(c.parent) for c in ckpts)}"


def _bar_eval(log: TrainLog, evaluating: bool = True) -> dict[str, str]:
    """The progress bar's evaluation entry: {"eval@3000 (10 ep)": "469.4"}, named so that it is not taken for
    the final evaluation (other episodes, after the last step)."""
    if not evaluating:  # no environment to evaluate in (a log made with env=None)
        return {"return": "evaluation off"}
    last = log.last_eval()
    if last is None or not math.isfinite(last["return_mean"]):
        return {"return": "no eval yet"}
    return {eval_label(last["step"], last["episodes"]): f"{last['return_mean']:.1f}"}


def _bar_postfix(names: list[str], logs: Sequence[TrainLog], k_seeds: int, evaluating: bool = True
                 ) -> dict[str, str]:
    """The progress bar's entries: one seed's first loss and last evaluation, named so that it is not taken
    for the final evaluation ("eval@3000 (10 ep)"); K seeds: how many still train and their mean evaluation."""
    if k_seeds == 1:
        means = {n: v[-1] for n, v in logs[0].metrics.items()} if logs else {}
        loss_key = next((k for k in means if k.startswith("loss")), names[0])
        entry = {loss_key: f"{means[loss_key]:.4g}"} if loss_key in means else {}
        return {**entry, **_bar_eval(logs[0], evaluating)} if logs else entry
    last = [log.last_eval() for log in logs]
    out = {"seeds training": str(len(logs))}
    if not last or any(x is None for x in last) or len({x["step"] for x in last}) != 1:
        return out
    mean = sum(x["return_mean"] for x in last) / len(last)
    if math.isfinite(mean):
        episodes = f"{last[0]['episodes']} ep, " if last[0]["episodes"] else ""
        out[f"{eval_label(last[0]['step'], None)} ({episodes}mean of {len(last)} seeds)"] = f"{mean:.1f}"
    return out


def compile_agent(agent: Any, whole_step: bool | None = None, **compile_kwargs: Any) -> Any:
    """Compile the agent's training step with torch.compile, in place; returns the agent.

    Two forms. The whole update (`whole_step`; the default wherever it fits, `functional_step.why_not_functional`:
    continuous and discrete IQL, naive DQN, CQL, BC without gradient clip or weight decay): `agent.train_step`
    becomes a `functional_step.FunctionalStep`, the agent's own loss, its gradient, Adam and Polyak as one pure
    function under torch.compile(fullgraph=True), on the agent's own tensors (its state_dict, checkpoints and
    resume are unchanged); bench/bench_jax_iql.py measures it against the loss-only form.

    The loss only (`whole_step=False`, and every other agent): `agent.loss(batch)` is replaced by its compiled
    version: one graph of the forward pass and, through
    AOTAutograd, of its backward, so `train_step` (zero_grad, `loss.backward()`, the optimizer, Polyak) runs
    compiled kernels for everything but two calls that already are one kernel each: the fused Adam step (which
    torch.compile deliberately leaves to PyTorch's own fused kernel) and the `_foreach_lerp_` of Polyak. The
    Python bookkeeping of `train_step` (learning-rate schedules, step counters) stays eager, so nothing
    recompiles as the step count grows. The first steps pay the compilation (tens of seconds on a CPU);
    the results equal eager ones to float round-off (bench/bench_speed.py measures both).
    """
    if not hasattr(agent, "loss"):
        raise ValueError(f"{type(agent).__name__} has no loss(batch) method; compile_agent compiles that")
    if whole_step is None:
        whole_step = why_not_functional(agent) is None
    if whole_step:  # an instance attribute: the training loop's agent.train_step(batch) finds it
        agent.train_step = FunctionalStep(agent, **compile_kwargs)
        return agent
    kwargs = {"dynamic": False, **compile_kwargs}
    agent.loss = torch.compile(agent.loss, **kwargs)  # an instance attribute: train_step's self.loss finds it
    agent.loss_compiled = True  # (`stacked.why_not_stackable` reads it)
    return agent


def smooth(x: list[float] | np.ndarray, k: int = 5) -> np.ndarray:
    """Moving average over k points (edges averaged over what exists), for noisy curves."""
    x = np.asarray(x, dtype=np.float64)
    if len(x) == 0 or k <= 1:
        return x
    c = np.cumsum(np.insert(x, 0, 0.0))
    out = np.empty_like(x)
    for i in range(len(x)):
        lo, hi = max(0, i - k // 2), min(len(x), i + k // 2 + 1)
        out[i] = (c[hi] - c[lo]) / (hi - lo)
    return out


def result_line(res: dict[str, Any]) -> str:
    """A run's result in one line, each return named for what it is:
    "125 train steps/s (steady; warm-up 58.1 s); eval@3000 (10 ep): 469.4; final (100 ep): 393.2 +- 142.3"."""
    parts = []
    if res.get("train_steps_per_s"):
        speed = f"{res['train_steps_per_s']:.0f} train steps/s"
        if res.get("warmup_seconds") is not None and res.get("train_steps_per_s_overall") != res["train_steps_per_s"]:
            speed += f" (steady; warm-up {res['warmup_seconds']:.1f} s)"
        parts.append(speed)
    last = res.get("last_eval")
    if last:
        parts.append(f"{eval_label(last['step'], last['episodes'])}: {last['return_mean']:.1f}")
    final = res.get("final")
    if final:
        text = f"final ({final['episodes']} ep): {final['return_mean']:.1f} +- {final['return_std']:.1f}"
        if final.get("normalized_mean") is not None:
            text += f" (normalized {final['normalized_mean']:.1f})"
        parts.append(text)
    return "; ".join(parts) or "no steps trained"
