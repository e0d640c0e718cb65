"""The limited-memory path's approximate Wolfe fallback (Hager & Zhang 2005) in the line search,
and the budget of that path: the CUTEst problems it decides (ARWHEAD, whose last decrease is
below the objective's rounding, NONDQUAR, whose singular minimiser takes ~3400 L-BFGS
iterations), unit tests of the test itself, and that the dense path never takes it."""

from __future__ import annotations

import numpy as np
import pytest

import sqpkit
from sqpkit.linesearch import (ARMIJO_C1, HZ_EPSILON, HZ_OMEGA, ApproximateWolfe,
                               armijo_backtracking)
from sqpkit.testing import cutest


def _rounded_quadratic(h: float, quantum: float):
    """``f(x) = h x^2 / 2`` read to a grid of ``quantum`` (rounding noise), its exact
    gradient."""
    def f(x: np.ndarray) -> float:
        return float(np.round(0.5 * h * float(x @ x) / quantum) * quantum)

    def g(x: np.ndarray) -> np.ndarray:
        return h * x
    return f, g


def _started(w: ApproximateWolfe, x, d, phi0, dphi) -> ApproximateWolfe:
    """``w`` at a search from ``x``, switched on (the objective unchanged since the last
    search: Hager & Zhang's switch)."""
    w.start(x, d, phi0, dphi)
    w.start(x, d, phi0, dphi)
    assert w.active
    return w


def test_rounded_decrease_fails_armijo_and_passes_the_approximate_wolfe_test():
    # near the minimiser the decrease (1e-15) is below the grid (1e-12): every trial reads the
    # same value, the Armijo test fails at every step length; the derivative at the Newton
    # point (0) says the step is good
    f, g = _rounded_quadratic(2000.0, 1e-12)
    x = np.array([1e-9])
    d = -x  # the Newton step
    phi0, dphi = f(x), float(g(x) @ d)
    assert f(x + d) == phi0 and dphi < 0
    plain = armijo_backtracking(f, x, d, phi0, dphi)
    assert not plain.ok and plain.x is x
    wolfe = _started(ApproximateWolfe(g, ARMIJO_C1), x, d, phi0, dphi)
    res = armijo_backtracking(f, x, d, phi0, dphi, within_noise=wolfe)
    assert res.ok and res.alpha == 1.0 and res.trials == 1
    np.testing.assert_array_equal(res.x, np.zeros(1))
    assert wolfe.n_accepted == 1


def test_overshooting_step_is_rejected_by_the_derivative_test():
    # the step twice too long: the value is as rounded as before, but phi'(1) = -phi'(0) > 0,
    # so the trapezoid estimate of the decrease (0) fails Armijo; the search shortens to
    # alpha = 1/2, where the derivative is 0
    f, g = _rounded_quadratic(2000.0, 1e-12)
    x = np.array([1e-9])
    d = -2.0 * x
    phi0, dphi = f(x), float(g(x) @ d)
    wolfe = _started(ApproximateWolfe(g, ARMIJO_C1), x, d, phi0, dphi)
    assert not wolfe(x + d, f(x + d))
    res = armijo_backtracking(f, x, d, phi0, dphi, within_noise=wolfe)
    assert res.ok and res.alpha == pytest.approx(0.5)
    assert abs(res.x[0]) <= 1e-20


def test_value_allowance_is_the_running_average_of_f_and_the_test_switches_on():
    # Hager & Zhang's C_k (eq. 4.3, Delta = 0.7): C_1 = |f_0|, C_2 = C_1 + (|f_1| - C_1) / 1.7
    calls = []

    def grad(slope):
        return lambda z: calls.append(z) or np.full(1, slope)
    w = ApproximateWolfe(grad(0.0), ARMIJO_C1)
    x, d = np.zeros(1), np.ones(1)
    w.start(x, d, 10.0, -1.0)
    assert w.C == pytest.approx(10.0) and not w.active
    w.start(x, d, -3.0, -1.0)  # (a change of 13: not yet)
    assert w.Q == pytest.approx(1.7) and w.C == pytest.approx(10.0 + (3.0 - 10.0) / 1.7)
    assert not w.active and not w(x + d, -3.0) and not calls  # (off: no gradient)
    w.start(x, d, -3.0 + 0.5 * HZ_OMEGA * w.C, -1.0)  # (a change below omega C_k: on)
    assert w.active
    phi0 = w._phi0
    # a trial more than HZ_EPSILON * C_k above phi(0) is refused without a gradient
    assert not w(x + d, phi0 + 2.0 * HZ_EPSILON * w.C) and not calls
    # within the allowance: accepted when sigma phi'(0) <= phi'(1) <= (2 c1 - 1) phi'(0)
    assert w(x + d, phi0 + 0.5 * HZ_EPSILON * w.C) and len(calls) == 1
    for slope in (1.0, -0.95):  # (past the minimiser along d; still as steep as at 0)
        w3 = _started(ApproximateWolfe(grad(slope), ARMIJO_C1), x, d, 1.0, -1.0)
        assert not w3(x + d, 1.0)


def test_dense_path_has_no_fallback_and_limited_memory_path_has_it():
    from sqpkit.solver import _Solve

    p = sqpkit.testing.PROBLEMS["rosenbrock"]
    kw = p.scipy_kwargs(hess=False)
    prob = sqpkit.Problem(kw["fun"], kw["x0"].size, jac=kw["jac"])
    dense = _Solve(sqpkit.SQP(), prob, kw["x0"], None, None, 0.0)
    assert dense.search.wolfe is None
    limited = _Solve(sqpkit.SQP(limited_memory=True), prob, kw["x0"], None, None, 0.0)
    assert isinstance(limited.search.wolfe, ApproximateWolfe)


@pytest.mark.parametrize("n", [200, 500])
def test_arwhead_ends_success_at_its_optimum(n):
    # before: LINESEARCH_FAILED at f = 0 with ||g||_inf 3e-6 (n = 200) / 1.9e-6 (n = 500), the
    # last Newton-like step (|d| 1e-9 along the stiff x_n, curvature ~2000) a decrease of 2e-15
    p = cutest.build("ARWHEAD", n)
    r = sqpkit.minimize(**p.scipy_kwargs(hess=False))
    assert r.status is sqpkit.Status.SUCCESS and set(r.qp_solvers) == {"lbfgs-box"}
    assert abs(r.fun - p.f_ref) <= 1e-12
    assert r.kkt.scaled_stationarity <= 1e-6
    g = p.grad(r.x)
    assert np.abs(g).max() <= 1e-6  # (unconstrained: the KKT residual is the gradient)
    np.testing.assert_allclose(r.x[:-1], 1.0, atol=1e-6)
    assert abs(r.x[-1]) <= 1e-6


def test_nondquar_converges_within_the_limited_memory_budget():
    # the singular minimiser (f* = 0): ~3400 L-BFGS iterations to ||g||_inf <= 1e-6 (SciPy's
    # L-BFGS-B, memory 10 and a Wolfe search: 3424); the former budget 3000 ended MAX_ITER
    p = cutest.build("NONDQUAR")
    r = sqpkit.minimize(**p.scipy_kwargs(hess=False))
    assert r.status is sqpkit.Status.SUCCESS and 3000 < r.nit < sqpkit.lbfgs.LBFGS_MAX_ITER
    assert 0.0 <= r.fun <= 1e-6
    assert np.abs(p.grad(r.x)).max() <= 1e-6
