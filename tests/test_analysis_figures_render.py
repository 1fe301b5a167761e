"""Every figure of the report renders from a small synthetic study at a size that reads in a code host's ~830 px
column, and no legend covers an axis label or a panel's data; no two texts of a figure overlap (tick labels,
annotations, legend texts, titles, axis labels against each other), none reaches past the figure's edge, is clipped
or lies on another panel (a legend entry cut by the next panel), and no two variants of one panel or legend share a
colour; the figures that hold many variants (the full design's 26, built from constructed tables) pass the same
checks, mark core's level and each variant's screen verdict, and give each hypothesis verdict its own style; the
curves figure has one panel per factor of the comparisons; the HTML rendering works offline, with alt text on every
image and the page titled by the report."""

import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.collections  # noqa: E402
import matplotlib.colors  # noqa: E402
import matplotlib.lines  # noqa: E402
import matplotlib.patches  # noqa: E402
import matplotlib.pyplot as plt  # noqa: E402
import matplotlib.text  # noqa: E402
import nbformat  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import synthetic as sy  # noqa: E402
from bs4 import BeautifulSoup  # noqa: E402
from PIL import Image  # noqa: E402

from study import design as design_mod  # noqa: E402
from study.analysis import figures  # noqa: E402
from study.analysis import mechanism_figures as mf  # noqa: E402
from study.analysis import report as rp  # noqa: E402
from study.analysis.analyze import analyze  # noqa: E402
from study.analysis.load import load_stage_outputs, load_study  # noqa: E402
from study.design import Comparison  # noqa: E402

COLUMN_PX = 830
"""The width a code host (GitHub) shows a README or Markdown image at."""
MIN_TEXT_PX = 8.0
"""The smallest text height (font size in pixels) a figure may have once scaled to that column."""
VARIANTS = ("core", "large_buffer", "future_k4", "fixed_alpha", "no_her")


def _overlap(a, b) -> bool:
    return a.x0 < b.x1 and b.x0 < a.x1 and a.y0 < b.y1 and b.y0 < a.y1


def _legends(fig: plt.Figure) -> list:
    return list(fig.legends) + [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]


