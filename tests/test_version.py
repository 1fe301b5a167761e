"""What the version changes, in the report: the checks' files of ``python -m study.prefix`` stacked, counted and
put in words per variant."""

import csv
import io

import pandas as pd
import pytest
import synthetic as sy

from study.analysis import appendix, load, version
from study.analysis.analyze import Results
from study.prefix import COLUMNS, first_difference

REFERENCE = "episode,a,b\n0,1,2\n1,3,4\n2,5,6\n"
SAME = "episode,a,new,b\n0,1,x,2\n1,3,y,4\n2,5,z,6\n"
CHANGED = "episode,a,b\n0,1,2\n1,3.5,4\n2,5,6\n"


def write_check(d, check: str, retrained: dict[str, str], cpu: str = "Test CPU", pinned: bool = False) -> None:
    """A check file as ``python -m study.prefix`` writes it: one row per variant and file."""
    rows = []
    for variant, text in retrained.items():
        for f in ("evals.csv", "train.csv"):
            row = {"variant": variant, "seed": 42, "file": f, "episodes": 2} | first_difference(REFERENCE, text, 2)
            rows.append(row | {"pinned": pinned, "code_version": 3, "cpu": cpu})
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(COLUMNS), lineterminator="\n")
    w.writeheader()
    w.writerows(rows)
    path = load.check_file(d, check)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(buf.getvalue())


def test_the_registered_columns_are_the_check_and_the_prefix_tools_own():
    assert load.VERSION_COLUMNS == ("check", *COLUMNS)


def test_checks_stack_in_their_order_and_are_put_in_words(tmp_path):
    d = sy.synthetic_design(tmp_path)
    assert load.version_table(d).empty
    write_check(d, "pin_on", {"core": CHANGED, "no_her": CHANGED}, pinned=True)
    write_check(d, "pin_off", {"core": SAME, "no_her": CHANGED})
    t = load.version_table(d)
    assert list(t.columns) == list(load.VERSION_COLUMNS)
    assert list(dict.fromkeys(t["check"])) == ["pin_off", "pin_on"]  # CHECKS order, not the order written
    c = version.counts(t)
    assert "previous_code" not in c
    assert (c["pin_off"]["variants"], c["pin_off"]["equal"]) == (2, 1)
    assert c["pin_on"]["equal"] == 0 and c["pin_on"]["pinned"] == ["True"]
    s = version.summary(t).set_index("variant")
    assert s.loc["core", "pin_off"] == "evals: equal (3 rows); train: equal (3 rows)"
    assert s.loc["no_her", "pin_on"].startswith("evals: episode 1 `a` (3 vs 3.5)")
    assert s.loc["core", "previous_code"] == "not measured"


def test_the_report_paragraph_counts_each_check_and_tables_every_variant(tmp_path):
    d = sy.synthetic_design(tmp_path)
    write_check(d, "pin_off", {"core": SAME, "no_her": CHANGED}, cpu="Vendor X")
    res = Results(variants=[], reps=1, window=(0, 1), tables={"version_check": load.version_table(d)})
    ctx = appendix.version_context(d, res)
    [line] = ctx["lines"]
    assert line.startswith("`pin_off`, ") and "1 of 2 variants equal" in line and "on Vendor X" in line
    rows = [r for r in ctx["table"].splitlines() if r.startswith("| `")]
    assert [r.split("|")[1].strip() for r in rows] == ["`core`", "`no_her`"]
    empty = Results(variants=[], reps=1, window=(0, 1), tables={"version_check": pd.DataFrame()})
    assert appendix.version_context(d, empty) is None


def test_a_check_file_without_the_tools_columns_names_the_file_and_the_command(tmp_path):
    d = sy.synthetic_design(tmp_path)
    path = load.check_file(d, "pin_on")
    path.parent.mkdir(parents=True)
    path.write_text("variant,seed\ncore,42\n")
    with pytest.raises(ValueError, match=r"pin_on\.csv lacks the columns .*python -m study\.prefix --first"):
        load.version_table(d)
