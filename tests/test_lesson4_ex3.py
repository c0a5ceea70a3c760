"""Lesson 4 (--quick) runs, shows its code and reports measured claims; exercise 3's part checks fail on the
stub and on each deliberately wrong answer with the named message, and pass with the solution; the whole check
fails the stub and passes the solution end to end; the curve test tells a dial with a ceiling from a flat or
still-climbing one; the exercise's plumbing really runs the learner's parts."""

from __future__ import annotations

import json
import os
import runpy
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from offline_rl.cli import load_module_from
from offline_rl.course import dt_exercise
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
    assert set(s["claims"]) == {"data_is_mixed", "loss_falls", "heldout_loss_above_noise_floor",
                                "last_model_worse_on_fresh_episodes", "higher_target_higher_return",
                                "last_model_higher_target_higher_return", "ceiling_below_data_best",
                                "no_gain_beyond_best"}
    n = s["numbers"]  # the held-out measurement, per seed; the floor between 0.5 nats and log 2
    assert all(0.5 < f < np.log(2) for f in n["loss_floor_heldout_episodes"].values())
    seeds = set(n["loss_floor_heldout_episodes"])
    assert all(set(v) == seeds for v in n["losses"].values())
    # the model kept is the one of the lowest held-out loss: its step is where the logged curve is lowest, and
    # its held-out loss, measured again after restoring its weights, is that lowest value
    for seed, curve in n["heldout_curves"].items():
        low = min(curve["heldout_loss_action"])
        assert n["budget_steps_lowest_heldout_loss"][seed] == curve["steps"][curve["heldout_loss_action"].index(low)]
        assert abs(n["losses"]["heldout_kept"][seed] - low) < 1e-5
    assert s["claims"]["heldout_loss_above_noise_floor"] == all(
        n["losses"]["heldout_kept"][k] >= n["loss_floor_heldout_episodes"][k] for k in seeds)
    assert all(isinstance(v, bool) for v in s["claims"].values())
    assert set(s["verdicts"].values()) <= {"holds", "fails", "not resolved"}
    per_seed = s["numbers"]["achieved_return_mean_per_seed"]
    low, med, high, beyond = "low", "medium", "high (the data's best)", "beyond (2x best)"
    assert set(per_seed) == {low, med, high, beyond}
    assert all(len(v) == 3 for v in per_seed.values())  # every claim is measured over 3 seeds
    # The claims are computed from the numbers they report, not typed in.
    m = {k: np.mean(v) for k, v in per_seed.items()}
    rises = m[low] < m[med] < m[high] and all(h > lo for h, lo in zip(per_seed[high], per_seed[low]))
    assert s["claims"]["higher_target_higher_return"] == rises
    best = s["numbers"]["data_best_trained_on"]
    assert max(best.values()) < 500  # the ceiling can fail: the data's best is below CartPole's cap
    # the ceiling is decided on a model whose dial rises (a flat dial stays under the best trivially), per seed
    # with two standard errors over that model's episodes
    dial = n["ceiling_decided_on"]
    rises_last = s["claims"]["last_model_higher_target_higher_return"]
    assert dial == ("last" if rises_last else "kept" if s["claims"]["higher_target_higher_return"] else None)
    if dial is not None:
        eps = np.array(n["last_model_achieved_episode_returns" if dial == "last" else "achieved_episode_returns"]
                       [beyond], dtype=np.float64)
        top, two_se = eps.mean(1), 2 * eps.std(1, ddof=1) / np.sqrt(eps.shape[1])
        bests = np.array(list(best.values()))
        expected = ("fails" if (top - two_se > bests).any() else "holds" if (top + two_se < bests).all()
                    else "not resolved")
        assert s["verdicts"]["ceiling_below_data_best"] == expected
    # It shows the code it runs.
    for name in ("DecisionTransformer.forward", "action_loss", "TrajectorySampler.window", "next_return_to_go"):
        assert f"# {name}: offline_rl/algos/decision_transformer.py, lines" in p.stdout
    for f in s["figures"]:  # named relative to the summary's folder
        assert (out / f).exists() and (out / f).stat().st_size > 1000


