"""Every table of the report, computed from the tidy run tables of :mod:`study.analysis.load` and the stage
outputs.

:func:`analyze` is the one place where the statistics of the other modules are applied to the study's data; the
report, the notebook and the tests read its :class:`Results`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pandas as pd

from study import schema
from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import compute, margin, mechanism, noise, previous
from study.analysis import events as ev_mod
from study.analysis import implementation as impl
from study.analysis import oscillation as osc
from study.analysis import reachability as reach
from study.analysis import stats as st
from study.analysis.load import StageData, StudyData, curve_array, run_curves
from study.analysis.tablespec import columns
from study.design import BASE_VARIANT

REPORT_SEED = 20200607
"""Root seed of every bootstrap and Monte Carlo draw of the report: each table draws from its own stream, seeded by
this number and the table's name, and each of its rows (variant, comparison, run) from a child of it
(:class:`study.analysis.stats.TableSeed`), so a cited row does not move when runs of other variants are added."""
TAUS = np.linspace(0.0, 1.0, 101)
LATE_COLUMNS = schema.TRAIN.role("late")
"""The train.csv diagnostics averaged over the last episodes of every run (manipulation checks, late levels):
the ``late`` role of :mod:`study.schema` (read there at each analysis)."""
TRAIN_PANELS = schema.TRAIN.role("train_panel")
"""The panels of the training-diagnostics figure: the ``train_panel`` role of :mod:`study.schema`."""
SMOOTH = 10
"""Rolling mean (episodes) of the training-diagnostics figure."""


@dataclass
class Results:
    """The report's tables (each written to ``report/data/<name>.csv``) and what figures need besides."""

    variants: list[str]
    reps: int
    window: tuple[int, int]
    tables: dict[str, pd.DataFrame] = field(default_factory=dict)
    profiles: dict[str, np.ndarray] = field(default_factory=dict)
    profile_cis: dict[str, np.ndarray] = field(default_factory=dict)
    figure_data: dict[str, pd.DataFrame] = field(default_factory=dict)
    """Tables only figures read (event-aligned curves, training series, noise-floor points)."""
    interval: int = 20
    margin: float = 0.05
    """The equivalence margin of the short-term risk (the design's rules)."""
    post_hoc: bool = True
    """The equivalence margins were fixed after these runs were trained."""
    differences: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The known differences between this implementation and Stable-Baselines3, as loaded (quoted, not computed)."""
    bootstrap_coverage: float = float("nan")
    """Simulated coverage of the nominal 95% percentile-bootstrap interval of a mean from as many normal runs as
    the design has seeds (:func:`bootstrap_coverage`; NaN with fewer than two seeds)."""


def evaluations_table(data: StudyData, window: tuple[int, int]) -> pd.DataFrame:
    """Every evaluation of every usable run, with its binomial standard error, Wilson 95% interval, whether it is
    in the run's common window (``in_window``; only for a run converged by the window's start) and whether it
    is a drop of at least ``DROP`` from the previous evaluation (``is_drop``)."""
    ev = data.evals.copy()
    ev["binomial_se"] = np.sqrt(ev["success_rate"] * (1 - ev["success_rate"]) / ev["eval_episodes"])
    ev["wilson_low"], ev["wilson_high"] = reach.wilson_arrays(
        ev["success_rate"].to_numpy(float), ev["eval_episodes"].to_numpy(float)
    )
    in_win = np.zeros(len(ev), bool)
    drop = np.zeros(len(ev), bool)
    for _, g in ev.groupby(["variant", "seed"], sort=False):
        g = g.sort_values("episode")
        ep, x = g["episode"].to_numpy(), g["success_rate"].to_numpy(float)
        wep, _ = osc.segments(ep, x, window)["window"]
        pos = ev.index.get_indexer(g.index)
        in_win[pos] = np.isin(ep, wep)
        d = np.zeros(len(x), bool)
        d[osc.drop_indices(x)] = True
        drop[pos] = d
    ev["in_window"] = in_win
    ev["is_drop"] = drop
    return ev


def per_run_table(data: StudyData) -> pd.DataFrame:
    """One row per usable run, in numeric seed order within each variant: final success (last, last5), episodes
    to THRESHOLD, normalized AUC, each from that run's own evaluations."""
    rows = []
    for v in data.variants:
        seeds, episodes, c = run_curves(data.evals, v)
        fs = st.final_scores(c)
        ett = st.episodes_to_threshold(episodes, c[:, 0, :])
        auc = st.normalized_auc(episodes, c[:, 0, :])
        for i, seed in enumerate(seeds.tolist()):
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
    cols = ["variant", "seed", "final_last", "final_last5", "episodes_to_threshold", "normalized_auc"]
    return pd.DataFrame(rows, columns=[*cols, "n_evaluations", "last_episode"])


