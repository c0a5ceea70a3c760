"""bench/bench_course_compile.py's arithmetic (break-even steps, the per-lesson prediction, the verdict) on hand-made
numbers, its reading of the lessons' runs from their files, and its checked options.

No smoke run of the script: its shortest run compiles one agent cold (20-40 s of CPU on a loaded 2-core machine)
and warm in two fresh processes, well past the ~20 s a test may take."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
import bench_course_compile as bcc  # noqa: E402

from offline_rl.course import cartpole  # noqa: E402
from offline_rl.course import which_method as wm  # noqa: E402
from offline_rl.course.exercise_runs import ex2  # noqa: E402
from offline_rl.utils import read_json  # noqa: E402


def test_seconds_saved_per_step_is_the_difference_of_step_times():
    assert bcc.seconds_saved_per_step(100.0, 200.0) == pytest.approx(0.01 - 0.005)
    assert bcc.seconds_saved_per_step(200.0, 100.0) == pytest.approx(-0.005)  # compiled slower: a loss per step
    with pytest.raises(ValueError, match="positive"):
        bcc.seconds_saved_per_step(0.0, 100.0)


def test_break_even_steps():
    # 4 s of compile, 1/100 - 1/125 = 0.002 s a step saved: 2000 steps
    assert bcc.break_even_steps(4.0, 100.0, 125.0) == pytest.approx(2000.0)
    assert bcc.break_even_steps(4.0, 125.0, 100.0) is None  # compiled slower: never pays
    assert bcc.break_even_steps(4.0, 100.0, 100.0) is None  # equal: never pays
    assert bcc.break_even_steps(0.0, 100.0, 125.0) == 0.0


KINDS = {"fast": {"eager": 100.0, "compiled": 125.0, "warm_overhead_s": 4.0, "cold_overhead_s": 30.0},
         "slow": {"eager": 500.0, "compiled": 400.0, "warm_overhead_s": 3.0, "cold_overhead_s": 10.0}}


def test_predict_saving_pays_cold_once_per_kind_and_warm_per_run():
    runs = [("fast", 3000)] * 4 + [("slow", 1000)] * 2 + [(None, 500)]
    first = bcc.predict_saving(runs, KINDS, first_run=True)
    fast_saved = 4 * 3000 * (1 / 100 - 1 / 125)  # 24 s
    slow_saved = 2 * 1000 * (1 / 500 - 1 / 400)  # -1 s: compiled is slower
    assert first["by_kind"]["fast"]["steps_saved_s"] == pytest.approx(fast_saved)
    assert first["by_kind"]["slow"]["steps_saved_s"] == pytest.approx(slow_saved)
    assert first["by_kind"]["fast"]["compile_s"] == pytest.approx(4 * 4.0 + (30.0 - 4.0))
    assert first["by_kind"]["slow"]["compile_s"] == pytest.approx(2 * 3.0 + (10.0 - 3.0))
    assert first["saved_s"] == pytest.approx(fast_saved - 42.0 + slow_saved - 13.0)
    assert first["unmeasured_runs"] == 1
    later = bcc.predict_saving(runs, KINDS, first_run=False)  # the cache is warm: no cold compile
    assert later["saved_s"] == pytest.approx(fast_saved - 16.0 + slow_saved - 6.0)
    assert later["saved_s"] > first["saved_s"]


def test_predict_saving_of_long_runs_pays():
    first = bcc.predict_saving([("fast", 100_000)] * 3, KINDS)
    assert first["saved_s"] == pytest.approx(3 * 100_000 * 0.002 - 3 * 4.0 - 26.0)
    assert first["saved_s"] > 0


def test_verdict_needs_every_round_beyond_the_threshold():
    assert bcc.verdict([200.0, 150.0, 180.0], 1000.0)["verdict"] == "pays"  # 10% of 1000 = 100 < 150
    spread = bcc.verdict([200.0, 90.0, 180.0], 1000.0)  # one round below: within the spread
    assert spread["verdict"] == "does not pay"
    assert (spread["saved_s_low"], spread["saved_s_high"], spread["saved_s_median"]) == (90.0, 200.0, 180.0)
    assert spread["threshold_s"] == pytest.approx(100.0)
    slower = bcc.verdict([-40.0, -20.0], 1000.0)  # compiling loses time
    assert slower["verdict"] == "does not pay" and slower["saved_fraction_median"] == pytest.approx(-0.03)
    with pytest.raises(ValueError):
        bcc.verdict([], 1000.0)


def test_kind_rates_and_lesson_predictions_on_a_made_up_record():
    def kind(eager, compiled, warm, cold):
        rounds = [{"eager_steps_per_cpu_s": e, "compiled_steps_per_cpu_s": c} for e, c in zip(eager, compiled)]
        return {"warm": {"rounds": rounds, "overhead_cpu_s": warm}, "cold": {"overhead_cpu_s": cold}}

    kinds = {"exercise2:cql": kind([100, 110, 90], [125, 120, 130], 4.0, 30.0),
             "lesson6:bc": kind([500, 500, 500], [400, 400, 400], 3.0, 10.0)}
    kinds["lesson6:bc"]["lesson_worker"] = {"overhead_cpu_s": 4.0, "in_process_overhead_cpu_s": 3.0}
    assert bcc.lesson_worker_extra_s(kinds) == pytest.approx(1.0)
    median = bcc.kind_rates(kinds["exercise2:cql"], None, 1.0)
    assert (median["eager"], median["compiled"], median["warm_overhead_s"]) == (100, 125, 5.0)
    assert bcc.kind_rates(kinds["exercise2:cql"], 2)["compiled"] == 130
    rows = bcc.lesson_predictions(kinds, {"exercise 2": bcc.exercise2_jobs()}, rounds=3)
    row = rows["exercise 2"]
    assert row["runs"] == len(ex2.ALPHAS) * ex2.SEEDS + ex2.SEEDS
    assert len(row["first_run_saved_s_per_round"]) == 3
    assert row["verdict"] in ("pays", "does not pay")
    assert row["saved_s_low"] <= row["saved_s_median"] <= row["saved_s_high"]
    steps = ex2.FULL["steps"]
    assert row["eager_training_cpu_s_predicted"] == pytest.approx(
        len(ex2.ALPHAS) * ex2.SEEDS * steps / 100 + ex2.SEEDS * steps / 500)


def test_lesson_jobs_runs_only_what_the_jobs_depend_on(tmp_path):
    lesson = tmp_path / "99_toy.py"
    lesson.write_text(
        "from offline_rl.course import cartpole\n"
        "from offline_rl.parallel import run_parallel\n"
        "args = lesson_args(99)\n"  # replaced by a full run's args
        "SEEDS = [args.seed + i for i in range(2 if args.quick else 3)]\n"
        "STEPS = 10 if args.quick else 3000\n"
        "boom = 1 / 0\n"  # not needed by the jobs: never run
        "jobs = [dict(algo='cql', seed=s, steps=STEPS, batch_size=256) for s in SEEDS]\n"
        "jobs.append(dict(algo='bc', seed=0, steps=STEPS, batch_size=256, top_fraction=0.25))\n"
        "results = run_parallel(cartpole.run_job, jobs, workers=1, desc='runs')\n")
    [(fn, jobs)] = bcc.lesson_jobs(lesson)
    assert fn is cartpole.run_job
    assert [j["seed"] for j in jobs] == [0, 1, 2, 0] and {j["steps"] for j in jobs} == {3000}
    assert [bcc.kind_of_job(fn, j) for j in jobs] == ["exercise2:cql"] * 3 + ["lesson6:filtered_bc"]


def test_kind_of_job():
    assert bcc.kind_of_job(cartpole.run_job, {"algo": "naive-dqn", "batch_size": 256}) == "lesson6:naive_dqn"
    assert bcc.kind_of_job(cartpole.run_job, {"algo": "naive-dqn", "batch_size": 256, "target_network": True}) \
        == "lesson1:naive_dqn_target"
    assert bcc.kind_of_job(cartpole.run_job, {"algo": "iql", "batch_size": 64}) is None  # a batch not measured
    assert bcc.kind_of_job(wm.run_job, {"method": "dt", "batch_size": None}) == "lesson6:dt"
    assert bcc.kind_of_job(print, {"algo": "iql"}) is None


def test_course_runs_are_read_from_the_lessons():
    runs = bcc.course_runs()
    assert set(runs) == {f"lesson {n}" for n in bcc.LESSONS} | {"exercise 2"}
    kinds = set(bcc.representative_jobs())
    for lesson, rows in runs.items():
        assert rows and all(kind in kinds for kind, _ in rows), lesson  # every run is of a measured kind
    # lesson 6: every method on every dataset, each trained to the last budget of its curve
    six = runs["lesson 6"]
    assert {kind for kind, _ in six} == {f"lesson6:{m}" for m in wm.METHODS}
    assert all(steps == wm.FULL.of(kind.split(":")[1])[-1] for kind, steps in six)
    assert len(six) % (len(wm.METHODS) * len(wm.DATASETS)) == 0


@pytest.mark.parametrize("argv, words", [(["--rounds", "0"], "--rounds"), (["--steps", "x"], "--steps"),
                                         (["--kinds", "lesson9:nope"], "unknown")])
def test_bad_options_are_one_line_errors_with_exit_2(argv, words, capsys):
    with pytest.raises(SystemExit) as e:
        bcc.main(argv)
    assert e.value.code == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and words in err


def test_the_records_verdicts_follow_from_its_numbers():
    """The written record agrees with this arithmetic: each kind's break-even from its rates, each lesson's verdict
    from its per-round predictions and full time."""
    if not bcc.RECORD.is_file():
        pytest.skip("no bench/results/course_compile.json yet")
    record = read_json(bcc.RECORD)
    if not record.get("complete"):
        pytest.skip("bench/results/course_compile.json is a partial run")
    for kind in record["kinds"].values():
        rates = bcc.kind_rates(kind)
        expected = bcc.break_even_steps(rates["warm_overhead_s"], rates["eager"], rates["compiled"])
        assert kind["break_even_steps"] == (None if expected is None else pytest.approx(expected))
    for lesson, row in record["lessons"].items():
        assert bcc.verdict(row["first_run_saved_s_per_round"], row["full_cpu_s"])["verdict"] == row["verdict"], lesson
