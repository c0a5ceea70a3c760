"""Plot helpers every lesson uses; saved as PNG, and shown inline when run in a notebook.

`save()` is where every figure of the course goes through:
- it writes the PNG (creating the folder), and in a Jupyter/VS Code/Colab kernel also displays that very
  PNG inline (a script stays headless: the Agg backend);
- a legend left at matplotlib's default `loc="best"` that still covers plotted data is moved to a free
  corner of its panel, or outside it on the right when no corner is free (matplotlib's "best" only
  minimizes overlap, and ignores the inside of shaded bands); names under bars that run into each
  other are turned 30 degrees;
- with the environment variable OFFLINE_RL_CHECK_FIGURES set to a Python file that defines
  `check_figure(fig) -> list[str]` (the test suite sets it to tests/figure_lint.py, which checks what a reader
  needs: titles, labelled axes, legends off the data, readable tick labels), a figure with problems raises
  `FigureCheckError` after it was written, naming the panel and the problem.
"""

from __future__ import annotations

import os
import re
import runpy
import warnings
from functools import cache
from pathlib import Path
from typing import Callable, Mapping, Sequence

import matplotlib

from offline_rl.utils import in_notebook

if not in_notebook():  # a kernel keeps its inline backend; scripts and tests are headless
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
from matplotlib.backends.backend_agg import FigureCanvasAgg  # noqa: E402
from matplotlib.collections import Collection, PathCollection, PolyCollection  # noqa: E402
from matplotlib.figure import Figure  # noqa: E402
from matplotlib.image import AxesImage  # noqa: E402
from matplotlib.lines import Line2D  # noqa: E402
from matplotlib.patches import Patch, Rectangle  # noqa: E402
from matplotlib.text import Text  # noqa: E402
from matplotlib.transforms import Bbox  # noqa: E402

CHECK_ENV = "OFFLINE_RL_CHECK_FIGURES"  # a .py file with check_figure(fig) -> problems; save() raises on any
_BEST = 0  # matplotlib's legend code for loc="best"
_CORNERS = ["upper right", "upper left", "lower left", "lower right", "upper center", "lower center",
            "center left", "center right"]


class FigureCheckError(ValueError):
    """The figure check (OFFLINE_RL_CHECK_FIGURES) found problems in a saved figure."""


def new_figure(ncols: int = 1, nrows: int = 1, width: float = 5.0, height: float = 3.6):
    """A figure with ncols x nrows panels: (fig, ax) for one panel, (fig, array of axes) for several.

    The figure is not pyplot's: a notebook shows it once, finished, where `save()` writes it (not also
    half-drawn at the end of the cell that created it), and nothing accumulates in pyplot's figure list.
    """
    fig = Figure(figsize=(width * ncols, height * nrows))
    FigureCanvasAgg(fig)
    axes = fig.subplots(nrows, ncols, squeeze=False)
    return fig, axes.ravel() if axes.size > 1 else axes[0, 0]


