"""The previous study's verdicts against this one's: which headline items are compared, waiting or new, whether
their verdict changed and what moved, from the tables as the report writes them."""

import math

import pandas as pd
import pytest
import synthetic as sy

from study.analysis import findings, load, previous, sections
from study.analysis.analyze import Results
from study.analysis.tablespec import columns


def frame(name: str, rows: list[dict]) -> pd.DataFrame:
    """A table ``name`` with its registered columns; a column a row does not give is NaN."""
    return pd.DataFrame([{c: r.get(c, math.nan) for c in columns(name)} for r in rows], columns=list(columns(name)))


def comparison(variant: str, verdict: str, n: int = 5, diff: float = 0.1, p_adj: float = 0.5, **kw) -> dict:
    base = {"hypothesis": "H1", "variant": variant, "baseline": "core", "segment": "window"}
    stats = {"metric": "short_term_risk", "primary": True, "status": "tested", "n_runs": n, "n_runs_baseline": 5}
    values = {"difference": diff, "ci_low": diff - 0.1, "ci_high": diff + 0.1, "p_two_sided": p_adj}
    extra = {"p_adjusted": p_adj, "correction": "Holm over 2 tests at 0.05", "verdict": verdict}
    return base | stats | values | extra | kw


def test_changed_waiting_and_new_comparisons():
    before = frame(
        "comparisons",
        [
            comparison("a", "inconclusive"),
            comparison("a", "supported", metric="drop_rate", primary=False),  # not a headline verdict
            comparison("a", "supported", segment="post"),  # another segment
            comparison("b", "supported"),
            comparison("c", "reversed"),
        ],
    )
    now = frame(
        "comparisons",
        [
            comparison("a", "supported", n=10, diff=0.3, p_adj=0.01, correction="Holm over 3 tests at 0.05"),
            comparison("a", "inconclusive", metric="drop_rate", primary=False),
            comparison("b", "untested", n=0, diff=math.nan, p_adj=1.0, status="no usable runs yet"),
            comparison("new", "supported"),  # in this study only: no previous verdict, not listed
        ],
    )
    raw = previous.verdict_changes({"comparisons": before}, {"comparisons": now})
    assert list(raw.columns) == list(previous.COLUMNS)
    t = raw.set_index("item")
    assert list(t.index) == ["H1: `a` vs `core`", "H1: `b` vs `core`", "H1: `c` vs `core`"]
    a = t.loc["H1: `a` vs `core`"]
    assert (a["status"], a["previous_verdict"], a["verdict"], a["changed"]) == (
        "compared",
        "inconclusive",
        "supported",
        True,
    )
    assert a["moved"] == (
        "runs 5 vs 5 runs -> 10 vs 5 runs; correction Holm over 2 tests at 0.05 -> Holm over 3 tests at 0.05; "
        "difference 0.100 -> 0.300; adjusted p 0.5 -> 0.01"
    )
    assert a["previous_measured"] == "+0.100 [0.000, +0.200], p = 0.5 (adjusted 0.5), 5 vs 5 runs"
    for item in ("H1: `b` vs `core`", "H1: `c` vs `core`"):  # no usable run of b yet; c not in this table yet
        assert (t.loc[item, "status"], t.loc[item, "verdict"], t.loc[item, "changed"]) == (previous.WAITING, "", False)


