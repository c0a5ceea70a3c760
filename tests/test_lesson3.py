"""Lesson 3 shows the code it runs and says where the episode's IQL sketch was wrong (read from the lesson file,
without running it: tests/test_lessons_1_3.py runs it, and checks its claims and figures)."""

from __future__ import annotations

import ast
from pathlib import Path

from offline_rl.algos.iql_discrete import IQLAgent
from offline_rl.algos.iql_losses import advantage_weights, expectile_loss
from offline_rl.course import show_source

LESSON = Path(__file__).resolve().parent.parent / "lessons" / "03_iql.py"


def _calls(tree: ast.AST, name: str) -> list[ast.Call]:
    return [n for n in ast.walk(tree) if isinstance(n, ast.Call) and getattr(n.func, "id", None) == name]


def test_lesson3_shows_the_losses_and_the_policy_extraction_it_runs():
    tree = ast.parse(LESSON.read_text())
    shown = {ast.unparse(a) for call in _calls(tree, "show_source") for a in call.args}
    assert {"expectile_loss", "advantage_weights", "IQLAgent.losses", "IQLAgent.act"} <= shown
    # ... and those are the functions the lesson's IQL runs (iql_discrete imports the shared losses).
    import offline_rl.algos.iql_discrete as iql_discrete

    assert iql_discrete.expectile_loss is expectile_loss and iql_discrete.advantage_weights is advantage_weights
    text = show_source(expectile_loss, advantage_weights, IQLAgent.losses)
    assert "# expectile_loss: offline_rl/algos/iql_losses.py, lines" in text and "def losses(self" in text


def test_lesson3_says_the_sketch_had_no_policy_extraction_and_measures_the_greedy_policy():
    src = LESSON.read_text()
    assert "no policy\n# extraction at all" in src or "no policy extraction at all" in src
    tree = ast.parse(src)
    added = {call.args[0].value for call in ast.walk(tree) if isinstance(call, ast.Call)
             and isinstance(call.func, ast.Attribute) and call.func.attr == "add" and call.args
             and isinstance(call.args[0], ast.Constant)}
    assert {"awr_minus_greedy_per_seed", "awr_ahead_of_greedy_in_seeds"} <= added
    assert '"extra_policies": ("greedy",)' in src  # the greedy argmax Q of the same trained networks