def save(fig, path: str | Path, check: Callable[[Figure], list[str]] | None = None) -> Path:
    """Lay out, fix "best" legends that cover data, save as PNG, show inline in a notebook, close.

    `check(fig)` (default: the `check_figure` of the file OFFLINE_RL_CHECK_FIGURES names; none when it is
    unset) lists the figure's problems; a figure with any raises FigureCheckError after it was saved.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    _tight_layout(fig)
    _untangle_tick_labels(fig)
    if any(ax.get_legend() is not None for ax in fig.axes):
        _free_best_legends(fig)
    fig.savefig(path, dpi=110)
    check = check or figure_check_from_env()
    problems = check(fig) if check is not None else []
    if in_notebook():
        from IPython.display import Image, display

        display(Image(filename=str(path)))  # the very file that was written
    plt.close(fig)
    if problems:
        raise FigureCheckError(f"figure {path}: " + "; ".join(problems))
    return path


def figure_check_from_env() -> Callable[[Figure], list[str]] | None:
    """The `check_figure` of the file OFFLINE_RL_CHECK_FIGURES names (None when it is unset)."""
    path = os.environ.get(CHECK_ENV, "").strip()
    return _check_in_file(path) if path else None


@cache
def _check_in_file(path: str) -> Callable[[Figure], list[str]]:
    """`check_figure` of the Python file at `path`, run once per process (runpy: the file is no package module)."""
    if not Path(path).is_file():
        raise FigureCheckError(f"{CHECK_ENV}={path}: no such file; set it to a Python file that defines "
                               "check_figure(fig) (tests/figure_lint.py), or unset it")
    check = runpy.run_path(path).get("check_figure")
    if not callable(check):
        raise FigureCheckError(f"{CHECK_ENV}={path}: the file defines no check_figure(fig)")
    return check


def _tight_layout(fig) -> None:
    with warnings.catch_warnings():  # "not compatible with tight_layout" for colorbars: the layout is still fine
        warnings.simplefilter("ignore", UserWarning)
        fig.tight_layout()


# ---------------------------------------------------------------------- labels and legends a reader can read
def categorical_axis(axis) -> bool:
    """Tick labels that are names (a bar per method), not numbers: they label the axis themselves."""
    texts = [plain_text(t.get_text()) for t in axis.get_ticklabels() if t.get_visible() and t.get_text().strip()]
    return bool(texts) and not any(re.match(r"\s*[-+]?[0-9.]", t) for t in texts)


def visible_tick_labels(axis) -> list[Text]:
    lo, hi = sorted(axis.get_view_interval())
    span = max(hi - lo, 1e-300)
    out = []
    for minor in (False, True):
        locs = axis.get_minorticklocs() if minor else axis.get_majorticklocs()
        labels = axis.get_ticklabels(minor=minor)
        for loc, label in zip(locs, labels):
            inside = lo - 1e-9 * span <= loc <= hi + 1e-9 * span
            if inside and label.get_visible() and label.get_text().strip():
                out.append(label)
    return out


def plain_text(label: str) -> str:
    """A tick label's mathtext as plain text: "$\\mathdefault{1.1\\times10^{0}}$" -> "1.1x10^0"."""
    text = label.replace("\\mathdefault", "").replace("$", "").replace("{", "").replace("}", "")
    return text.replace("\u2212", "-").replace("\\times", "x").replace("×", "x")


def tick_label_overlaps(labels: list[Text], renderer, tol: float = 1.0) -> list[tuple[str, str]]:
    """Pairs of tick labels that overlap, turned labels included: each label is the rectangle of its text
    (length w, height h, angle theta) around the centre of its drawn box; two with the same angle overlap
    when they are closer than (w1 + w2) / 2 along the text and (h1 + h2) / 2 across it."""
    rects = []
    for t in labels:
        box = t.get_window_extent(renderer)
        theta = np.deg2rad(t.get_rotation())
        c, s = abs(np.cos(theta)), abs(np.sin(theta))
        h = t.get_fontsize() * t.figure.dpi / 72.0  # the height of one line of text, in pixels
        if c > 1e-6:
            w = max((box.width - h * s) / c, 0.0)
        else:
            w = max(box.height - h * c, 0.0)
        rects.append((plain_text(t.get_text()), np.array([(box.x0 + box.x1) / 2, (box.y0 + box.y1) / 2]), w, h, theta))
    pairs = []
    for i in range(len(rects)):
        for j in range(i + 1, len(rects)):
            (na, ca, wa, ha, ta), (nb, cb, wb, hb, tb) = rects[i], rects[j]
            d = cb - ca
            along, across = np.array([np.cos(ta), np.sin(ta)]), np.array([-np.sin(ta), np.cos(ta)])
            if abs(ta - tb) > 1e-6:  # different angles: compare the drawn boxes
                along, across = np.array([1.0, 0.0]), np.array([0.0, 1.0])
            if abs(d @ along) < (wa + wb) / 2 - tol and abs(d @ across) < (ha + hb) / 2 - tol:
                pairs.append((na, nb))
    return pairs


