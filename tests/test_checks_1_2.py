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
    from offline_rl.course.exercise_runs import ex1 as experiment

    assert experiment.NAIVE == {"alpha": 0.0} and experiment.CONSERVATIVE == {"alpha": 1.0}
    assert experiment.SHARED["target_network"] is True and "alpha" not in experiment.SHARED


def _td_no_detach(q_next, rewards, terminations, gamma):
    return rewards + gamma * (1.0 - terminations) * q_next.max(dim=-1).values


def _td_no_terminal(q_next, rewards, terminations, gamma):
    return (rewards + gamma * q_next.max(dim=-1).values).detach()


def _td_max_over_the_batch(q_next, rewards, terminations, gamma):
    return (rewards + gamma * (1.0 - terminations) * q_next.max(dim=0).values).detach()


def _penalty_over_the_batch(q_all, actions):
    q_data = q_all.gather(1, actions.long().view(-1, 1)).squeeze(1)
    return (torch.logsumexp(q_all, dim=0) - q_data).mean()


def _loss_with_the_max(solution):
    def q_loss(q_all, q_next, batch, gamma=0.99, alpha=0.0):
        y = solution.td_target(q_next, batch.rewards, batch.terminations, gamma)
        return (q_all.max(1).values - y).pow(2).mean() + alpha * solution.conservative_penalty(q_all, batch.actions)

    return q_loss


# each planted mistake: (the function replaced, its wrong version, what the message of that function must say)
EX1_MISTAKES = {
    "no detach": ("td_target", lambda s: _td_no_detach,
                  ["y carries a gradient: compute it under torch.no_grad() or .detach() it"]),
    "no (1 - terminal)": ("td_target", lambda s: _td_no_terminal,
                          ["element 1 is terminal: its target is the reward alone",
                           "rewards [1.0, 0.5, 2.0], terminal flags [0.0, 1.0, 0.0]"]),
    "max_a Q in q_loss": ("q_loss", _loss_with_the_max,
                          ["this equals the loss with max_a Q(s, a): use the data's action"]),
    "logsumexp(dim=0)": ("conservative_penalty", lambda s: _penalty_over_the_batch,
                         ["the logsumexp runs over the batch (dim=0)", "dim=1 of q_all (B, A)"]),
    "max over dim 0 (a shape error)": ("td_target", lambda s: _td_max_over_the_batch,
                                       ["raised RuntimeError", "q_next (3, 2), rewards (3,), terminations (3,)",
                                        "dim=1 of q_next (B, A)"]),
}


@pytest.mark.parametrize("mistake", list(EX1_MISTAKES))
def test_check1_names_each_planted_mistake(mistake):
    """A copy of the solution with one mistake planted: the check fails, and the message of that function names the
    mistake; training is not reached."""
    from offline_rl.course.checks import ex1

    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_m")
    name, wrong_of, phrases = EX1_MISTAKES[mistake]
    wrong = _copy_of(solution)
    setattr(wrong, name, wrong_of(solution))
    result = ex1.check(wrong, solution)
    assert not result.ok
    failed = {n: why for n, ok, why in result.items if not ok}
    assert name in failed, result.report()
    for phrase in phrases:
        assert phrase in failed[name], failed[name]
    assert failed["training"] == "not run: fix the functions above first"


def test_check1_describes_its_random_batch_when_only_it_fails():
    """A penalty right on the 2 x 2 hand batch but wrong elsewhere: the message says what the random batch was."""
    from offline_rl.course.checks import ex1

    solution = _load(ROOT / "solutions" / NAMES[1], "sol_ex1_r")
    wrong = _copy_of(solution)

    def penalty_for_two_actions(q_all, actions):  # right for A = 2 only: Q(s, 0) + Q(s, 1) - ... is not logsumexp
        q_data = q_all.gather(1, actions.long().view(-1, 1)).squeeze(1)
        return (torch.logaddexp(q_all[:, 0], q_all[:, 1]) - q_data).mean()

    wrong.conservative_penalty = penalty_for_two_actions
    result = ex1.check(wrong, solution)
    why = next(why for n, ok, why in result.items if n == "conservative_penalty")
    assert "right on the 2 x 2 hand batch" in why and "B=32 states, A=3 actions" in why, why


@pytest.mark.parametrize("mistake,phrase", [("always a U", "is an end of the sweep: a U's peak lies inside it"),
                                            ("a mean instead of paired gaps", "the left end's gap")])
def test_check2_catches_a_wrong_u_shape(mistake, phrase):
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
    assert any(name == "u_shape" and not ok and phrase in why for name, ok, why in result.items), result.report()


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


def _index_for_the_alpha(solution):
    def u_shape(alphas, returns):
        out = solution.u_shape(alphas, returns)
        return {**out, "best_alpha": float(np.argmax(np.asarray(returns).mean(0)))}

    return u_shape


