"""sqpkit.qp.piqp_: PIQP called directly on sparse QPs, with structure reuse (update when the
pattern is unchanged), sqpkit's sign convention at the boundary, dense QPs unchanged."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from sqpkit.qp import QPData, QPSubproblemSolver, acceptable, check_answer, make_backend
from test_qp import _qp

pytest.importorskip("piqp")
from sqpkit.qp.piqp_ import PiqpBackend  # noqa: E402
from sqpkit.qp.qpsolvers_ import QpsolversBackend  # noqa: E402


def _sparse(qp: QPData, scale: float = 1.0) -> QPData:
    out = QPData.stacked(sp.csc_matrix(qp.P * scale), qp.q * scale, sp.csr_matrix(qp.C),
                         qp.lo.copy(), qp.up.copy())
    return out


def test_registry_gives_the_direct_backend():
    assert isinstance(make_backend("piqp"), PiqpBackend)


def test_sparse_answer_and_multiplier_signs_match_the_reference_kkt_point():
    qp, x_ref, lam_ref, z_ref = _qp()
    be = PiqpBackend()
    ans = be.solve(_sparse(qp))
    assert ans.found, ans.extras
    check_answer(_sparse(qp), ans)
    np.testing.assert_allclose(ans.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(ans.lam, lam_ref, atol=1e-5)  # eq, lower (+), upper (-), free
    np.testing.assert_allclose(ans.z, z_ref, atol=1e-5)  # bound 3 lower (+), bound 4 upper (-)
    assert acceptable(_sparse(qp), ans, 1e-6)
    assert (be.n_setup, be.n_update) == (1, 0)


def test_unchanged_pattern_is_an_update_with_the_answer_of_a_fresh_setup():
    qp = _qp()[0]
    be = PiqpBackend()
    be.solve(_sparse(qp))
    second = _sparse(qp, scale=2.0)  # new values, same pattern
    reused = be.solve(second)
    assert (be.n_setup, be.n_update) == (1, 1) and reused.extras["reused"]
    fresh = PiqpBackend().solve(second)
    np.testing.assert_allclose(reused.x, fresh.x, atol=1e-9)
    np.testing.assert_allclose(reused.lam, fresh.lam, atol=1e-8)
    assert acceptable(second, reused, 1e-6)


def test_changed_structure_is_a_fresh_setup():
    qp = _qp()[0]
    be = PiqpBackend()
    be.solve(_sparse(qp))
    P = sp.csc_matrix(qp.P)
    P = sp.csc_matrix(P + sp.identity(5) * 0.0)  # same values ...
    P[0, 1] = P[1, 0] = 0.0
    P.eliminate_zeros()  # ... one pattern entry fewer
    other = QPData.stacked(P, qp.q, sp.csr_matrix(qp.C), qp.lo.copy(), qp.up.copy())
    ans = be.solve(other)
    assert (be.n_setup, be.n_update) == (2, 0) and not ans.extras["reused"]
    assert acceptable(other, ans, 1e-6)
    lo = qp.lo.copy()
    lo[2] = -np.inf  # a finite bound becomes infinite: the structure changed too
    be.solve(QPData.stacked(P, qp.q, sp.csr_matrix(qp.C), lo, qp.up.copy()))
    assert be.n_setup == 3


def test_dense_qps_go_through_qpsolvers_unchanged():
    qp = _qp()[0]
    mine = PiqpBackend().solve(qp)
    ref = QpsolversBackend("piqp").solve(qp)
    np.testing.assert_array_equal(mine.x, ref.x)
    np.testing.assert_array_equal(mine.lam, ref.lam)
    np.testing.assert_array_equal(mine.z, ref.z)


def test_a_failure_is_a_status_not_an_exception():
    qp = _qp()[0]
    bad = QPData.stacked(sp.csc_matrix(qp.P), qp.q, sp.csr_matrix(qp.C), qp.up.copy() + 1.0,
                         qp.lo.copy() - 1.0)  # lower above upper: infeasible
    ans = PiqpBackend().solve(bad)
    assert not acceptable(bad, ans, 1e-6)


def test_sparse_subproblem_solver_reuses_structure_across_sqp_iterations():
    import sqpkit
    from sqpkit.testing import cops

    pytest.importorskip("casadi")
    p = cops.build("steering", 6)
    solver = sqpkit.SQP(qp_solver="piqp", hessian="exact", sparse=True)
    res = solver.solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.success and set(res.qp_solvers) == {"piqp"}
    be = solver._subproblem_solver(sparse=True).primary
    assert isinstance(be, PiqpBackend) and be.n_update > 0
    assert isinstance(QPSubproblemSolver("piqp", sparse=True).primary, PiqpBackend)


def test_a_setup_piqp_refused_is_never_reused():
    """A setting PIQP's sparse solver does not take leaves it un-set-up (PIQP prints a message
    and does not raise): the next QP of the same structure is a fresh setup, not an update of
    a solver that was never set up."""
    import piqp

    qp = _sparse(_qp()[0])
    be = PiqpBackend({"kkt_solver": piqp.KKTSolver.dense_cholesky})
    assert not be.solve(qp).found
    assert not be.solve(qp).found
    assert be.n_update == 0  # (each a setup; a PIQP that raised instead would count none)
