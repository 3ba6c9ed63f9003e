"""Batch smoother: Gauss–Newton (LM as fallback) with QR, and marginal covariances in one pass.

QR, not Cholesky (GTSAM-NOTES.md): on an AUV chain the Hessian's condition number
reaches 1e12–1e13 (tight attitude, loose horizontal position), which makes the
Cholesky factorisation of JᵀJ fail or silently mislead; QR factorises J itself,
so its conditioning enters only once.

Solver. Each iteration linearises the graph, eliminates it with COLAMD ordering
and ``EliminateQR`` into a Bayes tree and takes the full Gauss–Newton step
δ = argmin ‖A δ − b‖². GTSAM's LM does the same elimination plus a damping prior
on every variable (15 000 extra factors on bluewater-1h): 2.0 s per iteration
against 1.4 s for the plain step, and it needs as many iterations here, because
the initial values are a dead reckoning close enough for the full step. An
iteration that raises the cost (a poor start) hands over to LM from the best
estimate so far. Convergence is judged on the step, not only on the cost: the
robust (Huber) weights make the last iterations converge linearly in the cost's
sixth digit, while every state has stopped moving (``step_tol``).

Marginals: the Bayes tree of the last linearisation is kept in the solution
(:attr:`BatchSolution.tree`); :func:`marginal_covariances` recovers the marginal
of every requested key in one top-down pass over its cliques (the covariance
recursion of a square-root information smoother), instead of one shortcut to the
root per key.
"""

from __future__ import annotations

import contextlib
import ctypes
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
    tree: gtsam.GaussianBayesTree | None = None  # QR Bayes tree at the last linearisation point
    method: str = "gauss-newton"                 # "gauss-newton", or "levenberg-marquardt" after a fallback
    converged: bool = True                       # stopped on its tests, not on the iteration limit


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


def solve_batch(graph: gtsam.NonlinearFactorGraph, initial: gtsam.Values, max_iterations: int = 100,
                step_tol: float = 0.02, relative_tol: float = 1e-7, method: str = "gauss-newton"
                ) -> BatchSolution:
    """Minimise Σ‖e_i‖²_Σ over all variables (Gauss–Newton with QR; LM with ``method="lm"``).

    Gauss–Newton stops when no tangent-space component of the step exceeds
    ``step_tol`` (SI units: 2 cm, 2 cm/s, 0.02 rad; on bluewater-1h the estimate
    then lies within 4 mm of LM's at relative tolerance 1e-7, one to two
    iterations earlier), or when the cost decreases by less than ``relative_tol``.
    A step that raises the cost is discarded and LM finishes from the best estimate.
    """
    e0 = float(graph.error(initial))
    if method in ("lm", "levenberg-marquardt"):
        return _solve_lm(graph, initial, e0, max_iterations)
    if method != "gauss-newton":
        raise ValueError(f"method must be 'gauss-newton' or 'lm', not {method!r}")
    values, error = initial, e0
    tree = None
    converged = False
    for iteration in range(1, int(max_iterations) + 1):
        tree = bayes_tree(graph, values)
        delta = tree.optimize()
        candidate = values.retract(delta)
        new_error = float(graph.error(candidate))
        if not np.isfinite(new_error) or new_error > error * (1.0 + 1e-12):
            sol = _solve_lm(graph, values, e0, max_iterations)
            sol.iterations += iteration
            return sol
        step = float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0
        decrease = error - new_error
        values, error = candidate, new_error
        if step <= step_tol or decrease <= relative_tol * error:
            converged = True
            break
    return BatchSolution(values=values, iterations=iteration, initial_error=e0, final_error=error,
                         tree=tree, method="gauss-newton", converged=converged)


def _solve_lm(graph, initial, e0: float, max_iterations: int) -> BatchSolution:
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm_params(max_iterations))
    values = optimizer.optimize()
    return BatchSolution(values=values, iterations=int(optimizer.iterations()), initial_error=e0,
                         final_error=float(graph.error(values)), tree=None, method="levenberg-marquardt",
                         converged=int(optimizer.iterations()) < int(max_iterations))


def bayes_tree(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.GaussianBayesTree:
    """The QR-eliminated Bayes tree of the graph linearised at ``values``."""
    return graph.linearize(values).eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD,
                                                         gtsam.EliminateQR)


