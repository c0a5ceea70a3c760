"""The run API (offline_rl.runs) below the command line: `offline-rl train` only parses into it, and no module of
the package imports the CLI or forms an import circle."""

from __future__ import annotations

import ast
import dataclasses
import json
import pickle
import re
from pathlib import Path

import gymnasium as gym
import pytest
import torch

from offline_rl import runs
from offline_rl.cli import build_parser, main
from offline_rl.collect import collect
from offline_rl.data import write_minari
from offline_rl.runs import RunConfig, RunSetupError
from offline_rl.training import load_checkpoint

PACKAGE = Path(__file__).resolve().parents[1] / "offline_rl"


@pytest.fixture(scope="module")
def minari_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("minari")
    c = collect("CartPole-v1", episodes=8, seed=0, env_kwargs={"max_episode_steps": 40})
    env = gym.make("CartPole-v1", max_episode_steps=40)
    write_minari("tiny/runs-v0", c.episodes, env=env.spec, minari_path=root,
                 observation_space=env.observation_space, action_space=env.action_space)
    return root


def _config(minari_root, out, **kw) -> RunConfig:
    base = dict(steps=30, eval_every=15, eval_episodes=2, final_episodes=2, batch=16, log_every=10,
                checkpoint_every=10, minari_path=minari_root, out=str(out))
    return RunConfig("cql", "tiny/runs-v0", **{**base, **kw})


def _weights(run_dir: Path) -> dict:
    return load_checkpoint(run_dir / "checkpoint.pt")["agent"]


def _same_weights(a: dict, b: dict) -> bool:
    flat = lambda d, p="": {f"{p}{k}": v for k, v in d.items()} if not any(isinstance(v, dict) for v in d.values()) \
        else {kk: vv for k, v in d.items() for kk, vv in (flat(v, f"{p}{k}.") if isinstance(v, dict)
                                                           else {f"{p}{k}": v}).items()}
    fa, fb = flat(a), flat(b)
    return fa.keys() == fb.keys() and all(
        torch.equal(fa[k], fb[k]) if isinstance(fa[k], torch.Tensor) else fa[k] == fb[k] for k in fa)


def test_train_run_is_what_the_command_trains(minari_root, tmp_path):
    config = _config(minari_root, tmp_path / "api", overrides={"cql_alpha": 2.0, "hidden": [32, 32]})
    result = runs.train_run(config)
    assert result.ok and result.out == tmp_path / "api" and result.summary["steps"] == 30
    # the command the config names trains the same run (same process, same kernels: the same bits)
    argv = config.argv()
    argv[argv.index("--out") + 1] = str(tmp_path / "cli")
    assert main(argv) == 0
    a, b = (runs.read_run(tmp_path / d) for d in ("api", "cli"))
    assert a["config"] == b["config"] and a["args"] == b["args"]
    assert _same_weights(_weights(tmp_path / "api"), _weights(tmp_path / "cli"))
    summary_cli = runs.load_run(tmp_path / "cli")[2]
    assert summary_cli["config"]["cql_alpha"] == 2.0


def test_argv_parses_back_to_the_same_config(minari_root, tmp_path):
    from offline_rl.cli import _run_config

    config = _config(minari_root, tmp_path / "r", preset=None, overrides={"cql_alpha": 0.5, "hidden": [8, 8]},
                     max_abs_q=1e4, device="cpu", tensorboard=True, overwrite=True, seed=3)
    assert _run_config(build_parser().parse_args(config.argv())) == config
    assert pickle.loads(pickle.dumps(config)) == config  # a sweep sends them to worker processes


