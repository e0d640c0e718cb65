"""sqpkit.testing.cutest (middle-size CUTEst problems written from their formulations) and the
bench study that runs them (``python -m bench study midsize``)."""

import json

import numpy as np
import pytest
from scipy.optimize._numdiff import approx_derivative

import sqpkit
from sqpkit.testing import cutest

NAMES = cutest.names()


def _small(name):
    builder, _, small = cutest.PROBLEMS[name]
    return builder(small)


def _point(p, seed=0):
    rng = np.random.default_rng(seed)
    return np.asarray(p.x0) + 0.1 * rng.standard_normal(p.n)


def _rel(a, b):
    return np.abs(a - b).max() / max(1.0, np.abs(b).max())


@pytest.mark.parametrize("name", NAMES)
def test_analytic_derivatives_match_finite_differences(name):
    p = _small(name)
    x = _point(p)
    assert _rel(p.grad(x), approx_derivative(p.fun, x, method="3-point")) < 1e-7
    H = p.hess(x)
    assert H.format == "csc"
    H = H.toarray()
    np.testing.assert_allclose(H, H.T, rtol=1e-14, atol=1e-14)
    assert _rel(H, approx_derivative(p.grad, x, method="3-point")) < 1e-7
    if p.m:
        J = p.jac(x)
        assert J.format == "csr" and J.shape == (p.m, p.n)
        assert _rel(J.toarray(), approx_derivative(p.cons, x, method="3-point")) < 1e-7
        v = np.random.default_rng(1).standard_normal(p.m)
        C = p.cons_hess(x, v).toarray()
        np.testing.assert_allclose(C, C.T, atol=1e-14)
        Cfd = approx_derivative(lambda y: p.jac(y).T @ v, x, method="3-point")
        assert _rel(C, Cfd) < 1e-7


@pytest.mark.parametrize("name", NAMES)
def test_casadi_form_is_the_same_formulation(name):
    ca = pytest.importorskip("casadi")
    p = _small(name)
    x = _point(p, 2)
    nlp, args = p.casadi_nlp()
    F = ca.Function("F", [nlp["x"]], [nlp["f"], nlp["g"], ca.gradient(nlp["f"], nlp["x"])])
    f, g, df = F(x)
    assert float(f) == pytest.approx(p.fun(x), rel=1e-12, abs=1e-12)
    np.testing.assert_allclose(np.array(g).ravel(), p.cons(x), rtol=1e-12, atol=1e-12)
    np.testing.assert_allclose(np.array(df).ravel(), p.grad(x), rtol=1e-10, atol=1e-10)
    np.testing.assert_array_equal(args["x0"], p.x0)


def test_bench_sizes_are_middle_sizes_and_a_mix_of_kinds():
    kinds = {}
    for name in NAMES:
        p = cutest.build(name)
        assert 100 < p.n <= 2000, (name, p.n)
        kinds.setdefault(p.kind, []).append(name)
    assert len(NAMES) >= 25
    assert {k: len(v) >= 5 for k, v in kinds.items()} == {"unconstrained": True,
                                                          "bounds": True, "constrained": True}


def test_known_values_are_attained_where_they_are_closed_form():
    # the points the reference values are stated at
    assert cutest.build("GENROSE", 20).fun(np.ones(20)) == 1.0
    p = cutest.build("LUKVLE1", 20)
    assert p.fun(np.ones(20)) == 0.0 and np.abs(p.cons(np.ones(20))).max() < 1e-14
    p = cutest.build("CVXBQP1", 30)
    assert p.fun(np.full(30, 0.1)) == pytest.approx(p.f_ref, rel=1e-14)
    assert np.all(p.grad(np.full(30, 0.1)) > 0)  # so x = lb is the (convex) minimiser
    x = np.ones(16)
    x[-1] = 0.0
    assert cutest.build("ARWHEAD", 16).fun(x) == 0.0
    p = cutest.build("POWELL20", 12)  # all constraints active at the optimum: a line
    r = sqpkit.minimize(**p.scipy_kwargs())
    assert r.success and r.fun == pytest.approx(p.f_ref, rel=1e-12) and r.maxcv < 1e-9
    with pytest.raises(KeyError, match="unknown problem"):
        cutest.build("ARWHEED")


