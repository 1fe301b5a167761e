"""The plain-word findings are selected by the verdicts they report (a flipped verdict changes the sentence), and the
report's table of contents links every heading with the anchor a code host gives it."""

import pandas as pd
import pytest

from study.analysis import comparisons as cmp
from study.analysis import findings as fi
from study.analysis import inference as inf
from study.analysis import judge
from study.analysis.report import (
    FINDINGS_END,
    FINDINGS_START,
    heading_slug,
    headings,
    refresh_headline,
    report_findings,
    table_of_contents,
)

IMPL = "sb3_core"
"""The variant the findings treat as another implementation (the full design's)."""


def screen(effects: dict[str, tuple[str, float]], margin: float = cmp.EQUIVALENCE_MARGIN) -> pd.DataFrame:
    """Screen rows from ``variant -> (effect, variant_mean)``, with the verdicts the judge gives them at ``margin``."""
    rows = pd.DataFrame(
        [
            {
                "variant": v,
                "variant_mean": m,
                "p_two_sided": 0.01 if e in (cmp.LOWER, cmp.HIGHER) else 0.5,
                "effect": e,
                "correction": "Benjamini-Hochberg over 5 tests at 0.05",
            }
            for v, (e, m) in effects.items()
        ]
    )
    return judge.screen_verdicts(rows, margin)


def comparisons(verdicts: list[tuple[str, str, str, str]]) -> pd.DataFrame:
    """(hypothesis, question, verdict, also_moves) per primary comparison."""
    return pd.DataFrame(
        [
            {
                "hypothesis": h,
                "question": q,
                "variant": f"{h.lower()}_arm",
                "baseline": "core",
                "factor": f"the factor {h} names",
                "verdict": v,
                "also_moves": a or None,
                "primary": True,
            }
            for h, q, v, a in verdicts
        ]
    )


def tables(**kw) -> dict[str, pd.DataFrame]:
    base = {
        "screen": screen(
            {
                "fixed_alpha": (cmp.LOWER, 0.0),
                "reservoir": (cmp.LOWER, 0.07),
                "per": (cmp.NO_DIFFERENCE, 0.3),
                "no_her": (cmp.NOT_MEASURED, float("nan")),
                "sb3_core": (cmp.NO_DIFFERENCE, 0.3),
            }
        ),
        "oscillation_aggregate": pd.DataFrame(
            [{"variant": "core", "segment": "window", "metric": "short_term_risk", "value": 0.227}]
        ),
        "comparisons": comparisons(
            [
                ("H1", "old transitions", inf.REVERSED, ""),
                ("H3", "entropy adaptation", inf.EQUIVALENT, ""),
                ("H3", "entropy adaptation", inf.UNTESTED, "the level"),
                ("storage", "copies", inf.EQUIVALENT, ""),
            ]
        ),
        "claims": pd.DataFrame(
            [
                {"claim": "1", "text": "All five seeds reach 90% final success.", "verdict": "not supported"},
                {"claim": "3", "text": "Success oscillates late in training (core).", "verdict": "supported"},
                {"claim": "2 (seed 42)", "text": "Seed 42 is fast.", "verdict": "descriptive"},
            ]
        ),
    }
    return base | kw


def test_findings_read_as_plain_sentences_backed_by_a_section():
    out = fi.findings(tables(), n_seeds=5, implementation=IMPL)
    assert 3 <= len(out) <= 5
    assert all(f.startswith("**") and "](#" in f for f in out)
    stops, rest, impl, hyp, claims = out
    margin = f"{100 * cmp.EQUIVALENCE_MARGIN:.0f}"
    assert f"`fixed_alpha` brings that under {margin} points and `reservoir` lowers it" in stops
    assert "23 points" in stops
    assert "no significant difference from core:** `per` (" in rest and "`no_her` never converges" in rest
    assert "`sb3_core`" not in stops + rest and impl.startswith("**Stable-Baselines3 oscillates too.**")
    assert hyp.startswith("**None of the paper's two explanations")  # storage is not one of the paper's
    assert "H1 (old transitions) is reversed" in hyp
    assert "H3 (entropy adaptation) shows no difference beyond the equivalence margin" in hyp
    assert "success oscillates late in training (core; claim 3)" in claims and "(claim 1)" in claims
    assert "one descriptive" in claims


def test_a_flipped_verdict_changes_its_finding():
    before = fi.findings(tables(), n_seeds=5, implementation=IMPL)
    flipped = tables(
        screen=screen(
            {
                "fixed_alpha": (cmp.NO_DIFFERENCE, 0.2),
                "reservoir": (cmp.HIGHER, 0.4),
                "sb3_core": (cmp.LOWER, 0.01),
            }
        ),
        comparisons=comparisons([("H1", "old transitions", inf.SUPPORTED, ""), ("H3", "entropy", inf.REVERSED, "")]),
    )
    after = fi.findings(flipped, n_seeds=5, implementation=IMPL)
    assert after[0].startswith("**None of the 2 changes to the agent reduces the oscillation.**")
    assert after[1].startswith("**`reservoir` make it worse**")
    assert after[2].startswith("**Stable-Baselines3 oscillates less.**")
    assert after[3].startswith("**The paper's explanations of the oscillation: H1 (old transitions) is supported**")
    assert "(`h1_arm` vs `core`: the factor H1 names)" in after[3]
    assert "H3 (entropy) is reversed" in after[3]
    assert all(a != b for a, b in zip(before[:4], after[:4], strict=True))


