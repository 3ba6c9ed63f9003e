"""Numba's ``njit`` with its machine code cached, and without the cache where it cannot be kept.

Numba keeps compiled code in ``__pycache__`` beside the source, else in the user's cache
directory; an installation where neither can be written (a read-only image on a vehicle,
a service user without a home) makes ``njit(cache=True)`` raise at import. There the
function is compiled in memory for the process instead (seconds at its first call), and a
RuntimeWarning says so once, with the remedy: point ``NUMBA_CACHE_DIR`` at a writable
directory. Used by the compiled loops of :mod:`auvgraph.model.integrator` and
:mod:`auvgraph.graph.slerp`, whose callers hand them their arrays through :func:`c_array`,
and by :mod:`auvgraph.io.plain_numbers`, which reads a file's bytes as they are
(:mod:`factors.hampel` has its own: the factors package stands alone).
"""

from __future__ import annotations

import warnings

import numpy as np
from numba import njit


def compiled(function):
    """``njit(cache=True)(function)``, or ``njit(function)`` where Numba has nowhere to cache it (one
    warning: the same text from the same line, which Python's default filter shows once)."""
    try:
        return njit(cache=True)(function)
    except RuntimeError:   # "cannot cache function …: no locator available for file …"
        warnings.warn("auvgraph: Numba has no writable place to cache its loops, which are compiled in "
                      "memory for this process; set NUMBA_CACHE_DIR to a writable directory", RuntimeWarning,
                      stacklevel=1)
        return njit(function)


def c_array(x, shape=None) -> np.ndarray:
    """A fresh, writable, C-ordered float64 copy of ``x`` (broadcast to ``shape`` if given): the one
    argument type each compiled loop is compiled for. Numba compiles again for every other array
    type, and a read-only or strided view is another type (``np.broadcast_to``'s view made the
    navigator's first keyframe compile a second version of the ODE: 5 s)."""
    x = np.asarray(x, dtype=float)
    return np.array(x if shape is None else np.broadcast_to(x, shape), order="C")
