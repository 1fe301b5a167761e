"""Build ``report/``: REPORT.md, figures (PNG + PDF) and data (CSVs + data dictionary) from the run outputs and the
stage outputs, reading files only.

Every number in REPORT.md is formatted from the tables of :func:`study.analysis.analyze.analyze`, which are the
same tables written to ``data/``; every verdict comes from a rule in code. The prose is the template
``templates/report.md.j2``; its tables and generated sentences come from :mod:`study.analysis.sections` and
:mod:`study.analysis.appendix`; this module renders it, draws the figures and writes the files.
"""

from __future__ import annotations

import base64
import math
import mimetypes
import re
import time
from dataclasses import dataclass
from html import escape
from pathlib import Path
from typing import Any
from urllib.parse import unquote

import jinja2
import numpy as np
import pandas as pd

from study import design as design_mod
from study.analysis import abstract, datadict, figures, tablespec, views
from study.analysis import appendix as ap
from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import findings as fi
from study.analysis import inference as inf
from study.analysis import mechanism_figures as mech_fig
from study.analysis import mechanism_section as mech_sec
from study.analysis import oscillation as osc
from study.analysis import sections as sec
from study.analysis.analyze import SMOOTH, Results, analyze
from study.analysis.load import StageData, StudyData, load_stage_outputs, load_study
from study.analysis.markdown import (
    figure,
    fmt,
    listing,
    number_word,
    pct,
    pvalue,
)
from study.analysis.stats import LAST_K, THRESHOLD
from study.design import BASE_VARIANT, Design

TEMPLATES = Path(__file__).with_name("templates")


@dataclass
class BuildInfo:
    seconds: float
    report: Path


