"""A run folder: its files, atomic writes, provenance in run.json, and whether it is up to date.

Layout of ``results/runs/<variant>/seed-<seed>/``:

- ``evals.csv``  one row per evaluation;
- ``train.csv``  one row per training episode;
- ``eval_goals.csv`` one row per (evaluation, test goal), from training-code version 3 on (the columns of every
  file, their units and the version from which each is required: :mod:`study.schema`);
- ``run.json``   resolved config, config hash, training-code version, code commit, package versions, device,
  timings, ``status`` and a ``complete`` flag that is true only in the very last write of a finished run;
- ``actor.safetensors`` the final actor weights (a shipped policy).

Every file is written to a temporary name in the same folder, flushed, then renamed over the old one, so an
interrupted run never leaves a half-written file and never looks finished. Whichever trainer computes a run (this
project's :class:`study.train.Trainer` or Stable-Baselines3's :class:`study.sb3.SB3Trainer`), it keeps its rows
as a :class:`RunLog` and one :class:`RunWriter` writes its folder: run.json, the CSVs, the checkpoint, the actor.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import platform
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
import pandas as pd
from tqdm.auto import tqdm

from study import design, schema
from study.errors import ConfigError

if TYPE_CHECKING:
    from study.checkpoint import Resumed

EVAL_COLUMNS = schema.EVALS.names
"""The evals.csv header the current code writes (:data:`study.schema.EVALS`, every registered column)."""
TRAIN_COLUMNS = schema.TRAIN.names
"""The train.csv header the current code writes (:data:`study.schema.TRAIN`, every registered column)."""
PACKAGES = (
    "torch",
    "numpy",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "pandas",
    "rliable",
    "scipy",
    "seaborn",
    "matplotlib",
    "papermill",
    "jupytext",
)
FLOAT_FORMAT = "%.9g"


class RunWriteError(OSError):
    """A run file could not be written; earlier files are left as they were."""


class RunBusyError(RuntimeError):
    """Another process is training the same run folder right now."""


class RunExistsError(ConfigError):
    """The run folder holds a complete run that writing this one would replace; nothing was written."""


def check_target(
    folder: Path,
    config_hash: str,
    code_version: int,
    retrain_hash: str | None = None,
    force: bool = False,
    fix: str = "write it elsewhere with --out DIR, or replace that run with --force",
) -> bool:
    """Whether a run of ``config_hash`` (training-code ``code_version``) is to be trained into ``folder``.

    The one rule every writer of a run folder follows, so that a complete run is replaced only on purpose:

    - False: the folder holds this run, complete (up to date): there is nothing to train (unless ``force``);
    - True: the folder holds no complete run (missing, interrupted or failed), or ``force``, or the complete run
      it holds is to be retrained by its design: ``config_hash == retrain_hash``, the design's own config for that
      (variant, seed), replacing a run of an older config or training-code version;
    - otherwise :class:`RunExistsError`, naming the folder, what differs and ``fix``.
    """
    run = RunFolder(Path(folder))
    if not force and run.is_up_to_date(config_hash, code_version):
        return False
    meta = run.read_meta()
    if force or not (meta and meta.get("complete") is True) or config_hash == retrain_hash:
        return True
    differs = []
    if meta.get("config_hash") != config_hash:
        differs.append(f"config hash {meta.get('config_hash')}, this run's is {config_hash}")
    if meta.get("code_version") != code_version:
        differs.append(f"training-code version {meta.get('code_version')}, this code's is {code_version}")
    what = "; ".join(differs) or "but its evals.csv or train.csv is missing"
    raise RunExistsError(
        f"{design.rel_path(run.path)} holds a complete run of another config or code ({what}); nothing was "
        f"written: {fix}"
    )


@contextmanager
def run_lock(folder: Path, lock_dir: Path) -> Iterator[None]:
    """Hold an exclusive lock on run ``folder`` while it trains (``lock_dir/train.lock``, outside results/).

    A second process that tries to train the same folder (``make ablation`` during ``make study``) gets
    :class:`RunBusyError` at once instead of deleting or overwriting the first one's files. The lock is an
    ``flock``: the kernel releases it when the holder exits, however it exits, so a killed run never leaves a
    stale lock behind.
    """
    import fcntl

    lock_dir.mkdir(parents=True, exist_ok=True)
    path = lock_dir / "train.lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            holder = os.pread(fd, 64, 0).decode(errors="replace").strip() or "?"
            raise RunBusyError(
                f"{folder} is being trained by another process right now (pid {holder}); wait for it to finish "
                "or stop it, then run this again (its finished episodes are kept in its checkpoint)"
            ) from None
        os.ftruncate(fd, 0)
        os.pwrite(fd, str(os.getpid()).encode(), 0)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


@contextmanager
def folder_lock(folder: Path) -> Iterator[None]:
    """Hold an exclusive ``flock`` on the directory ``folder`` (waiting for it), for a read-modify-write of a file
    in it that several processes update: two ablations, one per core, each rewriting its row of the study log.
    The lock is on the directory, not the file, because an atomic write replaces the file."""
    import fcntl

    fd = os.open(folder, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # closing the descriptor releases the lock


def file_mode() -> int:
    """The mode a plain ``open(path, "w")`` gives a new file: 0o666 less the process's umask."""
    mask = os.umask(0o022)
    os.umask(mask)
    return 0o666 & ~mask


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename: readers see old or new, never half.

    The file gets the mode of a plain write (:func:`file_mode`), not the temporary file's 0o600.
    """
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as e:
        raise RunWriteError(
            f"cannot write {path}: {e.strerror or e}. Check that the results directory exists, is writable "
            "and that the disk has free space; nothing already written was changed"
        ) from e
    try:
        with os.fdopen(fd, "wb") as f:
            os.fchmod(fd, file_mode())
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except OSError as e:
        Path(tmp).unlink(missing_ok=True)
        raise RunWriteError(
            f"cannot write {path}: {e.strerror or e}. Free disk space or fix permissions and rerun; "
            f"the previous version of {path.name} is intact"
        ) from e


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def csv_bytes(rows: list[dict[str, Any]], columns: tuple[str, ...]) -> bytes:
    """Rows as CSV with a fixed column order and float format (empty cell for a missing value)."""
    df = pd.DataFrame(rows, columns=list(columns))
    buf = io.StringIO()
    df.to_csv(buf, index=False, float_format=FLOAT_FORMAT, lineterminator="\n")
    return buf.getvalue().encode()


def code_commit(paths: Sequence[str] = ()) -> str:
    """The git commit of the working tree (with ``-dirty`` when it has changes), or ``unknown``.

    With ``paths`` (relative to the repository root): the last commit that changed any of them, dirty when one
    of them has uncommitted changes or untracked files, so that a commit touching nothing else (the rebuilt
    report itself, the README) does not change the answer.
    """
    git = ["git", "-C", str(design.REPO_ROOT)]
    try:
        log = [*git, "log", "-1", "--format=%H", "--", *paths] if paths else [*git, "rev-parse", "HEAD"]
        sha = subprocess.run(log, capture_output=True, text=True, check=True).stdout.strip()
        untracked = "normal" if paths else "no"  # a new, uncommitted run folder is a change to the results
        status = [*git, "status", "--porcelain", f"--untracked-files={untracked}", "--", *paths]
        dirty = subprocess.run(status, capture_output=True, text=True, check=True).stdout.strip()
        return (sha or "unknown") + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def training_identity() -> str:
    """Short sha256 of the content of :data:`study.design.TRAINING_SOURCES` (file names and bytes, sorted).

    Two runs with the same identity and config hash were computed by the same code with the same locked
    packages, whatever the commit (a commit that touches only the report or the docs leaves it unchanged).
    """
    h = hashlib.sha256()
    root = design.REPO_ROOT
    files: list[Path] = []
    for rel in design.TRAINING_SOURCES:
        p = root / rel
        files.extend(sorted(p.glob("*.py")) if p.is_dir() else [p])
    for f in sorted(files):
        h.update(f.relative_to(root).as_posix().encode() + b"\0")
        h.update(f.read_bytes() if f.exists() else b"(missing)")
        h.update(b"\0")
    return h.hexdigest()[:16]


IDENTITY_FIELDS = ("identity", "date", "cpu", "fixture", "prefix")
"""What every entry of the list of proven training identities (:func:`proven_identities`) records: the identity,
the date of its proof, the CPU it was proven on (:func:`study.numerics.cpu_description`), and the two retrains'
results (``"same bytes"``, else where they first differ)."""
SAME = "same bytes"
"""The result of a retrain that gave the committed bytes."""


def proven_identities(path: Path | None = None) -> list[dict[str, Any]]:
    """The ``[[identity]]`` entries of the committed list of training identities proven to compute the committed
    runs' bytes (:data:`study.design.TRAINING_IDENTITIES`, or ``path``); an empty list where the file is missing.

    Each entry was appended by ``python tests/fixtures/prove_identity.py`` after the two retrains gave the
    committed bytes: the cross-machine fixture (``tests/fixtures/pinned-core-seed42``) and the first 40 episodes
    of the committed run of core seed 42 (:mod:`study.prefix`). A run whose identity is listed was computed by
    code that computes the committed bytes, though the training sources' text differs.
    """
    import tomllib

    path = design.TRAINING_IDENTITIES if path is None else Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        return []
    return list(tomllib.loads(text).get("identity", []))


def _toml_value(value: Any) -> str:
    """``value`` as a TOML value (a string, bool, int, float or date)."""
    import datetime

    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int | float):
        return repr(value)
    if isinstance(value, datetime.date):
        return value.isoformat()
    if isinstance(value, str):
        return json.dumps(value)  # JSON's escapes are TOML's basic-string escapes
    raise TypeError(f"no TOML value for {value!r} ({type(value).__name__})")


def record_identity(entry: dict[str, Any], path: Path | None = None) -> None:
    """Append ``entry`` (:data:`IDENTITY_FIELDS` and any more plain values) to the list of proven training
    identities as one ``[[identity]]`` table; the file's text so far is kept byte for byte."""
    import tomllib

    missing = [k for k in IDENTITY_FIELDS if k not in entry]
    if missing:
        raise ValueError(f"a proven identity records {list(IDENTITY_FIELDS)}; this entry lacks {missing}")
    path = design.TRAINING_IDENTITIES if path is None else Path(path)
    text = path.read_text() if path.exists() else ""
    block = "".join(f"{k} = {_toml_value(v)}\n" for k, v in entry.items())
    new = text + ("\n" if text and not text.endswith("\n\n") else "") + "[[identity]]\n" + block
    tomllib.loads(new)  # never write a list that does not parse
    atomic_write_text(path, new)


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict[str, Any]:
    """This machine for run.json: ``platform``, ``processor`` (the architecture), ``cpu_model`` and ``cpu_vendor``
    (/proc/cpuinfo ``model name``, ``vendor_id``), ``cpus`` (the core count), and from runs trained after
    training-code version 3's study: ``cpu_family``, ``cpu_model_number`` and ``cpu_stepping`` (which
    microarchitecture it is, where the model name does not say), ``cpu_caches`` (the first CPU's caches, each with
    its level, type and size) and ``cpu_flags`` (each of :data:`study.numerics.KERNEL_FLAGS`, the flags from which
    the libraries choose their kernels). Runs committed before those keys existed are not rewritten."""
    from study import numerics

    ident = numerics.cpu_identity()
    return {
        "platform": platform.platform(),
        "processor": platform.machine(),
        "cpu_model": numerics.cpu_model(),
        "cpu_vendor": numerics.cpu_vendor(),
        "cpus": os.cpu_count(),
        "cpu_family": ident["family"],
        "cpu_model_number": ident["model"],
        "cpu_stepping": ident["stepping"],
        "cpu_caches": numerics.cpu_caches(),
        "cpu_flags": numerics.cpu_flags(numerics.KERNEL_FLAGS),
    }


