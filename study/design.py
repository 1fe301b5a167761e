"""The study designs (read from ``designs/*.toml``) and every path the project reads or writes.

This is the one module that knows where things live. Nothing else hard-codes a path, a seed list or a
variant list: a design file names its variants, seeds, overrides and output folders, and the comparisons
file it names declares how the hypotheses are tested. It imports nothing of ours, so every other module can
depend on it.
"""

from __future__ import annotations

import difflib
import hashlib
import os
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from study import schema

REPO_ROOT = Path(__file__).resolve().parent.parent
# STUDY_ABLATIONS points at another set of variant files (the pipeline tests edit a copy).
ABLATIONS_DIR = Path(os.environ.get("STUDY_ABLATIONS", REPO_ROOT / "ablations"))
NOTEBOOKS_DIR = REPO_ROOT / "notebooks"
# Checkpoints and other regenerable state: never committed (see .gitignore).
CACHE_ROOT = Path(os.environ.get("STUDY_CACHE", REPO_ROOT / ".cache"))

SCRATCH_ROOT = REPO_ROOT / "results-scratch"
"""Where ``python -m study train`` writes a run that is not one of the full design's runs (any ``--episodes`` or
``--set``, a seed or variant the design does not list) unless ``--out`` or ``--results`` names a folder: git
ignores it, so a trial run never replaces or joins the committed ones in ``results/``."""

DESIGNS_DIR = Path(os.environ.get("STUDY_DESIGNS", REPO_ROOT / "designs"))
"""The design files (``<name>.toml``) and the comparisons they name; STUDY_DESIGNS points at another folder."""

TRAINING_SOURCES = (
    "agents",
    "study/config.py",
    "study/envs.py",
    "study/seeding.py",
    "study/fastobs.py",
    "study/guard.py",
    "study/instruments.py",
    "study/schema.py",
    "study/train.py",
    "study/group.py",
    "study/checkpoint.py",
    "study/entropy_schedule.py",
    "study/sb3.py",
    "study/numerics.py",
    "study/runs.py",
    "requirements.lock",
    "requirements-bench.lock",
)
"""What decides what a run computes, besides its config: the agent, the training modules and the locked
package versions (paths relative to the repository root; a folder means its ``*.py`` files)."""
TRAINING_IDENTITIES = REPO_ROOT / "results" / "training_identities.toml"  # proven equivalent: study.runs

BASE_VARIANT = "core"
PREDICTIONS = ("higher", "lower", "two-sided")
ACCOUNTS = ("margin", "coverage", "objective")
"""The accounts of the oscillation's mechanism a comparison can state predictions for (``accounts``)."""
ACCOUNT_PREDICTIONS = ("higher", "lower", "same", "follows margin")
"""An account's prediction for a variant's short-term risk against its baseline's: a direction, no change, or
'follows margin' (no direction of its own: the risk tracks the measured final-distance margin)."""


class DesignError(ValueError):
    """A design file that cannot be used; the message names the file, the line and the fix."""


def did_you_mean(name: object, choices: list[str] | tuple[str, ...]) -> str:
    """``" (did you mean 'x'?)"`` for the choice closest to a misspelled ``name`` (difflib), else ``""``."""
    close = difflib.get_close_matches(str(name), list(choices), n=1)
    return f" (did you mean {close[0]!r}?)" if close else ""


@dataclass(frozen=True)
class Comparison:
    """One comparison that tests a hypothesis: ``variant`` minus ``baseline``, moving ``factor``."""

    hypothesis: str
    """"H1".."H4" (the paper's hypotheses on the oscillation) or "storage" (a question of ours)."""
    question: str
    """The hypothesis in a few words."""
    variant: str
    baseline: str
    factor: str
    """The factor the comparison moves, in words."""
    predicted: str
    """The variant's post-convergence oscillation against the baseline's if the hypothesis holds:
    'higher', 'lower' or 'two-sided'."""
    moved: tuple[str, ...] = ()
    """train.csv diagnostics that must differ between the two variants (the manipulation check)."""
    held: tuple[str, ...] = ()
    """train.csv diagnostics that must not differ."""
    also_moves: str = ""
    """Other factors the comparison moves ('' for a one-factor comparison)."""
    family: str = ""
    """The family of tests it is corrected with ('' : its hypothesis)."""
    accounts: tuple[tuple[str, str], ...] = ()
    """(account, prediction) pairs: what each account of the oscillation's mechanism predicts for the variant's
    short-term risk against the baseline's (:data:`ACCOUNT_PREDICTIONS`); empty when none is declared."""
    planned: bool = False
    """An arm of a later study: its variant files may not exist yet, and it joins a report only when both of its
    variants are in the design."""

    @property
    def predictions(self) -> dict[str, str]:
        """:attr:`accounts` as a mapping."""
        return dict(self.accounts)

    @property
    def variants(self) -> tuple[str, str]:
        return (self.variant, self.baseline)

    @property
    def family_name(self) -> str:
        return self.family or self.hypothesis

    @property
    def one_factor(self) -> bool:
        return not self.also_moves


@dataclass(frozen=True)
class DoseResponse:
    """Variants that hold increasing doses of one factor (for example the episodes of history held)."""

    hypothesis: str
    variants: tuple[str, ...]
    doses: tuple[float, ...]
    dose_label: str


@dataclass(frozen=True)
class DoseFamily:
    """Variants that differ in one factor's level, shown as a dose curve of the short-term risk (descriptive: no
    test). ``dose``: how a run's dose is read from its config (:data:`DOSE_KINDS`); ``late``: the train.csv
    diagnostic shown beside the dose (what the dose did)."""

    name: str
    dose: str
    variants: tuple[str, ...]
    late: str


DOSE_KINDS = ("fixed_alpha", "target_entropy", "history_episodes")
"""How a dose family reads a run's dose: the fixed temperature, the learned temperature's target entropy, the
episodes of history the buffer holds."""


