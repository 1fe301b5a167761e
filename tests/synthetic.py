"""Synthetic run folders in the real format (evals.csv, train.csv, run.json with a correct config hash).

``synthetic_design(tmp)`` writes variant files into ``tmp/ablations`` (core.toml copied from the repo, the
others stating one difference each) and returns a small :class:`Design` whose results and report live in
``tmp``; tests point ``study.design.ABLATIONS_DIR`` at those files (``use_ablations``) so that the
config hash that ``load_study`` expects is the one written here.
"""

from __future__ import annotations

import json
import shutil
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np
import pandas as pd

from study import design as design_mod
from study.config import TRAINING_CODE_VERSION, load_config
from study.design import Comparison, Design

if TYPE_CHECKING:
    from study.analysis.load import StudyData
from study import schema
from study.runs import EVAL_COLUMNS, TRAIN_COLUMNS, RunFolder, csv_bytes, package_versions

VARIANT_FILES = {
    "large_buffer": 'description = "synthetic: large buffer"\nbuffer_size = 1_000_000\n',
    "future_k4": 'description = "synthetic: future k=4"\nher = "future"\nher_k = 4\n',
    "fixed_alpha": 'description = "synthetic: fixed alpha"\nlearn_alpha = false\n',
    "no_her": 'description = "synthetic: no HER"\nher = "none"\n',
}
OVERRIDES = {
    "episodes": 100,
    "eval_interval": 5,
    "eval_episodes": 50,
    "max_episode_steps": 10,
    "updates_per_episode": 5,
}
SEEDS = (3, 10, 42)
INSTRUMENT_TRAIN_COLUMNS = schema.TRAIN.since(2)
"""The instrument columns of train.csv (registered from training-code version 3 on)."""


def write_ablations(folder: Path) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(design_mod.REPO_ROOT / "ablations" / "core.toml", folder / "core.toml")
    for name, text in VARIANT_FILES.items():
        (folder / f"{name}.toml").write_text(text)
    return folder


WINDOW = (60, 100)
"""The synthetic design's common window: the last nine of its 21 evaluations (episodes 0, 5, ..., 100)."""
COMPARISONS = (
    Comparison(
        "H1",
        "old transitions",
        "large_buffer",
        "core",
        "history held",
        "higher",
        ("sample_age_mean",),
        ("relabeled_frac",),
    ),
    Comparison(
        "H3",
        "entropy adaptation",
        "fixed_alpha",
        "core",
        "temperature fixed",
        "lower",
        ("alpha",),
        (),
        "the temperature's level",
    ),
    Comparison("H2", "relabeled-goal mismatch", "future_k1", "final_k1", "goal source", "lower", (), ()),
)
"""One one-factor comparison, one that moves a second factor, one whose variants are not in the design."""


RULES = design_mod.Rules(
    margins={"short_term_risk": 0.05},
    held_tolerance={"relabeled_frac": 0.02, "sample_age_mean": 1.0},
)
"""The real design's rules in small: Holm per family, BH over the screen, the held tolerances of two diagnostics."""


def repo_descriptive() -> tuple[tuple[design_mod.DoseFamily, ...], design_mod.Implementation | None]:
    """The dose families and the implementation of the repository's comparisons file, read as written (the
    synthetic designs' variant files are not the repository's, so the design reader's checks do not apply)."""
    raw = tomllib.loads((design_mod.REPO_ROOT / "designs" / "comparisons.toml").read_text())
    families = tuple(
        design_mod.DoseFamily(e["name"], e["dose"], tuple(e["variants"]), e["late"]) for e in raw["dose_family"]
    )
    impl = raw.get("implementation")
    return families, design_mod.Implementation(impl["variant"], tuple(impl["baselines"])) if impl else None


def synthetic_design(
    tmp: Path, variants=("core", "large_buffer", "future_k4", "fixed_alpha"), seeds=SEEDS, **kwargs
) -> Design:
    families, implementation = repo_descriptive()
    fields = {
        "dose_families": families,
        "implementation": implementation,
        "name": "synthetic",
        "variants": tuple(variants),
        "seeds": tuple(seeds),
        "results_root": tmp / "results",
        "report_dir": tmp / "report",
        "overrides": dict(OVERRIDES),
        "bootstrap_reps": 100,
        "window": WINDOW,
        "declared_comparisons": COMPARISONS,
        "rules": RULES,
    }
    return Design(**(fields | kwargs))


