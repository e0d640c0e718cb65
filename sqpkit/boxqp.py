"""The SQP step of the limited-memory path: the bound-constrained QP with a compact L-BFGS
matrix, solved without a QP backend and without an n x n array.

At an iterate with gradient ``g`` and step bounds ``lo <= 0 <= up`` the step solves::

    minimize  q(d) = g^T d + 1/2 d^T B d   s.t.  lo <= d <= up

with ``B`` a :class:`~sqpkit.lbfgs.CompactBFGS` (positive definite). Without finite bounds the
answer is ``d = -B^{-1} g`` (O(kn) by the Sherman-Morrison-Woodbury formula). With bounds: the
gradient-projection method with subspace minimisation (Nocedal & Wright 2006, section 16.7,
Algorithm 16.5; Moré & Toraldo 1991, "On the solution of large quadratic programming problems
with bound constraints", SIAM J. Optim. 1): each iteration takes a projected search along the
steepest descent path (a Cauchy point, which may change many active bounds at once), then the
exact minimiser of ``q`` on the face the Cauchy point lies on (the free variables' Newton step,
by :meth:`~sqpkit.lbfgs.CompactBFGS.solve_free`), projected back by a second projected search.
On the right face the Newton step is exact, so the method ends once the optimal face is found
(finite termination for a nondegenerate QP, Moré & Toraldo 1991, Theorem 5.2). The bound
multipliers are ``z = g + B d`` on the active bounds (sqpkit's sign convention: ``z >= 0`` at a
lower bound, ``<= 0`` at an upper one), zero elsewhere.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from .kkt import _amax, _amin
from .lbfgs import CompactBFGS
from .qp.subproblem import SubproblemResult

__all__ = ["BoxQPSolver", "BoxQPResult", "solve_box_qp", "BOX_MAX_ITER", "BOX_TOL"]

#: The projected-search sufficient decrease ``q(d(t)) <= q(d) + mu grad q(d)^T (d(t) - d)``
#: (Moré & Toraldo 1991, eq. 4.2, any mu in (0, 1/2); N&W's Armijo constant c1 = 1e-4) ...
BOX_ARMIJO = 1e-4
#: ... backtracking by this factor (Moré & Toraldo's "t_{k+1} in [0.01 t, 0.5 t]": halving) ...
BOX_BACKTRACK = 0.5
#: ... at most this many trials per search (2^-40 ~ 1e-12 of the first trial).
BOX_MAX_TRIALS = 40
#: Most gradient-projection iterations (ours: the measured quadratics take 2-6, random box QPs
#: of condition up to 1e8 at most 7; a solve that reaches it is checked like any other).
BOX_MAX_ITER = 50
#: The QP is solved when its projected gradient ``||d - P(d - grad q(d))||_inf`` is below
#: BOX_TOL times the projected gradient at ``d = 0`` (the SQP iterate's first-order measure):
#: an inexact Newton step with forcing term 1e-10 (Dembo, Eisenstat & Steihaug 1982, "Inexact
#: Newton methods", SIAM J. Numer. Anal. 19: superlinear convergence is kept for a forcing
#: sequence tending to 0; 1e-10 is at rounding level for the SQP's KKT tolerance 1e-6).
BOX_TOL = 1e-10


@dataclass
class BoxQPResult:
    """Solution ``d`` of the bound-constrained QP, bound multipliers ``z``, iterations, whether
    the projected-gradient test held (``converged``) and its final value (``residual``)."""

    d: np.ndarray
    z: np.ndarray
    iterations: int
    converged: bool
    residual: float


def _projected_gradient(d: np.ndarray, r: np.ndarray, lo: np.ndarray, up: np.ndarray
                        ) -> np.ndarray:
    """``d - P(d - r)``: zero exactly at a KKT point of the box QP."""
    return d - np.minimum(np.maximum(d - r, lo), up)


def _projected_search(B: CompactBFGS, g: np.ndarray, lo: np.ndarray, up: np.ndarray,
                      d: np.ndarray, qd: float, r: np.ndarray, p: np.ndarray, t: float
                      ) -> tuple[np.ndarray, float, np.ndarray]:
    """Backtracking along ``P(d + t p)`` on ``q`` (sufficient decrease BOX_ARMIJO); returns the
    point, its ``q`` and its gradient ``g + B d`` (``d`` itself and ``r`` when no trial
    decreases ``q``)."""
    for _ in range(BOX_MAX_TRIALS):
        dt = np.minimum(np.maximum(d + t * p, lo), up)
        Bdt = B.matvec(dt)
        q = float(g @ dt + 0.5 * (dt @ Bdt))
        if q <= qd + BOX_ARMIJO * float(r @ (dt - d)) and q <= qd:
            return dt, q, g + Bdt
        t *= BOX_BACKTRACK
    return d, qd, r


def solve_box_qp(B: CompactBFGS, g: np.ndarray, lo: np.ndarray, up: np.ndarray,
                 max_iter: int = BOX_MAX_ITER, tol: float = BOX_TOL) -> BoxQPResult:
    """Minimise ``g^T d + 1/2 d^T B d`` over ``lo <= d <= up`` (``lo <= 0 <= up``), see the
    module docstring."""
    n = g.size
    if _amax(lo, initial=-np.inf) == -np.inf and _amin(up, initial=np.inf) == np.inf:
        # unconstrained (lo <= 0 <= up, every bound infinite): the Newton step, O(kn), its
        # residual measured
        d = -B.solve(g)
        res = float(_amax(np.abs(g + B.matvec(d)), initial=0.0))
        return BoxQPResult(d, np.zeros(n), 1, res <= tol * float(_amax(np.abs(g), initial=0.0)),
                           res)
    d = np.minimum(np.maximum(np.zeros(n), lo), up)
    r = g + B.matvec(d)
    qd = float(g @ d + 0.5 * (d @ (r - g)))
    pg = _projected_gradient(d, r, lo, up)
    target = tol * float(_amax(np.abs(pg), initial=0.0))
    res = float(_amax(np.abs(pg), initial=0.0))
    k = 0
    while res > target and k < max_iter:
        k += 1
        before = qd
        # Cauchy point: the projected steepest-descent path, first trial its exact minimiser
        # if no bound were met (N&W eq. 16.70's first segment)
        Bpg = B.matvec(pg)
        curv = float(pg @ Bpg)
        t0 = float(pg @ pg) / curv if curv > 0.0 else 1.0
        d, qd, r = _projected_search(B, g, lo, up, d, qd, r, -r, t0)
        # subspace minimisation on the face of the Cauchy point (N&W eq. 16.74, exactly)
        free = (d > lo) & (d < up)
        if free.any():
            p = np.zeros(n)
            p[free] = -B.solve_free(free, r[free])
            d, qd, r = _projected_search(B, g, lo, up, d, qd, r, p, 1.0)
        pg = _projected_gradient(d, r, lo, up)
        res = float(_amax(np.abs(pg), initial=0.0))
        if qd >= before:  # no decrease left at this precision
            break
    z = np.where((d <= lo) | (d >= up), r, 0.0)
    return BoxQPResult(d, z, k, res <= target, res)


_all, _isfinite = np.logical_and.reduce, np.isfinite


class _Name:
    """The ``primary`` of :class:`BoxQPSolver` (its name is what the result reports)."""

    name = "lbfgs-box"
    sparse_capable = True
    warm_start = False


class BoxQPSolver:
    """The limited-memory path's QP subproblem solver: the interface of
    :class:`sqpkit.qp.subproblem.QPSubproblemSolver` for problems without constraint rows,
    with :func:`solve_box_qp` in place of a backend.

    Parameters
    ----------
    check_tol : float
        The answer check's tolerance (``qp_check_tol``): the step is rejected (QP_FAILED)
        only when its projected gradient exceeds it relative to ``max(1, ||g||_inf)``.
    """

    #: the line search takes its approximate Wolfe fallback on this path (merit = objective)
    limited_memory = True

    def __init__(self, check_tol: float = 1e-6):
        self.primary = _Name()
        self.check_tol = check_tol
        #: projected-gradient iterations of the last solve
        self.last_iterations = 0

    def solve(self, B: Any, g: np.ndarray, J: Any, lo: np.ndarray, up: np.ndarray, *,
              rho: float = 0.0, warm: Any = None, elastic: bool = False,
              fallback_plain: bool = True, time_left: float = np.inf,
              correction: bool = False) -> SubproblemResult:
        """The step at an iterate (``J`` has no rows, so there is no second-order correction:
        ``correction`` is accepted for the stepper's uniform call; ``lo, up`` are the step's
        bounds)."""
        t0 = time.perf_counter()
        n = g.size
        ans = solve_box_qp(B, g, lo[:n], up[:n])
        self.last_iterations = ans.iterations
        dt = time.perf_counter() - t0
        name = self.primary.name
        q = float(g @ ans.d)
        if not (_all(_isfinite(ans.d), axis=None) and q <= 0.0 and (ans.converged or (
                ans.residual <= self.check_tol * max(1.0, float(_amax(np.abs(g), initial=0.0)))))):
            return SubproblemResult(False, time=dt, attempts=[
                f"{name}: projected gradient {ans.residual:.1e} after {ans.iterations} "
                "iterations"])
        return SubproblemResult(True, ans.d, np.zeros(0), ans.z, name, False, 0.0, dt,
                                [f"{name}: ok"], None, 0.0)
