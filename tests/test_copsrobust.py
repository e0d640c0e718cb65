"""COPS 3.0 on the sparse path, two problems the first version did not solve.

* The hanging chain at fine meshes: Newton steps (no shift) once the inertia correction of an
  equality-only problem may augment as much as the reduced Hessian needs and tells its small
  pivots from zero (sqpkit.hessian.EQUALITY_RHO_MAX, EQUALITY_PIVOT_TOL).
* The Goddard rocket (COPS 3.0 section 10): out of the elastic trap of its first iterations
  (least-squares multipliers for the penalty, the elastic trigger and the Hessian after an
  elastic step; the inertia correction's shift remembered relative to the Hessian's scale) to
  IPOPT's optimum.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sqpkit
from sqpkit import hessian, sparse
from sqpkit.testing import cops

casadi = pytest.importorskip("casadi")


def _ipopt(p: cops.LargeProblem) -> float:
    nlp, args = p.casadi_nlp()
    solver = casadi.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                               "ipopt.tol": 1e-11, "ipopt.sb": "yes"})
    res = solver(**args)
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    return float(res["f"])


@pytest.mark.parametrize("nh", [1600, 3200])
def test_fine_chain_reaches_ipopts_value_with_newton_steps(nh):
    p = cops.build("chain", nh)  # n = 4 (nh + 1), equality rows only, no bounds
    f_ip = _ipopt(p)
    solver = sqpkit.SQP(hessian=sqpkit.Exact(correction="inertia"), sparse=True)
    res = solver.solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    # (with the general bounds of the correction the run also ended SUCCESS, 9.1e-6 and 3.5e-5
    # above IPOPT's value: a shift at every iteration made the convergence linear, and the KKT
    # test held before the optimum; with Newton steps the last step is quadratically small)
    assert res.nit <= 15
    assert res.fun == pytest.approx(f_ip, rel=1e-8)
    assert p.violation(res.x) <= 1e-8


def test_only_equality_only_problems_lift_the_bound_on_rho():
    from types import SimpleNamespace as NS

    inf = np.inf
    free = NS(cl=np.zeros(3), cu=np.zeros(3), lb=np.full(2, -inf), ub=np.full(2, inf))
    assert hessian._equality_only(free)
    for ev in (NS(cl=np.zeros(3), cu=np.array([0.0, 0.0, 1.0]), lb=free.lb, ub=free.ub),
               NS(cl=free.cl, cu=free.cu, lb=np.array([-inf, 0.0]), ub=free.ub),
               NS(cl=free.cl, cu=free.cu, lb=free.lb, ub=np.array([1.0, inf]))):
        assert not hessian._equality_only(ev)
    assert hessian.EQUALITY_RHO_MAX > sparse.AUGMENT_RHO_MAX
    assert hessian.EQUALITY_PIVOT_TOL < sparse.PIVOT_TOL


def test_the_pivot_tolerance_decides_positive_definiteness():
    import scipy.sparse as sps

    M = sps.diags([1.0, 1e-13]).tocsc()  # positive definite, a pivot of 1e-13 max|diag|
    assert not sparse._positive_definite(M, 1.0)
    assert sparse._positive_definite(M, 1.0, tol=hessian.EQUALITY_PIVOT_TOL)
    # the correction takes its tolerance: M itself with it, a shifted M without it
    loose = sparse.InertiaCorrection(pivot_tol=hessian.EQUALITY_PIVOT_TOL)(M)
    assert loose is not None and np.array_equal(loose.toarray(), M.toarray())
    assert loose.toarray()[1, 1] == 1e-13
    strict = sparse.InertiaCorrection()(M)
    assert strict is not None and strict.toarray()[1, 1] > 1e-13


@pytest.mark.parametrize("nh,qp", [(20, None), (50, None), (50, "clarabel")])
def test_rocket_reaches_ipopts_value(nh, qp):
    p = cops.build("rocket", nh)
    f_ip = _ipopt(p)
    solver = sqpkit.SQP(qp_solver=qp, hessian=sqpkit.Exact(correction="inertia"), sparse=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = solver.solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    # (the target, 1e-6 relative; measured: 1.2e-7 with PIQP, the sparse default, 1.1e-10
    # with Clarabel)
    assert res.fun == pytest.approx(f_ip, rel=1e-6)
    assert p.violation(res.x) <= 1e-8
