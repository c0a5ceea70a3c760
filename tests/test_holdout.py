"""Held-out episodes: `OfflineDataset.split_episodes`, `train --holdout F` and the held-out loss it logs."""

from __future__ import annotations

import json

import gymnasium as gym
import pytest
import torch

from offline_rl import runs
from offline_rl.algos import decision_transformer as dt
from offline_rl.algos.bc import BehavioralCloning
from offline_rl.algos.cql import CQLAgent
from offline_rl.algos.naive_dqn import NaiveDQN
from offline_rl.cli import build_parser, main
from offline_rl.collect import collect
from offline_rl.course import cartpole
from offline_rl.data import DatasetSpec, OfflineDataset, write_minari
from offline_rl.runs import RunConfig, RunSetupError


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    c = collect("CartPole-v1", episodes=10, seed=0, env_kwargs={"max_episode_steps": 40})
    env = gym.make("CartPole-v1", max_episode_steps=40)
    write_minari("tiny/holdout-v0", c.episodes, env=env.spec, minari_path=root,
                 observation_space=env.observation_space, action_space=env.action_space)
    return root


def _dataset(minari_root) -> OfflineDataset:
    return OfflineDataset.from_minari("tiny/holdout-v0", minari_path=minari_root)


def test_split_keeps_whole_episodes_disjoint_and_depends_on_the_seed(minari_root):
    ds = _dataset(minari_root)
    train, held = ds.split_episodes(0.3, seed=1)
    assert (train.n_episodes, held.n_episodes) == (7, 3)
    assert len(train) + len(held) == len(ds)
    picked = held.metadata["holdout"]["heldout_episodes"]
    # every held-out episode is one of the data's, whole: its transitions in order
    for j, i in enumerate(picked):
        a, b = ds.episode(i), held.episode(j)
        assert torch.equal(a["observations"], b["observations"]) and torch.equal(a["actions"], b["actions"])
    others = [i for i in range(ds.n_episodes) if i not in picked]
    assert torch.equal(train.episode_returns(), ds.episode_returns()[others])
    assert ds.split_episodes(0.3, seed=1)[1].metadata["holdout"]["heldout_episodes"] == picked
    assert any(ds.split_episodes(0.3, seed=s)[1].metadata["holdout"]["heldout_episodes"] != picked
               for s in range(2, 6))
    # returns-to-go still run to the end of each (whole) episode
    assert torch.allclose(held.returns_to_go[held.episode_starts], held.episode_returns())


@pytest.mark.parametrize("fraction", [0.0, 1.0, -0.1, 1.5])
def test_split_refuses_a_fraction_outside_zero_one(minari_root, fraction):
    with pytest.raises(ValueError, match="heldout_fraction must be in"):
        _dataset(minari_root).split_episodes(fraction)


def test_split_always_leaves_one_episode_on_each_side(minari_root):
    ds = _dataset(minari_root)
    assert ds.split_episodes(0.01)[1].n_episodes == 1
    assert ds.split_episodes(0.99)[0].n_episodes == 1


def test_heldout_loss_is_the_dataset_loss_and_leaves_training_unchanged(minari_root):
    ds = _dataset(minari_root)
    train, held = ds.split_episodes(0.2)
    agent = dt.make_agent(DatasetSpec.from_dataset(train), preset="tiny", dataset=train)
    assert agent.heldout_metrics(held) == {"heldout_loss_action": dt.dataset_loss(agent, held)}
    assert agent.model.training  # measuring with dropout off gives the model back in training mode


