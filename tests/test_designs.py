"""Study designs are files: what they declare, what they refuse, and a variant added with no code change."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest

from study import design

REPO = design.REPO_ROOT


@pytest.fixture
def folders(tmp_path, monkeypatch):
    """Private copies of ablations/ and designs/ that the design module reads (the real ones are never written)."""
    ablations, designs = tmp_path / "ablations", tmp_path / "designs"
    shutil.copytree(REPO / "ablations", ablations)
    shutil.copytree(REPO / "designs", designs)
    monkeypatch.setattr(design, "ABLATIONS_DIR", ablations)
    monkeypatch.setattr(design, "DESIGNS_DIR", designs)
    monkeypatch.setattr(design, "_DESIGNS", None)
    return ablations, designs


def refused(path: Path, *fragments: str) -> str:
    with pytest.raises(design.DesignError) as err:
        design.read_design(path)
    msg = str(err.value)
    for fragment in fragments:
        assert fragment in msg, msg
    return msg


def test_the_committed_designs_read_and_their_comparisons_fit():
    full, smoke = design.get_design("full"), design.get_design("smoke")
    assert full.variants[0] == smoke.variants[0] == design.BASE_VARIANT
    assert set(smoke.variants) == set(design.available_variants())  # the smoke study runs every variant file
    assert full.window == (300, 500) and full.results_root == REPO / "results" and full.overrides == {}
    for d in (full, smoke):
        for c in d.comparisons:
            assert {c.variant, c.baseline} <= set(d.variants) and c.predicted in design.PREDICTIONS
    # every hypothesis of the paper has a one-factor comparison declared
    one_factor = {c.hypothesis for c in full.declared_comparisons if c.one_factor}
    assert {"H1", "H2", "H3", "H4"} <= one_factor
    by_name = {f.name: f for f in smoke.factorials}
    temp, her = by_name["temperature level x adaptation"], by_name["HER goal source x relabeled share"]
    cells = by_name["collection x objective"].cells  # the 2x2 of the primary contrasts
    assert set(cells.values()) == {"core", "wide_collect", "fixed_alpha_narrow", "fixed_alpha"}
    assert full.primary is not None and full.primary.factorial == "collection x objective"
    assert sorted(her.cells) == [("final", "0.5"), ("final", "0.8"), ("future", "0.5"), ("future", "0.8")]
    assert temp.cells[("low", "learned")] == "core" and temp.cells[("high", "fixed")] == "fixed_alpha"
    h3 = {(c.variant, c.baseline) for c in full.declared_comparisons if c.hypothesis == "H3" and c.one_factor}
    assert ("auto_alpha_high", "core") in h3  # the entropy balance alone
    assert full.rules.hypothesis_correction == "holm" and full.rules.screen_correction == "fdr_bh"
    assert full.rules.margins["short_term_risk"] == 0.05 and full.rules.held_tolerance["entropy"] > 0


def test_rules_with_an_unknown_correction_are_refused(folders):
    _, designs = folders
    path = designs / "comparisons.toml"
    path.write_text(path.read_text().replace('hypothesis_correction = "holm"', 'hypothesis_correction = "sidak"'))
    refused(designs / "full.toml", "comparisons.toml", "hypothesis_correction must be one of")


def test_unknown_variant_is_refused_with_file_and_line(folders):
    _, designs = folders
    text = (designs / "full.toml").read_text().replace('    "per",\n', '    "per",\n    "my_idae",\n')
    (designs / "full.toml").write_text(text)
    line = text.splitlines().index('    "my_idae",') + 1
    refused(designs / "full.toml", f"full.toml:{line}", "unknown variant 'my_idae'", "ablations/my_idae.toml")


def test_duplicate_variant_is_refused_with_file_and_line(folders):
    _, designs = folders
    text = (designs / "full.toml").read_text().replace('    "large_buffer",\n', '    "large_buffer",\n    "per",\n')
    (designs / "full.toml").write_text(text)
    refused(designs / "full.toml", "full.toml:", "'per' is listed twice")


def test_comparison_of_an_unknown_variant_is_refused_with_file_and_line(folders):
    _, designs = folders
    path = designs / "comparisons.toml"
    text = path.read_text().replace('variant = "buffer_20k"', 'variant = "buffer_2k"', 1)
    path.write_text(text)
    lines = text.splitlines()
    at = lines.index('variant = "buffer_2k"')
    header = max(i for i in range(at) if lines[i] == "[[comparison]]")
    refused(
        designs / "full.toml",
        f"comparisons.toml:{header + 1}",
        f"(line {at + 1})",
        "'buffer_2k' (did you mean 'buffer_20k'?) has no file",
    )


def test_duplicate_comparison_is_refused(folders):
    _, designs = folders
    path = designs / "comparisons.toml"
    text = path.read_text()
    first = text[text.index("[[comparison]]") : text.index("[[comparison]]", text.index("[[comparison]]") + 1)]
    path.write_text(text + "\n" + first)
    refused(designs / "full.toml", "buffer_20k vs core is declared twice", "remove one of them")


def test_bad_prediction_and_unknown_keys_are_refused(folders):
    _, designs = folders
    path = designs / "comparisons.toml"
    path.write_text(path.read_text().replace('predicted = "lower"', 'predicted = "less"', 1))
    refused(designs / "full.toml", "'predicted' must be one of ['higher', 'lower', 'two-sided']")
    (designs / "full.toml").write_text("sedes = [1]\n" + (designs / "full.toml").read_text())
    refused(designs / "full.toml", "unknown key 'sedes'")


def test_a_broken_design_file_is_a_clear_cli_error(folders):
    _, designs = folders
    (designs / "full.toml").write_text((designs / "full.toml").read_text().replace('"no_her"', '"no_hre"'))
    env = {**os.environ, "STUDY_DESIGNS": str(designs), "STUDY_ABLATIONS": str(folders[0])}
    res = subprocess.run(
        [sys.executable, "-m", "study", "variants"], capture_output=True, text=True, env=env, cwd=REPO, timeout=120
    )
    assert res.returncode == 2 and "unknown variant 'no_hre'" in res.stderr and "Traceback" not in res.stderr


TINY_DESIGN = """description = "core and a new idea, one seed, a few short episodes"
results = "{results}"
report = "{results}/report"
comparisons = "comparisons.toml"
seeds = [3]
variants = [
    "core",
    "my_idea",
]
window = [2, 4]
bootstrap_reps = 50

