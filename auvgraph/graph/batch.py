"""Batch smoother: Gauss–Newton (LM as fallback), Cholesky steps checked by QR, and marginal
covariances in one pass.

QR for the result, not Cholesky alone (GTSAM-NOTES.md): on an AUV chain the
Hessian's condition number reaches 1e12–1e13 (tight attitude, loose horizontal
position), which can make the Cholesky factorisation of JᵀJ fail or silently
mislead; QR factorises J itself, so its conditioning enters only once.

Solver. Each iteration linearises the graph, eliminates it in the COLAMD
ordering (computed once: the structure is the same at every linearisation) into
a Bayes tree and takes the full Gauss–Newton step δ = argmin ‖A δ − b‖². The
iterations until convergence eliminate by **Cholesky** (GTSAM's
EliminatePreferCholesky; bluewater-1h: about 1 s per elimination against 4–6 s
for multifrontal QR on the same tree, and the step agrees with QR's to 0.2 mm
from the dead-reckoned start). Scaling the variables first would not change
that: a Cholesky factorisation's rounding errors are those of the optimally
diagonally scaled matrix already (van der Sluis), so what remains is the
conditioning that no scaling removes. So the point where Cholesky's steps
stop (step ≤ ``step_tol``) is **checked by one QR elimination**: if its step is
within ``step_tol`` too, that is the result, and the QR tree, linearised at the
result, gives the marginals; if not, QR iterations follow. The Cholesky steps up to
that point are taken by GTSAM's ``GaussNewtonOptimizer.iterate()`` (the same
linearise → eliminate → retract, in C++; ~15 % less time than the same calls made
from Python), the later eliminations from Python, which keeps their trees. An indeterminate
Cholesky factorisation, or a Cholesky step that raises the cost, hands over to
QR at once; a QR step that raises the cost hands over to LM from the best
estimate so far. GTSAM's LM does the same elimination plus a damping prior on
every variable (15 000 extra factors on bluewater-1h) and needs as many
iterations here, because the initial values are a dead reckoning close enough
for the full step. Convergence is judged on the step, not only on the cost: the
robust (Huber) weights make the last iterations converge linearly in the cost's
sixth digit, while every state has stopped moving.

Marginals: the Bayes tree of the QR check is kept in the solution
(:attr:`BatchSolution.tree`); :func:`marginal_covariances` recovers the marginal
of every requested key in one top-down pass over its cliques in square-root form
(the recursion of a square-root information smoother), handing on from each
clique only the rows its children and the caller need, instead of one shortcut
to the root per key.
"""

from __future__ import annotations

