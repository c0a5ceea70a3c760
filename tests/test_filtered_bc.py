"""Filtered behaviour cloning (%BC): `OfflineDataset.top_episodes`, bc's `top_fraction`, and the CLI."""

import json
import math

import gymnasium as gym
import numpy as np
import pytest
import torch

from offline_rl.algos import bc
from offline_rl.cli import main
from offline_rl.collect import cartpole_heuristic, collect
from offline_rl.data import DatasetSpec, EpochSampler, OfflineDataset
from offline_rl.training import train

# Hand-made episodes: (return, length). Returns 9 tie three times (episodes 1, 3, 6).
EPISODES = [(5.0, 3), (9.0, 2), (1.0, 4), (9.0, 1), (3.0, 2), (7.0, 3), (9.0, 2), (2.0, 1)]


def _episodes(spec=EPISODES, obs_dim=2, discrete=True):
    """Episodes whose rewards sum to the given returns; observation row = (episode, step)."""
    eps = []
    for i, (ret, n) in enumerate(spec):
        obs = np.array([[i, t] for t in range(n + 1)], dtype=np.float32)[:, :obs_dim]
        actions = (np.arange(n) + i) % 2 if discrete else np.full((n, 1), 0.1 * i - 0.3, dtype=np.float32)
        term = np.zeros(n, dtype=bool)
        term[-1] = True
        eps.append({"observations": obs, "actions": actions, "rewards": np.full(n, ret / n),
                    "terminations": term, "truncations": np.zeros(n, dtype=bool)})
    return eps


def _dataset(spec=EPISODES, discrete=True):
    box = gym.spaces.Box(-100, 100, (2,), np.float32)
    act = gym.spaces.Discrete(2) if discrete else gym.spaces.Box(-1, 1, (1,), np.float32)
    return OfflineDataset.from_episodes(_episodes(spec, discrete=discrete), box, act)


@pytest.mark.parametrize("fraction, kept", [
    (1.0, [0, 1, 2, 3, 4, 5, 6, 7]),
    (0.875, [0, 1, 3, 4, 5, 6, 7]),  # k = 7: return >= 2 (only the episode of return 1 goes)
    (0.5, [1, 3, 5, 6]),  # k = 4: the three 9s and the 7
    (0.3, [1, 3, 6]),  # k = floor(2.4) = 2: the 2nd best return is 9, so all three 9s stay (ties kept)
    (0.125, [1, 3, 6]),  # k = 1: still the three tied 9s
    (0.01, [1, 3, 6]),  # floor(0.08) = 0 rounds up to one episode, and its ties
])
def test_top_episodes_keeps_the_right_episodes_ties_included(fraction, kept):
    ds = _dataset()
    top = ds.top_episodes(fraction)
    returns = np.array([r for r, _ in EPISODES], dtype=np.float32)
    assert top.n_episodes == len(kept)
    assert top.episode_returns().tolist() == returns[kept].tolist()  # in the data's order
    # the kept transitions are exactly those episodes' rows (observation column 0 is the episode index)
    assert top.observations[:, 0].long().unique().tolist() == kept
    assert torch.equal(top.actions, torch.cat([ds.episode(i)["actions"] for i in kept]))
    assert top.episode_lengths.tolist() == [EPISODES[i][1] for i in kept]
    assert top.timesteps.tolist() == [t for i in kept for t in range(EPISODES[i][1])]
    rec = top.metadata["episode_filter"]
    assert rec["episodes_kept"] == len(kept) and rec["episodes_total"] == len(EPISODES)
    assert rec["transitions_kept"] == sum(EPISODES[i][1] for i in kept) == len(top)
    assert rec["transitions_total"] == len(ds)
    assert rec["return_threshold"] == min(returns[kept])
    assert math.isclose(rec["kept_return_mean"], float(returns[kept].mean()), rel_tol=1e-6)