def layout_problems(fig: plt.Figure) -> list[str]:
    """Every legend that overlaps an axis label, a tick label, a title or a panel that shows data (a legend in an
    axes of its own, turned off, is outside every panel)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    labels = [fig._suptitle, fig._supxlabel, fig._supylabel]
    panels = [ax for ax in fig.axes if ax.get_visible() and ax.axison]
    for ax in panels:
        labels += [ax.xaxis.label, ax.yaxis.label, ax.title, ax._left_title, ax._right_title]
        labels += [t.label1 for axis in (ax.xaxis, ax.yaxis) for t in axis._update_ticks()]  # the drawn ones
    labels = [t for t in labels if t is not None and t.get_visible() and t.get_text().strip()]
    out = []
    for legend in _legends(fig):
        box = legend.get_window_extent(r)
        out += [f"legend covers the label {t.get_text()!r}" for t in labels if _overlap(box, t.get_window_extent(r))]
        holder = legend.axes if legend in [ax.get_legend() for ax in fig.axes] else None
        out += [
            f"legend covers the panel {ax.get_title()!r}"
            for ax in panels
            if ax is not holder and ax.has_data() and _overlap(box, ax.get_window_extent(r))
        ]
        if holder is not None and holder.axison and holder.has_data() and _overlap(box, holder.get_window_extent(r)):
            out.append(f"legend inside the panel {holder.get_title()!r}")
    return out


TOLERANCE_PX = 0.5
"""How far (pixels at the figure's own dpi) two boxes may reach into each other before they overlap."""


def _within(inner, outer, tol: float = 1.0) -> bool:
    return (
        inner.x0 >= outer.x0 - tol
        and inner.x1 <= outer.x1 + tol
        and inner.y0 >= outer.y0 - tol
        and (inner.y1 <= outer.y1 + tol)
    )


def _all_axes(fig: plt.Figure) -> list:
    """Every visible axes of ``fig``, insets (``child_axes``) included."""
    out, todo = [], list(fig.axes)
    while todo:
        ax = todo.pop(0)
        if ax.get_visible() and ax not in out:
            out.append(ax)
            todo += list(ax.child_axes)
    return out


def _parents(fig: plt.Figure) -> dict:
    """Axes -> the axes it is an inset of."""
    return {id(child): ax for ax in _all_axes(fig) for child in ax.child_axes}


def figure_texts(fig: plt.Figure) -> list[tuple[matplotlib.text.Text, object]]:
    """Every text the figure draws, with the axes it belongs to (None: the figure's own): the figure's titles,
    labels, texts and legends; each visible axes' titles, texts and annotations, legend, axis labels, offset texts
    and the tick labels it draws (those inside the view limits). Empty and invisible texts are left out."""
    out: list[tuple[matplotlib.text.Text, object]] = []
    seen: set[int] = set()

    def add(t, owner) -> None:
        if t is not None and id(t) not in seen and t.get_visible() and t.get_text().strip():
            seen.add(id(t))
            out.append((t, owner))

    for t in (fig._suptitle, fig._supxlabel, fig._supylabel, *fig.texts):
        add(t, None)
    for legend in fig.legends:
        if legend.get_visible():
            for t in (legend.get_title(), *legend.get_texts()):
                add(t, None)
    for ax in _all_axes(fig):
        for t in (ax.title, ax._left_title, ax._right_title, *ax.texts):
            add(t, ax)
        legend = ax.get_legend()
        if legend is not None and legend.get_visible():
            for t in (legend.get_title(), *legend.get_texts()):
                add(t, ax)
        if not ax.axison:
            continue
        for axis in (ax.xaxis, ax.yaxis):
            if not axis.get_visible():
                continue
            add(axis.label, ax)
            add(axis.get_offset_text(), ax)
            for tick in axis._update_ticks():  # the ticks the axis draws: inside its view limits
                if tick.get_visible():
                    add(tick.label1, ax)
                    add(tick.label2, ax)
    return out


def text_problems(fig: plt.Figure) -> list[str]:
    """Every text of :func:`figure_texts` that overlaps another text (tick labels, annotations, legend texts,
    titles and axis labels against each other), reaches past the figure's edge, is clipped by its own clip box, or
    lies on a panel other than its own (where that panel would cover it or it would cover the panel: a legend
    entry cut by the next panel, a label over another panel's data)."""
    fig.canvas.draw()
    r = fig.canvas.get_renderer()
    texts = figure_texts(fig)
    boxes = [t.get_window_extent(r) for t, _ in texts]
    out = []
    arr = np.array([[b.x0, b.y0, b.x1, b.y1] for b in boxes]).reshape(-1, 4)
    tol = TOLERANCE_PX
    for i in range(len(texts)):
        hit = (
            (arr[i, 0] < arr[i + 1 :, 2] - tol)
            & (arr[i + 1 :, 0] < arr[i, 2] - tol)
            & (arr[i, 1] < arr[i + 1 :, 3] - tol)
            & (arr[i + 1 :, 1] < arr[i, 3] - tol)
        )
        for j in np.flatnonzero(hit) + i + 1:
            out.append(f"text {texts[i][0].get_text()!r} overlaps text {texts[j][0].get_text()!r}")
    edge = fig.bbox
    panels = [ax for ax in _all_axes(fig) if ax.axison and ax.patch.get_visible()]
    parents = _parents(fig)
    for (t, owner), box in zip(texts, boxes, strict=True):
        name = t.get_text()
        if not _within(box, edge):
            out.append(f"text {name!r} reaches past the figure's edge")
        clip = t.get_clip_box() if t.get_clip_on() else None
        if clip is not None and not _within(box, clip):
            out.append(f"text {name!r} is clipped by its clip box")
        ancestors = set()
        a = owner
        while a is not None:
            ancestors.add(id(a))
            a = parents.get(id(a))
        for ax in panels:
            if id(ax) not in ancestors and _overlap_strict(box, ax.bbox, tol):
                out.append(f"text {name!r} lies on the panel {ax.get_title() or ax.get_label()!r}")
    return out


def _overlap_strict(a, b, tol: float) -> bool:
    return a.x0 < b.x1 - tol and b.x0 < a.x1 - tol and a.y0 < b.y1 - tol and b.y0 < a.y1 - tol


def _is_grey(colour) -> bool:
    rgb = matplotlib.colors.to_rgb(colour)
    return max(rgb) - min(rgb) < 0.05


def _artist_colour(artist) -> str | None:
    """The colour an artist shows (a line's colour, a collection's or patch's first face colour, else its edge)."""
    if isinstance(artist, matplotlib.lines.Line2D):
        return matplotlib.colors.to_hex(artist.get_color())
    if isinstance(artist, matplotlib.collections.Collection):
        for c in (artist.get_facecolor(), artist.get_edgecolor()):
            if len(c) and c[0][3] > 0:
                return matplotlib.colors.to_hex(c[0], keep_alpha=False)
        return None
    if isinstance(artist, matplotlib.patches.Patch):
        return matplotlib.colors.to_hex(artist.get_facecolor(), keep_alpha=False)
    return None


def colour_problems(fig: plt.Figure, variants) -> list[str]:
    """Every pair of variants (names of ``variants``) that share a colour other than a grey in one panel (the
    artists labelled with their names) or in one legend (the entries that name them)."""
    names = set(variants)
    groups: list[tuple[str, list[tuple[str, str | None]]]] = []
    for ax in _all_axes(fig):
        artists = [*ax.get_lines(), *ax.collections, *ax.patches]
        groups.append((f"panel {ax.get_title()!r}", [(a.get_label(), _artist_colour(a)) for a in artists]))
    legends = [(f"figure legend {k}", lg) for k, lg in enumerate(fig.legends)]
    legends += [(f"legend of {ax.get_title()!r}", ax.get_legend()) for ax in _all_axes(fig) if ax.get_legend()]
    for where, lg in legends:
        entries = [
            (t.get_text(), _artist_colour(h)) for t, h in zip(lg.get_texts(), lg.legend_handles, strict=False) if h
        ]
        groups.append((where, entries))
    out = []
    for where, entries in groups:
        by_colour: dict[str, set[str]] = {}
        for label, colour in entries:
            if label in names and colour is not None and not _is_grey(colour):
                by_colour.setdefault(colour, set()).add(label)
        out += [f"{where}: {sorted(v)} share the colour {c}" for c, v in by_colour.items() if len(v) > 1]
    return out


def font_sizes(fig: plt.Figure) -> list[float]:
    """The font sizes (points) of the figure's visible text."""
    return [
        t.get_fontsize()
        for t in fig.findobj(matplotlib.text.Text)
        if t.get_visible() and t.get_text().strip() and (t.axes is None or t.axes.get_visible())
    ]


@pytest.fixture(scope="module")
def rendered_all(tmp_path_factory):
    """Every figure of a synthetic study: ``({name: (layout problems, smallest text in px at the column width,
    PNG size)}, {name: text and colour problems}, the study's variants)``."""
    tmp = tmp_path_factory.mktemp("figs")
    out: dict[str, tuple[list[str], float, tuple[int, int]]] = {}
    texts: dict[str, list[str]] = {}
    save = figures.save

    def check_then_save(fig, figures_dir, name):
        problems, sizes = layout_problems(fig), font_sizes(fig)
        texts[name] = text_problems(fig) + colour_problems(fig, VARIANTS)
        png = save(fig, figures_dir, name)
        width, height = Image.open(png).size
        out[name] = (problems, min(sizes) * figures.DPI / 72 * COLUMN_PX / width, (width, height))
        return png

    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
        d = sy.synthetic_design(tmp, variants=VARIANTS)
        sy.write_study(d)
        data = load_study(d)
        stage = load_stage_outputs(d, data)
        res = analyze(data, stage, 50)
        mp.setattr(figures, "save", check_then_save)
        figures.make_figures(res, data, stage, tmp / "figures")
    return out, texts


@pytest.fixture(scope="module")
def rendered(rendered_all):
    """``{name: (layout problems, smallest text in px at the column width, PNG size)}`` of :func:`rendered_all`."""
    return rendered_all[0]


@pytest.fixture(scope="module")
def rendered_texts(rendered_all):
    """``{name: the text and colour problems}`` of every figure of :func:`rendered_all`."""
    return rendered_all[1]


def test_every_report_figure_renders(rendered):
    expected = {"summary", "curves", "final_performance", "performance_profiles", "oscillation", "noise_floor"}
    expected |= {f"seeds_{v}" for v in VARIANTS} | {"hypotheses", "training"}
    assert expected <= set(rendered)


def test_every_figure_reads_at_the_column_width(rendered):
    for name, (_, text_px, (w, h)) in rendered.items():
        assert 600 <= w <= 2400 and 150 <= h <= 3 * w, f"{name}: {w}x{h} px"
        assert text_px >= MIN_TEXT_PX, f"{name}: its smallest text is {text_px:.1f} px at {COLUMN_PX} px wide"


def test_no_legend_covers_an_axis_label_or_a_panel(rendered):
    bad = {name: p for name, (p, _, _) in rendered.items() if p}
    assert not bad, bad


def test_no_two_texts_overlap_and_none_is_cut_in_any_report_figure(rendered_texts):
    bad = {name: p for name, p in rendered_texts.items() if p}
    assert not bad, bad


FIGURE_FILES = {
    "reachability": ("reachability",),
    "rollouts": ("rollouts",),
    "answer": ("answer",),
    "summary": ("summary",),
    "curves": ("curves",),
    "final_performance": ("final_performance",),
    "performance_profiles": ("performance_profiles",),
    "probability_of_improvement": ("probability_of_improvement",),
    "oscillation": ("oscillation",),
    "noise_floor": ("noise_floor",),
    "fresh_goals": ("fresh_goals",),
    "seeds": ("seeds",),
    "hypotheses": ("hypotheses",),
    "dose_response": ("dose_response",),
    "events": ("events",),
    "training": ("training",),
    "mechanism": ("mechanism_predictors", "mechanism_doses", "mechanism_thresholds", "mechanism_goal_map"),
}
"""The report's figures and their fixed file names: the report template links them by name."""


def test_the_figures_and_their_file_names_stay_the_same(rendered):
    assert {k: f.files for k, f in figures.FIGURES.items()} == FIGURE_FILES
    per_variant = ("seeds_", "events_", "dose_response_")
    fixed = {n for files in FIGURE_FILES.values() for n in files}
    assert all(n in fixed or n.startswith(per_variant) for n in rendered), sorted(rendered)


def test_the_text_check_sees_overlapping_texts_a_cut_legend_and_the_figure_edge():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1])
    ax.annotate("fixed_alpha_006", (0.5, 0.5))
    ax.annotate("fixed_alpha_01", (0.52, 0.5))
    assert any("overlaps" in p and "fixed_alpha_006" in p for p in text_problems(fig))
    plt.close(fig)
    # a legend beside the left panel whose long entry runs into the right panel (the curves figure's old defect)
    fig, (left, right) = plt.subplots(1, 2, figsize=(6, 3))
    left.plot([0, 1], [0, 1], label="fixed_alpha_narrow_and_more")
    right.plot([0, 1], [1, 0])
    left.legend(loc="center left", bbox_to_anchor=(0.8, 0.5))
    assert any("lies on the panel" in p and "fixed_alpha_narrow" in p for p in text_problems(fig))
    plt.close(fig)
    # a legend below the figure's bottom edge
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], label="core")
    fig.legend(loc="upper center", bbox_to_anchor=(0.5, 0.0))
    assert any("past the figure's edge" in p for p in text_problems(fig))
    plt.close(fig)
    # tick labels that run into each other
    fig, ax = plt.subplots(figsize=(3, 2))
    ax.set_xticks([0.0, 0.01], ["a long tick label", "another long one"])
    assert any("overlaps" in p for p in text_problems(fig))
    plt.close(fig)


