"""The provided experiments of the exercises, one module each (`exN.py`), written once.

An exercise file (exercises/exN_*.py) holds only the functions the learner writes; its solution
(solutions/exN_*.py) the same functions answered. Both end in the same two lines, which hand those functions
to the experiment here: `experiment.main(q_loss=q_loss, ...)`. The experiment owns everything else: the data,
seeds and budgets of the design, the training, the figure and the record. The checks
(`offline_rl.course.checks.exN`) call the same experiment with the learner's functions.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Callable, Sequence

from offline_rl.utils import StrictParser


def exercise_args(number: int, description: str, default_out: str | Path,
                  argv: Sequence[str] | None = None) -> argparse.Namespace:
    """The options `offline-rl exercise N` passes (`--seed S --device D [--quick] [--out O] [--overwrite]`),
    parsed strictly: a mistyped option is one line and exit 2, not ignored. These experiments run on the CPU."""
    p = StrictParser(prog=f"exercise {number}", description=description)
    p.add_argument("--quick", action="store_true", help="3 seeds, a tiny budget: to see that it runs")
    p.add_argument("--seed", type=int, default=0, help="the first seed (the others follow it)")
    p.add_argument("--out", default=str(default_out), help=f"output folder (default {default_out})")
    p.add_argument("--device", default="cpu", choices=["cpu"], help="only cpu (the networks are tiny)")
    p.add_argument("--overwrite", action="store_true", help="(the figure and the numbers are replaced anyway)")
    return p.parse_args(argv)


def file_function(fn: Callable) -> dict[str, str]:
    """Where a learner's function lives, as `cartpole.call_file_function` takes it in a worker process:
    {"path": its file, "function": its name}. A function of a file run as a script (`__main__`) cannot be
    pickled by reference, so workers load the file again (its `if __name__ == "__main__":` part does not run)."""
    return {"path": str(Path(fn.__code__.co_filename).resolve()), "function": fn.__name__}
