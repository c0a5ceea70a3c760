"""Small shared helpers: devices, seeding, threads, atomic files, JSON."""

from __future__ import annotations

import json
import os
import platform
import random
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import torch


def get_device(device: str | None = None) -> torch.device:
    """The device to train on: `device` if given ("cpu", "cuda", "cuda:1"), else CUDA when present."""
    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device} was asked for but torch sees no CUDA device; use --device cpu")
    return dev


def configure_threads(n: int | None = None) -> None:
    """Use `n` intra-op threads (default 1, or $OFFLINE_RL_THREADS).

    On a 2-core laptop, torch's OpenMP threads busy-spin and stall whenever anything else runs (an
    environment, the OS); small networks train as fast on one thread, which leaves a core free.
    """
    if n is None:
        n = int(os.environ.get("OFFLINE_RL_THREADS", "1"))
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (CPU and CUDA) so a run repeats exactly on the CPU."""
    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """Every global RNG state as tensors, numbers and strings (so a checkpoint loads with weights_only=True)."""
    version, internal, gauss = random.getstate()
    name, keys, pos, has_gauss, cached = np.random.get_state()
    state = {"python": {"version": version, "state": torch.tensor(internal, dtype=torch.int64), "gauss": gauss},
             "numpy": {"name": str(name), "keys": torch.from_numpy(keys.astype(np.int64)), "pos": int(pos),
                       "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
             "torch": torch.get_rng_state()}
    if torch.cuda.is_available():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def set_rng_state(state: dict[str, Any]) -> None:
    py, npy = state["python"], state["numpy"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
    np.random.set_state((npy["name"], npy["keys"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"],
                         npy["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that a crash at any moment leaves either the old or the new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def _jsonable(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, torch.Tensor):
        return _jsonable(x.detach().cpu().tolist())
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, (np.floating, float)):
        x = float(x)
        return x if np.isfinite(x) else None if np.isnan(x) else ("inf" if x > 0 else "-inf")
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, Path):
        return str(x)
    return x


def write_json(path: str | Path, obj: Any) -> None:
    """Atomically write `obj` as indented JSON (tensors, arrays and NumPy scalars converted)."""
    atomic_write_bytes(path, (json.dumps(_jsonable(obj), indent=2) + "\n").encode())


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}); the file is corrupt or was cut short") from None


def in_notebook() -> bool:
    """True inside a Jupyter/IPython kernel (Jupyter, VS Code, Colab), whose command line is the kernel's own."""
    return "ipykernel" in sys.modules


_DISTRIBUTIONS = {"torch": "torch", "numpy": "numpy", "gymnasium": "gymnasium", "minari": "minari",
                  "gymnasium_robotics": "gymnasium-robotics", "mujoco": "mujoco"}


def versions() -> dict[str, str]:
    """Versions of what produced a result, for summary.json.

    Read from the installed distributions' metadata (`importlib.metadata`), never by importing them:
    importing gymnasium-robotics only to read its version printed its registration warnings on every command.
    """
    from importlib import metadata

    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for key, dist in _DISTRIBUTIONS.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # an optional package that is not installed
            pass
    out["torch"] = torch.__version__  # the running build (e.g. "2.13.0+cpu"), already imported
    from offline_rl import __version__

    out["offline_rl"] = __version__
    return out


def _protected_folders() -> list[Path]:
    """Folders `--overwrite` must never delete: the current folder, its parents, and the home folder."""
    cwd = Path.cwd().resolve()
    return [cwd, *cwd.parents, Path.home().resolve()]


def check_out_dir(out: str | Path, overwrite: bool = False, resume: bool = False) -> None:
    """Raise FileExistsError when `prepare_out_dir` would refuse `out` (it changes nothing)."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise FileExistsError(f"{out} is a file, not a folder; choose another --out")
    if out.exists() and any(out.iterdir()) and not (overwrite or resume):
        raise FileExistsError(
            f"{out} already holds an earlier run; pass --overwrite to replace it, --resume to continue it, "
            "or choose another --out")
    if out.exists() and overwrite and not resume and out.resolve() in _protected_folders():
        raise FileExistsError(f"--overwrite would delete {out.resolve()} (the current folder, one above it, or "
                              "your home folder); choose a subfolder as --out")


def prepare_out_dir(out: str | Path, overwrite: bool = False, resume: bool = False) -> Path:
    """Create a run directory; refuse to reuse a non-empty one unless `overwrite` (or `resume`).

    `overwrite` deletes the folder first, except the current folder, one above it or the home folder.
    """
    out = Path(out)
    check_out_dir(out, overwrite=overwrite, resume=resume)
    if out.exists() and overwrite and not resume:
        import shutil

        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out
