"""The report's claims table and its appendix: setup, per-run tables, whole-curve and last-evaluation tables,
shipped policies, reachability, provenance and compute (Markdown strings built from the analysis tables)."""

from __future__ import annotations

import json
import math
import platform
from pathlib import Path
from typing import Any

import pandas as pd

from study import design as design_mod
from study.analysis import version, views
from study.analysis.analyze import REPORT_SEED, Results
from study.analysis.load import StageData, StudyData
from study.analysis.markdown import listing
from study.analysis.mechanism import WAITING
from study.analysis.sections import agg_ci
from study.design import BASE_VARIANT, Design
from study.runs import code_commit, package_versions


# -- claims and appendix ----------------------------------------------------------------------------------
def setup_context(data: StudyData) -> dict[str, Any]:
    """The protocol's settings as recorded in the runs' run.json (the core run of the first seed)."""
    runs = data.runs
    cfg: dict[str, Any] = {}
    if len(runs):
        first = runs[runs["variant"] == BASE_VARIANT] if (runs["variant"] == BASE_VARIANT).any() else runs
        r = first.iloc[0]
        cfg = data.config(str(r["variant"]), int(r["seed"]))
    variants = views.table(
        pd.DataFrame([{"variant": v, "description": _variant_text(data, v)} for v in data.design.variants]), "variants"
    )
    return {"cfg": cfg, "variant_table": variants}


def _variant_text(data: StudyData, v: str) -> str:
    """The variant's description from its run.json (the config it trained with), else from its variant file."""
    desc = data.config(v).get("description")
    return str(desc) if desc else data.descriptions.get(v, "(no variant file yet)")


def whole_curve_table(res: Results) -> str:
    agg = res.tables["oscillation_aggregate"]
    rows = [
        [v]
        + [
            agg_ci(agg, v, "whole", m, 2 if m == "drop_rate" else 3)
            for m in ("short_term_risk", "drop_rate", "long_term_risk", "std", "dispersion_iqr")
        ]
        for v in res.variants
    ]
    return views.render_rows(
        ["variant", "short-term risk", "drops per interval", "long-term risk", "std", "dispersion (IQR)"], rows
    )


def rollouts_context(res: Results) -> dict[str, Any] | None:
    ro = res.tables["rollouts"]
    if ro is None or ro.empty:
        return None
    table = views.table(ro, "rollouts")
    gifs = " ".join(
        f"![animation of the first test episodes of {r['variant']} seed {r['seed']}: the robot arm moving its "
        f"gripper towards the red target](figures/{r['gif']})"
        for _, r in ro.iterrows()
        if r["gif"]
    )
    return {"table": table, "gifs": gifs}


def reachability_context(res: Results, stage: StageData) -> dict[str, Any] | None:
    s = res.tables["reachability"]
    if s.empty or int(s["n_goals"].sum()) == 0:
        return None
    p = stage.reach_params or {}
    table = views.table(s, "reachability")
    return {
        "table": table,
        "n_goals": f"{int(s['n_goals'].iloc[0]):,}",
        "gain": f"{float(p.get('gain', math.nan)):g}",
        "steps": str(p.get("steps", "n/a")),
    }


REPORT_CODE = ("study", "agents", "ablations", "notebooks", "designs")
"""The folders of code that a report is built from (with the design's results folder, :func:`report_inputs`)."""


def report_inputs(design: Design) -> list[str]:
    """The repository paths a report of ``design`` reads: the code folders and the results folder (when the
    results are inside the repository)."""
    results = design_mod.rel_path(design.results_root)
    return [*REPORT_CODE, *([results] if not Path(results).is_absolute() else [])]


def inputs_commit(design: Design) -> str:
    """The last commit that changed the report's inputs (``-dirty`` when they have uncommitted changes), so that
    rebuilding the committed report at a later commit that changed nothing it reads gives the identical report."""
    return code_commit(report_inputs(design))


