"""Sparse linear algebra of the SQP's sparse path: column grouping for finite differences,
and the inertia-correcting regularisation of a sparse Hessian.

Nothing here forms an n x n dense array.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["InertiaCorrection", "active_rows", "as_sparse", "convexify_sparse",
           "convexify_sparse_classic",
           "fd_jacobian_grouped", "group_columns", "regularize"]

#: Shift of a sparse indefinite Hessian (N&W 2006, Algorithm 3.3, Cholesky with added multiple
#: of the identity): the first try is ``-min(diag) + beta`` (0 if the diagonal is positive),
#: then the shift doubles (at least ``beta``), ``beta = REG_BETA * max|diag|`` (the Hessian's
#: own scale, so the step does not depend on the scale of the objective; ``||H||_inf`` when the
#: diagonal is zero, 1 when ``H`` is) ...
REG_BETA = 1e-3
REG_GROWTH = 2.0
#: ... at most this many factorisations (the shift is then 2^60 times beta: give up).
REG_MAX_TRIES = 60
#: Smallest pivot counted as positive, relative to the largest diagonal entry (and absolute).
PIVOT_TOL = 1e-12
PIVOT_ABS = 1e-300


def as_sparse(M: Any, shape: tuple[int, int], which: str) -> sp.csr_matrix:
    """``M`` (dense or scipy.sparse) as a CSR matrix of ``shape`` (float64)."""
    from .exceptions import ProblemDefinitionError

    if sp.issparse(M):
        A = sp.csr_matrix(M, dtype=float)
    else:
        arr = np.asarray(M, dtype=float)
        if arr.ndim == 1 and (shape[0] == 1 and arr.size == shape[1]):
            arr = arr.reshape(shape)
        A = sp.csr_matrix(arr)
    if A.shape != shape:
        raise ProblemDefinitionError(f"{which} returned shape {A.shape}; expected {shape}.")
    return A


def group_columns(pattern: Any) -> np.ndarray:
    """Groups of structurally orthogonal columns (no two share a row): one finite-difference
    evaluation serves a whole group (Curtis, Powell & Reid 1974; greedy, in column order)."""
    P = sp.csc_matrix(pattern, dtype=bool)
    m, n = P.shape
    groups = np.full(n, -1, dtype=np.int64)
    # rows_used[g] marks the rows group g touches; grow the list of groups as needed
    used: list[np.ndarray] = []
    indptr, indices = P.indptr, P.indices
    for j in range(n):
        rows = indices[indptr[j]:indptr[j + 1]]
        for g, mark in enumerate(used):
            if not mark[rows].any():
                mark[rows] = True
                groups[j] = g
                break
        else:
            mark = np.zeros(m, dtype=bool)
            mark[rows] = True
            used.append(mark)
            groups[j] = len(used) - 1
    return groups


def fd_jacobian_grouped(
    fun: Callable[[np.ndarray], np.ndarray], x: np.ndarray, f0: np.ndarray, method: str,
    lb: np.ndarray, ub: np.ndarray, pattern: sp.csc_matrix, groups: np.ndarray, rel: float,
) -> sp.csr_matrix:
    """Finite-difference Jacobian with the sparsity ``pattern`` (CSC, boolean), one evaluation
    (two for '3-point') per group of columns, every point inside ``[lb, ub]``.

    Each column gets its own step ``h_j = rel * max(1, |x_j|)``, taken the way there is room
    for it (as :func:`sqpkit.derivatives.fd_jacobian` does column by column); '3-point' uses
    central differences where there is room both ways and the one-sided three-point formula
    elsewhere.
    """
    n = x.size
    indptr, indices = pattern.indptr, pattern.indices
    h = rel * np.maximum(1.0, np.abs(x))
    room_up, room_dn = ub - x, x - lb
    central = (room_up >= h) & (room_dn >= h) if method == "3-point" else np.zeros(n, bool)
    sign = np.where(room_up >= (2.0 if method == "3-point" else 1.0) * h, 1.0,
                    np.where(room_dn >= (2.0 if method == "3-point" else 1.0) * h, -1.0, 0.0))
    # a box narrower than the step (2-point): the larger room
    narrow = sign == 0.0
    step = sign * h
    step[narrow] = np.where(room_up[narrow] >= room_dn[narrow], room_up[narrow],
                            -room_dn[narrow])
    data = np.zeros(indices.size)
    for g in range(int(groups.max(initial=-1)) + 1):
        cols = np.flatnonzero(groups == g)
        for kind in ("central", "side"):
            sel = cols[central[cols]] if kind == "central" else cols[~central[cols]]
            sel = sel[step[sel] != 0.0] if kind == "side" else sel
            if sel.size == 0:
                continue
            xt = x.copy()
            if kind == "central":
                xt[sel] += h[sel]
                fp = fun(xt)
                xt[sel] = x[sel] - h[sel]
                fm = fun(xt)
                for j in sel:
                    rows = slice(indptr[j], indptr[j + 1])
                    data[rows] = (fp[indices[rows]] - fm[indices[rows]]) / (2.0 * h[j])
            elif method == "3-point":
                xt[sel] += step[sel]
                f1 = fun(xt)
                xt[sel] = x[sel] + 2.0 * step[sel]
                f2 = fun(xt)
                for j in sel:
                    rows = slice(indptr[j], indptr[j + 1])
                    r = indices[rows]
                    data[rows] = (-3.0 * f0[r] + 4.0 * f1[r] - f2[r]) / (2.0 * step[j])
            else:
                xt[sel] += step[sel]
                f1 = fun(xt)
                for j in sel:
                    rows = slice(indptr[j], indptr[j + 1])
                    r = indices[rows]
                    data[rows] = (f1[r] - f0[r]) / step[j]
    J = sp.csc_matrix((data, indices, indptr), shape=pattern.shape)
    return J.tocsr()


#: Convexification by the active rows first (ours, after the augmented-Lagrangian term of
#: N&W 2006, section 17.3): ``H + rho A^T A``, ``A`` the rows of the equality constraints and
#: of the constraints and bounds active at the iterate (each scaled to unit norm), with the
#: linear term ``-rho A^T t`` (:data:`LINEAR_TERM`) adds ``rho/2 ||A d - t||^2`` to the QP's
#: objective, which vanishes with its gradient while the active rows hold (``A d = t``): the
#: step and the multipliers are those of ``H``. By Finsler's lemma the matrix is positive
#: definite for some ``rho`` exactly when ``H`` is positive definite on the null space of ``A``
#: (the QP's second-order condition): then the step is the Newton step. ``rho = ratio *
#: ||H||_inf`` with ratio AUGMENT_FIRST, times AUGMENT_GROWTH after each failed try, at most
#: AUGMENT_MAX (measured on COPS: the hanging chain needs 1e4 to 1e6 where ||H|| is 1e-2 and
#: the reduced Hessian's smallest eigenvalue 4e-5; the robot arm's QPs fail in every backend
#: when rho is 1e6 in absolute terms).
AUGMENT_FIRST = 1e2
AUGMENT_GROWTH = 100.0
AUGMENT_MAX = 1e10
#: ... and rho at most this (QP backends fail beyond: measured on the robot arm).
AUGMENT_RHO_MAX = 1e4
#: The matrix of a zero Hessian (zero multipliers, a linear objective): ZERO_SHIFT * I.
ZERO_SHIFT = 1e-3
#: The scale of the shifts is ||H||_inf, at least this.
SCALE_MIN = 1e-8
#: The shift ``delta I`` added (to the last augmented matrix) when no augmentation is enough
#: (ours, after IPOPT's inertia correction of ``delta_w``; Wächter & Biegler 2006, section
#: 3.1): the first try is
#: SHIFT_FIRST times ``max(1, ||H||_inf)`` or, when the previous iteration needed a shift,
#: SHIFT_DECREASE times that one (at least SHIFT_MIN times the scale); each failed try
#: multiplies it by SHIFT_GROWTH (SHIFT_GROWTH_FIRST when no shift was needed before), at most
#: SHIFT_TRIES tries. A small shift keeps the step close to the Newton step, where N&W's
#: Algorithm 3.3 (a shift of about max|diag H|) makes it a short gradient-like one.
SHIFT_FIRST = 1e-4
SHIFT_MIN = 1e-12
SHIFT_DECREASE = 1.0 / 3.0
SHIFT_GROWTH = 8.0
SHIFT_GROWTH_FIRST = 100.0
SHIFT_TRIES = 40
#: A step shorter than SHORT_STEP raises the floor of the shift to FLOOR_FIRST (relative to
#: the scale), or FLOOR_GROWTH times the larger of the floor and the shift just used; a full
#: step divides it by FLOOR_GROWTH (ours).
SHORT_STEP = 0.5
FLOOR_FIRST = 1e-3
FLOOR_GROWTH = 10.0


class InertiaCorrection:
    """Makes the sparse exact Hessian positive definite for the QP, one iterate after another
    (it remembers the last shift, as IPOPT remembers its last ``delta_w``, and raises a floor of
    the shift after short steps: :meth:`note_step`).

    :meth:`__call__` returns ``H`` when it is positive definite, else ``H + rho A^T A`` with
    ``A`` the active rows (:data:`AUGMENT_FIRST`), else that plus the smallest shift ``delta I``
    of the schedule (:data:`SHIFT_FIRST`) that passes the factorisation test; None when nothing
    works. A zero ``H`` (zero multipliers and a linear objective) gives ``ZERO_SHIFT * I``.
    Nothing dense is formed.
    """

    def __init__(self, rho_max: float = AUGMENT_RHO_MAX, pivot_tol: float = PIVOT_TOL) -> None:
        #: the largest rho of the augmentation, the smallest pivot of the test (relative)
        self.rho_max, self.pivot_tol = rho_max, pivot_tol
        self.last_shift = 0.0
        #: the scale ||H||_inf of the matrix the last shift was for: the next starts from that
        #: shift relative to its scale (a shift carried over in absolute terms from a Hessian
        #: 1e7 times larger, as after an elastic step, made the steps gradient-like)
        self.shift_scale = 1.0
        self.last_ratio = 0.0
        self.floor = 0.0  # (the least shift, relative to the scale; see note_step)
        self.linear: np.ndarray | None = None
        self.scale = 1.0
        self.n_factorisations = 0
        self.n_augmented = 0
        self.n_shifted = 0
        # (the factorisations, their symbolic analyses kept per pattern)
        self._chol = Cholmod() if Cholmod.available() else None
        self._pattern: _Pattern | None = None  # (the matrices' pattern, kept: see _Pattern)
        self._schedule_failed = False  # (the last augmentation failed at its largest rho)

    def _pd(self, data: np.ndarray) -> bool:
        """Whether the matrix of ``data`` on the kept pattern is positive definite."""
        pat = self._pattern
        assert pat is not None
        self.n_factorisations += 1
        scale = float(np.abs(data[pat.diag]).max(initial=0.0))
        if self._chol is not None:
            return self._chol.positive_definite_on(pat, data, scale, self.pivot_tol)
        return _positive_definite(pat.matrix(data), scale, tol=self.pivot_tol)

    def __call__(self, H: Any, A: Any = None, t: np.ndarray | None = None
                 ) -> sp.csc_matrix | None:
        M = self._convexify(H, A, t)
        if M is not None and self.linear is not None:
            M.sqpkit_linear = self.linear  # type: ignore[union-attr]  # (see LINEAR_TERM)
        return M

    def _convexify(self, H: Any, A: Any, t: np.ndarray | None) -> sp.csc_matrix | None:
        self.linear = None
        H = sp.csc_matrix(H, dtype=float)
        H = ((H + H.T) * 0.5).tocsc()
        norm = float(np.max(np.asarray(abs(H).sum(axis=1)), initial=0.0))
        if norm == 0.0:
            self.n_shifted += 1
            return (H + ZERO_SHIFT * sp.identity(H.shape[0], format="csc")).tocsc()
        scale = self.scale = max(SCALE_MIN, norm)
        floor = self.floor * scale
        H.sum_duplicates()
        self._pattern, (Hd,) = _Pattern.covering(self._pattern, H)
        if not floor and self._pd(Hd):
            self.last_shift = 0.0
            return self._pattern.matrix(Hd)
        base, ok = self._augment(H, Hd, A, t, norm)
        if ok and not floor:
            return self._pattern.matrix(base)
        return self._shift(base, scale, floor, ok)

    def note_step(self, alpha: float) -> None:
        """The line search took ``alpha`` along the step of the last matrix: a short step
        (below SHORT_STEP) raises the floor of the shift (a Levenberg-Marquardt-like
        safeguard against a nearly singular reduced Hessian, whose Newton step is far too
        long), a full one lowers it."""
        if alpha < SHORT_STEP:
            used = self.last_shift / self.scale
            self.floor = max(FLOOR_FIRST, FLOOR_GROWTH * max(self.floor, used))
        elif alpha >= 1.0:
            self.floor = self.floor / FLOOR_GROWTH if self.floor > FLOOR_FIRST else 0.0

    def _augment(self, H: sp.csc_matrix, Hd: np.ndarray, A: Any, t: np.ndarray | None,
                 norm: float) -> tuple[np.ndarray, bool]:
        """``(H + rho A^T A, True)`` when positive definite for a ``rho`` of the schedule,
        else the last one tried (``H`` without rows) and False: the data on the kept pattern
        (grown to hold ``A^T A``; ``Hd``: ``H``'s data on it before); ``self.linear`` is set
        to the matching ``-rho A^T t``."""
        if A is None or not A.shape[0]:
            return Hd, False
        A = sp.csr_matrix(A, dtype=float)
        norms = np.sqrt(np.asarray(A.multiply(A).sum(axis=1)).ravel())
        inv = 1.0 / np.where(norms > 0.0, norms, 1.0)
        A = sp.diags(inv) @ A
        At_t = None if t is None else A.T @ (inv * t)
        AtA = (A.T @ A).tocsc()
        AtA.sum_duplicates()
        old = self._pattern
        self._pattern, (AtAd,) = _Pattern.covering(old, AtA)
        if self._pattern is not old:  # (grown: H's data on the new pattern)
            Hd = self._pattern.scatter(H)
        schedule = _augment_schedule(norm, self.rho_max)
        # (H + rho A^T A is positive definite for every rho above one that makes it so, A^T A
        # being positive semidefinite: when the schedule's last try failed at the previous
        # iterate it goes first, and when it fails again so would every smaller rho: the same
        # matrix as trying them in order, without their factorisations; when it passes, the
        # smaller ones are tried in order as before, one factorisation more than before)
        known = -1  # (a try known to pass)
        if self._schedule_failed and len(schedule) > 1:
            ratio, rho = schedule[-1]
            M = Hd + rho * AtAd
            if not self._pd(M):
                return self._augment_failed(ratio, rho, M, At_t)
            known = len(schedule) - 1
        for k, (ratio, rho) in enumerate(schedule):
            M = Hd + rho * AtAd
            if k == known or self._pd(M):
                self.last_shift, self.last_ratio = 0.0, ratio
                self.n_augmented += 1
                self.linear = None if At_t is None else -rho * At_t
                self._schedule_failed = False
                return M, True
        return self._augment_failed(ratio, rho, M, At_t)

    def _augment_failed(self, ratio: float, rho: float, M: np.ndarray,
                        At_t: np.ndarray | None) -> tuple[np.ndarray, bool]:
        self.last_ratio = ratio
        self.linear = None if At_t is None else -rho * At_t
        self._schedule_failed = True
        return M, False

    def _shift(self, base: np.ndarray, scale: float, floor: float, ok: bool
               ) -> sp.csc_matrix | None:
        """``base + delta I`` (``base``: data on the kept pattern, which has the diagonal),
        the smallest ``delta`` of the schedule that passes the test."""
        common = self._pattern
        assert common is not None
        previous = self.last_shift * scale / self.shift_scale  # (the last shift, rescaled)
        self.shift_scale = scale
        if ok:  # (positive definite already: the floor only)
            self.last_shift = floor
            self.n_shifted += 1
            return common.matrix(common.shifted(base, floor))
        if previous > 0.0:
            delta, growth = max(SHIFT_MIN * scale, SHIFT_DECREASE * previous), SHIFT_GROWTH
        else:
            delta, growth = SHIFT_FIRST * scale, SHIFT_GROWTH_FIRST
        delta = max(delta, floor)
        for _ in range(SHIFT_TRIES):
            M = common.shifted(base, delta)
            if self._pd(M):
                self.last_shift = delta
                self.n_shifted += 1
                return common.matrix(M)
            delta *= growth
            growth = SHIFT_GROWTH
        return None


def _augment_schedule(norm: float, rho_max: float = AUGMENT_RHO_MAX
                      ) -> list[tuple[float, float]]:
    """The augmentation's tries ``(ratio, rho)``: ``rho = min(ratio * norm, rho_max)``, ratio
    from AUGMENT_FIRST times AUGMENT_GROWTH up to AUGMENT_MAX or the cap of rho."""
    out, ratio = [], AUGMENT_FIRST
    while True:
        rho = min(ratio * norm, rho_max)
        out.append((ratio, rho))
        if ratio >= AUGMENT_MAX or rho >= rho_max:
            return out
        ratio = min(ratio * AUGMENT_GROWTH, AUGMENT_MAX)


class _Pattern:
    """One CSC pattern (sorted, with the whole diagonal) for the inertia correction's matrices
    ``H``, ``H + rho A^T A``, ``H + rho A^T A + delta I``: each is a data array on it (the same
    sums, entry by entry, as SciPy's sparse additions), so a try costs no sparse addition or
    conversion, and its factorisations share one symbolic analysis. The correction keeps it
    from one iteration to the next and grows it (:meth:`covering`) only when a new matrix has
    an entry outside it (a row that becomes active for the first time): the QP backends and
    CHOLMOD then see one pattern for many iterations (PIQP's ``update``, one AMD order)."""

    def __init__(self, pat: sp.csc_matrix) -> None:
        pat.sort_indices()
        n = pat.shape[0]
        self.shape, self.indptr, self.indices = pat.shape, pat.indptr, pat.indices
        self.key = _keys(pat)
        self.diag = np.searchsorted(self.key, np.arange(n, dtype=np.int64) * (n + 1))

    @staticmethod
    def covering(old: _Pattern | None, *Ms: sp.csc_matrix
                 ) -> tuple[_Pattern, list[np.ndarray]]:
        """``old`` when it holds every nonzero entry of ``Ms`` (CSC, canonical), else the
        union of ``old``, ``Ms`` and the diagonal; and the data of ``Ms`` on it."""
        if old is not None:
            data = [old._place(M) for M in Ms]
            if all(d is not None for d in data):
                return old, data  # type: ignore[return-value]
        n = Ms[0].shape[0]
        parts = [abs(M) for M in Ms] + [sp.identity(n, format="csc")]
        if old is not None:
            parts.append(old.matrix(np.ones(old.key.size)))
        new = _Pattern(sp.csc_matrix(sum(parts[1:], parts[0])))
        return new, [new.scatter(M) for M in Ms]

    def _place(self, M: sp.csc_matrix) -> np.ndarray | None:
        """The data of ``M`` on this pattern, None when it has an entry outside it."""
        nz = M.data != 0.0  # (an explicit zero adds nothing, and may be off the pattern)
        k = _keys(M)[nz]
        pos = np.searchsorted(self.key, k)
        if k.size and (pos[-1] >= self.key.size or not np.array_equal(self.key[pos], k)):
            return None
        out = np.zeros(self.key.size)
        out[pos] = M.data[nz]
        return out

    def scatter(self, M: sp.csc_matrix) -> np.ndarray:
        """The data of ``M`` (CSC, canonical, held by this pattern) on this pattern."""
        out = self._place(M)
        assert out is not None
        return out

    def matrix(self, data: np.ndarray) -> sp.csc_matrix:
        return sp.csc_matrix((data, self.indices, self.indptr), shape=self.shape)

    def shifted(self, data: np.ndarray, delta: float) -> np.ndarray:
        """The data of the matrix of ``data`` (on this pattern) plus ``delta I``."""
        out = data.copy()
        out[self.diag] += delta
        return out


def _keys(M: sp.csc_matrix) -> np.ndarray:
    """``col * n + row`` of each stored entry of the CSC ``M`` (increasing when its indices
    are sorted)."""
    n = M.shape[0]
    cols = np.repeat(np.arange(M.shape[1], dtype=np.int64), np.diff(M.indptr))
    return cols * n + M.indices.astype(np.int64)


def convexify_sparse(H: Any, J_eq: Any = None) -> sp.csc_matrix | None:
    """A positive definite matrix for the QP from the sparse Hessian ``H`` (one
    :class:`InertiaCorrection` without a history): ``H`` itself, else ``H + rho A^T A`` with
    ``A = J_eq`` (the same QP step), else that plus a shift; None when nothing works."""
    return InertiaCorrection()(H, J_eq)


#: A row or bound within this of a side counts as active for the augmentation (ours; the
#: value of :data:`sqpkit.multipliers.ACTIVE_TOL`).
ACTIVE_TOL = 1e-6


def active_rows(J: Any, dlo: np.ndarray, dup: np.ndarray, lam: np.ndarray
                ) -> tuple[sp.csr_matrix, np.ndarray]:
    """The rows ``A`` of the active set at an iterate and their targets ``t`` (the QP's
    ``A d = t`` while they stay active), for :class:`InertiaCorrection`: the rows of ``J`` that
    are equalities, near a side or have a nonzero multiplier ``lam`` (the last QP's; its sign
    names the side), and a unit row for each bound the iterate is at or near. ``dlo, dup`` are
    the iterate's stacked ``[lb - x; cl - c]`` and ``[ub - x; cu - c]``."""
    m = J.shape[0]
    n = dlo.size - m
    with np.errstate(invalid="ignore"):
        lo = (np.abs(dlo) <= ACTIVE_TOL) | (dlo == dup)  # (an equality: its lower side)
        up = (np.abs(dup) <= ACTIVE_TOL) & ~lo
    if lam.size == m:  # a row in by its multiplier only: the side the multiplier names
        free = ~(lo | up)
        lo[n:] |= free[n:] & (lam > 0.0)
        up[n:] |= free[n:] & (lam < 0.0)
    target = np.where(lo, dlo, np.where(up, dup, 0.0))
    rows = np.flatnonzero((lo | up)[n:])
    bounds = np.flatnonzero((lo | up)[:n])
    E = sp.csr_matrix((np.ones(bounds.size), (np.arange(bounds.size), bounds)),
                      shape=(bounds.size, n))
    A = sp.vstack([sp.csr_matrix(J)[rows], E], format="csr")
    t = np.concatenate([target[n:][rows], target[:n][bounds]])
    return A, np.where(np.isfinite(t), t, 0.0)


#: The linear term of an augmented matrix: a matrix from :class:`InertiaCorrection` that adds
#: ``rho A^T A`` carries ``-rho A^T t`` as its attribute of this name, which the QP subproblem
#: adds to the gradient (:class:`sqpkit.qp.subproblem.QPSubproblemSolver`). With it the QP's
#: objective changes by ``rho/2 ||A d - t||^2``, zero with its gradient wherever the active
#: rows hold, so the step *and the multipliers* are those of ``H`` (without it the multipliers
#: of infeasible equality rows would be off by ``rho (J d)_i``).
LINEAR_TERM = "sqpkit_linear"


#: Convexification by the equality rows first (ours, after the augmented-Lagrangian term of
#: N&W 2006, section 17.3): ``H + rho J_E^T J_E`` leaves the QP's step unchanged (on its
#: feasible set ``J_E d = -c_E`` the term is a constant), so when it is positive definite the
#: step is the Newton step; ``rho = CLASSIC_AUGMENT_FIRST * max(1, max|diag H|)``, times
#: CLASSIC_AUGMENT_GROWTH, at most CLASSIC_AUGMENT_TRIES times, before the identity shift.
CLASSIC_AUGMENT_FIRST = 1.0
CLASSIC_AUGMENT_GROWTH = 100.0
CLASSIC_AUGMENT_TRIES = 4


def convexify_sparse_classic(H: Any, J_eq: Any = None) -> sp.csc_matrix | None:
    """``Exact(correction='classic')`` (the default): a positive definite matrix for the QP
    from the sparse Hessian ``H``: ``H`` itself, else
    ``H + rho J_eq^T J_eq`` (same QP step), else ``H + tau I`` (:func:`regularize`); None when
    nothing works."""
    H = sp.csc_matrix(H, dtype=float)
    H = ((H + H.T) * 0.5).tocsc()
    scale = float(np.abs(H.diagonal()).max(initial=0.0))
    if _positive_definite(H, scale):
        return H
    if J_eq is not None and J_eq.shape[0]:
        JtJ = (J_eq.T @ J_eq).tocsc()
        rho = CLASSIC_AUGMENT_FIRST * max(1.0, scale)
        for _ in range(CLASSIC_AUGMENT_TRIES):
            M = (H + rho * JtJ).tocsc()
            if _positive_definite(M, float(np.abs(M.diagonal()).max(initial=0.0))):
                return M
            rho *= CLASSIC_AUGMENT_GROWTH
    try:
        return regularize(H)[0]
    except np.linalg.LinAlgError:
        return None


def regularize(H: Any) -> tuple[sp.csc_matrix, float]:
    """``H + tau I`` positive definite, with ``tau`` from N&W's Algorithm 3.3 (0 when ``H`` is
    positive definite already: Newton steps), and ``tau``. The test is a sparse symmetric
    factorisation's pivots (the inertia); nothing dense is formed."""
    H = sp.csc_matrix(H, dtype=float)
    H = ((H + H.T) * 0.5).tocsc()
    n = H.shape[0]
    diag = H.diagonal()
    scale = float(np.abs(diag).max(initial=0.0))
    # (was max(scale, 1): a shift of 1e-3 where the Hessian had fallen to 1e-4 made BDEXP's
    # steps gradient-like, ten times too short, and the solve took 134 iterations, not 12)
    beta = REG_BETA * (scale or _inf_norm(H) or 1.0)
    tau = 0.0 if n == 0 or float(diag.min()) > 0.0 else -float(diag.min()) + beta
    eye = sp.identity(n, format="csc")
    for _ in range(REG_MAX_TRIES):
        M = (H + tau * eye).tocsc() if tau else H
        if _positive_definite(M, scale):
            return M, tau
        tau = max(REG_GROWTH * tau, beta)
    raise np.linalg.LinAlgError("no shift made the Hessian positive definite")


def _inf_norm(H: sp.csc_matrix) -> float:
    """``||H||_inf`` (the largest absolute row sum) of a sparse matrix."""
    return float(np.max(np.asarray(abs(H).sum(axis=1)), initial=0.0))


try:  # CHOLMOD (SuiteSparse) through CVXOPT, when installed (sqpkit[cvxopt])
    from cvxopt import cholmod as _cholmod
    from cvxopt import matrix as _cvx_matrix
    from cvxopt import spmatrix as _cvx_spmatrix
except ImportError:  # pragma: no cover - the SuperLU test below serves
    _cholmod = None


#: Sparsity patterns whose symbolic factorisation a :class:`Cholmod` keeps (the inertia
#: correction's matrices share one kept pattern; the equality-only QP's KKT matrices and a
#: pattern grown by new active rows take the others).
CHOLMOD_PATTERNS = 4


class Cholmod:
    """Sparse symmetric factorisations by CHOLMOD (through CVXOPT's ``cholmod``), with the
    symbolic analysis (AMD ordering, elimination tree) kept per sparsity pattern: the sparse
    path's matrices keep their pattern from one iteration to the next, so each new one costs a
    numeric factorisation only. ``ldl=False``: Cholesky ``P M P^T = L L^T`` (the positive
    definiteness test); ``ldl=True``: ``L D L^T`` without pivoting, ``D`` of any sign (for
    quasi-definite matrices, :mod:`sqpkit.qp.kkt_`). Only the lower triangle of ``M`` is read.
    Nothing dense is formed."""

    def __init__(self, ldl: bool = False) -> None:
        self.ldl = ldl
        self._cache: list[tuple[Any, ...]] = []
        self.n_symbolic = 0
        self.n_numeric = 0

    @staticmethod
    def available() -> bool:
        return _cholmod is not None

    def _cached(self, M: sp.csc_matrix) -> tuple[Any, ...] | None:
        """The cache's entry of ``M``'s pattern (moved to the front), None when it has none."""
        for k, e in enumerate(self._cache):
            if e[0] == M.shape and np.array_equal(e[1], M.indptr) \
                    and np.array_equal(e[2], M.indices):
                if k:  # (most recent first)
                    self._cache.insert(0, self._cache.pop(k))
                return e
        return None

    def _entry(self, M: sp.csc_matrix, perm: np.ndarray | None = None) -> tuple[Any, ...]:
        e = self._cached(M)
        if e is not None:
            return e
        col = np.repeat(np.arange(M.shape[1], dtype=np.int64), np.diff(M.indptr))
        low = M.indices >= col
        A = _cvx_spmatrix(_cvx_matrix(M.data[low]), _cvx_matrix(M.indices[low].astype(np.int64)),
                          _cvx_matrix(col[low]), M.shape)
        with _cholmod_mode(self.ldl, perm is not None):
            F = _cholmod.symbolic(A) if perm is None else \
                _cholmod.symbolic(A, p=_cvx_matrix(perm.astype(np.int64)))
        self.n_symbolic += 1
        e = (M.shape, M.indptr.copy(), M.indices.copy(), low, A, F, None)
        self._cache.insert(0, e)
        del self._cache[CHOLMOD_PATTERNS:]
        return e

    def factor(self, M: sp.csc_matrix, perm: Any = None) -> Any:
        """The numeric factor of ``M`` (CSC with sorted indices), None when CHOLMOD stops at a
        pivot (Cholesky: ``M`` is not positive definite; LDL^T: a zero pivot). ``perm``: a
        callable giving the elimination order for a new pattern (else AMD's)."""
        e = self._entry(M) if perm is None else self._entry_with(M, perm)
        return self._numeric(e, M.data)

    def _numeric(self, e: tuple[Any, ...], data: np.ndarray) -> Any:
        A, F = e[4], e[5]
        A.V = _cvx_matrix(data[e[3]])
        self.n_numeric += 1
        try:
            with _cholmod_mode(self.ldl):
                _cholmod.numeric(A, F)
        except ArithmeticError:
            return None
        return F

    def _entry_with(self, M: sp.csc_matrix, perm: Any) -> tuple[Any, ...]:
        e = self._cached(M)
        return e if e is not None else self._entry(M, perm())

    def positive_definite_on(self, pat: Any, data: np.ndarray, scale: float,
                             tol: float = PIVOT_TOL) -> bool:
        """:meth:`positive_definite` of the matrix of ``data`` on the pattern ``pat`` (with
        ``shape``, ``indptr``, ``indices``: sorted CSC); its analysis is found by identity."""
        if pat.shape[0] == 0:
            return True
        e = next((e for e in self._cache if e[6] is pat), None)
        if e is None:
            M = sp.csc_matrix((data, pat.indices, pat.indptr), shape=pat.shape)
            e = self._entry(M)
            self._cache[0] = e = (*e[:6], pat)
        return _pivots_above(self._numeric(e, data), scale, tol)

    def positive_definite(self, M: sp.csc_matrix, scale: float, tol: float = PIVOT_TOL) -> bool:
        """Whether ``M`` is positive definite with every pivot ``L_kk^2`` above
        ``max(tol * scale, PIVOT_ABS)`` (the test of :func:`_positive_definite`)."""
        if M.shape[0] == 0:
            return True
        return _pivots_above(self.factor(M), scale, tol)

    @staticmethod
    def solve(F: Any, b: np.ndarray, sys: int = 0) -> np.ndarray:
        """``M^{-1} b`` from the factor ``F`` of :meth:`factor` (``sys``: CHOLMOD's system,
        6 for ``D^{-1} b``)."""
        x = _cvx_matrix(b)
        _cholmod.solve(F, x, sys=sys)
        return np.asarray(x).ravel()


def kkt_order(P: sp.csc_matrix, C: sp.csr_matrix) -> np.ndarray:
    """An elimination order of the KKT matrix ``[[P, C^T], [C, -eps I]]`` that eliminates
    each row after all its variables: the variables in AMD's order of the pattern of
    ``P + |C|^T |C|`` (CVXOPT's ``amd``), each row right after the last of its variables.
    Its pivots are then those of ``P`` and of the rows' Schur complement, so a dependent row
    shows as a pivot of about ``-eps`` (with AMD's order of the whole matrix a row may come
    first, its pivot then ``-eps`` whatever the rows)."""
    from cvxopt import amd

    n, m = P.shape[0], C.shape[0]
    G = sp.coo_matrix(sp.tril(abs(P) + abs(C).T @ abs(C) + sp.identity(n)))
    pv = np.asarray(amd.order(_cvx_spmatrix(_cvx_matrix(np.ones(G.nnz)),
                                            _cvx_matrix(G.row.astype(np.int64)),
                                            _cvx_matrix(G.col.astype(np.int64)), G.shape)
                              )).ravel()
    pos = np.empty(n, dtype=np.int64)
    pos[pv] = np.arange(n)
    last = np.full(m, -1, dtype=np.int64)
    full = np.diff(C.indptr) > 0
    if full.any():
        last[full] = np.maximum.reduceat(pos[C.indices], C.indptr[:-1][full])
    key = np.concatenate((pos.astype(float), last + 0.5))
    return np.argsort(key, kind="stable")


class _cholmod_mode:
    """CVXOPT's ``cholmod.options`` set for one call and restored after it (they are CVXOPT's
    globals, which its own solvers read): ``supernodal`` 2 (the supernodal Cholesky L L^T) or
    0 (the simplicial L D L^T); with a given order, ``nmethods`` 1 and no postordering
    (CHOLMOD otherwise also tries AMD and keeps the better)."""

    def __init__(self, ldl: bool, ordered: bool = False) -> None:
        self.values: dict[str, Any] = {"supernodal": 0 if ldl else 2}
        if ordered:
            self.values.update(nmethods=1, postorder=False)

    def __enter__(self) -> None:
        opts = _cholmod.options
        self.saved = {k: opts.get(k, _MISSING) for k in self.values}
        opts.update(self.values)

    def __exit__(self, *exc: Any) -> None:
        opts = _cholmod.options
        for k, v in self.saved.items():
            if v is _MISSING:
                opts.pop(k, None)
            else:
                opts[k] = v


_MISSING = object()


def _pivots_above(F: Any, scale: float, tol: float) -> bool:
    """Whether the CHOLMOD Cholesky factor ``F`` (None: the factorisation stopped at a pivot)
    has every pivot ``L_kk^2`` above ``max(tol * scale, PIVOT_ABS)``."""
    if F is None:
        return False
    piv = np.asarray(_cholmod.diag(F)).ravel() ** 2
    return bool(np.all(piv > max(tol * scale, PIVOT_ABS)))


def _positive_definite(M: sp.csc_matrix, scale: float, tol: float = PIVOT_TOL) -> bool:
    """Whether the symmetric ``M`` is positive definite: CHOLMOD's sparse Cholesky when CVXOPT
    is installed, else an LU
    factorisation with diagonal pivoting (SuperLU's symmetric mode), which is an LDL^T one
    whose pivots give the inertia."""
    n = M.shape[0]
    if n == 0:
        return True
    if _cholmod is not None:
        if not M.has_sorted_indices:
            M = M.sorted_indices()
        return Cholmod().positive_definite(M, scale, tol)
    try:
        lu = spla.splu(M, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                       options={"SymmetricMode": True})
    except RuntimeError:  # exactly singular
        return False
    if not (np.array_equal(lu.perm_r, lu.perm_c)):
        return False  # pivoting left the diagonal: not an LDL^T factorisation (indefinite)
    piv = lu.U.diagonal()
    return bool(np.all(piv > max(tol * scale, PIVOT_ABS)))
