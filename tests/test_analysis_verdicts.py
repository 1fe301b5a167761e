"""Verdicts from the design's comparisons and the claims' rules, on constructed per-run tables."""

import math

import numpy as np
import pandas as pd
import pytest

from study.analysis import claims as cl
from study.analysis import comparisons as cmp
from study.analysis import inference as inf
from study.analysis import previous
from study.design import Comparison, DoseResponse, Factorial

CORE = [0.20, 0.25, 0.22, 0.18, 0.24]


def _osc(values: dict[str, list[float]], segment: str = "window") -> pd.DataFrame:
    rows = []
    for v, xs in values.items():
        for i, x in enumerate(xs):
            for seg in (segment, "window_all", "post"):
                rows.append(
                    {
                        "variant": v,
                        "seed": i,
                        "segment": seg,
                        "short_term_risk": x,
                        "drop_rate": x / 2,
                        "long_term_risk": x,
                        "std": x / 3,
                    }
                )
    return pd.DataFrame(rows)


def _late(values: dict[str, dict[str, list[float]]]) -> pd.DataFrame:
    rows = []
    for v, cols in values.items():
        n = len(next(iter(cols.values())))
        for i in range(n):
            rows.append({"variant": v, "seed": i, **{c: xs[i] for c, xs in cols.items()}})
    return pd.DataFrame(rows)


AGE = {"sample_age_mean": [25.0, 24.0, 25.5, 24.5, 25.0], "relabeled_frac": [0.50, 0.49, 0.51, 0.50, 0.50]}
OLD = {"sample_age_mean": [220.0, 230.0, 225.0, 228.0, 222.0], "relabeled_frac": [0.50, 0.51, 0.50, 0.49, 0.50]}
H1 = Comparison(
    "H1", "old transitions", "large_buffer", "core", "history", "higher", ("sample_age_mean",), ("relabeled_frac",)
)


def _evaluate(osc_values, late_values, comparisons, design_variants=None):
    o, late = _osc(osc_values), _late(late_values)
    m = cmp.manipulation_checks(late, comparisons, 300, 0)
    variants = design_variants or list(osc_values)
    c = cmp.evaluate_comparisons(o, comparisons, variants, m, 300, 0)
    return c[c["primary"]].set_index(["variant", "baseline"]), m


def test_a_reversed_one_factor_comparison():
    prim, m = _evaluate(
        {"core": CORE, "large_buffer": [c - 0.2 for c in CORE]}, {"core": AGE, "large_buffer": OLD}, [H1]
    )
    r = prim.loc[("large_buffer", "core")]
    assert r["verdict"] == inf.REVERSED and r["manipulation"] == "pass"
    assert r["p_two_sided"] == pytest.approx(2 / 252) and r["p_predicted"] == pytest.approx(1.0)
    assert m["passes"].all() and set(m["role"]) == {"moved", "held"}


def test_a_supported_one_factor_comparison():
    prim, _ = _evaluate(
        {"core": CORE, "large_buffer": [c + 0.2 for c in CORE]}, {"core": AGE, "large_buffer": OLD}, [H1]
    )
    r = prim.loc[("large_buffer", "core")]
    assert r["verdict"] == inf.SUPPORTED and r["p_predicted"] == pytest.approx(1 / 252)
    assert r["mde"] > 0 and r["runs_for_margin"] >= 2


def test_a_failed_manipulation_check_leaves_the_comparison_untested():
    prim, m = _evaluate(
        {"core": CORE, "large_buffer": [c + 0.2 for c in CORE]}, {"core": AGE, "large_buffer": AGE}, [H1]
    )
    r = prim.loc[("large_buffer", "core")]
    assert r["verdict"] == inf.UNTESTED and "manipulation check fails (sample_age_mean)" in r["reason"]
    assert r["manipulation"] == "fail: sample_age_mean"
    assert not m.set_index("diagnostic").loc["sample_age_mean", "passes"]


