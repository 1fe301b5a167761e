"""Which runs of a design are missing or stale, running them in parallel, then the notebooks and the report.

A run is **up to date** when its ``run.json`` says ``complete: true`` and records the config hash of the
config the design resolves for it today (``ablations/*.toml`` + the design's overrides) and the current
``TRAINING_CODE_VERSION``; see :meth:`study.runs.RunFolder.is_up_to_date`. Anything else is *missing* (no
run.json), *incomplete* (interrupted or failed) or *stale* (another config or code version) and is trained
again (resuming from its checkpoint when an interrupted run left a usable one); a finished, up-to-date run
is never recomputed.

Every training run is one execution of ``notebooks/train.py`` (its executed copy lands in the run folder, its
log in ``<results>/logs/<variant>-seed-<seed>.log``). Derived notebooks (``notebooks/ablation.py`` per variant),
the report and the README's generated blocks are rebuilt when their inputs' contents differ from the ones their
lock files record (:mod:`study.freshness`; never by file times, which git sets in checkout order), or on purpose
with ``force``; a successful build writes its lock entry.
"""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Iterable, Sequence
from contextlib import ExitStack
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Literal

from study import design as design_mod
from study import freshness
from study.config import TRAINING_CODE_VERSION, ConfigError, RunConfig, load_config
from study.design import Design
from study.executors import EXECUTORS, Event, Executor, Job, JobResult, LocalExecutor, run_job
from study.runs import RunFolder, RunResult, atomic_write_bytes, csv_bytes, folder_lock, machine

Status = Literal["done", "missing", "incomplete", "stale"]
RUN_FILES = ("run.json", "evals.csv", "train.csv", "actor.safetensors", "train.ipynb")
"""The files of a run folder that a rerun from scratch replaces (deleted first, so nothing old survives)."""


# -- executors -----------------------------------------------------------------------------------------------
def make_executor(name: str, workers: int) -> Executor:
    """The executor called ``name`` running ``workers`` jobs at a time, with a clear error otherwise.

    'local': processes on this machine (:class:`study.executors.LocalExecutor`); 'ray': Ray tasks
    (:mod:`study.ray_executor`, imported only when asked for: Ray is optional).
    """
    if name == "local":
        return LocalExecutor(workers)
    if name == "ray":
        from study.ray_executor import make_ray_executor

        return make_ray_executor(workers)
    raise ValueError(f"unknown executor {name!r}; choose one of {list(EXECUTORS)}")


# -- designs and configs ----------------------------------------------------------------------------------
def resolve_design(name: str | Design, results_root: str | Path | None = None) -> Design:
    """The design ``name`` ('full'/'smoke'), optionally writing under another results root.

    With ``results_root`` the report goes to ``<results_root>/report`` too, so that nothing written for a
    temporary or alternative root ever lands in the real ``report/``.
    """
    d = name if isinstance(name, Design) else design_mod.get_design(name)
    if results_root is None or Path(results_root).resolve() == d.results_root.resolve():
        return d
    root = Path(results_root).resolve()
    return dataclasses.replace(d, results_root=root, report_dir=root / "report")


def run_config(d: Design, variant: str, seed: int, episodes: int | None = None) -> RunConfig:
    """The config of one run of ``d``: the variant file, then the design's overrides (then ``episodes``)."""
    overrides = {"episodes": episodes} if episodes is not None else None
    return load_config(variant, seed, overrides=overrides, design_overrides=d.overrides)


def train_target(
    cfg: RunConfig, out: Path | None = None, results: Path | None = None, d: Design | None = None
) -> tuple[Path, str]:
    """The run folder ``python -m study train`` writes ``cfg`` to, and why it is the scratch root ('' if not).

    ``out`` when given, else the run's folder under ``results`` when given. Otherwise the folder of that run in
    the design ``d`` (default: the full design) when ``cfg`` is exactly the design's config of one of its
    (variant, seed) runs, and under :data:`study.design.SCRATCH_ROOT` (ignored by git) when it is not: any
    ``--episodes`` or ``--set``, or a variant or seed the design does not list.
    """
    if out is not None:
        return Path(out), ""
    if results is not None:
        return design_mod.run_dir(results, cfg.variant, cfg.seed), ""
    d = d if d is not None else design_mod.FULL
    own = run_config(d, cfg.variant, cfg.seed)
    if cfg.variant not in d.variants:
        why = f"{cfg.variant} is not a variant of the {d.name} design"
    elif cfg.seed not in d.seeds_of(cfg.variant):
        seeds = list(d.seeds_of(cfg.variant))
        why = f"seed {cfg.seed} is not one of the {d.name} design's seeds of {cfg.variant} {seeds}"
    elif cfg.config_hash() != own.config_hash():
        mine, theirs = cfg.to_dict(), own.to_dict()
        changed = [f"{k} {theirs.get(k)!r} -> {v!r}" for k, v in mine.items() if theirs.get(k) != v]
        why = f"its config differs from {d.name}'s: {', '.join(changed) or 'another config hash'}"
    else:
        return d.run_dir(cfg.variant, cfg.seed), ""
    return design_mod.run_dir(design_mod.SCRATCH_ROOT, cfg.variant, cfg.seed), why


