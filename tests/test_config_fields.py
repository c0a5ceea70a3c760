"""`offline-rl train ALGO --help` lists the config fields, read from the source; the docs page of them is current."""

import ast
import dataclasses
import importlib
import subprocess
import sys

import pytest

from offline_rl.algos import ALGOS
from offline_rl.algos.config_fields import DOCS_PAGE, docs_page
from offline_rl.cli import main
from offline_rl.config_source import algorithm_modules, config_classes, help_text


@pytest.mark.parametrize("algo", list(ALGOS))
def test_the_fields_read_from_the_source_are_the_dataclass_s_own(algo):
    """Names in dataclass order, and every literal default equal to the imported dataclass's default."""
    classes = config_classes(algo)
    assert classes, f"no config dataclass found for {algo}"
    for cls in classes:
        real = getattr(importlib.import_module(cls.module), cls.name)
        real_fields = dataclasses.fields(real)
        assert [f.name for f in cls.fields] == [f.name for f in real_fields]
        for parsed, field in zip(cls.fields, real_fields):
            if field.default is dataclasses.MISSING:
                assert parsed.default is None
                continue
            written = parsed.default.split(" (")[0]  # "100.0 (EXP_ADV_MAX)": the value of a named constant
            assert ast.literal_eval(written) == field.default, (cls.name, parsed.name)


def test_the_agent_s_config_is_the_class_found():
    """The class read from make_agent is the one the agent is built with (discrete CartPole data)."""
    from offline_rl.collect import collect_dataset
    from offline_rl.data import DatasetSpec

    ds = collect_dataset("CartPole-v1", episodes=2, seed=0)
    spec = DatasetSpec.from_dataset(ds)
    for algo in ("naive-dqn", "cql", "iql", "bc"):
        agent = ALGOS[algo].make_agent(spec, dataset=ds)
        assert type(agent.config).__name__ in [c.name for c in config_classes(algo)]


def test_train_algo_help_lists_fields_defaults_and_comments(capsys):
    with pytest.raises(SystemExit) as e:
        main(["train", "cql", "--help"])
    out = capsys.readouterr().out
    assert e.value.code == 0
    assert "--dataset" in out  # the ordinary help first
    assert "cql config fields (CQLConfig" in out
    line = next(ln for ln in out.splitlines() if ln.strip().startswith("cql_alpha = 1.0"))
    assert "weight of the conservative penalty" in line  # the comment written after the field in cql.py
    assert "target_tau = 0.005" in out  # inherited from NaiveDQNConfig, with its comment
    assert "strong:" in out  # the presets
    with pytest.raises(SystemExit):
        main(["train", "iql", "--help"])
    out = capsys.readouterr().out
    assert "IQLDiscreteConfig" in out and "IQLContinuousConfig" in out  # IQL picks one by the action space
    with pytest.raises(SystemExit):
        main(["train", "--help"])
    assert "config fields (" not in capsys.readouterr().out


def test_listing_the_fields_imports_no_torch():
    code = ("import sys; from offline_rl.config_source import help_text; "
            "[help_text(a) for a in ('naive-dqn', 'cql', 'iql', 'bc', 'dt')]; "
            "assert 'torch' not in sys.modules, 'torch imported'")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr


def test_the_registry_read_as_text_is_the_imported_one():
    """config_source parses offline_rl/algos/__init__.py's ALGOS: the same names, each the imported module's."""
    assert {name: module.__name__ for name, module in ALGOS.items()} == algorithm_modules()


def test_help_text_names_every_field_once():
    for algo in ALGOS:
        text = help_text(algo)
        for cls in config_classes(algo):
            for f in cls.fields:
                assert f"  {f.name} " in text


def test_docs_page_is_current():
    assert DOCS_PAGE.read_text() == docs_page(), (
        "docs/config_and_metrics.md is out of date: run `python -m offline_rl.algos.config_fields`")
