"""FetchReach factory and the batched deterministic evaluation.

``make_env`` builds gymnasium-robotics ``FetchReach-v4`` with the protocol's 100-step episodes. The option
``initial_slide`` moves the robot base to another initial slide position (the paper's "fix" was
``(-0.2, 0.2, 0.0)``); it exists only for the reachability check and is never used in training.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass

import gymnasium as gym
import gymnasium_robotics
import numpy as np
from gymnasium_robotics.envs.fetch import MujocoFetchEnv
from gymnasium_robotics.envs.fetch.reach import MODEL_XML_PATH

from study import fastobs
from study.seeding import test_seeds  # noqa: F401  (re-exported: the evaluation's test goals)

gym.register_envs(gymnasium_robotics)

ENV_ID = "FetchReach-v4"
STOCK_SLIDE = (0.4049, 0.48, 0.0)
PAPER_SLIDE = (-0.2, 0.2, 0.0)
ROLLOUT_CAMERA = {"distance": 1.5, "azimuth": 150.0, "elevation": -25.0, "lookat": np.array([1.3, 0.75, 0.6])}
"""Closer than the env's default camera, so that the target (a small red sphere) is visible in rollouts."""


class _SlideFetchReach(MujocoFetchEnv):
    """FetchReach-v4 with the robot's initial slide joints set to ``slide`` (everything else stock)."""

    def __init__(self, slide: Sequence[float], **kwargs: object) -> None:
        initial_qpos = {f"robot0:slide{i}": float(v) for i, v in enumerate(slide)}
        super().__init__(
            model_path=MODEL_XML_PATH,
            has_object=False,
            block_gripper=True,
            n_substeps=20,
            gripper_extra_height=0.2,
            target_in_the_air=True,
            target_offset=0.0,
            obj_range=0.15,
            target_range=0.15,
            distance_threshold=0.05,
            initial_qpos=initial_qpos,
            reward_type="sparse",
            **kwargs,
        )


def make_env(
    max_episode_steps: int = 100, initial_slide: Sequence[float] | None = None, render_size: int | None = None
) -> gym.Env:
    """A FetchReach-v4 env whose episodes end by the time limit after ``max_episode_steps`` steps.

    ``render_size`` makes ``env.render()`` return ``(render_size, render_size, 3)`` uint8 frames (offscreen;
    set ``MUJOCO_GL=egl`` on a machine without a display).
    """
    render = (
        {}
        if render_size is None
        else {
            "render_mode": "rgb_array",
            "width": render_size,
            "height": render_size,
            "default_camera_config": ROLLOUT_CAMERA,
        }
    )
    if initial_slide is None:
        return gym.make(ENV_ID, max_episode_steps=max_episode_steps, **render)
    return gym.wrappers.TimeLimit(_SlideFetchReach(initial_slide, **render), max_episode_steps=max_episode_steps)


def reward_fn(env: gym.Env) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    """The env's own ``compute_reward`` as ``f(achieved_goal (n, 3), desired_goal (n, 3)) -> (n,)``."""
    compute_reward = env.unwrapped.compute_reward

    def f(achieved_goal: np.ndarray, desired_goal: np.ndarray) -> np.ndarray:
        return compute_reward(achieved_goal, desired_goal, None)

    return f


@dataclass(frozen=True)
class EvalResult:
    """Outcome of one evaluation over ``n`` test episodes."""

    success_rate: float
    """Fraction of episodes with ``info['is_success']`` at their final step, in [0, 1]."""
    mean_final_distance: float
    """Mean distance (m) between achieved and desired goal at the final step."""
    successes: np.ndarray
    """(n,) bool per-episode success."""
    final_distances: np.ndarray
    """(n,) float final distances."""
    min_distances: np.ndarray | None = None
    """(n,) float minimum distance (m) over the states after each step, the final one included (not the reset)."""
    first_inputs: np.ndarray | None = None
    """(n, obs_dim + goal_dim) float32 the policy's input at each test episode's first state (its first call)."""


PolicyFn = Callable[[np.ndarray], np.ndarray]
"""A batched deterministic policy: ``(n, obs_dim + goal_dim)`` float32 inputs -> ``(n, act_dim)`` actions."""


