"""The terminal route: a lesson's prose as wrapped text before its output, a "look at" line per figure, and
Ctrl-C as one line with exit status 130 (worker processes killed too, the folder rerunning cleanly)."""

import ast
import json
import os
import signal
import subprocess
import sys
import textwrap
import time
import traceback
from pathlib import Path

import pytest

from offline_rl import course
from offline_rl.course.cells import read_cells
from offline_rl.course.terminal import code_cell_lines, markdown_to_text, run_lesson, tex_to_text

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg", "TQDM_DISABLE": "1", "PYTHONUNBUFFERED": "1"}


def test_tex_to_text_reads_the_common_macros():
    assert tex_to_text(r"\frac{1}{1-\gamma} = 100") == "1/(1-γ) = 100"
    assert tex_to_text(r"\sum_t \gamma^t r_t") == "Σₜ γᵗ rₜ"  # scripts in Unicode when every character has one
    assert tex_to_text(r"\mathbb{E}_{(s,a)\sim D}[-\log \pi_\theta(a \mid s)]") == "𝔼_((s,a) ~ D)[-log π_θ(a | s)]"
    assert tex_to_text(r"\max_{a'} Q(s', a')") == "max_a' Q(s', a')"
    assert tex_to_text(r"\frac{1}{m}\sum_j x_{t+1}") == "1/m Σⱼ xₜ₊₁"
    assert tex_to_text(r"\text{clip}(x, \epsilon)") == "clip(x, ε)"
    assert tex_to_text(r"R_{\text{expert}} - w^\top x") == "R_expert - wᵀ x"  # a word stays `_word`
    assert tex_to_text(r"\frac{1}{m}\sum_{j=1}^{m}\sum_t \log\sum_a") == "1/m Σⱼ₌₁^m Σₜ log Σₐ"
    assert "\\" not in tex_to_text(r"\bar{\mu} \leq \sqrt{\lambda} \cdot \nabla_\theta \unknownmacro")


def test_markdown_to_text_keeps_structure_and_wraps():
    md = textwrap.dedent("""\
        # Lesson 9 - A title

        A paragraph long enough to be wrapped: """ + "word " * 40 + """with $\\gamma^t$, **bold**, *it* and
        `code_with_$dollars$_and_**stars**` kept as written.

        - a bullet that is also long enough to wrap: """ + "more " * 25 + """end
        - second bullet

        ## A section
        > **A box.** Its text is
        > quoted.

        | method | return |
        |---|---|
        | **CQL** | 468.2 |

            y = r + gamma * max Q    (an indented formula)

        $$V(s) = \\max_a Q(s, a)$$
        """)
    text = markdown_to_text(md, width=60)
    lines = text.splitlines()
    assert lines[:2] == ["Lesson 9 - A title", "=" * len("Lesson 9 - A title")]
    assert "A section\n---------" in text
    assert "γᵗ, bold, it and" in " ".join(lines)
    assert "`code_with_$dollars$_and_**stars**`" in text  # code spans untouched
    prose = [line for line in lines if not line.startswith(("    ", "|"))]
    assert all(len(line) <= 60 for line in prose if "`code_with" not in line)
    bullet = [k for k, line in enumerate(lines) if line.startswith("- a bullet")][0]
    assert lines[bullet + 1].startswith("  more")  # hanging indent under the bullet's text
    assert "> A box. Its text is quoted." in text
    table = [line for line in lines if "CQL" in line or "method" in line]
    assert table[0].index("return") == table[1].index("468.2")  # columns aligned, ** removed
    assert "    y = r + gamma * max Q    (an indented formula)" in lines
    assert "    V(s) = maxₐ Q(s, a)" in lines


