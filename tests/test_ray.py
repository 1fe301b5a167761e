"""The Ray executor: same results as the local executor, retries of killed or failing tasks, no-Ray message.

The Ray tests use one local Ray instance with 2 CPUs and a 200 MB object store for the whole module; they are
skipped only when ``ray`` cannot be imported (CI installs it from requirements.lock).
"""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from study import cli, design, schedule
from study.executors import Job, JobResult, run_job
from study.ray_executor import (
    INSTALL_HINT,
    RayExecutor,
    RayUnavailableError,
    RunWriteError,
    collect,
    local_instance,
    relocate,
    start_local,
    write_outcome,
)
from study.schedule import make_executor

RUN_FILES = ("actor.safetensors", "eval_goals.csv", "evals.csv", "run.json", "train.csv", "train.ipynb")


@pytest.fixture(scope="module")
def ray_local():
    """A local Ray instance shared by the module's tests (2 CPUs, small object store, no dashboard)."""
    import ray

    # The tasks below run callables defined in this file, which the workers cannot import: ship them by value.
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    start_local(local_instance(2, object_store_mb=200))
    yield ray
    ray.shutdown()


def smoke(root: Path, variants=("core", "no_her"), seeds=(3,)) -> design.Design:
    """The smoke design reduced to ``variants`` and ``seeds`` (one seed keeps the module near 2 minutes), under
    ``root``; the run configs are the smoke study's own."""
    return dataclasses.replace(
        design.SMOKE, variants=variants, seeds=seeds, results_root=root, report_dir=root / "report"
    )


@pytest.fixture(scope="module")
def local_study(tmp_path_factory):
    """The reduced smoke study's runs trained by the local executor (the reference the Ray results must equal).

    Locally the runs train as one group (lockstep updates), on Ray one run per task: the files must agree.
    """
    d = smoke(tmp_path_factory.mktemp("local"))
    local = make_executor("local", 2)
    results = schedule.train_missing(d, schedule.plan(d), local, progress=False)
    assert all(r.ok for r in results), results
    assert [r.job.notebook for r in results] == ["train_group"]
    notebooks = schedule.run_jobs(schedule.missing_notebooks(d), local, "notebooks", progress=False)
    assert all(r.ok for r in notebooks), notebooks
    return d


# -- the real study on Ray -----------------------------------------------------------------------------------
def test_ray_study_gives_the_local_executors_files(ray_local, local_study, tmp_path):
    d = smoke(tmp_path / "ray")
    start = time.perf_counter()
    result = schedule.run_study(d, jobs=2, executor=RayExecutor(local_cpus=2), progress=False, report=False)
    print(f"ray: {len(result.trained)} runs in {time.perf_counter() - start:.1f} s")
    assert result.exit_code == 0, result.summary()
    assert sorted(r.job.key for r in result.trained) == sorted(f"{v}/seed-{s}" for v, s in d.runs())
    for variant, seed in d.runs():
        ours, ref = d.run_dir(variant, seed), local_study.run_dir(variant, seed)
        assert sorted(p.name for p in ours.iterdir()) == sorted(RUN_FILES)
        for name in ("evals.csv", "train.csv", "actor.safetensors"):
            assert (ours / name).read_bytes() == (ref / name).read_bytes(), f"{variant}/seed-{seed}/{name}"
        meta, ref_meta = (json.loads((p / "run.json").read_text()) for p in (ours, ref))
        assert meta["complete"] is True and meta["config_hash"] == ref_meta["config_hash"]
        assert meta["subnormals_flushed"] is True  # the worker process trained with them flushed
        log = schedule.log_path(d, variant, seed).read_text()
        assert "# done in" in log
        for text in (log, (ours / "train.ipynb").read_text()):  # they name results/, not the worker's directory
            assert str(d.results_root) in text and "sac-her-ray-" not in text
        for name in RUN_FILES:  # and have the modes a local run gives them
            assert (ours / name).stat().st_mode == (ref / name).stat().st_mode, name
    assert (d.ablations_dir / "no_her.ipynb").exists()  # the ablation notebook ran on the driver

    # Nothing is recomputed; a finished run whose executed notebook is gone gets it again without retraining.
    run = d.run_dir("core", 3)
    before = {name: (run / name).read_bytes() for name in ("run.json", "evals.csv", "train.csv")}
    (run / "train.ipynb").unlink()
    again = schedule.run_study(d, jobs=2, executor=RayExecutor(local_cpus=2), progress=False, report=False)
    assert again.exit_code == 0 and again.trained == []
    assert [r.job.key for r in again.notebooks] == ["core/seed-3"]
    assert {name: (run / name).read_bytes() for name in before} == before and (run / "train.ipynb").exists()


