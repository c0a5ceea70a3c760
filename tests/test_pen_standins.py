"""The pen stand-in sets rebuilt by offline_rl.pen_standins (`offline-rl dataset build-pen`).

Fast: small sets (a few episodes) have Minari's layout, the shared copies' metadata and 100-step episodes, are
the same for a seed, and the lesson builds what it needs into a cache when no Minari folder holds it. Where
../shared/data exists (beside the repository), the rebuilt sets match the shared copies in episodes, steps and
return distribution, within what sampling noise allows (the shared copies' random streams are unknown, so
nothing is compared bit for bit); the full sets take about a minute of CPU, so that comparison is marked slow.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import minari
import numpy as np
import pytest

from offline_rl import pen_standins
from offline_rl.cli import main
from offline_rl.course import pen
from offline_rl.data import OfflineDataset
from offline_rl.pen_protocol import EXPERT_ID, MIXED_ID, SWITCH_ID

ROOT = Path(__file__).resolve().parent.parent
SHARED = ROOT.parent / "shared" / "data"
SHARED_MINARI = SHARED / "minari"
needs_shared = pytest.mark.skipif(not SHARED_MINARI.is_dir(), reason="needs ../shared/data/minari (the shared copies)")
# Two-sample Kolmogorov-Smirnov at alpha = 0.001: D > c sqrt((n + m) / (n m)) rejects, c = sqrt(-ln(alpha / 2) / 2).
KS_ALPHA = 1e-3
MEAN_SES = 4.0  # the rebuilt mean return may differ from the shared copy's by this many standard errors


def small(dataset_id: str, episodes: int, expert_episodes: int = 0) -> pen_standins.StandinRecipe:
    """A set's own recipe with fewer episodes (a test builds it in seconds)."""
    return dataclasses.replace(pen_standins.STANDIN_SETS[dataset_id], episodes=episodes,
                               expert_episodes=expert_episodes)


def episode_returns(root: Path, dataset_id: str) -> np.ndarray:
    return np.array([float(ep.rewards.sum()) for ep in load(root, dataset_id).iterate_episodes()])


def load(root: Path, dataset_id: str):
    from offline_rl.data import load_minari

    return load_minari(dataset_id, minari_path=root, download=False)


def assert_returns_match(rebuilt: np.ndarray, shared: np.ndarray, name: str) -> None:
    """Same distribution as far as the sample sizes can tell: the means within MEAN_SES standard errors, and the
    two-sample KS distance under its critical value at KS_ALPHA."""
    n, m = len(rebuilt), len(shared)
    se = np.sqrt(rebuilt.var(ddof=1) / n + shared.var(ddof=1) / m)
    gap = abs(rebuilt.mean() - shared.mean())
    assert gap < MEAN_SES * se, f"{name}: mean return {rebuilt.mean():.0f} vs {shared.mean():.0f} ({gap / se:.1f} SE)"
    grid = np.sort(np.concatenate([rebuilt, shared]))
    cdf = lambda x: np.searchsorted(np.sort(x), grid, side="right") / len(x)
    distance = np.abs(cdf(rebuilt) - cdf(shared)).max()
    critical = np.sqrt(-np.log(KS_ALPHA / 2) / 2) * np.sqrt((n + m) / (n * m))
    assert distance < critical, f"{name}: KS distance {distance:.3f} >= {critical:.3f} (alpha {KS_ALPHA})"


def test_the_return_comparison_fails_on_another_distribution():
    """The comparison the shared-copy tests use can fail: at n = 100 against 100, a shift of 0.8 standard
    deviations (5.7 standard errors) and another shape with the same mean and std (+-1 against N(0, 1)) are
    caught; two draws of one distribution pass."""
    rng = np.random.default_rng(0)
    a, b = rng.standard_normal(100), rng.standard_normal(100)
    assert_returns_match(a, b, "same")
    with pytest.raises(AssertionError, match="KS distance"):
        assert_returns_match(a, np.where(b > 0, 1.0, -1.0), "other shape")
    with pytest.raises(AssertionError, match="SE"):
        assert_returns_match(a, b + 0.8, "shifted")


# ---------------------------------------------------------------------- the policies
def test_packaged_expert_weights_are_the_tanh_mlp():
    expert = pen_standins.load_expert()
    shapes = {k: v.shape for k, v in expert.weights.items()}
    assert shapes == {"W0": (64, 45), "b0": (64,), "W1": (64, 64), "b1": (64,), "W2": (24, 64), "b2": (24,),
                      "log_std": (24,)}
    obs = np.random.default_rng(0).standard_normal(45)
    w = expert.weights
    by_hand = w["W2"] @ np.tanh(w["W1"] @ np.tanh(w["W0"] @ obs + w["b0"]) + w["b1"]) + w["b2"]
    np.testing.assert_allclose(expert.mean(obs), by_hand, rtol=1e-12)
    action = expert.sample(obs, np.random.default_rng(1))
    assert action.dtype == np.float32 and action.shape == (24,) and np.all(np.abs(action) <= 1)
    assert (pen_standins.expert_weights_path().parent / "NOTICE.md").is_file()
    assert "Apache License" in (pen_standins.expert_weights_path().parent / "LICENSE-Apache-2.0.txt").read_text()


