"""The report's Markdown tables as data: each view is the columns (header and cell) of one table of the results,
and :func:`render` is the one function that turns a table into Markdown.

The template renders a view with the ``table`` filter, ``{{ t.claims | table("claims") }}``: the rows of the
DataFrame that the view's ``rows`` keeps, one cell per column. A cell is a column name (its value as text) or a
function of the row (a :class:`pandas.Series`) that formats it. A new report table of an existing result is one
entry in :data:`VIEWS` and one line in the template; tables whose rows are not rows of one result (one row per
variant gathered from several tables, groups) are built in :mod:`study.analysis.sections` and
:mod:`study.analysis.appendix` and rendered by :func:`render` too.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import pandas as pd

from study.analysis import comparisons as cmp
from study.analysis.markdown import ci, fmt, md_table, pct, pvalue, signed, signed_ci
from study.analysis.stats import THRESHOLD

Cell = str | Callable[[pd.Series], object]


@dataclass(frozen=True)
class Col:
    """One column of a view: its header and its cell (a column name, or a function of the row)."""

    header: str
    cell: Cell

    def value(self, row: pd.Series) -> object:
        return row[self.cell] if isinstance(self.cell, str) else self.cell(row)


@dataclass(frozen=True)
class View:
    """A report table: its columns and which rows of the result it shows (all by default)."""

    columns: tuple[Col, ...]
    rows: Callable[[pd.DataFrame], pd.DataFrame] | None = None


def render(df: pd.DataFrame, view: View | Sequence[Col], **params: object) -> str:
    """The Markdown of ``df`` through ``view`` (or a list of columns): one line per row it keeps. Headers are
    formatted with ``params`` when given (``"{dose_label}"``)."""
    v = view if isinstance(view, View) else View(tuple(view))
    rows = v.rows(df) if v.rows is not None else df
    header = [c.header.format(**params) if params else c.header for c in v.columns]
    return md_table(header, [[c.value(r) for c in v.columns] for _, r in rows.iterrows()])


def render_rows(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A table whose cells are already worded (``rows``: one sequence of cells per row, in ``header``'s order),
    through :func:`render`: every Markdown table of the report comes from that one function."""
    df = pd.DataFrame([list(r) for r in rows], columns=range(len(header)), dtype=object)
    return render(df, [Col(h, lambda r, i=i: r[i]) for i, h in enumerate(header)])


def table(df: pd.DataFrame, name: str, **params: object) -> str:
    """The ``table`` filter of the template: ``df`` through the view ``name`` of :data:`VIEWS`."""
    if name not in VIEWS:
        raise KeyError(f"no view {name!r} in study/analysis/views.py VIEWS: add it (known: {sorted(VIEWS)})")
    return render(df, VIEWS[name], **params)


def _runs(a: str, b: str) -> Callable[[pd.Series], str]:
    return lambda r: f"{r[a]} vs {r[b]}"


def _pair(r: pd.Series) -> str:
    return f"`{r['variant']}` vs `{r['baseline']}`"


def _dispersion_cells(r: pd.Series, i: int) -> str:
    """Cell ``i`` (from the third) of the dispersion table; a run without a test says why, then 'n/a'."""
    if not math.isfinite(r["p_value"]):
        if i > 0:
            return "n/a"
        return (
            "never reached 0.9" if not math.isfinite(r["converged_at"]) else f"reached 0.9 at {r['converged_at']:.0f}"
        )
    return (
        f"{r['converged_at']:.0f}",
        f"{r['mean']:.3f}",
        f"{r['min']:.2f} - {r['max']:.2f}",
        f"{r['drop_rate']:.2f}",
        f"{100 * r['excess_sd']:.1f}",
        pvalue(r["p_value"]),
        "**yes**" if r["flagged"] else ("no (small)" if r["significant"] else "no"),
    )[i]


def _dispersion(header: str, i: int) -> Col:
    return Col(header, lambda r: _dispersion_cells(r, i))


SEGMENT_LABELS = {
    "window": "common window",
    "window_all": "common window, every run",
    "post": "from the first >= 0.9",
}


