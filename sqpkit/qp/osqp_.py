"""OSQP called directly on the sparse path, with structure reuse (and the common machinery of
the structure-reusing backends, :class:`ReusingBackend`).

OSQP (Stellato, Banjac, Goulart, Bemporad and Boyd, "OSQP: an operator splitting solver for
quadratic programs", Math. Prog. Comp. 2020) factorises its KKT matrix at ``setup`` and takes
new values for an unchanged sparsity pattern through ``update(q=, l=, u=, Px=, Ax=)``: ``Px``
the data of ``triu(P)`` and ``Ax`` that of ``A``, in the CSC order of the matrices given at
setup (OSQP's documentation, "Update matrices"), after which it refactorises numerically only;
and it starts from the previous solution (``warm_starting``) or from ``warm_start(x=, y=)``.
This backend keeps one ``osqp.OSQP`` and calls ``update`` whenever the QP's pattern (``P``'s,
``C``'s, which variables have a finite bound) is the previous one's; anything else, and any
failed solve, is a fresh ``setup``. Every answer still goes through sqpkit's check
(:func:`sqpkit.qp.base.acceptable`) like any other backend's. Dense QPs go through qpsolvers
as before (:class:`~sqpkit.qp.qpsolvers_.QpsolversBackend`): nothing changes on the dense path.

Conversion at the boundary: OSQP's ``l <= A x <= u`` is sqpkit's rows ``C`` stacked over one
identity row per variable with a finite bound; OSQP's stationarity ``P x + q + A^T y = 0``
gives sqpkit's (``P x + q = C^T lam + z``) ``lam = -y`` on the rows and ``z = -y`` on the
bound rows.

Tolerances (:data:`OSQP_OPTIONS`): sqpkit's qpsolvers defaults for OSQP (``eps_abs = eps_rel =
1e-9``, ``max_iter = 50000``), OSQP's polishing off (its default). Measured (ours): with these,
every QP of the dmpc shooting closed loop (Np = 200, 214 QPs) passes sqpkit's check at 1e-8
with and without polishing (unpolished 15 % faster); on COPS steering (nh = 200) both solve all
45 QPs with the same iterates; on COPS chain (nh = 100) OSQP's answer is accepted for 64 of 90
QPs unpolished and 61 of 90 polished (the rest go to the fallback). Polishing bought no
accepted answer and prints a note on QPs without an active set, so it stays off
(``qp_options={'polish': True}`` turns it on).
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import QPAnswer, QPData, gather_map, pattern_key, same_pattern
from .qpsolvers_ import DEFAULT_OPTIONS, QpsolversBackend

__all__ = ["ReusingBackend", "OsqpBackend", "OSQP_OPTIONS"]

#: The direct OSQP backend's settings on the sparse path (see the module docstring).
OSQP_OPTIONS: dict[str, Any] = {**DEFAULT_OPTIONS["osqp"], "polishing": False}
#: OSQP's older setting names (qpsolvers' and OSQP 0.6's) and their OSQP 1.x names.
_OSQP_RENAMED = {"polish": "polishing", "warm_start": "warm_starting"}


class ReusingBackend(QpsolversBackend):
    """A sparse QP backend that keeps its solver object between calls and hands it new values
    (``update``) while the QP's structure is unchanged; dense QPs go through qpsolvers.

    Subclasses implement :meth:`_setup`, :meth:`_update` and :meth:`_run` on the structure
    of :meth:`_structure`. A failed or refused setup or solve forgets the solver (the next QP
    sets up afresh), as does an exception, which becomes a not-found answer.

    Attributes
    ----------
    n_setup, n_update : int
        How many sparse solves began with a fresh setup and how many with an update.
    """

    def __init__(self, name: str, options: dict[str, Any] | None = None):
        super().__init__(name, options)
        self._solver: Any = None
        self._key: tuple | None = None
        self._maps: dict[str, Any] = {}
        self.n_setup = 0
        self.n_update = 0

    def forget(self) -> None:
        """Drop the solver and its structure: the next sparse QP sets up afresh."""
        self._solver = self._key = None

    def solve(self, qp: QPData, x0: np.ndarray | None = None, lam0: np.ndarray | None = None,
              z0: np.ndarray | None = None) -> QPAnswer:
        if not (sp.issparse(qp.P) or sp.issparse(qp.C)):
            return super().solve(qp, x0, lam0, z0)
        t0 = time.perf_counter()
        try:
            P, C, reuse = self._structure(qp)
            if reuse:
                self._update(qp, P, C)
                self.n_update += 1
            else:
                self._solver = None
                self._solver = self._setup(qp, P, C)
                self.n_setup += 1
            ans = self._run(qp, x0, lam0, z0)
        except Exception as err:  # noqa: BLE001 - a backend failure is a status, not a crash
            self.forget()
            return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                            extras={"error": f"{type(err).__name__}: {err}"})
        ans.solve_time = time.perf_counter() - t0
        ans.extras["reused"] = reuse
        if not ans.found:
            self.forget()
        return ans

    def _structure(self, qp: QPData) -> tuple[sp.csc_matrix, sp.csr_matrix, bool]:
        """``P`` (CSC) and ``C`` (CSR), sorted, and whether the solver can be updated: same
        patterns, same equality rows and finite bounds as the QP it was set up for (the maps
        of :meth:`_maps_for` are rebuilt when not)."""
        P = qp.P if sp.isspmatrix_csc(qp.P) else sp.csc_matrix(qp.P)
        if not P.has_sorted_indices:
            P = P.sorted_indices()
        C = qp.C if sp.isspmatrix_csr(qp.C) else sp.csr_matrix(qp.C if qp.m else (0, qp.n))
        if not C.has_sorted_indices:
            C = C.sorted_indices()
        masks = self._masks(qp)
        key = self._key
        same = key is not None and same_pattern(P, key[0]) and same_pattern(C, key[1]) and \
            key[2] == masks
        if not same:
            self._key = (pattern_key(P), pattern_key(C), masks)
            self._maps = self._maps_for(qp, P, C)
        return P, C, same and self._solver is not None

    def _masks(self, qp: QPData) -> bytes:
        """What else the structure depends on (which rows are equalities, which bounds are
        finite), as bytes."""
        eq = qp.l == qp.u
        return b"|".join((eq.tobytes(), np.isfinite(qp.lb).tobytes(),
                          np.isfinite(qp.ub).tobytes()))

    def _maps_for(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> dict[str, Any]:
        raise NotImplementedError

    def _setup(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> Any:
        raise NotImplementedError

    def _update(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> None:
        raise NotImplementedError

    def _run(self, qp: QPData, x0: np.ndarray | None, lam0: np.ndarray | None,
             z0: np.ndarray | None) -> QPAnswer:
        raise NotImplementedError

    @staticmethod
    def _gathered(mp: tuple, parts: list[Any]) -> sp.csc_matrix:
        """The matrix of the map ``mp`` (:func:`~sqpkit.qp.base.gather_map`) from ``parts``."""
        perm, indices, indptr, shape = mp
        data = np.concatenate([M.data for M in parts]) if len(parts) > 1 else parts[0].data
        return sp.csc_matrix((data[perm], indices, indptr), shape=shape)


def _box_rows(qp: QPData) -> np.ndarray:
    """The variables with a finite bound (one identity row each)."""
    return np.flatnonzero(np.isfinite(qp.lb) | np.isfinite(qp.ub))


class OsqpBackend(ReusingBackend):
    """OSQP: sparse QPs solved by a persistent ``osqp.OSQP`` (``update`` when the structure is
    unchanged, warm-started), dense QPs through qpsolvers (see the module docstring)."""

    def __init__(self, options: dict[str, Any] | None = None):
        super().__init__("osqp", options)
        self.warm_start = True

    def _settings(self) -> dict[str, Any]:
        out = dict(OSQP_OPTIONS)
        for k, v in self.options.items():
            if k != "raise_error":
                out[_OSQP_RENAMED.get(k, k)] = v
        out["verbose"] = False
        if self.time_limit is not None:
            out["time_limit"] = min(self.time_limit, out.get("time_limit", np.inf))
        return out

    def _maps_for(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> dict[str, Any]:
        rows = _box_rows(qp)
        E = sp.csr_matrix((np.ones(rows.size), rows, np.arange(rows.size + 1)),
                          shape=(rows.size, qp.n))
        return {"rows": rows, "E": E, "P": gather_map([P], lambda T: sp.triu(T, format="csc")),
                "A": gather_map([C, E], lambda T, S: sp.vstack([T, S], format="csc"))}

    def _data(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> tuple:
        mp = self._maps
        rows = mp["rows"]
        return (self._gathered(mp["P"], [P]), self._gathered(mp["A"], [C, mp["E"]]),
                np.concatenate((qp.l, qp.lb[rows])), np.concatenate((qp.u, qp.ub[rows])))

    def _setup(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> Any:
        import osqp

        Pu, A, lo, up = self._data(qp, P, C)
        solver = osqp.OSQP()
        solver.setup(Pu, qp.q.copy(), A, lo, up, **self._settings())
        return solver

    def _update(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> None:
        Pu, A, lo, up = self._data(qp, P, C)
        self._solver.update(q=qp.q.copy(), l=lo, u=up, Px=Pu.data, Ax=A.data)
        if self.time_limit is not None:
            self._solver.update_settings(time_limit=self._settings()["time_limit"])

    def _run(self, qp: QPData, x0: np.ndarray | None, lam0: np.ndarray | None,
             z0: np.ndarray | None) -> QPAnswer:
        import osqp

        rows = self._maps["rows"]
        if x0 is not None and x0.shape == (qp.n,):
            y0 = None
            if lam0 is not None and z0 is not None and lam0.shape == (qp.m,) and \
                    z0.shape == (qp.n,):
                y0 = -np.concatenate((lam0, z0[rows]))
            self._solver.warm_start(x=x0, y=y0)
        res = self._solver.solve(raise_error=False)  # (a failure is a status)
        if res.info.status_val != osqp.SolverStatus.OSQP_SOLVED or res.x is None:
            return QPAnswer(False, backend=self.name, extras={"status": str(res.info.status)})
        y = np.asarray(res.y, dtype=float)
        z = np.zeros(qp.n)
        z[rows] = -y[qp.m:]
        return QPAnswer(True, x=np.array(res.x, dtype=float), lam=-y[:qp.m], z=z,
                        backend=self.name, extras={"iter": int(res.info.iter)})