def _mean_over_alphas(solution):
    def u_shape(alphas, returns):
        out = solution.u_shape(alphas, returns)
        return {**out, "best_alpha": float(alphas[int(np.argmax(np.asarray(returns).mean(1)))])}

    return u_shape


def _spread_with_ddof_1(solution):
    def u_shape(alphas, returns):
        returns = np.asarray(returns, dtype=float)
        out = solution.u_shape(alphas, returns)
        i = int(np.argmax(returns.mean(0)))
        return {**out, "left_spread": float((returns[:, i] - returns[:, 0]).std(ddof=1))}

    return u_shape


def _gaps_of_the_wrong_sign(solution):
    def u_shape(alphas, returns):
        out = solution.u_shape(alphas, returns)
        return {**out, "left_gap": -out["left_gap"], "right_gap": -out["right_gap"]}

    return u_shape


U_SHAPE_MISTAKES = {"the index of the best alpha": (_index_for_the_alpha, "not the alpha itself"),
                    "the mean over the alphas": (_mean_over_alphas, "the seed mean is axis 0"),
                    "std with ddof=1": (_spread_with_ddof_1, "numpy's default std (ddof=0)"),
                    "gaps of the wrong sign": (_gaps_of_the_wrong_sign, "the gap has the wrong sign")}


@pytest.mark.parametrize("mistake", list(U_SHAPE_MISTAKES))
def test_check2_names_each_planted_u_shape_mistake(mistake):
    from offline_rl.course.checks import ex2

    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_u")
    wrong_of, phrase = U_SHAPE_MISTAKES[mistake]
    wrong = _copy_of(solution)
    wrong.u_shape = wrong_of(solution)
    result = ex2.check(wrong, solution)
    why = next(why for name, ok, why in result.items if name == "u_shape")
    assert not result.ok and phrase in why, why


@pytest.mark.parametrize("mistake,phrase", [("alpha not passed", "cql_alpha=alpha is not passed"),
                                            ("no CQL settings", "the CQL settings (**CQL: target_tau 0.1)")])
def test_check2_names_a_planted_run_mistake(mistake, phrase):
    """train_and_evaluate with one likely mistake: the check reruns the likely mistakes and names the one it matches."""
    from offline_rl.course import cartpole
    from offline_rl.course.checks import ex2
    from offline_rl.course.exercise_runs.ex2 import CQL, DATA

    solution = _load(ROOT / "solutions" / NAMES[2], "sol_ex2_r")
    wrong = _copy_of(solution)

    def train_and_evaluate(alpha, seed=0, steps=3000, batch_size=256, eval_episodes=10):
        settings = dict(CQL) if mistake == "alpha not passed" else {"cql_alpha": alpha}  # one of the two forgotten
        r = cartpole.run("cql", cartpole.dataset(seed=seed, **DATA), steps, seed=seed, batch_size=batch_size,
                         eval_episodes=eval_episodes, **settings)
        return {"return": r.final_return, "q_max": r.peak("q_max")}

    wrong.train_and_evaluate = train_and_evaluate
    items = []
    ex2._check_small_runs(items, wrong, solution)
    assert len(items) == 1 and not items[0][1] and phrase in items[0][2], items



def test_exercise_2_stub_stops_before_the_sweep_starts_its_workers(tmp_path, monkeypatch):
    """Run as `offline-rl exercise 2 --quick` runs it (in this process): the stub's NotImplementedError comes from the
    experiment's first call, not from 21 worker processes that each fail."""
    import runpy

    from offline_rl import parallel

    def no_workers(*args, **kwargs):
        raise AssertionError("the sweep started before the stub was found")

    monkeypatch.setattr(parallel, "run_parallel", no_workers)
    monkeypatch.setattr("offline_rl.course.exercise_runs.ex2.run_parallel", no_workers)
    monkeypatch.setattr(sys, "argv", [NAMES[2], "--quick", "--out", str(tmp_path / "ex2")])
    with pytest.raises(NotImplementedError, match="train_and_evaluate"):
        runpy.run_path(str(ROOT / "exercises" / NAMES[2]), run_name="__main__")


def test_exercise2_offline_pick_is_the_least_conservative_alpha_whose_q_stays_possible():
    from offline_rl.course.exercise_runs.ex2 import offline_pick

    alphas = [0.0, 1.0, 10.0]
    q_max = np.array([[900.0, 80.0, 40.0], [700.0, 130.0, 45.0]])  # mean 800, 105, 42.5: only alpha 10 stays <= 100
    returns = np.array([[100.0, 400.0, 50.0], [300.0, 200.0, 60.0]])
    pick = offline_pick(alphas, returns, q_max)
    assert pick["alpha"] == 10.0 and pick["returns"] == [50.0, 60.0]
    assert pick["regret_per_seed"] == [350.0, 240.0] and pick["online_best_alpha"] == 1.0
    # none within the bound: the most conservative alpha
    assert offline_pick(alphas, returns, q_max * 100)["alpha"] == 10.0
