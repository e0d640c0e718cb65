"""Armijo backtracking on the merit function, with a second-order correction.

The full step is tried first; if the merit does not decrease enough, a second-order correction
(N&W Algorithm 18.3, the SOC step solving the QP with the constraints re-linearised at
``x + d``) is tried once, which avoids the Maratos effect. If that fails too, the step is
shortened by safeguarded quadratic interpolation along the arc ``x + a d + a^2 (p - d)``
through the corrected point (a curvilinear search, Mayne & Polak 1982), which keeps the
second-order correction's benefit at shorter steps; without a correction, along ``d``.

On the limited-memory path (no constraint rows, merit = objective) a trial point that fails the
Armijo test by no more than the objective's noise level may pass the approximate Wolfe test of
Hager & Zhang (2005, "A new conjugate gradient method with guaranteed descent and an efficient
line search", SIAM J. Optim. 16, conditions (T2) and eq. 4.3): the decrease estimated from the
derivatives, which rounding does not swamp, instead of the one measured from two values that
agree to the last digits (:class:`ApproximateWolfe`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, NamedTuple

import numpy as np

if TYPE_CHECKING:
    from .derivatives import Evaluator
    from .merit import MeritFunction
    from .options import SQPOptions
    from .qp.step import QPStepper, Step
    from .state import Iterate

__all__ = ["LineSearch", "LineSearchResult", "ApproximateWolfe", "armijo_backtracking", "search",
           "MAX_TRIALS", "HZ_EPSILON", "HZ_DELTA_AVG", "HZ_OMEGA"]

#: Sufficient-decrease constant of the Armijo condition (N&W section 3.1: c1 = 1e-4).
ARMIJO_C1 = 1e-4
#: Safeguards on the interpolated step: alpha_new in [TAU_MIN, TAU_MAX] * alpha (N&W section 3.5).
TAU_MIN = 0.1
TAU_MAX = 0.5
#: Default bound on the merit evaluations of one search (at TAU_MAX per trial, 2^-60 ~ 1e-18).
MAX_TRIALS = 60
#: The approximate Wolfe test's allowance ``phi(alpha) <= phi(0) + HZ_EPSILON * C_k`` with ``C_k``
#: the running average of ``|f|`` of weight :data:`HZ_DELTA_AVG` (Hager & Zhang 2005, eq. 4.3 and
#: section 4: epsilon = 1e-6, Delta = 0.7, CG_DESCENT's defaults).
HZ_EPSILON = 1e-6
HZ_DELTA_AVG = 0.7
#: ... used once the objective changed by at most HZ_OMEGA * C_k in one iteration (Hager & Zhang
#: 2005, section 4: "switch to the approximate Wolfe conditions when |f(x_k) - f(x_{k-1})| <=
#: omega C_k", omega = 1e-3), and from then on.
HZ_OMEGA = 1e-3


class LineSearchResult(NamedTuple):
    """Outcome of a line search: the accepted point ``x`` (``ok``) at step ``alpha`` with merit
    ``merit``; ``trials`` merit evaluations, ``nonfinite`` of them not finite; ``soc`` whether
    the point came from the second-order correction (an immutable named tuple)."""

    ok: bool
    alpha: float
    x: np.ndarray
    merit: float
    trials: int
    soc: bool = False
    nonfinite: int = 0
    #: the merit at the start point
    merit0: float = np.nan


def armijo_backtracking(
    merit: Callable[[np.ndarray], float],
    x: np.ndarray,
    d: np.ndarray,
    phi0: float,
    dphi: float,
    alpha_min: float = 1e-10,
    c1: float = ARMIJO_C1,
    soc: Callable[[], np.ndarray | None] | None = None,
    max_trials: int = MAX_TRIALS,
    clip: Callable[[np.ndarray], np.ndarray] = lambda x: x,
    within_noise: Callable[[np.ndarray, float], bool] | None = None,
) -> LineSearchResult:
    """Find ``alpha`` with ``merit(x + alpha d) <= phi0 + c1 alpha dphi``.

    Parameters
    ----------
    merit : callable
        ``merit(x) -> float``, ``inf`` where the functions are not finite.
    x, d : ndarray
        Current point and search direction.
    phi0, dphi : float
        Merit at ``x`` and its directional derivative along ``d`` (must be < 0).
    alpha_min : float
        Smallest step tried before giving up.
    soc : callable, optional
        Returns a corrected full step ``p`` (to replace ``d`` at ``alpha = 1``) or None.
    clip : callable
        Projection onto the bounds, applied to points on the arc.
    within_noise : callable, optional
        ``within_noise(xt, phi)``: whether a finite trial point ``xt`` on ``d`` that fails the
        Armijo test is accepted all the same (:class:`ApproximateWolfe`); None: never.
    """
    alpha = 1.0
    trials = 0
    nonfinite = 0
    arc: np.ndarray | None = None
    while alpha >= alpha_min and trials < max_trials:
        # clipped: x + (ub - x) can exceed ub by one rounding step
        if arc is not None:
            xt = clip(x + alpha * d + alpha * alpha * arc)
        else:  # (1.0 * d is d: the full step skips the product)
            xt = clip(x + d if alpha == 1.0 else x + alpha * d)
        phi = merit(xt)
        trials += 1
        if phi <= phi0 + c1 * alpha * dphi:
            return LineSearchResult(True, alpha, xt, phi, trials, soc=arc is not None,
                                    nonfinite=nonfinite, merit0=phi0)
        if not np.isfinite(phi):
            nonfinite += 1
            alpha *= TAU_MIN
            continue
        if within_noise is not None and arc is None and within_noise(xt, phi):
            return LineSearchResult(True, alpha, xt, phi, trials, nonfinite=nonfinite,
                                    merit0=phi0)
        if trials == 1 and soc is not None:
            p = soc()
            if p is not None:
                xs = clip(x + p)
                phis = merit(xs)
                trials += 1
                if phis <= phi0 + c1 * dphi:
                    return LineSearchResult(True, 1.0, xs, phis, trials, soc=True,
                                            nonfinite=nonfinite, merit0=phi0)
                if np.isfinite(phis) and phis < phi:
                    arc = p - d
        # minimiser of the quadratic through phi0, dphi and phi(alpha), safeguarded
        denom = 2.0 * (phi - phi0 - dphi * alpha)
        a_new = -dphi * alpha * alpha / denom if denom > 0 else TAU_MAX * alpha
        alpha = min(max(a_new, TAU_MIN * alpha), TAU_MAX * alpha)
    return LineSearchResult(False, alpha, x, phi0, trials, nonfinite=nonfinite, merit0=phi0)


class ApproximateWolfe:
    """Hager & Zhang's approximate Wolfe test (2005, conditions (T2)) as the fallback of one
    solve's Armijo search, for a merit that is the objective (no constraint rows).

    Near a minimiser the change ``phi(alpha) - phi(0)`` is of the order of the rounding of
    ``f`` and the Armijo test fails at every step length, though the step is good. For a
    quadratic ``phi(alpha) - phi(0) = alpha (phi'(0) + phi'(alpha)) / 2``, so the Armijo test
    with constant ``c1`` is ``phi'(alpha) <= (2 c1 - 1) phi'(0)``: a test on derivatives, which
    keep their relative accuracy there. A trial point passes when that holds with the
    derivative ``phi'(alpha) = grad f(x + alpha d)^T d`` (one gradient evaluation, that of the
    next iterate if it passes), its value is at most ``phi(0) + HZ_EPSILON * C_k``, and the
    curvature condition ``phi'(alpha) >= sigma phi'(0)`` holds (sigma = 0.9, Hager & Zhang's).
    As in Hager & Zhang, the test is taken only from the first iteration that changed the
    objective by at most ``HZ_OMEGA * C_k`` (before it, a failed Armijo trial costs no gradient).

    Parameters
    ----------
    grad : callable
        ``grad(x)``, the objective's gradient (counted, cached by the evaluator).
    c1 : float
        The Armijo constant of the search.
    """

    #: the curvature constant (Hager & Zhang 2005, section 4: sigma = 0.9)
    SIGMA = 0.9

    def __init__(self, grad: Callable[[np.ndarray], np.ndarray], c1: float = ARMIJO_C1):
        self.grad, self.c1 = grad, c1
        self.Q = self.C = 0.0  # Hager & Zhang's running weight and average of |f|
        self.active = False  # (switched on for good by a small change of the objective)
        self.n_accepted = 0
        self._x: np.ndarray = np.empty(0)
        self._d: np.ndarray = np.empty(0)
        self._phi0 = self._dphi = 0.0

    def start(self, x: np.ndarray, d: np.ndarray, phi0: float, dphi: float) -> None:
        """A new search from ``x`` along ``d`` (merit ``phi0``, derivative ``dphi < 0``); the
        average ``C_k`` takes ``|phi0|`` in (Hager & Zhang 2005, eq. 4.3)."""
        previous = self._phi0 if self.Q else np.nan
        self._x, self._d, self._phi0, self._dphi = x, d, phi0, dphi
        if np.isfinite(phi0):
            self.Q = 1.0 + HZ_DELTA_AVG * self.Q
            self.C += (abs(phi0) - self.C) / self.Q
            if not self.active and abs(phi0 - previous) <= HZ_OMEGA * self.C:
                self.active = True

    def __call__(self, xt: np.ndarray, phi: float) -> bool:
        phi0, dphi = self._phi0, self._dphi
        if not self.active or not phi <= phi0 + HZ_EPSILON * self.C or not dphi < 0.0:
            return False
        g = self.grad(xt)
        dphi_t = float(g @ self._d)
        ok = self.SIGMA * dphi <= dphi_t <= (2.0 * self.c1 - 1.0) * dphi
        self.n_accepted += ok
        return bool(ok)


class LineSearch:
    """The SQP's line search of one solve: Armijo backtracking on the merit ``phi`` with a
    second-order correction (for problems with rows, when enabled), every trial point kept
    inside the bounds. Built once per solve; called once per iteration."""

    def __init__(self, phi: MeritFunction, ev: Evaluator, stepper: QPStepper, opt: SQPOptions):
        self.phi, self.ev, self.stepper = phi, ev, stepper
        self.lb, self.ub = ev.lb, ev.ub
        self.soc_enabled = opt.second_order_correction
        self.min_alpha, self.c1, self.max_trials = opt.min_alpha, opt.armijo, opt.max_trials
        self._it: Iterate | None = None  # (the iterate and step of the current search, for soc)
        self._step: Step | None = None
        #: the approximate Wolfe fallback: on the limited-memory path only (whose step solver
        #: says so), where the merit is the objective
        self.wolfe = ApproximateWolfe(ev.grad, self.c1) \
            if getattr(stepper.qp, "limited_memory", False) else None

    def clip(self, y: np.ndarray) -> np.ndarray:
        """``y`` moved into the bounds, in place (the search passes a fresh array)."""
        np.maximum(y, self.lb, out=y)
        return np.minimum(y, self.ub, out=y)

    def soc(self) -> np.ndarray | None:
        """The second-order correction of the current search's step (None if not finite)."""
        if not self.soc_enabled:
            return None
        it, step = self._it, self._step
        assert it is not None and step is not None
        c_trial = self.ev.cons(it.x + step.d)
        if not np.all(np.isfinite(c_trial)):
            return None
        return self.stepper.correction(it, step, c_trial, self.ev.cl, self.ev.cu)

    def __call__(self, it: Iterate, step: Step, dphi: float) -> LineSearchResult:
        self._it, self._step = it, step
        phi0 = self.phi.merit.value(it.f, it.violation)
        wolfe = self.wolfe
        if wolfe is not None:
            wolfe.start(it.x, step.d, phi0, dphi)
        return armijo_backtracking(self.phi, it.x, step.d, phi0, dphi, self.min_alpha, self.c1,
                                   self.soc if it.c.size else None, self.max_trials,
                                   clip=self.clip, within_noise=wolfe)


def search(phi: MeritFunction, ev: Evaluator, stepper: QPStepper, it: Iterate, step: Step,
           dphi: float, opt: SQPOptions) -> LineSearchResult:
    """One line search at ``it`` along ``step`` (see :class:`LineSearch`, which a solve builds
    once)."""
    return LineSearch(phi, ev, stepper, opt)(it, step, dphi)
