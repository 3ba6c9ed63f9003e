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
    b = np.zeros(m) if rhs is None else np.asarray(rhs, dtype=float).reshape(m)
    blocks = [x for k, A in terms for x in (k, W @ A)]
    jac = gtsam.JacobianFactor(*blocks, W @ b, gtsam.noiseModel.Unit.Create(m))
    zero = gtsam.Values()
    for k, A in terms:
        zero.insert(k, np.zeros(A.shape[1]))
    return gtsam.LinearContainerFactor(jac, zero)
