"""Every trainer behind `offline-rl train`: exact resume, repeatable seeds, complete run folders.

Runs each available algorithm on a tiny discrete (CartPole) and a tiny continuous (MountainCarContinuous,
30-step episodes) Minari dataset made here.
"""

import json

import gymnasium as gym
import numpy as np
import pytest
import torch

from offline_rl import algos
from offline_rl.cli import main
from offline_rl.collect import collect
from offline_rl.data import write_minari
from offline_rl.training import load_checkpoint

CASES = [("naive-dqn", "discrete"), ("cql", "discrete"), ("iql", "discrete"), ("bc", "discrete"),
         ("dt", "discrete"), ("iql", "continuous"), ("bc", "continuous"), ("dt", "continuous")]


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    c = collect("CartPole-v1", episodes=12, seed=0)
    env = gym.make("CartPole-v1")
    write_minari("tiny/cartpole-v0", c.episodes, env=env.spec, minari_path=root,
                 observation_space=env.observation_space, action_space=env.action_space)
    env = gym.make("MountainCarContinuous-v0", max_episode_steps=30)
    rng = np.random.default_rng(0)
    eps = []
    for i in range(8):
        obs, _ = env.reset(seed=i)
        ep = {"observations": [obs], "actions": [], "rewards": [], "terminations": [], "truncations": []}
        done = False
        while not done:
            a = rng.uniform(-1, 1, 1).astype(np.float32)
            obs, r, term, trunc, _ = env.step(a)
            for k, v in zip(("observations", "actions", "rewards", "terminations", "truncations"),
                            (obs, a, r, term, trunc)):
                ep[k].append(v)
            done = term or trunc
        eps.append({k: np.asarray(v) for k, v in ep.items()})
    write_minari("tiny/mountaincar-v0", eps, env=env.spec, minari_path=root,
                 observation_space=env.observation_space, action_space=env.action_space,
                 ref_min_score=-30.0, ref_max_score=90.0)
    return {"discrete": "tiny/cartpole-v0", "continuous": "tiny/mountaincar-v0", "root": str(root)}


def _train(algo, ds, root, out, steps, *extra):
    argv = ["train", algo, "--dataset", ds, "--minari-path", root, "--steps", str(steps), "--eval-every", "20",
            "--eval-episodes", "2", "--final-episodes", "3", "--checkpoint-every", "20", "--log-every", "10",
            "--batch", "16", "--out", str(out), "--device", "cpu", *extra]
    assert main(argv) == 0


@pytest.mark.parametrize("algo,kind", CASES)
def test_resume_equals_uninterrupted_and_run_folder_is_complete(algo, kind, datasets, tmp_path, capsys):
    if algo not in algos.available():
        pytest.skip(f"{algo} not implemented")
    ds, root = datasets[kind], datasets["root"]
    small = ("--preset", "tiny") if algo == "dt" else ()  # resuming is what is tested, not the model's size
    _train(algo, ds, root, tmp_path / "full", 60, *small)
    _train(algo, ds, root, tmp_path / "part", 40, *small)
    torch.manual_seed(999)  # a fresh process would have other RNG states; the checkpoint restores them
    assert main(["train", algo, "--resume", str(tmp_path / "part"), "--steps", "60"]) == 0
    a = load_checkpoint(tmp_path / "full" / "checkpoint.pt")
    b = load_checkpoint(tmp_path / "part" / "checkpoint.pt")
    assert a["step"] == b["step"] == 60

    def flat(state, prefix=""):
        if isinstance(state, torch.Tensor):
            yield prefix, state
        elif isinstance(state, dict):
            for k, v in state.items():
                yield from flat(v, f"{prefix}.{k}")
        elif isinstance(state, (list, tuple)):
            for i, v in enumerate(state):
                yield from flat(v, f"{prefix}.{i}")

    ta, tb = dict(flat(a["agent"])), dict(flat(b["agent"]))
    assert ta.keys() == tb.keys() and ta
    for k in ta:
        assert torch.equal(ta[k], tb[k]), f"{algo}: {k} differs after resume"
    assert a["log"] == b["log"]

    summary = json.loads((tmp_path / "full" / "summary.json").read_text())
    for key in ("config", "curves", "train_steps_per_s", "final_return_mean", "final_return_std",
                "final_normalized_score", "eval_steps_per_s", "eval_episodes_per_s", "versions", "seed"):
        assert key in summary, key
    assert (summary["final_normalized_score"] is None) == (kind == "discrete")
    assert (tmp_path / "full" / "training_curves.png").stat().st_size > 1000

    # The run folder alone is enough to re-evaluate; same seed, same episodes -> the stored final return.
    capsys.readouterr()
    assert main(["evaluate", str(tmp_path / "full"), "--episodes", "3"]) == 0
    ev = json.loads((tmp_path / "full" / "evaluate_3ep.json").read_text())
    assert ev["returns"] == pytest.approx(summary["final_returns"])


def test_config_overrides_and_divergence_stop_through_the_cli(datasets, tmp_path, capsys):
    ds, root = datasets["discrete"], datasets["root"]
    if "cql" not in algos.available():
        pytest.skip("cql not implemented")
    _train("cql", ds, root, tmp_path / "a", 20, "--set", "cql_alpha=5", "--set", "hidden=[32, 32]")
    cfg = json.loads((tmp_path / "a" / "run.json").read_text())["config"]
    assert cfg["cql_alpha"] == 5 and cfg["hidden"] == [32, 32]
    with pytest.raises(SystemExit) as e:
        main(["train", "cql", "--dataset", ds, "--minari-path", root, "--steps", "5", "--out", str(tmp_path / "b"),
              "--set", "no_such_field=1"])
    assert e.value.code == 1 and "no_such_field" in capsys.readouterr().err
    # A bound on |Q| turns into a clean stop: exit status 1, the loss/metric and step named, a checkpoint kept.
    argv = ["train", "naive-dqn", "--dataset", ds, "--minari-path", root, "--steps", "200", "--eval-every", "0",
            "--final-episodes", "0", "--checkpoint-every", "50", "--log-every", "10", "--out", str(tmp_path / "c"),
            "--max-abs-q", "3.0"]
    capsys.readouterr()
    assert main(argv) == 1
    err = capsys.readouterr().err
    assert "training diverged" in err and "passed --max-abs-q 3.0 at step" in err
