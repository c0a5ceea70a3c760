"""`offline-rl check 4`: the learner's FQE target against the solution's, each planted mistake named.

First on a hand-made batch (3 actions, one terminal row, a stochastic pi, online and target networks that
disagree, logged next actions that are not pi's), where every mistake gives another number. A wrong answer is
matched against each combination of the ways to get it wrong, so the message names them:
- the logged next action a'_log instead of pi's: SARSA on the log, the value of the behaviour policy;
- a max over a': Q-learning's target, the value of Q's own greedy policy;
- pi's most likely action instead of the expectation over pi (right only for a deterministic pi), or a plain
  mean over the actions (the uniformly random policy's value);
- no terminal mask: bootstrapping past the end of an episode;
- Q(s', .) of the network being trained instead of the target network's.
Then on random batches of CartPole's size against the solution, and end to end: the package's FQE
(offline_rl.ope.fit_fqe) with the learner's target on the exercise's CartPole log, for the heuristic and the
uniformly random policy, must give the solution's estimates (to 1%: the same arithmetic up to round-off).
"""

from __future__ import annotations

import itertools
import time
import traceback
from types import ModuleType
from typing import Any, Callable

import torch

from offline_rl.course import REPO_ROOT, CheckResult
from offline_rl.course.claims import mean_pm_std
from offline_rl.course.exercise_runs import ex4 as experiment
from offline_rl.utils import configure_threads, read_json

FILE = "exercises/ex4_fqe_target.py"
ATOL = 1e-5  # float32 sums of 3 products: any correct formula agrees to ~1e-6; every mistake differs by > 0.1
CHECK_FQE = dict(steps=200, target_tau=0.05, lr=1e-3, hidden=(64, 64), batch_size=256)
CHECK_SEED = 0
END_TO_END_RTOL = 0.01
RECORD = REPO_ROOT / "bench" / "results" / "ex4_full_summary.json"  # the solution's full run

# The hand-made batch: B = 4, A = 3, gamma 0.9; row 2 is terminal.
HAND = dict(
    q_next_online=[[1.0, 2.0, 3.0], [4.0, 0.0, 1.0], [2.0, 2.0, 5.0], [0.0, 1.0, 0.0]],
    q_next_target=[[2.0, 1.0, 4.0], [3.0, 1.0, 0.0], [1.0, 3.0, 2.0], [5.0, 0.0, 1.0]],
    next_policy_probs=[[0.2, 0.5, 0.3], [0.1, 0.1, 0.8], [0.6, 0.2, 0.2], [0.3, 0.3, 0.4]],
    next_logged_actions=[0, 2, 1, 1],
    rewards=[1.0, 0.5, 2.0, 1.0],
    terminations=[0.0, 0.0, 1.0, 0.0],
)
HAND_GAMMA = 0.9

# How the value of s' is read, what each wrong way evaluates.
NEXT_VALUES: dict[str, str | None] = {
    "expectation": None,
    "logged": ("it uses the logged next action a'_log: that is SARSA on the log, the value of the behaviour policy "
               "that wrote it, not of pi (every policy evaluated on one log then gets about the same estimate); the "
               "next action must be pi's"),
    "max": ("it takes the max over a': that is Q-learning's target, the value of the greedy policy of Q itself, not "
            "of pi (and offline the max picks the actions the log lacks); average over pi(a' | s') instead"),
    "pi_argmax": ("it takes pi's most likely action at s' instead of the expectation over pi(a' | s'): right only for "
                  "a deterministic pi; weight Q'(s', a') by next_policy_probs and sum over a'"),
    "uniform": ("it averages Q'(s', .) over the actions with equal weights: that is the uniformly random policy's "
                "value; weight them by next_policy_probs"),
}
NETWORKS = {"target": None,
            "online": ("it reads Q(s', .) from the network being trained (no target network): the target then moves "
                       "with every update it is meant to stand still for; use q_next_target")}
MASKS = {True: None,
         False: ("there is no terminal mask: where the episode ended (the pole fell) nothing follows s', yet it "
                 "bootstraps from it; multiply the bootstrap term by (1 - terminations)")}