# -- rendering ----------------------------------------------------------------------------------------------
def environment() -> jinja2.Environment:
    """The template environment: strict (an undefined name is an error), blocks trimmed."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(TEMPLATES),
        undefined=jinja2.StrictUndefined,
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    env.filters["table"] = views.table
    env.globals.update(figure=figure, fmt=fmt, pct=pct, listing=listing, number_word=number_word)
    return env


def screen_smallest_p(design: Design) -> str:
    """The smallest two-sided p-value the screen's exact tests can give, per planned run count of a variant and
    of core ('0.000333 with 5 vs 10 runs and 1.08e-05 with 10 vs 10 runs')."""
    core = len(design.seeds_of(BASE_VARIANT))
    pairs = sorted({(len(design.seeds_of(v)), core) for v in design.variants if v != BASE_VARIANT}) or [(core, core)]
    return listing([f"{pvalue(inf.smallest_p(n, m, 'two-sided'))} with {n} vs {m} runs" for n, m in pairs])


def context(design: Design, data: StudyData, stage: StageData, res: Results, reps: int) -> dict[str, Any]:
    """Everything the template reads: numbers formatted, tables as Markdown, sentences generated."""
    t = res.tables
    w0, w1 = res.window
    ev = data.evals
    n_test = int(ev["eval_episodes"].iloc[0]) if len(ev) else 0
    n_window = int((np.arange(0, w1 + 1, res.interval) >= w0).sum()) if res.interval else 0
    ctx: dict[str, Any] = {
        "partial": ap.partial_banner(data, t),
        "identities": ap.identity_line(data.runs) if len(ap.identity_counts(data.runs)) > 1 else "",
        "design": design,
        "data": data,
        "res": res,
        "t": t,
        "reps": f"{reps:,}",
        "n_used": len(data.runs),
        "n_all": len(design.runs()),
        "variants": listing([f"`{v}`" for v in data.variants]) or "none",
        "seeds": ap.seeds_text(design),
        "n_seeds": len(design.seeds),
        "w0": w0,
        "w1": w1,
        "n_window": n_window,
        "threshold": f"{THRESHOLD:g}",
        "interval": res.interval,
        "drop": f"{100 * osc.DROP:.0f}",
        "excess": f"{100 * osc.EXCESS_SD:.0f}",
        "tail": f"{100 * osc.TAIL:.0f}",
        "n_sim": f"{osc.N_SIM:,}",
        "margin": f"{res.margin:g}",
        "late": cmp.LATE_EPISODES,
        "alpha": f"{inf.ALPHA:g}",
        "verdict_rule": inf.VERDICT_RULE,
        "manipulation_rule": cmp.MANIPULATION_RULE,
        "seed_sentence": cl.SEED_SENTENCE,
        "has_results": bool(res.variants),
        "smooth": SMOOTH,
        "min_p_screen": screen_smallest_p(design),
        "n_test": n_test,
        "se_09": f"{100 * math.sqrt(THRESHOLD * (1 - THRESHOLD) / n_test):.0f}" if n_test else "n/a",
        "post_range": _post_range(res),
        "tail_runs": f"{max(1, math.ceil(osc.TAIL * len(design.seeds) - 1e-9))} of them",
        "runs_dir": design_mod.rel_path(design.runs_dir),
        "last_k": LAST_K,
        "toc_marker": TOC_MARKER,
        "findings": [],
        "abstract": "",
    }
    if not res.variants:
        return ctx | {
            "setup": ap.setup_context(data),
            "progress_table": ap.progress_table(data),
            "provenance": ap.provenance_context(design, data, res, reps),
            "claim_lists": sec.claim_lists(t["claims"]),
            "rollouts": None,
            "reach": None,
            "impl": None,
            "previous": None,
        }
    a = abstract.abstract_context(t, design)
    ctx |= {
        "abstract": environment().get_template("abstract.md.j2").render(a=a).strip() if a is not None else "",
        "screen_short": views.table(abstract.screen_rows(t), "screen_short"),
        "primary_short": views.table(t["primary"], "primary_short") if len(t.get("primary", [])) else "",
        "headline": views.render_rows(sec.HEADLINE_HEADER, sec.headline_rows(res)),
        "summary": sec.summary_lines(res),
        "findings": fi.findings(
            t, len(design.seeds), res.margin, design.implementation.variant if design.implementation else ""
        ),
        "claim_lists": sec.claim_lists(t["claims"]),
        "final_table": sec.final_table(res, "last5"),
        "last_table": sec.final_table(res, "last"),
        "efficiency_table": sec.efficiency_table(res),
        "few": sec.few_runs_context(data, res),
        "oscillation_table": sec.oscillation_table(res),
        "screen_table": sec.screen_table(res),
        "fresh": sec.fresh_context(res),
        "comparisons_table": sec.comparisons_table(res),
        "hypothesis_sentences": sec.hypothesis_sentences(res),
        "robustness_table": sec.robustness_table(res),
        "factorials": sec.factorial_context(res),
        "doses": sec.dose_context(res),
        "events": sec.events_context(res),
        "late_table": sec.late_table(res),
        "entropy_sentence": sec.entropy_sentence(res),
        "impl": sec.implementation_context(res),
        **sec.statistics_context(res, design),
        "setup": ap.setup_context(data),
        "whole_table": ap.whole_curve_table(res),
        "rollouts": ap.rollouts_context(res),
        "has_strip": bool(stage.stills),
        "reach": ap.reachability_context(res, stage),
        "provenance": ap.provenance_context(design, data, res, reps),
        "has_fresh_stage": not t["fresh_goals"].empty,
        "mechanism": mech_sec.report_context(t, data.variants, mech_fig.figure_names(t), design),
        "previous": sec.previous_context(res, design),
    }
    return ctx


def _post_range(res: Results) -> str:
    o = res.tables["oscillation_per_run"]
    n = o.loc[(o["segment"] == "post") & (o["n_points"] > 0), "n_points"]
    return f"{int(n.min())}-{int(n.max())}" if len(n) else "n/a"


def render(design: Design, data: StudyData, stage: StageData, res: Results, reps: int) -> str:
    """The text of REPORT.md, its table of contents under the title."""
    text = environment().get_template("report.md.j2").render(**context(design, data, stage, res, reps))
    while "\n\n\n" in text:
        text = text.replace("\n\n\n", "\n\n")
    return text.strip("\n").replace(TOC_MARKER, table_of_contents(text)) + "\n"


TOC_MARKER = "<!-- table of contents -->"


def heading_slug(text: str, seen: dict[str, int]) -> str:
    """The anchor a code host (GitHub) gives a Markdown heading: lower case, punctuation dropped, spaces as
    hyphens, ``-1``, ``-2`` ... for a repeat (``seen`` counts the slugs so far and is updated)."""
    plain = re.sub(r"\[([^\]]*)\]\([^)]*\)", r"\1", text).replace("`", "").replace("*", "")
    slug = re.sub(r"[^\w\- ]", "", plain.strip().lower()).replace(" ", "-")
    n = seen.get(slug, 0)
    seen[slug] = n + 1
    return slug if n == 0 else f"{slug}-{n}"


def headings(text: str) -> list[tuple[int, str, str]]:
    """The headings of a Markdown text outside fenced code: ``(level, text, anchor)`` in order."""
    out, seen, fenced = [], {}, False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"^(#{1,6}) +(.+?) *$", line)):
            out.append((len(m.group(1)), m.group(2), heading_slug(m.group(2), seen)))
    return out


def table_of_contents(text: str) -> str:
    """A table of contents of the report's sections: one line per section (``##``), its subsections (``###``)
    after it, every one a link to its heading's anchor."""
    lines: list[str] = []
    for level, title, anchor in headings(text):
        link = f"[{title}](#{anchor})"
        if level == 2:
            lines.append(f"- **{link}**")
        elif level == 3 and lines:
            lines[-1] += (": " if lines[-1].endswith("**") else " · ") + link
    return "**Contents**\n\n" + "\n".join(lines) if lines else ""


