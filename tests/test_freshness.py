"""Staleness by content (study/freshness.py): the ablation notebooks, the report and the README's generated blocks
are rebuilt when the contents of their inputs differ from what their locks record, never because of file times.

Every study here is a tiny synthetic one (tests/synthetic.py) whose notebooks and report are "built" by stand-ins
(an executor that writes each job's notebook, a report builder that writes a few files): no notebook executes, so
each test takes a second or two. The scheduler's own code decides what to rebuild and writes the locks.
"""

from __future__ import annotations

import json
import os
import random
import shutil
import subprocess
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study import freshness, schedule
from study.cli import build_parser
from study.design import Design
from study.executors import Event, Job, JobResult

VARIANTS = ("core", "large_buffer", "fixed_alpha")
SEEDS = (3, 10)
REPORT_FILES = ("REPORT.md", "REPORT.html", "report.ipynb", "data/final.csv", "figures/curves.png")


@dataclass
class NotebookWriter:
    """An executor that 'executes' each job by writing its notebook (its parameters), in this process."""

    ran: list[str] = field(default_factory=list)
    trains_groups: bool = True

    def run(self, jobs: Sequence[Job], on_event: Callable[[Event], None] | None = None) -> list[JobResult]:
        out = []
        for job in jobs:
            self.ran.append(job.key)
            job.output.parent.mkdir(parents=True, exist_ok=True)
            job.output.write_text(json.dumps(job.parameters, sort_keys=True, default=str) + "\n")
            out.append(JobResult(job, True, 0.0))
        return out


