"""The figure check the test suite runs on every figure `offline_rl.plotting.save` writes: what a reader needs.

Every panel that shows data has a title (or the figure one, for a single panel) and labelled axes (names under
bars label themselves); a legend covers no plotted data; tick labels and text labels do not overlap; tick labels
have at most 4 significant digits. `check_figure(fig)` returns the problems, each naming its panel.

tests/conftest.py sets OFFLINE_RL_CHECK_FIGURES to this file, so `plotting.save` runs `check_figure` on each
figure it writes (in the test process and in the lessons it runs as scripts or notebooks, which inherit the
variable) and raises `plotting.FigureCheckError` on a problem. It is loaded by path (runpy), not as a package
module: it imports only offline_rl and matplotlib.
"""

from __future__ import annotations

import re

from matplotlib.transforms import Bbox

from offline_rl import plotting


def _data_axes(fig) -> list:
    """The panels that show data: visible, not colorbars, with at least one plotted artist."""
    out = []
    for ax in fig.axes:
        if not ax.get_visible() or not ax.axison or ax.get_label() == "<colorbar>":
            continue
        if ax.lines or ax.collections or ax.patches or ax.images:
            out.append(ax)
    return out


def _panel_name(ax, i: int) -> str:
    title = next((ax.get_title(loc) for loc in ("center", "left", "right") if ax.get_title(loc)), "")
    return f"panel {i + 1}" + (f" '{title}'" if title else "")


def _has_label(ax, which: str) -> bool:
    """An axis label on this panel, or on a panel sharing the axis (sharex/sharey label one of them)."""
    shared = ax.get_shared_x_axes() if which == "x" else ax.get_shared_y_axes()
    for other in shared.get_siblings(ax):
        label = other.get_xlabel() if which == "x" else other.get_ylabel()
        if label.strip():
            return True
    return False


def _shows_ticks(axis) -> bool:
    return any(t.get_visible() and t.get_text().strip() for t in axis.get_ticklabels())


_MAX_TICK_DIGITS = 4


def significant_digits(label: str) -> int:
    """Significant digits of a tick label's number ("1.10254x10^0" -> 6, "500" -> 1, "0.025" -> 2)."""
    text = plotting.plain_text(label)
    m = re.match(r"\s*[-+]?([0-9]*\.?[0-9]+)", text)
    if not m:
        return 0
    digits = m.group(1).replace(".", "").lstrip("0").rstrip("0")
    return len(digits)


def _overlapping(boxes: list[tuple[str, Bbox]], tol: float = 1.0) -> list[tuple[str, str]]:
    """Pairs of named boxes that overlap by more than `tol` pixels in both directions."""
    pairs = []
    for i in range(len(boxes)):
        for j in range(i + 1, len(boxes)):
            (na, a), (nb, b) = boxes[i], boxes[j]
            w = min(a.x1, b.x1) - max(a.x0, b.x0)
            h = min(a.y1, b.y1) - max(a.y0, b.y0)
            if w > tol and h > tol:
                pairs.append((na, nb))
    return pairs


def check_figure(fig) -> list[str]:
    """What a reader could not trust or read in `fig` (empty when it is fine); see the module docstring."""
    renderer = plotting.draw_renderer(fig)
    problems = []
    panels = _data_axes(fig)
    suptitle = fig._suptitle.get_text().strip() if getattr(fig, "_suptitle", None) is not None else ""
    if not panels:
        return ["no panel shows any data"]
    for i, ax in enumerate(panels):
        name = _panel_name(ax, i)
        titled = any(ax.get_title(loc).strip() for loc in ("center", "left", "right"))
        if not titled and not (suptitle and len(panels) == 1):
            problems.append(f"{name} has no title")
        for which, axis in (("x", ax.xaxis), ("y", ax.yaxis)):
            if _shows_ticks(axis) and not _has_label(ax, which) and not plotting.categorical_axis(axis):
                problems.append(f"{name} has no {which} axis label")
            labels = plotting.visible_tick_labels(axis)
            long = [plotting.plain_text(t.get_text()) for t in labels
                    if significant_digits(t.get_text()) > _MAX_TICK_DIGITS]
            if long:
                problems.append(f"{name}: {which} tick label(s) {', '.join(repr(t) for t in long[:3])} have more "
                                f"than {_MAX_TICK_DIGITS} significant digits (a symlog axis over a narrow range?)")
            for a, b in plotting.tick_label_overlaps(labels, renderer):
                problems.append(f"{name}: {which} tick labels '{a}' and '{b}' overlap")
        texts = [(t.get_text(), t.get_window_extent(renderer)) for t in ax.texts
                 if t.get_visible() and t.get_text().strip()]
        for a, b in _overlapping(texts):
            problems.append(f"{name}: text labels '{a}' and '{b}' overlap")
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            covered = plotting.legend_covers(ax, legend, renderer)
            if covered:
                problems.append(f"{name}: the legend covers {', '.join(sorted(set(covered)))}")
    for legend in fig.legends:
        for i, ax in enumerate(panels):
            covered = plotting.legend_covers(ax, legend, renderer)
            if covered:
                problems.append(f"the figure legend covers {', '.join(sorted(set(covered)))} in "
                                f"{_panel_name(ax, i)}")
    return problems
