"""The figures of the mechanism section (:mod:`study.analysis.mechanism`): each drawn only when its table has data.

- ``mechanism_predictors``: one small panel per predictor with data, the short-term risk against it: every run a
  point, the arms of the primary family (:func:`named_arms`) in their colours over the other variants in grey, and
  the variants' medians where a table gives them (:data:`MEDIANS_TABLE`);
- ``mechanism_doses``: one panel per dose family with runs, the mean short-term risk with its 95% interval against
  the family's own factor, each dose a variant in its own colour (named in the panel's legend);
- ``mechanism_thresholds``: the short-term risk at each success threshold per variant, "any step" beside: the
  primary family's arms in their colours, the other variants in grey;
- ``mechanism_goal_map``: where the goals lost at drops lie, the test goals' positions (x-y and x-z, relative to
  the gripper's initial position) coloured by the share of their run's drops at which they were lost.

A panel names at most the few variants its question names (the primary family's arms, a dose family's doses) in
colour, no two alike (:func:`study.analysis.plotkit.panel_colors`); the others are context in grey.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd

from study.analysis import mechanism as mech
from study.analysis.plotkit import (
    CONTEXT_COLOR,
    WIDTH,
    figure,
    log_ticks,
    outside_legend,
    panel_colors,
    save,
    small_multiples,
    style,
)

RISK_LABEL = "short-term risk, common window"


PREDICTOR_UNITS = {
    "late policy entropy": "nats",
    "behaviour entropy": "nats",
    "boundary-data share": "fraction",
    "sampled age": "episodes",
    mech.MARGIN_PREDICTOR: "cm",
}


MEDIANS_TABLE = "mechanism_predictor_medians"
"""The table of the variants' medians the predictors figure draws when the analysis provides it: one row per
(variant, predictor) with ``value`` (the median of the predictor over the variant's runs) and ``short_term_risk``
(the median risk). The figure computes no median itself."""
LOG_SPAN = 4.0
"""A dose family whose doses are all positive and span at least this factor is drawn on a log axis."""


def named_arms(tables: Mapping[str, pd.DataFrame], base: str) -> list[str]:
    """The variants the mechanism's question names: the variants and baselines of the primary family's contrasts
    (the ``primary`` table's ``contrast`` rows, in order), or ``base`` alone when there is none."""
    prim = tables.get("primary")
    out: list[str] = []
    if prim is not None and len(prim) and {"test", "variant", "baseline"} <= set(prim.columns):
        for _, r in prim[prim["test"] == "contrast"].iterrows():
            out += [str(r["baseline"]), str(r["variant"])]
    out = list(dict.fromkeys([base, *out])) if out else [base]
    return out


def arm_colors(variants: Sequence[str], colors: Mapping[str, str], named: Sequence[str], base: str) -> dict[str, str]:
    """The colour of each of ``variants`` in a panel of the named arms: ``base`` near black, the other ``named``
    their fixed colours (no two alike), every other variant grey."""
    order = [v for v in named if v in variants] + [v for v in variants if v not in named]
    return panel_colors(order, colors, named=[v for v in named if v in variants], base=base)


def _arm_handles(named: Sequence[str], pc: Mapping[str, str], context: bool) -> list[Any]:
    handles: list[Any] = [plt.Line2D([], [], color=pc[v], marker="o", ls="none", ms=7, mec="k", label=v) for v in named]
    if context:
        handles.append(plt.Line2D([], [], color=CONTEXT_COLOR, marker="o", ls="none", ms=6, label="the other variants"))
    return handles


def fig_predictors(
    runs: pd.DataFrame,
    names: Sequence[str],
    colors: Mapping[str, str],
    named: Sequence[str] = (),
    base: str = "core",
    medians: pd.DataFrame | None = None,
) -> plt.Figure:
    """One panel per predictor of ``names`` (columns of ``runs``, the ``mechanism_predictor_runs`` table): every
    run a point, the ``named`` arms in their colours over the other variants in grey; with ``medians``
    (:data:`MEDIANS_TABLE`) each variant's median as a larger marker. One legend below the panels."""
    n = len(names)
    ncols = min(3, n)
    fig, axes = small_multiples(n, ncols, 3.1, WIDTH, 1.4)
    variants = list(dict.fromkeys(runs["variant"]))
    pc = arm_colors(variants, colors, named, base)
    shown_named = [v for v in named if v in variants]
    for k, (ax, name) in enumerate(zip(axes, names, strict=False)):
        d = runs[np.isfinite(runs[name].to_numpy(float)) & np.isfinite(runs["short_term_risk"].to_numpy(float))]
        for v, g in d.groupby("variant", sort=False):
            arm = v in shown_named
            ax.scatter(
                g[name],
                g["short_term_risk"],
                color=pc.get(v, CONTEXT_COLOR),
                alpha=0.85 if arm else 0.5,
                s=26 if arm else 14,
                lw=0.5 if arm else 0,
                edgecolor="k" if arm else "none",
                zorder=3 if arm else 2,
                label=v if arm else "_",
            )
        if medians is not None and len(medians):
            m = medians[medians["predictor"] == name]
            for _, r in m.iterrows():
                v = str(r["variant"])
                arm = v in shown_named
                ax.scatter(
                    r["value"],
                    r["short_term_risk"],
                    color=pc.get(v, CONTEXT_COLOR),
                    marker="D",
                    s=60 if arm else 30,
                    edgecolor="k",
                    zorder=4 if arm else 2,
                )
        ax.set_xlabel(f"{name} ({PREDICTOR_UNITS.get(name, '-')})")
        ax.set_ylabel(RISK_LABEL if k % ncols == 0 else "")
    medians_note = ", the variants' medians (diamonds)" if medians is not None and len(medians) else ""
    fig.suptitle(f"Predictors of the short-term risk: every run{medians_note}; the primary family's arms in colour")
    outside_legend(fig, _arm_handles(shown_named, pc, len(variants) > len(shown_named)), ncol=5, fontsize=9.5)
    return fig


def dose_scale(doses: np.ndarray) -> str:
    """``"log"`` when every dose is positive and they span at least :data:`LOG_SPAN`, else ``"linear"``."""
    x = doses[np.isfinite(doses)]
    return "log" if len(x) and (x > 0).all() and x.max() / x.min() >= LOG_SPAN else "linear"


def fig_doses(doses: pd.DataFrame, families: Sequence[str], colors: Mapping[str, str] | None = None) -> plt.Figure:
    """One panel per family: the mean short-term risk (95% interval) against the family's own dose, each dose
    its variant's colour (``colors``; no two alike in a panel), named in the legend below the panel (no labels
    at the points, which would run into each other where the doses are close)."""
    colors = colors or {}
    fig = figure(WIDTH, 5.2)
    axes = fig.subplots(1, len(families), squeeze=False)[0]
    for k, (ax, fam) in enumerate(zip(axes, families, strict=True)):
        d = doses[(doses["family"] == fam) & np.isfinite(doses["value"].to_numpy(float))].sort_values("dose")
        x, y = d["dose"].to_numpy(float), d["value"].to_numpy(float)
        lo = np.where(np.isfinite(d["ci_low"]), d["ci_low"], y)
        hi = np.where(np.isfinite(d["ci_high"]), d["ci_high"], y)
        ax.plot(x, y, "-", color=CONTEXT_COLOR, lw=1.3, zorder=1)
        pc = panel_colors(list(d["variant"]), colors)
        for xi, yi, low, high, v in zip(x, y, lo, hi, d["variant"], strict=True):
            c = pc[v]
            ax.errorbar(
                [xi],
                [yi],
                yerr=[[abs(yi - low)], [abs(high - yi)]],
                fmt="o",
                color=c,
                mec="k",
                capsize=4,
                ms=7,
                label=v,
            )
        if dose_scale(x) == "log":
            ax.set_xscale("log")
            log_ticks(ax.xaxis, x)
        ax.set_xlabel(fam)
        ax.set_ylabel(RISK_LABEL if k == 0 else "")
        ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), frameon=False, fontsize=9, handletextpad=0.3)
    fig.suptitle("Dose-responses against their own factor: mean over runs with 95% CI")
    return fig


