"""The report builds from synthetic run folders; missing runs are listed; CSVs and REPORT.md agree; every table
renders; the report is built from files only (no torch, no simulator)."""

import dataclasses
import json
import re
import subprocess
import sys

import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study import stages
from study.analysis import datadict
from study.analysis import inference as inf
from study.analysis.load import StudyIncomplete, check_run, expected_run, load_study
from study.analysis.markdown import parse_tables
from study.analysis.report import heading_slug, publish_readme, screen_smallest_p, write_report

VARIANTS = ("core", "large_buffer", "fixed_alpha")
SEEDS = (3, 10)
MISSING = ("fixed_alpha", 10)
BLOCKED = ("torch", "mujoco", "gymnasium", "gymnasium_robotics", "agents")
NO_IMPORT = (
    "import sys\n"
    "class Block:\n"
    "    def find_spec(self, name, path=None, target=None):\n"
    f"        if name.split('.')[0] in {BLOCKED!r}:\n"
    "            raise ImportError(f'the report imported {name}')\n"
    "sys.meta_path.insert(0, Block())\n"
)
"""A prelude under which importing torch, the simulator or the agents raises."""


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
        d = sy.synthetic_design(tmp, variants=VARIANTS, seeds=SEEDS)
        sy.write_study(d, skip=(MISSING,))
        write_previous(d)
        report = write_report(d, allow_partial=True, reps=50)
    yield d, report


def write_previous(d: design_mod.Design) -> None:
    """The previous study's tables: claim 3 (oscillation) with the opposite verdict, a screen row of a variant
    with runs and one of a variant this study has none of yet."""
    claims = {"claim": "3", "text": "Success oscillates late in training (core).", "measured": "2 of 2 runs oscillate"}
    claims |= {"value": 1.0, "ci_low": None}
    screen = {"segment": "window", "baseline": "core", "n_runs": 5, "n_runs_baseline": 5, "difference": -0.1}
    d.previous_dir.mkdir(parents=True)
    pd.DataFrame([claims | {"ci_high": None, "verdict": "previous verdict"}]).to_csv(
        d.previous_dir / "claims.csv", index=False
    )
    rows = [screen | {"variant": "large_buffer", "effect": "higher"}, screen | {"variant": "per", "effect": "lower"}]
    cols = ["ci_low", "ci_high", "p_two_sided", "p_adjusted"]
    pd.DataFrame(rows).assign(**dict.fromkeys(cols, 0.5)).to_csv(d.previous_dir / "screen.csv", index=False)


@pytest.fixture
def ablations(tmp_path, monkeypatch):
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp_path / "ablations"))
    return tmp_path


def test_missing_run_stops_the_build_by_default(study):
    d, _ = study
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", d.results_root.parent / "ablations")
        with pytest.raises(StudyIncomplete, match="fixed_alpha seed 10 missing"):
            load_study(d)


def test_partial_report_says_so_first_and_lists_the_missing_run(study):
    d, report = study
    text = report.read_text()
    first = text.splitlines()[0]
    assert "PARTIAL" in first and "fixed_alpha seed 10 (missing)" in first
    assert "| fixed_alpha | 10 | missing |" in pages(report)
    missing = pd.read_csv(d.report_dir / "data" / "missing_runs.csv")
    assert missing[["variant", "seed"]].values.tolist() == [list(MISSING)]
    per_run = pd.read_csv(d.report_dir / "data" / "per_run.csv")
    assert len(per_run) == len(d.runs()) - 1


def pages(report) -> str:
    """REPORT.md and, after it, its appendix page REPORT-appendix.md (when the report has one)."""
    appendix = report.with_name("REPORT-appendix.md")
    return report.read_text() + ("\n" + appendix.read_text() if appendix.exists() else "")


def test_sections_in_order_summary_first_and_an_appendix(study):
    _, report = study
    text = pages(report)
    heads = [h for h in text.splitlines() if h.startswith("## ") and h != "## Abstract"]
    assert report.read_text().index("## Abstract") < report.read_text().index("## Findings")  # the answer first
    assert "## Appendix" not in report.read_text()  # the appendix is a page of its own
    assert heads == [
        "## Findings",
        "## Summary",
        "## Results",
        "## Oscillations",
        "## Hypotheses",
        "## The mechanism: margin, coverage or objective",
        "## The paper's claims",
        "## Against the previous study",
        "## Appendix",
    ]
    appendix = text[text.index("## Appendix") :]
    for sub in (
        "Setup and deviations",
        "Per-run tables",
        "Whole-curve and last-evaluation",
        "How to reproduce and cite",
        "Provenance and compute",
    ):
        assert f"### {sub}" in appendix
    assert "## The same protocol in another implementation" not in text  # no sb3_core runs


