"""docs/extending.md, done in a temporary copy: a comparison added to the comparisons file joins the computed
comparisons table (a variant: tests/test_designs.py; a diagnostic: tests/test_schema.py)."""

from __future__ import annotations

import shutil

import synthetic as sy

from study import design, schema
from study.analysis import comparisons as cmp
from study.analysis import oscillation as osc
from study.analysis.load import load_study

ENTRY = """
[[comparison]]
hypothesis = "H3"
question = "entropy adaptation"
variant = "fixed_alpha"
baseline = "large_buffer"
factor = "temperature fixed, against the large buffer"
predicted = "two-sided"
moved = ["alpha"]
held = ["relabeled_frac"]
"""
"""The documented example: one [[comparison]] entry."""


def test_a_comparison_entry_joins_the_comparisons_table(tmp_path, monkeypatch):
    ablations = tmp_path / "ablations"
    shutil.copytree(design.ABLATIONS_DIR, ablations)
    sy.write_ablations(ablations)  # the synthetic variants' files over the real ones
    monkeypatch.setattr(design, "ABLATIONS_DIR", ablations)
    path = tmp_path / "designs" / "comparisons.toml"
    path.parent.mkdir()
    original = (design.REPO_ROOT / "designs" / "comparisons.toml").read_text()
    before, _, _ = design.read_comparisons(design.REPO_ROOT / "designs" / "comparisons.toml")
    assert ("fixed_alpha", "large_buffer") not in {c.variants for c in before}
    path.write_text(original + ENTRY)
    declared, _, _ = design.read_comparisons(path)
    d = sy.synthetic_design(tmp_path, declared_comparisons=declared)
    sy.write_study(d)
    assert ("fixed_alpha", "large_buffer") in {c.variants for c in d.comparisons}

    data = load_study(d)
    late = cmp.late_means(data.train, schema.train().role("late"))  # as study.analysis.analyze computes them
    checks = cmp.manipulation_checks(late, d.comparisons, 200, 0, d.rules.held_tolerance)
    per_run = osc.per_run(data.evals, d.window, 0)
    table = cmp.evaluate_comparisons(per_run, d.comparisons, list(d.variants), checks, 200, 0, d.rules)
    new = table[(table["variant"] == "fixed_alpha") & (table["baseline"] == "large_buffer")]
    assert len(new) and new["primary"].sum() == 1
    row = checks[(checks["variant"] == "fixed_alpha") & (checks["baseline"] == "large_buffer")]
    assert row.set_index("diagnostic")["role"].to_dict() == {"alpha": "moved", "relabeled_frac": "held"}
    assert bool(row.set_index("diagnostic").loc["alpha", "passes"])  # fixed 0.2 against a decaying learned alpha
