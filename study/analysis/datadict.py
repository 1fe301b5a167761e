"""The data dictionary of ``report/data/``: every CSV, every column, its unit and how it is computed.

:func:`write_readme` refuses to write a CSV column that is not documented here, so the dictionary cannot
fall behind the files.
"""

from __future__ import annotations

from pathlib import Path

import pandas as pd

_V = ("-", "variant name (a file in `ablations/`)")
_S = ("-", "run seed")
_CI_LO = (
    "same as value",
    "lower end of the 95% percentile stratified-bootstrap interval over runs (rliable); empty with < 2 runs",
)
_CI_HI = ("same as value", "upper end of that interval")
_N = ("runs", "number of runs the estimate is computed from")

FILES: dict[str, tuple[str, dict[str, tuple[str, str]]]] = {
    "evaluations.csv": (
        "Every evaluation of every usable run (the raw `evals.csv` files, stacked).",
        {
            "variant": _V,
            "seed": _S,
            "episode": ("episodes", "training episodes completed when the evaluation ran (0 = untrained)"),
            "env_steps": ("steps", "environment steps of training so far"),
            "success_rate": ("fraction", "share of the fixed test episodes that succeed at their final step"),
            "mean_final_distance": (
                "m",
                "mean distance between gripper and goal at the final step of the test episodes",
            ),
            "eval_episodes": ("episodes", "test episodes behind each success rate (n), from run.json"),
            "binomial_se": ("fraction", "sqrt(p(1-p)/n): binomial standard error of the success rate"),
            "wilson_low": ("fraction", "Wilson 95% interval of the success rate from n test episodes, lower end"),
            "wilson_high": ("fraction", "Wilson 95% interval, upper end (drawn as the band on the per-seed curves)"),
        },
    ),
    "per_run.csv": (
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
    "final_performance.csv": (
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
    "curves.csv": (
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
    "sample_efficiency.csv": (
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
    "performance_profiles.csv": (
        "rliable score distributions of final success (mean of the last five evaluations).",
        {
            "variant": _V,
            "tau": ("fraction", "threshold"),
            "fraction": ("fraction", "share of runs whose final success is > tau"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
        },
    ),
    "probability_of_improvement.csv": (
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
    "oscillation_per_run.csv": (
        "Oscillation metrics (Chan et al. 2020) and the binomial dispersion test of every run and segment.",
        {
            "variant": _V,
            "seed": _S,
            "segment": (
                "-",
                "`post`: from the first evaluation with success >= 0.9 to the end; `whole`: all evaluations",
            ),
            "start_episode": ("episodes", "first episode of the segment; empty if the run never reached 0.9"),
            "n_points": ("evaluations", "evaluations in the segment (metrics need >= 3; else empty)"),
            "dispersion_iqr": ("fraction", "interquartile range of the first differences of the success curve"),
            "short_term_risk": (
                "fraction",
                "CVaR of the drops -diff(x): mean of the worst 20% (at least one); positive = a fall",
            ),
            "long_term_risk": ("fraction", "CVaR of the drawdown (running peak - value): mean of its largest 20%"),
            "std": ("fraction", "standard deviation of the success rates (ddof = 1)"),
            "min": ("fraction", "lowest success rate"),
            "max": ("fraction", "highest success rate"),
            "n_drops": ("count", "falls of >= 10 points between consecutive evaluations"),
            "mean": ("fraction", "pooled success rate p of the segment"),
            "observed_var": ("fraction^2", "sample variance of the success rates (ddof = 1)"),
            "noise_var": ("fraction^2", "binomial variance of one evaluation, p(1-p)/n"),
            "variance_ratio": ("ratio", "observed_var / noise_var (about 1 when noise explains everything)"),
            "noise_share": (
                "fraction",
                "min(1, noise_var / observed_var): share of the variance evaluation noise explains",
            ),
            "p_value": (
                "probability",
                "dispersion test: exact conditional (multivariate hypergeometric) Monte Carlo test "
                "of equal success rates across the segment's evaluations, Pearson chi-square statistic",
            ),
            "flagged": ("bool", "p_value < 0.05: the segment varies more than binomial noise"),
        },
    ),
    "oscillation_aggregate.csv": (
        "Mean over runs of the oscillation metrics, with 95% intervals.",
        {
            "variant": _V,
            "segment": ("-", "`post` or `whole`, as in oscillation_per_run.csv"),
            "metric": ("-", "a column of oscillation_per_run.csv"),
            "value": ("as the metric", "mean over the runs whose segment is long enough"),
            "ci_low": _CI_LO,
            "ci_high": _CI_HI,
            "n_runs": ("runs", "runs that count (segment of >= 3 evaluations)"),
        },
    ),
    "across_runs.csv": (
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
    "hypotheses.csv": (
        "The paper's hypotheses H1-H4: difference of post-convergence metric means (variant - core) and verdicts.",
        {
            "hypothesis": ("-", "H1-H4 (paper section 5.2)"),
            "variant": _V,
            "baseline": ("-", "core"),
            "metric": ("-", "oscillation metric (a column of oscillation_per_run.csv, segment `post`)"),
            "primary": ("bool", "the metric the hypothesis verdict rests on"),
            "direction": ("-", "predicted sign of variant - core: `greater`, `less` or `different`"),
            "margin": ("as the metric", "equivalence margin of the verdict rule"),
            "variant_mean": ("as the metric", "mean over the variant's converged runs"),
            "baseline_mean": ("as the metric", "mean over core's converged runs"),
            "difference": ("as the metric", "variant_mean - baseline_mean"),
            "ci_low": (
                "as the metric",
                "lower end of the 95% interval (runs of each side resampled independently, rliable)",
            ),
            "ci_high": ("as the metric", "upper end of that interval"),
            "n_runs": ("runs", "converged runs of the variant"),
            "n_runs_baseline": ("runs", "converged runs of core"),
            "verdict": ("-", "`supported`, `not supported` or `inconclusive` by the rule in REPORT.md"),
            "reason": ("-", "why there is no interval, when there is none"),
        },
    ),
    "event_aligned.csv": (
        "Training diagnostics before post-convergence drops of >= 10 points against evaluations without a drop.",
        {
            "variant": _V,
            "diagnostic": ("-", "a train.csv column"),
            "n_drop": ("events", "evaluations after convergence with a drop of >= 10 points"),
            "n_no_drop": ("events", "evaluations after convergence without one"),
            "drop_value": (
                "as the diagnostic",
                "mean over drop events of the diagnostic's mean over the evaluation interval before the evaluation",
            ),
            "no_drop_value": ("as the diagnostic", "the same over events without a drop"),
            "drop_z": ("z", "as drop_value on the diagnostic standardized within the run (after convergence)"),
            "no_drop_z": ("z", "as no_drop_value, standardized"),
            "difference_z": ("z", "drop_z - no_drop_z"),
            "ci_low": ("z", "lower end of the 95% interval, events resampled independently per group (rliable)"),
            "ci_high": ("z", "upper end of that interval"),
        },
    ),
    "relabeling.csv": (
        "H2's relabeling statistics per run over the last 40% of training (train.csv: last batch of each episode).",
        {
            "variant": _V,
            "seed": _S,
            "relabel_goal_dist": ("m", "mean distance between the relabeled goal and the episode's original goal"),
            "relabeled_reward0_frac": ("fraction", "share of relabeled samples with reward 0 (success)"),
            "relabeled_frac": ("fraction", "share of sampled transitions that carry a relabeled goal"),
        },
    ),
    "training_trends.csv": (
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
    "claims.csv": (
        "The paper's claims (PROTOCOL.md), what the study measured, and the verdict.",
        {
            "claim": ("-", "claim number (PROTOCOL.md) and part"),
            "text": ("-", "the claim"),
            "measured": ("-", "what the study measured, as a sentence generated from the numbers"),
            "value": ("varies", "the number the verdict rests on (see measured)"),
            "ci_low": ("varies", "lower end of its 95% interval, where it is a statistic"),
            "ci_high": ("varies", "upper end"),
            "verdict": ("-", "`supported`, `not supported` or `inconclusive`"),
            "rule": ("-", "the rule that turned the numbers into the verdict"),
        },
    ),
    "reachability.csv": (
        "Claim 6: share of sampled goals a scripted proportional controller reaches within 100 steps.",
        {
            "config": ("-", "`stock` FetchReach-v4, or `paper_slide` (initial slide [-0.2, 0.2, 0.0])"),
            "n_goals": ("goals", "goals tried"),
            "n_reached": ("goals", "goals where the env reported success at some step"),
            "fraction": ("fraction", "n_reached / n_goals"),
            "ci_low": ("fraction", "Wilson 95% interval, lower end"),
            "ci_high": ("fraction", "Wilson 95% interval, upper end"),
            "median_steps": ("steps", "median steps to reach, over reached goals"),
        },
    ),
    "reachability_goals.csv": (
        "Claim 6, per goal (also the cache: deleted, it is recomputed by the next build).",
        {
            "config": ("-", "as in reachability.csv"),
            "goal": ("-", "goal index (resets of one env seeded once)"),
            "goal_x": ("m", "goal x, world frame"),
            "goal_y": ("m", "goal y, world frame"),
            "goal_z": ("m", "goal z, world frame"),
            "reached": ("bool", "success within the step budget"),
            "steps_to_reach": ("steps", "first step with success; empty if not reached"),
            "min_distance": ("m", "closest distance between gripper and goal"),
        },
    ),
    "rollouts.csv": (
        "The shipped policies the report renders (study.analysis.report.make_rollouts, study.play.play): the "
        "final actor of one seed of core and of no_her, played on the run's own test goals.",
        {
            "variant": _V,
            "seed": _S,
            "test_episodes": ("episodes", "test episodes played (the run's eval_episodes, its fixed test goals)"),
            "success_rate": ("fraction", "share of them successful at their final step, measured by playing"),
            "last_eval_episode": ("episodes", "episode of the run's last evaluation (evals.csv)"),
            "last_eval_success_rate": ("fraction", "that evaluation's success rate (evals.csv)"),
            "reproduced": ("-", "success_rate == last_eval_success_rate (same goals, weights, forward pass)"),
            "mean_final_distance": ("m", "mean final gripper-goal distance of the played episodes"),
            "shown_episodes": ("episodes", "test episodes in the GIF (the first ones)"),
            "shown_successes": ("episodes", "of those, how many succeed (green frame; red: failure)"),
            "gif": ("-", "the GIF, relative to report/ (empty when rendering failed)"),
            "render_error": ("-", "why rendering failed (empty when it worked; needs MUJOCO_GL=egl offscreen)"),
        },
    ),
    "compute.csv": (
        "What the study cost against what the hardware allows (study.analysis.compute): measured run and "
        "invocation wall times, and the floor from bench/bench.py --floor (results/bench_floor.json).",
        {
            "quantity": ("-", "what the row measures (see `how`)"),
            "value": ("see unit", "its value"),
            "unit": ("-", "s, x (a ratio), runs, jobs or - (text)"),
            "how": ("-", "how the value is computed, and from what"),
        },
    ),
    "runs.csv": (
        "Provenance of every usable run, from its run.json.",
        {
            "variant": _V,
            "seed": _S,
            "config_hash": ("-", "hash of the resolved config (study.config.RunConfig.config_hash)"),
            "code_version": ("-", "training-code version"),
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
            "packages": ("-", "JSON of package versions"),
        },
    ),
    "missing_runs.csv": (
        "Runs of the design that are not in the report, and why.",
        {
            "variant": _V,
            "seed": _S,
            "status": ("-", "`missing` (no run.json) or `rejected` (fails a check)"),
            "reasons": ("-", "the problems found, separated by '; '"),
        },
    ),
}


def check_documented(name: str, df: pd.DataFrame) -> None:
    """Raise if ``name`` or one of its columns is not in the dictionary."""
    if name not in FILES:
        raise KeyError(f"{name} is not in the data dictionary (study/analysis/datadict.py)")
    missing = [c for c in df.columns if c not in FILES[name][1]]
    if missing:
        raise KeyError(f"{name}: columns {missing} are not in the data dictionary (study/analysis/datadict.py)")


def write_readme(path: Path, written: list[str]) -> None:
    """``report/data/README.md`` for the CSVs in ``written`` (in that order)."""
    lines = [
        "# Data dictionary",
        "",
        "Every file here is rebuilt from `results/` (the run folders `runs/**`, `study_log.csv`, `bench_floor.json`) "
        "by `python -m study report` (code: `study/analysis/`).",
        "Empty cells are missing values (not computable: e.g. an interval from fewer than two runs).",
        "Success rates are fractions in [0, 1]; 'points' in the text are percentage points.",
        "",
    ]
    for name in written:
        desc, cols = FILES[name]
        lines += [f"## `{name}`", "", desc, "", "| column | unit | meaning |", "|---|---|---|"]
        lines += [f"| `{c}` | {u} | {m} |" for c, (u, m) in cols.items()]
        lines.append("")
    path.write_text("\n".join(lines))
