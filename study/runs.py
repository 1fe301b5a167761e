"""A run folder: its files, atomic writes, provenance in run.json, and whether it is up to date.

Layout of ``results/runs/<variant>/seed-<seed>/``:

- ``evals.csv``  one row per evaluation (see ``EVAL_COLUMNS``);
- ``train.csv``  one row per training episode (see ``TRAIN_COLUMNS``);
- ``run.json``   resolved config, config hash, training-code version, code commit, package versions, device,
  timings, ``status`` and a ``complete`` flag that is true only in the very last write of a finished run;
- ``actor.safetensors`` the final actor weights (a shipped policy).

Every file is written to a temporary name in the same folder, flushed, then renamed over the old one, so an
interrupted run never leaves a half-written file and never looks finished.
"""

from __future__ import annotations

import io
import json
import os
import platform
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import metadata
from pathlib import Path
from typing import Any

import pandas as pd

from study import design

EVAL_COLUMNS = ("episode", "env_steps", "success_rate", "mean_final_distance")
TRAIN_COLUMNS = (
    "episode",
    "env_steps",
    "updates",
    "train_success",
    "episode_return",
    "critic_loss",
    "actor_loss",
    "alpha",
    "alpha_loss",
    "entropy",
    "mean_q",
    "buffer_fill",
    "sample_age_mean",
    "sample_age_p90",
    "relabeled_frac",
    "relabeled_reward0_frac",
    "relabel_goal_dist",
    "per_weight_mean",
    "per_weight_max",
    "per_beta",
)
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


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file and a rename: readers see old or new, never half."""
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


def code_commit() -> str:
    """The git commit of the working tree (with ``-dirty`` when it has changes), or ``unknown``."""
    try:
        sha = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=design.REPO_ROOT, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=design.REPO_ROOT,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        return sha + ("-dirty" if dirty else "")
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def package_versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def machine() -> dict[str, Any]:
    return {"platform": platform.platform(), "processor": platform.machine(), "cpus": os.cpu_count()}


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