def test_a_difference_that_does_not_survive_the_correction_is_named_as_such():
    t = tables(screen=screen({"fixed_alpha": (cmp.LOWER, 0.0), "reservoir": (cmp.NOT_AFTER_CORRECTION, 0.07)}))
    stops, rest = fi.findings(t, n_seeds=5, implementation=IMPL)[:2]
    assert "`reservoir`" not in stops and "surviving the correction over the screen" in stops
    assert "`reservoir` differs from core at p < 0.05 but not after the correction" in rest


def test_a_verdict_without_its_own_template_falls_back_and_a_topic_without_one_says_so():
    assert fi.select("implementation", "a new label") == fi.TEMPLATES["implementation"]["other"]
    out = fi.implementation_finding(screen({"sb3_core": ("a new label", 0.2)}), 0.2, IMPL)
    assert "a new label" in out[0]
    with pytest.raises(KeyError, match="no finding template for 'a new label' in 'stops'"):
        fi.select("stops", "a new label")


def test_hypothesis_verdict_needs_a_one_factor_comparison():
    c = comparisons([("H3", "entropy", inf.SUPPORTED, "the level"), ("H3", "entropy", inf.EQUIVALENT, "")])
    assert fi.hypothesis_verdicts(c) == {"H3": ("entropy", inf.EQUIVALENT)}
    c = comparisons([("H4", "share", inf.INCONCLUSIVE, ""), ("H4", "share", inf.EQUIVALENT, "")])
    assert fi.hypothesis_verdicts(c) == {"H4": ("share", fi.UNDECIDED)}


@pytest.mark.parametrize(
    ("heading", "slug"),
    [
        ("SAC+HER on FetchReach-v4: reproduction and oscillation study (full design)",
         "sacher-on-fetchreach-v4-reproduction-and-oscillation-study-full-design"),
        ("The paper's claims", "the-papers-claims"),
        ("The 2x2 HER factorial", "the-2x2-her-factorial"),
        ("Every `sb3_core` run", "every-sb3_core-run"),
    ],
)  # fmt: skip
def test_heading_anchors_are_a_code_hosts(heading, slug):
    assert heading_slug(heading, {}) == slug


def test_the_table_of_contents_links_every_section_and_subsection():
    text = "# T\n\n## Summary\n\n### The variants\n\n```\n## not a heading\n```\n\n## Results\n\n### A\n\n### A\n"
    toc = table_of_contents(text)
    assert toc.splitlines()[2:] == [
        "- **[Summary](#summary)**: [The variants](#the-variants)",
        "- **[Results](#results)**: [A](#a) · [A](#a-1)",
    ]
    assert [h[2] for h in headings(text)] == ["t", "summary", "the-variants", "results", "a", "a-1"]


def test_the_readme_gets_the_report_findings_with_links_into_the_report(tmp_path):
    report = "# T\n\n## Findings\n\n- **One.** See [it](#summary).\n- Two.\n\n## Summary\n\n| a |\n|---|\n"
    assert report_findings(report) == ["- **One.** See [it](report/REPORT.md#summary).", "- Two."]
    readme = tmp_path / "README.md"
    readme.write_text(f"# R\n\n{FINDINGS_START}\n- old\n{FINDINGS_END}\n\nrest\n")
    assert refresh_headline(readme, report)
    assert readme.read_text() == (
        f"# R\n\n{FINDINGS_START}\n- **One.** See [it](report/REPORT.md#summary).\n- Two.\n{FINDINGS_END}\n\nrest\n"
    )


def test_findings_read_the_common_window_only_when_the_screen_has_a_sensitivity_segment():
    base = tables()
    sc = base["screen"].assign(segment="window")
    other = sc.assign(segment="window_all", effect=cmp.HIGHER, verdict=judge.WORSENS)
    both = fi.findings(tables(screen=pd.concat([sc, other], ignore_index=True)), n_seeds=5, implementation=IMPL)
    assert both == fi.findings(tables(screen=sc), n_seeds=5, implementation=IMPL)
    assert both[0].count("`fixed_alpha`") == 1