def test_the_colour_check_sees_two_variants_of_a_panel_in_one_colour():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], color="#332288", label="core")
    ax.plot([0, 1], [1, 0], color="#332288", label="no_her")
    ax.plot([0, 1], [0.5, 0.5], color="#BBBBBB", label="per")
    ax.plot([0, 1], [0.2, 0.2], color="#BBBBBB", label="reservoir")  # greys are the context: never flagged
    ax.legend()
    problems = colour_problems(fig, ["core", "no_her", "per", "reservoir"])
    assert problems and all("core" in p and "no_her" in p for p in problems)
    plt.close(fig)


def test_the_check_sees_a_legend_over_an_axis_label():
    fig, ax = plt.subplots(figsize=(4, 3))
    ax.plot([0, 1], [0, 1], label="a long legend entry that reaches the label")
    ax.set_xlabel("Training episode")
    ax.legend(loc="upper left", bbox_to_anchor=(0.0, -0.02))
    assert any("Training episode" in p for p in layout_problems(fig))
    plt.close(fig)


def _comparison(hypothesis, question, variant, baseline, also=""):
    return Comparison(hypothesis, question, variant, baseline, "f", "higher", (), (), also)


def test_curve_panels_follow_the_declared_factors():
    full = design_mod.get_design("full")
    variants = list(full.variants)
    learners = [v for v in variants if v != "no_her"]
    panels = figures.curve_panels(full.comparisons, variants, learners, full.implementation)
    assert all(shown[0] == "core" for _, shown in panels)
    assert all(2 <= len(shown) <= 6 for _, shown in panels), panels
    drawn = {v for _, shown in panels for v in shown}
    assert drawn == set(learners)  # every variant that learns is in a panel; no_her is named as left out
    by_title = {t.replace("\n", " "): s for t, s in panels}
    assert any(t.startswith("H1") and "large_buffer" in s for t, s in by_title.items())
    assert any("implementation" in t and "sb3_core" in s for t, s in by_title.items())
    # a new arm of a declared factor lands in that factor's panel; a new factor gets a panel of its own
    more = (*full.comparisons, _comparison("H1", "old transitions", "huge_buffer", "core"))
    more += (_comparison("H5", "target update speed", "fast_target", "core"),)
    panels = figures.curve_panels(
        more, [*variants, "huge_buffer", "fast_target"], [*learners, "huge_buffer", "fast_target"]
    )
    titles = {t.replace("\n", " "): s for t, s in panels}
    assert "huge_buffer" in next(s for t, s in titles.items() if t.startswith("H1"))
    assert titles["H5: target update speed"] == ["core", "fast_target"]


