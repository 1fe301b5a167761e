"""The study's compute: measured wall times of the runs and of the study invocations against the floor.

The floor of one run is what its arithmetic costs on this machine with nothing else in the way: its
environment steps (training and evaluation) times the physics floor (``mujoco.mj_step`` with the env's
substeps) plus its gradient updates times the update's matmul floor, both measured by
``bench/bench.py --floor`` into ``<results>/bench_floor.json``. The study floor divides the design's total by
the cores. Measured: every finished run's core time (run.json ``wall_s``, one run per core; a run trained in a
group of ``n`` runs sharing one core counts ``wall_s / n``) and every study invocation of
``<results>/study_log.csv`` (written by :func:`study.schedule.run_study` and :func:`study.schedule.run_ablation`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import pandas as pd

from study.analysis.load import StudyData
from study.analysis.tablespec import columns
from study.design import BASE_VARIANT

COLUMNS = columns("compute")


def run_steps(cfg: Any) -> tuple[int, int]:
    """(environment steps, gradient updates) of one complete run: training + every evaluation's episodes."""
    steps = cfg.episodes * cfg.max_episode_steps + cfg.n_evaluations * cfg.eval_episodes * cfg.max_episode_steps
    return steps, cfg.total_updates


def run_floor_s(cfg: Any, env_step_s: float, update_s: float) -> float:
    """Seconds one run of ``cfg`` needs at the physics floor per step and the matmul floor per update."""
    steps, updates = run_steps(cfg)
    return steps * env_step_s + updates * update_s


def current_invocations(log: pd.DataFrame, runs: pd.DataFrame) -> pd.DataFrame:
    """The log's invocations that trained at the training-code version of ``runs`` (all of one version; none when
    the runs carry several or the log predates its ``code_version`` column)."""
    versions = set(pd.to_numeric(runs["code_version"], errors="coerce").dropna()) if len(runs) else set()
    if len(log) == 0 or "code_version" not in log or len(versions) != 1:
        return log.iloc[0:0]
    return log[pd.to_numeric(log["code_version"], errors="coerce") == versions.pop()].reset_index(drop=True)


@dataclass(frozen=True)
class _Steps:
    """What :func:`run_steps` reads of a run config."""

    episodes: int
    max_episode_steps: int
    n_evaluations: int
    eval_episodes: int
    total_updates: int


def variant_configs(data: StudyData) -> dict[str, dict[str, Any]]:
    """Per variant with a finished run, the resolved config of its first run (numeric seed order), as loaded."""
    return {v: data.config(v) for v in dict.fromkeys(data.runs["variant"])} if len(data.runs) else {}


def run_configs(data: StudyData) -> dict[str, _Steps]:
    """Per variant with a finished run, the step counts of its config (that run's run.json, as loaded)."""
    out: dict[str, _Steps] = {}
    for v, c in variant_configs(data).items():
        episodes, interval = int(c["episodes"]), int(c["eval_interval"])
        out[v] = _Steps(
            episodes=episodes,
            max_episode_steps=int(c["max_episode_steps"]),
            n_evaluations=episodes // interval + 1,
            eval_episodes=int(c["eval_episodes"]),
            total_updates=episodes * int(c["updates_per_episode"]),
        )
    return out


IGNORED_IN_PAIRING = ("variant", "seed", "description", "implementation", "checkpoint_every", "device")
"""Config keys two variants may differ in and still be the same protocol in two implementations."""


def implementation_pairs(data: StudyData) -> list[tuple[str, str]]:
    """``(sb3 variant, our variant)`` with finished runs whose configs (run.json) differ only in
    :data:`IGNORED_IN_PAIRING`: the same protocol trained by Stable-Baselines3 and by this project's code."""
    configs = variant_configs(data)

    def core_of(c: dict[str, Any]) -> dict[str, Any]:
        return {k: val for k, val in c.items() if k not in IGNORED_IN_PAIRING}

    return [
        (v, o)
        for v, c in configs.items()
        if c.get("implementation") == "sb3"
        for o, oc in configs.items()
        if oc.get("implementation", "ours") == "ours" and core_of(oc) == core_of(c)
    ]


