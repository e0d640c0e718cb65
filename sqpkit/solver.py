"""The SQP loop (paper section 2.4, eqs. 6-12 and 24-26), and nothing else.

Each iteration: test the scaled KKT conditions; form the QP model (gradient, linearised
constraints, Hessian approximation B); solve it (with checked fallback and elastic mode); raise
the merit penalty so the step is a descent direction; Armijo backtracking on the l1 merit with a
second-order correction; update B with the change in the Lagrangian gradient.
"""

from __future__ import annotations

import copy
import inspect
import math
import numbers
import time
import warnings
from collections import Counter
from dataclasses import dataclass, fields
from typing import Any, Callable, Literal

import numpy as np
from scipy.optimize import OptimizeResult

from .derivatives import Evaluator
from .exceptions import ProblemDefinitionError, SQPError
from .hessian import BFGS, SR1, HessianApproximation, convexify
from .kkt import KKT, _amax, refine_multipliers
from .linesearch import armijo_backtracking
from .merit import L1Merit, l1_violation
from .problem import Problem
from .qp.registry import DEFAULT_BACKEND
from .qp.subproblem import QPSubproblemSolver
from .result import SQPResult, Status

__all__ = ["SQP", "SQPOptions", "SQPState", "InvalidOptionError"]

#: The quasi-Newton matrix is reset (to its diagonal) after RESET_AFTER consecutive steps shorter
#: than RESET_ALPHA, or once when the line search fails (as SLSQP and NLPQL restart B).
RESET_ALPHA = 1e-3
RESET_AFTER = 5
#: Ends where the best point seen is returned rather than the last iterate; "best" is the lowest
#: objective among points with scaled violation <= NEARLY_FEASIBLE, else the least violation.
BUDGET_EXITS = (Status.MAX_ITER, Status.MAX_TIME, Status.CALLBACK_STOP)
NEARLY_FEASIBLE = 1e-6
#: QP multipliers above ELASTIC_TRIGGER * max(1, ||grad f||) switch the step to elastic mode.
ELASTIC_TRIGGER = 1e6
#: In elastic mode the merit penalty stays within this factor of the elastic weight.
PENALTY_FACTOR_ELASTIC = 10.0
#: Elastic weight: at least this, and at least the merit penalty, on entering elastic mode.
ELASTIC_WEIGHT_MIN = 1e2
#: Elastic weight is multiplied by this while the linearisation stays inconsistent ...
ELASTIC_WEIGHT_GROWTH = 10.0
#: ... up to this value, where a stalled violation means local infeasibility.
ELASTIC_WEIGHT_MAX = 1e10


def _all_finite(a: np.ndarray) -> bool:
    """``np.isfinite(a).all()`` without ``ndarray.all``'s Python-level wrapper."""
    return bool(np.logical_and.reduce(np.isfinite(a), axis=None))


class InvalidOptionError(SQPError, ValueError):
    """An option name or value is not valid."""


