"""PIQP called directly on the sparse path, with structure reuse.

On the sparse path the SQP's QPs keep one sparsity pattern from iteration to iteration (the
Jacobian's, the Hessian's) and, in MPC, from solve to solve. PIQP (Schwan, Jiang, Kuhn and
Jones, "PIQP: A Proximal Interior-Point Quadratic Programming Solver", IEEE CDC 2023) takes
new values for an unchanged pattern through ``SparseSolver.update``, which keeps its symbolic
factorisation (the fill-reducing ordering and the KKT pattern) instead of a new ``setup``.
This backend keeps one ``SparseSolver`` and calls ``update`` whenever the pattern, the split of
the rows into equalities and inequalities, and which bounds are finite are those of the
previous call; anything else is a fresh ``setup``. Every answer still goes through sqpkit's
check (:func:`sqpkit.qp.base.acceptable`) like any other backend's.

Dense QPs (the dense path, or a fallback there) go through qpsolvers exactly as before
(:class:`~sqpkit.qp.qpsolvers_.QpsolversBackend`), so nothing changes on the dense path.

Conversion at the boundary: sqpkit's rows ``l <= C x <= u`` become PIQP's ``A x = b`` (rows with
``l == u``) and ``h_l <= G x <= h_u`` (the others, infinite sides kept infinite); PIQP's
stationarity ``P x + c + A^T y + G^T (z_u - z_l) + z_bu - z_bl = 0`` gives sqpkit's
(``P x + q = C^T lam + z``) ``lam = -y`` on equality rows, ``lam = z_l - z_u`` on the others
and ``z = z_bl - z_bu``.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import QPAnswer, QPData
from .qpsolvers_ import QpsolversBackend

__all__ = ["PiqpBackend", "RETRY_OPTIONS"]

#: A sparse solve that ends ``PIQP_MAX_ITER_REACHED`` is solved again, from the same set-up,
#: with these settings (unless ``qp_options`` sets them): iterative refinement of every KKT
#: solve, not only at small regularisations (ours, measured on the QPs of the COPS runs: the
#: first QP of the robot arm at n = 1 810 ends ``PIQP_MAX_ITER_REACHED`` after 250
#: iterations without it and takes 9 with it; on catmix at n = 577, 3 of 327 QPs fail, not 62.
#: Not the first try: on the Goddard rocket at n = 205, 80 of 400 QPs that take 9 iterations
#: without it reach the limit with it.)
RETRY_OPTIONS: dict[str, Any] = {"iterative_refinement_always_enabled": True}


def _pattern(M: sp.csc_matrix) -> tuple[tuple[int, int], np.ndarray, np.ndarray]:
    return M.shape, M.indptr, M.indices


def _same(a: Any, b: Any) -> bool:
    if a is None or b is None:
        return a is b
    return a[0] == b[0] and np.array_equal(a[1], b[1]) and np.array_equal(a[2], b[2])


class PiqpBackend(QpsolversBackend):
    """PIQP: sparse QPs solved by a persistent ``piqp.SparseSolver`` (``update`` when the
    structure is unchanged), dense QPs through qpsolvers.

    Attributes
    ----------
    n_setup, n_update : int
        How many sparse solves began with a fresh ``setup`` and how many with an ``update``.
    n_retry : int
        How many sparse solves were solved again with :data:`RETRY_OPTIONS`.
    """

    def __init__(self, options: dict[str, Any] | None = None):
        super().__init__("piqp", options)
        self._solver: Any = None
        self._key: tuple | None = None
        self._split_cache: tuple | None = None
        self.n_setup = 0
        self.n_update = 0
        self.n_retry = 0

    def solve(self, qp: QPData, x0: np.ndarray | None = None, lam0: np.ndarray | None = None,
              z0: np.ndarray | None = None) -> QPAnswer:
        if not (sp.issparse(qp.P) or sp.issparse(qp.C)):
            return super().solve(qp, x0, lam0, z0)
        t0 = time.perf_counter()
        try:
            return self._solve_sparse(qp, t0)
        except Exception as err:  # noqa: BLE001 - a backend failure is a status, not a crash
            self._solver = self._key = None
            return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                            extras={"error": f"{type(err).__name__}: {err}"})

    def _data(self, qp: QPData) -> tuple[dict[str, Any], tuple, np.ndarray]:
        """PIQP's arguments, the structure key, and the equality rows."""
        n, m = qp.n, qp.m
        P = qp.P if sp.isspmatrix_csc(qp.P) else sp.csc_matrix(qp.P)
        l, u = qp.l, qp.u  # noqa: E741 (the QP's l <= C x <= u)
        eq = l == u
        C = qp.C if sp.isspmatrix_csr(qp.C) else sp.csr_matrix(qp.C if m else (0, n))
        A, G = self._split(C, eq)
        if not P.has_sorted_indices:
            P = P.sorted_indices()
        args = {"P": P, "c": qp.q, "A": A, "b": l[eq].copy(), "G": G,
                "h_l": l[~eq].copy(), "h_u": u[~eq].copy(),
                "x_l": qp.lb.copy(), "x_u": qp.ub.copy()}
        key = (n, _pattern(P), _pattern(A), _pattern(G), eq.tobytes(),
               np.isfinite(args["h_l"]).tobytes(), np.isfinite(args["h_u"]).tobytes(),
               np.isfinite(args["x_l"]).tobytes(), np.isfinite(args["x_u"]).tobytes())
        return args, key, eq

    def _split(self, C: sp.csr_matrix, eq: np.ndarray) -> tuple[sp.csc_matrix, sp.csc_matrix]:
        """The equality rows ``A`` and the others ``G`` of ``C`` (CSC, sorted); the split of a
        pattern seen last time is a gather of ``C.data`` (no sparse slicing)."""
        if not C.has_sorted_indices:
            C = C.sorted_indices()
        cached = self._split_cache
        if cached is not None and cached[0] == C.shape and np.array_equal(cached[1], eq) \
                and np.array_equal(cached[2], C.indptr) and np.array_equal(cached[3], C.indices):
            A, G = (sp.csc_matrix((C.data[perm], idx, ptr), shape=shape)
                    for perm, idx, ptr, shape in cached[4])
            return A, G
        tagged = sp.csr_matrix((np.arange(1, C.nnz + 1, dtype=float), C.indices, C.indptr),
                               shape=C.shape)
        parts, out = [], []
        for rows in (eq, ~eq):
            T = sp.csc_matrix(tagged[rows]) if rows.any() else sp.csc_matrix((0, C.shape[1]))
            T.sort_indices()
            perm = T.data.astype(np.int64) - 1
            parts.append((perm, T.indices.copy(), T.indptr.copy(), T.shape))
            out.append(sp.csc_matrix((C.data[perm], T.indices, T.indptr), shape=T.shape))
        self._split_cache = (C.shape, eq.copy(), C.indptr.copy(), C.indices.copy(), parts)
        return out[0], out[1]

    def _fresh(self) -> Any:
        import piqp

        solver = piqp.SparseSolver()
        solver.settings.verbose = False
        for k, v in self.options.items():
            setattr(solver.settings, k, v)
        return solver

    def _retry(self) -> Any:
        """The last QP solved again with :data:`RETRY_OPTIONS` (those ``qp_options`` does not
        set), which are then reset for the next QPs; its status."""
        import piqp

        retry = {k: v for k, v in RETRY_OPTIONS.items() if k not in self.options}
        if not retry:
            return piqp.PIQP_MAX_ITER_REACHED
        settings = self._solver.settings
        saved = {k: getattr(settings, k) for k in retry}
        for k, v in retry.items():
            setattr(settings, k, v)
        self.n_retry += 1
        try:
            return self._solver.solve()
        finally:
            for k, v in saved.items():
                setattr(settings, k, v)

    def _solve_sparse(self, qp: QPData, t0: float) -> QPAnswer:
        import piqp

        args, key, eq = self._data(qp)
        old = self._key
        reuse = self._solver is not None and old is not None and old[0] == key[0] and all(
            _same(a, b) for a, b in zip(old[1:4], key[1:4])) and old[4:] == key[4:]
        if reuse:
            self._solver.update(**args)
            self.n_update += 1
        else:
            self._solver = self._fresh()
            self._solver.setup(args["P"], args["c"], args["A"], args["b"], args["G"],
                               args["h_l"], args["h_u"], args["x_l"], args["x_u"])
            self._key = key
            self.n_setup += 1
        status = self._solver.solve()
        if status == piqp.PIQP_MAX_ITER_REACHED:
            status = self._retry()
        dt = time.perf_counter() - t0
        if status != piqp.PIQP_SOLVED:
            # (a setup PIQP refused, e.g. a setting its sparse solver does not take, leaves the
            # solver un-set-up: never reuse it; the next QP sets up afresh)
            self._solver, self._key = None, None
            return QPAnswer(False, backend=self.name, solve_time=dt,
                            extras={"status": str(status)},
                            infeasible=status == piqp.PIQP_PRIMAL_INFEASIBLE)
        res = self._solver.result
        lam = np.zeros(qp.m)
        lam[eq] = -np.asarray(res.y, dtype=float)
        lam[~eq] = np.asarray(res.z_l, dtype=float) - np.asarray(res.z_u, dtype=float)
        z = np.asarray(res.z_bl, dtype=float) - np.asarray(res.z_bu, dtype=float)
        return QPAnswer(True, x=np.array(res.x, dtype=float), lam=lam, z=z, backend=self.name,
                        solve_time=dt, extras={"reused": reuse})