def test_lesson4_box_names_tests_that_exist():
    """Every test the box of lesson 4 names beside a bug of the episode's sketch is a test of the DT's file."""
    import re

    box = (ROOT / "lessons" / "04_decision_transformer.py").read_text().split("# %%\n")[0]
    named = set(re.findall(r"`(test_\w+)`", box))
    defined = set(re.findall(r"^def (test_\w+)\(", (ROOT / "tests" / "test_decision_transformer.py").read_text(), re.M))
    assert len(named) >= 8 and named <= defined, named - defined
    for bug in ("TransformerDecoder", "pred[:, :-1]", "within the window", "constant", "zero batches"):
        assert bug in box, bug


def test_check3_fails_on_the_stub_and_passes_the_solution():
    # The stub in this process (it fails before any training); the solution end to end through the CLI.
    result = ex3.check(STUB)
    text = result.report()
    assert not result.ok, text
    assert text.count("still a stub (raises NotImplementedError)") == 4 and "YOUR CODE HERE" in text
    assert "0 of 4 parts hold" in text  # progress, part by part
    p = _run("-m", "offline_rl.cli", "check", "3", "--file", "solutions/ex3_return_dial.py")
    assert p.returncode == 0, p.stdout[-3000:] + p.stderr[-3000:]
    assert "Your answer holds." in p.stdout and "Spearman" in p.stdout
    assert p.stdout.count("[ok] part ") == 4
    assert "[ok] achieved stays at or below the data's best" in p.stdout and "cap 500" in p.stdout


@pytest.mark.parametrize("mask,message", [("the stub", "still a stub"),
                                          ("may also see the next one", "may also see the next one"),
                                          ("may not see itself", "may not see itself"),
                                          ("transposed", "transposed")])
def test_check3_stops_before_training_on_a_wrong_mask(mask, message):
    """The solution with only its mask replaced: 3 of 4 parts hold, the mask's item names the mistake, no dial."""
    from types import SimpleNamespace

    wrong = STUB.causal_mask if mask == "the stub" else PART4_WRONG[mask]
    learner = SimpleNamespace(**{name: getattr(SOLUTION, name) for name in dt_exercise.PART_NAMES})
    learner.causal_mask = wrong
    result = ex3.check(learner)
    assert not result.ok
    text = result.report()
    assert "3 of 4 parts hold" in text and text.count("[ok] part ") == 3, text
    mask_line = next(line for line in text.splitlines() if "(causal_mask)" in line)
    assert message in mask_line, mask_line


# ---------------------------------------------------------------------- the four parts, one by one
SOLUTION = load_module_from(ROOT / "solutions" / "ex3_return_dial.py", "ex3_solution_for_tests")
STUB = load_module_from(ROOT / "exercises" / "ex3_return_dial.py", "ex3_stub_for_tests")


def _suffix(r):
    return r.flip(0).cumsum(0).flip(0)


PART1_WRONG = {
    "summed within the window": lambda r, s, n: _suffix(r[s:s + n]),
    "left out r_t itself": lambda r, s, n: (_suffix(r) - r)[s:s + n],
    "the return so far": lambda r, s, n: r.cumsum(0)[s:s + n],
}
PART2_WRONG = {
    "pred[:, :-1] vs actions[:, 1:]": lambda tl, a, m: F.cross_entropy(tl[:, 1::3][:, :-1][m[:, 1:]],
                                                                       a[:, 1:][m[:, 1:]]),
    "the action tokens": lambda tl, a, m: F.cross_entropy(tl[:, 2::3][m], a[m]),
    "the return tokens": lambda tl, a, m: F.cross_entropy(tl[:, 0::3][m], a[m]),
    "padded steps (mask False) are counted": lambda tl, a, m: F.cross_entropy(tl[:, 1::3].flatten(0, 1), a.flatten()),
    "no gradient": lambda tl, a, m: F.cross_entropy(tl[:, 1::3][m], a[m]).detach(),
}
PART3_WRONG = {
    "stays constant": lambda R, r, d, g: R,
    "added the reward": lambda R, r, d, g: torch.where(d, torch.full_like(R, g), R + r),
    "must start again at target_return": lambda R, r, d, g: R - r,
    "not at 0": lambda R, r, d, g: torch.where(d, torch.zeros_like(R), R - r),
}
PART4_WRONG = {  # each message names the mistake
    "may also see the next one": lambda n: torch.ones(n, n, dtype=torch.bool).tril(1),  # off by one, up
    "may not see itself": lambda n: torch.ones(n, n, dtype=torch.bool).tril(-1),  # off by one, down
    "transposed": lambda n: torch.ones(n, n, dtype=torch.bool).triu(),
    "no mask at all": lambda n: torch.ones(n, n, dtype=torch.bool),
    "return a bool tensor": lambda n: torch.zeros(n, n).masked_fill(torch.ones(n, n).triu(1).bool(), -torch.inf),
}
CHECKS = {1: (ex3.check_part1, "window_returns_to_go", PART1_WRONG), 2: (ex3.check_part2, "action_loss", PART2_WRONG),
          3: (ex3.check_part3, "next_return_to_go", PART3_WRONG), 4: (ex3.check_part4, "causal_mask", PART4_WRONG)}


