"""A learner's own log end to end: a Minari dataset made with `create_dataset_from_buffers(..., env=None)`, as a
real log would be, then `train` (evaluation off before the first step), the summary's Q check, `evaluate --env`,
`dataset info` (return quantiles, lesson 6's case) and the `course` preset."""

from __future__ import annotations

import dataclasses
import json
import os

import gymnasium as gym
import minari
import numpy as np
import pytest
from minari.data_collector import EpisodeBuffer

from offline_rl import algos, runs
from offline_rl.cli import main
from offline_rl.collect import collect
from offline_rl.course import which_method
from offline_rl.course.data_case import data_case
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.runs import RunConfig


def write_log(dataset_id: str, episodes: list[dict], root) -> None:
    """What a learner with a log and no simulator writes: episode buffers, the spaces, env=None."""
    env = gym.make("CartPole-v1")
    buffers = [EpisodeBuffer(id=i, observations=list(ep["observations"]), actions=list(ep["actions"]),
                             rewards=list(np.asarray(ep["rewards"], dtype=np.float64)),
                             terminations=list(ep["terminations"]), truncations=list(ep["truncations"]))
               for i, ep in enumerate(episodes)]
    old = os.environ.get("MINARI_DATASETS_PATH")
    os.environ["MINARI_DATASETS_PATH"] = str(root)
    try:
        with pytest.warns(UserWarning, match="env_spec is None"):
            minari.create_dataset_from_buffers(dataset_id=dataset_id, buffer=buffers, env=None,
                                               observation_space=env.observation_space,
                                               action_space=env.action_space, algorithm_name="my controller",
                                               author="a learner", author_email="learner@example.invalid",
                                               code_permalink="none", description="a robot's log",
                                               data_format="hdf5")
    finally:
        if old is None:
            os.environ.pop("MINARI_DATASETS_PATH")
        else:
            os.environ["MINARI_DATASETS_PATH"] = old


@pytest.fixture(scope="module")
def logs(tmp_path_factory):
    """Two logs without an environment: CartPole's rewards (+1 per step) and the same episodes paying -1 per
    step (every return < 0, so a Q near 0 is one no return allows)."""
    root = tmp_path_factory.mktemp("minari")
    episodes = collect("CartPole-v1", episodes=12, seed=0, env_kwargs={"max_episode_steps": 60}).episodes
    write_log("robot/log-v0", episodes, root)
    write_log("robot/costs-v0", [{**ep, "rewards": -np.ones_like(ep["rewards"])} for ep in episodes], root)
    return root


def test_the_log_records_no_environment(logs):
    ds = OfflineDataset.from_minari("robot/log-v0", minari_path=logs)
    assert DatasetSpec.from_dataset(ds).env_spec_json is None


def test_train_turns_evaluation_off_before_the_first_step(logs, tmp_path, capsys):
    out = tmp_path / "iql"
    result = runs.train_run(RunConfig("iql", "robot/log-v0", out=str(out), steps=20, log_every=10, eval_every=10,
                                      final_episodes=5, minari_path=str(logs)))
    printed = capsys.readouterr().out
    off = printed.index("records no environment")
    assert off < printed.index("training iql on robot/log-v0"), "said before training starts"
    assert "evaluation is off" in printed and f"offline-rl evaluate {out} --env" in printed
    assert result.ok and (out / "checkpoint.pt").is_file()
    summary = json.loads((out / "summary.json").read_text())
    assert summary["evaluation"] == runs.NO_ENVIRONMENT
    assert summary["final_return_mean"] is None and summary["curves"]["eval_steps"] == []
    assert summary["steps"] == 20


