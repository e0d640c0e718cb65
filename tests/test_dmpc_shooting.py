"""The multiple-shooting form of the local problem (dmpc.shooting): same optimum as the
condensed form, exact sparse derivatives, and the scenario option that selects it."""

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize._numdiff import approx_derivative

import dmpc
from dmpc.config import ConfigError
from dmpc.problem import build_local_problem
from dmpc.shooting import ShootingLocalSolver, shooting_problem
from dmpc.simulation import Simulation

sqpkit = pytest.importorskip("sqpkit")
casadi = pytest.importorskip("casadi")


@pytest.fixture(scope="module")
def follower_problem():
    """Robot 4's local problem after a few steps of the default circle scenario."""
    cfg = dmpc.load_scenario("circle", duration=0.5, **{"noise.enabled": False})
    sim = Simulation(cfg)
    sim.run()
    return sim.controllers[3].last_problem


def _obstacle_problem(collision: str) -> "dmpc.problem.LocalProblem":
    Np = 12
    ref = np.zeros((Np + 1, 3))
    ref[:, 0] = np.linspace(0.0, 1.0, Np + 1)  # asked to drive through a robot at (0.5, 0)
    ref[:, 2] = np.linspace(0.0, 0.6, Np + 1)
    others = np.zeros((1, Np + 1, 3))
    others[0, :, 0] = 0.5
    others[0, :, 1] = 0.02
    w = {"Q": np.diag([10.0, 10, 1]), "Qc": np.eye(3), "R": 0.1 * np.eye(3),
         "Qf": np.diag([100.0, 100, 10])}
    return build_local_problem(0, [0.0, 0.0, 0.1], np.zeros((Np, 3)), ref, Ts=0.1, weights=w,
                               lower=[-1.5, -1.5, -2], upper=[1.5, 1.5, 2], others=others,
                               other_robots=[1], d_safe=0.3, collision=collision,
                               hessian="exact")


def _point(sh, seed):
    rng = np.random.default_rng(np.random.SeedSequence(seed))
    return sh.x0 + 0.1 * rng.standard_normal(sh.n)


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_values_and_derivatives(collision):
    lp = _obstacle_problem(collision)
    sh = shooting_problem(lp)
    z = _point(sh, 1)
    # on the dynamics the cost equals the condensed one
    assert sh.fun(sh.x0) == pytest.approx(lp.cost.fun(lp.x0), rel=1e-12)
    np.testing.assert_allclose(sh.dynamics(sh.x0), 0, atol=1e-12)
    # the symbolic CasADi form (written separately) agrees with the NumPy one
    nlp, _ = sh.casadi_nlp()
    F = casadi.Function("F", [nlp["x"]], [nlp["f"], nlp["g"]])
    f, g = F(z)
    assert sh.fun(z) == pytest.approx(float(f), rel=1e-12)
    mine = np.concatenate([sh.dynamics(z), sh.collision(z) if sh.m_col else []])
    np.testing.assert_allclose(mine, np.array(g).ravel(), atol=1e-12)
    # derivatives against finite differences
    np.testing.assert_allclose(sh.grad(z), approx_derivative(sh.fun, z, method="3-point"),
                               rtol=1e-6, atol=1e-7)
    H = sh.hess(z)
    assert sp.issparse(H)
    np.testing.assert_allclose(H.toarray(), approx_derivative(sh.grad, z, method="3-point"),
                               rtol=1e-5, atol=1e-6)
    J = sh.dynamics_jac(z)
    assert sp.isspmatrix_csr(J) and J.nnz == 13 * sh.Np - 5 and np.diff(J.indptr).max() == 5
    np.testing.assert_allclose(J.toarray(), approx_derivative(sh.dynamics, z, method="3-point"),
                               atol=1e-7)
    v = np.random.default_rng(2).standard_normal(sh.m_dyn)
    np.testing.assert_allclose(sh.dynamics_hess(z, v).toarray(),
                               approx_derivative(lambda y: sh.dynamics_jac(y).T @ v, z,
                                                 method="3-point"), atol=1e-6)
    if sh.m_col:
        Jc = sh.collision_jac(z)
        np.testing.assert_allclose(Jc.toarray(),
                                   approx_derivative(sh.collision, z, method="3-point"), atol=1e-7)
        w = np.arange(1.0, sh.m_col + 1)
        np.testing.assert_allclose(sh.collision_hess(z, w).toarray(),
                                   approx_derivative(lambda y: sh.collision_jac(y).T @ w, z,
                                                     method="3-point"), atol=1e-6)