# -- planning ----------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunState:
    """Where one (variant, seed) run of a design stands."""

    variant: str
    seed: int
    folder: RunFolder
    config_hash: str
    status: Status
    reason: str = ""

    @property
    def key(self) -> str:
        return f"{self.variant}/seed-{self.seed}"

    @property
    def todo(self) -> bool:
        return self.status != "done"


def parse_run_key(key: str) -> tuple[str, int]:
    """``"core/seed-3"`` -> ``("core", 3)`` (the form :attr:`RunState.key` writes)."""
    variant, sep, seed = key.partition("/seed-")
    if not sep or not variant or not seed.isdigit():
        raise ConfigError(f"run {key!r} is not of the form '<variant>/seed-<seed>', e.g. 'core/seed-3'")
    return variant, int(seed)


def run_state(d: Design, variant: str, seed: int) -> RunState:
    """Classify one run as done, missing, incomplete or stale (with the reason)."""
    cfg_hash = run_config(d, variant, seed).config_hash()
    folder = RunFolder(d.run_dir(variant, seed))
    meta = folder.read_meta()
    if folder.is_up_to_date(cfg_hash, TRAINING_CODE_VERSION):
        return RunState(variant, seed, folder, cfg_hash, "done")
    if meta is None:
        status, reason = (
            ("missing", "no run.json") if not folder.run_json.exists() else ("stale", "unreadable run.json")
        )
    elif meta.get("config_hash") != cfg_hash:
        status, reason = "stale", f"config changed ({meta.get('config_hash')} -> {cfg_hash})"
    elif meta.get("code_version") != TRAINING_CODE_VERSION:
        status, reason = "stale", f"training code version {meta.get('code_version')} -> {TRAINING_CODE_VERSION}"
    elif meta.get("complete") is not True:
        why = f": {meta['reason']}" if meta.get("reason") else ""
        status, reason = "incomplete", f"status {meta.get('status', '?')!r}{why}"
    else:
        status, reason = "incomplete", "evals.csv or train.csv missing"
    return RunState(variant, seed, folder, cfg_hash, status, reason)


def plan(d: Design, variants: Iterable[str] | None = None) -> list[RunState]:
    """The state of every run of ``d`` (of ``variants`` only, when given), variant-major in design order.

    Variant-major order means a study stopped part-way (the full design takes hours) leaves whole variants
    finished on every seed, the base variant first, so the partial report can already test them against it: a
    comparison needs the runs of both arms, and a variant with one or two seeds finished tests nothing. Resolving
    every config first means a broken variant file stops the study before anything trains.
    """
    names = list(variants) if variants is not None else list(d.variants)
    return [run_state(d, v, s) for v in names for s in d.seeds_of(v)]


def describe_plan(states: Sequence[RunState]) -> str:
    """One line of counts, then one line per run that will be trained and why."""
    counts = {k: sum(s.status == k for s in states) for k in ("done", "missing", "incomplete", "stale")}
    lines = [f"{len(states)} runs: " + ", ".join(f"{n} {k}" for k, n in counts.items())]
    lines += [f"  {s.key}: {s.status} ({s.reason})" for s in states if s.todo and s.status != "missing"]
    return "\n".join(lines)


def describe_dry_run(
    d: Design,
    states: Sequence[RunState],
    group_size: int | None = None,
    ablation: str | None = None,
    force: bool = False,
) -> str:
    """What ``python -m study study`` (``ablation``: ``python -m study ablation <ablation>``) would do now, read
    from the files alone: nothing is trained or built, nothing is written.

    The plan's counts, every run it would train (with why, and in how many jobs), the up-to-date runs by
    variant, the notebooks it would execute and whether the report would be rebuilt (after the stages, and
    only if no run fails, which the plan cannot foresee), each with why: a notebook or the report is rebuilt when
    a run it shows will train, when its inputs differ from its lock's (:mod:`study.freshness`), or with ``force``.
    """
    todo = [s for s in states if s.todo]
    blocked = {s.key for s in needs_extra(d, todo)}
    what = f"ablation {ablation!r} ({d.name})" if ablation else f"study {d.name!r}"
    lines = [f"{what} -> {design_mod.rel_path(d.results_root)} (dry run: nothing is trained or built)"]
    lines.append(describe_plan(states).splitlines()[0])
    if todo:
        n_jobs = len(training_jobs(d, [s for s in todo if s.key not in blocked], group_size or GROUP_SIZE))
        lines.append(f"would train {len(todo) - len(blocked)} runs in {n_jobs} jobs:")
        by_variant: dict[str, list[RunState]] = {}
        for s in todo:
            by_variant.setdefault(s.variant, []).append(s)
        for v, group in by_variant.items():
            extras = {" [skipped: needs the bench extra]" if s.key in blocked else "" for s in group}
            if len(group) > 1 and len(group) == len(d.seeds_of(v)) and {s.status for s in group} == {"missing"}:
                # a variant with no run yet: one line, its seeds
                seeds = ", ".join(str(s.seed) for s in group)
                lines.append(f"  {v}: every seed ({seeds}): missing{''.join(sorted(extras))}")
                continue
            for s in group:
                extra = " [skipped: needs the bench extra]" if s.key in blocked else ""
                lines.append(f"  {s.key}: {s.status}" + (f" ({s.reason})" if s.reason else "") + extra)
    else:
        lines.append("would train nothing")
    done: dict[str, list[int]] = {}
    for s in states:
        if not s.todo:
            done.setdefault(s.variant, []).append(s.seed)
    if done:
        lines.append("up to date:")
        lines += [f"  {v}: seeds {', '.join(map(str, seeds))}" for v, seeds in done.items()]
    plotted = [s.key for s in states if not s.todo and not s.folder.notebook.exists()]
    if plotted:
        lines.append(f"would execute the train notebook of {len(plotted)} finished runs: {', '.join(plotted)}")
    trains = {s.variant for s in todo if s.key not in blocked}

    def why_ablation(v: str) -> str:
        if force:
            return "forced (--force)"
        if trains & {design_mod.BASE_VARIANT, v}:
            return "runs it shows will train"
        return ablation_stale_reason(d, v)

    if ablation:
        out = design_mod.rel_path(ablation_job(d, ablation).output)
        why = why_ablation(ablation)
        if why:
            lines.append(f"would execute the ablation notebook {out} ({why})")
        else:
            lines.append(f"ablation notebook {out}: up to date (its inputs match its lock)")
        return "\n".join(lines)
    stale = {v: why for v in ablation_variants(d) if (why := why_ablation(v))}
    if stale:
        lines.append(f"would execute {len(stale)} ablation notebooks:")
        lines += [f"  {v}: {why}" for v, why in stale.items()]
    else:
        lines.append("ablation notebooks: up to date (their inputs match their lock)")
    why = "forced (--force)" if force else "runs will train" if todo else report_stale_reason(d)
    if why:
        lines.append(f"would run the stages, then rebuild the report in {design_mod.rel_path(d.report_dir)}: {why}")
    else:
        readme = readme_stale_reason(d)
        lines.append(
            f"would run the stages where an entry is missing or stale; report: "
            f"{design_mod.rel_path(d.report_dir / 'REPORT.md')} is up to date (its inputs match its lock)"
            + (f"; would write the README's generated blocks again ({readme})" if readme else "")
        )
    return "\n".join(lines)