def test_a_panel_whose_variants_another_holds_joins_it():
    comps = (
        _comparison("H2", "goal source", "future_k1", "final_k1"),
        _comparison("H4", "share", "final_k4", "final_k1"),
        _comparison("H4", "share", "future_k4", "future_k1"),
    )
    v = ["core", "final_k1", "future_k1", "final_k4", "future_k4"]
    panels = figures.curve_panels(comps, v, v)
    assert len(panels) == 1
    title, shown = panels[0]
    assert title.replace("\n", " ") == "H2, H4: goal source, share" and shown == v


# -- the full design's many variants, from constructed tables ---------------------------------------------------
SCREEN_CYCLE = tuple(figures.SCREEN_STYLES)
"""The screen's verdicts, given to the full design's variants in turn."""


def _lab(colour) -> np.ndarray:
    """CIELAB (D65) of a matplotlib colour: for the perceptual distance between two colours."""
    rgb = np.array(matplotlib.colors.to_rgb(colour))
    lin = np.where(rgb > 0.04045, ((rgb + 0.055) / 1.055) ** 2.4, rgb / 12.92)
    m = np.array([[0.4124, 0.3576, 0.1805], [0.2126, 0.7152, 0.0722], [0.0193, 0.1192, 0.9505]])
    xyz = m @ lin / np.array([0.95047, 1.0, 1.08883])
    f = np.where(xyz > 0.008856, np.cbrt(xyz), 7.787 * xyz + 16 / 116)
    return np.array([116 * f[1] - 16, 500 * (f[0] - f[1]), 200 * (f[1] - f[2])])


