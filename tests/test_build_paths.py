"""Who builds an agent's sampler, and who drives the loop: read from the source (ast) of the package, the lessons, the
exercises, the solutions and the bench scripts.

The lessons, the bench scripts and the CLI reach training only through the run API: `runs.build` makes one seed's
agent and sampler (seeded, then the agent, then the algorithm's `make_sampler`, or `algos.sampler_for`'s default),
`runs.fit` / `training.train` / `runs.train_run` drive the loop. A call that constructs a sampler (EpochSampler,
TrajectorySampler, StackedSampler, a subclass of one, a `make_sampler(...)` or `sampler_for(...)`) or that calls
`train_agents` anywhere else is a second build path, with its own seeding and its own defaults; it fails here unless
`ALLOWED` names its place with the reason.
"""

from __future__ import annotations

import ast
import dataclasses
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
import torch

from offline_rl import algos, runs
from offline_rl.collect import collect_dataset
from offline_rl.data import DatasetSpec, OfflineDataset
from offline_rl.utils import seed_everything

ROOT = Path(__file__).resolve().parent.parent
SCANNED = ("offline_rl", "lessons", "exercises", "solutions", "bench")
SAMPLER_CLASSES = frozenset({"UniformSampler", "EpochSampler", "TrajectorySampler", "StackedSampler"})
BUILDERS = frozenset({"make_sampler", "sampler_for", "train_agents"})  # a sampler's factories, and the loop itself

# (file relative to the repository, the function or Class.method that makes the call) -> why it may.
ALLOWED: dict[tuple[str, str], str] = {
    ("offline_rl/runs.py", "build"): "the build path itself: the algorithm's sampler after its agent",
    ("offline_rl/runs.py", "fit"): "the run API's door to the loop",
    ("offline_rl/training.py", "train"): "the loop's door for one agent (`OneAgent`), what `runs.fit` is for K seeds",
    ("offline_rl/updaters.py", "make_updater"): "the speed layer: the seeds' built samplers stacked as one",
    ("offline_rl/algos/__init__.py", "sampler_for"): "the default sampler of an algorithm without a make_sampler: "
                                                     "epochs of transitions at the agent's batch size",
    ("offline_rl/algos/iql.py", "make_sampler"): "IQL's make_sampler: the discrete or continuous module's",
    ("offline_rl/algos/iql_continuous.py", "make_sampler"): "an algorithm's own make_sampler",
    ("offline_rl/algos/bc.py", "make_sampler"): "an algorithm's own make_sampler (%BC: epochs of the kept episodes)",
    ("offline_rl/algos/decision_transformer.py", "make_sampler"): "an algorithm's own make_sampler (windows)",
    ("offline_rl/algos/decision_transformer.py", "dataset_loss"): "every window of a dataset once, for its loss "
                                                                  "(an evaluation; nothing trains on it)",
    ("offline_rl/algos/decision_transformer.py", "greedy_actions_on_log"): "every window of a log once, for the DT's "
                                                                           "actions along it (off-policy evaluation; "
                                                                           "nothing trains on it)",
    ("offline_rl/course/dt_exercise.py", "LearnerDT.make_sampler"): "exercise 3's algorithm's own make_sampler "
                                                                    "(the learner's returns-to-go), for runs.build",
    ("offline_rl/algos/config_fields.py", "metric_names"): "builds each agent on tiny data to read the names its "
                                                           "train_step returns (docs/config_and_metrics.md); algos/ "
                                                           "lies beneath runs, which imports it, so it cannot call "
                                                           "runs.build",
    ("offline_rl/ope/fqe.py", "fit_fqe"): "FQE's regression batches: an estimator's, not an agent's",
    ("offline_rl/ope/stacked_fqe.py", "fit_fqe_stacked"): "fit_fqe's batches, shared by the K stacked copies: an "
                                                          "estimator's, not an agent's",
}


def sampler_classes(trees: dict[str, ast.Module]) -> set[str]:
    """SAMPLER_CLASSES and every class of the scanned files derived from one of them (LearnerSampler), by name."""
    found = set(SAMPLER_CLASSES)
    grew = True
    while grew:
        grew = False
        for tree in trees.values():
            for node in ast.walk(tree):
                if isinstance(node, ast.ClassDef) and node.name not in found and any(
                        _name(base) in found for base in node.bases):
                    found.add(node.name)
                    grew = True
    return found