# -- training one run (what notebooks/train.py calls) -------------------------------------------------------
def prepare_rerun(folder: RunFolder) -> None:
    """Make a missing, stale or incomplete run folder ready to train again.

    The old outputs are removed so that nothing of an earlier attempt survives next to the new one. Resuming
    is :func:`study.train.train_run`'s job (``resume=True``): a checkpoint written by a run of the
    same config hash, code version and device holds the evaluations and training rows so far, so an
    interrupted run continues from it and rewrites its CSVs; any other checkpoint is ignored and the run
    starts from episode 0.
    """
    for name in RUN_FILES:
        (folder.path / name).unlink(missing_ok=True)


def train_into(
    cfg: RunConfig,
    out: Path,
    retrain_hash: str | None = None,
    force: bool = False,
    fix: str | None = None,
    progress: bool = False,
    resume: bool = True,
) -> RunResult | None:
    """Train ``cfg`` into the run folder ``out`` as :func:`study.runs.check_target` allows; None when the
    folder holds that run, complete, already (nothing is trained).

    Checked again once the folder is locked (another process may have finished it meanwhile); then the
    folder's old run files are removed (:func:`prepare_rerun`) and the run trains, resuming from a checkpoint
    of the same config when there is one and ``resume``. A complete run of another config or code version is
    replaced only when ``force`` or when ``cfg`` is its design's config (``retrain_hash``); otherwise
    :class:`study.runs.RunExistsError` is raised before anything is written.
    """
    from study.runs import check_target, run_lock
    from study.train import train_run

    out = Path(out)
    args = (cfg.config_hash(), TRAINING_CODE_VERSION, retrain_hash, force) + ((fix,) if fix else ())
    if not check_target(out, *args):
        return None
    with run_lock(out, design_mod.lock_dir(out)):  # before anything is deleted
        if not check_target(out, *args):
            return None  # another process finished it while this one waited
        if out.is_dir():
            prepare_rerun(RunFolder(out))
        return train_run(cfg, out, progress=progress, resume=resume, lock=False)


def train_one(
    d: Design, variant: str, seed: int, episodes: int | None = None, progress: bool = False
) -> tuple[RunFolder, bool]:
    """Train run (variant, seed) of ``d`` unless it is up to date; returns its folder and whether it trained.

    An up-to-date run is never recomputed (running the train notebook by hand on a finished run only plots);
    an interrupted one resumes from its checkpoint when it has a usable one (see :func:`prepare_rerun`); a
    complete run of an older config or code version is retrained. With ``episodes`` (not the design's config),
    a complete run of the design is never replaced: :class:`study.runs.RunExistsError`.
    """
    cfg = run_config(d, variant, seed, episodes)
    folder = RunFolder(d.run_dir(variant, seed))
    own = run_config(d, variant, seed).config_hash()
    fix = f"it is {d.name}'s run; train other episodes with python -m study train --episodes N --out DIR"
    result = train_into(cfg, folder.path, retrain_hash=own, fix=fix, progress=progress)
    return folder, result is not None


