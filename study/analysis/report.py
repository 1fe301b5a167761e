"""Build ``report/``: REPORT.md, figures (PNG + PDF) and data (CSVs + data dictionary) from the run outputs and the
stage outputs, reading files only.

Every number in REPORT.md is formatted from the tables of :func:`study.analysis.analyze.analyze`, which are the
same tables written to ``data/``; every verdict comes from a rule in code. The prose is the template
``templates/report.md.j2``; its tables and generated sentences come from :mod:`study.analysis.sections` and
:mod:`study.analysis.appendix`; this module renders it, draws the figures and writes the files.
"""

from __future__ import annotations

import math
import re
import shutil
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2
import numpy as np
import pandas as pd

from study import design as design_mod
from study.analysis import appendix as ap
from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import datadict, figures, tablespec, views
from study.analysis import findings as fi
from study.analysis import inference as inf
from study.analysis import mechanism as mech
from study.analysis import mechanism_figures as mech_fig
from study.analysis import oscillation as osc
from study.analysis import sections as sec
from study.analysis.analyze import SMOOTH, Results, analyze
from study.analysis.markdown import (
    figure,
    fmt,
    listing,
    md_table,
    number_word,
    pct,
    pvalue,
)
from study.analysis.stats import LAST_K, THRESHOLD
from study.analysis.tables import StageData, StudyData, load_stage_outputs, load_study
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
    ctx |= {
        "headline": md_table(sec.HEADLINE_HEADER, sec.headline_rows(res)),
        "summary": sec.summary_lines(res),
        "findings": fi.findings(t, len(design.seeds), res.margin),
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
        "mechanism": mech.report_context(t, data.variants, mech_fig.figure_names(t), design),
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


# -- figures and files -------------------------------------------------------------------------------------
def copy_rollouts(stage: StageData, figdir: Path) -> None:
    """The rollout GIFs of the stage, next to the report's figures."""
    for _, r in stage.rollouts.iterrows():
        if r["gif"] and (stage.rollouts_dir / r["gif"]).exists():
            figdir.mkdir(parents=True, exist_ok=True)
            shutil.copyfile(stage.rollouts_dir / r["gif"], figdir / r["gif"])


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
    datadict.write_readme(datadir / "README.md", written)
    return written


def write_report(design: Design, allow_partial: bool = False, reps: int | None = None) -> Path:
    """Write ``design.report_dir``: REPORT.md, figures/ and data/ from the design's run folders and stage
    outputs (files only: nothing here plays a policy or steps the simulator).

    Raises :class:`study.analysis.tables.StudyIncomplete` when runs are missing or rejected, unless
    ``allow_partial`` (then REPORT.md's first line says PARTIAL and lists them). ``reps`` defaults to
    ``design.bootstrap_reps``. Returns the path of REPORT.md.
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
    report = out / "REPORT.md"
    tmp = report.with_name(".REPORT.md.tmp")
    text = render(design, data, stage, res, reps)
    tmp.write_text(text)
    tmp.replace(report)
    return report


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
README_FIGURE = "curves"
"""The report figure the README shows (``report/figures/curves.png``), once the report has drawn it."""
README_FIGURE_ALT = (
    "Small multiples of the success rate over training, one panel per factor the study varies: core in black in "
    "every panel, the variants of that factor in colour, IQM over the seeds with shaded 95% intervals, zoomed to "
    "where the curves oscillate"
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


def readme_figure(design: Design) -> list[str]:
    """The README's figure line: the report's :data:`README_FIGURE` where it exists, else a sentence saying it
    comes with the first runs."""
    png = design.report_dir / "figures" / f"{README_FIGURE}.png"
    rel = design_mod.rel_path(png)
    if png.exists():
        return [f"![{README_FIGURE_ALT}]({rel})"]
    return [f"The success curves (`{rel}`) are drawn once the report has runs to draw them from."]


def report_findings(report_text: str, report_link: str = "report/REPORT.md") -> list[str]:
    """The bullets of the report's Findings section, their links into the report made relative to the README
    (``(#anchor)`` becomes ``(<report_link>#anchor)``)."""
    if "## Findings" not in report_text:
        return []
    body = report_text.split("## Findings", 1)[1].split("\n## ", 1)[0]
    return [line.replace("](#", f"]({report_link}#") for line in body.splitlines() if line.startswith("- ")]


def _region(text: str, start: str, end: str, lines: list[str]) -> str:
    """``text`` with the lines between the markers ``start`` and ``end`` replaced (unchanged without them)."""
    if start not in text or end not in text:
        return text
    head, rest = text.split(start, 1)
    _, tail = rest.split(end, 1)
    return head + start + "\n" + "\n".join(lines) + "\n" + end + tail


def refresh_headline(readme: Path, report_text: str, figure_lines: list[str] | None = None) -> bool:
    """Replace the table between README's headline markers with the report summary's first table, the bullets
    between its findings markers with the report's findings (after the PARTIAL note of :func:`partial_note`, when
    the report is partial) and, given ``figure_lines``, the lines between its figure markers (atomically).

    Returns whether the README changed; a region without its markers is left alone.
    """
    if not readme.exists():
        return False
    old = readme.read_text()
    summary = report_text.split("## Summary", 1)[-1]
    table: list[str] = []
    for line in summary.splitlines():
        if line.startswith("|"):
            table.append(line.rstrip())
        elif table:
            break
    new = _region(old, HEADLINE_START, HEADLINE_END, table)
    new = _region(new, FINDINGS_START, FINDINGS_END, partial_note(report_text) + report_findings(report_text))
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


def write_html(notebook: Path, html: Path, title: str | None = None) -> Path:
    """An HTML rendering of an executed notebook that works offline: the code cells and the cells tagged
    :data:`NOTEBOOK_ONLY` hidden, no script loaded from the network, the page titled ``title`` (default: the
    first level-1 heading), and every heading's anchor the one a code host gives it in REPORT.md, so that the
    table of contents links work in both."""
    import nbformat
    from bs4 import BeautifulSoup
    from nbconvert import HTMLExporter
    from traitlets.config import Config

    nb = nbformat.read(str(notebook), as_version=4)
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
    first = soup.find("h1")
    name = title or (first.get_text().strip() if first is not None else html.stem)
    if soup.title is not None:
        soup.title.string = name
    tmp = html.with_name(f".{html.name}.tmp")
    tmp.write_text(str(soup))
    tmp.replace(html)
    return html


def render_notebook(design: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
    """Execute ``notebooks/report.py`` for ``design`` (which writes the report) to ``<report_dir>/report.ipynb``,
    then write ``<report_dir>/REPORT.html`` with the code hidden, and, for the repository's own report, the
    README's summary and findings (:func:`publish_readme`).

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
    html = write_html(out, design.report_dir / "REPORT.html")
    if publishes_readme(design):
        publish_readme(design)
    return out, html
