"""Small shared helpers: devices, seeding, threads, atomic files, JSON, a command-line parser."""

from __future__ import annotations

import argparse
import difflib
import json
import os
import platform
import random
import re
import shutil
import sys
import tempfile
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from offline_rl import __version__

if TYPE_CHECKING:
    import torch

# torch and tqdm are imported inside the functions that use them: the CLI imports this module, and
# `offline-rl --help` or an argument error should answer before torch (seconds) has loaded.


def get_device(device: str | None = None) -> torch.device:
    """The device to train on: `device` if given ("cpu", "cuda", "cuda:1"), else CUDA when present."""
    import torch

    if device in (None, "", "auto"):
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    dev = torch.device(device)
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"--device {device} was asked for but torch sees no CUDA device; use --device cpu")
    return dev


def native_bf16_matmul(device: "torch.device") -> bool:
    """Whether `device` multiplies bf16 matrices in hardware (several times faster than fp32 there): CUDA's
    `torch.cuda.is_bf16_supported()`; on a CPU, Intel AMX (the `amx_bf16` flag of Linux's /proc/cpuinfo;
    elsewhere no, so fp32 stays the safe default)."""
    import torch

    if device.type == "cuda":
        return bool(torch.cuda.is_bf16_supported())
    if device.type == "cpu" and platform.system() == "Linux":
        try:
            return " amx_bf16" in Path("/proc/cpuinfo").read_text()
        except OSError:
            return False
    return False


def configure_threads(n: int | None = None) -> None:
    """Use `n` intra-op threads (default 1, or $OFFLINE_RL_THREADS).

    On a 2-core laptop, torch's OpenMP threads busy-spin and stall whenever anything else runs (an
    environment, the OS); small networks train as fast on one thread, which leaves a core free.
    """
    import torch

    if n is None:
        n = int(os.environ.get("OFFLINE_RL_THREADS", "1"))
    if torch.get_num_threads() != n:
        torch.set_num_threads(n)


def seed_everything(seed: int) -> None:
    """Seed Python, NumPy and torch (CPU and CUDA) so a run repeats exactly on the CPU."""
    import torch

    random.seed(seed)
    np.random.seed(seed % 2**32)
    torch.manual_seed(seed)


def rng_state() -> dict[str, Any]:
    """Every global RNG state as tensors, numbers and strings (so a checkpoint loads with weights_only=True)."""
    import torch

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
    import torch

    py, npy = state["python"], state["numpy"]
    random.setstate((py["version"], tuple(int(x) for x in py["state"].tolist()), py["gauss"]))
    np.random.set_state((npy["name"], npy["keys"].numpy().astype(np.uint32), npy["pos"], npy["has_gauss"],
                         npy["cached_gaussian"]))
    torch.set_rng_state(state["torch"])
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all(state["cuda"])


def _umask() -> int:
    """The process's umask: from /proc on Linux, else by setting it and straight back (not thread-safe)."""
    try:
        for line in Path("/proc/self/status").read_text().splitlines():
            if line.startswith("Umask:"):
                return int(line.split()[1], 8)
    except (OSError, ValueError):
        pass
    mask = os.umask(0o022)
    os.umask(mask)
    return mask


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write `data` to `path` so that a crash at any moment leaves either the old or the new file."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        # mkstemp creates the file 0600; give it the mode any other new file gets (0666 minus the umask)
        os.chmod(tmp, 0o666 & ~_umask())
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
    if "torch" in sys.modules and isinstance(x, sys.modules["torch"].Tensor):  # no tensor without torch loaded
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


# An absolute path inside a string: "/" at the start of the string or after a space, a quote, "=" or an opening
# bracket (not "L(j)/L(0)"), then path characters; commas and "=" may appear inside a component (a sweep's
# "beta=0.5,expectile=0.7" folder).
_ABSOLUTE_PATH = re.compile(r"(?:^|(?<=[\s\"'=(\[]))/[\w.,=+@-]+(?:/[\w.,=+@-]+)*/?")
# Programs every Unix machine has at the same place (a record may say "/usr/bin/time" measured it).
_SYSTEM_PROGRAMS = ("/usr/bin/", "/bin/")