@dataclass(frozen=True)
class Implementation:
    """The same protocol trained by another implementation (``variant``), compared with this project's
    ``baselines`` (descriptive)."""

    variant: str
    baselines: tuple[str, ...]


@dataclass(frozen=True)
class PassRule:
    """A pilot's pass rule, stated in its design file before the pilot runs (the design's ``[[pass_rule]]``).

    The pilot run of ``variant`` (the design's seed) passes when some evaluation at or before episode
    ``by_episode`` has its evals.csv ``metric`` at or above ``at_least`` (it *reaches* that level by then).
    ``fallback``: the variant piloted instead when this one fails (trained only then, under its own rule);
    ``passed``, ``failed``: what each outcome decides, in words.
    """

    variant: str
    metric: str
    at_least: float
    by_episode: int
    fallback: str = ""
    passed: str = ""
    failed: str = ""


PASS_RULE_KEYS = {"variant", "metric", "at_least", "by_episode", "fallback", "passed", "failed"}


@dataclass(frozen=True)
class Factorial:
    """A 2x2 factorial: ``cells`` maps (level of factor a, level of factor b) to the variant of that cell."""

    name: str
    factor_a: str
    factor_b: str
    cells: dict[tuple[str, str], str]

    @property
    def variants(self) -> tuple[str, ...]:
        return tuple(self.cells.values())


@dataclass(frozen=True)
class Rules:
    """How the comparisons are judged: the corrections of the families, the equivalence margins and the
    tolerances of the held diagnostics (the ``[rules]`` table of the comparisons file)."""

    screen_correction: str = "fdr_bh"
    """Correction of the screen (every variant against core, one family): statsmodels method name."""
    hypothesis_correction: str = "holm"
    """Correction of each family of hypothesis comparisons."""
    level: float = 0.05
    """Level of every family (the false-discovery rate q for Benjamini-Hochberg)."""
    margins: dict[str, float] = field(default_factory=dict)
    """Equivalence margin per oscillation metric, in the metric's unit."""
    margins_from_version: int = 0
    """The training-code version from which the margins were fixed before the runs: equivalence verdicts on
    runs of earlier versions are post hoc."""
    held_tolerance: dict[str, float] = field(default_factory=dict)
    """A held diagnostic also passes when the difference of late means is within this, in its own unit."""


@dataclass(frozen=True)
class Primary:
    """The design's primary contrasts (its ``[primary]`` table), fixed before its runs were trained: one family of
    tests corrected together, each also tested for equivalence to no change within ``margin``."""

    family: str
    """The family's name (the report's label; no other family's verdicts change with it)."""
    factorial: str
    """The declared 2x2 ``[[factorial]]`` the contrasts are cells of."""
    contrasts: tuple[tuple[str, str], ...]
    """(variant, baseline) pairs, each a declared comparison."""
    interaction: bool
    """Whether the factorial's interaction (the difference of the two contrasts) is a test of the family."""
    metric: str
    """The oscillation metric the family is tested on (on the primary segment)."""
    margin: float
    """The equivalence margin of every test of the family, in the metric's unit."""
    correction: str
    """statsmodels method of the family's correction."""
    fixed_from_version: int
    """The training-code version before whose first run the contrasts were written down."""


PRIMARY_KEYS = {
    "family",
    "factorial",
    "contrasts",
    "interaction",
    "metric",
    "margin",
    "correction",
    "fixed_from_version",
}


RULE_KEYS = {"screen_correction", "hypothesis_correction", "level", "margins", "margins_from_version", "held_tolerance"}
CORRECTION_METHODS = ("holm", "fdr_bh")


