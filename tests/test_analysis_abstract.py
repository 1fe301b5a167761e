"""The abstract says the answer in at most 200 words, and says nothing its tables do not: every number it prints is
the cell it comes from at the report's rounding, every list sits under a heading its members satisfy, and a
sign agrees with its number. Checked on constructed result tables, the verdicts flipped one at a time."""

from __future__ import annotations

import re

import pandas as pd
import pytest

from study.analysis import abstract, judge
from study.analysis.markdown import fmt, pvalue, signed_ci
from study.analysis.report import environment
from study.design import Implementation, get_design

FAMILY = "collection x objective (primary)"


def tables(
    verdicts: dict[str, str] | None = None, contrast_verdicts: tuple[str, str] = (judge.DIFFERS, judge.DIFFERS)
) -> dict[str, pd.DataFrame]:
    """Result tables: core's risk, two primary contrasts and their interaction, the 2x2's effects, a screen of
    ``verdicts`` (variant -> verdict; means by verdict) and three claims."""
    verdicts = verdicts or {
        "calm": judge.REMOVES,
        "calmer": judge.REMOVES,
        "same": judge.NO_DIFFERENCE,
        "stuck": judge.NOT_MEASURED,
        "sb3_core": judge.NO_DIFFERENCE,
    }
    agg = pd.DataFrame(
        [
            {"variant": "core", "segment": "window", "metric": "short_term_risk", "value": 0.3214, "ci_low": 0.18,
             "ci_high": 0.466, "n_runs": 9},
        ]
    )  # fmt: skip
    primary = pd.DataFrame(
        [
            {"family": FAMILY, "test": "contrast", "label": "wide - core", "difference": -0.3074, "ci_low": -0.4537,
             "ci_high": -0.1678, "p_adjusted": 0.0013986, "verdict": contrast_verdicts[0], "correction": "holm"},
            {"family": FAMILY, "test": "contrast", "label": "narrow - fixed", "difference": 0.2015, "ci_low": 0.095,
             "ci_high": 0.3135, "p_adjusted": 0.000357, "verdict": contrast_verdicts[1], "correction": "holm"},
            {"family": FAMILY, "test": "interaction", "label": "(a - b) - (c - d)", "difference": 0.1059,
             "ci_low": -0.07, "ci_high": 0.288, "p_adjusted": 0.28, "verdict": judge.NOT_SEPARATED,
             "correction": "holm"},
        ]
    )  # fmt: skip
    effects = pd.DataFrame([{"effect": "objective", "value": -0.0661, "ci_low": -0.1585, "ci_high": 0.0235}])
    mean = {judge.REMOVES: 0.01, judge.REDUCES: 0.12, judge.WORSENS: 0.5, judge.NO_DIFFERENCE: 0.3}
    screen = pd.DataFrame(
        [
            {"segment": "window", "variant": v, "verdict": x, "variant_mean": mean.get(x, float("nan")),
             "p_adjusted": 0.992 if v == "sb3_core" else 0.01, "p_two_sided": 0.5}
            for v, x in verdicts.items()
        ]
    )  # fmt: skip
    claims = pd.DataFrame({"claim": ["1", "2", "3"], "verdict": [judge.SUPPORTED, judge.NOT_SUPPORTED, "descriptive"]})
    return {
        "oscillation_aggregate": agg,
        "primary": primary,
        "mechanism_effects": effects,
        "screen": screen,
        "claims": claims,
    }


@pytest.fixture(scope="module")
def design():
    import dataclasses

    return dataclasses.replace(get_design("full"), implementation=Implementation("sb3_core", ("core",)))


def words(t: dict[str, pd.DataFrame], design) -> str:
    return environment().get_template("abstract.md.j2").render(a=abstract.abstract_context(t, design))


def flat(text: str) -> str:
    """``text`` on one line (the template wraps its bullets)."""
    return " ".join(text.split())


def bullet(text: str, heading: str) -> str:
    """The bullet of ``text`` that starts with ``**heading``, with its continuation lines joined."""
    lines = text.splitlines()
    start = next(i for i, line in enumerate(lines) if line.startswith(f"- **{heading}"))
    out = [lines[start]]
    for line in lines[start + 1 :]:
        if not line.startswith("  "):
            break
        out.append(line.strip())
    return " ".join(out)