def _portable_path(text: str, folder: Path | None, repo: Path | None) -> str:
    """One absolute path, as another machine can read it: relative to `folder` (the record's own folder) or to
    `repo` (the repository) when it lies inside one of them, else ".../" and its last one or two components."""
    trail = len(text) - len(text.rstrip(",.;:"))  # "/tmp/out," in prose: the comma is not part of the path
    path_text, tail = (text[:-trail], text[-trail:]) if trail else (text, "")
    if path_text.startswith(_SYSTEM_PROGRAMS):
        return text
    path = Path(path_text)
    for base in (folder, repo):
        if base is not None:
            try:
                return (path.relative_to(base).as_posix() or ".") + tail
            except ValueError:
                pass
    parts = path.parts[1:]  # without the root "/"
    return ".../" + "/".join(parts[-min(2, max(len(parts) - 1, 1)):]) + tail


def portable_paths(obj: Any, folder: str | Path | None = None, repo: str | Path | None = None) -> Any:
    """`obj` (JSON-like: dicts, lists, strings) with every absolute path in its strings made portable: relative
    to `folder` or `repo` where it lies inside them, otherwise shortened to ".../last/components" — so a record
    names no folder of the machine it ran on (`/work/runs/bc_s0` becomes `.../runs/bc_s0`)."""
    folder = Path(folder).resolve() if folder is not None else None
    repo = Path(repo).resolve() if repo is not None else None
    if isinstance(obj, dict):
        return {k: portable_paths(v, folder, repo) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [portable_paths(v, folder, repo) for v in obj]
    if isinstance(obj, Path):
        obj = str(obj)
    if isinstance(obj, str) and "/" in obj:
        return _ABSOLUTE_PATH.sub(lambda m: _portable_path(m.group(0), folder, repo), obj)
    return obj


def write_record(path: str | Path, obj: Any) -> None:
    """`write_json` for a record others will read (bench/results, a lesson's summary.json): its paths made
    portable by `portable_paths`, relative to the record's own folder or to the repository."""
    path = Path(path)
    repo = Path(__file__).resolve().parent.parent
    write_json(path, portable_paths(_jsonable(obj), folder=path.resolve().parent,
                                    repo=repo if (repo / "pyproject.toml").is_file() else None))


def read_json(path: str | Path) -> Any:
    path = Path(path)
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path} does not exist") from None
    except json.JSONDecodeError as e:
        raise ValueError(f"{path} is not valid JSON ({e}); the file is corrupt or was cut short") from None


def did_you_mean(word: str, known: list[str] | tuple[str, ...]) -> str:
    """"; did you mean --quick?" for the closest of `known` to a mistyped `word` (difflib), else ""."""
    close = difflib.get_close_matches(word, list(known), n=2, cutoff=0.6)
    return f"; did you mean {' or '.join(close)}?" if close else ""


class StrictParser(argparse.ArgumentParser):
    """argparse whose every error is one line `PROG: error: ...` with exit status 2, and where an unknown
    option or command is an error naming its close match ("no option --quik; did you mean --quick?").

    Plain argparse reports an unknown option of a subcommand on the top-level parser, without a suggestion;
    `parse_args` here reports it on the subcommand that was given, with that subcommand's options.
    """

    def error(self, message: str):  # noqa: D401
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        raise SystemExit(2)

    def _check_value(self, action: argparse.Action, value: Any) -> None:  # an unknown choice, e.g. a command
        if action.choices is not None and value not in action.choices:
            names = [str(c) for c in action.choices]
            raise argparse.ArgumentError(action, f"invalid choice: '{value}'{did_you_mean(str(value), names)} "
                                                 f"(choose from {', '.join(names)})")

    def parse_args(self, args=None, namespace=None):  # noqa: D102 - argparse's, with the errors above
        parsed, extra = self.parse_known_args(args, namespace)
        if extra:
            self.chosen_parser(parsed).reject(extra)
        return parsed

    def chosen_parser(self, parsed: argparse.Namespace) -> argparse.ArgumentParser:
        """The (sub)parser of the subcommand that `parsed` came from: `offline-rl dataset info` -> info's."""
        for action in self._actions:
            if isinstance(action, argparse._SubParsersAction):
                sub = action.choices.get(getattr(parsed, action.dest, None) or "")
                if isinstance(sub, StrictParser):
                    return sub.chosen_parser(parsed)
        return self

    def option_names(self) -> list[str]:
        return [o for action in self._actions for o in action.option_strings]

    def reject(self, extra: list[str]):
        """Exit with status 2 on the first argument of `extra` this parser does not take."""
        word = extra[0]
        if word.startswith("-") and len(word) > 1:
            option = word.split("=", 1)[0]
            self.error(f"no option {option}{did_you_mean(option, self.option_names())}")
        self.error(f"unexpected argument '{word}'" + (f" (and {' '.join(extra[1:])})" if extra[1:] else ""))