def train_group_runs(
    d: Design, runs: Sequence[tuple[str, int]], progress: bool = False
) -> list[tuple[RunFolder, bool]]:
    """Train the runs ``(variant, seed)`` of ``d`` that are not up to date as one group (:mod:`study.group`).

    What :func:`train_one` does for one run, for several in one process with lockstep updates: a run folder
    is locked, checked again and cleared only for the runs that still need training, and each of them writes
    the same files as trained alone. Returns each run's folder and whether it trained.
    """
    from contextlib import ExitStack

    from study.group import train_group
    from study.runs import check_target, run_lock

    cfgs = [run_config(d, v, s) for v, s in runs]
    folders = [RunFolder(d.run_dir(v, s)) for v, s in runs]
    with ExitStack() as stack:
        todo = []
        for i, (cfg, folder) in enumerate(zip(cfgs, folders, strict=True)):
            own = cfg.config_hash()  # the design's config: a stale complete run of it is retrained
            if not check_target(folder.path, own, TRAINING_CODE_VERSION, retrain_hash=own):
                continue
            stack.enter_context(run_lock(folder.path, design_mod.lock_dir(folder.path)))
            if not check_target(folder.path, own, TRAINING_CODE_VERSION, retrain_hash=own):
                continue  # another process finished it while this one waited
            prepare_rerun(folder)
            todo.append(i)
        if todo:
            train_group([cfgs[i] for i in todo], [folders[i].path for i in todo], progress=progress, lock=False)
    return [(folder, i in todo) for i, folder in enumerate(folders)]


# -- jobs --------------------------------------------------------------------------------------------------
def log_path(d: Design, variant: str, seed: int) -> Path:
    return d.logs_dir / f"{variant}-seed-{seed}.log"


def train_job(d: Design, variant: str, seed: int) -> Job:
    """Executing ``notebooks/train.py`` for one run; the executed copy goes into the run folder."""
    return Job(
        key=f"{variant}/seed-{seed}",
        notebook="train",
        parameters={"variant": variant, "seed": seed, "design": d.name, "results_root": str(d.results_root)},
        output=RunFolder(d.run_dir(variant, seed)).notebook,
        log=log_path(d, variant, seed),
    )


GROUP_SIZE = 15
"""Runs per group by default (:func:`plan_groups`): three variants' five seeds. A member's collection and
evaluation stay its own while its updates share every operator (their per-seed cost falls with the group's size
and flattens beyond about 25: ``make bench``'s group-size rows), so at the protocol's settings a run in a group
of 15 costs about 6 to 7 minutes of one core and the group about 2 hours; the 65 runs of our agent make five
groups, which two jobs share about evenly."""


def group_job(d: Design, states: Sequence[RunState]) -> Job:
    """Executing ``notebooks/train_group.py`` for runs trained together; its notebook and log go to the logs."""
    by_variant: dict[str, list[str]] = {}  # each variant once, then its seeds: short names for groups of 15
    for s in states:
        by_variant.setdefault(s.variant, []).append(str(s.seed))
    name = "group-" + "-".join(f"{v}-{'-'.join(seeds)}" for v, seeds in by_variant.items())
    return Job(
        key=" + ".join(s.key for s in states),
        notebook="train_group",
        parameters={"runs": [s.key for s in states], "design": d.name, "results_root": str(d.results_root)},
        output=d.logs_dir / f"{name}.ipynb",
        log=d.logs_dir / f"{name}.log",
    )


def plan_groups(d: Design, states: Sequence[RunState], size: int = GROUP_SIZE) -> list[list[RunState]]:
    """The runs to train, in groups of at most ``size`` that may share lockstep updates (plan order kept).

    A variant's runs to train go into one group whole (split only when they are more than ``size``): greedy in
    the plan's variant-major order, a variant joins the open group of its :func:`study.group.group_key` when it
    fits and opens a new one otherwise, so a finished group commits whole variants. The variants of our agent
    share one key (the temperature and replay settings are each member's own); every Stable-Baselines3 run is
    alone.
    """
    from study.group import group_key

    todo = [(st, run_config(d, st.variant, st.seed)) for st in states if st.todo]
    units: dict[tuple[str, tuple], list[RunState]] = {}  # each variant's runs to train, by key, in plan order
    for st, cfg in todo:
        if cfg.implementation != "sb3":
            units.setdefault((st.variant, group_key(cfg)), []).append(st)
    groups: list[list[RunState]] = []
    open_groups: dict[tuple, list[RunState]] = {}
    for st, cfg in todo:
        if cfg.implementation == "sb3":  # trained by Stable-Baselines3 (study.sb3), never in lockstep: alone
            groups.append([st])
            continue
        key = group_key(cfg)
        runs = units[(st.variant, key)]
        if runs[0] is not st:  # the variant was placed at its first run
            continue
        for k in range(0, len(runs), size):
            chunk = runs[k : k + size]
            g = open_groups.get(key)
            if g is None or len(g) + len(chunk) > size:
                g = open_groups[key] = []
                groups.append(g)
            g.extend(chunk)
    return groups


def needs_extra(d: Design, states: Sequence[RunState]) -> list[RunState]:
    """The runs of ``states`` to train with ``implementation = "sb3"`` while Stable-Baselines3 is not installed."""
    todo = [s for s in states if s.todo and run_config(d, s.variant, s.seed).implementation == "sb3"]
    if not todo:
        return []
    from study.sb3 import sb3_available

    return [] if sb3_available() else todo


