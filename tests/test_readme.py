"""The README as a learning path: its two commands, its table written from the lesson-times record, its links.

Every time in the README's table must come from bench/results/lesson_times.json (written by
bench/time_lessons.py, which measures the quick runs and reads the full ones from the `/usr/bin/time -v` records):
a number typed in by hand fails here.
"""

from __future__ import annotations

import re
import sys
from pathlib import Path

import pytest

from offline_rl import course
from offline_rl.course import learning_path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "bench"))
import time_lessons  # noqa: E402  (bench/ is not a package)

README = ROOT / "README.md"
TIME = re.compile(r"\d+ min \d+ s|\d+ s\b")
CPU = re.compile(r"(\d+) CPU s")
LINK = re.compile(r"\]\(([^)#\s]+)(?:#[^)]*)?\)")


def readme() -> str:
    return README.read_text()


def table_block(text: str) -> str:
    """What lies between the learning-path markers."""
    assert learning_path.START in text and learning_path.END in text, "the learning-path markers are missing"
    return text.split(learning_path.START, 1)[1].split(learning_path.END, 1)[0].strip()


def times_not_from(block: str, record: dict) -> list[str]:
    """The times and CPU seconds in the table's rows that no run of `record` has (empty: all come from it)."""
    runs = list(record["quick"]["runs"].values()) + list(record["full"].values())
    walls = {learning_path.duration(r["wall_s"]) for r in runs}
    cpus = {f"{r['cpu_s']:.0f}" for r in runs}
    stray = []
    for row in block.splitlines():
        if not row.startswith("| lesson") and not row.startswith("| exercise"):
            continue
        cells = [c.strip() for c in row.strip("|").split("|")]
        for cell in cells[2:4]:  # quick, full
            stray += [t for t in TIME.findall(cell) if t not in walls]
            stray += [f"{c} CPU s" for c in CPU.findall(cell) if c not in cpus]
    return stray


def test_readme_shows_the_two_commands_first():
    lines = readme().splitlines()
    setup = [i for i, x in enumerate(lines) if x.startswith("pip install") and x.endswith("offline-rl lesson 0")]
    tests = [i for i, x in enumerate(lines) if x.startswith("python -m pytest")]
    assert setup and tests, "the README must show the setup command and the test command"
    assert [lines[i] for i in tests] == ["python -m pytest -q -n auto tests"], ".ci/run runs every such line"
    end = next(i for i, x in enumerate(lines) if x.startswith(learning_path.END))
    assert max(setup + tests) < end < 60, "the two commands and the learning-path table belong on the first screen"
    assert len(lines) < 150, f"the README is {len(lines)} lines: move details to docs/"


def test_the_table_is_written_from_the_record():
    record = learning_path.load_record()
    assert record, "bench/results/lesson_times.json is missing: python bench/time_lessons.py --update-readme"
    assert table_block(readme()) == learning_path.markdown(record), (
        "README.md's learning-path table differs from the record: python bench/time_lessons.py --no-measure "
        "--update-readme")


def test_every_time_in_the_table_comes_from_the_record():
    record = learning_path.load_record()
    block = table_block(readme())
    assert TIME.search(block), "the table shows no time at all"
    assert times_not_from(block, record) == []


def test_a_typed_time_is_caught():
    record = learning_path.load_record()
    block = learning_path.markdown(record)
    row = next(x for x in block.splitlines() if x.startswith("| lesson 1 "))
    cells = row.split("|")
    cells[3] = " 3 min 7 s "  # a quick time no run has (unless one took exactly that: then pick another)
    planted = block.replace(row, "|".join(cells))
    walls = {learning_path.duration(r["wall_s"]) for r in record["quick"]["runs"].values()}
    assert "3 min 7 s" in walls or times_not_from(planted, record) == ["3 min 7 s"]


