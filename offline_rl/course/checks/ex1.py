"""`offline-rl check 1`: the learner's td_target, conservative_penalty and q_loss against the solution's.

First on hand-computed and random tensors (exact, up to float32 rounding). A wrong answer is matched against the
likely mistakes, so the message names the one it looks like:
- td_target: y carries a gradient (no torch.no_grad / .detach()); a terminal element bootstraps (no
  (1 - terminal)), or (1 - terminal) also drops its reward; the mean over actions, not the max; a gamma of its own;
- conservative_penalty: the logsumexp over the batch (dim=0), not the actions; the max, not the logsumexp;
  Q at the best action or the mean over actions in place of the data's action; a sum, not a mean;
- q_loss: Q at max_a Q(s, a) in place of the data's action; a (B, 1) column minus a (B,) target (a (B, B)
  matrix); the penalty not scaled by alpha; half the squared error; a sum; a gradient into the target.
A function that raises (a shape error, say) is reported with the shapes it was called with and the dimension
that was meant. Then end to end: a short seeded training run with the learner's loss through the exercise's
experiment (offline_rl.course.exercise_runs.ex1) must show what the solution's shows. The two runs differ only by
alpha (the same target network, learning rate, batch and budget: the experiment's SHARED settings): naive Q
passes 1/(1-gamma) = 100, the conservative one does not, and the conservative policy balances longer.
"""

from __future__ import annotations

import math
from types import ModuleType
from typing import Callable

import torch

from offline_rl.course import REPO_ROOT, CheckResult, call_learner
from offline_rl.course.cartpole import Q_POSSIBLE_MAX, mean_pm_std
from offline_rl.course.exercise_runs import ex1 as experiment
from offline_rl.data import Batch
from offline_rl.utils import read_json

# float32 sums of a few hundred terms agree to ~1e-6 relative whatever the order of operations; 1e-5
# absolute on values of order 1-10 accepts any correct formula and rejects any wrong one (a mean over
# actions instead of the data action, a missing (1 - terminal), a max on the wrong axis all differ by > 0.1).
ATOL = 1e-5
STEPS, BATCH, EPISODES, SEED = 600, 128, 4, 0  # the --quick budget of the exercise: seconds per run
RANDOM_B, RANDOM_A = 32, 3  # the random batches: 32 states, 3 actions (not 2, so that B, A and 2 all differ)
RANDOM_BATCH = (f"a random batch (B={RANDOM_B} states, A={RANDOM_A} actions, q_all and q_next 5 x standard normal, "
                "rewards uniform in [0, 1), 30% terminal; torch generator seed 0)")
RECORD = experiment.RECORD  # the solution's full run, bench/results/ex1_full_summary.json
FILE = "ex1_naive_vs_conservative.py"

# The hand batch of td_target (gamma 0.9): element 1 is terminal and has a reward of its own.
HAND_Q_NEXT = [[1.0, 3.0], [2.0, -1.0], [0.5, 0.5]]
HAND_REWARDS = [1.0, 0.5, 2.0]
HAND_TERMINAL = [0.0, 1.0, 0.0]
HAND_GAMMA = 0.9


def _shapes(**tensors) -> str:
    return ", ".join(f"{k} {tuple(v.shape)}" for k, v in tensors.items())


def _call(items: list, name: str, fn: Callable, *args, inputs: str = "", meant: str = "", **kwargs):
    """call_learner, and where the function raised (a shape error, say), the shapes it was given and what was meant."""
    n = len(items)
    out, ok = call_learner(items, name, FILE, fn, *args, **kwargs)
    if not ok and inputs and len(items) > n and items[-1][2].startswith("raised "):
        called = f"{items[-1][2]}\n      it was called with {inputs}"
        items[-1] = (name, False, called + (f"; {meant}" if meant else ""))
    return out, ok


def _close(a, b) -> bool:
    return isinstance(a, torch.Tensor) and a.shape == b.shape and bool(torch.allclose(a.float(), b.float(), atol=ATOL))