@dataclass(frozen=True)
class SQPOptions:
    """Options of :class:`SQP`; every tolerance and algorithmic constant of ours is here.

    Attributes
    ----------
    tol : float
        Scaled stationarity and complementarity tolerance of the KKT test.
    constraint_tol : float
        Feasibility tolerance, on the violation relative to ``max(1, |bound|)``.
    max_iter : int
        Iteration budget per solve.
    max_time : float or None
        Wall-clock budget per solve in [s]: no iteration starts that would, at the mean length
        of the iterations so far, end after it (the first runs unless the set-up used up the
        budget); the best point found is returned (status MAX_TIME).
    ftol : float
        With ``stall_iter``: the run ends (status SMALL_STEP) when, in each of ``stall_iter``
        consecutive iterations, the merit function decreased by less than
        ``ftol * max(1, |merit|)`` and the optimality measure did not halve its best value.
    stall_iter : int
        See ``ftol``.
    xtol : float
        The run ends (KKT test with the QP multipliers) when ``||d||_inf <= xtol (1 + ||x||_inf)``.
    penalty : float
        Initial penalty of the l1 merit function.
    armijo : float
        Sufficient-decrease constant c1 of the Armijo condition.
    min_alpha : float
        Smallest step length the line search tries.
    second_order_correction : bool
        Try a second-order correction when the full step is rejected (Maratos effect).
    qp_options : dict or None
        Options of the QP backend, passed to it unchanged.
    qp_fallback : 'auto', sequence of str, or None
        Backends tried when the chosen one fails ('auto': installed ones of
        ``sqpkit.qp.FALLBACK_ORDER``; None: no fallback).
    qp_check_tol : float
        Relative tolerance on the residuals of every QP answer (checked by sqpkit).
    finite_diff_rel_step : float or None
        Relative finite-difference step; None picks sqrt(eps) ('2-point') or eps**(1/3).
    verbose : bool
        Print an iteration table.
    history : bool
        Record per-iteration data in ``result.history``.
    """

    tol: float = 1e-6
    constraint_tol: float = 1e-8
    max_iter: int = 200
    max_time: float | None = None
    ftol: float = 1e-13
    stall_iter: int = 3
    xtol: float = 1e-12
    penalty: float = 1.0
    armijo: float = 1e-4
    min_alpha: float = 1e-10
    second_order_correction: bool = True
    qp_options: dict | None = None
    qp_fallback: Any = "auto"
    qp_check_tol: float = 1e-6
    finite_diff_rel_step: float | None = None
    verbose: bool = False
    history: bool = False

    def __post_init__(self) -> None:
        positive = ("tol", "constraint_tol", "xtol", "ftol", "stall_iter", "penalty", "min_alpha",
                    "qp_check_tol")
        for name in positive:
            v = getattr(self, name)
            if not isinstance(v, numbers.Real) or isinstance(v, bool) or not v > 0:
                raise InvalidOptionError(f"option {name}={v!r} must be a positive number.")
        if not isinstance(self.armijo, numbers.Real) or not 0 < self.armijo < 0.5:
            raise InvalidOptionError(f"option armijo={self.armijo!r} must be in (0, 0.5).")
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, (int, np.integer)) \
                or self.max_iter < 0:
            raise InvalidOptionError(f"option max_iter={self.max_iter!r} must be an integer >= 0.")
        if self.max_time is not None and not (
            isinstance(self.max_time, numbers.Real) and self.max_time > 0
        ):
            raise InvalidOptionError(f"option max_time={self.max_time!r} must be > 0 or None.")
        if self.finite_diff_rel_step is not None and not (
                isinstance(self.finite_diff_rel_step, numbers.Real) and self.finite_diff_rel_step > 0):
            raise InvalidOptionError("option finite_diff_rel_step must be > 0 or None.")

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, options: dict[str, Any] | None) -> SQPOptions:
        options = dict(options or {})
        unknown = sorted(set(options) - set(cls.names()))
        if unknown:
            raise InvalidOptionError(
                f"unknown option(s) {unknown}; valid options are: {', '.join(cls.names())}."
            )
        return cls(**options)


@dataclass
class SQPState:
    """What a solve hands to the next one as a warm start (kept in ``result.state``)."""

    B: np.ndarray | None
    lam: np.ndarray
    z: np.ndarray
    d: np.ndarray | None
    penalty: float


HessianSpec = Literal["bfgs", "sr1", "exact"] | HessianApproximation


def _make_hessian(spec: Any) -> HessianApproximation | None:
    if isinstance(spec, HessianApproximation):
        return copy.deepcopy(spec)  # a fresh copy per solve; initialize() resets it
    if spec in ("bfgs", None):
        return BFGS()
    if spec == "sr1":
        return SR1()
    if spec == "exact":
        return None
    raise InvalidOptionError(
        f"hessian={spec!r} is not understood; use 'bfgs', 'sr1', 'exact' or an instance of "
        "sqpkit.BFGS / sqpkit.SR1."
    )