def run_meta(
    cfg: Any,
    status: str,
    wall_s: float,
    *,
    device: str,
    timings: dict[str, float],
    eval_wall_s: list[float],
    episodes_done: int,
    packages: dict[str, str] | None = None,
    **extra: Any,
) -> dict[str, Any]:
    """The contents of run.json, whoever trained the run (:mod:`study.train`, :mod:`study.sb3`).

    The config ``cfg`` (a :class:`study.config.RunConfig`) with its hash, the training-code version and identity,
    the commit, the package versions (``packages`` replaces them, e.g. with the SB3 version added), the machine,
    the numerics in force, ``device``, whether subnormals are flushed, ``status``, ``wall_s``, ``timings`` (with
    ``eval_wall_s``, the seconds of every evaluation), ``episodes_done``, ``complete`` (true only for a finished
    run), then ``extra``.
    """
    from agents import subnormals_flushed
    from study import numerics
    from study.config import TRAINING_CODE_VERSION

    meta = {
        "variant": cfg.variant,
        "seed": cfg.seed,
        "config": cfg.to_dict(),
        "config_hash": cfg.config_hash(),
        "code_version": TRAINING_CODE_VERSION,
        "training_identity": training_identity(),
        "commit": code_commit(),
        "packages": package_versions() if packages is None else packages,
        "machine": machine(),
        "numerics": numerics.in_force(),
        "device": device,
        "subnormals_flushed": subnormals_flushed(),
        "status": status,
        "wall_s": round(wall_s, 3),
        "timings": {k: round(v, 3) for k, v in timings.items()} | {"eval_wall_s": eval_wall_s},
        "episodes_done": episodes_done,
        "complete": status == "complete",
    }
    meta.update(extra)
    return meta