def _got(x) -> str:
    if isinstance(x, torch.Tensor) and x.dim() == 0:
        return f"{float(x.detach()):.5f}"
    if isinstance(x, torch.Tensor):
        return f"shape {tuple(x.shape)} {[round(v, 4) for v in x.detach().float().flatten().tolist()][:6]}"
    return f"{type(x).__name__} {x!r}"


def _diagnose(got, wrongs: list[tuple[torch.Tensor, str]]) -> str | None:
    return next((why for wrong, why in wrongs if _close(got, wrong)), None)


def _random_batch(g: torch.Generator, B: int = RANDOM_B, A: int = RANDOM_A):
    q_all = torch.randn(B, A, generator=g) * 5
    q_next = torch.randn(B, A, generator=g) * 5
    actions = torch.randint(A, (B,), generator=g)
    term = (torch.rand(B, generator=g) < 0.3).float()
    batch = Batch(torch.zeros(B, 4), actions, torch.rand(B, generator=g), torch.zeros(B, 4), term)
    return q_all, q_next, batch


# ---------------------------------------------------------------------- td_target
def _td_wrongs(q_next, r, term, gamma) -> list[tuple[torch.Tensor, str]]:
    best = q_next.detach().max(1).values
    return [
        (r + gamma * best, "it bootstraps from s' where the episode ended: multiply the bootstrap term by "
                           "(1 - terminal)"),
        ((r + gamma * best) * (1 - term), "(1 - terminal) also drops the reward: it multiplies only "
                                          "gamma * max_a' Q(s', a')"),
        (r + gamma * (1 - term) * q_next.detach().mean(1), "the mean over the actions of s', not the max"),
        (r + 0.99 * (1 - term) * best, "it uses gamma 0.99 of its own: use the gamma argument"),
        (gamma * (1 - term) * best, "the reward r is missing"),
    ]


def _check_td_target(items: list, learner: ModuleType, solution: ModuleType, g: torch.Generator) -> bool:
    q_next = torch.tensor(HAND_Q_NEXT, requires_grad=True)
    r, term = torch.tensor(HAND_REWARDS), torch.tensor(HAND_TERMINAL)
    expected = (r + HAND_GAMMA * (1 - term) * q_next.detach().max(1).values)
    hand = (f"the hand batch: q_next {HAND_Q_NEXT}, rewards {HAND_REWARDS}, terminal flags {HAND_TERMINAL}, "
            f"gamma {HAND_GAMMA}")
    y, ok = _call(items, "td_target", learner.td_target, q_next, r, term, HAND_GAMMA,
                  inputs=_shapes(q_next=q_next, rewards=r, terminations=term),
                  meant="the max runs over the actions of s', dim=1 of q_next (B, A), and gives one value per row (B,)")
    if not ok:
        return False
    if not isinstance(y, torch.Tensor) or y.shape != expected.shape:
        items.append(("td_target", False, f"on {hand}: returned {_got(y)}; expected a tensor of shape (3,), one "
                                          "target per transition (the max over dim=1, the actions)"))
        return False
    if not _close(y, expected):
        why = _diagnose(y, _td_wrongs(q_next, r, term, HAND_GAMMA))
        if why and "bootstraps" in why:
            why = (f"element 1 is terminal: its target is the reward alone, {HAND_REWARDS[1]:g} (the episode ended "
                   f"in s', so nothing follows it); {why}")
        elif why and "drops the reward" in why:
            why = f"element 1 is terminal: its target is the reward alone, {HAND_REWARDS[1]:g}, not 0; {why}"
        items.append(("td_target", False, f"on {hand}: got {[round(v, 4) for v in y.detach().tolist()]}, expected "
                                          f"{[round(v, 4) for v in expected.tolist()]}" + (f": {why}" if why else "")))
        return False
    if y.requires_grad:
        items.append(("td_target", False, f"the values are right ({[round(v, 4) for v in y.detach().tolist()]} on "
                                          "the hand batch), but y carries a gradient: compute it under "
                                          "torch.no_grad() or .detach() it (a target that moves with the loss is "
                                          "no target)"))
        return False
    qa, qn, b = _random_batch(g)
    y2, ok = _call(items, "td_target", learner.td_target, qn, b.rewards, b.terminations, 0.99,
                   inputs=_shapes(q_next=qn, rewards=b.rewards, terminations=b.terminations),
                   meant="the max runs over dim=1 of q_next (the actions)")
    if not ok:
        return False
    want = solution.td_target(qn, b.rewards, b.terminations, 0.99)
    if not _close(y2, want):
        why = _diagnose(y2, _td_wrongs(qn, b.rewards, b.terminations, 0.99))
        items.append(("td_target", False, f"right on the hand batch, but on {RANDOM_BATCH}: got {_got(y2)}, the "
                                          f"solution gives {_got(want)}" + (f": {why}" if why else "")))
        return False
    items.append(("td_target", True, f"on the hand batch: matches {[round(v, 4) for v in y.tolist()]} (element 1, "
                                     "terminal, is its reward alone), with no gradient; and on a random batch"))
    return True