def provenance_context(design: Design, data: StudyData, res: Results, reps: int) -> dict[str, Any]:
    runs = data.runs
    commits = sorted(set(runs["commit"].dropna())) if len(runs) else []
    lines = [
        f"Report built from commit `{inputs_commit(design)}`, the last commit that changed what it reads "
        f"({', '.join(f'`{p}`' for p in report_inputs(design))}), with Python {platform.python_version()}; "
        f"{reps:,} bootstrap resamples, random seed {REPORT_SEED}.",
        f"Runs trained at commit(s): {', '.join(f'`{c}`' for c in commits) or 'none'}.",
    ]
    if len(runs):
        lines.append(identity_line(runs))
    if len(runs):
        pk = runs["packages"].iloc[0]
        same = bool((runs["packages"] == pk).all())
        pkg = json.loads(pk)
        lines += [
            "Packages of the runs"
            + (" (identical for every run)" if same else " (of the first run; they differ between runs, see runs.csv)")
            + ": "
            + ", ".join(f"{k} {v}" for k, v in pkg.items())
            + ".",
            f"Machines: {', '.join(sorted(set(runs['platform'].astype(str))))}; CPUs: {cpu_models(runs)}; devices: "
            f"{', '.join(sorted(set(runs['device'].astype(str))))}.",
        ]
    here = package_versions()
    lines.append(
        "Packages of the report build: "
        + ", ".join(f"{k} {here.get(k, 'n/a')}" for k in ("numpy", "pandas", "rliable", "scipy", "matplotlib"))
        + "."
    )
    table = views.table(runs, "runs") if len(runs) else ""
    missing = views.table(missing_runs_table(data), "missing_runs") if data.problems else ""
    return {
        "lines": lines,
        "table": table,
        "missing": missing,
        "compute": compute_context(res),
        "version": version_context(design, res),
    }


def version_context(design: Design, res: Results) -> dict[str, Any] | None:
    """The paragraph and per-variant table of what the training-code version changes (None when no check of
    :data:`study.analysis.version.CHECKS` was measured)."""
    t = res.tables.get("version_check")
    if t is None or t.empty:
        return None
    lines = []
    for check, c in version.counts(t).items():
        what = version.CHECKS[check][0]
        lines.append(
            f"`{check}`, {what}: {c['equal']} of {c['variants']} variants equal in every compared value "
            f"(retrained by code version {', '.join(c['versions'])} on {', '.join(c['cpus'])}, "
            f"{' and '.join('pin on' if p == 'True' else 'pin off' for p in c['pinned'])})."
        )
    cols = [views.Col("variant", lambda r: f"`{r['variant']}`")]
    cols += [views.Col(f"`{k}`: {what}", k) for k, (what, _) in version.CHECKS.items()]
    table = views.render(version.summary(t), cols)
    return {"lines": lines, "table": table, "previous": design.previous_report}


def cpu_models(runs: pd.DataFrame) -> str:
    """The CPU models the runs were trained on, each with its run count (``not recorded`` for runs without one)."""
    models = runs["cpu_model"].fillna("").astype(str).replace("", "not recorded") if "cpu_model" in runs else None
    if models is None or models.empty:
        return "not recorded"
    counts = models.value_counts()
    return ", ".join(f"{m} ({n} run{'s' if n != 1 else ''})" for m, n in sorted(counts.items()))


def missing_runs_table(data: StudyData) -> pd.DataFrame:
    """The runs of the design that are not in the report (missing or rejected), and why."""
    return pd.DataFrame(
        [
            {"variant": p.variant, "seed": p.seed, "status": p.status, "reasons": "; ".join(p.reasons)}
            for p in data.problems
        ],
        columns=["variant", "seed", "status", "reasons"],
    )


def identity_counts(runs: pd.DataFrame) -> list[tuple[str, int]]:
    """``(training identity, runs carrying it)``, most runs first; runs written before the identity existed
    count as ``unknown``."""
    ids = runs["training_identity"].fillna("unknown").astype(str) if len(runs) else pd.Series([], dtype=str)
    counts = ids.value_counts()
    return sorted(((str(k), int(n)) for k, n in counts.items()), key=lambda kn: (-kn[1], kn[0]))


def identity_line(runs: pd.DataFrame) -> str:
    """How many runs carry each training-code identity (the hash of the code and locked packages a run was
    trained with: :func:`study.runs.training_identity`)."""
    counts = identity_counts(runs)
    listed = ", ".join(f"`{k}` ({n} run{'s' if n != 1 else ''})" for k, n in counts)
    if len(counts) == 1:
        return f"Training-code identity: {listed}, the same for every run."
    return (
        f"Training-code identities: {listed}. The runs were trained by {len(counts)} different versions of the "
        "training code or the locked packages; compare them with that in mind."
    )


