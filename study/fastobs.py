"""A fast step for FetchReach: the env's own step and observation, without the per-step name look-ups.

gymnasium-robotics computes every observation by name: ``robot_get_obs`` calls ``mj_name2id`` for each of the
15 robot joints (twice: qpos and qvel), ``get_site_xpos`` / ``get_site_xvelp`` look the grip site up, the
step callback looks the two finger joints up, and the call passes three gymnasium wrappers
(TimeLimit, OrderEnforcing, PassiveEnvChecker) and builds three dicts. :class:`FastFetch` resolves every id and
address once and then performs the same numpy and MuJoCo operations, in the same order and dtypes, on the same
``MjModel`` / ``MjData``:

1. ``np.clip`` of the action to the action space (``BaseRobotEnv.step``);
2. ``_set_action``: ``pos_ctrl = action[:3] * 0.05`` in the action's dtype, the fixed quaternion
   ``(1, 0, 1, 0)``, the blocked gripper; the mocap is reset to its welded body and moved by the delta
   (``mocap_set_action``); the model has no actuators, so ``ctrl_set_action`` writes nothing;
3. ``mj_step`` with the env's ``n_substeps``;
4. ``_step_callback``: both finger joints' qpos set to 0, then ``mj_forward``; of what ``mj_forward``
   computes, the observation and the next step read only the positions (``mj_kinematics``: body, site and mocap
   frames) and the com-based quantities the site Jacobian uses (``mj_comPos``), and ``mj_step`` recomputes
   everything else from the state (qpos, qvel, warm-start), which ``mj_forward`` does not write: so
   :class:`FastFetch` calls those two stages alone (``mj_forward`` in full for an env that renders, whose
   cameras and lights it also places);
5. ``_get_obs``: grip position, the last two robot joints' qpos, the grip site's linear velocity
   ``(jacp @ qvel) * dt`` and the last two joints' qvel ``* dt``.

Success and reward come from the env's own ``_is_success`` and ``compute_reward`` (unchanged semantics).
``tests/test_fastpath.py`` proves the observations bit-identical (``np.array_equal``) to ``env.step`` over many
steps and resets. Resets go through the wrapped env's ``reset`` (its seeding and goal sampling are kept).
:func:`supports` says whether an env is one this path reproduces; callers fall back to ``env.step`` otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np
from gymnasium_robotics.envs.fetch import MujocoFetchEnv

_GRIP_SITE = "robot0:grip"
_FINGERS = ("robot0:l_gripper_finger_joint", "robot0:r_gripper_finger_joint")
_ROT_CTRL = np.array([1.0, 0.0, 1.0, 0.0])  # the env's fixed end-effector quaternion delta


def supports(env: gym.Env) -> bool:
    """True for a MuJoCo Fetch env without object, with blocked gripper, no actuators and no human rendering."""
    u = env.unwrapped
    return (
        isinstance(u, MujocoFetchEnv)
        and not u.has_object
        and bool(u.block_gripper)
        and u.model.nu == 0
        and u.model.nmocap == 1
        and u.render_mode != "human"
    )


class FastFetch:
    """Steps one FetchReach env like ``env.step`` does, returning arrays instead of dicts.

    ``step(action)`` returns ``(observation (10,), achieved_goal (3,), reward, is_success)``, all float64 arrays
    or numpy scalars exactly as the env computes them (fresh arrays, never views into ``MjData``).
    """

    def __init__(self, env: gym.Env, max_episode_steps: int | None = None) -> None:
        if not supports(env):
            raise ValueError(f"FastFetch does not reproduce {env}; use env.step")
        self.env = env
        u = self.u = env.unwrapped
        self.model, self.data = u.model, u.data
        m = self.model
        self.max_episode_steps = max_episode_steps
        self.elapsed = 0
        self.low, self.high = u.action_space.low, u.action_space.high
        self.act_shape = u.action_space.shape
        self.n_substeps = u.n_substeps
        self.dt = u.n_substeps * m.opt.timestep  # as generate_mujoco_observations computes it
        self.grip = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, _GRIP_SITE)
        robot = [n for n in u._model_names.joint_names if n.startswith("robot")]
        ids = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in robot]
        one_dof = (mujoco.mjtJoint.mjJNT_HINGE, mujoco.mjtJoint.mjJNT_SLIDE)
        if len(ids) < 2 or any(m.jnt_type[i] not in one_dof for i in ids):
            raise ValueError("FastFetch expects one-dof robot joints")
        # robot_get_obs returns every robot joint; _get_obs keeps only the last two (the fingers' state)
        self.state_qpos = np.array([m.jnt_qposadr[i] for i in ids[-2:]])
        self.state_qvel = np.array([m.jnt_dofadr[i] for i in ids[-2:]])
        fingers = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_JOINT, n) for n in _FINGERS]
        self.finger_qpos = [int(m.jnt_qposadr[i]) for i in fingers]
        self.welds = []  # (mocap id, welded body id), as reset_mocap2body_xpos pairs them
        for eq_type, a, b in zip(m.eq_type, m.eq_obj1id, m.eq_obj2id, strict=True):
            if eq_type != mujoco.mjtEq.mjEQ_WELD:
                continue
            mocap = m.body_mocapid[a]
            self.welds.append((int(mocap), int(b)) if mocap != -1 else (int(m.body_mocapid[b]), int(a)))
        self.jacp = np.zeros((3, m.nv))
        self.full_forward = u.render_mode is not None  # rendering reads cameras and lights as well

    # -- the env's computations, name look-ups resolved ------------------------------------------------------
    def observation(self, d: mujoco.MjData | None = None) -> tuple[np.ndarray, np.ndarray]:
        """``(observation (10,), achieved_goal (3,))`` equal to ``env.unwrapped._get_obs()`` (on ``d``)."""
        d = self.data if d is None else d
        grip_pos = d.site_xpos[self.grip]
        mujoco.mj_jacSite(self.model, d, self.jacp, None, self.grip)
        grip_velp = (self.jacp @ d.qvel) * self.dt
        obs = np.concatenate([grip_pos, d.qpos[self.state_qpos], grip_velp, d.qvel[self.state_qvel] * self.dt])
        return obs, grip_pos.copy()

    def _set_action(self, action: np.ndarray, d: mujoco.MjData) -> None:
        pos_ctrl = action[:3] * 0.05  # in the action's dtype, as the env's in-place ``*= 0.05`` on its copy
        mocap_pos, mocap_quat = d.mocap_pos, d.mocap_quat
        for mocap, body in self.welds:
            mocap_pos[mocap] = d.xpos[body]
            mocap_quat[mocap] = d.xquat[body]
        # float64 += the delta: the env adds the float64 concatenation of (pos_ctrl, quaternion); widening a
        # float32 to float64 is exact, so adding it in place gives the same bits
        mocap_pos += pos_ctrl
        mocap_quat += _ROT_CTRL

    def reset(self, seed: int | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The wrapped env's reset: ``(observation, achieved_goal, desired_goal)``."""
        o, _ = self.env.reset(seed=seed)
        self.elapsed = 0
        return o["observation"], o["achieved_goal"], o["desired_goal"]

    def physics(self, action: np.ndarray, d: mujoco.MjData) -> tuple[np.ndarray, np.ndarray]:
        """Steps 1-5 of the module docstring on ``d`` (this env's or another of its model's MjData)."""
        if np.shape(action) != self.act_shape:
            raise ValueError("Action dimension mismatch")
        action = np.minimum(np.maximum(action, self.low), self.high)  # np.clip's values, without its wrapper
        self._set_action(action, d)
        m = self.model
        mujoco.mj_step(m, d, nstep=self.n_substeps)
        qpos = d.qpos
        for adr in self.finger_qpos:  # _step_callback: the gripper is blocked
            qpos[adr] = 0.0
        if self.full_forward:
            mujoco.mj_forward(m, d)
        else:  # the stages of mj_forward that the observation and the next step read
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
        return self.observation(d)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any, Any]:
        """One env step: ``(observation, achieved_goal, reward, is_success)`` as ``env.step`` computes them."""
        obs, achieved = self.physics(action, self.data)
        u = self.u
        success = u._is_success(achieved, u.goal)
        reward = u.compute_reward(achieved, u.goal, {"is_success": success})
        self.elapsed += 1
        return obs, achieved, reward, success

    @property
    def truncated(self) -> bool:
        """Whether the episode has reached ``max_episode_steps`` (the TimeLimit wrapper's rule)."""
        return self.max_episode_steps is not None and self.elapsed >= self.max_episode_steps


