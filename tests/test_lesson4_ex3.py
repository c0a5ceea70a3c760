"""Lesson 4 (--quick) runs and reports measured claims; exercise 3's check fails the stub and passes the
solution; the check's curve test tells a dial with a ceiling from a flat or still-climbing one."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from offline_rl.course.checks import ex3

ROOT = Path(__file__).resolve().parent.parent
ENV = {**os.environ, "OFFLINE_RL_THREADS": "1"}


def _run(*argv, timeout=240):
    return subprocess.run([sys.executable, *argv], cwd=ROOT, env=ENV, capture_output=True, text=True,
                          timeout=timeout)


def test_lesson4_quick_writes_measured_claims(tmp_path):
    out = tmp_path / "l4"
    p = _run("lessons/04_decision_transformer.py", "--quick", "--out", str(out))
    assert p.returncode == 0, p.stderr[-3000:]
    s = json.loads((out / "summary.json").read_text())
    assert s["lesson"] == 4 and s["quick"] is True
    assert set(s["claims"]) == {"data_is_mixed", "loss_falls", "higher_target_higher_return", "ceiling_at_data_best"}
    assert all(isinstance(v, bool) for v in s["claims"].values())
    per_seed = s["numbers"]["achieved_return_mean_per_seed"]
    assert set(per_seed) == {"low", "medium", "high", "beyond (2x best)"}
    assert all(len(v) == 3 for v in per_seed.values())  # every claim is measured over 3 seeds
    # The claim is computed from the numbers it reports, not typed in.
    m = {k: np.mean(v) for k, v in per_seed.items()}
    rises = m["low"] < m["medium"] < m["high"] and all(h > lo for h, lo in zip(per_seed["high"], per_seed["low"]))
    assert s["claims"]["higher_target_higher_return"] == rises
    for f in s["figures"]:
        assert Path(f).exists() and Path(f).stat().st_size > 1000


def test_check3_fails_on_the_stub_and_passes_the_solution():
    p = _run("-m", "offline_rl.cli", "check", "3")
    assert p.returncode == 1, p.stdout + p.stderr
    assert "NotImplementedError" in p.stdout and "YOUR CODE HERE" in p.stdout
    p = _run("-m", "offline_rl.cli", "check", "3", "--file", "solutions/ex3_return_dial.py")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Your answer holds." in p.stdout and "Spearman" in p.stdout


def test_exercise_script_explains_what_to_fill_in(tmp_path):
    p = _run("exercises/ex3_return_dial.py", "--quick", "--out", str(tmp_path / "ex3"), timeout=60)
    assert p.returncode != 0
    assert "not written yet" in p.stderr


def _curve(means, n=10, noise=30.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(np.asarray(means, dtype=float)[:, None] + rng.normal(0, noise, (len(means), n)), 0, 500)


TARGETS = [25, 50, 100, 200, 300, 400, 500, 750, 1000]


def test_dial_curve_check_accepts_a_rise_with_a_ceiling():
    items = ex3.evaluate_dial(TARGETS, _curve([25, 50, 95, 190, 280, 350, 400, 400, 395]), best=500)
    assert all(ok for _, ok, _ in items), items


def test_dial_curve_check_rejects_a_flat_dial():
    flat = ex3.evaluate_dial(TARGETS, _curve([300] * 9, noise=60.0), best=500)
    assert not flat[0][1], flat


def test_dial_curve_check_rejects_a_dial_that_keeps_climbing():
    # A dial that kept paying for requests beyond the data (here, up to a higher cap) fails the ceiling.
    items = ex3.evaluate_dial(TARGETS, _curve([25, 50, 95, 150, 200, 250, 300, 450, 500]), best=500)
    assert items[0][1] and not items[1][1], items


@pytest.mark.parametrize("x,y,rho", [([1, 2, 3, 4], [10, 20, 30, 40], 1.0), ([1, 2, 3, 4], [4, 3, 2, 1], -1.0),
                                     ([1, 2, 3], [5, 5, 5], float("nan"))])
def test_spearman(x, y, rho):
    got = ex3.spearman(np.array(x), np.array(y))
    assert (np.isnan(got) and np.isnan(rho)) or got == pytest.approx(rho)