def training_jobs(d: Design, states: Sequence[RunState], group_size: int = GROUP_SIZE) -> list[Job]:
    """One job per group of runs to train (a one-run group is a plain train-notebook job)."""
    jobs = []
    for g in plan_groups(d, states, max(1, group_size)):
        jobs.append(train_job(d, g[0].variant, g[0].seed) if len(g) == 1 else group_job(d, g))
    return jobs


def ablation_job(d: Design, variant: str) -> Job:
    """Executing ``notebooks/ablation.py`` for one variant (next to the base variant)."""
    return Job(
        key=f"ablation/{variant}",
        notebook="ablation",
        parameters={"variant": variant, "design": d.name, "results_root": str(d.results_root), "jobs": 1},
        output=d.ablations_dir / f"{variant}.ipynb",
        log=d.logs_dir / f"ablation-{variant}.log",
    )


def ablation_variants(d: Design) -> list[str]:
    """The variants that get an ablation notebook: every variant of ``d`` but the base one."""
    return [v for v in d.variants if v != design_mod.BASE_VARIANT]


def ablation_target(d: Design, variant: str) -> freshness.Target:
    """The ablation notebook of ``variant`` as :mod:`study.freshness` judges it (its lock entry, inputs, outputs)."""
    return freshness.ablation_target(d, variant, ablation_job(d, variant))


def ablation_stale_reason(d: Design, variant: str) -> str:
    """Why the ablation notebook of ``variant`` must be rebuilt ('' when it is up to date): it is missing, has no
    entry in ``<results>/ablations/ablations.lock.json``, or a file it reads differs from the one it was built from
    (a run file of the variant or of the base variant, its code, the design or variant files, the package locks)."""
    return freshness.stale_reason(ablation_target(d, variant))


def ablation_is_stale(d: Design, variant: str) -> bool:
    """Whether the ablation notebook of ``variant`` must be rebuilt (:func:`ablation_stale_reason`), by content."""
    return bool(ablation_stale_reason(d, variant))


def stale_ablations(d: Design, variants: Iterable[str] | None = None, force: bool = False) -> dict[str, str]:
    """The ablation notebooks of ``variants`` (default: every one of ``d``) to rebuild, each with why."""
    names = ablation_variants(d) if variants is None else list(variants)
    reasons = {v: "forced (--force)" if force else ablation_stale_reason(d, v) for v in names}
    return {v: why for v, why in reasons.items() if why}


def run_ablation_notebooks(
    d: Design, variants: Sequence[str], executor: Executor, progress: bool = True, extra: Sequence[Job] = ()
) -> list[JobResult]:
    """Execute the ablation notebooks of ``variants`` (after the jobs ``extra``) on ``executor``, each in a
    :class:`study.freshness.Build`: a notebook's lock entry is written once it succeeded, and a stopped build
    leaves no temporary notebook behind."""
    jobs = {ablation_job(d, v).key: v for v in variants}
    with ExitStack() as stack:
        built = {key: stack.enter_context(freshness.Build(ablation_target(d, v))) for key, v in jobs.items()}
        results = run_jobs(
            [*extra, *(ablation_job(d, v) for v in variants)], executor, f"{d.name}: notebooks", progress
        )
        for r in results:
            if r.job.key in built:
                built[r.job.key].ok = r.ok
    return results


# -- running jobs with a progress view ---------------------------------------------------------------------
def default_jobs() -> int:
    """Parallel jobs when none are asked for: the number of cores."""
    return os.cpu_count() or 1


class Progress:
    """A tqdm view of a batch of jobs: done / running / left / failed, and tqdm's estimate of time left."""

    def __init__(self, total: int, desc: str, enabled: bool = True) -> None:
        from tqdm import tqdm

        self.total, self.running, self.done, self.failed = total, 0, 0, 0
        self.bar = tqdm(total=total, desc=desc, unit="job", disable=not enabled or total == 0, file=sys.stderr)
        self._refresh()

    def _refresh(self) -> None:
        left = self.total - self.done - self.running
        self.bar.set_postfix_str(f"running {self.running}, left {left}, failed {self.failed}", refresh=True)

    def __call__(self, event: Event) -> None:
        if event.kind == "started":
            self.running += 1
        else:
            self.running -= 1
            self.done += 1
            if event.result is not None and not event.result.ok:
                self.failed += 1
                self.bar.write(f"FAILED {event.job.key}: {event.result.error} (log: {event.job.log})")
            self.bar.update(1)
        self._refresh()

    def close(self) -> None:
        self.bar.close()


def run_jobs(
    jobs: Sequence[Job],
    executor: Executor,
    desc: str,
    progress: bool = True,
    on_event: Callable[[Event], None] | None = None,
) -> list[JobResult]:
    """Run ``jobs`` on ``executor`` with a progress view (and ``on_event`` per event); failures come back as
    results."""
    if not jobs:
        return []
    view = Progress(len(jobs), desc, progress)

    def both(event: Event) -> None:
        view(event)
        if on_event is not None:
            on_event(event)

    try:
        return executor.run(jobs, both)
    finally:
        view.close()


def train_missing(
    d: Design,
    states: Sequence[RunState],
    executor: Executor,
    progress: bool = True,
    on_event: Callable[[Event], None] | None = None,
    group_size: int = GROUP_SIZE,
) -> list[JobResult]:
    """Train every run of ``states`` that is not done: one job per group of runs (:func:`training_jobs`)."""
    jobs = training_jobs(d, states, group_size)
    n = sum(s.todo for s in states)
    desc = f"{d.name}: training" + (f" ({n} runs in {len(jobs)} jobs)" if len(jobs) != n else "")
    return run_jobs(jobs, executor, desc, progress, on_event)


