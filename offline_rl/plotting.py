"""Plot helpers every lesson uses; headless (Agg), saved as PNG."""

from __future__ import annotations

from pathlib import Path
from typing import Mapping, Sequence

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def new_figure(ncols: int = 1, nrows: int = 1, width: float = 5.0, height: float = 3.6):
    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return fig, axes.ravel() if axes.size > 1 else axes[0, 0]


def save(fig, path: str | Path) -> Path:
    """Save a figure as PNG (creating the folder) and close it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def curves_with_spread(ax, x: Sequence[float], runs: Mapping[str, np.ndarray], xlabel: str = "training step",
                       ylabel: str = "", title: str = "", hlines: Mapping[str, float] | None = None,
                       logy: bool = False) -> None:
    """One line per label: the mean over seeds (rows of runs[label]), shaded +- one std."""
    for label, ys in runs.items():
        ys = np.atleast_2d(np.asarray(ys, dtype=np.float64))
        m, s = ys.mean(0), ys.std(0)
        xs = np.asarray(x)[: ys.shape[1]]
        (line,) = ax.plot(xs, m, label=f"{label} (n={ys.shape[0]})" if ys.shape[0] > 1 else label)
        if ys.shape[0] > 1:
            ax.fill_between(xs, m - s, m + s, color=line.get_color(), alpha=0.2)
    for label, y in (hlines or {}).items():
        ax.axhline(y, ls="--", lw=1, color="gray")
        ax.annotate(label, (ax.get_xlim()[0], y), fontsize=8, va="bottom", color="dimgray")
    if logy:
        ax.set_yscale("symlog")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)


def bars(ax, values: Mapping[str, Sequence[float]], ylabel: str = "", title: str = "",
         hlines: Mapping[str, float] | None = None) -> None:
    """A bar per label at the mean over seeds, with std error bars and the individual seeds as dots."""
    labels = list(values)
    means = [float(np.mean(values[k])) for k in labels]
    stds = [float(np.std(values[k])) for k in labels]
    ax.bar(labels, means, yerr=stds, capsize=4, color=[f"C{i}" for i in range(len(labels))], alpha=0.8)
    for i, k in enumerate(labels):
        ax.scatter(np.full(len(values[k]), i), values[k], color="k", s=10, zorder=3)
    for label, y in (hlines or {}).items():
        ax.axhline(y, ls="--", lw=1, color="gray", label=label)
    if hlines:
        ax.legend(fontsize=8)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(axis="y", alpha=0.3)


def sweep(ax, x: Sequence[float], ys: np.ndarray, xlabel: str, ylabel: str, title: str = "",
          logx: bool = False, label: str | None = None) -> None:
    """y against a swept parameter: mean over seeds (columns of ys are the x values) with +- std."""
    ys = np.atleast_2d(np.asarray(ys, dtype=np.float64))
    m, s = ys.mean(0), ys.std(0)
    ax.errorbar(np.asarray(x), m, yerr=s, marker="o", capsize=3, label=label)
    if logx:
        ax.set_xscale("symlog", linthresh=min(v for v in x if v > 0) if any(v > 0 for v in x) else 1.0)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    if title:
        ax.set_title(title)
    ax.grid(alpha=0.3)


def heatmap(ax, grid: np.ndarray, title: str = "", fmt: str = "{:.2f}", cmap: str = "viridis") -> None:
    """A 2-D array as an annotated heatmap (row 0 at the top, as the gridworld is drawn)."""
    im = ax.imshow(grid, cmap=cmap)
    for (r, c), v in np.ndenumerate(grid):
        ax.text(c, r, fmt.format(v), ha="center", va="center", fontsize=7,
                color="w" if v < (grid.max() + grid.min()) / 2 else "k")
    ax.set_xticks(range(grid.shape[1]))
    ax.set_yticks(range(grid.shape[0]))
    if title:
        ax.set_title(title)
    ax.figure.colorbar(im, ax=ax, fraction=0.046)
