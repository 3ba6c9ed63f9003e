"""The running median and robust scale of :func:`factors.imu.hampel_gate`, compiled by Numba.

One pass over a padded column keeps its window sorted (one deletion and one insertion
per sample), so the window median is the middle element, and the scale's order statistic
of |a_j − m_i| is found by merging outwards from the median (the window is sorted around
it): O(window) per sample, no partition, no copy of the windows. The numbers are those
of a sort of every window (the median is an element of the window; the deviations are
the same subtractions), which ``tests/test_factors_imu.py`` checks against a sort-based
reference.

Why compiled: the navigator gates ~125 samples every other keyframe, where the
partition of sliding windows was mostly NumPy call overhead: the gate went from ~0.43 to
~0.12 ms a run, this loop ~0.01 ms of it (docs/online.md, "Compiled loops"). Imported where it is used: Numba loads in ~0.2 s, and
compiles once per installation (the machine code is cached).
"""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit


def _compiled(function):
    """``njit(cache=True)``, or in memory where Numba has nowhere to cache it (auvgraph.compiled's rule)."""
    try:
        return njit(cache=True)(function)
    except RuntimeError:   # no writable __pycache__ nor user cache directory (one warning: same text, same line)
        warnings.warn("factors.hampel: Numba has no writable place to cache its loops, which are compiled in "
                      "memory for this process; set NUMBA_CACHE_DIR to a writable directory", RuntimeWarning,
                      stacklevel=1)
        return njit(function)


@_compiled
def _insert(s: np.ndarray, m: int, v: float) -> None:
    """Insert v into the sorted s[:m] (s has room for m + 1)."""
    lo, hi = 0, m
    while lo < hi:
        mid = (lo + hi) // 2
        if s[mid] <= v:
            lo = mid + 1
        else:
            hi = mid
    for j in range(m, lo, -1):
        s[j] = s[j - 1]
    s[lo] = v


@_compiled
def _remove(s: np.ndarray, m: int, v: float) -> None:
    """Remove one element equal to v from the sorted s[:m]."""
    lo, hi = 0, m - 1
    while lo < hi:
        mid = (lo + hi) // 2
        if s[mid] < v:
            lo = mid + 1
        else:
            hi = mid
    for j in range(lo, m - 1):
        s[j] = s[j + 1]


@_compiled
def _padded(col: np.ndarray, half: int) -> np.ndarray:
    """``np.pad(col, half, mode="reflect")``, or ``"edge"`` when the column is not longer than half."""
    n = len(col)
    out = np.empty(n + 2 * half)
    out[half:half + n] = col
    for j in range(half):
        if n > half:
            out[half - 1 - j] = col[j + 1]
            out[half + n + j] = col[n - 2 - j]
        else:
            out[half - 1 - j] = col[0]
            out[half + n + j] = col[n - 1]
    return out


@_compiled
def running_median_flags(col: np.ndarray, window: int, rank: int, to_sigma: float, n_sigmas: float,
                         min_scale: float, floor: float, medians: np.ndarray, flagged: np.ndarray) -> None:
    """For each sample i of a column (finite values; its edges reflected by window // 2):
    ``medians[i]`` the median of its centred window, ``flagged[i]`` whether
    |a_i − m_i| > n_sigmas · max(s_i, min_scale) with s_i = to_sigma · the ``rank``-th
    smallest |a_j − m_i| of the window; a deviation within ``floor`` (n_sigmas · min_scale)
    is never flagged, so its scale is not computed."""
    half = window // 2
    n = len(col)
    padded = _padded(col, half)
    s = np.empty(window + 1)
    for j in range(window):
        _insert(s, j, padded[j])
    for i in range(n):
        if i > 0:
            _remove(s, window, padded[i - 1])
            _insert(s, window - 1, padded[i + window - 1])
        med = s[half]
        medians[i] = med
        deviation = abs(padded[i + half] - med)
        if deviation <= floor:
            flagged[i] = False
            continue
        # the rank-th smallest |s_j − med|: merge the two sorted runs out from the median
        lo, hi = half - 1, half + 1
        d = 0.0   # the median's own deviation is the smallest
        for _ in range(rank):
            if lo >= 0 and (hi >= window or med - s[lo] <= s[hi] - med):
                d = med - s[lo]
                lo -= 1
            else:
                d = s[hi] - med
                hi += 1
        scale = to_sigma * d
        flagged[i] = deviation > n_sigmas * max(scale, min_scale)


def load() -> None:
    """Compile (first use after install) or load (from the cache) the loop now, so that a caller with
    a deadline (the navigator, before its first row) does not pay it in its first call."""
    col = np.zeros(7)
    running_median_flags(col, 5, 2, 1.0, 3.0, 1e-6, 3e-6, np.empty(7), np.empty(7, dtype=bool))