def curve(n_evals: int, n: int, rng: np.random.Generator, plateau: float = 0.93, swing: float = 0.0) -> np.ndarray:
    """A logistic rise to ``plateau`` measured with ``n`` binomial test episodes; ``swing`` subtracts a
    dip from every third evaluation after the rise."""
    t = np.arange(n_evals)
    p = plateau / (1 + np.exp(-(t - n_evals / 4) * 1.2))
    p[0] = 0.02
    dips = (t > n_evals / 2) & (t % 3 == 0)
    p = np.clip(p - swing * dips, 0, 1)
    return rng.binomial(n, p) / n


MECHANISM_VARIANT_FILES = {
    "wide_collect": 'description = "synthetic stand-in: core\'s update, another behaviour"\nbatch_size = 65\n',
    "fixed_alpha_narrow": 'description = "synthetic stand-in: alpha at 0.2"\nlearn_alpha = false\nbatch_size = 65\n',
    "fixed_alpha_low": 'description = "synthetic: alpha fixed at 0.01"\nlearn_alpha = false\nalpha_init = 0.01\n',
    "fixed_alpha_003": 'description = "synthetic: alpha fixed at 0.03"\nlearn_alpha = false\nalpha_init = 0.03\n',
    "target_entropy_m2": 'description = "synthetic: target entropy -2"\ntarget_entropy = -2.0\n',
    "buffer_5k": 'description = "synthetic: 5,000 entries"\nbuffer_size = 5_000\n',
}
"""Stand-ins of the mechanism arms in the config keys of this code (opt-in: :func:`write_mechanism_ablations`);
the collection arms differ from their baselines by an unused key so that their config hashes differ."""


def write_mechanism_ablations(folder: Path) -> Path:
    """:func:`write_ablations` and the stand-ins of :data:`MECHANISM_VARIANT_FILES`."""
    write_ablations(folder)
    for name, text in MECHANISM_VARIANT_FILES.items():
        (folder / f"{name}.toml").write_text(text)
    return folder


@dataclass(frozen=True)
class Instruments:
    """Opt-in instruments of a synthetic run: the instrument columns of train.csv and evals.csv and the per-goal
    file ``eval_goals.csv``, the evals.csv success rate and mean final distance then derived from the per-goal
    distances (so that they agree as in a real run).

    Per-goal final distances at an evaluation with ``k`` of ``n`` goals succeeding: ``drop_kind='shift'``, goal i
    (of a fixed random order) at ``c + spread_cm * i / n`` with ``c`` such that exactly ``k`` lie below 5 cm (the
    whole distribution moves at a drop); ``'few'``, every goal at ``park_cm + spread_cm * u_i`` except the
    ``n - k`` goals nearest the goal-space corner ``region`` (test-goal offsets, m), which sit at ``far_cm`` (a
    few goals in one region fail). Both get a jitter of ``jitter_cm``; the minimum distance is ``min_factor`` x
    the final one."""

    drop_kind: str = "shift"
    park_cm: float = 2.0
    spread_cm: float = 2.5
    far_cm: float = 12.0
    region: tuple[float, float, float] = (0.15, 0.15, 0.15)
    jitter_cm: float = 0.02
    min_factor: float = 0.8
    behaviour_entropy: float = -1.0
    boundary_frac: float = 0.1
    initial_q: float = -10.0
    columns: bool = True
    """Write the instrument columns of train.csv and evals.csv; False: only ``eval_goals.csv`` (evals.csv then has
    this code version's columns, so that its validation accepts the run)."""