def _tensors(batch: dict[str, Any]) -> dict[str, torch.Tensor]:
    return {k: torch.tensor(v, dtype=torch.long if k == "next_logged_actions" else torch.float32)
            for k, v in batch.items()}


def _next_value(kind: str, q: torch.Tensor, pi: torch.Tensor, logged: torch.Tensor) -> torch.Tensor:
    if kind == "expectation":
        return (pi * q).sum(-1)
    if kind == "logged":
        return q.gather(1, logged.view(-1, 1)).squeeze(1)
    if kind == "max":
        return q.max(-1).values
    if kind == "pi_argmax":
        return q.gather(1, pi.argmax(-1, keepdim=True)).squeeze(1)
    return q.mean(-1)  # "uniform"


def variants(t: dict[str, torch.Tensor], gamma: float) -> dict[tuple[str, str, bool], torch.Tensor]:
    """The target of every (next value, network, mask) combination; ("expectation", "target", True) is right."""
    out = {}
    for kind, net, masked in itertools.product(NEXT_VALUES, NETWORKS, MASKS):
        q = t["q_next_target"] if net == "target" else t["q_next_online"]
        v = _next_value(kind, q, t["next_policy_probs"], t["next_logged_actions"])
        mask = (1.0 - t["terminations"]) if masked else torch.ones_like(t["terminations"])
        out[(kind, net, masked)] = t["rewards"] + gamma * mask * v
    return out


def diagnose(got: torch.Tensor, t: dict[str, torch.Tensor], gamma: float) -> str | None:
    """The named mistakes that give `got` on the batch `t`, or None when no known combination does."""
    for (kind, net, masked), wrong in variants(t, gamma).items():
        if (kind, net, masked) != ("expectation", "target", True) and torch.allclose(got, wrong, atol=ATOL):
            reasons = [r for r in (NEXT_VALUES[kind], NETWORKS[net], MASKS[masked]) if r]
            return "; and ".join(reasons)
    if torch.allclose(got, variants(t, 1.0)[("expectation", "target", True)], atol=ATOL):
        return "gamma is missing: the bootstrap term is gamma * (1 - terminal) * V'(s')"
    return None


def _call(fn: Callable | None, t: dict[str, torch.Tensor], gamma: float) -> tuple[torch.Tensor | None, str | None]:
    """(the learner's target, None), or (None, why it could not be used)."""
    if fn is None:
        return None, f"`fqe_target` is missing from {FILE}"
    try:
        out = fn(**{k: v.clone() for k, v in t.items()}, gamma=gamma)
    except NotImplementedError:
        return None, (f"still a stub (raises NotImplementedError): write the part marked YOUR CODE HERE in {FILE}; "
                      "`offline-rl solution 4` runs the reference")
    except Exception as e:  # noqa: BLE001 - any error in the learner's code becomes a message
        return None, f"`fqe_target` raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"
    B = t["rewards"].shape[0]
    if not isinstance(out, torch.Tensor) or tuple(out.shape) != (B,):
        what = f"shape {tuple(out.shape)}" if isinstance(out, torch.Tensor) else type(out).__name__
        return None, f"`fqe_target` returned {what}; return a tensor of shape ({B},), one target per transition"
    return out.detach().float(), None


def check_hand_batch(fn: Callable | None) -> tuple[str, bool, str]:
    name = "the target on a hand-made batch"
    t = _tensors(HAND)
    got, err = _call(fn, t, HAND_GAMMA)
    if err:
        return name, False, err
    expected = variants(t, HAND_GAMMA)[("expectation", "target", True)]
    if torch.allclose(got, expected, atol=ATOL):
        return name, True, (f"y = {[round(float(v), 4) for v in got]}: the expectation of Q' over pi at s', masked at "
                            "the terminal row (3 actions, gamma 0.9)")
    head = f"your y = {[round(float(v), 4) for v in got]}, expected {[round(float(v), 4) for v in expected]}"
    why = diagnose(got, t, HAND_GAMMA)
    return name, False, head + (f": {why}" if why else "")