def delta_e(a, b) -> float:
    return float(np.linalg.norm(_lab(a) - _lab(b)))


@pytest.fixture(scope="module")
def wide():
    """The full design's variants with constructed tables: its colours, a screen verdict per variant (each of
    :data:`SCREEN_CYCLE` in turn, core none), oscillation and final-success aggregates (the 'not measured'
    variants without oscillation rows), the thresholds and predictor tables, the primary family's contrasts and
    the dose families."""
    full = design_mod.get_design("full")
    v = list(full.variants)
    rng = np.random.default_rng(0)
    verdicts = {x: SCREEN_CYCLE[i % len(SCREEN_CYCLE)] for i, x in enumerate(v[1:])}
    screen = pd.DataFrame(
        [{"segment": "window", "variant": x, "verdict": verdicts[x]} for x in v[1:]]
        + [{"segment": "window_all", "variant": x, "verdict": "removes"} for x in v[1:]]
    )
    osc_rows, final_rows = [], []
    for x in v:
        for agg in figures.FINAL_NAMES:
            val = float(rng.uniform(0.6, 1.0))
            final_rows.append(
                dict(
                    variant=x,
                    metric="last5",
                    aggregate=agg,
                    value=val,
                    ci_low=val - 0.05,
                    ci_high=min(1.0, val + 0.05),
                    n_runs=5,
                )
            )
        if verdicts.get(x) == "not measured":
            continue
        for segment in ("window", "post"):
            for metric in figures.OSC_PANELS:
                val = float(rng.uniform(0.0, 0.4))
                osc_rows.append(
                    dict(
                        variant=x,
                        segment=segment,
                        metric=metric,
                        value=val,
                        ci_low=max(0, val - 0.05),
                        ci_high=val + 0.05,
                        n_runs=5,
                    )
                )
    thr = pd.DataFrame(
        [
            dict(variant=x, criterion=crit, threshold_cm=t, short_term_risk=float(rng.uniform(0, 0.6)))
            for x in v[:-1]
            for crit, ts in (("final step", (2.5, 3.0, 4.0, 5.0, 6.0, 7.0, 10.0)), ("any step", (5.0,)))
            for t in ts
        ]
    )
    names = ["late policy entropy", "boundary-data share", "final-distance margin"]
    runs = pd.DataFrame(
        [
            {
                "variant": x,
                "seed": s,
                "short_term_risk": float(rng.uniform(0, 0.6)),
                **{n: float(rng.normal()) for n in names},
            }
            for x in v
            for s in range(3)
        ]
    )
    primary = pd.DataFrame(
        [
            {"test": "contrast", "variant": a, "baseline": b}
            for a, b in (full.primary.contrasts if full.primary is not None else ())
        ]
    )
    dose_rows = []
    for fam in full.dose_families:
        for k, x in enumerate(fam.variants):
            dose_rows.append(
                dict(
                    family=fam.name,
                    variant=x,
                    dose=[0.03, 0.06, 0.1, 0.2, 0.5][k % 5] * (1 + k // 5),
                    value=0.0 if k else 0.3,
                    ci_low=0.0,
                    ci_high=0.02 if k else 0.4,
                    n_runs=5,
                )
            )
    return {
        "design": full,
        "variants": v,
        "colors": figures.variant_colors(v, figures.colour_groups(full, v)),
        "verdicts": verdicts,
        "screen": screen,
        "osc": pd.DataFrame(osc_rows),
        "final": pd.DataFrame(final_rows),
        "thresholds": thr,
        "runs": runs,
        "predictors": names,
        "primary": primary,
        "doses": pd.DataFrame(dose_rows),
    }


def _clean(fig, variants) -> list[str]:
    """Every problem the render checks find in ``fig`` (and its smallest text under :data:`MIN_TEXT_PX` once the
    saved PNG is scaled to the column); the figure is closed."""
    with figures.style():
        out = layout_problems(fig) + text_problems(fig) + colour_problems(fig, variants)
        width = fig.get_tightbbox(fig.canvas.get_renderer()).width * figures.DPI  # the saved PNG's width in px
        px = min(font_sizes(fig)) * figures.DPI / 72 * COLUMN_PX / width
        if px < MIN_TEXT_PX:
            out.append(f"its smallest text is {px:.1f} px at {COLUMN_PX} px wide")
    plt.close(fig)
    return out


def _dot_styles(ax) -> dict[float, tuple[str, str]]:
    """Row position -> (face colour, marker) of the single-point markers of a dot-plot panel."""
    out = {}
    for line in ax.get_lines():
        if len(line.get_xdata()) == 1 and line.get_marker() not in ("None", "", None):
            out[round(float(line.get_ydata()[0]), 3)] = (
                matplotlib.colors.to_hex(line.get_markerfacecolor()),
                line.get_marker(),
            )
    return out


def _reference_lines(ax) -> list[float]:
    """The x of every dashed vertical line of ``ax`` (core's level)."""
    return [
        float(line.get_xdata()[0])
        for line in ax.get_lines()
        if line.get_linestyle() == "--" and len(set(np.asarray(line.get_xdata(), float))) == 1
    ]


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for lg in [*fig.legends, *(ax.get_legend() for ax in fig.axes)] if lg for t in lg.get_texts()]