def test_a_held_diagnostic_that_moves_fails():
    moved_share = dict(OLD, relabeled_frac=[0.8] * 5)
    _, m = _evaluate({"core": CORE, "large_buffer": CORE}, {"core": AGE, "large_buffer": moved_share}, [H1])
    assert not m.set_index("diagnostic").loc["relabeled_frac", "passes"]


def test_a_held_scalar_passes_inside_the_baselines_per_seed_range_or_within_its_tolerance():
    h3 = Comparison("H3", "entropy", "low", "core", "adaptation removed", "lower", (), ("alpha", "entropy"))
    core = {"alpha": [0.0103, 0.0151, 0.0130, 0.0119, 0.0212], "entropy": [-4.00, -3.99, -3.97, -4.15, -3.88]}
    inside = {"alpha": [0.0150] * 5, "entropy": [-3.95, -3.90, -4.00, -4.05, -3.98]}
    m = cmp.manipulation_checks(_late({"core": core, "low": inside}), [h3], 200, 0).set_index("diagnostic")
    assert m["passes"].all()  # 10% relative would fail alpha (0.0150 vs mean 0.0143 is 5%: passes either way)
    assert m.loc["alpha", "baseline_min"] == pytest.approx(0.0103)
    assert m.loc["alpha", "baseline_max"] == pytest.approx(0.0212)
    below = {"alpha": [0.0100] * 5, "entropy": [-3.46] * 5}  # alpha just under the range, entropy 0.54 nats above
    m = cmp.manipulation_checks(_late({"core": core, "low": below}), [h3], 200, 0).set_index("diagnostic")
    assert not m["passes"].any()
    tol = {"alpha": 0.005, "entropy": 0.6}  # tolerances in the diagnostics' own units
    m = cmp.manipulation_checks(_late({"core": core, "low": below}), [h3], 200, 0, tol).set_index("diagnostic")
    assert m["passes"].all() and m.loc["entropy", "tolerance"] == 0.6
    m = cmp.manipulation_checks(_late({"core": core, "low": below}), [h3], 200, 0, {"entropy": 0.5})
    assert not m.set_index("diagnostic").loc["entropy", "passes"]


def test_a_moved_scalar_must_leave_the_baselines_range():
    c = Comparison("H1", "old", "big", "core", "history", "higher", ("sample_age_mean",), ())
    near = {"sample_age_mean": [25.2, 25.4, 25.3, 25.1, 25.3]}  # the interval excludes 0, but inside the range
    assert not cmp.manipulation_checks(_late({"core": AGE, "big": near}), [c], 200, 0)["passes"].iloc[0]
    assert cmp.manipulation_checks(_late({"core": AGE, "big": OLD}), [c], 200, 0)["passes"].iloc[0]


def test_a_weak_diagnostic_is_labelled():
    c = Comparison("H2", "goals", "fut", "fin", "source", "lower", ("relabel_goal_dist",), ())
    late = _late({"fin": {"relabel_goal_dist": [0.03] * 5}, "fut": {"relabel_goal_dist": [0.031] * 5}})
    assert "weak" in cmp.manipulation_checks(late, [c], 100, 0)["note"].iloc[0]


