"""ProxQP called directly on the sparse path, with structure reuse.

ProxQP (Bambade, El-Kazdadi, Taylor and Carpentier, "PROX-QP: Yet another Quadratic
Programming Solver for Robotics and beyond", RSS 2022; proxsuite) solves
``min 1/2 x^T H x + g^T x  s.t.  A x = b,  l <= C x <= u``; its sparse ``proxqp.sparse.QP``
is set up by ``init(H, g, A, b, C, l, u)`` (the symbolic factorisation, the preconditioner)
and takes new values for the same sparsity pattern through ``update(H=, g=, A=, b=, C=, l=,
u=)``, keeping the symbolic work (and, by default, the preconditioner), after which a solve
starts from the previous result (``InitialGuess.WARM_START_WITH_PREVIOUS_RESULT``). This
backend keeps one ``QP`` object and updates it while the QP's pattern, its split into
equalities and inequalities and its finite bounds are those of the previous call; otherwise,
and after any failed solve, a fresh ``QP`` and ``init``. Every answer still goes through
sqpkit's check. Dense QPs go through qpsolvers as before.

Conversion at the boundary: sqpkit's equality rows (``l == u``) are ProxQP's ``A x = b``; the
other rows, stacked over one identity row per variable with a finite bound, are its
``l <= C x <= u`` (infinite sides as +-1e20, ProxQP's "no bound"); its stationarity
``H x + g + A^T y + C^T z = 0`` gives sqpkit's ``lam = -y`` on equality rows, ``lam = -z`` on the
others and ``z = -z`` on the bound rows. Tolerances: sqpkit's qpsolvers defaults for ProxQP
(:data:`sqpkit.qp.qpsolvers_.DEFAULT_OPTIONS`, duality-gap check on).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import QPAnswer, QPData, gather_map
from .osqp_ import ReusingBackend, _box_rows

__all__ = ["ProxqpBackend"]

#: ProxQP's "no bound" (qpsolvers and ProxQP's examples use +-1e20 for an absent side).
_PROXQP_INF = 1e20
#: Options that are arguments of ``init`` rather than settings.
_INIT_ARGS = ("rho", "mu_eq", "mu_in")


class ProxqpBackend(ReusingBackend):
    """ProxQP: sparse QPs solved by a persistent ``proxqp.sparse.QP`` (``update`` when the
    structure is unchanged, warm-started from the previous result), dense QPs through
    qpsolvers (see the module docstring)."""

    def __init__(self, options: dict[str, Any] | None = None):
        super().__init__("proxqp", options)

    def _maps_for(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> dict[str, Any]:
        eq = qp.l == qp.u
        rows = _box_rows(qp)
        E = sp.csr_matrix((np.ones(rows.size), rows, np.arange(rows.size + 1)),
                          shape=(rows.size, qp.n))
        return {"eq": eq, "rows": rows, "E": E,
                "H": gather_map([P], lambda T: sp.triu(T, format="csc")),
                "A": gather_map([C], lambda T: T[eq]),
                "C": gather_map([C, E], lambda T, S: sp.vstack([T[~eq], S], format="csc"))}

    def _data(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> dict[str, Any]:
        mp = self._maps
        eq, rows = mp["eq"], mp["rows"]
        lo = np.concatenate((qp.l[~eq], qp.lb[rows]))
        up = np.concatenate((qp.u[~eq], qp.ub[rows]))
        return {"H": self._gathered(mp["H"], [P]), "g": qp.q.copy(),
                "A": self._gathered(mp["A"], [C]), "b": qp.l[eq].copy(),
                "C": self._gathered(mp["C"], [C, mp["E"]]),
                "l": np.maximum(lo, -_PROXQP_INF), "u": np.minimum(up, _PROXQP_INF)}

    def _setup(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> Any:
        from proxsuite import proxqp

        args = self._data(qp, P, C)
        solver = proxqp.sparse.QP(qp.n, args["A"].shape[0], args["C"].shape[0])
        solver.settings.verbose = False
        init_args = {}
        for k, v in self.options.items():
            if k in _INIT_ARGS:
                init_args[k] = v
            else:
                setattr(solver.settings, k, v)
        solver.settings.initial_guess = proxqp.InitialGuess.EQUALITY_CONSTRAINED_INITIAL_GUESS
        solver.init(**args, **init_args)
        return solver

    def _update(self, qp: QPData, P: sp.csc_matrix, C: sp.csr_matrix) -> None:
        from proxsuite import proxqp

        self._solver.update(**self._data(qp, P, C))
        self._solver.settings.initial_guess = \
            proxqp.InitialGuess.WARM_START_WITH_PREVIOUS_RESULT

    def _run(self, qp: QPData, x0: np.ndarray | None, lam0: np.ndarray | None,
             z0: np.ndarray | None) -> QPAnswer:
        from proxsuite import proxqp

        self._solver.solve()
        res = self._solver.results
        if res.info.status != proxqp.QPSolverOutput.PROXQP_SOLVED:
            return QPAnswer(False, backend=self.name, extras={"status": str(res.info.status)})
        eq, rows = self._maps["eq"], self._maps["rows"]
        zin = np.asarray(res.z, dtype=float)
        n_in = int(np.count_nonzero(~eq))
        lam = np.zeros(qp.m)
        lam[eq] = -np.asarray(res.y, dtype=float)
        lam[~eq] = -zin[:n_in]
        z = np.zeros(qp.n)
        z[rows] = -zin[n_in:]
        return QPAnswer(True, x=np.array(res.x, dtype=float), lam=lam, z=z, backend=self.name,
                        extras={"iter": int(res.info.iter)})
