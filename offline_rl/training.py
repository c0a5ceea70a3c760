"""The one training loop every trainer shares: batches, logging, evaluation, checkpoints, divergence.

An *agent* is any object with
- `config`: a dataclass holding every hyper-parameter (written to summary.json),
- `train_step(batch) -> dict[str, Tensor]`: one gradient update; metrics as 0-d tensors still on the
  device (`q_mean`, `q_max`, `v_mean`, `adv_mean`, losses...). Reading them is left to this loop, which
  syncs only once per `log_every` steps,
- `policy() -> Policy`: the deterministic evaluation policy (see `offline_rl.evaluation`),
- `state_dict()` / `load_state_dict()`: nets, target nets, optimizers and anything else it learns.

The loop (`train_agents`) drives an *updater*, ready made: `agents` (the K >= 1 agents it trains),
`train_step(batch)` (one update of all of them; with K > 1 each metric has a last dimension of K),
`sync_agents()` (write the update's state back into the agents before they are evaluated or checkpointed) and
`load_agents()` (read the agents' state in again, after a resume loaded their checkpoints into them).
One agent is `OneAgent(agent)` (what `train` passes); K seeds stacked as one, and the compiled step, come from
the speed layer above this module (`offline_rl.updaters`: `stacked.StackedAgents`, `updaters.compile_agent`),
which decides whether to stack or compile: this loop imports none of it.

The loop writes `checkpoint.pt` atomically every `checkpoint_every` steps (and on SIGINT/SIGTERM), so
a run killed at any moment resumes from its last good checkpoint and ends with exactly the parameters
of an uninterrupted run on the CPU. While it runs it appends one row per log window to `metrics.csv`
(and, with `tensorboard=True`, the same scalars to TensorBoard events in `tb/`): see
`offline_rl.train_log.ProgressFiles`.
"""

from __future__ import annotations

import copy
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
from offline_rl.loop_config import LoopConfig
from offline_rl.train_log import ProgressFiles, TrainLog, eval_label, record_eval, record_window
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


# A loop called from code (`train`, the lessons) does only what it is asked: LoopConfig's defaults (those of an
# `offline-rl train` run) with no evaluation and no checkpoints unless asked, and 10 episodes when it evaluates.
CODE_DEFAULTS: dict[str, Any] = {"eval_every": 0, "eval_episodes": 10, "final_episodes": 0, "checkpoint_every": 0}


