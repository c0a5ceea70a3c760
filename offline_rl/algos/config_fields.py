"""The config fields of each algorithm, read from the source of its config dataclass (torch is not imported).

`offline-rl train ALGO --help` lists them and docs/config_and_metrics.md tabulates them. A field's comment is
the `# ...` after it (and the `#` lines just above it), as written in the algorithm's file, so the help says
what the code says:

    hidden: tuple[int, ...] = (128, 128)  # MLP widths of V, both Qs and the actor (ReLU)

Which dataclass an algorithm uses is read from its `make_agent`: the class it gives `make_config`, or, for
an algorithm that picks a module (IQL: discrete or continuous actions), the classes of the modules it imports
`make_agent` from. Parsing instead of importing keeps `--help` fast: the algorithm files import torch.
"""

from __future__ import annotations

import ast
import importlib.util
import io
import tokenize
from dataclasses import dataclass
from pathlib import Path

from offline_rl.algos import ALGOS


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
        spec = importlib.util.find_spec(module)
        if spec is None or spec.origin is None:
            raise ValueError(f"module {module} is not in this checkout")
        self.module, self.path = module, Path(spec.origin)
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


def config_classes(algo: str) -> list[ConfigClass]:
    """The config dataclass(es) of `offline-rl train ALGO`, found in its module's `make_agent`."""
    if algo not in ALGOS:
        raise ValueError(f"unknown algorithm '{algo}'; algorithms: {', '.join(ALGOS)}")
    return _classes_of(ALGOS[algo])


def _classes_of(module: str) -> list[ConfigClass]:
    make_agent = _source(module).top_level("make_agent")
    if not isinstance(make_agent, ast.FunctionDef):
        raise ValueError(f"{module} has no make_agent")
    found: list[ConfigClass] = []
    for node in ast.walk(make_agent):
        if (isinstance(node, ast.Call) and isinstance(node.func, ast.Name) and node.func.id == "make_config"
                and node.args and isinstance(node.args[0], ast.Name)):
            found.append(read_config_class(module, node.args[0].id))
    if not found:  # a dispatcher (IQL): the modules whose make_agent it calls
        for node in ast.walk(make_agent):
            if isinstance(node, ast.ImportFrom) and node.module and any(a.name == "make_agent" for a in node.names):
                found += _classes_of(node.module)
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
    import textwrap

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


def _cell(text: str) -> str:
    """Text for a markdown table cell: a `|` inside it would end the cell."""
    return text.replace("|", "\\|")


def markdown_tables() -> str:
    """docs/config_and_metrics.md's config part: one table per algorithm's config dataclass."""
    out = []
    for algo in ALGOS:
        for cls in config_classes(algo):
            rel = "/".join(cls.module.split(".")) + ".py"
            out += [f"### `{algo}`: `{cls.name}` ([{rel}](../{rel}))", "", cls.doc, "",
                    "| field | default | what it is |", "|---|---|---|"]
            for f in cls.fields:
                default = f"`{f.default}`" if f.default is not None else "from the data"
                out.append(f"| `{f.name}` | {default} | {_cell(f.comment)} |")
            found = presets(cls.module)
            if found:
                out += ["", "Presets (`--preset NAME`): " + "; ".join(f"`{k}`: `{v}`" for k, v in found.items())]
            out.append("")
    return "\n".join(out)


# ---------------------------------------------------------------------- metric names (these build agents: torch)
# What each metric that a train_step returns means; docs_page() says which one lacks a line here.
METRIC_MEANINGS: dict[str, str] = {
    "loss": "the loss minimized (CQL: `loss_td + cql_alpha * loss_cql`)",
    "loss_td": "TD loss: mean of (Q(s, a) - y)^2, y = r + gamma * (1 - terminal) * max_a' Q_target(s', a')",
    "loss_cql": "CQL penalty: mean of logsumexp_a Q(s, a) - Q(s, a_data)",
    "loss_v": "IQL's expectile loss of V(s) against Q_target(s, a) at the data's actions",
    "loss_q": "IQL's TD loss of Q(s, a) towards r + gamma * (1 - terminal) * V(s')",
    "loss_pi": "IQL's advantage-weighted policy loss: -mean of min(exp(beta * A), max_weight) * log pi(a | s)",
    "loss_bc": "behavioral cloning: cross-entropy (discrete), Gaussian negative log-likelihood or MSE (continuous)",
    "loss_action": "the Decision Transformer's action loss over the context (cross-entropy or MSE)",
    "q_mean": "mean of Q(s, a) at the data's actions",
    "q_data_max": "largest Q(s, a) at the data's actions in the batch (what `--max-abs-q` watches)",
    "q_max": "largest Q(s, a) over every action of the batch's states (discrete actions: DQN, CQL, discrete "
             "IQL); what `--max-abs-q` watches too",
    "q_min": "smallest Q(s, a) over every action of the batch's states (what `--max-abs-q` watches too)",
    "v_mean": "mean of V(s): max_a Q(s, a) in DQN and CQL, the learned expectile network in IQL",
    "adv_mean": "mean of the data's advantage A = Q(s, a_data) - V(s)",
    "weight_mean": "mean of IQL's advantage weights min(exp(beta * A), max_weight)",
    "action_mse": "BC (continuous): mean squared error of the policy's mean action against the data's",
    "action_accuracy": "BC and DT (discrete): how often the predicted (argmax) action is the data's action",
    "grad_norm": "DT: the global gradient norm before clipping at `grad_clip`",
}


