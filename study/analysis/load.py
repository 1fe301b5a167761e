"""The load stage of the analysis: every file the report reads, read here into :class:`StudyData` and
:class:`StageData`; no other module of ``study.analysis`` reads a file (the page renderer only writes its pages).

Run folders of a design -> tidy DataFrames, with every missing or rejected run and the reason. One function,
:func:`check_run`, decides whether a run folder can be used; :func:`load_study` applies it to every (variant, seed)
of a design. By default any problem stops the build with a message naming the run; with ``allow_partial`` the
usable runs are returned with the list of problems, so that the report can say PARTIAL and name what is missing.
Every per-run table is indexed by ``(variant, seed)``, each variant's runs in numeric seed order.

Besides the runs, :func:`load_study` reads the instruments (train.csv's instrument columns, the per-goal files),
each run's config (run.json), the previous study's verdict tables, the version checks, the known differences of
docs/implementations.md, the machine floors, the study log and the variant files' descriptions;
:func:`load_stage_outputs` reads what the pipeline stages wrote (fresh goals, rollouts, reachability).
"""

from __future__ import annotations

import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study import schema, stages
from study.analysis.markdown import parse_tables
from study.analysis.tablespec import columns
from study.design import REPO_ROOT, Design, rel_path, variant_file
from study.runs import RunFolder, validate_run


class StudyIncomplete(RuntimeError):
    """Some runs of the design are missing or unusable (and the caller did not allow a partial report)."""


@dataclass(frozen=True)
class ExpectedRun:
    """What a run folder of the design must contain, resolved from the design's config."""

    variant: str
    seed: int
    config_hash: str | None
    """``load_config(variant, seed, design_overrides=design.overrides).config_hash()``; None if unresolvable."""
    n_evaluations: int | None
    """Evaluations of a complete run (episode 0 and every ``eval_interval`` episodes)."""
    config_error: str | None = None
    """Why the config could not be resolved (e.g. the variant file does not exist yet)."""


def expected_run(design: Design, variant: str, seed: int) -> ExpectedRun:
    """Resolve the config a run of ``design`` must have been trained with."""
    from study.config import ConfigError, load_config

    try:
        cfg = load_config(variant, seed, design_overrides=design.overrides)
    except ConfigError as e:
        return ExpectedRun(variant, seed, None, None, config_error=str(e))
    return ExpectedRun(variant, seed, cfg.config_hash(), cfg.n_evaluations)


@dataclass(frozen=True)
class RunProblem:
    """A run of the design that is not in the tables, and why."""

    variant: str
    seed: int
    status: str
    """'missing' (no folder or no run.json) or 'rejected' (present but fails a check)."""
    reasons: tuple[str, ...]

    def __str__(self) -> str:
        return f"{self.variant} seed {self.seed} {self.status}: {'; '.join(self.reasons)}"


def _read_csv(path: Path, columns: tuple[str, ...], problems: list[str]) -> pd.DataFrame | None:
    if not path.exists():
        problems.append(f"{path.name} is missing")
        return None
    try:
        df = pd.read_csv(path)
    except (OSError, ValueError) as e:
        problems.append(f"{path.name} cannot be read ({e})")
        return None
    absent = [c for c in columns if c not in df.columns]
    if absent:
        problems.append(f"{path.name} lacks columns {absent}")
        return None
    return df


def check_run(folder: Path, expected: ExpectedRun) -> list[str]:
    """Every reason why the run folder ``folder`` cannot be used for ``expected``; empty when it is fine.

    Checks: the design's config resolves; run.json readable with the design's variant and seed; then
    :func:`study.runs.validate_run` (complete flag, training-code version, config hash recorded and the
    design's, whole CSVs with the expected columns and numeric types, the expected evaluations, finite values,
    success rates in [0, 1], one train.csv row per episode).
    """
    problems: list[str] = []
    run = RunFolder(Path(folder))
    if expected.config_error:
        problems.append(f"the design's config cannot be resolved: {expected.config_error}")
    if not run.path.is_dir():
        return problems + [f"no run folder at {rel_path(run.path)}"]
    meta = run.read_meta()
    if meta is None:
        return problems + ["run.json is missing or not valid JSON"]
    for key in ("variant", "seed"):
        want = getattr(expected, key)
        if meta.get(key) != want:
            problems.append(f"run.json {key} is {meta.get(key)!r}, expected {want!r}")
    # complete flag, code version, config hash (recorded and the design's), CSV structure, types and values
    problems.extend(validate_run(run.path, expected.config_hash, expected.n_evaluations))
    return problems


