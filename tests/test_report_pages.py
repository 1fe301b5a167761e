"""The report's pages: the split at the template's appendix marker (REPORT.md and REPORT-appendix.md, links that
follow a section to the other page), every image embedded in the HTML, and a reading measure: the CSS of the
HTML template (checked without a browser in every run of the suite) and the page it makes, measured in a headless
Chromium (Debian's ``chromium``, which ``make test`` installs where it can; skipped, saying why, without it).

The HTML pages are built from a synthetic study the way ``python -m study report`` builds them: its REPORT.md
(split by a copy of the template with the marker) is displayed by the display cells of ``notebooks/report.py``,
run here in-process, and :func:`study.analysis.report.write_html_pages` converts that notebook.
"""

from __future__ import annotations

import base64
import html
import json
import re
import shutil
import statistics
import subprocess
from pathlib import Path
from typing import Any

import nbformat
import pytest
import synthetic as sy
from bs4 import BeautifulSoup

from study import design as design_mod
from study.analysis import report as rp

VARIANTS = ("core", "large_buffer", "fixed_alpha")
SEEDS = (3, 10)
CHROMIUM = Path("/usr/bin/chromium")
MAX_MAIN_HEIGHT = 40_000
"""The main page's height at 1400 px wide, every ``<details>`` open (the issue's target for the real report)."""
LINE_CHARS = (60, 90)
"""The median characters per full line of the paragraphs, at any window wider than the column."""
MEASURE_CH = (60, 85)
"""The column's ``max-width`` the CSS may set, in ``ch`` ("about 80 characters a line")."""
GIF = base64.b64decode("R0lGODlhAQABAIAAAAAAAP///ywAAAAAAQABAAACAUwAOw==")
"""A 1x1 GIF."""
PNG = base64.b64decode(
    "iVBORw0KGgoAAAANSUhEUgAAAAEAAAABCAYAAAAfFcSJAAAADUlEQVR42mNkYPhfDwAChwGA60e6kgAAAABJRU5ErkJggg=="
)
"""A 1x1 PNG."""


# -- the split, on Markdown strings ----------------------------------------------------------------------------
WHOLE = """**PARTIAL REPORT: 3 of 4 runs of the design are in it; missing: x.**

# The study

<!-- table of contents -->

## Findings

- oscillates ([every seed](#every-seed)); [per run](#per-run-tables); [core's seeds](#core-1)

## Summary

### core

A sentence, [a figure](figures/curves.png) and [the web](https://example.org/#summary).

<!-- appendix -->

## Every seed

### core

Back to [the summary](#summary) and to [its core](#core), here [core](#core-1).

## Appendix

### Per-run tables

| a | b |
|---|---|
| 1 | 2 |
"""


def whole_report() -> str:
    """:data:`WHOLE` with its contents, as :func:`study.analysis.report.render` writes them."""
    return WHOLE.replace(rp.TOC_MARKER, rp.table_of_contents(WHOLE))


def test_without_the_marker_the_report_is_one_page():
    text = whole_report().replace(rp.APPENDIX_MARKER + "\n", "")
    assert rp.split_pages(text) == rp.Pages(text, None)