class EvalEnvs:
    """``n`` FetchReach test episodes stepped together, reset to the same fixed goals at every evaluation.

    One batched policy call per step serves all ``n`` episodes. Where :func:`study.fastobs.supports` the env,
    the episodes share one env's model (:class:`study.fastobs.BatchFetch`: one ``MjData`` each, 100x less
    memory than 100 envs, the same numbers); otherwise, or when ``frames`` are asked for, ``n`` envs (which
    render ``render_size``-pixel frames when it is given).
    """

    def __init__(
        self,
        seeds: Sequence[int],
        max_episode_steps: int = 100,
        initial_slide: Sequence[float] | None = None,
        render_size: int | None = None,
    ) -> None:
        self.seeds = list(seeds)
        self.max_episode_steps = max_episode_steps
        self.initial_slide = initial_slide
        self.render_size = render_size
        self._envs: list[gym.Env] | None = None
        first = make_env(max_episode_steps, initial_slide)
        fast = fastobs.ENABLED and fastobs.supports(first)
        self._batch = fastobs.BatchFetch(first, len(self.seeds)) if fast else None
        if not fast:
            self._envs = [first] + [make_env(max_episode_steps, initial_slide) for _ in self.seeds[1:]]

    @property
    def envs(self) -> list[gym.Env]:
        """One env per test episode (built on first use when the batched path serves the evaluations)."""
        if self._envs is None:
            self._envs = [make_env(self.max_episode_steps, self.initial_slide, self.render_size) for _ in self.seeds]
        return self._envs

    def __len__(self) -> int:
        return len(self.seeds)

    def reset(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Reset every episode to its fixed test seed: ``(obs (n, 10), achieved (n, 3), desired (n, 3))``."""
        if self._batch is not None:
            return self._batch.reset(self.seeds)
        return self._reset_envs()

    def _reset_envs(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        obs = [env.reset(seed=s)[0] for env, s in zip(self.envs, self.seeds, strict=True)]
        return tuple(np.stack([o[k] for o in obs]) for k in ("observation", "achieved_goal", "desired_goal"))

    def run(self, policy: PolicyFn, frames: Callable[[int, list[gym.Env]], None] | None = None) -> EvalResult:
        """Run one test episode in every env with ``policy``; return success rate, final and minimum distances.

        ``frames(t, envs)`` is called after the reset (``t = -1``) and after every step ``t = 0 .. T-1``.
        """
        T = self.max_episode_steps
        if self._batch is not None and frames is None:
            obs, achieved, desired = self._batch.reset(self.seeds)
            first = None
            closest = np.full(len(self), np.inf)
            for _ in range(T):
                x = np.concatenate([obs, desired], axis=1).astype(np.float32)
                first = x if first is None else first
                actions = policy(x)
                obs, achieved, is_success = self._batch.step(actions)
                closest = np.minimum(closest, np.linalg.norm(achieved - desired, axis=1))
            success = is_success.astype(bool)
            dist = np.linalg.norm(achieved - desired, axis=1)
            return EvalResult(float(success.mean()), float(dist.mean()), success, dist, closest, first)
        obs, achieved, desired = self._reset_envs()
        if frames is not None:
            frames(-1, self.envs)
        success = np.zeros(len(self), bool)
        first = None
        closest = np.full(len(self), np.inf)
        steps = [fastobs.stepper(env) for env in self.envs]  # env.step's numbers, ids resolved once
        for t in range(T):
            x = np.concatenate([obs, desired], axis=1).astype(np.float32)
            first = x if first is None else first
            actions = policy(x)
            for i, step in enumerate(steps):
                obs[i], achieved[i], _, is_success = step(actions[i])
                if t == T - 1:
                    success[i] = bool(is_success)
            closest = np.minimum(closest, np.linalg.norm(achieved - desired, axis=1))
            if frames is not None:
                frames(t, self.envs)
        dist = np.linalg.norm(achieved - desired, axis=1)
        return EvalResult(float(success.mean()), float(dist.mean()), success, dist, closest, first)

    def close(self) -> None:
        if self._batch is not None:
            self._batch.fast.env.close()
        for env in self._envs or []:
            env.close()