def _kkt(p, r):
    lam = r.multipliers[0] if p.m else np.zeros(0)
    J = p.jac(r.x).toarray() if p.m else np.zeros((0, p.n))
    return sqpkit.kkt_residuals(p.grad(r.x), J, p.cons(r.x), np.array(p.cl), np.array(p.cu),
                                r.x, np.array(p.lb), np.array(p.ub), lam,
                                np.nan_to_num(r.bound_multipliers))


@pytest.mark.parametrize("name,size,exact", [
    ("GENROSE", 12, True), ("CVXBQP1", 12, False), ("HAGER1", 10, True),
    ("HAGER1", 10, False), ("TRIDIA", 12, True), ("BROYDN3D", 12, False),
    ("DTOC3", 10, True), ("DTOC3", 50, False)])
def test_sqpkit_solves_to_the_known_value_with_small_kkt_residuals(name, size, exact):
    p = cutest.PROBLEMS[name][0](size)
    r = sqpkit.minimize(**p.scipy_kwargs(hess=exact))
    assert r.success, r.status
    if p.f_ref is not None:
        assert abs(r.fun - p.f_ref) <= 1e-6 * max(1.0, abs(p.f_ref))
    k = _kkt(p, r)
    assert k.scaled_stationarity <= 1e-5 and k.feasibility <= 1e-7
    assert k.scaled_complementarity <= 1e-5


#: CATENARY at N = 10 (n = 33): a tight IPOPT solve (tol 1e-12, bound_relax_factor 0; the
#: bench's reference run, ``bench.study_midsize.worker`` with peer 'ref'), 23 iterations.
CATENARY10_IPOPT = -3.015325774312351


@pytest.mark.parametrize("N,sparse", [(10, False), (10, True), (100, False)])
def test_catenary_from_a_zero_hessian_reaches_ipopts_value(N, sparse):
    # linear objective and zero first multipliers: the Hessian of the Lagrangian is zero at
    # x0 and the first LP step 1e10 long; the line search fails along it and the zero
    # Hessian's shift (sqpkit.hessian.ZERO_SHIFT_FIRST) is raised. Before: LINESEARCH_FAILED
    # after 1 iteration (N = 100, n = 303: the bench size).
    p = cutest.PROBLEMS["CATENARY"][0](N)
    r = sqpkit.minimize(**p.scipy_kwargs(hess=True), options={"sparse": sparse})
    assert r.status is sqpkit.Status.SUCCESS, r.status
    if N == 10:
        assert abs(r.fun - CATENARY10_IPOPT) <= 1e-6 * abs(CATENARY10_IPOPT)
    else:  # (the bench's reference value at N = 100, bench/results/midsize.md)
        assert r.fun == pytest.approx(-30.2677814055, rel=1e-9)
    k = _kkt(p, r)
    assert k.scaled_stationarity <= 1e-6 and k.feasibility <= 1e-8
    assert k.scaled_complementarity <= 1e-6


@pytest.mark.parametrize("n", [12, 500])
def test_bdexp_takes_newton_steps_to_its_optimum_zero(n):
    # f >= 0 on x >= 0, and f(0) = 0: the optimum is 0. Near it the Hessian is positive
    # semidefinite and singular, of scale 1e-4; the sparse path's shift was 1e-3 absolute,
    # which cut the steps to a tenth: MAX_ITER 200 at f = 2e-5 (n = 500, tol 1e-8), 134
    # iterations at the default tol. With the shift relative to the Hessian: 17 and 12.
    p = cutest.build("BDEXP", n)
    r = sqpkit.minimize(**p.scipy_kwargs(hess=True), options={"sparse": True, "tol": 1e-8})
    assert r.status is sqpkit.Status.SUCCESS, r.status
    assert 0.0 <= r.fun <= 1e-6 and r.nit <= 25
    assert _kkt(p, r).scaled_stationarity <= 1e-8
    r = sqpkit.minimize(**p.scipy_kwargs(hess=True), options={"sparse": True})
    assert r.status is sqpkit.Status.SUCCESS and r.nit <= 20


