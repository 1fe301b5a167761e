"""Every plot of the study: the report's figures and the train and ablation notebooks' plots.

Plot functions (``*_ax`` and the notebooks' ``plot_*``) take computed tables and an ``ax``, draw, and return the
axes; they compute nothing (rolling means, intervals and score matrices come from :mod:`study.analysis.stats`,
:mod:`study.analysis.analyze` and the other analysis modules). The ``fig_*`` functions lay several of them out
as one figure of the report. The backend is the caller's (the report's entry points select Agg); :func:`style`
holds the report's font sizes.

Colours are fixed per variant across every figure (:func:`variant_colors`, in the design's order, no two variants
of one factor alike; core near black); seeds within a variant are told apart by line style and marker. A panel
holds at most about six variants in their own colours: where a figure would put more in one panel it splits into
small multiples (one panel per factor: :func:`curve_panels`) or draws the variants its question does not name in
grey (:func:`study.analysis.plotkit.panel_colors`); a figure of one row per variant (labelled on its axis) marks
each row by the screen's verdict against core (:data:`SCREEN_STYLES`) and draws core's level as a reference line.
Every figure lays itself out so that no two texts overlap and none reaches past its edge
(:func:`study.analysis.plotkit.figure`). :func:`save` writes PNG (for the Markdown) and PDF.
"""

from __future__ import annotations

import math
import textwrap
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from functools import cached_property
from pathlib import Path

import matplotlib.lines
import matplotlib.patches
import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from study import design as design_mod
from study import schema
from study.analysis import judge, mechanism_figures
from study.analysis import mechanism as mech
from study.analysis.analyze import SMOOTH, Results
from study.analysis.load import StageData, StudyData
from study.analysis.oscillation import DROP, PRIMARY_SEGMENT
from study.analysis.plotkit import (  # noqa: F401  (the notebooks and tests draw with them)
    BASE_COLOR,
    CONTEXT_COLOR,
    DPI,
    PALETTE,
    RC,
    WIDTH,
    figure,
    is_grey,
    log_ticks,
    outside_legend,
    panel_colors,
    save,
    small_multiples,
    style,
)
from study.analysis.stats import THRESHOLD

SEED_STYLES = ("-", "--", "-.", ":", (0, (3, 1, 1, 1, 1, 1)))
SEED_MARKERS = ("o", "s", "^", "D", "v")
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*", "h", "<", ">", "p", "8", "d")
VERDICT_COLORS = {
    judge.SUPPORTED: "#117733",
    judge.REVERSED: "#AA4499",
    judge.EQUIVALENT: "#0077BB",
    f"{judge.EQUIVALENT} (post hoc)": "#33BBEE",
    judge.NO_INFORMATION: "#DDCC77",
    judge.INCONCLUSIVE: "#555555",
    judge.UNTESTED: "#EE7733",
}
"""A hypothesis verdict's colour says how the test came out, not whether it is good: a reversed effect is as clear
as a supported one. One grey only (inconclusive, dark); untested is orange, not a second grey."""
VERDICT_MARKERS = {
    judge.SUPPORTED: "D",
    judge.REVERSED: "s",
    judge.EQUIVALENT: "h",
    f"{judge.EQUIVALENT} (post hoc)": "p",
    judge.NO_INFORMATION: "P",
    judge.INCONCLUSIVE: "o",
    judge.UNTESTED: "X",
}
"""Each hypothesis verdict's marker: a verdict is told apart by its shape as well as its colour."""
MDE_STYLE = {"facecolor": "white", "edgecolor": "#999999", "hatch": "////", "lw": 0}
"""The minimum-detectable-effect band of the hypotheses figure: hatched, unlike any verdict's solid colour."""
SCREEN_STYLES: dict[str, tuple[str, str, str]] = {
    judge.REMOVES: ("#0077BB", "D", "removes it (lower than core, mean under the equivalence margin)"),
    judge.REDUCES: ("#33BBEE", "v", "reduces it (lower than core, mean at or over the margin)"),
    judge.WORSENS: ("#CC3311", "^", "worsens it (higher than core)"),
    judge.NOT_AFTER_CORRECTION: ("#DDAA33", "s", "p < 0.05, not after the correction"),
    judge.NO_DIFFERENCE: ("#888888", "o", "no significant difference"),
    judge.NOT_MEASURED: ("#BBBBBB", "X", "not measured (fewer than two converged runs)"),
}
"""The screen's verdicts (``screen`` table, ``verdict`` column, primary segment) -> (colour, marker, what the
legend says): how each variant's short-term risk compares with core's."""
BASELINE_STYLE = (BASE_COLOR, "p", "core (the baseline)")
"""The baseline's row in the figures marked by the screen's verdict."""
NEUTRAL_COLOR = "#555555"
"""The rows of a per-variant dot plot whose question is not the oscillation (final success): one dark grey."""
SUCCESS_COLOR, FAILURE_COLOR = "#117733", "#CC3311"
DROP_COLOR = "#CC3311"
NO_DROP_COLOR = "#0077BB"
"""The evaluations without a drop in the event-aligned figures: blue against the drops' red, whatever the variant."""


