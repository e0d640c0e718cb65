"""The sparse path: structure kept end to end, memory that follows nnz, the same answers as the
dense path."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import LinearConstraint, NonlinearConstraint

import sqpkit
from sqpkit import Status
from sqpkit.hessian import BFGS, BlockBFGS, structure_blocks
from sqpkit.sparse import convexify_sparse, fd_jacobian_grouped, group_columns, regularize


def _diag_quadratic(n):
    d = np.linspace(1.0, 100.0, n)
    return (lambda x: 0.5 * float(d @ (x - 1.0) ** 2), lambda x: d * (x - 1.0),
            lambda x: sp.diags(d, format="csc"))


def _chain(n):
    """min sum (x - 2)^2  s.t.  x[i] + x[i+1] + 0.1 sin(x[i]) <= 3: banded, nonlinear."""
    def cons(x):
        return 3.0 - x[:-1] - x[1:] - 0.1 * np.sin(x[:-1])

    def jac(x):
        return sp.diags([-(1 + 0.1 * np.cos(x[:-1])), -np.ones(n - 1)], [0, 1],
                        shape=(n - 1, n), format="csr")

    def chess(x, v):
        h = np.zeros(n)
        h[:-1] = v * 0.1 * np.sin(x[:-1])
        return sp.diags(h, format="csc")

    return dict(fun=lambda x: float(np.sum((x - 2.0) ** 2)), jac=lambda x: 2.0 * (x - 2.0),
                hess=lambda x: sp.diags(np.full(n, 2.0), format="csc"),
                constraints=[NonlinearConstraint(cons, 0.0, np.inf, jac=jac, hess=chess)]
                ), cons, jac


def test_bound_constrained_quadratic_of_1e5_variables_without_an_n_by_n_array():
    n = 100_000  # a dense Hessian would take 80 GB
    f, g, H = _diag_quadratic(n)
    tracemalloc.start()
    res = sqpkit.minimize(f, np.zeros(n), jac=g, hess=H, bounds=[(-np.inf, 0.5)] * n)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert res.status is Status.SUCCESS
    np.testing.assert_allclose(res.x, 0.5, atol=1e-8)
    assert peak < 400 * n * 8  # a few hundred vectors of length n, nothing quadratic in n


def test_unconstrained_quadratic_with_partitioned_bfgs():
    n = 20_000
    f, g, _ = _diag_quadratic(n)
    tracemalloc.start()
    res = sqpkit.SQP(sparse=True).solve(sqpkit.Problem(f, n, jac=g), np.zeros(n))
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    # (an unconstrained QP is one sparse factorisation: sqpkit.qp.kkt_)
    assert res.success and res.qp_solver == "kkt"
    np.testing.assert_allclose(res.x, 1.0, atol=1e-6)
    assert peak < 400 * n * 8
    assert sp.issparse(res.state.B)


@pytest.mark.parametrize("hessian", ["exact", "bfgs"])
def test_sparse_path_reaches_the_dense_paths_answer(hessian):
    kw, _, _ = _chain(40)
    dense = sqpkit.SQP(hessian=hessian, sparse=False).solve(sqpkit.Problem(kw["fun"], 40, jac=kw[
        "jac"], hess=kw["hess"], constraints=kw["constraints"]), np.zeros(40))
    sparse = sqpkit.SQP(hessian=hessian, sparse=True).solve(sqpkit.Problem(kw["fun"], 40, jac=kw[
        "jac"], hess=kw["hess"], constraints=kw["constraints"]), np.zeros(40))
    assert dense.success and sparse.success
    np.testing.assert_allclose(sparse.x, dense.x, atol=1e-5)
    np.testing.assert_allclose(sparse.multipliers[0], dense.multipliers[0], atol=1e-4)


def test_auto_takes_the_sparse_path_only_when_the_problem_states_its_sparsity():
    n = 600
    kw, cons, jac = _chain(n)
    p_sparse = sqpkit.Problem(kw["fun"], n, jac=kw["jac"], hess=kw["hess"],
                              constraints=kw["constraints"])
    res = sqpkit.SQP(hessian="exact").solve(p_sparse, np.zeros(n))
    assert res.success and res.qp_solver != "daqp"  # sparse: a sparse backend served
    dense_jac = [NonlinearConstraint(cons, 0.0, 0.0, jac=lambda x: jac(x).toarray())]
    p_dense = sqpkit.Problem(kw["fun"], n, jac=kw["jac"], constraints=dense_jac)
    res = sqpkit.SQP(max_iter=3).solve(p_dense, np.zeros(n))
    assert res.qp_solver == "daqp"  # dense data, dense path


def test_a_dense_backend_on_the_sparse_path_is_an_error():
    with pytest.raises(sqpkit.InvalidOptionError, match="dense QP solver"):
        sqpkit.SQP(qp_solver="daqp", sparse=True)
    with pytest.raises(sqpkit.InvalidOptionError, match="sparse"):
        sqpkit.SQP(sparse="yes")


def test_grouped_differences_on_the_pattern():
    n = 300
    _, cons, jac = _chain(n)
    pattern = jac(np.zeros(n)) != 0
    groups = group_columns(pattern)
    assert groups.max() + 1 == 2  # a bidiagonal pattern: two groups
    calls = []

    def counted(x):
        calls.append(1)
        return cons(x)

    x = np.linspace(-1, 1, n)
    lb, ub = np.full(n, -np.inf), np.full(n, np.inf)
    ub[5] = x[5]  # no room upwards for one variable: its step goes the other way
    for method, rel, tol in (("2-point", 1.5e-8, 1e-6), ("3-point", 6e-6, 1e-9)):
        calls.clear()
        J = fd_jacobian_grouped(counted, x, cons(x), method, lb, ub, sp.csc_matrix(pattern),
                                groups, rel)
        np.testing.assert_allclose(J.toarray(), jac(x).toarray(), atol=tol)
        assert len(calls) <= (2 if method == "2-point" else 4) * 2


def test_constraint_jacobian_by_grouped_differences_in_a_solve():
    n = 600
    kw, cons, jac = _chain(n)
    con = NonlinearConstraint(cons, 0.0, 0.0, finite_diff_jac_sparsity=jac(np.zeros(n)) != 0)
    res = sqpkit.SQP(sparse=True).solve(sqpkit.Problem(kw["fun"], n, jac=kw["jac"],
                                                       constraints=[con]), np.zeros(n))
    assert res.success
    # each Jacobian costs a handful of constraint evaluations, not n
    assert res.ncev <= 10 * (res.nit + 2) + 10 * res.nit


def test_sparse_linear_constraint_stays_sparse():
    n = 1000
    A = sp.diags([np.ones(n), -np.ones(n - 1)], [0, 1], shape=(n - 1, n), format="csr")
    f, g, H = _diag_quadratic(n)
    res = sqpkit.minimize(f, np.zeros(n), jac=g, hess=H,
                          constraints=[LinearConstraint(A, -np.inf, 0.0)])
    assert res.success and res.qp_solver != "daqp"
    assert np.all(A @ res.x <= 1e-8)


def test_convexify_sparse_keeps_a_positive_definite_hessian_and_mends_an_indefinite_one():
    H = sp.diags([2.0, 1.0, 3.0], format="csc")
    assert (convexify_sparse(H) != H).nnz == 0
    H = sp.csc_matrix(np.array([[1.0, 0.0], [0.0, -1.0]]))
    M = convexify_sparse(H)
    assert M is not None and np.linalg.eigvalsh(M.toarray()).min() > 0
    # an equality row on the negative direction: the augmented term suffices (same QP step)
    M = convexify_sparse(H, sp.csr_matrix(np.array([[0.0, 1.0]])))
    assert M is not None and M[0, 0] == 1.0 and M[0, 1] == 0.0 and M[1, 1] > 0
    with pytest.raises(np.linalg.LinAlgError):
        regularize(sp.csc_matrix(np.array([[np.nan]])))


def test_block_bfgs_is_dense_bfgs_on_each_block():
    rng = np.random.default_rng(0)
    n, blocks = 6, [np.array([0, 2, 4]), np.array([1, 3]), np.array([5])]
    bb = BlockBFGS(blocks=blocks)
    bb.initialize(n)
    dense = [BFGS() for _ in blocks]
    for b, d in zip(blocks, dense):
        d.initialize(b.size)

    class It:  # the two fields update_from reads
        def __init__(self, x, g):
            self.x, self.g, self.J = x, g, sp.csr_matrix((0, n))

    x, gx = rng.normal(size=n), rng.normal(size=n)
    for _ in range(5):
        x2, g2 = x + rng.normal(size=n), gx + rng.normal(size=n)
        bb.update_from(It(x, gx), It(x2, g2), np.zeros(0))
        for b, d in zip(blocks, dense):
            d.update(x2[b] - x[b], g2[b] - gx[b])
        x, gx = x2, g2
    B = bb.warm_matrix().toarray()
    for b, d in zip(blocks, dense):
        np.testing.assert_allclose(B[np.ix_(b, b)], d.B, rtol=1e-12, atol=1e-12)
    assert np.count_nonzero(B) == sum(b.size ** 2 for b in blocks)


def test_block_bfgs_keeps_a_block_whose_step_is_rounding():
    """A block held at a bound moves by ~1e-14 while its gradient changes by O(1) (the other
    blocks' coupling): its y/s is no curvature, and its matrix stays as it was (CUTEst CVXQP3,
    where such blocks reached 1e15-1e18)."""
    n, blocks = 4, [np.array([0, 1]), np.array([2]), np.array([3])]
    bb = BlockBFGS(blocks=blocks)
    bb.initialize(n)

    class It:
        def __init__(self, x, g):
            self.x, self.g, self.J = x, g, sp.csr_matrix((0, n))

    x, g = np.zeros(n), np.zeros(n)
    for _ in range(3):
        x2 = x + np.array([1.0, 0.5, 1e-14, 0.3])
        g2 = g + np.array([2.0, 1.0, 80.0, 0.9])
        bb.update_from(It(x, g), It(x2, g2), np.zeros(0))
        x, g = x2, g2
    B = bb.warm_matrix().toarray()
    assert B[2, 2] == 1.0  # untouched (not scaled, not updated)
    assert B[3, 3] == pytest.approx(3.0)  # a moving block learns its curvature 0.9 / 0.3
    assert np.all(np.isfinite(B)) and np.abs(B).max() < 1e3


def test_structure_blocks_follow_the_jacobian_rows():
    J = sp.csr_matrix(np.array([[1, 1, 0, 0, 0], [0, 0, 0, 1, 1]]))
    blocks = structure_blocks(J, 5)
    assert sorted(map(tuple, blocks)) == [(0, 1), (2,), (3, 4)]
    with pytest.raises(sqpkit.InvalidOptionError, match="partition"):
        BlockBFGS(blocks=[[0, 1]]).initialize(3)
