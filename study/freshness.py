"""Staleness by content: the lock files that say from which inputs the ablation notebooks, the report and the
README's generated blocks were built.

Training runs are keyed by their config hash and training-code version (:mod:`study.schedule`), the stages by the
contents of the files they read (``results/manifest.csv``, :mod:`study.stages`). Everything built after them is
judged here, by content and never by file times (git sets those in checkout order, so a fresh clone would look
stale): each output group keeps a small committed JSON lock, like DVC's ``dvc.lock``, with one entry per output
holding the build parameters, the sha256 of every input and the sha256 of every file the build wrote:

- ``<results>/ablations/ablations.lock.json``: one entry per ablation notebook (``<results>/ablations/<v>.ipynb``);
- ``<report>/report.lock.json``: the report (REPORT.md, REPORT.html, report.ipynb, ``data/``, ``figures/``);
- ``<report>/readme.lock.json``: the README's generated blocks (``<!-- name:start -->`` ... ``<!-- name:end -->``),
  for the repository's own report only.

An output is **up to date** when its entry exists, its parameters are the ones asked for now, every input hashes to
what the entry records and its files are the ones the build wrote: then a rebuild would write the same bytes. The
inputs of an output (:func:`ablation_target`, :func:`report_target`, :func:`readme_target`) are the run files it
reads, the import closure of the code that builds it (:func:`import_closure`, computed from the code itself, so it
follows the code as it is refactored), the templates and docs that code reads, the design and comparisons files,
the variant files and the schedules they name, and ``requirements*.lock``. A lock entry is written only by
:class:`Build`, after a build succeeded and only when its inputs did not change while it ran, atomically: there is
no command that records a lock without building, so an entry always means that those outputs came from those
inputs. Paths are recorded relative to the repository (or, for a study outside it, to its results folder's
parent), so that a clone or a copied study keeps its locks.

Why not DVC: DVC would do this bookkeeping with its own ``dvc.yaml`` and ``dvc.lock``, but it is not installed, it
would take over ``make study`` (and bring its cache and remotes), and its dependencies are declared by hand, so the
import closure of the analysis code would have to be re-declared at every refactoring. The same idea in the
scheduler keeps one entry point and computes the dependencies from the code itself.
"""

from __future__ import annotations

import ast
import hashlib
import json
import os
import platform
import re
import sys
import tomllib
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import TYPE_CHECKING, Any, TypeVar

from study import design as design_mod
from study.design import BASE_VARIANT, Design
from study.runs import atomic_write_text, folder_lock

if TYPE_CHECKING:
    from study.executors import Job

T = TypeVar("T")

LOCK_SCHEMA = 1
"""The lock files' format version; a lock of another version counts as absent (everything is rebuilt)."""
ABLATION_LOCK = "ablations.lock.json"
"""The ablation notebooks' lock, in ``<results>/ablations/``."""
REPORT_LOCK = "report.lock.json"
"""The report's lock, in the report folder."""
README_LOCK = "readme.lock.json"
"""The lock of the README's generated blocks, in the report folder."""
LOCK_SUFFIX = ".lock.json"
ABSENT = "absent"
"""What a lock records for an input or output file that does not exist."""

CODE_ROOT = design_mod.REPO_ROOT
"""Where the code, notebooks, docs and ``requirements*.lock`` are read from (a test points it at a copy)."""
README = design_mod.REPO_ROOT / "README.md"
"""The README whose generated blocks the repository's own report writes."""

ABLATION_RUN_FILES = ("run.json", "evals.csv", "train.csv")
"""The files of a run folder that an ablation notebook reads: run.json (its state in the notebook's plan, which
also needs train.csv to exist) and evals.csv (every plot)."""
REPORT_RUN_FILES = ("run.json", "evals.csv", "train.csv", "eval_goals.csv")
"""The files of a run folder that the report reads (never the actor or the executed train notebook)."""
DEEP_PACKAGES = ("study.analysis",)
"""Packages whose imports inside functions count too: the report and the notebooks call into their functions.
Elsewhere only module-level imports count (what importing a module runs), besides the entry points' own."""
GENERATED_BLOCK = re.compile(r"<!-- ([\w-]+):start -->\n?(.*?)<!-- \1:end -->", re.S)
"""A generated block of the README."""