def missing_notebooks(d: Design, variants: Iterable[str] | None = None) -> list[Job]:
    """Train-notebook jobs for finished runs without their executed notebook (they only plot, never retrain).

    Runs trained in a group get their notebook this way; so does a run whose plot cells failed after training.
    """
    return [train_job(d, s.variant, s.seed) for s in plan(d, variants) if not s.todo and not s.folder.notebook.exists()]


def ensure_runs(
    d: Design, variants: Iterable[str], jobs: int | None = None, executor: str = "local", progress: bool = False
) -> list[RunState]:
    """Train the missing or stale runs of ``variants`` (for notebooks); raise if one fails.

    Returns the final state of every run of those variants.
    """
    variants = list(variants)
    states = plan(d, variants)
    results = train_missing(d, states, make_executor(executor, jobs or default_jobs()), progress)
    failed = [r for r in results if not r.ok]
    if failed:
        raise RuntimeError("runs failed: " + "; ".join(f"{r.job.key} (log: {r.job.log})" for r in failed))
    return plan(d, variants)


STUDY_LOG_COLUMNS = (
    "started_utc",
    "design",
    "executor",
    "jobs",
    "cores",
    "platform",
    "runs_todo",
    "runs_trained",
    "trained",
    "wall_s",
    "outcome",
    "code_version",
)
"""Columns of ``<results>/study_log.csv``: one row per study invocation that had runs to train (``code_version``:
the training-code version it trained at, so that the report times the runs of the current version only; empty in
rows written before the column existed)."""


class InvocationLog:
    """This invocation's row of ``<results>/study_log.csv``, written when it starts and after every finished run.

    A study stopped by a kill keeps the row as of its last finished run (outcome ``running``: it never wrote
    another), so the log's wall times never count time that produced nothing. An invocation with nothing to
    train writes no row.
    """

    def __init__(self, d: Design, executor: str | Executor, jobs: int, todo: Sequence[RunState]) -> None:
        self.d, self.todo, self.start = d, list(todo), time.perf_counter()
        self.index: int | None = None
        self.row = {
            "started_utc": datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
            "design": d.name,
            "executor": executor if isinstance(executor, str) else type(executor).__name__,
            "jobs": jobs,
            "cores": os.cpu_count(),
            "platform": machine()["platform"],
            "runs_todo": len(self.todo),
            "runs_trained": 0,
            "trained": "",
            "wall_s": 0.0,
            "outcome": "running",
            "code_version": TRAINING_CODE_VERSION,
        }
        if self.todo:
            self._write()

    def _write(self) -> None:
        import pandas as pd

        path = self.d.study_log
        path.parent.mkdir(parents=True, exist_ok=True)
        with folder_lock(path.parent):  # another invocation may rewrite its own row at the same moment
            rows = pd.read_csv(path, keep_default_na=False).to_dict("records") if path.exists() else []
            if self.index is None:
                self.index = len(rows)
                rows.append(self.row)
            else:
                rows[self.index] = self.row
            atomic_write_bytes(path, csv_bytes(rows, STUDY_LOG_COLUMNS))

    def _update(self, outcome: str) -> None:
        trained = [s.key for s in self.todo if run_state(self.d, s.variant, s.seed).status == "done"]
        self.row |= {
            "runs_trained": len(trained),
            "trained": " ".join(trained),
            "wall_s": round(time.perf_counter() - self.start, 1),
            "outcome": outcome,
        }
        self._write()

    def __call__(self, event: Event) -> None:
        if self.todo and event.kind == "finished":
            self._update("running")

    def close(self, outcome: str) -> None:
        if self.todo:
            self._update(outcome)


# -- the report --------------------------------------------------------------------------------------------
def report_job(d: Design, allow_partial: bool = False, reps: int | None = None) -> Job:
    """Building the report of ``d``: ``notebooks/report.py``, executed into the report folder (its parameters are
    the build's: :func:`study.analysis.report.render_notebook` passes the same ones)."""
    return Job(
        key="report",
        notebook="report",
        parameters={
            "design": d.name,
            "results_root": str(d.results_root),
            "report_dir": str(d.report_dir),
            "allow_partial": allow_partial,
            "reps": reps,
        },
        output=d.report_dir / "report.ipynb",
        log=d.logs_dir / "report.log",
    )


def report_target(d: Design, allow_partial: bool = False, reps: int | None = None) -> freshness.Target:
    """The report of ``d`` built with these parameters, as :mod:`study.freshness` judges it."""
    return freshness.report_target(d, report_job(d, allow_partial, reps))


def report_stale_reason(d: Design, allow_partial: bool = False, reps: int | None = None) -> str:
    """Why the report must be rebuilt with these parameters ('' when it is up to date): a file of it is missing,
    it has no entry in ``<report>/report.lock.json``, it was built with other parameters (``allow_partial``,
    ``reps``), or a file it reads differs from the one it was built from (a run file, a stage output, its code or
    templates, the design, comparisons or variant files, the package locks), or its files differ from the ones its
    build wrote."""
    return freshness.stale_reason(report_target(d, allow_partial, reps))