class SQP:
    """A reusable SQP solver (configuration validated on construction).

    Parameters
    ----------
    qp_solver : str or QPBackend, optional
        QP backend by name (see :func:`sqpkit.available_backends`); default ``'daqp'``.
    hessian : {'bfgs', 'sr1', 'exact'} or HessianApproximation
        Damped BFGS (default), SR1, or the problem's exact Hessian of the Lagrangian.
    **options
        See :class:`SQPOptions`.

    Examples
    --------
    >>> solver = SQP(qp_solver="daqp", max_iter=50)
    >>> res = solver.solve(problem, x0)                       # doctest: +SKIP
    >>> res2 = solver.solve(problem, x0_new, warm_start=res)  # reuses B and multipliers
    """

    def __init__(self, qp_solver: Any = None, hessian: HessianSpec = "bfgs", **options: Any):
        self.options = SQPOptions.from_dict(options)
        _make_hessian(hessian)  # validate now
        self.hessian = hessian
        self.qp_solver = DEFAULT_BACKEND if qp_solver is None else qp_solver
        self._qp = QPSubproblemSolver(
            self.qp_solver, self.options.qp_fallback, self.options.qp_options,
            self.options.qp_check_tol,
        )

    # ------------------------------------------------------------------------------------------
    def solve(
        self,
        problem: Problem,
        x0: Any = None,
        warm_start: SQPResult | None = None,
        callback: Callable[..., Any] | None = None,
    ) -> SQPResult:
        """Solve ``problem`` from ``x0`` (or ``warm_start.x``).

        Parameters
        ----------
        problem : Problem
        x0 : array_like, shape (n,), optional
            Starting point; moved inside the bounds (with a warning) if outside.
        warm_start : SQPResult, optional
            A previous result: its multipliers and Hessian approximation are reused when the
            sizes match (the MPC use: ``x0`` is then the shifted previous solution).
        callback : callable, optional
            ``callback(intermediate_result)`` (an OptimizeResult with ``x`` and ``fun``) or
            ``callback(xk)``, each iteration; raising StopIteration ends the run.
        """
        if not isinstance(problem, Problem):
            raise ProblemDefinitionError(
                f"problem must be a sqpkit.Problem; got {type(problem).__name__} "
                "(use sqpkit.minimize for scipy-style arguments)."
            )
        if x0 is None:
            if warm_start is None:
                raise ProblemDefinitionError("x0 is required (or give warm_start=previous result).")
            x0 = warm_start.x
        return _Run(self, problem, x0, warm_start, callback).run()


def _callback_style(cb: Callable[..., Any]) -> str:
    """'result' for ``callback(intermediate_result)``, 'x' for ``callback(xk)`` (scipy's rule)."""
    if not callable(cb):
        raise ProblemDefinitionError(f"callback must be callable; got {type(cb).__name__}.")
    try:
        params = inspect.signature(cb).parameters
    except (TypeError, ValueError):
        return "x"
    if "intermediate_result" in params:
        return "result"
    try:
        inspect.signature(cb).bind(None)
    except TypeError:
        raise ProblemDefinitionError(
            "callback must take one argument: callback(intermediate_result) or callback(xk)."
        ) from None
    return "x"


class _MeritFunction:
    """``phi(x) = f(x) + mu ||violation(x)||_1`` (``inf`` where not finite), remembering the
    violation at the last point it was called at (the accepted trial point, next iterate)."""

    __slots__ = ("ev", "merit", "_x", "_v")

    def __init__(self, ev: Evaluator, merit: L1Merit):
        self.ev, self.merit = ev, merit
        self._x: np.ndarray | None = None
        self._v = 0.0

    def __call__(self, x: np.ndarray) -> float:
        ev = self.ev
        f = ev.f(x)
        if not math.isfinite(f):
            return np.inf
        c = ev.cons(x)
        if not _all_finite(c):
            return np.inf
        v = l1_violation(c, ev.cl, ev.cu)
        self._x, self._v = x, v
        return self.merit.value(f, v)

    def violation_at(self, x: np.ndarray, c: np.ndarray) -> float:
        """l1 violation at ``x``, where the constraints are ``c`` (reused when ``x`` is the last
        point evaluated; the solver never modifies its points in place)."""
        if x is self._x:
            return self._v
        return l1_violation(c, self.ev.cl, self.ev.cu)


