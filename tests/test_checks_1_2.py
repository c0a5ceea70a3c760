"""`offline-rl check 1` and `2`: the untouched stubs fail with a helpful message, the solutions pass,
and a plausible wrong answer is caught."""

import json
import os
import shutil
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
NAMES = {1: "ex1_naive_vs_conservative.py", 2: "ex2_cql_alpha_sweep.py"}
RECORD = ROOT / "bench" / "results" / "ex2_sweep.json"


def _check(number, *extra, cwd=ROOT):
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "offline_rl.cli", "check", str(number), *extra], cwd=cwd, env=env,
                          capture_output=True, text=True, timeout=600)


def test_untouched_stub_fails_with_a_helpful_message(tmp_path):
    """Through the CLI, as a learner runs it (exercise 1; exercise 2's stub is checked in-process below)."""
    proc = _check(1, "--file", str(ROOT / "exercises" / NAMES[1]), cwd=tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "NotImplementedError" in proc.stdout and "YOUR CODE HERE" in proc.stdout


def test_untouched_stub_2_fails_with_a_helpful_message():
    from offline_rl.course.checks import ex2

    result = ex2.check(_load(ROOT / "exercises" / NAMES[2], "stub_ex2"), _load(ROOT / "solutions" / NAMES[2], "sol_2s"))
    assert not result.ok
    assert "NotImplementedError" in result.report() and "YOUR CODE HERE" in result.report()


def test_solution_1_passes():
    """In-process (the CLI path is the stub test's): the solution's own functions and runs pass its check."""
    from offline_rl.course.checks import ex1

    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_p")
    result = ex1.check(solution, solution)
    assert result.ok, result.report()
    assert "Your answer holds." in result.report()


def test_solution_2_with_its_full_sweep_passes(tmp_path, monkeypatch):
    """The check reads the learner's full sweep from results/exercise_02/sweep.json where it runs; the
    solution's full sweep is its record in bench/results (35 runs: too long for a test to redo)."""
    from offline_rl.course.checks import ex2

    (tmp_path / "results" / "exercise_02").mkdir(parents=True)
    shutil.copy(RECORD, tmp_path / "results" / "exercise_02" / "sweep.json")
    monkeypatch.chdir(tmp_path)
    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_p")
    result = ex2.check(solution, solution)
    assert result.ok, result.report()
    assert "U-shape verdict is the record's" in result.report()


def _load(path, name):
    from offline_rl.cli import load_module_from

    return load_module_from(path, name)


def _copy_of(solution):
    wrong = types.ModuleType("wrong")
    wrong.__dict__.update({k: getattr(solution, k) for k in dir(solution) if not k.startswith("__")})
    return wrong


def test_check1_catches_a_penalty_that_averages_over_actions():
    from offline_rl.course.checks import ex1

    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_t")
    wrong = _copy_of(solution)
    wrong.conservative_penalty = lambda q_all, actions: (torch.logsumexp(q_all, -1) - q_all.mean(-1)).mean()
    result = ex1.check(wrong, solution)
    assert not result.ok
    assert any(name == "conservative_penalty" and not ok for name, ok, _ in result.items)


def test_exercise_1_runs_differ_only_by_alpha():
    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_d")
    exercise = _load(ROOT / "exercises" / NAMES[1], "ex_ex1_d")
    assert solution.NAIVE == {"alpha": 0.0} and solution.CONSERVATIVE == {"alpha": 1.0}
    assert solution.SHARED == exercise.SHARED and solution.SHARED["target_network"] is True


@pytest.mark.parametrize("mistake", ["always a U", "a mean instead of paired gaps"])
def test_check2_catches_a_wrong_u_shape(mistake):
    from offline_rl.course.checks import ex2

    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_t")
    wrong = _copy_of(solution)
    if mistake == "always a U":
        wrong.u_shape = lambda alphas, returns: {**solution.u_shape(alphas, returns), "is_u": True}
    else:  # compares the ends' seed means with the best's, ignoring the spread of the gaps
        def u_shape(alphas, returns):
            out = solution.u_shape(alphas, returns)
            m = np.asarray(returns).mean(0)
            i = int(np.argmax(m))
            return {**out, "is_u": bool(0 < i < len(m) - 1 and m[i] > max(m[0], m[-1]))}

        wrong.u_shape = u_shape

    def must_not_run(*args, **kwargs):
        raise AssertionError("the check must stop at u_shape")

    wrong.train_and_evaluate = must_not_run
    result = ex2.check(wrong, solution)
    assert not result.ok
    assert any(name == "u_shape" and not ok for name, ok, _ in result.items)


def test_check2_full_sweep_part_fails_without_a_sweep_or_with_a_quick_or_flat_one(tmp_path, monkeypatch):
    from offline_rl.course.checks import ex2

    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_f")
    monkeypatch.chdir(tmp_path)
    items = []
    ex2._check_full_sweep(items, solution)
    assert not items[-1][1] and "offline-rl exercise 2" in items[-1][2]
    record = json.loads(RECORD.read_text())
    sweep = tmp_path / "results" / "exercise_02" / "sweep.json"
    sweep.parent.mkdir(parents=True)
    sweep.write_text(json.dumps({**record, "steps": 400, "quick": True}))
    items = []
    ex2._check_full_sweep(items, solution)
    assert not items[-1][1] and "steps" in items[-1][2]
    flat = np.full_like(np.asarray(record["return"], dtype=float), 100.0)
    sweep.write_text(json.dumps({**record, "return": flat.tolist()}))
    items = []
    ex2._check_full_sweep(items, solution)
    assert [ok for _, ok, _ in items] == [False, record["u_shape"]["is_u"] is False]  # matches the record: no
    verdict = not record["u_shape"]["is_u"]  # a sweep whose U-shape verdict is the record's opposite
    table = ex2._U if verdict else flat
    sweep.write_text(json.dumps({**record, "return": np.asarray(table, dtype=float).tolist()}))
    items = []
    ex2._check_full_sweep(items, solution)
    assert [ok for _, ok, _ in items] == [False, False]  # neither the numbers nor the verdict are the record's
