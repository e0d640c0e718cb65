"""The SQP loop (paper section 2.4, eqs. 6-12 and 24-26; README, "The algorithm").

Each iteration, one named phase after another, each in the module of its name:

1. optimality test at the iterate: the scaled KKT conditions (``kkt``, ``termination``);
2. the QP's Hessian (``hessian``: damped BFGS, SR1 or the exact one, convexified);
3. the QP subproblem, with checked fallbacks and elastic mode (``qp/step``);
4. the merit penalty, raised so the step is a descent direction (``merit``);
5. the line search on the l1 merit with a second-order correction (``linesearch``);
6. the new iterate and the Hessian update (``state``, ``hessian``).

``termination`` decides after each phase whether the solve ends and with which status.
"""

from __future__ import annotations

import math
import time
import warnings
from typing import Any, Callable, Literal

import numpy as np
import scipy.sparse as sp

from . import lbfgs
from .derivatives import Evaluator
from .exceptions import InvalidOptionError, ProblemDefinitionError
from .hessian import BlockBFGS, HessianStrategy, make_hessian
from .kkt import KKT
from .linesearch import LineSearch
from .merit import L1Merit, MeritFunction, update_penalty
from .options import SPARSE_AUTO_MIN_N, SQPOptions
from .problem import Problem
from .qp.registry import DEFAULT_BACKEND, DEFAULT_SPARSE_BACKEND
from .qp.step import ELASTIC_WEIGHT_MIN, QPStepper
from .qp.subproblem import QPSubproblemSolver
from .report import Reporter
from .result import SQPResult, Status, assemble_result
from .state import Iterate, SolverState, WarmStart
from .termination import Termination

__all__ = ["SQP", "SQPOptions", "SQPState", "WarmStart", "InvalidOptionError"]

#: Former name of :class:`~sqpkit.WarmStart` (the ``state`` of a result).
SQPState = WarmStart

HessianSpec = Literal["bfgs", "sr1", "exact"] | HessianStrategy


class SQP:
    """A reusable SQP solver (configuration validated on construction).

    Parameters
    ----------
    qp_solver : str or QPBackend, optional
        QP backend by name (see :func:`sqpkit.available_backends`); default ``'daqp'``.
    hessian : {'bfgs', 'sr1', 'exact'} or HessianStrategy
        Damped BFGS (default), SR1, or the problem's exact Hessian of the Lagrangian; or an
        instance (``sqpkit.BFGS(...)``, ``sqpkit.SR1(...)``, ``sqpkit.Exact()``).
    clock : callable, optional
        ``clock() -> seconds`` for the time budget (default ``time.perf_counter``; tests
        inject a fake one).
    **options
        See :class:`SQPOptions`.

    Examples
    --------
    >>> solver = SQP(qp_solver="daqp", max_iter=50)
    >>> res = solver.solve(problem, x0)                       # doctest: +SKIP
    >>> res2 = solver.solve(problem, x0_new, warm_start=res)  # reuses B and multipliers
    """

    def __init__(self, qp_solver: Any = None, hessian: HessianSpec = "bfgs",
                 clock: Callable[[], float] | None = None, **options: Any):
        self.options = SQPOptions.from_dict(options)
        self._exact = make_hessian(hessian).exact  # (validates it now)
        if clock is not None and not callable(clock):
            raise InvalidOptionError(f"clock must be callable (like time.perf_counter); got "
                                     f"{type(clock).__name__}.")
        self.hessian = hessian
        self.clock = clock or time.perf_counter
        self._qp_explicit = qp_solver is not None
        self.qp_solver = DEFAULT_BACKEND if qp_solver is None else qp_solver
        self._qp = QPSubproblemSolver(
            self.qp_solver, self.options.qp_fallback, self.options.qp_options,
            self.options.qp_check_tol, self.options.qp_time_limit,
        )
        self._qp_sparse: QPSubproblemSolver | None = None
        if self.options.sparse is True:
            self._subproblem_solver(sparse=True)  # validate the backend now

    def _subproblem_solver(self, sparse: bool) -> QPSubproblemSolver:
        """The QP subproblem solver of the dense or the sparse path (the sparse path's default
        backend is :data:`~sqpkit.qp.registry.DEFAULT_SPARSE_BACKEND`)."""
        if not sparse:
            return self._qp
        if self._qp_sparse is None:
            opt = self.options
            self._qp_sparse = QPSubproblemSolver(
                self.qp_solver if self._qp_explicit else DEFAULT_SPARSE_BACKEND,
                opt.qp_fallback, opt.qp_options if self._qp_explicit else None,
                opt.qp_check_tol, opt.qp_time_limit, sparse=True)
        return self._qp_sparse

    def _dense_backend_chosen(self) -> bool:
        return self._qp_explicit and not self._qp.primary.sparse_capable

    def solve(
        self,
        problem: Problem,
        x0: Any = None,
        warm_start: SQPResult | WarmStart | None = None,
        callback: Callable[..., Any] | None = None,
    ) -> SQPResult:
        """Solve ``problem`` from ``x0`` (or ``warm_start.x``).

        Parameters
        ----------
        problem : Problem
        x0 : array_like, shape (n,), optional
            Starting point; moved inside the bounds (with a warning) if outside.
        warm_start : SQPResult or WarmStart, optional
            A previous result (its ``state``) or a :class:`WarmStart`: the Hessian
            approximation, multipliers and step are reused where their sizes fit (the MPC
            use: ``x0`` is then the shifted previous solution).
        callback : callable, optional
            ``callback(intermediate_result)`` (an OptimizeResult with ``x`` and ``fun``) or
            ``callback(xk)``, each iteration; raising StopIteration ends the run.
        """
        t0 = self.clock()
        if not isinstance(problem, Problem):
            raise ProblemDefinitionError(
                f"problem must be a sqpkit.Problem; got {type(problem).__name__} "
                "(use sqpkit.minimize for scipy-style arguments)."
            )
        warm = _warm_start(warm_start)
        if x0 is None:
            if not isinstance(warm_start, SQPResult):
                raise ProblemDefinitionError(
                    "x0 is required (or give warm_start=previous result).")
            x0 = warm_start.x
        return _Solve(self, problem, x0, warm, callback, t0).run()