def _condensed_optimum(lp):
    res = sqpkit.SQP(hessian="exact", tol=1e-8, max_iter=200).solve(lp.problem, lp.x0)
    assert res.success, res.message
    return res


def _ipopt(sh):
    nlp, args = sh.casadi_nlp()
    S = casadi.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                          "ipopt.tol": 1e-12, "ipopt.sb": "yes"})
    r = S(**args)
    assert S.stats()["return_status"] == "Solve_Succeeded"
    return np.array(r["x"]).ravel(), float(r["f"])


def test_same_optimum_as_condensed_on_a_default_scenario_step(follower_problem):
    lp = build_local_problem(  # the same data with the exact Hessian for the condensed solve
        lp_robot := follower_problem.robot, follower_problem.x_init,
        follower_problem.x0.reshape(-1, 3), follower_problem.reference, Ts=follower_problem.Ts,
        weights=follower_problem.weights, lower=follower_problem.lb[:3],
        upper=follower_problem.ub[:3], neighbours=follower_problem.neighbours,
        neighbour_predictions=follower_problem.neighbour_predictions,
        consensus_offsets=follower_problem.consensus_offsets, hessian="exact")
    assert lp_robot == 3
    ref = _condensed_optimum(lp)
    sh = shooting_problem(lp)
    res = sqpkit.SQP(hessian="exact", tol=1e-8, max_iter=200).solve(sh.sqpkit_problem(), sh.x0)
    assert res.success, res.message
    U = sh.inputs(res.x)
    np.testing.assert_allclose(U[:3], ref.x[:3], atol=1e-6)
    np.testing.assert_allclose(U, ref.x, atol=1e-5)
    assert res.fun == pytest.approx(ref.fun, rel=1e-8)
    z_ip, f_ip = _ipopt(sh)
    np.testing.assert_allclose(sh.inputs(z_ip)[:3], ref.x[:3], atol=1e-6)
    assert f_ip == pytest.approx(ref.fun, rel=1e-8)


def test_same_optimum_with_active_collision_avoidance():
    lp = _obstacle_problem("constraint")
    ref = _condensed_optimum(lp)
    sh = shooting_problem(lp)
    res = ShootingLocalSolver(tol=1e-8, max_iter=200).solve(lp)
    assert res.success, res.message
    np.testing.assert_allclose(res.x[:3], ref.x[:3], atol=1e-6)
    assert lp.min_predicted_distance(res.x) == pytest.approx(0.3, abs=1e-6)  # active
    z_ip, _ = _ipopt(sh)
    np.testing.assert_allclose(sh.inputs(z_ip)[:3], ref.x[:3], atol=1e-6)


def test_penalty_form_reaches_a_local_minimum_of_the_condensed_problem():
    # the penalty problem is nonconvex: from the same inputs the condensed sqpkit solve ends in
    # a local minimum (J = 5.18) that the shooting form (sqpkit and IPOPT alike) passes by for a
    # better one (J = 4.216); that point is a minimum of the condensed problem too
    lp = _obstacle_problem("penalty")
    sh = shooting_problem(lp)
    res = ShootingLocalSolver(tol=1e-8, max_iter=200).solve(lp)
    assert res.success, res.message
    z_ip, f_ip = _ipopt(sh)
    np.testing.assert_allclose(sh.inputs(z_ip)[:3], res.x[:3], atol=1e-6)
    assert lp.cost.fun(res.x) == pytest.approx(f_ip, rel=1e-8)
    again = sqpkit.SQP(hessian="exact", tol=1e-8).solve(lp.problem, res.x)
    assert again.success and again.nit <= 2
    np.testing.assert_allclose(again.x, res.x, atol=1e-6)
    assert lp.cost.fun(res.x) < _condensed_optimum(lp).fun


