"""The config fields of each algorithm, read from the source of its config dataclass (torch is not imported).

`offline-rl train ALGO --help` lists them and docs/config_and_metrics.md tabulates them
(`offline_rl.algos.config_fields`). A field's comment is the `# ...` after it (and the `#` lines just above it),
as written in the algorithm's file, so the help says what the code says:

    hidden: tuple[int, ...] = (128, 128)  # MLP widths of V, both Qs and the actor (ReLU)

The algorithms are the `ALGOS` dict of offline_rl/algos/__init__.py, read as text. Which dataclass an algorithm
uses is read from its `make_agent`: the class it gives `make_config`, or, for an algorithm that picks a module
(IQL: discrete or continuous actions), the classes of the algorithm modules it names. Parsing instead of importing
keeps `--help` fast: the algorithm files import torch. This module lives outside `offline_rl.algos` because
importing anything in that package runs its `__init__`, which imports every algorithm.
"""

from __future__ import annotations

import ast
import io
import textwrap
import tokenize
from dataclasses import dataclass
from pathlib import Path

PACKAGE_ROOT = Path(__file__).resolve().parent.parent  # the folder that holds offline_rl/


def module_file(module: str) -> Path:
    """The source file of a module of this package, from its dotted name (a package: its __init__.py)."""
    path = PACKAGE_ROOT.joinpath(*module.split("."))
    return path / "__init__.py" if path.is_dir() else path.with_suffix(".py")


@dataclass
class ConfigField:
    """One field of a config dataclass: its name, annotation, default (as written) and comment."""

    name: str
    type: str
    default: str | None  # None: no default (filled in from the data, e.g. BC's obs_dim)
    comment: str


@dataclass
class ConfigClass:
    """A config dataclass: where it is and its fields in dataclass order (inherited ones first)."""

    module: str
    name: str
    doc: str
    fields: list[ConfigField]


class _Source:
    """One module's file: its syntax tree and its comments by line."""

    def __init__(self, module: str):
        path = module_file(module)
        if not path.is_file():
            raise ValueError(f"module {module} is not in this checkout ({path} does not exist)")
        self.module, self.path = module, path
        self.text = self.path.read_text()
        self.tree = ast.parse(self.text)
        self.trailing: dict[int, str] = {}  # line -> the comment after code on that line
        self.alone: dict[int, str] = {}  # line -> a comment that is the whole line
        code_lines = set()
        for tok in tokenize.generate_tokens(io.StringIO(self.text).readline):
            if tok.type == tokenize.COMMENT:
                (self.trailing if tok.start[0] in code_lines else self.alone)[tok.start[0]] = tok.string
            elif tok.type not in (tokenize.NL, tokenize.NEWLINE, tokenize.INDENT, tokenize.DEDENT):
                code_lines.update(range(tok.start[0], tok.end[0] + 1))

    def top_level(self, name: str) -> ast.AST | None:
        for node in self.tree.body:
            if isinstance(node, (ast.ClassDef, ast.FunctionDef)) and node.name == name:
                return node
            if isinstance(node, ast.Assign) and any(isinstance(t, ast.Name) and t.id == name for t in node.targets):
                return node
            if isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and node.target.id == name:
                return node
        return None

    def imported_from(self, name: str) -> str | None:
        """The module `name` is imported from at the top of this file (`from M import name`), or None."""
        for node in self.tree.body:
            if isinstance(node, ast.ImportFrom) and node.module and any(
                    (a.asname or a.name) == name for a in node.names):
                return node.module
        return None

    def segment(self, node: ast.AST) -> str:
        return ast.get_source_segment(self.text, node) or ""


_SOURCES: dict[str, _Source] = {}


def _source(module: str) -> _Source:
    if module not in _SOURCES:
        _SOURCES[module] = _Source(module)
    return _SOURCES[module]


def _comment_text(raw: str) -> str:
    return raw.lstrip("#").strip()


def _field_comment(src: _Source, node: ast.AnnAssign, previous_end: int) -> str:
    """The `#` lines right above the field (after the previous field's own comment) and the comment after it,
    with its continuation lines (comment-only lines below it whose text is indented: `#      more`)."""
    above = []
    line = node.lineno - 1
    while line > previous_end and line in src.alone:
        above.insert(0, _comment_text(src.alone[line]))
        line -= 1
    after = []
    end = node.end_lineno or node.lineno
    if end in src.trailing:
        after.append(_comment_text(src.trailing[end]))
        line = end + 1
        while line in src.alone and src.alone[line].startswith("#  "):
            after.append(_comment_text(src.alone[line]))
            line += 1
    return " ".join(part for part in above + after if part)


def _continuation_end(src: _Source, node: ast.AnnAssign) -> int:
    """The last line of a field's trailing comment (its continuation lines included)."""
    end = node.end_lineno or node.lineno
    if end in src.trailing:
        while end + 1 in src.alone and src.alone[end + 1].startswith("#  "):
            end += 1
    return end


def _constant(src: _Source, name: str) -> str | None:
    """The literal value of a module-level constant `name` (here or in the module it comes from), or None."""
    node = src.top_level(name)
    if isinstance(node, (ast.Assign, ast.AnnAssign)) and node.value is not None:
        try:
            return repr(ast.literal_eval(node.value))
        except ValueError:
            return None
    origin = src.imported_from(name)
    return _constant(_source(origin), name) if origin else None


def _default(src: _Source, value: ast.AST | None) -> str | None:
    if value is None:
        return None
    if isinstance(value, ast.Name):  # a named constant: its value, and its name
        literal = _constant(src, value.id)
        return f"{literal} ({value.id})" if literal is not None else value.id
    return src.segment(value)


