"""The pilot's manipulation checks: a moved diagnostic must move by more than its tolerance, a held one stay
within it."""

import dataclasses

import pandas as pd
import pytest

from study import design
from study.pilot import checks


def test_a_moved_diagnostic_passes_beyond_its_tolerance_and_a_held_one_within_it():
    d = design.read_design(design.DESIGNS_DIR / "pilot.toml")
    c = next(c for c in d.comparisons if c.variant == "reward_25mm")
    assert tuple(c.moved) == ("relabeled_reward0_frac",)
    tol = d.rules.held_tolerance["relabeled_frac"]
    late = pd.DataFrame(
        [
            {
                "variant": "core",
                "seed": 42,
                "relabeled_reward0_frac": 0.05,
                "relabeled_frac": 0.5,
                "sample_age_mean": 5,
            },
            {
                "variant": "reward_25mm",
                "seed": 42,
                "relabeled_reward0_frac": 0.05 - 2 * tol,
                "relabeled_frac": 0.5 + 2 * tol,
                "sample_age_mean": 5.5,
            },
        ]
    )
    rows = checks(d, late)
    got = rows[rows["variant"] == "reward_25mm"].set_index("diagnostic")["passes"].to_dict()
    assert got == {"relabeled_reward0_frac": True, "relabeled_frac": False, "sample_age_mean": True}
    late.loc[1, "relabeled_reward0_frac"] = 0.05 - tol / 2  # moved by less than the tolerance: not in force
    rows = checks(d, late)
    assert not rows[(rows["variant"] == "reward_25mm") & (rows["role"] == "moved")]["passes"].any()


def test_the_pilot_design_holds_every_arm_with_accounts_and_its_baseline():
    """The v3 pilot holds every arm of v3 (the planned arms of v4 have their own pilot design)."""
    d = design.read_design(design.DESIGNS_DIR / "pilot.toml")
    judged = [c for c in d.declared_comparisons if getattr(c, "accounts", None) and not c.planned]
    assert judged and all({c.variant, c.baseline} <= set(d.variants) for c in judged)
    assert d.seeds == (42,) and d.overrides["episodes"] == 300 and d.pass_rules == ()


def test_the_v4_pilot_states_its_pass_rules_before_its_runs():
    """reward_40mm and td3_narrow must reach 0.9 success (5 cm) by episode 300 of one seed; reward_curriculum is the
    fallback of reward_40mm under the same rule; every v4 arm's prediction is declared (planned, family v4)."""
    d = design.read_design(design.DESIGNS_DIR / "pilot_v4.toml")
    rules = {r.variant: r for r in d.pass_rules}
    assert set(rules) == {"reward_40mm", "reward_curriculum", "td3_narrow"}
    for r in rules.values():
        assert (r.metric, r.at_least, r.by_episode) == ("success_rate", 0.9, 300)
    assert rules["reward_40mm"].fallback == "reward_curriculum"
    assert d.seeds == (42,) and d.overrides == {"episodes": 300}
    assert "results/pilot_v4" in str(d.results_root) and d.runs_dir != design.get_design("full").runs_dir
    v4 = {c.variant: c for c in d.declared_comparisons if c.family == "v4"}
    assert set(v4) == {
        "reward_40mm",
        "reward_curriculum",
        "td3_narrow",
        "td3_narrow_reservoir",
        "side_collect",
        "wide_collect_core_alpha",
    }
    assert all(c.planned and set(c.predictions) == {"margin", "coverage", "objective"} for c in v4.values())
    assert v4["td3_narrow"].baseline == "td3_wide" and v4["td3_narrow_reservoir"].baseline == "td3_narrow"
    assert v4["td3_narrow"].predictions["objective"] == "same" and v4["td3_narrow"].predictions["coverage"] == "higher"
    assert v4["td3_narrow_reservoir"].predictions["coverage"] == "lower"


def _evals(pairs):
    return pd.DataFrame({"episode": [e for e, _ in pairs], "success_rate": [v for _, v in pairs]})


def test_a_pass_rule_passes_when_the_run_reaches_its_level_by_its_episode():
    from study.pilot import judge

    rule = design.PassRule("reward_40mm", "success_rate", 0.9, 300, passed="go", failed="stop")
    got = judge(rule, _evals([(0, 0.0), (280, 0.85), (300, 0.9), (320, 0.95)]))
    assert (got["outcome"], got["first_reached"], got["best"], got["decides"]) == ("passes", 300, 0.9, "go")
    got = judge(rule, _evals([(0, 0.0), (280, 0.95), (300, 0.6)]))  # reached, then fell: it reached by then
    assert (got["outcome"], got["first_reached"]) == ("passes", 280)
    got = judge(rule, _evals([(0, 0.0), (300, 0.89), (320, 1.0)]))  # after its episode does not count
    assert (got["outcome"], got["best"], got["decides"]) == ("fails", 0.89, "stop")
    assert judge(rule, _evals([(0, 0.0), (200, 0.5)]))["outcome"] == "incomplete"
    assert judge(rule, None)["outcome"] == "not trained"