@pytest.mark.parametrize("part", [1, 2, 3, 4])
def test_part_check_passes_the_solution_and_fails_the_stub(part):
    check, name, _ = CHECKS[part]
    _, ok, why = check(getattr(SOLUTION, name))
    assert ok, why
    _, ok, why = check(getattr(STUB, name))
    assert not ok and "still a stub" in why and name in why
    _, ok, why = check(None)
    assert not ok and "missing" in why


@pytest.mark.parametrize("part,mistake", [(p, k) for p, (_, _, wrong) in CHECKS.items() for k in wrong])
def test_part_check_names_the_mistake(part, mistake):
    check, _, wrong = CHECKS[part]
    _, ok, why = check(wrong[mistake])
    assert not ok and mistake in why, why


def test_part1_message_points_at_the_step():
    _, ok, why = ex3.check_part1(PART1_WRONG["summed within the window"])
    assert not ok and "your RTG at t=2 is 10, expected 13: summed within the window?" in why


def test_plumbing_runs_the_learners_parts():
    """The exercise's training and acting really use the learner's functions (a wrong part changes them)."""
    from offline_rl.algos import decision_transformer as dt
    from offline_rl.course import cartpole

    data = cartpole.mixed_quality_dataset(2, (1.0, 0.5), seed=0)
    right = dt_exercise.learner_rtg_table(data, 5, SOLUTION.window_returns_to_go)
    sampler = dt.TrajectorySampler(data, 5, 8, 1.0, max_timestep=500)
    torch.testing.assert_close(right, sampler.window(torch.arange(len(data))).returns_to_go)
    wrong = dt_exercise.learner_rtg_table(data, 5, PART1_WRONG["summed within the window"])
    assert not torch.allclose(right, wrong)
    calls = []

    def counting_loss(tl, a, m):
        calls.append(tl.shape)
        return SOLUTION.action_loss(tl, a, m)

    mask_sizes = []

    def counting_mask(n):
        mask_sizes.append(n)
        return SOLUTION.causal_mask(n)

    parts = type("Parts", (), {"window_returns_to_go": staticmethod(SOLUTION.window_returns_to_go),
                               "action_loss": staticmethod(counting_loss),
                               "next_return_to_go": staticmethod(PART3_WRONG["stays constant"]),
                               "causal_mask": staticmethod(counting_mask)})
    agent = dt_exercise.train_with_parts(parts, data, 3, seed=0, batch_size=4, context=5)
    assert len(calls) == 3 and calls[0] == (4, 15, 2)  # all 3K token outputs
    assert mask_sizes == [15] * 3  # the learner's mask in every training step's forward
    pol = dt_exercise.policy_with_parts(agent, parts, 80.0)
    pol.reset(1)
    pol.act(np.zeros((1, 4), np.float32))
    assert mask_sizes == [15] * 4  # ... and when acting
    pol.observe(np.array([1.0]), np.array([False]))
    assert pol.target.tolist() == [80.0]  # the learner's (constant) update, not the package's


@pytest.mark.parametrize("mistake,s3_sees_a3,s4_sees_a3", [(None, False, True),
                                                            ("may also see the next one", True, True),
                                                            ("transposed", True, False)])
