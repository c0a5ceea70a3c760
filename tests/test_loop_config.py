"""LoopConfig (offline_rl.loop_config): the loop's options declared once, each number checked with one clear
message, in code (LoopConfig, RunConfig, training.train) and on the command line (train and sweep, generated from
its fields: one line, exit status 2)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from offline_rl.arguments import LOOP_OPTIONS
from offline_rl.cli import build_parser, main
from offline_rl.loop_config import LoopConfig, loop_fields, option_kind
from offline_rl.runs import RunConfig


def bad_values(f: dataclasses.Field) -> list:
    """Values the field's declaration refuses: below its bound, not a number, not finite, of the wrong kind."""
    kind = option_kind(f)
    if kind == "bool":
        return [1, "yes"]
    if kind == "int":
        return [f.metadata["at_least"] - 1, 2.5, True, "3"]
    return [f.metadata["above"], f.metadata["above"] - 1.0, math.nan, math.inf, "1e4"]


BAD = [(f.name, v) for f in loop_fields() for v in bad_values(f)]


@pytest.mark.parametrize("name,value", BAD, ids=[f"{n}={v!r}" for n, v in BAD])
def test_each_bad_number_is_one_clear_message(name, value):
    for make in (lambda **kw: LoopConfig(**kw), lambda **kw: RunConfig("bc", "x/y-v0", **kw)):
        with pytest.raises(ValueError) as e:
            make(**{name: value})
        message = str(e.value)
        assert len(message.splitlines()) == 1 and message.startswith(f"{name} must be "), message


def test_the_bounds_themselves_are_accepted():
    at_bounds = {f.name: f.metadata["at_least"] for f in loop_fields() if option_kind(f) == "int"}
    config = LoopConfig(**at_bounds, max_abs_q=1e-9, tensorboard=True)
    assert config.steps == 1 and config.eval_every == 0 and config.max_abs_q == 1e-9
    assert LoopConfig().max_abs_q is None  # "never"


def test_run_config_is_a_loop_config_with_the_rest_of_a_run():
    config = RunConfig("cql", "x/y-v0", steps=30, log_every=10, seed=3)
    assert config.loop == LoopConfig(steps=30, log_every=10)
    assert config.steps == 30 and RunConfig.steps == LoopConfig.steps  # attribute access as before
    assert dataclasses.replace(config, seed=4).loop == config.loop


def test_train_from_code_checks_its_numbers_and_names_an_unknown_option():
    from offline_rl.training import train

    with pytest.raises(ValueError, match="^log_every must be >= 1, got 0$"):
        train(object(), object(), 10, log_every=0)
    with pytest.raises(ValueError, match="^steps must be >= 1, got 0$"):
        train(object(), object(), 0)
    with pytest.raises(TypeError, match="eval_evry"):
        train(object(), object(), 10, eval_evry=5)


def test_every_loop_option_on_the_command_line_comes_from_a_field():
    commands = {"train": ["train", "bc", "--dataset", "x/y-v0"], "sweep": ["sweep", "bc", "--dataset", "x/y-v0"]}
    parser = build_parser()
    for argv in commands.values():
        parsed = vars(parser.parse_args(argv))
        assert set(LOOP_OPTIONS) <= set(parsed)
    assert "eval_num_envs" not in LOOP_OPTIONS  # declared off the command line (command_line=False)


CLI_BAD = [(command, f.name, v) for command in ("train", "sweep") for f in loop_fields(command_line=True)
           if option_kind(f) != "bool" for v in bad_values(f)[:1]]


@pytest.mark.parametrize("command,name,value", CLI_BAD, ids=[f"{c} --{n}={v}" for c, n, v in CLI_BAD])
def test_train_and_sweep_refuse_each_bad_number_in_one_line(command, name, value, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    flag = f"--{name.replace('_', '-')}"
    with pytest.raises(SystemExit) as e:
        main([command, "bc", "--dataset", "x/y-v0", flag, str(value)])
    err = capsys.readouterr().err.strip()
    assert e.value.code == 2 and len(err.splitlines()) == 1 and f"{flag}: " in err, err
    assert list(tmp_path.iterdir()) == []  # nothing written