def test_summary_marks_cores_level_and_each_variants_verdict(wide):
    v, verdicts, osc, final = wide["variants"], wide["verdicts"], wide["osc"], wide["final"]
    with figures.style():
        fig = figures.fig_summary(final, osc, v, verdicts, 0.9, (300, 500))
    success, risk = fig.axes[0], fig.axes[1]
    core_final = final[(final["variant"] == "core") & (final["aggregate"] == "iqm")]["value"].iloc[0]
    core_risk = osc[(osc["variant"] == "core") & (osc["segment"] == "window") & (osc["metric"] == "short_term_risk")]
    assert core_final in _reference_lines(success) and core_risk["value"].iloc[0] in _reference_lines(risk)
    dots, n = _dot_styles(risk), len(v)
    for i, x in enumerate(v):
        if x == "core" or verdicts[x] == "not measured":
            continue
        colour, marker, _ = figures.SCREEN_STYLES[verdicts[x]]
        assert dots[round(n - 1 - i + 0.15, 3)] == (colour.lower(), marker), x
    legend = _legend_texts(fig)
    assert all(figures.SCREEN_STYLES[k][2] in legend for k in set(verdicts.values()))
    assert any("core's level" in t for t in legend) and figures.BASELINE_STYLE[2] in legend
    assert not _clean(fig, v)


