"""Equality-constrained sparse QPs solved by one factorisation of their KKT matrix.

When a QP of the sparse path has no inequality rows and no finite simple bounds (every row has
``l == u``: the SQP subproblem of an equality-constrained NLP, such as COPS' hanging chain), its
solution is that of one linear system, the KKT conditions::

    [ P   C^T ] [  x ]   [ -q ]
    [ C    0  ] [ -lam ] = [  b ]

(sqpkit's convention ``P x + q = C^T lam``). An interior-point or active-set solver spends many
factorisations of the same matrix on it and, at tight tolerances, may stop short (Clarabel ends
``AlmostSolved`` on the chain at n = 6 404, where this takes one sparse LU of 44 ms). The QP is
convex on the sparse path (the Hessian is convexified before), so a nonsingular KKT matrix gives
its unique minimiser; a singular one (dependent rows, a Hessian singular on the rows' null
space) is reported as not solved, and the SQP's QP chain goes on with its backends. The answer is
checked like every other (:func:`sqpkit.qp.base.acceptable`).

With CVXOPT installed, the system is solved by CHOLMOD's ``L D L^T`` factorisation (no
pivoting) of the quasi-definite matrix ``[[P, C^T], [C, -eps I]]`` (:data:`KKT_REG`; it has
such a factorisation in every symmetric order when ``P`` is positive definite: Vanderbei 1995),
whose symbolic analysis is kept while the pattern stays (:class:`sqpkit.sparse.Cholmod`), and
iterative refinement against the unregularised matrix removes ``eps`` (at most
:data:`KKT_REFINE` steps, to a residual of :data:`KKT_RESIDUAL` relative to the right-hand
side); when that does not converge (a singular KKT matrix), or without CVXOPT, SciPy's SuperLU
(``scipy.sparse.linalg.splu``, its default COLAMD ordering) solves it.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from ..sparse import Cholmod, kkt_order
from .base import QPAnswer, QPBackend, QPData, gather_map, pattern_key, same_pattern

__all__ = ["EqualityKKT", "equality_only", "KKT_REG", "KKT_REFINE", "KKT_RESIDUAL"]

#: The quasi-definite regularisation ``-eps I`` of the KKT matrix's zero block (absolute: the
#: refinement removes it) ...
KKT_REG = 1e-10
#: A pivot of the ``L D L^T`` factorisation within this (times ``eps``) of zero, or a number of
#: negative pivots other than the number of rows (the inertia of a KKT matrix whose ``P`` is
#: positive definite on the rows' null space), sends the system to SuperLU: a dependent row
#: or a nearly singular matrix is then reported as before.
KKT_PIVOT_MIN = 100.0
#: ... at most this many refinement steps ...
KKT_REFINE = 6
#: ... to a residual ``||K z - rhs||_inf <= KKT_RESIDUAL * max(1, ||rhs||_inf)`` (SuperLU's
#: partial-pivoting LU reaches about 1e-12 on COPS' chain); else SuperLU.
KKT_RESIDUAL = 1e-12


def equality_only(qp: QPData) -> bool:
    """Whether ``qp`` is sparse with only equality rows and no finite simple bound."""
    n = qp.n
    return (sp.issparse(qp.C) or qp.m == 0) and sp.issparse(qp.P) \
        and bool(np.all(qp.lo[n:] == qp.up[n:])) and bool(np.all(np.isfinite(qp.lo[n:]))) \
        and not np.any(np.isfinite(qp.lo[:n])) and not np.any(np.isfinite(qp.up[:n]))


class EqualityKKT(QPBackend):
    """The sparse path's solver of equality-only QPs (not a general backend: the QP chain of
    :class:`sqpkit.qp.subproblem.SubproblemSolver` tries it first on the QPs of
    :func:`equality_only`; it answers "not found" on any other QP)."""

    name = "kkt"
    sparse_capable = True

    def __init__(self, options: dict[str, Any] | None = None):
        super().__init__(options)
        self._chol = Cholmod(ldl=True) if Cholmod.available() else None
        self._map: tuple[Any, ...] | None = None  # (patterns of P and C, gather map of K)
        self.n_ldl = 0
        self.n_lu = 0

    def _lower(self, P: sp.csc_matrix, C: Any) -> sp.csc_matrix:
        """The lower triangle of ``[[P, C^T], [C, -eps I]]`` (CSC, sorted), gathered from the
        data of ``P`` and ``C`` by a map kept while their patterns stay."""
        m = C.shape[0]
        cached = self._map
        if cached is None or not (same_pattern(P, cached[0]) and same_pattern(C, cached[1])):
            E = -KKT_REG * sp.identity(m, format="csc")
            perm, idx, ptr, shape = gather_map(
                [P, C, E], lambda P_, C_, E_: sp.bmat([[sp.tril(P_), None], [C_, E_]]))
            cached = self._map = (pattern_key(P), pattern_key(C), perm, idx, ptr, shape,
                                  E.data)
        data = np.concatenate((P.data, C.data, cached[6]))[cached[2]]
        return sp.csc_matrix((data, cached[3], cached[4]), shape=cached[5])

    def _solve_ldl(self, P: sp.csc_matrix, C: Any, rhs: np.ndarray) -> np.ndarray | None:
        """The KKT solution by the regularised ``L D L^T`` and refinement, or None."""
        assert self._chol is not None
        n = P.shape[0]
        m = C.shape[0]
        F = self._chol.factor(self._lower(P, C), lambda: kkt_order(P, C)) if m \
            else self._chol.factor(P)
        if F is None:
            return None
        d = 1.0 / self._chol.solve(F, np.ones(n + m), sys=6)  # (D's diagonal)
        if np.count_nonzero(d < 0.0) != m or not np.all(np.abs(d) > KKT_PIVOT_MIN * KKT_REG):
            return None
        self.n_ldl += 1
        tol = KKT_RESIDUAL * max(1.0, float(np.abs(rhs).max(initial=0.0)))
        Ct = C.T
        sol = self._chol.solve(F, rhs)
        for _ in range(KKT_REFINE + 1):
            if not np.all(np.isfinite(sol)):
                return None
            x, y = sol[:n], sol[n:]
            r = rhs - np.concatenate((P @ x + Ct @ y, C @ x))
            if float(np.abs(r).max(initial=0.0)) <= tol:
                return sol
            sol = sol + self._chol.solve(F, r)
        return None

    def solve(self, qp: QPData, x0: np.ndarray | None = None, lam0: np.ndarray | None = None,
              z0: np.ndarray | None = None) -> QPAnswer:
        t0 = time.perf_counter()
        if not equality_only(qp):
            return QPAnswer(False, backend=self.name, extras={"error": "not an equality QP"})
        n, m = qp.n, qp.m
        P = qp.P if sp.isspmatrix_csc(qp.P) else sp.csc_matrix(qp.P)
        rhs = np.concatenate((-qp.q, qp.lo[n:]))
        sol = None
        if self._chol is not None:
            C = qp.C if sp.isspmatrix_csr(qp.C) else sp.csr_matrix(qp.C if m else (0, n))
            if not P.has_sorted_indices:
                P = P.sorted_indices()
            if not C.has_sorted_indices:
                C = C.sorted_indices()
            sol = self._solve_ldl(P, C, rhs)
        if sol is not None:
            return QPAnswer(True, x=sol[:n], lam=-sol[n:], z=np.zeros(n), backend=self.name,
                            solve_time=time.perf_counter() - t0)
        self.n_lu += 1
        K: Any = sp.bmat([[P, sp.csr_matrix(qp.C).T], [qp.C, None]], format="csc") if m else P
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("error", sla.MatrixRankWarning)
                sol = sla.splu(K).solve(rhs)
        except (RuntimeError, sla.MatrixRankWarning) as err:  # exactly singular
            return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                            extras={"error": f"{type(err).__name__}: {err}"})
        if not np.all(np.isfinite(sol)):
            return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                            extras={"error": "non-finite solution (singular KKT matrix)"})
        return QPAnswer(True, x=sol[:n], lam=-sol[n:], z=np.zeros(n), backend=self.name,
                        solve_time=time.perf_counter() - t0)