[overrides]
episodes = 4
max_episode_steps = 10
updates_per_episode = 5
eval_interval = 2
eval_episodes = 3
checkpoint_every = 0
batch_size = 16
hidden_sizes = [16, 16]
"""


def test_a_new_variant_joins_the_study_with_one_file_and_one_line(tmp_path, folders):
    """``ablations/my_idea.toml`` plus its line in a design: ``make study`` trains it, its ablation notebook is
    executed and the report lists it, with no code change."""
    ablations, designs = folders
    (ablations / "my_idea.toml").write_text('description = "a lower discount"\n\ngamma = 0.95\n')
    results = tmp_path / "results"
    (designs / "tiny.toml").write_text(TINY_DESIGN.format(results=results))
    env = {
        **os.environ,
        "STUDY_DESIGNS": str(designs),
        "STUDY_ABLATIONS": str(ablations),
        "STUDY_CACHE": str(tmp_path / "cache"),
    }
    res = subprocess.run(
        [sys.executable, "-m", "study", "study", "--design", "tiny", "--jobs", "1", "--no-progress"],
        capture_output=True,
        text=True,
        env=env,
        cwd=REPO,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    evals = pd.read_csv(results / "runs" / "my_idea" / "seed-3" / "evals.csv")
    assert evals["episode"].tolist() == [0, 2, 4]
    assert (results / "ablations" / "my_idea.ipynb").is_file()
    assert "my_idea" in (results / "report" / "REPORT.md").read_text()


# -- per-variant extra seeds -------------------------------------------------------------------------------------
EXTRA_DESIGN = """description = "core and per, two seeds; core and fixed_alpha get more"
results = "{results}"
report = "{results}/report"
seeds = [3, 10]
variants = ["core", "per", "fixed_alpha"]
window = [2, 4]

[overrides]
episodes = 4
eval_interval = 2

[[extra_seeds]]
seeds = [1, 2]
variants = ["core", "fixed_alpha"]