def _primary_test(r: pd.Series) -> str:
    if r["test"] == "interaction":
        return f"interaction: {r['label']}"
    return f"`{r['variant']}` - `{r['baseline']}`"


def _screen_p(r: pd.Series) -> str:
    """The screen's BH-adjusted p-value with the raw one beside it; core is the baseline."""
    if not r["verdict"]:
        return "(baseline)"
    if not math.isfinite(float(r["p_two_sided"])):
        return "n/a"
    return f"{pvalue(r['p_adjusted'])} ({pvalue(r['p_two_sided'])})"


VIEWS: dict[str, View] = {
    "primary": View(
        (
            Col("test", _primary_test),
            Col("runs", "runs"),
            Col("difference [95% CI]", lambda r: signed_ci(r["difference"], r["ci_low"], r["ci_high"])),
            Col("p (two-sided)", lambda r: pvalue(r["p_two_sided"])),
            Col("smallest p possible", lambda r: pvalue(r["p_min"])),
            Col("p (corrected)", lambda r: pvalue(r["p_adjusted"])),
            Col("p (TOST, ±margin)", lambda r: pvalue(r["p_tost"])),
            Col("p (TOST, corrected)", lambda r: pvalue(r["p_tost_adjusted"])),
            Col("verdict", lambda r: f"**{r['verdict']}**" + (" (post hoc)" if r["post_hoc"] else "")),
        )
    ),
    "primary_short": View(
        (
            Col("test", _primary_test),
            Col("runs", "runs"),
            Col("difference [95% CI]", lambda r: signed_ci(r["difference"], r["ci_low"], r["ci_high"])),
            Col("p, Holm-adjusted", lambda r: pvalue(r["p_adjusted"])),
            Col("verdict", lambda r: f"**{r['verdict']}**" + (" (post hoc)" if r["post_hoc"] else "")),
        )
    ),
    "screen_short": View(
        (
            Col("variant", lambda r: f"`{r['variant']}`"),
            Col("short-term risk [95% CI]", lambda r: ci(r["value"], r["ci_low"], r["ci_high"], 3)),
            Col("runs", lambda r: str(int(r["n_runs"])) if math.isfinite(float(r["n_runs"])) else "0"),
            Col("vs core: p BH-adjusted (raw)", _screen_p),
            Col("verdict", lambda r: r["verdict"] if r["verdict"] else "(baseline)"),
        )
    ),
    "claims": View(
        (
            Col("claim", "claim"),
            Col("the paper says", "text"),
            Col("measured", "measured"),
            Col("verdict", lambda r: f"**{r['verdict']}**"),
            Col("rule", "rule"),
        )
    ),
    "probability_of_improvement": View(
        (
            Col("variant", "variant"),
            Col("P(variant > core) [95% CI]", lambda r: ci(r["probability"], r["ci_low"], r["ci_high"])),
            Col("runs", _runs("n_runs", "n_runs_baseline")),
        )
    ),
    "dispersion": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            _dispersion("first >= 0.9 at episode", 0),
            _dispersion("window mean", 1),
            _dispersion("range", 2),
            _dispersion("drops per interval", 3),
            _dispersion("excess SD (points)", 4),
            _dispersion("p (constant success)", 5),
            _dispersion("beyond noise", 6),
        ),
        rows=lambda o: o[o["segment"] == "window"],
    ),
    "fresh_goals_summary": View(
        (
            Col("variant", "variant"),
            Col("runs", lambda r: str(r["n_runs"])),
            Col("mean gap (fixed - fresh)", lambda r: signed(r["mean_gap"], 3)),
            Col("RMS gap", lambda r: fmt(r["rms_gap"], 3)),
            Col("RMS binomial SE of the fixed goals", lambda r: fmt(r["rms_binomial_se"], 3)),
            Col("largest gap", lambda r: fmt(r["max_abs_gap"], 3)),
            Col("runs beyond (p < 0.05)", lambda r: str(r["n_beyond"])),
        )
    ),
    "fresh_goals": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            Col("fixed goals", lambda r: f"{r['fixed_success_rate']:.2f} of {r['fixed_episodes']}"),
            Col("fresh goals", lambda r: f"{r['fresh_success_rate']:.3f} of {r['fresh_episodes']}"),
            Col("gap", lambda r: signed(r["gap"], 3)),
            Col("binomial SE", lambda r: fmt(r["binomial_se"], 3)),
            Col("p", lambda r: pvalue(r["p_value"])),
        )
    ),
    "across_runs": View(
        (
            Col("variant", "variant"),
            Col("final measure", "measure"),
            Col("IQR across runs", lambda r: fmt(r["iqr"])),
            Col("CVaR (worst runs)", lambda r: fmt(r["cvar_low"])),
            Col("runs", lambda r: str(r["n_runs"])),
        )
    ),
    "manipulation_checks": View(
        (
            Col("H", "hypothesis"),
            Col("comparison", _pair),
            Col("diagnostic", lambda r: cmp.DIAGNOSTIC_NAMES.get(r["diagnostic"], r["diagnostic"])),
            Col("must", lambda r: "move" if r["role"] == "moved" else "stay"),
            Col("variant", lambda r: f"{r['variant_mean']:.4g}"),
            Col("baseline", lambda r: f"{r['baseline_mean']:.4g}"),
            Col("baseline's per-seed range", lambda r: f"{r['baseline_min']:.4g} to {r['baseline_max']:.4g}"),
            Col(
                "tolerance",
                lambda r: f"{r['tolerance']:g}" if r["role"] == "held" and math.isfinite(r["tolerance"]) else "-",
            ),
            Col("difference [95% CI]", lambda r: signed_ci(r["difference"], r["ci_low"], r["ci_high"], 4)),
            Col("passes", lambda r: ("yes" if r["passes"] else "**no**") + (" (weak check)" if r["note"] else "")),
        )
    ),
    "margin_correlations": View(
        (
            Col("scope", "scope"),
            Col("risk over", lambda r: SEGMENT_LABELS.get(r["risk"], r["risk"])),
            Col("n", lambda r: str(int(r["n"]))),
            Col("Spearman rho", lambda r: fmt(r["rho"], 2)),
            Col("p", lambda r: pvalue(r["p_value"])),
            Col("method", "method"),
        )
    ),
    "margin_drops": View(
        (
            Col("evaluation relative to the drop", lambda r: f"{int(r['lag']):+d}"),
            Col("drops", lambda r: str(int(r["n_drops"]))),
            Col("mean final distance (cm)", lambda r: fmt(r["mean_distance_cm"], 2)),
            Col("mean success", lambda r: pct(r["mean_success_rate"])),
        )
    ),
    "dose_response_aggregate": View(
        (
            Col("variant", "variant"),
            Col("{dose_label}", lambda r: f"{r['dose']:g}"),
            Col("mean sampled age (episodes)", lambda r: fmt(r["sample_age_mean"], 1)),
            Col("short-term risk [95% CI]", lambda r: ci(r["value"], r["ci_low"], r["ci_high"], 3)),
            Col("runs", lambda r: str(r["n_runs"])),
        )
    ),
    "event_aligned": View(
        (
            Col("variant", "variant"),
            Col("diagnostic", "diagnostic"),
            Col("events: drop / no drop", lambda r: f"{r['n_drop']} / {r['n_no_drop']} ({r['n_runs']} runs)"),
            Col("mean before drops", lambda r: fmt(r["drop_value"], 4)),
            Col("mean otherwise", lambda r: fmt(r["no_drop_value"], 4)),
            Col(
                "difference in z [95% CI, runs resampled]",
                lambda r: signed_ci(r["difference_z"], r["ci_low"], r["ci_high"], 2),
            ),
        ),
        rows=lambda ea: ea[ea["n_drop"] > 0],
    ),
    "implementations": View(
        (
            Col("comparison", _pair),
            Col("metric", "metric"),
            Col("sb3_core", lambda r: fmt(r["variant_mean"], 3)),
            Col("ours", lambda r: fmt(r["baseline_mean"], 3)),
            Col("difference [95% CI]", lambda r: signed_ci(r["difference"], r["ci_low"], r["ci_high"])),
            Col("p (two-sided)", lambda r: pvalue(r["p_two_sided"])),
            Col("runs", _runs("n_runs", "n_runs_baseline")),
        )
    ),
    "per_run": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            Col("final (last)", lambda r: fmt(r["final_last"])),
            Col("final (last five)", lambda r: fmt(r["final_last5"])),
            Col(f"episodes to {THRESHOLD:g}", lambda r: fmt(r["episodes_to_threshold"], 0)),
            Col("normalized AUC", lambda r: fmt(r["normalized_auc"])),
        )
    ),
    "oscillation_per_run": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            Col("segment", lambda r: SEGMENT_LABELS[r["segment"]]),
            Col("episodes", lambda r: f"{fmt(r['start_episode'], 0)}-{fmt(r['end_episode'], 0)}"),
            Col("evaluations", lambda r: str(int(r["n_points"]))),
            Col("short-term risk", lambda r: fmt(r["short_term_risk"], 3)),
            Col("drops per interval", lambda r: fmt(r["drop_rate"], 2)),
            Col("long-term risk", lambda r: fmt(r["long_term_risk"], 3)),
            Col("std", lambda r: fmt(r["std"], 3)),
            Col("dispersion (IQR, secondary)", lambda r: fmt(r["dispersion_iqr"], 3)),
        ),
        rows=lambda o: o[o["segment"].isin(["window", "post"])],
    ),
    "rollouts": View(
        (
            Col("policy", lambda r: f"`{r['variant']}` seed {r['seed']}"),
            Col(
                "success on the test goals (played)",
                lambda r: (
                    f"{r['success_rate']:.2f} of {r['test_episodes']} "
                    f"(mean final distance {r['mean_final_distance']:.3f} m)"
                ),
            ),
            Col(
                "last evaluation (evals.csv)",
                lambda r: f"{r['last_eval_success_rate']:.2f} at episode {r['last_eval_episode']}",
            ),
            Col("reproduced", lambda r: "yes" if r["reproduced"] else "**no**"),
            Col(
                "GIF",
                lambda r: (
                    f"[figures/{r['gif']}](figures/{r['gif']})" if r["gif"] else f"not rendered ({r['render_error']})"
                ),
            ),
        )
    ),
    "reachability": View(
        (
            Col("env", "config"),
            Col("goals reached", lambda r: f"{r['n_reached']}/{r['n_goals']}"),
            Col("fraction [95% CI]", lambda r: ci(r["fraction"], r["ci_low"], r["ci_high"], 3)),
            Col("median steps", lambda r: fmt(r["median_steps"], 0)),
            Col(
                "robot base after reset (m)",
                lambda r: f"({fmt(r['base_x'], 3)}, {fmt(r['base_y'], 3)}, {fmt(r['base_z'], 3)})",
            ),
            Col("goal to base (m)", lambda r: fmt(r["goal_to_base"], 2)),
        ),
        rows=lambda s: s[[bool(int(n)) for n in s["n_goals"]]],
    ),
    "runs": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            Col("wall time (s)", lambda r: f"{r['wall_s']:.0f}" if r["wall_s"] is not None else "n/a"),
            Col("device", lambda r: str(r["device"])),
            Col("config hash", lambda r: str(r["config_hash"])),
            Col("commit", lambda r: str(r["commit"])[:12]),
        )
    ),
    "missing_runs": View(
        (
            Col("variant", "variant"),
            Col("seed", lambda r: str(r["seed"])),
            Col("status", "status"),
            Col("reasons", "reasons"),
        )
    ),
    "variants": View((Col("variant", lambda r: f"`{r['variant']}`"), Col("what it changes", "description"))),
    "data_dictionary": View(
        (Col("column", lambda r: f"`{r['column']}`"), Col("unit", "unit"), Col("meaning", "meaning"))
    ),
}
"""Every view by name (the template's ``table`` filter)."""