def test_the_sections_after_the_marker_go_to_the_appendix_page():
    pages = rp.split_pages(whole_report())
    main, appendix = pages.main, pages.appendix
    assert appendix is not None and rp.APPENDIX_MARKER not in main + appendix
    assert [h for h in main.splitlines() if h.startswith("#")] == [
        "# The study",
        "## Findings",
        "## Summary",
        "### core",
    ]
    assert appendix.startswith("# The study: appendix\n\n")
    assert [h for h in appendix.splitlines() if h.startswith("##")] == [
        "## Every seed",
        "### core",
        "## Appendix",
        "### Per-run tables",
    ]
    assert "[REPORT.md](REPORT.md)" in appendix.split("\n## ", 1)[0] and "PARTIAL" in appendix.split("\n## ", 1)[0]
    assert main.startswith("**PARTIAL REPORT") and "| 1 | 2 |" in appendix and "| 1 | 2 |" not in main
    # the main page's contents: its own sections, then one entry for the appendix page and its sections
    toc = main[main.index("**Contents**") : main.index("## Findings")]
    assert "- **[Summary](#summary)**: [core](#core)" in toc
    assert (
        "- **[Appendix: per-seed curves and per-run tables (REPORT-appendix.md)](REPORT-appendix.md)**: "
        "[Every seed](REPORT-appendix.md#every-seed) · [Appendix](REPORT-appendix.md#appendix)"
    ) in toc
    assert "#per-run-tables" not in toc.replace("REPORT-appendix.md#", "")
    # links follow their section to the other page, with the anchor it has there (core-1 of the whole is core)
    assert "([every seed](REPORT-appendix.md#every-seed)); [per run](REPORT-appendix.md#per-run-tables)" in main
    assert "[core's seeds](REPORT-appendix.md#core)" in main
    assert "Back to [the summary](REPORT.md#summary) and to [its core](REPORT.md#core), here [core](#core)." in (
        appendix
    )
    assert "[the web](https://example.org/#summary)" in main and "[a figure](figures/curves.png)" in main
    # the appendix's own contents, anchored on its own page
    assert "- **[Every seed](#every-seed)**: [core](#core)" in appendix
    assert "- **[Appendix](#appendix)**: [Per-run tables](#per-run-tables)" in appendix


def test_a_report_without_contents_links_its_appendix_at_the_end_of_the_main_page():
    pages = rp.split_pages(WHOLE.replace(rp.TOC_MARKER + "\n", ""))
    assert "**Contents**" not in pages.main and pages.appendix is not None
    assert pages.main.endswith(
        "\n\n**[Appendix: per-seed curves and per-run tables (REPORT-appendix.md)](REPORT-appendix.md)**: "
        "[Every seed](REPORT-appendix.md#every-seed) · [Appendix](REPORT-appendix.md#appendix)\n"
    )


def test_every_link_of_each_page_reaches_a_heading_of_the_page_it_names():
    pages = rp.split_pages(whole_report())
    assert pages.appendix is not None
    texts = {rp.MAIN_PAGE: pages.main, rp.APPENDIX_PAGE: pages.appendix}
    anchors = {page: {a for _, _, a in rp.headings(text)} for page, text in texts.items()}
    for page, text in texts.items():
        for target, anchor in re.findall(r"\]\(((?:REPORT(?:-appendix)?\.md)?)#([^)]+)\)", text):
            assert anchor in anchors[target or page], (page, target, anchor)


def test_the_pages_are_written_and_an_old_appendix_page_removed(tmp_path):
    rp.write_pages(tmp_path, whole_report())
    assert (tmp_path / rp.APPENDIX_PAGE).read_text().startswith("# The study: appendix")
    one_page = whole_report().replace(rp.APPENDIX_MARKER + "\n", "")
    assert rp.write_pages(tmp_path, one_page) == tmp_path / rp.MAIN_PAGE
    assert (tmp_path / rp.MAIN_PAGE).read_text() == one_page and not (tmp_path / rp.APPENDIX_PAGE).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == [rp.MAIN_PAGE]  # no temporary file left