# -- hashing ---------------------------------------------------------------------------------------------
_SHA: dict[tuple[str, int, int, int, int], str] = {}


def _stat_key(path: Path) -> tuple[str, int, int, int, int] | None:
    """What identifies a file's current version for the memos (None when it does not exist)."""
    try:
        st = os.stat(path)
    except (FileNotFoundError, NotADirectoryError):
        return None
    return (str(path), st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)


def file_sha256(path: Path) -> str:
    """The sha256 of the file's bytes (hex), or :data:`ABSENT`; memoised for this process while the file's size,
    inode and times stay the same (any write changes its ctime)."""
    key = _stat_key(Path(path))
    if key is None or not Path(path).is_file():
        return ABSENT
    if key not in _SHA:
        h = hashlib.sha256()
        with open(path, "rb") as f:
            for chunk in iter(lambda: f.read(1 << 20), b""):
                h.update(chunk)
        _SHA[key] = h.hexdigest()
    return _SHA[key]


def text_sha256(text: str) -> str:
    """The sha256 (hex) of ``text`` as UTF-8."""
    return hashlib.sha256(text.encode()).hexdigest()


def folder_digest(folder: Path, names: Iterable[str]) -> str:
    """One sha256 for the files ``names`` of ``folder``: of the lines ``<name> <sha256 or absent>``."""
    return text_sha256("".join(f"{n} {file_sha256(folder / n)}\n" for n in sorted(names)))


# -- labels ------------------------------------------------------------------------------------------------
def _inside(path: Path, root: Path) -> str | None:
    try:
        return Path(path).resolve().relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        return None


def results_label(d: Design) -> str:
    """How a lock names the results root: relative to the repository, else by its folder's name."""
    return _inside(d.results_root, design_mod.REPO_ROOT) or Path(d.results_root).name


def report_label(d: Design) -> str:
    """How a lock names the report folder: under the results root as ``<results label>/<rest>``, else relative to
    the repository, else by its folder's name."""
    rest = _inside(d.report_dir, d.results_root)
    if rest is not None:
        return results_label(d) if rest == "." else f"{results_label(d)}/{rest}"
    return _inside(d.report_dir, design_mod.REPO_ROOT) or Path(d.report_dir).name


def study_label(path: Path, d: Design) -> str:
    """How a lock names a file of the study: under the report folder or the results root by their labels
    (:func:`report_label`, :func:`results_label`), else relative to the repository, else ``<folder>/<name>`` (a
    design or variant file in a copied folder)."""
    for root, label in ((d.report_dir, report_label(d)), (d.results_root, results_label(d))):
        rest = _inside(path, root)
        if rest is not None:
            return label if rest == "." else f"{label}/{rest}"
    return _inside(path, design_mod.REPO_ROOT) or f"{Path(path).parent.name}/{Path(path).name}"


def code_label(path: Path) -> str:
    """How a lock names a file of the code: relative to :data:`CODE_ROOT`."""
    return _inside(path, CODE_ROOT) or Path(path).as_posix()


# -- the import closure ------------------------------------------------------------------------------------
def own_packages(root: Path | None = None) -> tuple[str, ...]:
    """The project's top-level packages: the folders of the code root holding an ``__init__.py``."""
    root = root or CODE_ROOT
    return tuple(sorted(p.parent.name for p in root.glob("*/__init__.py")))


def module_file(name: str, root: Path | None = None) -> Path | None:
    """The file of the project's module ``name`` (a package's ``__init__.py``), or None when it is not one."""
    p = (root or CODE_ROOT).joinpath(*name.split("."))
    if (p / "__init__.py").is_file():
        return p / "__init__.py"
    if p.with_suffix(".py").is_file():
        return p.with_suffix(".py")
    return None


def _module_name(path: Path, root: Path) -> str:
    rel = Path(path).resolve().relative_to(root.resolve()).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


