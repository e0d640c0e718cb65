"""Multiplier estimates: the QP's, or least squares on the active set when those do not verify.

The SQP's multipliers are normally the QP subproblem's (N&W section 18.1). An inexact QP backend,
or multipliers one iteration old, may fail the KKT test at a point that has stopped moving; then
the least-squares multipliers on the active set, with the signs the conventions require
(bounded least squares; N&W eq. 18.21 without the sign constraints), are tried, and kept only
when they verify the KKT conditions better.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .kkt import KKT, KKTMeasure

__all__ = ["ACTIVE_TOL", "refine_multipliers", "better_multipliers", "first_multipliers",
           "least_qp_multipliers"]

#: Rows and bounds within this relative distance of a side count as active when refining.
ACTIVE_TOL = 1e-6
#: Iteration bound of the sparse least squares (ours: a few hundred reach the tolerance of the
#: KKT test on the catalogue's large problems).
REFINE_MAX_ITER = 500


def refine_multipliers(
    g: np.ndarray,
    J: np.ndarray,
    c: np.ndarray,
    cl: np.ndarray,
    cu: np.ndarray,
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares multipliers on the active set at ``x``, with the right signs.

    Solves ``min ||J_A^T lam_A + z_A - g||`` with ``lam >= 0`` on active lower sides and
    ``<= 0`` on active upper sides (bounded least squares, scipy's ``lsq_linear``). Used when the
    QP's multipliers (from an inexact QP backend, or one iteration old) do not verify the KKT
    conditions at a point that has stopped moving.
    """
    from scipy.optimize import lsq_linear

    if sp.issparse(J):
        return _refine_sparse(g, J, c, cl, cu, x, lb, ub)
    n = x.size
    cols, lo, hi, where = [], [], [], []

    def add(rows_val: np.ndarray, lo_b: np.ndarray, up_b: np.ndarray, kind: str, vecs: Any) -> None:
        for i in range(rows_val.size):
            eq = lo_b[i] == up_b[i]
            near_lo = np.isfinite(lo_b[i]) and rows_val[i] - lo_b[i] <= ACTIVE_TOL * max(
                1.0, abs(lo_b[i]))
            near_up = np.isfinite(up_b[i]) and up_b[i] - rows_val[i] <= ACTIVE_TOL * max(
                1.0, abs(up_b[i]))
            if not (eq or near_lo or near_up):
                continue
            cols.append(vecs(i))
            lo.append(-np.inf if (eq or near_up) else 0.0)
            hi.append(np.inf if (eq or near_lo) else 0.0)
            where.append((kind, i))

    add(c, cl, cu, "row", lambda i: J[i])
    eye = np.eye(n)
    add(x, lb, ub, "bound", lambda i: eye[i])
    lam = np.zeros(c.size)
    z = np.zeros(n)
    if not cols:
        return lam, z
    A = np.array(cols).T
    sol = lsq_linear(A, g, bounds=(np.array(lo), np.array(hi)), method="bvls")
    for (kind, i), v in zip(where, sol.x):
        (lam if kind == "row" else z)[i] = v
    return lam, z