# -- pages: REPORT.md and its appendix ---------------------------------------------------------------------
MAIN_PAGE = "REPORT.md"
APPENDIX_PAGE = "REPORT-appendix.md"
APPENDIX_MARKER = "<!-- appendix -->"
"""The line of the template before the sections that go to :data:`APPENDIX_PAGE` (everything after it)."""
APPENDIX_TITLE = "Appendix: per-seed curves and per-run tables"
"""The appendix's entry in the main page's contents (its link names the file: ``(REPORT-appendix.md)``)."""
LINK = re.compile(r"(\]\(|href=\")#([^)\"\s]+)([)\"])")
"""A link to an anchor of the same page: Markdown ``](#anchor)`` or HTML ``href="#anchor"``."""


@dataclass(frozen=True)
class Pages:
    """The text of REPORT.md and, when the rendered report has :data:`APPENDIX_MARKER`, of REPORT-appendix.md."""

    main: str
    appendix: str | None = None


def split_pages(text: str) -> Pages:
    """The rendered report ``text`` as its pages: all of it on one page without :data:`APPENDIX_MARKER` (a line
    of its own); with it, what comes before on the main page, its contents' entries for the sections after it
    replaced by one entry for the appendix (:func:`appendix_entry`; at the end of the page when it has no
    contents), and what comes after on the appendix page, under its own title, a link back and its own
    contents. A link to an anchor that ends up on the other page names that page (``REPORT-appendix.md#anchor``,
    ``REPORT.md#anchor``), with the anchor the heading has there (a code host numbers repeated headings per
    file)."""
    lines = text.split("\n")
    cut = next((i for i, line in enumerate(lines) if line.strip() == APPENDIX_MARKER), None)
    if cut is None:
        return Pages(text)
    head = "\n".join(lines[:cut]).strip("\n") + "\n"
    body = "\n".join(line for line in lines[cut + 1 :] if line.strip() != APPENDIX_MARKER).strip("\n") + "\n"
    old_toc = table_of_contents(text)
    title = next((t for level, t, _ in headings(head) if level == 1), "Report")
    top = f"# {title}: appendix\n\n"
    partial = " The report is PARTIAL: its first line lists the runs missing." if text.startswith(PARTIAL_MARK) else ""
    intro = (
        f"The appendix of the report, [{MAIN_PAGE}]({MAIN_PAGE}) (the findings, the summary and every verdict are "
        f"there): the per-seed curves and the long per-run tables.{partial}\n\n"
    )
    # where every anchor of the whole text is now: (page, anchor on that page)
    whole = [a for _, _, a in headings(text)]
    on_main = [(MAIN_PAGE, a) for _, _, a in headings(head)]
    on_appendix = [(APPENDIX_PAGE, a) for _, _, a in headings(top + body)[1:]]
    if len(whole) != len(on_main) + len(on_appendix):  # a heading inside the marker's line: cannot happen
        raise ValueError("the report's headings differ once split at the appendix marker")
    where = dict(zip(whole, on_main + on_appendix, strict=True))
    if old_toc and old_toc in head:
        head = head.replace(old_toc, table_of_contents(head) + "\n" + appendix_entry(body), 1)
    else:  # a report without contents: the link at the end of the main page
        head += "\n" + appendix_entry(body).removeprefix("- ") + "\n"
    main = relink(head, MAIN_PAGE, where)
    body = relink(body, APPENDIX_PAGE, where)
    toc = page_contents(top + body)
    appendix = top + intro + (toc + "\n\n" if toc else "") + body
    return Pages(main, appendix)


