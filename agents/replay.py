"""Replay buffers for goal-conditioned transitions.

``ReplayBuffer`` is a circular store of preallocated float32 arrays. ``relabel="final"`` is the paper's HER
scheme: every transition of an episode is stored twice, once with the episode's goal and once with the
achieved goal of the episode's final step; ``relabel="none"`` stores the originals only. Rewards of every
stored entry come from one batched call of the environment's own ``compute_reward``.

``FutureReplayBuffer`` stores whole episodes (originals only) and relabels at sampling time with HER
"future", ``FinalSampleReplayBuffer`` likewise with the episode's final achieved goal;
``ReservoirReplayBuffer`` fills the final/none store by reservoir sampling; ``PrioritizedReplayBuffer`` adds
proportional prioritized replay (a sum-tree) to the final/none store. Every buffer's ``state_dict`` holds
plain numpy arrays, ints, floats and the RNG state.

The buffer knows nothing about files or FetchReach: it takes arrays and a reward function
``compute_reward(achieved_goal (n, G), desired_goal (n, G)) -> (n,)``.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from agents.sumtree import SumTree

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
    next_achieved_goal: np.ndarray | None = None
    """(B, G) the achieved goal at t+1, the one ``reward`` is computed from (set by every buffer's ``gather``)."""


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
            next_achieved_goal=self.next_achieved_goal[idx],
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


class FutureReplayBuffer(ReplayBuffer):
    """HER 'future' with ratio k (Andrychowicz et al. 2017), relabeled at sampling time.

    Storage: the original transitions only, each whole episode written contiguously (modulo the circular
    wrap) with per-entry episode metadata: ``ep_uid`` (a buffer-internal episode counter, never reused),
    ``ep_start`` (position of the episode's first entry), ``ep_len`` (T) and ``step`` (t in 0..T-1).

    Sampling: a transition is drawn uniformly from the intact entries; with probability
    ``1 - 1/(k+1)`` (0.8 for k = 4) its goal is replaced by ``g' = ag_{t'}`` with ``t'`` uniform on
    ``{t+1, ..., T}``, i.e. the achieved goal *after* the current step counts as "future": it is
    ``next_achieved_goal`` of one of the transitions ``t, ..., T-1`` of the same episode. This is the index set
    of both reference implementations once their conventions are aligned: SB3 draws a transition index from
    ``[t, T)`` and takes its ``next_achieved_goal`` (so it "includes the current step"), OpenAI baselines takes
    ``ag[t + 1 + offset]`` with ``offset`` in ``[0, T - t)`` over the ``T + 1`` achieved goals (so it "starts
    after t"); both give ``ag_{t+1}..ag_T``. We keep it because the last transition (t = T-1) can then still
    be relabeled (with ag_T), and because ``g' = ag_{t+1}`` is the one relabel whose reward is 0 by
    construction, the positive signal HER exists to provide. The rewards of the relabeled rows are
    recomputed in one batched ``compute_reward(ag_{t+1}, g')`` call.

    Overwrites: writes are sequential, so the circular buffer overwrites the oldest episode from its first
    entry on; an episode is intact iff its first entry still carries its ``ep_uid``. At most one episode is
    partly overwritten at a time: its surviving entries are the ``n_stale`` positions starting at the write
    position, and they are never sampled (neither as transitions nor as future goals).
    """

    strategy = "future"
    """The hindsight goal :meth:`goal_positions` picks (the buffer's ``relabel``)."""

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        goal_dim: int,
        act_dim: int,
        compute_reward: RewardFn,
        k: int = 4,
        rng: np.random.Generator | None = None,
    ) -> None:
        super().__init__(capacity, obs_dim, goal_dim, act_dim, compute_reward, relabel="none", rng=rng)
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        self.relabel = self.strategy
        self.k = int(k)
        self.relabel_p = 1.0 - 1.0 / (self.k + 1)
        n = self.capacity
        self.ep_uid = np.full(n, -1, np.int64)
        self.ep_start = np.zeros(n, np.int64)
        self.ep_len = np.zeros(n, np.int64)
        self.step = np.zeros(n, np.int64)
        self.next_uid = 0
        self.n_stale = 0

    def add_episode(
        self,
        obs: np.ndarray,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        action: np.ndarray,
        episode: int,
    ) -> np.ndarray:
        """Store one episode's originals contiguously (shapes as in :meth:`episode_entries`)."""
        entries = self.episode_entries(obs, achieved_goal, desired_goal, action, episode)
        T = len(action)
        entries.update(
            ep_uid=np.full(T, self.next_uid, np.int64),
            ep_start=np.full(T, self.pos, np.int64),
            ep_len=np.full(T, T, np.int64),
            step=np.arange(T, dtype=np.int64),
        )
        idx = self._write(**entries)
        self.next_uid += 1
        self.n_stale = self._count_stale()
        return idx

    def intact(self, idx: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: the entries at ``idx`` belong to an episode whose first entry is not overwritten."""
        return (self.ep_uid[idx] >= 0) & (self.ep_uid[self.ep_start[idx]] == self.ep_uid[idx])

    def _count_stale(self) -> int:
        """Surviving entries of the partly overwritten episode (they start at the write position)."""
        if self.size < self.capacity or self.intact(np.array([self.pos]))[0]:
            return 0
        start, length = self.ep_start[self.pos], self.ep_len[self.pos]
        return int((start + length - self.pos) % self.capacity)

    def __len__(self) -> int:
        return self.size - self.n_stale

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """``(batch_size,)`` positions drawn uniformly with replacement from the intact entries."""
        n_valid = self.size - self.n_stale
        if n_valid <= 0:
            raise ValueError("cannot sample from an empty buffer")
        u = self.rng.integers(0, n_valid, size=batch_size)
        if self.size < self.capacity:
            return u
        return (self.pos + self.n_stale + u) % self.capacity  # skip [pos, pos + n_stale)

    def goal_positions(self, idx: np.ndarray) -> np.ndarray:
        """``(n,)`` positions whose ``next_achieved_goal`` relabels the rows at ``idx``: a uniform later step
        of the same episode (the transition index in ``[t, T)``); draws from the sampler's RNG."""
        future_t = self.rng.integers(self.step[idx], self.ep_len[idx])
        return (self.ep_start[idx] + future_t) % self.capacity

    def sample(self, batch_size: int) -> Batch:
        """A uniform mini-batch, each row relabeled with probability ``k/(k+1)`` (:meth:`goal_positions`)."""
        idx = self.sample_indices(batch_size)
        batch = self.gather(idx)
        relabel = self.rng.random(batch_size) < self.relabel_p
        goal_pos = self.goal_positions(idx)
        goal = batch.goal.copy()
        reward = batch.reward.copy()
        if relabel.any():
            goal[relabel] = self.next_achieved_goal[goal_pos[relabel]]
            r = self.compute_reward(self.next_achieved_goal[idx[relabel]], goal[relabel])  # one batched call
            reward[relabel] = np.asarray(r, np.float32).reshape(-1)
        return batch._replace(goal=goal, reward=reward, relabeled=relabel)

    def state_dict(self) -> dict[str, object]:
        state = super().state_dict()
        state.update(next_uid=self.next_uid, n_stale=self.n_stale)
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        super().load_state_dict(state)
        self.next_uid = int(state["next_uid"])  # type: ignore[arg-type]
        self.n_stale = int(state["n_stale"])  # type: ignore[arg-type]


class FinalSampleReplayBuffer(FutureReplayBuffer):
    """HER 'final' relabeled at sampling time (as Stable-Baselines3's ``HerReplayBuffer`` does).

    Storage, intact-episode bookkeeping and the per-row relabel probability ``k/(k+1)`` are those of
    :class:`FutureReplayBuffer`; only the hindsight goal differs: ``g' = ag_T``, the achieved goal after the
    last step of the row's own episode (``next_achieved_goal`` of its entry ``ep_start + T - 1``). A partly
    overwritten episode has lost its first entries, not its last, but its rows are still never sampled, so
    that the sampled history is the same set of whole episodes as under 'future'.
    """

    strategy = "final_sampled"  # the stored rows are originals only ("final" would store copies)

    def goal_positions(self, idx: np.ndarray) -> np.ndarray:
        """``(n,)`` positions of the last entry of each row's episode (no RNG draw)."""
        return (self.ep_start[idx] + self.ep_len[idx] - 1) % self.capacity


class ReservoirReplayBuffer(ReplayBuffer):
    """The 'final' or 'none' store filled by reservoir sampling (Vitter's Algorithm R) instead of FIFO.

    The unit of the reservoir is a collected **transition**: with ``relabel="final"`` its original entry and
    its relabeled copy are kept or replaced together, as a pair in adjacent positions ``(2j, 2j + 1)``. Pairs,
    not independent entries, so that the buffer's relabeled share stays exactly core's one half and every
    original is replayed next to its hindsight copy, as in core: the variant then moves one factor, the
    history the buffer holds, and nothing about relabeling. The reservoir has ``capacity // unit`` slots; the
    ``i``-th offered unit (1-based) fills a free slot while there is one, and afterwards replaces a uniformly
    chosen slot with probability ``slots / i`` (else it is discarded), so every unit offered so far is held
    with probability ``slots / n``. Units of one episode are offered in step order; when two of them draw the
    same slot, the later one stays (the sequential algorithm's outcome). Draws come from the buffer's RNG.
    """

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
        super().__init__(capacity, obs_dim, goal_dim, act_dim, compute_reward, relabel=relabel, rng=rng)
        self.unit = 2 if relabel == "final" else 1
        if self.capacity % self.unit:
            raise ValueError(f"a reservoir of transition pairs needs an even capacity, got {self.capacity}")
        self.slots = self.capacity // self.unit
        self.n_offered = 0
        """Units offered so far (the ``i`` of Algorithm R)."""

    def reservoir_slots(self, n: int) -> np.ndarray:
        """``(n,)`` the slot each of the next ``n`` offered units goes to, -1 where it is discarded."""
        i = self.n_offered + np.arange(n, dtype=np.int64)  # 0-based offer index
        slot = np.where(i < self.slots, i, -1)
        late = i >= self.slots
        if late.any():
            j = self.rng.integers(0, i[late] + 1)  # uniform on {0, ..., i}: j < slots with probability slots/(i+1)
            slot[late] = np.where(j < self.slots, j, -1)
        return slot

    def _write(self, **fields: np.ndarray) -> np.ndarray:
        """Offer the rows (``unit`` blocks of ``T`` rows: originals, then copies); return the written positions."""
        n = len(next(iter(fields.values())))
        T = n // self.unit
        slot = self.reservoir_slots(T)
        self.n_offered += T
        kept = np.flatnonzero(slot >= 0)
        # the last unit offered to a slot wins: unique over the reversed order keeps each slot's last unit
        _, last = np.unique(slot[kept][::-1], return_index=True)
        kept = kept[::-1][last]
        src = np.concatenate([kept + c * T for c in range(self.unit)])
        dst = np.concatenate([slot[kept] * self.unit + c for c in range(self.unit)])
        for name, values in fields.items():
            getattr(self, name)[dst] = values[src]
        self.size = min(self.n_offered, self.slots) * self.unit
        self.pos = self.size % self.capacity  # filled in order until full: the checkpoint's "linear" fill
        return dst

    def state_dict(self) -> dict[str, object]:
        state = super().state_dict()
        state.update(n_offered=self.n_offered)
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        super().load_state_dict(state)
        self.n_offered = int(state["n_offered"])  # type: ignore[arg-type]


def linear_beta(update: int, total_updates: int, start: float, end: float) -> float:
    """PER's importance exponent at update ``update`` (0-based): ``start`` at 0, ``end`` at ``total - 1``.

    Linear in between and held at ``end`` afterwards (a resumed or extended run never exceeds it).
    """
    frac = min(1.0, update / max(1, total_updates - 1))
    return float(start + (end - start) * frac)


class PrioritizedReplayBuffer(ReplayBuffer):
    """Proportional prioritized replay (Schaul et al. 2016) over the entries of a 'final' or 'none' buffer.

    - Priorities: ``p_i = (|delta_i| + eps) ** alpha`` kept in a :class:`~agents.sumtree.SumTree`;
      ``P(i) = p_i / sum_j p_j``. ``|delta_i|`` is the **mean** of the two critics' absolute TD errors: both
      critics regress on the same target and the critic loss is the sum of their squared errors, so an entry
      matters through both; the max would track whichever critic is momentarily worst and inflate priorities
      with single-critic outliers.
    - New entries (and entries that overwrite old ones) get the current maximum priority
      ``max_seen(|delta| + eps) ** alpha`` (1.0 before any update), so each is replayed at least once soon.
    - Sampling: ``B`` i.i.d. draws with replacement, ``prefix ~ U[0, total)``, one vectorized sum-tree
      descent for the whole batch.
    - Importance weights ``w_i = (N * P(i)) ** -beta`` with ``N`` the filled size, normalized by their
      **batch** maximum (Schaul et al.'s Algorithm 1, line 10; Dopamine does the same): weights are <= 1 and
      the largest in every batch is exactly 1, so they only ever scale the critic's step down, and no
      min-tree over all priorities is needed. Hence ``per_weight_max`` is always 1; ``per_weight_mean`` carries
      the spread.
    - ``beta`` is annealed linearly from ``beta_start`` to ``beta_end`` over ``total_updates`` samples
      (:func:`linear_beta`); the count of batches sampled so far is part of the state.
    """

    def __init__(
        self,
        capacity: int,
        obs_dim: int,
        goal_dim: int,
        act_dim: int,
        compute_reward: RewardFn,
        relabel: str = "final",
        rng: np.random.Generator | None = None,
        alpha: float = 0.6,
        beta_start: float = 0.4,
        beta_end: float = 1.0,
        eps: float = 1e-6,
        total_updates: int = 1,
    ) -> None:
        super().__init__(capacity, obs_dim, goal_dim, act_dim, compute_reward, relabel=relabel, rng=rng)
        if eps <= 0:
            raise ValueError(f"eps must be > 0, got {eps}")
        self.alpha = float(alpha)
        self.beta_start = float(beta_start)
        self.beta_end = float(beta_end)
        self.eps = float(eps)
        self.total_updates = int(total_updates)
        self.tree = SumTree(self.capacity)
        self.max_priority = 1.0
        """Largest ``|delta| + eps`` seen so far (before the exponent alpha)."""
        self.n_sampled = 0
        self.beta = self.beta_start
        """The beta of the most recent batch."""

    @property
    def nbytes(self) -> int:
        """Bytes of the preallocated storage, the sum-tree included."""
        return super().nbytes + self.tree.tree.nbytes

    def _write(self, **fields: np.ndarray) -> np.ndarray:
        idx = super()._write(**fields)
        self.tree.update(idx, self.max_priority**self.alpha)
        return idx

    def probabilities(self, idx: np.ndarray) -> np.ndarray:
        """``(n,)`` sampling probabilities ``P(i)`` of the entries at ``idx``."""
        return self.tree[idx] / self.tree.total

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """``(batch_size,)`` positions drawn with replacement with probability ``P(i)``."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty buffer")
        return self.tree.find_prefixsum(self.rng.random(batch_size) * self.tree.total)

    def importance_weights(self, idx: np.ndarray, beta: float) -> np.ndarray:
        """``(n,)`` float32 ``(N * P(i)) ** -beta`` divided by the maximum over ``idx``."""
        w = (self.size * self.probabilities(idx)) ** -beta
        return (w / w.max()).astype(np.float32)

    def sample(self, batch_size: int) -> Batch:
        """A prioritized mini-batch with ``weights`` set; advances the beta schedule by one batch."""
        self.beta = linear_beta(self.n_sampled, self.total_updates, self.beta_start, self.beta_end)
        idx = self.sample_indices(batch_size)
        self.n_sampled += 1
        return self.gather(idx)._replace(weights=self.importance_weights(idx, self.beta))

    def update_priorities(self, idx: np.ndarray, td: np.ndarray) -> None:
        """Set the priorities of ``idx (B,)`` from TD errors ``td``: ``(n_critics, B)`` or ``(B,)``.

        ``|delta| = mean over critics of |td|``; ``p = (|delta| + eps) ** alpha``. Repeated indices: the last wins.
        """
        td = np.abs(np.asarray(td, np.float64))
        delta = td.mean(0) if td.ndim == 2 else td
        raw = delta + self.eps
        self.tree.update(idx, raw**self.alpha)
        self.max_priority = max(self.max_priority, float(raw.max()))

    def state_dict(self) -> dict[str, object]:
        state = super().state_dict()
        state.update(
            tree=self.tree.state_dict(), max_priority=self.max_priority, n_sampled=self.n_sampled, beta=self.beta
        )
        return state

    def load_state_dict(self, state: dict[str, object]) -> None:
        super().load_state_dict(state)
        self.tree.load_state_dict(state["tree"])  # type: ignore[arg-type]
        self.max_priority = float(state["max_priority"])  # type: ignore[arg-type]
        self.n_sampled = int(state["n_sampled"])  # type: ignore[arg-type]
        self.beta = float(state["beta"])  # type: ignore[arg-type]


class AnchoredReplayBuffer:
    """A buffer whose batches mix in a frozen anchor: every entry of the first ``anchor_episodes`` episodes.

    ``main`` is any buffer of this module without priorities (it stores and samples as it would alone). While
    the episodes stored are ``1..anchor_episodes``, each one is also written to ``anchor``, a store large enough
    to hold all of them (a :class:`ReplayBuffer` with the main buffer's relabeling, so that it holds the same
    entries, stored copies included, whatever the main buffer has overwritten since). After episode
    ``anchor_episodes`` the anchor is frozen (never written again) and every batch is ``batch_size - anchor_rows``
    rows of ``main.sample`` followed by ``anchor_rows`` rows drawn uniformly, with replacement, from the anchor
    by the anchor's own generator. The rows keep their ``stored_episode``, so sampled-age figures count them.
    Before that, batches are ``main``'s alone. ``len`` and the fill level are the main buffer's.
    """

    def __init__(self, main: ReplayBuffer, anchor: ReplayBuffer, anchor_episodes: int, anchor_rows: int) -> None:
        if isinstance(main, PrioritizedReplayBuffer):
            raise ValueError("an anchored buffer mixes uniform batches; a prioritized main buffer is not supported")
        if anchor_episodes < 1 or anchor_rows < 1:
            raise ValueError(f"anchor_episodes and anchor_rows must be >= 1, got {anchor_episodes}, {anchor_rows}")
        self.main = main
        self.anchor = anchor
        self.anchor_episodes = int(anchor_episodes)
        self.anchor_rows = int(anchor_rows)
        self.last_episode = 0
        """The training episode of the most recent :meth:`add_episode`."""

    def __len__(self) -> int:
        return len(self.main)

    @property
    def nbytes(self) -> int:
        return self.main.nbytes + self.anchor.nbytes

    @property
    def frozen(self) -> bool:
        """Whether the anchor phase is over: the anchor is complete and batches mix it in."""
        return self.last_episode > self.anchor_episodes

    def add_episode(
        self,
        obs: np.ndarray,
        achieved_goal: np.ndarray,
        desired_goal: np.ndarray,
        action: np.ndarray,
        episode: int,
    ) -> np.ndarray:
        """Store one episode in the main buffer (and, up to ``anchor_episodes``, in the anchor); main positions."""
        idx = self.main.add_episode(obs, achieved_goal, desired_goal, action, episode)
        if episode <= self.anchor_episodes:
            self.anchor.add_episode(obs, achieved_goal, desired_goal, action, episode)
        self.last_episode = int(episode)
        return idx

    def sample(self, batch_size: int) -> Batch:
        """``batch_size`` rows: the main buffer's, with the last ``anchor_rows`` from the anchor once frozen."""
        if not self.frozen:
            return self.main.sample(batch_size)
        if self.anchor_rows >= batch_size:
            raise ValueError(f"anchor_rows ({self.anchor_rows}) must be below the batch size ({batch_size})")
        a = self.main.sample(batch_size - self.anchor_rows)
        b = self.anchor.sample(self.anchor_rows)
        rows = {
            name: np.concatenate([x, y])
            for name, x, y in zip(Batch._fields, a, b, strict=True)
            if x is not None and y is not None
        }
        return Batch(**rows)

    def state_dict(self) -> dict[str, object]:
        return {
            "main": self.main.state_dict(),
            "anchor": self.anchor.state_dict(),
            "last_episode": self.last_episode,
        }

    def load_state_dict(self, state: dict[str, object]) -> None:
        self.main.load_state_dict(state["main"])  # type: ignore[arg-type]
        self.anchor.load_state_dict(state["anchor"])  # type: ignore[arg-type]
        self.last_episode = int(state["last_episode"])  # type: ignore[arg-type]