def test_oscillation_marks_cores_level_in_every_panel_and_each_variants_verdict(wide):
    v, verdicts, osc = wide["variants"], wide["verdicts"], wide["osc"]
    with figures.style():
        fig = figures.fig_oscillation(osc, v, verdicts, (300, 500))
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == len(figures.OSC_PANELS)
    for ax, metric in zip(panels, figures.OSC_PANELS, strict=True):
        core = osc[(osc["variant"] == "core") & (osc["segment"] == "window") & (osc["metric"] == metric)]
        assert core["value"].iloc[0] in _reference_lines(ax), metric
        dots = _dot_styles(ax)
        for i, x in enumerate(v):
            if x != "core" and verdicts[x] != "not measured":
                assert dots[round(len(v) - 1 - i + 0.15, 3)][0] == figures.SCREEN_STYLES[verdicts[x]][0].lower()
    legend = _legend_texts(fig)
    assert all(figures.SCREEN_STYLES[k][2] in legend for k in set(verdicts.values()))
    assert not _clean(fig, v)


def test_each_hypothesis_verdict_has_its_own_style_and_the_detectable_effect_band_differs():
    verdicts = list(figures.VERDICT_COLORS)
    assert set(figures.VERDICT_MARKERS) == set(verdicts)
    styles = [(figures.VERDICT_COLORS[x].lower(), figures.VERDICT_MARKERS[x]) for x in verdicts]
    assert len(set(c for c, _ in styles)) == len(styles) and len(set(m for _, m in styles)) == len(styles)
    assert sum(_is_grey(c) for c, _ in styles) <= 1  # inconclusive is the only grey: untested is not another
    for i, a in enumerate(verdicts):
        for b in verdicts[i + 1 :]:
            assert delta_e(figures.VERDICT_COLORS[a], figures.VERDICT_COLORS[b]) >= 20, (a, b)
    assert figures.MDE_STYLE["hatch"] and figures.MDE_STYLE["facecolor"] not in figures.VERDICT_COLORS.values()
    rows = pd.DataFrame(
        {
            "difference": np.linspace(-0.3, 0.3, len(verdicts)),
            "ci_low": np.linspace(-0.4, 0.2, len(verdicts)),
            "ci_high": np.linspace(-0.2, 0.4, len(verdicts)),
            "mde": 0.25,
            "predicted": ["higher", "lower", "two-sided"] * 2 + ["higher"],
            "verdict": verdicts,
        }
    )
    labels = [f"H{i}: variant_{i} - core\n(a question)" for i in range(len(verdicts))]
    with figures.style():
        fig = figures.fig_comparisons(rows, labels, "short-term risk")
    ax = fig.axes[0]
    points = {
        (matplotlib.colors.to_hex(ln.get_color()), ln.get_marker()) for ln in ax.get_lines() if len(ln.get_xdata()) == 1
    }
    assert set(styles) <= points
    assert all(c.get_hatch() for c in ax.collections)  # every detectable-effect band is hatched
    legend = fig.legends[0]
    assert [t.get_text() for t in legend.get_texts()][: len(verdicts)] == verdicts
    assert legend.legend_handles[-1].get_hatch()
    assert not _clean(fig, [])


def test_curves_legends_are_whole_and_no_panel_repeats_a_colour(wide):
    full, v = wide["design"], wide["variants"]
    panels = figures.curve_panels(full.comparisons, v, v, full.implementation)
    ep = np.arange(0, 501, 20.0)
    curves = pd.DataFrame(
        [dict(variant=x, episode=e, iqm=0.9, ci_low=0.85, ci_high=0.95, n_runs=5) for x in v for e in ep]
    )
    with figures.style():
        fig = figures.fig_curve_panels(curves, panels, 0.9, (300, 500), 0.45, colors=wide["colors"])
    legends = [ax.get_legend() for ax in fig.axes if ax.get_legend() is not None]
    assert [[t.get_text() for t in lg.get_texts()] for lg in legends] == [list(s) for _, s in panels]
    assert not _clean(fig, v)


def test_a_factor_never_repeats_a_colour_and_core_is_black(wide):
    full, v, colors = wide["design"], wide["variants"], wide["colors"]
    assert colors["core"] == figures.BASE_COLOR
    for group in figures.colour_groups(full, v):
        shown = [colors[x] for x in group]
        assert len(set(shown)) == len(shown), group