ENABLED = True
"""Training and evaluation use :class:`FastFetch` where :func:`supports` allows (set False to compare)."""

StepFn = Callable[[np.ndarray], tuple[np.ndarray, np.ndarray, Any, Any]]
"""``step(action) -> (observation, achieved_goal, reward, is_success)``."""


def stepper(env: gym.Env) -> StepFn:
    """The fast step of ``env`` where it is supported (and :data:`ENABLED`), ``env.step`` unpacked otherwise.

    Both give the same numbers; the episode's resets stay with the caller (``env.reset``).
    """
    if ENABLED and supports(env):
        return FastFetch(env).step

    def step(action: np.ndarray) -> tuple[np.ndarray, np.ndarray, Any, Any]:
        o, r, _, _, info = env.step(action)
        return o["observation"], o["achieved_goal"], r, info["is_success"]

    return step


class BatchFetch:
    """``n`` FetchReach episodes on one env's model: one ``MjData`` per episode, stepped like :class:`FastFetch`.

    ``n`` separate envs cost one ``MjModel`` each (about 9 MB of meshes and buffers, 15 MB per env in all, so
    1.5 GB for the 100 test episodes, and a cold cache at every step since each step touches another model).
    Here each episode is reset by the one env (its seeding and goal sampling, ``env.reset(seed=s)``) the first
    time its seed is asked for; the reset's observation and the simulator state that ``mj_step`` reads
    (``mjSTATE_INTEGRATION``: time, qpos, qvel, warm-start, mocap, controls and applied forces) are kept, since a
    seed's reset is the same at every evaluation. Each later reset writes that state into the episode's own
    ``MjData`` (reused, never reallocated) and runs ``mj_forward``, as the env's reset ends. Every step applies
    the same operations to that ``MjData`` on the shared, read-only model. Success is the env's own
    ``_is_success`` against the episode's goal. ``tests/test_fastpath.py`` proves the results identical to
    ``n`` separate envs stepped by ``env.step``, evaluation after evaluation.
    """

    STATE = mujoco.mjtState.mjSTATE_INTEGRATION
    """The parts of ``MjData`` a reset restores: everything ``mj_step`` reads that ``mj_forward`` does not compute."""

    def __init__(self, env: gym.Env, n: int) -> None:
        self.fast = FastFetch(env)
        m = self.fast.model
        self.datas = [mujoco.MjData(m) for _ in range(n)]
        self.goals = np.zeros((n, 3))
        self._resets: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = {}
        self._state_size = mujoco.mj_stateSize(m, self.STATE)

    def __len__(self) -> int:
        return len(self.datas)

    def _reset_of(self, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(observation, achieved, desired, state)`` of the env reset with ``seed`` (computed once)."""
        if seed not in self._resets:
            f = self.fast
            obs, achieved, desired = f.reset(seed=seed)
            state = np.empty(self._state_size)
            mujoco.mj_getState(f.model, f.data, state, self.STATE)
            self._resets[seed] = (obs.copy(), achieved.copy(), desired.copy(), state)
        return self._resets[seed]

    def reset(self, seeds: list[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Episode ``i`` reset with ``seeds[i]``: ``(observation (n, 10), achieved (n, 3), desired (n, 3))``."""
        if len(seeds) != len(self.datas):
            raise ValueError(f"{len(seeds)} seeds for {len(self.datas)} episodes; pass one seed per episode")
        m = self.fast.model
        out = []
        for d, s in zip(self.datas, seeds, strict=True):
            obs, achieved, desired, state = self._reset_of(s)
            mujoco.mj_setState(m, d, state, self.STATE)
            mujoco.mj_forward(m, d)
            out.append((obs, achieved, desired))
        obs, achieved, desired = (np.stack(x) for x in zip(*out, strict=True))
        self.goals = desired.copy()
        return obs, achieved, desired

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One step of every episode: ``(observation (n, 10), achieved (n, 3), is_success (n,))``."""
        n = len(self.datas)
        obs, achieved, success = np.empty((n, 10)), np.empty((n, 3)), np.empty(n)
        is_success, physics = self.fast.u._is_success, self.fast.physics
        for i, d in enumerate(self.datas):
            obs[i], achieved[i] = physics(actions[i], d)
            success[i] = is_success(achieved[i], self.goals[i])
        return obs, achieved, success
