"""The scheduler without training: run states, jobs, the local executor, staleness of notebooks, the CLI."""

from __future__ import annotations

import contextlib
import dataclasses
import os
import signal
import sys
import time

import psutil
import pytest

from study import design, freshness, schedule
from study.cli import build_parser
from study.config import TRAINING_CODE_VERSION, ConfigError
from study.executors import Event, Job, JobResult, LocalExecutor
from study.schedule import make_executor


@pytest.fixture
def tiny(tmp_path) -> design.Design:
    """The smoke design under a temporary results root, two variants and three seeds."""
    d = schedule.resolve_design("smoke", tmp_path / "results")
    return dataclasses.replace(d, variants=("core", "no_her"), seeds=(3, 10, 42))


def fake_run(d: design.Design, variant: str, seed: int, **meta) -> None:
    """A run folder whose run.json says ``meta`` on top of a complete, up-to-date run."""
    folder = schedule.RunFolder(d.run_dir(variant, seed))
    folder.path.mkdir(parents=True, exist_ok=True)
    full = {
        "complete": True,
        "status": "complete",
        "config_hash": schedule.run_config(d, variant, seed).config_hash(),
        "code_version": TRAINING_CODE_VERSION,
    }
    folder.write_meta(full | meta)
    folder.evals_csv.write_text("episode,env_steps,success_rate,mean_final_distance\n0,0,0,0.1\n")
    folder.train_csv.write_text("episode\n1\n")


def test_plan_classifies_every_run(tiny):
    fake_run(tiny, "core", 3)
    fake_run(tiny, "core", 10, complete=False, status="running")
    fake_run(tiny, "core", 42, config_hash="0000000000000000")
    fake_run(tiny, "no_her", 3, code_version=TRAINING_CODE_VERSION - 1)
    fake_run(tiny, "no_her", 10)
    (tiny.run_dir("no_her", 10) / "train.csv").unlink()
    states = {s.key: s for s in schedule.plan(tiny)}
    assert list(states) == [  # variant-major: a study stopped part-way has whole variants finished
        "core/seed-3",
        "core/seed-10",
        "core/seed-42",
        "no_her/seed-3",
        "no_her/seed-10",
        "no_her/seed-42",
    ]
    got = {k: s.status for k, s in states.items()}
    assert got == {
        "core/seed-3": "done",
        "core/seed-10": "incomplete",
        "core/seed-42": "stale",
        "no_her/seed-3": "stale",
        "no_her/seed-10": "incomplete",
        "no_her/seed-42": "missing",
    }
    assert "config changed" in states["core/seed-42"].reason
    assert "code version" in states["no_her/seed-3"].reason
    assert [s.key for s in schedule.plan(tiny, ["no_her"])] == ["no_her/seed-3", "no_her/seed-10", "no_her/seed-42"]
    text = schedule.describe_plan(list(states.values()))
    assert text.splitlines()[0] == "6 runs: 1 done, 1 missing, 2 incomplete, 2 stale"


def test_plan_fails_fast_on_an_unknown_variant(tiny):
    with pytest.raises(ConfigError, match="unknown variant"):
        schedule.plan(dataclasses.replace(tiny, variants=("core", "no_such_variant")))


def test_train_job_paths(tiny):
    job = schedule.train_job(tiny, "no_her", 42)
    assert job.notebook == "train"
    assert job.output == tiny.run_dir("no_her", 42) / "train.ipynb"
    assert job.log == tiny.logs_dir / "no_her-seed-42.log"
    assert job.parameters == {
        "variant": "no_her",
        "seed": 42,
        "design": "smoke",
        "results_root": str(tiny.results_root),
    }


def test_resolve_design_keeps_results_apart(tmp_path):
    assert schedule.resolve_design("smoke") is design.SMOKE
    assert design.SMOKE.results_root != design.FULL.results_root
    d = schedule.resolve_design("full", tmp_path)
    assert d.results_root == tmp_path.resolve() and d.report_dir == tmp_path.resolve() / "report"
    assert d.overrides == design.FULL.overrides


def test_prepare_rerun_removes_old_outputs_only(tiny):
    fake_run(tiny, "core", 3, complete=False)
    folder = schedule.RunFolder(tiny.run_dir("core", 3))
    (folder.path / "notes.txt").write_text("mine")
    schedule.prepare_rerun(folder)
    assert sorted(p.name for p in folder.path.iterdir()) == ["notes.txt"]