@dataclass
class RunResult:
    """What a finished run returns besides its files."""

    evals: list[dict[str, Any]]
    train: list[dict[str, Any]]
    wall_s: float
    path: Path | None = None
    timings: dict[str, float] = field(default_factory=dict)


def progress_bar(desc: str, initial: int, total: int, enabled: bool) -> tqdm:
    return tqdm(initial=initial, total=total, desc=desc, disable=not enabled, unit="ep", dynamic_ncols=True)


@dataclass(frozen=True)
class RunFolder:
    """Paths and status of one run folder."""

    path: Path

    @property
    def evals_csv(self) -> Path:
        return self.path / "evals.csv"

    @property
    def train_csv(self) -> Path:
        return self.path / "train.csv"

    @property
    def eval_goals_csv(self) -> Path:
        return self.path / "eval_goals.csv"

    @property
    def run_json(self) -> Path:
        return self.path / "run.json"

    @property
    def actor_file(self) -> Path:
        return self.path / "actor.safetensors"

    @property
    def notebook(self) -> Path:
        return self.path / "train.ipynb"

    def read_meta(self) -> dict[str, Any] | None:
        """The parsed run.json, or None when it is missing or unreadable."""
        try:
            return json.loads(self.run_json.read_text())
        except (OSError, ValueError):
            return None

    def write_meta(self, meta: dict[str, Any]) -> None:
        atomic_write_text(self.run_json, json.dumps(meta, indent=2, sort_keys=True) + "\n")

    def is_complete(self) -> bool:
        meta = self.read_meta()
        return bool(meta and meta.get("complete") is True)

    def is_up_to_date(self, config_hash: str, code_version: int) -> bool:
        """Complete, and trained with this config hash and training-code version."""
        meta = self.read_meta()
        return bool(
            meta
            and meta.get("complete") is True
            and meta.get("config_hash") == config_hash
            and meta.get("code_version") == code_version
            and self.evals_csv.exists()
            and self.train_csv.exists()
        )


