"""A quick run shows each claim beside the recorded full run's verdict (issue 27): in what it prints (the
terminal and the notebook) and in summary.json (which the book's claims table reads)."""

from __future__ import annotations

import json

from offline_rl.course import LESSONS, LessonReport, find_lesson, lesson_args
from offline_rl.course.book import Scrubber, _claims_table


def test_every_lesson_names_a_full_run_record():
    for lesson in LESSONS:
        recorded = lesson.recorded_claims()
        assert recorded, f"lesson {lesson.number}: no recorded full run at bench/results/{lesson.record}"


def _quick_report(tmp_path, quick: bool = True) -> tuple[LessonReport, dict]:
    argv = ["--out", str(tmp_path / "l0")] + (["--quick"] if quick else [])
    report = LessonReport(lesson_args(0, argv))
    return report, find_lesson(0).recorded_claims()


def test_quick_claims_print_the_full_runs_verdict_and_count_the_differences(tmp_path, capsys):
    report, recorded = _quick_report(tmp_path)
    same, flipped = list(recorded)[:2]
    report.claim(same, recorded[same] == "holds", "as recorded")
    report.claim(flipped, recorded[flipped] != "holds", "the other way")
    report.claim("a_claim_the_record_lacks", True, "new")
    out = capsys.readouterr().out
    assert f"{same}: as recorded (full run: {recorded[same]})" in out
    assert "the other way (full run: " in out and "DIFFERS" in out.split("the other way")[1].splitlines()[0]
    assert "(not in the full-run record)" in out
    summary = json.loads(report.save().read_text())
    assert summary["differs_from_record"] == [flipped, "a_claim_the_record_lacks"]
    assert summary["recorded_claims"][same] == recorded[same]
    assert "2 of 3 claims come out differently from the recorded full run" in capsys.readouterr().out
    page = _claims_table(summary, Scrubber([]))
    assert "<th>full run</th>" in page and "2 of 3 claims come out differently" in page


def test_a_full_run_prints_no_record_beside_its_claims(tmp_path, capsys):
    report, recorded = _quick_report(tmp_path, quick=False)
    name = next(iter(recorded))
    report.claim(name, True, "x")
    assert "full run" not in capsys.readouterr().out
    summary = json.loads(report.save().read_text())
    assert "recorded_claims" not in summary and "<th>full run</th>" not in _claims_table(summary, Scrubber([]))


def test_a_not_resolved_claim_says_its_detectable_gap_everywhere(tmp_path, capsys):
    from offline_rl.course.claims import gap_verdict

    report, _ = _quick_report(tmp_path, quick=False)
    report.claim("iql_does_not_beat_bc", gap_verdict(102.9, 12.7, 96.8, 6.1, effect=10.0, null=True), "scores")
    assert "[NOT RESOLVED] iql_does_not_beat_bc: scores; not resolved: the test could detect only a gap above 18.8" \
        in capsys.readouterr().out
    summary = json.loads(report.save().read_text())
    assert summary["claims"]["iql_does_not_beat_bc"] is False
    assert summary["verdicts"]["iql_does_not_beat_bc"] == "not resolved"
    assert abs(summary["detectable_gaps"]["iql_does_not_beat_bc"] - 18.8) < 1e-9
    assert "not resolved" in _claims_table(summary, Scrubber([]))
