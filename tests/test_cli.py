import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from offline_rl.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "offline_rl.cli", *args], capture_output=True, text=True)


def test_help_and_lessons_list():
    r = run("--help")
    assert r.returncode == 0 and "lesson" in r.stdout and "train" in r.stdout
    r = run("lessons")
    assert r.returncode == 0 and r.stderr == ""  # no gymnasium-robotics registration warnings (issue 12)
    head, rule, *lines = r.stdout.strip().splitlines()
    assert head.split()[:2] == ["step", "title"] and set(rule) <= {"-", " "}
    from offline_rl import course

    rows = {line.split()[1]: line for line in lines if line.startswith("lesson ")}
    assert list(rows) == ["0", "0b", "1", "2", "3", "3b", "4", "5", "6", "7"]  # every lesson, in order
    starts = {rows[str(lesson.number)].index(lesson.title) for lesson in course.LESSONS}
    assert starts == {head.index("title")}, starts  # one column for the titles, "0b" and "3b" included


@pytest.mark.parametrize("args,expect", [
    (["lesson", "9"], "there is no lesson 9; lessons: 0, 0b, 1, 2, 3, 3b, 4, 5, 6"),
    (["exercise", "7"], "there is no exercise 7; exercises: 1, 2, 3"),
    (["check", "0"], "there is no exercise 0"),
    (["lessons", "--bogus"], "offline-rl lessons: error: no option --bogus"),
    (["frobnicate"], "invalid choice"),
    (["trian"], "invalid choice: 'trian'; did you mean train?"),
    (["train", "bc", "--stpes", "3"], "offline-rl train: error: no option --stpes; did you mean --steps"),
    (["dataset", "info", "x", "--no-dowload"], "offline-rl dataset info: error: no option --no-dowload; did you mean "
                                               "--no-download?"),
    (["lesson", "one"], "there is no lesson one; lessons: 0, 0b, 1"),
    (["lesson", "5", "--minari-pth", "X"], "offline-rl lesson: error: no option --minari-pth; did you mean "
                                           "--minari-path?"),  # a lesson's own option: caught before it runs
    (["dataset", "collect", "Acrobot-v1", "--id", "a/b-v0"],  # no heuristic for it: said, not random instead
     "--policy mixed follows a heuristic, and there is one only for CartPole-v1, offline_rl/GridWorld-v0; for "
     "Acrobot-v1 use --policy random"),
])
def test_unknown_numbers_and_bad_flags_are_one_line_errors_with_status_2(args, expect, capsys):
    # in-process (a subprocess per case costs seconds of imports); test_train_steps_minus_5_from_the_shell
    # checks the same through a real shell
    with pytest.raises(SystemExit) as exit_info:
        main(args)
    err = capsys.readouterr().err.strip()
    assert exit_info.value.code == 2, err
    assert expect in err and len(err.splitlines()) == 1, err


def test_dataset_collect_and_info(minari_tmp, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--policy", "mixed", "--episodes", "8", "--id",
                 "test/cp-v0", "--seed", "1"]) == 0
    out = capsys.readouterr().out
    assert "collected 8 episodes" in out and "random actions" in out
    assert main(["dataset", "info", "test/cp-v0"]) == 0
    out = capsys.readouterr().out
    assert "episodes" in out and "8" in out and "Discrete(2)" in out


def test_missing_dataset_is_a_clear_error(minari_tmp):
    env = {**os.environ, "MINARI_DATASETS_PATH": str(minari_tmp)}
    r = subprocess.run([sys.executable, "-m", "offline_rl.cli", "dataset", "info", "nobody/none-v0",
                        "--no-download"], capture_output=True, text=True, env=env)
    assert r.returncode == 1
    assert "MINARI_DATASETS_PATH" in r.stderr and "Traceback" not in r.stderr


def test_train_refuses_to_overwrite_an_earlier_run(minari_tmp, tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "summary.json").write_text(json.dumps({}))
    main(["dataset", "collect", "CartPole-v1", "--episodes", "3", "--id", "test/cp2-v0"])
    with pytest.raises(SystemExit) as e:
        main(["train", "bc", "--dataset", "test/cp2-v0", "--out", str(out), "--steps", "1"])
    assert e.value.code == 2  # bad input, found before anything was loaded or written
    assert "already holds an earlier run; pass --overwrite" in capsys.readouterr().err