def _warm_start(warm: Any) -> WarmStart | None:
    """The :class:`WarmStart` in ``warm`` (a result's ``state``, or itself)."""
    if warm is None or isinstance(warm, WarmStart):
        return warm
    if isinstance(warm, SQPResult):
        state = warm.get("state")
        if state is None or isinstance(state, WarmStart):
            return state
    raise InvalidOptionError(
        f"warm_start must be a previous sqpkit.SQPResult or a sqpkit.WarmStart; got "
        f"{type(warm).__name__}.")


class _Solve:
    """One solve: set-up, the loop, the result (kept apart from :class:`SQP`, which is
    reusable)."""

    def __init__(self, sqp: SQP, problem: Problem, x0: Any, warm: WarmStart | None,
                 callback: Any, t0: float):
        self.opt, self.problem = sqp.options, problem
        self.report = Reporter(self.opt, None, callback)  # (validates the callback first)
        x = problem.check_x0(x0)
        self.ev = ev = Evaluator(problem, _inside_bounds(problem, x), self.opt.finite_diff_rel_step,
                                 self.opt.infinite_bound)
        self.kkt = KKT(ev.cl, ev.cu, ev.lb, ev.ub)
        exact = sqp._exact
        if exact and not problem.has_hessian:
            raise ProblemDefinitionError(
                "hessian='exact' needs the Hessian of the Lagrangian; missing: "
                + ", ".join(problem.missing_hessians())
                + ". Give them, or use hessian='bfgs'."
            )
        self.report.ev = ev
        lm = lbfgs.limited_memory_strategy(  # (L-BFGS path; a B of another size is ignored)
            sqp.hessian, self.opt, problem,
            warm.sized("B", (problem.n, problem.n)) if warm is not None else None,
            sqp._qp_explicit)
        self.term = Termination(self.opt, ev, self.kkt, sqp.clock, t0,
                                *lbfgs.budgets(self.opt, lm is not None))
        it = self._path(sqp, exact) if lm is None else lbfgs.start(ev, self.kkt)
        hessian = lm or make_hessian(sqp.hessian, sparse=ev.sparse)
        if isinstance(hessian, BlockBFGS):
            hessian.use_structure(it.J, problem.n)
        self.state = self._initial_state(it, hessian, warm)
        qp = sqp._subproblem_solver(ev.sparse) if lm is None else lbfgs.subproblem_solver(self.opt)
        self.stepper = QPStepper(qp, self.state.counters,
                                 None if self.opt.max_time is None else self.term.time_left)
        self.phi = MeritFunction(ev, self.state.merit)
        self.search = LineSearch(self.phi, ev, self.stepper, self.opt)
        # (the bounds of magnitude >= infinite_bound are infinite from here on: ev.lb, ev.ub)

    def _path(self, sqp: SQP, exact: bool) -> Iterate:
        """Choose the dense or the sparse path (option ``sparse``) and evaluate x0 on it."""
        ev, choice = self.ev, self.opt.sparse
        if choice != "auto":
            ev.use_sparse(bool(choice))
            return Iterate.at(ev, self.kkt, ev.x0)
        if self.problem.n < SPARSE_AUTO_MIN_N or sqp._dense_backend_chosen():
            return Iterate.at(ev, self.kkt, ev.x0)
        ev.use_sparse(True)  # probe: does the problem state its sparsity?
        it = Iterate.at(ev, self.kkt, ev.x0)
        if exact and not ev.user_sparse:
            p = self.problem
            H = ev.call_user("hess", p.hess, ev.x0, *p.args)  # type: ignore[arg-type]
            ev.nhev += 1
            ev.user_sparse = sp.issparse(H)
        if ev.user_sparse:
            return it
        ev.use_sparse(False)
        return Iterate.at(ev, self.kkt, ev.x0)

    def _initial_state(self, it: Iterate, hessian: HessianStrategy,
                       warm: WarmStart | None) -> SolverState:
        _check_finite_at_x0(it)
        n, m = it.x.size, it.c.size
        w = warm or _NO_WARM_START
        lam, z = w.sized("lam", (m,)), w.sized("z", (n,))
        hessian.initialize(n, w.sized("B", (n, n)))
        return SolverState(
            it=it, lam=np.zeros(m) if lam is None else lam.copy(),
            z=np.zeros(n) if z is None else z.copy(), hessian=hessian,
            merit=L1Merit(self.opt.penalty), rho=ELASTIC_WEIGHT_MIN, d_prev=w.sized("d", (n,)))

    def run(self) -> SQPResult:
        self.report.header()
        self.term.start_loop()
        status = self.term.finish(self.state, self._iterate(self.state))
        total = self.term.clock() - self.term.t0
        res = assemble_result(self.problem, self.ev, self.state, status, self.report.history,
                              total)
        self.report.final(status)
        return res

    def _iterate(self, s: SolverState) -> Status:
        """The SQP iterations; returns how they ended (the phases of the module docstring)."""
        term, hessian, stepper, report = self.term, s.hessian, self.stepper, self.report
        ev, kkt, phi, counters = self.ev, self.kkt, self.phi, s.counters
        step = ls = None
        while True:
            # 1. optimality test at the iterate
            it = s.it
            s.kkt = kkt.at(it.g, it.J, s.lam, s.z, it.dlo, it.dup, s.mult)
            term.record_best(s)
            if report.active and step is not None and ls is not None and \
                    report.iteration(s, step, ls):
                return Status.CALLBACK_STOP
            if (status := term.before_iteration(s)) is not None:
                return status
            # 2. the QP's Hessian
            lam = stepper.hessian_multipliers(s) if hessian.exact else s.lam
            B = hessian.matrix(ev, it, lam)
            if B is None:
                return term.no_hessian(s)
            # 3. QP subproblem (fallbacks, elastic mode)
            step = stepper.step(s, B)
            if (status := term.after_qp(s, step)) is not None:  # (time budget too)
                return status
            assert step is not None
            # 4. merit penalty; a negligible step ends the run
            dphi = update_penalty(s.merit, it, step)
            if (status := term.negligible_step(s, step)) is not None:
                return status
            # 5. line search on the merit (second-order correction)
            ls = self.search(it, step, dphi)
            if not ls.ok:
                if hessian.restart_after_failed_search(ls.nonfinite == ls.trials):
                    counters.nit += 1
                    ls = None
                    continue
                return term.failed_search(s, step, ls)
            if (status := term.stalled(s, step, ls)) is not None:
                return status
            hessian.note_step(ls.alpha)
            # 6. new iterate, Hessian update
            new = Iterate.at(ev, kkt, ls.x, phi.violation_at(ls.x))
            counters.nit += 1
            if not new.finite_derivatives():
                return Status.NUMERICAL_ERROR
            s.lam, s.z, s.mult = step.lam, step.z, step.mult
            s.d_prev = new.x - it.x
            hessian.update_from(it, new, s.lam)
            s.it = new


