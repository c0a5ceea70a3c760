"""What a learner needs of a figure, checked by tests/figure_lint.py (which `offline_rl.plotting.save` runs on
every figure: tests/conftest.py sets OFFLINE_RL_CHECK_FIGURES to it, so every figure a lesson saves while the
tests run is checked too), and the training-curves figure of `offline-rl train`."""

import os
import sys

import matplotlib.pyplot as plt
import numpy as np
import pytest
from figure_lint import check_figure

from offline_rl import plotting
from offline_rl.plotting import FigureCheckError


def _good(ax, n=100):
    x = np.arange(n)
    ax.plot(x, np.sqrt(x), label="sqrt")
    ax.set_title("a title")
    ax.set_xlabel("step")
    ax.set_ylabel("value")


def test_a_complete_figure_passes():
    fig, ax = plotting.new_figure()
    _good(ax)
    ax.legend(loc="lower right")
    assert check_figure(fig) == []


@pytest.mark.parametrize("remove,expect", [
    ("title", "has no title"),
    ("xlabel", "has no x axis label"),
    ("ylabel", "has no y axis label"),
])
def test_missing_title_or_axis_label_is_named(remove, expect):
    fig, ax = plotting.new_figure()
    _good(ax)
    getattr(ax, f"set_{remove}")("")
    problems = check_figure(fig)
    assert len(problems) == 1 and expect in problems[0] and "panel 1" in problems[0], problems


def test_every_panel_needs_a_title_unless_a_single_panel_has_a_suptitle():
    fig, ax = plotting.new_figure()
    _good(ax)
    ax.set_title("")
    fig.suptitle("the figure's title")
    assert check_figure(fig) == []
    fig, axes = plotting.new_figure(ncols=2)
    _good(axes[0])
    _good(axes[1])
    axes[1].set_title("")
    fig.suptitle("the figure's title")
    assert any("panel 2 has no title" in p for p in check_figure(fig))


def test_a_legend_placed_over_data_is_caught():
    fig, ax = plotting.new_figure()
    _good(ax)
    x = np.arange(100)
    for k in range(4):
        ax.plot(x, np.full(100, 2.0 + 2 * k), label=f"level {k}")  # lines across the middle of the panel
    ax.legend(loc="center")
    problems = check_figure(fig)
    assert any("the legend covers" in p and "'level" in p for p in problems), problems


def test_a_legend_over_a_shaded_band_is_caught():
    fig, ax = plotting.new_figure()
    x = np.arange(50)
    ax.fill_between(x, 0, 10, alpha=0.2, label="band")
    ax.plot(x, np.full(50, 12.0), label="line")
    ax.set_ylim(0, 13)
    ax.set(title="t", xlabel="x", ylabel="y")
    ax.legend(loc="center")
    assert any("the legend covers" in p for p in check_figure(fig))


def test_a_legend_outside_the_panel_covers_nothing():
    fig, ax = plotting.new_figure()
    _good(ax)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0))
    assert check_figure(fig) == []


def test_save_moves_a_best_legend_off_the_data(tmp_path):
    """matplotlib's loc="best" ignores the inside of bands; save() moves such a legend to a free place."""
    fig, ax = plotting.new_figure()
    x = np.arange(100)
    rng = np.random.default_rng(0)
    for k in range(3):  # bands and lines over the whole panel: no corner is free
        m = 100 + 150 * k + 20 * np.sin(x / 7 + k)
        ax.plot(x, m, label=f"run {k}")
        ax.fill_between(x, m - 60, m + 60, alpha=0.2)
    ax.scatter(rng.uniform(0, 99, 300), rng.uniform(40, 460, 300), s=4, color="k")
    ax.set(title="t", xlabel="x", ylabel="y")
    ax.legend()  # loc="best"
    plotting.save(fig, tmp_path / "f.png", check=check_figure)  # raises if the legend still covered data
    assert (tmp_path / "f.png").stat().st_size > 5000


def test_overlapping_and_unreadable_tick_labels_are_caught():
    """The training_curves.png of issue 12: a symlog axis over a narrow range labelled 1.04883x10^0."""
    fig, ax = plotting.new_figure()
    x = np.arange(100)
    ax.plot(x, 1.0488 + 1e-4 * np.sin(x))
    ax.plot(x, np.full(100, -0.024))
    ax.set_yscale("symlog")
    ax.set(title="t", xlabel="x", ylabel="loss")
    problems = check_figure(fig)
    assert any("significant digits" in p for p in problems), problems

    fig, ax = plotting.new_figure(width=2.0)
    ax.plot(np.arange(10) * 1e6, np.arange(10))
    ax.set_xticks(np.arange(10) * 1e6, [f"tick number {k}" for k in range(10)])
    ax.set(title="t", xlabel="x", ylabel="y")
    assert any("tick labels" in p and "overlap" in p for p in check_figure(fig))


def test_save_turns_bar_names_that_run_into_each_other(tmp_path):
    fig, ax = plotting.new_figure(width=3.0)
    plotting.bars(ax, {f"a long method name {k}": [k, k + 1] for k in range(5)}, ylabel="return", title="t")
    assert any("overlap" in p for p in check_figure(fig))
    plotting.save(fig, tmp_path / "bars.png", check=check_figure)  # raises if they still overlapped
    assert ax.get_xticklabels()[0].get_rotation() == 30


def test_overlapping_text_labels_are_caught():
    """Two reference-line labels written at the same place (the MC-return line beside the 100 line)."""
    fig, ax = plotting.new_figure()
    _good(ax)
    ax.annotate("1/(1-gamma) = 100", (0, 10.0))
    ax.annotate("data's best Monte-Carlo return", (0, 9.9))
    assert any("text labels" in p for p in check_figure(fig))