TINY_LESSON = '''\
# %% [markdown]
# # A tiny lesson
#
# The first paragraph, with $\\gamma$.

# %%
from __future__ import annotations

import sys

x = 41
print("argv", sys.argv[1:], __name__)

# %% [markdown]
# ## Second part
# - one point

# %% tags=["harness"]
def annotated(a: NotDefinedAnywhere) -> int:  # a postponed annotation: the first cell's __future__ import holds
    return a + 1


print("x + 1 =", annotated(x))
raise ValueError("boom on purpose")

# %% [markdown]
# Never printed: the cell above raised.
'''


def test_run_lesson_prints_prose_before_each_cells_output_and_tracebacks_point_into_the_file(tmp_path, capsys):
    path = tmp_path / "tiny.py"
    path.write_text(TINY_LESSON)
    argv_before = list(sys.argv)
    with pytest.raises(ValueError, match="boom on purpose") as raised:
        run_lesson(path, ["--quick", "--out", "X"])
    out = capsys.readouterr().out
    order = [out.index(s) for s in ("A tiny lesson\n=====", "The first paragraph, with γ.",
                                    "argv ['--quick', '--out', 'X'] __main__", "Second part\n-----", "- one point",
                                    "x + 1 = 42")]
    assert order == sorted(order)
    assert "Never printed" not in out and "def annotated" not in out  # code is never echoed
    frame = traceback.extract_tb(raised.value.__traceback__)[-1]
    assert frame.filename == str(path)
    assert TINY_LESSON.splitlines()[frame.lineno - 1] == 'raise ValueError("boom on purpose")'
    assert sys.argv == argv_before and sys.modules["__main__"].__name__ == "__main__"


@pytest.mark.parametrize("lesson", course.LESSONS, ids=lambda lesson: lesson.file)
def test_every_code_cell_of_every_lesson_is_found_at_its_line(lesson):
    text = course.lesson_path(lesson).read_text()
    cells = read_cells(text)
    code = [c for c in cells if c.kind == "code"]
    starts = code_cell_lines(text, cells)
    lines = text.splitlines()
    assert len(starts) == len(code)
    for cell, start in zip(code, starts):
        assert lines[start:start + len(cell.source.splitlines())] == cell.source.splitlines()


@pytest.mark.parametrize("lesson", course.LESSONS, ids=lambda lesson: lesson.file)
def test_every_figure_of_every_lesson_says_what_to_look_at(lesson):
    tree = ast.parse(course.lesson_path(lesson).read_text())
    calls = [n for n in ast.walk(tree) if isinstance(n, ast.Call) and isinstance(n.func, ast.Attribute)
             and n.func.attr == "figure" and getattr(n.func.value, "id", None) == "report"]
    assert calls, f"{lesson.file} saves no figure"
    for call in calls:
        assert len(call.args) == 2 and isinstance(call.args[1], (ast.Constant, ast.JoinedStr)), (
            f"{lesson.file}, line {call.lineno}: report.figure(path, look_at) without a look-at sentence")


def assert_reads_like_the_notebook(stdout: str, lesson: course.Lesson, out: Path) -> None:
    """The lesson's first markdown paragraph is in its terminal output, and a look-at line follows every figure."""
    first = markdown_to_text(read_cells(course.lesson_path(lesson).read_text())[0].source)
    paragraph = first.split("\n\n")[1]  # after the underlined title
    assert paragraph in stdout
    lines = stdout.splitlines()
    saved = [k for k, line in enumerate(lines) if line.strip().startswith("figure saved:")]
    assert len(saved) == len(json.loads((out / "summary.json").read_text())["figures"])
    for k in saved:
        assert lines[k + 1].strip().startswith("look at: ") and len(lines[k + 1].split()) >= 8, lines[k + 1]


def _wait_for(proc: subprocess.Popen, text: str, timeout: float) -> str:
    seen, end = "", time.monotonic() + timeout
    while text not in seen:
        line = proc.stdout.readline()
        assert line or proc.poll() is None, f"the lesson ended before printing {text!r}:\n{seen[-2000:]}"
        seen += line
        assert time.monotonic() < end, f"no {text!r} within {timeout} s:\n{seen[-2000:]}"
    return seen


