"""The output tables of the report: every table :func:`study.analysis.analyze.analyze` computes and
``report/data/<name>.csv`` holds, with its description and, per column, its unit and meaning.

This registry is the one list of the tables and their columns: the order here is the order of the data
dictionary, the statistics modules take their column tuples from :func:`columns`, and
:func:`study.analysis.report.write_csvs` refuses a table that is neither here nor in :data:`NOT_WRITTEN`.
A new output table is one entry here (and the code that computes it in ``analyze``).
"""

from __future__ import annotations

from study import schema
from study.analysis import metrics

_V = ("-", "variant name (a file in `ablations/`)")
_S = ("-", "run seed")
_CI_LO = (
    "same as value",
    "lower end of the 95% percentile stratified-bootstrap interval over runs (rliable); empty with < 2 runs",
)
_CI_HI = ("same as value", "upper end of that interval")
_N = ("runs", "number of runs the estimate is computed from")
_RISK = ("fraction", "short-term risk (CVaR of the worst 20% of drops) over the common window")


def run_columns(registry: schema.RunFile, names: tuple[str, ...] | None = None) -> dict[str, tuple[str, str]]:
    """The columns ``names`` (default: all) of a run file as (unit, meaning), from :mod:`study.schema`."""
    names = registry.names if names is None else names
    return {n: (registry.column(n).unit, registry.column(n).meaning) for n in names}


FROM_RUN_FILES: dict[str, tuple[str, str | None]] = {
    "evaluations": ("evals.csv", None),
    "late_diagnostics": ("train.csv", "late"),
}
"""Output tables whose columns include those of a run file: (the run file, the schema role; None: every column).
:func:`study.analysis.datadict.file_columns` documents them as the schema registers them when it is asked."""

