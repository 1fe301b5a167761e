"""Every plot of the study: the report's figures and the train and ablation notebooks' plots.

Plot functions (``*_ax`` and the notebooks' ``plot_*``) take computed tables and an ``ax``, draw, and return the
axes; they compute nothing (rolling means, intervals and score matrices come from :mod:`study.analysis.stats`,
:mod:`study.analysis.analyze` and the other analysis modules). The ``fig_*`` functions lay several of them out
as one figure of the report. The backend is the caller's (the report's entry points select Agg); :func:`style`
holds the report's font sizes.

Colours are fixed per variant across every figure (:func:`variant_colors`, in the design's order); seeds within
a variant are told apart by line style and marker. :func:`save` writes PNG (for the Markdown) and PDF.
"""

from __future__ import annotations

import contextlib
import math
import textwrap
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import matplotlib
import matplotlib.pyplot as plt
import matplotlib.ticker
import numpy as np
import pandas as pd
from rliable import plot_utils

from study import design as design_mod
from study import schema
from study.analysis.analyze import SMOOTH, Results
from study.analysis.implementation import IMPLEMENTATION_BASELINES, IMPLEMENTATION_VARIANT
from study.analysis.oscillation import DROP
from study.analysis.stats import THRESHOLD
from study.analysis.tables import StageData, StudyData

WIDTH = 10.0
"""Figure width in inches: the PNGs are rendered at page width of a code host (1500 px at 150 dpi)."""
DPI = 150
SEED_STYLES = ("-", "--", "-.", ":", (0, (3, 1, 1, 1, 1, 1)))
SEED_MARKERS = ("o", "s", "^", "D", "v")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "h", "<", ">", "p", "8", "d")
PALETTE = (
    "#332288",
    "#999999",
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
    "#000000",
)
"""Colour-blind-safe colours (Paul Tol's muted and vibrant schemes), neighbours far apart in hue."""
VERDICT_COLORS = {
    "supported": "#117733",
    "reversed": "#AA4499",
    "equivalent": "#0077BB",
    "equivalent (post hoc)": "#77AADD",
    "no information": "#DDCC77",
    "inconclusive": "#999999",
    "untested": "#CCCCCC",
}
"""A verdict's colour says how the test came out, not whether it is good: a reversed effect is as clear as a
supported one."""
SUCCESS_COLOR, FAILURE_COLOR = "#117733", "#CC3311"
DROP_COLOR = "#CC3311"
NO_DROP_COLOR = "#0077BB"
"""The evaluations without a drop in the event-aligned figures: blue against the drops' red, whatever the variant."""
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


def variant_colors(variants: Sequence[str]) -> dict[str, str]:
    """One colour per variant, in the order of ``variants`` (the design's), the same in every figure."""
    return {v: PALETTE[i % len(PALETTE)] for i, v in enumerate(variants)}


def variant_markers(variants: Sequence[str]) -> dict[str, str]:
    """One marker per variant (the design's order), so that overlapping lines stay distinguishable in grey."""
    return {v: MARKERS[i % len(MARKERS)] for i, v in enumerate(variants)}