def test_top_episodes_depends_on_the_returns_not_the_order_and_rounds_robustly():
    shuffled = [EPISODES[i] for i in np.random.default_rng(0).permutation(len(EPISODES))]
    for fraction in (0.3, 0.5, 0.875):
        assert sorted(_dataset(shuffled).top_episodes(fraction).episode_returns().tolist()) == \
            sorted(_dataset().top_episodes(fraction).episode_returns().tolist())
    # 0.29 * 100 is 28.999999999999996 in floating point: still 29 episodes of 100 distinct returns
    ds = _dataset([(float(r), 1) for r in range(100)])
    assert ds.top_episodes(0.29).n_episodes == 29 and ds.top_episodes(0.29).metadata["episode_filter"][
        "return_threshold"] == 71.0
    assert ds.top_episodes(0.29) is ds.top_episodes(0.29)  # cached: the seeds of a stacked run share it


@pytest.mark.parametrize("bad", [0, 0.0, -0.1, 1.5, float("nan"), float("inf"), True, "0.5", None])
def test_invalid_fractions_are_clear_errors(bad):
    ds = _dataset()
    with pytest.raises(ValueError, match=r"top_fraction must be a number in \(0, 1\]"):
        ds.top_episodes(bad)
    with pytest.raises(ValueError, match=r"top_fraction must be a number in \(0, 1\]"):
        bc.make_agent(DatasetSpec.from_dataset(ds), "cpu", dataset=ds, top_fraction=bad)


def _trained(ds, steps=15, **overrides):
    torch.manual_seed(0)
    agent = bc.make_agent(DatasetSpec.from_dataset(ds), "cpu", dataset=ds, batch_size=4, **overrides)
    sampler = bc.make_sampler(ds, agent, seed=0) if "top_fraction" in overrides else EpochSampler(ds, 4, seed=0)
    train(agent, sampler, steps, progress=False)
    return agent


@pytest.mark.parametrize("discrete", [True, False])
def test_top_fraction_one_is_plain_bc_and_a_smaller_one_is_not(discrete):
    """Same seed, same steps: fraction 1.0 ends with plain BC's parameters (discrete and continuous actions,
    with the normalizer and dropout of the corl preset); 0.5 trains on other data and ends elsewhere."""
    ds = _dataset(discrete=discrete)
    plain = _trained(ds, preset="corl").state_dict()
    same = _trained(ds, preset="corl", top_fraction=1.0).state_dict()
    other = _trained(ds, preset="corl", top_fraction=0.5).state_dict()
    for name, value in plain["nets"]["actor"].items():
        assert torch.equal(value, same["nets"]["actor"][name]), name
    assert any(not torch.equal(v, other["nets"]["actor"][k]) for k, v in plain["nets"]["actor"].items())


def test_the_normalizer_is_fitted_on_the_kept_episodes():
    ds = _dataset(discrete=False)
    agent = bc.make_agent(DatasetSpec.from_dataset(ds), "cpu", dataset=ds, normalize_obs=True, top_fraction=0.5)
    mean, std = ds.top_episodes(0.5).obs_stats()
    assert torch.allclose(agent.normalizer.mean, mean) and torch.allclose(agent.normalizer.std, std)
    assert not torch.allclose(mean, ds.obs_stats()[0])  # the check can fail: the kept data differ


def test_filtered_bc_copies_the_good_policy_better_than_bc_on_mixed_cartpole():
    """8 episodes of the heuristic (return 100, the cap here) among 72 of its opposite (about 9 steps): BC
    copies the mixture, %BC (the best 10% = exactly the heuristic's episodes) the heuristic."""
    kw = {"max_episode_steps": 100}
    good = collect("CartPole-v1", 8, policy="heuristic", seed=1, env_kwargs=kw).episodes
    bad = collect("CartPole-v1", 72, policy="heuristic", seed=2, env_kwargs=kw,
                  act_fn=lambda obs, rng: 1 - cartpole_heuristic(obs, rng)).episodes
    eps = good + bad
    env = gym.make("CartPole-v1", **kw)
    ds = OfflineDataset.from_episodes([eps[i] for i in np.random.default_rng(0).permutation(len(eps))],
                                      env.observation_space, env.action_space)
    top = ds.top_episodes(0.1)
    best_left_out = ds.episode_returns().sort(descending=True).values[len(good)]
    assert top.n_episodes == len(good) and bool(top.episode_returns().min() > best_left_out)
    held_out = collect("CartPole-v1", 4, policy="heuristic", seed=3, env_kwargs=kw).episodes
    obs = torch.as_tensor(np.concatenate([e["observations"][:-1] for e in held_out]))
    actions = torch.as_tensor(np.concatenate([e["actions"] for e in held_out]))
    agreement = {}
    for fraction in (1.0, 0.1):
        torch.manual_seed(0)
        agent = bc.make_agent(DatasetSpec.from_dataset(ds), "cpu", dataset=ds, hidden=(64,), lr=3e-3,
                              batch_size=128, normalize_obs=True, top_fraction=fraction)
        train(agent, bc.make_sampler(ds, agent, seed=0), 200, progress=False)
        agreement[fraction] = agent.action_accuracy(obs, actions)
    assert agreement[0.1] > agreement[1.0] + 0.05, agreement


