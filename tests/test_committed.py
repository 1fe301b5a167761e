"""The committed study: its run folders are complete and current, and ``report/`` is what the builder makes.

Nothing here trains, and everything here holds in every state of a retrain: no committed run, some variants, all of
them (the report is PARTIAL until the last run is in, and its notice lists exactly the runs that are not). The
deterministic tables are recomputed from the committed runs and stage outputs and compared as text with the
committed CSVs; of the bootstrap tables, core's final-performance rows are recomputed with the table's own random
state (seeded by the report's root seed and the table's name), a one-variant check of the chain. Every Markdown
table of the report and of the README renders (each row has its header's number of cells).
"""

from __future__ import annotations

import io
import re

import pandas as pd
import pytest

from study import design, schedule, stages
from study.analysis import analyze as an
from study.analysis import comparisons as cmp
from study.analysis import compute, noise
from study.analysis import reachability as reach
from study.analysis import stats as st
from study.analysis.appendix import missing_groups, missing_runs_table, waiting_verdicts
from study.analysis.load import curve_array, load_stage_outputs, load_study
from study.analysis.markdown import parse_tables
from study.analysis.report import csv_text
from study.config import TRAINING_CODE_VERSION
from study.runs import IDENTITY_FIELDS, SAME, proven_identities, validate_run

D = design.FULL
DATA = D.report_dir / "data"


@pytest.fixture(scope="module")
def data():
    return load_study(D, allow_partial=True)


def committed(name: str) -> str:
    return (DATA / name).read_text()


def committed_folders() -> list:
    """Every run folder under the committed results (``runs/<variant>/seed-<seed>``), with or without run.json."""
    return sorted(p for p in D.runs_dir.glob("*/seed-*") if p.is_dir())


def test_every_committed_run_is_complete_current_and_valid():
    """Each committed run folder, however many there are while the study is retrained, is a run of the design,
    complete, at the current training-code version with the design's config hash, and validates."""
    for folder in committed_folders():
        variant, seed = folder.parent.name, int(folder.name.removeprefix("seed-"))
        assert (variant, seed) in D.runs(), f"{folder} is not a run of the design"
        cfg = schedule.run_config(D, variant, seed)
        state = schedule.run_state(D, variant, seed)
        assert state.status == "done", f"{state.key}: {state.status} ({state.reason})"
        meta = schedule.RunFolder(folder).read_meta()
        assert meta["config_hash"] == cfg.config_hash() and meta["code_version"] == TRAINING_CODE_VERSION
        assert meta["subnormals_flushed"] is True
        assert validate_run(folder, cfg.config_hash(), cfg.n_evaluations) == []
        assert (folder / "actor.safetensors").stat().st_size < 1_000_000  # shipped policies stay small


def test_every_committed_run_carries_one_training_identity(data):
    """One training identity up to proven equivalence: the study's runs were trained by code proven to compute their
    bytes, whatever the commits. Each run's training identity is in the committed list of identities whose retrains
    gave the committed bytes (the pinned fixture and the first 40 episodes of core seed 42:
    results/training_identities.toml, :func:`study.runs.proven_identities`). A refactor of the training code changes
    the identity, not the bytes."""
    assert len(data.runs) == len(committed_folders())
    ids = set(data.runs["training_identity"]) if len(data.runs) else set()
    proven = proven_identities()
    assert None not in ids and ids <= {e["identity"] for e in proven}, (
        f"committed runs carry training identities {sorted(ids - {e['identity'] for e in proven})} that "
        f"{design.rel_path(design.TRAINING_IDENTITIES)} does not list: prove them with "
        "`python tests/fixtures/prove_identity.py`"
    )


def test_every_listed_training_identity_was_proven_by_both_retrains():
    """Each entry of the list records its identity, date and CPU, and that both retrains gave the committed bytes."""
    import datetime

    proven = proven_identities()
    assert proven, f"{design.TRAINING_IDENTITIES} lists no identity"
    for e in proven:
        assert set(IDENTITY_FIELDS) <= set(e), f"{e.get('identity')}: lacks {set(IDENTITY_FIELDS) - set(e)}"
        assert re.fullmatch(r"[0-9a-f]{16}", e["identity"]) and isinstance(e["date"], datetime.date)
        assert e["fixture"] == SAME and e["prefix"] == SAME, f"{e['identity']} was not proven: {e}"
        assert e["cpu"], f"{e['identity']}: no CPU recorded"