def test_resume_equals_one_longer_run_and_refuses_fewer_steps(minari_root, tmp_path):
    straight = runs.train_run(_config(minari_root, tmp_path / "straight", steps=40))
    assert runs.train_run(_config(minari_root, tmp_path / "split", steps=20)).ok
    resumed = runs.resume(tmp_path / "split", steps=40)
    assert resumed.ok and resumed.summary["steps"] == 40
    assert resumed.summary["curves"]["steps"] == straight.summary["curves"]["steps"]
    assert _same_weights(_weights(tmp_path / "split"), _weights(tmp_path / "straight"))
    with pytest.raises(RunSetupError, match="fewer than the 40 steps"):
        runs.resume(tmp_path / "split", steps=10)
    with pytest.raises(RunSetupError, match="no run.json"):
        runs.resume(tmp_path / "nothing_here")


def test_setup_errors_come_before_anything_is_written(minari_root, tmp_path):
    with pytest.raises(RunSetupError, match="unknown algorithm 'frob'"):
        runs.train_run(dataclasses.replace(_config(minari_root, tmp_path / "x"), algo="frob"))
    assert not (tmp_path / "x").exists()
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "notes.txt").write_text("mine")
    with pytest.raises(RunSetupError):
        runs.train_run(_config(minari_root, tmp_path / "busy"))
    assert [p.name for p in (tmp_path / "busy").iterdir()] == ["notes.txt"]


# ---------------------------------------------------------------------- the package's structure
def _import_graph(package: Path) -> dict[str, set[str]]:
    """Module -> the package's modules it imports anywhere in its file (function bodies too), with the
    packages whose __init__ an import runs first (importing a.b.c runs a.b)."""
    name_of = {}
    for path in package.rglob("*.py"):
        parts = path.relative_to(package.parent).with_suffix("").parts
        name_of[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    top = package.name
    graph: dict[str, set[str]] = {m: set() for m in name_of}
    for module, path in name_of.items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 0 and (node.module or "").split(".")[0] == top:
                targets = [node.module, *(f"{node.module}.{a.name}" for a in node.names)]
            elif isinstance(node, ast.Import):
                targets = [a.name for a in node.names if a.name.split(".")[0] == top]
            else:
                continue
            for target in targets:
                parts = target.split(".")
                for k in range(2, len(parts) + 1):
                    used = ".".join(parts[:k])
                    if used in name_of and used != module and not module.startswith(used + "."):
                        graph[module].add(used)
    return graph


def _circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected parts of more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            part = []
            while True:
                w = stack.pop()
                part.append(w)
                if w == v:
                    break
            if len(part) > 1:
                found.append(sorted(part))

    for v in graph:
        if v not in index:
            visit(v)
    return found


def test_the_circle_finder_finds_a_circle(tmp_path):
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "a.py").write_text("def f():\n    from pkg import b\n")  # inside a function: still a circle
    (pkg / "b.py").write_text("import pkg.a\n")
    (pkg / "sub" / "__init__.py").write_text("from pkg.sub import c\n")  # a package and its own module: fine
    (pkg / "sub" / "c.py").write_text("from pkg.sub.d import x\n")
    (pkg / "sub" / "d.py").write_text("from pkg.sub import c\n")  # the module c, not a name of sub's __init__
    assert sorted(_circles(_import_graph(pkg))) == [["pkg.a", "pkg.b"], ["pkg.sub.c", "pkg.sub.d"]]


def test_no_import_circle_and_nothing_below_the_cli_calls_it():
    graph = _import_graph(PACKAGE)
    assert _circles(graph) == []
    assert sorted(m for m, used in graph.items() if "offline_rl.cli" in used) == []
    for path in [PACKAGE / "sweep.py", PACKAGE / "runs.py", *sorted((PACKAGE / "course").rglob("*.py"))]:
        text = path.read_text()
        assert not re.search(r"cli\.main|SystemExit", text), f"{path} re-enters the command line"


