"""Per-robot DMPC controller: build the local problem, solve it with SQP, apply the failure policy,
shift the plan (paper algorithm, steps 6 and 9-10).

Each robot keeps a persistent local solver (by default a ``sqpkit.SQP``) and its previous result,
which is passed as ``warm_start=`` so the Hessian approximation and the multipliers are reused;
the shifted input sequence is the next initial guess.

Failure policy: a local solve that does not converge (``success`` false, a non-finite answer, or
an exception inside the solver) falls back to the shifted previous plan clipped to the bounds; the
step is counted and flagged in the log (``fallback``, ``status``), and the run goes on.

The solver is injectable: anything with ``solve(local_problem, warm_start) -> result`` where the
result has ``x, success, status, message, nit, nfev`` works (:class:`SqpkitLocalSolver`, the
default; :class:`SlsqpLocalSolver`, scipy's SLSQP on the same problem, for comparisons).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Optional, Protocol

import numpy as np

from .config import ScenarioConfig
from .model import rollout
from .problem import LocalProblem, build_local_problem

__all__ = [
    "LocalSolver",
    "SqpkitLocalSolver",
    "SlsqpLocalSolver",
    "make_local_solver",
    "StepOutcome",
    "RobotController",
    "shift_plan",
]


#: dmpc Hessian choices that hand sqpkit a Hessian callable (``SQP(hessian='exact')``).
EXACT_HESSIANS = ("gauss-newton", "exact")


class LocalSolver(Protocol):
    """What the controller needs from a local solver."""

    def solve(self, lp: LocalProblem, warm_start: Any = None) -> Any:  # pragma: no cover
        ...


class SqpkitLocalSolver:
    """A persistent ``sqpkit.SQP`` for one robot.

    Parameters
    ----------
    qp_solver : str or None
        sqpkit QP backend name (None: sqpkit's default).
    hessian : {'bfgs', 'sr1', 'gauss-newton', 'exact'}
        ``'gauss-newton'`` and ``'exact'`` run sqpkit with ``hessian='exact'`` on the problem's
        Gauss-Newton Hessian (with zero constraint curvature) or its exact Hessians.
    tol : float
        KKT tolerance.
    max_iter : int
        Iteration limit per solve.
    max_time : float or None
        Time limit per solve in [s].
    quasi_newton_init : {'gauss-newton', 'identity'}
        Initial matrix of BFGS/SR1 when there is no previous result to warm-start from (the
        first step, or after a failed solve): the Gauss-Newton Hessian at the initial guess
        (default; handed to sqpkit as a warm-start state) or sqpkit's scaled identity.
    options : dict, optional
        Further ``sqpkit.SQP`` options.
    """

    def __init__(self, qp_solver=None, hessian="bfgs", tol=1e-6, max_iter=100, max_time=None,
                 quasi_newton_init="gauss-newton", options: Optional[dict] = None):
        import sqpkit

        self._sqpkit = sqpkit
        self.hessian = hessian
        self.quasi_newton_init = quasi_newton_init
        opts = dict(options or {})
        opts.update(qp_solver=qp_solver, hessian="exact" if hessian in EXACT_HESSIANS else hessian,
                    tol=tol, max_iter=max_iter, max_time=max_time)
        self.sqp = sqpkit.SQP(**opts)
        # a time budget shorter than the set-up of a solve (the evaluations at x0, the first
        # QP's data) would end it before any SQP iteration, and the robot would apply its
        # shifted plan unoptimised step after step: then one iteration is taken, the
        # real-time iteration's minimum (the step overruns the budget, and says so in its time)
        self._one_step = None if max_time is None else \
            sqpkit.SQP(**{**opts, "max_iter": 1, "max_time": None})

    def solve(self, lp: LocalProblem, warm_start: Any = None) -> Any:
        """Solve ``lp`` from ``lp.x0``, warm-started from a previous ``SQPResult`` (or, without
        one, from :meth:`seed`)."""
        if warm_start is None and self.hessian not in EXACT_HESSIANS and \
                self.quasi_newton_init == "gauss-newton":
            warm_start = self.seed(lp)
        res = self.sqp.solve(lp.problem, lp.x0, warm_start=warm_start)
        if self._one_step is not None and res.nit == 0 and \
                res.status is self._sqpkit.Status.MAX_TIME:
            res = self._one_step.solve(lp.problem, lp.x0, warm_start=warm_start)
        return res

    def seed(self, lp: LocalProblem) -> Any:
        """A ``sqpkit.WarmStart`` carrying only an initial Hessian approximation: the
        Gauss-Newton matrix of the cost at ``lp.x0`` (no multipliers)."""
        return self._sqpkit.WarmStart(B=lp.cost.hess_gn(lp.x0))


@dataclass
class _SlsqpResult:
    x: np.ndarray
    success: bool
    status: str
    message: str
    nit: int
    nfev: int


class SlsqpLocalSolver:
    """scipy's SLSQP on the same local problem (no warm start beyond the initial guess).

    Parameters
    ----------
    tol : float
        SLSQP's ``ftol``.
    max_iter : int
        Iteration limit.
    """

    def __init__(self, tol=1e-6, max_iter=100, **_ignored):
        self.tol = tol
        self.max_iter = max_iter

    def solve(self, lp: LocalProblem, warm_start: Any = None) -> Any:
        from scipy.optimize import minimize

        kw = lp.scipy_kwargs()
        r = minimize(method="SLSQP", tol=self.tol, options={"maxiter": self.max_iter}, **kw)
        return _SlsqpResult(np.asarray(r.x), bool(r.success), f"slsqp:{r.status}", str(r.message),
                            int(r.nit), int(r.nfev))


def make_local_solver(cfg: ScenarioConfig, kind: str = "sqpkit") -> LocalSolver:
    """A fresh local solver configured by ``cfg.solver`` (``kind``: 'sqpkit' or 'slsqp')."""
    s = cfg.solver
    if kind == "sqpkit" and s.formulation == "shooting":
        from .shooting import ShootingLocalSolver

        return ShootingLocalSolver(s.qp_solver, s.tol, s.max_iter, s.max_time)
    if kind == "sqpkit":
        return SqpkitLocalSolver(s.qp_solver, s.hessian, s.tol, s.max_iter, s.max_time,
                                 quasi_newton_init=s.quasi_newton_init)
    if kind == "slsqp":
        return SlsqpLocalSolver(tol=s.tol, max_iter=s.max_iter)
    raise ValueError(f"kind={kind!r}; use 'sqpkit' or 'slsqp'.")


def shift_plan(U: np.ndarray) -> np.ndarray:
    """Shift an input sequence by one step, repeating the last input, shape (Np, 3)."""
    out = np.empty_like(U)
    out[:-1] = U[1:]
    out[-1] = U[-1]
    return out


@dataclass
class StepOutcome:
    """What one robot did at one control step.

    Attributes
    ----------
    u : ndarray, shape (3,)
        Commanded input (before actuator noise) in [m/s, m/s, rad/s].
    plan : ndarray, shape (Np, 3)
        The input sequence used (optimised, or the fallback).
    prediction : ndarray, shape (Np + 1, 3)
        Predicted states under ``plan``.
    success : bool
        Whether the local SQP converged.
    fallback : bool
        True when the shifted previous plan was used.
    status : str
        Solver status name (``'SUCCESS'``, ``'MAX_ITER'`` ..., ``'EXCEPTION'``).
    message : str
        Solver message (or the exception text).
    nit, nfev : int
        SQP iterations and objective evaluations.
    n_collision_rows : int
        Collision rows in the local problem.
    build_time, solve_time : float
        Seconds spent building the problem and in the local solve.
    qp_solvers : dict
        QP backends that served the solve (sqpkit's ``qp_solvers`` counter), if reported.
    """

    u: np.ndarray
    plan: np.ndarray
    prediction: np.ndarray
    success: bool
    fallback: bool
    status: str
    message: str
    nit: int
    nfev: int
    n_collision_rows: int
    build_time: float
    solve_time: float
    qp_solvers: Optional[dict] = None


def _status_name(status: Any) -> str:
    name = getattr(status, "name", None)
    return str(name) if name is not None else str(status)


class RobotController:
    """The DMPC controller of one robot.

    Parameters
    ----------
    robot : int
        0-based robot index.
    cfg : ScenarioConfig
        The scenario (weights, bounds, horizon, controller and solver options).
    solver : LocalSolver
        A persistent local solver (one per robot).
    U_init : ndarray, shape (Np, 3)
        Initial input sequence (algorithm step 3).
    avoid : bool
        Whether this robot carries collision avoidance.
    """

    def __init__(self, robot: int, cfg: ScenarioConfig, solver: LocalSolver, U_init: np.ndarray,
                 avoid: bool = True):
        self.robot = robot
        self.cfg = cfg
        self.solver = solver
        self.lower = cfg.bounds.lower
        self.upper = cfg.bounds.upper
        self.plan = np.clip(np.asarray(U_init, dtype=float), self.lower, self.upper)
        self.weights = cfg.weights.matrices()
        self.avoid = avoid and cfg.controller.collision != "off"
        self.prev_result: Any = None
        self.last_problem: Optional[LocalProblem] = None
        self.failures = 0

    def predict(self, x: np.ndarray) -> np.ndarray:
        """Predicted states under the current plan (step 6), shape (Np + 1, 3)."""
        return rollout(x, self.plan, self.cfg.Ts)

    def build(self, x, reference, neighbours=(), neighbour_predictions=None,
              consensus_offsets=None, others=None, other_robots=None,
              extra_margin: float = 0.0) -> LocalProblem:
        """The local problem at state ``x`` (see :func:`dmpc.problem.build_local_problem`);
        ``extra_margin`` [m] widens the collision radius (stale predictions, see
        :func:`dmpc.transport.base.exchange_data`)."""
        cfg = self.cfg
        radius = cfg.d_safe + cfg.controller.safety_margin
        if extra_margin:
            radius += extra_margin
        return build_local_problem(
            self.robot, x, self.plan, reference,
            Ts=cfg.Ts, weights=self.weights, lower=self.lower, upper=self.upper,
            neighbours=neighbours, neighbour_predictions=neighbour_predictions,
            consensus_offsets=consensus_offsets,
            others=others if self.avoid else None, other_robots=other_robots,
            d_safe=radius, collision=cfg.controller.collision,
            penalty_weight=cfg.controller.penalty_weight,
            activation_margin=cfg.controller.activation_margin,
            gradient=cfg.solver.gradient, hessian=cfg.solver.hessian,
            validate=False,  # (inputs from the validated config and the controllers)
        )

    def step(self, x, reference, extra_margin: float = 0.0, **data) -> StepOutcome:
        """Build and solve the local problem, apply the failure policy, shift the plan.

        Parameters
        ----------
        x : ndarray, shape (3,)
            Current state (step 5).
        reference : ndarray, shape (Np + 1, 3)
            The robot's reference over the horizon.
        **data
            ``neighbours``, ``neighbour_predictions``, ``consensus_offsets``, ``others``,
            ``other_robots`` (see :meth:`build`).
        extra_margin : float
            Added to the collision radius [m] (see :meth:`build`).
        """
        t0 = time.perf_counter()
        lp = self.build(x, reference, extra_margin=extra_margin, **data)
        t1 = time.perf_counter()
        res: Any = None
        error: Optional[BaseException] = None
        try:
            res = self.solver.solve(lp, warm_start=self.prev_result)
        except Exception as exc:  # the run never crashes: count it, log it, fall back
            error = exc
        t2 = time.perf_counter()
        return self.finish(x, lp, res, error, t1 - t0, t2 - t1)

    def finish(self, x, lp: LocalProblem, res: Any, error: Optional[BaseException],
               build_time: float, solve_time: float) -> StepOutcome:
        """Apply the failure policy to the answer ``res`` of the local solve of ``lp`` (or to
        the exception ``error`` it raised) and shift the plan (the second half of
        :meth:`step`; a batched solve, :mod:`dmpc.batch`, hands its per-robot answers here).

        Parameters
        ----------
        x : ndarray, shape (3,)
            Current state.
        lp : LocalProblem
            The problem solved.
        res : result or None
            The solver's answer (``x, success, status, message, nit, nfev``).
        error : Exception or None
            What the solve raised (then ``res`` is ignored).
        build_time, solve_time : float
            Seconds spent building and solving (logged).
        """
        ok = False
        if error is None:
            try:
                xs = np.asarray(res.x, dtype=float)
                status = _status_name(res.status)
                usable = bool(res.success) or (
                    self.cfg.solver.real_time and status in REAL_TIME_STATUSES
                    and float(getattr(res, "maxcv", np.inf)) <= REAL_TIME_MAXCV)
                ok = usable and xs.shape == (lp.n,) and bool(np.all(np.isfinite(xs)))
                message = str(getattr(res, "message", ""))
                nit = int(getattr(res, "nit", 0))
                nfev = int(getattr(res, "nfev", 0))
                served = getattr(res, "qp_solvers", None)
                qp = dict(served) if served else None
            except Exception as exc:  # a malformed answer is a failed solve too
                error = exc
        if error is not None:
            ok = False
            status = "EXCEPTION"
            message = f"{type(error).__name__}: {error}"
            nit = nfev = 0
            qp = None
        if ok:
            U = np.clip(xs.reshape(lp.horizon, 3), self.lower, self.upper)
            self.prev_result = res
        else:
            U = np.clip(self.plan, self.lower, self.upper)  # the shifted previous plan
            self.prev_result = None
            self.failures += 1
        self.last_problem = lp
        pred = rollout(x, U, self.cfg.Ts)
        self.plan = shift_plan(U)
        return StepOutcome(
            u=U[0].copy(), plan=U, prediction=pred, success=ok, fallback=not ok, status=status,
            message=message, nit=nit, nfev=nfev, n_collision_rows=int(lp.collision_steps.size),
            build_time=build_time, solve_time=solve_time, qp_solvers=qp,
        )


#: Budget exits that real-time mode applies (sqpkit returns the best point found) ...
REAL_TIME_STATUSES = ("MAX_ITER", "MAX_TIME")
#: ... when the point's constraint violation is at most this (collision rows, in [m^2]).
REAL_TIME_MAXCV = 1e-6

SolverFactory = Callable[[int, ScenarioConfig], LocalSolver]
