import importlib.util
import os

os.environ.setdefault("OFFLINE_RL_THREADS", "1")
os.environ.setdefault("MPLBACKEND", "Agg")
# Every figure saved while the tests run (lessons run as scripts or notebooks inherit this) is checked by
# offline_rl.plotting.save with tests/figure_lint.py: a title, labelled axes, a legend off the data, readable ticks.
os.environ.setdefault("OFFLINE_RL_CHECK_FIGURES", os.path.join(os.path.dirname(os.path.abspath(__file__)),
                                                               "figure_lint.py"))

import pytest  # noqa: E402
import torch  # noqa: E402

torch.set_num_threads(1)

SHARED = os.path.join(os.path.dirname(__file__), "..", "..", "shared", "data")

# The lessons the notebook and book tests run as notebooks (all of them), once per session (--quick, two side by side).
NOTEBOOK_LESSONS = [0, "0b", 1, 2, 3, "3b", 4, 5, 6, 7]
BOOK_MODULES = ("jupytext", "nbclient", "nbformat", "ipykernel", "markdown_it")


@pytest.fixture
def minari_tmp(tmp_path, monkeypatch):
    """An empty, private Minari datasets folder."""
    path = tmp_path / "minari"
    path.mkdir()
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(path))
    return path


def notebook_tools_missing() -> list[str]:
    return [m for m in BOOK_MODULES if importlib.util.find_spec(m) is None]


@pytest.fixture(scope="session")
def quick_book(tmp_path_factory):
    """`offline-rl book --quick` of every lesson (NOTEBOOK_LESSONS): each lesson run once as a notebook
    (nbclient, a fresh kernel each, two at a time), the executed notebooks in book/runs/lesson_NN/lesson.ipynb,
    and the HTML pages.
    Shared by tests/test_notebooks.py and tests/test_book.py so the lessons run once."""
    missing = notebook_tools_missing()
    if missing:
        pytest.skip(f"the notebook extra is not installed ({', '.join(missing)}): pip install -e '.[book]'")
    from offline_rl.course.book import build_book

    out = tmp_path_factory.mktemp("book") / "book"
    lines = []
    result = build_book(out, quick=True, lessons=NOTEBOOK_LESSONS, workers=2, timeout=600, log=lines.append)
    result.log = lines
    return result
