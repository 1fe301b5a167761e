"""The report's figure format, shared by every module that draws report figures: the width and resolution, the
font sizes (:func:`style`), the file writer (:func:`save`: PNG for the pages, PDF without a creation date), the
variant palette and the rule that keeps two variants of one panel apart (:func:`panel_colors`), and the layout that
keeps every text of a figure whole (:func:`figure`, :func:`outside_legend`).

Colours: each variant has one fixed colour in every figure (:data:`PALETTE`, assigned by
``study.analysis.figures.variant_colors``), the baseline is :data:`BASE_COLOR` (near black) and the variants a
panel's question does not name are :data:`CONTEXT_COLOR` (grey). The palette holds no grey and no black, so that a
coloured variant is never mistaken for the baseline or the context.
"""

from __future__ import annotations

import contextlib
import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.colors
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np

WIDTH = 10.0
"""Figure width in inches: the PNGs are rendered at page width of a code host (1500 px at 150 dpi)."""
DPI = 150
PALETTE = (
    "#332288",
    "#BBCC33",
    "#117733",
    "#CC6677",
    "#AA4499",
    "#DDAA33",
    "#44AA99",
    "#88CCEE",
    "#999933",
    "#882255",
    "#EE7733",
    "#0077BB",
    "#EE3377",
    "#663333",
)
"""Colour-blind-safe colours (Paul Tol's muted and vibrant schemes), neighbours far apart in hue; no grey, no black
(those are the baseline's and the context's)."""
BASE_COLOR = "#222222"
"""The baseline variant (core) in every figure: near black."""
CONTEXT_COLOR = "#BBBBBB"
"""The variants a panel draws for context only (its question does not name them): light grey."""
GREY_SPREAD = 0.06
"""A colour whose RGB channels (0-1) differ by less than this is a grey (:func:`is_grey`)."""
RC = {
    "font.size": 11,
    "axes.titlesize": 11,
    "axes.labelsize": 11,
    "legend.fontsize": 9.5,
    "xtick.labelsize": 10,
    "ytick.labelsize": 10,
    "axes.spines.top": False,
    "axes.spines.right": False,
}


@contextlib.contextmanager
def style() -> Iterator[None]:
    """The report's font sizes and spines for the figures made inside the block."""
    with plt.rc_context(RC):
        yield


def save(fig: plt.Figure, figures_dir: Path, name: str) -> Path:
    """Write ``<name>.png`` and ``<name>.pdf``; return the PNG path. The PDF carries no creation date, so that
    rebuilding the report from the same runs writes the same bytes."""
    figures_dir.mkdir(parents=True, exist_ok=True)
    png = figures_dir / f"{name}.png"
    fig.savefig(png, dpi=DPI, bbox_inches="tight", metadata={"Software": None})
    fig.savefig(figures_dir / f"{name}.pdf", bbox_inches="tight", metadata={"CreationDate": None})
    plt.close(fig)
    return png


def log_ticks(axis: Any, values: np.ndarray, min_ratio: float = 1.25) -> None:
    """A log axis labelled at ``values`` (the doses, shape (n,)) in plain numbers, dropping a value within
    ``min_ratio`` of the previous label so that no two labels overlap; no minor labels."""
    kept: list[float] = []
    for v in sorted(float(x) for x in values if np.isfinite(x) and x > 0):
        if not kept or v / kept[-1] >= min_ratio:
            kept.append(v)
    axis.set_major_locator(matplotlib.ticker.FixedLocator(kept))
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:,.0f}" if x >= 10 else f"{x:.2g}"))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def is_grey(colour: Any) -> bool:
    """Whether ``colour`` (any matplotlib colour) is a grey, black or white: the baseline's and the context's."""
    rgb = matplotlib.colors.to_rgb(colour)
    return max(rgb) - min(rgb) < GREY_SPREAD


def panel_colors(
    shown: Sequence[str],
    colors: Mapping[str, str],
    named: Sequence[str] | None = None,
    base: str | None = None,
) -> dict[str, str]:
    """The colour of each variant of one panel (``shown``), no two named variants alike.

    ``base`` is :data:`BASE_COLOR`; the other variants of ``named`` (all of ``shown`` when None) keep their fixed
    colour ``colors[v]``, except that where two of them share one (more variants than the palette) the later takes
    the first colour of :data:`PALETTE` that no variant of the panel has; the variants not named are
    :data:`CONTEXT_COLOR`."""
    named_set = set(shown if named is None else named)
    out: dict[str, str] = {}
    used: set[str] = set()
    for v in shown:
        if v == base:
            out[v] = BASE_COLOR
        elif v in named_set:
            c = colors.get(v, PALETTE[0])
            if c.lower() in used or is_grey(c):
                c = next((p for p in PALETTE if p.lower() not in used), c)
            out[v] = c
            used.add(c.lower())
        else:
            out[v] = CONTEXT_COLOR
    return out


def figure(width: float = WIDTH, height: float = 4.0) -> plt.Figure:
    """A figure of ``width`` x ``height`` inches whose layout (matplotlib's constrained layout) makes room for every
    title, label, tick label and legend of its axes, so that no text reaches past the edge or into a panel."""
    return plt.figure(figsize=(width, height), layout="constrained")


def outside_legend(fig: plt.Figure, handles: Sequence[Any], where: str = "lower center", **kwargs: Any) -> Any:
    """A figure legend outside every panel (``where``: ``"lower center"``, ``"right upper"``, ... as matplotlib's
    ``"outside ..."`` locations), for a figure made by :func:`figure`: the layout makes room for it."""
    kwargs.setdefault("frameon", False)
    return fig.legend(handles=list(handles), loc=f"outside {where}", **kwargs)


def small_multiples(
    n: int, ncols: int, panel_height: float, width: float = WIDTH, extra_height: float = 0.8, **share: Any
) -> tuple[plt.Figure, list[Any]]:
    """``n`` panels in rows of ``ncols`` on a :func:`figure` (``panel_height`` inches a row plus ``extra_height``
    for the titles and legends): returns the figure and the ``n`` axes in reading order. The slots beyond the
    ``n``-th are hidden, and the lowest panel of each column shows its x tick labels (``share``: ``sharex`` /
    ``sharey`` as for ``plt.subplots``)."""
    n = max(1, n)
    nrows = math.ceil(n / ncols)
    fig = figure(width, panel_height * nrows + extra_height)
    grid = fig.subplots(nrows, ncols, squeeze=False, **share)
    flat = list(grid.flat)
    for ax in flat[n:]:
        ax.set_visible(False)
    for col in range(min(ncols, n)):
        lowest = max(k for k in range(n) if k % ncols == col)
        flat[lowest].tick_params(labelbottom=True)
        flat[lowest].xaxis.label.set_visible(True)
    return fig, flat[:n]
