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
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..kkt import _amax
from ..multipliers import first_multipliers, least_qp_multipliers
from ..state import Counters, Iterate, SolverState
from .subproblem import QPSubproblemSolver, SubproblemResult

__all__ = [
    "ELASTIC_TRIGGER", "ELASTIC_WEIGHT_MIN", "ELASTIC_WEIGHT_GROWTH", "ELASTIC_WEIGHT_MAX",
    "ELASTIC_PROGRESS", "STATIONARY_VIOLATION", "LEAST_CHECK", "Step", "QPStepper",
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
#: On the sparse path, QP multipliers above LEAST_CHECK * max(1, ||grad f||) are compared with
#: the least-squares ones on the QP's active set (:func:`sqpkit.multipliers.least_qp_multipliers`)
#: and the smaller largest magnitude is the step's ``lam_max``, which sets the merit penalty
#: (its exactness bound) and decides the elastic trigger: multipliers that are not unique (an
#: equality row on a variable beside its active bound, as in the COPS models' boundary
#: conditions) say nothing of the linearisation's consistency, and a backend may return
#: arbitrarily large ones (Clarabel: 2.4e4 on the Goddard rocket's first QP, whose
#: least-squares multipliers are at most 170). Han & Mangasarian (1979, "Exact penalty functions
#: in nonlinear programming", Math. Programming 17): the l1 penalty is exact above the
#: multipliers of *some* KKT point, so the smallest of them are the ones to bound. (1e3: IPOPT's
#: ``constr_mult_init_max``, the value of :data:`sqpkit.multipliers.FIRST_MULTIPLIERS_MAX`.)
LEAST_CHECK = 1e3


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


def _least_multipliers(it: Iterate, B: Any, d: np.ndarray) -> np.ndarray:
    """The least-squares row multipliers of the QP's solution ``d`` at ``it`` (NaN when they
    cannot be computed)."""
    r = it.g + B @ d
    linear = getattr(B, "sqpkit_linear", None)  # (the QP's linear term: sqpkit.sparse)
    if linear is not None:
        r = r + linear
    return least_qp_multipliers(r, it.J, d, it.dlo, it.dup)


class QPStepper:
    """Solves the SQP's QP subproblems of one solve, counting them in ``counters``."""

    def __init__(self, qp: QPSubproblemSolver, counters: Counters,
                 time_left: Callable[[], float] | None = None):
        self.qp = qp
        self.counters = counters
        self.time_left = time_left
        #: whether the last step came from the elastic QP
        self.last_elastic = False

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

    def hessian_multipliers(self, s: SolverState) -> np.ndarray:
        """The row multipliers of the Hessian of the next QP at ``s.it``: the last step's, but
        on the sparse path after an elastic step, least-squares ones at the iterate
        (:func:`~sqpkit.multipliers.first_multipliers`, zero when larger than 1e3), as IPOPT
        recomputes its multipliers by least squares on leaving its restoration phase (Waechter
        & Biegler 2006, section 3.3). The elastic QP's row multipliers are the penalty's
        subgradient, of size rho where a row stays violated: in the exact Hessian they make it
        rho times the constraints' curvature of alternating sign, which its convexification
        shifts by as much, so the next step is rho times shorter and raises rho again (the
        Goddard rocket and the hang glider went from rho = 1e2 to 1e10 in five iterations and
        stayed infeasible for good)."""
        it = s.it
        if not (self.last_elastic and it.c.size and sp.issparse(it.J)):
            return s.lam
        return first_multipliers(it.g, it.J, it.dlo, it.dup)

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
        if not sub.elastic and lam_max > LEAST_CHECK * s.kkt.scale and sp.issparse(it.J):
            least = float(_amax(np.abs(_least_multipliers(it, B, sub.d)), initial=0.0))
            if least < lam_max:  # (False when NaN)
                lam_max = least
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
        self.last_elastic = sub.elastic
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
