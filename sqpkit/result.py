"""Status codes and the result object of an SQP solve.

Sign convention of the multipliers (stated once, used everywhere in sqpkit): the Lagrangian is

    L(x, lam, z) = f(x) - sum_i lam_i c_i(x) - z^T x

so stationarity reads ``grad f(x) = J(x)^T lam + z``. For a row ``c_i(x) >= lo_i`` (scipy's
``'ineq'``: ``lo = 0``) the multiplier is ``>= 0``; for a row ``c_i(x) <= up_i`` it is ``<= 0``;
for an equality it has any sign. Bound multipliers ``z`` are ``>= 0`` at an active lower bound and
``<= 0`` at an active upper bound.
"""

from __future__ import annotations

import enum
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.optimize import OptimizeResult

from .state import WarmStart

if TYPE_CHECKING:
    from .derivatives import Evaluator
    from .problem import Problem
    from .state import SolverState

__all__ = ["Status", "SQPResult", "assemble_result"]


class Status(enum.IntEnum):
    """How a solve ended. ``Status.X.message`` says what it means and what to try next."""

    SUCCESS = 0
    MAX_ITER = 1
    MAX_TIME = 2
    SMALL_STEP = 3
    LINESEARCH_FAILED = 4
    QP_FAILED = 5
    INFEASIBLE = 6
    CALLBACK_STOP = 7
    NUMERICAL_ERROR = 8
    UNBOUNDED = 9
    DEGENERATE = 10

    @property
    def message(self) -> str:
        return _MESSAGES[self]

    @property
    def success(self) -> bool:
        return self is Status.SUCCESS


_MESSAGES = {
    Status.SUCCESS: "Optimal: the scaled KKT conditions hold to the requested tolerances.",
    Status.MAX_ITER: (
        "Iteration limit reached before the KKT conditions held; the best point found is "
        "returned. Increase `max_iter`, give a better x0, or try another Hessian strategy "
        "(the exact one, if the problem has it)."
    ),
    Status.MAX_TIME: (
        "Time budget `max_time` exhausted; the best point found is returned. Increase "
        "`max_time` or warm-start from this result."
    ),
    Status.SMALL_STEP: (
        "The iteration stopped making progress while the KKT conditions do not hold to the "
        "tolerances: the step fell below `xtol`, or for `stall_iter` iterations neither the "
        "merit function (by `stall_ftol`) nor the optimality measure improved (the message's "
        "end says which). The problem may be badly scaled or the tolerance out of reach of the "
        "derivatives' accuracy: rescale the problem, loosen `tol`, or supply exact derivatives."
    ),
    Status.LINESEARCH_FAILED: (
        "The line search could not decrease the merit function; the derivatives may be "
        "inaccurate or the problem non-smooth. Check `jac` (e.g. with scipy.optimize.check_grad), "
        "use jac='3-point', or rescale the problem."
    ),
    Status.QP_FAILED: (
        "Every QP backend tried failed on the QP subproblem (including its elastic "
        "relaxation). Try another `qp_solver`, check the problem data for NaN, or rescale it."
    ),
    Status.INFEASIBLE: (
        "Converged to a point that locally minimises the constraint violation without "
        "reaching feasibility: the constraints may be inconsistent. The minimum-violation "
        "point is returned; try another x0 or check the constraints."
    ),
    Status.CALLBACK_STOP: "Stopped by the callback (it raised StopIteration).",
    Status.NUMERICAL_ERROR: (
        "The iteration cannot go on with finite numbers: a user function returned NaN or inf "
        "at every trial point along the step, or the derivatives or the Hessian overflowed. "
        "The function may be undefined near the current iterate (tighten `bounds` to its "
        "domain) or the problem badly scaled (rescale it)."
    ),
    Status.DEGENERATE: (
        "The gradients of constraints active at the returned point (nearly) vanish: the "
        "linearisation is degenerate (LICQ fails), so the QP subproblems are ill-posed and KKT "
        "multipliers may not exist; the best point found is returned and may still be the "
        "minimiser. Reformulate the constraint (e.g. x**2 == 0 as x == 0)."
    ),
    Status.UNBOUNDED: (
        "The objective is unbounded below on the feasible set (as far as the iterates show): "
        "at a feasible point it fell below -1e15 or the iterates grew beyond 1e18 in "
        "magnitude. Add bounds or check the objective's sign."
    ),
}


