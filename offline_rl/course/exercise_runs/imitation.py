"""The imitation baselines of exercises 1 and 2, and their claims against them with three verdicts.

The course's rule: every "beats" is against the strongest simple baseline on the same data, seeds and budget: BC,
and filtered BC (%BC: BC on the best quarter of the episodes by return, ties kept) where the episodes' quality is
mixed. Both are trained as lessons 2, 3 and 6 train them (`which_method.METHOD_SETTINGS`: raw observations; %BC at
lesson 6's `TOP_FRACTION`), by `cartpole.run_job` on the seed's own data. Each claim that a method beats another gets
one of three verdicts, as a lesson's claims do (`claims.paired_verdict` with lesson 6's `RETURN_EFFECT`, 25 return
points): holds, fails, or not resolved with the smallest gap the seeds could have detected. A quick run shows, beside
each of its verdicts, the one the solution's recorded full run gave (its budget is too small for the findings).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import numpy as np

from offline_rl.course import cartpole, claims
from offline_rl.course.which_method import METHOD_SETTINGS, RETURN_EFFECT, TOP_FRACTION
from offline_rl.parallel import run_parallel
from offline_rl.utils import read_json

IMITATORS = {"BC": "bc", "%BC": "filtered_bc"}  # label -> lesson 6's method key (its METHOD_SETTINGS)

__all__ = ["IMITATORS", "RETURN_EFFECT", "TOP_FRACTION", "ExerciseClaims", "filtered_bc_kept", "imitation_returns"]


def imitation_returns(seeds: Sequence[int], steps: int, data: dict[str, Any], batch_size: int, eval_episodes: int,
                      workers: int | None = None) -> dict[str, list[float]]:
    """BC and %BC on `cartpole.dataset(seed=s, **data)` for every seed, with the budget of the exercise's own runs:
    {"BC": final greedy return per seed, "%BC": ...}. `workers` as `run_parallel` (1: one after another in this
    process); BC's jobs come first, so BC's runs are the calls the exercises made before %BC was added."""
    jobs = [dict(algo="bc", seed=s, steps=steps, data=data, batch_size=batch_size, eval_episodes=eval_episodes,
                 **METHOD_SETTINGS[method]) for method in IMITATORS.values() for s in seeds]
    results = run_parallel(cartpole.run_job, jobs, workers=workers, desc="BC and %BC")
    n = len(seeds)
    return {label: [r.final_return for r in results[k * n:(k + 1) * n]] for k, label in enumerate(IMITATORS)}


def filtered_bc_kept(seeds: Sequence[int], data: dict[str, Any]) -> list[dict[str, Any]]:
    """What %BC clones of each seed's data (`OfflineDataset.top_episodes`' record: episodes and transitions kept of
    all, the return threshold, the kept and the whole data's mean return)."""
    return [dict(cartpole.dataset(seed=s, **data).top_episodes(TOP_FRACTION).metadata["episode_filter"])
            for s in seeds]


def kept_text(kept: Sequence[dict[str, Any]]) -> str:
    """One line: what %BC kept over the seeds."""
    return (f"%BC clones the best {TOP_FRACTION:g} of the episodes by return (ties kept): "
            f"{[k['episodes_kept'] for k in kept]} of {[k['episodes_total'] for k in kept]} episodes, "
            f"{[round(k['transitions_kept'] / k['transitions_total'], 2) for k in kept]} of the transitions, "
            f"mean return {[round(k['kept_return_mean'], 1) for k in kept]} (all episodes: "
            f"{[round(k['return_mean'], 1) for k in kept]})")


class ExerciseClaims:
    """An exercise's claims: each printed with its verdict as a lesson prints it, and kept for its record.

    `record` is the solution's full-run record (a JSON file in bench/results); in a quick run each claim's line shows
    that record's verdict beside this run's."""

    def __init__(self, record: Path, quick: bool):
        self.record = Path(record)
        self.quick = quick
        self.verdicts: dict[str, str] = {}
        self.detectable_gaps: dict[str, float] = {}
        self.details: dict[str, str] = {}
        self.recorded: dict[str, str] | None = None
        if quick and self.record.is_file():
            self.recorded = dict(read_json(self.record).get("verdicts") or {})

    def claim(self, name: str, verdict: claims.Verdict, detail: str) -> None:
        """Record and print one claim's verdict (a not-resolved one with the smallest gap its test could detect)."""
        self.verdicts[name] = verdict.outcome
        if verdict.detectable_gap is not None:
            self.detectable_gaps[name] = verdict.detectable_gap
        self.details[name], line = claims.claim_line(name, verdict, detail, self.recorded)  # as a lesson prints it
        print(line)

    def beats(self, name: str, a: Sequence[float], b: Sequence[float], what: str,
              effect: float = RETURN_EFFECT) -> claims.Verdict:
        """Claim "a beats b", paired by seed (seed k of both on the same data and evaluation episodes), with its
        three-way verdict (`claims.paired_verdict`), the effect that matters and the per-seed numbers."""
        verdict = claims.paired_verdict(a, b, effect=effect)
        diff = np.subtract(a, b)
        self.claim(name, verdict,
                   f"{what}: {[round(float(x), 1) for x in a]} vs {[round(float(x), 1) for x in b]} (higher in "
                   f"{claims.k_of_n(claims.paired_greater(a, b))}; mean difference {diff.mean():.3g} ± "
                   f"{diff.std():.3g}; holds if higher in every seed, fails if the difference's mean + std is under "
                   f"{effect:g}, the smallest gap that matters)")
        return verdict

    def fields(self) -> dict[str, Any]:
        """The record's part: the verdicts, the detectable gaps of the unresolved ones, each claim's detail, and in a
        quick run the claims whose verdict is not the recorded full run's."""
        out: dict[str, Any] = {"claims": {k: v == claims.HOLDS for k, v in self.verdicts.items()},
                               "verdicts": dict(self.verdicts), "detectable_gaps": dict(self.detectable_gaps),
                               "claim_details": dict(self.details), "return_effect": RETURN_EFFECT}
        if self.recorded is not None:
            out["differs_from_record"] = [k for k, v in self.verdicts.items() if self.recorded.get(k) != v]
        return out

    def summary_line(self) -> str:
        """How many claims hold, fail and are not resolved (and, quick, how many differ from the full run)."""
        counts = {o: sum(v == o for v in self.verdicts.values()) for o in (claims.HOLDS, claims.FAILS,
                                                                          claims.NOT_RESOLVED)}
        line = (f"{counts[claims.HOLDS]}/{len(self.verdicts)} claims hold, {counts[claims.FAILS]} fail, "
                f"{counts[claims.NOT_RESOLVED]} not resolved")
        if self.recorded is not None:
            differ = self.fields()["differs_from_record"]
            line += (f"; this was a quick run: {len(differ)} of {len(self.verdicts)} come out differently from the "
                     f"solution's recorded full run (bench/results/{self.record.name}), whose verdicts are the "
                     "exercise's findings")
        return line