def random_batch(g: torch.Generator, B: int = 64, A: int = 2) -> dict[str, torch.Tensor]:
    """A batch of CartPole's size: random Q's, a random stochastic pi, 20% terminal rows."""
    return {"q_next_online": torch.randn(B, A, generator=g) * 10, "q_next_target": torch.randn(B, A, generator=g) * 10,
            "next_policy_probs": torch.softmax(torch.randn(B, A, generator=g), -1),
            "next_logged_actions": torch.randint(A, (B,), generator=g), "rewards": torch.rand(B, generator=g),
            "terminations": (torch.rand(B, generator=g) < 0.2).float()}


def check_random_batches(fn: Callable | None, solution_fn: Callable) -> tuple[str, bool, str]:
    name = "the target on random batches (2 actions, gamma 0.99)"
    g = torch.Generator().manual_seed(0)
    for i in range(5):
        t = random_batch(g)
        got, err = _call(fn, t, experiment.GAMMA)
        if err:
            return name, False, err
        expected = solution_fn(**t, gamma=experiment.GAMMA)
        if not torch.allclose(got, expected, atol=1e-4):
            row = int((~torch.isclose(got, expected, atol=1e-4)).nonzero()[0])
            why = diagnose(got, t, experiment.GAMMA)
            return name, False, (f"batch {i}, row {row}: your y {float(got[row]):.4f}, expected "
                                 f"{float(expected[row]):.4f}" + (f": {why}" if why else ""))
    return name, True, "matches the solution on 5 random batches of 64 transitions"


def check_end_to_end(fn: Callable, solution_fn: Callable) -> list[tuple[str, bool, str]]:
    """FQE with the learner's target and with the solution's, for two policies on the exercise's log."""
    t0 = time.perf_counter()
    pols = experiment.policies()
    estimates = {}
    try:
        for name in ("heuristic", "random"):
            estimates[name] = [experiment.estimate(f, pols[name], CHECK_SEED, CHECK_FQE).value
                               for f in (fn, solution_fn)]
    except Exception as e:  # noqa: BLE001 - the learner's target runs inside the FQE loop
        return [("end to end: FQE with your target", False, f"fit_fqe with your target raised {type(e).__name__}: "
                                                            f"{e}\n{traceback.format_exc(limit=4)}")]
    same = all(abs(yours - ref) <= END_TO_END_RTOL * abs(ref) for yours, ref in estimates.values())
    detail = ", ".join(f"{n}: yours {y:.2f}, the solution's {r:.2f}" for n, (y, r) in estimates.items())
    return [("end to end: the package's FQE with your target gives the solution's estimates", same,
             f"{CHECK_FQE['steps']} FQE steps on the 70/30 CartPole log (seed {CHECK_SEED}): {detail} "
             f"(to {END_TO_END_RTOL:.0%}; {time.perf_counter() - t0:.0f}s; too few steps for the values to travel "
             "far, so these are not the policies' values: `offline-rl exercise 4` runs FQE's full budget)")]


def record_line() -> str | None:
    """The solution's full run, from its record (numbers of the record, not of this check)."""
    if not RECORD.exists():
        return None
    rec = read_json(RECORD)
    parts = [f"{name} {mean_pm_std(v['fqe'])} against {mean_pm_std(v['online_discounted'])}"
             for name, v in rec["policies"].items()]
    return (f"{len(rec['seeds'])} seeds, {rec['fqe']['steps']} FQE steps, FQE against the online discounted return: "
            f"{', '.join(parts)} ({RECORD.relative_to(REPO_ROOT)}; `offline-rl exercise 4` runs yours)")


def check(learner: ModuleType, solution: ModuleType) -> CheckResult:
    fn = getattr(learner, "fqe_target", None)
    items = [check_hand_batch(fn), check_random_batches(fn, solution.fqe_target)]
    if not all(ok for _, ok, _ in items):
        items.append(("end to end: FQE with your target", False, "run once the target holds on the batches above"))
        return CheckResult(items)
    configure_threads()  # one torch thread (or $OFFLINE_RL_THREADS)
    items += check_end_to_end(fn, solution.fqe_target)
    record = record_line()
    if record and all(ok for _, ok, _ in items):
        items.append(("the solution's full run, for comparison", True, record))
    return CheckResult(items)
