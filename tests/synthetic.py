"""Synthetic run folders in the real format (evals.csv, train.csv, run.json with a correct config hash).

``synthetic_design(tmp)`` writes variant files into ``tmp/ablations`` (core.toml copied from the repo, the
others stating one difference each) and returns a small :class:`Design` whose results and report live in
``tmp``; tests point ``study.design.ABLATIONS_DIR`` at those files (``use_ablations``) so that the
config hash that ``load_study`` expects is the one written here.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pandas as pd

from study import design as design_mod
from study.config import TRAINING_CODE_VERSION, load_config
from study.design import Comparison, Design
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


def synthetic_design(
    tmp: Path, variants=("core", "large_buffer", "future_k4", "fixed_alpha"), seeds=SEEDS, **kwargs
) -> Design:
    fields = {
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


def write_run(
    design: Design,
    variant: str,
    seed: int,
    success: np.ndarray | None = None,
    complete: bool = True,
    identity: str = "5e7e7e7e7e7e7e7e",
) -> Path:
    """Write one run folder of ``design`` (success curve given or synthetic)."""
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
    (folder.evals_csv).write_bytes(csv_bytes(evals, EVAL_COLUMNS))
    (folder.train_csv).write_bytes(csv_bytes(rows, TRAIN_COLUMNS))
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


def read_csv(path: Path) -> pd.DataFrame:
    return pd.read_csv(path)