def train(agent: Any, sampler: Any, steps: int, *, seed: int = 0, out_dir: str | Path | None = None,
          eval_env: str | Callable | None = None, resume: bool = False, ref_min_score: float | None = None,
          ref_max_score: float | None = None, extra_checkpoint: dict | None = None, progress: bool = True,
          on_log: Callable[[int, dict[str, float]], None] | None = None,
          window_metrics: Callable[[Any], dict[str, float]] | None = None, **loop_options: Any) -> dict[str, Any]:
    """Train `agent` for `steps` updates on batches from `sampler`; return the run's results.

    `train_agents` with one agent (`OneAgent`: its own `train_step`, compiled or not). With
    `out_dir`, writes `checkpoint.pt`, `metrics.csv` as the run goes (and TensorBoard events in `tb/` with
    `tensorboard`; see `ProgressFiles`). Returns a dict with `log` (TrainLog as a dict), `last_eval` (the
    last periodic evaluation, `TrainLog.last_eval`), `final` (the final evaluation's summary, on
    `final_episodes` other episodes, or None), `final_eval` (its EvalResult), `steps_done`, and the speed
    fields of `TrainClock.rates` (`train_steps_per_s`: steady state; `train_steps_per_s_overall`,
    `warmup_seconds`, `warmup_steps`, `train_seconds`). Raises TrainingDiverged (after keeping the last good
    checkpoint) and TrainingInterrupted (after writing one). `on_log(step, means)` is called after every
    log window; `window_metrics(agent)` (e.g. the loss on held-out episodes) adds its values to every log
    window's metrics, computed on the agent's weights at the window's end. `loop_options`: the other fields of
    `LoopConfig` (`log_every`, `eval_every`, `eval_episodes`, `final_episodes`, `checkpoint_every`, `max_abs_q`,
    `tensorboard`, `eval_num_envs`), over `CODE_DEFAULTS`; a bad number is a ValueError that names it.
    """
    loop = LoopConfig(**{**CODE_DEFAULTS, **loop_options, "steps": steps})
    res = train_agents(OneAgent(agent), sampler, loop, seeds=[seed], out_dirs=None if out_dir is None else [out_dir],
                       eval_env=eval_env, resume=resume, ref_min_score=ref_min_score, ref_max_score=ref_max_score,
                       extra_checkpoint=extra_checkpoint, progress=progress, on_log=on_log,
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


class OneAgent:
    """One agent as the loop's updater: its own `train_step` (eager, or compiled by `updaters.compile_agent`),
    and nothing to write back."""

    def __init__(self, agent: Any):
        self.agents = [agent]
        self._train_step = agent.train_step

    def train_step(self, batch: Any) -> dict[str, torch.Tensor]:
        return self._train_step(batch)

    def sync_agents(self) -> None:
        """Nothing to write back: the update is the agent's own."""

    def load_agents(self) -> None:
        """Nothing to read in: the update works on the agent's own tensors."""


def seed_samplers(sampler: Any, k_seeds: int) -> list[Any]:
    """Each seed's own sampler, whose state goes into that seed's checkpoint: `sampler` itself for one agent; for
    K stacked agents, the K samplers the stacked sampler draws from (its `samplers`)."""
    if k_seeds == 1:
        return [sampler]
    own = list(getattr(sampler, "samplers", []))
    if len(own) != k_seeds:
        raise ValueError(f"train_agents: an updater of {k_seeds} agents needs a sampler that draws from "
                         f"{k_seeds} seed samplers (its `samplers`, e.g. stacked.StackedSampler), got "
                         f"{type(sampler).__name__}")
    return own


@dataclass
class _Seed:
    """One seed in the loop: its agent and sampler, its checkpoint, its curves and files, and why it stopped."""

    index: int  # its position in the updater (the last dimension of stacked metrics)
    agent: Any
    sampler: Any
    seed: int
    checkpoint: Path | None
    log: TrainLog = field(default_factory=TrainLog)
    files: ProgressFiles | None = None
    diverged: str | None = None  # the message, when its loss or parameters stopped being finite
    final: EvalResult | None = None


def _resume_seeds(seeds: list[_Seed]) -> tuple[int, float]:
    """Load each seed's checkpoint into its agent, sampler and log (and the global RNGs); (step, train seconds)."""
    got = []
    for s in seeds:
        if s.checkpoint is None or not s.checkpoint.exists():
            raise FileNotFoundError(f"--resume: no checkpoint at {s.checkpoint}")
        step, s.log, seconds = read_checkpoint_into(s.checkpoint, s.agent, s.sampler)
        got.append((step, seconds))
    if len({step for step, _ in got}) != 1:
        raise ValueError(f"--resume: the seeds' checkpoints are at different steps ({[step for step, _ in got]}); "
                         "resume each seed folder on its own with `offline-rl train ALGO --resume DIR/seed_N`")
    return got[0]


def _log_window(seeds: list[_Seed], window: list[dict[str, torch.Tensor]], window_start: int, step: int,
                max_abs_q: float | None, window_metrics: Callable[[Any], dict[str, float]] | None
                ) -> tuple[list[str], list[_Seed]]:
    """Check each training seed's window (`check_window`) and append its means (and `window_metrics` of its
    agent) to its log; a seed whose values are not finite stops here. (metric names, the seeds logged)."""
    names, values = window_values(window)  # (steps, names, K); one agent's metrics have no K
    values = values.unsqueeze(-1) if values.dim() == 2 else values
    logged = []
    for s in seeds:
        try:
            means = check_window(names, values[..., s.index], window_start, max_abs_q, s.checkpoint)
            record_window(s.log, step, {**means, **(window_metrics(s.agent) if window_metrics else {})})
            logged.append(s)
        except TrainingDiverged as e:
            s.diverged = str(e)
    return names, logged


def _write_checkpoint(s: _Seed, step: int, train_seconds: float, extra: dict | None) -> None:
    """Seed `s`'s checkpoint (when it has a folder); non-finite parameters stop that seed instead."""
    if s.checkpoint is not None:
        try:
            write_checkpoint(s.checkpoint, s.agent, s.sampler, step, s.log, train_seconds, extra)
        except TrainingDiverged as e:
            s.diverged = str(e)


def train_agents(updater: Any, sampler: Any, loop: LoopConfig, *, seeds: Sequence[int],
                 out_dirs: Sequence[str | Path] | None = None, eval_env: str | Callable | None = None,
                 resume: bool = False, ref_min_score: float | None = None, ref_max_score: float | None = None,
                 extra_checkpoint: dict | None = None, progress: bool = True,
                 on_log: Callable[[int, dict[str, float]], None] | None = None,
                 window_metrics: Callable[[Any], dict[str, float]] | None = None) -> list[dict[str, Any]]:
    """The training loop: `updater` (see the module docstring: one agent, `OneAgent`, or K seeds stacked as one,
    made by `offline_rl.updaters`) trained for `loop.steps` updates on batches from `sampler`, with the log,
    evaluation and checkpoint intervals of `loop` (`offline_rl.loop_config.LoopConfig`).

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
    agents = list(updater.agents)
    if len(seeds) != len(agents) or (out_dirs is not None and len(out_dirs) != len(agents)):
        raise ValueError("train_agents needs one seed (and out_dir) per agent of the updater")
    run = [_Seed(k, agent, own, seed, None if out_dirs is None else Path(out_dirs[k]) / "checkpoint.pt")
           for k, (agent, own, seed) in enumerate(zip(agents, seed_samplers(sampler, len(agents)), seeds))]
    start, train_seconds = 0, 0.0
    if resume:
        start, train_seconds = _resume_seeds(run)
        updater.load_agents()  # (a stacked updater holds its own copies of the agents' tensors)
    clock = TrainClock(train_seconds, start)
    normalized = ref_min_score is not None and ref_max_score is not None
    steps = loop.steps

    def active() -> list[_Seed]:
        return [s for s in run if s.diverged is None]

    def evaluate_seed(s: _Seed, n_episodes: int, step: int) -> EvalResult:
        return evaluate(s.agent.policy(), eval_env, episodes=n_episodes, num_envs=loop.eval_num_envs,
                        seed=eval_seed(s.seed, step), ref_min_score=ref_min_score, ref_max_score=ref_max_score)

    for s, d in zip(run, out_dirs or []):
        s.files = ProgressFiles(d, s.log, normalized=normalized, tensorboard=loop.tensorboard)
    bar = None
    if progress:
        bar = progress_bar(total=steps, initial=start, desc="train" if len(run) == 1 else f"train {len(run)} seeds "
                           "stacked", dynamic_ncols=True, mininterval=1.0)
    window: list[dict[str, torch.Tensor]] = []
    window_start = start
    try:
        with StopOnSignal() as stop:
            clock.start()
            for step in range(start + 1, steps + 1):
                window.append(updater.train_step(sampler.sample()))  # metrics stay on the device: no sync here
                at_log = step % loop.log_every == 0 or step == steps
                at_ckpt = loop.checkpoint_every > 0 and step % loop.checkpoint_every == 0
                at_eval = loop.eval_every > 0 and eval_env is not None and step % loop.eval_every == 0
                if not (at_log or at_ckpt or at_eval or stop.signal):
                    continue
                # The window's end: check and log (one host sync), evaluate, write the files, checkpoint.
                if window_metrics is not None:
                    updater.sync_agents()
                names, logged = _log_window(active(), window, window_start, step, loop.max_abs_q, window_metrics)
                window, window_start = [], step
                clock.stop(step)
                if not active():
                    break
                if at_eval or at_ckpt or stop.signal:
                    updater.sync_agents()
                for s in active() if at_eval else []:
                    record_eval(s.log, step, evaluate_seed(s, loop.eval_episodes, step))
                for s in logged:
                    if s.files is not None:
                        s.files.write_last(s.log)
                if on_log is not None and run[0] in logged:
                    on_log(step, {n: v[-1] for n, v in run[0].log.metrics.items()})
                for s in active() if (at_ckpt or stop.signal) else []:
                    _write_checkpoint(s, step, clock.seconds, extra_checkpoint)
                if bar is not None:
                    bar.set_postfix(_bar_postfix(names, [s.log for s in active()], len(run),
                                                 evaluating=eval_env is not None), refresh=False)
                    bar.update(step - bar.n)
                if not active():
                    break
                if stop.signal:
                    raise TrainingInterrupted(f"{stop.signal} at step {step}: " + _saved_where([s.checkpoint
                                                                                                 for s in run]))
                clock.start()
        updater.sync_agents()
        for s in active():
            if loop.final_episodes > 0 and eval_env is not None:
                s.final = evaluate_seed(s, loop.final_episodes, steps + 1)
                if s.files is not None:
                    s.files.write_final(s.final, steps)
            _write_checkpoint(s, steps, clock.seconds, extra_checkpoint)
    finally:
        if bar is not None:
            bar.close()
        for s in run:
            if s.files is not None:
                s.files.close()
    rates = clock.rates(steps)
    results = []
    for s in run:
        if s.diverged is not None:
            results.append({"diverged": s.diverged, "log": s.log.as_dict(), "last_eval": s.log.last_eval(),
                            "final": None, "final_eval": None, "steps_done": None,
                            **rates, "train_steps_per_s": None, "train_steps_per_s_overall": None})
            continue
        results.append({"log": s.log.as_dict(), "steps_done": steps, **rates, "last_eval": s.log.last_eval(),
                        "final": s.final.summary() if s.final else None, "final_eval": s.final, "diverged": None})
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