@pytest.mark.skipif(not (SHARED / "pen_expert_dapg.npz").is_file(), reason="needs ../shared/data/pen_expert_dapg.npz")
def test_packaged_expert_weights_are_the_shared_file():
    assert pen_standins.expert_weights_path().read_bytes() == (SHARED / "pen_expert_dapg.npz").read_bytes()


def test_medium_policy_perturbs_each_weight_matrix_by_half_its_std():
    expert = pen_standins.load_expert()
    medium = expert.perturbed()
    for name in ("W0", "W1", "W2"):
        w, noise = expert.weights[name], medium.weights[name] - expert.weights[name]
        # the std of n Gaussian draws has a relative standard error of about 1 / sqrt(2 n): 4 of them allowed
        allowed = 4 / np.sqrt(2 * w.size)
        assert abs(noise.std() / (pen_standins.MEDIUM_SCALE * w.std()) - 1) < allowed, name
    for name in ("b0", "b1", "b2", "log_std"):
        np.testing.assert_array_equal(medium.weights[name], expert.weights[name])
    np.testing.assert_array_equal(expert.perturbed().weights["W1"], medium.weights["W1"])  # one fixed draw
    assert not np.array_equal(expert.perturbed(seed=pen_standins.MEDIUM_SEED + 1).weights["W1"], medium.weights["W1"])


def test_switch_controller_alternates_in_segments_of_5_to_20_steps():
    expert = pen_standins.load_expert()
    medium = expert.perturbed()
    rng = np.random.default_rng(0)
    starters = set()
    for _ in range(50):
        controller = pen_standins.switch_controller(expert, medium, 100, rng)
        assert len(controller) == 100 and set(map(id, controller)) <= {id(expert), id(medium)}
        changes = [t for t in range(1, 100) if controller[t] is not controller[t - 1]]
        lengths = np.diff([0, *changes, 100])
        lo, hi = pen_standins.SEGMENT_STEPS
        assert np.all((lengths[:-1] >= lo) & (lengths[:-1] <= hi)) and lengths[-1] <= hi  # the last one is cut
        starters.add(controller[0] is expert)
    assert starters == {True, False}


# ---------------------------------------------------------------------- a small set, end to end
@pytest.fixture(scope="module")
def small_sets(tmp_path_factory):
    """A 4-episode mixed-v0 (1 expert episode) and a 2-episode switch-v0, built with seed 0."""
    root = tmp_path_factory.mktemp("pen_standins")
    pen_standins.build_standin(MIXED_ID, root, seed=0, recipe=small(MIXED_ID, 4, 1))
    pen_standins.build_standin(SWITCH_ID, root, seed=0, recipe=small(SWITCH_ID, 2))
    return root


def test_small_sets_have_the_layout_metadata_and_episode_length(small_sets):
    for dataset_id, episodes in ((MIXED_ID, 4), (SWITCH_ID, 2)):
        mds = load(small_sets, dataset_id)
        assert (mds.total_episodes, mds.total_steps) == (episodes, episodes * 100)
        for ep in mds.iterate_episodes():
            assert ep.observations.shape == (101, 45) and ep.observations.dtype == np.float64
            assert ep.actions.shape == (100, 24) and ep.actions.dtype == np.float32
            assert np.all(np.abs(ep.actions) <= 1) and ep.rewards.shape == (100,)
            assert not ep.terminations.any() and ep.truncations[-1] and not ep.truncations[:-1].any()
        meta = json.loads((small_sets / dataset_id / "data" / "metadata.json").read_text())
        assert meta["dataset_id"] == dataset_id
        refs = (pen_standins.REF_MIN_SCORE, pen_standins.REF_MAX_SCORE)
        assert (meta["ref_min_score"], meta["ref_max_score"]) == refs
        assert "not a public Minari dataset" in meta["description"]
        assert meta["code_permalink"] == pen_standins.EXPERT_SOURCE
        env = mds.recover_environment()
        assert (env.spec.id, env.spec.max_episode_steps) == ("AdroitHandPen-v1", 100)
        env.close()
        assert np.isfinite(minari.get_normalized_score(mds, np.array([1000.0]))).all()
        assert sorted(int(ep.id) for ep in mds.iterate_episodes()) == list(range(episodes))
    ds = OfflineDataset.from_minari(MIXED_ID, minari_path=small_sets, download=False)
    assert ds.n_episodes == 4 and len(ds) == 400


def test_small_sets_store_their_reset_seeds(small_sets):
    import h5py

    for dataset_id, episodes in ((MIXED_ID, 4), (SWITCH_ID, 2)):
        base = pen_standins.STANDIN_SETS[dataset_id].reset_seed_base
        with h5py.File(small_sets / dataset_id / "data" / "main_data.hdf5") as f:
            seeds = sorted(int(f[k].attrs["seed"]) for k in f)
        assert seeds == [base + i for i in range(episodes)]