def test_screen_rows_and_claims():
    screen = [
        {"segment": "window", "variant": v, "baseline": "core", "n_runs": n, "n_runs_baseline": 5, "effect": e}
        for v, n, e in (("x", 5, "lower"), ("y", 5, "no significant difference"), ("z", 0, "not measured"))
    ]
    before_screen = frame("screen", [r | {"difference": -0.2, "p_adjusted": 0.01} for r in screen])
    now_screen = frame(
        "screen",
        [
            screen[0] | {"difference": -0.2, "p_adjusted": 0.01},
            screen[2] | {"n_runs": 0, "effect": "not measured"},  # all runs in, none converged: a verdict
            screen[0] | {"segment": "window_all", "effect": "higher"},  # not the primary segment
        ],
    )
    claim = {"claim": "2", "text": "t", "verdict": "supported", "value": 280.0, "measured": "mean over 5 seeds first"}
    oscillates = {"claim": "3", "value": 1.0, "measured": "5 of 5 runs oscillate beyond noise"}
    before_claims = frame(
        "claims", [claim, claim | oscillates, claim | {"claim": "4", "value": 0.108, "ci_low": 0.07, "ci_high": 0.14}]
    )
    now_claims = frame(
        "claims",
        [
            claim | {"value": 400.0, "verdict": "not supported", "measured": "mean over 10 seeds first"},
            claim | oscillates | {"measured": "8 of 9 runs oscillate beyond noise"},
            claim | {"claim": "4", "measured": "Spearman correlation: 0.11 on average"},  # states no count
        ],
    )
    t = previous.verdict_changes(
        {"screen": before_screen, "claims": before_claims}, {"screen": now_screen, "claims": now_claims}
    )
    assert list(t["kind"]) == ["screen"] * 3 + ["claim"] * 3
    s = t.set_index("item")
    assert s.loc["`x` vs `core`", "moved"] == "nothing measured moved" and not s.loc["`x` vs `core`", "changed"]
    assert s.loc["`y` vs `core`", "status"] == previous.WAITING  # the screen lists only variants with runs
    assert (s.loc["`z` vs `core`", "status"], s.loc["`z` vs `core`", "verdict"]) == ("compared", "not measured")
    assert s.loc["claim 2", "changed"] and s.loc["claim 2", "moved"] == "5 seeds -> 10 seeds; value 280 -> 400"
    assert s.loc["claim 3", "moved"] == "5 runs -> 9 runs; the same value"
    assert s.loc["claim 4", "previous_measured"] == "value 0.108 [0.07, 0.14]"
    assert s.loc["claim 4", "moved"] == "value 0.108 -> 280"  # now's text states no count: none is compared
    assert previous.counts(t) == {
        "screen": {"items": 3, "compared": 2, "changed": 0, "waiting": 1},
        "claim": {"items": 3, "compared": 3, "changed": 1, "waiting": 0},  # claim 4: its value moved, not its verdict
    }


def test_the_committed_tables_are_read_and_a_bad_one_is_named(tmp_path):
    d = sy.synthetic_design(tmp_path)
    assert load.previous_tables(d) == {}
    path = load.previous_file(d, "claims")
    path.parent.mkdir(parents=True)
    frame("claims", [{"claim": "1", "verdict": "supported"}]).to_csv(path, index=False)
    assert list(load.previous_tables(d)) == ["claims"]
    frame("screen", [{"variant": "x"}]).drop(columns=["effect"]).to_csv(load.previous_file(d, "screen"))
    with pytest.raises(ValueError, match=r"screen\.csv lacks the columns \['effect'\].*git show .*report/data/screen"):
        load.previous_tables(d)


def test_the_report_section_counts_and_tables_the_changed_items(tmp_path):
    d = sy.synthetic_design(tmp_path)
    before = frame("comparisons", [comparison("a", "inconclusive"), comparison("b", "supported")])
    now = frame("comparisons", [comparison("a", "supported"), comparison("b", "supported")])
    t = previous.verdict_changes({"comparisons": before}, {"comparisons": now})
    ctx = sections.previous_context(Results(variants=[], reps=1, window=(0, 1), tables={"previous_verdicts": t}), d)
    assert ctx["lines"] == [
        "Hypothesis comparisons: 2 in the previous report; 2 compared here, 1 of them with another verdict."
    ]
    rows = [r for r in ctx["changed"].splitlines() if r.startswith("| H1")]
    assert len(rows) == 1 and rows[0].startswith("| H1: `a` vs `core` | inconclusive | supported |")
    assert ctx["waiting"] == ""
    empty = Results(variants=[], reps=1, window=(0, 1), tables={"previous_verdicts": t.iloc[:0]})
    assert sections.previous_context(empty, d) is None


def test_the_finding_names_each_changed_verdict_and_counts_the_waiting():
    before = frame("comparisons", [comparison(v, "inconclusive") for v in ("a", "b", "c")])
    now = frame("comparisons", [comparison("a", "supported"), comparison("b", "inconclusive")])
    [text] = findings.previous_finding(previous.verdict_changes({"comparisons": before}, {"comparisons": now}))
    assert text == (
        "**Against the previous study.** Of its 3 headline verdicts, two are compared here and one changed "
        "(hypotheses: H1: `a` vs `core` (inconclusive -> supported)); one waits for runs (section 'Against the "
        "previous study')."
    )
    assert findings.previous_finding(pd.DataFrame()) == []
