"""Checkpoint files: `torch.save` written atomically, read back with `weights_only=True` and clear errors.

Its own module so that both the training loop (`offline_rl.training`) and code that only saves or loads weights
(`offline_rl.algos.reinforce`'s experts, `offline_rl.runs`) import it without importing each other.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import torch

from offline_rl.utils import atomic_write_bytes

CHECKPOINT_FORMAT = 3  # 2: RNG states as tensors, loaded with weights_only=True; 3: the one agent state layout


def save_checkpoint(path: str | Path, payload: dict[str, Any]) -> None:
    """torch.save into memory, then an atomic rename: a crash leaves the previous checkpoint intact."""
    buf = io.BytesIO()
    torch.save(payload, buf)
    atomic_write_bytes(path, buf.getvalue())


def load_checkpoint(path: str | Path, map_location: str | torch.device = "cpu") -> dict[str, Any]:
    """Load a checkpoint; a missing, truncated, corrupt or unsafe file gives an error that names it.

    Checkpoints hold only tensors, plain containers, numbers and strings, and are read with
    `torch.load(..., weights_only=True)`: a file that carries any other pickled object (which could run
    code when unpickled) is refused, not executed.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"checkpoint {path} does not exist")
    try:
        payload = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        if "weights_only" in str(e) or "Weights only" in str(e):
            raise ValueError(f"checkpoint {path} holds pickled Python objects, not only tensors and plain data; "
                             "it was not written by offline-rl and is refused, because unpickling it could run "
                             "arbitrary code. Only open checkpoints you trust") from None
        raise ValueError(f"checkpoint {path} is corrupt or truncated and cannot be loaded "
                         f"({type(e).__name__}); delete it or resume from an earlier copy") from None
    except Exception as e:  # noqa: BLE001 - torch/zip errors all mean "unreadable file"
        raise ValueError(f"checkpoint {path} is corrupt or truncated and cannot be loaded "
                         f"({type(e).__name__}); delete it or resume from an earlier copy") from None
    if isinstance(payload, dict) and payload.get("format") == 2:
        raise ValueError(f"checkpoint {path} was written by an earlier offline-rl (checkpoint format 2, whose agent "
                         "states have another layout): train the run again, or resume it with the version that "
                         "wrote it")
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise ValueError(f"checkpoint {path} is not an offline-rl checkpoint (format {CHECKPOINT_FORMAT})")
    return payload