def test_a_set_is_the_same_for_a_seed_and_differs_across_seeds():
    recipe = small(SWITCH_ID, 2)
    a, seeds_a = pen_standins.build_episodes(recipe, seed=3)
    b, seeds_b = pen_standins.build_episodes(recipe, seed=3)
    c, seeds_c = pen_standins.build_episodes(recipe, seed=4)
    assert seeds_a == seeds_b and seeds_a != seeds_c
    for x, y in zip(a, b):  # one process, one CPU: the same computation gives the same arrays
        for key in x:
            np.testing.assert_array_equal(x[key], y[key])
    assert not np.array_equal(a[0]["actions"], c[0]["actions"])


# ---------------------------------------------------------------------- the command
def test_build_pen_command_builds_says_where_and_refuses_to_overwrite(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(pen_standins.STANDIN_SETS, EXPERT_ID, small(EXPERT_ID, 2))
    out = tmp_path / "minari"
    assert main(["dataset", "build-pen", "--out", str(out), "--sets", EXPERT_ID, "--seed", "1"]) == 0
    said = capsys.readouterr().out
    assert f"--minari-path {out}" in said and f"MINARI_DATASETS_PATH={out}" in said and EXPERT_ID in said
    assert load(out, EXPERT_ID).total_episodes == 2
    for argv, words in ((["--sets", EXPERT_ID], "exists"), (["--sets", "dapg/pen/nope-v0"], "not a pen stand-in"),
                        (["--seed", "-1"], "")):
        with pytest.raises(SystemExit) as e:
            main(["dataset", "build-pen", "--out", str(out), *argv])
        assert e.value.code == 2
        assert words in capsys.readouterr().err


# ---------------------------------------------------------------------- lesson 5 on a machine without ../shared
def test_lesson_builds_the_stand_in_it_needs_into_the_cache(tmp_path, monkeypatch, capsys):
    """No Minari folder holds a pen set (no ../shared, MINARI_DATASETS_PATH empty): the lesson's data function
    builds mixed-v0 and the expert set into the cache once, says so in one line each, and reuses them."""
    monkeypatch.setitem(pen_standins.STANDIN_SETS, MIXED_ID, small(MIXED_ID, 3, 1))
    monkeypatch.setitem(pen_standins.STANDIN_SETS, EXPERT_ID, small(EXPERT_ID, 1))
    empty, cache = tmp_path / "empty", tmp_path / "cache"
    empty.mkdir()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(empty))
    ds, dataset_id, folder, why = pen.choose_dataset(None, None, quick=True, cache_dir=cache)
    assert (dataset_id, folder, ds.n_episodes) == (MIXED_ID, str(cache), 3) and "built" in why
    assert str(cache) not in why  # `why` goes into the lesson's record: no machine path
    said = [line for line in capsys.readouterr().out.splitlines() if "building" in line]
    assert len(said) == 2 and all("built in" in line for line in said)
    assert not list(cache.glob(".building-*"))  # the staging folders are gone
    again = pen.choose_dataset(None, None, quick=True, cache_dir=cache)
    assert again[1] == MIXED_ID and "building" not in capsys.readouterr().out
    given = pen.choose_dataset(EXPERT_ID, None, quick=False, cache_dir=cache)  # built above: read from the cache
    assert given[1] == EXPERT_ID and given[0].n_episodes == 1
    assert pen.choose_dataset(None, empty, quick=False, build=False) is None  # as before, without building


# ---------------------------------------------------------------------- against the shared copies
@needs_shared
def test_rebuilt_expert_set_matches_the_shared_copy(tmp_path):
    """The 25-episode expert set (seconds): the same episodes and steps, the same return distribution."""
    pen_standins.build_standin(EXPERT_ID, tmp_path, seed=0)
    rebuilt, shared = load(tmp_path, EXPERT_ID), load(SHARED_MINARI, EXPERT_ID)
    assert (rebuilt.total_episodes, rebuilt.total_steps) == (shared.total_episodes, shared.total_steps)
    assert_returns_match(episode_returns(tmp_path, EXPERT_ID), episode_returns(SHARED_MINARI, EXPERT_ID),
                         EXPERT_ID)


@pytest.fixture(scope="module")
def full_sets(tmp_path_factory):
    """All four sets, built once with seed 0 (about a minute of CPU)."""
    root = tmp_path_factory.mktemp("pen_full")
    pen_standins.build_standins(root, seed=0, progress_bar=False)
    return root


@pytest.mark.slow
@needs_shared
@pytest.mark.parametrize("dataset_id", list(pen_standins.STANDIN_SETS))
def test_rebuilt_sets_match_the_shared_copies(full_sets, dataset_id):
    rebuilt, shared = load(full_sets, dataset_id), load(SHARED_MINARI, dataset_id)
    assert (rebuilt.total_episodes, rebuilt.total_steps) == (shared.total_episodes, shared.total_steps)
    for key in ("dataset_id", "ref_min_score", "ref_max_score", "env_spec", "observation_space", "action_space"):
        assert rebuilt.storage.metadata[key] == shared.storage.metadata[key], key
    assert_returns_match(episode_returns(full_sets, dataset_id), episode_returns(SHARED_MINARI, dataset_id),
                         dataset_id)
