"""The structure-reusing sparse QP backends (PIQP, OSQP, ProxQP called directly): an update
when the pattern is unchanged gives the answer of a fresh setup, a changed structure is a new
setup, a failed solve forgets the structure, sqpkit's sign convention at the boundary, dense
QPs unchanged; parametrised over the installed ones."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

from sqpkit.qp import QPData, acceptable, check_answer, make_backend
from sqpkit.qp.qpsolvers_ import QpsolversBackend
from sqpkit.qp.registry import available_backends
from test_qp import _qp

DIRECT = [b for b in ("piqp", "osqp", "proxqp") if b in available_backends()]
pytestmark = pytest.mark.skipif(not DIRECT, reason="no structure-reusing backend installed")


def _cls(name: str) -> type:
    if name == "piqp":
        from sqpkit.qp.piqp_ import PiqpBackend

        return PiqpBackend
    if name == "osqp":
        from sqpkit.qp.osqp_ import OsqpBackend

        return OsqpBackend
    from sqpkit.qp.proxqp_ import ProxqpBackend

    return ProxqpBackend


def _sparse(qp: QPData, scale: float = 1.0) -> QPData:
    return QPData.stacked(sp.csc_matrix(qp.P * scale), qp.q * scale, sp.csr_matrix(qp.C),
                          qp.lo.copy(), qp.up.copy())


def _banded(seed: int, n: int = 40) -> QPData:
    """A banded convex QP (tridiagonal P, bidiagonal equality rows, two-sided inequality rows,
    bounds on half the variables); the pattern depends on n only, the values on seed."""
    rng = np.random.default_rng(seed)
    d = 2.0 + rng.random(n)
    off = 0.5 * rng.random(n - 1)
    P = sp.diags([off, d, off], [-1, 0, 1], format="csc")
    me = n // 4
    E = sp.diags([np.ones(me), -0.5 - rng.random(me)], [0, 1], shape=(me, n), format="csr")
    G = sp.random(n // 2, n, density=0.1, random_state=np.random.RandomState(7), format="csr")
    G.data = rng.standard_normal(G.nnz)
    C = sp.vstack([E, G], format="csr")
    lo = np.concatenate([np.full(n // 2, -1.0), np.full(n - n // 2, -np.inf),
                         rng.standard_normal(me) * 0.1, np.full(n // 2, -0.5)])
    up = np.concatenate([np.full(n // 2, 1.0), np.full(n - n // 2, np.inf), lo[n:n + me],
                         np.full(n // 2, 0.5)])
    return QPData.stacked(P, rng.standard_normal(n), C, lo, up)


@pytest.mark.parametrize("name", DIRECT)
def test_registry_gives_the_direct_backend(name):
    assert isinstance(make_backend(name), _cls(name))


@pytest.mark.parametrize("name", DIRECT)
def test_sparse_answer_and_multiplier_signs_match_the_reference_kkt_point(name):
    qp, x_ref, lam_ref, z_ref = _qp()
    be = _cls(name)()
    ans = be.solve(_sparse(qp))
    assert ans.found, ans.extras
    check_answer(_sparse(qp), ans)
    np.testing.assert_allclose(ans.x, x_ref, atol=1e-6)
    np.testing.assert_allclose(ans.lam, lam_ref, atol=1e-5)  # eq, lower (+), upper (-), free
    np.testing.assert_allclose(ans.z, z_ref, atol=1e-5)  # bound 3 lower (+), bound 4 upper (-)
    assert acceptable(_sparse(qp), ans, 1e-6)
    assert (be.n_setup, be.n_update) == (1, 0)


@pytest.mark.parametrize("name", DIRECT)
def test_a_sequence_of_one_pattern_is_updates_with_the_answers_of_fresh_setups(name):
    be = _cls(name)()
    for k, seed in enumerate(range(5)):
        qp = _banded(seed)
        reused = be.solve(qp)
        fresh = _cls(name)().solve(qp)
        assert reused.found and fresh.found
        assert reused.extras["reused"] == (k > 0)
        assert acceptable(qp, reused, 1e-6) and acceptable(qp, fresh, 1e-6)
        np.testing.assert_allclose(reused.x, fresh.x, atol=1e-6)
        np.testing.assert_allclose(reused.lam, fresh.lam, atol=1e-5)
        np.testing.assert_allclose(reused.z, fresh.z, atol=1e-5)
    assert (be.n_setup, be.n_update) == (1, 4)


@pytest.mark.parametrize("name", DIRECT)
def test_changed_structure_is_a_fresh_setup(name):
    be = _cls(name)()
    qp = _banded(0)
    be.solve(qp)
    P = qp.P.tolil()
    P[0, 5] = P[5, 0] = 0.01  # one pattern entry more
    other = QPData.stacked(sp.csc_matrix(P), qp.q, qp.C, qp.lo, qp.up)
    ans = be.solve(other)
    assert (be.n_setup, be.n_update) == (2, 0) and not ans.extras["reused"]
    assert acceptable(other, ans, 1e-6)
    up = qp.up.copy()
    up[0] = np.inf  # a finite bound becomes infinite ...
    be.solve(QPData.stacked(other.P, qp.q, qp.C, qp.lo, up))
    assert be.n_setup == 3
    lo = qp.lo.copy()
    lo[-1] = up[-1]  # ... an inequality row becomes an equality: the structure changed too
    be.solve(QPData.stacked(other.P, qp.q, qp.C, lo, up))
    assert be.n_setup == 4


@pytest.mark.parametrize("name", DIRECT)
def test_a_failed_solve_forgets_the_structure(name):
    be = _cls(name)()
    qp = _banded(0)
    assert be.solve(qp).found
    lo, up = qp.lo.copy(), qp.up.copy()
    lo[0], up[0] = 2.0, 3.0  # x0 in [2, 3] ...
    n, me = qp.n, qp.n // 4
    row = n + me  # ... and an inequality row of the same pattern made infeasible
    lo[row], up[row] = 1e3, 1e3 + 1.0
    bad = QPData.stacked(qp.P, qp.q, qp.C, lo, up)
    ans = be.solve(bad)
    assert not acceptable(bad, ans, 1e-6)
    assert be._solver is None  # (forgotten: never updated again)
    setups = be.n_setup
    good = _banded(1)
    again = be.solve(good)
    assert be.n_setup == setups + 1 and not again.extras["reused"]
    assert acceptable(good, again, 1e-6)


@pytest.mark.parametrize("name", DIRECT)
def test_dense_qps_go_through_qpsolvers_unchanged(name):
    qp = _qp()[0]
    mine = _cls(name)().solve(qp)
    ref = QpsolversBackend(name).solve(qp)
    np.testing.assert_array_equal(mine.x, ref.x)
    np.testing.assert_array_equal(mine.lam, ref.lam)
    np.testing.assert_array_equal(mine.z, ref.z)


@pytest.mark.parametrize("name", DIRECT)
def test_sqp_sparse_path_reuses_the_structure_and_solves_a_cops_problem(name):
    import sqpkit
    from sqpkit.testing import cops

    pytest.importorskip("casadi")
    p = cops.build("steering", 6)
    solver = sqpkit.SQP(qp_solver=name, hessian="exact", sparse=True)
    res = solver.solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.success and set(res.qp_solvers) == {name}
    be = solver._subproblem_solver(sparse=True).primary
    assert isinstance(be, _cls(name)) and be.n_update > 0
    ref = sqpkit.SQP(qp_solver="clarabel", hessian="exact", sparse=True).solve(
        p.sqpkit_problem(), np.array(p.x0))
    assert res.fun == pytest.approx(ref.fun, rel=1e-6)