def _name(node: ast.AST) -> str | None:
    """The called or named thing's last name: `f` for `f(...)` and `a.b.f(...)`."""
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return node.attr
    return None


def build_calls(tree: ast.Module, watched: set[str]) -> list[tuple[str, int, str]]:
    """(the enclosing function as `f`, `Class.method` or `f.inner`, or `<module>`; line; the name called) of every
    call in `tree` to a name in `watched`."""
    found: list[tuple[str, int, str]] = []

    def visit(node: ast.AST, where: list[str]) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                visit(child, where + [child.name])
                continue
            if isinstance(child, ast.Call) and _name(child.func) in watched:
                found.append((".".join(where) or "<module>", child.lineno, _name(child.func)))
            visit(child, where)

    visit(tree, [])
    return found


def parse_files(root: Path, folders: tuple[str, ...]) -> dict[str, ast.Module]:
    """Every .py file under `root`/folder for each folder, parsed, by its path relative to `root`."""
    return {path.relative_to(root).as_posix(): ast.parse(path.read_text(), filename=str(path))
            for folder in folders for path in sorted((root / folder).rglob("*.py"))}


def scan(root: Path, folders: tuple[str, ...] = SCANNED,
         allowed: dict[tuple[str, str], str] | None = None) -> tuple[list[str], set[tuple[str, str]]]:
    """(one line per call that builds a sampler or drives the loop outside `allowed`, the allowed places that did)."""
    allowed = ALLOWED if allowed is None else allowed
    trees = parse_files(root, folders)
    watched = sampler_classes(trees) | BUILDERS
    violations, used = [], set()
    for path, tree in trees.items():
        for where, line, name in build_calls(tree, watched):
            if (path, where) in allowed:
                used.add((path, where))
            else:
                violations.append(f"{path}:{line}: {name}(...) in {where}")
    return violations, used


def test_only_the_run_api_builds_samplers_and_drives_the_loop():
    violations, _ = scan(ROOT)
    assert not violations, ("a sampler built or the loop driven outside the run API (build through runs.build and "
                            "train with runs.fit or training.train; or say why in ALLOWED): " + "; ".join(violations))


def test_every_allowed_place_still_builds():
    """An allowed place that no longer makes such a call leaves the list (so the list stays the true exceptions)."""
    _, used = scan(ROOT)
    stale = sorted(set(ALLOWED) - used)
    assert not stale, f"ALLOWED names places that make no such call any more: {stale}"


def test_reasons_are_given():
    assert all(len(reason) > 20 for reason in ALLOWED.values())


PLANTED = '''
from offline_rl import algos, training
from offline_rl.data import EpochSampler
from offline_rl.algos import decision_transformer as dt


class MySampler(dt.TrajectorySampler):
    pass


class Other(MySampler):
    pass


sampler = EpochSampler(ds, 256, seed=0)


def train_here(agent, ds):
    training.train_agents(agent, MySampler(ds, 10, 32, 1.0, 500), loop, seeds=[0])
    return Other(ds), algos.sampler_for(module, ds, agent, 0)


class Algo:
    def make_sampler(self, dataset, agent, seed=0):
        return EpochSampler(dataset, 8, seed=seed)

    def helper(self, ds):
        return dt.make_sampler(ds, None)
'''


def test_the_scan_finds_planted_builds(tmp_path):
    (tmp_path / "pkg").mkdir()
    (tmp_path / "pkg" / "planted.py").write_text(PLANTED)
    (tmp_path / "pkg" / "clean.py").write_text("from offline_rl import runs\n\n"
                                               "agent, sampler = runs.build('bc', ds, 0)\n"
                                               "runs.fit(updater, sampler, loop, seeds=[0])\n")
    violations, used = scan(tmp_path, ("pkg",), allowed={("pkg/planted.py", "Algo.make_sampler"): "its own"})
    assert violations == ["pkg/planted.py:15: EpochSampler(...) in <module>",
                          "pkg/planted.py:19: train_agents(...) in train_here",
                          "pkg/planted.py:19: MySampler(...) in train_here",  # a subclass, and its subclass
                          "pkg/planted.py:20: Other(...) in train_here",
                          "pkg/planted.py:20: sampler_for(...) in train_here",
                          "pkg/planted.py:28: make_sampler(...) in Algo.helper"]  # only Algo.make_sampler is allowed
    assert used == {("pkg/planted.py", "Algo.make_sampler")}