import contextlib
import ctypes
import weakref
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.keys import X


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
    cholesky_iterations: int = 0                 # of ``iterations``, those eliminated by Cholesky (the rest: QR)
    ordering: gtsam.Ordering | None = None        # the elimination ordering of the Gauss–Newton steps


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
                step_tol: float = 0.02, relative_tol: float = 1e-7, method: str = "gauss-newton",
                cholesky: bool = True, check: str = "qr",
                ordering: gtsam.Ordering | None = None) -> BatchSolution:
    """Minimise Σ‖e_i‖²_Σ over all variables (Gauss–Newton; LM with ``method="lm"``).

    Gauss–Newton stops when no tangent-space component of a **QR** step exceeds
    ``step_tol`` (SI units: 2 cm, 2 cm/s, 0.02 rad; on bluewater-1h the estimate
    then lies within 4 mm of LM's at relative tolerance 1e-7, one to two
    iterations earlier), or when the cost decreases by less than ``relative_tol``.
    With ``cholesky`` (the default) the iterations until then eliminate by
    Cholesky (:func:`cholesky_tree`, about 5× cheaper than QR here), and the
    final ones by QR: see the module docstring. A step that raises the cost is
    discarded (a Cholesky one is redone by QR; a QR one hands over to LM from the
    best estimate so far).

    ``check="cholesky"``: the point where Cholesky's steps stop is checked by one more
    Cholesky elimination instead of QR, and that tree (linearised at the result) is
    the solution's: for a solve whose marginals only need a fraction of their own
    size in accuracy (the false-lock pre-pass), the QR elimination (about 6× a
    Cholesky one) is saved. ``check="none"``: that point is the result, without a
    tree (for a re-solve whose covariances come from elsewhere: the calibration hold).

    ``ordering``: the elimination ordering (None: COLAMD of the graph, 0.06 s on
    bluewater-1h); the solution's ``ordering`` is the one used, valid for any graph on the
    same keys (the calibration hold's re-solve takes the free solve's).
    """
    if check not in ("qr", "cholesky", "none"):
        raise ValueError(f"check must be 'qr', 'cholesky' or 'none', not {check!r}")
    if method in ("lm", "levenberg-marquardt"):
        return _solve_lm(graph, initial, float(graph.error(initial)), max_iterations)
    if method != "gauss-newton":
        raise ValueError(f"method must be 'gauss-newton' or 'lm', not {method!r}")
    tree = None
    converged = False
    use_cholesky = bool(cholesky)
    certify = False        # the next QR elimination checks a point Cholesky judged converged
    iteration = cholesky_steps = 0
    by_qr = checking = False
    if use_cholesky and int(max_iterations) > 0:
        ordering = graph.orderingCOLAMD() if ordering is None else ordering
        fast = _cholesky_steps(graph, initial, ordering, int(max_iterations), step_tol, relative_tol, check)
        values, error, e0, iteration, cholesky_steps, use_cholesky, certify = fast
        converged = certify and check == "none"   # unchecked: where Cholesky's steps stop is the result
    else:
        e0 = float(graph.error(initial))
        values, error = initial, e0
    while not converged and iteration < int(max_iterations):
        iteration += 1
        tree = delta = None   # the last iteration's tree and step: freed before this one's are made
        checking = certify     # this elimination checks a point Cholesky judged converged
        linear = graph.linearize(values)
        if ordering is None:
            ordering = _colamd(linear)
        by_qr = not use_cholesky
        if use_cholesky:
            tree = cholesky_tree(linear, ordering)
            if tree is None:   # indeterminate to Cholesky: QR from here on
                use_cholesky, by_qr = False, True
        if by_qr:
            tree = qr_tree(linear, ordering)
        del linear
        delta = tree.optimize()
        step = float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0
        if certify:
            certify = False
            if step <= step_tol:   # the check agrees: converged here, and the tree is linearised at the result
                converged = True
                break
        candidate = values.retract(delta)
        new_error = float(graph.error(candidate))
        if not np.isfinite(new_error) or new_error > error * (1.0 + 1e-12):
            if not by_qr:
                use_cholesky = False   # redo this step by QR
                continue
            sol = _solve_lm(graph, values, e0, max_iterations)
            sol.iterations += iteration
            return sol
        cholesky_steps += int(not by_qr)
        decrease = error - new_error
        values, error = candidate, new_error
        if step <= step_tol or decrease <= relative_tol * error:
            if by_qr or checking or check == "none":
                converged = True
                break
            certify = True
            use_cholesky = check == "cholesky"
    kept = by_qr or checking   # the tree of a final QR elimination, or of the Cholesky check
    if kept and tree is not None:
        _tree_index(tree, delta)   # the marginal passes read the tree's dimensions from this step
    return BatchSolution(values=values, iterations=iteration, initial_error=e0, final_error=error,
                         tree=tree if kept else None, method="gauss-newton", converged=converged,
                         cholesky_iterations=cholesky_steps, ordering=ordering)


