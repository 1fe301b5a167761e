"""Every table of the report, computed from the tidy run tables of :mod:`study.analysis.tables`.

:func:`analyze` is the one place where the statistics of the other modules are applied to the study's data;
the report, the notebook and the tests read its :class:`Results`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from study.analysis import claims as cl
from study.analysis import hypotheses as hy
from study.analysis import oscillation as osc
from study.analysis import reachability as reach
from study.analysis import stats as st
from study.analysis.tables import StudyData, curve_array
from study.design import BASE_VARIANT

REPORT_SEED = 20200607
"""Seed of every bootstrap and Monte Carlo draw of the report (a fixed number makes it rebuild identically)."""
TAUS = np.linspace(0.0, 1.0, 101)


@dataclass
class Results:
    """The report's tables (each written to ``report/data/<name>.csv``) and what figures need besides."""

    variants: list[str]
    reps: int
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    profiles: dict[str, np.ndarray] = field(default_factory=dict)
    profile_cis: dict[str, np.ndarray] = field(default_factory=dict)
    event_windows: pd.DataFrame | None = None
    interval: int = 20


def evaluations_table(data: StudyData) -> pd.DataFrame:
    """Every evaluation of every usable run, with its binomial standard error and Wilson 95% interval."""
    ev = data.evals.copy()
    ev["binomial_se"] = np.sqrt(ev["success_rate"] * (1 - ev["success_rate"]) / ev["eval_episodes"])
    ev["wilson_low"], ev["wilson_high"] = reach.wilson_arrays(
        ev["success_rate"].to_numpy(float), ev["eval_episodes"].to_numpy(float)
    )
    return ev


def per_run_table(data: StudyData) -> pd.DataFrame:
    """One row per usable run: final success (last, last5), episodes to THRESHOLD, normalized AUC."""
    rows = []
    for v in data.variants:
        episodes, c = curve_array(data.evals, v)
        fs = st.final_scores(c)
        ett = st.episodes_to_threshold(episodes, c[:, 0, :])
        auc = st.normalized_auc(episodes, c[:, 0, :])
        for i, seed in enumerate(data.seeds(v)):
            rows.append(
                {
                    "variant": v,
                    "seed": seed,
                    "final_last": fs[i, 0],
                    "final_last5": fs[i, 1],
                    "episodes_to_threshold": ett[i],
                    "normalized_auc": auc[i],
                    "n_evaluations": len(episodes),
                    "last_episode": int(episodes[-1]),
                }
            )
    return pd.DataFrame(
        rows,
        columns=[
            "variant",
            "seed",
            "final_last",
            "final_last5",
            "episodes_to_threshold",
            "normalized_auc",
            "n_evaluations",
            "last_episode",
        ],
    )


def sample_efficiency(per_run: pd.DataFrame, interval: int, reps: int, rng: np.random.Generator) -> pd.DataFrame:
    """IQM over runs of episodes-to-threshold (a run that never reaches it counts as last episode +
    one interval: censored) and of the normalized AUC, with 95% intervals, and how many runs reached it."""
    values, reached = {}, {}
    for v, g in per_run.groupby("variant", sort=False):
        budget = float(g["last_episode"].max() + interval)
        ett = g["episodes_to_threshold"].fillna(budget).to_numpy(float)
        values[v] = np.stack([ett, g["normalized_auc"].to_numpy(float)], axis=1)
        reached[v] = int(g["episodes_to_threshold"].notna().sum())
    if not values:
        return pd.DataFrame(
            columns=["variant", "metric", "aggregate", "value", "ci_low", "ci_high", "n_runs", "n_reached"]
        )
    df = st.iqm_intervals(values, ("episodes_to_threshold", "normalized_auc"), reps, rng, "iqm")
    df = df.rename(columns={"metric": "_agg", "aggregate": "metric"}).rename(columns={"_agg": "aggregate"})
    df["n_reached"] = df["variant"].map(reached)
    return df[["variant", "metric", "aggregate", "value", "ci_low", "ci_high", "n_runs", "n_reached"]]


def across_runs_table(per_run: pd.DataFrame) -> pd.DataFrame:
    """Dispersion (IQR) and risk (CVaR of the worst TAIL of runs) of final success across runs."""
    rows = []
    for v, g in per_run.groupby("variant", sort=False):
        for measure, col in (("last", "final_last"), ("last5", "final_last5")):
            r = osc.across_runs(g[col].to_numpy(float))
            rows.append({"variant": v, "measure": measure, **r, "n_runs": len(g)})
    return pd.DataFrame(rows, columns=["variant", "measure", "iqr", "cvar_low", "worst", "n_runs"])


def bootstrap_coverage(n: int, rng: np.random.Generator, sims: int = 2000, reps: int = 1000) -> float:
    """Coverage of the nominal 95% percentile-bootstrap interval of a mean from ``n`` normal runs
    (simulated): how often the interval contains the true mean."""
    x = rng.standard_normal((sims, n))
    idx = rng.integers(0, n, size=(sims, reps, n))
    means = np.take_along_axis(np.broadcast_to(x[:, None, :], idx.shape), idx, axis=2).mean(axis=2)
    lo, hi = np.percentile(means, [2.5, 97.5], axis=1)
    return float(np.mean((lo <= 0) & (0 <= hi)))