[[extra_seeds]]
seeds = [7]
variants = ["{last}"]
"""


def extra_design(designs: Path, results: Path, last: str = "core", **replace: str) -> Path:
    text = EXTRA_DESIGN.format(results=results, last=last)
    for old, new in replace.items():
        text = text.replace(old, new)
    path = designs / "extra.toml"
    path.write_text(text)
    return path


def test_extra_seeds_join_the_run_list_the_plan_the_dry_run_and_the_missing_runs(tmp_path, folders):
    from study import schedule
    from study.analysis.load import load_study

    results = tmp_path / "results"
    d = design.read_design(extra_design(folders[1], results))
    assert d.extra_seeds == {"core": (1, 2, 7), "fixed_alpha": (1, 2)}
    assert d.seeds_of("core") == (3, 10, 1, 2, 7) and d.seeds_of("per") == (3, 10)
    want = [("core", s) for s in (3, 10, 1, 2, 7)] + [("per", 3), ("per", 10)]
    want += [("fixed_alpha", s) for s in (3, 10, 1, 2)]
    assert d.runs() == want
    states = schedule.plan(d)
    assert [(s.variant, s.seed) for s in states] == want and {s.status for s in states} == {"missing"}
    dry = schedule.describe_dry_run(d, states)
    assert "11 runs: 0 done, 11 missing" in dry and "fixed_alpha: every seed (3, 10, 1, 2): missing" in dry
    assert "core: every seed (3, 10, 1, 2, 7): missing" in dry and "per: every seed (3, 10): missing" in dry
    partial = load_study(d, allow_partial=True)
    assert sorted((p.variant, p.seed) for p in partial.problems) == sorted(want)
    # `python -m study train` writes an extra seed's run into the design's results, another seed to scratch
    cfg = schedule.run_config(d, "fixed_alpha", 2)
    assert schedule.train_target(cfg, d=d) == (d.run_dir("fixed_alpha", 2), "")
    out, why = schedule.train_target(schedule.run_config(d, "per", 2), d=d)
    assert out.is_relative_to(design.SCRATCH_ROOT) and "seeds of per [3, 10]" in why


def test_an_extra_seeds_run_json_makes_the_ablation_notebook_stale(tmp_path, folders):
    from study import freshness, schedule

    d = design.read_design(extra_design(folders[1], tmp_path / "results"))
    for v in ("per", "fixed_alpha"):
        notebook = schedule.ablation_job(d, v).output
        notebook.parent.mkdir(parents=True, exist_ok=True)
        freshness.build(schedule.ablation_target(d, v), lambda nb=notebook: nb.write_text("{}"))
    assert not any(schedule.ablation_is_stale(d, v) for v in ("per", "fixed_alpha"))  # built from these inputs

    def finish(variant, seed):  # a run.json appears: an input of the notebooks that show that variant
        run_json = d.run_dir(variant, seed) / "run.json"
        run_json.parent.mkdir(parents=True)
        run_json.write_text("{}")

    finish("fixed_alpha", 2)  # an extra seed of fixed_alpha: its notebook shows that run, per's does not
    assert schedule.ablation_is_stale(d, "fixed_alpha") and not schedule.ablation_is_stale(d, "per")
    finish("core", 7)  # an extra seed of the base variant: every notebook shows it
    assert schedule.ablation_is_stale(d, "per")


def test_extra_seeds_of_a_variant_not_in_the_design_are_refused_with_its_name(tmp_path, folders):
    path = extra_design(folders[1], tmp_path, last="future_k4")
    line = path.read_text().splitlines().index('variants = ["future_k4"]') + 1
    refused(path, f"extra.toml:{line}", "variant 'future_k4'", "is not in the design's variants")
    refused(extra_design(folders[1], tmp_path, last="fixed_alfa"), "(did you mean 'fixed_alpha'?)")


@pytest.mark.parametrize(
    "old, new, fragment",
    [
        ("seeds = [7]", "seeds = [10]", "seeds [10] are the design's seeds already"),
        ("seeds = [7]", "seeds = [2]", "variant 'core' gets seeds [2] twice"),
        ("seeds = [7]", "seeds = [7, 7]", "gets seeds [7] twice"),
        ("seeds = [7]", 'seeds = ["7"]', "must be a non-empty list of non-negative integers"),
        ("seeds = [7]", "seeds = [7]\nvariant = 1", "unknown key 'variant'"),
        ('variants = ["core"]', "variants = []", "must name at least one variant"),
    ],
)
def test_bad_extra_seeds_are_refused(tmp_path, folders, old, new, fragment):
    refused(extra_design(folders[1], tmp_path, **{old: new}), "extra.toml:", fragment)


def test_a_single_extra_seeds_table_and_the_committed_designs():
    text = EXTRA_DESIGN.split("[[extra_seeds]]")[0] + '[extra_seeds]\nseeds = [5]\nvariants = ["per"]\n'
    assert design.read_extra_seeds({"seeds": [5], "variants": ["per"]}, ["core", "per"], [3], Path("x"), text) == {
        "per": (5,)
    }
    for name, d in design.designs().items():  # only the full design gives extra seeds: to the cells of its 2x2
        if name == "full":
            cells = {"core", "wide_collect", "fixed_alpha_narrow", "fixed_alpha"}
            assert set(d.extra_seeds) == cells and len({d.extra_seeds[v] for v in cells}) == 1
            assert len(d.runs()) == len(d.variants) * len(d.seeds) + sum(len(x) for x in d.extra_seeds.values())
        else:
            assert d.extra_seeds == {} and d.runs() == [(v, s) for v in d.variants for s in d.seeds]


@pytest.mark.parametrize(
    "old, new, key, fragments",
    [
        (
            "fixed_from_version = 3",
            "fixed_from_version = 3\nmargn = 0.05",
            "margn",
            ["unknown key 'margn'", "(did you mean 'margin'?)", "Rename or remove it"],
        ),
        (
            'factorial = "collection x objective"',
            'factorial = "collection x objectiv"',
            "factorial",
            [
                "factorial 'collection x objectiv'",
                "is not declared in the comparisons file",
                "Add its [[factorial]] or fix the name",
            ],
        ),
        (
            '["wide_collect", "core"]',
            '["core", "wide_collect"]',
            "contrasts",
            ["contrast core - wide_collect is not a declared [[comparison]]", "declare it in the comparisons file"],
        ),
        (
            'metric = "short_term_risk"',
            'metric = "iqm"',
            "metric",
            [
                "metric 'iqm' has no margin",
                "use one of ['drop_rate', 'long_term_risk', 'short_term_risk', 'std'] or add its margin there",
            ],
        ),
        ("margin = 0.05 ", "margin = -0.05 ", "margin", ["'margin' must be a positive number"]),
        (
            'correction = "holm"',
            'correction = "bonferroni"',
            "correction",
            ["'correction' must be one of ['holm', 'fdr_bh']"],
        ),
        (
            'family = "collection x objective (primary)"\n',
            "",
            None,
            ["missing key 'family'", "add family = ... to [primary]"],
        ),
    ],
)
def test_a_bad_primary_table_is_refused_with_its_line_and_the_fix(folders, old, new, key, fragments):
    _, designs = folders
    path = designs / "full.toml"
    text = path.read_text()
    assert old in text
    edited = text.replace(old, new, 1)
    path.write_text(edited)
    lines = edited.splitlines()
    start = lines.index("[primary]") + 1
    line = start if key is None else next(i + 1 for i, s in enumerate(lines) if i + 1 >= start and key in s)
    refused(path, f"full.toml:{line}: [primary]", *fragments)


def test_a_primary_factorial_outside_the_design_and_a_diagonal_first_contrast_are_refused(folders):
    _, designs = folders
    path = designs / "full.toml"
    text = path.read_text()
    dropped = text.replace('    "wide_collect",\n', "", 1).replace('"core", "wide_collect", ', '"core", ', 1)
    path.write_text(dropped)
    refused(path, "full.toml:", "the variants ['wide_collect'] of factorial 'collection x objective'", "add them to")
    # fixed_alpha - core is a declared comparison (H3) across the 2x2's diagonal: it cannot orient the interaction
    path.write_text(text.replace('[["wide_collect", "core"], ', '[["fixed_alpha", "core"], ', 1))
    refused(path, "full.toml:", "must move one factor of 'collection x objective'", "Put a one-factor contrast first")
    path.write_text(
        text.replace("interaction = true", "interaction = false", 1).replace(
            '[["wide_collect", "core"], ', '[["fixed_alpha", "core"], ', 1
        )
    )
    assert design.read_design(path).primary.contrasts[0] == ("fixed_alpha", "core")
    path.write_text(text.replace('[["wide_collect", "core"], ', '[["future_k4", "core"], ', 1))
    refused(path, "full.toml:", "contrast future_k4 - core is not between two cells", "use two of its cells")