# ---------------------------------------------------------------------- issue 12: a CLI that forgives careless input
NUMERIC = [
    (["train", "bc", "--dataset", "x/y-v0", "--steps", "-5"], "--steps: must be >= 1, got -5"),
    (["train", "bc", "--dataset", "x/y-v0", "--steps", "0"], "--steps: must be >= 1, got 0"),
    (["train", "bc", "--dataset", "x/y-v0", "--steps", "ten"], "--steps: expected a whole number >= 1"),
    (["train", "bc", "--dataset", "x/y-v0", "--batch", "0"], "--batch: must be >= 1"),
    (["train", "bc", "--dataset", "x/y-v0", "--eval-every", "-1"], "--eval-every: must be >= 0"),
    (["train", "bc", "--dataset", "x/y-v0", "--eval-episodes", "0"], "--eval-episodes: must be >= 1"),
    (["train", "bc", "--dataset", "x/y-v0", "--final-episodes", "-1"], "--final-episodes: must be >= 0"),
    (["train", "bc", "--dataset", "x/y-v0", "--seed", "-1"], "--seed: must be >= 0"),
    (["train", "bc", "--dataset", "x/y-v0", "--log-every", "0"], "--log-every: must be >= 1"),
    (["train", "bc", "--dataset", "x/y-v0", "--checkpoint-every", "-3"], "--checkpoint-every: must be >= 0"),
    (["train", "bc", "--dataset", "x/y-v0", "--max-abs-q", "0"], "--max-abs-q: expected a number in (0, inf)"),
    (["train", "bc", "--dataset", "x/y-v0", "--max-abs-q", "nan"], "--max-abs-q: expected a number"),
    (["evaluate", "somewhere", "--episodes", "0"], "--episodes: must be >= 1"),
    (["evaluate", "somewhere", "--num-envs", "0"], "--num-envs: must be >= 1"),
    (["dataset", "collect", "CartPole-v1", "--id", "a/b-v0", "--episodes", "0"], "--episodes: must be >= 1"),
    (["dataset", "collect", "CartPole-v1", "--id", "a/b-v0", "--random-fraction", "1.5"],
     "--random-fraction: expected a number in [0, 1]"),
    (["lesson", "1", "--seed", "-2"], "--seed: must be >= 0"),
    (["lesson", "5", "--steps", "-3"], "--steps: must be >= 1, got -3"),  # the lessons' own numbers too
    (["lesson", "5", "--seeds", "0", "-1"], "--seeds: must be >= 0"),
    (["lesson", "6", "--workers", "0"], "--workers: must be >= 1, got 0"),
    (["book", "--seed", "-2"], "--seed: must be >= 0"),
]


@pytest.mark.parametrize("args,expect", NUMERIC, ids=[" ".join(a[:1] + a[-2:]) for a, _ in NUMERIC])
def test_bad_numbers_are_one_line_with_status_2_and_nothing_is_written(args, expect, tmp_path, monkeypatch,
                                                                       capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main([*args, *(["--out", "run"] if args[0] == "train" else [])])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and expect in err and len(err.splitlines()) == 1, err
    assert list(tmp_path.iterdir()) == []  # no run folder, no run.json: the same --out works next time


def test_train_steps_minus_5_from_the_shell(tmp_path):
    """The issue's exact report: a gymnasium traceback and a run.json left behind, before."""
    r = subprocess.run([sys.executable, "-m", "offline_rl.cli", "train", "cql", "--dataset", "x/y-v0", "--steps",
                        "-5", "--out", "run"], capture_output=True, text=True, cwd=tmp_path)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def _cartpole_run_once(tmp_path_factory):
    """A finished 20-step BC run on 4 CartPole episodes (seconds), made once for this module."""
    root = tmp_path_factory.mktemp("cli_run")
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(root / "minari"))
        assert main(["dataset", "collect", "CartPole-v1", "--episodes", "4", "--id", "test/cp3-v0"]) == 0
        assert main(["train", "bc", "--dataset", "test/cp3-v0", "--steps", "20", "--log-every", "10",
                     "--eval-every", "0", "--final-episodes", "2", "--checkpoint-every", "10", "--out",
                     str(root / "run")]) == 0
    return root


