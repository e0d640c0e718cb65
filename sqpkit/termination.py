"""Every stopping and status decision of the SQP, in one place.

In the spirit of IPOPT's ``ConvergenceCheck``: the loop in :mod:`sqpkit.solver` asks this module
after each phase whether the solve ends, and with which :class:`~sqpkit.Status`. Each test is
here with its rule:

* the KKT test (:meth:`Termination.converged`) and the budgets (iterations, time);
* local infeasibility, from the evidence the elastic QP gives (:mod:`sqpkit.qp.step`);
* a negligible step, a failed line search and a stalled merit: each first re-estimates the
  multipliers (:mod:`sqpkit.multipliers`) and re-tests the KKT conditions, so that a point that
  is optimal is reported so;
* at the end (:meth:`Termination.finish`): the best point seen for a budget exit, and never a
  ``SUCCESS`` whose KKT measure does not hold.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np

from .derivatives import Evaluator
from .exceptions import ProblemDefinitionError
from .kkt import KKT, KKTMeasure, _amax
from .linesearch import LineSearchResult
from .multipliers import better_multipliers
from .options import DEFAULT_MAX_ITER, DEFAULT_STALL_ITER, SQPOptions
from .qp.step import ELASTIC_WEIGHT_MAX, Step
from .result import Status
from .state import Iterate, SolverState

__all__ = ["BUDGET_EXITS", "DEGENERATE_ROW", "INFEASIBLE_EVIDENCE", "NEARLY_FEASIBLE",
           "STALL_OPTIMALITY_GAIN", "UNBOUNDED_OBJECTIVE", "UNBOUNDED_X", "Termination"]

#: Ends where the best point seen is returned rather than the last iterate ...
BUDGET_EXITS = (Status.MAX_ITER, Status.MAX_TIME, Status.CALLBACK_STOP)
#: ... "best" being the lowest objective among points with scaled violation at most
#: max(constraint_tol, NEARLY_FEASIBLE), else the least violation.
NEARLY_FEASIBLE = 1e-6
#: Unboundedness (SNOPT's "Unbounded objective value" and "Unbounded step size" defaults): at a
#: nearly feasible iterate, an objective at or below -UNBOUNDED_OBJECTIVE, or an iterate of
#: max-norm at least UNBOUNDED_X, ends the run UNBOUNDED.
UNBOUNDED_OBJECTIVE = 1e15
UNBOUNDED_X = 1e18
#: Local infeasibility is declared only when the elastic QP gives its evidence (the violation
#: stationary under the largest elastic weight) in this many consecutive iterations (ours: a
#: single early one was wrong on problems other solvers solve from the same start).
INFEASIBLE_EVIDENCE = 3
#: A failed run ends DEGENERATE when a row active at its point changes by less than this over
#: a unit relative step, ``||grad c_i||_inf * max(1, ||x||_inf)`` (ours: separates the
#: vanishing gradients of the tests' examples from rows that are merely scaled small, such as
#: hs106's 0.0025 x).
DEGENERATE_ROW = 1e-2
#: Failing ends that a degenerate linearisation explains.
DEGENERATE_EXITS = (Status.QP_FAILED, Status.MAX_ITER, Status.SMALL_STEP,
                    Status.LINESEARCH_FAILED)
#: The stall test counts an iteration as progress when the optimality measure falls below this
#: fraction of its best value so far (ours: measured on the catalogue's finite-difference runs).
STALL_OPTIMALITY_GAIN = 0.5


class Termination:
    """The stopping tests of one solve.

    Parameters
    ----------
    opt : SQPOptions
    ev : Evaluator
        The problem's evaluator (a stalled run is re-evaluated at its last point).
    kkt : KKT
        The KKT residuals of the problem.
    clock : callable
        ``clock() -> seconds``, for ``max_time`` (``time.perf_counter`` unless injected).
    t0 : float
        The clock at the start of the solve.
    max_iter, stall_iter : int, optional
        The iteration budget and the stall test's count (the path's, see
        :func:`sqpkit.lbfgs.budgets`); default the options', or ``DEFAULT_MAX_ITER`` and
        ``DEFAULT_STALL_ITER`` where those are None.
    """

    def __init__(self, opt: SQPOptions, ev: Evaluator, kkt: KKT,
                 clock: Callable[[], float] = time.perf_counter, t0: float | None = None,
                 max_iter: int | None = None, stall_iter: int | None = None):
        self.opt, self.ev, self.kkt, self.clock = opt, ev, kkt, clock
        self.t0 = clock() if t0 is None else t0
        self.t_loop = self.t0
        self._stalled = 0
        self._best_optimality = np.inf
        self._infeasible = 0  # consecutive iterations with the elastic QP's evidence
        # (read every iteration: taken from the options once)
        self._tol, self._ctol = opt.tol, opt.constraint_tol
        self._max_iter = max_iter if max_iter is not None else \
            opt.max_iter if opt.max_iter is not None else DEFAULT_MAX_ITER
        self._stall_iter = stall_iter if stall_iter is not None else \
            opt.stall_iter if opt.stall_iter is not None else DEFAULT_STALL_ITER
        self._nearly_feasible = max(opt.constraint_tol, NEARLY_FEASIBLE)
        self._x_norm_of: Iterate | None = None
        self._x_norm_value = 0.0

    def converged(self, k: KKTMeasure) -> bool:
        """The KKT test at the tolerances ``tol`` and ``constraint_tol``."""
        return k.holds(self._tol, self._ctol)

    def start_loop(self) -> None:
        """The iterations start now (the time budget's per-iteration mean counts from here)."""
        self.t_loop = self.clock()

    def time_left(self) -> float:
        """Seconds left of ``max_time`` (inf without a budget)."""
        if self.opt.max_time is None:
            return np.inf
        return self.opt.max_time - (self.clock() - self.t0)

    # -- at the top of an iteration ------------------------------------------------------------
    def record_best(self, s: SolverState) -> None:
        """Remember the iterate if it is the best so far (see :data:`NEARLY_FEASIBLE`)."""
        viol = s.kkt.feasibility_scaled  # type: ignore[union-attr]  # (measured just before)
        key = (0, s.it.f) if viol <= self._nearly_feasible else (1, viol)
        best = s.best
        if best is None or key < best[0]:  # (the arrays are never modified in place)
            s.best = (key, s.it, s.lam, s.z)

    def before_iteration(self, s: SolverState) -> Status | None:
        """SUCCESS (the KKT test holds), UNBOUNDED, MAX_ITER, MAX_TIME (no iteration starts
        that would, at the mean length of those so far, end after the budget), or None."""
        k = s.kkt
        assert k is not None
        if k.scaled_stationarity <= self._tol and k.scaled_complementarity <= self._tol \
                and k.feasibility_scaled <= self._ctol:  # (the KKT test, KKTMeasure.holds)
            return Status.SUCCESS
        if k.feasibility_scaled <= self._nearly_feasible and (
                s.it.f <= -UNBOUNDED_OBJECTIVE or self._x_norm(s.it) >= UNBOUNDED_X):
            return Status.UNBOUNDED
        nit = s.counters.nit
        if nit >= self._max_iter:
            return Status.MAX_ITER
        if self.opt.max_time is not None:
            now = self.clock()
            per_iter = (now - self.t_loop) / nit if nit else 0.0
            if now - self.t0 + per_iter >= self.opt.max_time:
                return Status.MAX_TIME
        return None

    def out_of_time(self) -> Status | None:
        """MAX_TIME once the budget is spent (checked inside an iteration too)."""
        if self.opt.max_time is None:
            return None
        return Status.MAX_TIME if self.time_left() <= 0.0 else None

    def no_hessian(self, s: SolverState) -> Status:
        """The exact Hessian is not finite: an error at x0, NUMERICAL_ERROR later."""
        if s.counters.nit == 0:
            raise ProblemDefinitionError(
                "hess (Hessian of the Lagrangian) is not finite at x0; check hess and the "
                "constraints' hess, or use hessian='bfgs'.")
        return Status.NUMERICAL_ERROR

    # -- after the QP ----------------------------------------------------------------------------
    def after_qp(self, s: SolverState, step: Step | None) -> Status | None:
        """QP_FAILED (no step), INFEASIBLE (the elastic QP's evidence at a point that is not
        feasible), or None."""
        if step is None:
            return self.out_of_time() or Status.QP_FAILED
        if step.elastic and step.shows_infeasibility(s.it.violation) and \
                s.kkt.feasibility_scaled > self._ctol:  # type: ignore[union-attr]  # (set)
            self._infeasible += 1
            if self._infeasible >= INFEASIBLE_EVIDENCE:
                return Status.INFEASIBLE
        else:
            self._infeasible = 0
        return None if self.opt.max_time is None else self.out_of_time()

    def negligible_step(self, s: SolverState, step: Step) -> Status | None:
        """A step below ``xtol``: the QP multipliers (or re-estimated ones) decide between
        SUCCESS, SMALL_STEP and, for an elastic step at an infeasible point, INFEASIBLE."""
        it = s.it
        if step.norm > self.opt.xtol * (1.0 + self._x_norm(it)):
            return None
        s.lam, s.z, s.mult = step.lam, step.z, None
        s.kkt = self._measure(it, s.lam, s.z)
        s.counters.reason = f"the step {step.norm:.1e} fell below xtol"
        status = self._kkt_point(s, it)
        if status is not Status.SUCCESS and step.elastic and \
                s.kkt.feasibility_scaled > self.opt.constraint_tol:
            # an elastic step of zero at an infeasible point: a stationary point of the
            # violation that the iteration cannot leave (no more evidence will come)
            status = Status.INFEASIBLE
        s.counters.nit += 1
        return status

    # -- after the line search -------------------------------------------------------------------
    def failed_search(self, s: SolverState, step: Step, ls: LineSearchResult) -> Status:
        """No descent left: SUCCESS if the point verifies KKT with the QP's (or re-estimated)
        multipliers, else NUMERICAL_ERROR (every trial point non-finite) or
        LINESEARCH_FAILED."""
        it = s.it
        s.lam, s.z, s.mult = step.lam, step.z, None
        s.kkt = self._measure(it, s.lam, s.z)
        s.counters.nit += 1
        if self._kkt_point(s, it) is Status.SUCCESS:
            return Status.SUCCESS
        return self.out_of_time() or (
            Status.NUMERICAL_ERROR if ls.nonfinite == ls.trials else Status.LINESEARCH_FAILED)

    def stalled(self, s: SolverState, step: Step, ls: LineSearchResult) -> Status | None:
        """No progress for ``stall_iter`` iterations, neither in the merit (by ``stall_ftol``)
        nor in the optimality measure: the KKT test cannot be met (typically finite-difference
        noise). Ends honestly (SMALL_STEP, or SUCCESS after a last KKT test at the new point)
        instead of running out the budget."""
        k = s.kkt
        assert k is not None
        opt = self.opt
        phi0 = ls.merit0
        optimality = max(k.scaled_stationarity, k.scaled_complementarity)  # (k.optimality)
        if s.hessian.expects_restart(ls.alpha):
            pass  # short steps from a poor quasi-Newton matrix: its restart comes first
        elif phi0 - ls.merit <= opt.stall_ftol * max(1.0, abs(phi0)) and \
                optimality >= STALL_OPTIMALITY_GAIN * self._best_optimality:
            self._stalled += 1
        else:
            self._stalled = 0
        self._best_optimality = min(self._best_optimality, optimality)
        if self._stalled < self._stall_iter:
            return None
        s.it = Iterate.at(self.ev, self.kkt, ls.x)
        s.mult = None
        # (re-estimated even when the QP's multipliers pass: the better pair is kept, as the
        # solver has always done here)
        s.lam, s.z, s.kkt = better_multipliers(
            self.kkt, s.it.g, s.it.J, s.it.c, s.it.x, self.ev.lb, self.ev.ub, step.lam,
            step.z, self._measure(s.it, step.lam, step.z))
        s.counters.nit += 1
        s.counters.reason = (f"no progress in the merit or the optimality measure for "
                             f"{self._stall_iter} iterations")
        return Status.SUCCESS if self.converged(s.kkt) else Status.SMALL_STEP

    # -- the end -----------------------------------------------------------------------------------
    def finish(self, s: SolverState, status: Status) -> Status:
        """The status to report. A budget exit returns the best point seen; every failing exit
        first re-tests the KKT conditions at the point it returns, with re-estimated
        multipliers, and reports SUCCESS when they hold; a SUCCESS whose KKT measure does not
        hold (never expected) is reported as SMALL_STEP."""
        if status is Status.SUCCESS and s.kkt is not None and self.converged(s.kkt):
            return status  # (the common end: nothing to re-test)
        best = s.best
        if status in BUDGET_EXITS and best is not None and best[1] is not s.it \
                and not np.array_equal(best[1].x, s.it.x):
            _, s.it, s.lam, s.z = best
            s.kkt = self._measure(s.it, s.lam, s.z)
        assert s.kkt is not None
        if status not in (Status.SUCCESS, Status.CALLBACK_STOP, Status.SMALL_STEP,
                          Status.LINESEARCH_FAILED) and not self.converged(s.kkt) and \
                s.kkt.feasibility_scaled <= self.opt.constraint_tol:
            # (SMALL_STEP and LINESEARCH_FAILED re-tested already; an infeasible point cannot pass)
            if self._kkt_point(s, s.it) is Status.SUCCESS:
                status = Status.SUCCESS
        if status in (Status.SMALL_STEP, Status.LINESEARCH_FAILED) and s.inconsistent and \
                s.rho >= ELASTIC_WEIGHT_MAX and s.kkt.feasibility_scaled > self.opt.constraint_tol:
            # no progress while the linearisation stays inconsistent under the largest elastic
            # weight: the violation is stationary, the evidence of local infeasibility
            status = Status.INFEASIBLE
        if status in DEGENERATE_EXITS and self._degenerate(s):
            status = Status.DEGENERATE
        if status is Status.SUCCESS and not self.converged(s.kkt):  # defensive
            status = Status.SMALL_STEP
        return status

    def _degenerate(self, s: SolverState) -> bool:
        """Whether a row active at ``s.it`` has a (nearly) vanishing gradient."""
        it = s.it
        if it.c.size == 0:
            return False
        n = it.x.size
        tol = self.opt.constraint_tol
        lo, up = -it.dlo[n:], it.dup[n:]  # c - cl, cu - c
        scale_lo = np.maximum(1.0, np.abs(self.kkt.lo[n:]))
        scale_up = np.maximum(1.0, np.abs(self.kkt.up[n:]))
        with np.errstate(invalid="ignore"):
            active = (np.abs(lo) <= NEARLY_FEASIBLE * scale_lo) | \
                (np.abs(up) <= NEARLY_FEASIBLE * scale_up) | (lo < -tol) | (up < -tol)
        if not active.any():
            return False
        J = it.J
        rows = np.abs(J[np.flatnonzero(active)])
        norms = np.asarray(rows.max(axis=1).todense()).ravel() if hasattr(rows, "todense") \
            else rows.max(axis=1)
        reach = max(1.0, float(np.abs(it.x).max()))
        return bool(np.any(norms * reach <= DEGENERATE_ROW))

    # -- helpers ---------------------------------------------------------------------------------
    def _x_norm(self, it: Iterate) -> float:
        """``||it.x||_inf`` (computed once per iterate: two tests read it)."""
        if self._x_norm_of is not it:
            self._x_norm_of, self._x_norm_value = it, float(_amax(np.abs(it.x)))
        return self._x_norm_value

    def _measure(self, it: Iterate, lam: np.ndarray, z: np.ndarray) -> KKTMeasure:
        return self.kkt(it.g, it.J, it.c, it.x, lam, z)

    def _kkt_point(self, s: SolverState, it: Iterate) -> Status:
        """SUCCESS if ``it`` verifies KKT with ``s.lam, s.z`` or with re-estimated multipliers
        (kept in ``s`` when better), else SMALL_STEP."""
        assert s.kkt is not None
        if not self.converged(s.kkt):
            s.lam, s.z, s.kkt = better_multipliers(self.kkt, it.g, it.J, it.c, it.x, self.ev.lb,
                                                   self.ev.ub, s.lam, s.z, s.kkt)
        return Status.SUCCESS if self.converged(s.kkt) else Status.SMALL_STEP
