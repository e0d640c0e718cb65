"""The sparse path's quasi-Newton default (BlockBFGS with blocks=None): a diagonal
Powell-damped BFGS; the Jacobian's blocks on request (blocks='structure')."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
import scipy.sparse as sp

import sqpkit
from sqpkit.hessian import DEFAULT_BLOCK, BlockBFGS, make_hessian, structure_blocks
from sqpkit.testing import cutest


def test_default_blocks_are_single_variables_and_structure_is_on_request():
    J = sp.csr_matrix(np.array([[1.0, 1, 0, 0, 0], [0, 0, 0, 1, 1]]))
    default = make_hessian("bfgs", sparse=True)  # (the sparse path's quasi-Newton default)
    assert isinstance(default, BlockBFGS)
    default.use_structure(J, 5)
    default.initialize(5)
    assert DEFAULT_BLOCK == 1
    assert [idx.shape[1] for idx, _ in default._groups] == [1]
    detected = BlockBFGS(blocks="structure")
    detected.use_structure(J, 5)
    detected.initialize(5)
    assert sorted(map(tuple, detected.detected)) == sorted(map(tuple, structure_blocks(J, 5)))
    assert sorted(idx.shape[1] for idx, _ in detected._groups) == [1, 2]
    plain = BlockBFGS()  # (a BlockBFGS of the user's: the Jacobian's blocks, as before)
    plain.use_structure(J, 5)
    assert sorted(map(tuple, plain.detected)) == sorted(map(tuple, detected.detected))
    with pytest.raises(sqpkit.InvalidOptionError, match="structure"):
        BlockBFGS(blocks="stages")


def _gradient_only(name: str, size: int) -> tuple:
    """The CUTEst problem ``name`` at ``size`` without its Hessians, with its kwargs."""
    p = cutest.build(name, size)
    kw = p.scipy_kwargs(hess=False)
    return p, kw, sqpkit.Problem(kw["fun"], p.n, jac=kw["jac"], bounds=kw["bounds"],
                                 constraints=kw["constraints"])


@pytest.mark.parametrize("name,size", [("CVXQP2", 100), ("HAGER1", 100)])
def test_sparse_quasi_newton_default_solves_linearly_constrained_qps(name, size):
    p, kw, problem = _gradient_only(name, size)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = sqpkit.SQP(sparse=True).solve(problem, kw["x0"])
        ref = sqpkit.SQP(hessian="exact", sparse=True).solve(
            sqpkit.Problem(kw["fun"], p.n, jac=kw["jac"], hess=p.hess, bounds=kw["bounds"],
                           constraints=p.scipy_kwargs(hess=True)["constraints"]), kw["x0"])
    assert res.status is sqpkit.Status.SUCCESS and ref.status is sqpkit.Status.SUCCESS
    assert sp.issparse(res.state.B)
    assert abs(res.fun - ref.fun) <= 1e-6 * max(1.0, abs(ref.fun))
    assert res.kkt.holds(1e-6, 1e-8)


def test_the_diagonal_default_beats_the_jacobians_blocks_on_a_coupled_qp():
    """CVXQP2 (n = 200; its objective couples variables that no linear row links): the
    diagonal BFGS takes fewer than half the iterations of the Jacobian's blocks (measured: 39
    against 136), and both reach the same value."""
    _, kw, problem = _gradient_only("CVXQP2", 200)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        diag = sqpkit.SQP(sparse=True).solve(problem, kw["x0"])
        blocks = sqpkit.SQP(sparse=True, hessian=BlockBFGS(blocks="structure")).solve(
            problem, kw["x0"])
    assert diag.status is sqpkit.Status.SUCCESS and blocks.status is sqpkit.Status.SUCCESS
    assert 2 * diag.nit < blocks.nit
    assert diag.fun == pytest.approx(blocks.fun, rel=1e-8)
