"""The limited-memory path: the compact L-BFGS matrix (against the dense BFGS recursion), the
gradient-projection box QP (against its KKT conditions), the size rule, the options, and SQP
solves with known optima, one too large for an n x n array."""

from __future__ import annotations

import contextlib
import tracemalloc
from typing import Any

import numpy as np
import pytest
from scipy.optimize import Bounds, rosen, rosen_der

import sqpkit
from sqpkit.boxqp import BoxQPSolver, solve_box_qp
from sqpkit.exceptions import InvalidOptionError
from sqpkit.lbfgs import LBFGS, LBFGS_AUTO_MIN_N, CompactBFGS, limited_memory_strategy
from sqpkit.options import SQPOptions


def _pairs(n: int, k: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n))
    A = A @ A.T + n * np.eye(n)  # positive definite: s^T y > 0 for y = A s
    S = rng.standard_normal((k, n))
    return S, S @ A


def _dense_bfgs(delta: float, S: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """The BFGS recursion from B0 = delta I over the pairs (N&W eq. 6.19)."""
    B = delta * np.eye(S.shape[1])
    for s, y in zip(S, Y):
        Bs = B @ s
        B = B - np.outer(Bs, Bs) / (s @ Bs) + np.outer(y, y) / (s @ y)
    return B


def _strategy(S: np.ndarray, Y: np.ndarray, memory: int = 10) -> LBFGS:
    lm = LBFGS(memory=memory, damping=0.0)
    lm.initialize(S.shape[1])
    for s, y in zip(S, Y):
        assert lm.update(s, y) == "updated"
    return lm


@pytest.mark.parametrize("k", [1, 3, 7])
def test_compact_form_is_the_bfgs_recursion(k):
    n = 12
    S, Y = _pairs(n, k)
    lm = _strategy(S, Y)
    B = lm.compact()
    delta = float(Y[-1] @ Y[-1] / (S[-1] @ Y[-1]))  # N&W eq. (7.20)
    assert lm.delta == pytest.approx(delta)
    dense = _dense_bfgs(delta, S, Y)
    v = np.arange(n, dtype=float) - 3.0
    np.testing.assert_allclose(B @ v, dense @ v, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(v @ B, dense @ v, rtol=1e-10, atol=1e-10)
    np.testing.assert_allclose(B.diagonal(), np.diag(dense), rtol=1e-10)
    for free in (np.ones(n, bool), np.arange(n) % 3 != 0, np.arange(n) < 3):
        r = v[free]
        want = np.linalg.solve(dense[np.ix_(free, free)], r)
        np.testing.assert_allclose(B.solve_free(free, r), want, rtol=1e-8, atol=1e-10)


def test_memory_keeps_the_newest_pairs():
    n, m = 9, 3
    S, Y = _pairs(n, 7, seed=1)
    lm = _strategy(S, Y, memory=m)
    assert lm.k == m
    dense = _dense_bfgs(lm.delta, S[-m:], Y[-m:])
    v = np.linspace(-1.0, 2.0, n)
    np.testing.assert_allclose(lm.compact() @ v, dense @ v, rtol=1e-10)


def test_damping_keeps_positive_curvature_and_reset_forgets_pairs():
    lm = LBFGS()
    lm.initialize(4)
    s = np.array([1.0, 0.0, 0.0, 0.0])
    assert lm.update(s, -s) == "damped"  # s^T y < 0: Powell's damping (N&W Procedure 18.2)
    B = lm.compact()
    assert float(s @ (B @ s)) > 0.0
    lm.reset()
    assert lm.k == 0 and lm.n_resets == 1
    np.testing.assert_allclose(lm.compact() @ s, lm.delta * s)


def _kkt_box(B: CompactBFGS, g, lo, up, d, z, tol):
    r = g + B @ d
    assert np.all(d >= lo) and np.all(d <= up)
    np.testing.assert_allclose(r, z, atol=tol)  # stationarity: g + B d = z
    at_lo, at_up = d <= lo, d >= up
    assert np.all(z[at_lo & ~at_up] >= -tol) and np.all(z[at_up & ~at_lo] <= tol)
    assert np.all(z[~(at_lo | at_up)] == 0.0)


@pytest.mark.parametrize("seed", range(5))
def test_box_qp_meets_its_kkt_conditions(seed):
    n = 40
    S, Y = _pairs(n, 5, seed=seed)
    B = _strategy(S, Y).compact()
    rng = np.random.default_rng(seed)
    g = 10.0 * rng.standard_normal(n)
    lo = -rng.uniform(0.0, 0.2, n)
    up = rng.uniform(0.0, 0.2, n)
    lo[::7], up[::5] = -np.inf, np.inf
    ans = solve_box_qp(B, g, lo, up)
    assert ans.converged
    _kkt_box(B, g, lo, up, ans.d, ans.z, 1e-8 * np.abs(g).max())


def test_box_qp_unconstrained_is_the_newton_step():
    S, Y = _pairs(15, 4, seed=3)
    B = _strategy(S, Y).compact()
    g = np.linspace(1.0, -2.0, 15)
    inf = np.full(15, np.inf)
    ans = solve_box_qp(B, g, -inf, inf)
    np.testing.assert_allclose(B @ ans.d, -g, rtol=1e-9, atol=1e-12)
    assert ans.converged
    assert ans.residual == float(np.abs(g + B @ ans.d).max())  # measured, not assumed
    sub = BoxQPSolver().solve(B, g, np.zeros((0, 15)), -inf, inf)
    assert sub.ok and sub.backend == "lbfgs-box" and sub.lam.size == 0


def test_box_qp_unconstrained_step_that_misses_is_rejected(monkeypatch):
    S, Y = _pairs(15, 4, seed=3)
    B = _strategy(S, Y).compact()
    g = np.linspace(1.0, -2.0, 15)
    inf = np.full(15, np.inf)
    monkeypatch.setattr(B, "solve", lambda r: -0.5 * r / B.delta)  # not B^{-1} r
    ans = solve_box_qp(B, g, -inf, inf)
    assert not ans.converged and ans.residual > 1e-3
    sub = BoxQPSolver().solve(B, g, np.zeros((0, 15)), -inf, inf)
    assert not sub.ok and "projected gradient" in sub.attempts[0]


def test_first_pair_is_damped_against_the_scaled_start():
    # as the dense BFGS: B0 = (y'y / s'y) I before the damping test, so a problem scaled by
    # 1e-6 keeps its first pair (against B0 = I it would be damped towards I)
    lm = LBFGS()
    lm.initialize(4)
    s = np.array([1.0, 0.5, 0.0, 0.0])
    assert lm.update(s, 1e-6 * s) == "updated"
    assert lm.delta == pytest.approx(1e-6) and lm.n_damped == 0


def test_small_inverse_of_a_singular_matrix_is_finite():
    from sqpkit.lbfgs import _inverse

    A = np.array([[1.0, 2.0], [2.0, 4.0]])
    np.testing.assert_allclose(_inverse(A), np.linalg.pinv(A))
    R = np.array([[4.0, 1.0], [1.0, 3.0]])
    np.testing.assert_allclose(_inverse(R) @ R, np.eye(2), atol=1e-14)


def _quadratic(n: int, bounded: bool):
    i = np.arange(n)
    d = 10.0 ** (2.0 * i / (n - 1))
    c = 2.0 * np.sin(0.7 * i + 0.3) if bounded else np.ones(n)
    bounds = Bounds(-np.ones(n), np.ones(n)) if bounded else None
    xstar = np.clip(c, -1.0, 1.0) if bounded else c
    return (lambda x: 0.5 * float(d @ (x - c) ** 2)), (lambda x: d * (x - c)), bounds, xstar


@pytest.mark.parametrize("bounded", [False, True])
def test_sqp_solves_quadratics_on_the_limited_memory_path(bounded):
    n = 300
    f, g, bounds, xstar = _quadratic(n, bounded)
    r = sqpkit.minimize(f, np.zeros(n), jac=g, bounds=bounds)
    assert r.status is sqpkit.Status.SUCCESS
    assert set(r.qp_solvers) == {"lbfgs-box"}
    np.testing.assert_allclose(r.x, xstar, atol=1e-4)
    k = r.kkt
    assert k.scaled_stationarity <= 1e-6 and k.complementarity <= 1e-8
    if bounded:  # bound multipliers: z = grad f on the active bounds, signs by convention
        z = r.bound_multipliers
        np.testing.assert_allclose(z, g(r.x), atol=1e-4)
        assert np.all(z[r.x >= 1.0 - 1e-12] <= 1e-8) and np.all(z[r.x <= -1.0 + 1e-12] >= -1e-8)


def test_sqp_solves_bounded_rosenbrock_on_the_limited_memory_path():
    """A nonconvex middle-size problem (every quasi-Newton method takes ~400 iterations here:
    L-BFGS-B 396, SLSQP 437, sqpkit's dense BFGS 449)."""
    n = 120
    x0 = np.full(n, -0.5)
    box = Bounds(np.full(n, -2.0), np.full(n, 0.8))
    r = sqpkit.minimize(rosen, x0, jac=rosen_der, bounds=box)  # the path's budget (10000)
    assert r.status is sqpkit.Status.SUCCESS and r.nit > 200
    assert set(r.qp_solvers) == {"lbfgs-box"}
    assert r.kkt.scaled_stationarity <= 1e-6
    # the optimum (L-BFGS-B and the dense path agree to 1e-10): the upper bound 0.8 active
    assert r.fun == pytest.approx(114.88967254354, rel=1e-9)
    assert np.all(r.x <= 0.8) and r.x[0] == pytest.approx(0.8, abs=1e-8)


def test_iteration_budget_follows_the_path():
    from sqpkit.lbfgs import LBFGS_MAX_ITER
    from sqpkit.options import DEFAULT_MAX_ITER

    n = 120
    x0 = np.full(n, -0.5)
    box = Bounds(np.full(n, -2.0), np.full(n, 0.8))
    assert sqpkit.SQPOptions().max_iter is None and DEFAULT_MAX_ITER == 200
    assert LBFGS_MAX_ITER == 10000
    assert sqpkit.lbfgs.budgets(sqpkit.SQPOptions(), True) == (10000, 30)
    assert sqpkit.lbfgs.budgets(sqpkit.SQPOptions(), False) == (200, 3)
    assert sqpkit.lbfgs.budgets(sqpkit.SQPOptions(max_iter=7, stall_iter=2), True) == (7, 2)
    # an explicit budget holds on the limited-memory path ...
    r = sqpkit.minimize(rosen, x0, jac=rosen_der, bounds=box, options={"max_iter": 200})
    assert r.status is sqpkit.Status.MAX_ITER and r.nit == 200
    # ... and the dense path's default is 200 (this problem needs ~450 dense BFGS iterations)
    r = sqpkit.minimize(rosen, x0, jac=rosen_der, bounds=box, options={"limited_memory": False})
    assert r.status is sqpkit.Status.MAX_ITER and r.nit == DEFAULT_MAX_ITER


def test_size_rule_and_override():
    f, g, _, _ = _quadratic(LBFGS_AUTO_MIN_N, False)
    small = np.zeros(LBFGS_AUTO_MIN_N - 1)
    fs, gs, _, _ = _quadratic(small.size, False)
    assert set(sqpkit.minimize(fs, small, jac=gs).qp_solvers) == {"daqp"}
    x0 = np.zeros(LBFGS_AUTO_MIN_N)
    assert set(sqpkit.minimize(f, x0, jac=g).qp_solvers) == {"lbfgs-box"}
    r = sqpkit.minimize(f, x0, jac=g, options={"limited_memory": False})
    assert set(r.qp_solvers) == {"daqp"} and r.success
    r = sqpkit.minimize(fs, small, jac=gs, options={"limited_memory": True})
    assert set(r.qp_solvers) == {"lbfgs-box"} and r.success
    r = sqpkit.SQP(hessian=sqpkit.LBFGS(memory=3)).solve(sqpkit.Problem(fs, small.size, jac=gs),
                                                        small)
    assert set(r.qp_solvers) == {"lbfgs-box"} and r.success
    # a warm start with a dense matrix keeps the dense BFGS it came from (MPC re-solves)
    dense = sqpkit.minimize(f, x0, jac=g, options={"limited_memory": False})
    again = sqpkit.SQP().solve(sqpkit.Problem(f, x0.size, jac=g), x0, warm_start=dense)
    assert set(again.qp_solvers) == {"daqp"} and again.success
    # an explicit sparse=True keeps its partitioned BFGS
    r = sqpkit.SQP(sparse=True).solve(sqpkit.Problem(f, x0.size, jac=g), x0)
    assert "lbfgs-box" not in r.qp_solvers and r.success


def test_catalogue_stays_on_the_dense_path():
    from sqpkit.testing import PROBLEMS

    probs = PROBLEMS.values() if isinstance(PROBLEMS, dict) else PROBLEMS
    opt = SQPOptions()
    for p in probs:
        problem = sqpkit.Problem(lambda x: 0.0, p.n, constraints=())
        assert limited_memory_strategy("bfgs", opt, problem) is None, p.name


def test_options_are_validated():
    with pytest.raises(InvalidOptionError, match="limited_memory"):
        SQPOptions(limited_memory="yes")
    with pytest.raises(InvalidOptionError, match="lbfgs_memory"):
        SQPOptions(lbfgs_memory=0)
    with pytest.raises(InvalidOptionError, match="memory"):
        LBFGS(memory=0)
    with pytest.raises(InvalidOptionError, match="damping"):
        LBFGS(damping=1.0)
    with pytest.raises(InvalidOptionError, match="constraint"):
        sqpkit.minimize(lambda x: x @ x, np.ones(3), jac=lambda x: 2 * x,
                        constraints=[{"type": "ineq", "fun": lambda x: x[0]}],
                        options={"limited_memory": True})


def test_no_n_by_n_array_on_the_limited_memory_path():
    """n = 60 000: a dense n x n matrix would take 28.8 GB, more than this machine's memory;
    the solve's peak allocation stays within a small multiple of (memory + a few) vectors of
    length n."""
    n = 60_000
    f, g, bounds, xstar = _quadratic(n, True)
    try:  # (one BLAS thread: the products are thin; threads only contend on a shared machine)
        from threadpoolctl import threadpool_limits
        limit: Any = threadpool_limits(1)
    except ImportError:
        limit = contextlib.nullcontext()
    tracemalloc.start()
    try:
        with limit:
            r = sqpkit.minimize(f, np.zeros(n), jac=g, bounds=bounds)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    assert r.status is sqpkit.Status.SUCCESS
    np.testing.assert_allclose(r.x, xstar, atol=1e-4)
    assert peak < 120 * 8 * n  # ~120 vectors of n floats (20 of them the L-BFGS pairs)


# ---------------------------------------------------------------------- review regressions
def test_a_matrix_handed_out_stays_the_same_after_later_updates():
    n = 6
    S, Y = _pairs(n, 5, seed=3)
    lm = _strategy(S[:2], Y[:2], memory=2)
    B1 = lm.compact()
    v = np.arange(n, dtype=float) + 1.0
    before = B1 @ v
    assert lm.update(S[2], Y[2]) == "updated"  # memory full: the buffers shift
    np.testing.assert_array_equal(B1 @ v, before)
    assert not np.allclose(lm.compact() @ v, before)


def test_a_warm_start_matrix_of_another_size_keeps_the_limited_memory_path():
    f, g, _, _ = _quadratic(400, bounded=False)
    small = sqpkit.minimize(lambda x: float(x @ x), np.ones(10), jac=lambda x: 2 * x)
    assert small.state.B is not None and small.state.B.shape == (10, 10)
    problem = sqpkit.Problem(f, n=400, jac=g)
    r = sqpkit.SQP().solve(problem, np.zeros(400), warm_start=small.state)
    assert r.success and set(r.qp_solvers) == {"lbfgs-box"}


def test_an_explicit_qp_solver_keeps_the_qp_path():
    f, g, bounds, _ = _quadratic(150, bounded=True)
    r = sqpkit.minimize(f, np.zeros(150), jac=g, bounds=bounds, qp_solver="osqp")
    assert set(r.qp_solvers) <= {"osqp", "daqp", "piqp", "quadprog", "clarabel", "proxqp"}
    assert "lbfgs-box" not in r.qp_solvers


@pytest.mark.parametrize("name", ["limited_memory", "sparse"])
@pytest.mark.parametrize("value", [1, np.True_, "yes"])
def test_path_options_take_exactly_true_false_or_auto(name, value):
    with pytest.raises(InvalidOptionError, match=name):
        SQPOptions.from_dict({name: value})