@dataclass(frozen=True)
class Design:
    """A set of (variant, seed) runs, the config overrides they share, where their outputs go, and the
    comparisons of the hypotheses that its variants can test."""

    name: str
    variants: tuple[str, ...]
    seeds: tuple[int, ...]
    results_root: Path
    report_dir: Path
    extra_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)
    """Seeds some variants are trained on beyond ``seeds`` (the ``[[extra_seeds]]`` of the design file)."""
    overrides: dict[str, Any] = field(default_factory=dict)
    """Config values applied on top of each variant file (empty for the real study)."""
    bootstrap_reps: int = 50_000
    """Bootstrap repetitions for rliable's interval estimates."""
    rollout_seed: int = 42
    """The seed whose shipped policies the report renders (core and no_her)."""
    rollout_episodes: int = 3
    """Test episodes shown side by side in each rollout GIF."""
    rollout_stride: int = 2
    """Render every ``rollout_stride``-th step."""
    rollout_size: int = 200
    """Rendered frame size in pixels (square)."""
    window: tuple[int, int] = (300, 500)
    """The common post-convergence window of the oscillation metrics: first and last episode (inclusive)."""
    description: str = ""
    declared_comparisons: tuple[Comparison, ...] = ()
    """Every comparison of the design's comparisons file, whether or not its variants are in the design."""
    declared_dose_responses: tuple[DoseResponse, ...] = ()
    declared_factorials: tuple[Factorial, ...] = ()
    dose_families: tuple[DoseFamily, ...] = ()
    """The mechanism section's dose curves (the comparisons file's ``[[dose_family]]``)."""
    implementation: Implementation | None = None
    """The other implementation and its baselines (the comparisons file's ``[implementation]``), if any."""
    primary: Primary | None = None
    """The primary contrasts (the design file's ``[primary]``), or None when the design names none."""
    rules: Rules = field(default_factory=Rules)
    """How the comparisons are judged (from the comparisons file)."""
    source: Path | None = None
    """The design file this design was read from."""
    pass_rules: tuple[PassRule, ...] = ()
    """A pilot design's pass rules (its ``[[pass_rule]]``), judged by ``python -m study.pilot``."""
    previous_report: str = ""
    """The commit of the previous study's report (the design file's ``previous_report``; its runs were trained by
    an older training-code version and are not in this design's results): a PARTIAL report points to it."""

    @property
    def comparisons(self) -> tuple[Comparison, ...]:
        """The declared comparisons whose two variants are both in the design."""
        return tuple(c for c in self.declared_comparisons if set(c.variants) <= set(self.variants))

    @property
    def reported_comparisons(self) -> tuple[Comparison, ...]:
        """The declared comparisons the design's report shows: all but the planned ones (``Comparison.planned``)
        whose variants are not both in the design."""
        return tuple(c for c in self.declared_comparisons if not c.planned or set(c.variants) <= set(self.variants))

    @property
    def dose_responses(self) -> tuple[DoseResponse, ...]:
        return tuple(d for d in self.declared_dose_responses if set(d.variants) <= set(self.variants))

    @property
    def factorials(self) -> tuple[Factorial, ...]:
        return tuple(f for f in self.declared_factorials if set(f.variants) <= set(self.variants))

    @property
    def runs_dir(self) -> Path:
        return self.results_root / "runs"

    @property
    def ablations_dir(self) -> Path:
        return self.results_root / "ablations"

    @property
    def logs_dir(self) -> Path:
        return self.results_root / "logs"

    @property
    def study_log(self) -> Path:
        """One row per ``make study`` invocation: when, how many jobs, what it trained, its wall time."""
        return self.results_root / "study_log.csv"

    @property
    def bench_floor(self) -> Path:
        """The physics and matmul floors measured by ``bench/bench.py --floor`` on the study's machine."""
        return self.results_root / "bench_floor.json"

    @property
    def version_dir(self) -> Path:
        """What the training-code version changes, one CSV per check written by ``python -m study.prefix``
        (:data:`study.analysis.version.CHECKS`)."""
        return self.results_root / "version"

    @property
    def previous_dir(self) -> Path:
        """The previous study's verdict tables, copied from its report's ``data/`` at ``previous_report``
        (:data:`study.analysis.previous.FILES`)."""
        return self.results_root / "previous"

    @property
    def checkpoints_dir(self) -> Path:
        return CACHE_ROOT / "checkpoints" / self.name

    def run_dir(self, variant: str, seed: int) -> Path:
        return run_dir(self.results_root, variant, seed)

    def seeds_of(self, variant: str) -> tuple[int, ...]:
        """The seeds ``variant`` is trained on: the design's ``seeds``, then its extra seeds, if any."""
        return self.seeds + self.extra_seeds.get(variant, ())

    def runs(self) -> list[tuple[str, int]]:
        """Every (variant, seed) of the design (extra seeds included), variant-major."""
        return [(v, s) for v in self.variants for s in self.seeds_of(v)]


def run_dir(results_root: Path, variant: str, seed: int) -> Path:
    """The folder of one run: ``<results_root>/runs/<variant>/seed-<seed>``."""
    return Path(results_root) / "runs" / variant / f"seed-{seed}"


# -- design files ---------------------------------------------------------------------------------------------
def _line_of(text: str, needle: str, start: int = 1) -> int:
    """The first line (1-based, at or after ``start``) of ``text`` that contains ``needle`` (else ``start``)."""
    for i, line in enumerate(text.splitlines()[start - 1 :], start):
        if needle in line:
            return i
    return start


def _read_toml(path: Path) -> tuple[dict[str, Any], str]:
    try:
        text = path.read_text()
        return tomllib.loads(text), text
    except FileNotFoundError:
        raise DesignError(f"{path}: no such file") from None
    except tomllib.TOMLDecodeError as e:
        raise DesignError(f"{path}: not valid TOML ({e}); fix the syntax of that file") from None


def _need(entry: dict[str, Any], key: str, kind: type, where: str) -> Any:
    if key not in entry:
        raise DesignError(f"{where}: missing key {key!r}")
    value = entry[key]
    if kind is list:
        ok = isinstance(value, list)
    else:
        ok = isinstance(value, kind) and not isinstance(value, bool)
    if not ok:
        raise DesignError(f"{where}: key {key!r} must be a {kind.__name__}, got {value!r}")
    return value


COMPARISON_KEYS = {
    "hypothesis",
    "question",
    "variant",
    "baseline",
    "factor",
    "predicted",
    "moved",
    "held",
    "also_moves",
    "family",
    "accounts",
    "planned",
}


def read_rules(raw: dict[str, Any], path: Path, text: str) -> Rules:
    """The ``[rules]`` table of a comparisons file (defaults: :class:`Rules`), validated."""
    r = raw.get("rules", {})
    line = _line_of(text, "[rules]")
    if not isinstance(r, dict):
        raise DesignError(f"{path}:{line}: 'rules' must be a table ([rules])")
    extra = set(r) - RULE_KEYS
    if extra:
        raise DesignError(f"{path}:{line}: unknown key {sorted(extra)[0]!r} in [rules]; allowed: {sorted(RULE_KEYS)}")
    for key in ("screen_correction", "hypothesis_correction"):
        if key in r and r[key] not in CORRECTION_METHODS:
            raise DesignError(f"{path}:{line}: [rules] {key} must be one of {list(CORRECTION_METHODS)}, got {r[key]!r}")
    level = r.get("level", 0.05)
    if not isinstance(level, float) or not 0 < level < 1:
        raise DesignError(f"{path}:{line}: [rules] level must be a number between 0 and 1, got {level!r}")
    tables = {}
    for key in ("margins", "held_tolerance"):
        t = r.get(key, {})
        if not isinstance(t, dict) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and v > 0 for v in t.values()
        ):
            raise DesignError(f"{path}:{line}: [rules.{key}] must map names to positive numbers, got {t!r}")
        tables[key] = {str(k): float(v) for k, v in t.items()}
    version = r.get("margins_from_version", 0)
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        raise DesignError(f"{path}:{line}: [rules] margins_from_version must be a non-negative integer")
    return Rules(
        screen_correction=r.get("screen_correction", "fdr_bh"),
        hypothesis_correction=r.get("hypothesis_correction", "holm"),
        level=level,
        margins=tables["margins"],
        margins_from_version=version,
        held_tolerance=tables["held_tolerance"],
    )