def _cholesky_steps(graph, initial, ordering, max_iterations: int, step_tol: float, relative_tol: float, check: str):
    """The Cholesky steps of :func:`solve_batch` until the point they stop (or one fails), each
    taken by ``GaussNewtonOptimizer.iterate()`` in C++: the same linearise → eliminate
    (multifrontal Cholesky, ``ordering``) → retract as the loop of :func:`solve_batch`, ~15 %
    less time than driving those calls from Python (bluewater-1h: 6 steps 3.3 → 2.9 CPU s;
    GTSAM's own optimizer 2.7). The step's size is read back as the tangent distance between
    the iterates. Returns (values, error, initial error, iterations, Cholesky steps, whether
    Cholesky continues, whether the next elimination is the check), the state
    :func:`solve_batch`'s loop goes on from; a step Cholesky finds indeterminate is left to it
    (not counted), one that raises the cost is discarded and counted, as there."""
    params = gtsam.GaussNewtonParams()
    params.setLinearSolverType("MULTIFRONTAL_CHOLESKY")
    params.setOrdering(ordering)
    params.setMaxIterations(max_iterations)
    params.setRelativeErrorTol(0.0)
    params.setAbsoluteErrorTol(0.0)
    params.setErrorTol(0.0)
    optimizer = gtsam.GaussNewtonOptimizer(graph, initial, params)
    values = initial
    e0 = error = float(optimizer.error())
    iteration = steps = 0
    while iteration < max_iterations:
        try:
            optimizer.iterate()
        except RuntimeError as exc:
            if "ndeterminant" in str(exc) or "ndeterminate" in str(exc):
                return values, error, e0, iteration, steps, False, False   # QR from here on
            raise
        iteration += 1
        new_error = float(optimizer.error())
        candidate = gtsam.Values(optimizer.values())   # a copy: the optimizer replaces its own
        if not np.isfinite(new_error) or new_error > error * (1.0 + 1e-12):
            return values, error, e0, iteration, steps, False, False      # redone by QR
        delta = values.localCoordinates(candidate)
        step = float(np.max(np.abs(delta.vector()))) if delta.size() else 0.0
        steps += 1
        decrease = error - new_error
        values, error = candidate, new_error
        if step <= step_tol or decrease <= relative_tol * error:
            return values, error, e0, iteration, steps, check == "cholesky", True
    return values, error, e0, iteration, steps, True, False


def _colamd(linear: gtsam.GaussianFactorGraph) -> gtsam.Ordering:
    """The COLAMD ordering of a linearised graph (the same for every linearisation of one graph)."""
    return gtsam.Ordering.ColamdGaussianFactorGraph(linear)


def qr_tree(linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering | None = None) -> gtsam.GaussianBayesTree:
    """Multifrontal QR elimination (COLAMD unless ``ordering`` is given), each clique's conditional
    kept in its own rows only.

    GTSAM's ``EliminateQR`` stacks every factor of a clique into one matrix, triangularises it and
    hands the conditional a copy of the whole stack, of which it uses the frontal rows. The tree
    then holds about ten times what its conditionals are (bluewater-1h: 0.47 GB resident for
    0.038 GB of R, S and d). :func:`_compact_qr` copies each conditional's rows into one of their
    own size as it is made, so the stack is freed with the clique's marginal: 0.07 GB, the same
    step and marginals to the bit, about 5 % more CPU where the memory is already mapped (the Python
    call per clique), and much less time on a long day, whose tree would need new pages (the 8 h
    survey's QR check: 33.7 -> 16.7 s, docs/performance.md)."""
    eliminate = _compact_qr(_key_dims(linear))
    if ordering is None:
        return linear.eliminateMultifrontal(gtsam.Ordering.OrderingType.COLAMD, eliminate)
    return linear.eliminateMultifrontal(ordering, eliminate)


def _key_dims(linear: gtsam.GaussianFactorGraph) -> dict[int, int]:
    """The dimension of every variable of a linear graph."""
    gradient = linear.gradientAtZero()
    return {int(k): int(gradient.dim(k)) for k in linear.keyVector()}


def _compact_qr(dims: dict[int, int]):
    """GTSAM's QR elimination of one clique, its conditional copied into a block matrix of its own rows
    (see :func:`qr_tree`). A conditional whose noise model is not the unit one (a constrained
    factor) is kept as GTSAM made it."""
    unit = gtsam.noiseModel.Unit

    def eliminate(factors: gtsam.GaussianFactorGraph, keys: gtsam.Ordering):
        conditional, marginal = gtsam.EliminateQR(factors, keys)
        model = conditional.get_model()
        if model is not None and not isinstance(model, unit):
            return conditional, marginal
        frontal_and_separator = conditional.keys()
        block = gtsam.VerticalBlockMatrix([dims[k] for k in frontal_and_separator],
                                          conditional.augmentedJacobian(), True)
        return gtsam.GaussianConditional(frontal_and_separator, keys.size(), block), marginal

    return eliminate


def cholesky_tree(linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering) -> gtsam.GaussianBayesTree | None:
    """Multifrontal Cholesky elimination (GTSAM's default, EliminatePreferCholesky), or None
    where GTSAM finds the normal equations indeterminate."""
    try:
        return linear.eliminateMultifrontal(ordering)
    except RuntimeError as exc:
        if "ndeterminant" in str(exc) or "ndeterminate" in str(exc):
            return None
        raise


