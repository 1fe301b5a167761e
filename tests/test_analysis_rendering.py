"""The report's rendering on a synthetic study: every view renders the rows of its result table, the sections'
and the appendix's tables and sentences agree with the result tables, the statistics the report shows come from
``analyze``, a new output table and a new figure each take one registration (docs/extending.md), and the
README is written by its own step only."""

import dataclasses
import re
import shutil

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import pytest  # noqa: E402
import synthetic as sy  # noqa: E402

from study import design as design_mod  # noqa: E402
from study import schema
from study.analysis import abstract, figures, load, tablespec, views  # noqa: E402
from study.analysis import analyze as an  # noqa: E402
from study.analysis import appendix as ap  # noqa: E402
from study.analysis import implementation as impl  # noqa: E402
from study.analysis import report as rp  # noqa: E402
from study.analysis import sections as sec  # noqa: E402
from study.analysis.load import load_stage_outputs, load_study  # noqa: E402
from study.analysis.markdown import parse_tables, pct  # noqa: E402

VARIANTS = ("core", "final_k1", "sb3_core", "large_buffer")
SEEDS = (3, 10, 42)
MISSING = ("large_buffer", 42)
VIEW_SOURCES = {
    "primary": "primary",
    "primary_short": "primary",
    "claims": "claims",
    "probability_of_improvement": "probability_of_improvement",
    "dispersion": "oscillation_per_run",
    "fresh_goals_summary": "fresh_goals_summary",
    "fresh_goals": "fresh_goals",
    "across_runs": "across_runs",
    "manipulation_checks": "manipulation_checks",
    "margin_correlations": "margin_correlations",
    "margin_drops": "margin_drops",
    "dose_response_aggregate": "dose_response_aggregate",
    "event_aligned": "event_aligned",
    "implementations": "implementations",
    "per_run": "per_run",
    "oscillation_per_run": "oscillation_per_run",
    "rollouts": "rollouts",
    "reachability": "reachability",
}
"""The views of a result table and the table they render (the others render frames built in the appendix)."""