class _Run:
    """State of one solve (kept out of the SQP object so that solver objects are reusable)."""

    def __init__(self, sqp: SQP, problem: Problem, x0: Any, warm: SQPResult | None, cb: Any):
        self.opt = sqp.options
        self.sqp = sqp
        self.problem = problem
        self.cb = cb
        self.cb_style = _callback_style(cb) if cb is not None else ""
        self.t0 = time.perf_counter()
        x = problem.check_x0(x0)
        lb, ub = problem.lb, problem.ub
        if not (np.logical_and.reduce(x >= lb) and np.logical_and.reduce(x <= ub)):
            bad = np.flatnonzero((x < lb) | (x > ub))
            warnings.warn(
                f"x0 is outside the bounds at indices {bad.tolist()[:10]}; it was moved inside.",
                RuntimeWarning,
                stacklevel=4,
            )
            x = np.clip(x, lb, ub)
        self.x = x
        self.ev = Evaluator(problem, x, self.opt.finite_diff_rel_step)
        self.kkt = KKT(self.ev.cl, self.ev.cu, lb, ub)
        self.hess = _make_hessian(sqp.hessian)
        if self.hess is None and not problem.has_hessian:
            raise ProblemDefinitionError(
                "hessian='exact' needs the Hessian of the Lagrangian; missing: "
                + ", ".join(problem.missing_hessians())
                + ". Give them, or use hessian='bfgs'."
            )
        self.warm = warm.get("state") if warm is not None else None

    # -- helpers -------------------------------------------------------------------------------
    def _eval_all(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, np.ndarray]:
        return self.ev.f(x), self.ev.grad(x), self.ev.cons(x), self.ev.cjac(x)

    def _refined(self, g, J, c, x, lam, z, k):
        """Multipliers re-estimated on the active set, kept if they verify KKT better."""
        ev = self.ev
        lam2, z2 = refine_multipliers(g, J, c, ev.cl, ev.cu, x, self.problem.lb, self.problem.ub)
        k2 = self.kkt(g, J, c, x, lam2, z2)
        if max(k2["scaled_stationarity"], k2["scaled_complementarity"]) < max(
                k["scaled_stationarity"], k["scaled_complementarity"]):
            return lam2, z2, k2
        return lam, z, k

    def _report(self, nit: int, f: float, k: dict[str, float], stepped: tuple, mu: float,
                history: list[dict[str, Any]]) -> bool:
        """Iteration table, history and callback after a step; True if the callback stops."""
        sub, ls, step_norm = stepped
        opt = self.opt
        maxcv = k["feasibility"]
        if opt.verbose:
            print(f"{nit:4d} {f:14.7e} {maxcv:9.2e} {k['scaled_stationarity']:9.2e} "
                  f"{step_norm:9.2e} {ls.alpha:8.2e} {mu:9.2e} {1e3 * sub.time:7.2f} "
                  f"{sub.backend}{' elastic' if sub.elastic else ''}{' soc' if ls.soc else ''}")
        if opt.history:
            history.append({
                "nit": nit, "f": f, "maxcv": maxcv, "optimality": k["scaled_stationarity"],
                "step_norm": step_norm, "alpha": ls.alpha, "penalty": mu, "qp_time": sub.time,
                "qp_solver": sub.backend, "elastic": sub.elastic, "soc": ls.soc,
            })
        if self.cb is None:
            return False
        arg = OptimizeResult(x=ls.x.copy(), fun=f, nit=nit, maxcv=maxcv,
                             optimality=k["scaled_stationarity"]) if self.cb_style == "result" \
            else ls.x.copy()
        try:
            self.ev._user("callback", lambda _x: self.cb(arg), ls.x)
        except StopIteration:
            return True
        return False

    # -- the loop --------------------------------------------------------------------------------
    def run(self) -> SQPResult:
        opt, ev, problem = self.opt, self.ev, self.problem
        n, m = problem.n, ev.m
        lb, ub, cl, cu = problem.lb, problem.ub, ev.cl, ev.cu
        LO, UP = self.kkt.lo, self.kkt.up  # stacked [lb; cl], [ub; cu]
        x = self.x
        f, g, c, J = self._eval_all(x)
        for name, val in (("fun", f), ("the gradient", g), ("the constraints", c),
                          ("the constraint Jacobian", J)):
            if not (math.isfinite(val) if isinstance(val, float) else _all_finite(val)):
                raise ProblemDefinitionError(
                    f"{name} is not finite at x0; start from a point where the problem is defined "
                    "(tighten `bounds` to the functions' domain)."
                )
        warm = self.warm
        lam = warm.lam.copy() if warm is not None and warm.lam.shape == (m,) else np.zeros(m)
        z = warm.z.copy() if warm is not None and warm.z.shape == (n,) else np.zeros(n)
        mult = None  # [z; lam] stacked, when the QP answer has it so (saves the KKT test a copy)
        d_prev = warm.d if warm is not None and warm.d is not None and warm.d.shape == (n,) else None
        if self.hess is not None:
            self.hess.initialize(n, warm.B if warm is not None else None)
        merit = L1Merit(opt.penalty)
        phi = _MeritFunction(ev, merit)
        rho = ELASTIC_WEIGHT_MIN
        qp_time = 0.0
        nqp = 0
        served: Counter = Counter()
        history: list[dict[str, Any]] = []
        best: tuple | None = None
        status = Status.MAX_ITER
        nit = 0
        if opt.verbose:
            print(f"{'iter':>4} {'f':>14} {'maxcv':>9} {'optim':>9} {'step':>9} {'alpha':>8} "
                  f"{'penalty':>9} {'qp ms':>7} qp")

        def clip(y: np.ndarray) -> np.ndarray:
            """``y`` moved into the bounds, in place (the line search passes a fresh array)."""
            np.maximum(y, lb, out=y)
            return np.minimum(y, ub, out=y)

        def kkt_now() -> dict[str, float]:
            return self.kkt(g, J, c, x, lam, z)

        def converged(k: dict[str, float]) -> bool:
            return (k["scaled_stationarity"] <= opt.tol and k["scaled_complementarity"] <= opt.tol
                    and k["feasibility_scaled"] <= opt.constraint_tol)

        def record_best(k: dict[str, float]) -> None:
            nonlocal best
            viol = k["feasibility_scaled"]
            key = (0, f) if viol <= max(opt.constraint_tol, NEARLY_FEASIBLE) else (1, viol)
            if best is None or key < best[0]:  # (the arrays are never modified in place)
                best = (key, x, f, g, c, J, lam, z)

        reporting = opt.verbose or opt.history or self.cb is not None
        stalled = 0
        best_opt = np.inf
        qp_attempts: list[str] = []
        last_backend = ""
        stepped = None  # (sub, ls) of the step just taken, reported once the new KKT is known
        just_reset = False
        short_steps = 0
        inconsistent = False
        t_loop = time.perf_counter()
        while True:
            xc = np.concatenate((x, c)) if m else x
            qlo, qup = LO - xc, UP - xc  # bounds of [d; J d]: [lb - x; cl - c], [ub - x; cu - c]
            k = self.kkt.at(g, J, lam, z, qlo, qup, mult)
            record_best(k)
            if stepped is not None and reporting and \
                    self._report(nit, f, k, stepped, merit.mu, history):
                status = Status.CALLBACK_STOP
                break
            if converged(k):
                status = Status.SUCCESS
                break
            if nit >= opt.max_iter:
                status = Status.MAX_ITER
                break
            if opt.max_time is not None:
                now = time.perf_counter()
                per_iter = (now - t_loop) / nit if nit else 0.0
                if now - self.t0 + per_iter >= opt.max_time:
                    status = Status.MAX_TIME
                    break

            # -- QP subproblem -----------------------------------------------------------------
            if self.hess is None:
                H = ev.hess_lagrangian(x, lam)
                if not _all_finite(H):
                    if nit == 0:
                        raise ProblemDefinitionError(
                            "hess (Hessian of the Lagrangian) is not finite at x0; check hess and "
                            "the constraints' hess, or use hessian='bfgs'.")
                    status = Status.NUMERICAL_ERROR
                    break
                B = convexify(H)
            else:
                B = self.hess.qp_matrix()
            v = phi.violation_at(x, c)  # (known from the line search for an accepted point)
            dl, du = qlo[:n], qup[:n]
            rho = min(max(rho, merit.mu), ELASTIC_WEIGHT_MAX)
            warm_qp = (d_prev, lam, z) if d_prev is not None else (np.zeros(n), lam, z)
            # after an inconsistent linearisation, do not ask every fallback for the plain QP
            sub = self.sqp._qp.solve(B, g, J, qlo, qup, rho=rho, warm=warm_qp,
                                     fallback_plain=not inconsistent)
            nqp += 1
            qp_time += sub.time
            if not sub.ok:
                status = Status.QP_FAILED
                qp_attempts = sub.attempts
                break
            lam_trigger = ELASTIC_TRIGGER * k["scale"]
            lam_max = float(_amax(np.abs(sub.lam))) if m else 0.0
            if not sub.elastic and lam_max > lam_trigger:
                # multipliers this large mean the linearisation is nearly inconsistent (typical
                # of an infeasible problem): take the elastic step, which bounds them by rho
                rho = max(rho, lam_trigger)
                sub_el = self.sqp._qp.solve(B, g, J, qlo, qup, rho=rho, warm=warm_qp, elastic=True)
                nqp += 1
                qp_time += sub_el.time
                if sub_el.ok:
                    sub = sub_el
            # elastic mode with an inconsistent linearisation: steer towards feasibility
            while sub.elastic and sub.lin_violation > 0.0 and v > 0.0 and \
                    v - sub.lin_violation < 0.1 * v and rho < ELASTIC_WEIGHT_MAX:
                rho = min(rho * ELASTIC_WEIGHT_GROWTH, ELASTIC_WEIGHT_MAX)
                sub2 = self.sqp._qp.solve(B, g, J, qlo, qup, rho=rho, warm=warm_qp, elastic=True)
                nqp += 1
                qp_time += sub2.time
                if not sub2.ok:
                    break
                sub = sub2
            inconsistent = sub.elastic and sub.lin_violation > 0.0
            last_backend = sub.backend
            served[sub.backend] += 1
            # (inside the bounds already when the QP check found no violation at all)
            d = sub.d if sub.primal_residual == 0.0 else np.minimum(np.maximum(sub.d, dl), du)
            lin_v = sub.lin_violation
            if sub.elastic and v > 0 and (v - lin_v) <= 1e-10 * max(1.0, v) \
                    and rho >= ELASTIC_WEIGHT_MAX:
                if k["feasibility_scaled"] > opt.constraint_tol:
                    status = Status.INFEASIBLE
                    break
            if sub.elastic:  # the elastic multipliers are bounded by rho: so is the penalty
                merit.mu = min(max(merit.mu, rho), PENALTY_FACTOR_ELASTIC * rho)
                lam_max = float(_amax(np.abs(sub.lam)))  # (of the elastic step taken)
            gd = float(g @ d)
            dBd = float(d @ B @ d) if v > lin_v else 0.0  # (only the violation rule needs it)
            merit.update(gd, dBd, v, lin_v, lam_max, cap=PENALTY_FACTOR_ELASTIC * rho
                         if sub.elastic else None)
            dphi = merit.directional_derivative(gd, v, lin_v)
            step_norm = float(_amax(np.abs(d)))

            # -- negligible step: the QP multipliers decide ------------------------------------
            if step_norm <= opt.xtol * (1.0 + float(_amax(np.abs(x)))):
                lam, z = sub.lam, sub.z
                k = kkt_now()
                if not converged(k):
                    lam, z, k = self._refined(g, J, c, x, lam, z, k)
                status = Status.SUCCESS if converged(k) else Status.SMALL_STEP
                if status is not Status.SUCCESS and sub.elastic and \
                        k["feasibility_scaled"] > opt.constraint_tol:
                    status = Status.INFEASIBLE
                nit += 1
                break

            # -- merit decrease (line search with second-order correction) --------------------
            phi0 = merit.value(f, v)

            def soc() -> np.ndarray | None:
                nonlocal nqp, qp_time
                if not opt.second_order_correction or m == 0:
                    return None
                c_trial = ev.cons(x + d)
                if not np.all(np.isfinite(c_trial)):
                    return None
                c_soc = c_trial - J @ d  # rows re-linearised at x + d
                s2 = self.sqp._qp.solve(B, g, J, np.concatenate((dl, cl - c_soc)),
                                        np.concatenate((du, cu - c_soc)), rho=rho,
                                        warm=(d, sub.lam, sub.z))
                nqp += 1
                qp_time += s2.time
                if not s2.ok or s2.elastic:
                    return None
                return np.minimum(np.maximum(s2.d, dl), du)

            ls = armijo_backtracking(phi, x, d, phi0, dphi, opt.min_alpha, opt.armijo,
                                     soc if m else None,
                                     clip=clip)
            if not ls.ok and self.hess is not None and not just_reset \
                    and ls.nonfinite < ls.trials:
                self.hess.reset()  # a poor quasi-Newton matrix is the usual cause: restart it
                just_reset = True
                stepped = None
                nit += 1
                continue
            if not ls.ok:
                # no descent left: the point may be optimal with inexact QP multipliers
                lam, z, k = self._refined(g, J, c, x, sub.lam, sub.z, kkt_now())
                status = Status.SUCCESS if converged(k) else (
                    Status.NUMERICAL_ERROR if ls.nonfinite == ls.trials else
                    Status.LINESEARCH_FAILED)
                k = kkt_now()  # of the multipliers returned (k above may be the previous ones')
                nit += 1
                break
            just_reset = False
            # no progress for `stall_iter` iterations, neither in the merit nor in the
            # optimality measure: the KKT test cannot be met (typically finite-difference
            # noise); stop honestly instead of running out the budget
            opt_now = max(k["scaled_stationarity"], k["scaled_complementarity"])
            if ls.alpha < RESET_ALPHA and self.hess is not None and self.hess.n_resets == 0:
                pass  # short steps: a poor quasi-Newton matrix; the reset below comes first
            elif phi0 - ls.merit <= opt.ftol * max(1.0, abs(phi0)) and opt_now >= 0.5 * best_opt:
                stalled += 1
            else:
                stalled = 0
            best_opt = min(best_opt, opt_now)
            if stalled >= opt.stall_iter:
                lam, z = sub.lam, sub.z
                x, f, g, c, J = ls.x, *self._eval_all(ls.x)
                lam, z, k = self._refined(g, J, c, x, lam, z, kkt_now())
                status = Status.SUCCESS if converged(k) else Status.SMALL_STEP
                nit += 1
                break
            short_steps = short_steps + 1 if ls.alpha < RESET_ALPHA else 0
            if short_steps >= RESET_AFTER and self.hess is not None:
                self.hess.reset()
                short_steps = 0
            x_new = ls.x
            # -- new point, Hessian update ------------------------------------------------------
            f_new, g_new, c_new, J_new = self._eval_all(x_new)
            if not (_all_finite(g_new) and _all_finite(J_new)):
                status = Status.NUMERICAL_ERROR
                nit += 1
                break
            lam, z, mult = sub.lam, sub.z, sub.mult
            d_prev = x_new - x
            if self.hess is not None:
                # change of the Lagrangian gradient at the new multipliers (one product)
                y = g_new - g - (J_new - J).T @ lam if m else g_new - g
                self.hess.update(d_prev, y)
            x, f, g, c, J = x_new, f_new, g_new, c_new, J_new
            nit += 1
            stepped = (sub, ls, step_norm)

        # -- result ------------------------------------------------------------------------------
        if status in BUDGET_EXITS and best is not None and best[1] is not x \
                and not np.array_equal(best[1], x):
            _, x, f, g, c, J, lam, z = best
            k = self.kkt(g, J, c, x, lam, z)
        # (otherwise k is the KKT measure of the final x, lam, z: every exit above keeps it so)
        if status is Status.SUCCESS and not converged(k):  # defensive: never claim falsely
            status = Status.SMALL_STEP
        total = time.perf_counter() - self.t0
        mults = [lam[sl].copy() for sl in ev.slices]
        jac, zb = g.copy(), z.copy()
        fixed = problem.lb == problem.ub if isinstance(problem.jac, str) else None
        if fixed is not None and fixed.any():
            # finite differences never leave the box, so a fixed variable's derivative is unknown
            jac[fixed] = np.nan
            zb[fixed] = np.nan
        constr = [c[sl].copy() for sl in ev.slices]
        msg = status.message
        if status is Status.QP_FAILED:
            msg += " Attempts: " + "; ".join(qp_attempts)
        res = SQPResult(
            x=x.copy(), fun=float(f), jac=jac, success=status.success, status=status,
            message=msg, nit=nit, nfev=ev.nfev, njev=ev.njev, nhev=ev.nhev, ncev=ev.ncev,
            ncjev=ev.ncjev, multipliers=mults, bound_multipliers=zb, constr=constr,
            maxcv=k["feasibility"], kkt=k, nqp=nqp, qp_solvers=served, qp_solver=last_backend,
            time={"eval": ev.time, "qp": qp_time, "total": total}, history=history,
            penalty=merit.mu,
            state=SQPState(B=None if self.hess is None else self.hess.B.copy(), lam=lam.copy(),
                           z=z.copy(), d=d_prev, penalty=merit.mu),
        )
        if opt.verbose:
            print(f"{status.name}: {status.message}")
        return res