def test_comparisons_are_corrected_within_their_family_only():
    hi = [c + 0.3 for c in CORE]
    comps = [Comparison("H1", "q", f"v{i}", "core", "f", "higher", (), ()) for i in range(3)] + [
        Comparison("H9", "q", "w", "core", "f", "higher", (), ())
    ]
    o = _osc({"core": CORE, "v0": hi, "v1": CORE[::-1], "v2": CORE, "w": hi})
    m = cmp.manipulation_checks(_late({v: AGE for v in ("core", "v0", "v1", "v2", "w")}), comps, 100, 0)
    c = cmp.evaluate_comparisons(o, comps, ["core", "v0", "v1", "v2", "w"], m, 100, 0)
    prim = c[c["primary"]].set_index("variant")
    assert prim.loc["v0", "family_size"] == 3 and prim.loc["w", "family_size"] == 1
    assert prim.loc["v0", "p_adjusted"] == pytest.approx(3 * 2 / 252)  # Holm: the smallest p times 3
    assert prim.loc["w", "p_adjusted"] == pytest.approx(2 / 252)
    assert prim.loc["v0", "verdict"] == prim.loc["w", "verdict"] == inf.SUPPORTED
    alone = cmp.evaluate_comparisons(o, comps[:3], ["core", "v0", "v1", "v2"], m, 100, 0)
    a = alone[alone["primary"]].set_index("variant")
    assert a.loc["v0", "p_adjusted"] == prim.loc["v0", "p_adjusted"]  # adding family H9 changed nothing in H1


def test_a_second_factor_and_absent_variants_leave_comparisons_untested():
    h3 = Comparison("H3", "entropy", "fixed_alpha", "core", "temperature", "lower", (), (), "the temperature's level")
    h2 = Comparison("H2", "goal mismatch", "future_k1", "final_k1", "goal source", "lower", (), ())
    prim, _ = _evaluate(
        {"core": CORE, "fixed_alpha": [0.0] * 5},
        {"core": AGE, "fixed_alpha": AGE},
        [h3, h2],
        design_variants=["core", "fixed_alpha", "final_k1"],
    )
    r = prim.loc[("fixed_alpha", "core")]
    assert r["verdict"] == inf.UNTESTED and r["reason"].startswith("also moves")
    assert r["p_predicted"] == pytest.approx(1 / 252)  # the numbers are still reported
    r = prim.loc[("future_k1", "final_k1")]
    assert r["verdict"] == inf.UNTESTED and r["status"] == cmp.NOT_IN_STUDY and "future_k1" in r["reason"]


def test_a_variant_of_the_design_without_runs_is_untested():
    prim, _ = _evaluate({"core": CORE}, {"core": AGE}, [H1], design_variants=["core", "large_buffer"])
    assert prim.loc[("large_buffer", "core"), "status"] == "no usable runs yet"


def test_every_metric_and_both_windows_are_tested():
    o = _osc({"core": CORE, "large_buffer": [c + 0.2 for c in CORE]})
    m = cmp.manipulation_checks(_late({"core": AGE, "large_buffer": OLD}), [H1], 100, 0)
    c = cmp.evaluate_comparisons(o, [H1], ["core", "large_buffer"], m, 100, 0)
    assert set(zip(c["segment"], c["metric"], strict=True)) == {
        (s, x) for s in ("window", "window_all", "post") for x in cmp.METRICS
    }
    assert c["primary"].sum() == 1 and "dispersion_iqr" not in set(c["metric"])


def test_screen_names_lower_higher_and_unmeasured():
    o = _osc({"core": CORE, "a": [0.0] * 5, "b": [c + 0.3 for c in CORE], "c": CORE[::-1], "d": [math.nan] * 5})
    sc = cmp.screen(o, ["core", "a", "b", "c", "d"], "core", 200, 0)
    w = sc[sc["segment"] == "window"].set_index("variant")
    assert w["effect"].to_dict() == {"a": cmp.LOWER, "b": cmp.HIGHER, "c": cmp.NO_DIFFERENCE, "d": cmp.NOT_MEASURED}
    # Benjamini-Hochberg over the three measured variants: 2/252 for a and b survive at ranks 1-2 of 3
    assert w.loc["a", "p_adjusted"] == pytest.approx(1.5 * 2 / 252) and w.loc["a", "survives"]
    assert "Benjamini-Hochberg over 3 tests" in w.loc["a", "correction"]