def page_contents(text: str) -> str:
    """The contents of a page as :func:`table_of_contents` writes them, except that subsections (``###``) before
    the page's first section (``##``), as at the top of the appendix page, get a line each instead of being
    left out."""
    lines: list[str] = []
    sections = False
    for level, title, anchor in headings(text):
        link = f"[{title}](#{anchor})"
        if level == 2:
            lines.append(f"- **{link}**")
            sections = True
        elif level == 3 and not sections:
            lines.append(f"- {link}")
        elif level == 3:
            lines[-1] += (": " if lines[-1].endswith("**") else " · ") + link
    return "**Contents**\n\n" + "\n".join(lines) if lines else ""


def appendix_entry(body: str) -> str:
    """The main page's contents entry for the appendix: a link to the page, then its sections (its ``##``
    headings, or its ``###`` ones when it has none), linked by their anchors in the whole report (which
    :func:`relink` turns into the appendix page's)."""
    found = headings(body)
    top = min((level for level, _, _ in found if level >= 2), default=2)
    sections = " · ".join(f"[{t}](#{a})" for level, t, a in found if level == top)
    entry = f"- **[{APPENDIX_TITLE} ({APPENDIX_PAGE})]({APPENDIX_PAGE})**"
    return entry + (f": {sections}" if sections else "")


def relink(text: str, page: str, where: dict[str, tuple[str, str]]) -> str:
    """``text`` (a part of page ``page``) with every link to an anchor of the whole report pointing where that
    heading is now: ``#anchor`` on its own page, ``<other page>#anchor`` on the other; other links unchanged."""

    def target(m: re.Match[str]) -> str:
        if m.group(2) not in where:
            return m.group(0)
        to, anchor = where[m.group(2)]
        return f"{m.group(1)}{'' if to == page else to}#{anchor}{m.group(3)}"

    return LINK.sub(target, text)


def write_pages(out: Path, text: str) -> Path:
    """Write the pages of the rendered report ``text`` (:func:`split_pages`) to ``out`` (atomically), removing an
    appendix page of an earlier build when this one has none. Returns the path of REPORT.md."""
    pages = split_pages(text)
    appendix = out / APPENDIX_PAGE
    for path, content in ((out / MAIN_PAGE, pages.main), (appendix, pages.appendix)):
        if content is None:
            path.unlink(missing_ok=True)
            continue
        tmp = path.with_name(f".{path.name}.tmp")
        tmp.write_text(content)
        tmp.replace(path)
    return out / MAIN_PAGE


# -- figures and files -------------------------------------------------------------------------------------
def copy_rollouts(stage: StageData, figdir: Path) -> None:
    """The rollout GIFs of the stage (as loaded), next to the report's figures."""
    for name, content in stage.gifs.items():
        figdir.mkdir(parents=True, exist_ok=True)
        (figdir / name).write_bytes(content)


CSV_FLOAT_FORMAT = "%.6g"


def csv_text(df: pd.DataFrame) -> str:
    """A table as written to ``report/data/`` (what :func:`write_csvs` writes for it)."""
    return df.to_csv(index=False, float_format=CSV_FLOAT_FORMAT, lineterminator="\n")


def write_csvs(res: Results, data: StudyData, datadir: Path) -> list[str]:
    """Every table to ``datadir/<name>.csv`` (documented columns only); returns the file names."""
    datadir.mkdir(parents=True, exist_ok=True)
    for old in datadir.glob("*.csv"):
        old.unlink()
    tables = dict(res.tables)
    tables["runs"] = data.runs
    tables["missing_runs"] = ap.missing_runs_table(data)
    tablespec.check_registered(list(tables))
    written = []
    for name in tablespec.OUTPUT_TABLES:  # the registry's order
        if name not in tables:
            continue
        fname = f"{name}.csv"
        datadict.check_documented(fname, tables[name])
        (datadir / fname).write_text(csv_text(tables[name]))
        written.append(fname)
    datadict.write_readme(
        datadir / "README.md", written, {f: list(tables[f.removesuffix(".csv")].columns) for f in written}
    )
    return written


