"""Every QP solver that qpsolvers finds installed, as a sqpkit backend of the same name.

Conversion at the boundary: sqpkit's two-sided rows ``l <= C x <= u`` become qpsolvers'
``A x = b`` (rows with ``l == u``) and ``G x <= h`` (one row per finite side); qpsolvers'
multipliers (``P x + q + G^T z + A^T y + z_box = 0``) become sqpkit's (``P x + q = C^T lam + z``).

Tolerances: the values in :data:`DEFAULT_OPTIONS` are sqpkit's named defaults, applied where a
backend's own default is too loose for SQP steps; ``SQP(qp_options={...})`` overrides any of them
and is passed to the backend unchanged.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import numpy as np
import scipy.sparse as sp

from .base import QPAnswer, QPBackend

__all__ = ["QpsolversBackend", "DEFAULT_OPTIONS", "available"]

#: sqpkit's default options per backend (keyword arguments passed through qpsolvers).
DEFAULT_OPTIONS: dict[str, dict[str, Any]] = {
    # operator splitting: its default 1e-3 tolerances are far too loose for SQP steps
    "osqp": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 50_000},
    # proxqp's defaults return inaccurate answers without its duality-gap check
    "proxqp": {
        "eps_abs": 1e-9,
        "eps_rel": 0.0,
        "check_duality_gap": True,
        "eps_duality_gap_abs": 1e-9,
        "eps_duality_gap_rel": 0.0,
        "max_iter": 500,
    },
    "highs": {
        "primal_feasibility_tolerance": 1e-10,
        "dual_feasibility_tolerance": 1e-10,
        "output_flag": False,
    },
    "qpalm": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iter": 50_000},
    "scs": {"eps_abs": 1e-9, "eps_rel": 1e-9, "max_iters": 100_000},
    "clarabel": {"tol_gap_abs": 1e-10, "tol_gap_rel": 1e-10, "tol_feas": 1e-10},
    "piqp": {"eps_abs": 1e-10, "eps_rel": 1e-10},
    "cvxopt": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
    "ecos": {"abstol": 1e-10, "reltol": 1e-10, "feastol": 1e-10},
}

#: The time-limit setting [s] of the backends that have one (their own names).
TIME_LIMIT_OPTION = {"osqp": "time_limit", "clarabel": "time_limit", "highs": "time_limit",
                     "scs": "time_limit_secs"}

#: Backends that use a primal initial guess (qpsolvers' ``initvals``).
WARM_STARTED = {"osqp", "proxqp", "qpalm", "highs"}

#: Backends that reject infinite entries in box bounds: finite box sides are passed as rows.
NEEDS_FINITE_BOX = {"ecos", "cvxopt", "scs"}


#: Settings of the backends whose Python library does not list them: the names their
#: documentation gives for a QP solve (cvxopt.solvers.options, scs settings, ecos.solve keywords,
#: quadprog.solve_qp's one keyword).
DOCUMENTED_OPTIONS: dict[str, tuple[str, ...]] = {
    "cvxopt": ("show_progress", "maxiters", "abstol", "reltol", "feastol", "refinement",
               "kktreg", "kktsolver"),
    "scs": ("normalize", "scale", "adaptive_scale", "rho_x", "max_iters", "eps_abs", "eps_rel",
            "eps_infeas", "alpha", "time_limit_secs", "verbose", "warm_start",
            "acceleration_lookback", "acceleration_interval", "write_data_filename",
            "log_csv_filename"),
    "ecos": ("feastol", "abstol", "reltol", "feastol_inacc", "abstol_inacc", "reltol_inacc",
             "max_iters", "nitref", "verbose"),
    "quadprog": ("factorized",),
}


def _public(obj: Any) -> list[str]:
    return [a for a in dir(obj) if not a.startswith("_") and not callable(getattr(obj, a))]


def option_names(name: str) -> list[str] | None:
    """The settings the qpsolvers backend ``name`` accepts, read from its library where it
    lists them (None when neither the library nor :data:`DOCUMENTED_OPTIONS` does)."""
    try:
        if name == "osqp":
            from osqp import ext_builtin

            # (+ qpsolvers' raise_error and osqp's older names it still maps)
            return [*_public(ext_builtin.OSQPSettings()), "raise_error", "polish", "warm_start"]
        if name == "clarabel":
            import clarabel

            return [a for a in _public(clarabel.DefaultSettings()) if a != "default"]
        if name == "piqp":
            import piqp

            return _public(piqp.DenseSolver().settings)
        if name == "proxqp":
            from proxsuite import proxqp

            return [*_public(proxqp.dense.QP(1, 0, 0).settings), "rho", "mu_eq", "mu_in"]
        if name == "qpalm":
            import qpalm

            return _public(qpalm.Settings())
        if name == "highs":
            import highspy

            return _public(highspy.Highs().getOptions())
    except Exception:  # noqa: BLE001 - a library without the introspection: trial solve only
        return None
    names = DOCUMENTED_OPTIONS.get(name)
    return list(names) if names is not None else None


def available() -> list[str]:
    """Names of the QP solvers qpsolvers can run here."""
    import qpsolvers

    return list(qpsolvers.available_solvers)


def _almost(sol: Any) -> bool:
    """Whether a not-found qpsolvers solution is Clarabel's ``AlmostSolved``: its iterate met
    Clarabel's reduced tolerances (ours are 1e-10); on the sparse path it goes to sqpkit's
    answer check like any other answer rather than being discarded (on the COPS chain at n = 6 404
    and the robot arm at n = 1 810 it passes the check where the next backends fail or take
    seconds)."""
    status = getattr(sol, "extras", {}).get("status")
    return status is not None and str(status).endswith("AlmostSolved")


class QpsolversBackend(QPBackend):
    """Calls ``qpsolvers.solve_problem`` with the solver ``name``."""

    def __init__(self, name: str, options: dict[str, Any] | None = None):
        import qpsolvers

        self.name = name
        self.warm_start = name in WARM_STARTED
        self._sparse = name not in qpsolvers.dense_solvers
        self.sparse_capable = name in qpsolvers.sparse_solvers
        merged = dict(DEFAULT_OPTIONS.get(name, {}))
        merged.update(options or {})
        super().__init__(merged)

    def option_names(self) -> list[str] | None:
        return option_names(self.name)

    def _mat(self, M: Any) -> Any:
        if M is None:
            return None
        return sp.csc_matrix(M) if self._sparse or sp.issparse(M) else M

    def solve(self, qp, x0=None, lam0=None, z0=None) -> QPAnswer:  # type: ignore[override]
        import qpsolvers

        # copies: some qpsolvers wrappers write into the arrays they are given (hpipm replaces
        # infinite bounds in place), and these are views of the SQP's step bounds
        n, C, l, u = qp.n, qp.C, qp.l.copy(), qp.u.copy()  # noqa: E741 (the QP's l <= C x <= u)
        eq = l == u
        ie = np.flatnonzero(eq)
        iu = np.flatnonzero(~eq & np.isfinite(u))
        il = np.flatnonzero(~eq & np.isfinite(l))
        sparse_in = sp.issparse(C)
        stack = sp.vstack if sparse_in else np.vstack
        G_parts = [C[iu], -C[il]]
        h_parts = [u[iu], -l[il]]
        jb_u = jb_l = np.zeros(0, dtype=int)
        lb: np.ndarray | None = qp.lb.copy()
        ub: np.ndarray | None = qp.ub.copy()
        if self.name in NEEDS_FINITE_BOX:
            jb_u = np.flatnonzero(np.isfinite(qp.ub))
            jb_l = np.flatnonzero(np.isfinite(qp.lb))
            E = sp.identity(n, format="csr") if sparse_in else np.eye(n)
            G_parts += [E[jb_u], -E[jb_l]]
            h_parts += [qp.ub[jb_u], -qp.lb[jb_l]]
            lb = ub = None
        elif not (np.any(np.isfinite(qp.lb)) or np.any(np.isfinite(qp.ub))):
            lb = ub = None
        G: Any = stack(G_parts)
        h: np.ndarray | None = np.concatenate(h_parts)
        if G is not None and G.shape[0] == 0:
            G = h = None
        A = C[ie] if ie.size else None
        b = l[ie] if ie.size else None
        problem = qpsolvers.Problem(
            self._mat(qp.P), qp.q, self._mat(G), h, self._mat(A), b, lb, ub
        )
        options = self.options
        limit_name = TIME_LIMIT_OPTION.get(self.name)
        if self.time_limit is not None and limit_name is not None:
            limit = min(self.time_limit, options.get(limit_name, np.inf))
            options = {**options, limit_name: limit if self.name != "scs" else 1e3 * limit}
        t0 = time.perf_counter()
        try:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                sol = qpsolvers.solve_problem(
                    problem, solver=self.name, initvals=x0 if self.warm_start else None,
                    **options,
                )
        except Exception as err:  # noqa: BLE001 - a backend failure is a status, not a crash
            return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                            extras={"error": f"{type(err).__name__}: {err}"})
        dt = time.perf_counter() - t0
        # (the sparse path only: the dense catalogue's runs are measured as they are)
        if (not sol.found and not (sparse_in and _almost(sol))) or sol.x is None:
            status = str(getattr(sol, "extras", {}).get("status", ""))
            return QPAnswer(False, backend=self.name, solve_time=dt,
                            infeasible=sparse_in and self.name == "clarabel" and status.endswith(
                                "PrimalInfeasible"))
        lam = np.zeros(qp.m)
        if ie.size and sol.y is not None:
            lam[ie] = -np.asarray(sol.y, dtype=float)
        zg = np.asarray(sol.z, dtype=float) if sol.z is not None else np.zeros(0)
        k = 0
        for rows, sign in ((iu, -1.0), (il, 1.0)):
            if zg.size >= k + rows.size:
                lam[rows] += sign * zg[k:k + rows.size]
            k += rows.size
        z = np.zeros(n)
        if self.name in NEEDS_FINITE_BOX:
            if zg.size >= k + jb_u.size + jb_l.size:
                z[jb_u] -= zg[k:k + jb_u.size]
                z[jb_l] += zg[k + jb_u.size:k + jb_u.size + jb_l.size]
        elif sol.z_box is not None and lb is not None:
            z = -np.asarray(sol.z_box, dtype=float)
        return QPAnswer(True, x=np.asarray(sol.x, dtype=float), lam=lam, z=z,
                        backend=self.name, solve_time=dt)
