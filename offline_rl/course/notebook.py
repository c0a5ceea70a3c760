"""Lessons as Jupyter notebooks: written from the `# %%` lesson files (jupytext), run in a kernel (nbclient).

    offline-rl notebook 1 [--quick] [--out lesson1.ipynb]      # write it; open it in Jupyter, VS Code, Colab

A lesson file is already a notebook in the "percent" format: `# %% [markdown]` cells are prose and `# %%`
cells are code; Jupyter with jupytext, and VS Code, open the `.py` directly. The `.ipynb` written here is a
plain notebook for any front end. Its `QUICK = ...` line is the switch between the small budget and the full
lesson; in a kernel, figures appear below the cells that make them and are saved to files as in a script.
Code cells tagged `# %% tags=["harness"]` (claims, records) keep their tag and have their input hidden
(`jupyter.source_hidden`): the notebook shows what they print, not their bookkeeping.

Needs the notebook extra: `pip install -e ".[notebook]"` (jupytext, ipykernel, nbclient, a Jupyter front end).
"""

from __future__ import annotations

import importlib
import os
import re
import time
from pathlib import Path
from typing import Any

from offline_rl import course
from offline_rl.course.cells import HARNESS_TAG

QUICK_LINE = re.compile(r"^QUICK\s*=\s*(True|False)\b", re.MULTILINE)
KERNELSPEC = {"name": "python3", "display_name": "Python 3 (ipykernel)", "language": "python"}


def _require(module: str, what: str):
    try:
        return importlib.import_module(module)
    except ImportError:
        raise ImportError(f"{what} needs {module.split('.')[0]}: pip install -e \".[notebook]\" "
                          "(in the folder of the course)") from None


def lesson_text(number: int, quick: bool | None = None) -> str:
    """The lesson file's text; with `quick` given, its `QUICK = ...` line set to it."""
    lesson = course.find_lesson(number)
    if lesson is None:
        raise ValueError(f"there is no lesson {number}; lessons: {', '.join(str(x.number) for x in course.LESSONS)}")
    path = course.lesson_path(lesson)
    if not path.exists():
        raise FileNotFoundError(f"lesson {number}'s file {path} is not in this install: install the course with "
                                "`pip install -e .` from its repository")
    text = path.read_text()
    if quick is not None:
        if not QUICK_LINE.search(text):
            raise ValueError(f"{path.name} has no `QUICK = True|False` line to set")
        text = QUICK_LINE.sub(f"QUICK = {bool(quick)}", text, count=1)
    return text


def lesson_notebook(number: int, quick: bool | None = None):
    """Lesson `number` as an nbformat v4 notebook (a header cell, then the file's cells in order)."""
    jupytext = _require("jupytext", "writing a notebook")
    nbformat = _require("nbformat", "writing a notebook")
    lesson = course.find_lesson(number)
    nb = jupytext.reads(lesson_text(number, quick), fmt="py:percent")
    nb.metadata.pop("jupytext", None)  # a plain notebook, not paired with the .py
    nb.metadata["kernelspec"] = dict(KERNELSPEC)
    nb.metadata["language_info"] = {"name": "python"}
    header = (f"*Lesson {number} of the offline-rl course, written by `offline-rl notebook {number}` from "
              f"`lessons/{lesson.file}`. It needs the package in this kernel (`pip install -e \".[notebook]\"` in "
              f"the course's folder). Set `QUICK = True` in the first code cell for a small budget (seconds to a "
              f"minute), `False` for the full lesson. Figures show below the cells that draw them and are saved "
              f"under `{course.lesson_out_dir(number, False).as_posix()}/` (with `QUICK = True`: "
              f"`{course.lesson_out_dir(number, True).as_posix()}/`), with `summary.json`.*")
    nb.cells.insert(0, nbformat.v4.new_markdown_cell(header))
    for i, cell in enumerate(nb.cells):  # stable ids: the same lesson gives the same notebook
        cell["id"] = f"lesson{number}-cell{i}"
        if cell.cell_type == "code" and HARNESS_TAG in cell.metadata.get("tags", ()):
            # the measuring and recording code: Jupyter (and VS Code) show its output with the input collapsed
            cell.metadata["jupyter"] = {"source_hidden": True}
    return nb


