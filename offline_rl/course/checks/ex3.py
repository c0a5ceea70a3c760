"""Check for exercise 3 (the Decision Transformer's hard parts, then the return dial).

Each part is checked on small hand-computed tensors, and a wrong answer is matched against the mistakes
the newsletter's sketch made (and a few others), so the message says which one it looks like:
- part 1 `window_returns_to_go`: to the end of the *episode* (not of the window), r_t included;
- part 2 `action_loss`: the output at the *state* token of step t against a_t (not a_{t+1}, not the
  action or return token), the mean over real (unpadded) steps, with a gradient;
- part 3 `next_return_to_go`: R_{t+1} = R_t - r_t (not constant, not +), reset to the target when done;
- part 4 `causal_mask`: the (n, n) bool mask, True at [query i, key j] for j <= i: a token sees itself and
  the tokens before it (not the next one: off by one; not only those before it: off by one the other way;
  not the upper triangle: transposed).
Then, once the four hold, the end-to-end dial: the package's Decision Transformer trained and run with the
learner's parts (offline_rl.course.dt_exercise) on a small seeded budget, and the curve tested:
- rises: Spearman's rank correlation of mean achieved vs requested over the targets <= best is at least
  0.7. With 7 in-range targets and episode noise (CartPole returns vary by ~100 between episodes, so
  target means carry standard errors of ~30), a real rise gives 0.85-1.0 in the solution's runs; a flat
  dial (an argmax policy, or targets that never reach the model) gives ~0 +- 0.4.
- ceiling, two one-sided tests at ~2.5%: the mean achieved at the targets beyond the best is not above the
  data's best by more than two standard errors, and not above the mean at the target nearest the best by
  more than two standard errors of that difference plus 5% of the best (the curve still rounds off near
  the top). Both need data whose best is below the return cap (CartPole: 500): on capped data no policy
  can pass the best, so `evaluate_dial` refuses the ceiling as untestable and fails it.
The dataset is always the solution's (`dt_exercise.dial_dataset`, lesson 4's mix without heuristic-only
episodes: best 289 of 500 at the check's seed), so a learner cannot change what is measured.
"""

from __future__ import annotations

import math
import time
import traceback
from typing import Any, Callable

import numpy as np
import torch
import torch.nn.functional as F

from offline_rl.course import CheckResult, dt_exercise
from offline_rl.course.claims import spearman
from offline_rl.data import DatasetSpec
from offline_rl.utils import configure_threads, seed_everything

CHECK_SEED = 2  # its data's best episode, 289, is well below the cap (seed 0's: 437, one lucky episode)
CHECK_STEPS = 400
CHECK_EPISODES = 10
CHECK_CONFIG = {"preset": "tiny", "precision": "fp32"}  # fp32: the same numbers on every CPU
EPISODES_PER_FRACTION = 8  # x 4 random fractions: 32 episodes, ~2,250 steps
MIN_RANK_CORRELATION = 0.7
FILE = "exercises/ex3_return_dial.py"

PART1 = "part 1: returns-to-go to the episode's end (window_returns_to_go)"
PART2 = "part 2: the prediction at s_t targets a_t (action_loss)"
PART3 = "part 3: the requested return falls by each reward (next_return_to_go)"
PART4 = "part 4: each token sees itself and the tokens before it (causal_mask)"


def _call(fn: Callable | None, name: str, *args) -> tuple[Any, str | None]:
    """(result, None) or (None, why it could not be used)."""
    if fn is None:
        return None, f"`{name}` is missing from {FILE}"
    try:
        return fn(*args), None
    except NotImplementedError:
        return None, (f"still a stub (raises NotImplementedError): write the part marked YOUR CODE HERE in `{name}` "
                      f"({FILE}); `offline-rl solution 3` runs the reference")
    except Exception as e:  # noqa: BLE001 - any error in the learner's code becomes a message
        return None, f"`{name}` raised {type(e).__name__}: {e}\n{traceback.format_exc(limit=3)}"


