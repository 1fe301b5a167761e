"""A sum-tree over a flat array: vectorized batch updates and one vectorized prefix-sum lookup per batch.

Layout (as in Tianshou's ``SegmentTree``): ``P`` = the smallest power of two >= ``capacity``; the tree is one
float64 array of length ``2 * P``; node ``i`` has children ``2i`` and ``2i + 1``, the root is node 1 and leaf
``j`` (``0 <= j < capacity``) is node ``P + j``. Leaves past ``capacity`` stay 0 and are never returned.

Both operations walk the tree level by level (``log2 P`` numpy steps over the whole batch), never one Python
iteration per element.
"""

from __future__ import annotations

import numpy as np


class SumTree:
    """Non-negative values ``v_0..v_{capacity-1}`` with O(log n) batch update and prefix-sum search."""

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.leaf_offset = 1 << max(0, (self.capacity - 1).bit_length())  # P
        self.depth = self.leaf_offset.bit_length() - 1  # levels below the root
        self.tree = np.zeros(2 * self.leaf_offset, np.float64)

    @property
    def total(self) -> float:
        """Sum of all values (the root)."""
        return float(self.tree[1])  # with capacity 1 the root is the only leaf

    @property
    def values(self) -> np.ndarray:
        """``(capacity,)`` view of the leaf values."""
        return self.tree[self.leaf_offset : self.leaf_offset + self.capacity]

    def __getitem__(self, idx: np.ndarray | int) -> np.ndarray:
        """Leaf values at ``idx`` (any int array shape)."""
        return self.tree[self.leaf_offset + np.asarray(idx)]

    def update(self, idx: np.ndarray, values: np.ndarray | float) -> None:
        """Set leaves ``idx (n,)`` to ``values (n,)`` (or a scalar) and refresh their ancestors.

        With repeated indices the last value wins (numpy assignment order). Values must be >= 0 and finite.
        """
        idx = np.asarray(idx, np.int64).reshape(-1)
        if idx.size == 0:
            return
        values = np.broadcast_to(np.asarray(values, np.float64), idx.shape)
        if not np.all(np.isfinite(values)) or np.any(values < 0):
            raise ValueError("sum-tree values must be finite and >= 0")
        if idx.min() < 0 or idx.max() >= self.capacity:
            raise IndexError(f"sum-tree index out of range [0, {self.capacity})")
        nodes = self.leaf_offset + idx
        self.tree[nodes] = values
        for _ in range(self.depth):  # one numpy step per level, bottom-up
            # a parent shared by several updated leaves appears more than once: each copy writes the same sum of
            # its (already final) children, so no np.unique is needed
            nodes >>= 1
            self.tree[nodes] = self.tree[2 * nodes] + self.tree[2 * nodes + 1]

    def find_prefixsum(self, prefix: np.ndarray) -> np.ndarray:
        """For each ``prefix (B,)`` in ``[0, total)``: the smallest leaf ``j`` with ``v_0 + ... + v_j > prefix``.

        That is ``np.searchsorted(np.cumsum(v), prefix, side="right")``: a draw of ``prefix`` uniform on
        ``[0, total)`` returns leaf ``j`` with probability ``v_j / total``. One top-down descent for the whole
        batch. Rounding can never land on a zero-valued leaf: a step goes right only if the right subtree has
        mass. Returns ``(B,)`` int64.
        """
        prefix = np.array(prefix, np.float64, copy=True).reshape(-1)
        nodes = np.ones(prefix.shape, np.int64)
        tree = self.tree
        for _ in range(self.depth):  # one numpy step per level, top-down
            nodes <<= 1  # the left child
            left_sum = tree[nodes]
            right = (prefix >= left_sum) & (tree[nodes + 1] > 0)
            prefix -= left_sum * right
            nodes += right
        return nodes - self.leaf_offset

    # -- checkpoints ---------------------------------------------------------------------------------------
    def state_dict(self) -> dict[str, object]:
        """The flat tree array and the capacity (plain types)."""
        return {"capacity": self.capacity, "tree": self.tree.copy()}

    def load_state_dict(self, state: dict[str, object]) -> None:
        if int(state["capacity"]) != self.capacity:  # type: ignore[arg-type]
            raise ValueError(f"sum-tree state has capacity {state['capacity']}, this tree {self.capacity}")
        self.tree[...] = state["tree"]