def sample_efficiency(per_run: pd.DataFrame, interval: int, reps: int, rng: st.RandomState) -> pd.DataFrame:
    """IQM over runs of episodes-to-threshold (a run that never reaches it counts as last episode +
    one interval: censored) and of the normalized AUC, with 95% intervals, and how many runs reached it."""
    cols = ["variant", "metric", "aggregate", "value", "ci_low", "ci_high", "n_runs", "n_reached"]
    values, reached = {}, {}
    for v, g in per_run.groupby("variant", sort=False):
        budget = float(g["last_episode"].max() + interval)
        ett = g["episodes_to_threshold"].fillna(budget).to_numpy(float)
        values[v] = np.stack([ett, g["normalized_auc"].to_numpy(float)], axis=1)
        reached[v] = int(g["episodes_to_threshold"].notna().sum())
    if not values:
        return pd.DataFrame(columns=cols)
    df = st.iqm_intervals(values, ("episodes_to_threshold", "normalized_auc"), reps, rng, "iqm")
    df = df.rename(columns={"metric": "_agg", "aggregate": "metric"}).rename(columns={"_agg": "aggregate"})
    df["n_reached"] = df["variant"].map(reached)
    return df[cols]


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


def late_diagnostics_summary(late: pd.DataFrame) -> pd.DataFrame:
    """Mean over runs of every late diagnostic per variant: columns variant, n_runs, then the diagnostics."""
    cols = [c for c in late.columns if c not in ("variant", "seed")]
    if late.empty:
        return pd.DataFrame(columns=["variant", "n_runs", *cols])
    g = late.groupby("variant", sort=False)
    out = g[cols].mean().reset_index()
    out.insert(1, "n_runs", g.size().to_numpy())
    return out


def noise_points(osc_per_run: pd.DataFrame) -> pd.DataFrame:
    """The noise-floor figure's points: per run of the primary segment, observed and binomial standard deviation
    (``sqrt`` of the variances) and the flags."""
    var = pd.to_numeric(osc_per_run["observed_var"], errors="coerce")  # an empty frame has object columns
    w = osc_per_run[(osc_per_run["segment"] == osc.PRIMARY_SEGMENT) & np.isfinite(var)]
    return pd.DataFrame(
        {
            "variant": w["variant"],
            "seed": w["seed"],
            "observed_sd": np.sqrt(w["observed_var"].astype(float)),
            "noise_sd": np.sqrt(w["noise_var"].astype(float)),
            "significant": w["significant"].astype(bool),
            "flagged": w["flagged"].astype(bool),
        }
    ).reset_index(drop=True)