@dataclass
class ReportWriter:
    """A stand-in for :func:`study.analysis.report.render_notebook`: the report's files from the runs' evals.csv
    (and, for a report that publishes the README, its generated blocks), counted in ``calls``."""

    readme: Path | None = None
    calls: list[bool] = field(default_factory=list)
    before: Callable[[Design], None] | None = None

    def __call__(self, d: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
        if self.before is not None:
            self.before(d)
        self.calls.append(allow_partial)
        means = [float(pd.read_csv(d.run_dir(v, s) / "evals.csv")["success_rate"].mean()) for v, s in d.runs()]
        text = f"# Report\n\nallow_partial {allow_partial}, mean success {sum(means) / len(means):.6f}\n"
        for name in REPORT_FILES:
            (d.report_dir / name).parent.mkdir(parents=True, exist_ok=True)
            (d.report_dir / name).write_text(f"{name}\n{text}")
        if self.readme is not None:
            publish(self.readme, d)
        return d.report_dir / "report.ipynb", d.report_dir / "REPORT.html"


def publish(readme: Path, d: Design) -> None:
    """What :func:`study.analysis.report.publish_readme` does, in small: the findings block from REPORT.md."""
    report = (d.report_dir / "REPORT.md").read_text().splitlines()[-1]
    text = readme.read_text()
    head, rest = text.split("<!-- findings:start -->\n")
    _, tail = rest.split("<!-- findings:end -->")
    readme.write_text(f"{head}<!-- findings:start -->\n- {report}\n<!-- findings:end -->{tail}")


def make_study(tmp: Path, monkeypatch: pytest.MonkeyPatch, readme: Path | None = None, **design: object) -> Design:
    """A complete synthetic study under ``tmp`` whose ablation notebooks and report the scheduler has built (with
    the stand-ins), so that its locks are written; the stages are skipped (they need the simulator)."""
    import study.analysis.report as report_mod
    import study.stages

    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
    monkeypatch.setattr(study.stages, "run_stages", lambda *a, **k: {})
    monkeypatch.setattr(report_mod, "render_notebook", ReportWriter(readme))
    if readme is not None:
        monkeypatch.setattr(freshness, "publishes_readme", lambda d: True)
        monkeypatch.setattr(freshness, "README", readme)
        monkeypatch.setattr(report_mod, "publish_readme", lambda d, readme=None: publish(freshness.README, d))
    d = sy.synthetic_design(tmp, variants=VARIANTS, seeds=SEEDS, **design)
    sy.write_study(d)
    result = schedule.run_study(d, executor=NotebookWriter(), progress=False)
    assert result.exit_code == 0 and result.report is not None and result.report.ok, result.summary()
    assert nothing_stale(d)
    return d


def nothing_stale(d: Design) -> bool:
    return (
        not schedule.stale_ablations(d) and not schedule.report_stale_reason(d) and not schedule.readme_stale_reason(d)
    )


def stale(d: Design) -> dict[str, bool]:
    """Which outputs of ``d`` a study would rebuild."""
    return {v: schedule.ablation_is_stale(d, v) for v in schedule.ablation_variants(d)} | {
        "report": schedule.report_is_stale(d)
    }


def change_run(d: Design, variant: str, seed: int) -> None:
    """A new value in one run's evals.csv (the run stays complete and up to date: only its content changes)."""
    path = d.run_dir(variant, seed) / "evals.csv"
    df = pd.read_csv(path)
    df.loc[df.index[-1], "success_rate"] = 0.5 if df["success_rate"].iloc[-1] != 0.5 else 0.25
    df.to_csv(path, index=False)


def files_of(root: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under ``root``: its bytes and mtime."""
    return {str(p.relative_to(root)): (p.read_bytes(), p.stat().st_mtime_ns) for p in root.rglob("*") if p.is_file()}


@pytest.fixture
def study(tmp_path, monkeypatch) -> Design:
    return make_study(tmp_path / "study", monkeypatch)


@pytest.fixture
def code_copy(tmp_path, monkeypatch) -> Path:
    """A copy of the project's code that :mod:`study.freshness` hashes instead of the working tree (tests edit it)."""
    root = tmp_path / "code"
    for name in ("study", "agents", "notebooks", "docs"):
        shutil.copytree(design_mod.REPO_ROOT / name, root / name, ignore=shutil.ignore_patterns("__pycache__"))
    for lock in design_mod.REPO_ROOT.glob("requirements*.lock"):
        shutil.copyfile(lock, root / lock.name)
    monkeypatch.setattr(freshness, "CODE_ROOT", root)
    return root


# -- the lock ----------------------------------------------------------------------------------------------
def test_the_locks_record_the_hash_of_every_input_and_output(study):
    lock = json.loads((study.ablations_dir / freshness.ABLATION_LOCK).read_text())
    assert lock["schema"] == freshness.LOCK_SCHEMA and sorted(lock["stages"]) == ["fixed_alpha", "large_buffer"]
    entry = lock["stages"]["fixed_alpha"]
    assert entry["params"] == {
        "design": "synthetic",
        "jobs": 1,
        "python": freshness.python_version(),
        "results_root": "results",
        "variant": "fixed_alpha",
    }
    deps = entry["deps"]
    for key in ("notebooks/ablation.py", "study/notebooks.py", "ablations/core.toml", "ablations/fixed_alpha.toml"):
        assert key in deps, key
    assert "requirements.lock" in deps and "ablations/large_buffer.toml" not in deps
    runs = [k for k in deps if k.startswith("results/runs/")]
    assert runs == sorted(
        f"results/runs/{v}/seed-{s}/{{run.json,evals.csv,train.csv}}" for v in ("core", "fixed_alpha") for s in SEEDS
    )
    notebook = study.ablations_dir / "fixed_alpha.ipynb"
    assert entry["outs"] == {"results/ablations/fixed_alpha.ipynb": freshness.file_sha256(notebook)}
    assert all(len(h) == 64 for h in [*deps.values(), *entry["outs"].values()])

    report = json.loads((study.report_dir / freshness.REPORT_LOCK).read_text())["stages"]["report"]
    assert report["params"]["allow_partial"] is False and report["params"]["report_dir"] == "report"
    for key in ("notebooks/report.py", "study/analysis/report.py", "study/analysis/templates/report.md.j2"):
        assert key in report["deps"], key
    assert "results/runs/large_buffer/seed-3/{run.json,evals.csv,train.csv,eval_goals.csv}" in report["deps"]
    assert sorted(report["outs"]) == sorted(f"report/{name}" for name in REPORT_FILES)


def test_a_copy_with_shuffled_file_times_is_up_to_date_and_a_study_writes_nothing(study, tmp_path, monkeypatch):
    """What a fresh clone looks like: the same bytes, file times in checkout order (here: random)."""
    clone = tmp_path / "clone"
    for name in ("ablations", "results", "report"):
        shutil.copytree(study.results_root.parent / name, clone / name)
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", clone / "ablations")
    d = sy.synthetic_design(clone, variants=VARIANTS, seeds=SEEDS)
    rng = random.Random(7)
    for p in clone.rglob("*"):
        t = rng.uniform(1e9, 1.7e9)
        os.utime(p, (t, t))
    assert nothing_stale(d), stale(d)
    dry = schedule.describe_dry_run(d, schedule.plan(d))
    assert "would train nothing" in dry and "ablation notebooks: up to date" in dry
    assert "REPORT.md is up to date (its inputs match its lock)" in dry
    before = files_of(clone)
    ex = NotebookWriter()
    result = schedule.run_study(d, executor=ex, progress=False)
    assert result.exit_code == 0 and ex.ran == [] and result.notebooks == [] and result.report is None
    assert files_of(clone) == before, "a study on an up-to-date copy writes nothing"


def test_touching_files_changes_nothing(study):
    later = 2e9
    for p in study.results_root.parent.rglob("*"):
        os.utime(p, (later, later))
    assert nothing_stale(study), stale(study)
    ex = NotebookWriter()
    assert schedule.run_study(study, executor=ex, progress=False).report is None and ex.ran == []


# -- what changes rebuild what -----------------------------------------------------------------------------
def test_changing_one_run_rebuilds_exactly_its_notebook_and_the_report(study):
    change_run(study, "fixed_alpha", 10)
    assert stale(study) == {"large_buffer": False, "fixed_alpha": True, "report": True}
    assert "results/runs/fixed_alpha/seed-10/{" in schedule.ablation_stale_reason(study, "fixed_alpha")
    assert "results/runs/fixed_alpha/seed-10/{" in schedule.report_stale_reason(study)
    dry = schedule.describe_dry_run(study, schedule.plan(study))
    assert "would execute 1 ablation notebooks:\n  fixed_alpha: inputs changed" in dry
    assert "would run the stages, then rebuild the report in" in dry
    ex = NotebookWriter()
    result = schedule.run_study(study, executor=ex, progress=False)
    assert ex.ran == ["ablation/fixed_alpha"] and result.report is not None and result.report.ok
    assert nothing_stale(study)
    change_run(study, "core", 3)  # every notebook shows core
    assert stale(study) == {"large_buffer": True, "fixed_alpha": True, "report": True}


def test_an_extra_seed_marks_only_the_notebooks_that_show_it(tmp_path, monkeypatch):
    """The content-based form of test_designs' extra-seeds test: a run of an extra seed is an input of its
    variant's notebook and of the report; an extra seed of core, of every notebook."""
    d = make_study(tmp_path, monkeypatch, extra_seeds={"fixed_alpha": (7,), "core": (8,)})
    assert (7 in d.seeds_of("fixed_alpha")) and (8 in d.seeds_of("core"))
    change_run(d, "fixed_alpha", 7)
    assert stale(d) == {"large_buffer": False, "fixed_alpha": True, "report": True}
    change_run(d, "core", 8)
    assert stale(d) == {"large_buffer": True, "fixed_alpha": True, "report": True}


def test_changing_a_variant_or_design_file_rebuilds_what_reads_it(tmp_path, monkeypatch):
    designs = tmp_path / "designs"
    designs.mkdir()
    (designs / "synthetic.toml").write_text('comparisons = "comparisons.toml"\nseeds = [3, 10]\n')
    (designs / "comparisons.toml").write_text("# the comparisons\n")
    d = make_study(tmp_path, monkeypatch, source=designs / "synthetic.toml")
    # a variant file: its notebook and the report (a comment changes no config hash: the runs stay done)
    path = design_mod.variant_file("large_buffer")
    path.write_text(path.read_text() + "# a note\n")
    assert all(s.status == "done" for s in schedule.plan(d))
    assert stale(d) == {"large_buffer": True, "fixed_alpha": False, "report": True}
    assert "ablations/large_buffer.toml" in schedule.ablation_stale_reason(d, "large_buffer")
    schedule.run_study(d, executor=NotebookWriter(), progress=False)
    assert nothing_stale(d)
    # the comparisons file is read by the report only; the design file by everything
    (designs / "comparisons.toml").write_text("# the comparisons, edited\n")
    assert stale(d) == {"large_buffer": False, "fixed_alpha": False, "report": True}
    (designs / "synthetic.toml").write_text('comparisons = "comparisons.toml"\nseeds = [3, 10]  # edited\n')
    assert stale(d) == {"large_buffer": True, "fixed_alpha": True, "report": True}


def test_a_variant_files_schedule_is_an_input():
    files = freshness.variant_files(["alpha_switch"])  # the committed variant follows core's entropy schedule
    assert design_mod.REPO_ROOT / "ablations" / "schedules" / "entropy_core.csv" in files
    assert files[0] == design_mod.variant_file("core")


def test_changing_an_analysis_module_rebuilds_what_imports_it(code_copy, tmp_path, monkeypatch):
    d = make_study(tmp_path, monkeypatch)
    report = {
        freshness.code_label(p)
        for p in freshness.import_closure([code_copy / "notebooks" / "report.py", "study.analysis.report"])
    }
    ablation = {
        freshness.code_label(p)
        for p in freshness.import_closure([code_copy / "notebooks" / "ablation.py", "study.notebooks"])
    }
    only_report = sorted(m for m in report - ablation if m.startswith("study/analysis/"))
    both = sorted(m for m in report & ablation if m.startswith("study/analysis/") and not m.endswith("__init__.py"))
    assert only_report and both, (report, ablation)
    with open(code_copy / only_report[0], "a") as f:
        f.write("\n# edited\n")
    assert stale(d) == {"large_buffer": False, "fixed_alpha": False, "report": True}
    assert only_report[0] in schedule.report_stale_reason(d)
    with open(code_copy / both[0], "a") as f:
        f.write("\n# edited\n")
    assert stale(d) == {"large_buffer": True, "fixed_alpha": True, "report": True}
    assert both[0] in schedule.ablation_stale_reason(d, "fixed_alpha")


def test_the_import_closure_follows_the_code(code_copy, tmp_path, monkeypatch):
    """A module that nothing imports is no input; importing it from the report builder makes it one (and the report
    stale); the templates a module names are inputs."""
    d = make_study(tmp_path, monkeypatch)
    entries = [code_copy / "notebooks" / "report.py", "study.analysis.report"]
    new = code_copy / "study" / "analysis" / "brand_new.py"
    new.write_text('"""Imported by nothing yet."""\n')
    assert new not in freshness.import_closure(entries) and not schedule.report_is_stale(d)
    builder = code_copy / "study" / "analysis" / "report.py"
    builder.write_text(builder.read_text() + "\nfrom study.analysis import brand_new  # noqa: E402, F401\n")
    assert new in freshness.import_closure(entries)
    assert "study/analysis/brand_new.py" in schedule.report_target(d).deps()
    assert schedule.report_is_stale(d) and not schedule.ablation_is_stale(d, "fixed_alpha")
    template = code_copy / "study" / "analysis" / "templates" / "report.md.j2"
    assert "study/analysis/templates/report.md.j2" in schedule.report_target(d).deps()
    assert template.exists()


def test_the_import_rule(tmp_path, monkeypatch):
    """Module-level imports are followed; imports inside functions only in the entries and the deep packages; none
    under TYPE_CHECKING; parent packages count; only the project's own packages."""
    root = tmp_path / "root"
    pkg = root / "pkg"
    (pkg / "deep").mkdir(parents=True)
    files = {
        "pkg/__init__.py": "",
        "pkg/a.py": "import json\nfrom pkg import b\n\ndef f():\n    from pkg import lazy_of_a\n",
        "pkg/b.py": "from typing import TYPE_CHECKING\nif TYPE_CHECKING:\n    from pkg import typing_only\n",
        "pkg/lazy_of_a.py": "",
        "pkg/typing_only.py": "",
        "pkg/lazy_of_entry.py": "",
        "pkg/deep/__init__.py": "",
        "pkg/deep/d.py": "def g():\n    from ..lazy_of_deep import x\n",
        "pkg/lazy_of_deep.py": "x = 1\n",
        "pkg/unused.py": "",
        "entry.py": "import pkg.a\nfrom pkg.deep import d\n\ndef main():\n    import pkg.lazy_of_entry\n",
    }
    for name, text in files.items():
        (root / name).write_text(text)
    monkeypatch.setattr(freshness, "DEEP_PACKAGES", ("pkg.deep",))
    got = {p.relative_to(root).as_posix() for p in freshness.import_closure([root / "entry.py"], root=root)}
    assert got == {
        "entry.py",
        "pkg/__init__.py",
        "pkg/a.py",
        "pkg/b.py",
        "pkg/deep/__init__.py",
        "pkg/deep/d.py",
        "pkg/lazy_of_deep.py",
        "pkg/lazy_of_entry.py",
    }


def test_the_real_closures_hold_the_analysis_code_and_not_the_training_code():
    report = {freshness.code_label(p) for p in freshness.import_closure(["study.analysis.report"])}
    assert {"study/analysis/report.py", "study/notebooks.py", "study/design.py"} <= report
    assert "study/train.py" not in report and "study/schedule.py" not in report
    data = {freshness.code_label(p) for p in freshness.read_files(freshness.import_closure(["study.analysis.report"]))}
    assert "study/analysis/templates/report.md.j2" in data


# -- parameters and force ----------------------------------------------------------------------------------
def test_changing_a_build_parameter_marks_the_report_stale(study):
    assert not schedule.report_is_stale(study)
    why = schedule.report_stale_reason(study, allow_partial=True)
    assert why == "build parameters changed: allow_partial False -> True"
    assert "reps None -> 200" in schedule.report_stale_reason(study, reps=200)
    schedule.render_report(
        study, allow_partial=True
    )  # another command's build (python -m study report --allow-partial)
    assert not schedule.report_is_stale(study, allow_partial=True)
    assert schedule.report_is_stale(study)  # so `make study` (allow_partial False) rebuilds it
    ex = NotebookWriter()
    result = schedule.run_study(study, executor=ex, progress=False)
    assert result.report is not None and result.report.ok and ex.ran == [] and nothing_stale(study)


def test_force_rebuilds_everything(study, capsys):
    assert "forced (--force)" in schedule.describe_dry_run(study, schedule.plan(study), force=True)
    before = (study.report_dir / freshness.REPORT_LOCK).read_bytes()
    ex = NotebookWriter()
    result = schedule.run_study(study, executor=ex, progress=False, force=True)
    assert ex.ran == ["ablation/large_buffer", "ablation/fixed_alpha"] and result.report is not None
    assert result.report.ok and nothing_stale(study)
    assert (study.report_dir / freshness.REPORT_LOCK).read_bytes() == before  # the same inputs, the same lock
    assert "forced (--force)" in capsys.readouterr().err


def test_the_force_flag_reaches_every_command():
    p = build_parser()
    assert p.parse_args(["study", "--force"]).force and not p.parse_args(["study"]).force
    assert p.parse_args(["ablation", "per", "--force"]).force and p.parse_args(["report", "--force"]).force
    for target, command in (("study", "study study"), ("ablation", "study ablation per"), ("report", "study report")):
        args = ["make", "-n", target, "FORCE=1", "NAME=per", "STAMP=", "BENCH_STAMP=", f"PY={sys.executable}"]
        res = subprocess.run(args, cwd=design_mod.REPO_ROOT, capture_output=True, text=True, timeout=60)
        line = next(x for x in res.stdout.splitlines() if command in x)
        assert line.rstrip().endswith("--force"), res.stdout
        res = subprocess.run(args[:3] + args[4:], cwd=design_mod.REPO_ROOT, capture_output=True, text=True, timeout=60)
        assert "--force" not in res.stdout


def test_an_ablation_command_builds_only_a_stale_notebook(study, monkeypatch):
    real = schedule.run_job

    def run_job(job: Job, action: Callable[[], object] | None = None) -> JobResult:
        return real(job, action) if action is not None else NotebookWriter().run([job])[0]

    monkeypatch.setattr(schedule, "run_job", run_job)
    assert schedule.run_ablation(study, "fixed_alpha", executor=NotebookWriter(), progress=False).notebooks == []
    change_run(study, "fixed_alpha", 3)
    result = schedule.run_ablation(study, "fixed_alpha", executor=NotebookWriter(), progress=False)
    assert [r.job.key for r in result.notebooks] == ["ablation/fixed_alpha"] and not stale(study)["fixed_alpha"]
    forced = schedule.run_ablation(study, "large_buffer", executor=NotebookWriter(), progress=False, force=True)
    assert [r.job.key for r in forced.notebooks] == ["ablation/large_buffer"]


# -- interrupted builds ------------------------------------------------------------------------------------
def test_an_interrupted_build_leaves_no_temporary_and_no_lock_update(study, monkeypatch):
    import study.analysis.report as report_mod

    change_run(study, "large_buffer", 3)
    lock = study.report_dir / freshness.REPORT_LOCK
    before = lock.read_bytes()
    scratch = [study.report_dir / ".report.tmp.ipynb", study.report_dir / ".REPORT.md.tmp"]

    def stopped(d: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
        for p in scratch:
            p.write_text("half")
        (d.report_dir / "REPORT.md").write_text("half a report\n")
        raise KeyboardInterrupt

    monkeypatch.setattr(report_mod, "render_notebook", stopped)
    with pytest.raises(KeyboardInterrupt):
        schedule.render_report(study)
    assert not any(p.exists() for p in scratch) and lock.read_bytes() == before
    assert schedule.report_is_stale(study)

    def failing(d: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
        scratch[0].write_text("half")
        raise RuntimeError("a cell failed")

    monkeypatch.setattr(report_mod, "render_notebook", failing)
    result = schedule.build_report(study)  # the pipeline's build: a failure is a result
    assert not result.ok and "a cell failed" in result.error
    assert not scratch[0].exists() and lock.read_bytes() == before and schedule.report_is_stale(study)

    # a stray temporary of an earlier crash is removed before the next build starts
    scratch[0].write_text("left by a kill -9")
    seen: list[bool] = []
    writer = ReportWriter(before=lambda d: seen.append(scratch[0].exists()))
    monkeypatch.setattr(report_mod, "render_notebook", writer)
    schedule.render_report(study)
    assert seen == [False] and not scratch[0].exists() and not schedule.report_is_stale(study)


def test_an_interrupted_ablation_build_leaves_no_temporary_and_no_lock_update(study):
    change_run(study, "fixed_alpha", 3)
    lock = study.ablations_dir / freshness.ABLATION_LOCK
    before = lock.read_bytes()
    tmp = study.ablations_dir / ".fixed_alpha.tmp.ipynb"

    class Stopped(NotebookWriter):
        def run(self, jobs: Sequence[Job], on_event: Callable[[Event], None] | None = None) -> list[JobResult]:
            tmp.write_text("half")
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        schedule.run_study(study, executor=Stopped(), progress=False)
    assert not tmp.exists() and lock.read_bytes() == before and schedule.ablation_is_stale(study, "fixed_alpha")


def test_an_interrupted_notebook_execution_leaves_no_temporary(tmp_path, monkeypatch):
    """:func:`study.notebooks.execute_notebook` itself: a stray temporary is removed first, an interrupt leaves
    none, a failing cell leaves the failed notebook only."""
    import papermill

    from study import notebooks

    monkeypatch.setattr(notebooks, "ensure_kernel", lambda: notebooks.KERNEL)
    out = tmp_path / "nb" / "ablation.ipynb"
    tmp, src = out.with_name(".ablation.tmp.ipynb"), out.with_name(".ablation.src.ipynb")
    tmp.parent.mkdir()
    tmp.write_text("stray")
    seen: list[bool] = []

    def interrupted(source: str, output: str, **kwargs: object) -> None:
        seen.append(Path(output).exists())
        Path(output).write_text("half")
        raise KeyboardInterrupt

    monkeypatch.setattr(papermill, "execute_notebook", interrupted)
    with pytest.raises(KeyboardInterrupt):
        notebooks.execute_notebook("ablation", out, {"variant": "per"})
    assert seen == [False] and not tmp.exists() and not src.exists() and not out.exists()

    def failing(source: str, output: str, **kwargs: object) -> None:
        Path(output).write_text("{}")
        raise RuntimeError("a cell failed")

    monkeypatch.setattr(papermill, "execute_notebook", failing)
    with pytest.raises(RuntimeError):
        notebooks.execute_notebook("ablation", out, {"variant": "per"})
    assert sorted(p.name for p in out.parent.iterdir()) == ["ablation.failed.ipynb"]


def test_a_lock_is_not_written_when_the_inputs_changed_during_the_build(study, monkeypatch):
    import study.analysis.report as report_mod

    change_run(study, "core", 10)
    before = (study.report_dir / freshness.REPORT_LOCK).read_bytes()
    monkeypatch.setattr(report_mod, "render_notebook", ReportWriter(before=lambda d: None))
    target = schedule.report_target(study)
    with freshness.Build(target) as b:
        change_run(study, "core", 3)  # another process finished a run meanwhile
        b.ok = True
    assert not b.recorded and (study.report_dir / freshness.REPORT_LOCK).read_bytes() == before


# -- the README's generated blocks -------------------------------------------------------------------------
def test_the_readmes_generated_blocks_are_locked_by_content(tmp_path, monkeypatch):
    readme = tmp_path / "README.md"
    readme.write_text("# Title\n\n<!-- findings:start -->\n- old\n<!-- findings:end -->\n\nprose\n")
    d = make_study(tmp_path / "study", monkeypatch, readme=readme)
    lock = json.loads((d.report_dir / freshness.README_LOCK).read_text())["stages"]["readme"]
    assert list(lock["outs"]) == ["README.md#findings"] and "report/REPORT.md" in lock["deps"]
    readme.write_text(readme.read_text().replace("prose", "prose the lead edits"))  # outside the blocks
    assert nothing_stale(d)
    readme.write_text(readme.read_text().replace("- allow_partial", "- edited by hand, allow_partial"))
    assert "README.md#findings" in schedule.readme_stale_reason(d) and not schedule.report_is_stale(d)
    result = schedule.run_study(d, executor=NotebookWriter(), progress=False)
    assert result.report is None and nothing_stale(d)  # the blocks written again, no rebuild
    assert "edited by hand" not in readme.read_text()
    change_run(d, "core", 3)  # a rebuilt report writes the README too, and both locks
    result = schedule.run_study(d, executor=NotebookWriter(), progress=False)
    assert result.report is not None and result.report.ok and nothing_stale(d)


def test_only_the_repositorys_own_report_has_a_readme_lock(study):
    assert freshness.readme_target(study) is None and schedule.readme_stale_reason(study) == ""
    assert freshness.readme_target(design_mod.FULL) is not None
    assert not (study.report_dir / freshness.README_LOCK).exists()


def test_a_broken_or_foreign_lock_counts_as_no_lock(study):
    lock = study.ablations_dir / freshness.ABLATION_LOCK
    lock.write_text("{not json")
    assert "no entry in ablations.lock.json" in schedule.ablation_stale_reason(study, "fixed_alpha")
    lock.write_text(json.dumps({"schema": 99, "stages": {}}))
    assert schedule.ablation_is_stale(study, "large_buffer")
