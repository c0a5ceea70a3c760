"""Lessons as notebooks: `offline-rl notebook N` writes a valid .ipynb with the QUICK switch, and every lesson
runs as a notebook (a real kernel, nbclient) in quick mode, showing their figures inline and saving them.

The executions are the session fixture `quick_book` (tests/conftest.py), shared with tests/test_book.py.
"""

import base64
import importlib.util
import json
import re
from pathlib import Path

import pytest
from conftest import NOTEBOOK_LESSONS

from offline_rl import course
from offline_rl.cli import main

nbformat = pytest.importorskip("nbformat")
pytest.importorskip("jupytext")


def executed(book, number: int):
    """The executed notebook of lesson `number` in the quick book, and its results folder."""
    run_dir = Path(book.out) / "runs" / f"lesson_{course.lesson_slug(number)}"
    return nbformat.read(str(run_dir / "lesson.ipynb"), as_version=4), run_dir


@pytest.mark.slow
@pytest.mark.parametrize("number", NOTEBOOK_LESSONS)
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
    echoed = [c.source.splitlines()[-1] for c in nb.cells for o in c.get("outputs", [])
              if o.get("output_type") == "execute_result"]
    assert not echoed, echoed  # no stray value under a cell (`PosixPath(...)`, `True`): a lesson prints what it means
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
    text = course.lesson_path(course.find_lesson(1)).read_text()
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


def test_a_harness_cell_keeps_its_tag_and_hides_its_input_in_the_notebook(monkeypatch):
    from offline_rl.course import notebook

    text = ('# %% [markdown]\n# prose\n\n# %%\nQUICK = False\nx = 1\n\n# %% tags=["harness"]\n'
            'report.claim("x_is_one", x == 1, f"x = {x}")\n')
    monkeypatch.setattr(notebook, "lesson_text", lambda number, quick=None: text)
    nb = notebook.lesson_notebook(1, quick=True)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.metadata.get("jupyter", {}).get("source_hidden", False) for c in code] == [False, True]
    assert code[1].metadata["tags"] == ["harness"] and "report.claim" in code[1].source  # hidden, not removed
    monkeypatch.undo()
    for lesson in course.LESSONS:  # and in the course's own lessons, whichever cells they tag
        for cell in notebook.lesson_notebook(lesson.number).cells:
            harness = "harness" in cell.metadata.get("tags", ())
            assert cell.metadata.get("jupyter", {}).get("source_hidden", False) == harness, (lesson.file, cell.source)


def test_what_a_lesson_cell_ends_with_is_not_echoed_by_a_kernel(tmp_path):
    """A cell's last expression is shown as its value (`PosixPath('lesson_01/summary.json')`) unless it says not to."""
    from IPython.core.formatters import DisplayFormatter

    args = course.LessonArgs(number=1, quick=True, seed=0, device="cpu", out=tmp_path)
    report = course.LessonReport(args)
    assert report.claim("a_claim", True, "1 > 0") is None and report.claims == {"a_claim": True}  # no `True` echoed
    saved = report.save()
    assert saved == tmp_path / "summary.json" and json.loads(saved.read_text())["lesson"] == 1
    formatter = DisplayFormatter()  # what a kernel runs on a cell's value
    assert formatter.format(saved) == ({}, {})  # nothing shown: no Out[ ] with the path
    assert formatter.format(tmp_path / "summary.json")[0]  # a plain Path would be shown: the check can fail


def test_report_table_is_aligned_text_in_a_terminal_and_a_real_table_in_a_notebook(monkeypatch, tmp_path, capsys):
    import sys

    import IPython.display

    from offline_rl.course.book import _markdown

    headers, rows = ["dataset", "BC", "IQL"], [["CartPole weak", "76.3 ± 31.3", "442.3 ± 34.4"], ["pen", "14.6", "—"]]
    report = course.LessonReport(course.LessonArgs(number=6, quick=True, seed=0, device="cpu", out=tmp_path))
    monkeypatch.delitem(sys.modules, "ipykernel", raising=False)  # a terminal
    report.table(headers, rows, title="Final returns")
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "Final returns" and "|" not in "".join(lines)
    starts = [lines[1].index(h) for h in headers]  # every column starts where its header does
    assert all(row_line[s - 1:s] in ("", " ") and row_line[s] != " " for row_line in lines[3:] for s in starts[1:])

    shown = []
    monkeypatch.setitem(sys.modules, "ipykernel", sys)  # what in_notebook() looks for
    monkeypatch.setattr(IPython.display, "display", lambda data, raw=False: shown.append(data) if raw else None)
    report.table(headers, rows, title="Final returns")
    assert capsys.readouterr().out == "" and len(shown) == 1
    page = _markdown()(shown[0]["text/markdown"])  # what the book renders
    assert "<table>" in page and "|---|" not in page and "<td>442.3 ± 34.4</td>" in page
    assert "<th>dataset</th>" in shown[0]["text/html"] and "Final returns" in shown[0]["text/plain"]


def test_a_progress_bar_in_a_saved_notebook_shows_its_last_state_not_a_widgets_first_frame(tmp_path):
    """A widget bar (tqdm.auto) leaves "runs: 0%| 0/8" as the text of a saved notebook; the package's text bar
    leaves its carriage-return frames, whose last one (what Jupyter and the book show) is the finished bar."""
    missing = [m for m in ("nbclient", "nbformat", "ipykernel") if importlib.util.find_spec(m) is None]
    if missing:
        pytest.skip(f"the notebook extra is not installed ({', '.join(missing)})")
    import nbformat

    from offline_rl.course.book import last_frames
    from offline_rl.course.notebook import execute

    nb = nbformat.v4.new_notebook(cells=[nbformat.v4.new_code_cell(
        "from offline_rl.utils import progress_bar\n"
        "bar = progress_bar(total=8, desc='runs', mininterval=0)\n"
        "for _ in range(8):\n    bar.update()\n"
        "bar.close()")])
    execute(nb, cwd=tmp_path, timeout=120, progress_bars=True)
    outputs = nb.cells[0].outputs
    assert not any("application/vnd.jupyter.widget-view+json" in o.get("data", {}) for o in outputs)
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "0/8" in text  # the first frame was drawn ...
    shown = last_frames(text).strip()
    assert "8/8" in shown and "0/8" not in shown  # ... and only the finished bar is what a reader sees