def write_report(design: Design, allow_partial: bool = False, reps: int | None = None) -> Path:
    """Write ``design.report_dir``: REPORT.md, figures/ and data/ from the design's run folders and stage
    outputs (files only: nothing here plays a policy or steps the simulator).

    Raises :class:`study.analysis.load.StudyIncomplete` when runs are missing or rejected, unless
    ``allow_partial`` (then REPORT.md's first line says PARTIAL and lists them). ``reps`` defaults to
    ``design.bootstrap_reps``. When the template has :data:`APPENDIX_MARKER`, what follows it goes to
    REPORT-appendix.md (:func:`write_pages`). Returns the path of REPORT.md.
    """
    reps = int(reps or design.bootstrap_reps)
    data = load_study(design, allow_partial)
    stage = load_stage_outputs(design, data)
    out = design.report_dir
    res = analyze(data, stage, reps)
    figdir = out / "figures"
    if figdir.exists():
        for old in [*figdir.glob("*.png"), *figdir.glob("*.pdf"), *figdir.glob("*.gif")]:
            old.unlink()
    figures.make_figures(res, data, stage, figdir)
    copy_rollouts(stage, figdir)
    write_csvs(res, data, out / "data")
    return write_pages(out, render(design, data, stage, res, reps))


def publishes_readme(design: Design) -> bool:
    """Whether ``design``'s report is the repository's own (``report/``), whose summary and findings the
    README repeats."""
    return design.report_dir.resolve() == (design_mod.REPO_ROOT / "report").resolve()


def publish_readme(design: Design, readme: Path | None = None) -> bool:
    """The one step that writes the README: its headline table and findings regions from ``design``'s
    REPORT.md (:func:`refresh_headline`). :func:`render_notebook` calls it after building the repository's own
    report; :func:`write_report` writes only under the report folder. Returns whether the README changed."""
    report = design.report_dir / "REPORT.md"
    if not report.exists():
        raise FileNotFoundError(f"{report} does not exist: build the report first (python -m study report)")
    return refresh_headline(readme or design_mod.REPO_ROOT / "README.md", report.read_text(), readme_figure(design))


HEADLINE_START, HEADLINE_END = "<!-- headline:start -->", "<!-- headline:end -->"
FINDINGS_START, FINDINGS_END = "<!-- findings:start -->", "<!-- findings:end -->"
FIGURE_START, FIGURE_END = "<!-- figure:start -->", "<!-- figure:end -->"
README_FIGURE = "answer"
"""The report figure the README shows (``report/figures/answer.png``), once the report has drawn it."""
README_FIGURE_ALT = (
    "Left: the four cells of the collection x objective 2x2, each run's short-term risk over the common window as a "
    "dot and the cell's mean as a bar; right: every variant's mean short-term risk with its 95% interval, coloured "
    "and marked by its verdict against core, core's level dashed"
)
PARTIAL_MARK = "**PARTIAL REPORT: "


def partial_note(report_text: str, report_link: str = "report/REPORT.md") -> list[str]:
    """The README's bullet for a PARTIAL report (none for a whole one): how many of the design's runs it has, from
    its first line, and the bullets of its notice (the previous study's report, the verdicts waiting for runs)."""
    if not report_text.startswith(PARTIAL_MARK):
        return []
    first, rest = (report_text.split("\n# ", 1)[0].split("\n", 1) + [""])[:2]
    m = re.match(r"\*\*PARTIAL REPORT: (\d+) of the (\d+) runs", first)
    count = f"{m.group(1)} of the {m.group(2)} runs of the design are in it" if m else "some runs are missing"
    note = f"- **The report is PARTIAL**: {count}; the others are listed at the top of [{report_link}]({report_link})."
    return [note] + [
        "  " + line.replace("](#", f"]({report_link}#") for line in rest.splitlines() if line.startswith("- ")
    ]


