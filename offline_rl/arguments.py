"""The command line's numbers, checked while parsing, and the run-loop options `train` and `sweep` share.

Every number a command takes is parsed by `int_at_least` or `float_in`: a bad one is a one-line usage error
(exit status 2) before anything is loaded or written. `add_loop_options` makes the options of the training
loop for `offline-rl train` and `offline-rl sweep` from `offline_rl.loop_config.LoopConfig`'s fields (the one
place their defaults, help and bounds are written down), so the two commands cannot drift apart.
This module imports no torch: `--help` stays fast.

Two defaults that used to differ: `eval_episodes` is LoopConfig's 20 on both commands (the loop called from
code, `training.train`, keeps 10, `training.CODE_DEFAULTS`, which the lessons' runs rely on), and
`checkpoint_every` is LoopConfig's 5000 on both (it was 0 on `sweep`): a sweep's run is an ordinary `train` run,
so its folder should resume with `offline-rl train --resume` as any other, and writing a checkpoint every 5000
steps is small next to training those steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
from typing import Callable

from offline_rl.loop_config import loop_fields, option_kind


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


# The training loop's options on the command line: LoopConfig's fields that `train` and `sweep` take.
LOOP_OPTIONS: tuple[str, ...] = tuple(f.name for f in loop_fields(command_line=True))


def option_type(f: dataclasses.Field) -> Callable[[str], object]:
    """The argparse type of a LoopConfig field: its kind and bounds (`loop_config._option`), checked while parsing."""
    if option_kind(f) == "int":
        return int_at_least(f.metadata["at_least"])
    return float_in(f.metadata["above"], low_open=True)


def add_loop_options(parser: argparse.ArgumentParser, steps_default: int | None = None) -> None:
    """Add LOOP_OPTIONS to `parser` (`--steps`, `--eval-every`, ..., `--tensorboard`), each with LoopConfig's
    help, bounds and default, and `--batch` (RunConfig's).

    `steps_default`: what `--steps` holds when not given (train keeps None to tell "not given" from a number:
    `--resume` keeps the run's own steps), shown in the help as LoopConfig's default either way."""
    for f in loop_fields(command_line=True):
        flag, text = f"--{f.name.replace('_', '-')}", f.metadata["help"]
        if option_kind(f) == "bool":
            parser.add_argument(flag, action="store_true", help=text)
        elif f.name == "steps":
            parser.add_argument(flag, type=option_type(f), default=steps_default,
                                help=f"{text} (default {f.default:,})")
            parser.add_argument("--batch", type=int_at_least(1), default=None,  # RunConfig.batch (an agent's field)
                                help="batch size (default: the algorithm's)")
        else:
            parser.add_argument(flag, type=option_type(f), default=f.default, help=text)


__all__ = ["DefaultsHelpFormatter", "LOOP_OPTIONS", "add_loop_options", "float_in", "int_at_least", "option_type"]
