"""The study design (variants, seeds) and every path the project reads or writes.

This is the one module that knows where things live. Nothing else hard-codes a path or a seed list.
It imports nothing of ours, so every other module can depend on it.
"""

from __future__ import annotations

import hashlib
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

REPO_ROOT = Path(__file__).resolve().parent.parent
# STUDY_ABLATIONS points at another set of variant files (the pipeline tests edit a copy).
ABLATIONS_DIR = Path(os.environ.get("STUDY_ABLATIONS", REPO_ROOT / "ablations"))
NOTEBOOKS_DIR = REPO_ROOT / "notebooks"
# Checkpoints and other regenerable state: never committed (see .gitignore).
CACHE_ROOT = Path(os.environ.get("STUDY_CACHE", REPO_ROOT / ".cache"))

BASE_VARIANT = "core"
VARIANTS = ("core", "no_her", "future_k4", "per", "fixed_alpha", "large_buffer")
SEEDS = (3, 10, 42, 800, 1000)


@dataclass(frozen=True)
class Design:
    """A set of (variant, seed) runs, the config overrides they share and where their outputs go."""

    name: str
    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    results_root: Path
    report_dir: Path
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config values applied on top of each variant file (empty for the real study)."""
    bootstrap_reps: int = 50_000
    """Bootstrap repetitions for rliable's interval estimates."""
    rollout_seed: int = 42
    """The seed whose shipped policies the report renders (core and no_her)."""
    rollout_episodes: int = 3
    """Test episodes shown side by side in each rollout GIF."""
    rollout_stride: int = 2
    """Render every ``rollout_stride``-th step."""
    rollout_size: int = 200
    """Rendered frame size in pixels (square)."""

    @property
    def runs_dir(self) -> Path:
        return self.results_root / "runs"

    @property
    def ablations_dir(self) -> Path:
        return self.results_root / "ablations"

    @property
    def logs_dir(self) -> Path:
        return self.results_root / "logs"

    @property
    def study_log(self) -> Path:
        """One row per ``make study`` invocation: when, how many jobs, what it trained, its wall time."""
        return self.results_root / "study_log.csv"

    @property
    def bench_floor(self) -> Path:
        """The physics and matmul floors measured by ``bench/bench.py --floor`` on the study's machine."""
        return self.results_root / "bench_floor.json"

    @property
    def checkpoints_dir(self) -> Path:
        return CACHE_ROOT / "checkpoints" / self.name

    def run_dir(self, variant: str, seed: int) -> Path:
        return run_dir(self.results_root, variant, seed)

    def runs(self) -> list[tuple[str, int]]:
        """Every (variant, seed) of the design, variant-major."""
        return [(v, s) for v in self.variants for s in self.seeds]


def run_dir(results_root: Path, variant: str, seed: int) -> Path:
    """The folder of one run: ``<results_root>/runs/<variant>/seed-<seed>``."""
    return Path(results_root) / "runs" / variant / f"seed-{seed}"


FULL = Design(
    name="full",
    variants=VARIANTS,
    seeds=SEEDS,
    results_root=REPO_ROOT / "results",
    report_dir=REPO_ROOT / "report",
)

SMOKE = Design(
    name="smoke",
    variants=VARIANTS,
    seeds=(3, 10),
    results_root=REPO_ROOT / "results-smoke",
    report_dir=REPO_ROOT / "results-smoke" / "report",
    overrides={
        "episodes": 6,
        "max_episode_steps": 20,
        "updates_per_episode": 10,
        "eval_interval": 2,
        "eval_episodes": 5,
        "checkpoint_every": 2,
    },
    bootstrap_reps=200,
    rollout_seed=3,
    rollout_episodes=1,
    rollout_stride=5,
    rollout_size=96,
)

DESIGNS = {d.name: d for d in (FULL, SMOKE)}


def get_design(name: str) -> Design:
    """The design called ``name`` ('full' or 'smoke'), with a clear error otherwise."""
    try:
        return DESIGNS[name]
    except KeyError:
        raise ValueError(f"unknown study design {name!r}; choose one of {sorted(DESIGNS)}") from None


def checkpoint_dir(out_dir: Path) -> Path:
    """The folder holding the resumable checkpoint of the run written to ``out_dir`` (never under results/).

    A run of a design goes to ``<design.checkpoints_dir>/<variant>/seed-<seed>``; any other folder (``--out``)
    to ``CACHE_ROOT/checkpoints/other/<sha256 of its absolute path, 16 hex>``.
    """
    out = Path(out_dir).resolve()
    for d in DESIGNS.values():
        try:
            rel = out.relative_to(d.runs_dir.resolve())
        except ValueError:
            continue
        return d.checkpoints_dir / rel
    digest = hashlib.sha256(str(out).encode()).hexdigest()[:16]
    return CACHE_ROOT / "checkpoints" / "other" / digest


def variant_file(variant: str) -> Path:
    return ABLATIONS_DIR / f"{variant}.toml"


def available_variants() -> list[str]:
    """Variant names read from ``ablations/*.toml``, core first."""
    names = sorted(p.stem for p in ABLATIONS_DIR.glob("*.toml"))
    return sorted(names, key=lambda n: (n != BASE_VARIANT, n))


def lock_dir(out_dir: Path) -> Path:
    """Where the training lock of the run folder ``out_dir`` lives: ``CACHE_ROOT/locks/`` mirroring
    :func:`checkpoint_dir` (apart from the checkpoints, so that removing a finished run's checkpoint folder
    never races with a lock)."""
    return CACHE_ROOT / "locks" / checkpoint_dir(out_dir).relative_to(CACHE_ROOT / "checkpoints")


def rel_path(path: Path) -> str:
    """``path`` relative to the repository root when it is inside it (so that written reports and tables
    do not depend on where the repository was cloned), else as given."""
    try:
        return str(Path(path).resolve().relative_to(REPO_ROOT.resolve()))
    except ValueError:
        return str(path)
