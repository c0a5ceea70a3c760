"""Records name no folder of the machine they ran on (issue 27): every file in bench/results, and what
`utils.write_record` and a lesson's summary.json write."""

from __future__ import annotations

import json
import re
from pathlib import Path

import pytest

from offline_rl.utils import portable_paths, write_record

RESULTS = Path(__file__).resolve().parent.parent / "bench" / "results"
# "/something/" at the start of a word: an absolute path (system programs such as /usr/bin/time excepted);
# a Windows drive path too.
MACHINE_PATH = re.compile(r"(?:^|(?<=[\s\"'=(\[]))/(?!usr/bin/|bin/)[\w.,=+@-]+/|\b[A-Z]:\\\\")


def _text_files(root: Path) -> list[Path]:
    return [p for p in sorted(root.rglob("*")) if p.is_file() and p.suffix in (".json", ".txt", ".md", ".csv")]


def test_the_scan_finds_a_machine_path():
    """The pattern the next test relies on catches what it must and leaves ratios and programs alone."""
    for text in ('"dir": "/work/pen_runs/x"', "--out /tmp/full1", "(/home/me/data)", "C:\\\\Users\\\\me"):
        assert MACHINE_PATH.search(text), text
    for text in ("1 - L(j)/L(0)", "steps/s", "r_max/(1-gamma)", "/usr/bin/time -v", ".../data/minari"):
        assert not MACHINE_PATH.search(text), text


ROOT = RESULTS.parent.parent
# the records, and the pages whose tables are generated from them
PAGES = [*_text_files(RESULTS), ROOT / "README.md", ROOT / "bench" / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


@pytest.mark.parametrize("path", PAGES, ids=lambda p: str(p.relative_to(ROOT)))
def test_no_record_names_a_machine_path(path: Path):
    for number, line in enumerate(path.read_text(errors="replace").splitlines(), 1):
        hit = MACHINE_PATH.search(line)
        assert hit is None, (f"{path.relative_to(ROOT)}:{number} names a machine path "
                             f"({line[max(hit.start() - 30, 0):hit.end() + 30]!r}): write records with "
                             "offline_rl.utils.write_record, which makes paths relative")


def test_portable_paths_relative_inside_and_shortened_outside(tmp_path):
    repo = tmp_path / "repo"
    record = {"figures": [str(tmp_path / "out" / "a.png")], "file": str(repo / "bench" / "results" / "r.json"),
              "command": f"python x.py --minari-path {tmp_path}/data/minari --out {tmp_path}/out/runs, then y",
              "ratio": "1 - L(j)/L(0)", "n": 3, "nested": [{"dir": "/work/pen_sweep/out/beta=0.5,tau=0.7/seed_0"}]}
    got = portable_paths(record, folder=tmp_path / "out", repo=repo)
    assert got["figures"] == ["a.png"]
    assert got["file"] == "bench/results/r.json"
    assert got["command"] == "python x.py --minari-path .../data/minari --out runs, then y"
    assert got["ratio"] == "1 - L(j)/L(0)" and got["n"] == 3
    assert got["nested"][0]["dir"] == ".../beta=0.5,tau=0.7/seed_0"


def test_write_record_writes_no_machine_path(tmp_path):
    path = tmp_path / "rec" / "record.json"
    write_record(path, {"dir": str(tmp_path / "rec" / "runs" / "s0"), "data": str(tmp_path / "elsewhere" / "d")})
    text = path.read_text()
    assert MACHINE_PATH.search(text) is None, text
    assert json.loads(text) == {"dir": "runs/s0", "data": ".../elsewhere/d"}


def test_a_lesson_summary_names_its_figures_relative_to_itself(tmp_path):
    from offline_rl.course import LessonReport, lesson_args

    args = lesson_args(0, ["--quick", "--out", str(tmp_path / "lesson")])
    report = LessonReport(args)
    report.figure(args.out / "f.png", look_at="the line")
    summary = json.loads(report.save().read_text())
    assert summary["figures"] == ["f.png"]