def test_resume_seeds_trains_a_seed_that_never_started(minari_root, tmp_path):
    """One after another (BC with dropout does not stack), resuming a multi-seed run finishes the seeds that
    have a run.json and trains from step 0 the one that never started; the result equals uninterrupted runs."""
    config = dataclasses.replace(_config(minari_root, tmp_path / "seeds"), algo="bc", overrides={"actor_dropout": 0.1})
    assert runs.train_seeds(config, [0, 1]).ok
    import shutil

    shutil.copytree(tmp_path / "seeds", tmp_path / "cut")
    shutil.rmtree(tmp_path / "cut" / "seed_1")
    resumed = runs.resume_seeds(tmp_path / "cut", [0, 1])
    assert resumed.ok and resumed.summary["mode"] == "sequential"
    assert _same_weights(_weights(tmp_path / "cut" / "seed_1"), _weights(tmp_path / "seeds" / "seed_1"))
    with pytest.raises(RunSetupError, match="nothing to resume"):
        runs.resume_seeds(tmp_path / "nothing", [0, 1])


def test_an_interrupted_multi_seed_run_says_the_command_that_continues_it(minari_root, tmp_path, monkeypatch, capsys):
    from offline_rl import training

    real = training.train_agents

    def stopped(updater, sampler, loop, **kw):  # train 20 of the 30 steps, checkpoint, then the Ctrl-C
        real(updater, sampler, dataclasses.replace(loop, steps=20), **{**kw, "progress": False})
        raise training.TrainingInterrupted("SIGINT at step 20")

    monkeypatch.setattr(training, "train_agents", stopped)
    out = tmp_path / "seeds"
    argv = _config(minari_root, out).argv() + ["--seeds", "0,1"]
    assert main(argv) == 130
    err = capsys.readouterr().err.strip()
    assert err.startswith("interrupted at step 20: checkpoints saved in ") and "(2 of 2 seeds)" in err, err
    again = err.split("continue with: ")[1].split()
    assert again == ["offline-rl", "train", "--resume", str(out), "--seeds", "0,1"]
    monkeypatch.setattr(training, "train_agents", real)
    assert main(again[1:]) == 0
    straight = tmp_path / "straight"
    assert main(_config(minari_root, straight).argv() + ["--seeds", "0,1"]) == 0
    for s in (0, 1):  # resumed from step 20, the seeds end where uninterrupted ones do
        assert _same_weights(_weights(out / f"seed_{s}"), _weights(straight / f"seed_{s}"))


def test_build_and_fit_in_memory_train_what_train_run_trains(minari_root, tmp_path):
    """`runs.build` on an in-memory OfflineDataset (or a Minari id) and `runs.fit` of its updater: the run
    `train_run` trains into its folder, without a folder (same process, same kernels: the same bits)."""
    from offline_rl.data import OfflineDataset
    from offline_rl.updaters import make_updater

    config = _config(minari_root, tmp_path / "run", eval_every=0, final_episodes=0, overrides={"hidden": [16, 16]})
    assert runs.train_run(config).ok
    ds = OfflineDataset.from_minari("tiny/runs-v0", minari_path=minari_root)
    preset, overrides = runs.agent_options(config)
    assert overrides == {"batch_size": 16, "hidden": [16, 16]}
    agent, sampler = runs.build("cql", ds, 0, preset, overrides)
    res = runs.fit(*make_updater([agent], [sampler]), config.loop, seeds=[0], progress=False)
    assert len(res) == 1 and res[0]["diverged"] is None and res[0]["steps_done"] == 30
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert res[0]["log"]["metrics"] == summary["curves"]["metrics"]
    assert summary["config"] == json.loads(json.dumps(dataclasses.asdict(agent.config)))
    assert _same_weights(agent.state_dict(), _weights(tmp_path / "run"))
    by_id, _ = runs.build("cql", "tiny/runs-v0", 0, preset, overrides, minari_path=minari_root, device="cpu")
    assert dataclasses.asdict(by_id.config) == dataclasses.asdict(agent.config)
    with pytest.raises(RunSetupError, match="unknown algorithm 'frob'"):
        runs.build("frob", ds, 0)
