"""The statistics behind the claims of lessons 0-2, as small pure functions of measured numbers.

A lesson's claim is only as good as its statistic, so each statistic lives here, where a test can feed it
hand-made numbers and watch it fail (tests/test_claims.py). Conventions:

- "in at least k of n seeds": `in_at_least(flags, k)`; lessons use k = `seeds_needed(n)` (4 of 5, 3 of 3).
- "beyond the seed spread": the mean over seeds of a per-seed difference minus its (population) std over
  seeds is positive, `mean_minus_std(diffs) > 0`. With 5 seeds that is a difference about twice its
  standard error: not a formal test, but one a single lucky seed cannot pass.
- Three verdicts (`Verdict`): a claim holds, fails, or is not resolved. A comparison of two methods' means
  (`gap_verdict`) is not resolved when the seed spread is too wide for either answer; it then says the smallest
  gap the test could have detected, so "no method beats X" is never read from an absence of evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Sequence

import numpy as np


def seeds_needed(n_seeds: int, fraction: float = 0.8) -> int:
    """How many of `n_seeds` seeds a claim "in at least k of n seeds" asks for: ceil(fraction * n), at least 1."""
    if n_seeds < 1:
        raise ValueError(f"a claim needs at least one seed, got {n_seeds}")
    return max(1, math.ceil(fraction * n_seeds - 1e-9))


def in_at_least(flags: Sequence[bool], k: int) -> bool:
    """True when at least `k` of the per-seed `flags` are true."""
    return sum(bool(f) for f in flags) >= k


def k_of_n(flags: Sequence[bool]) -> str:
    """ "3 of 5 seeds" for per-seed flags (the detail string of a claim)."""
    return f"{sum(bool(f) for f in flags)} of {len(flags)} seeds"


def mean_minus_std(values: Sequence[float] | np.ndarray, axis: int = 0) -> np.ndarray | float:
    """mean - std over seeds (axis 0 by default; population std, numpy's default)."""
    v = np.asarray(values, dtype=np.float64)
    out = v.mean(axis) - v.std(axis)
    return float(out) if np.ndim(out) == 0 else out


def relative_drop(lengths: Sequence[Sequence[float]] | np.ndarray) -> np.ndarray:
    """1 - L(j) / L(0) for episode lengths of shape (seeds, jolts), jolt 0 first: the fraction of its own
    normal length a policy loses at each jolt (0 at jolt 0; negative if it lasts longer)."""
    L = np.asarray(lengths, dtype=np.float64)
    if L.ndim != 2:
        raise ValueError(f"lengths must have shape (seeds, jolts), got {L.shape}")
    if (L[:, 0] <= 0).any():
        raise ValueError("a length at jolt 0 is <= 0: the drop relative to it is undefined")
    return 1.0 - L / L[:, :1]


def excess_drop(clone_lengths: np.ndarray, expert_lengths: np.ndarray) -> np.ndarray:
    """Per seed and jolt: the clone's relative drop minus the expert's, from the same starts (seeds, jolts).

    Positive where the clone loses a larger share of its normal length than the expert does: what the
    clone adds to the physics of being jolted.
    """
    return relative_drop(clone_lengths) - relative_drop(expert_lengths)


def beyond_spread(diffs: np.ndarray) -> np.ndarray:
    """Per column (e.g. jolt): is the mean over seeds (rows) of a difference larger than its std over seeds?"""
    d = np.atleast_2d(np.asarray(diffs, dtype=np.float64))
    return d.mean(0) - d.std(0) > 0


def beats(a: Sequence[float], b: Sequence[float], need: int) -> bool:
    """"a beats b": per seed a > b in at least `need` seeds, and the mean of a - b over seeds exceeds its std
    over seeds (paired by seed: the same data and training noise on both sides)."""
    diff = np.asarray(a, dtype=np.float64) - np.asarray(b, dtype=np.float64)
    return in_at_least(paired_greater(a, b), need) and bool(diff.mean() - diff.std() > 0)


def exceeds(values: Sequence[float], limits: Sequence[float] | float) -> list[bool]:
    """Per seed: value > limit (a limit per seed, or one for all)."""
    lim = np.broadcast_to(np.asarray(limits, dtype=np.float64), (len(values),))
    return [bool(v > m) for v, m in zip(np.asarray(values, dtype=np.float64), lim)]


def within(values: Sequence[float], limits: Sequence[float] | float) -> list[bool]:
    """Per seed: value <= limit."""
    return [not e for e in exceeds(values, limits)]


def paired_greater(a: Sequence[float], b: Sequence[float]) -> list[bool]:
    """Per seed: a > b (the same seed's data and training noise on both sides)."""
    if len(a) != len(b):
        raise ValueError(f"paired values need the same seeds on both sides, got {len(a)} and {len(b)}")
    return [bool(x > y) for x, y in zip(a, b)]


# ---------------------------------------------------------------------- summaries over seeds
def mean_std(values: Sequence[float | None]) -> tuple[float, float]:
    """(mean, population std) over seeds, None entries left out; (nan, nan) when nothing is left, std 0 for one."""
    v = np.asarray([x for x in values if x is not None], dtype=np.float64)
    if len(v) == 0:
        return math.nan, math.nan
    return float(v.mean()), float(v.std())


def mean_pm_std(values: Sequence[float | None], digits: int = 1) -> str:
    """ "mean ± std" over seeds (population std, as `mean_std`), for a printed line or a table cell."""
    mu, sd = mean_std(values)
    return f"{mu:.{digits}f} ± {sd:.{digits}f}"


def _ranks(x: Sequence[float]) -> np.ndarray:
    """Ranks 0..n-1 with tied values sharing their mean rank (Spearman's convention; no scipy needed)."""
    x = np.asarray(x, dtype=np.float64)
    ranks = np.empty(len(x))
    ranks[np.argsort(x, kind="mergesort")] = np.arange(len(x), dtype=np.float64)
    for value in np.unique(x):
        tie = x == value
        ranks[tie] = ranks[tie].mean()
    return ranks


def spearman(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rank correlation: Pearson's correlation of the (tie-averaged) ranks.

    NaN when either side is constant: the correlation is then undefined, and a claim such as `spearman(...) > 0.9`
    is false rather than held by a 0 or a 1 put in its place.
    """
    rx, ry = _ranks(x), _ranks(y)
    if rx.std() == 0 or ry.std() == 0:
        return math.nan
    return float(np.corrcoef(rx, ry)[0, 1])


# ---------------------------------------------------------------------- three verdicts
HOLDS, FAILS, NOT_RESOLVED = "holds", "fails", "not resolved"


@dataclass(frozen=True)
class Verdict:
    """A claim's verdict: "holds", "fails" or "not resolved"; a not-resolved one names `detectable_gap`, the
    smallest difference its test could have detected. `bool(v)` is True only when it holds."""

    outcome: str
    detectable_gap: float | None = None

    def __post_init__(self):
        if self.outcome not in (HOLDS, FAILS, NOT_RESOLVED):
            raise ValueError(f"a verdict is {HOLDS!r}, {FAILS!r} or {NOT_RESOLVED!r}, got {self.outcome!r}")
        if self.outcome == NOT_RESOLVED and self.detectable_gap is None:
            raise ValueError("a not-resolved verdict names the smallest gap its test could have detected")

    def __bool__(self) -> bool:
        return self.outcome == HOLDS

    @classmethod
    def of(cls, holds: "bool | Verdict") -> "Verdict":
        """A plain true/false (a claim whose test decides it either way) as a verdict; a verdict as it is."""
        return holds if isinstance(holds, Verdict) else cls(HOLDS if holds else FAILS)


def gap_verdict(a_mean: float, a_std: float, b_mean: float, b_std: float, effect: float,
                null: bool = False) -> Verdict:
    """The verdict on "a beats b" (or, with `null=True`, on "a does not beat b by `effect` or more").

    The gap g = mean_a - mean_b is known to about s = std_a + std_b (the seed spreads of both sides: the
    interval [g - s, g + s] is where the ±1 std bands of the two leave it). Then

    - a beats b beyond the seed spread when g - s > 0;
    - a is not ahead by `effect` (the smallest gap that matters, stated with the claim) when g + s < effect;
    - otherwise the spread is too wide for either: not resolved, and s is the smallest gap the test could have
      detected (a true gap much larger than s would have shown beyond the spread).

    "a beats b" holds in the first case and fails in the second; the null claim the other way round.
    """
    if effect <= 0:
        raise ValueError(f"the effect that matters must be positive, got {effect}")
    if min(a_std, b_std) < 0 or not all(math.isfinite(x) for x in (a_mean, a_std, b_mean, b_std)):
        raise ValueError(f"means and stds must be finite (stds >= 0), got {(a_mean, a_std, b_mean, b_std)}")
    gap, spread = a_mean - b_mean, a_std + b_std
    if gap - spread > 0:
        return Verdict(FAILS if null else HOLDS)
    if gap + spread < effect:
        return Verdict(HOLDS if null else FAILS)
    return Verdict(NOT_RESOLVED, detectable_gap=spread)


def paired_verdict(a: Sequence[float], b: Sequence[float], effect: float) -> Verdict:
    """The verdict on "a beats b" with paired seeds (seed k of both trained on the same data, evaluated on the same
    episodes), from the per-seed differences d_k = a_k - b_k:

    - it holds when a is higher in every seed (d_k > 0 for every k: the course's CartPole rule);
    - it fails when a cannot be `effect` ahead even at the edge of the differences' spread,
      mean(d) + std(d) < effect;
    - otherwise it is not resolved, and the smallest gap the seeds could have detected is
      max(std(d), effect - mean(d)): a true lead that large would have put every seed ahead or shown beyond it.
    """
    a, b = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    if a.shape != b.shape or a.size == 0:
        raise ValueError(f"a paired verdict needs results for the same seeds, got {a.shape} and {b.shape}")
    if effect <= 0:
        raise ValueError(f"the effect that matters must be positive, got {effect}")
    d = a - b
    if bool((d > 0).all()):
        return Verdict(HOLDS)
    m, s = float(d.mean()), float(d.std())
    if m + s < effect:
        return Verdict(FAILS)
    return Verdict(NOT_RESOLVED, detectable_gap=max(s, effect - m))


def bound_verdict(values: Sequence[float], limit: float, below: bool = True) -> Verdict:
    """The verdict on "the mean of `values` (one per seed) is below `limit`" (above it with `below=False`).

    With m and s the mean and std over seeds: it holds when the whole band [m - s, m + s] is on the claimed side
    of the limit, fails when the whole band is on the other side, and is otherwise not resolved, with s, the
    smallest distance from the limit that the seeds' spread could have resolved. NaN values (a seed where the
    statistic is undefined) make it not resolved, with an infinite detectable gap."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        raise ValueError("bound_verdict needs at least one value")
    if not np.isfinite(v).all():
        return Verdict(NOT_RESOLVED, detectable_gap=math.inf)
    m, s = float(v.mean()), float(v.std())
    side = (limit - m) if below else (m - limit)  # > 0: the mean is on the claimed side
    if side - s > 0:
        return Verdict(HOLDS)
    if side + s < 0:
        return Verdict(FAILS)
    return Verdict(NOT_RESOLVED, detectable_gap=s)


def all_of(verdicts: Sequence[Verdict]) -> Verdict:
    """Several verdicts that must all hold: fails if one fails, holds if all hold, else not resolved (with the
    largest detectable gap among the unresolved ones)."""
    if not verdicts:
        raise ValueError("all_of needs at least one verdict")
    if any(v.outcome == FAILS for v in verdicts):
        return Verdict(FAILS)
    open_ = [v.detectable_gap for v in verdicts if v.outcome == NOT_RESOLVED]
    return Verdict(NOT_RESOLVED, detectable_gap=max(open_)) if open_ else Verdict(HOLDS)


def paired_tie_verdict(a: Sequence[float], b: Sequence[float], effect: float) -> Verdict:
    """The verdict on "a and b tie within `effect`" with paired seeds, from the per-seed differences d_k = a_k - b_k
    (mean m, std s over seeds):

    - it holds when the whole band [m - s, m + s] lies inside (-effect, effect): neither is `effect` ahead even at
      the edge of the spread;
    - it fails when the whole band lies beyond one side, m - s > effect or m + s < -effect: one is ahead by more
      than `effect` beyond the spread;
    - otherwise it is not resolved, with s, the smallest distance from ±effect the seeds' spread could resolve
      (`bound_verdict` on both sides, `all_of` the two).
    """
    if len(a) != len(b) or len(a) == 0:
        raise ValueError(f"a paired tie needs results for the same seeds (at least one), got {len(a)} and {len(b)}")
    if not effect > 0:
        raise ValueError(f"the tie's effect (the gap that matters) must be positive, got {effect}")
    d = np.subtract(np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64))
    return all_of([bound_verdict(d, effect, below=True), bound_verdict(d, -effect, below=False)])


def at_least_verdict(verdicts: Sequence[Verdict], k: int) -> Verdict:
    """Several verdicts of which at least `k` must hold (e.g. "at two jolts or more of a sweep"): holds when `k` or
    more hold; fails when even every not-resolved one holding would leave fewer than `k`; otherwise not resolved,
    and the detectable gap is the smallest at which enough of the open ones would resolve: the (k - held)-th
    smallest of their detectable gaps."""
    if not 1 <= k <= len(verdicts):
        raise ValueError(f"at_least_verdict needs 1 <= k <= {len(verdicts)} (the verdicts given), got k = {k}")
    held = sum(v.outcome == HOLDS for v in verdicts)
    open_gaps = sorted(v.detectable_gap for v in verdicts if v.outcome == NOT_RESOLVED)
    if held >= k:
        return Verdict(HOLDS)
    if held + len(open_gaps) < k:
        return Verdict(FAILS)
    return Verdict(NOT_RESOLVED, detectable_gap=open_gaps[k - held - 1])


VERDICT_LABELS = {HOLDS: "holds", FAILS: "DOES NOT HOLD", NOT_RESOLVED: "NOT RESOLVED"}  # as a claim's line shows them


def claim_line(name: str, verdict: Verdict, detail: str,
               recorded: dict[str, str] | None = None) -> tuple[str, str]:
    """(the claim's detail, the line printed for it): the detail with, for a not-resolved verdict, the smallest gap
    its test could detect; the line `  [label] name: detail`, with the recorded full run's verdict beside it when
    `recorded` (name -> verdict, a quick run's) is given. One format for the lessons and the exercises."""
    if verdict.detectable_gap is not None:
        detail += (f"; not resolved: the test could detect only a gap above {verdict.detectable_gap:.3g}"
                   if math.isfinite(verdict.detectable_gap) else "; not resolved: this run cannot test it")
    beside = ""
    if recorded is not None:
        full = recorded.get(name)
        beside = (" (not in the full-run record)" if full is None else
                  f" (full run: {full}{'' if full == verdict.outcome else ' - DIFFERS'})")
    return detail, f"  [{VERDICT_LABELS[verdict.outcome]}] {name}: {detail}{beside}"