def solve_options(options: dict[str, Any] | None, tol: float | None) -> dict[str, Any]:
    """Merge ``minimize``'s ``tol`` into its ``options``: it sets ``tol``, and ``constraint_tol``
    when tighter than the default, unless the options set them."""
    opts = dict(options or {})
    if tol is not None:
        opts.setdefault("tol", tol)
        opts.setdefault("constraint_tol", min(tol, SQPOptions.constraint_tol))
    return opts


def as_hessian_spec(hess: Any) -> tuple[Any, Callable[..., Any] | None]:
    """Split ``minimize``'s ``hess`` into (SQP's hessian spec, Problem's objective Hessian)."""
    if callable(hess) and not isinstance(hess, HessianApproximation):
        return "exact", hess
    if hess is None:
        return "bfgs", None
    if isinstance(hess, str) and hess.lower() in ("bfgs", "sr1"):
        return hess.lower(), None
    if isinstance(hess, HessianApproximation):
        return hess, None
    try:  # scipy's HessianUpdateStrategy instances: map by name
        from scipy.optimize import BFGS as ScipyBFGS
        from scipy.optimize import SR1 as ScipySR1

        if isinstance(hess, ScipyBFGS):
            return "bfgs", None
        if isinstance(hess, ScipySR1):
            return "sr1", None
    except ImportError:  # pragma: no cover
        pass
    raise InvalidOptionError(
        f"hess={hess!r} is not understood; give a callable Hessian of the objective, "
        "'bfgs', 'sr1', or an instance of sqpkit.BFGS / sqpkit.SR1."
    )
