"""Local cost (eqs. 13/22): value against a loop over eq. (13), adjoint gradient and collision
Jacobian against finite differences, Gauss-Newton and exact Hessians, caching."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc import build_local_problem
from dmpc.model import discrete_step, rollout, wrap_angle

TS = 0.1
Q = np.diag([10.0, 10.0, 1.0])
QC = np.diag([1.0, 1.0, 0.1])
R = np.diag([0.1, 0.1, 0.1])
W = {"Q": Q, "Qc": QC, "R": R, "Qf": 10 * Q}
LO = np.array([-1.5, -1.5, -2.0])
HI = -LO


def _fd_grad(f, x, h=1e-6):
    return np.array([(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)]).T


def _random_problem(rng, Np=10, nj=2, n_others=3, collision="constraint", weights=W, **kw):
    x0 = np.array([0.3, -0.2, rng.uniform(-np.pi, np.pi)])
    U0 = rng.uniform(-1, 1, size=(Np, 3))
    ref = rng.normal(size=(Np + 1, 3))
    ref[:, 2] += 2 * np.pi * rng.integers(-2, 3)  # headings far apart: the wrap matters
    preds = rng.normal(size=(nj, Np + 1, 3))
    offs = rng.normal(size=(nj, Np + 1, 3)) * 0.5
    others = np.concatenate([x0[None, None, :] + rng.normal(size=(n_others, Np + 1, 3)) * 0.4])
    return build_local_problem(
        1, x0, U0, ref, Ts=TS, weights=weights, lower=LO, upper=HI,
        neighbours=tuple(range(nj)), neighbour_predictions=preds, consensus_offsets=offs,
        others=others, other_robots=[2, 3, 4][:n_others], d_safe=0.5, collision=collision, **kw,
    )


def naive_cost(lp, x):
    """Eq. (13) written as loops: tracking + consensus + effort over k < Np, terminal at Np."""
    U = lp.inputs(x)
    X = [lp.x_init]
    for u in U:
        X.append(discrete_step(X[-1], u, lp.Ts))
    J = 0.0
    Np = lp.horizon
    w = lp.weights

    def sq(e, M):
        e = e.copy()
        e[2] = wrap_angle(e[2])
        return float(e @ M @ e)

    for k in range(Np):
        J += sq(X[k] - lp.reference[k], w["Q"])
        for j in range(len(lp.neighbours)):
            J += sq(X[k] - lp.neighbour_predictions[j, k] - lp.consensus_offsets[j, k], w["Qc"])
        J += float(U[k] @ w["R"] @ U[k])
    J += sq(X[Np] - lp.reference[Np], w["Qf"])
    return J


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.integers(0, 3))
def test_cost_value_is_eq13(seed, Np, nj):
    rng = np.random.default_rng(seed)
    lp = _random_problem(rng, Np=Np, nj=nj, collision="off")
    x = rng.uniform(-1.5, 1.5, size=lp.n)
    assert lp.cost.fun(x) == pytest.approx(naive_cost(lp, x), rel=1e-12, abs=1e-10)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.sampled_from(["constraint", "penalty"]))
def test_gradient_matches_finite_differences(seed, Np, collision):
    rng = np.random.default_rng(seed)
    lp = _random_problem(rng, Np=Np, collision=collision, penalty_weight=100.0)
    x = rng.uniform(-1.5, 1.5, size=lp.n)
    g = lp.cost.jac(x)
    gf = _fd_grad(lp.cost.fun, x)
    np.testing.assert_allclose(g, gf, rtol=1e-6, atol=1e-5 * max(1.0, np.abs(gf).max()))


def test_gradient_with_full_weight_matrices():
    rng = np.random.default_rng(3)
    A = rng.normal(size=(3, 3))
    full = {"Q": A @ A.T, "Qc": QC + 0.05, "R": R + 0.01, "Qf": 5 * A @ A.T}
    lp = _random_problem(rng, weights=full, collision="off")
    assert not lp.cost._diag
    x = rng.uniform(-1, 1, size=lp.n)
    np.testing.assert_allclose(lp.cost.jac(x), _fd_grad(lp.cost.fun, x), rtol=1e-6, atol=1e-6)
    assert lp.cost.fun(x) == pytest.approx(naive_cost(lp, x), rel=1e-12)


@settings(max_examples=20, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_collision_jacobian_matches_finite_differences(seed):
    rng = np.random.default_rng(seed)
    lp = _random_problem(rng)
    con = lp.collision
    assert con is not None and con.m == lp.collision_steps.size > 0
    x = rng.uniform(-1.5, 1.5, size=lp.n)
    np.testing.assert_allclose(con.jac(x), _fd_grad(con.fun, x), atol=1e-7)
    # the rows are ||p_i(k) - p_hat_j(k)||^2 - r^2
    X = rollout(lp.x_init, lp.inputs(x), TS)
    d = X[lp.collision_steps, :2] - lp.collision_positions
    np.testing.assert_allclose(con.fun(x), np.sum(d * d, axis=1) - 0.25)


def test_gauss_newton_is_exact_at_zero_residual():
    """With the state targets on the rollout itself, J_r^T J_r is the true Hessian."""
    rng = np.random.default_rng(5)
    Np = 8
    x0 = np.array([0.1, 0.2, 0.3])
    Ustar = rng.uniform(-1, 1, size=(Np, 3))
    Xstar = rollout(x0, Ustar, TS)
    lp = build_local_problem(0, x0, Ustar, Xstar, Ts=TS, weights=W, lower=LO, upper=HI,
                             neighbours=(1,), neighbour_predictions=Xstar[None] - 0.5,
                             consensus_offsets=np.full((1, Np + 1, 3), 0.5), hessian="gauss-newton")
    x = Ustar.ravel()
    H = lp.cost.hess_gn(x)
    Hfd = _fd_grad(lp.cost.jac, x, h=1e-6)
    np.testing.assert_allclose(H, Hfd, atol=1e-5)
    assert np.linalg.eigvalsh(H).min() > 0
    # and the problem hands it to sqpkit with zero constraint curvature
    assert lp.hess is not None


def test_gauss_newton_structure_away_from_the_solution():
    rng = np.random.default_rng(6)
    lp = _random_problem(rng, collision="off", hessian="gauss-newton")
    x = rng.uniform(-1, 1, size=lp.n)
    S = lp.rollout.sensitivity(x)  # (K, 3, n)
    Wsum = lp.cost.Wsum
    H = 2 * sum(S[k].T @ Wsum[k] @ S[k] for k in range(lp.horizon + 1))
    H += 2 * np.kron(np.eye(lp.horizon), R)
    np.testing.assert_allclose(lp.cost.hess_gn(x), H, atol=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 12), st.sampled_from(["constraint", "penalty"]))
def test_exact_hessian_matches_finite_differences_of_the_gradient(seed, Np, collision):
    rng = np.random.default_rng(seed)
    lp = _random_problem(rng, Np=Np, collision=collision, penalty_weight=100.0, hessian="exact")
    x = rng.uniform(-1.5, 1.5, size=lp.n)
    H = lp.cost.hess(x)
    Hfd = _fd_grad(lp.cost.jac, x)
    np.testing.assert_allclose(H, Hfd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(Hfd).max()))
    np.testing.assert_allclose(H, H.T, rtol=0, atol=1e-12 * max(1.0, np.abs(H).max()))
    if lp.collision is not None:  # sum_i v_i hess c_i against differences of v^T J
        v = rng.normal(size=lp.collision.m)
        Hc = lp.collision.hess(x, v)
        Hcfd = _fd_grad(lambda y: v @ lp.collision.jac(y), x)
        np.testing.assert_allclose(Hc, Hcfd, rtol=1e-5, atol=1e-6 * max(1.0, np.abs(Hcfd).max()))


def test_exact_hessian_differs_from_gauss_newton_by_the_rollout_curvature():
    """Away from zero residual the rollout's curvature matters (it is what Gauss-Newton drops);
    with full weight matrices the exact Hessian still matches the differences."""
    rng = np.random.default_rng(9)
    A = rng.normal(size=(3, 3))
    full = {"Q": A @ A.T, "Qc": QC + 0.05, "R": R + 0.01, "Qf": 5 * A @ A.T}
    lp = _random_problem(rng, weights=full, collision="off", hessian="exact")
    x = rng.uniform(-1, 1, size=lp.n)
    Hfd = _fd_grad(lp.cost.jac, x)
    np.testing.assert_allclose(lp.cost.hess(x), Hfd, rtol=1e-5, atol=1e-6 * np.abs(Hfd).max())
    assert np.abs(lp.cost.hess_gn(x) - Hfd).max() > 1e-2 * np.abs(Hfd).max()


def test_exact_hessian_is_handed_to_sqpkit_with_the_constraint_curvature():
    rng = np.random.default_rng(10)
    lp = _random_problem(rng, hessian="exact")
    assert lp.hess == lp.cost.hess
    assert lp.constraints[0]["hess"] == lp.collision.hess
    assert lp.problem.has_hessian


def test_heading_errors_are_wrapped():
    rng = np.random.default_rng(7)
    lp = _random_problem(rng, collision="off")
    x = rng.uniform(-1, 1, size=lp.n)
    f = lp.cost.fun(x)
    lp.cost.targets[..., 2] += 2 * np.pi  # the same headings, one turn away
    lp.cost._gkey = None
    assert lp.cost.fun(x) == pytest.approx(f, rel=1e-12)


def test_rollout_is_cached_between_calls():
    rng = np.random.default_rng(8)
    lp = _random_problem(rng, hessian="gauss-newton")
    x = rng.uniform(-1, 1, size=lp.n)
    n0 = lp.rollout.n_rollouts
    lp.cost.fun(x), lp.cost.jac(x), lp.collision.fun(x), lp.collision.jac(x), lp.cost.hess_gn(x)
    assert lp.rollout.n_rollouts == n0 + 1
    lp.cost.fun(x + 1e-3)
    assert lp.rollout.n_rollouts == n0 + 2