def test_summary_is_plain_words_within_one_screen(study):
    _, report = study
    text = report.read_text()
    summary = text[text.index("## Summary") : text.index("### The variants")]
    assert "Removes the oscillation" in summary or "Reduces it" in summary or "Worsens it" in summary
    assert "The paper's hypotheses" in summary
    glossary = text[text.index("### The variants") : text.index("## Results")]
    assert "| `large_buffer` | synthetic: large buffer |" in glossary and "(figures/summary.png)" in glossary
    assert "| variant | runs | final success" in summary
    assert len(summary.splitlines()) < 45
    assert "Reproduced" not in summary or "H1" not in summary.split("reproduced")[0]  # hypotheses are not claims


def test_the_report_opens_with_its_contents_and_findings(study):
    _, report = study
    text = report.read_text()
    top = text[: text.index("## Summary")]
    anchors = re.findall(r"\]\(#([^)]+)\)", top)
    for line in text.splitlines():
        if line.startswith(("## ", "### ")):
            assert heading_slug(line.lstrip("#").strip(), {}) in anchors, f"{line} is not in the contents"
    findings = top[top.index("## Findings") :]
    assert 3 <= findings.count("\n- ") <= 5


def test_the_previous_study_section_names_each_changed_verdict(study):
    d, _ = study
    text = (d.report_dir / "REPORT.md").read_text()
    section = text.split("## Against the previous study", 1)[1].split("\n## ", 1)[0]
    assert "| claim 3 | previous verdict |" in section and "| `large_buffer` vs `core` | higher |" in section
    assert "Waiting for runs: `per` vs `core`." in section
    t = pd.read_csv(d.report_dir / "data" / "previous_verdicts.csv")
    assert list(t["item"]) == ["`large_buffer` vs `core`", "`per` vs `core`", "claim 3"]
    assert list(t["status"]) == ["compared", "waiting for runs", "compared"]
    assert "**Against the previous study.** Of its 3 headline verdicts, two are compared here" in text


def test_runs_without_a_shipped_policy_are_not_shown(study):
    d, report = study
    assert pd.read_csv(d.report_dir / "data" / "rollouts.csv").empty  # synthetic runs ship no actor
    assert "### Shipped policies" not in pages(report)


def test_compute_section_states_the_run_time(study):
    d, report = study
    c = pd.read_csv(d.report_dir / "data" / "compute.csv")
    q = dict(zip(c["quantity"], c["value"], strict=True))
    assert int(q["runs_finished"]) == len(d.runs()) - 1
    assert "### Provenance and compute" in pages(report) and "No floor measurement" in pages(report)


def test_the_study_floor_counts_every_run_of_the_design_also_in_a_partial_study(ablations):
    from study.analysis import compute

    d = sy.synthetic_design(ablations, variants=("core", "no_her"), seeds=(3, 10))
    for seed in d.seeds:
        sy.write_run(d, "core", seed)  # no_her not trained yet
    floor = {"env_step_floor_s": 1e-3, "update_floor_s": 2e-3, "cores": 2, "machine": "test"}
    d.bench_floor.write_text(json.dumps(floor))
    q = compute.compute_table(load_study(d, allow_partial=True)).set_index("quantity")["value"]
    assert float(q["study_floor_s"]) == pytest.approx(len(d.runs()) * float(q["floor_run_s"]) / 2, rel=1e-5)
    assert int(q["runs_finished"]) == 2


def _table_after(text: str, header_start: str) -> list[list[str]]:
    lines = text.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    [(_, _, rows)] = parse_tables("\n".join(lines[i:]))[:1]
    return rows


def _fmt(v, lo, hi, digits=2, sign=False):
    """The report's convention: 'v [lo, hi]', 'v' without an interval (one run), 'n/a' without a value."""
    f = (lambda x: f"{x:+.{digits}f}") if sign else (lambda x: f"{x:.{digits}f}")
    if pd.isna(v):
        return "n/a"
    if pd.isna(lo):
        return f(v)
    return f"{f(v)} [{f(lo)}, {f(hi)}]"