class RunLog:
    """What a trainer keeps for its run folder, whichever implementation computes the run: the rows of evals.csv,
    train.csv and eval_goals.csv, the episode count, the seconds of each evaluation and the timings.

    :class:`study.train.Trainer` and :class:`study.sb3.SB3Trainer` derive from it: each sets ``cfg`` (its
    :class:`study.config.RunConfig`) and ``device``, appends the rows as it trains, and implements :meth:`evaluate`
    and :meth:`actor_state`; :class:`RunWriter` writes the files from here. With ``instruments`` the trainer
    records :mod:`study.instruments`' figures, and eval_goals.csv is written.
    """

    cfg: Any
    device: Any

    def __init__(self, instruments: bool) -> None:
        self.instruments = instruments
        self.episode = 0
        self.evals: list[dict[str, Any]] = []
        self.train_rows: list[dict[str, Any]] = []
        self.eval_goal_rows: list[dict[str, Any]] = []
        self.eval_wall_s: list[float] = []
        self.timings = {"collect_s": 0.0, "update_s": 0.0, "eval_s": 0.0}

    def evaluate(self) -> dict[str, Any]:
        """Evaluate the policy on the run's test goals; append and return the evals.csv row."""
        raise NotImplementedError

    def actor_state(self) -> dict[str, Any]:
        """The final actor's weights as an :class:`agents.networks.Actor` state dict (contiguous CPU tensors)."""
        raise NotImplementedError

    def run_json_keys(self) -> dict[str, Any]:
        """Keys this trainer adds to (or replaces in) :func:`run_meta`'s run.json; none by default."""
        return {}

    def timed_evaluate(self) -> None:
        """:meth:`evaluate`, its seconds added to ``timings["eval_s"]`` and appended to ``eval_wall_s``."""
        t = time.perf_counter()
        self.evaluate()
        dt = time.perf_counter() - t
        self.timings["eval_s"] += dt
        self.eval_wall_s.append(round(dt, 3))

    def evals_bytes(self) -> bytes:
        return csv_bytes(self.evals, schema.evals().names)

    def train_bytes(self) -> bytes:
        return csv_bytes(self.train_rows, schema.train().names)

    def eval_goals_bytes(self) -> bytes:
        return csv_bytes(self.eval_goal_rows, schema.eval_goals().names)

    def csv_files(self) -> dict[str, bytes]:
        """The run folder's CSV files by name: evals.csv, train.csv and, with the instruments, eval_goals.csv."""
        files = {"evals.csv": self.evals_bytes(), "train.csv": self.train_bytes()}
        if self.instruments:
            files["eval_goals.csv"] = self.eval_goals_bytes()
        return files