def marginal_covariances(tree: gtsam.GaussianBayesTree, keys) -> dict[int, np.ndarray]:
    """Marginal covariance (tangent space) of each of ``keys``, by one pass over the cliques.

    Each clique holds the conditional R x_F + S x_S = d (frontal F, separator S,
    QR-whitened, so x_F = R⁻¹(d − S x_S) + R⁻¹ n with n ~ N(0, I)). Going from the
    roots down, with Σ_SS taken from the parent clique's joint covariance (the
    separator lies in the parent's frontal ∪ separator variables)::

        Σ_FS = −R⁻¹ S Σ_SS,     Σ_FF = R⁻¹ R⁻ᵀ + R⁻¹ S Σ_SS Sᵀ R⁻ᵀ

    (the recursion of a square-root information smoother; Kaess & Dellaert's
    covariance recovery). Cost: one small dense product per clique; a parent's
    joint is dropped once its last child is done, so memory stays at one
    root-to-leaf path of cliques. A key missing from the tree, or a clique whose R
    is singular, is left out of the returned dict (the caller reports NaN).
    """
    wanted = {int(k) for k in keys}
    if not wanted:
        return {}
    with single_threaded_blas():
        return _marginal_covariances(tree, wanted)


def _marginal_covariances(tree, wanted: set[int]) -> dict[int, np.ndarray]:
    dims = _KeyDims(tree.optimize())
    cliques: dict[int, object] = {}
    frontals: dict[int, list[int]] = {}
    parent_of: dict[int, int | None] = {}
    located: set[int] = set()
    for key in sorted(wanted):
        if key in located or not dims.exists(key):
            continue
        clique = tree[key]
        cid = int(clique.conditional().firstFrontalKey())
        # register the clique and its ancestors up to one already known
        while cid not in cliques:
            cliques[cid] = clique
            frontals[cid] = _frontal_keys(clique.conditional(), dims)
            located.update(frontals[cid])
            parent = None if clique.isRoot() else clique.parent()
            if parent is None:
                parent_of[cid] = None
                break
            pid = int(parent.conditional().firstFrontalKey())
            parent_of[cid] = pid
            clique, cid = parent, pid
    children: dict[int, list[int]] = {cid: [] for cid in cliques}
    roots = []
    for cid, parent in parent_of.items():
        (roots if parent is None else children[parent]).append(cid)

    out: dict[int, np.ndarray] = {}
    joint: dict[int, tuple[np.ndarray, dict[int, slice]]] = {}
    pending = {cid: len(ch) for cid, ch in children.items()}
    stack = list(roots)
    while stack:
        cid = stack.pop()
        parent = parent_of[cid]
        cond = cliques[cid].conditional()
        block = _clique_joint(cond, dims, None if parent is None else joint.get(parent))
        if block is not None:
            cov, offsets = block
            for key in frontals[cid]:
                if key in wanted:
                    out[key] = cov[offsets[key], offsets[key]].copy()
            if children[cid]:
                joint[cid] = block
        if parent is not None:
            pending[parent] -= 1
            if pending[parent] == 0:
                joint.pop(parent, None)
        stack.extend(children[cid])
    return out


_OPENBLAS_THREAD_SYMBOLS = (("scipy_openblas_get_num_threads64_", "scipy_openblas_set_num_threads64_"),
                            ("scipy_openblas_get_num_threads", "scipy_openblas_set_num_threads"),
                            ("openblas_get_num_threads", "openblas_set_num_threads"))


def _loaded_openblas() -> list:
    """(get, set) thread-count functions of every OpenBLAS loaded in this process."""
    found = []
    try:
        with open("/proc/self/maps") as maps:
            paths = sorted({line.split()[-1] for line in maps if "openblas" in line and "/" in line})
    except OSError:  # not Linux: leave BLAS threading alone
        return found
    for path in paths:
        try:
            lib = ctypes.CDLL(path)
        except OSError:
            continue
        for get_name, set_name in _OPENBLAS_THREAD_SYMBOLS:
            if hasattr(lib, get_name) and hasattr(lib, set_name):
                found.append((getattr(lib, get_name), getattr(lib, set_name)))
                break
    return found


@contextlib.contextmanager
def single_threaded_blas():
    """Run the enclosed block with one OpenBLAS thread, then restore the thread count.

    The clique products are small (≤ 150×150); OpenBLAS splits them over threads
    anyway, and on a loaded 2-core machine each split waits for a busy core:
    bluewater-1h position marginals took 75 s with the default threads and 2.4 s
    with one (2000 keyframes: 8.5 s vs 0.6 s)."""
    libs = _loaded_openblas()
    previous = [get() for get, _ in libs]
    for _, set_threads in libs:
        set_threads(1)
    try:
        yield
    finally:
        for (_, set_threads), n in zip(libs, previous):
            set_threads(int(n))


