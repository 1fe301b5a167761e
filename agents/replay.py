"""Replay buffers for goal-conditioned transitions.

``ReplayBuffer`` is a circular store of preallocated float32 arrays. ``relabel="final"`` is the paper's HER
scheme: every transition of an episode is stored twice, once with the episode's goal and once with the
achieved goal of the episode's final step; ``relabel="none"`` stores the originals only. Rewards of every
stored entry come from one batched call of the environment's own ``compute_reward``.

The buffer knows nothing about files or FetchReach: it takes arrays and a reward function
``compute_reward(achieved_goal (n, G), desired_goal (n, G)) -> (n,)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

RewardFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
RELABEL_MODES = ("none", "final")


class Batch(NamedTuple):
    """A sampled mini-batch; ``B`` rows, arrays as stored (float32 unless noted)."""

    obs: np.ndarray
    """(B, obs_dim) observation at t."""
    action: np.ndarray
    """(B, act_dim)."""
    reward: np.ndarray
    """(B,) reward for reaching ``goal`` at t+1."""
    next_obs: np.ndarray
    """(B, obs_dim) observation at t+1."""
    goal: np.ndarray
    """(B, G) the goal the transition is conditioned on (original or relabeled)."""
    indices: np.ndarray
    """(B,) int64 buffer positions of the rows."""
    stored_episode: np.ndarray
    """(B,) int64 training episode in which each row was collected."""
    relabeled: np.ndarray
    """(B,) bool: the goal is a hindsight goal, not the episode's own."""
    desired_goal: np.ndarray
    """(B, G) the episode's own (original) goal."""
    weights: np.ndarray | None = None
    """(B,) float32 importance weights (prioritized replay only)."""


class ReplayBuffer:
    """Circular, uniformly sampled store of (s, a, r, s', g) entries with HER 'final' or no relabeling."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        goal_dim: int,
        act_dim: int,
        compute_reward: RewardFn,
        relabel: str = "final",
        rng: np.random.Generator | None = None,
    ) -> None:
        if relabel not in RELABEL_MODES:
            raise ValueError(f"relabel must be one of {RELABEL_MODES}, got {relabel!r}")
        self.capacity = int(capacity)
        self.relabel = relabel
        self.compute_reward = compute_reward
        self.rng = rng if rng is not None else np.random.default_rng()
        n = self.capacity
        f32 = np.float32
        self.obs = np.zeros((n, obs_dim), f32)
        self.next_obs = np.zeros((n, obs_dim), f32)
        self.action = np.zeros((n, act_dim), f32)
        self.goal = np.zeros((n, goal_dim), f32)
        self.reward = np.zeros(n, f32)
        self.next_achieved_goal = np.zeros((n, goal_dim), f32)
        self.desired_goal = np.zeros((n, goal_dim), f32)
        self.episode = np.full(n, -1, np.int64)
        self.relabeled = np.zeros(n, bool)
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated storage."""
        return sum(a.nbytes for a in vars(self).values() if isinstance(a, np.ndarray))

    def _write(self, **fields: np.ndarray) -> np.ndarray:
        """Write ``n`` rows at the circular write position; return their ``(n,)`` positions."""
        n = len(next(iter(fields.values())))
        if n > self.capacity:
            raise ValueError(f"cannot write {n} entries into a buffer of capacity {self.capacity}")
        idx = (self.pos + np.arange(n)) % self.capacity
        for name, values in fields.items():
            getattr(self, name)[idx] = values
        self.pos = int((self.pos + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)
        return idx

    def episode_entries(
        self,
        obs: np.ndarray,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        action: np.ndarray,
        episode: int,
    ) -> dict[str, np.ndarray]:
        """The rows one episode contributes: originals, then (``final``) their relabeled copies.

        Args:
            obs: ``(T+1, obs_dim)`` observations o_0..o_T.
            achieved_goal: ``(T+1, G)`` achieved goals ag_0..ag_T.
            desired_goal: ``(G,)`` the episode's goal.
            action: ``(T, act_dim)``.
            episode: the training episode index (for sample-age diagnostics).
        """
        T = len(action)
        g = np.broadcast_to(np.asarray(desired_goal, np.float32), (T, achieved_goal.shape[1]))
        goals = [g]
        if self.relabel == "final":
            goals.append(np.broadcast_to(achieved_goal[-1], g.shape))  # g' = ag_T
        copies = len(goals)
        goal = np.concatenate(goals)
        next_ag = np.tile(achieved_goal[1:], (copies, 1))
        reward = self.compute_reward(next_ag, goal)  # one batched call for every row
        return {
            "obs": np.tile(obs[:-1], (copies, 1)),
            "next_obs": np.tile(obs[1:], (copies, 1)),
            "action": np.tile(action, (copies, 1)),
            "goal": goal,
            "reward": np.asarray(reward, np.float32).reshape(-1),
            "next_achieved_goal": next_ag,
            "desired_goal": np.tile(g, (copies, 1)),
            "episode": np.full(copies * T, episode, np.int64),
            "relabeled": np.repeat(np.arange(copies) > 0, T),
        }

    def add_episode(
        self,
        obs: np.ndarray,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        action: np.ndarray,
        episode: int,
    ) -> np.ndarray:
        """Store one episode (shapes as in :meth:`episode_entries`); return the written positions."""
        return self._write(**self.episode_entries(obs, achieved_goal, desired_goal, action, episode))

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """``(batch_size,)`` positions drawn uniformly with replacement from the filled part."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        return self.rng.integers(0, self.size, size=batch_size)

    def gather(self, idx: np.ndarray) -> Batch:
        """The stored rows at positions ``idx`` as a :class:`Batch`."""
        return Batch(
            obs=self.obs[idx],
            action=self.action[idx],
            reward=self.reward[idx],
            next_obs=self.next_obs[idx],
            goal=self.goal[idx],
            indices=idx,
            stored_episode=self.episode[idx],
            relabeled=self.relabeled[idx],
            desired_goal=self.desired_goal[idx],
        )

    def sample(self, batch_size: int) -> Batch:
        """A uniformly sampled mini-batch."""
        return self.gather(self.sample_indices(batch_size))

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """Arrays and counters of the filled storage plus the sampling RNG state (plain types only)."""
        arrays = {k: v for k, v in vars(self).items() if isinstance(v, np.ndarray)}
        return {"arrays": arrays, "pos": self.pos, "size": self.size, "rng": self.rng.bit_generator.state}

    def load_state_dict(self, state: dict[str, object]) -> None:
        for k, v in state["arrays"].items():  # type: ignore[union-attr]
            getattr(self, k)[...] = v
        self.pos = int(state["pos"])  # type: ignore[arg-type]
        self.size = int(state["size"])  # type: ignore[arg-type]
        self.rng.bit_generator.state = state["rng"]
