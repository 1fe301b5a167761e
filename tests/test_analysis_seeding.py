"""Every table of the report draws from its own random stream, seeded by the root seed and the table's name, and
each of its rows from a child of it: a cited row does not move when another variant's runs are added."""

import numpy as np
import pandas as pd

from study.analysis import comparisons as cmp
from study.analysis import oscillation as osc
from study.analysis import stats as st

ROOT = 20200607


def _evals(variants: dict[str, int], seed: int = 0) -> pd.DataFrame:
    """Evaluations of ``variants[v]`` runs each: 26 evaluations of 100 goals, a rise then a noisy plateau."""
    rng = np.random.default_rng(seed)
    rows = []
    for v, n in variants.items():
        for s in range(n):
            p = np.clip(np.r_[np.linspace(0.0, 0.95, 13), np.full(13, 0.93)] - 0.2 * (rng.random(26) < 0.15), 0, 1)
            for i, x in enumerate(rng.binomial(100, p) / 100):
                rows.append({"variant": v, "seed": s, "episode": 20 * i, "success_rate": x, "eval_episodes": 100})
    return pd.DataFrame(rows)


def _curves(ev: pd.DataFrame) -> dict[str, np.ndarray]:
    return {
        v: g.pivot(index="seed", columns="episode", values="success_rate").to_numpy()[:, None, :]
        for v, g in ev.groupby("variant", sort=False)
    }


def test_the_same_table_seed_gives_the_same_stream_and_names_separate_them():
    a, b = st.table_seed(ROOT, "screen"), st.table_seed(ROOT, "screen")
    assert a.generator().integers(0, 2**31, 5).tolist() == b.generator().integers(0, 2**31, 5).tolist()
    assert a.seed_int() != st.table_seed(ROOT, "comparisons").seed_int()
    assert a.child("core").seed_int() != a.child("per").seed_int() != a.seed_int()
    assert st.table_seed(ROOT + 1, "screen").seed_int() != a.seed_int()


def test_adding_a_variant_moves_none_of_cores_rows():
    small = _evals({"core": 5, "per": 5})
    big = pd.concat([small, _evals({"aaa_new": 5}, seed=9)])  # a new variant, sorted before the others by name
    big = pd.concat([big[big["variant"] == "aaa_new"], small])  # and placed first in the table
    for ev in (small, big):
        assert set(ev["variant"]) >= {"core", "per"}
    seed = st.table_seed

    def core_rows(ev):
        c = _curves(ev)
        fp = st.final_performance(c, 500, seed(ROOT, "final_performance"))
        o = osc.per_run(ev, (300, 500), seed(ROOT, "oscillation_per_run"))
        agg = osc.aggregate(o, 500, seed(ROOT, "oscillation_aggregate"))
        sc = cmp.screen(o, list(dict.fromkeys(ev["variant"])), "core", 500, seed(ROOT, "screen"))
        return (
            fp[fp["variant"] == "core"].reset_index(drop=True),
            o[o["variant"] == "core"].reset_index(drop=True),
            agg[agg["variant"] == "core"].reset_index(drop=True),
            sc[sc["variant"] == "per"].drop(columns=["p_adjusted", "correction", "survives", "effect"]),
        )

    for before, after in zip(core_rows(small), core_rows(big), strict=True):
        pd.testing.assert_frame_equal(before.reset_index(drop=True), after.reset_index(drop=True))
    # the dispersion test's Monte Carlo p-values really are random draws (so the check above could fail)
    o1 = osc.per_run(small, (300, 500), seed(ROOT, "oscillation_per_run"))
    o2 = osc.per_run(small, (300, 500), seed(ROOT + 1, "oscillation_per_run"))
    assert not np.allclose(o1["p_value"].fillna(0), o2["p_value"].fillna(0))


def test_a_shared_generator_would_move_cores_rows():
    """The old scheme, one generator for every table: adding a variant before core moves core's intervals."""
    small = _evals({"core": 5})
    big = pd.concat([_evals({"aaa_new": 5}, seed=9), small])
    a = st.final_performance(_curves(small), 500, np.random.default_rng(ROOT))
    b = st.final_performance(_curves(big), 500, np.random.default_rng(ROOT))
    assert not np.allclose(a[a.variant == "core"]["ci_low"], b[b.variant == "core"]["ci_low"])