class RunWriter:
    """The one writer of a run folder, whichever trainer computes the run (a :class:`RunLog`).

    Each file is written atomically (:func:`atomic_write_bytes`): run.json with ``status: running`` at the start
    (:meth:`running`); the CSVs at every evaluation after the first and, with ``checkpoints``, a checkpoint every
    ``cfg.checkpoint_every`` episodes (:meth:`after_episode`); then either the CSVs and run.json with ``status:
    failed`` and the reason (:meth:`failed`), or the CSVs, ``actor.safetensors`` and the complete run.json, after
    which the checkpoint is removed (:meth:`complete`). Constructing it removes the temporary files a killed write
    left in the run folder and its checkpoint folder. Without ``out_dir`` nothing is written and :meth:`complete`
    still returns the run's result. ``extra`` goes into every run.json; run.json's ``wall_s`` counts from
    ``start`` (a ``time.perf_counter()`` value; default: now), and from before an interruption on a resume.
    """

    def __init__(
        self,
        out_dir: Path | None,
        log: RunLog,
        *,
        start: float | None = None,
        checkpoints: bool = False,
        extra: dict[str, Any] | None = None,
    ) -> None:
        from study import checkpoint

        self.log = log
        self.folder = RunFolder(Path(out_dir)) if out_dir is not None else None
        self.checkpoint: Path | None = None
        """The checkpoint file (None: the run writes none: no folder, ``checkpoint_every = 0`` or not resumable)."""
        if self.folder is not None and checkpoints and log.cfg.checkpoint_every > 0:
            self.checkpoint = checkpoint.path_for(self.folder.path)
        self.start = time.perf_counter() if start is None else start
        self.resumed_from: list[int] = []
        self.extra: dict[str, Any] = dict(extra or {})
        if self.folder is not None:  # a run killed during an atomic write leaves its temporary file behind
            checkpoint.remove_partial_files(self.folder.path, *([self.checkpoint.parent] if self.checkpoint else []))

    def elapsed(self) -> float:
        return time.perf_counter() - self.start

    def resume(self) -> Resumed | None:
        """Restore the trainer from its checkpoint when it has a usable one (:func:`study.checkpoint.resume`);
        the :class:`study.checkpoint.Resumed` or None. A resumed run's run.json records ``resumed_from``."""
        from study import checkpoint

        if self.checkpoint is None:
            return None
        resumed = checkpoint.resume(self.log, self.checkpoint)
        if resumed is not None:
            self.resumed_from = resumed.resumed_from
            self.extra = {"resumed_from": self.resumed_from} | self.extra
            self.start -= resumed.wall_s  # wall_s in run.json counts the time before the interruption too
        return resumed

    def meta(self, status: str, wall_s: float, **more: Any) -> dict[str, Any]:
        """run.json now (:func:`run_meta`), with the trainer's own keys, ``extra`` and ``more``."""
        log = self.log
        return run_meta(
            log.cfg,
            status,
            wall_s,
            device=str(log.device),
            timings=log.timings,
            eval_wall_s=log.eval_wall_s,
            episodes_done=log.episode,
            **(log.run_json_keys() | self.extra | more),
        )

    def write_csvs(self) -> None:
        """evals.csv, train.csv and (with the instruments) eval_goals.csv as the trainer holds them now."""
        if self.folder is not None:
            for name, data in self.log.csv_files().items():
                atomic_write_bytes(self.folder.path / name, data)

    def running(self) -> None:
        """run.json with ``status: running`` (never complete)."""
        if self.folder is not None:
            self.folder.write_meta(self.meta("running", self.elapsed()))

    def after_episode(self) -> None:
        """The CSVs after an evaluation episode; a checkpoint every ``checkpoint_every`` episodes before the last
        (it reads torch's generator: a group member's own stream must be in place)."""
        from study import checkpoint

        log, cfg = self.log, self.log.cfg
        if self.folder is not None and log.episode % cfg.eval_interval == 0:
            self.write_csvs()
        if self.checkpoint is not None and log.episode % cfg.checkpoint_every == 0 and log.episode < cfg.episodes:
            checkpoint.save(log, self.checkpoint, self.elapsed(), self.resumed_from)

    def failed(self, error: Exception) -> None:
        """The CSVs so far and run.json with ``status: failed`` and ``error`` as the reason; nothing after a
        :class:`RunWriteError` (nothing more can be written), and a write that fails here leaves ``error`` the one
        to report."""
        if self.folder is None or isinstance(error, RunWriteError):
            return
        wall = self.elapsed()
        try:
            self.write_csvs()
            self.folder.write_meta(self.meta("failed", wall, reason=str(error) or type(error).__name__))
        except RunWriteError:
            pass  # the original error is the one to report

    def complete(self) -> RunResult:
        """The final CSVs, ``actor.safetensors`` and the complete run.json, then the checkpoint's removal (only
        once the complete run.json is on disk); the run's result."""
        from study import checkpoint

        log, wall = self.log, self.elapsed()
        if self.folder is not None:
            from safetensors.torch import save as safetensors_bytes

            self.write_csvs()
            atomic_write_bytes(self.folder.actor_file, safetensors_bytes(log.actor_state()))
            self.folder.write_meta(self.meta("complete", wall))
        if self.checkpoint is not None:
            checkpoint.remove(self.checkpoint)
        path = self.folder.path if self.folder is not None else None
        return RunResult(log.evals, log.train_rows, wall, path, log.timings)