class SQPResult(OptimizeResult):
    """Result of an SQP solve; a :class:`scipy.optimize.OptimizeResult` with more fields.

    Attributes
    ----------
    x : ndarray, shape (n,)
        Best point found (the solution when ``success``).
    fun : float
        Objective at ``x``.
    jac : ndarray, shape (n,)
        Objective gradient at ``x`` (NaN for a fixed variable, ``lb == ub``, with
        finite-difference gradients: sqpkit never evaluates outside the bounds).
    success : bool
        True only when the scaled KKT test passed.
    status : Status
        How the solve ended; ``message`` says what it means and what to try.
    nit, nfev, njev, nhev : int
        Iterations; objective evaluations (finite-difference ones included); gradient and
        Hessian evaluations.
    ncev, ncjev : int
        Constraint evaluations (finite-difference ones included) and constraint Jacobian
        evaluations.
    multipliers : list of ndarray
        One array per constraint block, in the order given (see the module docstring for the sign).
    bound_multipliers : ndarray, shape (n,)
        Multipliers of the bounds (``>= 0`` at an active lower bound, ``<= 0`` at an upper one;
        NaN where ``jac`` is).
    constr : list of ndarray
        Constraint values per block at ``x``.
    maxcv : float
        Largest constraint or bound violation at ``x``.
    kkt : sqpkit.kkt.KKTMeasure
        The KKT residuals at ``x`` with the returned multipliers: ``stationarity``
        (inf-norm of the Lagrangian gradient), ``feasibility`` (= maxcv),
        ``feasibility_scaled``, ``complementarity`` (largest ``|multiplier| * slack``, a
        wrong-sign multiplier counting whole), ``scale`` and the ``scaled_stationarity`` and
        ``scaled_complementarity`` the test uses (also readable as ``kkt["stationarity"]``).
    nqp : int
        Number of QP subproblems solved.
    qp_solvers : collections.Counter
        Which QP backends served the accepted QP solutions (fallbacks included).
    qp_solver : str
        The backend that served the last QP.
    qp_fallbacks : dict
        For each fallback backend that served, why the ones before it did not (the first
        time it served); empty when the chosen backend served every QP.
    time : dict
        Seconds spent in user functions (``eval``), in QP solves (``qp``), in total (``total``).
    history : list of dict
        Per-iteration records when the ``history`` option is on.
    penalty : float
        Final penalty parameter of the l1 merit function.
    state : sqpkit.WarmStart
        The quasi-Newton matrix, multipliers and last step, to seed a next solve
        (``warm_start=result``).
    """

    def __repr__(self) -> str:  # compact, keeps arrays short
        keys = ["status", "success", "message", "fun", "x", "maxcv", "nit", "nfev", "njev", "nqp"]
        items = []
        for k in keys:
            if k in self:
                v = self[k]
                if isinstance(v, np.ndarray):
                    v = np.array2string(v, precision=6, threshold=10)
                items.append(f"{k:>8}: {v}")
        return "\n".join(items)


def assemble_result(problem: Problem, ev: Evaluator, s: SolverState, status: Status,
                    history: list[dict[str, Any]], total_time: float) -> SQPResult:
    """The result of a solve that ended with ``status`` in state ``s``."""
    it, lam, z = s.it, s.lam, s.z
    assert s.kkt is not None
    jac, zb = it.g.copy(), z.copy()
    if isinstance(problem.jac, str):
        # finite differences never leave the box, so a fixed variable's derivative is unknown
        fixed = problem.lb == problem.ub
        if fixed.any():
            jac[fixed] = np.nan
            zb[fixed] = np.nan
    msg = status.message
    if status is Status.QP_FAILED:
        msg += " Attempts: " + "; ".join(s.counters.qp_attempts)
    if status is Status.SMALL_STEP and s.counters.reason:
        msg += f" Here: {s.counters.reason}."
    cnt = s.counters
    return SQPResult(
        x=it.x.copy(), fun=float(it.f), jac=jac, success=status.success, status=status,
        message=msg, nit=cnt.nit, nfev=ev.nfev, njev=ev.njev, nhev=ev.nhev, ncev=ev.ncev,
        ncjev=ev.ncjev, multipliers=[lam[sl].copy() for sl in ev.slices],
        bound_multipliers=zb, constr=[it.c[sl].copy() for sl in ev.slices],
        maxcv=s.kkt.feasibility, kkt=s.kkt, nqp=cnt.nqp, qp_solvers=cnt.served,
        qp_solver=cnt.last_backend, qp_fallbacks=dict(cnt.fallback_reasons),
        time={"eval": ev.time, "qp": cnt.qp_time, "total": total_time}, history=history,
        penalty=s.merit.mu,
        state=WarmStart.of_solve(s.hessian.warm_matrix(), lam.copy(), z.copy(), s.d_prev),
    )
