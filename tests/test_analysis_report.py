"""The report builds from synthetic run folders; missing runs are listed; CSVs and REPORT.md agree."""

import json
import re
import subprocess
import sys

import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study.analysis import datadict
from study.analysis.report import build_report
from study.analysis.tables import StudyIncomplete, check_run, expected_run, load_study

VARIANTS = ("core", "large_buffer", "fixed_alpha")
SEEDS = (3, 10)
MISSING = ("fixed_alpha", 10)


@pytest.fixture(scope="module")
def study(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("study")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
        d = sy.synthetic_design(tmp, variants=VARIANTS, seeds=SEEDS)
        sy.write_study(d, skip=(MISSING,))
        report = build_report(d, allow_partial=True, reps=50, reach_goals=3)
        yield d, report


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
    assert "| fixed_alpha | 10 | missing |" in text
    missing = pd.read_csv(d.report_dir / "data" / "missing_runs.csv")
    assert missing[["variant", "seed"]].values.tolist() == [list(MISSING)]
    per_run = pd.read_csv(d.report_dir / "data" / "per_run.csv")
    assert len(per_run) == len(d.runs()) - 1


def test_sections_in_order(study):
    _, report = study
    heads = [h for h in report.read_text().splitlines() if h.startswith("## ")]
    assert heads == [
        "## Summary",
        "## Setup and deviations from the paper",
        "## Results",
        "## Oscillations",
        "## Hypotheses",
        "## Shipped policies",
        "## The paper's claims",
        "## Reachability",
        "## How to reproduce",
        "## How to cite",
        "## Provenance",
    ]


def test_runs_without_a_shipped_policy_are_listed_not_played(study):
    d, report = study
    ro = pd.read_csv(d.report_dir / "data" / "rollouts.csv")
    assert ro["variant"].tolist() == ["core"]  # no_her is not in this study; synthetic runs ship no actor
    assert ro["render_error"].iloc[0].startswith("no shipped policy")
    assert "| `core` seed 3 | not played |" in report.read_text()


def test_compute_section_states_the_run_time(study):
    d, report = study
    c = pd.read_csv(d.report_dir / "data" / "compute.csv")
    q = dict(zip(c["quantity"], c["value"], strict=True))
    assert int(q["runs_finished"]) == len(d.runs()) - 1
    assert "### Compute" in report.read_text() and "No floor measurement" in report.read_text()


def _table_after(text: str, header_start: str) -> list[list[str]]:
    lines = text.splitlines()
    i = next(i for i, line in enumerate(lines) if line.startswith(header_start))
    rows = []
    for line in lines[i + 2 :]:
        if not line.startswith("|"):
            break
        rows.append([c.strip() for c in line.strip("|").split("|")])
    return rows


def _fmt(v, lo, hi, digits=2):
    """The report's convention: 'v [lo, hi]', 'v' without an interval (one run), 'n/a' without a value."""
    if pd.isna(v):
        return "n/a"
    if pd.isna(lo):
        return f"{v:.{digits}f}"
    return f"{v:.{digits}f} [{lo:.{digits}f}, {hi:.{digits}f}]"


def test_headline_table_agrees_with_the_csvs(study):
    d, report = study
    text = report.read_text()
    fp = pd.read_csv(d.report_dir / "data" / "final_performance.csv")
    oa = pd.read_csv(d.report_dir / "data" / "oscillation_aggregate.csv")
    poi = pd.read_csv(d.report_dir / "data" / "probability_of_improvement.csv")
    rows = _table_after(text, "| variant | runs | final success")
    assert [r[0] for r in rows] == list(d.variants)
    for r in rows:
        v = r[0]
        f = fp[(fp.variant == v) & (fp.metric == "last5")].set_index("aggregate")
        assert r[2] == _fmt(f.loc["iqm", "value"], f.loc["iqm", "ci_low"], f.loc["iqm", "ci_high"])
        assert r[3] == _fmt(f.loc["mean", "value"], f.loc["mean", "ci_low"], f.loc["mean", "ci_high"])
        o = oa[(oa.variant == v) & (oa.segment == "post") & (oa.metric == "short_term_risk")].iloc[0]
        assert r[6] == _fmt(o["value"], o["ci_low"], o["ci_high"], 3)
        if v != "core":
            p = poi[poi.variant == v].iloc[0]
            assert r[7] == _fmt(p["probability"], p["ci_low"], p["ci_high"])


def test_claims_and_hypotheses_tables_agree_with_the_csvs(study):
    d, report = study
    text = report.read_text()
    claims = pd.read_csv(d.report_dir / "data" / "claims.csv")
    rows = _table_after(text, "| claim | the paper says")
    assert [r[0] for r in rows] == claims["claim"].astype(str).tolist()
    assert [r[3].strip("*") for r in rows] == claims["verdict"].tolist()
    hyp = pd.read_csv(d.report_dir / "data" / "hypotheses.csv")
    prim = hyp[hyp.primary]
    rows = [r for r in _table_after(text, "| H | variant | metric") if r[0]]
    assert [r[0] for r in rows] == prim["hypothesis"].tolist()
    assert [r[-1].strip("*") for r in rows] == prim["verdict"].tolist()
    for r, (_, h) in zip(rows, prim.iterrows(), strict=True):
        assert r[6] == _fmt(h["difference"], h["ci_low"], h["ci_high"], 3)


def test_every_csv_column_is_documented_and_figures_exist(study):
    d, report = study
    data = d.report_dir / "data"
    readme = (data / "README.md").read_text()
    for csv in data.glob("*.csv"):
        df = pd.read_csv(csv)
        datadict.check_documented(csv.name, df)
        assert f"`{csv.name}`" in readme
    for link in re.findall(r"\(figures/([\w.-]+\.(?:png|pdf))\)", report.read_text()):
        assert (report.parent / "figures" / link).stat().st_size > 1000, link


def test_numbers_in_report_come_from_runs(study):
    d, report = study
    ev = pd.read_csv(d.report_dir / "data" / "evaluations.csv")
    raw = pd.read_csv(d.run_dir("core", 3) / "evals.csv")
    got = ev[(ev.variant == "core") & (ev.seed == 3)]["success_rate"].to_numpy()
    assert got.tolist() == pytest.approx(raw["success_rate"].tolist())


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


def test_analysis_never_imports_torch():
    code = "import sys, study.analysis.report, study.analysis.tables; assert 'torch' not in sys.modules, 'torch'"
    subprocess.run([sys.executable, "-c", code], check=True, cwd=design_mod.REPO_ROOT)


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
