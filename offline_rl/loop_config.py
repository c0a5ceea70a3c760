"""The training loop's options, declared once: `LoopConfig`.

Each field holds its default, its help text and its bounds. Everything else is built from them:
- `LoopConfig.__post_init__` checks every value against its bounds (one clear message per bad number);
- `offline_rl.runs.RunConfig` is a LoopConfig with the rest of a run (algorithm, data, folder, ...), so a run's
  `config.steps`, `config.log_every`, ... are these fields, and `config.loop` is the LoopConfig alone;
- `offline_rl.arguments.add_loop_options` turns the fields into the options of `offline-rl train` and
  `offline-rl sweep` (`--steps`, `--log-every`, ...; help and bounds from here), checked while parsing;
- `offline_rl.training.train_agents(updater, sampler, loop)` reads them.

The defaults are those of a run of `offline-rl train`. `training.train(agent, sampler, steps, ...)`, the loop
called from code (the lessons), does only what it is asked: it changes four of them
(`training.CODE_DEFAULTS`: no evaluation and no checkpoints unless asked, 10 episodes when it evaluates).

Torch-free: `offline-rl --help` imports it.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, field
from typing import Any


def _option(default: Any, help: str, *, at_least: int | None = None, above: float | None = None,
            command_line: bool = True) -> Any:
    """A LoopConfig field: `default`, `help` (the command line's help text), the bounds (`at_least` for a whole
    number, `above` for a number, exclusive), and whether `train` and `sweep` take it as an option."""
    return field(default=default, kw_only=True, metadata={"help": help, "at_least": at_least, "above": above,
                                                          "command_line": command_line})


def option_kind(f: dataclasses.Field) -> str:
    """"int", "float" or "bool": what a LoopConfig field holds (read from its annotation)."""
    annotation = f.type if isinstance(f.type, str) else getattr(f.type, "__name__", str(f.type))
    for kind in ("bool", "int", "float"):
        if annotation.startswith(kind):
            return kind
    raise TypeError(f"LoopConfig.{f.name}: an option holds an int, a float or a bool, not {annotation}")


def option_problem(f: dataclasses.Field, value: Any) -> str | None:
    """What is wrong with `value` for field `f` (its kind and bounds), in words; None when it is fine."""
    kind, low, above = option_kind(f), f.metadata["at_least"], f.metadata["above"]
    if kind == "bool":
        return None if isinstance(value, bool) else f"must be True or False, got {value!r}"
    if value is None and f.default is None:  # an optional number (max_abs_q: None is "never")
        return None
    if kind == "int":
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            return f"must be a whole number >= {low}, got {value!r}"
        return None if low is None or value >= low else f"must be >= {low}, got {value}"
    if isinstance(value, bool) or not isinstance(value, numbers.Real) or not math.isfinite(value):
        return f"must be a finite number{'' if above is None else f' > {above:g}'}, got {value!r}"
    return None if above is None or value > above else f"must be > {above:g}, got {value:g}"


@dataclass
class LoopConfig:
    """The options of the training loop (`offline_rl.training.train_agents`); see the module docstring."""

    steps: int = _option(50_000, "training steps", at_least=1)
    log_every: int = _option(100, "log the losses (a row of metrics.csv) every this many steps", at_least=1)
    eval_every: int = _option(1000, "evaluate every this many steps (0: no evaluation during training)", at_least=0)
    eval_episodes: int = _option(20, "episodes of each evaluation during training", at_least=1)
    final_episodes: int = _option(100, "episodes of the final evaluation (0: none)", at_least=0)
    checkpoint_every: int = _option(5000, "save checkpoint.pt every this many steps (0: only at the end)",
                                    at_least=0)
    max_abs_q: float | None = _option(None, "stop when |Q| on a batch passes this (default: never)", above=0)
    tensorboard: bool = _option(False, "also write the scalars of metrics.csv as TensorBoard events in the run's "
                                       "tb/ folder (pip install -e '.[tensorboard]'; then tensorboard --logdir "
                                       "OUT/tb)")
    eval_num_envs: int = _option(8, "environments an evaluation steps together", at_least=1, command_line=False)

    def __post_init__(self) -> None:
        for f in loop_fields():
            problem = option_problem(f, getattr(self, f.name))
            if problem:
                raise ValueError(f"{f.name} {problem}")

    @property
    def loop(self) -> LoopConfig:
        """The loop's options alone (for a RunConfig, which holds more)."""
        return LoopConfig(**{f.name: getattr(self, f.name) for f in loop_fields()})


def loop_fields(command_line: bool = False) -> tuple[dataclasses.Field, ...]:
    """LoopConfig's fields (with `command_line`, only those `train` and `sweep` take as options)."""
    return tuple(f for f in dataclasses.fields(LoopConfig) if f.metadata["command_line"] or not command_line)


__all__ = ["LoopConfig", "loop_fields", "option_kind", "option_problem"]