def test_ablation_notebook_is_rebuilt_when_a_run_changes(tiny):
    """By content (study/freshness.py), never by file times: a notebook built from the runs as they are is up to
    date whatever the times say (a clone's checkout order); a run whose content changes makes it stale."""
    for v in ("core", "no_her"):
        for s in tiny.seeds:
            fake_run(tiny, v, s)
    out = schedule.ablation_job(tiny, "no_her").output
    assert schedule.ablation_variants(tiny) == ["no_her"]
    assert schedule.ablation_is_stale(tiny, "no_her")  # missing
    out.parent.mkdir(parents=True)
    assert schedule.ablation_is_stale(tiny, "no_her")  # still: no notebook, no lock entry
    freshness.build(schedule.ablation_target(tiny, "no_her"), lambda: out.write_text("{}"))
    assert not schedule.ablation_is_stale(tiny, "no_her")
    future = time.time() + 10
    run_json = tiny.run_dir("core", 10) / "run.json"
    os.utime(run_json, (future + 10, future + 10))  # newer than the notebook: a time alone changes nothing
    os.utime(out, (future - 1e6, future - 1e6))
    assert not schedule.ablation_is_stale(tiny, "no_her")
    fake_run(tiny, "core", 10, wall_s=3.5)  # the run's content changes
    assert schedule.ablation_is_stale(tiny, "no_her")
    assert "runs/core/seed-10/{run.json," in schedule.ablation_stale_reason(tiny, "no_her")


# -- the local executor (picklable module-level targets) -------------------------------------------------
def _target(job: Job) -> JobResult:
    time.sleep(0.2)
    if job.parameters.get("fail"):
        raise RuntimeError("boom")
    if job.parameters.get("die"):
        os._exit(3)
    return JobResult(job, True, 0.2)


def _jobs(tmp_path, n: int, **special) -> list[Job]:
    return [
        Job(f"j{i}", "train", dict(special) if i == 1 else {}, tmp_path / f"j{i}.ipynb", tmp_path / f"j{i}.log")
        for i in range(n)
    ]


def test_local_executor_runs_in_parallel_and_isolates_failures(tmp_path):
    events: list[Event] = []
    results = LocalExecutor(2, target=_target).run(_jobs(tmp_path, 5, fail=True), events.append)
    assert [r.job.key for r in results] == [f"j{i}" for i in range(5)]
    assert [r.ok for r in results] == [True, False, True, True, True]
    assert "boom" in results[1].error
    running, peak = 0, 0
    for e in events:
        running += 1 if e.kind == "started" else -1
        peak = max(peak, running)
    assert peak == 2 and running == 0
    assert sorted(e.job.key for e in events if e.kind == "finished") == [f"j{i}" for i in range(5)]


def test_local_executor_survives_a_dead_worker(tmp_path):
    results = LocalExecutor(1, target=_target).run(_jobs(tmp_path, 3, die=True))
    assert [r.ok for r in results] == [True, False, True]
    assert "worker process died" in results[1].error


_SLEEPER = """
import os, subprocess, sys, time

def target(job):
    # a worker that starts a process in a session of its own, as papermill starts a notebook's kernel
    kernel = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(300)"], start_new_session=True)
    (job.log.parent / "kernel.pid").write_text(str(kernel.pid))
    time.sleep(300)
"""

