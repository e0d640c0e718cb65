"""The COPS 3.0 large-scale set (sqpkit.testing.cops): formulation, sparse exact derivatives,
reference values, and solves at small mesh sizes."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import minimize
from scipy.optimize._numdiff import approx_derivative

import sqpkit
from sqpkit.testing import cops

casadi = pytest.importorskip("casadi")

SMALL = {"chain": 8, "robot": 6, "steering": 6, "rocket": 6, "glider": 6, "catmix": 3, "torsion": 4,
         "bearing": 4, "minsurf": 4}


def _point(p: cops.LargeProblem, seed: int) -> np.ndarray:
    """A random point near x0, inside the bounds (and away from singular spots)."""
    rng = np.random.default_rng(np.random.SeedSequence([seed, len(p.name), p.size]))
    x = np.array(p.x0) + 0.05 * rng.standard_normal(p.n)
    lo = np.where(np.isfinite(p.lb), p.lb + 1e-3, -np.inf)
    hi = np.where(np.isfinite(p.ub), p.ub - 1e-3, np.inf)
    return np.clip(x, lo, np.maximum(lo, hi))


def _ipopt(p: cops.LargeProblem) -> tuple[float, np.ndarray, str]:
    nlp, args = p.casadi_nlp()
    solver = casadi.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                               "ipopt.tol": 1e-10, "ipopt.sb": "yes"})
    res = solver(**args)
    return float(res["f"]), np.array(res["x"]).ravel(), solver.stats()["return_status"]


@pytest.mark.parametrize("name", cops.names())
def test_values_match_casadi_graph(name):
    p = cops.build(name, SMALL[name])
    nlp, _ = p.casadi_nlp()
    F = casadi.Function("F", [nlp["x"]], [nlp["f"], nlp["g"]])
    x = _point(p, 1)
    f, g = F(x)
    assert p.fun(x) == pytest.approx(float(f), rel=1e-12, abs=1e-14)
    np.testing.assert_allclose(p.cons(x), np.array(g).ravel(), rtol=1e-12, atol=1e-12)
    assert p.cons(x).shape == (p.m,) and p.x0.shape == (p.n,)


@pytest.mark.parametrize("name", cops.names())
def test_sparse_derivatives_against_finite_differences(name):
    p = cops.build(name, SMALL[name])
    x = _point(p, 2)
    g = p.grad(x)
    np.testing.assert_allclose(g, approx_derivative(p.fun, x, method="3-point"),
                               rtol=1e-6, atol=1e-7)
    H = p.hess(x)
    assert sp.isspmatrix_csc(H) and H.shape == (p.n, p.n)
    Hfd = approx_derivative(p.grad, x, method="3-point")
    np.testing.assert_allclose(H.toarray(), Hfd, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(H.toarray(), H.toarray().T, atol=1e-12)
    if p.m == 0:
        return
    J = p.jac(x)
    assert sp.isspmatrix_csr(J) and J.shape == (p.m, p.n)
    # finite differences with the Jacobian's pattern (column grouping) give the same matrix
    Jfd = approx_derivative(p.cons, x, method="3-point", sparsity=p.jac_sparsity)
    # (rocket's exp(-500 h) drag makes central differences good to ~1e-6 relative only)
    np.testing.assert_allclose(J.toarray(), sp.csr_matrix(Jfd).toarray(), rtol=1e-5, atol=1e-7)
    v = np.random.default_rng(3).standard_normal(p.m)
    Hc = p.cons_hess(x, v)
    assert sp.isspmatrix_csc(Hc)
    Hcfd = approx_derivative(lambda y: p.jac(y).T @ v, x, method="3-point")
    np.testing.assert_allclose(Hc.toarray(), Hcfd, rtol=1e-5, atol=1e-6)
    L = p.lagrangian_hess(x, v)
    np.testing.assert_allclose(L.toarray(), H.toarray() + Hc.toarray(), atol=1e-12)
    # the declared patterns cover every nonzero
    assert np.all(p.jac_sparsity.toarray()[J.toarray() != 0] == 1)
    assert np.all(p.hess_sparsity.toarray()[L.toarray() != 0] == 1)


def test_derivatives_stay_sparse_at_scale():
    p = cops.build("steering", 2000)  # n = 10 006
    x = np.array(p.x0)
    J, H = p.jac(x), p.lagrangian_hess(x, np.ones(p.m))
    assert J.nnz <= 5 * p.n and H.nnz <= 2 * p.n
    assert p.nnz()["jac"] == J.nnz


def test_bad_arguments_name_the_fix():
    with pytest.raises(KeyError, match="choose from"):
        cops.build("chian", 10)
    with pytest.raises(ValueError, match="size must be an integer"):
        cops.build("chain", 1)
    with pytest.raises(ValueError, match="no reference value"):
        cops.build("chain", 10).matches_reference(5.0)


def _known_failures(table: dict[str, str]) -> list:
    """Every COPS problem, those of ``table`` as strict xfails with its reason (each still
    runs: a fix shows as an XPASS failure)."""
    return [pytest.param(n, marks=pytest.mark.xfail(strict=True, reason=table[n]))
            if n in table else n for n in cops.names()]


REF_XFAIL = {
    "robot": "IPOPT at tol 1e-10 gives 9.1413955 at nh = 200, the report 9.14138 (1.7e-6 rel)",
}


@pytest.mark.parametrize("name", _known_failures(REF_XFAIL))
def test_ipopt_reaches_the_report_value(name):
    (size, _), = cops.REFERENCE[name].items()
    p = cops.build(name, size)
    f, x, status = _ipopt(p)
    assert status == "Solve_Succeeded"
    assert p.violation(x) < 1e-7
    assert p.matches_reference(f), (f, p.f_ref)


def test_reference_matching_is_by_the_reported_digits():
    p = cops.build("rocket", 400)  # report: -1.01283 (truncated)
    assert p.matches_reference(-1.0128366) and p.matches_reference(-1.01283)
    assert not p.matches_reference(-1.01282999) and not p.matches_reference(-1.012841)


SQPKIT_XFAIL = {
    "chain": "dense sqpkit (exact Hessian) ends MAX_ITER on chain, nh = 8 (at 300 iterations too)",
    "catmix": "dense sqpkit (exact Hessian) ends MAX_ITER on catmix, nh = 3 (at 300 too)",
    "glider": "dense sqpkit (exact Hessian) ends MAX_ITER on glider, nh = 6 (at 300 too)",
}


@pytest.mark.parametrize("name", _known_failures(SQPKIT_XFAIL))
def test_sqpkit_matches_ipopt_at_tiny_sizes(name):
    p = cops.build(name, SMALL[name])
    f_ip, _, status = _ipopt(p)
    assert status == "Solve_Succeeded"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # minsurf's x0 is outside its bounds
        max_iter = 60 if name in SQPKIT_XFAIL else 300  # (known failures: keep them cheap)
        res = sqpkit.SQP(hessian="exact", max_iter=max_iter).solve(p.sqpkit_problem(),
                                                                   np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    assert p.violation(res.x) < 1e-6
    assert res.fun == pytest.approx(f_ip, rel=1e-6)


@pytest.mark.parametrize("name", ["steering", "torsion"])
def test_trust_constr_with_sparse_derivatives(name):
    p = cops.build(name, SMALL[name])
    f_ip, _, _ = _ipopt(p)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        res = minimize(method="trust-constr", options={"gtol": 1e-10, "xtol": 1e-12,
                                                       "maxiter": 3000}, **p.scipy_kwargs())
    assert res.success
    # (the test is of the sparse-derivative interface, not of trust-constr's accuracy: on torsion
    # it stops on xtol 1.1e-6 above IPOPT's value on an AMD EPYC, within 1e-6 on an Intel Xeon)
    assert res.fun == pytest.approx(f_ip, rel=1e-5)


# ---------------------------------------------------------------------- scalable OCPs
def test_double_integrator_reference_is_exact_and_converges_to_12():
    from sqpkit.testing import ocp

    vals = [ocp.dint(nh).f_ref for nh in (10, 20, 40)]
    errs = np.abs(np.array(vals) - 12.0)
    assert np.all(errs[1:] < errs[:-1] / 3.5)  # second order in h
    p = ocp.dint(20)
    f, x, status = _ipopt(p)
    assert status == "Solve_Succeeded" and f == pytest.approx(p.f_ref, rel=1e-10)
    res = sqpkit.SQP(hessian="exact").solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.success and res.fun == pytest.approx(p.f_ref, rel=1e-8)


@pytest.mark.parametrize("name", ["dint", "cartpole"])
def test_ocp_derivatives_against_finite_differences(name):
    from sqpkit.testing import ocp

    p = ocp.build(name, 6)
    x = _point(p, 4)
    np.testing.assert_allclose(p.grad(x), approx_derivative(p.fun, x, method="3-point"),
                               rtol=1e-6, atol=1e-7)
    J = p.jac(x)
    Jfd = approx_derivative(p.cons, x, method="3-point", sparsity=p.jac_sparsity)
    np.testing.assert_allclose(J.toarray(), sp.csr_matrix(Jfd).toarray(), rtol=1e-6, atol=1e-7)
    v = np.random.default_rng(5).standard_normal(p.m)
    np.testing.assert_allclose(p.lagrangian_hess(x, v).toarray(),
                               approx_derivative(lambda y: p.grad(y) + p.jac(y).T @ v, x,
                                                 method="3-point"), rtol=1e-5, atol=1e-6)


@pytest.mark.xfail(strict=True, reason="dense sqpkit ends MAX_ITER on the cart-pole, nh = 20 "
                   "(with 300 iterations it reaches IPOPT's value to 1e-10, still MAX_ITER)")
def test_sqpkit_solves_the_cartpole_swing_up():
    from sqpkit.testing import ocp

    p = ocp.cartpole(20)
    f_ip, _, status = _ipopt(p)
    assert status == "Solve_Succeeded"
    res = sqpkit.SQP(hessian="exact", max_iter=60).solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    assert res.fun == pytest.approx(f_ip, rel=1e-8)


# ------------------------------------------------------------- the sparse path (exact Hessian)
SPARSE_SIZES = {"chain": 20, "robot": 20, "steering": 20, "rocket": 6, "glider": 6, "catmix": 3,
                "torsion": 6, "bearing": 6, "minsurf": 6}
SPARSE_XFAIL = {
    "glider": "sparse sqpkit ends SMALL_STEP / MAX_ITER on glider (IPOPT needs 458 "
              "iterations at nh = 50): it leaves the first QPs' elastic mode feasible but "
              "stalls with a penalty ~1e7 far from the optimum (-212 against -1287 at nh = 50)",
    "catmix": "sparse sqpkit ends SMALL_STEP / MAX_ITER on catmix: the bilinear Hessian needs a "
              "shift at every iteration and the steps stay short",
}


@pytest.mark.parametrize("name", _known_failures(SPARSE_XFAIL))
def test_sparse_path_solves_to_ipopts_value_with_kkt_residuals(name):
    p = cops.build(name, SPARSE_SIZES[name])
    f_ip, _, status = _ipopt(p)
    assert status == "Solve_Succeeded"
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # minsurf's x0 is outside its bounds
        res = sqpkit.SQP(hessian=sqpkit.Exact(correction="inertia"), sparse=True,
                         max_iter=40 if name in SPARSE_XFAIL else 200).solve(
            p.sqpkit_problem(), np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    assert res.fun == pytest.approx(f_ip, rel=1e-6)
    # the KKT conditions, recomputed from the problem's own derivatives at the answer
    x, lam, z = res.x, np.concatenate([np.zeros(0), *res.multipliers]), res.bound_multipliers
    g = p.grad(x)
    resid = g - (p.jac(x).T @ lam if p.m else 0.0) - z
    assert np.max(np.abs(resid)) <= 1e-6 * max(1.0, np.max(np.abs(g)))
    assert p.violation(x) <= 1e-8
    assert np.all(x >= p.lb - 1e-12) and np.all(x <= p.ub + 1e-12)
