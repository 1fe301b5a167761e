"""The pipeline end to end: the smoke study through the real notebooks, incrementality, failures, papermill.

One smoke study (the smoke design on a few variants that take every path of the pipeline, two seeds, a few
episodes) runs once per module under a temporary results root; tests that change things work on a copy of it,
so the order of the tests does not matter.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import nbformat
import pandas as pd
import pytest

from study import design, schedule
from study.cli import main

JOBS = 2


def error_outputs(path: Path) -> list[str]:
    """The error outputs of an executed notebook (``ename: evalue``), empty when every cell ran."""
    nb = nbformat.read(path, as_version=4)
    return [
        f"{o.get('ename')}: {o.get('evalue')}"
        for c in nb.cells
        if c.cell_type == "code"
        for o in c.get("outputs", [])
        if o.get("output_type") == "error"
    ]


def job_runs(results) -> list[str]:
    """The runs the jobs of ``results`` trained (a group job's key joins its runs with " + ")."""
    return sorted(k for r in results for k in r.job.key.split(" + "))


def _variant_seed(key: str) -> tuple[str, int]:
    variant, seed = key.split("/seed-")
    return variant, int(seed)


def run_json_bytes(d: design.Design) -> dict[str, bytes]:
    return {f"{v}/seed-{s}": (d.run_dir(v, s) / "run.json").read_bytes() for v, s in d.runs()}


PIPELINE_VARIANTS = (
    "core",
    "fixed_alpha",
    "wide_collect",
    "fixed_alpha_narrow",
    "no_her",
    "per",
    "future_k4",
    "sb3_core",
)
"""The smoke design's variants this module's study trains: each path of the pipeline (lockstep groups of our agent's
variants, a schedule-following arm, the 2x2 the report builds its primary family from, a Stable-Baselines3 run
trained alone by its notebook). The notebooks take no variant-specific path; every variant file is smoke-trained by
test_variants and trained in one lockstep group by test_group."""


@pytest.fixture(scope="module")
def smoke(tmp_path_factory) -> Iterator[tuple[design.Design, schedule.StudyResult]]:
    """The smoke design on :data:`PIPELINE_VARIANTS`, run once from an empty results root with two jobs
    (checkpoints kept in tmp too). Its design file is a private copy of designs/ that this process and its
    workers and kernels read (``STUDY_DESIGNS``) while the module's tests run."""
    root = tmp_path_factory.mktemp("smoke")
    designs = root / "designs"
    shutil.copytree(design.DESIGNS_DIR, designs)
    text = (designs / "smoke.toml").read_text()
    line = 'variants = "all"  # every file in ablations/'
    assert line in text
    (designs / "smoke.toml").write_text(text.replace(line, f"variants = {json.dumps(list(PIPELINE_VARIANTS))}"))
    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("STUDY_DESIGNS", str(designs))
        mp.setattr(design, "DESIGNS_DIR", designs)
        mp.setattr(design, "_DESIGNS", None)
        d = schedule.resolve_design("smoke", root / "results")
        assert d.variants == PIPELINE_VARIANTS
        with pytest.MonkeyPatch.context() as cache:
            cache.setenv("STUDY_CACHE", str(root / "cache"))
            result = schedule.run_study(d, jobs=JOBS, progress=False)
        yield d, result


@pytest.fixture
def smoke_copy(smoke, tmp_path, monkeypatch) -> design.Design:
    """A private copy of the session's smoke results (mtimes kept), for tests that change things."""
    d, _ = smoke
    shutil.copytree(d.results_root, tmp_path / "results")
    monkeypatch.setenv("STUDY_CACHE", str(tmp_path / "cache"))
    return schedule.resolve_design("smoke", tmp_path / "results")


def test_smoke_study_is_complete(smoke):
    d, result = smoke
    assert result.exit_code == 0, result.summary()
    assert job_runs(result.trained) == sorted(f"{v}/seed-{s}" for v, s in d.runs())
    # trained in lockstep groups of at most GROUP_SIZE runs that share a group key (our agent's variants, each
    # variant's seeds whole in one group); Stable-Baselines3 runs alone
    for r in result.trained:
        runs = r.job.key.split(" + ")
        sb3 = [k for k in runs if schedule.run_config(d, *_variant_seed(k)).implementation == "sb3"]
        assert (r.job.notebook, len(runs)) == ("train", 1) if sb3 else r.job.notebook == "train_group", r.job.key
        assert len(runs) <= schedule.GROUP_SIZE
    groups = [r for r in result.trained if r.job.notebook == "train_group"]
    assert len(groups) < len(d.runs()) / 2  # grouping happened
    for r in result.trained:
        assert error_outputs(r.job.output) == [], r.job.output
    assert all(s.status == "done" for s in schedule.plan(d)), schedule.describe_plan(schedule.plan(d))
    for v, s in d.runs():
        folder = schedule.RunFolder(d.run_dir(v, s))
        assert folder.notebook.exists(), folder.notebook
        assert error_outputs(folder.notebook) == []
        assert schedule.log_path(d, v, s).exists()
        meta = folder.read_meta()
        assert meta["config"]["episodes"] == design.SMOKE.overrides["episodes"]
        assert meta["subnormals_flushed"] is True, f"{v}/seed-{s} trained without subnormals flushed"
    for v in schedule.ablation_variants(d):
        nb = d.ablations_dir / f"{v}.ipynb"
        assert nb.exists(), nb
        assert error_outputs(nb) == []
    # every grouped run gets its own notebook afterwards (it plots, the run is up to date), then the ablations; a
    # run trained alone (Stable-Baselines3) was trained by its own notebook
    alone = {k for r in result.trained if r.job.notebook == "train" for k in r.job.key.split(" + ")}
    expected = [f"{v}/seed-{s}" for v, s in d.runs() if f"{v}/seed-{s}" not in alone]
    expected += [f"ablation/{v}" for v in schedule.ablation_variants(d)]
    assert sorted(r.job.key for r in result.notebooks) == sorted(expected)
    # the invocation is in the study log, with what it trained and its wall time (the report's compute section)
    log = pd.read_csv(d.study_log)
    assert len(log) == 1
    row = log.iloc[0]
    assert (row["runs_todo"], row["runs_trained"], row["jobs"], row["outcome"]) == (
        len(d.runs()),
        len(d.runs()),
        JOBS,
        "finished",
    )
    assert sorted(row["trained"].split()) == sorted(f"{v}/seed-{s}" for v, s in d.runs())
    assert 0 < row["wall_s"] <= result.wall_s


def test_smoke_study_builds_the_report(smoke):
    d, result = smoke
    assert result.report is not None and result.report.ok, result.summary()
    assert d.report_dir == d.results_root / "report"
    for name in ("REPORT.md", "REPORT.html", "report.ipynb"):
        assert (d.report_dir / name).exists(), name
    assert any((d.report_dir / "figures").glob("*.png")) and any((d.report_dir / "data").glob("*.csv"))
    assert error_outputs(d.report_dir / "report.ipynb") == []
    assert not schedule.report_is_stale(d)


def test_second_study_trains_nothing(smoke_copy, capsys):
    before = run_json_bytes(smoke_copy)
    rc = main(["study", "--design", "smoke", "--results", str(smoke_copy.results_root), "--no-progress"])
    out = capsys.readouterr()
    assert rc == 0, out
    assert "trained 0/0 runs" in out.out
    assert f"{len(smoke_copy.runs())} runs: {len(smoke_copy.runs())} done" in out.err
    assert run_json_bytes(smoke_copy) == before
    assert len(pd.read_csv(smoke_copy.study_log)) == 1  # an invocation with nothing to train is not logged


def test_changes_rerun_exactly_what_changed(smoke, smoke_copy, tmp_path, monkeypatch):
    """Editing one variant's file reruns its runs; deleting one run.json reruns that run; nothing else trains.
    The finished run whose notebook was deleted gets it back byte for byte (no timestamps, no random ids)."""
    ablations = tmp_path / "ablations"
    shutil.copytree(design.ABLATIONS_DIR, ablations)
    changed, deleted = "fixed_alpha", ("no_her", 10)
    text = (ablations / f"{changed}.toml").read_text()
    assert "tau" not in text
    (ablations / f"{changed}.toml").write_text(text + "\ntau = 0.01\n")
    monkeypatch.setenv("STUDY_ABLATIONS", str(ablations))  # the workers and kernels
    monkeypatch.setattr(design, "ABLATIONS_DIR", ablations)  # this process
    (smoke_copy.run_dir(*deleted) / "run.json").unlink()
    replot = ("core", 3)  # a finished run without its executed notebook: re-executed, not retrained
    # The notebook that trained the run, as it reads under the copy's root when it only plots.
    original = (smoke_copy.run_dir(*replot) / "train.ipynb").read_bytes()
    original = original.replace(str(smoke[0].results_root).encode(), str(smoke_copy.results_root).encode())
    original = original.replace(b"): trained -> ", b"): up to date, not retrained -> ")
    (smoke_copy.run_dir(*replot) / "train.ipynb").unlink()
    others = {
        k: (smoke_copy.run_dir(*k) / "run.json").read_bytes()
        for k in smoke_copy.runs()
        if k[0] != changed and k != deleted
    }

    result = schedule.run_study(smoke_copy, jobs=JOBS, progress=False, report=False)

    assert result.exit_code == 0, result.summary()
    expected = {f"{changed}/seed-{s}" for s in smoke_copy.seeds} | {f"{deleted[0]}/seed-{deleted[1]}"}
    assert set(job_runs(result.trained)) == expected
    # fixed_alpha's seeds train as one group and get their notebooks after; no_her/seed-10 trains in its own
    grouped = {f"{changed}/seed-{s}" for s in smoke_copy.seeds}
    notebooks = {f"ablation/{changed}", f"ablation/{deleted[0]}", "core/seed-3"} | grouped
    assert {r.job.key for r in result.notebooks} == notebooks
    assert (smoke_copy.run_dir(*replot) / "train.ipynb").read_bytes() == original
    assert all(s.status == "done" for s in schedule.plan(smoke_copy))
    for s in smoke_copy.seeds:
        assert json.loads((smoke_copy.run_dir(changed, s) / "run.json").read_text())["config"]["tau"] == 0.01
    assert {k: (smoke_copy.run_dir(*k) / "run.json").read_bytes() for k in others} == others
    last = pd.read_csv(smoke_copy.study_log).iloc[-1]
    assert set(last["trained"].split()) == expected and last["runs_trained"] == len(expected)


def test_an_ablation_that_trains_is_in_the_study_log(smoke_copy):
    """``python -m study ablation`` logs its invocation as a study does: what it trained, its jobs, its outcome."""
    (smoke_copy.run_dir("no_her", 3) / "run.json").unlink()
    result = schedule.run_ablation(smoke_copy, "no_her", jobs=JOBS, progress=False)
    assert job_runs(result.trained) == ["no_her/seed-3"] and all(r.ok for r in result.notebooks)
    log = pd.read_csv(smoke_copy.study_log)
    assert len(log) == 2
    row = log.iloc[-1]
    assert (row["runs_todo"], row["runs_trained"], row["trained"], row["jobs"], row["outcome"]) == (
        1,
        1,
        "no_her/seed-3",
        JOBS,
        "finished",
    )
    assert 0 < row["wall_s"] <= result.wall_s


def test_a_failing_run_is_reported_and_the_others_finish(tmp_path, monkeypatch, capsys):
    """One run raises inside its notebook: the command names it and its log, exits 1, the other run completes."""
    monkeypatch.setenv("STUDY_CACHE", str(tmp_path / "cache"))
    monkeypatch.setitem(design.DESIGNS, "smoke", dataclasses.replace(design.SMOKE, variants=("core",)))
    real_train_job = schedule.train_job

    def broken_train_job(d, variant, seed):
        job = real_train_job(d, variant, seed)
        if seed == 10:  # episodes=0 is rejected by load_config inside the notebook
            job = dataclasses.replace(job, parameters=job.parameters | {"episodes": 0})
        return job

    monkeypatch.setattr(schedule, "train_job", broken_train_job)
    root = tmp_path / "results"
    args = ["study", "--design", "smoke", "--results", str(root), "--jobs", str(JOBS), "--group", "1", "--no-progress"]
    rc = main(args)
    out = capsys.readouterr().out
    d = schedule.resolve_design("smoke", root)
    log = schedule.log_path(d, "core", 10)
    assert rc == 1
    assert "1 failed" in out and "core/seed-10" in out and str(log) in out
    assert "ConfigError" in log.read_text() and "episodes" in log.read_text()
    assert (d.run_dir("core", 10) / "train.failed.ipynb").exists()
    assert schedule.RunFolder(d.run_dir("core", 3)).is_complete()
    assert schedule.run_state(d, "core", 10).status == "missing"


def test_papermill_injects_parameters(tmp_path):
    """``papermill ... -p seed 7`` on the converted train notebook writes the run of seed 7."""
    bin_dir = Path(sys.executable).parent
    root = tmp_path / "results"
    out = tmp_path / "train-7.ipynb"
    convert = subprocess.run(
        [bin_dir / "jupytext", "--to", "ipynb", "--output", "-", design.NOTEBOOKS_DIR / "train.py"],
        capture_output=True,
        check=True,
    )
    subprocess.run(
        [bin_dir / "papermill", "-", out, "-k", "sac-her", "--cwd", design.REPO_ROOT]
        + ["-p", "seed", "7", "-p", "variant", "no_her", "-p", "design", "smoke", "-p", "results_root", root],
        input=convert.stdout,
        capture_output=True,
        check=True,
        env={**os.environ, "STUDY_CACHE": str(tmp_path / "cache")},
    )
    meta = json.loads((root / "runs" / "no_her" / "seed-7" / "run.json").read_text())
    assert (meta["seed"], meta["variant"], meta["complete"]) == (7, "no_her", True)
    assert (root / "runs" / "no_her" / "seed-7" / "evals.csv").exists()
    assert error_outputs(out) == []
