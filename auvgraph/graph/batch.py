"""Batch smoother: Levenberg–Marquardt with QR, and marginal covariances by one QR elimination.

QR, not Cholesky (GTSAM-NOTES.md): on an AUV chain the Hessian's condition number
reaches 1e12–1e13 (tight attitude, loose horizontal position), which makes the
Cholesky factorisation of JᵀJ fail or silently mislead; QR factorises J itself,
so its conditioning enters only once.

Marginals: the graph is linearised once at the estimate and eliminated with
COLAMD ordering and ``EliminateQR`` into a Bayes tree; ``marginalCovariance(key)``
then costs a shortcut to the root per key, which stays roughly constant for a
chain's balanced tree (measured, see ``benchmarks/smoothing.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors.keys import C, X


@dataclass
class BatchSolution:
    """The smoothed estimate and what it cost."""

    values: gtsam.Values
    iterations: int
    initial_error: float
    final_error: float


def lm_params(max_iterations: int = 100, relative_tol: float = 1e-7, verbose: bool = False
              ) -> gtsam.LevenbergMarquardtParams:
    """LM parameters with the multifrontal QR linear solver.

    The relative tolerance must be tight: a horizontal offset in a direction with
    σ ≈ 4 m changes the cost by only ~1e-3 per 0.2 m, so stopping at a relative
    decrease of 1e-5 left the bluewater-500 descent 0.14 m from the converged
    solution (1e-7: 0.014 m, one more iteration)."""
    params = gtsam.LevenbergMarquardtParams()
    params.setLinearSolverType("MULTIFRONTAL_QR")
    params.setMaxIterations(int(max_iterations))
    params.setRelativeErrorTol(float(relative_tol))
    params.setAbsoluteErrorTol(1e-9)
    if verbose:
        params.setVerbosityLM("SUMMARY")
    return params


def solve_batch(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values,
                max_iterations: int = 100) -> BatchSolution:
    """Minimise Σ‖e_i‖²_Σ over all variables (LM, QR); returns the estimate and its cost."""
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm_params(max_iterations))
    e0 = graph.error(initial)
    values = optimizer.optimize()
    return BatchSolution(values=values, iterations=int(optimizer.iterations()),
                         initial_error=float(e0), final_error=float(graph.error(values)))


def bayes_tree(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.GaussianBayesTree:
    """The QR-eliminated Bayes tree of the graph linearised at ``values``."""
    return graph.linearize(values).eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD,
                                                         gtsam.EliminateQR)


def position_covariances(tree: gtsam.GaussianBayesTree, values: gtsam.Values, n_keyframes: int) -> np.ndarray:
    """(K,3,3) NED covariance of the keyframe positions.

    Pose3's tangent space is [rotation, translation] with the translation in body
    axes (p ⊕ δ = p + R δ_t), so Σ_NED = R Σ_t Rᵀ.
    """
    out = np.full((n_keyframes, 3, 3), np.nan)
    for k in range(n_keyframes):
        R = values.atPose3(X(k)).rotation().matrix()
        try:
            cov = tree.marginalCovariance(X(k))[3:6, 3:6]
        except RuntimeError:  # GTSAM's IndeterminantLinearSystemException: leave NaN
            continue
        out[k] = R @ cov @ R.T
    return out


def vector_covariances(tree: gtsam.GaussianBayesTree, keys) -> np.ndarray:
    """(N,3,3) marginal covariance of 3-vector variables (velocities or currents, NED)."""
    keys = list(keys)
    out = np.full((len(keys), 3, 3), np.nan)
    for i, key in enumerate(keys):
        try:
            out[i] = tree.marginalCovariance(key)
        except RuntimeError:  # nearly indeterminate (e.g. an unobserved layer): leave NaN
            continue
    return out


def current_covariances(tree: gtsam.GaussianBayesTree, layer_states) -> np.ndarray:
    """(S,3,3) NED covariance of the current-layer states."""
    return vector_covariances(tree, [C(int(s)) for s in layer_states])