def report_is_stale(d: Design, allow_partial: bool = False, reps: int | None = None) -> bool:
    """Whether the report must be rebuilt (:func:`report_stale_reason`), by content."""
    return bool(report_stale_reason(d, allow_partial, reps))


def readme_stale_reason(d: Design) -> str:
    """Why the README's generated blocks must be written again from REPORT.md ('' when they are up to date, and
    for every report but the repository's own, which never writes the README)."""
    target = freshness.readme_target(d)
    return "" if target is None else freshness.stale_reason(target)


def _report_builds(stack: ExitStack, d: Design, job: Job) -> list[freshness.Build]:
    """Enter the builds of the report and, for the repository's own, of the README's blocks (which the report
    build writes from the REPORT.md it wrote)."""
    built = [stack.enter_context(freshness.Build(freshness.report_target(d, job)))]
    readme = freshness.readme_target(d)
    if readme is not None:
        built.append(stack.enter_context(freshness.Build(readme, inputs_made_here=True)))
    return built


def build_report(d: Design, allow_partial: bool = False, reps: int | None = None) -> JobResult:
    """The study's last step, and the one place the pipeline builds the report.

    Calls :func:`study.analysis.report.render_notebook` (what ``python -m study report`` runs: it checks the
    runs, executes ``notebooks/report.py`` and writes the HTML rendering), logging to ``<results>/logs/report.log``;
    on success the report's lock (and the README's) records what it was built from (:mod:`study.freshness`).
    """
    from study.analysis.report import render_notebook

    job = report_job(d, allow_partial, reps)
    with ExitStack() as stack:
        built = _report_builds(stack, d, job)
        result = run_job(job, lambda: render_notebook(d, allow_partial=allow_partial, reps=reps))
        for b in built:
            b.ok = result.ok
    return result


def render_report(d: Design, allow_partial: bool = False, reps: int | None = None) -> tuple[Path, Path]:
    """What ``python -m study report`` builds: :func:`study.analysis.report.render_notebook` (raising as it does),
    recording the report's lock (and the README's) when it succeeds. Returns the notebook and the HTML."""
    from study.analysis.report import render_notebook

    with ExitStack() as stack:
        built = _report_builds(stack, d, report_job(d, allow_partial, reps))
        paths = render_notebook(d, allow_partial=allow_partial, reps=reps)
        for b in built:
            b.ok = True
    return paths


def republish_readme(d: Design) -> None:
    """Write the README's generated blocks again from the report as it is (:func:`study.analysis.report.
    publish_readme`; no rebuild), recording the README's lock."""
    from study.analysis.report import publish_readme

    target = freshness.readme_target(d)
    if target is None:
        return
    with freshness.Build(target) as b:
        publish_readme(d)
        b.ok = True


# -- whole commands ----------------------------------------------------------------------------------------
@dataclass
class StudyResult:
    """What a study (or ablation) command did."""

    states: list[RunState]
    trained: list[JobResult] = field(default_factory=list)
    notebooks: list[JobResult] = field(default_factory=list)
    report: JobResult | None = None
    wall_s: float = 0.0

    @property
    def failures(self) -> list[JobResult]:
        rep = [self.report] if self.report is not None else []
        return [r for r in [*self.trained, *self.notebooks, *rep] if not r.ok]

    @property
    def exit_code(self) -> int:
        return 1 if self.failures else 0

    def summary(self) -> str:
        ok = sum(r.ok for r in self.trained)
        rep = ", report built" if self.report is not None and self.report.ok else ""
        lines = [f"trained {ok}/{len(self.trained)} runs, {len(self.notebooks)} notebooks{rep} in {self.wall_s:.0f} s"]
        if self.failures:
            lines.append(f"{len(self.failures)} failed:")
            lines += [f"  {r.job.key}: {r.error}\n    log: {r.job.log}" for r in self.failures]
        return "\n".join(lines)


def resolve_group_size(executor: str | Executor, group: int | None) -> int:
    """Runs per group: :data:`GROUP_SIZE` by default, 1 with an executor that trains one run per task (Ray)."""
    ray = executor == "ray" or not getattr(executor, "trains_groups", True)
    if group is None:
        return 1 if ray else GROUP_SIZE
    if ray and group > 1:
        raise ConfigError(
            f"--group {group} needs the local executor: the Ray executor trains one run per task; "
            "drop --group or use --executor local"
        )
    return group


def train_logged(
    d: Design,
    states: Sequence[RunState],
    ex: Executor,
    executor: str | Executor,
    n_jobs: int,
    progress: bool,
    group_size: int,
) -> list[JobResult]:
    """:func:`train_missing` of ``states`` with this invocation's row of the study log (:class:`InvocationLog`):
    ``finished``, or ``interrupted`` when anything stops it."""
    log = InvocationLog(d, executor, n_jobs, [s for s in states if s.todo])
    try:
        trained = train_missing(d, states, ex, progress, log, group_size)
    except BaseException:
        log.close("interrupted")
        raise
    log.close("finished")
    return trained