# -- the instruments: what the run folders hold beyond the tidy tables ---------------------------------
TRAIN_INSTRUMENTS = schema.TRAIN.since(2)
"""train.csv columns logged by the instrumented runs (training-code version 3 on); older runs lack them."""
EVAL_GOALS_FILE = "eval_goals.csv"
"""The per-run file of per-goal outcomes: one row per (evaluation, test goal)."""
GOAL_COLUMNS = ("episode", "goal", "final_distance", "min_distance")


@dataclass
class Instruments:
    """What the run folders of the usable runs hold beyond the tidy tables.

    ``train``: variant, seed, episode and every column of :data:`TRAIN_INSTRUMENTS` the run logs; ``goals``:
    variant, seed and :data:`GOAL_COLUMNS`; ``configs``: (variant, seed) -> the run's config (run.json);
    ``missing``: (variant, seed) -> the instruments (columns or files) the run lacks."""

    train: pd.DataFrame
    goals: pd.DataFrame
    configs: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict)
    missing: dict[tuple[str, int], set[str]] = field(default_factory=dict)

    def has(self, variant: str, seed: int, name: str) -> bool:
        return name not in self.missing.get((variant, int(seed)), set())


def read_instruments(run_dirs: Mapping[tuple[str, int], Path]) -> Instruments:
    """The instruments of the runs ``(variant, seed) -> folder``: train.csv's instrument columns, the per-goal
    file (its columns checked: a file without them counts as missing) and run.json's config."""
    trains, goals, configs, missing = [], [], {}, {}
    for (variant, seed), folder in run_dirs.items():
        key = (variant, int(seed))
        lacks: set[str] = set()
        folder = Path(folder)
        try:
            configs[key] = json.loads((folder / "run.json").read_text()).get("config", {})
        except (OSError, ValueError):
            configs[key] = {}
        try:
            header = pd.read_csv(folder / "train.csv", nrows=0).columns
        except (OSError, ValueError):
            header = pd.Index([])
        present = [c for c in TRAIN_INSTRUMENTS if c in header]
        t = pd.read_csv(folder / "train.csv", usecols=["episode", *present]) if present else None
        # a column written empty in every row (code that does not compute it) counts as lacking
        have = [c for c in present if t is not None and pd.to_numeric(t[c], errors="coerce").notna().any()]
        lacks |= set(TRAIN_INSTRUMENTS) - set(have)
        if have:
            trains.append(t[["episode", *have]].assign(variant=variant, seed=int(seed)))
        path = folder / EVAL_GOALS_FILE
        g = None
        if path.exists():
            try:
                g = pd.read_csv(path)
            except (OSError, ValueError):
                g = None
        if g is None or not set(GOAL_COLUMNS) <= set(g.columns) or g.empty:
            lacks.add(EVAL_GOALS_FILE)
        else:
            goals.append(g[list(GOAL_COLUMNS)].assign(variant=variant, seed=int(seed)))
        missing[key] = lacks
    train_cols = ["variant", "seed", "episode", *TRAIN_INSTRUMENTS]
    train = pd.concat(trains, ignore_index=True) if trains else pd.DataFrame(columns=train_cols)
    train = train.reindex(columns=train_cols)
    goal_cols = ["variant", "seed", *GOAL_COLUMNS]
    gl = pd.concat(goals, ignore_index=True)[goal_cols] if goals else pd.DataFrame(columns=goal_cols)
    return Instruments(train, gl, configs, missing)