_PARSED: dict[tuple[str, int, int, int, int], tuple[list[tuple[str, bool]], frozenset[str]]] = {}


def _parse(path: Path, module: str) -> tuple[list[tuple[str, bool]], frozenset[str]]:
    """The modules ``path`` imports as ``(name, inside a function)`` (absolute names, the ``from`` form giving
    both the module and module.name; none under ``if TYPE_CHECKING:``) and its string constants; memoised like
    :func:`file_sha256`."""
    key = _stat_key(path)
    if key is not None and key in _PARSED:
        return _PARSED[key]
    tree = ast.parse(Path(path).read_bytes(), filename=str(path))
    package = module if path.name == "__init__.py" else module.rpartition(".")[0]
    found: list[tuple[str, bool]] = []
    strings: set[str] = set()

    def visit(node: ast.AST, lazy: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, ast.If) and "TYPE_CHECKING" in ast.unparse(child.test):
                for stmt in child.orelse:
                    visit(stmt, lazy)
                continue
            if isinstance(child, ast.Import):
                found.extend((a.name, lazy) for a in child.names)
            elif isinstance(child, ast.ImportFrom):
                if child.level:
                    base_parts = package.split(".") if package else []
                    base_parts = base_parts[: len(base_parts) - child.level + 1]
                    base = ".".join(base_parts + ([child.module] if child.module else []))
                else:
                    base = child.module or ""
                found.append((base, lazy))
                found.extend((f"{base}.{a.name}", lazy) for a in child.names if a.name != "*")
            elif isinstance(child, ast.Constant) and isinstance(child.value, str) and len(child.value) < 200:
                strings.add(child.value)
            visit(child, lazy or isinstance(child, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda))

    visit(tree, False)
    out = (found, frozenset(strings))
    if key is not None:
        _PARSED[key] = out
    return out


def import_closure(entries: Iterable[str | Path], root: Path | None = None) -> list[Path]:
    """The files of the project's own modules that running ``entries`` imports, the entries included.

    ``entries`` are module names (``"study.analysis.report"``) or files (``notebooks/report.py``). Followed
    transitively, restricted to :func:`own_packages`: every module-level import (what importing a module runs,
    each parent package's ``__init__.py`` included), and the imports inside functions of the entries and of
    :data:`DEEP_PACKAGES` (the functions a build calls). Imports under ``if TYPE_CHECKING:`` never run and do not
    count. Names imported through ``importlib`` at run time are not seen.
    """
    root = root or CODE_ROOT
    packages = set(own_packages(root))
    todo: list[tuple[Path, str, bool]] = []
    for e in entries:
        if isinstance(e, Path):
            path = e if e.is_absolute() else root / e
            todo.append((path, _module_name(path, root) if _inside(path, root) else "__main__", True))
        else:
            path = module_file(e, root)
            if path is None:
                raise ValueError(f"{e!r} is not a module of the project under {root}")
            todo.append((path, e, True))
            todo += [(p, n, False) for n, p in _parents(e, root)]
    seen: dict[Path, bool] = {}
    while todo:
        path, module, entry = todo.pop()
        deep = entry or any(module == p or module.startswith(p + ".") for p in DEEP_PACKAGES)
        if path in seen and (seen[path] or not deep):
            continue
        seen[path] = deep
        for name, lazy in _parse(path, module)[0]:
            if (lazy and not deep) or name.split(".")[0] not in packages:
                continue
            parts = name.split(".")
            for i in range(1, len(parts) + 1):
                sub = ".".join(parts[:i])
                p = module_file(sub, root)
                if p is not None:
                    todo.append((p, sub, False))
    return sorted(seen, key=lambda p: code_label(p))


def _parents(module: str, root: Path) -> list[tuple[str, Path]]:
    parts = module.split(".")
    out = []
    for i in range(1, len(parts)):
        p = module_file(".".join(parts[:i]), root)
        if p is not None:
            out.append((".".join(parts[:i]), p))
    return out