def variant_colors(
    variants: Sequence[str], groups: Sequence[Sequence[str]] = (), base: str | None = design_mod.BASE_VARIANT
) -> dict[str, str]:
    """One colour per variant, in the order of ``variants`` (the design's), the same in every figure: ``base``
    :data:`BASE_COLOR`, the others :data:`PALETTE` in turn; a variant that would take the colour of a variant it
    shares a group of ``groups`` with (the panels of a factor, a dose family, a factorial) takes the next palette
    colour none of them has, so that the variants of one factor always differ."""
    out: dict[str, str] = {}
    k = 0
    for v in variants:
        if v == base:
            out[v] = BASE_COLOR
            continue
        taken = {out[u] for g in groups if v in g for u in g if u in out}
        order = [PALETTE[(k + j) % len(PALETTE)] for j in range(len(PALETTE))]
        out[v] = next((c for c in order if c not in taken), order[0])
        k += 1
    return out


def colour_groups(design: design_mod.Design, variants: Sequence[str]) -> list[list[str]]:
    """The groups of variants that share a panel (:func:`variant_colors`): the panels of the curves figure over
    every variant, the dose families and the declared factorials of ``design``."""
    impl = getattr(design, "implementation", None)
    groups = [shown for _, shown in curve_panels(design.comparisons, variants, variants, impl)]
    groups += [list(f.variants) for f in getattr(design, "dose_families", ())]
    groups += [list(f.variants) for f in getattr(design, "declared_factorials", ())]
    return groups


def screen_verdicts(screen: pd.DataFrame | None, segment: str = PRIMARY_SEGMENT) -> dict[str, str]:
    """Variant -> its verdict in the screen table (``verdict`` column) on ``segment``: a look-up, no test."""
    if screen is None or screen.empty or "verdict" not in screen.columns:
        return {}
    d = screen[screen["segment"] == segment]
    return {str(v): str(x) for v, x in zip(d["variant"], d["verdict"], strict=True)}


def verdict_styles(
    variants: Sequence[str], verdicts: Mapping[str, str], base: str = design_mod.BASE_VARIANT
) -> tuple[dict[str, str], dict[str, str]]:
    """Per variant the colour and the marker of its screen verdict (:data:`SCREEN_STYLES`; ``base``:
    :data:`BASELINE_STYLE`; a variant the screen has no row for: as not measured)."""
    colors, markers = {}, {}
    for v in variants:
        style_ = BASELINE_STYLE if v == base else SCREEN_STYLES.get(verdicts.get(v, ""), None)
        c, m, _ = style_ or SCREEN_STYLES[judge.NOT_MEASURED]
        colors[v], markers[v] = c, m
    return colors, markers


def verdict_handles(
    variants: Sequence[str], verdicts: Mapping[str, str], base: str = design_mod.BASE_VARIANT
) -> list[plt.Line2D]:
    """Legend handles for the verdicts that ``variants`` have (in :data:`SCREEN_STYLES` order), the baseline
    first."""
    present = {verdicts.get(v, judge.NOT_MEASURED) for v in variants if v != base}
    styles = [BASELINE_STYLE] if base in variants else []
    styles += [SCREEN_STYLES[k] for k in SCREEN_STYLES if k in present]
    return [plt.Line2D([], [], color=c, marker=m, mec="k", ls="none", ms=7, label=label) for c, m, label in styles]


def table_value(table: pd.DataFrame | None, **where: object) -> float:
    """The ``value`` of the first row of ``table`` whose columns equal ``where`` (NaN when there is none): the
    look-up of a computed number (core's level for a reference line), no statistic."""
    if table is None or table.empty:
        return math.nan
    mask = np.ones(len(table), bool)
    for col, want in where.items():
        mask &= (table[col] == want).to_numpy()
    rows = table.loc[mask, "value"]
    return float(rows.iloc[0]) if len(rows) else math.nan


def variant_markers(variants: Sequence[str]) -> dict[str, str]:
    """One marker per variant (the design's order), so that overlapping lines stay distinguishable in grey."""
    return {v: MARKERS[i % len(MARKERS)] for i, v in enumerate(variants)}


def no_data(ax, text: str):
    """Write ``text`` in the middle of an empty panel."""
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4", fontsize=10, wrap=True)
    return ax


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
        variants = list(self.data.design.variants)
        return variant_colors(variants, colour_groups(self.data.design, variants))

    @cached_property
    def verdicts(self) -> dict[str, str]:
        """Variant -> the screen's verdict against core on the primary segment (:func:`screen_verdicts`)."""
        return screen_verdicts(self.res.tables.get("screen"))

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