def _solve_lm(graph, initial, e0: float, max_iterations: int) -> BatchSolution:
    optimizer = gtsam.LevenbergMarquardtOptimizer(graph, initial, lm_params(max_iterations))
    values = optimizer.optimize()
    return BatchSolution(values=values, iterations=int(optimizer.iterations()), initial_error=e0,
                         final_error=float(graph.error(values)), tree=None, method="levenberg-marquardt",
                         converged=int(optimizer.iterations()) < int(max_iterations))


def bayes_tree(graph: gtsam.NonlinearFactorGraph, values: gtsam.Values) -> gtsam.GaussianBayesTree:
    """The QR-eliminated Bayes tree of the graph linearised at ``values``."""
    return qr_tree(graph.linearize(values))


def marginal_covariances(tree: gtsam.GaussianBayesTree, keys) -> dict[int, np.ndarray]:
    """Marginal covariance (tangent space) of each of ``keys``, by one pass over the cliques.

    Each clique holds the conditional R x_F + S x_S = d (frontal F, separator S,
    QR-whitened, so x_F = R⁻¹(d − S x_S) + R⁻¹ n with n ~ N(0, I)). Going from the
    roots down, with x_S = L_S z taken from the parent clique's square root (the
    separator lies in the parent's frontal ∪ separator variables)::

        [x_F; x_S] = [−R⁻¹ S L_S, R⁻¹; L_S, 0] [z; n]

    (the covariance Σ_FF = R⁻¹ R⁻ᵀ + R⁻¹ S Σ_SS Sᵀ R⁻ᵀ of Kaess & Dellaert's
    covariance recovery, kept as a square root L, Σ = L Lᵀ, positive semi-definite
    by construction: the covariance form of the same recursion lost every digit on
    long chains, bluewater-1h: negative position variances at 236 keyframes, others
    off by 10⁵). Each clique keeps only the rows of its wanted keys and of its
    children's separators. Each clique adds its frontal dimension's columns; the
    root is compressed (one QR of its transpose, to as many columns as rows) only
    once it has more than ``_COMPRESS_RATIO`` times as many columns as rows, since
    a QR at every clique removed only those few columns at most of the pass's cost;
    leaves are not compressed. A parent's root is dropped once its last child is
    done, so memory stays at one root-to-leaf path of cliques. What the pass reads
    of the tree's structure is kept for the next call on the same tree
    (:class:`_TreeIndex`). A key missing from the tree, or a clique whose R is
    singular, is left out of the returned dict (the caller reports NaN).
    """
    wanted = {int(k) for k in keys}
    if not wanted:
        return {}
    with single_threaded_blas():
        return _marginal_covariances(tree, wanted)


