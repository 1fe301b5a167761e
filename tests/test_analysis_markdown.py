"""Markdown tables that cannot break: escaping, parsing, and the number formats of the report."""

import pytest

from study.analysis import markdown as md


def test_a_pipe_inside_a_cell_is_escaped_and_parses_back():
    text = md.md_table(["variant", "what"], [["per", "priority |TD| + 1e-6"], ["core", "a\nb"]])
    assert "priority \\|TD\\| + 1e-6" in text and "a b" in text
    [(line, header, rows)] = md.parse_tables(text)
    assert line == 1 and header == ["variant", "what"]
    assert rows == [["per", "priority \\|TD\\| + 1e-6"], ["core", "a b"]]
    assert all(len(r) == len(header) for r in rows)


def test_an_unescaped_pipe_would_break_the_row():
    broken = "| variant | what |\n|---|---|\n| per | priority |TD| + 1e-6 |\n"
    [(_, header, rows)] = md.parse_tables(broken)
    assert len(rows[0]) != len(header)


def test_parse_tables_skips_fenced_code_and_finds_every_table():
    text = "| a | b |\n|---|---|\n| 1 | 2 |\n\n```\n| not | a table |\n|---|---|\n```\n\n| c |\n|---|\n| 3 |\n"
    tables = md.parse_tables(text)
    assert [t[1] for t in tables] == [["a", "b"], ["c"]]


def test_a_row_of_the_wrong_length_is_refused():
    with pytest.raises(ValueError, match="cells"):
        md.md_table(["a", "b"], [["1"]])


def test_number_formats():
    assert md.fmt(-0.0001, 2) == "0.00" and md.fmt(float("nan")) == "n/a" and md.fmt(0.125, 2) == "0.12"
    assert md.ci(0.5, 0.4, 0.6) == "0.50 [0.40, 0.60]" and md.ci(0.5, float("nan"), float("nan")) == "0.50"
    assert md.signed_ci(-0.2131, -0.264, -0.162) == "-0.213 [-0.264, -0.162]"
    assert md.pvalue(1 / 252) == "0.00397" and md.pct(0.874) == "87%"
    assert md.listing(["a", "b", "c"]) == "a, b and c" and md.number_word(5) == "five"


def test_the_readme_headline_is_refreshed_from_the_report_summary(tmp_path):
    from study.analysis.report import HEADLINE_END, HEADLINE_START, refresh_headline

    readme = tmp_path / "README.md"
    readme.write_text(f"# t\n\nintro\n{HEADLINE_START}\n| old |\n|---|\n{HEADLINE_END}\n\nrest\n")
    report = "# r\n\n## Summary\n\ntext\n\n| a | b |\n|---|---|\n| 1 | 2 |\n\nafter\n\n| other |\n"
    assert refresh_headline(readme, report)
    assert (
        readme.read_text()
        == f"# t\n\nintro\n{HEADLINE_START}\n| a | b |\n|---|---|\n| 1 | 2 |\n{HEADLINE_END}\n\nrest\n"
    )
    assert not refresh_headline(readme, report)  # unchanged the second time
    bare = tmp_path / "other.md"
    bare.write_text("no markers\n")
    assert not refresh_headline(bare, report) and bare.read_text() == "no markers\n"
