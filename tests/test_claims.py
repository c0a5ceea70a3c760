"""The statistics behind lessons 0-2's claims, on hand-made numbers: each can fail, and fails when it should."""

import numpy as np
import pytest

from offline_rl.course import claims


def test_seeds_needed_is_four_of_five_and_all_of_three():
    assert [claims.seeds_needed(n) for n in (1, 2, 3, 4, 5, 10)] == [1, 2, 3, 4, 4, 8]
    with pytest.raises(ValueError):
        claims.seeds_needed(0)


def test_in_at_least_counts_seeds():
    assert claims.in_at_least([True, True, False, True, True], 4)
    assert not claims.in_at_least([True, False, False, True, True], 4)
    assert claims.k_of_n([True, False, True]) == "2 of 3 seeds"


def test_exceeds_within_and_paired():
    assert claims.exceeds([101, 99, 1e7], 100) == [True, False, True]
    assert claims.exceeds([50, 50], [40, 60]) == [True, False]  # a limit per seed
    assert claims.within([100, 100.5], 100) == [True, False]  # the limit itself is within
    assert claims.paired_greater([3, 1, 2], [1, 2, 2]) == [True, False, False]
    with pytest.raises(ValueError):
        claims.paired_greater([1, 2], [1])


def test_mean_minus_std():
    assert claims.mean_minus_std([2.0, 4.0]) == pytest.approx(2.0)  # mean 3, population std 1
    np.testing.assert_allclose(claims.mean_minus_std([[0, 1], [2, 1]]), [0.0, 1.0])


def test_relative_and_excess_drop():
    expert = np.array([[500, 450, 250], [500, 500, 300.0]])
    clone = np.array([[400, 200, 100], [500, 250, 150.0]])
    np.testing.assert_allclose(claims.relative_drop(expert), [[0, 0.1, 0.5], [0, 0, 0.4]])
    np.testing.assert_allclose(claims.excess_drop(clone, expert), [[0, 0.4, 0.25], [0, 0.5, 0.3]])
    with pytest.raises(ValueError):
        claims.relative_drop([[0, 1]])  # nothing to be relative to
    with pytest.raises(ValueError):
        claims.relative_drop([1, 2])  # not (seeds, jolts)


def test_beyond_spread_fails_on_one_lucky_seed():
    consistent = np.array([[0, 0.30], [0, 0.25], [0, 0.35], [0, 0.20], [0, 0.30]])
    assert claims.beyond_spread(consistent).tolist() == [False, True]
    one_lucky = np.array([[0, 0.9], [0, -0.05], [0, 0.0], [0, 0.05], [0, -0.1]])  # mean 0.16, std 0.37
    assert claims.beyond_spread(one_lucky).tolist() == [False, False]


def test_beats_needs_the_seeds_and_the_spread():
    assert claims.beats([10, 11, 12, 13, 14], [1, 2, 3, 4, 5], need=4)
    assert not claims.beats([10, 11, 12, 13, 1], [1, 2, 3, 4, 50], need=4)  # 4 of 5, but one seed swamps the mean
    assert not claims.beats([2, 2, 2, 2, 9], [1, 1, 1, 3, 3], need=4)  # ahead in 4, the spread swamps it
    assert not claims.beats([1.0, 1.0], [1.0, 1.0], need=1)  # a tie beats nothing