def _marginal_covariances(tree, wanted: set[int]) -> dict[int, np.ndarray]:
    from scipy.linalg.lapack import dgeqrf, dtrtri  # imported here: the solving path starts faster

    index = _tree_index(tree)
    cond_of, frontal_of, separator_of = index.cond, index.frontal, index.separator
    parent_of = index.cliques(wanted)   # the cliques holding a wanted key and their ancestors
    children: dict[int, list[int]] = {cid: [] for cid in parent_of}
    roots = []
    for cid, parent in parent_of.items():
        (roots if parent is None else children[parent]).append(cid)
    # the rows each clique hands on: its wanted frontal keys and its children's separators
    needed: dict[int, set[int]] = {cid: {k for k, _ in frontal_of[cid] if k in wanted} for cid in parent_of}
    for cid, parent in parent_of.items():
        if parent is not None:
            needed[parent].update(k for k, _ in separator_of[cid])

    out: dict[int, np.ndarray] = {}
    joint: dict[int, tuple[np.ndarray, dict[int, slice]]] = {}
    pending = {cid: len(ch) for cid, ch in children.items()}
    unit = gtsam.noiseModel.Unit
    stack = list(roots)
    while stack:
        cid = stack.pop()
        parent = parent_of[cid]
        kids = children[cid]
        stack.extend(kids)
        if parent is not None:
            pending[parent] -= 1
            parent_block = joint.get(parent)
            if pending[parent] == 0:
                joint.pop(parent, None)
        else:
            parent_block = None
        separator = separator_of[cid]
        if separator and parent_block is None:
            continue   # the parent has no finite joint: neither has this clique
        cond = cond_of[cid]
        whitened = _whitened(cond, unit)
        if whitened is None:
            continue  # a constrained row: no finite covariance from this clique
        R, sig = whitened
        diag = [abs(x) for x in R.diagonal().tolist()]   # a few entries: cheaper as floats
        nF = len(diag)
        if nF and not min(diag) > 1e-12 * max(max(diag), 1.0):
            continue
        R_inv, info = dtrtri(R, lower=0)
        if info != 0:
            continue
        need = needed[cid]
        offsets: dict[int, slice] = {}
        f_idx, pos = _needed_rows(frontal_of[cid], need, offsets, 0)
        R_inv_f = R_inv if f_idx == slice(0, nF) else R_inv[f_idx]
        if not separator:
            root = R_inv_f
        else:
            S = cond.S()
            if sig is not None:
                S = S / sig[:, None]
            p_root, p_off = parent_block
            all_rows, needed_rows, pos = _separator_rows(separator, need, p_off, offsets, pos)
            nf = R_inv_f.shape[0]
            c = p_root.shape[1]
            root = np.empty((pos, c + nF))
            if needed_rows is None:   # every separator row is handed on: one gather for both
                L_S = root[nf:, :c]
                L_S[...] = p_root[all_rows]
            else:
                L_S = p_root[all_rows]
                root[nf:, :c] = p_root[needed_rows]
            np.matmul(-(R_inv_f @ S), L_S, out=root[:nf, :c])
            root[:nf, c:] = R_inv_f
            root[nf:, c:] = 0.0
        for key, _ in frontal_of[cid]:
            if key in wanted:
                rows = root[offsets[key]]
                out[key] = rows @ rows.T
        if kids:
            if root.shape[1] > _COMPRESS_RATIO * pos > 0:
                # the same covariance with as many columns as rows: L Lᵀ = rᵀ r for Lᵀ = Q r
                # (root.T of the C-ordered block is Fortran-ordered: LAPACK factors it in place)
                r = dgeqrf(root.T, overwrite_a=1)[0]
                root = np.where(_lower_mask(pos), r[:pos].T, 0.0)
            joint[cid] = (root, offsets)
    return out


def combination_covariance(tree: gtsam.GaussianBayesTree, keys, coefficients) -> np.ndarray:
    """Covariance (m, m) of Σ_i A_i x_i over ``keys`` (``coefficients``: one (m, dim x_i) matrix
    each), by one transposed triangular solve up the tree; NaN if a key is missing or a
    clique on the way is singular or constrained.

    With the tree's square-root information R (Σ = R⁻¹ R⁻ᵀ), Cov(A x) = YᵀY for Rᵀ Y = Aᵀ.
    Y is non-zero only in the cliques from the keys' own up to the root, so those alone
    are solved, each after its descendants on those paths: y_F = R_FF⁻ᵀ (a_F − Σ S_cᵀ y_c)
    over the cliques c below whose separators hold F. The same covariance as the joint
    marginal A Σ_joint Aᵀ (``jointMarginalCovariance``), without forming the joint."""
    from scipy.linalg.lapack import dtrtri  # imported here: the solving path starts faster

    keys = [int(k) for k in keys]
    mats = [np.atleast_2d(np.asarray(a, dtype=float)) for a in coefficients]
    m = mats[0].shape[0]
    bad = np.full((m, m), np.nan)
    index = _tree_index(tree)
    parent_of = index.cliques(set(keys))
    if any(index.clique_of.get(k) is None for k in keys):
        return bad
    depth: dict[int, int] = {}
    for cid in parent_of:
        path = []
        while cid is not None and cid not in depth:
            path.append(cid)
            cid = parent_of[cid]
        d = depth[cid] if cid is not None else -1
        for c in reversed(path):
            d += 1
            depth[c] = d
    rhs: dict[int, np.ndarray] = {}
    for k, a in zip(keys, mats):
        rhs[k] = rhs[k] + a.T if k in rhs else a.T.copy()
    unit = gtsam.noiseModel.Unit
    cov = np.zeros((m, m))
    for cid in sorted(parent_of, key=lambda c: -depth[c]):
        frontal = index.frontal[cid]
        if not any(k in rhs for k, _ in frontal):
            continue   # nothing from below reaches this clique's variables
        b = np.vstack([rhs.pop(k) if k in rhs else np.zeros((d, m)) for k, d in frontal])
        cond = index.cond[cid]
        whitened = _whitened(cond, unit)
        if whitened is None:
            return bad
        R, sig = whitened
        diag = np.abs(np.diagonal(R))
        if diag.size and not diag.min() > 1e-12 * max(diag.max(), 1.0):
            return bad   # nearly singular, as the marginal pass judges it
        R_inv, info = dtrtri(R, lower=0)
        if info != 0:
            return bad
        y = R_inv.T @ b
        cov += y.T @ y
        separator = index.separator[cid]
        if separator:
            S = cond.S()
            if sig is not None:
                S = S / sig[:, None]
            push = S.T @ y
            start = 0
            for k, d in separator:
                part = push[start:start + d]
                rhs[k] = rhs[k] - part if k in rhs else -part
                start += d
    return cov