def read_files(modules: Iterable[Path]) -> list[Path]:
    """The data files the code of ``modules`` reads besides the runs: the ``templates/`` folder next to a module that
    names it, and every file of ``docs/`` that a module names (a string constant equal to its file name)."""
    docs = CODE_ROOT / "docs"
    out: set[Path] = set()
    for path in modules:
        strings = _parse(path, _module_name(path, CODE_ROOT) if _inside(path, CODE_ROOT) else "__main__")[1]
        if "templates" in strings and (path.parent / "templates").is_dir():
            out |= {p for p in (path.parent / "templates").rglob("*") if p.is_file() and "__pycache__" not in p.parts}
        out |= {docs / s for s in strings if "/" not in s and s.endswith(".md") and (docs / s).is_file()}
    return sorted(out)


def code_inputs(entries: Iterable[str | Path]) -> dict[str, str]:
    """Label -> sha256 of the code that builds an output: the import closure of ``entries``, the templates and docs
    it reads, and the package locks ``requirements*.lock``."""
    modules = import_closure(entries)
    files = [*modules, *read_files(modules), *sorted(CODE_ROOT.glob("requirements*.lock"))]
    return {code_label(p): file_sha256(p) for p in files}


# -- the inputs of the study -------------------------------------------------------------------------------
def design_files(d: Design, comparisons: bool) -> list[Path]:
    """The design's own file (``designs/<name>.toml``) and, with ``comparisons``, the comparisons file it names."""
    src = d.source or design_mod.DESIGNS_DIR / f"{d.name}.toml"
    if not src.is_file():
        return []
    out = [src]
    if comparisons:
        try:
            name = tomllib.loads(src.read_text()).get("comparisons")
        except tomllib.TOMLDecodeError:
            name = None
        if isinstance(name, str):
            out.append(src.parent / name)
    return out


def variant_files(variants: Iterable[str]) -> list[Path]:
    """The variant files of ``variants`` (core's always: every config starts from it) and the files they name
    relative to the repository (the behaviour entropy schedules in ``ablations/schedules/``)."""
    out: list[Path] = []
    for v in dict.fromkeys([BASE_VARIANT, *variants]):
        path = design_mod.variant_file(v)
        out.append(path)
        try:
            values = tomllib.loads(path.read_text()).values() if path.is_file() else ()
        except tomllib.TOMLDecodeError:
            values = ()
        out += [design_mod.REPO_ROOT / s for s in values if isinstance(s, str) and (design_mod.REPO_ROOT / s).is_file()]
    return list(dict.fromkeys(out))


def run_inputs(d: Design, variants: Iterable[str], names: tuple[str, ...]) -> dict[str, str]:
    """Label -> digest (:func:`folder_digest`) of the files ``names`` of every run of ``variants`` in ``d``."""
    out = {}
    for v in variants:
        for s in d.seeds_of(v):
            folder = d.run_dir(v, s)
            out[f"{study_label(folder, d)}/{{{','.join(names)}}}"] = folder_digest(folder, names)
    return out


def results_inputs(d: Design) -> list[Path]:
    """The files of the results root the report reads besides the run folders: every file there (the stage outputs,
    ``study_log.csv``, ``bench_floor.json``, ``rollouts/``, ``previous/``, ``version/`` ...) except the run folders,
    the ablation notebooks, the logs, the report folder, other designs' results roots inside it, lock files and
    temporaries."""
    root = Path(d.results_root)
    skip = {Path(p).resolve() for p in (d.runs_dir, d.ablations_dir, d.logs_dir, d.report_dir)}
    try:
        others = [o.results_root for o in design_mod.designs().values()]
    except design_mod.DesignError:  # a broken design file is reported where it is used
        others = []
    skip |= {Path(o).resolve() for o in others if Path(o).resolve() != root.resolve()}
    out = []
    for folder, dirs, files in os.walk(root):
        here = Path(folder)
        dirs[:] = sorted(x for x in dirs if (here / x).resolve() not in skip)
        out += [here / f for f in sorted(files) if not _scratch_name(f)]
    return out


def _scratch_name(name: str) -> bool:
    """Not an input or output: a lock file, a temporary or hidden file, a failed notebook."""
    return name.endswith((LOCK_SUFFIX, ".tmp", ".failed.ipynb")) or name.startswith(".")


