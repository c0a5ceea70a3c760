"""The exercises in the learner's path: each lesson an exercise follows ends with "Now try exercise N", the book
places each exercise right after its lesson, an exercise file holds only the functions the learner writes (the
experiment exists once, in offline_rl/course/exercise_runs/), and no exercise text states its recorded result."""

from __future__ import annotations

import ast
import importlib
import json

import numpy as np
import pytest

from offline_rl import course
from offline_rl.course.book import LessonPage, reading_order
from offline_rl.course.cartpole import mean_pm_std
from offline_rl.course.cells import read_cells

RECORDS = course.REPO_ROOT / "bench" / "results"


@pytest.mark.parametrize("ex", course.EXERCISES, ids=lambda e: f"exercise {e.number}")
def test_the_lesson_before_an_exercise_ends_with_now_try_it(ex):
    lesson = course.find_lesson(ex.after)
    assert lesson is not None, ex.after
    last = read_cells(course.lesson_path(lesson).read_text())[-1]
    assert last.kind == "markdown" and last.source.startswith("## Now try exercise"), last.source[:80]
    assert f"`offline-rl exercise {ex.number}`" in last.source and f"exercises/{ex.file}" in last.source


def test_the_book_places_each_exercise_right_after_its_lesson():
    pages = [LessonPage(x.number, x.title, x.file) for x in course.LESSONS]
    order = reading_order(pages)
    names = [f"lesson {x.number}" if isinstance(x, LessonPage) else f"exercise {x.number}" for x in order]
    for ex in course.EXERCISES:
        i = names.index(f"exercise {ex.number}")
        before = next(n for n in reversed(names[:i]) if n.startswith("lesson"))
        assert before == f"lesson {ex.after}", names
    assert len(order) == len(course.LESSONS) + len(course.EXERCISES)
    # a book of some lessons only: an exercise whose lesson is not in it comes at the end
    order = reading_order(pages[:1])
    assert isinstance(order[0], LessonPage) and [x.number for x in order[1:]] == [e.number for e in course.EXERCISES]


def _top_level(path) -> tuple[list[str], ast.If]:
    """The names of a file's functions, and its `if __name__ == "__main__":` block; fails on anything else."""
    tree = ast.parse(path.read_text())
    functions, main = [], None
    for i, node in enumerate(tree.body):
        if isinstance(node, ast.FunctionDef):
            functions.append(node.name)
        elif isinstance(node, ast.If) and "__main__" in ast.unparse(node.test):
            main = node
        else:
            assert isinstance(node, (ast.Import, ast.ImportFrom)) or (i == 0 and isinstance(node, ast.Expr)), (
                f"{path.name}: line {node.lineno} is neither an import, a function nor the main block")
    assert main is not None, path
    return functions, main


@pytest.mark.parametrize("ex", course.EXERCISES, ids=lambda e: f"exercise {e.number}")
def test_an_exercise_holds_only_the_functions_and_hands_them_to_the_experiment(ex):
    exercise, solution = course.exercise_path(ex), course.exercise_path(ex, "solutions")
    names, main = _top_level(exercise)
    solution_names, solution_main = _top_level(solution)
    assert names == solution_names and names  # the same functions, in the same order
    assert ast.dump(main) == ast.dump(solution_main)  # the same two lines hand them to the experiment
    experiment = importlib.import_module(f"offline_rl.course.exercise_runs.ex{ex.number}")
    call = main.body[-1].value
    # the learner's functions, by name (exercise 1 hands over q_loss, which calls the other two)
    assert ast.unparse(call.func) == "experiment.main" and call.keywords
    assert all(k.arg in names and ast.unparse(k.value) == k.arg for k in call.keywords)
    assert callable(experiment.main)
    text = exercise.read_text()
    for name in names:  # every function is the learner's to write
        segment = ast.get_source_segment(text, next(n for n in ast.parse(text).body
                                                    if isinstance(n, ast.FunctionDef) and n.name == name))
        assert "YOUR CODE HERE" in segment and "raise NotImplementedError" in segment, name


def _recorded_results(number: int) -> list[str]:
    """The full run's numbers as a report prints them, from the exercise's record in bench/results."""
    if number == 1:
        rec = json.loads((RECORDS / "ex1_full_summary.json").read_text())
        return [mean_pm_std(v) for v in rec["returns"].values()] + [f"{np.mean(v):.1f}"
                                                                    for v in rec["returns"].values()]
    if number == 2:
        rec = json.loads((RECORDS / "ex2_sweep.json").read_text())
        return [f"{m:.1f}" for m in np.asarray(rec["return"], float).mean(0)]
    return []


@pytest.mark.parametrize("ex", course.EXERCISES, ids=lambda e: f"exercise {e.number}")
def test_no_exercise_text_states_its_recorded_result_and_the_solution_does(ex):
    numbers = _recorded_results(ex.number)
    exercise, solution = course.exercise_path(ex).read_text(), course.exercise_path(ex, "solutions").read_text()
    leaked = [n for n in numbers if n in exercise]
    assert not leaked, leaked
    if numbers:
        assert "bench/results/" in solution and any(n in solution for n in numbers)