def test_a_fallback_is_due_only_when_its_rules_variant_fails(tmp_path):
    from study.pilot import fallbacks_due, judge_pass_rules

    d = design.read_design(design.DESIGNS_DIR / "pilot_v4.toml")
    d = dataclasses.replace(d, results_root=tmp_path / "results")  # no run there
    table = judge_pass_rules(d)  # nothing trained: every rule "not trained", no fallback due
    assert set(table["outcome"]) == {"not trained"} and fallbacks_due(d, table) == []
    assert table.set_index("variant").loc["reward_curriculum", "decides"].startswith("piloted only if reward_40mm")
    failed = table.assign(outcome=["fails", "not trained", "passes"])
    assert fallbacks_due(d, failed) == ["reward_curriculum"]
    late = pd.DataFrame(  # the fallback was not piloted: its manipulation checks are left out, not failed
        [
            {"variant": v, "seed": 42, "relabeled_reward0_frac": 0.5, "relabeled_frac": 0.5}
            for v in ("core", "reward_40mm")
        ]
    )
    assert set(checks(d, late)["variant"]) == {"reward_40mm"}


@pytest.mark.parametrize(
    ("rule", "fragment"),
    [
        ('variant = "reward_40mm"\nmetric = "success"\nat_least = 0.9\nby_episode = 300', "not an evals.csv column"),
        ('variant = "per"\nmetric = "success_rate"\nat_least = 0.9\nby_episode = 300', "not in the design's variants"),
        (
            'variant = "reward_40mm"\nmetric = "success_rate"\nat_least = 0.9\nby_episode = 300\nfallback = "core"',
            "has no pass rule of its own",
        ),
        ('variant = "reward_40mm"\nmetric = "success_rate"\nat_least = 0.9\nby_epsiode = 300', "unknown key"),
    ],
)
def test_a_bad_pass_rule_is_refused_with_the_fix(tmp_path, rule, fragment):
    path = tmp_path / "p.toml"
    path.write_text(
        'results = "r"\nreport = "r/report"\nseeds = [42]\nvariants = ["core", "reward_40mm"]\n\n'
        f"[[pass_rule]]\n{rule}\n"
    )
    with pytest.raises(design.DesignError, match=fragment):
        design.read_design(path)


def test_a_collection_arm_is_matched_against_the_behaviour_of_its_schedules_source():
    d = design.read_design(design.DESIGNS_DIR / "pilot.toml")
    tol = d.rules.held_tolerance["entropy"]
    late = pd.DataFrame(
        [
            {"variant": "core", "seed": 42, "behaviour_entropy": -2.0},
            {"variant": "fixed_alpha", "seed": 42, "behaviour_entropy": 2.0},
            {"variant": "wide_collect", "seed": 42, "behaviour_entropy": 2.0 - tol / 2},  # at fixed_alpha's level
            {"variant": "fixed_alpha_narrow", "seed": 42, "behaviour_entropy": -2.0 - 2 * tol},  # below core's
        ]
    )
    rows = checks(d, late)
    matched = rows[rows["role"] == "matched"].set_index("variant")
    assert matched.loc["wide_collect", "baseline"] == "fixed_alpha" and matched.loc["wide_collect", "passes"]
    assert matched.loc["fixed_alpha_narrow", "baseline"] == "core" and not matched.loc["fixed_alpha_narrow", "passes"]


def test_a_collection_arm_is_checked_against_its_schedule_at_the_same_fractions_of_the_run():
    """The ``scheduled`` row: the arm's late behaviour entropy against its schedule read by the fraction of the
    pilot's run over the same last 100 episodes (a 300-episode pilot reads a 500-point schedule's later part)."""
    import numpy as np

    from agents.behaviour import schedule_value
    from study.config import load_config, schedule_path
    from study.entropy_schedule import read_schedule

    d = design.read_design(design.DESIGNS_DIR / "pilot.toml")
    tol = d.rules.held_tolerance["entropy"]
    n = d.overrides["episodes"]
    target = {}
    for arm in ("wide_collect", "fixed_alpha_narrow"):
        values = read_schedule(schedule_path(load_config(arm, 42, d.overrides)))
        assert len(values) != n  # read by fraction, not by episode
        target[arm] = np.mean([schedule_value(values, e, n) for e in range(n - 99, n + 1)])
    late = pd.DataFrame(
        [
            {"variant": "wide_collect", "seed": 42, "behaviour_entropy": target["wide_collect"] + tol / 2},
            {"variant": "fixed_alpha_narrow", "seed": 42, "behaviour_entropy": target["fixed_alpha_narrow"] - 2 * tol},
        ]
    )
    rows = checks(d, late)
    got = rows[rows["role"] == "scheduled"].set_index("variant")
    assert got.loc["wide_collect", "baseline"] == "entropy_fixed_alpha" and got.loc["wide_collect", "passes"]
    assert got.loc["fixed_alpha_narrow", "baseline"] == "entropy_core" and not got.loc["fixed_alpha_narrow", "passes"]
    for arm in target:
        assert got.loc[arm, "baseline_mean"] == pytest.approx(target[arm], rel=1e-12)
