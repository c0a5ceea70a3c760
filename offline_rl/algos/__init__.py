"""The algorithms `offline-rl train` knows, by name.

Each module provides
    make_agent(spec: DatasetSpec, device, preset: str | None = None, dataset: OfflineDataset | None = None,
               **overrides) -> agent     (see offline_rl.training for what an agent is)
and optionally `PRESETS: dict[str, dict]` and `make_sampler(dataset, agent, seed)` (default: an
EpochSampler over transitions with the agent's `config.batch_size`).
"""

from __future__ import annotations

import importlib
from types import ModuleType

ALGOS: dict[str, str] = {
    "naive-dqn": "offline_rl.algos.naive_dqn",
    "cql": "offline_rl.algos.cql",
    "iql": "offline_rl.algos.iql",
    "bc": "offline_rl.algos.bc",
    "dt": "offline_rl.algos.decision_transformer",
}


def available() -> list[str]:
    """The algorithm names whose module exists in this checkout."""
    out = []
    for name, mod in ALGOS.items():
        if importlib.util.find_spec(mod) is not None:
            out.append(name)
    return out


def get_algo(name: str) -> ModuleType:
    if name not in ALGOS:
        raise ValueError(f"unknown algorithm '{name}'; available: {', '.join(available()) or 'none yet'}")
    try:
        return importlib.import_module(ALGOS[name])
    except ModuleNotFoundError as e:
        if e.name == ALGOS[name]:
            raise ValueError(f"algorithm '{name}' is not implemented yet; available: "
                             f"{', '.join(available()) or 'none yet'}") from None
        raise
