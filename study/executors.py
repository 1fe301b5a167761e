"""Where the jobs of a study run: one small interface and a local process-pool implementation.

A :class:`Job` is one notebook execution (a training run, an ablation notebook) with its log file. An
executor runs a list of jobs and reports each start and finish through ``on_event``; it never raises for a
failing job: the failure comes back as a :class:`JobResult` with ``ok=False`` and the log path, and the
other jobs still run. A cluster executor (:mod:`study.ray_executor`) implements the same :meth:`Executor.run`.
"""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import multiprocessing
import os
import sys
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures.process import BrokenProcessPool
from contextlib import contextmanager, redirect_stderr, redirect_stdout
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO, Any, Literal, Protocol

import psutil


@dataclass(frozen=True)
class Job:
    """One notebook execution: ``notebooks/<notebook>.py`` with ``parameters``, written to ``output``."""

    key: str
    """A short unique name, e.g. ``core/seed-3`` (shown in the progress view and the failure list)."""
    notebook: str
    """Name of the notebook in ``notebooks/`` (without ``.py``)."""
    parameters: dict[str, Any]
    """Papermill parameters injected into the notebook's ``parameters`` cell."""
    output: Path
    """Where the executed notebook is written (next to the outputs it produced)."""
    log: Path
    """The job's log: papermill's cell output and any traceback."""


@dataclass(frozen=True)
class JobResult:
    """How one job ended."""

    job: Job
    ok: bool
    wall_s: float
    error: str = ""
    """The last line of the exception when ``ok`` is false."""


@dataclass(frozen=True)
class Event:
    """A job started (``result`` is None) or finished."""

    kind: Literal["started", "finished"]
    job: Job
    result: JobResult | None = None


OnEvent = Callable[[Event], None]


@contextmanager
def _fds_to(f: IO[str]) -> Iterator[None]:
    """Point file descriptors 1 and 2 at ``f`` for the block, so that child processes (the kernel) write there."""
    sys.stdout.flush()
    sys.stderr.flush()
    saved = [os.dup(1), os.dup(2)]
    try:
        os.dup2(f.fileno(), 1)
        os.dup2(f.fileno(), 2)
        yield
    finally:
        os.dup2(saved[0], 1)
        os.dup2(saved[1], 2)
        for fd in saved:
            os.close(fd)


def run_job(job: Job, action: Callable[[], object] | None = None) -> JobResult:
    """Execute ``job``'s notebook with its output and errors in ``job.log``; never raises (but for Ctrl-C).

    papermill's ``log_output`` streams every cell's output into the log as it runs, so a long job can be
    followed with ``tail -f``; a failing cell's traceback goes to the end of the same file. ``action``, when
    given, runs instead of the plain notebook execution, with the same log and error capture (the report
    step uses it for the report builder's own notebook runner).
    """
    import logging

    from study.notebooks import execute_notebook

    start = time.perf_counter()
    log = Path(job.log)
    log.parent.mkdir(parents=True, exist_ok=True)
    with log.open("w", buffering=1) as f, _fds_to(f), redirect_stdout(f), redirect_stderr(f):
        handler = logging.StreamHandler(f)
        handler.setFormatter(logging.Formatter("%(message)s"))
        pm_logger = logging.getLogger("papermill")
        pm_logger.addHandler(handler)
        pm_logger.setLevel(logging.INFO)
        print(f"# {job.key}: notebooks/{job.notebook}.py -> {job.output}", flush=True)
        print(f"# parameters: {job.parameters}", flush=True)
        try:
            if action is None:
                execute_notebook(job.notebook, job.output, job.parameters, log_output=True)
            else:
                action()
        except Exception as e:  # a failing job is a result, not a crash of the study
            traceback.print_exc(file=f)
            lines = str(e).strip().splitlines()
            err = f"{type(e).__name__}: {lines[-1] if lines else ''}".strip()
            return JobResult(job, False, time.perf_counter() - start, err)
        finally:
            pm_logger.removeHandler(handler)
        print(f"# done in {time.perf_counter() - start:.1f} s", flush=True)
    return JobResult(job, True, time.perf_counter() - start)