def read_accounts(table: Any, where: str) -> tuple[tuple[str, str], ...]:
    """A comparison's ``accounts`` table (account -> prediction), validated: known accounts (:data:`ACCOUNTS`) and
    predictions (:data:`ACCOUNT_PREDICTIONS`), in the order of :data:`ACCOUNTS`."""
    if not isinstance(table, dict):
        raise DesignError(
            f'{where}: \'accounts\' must be a table such as {{ coverage = "lower", objective = "same" }}, got {table!r}'
        )
    for name, pred in table.items():
        if name not in ACCOUNTS:
            raise DesignError(
                f"{where}: unknown account {name!r}{did_you_mean(name, ACCOUNTS)} in 'accounts'; use {list(ACCOUNTS)}"
            )
        if pred not in ACCOUNT_PREDICTIONS:
            raise DesignError(
                f"{where}: the {name} account's prediction must be one of {list(ACCOUNT_PREDICTIONS)}, got {pred!r}"
            )
    return tuple((a, str(table[a])) for a in ACCOUNTS if a in table)


def read_comparisons(path: Path) -> tuple[tuple[Comparison, ...], tuple[DoseResponse, ...], tuple[Factorial, ...]]:
    """The comparisons, dose-responses and factorials of a comparisons file, validated (its ``[rules]``:
    :func:`read_rules`).

    Refused (:class:`DesignError`, naming the file and line): unknown keys, a prediction other than
    :data:`PREDICTIONS`, a variant with no file in ``ablations/`` (unless the entry is ``planned``: an arm of a
    later study whose file may not exist yet), a comparison of a variant with itself, a (variant, baseline) pair
    declared twice, an ``accounts`` table with an unknown account or prediction (:func:`read_accounts`), and a
    ``moved`` or ``held`` diagnostic (or a held tolerance) that is not a manipulation diagnostic of
    :mod:`study.schema` (a train.csv column with a late mean).
    """
    raw, text = _read_toml(path)
    unknown = set(raw) - {"comparison", "dose_response", "factorial", "rules", "dose_family", "implementation"}
    if unknown:
        key = sorted(unknown)[0]
        raise DesignError(
            f"{path}:{_line_of(text, key)}: unknown section {key!r}; use [[comparison]], [[dose_response]], "
            "[[factorial]], [[dose_family]] or [implementation]"
        )
    known = set(available_variants())
    headers = [i for i, line in enumerate(text.splitlines(), 1) if line.strip() == "[[comparison]]"]

    def check_variant(name: Any, where: str, line: int, planned: bool = False) -> str:
        if planned and isinstance(name, str) and name.isidentifier():
            return name
        if not isinstance(name, str) or name not in known:
            raise DesignError(
                f"{where} (line {_line_of(text, str(name), line)}): variant {name!r}"
                f"{did_you_mean(name, sorted(known))} has no file in {ABLATIONS_DIR}; add ablations/{name}.toml or use "
                f"one of {sorted(known)}"
            )
        return name

    diagnostics = schema.manipulation_diagnostics()

    def check_diagnostics(names: Any, where: str, role: str) -> tuple[str, ...]:
        if not isinstance(names, list) or not all(isinstance(d, str) for d in names):
            raise DesignError(f"{where}: {role!r} must be a list of train.csv diagnostic names, got {names!r}")
        for d in names:
            if d not in diagnostics:
                raise DesignError(
                    f"{where}: {role} diagnostic {d!r}{did_you_mean(d, diagnostics)} is not a manipulation "
                    f"diagnostic (a train.csv column with a late mean in study/schema.py); known: "
                    f"{', '.join(diagnostics)}"
                )
        return tuple(names)

    rules_line = _line_of(text, "[rules.held_tolerance]")
    tolerated = raw.get("rules", {}).get("held_tolerance", {}) if isinstance(raw.get("rules"), dict) else {}
    if isinstance(tolerated, dict):
        check_diagnostics(list(tolerated), f"{path}:{rules_line}: [rules.held_tolerance]", "held_tolerance")
    comparisons: list[Comparison] = []
    seen: dict[tuple[str, str], int] = {}
    for n, entry in enumerate(raw.get("comparison", [])):
        line = headers[n] if n < len(headers) else 1
        where = f"{path}:{line}: comparison {n + 1}"
        extra = set(entry) - COMPARISON_KEYS
        if extra:
            raise DesignError(
                f"{where}: unknown key {sorted(extra)[0]!r}; allowed: {', '.join(sorted(COMPARISON_KEYS))}"
            )
        planned = entry.get("planned", False)
        if not isinstance(planned, bool):
            raise DesignError(f"{where}: 'planned' must be true or false, got {planned!r}")
        variant = check_variant(_need(entry, "variant", str, where), where, line, planned)
        baseline = check_variant(_need(entry, "baseline", str, where), where, line, planned)
        if variant == baseline:
            raise DesignError(f"{where}: compares {variant!r} with itself; name another baseline")
        if (variant, baseline) in seen:
            raise DesignError(
                f"{where}: {variant} vs {baseline} is declared twice (first at line {seen[variant, baseline]}); "
                "remove one of them"
            )
        seen[variant, baseline] = line
        moved = check_diagnostics(entry.get("moved", ()), f"{where} ({variant} vs {baseline})", "moved")
        held = check_diagnostics(entry.get("held", ()), f"{where} ({variant} vs {baseline})", "held")
        predicted = _need(entry, "predicted", str, where)
        if predicted not in PREDICTIONS:
            raise DesignError(f"{where}: 'predicted' must be one of {list(PREDICTIONS)}, got {predicted!r}")
        accounts = read_accounts(entry.get("accounts", {}), where)
        comparisons.append(
            Comparison(
                hypothesis=_need(entry, "hypothesis", str, where),
                question=_need(entry, "question", str, where),
                variant=variant,
                baseline=baseline,
                factor=_need(entry, "factor", str, where),
                predicted=predicted,
                moved=moved,
                held=held,
                also_moves=str(entry.get("also_moves", "")),
                family=str(entry.get("family", "")),
                accounts=accounts,
                planned=planned,
            )
        )
    doses: list[DoseResponse] = []
    for n, entry in enumerate(raw.get("dose_response", [])):
        where = f"{path}: dose_response {n + 1}"
        line = _line_of(text, "[[dose_response]]")
        variants = [check_variant(v, where, line) for v in _need(entry, "variants", list, where)]
        values = _need(entry, "doses", list, where)
        if len(values) != len(variants):
            raise DesignError(f"{where}: {len(variants)} variants but {len(values)} doses; give one dose per variant")
        doses.append(
            DoseResponse(
                hypothesis=_need(entry, "hypothesis", str, where),
                variants=tuple(variants),
                doses=tuple(float(v) for v in values),
                dose_label=_need(entry, "dose_label", str, where),
            )
        )
    factorials: list[Factorial] = []
    for n, entry in enumerate(raw.get("factorial", [])):
        where = f"{path}: factorial {n + 1}"
        line = _line_of(text, "[[factorial]]")
        cells = {}
        for cell in _need(entry, "cells", list, where):
            key = (str(cell.get("a")), str(cell.get("b")))
            if key in cells:
                raise DesignError(f"{where}: cell {key} is declared twice")
            cells[key] = check_variant(cell.get("variant"), where, line)
        a_levels, b_levels = {a for a, _ in cells}, {b for _, b in cells}
        if len(a_levels) != 2 or len(b_levels) != 2 or len(cells) != 4:
            raise DesignError(
                f"{where}: a 2x2 factorial needs four cells, two levels of each factor; got {sorted(cells)}"
            )
        factorials.append(
            Factorial(
                name=_need(entry, "name", str, where),
                factor_a=_need(entry, "factor_a", str, where),
                factor_b=_need(entry, "factor_b", str, where),
                cells=cells,
            )
        )
    return tuple(comparisons), tuple(doses), tuple(factorials)