def _whitened(cond, unit) -> tuple[np.ndarray, np.ndarray | None] | None:
    """A Bayes-tree conditional's R divided row by row by its noise model's σ, and those σ
    (None for a unit model); None where a row is constrained (σ ≤ 0 or not finite), which
    gives no finite covariance. ``unit`` is ``gtsam.noiseModel.Unit`` (looked up once by
    the caller's loop)."""
    R = cond.R()
    model = cond.get_model()
    if model is None or isinstance(model, unit):
        return R, None
    sig = np.asarray(model.sigmas(), dtype=float)
    if np.any(sig <= 0) or not np.all(np.isfinite(sig)):
        return None
    return R / sig[:, None], sig


class _TreeIndex:
    """The structure of one Bayes tree as the marginal passes read it, kept for the next pass
    over the same tree (the pipeline asks for the positions, then for the currents): each
    key's tangent dimension and clique, and each clique's conditional, parent and (key, dim)
    pairs, frontal first. Cliques are indexed as the passes first reach them."""

    def __init__(self, tree: gtsam.GaussianBayesTree, delta: gtsam.VectorValues | None = None) -> None:
        self.tree = weakref.ref(tree)
        # the tangent dimension of every key of the tree (a solution of it: any has every key)
        self.delta = tree.optimize() if delta is None else delta
        self.dims: dict[int, int] = {}
        self.clique_of: dict[int, int] = {}   # frontal key -> clique id (its first frontal key)
        self.cond: dict[int, object] = {}
        self.parent: dict[int, int | None] = {}
        self.frontal: dict[int, list] = {}
        self.separator: dict[int, list] = {}

    def cliques(self, wanted) -> dict[int, int | None]:
        """The cliques holding the ``wanted`` keys present in the tree, and their ancestors,
        each with its parent (None at a root), in the order of a walk up from each key."""
        selected: dict[int, int | None] = {}
        for key in sorted(wanted):
            cid = self.clique_of.get(key)
            if cid is None:
                if not self.delta.exists(key):
                    continue
                cid = self._register(self.tree()[key])
            while cid not in selected:
                parent = selected[cid] = self.parent[cid]
                if parent is None:
                    break
                cid = parent
        return selected

    def _register(self, clique) -> int:
        """Index the clique and its ancestors up to one already indexed; returns its id."""
        dims, delta = self.dims, self.delta
        cond = clique.conditional()
        first = cid = int(cond.firstFrontalKey())
        while cid not in self.cond:
            self.cond[cid] = cond
            n = cond.rows()
            frontal, separator, total = [], [], 0
            for k in cond.keys():
                d = dims.get(k)
                if d is None:
                    d = dims[k] = int(delta.dim(k))
                if total < n:
                    frontal.append((k, d))
                    self.clique_of[k] = cid
                else:
                    separator.append((k, d))
                total += d
            self.frontal[cid], self.separator[cid] = frontal, separator
            clique = clique.parent()
            if clique is None:
                self.parent[cid] = None
                break
            cond = clique.conditional()
            pid = self.parent[cid] = int(cond.firstFrontalKey())
            cid = pid
        return first


_INDEX: list[_TreeIndex] = []   # the index of the last tree passed, dropped with that tree


