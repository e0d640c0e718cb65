"""The local-problem builder: inspectable data, the activation radius of the collision rows,
and one local solve by sqpkit against scipy's SLSQP on the same problem."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import minimize

import dmpc
from dmpc.problem import build_local_problem, collision_rows
from dmpc.simulation import Simulation

sqpkit = pytest.importorskip("sqpkit")


@pytest.fixture(scope="module")
def follower_problem():
    """Robot 4's local problem after a few steps of the default circle scenario."""
    cfg = dmpc.load_scenario("circle", duration=0.5, **{"noise.enabled": False})
    sim = Simulation(cfg)
    sim.run()
    return sim.controllers[3].last_problem


def test_problem_is_inspectable(follower_problem):
    lp = follower_problem
    assert lp.robot == 3 and lp.neighbours == (1,)
    assert lp.n == 30 and lp.x0.shape == (30,)
    assert lp.reference.shape == (11, 3)
    assert lp.neighbour_predictions.shape == lp.consensus_offsets.shape == (1, 11, 3)
    np.testing.assert_array_equal(lp.lb, np.tile([-1.5, -1.5, -2.0], 10))
    np.testing.assert_array_equal(lp.ub, np.tile([1.5, 1.5, 2.0], 10))
    assert isinstance(lp.problem, sqpkit.Problem)
    assert lp.problem.n == 30
    # the consensus offset toward robot 2 is d_4 - d_2 = (-1, 1) rotated by the leader heading
    th = lp.reference[:, 2]
    np.testing.assert_allclose(lp.consensus_offsets[0, :, 0], -np.cos(th) - np.sin(th), atol=1e-12)
    np.testing.assert_allclose(lp.consensus_offsets[0, :, 1], -np.sin(th) + np.cos(th), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_rows_left_out_cannot_be_violated(seed):
    """The activation radius is a reachability bound: any input sequence inside the bounds keeps
    the rows that were left out satisfied."""
    rng = np.random.default_rng(seed)
    Np, Ts, vmax, d = 10, 0.1, 1.5, 0.5
    p0 = np.zeros(2)
    others = rng.uniform(-4, 4, size=(4, Np + 1, 3))
    idx, steps = collision_rows(p0, others, Ts, np.hypot(vmax, vmax), d, margin=0.0)
    kept = set(zip(idx.tolist(), steps.tolist()))
    U = rng.uniform(-vmax, vmax, size=(Np, 3))
    U[:, 2] = rng.uniform(-2, 2, size=Np)
    X = dmpc.rollout(np.r_[p0, rng.uniform(-3, 3)], U, Ts)
    for j in range(4):
        for k in range(1, Np + 1):
            if (j, k) not in kept:
                assert np.hypot(*(X[k, :2] - others[j, k, :2])) >= d


def test_sqpkit_matches_slsqp_on_a_local_problem(follower_problem):
    lp = follower_problem
    res = sqpkit.SQP(hessian="bfgs", tol=1e-7, max_iter=200).solve(lp.problem, lp.x0)
    assert res.success, res.message
    ref = minimize(method="SLSQP", tol=1e-12, options={"maxiter": 500}, **lp.scipy_kwargs())
    assert ref.success
    assert res.fun == pytest.approx(ref.fun, rel=1e-6, abs=1e-8)
    np.testing.assert_allclose(res.x, ref.x, atol=1e-4)


@pytest.mark.parametrize("hessian, gradient", [("gauss-newton", "analytic"), ("bfgs", "fd"),
                                               ("sr1", "analytic"), ("gauss-newton", "fd"),
                                               ("exact", "analytic"), ("exact", "fd")])
def test_derivative_options_reach_the_same_optimum(follower_problem, hessian, gradient):
    lp0 = follower_problem
    lp = build_local_problem(
        lp0.robot, lp0.x_init, lp0.inputs(lp0.x0), lp0.reference, Ts=lp0.Ts, weights=lp0.weights,
        lower=lp0.lb[:3], upper=lp0.ub[:3], neighbours=lp0.neighbours,
        neighbour_predictions=lp0.neighbour_predictions, consensus_offsets=lp0.consensus_offsets,
        hessian=hessian, gradient=gradient,
    )
    assert (lp.hess is not None) == (hessian in ("gauss-newton", "exact"))
    assert (lp.jac == "2-point") == (gradient == "fd")
    # forward differences are accurate to ~sqrt(eps): ask for a tolerance they can reach
    solver = dmpc.SqpkitLocalSolver(hessian=hessian, tol=1e-8 if gradient == "analytic" else 1e-5,
                                    max_iter=200)
    res = solver.solve(lp)
    assert res.success, res.message
    base = dmpc.SqpkitLocalSolver(hessian="gauss-newton", tol=1e-10, max_iter=200)
    lp_ref = build_local_problem(
        lp0.robot, lp0.x_init, lp0.inputs(lp0.x0), lp0.reference, Ts=lp0.Ts, weights=lp0.weights,
        lower=lp0.lb[:3], upper=lp0.ub[:3], neighbours=lp0.neighbours,
        neighbour_predictions=lp0.neighbour_predictions, consensus_offsets=lp0.consensus_offsets,
        hessian="gauss-newton",
    )
    ref = base.solve(lp_ref)
    assert res.fun == pytest.approx(ref.fun, rel=1e-5)


def test_collision_constraint_is_a_sqpkit_ineq_block():
    x0 = np.zeros(3)
    Np = 10
    ref = np.zeros((Np + 1, 3))
    ref[:, 0] = np.linspace(0.0, 1.0, Np + 1)  # asked to go through an obstacle robot at (0.5, 0)
    others = np.zeros((1, Np + 1, 3))
    others[0, :, 0] = 0.5
    w = {"Q": np.diag([10.0, 10, 1]), "Qc": np.eye(3), "R": 0.1 * np.eye(3),
         "Qf": np.diag([100.0, 100, 10])}
    lp = build_local_problem(0, x0, np.zeros((Np, 3)), ref, Ts=0.1, weights=w,
                             lower=[-1.5, -1.5, -2], upper=[1.5, 1.5, 2], others=others,
                             other_robots=[1], d_safe=0.3)
    assert lp.constraints[0]["type"] == "ineq" and lp.collision.m == Np
    res = sqpkit.SQP(tol=1e-7).solve(lp.problem, lp.x0 + 1e-3)
    assert res.success, res.message
    assert lp.min_predicted_distance(res.x) >= 0.3 - 1e-6
    # it is active: without it the robot would pass through the other one
    free = build_local_problem(0, x0, np.zeros((Np, 3)), ref, Ts=0.1, weights=w,
                               lower=[-1.5, -1.5, -2], upper=[1.5, 1.5, 2], collision="off")
    r2 = sqpkit.SQP(tol=1e-7).solve(free.problem, free.x0)
    assert lp.min_predicted_distance(r2.x) < 0.3