def _as_tensor(out: Any, name: str, shape: tuple[int, ...]) -> tuple[torch.Tensor | None, str | None]:
    try:
        t = torch.as_tensor(out, dtype=torch.float32)
    except Exception:  # noqa: BLE001
        return None, f"`{name}` returned {type(out).__name__}; return a tensor"
    if tuple(t.shape) != shape:
        return None, f"`{name}` returned shape {tuple(t.shape)}; expected {shape}"
    return t, None


# ---------------------------------------------------------------------- part 1
# One episode of 8 steps; the window is steps 2..5 (length 4) of it.
P1_REWARDS = (1.0, 0.0, 2.0, 3.0, 0.0, 5.0, 1.0, 2.0)
P1_CASES = ((2, 4), (0, 3), (4, 4))  # (start, length): the middle, the start and the end of the episode


def _suffix(r: torch.Tensor) -> torch.Tensor:
    return r.flip(0).cumsum(0).flip(0)


def check_part1(fn: Callable | None) -> tuple[str, bool, str]:
    rewards = torch.tensor(P1_REWARDS)
    for start, length in P1_CASES:
        out, err = _call(fn, "window_returns_to_go", rewards.clone(), start, length)
        if err:
            return PART1, False, err
        got, err = _as_tensor(out, "window_returns_to_go", (length,))
        if err:
            return PART1, False, err + f" for start={start}, length={length}"
        sl = slice(start, start + length)
        expected = _suffix(rewards)[sl]
        if torch.allclose(got, expected, atol=1e-5):
            continue
        t = int((~torch.isclose(got, expected, atol=1e-5)).nonzero()[0])
        head = (f"rewards {list(P1_REWARDS)}, window start={start} length={length}: your RTG at t={start + t} is "
                f"{float(got[t]):g}, expected {float(expected[t]):g}")
        window = rewards[sl]
        diagnoses = [
            (_suffix(window), "summed within the window? R_t runs to the end of the episode, not of the window"),
            (_suffix(rewards)[sl] - rewards[sl], "left out r_t itself? R_t = r_t + r_{t+1} + ... + r_T"),
            (rewards.cumsum(0)[sl], "summed the rewards up to t (the return so far), not those still to come?"),
            (window.cumsum(0), "summed the window's rewards up to t: that is the return so far, within the window"),
            (_suffix(rewards)[sl].flip(0), "reversed: the steps come out in the wrong order"),
        ]
        why = next((msg for wrong, msg in diagnoses if torch.allclose(got, wrong, atol=1e-5)), None)
        return PART1, False, head + (f": {why}" if why else "")
    return PART1, True, (f"suffix sums to the episode's end for windows in the middle, at the start and at the end "
                         f"of an episode (rewards {list(P1_REWARDS)})")


# ---------------------------------------------------------------------- part 2
def _part2_inputs():
    g = torch.Generator().manual_seed(3)
    B, K, A = 2, 4, 3
    token_logits = torch.randn(B, 3 * K, A, generator=g) * 2
    actions = torch.tensor([[0, 2, 1, 2], [1, 1, 0, 2]])
    mask = torch.tensor([[True, True, True, True], [False, False, True, True]])  # row 1: 2 steps of padding
    return token_logits, actions, mask


