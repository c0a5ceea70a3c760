"""`offline-rl select` and `offline_rl.selection`: runs ranked by FQE on a log, mismatched runs refused."""

from __future__ import annotations

import json
import shutil

import gymnasium as gym
import numpy as np
import pytest
import torch

from offline_rl import runs, selection
from offline_rl.cli import main
from offline_rl.collect import collect
from offline_rl.data import OfflineDataset, write_minari
from offline_rl.evaluation import evaluate
from offline_rl.ope import FQEConfig, FQEEstimate
from offline_rl.runs import RunConfig
from offline_rl.selection import SelectionError, evaluation_episodes, select_runs
from offline_rl.training import load_checkpoint, save_checkpoint

MAX_STEPS = 100
# A few seconds per run on one core. gamma 0.9: a horizon of about 10 steps, which FQE's target (tau 0.1) carries in a
# few hundred steps; at 0.99 a 100-step policy's value needs thousands of them (about 1 / (tau (1 - gamma)) each).
SMALL_FQE = FQEConfig(steps=600, gamma=0.9, hidden=(64, 64), bootstrap=200)


def _write(root, dataset_id: str, env_id: str, episodes: int = 30) -> None:
    env = gym.make(env_id, max_episode_steps=MAX_STEPS)
    policy = "mixed" if env_id == "CartPole-v1" else "random"  # the collectors' heuristic is CartPole's
    c = collect(env_id, episodes=episodes, policy=policy, seed=0, env_kwargs={"max_episode_steps": MAX_STEPS})
    write_minari(dataset_id, c.episodes, env=env.spec, minari_path=root, observation_space=env.observation_space,
                 action_space=env.action_space)


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A CartPole log (70% random actions, 30% the heuristic), BC trained on it (its argmax is mostly the
    heuristic's action: a good policy), the same run with its actor forced to push left in every state (it falls
    in about 10 steps: a deliberately bad policy), and a run trained on another log."""
    root = tmp_path_factory.mktemp("select")
    minari = root / "minari"
    _write(minari, "tiny/log-v0", "CartPole-v1")
    _write(minari, "tiny/other-v0", "CartPole-v1", episodes=5)
    common = {"steps": 300, "log_every": 100, "eval_every": 0, "final_episodes": 0, "minari_path": str(minari)}
    good = root / "runs" / "bc"
    runs.train_run(RunConfig("bc", "tiny/log-v0", out=str(good), preset="course", **common))
    bad = root / "runs" / "bc_left"
    shutil.copytree(good, bad)
    agent, _, _ = runs.load_run(bad)
    with torch.no_grad():  # logits (5, -5) whatever the state: always action 0
        last = agent.actor.net[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([5.0, -5.0]))
    payload = load_checkpoint(bad / "checkpoint.pt")
    payload["agent"] = agent.state_dict()
    save_checkpoint(bad / "checkpoint.pt", payload)
    other = root / "runs" / "bc_other"
    runs.train_run(RunConfig("bc", "tiny/other-v0", out=str(other), **{**common, "steps": 10}))
    return {"root": root, "minari": minari, "good": good, "bad": bad, "other": other}


def test_the_true_order_is_known(trained):
    """The premise, checked online: the good run returns more than the bad one on the same episodes."""
    env = lambda: gym.make("CartPole-v1", max_episode_steps=MAX_STEPS)  # noqa: E731
    returns = {k: evaluate(runs.load_run(trained[k])[0].policy(), env, episodes=5, num_envs=5, seed=1).mean
               for k in ("good", "bad")}
    assert returns["good"] > 2 * returns["bad"]


def test_select_ranks_the_good_run_first_and_writes_a_portable_record(trained, tmp_path):
    result = select_runs([str(trained["bad"]), str(trained["good"])], "tiny/log-v0",
                         minari_path=str(trained["minari"]), fqe=SMALL_FQE, progress=False, log=lambda _: None)
    assert [r["run"] for r in result.ranked] == [str(trained["good"]), str(trained["bad"])]
    best, worst = result.ranked
    assert best["ci_low"] <= best["value"] <= best["ci_high"] and best["ci_low"] > worst["ci_high"]
    assert result.episodes["episodes"] == 30 and result.episodes["which"].startswith("all")
    path = result.write(tmp_path / "out" / "selection.json")
    text = path.read_text()
    record = json.loads(text)
    assert record["pick"] == record["ranked"][0]["run"]
    assert str(tmp_path) not in text and str(trained["root"]) not in text, "no absolute path inside"
    assert (path.parent / record["pick"]).resolve() == trained["good"].resolve()


def test_select_refuses_a_run_of_another_dataset(trained, capsys):
    with pytest.raises(SelectionError, match="was trained on tiny/other-v0, not tiny/log-v0"):
        select_runs([str(trained["good"]), str(trained["other"])], "tiny/log-v0", minari_path=str(trained["minari"]),
                    fqe=SMALL_FQE, progress=False)
    with pytest.raises(SystemExit) as e:  # the command: one line, exit 2, before any fit
        main(["select", str(trained["good"]), str(trained["other"]), "--dataset", "tiny/log-v0", "--minari-path",
              str(trained["minari"])])
    err = capsys.readouterr()
    assert e.value.code == 2 and "--dataset tiny/other-v0" in err.err and "FQE" not in err.out


def test_select_refuses_a_run_of_another_observation_space(trained, tmp_path):
    """The same dataset id, recorded again in another environment (Acrobot: 6 numbers, 3 actions)."""
    elsewhere = tmp_path / "minari"
    _write(elsewhere, "tiny/log-v0", "Acrobot-v1", episodes=2)
    with pytest.raises(SelectionError, match="observations of 4 numbers, tiny/log-v0 here has 6"):
        select_runs([str(trained["good"])], "tiny/log-v0", minari_path=str(elsewhere), fqe=SMALL_FQE)


def test_select_refuses_a_folder_that_is_no_run(trained, tmp_path):
    with pytest.raises(SelectionError, match="no run.json"):
        select_runs([str(tmp_path)], "tiny/log-v0", minari_path=str(trained["minari"]), fqe=SMALL_FQE)


def test_ctrl_c_during_a_fit_is_one_line_and_exit_130(trained, monkeypatch, capsys):
    def interrupted(*_args, **_kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(selection, "fit_fqe", interrupted)
    code = main(["select", str(trained["good"]), "--dataset", "tiny/log-v0", "--minari-path", str(trained["minari"])])
    err = capsys.readouterr().err.strip()
    assert code == 130 and len(err.splitlines()) == 1 and "interrupted" in err and "Traceback" not in err


def test_evaluation_episodes_are_those_every_run_held_out(trained):
    ds = OfflineDataset.from_minari("tiny/log-v0", minari_path=str(trained["minari"]))
    run = lambda holdout, seed: {"args": {"holdout": holdout, "seed": seed}}  # noqa: E731 - run.json's fields
    held = [set(ds.split_episodes(0.5, seed=s)[1].metadata["holdout"]["heldout_episodes"]) for s in (0, 1)]
    part, record = evaluation_episodes([run(0.5, 0), run(0.5, 1)], ds)
    assert record["indices"] == sorted(held[0] & held[1]) and part.n_episodes == len(held[0] & held[1])
    assert torch.equal(part.observations[0], ds.observations[ds.episode_starts[record["indices"][0]]])
    whole, record = evaluation_episodes([run(0.5, 0), run(0.0, 0)], ds)
    assert whole is ds and "trained on every episode" in record["which"]


def test_an_estimate_no_return_allows_is_never_the_pick(trained, tmp_path, monkeypatch):
    """Rewards 1 per step and gamma 0.9: every value lies in [1, 10]. A fit that says 1000 ranks below one that
    says 5, and a fit whose TD loss stopped being finite ranks last, with no estimate."""
    third = tmp_path / "bc_copy"
    shutil.copytree(trained["good"], third)
    answers = iter([FQEEstimate(1000.0, 990.0, 1010.0, np.full(30, 1000.0), 10, 0.1, 0.0, gamma=0.9),
                    FloatingPointError("fit_fqe: the TD loss became nan by step 100"),
                    FQEEstimate(5.0, 4.0, 6.0, np.full(30, 5.0), 10, 0.1, 0.0, gamma=0.9)])

    def fake_fit(*_args, **_kwargs):
        answer = next(answers)
        if isinstance(answer, Exception):
            raise answer
        return answer

    monkeypatch.setattr(selection, "fit_fqe", fake_fit)
    result = select_runs([str(trained["bad"]), str(trained["good"]), str(third)], "tiny/log-v0",
                         minari_path=str(trained["minari"]), fqe=SMALL_FQE, progress=False, log=lambda _: None)
    assert [r["run"] for r in result.ranked] == [str(third), str(trained["bad"]), str(trained["good"])]
    assert [r["possible"] for r in result.ranked] == [True, False, False]
    assert np.isnan(result.ranked[2]["value"]) and "nan" in result.ranked[2]["error"]
    assert any("outside [1, 10]" in note for note in result.notes)


def test_a_decision_transformer_is_evaluated_along_the_log_and_says_so(trained, tmp_path):
    """A DT run is a candidate: FQE of its greedy rule along the log's histories (`DTLogPolicy`), the same estimate
    as fitting that policy directly, and a note that it is an approximation of the DT's value."""
    common = {"steps": 30, "log_every": 10, "eval_every": 0, "final_episodes": 0, "minari_path": str(trained["minari"])}
    dt_run = tmp_path / "dt"
    runs.train_run(RunConfig("dt", "tiny/log-v0", out=str(dt_run), preset="small", **common))
    fqe = FQEConfig(steps=60, gamma=0.9, hidden=(32, 32), bootstrap=20)
    result = select_runs([str(trained["good"]), str(dt_run)], "tiny/log-v0", minari_path=str(trained["minari"]),
                         fqe=fqe, progress=False, log=lambda _: None)
    row = next(r for r in result.ranked if r["algo"] == "dt")
    agent, _, _ = runs.load_run(dt_run)
    log = OfflineDataset.from_minari("tiny/log-v0", minari_path=str(trained["minari"]))
    direct = selection.fit_fqe(selection.target_policy(agent, "dt"), log, fqe, progress=False)
    assert isinstance(selection.target_policy(agent, "dt"), selection.DTLogPolicy)
    assert row["value"] == pytest.approx(direct.value, rel=1e-5, abs=1e-5)
    assert any("Decision Transformer" in n and "approximation" in n for n in result.notes)