# -- media, on a hand-made page --------------------------------------------------------------------------------
def test_every_image_line_is_embedded_and_links_to_a_shown_gif_point_at_it(tmp_path):
    (tmp_path / "figures").mkdir()
    (tmp_path / "figures" / "curves.png").write_bytes(PNG)
    for name in ("rollout_core.gif", "rollout_no_her.gif"):
        (tmp_path / "figures" / name).write_bytes(GIF)
    page = tmp_path / rp.MAIN_PAGE
    page.write_text(
        "# Title\n\nText.\n\n![curves of [0, 1] success](figures/curves.png)\n\n"
        "| run | GIF |\n|---|---|\n| core | [figures/rollout_core.gif](figures/rollout_core.gif) |\n\n"
        "![core's episodes](figures/rollout_core.gif) ![no_her's episodes](figures/rollout_no_her.gif)\n\n"
        "![absent](figures/none.png)\n\n[PDF](figures/curves.pdf) and the [appendix](REPORT-appendix.md#x)\n\n"
        "Inline, ![a GIF in a sentence](figures/rollout_no_her.gif), is embedded by the HTML.\n"
    )
    outputs = rp.page_outputs(page)
    assert [next(iter(o)) for o in outputs] == [
        "text/markdown",
        "text/html",
        "text/markdown",
        "text/html",
        "text/markdown",
    ]
    figure, gifs = (
        BeautifulSoup(outputs[1]["text/html"], "html.parser"),
        BeautifulSoup(outputs[3]["text/html"], "html.parser"),
    )
    assert figure.img["class"] == ["figure"] and figure.img["alt"] == "curves of [0, 1] success"
    assert figure.img["src"] == "data:image/png;base64," + base64.b64encode(PNG).decode()
    assert [i["data-file"] for i in gifs.find_all("img")] == ["figures/rollout_core.gif", "figures/rollout_no_her.gif"]
    assert all(i["src"].startswith("data:image/gif;base64,") and not i.get("class") for i in gifs.find_all("img"))
    assert "![absent](figures/none.png)" in outputs[4]["text/markdown"]  # a missing file stays a Markdown image
    # the HTML: the page's links to the GIF go to the embedded image, to the other page to its HTML
    nb = nbformat.v4.new_notebook()
    cell = nbformat.v4.new_code_cell("show the page")
    cell.outputs = [nbformat.v4.new_output("display_data", data=o) for o in outputs]
    nb.cells = [cell]
    nbformat.write(nb, tmp_path / "report.ipynb")
    soup = BeautifulSoup(rp.write_html(tmp_path / "report.ipynb", tmp_path / "REPORT.html").read_text(), "html.parser")
    gif = soup.find("img", attrs={"data-file": "figures/rollout_core.gif"})
    assert soup.find("a", string="figures/rollout_core.gif")["href"] == f"#{gif['id']}"
    assert soup.find("a", string="appendix")["href"] == "REPORT-appendix.html#x"
    assert soup.find("a", string="PDF")["href"] == "figures/curves.pdf"  # a file the page does not show
    assert [i["src"][:15] for i in soup.find_all("img")] == [
        "data:image/png;",
        "data:image/gif;",
        "data:image/gif;",
        "figures/none.pn",
        "data:image/gif;",
    ]
    inline = soup.find("img", alt="a GIF in a sentence")
    assert inline["data-file"] == "figures/rollout_no_her.gif" and inline["src"] == "data:image/gif;base64," + (
        base64.b64encode(GIF).decode()
    )


# -- the synthetic study's pages ---------------------------------------------------------------------------------
GALLERY = re.compile(r"\n(### Every seed\n.*?)(?=\n## )", flags=re.S)
"""The per-seed gallery of the template (up to the next section), which the marked copy moves to the appendix."""


def marked_templates(folder: Path) -> Path:
    """A copy of the report's templates whose report.md.j2 has the appendix marker: the template's own where it
    has one, else a line before its ``## Appendix``, with the per-seed gallery (``### Every seed``) moved after
    it, where the issue puts it (the appendix page then starts with a subsection)."""
    shutil.copytree(rp.TEMPLATES, folder)
    j2 = folder / "report.md.j2"
    text = j2.read_text()
    if rp.APPENDIX_MARKER not in text:
        assert text.count("\n## Appendix\n") == 1, (
            "the template has no marker and no one '## Appendix' to put it before"
        )
        gallery = GALLERY.search(text)
        moved = gallery.group(1) if gallery else ""
        text = GALLERY.sub("", text, count=1)
        j2.write_text(text.replace("\n## Appendix\n", f"\n{rp.APPENDIX_MARKER}\n\n{moved}\n## Appendix\n"))
    return folder


def display_cells() -> list[nbformat.NotebookNode]:
    """The code cells of ``notebooks/report.py`` that show the report (all but its parameters and its
    ``notebook-only`` cells), as the notebook has them."""
    import jupytext

    nb = jupytext.read(design_mod.REPO_ROOT / "notebooks" / "report.py")
    hidden = {"parameters", rp.NOTEBOOK_ONLY}
    return [c for c in nb.cells if c.cell_type == "code" and not hidden & set(c.metadata.get("tags", []))]