@pytest.fixture
def cartpole_run(_cartpole_run_once, tmp_path, monkeypatch, capsys):
    """A private copy of that run (tests may resume it), with its dataset folder in MINARI_DATASETS_PATH."""
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(_cartpole_run_once / "minari"))
    shutil.copytree(_cartpole_run_once / "run", tmp_path / "run")
    capsys.readouterr()
    return tmp_path / "run"


def test_resume_reads_the_algorithm_from_the_run_folder(cartpole_run, capsys):
    assert main(["train", "--resume", str(cartpole_run), "--steps", "30"]) == 0
    summary = json.loads((cartpole_run / "summary.json").read_text())
    assert summary["algo"] == "bc" and summary["steps"] == 30 and summary["curves"]["steps"][-1] == 30
    with pytest.raises(SystemExit) as e:  # the wrong algorithm: say what the folder holds, not a config error
        main(["train", "iql", "--resume", str(cartpole_run)])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "continues a bc run" in err and "reads the algorithm" in err
    with pytest.raises(SystemExit) as e:
        main(["train", "--resume", str(cartpole_run), "--set", "lr=1"])
    assert e.value.code == 2 and "--set cannot change a run being resumed" in capsys.readouterr().err
    assert main(["train", "bc", "--resume", str(cartpole_run), "--steps", "40"]) == 0  # naming it is fine too
    with pytest.raises(SystemExit) as e:  # fewer steps than it has done would checkpoint a wrong step count
        main(["train", "--resume", str(cartpole_run), "--steps", "25"])
    assert e.value.code == 2 and "fewer than the 40 steps" in capsys.readouterr().err


def test_lesson_keeps_what_it_printed_beside_its_results(tmp_path, monkeypatch, capsys):
    from offline_rl import cli, course

    def fake_lesson(path, argv, what, runner=None):  # what a lesson does: claim its folder, print
        course.claim_lesson_folder(Path(argv[argv.index("--out") + 1]), 1)
        print("seed 0: return 12.5")
        return 0

    monkeypatch.setattr(cli, "_run_script", fake_lesson)
    assert main(["lesson", "1", "--out", str(tmp_path / "l1")]) == 0
    assert "seed 0: return 12.5" in capsys.readouterr().out  # still on the terminal
    assert "seed 0: return 12.5" in (tmp_path / "l1" / "output.txt").read_text()


def test_interrupt_message_gives_a_resume_command_that_works(cartpole_run, monkeypatch, capsys):
    from offline_rl import training

    real_train = training.train_agents

    def interrupted(*args, **kwargs):
        real_train(*args, **{**kwargs, "progress": False})
        raise training.TrainingInterrupted(f"SIGINT at step 20: checkpoint saved to {cartpole_run}/checkpoint.pt")

    monkeypatch.setattr(training, "train_agents", interrupted)  # (what runs.fit calls)
    assert main(["train", "--resume", str(cartpole_run), "--steps", "25"]) == 130  # the copy is at step 20
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("interrupted at step 25: checkpoint saved in "), err
    assert err.endswith(f"; continue with: offline-rl train --resume {cartpole_run}"), err
    monkeypatch.setattr(training, "train_agents", real_train)
    cmd = err.split("continue with:")[1].split()
    assert cmd[:2] == ["offline-rl", "train"] and main(cmd[1:]) == 0  # exactly what the message says