@register("answer")
def build_answer(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """The answer in one figure: the collection x objective cells with every run's short-term risk, beside every
    change against core by its screen verdict (drawn only when the design has the 2x2)."""
    md = mech.mechanism_design(f.data.design, f.res.margin)
    if md is None or md.factorial is None:  # the design has no collection x objective 2x2
        return
    o = f.res.tables["oscillation_per_run"]
    agg = f.res.tables["oscillation_aggregate"]
    yield "answer", fig_answer(o[o["segment"] == PRIMARY_SEGMENT], agg, md.factorial, f.verdicts, f.res.variants)


def fig_answer(
    runs: pd.DataFrame,
    agg: pd.DataFrame,
    factorial: design_mod.Factorial,
    verdicts: Mapping[str, str],
    variants: Sequence[str],
    base: str = design_mod.BASE_VARIANT,
) -> plt.Figure:
    """Left: the four cells of ``factorial`` (collection levels in two colours, objective levels side by side), each
    run's short-term risk over the common window as a dot (``runs``: the per-run table's primary segment) and the
    cell's mean as a bar (its row of ``agg``). Right: every variant's mean risk with its 95% interval (``agg``), in
    the colour and marker of its screen verdict (``verdicts``), core's level dashed. Nothing is computed here."""
    fig = figure(WIDTH, 4.6)
    left, right = fig.subplots(1, 2, width_ratios=(1, 1.6))
    risk = agg[(agg["segment"] == PRIMARY_SEGMENT) & (agg["metric"] == "short_term_risk")].set_index("variant")
    a_levels = list(dict.fromkeys(a for a, _ in factorial.cells))
    b_levels = list(dict.fromkeys(b for _, b in factorial.cells))
    colors = dict(zip(a_levels, (PALETTE[0], PALETTE[5]), strict=False))
    ticks, labels = [], []
    for j, b in enumerate(b_levels):
        for i, a in enumerate(a_levels):
            v = factorial.cells[(a, b)]
            x = j * 2.6 + i
            y = runs.loc[runs["variant"] == v, "short_term_risk"].to_numpy(float)
            y = y[np.isfinite(y)]
            jitter = np.linspace(-0.18, 0.18, len(y)) if len(y) > 1 else np.zeros(len(y))
            left.scatter(x + jitter, y, s=22, color=colors[a], alpha=0.8, zorder=3, label=a if j == 0 else None)
            if v in risk.index and math.isfinite(float(risk.loc[v, "value"])):
                left.hlines(float(risk.loc[v, "value"]), x - 0.32, x + 0.32, color=BASE_COLOR, lw=2, zorder=4)
            ticks.append(x)
            labels.append(f"{v}\n({len(y)} runs)")
    left.set_xticks(ticks, labels, rotation=30, ha="right", fontsize=8.5)
    for j, b in enumerate(b_levels):
        left.text(
            j * 2.6 + 0.5, 1.02, f"objective: {b}", transform=left.get_xaxis_transform(), ha="center", fontsize=8.5
        )
    left.set_ylabel("short-term risk, common window")
    left.set_ylim(-0.03, max(0.75, float(np.nanmax(runs["short_term_risk"].to_numpy(float), initial=0)) + 0.05))
    left.legend(title="collection", fontsize=8, title_fontsize=8.5, loc="upper right", frameon=False)
    shown = [v for v in variants if v in risk.index and math.isfinite(float(risk.loc[v, "value"]))]
    order = sorted(shown, key=lambda v: float(risk.loc[v, "value"]))
    for k, v in enumerate(order):
        r = risk.loc[v]
        color, marker, _ = SCREEN_STYLES.get(verdicts.get(v, ""), (BASE_COLOR, "o", ""))
        if v == base:
            color, marker = BASE_COLOR, "o"
        lo, hi = float(r["ci_low"]), float(r["ci_high"])
        val = float(r["value"])
        err = [[val - lo], [hi - val]] if math.isfinite(lo) and math.isfinite(hi) else None
        right.errorbar([val], [k], xerr=err, fmt=marker, color=color, capsize=2, ms=5)
    right.set_yticks(range(len(order)), order, fontsize=7.5)
    if base in risk.index:
        right.axvline(float(risk.loc[base, "value"]), color=BASE_COLOR, ls="--", lw=1)
    right.set_xlabel("short-term risk, mean [95% CI] (dashed: core)")
    handles = [
        matplotlib.lines.Line2D([], [], color=c, marker=m, ls="", label=text)
        for key, (c, m, text) in SCREEN_STYLES.items()
        if key in {verdicts.get(v) for v in order}
    ]
    outside_legend(fig, handles, "lower center", ncols=2, fontsize=8)
    return fig


@register("summary")
def build_summary(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    fp = f.res.tables["final_performance"]
    yield (
        "summary",
        fig_summary(
            fp[fp["metric"] == "last5"],
            f.res.tables["oscillation_aggregate"],
            f.res.variants,
            f.verdicts,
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
    colors: Mapping[str, str] | None = None,
) -> plt.Figure:
    """The success curves as small multiples: one panel per ``(title, variants)`` of ``panels`` (the factor it
    varies and the variants that vary it, the baseline first), IQM over seeds with a shaded pointwise 95% interval,
    the same axes in every panel, y from ``y_low`` (where the oscillation is), each panel's legend beside it (the
    layout makes room for its longest name).

    ``curve_df``: the ``curves`` table (variant, episode, iqm, ci_low, ci_high, n_runs); ``left_out``: the
    variants off the scale, named in the title; ``colors``: the fixed colour of each variant (None: a colour per
    place in the panel)."""
    fig, axes = small_multiples(len(panels), ncols, 2.6, 1.1 * WIDTH, 1.0, sharex=True, sharey=True)
    x_max = float(curve_df["episode"].max()) if len(curve_df) else 1.0
    for i, (ax, (title, variants)) in enumerate(zip(axes, panels, strict=False)):
        c = i % ncols
        panel_curves_ax(ax, curve_df, variants, threshold, window, colors)
        ax.set_title(title, fontsize=11, loc="left")
        ax.set_ylim(y_low, 1.015)
        ax.set_xlim(0, x_max)
        ax.set_ylabel("IQM success" if c == 0 else "")
        ax.tick_params(labelleft=c == 0)  # the same y axis in every panel: labelled on the left only
        ax.set_xlabel("Training episode" if i + ncols >= len(panels) else "")
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), frameon=False, fontsize=10, handlelength=2.2)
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
    comparisons: Sequence[design_mod.Comparison],
    variants: Sequence[str],
    learners: Sequence[str],
    implementation: design_mod.Implementation | None = None,
) -> list[tuple[str, list[str]]]:
    """The panels of the curves figure: ``(title, variants)``, core first in each, the others in the design's order.

    One panel per question of the comparisons (the factor a hypothesis names: every variant and baseline of its
    comparisons), one for the other ``implementation`` when it has runs, and one for the variants in no comparison; a
    panel whose variants all appear in another panel joins it (its title too). Only ``learners`` are drawn."""
    groups: dict[str, tuple[list[str], set[str]]] = {}
    for c in comparisons:
        titles, members = groups.setdefault(c.question, ([], set()))
        if c.hypothesis not in titles:
            titles.append(c.hypothesis)
        members.update(c.variants)
    if implementation is not None and implementation.variant in variants:
        impl_members = {implementation.variant, *implementation.baselines} & set(variants)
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
    panels = curve_panels(f.data.design.comparisons, v, learn, f.data.design.implementation)
    yield (
        "curves",
        fig_curve_panels(
            c,
            panels,
            THRESHOLD,
            f.res.window,
            _window_low(c, learn, f.res.window),
            [x for x in v if x not in learn],
            colors=f.colors,
        ),
    )