def analyze(data: StudyData, stage: StageData, reps: int, random_state: int = REPORT_SEED) -> Results:
    """Compute every table of the report from ``data`` and the stage outputs with ``reps`` bootstrap resamples.

    Every table draws from ``st.table_seed(random_state, <its name>)``."""

    def seed(name: str) -> st.TableSeed:
        return st.table_seed(random_state, name)

    design = data.design
    window = tuple(int(e) for e in design.window)
    res = Results(variants=data.variants, reps=reps, window=window)
    t = res.tables
    curves, episodes = {}, {}
    for v in data.variants:
        episodes[v], curves[v] = curve_array(data.evals, v)
    intervals = [int(np.median(np.diff(e))) for e in episodes.values() if len(e) > 1]
    res.interval = intervals[0] if intervals else 20
    t["final_performance"] = (
        st.final_performance(curves, reps, seed("final_performance"))
        if curves
        else pd.DataFrame(columns=list(columns("final_performance")))
    )
    t["evaluations"] = evaluations_table(data, window)
    per_run = per_run_table(data)
    t["per_run"] = per_run
    t["curves"] = (
        st.iqm_curves(curves, episodes, reps, seed("curves"))
        if curves
        else pd.DataFrame(columns=["variant", "episode", "iqm", "ci_low", "ci_high", "mean", "n_runs"])
    )
    t["sample_efficiency"] = sample_efficiency(per_run, res.interval, reps, seed("sample_efficiency"))
    finals = {v: per_run.loc[per_run["variant"] == v, ["final_last5"]].to_numpy(float) for v in data.variants}
    res.profiles, res.profile_cis = (
        st.performance_profiles(finals, TAUS, reps, seed("performance_profiles")) if finals else ({}, {})
    )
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
    t["probability_of_improvement"] = st.probability_of_improvement(
        finals if BASE_VARIANT in finals else {}, BASE_VARIANT, reps, seed("probability_of_improvement")
    )
    o = osc.per_run(data.evals, window, seed("oscillation_per_run"))
    t["oscillation_per_run"] = o
    t["oscillation_aggregate"] = osc.aggregate(o, reps, seed("oscillation_aggregate"))
    res.figure_data["noise_points"] = noise_points(o)
    t["across_runs"] = across_runs_table(per_run)

    late = cmp.late_means(data.train, schema.train().role("late"))
    t["late_diagnostics"] = late
    declared = list(design.reported_comparisons)
    rules = design.rules
    t["manipulation_checks"] = cmp.manipulation_checks(
        late, declared, reps, seed("manipulation_checks"), rules.held_tolerance
    )
    post_hoc = margins_post_hoc(data.runs, rules.margins_from_version)
    res.margin = rules.margins.get(cmp.PRIMARY_METRIC, cmp.EQUIVALENCE_MARGIN)
    res.post_hoc = post_hoc
    t["comparisons"] = cmp.evaluate_comparisons(
        o, declared, design.variants, t["manipulation_checks"], reps, seed("comparisons"), rules, post_hoc
    )
    t["screen"] = cmp.screen(o, data.variants, BASE_VARIANT, reps, seed("screen"), rules)
    t["factorial"] = cmp.factorial_table(o, list(design.declared_factorials), design.variants, reps, seed("factorial"))
    t["dose_response"], t["dose_response_aggregate"] = cmp.dose_response_tables(
        o, late, list(design.declared_dose_responses), reps, seed("dose_response_aggregate")
    )
    t["margin_account"] = margin.final_distance_table(t["evaluations"], o)
    t["margin_correlations"] = margin.correlations(t["margin_account"], seed("margin_correlations"))
    t["margin_drops"] = margin.drop_trajectory(t["evaluations"], BASE_VARIANT)
    t.update(mechanism.tables(data, t["evaluations"], o, reps, seed, res.margin))

    windows = ev_mod.event_windows(data.evals, data.train, window)
    t["event_aligned"] = ev_mod.event_effects(windows, res.interval, reps, seed("event_aligned"))
    res.figure_data["event_curves"] = ev_mod.event_curves(windows, reps, seed("event_curves"))
    res.figure_data["training"] = st.training_series(data.train, schema.train().role("train_panel"), SMOOTH)

    gaps = noise.fresh_goal_gaps(stage.fresh, data.evals)
    t["fresh_goals"] = gaps
    t["fresh_goals_summary"] = noise.fresh_goal_summary(gaps)

    trends = cl.training_trends(data.train, data.evals)
    t["training_trends"] = trends
    core_evals = data.evals[data.evals["variant"] == BASE_VARIANT]
    n_test = int(core_evals["eval_episodes"].iloc[0]) if len(core_evals) else 0
    fp = t["final_performance"]
    rows = cl.claim_final(per_run, fp, design.seeds, n_test, stage.fresh) if len(fp) else []
    rows += cl.claim_speed(per_run, t["curves"], design.seeds)
    rows += cl.claim_oscillation(o, window)
    rows += cl.claim_dynamics(trends, reps, seed("claims"))
    summary = reach.summarize(stage.reach_goals)
    t["reachability"] = summary
    t["reachability_goals"] = stage.reach_goals
    rows += cl.claim_reachability(summary)
    t["claims"] = pd.DataFrame(rows, columns=list(cl.COLUMNS))
    t["rollouts"] = stage.rollouts
    t["implementations"] = impl.implementation_table(
        per_run, o, data.variants, reps, seed("implementations"), design.implementation
    )
    t["compute"] = compute.compute_table(data)
    t["version_check"] = data.version_checks
    now = {name: t[name] for name in previous.FILES}
    t["previous_verdicts"] = previous.verdict_changes(data.previous, now)
    res.differences = data.differences
    n = len(design.seeds)
    if n >= 2:
        res.bootstrap_coverage = bootstrap_coverage(n, np.random.default_rng(random_state + 1))
    return res


def margins_post_hoc(runs: pd.DataFrame, from_version: int) -> bool:
    """Whether an equivalence verdict on ``runs`` is post hoc: some run was trained by a code version older than
    the one from which the design file fixed the margins (``Rules.margins_from_version``)."""
    if "code_version" not in runs or runs.empty:
        return True
    versions = pd.to_numeric(runs["code_version"], errors="coerce")
    return bool(versions.isna().any() or (versions < from_version).any())
