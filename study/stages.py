"""Pipeline stages between training and the report: everything the report needs that takes the simulator or a
policy, written under the design's results root so that the report reads files only.

- **fresh goals** (``<results>/fresh_goals.csv``): every finished run's final actor evaluated on
  ``FRESH_FACTOR x eval_episodes`` goals it has never been evaluated on (1,000 for the full design), one row per
  run. The run's own 100 fixed test goals are one sample of the goal distribution; the fresh ones measure how
  well that sample stands for it.
- **rollouts** (``<results>/rollouts/``): the shipped policies of :data:`ROLLOUT_VARIANTS` played on their test
  goals, a GIF of the first episodes each (``rollout_<variant>.gif``), stills of the first episode
  (``stills_<variant>.npz``) and ``rollouts.csv``.
- **reachability** (``<results>/reachability.csv`` and ``reachability.json``): claim 6's scripted controller on
  sampled goals, on the stock env and with the paper's initial slide, each on FetchReach-v4 and on v4 with v3's
  reset rebuilt (:func:`v3_reset_env`: gymnasium-robotics 1.4 no longer builds FetchReach-v3).

Each stage is incremental like the runs: an entry is kept while the run it was computed from is unchanged
(the same config hash and training-code version in its run.json, and the same stage parameters), and only
missing or stale entries are computed. A stage never trains: it reads finished, up-to-date run folders only.
This module imports the simulator, torch and the config (which imports the agents) only inside the functions that
need them, so that the report can read its paths and columns without them.
"""

from __future__ import annotations

import json
import math
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from study import design as design_mod
from study.design import BASE_VARIANT, Design
from study.runs import RunFolder, atomic_write_bytes, atomic_write_text, csv_bytes

STAGES = ("manifest", "fresh_goals", "rollouts", "reachability")

# -- paths ------------------------------------------------------------------------------------------------


def fresh_goals_path(d: Design) -> Path:
    """``<results>/fresh_goals.csv``: one row per run, its final actor on fresh goals."""
    return d.results_root / "fresh_goals.csv"


def rollouts_dir(d: Design) -> Path:
    """``<results>/rollouts/``: GIFs, stills and ``rollouts.csv`` of the shipped policies shown in the report."""
    return d.results_root / "rollouts"


def reachability_path(d: Design) -> Path:
    """``<results>/reachability.csv``: one row per (env configuration, sampled goal)."""
    return d.results_root / "reachability.csv"


def manifest_path(d: Design) -> Path:
    """``<results>/manifest.csv``: every run of the design, whether the report may use it, and why not."""
    return d.results_root / "manifest.csv"


def stage_outputs(d: Design) -> list[Path]:
    """The files the report reads from the stages (for make-style staleness of the report)."""
    return [manifest_path(d), fresh_goals_path(d), rollouts_dir(d) / "rollouts.csv", reachability_path(d)]


# -- which runs ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RunKey:
    """A finished, up-to-date run of a design and what its stage entries are keyed by."""

    variant: str
    seed: int
    config_hash: str
    code_version: int
    folder: RunFolder


def finished_runs(d: Design, variants: Sequence[str] | None = None) -> list[RunKey]:
    """The runs of ``d`` (of ``variants`` only, when given) that are complete and up to date, in design order."""
    from study.config import TRAINING_CODE_VERSION, ConfigError, load_config

    out = []
    for v, s in d.runs():
        if variants is not None and v not in variants:
            continue
        try:
            cfg = load_config(v, s, design_overrides=d.overrides)
        except ConfigError:
            continue
        folder = RunFolder(d.run_dir(v, s))
        if folder.is_up_to_date(cfg.config_hash(), TRAINING_CODE_VERSION):
            out.append(RunKey(v, s, cfg.config_hash(), TRAINING_CODE_VERSION, folder))
    return out


def _key(row: dict[str, Any] | pd.Series) -> tuple:
    return (str(row["variant"]), int(row["seed"]), str(row["config_hash"]), int(row["code_version"]))


def _run_key(run: RunKey) -> tuple:
    return (run.variant, run.seed, run.config_hash, run.code_version)


def current_rows(table: pd.DataFrame, runs: Sequence[RunKey]) -> pd.DataFrame:
    """The rows of a stage table that belong to ``runs`` as they are now (same config hash and code version)."""
    if table.empty:
        return table
    want = {_run_key(r) for r in runs}
    keep = [_key(r) in want for _, r in table.iterrows()]
    return table[keep].reset_index(drop=True)