class _KeyDims:
    """Tangent dimension of each key, read from a VectorValues of the tree (e.g. its solution)."""

    def __init__(self, delta: gtsam.VectorValues) -> None:
        self._delta = delta
        self._dims: dict[int, int] = {}

    def exists(self, key: int) -> bool:
        return bool(self._delta.exists(key))

    def __getitem__(self, key: int) -> int:
        d = self._dims.get(key)
        if d is None:
            d = self._dims[key] = int(np.asarray(self._delta.at(key)).size)
        return d


def _frontal_keys(cond, dims) -> list[int]:
    """The conditional's frontal keys (its keys come frontal first, then the separator)."""
    n = cond.R().shape[0]
    keys, total = [], 0
    for key in cond.keys():
        if total >= n:
            break
        keys.append(int(key))
        total += dims[int(key)]
    return keys


def _clique_joint(cond, dims, parent_block):
    """Joint covariance of a clique's frontal and separator variables (see marginal_covariances)."""
    R = np.asarray(cond.R(), dtype=float)
    S = np.asarray(cond.S(), dtype=float)
    model = cond.get_model()
    if model is not None:
        sig = np.asarray(model.sigmas(), dtype=float)
        if np.any(sig <= 0) or not np.all(np.isfinite(sig)):
            return None  # a constrained row: no finite covariance from this clique
        R = R / sig[:, None]
        S = S / sig[:, None]
    keys = [int(k) for k in cond.keys()]
    nF = R.shape[0]
    diag = np.abs(np.diag(R))
    if diag.size and (diag.min() <= 1e-12 * max(diag.max(), 1.0)):
        return None
    from scipy.linalg import solve_triangular  # imported here: the solving path starts faster

    R_inv = solve_triangular(R, np.eye(nF), lower=False)
    offsets: dict[int, slice] = {}
    pos = 0
    for key in keys:
        offsets[key] = slice(pos, pos + dims[key])
        pos += dims[key]
    nS = pos - nF
    cov = np.empty((pos, pos))
    if nS == 0:
        cov[:] = R_inv @ R_inv.T
        return cov, offsets
    if parent_block is None:
        return None
    p_cov, p_off = parent_block
    idx = np.concatenate([np.arange(p_off[k].start, p_off[k].stop) for k in keys if offsets[k].start >= nF])
    S_SS = p_cov[np.ix_(idx, idx)]
    A = R_inv @ S
    S_FS = -A @ S_SS
    cov[:nF, :nF] = R_inv @ R_inv.T - S_FS @ A.T
    cov[:nF, nF:] = S_FS
    cov[nF:, :nF] = S_FS.T
    cov[nF:, nF:] = S_SS
    return cov, offsets


def position_covariances(tree: gtsam.GaussianBayesTree, values: gtsam.Values, n_keyframes: int) -> np.ndarray:
    """(K,3,3) NED covariance of the keyframe positions.

    Pose3's tangent space is [rotation, translation] with the translation in body
    axes (p ⊕ δ = p + R δ_t), so Σ_NED = R Σ_t Rᵀ. Keyframes whose marginal cannot
    be computed (nearly indeterminate) are NaN.
    """
    out = np.full((n_keyframes, 3, 3), np.nan)
    cov = marginal_covariances(tree, [X(k) for k in range(n_keyframes)])
    for k in range(n_keyframes):
        block = cov.get(int(X(k)))
        if block is None:
            continue
        R = values.atPose3(X(k)).rotation().matrix()
        out[k] = R @ block[3:6, 3:6] @ R.T
    return out


def vector_covariances(tree: gtsam.GaussianBayesTree, keys) -> np.ndarray:
    """(N,3,3) marginal covariance of 3-vector variables (velocities or currents, NED)."""
    keys = [int(k) for k in keys]
    out = np.full((len(keys), 3, 3), np.nan)
    cov = marginal_covariances(tree, keys)
    for i, key in enumerate(keys):
        if key in cov:
            out[i] = cov[key]
    return out


def current_covariances(tree: gtsam.GaussianBayesTree, layer_states) -> np.ndarray:
    """(S,3,3) NED covariance of the current-layer states."""
    return vector_covariances(tree, [C(int(s)) for s in layer_states])