def _tiny_datasets() -> dict:
    """A few CartPole episodes and a few made-up continuous ones (3-d states, 1-d actions in [-1, 1])."""
    import gymnasium as gym
    import numpy as np

    from offline_rl.collect import collect_dataset
    from offline_rl.data import OfflineDataset

    rng = np.random.default_rng(0)
    steps = 12
    episodes = [{"observations": rng.normal(size=(steps + 1, 3)).astype(np.float32),
                 "actions": rng.uniform(-1, 1, (steps, 1)).astype(np.float32),
                 "rewards": rng.normal(size=steps).astype(np.float32), "terminations": np.zeros(steps, bool),
                 "truncations": np.arange(steps) == steps - 1} for _ in range(3)]
    continuous = OfflineDataset.from_episodes(episodes, gym.spaces.Box(-np.inf, np.inf, (3,), np.float32),
                                              gym.spaces.Box(-1, 1, (1,), np.float32))
    return {"discrete": collect_dataset("CartPole-v1", episodes=3, seed=0), "continuous": continuous}


def metric_names() -> dict[str, dict[str, list[str]]]:
    """{algorithm: {action space: the metrics its train_step returns}}, from one step of each agent on tiny
    data (imports torch and builds the agents; the action spaces an algorithm refuses are left out)."""
    from offline_rl import algos
    from offline_rl.data import DatasetSpec
    from offline_rl.utils import seed_everything

    out: dict[str, dict[str, list[str]]] = {}
    for kind, ds in _tiny_datasets().items():
        spec = DatasetSpec.from_dataset(ds)
        for algo in ALGOS:
            module = algos.get_algo(algo)
            seed_everything(0)
            try:
                small = {"preset": "tiny"} if algo == "dt" else {}  # the names, not the model, matter here
                agent = module.make_agent(spec, dataset=ds, batch_size=8, **small)
            except ValueError:  # e.g. DQN and CQL on continuous actions
                continue
            sampler = algos.sampler_for(module, ds, agent, 0)
            out.setdefault(algo, {})[kind] = list(agent.train_step(sampler.sample()))
    return out


DOCS_PAGE = Path(__file__).resolve().parents[2] / "docs" / "config_and_metrics.md"


def docs_page() -> str:
    """docs/config_and_metrics.md: the metric names (a table of which algorithm logs which) and every config
    field. Regenerate it with `python -m offline_rl.algos.config_fields`; tests/test_config_fields.py checks
    that it is current."""
    names = metric_names()
    columns = [(algo, kind) for algo in names for kind in names[algo]]
    metrics = list(dict.fromkeys(m for algo in names.values() for ms in algo.values() for m in ms))
    missing = [m for m in metrics if m not in METRIC_MEANINGS]
    if missing:
        raise ValueError(f"metric(s) {', '.join(missing)} have no line in METRIC_MEANINGS "
                         f"({Path(__file__).name}): say what they mean there")
    short = {"discrete": "disc.", "continuous": "cont."}
    lines = ["# Config fields and metric names", "",
             "Generated by `python -m offline_rl.algos.config_fields` from the algorithms' source (the defaults and "
             "comments as written in their config dataclasses); `offline-rl train ALGO --help` shows the same "
             "fields. Change a field with `--set FIELD=VALUE`; a preset with `--preset NAME`.", "",
             "## Metrics", "",
             "What each `train_step` returns: the loop logs the mean of each over a log window, in `RUN/metrics.csv` "
             "(with `step` and the evaluation columns `eval_episodes`, `eval_return_mean`, `eval_return_std`, "
             "`eval_normalized_mean` where the data has reference scores), in `summary.json`'s `curves`, and with "
             "`--tensorboard` in `RUN/tb/` (`train/NAME`, `eval/...`, `final/...`).", "",
             "| metric | " + " | ".join(f"`{a}` {short[k]}" for a, k in columns) + " | meaning |",
             "|---|" + "---|" * len(columns) + "---|"]
    for m in metrics:
        marks = " | ".join("x" if m in names[a][k] else "" for a, k in columns)
        lines.append(f"| `{m}` | {marks} | {_cell(METRIC_MEANINGS[m])} |")
    lines += ["", "## Config fields", "", markdown_tables()]
    return "\n".join(lines).rstrip() + "\n"


__all__ = ["ConfigClass", "ConfigField", "METRIC_MEANINGS", "config_classes", "docs_page", "help_text",
           "markdown_tables", "metric_names", "presets", "read_config_class"]


if __name__ == "__main__":  # python -m offline_rl.algos.config_fields: rewrite docs/config_and_metrics.md
    DOCS_PAGE.write_text(docs_page())
    print(f"wrote {DOCS_PAGE}")