def test_the_learners_mask_decides_what_the_model_sees(mistake, s3_sees_a3, s4_sees_a3):
    """With the learner's mask in the model, the outputs at s_3 and s_4 change with a_3 exactly when the mask
    lets their tokens see a_3's: the right one hides it from s_3 only, an off-by-one mask shows it to s_3 too,
    a transposed one shows it to s_3 and hides it from s_4, which comes after it."""
    from offline_rl.algos import decision_transformer as dt

    torch.manual_seed(0)
    model = dt.DecisionTransformer(obs_dim=3, act_dim=1, discrete=True, n_actions=2, embed_dim=16, n_layers=1,
                                   n_heads=2, context=4, dropout=0.0, max_timestep=10).eval()
    model.causal_mask = dt_exercise.learner_causal_mask(PART4_WRONG[mistake] if mistake else SOLUTION.causal_mask)
    rtg, states, steps = torch.randn(1, 4), torch.randn(1, 4, 3), torch.arange(4)[None]
    actions = torch.tensor([[0, 1, 0, 1]])
    flipped = actions.clone()
    flipped[0, 2] = 1 - flipped[0, 2]  # a_3 changed: the prediction at s_3 must not notice
    with torch.no_grad():
        before, after = model(rtg, states, actions, steps), model(rtg, states, flipped, steps)
    assert (not torch.equal(before[0, 2], after[0, 2])) == s3_sees_a3
    assert (not torch.equal(before[0, 3], after[0, 3])) == s4_sees_a3


def test_exercise_script_explains_what_to_fill_in(tmp_path, monkeypatch):
    # Run as `python exercises/ex3_return_dial.py --quick` would, in this process (no second torch import).
    monkeypatch.setattr(sys, "argv", ["ex3_return_dial.py", "--quick", "--out", str(tmp_path / "ex3")])
    with pytest.raises(SystemExit) as exit_info:
        runpy.run_path(str(ROOT / "exercises" / "ex3_return_dial.py"), run_name="__main__")
    assert "not written yet" in str(exit_info.value.code) and "offline-rl check 3" in str(exit_info.value.code)


def _curve(means, n=10, noise=30.0, seed=0):
    rng = np.random.default_rng(seed)
    return np.clip(np.asarray(means, dtype=float)[:, None] + rng.normal(0, noise, (len(means), n)), 0, 500)


BEST, CAP = 250.0, 500.0  # data whose best episode is half CartPole's cap
TARGETS = dt_exercise.dial_targets(BEST)  # 12.5 ... 250 (7 targets), then 375 and 500


def test_dial_curve_check_accepts_a_rise_with_a_ceiling():
    items = ex3.evaluate_dial(TARGETS, _curve([12, 25, 48, 95, 140, 185, 220, 225, 220]), best=BEST, cap=CAP)
    assert len(items) == 3 and all(ok for _, ok, _ in items), items


def test_dial_curve_check_rejects_a_flat_dial():
    flat = ex3.evaluate_dial(TARGETS, _curve([150] * 9, noise=60.0), best=BEST, cap=CAP)
    assert not flat[0][1], flat


def test_dial_curve_check_rejects_a_dial_that_keeps_climbing():
    # A dial that kept paying for requests beyond the data's best (up to the cap) fails both ceiling tests.
    items = ex3.evaluate_dial(TARGETS, _curve([12, 25, 48, 95, 140, 185, 240, 370, 480]), best=BEST, cap=CAP)
    assert items[0][1] and not items[1][1] and not items[2][1], items
    assert "achieved stays at or below the data's best" in items[1][0]


def test_dial_curve_check_refuses_a_ceiling_claim_on_capped_data():
    # Best = cap: no policy can pass the best, so even a perfect-looking plateau cannot support the claim.
    targets = dt_exercise.dial_targets(CAP)
    items = ex3.evaluate_dial(targets, _curve([25, 50, 95, 190, 280, 350, 400, 400, 395]), best=CAP, cap=CAP)
    assert items[0][1], items  # the rise is still tested
    assert len(items) == 2 and not items[1][1] and "cannot be tested" in items[1][2], items


def test_the_checks_data_has_its_best_below_the_cap():
    data = dt_exercise.dial_dataset(ex3.EPISODES_PER_FRACTION, seed=ex3.CHECK_SEED)
    best, cap = float(data.episode_returns().max()), dt_exercise.return_cap(data)
    assert cap == 500 and best < 0.8 * cap, best  # room above the best for a dial that passed it to show


@pytest.mark.parametrize("x,y,rho", [([1, 2, 3, 4], [10, 20, 30, 40], 1.0), ([1, 2, 3, 4], [4, 3, 2, 1], -1.0),
                                     ([1, 2, 3], [5, 5, 5], float("nan"))])
def test_spearman(x, y, rho):
    got = ex3.spearman(np.array(x), np.array(y))
    assert (np.isnan(got) and np.isnan(rho)) or got == pytest.approx(rho)
