"""Every lesson's options, declared once and free of torch: the ones all lessons take (`add_common_options`)
and those a lesson has of its own (`OWN_OPTIONS`: lesson 5's --dataset, lesson 6's --pen-from, ...).

A lesson reads them through `course.lesson_args(options=...)`; `offline-rl lesson N --help` prints them from
here without running (or importing) the lesson. Numbers are checked while parsing (`offline_rl.arguments`):
a bad one is one line and exit status 2, before the lesson's folder is made.
"""

from __future__ import annotations

import argparse
from typing import Callable

from offline_rl.arguments import DefaultsHelpFormatter, int_at_least


def add_common_options(parser: argparse.ArgumentParser, folder: str = "lesson_NN") -> None:
    """The options every lesson (and every exercise) takes: --quick, --seed, --device, --out, --overwrite.
    `folder`: the lesson's folder name (`lesson_05`), for the help."""
    parser.add_argument("--quick", action="store_true",
                        help=f"a small budget, seconds to a minute (its folder: results/{folder}_quick/)")
    parser.add_argument("--seed", type=int_at_least(0), default=0, help="the random seed")
    parser.add_argument("--device", default="cpu", choices=["cpu", "cuda"], help="where to train")
    parser.add_argument("--out", default=None,
                        help=f"output folder (default results/{folder}/, with --quick results/{folder}_quick/)")
    parser.add_argument("--overwrite", action="store_true",
                        help="replace an --out folder that holds something other than this lesson's own results, "
                             "or a full run's results with a --quick run's")


def add_workers_option(parser: argparse.ArgumentParser, what: str) -> None:
    """--workers, the lessons' one declaration of it: `what` the processes do; default one per core."""
    parser.add_argument("--workers", type=int_at_least(1), default=None, help=f"{what} (default: one per core)")


def pen_options(dataset: str | None = None, minari_path: str | None = None) -> argparse.ArgumentParser:
    """Lesson 5's own options (`dataset`, `minari_path`: their defaults, the lesson's first cell)."""
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--dataset", default=dataset, help="Minari dataset id (default: see the lesson's introduction)")
    extra.add_argument("--minari-path", default=minari_path,
                       help="a folder of local Minari datasets (default MINARI_DATASETS_PATH)")
    extra.add_argument("--preset", default="tutorial", choices=["tutorial", "corl"], help="IQL preset")
    extra.add_argument("--steps", type=int_at_least(1), default=None,
                       help="training iterations (default 50,000; quick 300)")
    extra.add_argument("--seeds", type=int_at_least(0), nargs="+", default=None,
                       help="seeds trained here (default: --seed)")
    extra.add_argument("--datasets-from", dest="datasets_record", default="auto", metavar="FILE",
                       help="the pen record: the three-dataset table, and the seeds, budgets and runs on this data "
                            "not trained here (auto: bench/results/pen_datasets.json, not read when quick; 'none': "
                            "read nothing)")
    extra.add_argument("--sweep-from", dest="sweep_record", default="auto", metavar="FILE",
                       help="the beta x tau sweep record (auto: bench/results/pen_sweep.json, not read when quick; "
                            "'none': read nothing)")
    extra.add_argument("--with-dt", action="store_true", help="also train the Decision Transformer here (slow)")
    extra.add_argument("--fresh", action="store_true", help="retrain runs already finished in OUT/runs")
    add_workers_option(extra, "runs trained at once")
    return extra


def which_method_options(pen_from: str = "auto") -> argparse.ArgumentParser:
    """Lesson 6's own options (`pen_from`: its default, the lesson's first cell)."""
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--pen-from", default=pen_from,
                       help="the pen datasets record to read BC, %%BC, IQL and DT from: 'auto' (bench/results/"
                            "pen_datasets.json when it exists and the run is not --quick), a file, or 'none'")
    add_workers_option(extra, "processes for the runs")
    return extra


def choosing_options(runs_from: str = "auto", pen_from: str = "auto", ex2_from: str = "auto"
                     ) -> argparse.ArgumentParser:
    """Lesson 7's own options (`runs_from`, `pen_from`, `ex2_from`: their defaults, the lesson's first cell)."""
    extra = argparse.ArgumentParser(add_help=False)
    extra.add_argument("--runs-from", default=runs_from, metavar="DIR",
                       help="the folder of lesson 6's runs whose policies are the candidates: 'auto' (results/"
                            "lesson_06/runs, with --quick results/lesson_06_quick/runs, when it exists, else "
                            "OUT/runs), or a folder; runs missing there are trained into it")
    extra.add_argument("--pen-from", default=pen_from,
                       help="the pen selection record: 'auto' (bench/results/select_pen.json when it exists and the "
                            "run is not --quick), a file, or 'none'")
    extra.add_argument("--ex2-from", default=ex2_from,
                       help="exercise 2's selection record: 'auto' (bench/results/select_ex2.json when it exists and "
                            "the run is not --quick), a file, or 'none'")
    add_workers_option(extra, "processes for the runs and the logs")
    return extra


# The lessons with options of their own, by lesson number (as text): the function that declares them.
OWN_OPTIONS: dict[str, Callable[[], argparse.ArgumentParser]] = {"5": pen_options, "6": which_method_options,
                                                                  "7": choosing_options}


def own_options_help(number: int | str, prog: str) -> str:
    """The help text of lesson `number`'s own options (with their defaults), or "" when it has none."""
    declare = OWN_OPTIONS.get(str(number))
    if declare is None:
        return ""
    own = declare()
    own._optionals.title = f"lesson {number}'s own options"
    shown = argparse.ArgumentParser(prog=prog, usage=argparse.SUPPRESS, add_help=False, parents=[own],
                                    formatter_class=DefaultsHelpFormatter)
    return shown.format_help()


__all__ = ["OWN_OPTIONS", "add_common_options", "add_workers_option", "choosing_options", "own_options_help",
           "pen_options", "which_method_options"]