README_FALLBACK = ("curves", "success curves, one panel per factor the study varies, core in every panel")
"""The figure the README shows where the design draws no :data:`README_FIGURE` (no collection x objective 2x2)."""


def readme_figure(design: Design) -> list[str]:
    """The README's figure line: the report's :data:`README_FIGURE` where it exists, else its
    :data:`README_FALLBACK`, else a sentence saying it comes with the first runs."""
    png = design.report_dir / "figures" / f"{README_FIGURE}.png"
    rel = design_mod.rel_path(png)
    if png.exists():
        return [f"![{README_FIGURE_ALT}]({rel})"]
    name, alt = README_FALLBACK
    other = design.report_dir / "figures" / f"{name}.png"
    if other.exists():
        return [f"![{alt}]({design_mod.rel_path(other)})"]
    return [f"The answer figure (`{rel}`) is drawn once the report has runs to draw it from."]


def report_findings(report_text: str, report_link: str = "report/REPORT.md") -> list[str]:
    """The bullets of the report's Findings section, their links into the report made relative to the README
    (``(#anchor)`` becomes ``(<report_link>#anchor)``)."""
    if "## Findings" not in report_text:
        return []
    body = report_text.split("## Findings", 1)[1].split("\n## ", 1)[0]
    return [line.replace("](#", f"]({report_link}#") for line in body.splitlines() if line.startswith("- ")]


ABSTRACT_HEADING = "## Abstract"


def report_abstract(report_text: str, report_link: str = "report/REPORT.md") -> list[str]:
    """The bullets of the report's Abstract (with their continuation lines), links into the report made relative to
    the README; empty when the report has no abstract (no converged core run yet)."""
    if ABSTRACT_HEADING not in report_text:
        return []
    body = report_text.split(ABSTRACT_HEADING, 1)[1].split("\n## ", 1)[0]
    out = []
    for line in body.splitlines():
        if line.startswith("- ") or (out and line.startswith("  ") and line.strip()):
            out.append(line.replace("](#", f"]({report_link}#"))
        elif out and not line.strip():
            break
    return out


def _tables(text: str) -> list[list[str]]:
    """The Markdown tables of ``text``, each as its lines."""
    tables: list[list[str]] = []
    current: list[str] = []
    for line in text.splitlines():
        if line.startswith("|"):
            current.append(line.rstrip())
        elif current:
            tables.append(current)
            current = []
    return tables + ([current] if current else [])


def headline_table(report_text: str) -> list[str]:
    """The README's headline table: the last table of the report's Abstract (every change against core) when it
    has one, else the first table of its Summary."""
    if ABSTRACT_HEADING in report_text:
        found = _tables(report_text.split(ABSTRACT_HEADING, 1)[1].split("\n## ", 1)[0])
        if found:
            return found[-1]
    found = _tables(report_text.split("## Summary", 1)[-1])
    return found[0] if found else []


def _region(text: str, start: str, end: str, lines: list[str]) -> str:
    """``text`` with the lines between the markers ``start`` and ``end`` replaced (unchanged without them)."""
    if start not in text or end not in text:
        return text
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + "\n" + "\n".join(lines) + "\n" + end + tail


def refresh_headline(readme: Path, report_text: str, figure_lines: list[str] | None = None) -> bool:
    """Replace the table between README's headline markers with the report's headline table
    (:func:`headline_table`), the bullets between its findings markers with the report's abstract, or its findings
    while it has none (after the PARTIAL note of :func:`partial_note`, when the report is partial) and, given
    ``figure_lines``, the lines between its figure markers (atomically).

    Returns whether the README changed; a region without its markers is left alone.
    """
    if not readme.exists():
        return False
    old = readme.read_text()
    new = _region(old, HEADLINE_START, HEADLINE_END, headline_table(report_text))
    bullets = report_abstract(report_text) or report_findings(report_text)
    new = _region(new, FINDINGS_START, FINDINGS_END, partial_note(report_text) + bullets)
    if figure_lines is not None:
        new = _region(new, FIGURE_START, FIGURE_END, figure_lines)
    if new == old:
        return False
    tmp = readme.with_name(f".{readme.name}.tmp")
    tmp.write_text(new)
    tmp.replace(readme)
    return True