def test_bar_names_label_their_axis_and_colorbars_are_not_panels():
    fig, axes = plotting.new_figure(ncols=2)
    plotting.bars(axes[0], {"behaviour": [50, 55, 60], "CQL": [300, 480, 500]}, ylabel="episode return",
                  title="returns", limits=(0, 500))
    plotting.heatmap(axes[1], np.arange(25.0).reshape(5, 5), title="a grid")
    assert check_figure(fig) == []


def test_a_method_keeps_its_colour_in_every_panel():
    """Lesson 2 once drew CQL alpha=1 green in two panels and alpha=0 green in the third (the bar panel had a
    behaviour bar first, so the colour cycle moved). With one `colors` map, a method's Q lines and its bars share
    a colour whatever else a panel holds; a label left out of the map is an error, not a silent cycle colour."""
    from matplotlib.colors import to_rgba

    from offline_rl.course.cartpole import CartPoleRun, plot_q_curves

    def run(seed: int) -> CartPoleRun:
        return CartPoleRun("cql", seed, [0, 10], {"q_max": [1.0, 5.0 + seed]}, 100.0, [100.0], None, {})

    runs = {"CQL alpha=0": [run(0), run(1)], "CQL alpha=1": [run(0), run(1)]}
    colors = {"behaviour": "gray", "CQL alpha=0": "C4", "CQL alpha=1": "C2"}  # C4: no default cycle colour
    fig, ax = plotting.new_figure(ncols=2)
    plot_q_curves(ax[0], runs, "q_max", title="Q", colors=colors)
    plotting.bars(ax[1], {"behaviour": [50.0, 60.0], **{k: [300.0, 400.0] for k in runs}}, ylabel="return",
                  title="returns", colors=colors)
    line_color = {ln.get_label().split(" (")[0]: to_rgba(ln.get_color()) for ln in ax[0].get_lines()
                  if not ln.get_label().startswith("_")}
    bar_color = {t.get_text(): to_rgba(b.get_facecolor()[:3]) for t, b in zip(ax[1].get_xticklabels(), ax[1].patches)}
    for name in runs:
        assert line_color[name] == bar_color[name] == to_rgba(colors[name]), name
    assert bar_color["behaviour"] == to_rgba("gray")
    with pytest.raises(ValueError, match="no colour for"):
        plotting.bars(ax[1], {"IQL": [1.0]}, colors=colors)
    plt.close(fig)


def test_bars_stay_within_what_is_possible():
    fig, ax = plotting.new_figure()
    plotting.bars(ax, {"a": [10, 490, 500]}, ylabel="return", title="t", limits=(0, 500))
    (caps_lo, caps_hi), = [c.get_segments()[0][:, 1] for c in ax.collections if hasattr(c, "get_segments")]
    assert caps_lo >= 0 and caps_hi <= 500


def test_the_suite_checks_every_saved_figure(tmp_path):
    """conftest.py turns the check on, so a lesson whose figure fails makes its test fail; the file is
    still written, and the error names the problem."""
    assert os.path.samefile(os.environ[plotting.CHECK_ENV], os.path.join(os.path.dirname(__file__), "figure_lint.py"))
    fig, ax = plotting.new_figure()
    ax.plot([0, 1], [0, 1])
    with pytest.raises(FigureCheckError, match="has no title"):
        plotting.save(fig, tmp_path / "bad.png")
    assert (tmp_path / "bad.png").exists()


def test_figures_are_not_pyplots_and_show_inline_in_a_notebook(tmp_path, monkeypatch):
    pytest.importorskip("IPython")
    shown = []
    monkeypatch.setattr(plotting, "in_notebook", lambda: True)
    import IPython.display

    monkeypatch.setattr(IPython.display, "display", lambda obj: shown.append(obj))
    before = plt.get_fignums()
    fig, ax = plotting.new_figure()
    _good(ax)
    assert plt.get_fignums() == before  # not shown half-drawn at the end of a cell, nothing accumulates
    path = plotting.save(fig, tmp_path / "inline.png")
    assert len(shown) == 1 and shown[0].data == path.read_bytes()  # the very file, shown once


def test_training_curves_are_readable_and_clip_the_band(tmp_path):
    """`train`'s figure: a panel per loss on a readable scale, the return band within [0, 500] on CartPole."""
    from offline_rl.runs import plot_run

    steps = list(range(100, 2100, 100))
    log = {"steps": steps,
           "metrics": {"loss_q": list(1.04883 + 1e-5 * np.sin(steps)), "loss_v": list(np.full(20, -0.0240498)),
                       "q_max": list(np.linspace(1, 50, 20))},
           "eval_steps": steps[4::5], "eval_return_mean": [420.0, 470.0, 480.0, 495.0],
           "eval_return_std": [150.0, 90.0, 60.0, 20.0], "eval_return_std_": None}
    path = plot_run(tmp_path, log, "cql", possible=(0.0, 500.0), final_returns=[500.0] * 9 + [310.0],
                     final_step=2000)
    assert path.name == "training_curves.png" and path.stat().st_size > 10_000  # the check in save() passed


def test_training_curves_of_a_run_without_evaluation(tmp_path):
    from offline_rl.runs import plot_run

    log = {"steps": [10, 20, 30], "metrics": {"loss_ce": [0.7, 0.5, 0.4]}, "eval_steps": [],
           "eval_return_mean": [], "eval_return_std": []}
    assert plot_run(tmp_path, log, "bc").exists()


def test_plotting_stays_headless_in_a_script():
    assert "ipykernel" not in sys.modules
    assert plt.get_backend().lower() == "agg"
