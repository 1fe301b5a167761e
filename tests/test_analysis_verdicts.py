"""Verdict rules on constructed cases: clearly better, clearly worse, overlapping, equivalent, no interval."""

import math

import numpy as np
import pandas as pd
import pytest

from study.analysis import claims as cl
from study.analysis import hypotheses as hy
from study.analysis.hypotheses import INCONCLUSIVE, NOT_SUPPORTED, SUPPORTED, verdict


@pytest.mark.parametrize(
    ("lo", "hi", "direction", "expected"),
    [
        (0.10, 0.20, "greater", SUPPORTED),  # clearly more, as predicted
        (-0.20, -0.10, "greater", NOT_SUPPORTED),  # clearly the other way
        (-0.10, 0.20, "greater", INCONCLUSIVE),  # overlaps 0, wider than the margin
        (-0.01, 0.02, "greater", NOT_SUPPORTED),  # inside the equivalence margin
        (-0.20, -0.10, "less", SUPPORTED),
        (0.10, 0.20, "less", NOT_SUPPORTED),
        (-0.10, 0.20, "less", INCONCLUSIVE),
        (0.10, 0.20, "different", SUPPORTED),
        (-0.20, -0.10, "different", SUPPORTED),
        (-0.01, 0.02, "different", NOT_SUPPORTED),
        (-0.10, 0.20, "different", INCONCLUSIVE),
        (math.nan, math.nan, "greater", INCONCLUSIVE),
    ],
)
def test_verdict_rule(lo, hi, direction, expected):
    assert verdict(lo, hi, direction, margin=0.03) == expected


def test_verdict_rejects_unknown_direction():
    with pytest.raises(ValueError, match="direction"):
        verdict(0, 1, "bigger", 0.03)


def _osc(values: dict[str, list[float]]) -> pd.DataFrame:
    rows = []
    for v, xs in values.items():
        for i, x in enumerate(xs):
            rows.append(
                {
                    "variant": v,
                    "seed": i,
                    "segment": "post",
                    "short_term_risk": x,
                    "long_term_risk": x,
                    "std": x / 2,
                    "n_drops": 10 * x,
                }
            )
    return pd.DataFrame(rows)


def test_hypotheses_on_constructed_runs():
    core = [0.05, 0.06, 0.04, 0.05, 0.055]
    df = _osc(
        {
            "core": core,
            "large_buffer": [c + 0.2 for c in core],  # H1 predicts more: supported
            "future_k4": [c for c in core],  # H2 predicts less, H4 a difference: same -> within margin
            "fixed_alpha": [c + 0.2 for c in core],  # H3 predicts less: clearly worse -> not supported
        }
    )
    h = hy.evaluate_hypotheses(df, reps=300, random_state=0)
    prim = h[h.primary].set_index("hypothesis")["verdict"]
    assert prim.to_dict() == {"H1": SUPPORTED, "H2": NOT_SUPPORTED, "H3": NOT_SUPPORTED, "H4": NOT_SUPPORTED}
    assert set(h.metric) == set(hy.METRIC_MARGINS)


def test_hypothesis_without_runs_is_inconclusive_with_a_reason():
    df = _osc({"core": [0.05, 0.06, 0.04]})
    h = hy.evaluate_hypotheses(df, reps=100, random_state=0)
    assert (h.verdict == INCONCLUSIVE).all()
    assert h.reason.str.contains("no usable large_buffer runs").any()


def test_claim_final_rule():
    fp = pd.DataFrame(
        [
            {
                "variant": "core",
                "metric": "last5",
                "aggregate": "iqm",
                "value": 0.93,
                "ci_low": 0.91,
                "ci_high": 0.95,
                "n_runs": 3,
            }
        ]
    )
    good = pd.DataFrame({"variant": "core", "seed": [3, 10, 42], "final_last5": [0.92, 0.95, 0.91]})
    assert cl.claim_final(good, fp, (3, 10, 42), eval_episodes=100)[0]["verdict"] == SUPPORTED
    assert cl.claim_final(good, fp, (3, 10, 42, 800), eval_episodes=100)[0]["verdict"] == INCONCLUSIVE  # 800 missing
    # Over 5 x 100 test episodes the Wilson interval of 0.88 reaches 0.9 (noise could explain it), 0.85's does not.
    within_noise = good.assign(final_last5=[0.92, 0.95, 0.88])
    assert cl.claim_final(within_noise, fp, eval_episodes=100)[0]["verdict"] == INCONCLUSIVE
    short = cl.claim_final(good.assign(final_last5=[0.92, 0.95, 0.85]), fp, eval_episodes=100)[0]
    assert short["verdict"] == NOT_SUPPORTED and "seed(s) 42 below 90%" in short["measured"]
    # With fewer test episodes per evaluation the same 0.85 is within noise.
    assert cl.claim_final(good.assign(final_last5=[0.92, 0.95, 0.85]), fp, eval_episodes=10)[0]["verdict"] == (
        INCONCLUSIVE
    )


def test_claim_reachability_rule():
    def summary(k):
        lo, hi = cl_wilson(k, 1000)
        return pd.DataFrame(
            [
                {
                    "config": "stock",
                    "n_goals": 1000,
                    "n_reached": 1000,
                    "fraction": 1.0,
                    "ci_low": 0.996,
                    "ci_high": 1.0,
                },
                {
                    "config": "paper_slide",
                    "n_goals": 1000,
                    "n_reached": k,
                    "fraction": k / 1000,
                    "ci_low": lo,
                    "ci_high": hi,
                },
            ]
        )

    from study.analysis.reachability import wilson as cl_wilson

    assert cl.claim_reachability(summary(1000))[0]["verdict"] == SUPPORTED
    assert cl.claim_reachability(summary(900))[0]["verdict"] == NOT_SUPPORTED
    assert cl.claim_reachability(summary(985))[0]["verdict"] == INCONCLUSIVE


def test_claim_speed_rule():
    per_run = pd.DataFrame({"variant": "core", "seed": [42, 1000], "episodes_to_threshold": [240.0, np.nan]})
    curves = pd.DataFrame(
        {
            "variant": "core",
            "episode": [0, 260, 280],
            "mean": [0.0, 0.91, 0.95],
            "iqm": [0, 0.9, 0.95],
            "ci_low": 0,
            "ci_high": 1,
            "n_runs": 2,
        }
    )
    rows = {r["claim"]: r["verdict"] for r in cl.claim_speed(per_run, curves)}
    assert rows == {"2 (seed 42)": SUPPORTED, "2 (seed 1000)": NOT_SUPPORTED, "2 (mean)": SUPPORTED}
