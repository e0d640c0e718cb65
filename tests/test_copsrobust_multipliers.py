"""The sparse path's multiplier estimates for non-unique and elastic multipliers
(sqpkit.multipliers.least_qp_multipliers, sqpkit.qp.step: LEAST_CHECK, hessian_multipliers)."""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

import sqpkit
from sqpkit.multipliers import first_multipliers, least_qp_multipliers
from sqpkit.qp import step as step_mod
from sqpkit.testing import cops


def test_a_row_beside_its_active_bound_gets_the_least_squares_split():
    # min x0 + x1  s.t.  x0 = 0 (a row), x0 >= 0 (a bound), x0 + x1 = 1: at d = (0, 1) the
    # row x0 = 0 and the bound x0 >= 0 have the same gradient; any (lam0, z0) with
    # lam0 + z0 = 0 (after lam1 = 1) is a multiplier, e.g. (1e6, -1e6)
    J = sp.csr_matrix(np.array([[1.0, 0.0], [1.0, 1.0]]))
    d = np.array([0.0, 1.0])
    r = np.array([1.0, 1.0])  # g + B d
    dlo = np.array([0.0, -np.inf, 0.0, 1.0])  # [lb - x; cl - c] with x = 0, c = 0
    dup = np.array([np.inf, np.inf, 0.0, 1.0])
    lam = least_qp_multipliers(r, J, d, dlo, dup)
    np.testing.assert_allclose(lam, [0.0, 1.0], atol=1e-8)  # (z0 = 0 too: the least split)
    # a residual of the stationarity the QP solves: J^T lam + z = r with z = r - J^T lam
    z = r - J.T @ lam
    np.testing.assert_allclose(z, [0.0, 0.0], atol=1e-8)


def test_inactive_rows_get_zero_multipliers():
    J = sp.csr_matrix(np.array([[1.0, 0.0], [0.0, 1.0]]))
    d = np.array([0.5, 0.0])
    r = np.array([0.0, 2.0])
    dlo = np.array([-np.inf, -np.inf, -1.0, 0.0])  # row 0 inactive (d0 = 0.5 in [-1, 1])
    dup = np.array([np.inf, np.inf, 1.0, 0.0])
    np.testing.assert_allclose(least_qp_multipliers(r, J, d, dlo, dup), [0.0, 2.0], atol=1e-8)


def test_the_rocket_first_step_penalty_comes_from_the_least_multipliers():
    p = cops.build("rocket", 50)  # boundary rows h(0) = 1, v(0) = 0, m(0) = 1, m(nh) = 0.6
    seen = []                     # beside the bounds h >= 1, v >= 0, m <= 1, m >= 0.6
    orig = step_mod.QPStepper.step

    def spy(self, s, B):
        st = orig(self, s, B)
        seen.append((float(np.max(np.abs(st.lam))), st.lam_max))
        return st

    step_mod.QPStepper.step = spy
    try:
        sqpkit.SQP(hessian=sqpkit.Exact(correction="inertia"), sparse=True, max_iter=1).solve(
            p.sqpkit_problem(), np.array(p.x0))
    finally:
        step_mod.QPStepper.step = orig
    qp_max, lam_max = seen[0]
    assert qp_max > step_mod.LEAST_CHECK  # (Clarabel: 2.4e4)
    assert lam_max < qp_max  # (the least-squares multipliers: 2.0e4)
    assert lam_max > 1.0  # (a real bound, not a collapse to zero: the penalty stays exact)


def test_after_an_elastic_step_the_hessian_takes_least_squares_multipliers():
    from types import SimpleNamespace as NS

    J = sp.csr_matrix(np.array([[1.0, 1.0]]))
    it = NS(x=np.zeros(2), g=np.array([1.0, 2.0]), c=np.zeros(1), J=J,
            dlo=np.array([-np.inf, -np.inf, 0.0]), dup=np.array([np.inf, np.inf, 0.0]))
    s = NS(it=it, lam=np.array([1e8]))  # (an elastic QP's multiplier: rho)
    stepper = step_mod.QPStepper.__new__(step_mod.QPStepper)
    stepper.last_elastic = False
    assert stepper.hessian_multipliers(s) is s.lam
    stepper.last_elastic = True
    np.testing.assert_allclose(stepper.hessian_multipliers(s),
                               first_multipliers(it.g, J, it.dlo, it.dup))
    np.testing.assert_allclose(stepper.hessian_multipliers(s), [1.5], rtol=1e-8)
    # the dense path keeps the step's multipliers
    s_dense = NS(it=NS(**{**vars(it), "J": J.toarray()}), lam=s.lam)
    assert stepper.hessian_multipliers(s_dense) is s_dense.lam