@pytest.mark.parametrize("name", ["GENROSE", "TRIDIA", "BDQRTIC"])
def test_limited_memory_path_solves_with_its_budgets(name):
    # the bench sizes (n = 200-500): L-BFGS with the path's defaults, max_iter 3000 (GENROSE
    # needs ~500 iterations) and stall_iter 30 (with 3, TRIDIA and BDQRTIC stopped SMALL_STEP)
    p = cutest.build(name)
    r = sqpkit.minimize(**p.scipy_kwargs(hess=False))
    assert r.status is sqpkit.Status.SUCCESS and set(r.qp_solvers) == {"lbfgs-box"}
    if p.f_ref is not None:
        assert abs(r.fun - p.f_ref) <= 1e-6 * max(1.0, abs(p.f_ref))
    assert _kkt(p, r).scaled_stationarity <= 1e-6


def test_dtoc3_reference_is_its_qp_optimum_and_agrees_with_the_sif_value_at_n10():
    p = cutest.build("DTOC3", 10)
    assert p.f_ref == pytest.approx(224.590381002, rel=1e-8)  # SIF SOLUTION(10)
    r = sqpkit.minimize(**p.scipy_kwargs())
    assert r.fun == pytest.approx(p.f_ref, rel=1e-9)


def test_lukvle1_standard_start_reaches_the_local_kkt_point():
    # nonconvex: from x0 both sqpkit and IPOPT stop at f = 6.2324586, not the global 0
    p = cutest.build("LUKVLE1", 12)
    r = sqpkit.minimize(**p.scipy_kwargs())
    assert r.success and r.fun == pytest.approx(6.2324586324, rel=1e-8)
    k = _kkt(p, r)
    assert k.scaled_stationarity <= 1e-5 and k.feasibility <= 1e-8


def test_quick_study_runs_every_peer_and_counts_solves(tmp_path):
    pytest.importorskip("casadi")
    from bench import study as shared
    from bench import study_midsize

    assert shared.STUDIES["midsize"] == "bench.study_midsize"
    out = tmp_path / "midsize.md"
    assert study_midsize.main(["--quick", "--out", str(out)]) == 0
    data = json.loads(out.with_suffix(".json").read_text())
    md = out.read_text()
    assert set(data["refs"]) == set(study_midsize.QUICK)
    peers = {r["peer"] for r in data["runs"]}
    assert peers == set(study_midsize.PEERS)
    for r in data["runs"]:
        assert r["nit"] >= 1 and r["time"] > 0 and r["maxcv"] >= 0, r
        ref = data["refs"][r["name"]]["value"]
        assert r["solved"] == study_midsize.solved(r, ref)
    ip = [r for r in data["runs"] if r["peer"] == "ipopt"]
    assert all(r["solved"] for r in ip)
    assert "**Summary:** sqpkit-exact" in md and "## Reference values" in md


def test_solved_definition():
    from bench.study_midsize import rel_err, solved

    ok = {"success": True, "fun": 1.0 + 5e-7, "maxcv": 1e-7}
    assert solved(ok, 1.0)
    assert not solved({**ok, "success": False}, 1.0)
    assert not solved({**ok, "maxcv": 1e-5}, 1.0)
    assert not solved({**ok, "fun": 1.0 + 2e-6}, 1.0)
    assert rel_err(3e-7, 0.0) == pytest.approx(3e-7)  # absolute near zero
    assert not solved(ok, None)