DESIGN_KEYS = {
    "description",
    "results",
    "report",
    "comparisons",
    "seeds",
    "variants",
    "window",
    "bootstrap_reps",
    "overrides",
    "rollouts",
    "extra_seeds",
    "primary",
    "previous_report",
    "pass_rule",
}
ROLLOUT_KEYS = {"seed", "episodes", "stride", "size"}
EXTRA_SEED_KEYS = {"seeds", "variants"}


def read_extra_seeds(
    raw: Any, variants: list[str], seeds: list[int], path: Path, text: str
) -> dict[str, tuple[int, ...]]:
    """The ``[[extra_seeds]]`` entries of a design file (one ``[extra_seeds]`` table or a list of them): each gives
    its ``variants`` (of the design) the ``seeds`` beyond the design's; by variant, in the order given.

    Refused (:class:`DesignError`, naming the file and line): unknown keys, a variant not in the design's
    ``variants``, a seed that is not a non-negative integer, a seed that is one of the design's ``seeds`` or
    that a variant gets twice.
    """
    entries = [raw] if isinstance(raw, dict) else raw
    line = _line_of(text, "extra_seeds")
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise DesignError(f"{path}:{line}: 'extra_seeds' must be a table [extra_seeds] or tables [[extra_seeds]]")
    out: dict[str, list[int]] = {}
    for n, entry in enumerate(entries):
        where = f"{path}:{line}: extra_seeds {n + 1}"
        extra = set(entry) - EXTRA_SEED_KEYS
        if extra:
            raise DesignError(f"{where}: unknown key {sorted(extra)[0]!r}; allowed: {sorted(EXTRA_SEED_KEYS)}")
        more = _need(entry, "seeds", list, where)
        if not more or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in more):
            raise DesignError(f"{where}: 'seeds' must be a non-empty list of non-negative integers, got {more!r}")
        shared = sorted(set(more) & set(seeds))
        if shared:
            raise DesignError(f"{where}: seeds {shared} are the design's seeds already; list only the extra ones")
        names = _need(entry, "variants", list, where)
        if not names:
            raise DesignError(f"{where}: 'variants' must name at least one variant of the design")
        for v in names:
            if v not in variants:
                at = _line_of(text, f'"{v}"', line)
                raise DesignError(
                    f"{path}:{at}: extra_seeds {n + 1}: variant {v!r}"
                    f"{did_you_mean(v, variants)} is not in the design's variants; add it to 'variants' or remove it"
                )
            have = out.setdefault(v, [])
            twice = sorted(set(have) & set(more)) or sorted({s for s in more if more.count(s) > 1})
            if twice:
                raise DesignError(f"{where}: variant {v!r} gets seeds {twice} twice; list each seed once")
            have.extend(more)
    return {v: tuple(s) for v, s in out.items()}