def test_train_needs_an_algorithm_unless_resuming(tmp_path, capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "--dataset", "x/y-v0", "--out", str(tmp_path / "r")])
    assert e.value.code == 2 and "train needs an algorithm" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:
        main(["train", "frob", "--dataset", "x/y-v0", "--out", str(tmp_path / "r")])
    assert e.value.code == 2 and "unknown algorithm 'frob'" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def test_evaluate_checks_the_video_before_evaluating(cartpole_run, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "imageio_ffmpeg", None)  # the video extra is not installed
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(cartpole_run), "--episodes", "3", "--video", str(cartpole_run / "x.mp4")])
    err = capsys.readouterr().err
    assert e.value.code == 2 and "imageio-ffmpeg" in err and "offline-rl[video]" in err
    assert not (cartpole_run / "evaluate_3ep.json").exists()  # it stopped before the evaluation
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(cartpole_run), "--video", "x.avi"])
    assert e.value.code == 2 and "unknown video format '.avi'" in capsys.readouterr().err


def test_training_curves_of_a_cartpole_run_stay_within_0_and_500(cartpole_run):
    from offline_rl.data import OfflineDataset
    from offline_rl.runs import possible_returns

    ds = OfflineDataset.from_minari("test/cp3-v0")
    assert possible_returns(ds, 500) == (0.0, 500.0)
    assert (cartpole_run / "training_curves.png").stat().st_size > 10_000