@dataclass
class RecordAttempts:
    """A task target that records each attempt's worker PID, then runs the real job."""

    attempts_dir: Path

    def __call__(self, job: Job) -> JobResult:
        n = len(list(self.attempts_dir.glob("*.attempt")))
        (self.attempts_dir / f"{n}.attempt").write_text(f"{os.getpid()}\n")
        return run_job(job)


def test_killed_worker_is_retried_resumes_and_the_study_completes(ray_local, local_study, tmp_path):
    """SIGKILL the first attempt's worker and its training kernel once the run has written a checkpoint
    (STUDY_RAY_STORAGE): Ray runs the task again, which resumes from that checkpoint and ends with the local
    executor's CSVs.

    The kernel is killed too, as a lost node would lose it: killed alone, the worker leaves its kernel running
    until ipykernel's parent poller notices (up to a second), and a smoke run can finish in that second, so
    the retry would find a complete run instead of a checkpoint."""
    d = smoke(tmp_path / "ray", variants=("core",), seeds=(3,))
    attempts, storage = tmp_path / "attempts", tmp_path / "worker-storage"
    attempts.mkdir()
    killed: list[int] = []

    def kill_first_worker_mid_run() -> None:
        first, deadline = attempts / "0.attempt", time.monotonic() + 150
        while time.monotonic() < deadline:
            locks = list(storage.glob("cache/locks/**/train.lock"))  # holds the training kernel's PID
            if first.exists() and first.read_text().endswith("\n") and list(storage.glob("cache/**/checkpoint.pt")):
                kernel, worker = int(locks[0].read_text()), int(first.read_text())
                for pid in (kernel, worker):
                    os.kill(pid, signal.SIGKILL)
                killed.append(worker)
                return
            time.sleep(0.05)

    killer = threading.Thread(target=kill_first_worker_mid_run, daemon=True)
    killer.start()
    ex = RayExecutor(local_cpus=2, target=RecordAttempts(attempts), storage=str(storage), max_retries=2)
    results = schedule.train_missing(d, schedule.plan(d), ex, progress=False)
    killer.join(timeout=5)
    assert killed, "the first attempt finished before it could be killed"
    assert [r.ok for r in results] == [True], results
    assert len(list(attempts.glob("*.attempt"))) == 2
    run = d.run_dir("core", 3)
    for name in ("evals.csv", "train.csv"):
        assert (run / name).read_bytes() == (local_study.run_dir("core", 3) / name).read_bytes()
    assert json.loads((run / "run.json").read_text())["resumed_from"]  # it went on from the checkpoint
    assert schedule.run_state(d, "core", 3).status == "done"
    assert not list(storage.glob("cache/**/checkpoint.pt"))  # removed once the run completed
    assert not list(storage.glob("*/results/runs/*/*/*"))  # the run's files travelled; none stay behind


# -- retry policy with fake jobs (no training) ---------------------------------------------------------------
@dataclass
class FailingTarget:
    """Writes a failed run folder and its log, then fails with ``error``; counts its attempts."""

    attempts_dir: Path
    error: str

    def __call__(self, job: Job) -> JobResult:
        n = len(list(self.attempts_dir.glob("*.attempt")))
        (self.attempts_dir / f"{n}.attempt").write_text("")
        Path(job.output).parent.mkdir(parents=True, exist_ok=True)
        (Path(job.output).parent / "run.json").write_text('{"status": "failed"}\n')
        Path(job.log).parent.mkdir(parents=True, exist_ok=True)
        Path(job.log).write_text(f"attempt {n}: {self.error}\n")
        return JobResult(job, False, 0.0, self.error)