def run_display_cells(report: Path, notebook: Path) -> None:
    """Run the notebook's display cells in-process on ``report`` (what the kernel runs after ``write_report``),
    each cell's ``display(bundle, raw=True)`` calls becoming its outputs, and write the notebook."""
    cells = display_cells()
    names: dict[str, Any] = {"report": report}
    for cell in cells:
        shown: list[dict[str, str]] = []
        names["display"] = lambda bundle, raw=False, shown=shown: shown.append(bundle)
        exec(compile(cell.source, "notebooks/report.py", "exec"), names)
        cell.outputs = [nbformat.v4.new_output("display_data", data=b) for b in shown]
    nb = nbformat.v4.new_notebook()
    nb.cells = cells
    nbformat.write(nb, notebook)


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    """The synthetic study's report, split by the marker, and its two HTML pages."""
    tmp = tmp_path_factory.mktemp("pages")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
        mp.setattr(rp, "TEMPLATES", marked_templates(tmp / "templates"))
        d = sy.synthetic_design(tmp, variants=VARIANTS, seeds=SEEDS)
        sy.write_study(d)
        report = rp.write_report(d, reps=50)
        run_display_cells(report, d.report_dir / "report.ipynb")
        rp.write_html_pages(d.report_dir / "report.ipynb", d.report_dir)
    yield d.report_dir


def test_the_synthetic_report_has_both_pages_linked_both_ways(built):
    main, appendix = (built / rp.MAIN_PAGE).read_text(), (built / rp.APPENDIX_PAGE).read_text()
    assert "](figures/seeds_" in appendix and "](figures/seeds_" not in main and "## Summary" in main  # galleries
    assert "(REPORT-appendix.md)](REPORT-appendix.md)**" in main and "[REPORT.md](REPORT.md)" in appendix
    for page, text in ((rp.MAIN_PAGE, main), (rp.APPENDIX_PAGE, appendix)):
        soup = BeautifulSoup((built / rp.html_name(page)).read_text(), "html.parser")
        ids = {t["id"] for t in soup.find_all(id=True)}
        hrefs = [str(a["href"]) for a in soup.find_all("a", href=True)]
        assert all(h[1:] in ids for h in hrefs if h.startswith("#")), page
        assert not [h for h in hrefs if re.match(r"REPORT(-appendix)?\.md", h)], page  # the HTML links the HTML
        images = soup.find_all("img")
        assert len(images) == len(re.findall(r"!\[[^\]]*\]\(figures/", text)) > 0, page
        assert all(str(i["src"]).startswith("data:image/") for i in images), page
    soups = {
        name: BeautifulSoup((built / name).read_text(), "html.parser")
        for name in ("REPORT.html", "REPORT-appendix.html")
    }
    assert soups["REPORT.html"].find("a", href="REPORT-appendix.html") is not None
    assert soups["REPORT-appendix.html"].find("a", href="REPORT.html") is not None
    assert soups["REPORT-appendix.html"].title.string == soups["REPORT.html"].title.string + ": appendix"
    across = 0
    for soup in soups.values():  # a link to the other page names one of its headings
        for link in soup.find_all("a", href=re.compile(r"^REPORT(-appendix)?\.html#")):
            other, anchor = str(link["href"]).split("#")
            assert soups[other].find(id=anchor) is not None, link["href"]
            across += 1
    assert across > 0


def style_rules(css: str) -> dict[str, dict[str, str]]:
    """The rules of a style sheet outside at-rules: selector -> declarations (later rules win), comments
    dropped."""
    css = re.sub(r"/\*.*?\*/", "", css, flags=re.S)
    rules: dict[str, dict[str, str]] = {}
    for selectors, body in re.findall(r"([^{}@]+)\{([^{}]*)\}", css):
        decls = dict(
            (k.strip().lower(), v.strip().lower())
            for k, _, v in (d.partition(":") for d in body.split(";"))
            if k.strip()
        )
        for sel in selectors.split(","):
            rules.setdefault(" ".join(sel.split()), {}).update(decls)
    return rules