class Executor(Protocol):
    """Runs jobs; the one interface every executor implements."""

    def run(self, jobs: Sequence[Job], on_event: OnEvent | None = None) -> list[JobResult]:
        """Run every job, calling ``on_event`` at each start and finish; results in the order of ``jobs``."""
        ...


@dataclass
class LocalExecutor:
    """Jobs in parallel on this machine, at most ``workers`` at a time, each in its own process.

    A job is submitted only when a worker is free, so "started" means running, not queued. Each job's
    notebook runs in its own kernel process; the pool's process only drives it. When :meth:`run` is
    interrupted (Ctrl-C, or SIGTERM through the CLI), the running jobs are ended with their kernels
    (:func:`_end_processes`) before the interrupt goes on: nothing keeps training behind a stopped study.
    """

    workers: int = field(default_factory=lambda: os.cpu_count() or 1)
    target: Callable[[Job], JobResult] = run_job
    """The function that runs one job (a test may pass another picklable function)."""

    def run(self, jobs: Sequence[Job], on_event: OnEvent | None = None) -> list[JobResult]:
        emit = on_event or (lambda _event: None)
        results: dict[int, JobResult] = {}
        todo = list(enumerate(jobs))
        todo.reverse()
        # spawn: the parent may hold threads (tqdm's monitor, kernels' ZMQ) that fork would copy half-alive.
        ctx = multiprocessing.get_context("spawn")
        pool = cf.ProcessPoolExecutor(max_workers=max(1, self.workers), mp_context=ctx)
        running: dict[cf.Future[JobResult], tuple[int, Job]] = {}
        try:
            while todo or running:
                while todo and len(running) < self.workers:
                    i, job = todo.pop()
                    try:
                        fut = pool.submit(self.target, job)
                    except BrokenProcessPool:  # a worker died earlier: carry on with a fresh pool
                        pool.shutdown(wait=False, cancel_futures=True)
                        pool = cf.ProcessPoolExecutor(max_workers=max(1, self.workers), mp_context=ctx)
                        fut = pool.submit(self.target, job)
                    running[fut] = (i, job)
                    emit(Event("started", job))
                done, _ = cf.wait(running, return_when=cf.FIRST_COMPLETED)
                for fut in done:
                    i, job = running.pop(fut)
                    try:
                        result = fut.result()
                    except BrokenProcessPool as e:  # the worker process died (killed, out of memory)
                        result = JobResult(job, False, 0.0, f"worker process died: {e}")
                    except Exception as e:  # the target itself raised
                        result = JobResult(job, False, 0.0, f"{type(e).__name__}: {e}")
                    results[i] = result
                    emit(Event("finished", job, result))
        except BaseException:  # Ctrl-C, SIGTERM: end the jobs now rather than wait for them to finish
            _end_processes(_job_processes(pool))
            raise
        finally:
            for fut in running:
                fut.cancel()
            pool.shutdown(wait=True, cancel_futures=True)
        return [results[i] for i in range(len(jobs))]


def _job_processes(pool: cf.ProcessPoolExecutor) -> list[psutil.Process]:
    """The pool's worker processes and everything they started (papermill's kernels); not the pool's resource
    tracker, which outlives the pool. The executor keeps its workers in ``_processes`` (pid -> process)."""
    procs = []
    for pid in list(pool._processes or {}):
        with contextlib.suppress(psutil.NoSuchProcess):
            worker = psutil.Process(pid)
            procs += [worker, *worker.children(recursive=True)]
    return procs


def _end_processes(procs: Sequence[psutil.Process], grace_s: float = 10.0) -> None:
    """SIGTERM to each of ``procs`` (pool workers and their notebooks' kernels), then SIGKILL to any still alive
    after ``grace_s``. A kernel runs in a session of its own, so a terminal's Ctrl-C never reaches it; a run it
    leaves part-way resumes from its last checkpoint (every write is atomic)."""
    for p in procs:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.terminate()
    _, alive = psutil.wait_procs(procs, timeout=grace_s)
    for p in alive:
        with contextlib.suppress(psutil.NoSuchProcess):
            p.kill()
    psutil.wait_procs(alive, timeout=grace_s)


EXECUTORS = ("local", "ray")
"""The executors by name (the ``--executor`` flag); :func:`study.schedule.make_executor` builds them."""
