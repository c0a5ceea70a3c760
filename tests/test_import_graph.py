"""The package's imports, read from its source (ast): no import circle between modules of offline_rl, imports at
the top of the core library's files except the listed reasons, and `offline-rl --help` imports no torch."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parent.parent / "offline_rl"

# What may be imported inside a function anywhere in the core library: optional extras (and MuJoCo's Adroit
# registration, which loads the MuJoCo bindings), imported only where they are used so a missing extra fails
# only the command that needs it.
OPTIONAL_EXTRAS = {
    "ray",  # offline-rl sweep --executor ray (parallel.py)
    "IPython.display",  # figures shown inline in a notebook (plotting.py)
    "torch.utils.tensorboard",  # --tensorboard (training.py)
    "gymnasium_robotics",  # the Adroit pen env, registered only by what writes pen data (collect.py)
}
# The modules `offline-rl --help` and `train ALGO --help` import: what they use that imports torch or matplotlib
# is imported inside the functions that use it, so the help answers before torch has loaded. The subprocess test
# below checks that the help does import each of them (so none is here without a reason).
HELP_PATH = {"offline_rl.cli", "offline_rl.runs", "offline_rl.sweep", "offline_rl.utils"}
# The course harness (offline_rl/course/) is held to the same rule, with its own reasons: the book's and the
# notebooks' extras (pip install -e ".[book]"), the video extra, and two laziness rules that keep processes light.
COURSE_OPTIONAL_EXTRAS = {"jupytext", "markdown_it", "mdit_py_plugins", "latex2mathml", "pygments", "nbformat",
                          "offline_rl.video"}  # imageio / ffmpeg: `pip install -e ".[video]"`
COURSE_LAZY = {
    # run_parallel's fresh worker processes import the job modules (cartpole, which_method, recap, compounding)
    # and never plot: matplotlib would add 0.35-0.5 s to each worker (lesson 6 starts 54).
    "offline_rl.plotting",
    # course/__init__ is on `offline-rl --help`'s path: the claim statistics import NumPy, which the help does not
    # need.
    "offline_rl.course.claims",
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _type_checking_only(tree: ast.AST) -> set[int]:
    """The ids of the import nodes under `if TYPE_CHECKING:` (never run)."""
    skipped = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            skipped |= {id(n) for stmt in node.body for n in ast.walk(stmt)}
    return skipped


def imports_of(name: str) -> list[tuple[str, bool, int]]:
    """(imported module, inside a function?, line) for every import statement in module `name` (modules of any
    package; `from package import name` gives package.name where that is a module)."""
    tree = ast.parse(MODULES[name].read_text())
    skipped = _type_checking_only(tree)
    inner = {id(n) for f in ast.walk(tree) if isinstance(f, (ast.FunctionDef, ast.AsyncFunctionDef))
             for n in ast.walk(f)}
    found = []
    for node in ast.walk(tree):
        if id(node) in skipped:
            continue
        if isinstance(node, ast.Import):
            found += [(alias.name, id(node) in inner, node.lineno) for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative: from the importer's package
                base = name.split(".")[: len(name.split(".")) - node.level + (1 if is_package(name) else 0)]
                origin = ".".join(base + ([node.module] if node.module else []))
            else:
                origin = node.module
            for alias in node.names:
                full = f"{origin}.{alias.name}"
                found.append((full if full in MODULES else origin, id(node) in inner, node.lineno))
    return found


def edges_of(name: str) -> set[str]:
    """The package's modules that importing `name` (or calling its functions) runs: each one it imports, and
    the packages above it (their __init__ runs first) that do not hold `name` itself."""
    out = set()
    for target, _, _ in imports_of(name):
        parts = target.split(".")
        for i in range(1, len(parts) + 1):
            module = ".".join(parts[:i])
            if module in MODULES and module != name and not (i < len(parts) and name.startswith(module + ".")):
                out.add(module)
    return out


def find_circle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import circle (a path that comes back to where it started), or None."""
    state: dict[str, int] = {}  # 1: on the current path, 2: done
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                return path[path.index(nxt):] + [nxt]
            if nxt not in state:
                found = visit(nxt)
                if found:
                    return found
        path.pop()
        state[node] = 2
        return None

    for start in sorted(graph):
        if start not in state:
            found = visit(start)
            if found:
                return found
    return None


def test_find_circle_finds_one_and_only_one():
    assert find_circle({"a": {"b"}, "b": {"c"}, "c": set()}) is None
    assert find_circle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]


def test_from_package_import_module_is_that_module():
    targets = {t for t, _, _ in imports_of("offline_rl.algos")}
    assert "offline_rl.algos.cql" in targets and "offline_rl.algos.config" in targets
    assert "offline_rl.algos" in edges_of("offline_rl.stacked")  # algos.protocol runs the package's __init__ first


def test_no_import_circle_between_modules_of_the_package():
    """Module-level and function-level imports alike: an import deferred into a function still closes a loop."""
    graph = {name: edges_of(name) for name in MODULES}
    circle = find_circle(graph)
    assert circle is None, "import circle: " + " -> ".join(circle)


def folder_of(name: str) -> str:
    """A module's folder-level node: its sub-package (offline_rl.algos, offline_rl.ope, offline_rl.course) for a
    module inside one, else the module itself (offline_rl.training)."""
    parts = name.split(".")
    return ".".join(parts[:2]) if len(parts) > 2 or is_package(name) else name