def test_a_screen_result_below_005_that_does_not_survive_the_correction_says_so():
    # 'e' has 2 runs (smallest p 1/21 = 0.048, reached); with 11 variants at p = 1 it is not significant after BH
    values = {"core": CORE, "e": [0.9, 0.95]} | {f"n{i}": CORE for i in range(11)}
    sc = cmp.screen(_osc(values), list(values), "core", 200, 0)
    e = sc[(sc["segment"] == "window") & (sc["variant"] == "e")].iloc[0]
    assert e["p_two_sided"] == pytest.approx(1 / 21) and e["effect"] == cmp.NOT_AFTER_CORRECTION


def test_factorial_table_of_known_cells_and_absent_cells():
    f = Factorial(
        "HER",
        "goal source",
        "share",
        {("final", "0.5"): "a", ("final", "0.8"): "b", ("future", "0.5"): "c", ("future", "0.8"): "d"},
    )
    o = _osc({"a": [0.0] * 5, "b": [1.0] * 5, "c": [2.0] * 5, "d": [5.0] * 5})
    full = cmp.factorial_table(o, [f], ["a", "b", "c", "d"], 100, 0)
    t = full[full["segment"] == "window"].set_index("effect")
    assert t.loc["main_a", "value"] == pytest.approx(3.0) and t.loc["main_b", "value"] == pytest.approx(2.0)
    assert t.loc["interaction", "value"] == pytest.approx(2.0) and (t["status"] == "tested").all()
    assert t.loc["b_at_a1", "value"] == pytest.approx(1.0) and t.loc["b_at_a2", "value"] == pytest.approx(3.0)
    assert t.loc["main_a", "label"] == "goal source: future - final"
    assert "a (5 runs)" in t.loc["main_a", "cells"]
    assert (t["note"] == "").all()
    absent = cmp.factorial_table(o[o.variant != "d"], [f], ["a", "b", "c"], 100, 0)
    assert absent["status"].iloc[0] == f"{cmp.NOT_IN_STUDY}: d" and absent["value"].isna().all()


def test_a_factorial_level_whose_two_cells_are_at_the_floor_carries_no_information():
    f = Factorial(
        "T",
        "level",
        "temperature",
        {("low", "fixed"): "a", ("low", "learned"): "b", ("high", "fixed"): "c", ("high", "learned"): "d"},
    )
    o = _osc({"a": [0.3] * 5, "b": CORE, "c": [0.0] * 5, "d": [0.0] * 5})
    t = cmp.factorial_table(o, [f], ["a", "b", "c", "d"], 100, 0)
    t = t[t["segment"] == "window"].set_index("effect")
    assert t.loc["b_at_a2", "note"] == cmp.AT_FLOOR_NOTE and t.loc["b_at_a1", "note"] == ""
    assert t.loc["b_at_a1", "value"] == pytest.approx(np.mean(CORE) - 0.3)


def test_dose_response_tables():
    dr = DoseResponse("H1", ("core", "buffer_20k", "large_buffer"), (50, 100, 500), "episodes of history held")
    o = _osc({"core": CORE, "large_buffer": [0.0] * 5})
    late = _late({"core": AGE, "large_buffer": OLD})
    per, agg = cmp.dose_response_tables(o, late, [dr], 100, 0)
    assert len(per) == 10 and set(per["variant"]) == {"core", "large_buffer"}
    a = agg.set_index("variant")
    assert a.loc["buffer_20k", "n_runs"] == 0 and a.loc["core", "value"] == pytest.approx(np.mean(CORE))
    assert a.loc["large_buffer", "sample_age_mean"] == pytest.approx(np.mean(OLD["sample_age_mean"]))


def test_late_means_average_the_last_episodes():
    train = pd.DataFrame(
        {"variant": "v", "seed": 1, "episode": np.arange(1, 201), "alpha": np.r_[np.ones(100), np.zeros(100)]}
    )
    late = cmp.late_means(train, ("alpha", "not_a_column"))
    assert late["alpha"].iloc[0] == 0.0 and list(late.columns) == ["variant", "seed", "alpha"]