@pytest.mark.parametrize(
    ("error", "tries"),
    [("DeadKernelError: Kernel died", 3), ("PapermillExecutionError: NonFiniteError: critic loss is nan", 1)],
)
def test_failures_are_retried_a_bounded_number_of_times_then_reported(ray_local, tmp_path, error, tries):
    d = smoke(tmp_path / "ray", variants=("core",), seeds=(3,))
    attempts = tmp_path / "attempts"
    attempts.mkdir()
    ex = RayExecutor(local_cpus=2, target=FailingTarget(attempts, error), max_retries=2)
    result = schedule.run_study(d, jobs=2, executor=ex, progress=False, report=False)
    assert len(list(attempts.glob("*.attempt"))) == tries  # a cell's own error is deterministic: not retried
    assert result.exit_code == 1 and [r.job.key for r in result.failures] == ["core/seed-3"]
    failure = result.failures[0]
    assert failure.error.startswith(error) and ("after 3 attempts" in failure.error) == (tries == 3)
    assert schedule.log_path(d, "core", 3).read_text() == f"attempt {tries - 1}: {error}\n"  # the last attempt's log
    assert json.loads((d.run_dir("core", 3) / "run.json").read_text()) == {"status": "failed"}
    assert schedule.run_state(d, "core", 3).todo  # the next `make study` trains it again


# -- without a cluster -----------------------------------------------------------------------------------------
def test_files_travel_relative_to_the_results_root(tmp_path):
    d = smoke(tmp_path / "driver", variants=("core",), seeds=(3,))
    job = schedule.train_job(d, "core", 3)
    worker = relocate(job, tmp_path / "worker")
    assert worker.parameters == {**job.parameters, "results_root": str(tmp_path / "worker")}
    assert worker.output == tmp_path / "worker" / "runs" / "core" / "seed-3" / "train.ipynb"
    assert worker.log == tmp_path / "worker" / "logs" / "core-seed-3.log"
    run = worker.output.parent
    run.mkdir(parents=True)
    for name in ("run.json", "evals.csv", ".evals.csv.tmp"):
        (run / name).write_bytes(name.encode())
    worker.log.parent.mkdir(parents=True)
    worker.log.write_text("log")
    files = collect(worker, tmp_path / "worker")
    assert sorted(files) == ["logs/core-seed-3.log", "runs/core/seed-3/evals.csv", "runs/core/seed-3/run.json"]

    stale = d.run_dir("core", 3)
    stale.mkdir(parents=True)
    (stale / "actor.safetensors").write_bytes(b"old")  # a file of an earlier attempt must not survive
    written: list[str] = []
    real = __import__("study.ray_executor", fromlist=["atomic_write_bytes"])
    orig = real.atomic_write_bytes
    real.atomic_write_bytes = lambda path, data: (written.append(Path(path).name), orig(path, data))
    try:
        write_outcome(job, files)
    finally:
        real.atomic_write_bytes = orig
    assert written[-1] == "run.json"  # last: the folder looks finished only when everything is there
    assert sorted(p.name for p in stale.iterdir()) == ["evals.csv", "run.json"]
    assert job.log.read_text() == "log"
    with pytest.raises(RunWriteError, match="outside the results root"):
        write_outcome(job, {"../escape.txt": b""})


def test_without_ray_the_executor_says_how_to_install_it(monkeypatch, tmp_path, capsys):
    monkeypatch.setitem(sys.modules, "ray", None)  # `import ray` raises ImportError
    with pytest.raises(RayUnavailableError, match=r"pip install '\.\[ray\]'"):
        make_executor("ray", 2)
    code = cli.main(["study", "--design", "smoke", "--executor", "ray", "--results", str(tmp_path), "--no-progress"])
    assert code != 0
    assert INSTALL_HINT in capsys.readouterr().err
    assert not (tmp_path / "runs").exists()  # nothing was planned or trained