def read_design(path: Path) -> Design:
    """The design of one file ``designs/<name>.toml``, validated (see ``designs/full.toml`` for the keys).

    Refused (:class:`DesignError`, naming the file and line): unknown keys, a variant with no file in
    ``ablations/``, a variant or seed listed twice, bad extra seeds (:func:`read_extra_seeds`) and anything the
    comparisons file refuses. ``variants = "all"`` takes every file in ``ablations/``.
    """
    raw, text = _read_toml(path)
    extra = set(raw) - DESIGN_KEYS
    if extra:
        key = sorted(extra)[0]
        raise DesignError(
            f"{path}:{_line_of(text, key)}: unknown key {key!r}; allowed: {', '.join(sorted(DESIGN_KEYS))}"
        )
    where = str(path)
    known = available_variants()
    variants = raw.get("variants")
    if variants == "all":
        variants = known
    elif not isinstance(variants, list) or not variants:
        raise DesignError(f"{path}:{_line_of(text, 'variants')}: 'variants' must be a list of variant names or \"all\"")
    start = _line_of(text, "variants")
    seen: set[str] = set()
    for v in variants:
        line = _line_of(text, f'"{v}"', start)
        if v not in known:
            raise DesignError(
                f"{path}:{line}: unknown variant {v!r}{did_you_mean(v, known)}: no file ablations/{v}.toml. "
                f"Known variants: {', '.join(known)}"
            )
        if v in seen:
            raise DesignError(f"{path}:{line}: variant {v!r} is listed twice; remove one of the lines")
        seen.add(v)
    if BASE_VARIANT not in variants:
        raise DesignError(f"{path}:{start}: the variants must include {BASE_VARIANT!r} (every comparison's reference)")
    seeds = _need(raw, "seeds", list, where)
    if not seeds or not all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds):
        raise DesignError(f"{path}:{_line_of(text, 'seeds')}: 'seeds' must be a list of non-negative integers")
    if len(set(seeds)) != len(seeds):
        raise DesignError(f"{path}:{_line_of(text, 'seeds')}: a seed is listed twice in {seeds}")
    extra_seeds = read_extra_seeds(raw["extra_seeds"], variants, seeds, path, text) if "extra_seeds" in raw else {}
    window = raw.get("window", [300, 500])
    if not (isinstance(window, list) and len(window) == 2 and all(isinstance(w, int) for w in window)) or not (
        0 <= window[0] < window[1]
    ):
        raise DesignError(f"{path}:{_line_of(text, 'window')}: 'window' must be [first, last] episodes, first < last")
    rollouts = raw.get("rollouts", {})
    if set(rollouts) - ROLLOUT_KEYS:
        key = sorted(set(rollouts) - ROLLOUT_KEYS)[0]
        raise DesignError(
            f"{path}:{_line_of(text, key)}: unknown key {key!r} in [rollouts]; allowed: {sorted(ROLLOUT_KEYS)}"
        )
    comparisons: tuple = ((), (), ())
    rules = Rules()
    descriptive: tuple[tuple[DoseFamily, ...], Implementation | None] = ((), None)
    if "comparisons" in raw:
        cpath = path.parent / _need(raw, "comparisons", str, where)
        comparisons = read_comparisons(cpath)
        rules = _rules_of(cpath)
        descriptive = read_descriptive(cpath)
    return Design(
        name=path.stem,
        variants=tuple(variants),
        seeds=tuple(seeds),
        results_root=REPO_ROOT / _need(raw, "results", str, where),
        report_dir=REPO_ROOT / _need(raw, "report", str, where),
        extra_seeds=extra_seeds,
        overrides=dict(raw.get("overrides", {})),
        bootstrap_reps=int(raw.get("bootstrap_reps", 50_000)),
        rollout_seed=int(rollouts.get("seed", 42)),
        rollout_episodes=int(rollouts.get("episodes", 3)),
        rollout_stride=int(rollouts.get("stride", 2)),
        rollout_size=int(rollouts.get("size", 200)),
        window=(window[0], window[1]),
        description=str(raw.get("description", "")),
        declared_comparisons=comparisons[0],
        declared_dose_responses=comparisons[1],
        declared_factorials=comparisons[2],
        dose_families=descriptive[0],
        implementation=descriptive[1],
        rules=rules,
        primary=read_primary(raw, path, text, tuple(variants), comparisons[0], comparisons[2], rules)
        if "primary" in raw
        else None,
        source=path,
        pass_rules=read_pass_rules(raw, path, text, tuple(variants)),
        previous_report=read_previous_report(raw, path, text),
    )


def read_descriptive(path: Path) -> tuple[tuple[DoseFamily, ...], Implementation | None]:
    """The descriptive entries of a comparisons file: its ``[[dose_family]]`` curves and its ``[implementation]``.

    Refused (:class:`DesignError`, naming the file and line): an unknown key, a dose kind other than
    :data:`DOSE_KINDS`, a variant with no file in ``ablations/``, a ``late`` column that is not a train.csv
    diagnostic with a late mean (:mod:`study.schema`)."""
    raw, text = _read_toml(path)
    known = set(available_variants())
    late_columns = set(schema.TRAIN.role("late"))

    def variants_of(entry: dict[str, Any], key: str, where: str) -> tuple[str, ...]:
        names = _need(entry, key, list, where)
        for v in names:
            if v not in known:
                raise DesignError(
                    f"{where} (line {_line_of(text, str(v))}): variant {v!r}{did_you_mean(str(v), sorted(known))} "
                    f"has no file in {ABLATIONS_DIR}"
                )
        return tuple(names)

    families = []
    for n, entry in enumerate(raw.get("dose_family", [])):
        where = f"{path}:{_line_of(text, '[[dose_family]]')}: dose_family {n + 1}"
        extra = set(entry) - {"name", "dose", "variants", "late"}
        if extra:
            raise DesignError(f"{where}: unknown key {sorted(extra)[0]!r}; allowed: dose, late, name, variants")
        kind = _need(entry, "dose", str, where)
        if kind not in DOSE_KINDS:
            raise DesignError(f"{where}: 'dose' must be one of {list(DOSE_KINDS)}, got {kind!r}")
        late = _need(entry, "late", str, where)
        if late not in late_columns:
            raise DesignError(f"{where}: 'late' {late!r} is not a train.csv diagnostic with a late mean")
        families.append(DoseFamily(_need(entry, "name", str, where), kind, variants_of(entry, "variants", where), late))
    impl = raw.get("implementation")
    implementation = None
    if impl is not None:
        where = f"{path}:{_line_of(text, '[implementation]')}: implementation"
        if not isinstance(impl, dict) or set(impl) - {"variant", "baselines"}:
            raise DesignError(f"{where}: a table with 'variant' and 'baselines' only")
        variant = _need(impl, "variant", str, where)
        implementation = Implementation(
            variants_of({"v": [variant]}, "v", where)[0], variants_of(impl, "baselines", where)
        )
    return tuple(families), implementation