def compute_context(res: Results) -> dict[str, Any] | None:
    """The numbers of the compute paragraph, formatted, from the compute table (None without it): the runs'
    wall time, the floor (None without a floor measurement), the implementation pairs and the logged
    invocations (None without a study log)."""
    c = res.tables.get("compute")
    if c is None or not len(c):
        return None
    q = dict(zip(c["quantity"], c["value"], strict=True))
    if int(q.get("runs_finished", 0)) == 0:
        return None
    floor = None
    if "floor_run_s" in q:
        floor = {
            "env_ms": f"{float(q['floor_env_step_s']) * 1e3:.3f}",
            "update_ms": f"{float(q['floor_update_s']) * 1e3:.3f}",
            "run_min": f"{float(q['floor_run_s']) / 60:.1f}",
            "vs_floor": f"{float(q.get('run_time_vs_floor', float('nan'))):.2f}",
            "study_h": f"{float(q['study_floor_s']) / 3600:.2f}",
            "machine": q["floor_machine"],
        }
    pairs = [k.removeprefix("core_s_").split("_vs_") for k in q if k.startswith("core_s_") and "_vs_" in k]
    invocations = None
    if "invocations" in q:
        invocations = {
            "n": q["invocations"],
            "jobs": q["invocations_jobs"],
            "wall_h": f"{float(q['invocations_wall_s']) / 3600:.2f}",
            "runs": q["invocations_runs_trained"],
            "vs_floor": f"{float(q['invocations_vs_floor']):.2f}" if "invocations_vs_floor" in q else "",
        }
    return {
        "runs": q["runs_finished"],
        "wall_h": f"{float(q['run_wall_s_sum']) / 3600:.1f}",
        "longest_min": f"{float(q['run_wall_s_max']) / 60:.0f}",
        "floor": floor,
        "pairs": [
            {
                "ours": ours,
                "other": other,
                "ours_min": f"{float(q[f'core_s_{ours}']) / 60:.1f}",
                "other_min": f"{float(q[f'core_s_{other}']) / 60:.1f}",
                "ratio": f"{float(q[f'core_s_{ours}_vs_{other}']):.2f}",
            }
            for ours, other in pairs
        ],
        "invocations": invocations,
    }


def missing_groups(data: StudyData) -> list[str]:
    """The runs of the design that are not in the report, grouped by variant and status, in design order: first
    ``every seed of core, per (2 variants, missing)`` for the variants with no run folder at all, then
    ``fixed_alpha seeds 10, 42 (missing)`` or ``per seed 3 (rejected)`` for the others."""
    groups: dict[tuple[str, str], list[int]] = {}
    for p in data.problems:
        groups.setdefault((p.variant, p.status), []).append(p.seed)
    whole, out = [], []
    for (v, status), seeds in groups.items():
        if status == "missing" and len(seeds) > 1 and sorted(seeds) == sorted(data.design.seeds_of(v)):
            whole.append(v)
        else:
            out.append(f"{v} seed{'s' if len(seeds) > 1 else ''} {', '.join(map(str, seeds))} ({status})")
    if whole:
        out.insert(
            0, f"every seed of {', '.join(whole)} ({len(whole)} variant{'s' if len(whole) > 1 else ''}, missing)"
        )
    return out