def test_headline_table_agrees_with_the_csvs(study):
    d, report = study
    text = report.read_text()
    fp = pd.read_csv(d.report_dir / "data" / "final_performance.csv")
    oa = pd.read_csv(d.report_dir / "data" / "oscillation_aggregate.csv")
    sc = pd.read_csv(d.report_dir / "data" / "screen.csv")
    rows = _table_after(text, "| variant | runs | final success")
    assert [r[0] for r in rows] == list(d.variants)
    for r in rows:
        v = r[0]
        f = fp[(fp.variant == v) & (fp.metric == "last5")].set_index("aggregate")
        assert r[2] == _fmt(f.loc["iqm", "value"], f.loc["iqm", "ci_low"], f.loc["iqm", "ci_high"])
        o = oa[(oa.variant == v) & (oa.segment == "window") & (oa.metric == "short_term_risk")].iloc[0]
        n = int(o["n_runs"])
        assert r[4] == _fmt(o["value"], o["ci_low"], o["ci_high"], 3) + f", {n} run{'s' if n != 1 else ''}"
        if v != "core":  # the BH-adjusted p, the raw one beside it
            row = sc[(sc.variant == v) & (sc.segment == "window")].iloc[0]
            p, adj = row["p_two_sided"], row["p_adjusted"]
            assert r[6].startswith(f"{adj:.3g} ({p:.3g})" if pd.notna(p) else "n/a")


def test_claims_and_comparisons_tables_agree_with_the_csvs(study):
    d, report = study
    text = report.read_text()
    claims = pd.read_csv(d.report_dir / "data" / "claims.csv")
    rows = _table_after(text, "| claim | the paper says")
    assert [r[0] for r in rows] == claims["claim"].astype(str).tolist()
    assert [r[3].strip("*") for r in rows] == claims["verdict"].tolist()
    assert not claims["claim"].astype(str).str.startswith("5").any()  # the hypotheses have their own section
    comp = pd.read_csv(d.report_dir / "data" / "comparisons.csv")
    prim = comp[comp.primary]
    rows = _table_after(text, "| H | comparison | factor moved")
    assert [r[0] for r in rows] == prim["hypothesis"].tolist()
    assert [r[-2].split("**")[1] for r in rows] == prim["verdict"].tolist()
    for r, (_, h) in zip(rows, prim.iterrows(), strict=True):
        if h["status"] == "tested":
            assert r[5] == _fmt(h["difference"], h["ci_low"], h["ci_high"], 3, sign=True)
    by_pair = prim.set_index("variant")
    assert by_pair.loc["large_buffer", "manipulation"] == "pass"
    assert by_pair.loc["large_buffer", "verdict"] in (
        "supported",
        "reversed",
        "equivalent (post hoc)",
        "no information",
        "inconclusive",
        "untested",
    )
    assert by_pair.loc["fixed_alpha", "verdict"] == "untested"  # also moves the temperature's level
    assert by_pair.loc["future_k1", "status"] == "not in this study yet"


def test_another_implementation_gets_its_section_only_with_its_runs(tmp_path, monkeypatch):
    folder = sy.write_ablations(tmp_path / "ablations")
    for name in ("final_k1", "sb3_core"):
        (folder / f"{name}.toml").write_text((design_mod.REPO_ROOT / "ablations" / f"{name}.toml").read_text())
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", folder)
    d = sy.synthetic_design(tmp_path, variants=("core", "final_k1", "sb3_core"), seeds=(3, 10))
    sy.write_study(d)
    text = pages(write_report(d, reps=30))
    assert "## The same protocol in another implementation" in text
    impl = pd.read_csv(d.report_dir / "data" / "implementations.csv")
    assert set(impl["baseline"]) == {"final_k1", "core"} and (impl["variant"] == "sb3_core").all()
    section = text[text.index("## The same protocol") : text.index("## The paper's claims")]
    assert "| `sb3_core` vs `final_k1` |" in section
    compute = pd.read_csv(d.report_dir / "data" / "compute.csv").set_index("quantity")["value"]
    assert float(compute["core_s_final_k1_vs_sb3_core"]) == 1.0  # synthetic runs: 12.5 s each, alone
    assert "core_s_core_vs_sb3_core" not in compute  # core differs from sb3_core in more than the implementation
    assert "a `final_k1` run took 0.2 min of one core" in text
    if (design_mod.REPO_ROOT / "docs" / "implementations.md").exists():
        assert "Every known difference" in section and len(parse_tables(section)) == 2


