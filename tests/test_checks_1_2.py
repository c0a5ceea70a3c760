"""`offline-rl check 1` and `2`: the untouched stubs fail with a helpful message, the solutions pass,
and a plausible wrong answer is caught."""

import os
import subprocess
import sys
import types
from pathlib import Path

import pytest
import torch

ROOT = Path(__file__).resolve().parent.parent
NAMES = {1: "ex1_naive_vs_conservative.py", 2: "ex2_cql_alpha_sweep.py"}


def _check(number, *extra):
    env = {**os.environ, "OFFLINE_RL_THREADS": "1", "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, "-m", "offline_rl.cli", "check", str(number), *extra], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=300)


@pytest.mark.parametrize("number", [1, 2])
def test_untouched_stub_fails_with_a_helpful_message(number):
    proc = _check(number)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "NotImplementedError" in proc.stdout and "YOUR CODE HERE" in proc.stdout


@pytest.mark.parametrize("number", [1, 2])
def test_solution_copied_over_the_exercise_passes(number):
    proc = _check(number, "--file", str(ROOT / "solutions" / NAMES[number]))
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "Your answer holds." in proc.stdout


def _load(path, name):
    from offline_rl.cli import load_module_from

    return load_module_from(path, name)


def test_check1_catches_a_penalty_that_averages_over_actions():
    from offline_rl.course.checks import ex1

    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_t")
    wrong = types.ModuleType("wrong")
    wrong.__dict__.update({k: getattr(solution, k) for k in dir(solution) if not k.startswith("__")})
    wrong.conservative_penalty = lambda q_all, actions: (torch.logsumexp(q_all, -1) - q_all.mean(-1)).mean()
    result = ex1.check(wrong, solution)
    assert not result.ok
    assert any(name == "conservative_penalty" and not ok for name, ok, _ in result.items)


def test_check2_catches_a_u_shape_that_ignores_the_ends():
    from offline_rl.course.checks import ex2

    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_t")
    wrong = types.ModuleType("wrong")
    wrong.__dict__.update({k: getattr(solution, k) for k in dir(solution) if not k.startswith("__")})

    def u_shape(alphas, returns):
        out = solution.u_shape(alphas, returns)
        return {**out, "is_u": True}

    def sweep(*args, **kwargs):
        raise NotImplementedError

    wrong.u_shape, wrong.sweep = u_shape, sweep
    result = ex2.check(wrong, solution)
    assert not result.ok
    assert any(name == "u_shape" and not ok for name, ok, _ in result.items)
