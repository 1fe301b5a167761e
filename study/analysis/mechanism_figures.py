"""The figures of the mechanism section (:mod:`study.analysis.mechanism`): each drawn only when its table has data.

- ``mechanism_predictors``: one small panel per predictor with data, the short-term risk against it (runs as light
  points, the variants' medians as labelled markers);
- ``mechanism_doses``: one panel per dose family with runs, the mean short-term risk with its 95% interval against
  the family's own factor;
- ``mechanism_thresholds``: the short-term risk at each success threshold per variant, "any step" beside;
- ``mechanism_goal_map``: where the goals lost at drops lie, the test goals' positions (x-y and x-z, relative to
  the gripper's initial position) coloured by the share of their run's drops at which they were lost.
"""

from __future__ import annotations

import math
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from study.analysis import figures
from study.analysis import mechanism as mech
from study.design import BASE_VARIANT

RISK_LABEL = "short-term risk, common window"


PREDICTOR_UNITS = {
    "late policy entropy": "nats",
    "behaviour entropy": "nats",
    "boundary-data share": "fraction",
    "sampled age": "episodes",
    mech.MARGIN_PREDICTOR: "cm",
}


def fig_predictors(runs: pd.DataFrame, names: Sequence[str], colors: Mapping[str, str]) -> plt.Figure:
    """One panel per predictor of ``names`` (columns of ``runs``, :data:`mechanism.PREDICTOR_RUN_COLUMNS`): runs as
    light points, each variant's median as a marker; the variants in one legend below the panels."""
    n = len(names)
    ncols = min(3, n)
    nrows = math.ceil(n / ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(figures.WIDTH, 3.1 * nrows), squeeze=False)
    handles: dict[str, Any] = {}
    for k, (ax, name) in enumerate(zip(axes.flat, names, strict=False)):
        d = runs[np.isfinite(runs[name].to_numpy(float)) & np.isfinite(runs["short_term_risk"].to_numpy(float))]
        for v, g in d.groupby("variant", sort=False):
            c = colors.get(v, "0.4")
            ax.scatter(g[name], g["short_term_risk"], color=c, alpha=0.35, s=16, lw=0)
            handles[v] = ax.scatter(
                g[name].median(), g["short_term_risk"].median(), color=c, s=46, edgecolor="k", zorder=3
            )
        ax.set_xlabel(f"{name} ({PREDICTOR_UNITS.get(name, '-')})")
        ax.set_ylabel(RISK_LABEL if k % ncols == 0 else "")
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.suptitle("Predictors of the short-term risk: runs (light) and the variants' medians")
    fig.tight_layout()
    fig.legend(
        list(handles.values()),
        list(handles),
        loc="upper center",
        bbox_to_anchor=(0.5, 0.0),
        ncol=5,
        frameon=False,
        fontsize=9.5,
    )
    return fig


def fig_doses(doses: pd.DataFrame, families: Sequence[str]) -> plt.Figure:
    """One panel per family: the mean short-term risk (95% interval) against the family's own dose."""
    fig, axes = plt.subplots(1, len(families), figsize=(figures.WIDTH, 3.6), squeeze=False)
    for k, (ax, fam) in enumerate(zip(axes[0], families, strict=True)):
        d = doses[(doses["family"] == fam) & np.isfinite(doses["value"].to_numpy(float))].sort_values("dose")
        x, y = d["dose"].to_numpy(float), d["value"].to_numpy(float)
        lo = np.where(np.isfinite(d["ci_low"]), d["ci_low"], y)
        hi = np.where(np.isfinite(d["ci_high"]), d["ci_high"], y)
        ax.errorbar(x, y, yerr=np.abs(np.stack([y - lo, hi - y])), fmt="o-", color=figures.PALETTE[k], capsize=4)
        for _, r in d.iterrows():
            ax.annotate(r["variant"], (r["dose"], r["value"]), textcoords="offset points", xytext=(4, 4), fontsize=8.5)
        if fam.startswith("fixed temperature") or fam.startswith("history"):
            ax.set_xscale("log")
            figures.log_ticks(ax.xaxis, x)
        ax.set_xlabel(fam)
        ax.set_ylabel(RISK_LABEL if k == 0 else "")
    fig.suptitle("Dose-responses against their own factor: mean over runs with 95% CI")
    fig.tight_layout()
    return fig