def test_runs_of_more_than_one_training_identity_are_named_in_the_summary(study, tmp_path, monkeypatch):
    d, report = study
    text = pages(report)
    assert "Training-code identity: `5e7e7e7e7e7e7e7e` (" in text and "Not one code state" not in text
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", d.results_root.parent / "ablations")
    other = sy.synthetic_design(tmp_path, variants=("core", "no_her"), seeds=(3, 10))
    sy.write_study(other)
    sy.write_run(other, "no_her", 10, identity="0ddc0de000000000")
    text = write_report(other, reps=30).read_text()
    summary = text[text.index("## Summary") : text.index("## Results")]
    assert (
        "**Not one code state.** Training-code identities: `5e7e7e7e7e7e7e7e` (3 runs), `0ddc0de000000000` (1 run)"
        in summary
    )
    runs = pd.read_csv(other.report_dir / "data" / "runs.csv")
    assert sorted(runs["training_identity"]) == ["0ddc0de000000000", *["5e7e7e7e7e7e7e7e"] * 3]


def test_every_table_renders(study):
    d, report = study
    for path in (report, d.report_dir / "data" / "README.md"):
        tables = parse_tables(path.read_text())
        assert tables
        for line, header, rows in tables:
            for r in rows:
                assert len(r) == len(header), f"{path.name} line {line}: {len(r)} cells, header {len(header)}"


def test_every_csv_column_is_documented_and_figures_exist(study):
    d, report = study
    data = d.report_dir / "data"
    readme = (data / "README.md").read_text()
    for csv in data.glob("*.csv"):
        df = pd.read_csv(csv)
        datadict.check_documented(csv.name, df)
        assert f"`{csv.name}`" in readme
    links = re.findall(r"\(figures/([\w.-]+\.(?:png|pdf|gif))\)", pages(report))
    assert "summary.png" in links and "hypotheses.png" in links
    for link in links:
        assert (report.parent / "figures" / link).stat().st_size > 1000, link


def test_numbers_in_report_come_from_runs(study):
    d, report = study
    ev = pd.read_csv(d.report_dir / "data" / "evaluations.csv")
    raw = pd.read_csv(d.run_dir("core", 3) / "evals.csv")
    got = ev[(ev.variant == "core") & (ev.seed == 3)]["success_rate"].to_numpy()
    assert got.tolist() == pytest.approx(raw["success_rate"].tolist())
    w = ev[(ev.variant == "core") & (ev.seed == 3) & ev.in_window]
    assert w["episode"].min() >= sy.WINDOW[0] and w["episode"].max() <= sy.WINDOW[1]


def test_check_run_reasons(ablations):
    d = sy.synthetic_design(ablations, variants=("core",), seeds=(3,))
    exp = expected_run(d, "core", 3)
    assert check_run(d.run_dir("core", 3), exp)[0].startswith("no run folder")
    path = sy.write_run(d, "core", 3, complete=False)
    assert any("not complete" in r for r in check_run(path, exp))
    sy.write_run(d, "core", 3)
    assert check_run(path, exp) == []
    meta = json.loads((path / "run.json").read_text())
    meta["config_hash"] = "0000"
    (path / "run.json").write_text(json.dumps(meta))
    assert any("config hash" in r for r in check_run(path, exp))
    sy.write_run(d, "core", 3)
    ev = pd.read_csv(path / "evals.csv")
    ev.iloc[:-1].to_csv(path / "evals.csv", index=False)
    assert any("20 evaluations" in r for r in check_run(path, exp))
    ev.assign(success_rate=1.5).to_csv(path / "evals.csv", index=False)
    assert any("[0, 1]" in r for r in check_run(path, exp))


def test_analysis_modules_import_no_torch_simulator_or_agents():
    code = NO_IMPORT + "import study.analysis.report, study.analysis.load, study.analysis.figures, study.stages\n"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=design_mod.REPO_ROOT)