def timed_write(design: Design, **kwargs: Any) -> BuildInfo:
    """:func:`write_report` and its wall time."""
    t0 = time.perf_counter()
    path = write_report(design, **kwargs)
    return BuildInfo(time.perf_counter() - t0, path)


NOTEBOOK_ONLY = "notebook-only"
"""The tag of the report notebook's cells that only the notebook shows (its own heading, what it built)."""
APPENDIX_CELL = "appendix"
"""The tag of the report notebook's cell that shows REPORT-appendix.md: REPORT-appendix.html is made of that cell,
REPORT.html of the others."""
IMAGE = re.compile(r"!\[((?:[^\[\]]|\[[^\[\]]*\])*)\]\(([^()\s]+)\)")
"""A Markdown image ``![alt](path)`` (its alt text may hold one level of brackets)."""


def html_name(page: str) -> str:
    """The HTML file of a report page: ``REPORT.html`` for ``REPORT.md``."""
    return page.removesuffix(".md") + ".html"


def is_local(ref: str) -> bool:
    """Whether a link or image source is a path relative to the page (no scheme, no host, no bare anchor)."""
    return bool(ref) and not re.match(r"^(?:[a-z][a-z0-9+.-]*:|//|#|/)", ref, re.IGNORECASE)


def data_uri(path: Path) -> str:
    """The file ``path`` as a ``data:`` URI (its type from its suffix), to embed it in a page."""
    mime = mimetypes.guess_type(path.name)[0] or "application/octet-stream"
    return f"data:{mime};base64,{base64.b64encode(path.read_bytes()).decode()}"


def media_html(line: str, folder: Path) -> str | None:
    """A Markdown line of nothing but images of files under ``folder`` (a figure, or the rollout GIFs side by
    side) as HTML with the images embedded, each remembering its file in ``data-file``; None for any other line.
    A lone PNG is a figure (``class="figure"``: the column's width)."""
    s = line.strip()
    found = [(m.group(1), m.group(2)) for m in IMAGE.finditer(s)]
    if (
        not found
        or IMAGE.sub("", s).strip()
        or not all(is_local(r) and (folder / unquote(r)).is_file() for _, r in found)
    ):
        return None
    figure_class = ' class="figure"' if len(found) == 1 and found[0][1].lower().endswith(".png") else ""
    images = [
        f'<img src="{data_uri(folder / unquote(ref))}" alt="{escape(alt)}" data-file="{escape(ref)}"{figure_class}>'
        for alt, ref in found
    ]
    return images[0] if len(images) == 1 else "<p>" + " ".join(images) + "</p>"


def page_outputs(page: Path) -> list[dict[str, str]]:
    """What the report notebook displays for one page (REPORT.md or REPORT-appendix.md): its Markdown in chunks,
    each line of images between them as HTML with the images embedded (:func:`media_html`), so that the notebook
    and the HTML made from it show every figure and GIF without the files beside them. Each item is a display
    bundle (``IPython.display.display(item, raw=True)``)."""
    out: list[dict[str, str]] = []
    chunk: list[str] = []
    for line in page.read_text().splitlines():
        media = media_html(line, page.parent)
        if media is None:
            chunk.append(line)
            continue
        if chunk:
            out.append({"text/markdown": "\n".join(chunk)})
            chunk = []
        out.append({"text/html": media})
    if chunk:
        out.append({"text/markdown": "\n".join(chunk)})
    return out


def embed_media(soup: Any, folder: Path) -> None:
    """Embed in the page every image it shows from a file under ``folder`` (a ``data:`` URI), and point every
    link to such a file at the image on the page (``#media-...``), so that a copy of the page alone shows them
    all. A link to a file the page does not show (a figure's PDF) stays as it is."""
    shown: dict[str, Any] = {}
    for img in soup.find_all("img", src=True):
        src = str(img["src"])
        if is_local(src) and (folder / unquote(src)).is_file():
            img["data-file"] = src
            img["src"] = data_uri(folder / unquote(src))
        if img.get("data-file"):
            shown.setdefault(str(img["data-file"]), img)
    for link in soup.find_all("a", href=True):
        img = shown.get(str(link["href"]))
        if img is None:
            continue
        if not img.get("id"):
            img["id"] = "media-" + re.sub(r"[^\w-]+", "-", str(img["data-file"])).strip("-")
        link["href"] = f"#{img['id']}"


