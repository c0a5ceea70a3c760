"""What a run writes while it goes (metrics.csv, TensorBoard) and how it names its two evaluations and speeds."""

import csv
import sys
from pathlib import Path

import pytest

from offline_rl.train_log import TrainLog
from offline_rl.training import result_line, train

sys.path.insert(0, str(Path(__file__).parent))
from toy_agent import make_run  # noqa: E402


def _rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _train(out, steps, **kw):
    agent, sampler, spec = make_run()
    opts = dict(out_dir=out, log_every=10, eval_env=spec.make_env, eval_every=30, eval_episodes=2,
                checkpoint_every=50, progress=False)
    return train(agent, sampler, steps, **{**opts, **kw})


def test_metrics_csv_grows_row_by_row_while_the_run_goes(tmp_path):
    seen = []  # the file as another program reads it at each log window, while train() is still running
    res = _train(tmp_path, 60, on_log=lambda step, means: seen.append((step, _rows(tmp_path / "metrics.csv"))))
    assert [len(rows) for _, rows in seen] == list(range(1, 7))  # one more row per window, flushed at once
    for step, rows in seen:
        assert int(rows[-1]["step"]) == step
    rows = _rows(tmp_path / "metrics.csv")
    assert list(rows[0]) == ["step", "loss_ce", "q_max", "eval_episodes", "eval_return_mean", "eval_return_std"]
    log = res["log"]
    assert [int(r["step"]) for r in rows] == log["steps"]
    assert [float(r["loss_ce"]) for r in rows] == log["metrics"]["loss_ce"]  # the log's numbers, round-tripped
    evaluated = [r for r in rows if r["eval_return_mean"]]
    assert [int(r["step"]) for r in evaluated] == log["eval_steps"] == [30, 60]
    assert [float(r["eval_return_mean"]) for r in evaluated] == log["eval_return_mean"]
    assert all(r["eval_episodes"] == "2" for r in evaluated)
    assert all(r["eval_return_mean"] == "" for r in rows if r not in evaluated)


def test_a_resumed_run_ends_with_the_rows_of_an_uninterrupted_one(tmp_path):
    _train(tmp_path / "full", 120)
    _train(tmp_path / "part", 100)  # its last checkpoint is at step 100 ...
    with open(tmp_path / "part" / "metrics.csv", "a") as f:  # ... and a killed run wrote rows past it
        f.write("110,9,9,,,\n")
    _train(tmp_path / "part", 120, resume=True)
    assert (tmp_path / "part" / "metrics.csv").read_text() == (tmp_path / "full" / "metrics.csv").read_text()


def test_the_two_evaluations_and_the_speeds_are_named_apart(tmp_path):
    res = _train(tmp_path, 60, final_episodes=3)
    assert res["last_eval"] == {"step": 60, "episodes": 2, "return_mean": res["log"]["eval_return_mean"][-1],
                                "return_std": res["log"]["eval_return_std"][-1], "normalized_mean": None}
    line = result_line(res)
    assert f"eval@60 (2 ep): {res['last_eval']['return_mean']:.1f}" in line
    assert f"final (3 ep): {res['final']['return_mean']:.1f} +- {res['final']['return_std']:.1f}" in line
    # The first log window (10 steps) is the warm-up; the steady rate is the 50 steps after it.
    assert res["warmup_steps"] == 10 and 0 < res["warmup_seconds"] < res["train_seconds"]
    steady_seconds = res["train_seconds"] - res["warmup_seconds"]
    assert res["train_steps_per_s"] == pytest.approx(50 / steady_seconds)
    assert res["train_steps_per_s_overall"] == pytest.approx(60 / res["train_seconds"])


def test_a_log_without_episode_counts_still_reads():
    """Checkpoints written before the log counted each evaluation's episodes resume without them."""
    log = TrainLog(steps=[10, 20], metrics={"loss": [1.0, 0.5]}, eval_steps=[20], eval_return_mean=[3.0],
                   eval_return_std=[1.0])
    assert log.last_eval()["episodes"] is None
    assert log.row(1) == {"step": 20, "loss": 0.5, "eval_return_mean": 3.0, "eval_return_std": 1.0}


