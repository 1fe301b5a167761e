"""Instruments of a run: figures recorded beside training that change nothing it computes.

Nothing here draws from a training random stream (torch's generator, the buffer's sampler, the train env or
its action space): a run with its instruments on computes, bit for bit, what it computes with them off
(``tests/test_instruments.py``).

- Of the last sampled batch of each training episode (train.csv, :func:`batch_instruments`):
  ``original_reward0_frac``, the share of reward-0 rows among the rows that keep their episode's own goal (NaN
  when every row is relabeled); ``boundary_frac``, the share of rows whose achieved goal at t+1 (the one the
  reward is computed from) lies within :data:`BOUNDARY_BAND` of the row's goal (the goal it is trained on,
  original or relabeled, so that the reward-0 boundary at 5 cm lies in the band's middle);
  ``goal_energy_distance``, the energy distance (:func:`energy_distance`) between the batch's relabeled goals
  and the run's :class:`GoalReference` (NaN when no row is relabeled).
- Of every evaluation: ``initial_q`` in evals.csv (:func:`initial_q`) and the rows of eval_goals.csv
  (:func:`eval_goal_rows`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.spatial.distance import cdist

TRAIN_FIGURES = ("original_reward0_frac", "boundary_frac", "goal_energy_distance")
"""The train.csv columns this module fills (registered in :data:`study.schema.TRAIN`)."""
EVAL_FIGURES = ("initial_q",)
"""The evals.csv columns this module fills (registered in :data:`study.schema.EVALS`); and eval_goals.csv."""
BOUNDARY_BAND = (0.03, 0.07)
"""Distances (m) between a row's achieved goal and its goal that count as boundary data, both ends included."""
GOAL_SAMPLE_SIZE = 1000
"""Goals in a run's :class:`GoalReference`."""
GOAL_SEED_KEY = 0x60A1
"""Mixed with the run seed into the seed of the reference goals' own generator (no training stream)."""


def goal_seed(run_seed: int) -> int:
    """The seed of a run's reference goals, derived from the run seed apart from every training stream."""
    return int(np.random.SeedSequence([run_seed, GOAL_SEED_KEY]).generate_state(1)[0])


def sample_goals(seed: int, n: int = GOAL_SAMPLE_SIZE, env: Any = None) -> np.ndarray:
    """``(n, 3)`` float64 goals drawn by the env's own ``_sample_goal`` from a generator seeded with ``seed``.

    The generator is the one ``env.reset(seed=seed)`` would seed (gymnasium's ``seeding.np_random``), so the
    goals are those of that reset and the resets after it. It is lent to ``env`` (a FetchReach env; a new one
    when None) for the draws only: the env's own generator is put back untouched, nothing else is read or
    advanced, and the env's simulation state is not used (a goal depends on the initial gripper position and
    the target range only).
    """
    from gymnasium.utils import seeding

    from study import envs

    own = env is None
    env = envs.make_env() if own else env
    u = env.unwrapped
    saved = u._np_random
    u._np_random, _ = seeding.np_random(seed)
    try:
        return np.stack([np.asarray(u._sample_goal(), np.float64) for _ in range(n)])
    finally:
        u._np_random = saved
        if own:
            env.close()


def energy_distance(x: np.ndarray, y: np.ndarray, yy: float | None = None) -> float:
    """The energy distance (m) ``2 E|X - Y| - E|X - X'| - E|Y - Y'|`` of the samples ``x (n, d)``, ``y (m, d)``.

    Euclidean distances; each expectation is the mean over all pairs of the two samples (the V-statistic,
    pairs of a point with itself included), so the value is >= 0 and 0 for equal samples. ``yy`` is
    ``E|Y - Y'|`` when the caller has it already (:attr:`GoalReference.self_distance`).
    """
    x = np.asarray(x, np.float64)
    y = np.asarray(y, np.float64)
    if yy is None:
        yy = float(cdist(y, y).mean())
    return float(2.0 * cdist(x, y).mean() - cdist(x, x).mean() - yy)


@dataclass(frozen=True)
class GoalReference:
    """A run's fixed sample of the env's goal distribution: ``goals (GOAL_SAMPLE_SIZE, 3)`` float64."""

    goals: np.ndarray
    self_distance: float
    """``E|Y - Y'|`` over the sample (all pairs), computed once."""

    @classmethod
    def for_run(cls, run_seed: int, n: int = GOAL_SAMPLE_SIZE, env: Any = None) -> GoalReference:
        """The reference of the run with seed ``run_seed`` (:func:`sample_goals` of :func:`goal_seed`)."""
        goals = sample_goals(goal_seed(run_seed), n, env)
        goals.setflags(write=False)  # shared by the runs of one seed in a process
        return cls(goals, float(cdist(goals, goals).mean()))

    def distance(self, goals: np.ndarray) -> float:
        """:func:`energy_distance` of ``goals (n, 3)`` to this sample (m)."""
        return energy_distance(goals, self.goals, self.self_distance)


def batch_instruments(batch: Any, reference: GoalReference) -> dict[str, float]:
    """``original_reward0_frac``, ``boundary_frac`` and ``goal_energy_distance`` of one sampled batch.

    ``batch`` is an :class:`agents.replay.Batch` (its ``reward``, ``relabeled``, ``goal`` and
    ``next_achieved_goal``); see :func:`row_instruments`.
    """
    if batch.next_achieved_goal is None:
        raise ValueError("the batch carries no next_achieved_goal: build it with the replay buffer's gather")
    return row_instruments(batch.reward, batch.relabeled, batch.goal, batch.next_achieved_goal, reference)


def row_instruments(
    reward: np.ndarray,
    relabeled: np.ndarray,
    goal: np.ndarray,
    next_achieved_goal: np.ndarray,
    reference: GoalReference,
) -> dict[str, float]:
    """The batch figures of ``B`` rows: ``reward (B,)`` (the env's: 0 success, -1 failure), ``relabeled (B,)``
    bool, the goal each row is trained on ``goal (B, G)`` and the achieved goal at t+1 ``next_achieved_goal (B, G)``.
    """
    rel = np.asarray(relabeled, bool)
    reward = np.asarray(reward).reshape(-1)
    if not (len(reward) == len(rel) == len(goal) == len(next_achieved_goal)):
        raise ValueError(
            f"rows of unequal length: reward {len(reward)}, relabeled {len(rel)}, goal {len(goal)}, "
            f"next_achieved_goal {len(next_achieved_goal)}"
        )
    dist = np.linalg.norm(np.asarray(next_achieved_goal, np.float64) - np.asarray(goal, np.float64), axis=1)
    low, high = BOUNDARY_BAND
    out = {
        "original_reward0_frac": math.nan,
        "boundary_frac": float(((dist >= low) & (dist <= high)).mean()),
        "goal_energy_distance": math.nan,
    }
    if (~rel).any():
        out["original_reward0_frac"] = float((reward[~rel] == 0).mean())
    if rel.any():
        out["goal_energy_distance"] = reference.distance(np.asarray(goal)[rel])
    return out


def eval_goal_rows(episode: int, final_distances: np.ndarray, min_distances: np.ndarray) -> list[dict[str, Any]]:
    """eval_goals.csv's rows of one evaluation at training episode ``episode``: one per test goal ``(n,)``."""
    return [
        {"episode": episode, "goal": g, "final_distance": float(f), "min_distance": float(m)}
        for g, (f, m) in enumerate(zip(final_distances, min_distances, strict=True))
    ]