def test_the_report_lists_exactly_the_runs_that_are_not_committed(data):
    missing = pd.read_csv(io.StringIO(committed("missing_runs.csv")))
    committed_runs = {(v, s) for v, s in D.runs() if schedule.run_state(D, v, s).status == "done"}
    assert set(zip(missing["variant"], missing["seed"], strict=True)) == set(D.runs()) - committed_runs
    report = (D.report_dir / "REPORT.md").read_text()
    assert report.startswith("**PARTIAL REPORT") == bool(len(missing))
    if len(missing):  # the notice: how many runs are in, the others by variant, where the previous report is
        first = report.splitlines()[0]
        assert first.startswith(f"**PARTIAL REPORT: {len(committed_runs)} of the {len(D.runs())} runs of the design")
        assert f"missing or rejected: {'; '.join(missing_groups(data))}.**" in first
        notice = report.split("\n# ", 1)[0]
        assert f"`git show {D.previous_report}:report/REPORT.md`" in notice
        assert f"- Waiting for runs: {'; '.join(waiting_verdicts(data, load_tables()))}." in notice


def load_tables() -> dict[str, pd.DataFrame]:
    """The committed tables the PARTIAL notice reads (comparisons, mechanism accounts, factorials)."""
    return {n: pd.read_csv(DATA / f"{n}.csv") for n in ("comparisons", "mechanism_accounts", "factorial")}


def test_deterministic_tables_rebuild_identically(data):
    stage = load_stage_outputs(D, data)
    per_run = an.per_run_table(data)
    late = cmp.late_means(data.train, an.LATE_COLUMNS)
    rebuilt = {
        "evaluations.csv": an.evaluations_table(data, D.window),
        "per_run.csv": per_run,
        "across_runs.csv": an.across_runs_table(per_run),
        "late_diagnostics.csv": late,
        "runs.csv": data.runs,
        "missing_runs.csv": missing_runs_table(data),
        "compute.csv": compute.compute_table(data),
        "reachability.csv": reach.summarize(stage.reach_goals),
        "fresh_goals.csv": noise.fresh_goal_gaps(stage.fresh, data.evals),
        "rollouts.csv": stage.rollouts,
    }
    for name, table in rebuilt.items():
        assert csv_text(table) == committed(name), f"report/data/{name} is not what the committed runs give"


def test_core_final_performance_rebuilds_identically_with_the_report_random_state(data):
    lines = committed("final_performance.csv").splitlines()
    header, rows = lines[0], [ln for ln in lines[1:] if ln.startswith(f"{design.BASE_VARIANT},")]
    if not data.seeds(design.BASE_VARIANT):  # no core run committed yet: no core rows
        assert rows == []
        return
    _, curves = curve_array(data.evals, design.BASE_VARIANT)
    rng = st.table_seed(an.REPORT_SEED, "final_performance")  # core's rows depend on no other variant
    ours = st.final_performance({design.BASE_VARIANT: curves}, D.bootstrap_reps, rng)
    assert csv_text(ours).splitlines() == [header, *rows]


def test_every_verdict_of_the_report_is_a_comparison_of_the_design(data):
    comp = pd.read_csv(DATA / "comparisons.csv")
    prim = comp[comp["primary"]]
    declared = {(c.hypothesis, c.variant, c.baseline) for c in D.reported_comparisons}
    assert set(zip(prim["hypothesis"], prim["variant"], prim["baseline"], strict=True)) == declared
    report = (D.report_dir / "REPORT.md").read_text()
    tested = prim[prim["status"] == "tested"]
    for _, r in tested.iterrows():
        assert f"`{r['variant']}` vs `{r['baseline']}`" in report and f"**{r['verdict']}**" in report
    assert (tested[tested["also_moves"].notna()]["verdict"] == "untested").all()
    waiting = prim[prim["status"] != "tested"]  # no run of one of its variants yet: untested, and the notice says so
    assert (waiting["verdict"] == "untested").all()
    notice = report.split("\n# ", 1)[0]
    for h in set(waiting["hypothesis"]):
        assert f"; {h} (" in notice or f": {h} (" in notice, f"{h} waits for runs but the PARTIAL notice omits it"


