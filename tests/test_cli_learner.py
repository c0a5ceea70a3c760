"""Issue 19: a CLI that never wastes a learner's time. A typo is an error with its close match (lessons
included) and writes nothing; Ctrl-C in a run leaves one line, exit status 130 and a folder that resumes;
an unknown dataset id lists the local ones; errors come back before torch is imported; files follow the
umask."""

import json
import os
import re
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path

import pytest

from offline_rl import course
from offline_rl.cli import main

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "offline_rl.cli"]


def _env(**extra: str) -> dict[str, str]:
    return {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg", **extra}


# ---------------------------------------------------------------------- typos are errors, with the close match
def test_lesson_typo_is_an_error_with_its_close_match_and_writes_nothing(tmp_path):
    r = subprocess.run([*CLI, "lesson", "1", "--quik"], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       timeout=120)
    assert r.returncode == 2, r.stdout + r.stderr
    assert r.stderr.strip() == "offline-rl lesson: error: no option --quik; did you mean --quick?"
    assert list(tmp_path.iterdir()) == []  # no results/lesson_01 folder, nothing at all


def test_lesson_file_run_directly_rejects_a_typo_before_its_folder(tmp_path):
    r = subprocess.run([sys.executable, str(ROOT / "lessons" / course.find_lesson(1).file), "--quik"], cwd=tmp_path,
                       env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stdout + r.stderr
    assert "lesson 1: error: no option --quik; did you mean --quick?" in r.stderr and "Traceback" not in r.stderr
    assert list(tmp_path.iterdir()) == []


def test_lesson_args_checks_the_lessons_own_options_too(tmp_path, capsys):
    import argparse

    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--minari-path", default=None)
    args = course.lesson_args(5, ["--out", str(tmp_path / "a"), "--minari-path", "X"], options=own)
    assert args.options.minari_path == "X" and args.out == tmp_path / "a"
    with pytest.raises(SystemExit) as e:
        course.lesson_args(5, ["--out", str(tmp_path / "b"), "--minari-pth", "X"], options=own)
    assert e.value.code == 2 and "no option --minari-pth; did you mean --minari-path?" in capsys.readouterr().err
    assert not (tmp_path / "b").exists()


def test_lessons_flagged_with_own_options_are_those_passing_them():
    """The CLI lets unknown options through to a lesson only when the lesson parses options of its own."""
    for lesson in course.LESSONS:
        passes = "options=" in re.sub(r"\s+", "", course.lesson_path(lesson).read_text()).split("lesson_args(")[1]
        assert lesson.own_options == passes, lesson


def test_in_a_kernel_the_kernels_argv_is_ignored_but_a_typo_in_the_variable_is_an_error(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "ipykernel", sys.modules.get("ipykernel") or type(sys)("ipykernel"))
    monkeypatch.setattr(sys, "argv", ["ipykernel_launcher.py", "-f", "/tmp/kernel.json"])
    monkeypatch.setenv(course.LESSON_ARGS_ENV, f"--out {tmp_path / 'ok'}")
    assert course.lesson_args(1).out == tmp_path / "ok"
    monkeypatch.setenv(course.LESSON_ARGS_ENV, f"--out {tmp_path / 'no'} --quik")
    with pytest.raises(ValueError, match="no option --quik; did you mean --quick"):
        course.lesson_args(1)
    assert not (tmp_path / "no").exists()


@pytest.mark.parametrize("args,expect", [
    (["lesson", "1", "--quik"], "offline-rl lesson: error: no option --quik; did you mean --quick?"),
    (["exercise", "1", "--sede", "3"], "offline-rl exercise: error: no option --sede; did you mean --seed?"),
    (["evaluate", "runs/x", "--episods", "3"], "offline-rl evaluate: error: no option --episods; did you mean "
                                               "--episodes?"),
    (["sweep", "cql", "--dataset", "a/b-v0", "--wrokers", "2"], "offline-rl sweep: error: no option --wrokers; did "
                                                              "you mean --workers?"),
    (["dataset", "colect", "CartPole-v1"], "invalid choice: 'colect'; did you mean collect?"),
    (["lesson", "1", "--quick", "extra"], "offline-rl lesson: error: unexpected argument 'extra'"),
])
def test_every_command_names_the_close_match(args, expect, capsys):
    with pytest.raises(SystemExit) as e:
        main(args)
    err = capsys.readouterr().err
    assert e.value.code == 2 and err.strip() == err.strip().splitlines()[0]
    assert expect in err, err


def test_the_list_of_commands_comes_only_where_it_helps(capsys):
    with pytest.raises(SystemExit):
        main([])
    assert "(commands: lessons, lesson," in capsys.readouterr().err
    for args in (["train", "--device"], ["lesson", "one"], ["train", "--stpes", "1"]):
        with pytest.raises(SystemExit):
            main(args)
        assert "(commands:" not in capsys.readouterr().err, args


# ---------------------------------------------------------------------- fast answers
HEAVY = ("torch", "matplotlib", "minari", "h5py", "scipy")


def test_help_and_argument_errors_never_import_torch():
    """Load-independent: parsing (--help, a typo) imports none of the heavy packages."""
    argvs = [["--help"], ["train", "--help"], ["train", "cql", "--stpes", "3"], ["lesson", "1", "--quik"], ["trian"],
             ["lesson", "5", "--help"], ["lesson", "6", "--workers", "0"], ["sweep", "bc", "--dataset", "x", "--steps",
                                                                          "-3"]]
    code = (f"import sys\nfrom offline_rl.cli import main\nfor argv in {argvs!r}:\n"
            "    try:\n        main(argv)\n"
            "    except SystemExit as e:\n        assert e.code in (0, 2), (argv, e.code)\n"
            f"print('HEAVY', sorted(m for m in {HEAVY!r} if m in sys.modules))\n")
    r = subprocess.run([sys.executable, "-c", code], env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip().splitlines()[-1] == "HEAVY []"


def test_help_and_an_argument_error_answer_within_a_second_of_python_starting():
    def wall(cmd: list[str]) -> float:
        best = float("inf")
        for _ in range(3):  # the best of three: the time the command needs, not what the machine's load adds
            t0 = time.perf_counter()
            subprocess.run(cmd, env=_env(), capture_output=True, timeout=120)
            best = min(best, time.perf_counter() - t0)
        return best

    python_start = wall([sys.executable, "-c", "pass"])
    for args in (["--help"], ["train", "--help"], ["train", "cql", "--stpes", "3"], ["lesson", "5", "--help"]):
        took = wall([*CLI, *args])
        assert took < python_start + 1.0, f"offline-rl {' '.join(args)}: {took:.2f} s (python starts in " \
                                          f"{python_start:.2f} s)"


def test_help_piped_into_a_reader_that_leaves_early_prints_no_traceback():
    """`offline-rl train cql --help | head -1`: the pipe closes under the help text; no BrokenPipeError."""
    r = subprocess.run(f"{' '.join(CLI)} train cql --help | head -1", shell=True, env=_env(), capture_output=True,
                       text=True, timeout=120)
    assert r.stdout.startswith("usage: offline-rl train")
    assert "Traceback" not in r.stderr and "BrokenPipe" not in r.stderr, r.stderr


# ---------------------------------------------------------------------- an unknown dataset id
def test_unknown_dataset_lists_the_local_ones_with_the_close_match(minari_tmp, tmp_path, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "3", "--id", "cartpole/mixed-v0"]) == 0
    capsys.readouterr()
    for wrong, close in (("cartpole/nope-v0", None), ("cartpole/mixd-v0", True), ("zz", False)):
        with pytest.raises(SystemExit) as e:
            main(["train", "cql", "--dataset", wrong, "--steps", "2", "--out", str(tmp_path / "run")])
        err = capsys.readouterr().err
        assert e.value.code == 1 and "Traceback" not in err
        assert f"no Minari dataset '{wrong}' under {minari_tmp}" in err
        assert "the datasets there: cartpole/mixed-v0" in err
        assert close is None or ("did you mean cartpole/mixed-v0" in err) == close, err
        assert "pip install" not in err and "huggingface" not in err  # not a dataset of Minari's server
        assert not (tmp_path / "run").exists()


def test_a_known_remote_dataset_missing_offline_says_how_to_get_it(minari_tmp, capsys):
    with pytest.raises(SystemExit) as e:
        main(["dataset", "info", "D4RL/pen/human-v2", "--no-download"])
    err = capsys.readouterr().err
    assert e.value.code == 1
    assert 'pip install -e ".[download]"' in err and "--minari-path" in err and "it holds no datasets" in err


# ---------------------------------------------------------------------- Ctrl-C in a run
def test_ctrl_c_in_a_run_leaves_one_line_status_130_and_a_folder_that_resumes(minari_tmp, tmp_path, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "3", "--id", "test/sig-v0"]) == 0
    out = tmp_path / "run"
    env = _env(MINARI_DATASETS_PATH=str(minari_tmp), TQDM_DISABLE="1")  # no progress bar on stderr
    proc = subprocess.Popen([*CLI, "train", "bc", "--dataset", "test/sig-v0", "--steps", "1000000", "--out", str(out),
                             "--checkpoint-every", "20", "--log-every", "10", "--eval-every", "0",
                             "--final-episodes", "2"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    deadline = time.time() + 120
    while not (out / "checkpoint.pt").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    assert (out / "checkpoint.pt").exists(), proc.communicate()
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    lines = stderr.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in stderr, stderr
    m = re.fullmatch(rf"interrupted at step (\d+): checkpoint saved in {re.escape(str(out))}; continue with: "
                     rf"offline-rl train --resume {re.escape(str(out))}", lines[0])
    assert m, lines[0]
    assert not (out / "summary.json").exists() and not list(out.glob(".*.tmp"))  # no summary, no half-written file
    step = int(m.group(1))
    capsys.readouterr()
    assert main(["train", "--resume", str(out), "--steps", str(step + 10)]) == 0
    from offline_rl.utils import read_json

    summary = read_json(out / "summary.json")
    assert summary["steps"] == step + 10 and summary["final_episodes"] == 2


def test_a_run_stopped_before_its_first_checkpoint_starts_again_with_resume(minari_tmp, tmp_path, capsys,
                                                                             monkeypatch):
    """A Ctrl-C before the first step leaves run.json and no checkpoint: `--resume` then trains from step 0."""
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "3", "--id", "test/early-v0"]) == 0
    out = tmp_path / "run"
    from offline_rl import training

    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    with monkeypatch.context() as patch:
        patch.setattr(training, "train_agents", interrupted)  # (what runs.fit calls)
        code = main(["train", "bc", "--dataset", "test/early-v0", "--steps", "5", "--out", str(out),
                     "--eval-every", "0", "--final-episodes", "0"])
    err = capsys.readouterr().err
    assert code == 130 and err.strip().endswith(f"start it with: offline-rl train --resume {out}"), err
    assert main(["train", "--resume", str(out)]) == 0 and (out / "summary.json").exists()


# ---------------------------------------------------------------------- files follow the umask
@pytest.mark.parametrize("umask", [0o022, 0o077, 0o002])
def test_written_files_follow_the_umask(tmp_path, umask):
    import torch

    from offline_rl.training import save_checkpoint
    from offline_rl.utils import write_json

    old = os.umask(umask)
    try:
        write_json(tmp_path / "summary.json", {"a": 1})
        save_checkpoint(tmp_path / "checkpoint.pt", {"w": torch.zeros(2)})
        (tmp_path / "plain.txt").write_text("x")  # what any other new file gets
    finally:
        os.umask(old)
    want = stat.S_IMODE((tmp_path / "plain.txt").stat().st_mode)
    assert want == 0o666 & ~umask
    for name in ("summary.json", "checkpoint.pt"):
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == want, name


# ---------------------------------------------------------------------- exercise 1 names the same functions
def test_exercise_1_and_its_check_name_the_same_functions(tmp_path):
    """The stub's run stops at q_loss; the check reports td_target, conservative_penalty and q_loss."""
    from offline_rl.course.checks import ex1

    stub = ROOT / "exercises" / course.EXERCISES[0].file
    r = subprocess.run([*CLI, "exercise", "1", "--quick"], cwd=tmp_path, env=_env(), capture_output=True, text=True,
                       timeout=300)
    assert r.returncode == 1 and "still a stub: q_loss" in r.stderr, r.stdout + r.stderr
    for name in ("td_target", "conservative_penalty"):
        assert name in r.stderr
    from offline_rl.cli import load_module_from

    report = ex1.check(load_module_from(stub, "stub_ex1_names"), load_module_from(
        ROOT / "solutions" / course.EXERCISES[0].file, "solution_ex1_names")).report()
    for name in ("td_target", "conservative_penalty", "q_loss"):
        assert f"[FAIL] {name}: still a stub" in report, report


def test_a_lessons_first_cell_args_reach_its_options_and_the_command_line_wins(tmp_path):
    """Lessons 5 and 6 have `ARGS = "..."` in their first cell: every option of theirs, for a notebook user."""
    import argparse

    from offline_rl.course import lesson_args

    own = argparse.ArgumentParser(add_help=False)
    own.add_argument("--workers", type=int, default=None)
    a = lesson_args(6, argv=["--out", str(tmp_path / "a")], options=own, first_cell="--workers 1 --seed 3")
    assert a.options.workers == 1 and a.seed == 3
    b = lesson_args(6, argv=["--out", str(tmp_path / "b"), "--seed", "5"], options=own, first_cell="--seed 3")
    assert b.seed == 5 and b.options.workers is None
    for lesson in ("05_iql_adroit_pen.py", "06_which_method.py"):
        text = (Path(__file__).resolve().parents[1] / "lessons" / lesson).read_text()
        assert 'ARGS = ""' in text and "first_cell=ARGS" in text


# ---------------------------------------------------------------------- issue 29: a lesson's own options, quick folders
def test_lesson_help_lists_the_lessons_own_options_with_their_defaults(capsys):
    for number, expect in (("5", ["lesson 5's own options:", "--dataset", "--minari-path", "--preset",
                                  "IQL preset (default: tutorial)", "--workers", "--with-dt"]),
                           ("6", ["lesson 6's own options:", "--pen-from", "(default: auto)", "--workers"])):
        with pytest.raises(SystemExit) as e:
            main(["lesson", number, "--help"])
        out = capsys.readouterr().out
        assert e.value.code == 0 and all(x in out for x in expect), out
        assert "--quick" in out and "--seed SEED" in out and "(default: 0)" in out  # the common ones, with theirs
    with pytest.raises(SystemExit):
        main(["lesson", "1", "--help"])
    assert "lesson 1 has no options of its own" in capsys.readouterr().out


def test_the_help_shows_the_options_the_lesson_parses():
    """Each lesson with options of its own parses them with the function `lesson N --help` prints."""
    from offline_rl.course.lesson_options import OWN_OPTIONS

    assert set(OWN_OPTIONS) == {str(x.number) for x in course.LESSONS if x.own_options}
    for number, declare in OWN_OPTIONS.items():
        text = re.sub(r"\s+", "", course.lesson_path(course.find_lesson(number)).read_text())
        assert f"options=lesson_options.{declare.__name__}(" in text, number


def _fake_lesson(number):
    """A stand-in for a lesson file run by `offline-rl lesson`: it parses its options and claims its folder as a
    lesson does (`course.lesson_args`), then writes a summary.json saying whether it was quick."""

    def run(path, argv, what, runner=None):
        args = course.lesson_args(number, argv)
        (args.out / "summary.json").write_text(json.dumps({"lesson": number, "quick": args.quick}))
        return 0

    return run


def test_a_quick_run_goes_to_its_own_folder_and_replaces_a_full_run_only_with_overwrite(tmp_path, monkeypatch,
                                                                                          capsys):
    from offline_rl import cli

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_run_script", _fake_lesson(0))
    assert main(["lesson", "0"]) == 0
    full = tmp_path / "results" / "lesson_00" / "summary.json"
    before = full.read_text()
    assert main(["lesson", "0", "--quick"]) == 0
    assert full.read_text() == before and json.loads(before)["quick"] is False  # the full run as it was
    quick = tmp_path / "results" / "lesson_00_quick"
    assert json.loads((quick / "summary.json").read_text())["quick"] is True and (quick / "output.txt").is_file()
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:  # naming the full run's folder: refused, and said why
        course.lesson_args(0, ["--quick", "--out", "results/lesson_00"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "will not replace the full run of" in err, err
    assert "results/lesson_00_quick" in err and "--overwrite" in err and full.read_text() == before
    course.lesson_args(0, ["--quick", "--out", "results/lesson_00", "--overwrite"])
    said = capsys.readouterr().out
    assert "replacing the full run of " in said and " in results/lesson_00: deleting it first" in said, said
    assert not full.exists()
    assert course.lesson_args(0, [], quick=True).out == Path("results/lesson_00_quick")  # a notebook's QUICK = True


def test_the_book_reads_a_quick_run_when_there_is_no_full_one(tmp_path):
    assert course.lesson_results_dir(tmp_path, 1) == tmp_path / "lesson_01"
    (tmp_path / "lesson_01_quick").mkdir()
    assert course.lesson_results_dir(tmp_path, 1) == tmp_path / "lesson_01_quick"
    (tmp_path / "lesson_01").mkdir()
    assert course.lesson_results_dir(tmp_path, 1) == tmp_path / "lesson_01"


def test_ctrl_c_in_a_lesson_says_what_is_true_of_a_folder_it_just_made(tmp_path, monkeypatch, capsys):
    from offline_rl import cli

    def interrupted(path, argv, what, runner=None):
        course.lesson_args(1, argv)
        raise KeyboardInterrupt

    monkeypatch.chdir(tmp_path)
    monkeypatch.setattr(cli, "_run_script", interrupted)
    assert main(["lesson", "1", "--quick"]) == 130
    err = capsys.readouterr().err.strip()
    assert "results/lesson_01_quick holds no results, and held none before this run" in err, err
    assert "as it was" not in err
    (tmp_path / "results" / "lesson_01_quick" / "summary.json").write_text(json.dumps({"lesson": 1}))
    os.utime(tmp_path / "results" / "lesson_01_quick" / "summary.json", (time.time() - 3600,) * 2)  # an earlier run
    assert main(["lesson", "1", "--quick"]) == 130
    assert "(results/lesson_01_quick is as it was)" in capsys.readouterr().err
