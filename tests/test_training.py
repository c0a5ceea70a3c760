"""The shared training loop: exact resume, kill -9, SIGINT, divergence, corrupt checkpoints."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from offline_rl.training import TrainingDiverged, load_checkpoint, save_checkpoint, train

sys.path.insert(0, str(Path(__file__).parent))
from toy_agent import make_run  # noqa: E402

TOY = str(Path(__file__).parent / "toy_agent.py")


def _params(agent):
    return {k: v.clone() for k, v in agent.net.state_dict().items()}


def _same(a, b):
    return all(torch.equal(a[k], b[k]) for k in a)


def test_resumed_run_equals_uninterrupted_run(tmp_path):
    agent, sampler, spec = make_run()
    full = train(agent, sampler, 300, out_dir=tmp_path / "full", checkpoint_every=100, log_every=20,
                 eval_env=spec.make_env, eval_every=100, eval_episodes=2, progress=False)
    ref = _params(agent)

    # A run that stopped after its checkpoint at step 200 ...
    agent, sampler, spec = make_run()
    train(agent, sampler, 200, out_dir=tmp_path / "part", checkpoint_every=100, log_every=20,
          eval_env=spec.make_env, eval_every=100, eval_episodes=2, progress=False)
    # ... resumed by a fresh process (fresh agent, scrambled global RNGs: the checkpoint restores them).
    agent, sampler, spec = make_run(seed=0)
    torch.manual_seed(12345)
    resumed = train(agent, sampler, 300, out_dir=tmp_path / "part", checkpoint_every=100, log_every=20,
                    eval_env=spec.make_env, eval_every=100, eval_episodes=2, resume=True, progress=False)
    assert _same(_params(agent), ref)
    assert resumed["log"]["metrics"] == full["log"]["metrics"]
    assert resumed["log"]["eval_return_mean"] == full["log"]["eval_return_mean"]


def test_same_seed_same_losses_step_for_step(tmp_path):
    logs = []
    for _ in range(2):
        agent, sampler, _ = make_run(seed=3)
        logs.append(train(agent, sampler, 60, log_every=1, progress=False)["log"]["metrics"]["loss_ce"])
    assert logs[0] == logs[1]


def _wait_for(proc, text, timeout=60):
    t0 = time.time()
    lines = []
    while time.time() - t0 < timeout:
        line = proc.stdout.readline()
        if not line:
            break
        lines.append(line)
        if text in line:
            return lines
    raise AssertionError(f"did not see {text!r}; got {lines[-5:]}")


def test_sigkill_between_checkpoints_then_resume_gives_identical_parameters(tmp_path):
    env = {**os.environ, "OFFLINE_RL_THREADS": "1"}
    full = tmp_path / "full"
    subprocess.run([sys.executable, TOY, str(full), "400"], check=True, env=env, capture_output=True)
    killed = tmp_path / "killed"
    proc = subprocess.Popen([sys.executable, TOY, str(killed), "400"], stdout=subprocess.PIPE, text=True, env=env)
    _wait_for(proc, "step 270")  # past the checkpoints at 50..250, before the one at 300
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    step_at_kill = load_checkpoint(killed / "checkpoint.pt")["step"]
    assert step_at_kill < 400
    subprocess.run([sys.executable, TOY, str(killed), "400", "--resume"], check=True, env=env, capture_output=True)
    a, b = load_checkpoint(full / "checkpoint.pt"), load_checkpoint(killed / "checkpoint.pt")
    assert a["step"] == b["step"] == 400
    assert _same(a["agent"]["net"], b["agent"]["net"])
    assert a["log"] == b["log"]


def test_sigint_saves_a_checkpoint_and_exits_cleanly(tmp_path):
    env = {**os.environ, "OFFLINE_RL_THREADS": "1"}
    proc = subprocess.Popen([sys.executable, TOY, str(tmp_path), "100000"], stdout=subprocess.PIPE, text=True,
                            env=env)
    _wait_for(proc, "step 120")
    proc.send_signal(signal.SIGINT)
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 130
    assert "SIGINT at step" in out and "--resume" in out
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert 120 <= ck["step"] < 100000


def test_overflowing_loss_stops_with_message_and_last_checkpoint_loads(tmp_path):
    agent, sampler, _ = make_run(blow_up_at=137)
    with pytest.raises(TrainingDiverged, match=r"'loss_ce' became inf at step 137.*last good checkpoint"):
        train(agent, sampler, 1000, out_dir=tmp_path, checkpoint_every=50, log_every=25, progress=False)
    ck = load_checkpoint(tmp_path / "checkpoint.pt")
    assert ck["step"] == 100
    assert all(torch.isfinite(v).all() for v in ck["agent"]["net"].values())


def test_max_abs_q_stops_training(tmp_path):
    agent, sampler, _ = make_run()
    with pytest.raises(TrainingDiverged, match=r"'q_max' = .* passed --max-abs-q 0.001 at step 1"):
        train(agent, sampler, 100, max_abs_q=1e-3, progress=False)


def test_truncated_or_foreign_checkpoint_gives_a_clear_error(tmp_path):
    path = tmp_path / "checkpoint.pt"
    save_checkpoint(path, {"format": 1, "agent": {"w": torch.ones(1000)}})
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(ValueError, match=r"checkpoint .*checkpoint\.pt is corrupt or truncated"):
        load_checkpoint(path)
    torch.save({"something": 1}, path)
    with pytest.raises(ValueError, match="not an offline-rl checkpoint"):
        load_checkpoint(path)
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_checkpoint(tmp_path / "nope.pt")


def test_a_checkpoint_holding_a_pickled_object_is_refused_not_executed(tmp_path):
    import argparse
    import io

    agent, sampler, spec = make_run()
    train(agent, sampler, 20, out_dir=tmp_path, checkpoint_every=10, log_every=10, progress=False)
    ok = load_checkpoint(tmp_path / "checkpoint.pt")  # ours: tensors, containers, numbers, strings only
    assert ok["step"] == 20
    # The same payload with one arbitrary Python object inside: torch.load would have to unpickle it.
    bad = {**ok, "extra": argparse.Namespace(x=1)}
    buf = io.BytesIO()
    torch.save(bad, buf)
    (tmp_path / "evil.pt").write_bytes(buf.getvalue())
    with pytest.raises(ValueError, match="pickled Python objects"):
        load_checkpoint(tmp_path / "evil.pt")


def test_rng_state_round_trips_through_plain_tensors():
    import random

    import numpy as np

    from offline_rl.utils import rng_state, set_rng_state

    random.seed(3)
    np.random.seed(3)
    torch.manual_seed(3)
    state = rng_state()
    expected = (random.random(), np.random.rand(), torch.rand(1).item())
    random.seed(99)
    np.random.seed(99)
    torch.manual_seed(99)
    set_rng_state(state)
    assert (random.random(), np.random.rand(), torch.rand(1).item()) == expected


def test_compile_agent_compiles_the_loss_and_trains_like_eager():
    """compile_agent swaps the agent's loss for a torch.compile'd one (backend "eager" here: Dynamo's graph
    capture without code generation, so the test takes seconds); train_step then runs through the captured
    graph and gives the eager parameters, and nothing recompiles as the steps go by."""
    import torch._dynamo

    from offline_rl.algos.cql import make_agent
    from offline_rl.course.cartpole import dataset
    from offline_rl.data import DatasetSpec, EpochSampler
    from offline_rl.updaters import compile_agent
    from offline_rl.utils import seed_everything

    ds = dataset(seed=0, episodes=5)
    spec = DatasetSpec.from_dataset(ds)
    agents = []
    for _ in range(2):
        seed_everything(0)
        agents.append(make_agent(spec, hidden=(16, 16), batch_size=32))
    torch._dynamo.reset()
    torch._dynamo.utils.counters.clear()
    compile_agent(agents[1], whole_step=False, backend="eager")  # the loss-only form (tests/test_functional_step.py
    assert agents[1].loss is not type(agents[1]).loss              # tests the whole-step one)
    for agent in agents:
        sampler = EpochSampler(ds, 32, seed=0)
        for _ in range(25):
            agent.train_step(sampler.sample())
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] >= 1  # the loss was captured ...
    assert all(torch.equal(a, b) for a, b in zip(agents[0].q.parameters(), agents[1].q.parameters()))
    assert torch._dynamo.utils.counters["stats"]["unique_graphs"] <= 2  # ... once, not once per step
    with pytest.raises(ValueError, match="no loss"):
        compile_agent(object())
