"""What a run logs: the curves (`TrainLog`) and the files written while it goes (`ProgressFiles`: metrics.csv
and, optionally, TensorBoard events).

Torch-free (TensorBoard's writer is imported only when asked for), so the run API can check `--tensorboard`
before torch has loaded. The training loop (`offline_rl.training`) appends to a `TrainLog` once per log window
and hands it to `ProgressFiles`; checkpoints store the log as a dict (`TrainLog.as_dict`) and a resume reads it
back (`TrainLog(**payload["log"])`).
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from offline_rl.evaluation import EvalResult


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


def record_window(log: TrainLog, step: int, means: dict[str, float]) -> None:
    """Append one log window: its last step and the window's mean of each metric."""
    log.steps.append(step)
    for k, v in means.items():
        log.metrics.setdefault(k, []).append(v)


def record_eval(log: TrainLog, step: int, res: EvalResult) -> None:
    """Append one periodic evaluation at `step` (its episodes, mean and std, and the normalized mean if any)."""
    log.eval_steps.append(step)
    log.eval_episodes.append(len(res.returns))
    log.eval_return_mean.append(res.mean)
    log.eval_return_std.append(res.std)
    if res.normalized is not None:
        log.eval_normalized_mean.append(float(res.normalized.mean()))


__all__ = ["ProgressFiles", "TENSORBOARD_MISSING", "TrainLog", "eval_label", "record_eval", "record_window",
           "tensorboard_available"]