def files_under(folder: Path) -> list[Path]:
    """The files under ``folder`` but locks, temporaries and hidden files (an output's files)."""
    if not Path(folder).is_dir():
        return []
    return sorted(p for p in Path(folder).rglob("*") if p.is_file() and not _scratch_name(p.name))


def python_version() -> str:
    """The Python that builds (executed notebooks record it in their metadata)."""
    return platform.python_version()


def portable_parameters(d: Design, parameters: dict[str, Any]) -> dict[str, Any]:
    """A build's parameters as a lock records them: ``results_root`` and ``report_dir`` by their labels, the rest
    as JSON."""
    out = dict(parameters)
    if "results_root" in out:
        out["results_root"] = results_label(d)
    if "report_dir" in out:
        out["report_dir"] = report_label(d)
    return json.loads(json.dumps(out, sort_keys=True, default=str))


# -- targets -----------------------------------------------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Target:
    """One output whose freshness is judged by content: the entry of its lock, the parameters it is built with,
    how to hash its inputs and its outputs, and the temporaries a stopped build may leave."""

    name: str
    """The output as messages name it, e.g. ``results/ablations/per.ipynb``."""
    lock: Path
    entry: str
    params: dict[str, Any]
    inputs: Callable[[], dict[str, str]]
    outputs: Callable[[], dict[str, str]]
    scratch: tuple[tuple[Path, str], ...] = ()
    """``(folder, glob)`` of the temporaries a build writes there (removed before and after every build)."""

    def deps(self) -> dict[str, str]:
        """Label -> sha256 of every input, now."""
        return dict(sorted(self.inputs().items()))

    def outs(self) -> dict[str, str]:
        """Label -> sha256 of every output file, now."""
        return dict(sorted(self.outputs().items()))


def notebook_scratch(output: Path) -> tuple[tuple[Path, str], ...]:
    """The temporaries of executing a notebook into ``output`` (:func:`study.notebooks.execute_notebook`)."""
    stem = Path(output).stem
    return ((Path(output).parent, f".{stem}.tmp.ipynb"), (Path(output).parent, f".{stem}.src.ipynb"))


def ablation_target(d: Design, variant: str, job: Job) -> Target:
    """The ablation notebook of ``variant`` (``job``: :func:`study.schedule.ablation_job`): its inputs are the
    run files it reads of ``variant`` and the base variant, the code of ``notebooks/ablation.py`` and the notebook
    runner, the design file, the two variant files (and the schedules they name) and the package locks."""
    variants = list(dict.fromkeys([BASE_VARIANT, variant]))
    notebook = CODE_ROOT / design_mod.NOTEBOOKS_DIR.relative_to(design_mod.REPO_ROOT) / f"{job.notebook}.py"

    def inputs() -> dict[str, str]:
        out = code_inputs([notebook, "study.notebooks"])
        out |= {study_label(p, d): file_sha256(p) for p in [*design_files(d, False), *variant_files(variants)]}
        return out | run_inputs(d, variants, ABLATION_RUN_FILES)

    return Target(
        name=study_label(job.output, d),
        lock=d.ablations_dir / ABLATION_LOCK,
        entry=variant,
        params=portable_parameters(d, job.parameters) | {"python": python_version()},
        inputs=inputs,
        outputs=lambda: {study_label(job.output, d): file_sha256(job.output)},
        scratch=notebook_scratch(job.output),
    )