_STOPPED_STUDY = """
import signal, sys
# Ctrl-C as a study started from a terminal gets it: a shell starts a background job with SIGINT ignored, and a
# suite started that way (nohup make test &) would otherwise test the shell instead of the executor
signal.signal(signal.SIGINT, signal.default_int_handler)
sys.path.insert(0, sys.argv[1])
from pathlib import Path
import sleeper
from study.cli import sigterm_as_interrupt
from study.executors import Job, LocalExecutor

tmp = Path(sys.argv[1])
jobs = [Job("j", "train", {}, tmp / "j.ipynb", tmp / "j.log")]
try:
    with sigterm_as_interrupt():
        LocalExecutor(1, target=sleeper.target).run(jobs)
except KeyboardInterrupt:
    sys.exit(130)
"""


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_a_stopped_executor_ends_its_jobs_and_their_kernels(tmp_path, sig):
    """The signal reaches the study's process alone (``kill <pid>``, a job scheduler): it still returns within
    seconds, not when the running job would have finished, and the job's kernel does not train on."""
    (tmp_path / "sleeper.py").write_text(_SLEEPER)
    study = psutil.Popen([sys.executable, "-c", _STOPPED_STUDY, str(tmp_path)])
    pid_file = tmp_path / "kernel.pid"
    try:
        deadline = time.monotonic() + 120
        while not pid_file.exists() and time.monotonic() < deadline and study.poll() is None:
            time.sleep(0.2)
        assert pid_file.exists(), "the job never started"
        kernel = psutil.Process(int(pid_file.read_text()))
        assert kernel.is_running()
        study.send_signal(sig)
        assert study.wait(timeout=60) == 130  # a job of 300 s: returning at all shows it was ended, not awaited
        with contextlib.suppress(psutil.NoSuchProcess):  # gone, or a zombie waiting for init to reap it
            assert kernel.status() == psutil.STATUS_ZOMBIE
    finally:  # a failing check leaves nothing behind
        with contextlib.suppress(psutil.NoSuchProcess):
            for p in [*study.children(recursive=True), study]:
                p.kill()
        if pid_file.exists():
            with contextlib.suppress(psutil.NoSuchProcess):
                psutil.Process(int(pid_file.read_text())).kill()


def test_make_executor():
    assert isinstance(make_executor("local", 3), LocalExecutor)
    with pytest.raises(ValueError, match="unknown executor"):
        make_executor("nope", 1)


def test_progress_counts(tmp_path):
    view = schedule.Progress(3, "t", enabled=False)
    jobs = _jobs(tmp_path, 3)
    view(Event("started", jobs[0]))
    view(Event("started", jobs[1]))
    view(Event("finished", jobs[0], JobResult(jobs[0], False, 1.0, "x")))
    assert (view.done, view.running, view.failed) == (1, 1, 1)
    view.close()


def test_cli_parses_study_and_ablation():
    p = build_parser()
    a = p.parse_args(["study", "--design", "smoke", "--jobs", "3", "--executor", "local"])
    assert (a.command, a.design, a.jobs, a.executor) == ("study", "smoke", 3, "local")
    assert a.force is False
    a = p.parse_args(["ablation", "per", "--design", "smoke"])
    assert (a.command, a.variant, a.jobs, a.force) == ("ablation", "per", None, False)
    assert p.parse_args(["study", "--force"]).force and p.parse_args(["ablation", "per", "--force"]).force
    assert p.parse_args(["report", "--force"]).force and not p.parse_args(["report"]).force
    with pytest.raises(SystemExit):
        p.parse_args(["study", "--executor", "nope"])


def test_ablation_of_core_is_refused(tiny):
    with pytest.raises(ConfigError, match="base variant"):
        schedule.run_ablation(tiny, "core", progress=False)


def greedy_groups(runs: list[list[str]], size: int) -> list[list[str]]:
    """The packing :func:`study.schedule.plan_groups` states, written out: each variant's runs (a list, none longer
    than ``size``) join the open group while they fit, else open the next one."""
    groups: list[list[str]] = [[]]
    for unit in runs:
        assert len(unit) <= size
        if len(groups[-1]) + len(unit) > size:
            groups.append([])
        groups[-1] += unit
    return [g for g in groups if g]


def test_the_full_design_trains_whole_variants_per_group_and_sb3_runs_alone(tmp_path):
    """Our agent's variants share one group key: groups of at most GROUP_SIZE runs, each variant's seeds (its
    extra seeds too) in one; Stable-Baselines3 runs alone."""
    d = schedule.resolve_design("full", tmp_path / "results")  # an empty root: every run is missing
    groups = schedule.plan_groups(d, schedule.plan(d))
    keys = [[s.key for s in g] for g in groups]
    sb3 = [v for v in d.variants if schedule.run_config(d, v, d.seeds[0]).implementation == "sb3"]
    ours = [v for v in d.variants if v not in sb3]
    assert sb3 and len(ours) >= 6 and any(len(d.seeds_of(v)) > len(d.seeds) for v in ours)
    whole = greedy_groups([[f"{v}/seed-{s}" for s in d.seeds_of(v)] for v in ours], schedule.GROUP_SIZE)
    assert all(len(g) > len(d.seeds) for g in whole[:-1])  # more than one variant per group
    assert keys[: len(whole)] == whole
    assert keys[len(whole) :] == [[f"{v}/seed-{s}"] for v in sb3 for s in d.seeds_of(v)]
    assert sorted(k for g in keys for k in g) == sorted(f"{v}/seed-{s}" for v, s in d.runs())
    jobs = schedule.training_jobs(d, schedule.plan(d))
    n_sb3 = sum(len(d.seeds_of(v)) for v in sb3)
    assert [j.notebook for j in jobs] == ["train_group"] * len(whole) + ["train"] * n_sb3
    assert jobs[1].parameters["runs"] == keys[1] and jobs[1].output.parent == d.logs_dir
    # a group's log names each variant once, then its seeds: far below the 255 bytes of a file name
    first = list(dict.fromkeys(k.split("/")[0] for k in whole[0]))
    assert (
        jobs[0].output.name == "group-" + "-".join(f"{v}-{'-'.join(map(str, d.seeds_of(v)))}" for v in first) + ".ipynb"
    )
    assert all(len(j.output.name) < 128 for j in jobs)
    # one run per job when asked, and finished runs never join a group
    assert [j.key for j in schedule.training_jobs(d, schedule.plan(d), 1)][:2] == ["core/seed-3", "core/seed-10"]


