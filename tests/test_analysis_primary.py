"""The primary family's tests against brute force: the exact permutation p-values enumerated split by split, the
Freedman-Lane interaction test enumerated permutation by permutation, Holm by its formula, and each verdict."""

from __future__ import annotations

import itertools
import math
from dataclasses import replace

import numpy as np
import pandas as pd
import pytest

from study import design as design_mod
from study.analysis import comparisons as cmp
from study.analysis import mechanism as mech
from study.analysis import mechanism_section as mech_sec
from study.analysis import primary as prim
from study.analysis import stats as st

FULL = design_mod.get_design("full")
PRIMARY = FULL.primary
FACTORIAL = next(f for f in FULL.declared_factorials if f.name == PRIMARY.factorial)
EPS = 1e-12


def seed(name: str) -> st.TableSeed:
    return st.table_seed(11, name)


def osc_table(values: dict[str, np.ndarray]) -> pd.DataFrame:
    """A per-run oscillation table: one primary-segment row per run of each variant."""
    rows = [
        {"variant": v, "seed": i, "segment": "window", "n_points": 9, "short_term_risk": float(x)}
        for v, xs in values.items()
        for i, x in enumerate(xs)
    ]
    return pd.DataFrame(rows, columns=["variant", "seed", "segment", "n_points", "short_term_risk"])


def brute_p(x: np.ndarray, y: np.ndarray, alternative: str) -> float:
    """The exact permutation p-value of mean(x) - mean(y), every split of the pooled runs enumerated."""
    pool, n = np.concatenate([x, y]), len(x)
    obs = x.mean() - y.mean()
    hits = total = 0
    for c in itertools.combinations(range(len(pool)), n):
        d = pool[list(c)].mean() - np.delete(pool, list(c)).mean()
        total += 1
        if alternative == "two-sided":
            hits += abs(d) >= abs(obs) - EPS
        elif alternative == "greater":
            hits += d >= obs - EPS
        else:
            hits += d <= obs + EPS
    return hits / total


def holm_by_hand(p: list[float]) -> list[float]:
    """Holm's step-down adjusted p-values: the i-th smallest times (k - i), running maximum, capped at 1."""
    k = len(p)
    order = sorted(range(k), key=lambda i: p[i])
    out, running = [0.0] * k, 0.0
    for rank, i in enumerate(order):
        running = max(running, min(1.0, (k - rank) * p[i]))
        out[i] = running
    return out


def test_the_committed_design_names_its_family_and_the_smoke_design_falls_back_to_the_declared_2x2():
    assert PRIMARY.contrasts == (("wide_collect", "core"), ("fixed_alpha_narrow", "fixed_alpha"))
    assert PRIMARY.interaction and PRIMARY.metric == "short_term_risk" and PRIMARY.margin == 0.05
    md = mech.mechanism_design(FULL, 0.9)
    assert md.primary == PRIMARY and md.factorial == FACTORIAL and md.margin == PRIMARY.margin
    smoke = design_mod.get_design("smoke")
    assert smoke.primary is None
    fallback = mech.mechanism_design(smoke, 0.04)
    assert fallback.primary is None and fallback.factorial == FACTORIAL and fallback.margin == 0.04
    assert fallback.contrasts == PRIMARY.contrasts  # the declared one-factor comparisons of the collection
    assert "no [primary]" in fallback.source
    none = mech.mechanism_design(replace(smoke, declared_factorials=()), 0.04)
    assert none.factorial is None and none.contrasts == () and none.cells == ()


