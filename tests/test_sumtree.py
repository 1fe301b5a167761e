"""The sum-tree against brute force: np.cumsum / np.searchsorted over thousands of random updates and queries."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import SumTree


def brute_find(values: np.ndarray, prefix: np.ndarray) -> np.ndarray:
    """Smallest j with cumsum(values)[j] > prefix."""
    return np.searchsorted(np.cumsum(values), prefix, side="right")


@pytest.mark.parametrize("capacity", [1, 3, 64, 1000])
def test_matches_cumsum_over_random_updates_and_queries(capacity):
    rng = np.random.default_rng(capacity)
    tree = SumTree(capacity)
    ref = np.zeros(capacity)
    n_mismatch, n_queries = 0, 0
    for _ in range(1000):  # about 16,000 leaf updates and 16,000 queries per capacity
        n = int(rng.integers(1, min(capacity, 32) + 1))
        idx = rng.integers(0, capacity, n)  # repeated indices included: the last value wins
        vals = rng.exponential(size=n) * (rng.random(n) > 0.2)  # about a fifth of the updates write zero
        tree.update(idx, vals)
        ref[idx] = vals  # numpy assignment: last wins, as in the tree
        np.testing.assert_array_equal(tree.values, ref)
        assert tree.total == pytest.approx(ref.sum(), rel=1e-12, abs=1e-12)
        if ref.sum() == 0:
            continue
        q = rng.random(16) * tree.total
        got = tree.find_prefixsum(q)
        want = brute_find(ref, q)
        assert np.all(ref[got] > 0), "a zero-priority leaf was returned"
        bad = got != want
        if bad.any():  # only a query within rounding of a cumsum boundary may differ
            cs = np.cumsum(ref)
            assert np.all(np.min(np.abs(cs[None, :] - q[bad, None]), axis=1) < 1e-9 * tree.total)
        n_mismatch += int(bad.sum())
        n_queries += len(q)
    assert n_queries > 0 and n_mismatch <= n_queries * 1e-3


@settings(max_examples=200, deadline=None)
@given(
    values=st.lists(st.integers(0, 50), min_size=1, max_size=40).filter(lambda v: sum(v) > 0),
    data=st.data(),
)
def test_integer_priorities_agree_exactly(values, data):
    """Integer values make every partial sum exact, so the tree and np.cumsum must agree at every boundary."""
    v = np.array(values, np.float64)
    tree = SumTree(len(v))
    tree.update(np.arange(len(v)), v)
    total = int(v.sum())
    prefixes = data.draw(st.lists(st.integers(0, total - 1), min_size=1, max_size=20))
    q = np.array(prefixes, np.float64) + data.draw(st.sampled_from([0.0, 0.5]))
    np.testing.assert_array_equal(tree.find_prefixsum(q), brute_find(v, q))


def test_sampling_frequencies_follow_values():
    rng = np.random.default_rng(0)
    p = rng.random(50) ** 3
    p[[3, 17, 40]] = 0.0
    tree = SumTree(50)
    tree.update(np.arange(50), p)
    n = 400_000
    idx = tree.find_prefixsum(rng.random(n) * tree.total)
    freq = np.bincount(idx, minlength=50) / n
    prob = p / p.sum()
    assert freq[[3, 17, 40]].sum() == 0
    sd = np.sqrt(prob * (1 - prob) / n)
    assert np.all(np.abs(freq - prob) <= 5 * sd + 1e-12)


def test_edges_of_the_prefix_range_never_leave_the_filled_leaves():
    tree = SumTree(10)  # P = 16: leaves 10..15 are padding
    tree.update(np.arange(6), [0.0, 1.0, 0.0, 2.0, 3.0, 0.0])
    edges = np.array([0.0, 1.0, np.nextafter(1.0, 0), 3.0, np.nextafter(tree.total, 0), tree.total])
    got = tree.find_prefixsum(edges)
    np.testing.assert_array_equal(got, [1, 3, 1, 4, 4, 4])  # the total itself clamps to the last positive leaf


def test_update_rejects_bad_values_and_indices():
    tree = SumTree(4)
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([-1.0]))
    with pytest.raises(ValueError):
        tree.update(np.array([0]), np.array([np.nan]))
    with pytest.raises(IndexError):
        tree.update(np.array([4]), np.array([1.0]))


def test_state_dict_round_trip():
    rng = np.random.default_rng(1)
    a = SumTree(37)
    a.update(np.arange(37), rng.random(37))
    b = SumTree(37)
    b.load_state_dict(a.state_dict())
    q = rng.random(100) * a.total
    np.testing.assert_array_equal(a.find_prefixsum(q), b.find_prefixsum(q))
    with pytest.raises(ValueError):
        SumTree(36).load_state_dict(a.state_dict())
