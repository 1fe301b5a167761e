"""What the train and ablation notebooks show: run outputs as tables and arrays, intervals, and plots.

Loading and reshaping are plain functions a test can check; interval estimates come from the study's
statistics module (:mod:`study.analysis.stats`, rliable's stratified bootstrap over runs); plot functions take
computed results and an ``ax=None`` and return the axes.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pandas as pd

from study.design import BASE_VARIANT, Design
from study.runs import RunFolder

DIAGNOSTIC_PANELS = (
    ("critic_loss", "critic loss"),
    ("actor_loss", "actor loss"),
    ("alpha", "temperature alpha"),
    ("entropy", "policy entropy (nats)"),
    ("mean_q", "mean Q"),
    ("train_success", "training success"),
)


def read_evals(folder: RunFolder) -> pd.DataFrame:
    """One run's evals.csv."""
    return pd.read_csv(folder.evals_csv)


def read_train(folder: RunFolder) -> pd.DataFrame:
    """One run's train.csv."""
    return pd.read_csv(folder.train_csv)


def load_evals(d: Design, variants: Sequence[str]) -> pd.DataFrame:
    """Tidy evaluations of every run of ``variants`` in ``d``: variant, seed and the evals.csv columns."""
    frames = []
    for v in variants:
        for s in d.seeds:
            df = read_evals(RunFolder(d.run_dir(v, s)))
            frames.append(df.assign(variant=v, seed=s))
    cols = ["variant", "seed"]
    df = pd.concat(frames, ignore_index=True)
    return df[cols + [c for c in df.columns if c not in cols]]


def score_matrix(evals: pd.DataFrame, variant: str, column: str = "success_rate") -> tuple[np.ndarray, np.ndarray]:
    """``(scores, episodes)``: scores shaped ``(runs, 1, evaluations)`` (rliable's layout, one task).

    Runs are ordered by seed; every run must have the same evaluation episodes.
    """
    wide = evals[evals["variant"] == variant].pivot(index="seed", columns="episode", values=column)
    if wide.isna().any().any():
        raise ValueError(f"{variant}: runs do not share the same evaluation episodes")
    return wide.to_numpy(float)[:, None, :], wide.columns.to_numpy()


def iqm_curves(
    scores: dict[str, np.ndarray], reps: int, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM over runs at every evaluation with 95% stratified-bootstrap intervals (rliable, via the study's
    :mod:`study.analysis.stats`).

    ``scores[name]`` is ``(runs, 1, evaluations)``; returns point estimates ``(evaluations,)`` and intervals
    ``(2, evaluations)`` per name.
    """
    from study.analysis import stats

    return stats.interval_estimates({k: v[:, 0, :] for k, v in scores.items()}, stats.iqm, reps, seed)


def final_aggregates(
    scores: dict[str, np.ndarray], reps: int, seed: int = 0
) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray]]:
    """IQM and mean of the final-evaluation success over runs, with 95% intervals (rliable, via
    :mod:`study.analysis.stats`).

    Returns point estimates ``(2,)`` = (IQM, mean) and intervals ``(2, 2)`` per name.
    """
    from study.analysis import stats

    def iqm_and_mean(s: np.ndarray) -> np.ndarray:
        return stats.aggregates(s)[:2]

    return stats.interval_estimates({k: v[:, 0, -1:] for k, v in scores.items()}, iqm_and_mean, reps, seed)


def _ax(ax):
    if ax is None:
        import matplotlib.pyplot as plt

        _, ax = plt.subplots(figsize=(6, 3.5))
    return ax


def plot_eval_curve(evals: pd.DataFrame, ax=None, title: str = ""):
    """Success rate (left axis) and mean final distance (right axis) against training episodes."""
    ax = _ax(ax)
    ax.plot(evals["episode"], evals["success_rate"], "o-", color="C0", label="success rate")
    ax.set(xlabel="training episode", ylabel="success rate", ylim=(-0.03, 1.03), title=title)
    right = ax.twinx()
    right.plot(evals["episode"], evals["mean_final_distance"], "s--", color="C1", label="mean final distance")
    right.set_ylabel("mean final distance to goal (m)")
    lines = ax.get_lines() + right.get_lines()
    ax.legend(lines, [ln.get_label() for ln in lines], loc="center right")
    return ax


def plot_diagnostics(train: pd.DataFrame, axes=None):
    """One panel per training diagnostic of ``DIAGNOSTIC_PANELS`` against training episodes."""
    if axes is None:
        import matplotlib.pyplot as plt

        _, axes = plt.subplots(2, 3, figsize=(11, 5.5), sharex=True, constrained_layout=True)
    for ax, (col, label) in zip(np.ravel(axes), DIAGNOSTIC_PANELS, strict=False):
        ax.plot(train["episode"], train[col], lw=1)
        ax.set_title(label)
    for ax in np.atleast_2d(axes)[-1]:
        ax.set_xlabel("training episode")
    return axes


def plot_seed_curves(evals: pd.DataFrame, variant: str, ax=None):
    """Success curve of every seed of ``variant``, one line per seed."""
    ax = _ax(ax)
    for seed, run in evals[evals["variant"] == variant].groupby("seed"):
        ax.plot(run["episode"], run["success_rate"], marker=".", label=f"seed {seed}")
    ax.set(xlabel="training episode", ylabel="success rate", ylim=(-0.03, 1.03), title=variant)
    ax.legend(fontsize="small", loc="lower right")
    return ax


def plot_interval_curves(episodes: np.ndarray, points: dict, intervals: dict, ax=None):
    """IQM curves with their 95% interval bands, one per variant (``BASE_VARIANT`` in grey)."""
    ax = _ax(ax)
    for i, (name, y) in enumerate(points.items()):
        color = "0.4" if name == BASE_VARIANT else f"C{i}"
        ax.plot(episodes, y, color=color, label=name)
        ax.fill_between(episodes, intervals[name][0], intervals[name][1], color=color, alpha=0.2)
    ax.set(xlabel="training episode", ylabel="IQM success rate (95% CI)", ylim=(-0.03, 1.03))
    ax.legend()
    return ax


def plot_final_comparison(points: dict, intervals: dict, ax=None):
    """Final-success IQM and mean per variant as points with 95% interval bars."""
    ax = _ax(ax)
    names = list(points)
    for j, (metric, marker) in enumerate((("IQM", "o"), ("mean", "s"))):
        y = np.arange(len(names)) + (j - 0.5) * 0.2
        x = np.array([points[n][j] for n in names])
        lo = np.array([intervals[n][0, j] for n in names])
        hi = np.array([intervals[n][1, j] for n in names])
        ax.errorbar(x, y, xerr=[x - lo, hi - x], fmt=marker, capsize=3, label=metric)
    ax.set_yticks(np.arange(len(names)), names)
    ax.set(xlabel="final success rate (95% CI)", xlim=(-0.03, 1.03))
    ax.legend(loc="lower left", fontsize="small")
    return ax