def test_the_contrasts_and_holm_against_brute_force():
    rng = np.random.default_rng(5)
    values = {
        "core": 0.30 + 0.05 * rng.standard_normal(5),
        "wide_collect": 0.22 + 0.05 * rng.standard_normal(5),
        "fixed_alpha_narrow": 0.12 + 0.04 * rng.standard_normal(5),
        "fixed_alpha": 0.10 + 0.04 * rng.standard_normal(5),
    }
    tab = prim.primary_table(osc_table(values), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    assert list(tab.columns) == list(prim.PRIMARY_COLUMNS)
    assert list(tab["test"]) == [prim.CONTRAST, prim.CONTRAST, prim.INTERACTION]
    for k, (v, b) in enumerate(PRIMARY.contrasts):
        r = tab.iloc[k]
        x, y = values[v], values[b]
        assert (r["variant"], r["baseline"], r["n_runs"], r["n_runs_baseline"]) == (v, b, 5, 5)
        assert r["difference"] == pytest.approx(x.mean() - y.mean())
        assert r["p_two_sided"] == pytest.approx(brute_p(x, y, "two-sided"))
        assert r["p_min"] == pytest.approx(2 / math.comb(10, 5))
        m = PRIMARY.margin
        tost = max(brute_p(x + m, y, "greater"), brute_p(x - m, y, "less"))
        assert r["p_tost"] == pytest.approx(tost)
        assert r["ci_low"] < r["difference"] < r["ci_high"]
    assert list(tab["p_adjusted"]) == pytest.approx(holm_by_hand(list(tab["p_two_sided"])))
    assert list(tab["p_tost_adjusted"]) == pytest.approx(holm_by_hand(list(tab["p_tost"])))
    m = {v: x.mean() for v, x in values.items()}
    inter = tab.iloc[2]
    want = (m["fixed_alpha"] - m["fixed_alpha_narrow"]) - (m["wide_collect"] - m["core"])
    assert inter["difference"] == pytest.approx(want)
    assert inter["label"] == "(fixed_alpha - fixed_alpha_narrow) - (wide_collect - core)"
    assert inter["ci_low"] < inter["difference"] < inter["ci_high"]
    # the same rows again from the same seed: the table is a function of its data and seed
    again = prim.primary_table(osc_table(values), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    pd.testing.assert_frame_equal(tab, again)


def brute_interaction_p(values: dict, weights: dict, alternative: str, null: float) -> float:
    """Freedman-Lane by its definition: the additive fit of the data with ``null`` taken out, its residuals put in
    every order (all N! permutations), the difference of differences of the cell means recomputed each time."""
    keys = [(1, 1), (1, 2), (2, 1), (2, 2)]
    y = np.concatenate([values[k] for k in keys]).astype(float)
    cell = np.concatenate([[i] * len(values[k]) for i, k in enumerate(keys)])
    plus = next(k for k in keys if weights[k] == 1)
    y = y - null * (cell == keys.index(plus))
    x = np.stack([np.ones(len(y)), np.isin(cell, (2, 3)), np.isin(cell, (1, 3))], axis=1).astype(float)
    fitted = x @ np.linalg.lstsq(x, y, rcond=None)[0]
    resid = y - fitted

    def dod(z: np.ndarray) -> np.ndarray:  # z: (..., N) -> (...,)
        return sum(weights[k] * z[..., cell == i].mean(axis=-1) for i, k in enumerate(keys))

    obs = float(dod(y))
    assert float(dod(fitted)) == pytest.approx(0.0, abs=1e-12)  # the additive fit has no interaction
    perms = np.array(list(itertools.permutations(range(len(y)))))  # every order of the N residuals
    d = dod(fitted[None, :] + resid[perms])
    if alternative == "two-sided":
        return float(np.mean(np.abs(d) >= abs(obs) - EPS))
    if alternative == "greater":
        return float(np.mean(d >= obs - EPS))
    return float(np.mean(d <= obs + EPS))


def test_the_interaction_test_against_every_permutation_and_its_random_version():
    rng = np.random.default_rng(2)
    values = {k: rng.normal(0.2 * k[0] + 0.1 * k[1], 0.05, 2) for k in ((1, 1), (1, 2), (2, 1), (2, 2))}
    values[(2, 2)] = values[(2, 2)] + 0.08  # an interaction
    fc = cmp.FactorialCells(["n", "w"], ["l", "f"], values, {(1, 1): "a", (1, 2): "b", (2, 1): "c", (2, 2): "d"})
    w = prim.interaction_weights(fc, ("c", "a"))  # the A move at B's first level, as the full design's first contrast
    assert w == {(2, 2): 1, (1, 2): -1, (2, 1): -1, (1, 1): 1}
    assert prim.interaction_weights(fc, ("a", "c")) == {k: -s for k, s in w.items()}
    assert prim.interaction_weights(fc, ("b", "a")) == {(2, 2): 1, (2, 1): -1, (1, 2): -1, (1, 1): 1}
    with pytest.raises(ValueError, match="moves both"):
        prim.interaction_weights(fc, ("d", "a"))
    assert prim.n_assignments([2, 2, 2, 2]) == 2520
    for alternative, null in (("two-sided", 0.0), ("greater", -0.05), ("less", 0.05), ("greater", 0.0)):
        want = brute_interaction_p(values, w, alternative, null)
        got = prim.interaction_p(values, w, alternative, null)
        assert got == pytest.approx(want), (alternative, null)
        sampled = prim.interaction_p(values, w, alternative, null, seed("fl"), exact_limit=0, permutations=50_000)
        assert abs(sampled - want) < 4 * math.sqrt(want * (1 - want) / 50_000) + 2e-5, (alternative, null)
    tost = prim.interaction_tost_p(values, w, 0.05)
    assert tost == pytest.approx(
        max(brute_interaction_p(values, w, "greater", -0.05), brute_interaction_p(values, w, "less", 0.05))
    )
    assert math.isnan(prim.interaction_p({**values, (1, 2): values[(1, 2)][:1]}, w, "two-sided"))


def test_the_interaction_test_holds_its_level_under_large_main_effects_and_finds_a_planted_interaction():
    rng = np.random.default_rng(9)
    w = {(2, 2): 1, (1, 2): -1, (2, 1): -1, (1, 1): 1}

    def draw(interaction: float) -> dict:
        means = {(1, 1): 0.0, (1, 2): 1.0, (2, 1): 2.0, (2, 2): 3.0 + interaction}  # main effects of 1 and 2 sd
        return {k: m + rng.standard_normal(4) for k, m in means.items()}

    null = [prim.interaction_p(draw(0.0), w, "two-sided", 0.0, i, permutations=2000) for i in range(300)]
    assert 0.02 < np.mean(np.array(null) < 0.05) < 0.10  # about the nominal 5%: 300 draws, binomial sd 1.3 points
    planted = [prim.interaction_p(draw(3.0), w, "two-sided", 0.0, i, permutations=2000) for i in range(50)]
    assert np.mean(np.array(planted) < 0.05) > 0.6  # 4 runs a cell, an interaction of 3 sd: power about 0.8


def test_each_verdict_branch_on_planted_runs():
    jitter = np.array([0.0, 0.001, -0.001, 0.0005, -0.0005])
    large = {
        "core": 0.30 + jitter,
        "wide_collect": 0.05 + jitter,
        "fixed_alpha_narrow": 0.30 + jitter,
        "fixed_alpha": 0.30 + jitter,
    }
    tab = prim.primary_table(osc_table(large), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    assert list(tab["verdict"]) == [prim.DIFFERS, f"{prim.EQUIVALENT} ±0.05", prim.DIFFERS]
    assert tab.at[0, "difference"] == pytest.approx(-0.25) and tab.at[2, "difference"] == pytest.approx(0.25)
    same = {v: 0.20 + jitter for v in large}
    tab = prim.primary_table(osc_table(same), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    assert (tab["verdict"] == f"{prim.EQUIVALENT} ±0.05").all()
    assert (tab["p_tost_adjusted"] < 0.05).all() and (tab["p_adjusted"] > 0.05).all()
    noisy = {v: 0.2 + 0.3 * np.random.default_rng(i).standard_normal(5) for i, v in enumerate(large)}
    tab = prim.primary_table(osc_table(noisy), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    assert (tab["verdict"] == prim.NOT_SEPARATED).all()
    # a PARTIAL study: one cell without runs, another with one; the second contrast is still tested
    partial = {"core": large["core"], "fixed_alpha_narrow": large["fixed_alpha_narrow"], "fixed_alpha": large["core"]}
    partial["wide_collect"] = np.array([0.05])
    tab = prim.primary_table(osc_table(partial), PRIMARY, FACTORIAL, 2000, seed("primary"), 0.05)
    assert list(tab["verdict"]) == [prim.WAITING, f"{prim.EQUIVALENT} ±0.05", prim.WAITING]
    assert tab["p_adjusted"].isna().tolist() == [True, False, True]
    # the waiting tests keep their places at p = 1: Holm over three tests
    assert tab.at[1, "p_tost_adjusted"] == pytest.approx(min(1.0, 3 * tab.at[1, "p_tost"]))
    assert tab.at[0, "runs"] == "1 vs 5" and tab.at[2, "runs"] == "5 / 5 / 1 / 5"


def test_the_verdict_rule_and_its_text():
    v = prim.primary_verdict
    assert v(1, 0.0, 0.1, 0.2, 0.0, 0.05, 0.05) == prim.WAITING
    assert v(10, 0.01, 0.1, 0.2, 1.0, 0.05, 0.05) == prim.DIFFERS
    assert v(10, 0.01, -0.2, -0.1, 1.0, 0.05, 0.05) == prim.DIFFERS
    assert v(10, 0.01, -0.1, 0.2, 1.0, 0.05, 0.05) == prim.NOT_SEPARATED  # the interval straddles 0
    assert v(10, 0.01, -0.1, 0.2, 0.01, 0.05, 0.05) == f"{prim.EQUIVALENT} ±0.05"
    assert v(10, 0.01, 0.01, 0.02, 0.01, 0.05, 0.05) == prim.DIFFERS  # differs comes first
    assert v(10, 0.2, -0.1, 0.2, 0.06, 0.05, 0.05) == prim.NOT_SEPARATED
    text = prim.primary_rule("holm", 0.05)
    assert "corrected together by Holm" in text and "p < 0.05" in text and "approximate" in text
    for word in (prim.DIFFERS, prim.EQUIVALENT, prim.NOT_SEPARATED, prim.WAITING):
        assert f"*{word}" in text


def test_a_design_without_primary_has_an_empty_family():
    o = osc_table({v: np.full(3, 0.2) for v in FACTORIAL.variants})
    empty = prim.primary_table(o, None, FACTORIAL, 100, seed("primary"), 0.05)
    assert empty.empty and list(empty.columns) == list(prim.PRIMARY_COLUMNS)
    assert mech_sec.primary_context(empty) is None


def test_the_post_hoc_flag_follows_the_runs_code_versions():
    values = {v: np.full(3, 0.2) + 0.01 * np.arange(3) for v in FACTORIAL.variants}
    runs = pd.DataFrame(
        [{"variant": v, "seed": s, "code_version": 3} for v in FACTORIAL.variants for s in range(3)]
        + [{"variant": "no_her", "seed": 0, "code_version": 2}]
    )
    tab = prim.primary_table(osc_table(values), PRIMARY, FACTORIAL, 100, seed("p"), 0.05, runs)
    assert not tab["post_hoc"].any()
    runs.loc[runs["variant"] == "fixed_alpha", "code_version"] = 2
    tab = prim.primary_table(osc_table(values), PRIMARY, FACTORIAL, 100, seed("p"), 0.05, runs)
    assert tab["post_hoc"].tolist() == [False, True, True]