def test_train_holdout_logs_the_heldout_loss_and_names_its_lowest(minari_root, tmp_path):
    out = tmp_path / "dt"
    config = RunConfig("dt", "tiny/holdout-v0", out=str(out), steps=40, preset="tiny", minari_path=str(minari_root),
                       eval_every=0, final_episodes=0, log_every=10, checkpoint_every=0, holdout=0.2)
    result = runs.train_run(config)
    assert result.ok
    log, h = result.summary["curves"], result.summary["holdout"]
    held = log["metrics"]["heldout_loss_action"]
    assert len(held) == len(log["steps"]) == 4
    assert h["episodes_heldout"] == 2 and h["best_loss"] == min(held) and h["final_loss"] == held[-1]
    assert h["best_step"] == log["steps"][held.index(min(held))]
    # the logged value is the loss of the final weights on the held-out episodes, recomputed from the folder
    agent, _, run = runs.load_run(out)
    _, heldout = _dataset(minari_root).split_episodes(0.2, seed=0)
    assert dt.dataset_loss(agent, heldout) == pytest.approx(held[-1], rel=1e-5)
    assert run["args"]["holdout"] == 0.2
    # the command line trains the same run, and argv() names the option
    assert "--holdout" in config.argv()
    assert build_parser().parse_args(config.argv()).holdout == 0.2


def test_holdout_with_an_agent_that_has_no_heldout_loss_is_a_setup_error(minari_root, tmp_path, monkeypatch):
    # every algorithm of `train` has a held-out loss (tests/test_heldout_all.py); take CQL's away
    monkeypatch.delattr(CQLAgent, "heldout_metrics")
    monkeypatch.delattr(NaiveDQN, "heldout_metrics")
    config = RunConfig("cql", "tiny/holdout-v0", out=str(tmp_path / "cql"), steps=5, minari_path=str(minari_root),
                       holdout=0.2)
    with pytest.raises(RunSetupError, match="held-out"):
        runs.train_run(config)
    assert not (tmp_path / "cql").exists()
    with pytest.raises(SystemExit):
        main(["train", "dt", "--dataset", "tiny/holdout-v0", "--minari-path", str(minari_root), "--holdout", "1.5"])


def test_several_seeds_each_hold_out_their_own_episodes(minari_root, tmp_path, monkeypatch):
    """`train --seeds ... --holdout F` never drops the held-out episodes silently: every seed trains through
    train_run (its own split, its held-out loss logged), and an agent without a held-out loss is refused even
    where the seeds would otherwise train stacked."""
    config = RunConfig("dt", "tiny/holdout-v0", out=str(tmp_path / "dt"), steps=10, preset="tiny",
                       minari_path=str(minari_root), eval_every=0, final_episodes=0, log_every=5,
                       checkpoint_every=0, holdout=0.2)
    assert runs.train_seeds(config, [0, 1]).ok
    picked = [runs.load_run(tmp_path / "dt" / f"seed_{s}")[2]["args"]["holdout"] for s in (0, 1)]
    assert picked == [0.2, 0.2]
    held = [json.loads((tmp_path / "dt" / f"seed_{s}" / "summary.json").read_text())["holdout"] for s in (0, 1)]
    assert all(len(h["metrics"]["heldout_loss_action"]) for h in held)
    assert held[0]["heldout_episodes"] != held[1]["heldout_episodes"]
    monkeypatch.delattr(BehavioralCloning, "heldout_metrics")  # every algorithm has one: take BC's away
    bc = RunConfig("bc", "tiny/holdout-v0", out=str(tmp_path / "bc"), steps=5, minari_path=str(minari_root),
                   eval_every=0, final_episodes=0, holdout=0.2)
    with pytest.raises(RunSetupError, match="held-out"):
        runs.train_seeds(bc, [0, 1])


def test_the_loss_floor_of_a_heldout_part_follows_its_episodes_fractions():
    """mixed_quality_loss_floor on the held-out part of a split: each episode keeps its collection index, so
    its random fraction (index // episodes per fraction), and the floor is the step-weighted H(f/2)."""
    fractions, per = (1.0, 0.6), 3
    ds = cartpole.mixed_quality_dataset(per, fractions, seed=0)
    _, held = ds.split_episodes(0.5, seed=3)
    idx = held.metadata["holdout"]["heldout_episodes"]
    f = torch.tensor([fractions[i // per] / 2 for i in idx], dtype=torch.float64)
    h = -(f * f.log() + (1 - f) * (1 - f).log())
    lengths = held.episode_lengths.double()
    expected = float((h * lengths).sum() / lengths.sum())
    assert cartpole.mixed_quality_loss_floor(held, per, fractions, idx) == pytest.approx(expected)