# -- claims --------------------------------------------------------------------------------------------------
def _final(value=0.93):
    return pd.DataFrame(
        [
            {
                "variant": "core",
                "metric": "last5",
                "aggregate": "iqm",
                "value": value,
                "ci_low": 0.9,
                "ci_high": 0.95,
                "n_runs": 3,
            }
        ]
    )


def test_claim_final_uses_the_fixed_goals_not_five_repeats():
    good = pd.DataFrame({"variant": "core", "seed": [3, 10, 42], "final_last5": [0.92, 0.95, 0.91]})
    assert cl.claim_final(good, _final(), (3, 10, 42), eval_episodes=100)[0]["verdict"] == cl.SUPPORTED
    assert previous._claim_count(pd.Series(cl.claim_final(good, _final(), (3, 10, 42), eval_episodes=100)[0])) == (
        "3 seeds"
    )
    assert cl.claim_final(good, _final(), (3, 10, 42, 800), eval_episodes=100)[0]["verdict"] == cl.INCONCLUSIVE
    # Over 100 goals the Wilson interval of 0.85 reaches 0.9 (over 5 x 100 it would not): within what 100 goals explain.
    assert cl.claim_final(good.assign(final_last5=[0.92, 0.95, 0.85]), _final(), eval_episodes=100)[0]["verdict"] == (
        cl.INCONCLUSIVE
    )
    short = cl.claim_final(good.assign(final_last5=[0.92, 0.95, 0.70]), _final(), eval_episodes=100)[0]
    assert short["verdict"] == cl.NOT_SUPPORTED and "seed(s) 42 below 90%" in short["measured"]
    fresh = pd.DataFrame({"variant": "core", "seed": [3], "fresh_success_rate": [0.9]})
    assert "fresh goals: 90%" in cl.claim_final(good, _final(), eval_episodes=100, fresh=fresh)[0]["measured"]


def _curves(means):
    return pd.DataFrame(
        {
            "variant": "core",
            "episode": np.arange(len(means)) * 20 + 240,
            "mean": means,
            "iqm": means,
            "ci_low": 0,
            "ci_high": 1,
            "n_runs": 2,
        }
    )


def _speed(means, seeds=(42, 1000)):
    per_run = pd.DataFrame({"variant": "core", "seed": [42, 1000], "episodes_to_threshold": [240.0, np.nan]})
    return {r["claim"]: r for r in cl.claim_speed(per_run, _curves(means), seeds)}


def test_claim_speed_mean_is_judged_by_both_readings():
    rows = _speed([0.8, 0.91, 0.95, 0.97])  # episodes 240, 260, ...: first >= 0.9 at 260 and stays
    assert rows["2 (mean, stays above)"]["verdict"] == cl.SUPPORTED and rows["2 (mean, stays above)"]["value"] == 260
    assert (
        rows["2 (mean, first crossing)"]["verdict"] == cl.SUPPORTED and rows["2 (mean, first crossing)"]["value"] == 260
    )
    assert rows["2 (seed 42)"]["verdict"] == rows["2 (seed 1000)"]["verdict"] == cl.DESCRIPTIVE
    # the previous-study section reads the seeds a claim rests on from this text: a rewording must keep them readable
    assert previous._claim_count(pd.Series(rows["2 (mean, first crossing)"])) == "2 seeds"
    # above 0.9 at 260, then below again at the end: first crossing in time, but it does not stay
    dips = _speed([0.8, 0.95, 0.85, 0.97, 0.85])
    assert dips["2 (mean, stays above)"]["verdict"] == cl.NOT_SUPPORTED
    assert "below 0.9 at 2 of the 4 evaluations" in dips["2 (mean, stays above)"]["measured"]
    assert (
        dips["2 (mean, first crossing)"]["verdict"] == cl.SUPPORTED and dips["2 (mean, first crossing)"]["value"] == 260
    )
    late = _speed([0.5] * 6 + [0.95])  # first (and from then on) at 360: beyond 250 + 60 either way
    assert late["2 (mean, stays above)"]["verdict"] == late["2 (mean, first crossing)"]["verdict"] == cl.NOT_SUPPORTED
    edge = _speed([0.5, 0.5, 0.5, 0.95, 0.5, 0.95])  # first at 300 (within 310), stays only from 340
    assert (
        edge["2 (mean, first crossing)"]["verdict"] == cl.SUPPORTED
        and edge["2 (mean, stays above)"]["verdict"] == cl.NOT_SUPPORTED
    )
    missing = _speed([0.95] * 4, seeds=(42, 1000, 3))
    assert (
        missing["2 (mean, stays above)"]["verdict"] == missing["2 (mean, first crossing)"]["verdict"] == cl.INCONCLUSIVE
    )