def goal_distances(inst: Instruments, success: np.ndarray, seed: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """``(E, n)`` per-goal final distances (m) of the evaluations of a success curve ``(E,)`` (see
    :class:`Instruments`); exactly ``round(success * n)`` goals below 5 cm at each evaluation."""
    from study.analysis.mechanism import goal_offsets

    order = rng.permutation(n)  # goal order[i] has rank i
    rank = np.empty(n, int)
    rank[order] = np.arange(n)
    near = np.argsort(np.linalg.norm(goal_offsets(seed, n) - np.asarray(inst.region), axis=1))
    out = np.empty((len(success), n))
    for e, s in enumerate(success):
        k = int(round(float(s) * n))
        if inst.drop_kind == "shift":
            c = 5.0 - inst.spread_cm * (k - 0.5) / n
            d = c + inst.spread_cm * rank / n
        elif inst.drop_kind == "few":
            d = inst.park_cm + inst.spread_cm * rank / n
            d[near[: n - k]] = inst.far_cm
        else:
            raise ValueError(f"drop_kind must be 'shift' or 'few', got {inst.drop_kind!r}")
        d = d + inst.jitter_cm * rng.uniform(-1, 1, n)
        d[d >= 5.0] = np.maximum(d[d >= 5.0], 5.0 + 1e-3)  # the jitter moves no goal across the threshold
        d[d < 5.0] = np.minimum(d[d < 5.0], 5.0 - 1e-3)
        out[e] = np.maximum(d, 0.01) / 100
    return out


def write_eval_goals(folder: Path, episodes: np.ndarray, dist: np.ndarray, min_factor: float) -> None:
    """``eval_goals.csv`` of a run folder from the ``(E, n)`` per-goal final distances (m) at ``episodes (E,)``."""
    n = dist.shape[1]
    goals = pd.DataFrame(
        {
            "episode": np.repeat(episodes, n),
            "goal": np.tile(np.arange(n), len(episodes)),
            "final_distance": dist.reshape(-1),
            "min_distance": min_factor * dist.reshape(-1),
        }
    )
    goals.to_csv(folder / "eval_goals.csv", index=False)


def write_run(
    design: Design,
    variant: str,
    seed: int,
    success: np.ndarray | None = None,
    complete: bool = True,
    identity: str = "5e7e7e7e7e7e7e7e",
    instruments: Instruments | None = None,
    eval_goals: bool | str = True,
) -> Path:
    """Write one run folder of ``design`` (success curve given or synthetic); with ``instruments``, the
    instrumented files too (:class:`Instruments`). Without them, ``eval_goals``: write the per-goal file this code
    version requires (consistent with the success curve); "empty": the file without rows (a run trained with the
    instruments off); False: none, like a run of version 2."""
    cfg = load_config(variant, seed, design_overrides=design.overrides)
    rng = np.random.default_rng(seed * 7919 + len(variant))
    folder = RunFolder(design.run_dir(variant, seed))
    folder.path.mkdir(parents=True, exist_ok=True)
    eps = np.arange(0, cfg.episodes + 1, cfg.eval_interval)
    x = (
        curve(len(eps), cfg.eval_episodes, rng, swing=0.25 if variant == "large_buffer" else 0.0)
        if success is None
        else success
    )
    evals = [
        {
            "episode": int(e),
            "env_steps": int(e * cfg.max_episode_steps),
            "success_rate": float(s),
            "mean_final_distance": float(0.2 * (1 - s) + 0.01),
        }
        for e, s in zip(eps, x, strict=True)
    ]
    eval_columns, train_columns = EVAL_COLUMNS, TRAIN_COLUMNS
    if instruments is None and eval_goals == "empty":  # the per-goal file without rows (instruments off)
        write_eval_goals(folder.path, eps[:0], np.zeros((0, cfg.eval_episodes)), Instruments().min_factor)
    elif instruments is None and eval_goals and schema.eval_goals().required(TRAINING_CODE_VERSION):
        # the per-goal file this code version requires, its goals consistent with the success curve (exactly
        # round(success * n) goals below 5 cm at each evaluation); evals.csv keeps the curve's own numbers
        dist = goal_distances(
            Instruments(), x, seed, cfg.eval_episodes, np.random.default_rng(seed * 31 + len(variant))
        )
        write_eval_goals(folder.path, eps, dist, Instruments().min_factor)
    if instruments is not None:
        dist = goal_distances(instruments, x, seed, cfg.eval_episodes, np.random.default_rng(seed * 31 + len(variant)))
        for row, d in zip(evals, dist, strict=True):
            row["success_rate"] = float((d < 0.05).mean())
            row["mean_final_distance"] = float(d.mean())
            row["initial_q"] = instruments.initial_q
        if not instruments.columns:  # the instrument columns left empty (code that does not compute them)
            for row in evals:
                row["initial_q"] = np.nan
        write_eval_goals(folder.path, eps, dist, instruments.min_factor)
    rows = []
    age = 5 if cfg.buffer_size > 10_000 else 1  # a larger buffer samples older entries (the H1 manipulation)
    for ep in range(1, cfg.episodes + 1):
        frac = ep / cfg.episodes
        rows.append(
            {
                "episode": ep,
                "env_steps": ep * cfg.max_episode_steps,
                "updates": ep * cfg.updates_per_episode,
                "train_success": float(rng.random() < frac),
                "episode_return": -float(cfg.max_episode_steps) * (1 - frac),
                "critic_loss": 0.05 * np.exp(-3 * frac) + 0.01 + 0.002 * rng.random(),
                "actor_loss": 1.0 - frac + 0.05 * rng.standard_normal(),
                "alpha": 0.2 if not cfg.learn_alpha else 0.2 * np.exp(-4 * frac),
                "alpha_loss": 0.1 * rng.standard_normal(),
                "entropy": 2.0 - 4 * frac + 0.1 * rng.standard_normal(),
                "mean_q": -5 * (1 - frac) + rng.standard_normal() * 0.1,
                "buffer_fill": min(cfg.buffer_size, 2 * ep * cfg.max_episode_steps),
                "sample_age_mean": ep / 2 * age + rng.random(),
                "sample_age_p90": 0.9 * ep * age,
                "relabeled_frac": 0.5 + 0.02 * rng.standard_normal(),
                "relabeled_reward0_frac": 0.3,
                "relabel_goal_dist": 0.1 * (1 - frac) + 0.01,
                "per_weight_mean": np.nan,
                "per_weight_max": np.nan,
                "per_beta": np.nan,
            }
        )
        if instruments is not None and instruments.columns:
            rows[-1] |= {
                "behaviour_entropy": instruments.behaviour_entropy + 0.05 * rng.standard_normal(),
                "action_std": 0.3,
                "behaviour_std_scale": 1.0,
                "original_reward0_frac": 0.9,
                "boundary_frac": instruments.boundary_frac,
                "goal_energy_distance": 0.02,
            }
    (folder.evals_csv).write_bytes(csv_bytes(evals, eval_columns))
    (folder.train_csv).write_bytes(csv_bytes(rows, train_columns))
    meta = {
        "variant": variant,
        "seed": seed,
        "config": cfg.to_dict(),
        "config_hash": cfg.config_hash(),
        "code_version": TRAINING_CODE_VERSION,
        "training_identity": identity,
        "commit": "0123456789abcdef0123456789abcdef01234567",
        "packages": package_versions(),
        "machine": {"platform": "synthetic", "processor": "x86_64", "cpus": 2},
        "device": "cpu",
        "status": "complete" if complete else "running",
        "wall_s": 12.5,
        "timings": {},
        "episodes_done": cfg.episodes if complete else cfg.episodes // 2,
        "complete": complete,
    }
    folder.run_json.write_text(json.dumps(meta, indent=2, sort_keys=True))
    return folder.path


def write_study(design: Design, skip: tuple[tuple[str, int], ...] = ()) -> None:
    """Every run of ``design`` except those in ``skip``."""
    for v, s in design.runs():
        if (v, s) not in skip:
            write_run(design, v, s)


def read_study(design: Design) -> StudyData:
    """Every run folder of ``design`` as :class:`study.analysis.load.StudyData`, read as written (no validation:
    instrumented runs carry columns that this code version's validation does not know)."""
    from study.analysis.load import StudyData, _run_row, read_instruments

    evals, train, runs, configs = [], [], [], {}
    for v, s in design.runs():
        folder = RunFolder(design.run_dir(v, s))
        if not folder.run_json.exists():
            continue
        meta = json.loads(folder.run_json.read_text())
        e = pd.read_csv(folder.evals_csv)[list(EVAL_COLUMNS)]
        e.insert(0, "seed", s)
        e.insert(0, "variant", v)
        e["eval_episodes"] = int(meta["config"]["eval_episodes"])
        t = pd.read_csv(folder.train_csv)[list(TRAIN_COLUMNS)]
        t.insert(0, "seed", s)
        t.insert(0, "variant", v)
        evals.append(e)
        train.append(t)
        runs.append(_run_row(v, s, meta))
        configs[(v, s)] = meta["config"]
    assert runs, f"no run folder under {design.runs_dir}"
    return StudyData(
        design,
        pd.concat(evals, ignore_index=True),
        pd.concat(train, ignore_index=True),
        pd.DataFrame(runs),
        configs=configs,
        instruments=read_instruments({k: design.run_dir(*k) for k in configs}),
    )


def read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path)