def report_target(d: Design, job: Job) -> Target:
    """The report of ``d`` (``job``: :func:`study.schedule.report_job`, whose parameters are the build's): its
    inputs are the run files the report reads of every run of the design, every other file of the results root it
    reads (:func:`results_inputs`), the code of ``notebooks/report.py`` and the report builder
    (``study.analysis.report``) with its templates and docs, the design and comparisons files, the variant files
    and the package locks; its outputs every file of the report folder."""
    notebook = CODE_ROOT / design_mod.NOTEBOOKS_DIR.relative_to(design_mod.REPO_ROOT) / f"{job.notebook}.py"

    def inputs() -> dict[str, str]:
        out = code_inputs([notebook, "study.analysis.report"])
        files = [*design_files(d, True), *variant_files(d.variants), *results_inputs(d)]
        out |= {study_label(p, d): file_sha256(p) for p in files}
        return out | run_inputs(d, d.variants, REPORT_RUN_FILES)

    def outputs() -> dict[str, str]:
        return {study_label(p, d): file_sha256(p) for p in files_under(d.report_dir)} or {
            study_label(d.report_dir / "REPORT.md", d): ABSENT
        }

    scratch = (*notebook_scratch(job.output), (d.report_dir, ".*.tmp"))
    return Target(
        name=study_label(d.report_dir / "REPORT.md", d),
        lock=d.report_dir / REPORT_LOCK,
        entry="report",
        params=portable_parameters(d, job.parameters) | {"python": python_version()},
        inputs=inputs,
        outputs=outputs,
        scratch=scratch,
    )


def readme_blocks(text: str) -> dict[str, str]:
    """The generated blocks of a README: name -> the text between its start and end markers."""
    return {m.group(1): m.group(2) for m in GENERATED_BLOCK.finditer(text)}


def publishes_readme(d: Design) -> bool:
    """Whether building ``d``'s report writes the README's generated blocks: the repository's own report does
    (:func:`study.analysis.report.publishes_readme`), a report built anywhere else never does."""
    return Path(d.report_dir).resolve() == (design_mod.REPO_ROOT / "report").resolve()


def readme_target(d: Design, readme: Path | None = None) -> Target | None:
    """The README's generated blocks (:data:`README`, or ``readme``) when ``d``'s report writes them
    (:func:`publishes_readme`), else None. Inputs: REPORT.md, the names of the report's figures (the README shows
    one when it exists) and the code of ``study.analysis.report``; outputs: the text of each block."""
    if not publishes_readme(d):
        return None
    readme = readme or README
    report = d.report_dir / "REPORT.md"

    def inputs() -> dict[str, str]:
        figures = sorted(p.name for p in files_under(d.report_dir / "figures"))
        return code_inputs(["study.analysis.report"]) | {
            study_label(report, d): file_sha256(report),
            study_label(d.report_dir / "figures", d) + "/ (names)": text_sha256("\n".join(figures)),
        }

    def outputs() -> dict[str, str]:
        text = readme.read_text() if readme.is_file() else ""
        blocks = readme_blocks(text)
        return {f"{readme.name}#{k}": text_sha256(v) for k, v in blocks.items()} or {readme.name: ABSENT}

    return Target(
        name=f"{readme.name}'s generated blocks",
        lock=d.report_dir / README_LOCK,
        entry="readme",
        params={},
        inputs=inputs,
        outputs=outputs,
        scratch=((readme.parent, f".{readme.name}.tmp"),),
    )


# -- locks -------------------------------------------------------------------------------------------------
def read_lock(path: Path) -> dict[str, Any]:
    """The entries of a lock file (output name -> entry); empty when it is missing, unreadable or of another
    :data:`LOCK_SCHEMA`."""
    try:
        data = json.loads(Path(path).read_text())
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict) or data.get("schema") != LOCK_SCHEMA or not isinstance(data.get("stages"), dict):
        return {}
    return data["stages"]


def lock_text(entries: dict[str, Any]) -> str:
    """A lock file's text: sorted keys, two-space indents, a final newline (the same entries, the same bytes)."""
    body = {
        "about": "written by study/freshness.py after each successful build; never edit it by hand",
        "schema": LOCK_SCHEMA,
        "stages": entries,
    }
    return json.dumps(body, indent=2, sort_keys=True) + "\n"


def _differences(old: dict[str, Any], new: dict[str, Any]) -> list[str]:
    return sorted(k for k in old.keys() | new.keys() if old.get(k) != new.get(k))


def _listing(keys: list[str], limit: int = 4) -> str:
    more = f" (+{len(keys) - limit} more)" if len(keys) > limit else ""
    return ", ".join(keys[:limit]) + more