def test_rollouts_table_matches_playing_the_shipped_policies(data):
    """The report's rollouts are the committed runs of core and no_her at the rollout seed, each played again."""
    from study.play import play

    ro = pd.read_csv(DATA / "rollouts.csv")
    seed = stages.rollout_seed(D)
    shipped = {(v, seed) for v in stages.ROLLOUT_VARIANTS if seed in data.seeds(v)}
    assert set(zip(ro["variant"], ro["seed"], strict=True)) == shipped
    for _, r in ro.iterrows():
        res = play(D.run_dir(r["variant"], int(r["seed"])))
        assert res.success_rate == r["success_rate"] == r["last_eval_success_rate"] and r["reproduced"]
        assert abs(res.final_distances.mean() - r["mean_final_distance"]) < 1e-5
        assert (D.report_dir / "figures" / r["gif"]).exists()


def test_every_markdown_table_renders():
    """A `|` inside a cell must be escaped; a row with another number of cells than its header breaks the table
    on a code host and in the HTML."""
    for path in (D.report_dir / "REPORT.md", DATA / "README.md", design.REPO_ROOT / "README.md"):
        for line, header, rows in parse_tables(path.read_text()):
            for row in rows:
                assert len(row) == len(header), f"{path.name} line {line}: {len(row)} cells, header {len(header)}"


def test_the_html_rendering_keeps_escaped_pipes_in_their_cell():
    """per's description ('priority |TD| + 1e-6') is one cell of the variant table in the HTML too."""
    md = (D.report_dir / "REPORT.md").read_text()
    assert "\\|TD\\|" in md, "per's description lost its escaped pipes in REPORT.md"
    assert "|TD| + 1e-6</td>" in (D.report_dir / "REPORT.html").read_text()


def test_the_committed_html_works_offline_is_titled_and_describes_every_image():
    from bs4 import BeautifulSoup
    from test_analysis_figures_render import network_references

    html = (D.report_dir / "REPORT.html").read_text()
    assert network_references(html) == []
    soup = BeautifulSoup(html, "html.parser")
    title = next(line for line in (D.report_dir / "REPORT.md").read_text().splitlines() if line.startswith("# "))
    assert soup.title.string == title[2:]
    md = (D.report_dir / "REPORT.md").read_text()
    images = soup.find_all("img")
    figures = re.findall(r"!\[[^\]]*\]\(figures/", md)  # each figure's image (its PDF link is no image)
    assert len(images) == len(figures) and all(len(img.get("alt", "")) > 20 for img in images)
    assert "No description has been provided" not in html and "The study's report" not in html
    ids = {tag["id"] for tag in soup.find_all(id=True)}
    toc = [a["href"][1:] for a in soup.find_all("a", href=True) if a["href"].startswith("#")]
    sections = [line for line in md.splitlines() if line.startswith(("## ", "### "))]
    assert len(set(toc)) >= len(sections) and set(toc) <= ids, sorted(set(toc) - ids)


def test_the_report_names_no_absolute_path_of_the_machine_that_built_it():

    for path in [D.report_dir / "REPORT.md", *sorted(DATA.glob("*.csv"))]:
        hits = re.findall(r"/\S*results/runs\S*", path.read_text())
        assert not hits, f"{path.name} names {hits[0]} (write paths relative to the repository)"


def test_the_mechanism_arms_are_the_comparisons_the_report_shows():
    """A planned arm (declared with its predictions before its runs, its variant not yet in the design) is not an
    arm of the committed report's accounts: it would leave them waiting for runs the design does not train."""
    arms = pd.read_csv(DATA / "mechanism_arms.csv")
    shown = {(c.variant, c.baseline) for c in D.reported_comparisons if c.accounts}
    assert set(zip(arms["variant"], arms["baseline"], strict=True)) == shown
    assert any(c.planned and c.accounts for c in D.declared_comparisons)  # the v4 arms are declared, not shown