def _masked_ce(logits: torch.Tensor, actions: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    return F.cross_entropy(logits[mask], actions[mask])


def _part2_reference(token_logits, actions, mask) -> tuple[torch.Tensor, list[tuple[torch.Tensor, str]]]:
    s_tok, a_tok, r_tok = token_logits[:, 1::3], token_logits[:, 2::3], token_logits[:, 0::3]
    right = _masked_ce(s_tok, actions, mask)
    per_step = F.cross_entropy(s_tok.flatten(0, 1), actions.flatten(), reduction="none").view_as(mask.float())
    shifted = ("it pairs the prediction at s_t with a_{t+1} (the newsletter's pred[:, :-1] vs actions[:, 1:]); the "
               "output at the state token of step t is the model's guess of a_t, the action taken in s_t")
    wrongs = [(_masked_ce(s_tok[:, :-1], actions[:, 1:], m), shifted)
              for m in (mask[:, 1:] & mask[:, :-1], mask[:, 1:], mask[:, :-1])]
    wrongs += [
        (F.cross_entropy(s_tok[:, :-1].flatten(0, 1), actions[:, 1:].flatten()),
         "it pairs the prediction at s_t with a_{t+1} (the newsletter's pred[:, :-1] vs actions[:, 1:]) and counts "
         "padding; the output at the state token of step t is the model's guess of a_t"),
        (_masked_ce(a_tok, actions, mask),
         "you read the outputs at the action tokens (positions 2, 5, 8, ...): the token of a_t has already seen "
         "a_t, so the model learns to copy its input and has nothing to copy when acting. Read the state tokens"),
        (_masked_ce(r_tok, actions, mask),
         "you read the outputs at the return tokens (positions 0, 3, 6, ...): they have not seen s_t yet"),
        (F.cross_entropy(s_tok.flatten(0, 1), actions.flatten()),
         "right tokens, but the padded steps (mask False) are counted too: average over the real steps only"),
        ((per_step * mask).sum() / per_step.numel(),
         "right tokens and mask, but divided by all B x K steps: divide by the number of real steps"),
        ((per_step * mask).sum(), "a sum over steps, not a mean: divide by the number of real steps"),
    ]
    return right, wrongs


def check_part2(fn: Callable | None) -> tuple[str, bool, str]:
    token_logits, actions, mask = _part2_inputs()
    right, wrongs = _part2_reference(token_logits, actions, mask)
    x = token_logits.clone().requires_grad_(True)
    out, err = _call(fn, "action_loss", x, actions.clone(), mask.clone())
    if err:
        return PART2, False, err
    if not isinstance(out, torch.Tensor) or out.numel() != 1:
        return PART2, False, (f"`action_loss` returned {type(out).__name__}"
                              f"{'' if not isinstance(out, torch.Tensor) else f' of shape {tuple(out.shape)}'}; "
                              "return one scalar tensor (the mean loss)")
    got = float(out.detach())
    head = (f"on hand-made logits (B=2, K=4, 3 actions, 2 padded steps in row 1) your loss is {got:.4f}, expected "
            f"{float(right):.4f}")
    if not math.isclose(got, float(right), rel_tol=1e-4, abs_tol=1e-5):
        why = next((msg for wrong, msg in wrongs if math.isclose(got, float(wrong), rel_tol=1e-4, abs_tol=1e-5)),
                   None)
        return PART2, False, head + (f": {why}" if why else "")
    if not out.requires_grad:
        return PART2, False, "the value is right but it carries no gradient (detached or computed in numpy?)"
    # A model that predicts a_t perfectly at the state tokens: the loss must vanish.
    perfect = torch.zeros_like(token_logits)
    perfect[:, 1::3] = 30.0 * F.one_hot(actions, 3).float()
    out, err = _call(fn, "action_loss", perfect, actions.clone(), mask.clone())
    if err:
        return PART2, False, err
    if float(out) > 1e-6:
        return PART2, False, f"logits that put all mass on a_t at each state token give loss {float(out):.4g}, not ~0"
    return PART2, True, (f"loss {got:.4f} = cross-entropy of the state-token outputs against a_t over the 6 real "
                         "steps; ~0 for a model that predicts a_t")


# ---------------------------------------------------------------------- part 3
P3_RTG = (100.0, 50.0, 20.0, 7.0)
P3_REWARDS = (1.0, 2.5, 1.0, 3.0)
P3_DONES = (False, False, True, False)
P3_TARGET = 100.0


def check_part3(fn: Callable | None) -> tuple[str, bool, str]:
    rtg, r = torch.tensor(P3_RTG), torch.tensor(P3_REWARDS)
    d = torch.tensor(P3_DONES)
    expected = torch.where(d, torch.full_like(rtg, P3_TARGET), rtg - r)
    out, err = _call(fn, "next_return_to_go", rtg.clone(), r.clone(), d.clone(), P3_TARGET)
    if err:
        return PART3, False, err
    got, err = _as_tensor(out, "next_return_to_go", (len(P3_RTG),))
    if err:
        return PART3, False, err
    if torch.allclose(got, expected, atol=1e-5):
        return PART3, True, (f"R {list(P3_RTG)} after rewards {list(P3_REWARDS)} (dones {list(P3_DONES)}, target "
                             f"{P3_TARGET:g}) -> {[round(float(v), 3) for v in got]}")
    i = int((~torch.isclose(got, expected, atol=1e-5)).nonzero()[0])
    head = (f"env {i}: R_t = {P3_RTG[i]:g}, reward {P3_REWARDS[i]:g}, done {P3_DONES[i]}: your next R is "
            f"{float(got[i]):g}, expected {float(expected[i]):g}")
    diagnoses = [
        (rtg, "the target stays constant (as in the newsletter's sketch): after a reward r_t, what is still to come is "
              "R_t - r_t, so the model keeps being told how much remains"),
        (torch.full_like(rtg, P3_TARGET), "every entry is the target: only a finished episode restarts at it"),
        (torch.where(d, torch.full_like(rtg, P3_TARGET), rtg + r), "you added the reward: what remains shrinks"),
        (rtg - r, "a finished episode (done True) must start again at target_return"),
        (torch.where(d, torch.zeros_like(rtg), rtg - r), "a finished episode restarts at target_return, not at 0"),
        (torch.where(d, rtg - r, torch.full_like(rtg, P3_TARGET)), "done and not-done are swapped"),
    ]
    why = next((msg for wrong, msg in diagnoses if torch.allclose(got, wrong, atol=1e-5)), None)
    return PART3, False, head + (f": {why}" if why else "")


# ---------------------------------------------------------------------- part 4
P4_SIZES = (6, 9, 1)  # the tokens of 2 steps (R_1 s_1 a_1 R_2 s_2 a_2), of 3 steps, and a single token


def check_part4(fn: Callable | None) -> tuple[str, bool, str]:
    for n in P4_SIZES:
        out, err = _call(fn, "causal_mask", n)
        if err:
            return PART4, False, err
        if not isinstance(out, torch.Tensor) or tuple(out.shape) != (n, n):
            what = f"shape {tuple(out.shape)}" if isinstance(out, torch.Tensor) else type(out).__name__
            return PART4, False, f"`causal_mask({n})` returned {what}; expected a tensor of shape ({n}, {n})"
        if out.dtype != torch.bool:
            return PART4, False, (f"`causal_mask({n})` returned {out.dtype}: return a bool tensor, True where the "
                                  "output at token i may use token j (the model turns False into -inf itself)")
        ones = torch.ones(n, n, dtype=torch.bool)
        expected = ones.tril()
        if torch.equal(out, expected):
            continue
        i, j = (int(v) for v in (out != expected).nonzero()[0])
        head = (f"`causal_mask({n})`[{i}, {j}] (may the output at token {i} use token {j}?) is {bool(out[i, j])}, "
                f"expected {bool(expected[i, j])}")
        diagnoses = [
            (ones.tril(1), "off by one: each token may also see the next one (j = i + 1), so the output at s_t "
                           "sees a_t, the action it must predict, and learns to copy it"),
            (ones.tril(-1), "off by one: a token may not see itself (the diagonal is False), so the output at s_t "
                            "never sees s_t, and the first token sees nothing at all"),
            (ones.triu(), "transposed: row i is the query and column j the key; the upper triangle lets each token "
                          "see the tokens after it and none before"),
            (ones.triu(1), "inverted: True marks what a token may see (itself and the past), not what is hidden "
                           "from it"),
            (ones, "no mask at all: every token sees the whole window, the future included"),
        ]
        why = next((msg for wrong, msg in diagnoses if torch.equal(out, wrong)), None)
        return PART4, False, head + (f": {why}" if why else "")
    return PART4, True, (f"lower triangle with its diagonal for {', '.join(map(str, P4_SIZES))} tokens: each token "
                         "sees itself and those before it, never a later one")


# ---------------------------------------------------------------------- the end-to-end dial
def evaluate_dial(targets, runs: np.ndarray, best: float, cap: float) -> list[tuple[str, bool, str]]:
    """The curve's properties, from targets (T,) and achieved returns (T, episodes), for data whose best
    episode return is `best` in an environment whose returns cannot exceed `cap`."""
    items = []
    targets = np.asarray(targets, dtype=np.float64)
    means = runs.mean(1)
    inside = targets <= best + 1e-9
    rho = spearman(targets[inside], means[inside])
    curve = ", ".join(f"{g:.0f}->{a:.0f}" for g, a in zip(targets, means))
    items.append(("achieved return rises with the requested return (within the data's range)",
                  bool(np.isfinite(rho) and rho >= MIN_RANK_CORRELATION),
                  f"Spearman rank correlation {rho:.2f} over {int(inside.sum())} targets <= best {best:.0f} "
                  f"(need >= {MIN_RANK_CORRELATION}); requested->achieved: {curve}"))
    if best >= cap - 1e-9:
        items.append(("the ceiling at the data's best", False,
                      f"cannot be tested: the data's best episode ({best:.0f}) is at the return cap ({cap:.0f}), so no "
                      "policy can achieve more than the best and the claim cannot fail; use data whose best is below "
                      "the cap (dt_exercise.dial_dataset)"))
        return items
    beyond = runs[~inside].ravel()
    se_beyond = math.sqrt(beyond.var(ddof=1) / len(beyond))
    items.append(("achieved stays at or below the data's best when asked for more",
                  beyond.mean() - best <= 2 * se_beyond,
                  f"mean achieved at the targets beyond the best {beyond.mean():.0f} +- {se_beyond:.0f} (standard "
                  f"error) vs the data's best {best:.0f} (cap {cap:.0f}): allowed <= best + 2 standard errors"))
    ref = int(np.argmin(np.where(inside, np.abs(targets - best), np.inf)))
    at_best = runs[ref]
    gain = float(beyond.mean() - at_best.mean())
    se = math.sqrt(beyond.var(ddof=1) / len(beyond) + at_best.var(ddof=1) / len(at_best))
    tol = 2 * se + 0.05 * best
    items.append(("no gain beyond the data's best return",
                  gain <= tol,
                  f"mean achieved beyond the best {beyond.mean():.0f} vs {at_best.mean():.0f} at target "
                  f"{targets[ref]:.0f}: gain {gain:+.0f}, allowed <= {tol:.0f} (2 standard errors + 5% of best)"))
    return items


def check_parts(learner) -> list[tuple[str, bool, str]]:
    """The four part checks, each independent of the others (so progress shows part by part)."""
    return [check_part1(getattr(learner, "window_returns_to_go", None)),
            check_part2(getattr(learner, "action_loss", None)),
            check_part3(getattr(learner, "next_return_to_go", None)),
            check_part4(getattr(learner, "causal_mask", None))]


def check(learner, solution=None) -> CheckResult:
    items = check_parts(learner)
    done = sum(ok for _, ok, _ in items)
    if done < len(items):
        items.append(("end-to-end return dial", False, f"{done} of {len(items)} parts hold; the dial is trained with "
                                                       "your four parts once all of them do"))
        return CheckResult(items)
    configure_threads()  # one torch thread (or $OFFLINE_RL_THREADS): many threads stall on a busy laptop
    seed_everything(CHECK_SEED)
    data = dt_exercise.dial_dataset(EPISODES_PER_FRACTION, seed=CHECK_SEED)
    best, cap = float(data.episode_returns().max()), dt_exercise.return_cap(data)
    t0 = time.perf_counter()
    try:
        agent = dt_exercise.train_with_parts(learner, data, CHECK_STEPS, seed=CHECK_SEED, **CHECK_CONFIG)
        targets = dt_exercise.dial_targets(best)
        runs = dt_exercise.return_dial(agent, learner, DatasetSpec.from_dataset(data).make_env, targets,
                                       episodes=CHECK_EPISODES, seed=10_000 + CHECK_SEED)
    except Exception as e:  # noqa: BLE001 - the learner's parts run inside training and acting
        return CheckResult(items + [("end-to-end return dial", False, f"training or acting with your parts raised "
                                     f"{type(e).__name__}: {e}\n{traceback.format_exc(limit=4)}")])
    items.append(("end-to-end: a DT trained and run with your four parts", True,
                  f"trained {CHECK_STEPS} steps and swept {len(targets)} targets x {CHECK_EPISODES} episodes in "
                  f"{time.perf_counter() - t0:.0f}s"))
    items += evaluate_dial(targets, runs, best, cap)
    return CheckResult(items)