# ---------------------------------------------------------------------- conservative_penalty
def _penalty_wrongs(q_all, actions) -> list[tuple[torch.Tensor, str]]:
    q_all = q_all.detach()
    q_data = q_all.gather(1, actions.long().view(-1, 1)).squeeze(1)
    lse = torch.logsumexp(q_all, dim=1)
    wrongs = [
        ((lse - q_all.max(1).values).mean(), "Q(s, a_data) is taken at max_a Q(s, a): use the data's action "
                                             "(gather at actions)"),
        ((lse - q_all.mean(1)).mean(), "it subtracts the mean over the actions: use Q at the data's action"),
        ((q_all.max(1).values - q_data).mean(), "max_a Q(s, a), not logsumexp_a Q(s, a) (the soft maximum)"),
        ((lse - q_data).sum(), "a sum over the batch, not a mean"),
        ((q_data - lse).mean(), "the sign is reversed: logsumexp_a Q(s, a) - Q(s, a_data) is >= 0"),
    ]
    if q_all.shape[0] == q_all.shape[1]:  # only a square batch lets dim=0 broadcast
        wrongs.insert(0, ((torch.logsumexp(q_all, dim=0) - q_data).mean(),
                          "the logsumexp runs over the batch (dim=0): it must run over the actions, dim=1 of "
                          "q_all (B, A), one value per state"))
    return wrongs


def _check_penalty(items: list, learner: ModuleType, solution: ModuleType, g: torch.Generator) -> bool:
    q_all, acts = torch.tensor([[1.0, 3.0], [2.0, -1.0]]), torch.tensor([0, 0])
    hand = ((3 + math.log1p(math.exp(-2)) - 1) + (2 + math.log1p(math.exp(-3)) - 2)) / 2
    meant = "logsumexp_a runs over the actions, dim=1 of q_all (B, A), and gives one value per state (B,)"
    pen, ok = _call(items, "conservative_penalty", learner.conservative_penalty, q_all, acts,
                    inputs=_shapes(q_all=q_all, actions=acts), meant=meant)
    if not ok:
        return False
    if not _close(pen, torch.tensor(hand)):
        why = _diagnose(pen, _penalty_wrongs(q_all, acts)) if isinstance(pen, torch.Tensor) else None
        shape = "" if isinstance(pen, torch.Tensor) and pen.dim() == 0 else "; return a scalar, the batch mean"
        items.append(("conservative_penalty", False,
                      f"on the hand batch q_all {q_all.tolist()}, actions {acts.tolist()}: got {_got(pen)}, expected "
                      f"{hand:.5f}" + (f": {why}" if why else shape)))
        return False
    qa, _, b = _random_batch(g)
    pen2, ok = _call(items, "conservative_penalty", learner.conservative_penalty, qa, b.actions,
                     inputs=f"{RANDOM_BATCH}: {_shapes(q_all=qa, actions=b.actions)}", meant=meant)
    if not ok:
        return False
    want = solution.conservative_penalty(qa, b.actions)
    if not _close(pen2, want):
        why = _diagnose(pen2, _penalty_wrongs(qa, b.actions)) if isinstance(pen2, torch.Tensor) else None
        items.append(("conservative_penalty", False,
                      f"right on the 2 x 2 hand batch, but on {RANDOM_BATCH}: got {_got(pen2)}, the solution gives "
                      f"{float(want):.5f}" + (f": {why}" if why else "")))
        return False
    items.append(("conservative_penalty", True, "equals mean(logsumexp_a Q(s, a) - Q(s, a_data)) on the hand batch "
                                                f"and on {RANDOM_BATCH}"))
    return True