def template_css() -> str:
    """The CSS of the HTML template's own ``<style>`` (what it adds to the lab theme)."""
    text = (rp.TEMPLATES / "report.html.j2").read_text()
    return "\n".join(re.findall(r"<style[^>]*>(.*?)</style>", text, flags=re.S))


def test_the_css_sets_the_measure_and_keeps_tables_and_images_in_the_column(built):
    rules = style_rules(template_css())
    assert rules[":root"]["--jp-content-font-size1"] == "16px"  # the text's base font
    assert rules["main"]["font-size"] == "16px" and rules["html"]["font-size"] == "16px"
    width = re.fullmatch(r"([\d.]+)ch", rules["main"]["max-width"])
    assert width and MEASURE_CH[0] <= float(width.group(1)) <= MEASURE_CH[1], rules["main"]
    assert rules["main"]["margin"].split()[1] == "auto"
    table = rules[".jp-RenderedHTMLCommon table"]
    assert (table["display"], table["overflow-x"], table["max-width"]) == ("block", "auto", "100%")
    for sel in (".jp-RenderedHTMLCommon img", "img"):
        assert rules[sel]["max-width"] == "100%" and rules[sel]["height"] == "auto"
    assert rules[".jp-RenderedHTMLCommon img.figure"]["width"] == "100%"
    for sel in (".jp-OutputArea-child", ".jp-OutputArea-child .jp-OutputArea-output"):  # the lab theme's table
        assert (rules[sel]["display"], rules[sel]["overflow"]) == ("block", "visible"), sel  # cells and rows
    for page in (rp.MAIN_PAGE, rp.APPENDIX_PAGE):
        soup = BeautifulSoup((built / rp.html_name(page)).read_text(), "html.parser")
        assert soup.find_all("style")[-1].get_text().strip() in template_css(), page  # the template's rules last
        for img in soup.find_all("img"):
            assert not img.get("width") and "width" not in str(img.get("style", "")), (page, img.get("alt"))


# -- in a real browser -------------------------------------------------------------------------------------------
MEASURE_JS = r"""
window.addEventListener('load', () => {
  document.querySelectorAll('details').forEach((d) => { d.open = true; });
  const main = document.querySelector('main');
  const box = main.getBoundingClientRect();
  const style = getComputedStyle(main);
  const left = box.left + parseFloat(style.paddingLeft), right = box.right - parseFloat(style.paddingRight);
  const outside = (el) => {
    const r = el.getBoundingClientRect();
    return r.left < left - 0.5 || r.right > right + 0.5;
  };
  const tables = [...main.querySelectorAll('table')], images = [...main.querySelectorAll('img')];
  const lines = [];
  const range = document.createRange();
  for (const p of main.querySelectorAll('p')) {
    if (p.closest('table')) continue;
    const counts = [];
    let prev = null;
    const walker = document.createTreeWalker(p, NodeFilter.SHOW_TEXT);
    for (let node = walker.nextNode(); node; node = walker.nextNode()) {
      for (let i = 0; i < node.length; i++) {
        range.setStart(node, i); range.setEnd(node, i + 1);
        const rects = range.getClientRects();
        if (!rects.length) continue;
        const r = rects[0];
        if (prev === null || (r.top > prev.top + 2 && r.left < prev.left - 2)) counts.push(0);
        counts[counts.length - 1] += 1;
        prev = r;
      }
    }
    lines.push(...counts.slice(0, -1));  // the full lines: all but each paragraph's last
  }
  const out = {
    width: window.innerWidth,
    height: document.documentElement.scrollHeight,
    page_scrolls_sideways: document.documentElement.scrollWidth > window.innerWidth,
    column: right - left,
    font_size: parseFloat(getComputedStyle(main.querySelector('p') || main).fontSize),
    lines: lines,
    tables: tables.length,
    tables_scrolling: tables.filter((t) => t.scrollWidth > t.clientWidth + 1).length,
    tables_outside: tables.filter(outside).length,
    images: images.length,
    images_outside: images.filter(outside).length,
    images_unloaded: images.filter((i) => !i.complete || i.naturalWidth === 0).length,
  };
  const pre = document.createElement('pre');
  pre.id = 'report-measure';
  pre.textContent = JSON.stringify(out);
  document.body.replaceChildren(pre);
});
"""


