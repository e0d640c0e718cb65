"""The exact Hessian's convexification where the Hessian carries little or no curvature:
the zero Hessian's shift raised after a failed line search (sqpkit.hessian.Exact,
ZERO_SHIFT_FIRST), and the sparse regularisation's shift relative to the Hessian's own scale
(sqpkit.sparse.regularize)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp

import sqpkit
from sqpkit import hessian as HS
from sqpkit import sparse as S
from sqpkit.testing import cutest


class _Ev:
    """What Exact.matrix reads of an Evaluator (no rows)."""

    cl = cu = np.zeros(0)  # (no rows)

    def __init__(self, H):
        self.H = H

    def hess_lagrangian(self, x, lam):
        return self.H


class _It:
    x = np.zeros(3)


@pytest.mark.parametrize("sparse", [False, True])
def test_zero_hessian_shift_is_raised_after_each_failed_search_and_kept(sparse):
    Z = sp.csc_matrix((3, 3)) if sparse else np.zeros((3, 3))
    ex = HS.make_hessian("exact")
    ex.initialize(3)
    as_array = (lambda M: M.toarray()) if sparse else np.asarray
    lam = np.zeros(0)
    # first: the matrix as before (dense: the floor CONVEXIFY_ABS * I, the LP step; sparse:
    # the classic regularisation's REG_BETA * I)
    first = HS.CONVEXIFY_ABS if not sparse else S.REG_BETA
    np.testing.assert_array_equal(as_array(ex.matrix(_Ev(Z), _It(), lam)), first * np.eye(3))
    shifts = []
    for _ in range(HS.ZERO_SHIFT_TRIES):
        assert ex.restart_after_failed_search(False)
        shifts.append(as_array(ex.matrix(_Ev(Z), _It(), lam))[0, 0])
    # the first raised shift: IPOPT's first delta_w, above the one that failed
    assert shifts[0] == max(HS.ZERO_SHIFT_FIRST, HS.ZERO_SHIFT_GROWTH * first)
    np.testing.assert_allclose(np.diff(np.log(shifts)), np.log(HS.ZERO_SHIFT_GROWTH))
    assert not ex.restart_after_failed_search(False)  # the budget is spent
    # a Hessian with curvature is convexified as before, the shift stays for zero ones
    H = np.diag([2.0, 1.0, 3.0])
    M = ex.matrix(_Ev(sp.csc_matrix(H) if sparse else H), _It(), lam)
    np.testing.assert_array_equal(as_array(M), H)
    assert not ex.restart_after_failed_search(False)  # (a failure there is not the shift's)
    ex.initialize(3)  # a new solve starts without it
    assert ex.zero_shift == 0.0 and ex.n_zero_restarts == 0


def test_a_failed_search_at_a_hessian_with_curvature_is_not_retried():
    ex = HS.make_hessian("exact")
    ex.initialize(2)
    ex.matrix(_Ev(np.diag([1.0, -1.0])), _It(), np.zeros(0))
    assert not ex.restart_after_failed_search(False)
    assert not ex.restart_after_failed_search(False)  # (nothing handed out since)


def _chain(N):
    return cutest.PROBLEMS["CATENARY"][0](N)


@pytest.mark.parametrize("N", [2, 3])
@pytest.mark.parametrize("sparse", [False, True])
def test_short_hanging_chain_from_the_straight_line_reaches_its_closed_form_optimum(N, sparse):
    # linear objective, zero multipliers: the Lagrangian Hessian is zero at x0, and the
    # straight chain's rows have no z part, so the LP step goes 1e10 down in z and the line
    # search fails along it (before: LINESEARCH_FAILED after 1 iteration on the dense path)
    p = _chain(N)
    L = 1.5 / N
    # N = 2: one free point, z = -sqrt(L^2 - 1/4); N = 3: the middle link horizontal, the
    # outer ones spanning (1 - L)/2 each, both free points at -sqrt(L^2 - ((1 - L)/2)^2)
    f_star = {2: -np.sqrt(L * L - 0.25), 3: -2.0 * np.sqrt(L * L - ((1.0 - L) / 2.0) ** 2)}[N]
    r = sqpkit.minimize(**p.scipy_kwargs(hess=True), options={"sparse": sparse})
    assert r.status is sqpkit.Status.SUCCESS, r.status
    assert r.fun == pytest.approx(f_star, rel=1e-9, abs=1e-9)
    assert p.violation(r.x) <= 1e-8


def test_sparse_regularisation_shift_follows_the_hessians_scale():
    # positive semidefinite and singular (BDEXP near its optimum: a curvature of 1e-4 and
    # variables with none): the shift is 1e-3 of the Hessian's scale, not 1e-3 absolute,
    # so the step along the curved direction stays the Newton step
    for s in (1e-4, 1.0, 1e4):
        H = sp.csc_matrix(np.diag([s, 0.0, 0.5 * s]))
        M, tau = S.regularize(H)
        assert tau == pytest.approx(S.REG_BETA * s, rel=1e-12)
        np.testing.assert_allclose(M.toarray(), np.diag([s, 0.0, 0.5 * s]) + tau * np.eye(3))
    # a zero diagonal takes the scale of the off-diagonal part; a zero Hessian REG_BETA itself
    M, tau = S.regularize(sp.csc_matrix(np.array([[0.0, 1e-3], [1e-3, 0.0]])))
    assert np.linalg.eigvalsh(M.toarray()).min() > 0 and tau < 1e-2
    assert S.regularize(sp.csc_matrix((2, 2)))[1] == S.REG_BETA