def _active(v: np.ndarray, lo: np.ndarray, up: np.ndarray
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Indices of the active sides of ``lo <= v <= up`` and the bounds of their multipliers."""
    eq = lo == up
    with np.errstate(invalid="ignore"):
        near_lo = np.isfinite(lo) & (v - lo <= ACTIVE_TOL * np.maximum(1.0, np.abs(lo)))
        near_up = np.isfinite(up) & (up - v <= ACTIVE_TOL * np.maximum(1.0, np.abs(up)))
    idx = np.flatnonzero(eq | near_lo | near_up)
    m_lo = np.where(eq[idx] | near_up[idx], -np.inf, 0.0)
    m_up = np.where(eq[idx] | near_lo[idx], np.inf, 0.0)
    return idx, m_lo, m_up


def _refine_sparse(g: np.ndarray, J: Any, c: np.ndarray, cl: np.ndarray, cu: np.ndarray,
                   x: np.ndarray, lb: np.ndarray, ub: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray]:
    """:func:`refine_multipliers` for a sparse Jacobian: the same bounded least squares with a
    sparse matrix (scipy's ``lsq_linear``, trust-region reflective with LSMR, at most
    REFINE_MAX_ITER iterations)."""
    from scipy.optimize import lsq_linear

    n = x.size
    rows, r_lo, r_up = _active(c, cl, cu)
    cols, b_lo, b_hi = _active(x, lb, ub)
    lam, z = np.zeros(c.size), np.zeros(n)
    if rows.size + cols.size == 0:
        return lam, z
    E = sp.csr_matrix((np.ones(cols.size), (cols, np.arange(cols.size))), shape=(n, cols.size))
    A = sp.hstack([sp.csr_matrix(J)[rows].T, E], format="csr")
    sol = lsq_linear(A, g, bounds=(np.concatenate((r_lo, b_lo)), np.concatenate((r_up, b_hi))),
                     method="trf", lsq_solver="lsmr", max_iter=REFINE_MAX_ITER)
    lam[rows] = sol.x[:rows.size]
    z[cols] = sol.x[rows.size:]
    return lam, z


def better_multipliers(
    kkt: KKT, g: np.ndarray, J: np.ndarray, c: np.ndarray, x: np.ndarray, lb: np.ndarray,
    ub: np.ndarray, lam: np.ndarray, z: np.ndarray, k: KKTMeasure,
) -> tuple[np.ndarray, np.ndarray, KKTMeasure]:
    """``(lam, z, k)`` or the active-set least-squares multipliers with their KKT measure,
    whichever has the smaller optimality measure (``k`` is the measure of ``lam, z``)."""
    cl, cu = kkt.lo[x.size:], kkt.up[x.size:]
    lam2, z2 = refine_multipliers(g, J, c, cl, cu, x, lb, ub)
    k2 = kkt(g, J, c, x, lam2, z2)
    if k2.optimality < k.optimality:
        return lam2, z2, k2
    return lam, z, k


#: Least-squares first multipliers larger than this (in max-norm) are discarded (IPOPT's
#: ``constr_mult_init_max`` default, 1000: far from a solution they are not to be trusted).
FIRST_MULTIPLIERS_MAX = 1e3
#: Regularisation of the least-squares system (relative to 1: rows of J are as the user's).
FIRST_MULTIPLIERS_REG = 1e-10


def first_multipliers(g: np.ndarray, J: Any, dlo: np.ndarray, dup: np.ndarray) -> np.ndarray:
    """Least-squares row multipliers at the starting point, for the first exact Hessian of the
    sparse path (as IPOPT's initial ``y``; Wächter & Biegler 2006, section 3.6): ``lam``
    minimising ``||(g - J^T lam)_F||`` over the variables ``F`` not held at a bound by the
    gradient, the rows being
    the equalities and the inequalities at a side (others 0); an inequality's multiplier of the
    wrong sign is set to 0, and all are discarded (zeros) when larger than
    :data:`FIRST_MULTIPLIERS_MAX`. One sparse factorisation of the augmented system
    ``[[I, J_F^T], [J_F, -eps I]]``; nothing dense."""
    import scipy.sparse.linalg as spla

    m = J.shape[0]
    n = dlo.size - m
    lam = np.zeros(m)
    with np.errstate(invalid="ignore"):
        at_lo = np.abs(dlo) <= ACTIVE_TOL
        at_up = np.abs(dup) <= ACTIVE_TOL
    eq = dlo[n:] == dup[n:]
    rows = np.flatnonzero(eq | at_lo[n:] | at_up[n:])
    # (a variable at a bound that the gradient pulls away from it counts as free)
    free = np.flatnonzero(~((at_lo[:n] & (g > 0.0)) | (at_up[:n] & (g < 0.0))))
    if rows.size == 0 or free.size == 0:
        return lam
    A = sp.csr_matrix(J)[rows][:, free]
    K = sp.bmat([[sp.identity(free.size), A.T],
                 [A, -FIRST_MULTIPLIERS_REG * sp.identity(rows.size)]], format="csc")
    try:
        # (K is quasi-definite: diagonal pivots in any symmetric order are stable; SuperLU's
        # default partial pivoting took 0.45 s on COPS steering at n = 4 006, this 0.03 s)
        sol = spla.splu(K, permc_spec="COLAMD", diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True}).solve(
            np.concatenate([g[free], np.zeros(rows.size)]))
    except RuntimeError:  # (singular)
        return lam
    y = sol[free.size:]
    if not np.all(np.isfinite(y)) or float(np.max(np.abs(y), initial=0.0)) > FIRST_MULTIPLIERS_MAX:
        return lam
    lam[rows] = y
    ineq_lo, ineq_up = at_lo[n:] & ~eq, at_up[n:] & ~eq
    lam[ineq_lo & (lam < 0.0)] = 0.0  # (lam >= 0 on a lower side, <= 0 on an upper one)
    lam[ineq_up & (lam > 0.0)] = 0.0
    return lam


#: A row or bound of the QP counts as active at its solution ``d`` within this relative distance
#: of a side (the QP backends' accuracy is about 1e-8 relative to the data).
QP_ACTIVE_TOL = 1e-8


def least_qp_multipliers(r: np.ndarray, J: Any, d: np.ndarray, dlo: np.ndarray,
                         dup: np.ndarray) -> np.ndarray:
    """Least-squares row multipliers of a QP's solution ``d`` on its active set (sparse path):
    ``lam`` of ``min ||J_A^T lam_A + z_A - r||^2 + eps ||(lam_A, z_A)||^2`` (``eps`` =
    :data:`FIRST_MULTIPLIERS_REG`; ``r = g + B d`` the QP's objective gradient at ``d``, its
    linear term included), over the rows and bounds active at ``d``; other rows 0: where the
    system has many solutions, about the smallest. Signs are not imposed. Where the active
    gradients are dependent (an equality row ``x_j = a`` beside the active bound
    ``x_j >= a``, as the COPS models state their boundary conditions), a QP backend may return
    any of infinitely many multipliers (an interior-point one, the centre of an unbounded face:
    as large as its tolerance lets them be); these are about the smallest. One sparse
    factorisation of ``[[I, A^T], [A, -eps I]]``; NaN entries when it is singular or when no row is
    active (the caller then keeps the QP's multipliers)."""
    import scipy.sparse.linalg as spla

    m = J.shape[0]
    n = d.size
    Jd = J @ d
    v = np.concatenate((d, Jd))
    with np.errstate(invalid="ignore"):
        near_lo = np.isfinite(dlo) & (np.abs(v - dlo) <= QP_ACTIVE_TOL
                                      * np.maximum(1.0, np.abs(dlo)))
        near_up = np.isfinite(dup) & (np.abs(dup - v) <= QP_ACTIVE_TOL
                                      * np.maximum(1.0, np.abs(dup)))
    active = near_lo | near_up | (dlo == dup)
    rows = np.flatnonzero(active[n:])
    bounds = np.flatnonzero(active[:n])
    lam = np.full(m, np.nan)
    if rows.size == 0:  # (no active row: large QP multipliers, an active set that misses them)
        return lam
    E = sp.csr_matrix((np.ones(bounds.size), (np.arange(bounds.size), bounds)),
                      shape=(bounds.size, n))
    A = sp.vstack([sp.csr_matrix(J)[rows], E], format="csr")
    k = A.shape[0]
    K = sp.bmat([[sp.identity(n), A.T], [A, -FIRST_MULTIPLIERS_REG * sp.identity(k)]],
                format="csc")
    try:  # (quasi-definite: diagonal pivots, as first_multipliers)
        sol = spla.splu(K, permc_spec="COLAMD", diag_pivot_thresh=0.0,
                        options={"SymmetricMode": True}).solve(np.concatenate([r, np.zeros(k)]))
    except RuntimeError:  # (singular)
        return lam
    lam[:] = 0.0
    lam[rows] = sol[n:n + rows.size]
    return lam
