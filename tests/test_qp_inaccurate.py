"""A backend that stops at reduced accuracy (Clarabel's ``AlmostSolved``) on the sparse path:
its answer goes to sqpkit's check instead of counting as no solution; dense QPs keep the strict
reading. The QP is one like the partitioned-BFGS subproblems of CUTEst's CVXQP3, where Clarabel
stalls at a dual residual of 5e-10, above its 1e-10."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from sqpkit.qp.base import QPData, acceptable
from sqpkit.qp.qpsolvers_ import QpsolversBackend
from sqpkit.qp.subproblem import QPSubproblemSolver

pytest.importorskip("clarabel")


def _stiff_qp(seed: int, sparse: bool = True) -> QPData:
    """A QP like the partitioned-BFGS subproblems of CUTEst's CVXQP3: 20 variables with a
    curvature of 1e13 held at a lower bound of -2e-13 (their step is at rounding level) and
    pushed against it, 80 coupled ones under 40 equality rows."""
    rng = np.random.default_rng(seed)
    n, m, k = 100, 40, 20
    M = sp.random(n - k, n - k, density=0.05, random_state=seed)
    P = sp.block_diag([sp.diags(np.full(n - k, 400.0)) + (M @ M.T) * 1000,
                       sp.diags(np.full(k, 1e13))]).tocsc()
    q = rng.normal(size=n) * 1e3
    q[-k:] = np.abs(q[-k:]) + 100.0
    A = sp.hstack([sp.random(m, n - k, density=0.2, random_state=seed + 1),
                   sp.csr_matrix((m, k))]).tocsr()
    b = A @ np.full(n, 0.5)
    lb = np.full(n, -1.0)
    lb[-k:] = -2e-13
    if not sparse:
        P, A = P.toarray(), A.toarray()
    return QPData(P=P, q=q, C=A, l=b, u=b.copy(), lb=lb, ub=np.full(n, 10.0))


def _status(qp: QPData) -> str:
    import qpsolvers

    eq = qp.l == qp.u
    prob = qpsolvers.Problem(sp.csc_matrix(qp.P), qp.q, None, None, sp.csc_matrix(qp.C[eq]),
                             qp.l[eq], qp.lb, qp.ub)
    with pytest.warns(UserWarning):
        sol = qpsolvers.solve_problem(prob, solver="clarabel",
                                      **QpsolversBackend("clarabel").options)
    return str(sol.extras["status"])


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_almost_solved_answer_passes_the_check_on_the_sparse_path(seed):
    qp = _stiff_qp(seed)
    assert _status(qp) == "AlmostSolved"  # (Clarabel stalls short of its 1e-10 tolerances)
    ans = QpsolversBackend("clarabel").solve(qp)
    assert ans.found and acceptable(qp, ans, 1e-6)
    C = qp.C
    assert np.abs(C @ ans.x - qp.l).max() <= 1e-12
    assert np.all(ans.x >= qp.lb - 1e-12) and np.all(ans.x <= qp.ub + 1e-12)
    # KKT: P x + q = C^T lam + z, z >= 0 only where x is at its lower bound
    r = qp.P @ ans.x + qp.q - C.T @ ans.lam - ans.z
    assert np.abs(r).max() <= 1e-6 * max(1.0, np.abs(qp.q).max())
    # and the subproblem solver of the sparse path takes it from its first backend
    res = QPSubproblemSolver("clarabel", None, sparse=True).solve(
        qp.P, qp.q, qp.C, np.concatenate([qp.lb, qp.l]), np.concatenate([qp.ub, qp.u]),
        rho=1.0)
    assert res.ok and res.backend == "clarabel" and res.attempts == ["clarabel: ok"]


def test_dense_qp_keeps_the_strict_reading():
    qp = _stiff_qp(0, sparse=False)
    ans = QpsolversBackend("clarabel").solve(qp)
    assert not ans.found and not ans.infeasible