def test_train_and_stacked_seeds_record_what_was_kept_and_bad_fractions_write_nothing(minari_tmp, tmp_path,
                                                                                      capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "8", "--id", "test/fbc-v0"]) == 0
    run = ["train", "bc", "--dataset", "test/fbc-v0", "--steps", "10", "--eval-every", "0", "--final-episodes", "1"]
    assert main(run + ["--set", "top_fraction=0.25", "--out", str(tmp_path / "one")]) == 0
    out = capsys.readouterr().out
    ds = OfflineDataset.from_minari("test/fbc-v0")
    expected = ds.top_episodes(0.25).metadata["episode_filter"]
    recorded = json.loads((tmp_path / "one" / "run.json").read_text())
    summary = json.loads((tmp_path / "one" / "summary.json").read_text())
    assert recorded["config"]["top_fraction"] == 0.25
    assert recorded["episode_filter"] == summary["episode_filter"] == expected
    assert f"{expected['episodes_kept']} of 8 episodes" in out
    # --seeds: stacked (the seeds share one filtered dataset), each seed's folder records the filter
    assert main(run + ["--set", "top_fraction=0.25", "--seeds", "0,1", "--out", str(tmp_path / "seeds")]) == 0
    assert json.loads((tmp_path / "seeds" / "summary.json").read_text())["mode"] == "stacked"
    assert json.loads((tmp_path / "seeds" / "seed_1" / "summary.json").read_text())["episode_filter"] == expected
    capsys.readouterr()
    for bad in ("0", "1.5", "NaN"):
        with pytest.raises(SystemExit) as e:
            main(run + ["--set", f"top_fraction={bad}", "--out", str(tmp_path / f"bad_{bad}")])
        assert e.value.code == 1 and not (tmp_path / f"bad_{bad}").exists()
        assert "top_fraction must be a number in (0, 1]" in capsys.readouterr().err


def test_sweep_over_top_fraction_runs_ordinary_train_runs(minari_tmp, tmp_path, capsys):
    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "8", "--id", "test/fbc2-v0"]) == 0
    sweep = ["sweep", "bc", "--dataset", "test/fbc2-v0", "--seeds", "0", "--steps", "10", "--eval-every", "0",
             "--final-episodes", "1", "--workers", "1"]
    with pytest.raises(SystemExit) as e:  # a bad value fails before any run starts
        main(sweep + ["--set", "top_fraction=0.5,0", "--out", str(tmp_path / "bad")])
    assert e.value.code == 1 and "top_fraction" in capsys.readouterr().err
    assert main(sweep + ["--set", "top_fraction=0.25,1.0", "--out", str(tmp_path / "sw")]) == 0
    quarter = json.loads((tmp_path / "sw" / "top_fraction=0.25" / "seed_0" / "summary.json").read_text())
    whole = json.loads((tmp_path / "sw" / "top_fraction=1.0" / "seed_0" / "summary.json").read_text())
    assert quarter["config"]["top_fraction"] == 0.25 and quarter["episode_filter"]["episodes_kept"] >= 2
    assert whole["config"]["top_fraction"] == 1.0 and "episode_filter" not in whole