PANEL_BASE_COLOR = BASE_COLOR
PANEL_COLORS = ("#0077BB", "#EE7733", "#009988", "#CC3311", "#AA3377", "#DDAA33")
"""The variants of one small-multiple panel after its baseline (black) when no fixed colours are given: Paul Tol's
vibrant scheme, far apart, no grey."""
PANEL_STYLES = ("-", "--", "-.", (0, (1, 1)), (0, (5, 1, 1, 1)), (0, (3, 1)))


def panel_curves_ax(
    ax,
    curve_df: pd.DataFrame,
    variants: Sequence[str],
    threshold: float,
    window: tuple[int, int],
    colors: Mapping[str, str] | None = None,
):
    """One panel of :func:`fig_curve_panels`: the first variant (the baseline) black and solid, the others in
    their fixed ``colors`` (:func:`study.analysis.plotkit.panel_colors`: no two alike; None: a colour per place)
    and line styles that differ within the panel; the common window shaded, the threshold dotted."""
    ax.axvspan(window[0], window[1], color="0.94", zorder=0, lw=0)
    ax.axhline(threshold, color="0.45", lw=0.9, ls=":", zorder=1)
    fixed = panel_colors(variants, colors, base=variants[0]) if colors is not None and len(variants) else {}
    for k, v in enumerate(variants):
        c = curve_df[curve_df["variant"] == v].sort_values("episode")
        if c.empty:
            continue
        color = fixed.get(v) or (PANEL_BASE_COLOR if k == 0 else PANEL_COLORS[(k - 1) % len(PANEL_COLORS)])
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
    base: str = design_mod.BASE_VARIANT,
) -> plt.Figure:
    """IQM, mean, median and optimality gap of final success, zoomed to where the variants differ (``xlims``
    per aggregate), one row per variant (labelled on the axis), core's level dashed (its row of the table);
    ``left_out`` names the variants off that scale."""
    fig = figure(WIDTH, 0.42 * len(variants) + 2.1)
    axes = fig.subplots(1, len(FINAL_NAMES), sharey=True)
    for ax, (agg, title) in zip(axes, FINAL_NAMES.items(), strict=True):
        final_ax(ax, final_df, agg, variants, colors, markers)
        reference_line(ax, table_value(final_df, variant=base, metric="last5", aggregate=agg))
        ax.set_title(title)
        ax.set_xlim(*xlims[agg])
        ax.xaxis.set_major_locator(plt.MaxNLocator(nbins=3))
    axes[0].set_yticklabels(list(variants))
    note = f" ({', '.join(left_out)}: below the scale, see the table)" if left_out else ""
    fig.suptitle(f"Final success rate (mean of the last five evaluations), 95% CI over seeds{note}", fontsize=11)
    fig.supxlabel("Success rate (optimality gap: 1 - mean of min(score, 1)); dashed: core's level", fontsize=10)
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
    neutral = {x: BASE_COLOR if x == design_mod.BASE_VARIANT else NEUTRAL_COLOR for x in v}
    left_out = [x for x in v if x not in shown]
    yield "final_performance", fig_final(fp, shown, left_out, neutral, dict.fromkeys(v, "o"), xlims)