@dataclass
class StudyData:
    """The usable runs of a design as tidy tables, and the runs left out."""

    design: Design
    evals: pd.DataFrame
    """One row per evaluation: variant, seed, episode, env_steps, success_rate, mean_final_distance,
    eval_episodes (test episodes behind each success rate)."""
    train: pd.DataFrame
    """One row per training episode: variant, seed and the registered train.csv columns (:mod:`study.schema`)
    that any usable run's file holds, in file order (NaN for a run whose file lacks one: :func:`runs_lacking`)."""
    runs: pd.DataFrame
    """One row per usable run: variant, seed and provenance from run.json (see ``RUN_FIELDS``)."""
    problems: list[RunProblem] = field(default_factory=list)
    configs: dict[tuple[str, int], dict[str, Any]] = field(default_factory=dict)
    """(variant, seed) -> the resolved config each usable run trained with (its run.json)."""
    instruments: Instruments | None = None
    """The instrument columns, per-goal files and configs of the usable runs (:func:`read_instruments`)."""
    previous: dict[str, pd.DataFrame] = field(default_factory=dict)
    """The previous study's verdict tables (:func:`previous_tables`)."""
    version_checks: pd.DataFrame = field(default_factory=lambda: pd.DataFrame(columns=list(VERSION_COLUMNS)))
    """The training-code version checks (:func:`version_table`)."""
    differences: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The known differences between this implementation and Stable-Baselines3 (:func:`known_differences`)."""
    floor: dict[str, Any] | None = None
    """The machine floors of ``bench/bench.py --floor`` (:func:`read_floor`), None when not measured."""
    log: pd.DataFrame = field(default_factory=pd.DataFrame)
    """The study log: one row per invocation that trained runs (:func:`read_log`)."""
    descriptions: dict[str, str] = field(default_factory=dict)
    """variant -> the ``description`` of its variant file (:func:`variant_description`)."""

    def config(self, variant: str, seed: int | None = None) -> dict[str, Any]:
        """The config a usable run of ``variant`` trained with (seed ``seed``, else its first in numeric order);
        empty when it has none."""
        if seed is None:
            seeds = self.seeds(variant)
            if not seeds:
                return {}
            seed = seeds[0]
        return self.configs.get((variant, int(seed)), {})

    @property
    def partial(self) -> bool:
        return bool(self.problems)

    @property
    def variants(self) -> list[str]:
        """The design's variants that have at least one usable run, in design order."""
        present = set(self.evals["variant"])
        return [v for v in self.design.variants if v in present]

    def seeds(self, variant: str) -> list[int]:
        """Seeds of ``variant`` with a usable run, in numeric order: the row order of every per-run table and of
        :func:`run_curves` (a design lists its extra seeds after its first ones, not in numeric order)."""
        present = set(self.runs.loc[self.runs["variant"] == variant, "seed"])
        return sorted(int(s) for s in self.design.seeds_of(variant) if s in present)


RUN_FIELDS = (
    "config_hash",
    "code_version",
    "training_identity",
    "commit",
    "device",
    "wall_s",
    "episodes_done",
    "status",
)


def _run_row(variant: str, seed: int, meta: dict[str, Any]) -> dict[str, Any]:
    cfg = meta.get("config", {})
    row: dict[str, Any] = {"variant": variant, "seed": seed}
    row.update({k: meta.get(k) for k in RUN_FIELDS})
    row["group_size"] = len(meta.get("group") or []) or 1  # runs trained together in one process (study.group)
    row["eval_episodes"] = cfg.get("eval_episodes")
    row["episodes"] = cfg.get("episodes")
    row["eval_interval"] = cfg.get("eval_interval")
    row["max_episode_steps"] = cfg.get("max_episode_steps")
    mach = meta.get("machine", {})
    row["platform"] = mach.get("platform")
    row["cpus"] = mach.get("cpus")
    row["cpu_model"] = mach.get("cpu_model") or ""  # recorded from training-code version 3 on
    pk = meta.get("packages", {})
    row["packages"] = json.dumps(pk, sort_keys=True)
    return row


def current_manifest(design: Design) -> pd.DataFrame | None:
    """The manifest stage's verdict on every run of ``design`` (``<results>/manifest.csv``), when it is current:
    every run of the design has a row computed from the files as they are now (the same variant file, overrides,
    run.json, evals.csv and train.csv). None otherwise (then :func:`load_study` validates the runs itself)."""
    path = stages.manifest_path(design)
    if not path.exists():
        return None
    m = pd.read_csv(path, keep_default_na=False, dtype={"config_hash": str})
    if list(m.columns) != list(stages.MANIFEST_COLUMNS):
        return None
    rows = {(str(r["variant"]), int(r["seed"])): r for _, r in m.iterrows()}
    for v, s in design.runs():
        r = rows.get((v, s))
        if r is None or any(str(r[k]) != h for k, h in stages.manifest_keys(design, v, s).items()):
            return None
    return m