# -- validation of a finished run folder (the report builder reads nothing that fails it) ----------------------
def _csv_structure(path: Path, registry: schema.RunFile, version: int) -> str | None:
    """Why ``path`` is not a whole CSV written by :func:`csv_bytes` with the columns of ``registry`` that a run of
    training-code ``version`` may hold; None when it is.

    The header must hold every column the version requires (``since <= version``), may hold newer registered
    ones, nothing else, and in the registry's order; every line must have one field per header column.
    """
    try:
        text = path.read_text()
    except (OSError, UnicodeDecodeError) as e:
        return f"{path.name} cannot be read ({e})"
    if not text.endswith("\n"):
        return f"{path.name} is truncated (it does not end with a complete line)"
    lines = text[:-1].split("\n")
    header = tuple(lines[0].split(","))
    required = registry.required(version)
    missing = [c for c in required if c not in header]
    extra = [c for c in header if c not in registry]
    if missing or extra:
        what = (f"lacks columns {missing}" if missing else "") + (
            f"{' and ' if missing else ''}has unexpected columns {extra}" if extra else ""
        )
        optional = [c for c in registry.names if c not in required]
        may = f", and may hold {optional}" if optional else ""
        return (
            f"{path.name} {what} (a run of training-code version {version} holds {list(required)}{may}, in this "
            "order: study/schema.py)"
        )
    in_order = tuple(c for c in registry.names if c in header)
    if header != in_order:
        return f"{path.name} has its columns in another order or twice (expected {list(in_order)}: study/schema.py)"
    n = len(header)
    for i, line in enumerate(lines[1:], start=2):
        if line.count(",") != n - 1:
            return f"{path.name} line {i} has {line.count(',') + 1} fields, expected {n} (a truncated or edited file)"
    return None