def measure(page: Path, width: int, scratch: Path) -> dict[str, Any]:
    """``page`` in headless Chromium at ``width`` px wide: its height with every ``<details>`` open, the column's
    width, the characters of each full line of its paragraphs, and its tables and images (how many, how many
    scroll, stick out of the column or failed to load). Runs a copy of the page with :data:`MEASURE_JS` added, in
    a fresh profile, and reads what the script writes into the DOM (``--dump-dom``)."""
    scratch.mkdir(parents=True, exist_ok=True)
    copy = scratch / f"{page.stem}-{width}.html"
    text = page.read_text()
    copy.write_text(text.replace("</body>", f"<script>{MEASURE_JS}</script></body>", 1))
    profile = scratch / f"profile-{page.stem}-{width}"
    cmd = [
        str(CHROMIUM),
        "--headless",
        "--no-sandbox",
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
        "--hide-scrollbars",
        "--force-device-scale-factor=1",
        f"--user-data-dir={profile}",
        f"--window-size={width},1000",
        "--virtual-time-budget=30000",
        "--dump-dom",
        copy.as_uri(),
    ]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    m = re.search(r'<pre id="report-measure">(.*?)</pre>', done.stdout, flags=re.S)
    assert m, f"Chromium exited {done.returncode} without the measurement: {done.stderr[-2000:]}"
    return json.loads(html.unescape(m.group(1)))


def summary(m: dict[str, Any]) -> str:
    """One line of a measurement, for the test's output."""
    chars = (
        f"median {statistics.median(m['lines']):.0f} characters a line ({len(m['lines'])} lines)"
        if m["lines"]
        else "no full line"
    )
    return (
        f"{m['width']} px: {m['height']:,} px high, column {m['column']:.0f} px, font {m['font_size']:g} px, {chars}; "
        f"{m['tables']} tables ({m['tables_scrolling']} scroll inside, {m['tables_outside']} outside the column), "
        f"{m['images']} images ({m['images_outside']} outside, {m['images_unloaded']} not loaded)"
        f"{'; the page scrolls sideways' if m['page_scrolls_sideways'] else ''}"
    )


@pytest.mark.skipif(
    not CHROMIUM.exists(),
    reason=f"{CHROMIUM} is absent: `make test` installs Debian's chromium when run as root (apt-get install chromium)",
)
def test_the_pages_read_well_in_chromium(built, tmp_path, capsys):
    """At 1400 and 830 px wide (and the main page at 500 px, a phone, where the lab theme turns outputs into
    table rows): the main page under :data:`MAX_MAIN_HEIGHT` at 1400 px, a 16 px font, about 80 characters a
    line where the window is wider than the column, and no table or image outside the column, nor a page that
    scrolls sideways, at any width."""
    widths = {rp.MAIN_PAGE: (1400, 830, 500), rp.APPENDIX_PAGE: (1400, 830)}
    measured = {
        (page, width): measure(built / rp.html_name(page), width, tmp_path) for page in widths for width in widths[page]
    }
    with capsys.disabled():
        for (page, _), m in measured.items():
            print(f"\n{rp.html_name(page)} at {summary(m)}", end="")
        print()
    main = measured[(rp.MAIN_PAGE, 1400)]
    assert main["height"] < MAX_MAIN_HEIGHT, summary(main)
    for (page, width), m in measured.items():
        where = f"{rp.html_name(page)} at {width} px: {summary(m)}"
        assert m["font_size"] == 16, where
        if width >= 830:
            assert m["lines"] and LINE_CHARS[0] <= statistics.median(m["lines"]) <= LINE_CHARS[1], where
        assert m["tables"] and m["tables_outside"] == 0 and m["images_outside"] == 0, where
        assert m["images"] and m["images_unloaded"] == 0 and not m["page_scrolls_sideways"], where
    narrow = measured[(rp.MAIN_PAGE, 830)]
    assert narrow["tables_scrolling"] > 0, summary(narrow)  # the wide tables scroll in their box
