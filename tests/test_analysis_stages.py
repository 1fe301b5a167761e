"""The analysis flows one way: load reads the files, the later stages take its tables. Checked over the source:
no module but the loader reads a file (the page renderer writes its pages), no import circle, every verdict label
defined once, and the verdicts carried as columns of the tables they are computed from."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pandas as pd

from study.analysis import comparisons as cmp
from study.analysis import judge
from study.analysis import oscillation as osc
from study.analysis import stats as st

ANALYSIS = Path(__file__).resolve().parents[1] / "study" / "analysis"
LOADER = "load"
RENDERER = "report"
"""The page renderer: it writes REPORT.md, the CSVs and the figures, and rewrites the README's generated blocks."""
FILE_CALLS = {"read_csv", "read_text", "read_bytes", "read_table", "read_json", "read_parquet", "exists", "is_file"}
FILE_CALLS |= {"glob", "rglob", "iterdir"}


def modules() -> dict[str, ast.Module]:
    return {p.stem: ast.parse(p.read_text(), filename=str(p)) for p in sorted(ANALYSIS.glob("*.py"))}


def file_reads(tree: ast.Module) -> list[str]:
    """Every call in ``tree`` that reads or probes a file: ``open``, ``json.load``, ``tomllib.load(s)``,
    ``np.load`` and the path and pandas readers of :data:`FILE_CALLS`."""
    out = []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Call):
            continue
        f = node.func
        name = f.attr if isinstance(f, ast.Attribute) else f.id if isinstance(f, ast.Name) else ""
        base = ast.unparse(f.value) if isinstance(f, ast.Attribute) else ""
        if (
            name in FILE_CALLS
            or name == "open"
            or (name == "load" and base in ("json", "np", "numpy", "tomllib", "pickle"))
            or (name == "loads" and base == "tomllib")
        ):
            out.append(f"line {node.lineno}: {ast.unparse(node)}")
    return out


def analysis_imports(tree: ast.Module) -> set[str]:
    """The modules of ``study.analysis`` that ``tree`` imports, at module level or inside a function."""
    out: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module:
            if node.module == "study.analysis":
                out |= {a.name for a in node.names}
            elif node.module.startswith("study.analysis."):
                out.add(node.module.split(".")[2])
        elif isinstance(node, ast.Import):
            out |= {a.name.split(".")[2] for a in node.names if a.name.startswith("study.analysis.")}
    return out


def test_no_module_but_the_loader_reads_a_file():
    found = {
        name: reads
        for name, tree in modules().items()
        if name not in (LOADER, RENDERER) and (reads := file_reads(tree))
    }
    assert not found, f"only study/analysis/{LOADER}.py reads files; move these reads there: {found}"


def test_the_loader_imports_no_later_stage():
    later = {"analyze", "comparisons", "inference", "mechanism", "findings", "sections", "figures", "report"}
    assert not analysis_imports(modules()[LOADER]) & later


def test_the_analysis_has_no_import_circle():
    graph = {name: analysis_imports(tree) - {name} for name, tree in modules().items()}
    state: dict[str, int] = {}
    cycles: list[list[str]] = []

    def visit(node: str, path: list[str]) -> None:
        state[node] = 1
        for nxt in sorted(graph.get(node, ())):
            if state.get(nxt) == 1:
                cycles.append([*path[path.index(nxt) :], nxt])
            elif nxt not in state:
                visit(nxt, [*path, nxt])
        state[node] = 2

    for name in sorted(graph):
        if name not in state:
            visit(name, [name])
    assert not cycles, f"import circles in study/analysis: {cycles}"


def _string_constants(tree: ast.Module) -> dict[str, str]:
    """Module-level ``NAME = "text"`` and ``A, B = "x", "y"`` assignments of ``tree``: name -> text."""
    out = {}
    for node in tree.body:
        value = getattr(node, "value", None)
        targets = (
            node.targets if isinstance(node, ast.Assign) else [node.target] if isinstance(node, ast.AnnAssign) else []
        )
        for t in targets:
            if isinstance(t, ast.Name) and isinstance(value, ast.Constant) and isinstance(value.value, str):
                out[t.id] = value.value
            elif isinstance(t, ast.Tuple) and isinstance(value, ast.Tuple):
                for n, v in zip(t.elts, value.elts, strict=False):
                    if isinstance(n, ast.Name) and isinstance(v, ast.Constant) and isinstance(v.value, str):
                        out[n.id] = v.value
    return out


def test_every_verdict_label_is_defined_once_in_the_judge():
    trees = modules()
    labels = set(_string_constants(trees["judge"]).values())
    assert {"supported", "waiting for runs", "not separated", "removes"} <= labels
    again = {
        f"{name}.{const}": text
        for name, tree in trees.items()
        if name != "judge"
        for const, text in _string_constants(tree).items()
        if text in labels
    }
    assert not again, f"verdict labels defined outside study/analysis/judge.py (import them from there): {again}"


def test_the_screen_carries_its_verdict_and_rule_as_columns():
    """Each screen row's verdict is the judge's rule applied to that row's effect and mean, and names its rule."""
    rng = np.random.default_rng(4)
    rows = []
    for v, n, level in (("core", 6, 0.3), ("calm", 6, 0.0), ("same", 6, 0.3)):
        for s in range(n):
            dips = rng.random(26) < (0.4 if level else 0.0)
            p = np.clip(np.r_[np.linspace(0.0, 1.0, 13), np.full(13, 0.97)] - 0.3 * dips * (np.arange(26) > 13), 0, 1)
            for i, x in enumerate(p):
                rows.append({"variant": v, "seed": s, "episode": 20 * i, "success_rate": x, "eval_episodes": 100})
    o = osc.per_run(pd.DataFrame(rows), (300, 500), st.table_seed(1, "oscillation_per_run"))
    sc = cmp.screen(o, ["core", "calm", "same"], "core", 50, st.table_seed(1, "screen"))
    assert {"verdict", "rule"} <= set(sc.columns)
    for r in sc.itertuples():
        assert r.verdict == judge.screen_verdict(r.effect, r.variant_mean, cmp.EQUIVALENCE_MARGIN)
        assert r.rule
    window = sc[sc["segment"] == osc.PRIMARY_SEGMENT].set_index("variant")
    assert window.loc["calm", "verdict"] == judge.REMOVES


def test_every_markdown_table_comes_from_the_view_renderer():
    """``md_table`` is called by ``views.render`` alone: every table of the report is a view (or rows of worded
    cells through ``views.render_rows``)."""
    calls = {
        name: [n.lineno for n in ast.walk(tree) if isinstance(n, ast.Call) and ast.unparse(n.func).endswith("md_table")]
        for name, tree in modules().items()
        if name not in ("views", "markdown")
    }
    assert not {k: v for k, v in calls.items() if v}, "call views.render / views.render_rows instead of md_table"
    rows = [[1, 2.5, "x"], [None, float("nan"), "y|z"]]
    from study.analysis.markdown import md_table
    from study.analysis.views import render_rows

    assert render_rows(["a", "b", "a"], rows) == md_table(["a", "b", "a"], rows)
