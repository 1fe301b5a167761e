"""What a collection scheme needs besides the policy: the behaviour's entropy, the std scale that sets it, and the
relabel share of a success-dependent HER.

The behaviour of a scaled collection is the policy's own tanh-Gaussian with its pre-tanh standard deviation
multiplied by a factor ``c``: ``a = tanh(mu + c * sigma * eps) * scale + bias``. Its entropy at a state is estimated
as train.csv's policy entropy is, ``-mean log pi_c(a | s)`` over draws ``a ~ pi_c``. :func:`matching_log_scale`
picks ``log c`` so that this estimate over a set of reference states meets a target entropy.

Method (stated once here): the noise ``eps`` is drawn once per choice from the caller's own generator (never a
training stream) and held fixed while ``c`` varies (common random numbers), which makes the estimate ``H(log c)`` a
smooth function of ``log c``. ``H`` rises with ``c`` (4 nats per unit of ``log c`` for a 4-D Gaussian) until the
tanh squash saturates, and falls beyond (the mass piles up at the action bounds), so it is not monotone over the
whole range: ``H`` is first evaluated on a grid of ``log c`` values, the first grid point at or above the target
is taken (the rising branch, the smallest such scale), and the bracket below it is bisected. A target above the
largest value on the grid (the squash bounds the entropy) gets the grid's argmax; one below the value at the
lowest scale gets the lowest scale. Everything is float64 numpy; nothing here draws random numbers.

Knows nothing about files, configs or FetchReach.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

_HALF_LOG_2PI = 0.5 * math.log(2.0 * math.pi)
LOG_SCALE_RANGE = (-8.0, 4.0)
"""The ``log c`` interval searched by :func:`matching_log_scale` (c from 3e-4 to 55)."""
GRID_POINTS = 49
"""Grid points over :data:`LOG_SCALE_RANGE` (a step of 0.25 in ``log c``: 1 nat of a 4-D Gaussian's entropy)."""
BISECTIONS = 30
"""Bisection steps inside the bracketing grid cell (its width shrinks to 0.25 / 2**30)."""


def tanh_gaussian_entropy(
    mean: np.ndarray, log_std: np.ndarray, eps: np.ndarray, log_scale: float, action_scale: np.ndarray
) -> float:
    """``-mean log pi_c(a | s)`` with ``a = tanh(mean + exp(log_std + log_scale) * eps) * action_scale + bias``.

    ``mean``, ``log_std``: ``(n, A)`` the policy's pre-tanh mean and log-std at ``n`` states; ``eps``: ``(n, M, A)``
    standard normal draws (``M`` per state); ``log_scale``: ``log c``; ``action_scale``: ``(A,)``. The
    log-density is the one :func:`agents.networks.squashed_gaussian` computes, in float64.
    """
    ls = np.asarray(log_std, np.float64)[:, None, :] + log_scale
    u = np.asarray(mean, np.float64)[:, None, :] + np.exp(ls) * eps
    log_prob = (-0.5 * eps**2 - ls - _HALF_LOG_2PI).sum(-1)
    # log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)), softplus(x) = logaddexp(0, x)
    log_prob -= (2.0 * (math.log(2.0) - u - np.logaddexp(0.0, -2.0 * u))).sum(-1)
    log_prob -= np.log(np.asarray(action_scale, np.float64)).sum()
    return float(-log_prob.mean())


def matching_log_scale(
    mean: np.ndarray, log_std: np.ndarray, target: float, eps: np.ndarray, action_scale: np.ndarray
) -> tuple[float, float]:
    """``(log c, H)``: the log std scale whose entropy estimate meets ``target`` (nats), and that estimate.

    Shapes as in :func:`tanh_gaussian_entropy`; the method is the module docstring's (grid over
    :data:`LOG_SCALE_RANGE`, then bisection of the first bracket on the rising branch).
    """
    if not math.isfinite(target):
        raise ValueError(f"the target entropy must be a finite number, got {target}")
    eps = np.asarray(eps, np.float64)

    def H(s: float) -> float:
        return tanh_gaussian_entropy(mean, log_std, eps, s, action_scale)

    grid = np.linspace(*LOG_SCALE_RANGE, GRID_POINTS)
    values = np.array([H(float(s)) for s in grid])
    above = np.flatnonzero(values >= target)
    if len(above) == 0:  # unreachable: the tanh squash bounds the entropy; take the widest behaviour there is
        i = int(np.argmax(values))
        return float(grid[i]), float(values[i])
    i = int(above[0])
    if i == 0:
        return float(grid[0]), float(values[0])
    lo, hi = float(grid[i - 1]), float(grid[i])  # H(lo) < target <= H(hi)
    for _ in range(BISECTIONS):
        mid = 0.5 * (lo + hi)
        if H(mid) >= target:
            hi = mid
        else:
            lo = mid
    s = 0.5 * (lo + hi)
    return s, H(s)


def schedule_value(values: np.ndarray, episode: int, episodes: int) -> float:
    """A schedule ``values (E,)`` (its points at episodes 1..E of a run of E episodes) read at ``episode`` of a
    run of ``episodes``, by the fraction of the run: position ``episode * E / episodes`` (1-based), linearly
    interpolated between the neighbouring points and held at the ends."""
    values = np.asarray(values, np.float64)
    E = len(values)
    if E == 0:
        raise ValueError("an empty schedule")
    pos = episode * E / episodes  # in (0, E]
    return float(np.interp(pos, np.arange(1, E + 1, dtype=np.float64), values))


def dynamic_relabel_probability(
    successes: Sequence[float], window: int = 20, high: float = 0.8, slope: float = 0.6
) -> float:
    """``high - slope * mean(successes[-window:])``: the relabel probability of a success-dependent HER.

    ``successes``: the training episodes' successes so far (0 or 1 each, the last one the current episode's);
    with none, ``high``. With the defaults: 0.8 while nothing succeeds, 0.2 once the last 20 episodes all do.
    """
    recent = [float(s) for s in list(successes)[-window:]] if window > 0 else []
    if not recent:
        return float(high)
    return float(high - slope * (sum(recent) / len(recent)))