def test_the_committed_report_builds_from_files_only(tmp_path):
    """The full design's report, built in a process where importing torch, the simulator or the agents raises:
    its inputs are the committed run folders (none, some or all of the design's) and stage outputs (linked into a
    scratch results root, whose manifest is written here, where the config may import them)."""
    full = design_mod.FULL
    root = tmp_path / "results"
    root.mkdir()
    for name in (
        "runs",
        "rollouts",
        "fresh_goals.csv",
        "reachability.csv",
        "reachability.json",
        "bench_floor.json",
        "study_log.csv",
        "version",
        "previous",
    ):
        if (full.results_root / name).exists():
            (root / name).symlink_to(full.results_root / name)
    d = dataclasses.replace(full, results_root=root, report_dir=tmp_path / "report")
    stages.run_manifest(d, log=lambda m: None)
    code = NO_IMPORT + (
        "import dataclasses\nfrom pathlib import Path\nfrom study import design\n"
        "from study.analysis.report import write_report\n"
        f"d = dataclasses.replace(design.get_design('full'), results_root=Path({str(root)!r}), "
        f"report_dir=Path({str(tmp_path / 'report')!r}))\n"
        "write_report(d, allow_partial=True, reps=50)\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, cwd=design_mod.REPO_ROOT, timeout=600)
    # whatever is committed so far (no run at all, some variants, every run): the same runs, listed the same way
    assert (tmp_path / "report" / "data" / "runs.csv").read_text() == (
        full.report_dir / "data" / "runs.csv"
    ).read_text()
    ours, committed = (pd.read_csv(p / "data" / "missing_runs.csv") for p in (tmp_path / "report", full.report_dir))
    keys = ["variant", "seed", "status"]  # the reasons name the scratch root here
    assert ours[keys].equals(committed[keys])
    text = (tmp_path / "report" / "REPORT.md").read_text()
    assert text.startswith("# ") or text.startswith("**PARTIAL")
    has_runs = len(pd.read_csv(full.report_dir / "data" / "runs.csv")) > 0
    assert ("## Hypotheses" in text) == has_runs  # the analysis sections come with the first usable run


def test_citation_file_names_the_csvs():
    import yaml

    cff = yaml.safe_load((design_mod.REPO_ROOT / "CITATION.cff").read_text())
    assert cff["cff-version"] == "1.2.0" and cff["title"] and cff["authors"]
    for name in ("final_performance.csv", "oscillation_per_run.csv", "claims.csv"):
        assert name in cff["message"]
        assert name in datadict.FILES


def test_the_built_from_commit_is_the_last_commit_that_changed_the_inputs(tmp_path, monkeypatch):
    """Committing the rebuilt report (or the README) leaves the provenance line as it was, so that rebuilding the
    committed report gives it back byte for byte; a change to the inputs, or a new run folder, shows."""
    from study.runs import code_commit

    def git(*args: str) -> str:
        return subprocess.run(["git", "-C", str(tmp_path), *args], capture_output=True, text=True, check=True).stdout

    git("init", "-q")
    git("config", "user.email", "t@example.org")
    git("config", "user.name", "t")
    for rel in ("study/a.py", "results/runs/core/seed-3/evals.csv", "report/REPORT.md"):
        (tmp_path / rel).parent.mkdir(parents=True, exist_ok=True)
        (tmp_path / rel).write_text("1\n")
    git("add", ".")
    git("commit", "-qm", "inputs")
    inputs = git("rev-parse", "HEAD").strip()
    (tmp_path / "report/REPORT.md").write_text("rebuilt\n")
    git("commit", "-qam", "report")
    monkeypatch.setattr(design_mod, "REPO_ROOT", tmp_path)
    paths = ["study", "results"]
    assert code_commit(paths) == inputs and code_commit() == git("rev-parse", "HEAD").strip()
    (tmp_path / "results/runs/core/seed-10").mkdir()
    (tmp_path / "results/runs/core/seed-10/evals.csv").write_text("new run\n")
    assert code_commit(paths) == inputs + "-dirty"


# -- a retrain in progress: no run yet, then only the 2x2's variants ------------------------------------------
RETRAIN_VARIANTS = ("core", "wide_collect", "fixed_alpha_narrow", "fixed_alpha", "large_buffer", "no_her")
CELLS = ("core", "wide_collect", "fixed_alpha_narrow", "fixed_alpha")
README_TEXT = (
    "# a README\n\n<!-- findings:start -->\n- old finding\n<!-- findings:end -->\n\n<!-- figure:start -->\n"
    "old figure\n<!-- figure:end -->\n\n<!-- headline:start -->\n| old |\n|---|\n<!-- headline:end -->\n"
)


def retrain_design(tmp_path, monkeypatch, trained: tuple[str, ...]):
    """The synthetic study of :data:`RETRAIN_VARIANTS` (the 2x2's cells with one extra seed) where only the variants
    ``trained`` have their run folders, its report built partial, and a README with the three regions published."""
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_mechanism_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(
        tmp_path,
        variants=RETRAIN_VARIANTS,
        seeds=SEEDS,
        extra_seeds={v: (42,) for v in CELLS},
        previous_report="abc1234",
    )
    for v, s in d.runs():
        if v in trained:
            sy.write_run(d, v, s)
    text = pages(write_report(d, allow_partial=True, reps=50))  # the main page, then its appendix page
    readme = tmp_path / "README.md"
    readme.write_text(README_TEXT)
    publish_readme(d, readme)
    return d, text, readme.read_text()


def test_a_report_without_any_run_says_what_is_missing_and_where_the_previous_report_is(tmp_path, monkeypatch):
    d, text, readme = retrain_design(tmp_path, monkeypatch, trained=())
    lines = text.splitlines()
    assert lines[0].startswith(f"**PARTIAL REPORT: 0 of the {len(d.runs())} runs of the design are in it; ")
    assert f"every seed of {', '.join(RETRAIN_VARIANTS)} ({len(RETRAIN_VARIANTS)} variants, missing).**" in lines[0]
    notice = text.split("\n# ", 1)[0]
    assert "`git show abc1234:report/REPORT.md`" in notice
    assert "- Waiting for runs: " in notice and "H1 (1 comparison: 1 untested)" in notice
    assert (
        "H3 (1 comparison: 1 untested)" in notice
        and f"the paper's claims measured on `{design_mod.BASE_VARIANT}`" in notice
    )
    summary = text[text.index("## Summary") : text.index("## The paper's claims")]
    assert "| `wide_collect` | 0 | 3 | 3, 10, 42 |" in summary and "| `no_her` | 0 | 2 | 3, 10 |" in summary
    assert "### The variants" in summary and "| `large_buffer` | synthetic: large buffer |" in summary
    assert not re.search(r"\bnan\b", text, re.IGNORECASE), "a number of no run is printed as nan"
    assert "No run of the design has finished yet" in text
    # the README: the PARTIAL note, no old finding, the progress table, a sentence instead of a missing figure
    findings = readme.split("<!-- findings:start -->\n", 1)[1].split("<!-- findings:end -->", 1)[0]
    assert (
        findings.startswith(f"- **The report is PARTIAL**: 0 of the {len(d.runs())} runs")
        and "old finding" not in findings
    )
    assert "  - The previous study's report" in findings
    figure = readme.split("<!-- figure:start -->\n", 1)[1].split("<!-- figure:end -->", 1)[0]
    assert "figures/answer.png" in figure and "![" not in figure
    assert "| `core` | 0 | 3 | 3, 10, 42 |" in readme.split("<!-- headline:start -->", 1)[1]


def test_a_report_of_the_2x2_alone_tests_it_and_names_what_waits(tmp_path, monkeypatch):
    d, text, readme = retrain_design(tmp_path, monkeypatch, trained=CELLS)
    n_in = sum(len(d.seeds_of(v)) for v in CELLS)
    first = text.splitlines()[0]
    assert first.startswith(f"**PARTIAL REPORT: {n_in} of the {len(d.runs())} runs of the design are in it; ")
    assert "every seed of large_buffer, no_her (2 variants, missing).**" in first
    notice = text.split("\n# ", 1)[0]
    assert "H1 (1 comparison: 1 untested)" in notice and "H3 (" not in notice  # fixed_alpha vs core is tested
    assert "the paper's claims measured" not in notice  # core's runs are all in
    assert "## Results" in text and "## Hypotheses" in text
    assert not re.search(r"\bnan\b", text, re.IGNORECASE), "a number of no run is printed as nan"
    per_run = pd.read_csv(d.report_dir / "data" / "per_run.csv")
    assert set(per_run["variant"]) == set(CELLS) and len(per_run) == n_in
    assert (d.report_dir / "figures" / "curves.png").exists()  # the design names no [primary]: no answer figure
    figure = readme.split("<!-- figure:start -->\n", 1)[1].split("<!-- figure:end -->", 1)[0]
    assert figure.startswith("![") and figure.rstrip().endswith("figures/curves.png)")
    headline = [ln for ln in readme.split("<!-- headline:start -->", 1)[1].splitlines() if ln.startswith("| ")]
    assert [ln.split(" | ")[0].removeprefix("| ").strip("`") for ln in headline[1:]] == list(CELLS)


def test_the_screen_states_the_smallest_p_of_each_planned_run_count():
    """Against core's ten runs, a five-seed arm and a ten-seed cell of the full design: two different floors."""
    full = design_mod.FULL
    core = len(full.seeds_of("core"))
    sizes = {len(full.seeds_of(v)) for v in full.variants if v != "core"}
    text = screen_smallest_p(full)
    for n in sizes:
        assert f"{inf.smallest_p(n, core, 'two-sided'):.3g} with {n} vs {core} runs" in text
    assert len(sizes) == 2 and text.count(" vs ") == 2