def test_no_import_circle_between_folders_of_the_package():
    """The same with each sub-package as one node: e.g. algos.reinforce -> training -> stacked -> algos.protocol
    is a loop between the folder algos and the modules training and stacked."""
    graph: dict[str, set[str]] = {}
    for name in MODULES:
        graph.setdefault(folder_of(name), set()).update(
            folder_of(t) for t in edges_of(name) if folder_of(t) != folder_of(name))
    circle = find_circle(graph)
    assert circle is None, "import circle between folders: " + " -> ".join(circle)


# The speed layer: how the loop's updater is made (K seeds stacked as one, the compiled step). The loop takes a ready
# updater (`training.train_agents`), so neither it nor anything it imports reaches these.
SPEED_LAYER = {"offline_rl.stacked", "offline_rl.functional_step", "offline_rl.updaters"}
THE_LOOP = {"offline_rl.training", "offline_rl.train_log"}


def reachable_from(start: str, graph: dict[str, set[str]]) -> set[str]:
    """Every module that importing `start` imports, directly or through others."""
    seen: set[str] = set()
    todo = [start]
    while todo:
        for nxt in graph.get(todo.pop(), ()):
            if nxt not in seen:
                seen.add(nxt)
                todo.append(nxt)
    return seen


def test_reachable_from_follows_imports_through_modules():
    assert reachable_from("a", {"a": {"b"}, "b": {"c"}, "c": set()}) == {"b", "c"}


def test_the_training_loop_imports_no_speed_layer():
    """training -> stacked was the one arrow back up: the loop decided whether to stack and compiled agents."""
    graph = {name: edges_of(name) for name in MODULES}
    assert SPEED_LAYER <= set(MODULES) and THE_LOOP <= set(MODULES)  # (the names are the package's modules)
    for loop in THE_LOOP:
        reached = reachable_from(loop, graph) & SPEED_LAYER
        assert not reached, f"{loop} imports the speed layer: {sorted(reached)} (the loop takes a ready updater)"


def _allowed(target: str, allowed: set[str]) -> bool:
    return any(target == x or target.startswith(x + ".") for x in allowed)


def test_the_core_library_imports_at_the_top():
    core = [n for n in MODULES if not n.startswith("offline_rl.course")]
    inner = [f"{MODULES[n].relative_to(PACKAGE.parent)}:{line}: {target}" for n in core
             for target, in_function, line in imports_of(n)
             if in_function and n not in HELP_PATH and not _allowed(target, OPTIONAL_EXTRAS)]
    assert not inner, ("imports inside functions (move them to the top of the file, or say why in "
                       "tests/test_import_graph.py): " + "; ".join(inner))


def test_the_course_harness_imports_at_the_top():
    """offline_rl/course/: imports inside functions only for an optional extra or a reason in COURSE_LAZY."""
    course = [n for n in MODULES if n.startswith("offline_rl.course")]
    allowed = OPTIONAL_EXTRAS | COURSE_OPTIONAL_EXTRAS | COURSE_LAZY
    inner = [f"{MODULES[n].relative_to(PACKAGE.parent)}:{line}: {target}" for n in course
             for target, in_function, line in imports_of(n) if in_function and not _allowed(target, allowed)]
    assert course, "the check found no course module"
    assert not inner, ("imports inside functions of the course (move them to the top of the file, or say why in "
                       "tests/test_import_graph.py): " + "; ".join(inner))


def test_the_lazy_plotting_keeps_the_job_modules_free_of_matplotlib():
    """COURSE_LAZY's reason, checked: importing a module whose functions run as worker jobs loads no matplotlib."""
    code = ("import sys; import offline_rl.course.cartpole, offline_rl.course.which_method, "
            "offline_rl.course.recap, offline_rl.course.compounding; print('matplotlib' in sys.modules)")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == "False"


@pytest.mark.parametrize("argv", [["--help"], ["train", "iql", "--help"]])
def test_help_imports_no_torch(argv):
    """`python -X importtime -m offline_rl.cli ARGV`: every module the help imported, from Python's own list."""
    r = subprocess.run([sys.executable, "-X", "importtime", "-m", "offline_rl.cli", *argv], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "usage: offline-rl" in r.stdout
    loaded = {line.rpartition("|")[2].strip() for line in r.stderr.splitlines() if line.startswith("import time:")}
    assert "offline_rl.runs" in loaded  # (the list was read)
    assert "torch" not in loaded, f"offline-rl {' '.join(argv)} imported torch"
    assert "matplotlib" not in loaded
    imported_by_help = HELP_PATH - {"offline_rl.cli"}  # (run as __main__, so not in the list)
    assert imported_by_help <= loaded, f"not on the help's path: {sorted(imported_by_help - loaded)}"
    if argv[0] == "train":
        assert "iql config fields (IQLDiscreteConfig" in r.stdout


def calls_of(name: str, function: str) -> list[int]:
    """The lines where module `name` calls `function` (as `function(...)` or `anything.function(...)`)."""
    tree = ast.parse(MODULES[name].read_text())
    return [node.lineno for node in ast.walk(tree) if isinstance(node, ast.Call) and (
        (isinstance(node.func, ast.Name) and node.func.id == function)
        or (isinstance(node.func, ast.Attribute) and node.func.attr == function))]


def test_only_the_run_api_drives_the_loop_of_k_seeds():
    """`training.train_agents` is reached through `runs.fit` (and `training.train`, one agent): a module that calls
    it itself builds a run beside the run API."""
    callers = {name for name in MODULES if calls_of(name, "train_agents")}
    assert callers <= {"offline_rl.runs", "offline_rl.training"}, sorted(callers)
    assert callers, "the check found no caller at all (has train_agents been renamed?)"
