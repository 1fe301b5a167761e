"""Every per-run row of the analysis carries its own run's values: a design whose extra seeds come after its first
seeds and out of numeric order, every run with values of its own, and each per-run table checked row by row
against that run's own files."""

import numpy as np
import pandas as pd
import pytest
import synthetic as sy

from study import design as design_mod
from study.analysis import analyze
from study.analysis import comparisons as cmp
from study.analysis import oscillation as osc
from study.analysis import stats as st
from study.analysis.load import load_study, run_curves
from study.runs import RunFolder

SEEDS = (42, 10)
EXTRA = {"core": (3, 907, 11)}
"""Design order of core's seeds: 42, 10, 3, 907, 11; numeric: 3, 10, 11, 42, 907."""


@pytest.fixture(scope="module")
def data(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("labels")
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(design_mod, "ABLATIONS_DIR", sy.write_ablations(tmp / "ablations"))
        d = sy.synthetic_design(tmp, variants=("core", "fixed_alpha"), seeds=SEEDS, extra_seeds=EXTRA)
        assert list(d.seeds_of("core")) != sorted(d.seeds_of("core"))
        n = len(np.arange(0, sy.OVERRIDES["episodes"] + 1, sy.OVERRIDES["eval_interval"]))
        for k, (v, s) in enumerate(d.runs()):
            # a curve of each run's own: it reaches 0.9 at its own evaluation and ends at its own level
            x = np.clip(np.linspace(0.0, 1.0, n) * (1.2 + 0.15 * k), 0, 1)
            x[-6:] = np.round(0.6 + 0.05 * k + 0.01 * np.arange(6), 3)
            x[-9] = 0.4  # one drop inside the common window
            sy.write_run(d, v, s, success=x)
        yield load_study(d)


def own_evals(data, variant: str, seed: int) -> pd.DataFrame:
    return pd.read_csv(RunFolder(data.design.run_dir(variant, seed)).evals_csv)


def test_runs_come_in_numeric_seed_order_whatever_the_design_lists(data):
    assert data.seeds("core") == sorted(data.design.seeds_of("core"))
    seeds, _, scores = run_curves(data.evals, "core")
    assert seeds.tolist() == data.seeds("core")
    for s, row in zip(seeds, scores[:, 0, :], strict=True):
        assert row.tolist() == own_evals(data, "core", int(s))["success_rate"].tolist()
    assert data.runs["seed"][data.runs["variant"] == "core"].tolist() == data.seeds("core")


def test_every_per_run_row_equals_its_own_runs_files(data):
    per_run = analyze.per_run_table(data)
    assert len(per_run) == len(data.design.runs())
    assert per_run["final_last5"].nunique() == len(per_run)  # every run distinct, so a swapped label shows
    for r in per_run.itertuples():
        ev = own_evals(data, r.variant, r.seed)
        x = ev["success_rate"].to_numpy(float)
        assert r.final_last == x[-1]
        assert r.final_last5 == pytest.approx(x[-st.LAST_K :].mean())
        reached = ev.loc[ev["success_rate"] >= st.THRESHOLD, "episode"]
        assert r.episodes_to_threshold == (reached.iloc[0] if len(reached) else None) or (
            np.isnan(r.episodes_to_threshold) and not len(reached)
        )


def test_every_oscillation_row_equals_its_run_measured_alone(data):
    window = tuple(int(e) for e in data.design.window)
    rs = st.table_seed(analyze.REPORT_SEED, "oscillation_per_run")
    together = osc.per_run(data.evals, window, rs)
    for (v, s), g in together.groupby(["variant", "seed"]):
        alone = osc.per_run(data.evals[(data.evals["variant"] == v) & (data.evals["seed"] == s)], window, rs)
        cols = ["segment", "short_term_risk", "drop_rate", "converged_at", "n_drops"]
        pd.testing.assert_frame_equal(
            g[cols].reset_index(drop=True), alone[cols].reset_index(drop=True), check_dtype=False
        )


def test_every_late_mean_equals_its_runs_train_file(data):
    late = cmp.late_means(data.train, ("alpha", "entropy"))
    for r in late.itertuples():
        train = pd.read_csv(RunFolder(data.design.run_dir(r.variant, r.seed)).train_csv)
        k = cmp.LATE_EPISODES
        assert r.alpha == pytest.approx(train["alpha"].tail(k).mean())
        assert r.entropy == pytest.approx(train["entropy"].tail(k).mean())