def test_claim_oscillation_counts_runs_beyond_noise_on_the_window():
    rows = []
    for seed, flagged in ((3, True), (10, True), (42, False)):
        for seg in ("window", "post"):
            rows.append(
                {
                    "variant": "core",
                    "seed": seed,
                    "segment": seg,
                    "p_value": 0.001,
                    "flagged": flagged,
                    "drop_rate": 0.2,
                    "n_drops": 2,
                    "min": 0.5,
                    "max": 1.0,
                    "excess_sd": 0.1,
                    "std": 0.1,
                    "start_episode": 240.0,
                }
            )
    osc = pd.DataFrame(rows)
    got = {r["claim"]: r["verdict"] for r in cl.claim_oscillation(osc, (300, 500))}
    assert got == {"3": cl.SUPPORTED, "3 (seed 10)": cl.DESCRIPTIVE}
    assert previous._claim_count(pd.Series(cl.claim_oscillation(osc, (300, 500))[0])) == "3 runs"
    none = cl.claim_oscillation(osc.assign(flagged=False), (300, 500))[0]
    assert none["verdict"] == cl.NOT_SUPPORTED


def test_claim_reachability_rule():
    from study.analysis.reachability import wilson

    def row(config, k, base=(0.0, 0.0)):
        lo, hi = wilson(k, 1000)
        return {
            "config": config,
            "n_goals": 1000,
            "n_reached": k,
            "fraction": k / 1000,
            "ci_low": lo,
            "ci_high": hi,
            "base_x": base[0],
            "base_y": base[1],
            "base_z": 0.0,
            "goal_to_base": 1.5,
        }

    def summary(fix, bug=175, base=(0.0, 0.0)):
        return pd.DataFrame(
            [
                row("stock", 1000, (0.405, 0.48)),
                row("paper_slide", 1000, (-0.2, 0.2)),
                row("v3_reset", bug, base),
                row("v3_reset_paper_slide", fix, base),
            ]
        )

    assert cl.claim_reachability(summary(1000))[0]["verdict"] == cl.SUPPORTED
    assert cl.claim_reachability(summary(900))[0]["verdict"] == cl.NOT_SUPPORTED
    assert cl.claim_reachability(summary(985))[0]["verdict"] == cl.INCONCLUSIVE
    # vacuous: the rebuilt v3 reaches every goal without the fix
    assert cl.claim_reachability(summary(1000, bug=1000))[0]["verdict"] == cl.INCONCLUSIVE
    # a rebuild whose base is not at the origin after reset is not v3
    assert cl.claim_reachability(summary(1000, base=(0.405, 0.48)))[0]["verdict"] == cl.INCONCLUSIVE
    v4_only = summary(1000).iloc[:2]
    only = cl.claim_reachability(v4_only)[0]
    assert only["verdict"] == cl.INCONCLUSIVE and "has not rebuilt v3" in only["measured"]
    empty = pd.DataFrame(columns=["config", "n_goals", "n_reached", "fraction", "ci_low", "ci_high"])
    assert cl.claim_reachability(empty)[0]["verdict"] == cl.INCONCLUSIVE
