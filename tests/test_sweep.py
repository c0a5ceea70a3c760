"""`offline-rl sweep` and `train --seeds` (offline_rl.sweep): every combination is the single run it names."""

from __future__ import annotations

import csv
import importlib.util
import json

import gymnasium as gym
import pytest
import torch

from offline_rl.cli import main
from offline_rl.collect import collect
from offline_rl.data import write_minari
from offline_rl.runs import RunConfig, train_seeds
from offline_rl.sweep import parse_grid, parse_seeds, split_values
from offline_rl.training import load_checkpoint

TRAIN = ["--steps", "30", "--eval-every", "15", "--eval-episodes", "2", "--final-episodes", "2", "--batch", "16",
         "--log-every", "10"]


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    # 50-step episodes: evaluations stay short whatever the policy learned
    c = collect("CartPole-v1", episodes=10, seed=0, env_kwargs={"max_episode_steps": 50})
    env = gym.make("CartPole-v1", max_episode_steps=50)
    write_minari("tiny/cartpole-v0", c.episodes, env=env.spec, minari_path=root,
                 observation_space=env.observation_space, action_space=env.action_space)
    return ["--dataset", "tiny/cartpole-v0", "--minari-path", str(root)]


@pytest.fixture(scope="module")
def local_sweep(data, tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "local"
    rc = main(["sweep", "cql", *data, "--seeds", "0-1", "--set", "cql_alpha=0,2", "--set", "hidden=[32,32]",
               "--workers", "1", "--out", str(out), *TRAIN])
    assert rc == 0
    return out


def _tensors(state, prefix=""):
    if torch.is_tensor(state):
        yield prefix, state
    elif isinstance(state, dict):
        for k, v in state.items():
            yield from _tensors(v, f"{prefix}.{k}")


def test_seeds_and_grids_are_parsed_as_written():
    assert parse_seeds("0-4") == [0, 1, 2, 3, 4]
    assert parse_seeds("0,1, 7") == [0, 1, 7] and parse_seeds("0-1,5") == [0, 1, 5]
    for bad, msg in (("3-1", "empty range"), ("a", "seeds like"), ("1,1", "twice")):
        with pytest.raises(ValueError, match=msg):
            parse_seeds(bad)
    assert split_values("[64,64],[256,256]") == ["[64,64]", "[256,256]"]
    assert parse_grid(["cql_alpha=0,1,5", "hidden=[64,64]"]) == {"cql_alpha": ["0", "1", "5"], "hidden": ["[64,64]"]}
    with pytest.raises(ValueError, match="FIELD=V1,V2"):
        parse_grid(["cql_alpha"])
    with pytest.raises(ValueError, match="given twice"):
        parse_grid(["a=1", "a=2"])


def test_sweep_writes_one_ordinary_run_per_combination_identical_to_single_runs(local_sweep, data, tmp_path):
    out = local_sweep
    record = json.loads((out / "sweep.json").read_text())
    assert [s["label"] for s in record["settings"]] == ["cql_alpha=0,hidden=32x32", "cql_alpha=2,hidden=32x32"]
    assert len(record["runs"]) == 4 and all(r["status"] == "ok" for r in record["runs"])
    # Two of the four runs, started one by one with `offline-rl train`: the same numbers, the same weights.
    for alpha, seed in ((0, 1), (2, 0)):
        single = tmp_path / f"a{alpha}_s{seed}"
        assert main(["train", "cql", *data, *TRAIN, "--seed", str(seed), "--set", f"cql_alpha={alpha}",
                     "--set", "hidden=[32,32]", "--out", str(single)]) == 0
        swept = out / f"cql_alpha={alpha},hidden=32x32" / f"seed_{seed}"
        a, b = (json.loads((d / "summary.json").read_text()) for d in (single, swept))
        assert a["final_returns"] == b["final_returns"] and a["curves"] == b["curves"]
        ca, cb = load_checkpoint(single / "checkpoint.pt"), load_checkpoint(swept / "checkpoint.pt")
        ta, tb = dict(_tensors(ca["agent"])), dict(_tensors(cb["agent"]))
        assert ta.keys() == tb.keys() and all(torch.equal(ta[k], tb[k]) for k in ta)
        run = next(r for r in record["runs"] if r["seed"] == seed and r["setting"]["cql_alpha"] == alpha)
        assert run["final_return_mean"] == a["final_return_mean"]
    # mean +- std over seeds, per setting, in sweep.json and sweep.csv
    for s in record["settings"]:
        vals = [r["final_return_mean"] for r in record["runs"] if r["label"] == s["label"]]
        assert s["final_return"]["values"] == vals
        assert s["final_return"]["mean"] == pytest.approx(sum(vals) / 2)
        assert s["final_return"]["std"] == pytest.approx(abs(vals[0] - vals[1]) / 2)
    rows = list(csv.DictReader(open(out / "sweep.csv")))
    assert [r["setting"] for r in rows] == [s["label"] for s in record["settings"]]
    assert float(rows[1]["final_return_mean"]) == pytest.approx(record["settings"][1]["final_return"]["mean"])
    assert (out / "sweep.png").stat().st_size > 5000
    timing = json.loads((out / "sweep_timing.json").read_text())
    assert timing["executor"] == "local" and len(timing["runs"]) == 4
    # each run folder is complete: `offline-rl evaluate` replays its final evaluation
    assert main(["evaluate", str(out / "cql_alpha=2,hidden=32x32" / "seed_1"), "--episodes", "2"]) == 0


def test_stacked_sweep_and_train_seeds_give_the_single_runs(local_sweep, data, tmp_path):
    out = tmp_path / "stacked"  # one of the local sweep's two settings, its seeds stacked in one process
    assert main(["sweep", "cql", *data, "--seeds", "0-1", "--set", "cql_alpha=2", "--set", "hidden=[32,32]",
                 "--workers", "1", "--stack", "--out", str(out), *TRAIN]) == 0
    a, b = (json.loads((d / "sweep.json").read_text()) for d in (local_sweep, out))
    assert [r["final_return_mean"] for r in a["runs"][2:]] == [r["final_return_mean"] for r in b["runs"]]
    assert a["settings"][1]["final_return"] == b["settings"][0]["final_return"]
    seeds_dir = out / "cql_alpha=2,hidden=32x32"
    summary = json.loads((seeds_dir / "summary.json").read_text())  # train --seeds' summary of the setting
    assert summary["mode"] == "stacked" and summary["seeds"] == [0, 1]
    assert summary["final_return"]["values"] == [r["final_return_mean"] for r in a["runs"][2:]]
    assert summary["train_seed_steps_per_s"] > 0
    # the stacked seed folders hold what `offline-rl train` writes, key for key
    single = json.loads((local_sweep / "cql_alpha=2,hidden=32x32" / "seed_0" / "summary.json").read_text())
    stacked = json.loads((seeds_dir / "seed_0" / "summary.json").read_text())
    assert stacked.keys() == single.keys()
    assert stacked["curves"]["eval_return_mean"] == single["curves"]["eval_return_mean"]
    run_a = json.loads((local_sweep / "cql_alpha=2,hidden=32x32" / "seed_0" / "run.json").read_text())
    run_b = json.loads((seeds_dir / "seed_0" / "run.json").read_text())
    assert run_a == run_b


def test_train_seeds_runs_what_does_not_stack_one_after_another(data, tmp_path):
    # BC with dropout does not stack (vmap would draw every seed's masks from one stream)
    config = RunConfig("bc", data[1], minari_path=data[3], steps=30, eval_every=15, eval_episodes=2,
                       final_episodes=2, batch=16, log_every=10, overrides={"actor_dropout": 0.1},
                       out=str(tmp_path / "bc"))
    assert train_seeds(config, [0, 1]).ok
    summary = json.loads((tmp_path / "bc" / "summary.json").read_text())
    assert summary["mode"] == "sequential" and [r["status"] for r in summary["runs"]] == ["ok", "ok"]
    assert summary["final_return"]["n"] == 2 and (tmp_path / "bc" / "seed_1" / "checkpoint.pt").exists()
    assert json.loads((tmp_path / "bc" / "seed_1" / "run.json").read_text())["args"]["seed"] == 1


def test_bad_settings_fail_before_any_run(data, tmp_path):
    with pytest.raises(SystemExit) as e:
        main(["sweep", "cql", *data, "--seeds", "0", "--set", "no_such_field=1,2", "--out", str(tmp_path / "x")])
    assert e.value.code == 1
    assert not list((tmp_path / "x").glob("*/seed_*"))


@pytest.mark.skipif(importlib.util.find_spec("ray") is None, reason="Ray is not installed (pip install -e '.[ray]')")
def test_ray_executor_gives_the_same_sweep_json_as_the_local_one(local_sweep, data, tmp_path):
    out = tmp_path / "ray"
    assert main(["sweep", "cql", *data, "--seeds", "0-1", "--set", "cql_alpha=0,2", "--set", "hidden=[32,32]",
                 "--executor", "ray", "--workers", "2", "--out", str(out), *TRAIN]) == 0
    assert (out / "sweep.json").read_text() == (local_sweep / "sweep.json").read_text()
    assert json.loads((out / "sweep_timing.json").read_text())["executor"] == "ray"
    for d in ("cql_alpha=0,hidden=32x32/seed_0", "cql_alpha=2,hidden=32x32/seed_1"):  # the folders came back
        assert (out / d / "checkpoint.pt").exists() and (out / d / "run.json").exists()


def test_train_with_seeds_on_the_command_line_writes_a_folder_per_seed(data, tmp_path):
    out = tmp_path / "cql_seeds"
    assert main(["train", "cql", *data, *TRAIN, "--seeds", "0,1", "--set", "hidden=[32,32]", "--out", str(out)]) == 0
    summary = json.loads((out / "summary.json").read_text())
    assert summary["seeds"] == [0, 1] and summary["mode"] == "stacked"
    for s in (0, 1):
        assert json.loads((out / f"seed_{s}" / "run.json").read_text())["args"]["seed"] == s


SWEEP_NUMBERS = [
    (["--log-every", "0"], "--log-every: must be >= 1, got 0"),  # was a ZeroDivisionError in the loop
    (["--steps", "-3"], "--steps: must be >= 1, got -3"),  # was gymnasium's "Seed must be greater or equal to zero"
    (["--eval-episodes", "0"], "--eval-episodes: must be >= 1"),
    (["--eval-every", "-1"], "--eval-every: must be >= 0"),
    (["--final-episodes", "-1"], "--final-episodes: must be >= 0"),
    (["--checkpoint-every", "-1"], "--checkpoint-every: must be >= 0"),
    (["--batch", "0"], "--batch: must be >= 1"),
    (["--max-abs-q", "nan"], "--max-abs-q: expected a number in (0, inf)"),
    (["--workers", "0"], "--workers: must be >= 1"),
    (["--seeds", "0,0"], "--seeds: lists a seed twice"),
    (["--seeds", "4-2"], "--seeds: '4-2' is an empty range"),
]


@pytest.mark.parametrize("bad,expect", SWEEP_NUMBERS, ids=[" ".join(b) for b, _ in SWEEP_NUMBERS])
def test_sweep_checks_every_number_before_anything_runs(bad, expect, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as e:
        main(["sweep", "bc", "--dataset", "x/y-v0", *bad])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and expect in err, err
    assert list(tmp_path.iterdir()) == []


def test_train_and_sweep_share_their_loop_options_and_defaults():
    """One declaration (offline_rl.loop_config.LoopConfig's fields, through arguments.LOOP_OPTIONS) for both
    commands: every loop option a command line takes, with LoopConfig's default."""
    import dataclasses

    from offline_rl.arguments import LOOP_OPTIONS
    from offline_rl.cli import build_parser
    from offline_rl.loop_config import LoopConfig

    parser = build_parser()
    train = vars(parser.parse_args(["train", "bc", "--dataset", "x/y-v0"]))
    sweep = vars(parser.parse_args(["sweep", "bc", "--dataset", "x/y-v0"]))
    defaults = {f.name: f.default for f in dataclasses.fields(LoopConfig)}
    assert {"steps", "log_every", "eval_every", "eval_episodes", "final_episodes", "checkpoint_every", "max_abs_q",
            "tensorboard"} <= set(LOOP_OPTIONS)
    for name in LOOP_OPTIONS:
        assert sweep[name] == defaults[name], name
        assert train[name] == (None if name == "steps" else defaults[name]), name  # None: the run's own on --resume