def _numeric(df: pd.DataFrame, name: str, problems: list[str]) -> bool:
    bad = [c for c in df.columns if not pd.api.types.is_numeric_dtype(df[c])] if len(df) else []  # a header alone
    if bad:
        problems.append(f"{name} has non-numeric values in columns {bad}")
    return not bad


def _integers(df: pd.DataFrame, columns: tuple[str, ...], name: str, problems: list[str]) -> bool:
    for c in columns:
        v = df[c].to_numpy(float)
        if not (np.isfinite(v).all() and (v == np.round(v)).all()):
            problems.append(f"{name} column {c!r} must hold whole numbers in every row")
            return False
    return True


def validate_run(folder: Path, expected_config_hash: str | None, expected_evals: int | None) -> list[str]:
    """Every reason why the run folder ``folder`` must not be aggregated; an empty list when it is usable.

    Checks, each with its own message (the caller names the run): run.json readable, ``complete: true`` and
    status ``complete``; the training-code version is the current one; the recorded config hash is the hash of
    the recorded config (an edited run.json is caught) and equals ``expected_config_hash`` (the design's: the
    results of another design or an edited variant file are caught); evals.csv and train.csv are whole files
    (ending with a full line, every line with one field per column) with exactly the expected columns, numeric
    values, finite counters; ``expected_evals`` evaluations at episodes 0, eval_interval, ...; success rates
    finite and in [0, 1]; final distances finite and >= 0; one train.csv row per episode; train success in
    [0, 1]; no infinite value anywhere; finite losses in every episode that ran gradient updates;
    eval_goals.csv whole and numeric where present, and present where the version requires it.
    """
    from study.config import TRAINING_CODE_VERSION, ConfigError, config_from_dict  # config imports nothing of runs

    run = RunFolder(Path(folder))
    if not run.path.is_dir():
        return [f"no run folder at {design.rel_path(run.path)}"]
    meta = run.read_meta()
    if not isinstance(meta, dict):
        return ["run.json is missing or not valid JSON (an unfinished or damaged run: rerun it)"]
    problems: list[str] = []
    if meta.get("complete") is not True or meta.get("status") != "complete":
        reason = f": {meta['reason']}" if meta.get("reason") else ""
        problems.append(
            f"not complete (status {meta.get('status')!r}{reason}; {meta.get('episodes_done')} episodes done); "
            "resume or rerun it with `make study`"
        )
    if meta.get("code_version") != TRAINING_CODE_VERSION:
        problems.append(
            f"trained with training-code version {meta.get('code_version')!r}, the current one is "
            f"{TRAINING_CODE_VERSION}: retrain it"
        )
    cfg = None
    try:
        cfg = config_from_dict(dict(meta.get("config") or {}))
    except (ConfigError, KeyError, TypeError) as e:
        problems.append(f"run.json config is not a valid run config ({e})")
    if cfg is not None and cfg.config_hash() != meta.get("config_hash"):
        problems.append(
            f"run.json config was edited after training: it hashes to {cfg.config_hash()!r}, the run recorded "
            f"{meta.get('config_hash')!r}"
        )
    if expected_config_hash is not None and meta.get("config_hash") != expected_config_hash:
        problems.append(
            f"config hash {meta.get('config_hash')!r} differs from the design's {expected_config_hash!r}: trained "
            "with another config or design (e.g. smoke results, or the variant file changed since); retrain it"
        )
    version = meta.get("code_version")
    version = version if isinstance(version, int) else TRAINING_CODE_VERSION
    problems += _validate_evals(run, cfg, expected_evals, version)
    problems += _validate_train(run, cfg, version)
    problems += _validate_eval_goals(run, version)
    return problems