def default_notebook_name(number: int) -> str:
    lesson = course.find_lesson(number)
    return Path(lesson.file).with_suffix(".ipynb").name


def write_notebook(number: int, out: str | Path | None = None, quick: bool | None = None,
                   overwrite: bool = False) -> Path:
    """Write lesson `number` as an `.ipynb` (default `NN_name.ipynb` in the current folder); refuses to
    replace an existing file unless `overwrite`."""
    nbformat = _require("nbformat", "writing a notebook")
    path = Path(out) if out else Path(default_notebook_name(number))
    if path.suffix != ".ipynb":
        raise ValueError(f"{path}: a notebook file ends in .ipynb")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path} already exists; pass --overwrite to replace it, or choose another --out")
    nb = lesson_notebook(number, quick)
    nbformat.validate(nb)
    path.parent.mkdir(parents=True, exist_ok=True)
    nbformat.write(nb, str(path))
    return path


def kernel_env(lesson_args: str = "", progress_bars: bool = False) -> dict[str, str]:
    """The environment of a kernel that runs a lesson unattended: its options (there is no command line),
    and no progress bars (they would fill the saved outputs)."""
    env = dict(os.environ)
    env[course.LESSON_ARGS_ENV] = lesson_args
    env.pop("MPLBACKEND", None)  # the kernel's own inline backend; plotting.save displays the saved PNG anyway
    if not progress_bars:
        env["TQDM_DISABLE"] = "1"
    return env


def execute(nb, cwd: str | Path, lesson_args: str = "", timeout: int = 3600, allow_errors: bool = False,
            progress_bars: bool = False):
    """Run every cell of `nb` in a fresh python3 kernel started in `cwd`; returns the executed notebook.

    A cell that raises stops the run with nbclient's CellExecutionError, unless `allow_errors` (then the
    error is an output of its cell and the run goes on, as in Jupyter).
    """
    nbclient = _require("nbclient", "running a notebook")
    _require("ipykernel", "running a notebook")
    client = nbclient.NotebookClient(nb, timeout=timeout, kernel_name=KERNELSPEC["name"], allow_errors=allow_errors,
                                     resources={"metadata": {"path": str(cwd)}},
                                     extra_arguments=["--IPKernelApp.log_level=ERROR"])  # not its TCP warning
    client.execute(env=kernel_env(lesson_args, progress_bars=progress_bars), cwd=str(cwd))
    return nb


def run_lesson_notebook(number: int, out: str, quick: bool = True, seed: int = 0, timeout: int = 3600,
                        notebook_name: str = "lesson.ipynb") -> dict[str, Any]:
    """Run lesson `number` as a notebook with its results in `out` (figures, summary.json) and the executed
    notebook saved as `out/lesson.ipynb`. A failing cell does not raise: it is recorded.

    Returns {"number", "out", "notebook", "seconds", "error" (None, or the first error's name and message)}.
    Module-level so that `offline_rl.parallel.run_parallel` can run lessons side by side.
    """
    nbformat = _require("nbformat", "running a notebook")
    out_dir = Path(out).resolve()
    course.claim_lesson_folder(out_dir, number)  # refuses a folder that is not this lesson's
    if quick:  # the book's own earlier full run of the lesson in `out` gives way to this quick one (said in the log)
        course.claim_lesson_folder(out_dir, number, overwrite=True, quick=True)
    nb = lesson_notebook(number, quick=quick)
    t0 = time.perf_counter()  # the kernel runs beside the folder, so what the lesson prints names it relatively
    execute(nb, cwd=out_dir.parent, lesson_args=f"--out {out_dir.name} --seed {seed}", timeout=timeout,
            allow_errors=True)
    seconds = time.perf_counter() - t0
    error = None
    for cell in nb.cells:
        for o in cell.get("outputs", []):
            if o.get("output_type") == "error" and error is None:
                error = f"{o.get('ename')}: {o.get('evalue')}"
    path = out_dir / notebook_name
    nbformat.write(nb, str(path))
    return {"number": number, "out": str(out_dir), "notebook": str(path), "seconds": seconds, "error": error}


def inline_images(nb) -> int:
    """How many images the executed notebook shows inline (PNG outputs of its cells)."""
    return sum(1 for cell in nb.cells for o in cell.get("outputs", []) if "image/png" in o.get("data", {}))