def read_pass_rules(raw: dict[str, Any], path: Path, text: str, variants: tuple[str, ...]) -> tuple[PassRule, ...]:
    """A pilot design's ``[[pass_rule]]`` tables (:class:`PassRule`), validated: known keys, a variant of the
    design (one rule each), an evals.csv column, a level and an episode, a fallback that is a variant of the design
    with a rule of its own."""
    entries = raw.get("pass_rule", [])
    line = _line_of(text, "[[pass_rule]]")
    if not isinstance(entries, list):
        raise DesignError(f"{path}:{line}: 'pass_rule' must be an array of tables ([[pass_rule]])")
    metrics = schema.evals().names
    rules: list[PassRule] = []
    for n, entry in enumerate(entries):
        where = f"{path}:{line}: pass_rule {n + 1}"
        extra = set(entry) - PASS_RULE_KEYS
        if extra:
            raise DesignError(
                f"{where}: unknown key {sorted(extra)[0]!r}; allowed: {', '.join(sorted(PASS_RULE_KEYS))}"
            )
        variant = _need(entry, "variant", str, where)
        if variant not in variants:
            raise DesignError(f"{where}: variant {variant!r} is not in the design's variants; add it or fix the name")
        metric = _need(entry, "metric", str, where)
        if metric not in metrics:
            raise DesignError(f"{where}: metric {metric!r}{did_you_mean(metric, metrics)} is not an evals.csv column")
        at_least = entry.get("at_least")
        if not isinstance(at_least, int | float) or isinstance(at_least, bool):
            raise DesignError(f"{where}: 'at_least' must be a number, got {at_least!r}")
        by_episode = _need(entry, "by_episode", int, where)
        if by_episode < 0:
            raise DesignError(f"{where}: 'by_episode' must be an episode >= 0, got {by_episode}")
        texts = {k: entry.get(k, "") for k in ("fallback", "passed", "failed")}
        for k, v in texts.items():
            if not isinstance(v, str):
                raise DesignError(f"{where}: {k!r} must be a string, got {v!r}")
        if texts["fallback"] and texts["fallback"] not in variants:
            raise DesignError(f"{where}: fallback {texts['fallback']!r} is not in the design's variants; add it")
        rules.append(PassRule(variant, metric, float(at_least), by_episode, **texts))
    named = [r.variant for r in rules]
    if len(set(named)) != len(named):
        raise DesignError(f"{path}:{line}: a variant has two pass rules ({named}); keep one each")
    for r in rules:
        if r.fallback and r.fallback not in named:
            raise DesignError(f"{path}:{line}: fallback {r.fallback!r} of {r.variant!r} has no pass rule of its own")
    return tuple(rules)


def read_previous_report(raw: dict[str, Any], path: Path, text: str) -> str:
    """The design file's ``previous_report``: a git commit (7 to 40 hex digits), '' when absent."""
    value = raw.get("previous_report", "")
    if not isinstance(value, str) or (value and not re.fullmatch(r"[0-9a-f]{7,40}", value)):
        raise DesignError(
            f"{path}:{_line_of(text, 'previous_report')}: 'previous_report' must be a git commit (7 to 40 lower-case "
            f"hex digits), got {value!r}"
        )
    return value


