"""The SQP step: the QP subproblem at an iterate, its elastic mode, and the evidence of
infeasibility it gives.

The plain QP (paper eqs. 9-11) is solved first. Its multipliers, when huge, say the
linearisation is nearly inconsistent, and an inconsistent one has no solution: in both cases the
elastic QP (SNOPT's elastic mode; Gill, Murray & Saunders 2005, section 3) is taken, whose
weight ``rho`` on the l1 violation of the rows grows while the step does not reduce the
violation enough. A step at the largest weight that reduces the violation no further is the
evidence of local infeasibility that :mod:`sqpkit.termination` reads.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..kkt import _amax
from ..state import Counters, Iterate, SolverState
from .subproblem import QPSubproblemSolver, SubproblemResult

__all__ = [
    "ELASTIC_TRIGGER", "ELASTIC_WEIGHT_MIN", "ELASTIC_WEIGHT_GROWTH", "ELASTIC_WEIGHT_MAX",
    "ELASTIC_PROGRESS", "STATIONARY_VIOLATION", "Step", "QPStepper",
]

#: QP multipliers above ELASTIC_TRIGGER * max(1, ||grad f||) switch the step to elastic mode
#: (ours: measured on the catalogue's infeasible and degenerate problems).
ELASTIC_TRIGGER = 1e6
#: Elastic weight: at least this, and at least the merit penalty, on entering elastic mode.
ELASTIC_WEIGHT_MIN = 1e2
#: Elastic weight is multiplied by this while the step reduces the violation too little ...
ELASTIC_WEIGHT_GROWTH = 10.0
#: ... up to this value, where a stalled violation is the evidence of local infeasibility.
ELASTIC_WEIGHT_MAX = 1e10
#: Most weight increases in one step: enough to go from ELASTIC_WEIGHT_MIN to ELASTIC_WEIGHT_MAX.
ELASTIC_RAISES = 1 + int(np.ceil(np.log(ELASTIC_WEIGHT_MAX / ELASTIC_WEIGHT_MIN)
                                 / np.log(ELASTIC_WEIGHT_GROWTH)))
#: "Too little": the linearised violation after the step above (1 - ELASTIC_PROGRESS) times
#: the violation now (ours, after SNOPT's rule of increasing the weight until the step makes
#: progress towards feasibility).
ELASTIC_PROGRESS = 0.1
#: The violation counts as stationary when the step reduces it by at most this, relative to
#: max(1, violation).
STATIONARY_VIOLATION = 1e-10


@dataclass(slots=True)
class Step:
    """A step from the QP: the answer, the step inside its bounds, the QP's matrix.

    Attributes
    ----------
    sub : SubproblemResult
        The QP answer the step comes from (backend, attempts, time).
    d : ndarray, shape (n,)
        The step, inside the step bounds.
    B : ndarray, shape (n, n)
        The QP's Hessian.
    rho : float
        Elastic weight of the solve (the largest used in it).
    lam_max : float
        Largest row multiplier in absolute value (0 without rows).
    norm : float
        ``||d||_inf``.
    """

    sub: SubproblemResult
    d: np.ndarray
    B: np.ndarray
    rho: float
    lam_max: float
    norm: float
    #: the QP's multipliers (rows, bounds) and ``[z; lam]`` stacked when the answer had it
    lam: np.ndarray
    z: np.ndarray
    mult: np.ndarray | None
    #: whether the elastic QP gave the step, and the l1 violation of the linearised rows
    #: after it (0 for a plain step)
    elastic: bool
    lin_violation: float

    def shows_infeasibility(self, violation: float) -> bool:
        """The evidence of local infeasibility: an elastic step at the largest weight that
        leaves the violation where it is."""
        return (self.elastic and violation > 0.0 and self.rho >= ELASTIC_WEIGHT_MAX
                and violation - self.lin_violation
                <= STATIONARY_VIOLATION * max(1.0, violation))


class QPStepper:
    """Solves the SQP's QP subproblems of one solve, counting them in ``counters``."""

    def __init__(self, qp: QPSubproblemSolver, counters: Counters,
                 time_left: Callable[[], float] | None = None):
        self.qp = qp
        self.counters = counters
        self.time_left = time_left

    def solve(self, B: np.ndarray, g: np.ndarray, J: np.ndarray, lo: np.ndarray,
              up: np.ndarray, rho: float, warm: tuple | None, elastic: bool = False,
              fallback_plain: bool = True, correction: bool = False) -> SubproblemResult:
        """One QP subproblem (see :meth:`QPSubproblemSolver.solve`), counted."""
        sub = self.qp.solve(B, g, J, lo, up, rho=rho, warm=warm, elastic=elastic,
                            fallback_plain=fallback_plain,
                            time_left=np.inf if self.time_left is None else self.time_left(),
                            correction=correction)
        self.counters.nqp += 1
        self.counters.qp_time += sub.time
        return sub

    def step(self, s: SolverState, B: np.ndarray) -> Step | None:
        """The step at ``s.it`` (None when every backend failed: ``counters.qp_attempts``
        says how). Updates the state's elastic weight and its ``inconsistent`` flag."""
        it, counters = s.it, self.counters
        n, m = it.x.size, it.c.size
        rho = min(max(s.rho, s.merit.mu), ELASTIC_WEIGHT_MAX)
        warm = (s.d_prev if s.d_prev is not None else np.zeros(n), s.lam, s.z)
        # after an inconsistent linearisation, do not ask every fallback for the plain QP
        sub = self.solve(B, it.g, it.J, it.dlo, it.dup, rho, warm,
                         fallback_plain=not s.inconsistent)
        s.rho = rho
        if not sub.ok:
            counters.qp_attempts = sub.attempts
            return None
        assert sub.d is not None and sub.lam is not None and sub.z is not None
        assert s.kkt is not None
        lam_max = float(_amax(np.abs(sub.lam))) if m else 0.0
        if not sub.elastic and lam_max > ELASTIC_TRIGGER * s.kkt.scale:
            # multipliers this large mean the linearisation is nearly inconsistent (typical
            # of an infeasible problem): take the elastic step, which bounds them by rho
            rho = max(rho, ELASTIC_TRIGGER * s.kkt.scale)
            elastic = self.solve(B, it.g, it.J, it.dlo, it.dup, rho, warm, elastic=True)
            if elastic.ok:
                sub = elastic
        if sub.elastic:
            sub, rho = self._steer(s, B, sub, rho, warm)
        assert sub.d is not None and sub.lam is not None and sub.z is not None
        if sub.elastic:
            lam_max = float(_amax(np.abs(sub.lam)))
        s.rho = rho
        s.inconsistent = sub.elastic and sub.lin_violation > 0.0
        counters.last_backend = sub.backend
        counters.served[sub.backend] += 1
        if sub.backend != self.qp.primary.name and sub.fallback:
            counters.fallback_reasons.setdefault(sub.backend, sub.fallback_reason)
        # (inside the bounds already when the QP check found no violation at all)
        d = sub.d if sub.primal_residual == 0.0 else \
            np.minimum(np.maximum(sub.d, it.dlo[:n]), it.dup[:n])
        return Step(sub, d, B, rho, lam_max, float(_amax(np.abs(d))), sub.lam, sub.z, sub.mult,
                    sub.elastic, sub.lin_violation)

    def _steer(self, s: SolverState, B: np.ndarray, sub: SubproblemResult, rho: float,
               warm: tuple) -> tuple[SubproblemResult, float]:
        """Elastic mode with an inconsistent linearisation: steer towards feasibility with
        heavier weights (at most ELASTIC_RAISES solves: the weight reaches its cap by then)."""
        it = s.it
        v = it.violation
        for _ in range(ELASTIC_RAISES):
            if not (sub.lin_violation > 0.0 and v > 0.0
                    and v - sub.lin_violation < ELASTIC_PROGRESS * v and rho < ELASTIC_WEIGHT_MAX):
                break
            rho = min(rho * ELASTIC_WEIGHT_GROWTH, ELASTIC_WEIGHT_MAX)
            heavier = self.solve(B, it.g, it.J, it.dlo, it.dup, rho, warm, elastic=True)
            if not heavier.ok:
                break
            sub = heavier
        return sub, rho

    def correction(self, it: Iterate, step: Step, c_trial: np.ndarray, cl: np.ndarray,
                   cu: np.ndarray) -> np.ndarray | None:
        """The second-order correction (N&W Algorithm 18.3): the QP with the rows
        ``cl <= c <= cu`` re-linearised at ``x + d`` (where they take ``c_trial``), or None."""
        n = it.x.size
        shifted = c_trial - it.J @ step.d  # rows re-linearised at x + d
        dl, du = it.dlo[:n], it.dup[:n]
        sub = self.solve(step.B, it.g, it.J, np.concatenate((dl, cl - shifted)),
                         np.concatenate((du, cu - shifted)), step.rho,
                         warm=(step.d, step.lam, step.z), correction=True)
        if not sub.ok or sub.elastic or sub.d is None:
            return None
        return np.minimum(np.maximum(sub.d, dl), du)
