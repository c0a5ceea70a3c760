"""Lesson 3's comparisons on the narrow and misleading data: the tie statistic of the broad data's AWR-vs-greedy claim,
the narrow data where the greedy argmax can meet the rarely taken action, the two IQL policies of one set of networks,
and %BC's kept episodes. Correctness only: whether a claim holds is the full run's record's to say."""

import numpy as np
import pytest
import torch

from offline_rl.algos import bc
from offline_rl.course import cartpole, claims
from offline_rl.course.which_method import RETURN_EFFECT, TOP_FRACTION


def test_paired_tie_verdict_has_three_outcomes():
    # differences 0, +5, -5 (mean 0, std 4.1): within ±25 at the edge of the spread
    assert claims.paired_tie_verdict([100, 105, 95], [100, 100, 100], effect=25).outcome == claims.HOLDS
    # a ahead by 100 in every seed: the band lies wholly beyond +25, so no tie; and the other way round
    assert claims.paired_tie_verdict([500, 500, 490], [400, 400, 400], effect=25).outcome == claims.FAILS
    assert claims.paired_tie_verdict([400, 400, 400], [500, 500, 490], effect=25).outcome == claims.FAILS
    # differences 0, 0, -60 (mean -20, std 28.3): the band [-48, 8] crosses -25: not resolved, gap = the std
    v = claims.paired_tie_verdict([500, 500, 440], [500, 500, 500], effect=25)
    assert v.outcome == claims.NOT_RESOLVED
    assert v.detectable_gap == pytest.approx(np.std([0.0, 0.0, -60.0]))
    # exactly equal policies tie at any positive effect
    assert claims.paired_tie_verdict([500.0] * 5, [500.0] * 5, effect=RETURN_EFFECT).outcome == claims.HOLDS


def test_paired_tie_verdict_rejects_bad_input():
    with pytest.raises(ValueError, match="same seeds"):
        claims.paired_tie_verdict([1, 2], [1], effect=25)
    with pytest.raises(ValueError, match="same seeds"):
        claims.paired_tie_verdict([], [], effect=25)
    with pytest.raises(ValueError, match="positive"):
        claims.paired_tie_verdict([1, 2], [1, 2], effect=0)


def test_narrow_data_holds_the_rare_action_rarely_and_in_both_directions():
    """The narrow data is what the lesson says: the heuristic's action in ~95% of the steps, the other one in ~5%
    (random_fraction / 2), so both actions occur (AWR can only reweight them) and one of them rarely."""
    ds = cartpole.dataset(seed=0, **cartpole.NARROW)
    assert ds.n_episodes == cartpole.NARROW["episodes"]
    heuristic = cartpole.behaviour_actions(ds)
    rare_share = float((ds.actions.cpu().long() != heuristic).double().mean())
    expected = cartpole.NARROW["random_fraction"] / 2
    # ~9,700 steps: the share's standard error is sqrt(0.05 * 0.95 / 9700) = 0.0022; 0.02 is 9 of them
    assert abs(rare_share - expected) < 0.02, rare_share
    assert set(ds.actions.cpu().tolist()) == {0, 1}


def test_iql_on_narrow_data_gives_both_policies_from_the_same_networks():
    """run_job on the narrow data, as the lesson calls it: the AWR return, the greedy return (evaluated on the
    same episodes), and where the argmax falls; the greedy policy is argmax_a Q(s, a) of the trained Q."""
    ds = cartpole.dataset(seed=0, **cartpole.NARROW)
    r = cartpole.run("iql", ds, steps=20, seed=0, batch_size=32, log_every=10, eval_episodes=2, keep_agent=True,
                     expectile=0.7, target_tau=0.1, extra_policies=("greedy",))
    assert set(r.extra_returns) == {"greedy"}
    assert np.isfinite(r.final_return) and np.isfinite(r.extra_returns["greedy"])
    obs = ds.observations[:64]
    greedy = r.agent.act(obs, extraction="greedy")
    assert torch.equal(greedy.cpu(), r.agent.q_values(obs).argmax(-1).cpu())
    cov = cartpole.action_coverage(r.agent.q_values(ds.observations), ds)
    assert 0.0 <= cov["greedy_rare_fraction"] <= 1.0
    assert cov["behaviour_rare_probability"] == pytest.approx(cartpole.NARROW["random_fraction"] / 2)

    job = cartpole.run_job("iql", seed=0, steps=20, data=cartpole.NARROW, batch_size=32, log_every=10,
                           eval_episodes=2, expectile=0.7, target_tau=0.1, extra_policies=("greedy",))
    assert "greedy" in job.extra_returns and "coverage" in job.diagnostics and job.agent is None


def test_filtered_bc_on_misleading_data_clones_its_best_quarter():
    """%BC as the lesson configures it keeps at least a quarter of the misleading data's episodes, each at least as
    good as every one it drops, and cartpole.run trains BC on those (not on the whole data)."""
    ds = cartpole.dataset(seed=0, **cartpole.MISLEADING)
    config = bc.BCConfig(normalize_obs=False, top_fraction=TOP_FRACTION)
    kept = bc.training_data(ds, config)
    returns = ds.episode_returns()
    threshold = kept.metadata["episode_filter"]["return_threshold"]
    assert kept.n_episodes >= int(TOP_FRACTION * ds.n_episodes)
    assert int((returns >= threshold).sum()) == kept.n_episodes
    assert float(kept.episode_returns().min()) >= float(returns[returns < threshold].max())
    # the same seed trained on all the data and on the kept quarter draws other batches: other weights
    plain = cartpole.run("bc", ds, steps=30, seed=0, batch_size=32, log_every=10, eval_episodes=2,
                         keep_agent=True, normalize_obs=False)
    filtered = cartpole.run("bc", ds, steps=30, seed=0, batch_size=32, log_every=10, eval_episodes=2,
                            keep_agent=True, normalize_obs=False, top_fraction=TOP_FRACTION)
    assert filtered.config["top_fraction"] == TOP_FRACTION
    assert any(not torch.equal(p, q) for p, q in zip(plain.agent.actor.parameters(), filtered.agent.actor.parameters()))
