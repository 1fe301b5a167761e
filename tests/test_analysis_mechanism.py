"""The mechanism tables against brute force and constructed answers, on synthetic instrumented run folders."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study.analysis import load
from study.analysis import mechanism as mech
from study.analysis import mechanism_figures as mech_fig
from study.analysis import mechanism_section as mech_sec
from study.analysis import oscillation as osc
from study.analysis import primary as prim
from study.analysis import stats as st
from study.analysis.analyze import evaluations_table
from study.config import load_config


def seed(name: str) -> st.TableSeed:
    return st.table_seed(7, name)


FULL = design_mod.get_design("full")
"""The committed full design: its [primary] family and the declared collection x objective factorial."""
TWO_BY_TWO = mech.mechanism_design(FULL, 0.05)
CELLS = TWO_BY_TWO.factorial
ARMS = TWO_BY_TWO.contrasts


def converged_curve(n_evals: int, drop_at: tuple[int, ...] = (), drop: float = 0.2) -> np.ndarray:
    """A curve at 1.0 from the second evaluation on, with drops of ``drop`` at the given evaluations."""
    x = np.ones(n_evals)
    x[0] = 0.0
    for t in drop_at:
        x[t] = 1.0 - drop
    return x


def study(tmp_path, monkeypatch, variants, instruments, seeds=sy.SEEDS, success=None, **design):
    """A synthetic study of ``variants``; ``instruments``: variant -> sy.Instruments or None (v2-like run);
    ``design``: more fields of the synthetic design."""
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_mechanism_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(tmp_path, variants=variants, seeds=seeds, **design)
    for v, s in d.runs():
        inst = instruments.get(v)
        sy.write_run(
            d, v, s, success=None if success is None else success(v, s), instruments=inst, eval_goals=inst is not None
        )
    data = sy.read_study(d)
    ev = evaluations_table(data, d.window)
    o = osc.per_run(data.evals, d.window, seed("oscillation_per_run"))
    return d, data, ev, o


def test_threshold_success_two_ways_and_the_protocol_threshold_is_evals_csv(tmp_path, monkeypatch):
    inst = {"core": sy.Instruments(drop_kind="shift"), "fixed_alpha": sy.Instruments(drop_kind="few")}
    d, data, ev, o = study(tmp_path, monkeypatch, ("core", "fixed_alpha"), inst)
    t = mech.tables(data, ev, o, 200, seed, 0.05)
    per = t["mechanism_threshold_runs"]
    conv = mech.converged_runs(o)
    assert len(per) and set(zip(per["variant"], per["seed"], strict=True)) <= conv
    for (v, s), g in per.groupby(["variant", "seed"]):
        goals = pd.read_csv(d.run_dir(v, s) / "eval_goals.csv")
        eps = sorted(e for e in goals["episode"].unique() if d.window[0] <= e <= d.window[1])
        for _, r in g.iterrows():
            curve = []
            for e in eps:  # brute force: goal by goal
                rows = goals[goals["episode"] == e]
                if r["criterion"] == mech.ANY_STEP:
                    curve.append(sum(m < 0.05 for m in rows["min_distance"]) / len(rows))
                else:
                    curve.append(sum(f < r["threshold_cm"] / 100 for f in rows["final_distance"]) / len(rows))
            assert r["mean_success"] == pytest.approx(np.mean(curve))
            drops = [a - b for a, b in zip(curve[:-1], curve[1:], strict=True)]
            k = math.ceil(0.2 * len(drops) - 1e-9)
            assert r["short_term_risk"] == pytest.approx(np.mean(sorted(drops)[-k:]))
        # at the protocol's 5 cm the per-goal file gives evals.csv's curve and the report's short-term risk
        five = g[(g["criterion"] == mech.FINAL) & (g["threshold_cm"] == 5.0)].iloc[0]
        risk = o[(o["variant"] == v) & (o["seed"] == s) & (o["segment"] == "window")]["short_term_risk"].iloc[0]
        assert five["short_term_risk"] == pytest.approx(risk)
    evals = data.evals
    for (v, s), g in pd.concat(
        [pd.read_csv(d.run_dir(v, s) / "eval_goals.csv").assign(variant=v, seed=s) for v, s in d.runs()]
    ).groupby(["variant", "seed"]):
        e = evals[(evals["variant"] == v) & (evals["seed"] == s)].set_index("episode")
        by = g.groupby("episode")
        assert np.allclose(by["final_distance"].mean(), e["mean_final_distance"])
        assert np.allclose(by["final_distance"].apply(lambda x: (x < 0.05).mean()), e["success_rate"])
    # looser thresholds never succeed less
    agg = t["mechanism_thresholds"]
    for _, g in agg[agg["criterion"] == mech.FINAL].groupby("variant"):
        assert np.all(np.diff(g.sort_values("threshold_cm")["mean_success"].to_numpy()) >= -1e-12)


def test_a_shift_and_a_few_goals_drop_are_classified(tmp_path, monkeypatch):
    n_evals = 21  # episodes 0, 5, ..., 100; the window (60, 100) holds evaluations 12..20
    inst = {"core": sy.Instruments(drop_kind="shift"), "fixed_alpha": sy.Instruments(drop_kind="few")}
    d, data, ev, o = study(
        tmp_path, monkeypatch, ("core", "fixed_alpha"), inst, success=lambda v, s: converged_curve(n_evals, (15,))
    )
    drops, goals = mech.drop_anatomy(
        load.read_instruments({k: d.run_dir(*k) for k in d.runs()}).goals, mech.converged_runs(o), d.window
    )
    assert len(drops) == len(d.runs()) and set(drops["episode"]) == {75}
    for _, r in drops.iterrows():
        assert r["frac_lost"] == pytest.approx(0.2) and r["frac_changed"] == pytest.approx(0.2)
        assert r["kind"] == (mech.SHIFT if r["variant"] == "core" else mech.FEW)
    shift, few = drops[drops["variant"] == "core"], drops[drops["variant"] == "fixed_alpha"]
    assert (shift["lost_near_frac"] == 1).all() and (few["lost_near_frac"] == 0).all()  # 12 cm: far misses
    # the 10 goals nearest a corner of the cube lie closer together than 10 goals at random
    assert few["lost_spread_ratio"].max() < 0.75 < shift["lost_spread_ratio"].min()
    # the lost goals of the 'few' runs are the ones nearest the synthetic region
    g = goals[goals["variant"] == "fixed_alpha"]
    for _, gs in g.groupby("seed"):
        pos = gs[["x_cm", "y_cm", "z_cm"]].to_numpy() / 100
        near = np.argsort(np.linalg.norm(pos - np.asarray(sy.Instruments().region), axis=1))[:10]
        assert set(gs["goal"].to_numpy()[gs["n_lost"].to_numpy() == 1]) == set(gs["goal"].to_numpy()[near])


def test_goal_positions_are_the_evaluations_goals():
    from study import envs

    assert mech.test_seeds(42, 7) == envs.test_seeds(42, 7)
    env = envs.make_env(10)
    offsets = mech.goal_offsets(42, 4)
    starts = []
    for s, off in zip(envs.test_seeds(42, 4), offsets, strict=True):
        obs, _ = env.reset(seed=s)
        starts.append(obs["desired_goal"] - off)
    env.close()
    starts = np.asarray(starts)  # the gripper's initial position, the same for every goal
    assert np.allclose(starts, starts[0], atol=1e-9) and np.abs(offsets).max() <= mech.TARGET_RANGE_M


def cells_table(risks: dict[str, np.ndarray]) -> pd.DataFrame:
    rows = []
    for v, r in risks.items():
        for i, x in enumerate(r):
            rows.append({"variant": v, "seed": i, "segment": "window", "n_points": 9, "short_term_risk": float(x)})
    return pd.DataFrame(rows)


PREDICTIONS = {
    ("wide_collect", "core"): {"margin": "follows margin", "coverage": "lower", "objective": "same"},
    ("fixed_alpha_narrow", "fixed_alpha"): {"margin": "follows margin", "coverage": "higher", "objective": "same"},
}


def test_a_2x2_with_the_coverage_account_built_in_supports_coverage_and_contradicts_objective():
    jitter = np.array([0.0, 0.002, -0.002, 0.001, -0.001])
    o = cells_table(
        {
            "core": 0.30 + jitter,
            "wide_collect": 0.05 + jitter,  # wide collection removes it under core's objective
            "fixed_alpha_narrow": 0.31 + jitter,  # narrow collection brings it back under alpha 0.2
            "fixed_alpha": 0.04 + jitter,
        }
    )
    acc = mech.accounts_2x2(o, PREDICTIONS, 500, seed("acc"), 0.05, ARMS)
    verdict = acc.groupby("account")["verdict"].first()
    assert verdict["coverage"] == mech.SUPPORTED and verdict["objective"] == mech.CONTRADICTED
    assert verdict["margin"] == mech.NOT_JUDGED
    assert (acc.groupby("contrast")[["difference", "ci_low", "ci_high"]].nunique() == 1).all().all()  # one test each
    eff = mech.effects_2x2(o, 500, seed("eff"), CELLS).set_index("effect")
    m = {v: o[o["variant"] == v]["short_term_risk"].mean() for v in set(o["variant"])}
    assert eff.at["collection", "value"] == pytest.approx(
        ((m["wide_collect"] - m["core"]) + (m["fixed_alpha"] - m["fixed_alpha_narrow"])) / 2
    )
    assert eff.at["interaction", "value"] == pytest.approx(
        (m["fixed_alpha"] - m["fixed_alpha_narrow"]) - (m["wide_collect"] - m["core"])
    )
    assert eff.at["collection", "p_value"] < 0.01 and eff.at["collection", "ci_high"] < 0


def test_a_2x2_with_the_objective_account_built_in_and_one_that_cannot_tell():
    jitter = np.array([0.0, 0.002, -0.002, 0.001, -0.001])
    objective = cells_table(
        {
            "core": 0.30 + jitter,
            "wide_collect": 0.30 + jitter,
            "fixed_alpha_narrow": 0.04 + jitter,
            "fixed_alpha": 0.04 + jitter,
        }
    )
    v = mech.accounts_2x2(objective, PREDICTIONS, 500, seed("acc"), 0.05, ARMS).groupby("account")["verdict"].first()
    assert v["objective"] == mech.SUPPORTED and v["coverage"] == mech.CONTRADICTED
    rng = np.random.default_rng(0)
    noisy = cells_table({k: 0.2 + 0.15 * rng.standard_normal(2) for k in CELLS.variants})
    v = mech.accounts_2x2(noisy, PREDICTIONS, 500, seed("acc"), 0.05, ARMS).groupby("account")["verdict"].first()
    assert v["objective"] == v["coverage"] == mech.NOT_SEPARATED
    waiting = mech.accounts_2x2(noisy[noisy["variant"] != "wide_collect"], PREDICTIONS, 200, seed("acc"), 0.05, ARMS)
    assert (waiting.loc[waiting["account"] == "coverage", "verdict"] == mech.WAITING).all()


def test_an_arm_whose_runs_are_in_but_did_not_converge_is_not_measured_rather_than_waiting():
    """A contrast with every run in but fewer than two converged on a side judges nothing; an account with only
    such contrasts is 'not measured', and one with others is judged on those."""
    jitter = np.array([0.0, 0.002, -0.002, 0.001, -0.001])
    o = cells_table({"core": 0.30 + jitter, "wide_collect": 0.05 + jitter, "reward_25mm": np.full(5, np.nan)})
    o.loc[o["variant"] == "reward_25mm", "n_points"] = 0  # none reached the threshold by the window's start
    predictions = {
        ("wide_collect", "core"): {"margin": "follows margin", "coverage": "lower", "objective": "same"},
        ("reward_25mm", "core"): {"margin": "lower", "coverage": "lower", "objective": "same"},
    }
    contrasts = [("wide_collect", "core"), ("reward_25mm", "core")]
    acc = mech.accounts_2x2(o, predictions, 200, seed("acc"), 0.05, contrasts)
    outcome = acc.set_index(["account", "variant"])["outcome"]
    verdict = acc.groupby("account")["verdict"].first()
    assert outcome["margin", "reward_25mm"] == outcome["coverage", "reward_25mm"] == mech.NOT_MEASURED
    assert verdict["margin"] == mech.NOT_MEASURED
    assert verdict["coverage"] == mech.SUPPORTED and verdict["objective"] == mech.CONTRADICTED
    missing = mech.accounts_2x2(o[o["variant"] != "reward_25mm"], predictions, 200, seed("acc"), 0.05, contrasts)
    assert (missing.loc[missing["account"] == "margin", "verdict"] == mech.WAITING).all()


def test_stratified_permutation_is_exact_against_brute_force():
    rng = np.random.default_rng(3)
    strata = [(rng.normal(1, 1, 3), rng.normal(0, 1, 3)), (rng.normal(0.5, 1, 4), rng.normal(0, 1, 2))]
    obs = np.mean([x.mean() - y.mean() for x, y in strata])
    null = []
    splits = []
    for x, y in strata:
        pool = np.concatenate([x, y])
        splits.append(
            [
                pool[list(c)].mean() - np.delete(pool, list(c)).mean()
                for c in itertools.combinations(range(len(pool)), len(x))
            ]
        )
    null = [np.mean(c) for c in itertools.product(*splits)]
    for alt, want in (
        ("greater", np.mean([n >= obs - 1e-12 for n in null])),
        ("less", np.mean([n <= obs + 1e-12 for n in null])),
        ("two-sided", np.mean([abs(n) >= abs(obs) - 1e-12 for n in null])),
    ):
        assert mech.stratified_permutation_p(strata, alt) == pytest.approx(want)


def test_a_random_stratified_permutation_p_counts_the_observed_split_and_is_never_zero():
    # two strata of 10 vs 10 fully separated: C(20, 10)^2 splits is past the exact limit, so 100,000 random ones
    strata = [(np.arange(10.0) + 100, np.arange(10.0)), (np.arange(10.0) + 50, np.arange(10.0))]
    p = mech.stratified_permutation_p(strata, "two-sided", 0)
    assert p == pytest.approx(1 / 100_001)
    assert mech.stratified_permutation_p(strata, "less", 0) == pytest.approx(1.0)


def test_a_monotone_predictor_gets_rho_one_and_an_unrelated_one_does_not():
    rng = np.random.default_rng(5)
    rows = []
    for i, v in enumerate(("a", "b", "c", "d", "e", "f")):
        for s in range(5):
            risk = 0.05 * i + 0.01 * s + 0.001 * rng.random()
            rows.append(
                {
                    "variant": v,
                    "seed": s,
                    "short_term_risk": risk,
                    "late policy entropy": -3 * risk,  # monotone (decreasing) across and within variants
                    "behaviour entropy": rng.standard_normal(),
                    "boundary-data share": np.nan,  # not logged: skipped
                    "sampled age": 10.0,
                    mech.MARGIN_PREDICTOR: np.exp(risk),
                }
            )
    runs = pd.DataFrame(rows, columns=list(mech.PREDICTOR_RUN_COLUMNS))
    t = mech.predictor_tables(runs, seed("pred")).set_index(["predictor", "scope"])
    assert t.at[("late policy entropy", "variant medians"), "rho"] == pytest.approx(-1)
    assert t.at[("late policy entropy", "within variants"), "rho"] == pytest.approx(-1)
    assert t.at[(mech.MARGIN_PREDICTOR, "variant medians"), "rho"] == pytest.approx(1)
    assert t.at[(mech.MARGIN_PREDICTOR, "within variants"), "p_value"] < 0.01
    assert abs(t.at[("behaviour entropy", "within variants"), "rho"]) < 0.9
    assert t.at[("behaviour entropy", "within variants"), "p_value"] > 0.01
    assert np.isnan(t.at[("boundary-data share", "variant medians"), "rho"])
    assert t.at[("boundary-data share", "variant medians"), "n_runs_skipped"] == len(runs)
    assert np.isnan(t.at[("sampled age", "variant medians"), "rho"])  # constant: no correlation


@pytest.mark.parametrize(
    ("variant", "family", "want"),
    [
        ("core", "history held (episodes)", 50.0),
        ("buffer_20k", "history held (episodes)", 100.0),
        ("large_buffer", "history held (episodes)", 500.0),
        ("final_k1", "history held (episodes)", 100.0),  # relabeled at sampling time: one entry per step
        ("fixed_alpha_low", "fixed temperature alpha", 0.01),
        ("core", "fixed temperature alpha", math.nan),
        ("core", "target entropy (nats)", -4.0),
        ("auto_alpha_high", "target entropy (nats)", 1.9),
    ],
)
def test_doses_come_from_the_config_in_the_factors_unit(variant, family, want):
    cfg = load_config(variant, 42)
    kind = {f.name: f.dose for f in design_mod.get_design("full").dose_families}[family]
    got = mech.dose_of(kind, cfg.to_dict())
    assert (math.isnan(got) and math.isnan(want)) or got == pytest.approx(want)
    if family.startswith("history"):
        assert got == min(cfg.episodes, cfg.buffer_size / (cfg.max_episode_steps * cfg.entries_per_transition))


def test_runs_without_the_instruments_are_skipped_and_named(tmp_path, monkeypatch):
    inst = {"core": sy.Instruments(), "large_buffer": None, "fixed_alpha": sy.Instruments()}
    # no [primary]: the declared collection x objective factorial is the 2x2, and there is no primary family
    factorials = FULL.declared_factorials
    d, data, ev, o = study(
        tmp_path, monkeypatch, ("core", "large_buffer", "fixed_alpha"), inst, declared_factorials=factorials
    )
    t = mech.tables(data, ev, o, 100, seed, 0.05)
    sk = t["mechanism_skipped"]
    assert set(sk["variant"]) == {"large_buffer"}
    assert set(sk["needs"]) == {"eval_goals.csv", "behaviour_entropy", "boundary_frac"}
    assert (sk["seeds_skipped"] == " ".join(map(str, sy.SEEDS))).all() and (sk["n_used"] == 0).all()
    assert "large_buffer" not in set(t["mechanism_threshold_runs"]["variant"])
    runs = t["mechanism_predictor_runs"].set_index("variant")
    assert runs.loc["large_buffer", "behaviour entropy"].isna().all()
    assert runs.loc["core", "behaviour entropy"].notna().all()
    assert runs.loc["large_buffer", "late policy entropy"].notna().all()  # a v2 column: computed for every run
    # the 2x2 waits for its arms; the accounts table still shows the declared predictions
    eff = t["mechanism_effects"]
    assert list(eff["effect"]) == ["collection", "objective", "interaction"]
    assert eff["status"].str.startswith(mech.WAITING).all() and t["primary"].empty
    ctx = mech_sec.report_context(t, data.variants, mech_fig.figure_names(t), d)
    assert "`large_buffer`" in ctx["skipped"] and "eval_goals.csv" in ctx["skipped"]
    assert ctx["effects"] is None and "`wide_collect`" in ctx["waiting_2x2"]
    assert ctx["primary"] is None and ctx["has_2x2"] and "no [primary]" in ctx["source_2x2"]
    assert ctx["thresholds"] is not None
    out = mech_fig.make_figures(t, data.variants, {}, tmp_path / "figures", "core")
    assert {p.stem for p in out} == mech_fig.figure_names(t)


def test_a_study_without_any_instrument_still_gives_every_table(tmp_path, monkeypatch):
    d, data, ev, o = study(tmp_path, monkeypatch, ("core", "large_buffer"), {})
    t = mech.tables(data, ev, o, 100, seed, 0.05)
    assert list(t) == list(mech.TABLES)
    assert t["mechanism_thresholds"].empty and t["mechanism_drops"].empty
    assert set(t["mechanism_skipped"]["variant"]) == {"core", "large_buffer"}
    # a design with neither [primary] nor the collection x objective factorial: no family, no 2x2, and says so
    assert t["primary"].empty and t["mechanism_effects"].empty and t["mechanism_accounts"].empty
    ctx = mech_sec.report_context(t, data.variants, mech_fig.figure_names(t), d)
    assert ctx["primary"] is None and not ctx["has_2x2"] and ctx["accounts"] is None
    assert ctx["thresholds"] is None and ctx["drops"] is None and ctx["predictors"]
    assert ctx["skipped"].count("every variant") == len(mech.ANALYSIS_NEEDS)


PLANNED = """
[[comparison]]
hypothesis = "mechanism"
question = "a later arm"
variant = "wide_collect_v4"
baseline = "core"
factor = "an arm of a later study, its variant file not written yet"
predicted = "two-sided"
moved = ["behaviour_entropy"]
held = ["entropy"]
accounts = { margin = "follows margin", coverage = "lower", objective = "same" }
planned = true
"""


def test_the_accounts_and_planned_keys_of_a_comparison(tmp_path, monkeypatch):
    import shutil

    ablations, designs = tmp_path / "ablations", tmp_path / "designs"
    shutil.copytree(design_mod.REPO_ROOT / "ablations", ablations)
    shutil.copytree(design_mod.REPO_ROOT / "designs", designs)
    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", ablations)
    path = designs / "comparisons.toml"
    text = path.read_text() + PLANNED
    path.write_text(text)
    full = design_mod.read_design(designs / "full.toml")
    planned = [c for c in full.declared_comparisons if c.planned]
    assert {"wide_collect_v4", "reward_40mm", "td3_narrow", "td3_narrow_reservoir"} <= {c.variant for c in planned}
    assert all(c not in full.reported_comparisons for c in planned)  # its variant is not in the design
    assert [c for c in full.reported_comparisons if not c.planned] == [
        c for c in full.declared_comparisons if not c.planned
    ]
    wide = next(c for c in full.declared_comparisons if c.variant == "wide_collect")
    assert wide.predictions == {"margin": "follows margin", "coverage": "lower", "objective": "same"}
    assert mech.declared_predictions(full.declared_comparisons)[("wide_collect", "core")] == wide.predictions
    for bad, msg in (
        ('coverage = "lower", objective = "same" }', "unknown account 'coverag'"),
        ('coverage = "lower", objective = "same" }', "prediction must be one of"),
        ("planned = true", "'planned' must be true or false"),
    ):
        if "coverag'" in msg:
            edited = text.replace(bad, 'coverag = "lower", objective = "same" }', 1)
        elif "prediction" in msg:
            edited = text.replace(bad, 'coverage = "down", objective = "same" }', 1)
        else:
            edited = text.replace(bad, 'planned = "yes"', 1)
        path.write_text(edited)
        with pytest.raises(design_mod.DesignError, match=msg):
            design_mod.read_design(designs / "full.toml")
    # an unplanned comparison of a variant without a file is refused (the planned one above is accepted)
    at = text.index('variant = "wide_collect_v4"')
    path.write_text(text[:at] + text[at:].replace("planned = true", "planned = false", 1))
    with pytest.raises(design_mod.DesignError, match="variant 'wide_collect_v4' .*has no file"):
        design_mod.read_design(designs / "full.toml")


def test_the_report_shows_what_is_computable_and_names_what_waits(tmp_path, monkeypatch):
    from study.analysis.report import write_report

    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_mechanism_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(tmp_path, variants=("core", "large_buffer", "fixed_alpha"), seeds=(3, 10, 42))
    for v, s in d.runs():
        inst = None if v == "large_buffer" else sy.Instruments(drop_kind="few", columns=False)
        sy.write_run(
            d,
            v,
            s,
            success=converged_curve(21, (15,)) if v == "core" else None,
            instruments=inst,
            eval_goals=True if inst is not None else "empty",
        )
    report = write_report(d, reps=50)
    text = report.read_text()
    section = text.split("## The mechanism: margin, coverage or objective")[1].split("\n## ")[0]
    assert "This design declares no collection x objective 2x2" in section  # its comparisons file has none
    waiting = section.split("Waiting for runs: ")[1].split("\n")[0]  # the dose-responses' missing variants
    assert "`fixed_alpha_low`" in waiting and "`buffer_5k`" in waiting and "`core`" not in waiting
    assert "| `core` | 3 |" in section  # the threshold table
    assert "figures/mechanism_goal_map.png" in section and "figures/mechanism_thresholds.png" in section
    for name in ("mechanism_goal_map", "mechanism_thresholds", "mechanism_predictors"):
        assert (report.parent / "figures" / f"{name}.png").exists()
    skipped = section.split("**Runs skipped**")[1]
    assert "`behaviour_entropy`" in skipped and "`large_buffer`" in skipped and "`eval_goals.csv`" in skipped
    drops = pd.read_csv(report.parent / "data" / "mechanism_drops.csv")
    core = drops[drops["variant"] == "core"]
    assert len(core) == 3 and set(core["episode"]) == {75} and (drops["kind"] == mech.FEW).all()
    readme = (report.parent / "data" / "README.md").read_text()
    assert all(f"`{name}.csv`" in readme for name in mech.TABLES)


def test_the_mechanism_section_opens_with_the_primary_family(tmp_path, monkeypatch):
    from study.analysis.report import write_report

    monkeypatch.setattr(design_mod, "ABLATIONS_DIR", sy.write_mechanism_ablations(tmp_path / "ablations"))
    d = sy.synthetic_design(
        tmp_path,
        variants=("core", "wide_collect", "fixed_alpha"),
        seeds=(3, 10, 42),
        declared_factorials=FULL.declared_factorials,
        primary=FULL.primary,
    )
    for v, s in d.runs():
        sy.write_run(d, v, s, success=converged_curve(21, (15,)) if v == "core" else None, instruments=sy.Instruments())
    report = write_report(d, reps=50)
    section = report.read_text().split("## The mechanism: margin, coverage or objective")[1].split("\n## ")[0]
    primary = section.split("### The primary family: collection x objective (primary)")[1].split("\n### ")[0]
    assert section.index("### The primary family") < section.index("### The collection x objective 2x2")
    assert "before any run of training-code version 3" in primary and "±0.05" in primary
    assert prim.primary_rule("holm", 0.05) in primary and prim.SMALL_EFFECTS in primary
    flat = " ".join(primary.split())  # the run counts and the smallest p are the table's (2 / C(6, 3))
    assert (
        "compares 3 vs 3 runs with a value" in flat
        and "the smallest exact two-sided p-value those allow is 0.1." in flat
    )
    rows = [r for r in primary.splitlines() if r.startswith("| ")][1:]
    assert len(rows) == 3 and rows[0].startswith("| `wide_collect` - `core` | 3 vs 3 |")
    assert f"**{prim.NOT_SEPARATED}**" in rows[0]  # 3 vs 3: the smallest p, 0.1, cannot pass
    assert f"**{prim.WAITING}**" in rows[1] and rows[2].startswith("| interaction:") and prim.WAITING in rows[2]
    assert "Waiting for runs: fixed_alpha_narrow - fixed_alpha and (fixed_alpha - fixed_alpha_narrow)" in primary
    table = pd.read_csv(report.parent / "data" / "primary.csv")
    assert list(table["test"]) == ["contrast", "contrast", "interaction"]
    assert list(table["verdict"]) == [prim.NOT_SEPARATED, prim.WAITING, prim.WAITING]
    assert table["p_adjusted"].isna().tolist() == [False, True, True]
    readme = (report.parent / "data" / "README.md").read_text()
    assert "`primary.csv`" in readme


def test_late_diagnostics_keep_an_instrument_column_only_where_some_run_logs_it():
    from study.analysis import comparisons as cmp
    from study.analysis.analyze import LATE_COLUMNS

    ep = np.arange(1, 201)
    train = pd.DataFrame(
        {
            "variant": np.repeat(["core", "wide_collect"], 200),
            "seed": 3,
            "episode": np.tile(ep, 2),
            "entropy": 1.0,
            "behaviour_entropy": np.r_[np.full(200, np.nan), np.where(ep > 100, 2.0, 0.0)],
            "boundary_frac": np.nan,
        }
    )
    late = cmp.late_means(train, LATE_COLUMNS).set_index("variant")
    assert "boundary_frac" not in late and {"entropy", "behaviour_entropy"} <= set(late.columns)
    assert late.at["wide_collect", "behaviour_entropy"] == 2.0 and np.isnan(late.at["core", "behaviour_entropy"])
    assert list(cmp.late_means(train.iloc[:0], ("entropy", "boundary_frac")).columns)[2:] == [
        "entropy",
        "boundary_frac",
    ]


def test_the_collection_each_2x2_cell_reached_is_stated_per_level_with_the_gap():
    from study.design import Factorial

    f = Factorial(
        "collection x objective",
        "collection",
        "objective",
        {("narrow", "learned"): "a", ("narrow", "fixed"): "b", ("wide", "learned"): "c", ("wide", "fixed"): "d"},
    )
    runs = pd.DataFrame(
        {
            "variant": ["a", "a", "a", "b", "c", "c", "d"],
            mech_sec.COLLECTION_PREDICTOR: [-4.0, -3.0, -3.5, -3.25, 0.5, np.nan, 2.0],
        }
    )
    text = mech_sec.collection_levels(runs, f)
    assert "narrow: `a` -3.50 and `b` -3.25 nats (0.25 apart)" in text
    assert "wide: `c` 0.50 and `d` 2.00 nats (1.50 apart)" in text  # a run without the value does not count
    half = mech_sec.collection_levels(runs[runs["variant"] != "d"], f)
    assert "wide: `c` 0.50 nats." in half and "apart" not in half.split("wide:")[1]
    assert mech_sec.collection_levels(runs.iloc[:0], f) is None