def _artist_label(artist) -> str:
    label = artist.get_label() if hasattr(artist, "get_label") else ""
    if label and not label.startswith("_"):
        return f"'{label}'"
    return type(artist).__name__


def legend_covers(ax, legend, renderer) -> list[str]:
    """The plotted artists of `ax` (lines, markers, bars, bands, images, text) that `legend` covers."""
    box = legend.get_window_extent(renderer)
    clip = Bbox.intersection(box, ax.get_window_extent(renderer))  # drawn data is clipped to the panel
    if clip is None or clip.width <= 1 or clip.height <= 1:
        return []
    clip = clip.expanded(0.98, 0.98)  # a hair inside, so a legend touching a line's end does not count
    covered = []

    def inside(pts: np.ndarray) -> bool:
        pts = pts[np.isfinite(pts).all(1)]
        return bool(((pts[:, 0] >= clip.x0) & (pts[:, 0] <= clip.x1) & (pts[:, 1] >= clip.y0)
                     & (pts[:, 1] <= clip.y1)).any()) if len(pts) else False

    for artist in [*ax.lines, *ax.patches, *ax.collections, *ax.images, *ax.texts]:
        if artist is legend or not artist.get_visible():
            continue
        hit = False
        if isinstance(artist, Line2D):
            path = artist.get_transform().transform_path(artist.get_path())
            hit = inside(path.vertices)
            if not hit and artist.get_linestyle() not in ("None", "", " ") and len(path.vertices) > 1:
                hit = bool(path.intersects_bbox(clip, filled=False))
        elif isinstance(artist, (Rectangle, AxesImage)):  # bars, images
            hit = artist.get_window_extent(renderer).overlaps(clip)
        elif isinstance(artist, Patch):
            path = artist.get_transform().transform_path(artist.get_path())
            hit = bool(path.intersects_bbox(clip, filled=artist.get_fill()))
        elif isinstance(artist, PathCollection) and len(artist.get_offsets()):  # scatter points
            hit = inside(artist.get_offset_transform().transform(np.asarray(artist.get_offsets(), dtype=float)))
        elif isinstance(artist, Collection):  # error bars (LineCollection), bands (PolyCollection), vlines
            tr = artist.get_transform()
            filled = isinstance(artist, PolyCollection)
            hit = any(tr.transform_path(p).intersects_bbox(clip, filled=filled) for p in artist.get_paths())
        elif isinstance(artist, Text) and artist.get_text().strip():
            hit = artist.get_window_extent(renderer).overlaps(clip)
        if hit:
            covered.append(_artist_label(artist))
    return covered


def draw_renderer(fig):
    """Draw `fig` and return its renderer (an Agg canvas is attached when the figure's backend has none)."""
    if not hasattr(fig.canvas, "get_renderer"):
        FigureCanvasAgg(fig)  # becomes fig.canvas
    fig.canvas.draw()
    return fig.canvas.get_renderer()


def _untangle_tick_labels(fig) -> None:
    """Names under bars that run into each other (a bar per method) are turned 30 degrees to fit."""
    renderer, turned = None, False
    for ax in fig.axes:
        if not ax.get_visible() or not categorical_axis(ax.xaxis):
            continue
        renderer = renderer or draw_renderer(fig)
        if tick_label_overlaps(visible_tick_labels(ax.xaxis), renderer):
            for label in ax.get_xticklabels():
                label.set_rotation(30)
                label.set_horizontalalignment("right")
                label.set_rotation_mode("anchor")
            turned = True
    if turned:
        _tight_layout(fig)