def test_mechanism_figures_draw_the_primary_arms_in_colour_over_the_rest_in_grey(wide):
    v, colors = wide["variants"], wide["colors"]
    arms = mf.named_arms({"primary": wide["primary"]}, "core")
    assert arms[0] == "core" and 3 <= len(arms) <= 6
    with figures.style():
        fig = mf.fig_thresholds(wide["thresholds"], v, colors, arms, "core")
    ax = fig.axes[0]
    coloured = {ln.get_label() for ln in ax.get_lines() if not _is_grey(ln.get_color())}
    assert coloured <= set(arms) and len(coloured) == len(arms) - 1  # core is black, the others grey
    assert not _clean(fig, v)
    with figures.style():
        fig = mf.fig_predictors(wide["runs"], wide["predictors"], colors, arms, "core")
    for ax in fig.axes:
        shown = {c.get_label() for c in ax.collections if not c.get_label().startswith("_")}
        assert shown == set(arms), shown
    assert not _clean(fig, v)


def test_mechanism_doses_name_every_dose_without_labels_running_into_each_other(wide):
    doses = wide["doses"]
    fams = list(dict.fromkeys(doses["family"]))
    with figures.style():
        fig = mf.fig_doses(doses, fams, wide["colors"])
    legend = _legend_texts(fig)
    assert sorted(legend) == sorted(doses["variant"])
    assert not _clean(fig, wide["variants"])


def test_the_training_and_noise_floor_figures_colour_many_variants_by_verdict(wide):
    v, verdicts = wide["variants"], wide["verdicts"]
    ep = np.arange(0, 500, 25.0)
    series = pd.DataFrame(
        [
            dict(variant=x, diagnostic=d, episode=e, mean=1.0 + i, low=0.5 + i, high=1.5 + i)
            for i, x in enumerate(v)
            for d in figures.train_panels()
            for e in ep
        ]
    )
    with figures.style():
        fig = figures.fig_training(series, v, wide["colors"], 10, verdicts)
    assert set(_legend_texts(fig)) <= {figures.BASELINE_STYLE[2]} | {s[2] for s in figures.SCREEN_STYLES.values()}
    assert not _clean(fig, v)
    pts = pd.DataFrame(
        [dict(variant=x, noise_sd=0.02 + 0.001 * i, observed_sd=0.05, flagged=i % 2 == 0) for i, x in enumerate(v)]
    )
    with figures.style():
        fig = figures.fig_noise_floor(pts, v, wide["colors"], figures.variant_markers(v), 0.001, verdicts)
    assert not set(_legend_texts(fig)) & set(v)  # one entry per verdict, none per variant
    assert not _clean(fig, v)


def _notebook_with_report_output() -> nbformat.NotebookNode:
    nb = nbformat.v4.new_notebook()
    md = "# The title of it\n\n**Contents**\n\n- **[Summary (all)](#summary-all)**\n\n## Summary (all)\n\ntext\n"
    cell = nbformat.v4.new_code_cell("display(...)")
    cell.outputs = [
        nbformat.v4.new_output("display_data", {"text/markdown": md}),
        nbformat.v4.new_output(
            "display_data", {"text/html": '<img src="data:image/png;base64,iVBORw0KGgo=" alt="a plot of x">'}
        ),
    ]
    hidden = nbformat.v4.new_markdown_cell("# The study's report notebook", metadata={"tags": [rp.NOTEBOOK_ONLY]})
    nb.cells = [hidden, cell]
    return nb


def test_the_html_works_offline_and_is_titled_by_the_report(tmp_path):
    nbformat.write(_notebook_with_report_output(), tmp_path / "r.ipynb")
    html = rp.write_html(tmp_path / "r.ipynb", tmp_path / "R.html").read_text()
    problems = network_references(html)
    assert not problems, problems
    soup = BeautifulSoup(html, "html.parser")
    assert soup.title.string == "The title of it"
    assert "The study's report notebook" not in html  # the notebook-only cell is not in the page
    assert [img["alt"] for img in soup.find_all("img")] == ["a plot of x"]
    assert soup.find("h2")["id"] == "summary-all" and soup.find("a", href="#summary-all") is not None


NETWORK = re.compile(r"^\s*(https?:)?//", re.I)


def network_references(html: str) -> list[str]:
    """Every script src, link href, img src and CSS @import of a page that points to the network."""
    soup = BeautifulSoup(html, "html.parser")
    out = [f"<script src={s['src']}>" for s in soup.find_all("script", src=True) if NETWORK.match(s["src"])]
    out += [f"<link href={s['href']}>" for s in soup.find_all("link", href=True) if NETWORK.match(s["href"])]
    out += [f"<img src={s['src'][:60]}>" for s in soup.find_all("img", src=True) if NETWORK.match(s["src"])]
    for style in soup.find_all("style"):
        imports = re.findall(r"@import\s+(?:url\()?['\"]?([^'\")\s;]+)", style.get_text())
        out += [f"@import {m}" for m in imports if NETWORK.match(m)]
    return out