OUTPUT_TABLES: dict[str, tuple[str, dict[str, tuple[str, str]]]] = {
    "evaluations": (
        "Every evaluation of every usable run (the raw `evals.csv` files, stacked).",
        {
            "variant": _V,
            "seed": _S,
            **run_columns(schema.EVALS),
            "eval_episodes": ("episodes", "test episodes behind each success rate (n), from run.json"),
            "binomial_se": ("fraction", "sqrt(p(1-p)/n): binomial standard error of the success rate"),
            "wilson_low": ("fraction", "Wilson 95% interval of the success rate from n test episodes, lower end"),
            "wilson_high": ("fraction", "Wilson 95% interval, upper end (drawn as the band on the per-seed curves)"),
            "in_window": (
                "bool",
                "the evaluation is in the run's common window (the design's episodes, for a run that reached 0.9 "
                "by the window's first episode)",
            ),
            "is_drop": ("bool", "success is at least 10 points below the previous evaluation's"),
        },
    ),
    "per_run": (
        "Scalar summaries of every run's success curve.",
        {
            "variant": _V,
            "seed": _S,
            "final_last": ("fraction", "success rate at the last evaluation"),
            "final_last5": ("fraction", "mean success rate of the last five evaluations"),
            "episodes_to_threshold": (
                "episodes",
                "episode of the first evaluation with success >= 0.9; empty if never",
            ),
            "normalized_auc": (
                "fraction",
                "trapezoid area under the success curve / episode span (1 = success 1 throughout)",
            ),
            "n_evaluations": ("evaluations", "evaluations of the run"),
            "last_episode": ("episodes", "episode of the last evaluation"),
        },
    ),
    "final_performance": (
        "Aggregates of final success over runs per variant, with 95% intervals.",
        {
            "variant": _V,
            "metric": ("-", "`last`: success at the last evaluation; `last5`: mean of the last five evaluations"),
            "aggregate": (
                "-",
                "`iqm` (25% trimmed mean), `mean`, `median`, `optimality_gap` (1 - mean of min(score, 1))",
            ),
            "value": ("fraction", "the aggregate over runs"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": _N,
        },
    ),
    "curves": (
        "IQM success at every evaluation (pointwise 95% intervals) and the plain mean.",
        {
            "variant": _V,
            "episode": ("episodes", "evaluation episode"),
            "iqm": ("fraction", "interquartile mean of the success rates of the runs at this evaluation"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "mean": ("fraction", "mean of the success rates of the runs at this evaluation"),
            "n_runs": _N,
        },
    ),
    "sample_efficiency": (
        "Sample efficiency aggregated over runs.",
        {
            "variant": _V,
            "metric": (
                "-",
                "`episodes_to_threshold` (episodes; a run that never reaches 0.9 counts as its last "
                "evaluation episode + one evaluation interval) or `normalized_auc` (fraction)",
            ),
            "aggregate": ("-", "`iqm` over runs"),
            "value": ("episodes or fraction", "the IQM"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": _N,
            "n_reached": ("runs", "runs that reached success 0.9 at some evaluation"),
        },
    ),
    "performance_profiles": (
        "rliable score distributions of final success (mean of the last five evaluations).",
        {
            "variant": _V,
            "tau": ("fraction", "threshold"),
            "fraction": ("fraction", "share of runs whose final success is > tau"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
        },
    ),
    "probability_of_improvement": (
        "Probability that a run of the variant has higher final success (last five) than a run of the baseline.",
        {
            "variant": _V,
            "baseline": ("-", "the compared variant (core)"),
            "probability": (
                "probability",
                "P(X > Y) + 0.5 P(X = Y) over all run pairs (rliable, Mann-Whitney U / (n m))",
            ),
            "ci_low": (
                "probability",
                "lower end of the 95% interval, runs of each side resampled independently (rliable)",
            ),
            "ci_high": ("probability", "upper end of that interval"),
            "n_runs": ("runs", "runs of the variant"),
            "n_runs_baseline": ("runs", "runs of the baseline"),
        },
    ),
    "oscillation_per_run": (
        "Oscillation metrics (Chan et al. 2020) and the dispersion test of every run and segment.",
        {
            "variant": _V,
            "seed": _S,
            "segment": (
                "-",
                "`window`: the design's common episodes (for a run that reached 0.9 by its first episode); "
                "`window_all`: the same episodes for every run, converged or not (the sensitivity analysis); `post`: "
                "from the first evaluation with success >= 0.9 to the end; `whole`: all evaluations",
            ),
            "start_episode": ("episodes", "first episode of the segment; empty when the segment is empty"),
            "end_episode": ("episodes", "last episode of the segment; empty when the segment is empty"),
            "converged_at": ("episodes", "episode of the run's first evaluation with success >= 0.9; empty if never"),
            "n_points": ("evaluations", "evaluations in the segment (metrics need >= 3; else empty)"),
            **{name: metrics.column_doc(name) for name in metrics.TESTED},
            "min": ("fraction", "lowest success rate"),
            "max": ("fraction", "highest success rate"),
            "n_drops": ("count", "falls of >= 10 points between consecutive evaluations"),
            "dispersion_iqr": (
                "fraction",
                "interquartile range of the first differences (secondary: it misses rare crashes)",
            ),
            "mean": ("fraction", "pooled success rate p of the segment"),
            "observed_var": ("fraction^2", "sample variance of the success rates (ddof = 1)"),
            "noise_var": ("fraction^2", "binomial variance of one evaluation on the fixed goals, p(1-p)/n"),
            "variance_ratio": ("ratio", "observed_var / noise_var (about 1 when the success is constant)"),
            "excess_sd": ("fraction", "sqrt(max(0, observed_var - noise_var)): variation beyond the binomial"),
            "p_value": (
                "probability",
                "dispersion test of a constant success over the goal distribution: exact conditional "
                "(multivariate hypergeometric) Monte Carlo test, Pearson chi-square statistic",
            ),
            "significant": ("bool", "p_value < 0.05"),
            "flagged": ("bool", "beyond noise: significant and excess_sd >= 0.05 (5 points)"),
        },
    ),
    "oscillation_aggregate": (
        "Mean over runs of the oscillation metrics, with 95% intervals.",
        {
            "variant": _V,
            "segment": ("-", "`window`, `window_all`, `post` or `whole`, as in oscillation_per_run.csv"),
            "metric": ("-", "a column of oscillation_per_run.csv"),
            "value": ("as the metric", "mean over the runs whose segment is long enough"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": ("runs", "runs that count (segment of >= 3 evaluations)"),
        },
    ),
    "across_runs": (
        "Dispersion and risk across runs of final success (Chan et al. 2020).",
        {
            "variant": _V,
            "measure": ("-", "`last` or `last5`, as in final_performance.csv"),
            "iqr": ("fraction", "interquartile range of the final success across runs"),
            "cvar_low": (
                "fraction",
                "CVaR across runs: mean of the worst 20% of runs (at least one; with five runs, the worst)",
            ),
            "worst": ("fraction", "lowest final success of any run"),
            "n_runs": _N,
        },
    ),
    "screen": (
        "Every variant against core on the short-term risk over the common window (descriptive), one family per "
        "segment judged by Benjamini-Hochberg.",
        {
            "segment": ("-", "`window` (runs converged by its start) or `window_all` (every run)"),
            "variant": _V,
            "baseline": ("-", "core"),
            "n_runs": ("runs", "runs of the variant with a value on the segment"),
            "n_runs_baseline": ("runs", "runs of core with a value"),
            "variant_mean": ("fraction", "mean short-term risk of the variant"),
            "baseline_mean": ("fraction", "mean short-term risk of core"),
            "difference": ("fraction", "variant_mean - baseline_mean"),
            "ci_low": ("fraction", "95% percentile bootstrap interval, runs of each side resampled independently"),
            "ci_high": ("fraction", "upper end of that interval"),
            "p_two_sided": (
                "probability",
                "exact permutation test, two-sided by |difference of means| (share of all splits at least as far)",
            ),
            "p_min": ("probability", "smallest p_two_sided these run counts allow (2/252 for 5 vs 5, 1/21 for 2 vs 5)"),
            "correction": ("-", "the family's correction (Benjamini-Hochberg over the segment's measured variants)"),
            "p_adjusted": ("probability", "Benjamini-Hochberg adjusted p-value (statsmodels multipletests)"),
            "survives": ("bool", "rejected by the correction at q = 0.05"),
            "effect": (
                "-",
                "`lower` / `higher` (survives), `p < 0.05, not after correction`, `no significant difference` or "
                "`not measured`",
            ),
            "verdict": (
                "-",
                "`removes` (lower and the variant's mean risk below the equivalence margin), `reduces` (lower, mean "
                "at or above it), `worsens` (higher), else the effect",
            ),
            "rule": ("-", "the rule that gave the verdict, with the family's correction and the margin"),
        },
    ),
    "comparisons": (
        "The hypotheses' comparisons (designs/comparisons.toml): tests, family corrections and verdicts per segment "
        "and metric.",
        {
            "hypothesis": ("-", "H1-H4 (paper section 5.2) or `storage` (a question of the study)"),
            "family": ("-", "the family it is corrected with (empty: in no family, a comparison moving two factors)"),
            "question": ("-", "the hypothesis in a few words"),
            "variant": _V,
            "baseline": ("-", "the variant it is compared with"),
            "factor": ("-", "the factor the comparison moves"),
            "predicted": ("-", "the variant's oscillation against the baseline's: `higher`, `lower`, `two-sided`"),
            "also_moves": ("-", "other factors the comparison moves (then untested); empty for one factor"),
            "status": ("-", "`tested`, `not in this study yet` or `no usable runs yet`"),
            "segment": ("-", "`window`, `window_all` (every run) or `post`, as in oscillation_per_run.csv"),
            "metric": ("-", "the oscillation metric tested"),
            "primary": ("bool", "the row whose verdict is the comparison's (short-term risk, common window)"),
            "n_runs": ("runs", "runs of the variant with a value"),
            "n_runs_baseline": ("runs", "runs of the baseline with a value"),
            "variant_mean": ("as the metric", "mean over the variant's runs"),
            "baseline_mean": ("as the metric", "mean over the baseline's runs"),
            "difference": ("as the metric", "variant_mean - baseline_mean"),
            "ci_low": ("as the metric", "95% percentile bootstrap interval, runs of each side resampled"),
            "ci_high": ("as the metric", "upper end of that interval"),
            "p_predicted": ("probability", "exact permutation test, one-sided in the predicted direction (shown only)"),
            "p_two_sided": ("probability", "exact permutation test, two-sided by |difference|: the verdict's test"),
            "p_min": ("probability", "smallest p_two_sided these run counts can give (2/252 for 5 vs 5)"),
            "correction": ("-", "the family's correction, its size and level (Holm)"),
            "family_size": ("tests", "one-factor comparisons in the family"),
            "p_adjusted": ("probability", "Holm-adjusted p-value within the family (statsmodels multipletests)"),
            "survives": ("bool", "supported or reversed after the family's correction"),
            "margin": ("as the metric", "equivalence margin of the metric (designs/comparisons.toml [rules.margins])"),
            "p_equivalence": ("probability", "TOST: larger of the two one-sided exact permutation tests at +-margin"),
            "at_floor": ("bool", "every run of both sides at the metric's floor (0: no fall): no information"),
            "sd": ("as the metric", "pooled standard deviation of the runs"),
            "mde": ("as the metric", "minimum detectable effect, two-sided, 80% power at 0.05 (t-test): power only"),
            "runs_for_margin": ("runs", "runs per arm that detect a difference of the margin at this spread"),
            "manipulation": ("-", "`pass`, `fail: <diagnostics>`, `none declared` or `n/a`"),
            "verdict": (
                "-",
                "supported, reversed, equivalent (post hoc), no information, inconclusive or untested (rule in "
                "REPORT.md)",
            ),
            "reason": ("-", "what the verdict rests on"),
            "rule": ("-", "the rule that gave the verdict, with the family's correction"),
        },
    ),
    "manipulation_checks": (
        "Manipulation checks: the diagnostics each comparison must move or hold, late-training means per run.",
        {
            "hypothesis": ("-", "as in comparisons.csv"),
            "variant": _V,
            "baseline": ("-", "as in comparisons.csv"),
            "diagnostic": ("-", "a train.csv column"),
            "role": ("-", "`moved` (must differ) or `held` (must not)"),
            "variant_mean": ("as the diagnostic", "mean over runs of each run's mean over its last 100 episodes"),
            "baseline_mean": ("as the diagnostic", "the same for the baseline"),
            "difference": ("as the diagnostic", "variant_mean - baseline_mean"),
            "ci_low": ("as the diagnostic", "95% percentile bootstrap interval, runs of each side resampled"),
            "ci_high": ("as the diagnostic", "upper end of that interval"),
            "baseline_min": ("as the diagnostic", "lowest of the baseline's per-seed late means"),
            "baseline_max": ("as the diagnostic", "highest of the baseline's per-seed late means"),
            "tolerance": ("as the diagnostic", "held tolerance in the diagnostic's unit (design file); empty if none"),
            "passes": (
                "bool",
                "the rule in REPORT.md (moved: outside the baseline's per-seed range and the interval excludes 0; "
                "held: inside the range or within the tolerance)",
            ),
            "note": ("-", "why the check is weak, where it is"),
        },
    ),
    "factorial": (
        "The 2x2 factorials: main effects, interaction and factor b's effect at each level of a, on the short-term "
        "risk over the common window and over every run's window.",
        {
            "factorial": ("-", "name of the factorial (designs/comparisons.toml)"),
            "segment": ("-", "`window` or `window_all`"),
            "effect": ("-", "`main_a`, `main_b`, `interaction`, `b_at_a1` or `b_at_a2`"),
            "label": ("-", "the effect in words (second level minus first)"),
            "value": ("fraction", "the effect: difference of cell means"),
            "ci_low": ("fraction", "95% percentile bootstrap interval, runs of each cell resampled"),
            "ci_high": ("fraction", "upper end of that interval"),
            "cells": ("-", "levels, variant and runs with a value of every cell"),
            "status": ("-", "`tested`, or the cells not in the study yet or without runs"),
            "note": ("-", "set when both cells of a simple effect are at the floor (no information)"),
        },
    ),
    "margin_account": (
        "Per run: the final gripper-goal distance at its converged evaluations (success >= 0.99) and its "
        "short-term risk.",
        {
            "variant": _V,
            "seed": _S,
            "n_converged_evals": ("evaluations", "evaluations with success >= 0.99"),
            "median_final_distance_cm": ("cm", "median over those of evals.csv mean_final_distance"),
            "mean_final_distance_cm": ("cm", "mean over those of evals.csv mean_final_distance"),
            "short_term_risk": ("fraction", "short-term risk over the common window (empty: not converged by it)"),
            "short_term_risk_all_runs": ("fraction", "short-term risk over the common window, every run"),
        },
    ),
    "margin_correlations": (
        "Spearman correlation of the converged final distance with the short-term risk.",
        {
            "scope": ("-", "`variant medians`, `runs pooled` or `within variants`"),
            "risk": ("-", "`window` (converged runs) or `window_all` (every run)"),
            "n": ("variants or runs", "how many points the correlation is over"),
            "rho": ("-", "Spearman correlation (within variants: mean of the per-variant correlations)"),
            "p_value": ("probability", "two-sided permutation p-value (within variants: permuted inside each)"),
            "method": ("-", "how rho and p are computed"),
        },
    ),
    "margin_drops": (
        "Core's mean final distance at the evaluations around each drop of its common window.",
        {
            "variant": _V,
            "lag": ("evaluations", "position relative to the drop (0: the evaluation that dropped)"),
            "n_drops": ("drops", "drops with an evaluation at that lag"),
            "mean_distance_cm": ("cm", "mean over drops of evals.csv mean_final_distance"),
            "mean_success_rate": ("fraction", "mean over drops of the success rate"),
            "reference_distance_cm": ("cm", "mean over the window's evaluations that are not drops"),
        },
    ),
    "primary": (
        "The design's primary family (its `[primary]` table, written down before any run of the version that "
        "tests it): one row per test in the family's order, each contrast (variant minus baseline) and then the "
        "interaction of its 2x2 factorial, on the family's metric over the common window, corrected together "
        "(rule in the report). Empty when the design names no primary family.",
        {
            "family": ("-", "the family's name (the design file's `[primary] family`)"),
            "test": ("-", "`contrast` or `interaction`"),
            "label": (
                "-",
                "the test: `variant - baseline`, or for the interaction `(a - b) - (variant - baseline)`: the first "
                "contrast's move at the other level of the other factor minus the first contrast",
            ),
            "variant": ("-", "the contrast's variant; for the interaction the cells of weight +1, joined by ' + '"),
            "baseline": ("-", "the contrast's baseline; for the interaction the cells of weight -1"),
            "metric": ("-", "the oscillation metric tested (a column of oscillation_per_run.csv)"),
            "n_runs": ("runs", "runs of the variant with a value; for the interaction the fewest of a cell"),
            "n_runs_baseline": ("runs", "runs of the baseline with a value; for the interaction the most of a cell"),
            "runs": ("-", "`n vs m`, or for the interaction the runs of the four cells in cell order"),
            "difference": (
                "same as metric",
                "mean(variant) - mean(baseline); for the interaction the difference of differences of cell means",
            ),
            "ci_low": (
                "same as metric",
                "95% percentile bootstrap interval, the runs of each cell resampled independently; empty with a "
                "cell of fewer than two runs",
            ),
            "ci_high": ("same as metric", "upper end of that interval"),
            "p_two_sided": (
                "probability",
                "two-sided p-value: the exact permutation test by |difference| (contrast), the Freedman-Lane "
                "residual permutation test (interaction, approximate); empty with a cell of fewer than two runs",
            ),
            "p_min": ("probability", "the smallest two-sided p-value the test can give with these runs"),
            "p_tost": ("probability", "p-value of equivalence within +-margin: the larger of two one-sided tests"),
            "margin": ("same as metric", "the family's equivalence margin (`[primary] margin`)"),
            "correction": ("-", "the family's correction, a statsmodels method (`holm`: Holm; `[primary] correction`)"),
            "level": ("probability", "the family's level (the comparisons file's `[rules] level`)"),
            "p_adjusted": (
                "probability",
                "the two-sided p-value corrected over the family (a test waiting for runs counts as p = 1 and is "
                "left empty)",
            ),
            "p_tost_adjusted": ("probability", "the TOST p-value corrected over the family's TOST p-values"),
            "verdict": (
                "-",
                "`differs`, `equivalent within ±<margin>`, `not separated` or `waiting for runs` (rule in the report)",
            ),
            "fixed_from_version": (
                "-",
                "the training-code version before whose first run the family was written down (`[primary]`)",
            ),
            "post_hoc": ("bool", "some run of the test's cells was trained by an older code version"),
            "cells": ("-", "levels, variant and runs with a value of every cell of the factorial"),
        },
    ),
    "mechanism_effects": (
        "The collection x objective 2x2 (the design's `[primary]` factorial, or else its declared factorial "
        "`collection x objective`) on the primary metric over the common window: the two main effects and their "
        "interaction.",
        {
            "effect": ("-", "the factorial's first factor (`collection`), its second (`objective`) or `interaction`"),
            "label": ("-", "the effect in words (second level minus first)"),
            "value": (
                "fraction",
                "the effect: a difference of cell means (interaction: a difference of differences)",
            ),
            "ci_low": ("fraction", "95% percentile bootstrap interval, the runs of each cell resampled (rliable)"),
            "ci_high": ("fraction", "upper end of that interval"),
            "p_value": (
                "probability",
                "two-sided exact permutation test of a main effect, labels permuted inside each level of the "
                "other factor; for the interaction the Freedman-Lane residual permutation test (approximate)",
            ),
            "cells": ("-", "levels, variant and runs with a value of every cell"),
            "status": ("-", "`tested`, or the cells waiting for runs (fewer than two with a value)"),
        },
    ),
    "mechanism_accounts": (
        "Each account's declared prediction (designs/comparisons.toml, `accounts`) for the collection arms "
        "against their baselines, the observed contrast and the account's verdict (rule in the report).",
        {
            "account": ("-", "`margin`, `coverage` or `objective`"),
            "contrast": ("-", "variant - baseline"),
            "variant": _V,
            "baseline": _V,
            "predicted": ("-", "`higher`, `lower`, `same`, `follows margin` or `not declared`"),
            "n_runs": ("runs", "runs of the variant with a short-term risk"),
            "n_runs_baseline": ("runs", "runs of the baseline with one"),
            "difference": ("fraction", "mean short-term risk of the variant minus the baseline's"),
            "ci_low": ("fraction", "95% percentile bootstrap interval of the difference, lower end"),
            "ci_high": ("fraction", "upper end of that interval"),
            "p_deciding": (
                "probability",
                "the test that makes the contrast agree: one-sided exact permutation in the predicted direction, "
                "or the TOST of equivalence for `same`",
            ),
            "p_holm": ("probability", "p_deciding, Holm-corrected over the account's contrasts"),
            "p_against": (
                "probability",
                "the test that makes it against: for a direction, the two-sided permutation test when the "
                "difference lies on the other side of 0, else the TOST of equivalence; for `same`, the two-sided "
                "permutation test",
            ),
            "p_against_holm": ("probability", "p_against, Holm-corrected over the account's contrasts"),
            "outcome": ("-", "`agrees`, `against`, `unclear`, `waiting for runs` or `not judged here`"),
            "verdict": ("-", "the account's: `supported`, `contradicted`, `not separated`, `waiting for runs`"),
        },
    ),
    "mechanism_arms": (
        "As mechanism_accounts.csv, over every arm that declares account predictions (designs/comparisons.toml); "
        "the verdict of an account is over all of its arms' contrasts.",
        {},
    ),
    "mechanism_doses": (
        "The short-term risk against each dose family's own factor (fixed alpha, target entropy, history in "
        "episodes), the dose read from the runs' configs.",
        {
            "family": ("-", "the factor and its unit"),
            "variant": _V,
            "dose": (
                "as the factor",
                "median over the variant's runs of the dose in its config (history: buffer entries / entries per "
                "episode, two per step with stored 'final' copies, at most the run's episodes)",
            ),
            "late_diagnostic": ("-", "the train.csv diagnostic shown beside the dose"),
            "late_value": ("as the diagnostic", "its mean over the last 100 episodes, mean over runs"),
            "value": _RISK,
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": _N,
        },
    ),
    "mechanism_thresholds": (
        "The oscillation at every success threshold, from eval_goals.csv, on the runs converged at 5 cm by the "
        "window's start: means over runs per variant.",
        {
            "variant": _V,
            "criterion": ("-", "`final step` (final distance < threshold) or `any step` (minimum distance < 5 cm)"),
            "threshold_cm": ("cm", "the threshold"),
            "mean_success": ("fraction", "success at that criterion over the window's evaluations, mean over runs"),
            "short_term_risk": _RISK,
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "drop_rate": ("per evaluation", "falls of >= 10 points per evaluation interval, mean over runs"),
            "n_runs": _N,
        },
    ),
    "mechanism_threshold_runs": (
        "Per run of mechanism_thresholds.csv: its success curve's summaries at every criterion.",
        {
            "variant": _V,
            "seed": _S,
            "criterion": ("-", "`final step` or `any step`"),
            "threshold_cm": ("cm", "the threshold"),
            "mean_success": ("fraction", "mean success over the window's evaluations"),
            "short_term_risk": _RISK,
            "drop_rate": ("per evaluation", "falls of >= 10 points per evaluation interval"),
        },
    ),
    "mechanism_drops": (
        "Every drop of a converged run's common window, dissected goal by goal (eval_goals.csv): against the "
        "previous evaluation.",
        {
            "variant": _V,
            "seed": _S,
            "episode": ("episodes", "the evaluation that dropped"),
            "success_before": ("fraction", "success at the previous evaluation"),
            "success_at": ("fraction", "success at the drop"),
            "n_goals": ("goals", "test goals"),
            "frac_changed": ("fraction", "goals whose success differs between the two evaluations"),
            "frac_lost": ("fraction", "goals that succeeded before and fail at the drop"),
            "frac_gained": ("fraction", "goals that failed before and succeed at the drop"),
            "median_before_cm": ("cm", "median per-goal final distance before"),
            "median_at_cm": ("cm", "median per-goal final distance at the drop"),
            "median_shift_cm": ("cm", "median_at_cm - median_before_cm"),
            "kept_rise_cm": ("cm", "median rise of the final distance of the goals that succeed at both"),
            "lost_rise_cm": ("cm", "median rise of the final distance of the lost goals"),
            "shift_ratio": ("-", "kept_rise_cm / lost_rise_cm"),
            "lost_near_frac": ("fraction", "lost goals whose final distance at the drop is below 7.5 cm"),
            "lost_spread_ratio": (
                "-",
                "mean pairwise distance of the lost goals' positions over that of all test goals (1: spread like "
                "the goals; small: one region); empty with fewer than two lost goals",
            ),
            "kind": ("-", "`shift` (shift_ratio >= 0.5, or no goal kept) or `few goals`"),
        },
    ),
    "mechanism_goal_failures": (
        "Per test goal of every converged run with a drop: its position and how often drops lost it.",
        {
            "variant": _V,
            "seed": _S,
            "goal": ("-", "test episode index (eval_goals.csv `goal`)"),
            "x_cm": ("cm", "goal position relative to the gripper's initial position, x (from the reset seed)"),
            "y_cm": ("cm", "the same, y"),
            "z_cm": ("cm", "the same, z"),
            "n_drops": ("drops", "drops of the run's common window"),
            "n_lost": ("drops", "drops at which this goal was lost"),
            "median_distance_cm": ("cm", "median final distance over the window's evaluations"),
        },
    ),
    "mechanism_predictors": (
        "Spearman correlation of each late diagnostic with the short-term risk across runs.",
        {
            "predictor": ("-", "the predictor"),
            "column": ("-", "the run-file column it is computed from"),
            "scope": ("-", "`variant medians` or `within variants`"),
            "n": ("variants", "variants in the correlation (within: variants with >= 3 runs that count)"),
            "rho": ("-", "Spearman correlation (within variants: mean of the per-variant correlations)"),
            "p_value": ("probability", "two-sided permutation p-value (within variants: permuted inside each)"),
            "p_holm": ("probability", "p_value, Holm-corrected over the predictors of the scope"),
            "n_runs": ("runs", "runs with the predictor and a short-term risk"),
            "n_runs_skipped": ("runs", "runs without a value of the predictor (column absent or not computable)"),
        },
    ),
    "mechanism_predictor_runs": (
        "Per run: its short-term risk and every predictor of mechanism_predictors.csv.",
        {
            "variant": _V,
            "seed": _S,
            "short_term_risk": _RISK,
            "late policy entropy": ("nats", "train.csv `entropy`, mean over the last 100 episodes"),
            "behaviour entropy": ("nats", "train.csv `behaviour_entropy`, mean over the last 100 episodes"),
            "boundary-data share": ("fraction", "train.csv `boundary_frac`, mean over the last 100 episodes"),
            "sampled age": ("episodes", "train.csv `sample_age_mean`, mean over the last 100 episodes"),
            "final-distance margin": (
                "cm",
                "5 cm minus the mean of evals.csv `mean_final_distance` over the run's evaluations with success "
                ">= 0.99",
            ),
        },
    ),
    "mechanism_skipped": (
        "The runs each mechanism analysis skips for lacking a column or file it needs.",
        {
            "analysis": ("-", "the analysis"),
            "needs": ("-", "the column or file it needs"),
            "variant": _V,
            "n_skipped": ("runs", "runs of the variant without it"),
            "seeds_skipped": ("-", "their seeds"),
            "n_used": ("runs", "runs of the variant with it"),
        },
    ),
    "dose_response": (
        "The dose-response: short-term risk over the common window per run against the history its variant holds.",
        {
            "hypothesis": ("-", "the hypothesis of the dose-response"),
            "variant": _V,
            "dose": ("as dose_label", "the declared dose of the variant"),
            "dose_label": ("-", "what the dose measures"),
            "seed": _S,
            "sample_age_mean": ("episodes", "the run's mean sampled age over its last 100 episodes"),
            "value": ("fraction", "the run's short-term risk over the common window"),
        },
    ),
    "dose_response_aggregate": (
        "The dose-response per variant: mean over runs with 95% intervals.",
        {
            "hypothesis": ("-", "as in dose_response.csv"),
            "variant": _V,
            "dose": ("as dose_label", "the declared dose"),
            "dose_label": ("-", "what the dose measures"),
            "sample_age_mean": ("episodes", "mean over runs of the mean sampled age"),
            "value": ("fraction", "mean short-term risk over runs"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": _N,
        },
    ),
    "late_diagnostics": (
        "Per run, the mean of each replay and temperature diagnostic over its last 100 training episodes.",
        {
            "variant": _V,
            "seed": _S,
            **run_columns(schema.TRAIN, schema.TRAIN.role("late")),
        },
    ),
    "event_aligned": (
        "Training diagnostics before drops of >= 10 points in the common window against evaluations without one.",
        {
            "variant": _V,
            "diagnostic": ("-", "a train.csv column"),
            "n_runs": ("runs", "runs with events (the units the interval resamples)"),
            "n_drop": ("events", "evaluations of the window with a drop of >= 10 points"),
            "n_no_drop": ("events", "evaluations of the window without one"),
            "drop_value": (
                "as the diagnostic",
                "mean over drop events of the diagnostic's mean over the evaluation interval before the evaluation",
            ),
            "no_drop_value": ("as the diagnostic", "the same over events without a drop"),
            "drop_z": ("z", "as drop_value on the diagnostic standardized within the run (over the window)"),
            "no_drop_z": ("z", "as no_drop_value, standardized"),
            "difference_z": ("z", "drop_z - no_drop_z"),
            "ci_low": ("z", "lower end of the 95% cluster-bootstrap interval (whole runs resampled)"),
            "ci_high": ("z", "upper end of that interval"),
            "defined": ("fraction", "share of the resamples with both kinds of event"),
        },
    ),
    "fresh_goals": (
        "Every final actor on its run's 100 fixed test goals (the last evaluation) and on fresh goals "
        "(the fresh-goal stage, results/fresh_goals.csv).",
        {
            "variant": _V,
            "seed": _S,
            "fixed_episodes": ("goals", "fixed test goals of the run"),
            "fixed_success_rate": ("fraction", "success at the run's last evaluation on them"),
            "fresh_episodes": ("goals", "fresh goals the final actor was evaluated on"),
            "fresh_success_rate": ("fraction", "its success on them (estimates the success over the distribution)"),
            "gap": ("fraction", "fixed_success_rate - fresh_success_rate"),
            "binomial_se": ("fraction", "sqrt(p(1-p)/fixed_episodes) at p = fresh_success_rate"),
            "gap_se": ("fraction", "binomial_se combined with the fresh estimate's own standard error"),
            "p_value": ("probability", "two-sample test of equal success on the two goal sets (Agresti-Caffo)"),
        },
    ),
    "fresh_goals_summary": (
        "The fixed-vs-fresh gap per variant and over all runs (`all`).",
        {
            "variant": ("-", "variant name, or `all`"),
            "n_runs": _N,
            "mean_gap": ("fraction", "mean of fixed - fresh success"),
            "rms_gap": ("fraction", "root mean square of the gap"),
            "rms_binomial_se": ("fraction", "root mean square of the runs' binomial standard errors"),
            "max_abs_gap": ("fraction", "largest absolute gap"),
            "n_beyond": ("runs", "runs whose gap has p < 0.05"),
        },
    ),
    "training_trends": (
        "Claim 4's per-run training trends (core).",
        {
            "seed": _S,
            "alpha_log_ratio": ("log ratio", "log(mean alpha over the last tenth of updated episodes / first tenth)"),
            "critic_log_ratio": ("log ratio", "log(mean critic loss of the last fifth / the fourth fifth of training)"),
            "actor_success_spearman": (
                "correlation",
                "Spearman correlation between the actor loss averaged over each "
                "evaluation interval and the success rate at its end",
            ),
        },
    ),
    "claims": (
        "The paper's claims (docs/protocol.md), what the study measured, and the verdict.",
        {
            "claim": ("-", "claim number (docs/protocol.md) and part"),
            "text": ("-", "the claim"),
            "measured": ("-", "what the study measured, as a sentence generated from the numbers"),
            "value": ("varies", "the number the verdict rests on (see measured)"),
            "ci_low": ("varies", "lower end of its 95% interval, where it is a statistic"),
            "ci_high": ("varies", "upper end"),
            "verdict": ("-", "`supported`, `not supported`, `inconclusive` or `descriptive` (a claim about one seed)"),
            "rule": ("-", "the rule that turned the numbers into the verdict"),
        },
    ),
    "reachability": (
        "Claim 6: share of sampled goals a scripted proportional controller reaches within 100 steps.",
        {
            "config": (
                "-",
                "`stock` FetchReach-v4, `paper_slide` (initial slide [-0.2, 0.2, 0.0]), and `v3_reset`, "
                "`v3_reset_paper_slide`: the same on the v4 class with v3's reset rebuilt",
            ),
            "n_goals": ("goals", "goals tried"),
            "n_reached": ("goals", "goals where the env reported success at some step"),
            "fraction": ("fraction", "n_reached / n_goals"),
            "ci_low": ("fraction", "Wilson 95% interval, lower end"),
            "ci_high": ("fraction", "Wilson 95% interval, upper end"),
            "median_steps": ("steps", "median steps to reach, over reached goals"),
            "base_x": ("m", "robot base slide joint x after the resets (mean over goals)"),
            "base_y": ("m", "robot base slide joint y after the resets (mean over goals)"),
            "base_z": ("m", "robot base slide joint z after the resets (mean over goals)"),
            "base_spread": ("m", "largest distance of one reset's base from that mean (0: the same every reset)"),
            "goal_to_base": ("m", "mean horizontal distance from the base after reset to the goal"),
        },
    ),
    "rollouts": (
        "The shipped policies the report shows (the rollouts stage, results/rollouts/rollouts.csv): the final actor "
        "of one seed of core and of no_her, played on the run's own test goals.",
        {
            "variant": _V,
            "seed": _S,
            "config_hash": ("-", "config hash of the run the row was computed from"),
            "code_version": ("-", "training-code version of that run"),
            "render": ("-", "the rendering settings (episodes, stride, frame size)"),
            "test_episodes": ("episodes", "test episodes played (the run's eval_episodes, its fixed test goals)"),
            "success_rate": ("fraction", "share of them successful at their final step, measured by playing"),
            "last_eval_episode": ("episodes", "episode of the run's last evaluation (evals.csv)"),
            "last_eval_success_rate": ("fraction", "that evaluation's success rate (evals.csv)"),
            "reproduced": ("-", "success_rate == last_eval_success_rate (same goals, weights, forward pass)"),
            "mean_final_distance": ("m", "mean final gripper-goal distance of the played episodes"),
            "shown_episodes": ("episodes", "test episodes in the GIF (the first ones)"),
            "shown_successes": ("episodes", "of those, how many succeed (green frame; red: failure)"),
            "gif": ("-", "the GIF, in report/figures/ (empty when rendering failed)"),
            "stills": ("-", "the stills of the first episode in results/rollouts/ (empty when rendering failed)"),
            "render_error": ("-", "why rendering failed (empty when it worked; needs MUJOCO_GL=egl offscreen)"),
        },
    ),
    "implementations": (
        "sb3_core (Stable-Baselines3) against this project's closest variants, two-sided exact permutation tests.",
        {
            "variant": _V,
            "baseline": ("-", "the variant of this project's code it is compared with"),
            "metric": ("-", "what is compared"),
            "variant_mean": ("as the metric", "mean over sb3_core's runs"),
            "baseline_mean": ("as the metric", "mean over the baseline's runs"),
            "difference": ("as the metric", "variant_mean - baseline_mean"),
            "ci_low": ("as the metric", "95% percentile bootstrap interval, runs of each side resampled"),
            "ci_high": ("as the metric", "upper end of that interval"),
            "p_two_sided": ("probability", "exact two-sided permutation test"),
            "n_runs": ("runs", "runs of sb3_core with a value"),
            "n_runs_baseline": ("runs", "runs of the baseline with a value"),
        },
    ),
    "compute": (
        "What the study cost against what the hardware allows (study.analysis.compute): measured run and "
        "invocation wall times, and the floor from bench/bench.py --floor (results/bench_floor.json).",
        {
            "quantity": ("-", "what the row measures (see `how`)"),
            "value": ("see unit", "its value"),
            "unit": ("-", "s, x (a ratio), runs, jobs or - (text)"),
            "how": ("-", "how the value is computed, and from what"),
        },
    ),
    "previous_verdicts": (
        "This study's verdicts against the previous study's (study.analysis.previous): each headline item of the "
        "previous report (a hypothesis comparison on the primary metric and segment, a screen row of the primary "
        "segment, a paper claim; its tables are in results/previous/), its verdict then and now and what moved.",
        {
            "kind": ("-", "`hypothesis`, `screen` or `claim`"),
            "item": ("-", "the comparison (`H1: variant vs baseline`), screen row (`variant vs core`) or claim"),
            "status": ("-", "`compared`, or `waiting for runs` while a run it rests on is not in this study yet"),
            "previous_verdict": ("-", "the previous report's verdict (a screen row: its effect)"),
            "verdict": ("-", "this report's verdict; empty while waiting for runs"),
            "changed": ("bool", "compared, and the verdict differs from the previous one"),
            "previous_measured": (
                "-",
                "what the previous study measured: difference [95% CI], p, runs; a claim's value",
            ),
            "measured": ("-", "the same, measured by this study; empty while waiting for runs"),
            "moved": (
                "-",
                "what differs between the two: run counts (a claim's as its measured text states them), correction, "
                "difference, adjusted p, value",
            ),
        },
    ),
    "version_check": (
        "What the training-code version changes (study.analysis.version): seed-42 runs of the previous version "
        "retrained over their first episodes by `python -m study.prefix` and compared value by value with a "
        "reference (results/version/<check>.csv, stacked).",
        {
            "check": ("-", "`previous_code`, `pin_off`, `pin_on_here` or `pin_on` (what each compares: the report)"),
            "variant": _V,
            "seed": _S,
            "file": ("-", "the run file compared: `evals.csv` or `train.csv`"),
            "episodes": ("episodes", "training episodes retrained (fewer with --first: it stops at a difference)"),
            "rows_compared": ("rows", "rows of the file compared, up to that episode"),
            "equal": ("bool", "every compared value has the reference's text, on the reference's columns"),
            "first_episode": ("episode", "the first differing row's episode (empty: equal)"),
            "first_column": ("-", "the first differing column, in the reference's column order (empty: equal)"),
            "committed": ("as the column", "the reference's value there, as its text"),
            "retrained": ("as the column", "the retrained value there, as its text"),
            "pinned": ("bool", "the numerics pin was in force in the retraining process (study.numerics)"),
            "code_version": ("-", "training-code version of the code that retrained"),
            "cpu": ("-", "CPU model of the machine that retrained"),
        },
    ),
    "runs": (
        "Provenance of every usable run, from its run.json.",
        {
            "variant": _V,
            "seed": _S,
            "config_hash": ("-", "hash of the resolved config (study.config.RunConfig.config_hash)"),
            "code_version": ("-", "training-code version"),
            "training_identity": (
                "-",
                "short sha256 of the training code and locked packages the run was trained with (empty: not recorded)",
            ),
            "commit": ("-", "git commit of the code that trained the run (-dirty: uncommitted changes)"),
            "device": ("-", "torch device"),
            "wall_s": ("s", "wall-clock time of the run (of its group, for runs trained together)"),
            "episodes_done": ("episodes", "training episodes completed"),
            "status": ("-", "run status"),
            "group_size": ("runs", "runs trained together in one process, updates in lockstep (1: alone)"),
            "eval_episodes": ("episodes", "test episodes per evaluation"),
            "episodes": ("episodes", "planned training episodes"),
            "eval_interval": ("episodes", "episodes between evaluations"),
            "max_episode_steps": ("steps", "steps per episode"),
            "platform": ("-", "OS platform string"),
            "cpus": ("cores", "CPU count of the machine"),
            "cpu_model": ("-", "CPU model of the machine (/proc/cpuinfo `model name`; empty: not recorded)"),
            "packages": ("-", "JSON of package versions"),
        },
    ),
    "missing_runs": (
        "Runs of the design that are not in the report, and why.",
        {
            "variant": _V,
            "seed": _S,
            "status": ("-", "`missing` (no run.json) or `rejected` (fails a check)"),
            "reasons": ("-", "the problems found, separated by '; '"),
        },
    ),
}


"""``name -> (description, {column: (unit, meaning)})``, in the order the data dictionary lists them."""
OUTPUT_TABLES["mechanism_arms"][1].update(OUTPUT_TABLES["mechanism_accounts"][1])  # the same columns

NOT_WRITTEN = {"reachability_goals": "the goals the reachability figure draws (results/stages/ holds them)"}
"""Tables of the results that are not written to ``report/data/`` (figures read them), and why."""


def columns(name: str) -> tuple[str, ...]:
    """The columns of the output table ``name``, in order (a :class:`KeyError` naming the registry when absent)."""
    if name not in OUTPUT_TABLES:
        raise KeyError(f"{name!r} is not an output table of study/analysis/tablespec.py: add it to OUTPUT_TABLES")
    return tuple(OUTPUT_TABLES[name][1])


def check_registered(names: list[str]) -> None:
    """Raise when a table of the results is neither an output table nor in :data:`NOT_WRITTEN`: a computed table
    is never silently left out of ``report/data/``."""
    unknown = [n for n in names if n not in OUTPUT_TABLES and n not in NOT_WRITTEN]
    if unknown:
        raise KeyError(
            f"tables {unknown} are computed but not registered: add them to OUTPUT_TABLES (study/analysis/"
            "tablespec.py) with their columns, or to NOT_WRITTEN with the reason they are not written"
        )