def _free_best_legends(fig) -> None:
    """Move every legend at loc="best" that covers data to a free corner, else outside its panel (right)."""
    for _ in range(2):  # a legend moved outside changes the layout: look once more after re-laying out
        renderer = draw_renderer(fig)
        moved_outside = False
        for ax in fig.axes:
            legend = ax.get_legend()
            if legend is None or getattr(legend, "_loc", None) != _BEST or legend._bbox_to_anchor is not None:
                continue
            if not legend_covers(ax, legend, renderer):
                continue
            for corner in _CORNERS:
                legend.set_loc(corner)
                if not legend_covers(ax, legend, renderer):
                    break
            else:
                legend.set_loc("upper left")
                legend.set_bbox_to_anchor((1.02, 1.0), transform=ax.transAxes)
                moved_outside = True
        if not moved_outside:
            return
        _tight_layout(fig)


def legend(ax, **kwargs):
    """`ax.legend(...)` at loc="best" with a small font; `save()` moves it off the data if it needs to."""
    kwargs.setdefault("fontsize", 8)
    return ax.legend(**kwargs)


# ---------------------------------------------------------------------- the plots
def _clip(lo: np.ndarray, hi: np.ndarray, limits: tuple[float, float] | None):
    if limits is None:
        return lo, hi
    return np.clip(lo, *limits), np.clip(hi, *limits)


_HLINE_STYLES = [("dimgray", "--"), ("black", ":"), ("gray", "-.")]


def _hlines(ax, hlines: Mapping[str, float] | None) -> None:
    """Reference lines, each with its own style and value in the legend (labels written on the plot collide
    when two lines are close)."""
    for k, (label, y) in enumerate((hlines or {}).items()):
        color, ls = _HLINE_STYLES[k % len(_HLINE_STYLES)]
        ax.axhline(y, ls=ls, lw=1.2, color=color, label=f"{label} ({y:.4g})")


def label_colors(labels: Sequence[str], colors: Mapping[str, str] | None = None) -> list[str]:
    """The colour of each label: `colors[label]` when given (then every label needs one), else the colour
    cycle in label order. Pass the same `colors` to every panel of a figure so a method keeps its colour."""
    if colors is None:
        return [f"C{i}" for i in range(len(labels))]
    missing = [k for k in labels if k not in colors]
    if missing:
        raise ValueError(f"no colour for {missing}: `colors` must name every label ({list(labels)})")
    return [colors[k] for k in labels]


def bars(ax, values: Mapping[str, Sequence[float]], ylabel: str = "", title: str = "",
         hlines: Mapping[str, float] | None = None, limits: tuple[float, float] | None = None,
         colors: Mapping[str, str] | None = None) -> None:
    """A bar per label at the mean over seeds, with std error bars and the individual seeds as dots.

    `limits` = (low, high): what a value can possibly be (e.g. (0, 500) for CartPole returns); error bars
    stop there instead of claiming the impossible. `colors`: a colour per label (see `label_colors`).
    """
    labels = list(values)
    means = np.array([float(np.mean(values[k])) for k in labels])
    stds = np.array([float(np.std(values[k])) for k in labels])
    lo, hi = _clip(means - stds, means + stds, limits)
    ax.bar(labels, means, yerr=np.vstack([means - lo, hi - means]), capsize=4,
           color=label_colors(labels, colors), alpha=0.8)
    for i, k in enumerate(labels):
        ax.scatter(np.full(len(values[k]), i), values[k], color="k", s=10, zorder=3,
                   label="seeds" if i == 0 else None)
    _hlines(ax, hlines)
    if hlines:
        legend(ax)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)


def sweep(ax, x: Sequence[float], ys: np.ndarray, xlabel: str, ylabel: str, title: str = "",
          logx: bool = False, label: str | None = None, limits: tuple[float, float] | None = None) -> None:
    """y against a swept parameter: mean over seeds (columns of ys are the x values) with +- std
    (clipped to `limits` = (low, high) when given)."""
    ys = np.atleast_2d(np.asarray(ys, dtype=np.float64))
    m, s = ys.mean(0), ys.std(0)
    lo, hi = _clip(m - s, m + s, limits)
    ax.errorbar(np.asarray(x), m, yerr=np.vstack([m - lo, hi - m]), marker="o", capsize=3, label=label)
    if logx:
        ax.set_xscale("symlog", linthresh=min(v for v in x if v > 0) if any(v > 0 for v in x) else 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)