def test_the_path_holds_every_lesson_and_exercise_after_its_lesson():
    keys = [s.key for s in learning_path.PATH]
    assert sorted(keys) == sorted([str(x.number) for x in course.LESSONS] + [f"ex{x.number}" for x in
                                                                             course.EXERCISES])
    assert [k for k in keys if not k.startswith("ex")] == [str(x.number) for x in course.LESSONS]
    for ex in course.EXERCISES:
        after = str(getattr(ex, "after", None) or learning_path.EXERCISE_AFTER[ex.number])
        assert keys.index(f"ex{ex.number}") > keys.index(after)


def test_the_record_matches_the_full_run_records():
    """A full run rerun (its *_time.txt rewritten) must be carried into the record and the README."""
    record = learning_path.load_record()
    for key in time_lessons.FULL_RECORDS:
        fresh, kept = time_lessons.read_full(key), record["full"][key]
        for field in ("wall_s", "cpu_s", "conditions", "record"):
            assert fresh[field] == kept[field], (
                f"lesson {key}'s {field} in lesson_times.json is not its record's: python bench/time_lessons.py "
                "--no-measure --update-readme")


def test_every_quick_run_of_the_record_succeeded_and_has_its_load():
    """(A step not measured yet shows "not measured" in the table: `python bench/time_lessons.py --only KEY`.)"""
    runs = learning_path.load_record()["quick"]["runs"]
    assert set(runs) <= {s.key for s in learning_path.PATH}, "the record times a step that is not on the path"
    for key, run in runs.items():
        assert run["exit_status"] == 0, f"{key}: {run.get('output_tail', '')[-300:]}"
        assert run["cpu_s"] > 0 and run["wall_s"] > 0
        assert {"load_1min_before", "load_1min_after"} <= set(run)


def test_parse_time_v_reads_the_fields():
    text = ("\tCommand being timed: \"offline-rl lesson 1\"\n\tUser time (seconds): 616.00\n"
            "\tSystem time (seconds): 28.11\n\tPercent of CPU this job got: 193%\n"
            "\tElapsed (wall clock) time (h:mm:ss or m:ss): 1:05:32.64\n\tExit status: 0\n")
    assert time_lessons.parse_time_v(text) == {"wall_s": 3932.64, "cpu_s": 644.1, "cpu_percent": 193,
                                               "exit_status": 0}
    with pytest.raises(ValueError, match="User time"):
        time_lessons.parse_time_v("Elapsed (wall clock) time (h:mm:ss or m:ss): 0:10.51\n")


@pytest.mark.parametrize("header, expected", [
    ("offline-rl lesson 4 (2 shared CPU cores: an IQL sweep ran beside it)", "loaded"),
    ("lesson 3 (2026-12-18; NOT idle: an IQL sweep ran beside it)", "loaded"),
    ("lesson 6 (2 worker processes on 2 otherwise idle CPU cores)", "idle"),
    ("lesson 5 (fresh folder, 2 workers; nothing else running)", "idle"),
    ("lesson 2 (2 workers)", "not stated"),
])
def test_conditions_come_from_the_records_words(header, expected):
    assert time_lessons.conditions(header) == expected


def test_duration():
    assert [learning_path.duration(s) for s in (9.4, 10.5, 59.6, 155.8, 1181.0)] == [
        "9 s", "11 s", "1 min 0 s", "2 min 36 s", "19 min 41 s"]


def test_the_terminal_table_is_aligned():
    lines = learning_path.text().splitlines()
    rows = lines[:len(learning_path.PATH) + 2]
    quick_at = rows[0].index("quick")
    assert all(len(r) > quick_at and r[quick_at - 2:quick_at] == "  " for r in rows[2:])
    assert {r.split("  ")[0] for r in rows[2:]} == {s.label for s in learning_path.PATH}


@pytest.mark.parametrize("page", [README, *sorted((ROOT / "docs").glob("*.md"))], ids=lambda p: p.name)
def test_links_point_at_files_that_exist(page):
    for target in LINK.findall(page.read_text()):
        if "://" in target:
            continue
        assert (page.parent / target).exists(), f"{page.name} links {target}, which does not exist"