def test_the_abstract_fits_in_200_words_even_with_every_variant_named(design):
    assert abstract.word_count(words(tables(), design)) <= abstract.MAX_WORDS
    many = {f"arm_{i:02d}": judge.REMOVES for i in range(24)} | {f"other_{i}": judge.NO_DIFFERENCE for i in range(9)}
    text = flat(words(tables(many), design))
    assert abstract.word_count(text) <= abstract.MAX_WORDS, text
    assert "24 variants (the table below names them)" in text


def test_every_number_is_its_cell_at_the_reports_rounding(design):
    t = tables()
    text = flat(words(t, design))
    core = t["oscillation_aggregate"].iloc[0]
    assert f"{fmt(core['value'], 2)} [{fmt(core['ci_low'], 2)}, {fmt(core['ci_high'], 2)}]" in text
    assert f"on {core['n_runs']} converged runs" in text
    for r in t["primary"][t["primary"]["test"] == "contrast"].itertuples():
        assert (
            f"{signed_ci(r.difference, r.ci_low, r.ci_high)} ({r.verdict}, adjusted p {pvalue(r.p_adjusted)})" in text
        )
    e = t["mechanism_effects"].iloc[0]
    assert signed_ci(e["value"], e["ci_low"], e["ci_high"]) in text
    printed = re.findall(r"[-+]?\d+\.\d+", text)
    cells = {f"{fmt(x, d)}" for x in pd.concat([t[n].select_dtypes("number").stack() for n in t]) for d in (2, 3)}
    cells |= {pvalue(x) for x in t["primary"]["p_adjusted"]} | {pvalue(x) for x in t["screen"]["p_adjusted"]}
    cells |= {signed_ci(x, x, x).split(" ")[0] for x in pd.concat([t["primary"]["difference"], e[["value"]]])}
    loose = [p for p in printed if p not in cells and p.lstrip("+-") not in cells and p not in {"0.05"}]
    assert not loose, f"numbers in the abstract that are no cell of its tables: {loose}"


def test_each_list_sits_under_a_heading_its_members_satisfy(design):
    t = tables()
    text = words(t, design)
    removes = bullet(text, "What removes it")
    assert "`calm`" in removes and "`calmer`" in removes and "`same`" not in removes and "`stuck`" not in removes
    does_not = bullet(text, "What does not")
    assert "`same`" not in removes and "`stuck`" in does_not and "never" in does_not
    assert "`sb3_core`" not in removes and "`sb3_core`" not in does_not  # another implementation, not a change
    assert "oscillates as core does" in bullet(text, "Stable-Baselines3")
    flipped = words(tables({"calm": judge.WORSENS, "sb3_core": judge.REMOVES}), design)
    assert "None of the 1 changes" in flipped and "Worsen it: `calm`" in bullet(flipped, "What removes it")
    assert "differs from core (removes)" in bullet(flipped, "Stable-Baselines3")


def test_the_conclusion_follows_the_primary_verdicts(design):
    both = bullet(words(tables(), design), "What causes it")
    assert "Changing only the collection moves the oscillation under either objective" in both
    one = bullet(words(tables(contrast_verdicts=(judge.DIFFERS, judge.NOT_SEPARATED)), design), "What causes it")
    assert "does not show" in one and "either objective" not in one


def test_a_sign_agrees_with_its_number(design):
    text = flat(words(tables(), design))
    assert "`wide` - `core` -0.307" in text and "`narrow` - `fixed` +0.202" in text
    assert "interaction +0.11 (not separated)" in text


def test_the_run_counts_and_the_correction_are_the_designs(design):
    """The abstract's run counts and the screen's correction come from the design, not from the text."""
    import dataclasses

    assert "Five to ten runs a variant" in flat(words(tables(), design))  # five seeds, ten for the 2x2's cells
    five = dataclasses.replace(
        design, extra_seeds={}, rules=dataclasses.replace(design.rules, screen_correction="holm")
    )
    text = flat(words(tables(), five))
    assert "Five runs a variant" in text and "each against core after Holm:" in text
