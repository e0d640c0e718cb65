"""The sparse path's QP chain: equality-only QPs by one KKT factorisation, infeasibility
certificates, Clarabel's AlmostSolved answers, and the second-order correction's QP."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import sqpkit
from sqpkit.qp.base import QPData, acceptable
from sqpkit.qp.kkt_ import EqualityKKT, equality_only
from sqpkit.qp.registry import available_backends
from sqpkit.qp.subproblem import QPSubproblemSolver

INF = np.inf


def _equality_qp(n: int = 30, m: int = 12, seed: int = 0) -> QPData:
    rng = np.random.default_rng(seed)
    M = sp.random(n, n, density=0.1, random_state=rng)
    P = sp.csc_matrix(M @ M.T + sp.identity(n))
    C = sp.csr_matrix(sp.random(m, n, density=0.3, random_state=rng) + sp.eye(m, n))
    b = rng.standard_normal(m)
    return QPData(P, rng.standard_normal(n), C, b, b.copy(), np.full(n, -INF), np.full(n, INF))


def _reference(qp: QPData) -> tuple[np.ndarray, np.ndarray]:
    """The KKT solution by a dense solve: ``P x + q = C^T lam``, ``C x = b``."""
    n, m = qp.n, qp.m
    P, C = qp.P.toarray(), qp.C.toarray()
    K = np.block([[P, -C.T], [C, np.zeros((m, m))]])
    sol = np.linalg.solve(K, np.concatenate((-qp.q, qp.l)))
    return sol[:n], sol[n:]


def test_equality_qp_is_solved_by_one_factorisation_in_sqpkits_convention():
    qp = _equality_qp()
    assert equality_only(qp)
    ans = EqualityKKT().solve(qp)
    x, lam = _reference(qp)
    assert ans.found
    np.testing.assert_allclose(ans.x, x, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(ans.lam, lam, rtol=1e-10, atol=1e-12)
    assert acceptable(qp, ans, 1e-9)
    assert ans.dual_residual < 1e-10 and ans.primal_residual < 1e-10


def test_unconstrained_sparse_qp_is_one_solve():
    n = 50
    P = sp.diags(np.arange(1.0, n + 1), format="csc")
    q = np.ones(n)
    qp = QPData(P, q, sp.csr_matrix((0, n)), np.zeros(0), np.zeros(0), np.full(n, -INF),
                np.full(n, INF))
    ans = EqualityKKT().solve(qp)
    assert ans.found
    np.testing.assert_allclose(ans.x, -1.0 / np.arange(1.0, n + 1), rtol=1e-12)


@pytest.mark.parametrize("what", ["inequality", "bound", "dense"])
def test_qps_with_inequalities_bounds_or_dense_data_are_not_its(what):
    qp = _equality_qp()
    lo, up = qp.lo.copy(), qp.up.copy()
    P, C = qp.P, qp.C
    if what == "inequality":
        lo[qp.n] = -INF
    elif what == "bound":
        up[0] = 1.0
    else:
        P, C = P.toarray(), C.toarray()
    other = QPData.stacked(P, qp.q, C, lo, up)
    assert not equality_only(other)
    assert not EqualityKKT().solve(other).found


def test_singular_kkt_matrix_is_not_found_and_does_not_raise():
    qp = _equality_qp()
    C = sp.vstack([qp.C, qp.C[:1]], format="csr")  # a repeated row: the KKT matrix is singular
    b = np.concatenate((qp.l, qp.l[:1]))
    singular = QPData(qp.P, qp.q, C, b, b.copy(), qp.lb, qp.ub)
    ans = EqualityKKT().solve(singular)
    assert not ans.found or not acceptable(singular, ans, 1e-9)


def test_sparse_chain_tries_the_kkt_solve_first_and_only_on_equality_qps():
    qp = _equality_qp()
    sub = QPSubproblemSolver("clarabel", sparse=True)
    res = sub.solve(qp.P, qp.q, qp.C, qp.lo, qp.up, rho=1.0)
    assert res.ok and res.backend == "kkt" and res.attempts == ["kkt: ok"]
    lo = qp.lo.copy()
    lo[qp.n] -= 1.0  # one inequality row
    res = sub.solve(qp.P, qp.q, qp.C, lo, qp.up, rho=1.0)
    assert res.ok and res.backend == "clarabel"
    dense = QPSubproblemSolver("clarabel", sparse=False)
    res = dense.solve(qp.P.toarray(), qp.q, qp.C.toarray(), qp.lo, qp.up, rho=1.0)
    assert res.ok and res.backend == "clarabel"


def _infeasible_qp() -> tuple:
    """x0 + x1 >= 2 and x0 + x1 <= 1: no feasible point."""
    n = 2
    P = sp.identity(n, format="csc")
    C = sp.csr_matrix(np.array([[1.0, 1.0], [1.0, 1.0]]))
    lo = np.array([-INF, -INF, 2.0, -INF])
    up = np.array([INF, INF, INF, 1.0])
    return P, np.zeros(n), C, lo, up


@pytest.mark.skipif("clarabel" not in available_backends(), reason="clarabel not installed")
def test_an_infeasibility_certificate_goes_straight_to_the_elastic_qp():
    sub = QPSubproblemSolver("clarabel", sparse=True)
    res = sub.solve(*_infeasible_qp(), rho=10.0)
    assert res.ok and res.elastic
    # the certificate ends the plain attempts: no other backend is asked for the plain QP
    assert res.attempts[0] == "clarabel: infeasible (certificate)"
    assert all("elastic" in a for a in res.attempts[1:])
    assert res.lin_violation == pytest.approx(1.0, rel=1e-6)


@pytest.mark.skipif("clarabel" not in available_backends(), reason="clarabel not installed")
def test_the_correction_qp_asks_the_primary_backend_alone_on_the_sparse_path():
    sub = QPSubproblemSolver("clarabel", fallback=["piqp", "osqp"], sparse=True)
    res = sub.solve(*_infeasible_qp(), rho=10.0, correction=True)
    assert not res.ok and len(res.attempts) == 1 and res.attempts[0].startswith("clarabel")
    P, q, C, lo, up = _infeasible_qp()
    dense = QPSubproblemSolver("clarabel", fallback=["piqp", "osqp"], sparse=False)
    res = dense.solve(P.toarray(), q, C.toarray(), lo, up, rho=10.0, correction=True)
    assert len(res.attempts) > 1  # the dense path's usual chain (unchanged)


def test_chain_problem_through_the_kkt_solve_reaches_ipopts_value():
    """An equality-constrained NLP (the COPS hanging chain, small mesh): the sparse path's QPs are
    all equality-only, solved by the KKT factorisation, to IPOPT's optimum (tol 1e-10)."""
    casadi = pytest.importorskip("casadi")
    from sqpkit.testing import cops

    p = cops.build("chain", 25)
    nlp, args = p.casadi_nlp()
    ipopt = casadi.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                              "ipopt.tol": 1e-10, "ipopt.sb": "yes"})
    f_ipopt = float(ipopt(**args)["f"])
    res = sqpkit.SQP(hessian=sqpkit.Exact(correction="inertia"), sparse=True).solve(
        p.sqpkit_problem(), np.array(p.x0))
    assert res.status is sqpkit.Status.SUCCESS
    assert set(res.qp_solvers) == {"kkt"}
    assert abs(res.fun - f_ipopt) <= 1e-7 * abs(f_ipopt)
    assert p.violation(res.x) <= 1e-8