@pytest.fixture(scope="module")
def built(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("rendering")
    with pytest.MonkeyPatch.context() as mp:
        folder = sy.write_ablations(tmp / "ablations")
        for name in ("final_k1", "sb3_core"):
            shutil.copyfile(design_mod.REPO_ROOT / "ablations" / f"{name}.toml", folder / f"{name}.toml")
        mp.setattr(design_mod, "ABLATIONS_DIR", folder)
        d = sy.synthetic_design(tmp, variants=VARIANTS, seeds=SEEDS)
        sy.write_study(d, skip=(MISSING,))
        data = load_study(d, allow_partial=True)
        stage = load_stage_outputs(d, data)
        res = an.analyze(data, stage, 30)
        yield d, data, stage, res


def _only_table(md: str) -> tuple[list[str], list[list[str]]]:
    tables = parse_tables(md)
    assert len(tables) == 1, md
    return tables[0][1], tables[0][2]


def test_every_view_renders_the_rows_it_keeps(built):
    _, _, _, res = built
    assert set(VIEW_SOURCES) | {"runs", "missing_runs", "variants", "data_dictionary", "screen_short"} == set(
        views.VIEWS
    )
    for name, source in VIEW_SOURCES.items():
        df, view = res.tables[source], views.VIEWS[name]
        header, rows = _only_table(views.table(df, name, dose_label="dose"))
        assert header == [c.header.format(dose_label="dose") for c in view.columns], name
        kept = view.rows(df) if view.rows is not None else df
        assert len(rows) == len(kept), name
        assert all(len(r) == len(header) for r in rows), name
    short = abstract.screen_rows(res.tables)  # the screen's verdicts beside the aggregate's risks: core first
    header, rows = _only_table(views.table(short, "screen_short"))
    assert len(rows) == len(short) and rows[0][0] == "`core`" and rows[0][-1] == "(baseline)"


def test_views_format_their_cells_from_the_row(built):
    _, _, _, res = built
    _, rows = _only_table(views.table(res.tables["implementations"], "implementations"))
    impl_t = res.tables["implementations"]
    assert [r[0] for r in rows] == [f"`sb3_core` vs `{b}`" for b in impl_t["baseline"]]
    assert [r[-1] for r in rows] == [
        f"{n} vs {m}" for n, m in zip(impl_t["n_runs"], impl_t["n_runs_baseline"], strict=True)
    ]
    o = res.tables["oscillation_per_run"]
    w = o[o["segment"] == "window"]
    _, rows = _only_table(views.table(o, "dispersion"))
    untested = [r for r, p in zip(rows, w["p_value"], strict=True) if not np.isfinite(p)]
    assert all(r[3:] == ["n/a"] * 6 and "0.9" in r[2] for r in untested)
    with pytest.raises(KeyError, match="no view 'nope'"):
        views.table(o, "nope")


def test_headline_rows_count_each_variants_runs(built):
    _, data, _, res = built
    rows = sec.headline_rows(res)
    assert [r[0] for r in rows] == list(res.variants)
    counts = data.runs.groupby("variant").size()
    assert {r[0]: int(r[1]) for r in rows} == {v: int(counts[v]) for v in res.variants}
    assert {r[0]: r[-1] for r in rows}["core"] == "(baseline)"


def test_the_summary_puts_every_screened_variant_in_one_list(built):
    _, _, _, res = built
    lines = sec.summary_lines(res)
    buckets = ("removes", "reduces", "worsens", "uncorrected", "same", "unmeasured")
    named = [re.match(r"`([^`]+)`", s).group(1) for b in buckets for s in lines[b]]
    sc = res.tables["screen"]
    assert sorted(named) == sorted(sc.loc[sc["segment"] == "window", "variant"])


def test_claim_lists_name_every_claim_once(built):
    _, _, _, res = built
    c = res.tables["claims"]
    lists = sec.claim_lists(c)
    assert set(c["verdict"]) <= set(lists)  # no claim is left out of the summary's lists
    for verdict, listed in lists.items():
        mine = [str(x) for x in c.loc[c["verdict"] == verdict, "claim"]]
        assert listed == (", ".join(mine) or "none")


def test_the_appendix_names_the_missing_run_and_every_run(built):
    d, data, _, res = built
    assert "large_buffer seed 42 (missing)" in ap.partial_banner(data)
    prov = ap.provenance_context(d, data, res, 30)
    _, missing = _only_table(prov["missing"])
    assert [r[:3] for r in missing] == [["large_buffer", "42", "missing"]]
    _, runs = _only_table(prov["table"])
    assert sorted((r[0], int(r[1])) for r in runs) == sorted(zip(data.runs["variant"], data.runs["seed"], strict=True))
    _, variants = _only_table(ap.setup_context(data)["variant_table"])
    assert [r[0] for r in variants] == [f"`{v}`" for v in d.variants]


def test_the_compute_paragraph_states_the_compute_table(built):
    _, _, _, res = built
    q = dict(zip(res.tables["compute"]["quantity"], res.tables["compute"]["value"], strict=True))
    c = ap.compute_context(res)
    assert c["runs"] == q["runs_finished"] and c["wall_h"] == f"{float(q['run_wall_s_sum']) / 3600:.1f}"
    pair = {(p["ours"], p["other"]): p for p in c["pairs"]}[("final_k1", "sb3_core")]
    assert pair["ours_min"] == f"{float(q['core_s_final_k1']) / 60:.1f}"
    assert ("core", "sb3_core") not in {(p["ours"], p["other"]) for p in c["pairs"]}
    assert ap.compute_context(dataclasses.replace(res, tables={})) is None


def test_analyze_computes_the_statistics_the_report_shows(built):
    d, data, _, res = built
    cov = an.bootstrap_coverage(len(d.seeds), np.random.default_rng(an.REPORT_SEED + 1))
    assert res.bootstrap_coverage == cov and 0.5 < cov < 0.95  # three runs: the bootstrap is optimistic
    assert sec.few_runs_context(data, res)["coverage"] == pct(cov)
    t = res.tables["implementations"]
    assert list(t.columns) == list(tablespec.columns("implementations"))
    assert set(t["baseline"]) == {"final_k1", "core"} and len(t) == 2 * len(impl.METRICS)
    pr = res.tables["per_run"]
    final = t[t["metric"] == impl.METRICS[0][0]].set_index("baseline")
    for b in ("final_k1", "core"):
        assert final.loc[b, "baseline_mean"] == pytest.approx(pr.loc[pr["variant"] == b, "final_last5"].mean())
        assert final.loc[b, "variant_mean"] == pytest.approx(pr.loc[pr["variant"] == "sb3_core", "final_last5"].mean())


def test_a_table_that_is_computed_but_not_registered_stops_the_build(built, tmp_path):
    _, data, _, res = built
    extra = dataclasses.replace(res, tables={**res.tables, "late_summary": pd.DataFrame({"variant": ["core"]})})
    with pytest.raises(KeyError, match="late_summary"):
        rp.write_csvs(extra, data, tmp_path / "data")
    assert not (tmp_path / "data" / "late_summary.csv").exists()


def test_a_new_table_is_one_registry_entry_one_view_and_one_template_line(built, tmp_path, monkeypatch):
    """What docs/extending.md says to do for a new table, done in a temporary copy of the template."""
    d, _, _, _ = built
    d2 = dataclasses.replace(d, report_dir=tmp_path / "report")
    original = rp.analyze

    def with_summary(data, stage, reps):
        res = original(data, stage, reps)
        res.tables["late_summary"] = an.late_diagnostics_summary(res.tables["late_diagnostics"])
        return res

    monkeypatch.setattr(rp, "analyze", with_summary)
    monkeypatch.setattr(figures, "FIGURES", {})  # no figure needed here
    columns = {"variant": ("-", "variant name"), "n_runs": ("runs", "runs averaged")}
    columns |= {c: ("as in train.csv", f"mean of {c} over the runs") for c in an.LATE_COLUMNS}
    monkeypatch.setitem(tablespec.OUTPUT_TABLES, "late_summary", ("Late diagnostics per variant.", columns))
    monkeypatch.setitem(
        views.VIEWS,
        "late_summary",
        views.View((views.Col("variant", "variant"), views.Col("runs", lambda r: str(r["n_runs"])))),
    )
    templates = tmp_path / "templates"
    shutil.copytree(rp.TEMPLATES, templates)
    j2 = templates / "report.md.j2"
    text = j2.read_text()
    assert text.count("### Training diagnostics\n") == 1
    j2.write_text(
        text.replace(
            "### Training diagnostics\n",
            '### Late summary\n\n{{ t.late_summary | table("late_summary") }}\n### Training diagnostics\n',
        )
    )
    monkeypatch.setattr(rp, "TEMPLATES", templates)
    report = rp.write_report(d2, allow_partial=True, reps=20).read_text()
    csv = pd.read_csv(d2.report_dir / "data" / "late_summary.csv")
    logged = {c for c in an.LATE_COLUMNS if c in schema.TRAIN.required(2)}  # the synthetic runs log no instrument
    assert set(csv["variant"]) == set(VARIANTS) and logged <= set(csv.columns)
    assert "## `late_summary.csv`" in (d2.report_dir / "data" / "README.md").read_text()
    _, rows = parse_tables(report[report.index("### Late summary") :])[0][1:]
    assert rows == [[v, str(n)] for v, n in zip(csv["variant"], csv["n_runs"], strict=True)]


def test_a_new_figure_is_one_registered_function(built, tmp_path, monkeypatch):
    """What docs/extending.md says to do for a new figure, on the synthetic study's results."""
    d, data, stage, res = built
    monkeypatch.setattr(figures, "FIGURES", {})

    @figures.register("late_alpha")
    def build_late_alpha(f: figures.FigureInput):
        late = f.res.tables["late_diagnostics"].groupby("variant", sort=False)["alpha"].mean()
        fig, ax = plt.subplots(figsize=(figures.WIDTH, 3))
        ax.bar(list(late.index), late.to_numpy(float), color=[f.colors[v] for v in late.index])
        yield "late_alpha", fig

    with pytest.raises(ValueError, match="registered twice"):
        figures.register("late_alpha")(build_late_alpha)
    out = figures.make_figures(res, data, stage, tmp_path / "figures")
    assert out == [tmp_path / "figures" / "late_alpha.png"]
    assert (tmp_path / "figures" / "late_alpha.pdf").stat().st_size > 0
    empty = dataclasses.replace(res, variants=[])
    assert figures.make_figures(empty, data, stage, tmp_path / "none") == []  # needs results by default


def test_every_figure_the_template_names_has_a_builder():
    """A figure the template shows under a fixed name is drawn by a registered builder of that name (the
    per-variant ones, ``seeds_<v>``, ``events_<v>``, ``dose_response_<h>``, by the builder of the prefix)."""
    text = (rp.TEMPLATES / "report.md.j2").read_text()
    fixed = set(re.findall(r'figure\("([a-z_]+)",', text))
    prefixed = {p.rstrip("_") for p in re.findall(r'figure\("([a-z_]+_)" ~', text)}
    assert fixed and prefixed
    assert prefixed <= set(figures.FIGURES)
    assert fixed <= {n for f in figures.FIGURES.values() for n in f.files}


def test_the_readme_is_written_by_its_own_step_only(built, tmp_path, monkeypatch):
    d, _, _, _ = built
    readme = tmp_path / "README.md"
    before = f"# x\n{rp.HEADLINE_START}\nold\n{rp.HEADLINE_END}\n{rp.FINDINGS_START}\n- old\n{rp.FINDINGS_END}\n"
    readme.write_text(before)
    monkeypatch.setattr(design_mod, "REPO_ROOT", tmp_path)
    monkeypatch.setattr(figures, "FIGURES", {})
    own = dataclasses.replace(d, report_dir=tmp_path / "report")
    assert rp.publishes_readme(own) and not rp.publishes_readme(d)
    report = rp.write_report(own, allow_partial=True, reps=20).read_text()
    assert readme.read_text() == before  # building the report leaves the README alone
    assert rp.publish_readme(own)
    region = readme.read_text().split(rp.HEADLINE_START)[1].split(rp.HEADLINE_END)[0].strip().splitlines()
    # the abstract's table of every change against core, else the summary's first table
    source = report.split("## Abstract", 1)[1] if "## Abstract" in report else report.split("## Summary", 1)[1]
    lines = source.split("\n## ", 1)[0].splitlines()
    starts = [
        i for i, line in enumerate(lines) if line.startswith("|") and (i == 0 or not lines[i - 1].startswith("|"))
    ]
    start = starts[-1] if "## Abstract" in report else starts[0]
    assert region == lines[start : start + len(region)] and len(region) == 2 + len(VARIANTS)
    findings = readme.read_text().split(rp.FINDINGS_START)[1].split(rp.FINDINGS_END)[0].strip().splitlines()
    assert findings[0].startswith("- **The report is PARTIAL**: ") == report.startswith(rp.PARTIAL_MARK)
    bullets = rp.report_abstract(report) or rp.report_findings(report)
    assert findings == rp.partial_note(report) + bullets and "- old" not in findings
    assert not rp.publish_readme(own)  # unchanged the second time


def test_the_known_differences_are_the_docs_table(tmp_path):
    diffs = load.known_differences()
    doc = load.DIFFERENCES_DOC.read_text()
    section = doc.split(load.DIFFERENCES_HEADING, 1)[1]
    assert list(diffs.columns) == parse_tables(section)[0][1] and len(diffs) == len(parse_tables(section)[0][2])
    bad = tmp_path / "implementations.md"
    bad.write_text(f"# t\n\n{load.DIFFERENCES_HEADING}\n\n| a | b |\n|---|---|\n| 1 | 2 |\n| 1 | 2 | 3 |\n")
    with pytest.raises(ValueError, match="implementations.md line 8: 3 cells"):
        load.known_differences(bad)
    assert load.known_differences(tmp_path / "absent.md").empty