def _inside_bounds(problem: Problem, x: np.ndarray) -> np.ndarray:
    """``x`` moved inside the bounds, with a warning when it was outside."""
    lb, ub = problem.lb, problem.ub
    if np.logical_and.reduce(x >= lb) and np.logical_and.reduce(x <= ub):
        return x
    bad = np.flatnonzero((x < lb) | (x > ub))
    warnings.warn(
        f"x0 is outside the bounds at indices {bad.tolist()[:10]}; it was moved inside.",
        RuntimeWarning,
        stacklevel=5,
    )
    return np.clip(x, lb, ub)


#: The warm start of a cold solve (every field None; never modified).
_NO_WARM_START = WarmStart()
_and, _isfinite = np.logical_and.reduce, np.isfinite


def _check_finite_at_x0(it: Iterate) -> None:
    J = it.J.data if sp.issparse(it.J) else it.J
    if math.isfinite(it.f) and _and(_isfinite(it.g)) and _and(_isfinite(it.c)) and \
            _and(_isfinite(J), axis=None):
        return
    for name, ok in (("fun", np.isfinite(it.f)), ("the gradient", np.isfinite(it.g).all()),
                     ("the constraints", np.isfinite(it.c).all()),
                     ("the constraint Jacobian", np.isfinite(J).all())):
        if not ok:
            raise ProblemDefinitionError(
                f"{name} is not finite at x0; start from a point where the problem is defined "
                "(tighten `bounds` to the functions' domain)."
            )