def heatmap(ax, grid: np.ndarray, title: str = "", fmt: str = "{:.2f}", cmap: str = "viridis",
            xlabel: str = "column", ylabel: str = "row") -> None:
    """A 2-D array as an annotated heatmap (row 0 at the top, as the gridworld is drawn)."""
    im = ax.imshow(grid, cmap=cmap)
    for (r, c), v in np.ndenumerate(grid):
        ax.text(c, r, fmt.format(v), ha="center", va="center", fontsize=7,
                color="w" if v < (grid.max() + grid.min()) / 2 else "k")
    ax.set_xticks(range(grid.shape[1]))
    ax.set_yticks(range(grid.shape[0]))
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.figure.colorbar(im, ax=ax, fraction=0.046)


def readable_loss_scale(ax, values: Sequence[float]) -> None:
    """A y scale on which a loss curve is readable: log when it is positive and spans more than two decades,
    linear otherwise (a symlog axis over a narrow range gives overlapping labels such as 1.04883x10^0)."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=np.float64)
    if len(v) and v.min() > 0 and v.max() / v.min() > 100:
        ax.set_yscale("log")
        return
    ax.ticklabel_format(axis="y", style="sci", scilimits=(-3, 4))
    if len(v):
        center, spread = float(np.median(v)), float(v.max() - v.min())
        scale = max(abs(center), 1e-12)
        if spread < 1e-3 * scale:  # flat: show it flat on short ticks, not a zoom that needs 6 digits per tick
            ax.set_ylim(center - 0.05 * scale, center + 0.05 * scale)


def training_curves(log: Mapping, title: str, path: str | Path, possible: tuple[float, float] | None = None,
                    final_returns: Sequence[float] | None = None, final_step: int | None = None,
                    q_check: Mapping | None = None) -> Path:
    """A run's training_curves.png: one panel per loss (each on a scale where it is readable) and the return.

    The return panel keeps the two evaluations apart, as the progress bar and summary.json do: the periodic
    evaluations (a line, its +- std band clipped to `possible`, what a return can be; the last one labelled
    "eval @ step N (10 ep)") and the final evaluation (other episodes, after the last step: one point per
    episode and their mean, labelled "final (100 ep)").
    With `q_check` (summary.json's, `runs.q_check_record`) a Q panel puts `q_mean` / `q_max` beside the bound the
    rewards allow and the data's largest discounted return (lessons 1-2's warning sign).
    """
    loss_keys = [k for k in log["metrics"] if k.startswith("loss")] or list(log["metrics"])[:1]
    has_eval = bool(log["eval_steps"]) or bool(final_returns)
    q_keys = [k for k in ("q_mean", "q_max", "q_data_max") if k in log["metrics"]] if q_check else []
    n = len(loss_keys) + (1 if has_eval else 0) + (1 if q_keys else 0)
    fig, axes = new_figure(ncols=max(n, 1), width=4.2)
    axes = np.atleast_1d(axes)
    for ax, k in zip(axes, loss_keys):
        ax.plot(log["steps"], log["metrics"][k], color="C0", label="training batches")
        held = log["metrics"].get(f"heldout_{k}")  # the same loss on held-out episodes (train --holdout)
        if held is not None:
            i = int(np.nanargmin(held))
            ax.plot(log["steps"], held, color="C3", label="held-out episodes (dropout off)")
            ax.plot([log["steps"][i]], [held[i]], "v", color="C3", label=f"lowest, step {log['steps'][i]}")
            ax.legend(fontsize=7)
        readable_loss_scale(ax, list(log["metrics"][k]) + list(held or []))
        ax.set_xlabel("training step")
        ax.set_ylabel(k)
        ax.set_title(f"{title}: {k}")
        ax.grid(alpha=0.3)
    if has_eval:
        ax = axes[len(loss_keys)]
        if log["eval_steps"]:
            m, s = np.array(log["eval_return_mean"]), np.array(log["eval_return_std"])
            lo, hi = _clip(m - s, m + s, possible)
            episodes = log.get("eval_episodes") or []
            each = f" ({episodes[-1]} ep each)" if len(episodes) == len(m) else ""
            ax.plot(log["eval_steps"], m, marker="o", ms=3, color="C1", label=f"periodic evaluation{each}")
            band = "+- std" + ("" if possible is None else f", clipped to [{possible[0]:g}, {possible[1]:g}]")
            ax.fill_between(log["eval_steps"], lo, hi, color="C1", alpha=0.2, label=band)
            last = f" ({episodes[-1]} ep)" if len(episodes) == len(m) else ""
            ax.plot(log["eval_steps"][-1:], m[-1:], marker="o", ms=7, mfc="none", color="C1", linestyle="none",
                    label=f"eval @ step {log['eval_steps'][-1]}{last}: {m[-1]:.1f}")
        if final_returns:
            x = final_step if final_step is not None else (log["steps"][-1] if log["steps"] else 0)
            x += 0.03 * max(x - (log["steps"][0] if log["steps"] else 0), 1)  # after the last step, beside its eval
            final = np.asarray(final_returns, dtype=np.float64)
            ax.scatter(np.full(len(final), x), final, s=8, color="k", alpha=0.4, zorder=3,
                       label=f"final ({len(final)} ep): one point per episode")
            ax.plot([x], [final.mean()], marker="D", ms=6, color="k", linestyle="none", zorder=4,
                    label=f"final ({len(final)} ep): mean {final.mean():.1f}")
        ax.set_xlabel("training step")
        ax.set_ylabel("episode return")
        ax.set_title(f"{title}: evaluation return")
        ax.grid(alpha=0.3)
        legend(ax, fontsize=7)
    if q_keys:
        ax = axes[n - 1]
        for j, k in enumerate(q_keys):
            ax.plot(log["steps"], log["metrics"][k], color=f"C{j}", label=k)
        ax.axhline(q_check["upper"], color="k", linestyle="--", lw=1,
                   label=f"bound the rewards allow: {q_check['lower']:.4g} .. {q_check['upper']:.4g}")
        ax.axhline(q_check["lower"], color="k", linestyle="--", lw=1)
        ax.axhline(q_check["data_discounted_return_max"], color="C3", linestyle=":", lw=1,
                   label=f"data's largest discounted return {q_check['data_discounted_return_max']:.4g}")
        ax.set_xlabel("training step")
        ax.set_ylabel("Q")
        ax.set_title(f"{title}: Q" + (" (leaves the bound)" if q_check.get("outside_bound") else ""))
        ax.grid(alpha=0.3)
        legend(ax, fontsize=7)
    for ax in np.atleast_1d(axes).ravel():
        widen_narrow_range(ax)
    return save(fig, path)


def widen_narrow_range(ax, fraction: float = 0.1, minimum: float = 1.0) -> None:
    """Give each linear axis of `ax` at least `fraction` of its centre's size (and at least `minimum`) as range.

    A run stopped after one log window has one step (an x range of a few hundredths), and returns that barely
    change (127.3, 127.6) get a y range of a few tenths: the view magnifies noise into a slope and its ticks
    (10.005, 127.25) are unreadable. The data is unchanged; only the view is wider. Log axes are left alone.
    """
    for get, set_, scale in ((ax.get_xlim, ax.set_xlim, ax.get_xscale), (ax.get_ylim, ax.set_ylim, ax.get_yscale)):
        if scale() != "linear":
            continue
        lo, hi = get()
        centre = (lo + hi) / 2
        need = max(minimum, fraction * abs(centre))
        if hi - lo < need:
            set_(centre - need / 2, centre + need / 2)