def relink_html(soup: Any) -> None:
    """Point the page's links to the other report page at its HTML: ``REPORT-appendix.md#x`` becomes
    ``REPORT-appendix.html#x`` and ``REPORT.md#x`` ``REPORT.html#x``."""
    for link in soup.find_all("a", href=True):
        path, sep, anchor = str(link["href"]).partition("#")
        if path in (MAIN_PAGE, APPENDIX_PAGE):
            link["href"] = html_name(path) + sep + anchor


def write_html(notebook: Path, html: Path, title: str | None = None, appendix: bool = False) -> Path:
    """An HTML rendering of an executed notebook that works offline: the code cells and the cells tagged
    :data:`NOTEBOOK_ONLY` hidden, no script loaded from the network, every image embedded and the links to its
    files pointed at the images (:func:`embed_media`, files under the folder of ``html``), the page titled
    ``title`` (default: the first level-1 heading), every heading's anchor the one a code host gives it in the
    page's Markdown, so that the table of contents links work in both, and links to the other report page
    pointed at its HTML. ``appendix``: the page of the cell tagged :data:`APPENDIX_CELL` (REPORT-appendix.html),
    else of all the other cells (REPORT.html). The reading measure is the template's CSS
    (``templates/report.html.j2``)."""
    import nbformat
    from bs4 import BeautifulSoup
    from nbconvert import HTMLExporter
    from traitlets.config import Config

    nb = nbformat.read(str(notebook), as_version=4)
    nb.cells = [c for c in nb.cells if (APPENDIX_CELL in c.get("metadata", {}).get("tags", [])) == appendix]
    config = Config()
    config.TagRemovePreprocessor.enabled = True
    config.TagRemovePreprocessor.remove_cell_tags = {NOTEBOOK_ONLY}
    exporter = HTMLExporter(
        config=config,
        template_file=str(TEMPLATES / "report.html.j2"),
        exclude_input=True,
        exclude_input_prompt=True,
        exclude_output_prompt=True,
    )
    soup = BeautifulSoup(exporter.from_notebook_node(nb)[0], features="html.parser")
    seen: dict[str, int] = {}
    for h in soup.find_all(re.compile(r"^h[1-6]$")):
        for link in h.select("a.anchor-link"):
            link.decompose()
        h["id"] = heading_slug(h.get_text().strip(), seen)
    embed_media(soup, html.parent)
    relink_html(soup)
    first = soup.find("h1")
    name = title or (first.get_text().strip() if first is not None else html.stem)
    if soup.title is not None:
        soup.title.string = name
    tmp = html.with_name(f".{html.name}.tmp")
    tmp.write_text(str(soup))
    tmp.replace(html)
    return html


def write_html_pages(notebook: Path, folder: Path) -> Path:
    """REPORT.html from the executed report ``notebook`` and, when ``folder`` has REPORT-appendix.md,
    REPORT-appendix.html from its appendix cell (an appendix page of an earlier build is removed when there is
    none now). Returns the path of REPORT.html."""
    html = write_html(notebook, folder / html_name(MAIN_PAGE))
    appendix = folder / html_name(APPENDIX_PAGE)
    if (folder / APPENDIX_PAGE).exists():
        write_html(notebook, appendix, appendix=True)
    else:
        appendix.unlink(missing_ok=True)
    return html


def render_notebook(design: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
    """Execute ``notebooks/report.py`` for ``design`` (which writes the report) to ``<report_dir>/report.ipynb``,
    then write ``<report_dir>/REPORT.html`` (and REPORT-appendix.html when the report has an appendix page) with
    the code hidden (:func:`write_html_pages`), and, for the repository's own report, the README's summary and
    findings (:func:`publish_readme`).

    Checks the runs first, so that a missing run stops here with the list (unless ``allow_partial``).
    """
    from study.notebooks import execute_notebook

    load_study(design, allow_partial)
    out = design.report_dir / "report.ipynb"
    params = {
        "design": design.name,
        "results_root": str(design.results_root),
        "report_dir": str(design.report_dir),
        "allow_partial": allow_partial,
        "reps": reps,
    }
    execute_notebook("report", out, params)
    html = write_html_pages(out, design.report_dir)
    if publishes_readme(design):
        publish_readme(design)
    return out, html
