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

The LU is SciPy's SuperLU (``scipy.sparse.linalg.splu``) with its default COLAMD ordering.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

from .base import QPAnswer, QPBackend, QPData

__all__ = ["EqualityKKT", "equality_only"]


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

    def solve(self, qp: QPData, x0: np.ndarray | None = None, lam0: np.ndarray | None = None,
              z0: np.ndarray | None = None) -> QPAnswer:
        t0 = time.perf_counter()
        if not equality_only(qp):
            return QPAnswer(False, backend=self.name, extras={"error": "not an equality QP"})
        n, m = qp.n, qp.m
        P = sp.csc_matrix(qp.P)
        K: Any = sp.bmat([[P, sp.csr_matrix(qp.C).T], [qp.C, None]], format="csc") if m else P
        rhs = np.concatenate((-qp.q, qp.lo[n:]))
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