def run_problems(design: Design) -> dict[tuple[str, int], RunProblem]:
    """Every run of ``design`` that the report must leave out, and why: from the current manifest (files only)
    when there is one, else by validating each run (:func:`check_run`, which resolves the design's configs)."""
    manifest = current_manifest(design)
    out = {}
    if manifest is not None:
        for _, r in manifest.iterrows():
            if r["status"] != "usable":
                key = (str(r["variant"]), int(r["seed"]))
                out[key] = RunProblem(*key, str(r["status"]), tuple(str(r["reasons"]).split("; ")))
        return out
    for variant, seed in design.runs():
        folder = design.run_dir(variant, seed)
        reasons = check_run(folder, expected_run(design, variant, seed))
        if reasons:
            missing = not RunFolder(folder).run_json.exists()
            out[(variant, seed)] = RunProblem(variant, seed, "missing" if missing else "rejected", tuple(reasons))
    return out


def load_study(design: Design, allow_partial: bool = False) -> StudyData:
    """Read every run folder of ``design``; raise :class:`StudyIncomplete` on any problem unless allowed.

    The returned tables hold only runs that pass the checks (:func:`run_problems`); ``problems`` lists the others.
    Runs come variant by variant in design order, each variant's in numeric seed order.
    """
    evals, train, runs, problems = [], [], [], []
    configs: dict[tuple[str, int], dict[str, Any]] = {}
    bad = run_problems(design)
    for variant, seed in sorted(design.runs(), key=lambda r: (design.variants.index(r[0]), r[1])):
        folder = design.run_dir(variant, seed)
        if (variant, seed) in bad:
            problems.append(bad[(variant, seed)])
            continue
        rf = RunFolder(folder)
        meta = rf.read_meta() or {}
        n_eval = int(meta.get("config", {}).get("eval_episodes", 0)) or math.nan
        e = read_run_csv(rf.evals_csv, schema.evals())
        e.insert(0, "seed", seed)
        e.insert(0, "variant", variant)
        e["eval_episodes"] = n_eval
        t = read_run_csv(rf.train_csv, schema.train())
        t.insert(0, "seed", seed)
        t.insert(0, "variant", variant)
        evals.append(e)
        train.append(t)
        runs.append(_run_row(variant, seed, meta))
        configs[(variant, seed)] = meta.get("config", {})
    if problems and not allow_partial:
        lines = "\n  ".join(str(p) for p in problems)
        raise StudyIncomplete(
            f"{len(problems)} of {len(design.runs())} runs of the {design.name!r} design cannot be used:\n  {lines}\n"
            "Train them (python -m study study --design "
            f"{design.name}) or build a partial report with --allow-partial."
        )
    return StudyData(
        design=design,
        evals=stack_runs(evals, schema.evals(), ("eval_episodes",)),
        train=stack_runs(train, schema.train()),
        runs=pd.DataFrame(runs) if runs else pd.DataFrame(columns=["variant", "seed", *RUN_FIELDS, "eval_episodes"]),
        problems=problems,
        configs=configs,
        instruments=read_instruments({k: design.run_dir(*k) for k in configs}),
        previous=previous_tables(design),
        version_checks=version_table(design),
        differences=known_differences(),
        floor=read_floor(design.bench_floor),
        log=read_log(design.study_log),
        descriptions={v: variant_description(v) for v in design.variants},
    )


def read_run_csv(path: Path, registry: schema.RunFile) -> pd.DataFrame:
    """The registered columns of one run file that it holds, in file order (a validated file holds no other)."""
    df = pd.read_csv(path)
    return df[[c for c in registry.names if c in df.columns]]


def stack_runs(frames: list[pd.DataFrame], registry: schema.RunFile, after: tuple[str, ...] = ()) -> pd.DataFrame:
    """Per-run tables (variant, seed, then columns of ``registry``, then ``after``) stacked: the registered columns
    any of them holds in file order (NaN where a run's file lacks one). With no run: every registered column."""
    if not frames:
        return pd.DataFrame(columns=["variant", "seed", *registry.names, *after])
    out = pd.concat(frames, ignore_index=True)
    held = [c for c in registry.names if c in out.columns]
    return out[["variant", "seed", *held, *after]]


