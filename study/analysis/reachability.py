"""Claim 6: can a scripted controller reach the sampled goals, on stock FetchReach-v4 and with the paper's
initial slide position?

The controller is proportional: ``a = clip(GAIN * (goal - gripper), -1, 1)`` on the three position
actions (the env scales them to at most 5 cm per step), gripper action 0. A goal counts as *reached* when
the env reports ``is_success`` (distance below its 0.05 m threshold) at some step within ``steps`` steps;
the episode stops there. This module needs the env (gymnasium-robotics, MuJoCo), never torch.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

GAIN = 10.0
N_GOALS = 1000
STEPS = 100
SEED = 2024
CONFIGS = ("stock", "paper_slide")
COLUMNS = ("config", "goal", "goal_x", "goal_y", "goal_z", "reached", "steps_to_reach", "min_distance")


def reach_goals(n_goals: int, initial_slide: Sequence[float] | None, steps: int = STEPS, seed: int = SEED):
    """Try ``n_goals`` goals (resets of one env seeded once with ``seed``): one row per goal.

    Columns: goal (index), goal_x/y/z (m), reached (bool), steps_to_reach (NaN if not reached),
    min_distance (m, the closest the gripper came).
    """
    from study import envs

    env = envs.make_env(steps, initial_slide=initial_slide)
    rows = []
    try:
        for i in range(n_goals):
            o, _ = env.reset(seed=seed) if i == 0 else env.reset()
            goal = o["desired_goal"].copy()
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
                    "reached": not math.isnan(reached_at),
                    "steps_to_reach": reached_at,
                    "min_distance": best,
                }
            )
    finally:
        env.close()
    return pd.DataFrame(rows)


def reachability(n_goals: int = N_GOALS, steps: int = STEPS, seed: int = SEED) -> pd.DataFrame:
    """:func:`reach_goals` for the stock env and the paper's slide, same seed: columns ``COLUMNS``."""
    from study import envs

    parts = []
    for name, slide in (("stock", None), ("paper_slide", envs.PAPER_SLIDE)):
        df = reach_goals(n_goals, slide, steps, seed)
        df.insert(0, "config", name)
        parts.append(df)
    return pd.concat(parts, ignore_index=True)[list(COLUMNS)]


def wilson(k: int, n: int, z: float = 1.959963984540054) -> tuple[float, float]:
    """Wilson 95% score interval of a binomial proportion k / n."""
    if n == 0:
        return math.nan, math.nan
    p = k / n
    den = 1 + z**2 / n
    mid = (p + z**2 / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    return max(0.0, mid - half), min(1.0, mid + half)


def wilson_arrays(p: np.ndarray, n: np.ndarray, z: float = 1.959963984540054) -> tuple[np.ndarray, np.ndarray]:
    """Vectorized Wilson 95% interval of proportions ``p`` measured on ``n`` trials each."""
    p, n = np.asarray(p, float), np.asarray(n, float)
    den = 1 + z**2 / n
    mid = (p + z**2 / (2 * n)) / den
    half = z * np.sqrt(p * (1 - p) / n + z**2 / (4 * n**2)) / den
    return np.clip(mid - half, 0, 1), np.clip(mid + half, 0, 1)


def summarize(goals: pd.DataFrame) -> pd.DataFrame:
    """Per config: n_goals, n_reached, fraction, ci_low, ci_high (Wilson), median steps to reach."""
    rows = []
    for name in CONFIGS:
        g = goals[goals["config"] == name]
        k, n = int(g["reached"].sum()), len(g)
        lo, hi = wilson(k, n)
        rows.append(
            {
                "config": name,
                "n_goals": n,
                "n_reached": k,
                "fraction": k / n if n else math.nan,
                "ci_low": lo,
                "ci_high": hi,
                "median_steps": float(g["steps_to_reach"].median()) if k else math.nan,
            }
        )
    return pd.DataFrame(rows)


def cached(path: Path, n_goals: int = N_GOALS, steps: int = STEPS, seed: int = SEED) -> pd.DataFrame:
    """The per-goal table at ``path`` when it exists with ``n_goals`` goals per config; else compute and
    write it (the check takes a minute; the report rebuilds without it)."""
    path = Path(path)
    if path.exists():
        df = pd.read_csv(path)
        if list(df.columns) == list(COLUMNS) and all((df["config"] == c).sum() == n_goals for c in CONFIGS):
            return df
    df = reachability(n_goals, steps, seed)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp")
    df.to_csv(tmp, index=False, float_format="%.6g")
    tmp.replace(path)
    return df
