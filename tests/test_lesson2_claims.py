"""Lesson 2's filtered BC and the form of its claims: %BC (BC with `top_fraction` < 1) trained through
`cartpole.run` clones only the best episodes, and the recorded full run gives every claim a verdict, states each
comparison's effect and names each not-resolved claim's detectable gap. Which verdict a claim gets is the record's
to say, not a test's."""

import json
from pathlib import Path

import pytest

from offline_rl.course import cartpole, find_lesson
from offline_rl.course.which_method import RETURN_EFFECT, TOP_FRACTION

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def misleading_data():
    return cartpole.dataset(seed=0, **cartpole.MISLEADING)


@pytest.mark.parametrize("top_fraction", [TOP_FRACTION, 1.0])
def test_filtered_bc_through_the_course_run_clones_only_the_best_episodes(misleading_data, top_fraction,
                                                                          monkeypatch):
    """The sampler `cartpole.run` trains BC with draws from BC's `training_data`: the best quarter of the episodes
    under %BC (ties kept), the whole log for plain BC."""
    seen = []
    real_train = cartpole.train

    def recording_train(agent, sampler, *args, **kwargs):
        data = sampler.dataset
        seen.append((len(data), data.n_episodes, float(data.episode_returns().min())))
        return real_train(agent, sampler, *args, **kwargs)

    monkeypatch.setattr(cartpole, "train", recording_train)
    cartpole.run("bc", misleading_data, steps=2, seed=0, batch_size=32, log_every=1, eval_episodes=1,
                 normalize_obs=False, top_fraction=top_fraction)
    expected = misleading_data.top_episodes(top_fraction) if top_fraction < 1 else misleading_data
    assert seen == [(len(expected), expected.n_episodes, float(expected.episode_returns().min()))]
    if top_fraction < 1:  # a real filter: fewer episodes, all at or above the rest's best return
        assert expected.n_episodes < misleading_data.n_episodes
        returns = misleading_data.episode_returns()
        assert float(expected.episode_returns().min()) >= float(returns.median())


def test_the_record_gives_every_claim_a_verdict_an_effect_and_a_detectable_gap():
    """bench/results' lesson 2 record: three verdicts, the effect stated in every comparison, the detectable gap of
    every not-resolved claim (the claims' form, not their outcome)."""
    record = json.loads((ROOT / "bench" / "results" / find_lesson(2).record).read_text())
    if "verdicts" not in record:
        pytest.skip("the lesson 2 record predates three verdicts: rerun `offline-rl lesson 2` and record it")
    verdicts, details = record["verdicts"], record["claim_details"]
    assert set(verdicts) == set(record["claims"]) == set(details)
    assert set(verdicts.values()) <= {"holds", "fails", "not resolved"}
    assert {"misleading_cql_beats_filtered_bc", "misleading_cql_beats_bc"} <= set(verdicts)
    for name, outcome in verdicts.items():
        assert record["claims"][name] == (outcome == "holds"), name
        if outcome == "not resolved":
            assert name in record["detectable_gaps"] and "could detect only a gap above" in details[name], name
        if "_beats_" in name or name.endswith(("_costs_return", "_improves_return")):
            assert f"under {RETURN_EFFECT:g}, the smallest gap that matters" in details[name], name
    design = record["numbers"]["design"]
    assert design["return_effect"] == RETURN_EFFECT and design["top_fraction"] == TOP_FRACTION
    assert "misleading/%BC" in record["numbers"] and "narrow/%BC" not in record["numbers"]