def test_scenario_option_selects_the_formulation():
    cfg = dmpc.load_scenario("circle", duration=0.3, **{"noise.enabled": False,
                                                        "solver.hessian": "exact"})
    assert cfg.solver.formulation == "condensed"
    base = Simulation(cfg)
    base.run()
    sh_cfg = cfg.replace(**{"solver.formulation": "shooting"})
    sim = Simulation(sh_cfg)
    assert isinstance(sim.controllers[0].solver, ShootingLocalSolver)
    sim.run()
    for a, b in zip(base.controllers, sim.controllers):
        assert b.failures == 0
        np.testing.assert_allclose(b.plan, a.plan, atol=1e-4)
    with pytest.raises(ConfigError, match="solver.hessian='exact'"):
        cfg.replace(**{"solver.formulation": "shooting", "solver.hessian": "bfgs"})
    with pytest.raises(ConfigError, match="solver.formulation"):
        cfg.replace(**{"solver.formulation": "multiple"})


def test_patterns_built_once_per_horizon_and_matrices_equal_a_coo_build(monkeypatch):
    from dmpc import shooting

    built = []
    real = shooting.ShootingPatterns.__init__

    def counting(self, Np):
        built.append(Np)
        real(self, Np)

    monkeypatch.setattr(shooting.ShootingPatterns, "__init__", counting)
    lp = _obstacle_problem("constraint")
    solver = ShootingLocalSolver(tol=1e-8, max_iter=200)
    first = solver.solve(lp)
    second = solver.solve(lp, warm_start=first)
    assert first.success and second.success and built == [lp.horizon]  # not one per solve
    assert solver.patterns(lp.horizon) is solver.patterns(lp.horizon)
    from sqpkit.qp.registry import sparse_backends

    assert set(first.qp_solvers) <= set(sparse_backends())  # the sparse path
    # the precomputed layouts give the matrices a plain COO build gives
    sh = shooting_problem(lp, solver.patterns(lp.horizon))
    z = _point(sh, 3)
    J = sh.dynamics_jac(z)
    assert sp.isspmatrix_csr(J) and J.has_sorted_indices
    np.testing.assert_allclose(J.toarray(), approx_derivative(sh.dynamics, z, method="3-point"),
                               atol=1e-7)
    v = np.random.default_rng(4).standard_normal(sh.m_dyn)
    Hd = sh.dynamics_hess(z, v)
    assert sp.isspmatrix_csc(Hd)
    np.testing.assert_allclose(Hd.toarray(), approx_derivative(
        lambda y: sh.dynamics_jac(y).T @ v, z, method="3-point"), atol=1e-6)
    H = sh.hess(z)
    np.testing.assert_allclose(H.toarray(), approx_derivative(sh.grad, z, method="3-point"),
                               rtol=1e-5, atol=1e-6)
    with pytest.raises(ValueError, match="must not repeat"):
        shooting._Layout(np.array([0, 0]), np.array([1, 1]), (2, 2), "csr")