def _read(path: Path, columns: Sequence[str]) -> pd.DataFrame:
    if path.exists():
        df = pd.read_csv(path)
        if list(df.columns) == list(columns):
            return df
    return pd.DataFrame(columns=list(columns))


Log = Callable[[str], None]


def _stderr(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


# -- the manifest: which runs the report may use --------------------------------------------------------------
MANIFEST_COLUMNS = (
    "variant",
    "seed",
    "status",
    "reasons",
    "config_hash",
    "n_evaluations",
    "code_version",
    "variant_sha",
    "overrides_sha",
    "run_json_sha",
    "evals_sha",
    "train_sha",
)
"""``status``: 'usable', 'missing' (no run.json) or 'rejected'; ``reasons``: the problems, '; '-joined; the
expected config hash and evaluations of the run; and the SHA-256 (16 hex) of every file the verdict rests on:
the variant file, the design's overrides, the run's run.json, evals.csv and train.csv."""


def file_sha(path: Path) -> str:
    """SHA-256 of a file's bytes, 16 hex digits; '' when it does not exist."""
    import hashlib

    return hashlib.sha256(path.read_bytes()).hexdigest()[:16] if path.exists() else ""


def overrides_sha(d: Design) -> str:
    """SHA-256 (16 hex) of the design's config overrides."""
    import hashlib

    return hashlib.sha256(json.dumps(d.overrides, sort_keys=True).encode()).hexdigest()[:16]


def manifest_keys(d: Design, variant: str, seed: int) -> dict[str, str]:
    """The file hashes a manifest row of ``(variant, seed)`` was computed from (torch-free: files only)."""
    folder = RunFolder(d.run_dir(variant, seed))
    return {
        "variant_sha": file_sha(design_mod.variant_file(variant)),
        "overrides_sha": overrides_sha(d),
        "run_json_sha": file_sha(folder.run_json),
        "evals_sha": file_sha(folder.evals_csv),
        "train_sha": file_sha(folder.train_csv),
    }


def manifest_row(d: Design, variant: str, seed: int) -> dict[str, Any]:
    """Validate one run of ``d`` (``study.runs.validate_run`` against the design's config): a manifest row."""
    from study.config import TRAINING_CODE_VERSION, ConfigError, load_config
    from study.runs import validate_run

    folder = RunFolder(d.run_dir(variant, seed))
    reasons: list[str] = []
    cfg_hash, n_eval = "", 0
    try:
        cfg = load_config(variant, seed, design_overrides=d.overrides)
        cfg_hash, n_eval = cfg.config_hash(), cfg.n_evaluations
    except ConfigError as e:
        reasons.append(f"the design's config cannot be resolved: {e}")
    if not folder.path.is_dir():
        reasons.append(f"no run folder at {design_mod.rel_path(folder.path)}")
    else:
        meta = folder.read_meta()
        if meta is None:
            reasons.append("run.json is missing or not valid JSON")
        else:
            for key, want in (("variant", variant), ("seed", seed)):
                if meta.get(key) != want:
                    reasons.append(f"run.json {key} is {meta.get(key)!r}, expected {want!r}")
            reasons += validate_run(folder.path, cfg_hash or None, n_eval or None)
    status = "usable" if not reasons else ("missing" if not folder.run_json.exists() else "rejected")
    return {
        "variant": variant,
        "seed": seed,
        "status": status,
        "reasons": "; ".join(reasons),
        "config_hash": cfg_hash,
        "n_evaluations": n_eval,
        "code_version": TRAINING_CODE_VERSION,
        **manifest_keys(d, variant, seed),
    }


def run_manifest(d: Design, log: Log = _stderr) -> pd.DataFrame:
    """Validate every run of ``d`` into ``manifest.csv`` (a second or two: always recomputed)."""
    rows = [manifest_row(d, v, s) for v, s in d.runs()]
    path = manifest_path(d)
    path.parent.mkdir(parents=True, exist_ok=True)
    content = csv_bytes(rows, MANIFEST_COLUMNS)
    if not path.exists() or path.read_bytes() != content:  # an up-to-date study writes nothing
        atomic_write_bytes(path, content)
    usable = sum(r["status"] == "usable" for r in rows)
    log(f"manifest: {usable} of {len(rows)} runs usable")
    return pd.DataFrame(rows, columns=list(MANIFEST_COLUMNS))


# -- fresh goals --------------------------------------------------------------------------------------------
FRESH_FACTOR = 10
"""Fresh goals per run: ten times the run's test goals (1,000 for 100)."""
FRESH_TAG = 0xF2E5
"""Mixed into the run seed for the fresh goals' reset seeds (the fixed test goals use another tag)."""
FRESH_COLUMNS = (
    "variant",
    "seed",
    "config_hash",
    "code_version",
    "fresh_episodes",
    "fresh_successes",
    "fresh_success_rate",
    "fresh_mean_final_distance",
)


def fresh_seeds(run_seed: int, n: int) -> list[int]:
    """Reset seeds of ``n`` fresh goals of a run, disjoint from its fixed test goals' seeds."""
    from study import envs

    seeds = [int(s) for s in np.random.SeedSequence([run_seed, FRESH_TAG]).generate_state(n)]
    taken = set(envs.test_seeds(run_seed, n))
    return [s for s in seeds if s not in taken]


def fresh_goal_row(run: RunKey, factor: int = FRESH_FACTOR) -> dict[str, Any]:
    """Evaluate one run's final actor on ``factor x eval_episodes`` fresh goals: a row of ``fresh_goals.csv``."""
    from study.play import play

    meta = run.folder.read_meta() or {}
    n = factor * int(meta["config"]["eval_episodes"])
    res = play(run.folder, seeds=fresh_seeds(run.seed, n))
    return {
        "variant": run.variant,
        "seed": run.seed,
        "config_hash": run.config_hash,
        "code_version": run.code_version,
        "fresh_episodes": len(res.seeds),
        "fresh_successes": int(res.successes.sum()),
        "fresh_success_rate": float(res.success_rate),
        "fresh_mean_final_distance": float(res.final_distances.mean()),
    }


def _write_rows(path: Path, rows: dict[tuple[str, int], dict[str, Any]], d: Design, columns: Sequence[str]) -> None:
    """Write ``rows`` (keyed by (variant, seed)) in design order, other runs after them."""
    order = {k: i for i, k in enumerate(d.runs())}
    ordered = sorted(rows, key=lambda k: (order.get(k, len(order)), k))
    content = csv_bytes([rows[k] for k in ordered], tuple(columns))
    if not path.exists() or path.read_bytes() != content:  # an up-to-date stage writes nothing
        atomic_write_bytes(path, content)


def run_fresh_goals(d: Design, factor: int = FRESH_FACTOR, log: Log = _stderr, jobs: int = 1) -> pd.DataFrame:
    """Compute the missing or stale rows of ``fresh_goals.csv`` (rewritten after every run, so that a stopped
    stage keeps what it finished); returns the rows of the design's finished runs.

    ``jobs`` > 1 evaluates that many runs at a time, each in its own process (a row depends on its run alone, so
    the table is the same).
    """
    path = fresh_goals_path(d)
    runs = [r for r in finished_runs(d) if r.folder.actor_file.exists()]
    rows = {(str(r["variant"]), int(r["seed"])): r.to_dict() for _, r in _read(path, FRESH_COLUMNS).iterrows()}
    todo = [r for r in runs if (r.variant, r.seed) not in rows or _key(rows[(r.variant, r.seed)]) != _run_key(r)]
    done = 0

    def finished(run: RunKey, row: dict[str, Any] | None, error: Exception | None, seconds: float) -> None:
        nonlocal done
        done += 1
        if error is not None:  # a policy this code cannot play: the report says it is not measured
            log(
                f"fresh goals {done}/{len(todo)}: {run.variant} seed {run.seed} failed: {type(error).__name__}: {error}"
            )
            return
        rows[(run.variant, run.seed)] = row
        _write_rows(path, rows, d, FRESH_COLUMNS)
        log(
            f"fresh goals {done}/{len(todo)}: {run.variant} seed {run.seed}: {row['fresh_success_rate']:.3f} on "
            f"{row['fresh_episodes']} goals ({seconds:.0f} s)"
        )

    if jobs > 1 and len(todo) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor, as_completed

        ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: no forked torch or simulator state
        t0 = time.perf_counter()
        with ProcessPoolExecutor(max_workers=min(jobs, len(todo)), mp_context=ctx) as pool:
            futures = {pool.submit(fresh_goal_row, run, factor): run for run in todo}
            for fut in as_completed(futures):
                err = fut.exception()
                finished(futures[fut], None if err else fut.result(), err, time.perf_counter() - t0)
    else:
        for run in todo:
            t0 = time.perf_counter()
            try:
                row, err = fresh_goal_row(run, factor), None
            except Exception as e:
                row, err = None, e
            finished(run, row, err, time.perf_counter() - t0)
    return current_rows(_read(path, FRESH_COLUMNS), runs)


# -- rollouts -----------------------------------------------------------------------------------------------
ROLLOUT_VARIANTS = (BASE_VARIANT, "no_her")
"""The shipped policies the report shows: the paper's agent reaching targets, and the ablation that fails."""
N_STILLS = 6
"""Stills of the first test episode kept per policy (evenly spaced from the reset to the final step)."""
ROLLOUT_COLUMNS = (
    "variant",
    "seed",
    "config_hash",
    "code_version",
    "render",
    "test_episodes",
    "success_rate",
    "last_eval_episode",
    "last_eval_success_rate",
    "reproduced",
    "mean_final_distance",
    "shown_episodes",
    "shown_successes",
    "gif",
    "stills",
    "render_error",
)


def rollout_seed(d: Design) -> int:
    """The seed whose policies are shown: the design's ``rollout_seed`` when it is one of its seeds."""
    return d.rollout_seed if d.rollout_seed in d.seeds else d.seeds[0]


def _render_key(d: Design) -> str:
    return f"{d.rollout_episodes} episodes, every {d.rollout_stride} steps, {d.rollout_size} px"


def rollout_row(d: Design, run: RunKey, out: Path) -> dict[str, Any]:
    """Play one shipped policy on its test goals and render its first episodes into ``out``; a row of
    ``rollouts.csv``. Without offscreen OpenGL the success rate is still measured and the error kept."""
    from study.play import play, write_gif

    last = pd.read_csv(run.folder.evals_csv).iloc[-1]
    error = ""
    try:
        r = play(run.folder, render_episodes=d.rollout_episodes, stride=d.rollout_stride, size=d.rollout_size)
        write_gif(r, out / f"rollout_{run.variant}.gif")
    except Exception as e:  # no OpenGL: measure without frames, say why
        error = f"{type(e).__name__}: {e}".splitlines()[0]
        r = play(run.folder)
    k = 0 if r.frames is None else r.frames.shape[0]
    stills = ""
    if k:
        picks = np.unique(np.linspace(0, r.frames.shape[1] - 1, N_STILLS).round().astype(int))
        stills = f"stills_{run.variant}.npz"
        buf = out / stills
        np.savez_compressed(
            buf,
            frames=r.frames[0, picks],
            steps=np.asarray(r.frame_steps)[picks],
            success=np.asarray(bool(r.successes[0])),
        )
    return {
        "variant": run.variant,
        "seed": run.seed,
        "config_hash": run.config_hash,
        "code_version": run.code_version,
        "render": _render_key(d),
        "test_episodes": len(r.seeds),
        "success_rate": float(r.success_rate),
        "last_eval_episode": int(last["episode"]),
        "last_eval_success_rate": float(last["success_rate"]),
        "reproduced": bool(r.success_rate == float(last["success_rate"])),
        "mean_final_distance": float(r.final_distances.mean()),
        "shown_episodes": k,
        "shown_successes": int(r.successes[:k].sum()),
        "gif": f"rollout_{run.variant}.gif" if k else "",
        "stills": stills,
        "render_error": error,
    }


def run_rollouts(d: Design, log: Log = _stderr) -> pd.DataFrame:
    """Compute the missing or stale rows of ``rollouts/rollouts.csv`` (with their GIFs and stills)."""
    out = rollouts_dir(d)
    path = out / "rollouts.csv"
    seed = rollout_seed(d)
    runs = [
        r
        for r in finished_runs(d, [v for v in ROLLOUT_VARIANTS if v in d.variants])
        if r.seed == seed and r.folder.actor_file.exists()
    ]
    key = _render_key(d)
    rows = {(str(r["variant"]), int(r["seed"])): r.to_dict() for _, r in _read(path, ROLLOUT_COLUMNS).iterrows()}
    rows = {k: r for k, r in rows.items() if k[0] in ROLLOUT_VARIANTS and k[1] == seed}
    todo = [
        r
        for r in runs
        if (r.variant, r.seed) not in rows
        or _key(rows[(r.variant, r.seed)]) != _run_key(r)
        or rows[(r.variant, r.seed)]["render"] != key
    ]
    for run in todo:
        out.mkdir(parents=True, exist_ok=True)
        t0 = time.perf_counter()
        rows[(run.variant, run.seed)] = rollout_row(d, run, out)
        _write_rows(path, rows, d, ROLLOUT_COLUMNS)
        log(f"rollouts: {run.variant} seed {run.seed} ({time.perf_counter() - t0:.0f} s)")
    return current_rows(_read(path, ROLLOUT_COLUMNS), runs)


# -- reachability -------------------------------------------------------------------------------------------
GAIN = 10.0
"""The scripted controller: ``a = clip(GAIN * (goal - gripper), -1, 1)`` on the three position actions."""
N_GOALS = 1000
STEPS = 100
SEED = 2024
CONFIGS = ("stock", "paper_slide", "v3_reset", "v3_reset_paper_slide")
"""The env configurations of the reachability check: stock v4, v4 with the paper's initial slide, and the same two
with v3's reset rebuilt on the v4 class."""
STOCK_SLIDE = (0.4049, 0.48, 0.0)
"""FetchReach's own initial slide joints (the robot base at x = 0.405, y = 0.48 m)."""
REACH_COLUMNS = (
    "config",
    "goal",
    "goal_x",
    "goal_y",
    "goal_z",
    "base_x",
    "base_y",
    "base_z",
    "start_x",
    "start_y",
    "start_z",
    "reached",
    "steps_to_reach",
    "min_distance",
)


def v3_reset_env(max_episode_steps: int, initial_slide: Sequence[float] | None = None) -> Any:
    """FetchReach on the v4 class with v3's reset: ``_reset_sim`` calls ``mj_resetData`` and ``mj_forward`` only,
    without restoring the state that ``_env_setup`` built (gymnasium-robotics issue 251, fixed in v4 by pull
    request 256 restoring ``initial_time``, ``initial_qpos`` and ``initial_qvel`` after ``mj_resetData``).

    After a reset the joints are at the model's defaults, so the robot base is at the origin, while the goals are
    still sampled around the gripper position ``_env_setup`` reached with the base on its initial slide
    (``initial_slide``; None: FetchReach's own, :data:`STOCK_SLIDE`)."""
    import gymnasium as gym

    from study import envs

    class V3ResetFetchReach(envs._SlideFetchReach):
        def _reset_sim(self) -> bool:
            self._mujoco.mj_resetData(self.model, self.data)
            self._mujoco.mj_forward(self.model, self.data)
            return True

    env = V3ResetFetchReach(tuple(STOCK_SLIDE if initial_slide is None else initial_slide))
    return gym.wrappers.TimeLimit(env, max_episode_steps=max_episode_steps)


def reach_goals(
    n_goals: int,
    initial_slide: Sequence[float] | None,
    steps: int = STEPS,
    seed: int = SEED,
    v3_reset: bool = False,
) -> pd.DataFrame:
    """Try ``n_goals`` goals (resets of one env seeded once with ``seed``) with the proportional controller: one
    row per goal. A goal is *reached* when the env reports ``is_success`` (distance below its 0.05 m threshold)
    at some step within ``steps``; the episode stops there. Gripper action 0. ``v3_reset``: on
    :func:`v3_reset_env` instead of FetchReach-v4.

    Columns: goal (index), goal_x/y/z (m), base_x/y/z (the robot base's slide joints after the reset, m),
    start_x/y/z (the gripper after the reset, m), reached (bool), steps_to_reach (NaN if not reached),
    min_distance (m).
    """
    from study import envs

    env = v3_reset_env(steps, initial_slide) if v3_reset else envs.make_env(steps, initial_slide=initial_slide)
    u = env.unwrapped
    rows = []
    try:
        for i in range(n_goals):
            o, _ = env.reset(seed=seed) if i == 0 else env.reset()
            goal = o["desired_goal"].copy()
            start = o["achieved_goal"].copy()
            base = [float(u._utils.get_joint_qpos(u.model, u.data, f"robot0:slide{k}")[0]) for k in range(3)]
            best, reached_at = math.inf, math.nan
            for t in range(steps):
                a = np.zeros(4, np.float32)
                a[:3] = np.clip(GAIN * (goal - o["achieved_goal"]), -1.0, 1.0)
                o, _, _, _, info = env.step(a)
                best = min(best, float(np.linalg.norm(o["achieved_goal"] - goal)))
                if info["is_success"]:
                    reached_at = t + 1
                    break
            rows.append(
                {
                    "goal": i,
                    "goal_x": float(goal[0]),
                    "goal_y": float(goal[1]),
                    "goal_z": float(goal[2]),
                    "base_x": base[0],
                    "base_y": base[1],
                    "base_z": base[2],
                    "start_x": float(start[0]),
                    "start_y": float(start[1]),
                    "start_z": float(start[2]),
                    "reached": not math.isnan(reached_at),
                    "steps_to_reach": reached_at,
                    "min_distance": best,
                }
            )
    finally:
        env.close()
    return pd.DataFrame(rows)


def reachability(n_goals: int = N_GOALS, steps: int = STEPS, seed: int = SEED) -> pd.DataFrame:
    """:func:`reach_goals` for every configuration of :data:`CONFIGS`, same seed: columns ``REACH_COLUMNS``."""
    from study import envs

    parts = []
    for name in CONFIGS:
        slide = envs.PAPER_SLIDE if name.endswith("paper_slide") else None
        df = reach_goals(n_goals, slide, steps, seed, v3_reset=name.startswith("v3_reset"))
        df.insert(0, "config", name)
        parts.append(df)
    return pd.concat(parts, ignore_index=True)[list(REACH_COLUMNS)]


def reach_params(n_goals: int = N_GOALS, steps: int = STEPS, seed: int = SEED) -> dict[str, Any]:
    """What the reachability table depends on (written next to it as ``reachability.json``)."""
    from study.runs import package_versions

    pk = package_versions()
    return {
        "n_goals": n_goals,
        "steps": steps,
        "seed": seed,
        "gain": GAIN,
        "configs": list(CONFIGS),
        "gymnasium-robotics": pk["gymnasium-robotics"],
        "mujoco": pk["mujoco"],
    }


def _params_file(csv: Path) -> Path:
    return csv.with_suffix(".json")


def _reach_current(csv: Path, params: dict[str, Any]) -> bool:
    meta = _params_file(csv)
    if not (csv.exists() and meta.exists()):
        return False
    try:
        return json.loads(meta.read_text()) == params and list(pd.read_csv(csv, nrows=0).columns) == list(REACH_COLUMNS)
    except (OSError, ValueError):
        return False


def run_reachability(d: Design, n_goals: int = N_GOALS, steps: int = STEPS, log: Log = _stderr) -> pd.DataFrame:
    """``reachability.csv`` of ``d``: reused when its parameters are unchanged, copied from the full design's
    results when those have the same parameters, else computed (a minute)."""
    path = reachability_path(d)
    params = reach_params(n_goals, steps)
    if not _reach_current(path, params):
        try:
            other = reachability_path(design_mod.FULL)
        except (design_mod.DesignError, OSError):  # no readable full design here: compute
            other = path
        path.parent.mkdir(parents=True, exist_ok=True)
        if other.resolve() != path.resolve() and _reach_current(other, params):
            shutil.copyfile(other, path)
            shutil.copyfile(_params_file(other), _params_file(path))
            log(f"reachability: copied from {design_mod.rel_path(other)}")
        else:
            t0 = time.perf_counter()
            df = reachability(n_goals, steps)
            atomic_write_text(path, df.to_csv(index=False, float_format="%.6g", lineterminator="\n"))
            atomic_write_text(_params_file(path), json.dumps(params, indent=2, sort_keys=True) + "\n")
            log(f"reachability: {len(CONFIGS) * n_goals} goals ({time.perf_counter() - t0:.0f} s)")
    return pd.read_csv(path)


# -- all of them --------------------------------------------------------------------------------------------
def run_stages(d: Design, only: Sequence[str] = STAGES, log: Log = _stderr, jobs: int = 1) -> dict[str, pd.DataFrame]:
    """Bring every stage of ``only`` up to date for the finished runs of ``d``; returns each stage's table.

    ``jobs``: runs evaluated at a time by the fresh-goal stage (the others are short)."""
    from study.config import ConfigError

    unknown = [s for s in only if s not in STAGES]
    if unknown:
        raise ConfigError(f"unknown stage(s) {unknown}; choose from {list(STAGES)}")
    out: dict[str, pd.DataFrame] = {}
    if "manifest" in only:
        out["manifest"] = run_manifest(d, log=log)
    if "reachability" in only:
        out["reachability"] = run_reachability(d, log=log)
    if "rollouts" in only:
        out["rollouts"] = run_rollouts(d, log=log)
    if "fresh_goals" in only:
        out["fresh_goals"] = run_fresh_goals(d, log=log, jobs=jobs)
    return out
