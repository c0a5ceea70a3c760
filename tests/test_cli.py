import json
import os
import subprocess
import sys

import pytest

from offline_rl.cli import main


def run(*args):
    return subprocess.run([sys.executable, "-m", "offline_rl.cli", *args], capture_output=True, text=True)


def test_help_and_lessons_list():
    r = run("--help")
    assert r.returncode == 0 and "lesson" in r.stdout and "train" in r.stdout
    r = run("lessons")
    assert r.returncode == 0
    lines = r.stdout.strip().splitlines()
    assert [line.split()[0] for line in lines] == [str(n) for n in range(7)]


@pytest.mark.parametrize("args,expect", [
    (["lesson", "9"], "there is no lesson 9; lessons: 0, 1, 2, 3, 4, 5"),
    (["exercise", "7"], "there is no exercise 7; exercises: 1, 2, 3"),
    (["check", "0"], "there is no exercise 0"),
    (["lessons", "--bogus"], "unrecognized arguments: --bogus"),
    (["frobnicate"], "invalid choice"),
    (["lesson", "one"], "invalid int value"),
])
def test_unknown_numbers_and_bad_flags_are_one_line_errors_with_status_2(args, expect):
    r = run(*args)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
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
    assert e.value.code == 1
    assert "already holds an earlier run; pass --overwrite" in capsys.readouterr().err