def test_versions_do_not_import_gymnasium_robotics():
    code = ("import sys; from offline_rl.utils import versions; v = versions(); "
            "assert 'gymnasium_robotics' not in sys.modules, 'imported'; "
            "assert v['gymnasium'] and v['torch'] and v['offline_rl'], v; print(sorted(v))")
    r = subprocess.run([sys.executable, "-W", "default", "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "reward functions were updated" not in r.stderr and "Warning" not in r.stderr, r.stderr


def test_a_lesson_does_not_overwrite_a_training_run(cartpole_run, capsys):
    before = (cartpole_run / "summary.json").read_text()
    assert main(["lesson", "1", "--quick", "--out", str(cartpole_run)]) == 2
    err = capsys.readouterr().err
    assert "lesson 1 will not write into" in err and "a training run (run.json)" in err and "--overwrite" in err
    assert (cartpole_run / "summary.json").read_text() == before


def test_the_lesson_folder_rule(tmp_path, monkeypatch):
    from offline_rl.course import LESSON_MARKER, claim_lesson_folder

    monkeypatch.chdir(tmp_path)
    assert claim_lesson_folder(tmp_path / "new", 2).is_dir()  # new
    (tmp_path / "empty").mkdir()
    claim_lesson_folder(tmp_path / "empty", 2)  # empty
    own = tmp_path / "own"
    own.mkdir()
    (own / "summary.json").write_text(json.dumps({"lesson": 2}))
    (own / "old.png").write_text("x")
    claim_lesson_folder(own, 2)  # its own earlier results: reused, nothing deleted
    assert (own / "old.png").exists() and (own / LESSON_MARKER).read_text().strip() == "2"
    claim_lesson_folder(tmp_path / "new", 2)  # a crashed run left only the marker: still its own
    with pytest.raises(FileExistsError, match="holds lesson 2's results"):
        claim_lesson_folder(own, 3)  # another lesson's
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    with pytest.raises(FileExistsError, match=r"1 file\(s\) of something else \(notes.txt\)"):
        claim_lesson_folder(mine, 2)
    claim_lesson_folder(mine, 2, overwrite=True)
    assert not (mine / "notes.txt").exists()
    (tmp_path / "x.txt").write_text("x")
    with pytest.raises(FileExistsError, match="the current folder"):
        claim_lesson_folder(Path("."), 2, overwrite=True)  # never deletes the folder you are in
    assert (tmp_path / "x.txt").exists()


def test_check_reads_the_exercise_in_the_current_folder_first(tmp_path, monkeypatch, capsys):
    from offline_rl import course

    ex = course.EXERCISES[0]
    monkeypatch.chdir(tmp_path)
    (tmp_path / "exercises").mkdir()
    shutil.copyfile(course.exercise_path(ex), tmp_path / "exercises" / ex.file)  # the stub, unanswered
    assert main(["check", "1"]) == 1
    out = capsys.readouterr().out
    assert f"in exercises/{ex.file} (the copy in the current folder)" in out and "stub" in out
    (tmp_path / "exercises" / ex.file).unlink()
    assert course.learner_exercise_path(ex) == course.exercise_path(ex)


def test_progress_bar_says_there_is_no_evaluation_yet(capsys):
    sys.path.insert(0, str(Path(__file__).parent))
    from toy_agent import make_run

    from offline_rl.training import train

    agent, sampler, spec = make_run()
    train(agent, sampler, 30, log_every=10, eval_env=spec.make_env, eval_every=0, progress=True)
    err = capsys.readouterr().err  # the bar's last state (tqdm always draws it when it closes)
    assert "return=no eval yet" in err and "nan" not in err
    agent, sampler, spec = make_run()
    train(agent, sampler, 30, log_every=10, eval_env=spec.make_env, eval_every=20, eval_episodes=1, progress=True)
    err = capsys.readouterr().err
    # after the evaluation at step 20: its return, named so that it is not taken for the final evaluation
    assert re.search(r"eval@20 \(1 ep\)=\d+\.\d", err) and "nan" not in err


def test_missing_dataset_message_names_no_machine_folder():
    from offline_rl.data import _not_found_message

    msg = _not_found_message("a/b-v0", "downloading was not allowed")
    assert "a folder of Minari datasets" in msg and "shared" not in msg and "a/b-v0/data/main_data.hdf5" in msg


# ---------------------------------------------------------------------- issue 29: small things
def test_evaluate_says_the_episodes_real_lengths(cartpole_run, capsys):
    from offline_rl.cli import episode_lengths

    assert episode_lengths([500, 500], 500) == "of 500 steps (the cap)"
    assert episode_lengths([62, 91, 73], 500) == "of 62-91 steps (75.3 on average; the cap is 500)"
    assert episode_lengths([40, 40], 500) == "of 40 steps (the cap is 500)"
    assert main(["evaluate", str(cartpole_run), "--episodes", "4", "--num-envs", "2"]) == 0
    line = capsys.readouterr().out.strip().splitlines()[-1]
    lengths = [int(r) for r in json.loads((cartpole_run / "evaluate_4ep.json").read_text())["returns"]]  # 1 a step
    assert f"over 4 episodes {episode_lengths(lengths, 500)};" in line, (line, lengths)


def test_the_episode_filter_line_comes_with_one_seed_as_with_several(minari_tmp, tmp_path, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "60", "--id", "test/cp60-v0"]) == 0
    common = ["train", "bc", "--dataset", "test/cp60-v0", "--set", "top_fraction=0.25", "--steps", "2",
              "--log-every", "1", "--eval-every", "0", "--final-episodes", "0"]
    for extra, run_json in ((["--out", str(tmp_path / "one")], tmp_path / "one" / "run.json"),
                            (["--seeds", "0,1", "--out", str(tmp_path / "two")],
                             tmp_path / "two" / "seed_0" / "run.json")):
        capsys.readouterr()
        assert main([*common, *extra]) == 0
        kept = json.loads(run_json.read_text())["episode_filter"]
        line = f"keeping the best 0.25 of the episodes by return: {kept['episodes_kept']} of 60 episodes"
        assert capsys.readouterr().out.count(line) == 1, extra


def test_resume_honours_minari_path_and_run_json_names_the_folder_used(minari_tmp, tmp_path, monkeypatch, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "3", "--id", "test/cpm-v0"]) == 0
    run = tmp_path / "run"
    assert main(["train", "bc", "--dataset", "test/cpm-v0", "--steps", "4", "--log-every", "2", "--eval-every", "0",
                 "--final-episodes", "0", "--out", str(run)]) == 0
    assert json.loads((run / "run.json").read_text())["args"]["minari_path"] == str(minari_tmp)  # from the variable
    moved = tmp_path / "moved"
    minari_tmp.rename(moved)  # a new shell, the data elsewhere
    monkeypatch.delenv("MINARI_DATASETS_PATH")
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["train", "--resume", str(run), "--steps", "6"])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and "pass --minari-path DIR" in err, err
    assert main(["train", "--resume", str(run), "--steps", "6", "--minari-path", str(moved)]) == 0
    record = json.loads((run / "run.json").read_text())["args"]
    assert record["minari_path"] == str(moved) and json.loads((run / "summary.json").read_text())["steps"] == 6
