"""The front door and the docs: relative links resolve inside the repository, tables are well formed, the
README stays short and its headline table is the report's."""

from __future__ import annotations

import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
README = ROOT / "README.md"
DOCS = sorted((ROOT / "docs").glob("*.md"))
PAGES = [README, *DOCS, ROOT / "bench" / "README.md"]
MAX_README_LINES = 200

INLINE_LINK = re.compile(r"!?\[[^\]]*\]\(\s*<?([^)\s>]+)>?(?:\s+\"[^\"]*\")?\s*\)")
REFERENCE_LINK = re.compile(r"^\s{0,3}\[[^\]]+\]:\s*<?(\S+?)>?(?:\s+.*)?$")
HTML_LINK = re.compile(r"<(?:a|img)\b[^>]*?\b(?:href|src)=\"([^\"]+)\"", re.IGNORECASE)
EXTERNAL = re.compile(r"^(?:[a-z][a-z0-9+.-]*:|//)", re.IGNORECASE)
INLINE_CODE = re.compile(r"(`+)(?:(?!\1).)+?\1")


def prose_lines(text: str) -> list[tuple[int, str]]:
    """(line number, line) of a Markdown page outside fenced code blocks."""
    out, fence = [], None
    for i, line in enumerate(text.splitlines(), 1):
        m = re.match(r"^\s{0,3}(`{3,}|~{3,})", line)
        if m and (fence is None or m.group(1)[0] == fence[0] and len(m.group(1)) >= len(fence)):
            fence = None if fence else m.group(1)
            continue
        if fence is None:
            out.append((i, line))
    return out


def links(page: Path) -> list[tuple[int, str]]:
    """(line, target) of every link and image of ``page``, code spans and fenced code left out."""
    found = []
    for i, line in prose_lines(page.read_text()):
        text = INLINE_CODE.sub("", line)
        targets = INLINE_LINK.findall(text) + HTML_LINK.findall(text)
        m = REFERENCE_LINK.match(text)
        if m:
            targets.append(m.group(1))
        found += [(i, t) for t in targets]
    return found


def cells(row: str) -> int:
    """Cells of a table row: unescaped pipes split it (a ``\\|`` is content), the outer pipes are optional."""
    body = row.strip()
    parts = re.split(r"(?<!\\)\|", body)
    if body.startswith("|"):
        parts = parts[1:]
    if body.endswith("|") and not body.endswith("\\|"):
        parts = parts[:-1]
    return len(parts)


DELIMITER = re.compile(r"^\s*\|?\s*:?-+:?\s*(\|\s*:?-+:?\s*)*\|?\s*$")


def tables(page: Path) -> list[list[tuple[int, str]]]:
    """Every Markdown table of ``page`` (outside fenced code): its header, delimiter and body rows."""
    lines = prose_lines(page.read_text())
    found, k = [], 0
    while k < len(lines) - 1:
        (i, head), (j, delim) = lines[k], lines[k + 1]
        if "|" in head and j == i + 1 and DELIMITER.match(delim) and "-" in delim:
            table = [(i, head), (j, delim)]
            k += 2
            while k < len(lines) and lines[k][0] == table[-1][0] + 1 and "|" in lines[k][1] and lines[k][1].strip():
                table.append(lines[k])
                k += 1
            found.append(table)
        else:
            k += 1
    return found


def test_the_pages_exist():
    assert README.is_file()
    assert {p.name for p in DOCS} >= {"protocol.md", "pipeline.md", "cluster.md", "troubleshooting.md"}
    assert (ROOT / "bench" / "README.md").is_file()


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_relative_link_points_to_a_file_in_the_repository(page):
    broken = []
    for line, target in links(page):
        if EXTERNAL.match(target) or target.startswith("#"):
            continue
        path = target.split("#", 1)[0].split("?", 1)[0]
        resolved = (page.parent / path).resolve()
        if not resolved.is_relative_to(ROOT) or not resolved.exists():
            broken.append(f"{page.relative_to(ROOT)}:{line}: {target}")
    assert not broken, "links to no file of the repository:\n" + "\n".join(broken)


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_every_table_row_has_the_header_number_of_cells(page):
    bad = []
    for table in tables(page):
        want = cells(table[0][1])
        bad += [
            f"{page.relative_to(ROOT)}:{i}: {cells(row)} cells, header {want}" for i, row in table if cells(row) != want
        ]
    assert not bad, "\n".join(bad)


@pytest.mark.parametrize("page", PAGES, ids=[str(p.relative_to(ROOT)) for p in PAGES])
def test_nothing_points_outside_the_repository(page):
    text = page.read_text()
    for needle in ("../shared", "shared folder", "PROTOCOL.md"):
        assert needle not in text, f"{page.relative_to(ROOT)} names {needle!r}, which is not in the repository"


def test_readme_is_a_front_door():
    lines = README.read_text().splitlines()
    assert len(lines) <= MAX_README_LINES, f"README.md has {len(lines)} lines; move detail to docs/"
    first_screen = "\n".join(lines[:40])
    assert "<!-- headline:start -->" in first_screen and "report/figures/" in first_screen
    assert "make study" in README.read_text() and "make test" in README.read_text()


def headline(text: str, start: str, end: str | None) -> list[str]:
    """The table lines between ``start`` and ``end`` (or the first table after ``start``)."""
    body = text.split(start, 1)[1]
    if end is not None:
        body = body.split(end, 1)[0]
    rows, seen = [], False
    for line in body.splitlines():
        if line.startswith("|"):
            rows.append(line.rstrip())
            seen = True
        elif seen:
            break
    return rows


def test_readme_headline_table_is_the_report_summary_table():
    """The README shows the report's headline table as it is (the abstract's table of every change against core);
    refresh it when the report changes."""
    from study.analysis.report import headline_table

    ours = headline(README.read_text(), "<!-- headline:start -->", "<!-- headline:end -->")
    report = headline_table((ROOT / "report" / "REPORT.md").read_text())
    assert ours and ours == report, "rebuild the report: README.md's headline region is the report's headline table"


def test_readme_test_commands_exist_in_the_makefile():
    makefile = (ROOT / "Makefile").read_text()
    readme = README.read_text()
    for target in re.findall(r"`make ([a-z-]+)", readme):
        assert re.search(rf"^{re.escape(target)}:", makefile, re.M), f"README names `make {target}`, no such target"
