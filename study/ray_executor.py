"""The study's jobs as Ray tasks: on a Ray cluster (``RAY_ADDRESS``) or on a local Ray instance.

The second implementation of :class:`study.executors.Executor` (``--executor ray``). A training job (the
``train`` notebook) becomes one Ray task with one CPU (``STUDY_RAY_GPUS`` asks for GPUs). Workers need no
shared filesystem: the task executes the job in a directory of its own on its worker, starting from the run
folder's current files (so that a finished run whose notebook is missing is only plotted, as locally), and
returns the run folder's files (evals.csv, train.csv, run.json, actor.safetensors, the executed notebook) and
the job's log as bytes; the driver writes them with :func:`study.runs.atomic_write_bytes` to the paths a
local run writes, run.json last, so ``results/`` looks the same whichever executor trained it. Paths in the
executed notebook and the log are rewritten from the worker's directory to the results root.

Checkpoints stay on the worker. By default a task trains in a temporary directory removed when it ends, its
checkpoints included, so a retried task trains its run again from episode 0. With ``STUDY_RAY_STORAGE`` (a
directory on every worker, or a shared one) runs train and checkpoint there and a retried task resumes from
the run's last checkpoint (on the same node, or on any node when the directory is shared), as a local run does.

Retries, bounded by ``max_retries`` (``STUDY_RAY_RETRIES``, default 2, so at most 3 attempts): a dead worker
or node (Ray's own ``max_retries``), a dead notebook kernel, or any error outside the notebook's cells
(``retry_exceptions``). A cell that raises (e.g. :class:`study.guard.NonFiniteError`) is deterministic for a
given config and seed and is reported at once, unless ``retry_cell_errors`` is set. After the last attempt the
job comes back as a failed :class:`JobResult` with its log, exactly as a local failure does.

Jobs of other notebooks (the ablation notebooks) read ``results/`` and run on the driver with
:class:`study.executors.LocalExecutor`.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
import socket
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path, PurePosixPath
from typing import Any, ClassVar

from study import numerics
from study.config import ConfigError
from study.executors import Event, Job, JobResult, LocalExecutor, OnEvent, run_job
from study.runs import RunExistsError, RunWriteError, atomic_write_bytes, atomic_write_text

INSTALL_HINT = (
    "the ray executor needs Ray, an optional extra: pip install '.[ray]' "
    "(in this project: .venv/bin/pip install -c requirements.lock 'ray==2.61.0')"
)
REMOTE_NOTEBOOKS = ("train",)
"""Notebooks whose jobs run as Ray tasks; every other job runs on the driver."""
RUN_FILES = ("run.json", "evals.csv", "train.csv", "actor.safetensors", "train.ipynb", "train.failed.ipynb")
"""Files of a run folder a new attempt replaces: removed on the driver before the returned ones are written."""
TEXT_SUFFIXES = (".ipynb", ".log")
"""Returned files whose paths are rewritten from the worker's temporary root to the driver's results root."""
CELL_ERROR = "PapermillExecutionError"
"""How :func:`study.executors.run_job` names a failure inside a notebook cell."""


QUIET = {"include_dashboard": False, "log_to_driver": False, "configure_logging": False}
"""ray.init options: no dashboard, worker output stays in the job logs (it comes back with each run)."""


def start_local(options: dict[str, Any]) -> None:
    """``ray.init(**options)`` with every server of the new local instance on 127.0.0.1.

    A local instance is for this machine only: nothing else should reach its ports. ``ray.init`` turns a
    loopback ``_node_ip_address`` into the machine's network address unless Ray's cluster mode is off while it
    starts, so the flag is switched off for the call (a private Ray constant: ``tests/test_ray_local_address.py``
    fails if an upgrade changes that).
    """
    import ray
    import ray._private.ray_constants as ray_constants

    saved = ray_constants.ENABLE_RAY_CLUSTER
    ray_constants.ENABLE_RAY_CLUSTER = False
    try:
        ray.init(**options)
    finally:
        ray_constants.ENABLE_RAY_CLUSTER = saved


def local_instance(cpus: int, object_store_mb: int = 200, gpus: bool = False) -> dict[str, Any]:
    """``ray.init`` options of a local Ray instance with ``cpus`` CPUs (and the machine's GPUs when ``gpus``).

    Ray starts its workers at niceness 15 to favour its own daemons; here a run is the work, so its worker
    (and the notebook kernel it starts) gets the same priority as a local executor's process.
    """
    return {
        "address": "local",
        "num_cpus": cpus,
        "num_gpus": None if gpus else 0,
        "object_store_memory": object_store_mb * 1024 * 1024,
        "_system_config": {"worker_niceness": 0},
        **QUIET,
    }


class RayUnavailableError(ConfigError):
    """``--executor ray`` without Ray installed (a ConfigError: the CLI prints it and exits with status 2)."""


def require_ray() -> Any:
    """The ``ray`` module, or :class:`RayUnavailableError` saying how to install it."""
    try:
        import ray
    except ImportError as e:
        raise RayUnavailableError(f"{INSTALL_HINT} ({e})") from None
    return ray


# -- what a task returns -------------------------------------------------------------------------------------
@dataclass(frozen=True)
class TaskOutcome:
    """One attempt of a job on a worker: how it ended and the files it produced (paths relative to the root)."""

    ok: bool
    wall_s: float
    error: str
    files: dict[str, bytes]
    """``runs/<variant>/seed-<s>/<name>`` and ``logs/<name>.log``, relative to the job's results root."""
    node: str


class RetryableJobError(Exception):
    """Raised by a task whose job failed in a way worth another attempt; carries that attempt's outcome."""

    def __init__(self, outcome: TaskOutcome) -> None:
        super().__init__(outcome.error)
        self.outcome = outcome

    def __reduce__(self) -> tuple[Any, ...]:  # pickled with the outcome, not only the message
        return (type(self), (self.outcome,))


def results_root(job: Job) -> Path:
    """The results root a remote job writes under (its ``results_root`` parameter)."""
    root = job.parameters.get("results_root")
    if not root:
        raise ValueError(f"job {job.key} has no results_root parameter; it cannot run on a worker")
    return Path(root)


def relocate(job: Job, root: Path) -> Job:
    """``job`` writing under ``root`` instead of its results root (the same relative paths)."""
    old = results_root(job)
    return replace(
        job,
        parameters={**job.parameters, "results_root": str(root)},
        output=root / Path(job.output).relative_to(old),
        log=root / Path(job.log).relative_to(old),
    )


def collect(job: Job, root: Path, log: bool = True) -> dict[str, bytes]:
    """The files of the job's output folder (no hidden temporaries) and its log, keyed relative to ``root``."""
    files: dict[str, bytes] = {}
    folder = Path(job.output).parent
    paths = sorted(p for p in folder.iterdir() if p.is_file() and not p.name.startswith(".")) if folder.is_dir() else []
    if log and Path(job.log).is_file():
        paths.append(Path(job.log))
    for p in paths:
        files[p.relative_to(root).as_posix()] = p.read_bytes()
    return files


def workspace(job: Job, storage: str | None) -> tuple[Path, Path, Path | None]:
    """Where an attempt of ``job`` runs on its worker: (results root, checkpoint cache, folder to delete after).

    Without ``storage``: a fresh temporary directory, deleted with its checkpoints when the attempt ends. With
    it: ``<storage>/<16 hex of the driver's results root>/results`` and ``<storage>/cache``, the same for every
    attempt, so that a retried task (on the same node, or any node when ``storage`` is shared) resumes from the
    run's last checkpoint; only the run's folder and log are deleted after each attempt.
    """
    if storage is None:
        tmp = Path(tempfile.mkdtemp(prefix="sac-her-ray-"))
        return tmp / "results", tmp / "cache", tmp
    digest = hashlib.sha256(str(results_root(job)).encode()).hexdigest()[:16]
    return Path(storage) / digest / "results", Path(storage) / "cache", None


def safe_join(root: Path, rel: str) -> Path:
    """``root / rel`` for a relative path that stays under ``root``; RunWriteError otherwise."""
    parts = PurePosixPath(rel).parts
    if not parts or ".." in parts or PurePosixPath(rel).is_absolute():
        raise RunWriteError(f"a file outside the results root was sent: {rel!r}")
    return root.joinpath(*parts)


def place_inputs(job: Job, root: Path, inputs: dict[str, bytes]) -> None:
    """Make the job's run folder under ``root`` hold exactly ``inputs``: what the driver's folder held."""
    shutil.rmtree(Path(job.output).parent, ignore_errors=True)
    for rel, data in inputs.items():
        path = safe_join(root, rel)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(data)


def _run_attempt(
    job: Job,
    target: Callable[[Job], JobResult],
    retry_cell_errors: bool,
    storage: str | None = None,
    inputs: dict[str, bytes] | None = None,
) -> TaskOutcome:
    """Execute ``job`` in its worker workspace, its run folder first filled with ``inputs`` (the driver's files,
    so that a finished run is only plotted and a stale one retrained, as locally); return the files it leaves,
    or raise RetryableJobError."""
    root, cache, scratch = workspace(job, storage)
    saved = {k: os.environ.get(k) for k in ("STUDY_CACHE", "CUDA_VISIBLE_DEVICES")}
    os.environ["STUDY_CACHE"] = str(cache)  # the notebook's kernel reads it at import: checkpoints go there
    numerics.pin()  # the kernel started below gets the pinned environment from its start (study.numerics)
    if not _task_gpu_ids():  # a task that reserved no GPU must not use one (device "auto" would take it)
        os.environ["CUDA_VISIBLE_DEVICES"] = ""
    start = time.perf_counter()
    local = relocate(job, root)
    try:
        try:
            place_inputs(local, root, inputs or {})
            result = target(local)
            ok, error = result.ok, result.error
        except Exception as e:  # noqa: BLE001 - the target should not raise; if it does, that attempt failed
            ok, error = False, f"{type(e).__name__}: {e}"
        files = collect(local, root)
        # The executed notebook and the log name the worker's directory; name the driver's results root instead.
        here, there = str(root).encode(), str(results_root(job)).encode()
        files = {k: v.replace(here, there) if k.endswith(TEXT_SUFFIXES) else v for k, v in files.items()}
        outcome = TaskOutcome(ok, time.perf_counter() - start, error, files, _node())
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if scratch is not None:
            shutil.rmtree(scratch, ignore_errors=True)
        else:  # the checkpoint (under cache) stays until the run completes; the run's files are on their way
            shutil.rmtree(Path(local.output).parent, ignore_errors=True)
            Path(local.log).unlink(missing_ok=True)
    if not outcome.ok and (retry_cell_errors or not outcome.error.startswith(CELL_ERROR)):
        raise RetryableJobError(outcome)
    return outcome


def _task_gpu_ids() -> list[Any]:
    import ray

    return list(ray.get_gpu_ids()) if ray.is_initialized() else []


def _node() -> str:
    return socket.gethostname()


def _remote_job(
    mailbox: Any,
    job: Job,
    target: Callable[[Job], JobResult],
    retry_cell_errors: bool,
    storage: str | None,
    inputs: dict[str, bytes],
) -> TaskOutcome:
    """The body of a Ray task: say it started (each attempt), then run the job."""
    mailbox.post.remote(job.key)
    return _run_attempt(job, target, retry_cell_errors, storage, inputs)


class _Mailbox:
    """Keys of jobs whose task started (once per attempt); the driver takes them to emit "started" events."""

    def __init__(self) -> None:
        self.keys: list[str] = []

    def post(self, key: str) -> None:
        self.keys.append(key)

    def take(self) -> list[str]:
        keys, self.keys = self.keys, []
        return keys


# -- the driver side ----------------------------------------------------------------------------------------
RUN_DATA = ("run.json", "evals.csv", "train.csv", "actor.safetensors")
"""The files of a finished run that the driver never replaces or removes while the run is up to date."""


def design_hash(job: Job) -> str:
    """The config hash the job's design gives its (variant, seed) run: what a retrain of that run trains."""
    from study import schedule

    p = job.parameters
    try:
        d = schedule.resolve_design(p["design"], p["results_root"])
        return schedule.run_config(d, p["variant"], int(p["seed"])).config_hash()
    except KeyError as e:
        raise ValueError(f"job {job.key} has no {e} parameter; it is not a training job of a design") from None


def keeps_run(job: Job, files: dict[str, bytes] | None = None) -> bool:
    """Whether the driver's run folder of ``job`` holds a run that the job's files must not touch.

    True when it holds the design's run, complete and up to date (a job that only executed the notebook of a
    finished run, or trained it again meanwhile): its run files stay, only the notebook and the log are written.
    False when the folder holds no complete run, or a complete run of an older config or code version and the
    returned run (``files``; none: a lost task) is the design's own retrain of it. Otherwise
    :class:`study.runs.RunExistsError` (:func:`study.runs.check_target`), and nothing is written.
    """
    from study.config import TRAINING_CODE_VERSION
    from study.runs import check_target

    own = design_hash(job)
    returned = next((v for k, v in (files or {}).items() if PurePosixPath(k).name == "run.json"), None)
    try:
        new = json.loads(returned).get("config_hash", own) if returned is not None else own
    except (ValueError, AttributeError):
        new = own  # a run.json that is not JSON is an attempt of the design's run that failed
    fix = "the Ray task returned another run than its design's; nothing of it was written (check the worker's code)"
    folder = Path(job.output).parent
    if not check_target(folder, own, TRAINING_CODE_VERSION, retrain_hash=own):
        return True
    return not check_target(folder, new, TRAINING_CODE_VERSION, retrain_hash=own, fix=fix)


def clear_outputs(job: Job, keep_run: bool = False) -> None:
    """Remove what an earlier attempt of ``job`` left on the driver (a local run does the same as it starts);
    with ``keep_run``, only the notebooks and the log (the finished run's files stay)."""
    folder = Path(job.output).parent
    if not keep_run:
        (folder / "run.json").unlink(missing_ok=True)  # first: from here on the folder never looks finished
    for name in RUN_FILES:
        if not (keep_run and name in RUN_DATA):
            (folder / name).unlink(missing_ok=True)
    Path(job.log).unlink(missing_ok=True)


def _probe(address: str, timeout_s: float = 10.0) -> None:
    """Raise OSError when a ``host:port`` address does not accept a TCP connection (other forms are left to Ray)."""
    host, sep, port = address.rpartition(":")
    if sep and host and port.isdigit() and "://" not in address:
        socket.create_connection((host, int(port)), timeout=timeout_s).close()


def write_outcome(job: Job, files: dict[str, bytes]) -> None:
    """Write a task's files where a local run of ``job`` writes them: old run files removed, run.json last.

    A complete run on the driver is replaced only by its design's retrain of it (:func:`keeps_run`): while it is
    up to date only the notebook and the log are written, and a returned run of another config is refused.
    """
    root = results_root(job)
    keep = keeps_run(job, files)
    if keep:
        files = {k: v for k, v in files.items() if PurePosixPath(k).name not in RUN_DATA}
    for rel in files:
        safe_join(root, rel)  # every path is checked before anything is removed
    clear_outputs(job, keep_run=keep)
    for rel in sorted(files, key=lambda r: (PurePosixPath(r).name == "run.json", r)):
        path = safe_join(root, rel)
        atomic_write_bytes(path, files[rel])  # with the umask's mode, as every local write


@dataclass
class RayExecutor:
    """Training jobs as Ray tasks (one CPU each); other jobs on the driver through :class:`LocalExecutor`.

    Connects to ``address`` (default: ``RAY_ADDRESS``) when set, otherwise starts a local Ray instance with
    ``local_cpus`` CPUs (so at most that many runs at once) and a small object store, and shuts it down
    after :meth:`run`. A Ray connection made beforehand (``ray.init`` in a test or a notebook) is used as is.
    """

    trains_groups: ClassVar[bool] = False
    """One run per Ray task: the scheduler does not group runs for this executor (``study.schedule``)."""
    local_cpus: int = field(default_factory=lambda: os.cpu_count() or 1)
    """CPUs of the local Ray instance (``--jobs``); a cluster has its own."""
    address: str | None = field(default_factory=lambda: os.environ.get("RAY_ADDRESS") or None)
    num_gpus: float = field(default_factory=lambda: _env_number("STUDY_RAY_GPUS", "0", float))
    """GPUs per task (``STUDY_RAY_GPUS``; 0: CPU only, and the task sees no GPU)."""
    max_retries: int = field(default_factory=lambda: _env_number("STUDY_RAY_RETRIES", "2", int))
    """Further attempts after a failed one (a dead worker, a dead kernel, an error outside the notebook)."""
    storage: str | None = field(default_factory=lambda: os.environ.get("STUDY_RAY_STORAGE") or None)
    """A directory on the workers (``STUDY_RAY_STORAGE``) where runs train and keep their checkpoints, so that a
    retried task resumes; None: a temporary directory per attempt, a retry starts from episode 0."""
    retry_cell_errors: bool = False
    """Also retry a job whose notebook cell raised (normally deterministic, so reported after one attempt)."""
    object_store_mb: int = 200
    """Object store of a local Ray instance, in MB (a run returns about a megabyte)."""
    target: Callable[[Job], JobResult] = run_job
    """What a task runs for one (relocated) job; a test may pass another picklable callable."""
    poll_s: float = 0.5

    def __post_init__(self) -> None:
        require_ray()  # fail before anything trains, with the install command
        if self.max_retries < 0 or self.num_gpus < 0:
            raise ConfigError(
                f"STUDY_RAY_RETRIES and STUDY_RAY_GPUS must be >= 0, got {self.max_retries}, {self.num_gpus}"
            )

    def is_remote(self, job: Job) -> bool:
        return job.notebook in REMOTE_NOTEBOOKS and bool(job.parameters.get("results_root"))

    def run(self, jobs: Sequence[Job], on_event: OnEvent | None = None) -> list[JobResult]:
        emit = on_event or (lambda _event: None)
        remote = [(i, j) for i, j in enumerate(jobs) if self.is_remote(j)]
        local = [(i, j) for i, j in enumerate(jobs) if not self.is_remote(j)]
        results: dict[int, JobResult] = {}
        if remote:
            for (i, _), r in zip(remote, self._run_remote([j for _, j in remote], emit), strict=True):
                results[i] = r
        if local:
            done = LocalExecutor(self.local_cpus).run([j for _, j in local], emit)
            for (i, _), r in zip(local, done, strict=True):
                results[i] = r
        return [results[i] for i in range(len(jobs))]

    def _connect(self) -> bool:
        """Connect to the cluster or start a local instance; True when this call started the connection."""
        ray = require_ray()
        if ray.is_initialized():
            return False
        if self.address:
            try:
                _probe(self.address)  # ray.init retries an unreachable address for minutes
                ray.init(address=self.address, **QUIET)
            except (OSError, RuntimeError, ValueError) as e:
                raise ConfigError(
                    f"cannot connect to the Ray cluster at RAY_ADDRESS={self.address} ({e}); start it with "
                    "`ray start --head` or unset RAY_ADDRESS to run on a local Ray instance"
                ) from None
        else:
            start_local(local_instance(self.local_cpus, self.object_store_mb, gpus=bool(self.num_gpus)))
        return True

    def _run_remote(self, jobs: list[Job], emit: OnEvent) -> list[JobResult]:
        ray = require_ray()
        started_here = self._connect()
        mailbox = None
        try:
            mailbox = ray.remote(num_cpus=0)(_Mailbox).remote()
            task = ray.remote(_remote_job).options(
                num_cpus=1,
                num_gpus=self.num_gpus,
                max_retries=self.max_retries,
                retry_exceptions=True,  # a failed cell is returned, not raised: only the retryable ones raise
            )
            submitted = time.perf_counter()
            args = (self.target, self.retry_cell_errors, self.storage)
            refs = {
                task.remote(mailbox, job, *args, collect(job, results_root(job), log=False)): i
                for i, job in enumerate(jobs)
            }
            attempts = [0] * len(jobs)
            first_start: list[float | None] = [None] * len(jobs)
            by_key = {job.key: i for i, job in enumerate(jobs)}
            results: dict[int, JobResult] = {}
            pending = list(refs)

            def take_started() -> None:
                for key in ray.get(mailbox.take.remote()):
                    i = by_key[key]
                    attempts[i] += 1
                    if first_start[i] is None:
                        first_start[i] = time.perf_counter()
                        emit(Event("started", jobs[i]))

            while pending:
                ready, pending = ray.wait(pending, num_returns=1, timeout=self.poll_s)
                take_started()
                for ref in ready:
                    i = refs[ref]
                    if first_start[i] is None:  # finished before its start was seen
                        first_start[i] = submitted
                        attempts[i] = max(attempts[i], 1)
                        emit(Event("started", jobs[i]))
                    results[i] = self._finish(jobs[i], ref, attempts[i], time.perf_counter() - first_start[i])
                    emit(Event("finished", jobs[i], results[i]))
            return [results[i] for i in range(len(jobs))]
        finally:
            if started_here:
                ray.shutdown()
            elif mailbox is not None:
                ray.kill(mailbox)

    def _finish(self, job: Job, ref: Any, attempts: int, wall_s: float) -> JobResult:
        """The result of one finished task, its files written into the results root."""
        ray = require_ray()
        tries = f" after {attempts} attempt{'s' if attempts != 1 else ''}" if attempts > 1 else ""
        try:
            outcome: TaskOutcome = ray.get(ref)
        except ray.exceptions.RayTaskError as e:
            cause = getattr(e, "cause", None)
            if not isinstance(cause, RetryableJobError):
                return self._lost(job, f"{type(cause or e).__name__}: {cause or e}{tries}")
            outcome = cause.outcome
        except ray.exceptions.RayError as e:  # the worker or its node died, attempts used up
            return self._lost(job, f"worker died ({type(e).__name__}){tries}: {str(e).strip().splitlines()[0]}")
        error = f"{outcome.error} (on {outcome.node}{tries})" if not outcome.ok else ""
        try:
            write_outcome(job, outcome.files)
            if not Path(job.log).exists():  # the job failed before it opened its log
                atomic_write_text(Path(job.log), f"# {job.key}: no log came back from the worker\n{error}\n")
        except (RunWriteError, RunExistsError) as e:
            return JobResult(job, False, wall_s, f"{type(e).__name__}: {e}")
        return JobResult(job, outcome.ok, outcome.wall_s if attempts <= 1 else wall_s, error)

    def _lost(self, job: Job, error: str) -> JobResult:
        """A job whose task returned nothing: the reason goes to its log, as a local failure's would."""
        try:
            keep = keeps_run(job)
        except (ValueError, RunExistsError):
            keep = True  # when in doubt, a run on the driver stays
        try:
            clear_outputs(job, keep_run=keep)
            atomic_write_text(Path(job.log), f"# {job.key}: Ray task failed, no output came back\n{error}\n")
        except (OSError, RunWriteError):
            pass
        return JobResult(job, False, 0.0, error)


def _env_number(name: str, default: str, kind: type) -> Any:
    text = os.environ.get(name, default)
    try:
        return kind(text)
    except ValueError:
        raise ConfigError(f"{name} must be a{'n integer' if kind is int else ' number'}, got {text!r}") from None


def make_ray_executor(workers: int) -> RayExecutor:
    """The factory behind ``--executor ray`` (``workers``: the local instance's CPUs)."""
    return RayExecutor(local_cpus=workers)