def _tree_index(tree: gtsam.GaussianBayesTree, delta: gtsam.VectorValues | None = None) -> _TreeIndex:
    """The index of ``tree`` (made on the first call for it; ``delta``: a solution of the tree
    already computed, e.g. the solver's last step, which saves solving it again for the dimensions)."""
    if _INDEX and _INDEX[0].tree() is tree:
        return _INDEX[0]
    index = _TreeIndex(tree, delta)
    _INDEX[:] = [index]
    weakref.finalize(tree, _drop_index, id(index))
    return index


def _drop_index(index_id: int) -> None:
    if _INDEX and id(_INDEX[0]) == index_id:
        _INDEX.clear()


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


#: a clique's square root is compressed (one QR to as many columns as rows) once it has more
#: than this many times as many columns as rows: in between, each clique adds its frontal
#: dimension's columns, and the QR, which cost the most per clique, runs on every few cliques.
_COMPRESS_RATIO = 2.0
_LOWER: dict[int, np.ndarray] = {}   # n -> (n, n) bool mask of the lower triangle


def _lower_mask(n: int) -> np.ndarray:
    mask = _LOWER.get(n)
    if mask is None:
        mask = _LOWER[n] = np.tri(n, dtype=bool)
    return mask


def _needed_rows(pairs, needed, offsets: dict, pos: int):
    """Row indices (within the block of ``pairs``' (key, dim) rows) of the keys in ``needed``: a
    slice when they are contiguous, else a list; each such key's slice in the output block goes
    into ``offsets`` from ``pos`` on. Returns (indices, next pos)."""
    first = stop = -1
    gaps = False
    start = 0
    for key, d in pairs:
        if key in needed:
            if first < 0:
                first = start
            elif stop != start:
                gaps = True
            stop = start + d
            offsets[key] = slice(pos, pos + d)
            pos += d
        start += d
    if first < 0:
        return slice(0, 0), pos
    if not gaps:
        return slice(first, stop), pos
    rows: list[int] = []
    start = 0
    for key, d in pairs:
        if key in needed:
            rows.extend(range(start, start + d))
        start += d
    return rows, pos


def _separator_rows(separator, needed, p_off: dict, offsets: dict, pos: int):
    """Rows in the parent's block of all the separator keys, and of those in ``needed`` (each a
    slice when contiguous and in order, else a list; None for the needed rows when they are all
    the rows); each needed key's slice in the output block goes into ``offsets`` from ``pos``
    on. Returns (all rows, needed rows, next pos). One pass: the lists are extended by ranges
    (in C), as the separators' keys rarely lie in order in the parent's block."""
    all_rows: list[int] = []
    picked: list[int] = []
    a_stop = n_stop = -1
    a_gaps = n_gaps = False
    n_all = True
    for key, d in separator:
        sl = p_off[key]
        start = sl.start
        if start != a_stop and all_rows:
            a_gaps = True
        a_stop = sl.stop
        rows = range(start, a_stop)
        all_rows += rows
        if key in needed:
            if start != n_stop and picked:
                n_gaps = True
            n_stop = a_stop
            picked += rows
            offsets[key] = slice(pos, pos + d)
            pos += d
        else:
            n_all = False
    if not a_gaps and all_rows:
        all_rows = slice(all_rows[0], a_stop)
    if n_all:
        return all_rows, None, pos
    if not picked:
        return all_rows, slice(0, 0), pos
    return all_rows, (slice(picked[0], n_stop) if not n_gaps else picked), pos


def position_covariances(tree: gtsam.GaussianBayesTree, values: gtsam.Values, n_keyframes: int) -> np.ndarray:
    """(K,3,3) NED covariance of the keyframe positions.

    Pose3's tangent space is [rotation, translation] with the translation in body
    axes (p ⊕ δ = p + R δ_t), so Σ_NED = R Σ_t Rᵀ. Keyframes whose marginal cannot
    be computed (nearly indeterminate) are NaN.
    """
    out = np.full((n_keyframes, 3, 3), np.nan)
    keys = [int(X(k)) for k in range(n_keyframes)]
    cov = marginal_covariances(tree, keys)
    have = [k for k, key in enumerate(keys) if key in cov]
    if not have:
        return out
    rot = np.array([values.atPose3(keys[k]).rotation().matrix() for k in have])
    block = np.array([cov[keys[k]][3:6, 3:6] for k in have])
    out[have] = rot @ block @ rot.transpose(0, 2, 1)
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