def _is_dataclass_field(node: ast.AST) -> bool:
    return isinstance(node, ast.AnnAssign) and isinstance(node.target, ast.Name) and "ClassVar" not in ast.unparse(
        node.annotation)


def read_config_class(module: str, name: str) -> ConfigClass:
    """The fields of dataclass `name` defined in `module` (or imported there), from their source."""
    src = _source(module)
    node = src.top_level(name)
    if not isinstance(node, ast.ClassDef):
        origin = src.imported_from(name)
        if origin is None:
            raise ValueError(f"{module} defines no class {name}")
        return read_config_class(origin, name)
    fields: dict[str, ConfigField] = {}
    for base in node.bases:  # dataclass inheritance: the bases' fields first, in their order
        if isinstance(base, ast.Name):
            for f in read_config_class(module, base.id).fields:
                fields[f.name] = f
    previous_end = node.body[0].end_lineno if node.body and isinstance(node.body[0], ast.Expr) else node.lineno
    for stmt in node.body:
        if _is_dataclass_field(stmt):
            comment = _field_comment(src, stmt, previous_end)
            inherited = fields.get(stmt.target.id)
            fields[stmt.target.id] = ConfigField(
                stmt.target.id, ast.unparse(stmt.annotation), _default(src, stmt.value),
                comment or (inherited.comment if inherited else ""))
            previous_end = _continuation_end(src, stmt)
        elif not isinstance(stmt, ast.Expr):
            previous_end = stmt.end_lineno or stmt.lineno
    return ConfigClass(module, name, (ast.get_docstring(node) or "").split("\n")[0], list(fields.values()))


def algorithm_modules() -> dict[str, str]:
    """{algorithm name: its module's dotted name}, read from the `ALGOS` dict of offline_rl/algos/__init__.py
    (`"cql": cql`, the module imported there by `from offline_rl.algos import cql`)."""
    src = _source("offline_rl.algos")
    node = src.top_level("ALGOS")
    if not isinstance(node, (ast.Assign, ast.AnnAssign)) or not isinstance(node.value, ast.Dict):
        raise ValueError("offline_rl/algos/__init__.py has no `ALGOS = {...}` dict")
    out = {}
    for key, value in zip(node.value.keys, node.value.values):
        origin = src.imported_from(value.id) if isinstance(value, ast.Name) else None
        if not isinstance(key, ast.Constant) or origin is None:
            raise ValueError(f"ALGOS in offline_rl/algos/__init__.py: {src.segment(value)} is not a module imported "
                             "at the top of the file (`\"name\": module`, `from offline_rl.algos import module`)")
        out[str(key.value)] = f"{origin}.{value.id}"
    return out


def config_classes(algo: str) -> list[ConfigClass]:
    """The config dataclass(es) of `offline-rl train ALGO`, found in its module's `make_agent`."""
    modules = algorithm_modules()
    if algo not in modules:
        raise ValueError(f"unknown algorithm '{algo}'; algorithms: {', '.join(modules)}")
    return _classes_of(modules[algo])


def _classes_of(module: str) -> list[ConfigClass]:
    src = _source(module)
    make_agent = src.top_level("make_agent")
    if not isinstance(make_agent, ast.FunctionDef):
        raise ValueError(f"{module} has no make_agent")
    found: list[ConfigClass] = []
    for node in ast.walk(make_agent):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "make_config"
                and node.args and isinstance(node.args[0], ast.Name)):
            found.append(read_config_class(module, node.args[0].id))
    if not found:  # a dispatcher (IQL): the algorithm modules it names (imported at the top) and calls
        named = dict.fromkeys(node.id for node in ast.walk(make_agent) if isinstance(node, ast.Name))
        for name in named:
            origin = src.imported_from(name)
            if origin is not None and module_file(f"{origin}.{name}").is_file():
                found += _classes_of(f"{origin}.{name}")
    return found


def presets(module: str) -> dict[str, str]:
    """{preset name: its settings as written} of a module's PRESETS dict (empty when it has none)."""
    src = _source(module)
    node = src.top_level("PRESETS")
    if not isinstance(node, (ast.Assign, ast.AnnAssign)) or not isinstance(node.value, ast.Dict):
        return {}
    out = {}
    for key, value in zip(node.value.keys, node.value.values):
        if isinstance(key, ast.Constant):
            out[str(key.value)] = " ".join(src.segment(value).split())
    return out


def help_text(algo: str, width: int = 100) -> str:
    """What `offline-rl train ALGO --help` adds: every config field with its default and comment, and the
    presets."""
    lines = []
    for cls in config_classes(algo):
        rel = Path(*cls.module.split(".")).with_suffix(".py")
        lines.append(f"{algo} config fields ({cls.name} in {rel}; change one with --set FIELD=VALUE):")
        column = 32  # the comments start here (below a longer "name = default")
        for f in cls.fields:
            head = f"  {f.name} = {f.default}" if f.default is not None else f"  {f.name} (from the data)"
            body = textwrap.wrap(f.comment, width - column) if f.comment else []
            if body and len(head) < column - 1:
                lines.append(f"{head:<{column}}{body.pop(0)}")
            else:
                lines.append(head)
            lines += [" " * column + b for b in body]
        found = presets(cls.module)
        if found:
            lines.append("  presets (--preset NAME):")
            for k, v in found.items():
                lines += textwrap.wrap(f"{k}: {v}", width, initial_indent="    ", subsequent_indent="      ")
        lines.append("")
    return "\n".join(lines).rstrip() + "\n"


__all__ = ["ConfigClass", "ConfigField", "algorithm_modules", "config_classes", "help_text", "module_file",
           "presets", "read_config_class"]
