"""Which of lesson 6's cases a dataset looks like, read from its returns (`offline-rl dataset info`).

Lesson 6's rule (lessons/06_which_method.py) is keyed on the data's shape:
- expert data (every episode good): BC;
- whole good episodes among poor ones (few_expert, the pen's mixed-v0): filter, with %BC or the DT asked for the
  best return;
- good actions scattered over mediocre episodes, so that no episode is worth copying (the default and weak
  CartPole mixes, lesson 3b's chain): a value-based method (CQL or IQL; for continuous actions IQL, the
  package's value-based method for them), at a budget where its curve has not fallen.

Returns show whole episodes only. Quality that changes within episodes (the pen's switch-v0, where the expert and a
medium policy take turns inside every episode) gives returns like those of mixed-v0, where whole episodes are
expert or medium; the two need different methods, so where the best quarter stands far above the rest, this says
that the returns cannot tell which, and to compare both kinds with `offline-rl select`.

The thresholds were read off lesson 6's datasets (seed 0) and the shared pen stand-ins: the default and weak mixes
have a best quarter 0.42-0.47 of the return range above the rest, mixed-v0 and switch-v0 0.66-0.67; few_expert's
4 expert episodes sit 0.83 of the range above the next episode; the pen's expert sets have a normalized median
of about 126.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Mapping

import numpy as np

EXPERT_NORMALIZED_MEDIAN = 80.0  # with reference scores: a median episode this good is expert data
NARROW_SPREAD = 0.2              # without them: (q90 - q10) <= this * |median|, one policy's returns
LONE_TOP_GAP = 0.25              # the largest gap between sorted returns, as a share of their range, above the median
BEST_QUARTER_APART = 0.55        # (best quarter's mean - the rest's mean) as a share of the return range

WITHIN_EPISODES = ("Returns cannot show quality within episodes: good actions inside poor episodes (the pen's "
                   "switch-v0) look like poor episodes, so this case is a guess from whole episodes; train the "
                   "candidates and compare them offline with `offline-rl select`, then online if you can.")


@dataclass(frozen=True)
class DataCase:
    """One of lesson 6's cases: `name` (expert, few_good_episodes, good_and_poor_episodes, scattered), what the
    rule advises, and the statistic that decided it."""

    name: str
    advice: str
    reason: str


def value_method(discrete: bool) -> str:
    """Lesson 6's value-based choice: CQL or IQL on discrete actions, IQL on continuous ones."""
    return "a value-based method (CQL or IQL)" if discrete else "IQL (the value-based method for continuous actions)"


def data_case(profile: Mapping[str, Any], returns: np.ndarray, discrete: bool, ref_min_score: float | None = None,
              ref_max_score: float | None = None) -> DataCase:
    """The case of lesson 6's rule that `profile` (`OfflineDataset.profile`) and the episodes' `returns` look like.

    In order: expert (normalized median >= EXPERT_NORMALIZED_MEDIAN with reference scores, else returns within
    NARROW_SPREAD of the median); a few good episodes standing apart (a gap >= LONE_TOP_GAP of the range above the
    median); good and poor episodes (the best quarter >= BEST_QUARTER_APART of the range above the rest);
    else scattered.
    """
    returns = np.sort(np.asarray(returns, dtype=np.float64))
    q = profile["return_quantiles"]
    median, span = float(np.median(returns)), float(returns[-1] - returns[0])
    value = value_method(discrete)
    if ref_min_score is not None and ref_max_score is not None and ref_max_score != ref_min_score:
        normalized = 100.0 * (median - ref_min_score) / (ref_max_score - ref_min_score)
        if normalized >= EXPERT_NORMALIZED_MEDIAN:
            return DataCase("expert", "BC (copy the behaviour)",
                            f"the median episode scores {normalized:.0f} normalized (>= {EXPERT_NORMALIZED_MEDIAN:g})")
    elif span <= NARROW_SPREAD * max(abs(median), 1e-12) or (q[0.9] - q[0.1]) <= NARROW_SPREAD * abs(median):
        return DataCase("expert", "BC (copy the behaviour), if that one policy is good",
                        f"returns lie close together (q10-q90 {q[0.1]:.4g} .. {q[0.9]:.4g} around a median of "
                        f"{median:.4g}): one policy's data; no reference scores say whether it is an expert's")
    if span > 0 and len(returns) > 1:
        gaps = np.diff(returns)
        i = int(np.argmax(gaps))
        if gaps[i] >= LONE_TOP_GAP * span and returns[i + 1] > median:
            n_top = len(returns) - i - 1
            return DataCase("few_good_episodes", "filter: %BC, or the DT asked for the best return",
                            f"{n_top} episode(s) with returns >= {returns[i + 1]:.4g} stand apart from the rest "
                            f"(<= {returns[i]:.4g}): a gap of {gaps[i] / span:.0%} of the return range")
    best = profile["best_quarter"]
    rest = best["rest_return_mean"]
    if span > 0 and rest is not None and (best["return_mean"] - rest) >= BEST_QUARTER_APART * span:
        return DataCase("good_and_poor_episodes",
                        f"filter (%BC, the DT) if whole episodes are good or poor; {value} if the quality changes "
                        "within episodes; the returns cannot tell which, so train both and compare them",
                        f"the best quarter's mean return {best['return_mean']:.4g} is "
                        f"{(best['return_mean'] - rest) / span:.0%} of the return range above the rest's {rest:.4g}")
    return DataCase("scattered", f"{value}, at a budget where its curve has not fallen (compare budgets offline "
                                 "with `offline-rl select`)",
                    "no group of episodes stands far above the rest: good actions, if any, are scattered over "
                    "mediocre episodes")


__all__ = ["DataCase", "WITHIN_EPISODES", "data_case", "value_method"]