def waiting_verdicts(data: StudyData, tables: dict[str, pd.DataFrame]) -> list[str]:
    """What the report cannot decide yet because runs of the design are missing: the primary contrasts, each
    hypothesis's comparisons (untested, or tested on fewer runs than the design has), the mechanism accounts, the
    factorials and the claims on core's runs. One phrase per group; empty when no run is missing."""
    short = {p.variant for p in data.problems}
    if not short:
        return []
    out = []
    d = data.design
    if d.primary is not None:
        pairs = [f"`{v}` vs `{b}`" for v, b in d.primary.contrasts if {v, b} & short]
        if pairs or (d.primary.interaction and any(v in short for c in d.primary.contrasts for v in c)):
            names = [f"`{v}` vs `{b}`" for v, b in d.primary.contrasts]
            extra = " and their interaction" if d.primary.interaction else ""
            out.append(f"the primary contrasts ({', '.join(names)}{extra})")
    comp = tables.get("comparisons")
    if comp is not None and len(comp):
        prim = comp[comp["primary"].astype(bool)]
        by: dict[str, list[str]] = {}
        for _, r in prim.iterrows():
            if {r["variant"], r["baseline"]} & short:
                state = "untested" if r["status"] != "tested" else "provisional"
                by.setdefault(str(r["hypothesis"]), []).append(state)
        for h, states in by.items():
            n_untested = states.count("untested")
            what = []
            if n_untested:
                what.append(f"{n_untested} untested")
            if len(states) - n_untested:
                what.append(f"{len(states) - n_untested} on part of their runs")
            out.append(f"{h} ({len(states)} comparison{'s' if len(states) > 1 else ''}: {', '.join(what)})")
    acc = tables.get("mechanism_accounts")
    if acc is not None and len(acc):
        waiting = [
            a for a in dict.fromkeys(acc["account"]) if (acc.loc[acc["account"] == a, "verdict"] == WAITING).any()
        ]
        if waiting:
            out.append(f"the mechanism accounts {', '.join(waiting)}")
    fac = tables.get("factorial")
    if fac is not None and len(fac):
        names = [
            f for f in dict.fromkeys(fac["factorial"]) if (fac.loc[fac["factorial"] == f, "status"] != "tested").any()
        ]
        if names:
            out.append(f"the factorials {', '.join(names)}")
    if BASE_VARIANT in short:
        out.append(f"the paper's claims measured on `{BASE_VARIANT}`'s runs")
    return out


def partial_banner(data: StudyData, tables: dict[str, pd.DataFrame] | None = None) -> str:
    """The PARTIAL notice at the top of the report ('' when every run of the design is in it): its first line
    says how many of the design's runs are in the report and lists the others by variant; then where the previous
    study's report is (the design's ``previous_report``) and which verdicts wait for runs (:func:`waiting_verdicts`)."""
    if not data.partial:
        return ""
    d = data.design
    n_all = len(d.runs())
    lines = [
        f"**PARTIAL REPORT: {n_all - len(data.problems)} of the {n_all} runs of the design are in it; "
        f"missing or rejected: {'; '.join(missing_groups(data))}.** "
        "Reasons are in the appendix (Provenance) and `data/missing_runs.csv`."
    ]
    if d.previous_report:
        lines.append(
            f"- The previous study's report, built from the runs of an older training-code version, is at commit "
            f"`{d.previous_report}`: `git show {d.previous_report}:report/REPORT.md`."
        )
    waiting = waiting_verdicts(data, tables or {})
    if waiting:
        lines.append(f"- Waiting for runs: {'; '.join(waiting)}.")
    return lines[0] + ("\n\n" + "\n".join(lines[1:]) if len(lines) > 1 else "")


def seeds_text(design: Design) -> str:
    """The design's seeds, and the extra seeds of the variants that have them: ``3, 10; also 11, 23 for `core`
    and `wide_collect```."""
    groups: dict[tuple[int, ...], list[str]] = {}
    for v, more in design.extra_seeds.items():
        groups.setdefault(tuple(more), []).append(f"`{v}`")
    text = ", ".join(map(str, design.seeds))
    for more, vs in groups.items():
        text += f"; also {', '.join(map(str, more))} for {listing(vs)}"
    return text


def progress_table(data: StudyData) -> str:
    """Per variant of the design: its runs in the report, the design's runs of it and the seeds not in the report
    (the summary's table while no variant has a usable run)."""
    missing: dict[str, list[int]] = {}
    for p in data.problems:
        missing.setdefault(p.variant, []).append(p.seed)
    rows = []
    for v in data.design.variants:
        n = len(data.design.seeds_of(v))
        gone = missing.get(v, [])
        rows.append([f"`{v}`", str(n - len(gone)), str(n), ", ".join(map(str, gone)) or "none"])
    return views.render_rows(["variant", "runs in the report", "runs of the design", "seeds missing or rejected"], rows)