# ---------------------------------------------------------------------- what moving the course onto runs.build kept
def _continuous_data() -> OfflineDataset:
    """Three made-up episodes of 12 steps: 3-d states, 1-d actions in [-1, 1]."""
    rng = np.random.default_rng(0)
    episodes = [{"observations": rng.normal(size=(13, 3)).astype(np.float32),
                 "actions": rng.uniform(-1, 1, (12, 1)).astype(np.float32),
                 "rewards": rng.normal(size=12).astype(np.float32), "terminations": np.zeros(12, bool),
                 "truncations": np.arange(12) == 11} for _ in range(3)]
    return OfflineDataset.from_episodes(episodes, gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
                                        gym.spaces.Box(-1, 1, (1,), np.float32))


def _flat(state: Any, prefix: str = "") -> dict[str, Any]:
    """A nested state (dicts, lists, tensors, numbers) as {path: leaf}."""
    if isinstance(state, dict):
        return {k: v for key, value in state.items() for k, v in _flat(value, f"{prefix}/{key}").items()}
    if isinstance(state, (list, tuple)):
        return {k: v for i, value in enumerate(state) for k, v in _flat(value, f"{prefix}[{i}]").items()}
    return {prefix: state}


def _same_state(a: Any, b: Any) -> bool:
    fa, fb = _flat(a), _flat(b)
    return fa.keys() == fb.keys() and all(
        torch.equal(x, fb[k]) if isinstance(x, torch.Tensor) else x == fb[k] for k, x in fa.items())


@pytest.mark.parametrize("kind", ["discrete", "continuous"])
@pytest.mark.parametrize("algo", list(algos.ALGOS))
def test_make_agent_given_the_dataset_builds_the_agent_it_built_without(algo, kind):
    """runs.build passes the data to `make_agent`, which the course's own builds did not: the same seed gives the
    same agent (weights, optimizer state, normalizer, config) either way. (Only %BC with normalize_obs differs: its
    statistics are then the kept episodes', as `offline-rl train bc` has them; the course's %BC does not normalize.)"""
    ds = collect_dataset("CartPole-v1", episodes=3, seed=0) if kind == "discrete" else _continuous_data()
    module, spec, small = algos.get_algo(algo), DatasetSpec.from_dataset(ds), {"preset": "tiny"} if algo == "dt" else {}
    seed_everything(0)
    try:
        without = module.make_agent(spec, **small)
    except ValueError:  # an action space the algorithm refuses (DQN and CQL on continuous actions)
        pytest.skip(f"{algo} takes no {kind} actions")
    seed_everything(0)
    given = module.make_agent(spec, dataset=ds, **small)
    assert dataclasses.asdict(given.config) == dataclasses.asdict(without.config)
    assert _same_state(given.state_dict(), without.state_dict())
    if algo == "bc":  # (the check can fail: %BC normalizing by its kept episodes is another agent)
        seed_everything(0)
        filtered = module.make_agent(spec, dataset=ds, top_fraction=0.3)
        seed_everything(0)
        assert not _same_state(filtered.state_dict(), module.make_agent(spec, top_fraction=0.3).state_dict())


def test_build_takes_an_algorithm_of_its_own():
    """An object with the protocol's make_agent (and no make_sampler) is built as the package's algorithms are:
    seeded, then its agent, then the default sampler; a name it does not know is a RunSetupError."""
    ds = collect_dataset("CartPole-v1", episodes=3, seed=0)

    class Mine:
        def make_agent(self, spec, device="cpu", preset=None, dataset=None, **overrides):
            return algos.naive_dqn.make_agent(spec, device=device, preset=preset, **overrides)

    agent, sampler = runs.build(Mine(), ds, 3, overrides={"batch_size": 16})
    twin, twin_sampler = runs.build("naive-dqn", ds, 3, overrides={"batch_size": 16})
    assert _same_state(agent.state_dict(), twin.state_dict())
    assert torch.equal(sampler.sample_indices(), twin_sampler.sample_indices()) and sampler.batch_size == 16
    with pytest.raises(runs.RunSetupError, match="unknown algorithm"):
        runs.build("not-an-algo", ds, 0)