def run_study(
    d: Design,
    jobs: int | None = None,
    executor: str | Executor = "local",
    progress: bool = True,
    report: bool = True,
    group: int | None = None,
    force: bool = False,
) -> StudyResult:
    """Train every missing or stale run of ``d``, rebuild stale ablation notebooks, then build the report.

    Runs train in groups of up to ``group`` runs per job (:func:`plan_groups`; the files are the same as
    trained alone). One failing job never stops the others. The report is skipped when a run failed (it
    would be partial). Runs with ``implementation = "sb3"`` are listed and skipped, not failed, while
    Stable-Baselines3 is not installed (:func:`needs_extra`); the report then waits for them too.

    An ablation notebook and the report are rebuilt when the contents of their inputs differ from their locks'
    (:func:`ablation_stale_reason`, :func:`report_stale_reason`; the README's blocks, when only they differ, are
    written again from REPORT.md), or all of them with ``force``; ``force`` never retrains a run.
    """
    start = time.perf_counter()
    n_jobs = jobs or default_jobs()
    group_size = resolve_group_size(executor, group)
    ex = make_executor(executor, n_jobs) if isinstance(executor, str) else executor
    states = plan(d)
    print(f"study {d.name!r} -> {d.results_root}\n{describe_plan(states)}", file=sys.stderr)
    blocked = needs_extra(d, states)  # sb3 runs without Stable-Baselines3: listed, not trained
    from study.sb3 import INSTALL

    for s in blocked:
        print(f"  {s.key}: needs the bench extra: {INSTALL}", file=sys.stderr)
    trainable = [s for s in states if s not in blocked]
    result = StudyResult(states, trained=train_logged(d, trainable, ex, executor, n_jobs, progress, group_size))
    failed_keys = {s.key for s in plan(d) if s.todo} if any(not r.ok for r in result.trained) else set()
    failed_keys |= {s.key for s in blocked}
    shown = [
        v
        for v in ablation_variants(d)
        if not any(f"{w}/seed-{s}" in failed_keys for w in (design_mod.BASE_VARIANT, v) for s in d.seeds_of(w))
    ]
    stale = stale_ablations(d, shown, force)
    for v, why in stale.items():
        print(
            f"ablation notebook {design_mod.rel_path(ablation_job(d, v).output)}: rebuilding ({why})", file=sys.stderr
        )
    if shown and not stale:
        print(f"ablation notebooks: {len(shown)} up to date (their inputs match their lock)", file=sys.stderr)
    result.notebooks = run_ablation_notebooks(d, list(stale), ex, progress, extra=missing_notebooks(d))
    if report and not failed_keys:
        from study.stages import run_stages

        run_stages(d, jobs=n_jobs)  # what the report reads besides the runs: fresh goals, rollouts, reachability
    if report and failed_keys:
        failed = any(not r.ok for r in result.trained)
        why = "runs failed" if failed else f"{len(blocked)} runs need the bench extra ({INSTALL})"
        print(f"report: skipped because {why} (fix them and rerun; finished runs are kept)", file=sys.stderr)
    elif report and (why := "forced (--force)" if force else report_stale_reason(d)):
        print(f"report: building {d.report_dir} ({why}; log: {report_job(d).log})", file=sys.stderr)
        result.report = build_report(d)
    elif report and (why := readme_stale_reason(d)):
        print(f"report: up to date; README's generated blocks: writing them again ({why})", file=sys.stderr)
        republish_readme(d)
    elif report:
        print(
            f"report: {design_mod.rel_path(d.report_dir / 'REPORT.md')} is up to date (its inputs match its lock; "
            "--force rebuilds it)",
            file=sys.stderr,
        )
    result.wall_s = time.perf_counter() - start
    return result


def run_ablation(
    d: Design,
    variant: str,
    jobs: int | None = None,
    executor: str | Executor = "local",
    progress: bool = True,
    group: int | None = None,
    force: bool = False,
) -> StudyResult:
    """Train the missing runs of ``variant`` and the base variant, then execute the variant's notebook when its
    inputs differ from its lock's (:func:`ablation_stale_reason`) or with ``force``. An invocation that trains
    gets its row in the study log, as :func:`run_study`'s do."""
    start = time.perf_counter()
    if variant == design_mod.BASE_VARIANT:
        raise ConfigError(f"{variant!r} is the base variant every ablation is compared with; name another one")
    n_jobs = jobs or default_jobs()
    group_size = resolve_group_size(executor, group)
    ex = make_executor(executor, n_jobs) if isinstance(executor, str) else executor
    variants = [design_mod.BASE_VARIANT, variant]
    states = plan(d, variants)
    print(f"ablation {variant!r} ({d.name}) -> {d.results_root}\n{describe_plan(states)}", file=sys.stderr)
    result = StudyResult(states, trained=train_logged(d, states, ex, executor, n_jobs, progress, group_size))
    if all(r.ok for r in result.trained):
        result.notebooks = run_jobs(missing_notebooks(d, variants), ex, f"{d.name}: notebooks", progress)
        out = design_mod.rel_path(ablation_job(d, variant).output)
        why = "forced (--force)" if force else ablation_stale_reason(d, variant)
        if why:
            print(f"ablation notebook {out}: building ({why})", file=sys.stderr)
            with freshness.Build(ablation_target(d, variant)) as b:  # in this process, as before
                done = run_job(ablation_job(d, variant))
                b.ok = done.ok
            result.notebooks.append(done)
        else:
            print(
                f"ablation notebook {out}: up to date (its inputs match its lock; --force rebuilds it)", file=sys.stderr
            )
    result.wall_s = time.perf_counter() - start
    return result