def test_the_design_margin_decides_what_removes_the_oscillation():
    """A lower variant "removes" the oscillation below the design's margin, else it "lowers" it: the screen's
    verdict column, given by the judge at the design's margin, decides it."""
    effects = {"fixed_alpha": (cmp.LOWER, 0.0), "reservoir": (cmp.LOWER, 0.07)}
    default = fi.findings(tables(screen=screen(effects)), n_seeds=5, implementation=IMPL)[0]
    wider = fi.findings(tables(screen=screen(effects, margin=0.10)), n_seeds=5, implementation=IMPL, margin=0.10)[0]
    assert screen(effects, margin=0.10)["verdict"].tolist() == [judge.REMOVES, judge.REMOVES]
    assert screen(effects)["verdict"].tolist() == [judge.REMOVES, judge.REDUCES]
    assert "under 5 points" in default and "under 10 points" in wider
    assert default != wider  # reservoir (0.07) lowers it under a 5-point margin and removes it under 10


def test_the_no_difference_finding_counts_the_runs_the_screen_compared():
    sc = screen({"a": (cmp.NO_DIFFERENCE, 0.3), "b": (cmp.LOWER, 0.0)})
    assert (
        "at most five runs each" in fi.oscillation_findings(sc, 0.3, 5, implementation=IMPL)[1]
    )  # without run counts: the seeds
    sc["n_runs"], sc["n_runs_baseline"] = 10, 9
    assert "at most ten runs each" in fi.oscillation_findings(sc, 0.3, 5, implementation=IMPL)[1]


def arms(outcomes: dict[tuple[str, str], tuple[str, int]]) -> pd.DataFrame:
    """``mechanism_arms`` rows from ``(account, variant) -> (outcome, n_runs)``, each account's verdict by the
    rule: contradicted if a contrast is against, waiting if one has no runs, supported if all agree."""
    rows = []
    for account in ("margin", "coverage", "objective"):
        mine = {v: o for (a, v), o in outcomes.items() if a == account}
        seen = {o for o, _ in mine.values()} - {"not judged here"}
        verdict = (
            "contradicted"
            if "against" in seen
            else "waiting for runs"
            if "waiting for runs" in seen
            else "supported"
            if seen == {"agrees"}
            else "not judged here"
            if not seen
            else "not separated"
        )
        rows += [
            {"account": account, "variant": v, "outcome": o, "n_runs": n, "verdict": verdict}
            for v, (o, n) in mine.items()
        ]
    return pd.DataFrame(rows)


def test_the_mechanism_finding_names_each_account_and_what_would_decide_the_open_ones():
    outcomes = {
        ("margin", "wide_collect"): ("not judged here", 10),
        ("margin", "reward_25mm"): ("waiting for runs", 0),
        ("coverage", "wide_collect"): ("agrees", 10),
        ("coverage", "alpha_switch"): ("waiting for runs", 0),
        ("objective", "wide_collect"): ("against", 10),
        ("objective", "alpha_switch"): ("waiting for runs", 0),
    }
    (text,) = fi.mechanism_finding({"mechanism_arms": arms(outcomes)})
    assert (
        text.startswith("**How the oscillation arises: ") and "](#the-mechanism-margin-coverage-or-objective)" in text
    )
    assert "the objective account (the entropy-softened objective) is contradicted" in text
    assert "the coverage account (narrow replay data) is supported by the arms run so far" in text
    open_part = text.split("Still open: ")[1].split(" ([the mechanism]")[0]
    assert "margin account waits for `reward_25mm`" in open_part and "`alpha_switch`" in open_part
    assert "objective" not in open_part  # a contradiction stands whatever the arms still to run show
    (flipped,) = fi.mechanism_finding(
        {"mechanism_arms": arms(outcomes | {("objective", "wide_collect"): ("agrees", 10)})}
    )
    assert "the objective account (the entropy-softened objective) is supported by the arms run so far" in flipped
    assert "objective account waits for `alpha_switch`" in flipped


def test_the_mechanism_finding_waits_for_the_first_arm_run():
    none_run = arms({("coverage", "wide_collect"): ("waiting for runs", 0)})
    assert fi.mechanism_finding({"mechanism_arms": none_run}) == []
    assert fi.mechanism_finding({}) == []
    every = arms({("coverage", "wide_collect"): ("agrees", 10), ("objective", "wide_collect"): ("against", 10)})
    (text,) = fi.mechanism_finding({"mechanism_arms": every})
    assert "coverage account (narrow replay data) is supported;" in text
    assert text.split("Still open: ")[1].startswith("nothing")


def test_an_account_whose_arms_did_not_converge_is_not_measured_and_says_what_would_decide_it():
    t = {
        "mechanism_arms": pd.DataFrame(
            [
                {
                    "account": "margin",
                    "variant": "reward_25mm",
                    "outcome": "not measured",
                    "n_runs": 0,
                    "verdict": "not measured",
                },
                {
                    "account": "coverage",
                    "variant": "wide_collect",
                    "outcome": "agrees",
                    "n_runs": 10,
                    "verdict": "supported",
                },
            ]
        )
    }
    (text,) = fi.mechanism_finding(t)
    assert "the margin account (a small distance margin under the 5 cm threshold) is not measured" in text
    assert (
        "margin account is left to the thresholds and predictors, as its arm (`reward_25mm`) did not converge"
        in (text.split("Still open: ")[1])
    )
