"""Every figure of the report renders from a small synthetic study at a size that reads in a code host's ~830 px
column, and no legend covers an axis label or a panel's data; the curves figure has one panel per factor of the
comparisons; the HTML rendering works offline, with alt text on every image and the page titled by the report."""

import re

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import nbformat  # noqa: E402
import pytest  # noqa: E402
import synthetic as sy  # noqa: E402
from bs4 import BeautifulSoup  # noqa: E402
from PIL import Image  # noqa: E402

from study import design as design_mod  # noqa: E402
from study.analysis import figures  # noqa: E402
from study.analysis import report as rp  # noqa: E402
from study.analysis.analyze import analyze  # noqa: E402
from study.analysis.tables import load_stage_outputs, load_study  # noqa: E402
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
        labels += [*ax.get_xticklabels(), *ax.get_yticklabels()]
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


def font_sizes(fig: plt.Figure) -> list[float]:
    """The font sizes (points) of the figure's visible text."""
    return [
        t.get_fontsize()
        for t in fig.findobj(matplotlib.text.Text)
        if t.get_visible() and t.get_text().strip() and (t.axes is None or t.axes.get_visible())
    ]


@pytest.fixture(scope="module")
def rendered(tmp_path_factory):
    """Every figure of a synthetic study: ``{name: (layout problems, smallest text in px at the column width,
    PNG size)}``."""
    tmp = tmp_path_factory.mktemp("figs")
    out: dict[str, tuple[list[str], float, tuple[int, int]]] = {}
    save = figures.save

    def check_then_save(fig, figures_dir, name):
        problems, sizes = layout_problems(fig), font_sizes(fig)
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
    return out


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
    panels = figures.curve_panels(full.comparisons, variants, learners)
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