def fig_thresholds(thr: pd.DataFrame, variants: Sequence[str], colors: Mapping[str, str]) -> plt.Figure:
    """The short-term risk at every final-distance threshold per variant (lines) and at any step (open marker)."""
    fig, ax = plt.subplots(figsize=(figures.WIDTH * 0.7, 4.0))
    for v in variants:
        d = thr[(thr["variant"] == v) & (thr["criterion"] == mech.FINAL)].sort_values("threshold_cm")
        if d.empty:
            continue
        c = colors.get(v, "0.4")
        ax.plot(d["threshold_cm"], d["short_term_risk"], "o-", color=c, label=v, lw=1.3)
        a = thr[(thr["variant"] == v) & (thr["criterion"] == mech.ANY_STEP)]
        ax.scatter(a["threshold_cm"] + 0.15, a["short_term_risk"], facecolor="none", edgecolor=c, s=40)
    ax.axvline(mech.SUCCESS_M * 100, color="0.6", ls=":", lw=1)
    ax.set_xlabel("success threshold on the final distance (cm); open: success at any step (5 cm)")
    ax.set_ylabel(RISK_LABEL)
    ax.legend(fontsize=9, frameon=False, loc="center left", bbox_to_anchor=(1.01, 0.5))
    fig.tight_layout()
    return fig


def fig_goal_map(goals: pd.DataFrame, variant: str) -> plt.Figure:
    """The test goals of ``variant``'s runs with drops, coloured by the share of the run's drops that lost them."""
    d = goals[goals["variant"] == variant]
    share = (d["n_lost"] / d["n_drops"]).to_numpy(float)
    fig, axes = plt.subplots(1, 2, figsize=(figures.WIDTH, 4.2))
    for ax, (a, b) in zip(axes, (("x_cm", "y_cm"), ("x_cm", "z_cm")), strict=True):
        sc = ax.scatter(d[a], d[b], c=share, cmap="viridis_r", vmin=0, vmax=max(0.01, float(share.max())), s=14)
        ax.set_xlabel(f"{a[0]} (cm from the gripper's start)")
        ax.set_ylabel(f"{b[0]} (cm)")
        ax.set_aspect("equal")
    fig.colorbar(sc, ax=axes, label="share of the run's drops that lost the goal")
    fig.suptitle(f"{variant}: where the goals lost at drops lie ({d['seed'].nunique()} runs with drops)")
    return fig


def goal_map_variant(goals: pd.DataFrame, base: str) -> str | None:
    """The variant the goal map shows: ``base`` when it has drops, else the variant with the most lost goals."""
    if goals.empty:
        return None
    if base in set(goals["variant"]):
        return base
    return str(goals.groupby("variant")["n_lost"].sum().idxmax())


def build(
    tables: Mapping[str, pd.DataFrame], variants: Sequence[str], colors: Mapping[str, str], base: str
) -> Iterator[tuple[str, plt.Figure]]:
    """Every figure of the section that has data: ``(file name, figure)`` pairs."""
    runs = tables["mechanism_predictor_runs"]
    names = [
        n
        for n in mech.PREDICTORS
        if np.isfinite(runs[n].to_numpy(float) * runs["short_term_risk"].to_numpy(float)).any()
    ]
    if names:
        yield "mechanism_predictors", fig_predictors(runs, names, colors)
    doses = tables["mechanism_doses"]
    fams = [
        f for f in mech.DOSE_FAMILIES if np.isfinite(doses.loc[doses["family"] == f, "value"].to_numpy(float)).any()
    ]
    if fams:
        yield "mechanism_doses", fig_doses(doses, fams)
    thr = tables["mechanism_thresholds"]
    if len(thr):
        yield "mechanism_thresholds", fig_thresholds(thr, variants, colors)
    gf = tables["mechanism_goal_failures"]
    v = goal_map_variant(gf, base)
    if v is not None:
        yield "mechanism_goal_map", fig_goal_map(gf, v)


FIGURE_FILES = ("mechanism_predictors", "mechanism_doses", "mechanism_thresholds", "mechanism_goal_map")
"""The files :func:`build` may draw."""


@figures.register("mechanism", draws=FIGURE_FILES)
def build_mechanism(f: figures.FigureInput) -> Iterator[tuple[str, plt.Figure]]:
    """The mechanism section's figures of the report (:func:`build`)."""
    yield from build(f.res.tables, f.res.variants, f.colors, BASE_VARIANT)


def make_figures(
    tables: Mapping[str, pd.DataFrame],
    variants: Sequence[str],
    colors: Mapping[str, str],
    figdir: Path,
    base: str,
) -> list[Path]:
    """The section's figures alone (PNG + PDF) under ``figdir``; returns the PNG paths."""
    with figures.style():
        return [figures.save(fig, figdir, name) for name, fig in build(tables, variants, colors, base)]


def figure_names(tables: Mapping[str, pd.DataFrame]) -> set[str]:
    """The names of the figures :func:`make_figures` draws for ``tables`` (what the report may link)."""
    runs, doses = tables["mechanism_predictor_runs"], tables["mechanism_doses"]
    out = set()
    if any(
        np.isfinite(runs[n].to_numpy(float) * runs["short_term_risk"].to_numpy(float)).any() for n in mech.PREDICTORS
    ):
        out.add("mechanism_predictors")
    if np.isfinite(doses["value"].to_numpy(float)).any():
        out.add("mechanism_doses")
    if len(tables["mechanism_thresholds"]):
        out.add("mechanism_thresholds")
    if len(tables["mechanism_goal_failures"]):
        out.add("mechanism_goal_map")
    return out