def test_a_variant_is_never_split_between_groups_it_fits_in(tmp_path):
    """With core's first two seeds done, the next variants still go into groups whole."""
    import dataclasses

    d = schedule.resolve_design("full", tmp_path / "results")
    states = [
        dataclasses.replace(s, status="done") if s.variant == "core" and s.seed in d.seeds[:2] else s
        for s in schedule.plan(d)
    ]
    size = 10
    groups = [[(s.variant, s.seed) for s in g] for g in schedule.plan_groups(d, states, size)]
    ours = [v for v in d.variants if schedule.run_config(d, v, d.seeds[0]).implementation != "sb3"]
    units = [[(v, s) for s in d.seeds_of(v) if not (v == "core" and s in d.seeds[:2])] for v in ours]
    expected = [
        g for u in units for g in ([u] if len(u) <= size else [u[k : k + size] for k in range(0, len(u), size)])
    ]
    packed = greedy_groups([[f"{v}/{s}" for v, s in u] for u in expected], size)
    assert [[f"{v}/{s}" for v, s in g] for g in groups[: len(packed)]] == packed
    assert groups[0][: len(units[0])] == units[0]  # core's eight remaining runs, whole, first
    for v in {v for g in groups for v, _ in g} - {"sb3_core"}:  # each of our variants is whole in one group
        assert sum(1 for g in groups if any(x == v for x, _ in g)) == 1, v
    # a variant with more runs than a group holds is split in groups of that size
    assert [len(g) for g in schedule.plan_groups(d, states, 2)][:3] == [2, 2, 2]


def test_group_size_follows_the_executor():
    assert schedule.resolve_group_size("local", None) == schedule.GROUP_SIZE
    assert schedule.resolve_group_size("ray", None) == 1
    assert schedule.resolve_group_size("local", 1) == 1
    with pytest.raises(ConfigError, match="--group 3 needs the local executor"):
        schedule.resolve_group_size("ray", 3)


def test_run_keys_parse_and_bad_ones_are_named():
    assert schedule.parse_run_key("per/seed-1000") == ("per", 1000)
    for bad in ("core", "core/seed-", "/seed-3", "core/seed-x"):
        with pytest.raises(ConfigError, match="is not of the form"):
            schedule.parse_run_key(bad)


def test_two_invocations_keep_their_own_rows_of_the_study_log(tiny):
    """Two ablations at once (one per core) each rewrite their row of one log: a write waits for the other's
    read-modify-write, so neither row is lost or reverted."""
    import threading

    import pandas as pd

    from study.runs import folder_lock

    todo = [s for s in schedule.plan(tiny) if s.todo]
    first = schedule.InvocationLog(tiny, "local", 1, todo[:1])
    second = schedule.InvocationLog(tiny, "local", 1, todo[1:2])
    with folder_lock(tiny.study_log.parent):  # a read-modify-write of another process in progress
        closing = threading.Thread(target=first.close, args=("finished",))
        closing.start()
        closing.join(0.3)
        assert closing.is_alive()  # it waits for the lock instead of writing over the other's row
    closing.join(5)
    assert not closing.is_alive()
    second.close("interrupted")
    log = pd.read_csv(tiny.study_log, keep_default_na=False)
    assert list(log["outcome"]) == ["finished", "interrupted"]
    assert list(log["runs_todo"]) == [1, 1]