def runs_lacking(table: pd.DataFrame, column: str) -> list[tuple[str, int]]:
    """The runs ``(variant, seed)`` of a tidy table (columns variant, seed, ...) that hold no value of ``column``:
    their file lacks it (a run of an older training-code version) or it is empty in every row (code that does
    not compute it). In the table's order; every run when the table has no such column."""
    runs = table[["variant", "seed"]].drop_duplicates()
    if column not in table.columns:
        return [(str(v), int(s)) for v, s in runs.itertuples(index=False)]
    has = pd.to_numeric(table[column], errors="coerce").notna().groupby([table["variant"], table["seed"]]).any()
    return [(str(v), int(s)) for v, s in runs.itertuples(index=False) if not has.get((v, s), False)]


@dataclass(frozen=True)
class Skipped:
    """The runs an analysis left out because they lack a column it needs."""

    analysis: str
    column: str
    runs: tuple[tuple[str, int], ...]

    def __str__(self) -> str:
        names = ", ".join(f"{v} seed {s}" for v, s in self.runs)
        return f"{self.analysis} needs the column {self.column!r}, which {len(self.runs)} runs lack: {names}"


def with_column(table: pd.DataFrame, column: str, analysis: str) -> tuple[pd.DataFrame, Skipped | None]:
    """``table`` without the runs that lack ``column`` (:func:`runs_lacking`), and which those are (None when
    every run has it): what an analysis that needs ``column`` reads, and what the report names as skipped."""
    lacking = runs_lacking(table, column)
    if not lacking:
        return table, None
    drop = pd.MultiIndex.from_tuples(lacking, names=["variant", "seed"])
    keys = pd.MultiIndex.from_arrays([table["variant"].astype(str), table["seed"].astype(int)])
    kept = table[~keys.isin(drop)]
    return kept, Skipped(analysis, column, tuple(lacking))