def profiles_ax(ax, profiles_: Mapping, cis: Mapping, taus: np.ndarray, variants: Sequence[str], colors: Mapping):
    """The performance profiles of ``variants`` (the first, the baseline, black and solid) with their 95% bands,
    in line styles that differ within the panel."""
    styles = ("-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1)), (0, (1, 1)))
    for k, v in enumerate(variants):
        if v not in profiles_:
            continue
        p = np.asarray(profiles_[v], float)
        if v in cis:
            band = _band(cis[v][0], cis[v][1], p)
            ax.fill_between(taus, band[0], band[1], color=colors[v], alpha=0.13, lw=0)
        ax.plot(taus, p, color=colors[v], ls=styles[k % len(styles)], lw=2, label=v, zorder=3 + k)
    ax.grid(True, alpha=0.25)
    return ax


def fig_profiles(
    profiles_: Mapping,
    cis: Mapping,
    taus: np.ndarray,
    colors: Mapping,
    zoom_from: float,
    panels: Sequence[tuple[str, Sequence[str]]] | None = None,
    ncols: int = 2,
) -> plt.Figure:
    """Performance profiles of final success (rliable's, computed by the analysis) with 95% bands, as small
    multiples: one panel per ``(title, variants)`` of ``panels`` (the factors of the curves figure, the baseline
    first and black; None: one panel of every variant), from ``zoom_from`` to 1, each panel's legend beside it."""
    panels = list(panels) if panels is not None else [("all variants", list(profiles_))]
    fig, axes = small_multiples(len(panels), ncols, 2.5, 1.1 * WIDTH, 1.0, sharex=True, sharey=True)
    sel = taus >= zoom_from
    for i, (ax, (title, variants)) in enumerate(zip(axes, panels, strict=False)):
        shown = [v for v in variants if v in profiles_]
        pc = panel_colors(shown, colors, base=shown[0] if shown else None)
        profiles_ax(
            ax,
            {v: profiles_[v][sel] for v in shown},
            {v: cis[v][:, sel] for v in shown if v in cis},
            taus[sel],
            shown,
            pc,
        )
        ax.set_title(title, fontsize=11, loc="left")
        ax.set_xlim(zoom_from, 1.0)
        ax.set_ylim(-0.03, 1.03)
        ax.set_ylabel(r"runs with score > $\tau$" if i % ncols == 0 else "")
        ax.tick_params(labelleft=i % ncols == 0)
        ax.set_xlabel(r"final success rate $\tau$" if i + ncols >= len(panels) else "")
        ax.legend(loc="center left", bbox_to_anchor=(1.02, 0.5), frameon=False, fontsize=10, handlelength=2.2)
    zoom = f", from {zoom_from:g}" if zoom_from > 0 else ""
    fig.suptitle(
        "Score distributions over runs (performance profiles of the final success rate, the mean of the last five "
        f"evaluations{zoom}),\nby factor: the fraction of runs above each score, shaded 95% CI",
        fontsize=11,
        x=0.02,
        ha="left",
    )
    return fig


@register("performance_profiles")
def build_profiles(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    res = f.res
    taus = np.asarray(res.tables["performance_profiles"]["tau"].unique())
    drops = [float(taus[np.argmax(res.profiles[x] < 1)]) for x in f.learn if (res.profiles[x] < 1).any()]
    zoom_from = max(0.0, math.floor((min(drops, default=0.0) - 0.05) * 20) / 20)
    have = [v for v in res.variants if v in res.profiles]
    panels = curve_panels(f.data.design.comparisons, have, have, f.data.design.implementation)
    yield "performance_profiles", fig_profiles(res.profiles, res.profile_cis, taus, f.colors, zoom_from, panels)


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
    """Probability of improvement over the baseline, one row per variant (labelled on the axis)."""
    fig = figure(WIDTH, 0.5 * max(len(poi), 1) + 1.4)
    ax = fig.subplots()
    improvement_ax(ax, poi, colors)
    ax.set_title("Probability of improvement over core (final success, mean of the last five evaluations)")
    return fig


@register("probability_of_improvement")
def build_improvement(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    poi = f.res.tables["probability_of_improvement"]
    if len(poi):
        neutral = {v: NEUTRAL_COLOR for v in poi["variant"]}  # one row per variant, named on its axis
        yield "probability_of_improvement", fig_improvement(poi, neutral)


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
            ax.text(0.02, y, "not measured", transform=ax.get_yaxis_transform(), va="center", color="0.4", fontsize=8.5)
    ax.set_yticks(range(n)[::-1])
    ax.set_ylim(-0.7, n - 0.3)
    ax.grid(True, axis="x", alpha=0.3)
    return ax


def fig_oscillation(
    agg: pd.DataFrame,
    variants: Sequence[str],
    verdicts: Mapping[str, str],
    window: tuple[int, int],
    threshold: float = THRESHOLD,
    base: str = design_mod.BASE_VARIANT,
) -> plt.Figure:
    """The verdict metrics per variant, mean over runs with 95% intervals, on both windows: each row in the colour
    and marker of its screen verdict against core (``verdicts``, on the short-term risk), a dashed line at core's
    level of each metric on the common window (its row of the table)."""
    fig = figure(WIDTH * 1.15, 0.45 * len(variants) + 3.0)
    axes = fig.subplots(1, len(OSC_PANELS), sharey=True)
    colors, markers = verdict_styles(variants, verdicts, base)
    for ax, (metric, (title, unit)) in zip(axes, OSC_PANELS.items(), strict=True):
        oscillation_ax(ax, agg, metric, variants, colors, markers)
        reference_line(ax, table_value(agg, variant=base, segment="window", metric=metric))
        ax.set_title(title)
        ax.set_xlabel(unit, fontsize=9.5)
        ax.xaxis.set_major_locator(plt.MaxNLocator(nbins=4))
    axes[0].set_yticklabels(list(variants))
    fig.suptitle("Oscillation after convergence: mean over runs, bar = 95% CI")
    outside_legend(
        fig,
        verdict_handles(variants, verdicts, base) + segment_handles(window, threshold),
        ncol=2,
        fontsize=9.5,
        title=f"Colour and marker: the screen's verdict on the short-term risk against core's (episodes "
        f"{window[0]}-{window[1]}, corrected over the screen)",
        title_fontsize=9.5,
    )
    return fig


@register("oscillation")
def build_oscillation(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    agg = f.res.tables["oscillation_aggregate"]
    yield "oscillation", fig_oscillation(agg, f.res.variants, f.verdicts, f.res.window)


def noise_floor_ax(ax, points: pd.DataFrame, variants: Sequence[str], colors: Mapping, markers: Mapping, floor: float):
    """Observed SD of success over the window against the binomial SD, one point per run, log-log with equal
    aspect; runs with no variation at all sit on the axes' floor ``floor``. ``colors``, ``markers``: per variant
    (the report's figure: its screen verdict's, :func:`verdict_styles`); a point is labelled with its variant only
    where its colour is the variant's own (not shared with another variant of the panel)."""
    for v in variants:
        d = points[points["variant"] == v]
        if d.empty:
            continue
        x = np.maximum(d["noise_sd"].to_numpy(float), floor)
        y = np.maximum(d["observed_sd"].to_numpy(float), floor)
        f = d["flagged"].to_numpy(bool)
        own = sum(colors[u] == colors[v] for u in variants) == 1
        ax.scatter(
            x[f], y[f], color=colors[v], marker=markers[v], s=45, edgecolor="k", zorder=3, label=v if own else "_"
        )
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


def fig_noise_floor(
    points: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping,
    markers: Mapping,
    floor: float,
    verdicts: Mapping[str, str] | None = None,
    base: str = design_mod.BASE_VARIANT,
):
    """The noise-floor figure: filled markers for runs flagged as oscillating beyond noise. With ``verdicts``
    (variant -> the screen's verdict) each run is in its variant's verdict style (:data:`SCREEN_STYLES`) and the
    legend says what each style means; without, in ``colors`` and ``markers`` with one legend entry per variant."""
    fig = figure(WIDTH, 5.4)
    ax = fig.subplots()
    if points.empty:
        ax.axis("off")
        no_data(ax, "no run converged by the window")
        return fig
    if verdicts is not None:
        colors, markers = verdict_styles(variants, verdicts, base)
    noise_floor_ax(ax, points, variants, colors, markers, floor)
    handles, labels = ax.get_legend_handles_labels()
    if verdicts is not None:  # one entry per verdict, none per variant
        shown = [v for v in variants if v in set(points["variant"])]
        kept = [(h, lb) for h, lb in zip(handles, labels, strict=True) if lb not in set(variants)]
        vh = verdict_handles(shown, verdicts, base)
        handles = vh + [h for h, _ in kept]
        labels = [h.get_label() for h in vh] + [lb for _, lb in kept]
    handles.append(plt.Line2D([], [], color="0.3", marker="o", mec="k", ls="none", label="filled: beyond noise"))
    labels.append("filled: beyond noise (p < 0.05 and >= 5 points)")
    ax.legend(handles, labels, frameon=False, fontsize=9, loc="upper left", bbox_to_anchor=(1.03, 1.0))
    fig.suptitle(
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
    yield "noise_floor", fig_noise_floor(pts, f.res.variants, f.colors, f.markers, floor, f.verdicts)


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
        own = sum(colors[u] == colors[v] for u in variants) == 1
        z = 2 if colors[v] == CONTEXT_COLOR else 3  # the named variants over the grey context
        ax.scatter(
            d["fresh_success_rate"],
            d["gap"],
            color=colors[v],
            marker=markers[v],
            s=40,
            edgecolor="k",
            label=v if own else "_",
            zorder=z,
        )
    ax.set_xlabel("success on fresh goals (the policy's success over the goal distribution)")
    ax.set_ylabel("success on the 100 fixed goals - on fresh goals")
    return ax


def fig_fresh_goals(
    gaps: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping,
    markers: Mapping,
    context: tuple[str, str, str] | None = None,
) -> plt.Figure:
    """The fresh-goal re-evaluation: one point per final actor; the legend beside the panel. ``context``: (label,
    colour, marker) of one legend entry for the variants drawn alike (in grey), which get no entry each."""
    fig = figure(WIDTH, 5.0)
    ax = fig.subplots()
    fresh_goals_ax(ax, gaps, variants, colors, markers)
    if context is not None:
        ax.scatter([], [], color=context[1], marker=context[2], edgecolor="k", s=40, label=context[0])
    ax.legend(frameon=False, fontsize=9, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title("The fixed test goals as a sample of the goal distribution:\nfinal actors on fresh goals")
    return fig


@register("fresh_goals")
def build_fresh_goals(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    gaps = f.res.tables["fresh_goals"]
    if len(gaps):
        base = design_mod.BASE_VARIANT
        v = f.res.variants
        # every final actor in grey, core's black: the question is the goal sample, not the variants
        colors = {x: BASE_COLOR if x == base else CONTEXT_COLOR for x in v}
        markers = {x: "o" if x == base else "s" for x in v}
        context = ("the other variants", CONTEXT_COLOR, "s")
        yield "fresh_goals", fig_fresh_goals(gaps, v, colors, markers, context)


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


def verdict_style(verdict: str) -> tuple[str, str]:
    """The colour and marker of a hypothesis verdict (:data:`VERDICT_COLORS`, :data:`VERDICT_MARKERS`; a verdict
    not listed there: inconclusive's)."""
    return (
        VERDICT_COLORS.get(verdict, VERDICT_COLORS[judge.INCONCLUSIVE]),
        VERDICT_MARKERS.get(verdict, VERDICT_MARKERS[judge.INCONCLUSIVE]),
    )


def comparisons_ax(ax, rows: pd.DataFrame):
    """One row per comparison (variant - baseline of the primary metric): the 95% interval and the point in the
    verdict's colour and marker, the minimum detectable effect as a hatched band around 0 (:data:`MDE_STYLE`), and
    the predicted sign as an arrow on the side the hypothesis expects."""
    n = len(rows)
    for i, (_, r) in enumerate(rows.iterrows()):
        y = n - 1 - i
        c, m = verdict_style(str(r["verdict"]))
        if np.isfinite(r["mde"]):
            ax.fill_betweenx([y - 0.32, y + 0.32], -r["mde"], r["mde"], zorder=0, **MDE_STYLE)
        if np.isfinite(r["ci_low"]):
            ax.plot([r["ci_low"], r["ci_high"]], [y, y], color=c, lw=5, alpha=0.85, solid_capstyle="butt", zorder=2)
        if np.isfinite(r["difference"]):
            ax.plot(r["difference"], y, m, color=c, mec="k", ms=8, zorder=3)
        arrow = {"higher": "\u2192 > 0", "lower": "< 0 \u2190", "two-sided": "\u2260 0"}[r["predicted"]]
        ax.text(1.01, y, arrow, transform=ax.get_yaxis_transform(), va="center", fontsize=9, color="0.25")
    ax.axvline(0, color="0.3", lw=0.8)
    ax.set_yticks(range(n)[::-1])
    ax.set_ylim(-0.7, n - 0.3)
    return ax


def comparison_handles(verdicts: Sequence[str]) -> list:
    """Legend handles for the hypothesis verdicts among ``verdicts`` (in :data:`VERDICT_COLORS` order, each its
    colour and marker) and for the hatched minimum-detectable-effect band."""
    present = set(verdicts)
    handles: list = [
        plt.Line2D([], [], color=c, lw=5, marker=VERDICT_MARKERS[v], mec="k", ms=8, label=v)
        for v, c in VERDICT_COLORS.items()
        if v in present
    ]
    handles.append(matplotlib.patches.Patch(label="\u00b1 minimum detectable effect", **MDE_STYLE))
    return handles


def fig_comparisons(rows: pd.DataFrame, labels: Sequence[str], metric_label: str) -> plt.Figure:
    """The tested comparisons (primary metric): one row each, coloured and marked by verdict."""
    fig = figure(WIDTH, 0.62 * max(len(rows), 1) + 2.6)
    ax = fig.subplots()
    if rows.empty:
        ax.axis("off")
        no_data(ax, "no comparison of this study has both of its variants yet")
        return fig
    comparisons_ax(ax, rows)
    ax.set_yticklabels(labels, fontsize=9.5)
    ax.set_xlabel(f"variant - baseline, {metric_label}\n(mean over runs, 95% CI)")
    ax.set_title("prediction", loc="right", fontsize=9, color="0.25")
    fig.suptitle("The hypotheses' comparisons: difference of post-convergence oscillation, by verdict")
    outside_legend(fig, comparison_handles(list(rows["verdict"].astype(str))), ncol=3, title="verdict")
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
    Returns ``(fig, axes (rows, PANEL_COLUMNS))``; the figure lays itself out (:func:`figure`), so a legend goes
    outside the panels with :func:`outside_legend`."""
    rows = max(1, math.ceil(n / PANEL_COLUMNS))
    fig = figure(width, row_height * rows + 0.9)
    axes = fig.subplots(rows, PANEL_COLUMNS, squeeze=False, **kwargs)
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
    handles, _ = axes.flat[0].get_legend_handles_labels()
    outside_legend(fig, handles, ncol=2)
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


def training_ax(
    ax,
    series: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping,
    scale: str,
    labels: Mapping[str, str] | None = None,
    base: str | None = None,
):
    """One diagnostic: the mean over seeds per variant and the band between the lowest and the highest seed.
    ``labels``: each variant's legend label (a variant whose label repeats an earlier one gets none: the variants
    of one verdict share an entry); None: its name. ``base``: drawn last, thicker, over the others."""
    seen: set[str] = set()
    order = [v for v in variants if v != base] + ([base] if base in variants else [])
    for v in order:
        d = series[series["variant"] == v].sort_values("episode")
        if d.empty:
            continue
        label = v if labels is None else labels.get(v, v)
        shown = label if label not in seen else "_"
        seen.add(label)
        lw, alpha = (2.0, 0.15) if v == base else (1.3, 0.15 if labels is None else 0.07)
        ax.plot(d["episode"], d["mean"], color=colors[v], lw=lw, label=shown, zorder=4 if v == base else 3)
        ax.fill_between(d["episode"], d["low"], d["high"], color=colors[v], alpha=alpha, lw=0)
    if scale == "log":
        ax.set_yscale("log")
    return ax


def fig_training(
    series: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping,
    smooth: int,
    verdicts: Mapping[str, str] | None = None,
    base: str = design_mod.BASE_VARIANT,
) -> plt.Figure:
    """Training diagnostics per variant, one panel per diagnostic. With ``verdicts`` (variant -> the screen's
    verdict) every variant is drawn in its verdict's colour (:data:`SCREEN_STYLES`; core black, over the others)
    and the legend names the verdicts, so that a panel of many variants shows which training goes with removing
    the oscillation; without, in ``colors`` with one entry per variant."""
    panels = train_panels()
    fig, axes = panel_grid(len(panels), WIDTH, 3.1, sharex=True)
    labels = None
    if verdicts is not None:
        colors, _ = verdict_styles(variants, verdicts, base)
        labels = {
            v: (
                BASELINE_STYLE
                if v == base
                else SCREEN_STYLES.get(verdicts.get(v, ""), SCREEN_STYLES[judge.NOT_MEASURED])
            )[2]
            for v in variants
        }
    for ax, (col, (title, scale)) in zip(axes.flat, panels.items(), strict=False):
        training_ax(ax, series[series["diagnostic"] == col], variants, colors, scale, labels, base)
        ax.set_title(title, fontsize=10)
        ax.tick_params(labelsize=9)
    for ax in bottom_axes(axes, len(panels)):
        ax.set_xlabel("Training episode")
    handles, names = axes.flat[0].get_legend_handles_labels()
    if labels is not None:  # the verdicts in the screen's order, core first
        rank = [BASELINE_STYLE[2]] + [st[2] for st in SCREEN_STYLES.values()]
        pairs = sorted(zip(handles, names, strict=True), key=lambda hn: rank.index(hn[1]) if hn[1] in rank else 99)
        handles = [h for h, _ in pairs]
    outside_legend(
        fig,
        handles,
        ncol=2 if labels is not None else min(5, max(1, len(variants))),
        title="line colour: the variant's short-term risk against core's (the screen)" if labels is not None else None,
    )
    fig.suptitle(
        "Training diagnostics: mean over seeds (line) and the range of the seeds (band), rolling mean over "
        f"{smooth} episodes",
        fontsize=10.5,
    )
    return fig


@register("training")
def build_training(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    yield "training", fig_training(f.res.figure_data["training"], f.res.variants, f.colors, SMOOTH, f.verdicts)


# -- summary figure ---------------------------------------------------------------------------------------
def segment_handles(window: tuple[int, int], threshold: float) -> list[plt.Line2D]:
    """Legend handles for the two windows of the oscillation dot plots: filled = the common window, hollow = from
    the first evaluation at ``threshold``; and for core's level (the dashed reference line)."""
    return [
        plt.Line2D(
            [],
            [],
            color="0.45",
            marker="o",
            mec="k",
            ls="none",
            ms=7,
            label=f"filled: episodes {window[0]}-{window[1]}",
        ),
        plt.Line2D(
            [],
            [],
            color="0.45",
            marker="o",
            mfc="white",
            mec="k",
            ls="none",
            ms=7,
            label=f"hollow: from the first >= {threshold:g}",
        ),
        plt.Line2D([], [], color=BASE_COLOR, ls="--", lw=1.2, label="dashed: core's level"),
    ]


def reference_line(ax, value: float, label: str = "_core") -> None:
    """Core's level on a dot plot: a dashed vertical line at ``value`` (nothing when it is NaN)."""
    if np.isfinite(value):
        ax.axvline(value, color=BASE_COLOR, ls="--", lw=1.2, zorder=1, label=label)


def fig_summary(
    final_df: pd.DataFrame,
    agg: pd.DataFrame,
    variants: Sequence[str],
    verdicts: Mapping[str, str],
    threshold: float,
    window: tuple[int, int],
    base: str = design_mod.BASE_VARIANT,
) -> plt.Figure:
    """The summary's figure, one row per variant (labelled on the axis): final success (IQM of the last five
    evaluations, 95% CI; core black, the others dark grey) and the short-term risk on both windows (95% CI), each
    row in the colour and marker of its screen verdict against core (``verdicts``: variant -> the ``screen``
    table's ``verdict``); a dashed line at core's level in each panel (its row of the table); the legend below
    says what each style means."""
    fig = figure(WIDTH, 0.36 * len(variants) + 2.9)
    a, b = fig.subplots(1, 2, sharey=True)
    neutral = {v: BASE_COLOR if v == base else NEUTRAL_COLOR for v in variants}
    final_ax(a, final_df, "iqm", variants, neutral, dict.fromkeys(variants, "o"))
    reference_line(a, table_value(final_df, variant=base, metric="last5", aggregate="iqm"))
    a.set_yticklabels(list(variants))
    a.set_xlim(-0.02, 1.02)
    a.set_xlabel("final success rate, IQM over seeds")
    a.set_title("How well each variant learns", fontsize=11, loc="left")
    colors, markers = verdict_styles(variants, verdicts, base)
    oscillation_ax(b, agg, "short_term_risk", variants, colors, markers)
    reference_line(b, table_value(agg, variant=base, segment="window", metric="short_term_risk"))
    b.set_xlabel("short-term risk (mean of the worst 20% of falls)")
    b.set_title("How much it oscillates, and the screen's verdict", fontsize=11, loc="left")
    handles = verdict_handles(variants, verdicts, base) + segment_handles(window, threshold)
    outside_legend(
        fig,
        handles,
        ncol=2,
        fontsize=9.5,
        title=f"Colour and marker: the variant's short-term risk against core's (episodes {window[0]}-{window[1]}, "
        "corrected over the screen)",
        title_fontsize=9.5,
    )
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


@register("mechanism", draws=mechanism_figures.FIGURE_FILES)
def build_mechanism(f: FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """The mechanism section's figures of the report (:func:`study.analysis.mechanism_figures.build`)."""
    yield from mechanism_figures.build(f.res.tables, f.res.variants, f.colors, design_mod.BASE_VARIANT)