def test_gap_verdict_has_three_outcomes_and_names_the_detectable_gap():
    # IQL vs BC on the pen's expert set (issue 27): gap 6.1, spread 12.7 + 6.1 = 18.8 > the 10 points that matter
    open_ = claims.gap_verdict(102.9, 12.7, 96.8, 6.1, effect=10.0)
    assert open_.outcome == claims.NOT_RESOLVED and not open_ and abs(open_.detectable_gap - 18.8) < 1e-9
    assert claims.gap_verdict(102.9, 12.7, 96.8, 6.1, effect=10.0, null=True).outcome == claims.NOT_RESOLVED
    # %BC vs BC on mixed-v0: 58.8 +- 11.0 against 14.3 +- 5.2, far beyond the spread
    assert claims.gap_verdict(58.8, 11.0, 14.3, 5.2, effect=10.0).outcome == claims.HOLDS
    assert claims.gap_verdict(58.8, 11.0, 14.3, 5.2, effect=10.0, null=True).outcome == claims.FAILS
    # a tight tie: a cannot be 10 ahead even at the edge of the spread
    assert claims.gap_verdict(50.0, 1.0, 49.0, 1.0, effect=10.0).outcome == claims.FAILS
    assert claims.gap_verdict(50.0, 1.0, 49.0, 1.0, effect=10.0, null=True).outcome == claims.HOLDS
    with pytest.raises(ValueError):
        claims.gap_verdict(1.0, 1.0, 0.0, 1.0, effect=0.0)
    with pytest.raises(ValueError):
        claims.gap_verdict(float("nan"), 1.0, 0.0, 1.0, effect=1.0)


def test_all_of_and_verdict_of():
    h, f = claims.Verdict(claims.HOLDS), claims.Verdict(claims.FAILS)
    o1, o2 = claims.Verdict(claims.NOT_RESOLVED, 3.0), claims.Verdict(claims.NOT_RESOLVED, 7.0)
    assert claims.all_of([h, h]).outcome == claims.HOLDS
    assert claims.all_of([h, o1, f]).outcome == claims.FAILS
    assert claims.all_of([h, o1, o2]) == claims.Verdict(claims.NOT_RESOLVED, 7.0)
    assert claims.Verdict.of(True) == h and claims.Verdict.of(False) == f and claims.Verdict.of(o1) is o1
    with pytest.raises(ValueError):
        claims.Verdict(claims.NOT_RESOLVED)  # a not-resolved verdict must say what its test could detect
    with pytest.raises(ValueError):
        claims.Verdict("maybe")


def test_bound_verdict_reads_the_whole_band_against_the_limit():
    # regrets of 2, 4, 6 % (mean 4, std 1.63): the whole band under 10
    assert claims.bound_verdict([2.0, 4.0, 6.0], 10.0).outcome == claims.HOLDS
    # 20, 30, 40: the whole band over 10
    assert claims.bound_verdict([20.0, 30.0, 40.0], 10.0).outcome == claims.FAILS
    # 0 and 20: mean 10, std 10: not resolved, and the std is the gap it could have told
    open_ = claims.bound_verdict([0.0, 20.0], 10.0)
    assert open_.outcome == claims.NOT_RESOLVED and abs(open_.detectable_gap - 10.0) < 1e-12
    # above: Spearman 0.7, 0.8, 0.9 against the goal 0.6
    assert claims.bound_verdict([0.7, 0.8, 0.9], 0.6, below=False).outcome == claims.HOLDS
    assert claims.bound_verdict([0.1, 0.2, 0.3], 0.6, below=False).outcome == claims.FAILS
    # an undefined statistic in one seed cannot make a claim hold
    assert claims.bound_verdict([0.9, float("nan")], 0.6, below=False).outcome == claims.NOT_RESOLVED
    with pytest.raises(ValueError):
        claims.bound_verdict([], 1.0)


def test_paired_verdict_holds_in_every_seed_fails_short_of_the_effect():
    assert claims.paired_verdict([500, 480, 490], [400, 470, 300], effect=25).outcome == claims.HOLDS
    # a tie: differences 0, +5, -5 (mean 0, std 4.1): a cannot be 25 ahead
    assert claims.paired_verdict([100, 105, 95], [100, 100, 100], effect=25).outcome == claims.FAILS
    # ahead on average but behind in one seed, with a wide spread: not resolved
    v = claims.paired_verdict([500, 500, 100], [300, 300, 300], effect=25)
    assert v.outcome == claims.NOT_RESOLVED and v.detectable_gap == pytest.approx(np.std([200, 200, -200]))
    with pytest.raises(ValueError):
        claims.paired_verdict([1, 2], [1], effect=25)
