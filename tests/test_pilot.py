"""The pilot's manipulation checks: a moved diagnostic must move by more than its tolerance, a held one stay
within it."""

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
