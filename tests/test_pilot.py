"""The pilot's manipulation checks: a moved diagnostic must move by more than its tolerance, a held one stay
within it."""

import pandas as pd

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
    d = design.read_design(design.DESIGNS_DIR / "pilot.toml")
    judged = [c for c in d.declared_comparisons if getattr(c, "accounts", None)]
    assert judged and all({c.variant, c.baseline} <= set(d.variants) for c in judged)
    assert d.seeds == (42,) and d.overrides["episodes"] == 300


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