def test_evaluate_needs_an_environment_and_takes_one_by_id(logs, tmp_path, capsys):
    out = tmp_path / "bc"
    runs.train_run(RunConfig("bc", "robot/log-v0", out=str(out), steps=10, log_every=5, minari_path=str(logs)))
    capsys.readouterr()
    with pytest.raises(SystemExit) as e:
        main(["evaluate", str(out), "--episodes", "2"])
    assert e.value.code == 2 and "--env ENV_ID" in capsys.readouterr().err
    with pytest.raises(SystemExit) as e:  # an environment whose observations do not fit the agent's
        main(["evaluate", str(out), "--episodes", "2", "--env", "Acrobot-v1"])
    assert e.value.code == 2 and "6 numbers, the run's data 4" in capsys.readouterr().err
    assert main(["evaluate", str(out), "--episodes", "2", "--num-envs", "2", "--env", "CartPole-v1"]) == 0
    saved = json.loads((out / "evaluate_2ep.json").read_text())
    assert len(saved["returns"]) == 2


def test_the_summary_flags_a_q_that_no_return_allows(logs, tmp_path, capsys):
    """Rewards of -1 per step: every value lies in [-1/(1-gamma), -1] = [-100, -1]. A Q network that has not
    moved from its initialisation (learning rate 1e-9) sits near 0, above -1: the check must say so."""
    out = tmp_path / "dqn"
    runs.train_run(RunConfig("naive-dqn", "robot/costs-v0", out=str(out), steps=20, log_every=10,
                             overrides={"lr": 1e-9}, minari_path=str(logs)))
    printed = capsys.readouterr().out
    check = json.loads((out / "summary.json").read_text())["q_check"]
    assert (check["lower"], check["upper"]) == pytest.approx((-100.0, -1.0))
    assert check["q_max_last"] > -1.0 and check["outside_bound"]
    assert "LEAVES WHAT THE REWARDS ALLOW" in check["message"]
    assert f"Q check: {check['message']}" in printed
    ds = OfflineDataset.from_minari("robot/costs-v0", minari_path=logs)
    mc = ds.discounted_returns(0.99)
    assert check["data_discounted_return_max"] == pytest.approx(float(mc.max()))
    assert check["data_discounted_return_min"] == pytest.approx(float(mc.min()))


def test_value_bounds_and_the_q_check_inside_them(logs):
    ds = OfflineDataset.from_minari("robot/log-v0", minari_path=logs)
    b = ds.value_bounds(0.9)
    assert (b["lower"], b["upper"]) == pytest.approx((1.0, 10.0))  # one step then the end .. forever
    mc = ds.discounted_returns(0.9).double()
    assert b["lower"] - 1e-6 <= float(mc.min()) <= float(mc.max()) <= b["upper"] + 1e-6
    config = algos.get_algo("cql").make_agent(DatasetSpec.from_dataset(ds), gamma=0.9).config
    inside = {"metrics": {"q_mean": [5.0, 5.0], "q_max": [12.0, 6.0], "q_min": [0.0, 2.0]}}
    check = runs.q_check_record(inside, ds, config)
    assert not check["outside_bound"] and check["q_max_largest"] == 12.0  # the last window decides
    below = runs.q_check_record({"metrics": {"q_mean": [0.5], "q_max": [6.0], "q_min": [0.0]}}, ds, config)
    assert below["outside_bound"] and "q_mean 0.5 is below" in below["message"]
    conservative = {"metrics": {"q_mean": [5.0], "q_max": [6.0], "q_min": [-3.0]}}  # CQL: unseen actions pushed down
    assert not runs.q_check_record(conservative, ds, config)["outside_bound"]
    bc = algos.get_algo("bc").make_agent(DatasetSpec.from_dataset(ds)).config
    assert runs.q_check_record({"metrics": {"loss": [1.0]}}, ds, bc) is None  # no Q, no check
    with pytest.raises(ValueError, match="gamma"):
        ds.value_bounds(1.0)


def test_dataset_info_prints_the_return_quantiles_and_the_case(logs, capsys):
    assert main(["dataset", "info", "robot/log-v0", "--minari-path", str(logs)]) == 0
    out = capsys.readouterr().out
    ds = OfflineDataset.from_minari("robot/log-v0", minari_path=logs)
    median = float(np.quantile(ds.episode_returns().double().numpy(), 0.5))
    assert f"q50 {median:.4g}" in out and "q0 " in out and "q100 " in out
    assert "best quarter" in out and "episode lengths: min" in out and "actions (count per action): 0:" in out
    assert "lesson 6's case: " in out and "cannot show quality within episodes" in out
    assert "no environment is recorded with it" in out
    std = float(ds.episode_returns().double().std(unbiased=False))
    line = next(x for x in out.splitlines() if x.startswith("return_std"))
    assert line.split()[-1] == f"{std:.4g}", "a std to 4 significant digits, not 16"