def no_data(ax, text: str):
    """Write ``text`` in the middle of an empty panel."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4", fontsize=10, wrap=True)
    return ax


def save(fig: plt.Figure, figures_dir: Path, name: str) -> Path:
    """Write ``<name>.png`` and ``<name>.pdf``; return the PNG path. The PDF carries no creation date, so that
    rebuilding the report from the same runs writes the same bytes."""
    figures_dir.mkdir(parents=True, exist_ok=True)
    png = figures_dir / f"{name}.png"
    fig.savefig(png, dpi=DPI, bbox_inches="tight", metadata={"Software": None})
    fig.savefig(figures_dir / f"{name}.pdf", bbox_inches="tight", metadata={"CreationDate": None})
    plt.close(fig)
    return png


def _band(lo: np.ndarray, hi: np.ndarray, point: np.ndarray) -> np.ndarray:
    """(2, n) interval with the point where an end is missing (one run: no interval)."""
    lo, hi, point = (np.asarray(a, float) for a in (lo, hi, point))
    return np.stack([np.where(np.isfinite(lo), lo, point), np.where(np.isfinite(hi), hi, point)])


# -- the figure registry ----------------------------------------------------------------------------------
@dataclass
class FigureInput:
    """What a report figure is built from: the results of :func:`study.analysis.analyze.analyze`, the study's
    data and the stage outputs, with the colours and markers of the variants (the design's order)."""

    res: Results
    data: StudyData
    stage: StageData

    @cached_property
    def colors(self) -> dict[str, str]:
        return variant_colors(list(self.data.design.variants))

    @cached_property
    def markers(self) -> dict[str, str]:
        return variant_markers(list(self.data.design.variants))

    @cached_property
    def learn(self) -> list[str]:
        """The variants that learn (:func:`learners`)."""
        return learners(self.res)


Builder = Callable[[FigureInput], Iterator[tuple[str, plt.Figure]]]
"""A figure's builder: yields ``(file name without extension, figure)`` for each file it draws (none, one, or
one per variant)."""


@dataclass(frozen=True)
class Figure:
    """A registered report figure: its name and its builder."""

    name: str
    build: Builder
    needs_results: bool = True
    """Drawn only when some variant has runs."""
    draws: tuple[str, ...] = ()
    """The file names the builder may draw under fixed names, when they are not just ``name``."""

    @property
    def files(self) -> tuple[str, ...]:
        """The fixed file names of this figure (the template may link them)."""
        return self.draws or (self.name,)


FIGURES: dict[str, Figure] = {}
"""Every report figure, in the order they are drawn (registration order: :func:`register`)."""


def register(name: str, needs_results: bool = True, draws: tuple[str, ...] = ()) -> Callable[[Builder], Builder]:
    """Register the decorated builder as the report figure ``name`` (a second figure of that name is an error);
    ``draws``: the fixed file names it may draw, when they are not ``name`` alone."""

    def add(build: Builder) -> Builder:
        if name in FIGURES:
            raise ValueError(f"a figure named {name!r} is registered twice (study/analysis/figures.py)")
        FIGURES[name] = Figure(name, build, needs_results, draws)
        return build

    return add


def make_figures(res: Results, data: StudyData, stage: StageData, figdir: Path) -> list[Path]:
    """Every registered figure (PNG + PDF) under ``figdir``; returns the PNG paths in drawing order."""
    given = FigureInput(res, data, stage)
    out: list[Path] = []
    with style():
        for f in FIGURES.values():
            if f.needs_results and not res.variants:
                continue
            for name, fig in f.build(given):
                out.append(save(fig, figdir, name))
    return out


def learners(res: Results) -> list[str]:
    """The variants whose IQM success reaches 0.5 in the second half of training (the others never learn)."""
    c = res.tables["curves"]
    half = c["episode"] >= c["episode"].max() / 2 if len(c) else []
    out = [v for v in res.variants if len(c) and (c.loc[half & (c["variant"] == v), "iqm"] >= 0.5).any()]
    return out or list(res.variants)


def event_variants(res: Results) -> list[str]:
    """The variants with at least one drop in the common window (they get an event-aligned figure)."""
    ea = res.tables["event_aligned"]
    return [v for v in res.variants if (ea.loc[ea["variant"] == v, "n_drop"] > 0).any()]


def comparison_label(r: pd.Series) -> str:
    return f"{r['hypothesis']}: {r['variant']} - {r['baseline']}"


@register("reachability", needs_results=False)
def build_reachability(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    if len(f.stage.reach_goals):
        yield "reachability", fig_reachability(f.stage.reach_goals)


@register("rollouts", needs_results=False)
def build_rollouts(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    if f.stage.stills:
        rows = [
            (f"{v}\nseed {r['seed']}\nsuccess {r['success_rate']:.2f}", *f.stage.stills[v])
            for _, r in f.res.tables["rollouts"].iterrows()
            if (v := r["variant"]) in f.stage.stills
        ]
        yield "rollouts", fig_rollouts(rows)


@register("summary")
def build_summary(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    fp = f.res.tables["final_performance"]
    yield (
        "summary",
        fig_summary(
            fp[fp["metric"] == "last5"],
            f.res.tables["oscillation_aggregate"],
            f.res.variants,
            f.colors,
            f.markers,
            THRESHOLD,
            f.res.window,
        ),
    )


# -- success curves ---------------------------------------------------------------------------------------
def fig_curve_panels(
    curve_df: pd.DataFrame,
    panels: Sequence[tuple[str, Sequence[str]]],
    threshold: float,
    window: tuple[int, int],
    y_low: float,
    left_out: Sequence[str] = (),
    ncols: int = 2,
) -> plt.Figure:
    """The success curves as small multiples: one panel per ``(title, variants)`` of ``panels`` (the factor it
    varies and the variants that vary it, the baseline first), IQM over seeds with a shaded pointwise 95% interval,
    the same axes in every panel, y from ``y_low`` (where the oscillation is), each panel's legend beside it.

    ``curve_df``: the ``curves`` table (variant, episode, iqm, ci_low, ci_high, n_runs); ``left_out``: the
    variants off the scale, named in the title."""
    n = max(1, len(panels))
    nrows = math.ceil(n / ncols)
    fig = plt.figure(figsize=(1.1 * WIDTH, 2.6 * nrows + 0.9))
    grid = fig.add_gridspec(nrows, 2 * ncols, width_ratios=[3.0, 2.0] * ncols, wspace=0.12, hspace=0.55)
    first = None
    x_max = float(curve_df["episode"].max()) if len(curve_df) else 1.0
    for i in range(nrows * ncols):
        r, c = divmod(i, ncols)
        if i >= len(panels):
            for k in (2 * c, 2 * c + 1):
                fig.add_subplot(grid[r, k]).set_visible(False)
            continue
        title, variants = panels[i]
        ax = fig.add_subplot(grid[r, 2 * c], sharex=first, sharey=first)
        first = first or ax
        legend_ax = fig.add_subplot(grid[r, 2 * c + 1])
        legend_ax.axis("off")
        panel_curves_ax(ax, curve_df, variants, threshold, window)
        ax.set_title(title, fontsize=11, loc="left")
        ax.set_ylim(y_low, 1.015)
        ax.set_xlim(0, x_max)
        ax.set_ylabel("IQM success" if c == 0 else "")
        ax.tick_params(labelleft=c == 0)  # the same y axis in every panel: labelled on the left only
        ax.set_xlabel("Training episode" if r == nrows - 1 or i + ncols >= len(panels) else "")
        handles, labels = ax.get_legend_handles_labels()
        legend_ax.legend(handles, labels, loc="center left", frameon=False, fontsize=10, handlelength=2.2)
    note = f"; not shown: {', '.join(left_out)} (never reaches 0.5)" if left_out else ""
    fig.suptitle(
        f"Success rate over training, by factor: IQM over seeds, shaded 95% CI, y from {y_low:g};\ngrey: common "
        f"window ({window[0]}-{window[1]}), dotted: success {threshold:g}{note}",
        fontsize=11,
        x=0.02,
        ha="left",
    )
    return fig


def curve_panels(
    comparisons: Sequence[design_mod.Comparison], variants: Sequence[str], learners: Sequence[str]
) -> list[tuple[str, list[str]]]:
    """The panels of the curves figure: ``(title, variants)``, core first in each, the others in the design's order.

    One panel per question of the comparisons (the factor a hypothesis names: every variant and baseline of its
    comparisons), one for the other implementation when it has runs, and one for the variants in no comparison; a
    panel whose variants all appear in another panel joins it (its title too). Only ``learners`` are drawn."""
    groups: dict[str, tuple[list[str], set[str]]] = {}
    for c in comparisons:
        titles, members = groups.setdefault(c.question, ([], set()))
        if c.hypothesis not in titles:
            titles.append(c.hypothesis)
        members.update(c.variants)
    if IMPLEMENTATION_VARIANT in variants:
        impl_members = {IMPLEMENTATION_VARIANT, *IMPLEMENTATION_BASELINES} & set(variants)
        groups["implementation"] = (["another implementation"], impl_members)
    named = set().union(*(m for _, m in groups.values())) if groups else set()
    others = {v for v in variants if v not in named and v != design_mod.BASE_VARIANT}
    if others:
        groups["other variants"] = (["not in a comparison"], others)
    merged = [(list([q]), list(h), set(m)) for q, (h, m) in groups.items()]
    while True:
        pair = next(
            (
                (i, j)
                for i, a in enumerate(merged)
                for j, b in enumerate(merged)
                if i != j and a[2] <= b[2] and (a[2] < b[2] or i > j)
            ),
            None,
        )
        if pair is None:
            break
        i, j = pair  # panel i joins panel j, at the earlier place of the two
        (qa, ha, _), (qb, hb, mb) = merged[i], merged[j]
        first, second = ((qa, ha), (qb, hb)) if i < j else ((qb, hb), (qa, ha))
        joined = (first[0] + second[0], first[1] + [h for h in second[1] if h not in first[1]], mb)
        merged[min(i, j)] = joined
        del merged[max(i, j)]
    panels = []
    for qs, hyps, members in merged:
        shown = [v for v in variants if v in (members | {design_mod.BASE_VARIANT}) and v in learners]
        if not [x for x in shown if x != design_mod.BASE_VARIANT]:
            continue
        shown.sort(key=lambda v: v != design_mod.BASE_VARIANT)
        hyp = ", ".join(h for h in hyps if h.startswith("H"))
        words = ", ".join(q for q in qs if q not in ("implementation", "other variants"))
        title = f"{hyp}: {words}" if hyp and words else words or hyps[0]
        panels.append((textwrap.fill(title, 40), shown))
    return panels


def _window_low(curves: pd.DataFrame, learn: list[str], window: tuple[int, int]) -> float:
    """The lower end of the curves figure's y axis: a little below the lowest IQM of the variants that learn over
    the common window, so that their oscillation there fills the panels (a multiple of 0.05, at most 0.8)."""
    d = curves[curves["variant"].isin(learn) & (curves["episode"] >= window[0]) & (curves["episode"] <= window[1])]
    low = float(np.nanmin(d["iqm"])) if len(d) else 0.0
    return min(0.8, max(0.0, math.floor((low - 0.05) * 20) / 20))


@register("curves")
def build_curves(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    c, v, learn = f.res.tables["curves"], f.res.variants, f.learn
    panels = curve_panels(f.data.design.comparisons, v, learn)
    yield (
        "curves",
        fig_curve_panels(
            c, panels, THRESHOLD, f.res.window, _window_low(c, learn, f.res.window), [x for x in v if x not in learn]
        ),
    )


PANEL_BASE_COLOR = "#222222"
PANEL_COLORS = ("#0077BB", "#EE7733", "#009988", "#CC3311", "#AA3377", "#BBBBBB")
"""The variants of one small-multiple panel after its baseline (black): Paul Tol's vibrant scheme, far apart."""
PANEL_STYLES = ("-", "--", "-.", (0, (1, 1)), (0, (5, 1, 1, 1)), (0, (3, 1)))


def panel_curves_ax(ax, curve_df: pd.DataFrame, variants: Sequence[str], threshold: float, window: tuple[int, int]):
    """One panel of :func:`fig_curve_panels`: the first variant black and solid, the others in colours and line
    styles that differ within the panel; the common window shaded, the threshold dotted."""
    ax.axvspan(window[0], window[1], color="0.94", zorder=0, lw=0)
    ax.axhline(threshold, color="0.45", lw=0.9, ls=":", zorder=1)
    for k, v in enumerate(variants):
        c = curve_df[curve_df["variant"] == v].sort_values("episode")
        if c.empty:
            continue
        color = PANEL_BASE_COLOR if k == 0 else PANEL_COLORS[(k - 1) % len(PANEL_COLORS)]
        style = "-" if k == 0 else PANEL_STYLES[(k - 1) % len(PANEL_STYLES)]
        ep, y = c["episode"].to_numpy(float), c["iqm"].to_numpy(float)
        band = _band(c["ci_low"], c["ci_high"], y)
        ax.fill_between(ep, band[0], band[1], color=color, alpha=0.13 if k else 0.08, lw=0, zorder=2)
        ax.plot(ep, y, color=color, ls=style, lw=2.0 if k else 1.7, zorder=3 + k, label=v)
    ax.grid(True, axis="y", alpha=0.3)
    return ax


# -- interval estimates (forest rows) ---------------------------------------------------------------------
def interval_rows_ax(
    ax,
    labels: Sequence[str],
    values: Sequence[float],
    lows: Sequence[float],
    highs: Sequence[float],
    colors: Sequence[str],
    markers: Sequence[str] | None = None,
    filled: Sequence[bool] | None = None,
    offsets: Sequence[float] | None = None,
):
    """One row per entry, top to bottom: a bar for the 95% interval and a marker for the point (a hollow marker
    where ``filled`` is False; ``offsets`` shift a row up or down to put two estimates on one label)."""
    n = len(labels)
    for i in range(n):
        y = n - 1 - i + (offsets[i] if offsets is not None else 0.0)
        v, lo, hi = values[i], lows[i], highs[i]
        if not np.isfinite(v):
            continue
        if np.isfinite(lo) and np.isfinite(hi):
            ax.plot([lo, hi], [y, y], color=colors[i], lw=4.5, alpha=0.55, solid_capstyle="butt")
        face = colors[i] if filled is None or filled[i] else "white"
        ax.plot(v, y, (markers or ["o"] * n)[i], color=colors[i], mfc=face, mec="k", mew=0.7, ms=6.5, zorder=3)
    ax.set_yticks(range(n)[::-1])
    ax.set_ylim(-0.7, n - 0.3)
    return ax


def final_ax(
    ax,
    final_df: pd.DataFrame,
    aggregate: str,
    variants: Sequence[str],
    colors: Mapping,
    markers: Mapping,
    measure="last5",
):
    """One aggregate of final success per variant with its 95% interval."""
    d = final_df[(final_df["metric"] == measure) & (final_df["aggregate"] == aggregate)].set_index("variant")
    d = d.reindex(list(variants))
    interval_rows_ax(
        ax,
        list(variants),
        d["value"].to_numpy(float),
        d["ci_low"].to_numpy(float),
        d["ci_high"].to_numpy(float),
        [colors[v] for v in variants],
        [markers[v] for v in variants],
    )
    ax.grid(True, axis="x", alpha=0.3)
    return ax


FINAL_NAMES = {"iqm": "IQM", "mean": "Mean", "median": "Median", "optimality_gap": "Optimality gap"}


def fig_final(
    final_df: pd.DataFrame,
    variants: Sequence[str],
    left_out: Sequence[str],
    colors: Mapping,
    markers: Mapping,
    xlims: Mapping[str, tuple[float, float]],
) -> plt.Figure:
    """IQM, mean, median and optimality gap of final success, zoomed to where the variants differ (``xlims``
    per aggregate); ``left_out`` names the variants off that scale."""
    fig, axes = plt.subplots(1, len(FINAL_NAMES), figsize=(WIDTH, 0.42 * len(variants) + 1.7), sharey=True)
    for ax, (agg, title) in zip(axes, FINAL_NAMES.items(), strict=True):
        final_ax(ax, final_df, agg, variants, colors, markers)
        ax.set_title(title)
        ax.set_xlim(*xlims[agg])
        ax.xaxis.set_major_locator(plt.MaxNLocator(nbins=3))
    axes[0].set_yticklabels(list(variants))
    note = f" ({', '.join(left_out)}: below the scale, see the table)" if left_out else ""
    fig.suptitle(f"Final success rate (mean of the last five evaluations), 95% CI over seeds{note}", fontsize=11)
    fig.supxlabel("Success rate (optimality gap: 1 - mean of min(score, 1))", fontsize=10)
    fig.tight_layout()
    return fig


@register("final_performance")
def build_final(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    fp, v = f.res.tables["final_performance"], f.res.variants
    shown = [x for x in v if x in f.learn]
    xlims = {}
    for agg in FINAL_NAMES:
        d = fp[(fp["metric"] == "last5") & (fp["aggregate"] == agg) & fp["variant"].isin(shown)]
        lo = float(np.nanmin(d[["ci_low", "value"]].to_numpy(float)))
        hi = float(np.nanmax(d[["ci_high", "value"]].to_numpy(float)))
        pad = max(0.01, 0.08 * (hi - lo))
        xlims[agg] = (lo - pad, hi + pad)
    yield "final_performance", fig_final(fp, shown, [x for x in v if x not in shown], f.colors, f.markers, xlims)


def fig_profiles(profiles_: Mapping, cis: Mapping, taus: np.ndarray, colors: Mapping, zoom_from: float) -> plt.Figure:
    """rliable performance profiles of final success with 95% bands: the whole range, and zoomed from
    ``zoom_from`` (line styles tell apart variants whose profiles coincide)."""
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(WIDTH, 4.3))
    styles = ("-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1)), (0, (1, 1)))
    clean = {v: _band(c[0], c[1], profiles_[v]) for v, c in cis.items()}
    for a, sel in ((ax, slice(None)), (zoom, taus >= zoom_from)):
        plot_utils.plot_performance_profiles(
            {v: p[sel] for v, p in profiles_.items()},
            taus[sel],
            performance_profile_cis={v: c[:, sel] for v, c in clean.items()},
            colors=dict(colors),
            xlabel=r"Final success rate $\tau$ (mean of the last five evaluations)",
            ylabel=r"Fraction of runs with score > $\tau$",
            ax=a,
            labelsize="large",
            ticklabelsize="medium",
        )
        for line, st in zip(a.get_lines(), styles * 3, strict=False):
            line.set_linestyle(st)
            line.set_linewidth(2)
    for a in (ax, zoom):
        if a.get_legend() is not None:
            a.get_legend().remove()
    zoom.set_title(rf"$\tau \geq$ {zoom_from:g} (zoomed)")
    zoom.set_xlabel(r"Final success rate $\tau$", fontsize="large")
    fig.suptitle("Score distributions over runs (performance profiles), shaded 95% CI")
    fig.tight_layout()
    handles, labels = ax.get_legend_handles_labels()
    fig.legend(handles, labels, frameon=False, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=5, fontsize=9.5)
    return fig


@register("performance_profiles")
def build_profiles(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    res = f.res
    taus = np.asarray(res.tables["performance_profiles"]["tau"].unique())
    drops = [float(taus[np.argmax(res.profiles[x] < 1)]) for x in f.learn if (res.profiles[x] < 1).any()]
    zoom_from = max(0.0, math.floor((min(drops, default=0.0) - 0.05) * 20) / 20)
    yield "performance_profiles", fig_profiles(res.profiles, res.profile_cis, taus, f.colors, zoom_from)


def improvement_ax(ax, poi: pd.DataFrame, colors: Mapping):
    """Probability of improvement of each variant over the baseline with 95% intervals."""
    labels = [f"{v} > {b}" for v, b in zip(poi["variant"], poi["baseline"], strict=True)]
    interval_rows_ax(
        ax,
        labels,
        poi["probability"].to_numpy(float),
        poi["ci_low"].to_numpy(float),
        poi["ci_high"].to_numpy(float),
        [colors[v] for v in poi["variant"]],
    )
    ax.set_yticklabels(labels)
    ax.axvline(0.5, color="0.4", ls="--", lw=1)
    ax.set_xlim(-0.02, 1.02)
    ax.set_xlabel("P(a run of the variant has higher final success than a run of the baseline), 95% CI")
    return ax


def fig_improvement(poi: pd.DataFrame, colors: Mapping) -> plt.Figure:
    """Probability of improvement over the baseline, one row per variant."""
    fig, ax = plt.subplots(figsize=(WIDTH, 0.5 * max(len(poi), 1) + 1.2))
    improvement_ax(ax, poi, colors)
    ax.set_title("Probability of improvement over core (final success, mean of the last five evaluations)")
    return fig


@register("probability_of_improvement")
def build_improvement(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    poi = f.res.tables["probability_of_improvement"]
    if len(poi):
        yield "probability_of_improvement", fig_improvement(poi, f.colors)


# -- oscillation ------------------------------------------------------------------------------------------
OSC_PANELS = {
    "short_term_risk": ("Short-term risk (primary)", "CVaR of the worst 20% of drops\n(success rate: 0.1 = 10 points)"),
    "drop_rate": ("Drop rate", "drops of >= 10 points\nper evaluation interval"),
    "long_term_risk": ("Long-term risk", "CVaR of the drawdown\n(success rate: 0.1 = 10 points)"),
    "std": ("Standard deviation", "of the success rate\n(0.1 = 10 points)"),
}


def oscillation_ax(ax, agg: pd.DataFrame, metric: str, variants: Sequence[str], colors: Mapping, markers: Mapping):
    """One metric per variant: the common window (filled marker) and the first->=0.9 window (hollow, below)."""
    labels, vals, lo, hi, cols, mk, filled, offs = [], [], [], [], [], [], [], []
    for v in variants:
        for segment, off in (("window", 0.15), ("post", -0.15)):
            r = agg[(agg["variant"] == v) & (agg["segment"] == segment) & (agg["metric"] == metric)]
            labels.append(v)
            vals.append(float(r["value"].iloc[0]) if len(r) else math.nan)
            lo.append(float(r["ci_low"].iloc[0]) if len(r) else math.nan)
            hi.append(float(r["ci_high"].iloc[0]) if len(r) else math.nan)
            cols.append(colors[v])
            mk.append(markers[v])
            filled.append(segment == "window")
            offs.append(off)
    n = len(variants)
    for i in range(n):
        y = n - 1 - i
        for k in (2 * i, 2 * i + 1):
            if not np.isfinite(vals[k]):
                continue
            yy = y + offs[k]
            if np.isfinite(lo[k]):
                ax.plot([lo[k], hi[k]], [yy, yy], color=cols[k], lw=4, alpha=0.5 if filled[k] else 0.25)
            face = cols[k] if filled[k] else "white"
            ax.plot(vals[k], yy, mk[k], color=cols[k], mfc=face, mec="k", mew=0.7, ms=6, zorder=3)
        if not any(np.isfinite(vals[k]) for k in (2 * i, 2 * i + 1)):
            ax.text(0.02, y, "not measured", transform=ax.get_yaxis_transform(), va="center", color="0.5", fontsize=8)
    ax.set_yticks(range(n)[::-1])
    ax.set_ylim(-0.7, n - 0.3)
    ax.grid(True, axis="x", alpha=0.3)
    return ax


def fig_oscillation(
    agg: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping, window: tuple[int, int]
) -> plt.Figure:
    """The verdict metrics per variant, mean over runs with 95% intervals, on both windows."""
    fig, axes = plt.subplots(1, len(OSC_PANELS), figsize=(WIDTH * 1.15, 0.45 * len(variants) + 2.2), sharey=True)
    for ax, (metric, (title, unit)) in zip(axes, OSC_PANELS.items(), strict=True):
        oscillation_ax(ax, agg, metric, variants, colors, markers)
        ax.set_title(title)
        ax.set_xlabel(unit, fontsize=9.5)
        ax.xaxis.set_major_locator(plt.MaxNLocator(nbins=4))
    axes[0].set_yticklabels(list(variants))
    handles = [
        plt.Line2D(
            [], [], color="0.3", marker="o", mec="k", ls="none", ms=7, label=f"episodes {window[0]}-{window[1]}"
        ),
        plt.Line2D(
            [], [], color="0.3", marker="o", mfc="white", mec="k", ls="none", ms=7, label="from the first >= 0.9"
        ),
    ]
    fig.suptitle("Oscillation after convergence: mean over runs, bar = 95% CI")
    fig.tight_layout(rect=(0, 0.06, 1, 1))
    fig.legend(handles=handles, loc="lower center", ncol=2, frameon=False)
    return fig


@register("oscillation")
def build_oscillation(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    agg = f.res.tables["oscillation_aggregate"]
    yield "oscillation", fig_oscillation(agg, f.res.variants, f.colors, f.markers, f.res.window)


def noise_floor_ax(ax, points: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping, floor: float):
    """Observed SD of success over the window against the binomial SD, one point per run, log-log with equal
    aspect; runs with no variation at all sit on the axes' floor ``floor``."""
    for v in variants:
        d = points[points["variant"] == v]
        if d.empty:
            continue
        x = np.maximum(d["noise_sd"].to_numpy(float), floor)
        y = np.maximum(d["observed_sd"].to_numpy(float), floor)
        f = d["flagged"].to_numpy(bool)
        ax.scatter(x[f], y[f], color=colors[v], marker=markers[v], s=45, edgecolor="k", zorder=3, label=v)
        ax.scatter(x[~f], y[~f], facecolor="white", edgecolor=colors[v], marker=markers[v], s=45, lw=1.6, zorder=3)
    lo, hi = floor / 1.5, 0.6
    grid = np.array([lo, hi])
    ax.plot(grid, grid, color="0.4", ls="--", lw=1, label="observed = binomial")
    ax.plot(grid, np.sqrt(grid**2 + 0.05**2), color="0.4", ls=":", lw=1, label="5 points beyond binomial")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_aspect("equal")
    ax.set_xlabel(r"binomial SD $\sqrt{\bar p(1-\bar p)/n}$ of the window")
    ax.set_ylabel("observed SD of success over the window")
    return ax


def fig_noise_floor(points: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping, floor: float):
    """The noise-floor figure: filled markers for runs flagged as oscillating beyond noise."""
    fig, ax = plt.subplots(figsize=(6.4, 6.0))
    if points.empty:
        no_data(ax, "no run converged by the window")
        return fig
    noise_floor_ax(ax, points, variants, colors, markers, floor)
    handles, labels = ax.get_legend_handles_labels()
    handles.append(plt.Line2D([], [], color="0.3", marker="o", mec="k", ls="none", label="filled: beyond noise"))
    labels.append("filled: beyond noise (p < 0.05 and >= 5 points)")
    ax.legend(handles, labels, frameon=False, fontsize=9, loc="upper left", bbox_to_anchor=(1.03, 1.0))
    ax.set_title(
        "Is the oscillation more than the goal sample explains?\n"
        f"One point per run; runs with no variation on the floor ({floor:g})",
        fontsize=10,
    )
    return fig


@register("noise_floor")
def build_noise_floor(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    pts = f.res.figure_data["noise_points"]
    positive = pts[["observed_sd", "noise_sd"]].to_numpy(float)
    positive = positive[positive > 0]
    floor = float(10 ** math.floor(math.log10(positive.min()))) if len(positive) else 0.001
    yield "noise_floor", fig_noise_floor(pts, f.res.variants, f.colors, f.markers, floor)


def fresh_goals_ax(ax, gaps: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping):
    """Fixed-goal minus fresh-goal success of every final actor against its fresh-goal success, with the band
    +- 1.96 binomial SE of a 100-goal success rate."""
    p = np.linspace(0, 1, 201)
    n = int(gaps["fixed_episodes"].iloc[0]) if len(gaps) else 100
    se = 1.96 * np.sqrt(p * (1 - p) / n)
    ax.fill_between(p, -se, se, color="0.9", lw=0, label=f"+-1.96 binomial SE of {n} goals")
    ax.axhline(0, color="0.4", lw=0.8)
    for v in variants:
        d = gaps[gaps["variant"] == v]
        if d.empty:
            continue
        ax.scatter(d["fresh_success_rate"], d["gap"], color=colors[v], marker=markers[v], s=40, edgecolor="k", label=v)
    ax.set_xlabel("success on fresh goals (the policy's success over the goal distribution)")
    ax.set_ylabel("success on the 100 fixed goals - on fresh goals")
    return ax


def fig_fresh_goals(gaps: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping) -> plt.Figure:
    """The fresh-goal re-evaluation: one point per final actor."""
    fig, ax = plt.subplots(figsize=(WIDTH * 0.8, 4.6))
    fresh_goals_ax(ax, gaps, variants, colors, markers)
    ax.legend(frameon=False, fontsize=8.5, ncol=2, loc="lower left")
    ax.set_title("The fixed test goals as a sample of the goal distribution: final actors on fresh goals")
    return fig


@register("fresh_goals")
def build_fresh_goals(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    gaps = f.res.tables["fresh_goals"]
    if len(gaps):
        yield "fresh_goals", fig_fresh_goals(gaps, f.res.variants, f.colors, f.markers)


# -- per-seed curves ---------------------------------------------------------------------------------------
def seed_curve_ax(
    ax,
    run_evals: pd.DataFrame,
    window_row: pd.Series | None,
    window: tuple[int, int],
    color: str,
    index: int,
    threshold: float,
):
    """One run's success curve with the Wilson 95% interval of each evaluation; over the common window (when the
    run converged by its start) the band of a constant success at the window's mean; triangles on the drops
    inside the window."""
    g = run_evals.sort_values("episode")
    ep, x = g["episode"].to_numpy(), g["success_rate"].to_numpy(float)
    ax.fill_between(ep, g["wilson_low"], g["wilson_high"], color=color, alpha=0.2, lw=0)
    ax.plot(ep, x, color=color, ls=SEED_STYLES[index % 5], marker=SEED_MARKERS[index % 5], ms=3.2, lw=1.4)
    ax.axvspan(window[0], window[1], color="0.95", zorder=0, lw=0)
    ax.axhline(threshold, color="0.6", lw=0.6, ls="--", zorder=0)
    if window_row is not None and np.isfinite(window_row["mean"]):
        pb, n = float(window_row["mean"]), int(g["eval_episodes"].iloc[0])
        half = 1.96 * math.sqrt(pb * (1 - pb) / n)
        ax.fill_between(window, [pb - half] * 2, [min(1.0, pb + half)] * 2, color="0.35", alpha=0.18, lw=0)
        ax.hlines(pb, *window, color="0.2", lw=1.0, ls="-")
    d = g[g["in_window"].astype(bool) & g["is_drop"].astype(bool)]
    d = d[d["episode"] > window[0]]
    ax.plot(d["episode"], d["success_rate"], "v", color=DROP_COLOR, ms=7, ls="none", zorder=4)
    return ax


def seed_zoom_ax(ax, run_evals: pd.DataFrame, window: tuple[int, int], color: str, index: int, low: float):
    """An inset of the window, from ``low`` to 1 (where a converged run's variation is)."""
    g = run_evals[(run_evals["episode"] >= window[0]) & (run_evals["episode"] <= window[1])].sort_values("episode")
    ax.plot(
        g["episode"],
        g["success_rate"],
        color=color,
        ls=SEED_STYLES[index % 5],
        marker=SEED_MARKERS[index % 5],
        ms=2.5,
        lw=1,
    )
    ax.set_ylim(low, 1.005)
    ax.set_xlim(window[0] - 5, window[1] + 5)
    ax.tick_params(labelsize=7)
    ax.set_xticks([])
    return ax


def fig_seeds(
    evals_v: pd.DataFrame,
    window_rows: pd.DataFrame,
    titles: Mapping[int, str],
    zooms: Mapping[int, float],
    variant: str,
    color: str,
    window: tuple[int, int],
    threshold: float,
    drop: float,
) -> plt.Figure:
    """Per-seed success curves of one variant, one panel per seed; the last panel of the grid holds the legend.

    ``titles[seed]``: the panel's title; ``zooms[seed]``: the lower end of an inset of the window, for runs whose
    whole window lies high enough for the full scale to hide its variation."""
    seeds_ = list(dict.fromkeys(evals_v["seed"]))
    ncol = 3
    nrow = max(1, math.ceil((len(seeds_) + 1) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(WIDTH, 2.9 * nrow), sharex=True, sharey=True, squeeze=False)
    flat = axes.flat
    for i, seed in enumerate(seeds_):
        ax = flat[i]
        w = window_rows[window_rows["seed"] == seed]
        run = evals_v[evals_v["seed"] == seed]
        seed_curve_ax(ax, run, w.iloc[0] if len(w) else None, window, color, i, threshold)
        ax.set_title(titles.get(seed, f"seed {seed}"), fontsize=9.5)
        ax.set_ylim(-0.03, 1.05)
        if seed in zooms:
            inset = ax.inset_axes([0.5, 0.1, 0.47, 0.42])
            seed_zoom_ax(inset, run, window, color, i, zooms[seed])
            inset.set_title("window, zoomed", fontsize=7, pad=2)
        if i % ncol == 0:
            ax.set_ylabel("Success rate")
        ax.set_xlabel("Training episode")
        ax.xaxis.set_tick_params(labelbottom=True)
    legend_ax = flat[len(seeds_)]
    legend_ax.axis("off")
    for ax in list(flat)[len(seeds_) + 1 :]:
        ax.set_visible(False)
    n = int(evals_v["eval_episodes"].iloc[0]) if len(evals_v) else 0
    handles = [
        plt.Rectangle(
            (0, 0), 1, 1, color=color, alpha=0.25, label=f"Wilson 95% interval of each evaluation ({n} goals)"
        ),
        plt.Rectangle((0, 0), 1, 1, color="0.95", label=f"common window ({window[0]}-{window[1]})"),
        plt.Line2D([], [], color="0.2", lw=6, alpha=0.25, label="window mean +- 1.96 binomial SE\n(zero width at 1.0)"),
        plt.Line2D(
            [],
            [],
            color=DROP_COLOR,
            marker="v",
            ls="none",
            ms=7,
            label=f"drop of >= {100 * drop:.0f} points\nin the window",
        ),
        plt.Line2D([], [], color="0.6", ls="--", lw=0.8, label=f"success {threshold:g}"),
    ]
    legend_ax.legend(handles=handles, loc="center", frameon=False, fontsize=8.5)
    fig.suptitle(f"{variant}: success rate per seed (p: dispersion test over the window; * beyond noise)", fontsize=11)
    fig.tight_layout()
    return fig


def _window_titles(o: pd.DataFrame, variant: str, threshold: float) -> tuple[dict[int, str], dict[int, float]]:
    """Per seed of one variant: the panel title (the window's dispersion test) and, where the whole window lies
    at or above 0.75, the lower end of the zoomed inset."""
    titles, zooms = {}, {}
    w = o[(o["variant"] == variant) & (o["segment"] == "window")]
    for _, r in w.iterrows():
        s = int(r["seed"])
        if not math.isfinite(r["p_value"]):
            reached = r["converged_at"]
            titles[s] = f"seed {s}: " + (
                f"never reached {threshold:g}"
                if not math.isfinite(reached)
                else f"first >= {threshold:g} at {reached:.0f}"
            )
            continue
        p = "p < 0.001" if r["p_value"] < 0.001 else f"p = {r['p_value']:.3f}"
        titles[s] = f"seed {s}: {p}" + (" *" if r["flagged"] else "") + f", min {r['min']:.2f}"
        if r["min"] >= 0.75:
            zooms[s] = max(0.0, math.floor((r["min"] - 0.02) * 50) / 50)
    return titles, zooms


@register("seeds")
def build_seeds(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """One figure per variant: ``seeds_<variant>``."""
    o, ev = f.res.tables["oscillation_per_run"], f.res.tables["evaluations"]
    for variant in f.res.variants:
        titles, zooms = _window_titles(o, variant, THRESHOLD)
        yield (
            f"seeds_{variant}",
            fig_seeds(
                ev[ev["variant"] == variant],
                o[(o["variant"] == variant) & (o["segment"] == "window")],
                titles,
                zooms,
                variant,
                f.colors[variant],
                f.res.window,
                THRESHOLD,
                DROP,
            ),
        )


# -- comparisons ------------------------------------------------------------------------------------------
PREDICTION_TEXT = {"higher": "predicted > 0", "lower": "predicted < 0", "two-sided": "predicted != 0"}


def comparisons_ax(ax, rows: pd.DataFrame):
    """One row per comparison (variant - baseline of the primary metric): the 95% interval and the point in the
    verdict's colour, the minimum detectable effect as a grey band around 0, and the predicted sign as an arrow
    on the side the hypothesis expects."""
    n = len(rows)
    for i, (_, r) in enumerate(rows.iterrows()):
        y = n - 1 - i
        c = VERDICT_COLORS.get(r["verdict"], "#999999")
        if np.isfinite(r["mde"]):
            ax.fill_betweenx([y - 0.35, y + 0.35], -r["mde"], r["mde"], color="0.9", lw=0, zorder=0)
        if np.isfinite(r["ci_low"]):
            ax.plot([r["ci_low"], r["ci_high"]], [y, y], color=c, lw=5, alpha=0.75, solid_capstyle="butt")
        if np.isfinite(r["difference"]):
            ax.plot(r["difference"], y, "o", color=c, mec="k", ms=7, zorder=3)
        arrow = {"higher": "\u2192 > 0", "lower": "< 0 \u2190", "two-sided": "\u2260 0"}[r["predicted"]]
        ax.text(1.01, y, arrow, transform=ax.get_yaxis_transform(), va="center", fontsize=9, color="0.25")
    ax.axvline(0, color="0.3", lw=0.8)
    ax.set_yticks(range(n)[::-1])
    ax.set_ylim(-0.7, n - 0.3)
    return ax


def fig_comparisons(rows: pd.DataFrame, labels: Sequence[str], metric_label: str) -> plt.Figure:
    """The tested comparisons (primary metric): one row each, coloured by verdict."""
    fig, ax = plt.subplots(figsize=(WIDTH, 0.62 * max(len(rows), 1) + 1.9))
    if rows.empty:
        no_data(ax, "no comparison of this study has both of its variants yet")
        return fig
    comparisons_ax(ax, rows)
    ax.set_yticklabels(labels, fontsize=9.5)
    ax.set_xlabel(f"variant - baseline, {metric_label} (mean over runs, 95% CI)")
    handles = [plt.Line2D([], [], color=c, lw=5, label=v) for v, c in VERDICT_COLORS.items()]
    handles.append(plt.Rectangle((0, 0), 1, 1, color="0.9", label="+- minimum detectable effect"))
    ax.text(1.01, 1.0, "prediction", transform=ax.transAxes, fontsize=9, va="bottom", color="0.25")
    fig.suptitle("The hypotheses' comparisons: difference of post-convergence oscillation, verdict by colour")
    fig.tight_layout(rect=(0, 0, 0.93, 1))
    fig.legend(handles=handles, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=3, frameon=False)
    return fig


@register("hypotheses")
def build_hypotheses(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    comp = f.res.tables["comparisons"]
    prim = comp[comp["primary"] & (comp["status"] == "tested")]
    labels = [f"{comparison_label(r)}\n({r['question']})" for _, r in prim.iterrows()]
    yield "hypotheses", fig_comparisons(prim, labels, "short-term risk over the common window")


def dose_ax(ax, per: pd.DataFrame, agg: pd.DataFrame, x: str, color: str, xlabel: str, ylabel: str):
    """The oscillation metric against a dose: per-seed points and the mean with its 95% interval per variant."""
    ax.scatter(per[x], per["value"], color=color, alpha=0.45, s=22, lw=0)
    ok = agg[np.isfinite(agg["value"].to_numpy(float))]
    xs = ok[x].to_numpy(float)
    ax.errorbar(
        xs,
        ok["value"],
        yerr=np.abs(np.stack([ok["value"] - ok["ci_low"], ok["ci_high"] - ok["value"]]).astype(float)),
        fmt="o-",
        color=color,
        mec="k",
        capsize=4,
        lw=1.4,
    )
    for _, r in ok.iterrows():
        ax.annotate(r["variant"], (r[x], r["value"]), textcoords="offset points", xytext=(5, 5), fontsize=8.5)
    ax.set_xscale("log")
    log_ticks(ax.xaxis, xs)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    return ax


def log_ticks(axis, values: np.ndarray, min_ratio: float = 1.25) -> None:
    """A log axis labelled at ``values`` (the doses, shape (n,)) in plain numbers, dropping a value within
    ``min_ratio`` of the previous label so that no two labels overlap; no minor labels."""
    kept: list[float] = []
    for v in sorted(float(x) for x in values if np.isfinite(x) and x > 0):
        if not kept or v / kept[-1] >= min_ratio:
            kept.append(v)
    axis.set_major_locator(matplotlib.ticker.FixedLocator(kept))
    axis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda x, _: f"{x:,.0f}" if x >= 10 else f"{x:.2g}"))
    axis.set_minor_formatter(matplotlib.ticker.NullFormatter())


def fig_dose_response(per: pd.DataFrame, agg: pd.DataFrame, dose_label: str, metric_label: str) -> plt.Figure:
    """The dose-response of one hypothesis: against the declared dose and against the measured mean sampled age."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(WIDTH, 4.0), sharey=True)
    dose_ax(a, per, agg, "dose", PALETTE[0], dose_label + " (log scale)", metric_label)
    dose_ax(b, per, agg, "sample_age_mean", PALETTE[0], "mean sampled age, last 100 episodes (episodes, log scale)", "")
    fig.suptitle("Dose-response: per-seed points, mean over seeds with 95% CI")
    fig.tight_layout()
    return fig


@register("dose_response")
def build_dose_response(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """One figure per declared dose-response whose doses all have runs: ``dose_response_<hypothesis>``."""
    per, agg = f.res.tables["dose_response"], f.res.tables["dose_response_aggregate"]
    for h, g in agg.groupby("hypothesis", sort=False):
        if (g["n_runs"] == 0).any():
            continue
        yield (
            f"dose_response_{h}",
            fig_dose_response(
                per[per["hypothesis"] == h], g, g["dose_label"].iloc[0], "short-term risk, common window"
            ),
        )


# -- event-aligned diagnostics ------------------------------------------------------------------------------
def event_titles() -> dict[str, str]:
    """The event-aligned figure's panels (the schema's ``event`` role) -> their titles."""
    registry = schema.train()
    return {name: registry.column(name).title for name in registry.role("event")}


EVENT_TITLES = event_titles()
PANEL_COLUMNS = 3
"""Panels per row of the training-diagnostics and event-aligned grids (rows: as many as the panels need)."""


def panel_grid(n: int, width: float, row_height: float, **kwargs) -> tuple[plt.Figure, np.ndarray]:
    """A figure of ``ceil(n / PANEL_COLUMNS)`` rows of :data:`PANEL_COLUMNS` axes, ``row_height`` inches each;
    the axes beyond the ``n``-th are hidden and the one above each hidden axis shows its x tick labels.
    Returns ``(fig, axes (rows, PANEL_COLUMNS))``."""
    rows = max(1, math.ceil(n / PANEL_COLUMNS))
    fig, axes = plt.subplots(rows, PANEL_COLUMNS, figsize=(width, row_height * rows), squeeze=False, **kwargs)
    for k in range(n, rows * PANEL_COLUMNS):
        axes.flat[k].set_visible(False)
        if k >= PANEL_COLUMNS:
            axes.flat[k - PANEL_COLUMNS].tick_params(labelbottom=True)
    return fig, axes


def bottom_axes(axes: np.ndarray, n: int) -> list:
    """The lowest of the first ``n`` axes of each column of ``axes (rows, columns)``: where the x label goes."""
    cols = axes.shape[1]
    return [axes.flat[max(k for k in range(n) if k % cols == j)] for j in range(min(cols, n))]


def events_ax(ax, curves: pd.DataFrame, interval: int, n_drop: int, n_none: int):
    """Mean within-run z of one diagnostic at each lag before drops and before the other evaluations, with 95%
    bands that resample runs; the ``interval`` episodes that produced the evaluated policy shaded."""
    for is_drop, c, ls, label in (
        (True, DROP_COLOR, "-", f"before a drop ({n_drop})"),
        (False, NO_DROP_COLOR, "--", f"no drop ({n_none})"),
    ):
        d = curves[curves["is_drop"] == is_drop].sort_values("lag")
        if d.empty or not np.isfinite(d["mean"]).any():
            continue
        ax.plot(d["lag"], d["mean"], color=c, ls=ls, lw=1.6, label=label)
        ax.fill_between(d["lag"], d["ci_low"], d["ci_high"], color=c, alpha=0.18, lw=0)
    ax.axvline(0, color="0.3", lw=0.8)
    ax.axhline(0, color="0.6", lw=0.6)
    ax.axvspan(-interval + 1, 0, color="0.92", zorder=0)
    return ax


def fig_events(curves: pd.DataFrame, variant: str, interval: int, n_drop: int, n_none: int, n_runs: int):
    """Event-aligned diagnostics of one variant, one panel per diagnostic."""
    titles = event_titles()
    diags = [d for d in titles if d in set(curves["diagnostic"])]
    if not diags or n_drop == 0:
        fig, ax = plt.subplots(figsize=(WIDTH, 1.4))
        ax.axis("off")
        no_data(ax, f"{variant}: no drop in the common window, no event to align on")
        return fig
    fig, axes = panel_grid(len(titles), WIDTH, 3.0, sharex=True)  # one slot per registered panel
    for ax, diag in zip(axes.flat, diags, strict=False):
        events_ax(ax, curves[curves["diagnostic"] == diag], interval, n_drop, n_none)
        ax.set_title(titles[diag], fontsize=10.5)
    for ax in axes.flat[len(diags) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("episodes relative to the evaluation")
    fig.supylabel("within-run z-score: SDs from the run's own mean over the window", fontsize=10)
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.05, 1, 0.93))
    fig.legend(handles, labels, loc="lower center", ncol=2, frameon=False)
    fig.suptitle(
        f"{variant}: training diagnostics around the window's evaluations (mean over events, 95% band resampling "
        f"its {n_runs} runs);\ngrey: the training episodes that produced the evaluated policy",
        fontsize=10.5,
    )
    return fig


@register("events")
def build_events(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """One figure per variant with a drop in the common window: ``events_<variant>``."""
    curves, ea = f.res.figure_data["event_curves"], f.res.tables["event_aligned"]
    for variant in event_variants(f.res):
        e = ea[ea["variant"] == variant]
        yield (
            f"events_{variant}",
            fig_events(
                curves[curves["variant"] == variant],
                variant,
                f.res.interval,
                int(e["n_drop"].max()),
                int(e["n_no_drop"].max()),
                int(e["n_runs"].max()),
            ),
        )


# -- training diagnostics -----------------------------------------------------------------------------------
def train_panels() -> dict[str, tuple[str, str]]:
    """The training-diagnostics figure's panels (the schema's ``train_panel`` role) -> (title, y scale)."""
    registry = schema.train()
    return {name: (registry.column(name).label, registry.column(name).scale) for name in registry.role("train_panel")}


TRAIN_PANELS = train_panels()


def training_ax(ax, series: pd.DataFrame, variants: Sequence[str], colors: Mapping, scale: str):
    """One diagnostic: the mean over seeds per variant and the band between the lowest and the highest seed."""
    for v in variants:
        d = series[series["variant"] == v].sort_values("episode")
        if d.empty:
            continue
        ax.plot(d["episode"], d["mean"], color=colors[v], lw=1.3, label=v)
        ax.fill_between(d["episode"], d["low"], d["high"], color=colors[v], alpha=0.15, lw=0)
    if scale == "log":
        ax.set_yscale("log")
    return ax


def fig_training(series: pd.DataFrame, variants: Sequence[str], colors: Mapping, smooth: int) -> plt.Figure:
    """Training diagnostics per variant, one panel per diagnostic."""
    panels = train_panels()
    fig, axes = panel_grid(len(panels), WIDTH, 3.1, sharex=True)
    for ax, (col, (title, scale)) in zip(axes.flat, panels.items(), strict=False):
        training_ax(ax, series[series["diagnostic"] == col], variants, colors, scale)
        ax.set_title(title, fontsize=10)
        ax.tick_params(labelsize=9)
    for ax in bottom_axes(axes, len(panels)):
        ax.set_xlabel("Training episode")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.tight_layout(rect=(0, 0.06, 1, 0.95))
    fig.legend(handles, labels, loc="lower center", ncol=min(7, len(variants)), frameon=False)
    fig.suptitle(
        "Training diagnostics: mean over seeds (line) and the range of the seeds (band), rolling mean over "
        f"{smooth} episodes",
        fontsize=10.5,
    )
    return fig


@register("training")
def build_training(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    yield "training", fig_training(f.res.figure_data["training"], f.res.variants, f.colors, SMOOTH)


# -- summary figure ---------------------------------------------------------------------------------------
def fig_summary(
    final_df: pd.DataFrame,
    agg: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping,
    markers: Mapping,
    threshold: float,
    window: tuple[int, int],
) -> plt.Figure:
    """The summary's figure, one row per variant (labelled on the axis, so no legend): final success (IQM of
    the last five evaluations, 95% CI) and the short-term risk on both windows (95% CI)."""
    fig, (a, b) = plt.subplots(1, 2, figsize=(WIDTH, 0.36 * len(variants) + 1.6), sharey=True)
    final_ax(a, final_df, "iqm", variants, colors, markers)
    a.set_yticklabels(list(variants))
    a.set_xlim(-0.02, 1.02)
    a.set_xlabel("final success rate, IQM over seeds")
    a.set_title("How well each variant learns", fontsize=11, loc="left")
    oscillation_ax(b, agg, "short_term_risk", variants, colors, markers)
    b.set_xlabel("short-term risk (mean of the worst 20% of falls)")
    b.set_title(
        f"How much it oscillates: filled {window[0]}-{window[1]},\nhollow from its first >= {threshold:g}",
        fontsize=11,
        loc="left",
    )
    fig.tight_layout()
    return fig


# -- reachability and rollouts -----------------------------------------------------------------------------
def reachability_ax(ax, goals: pd.DataFrame):
    """Sampled goals (top view), reached (dots) or not (crosses) by the scripted controller."""
    ok = goals["reached"].astype(bool)
    ax.scatter(
        goals.loc[ok, "goal_x"], goals.loc[ok, "goal_y"], s=6, color="#0077BB", alpha=0.5, label=f"reached ({ok.sum()})"
    )
    ax.scatter(
        goals.loc[~ok, "goal_x"],
        goals.loc[~ok, "goal_y"],
        s=18,
        color=FAILURE_COLOR,
        marker="x",
        label=f"not reached ({(~ok).sum()})",
    )
    ax.set_xlabel("goal x (m, world frame)")
    ax.set_aspect("equal", adjustable="datalim")
    return ax


def fig_reachability(goals: pd.DataFrame) -> plt.Figure:
    """Both configurations side by side."""
    fig, axes = plt.subplots(1, 2, figsize=(WIDTH, 4.4))
    for ax, (cfg, title) in zip(
        axes, (("stock", "stock FetchReach-v4"), ("paper_slide", "paper's slide [-0.2, 0.2, 0]")), strict=True
    ):
        reachability_ax(ax, goals[goals["config"] == cfg])
        ax.set_title(title)
        ax.legend(frameon=False, loc="upper center", fontsize=9, ncol=2, bbox_to_anchor=(0.5, -0.16))
    axes[0].set_ylabel("goal y (m)")
    fig.suptitle("Reachability: a proportional controller on sampled goals (top view)")
    fig.tight_layout()
    return fig


def stills_axes(axes: Sequence, label: str, frames: np.ndarray, steps: Sequence[int], success: bool) -> Sequence:
    """Stills of one test episode in a row of axes; the last is framed green (success) or red."""
    for c, ax in enumerate(axes):
        ax.set_xticks([])
        ax.set_yticks([])
        if c >= len(frames):
            ax.axis("off")
            continue
        ax.imshow(frames[c])
        ax.set_title(f"step {int(steps[c])}", fontsize=9)
        last = c == len(frames) - 1
        for side in ax.spines.values():
            side.set_visible(last)
            side.set_linewidth(4)
            side.set_edgecolor(SUCCESS_COLOR if success else FAILURE_COLOR)
    axes[0].set_ylabel(label, fontsize=9, rotation=0, ha="right", va="center", labelpad=8)
    return axes


def fig_rollouts(rows: Sequence[tuple[str, np.ndarray, Sequence[int], bool]]) -> plt.Figure:
    """One row of stills per policy: ``(label, frames (k, H, W, 3), steps (k,), success)``."""
    k = max(len(r[1]) for r in rows)
    fig, axes = plt.subplots(len(rows), k, figsize=(WIDTH, 1.9 * len(rows) + 0.4), squeeze=False)
    for r, (label, frames, steps, success) in enumerate(rows):
        stills_axes(axes[r], label, frames, steps, success)
    fig.tight_layout()
    return fig


# -- the train and ablation notebooks ------------------------------------------------------------------------
def diagnostic_panels() -> tuple[tuple[str, str], ...]:
    """The notebooks' diagnostics panels (the schema's ``notebook_panel`` role): (column, label) pairs."""
    registry = schema.train()
    return tuple((name, registry.column(name).phrase) for name in registry.role("notebook_panel"))


DIAGNOSTIC_PANELS = diagnostic_panels()


def _ax(ax):
    if ax is None:
        _, ax = plt.subplots(figsize=(6, 3.5))
    return ax


def plot_eval_curve(evals: pd.DataFrame, ax=None, title: str = ""):
    """Success rate (left axis) and mean final distance (right axis) against training episodes."""
    ax = _ax(ax)
    ax.plot(evals["episode"], evals["success_rate"], "o-", color=PALETTE[0], label="success rate")
    ax.set(xlabel="training episode", ylabel="success rate", ylim=(-0.03, 1.03), title=title)
    right = ax.twinx()
    right.plot(evals["episode"], evals["mean_final_distance"], "s--", color=PALETTE[10], label="mean final distance")
    right.set_ylabel("mean final distance to goal (m)")
    lines = ax.get_lines() + right.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], loc="center right")
    return ax


def plot_diagnostics(train: pd.DataFrame, axes=None):
    """One panel per training diagnostic of :func:`diagnostic_panels` against training episodes (a column the
    run's train.csv lacks is left out); ``axes``: at least one per panel, or None for a grid of rows of three."""
    panels = tuple((c, label) for c, label in diagnostic_panels() if c in train.columns)
    if axes is None:
        rows = max(1, math.ceil(len(panels) / 3))
        _, axes = plt.subplots(rows, 3, figsize=(11, 2.75 * rows), sharex=True, constrained_layout=True)
    if np.size(axes) < len(panels):
        raise ValueError(f"plot_diagnostics draws {len(panels)} panels but was given {np.size(axes)} axes")
    for ax in np.ravel(axes)[len(panels) :]:
        ax.set_visible(False)
    for ax, (col, label) in zip(np.ravel(axes), panels, strict=False):
        ax.plot(train["episode"], train[col], lw=1)
        ax.set_title(label)
    for ax in np.atleast_2d(axes)[-1]:
        ax.set_xlabel("training episode")
    return axes


def plot_seed_curves(evals: pd.DataFrame, variant: str, ax=None):
    """Success curve of every seed of ``variant``, one line per seed."""
    ax = _ax(ax)
    for i, (seed, run) in enumerate(evals[evals["variant"] == variant].groupby("seed")):
        ax.plot(run["episode"], run["success_rate"], ls=SEED_STYLES[i % 5], marker=".", label=f"seed {seed}")
    ax.set(xlabel="training episode", ylabel="success rate", ylim=(-0.03, 1.03), title=variant)
    ax.legend(fontsize="small", loc="lower right")
    return ax


def plot_interval_curves(episodes: np.ndarray, points: dict, intervals: dict, ax=None, colors: Mapping | None = None):
    """IQM curves with their 95% interval bands, one per name (colours from ``colors`` or in order)."""
    ax = _ax(ax)
    colors = colors or variant_colors(list(points))
    for name, y in points.items():
        ax.plot(episodes, y, color=colors[name], label=name)
        ax.fill_between(episodes, intervals[name][0], intervals[name][1], color=colors[name], alpha=0.2)
    ax.set(xlabel="training episode", ylabel="IQM success rate (95% CI)", ylim=(-0.03, 1.03))
    ax.legend()
    return ax


def plot_final_comparison(points: dict, intervals: dict, ax=None):
    """Final-success IQM and mean per name as points with 95% interval bars."""
    ax = _ax(ax)
    names = list(points)
    for j, (metric, marker) in enumerate((("IQM", "o"), ("mean", "s"))):
        y = np.arange(len(names)) + (j - 0.5) * 0.2
        x = np.array([points[n][j] for n in names])
        lo = np.array([intervals[n][0, j] for n in names])
        hi = np.array([intervals[n][1, j] for n in names])
        ax.errorbar(x, y, xerr=[x - lo, hi - x], fmt=marker, capsize=3, label=metric)
    ax.set_yticks(np.arange(len(names)), names)
    ax.set(xlabel="final success rate (95% CI)", xlim=(-0.03, 1.03))
    ax.legend(loc="lower left", fontsize="small")
    return ax


# the figures registered by their own modules (imported last: they draw with the helpers above)
from study.analysis import mechanism_figures  # noqa: E402, F401