def compute_table(data: StudyData) -> pd.DataFrame:
    """The rows of ``compute.csv`` for the design of ``data``, its finished runs, the loaded floors and study log."""
    design, runs, floor = data.design, data.runs, data.floor
    log = current_invocations(data.log, runs)
    rows: list[dict[str, Any]] = []

    def add(quantity: str, value: Any, unit: str, how: str) -> None:
        if isinstance(value, float):
            value = format(value, ".6g")  # the column mixes numbers and text: format numbers like the other CSVs
        rows.append({"quantity": quantity, "value": value, "unit": unit, "how": how})

    walls = pd.to_numeric(runs["wall_s"], errors="coerce") if len(runs) else pd.Series(dtype=float)
    longest = float(walls.max()) if len(walls) else float("nan")
    if len(runs) and "group_size" in runs:
        walls = walls / pd.to_numeric(runs["group_size"], errors="coerce").fillna(1).clip(lower=1)
    add("runs_in_design", len(design.runs()), "runs", "variants x seeds of the design")
    add("runs_finished", int(walls.notna().sum()), "runs", "finished runs with a recorded wall time")
    add(
        "run_wall_s_sum",
        float(walls.sum()),
        "s",
        "sum of run.json wall_s over finished runs (one run per core; a run of a group of n: wall_s / n)",
    )
    add(
        "run_wall_s_max",
        longest,
        "s",
        "the longest run (a lower bound of any study time)",
    )
    for sb3_variant, ours in implementation_pairs(data):
        ours_s = float(walls[runs["variant"] == ours].mean())
        sb3_s = float(walls[runs["variant"] == sb3_variant].mean())
        sizes = sorted(set(runs.loc[runs["variant"] == ours, "group_size"])) if "group_size" in runs else [1]
        add(f"core_s_{ours}", ours_s, "s", f"mean core time of a {ours} run (in groups of {sizes}: its share)")
        add(f"core_s_{sb3_variant}", sb3_s, "s", f"mean core time of a {sb3_variant} run (alone)")
        add(
            f"core_s_{ours}_vs_{sb3_variant}",
            ours_s / sb3_s,
            "x",
            "the same protocol in this project's code and in Stable-Baselines3, both trained by the study's jobs",
        )
    if floor is not None:
        cfgs = run_configs(data)
        env_s, upd_s, cores = float(floor["env_step_floor_s"]), float(floor["update_floor_s"]), int(floor["cores"])
        per_run = {v: run_floor_s(c, env_s, upd_s) for v, c in cfgs.items()}
        add("floor_env_step_s", env_s, "s", "mujoco.mj_step with the env's substeps (bench/bench.py --floor)")
        add("floor_update_s", upd_s, "s", "the SAC update's matmuls at batch 64, timed alone (bench/bench.py --floor)")
        add("floor_machine", floor.get("machine", ""), "-", "where the floors were measured")
        slowest = max(per_run.values(), default=float("nan"))
        add("floor_run_s", slowest, "s", "steps x env floor + updates x update floor")
        finished = [per_run[v] for v, w in zip(runs["variant"], walls, strict=True) if v in per_run and w == w]
        if finished:
            ratio = float(walls.dropna().sum()) / sum(finished)
            add("run_time_vs_floor", ratio, "x", "run_wall_s_sum / the floor of the same runs")
        base = per_run.get(BASE_VARIANT, slowest)
        study_floor = sum(per_run.get(v, base) for v, _ in design.runs()) / cores
        add(
            "study_floor_s",
            study_floor,
            "s",
            f"floor of every run of the design / {cores} cores (a variant without a finished run at core's steps)",
        )
        add(
            "study_wall_s_at_cores",
            float(walls.sum()) / cores * len(design.runs()) / max(1, int(walls.notna().sum())),
            "s",
            f"run_wall_s_sum / {cores} cores, scaled to every run of the design (perfect packing)",
        )
    if len(log):
        trained = int(log["runs_trained"].sum())
        add(
            "invocations",
            len(log),
            "-",
            "study invocations that had runs to train at the runs' training-code version (study_log.csv)",
        )
        add("invocations_wall_s", float(log["wall_s"].sum()), "s", "their summed wall time")
        add("invocations_jobs", " ".join(str(j) for j in sorted(set(log["jobs"]))), "jobs", "parallel jobs used")
        add("invocations_runs_trained", trained, "runs", "runs they finished")
        keys = " ".join(log["trained"].fillna("").astype(str)).split()
        fl = sum(per_run.get(k.split("/")[0], 0.0) for k in keys) if floor is not None else 0.0
        if fl > 0:
            jobs = int(log["jobs"].max())
            add(
                "invocations_vs_floor",
                float(log["wall_s"].sum()) / (fl / jobs),
                "x",
                f"invocations_wall_s / (floor of the runs they finished / {jobs} jobs); a lower bound: a stopped "
                "invocation's row ends at its last finished run, so its work on runs it left at a checkpoint is "
                "not counted (those runs count in full in the invocation that finished them)",
            )
    return pd.DataFrame(rows, columns=list(COLUMNS))