def test_ctrl_c_in_a_lesson_is_one_line_status_130_and_the_folder_reruns(tmp_path):
    """Lesson 4 --quick (the fastest quick lesson, about 13 s): SIGINT once it prints the heading of its training
    section, then the same command again, which completes and reads like the notebook."""
    lesson = course.find_lesson(4)
    out = tmp_path / "out"
    command = [sys.executable, "-m", "offline_rl.cli", "lesson", "4", "--quick", "--out", str(out)]
    proc = subprocess.Popen(command, cwd=tmp_path, env=ENV, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        prose = [c for c in read_cells(course.lesson_path(lesson).read_text()) if c.kind == "markdown"]
        _wait_for(proc, markdown_to_text(prose[3].source).splitlines()[0], timeout=300)  # the lesson is running
        proc.send_signal(signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    finally:
        proc.kill()
    assert proc.returncode == 130, stderr[-3000:]
    message = [line for line in stderr.splitlines() if line.strip()]
    assert len(message) == 1 and "Traceback" not in stderr, stderr[-3000:]
    assert message[0].startswith("lesson 4 interrupted: ") and f"--out {out}" in message[0]
    assert not (out / "summary.json").exists()
    again = subprocess.run(command, cwd=tmp_path, env=ENV, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr[-3000:]
    assert json.loads((out / "summary.json").read_text())["lesson"] == 4
    assert_reads_like_the_notebook(again.stdout, lesson, out)


SLEEPER = '''\
import os
import sys
import time
from pathlib import Path

from offline_rl.parallel import run_parallel


def nap(seconds: float, folder: str) -> int:
    Path(folder, f"{os.getpid()}.pid").write_text("")
    time.sleep(seconds)
    return os.getpid()


if __name__ == "__main__":
    import sleeper

    print("started", flush=True)
    run_parallel(sleeper.nap, [dict(seconds=120, folder=sys.argv[1]) for _ in range(4)], workers=2, progress=False)
'''


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    return True


def test_ctrl_c_kills_run_parallels_workers_and_starts_no_more(tmp_path):
    (tmp_path / "sleeper.py").write_text(SLEEPER)
    pids = tmp_path / "pids"
    pids.mkdir()
    proc = subprocess.Popen([sys.executable, "sleeper.py", str(pids)], cwd=tmp_path, env=ENV, stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True)
    try:
        end = time.monotonic() + 120
        while len(list(pids.iterdir())) < 2:  # both workers are asleep
            assert proc.poll() is None and time.monotonic() < end, proc.stderr.read()
            time.sleep(0.2)
        started = time.monotonic()
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=60)
    finally:
        proc.kill()
    assert time.monotonic() - started < 30  # not the workers' 120 s
    assert "KeyboardInterrupt" in stderr
    workers = [int(p.stem) for p in pids.iterdir()]
    assert len(workers) == 2  # the jobs still waiting never started
    assert not any(_alive(pid) for pid in workers)


def test_interrupted_message_says_what_this_run_saved_and_drops_an_older_summary(tmp_path):
    from offline_rl.course.terminal import interrupted_message

    out = tmp_path / "out"
    out.mkdir()
    (out / "summary.json").write_text("{}")
    os.utime(out / "summary.json", (time.time() - 3600,) * 2)  # an earlier run's
    started = time.time() - 60
    untouched = interrupted_message(2, out, started, "offline-rl lesson 2 --quick")
    assert "nothing of this run was saved" in untouched and (out / "summary.json").exists()  # the old run intact
    (out / "cql_vs_naive.png").write_bytes(b"png")
    line = interrupted_message(2, out, started, "offline-rl lesson 2 --quick")
    assert "\n" not in line and line.endswith("run it again with: offline-rl lesson 2 --quick")
    assert "cql_vs_naive.png" in line and "no summary.json" in line
    assert not (out / "summary.json").exists()  # it described another run than the figures now there