def stale_reason(target: Target) -> str:
    """Why ``target`` must be rebuilt, or ``''`` when it is up to date (see the module's docstring)."""
    outs = target.outs()
    missing = [k for k, v in outs.items() if v == ABSENT]
    if missing:
        return f"missing ({_listing(missing)})"
    entry = read_lock(target.lock).get(target.entry)
    if not isinstance(entry, dict):
        return f"no entry in {target.lock.name} (not built under a content lock yet, or the lock was removed)"
    params = entry.get("params", {})
    changed = _differences(params, target.params)
    if changed:
        return "build parameters changed: " + ", ".join(
            f"{k} {params.get(k, ABSENT)!r} -> {target.params.get(k, ABSENT)!r}" for k in changed
        )
    changed = _differences(entry.get("deps", {}), target.deps())
    if changed:
        return f"inputs changed: {_listing(changed)}"
    changed = _differences(entry.get("outs", {}), outs)
    if changed:
        return f"its files differ from the ones its build wrote: {_listing(changed)}"
    return ""


def is_stale(target: Target) -> bool:
    """Whether ``target`` must be rebuilt (:func:`stale_reason`)."""
    return bool(stale_reason(target))


def remove_scratch(target: Target) -> list[Path]:
    """Delete the temporaries a build of ``target`` writes (a stopped build's leftovers); returns them."""
    gone = []
    for folder, pattern in target.scratch:
        if Path(folder).is_dir():
            for p in Path(folder).glob(pattern):
                if p.is_file():
                    p.unlink(missing_ok=True)
                    gone.append(p)
    return gone


def _record(target: Target, before: dict[str, str] | None) -> bool:
    """Write ``target``'s lock entry for the outputs as they are now; only :class:`Build` calls it, after a
    successful build. Refused (False, with a line on stderr) when an output is missing or the inputs changed while
    it ran (``before``: the inputs when it started; None: the build made them itself, as the report makes the
    README's)."""
    deps = target.deps()
    if before is not None and deps != before:
        changed = _listing(_differences(before, deps))
        print(f"{target.name}: inputs changed while it was built ({changed}); lock not written", file=sys.stderr)
        return False
    outs = target.outs()
    if any(v == ABSENT for v in outs.values()):
        print(f"{target.name}: the build did not write every output; lock not written", file=sys.stderr)
        return False
    target.lock.parent.mkdir(parents=True, exist_ok=True)
    with folder_lock(target.lock.parent):  # two builds (two ablations) may update one lock file at once
        entries = read_lock(target.lock)
        entries[target.entry] = {"params": target.params, "deps": deps, "outs": outs}
        atomic_write_text(target.lock, lock_text(dict(sorted(entries.items()))))
    return True


class Build:
    """One build of ``target``, as a context manager: the temporaries of an earlier, stopped build are removed and
    the inputs hashed on entry; on exit the temporaries are removed again (however the block ends), and the lock
    entry is written only when the block ended without an exception after setting :attr:`ok`, and the inputs did
    not change meanwhile. ``inputs_made_here``: the block makes the inputs itself (the report makes the README's),
    so they are hashed on exit.

    ::

        with Build(target) as b:
            result = run_the_build()
            b.ok = result.ok
    """

    def __init__(self, target: Target, inputs_made_here: bool = False) -> None:
        self.target = target
        self.inputs_made_here = inputs_made_here
        self.before: dict[str, str] | None = None
        self.ok = False
        self.recorded = False

    def __enter__(self) -> Build:
        remove_scratch(self.target)
        self.before = None if self.inputs_made_here else self.target.deps()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        remove_scratch(self.target)
        if exc_type is None and self.ok:
            self.recorded = _record(self.target, self.before)


def build(target: Target, action: Callable[[], T], succeeded: Callable[[T], bool] = lambda _r: True) -> T:
    """Run ``action`` (the build of ``target``) in a :class:`Build`: its lock entry is written when it returns a
    result that ``succeeded``; an exception (Ctrl-C included) leaves the lock as it was and no temporary behind."""
    with Build(target) as b:
        result = action()
        b.ok = succeeded(result)
    return result