# ---------------------------------------------------------------------- q_loss
def _q_loss_wrongs(solution: ModuleType, q_all, q_next, batch, gamma, alpha) -> list[tuple[torch.Tensor, str]]:
    q_all = q_all.detach()
    y = solution.td_target(q_next, batch.rewards, batch.terminations, gamma)
    q_data = q_all.gather(1, batch.actions.long().view(-1, 1)).squeeze(1)
    pen = solution.conservative_penalty(q_all, batch.actions)
    return [
        ((q_all.max(1).values - y).pow(2).mean() + alpha * pen,
         "this equals the loss with max_a Q(s, a): use the data's action, Q(s, a_data) = q_all.gather(1, actions)"),
        ((q_all.gather(1, batch.actions.long().view(-1, 1)) - y).pow(2).mean() + alpha * pen,
         "the gathered Q(s, a_data) is a (B, 1) column, and a column minus y (B,) is a (B, B) matrix: squeeze it "
         "to (B,)"),
        ((q_data - y).pow(2).mean() + pen, "the penalty is not scaled by alpha"),
        ((q_data - y).pow(2).mean(), "the penalty is missing: + alpha * conservative_penalty(q_all, actions)"),
        (0.5 * (q_data - y).pow(2).mean() + alpha * pen, "half the squared error: use mean (Q(s, a_data) - y)^2"),
        ((q_data - y).pow(2).sum() + alpha * pen, "a sum over the batch, not a mean"),
        ((q_data - y).abs().mean() + alpha * pen, "the absolute error, not the squared error"),
    ]


def _check_q_loss(items: list, learner: ModuleType, solution: ModuleType, g: torch.Generator) -> bool:
    for alpha in (0.0, 1.5):
        qa, qn, b = _random_batch(g)
        qa, qn = qa.requires_grad_(True), qn.requires_grad_(True)
        got, ok = _call(items, "q_loss", learner.q_loss, qa, qn, b, 0.99, alpha,
                        inputs=f"{RANDOM_BATCH}: {_shapes(q_all=qa, q_next=qn, actions=b.actions, rewards=b.rewards)}",
                        meant="Q(s, a_data) is q_all.gather(1, actions (B, 1)).squeeze(1), shape (B,), as y")
        if not ok:
            return False
        want = solution.q_loss(qa.detach(), qn.detach(), b, 0.99, alpha)
        if not _close(got, want):
            why = _diagnose(got, _q_loss_wrongs(solution, qa, qn, b, 0.99, alpha)) \
                if isinstance(got, torch.Tensor) else None
            items.append(("q_loss", False, f"alpha={alpha} on {RANDOM_BATCH}: got {_got(got)}, the solution gives "
                                           f"{float(want):.5f}" + (f": {why}" if why else "")))
            return False
        if not got.requires_grad:
            items.append(("q_loss", False, "the value is right, but it carries no gradient to q_all: nothing would "
                                           "train (computed under torch.no_grad, detached, or in numpy?)"))
            return False
        got.backward()
        if qa.grad is None or not bool(qa.grad.abs().sum() > 0):
            items.append(("q_loss", False, "the value is right, but no gradient reaches q_all (is Q(s, a_data) "
                                           "detached?): nothing would train"))
            return False
        if qn.grad is not None and bool(qn.grad.abs().sum() > 0):
            items.append(("q_loss", False, "the value is right, but it sends a gradient into q_next, the target "
                                           "network's output: y must be computed under torch.no_grad() or detached"))
            return False
    items.append(("q_loss", True, "equals the solution's TD loss + alpha * penalty (alpha 0 and 1.5), with a "
                                  "gradient to q_all and none to the target"))
    return True