def _validate_evals(run: RunFolder, cfg: Any, expected_evals: int | None, version: int) -> list[str]:
    problems: list[str] = []
    if not run.evals_csv.exists():
        return ["evals.csv is missing"]
    registry = schema.evals()
    why = _csv_structure(run.evals_csv, registry, version)
    if why:
        return [why]
    df = pd.read_csv(run.evals_csv)
    if not _numeric(df, "evals.csv", problems):
        return problems
    if expected_evals is not None and len(df) != expected_evals:
        problems.append(f"evals.csv has {len(df)} evaluations, the design expects {expected_evals}")
    if _integers(df, _present(registry.flagged("counter"), df), "evals.csv", problems) and cfg is not None:
        want = np.arange(len(df)) * cfg.eval_interval
        if not np.array_equal(df["episode"].to_numpy(), want):
            problems.append(f"evals.csv episodes are not 0, {cfg.eval_interval}, {2 * cfg.eval_interval}, ...")
    sr = df["success_rate"].to_numpy(float)
    if not (np.isfinite(sr).all() and ((sr >= 0) & (sr <= 1)).all()):
        problems.append("evals.csv success_rate has values that are not finite numbers in [0, 1]")
    dist = df["mean_final_distance"].to_numpy(float)
    if not (np.isfinite(dist).all() and (dist >= 0).all()):
        problems.append("evals.csv mean_final_distance has values that are not finite numbers >= 0")
    return problems


def _validate_train(run: RunFolder, cfg: Any, version: int) -> list[str]:
    problems: list[str] = []
    if not run.train_csv.exists():
        return ["train.csv is missing"]
    registry = schema.train()
    why = _csv_structure(run.train_csv, registry, version)
    if why:
        return [why]
    df = pd.read_csv(run.train_csv)
    if not _numeric(df, "train.csv", problems):
        return problems
    if cfg is not None and len(df) != cfg.episodes:
        problems.append(f"train.csv has {len(df)} rows, the run has {cfg.episodes} episodes")
    values = df.to_numpy(float)
    if np.isinf(values).any():
        cols = [c for c in df.columns if np.isinf(df[c].to_numpy(float)).any()]
        problems.append(f"train.csv has infinite values in columns {cols}")
    if not _integers(df, _present(registry.flagged("counter"), df), "train.csv", problems):
        return problems
    if not np.array_equal(df["episode"].to_numpy(), np.arange(1, len(df) + 1)):
        problems.append("train.csv episodes are not 1, 2, 3, ...")
    ts = df["train_success"].to_numpy(float)
    if not (np.isfinite(ts).all() and ((ts >= 0) & (ts <= 1)).all()):
        problems.append("train.csv train_success has values that are not finite numbers in [0, 1]")
    if not np.isfinite(df["episode_return"].to_numpy(float)).all():
        problems.append("train.csv episode_return has values that are not finite")
    updated = np.diff(df["updates"].to_numpy(float), prepend=0.0) > 0
    loss_columns = list(_present(registry.flagged("finite_when_updating"), df))
    losses = df.loc[updated, loss_columns].to_numpy(float)
    if not np.isfinite(losses).all():
        cols = [c for c in loss_columns if not np.isfinite(df.loc[updated, c].to_numpy(float)).all()]
        problems.append(f"train.csv has missing or non-finite {cols} in episodes that ran gradient updates")
    return problems


def _present(columns: tuple[str, ...], df: pd.DataFrame) -> tuple[str, ...]:
    return tuple(c for c in columns if c in df.columns)


def _validate_eval_goals(run: RunFolder, version: int) -> list[str]:
    """eval_goals.csv: required from the version that requires any of its columns; checked wherever present."""
    registry = schema.eval_goals()
    required = registry.required(version)
    if not run.eval_goals_csv.exists():
        return ["eval_goals.csv is missing"] if required else []
    why = _csv_structure(run.eval_goals_csv, registry, version)
    if why:
        return [why]
    problems: list[str] = []
    df = pd.read_csv(run.eval_goals_csv)
    if not _numeric(df, "eval_goals.csv", problems):
        return problems
    _integers(df, tuple(c for c in registry.flagged("counter") if c in required), "eval_goals.csv", problems)
    for c in (c for c in ("final_distance", "min_distance") if c in required):
        v = df[c].to_numpy(float)
        if not (np.isfinite(v).all() and (v >= 0).all()):
            problems.append(f"eval_goals.csv {c} has values that are not finite numbers >= 0")
    return problems