def test_stacked_seeds_write_each_folder_s_metrics_csv_as_their_single_runs(tmp_path, capsys):
    from offline_rl.algos.cql import make_agent
    from offline_rl.course.cartpole import dataset
    from offline_rl.data import DatasetSpec, EpochSampler
    from offline_rl.loop_config import LoopConfig
    from offline_rl.training import train_agents
    from offline_rl.updaters import make_updater
    from offline_rl.utils import seed_everything

    ds = dataset(seed=0, episodes=5)
    spec = DatasetSpec.from_dataset(ds)

    def build(seed):
        seed_everything(seed)
        agent = make_agent(spec, hidden=(16, 16), batch_size=32)
        return agent, EpochSampler(ds, 32, seed=seed)

    opts = dict(log_every=10, eval_env=spec.make_env, eval_every=20, eval_episodes=1, progress=False)
    built = [build(s) for s in (0, 1)]
    loop = LoopConfig(steps=40, log_every=10, eval_every=20, eval_episodes=1, final_episodes=0, checkpoint_every=0)
    train_agents(*make_updater([a for a, _ in built], [s for _, s in built]), loop, seeds=[0, 1],
                 out_dirs=[tmp_path / "s0", tmp_path / "s1"], eval_env=spec.make_env, progress=True)
    assert "eval@40 (1 ep, mean of 2 seeds)=" in capsys.readouterr().err  # the bar names what it shows
    agent, sampler = build(1)
    single = train(agent, sampler, 40, out_dir=tmp_path / "single", seed=1, **opts)
    stacked_rows, single_rows = _rows(tmp_path / "s1" / "metrics.csv"), _rows(tmp_path / "single" / "metrics.csv")
    assert [r["step"] for r in stacked_rows] == [r["step"] for r in single_rows] == ["10", "20", "30", "40"]
    assert list(stacked_rows[0]) == list(single_rows[0])
    # Batched and single kernels round differently: the same numbers to float32 round-off, not bit for bit.
    for a, b in zip(stacked_rows, single_rows):
        assert float(a["loss"]) == pytest.approx(float(b["loss"]), rel=1e-4)
    assert [r["eval_return_mean"] != "" for r in stacked_rows] == [False, True, False, True]
    assert len(single["log"]["eval_steps"]) == 2


@pytest.mark.skipif(__import__("importlib").util.find_spec("tensorboard") is None,
                    reason="tensorboard is not installed: pip install -e '.[tensorboard]'")
def test_tensorboard_gets_the_same_scalars(tmp_path):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    res = _train(tmp_path, 60, tensorboard=True, final_episodes=2)
    events = EventAccumulator(str(tmp_path / "tb"))
    events.Reload()
    loss = events.Scalars("train/loss_ce")
    assert [e.step for e in loss] == res["log"]["steps"]
    assert [e.value for e in loss] == pytest.approx(res["log"]["metrics"]["loss_ce"], rel=1e-6)  # float32 in TB
    assert [e.step for e in events.Scalars("eval/return_mean")] == res["log"]["eval_steps"]
    assert events.Scalars("final/return_mean")[0].value == pytest.approx(res["final"]["return_mean"])


def test_without_tensorboard_the_error_says_what_to_install(tmp_path, monkeypatch):
    monkeypatch.setitem(sys.modules, "torch.utils.tensorboard", None)  # as if the package were missing
    with pytest.raises(ImportError, match=r"pip install -e '\.\[tensorboard\]'"):
        _train(tmp_path, 10, tensorboard=True)


def _cli_train(minari_tmp, out, *extra):
    from offline_rl.cli import main

    if not (minari_tmp / "test").exists():
        assert main(["dataset", "collect", "CartPole-v1", "--episodes", "4", "--id", "test/cp4-v0"]) == 0
    return main(["train", "bc", "--dataset", "test/cp4-v0", "--steps", "40", "--log-every", "10", "--eval-every",
                 "20", "--eval-episodes", "2", "--final-episodes", "3", "--checkpoint-every", "0", "--out", str(out),
                 *extra])