class TeeStream:
    """Writes through to `stream` and keeps a copy of what was written: all of it (`text()`, what a lesson printed
    for its output.txt), or with `max_parts` only the newest writes (`tail()`, a failed run's last lines)."""

    def __init__(self, stream, max_parts: int | None = None):
        self.stream, self.parts, self.max_parts = stream, [], max_parts

    def write(self, text: str) -> int:
        self.parts.append(text)
        if self.max_parts is not None and len(self.parts) > self.max_parts:
            del self.parts[: len(self.parts) - self.max_parts // 2]
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()

    def text(self) -> str:
        return "".join(self.parts)

    def tail(self, n: int = 5) -> str:
        """The last `n` non-blank lines (a progress bar's carriage returns count as line ends)."""
        lines = [ln for ln in self.text().replace("\r", "\n").splitlines() if ln.strip()]
        return "\n".join(lines[-n:])

    def __getattr__(self, name):  # isatty, encoding, fileno...: the stream's own
        return getattr(self.stream, name)


def progress_bar(**kwargs):
    """A tqdm progress bar (`total=`, `desc=`, ...): the text bar, in a terminal and in a notebook alike.

    `tqdm.auto` would draw an ipywidget in a notebook, and a saved or unattended notebook (nbclient, the book)
    keeps only the widget's first frame as text: "runs: 0%| 0/8" under a finished cell. The text bar redraws
    itself with carriage returns on stderr, which Jupyter renders in place, so its last state is what stays.
    """
    from tqdm.std import tqdm

    return tqdm(**kwargs)


def in_notebook() -> bool:
    """True inside a Jupyter/IPython kernel (Jupyter, VS Code, Colab), whose command line is the kernel's own."""
    return "ipykernel" in sys.modules


_DISTRIBUTIONS = {"torch": "torch", "numpy": "numpy", "gymnasium": "gymnasium", "minari": "minari",
                  "gymnasium_robotics": "gymnasium-robotics", "mujoco": "mujoco"}


def cpu_model() -> str:
    """The CPU's model name (Linux's /proc/cpuinfo; elsewhere `platform.processor()`), or "unknown"."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.partition(":")[2].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def versions() -> dict[str, str]:
    """Versions of what produced a result, for summary.json.

    Read from the installed distributions' metadata (`importlib.metadata`), never by importing them:
    importing gymnasium-robotics only to read its version printed its registration warnings on every command.
    """
    out = {"python": sys.version.split()[0], "platform": platform.platform()}
    for key, dist in _DISTRIBUTIONS.items():
        try:
            out[key] = metadata.version(dist)
        except metadata.PackageNotFoundError:  # an optional package that is not installed
            pass
    if "torch" in sys.modules:  # the running build (e.g. "2.13.0+cpu") rather than the distribution's number
        torch = sys.modules["torch"]
        out["torch"] = torch.__version__
        # the kernels that ran: AVX2 and AVX-512 round differently, and a chaotic rollout (the pen's contacts)
        # turns that round-off into other returns, so a result reproduces exactly only on the same kind
        out["cpu_capability"] = torch.backends.cpu.get_cpu_capability()
    out["cpu"] = cpu_model()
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
        shutil.rmtree(out)
    out.mkdir(parents=True, exist_ok=True)
    return out