def fig_thresholds(
    thr: pd.DataFrame,
    variants: Sequence[str],
    colors: Mapping[str, str],
    named: Sequence[str] = (),
    base: str = "core",
) -> plt.Figure:
    """The short-term risk at every final-distance threshold per variant (lines) and at any step (open marker):
    the ``named`` arms (the primary family's) in their colours, over the other variants in grey."""
    fig = figure(WIDTH * 0.85, 4.6)
    ax = fig.subplots()
    have = [v for v in variants if v in set(thr["variant"])]
    pc = arm_colors(have, colors, named, base)
    shown_named = [v for v in named if v in have]
    for v in [x for x in have if x not in shown_named] + shown_named:  # the arms on top
        d = thr[(thr["variant"] == v) & (thr["criterion"] == mech.FINAL)].sort_values("threshold_cm")
        if d.empty:
            continue
        arm = v in shown_named
        c = pc[v]
        ax.plot(
            d["threshold_cm"],
            d["short_term_risk"],
            "o-",
            color=c,
            label=v if arm else "_",
            lw=1.8 if arm else 0.9,
            ms=5 if arm else 3,
            zorder=3 if arm else 2,
        )
        a = thr[(thr["variant"] == v) & (thr["criterion"] == mech.ANY_STEP)]
        ax.scatter(
            a["threshold_cm"] + 0.15,
            a["short_term_risk"],
            facecolor="none",
            edgecolor=c,
            s=40 if arm else 20,
            zorder=3 if arm else 2,
        )
    ax.axvline(mech.SUCCESS_M * 100, color="0.6", ls=":", lw=1)
    ax.set_xlabel("success threshold on the final distance (cm)")
    ax.set_ylabel(RISK_LABEL)
    handles, _ = ax.get_legend_handles_labels()
    if len(have) > len(shown_named):
        handles.append(plt.Line2D([], [], color=CONTEXT_COLOR, marker="o", ms=3, lw=0.9, label="the other variants"))
    handles.append(
        plt.Line2D(
            [], [], color="0.3", marker="o", mfc="none", ls="none", ms=7, label="open: success at any step (5 cm)"
        )
    )
    ax.legend(handles=handles, fontsize=9, frameon=False, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    ax.set_title("Short-term risk by success threshold: the primary family's arms in colour", fontsize=10.5)
    return fig


def fig_goal_map(goals: pd.DataFrame, variant: str) -> plt.Figure:
    """The test goals of ``variant``'s runs with drops, coloured by the share of the run's drops that lost them."""
    d = goals[goals["variant"] == variant]
    share = (d["n_lost"] / d["n_drops"]).to_numpy(float)
    fig = figure(WIDTH, 4.4)
    axes = fig.subplots(1, 2)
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
    named = named_arms(tables, base)
    if names:
        yield "mechanism_predictors", fig_predictors(runs, names, colors, named, base, tables.get(MEDIANS_TABLE))
    doses = tables["mechanism_doses"]
    fams = [
        f
        for f in dict.fromkeys(doses["family"])
        if np.isfinite(doses.loc[doses["family"] == f, "value"].to_numpy(float)).any()
    ]
    if fams:
        yield "mechanism_doses", fig_doses(doses, fams, colors)
    thr = tables["mechanism_thresholds"]
    if len(thr):
        yield "mechanism_thresholds", fig_thresholds(thr, variants, colors, named, base)
    gf = tables["mechanism_goal_failures"]
    v = goal_map_variant(gf, base)
    if v is not None:
        yield "mechanism_goal_map", fig_goal_map(gf, v)


FIGURE_FILES = ("mechanism_predictors", "mechanism_doses", "mechanism_thresholds", "mechanism_goal_map")
"""The files :func:`build` may draw."""


def make_figures(
    tables: Mapping[str, pd.DataFrame],
    variants: Sequence[str],
    colors: Mapping[str, str],
    figdir: Path,
    base: str,
) -> list[Path]:
    """The section's figures alone (PNG + PDF) under ``figdir``; returns the PNG paths."""
    with style():
        return [save(fig, figdir, name) for name, fig in build(tables, variants, colors, base)]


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