@pytest.mark.parametrize("collision", ["constraint", "penalty"])
def test_lagrangian_blocks_are_the_sum_of_the_sparse_hessians_on_one_pattern(collision):
    lp = _obstacle_problem(collision)
    sh = shooting_problem(lp)
    rng = np.random.default_rng(5)
    z = _point(sh, 5)
    z[sh.ix[:, :2]] = np.array([0.5, 0.02]) + 0.05 * rng.standard_normal((sh.Np, 2))  # near it
    lam = rng.standard_normal(sh.m_dyn + sh.m_col)
    ref = sh.hess(z) - sh.dynamics_hess(z, lam[:sh.m_dyn])
    if sh.m_col:
        ref = ref - sh.collision_hess(z, lam[sh.m_dyn:])
    H = sh.block_matrix(sh.lagrangian_blocks(z, lam))
    np.testing.assert_allclose(H.toarray(), ref.toarray(), atol=1e-12)
    H0 = sh.block_matrix(sh.lagrangian_blocks(sh.x0, np.zeros_like(lam)))  # zeros kept
    assert np.array_equal(H0.indptr, H.indptr) and np.array_equal(H0.indices, H.indices)
    np.testing.assert_allclose(sh.rows_hess(z, lam).toarray(),
                               (sh.dynamics_hess(z, lam[:sh.m_dyn]) + (
                                   sh.collision_hess(z, lam[sh.m_dyn:]) if sh.m_col else 0)
                                ).toarray(), atol=0)


def test_block_convexification_is_sqpkit_convexify_of_the_whole_matrix():
    from dmpc.shooting import convexify_blocks
    from sqpkit.hessian import convexify

    lp = _obstacle_problem("constraint")
    sh = shooting_problem(lp)
    z = _point(sh, 6)
    lam = np.zeros(sh.m_dyn + sh.m_col)
    Hb = sh.lagrangian_blocks(z, lam)
    same, modified = convexify_blocks(Hb)
    assert not modified  # positive definite: unchanged
    np.testing.assert_array_equal(sh.block_matrix(same).toarray(), sh.block_matrix(Hb).toarray())
    lam = 50.0 * np.random.default_rng(6).standard_normal(lam.size)  # indefinite
    Hb = sh.lagrangian_blocks(z, lam)
    dense = sh.block_matrix(Hb).toarray()
    assert np.linalg.eigvalsh(dense).min() < 0
    C, modified = convexify_blocks(Hb)
    assert modified
    np.testing.assert_allclose(sh.block_matrix(C, full=True).toarray(), convexify(dense),
                               atol=1e-9)


def test_shooting_solver_hessian_and_shifted_warm_start():
    from dmpc.shooting import shifted_warm_start

    lp = _obstacle_problem("constraint")
    solver = ShootingLocalSolver(tol=1e-8, max_iter=200)
    first = solver.solve(lp)
    assert first.success and first.raw.nhev > 0 and first.shooting.m_col > 0
    # the same optimum as sqpkit's own exact sparse Hessian (no ShootingHessian)
    ref = ShootingLocalSolver(tol=1e-8, max_iter=200, options={"hessian": "exact"}).solve(lp)
    np.testing.assert_allclose(first.x, ref.x, atol=1e-6)
    assert first.fun == pytest.approx(ref.fun, rel=1e-9)
    sh, old = shooting_problem(lp), first.shooting
    w = shifted_warm_start(sh, first)
    lam = first.raw.state.lam
    np.testing.assert_array_equal(w.lam[:sh.m_dyn - 3], lam[3:old.m_dyn])
    np.testing.assert_array_equal(w.lam[sh.m_dyn - 3:sh.m_dyn], lam[old.m_dyn - 3:old.m_dyn])
    steps = list(old.col_steps)
    for i, s in enumerate(sh.col_steps):  # row (robot, s) takes the old row (robot, s + 1)
        expect = lam[old.m_dyn + steps.index(s + 1)] if s + 1 in steps else 0.0
        assert w.lam[sh.m_dyn + i] == expect
    np.testing.assert_array_equal(w.z[:-6], first.raw.state.z[6:])
    assert shifted_warm_start(sh, None) is None
    second = solver.solve(lp, warm_start=first)
    assert second.success
