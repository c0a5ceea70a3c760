"""Lessons as notebooks: `offline-rl notebook N` writes a valid .ipynb with the QUICK switch, and lessons 0-4
run as notebooks (a real kernel, nbclient) in quick mode, showing their figures inline and saving them.

The executions are the session fixture `quick_book` (tests/conftest.py), shared with tests/test_book.py.
"""

import base64
import json
import re
from pathlib import Path

import pytest

from offline_rl import course
from offline_rl.cli import main

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("jupytext")


def executed(book, number: int):
    """The executed notebook of lesson `number` in the quick book, and its results folder."""
    run_dir = Path(book.out) / "runs" / f"lesson_{number:02d}"
    return nbformat.read(str(run_dir / "lesson.ipynb"), as_version=4), run_dir


@pytest.mark.slow
@pytest.mark.parametrize("number", [0, 1, 2, 3, 4])
def test_lesson_runs_as_a_notebook_with_its_figures_inline_and_saved(quick_book, number):
    nb, run_dir = executed(quick_book, number)
    errors = [f"{o.get('ename')}: {o.get('evalue')}" for c in nb.cells for o in c.get("outputs", [])
              if o.get("output_type") == "error"]
    assert not errors, errors
    summary = json.loads((run_dir / "summary.json").read_text())
    # QUICK = True in the notebook's first cell reached the lesson (no command line in a kernel) ...
    assert summary["quick"] is True and summary["lesson"] == number
    # ... and so did OFFLINE_RL_LESSON_ARGS: the results are in the folder the runner named.
    assert summary["figures"] and all((run_dir / Path(f).name).exists() for f in summary["figures"])
    inline = [base64.b64decode(o["data"]["image/png"]) for c in nb.cells for o in c.get("outputs", [])
              if "image/png" in o.get("data", {})]
    assert len(inline) >= 1
    saved = [(run_dir / Path(f).name).read_bytes() for f in summary["figures"] if f.endswith(".png")]
    # every figure the lesson saved is shown inline, exactly the file that was written, once
    assert saved and all(inline.count(png) == 1 for png in saved)


def test_notebook_command_writes_an_ipynb_with_the_quick_switch(tmp_path, capsys):
    out = tmp_path / "l1.ipynb"
    assert main(["notebook", "1", "--quick", "--out", str(out)]) == 0
    assert str(out) in capsys.readouterr().out
    nb = nbformat.read(str(out), as_version=4)
    nbformat.validate(nb)
    assert nb.metadata["kernelspec"]["name"] == "python3"
    code = "\n".join(c.source for c in nb.cells if c.cell_type == "code")
    assert re.search(r"^QUICK = True\b", code, re.M) and "lesson_args(1, quick=QUICK)" in code
    assert nb.cells[0].cell_type == "markdown" and "QUICK = True" in nb.cells[0].source
    # the lesson's cells, in order: as many code cells as the file has `# %%` code markers
    text = course.lesson_path(course.LESSONS[1]).read_text()
    markers = re.findall(r"^# %%(.*)$", text, re.M)
    assert sum(1 for c in nb.cells if c.cell_type == "code") == sum(1 for m in markers if "[markdown]" not in m)

    with pytest.raises(SystemExit) as e:  # no silent replacement
        main(["notebook", "1", "--out", str(out)])
    assert e.value.code == 2 and "--overwrite" in capsys.readouterr().err
    assert main(["notebook", "1", "--out", str(out), "--overwrite"]) == 0
    code = "\n".join(c.source for c in nbformat.read(str(out), as_version=4).cells if c.cell_type == "code")
    assert re.search(r"^QUICK = False\b", code, re.M)  # without --quick: the file's own line


def test_notebook_default_name_and_unknown_lesson(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    assert main(["notebook", "2"]) == 0
    assert (tmp_path / "02_cql.ipynb").exists()
    with pytest.raises(SystemExit) as e:
        main(["notebook", "9"])
    assert e.value.code == 2 and "there is no lesson 9" in capsys.readouterr().err


def test_lesson_args_in_a_kernel_ignore_the_kernels_command_line(monkeypatch, tmp_path):
    """In a kernel sys.argv is the kernel's (-f connection.json); options come from OFFLINE_RL_LESSON_ARGS."""
    import sys

    monkeypatch.chdir(tmp_path)
    monkeypatch.setitem(sys.modules, "ipykernel", sys)  # what in_notebook() looks for
    monkeypatch.setattr(sys, "argv", ["ipykernel_launcher.py", "-f", "/x/kernel.json", "--seed", "7"])
    monkeypatch.setenv(course.LESSON_ARGS_ENV, "--out nb_out --seed 3")
    args = course.lesson_args(1, quick=True)
    assert args.quick and args.seed == 3 and args.out == Path("nb_out") and (tmp_path / "nb_out").is_dir()
    monkeypatch.delenv(course.LESSON_ARGS_ENV)
    args = course.lesson_args(1, quick=False)
    assert not args.quick and args.seed == 0 and args.out == Path("results/lesson_01")


def test_show_source_is_not_echoed_twice_in_a_notebook(capsys):
    text = course.show_source(course.lesson_args)
    assert "def lesson_args" in capsys.readouterr().out and "def lesson_args" in text
    assert hasattr(text, "_ipython_display_") and text._ipython_display_() is None
