"""Linear relations among vector variables, held in GTSAM's C++ (no Python on linearisation).

GTSAM's Python API has no built-in factor for a relation among three vector
variables (``BetweenFactorVector`` takes two). A linear relation e = Σ A_i x_i − b
needs none: a ``JacobianFactor`` holding the whitened A_i and b, wrapped in a
``LinearContainerFactor`` whose linearisation point is zero, is that relation at
every estimate (the container relinearises by shifting b by Σ A_i x_i, exactly).
It is evaluated in C++ like any built-in factor. It has no robust kernel, so it
suits definitions, process models and Gaussian priors.
"""

from __future__ import annotations

import gtsam
import numpy as np


def linear_factor(terms, sigma=None, sqrt_information=None, rhs=None) -> gtsam.LinearContainerFactor:
    """e = Σ_i A_i x_i − b for vector keys (two or three terms ``(key, A_i)``; b = ``rhs``, default 0), whitened.

    The noise is ``sigma`` (scalar or per row) or a square-root information matrix
    L⁻¹ (e ~ N(0, L Lᵀ); rows whitened as L⁻¹ e). Held by GTSAM's C++
    ``LinearContainerFactor`` around a zero linearisation point: vectors add, so the
    linear factor is the relation itself at every estimate (no Python call on
    linearisation). Gaussian: a linear factor has no robust kernel, so this is for
    definitions, process models and Gaussian priors, not for measurements that
    need one.
    """
    terms = [(int(k), np.atleast_2d(np.asarray(A, dtype=float))) for k, A in terms]
    if not 2 <= len(terms) <= 3:
        raise ValueError("linear_factor takes two or three (key, matrix) terms")
    m = terms[0][1].shape[0]
    if any(A.shape[0] != m for _, A in terms):
        raise ValueError("every term's matrix must have the same number of rows")
    if sqrt_information is None:
        sig = np.broadcast_to(np.asarray(sigma, dtype=float), (m,))
        if not np.all(sig > 0):
            raise ValueError("sigma must be positive")
        W = np.diag(1.0 / sig)
    else:
        W = np.asarray(sqrt_information, dtype=float).reshape(m, m)
    b = None if rhs is None else np.asarray(rhs, dtype=float).reshape(1, m)
    return linear_factors([[k for k, _ in terms]], [A for _, A in terms], W, b)[0]


def linear_factors(keys, blocks, sqrt_information, rhs=None) -> list:
    """Many relations of one shape at once: e_n = Σ_i A_ni x_ni − b_n, whitened by L_n⁻¹ (the factors
    :func:`linear_factor` makes one by one, for a whole stream).

    ``keys`` (N, n) ints, n = 2 or 3 terms; ``blocks``: n matrices, each (m, d_i) shared by all
    relations or (N, m, d_i); ``sqrt_information`` (m, m) or (N, m, m); ``rhs`` (N, m) or None
    (zero). The whitening is done in numpy for all N, and the factors share one zero
    linearisation point (each container keeps its own keys' zeros only)."""
    keys = np.asarray(keys, dtype=np.uint64)
    if keys.ndim != 2 or not 2 <= keys.shape[1] <= 3 or len(blocks) != keys.shape[1]:
        raise ValueError("linear_factors takes (N, 2 or 3) keys and one block per term")
    n = keys.shape[0]
    W = np.asarray(sqrt_information, dtype=float)
    mats = [np.asarray(A, dtype=float) for A in blocks]
    m = W.shape[-1]
    if any(A.shape[-2] != m for A in mats) or W.shape[-2] != m:
        raise ValueError("every term's matrix must have as many rows as the square-root information")
    # each whitened block once: (m, d) when W and A are shared by every relation, else (N, m, d); the
    # factors index it (a stream of one relation per keyframe pays no broadcast or copy)
    white = [W @ A for A in mats]
    if rhs is None:
        b = np.zeros(m)
    else:
        b = np.einsum("...ij,...j->...i", W, np.asarray(rhs, dtype=float))
    key_rows = keys.tolist()
    zero = gtsam.Values()
    for col, A in enumerate(mats):
        z = np.zeros(A.shape[-1])
        for key in dict.fromkeys(row[col] for row in key_rows):
            if not zero.exists(key):
                zero.insert(key, z)
    unit = gtsam.noiseModel.Unit.Create(m)
    jacobian, container = gtsam.JacobianFactor, gtsam.LinearContainerFactor
    if any(B.ndim == 3 and B.shape[0] != n for B in white) or b.ndim == 2 and b.shape[0] != n:
        raise ValueError("per-relation blocks, square-root information and rhs must have one entry per relation")
    terms = [(lambda i, B=B: B[i]) if B.ndim == 3 else (lambda i, B=B: B) for B in white]
    rhs_of = (lambda i: b[i]) if b.ndim == 2 else (lambda i: b)
    if keys.shape[1] == 2:
        A0, A1 = terms
        return [container(jacobian(k[0], A0(i), k[1], A1(i), rhs_of(i), unit), zero) for i, k in enumerate(key_rows)]
    A0, A1, A2 = terms
    return [container(jacobian(k[0], A0(i), k[1], A1(i), k[2], A2(i), rhs_of(i), unit), zero)
            for i, k in enumerate(key_rows)]
