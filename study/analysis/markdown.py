"""Markdown of the report: tables whose cells cannot break them, number formats, and a table parser for tests.

A ``|`` inside a cell would end the cell on a code host (GitHub) and in the HTML rendering; :func:`md_table`
escapes it as ``\\|``, which both render as a plain ``|`` (inside code spans too), and turns newlines into spaces.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence

import numpy as np


def cell(value: object) -> str:
    """One table cell: the text of ``value`` with ``|`` escaped and line breaks replaced by spaces."""
    text = str(value).replace("\r", " ").replace("\n", " ")
    return re.sub(r"(?<!\\)\|", r"\\|", text)


def md_table(header: Sequence[str], rows: Sequence[Sequence[object]]) -> str:
    """A GitHub-flavoured Markdown table (header, separator, one line per row), every cell escaped."""
    lines = ["| " + " | ".join(cell(h) for h in header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    for r in rows:
        if len(r) != len(header):
            raise ValueError(f"a row has {len(r)} cells, the header {len(header)}: {list(r)}")
        lines.append("| " + " | ".join(cell(c) for c in r) + " |")
    return "\n".join(lines) + "\n"


_SPLIT = re.compile(r"(?<!\\)\|")


def split_row(line: str) -> list[str]:
    """The cells of one Markdown table line (``|`` escaped as ``\\|`` stays inside its cell)."""
    inner = line.strip()
    inner = inner[1:] if inner.startswith("|") else inner
    inner = inner[:-1] if inner.endswith("|") and not inner.endswith("\\|") else inner
    return [c.strip() for c in _SPLIT.split(inner)]


def parse_tables(text: str) -> list[tuple[int, list[str], list[list[str]]]]:
    """Every table of a Markdown text outside fenced code: ``(line number of the header, header cells, rows)``.

    A table is a line starting with ``|`` followed by a separator line of dashes; its rows are the following
    lines that start with ``|``."""
    lines = text.splitlines()
    out, fenced, i = [], False, 0
    sep = re.compile(r"^\|?\s*:?-{3,}:?\s*(\|\s*:?-{3,}:?\s*)*\|?\s*$")
    while i < len(lines):
        line = lines[i]
        if line.lstrip().startswith("```"):
            fenced = not fenced
            i += 1
            continue
        if not fenced and line.lstrip().startswith("|") and i + 1 < len(lines) and sep.match(lines[i + 1].strip()):
            header = split_row(line)
            rows, j = [], i + 2
            while j < len(lines) and lines[j].lstrip().startswith("|"):
                rows.append(split_row(lines[j]))
                j += 1
            out.append((i + 1, header, rows))
            i = j
            continue
        i += 1
    return out


# -- numbers ----------------------------------------------------------------------------------------------
def finite(x: object) -> bool:
    return isinstance(x, int | float | np.integer | np.floating) and math.isfinite(float(x))


def fmt(x: float, digits: int = 2) -> str:
    """A number for the report, 'n/a' when not finite, never '-0.00'."""
    if not finite(x):
        return "n/a"
    x = float(x)
    return f"{x:.{digits}f}" if abs(x) >= 0.5 * 10**-digits else f"{0.0:.{digits}f}"


def signed(x: float, digits: int = 3) -> str:
    """A difference with its sign (+0.123), 'n/a' when not finite."""
    if not finite(x):
        return "n/a"
    x = float(x)
    return f"{x:+.{digits}f}" if abs(x) >= 0.5 * 10**-digits else f"{0.0:.{digits}f}"


def ci(v: float, lo: float, hi: float, digits: int = 2) -> str:
    """'v [lo, hi]', 'v' without an interval (one run), 'n/a' without a value."""
    if not finite(v):
        return "n/a"
    if finite(lo) and finite(hi):
        return f"{fmt(v, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"
    return fmt(v, digits)


def signed_ci(v: float, lo: float, hi: float, digits: int = 3) -> str:
    """'+v [+lo, +hi]' for a difference."""
    if not finite(v):
        return "n/a"
    if finite(lo) and finite(hi):
        return f"{signed(v, digits)} [{signed(lo, digits)}, {signed(hi, digits)}]"
    return signed(v, digits)


def pct(x: float, digits: int = 0) -> str:
    """A fraction as a percentage ('87%'), 'n/a' when not finite."""
    return "n/a" if not finite(x) else f"{100 * float(x):.{digits}f}%"


def pvalue(p: float) -> str:
    """A p-value with three significant digits ('0.00397'), 'n/a' when not finite."""
    return "n/a" if not finite(p) else f"{float(p):.3g}"


def figure(name: str, alt: str) -> str:
    """The Markdown of a report figure (PNG) and a link to its PDF."""
    return f"![{alt}](figures/{name}.png)\n\n<sub>PDF: [figures/{name}.pdf](figures/{name}.pdf)</sub>\n"


WORDS = {1: "one", 2: "two", 3: "three", 4: "four", 5: "five", 6: "six", 7: "seven", 8: "eight", 9: "nine", 10: "ten"}


def number_word(n: int) -> str:
    """'five' for 5 (one to ten), else the digits."""
    return WORDS.get(int(n), str(n))


def listing(items: Sequence[str], conj: str = "and") -> str:
    """'a', 'a and b', 'a, b and c'."""
    items = list(items)
    if len(items) <= 1:
        return "".join(items)
    return ", ".join(items[:-1]) + f" {conj} " + items[-1]