def test_a_cli_run_names_the_last_periodic_and_the_final_evaluation_apart(minari_tmp, tmp_path, capsys):
    import json

    assert _cli_train(minari_tmp, tmp_path / "run") == 0
    out = capsys.readouterr().out
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert summary["last_eval_step"] == 40 and summary["last_eval_episodes"] == 2
    assert summary["last_eval_return_mean"] == summary["curves"]["eval_return_mean"][-1]
    assert summary["final_episodes"] == 3 and len(summary["final_returns"]) == 3
    assert f"eval@40 (2 ep): {summary['last_eval_return_mean']:.1f}" in out
    assert f"final (3 ep): {summary['final_return_mean']:.1f} +- {summary['final_return_std']:.1f}" in out
    for key in ("train_steps_per_s", "train_steps_per_s_overall", "warmup_seconds", "warmup_steps"):
        assert summary[key] is not None, key
    assert summary["warmup_steps"] == 10
    assert [int(r["step"]) for r in _rows(tmp_path / "run" / "metrics.csv")] == summary["curves"]["steps"]


def test_cli_tensorboard_without_the_package_says_what_to_install_and_writes_nothing(minari_tmp, tmp_path,
                                                                                     monkeypatch, capsys):
    from offline_rl import train_log

    monkeypatch.setattr(train_log, "tensorboard_available", lambda: False)
    with pytest.raises(SystemExit) as e:
        _cli_train(minari_tmp, tmp_path / "run", "--tensorboard")
    assert e.value.code == 2 and "pip install -e '.[tensorboard]'" in capsys.readouterr().err
    assert not (tmp_path / "run").exists()


@pytest.mark.skipif(__import__("importlib").util.find_spec("tensorboard") is None,
                    reason="tensorboard is not installed: pip install -e '.[tensorboard]'")
def test_cli_tensorboard_writes_events_in_the_run_folder(minari_tmp, tmp_path):
    assert _cli_train(minari_tmp, tmp_path / "run", "--tensorboard") == 0
    assert list((tmp_path / "run" / "tb").glob("events.out.tfevents.*"))


@pytest.mark.skipif(__import__("importlib").util.find_spec("tensorboard") is None,
                    reason="tensorboard is not installed: pip install -e '.[tensorboard]'")
def test_stacked_seeds_on_the_command_line_write_metrics_and_events_per_seed(minari_tmp, tmp_path, capsys):
    from offline_rl.cli import main

    assert main(["dataset", "collect", "CartPole-v1", "--episodes", "4", "--id", "test/cp4-v0"]) == 0
    assert main(["train", "cql", "--dataset", "test/cp4-v0", "--steps", "20", "--log-every", "10", "--eval-every",
                 "0", "--final-episodes", "0", "--checkpoint-every", "0", "--seeds", "0,1", "--set", "hidden=[16]",
                 "--tensorboard", "--out", str(tmp_path / "seeds")]) == 0
    assert "stacked" in capsys.readouterr().out
    for seed in (0, 1):
        folder = tmp_path / "seeds" / f"seed_{seed}"
        assert [r["step"] for r in _rows(folder / "metrics.csv")] == ["10", "20"]
        assert list((folder / "tb").glob("events.out.tfevents.*"))


def test_the_curves_figure_of_returns_that_barely_change_passes_the_figure_check(tmp_path):
    """A run stopped after one log window (one step, an x range of 0.03) with returns of 127.25-128.25 drew
    ticks like 10.005 and 127.25, which the figure check refuses; every linear axis now spans at least a tenth
    of its centre (plotting.widen_narrow_range)."""
    from offline_rl import plotting

    one_window = {"steps": [10], "metrics": {"loss_bc": [0.7]}, "eval_steps": [10], "eval_return_mean": [127.75],
                  "eval_return_std": [0.5], "eval_episodes": [3]}
    flat = {"steps": [10, 20, 30], "metrics": {"loss_bc": [0.7, 0.6, 0.5]}, "eval_steps": [10, 20, 30],
            "eval_return_mean": [127.3, 127.6, 127.4], "eval_return_std": [0.1, 0.2, 0.1], "eval_episodes": [3] * 3}
    for k, log in enumerate((one_window, flat)):
        path = plotting.training_curves(log, "bc", tmp_path / f"curves_{k}.png", final_returns=[127.25, 128.25],
                                        final_step=log["steps"][-1])
        assert path.exists()