def analyze(data: StudyData, reps: int, random_state: int = REPORT_SEED) -> Results:
    """Compute every table of the report from ``data`` with ``reps`` bootstrap repetitions."""
    rng = np.random.default_rng(random_state)
    res = Results(variants=data.variants, reps=reps)
    t = res.tables
    ev = evaluations_table(data)
    t["evaluations"] = ev
    curves, episodes = {}, {}
    for v in data.variants:
        episodes[v], curves[v] = curve_array(data.evals, v)
    intervals = [int(np.median(np.diff(e))) for e in episodes.values() if len(e) > 1]
    res.interval = intervals[0] if intervals else 20
    per_run = per_run_table(data)
    t["per_run"] = per_run
    t["final_performance"] = st.final_performance(curves, reps, rng) if curves else _empty_long()
    t["curves"] = (
        st.iqm_curves(curves, episodes, reps, rng)
        if curves
        else pd.DataFrame(columns=["variant", "episode", "iqm", "ci_low", "ci_high", "mean", "n_runs"])
    )
    t["sample_efficiency"] = sample_efficiency(per_run, res.interval, reps, rng)
    finals = {v: per_run.loc[per_run["variant"] == v, ["final_last5"]].to_numpy(float) for v in data.variants}
    res.profiles, res.profile_cis = st.performance_profiles(finals, TAUS, reps, rng) if finals else ({}, {})
    t["performance_profiles"] = pd.DataFrame(
        [
            {
                "variant": v,
                "tau": tau,
                "fraction": p[i],
                "ci_low": res.profile_cis[v][0][i],
                "ci_high": res.profile_cis[v][1][i],
            }
            for v, p in res.profiles.items()
            for i, tau in enumerate(TAUS)
        ],
        columns=["variant", "tau", "fraction", "ci_low", "ci_high"],
    )
    if BASE_VARIANT in finals:
        t["probability_of_improvement"] = st.probability_of_improvement(finals, BASE_VARIANT, reps, rng)
    else:
        t["probability_of_improvement"] = st.probability_of_improvement({}, BASE_VARIANT, reps, rng)
    o = osc.per_run(data.evals, rng) if len(data.evals) else _empty_osc()
    t["oscillation_per_run"] = o
    t["oscillation_aggregate"] = (
        osc.aggregate(o, reps, rng)
        if len(o)
        else pd.DataFrame(columns=["variant", "segment", "metric", "value", "ci_low", "ci_high", "n_runs"])
    )
    t["across_runs"] = across_runs_table(per_run)
    t["hypotheses"] = hy.evaluate_hypotheses(o, reps, rng)
    windows = hy.event_windows(data.evals, data.train) if len(data.evals) else hy.event_windows(ev.iloc[:0], data.train)
    res.event_windows = windows
    t["event_aligned"] = hy.event_effects(windows, res.interval, reps, rng)
    t["relabeling"] = hy.relabel_statistics(data.train)
    trends = cl.training_trends(data.train, data.evals)
    t["training_trends"] = trends
    rows = []
    core_evals = data.evals[data.evals["variant"] == BASE_VARIANT]
    n_test = int(core_evals["eval_episodes"].iloc[0]) if len(core_evals) else 0
    rows += cl.claim_final(per_run, t["final_performance"], data.design.seeds, n_test)
    rows += cl.claim_speed(per_run, t["curves"], data.design.seeds)
    rows += cl.claim_oscillation(o)
    rows += cl.claim_dynamics(trends, reps, rng)
    rows += cl.claim_causes(t["hypotheses"])
    t["claims"] = pd.DataFrame(rows, columns=list(cl.COLUMNS))
    return res


def _empty_long() -> pd.DataFrame:
    return pd.DataFrame(columns=["variant", "metric", "aggregate", "value", "ci_low", "ci_high", "n_runs"])


def _empty_osc() -> pd.DataFrame:
    cols = ["variant", "seed", "segment", "start_episode", "n_points", *osc.CURVE_METRICS, *osc.TEST_FIELDS, "flagged"]
    return pd.DataFrame(columns=cols)


def add_reachability(res: Results, goals: pd.DataFrame) -> None:
    """Add the reachability tables and claim 6 to ``res``."""
    summary = reach.summarize(goals)
    res.tables["reachability"] = summary
    res.tables["reachability_goals"] = goals
    claims = res.tables["claims"]
    res.tables["claims"] = pd.concat([claims, pd.DataFrame(cl.claim_reachability(summary))], ignore_index=True)


def fmt(x: float, digits: int = 2) -> str:
    """A number for the report, 'n/a' when not finite."""
    if not (isinstance(x, int | float | np.floating) and math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}f}" if abs(x) >= 0.5 * 10**-digits else f"{0.0:.{digits}f}"  # never '-0.00'