def run_curves(
    evals: pd.DataFrame, variant: str, column: str = "success_rate"
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(seeds (runs,), episodes (E,), scores (runs, 1, E))`` of one variant (rliable's layout), ``scores[i]``
    being the run of ``seeds[i]``; runs in numeric seed order.

    Only evaluation episodes that every run of the variant has are kept (all of them for validated runs). A
    caller that labels the rows takes the seeds from here, never from a list of its own.
    """
    sub = evals[evals["variant"] == variant]
    wide = sub.pivot(index="seed", columns="episode", values=column).dropna(axis=1).sort_index()
    return wide.index.to_numpy(int), wide.columns.to_numpy(), wide.to_numpy(float)[:, None, :]


def curve_array(evals: pd.DataFrame, variant: str, column: str = "success_rate") -> tuple[np.ndarray, np.ndarray]:
    """``(episodes (E,), scores (runs, 1, E))`` of one variant, runs in numeric seed order: :func:`run_curves`
    without the seeds, for the aggregates that do not label runs."""
    _, episodes, scores = run_curves(evals, variant, column)
    return episodes, scores


# -- one run, and the variants of a design (the train and ablation notebooks) ------------------------------
def read_evals(folder: RunFolder) -> pd.DataFrame:
    """One run's evals.csv."""
    return pd.read_csv(folder.evals_csv)


def read_train(folder: RunFolder) -> pd.DataFrame:
    """One run's train.csv."""
    return pd.read_csv(folder.train_csv)


def load_evals(d: Design, variants: list[str] | tuple[str, ...]) -> pd.DataFrame:
    """Tidy evaluations of every run of ``variants`` in ``d``: variant, seed and the evals.csv columns."""
    frames = []
    for v in variants:
        for s in d.seeds_of(v):
            frames.append(read_evals(RunFolder(d.run_dir(v, s))).assign(variant=v, seed=s))
    df = pd.concat(frames, ignore_index=True)
    cols = ["variant", "seed"]
    return df[cols + [c for c in df.columns if c not in cols]]


# -- the outputs of the pipeline stages (study.stages) ---------------------------------------------------
@dataclass
class StageData:
    """What the stages wrote for the usable runs of a design (empty tables where a stage has not run)."""

    fresh: pd.DataFrame
    """Rows of ``fresh_goals.csv`` for the usable runs as they are now."""
    rollouts: pd.DataFrame
    """Rows of ``rollouts/rollouts.csv`` for the usable runs as they are now."""
    reach_goals: pd.DataFrame
    """The per-goal reachability table (``reachability.csv``)."""
    reach_params: dict[str, Any] | None
    """What the reachability table was computed with (``reachability.json``)."""
    rollouts_dir: Path
    stills: dict[str, tuple[np.ndarray, np.ndarray, bool]] = field(default_factory=dict)
    """variant -> (frames (k, H, W, 3) uint8, steps (k,), success of the episode) of the first test episode."""
    gifs: dict[str, bytes] = field(default_factory=dict)
    """file name -> the bytes of each rollout GIF the rollouts table names and the stage wrote."""


def _current(table: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    if table.empty or runs.empty:
        return table.iloc[:0]
    want = {
        (v, int(s), str(h), int(c))
        for v, s, h, c in runs[["variant", "seed", "config_hash", "code_version"]].itertuples(index=False)
    }
    keep = [
        (v, int(s), str(h), int(c)) in want
        for v, s, h, c in table[["variant", "seed", "config_hash", "code_version"]].itertuples(index=False)
    ]
    return table[keep].reset_index(drop=True)


def _read_table(path: Path, columns: tuple[str, ...]) -> pd.DataFrame:
    if path.exists():
        df = pd.read_csv(path, keep_default_na=True)
        if list(df.columns) == list(columns):
            return df
    return pd.DataFrame(columns=list(columns))


def load_stage_outputs(design: Design, data: StudyData) -> StageData:
    """Read every stage output of ``design`` (files only), keeping the rows of the runs in ``data`` as they are
    now (the same config hash and training-code version)."""
    fresh = _current(_read_table(stages.fresh_goals_path(design), stages.FRESH_COLUMNS), data.runs)
    rdir = stages.rollouts_dir(design)
    ro = _current(_read_table(rdir / "rollouts.csv", stages.ROLLOUT_COLUMNS), data.runs)
    for col in ("gif", "stills", "render_error"):
        ro[col] = ro[col].fillna("").astype(str)
    goals = _read_table(stages.reachability_path(design), stages.REACH_COLUMNS)
    meta = stages.reachability_path(design).with_suffix(".json")
    params = json.loads(meta.read_text()) if meta.exists() else None
    stills = {}
    for _, r in ro.iterrows():
        if r["stills"] and (rdir / r["stills"]).exists():
            with np.load(rdir / r["stills"]) as z:
                stills[r["variant"]] = (z["frames"], z["steps"], bool(z["success"]))
    gifs = {str(g): (rdir / g).read_bytes() for g in ro["gif"] if g and (rdir / g).is_file()}
    return StageData(fresh, ro.reset_index(drop=True), goals, params, rdir, stills, gifs)


# -- the inputs besides the run folders: the previous study, the version checks, the docs, the compute logs ----
PREVIOUS_FILES = ("comparisons", "screen", "claims")
"""The previous report's tables compared (``report/data/<name>.csv``), one kind of item each."""


def previous_file(d: Design, name: str) -> Path:
    """``<results>/previous/<name>.csv``."""
    return d.previous_dir / f"{name}.csv"


def previous_tables(d: Design) -> dict[str, pd.DataFrame]:
    """The previous study's tables of :data:`PREVIOUS_FILES` that are committed (name -> table; a missing file is left
    out). A file that lacks the columns this module reads is an error naming it and the command that rewrites it."""
    out = {}
    for name in PREVIOUS_FILES:
        path = previous_file(d, name)
        if not path.is_file():
            continue
        df = pd.read_csv(path)
        lacking = [c for c in PREVIOUS_COLUMNS[name] if c not in df.columns]
        if lacking:
            raise ValueError(
                f"{path} lacks the columns {lacking} of a report's data/{name}.csv: copy it again with "
                f"git show {d.previous_report or '<previous_report>'}:report/data/{name}.csv > {path}"
            )
        out[name] = df
    return out


PREVIOUS_COLUMNS = {
    "comparisons": (
        "hypothesis", "variant", "baseline", "segment", "metric", "primary", "status", "n_runs", "n_runs_baseline",
        "difference", "ci_low", "ci_high", "p_two_sided", "p_adjusted", "correction", "verdict",
    ),
    "screen": (
        "segment", "variant", "baseline", "n_runs", "n_runs_baseline", "difference", "ci_low", "ci_high",
        "p_two_sided", "p_adjusted", "effect",
    ),
    "claims": ("claim", "text", "measured", "value", "ci_low", "ci_high", "verdict"),
}  # fmt: skip
"""The columns read from each table (every one a column of this study's table of the same name)."""


VERSION_COLUMNS = columns("version_check")
VERSION_CHECKS: dict[str, tuple[str, str]] = {
    "previous_code": (
        "the previous version's code, retrained here, against its committed runs",
        "python -m study.prefix --episodes 100 --keep <kept> --out <this file>   # in a worktree at previous_report",
    ),
    "pin_off": (
        "this code, pin off, against the previous code's prefix retrained here",
        "STUDY_PIN_NUMERICS=0 python -m study.prefix --results <kept> --variants ... --episodes 100 --out <this file>",
    ),
    "pin_on_here": (
        "this code, pin on, against the previous code's prefix retrained here, to the first difference",
        "python -m study.prefix --first --results <kept> --variants ... --out <this file>",
    ),
    "pin_on": (
        "this code, pin on, against the committed runs, to the first difference",
        "python -m study.prefix --first --results <previous results> --variants ... --out <this file>",
    ),
}
"""check -> (what it compares, the command that writes its file)."""


def check_file(d: Design, check: str) -> Path:
    """``<results>/version/<check>.csv``."""
    return d.version_dir / f"{check}.csv"


def version_table(d: Design) -> pd.DataFrame:
    """Every row of the checks' files (:data:`VERSION_COLUMNS`: ``check`` first, then ``python -m study.prefix``'s
    columns), in :data:`VERSION_CHECKS` order; empty when none was measured. A file without those columns is an error
    that names it and the command that rewrites it."""
    frames = []
    for check, (_, command) in VERSION_CHECKS.items():
        path = check_file(d, check)
        if not path.is_file():
            continue
        df = pd.read_csv(path, dtype=str, keep_default_na=False)
        missing = [c for c in VERSION_COLUMNS[1:] if c not in df.columns]
        if missing:
            raise ValueError(f"{path} lacks the columns {missing} of python -m study.prefix: rewrite it with {command}")
        frames.append(df[list(VERSION_COLUMNS[1:])].assign(check=check)[list(VERSION_COLUMNS)])
    if not frames:
        return pd.DataFrame(columns=list(VERSION_COLUMNS))
    return pd.concat(frames, ignore_index=True)


DIFFERENCES_DOC = REPO_ROOT / "docs" / "implementations.md"
"""The page that lists every known difference between the two implementations (written by hand from reading
both codes); the report quotes its table."""
DIFFERENCES_HEADING = "## Every known difference"


def known_differences(doc: Path = DIFFERENCES_DOC) -> pd.DataFrame:
    """The table of the section :data:`DIFFERENCES_HEADING` of ``doc``: one row per difference, its columns the
    table's header (empty without the file or the section). A row whose cell count differs from the header's is
    an error naming the line, so that the report never quotes a mangled table."""
    if not doc.exists():
        return pd.DataFrame()
    text = doc.read_text()
    if DIFFERENCES_HEADING not in text:
        return pd.DataFrame()
    head, section = text.split(DIFFERENCES_HEADING, 1)
    section = section.split("\n## ", 1)[0]
    tables = parse_tables(section)
    if not tables:
        return pd.DataFrame()
    line, header, rows = tables[0]
    first = head.count("\n") + line
    for i, r in enumerate(rows):
        if len(r) != len(header):
            raise ValueError(
                f"{rel_path(doc)} line {first + 2 + i}: {len(r)} cells, its table's header has "
                f"{len(header)}: escape a | inside a cell as \\|"
            )
    return pd.DataFrame(rows, columns=header)


def read_floor(path: Path) -> dict[str, Any] | None:
    """The floors measured by ``bench/bench.py --floor`` (None when the file is missing)."""
    if not path.exists():
        return None
    floor = json.loads(path.read_text())
    for key in ("env_step_floor_s", "update_floor_s", "cores"):
        if key not in floor:
            raise ValueError(f"{path} lacks {key!r}: rerun `.venv/bin/python bench/bench.py --floor {path}`")
    return floor


def read_log(path: Path) -> pd.DataFrame:
    """The study log (one row per invocation that had runs to train, written by :mod:`study.schedule`); an empty
    table when there is none."""
    return pd.read_csv(path) if path.exists() else pd.DataFrame()


def variant_description(variant: str) -> str:
    """The ``description`` of a variant file (read as TOML: the report resolves no config)."""
    path = variant_file(variant)
    try:
        return str(tomllib.loads(path.read_text()).get("description", ""))
    except (OSError, tomllib.TOMLDecodeError):
        return "(no variant file yet)"
