"""What the large test-problem sets (:mod:`sqpkit.testing.cops`, :mod:`sqpkit.testing.cutest`)
share: the constraint violation and the SciPy / sqpkit / CasADi call arguments, built from a
problem's ``fun``, ``grad``, ``hess``, ``cons``, ``jac``, ``cons_hess``, ``bounds`` and its
arrays ``x0, lb, ub, cl, cu`` (the problem class supplies those)."""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["SolverInterfaces"]


class SolverInterfaces:
    """Mixin: violation and solver arguments of ``min f(x)  s.t.  cl <= c(x) <= cu,
    lb <= x <= ub`` (see the module docstring)."""

    x0: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    cl: np.ndarray
    cu: np.ndarray

    # supplied by the problem class
    m: Any
    fun: Any
    grad: Any
    hess: Any
    cons: Any
    jac: Any
    cons_hess: Any
    bounds: Any

    def violation(self, x: Any) -> float:
        """Largest violation of the constraints and bounds at ``x`` (absolute)."""
        x = np.asarray(x, dtype=float)
        c = self.cons(x)
        parts = [np.maximum(self.cl - c, 0), np.maximum(c - self.cu, 0),
                 np.maximum(self.lb - x, 0), np.maximum(x - self.ub, 0)]
        return float(max((p.max() for p in parts if p.size), default=0.0))

    def nonlinear_constraint(self, hess: bool = True) -> Any:
        """The constraints as one ``scipy.optimize.NonlinearConstraint`` with the sparse
        Jacobian (and, with ``hess``, the sparse ``hess(x, v)``; without, scipy's default: a
        quasi-Newton approximation for trust-constr)."""
        from scipy.optimize import NonlinearConstraint

        kw: dict[str, Any] = {"jac": self.jac}
        if hess:
            kw["hess"] = self.cons_hess
        return NonlinearConstraint(self.cons, np.array(self.cl), np.array(self.cu), **kw)

    def scipy_kwargs(self, hess: bool = True) -> dict[str, Any]:
        """Keyword arguments of ``scipy.optimize.minimize`` and ``sqpkit.minimize``: ``fun,
        x0, jac, bounds, constraints`` and, with ``hess``, the objective ``hess`` and each
        constraint's ``hess(x, v)`` (exact Hessian of the Lagrangian; drop it for SLSQP)."""
        kw: dict[str, Any] = {"fun": self.fun, "x0": np.array(self.x0), "jac": self.grad,
                              "bounds": self.bounds(),
                              "constraints": [self.nonlinear_constraint(hess)] if self.m else []}
        if hess:
            kw["hess"] = self.hess
        return kw

    def casadi_bounds(self) -> dict[str, np.ndarray]:
        """``casadi.nlpsol``'s call arguments ``lbx, ubx, lbg, ubg, x0``."""
        return {"lbx": np.array(self.lb), "ubx": np.array(self.ub), "lbg": np.array(self.cl),
                "ubg": np.array(self.cu), "x0": np.array(self.x0)}
