"""The algorithms `offline-rl train` knows, by name.

Each module provides
    make_agent(spec: DatasetSpec, device, preset: str | None = None, dataset: OfflineDataset | None = None,
               **overrides) -> agent     (see offline_rl.training for what an agent is)
and optionally `PRESETS: dict[str, dict]` and `make_sampler(dataset, agent, seed)` (default: an
EpochSampler over transitions with the agent's `config.batch_size`).

`offline-rl train ALGO --help` reads `ALGOS` below as text (offline_rl.config_source), without importing torch:
keep it a dict literal of `"name": module`, each module imported at the top of this file.
"""

from __future__ import annotations

from types import ModuleType

from offline_rl.algos import bc, cql, decision_transformer, iql, naive_dqn
from offline_rl.algos.config import make_config
from offline_rl.data import EpochSampler

ALGOS: dict[str, ModuleType] = {
    "naive-dqn": naive_dqn,
    "cql": cql,
    "iql": iql,
    "bc": bc,
    "dt": decision_transformer,
}


def available() -> list[str]:
    """The algorithm names `offline-rl train` takes."""
    return list(ALGOS)


def get_algo(name: str) -> ModuleType:
    """The module of algorithm `name` (ValueError naming the available ones for an unknown name)."""
    if name not in ALGOS:
        raise ValueError(f"unknown algorithm '{name}'; available: {', '.join(available())}")
    return ALGOS[name]


def sampler_for(algo: ModuleType, dataset, agent, seed: int = 0):
    """The batches `algo`'s agent trains on: the module's `make_sampler(dataset, agent, seed)` where it has one,
    else an EpochSampler over the transitions (every transition once per epoch) with the agent's batch size."""
    if hasattr(algo, "make_sampler"):
        return algo.make_sampler(dataset, agent, seed)
    return EpochSampler(dataset, agent.config.batch_size, seed=seed)


__all__ = ["ALGOS", "available", "get_algo", "make_config", "sampler_for"]
