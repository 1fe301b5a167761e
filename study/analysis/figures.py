"""Figures of the report. Each function takes computed tables and returns a Figure; nothing is computed here
beyond what drawing needs (means of already-selected rows for a line).

Colours are fixed per variant across every figure (:func:`variant_colors`); seeds within a variant are told
apart by line style and marker. :func:`save` writes PNG (for the Markdown) and PDF (for papers).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import seaborn as sns  # noqa: E402
from rliable import plot_utils  # noqa: E402

from study.design import VARIANTS  # noqa: E402

WIDTH = 10.0
"""Figure width in inches: the PNGs are rendered at page width of a code host (1500 px at 150 dpi)."""
DPI = 150
SEED_STYLES = ("-", "--", "-.", ":", (0, (3, 1, 1, 1, 1, 1)))
SEED_MARKERS = ("o", "s", "^", "D", "v")
VERDICT_COLORS = {"supported": "#1b7837", "not supported": "#b2182b", "inconclusive": "#777777"}

plt.rcParams.update(
    {
        "font.size": 11,
        "axes.titlesize": 12,
        "axes.labelsize": 11,
        "legend.fontsize": 10,
        "xtick.labelsize": 10,
        "ytick.labelsize": 10,
        "axes.spines.top": False,
        "axes.spines.right": False,
    }
)


def variant_colors(variants: Sequence[str] = VARIANTS) -> dict[str, tuple]:
    """One colour per variant, the same in every figure (colorblind palette in design order)."""
    palette = sns.color_palette("colorblind", n_colors=10)
    # blue, grey, green, vermillion, pink, tan: orange is left out, it is too close to vermillion and tan
    order = (0, 7, 2, 3, 4, 5, 8, 9, 6)
    base = {v: palette[order[i % len(order)]] for i, v in enumerate(VARIANTS)}
    extra = [v for v in variants if v not in base]
    more = sns.color_palette("dark", n_colors=max(1, len(extra)))
    return base | {v: more[i] for i, v in enumerate(extra)}


_MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")


def variant_marker(variant: str) -> str:
    """One marker per variant (design order), so that overlapping lines stay distinguishable in grey."""
    i = VARIANTS.index(variant) if variant in VARIANTS else len(VARIANTS)
    return _MARKERS[i % len(_MARKERS)]


def _no_data(ax, text: str) -> None:
    ax.text(0.5, 0.5, text, transform=ax.transAxes, ha="center", va="center", color="0.4", fontsize=11)


def save(fig: plt.Figure, figures_dir: Path, name: str) -> Path:
    """Write ``<name>.png`` and ``<name>.pdf``; return the PNG path. The PDF carries no creation date, so that
    rebuilding the report from the same runs writes the same bytes."""
    figures_dir.mkdir(parents=True, exist_ok=True)
    png = figures_dir / f"{name}.png"
    fig.savefig(png, dpi=DPI, bbox_inches="tight")
    fig.savefig(figures_dir / f"{name}.pdf", bbox_inches="tight", metadata={"CreationDate": None})
    plt.close(fig)
    return png


def curves(curve_df: pd.DataFrame, variants: Sequence[str], colors: Mapping, threshold: float) -> plt.Figure:
    """IQM success per evaluation with pointwise 95% intervals (rliable's sample-efficiency plot): the whole
    run on the left, the second half of training zoomed on the right (where the oscillations are)."""
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(WIDTH, 4.6), gridspec_kw={"width_ratios": [1.25, 1]})
    points, cis, frames = {}, {}, None
    for v in variants:
        c = curve_df[curve_df["variant"] == v].sort_values("episode")
        frames = c["episode"].to_numpy()
        points[v] = c["iqm"].to_numpy()
        lo, hi = c["ci_low"].to_numpy(), c["ci_high"].to_numpy()
        cis[v] = np.stack([np.where(np.isfinite(lo), lo, points[v]), np.where(np.isfinite(hi), hi, points[v])])
    half = frames >= frames[-1] / 2
    # the zoom is for the variants that learn: one that stays below 0.5 would stretch it back to [0, 1]
    learners = [v for v in variants if np.nanmax(points[v][half]) >= 0.5] or list(variants)
    for a, sel, shown in ((ax, slice(None), list(variants)), (zoom, half, learners)):
        plot_utils.plot_sample_efficiency_curve(
            frames[sel],
            {v: points[v][sel] for v in shown},
            {v: cis[v][:, sel] for v in shown},
            algorithms=shown,
            colors=dict(colors),
            xlabel="Training episode",
            ylabel="IQM success rate" if a is ax else "",
            ax=a,
            labelsize="large",
            ticklabelsize="medium",
            marker="o",
            linewidth=1.8,
        )
        for line, v in zip(a.get_lines(), shown, strict=False):  # one line per variant, in order
            line.set_marker(variant_marker(v))
            line.set_markersize(5)
        a.axhline(threshold, color="0.4", lw=0.8, ls=":", zorder=0)
    ax.set_ylim(-0.02, 1.04)
    low = min(float(np.nanmin(cis[v][0, half])) for v in learners)
    zoom.set_ylim(max(-0.02, low - 0.03), 1.02)
    left_out = [v for v in variants if v not in learners]
    note = f"\nnot shown (below 0.5 throughout): {', '.join(left_out)}" if left_out else ""
    zoom.set_title(f"from episode {frames[half][0]:g} (zoomed){note}", fontsize=10 if note else 11)
    n = curve_df.groupby("variant")["n_runs"].max()
    handles = [
        plt.Line2D(
            [],
            [],
            color=colors[v],
            marker=variant_marker(v),
            lw=1.8,
            label=f"{v} ({n[v]} run{'' if n[v] == 1 else 's'})",
        )
        for v in variants
    ]
    handles.append(plt.Line2D([], [], color="0.4", lw=0.8, ls=":", label=f"success {threshold:g}"))
    ax.legend(handles=handles, loc="lower right", frameon=False, fontsize=9.5)
    ax.set_title("whole run", fontsize=11)
    fig.suptitle(
        "Success rate over training: IQM over seeds, shaded pointwise 95% stratified-bootstrap CI", fontsize=12
    )
    fig.tight_layout()
    return fig


def final(final_df: pd.DataFrame, variants: Sequence[str], colors: Mapping, measure: str = "last5") -> plt.Figure:
    """IQM, mean, median and optimality gap of final success with 95% intervals (rliable's interval plot)."""
    names = {"iqm": "IQM", "mean": "Mean", "median": "Median", "optimality_gap": "Optimality gap"}
    points, cis = {}, {}
    for v in variants:
        d = final_df[(final_df["variant"] == v) & (final_df["metric"] == measure)].set_index("aggregate")
        d = d.loc[list(names)]
        points[v] = d["value"].to_numpy()
        lo = np.where(np.isfinite(d["ci_low"]), d["ci_low"], d["value"])
        hi = np.where(np.isfinite(d["ci_high"]), d["ci_high"], d["value"])
        cis[v] = np.stack([lo, hi])
    fig, axes = plot_utils.plot_interval_estimates(
        points,
        cis,
        metric_names=list(names.values()),
        algorithms=list(variants)[::-1],
        colors=dict(colors),
        subfigure_width=WIDTH / 4,
        row_height=max(0.55, 1.6 / len(variants)),
        xlabel="",
        xlabel_y_coordinate=-0.2,
        wspace=0.28,
    )
    height = fig.get_size_inches()[1]
    order = list(variants)[::-1]  # rliable draws algorithm i at y = i
    for j, ax in enumerate(np.atleast_1d(axes)):
        for i, v in enumerate(order):  # a marker in the variant's colour: a zero-width interval stays visible
            style = {"marker": variant_marker(v), "color": colors[v], "mec": "k", "mew": 0.6, "ms": 6}
            ax.plot(points[v][j], i, zorder=4, clip_on=False, **style)
        ax.title.set_fontsize(12)
        ax.tick_params(labelsize=10)
        lo = min(c[0, j] for c in cis.values())
        hi = max(c[1, j] for c in cis.values())
        pad = max(0.02, 0.1 * (hi - lo))
        ax.set_xlim(max(-0.01, lo - pad), min(1.01, hi + pad))
    np.atleast_1d(axes)[0].set_yticklabels(list(variants)[::-1], fontsize=11)
    label = "mean of the last five evaluations" if measure == "last5" else "last evaluation"
    ax_all = np.atleast_1d(axes)
    mid = (ax_all[0].get_position().x0 + ax_all[-1].get_position().x1) / 2  # centred over the panels
    title = f"Final success rate ({label}): point estimate and 95% CI over seeds"
    fig.suptitle(title, x=mid, y=1 + 0.4 / height, fontsize=12)
    fig.text(mid, -0.4 / height, "Success rate (optimality gap: 1 - mean of min(score, 1))", ha="center", fontsize=11)
    return fig


def seeds(evals_v: pd.DataFrame, osc_v: pd.DataFrame, variant: str, color, threshold: float, drop: float) -> plt.Figure:
    """Per-seed success curves of one variant, one panel per seed, with the binomial noise band.

    Around the curve: the Wilson 95% interval of each evaluation (n test episodes). After convergence
    (dotted line): the band p_bar +- 1.96 sqrt(p_bar(1-p_bar)/n) where 95% of evaluations would fall if the
    true rate were constant at the segment's mean. Triangles: drops of at least ``drop``.
    """
    seeds_ = list(dict.fromkeys(evals_v["seed"]))
    ncol = min(len(seeds_), 3) or 1
    nrow = int(np.ceil(len(seeds_) / ncol)) or 1
    fig, axes = plt.subplots(nrow, ncol, figsize=(WIDTH, 2.9 * nrow), sharex=True, sharey=True, squeeze=False)
    for ax in axes.flat[len(seeds_) :]:
        ax.set_visible(False)
    for i, (ax, seed) in enumerate(zip(axes.flat, seeds_, strict=False)):
        g = evals_v[evals_v["seed"] == seed].sort_values("episode")
        ep, x = g["episode"].to_numpy(), g["success_rate"].to_numpy(float)
        n = int(g["eval_episodes"].iloc[0])
        ax.fill_between(ep, g["wilson_low"], g["wilson_high"], color=color, alpha=0.2, lw=0)
        ax.plot(ep, x, color=color, ls=SEED_STYLES[i % 5], marker=SEED_MARKERS[i % 5], ms=3.5, lw=1.5)
        o = osc_v[(osc_v["seed"] == seed) & (osc_v["segment"] == "post")]
        title = f"seed {seed}" + ("" if (x >= threshold - 1e-9).any() else f": never reached {threshold:g}")
        if len(o) and np.isfinite(o["start_episode"].iloc[0]):
            r = o.iloc[0]
            start = r["start_episode"]
            ax.axvline(start, color="0.3", ls=":", lw=1)
            if np.isfinite(r["mean"]):
                pb = r["mean"]
                half = 1.96 * np.sqrt(pb * (1 - pb) / n)
                ax.fill_between(
                    [start, ep[-1]], [pb - half] * 2, [min(1, pb + half)] * 2, color="0.3", alpha=0.13, lw=0
                )
                ax.hlines(pb, start, ep[-1], color="0.3", lw=0.8)
                pv = r["p_value"]
                title += (": p < 0.001" if pv < 0.001 else f": p = {pv:.3f}") + (
                    " (beyond noise)" if r["flagged"] else ""
                )
        d = np.flatnonzero(np.diff(x) <= -drop + 1e-9) + 1
        ax.plot(ep[d], x[d], "v", color="#b2182b", ms=7, ls="none")
        ax.axhline(threshold, color="0.6", lw=0.6, ls="--", zorder=0)
        ax.set_title(title, fontsize=11)
        ax.set_ylim(-0.03, 1.05)
        if i % ncol == 0:
            ax.set_ylabel("Success rate")
        if i >= len(seeds_) - ncol:
            ax.set_xlabel("Training episode")
            ax.xaxis.set_tick_params(labelbottom=True)
    n = int(evals_v["eval_episodes"].iloc[0]) if len(evals_v) else 0
    fig.suptitle(
        f"{variant}: success rate per seed ({n} test episodes per evaluation; p: dispersion test against "
        "binomial noise)",
        fontsize=11.5,
    )
    handles = [
        plt.Rectangle((0, 0), 1, 1, color=color, alpha=0.25, label="95% binomial (Wilson) band of each evaluation"),
        plt.Rectangle((0, 0), 1, 1, color="0.3", alpha=0.2, label="95% band of a constant rate at the mean"),
        plt.Line2D([], [], color="0.3", ls=":", label=f"first evaluation >= {threshold:g}"),
        plt.Line2D([], [], color="#b2182b", marker="v", ls="none", ms=7, label=f"drop of >= {100 * drop:.0f} points"),
    ]
    fig.tight_layout(rect=(0, 0.07 / nrow, 1, 1))
    fig.legend(
        handles=handles, loc="lower center", ncol=2, frameon=False, fontsize=9.5, bbox_to_anchor=(0.5, -0.1 / nrow)
    )
    return fig


PROFILE_STYLES = ("-", "--", "-.", ":", (0, (5, 1)), (0, (3, 1, 1, 1)), (0, (1, 1)))


def profiles(profiles_: Mapping, cis: Mapping, taus: np.ndarray, colors: Mapping) -> plt.Figure:
    """rliable performance profiles (score distributions) of final success with 95% bands: the whole range on
    the left, zoomed on the right to where the learning variants' profiles fall (line styles tell apart
    variants whose profiles coincide)."""
    fig, (ax, zoom) = plt.subplots(1, 2, figsize=(WIDTH, 4.5), gridspec_kw={"width_ratios": [1, 1]})
    clean = {
        v: np.stack([np.where(np.isfinite(c[0]), c[0], profiles_[v]), np.where(np.isfinite(c[1]), c[1], profiles_[v])])
        for v, c in cis.items()
    }
    # the zoom starts a little before the first tau at which a variant that learns (profile 1 at tau 0.5)
    # loses a run
    learners = [v for v, p in profiles_.items() if p[np.searchsorted(taus, 0.5)] > 0]
    drops = [float(taus[np.argmax(profiles_[v] < 1)]) for v in learners if (profiles_[v] < 1).any()]
    lo = max(0.0, np.floor((min(drops, default=0.0) - 0.05) * 20) / 20)
    for a, sel in ((ax, slice(None)), (zoom, taus >= lo)):
        plot_utils.plot_performance_profiles(
            {v: p[sel] for v, p in profiles_.items()},
            taus[sel],
            performance_profile_cis={v: c[:, sel] for v, c in clean.items()},
            colors=dict(colors),
            xlabel=r"Final success rate $\tau$ (mean of the last five evaluations)" if a is ax else r"$\tau$ (zoomed)",
            ylabel=r"Fraction of runs with score > $\tau$" if a is ax else "",
            ax=a,
            labelsize="large",
            ticklabelsize="medium",
        )
        for line, style in zip(a.get_lines(), PROFILE_STYLES * 2, strict=False):
            line.set_linestyle(style)
            line.set_linewidth(2)
    ax.legend(frameon=False, loc="center left", fontsize=9.5)  # the empty middle: profiles sit at 0 and 1
    if zoom.get_legend() is not None:
        zoom.get_legend().remove()
    zoom.set_title(rf"$\tau \geq$ {lo:g}", fontsize=11)
    fig.suptitle("Score distributions over runs (performance profiles), shaded 95% CI", fontsize=12)
    fig.tight_layout()
    return fig


def improvement(poi: pd.DataFrame, colors: Mapping) -> plt.Figure:
    """Probability of improvement of each variant over the baseline with 95% intervals."""
    fig, ax = plt.subplots(figsize=(WIDTH, 0.55 * max(len(poi), 1) + 1.2))
    for i, (_, r) in enumerate(poi.iloc[::-1].iterrows()):
        lo = r["ci_low"] if np.isfinite(r["ci_low"]) else r["probability"]
        hi = r["ci_high"] if np.isfinite(r["ci_high"]) else r["probability"]
        ax.barh(i, max(hi - lo, 0.004), left=lo, height=0.6, color=colors[r["variant"]], alpha=0.75)
        ax.plot(r["probability"], i, "o", color=colors[r["variant"]], mec="k", ms=7, zorder=3)
    ax.axvline(0.5, color="0.4", ls="--", lw=1)
    ax.text(0.5, len(poi) - 0.45, "no difference", ha="center", va="bottom", fontsize=9, color="0.35")
    ax.set_yticks(range(len(poi)))
    ax.set_yticklabels([f"{v} > {b}" for v, b in zip(poi["variant"][::-1], poi["baseline"][::-1], strict=True)])
    ax.set_xlim(-0.02, 1.02)
    ax.set_ylim(-0.6, len(poi) - 0.1)
    ax.set_xlabel("P(a run of the variant has higher final success than a run of core), 95% CI")
    ax.set_title("Probability of improvement over core (final success, mean of the last five evaluations)")
    return fig


OSC_PANELS = {
    "short_term_risk": "Short-term risk\n(CVaR of drops)",
    "long_term_risk": "Long-term risk\n(CVaR of drawdown)",
    "dispersion_iqr": "Dispersion\n(IQR of differences)",
    "std": "Standard deviation",
    "n_drops": "Drops >= 10 points\n(count)",
    "noise_share": "Share of variance\nexplained by noise",
}


def oscillation(agg: pd.DataFrame, variants: Sequence[str], colors: Mapping, segment: str = "post") -> plt.Figure:
    """Oscillation metrics per variant (mean over runs, 95% interval), one panel per metric."""
    fig, axes = plt.subplots(1, len(OSC_PANELS), figsize=(WIDTH * 1.25, 0.42 * len(variants) + 1.6), sharey=True)
    a = agg[agg["segment"] == segment]
    for ax, (metric, title) in zip(axes, OSC_PANELS.items(), strict=True):
        for i, v in enumerate(variants[::-1]):
            r = a[(a["variant"] == v) & (a["metric"] == metric)]
            if r.empty or not np.isfinite(r["value"].iloc[0]):
                ax.text(0.5, i, "n/a", transform=ax.get_yaxis_transform(), ha="center", va="center", color="0.5")
                continue
            r = r.iloc[0]
            if np.isfinite(r["ci_low"]):
                ax.plot([r["ci_low"], r["ci_high"]], [i, i], color=colors[v], lw=5, alpha=0.6, solid_capstyle="butt")
            ax.plot(r["value"], i, "o", color=colors[v], mec="k", ms=6)
        ax.set_title(title, fontsize=10.5)
        ax.grid(True, axis="x", alpha=0.3)
        ax.tick_params(labelsize=9)
    axes[0].set_yticks(range(len(variants)))
    axes[0].set_yticklabels(list(variants)[::-1])
    label = "after each run first reaches 0.9" if segment == "post" else "over the whole curve"
    fig.suptitle(f"Oscillation metrics {label}: mean over runs, bar = 95% CI", fontsize=12)
    fig.tight_layout()
    return fig


def noise(per_run: pd.DataFrame, variants: Sequence[str], colors: Mapping) -> plt.Figure:
    """Observed standard deviation after convergence against the binomial noise floor, one point per run."""
    fig, ax = plt.subplots(figsize=(WIDTH * 0.75, 5.0))
    p = per_run[(per_run["segment"] == "post") & np.isfinite(per_run["observed_var"].astype(float))]
    xmax, ymax = 0.0, 0.0
    handles = []
    for v in variants:
        d = p[p["variant"] == v]
        if d.empty:
            continue
        xs, ys = np.sqrt(d["noise_var"].astype(float)), np.sqrt(d["observed_var"].astype(float))
        xmax, ymax = max(xmax, xs.max()), max(ymax, ys.max())
        flag = d["flagged"].to_numpy(bool)
        ax.scatter(xs[flag], ys[flag], color=colors[v], s=50, edgecolor="k", zorder=3)
        ax.scatter(xs[~flag], ys[~flag], facecolor="white", edgecolor=colors[v], s=50, lw=1.8, zorder=3)
        handles.append(plt.Line2D([], [], color=colors[v], marker="o", ls="none", ms=7, label=v))
    handles += [
        plt.Line2D([], [], color="0.3", marker="o", mec="k", ls="none", ms=7, label="filled: p < 0.05 (beyond noise)"),
        plt.Line2D([], [], color="0.3", marker="o", mfc="white", ls="none", ms=7, label="open: p >= 0.05"),
        plt.Line2D([], [], color="0.4", ls="--", label="observed = noise"),
    ]
    if p.empty:
        _no_data(ax, "no run has three evaluations after first reaching 0.9")
    xmax, ymax = (xmax * 1.25 or 0.1), (max(ymax, xmax) * 1.1 or 0.1)
    grid = np.linspace(0, xmax, 10)
    ax.plot(grid, grid, color="0.4", ls="--", lw=1)
    ax.set_xlim(0, xmax)
    ax.set_ylim(0, ymax)
    ax.set_xlabel(r"Binomial noise SD $\sqrt{\bar p(1-\bar p)/n}$ after convergence")
    ax.set_ylabel("Observed SD of success after convergence")
    ax.set_title("Is the oscillation more than evaluation noise? One point per run")
    ax.legend(handles=handles, frameon=False, fontsize=9, loc="upper left")
    return fig


HYPOTHESIS_METRICS = {
    "short_term_risk": "short-term risk",
    "long_term_risk": "long-term risk",
    "std": "standard deviation",
    "n_drops": "drops >= 10 points",
}


def hypotheses(hyp: pd.DataFrame) -> plt.Figure:
    """Difference variant - core of each oscillation metric with 95% CI, margin band, verdict colours."""
    metrics = list(dict.fromkeys(hyp["metric"]))
    keys = list(dict.fromkeys(hyp["hypothesis"]))
    fig, axes = plt.subplots(1, len(metrics), figsize=(WIDTH * 1.1, 0.55 * len(keys) + 1.6), sharey=True)
    for ax, m in zip(np.atleast_1d(axes), metrics, strict=True):
        d = hyp[hyp["metric"] == m]
        margin = float(d["margin"].iloc[0])
        ax.axvspan(-margin, margin, color="0.85", zorder=0)
        ax.axvline(0, color="0.3", lw=0.8)
        for i, k in enumerate(keys[::-1]):
            r = d[d["hypothesis"] == k].iloc[0]
            c = VERDICT_COLORS[r["verdict"]]
            if np.isfinite(r["ci_low"]):
                ax.plot([r["ci_low"], r["ci_high"]], [i, i], color=c, lw=5, alpha=0.7, solid_capstyle="butt")
            if np.isfinite(r["difference"]):
                ax.plot(r["difference"], i, "o", color=c, mec="k", ms=6)
            else:
                ax.text(0, i, "no converged runs", ha="center", va="center", color="0.4", fontsize=9)
        ax.set_ylim(-0.6, len(keys) - 0.4)
        title = HYPOTHESIS_METRICS.get(m, m.replace("_", " ")) + (" (primary)" if d["primary"].iloc[0] else "")
        ax.set_title(title, fontsize=10.5)
        ax.tick_params(labelsize=9)
        ax.xaxis.set_major_locator(plt.MaxNLocator(nbins=4))  # long tick labels must not run into each other
    labels = [f"{k}: {hyp.loc[hyp['hypothesis'] == k, 'variant'].iloc[0]} - core" for k in keys[::-1]]
    ax0 = np.atleast_1d(axes)[0]
    ax0.set_yticks(range(len(keys)))
    ax0.set_yticklabels(labels)
    handles = [plt.Line2D([], [], color=c, lw=5, label=v) for v, c in VERDICT_COLORS.items()]
    handles.append(plt.Rectangle((0, 0), 1, 1, color="0.85", label="equivalence margin"))
    fig.legend(handles=handles, loc="lower center", ncol=4, frameon=False, bbox_to_anchor=(0.5, -0.08))
    fig.suptitle("Hypotheses: difference of post-convergence means (variant - core), 95% CI", fontsize=12)
    fig.tight_layout()
    return fig


EVENT_TITLES = {
    "alpha": "Temperature alpha",
    "entropy": "Policy entropy",
    "critic_loss": "Critic loss",
    "mean_q": "Mean Q",
    "sample_age_mean": "Sampled entry age (episodes)",
    "relabel_goal_dist": "Relabeled-goal distance (m)",
}


def events(windows: pd.DataFrame, variant: str, interval: int, color) -> plt.Figure:
    """Event-aligned means (z-scored within run) of the diagnostics around drops vs evaluations without one."""
    diags = [d for d in EVENT_TITLES if d in set(windows["diagnostic"])]
    fig, axes = plt.subplots(2, 3, figsize=(WIDTH, 6.0), sharex=True, squeeze=False)
    w = windows[windows["variant"] == variant]
    n_drop = w.loc[w["is_drop"], ["seed", "eval_episode"]].drop_duplicates().shape[0]
    n_none = w.loc[~w["is_drop"], ["seed", "eval_episode"]].drop_duplicates().shape[0]
    if not diags or w.empty:
        plt.close(fig)
        fig, ax = plt.subplots(figsize=(WIDTH, 1.5))
        ax.axis("off")
        _no_data(ax, f"{variant}: no run has evaluations after first reaching 0.9, so there are no events to align on")
        return fig
    for ax, diag in zip(axes.flat, diags, strict=False):
        d = w[w["diagnostic"] == diag]
        for is_drop, c, label in (
            (True, "#b2182b", f"drop of >= 10 points ({n_drop})"),
            (False, color, f"no drop ({n_none})"),
        ):
            s = d[d["is_drop"] == is_drop].groupby("lag")["z"]
            m, se, k = s.mean(), s.std(ddof=1), s.count()
            if m.empty or not np.isfinite(m).any():
                continue
            half = 1.96 * (se / np.sqrt(k)).fillna(0)
            ax.plot(m.index, m.to_numpy(), color=c, lw=1.6, label=label)
            ax.fill_between(m.index, (m - half).to_numpy(), (m + half).to_numpy(), color=c, alpha=0.2, lw=0)
        ax.axvline(0, color="0.3", lw=0.8)
        ax.axvspan(-interval + 1, 0, color="0.9", zorder=0)
        ax.set_title(EVENT_TITLES[diag], fontsize=10.5)
        ax.tick_params(labelsize=9)
    for ax in axes.flat[len(diags) :]:
        ax.set_visible(False)
    for ax in axes[-1]:
        ax.set_xlabel("Episodes relative to the evaluation")
    for ax in axes[:, 0]:
        ax.set_ylabel("z (within run)")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=2, frameon=False, bbox_to_anchor=(0.5, -0.04))
    fig.suptitle(
        f"{variant}: training diagnostics around evaluations after convergence (mean, 95% band over events);\n"
        "grey: the training episodes that produced the evaluated policy",
        fontsize=11,
    )
    fig.tight_layout()
    return fig


TRAIN_PANELS = {
    "alpha": ("Temperature alpha", "log"),
    "entropy": ("Policy entropy estimate", "linear"),
    "critic_loss": ("Critic loss", "log"),
    "actor_loss": ("Actor (policy) loss", "linear"),
    "mean_q": ("Mean Q", "linear"),
    "sample_age_mean": ("Sampled entry age (episodes)", "linear"),
}


def training(train: pd.DataFrame, variants: Sequence[str], colors: Mapping, smooth: int = 10) -> plt.Figure:
    """Training diagnostics per variant: mean over seeds per episode, rolling mean over ``smooth`` episodes."""
    fig, axes = plt.subplots(2, 3, figsize=(WIDTH, 6.0), sharex=True)
    for ax, (col, (title, scale)) in zip(axes.flat, TRAIN_PANELS.items(), strict=True):
        for v in variants:
            d = train[train["variant"] == v]
            m = d.groupby("episode")[col].mean().rolling(smooth, min_periods=1).mean()
            if m.notna().any():
                ax.plot(m.index, m.to_numpy(), color=colors[v], lw=1.4, label=v)
        ax.set_title(title, fontsize=10.5)
        if scale == "log":
            ax.set_yscale("log")
        ax.tick_params(labelsize=9)
    for ax in axes[-1]:
        ax.set_xlabel("Training episode")
    handles, labels = axes.flat[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(variants), frameon=False, bbox_to_anchor=(0.5, -0.04))
    fig.suptitle(f"Training diagnostics: mean over seeds, rolling mean over {smooth} episodes", fontsize=12)
    fig.tight_layout()
    return fig


def reachability(goals: pd.DataFrame) -> plt.Figure:
    """Sampled goals (top view) reached or not by the scripted controller, stock env and paper slide."""
    fig, axes = plt.subplots(1, 2, figsize=(WIDTH, 4.4))
    for ax, (cfg, title) in zip(
        axes, (("stock", "stock FetchReach-v4"), ("paper_slide", "paper's slide [-0.2, 0.2, 0]")), strict=True
    ):
        g = goals[goals["config"] == cfg]
        ok = g["reached"].astype(bool)
        ax.scatter(
            g.loc[ok, "goal_x"], g.loc[ok, "goal_y"], s=6, color="#2166ac", alpha=0.5, label=f"reached ({ok.sum()})"
        )
        ax.scatter(
            g.loc[~ok, "goal_x"],
            g.loc[~ok, "goal_y"],
            s=18,
            color="#b2182b",
            marker="x",
            label=f"not reached ({(~ok).sum()})",
        )
        ax.set_title(title)
        ax.set_xlabel("goal x (m, world frame)")
        ax.set_aspect("equal", adjustable="datalim")
        ax.legend(frameon=False, loc="upper center", fontsize=9.5, ncol=2, bbox_to_anchor=(0.5, -0.16))
    axes[0].set_ylabel("goal y (m)")
    fig.suptitle("Reachability: a proportional controller on sampled goals (top view)", fontsize=12)
    fig.tight_layout()
    return fig


def rollout_strip(rows: Sequence[tuple[str, np.ndarray, Sequence[int], bool]], n_stills: int = 6) -> plt.Figure:
    """Stills of one test episode per row: ``(label, frames (t, H, W, 3) uint8, steps (t,), success)``.

    ``n_stills`` frames evenly spaced from the reset to the final step; the last still is framed green when
    the episode succeeded at its final step and red when it failed.
    """
    fig, axes = plt.subplots(len(rows), n_stills, figsize=(WIDTH, 1.9 * len(rows) + 0.4), squeeze=False)
    for r, (label, frames, steps, success) in enumerate(rows):
        picks = np.unique(np.linspace(0, len(frames) - 1, n_stills).round().astype(int))
        for c, ax in enumerate(axes[r]):
            ax.set_xticks([])
            ax.set_yticks([])
            if c >= len(picks):
                ax.axis("off")
                continue
            ax.imshow(frames[picks[c]])
            ax.set_title(f"step {steps[picks[c]]}", fontsize=9)
            last = c == len(picks) - 1
            for side in ax.spines.values():
                side.set_visible(last)
                side.set_linewidth(4)
                side.set_edgecolor(VERDICT_COLORS["supported" if success else "not supported"])
        axes[r][0].set_ylabel(label, fontsize=9, rotation=0, ha="right", va="center", labelpad=8)
    fig.tight_layout()
    return fig