def read_primary(
    raw: dict[str, Any],
    path: Path,
    text: str,
    variants: tuple[str, ...],
    comparisons: tuple[Comparison, ...],
    factorials: tuple[Factorial, ...],
    rules: Rules,
) -> Primary:
    """The ``[primary]`` table of a design file, validated (:class:`DesignError` naming the file, the line of the
    offending key and the fix): known keys, a declared factorial whose four variants are in the design, contrasts
    that are declared comparisons between two cells of it (the first moving one factor when the interaction is
    tested: it orients the difference of differences), a metric with a margin in ``[rules.margins]``, a positive
    margin, a known correction."""
    p = raw["primary"]
    line = _line_of(text, "[primary]")

    def at(key: str) -> str:
        return f"{path}:{_line_of(text, key, line)}: [primary]"

    where = f"{path}:{line}: [primary]"
    if not isinstance(p, dict):
        raise DesignError(f"{where} must be a table: write it as [primary] with the keys {sorted(PRIMARY_KEYS)}")
    extra = set(p) - PRIMARY_KEYS
    if extra:
        key = sorted(extra)[0]
        raise DesignError(
            f"{at(key)}: unknown key {key!r}{did_you_mean(key, sorted(PRIMARY_KEYS))}; allowed: "
            f"{sorted(PRIMARY_KEYS)}. Rename or remove it"
        )
    for key, kind in (("family", str), ("factorial", str), ("contrasts", list), ("metric", str)):
        if key not in p:
            raise DesignError(f"{where}: missing key {key!r}; add {key} = ... to [primary]")
        _need(p, key, kind, at(key))
    name = p["factorial"]
    fac = next((f for f in factorials if f.name == name), None)
    if fac is None:
        raise DesignError(
            f"{at('factorial')}: factorial {name!r}{did_you_mean(name, [f.name for f in factorials])} is not declared "
            f"in the comparisons file; declared: {[f.name for f in factorials]}. Add its [[factorial]] or fix the name"
        )
    missing = [v for v in fac.variants if v not in variants]
    if missing:
        raise DesignError(
            f"{at('factorial')}: the variants {missing} of factorial {name!r} are not in the design's variants; "
            "add them to 'variants'"
        )
    declared = {(c.variant, c.baseline) for c in comparisons}
    contrasts = []
    for pair in p["contrasts"]:
        if not (isinstance(pair, list) and len(pair) == 2 and all(isinstance(v, str) for v in pair)):
            raise DesignError(f"{at('contrasts')}: each contrast must be [variant, baseline], got {pair!r}")
        v, b = pair
        if (v, b) not in declared:
            raise DesignError(
                f"{at('contrasts')}: contrast {v} - {b} is not a declared [[comparison]]; declare it in the "
                "comparisons file (variant and baseline in this order) or fix the names"
            )
        if not {v, b} <= set(fac.variants):
            raise DesignError(
                f"{at('contrasts')}: contrast {v} - {b} is not between two cells of factorial {name!r}; use two of "
                f"its cells {list(fac.variants)}"
            )
        contrasts.append((v, b))
    if not contrasts:
        raise DesignError(f"{at('contrasts')}: 'contrasts' must name at least one [variant, baseline]")
    metric = p["metric"]
    if metric not in rules.margins:
        raise DesignError(
            f"{at('metric')}: metric {metric!r} has no margin in the comparisons file's [rules.margins]; use one of "
            f"{sorted(rules.margins)} or add its margin there"
        )
    margin = p.get("margin", rules.margins[metric])
    if not isinstance(margin, int | float) or isinstance(margin, bool) or margin <= 0:
        raise DesignError(f"{at('margin')}: 'margin' must be a positive number in the metric's unit, got {margin!r}")
    correction = p.get("correction", rules.hypothesis_correction)
    if correction not in CORRECTION_METHODS:
        raise DesignError(
            f"{at('correction')}: 'correction' must be one of {list(CORRECTION_METHODS)}, got {correction!r}"
        )
    interaction = p.get("interaction", False)
    if not isinstance(interaction, bool):
        raise DesignError(f"{at('interaction')}: 'interaction' must be true or false, got {interaction!r}")
    version = p.get("fixed_from_version", 0)
    if not isinstance(version, int) or isinstance(version, bool) or version < 0:
        raise DesignError(
            f"{at('fixed_from_version')}: 'fixed_from_version' must be a training-code version (an integer), "
            f"got {version!r}"
        )
    if interaction:
        cell = {v: k for k, v in fac.cells.items()}
        (a1, b1), (a2, b2) = cell[contrasts[0][0]], cell[contrasts[0][1]]
        if (a1 == a2) == (b1 == b2):
            raise DesignError(
                f"{at('contrasts')}: with interaction = true the first contrast orients the interaction and must "
                f"move one factor of {name!r} (two cells at the same level of the other); "
                f"{contrasts[0][0]} - {contrasts[0][1]} moves both. Put a one-factor contrast first"
            )
    return Primary(
        family=p["family"],
        factorial=name,
        contrasts=tuple(contrasts),
        interaction=interaction,
        metric=metric,
        margin=float(margin),
        correction=correction,
        fixed_from_version=version,
    )


def _rules_of(path: Path) -> Rules:
    raw, text = _read_toml(path)
    return read_rules(raw, path, text)


def design_names() -> list[str]:
    """The designs in ``designs/`` (file names without ``.toml``; ``comparisons.toml`` is not a design)."""
    return sorted(p.stem for p in DESIGNS_DIR.glob("*.toml") if p.stem != "comparisons")


_DESIGNS: dict[str, Design] | None = None


def designs() -> dict[str, Design]:
    """Every design of ``designs/``, read once (a broken file raises :class:`DesignError` naming it)."""
    global _DESIGNS
    if _DESIGNS is None:
        _DESIGNS = {name: read_design(DESIGNS_DIR / f"{name}.toml") for name in design_names()}
    return _DESIGNS


def get_design(name: str) -> Design:
    """The design called ``name`` (a file in ``designs/``), with a clear error otherwise."""
    if name not in design_names():
        raise DesignError(
            f"unknown study design {name!r}{did_you_mean(name, design_names())}; choose one of "
            f"{', '.join(design_names())} (files in {DESIGNS_DIR})"
        )
    return designs()[name]


def __getattr__(name: str) -> Any:
    """``FULL``, ``SMOKE`` and ``DESIGNS`` are read from the design files on first use."""
    if name == "DESIGNS":
        return designs()
    if name in ("FULL", "SMOKE"):
        return designs()[name.lower()]
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def checkpoint_dir(out_dir: Path) -> Path:
    """The folder holding the resumable checkpoint of the run written to ``out_dir`` (never under results/).

    A run of a design goes to ``<design.checkpoints_dir>/<variant>/seed-<seed>``; any other folder (``--out``)
    to ``CACHE_ROOT/checkpoints/other/<sha256 of its absolute path, 16 hex>``.
    """
    out = Path(out_dir).resolve()
    for d in designs().values():
        try:
            rel = out.relative_to(d.runs_dir.resolve())
        except ValueError:
            continue
        return d.checkpoints_dir / rel
    digest = hashlib.sha256(str(out).encode()).hexdigest()[:16]
    return CACHE_ROOT / "checkpoints" / "other" / digest


def variant_file(variant: str) -> Path:
    return ABLATIONS_DIR / f"{variant}.toml"


def available_variants() -> list[str]:
    """Variant names read from ``ablations/*.toml``, core first."""
    names = sorted(p.stem for p in ABLATIONS_DIR.glob("*.toml"))
    return sorted(names, key=lambda n: (n != BASE_VARIANT, n))


def lock_dir(out_dir: Path) -> Path:
    """Where the training lock of the run folder ``out_dir`` lives: ``CACHE_ROOT/locks/`` mirroring
    :func:`checkpoint_dir` (apart from the checkpoints, so that removing a finished run's checkpoint folder
    never races with a lock)."""
    return CACHE_ROOT / "locks" / checkpoint_dir(out_dir).relative_to(CACHE_ROOT / "checkpoints")


def rel_path(path: Path) -> str:
    """``path`` relative to the repository root when it is inside it (so that written reports and tables
    do not depend on where the repository was cloned), else as given."""
    try:
        return str(Path(path).resolve().relative_to(REPO_ROOT.resolve()))
    except ValueError:
        return str(path)