# ---------------------------------------------------------------------- the check
def _record_line() -> str | None:
    """The solution's full run, from its record (a number of the record, not of this check)."""
    if not RECORD.exists():
        return None
    rec = read_json(RECORD)
    parts = [f"{name} {mean_pm_std(v)}" for name, v in rec["returns"].items()]
    peaks = {k: f"{min(v):.3g}-{max(v):.3g}" for k, v in rec["peak_q_max"].items()}
    verdicts = "".join(f"; {name}: {v}" for name, v in (rec.get("verdicts") or {}).items())
    return (f"{len(rec['seeds'])} seeds, {rec['steps']} steps: returns {', '.join(parts)}; peak q_max "
            f"{', '.join(f'{k} {v}' for k, v in peaks.items())}{verdicts} ({RECORD.relative_to(REPO_ROOT)}; "
            "`offline-rl exercise 1` runs yours)")


def check(learner: ModuleType, solution: ModuleType) -> CheckResult:
    items: list[tuple[str, bool, str]] = []
    g = torch.Generator().manual_seed(0)
    ok_td = _check_td_target(items, learner, solution, g)
    ok_pen = _check_penalty(items, learner, solution, g)
    # q_loss is built from the two above, so it is compared only once they hold; until then the report still
    # names it (the exercise's run stops there first).
    if not (ok_td and ok_pen):
        qa, qn, b = _random_batch(g)
        _, written = _call(items, "q_loss", learner.q_loss, qa, qn, b, 0.99, 1.0)
        if written:
            items.append(("q_loss", False, "not compared yet: it uses td_target and conservative_penalty, which must "
                                           "hold first"))
        items.append(("training", False, "not run: fix the functions above first"))
        return CheckResult(items)
    if not _check_q_loss(items, learner, solution, g):
        items.append(("training", False, "not run: fix the functions above first"))
        return CheckResult(items)

    # End to end on one seeded run per agent (the exercise measures its claims over 5 seeds; here we check
    # that the learner's loss produces the solution's behaviour on the same seed). Both runs use the
    # experiment's SHARED settings (target network rate 0.05, Adam 3e-4): only alpha differs.
    cfg = dict(seed=SEED, steps=STEPS, batch_size=BATCH, eval_episodes=EPISODES, log_every=25)
    naive, ok = _call(items, "naive training", experiment.train, learner.q_loss, **experiment.NAIVE, **cfg)
    if not ok:
        return CheckResult(items)
    cons, ok = _call(items, "conservative training", experiment.train, learner.q_loss, **experiment.CONSERVATIVE,
                     **cfg)
    if not ok:
        return CheckResult(items)
    ref = experiment.train(solution.q_loss, **experiment.CONSERVATIVE, **cfg)
    items.append(("naive Q overestimates", naive.peak("q_max") > Q_POSSIBLE_MAX,
                  f"peak q_max {naive.peak('q_max'):.3g} (must pass 1/(1-gamma) = {Q_POSSIBLE_MAX:.0f})"))
    items.append(("conservative Q stays grounded", cons.peak("q_max") <= Q_POSSIBLE_MAX,
                  f"peak q_max {cons.peak('q_max'):.3g} (must stay <= {Q_POSSIBLE_MAX:.0f})"))
    # Same seed, same maths: only float rounding differs, and a stable (target-network) run does not
    # amplify it over 600 steps; 10% leaves room for an equivalent formula in another order.
    rel = abs(cons.peak("q_max") - ref.peak("q_max")) / max(abs(ref.peak("q_max")), 1e-6)
    items.append(("conservative Q matches the solution", rel < 0.10,
                  f"peak q_max {cons.peak('q_max'):.4g} vs the solution's {ref.peak('q_max'):.4g} on the same seed"))
    items.append(("conservative policy balances longer", cons.final_return > naive.final_return,
                  f"greedy return {cons.final_return:.1f} (conservative) vs {naive.final_return:.1f} (naive)"))
    record = _record_line()
    if record and all(ok for _, ok, _ in items):
        items.append(("the solution's full run, for comparison", True, record))
    return CheckResult(items)