def _returns_dataset(returns: list[int]) -> OfflineDataset:
    """Episodes of reward 1 per step, one per return (its length)."""
    eps = [{"observations": np.zeros((n + 1, 2)), "actions": np.zeros(n, dtype=np.int64), "rewards": np.ones(n),
            "terminations": np.r_[np.zeros(n - 1), 1], "truncations": np.zeros(n)} for n in returns]
    return OfflineDataset.from_episodes(eps)


@pytest.mark.parametrize("returns, case", [
    ([500] * 4 + [20, 25, 30, 35, 40, 45] * 30, "few_good_episodes"),   # few_expert's shape
    ([98, 100, 101, 102, 99, 100, 103] * 3, "expert"),                   # one policy's returns
    (list(range(10, 110, 2)), "scattered"),                              # an even spread, no group apart
    (list(range(10, 60, 2)) * 3 + list(range(100, 200, 4)), "good_and_poor_episodes"),  # no gap, a quarter apart
])
def test_data_case_reads_lesson_6s_cases_from_the_returns(returns, case):
    ds = _returns_dataset(returns)
    assert data_case(ds.profile(), ds.episode_returns().numpy(), ds.discrete).name == case


def test_data_case_with_reference_scores_and_continuous_actions():
    ds = _returns_dataset([40, 90, 100, 110, 120, 130] * 4)
    got = data_case(ds.profile(), ds.episode_returns().numpy(), discrete=False, ref_min_score=0, ref_max_score=100)
    assert got.name == "expert" and "normalized" in got.reason
    scattered = _returns_dataset(list(range(10, 110, 2)))
    got = data_case(scattered.profile(), scattered.episode_returns().numpy(), discrete=False)
    assert "IQL" in got.advice and "CQL" not in got.advice


@pytest.mark.parametrize("algo, method", [("bc", "bc"), ("naive-dqn", "naive_dqn"), ("cql", "cql"), ("iql", "iql")])
def test_the_course_preset_is_lesson_6s_settings(algo, method):
    spec = DatasetSpec.from_dataset(_returns_dataset([10, 20, 30]))
    module = algos.get_algo(algo)
    preset = module.make_agent(spec, preset="course").config
    lesson = module.make_agent(spec, **which_method.METHOD_SETTINGS[method]).config
    assert dataclasses.asdict(preset) == dataclasses.asdict(lesson)
    default = module.make_agent(spec).config
    assert dataclasses.asdict(default) != dataclasses.asdict(lesson), "the defaults stay the package's"


def test_the_course_preset_of_the_dt_is_lesson_6s():
    spec = DatasetSpec.from_dataset(_returns_dataset([10, 20, 30]))
    dt = algos.get_algo("dt")
    settings = dict(which_method.DT_SETTINGS)
    lesson = dt.make_agent(spec, preset=settings.pop("preset"), **settings).config
    assert dataclasses.asdict(dt.make_agent(spec, preset="course").config) == dataclasses.asdict(lesson)


def test_stacked_seeds_on_a_log_without_environment(logs, tmp_path, capsys):
    out = tmp_path / "cql"
    result = runs.train_seeds(RunConfig("cql", "robot/log-v0", out=str(out), steps=10, log_every=5,
                                        minari_path=str(logs)), [0, 1])
    printed = capsys.readouterr().out
    assert result.ok and printed.index("records no environment") < printed.index("training 2 seeds")
    for seed in (0, 1):
        summary = json.loads((out / f"seed_{seed}" / "summary.json").read_text())
        assert summary["evaluation"] == runs.NO_ENVIRONMENT and "q_check" in summary
        assert f"seed {seed}: Q check: " in printed
