"""The command line's numbers, checked while parsing, and the run-loop options `train` and `sweep` share.

Every number a command takes is parsed by `int_at_least` or `float_in`: a bad one is a one-line usage error
(exit status 2) before anything is loaded or written. `add_loop_options` declares the options of the
training loop once, for `offline-rl train` and `offline-rl sweep`, with the defaults of
`offline_rl.runs.RunConfig` (the one place they are written down), so the two commands cannot drift apart.
This module imports no torch: `--help` stays fast.

Two defaults that used to differ: `eval_episodes` is RunConfig's 20 on both commands (the loop function
`training.train` keeps its own keyword default of 10, which the lessons' runs rely on), and `checkpoint_every`
is RunConfig's 5000 on both (it was 0 on `sweep`): a sweep's run is an ordinary `train` run, so its folder
should resume with `offline-rl train --resume` as any other, and writing a checkpoint every 5000 steps is
small next to training those steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Callable

from offline_rl.runs import RunConfig


def int_at_least(low: int) -> Callable[[str], int]:
    """An argparse type: a whole number >= `low` (checked while parsing, before anything is written)."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a whole number >= {low}, got '{text}'") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be >= {low}, got {value}")
        return value

    parse.__name__ = f"int >= {low}"
    return parse


def float_in(low: float, high: float | None = None, low_open: bool = False) -> Callable[[str], float]:
    """An argparse type: a finite number in [low, high] (or (low, high] with `low_open`; no `high`: unbounded)."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        bad_low = value <= low if low_open else value < low
        if not math.isfinite(value) or bad_low or (high is not None and value > high):
            bounds = f"{'(' if low_open else '['}{low:g}, {'inf)' if high is None else f'{high:g}]'}"
            raise argparse.ArgumentTypeError(f"expected a number in {bounds}, got '{text}'")
        return value

    parse.__name__ = "number"
    return parse


class DefaultsHelpFormatter(argparse.HelpFormatter):
    """Help that ends each option's line with its default, where it has one worth saying (not None, False or
    empty), the option takes a value and the help text does not already name a default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        default = action.default
        worth_saying = not (default is None or default is False or default == [] or default == argparse.SUPPRESS)
        if action.option_strings and worth_saying and "default" not in text and action.nargs != 0:
            text += f"{' ' if text else ''}(default: %(default)s)"
        return text


# The training loop's options: (RunConfig field, argparse type, help). The defaults are RunConfig's.
LOOP_OPTIONS: tuple[tuple[str, Callable[[str], object], str], ...] = (
    ("steps", int_at_least(1), "training steps"),
    ("batch", int_at_least(1), "batch size (default: the algorithm's)"),
    ("eval_every", int_at_least(0), "evaluate every this many steps (0: no evaluation during training)"),
    ("eval_episodes", int_at_least(1), "episodes of each evaluation during training"),
    ("final_episodes", int_at_least(0), "episodes of the final evaluation (0: none)"),
    ("log_every", int_at_least(1), "log the losses (a row of metrics.csv) every this many steps"),
    ("checkpoint_every", int_at_least(0), "save checkpoint.pt every this many steps (0: only at the end)"),
    ("max_abs_q", float_in(0, low_open=True), "stop when |Q| on a batch passes this (default: never)"),
)


def loop_defaults() -> dict[str, object]:
    """RunConfig's default of every option in LOOP_OPTIONS."""
    fields = {f.name: f.default for f in dataclasses.fields(RunConfig)}
    return {name: fields[name] for name, _, _ in LOOP_OPTIONS}


def add_loop_options(parser: argparse.ArgumentParser, steps_default: int | None = None) -> None:
    """Add LOOP_OPTIONS to `parser` (`--steps`, `--eval-every`, ...), each with RunConfig's default.

    `steps_default`: what `--steps` holds when not given (train keeps None to tell "not given" from a number:
    `--resume` keeps the run's own steps), shown in the help as RunConfig's default either way."""
    defaults = loop_defaults()
    for name, parse, text in LOOP_OPTIONS:
        default = defaults[name]
        if name == "steps":
            text, default = f"{text} (default {defaults['steps']:,})", steps_default
        parser.add_argument(f"--{name.replace('_', '-')}", type=parse, default=default, help=text)


__all__ = ["DefaultsHelpFormatter", "LOOP_OPTIONS", "add_loop_options", "float_in", "int_at_least", "loop_defaults"]
