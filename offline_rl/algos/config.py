"""An algorithm's config dataclass built from its defaults, a named preset and the caller's overrides.

Its own module (not the package's `__init__`) because every algorithm module imports it and the package's
`__init__` imports every algorithm module: keeping it here keeps that import one-way.
"""

from __future__ import annotations

import dataclasses
from typing import Any


def make_config(cls, preset: str | None, presets: dict[str, dict], overrides: dict[str, Any],
                name: str = "", base: dict[str, Any] | None = None):
    """`cls(**base, **presets[preset], **overrides)` (defaults < preset < overrides), with a clear error
    for an unknown preset or field. JSON lists (how `offline-rl evaluate` reads tuples back) become tuples.
    """
    name = name or cls.__name__
    if preset is not None and preset not in presets:
        raise ValueError(f"unknown {name} preset '{preset}'; presets: {', '.join(presets) or 'none'}")
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - fields)
    if unknown:
        raise ValueError(f"unknown {name} config field(s) {', '.join(unknown)}; fields: {', '.join(sorted(fields))}")
    kwargs = {**(base or {}), **(presets.get(preset, {}) if preset else {}), **overrides}
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in kwargs.items()})
