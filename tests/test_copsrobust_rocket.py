"""The Goddard rocket (COPS 3.0 section 10) on the sparse path: out of the elastic trap of its
first iterations (least-squares multipliers for the penalty, the elastic trigger and the
Hessian after an elastic step; the inertia correction's shift remembered relative to the
Hessian's scale) to IPOPT's optimum."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sqpkit
from sqpkit.testing import cops

casadi = pytest.importorskip("casadi")


def _ipopt(p: cops.LargeProblem) -> float:
    nlp, args = p.casadi_nlp()
    solver = casadi.nlpsol("s", "ipopt", nlp, {"ipopt.print_level": 0, "print_time": 0,
                                               "ipopt.tol": 1e-11, "ipopt.sb": "yes"})
    res = solver(**args)
    assert solver.stats()["return_status"] == "Solve_Succeeded"
    return float(res["f"])


@pytest.mark.parametrize("nh,qp", [(20, None), (50, None), (50, "piqp")])
def test_rocket_reaches_ipopts_value(nh, qp):
    p = cops.build("rocket", nh)
    f_ip = _ipopt(p)
    solver = sqpkit.SQP(qp_solver=qp, hessian=sqpkit.Exact(correction="inertia"), sparse=True)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = solver.solve(p.sqpkit_problem(), np.array(p.x0))
    assert res.status == sqpkit.Status.SUCCESS
    # (the target, 1e-6 relative; measured: 1e-10 with Clarabel, 1.5e-7 with PIQP)
    assert res.fun == pytest.approx(f_ip, rel=1e-6)
    assert p.violation(res.x) <= 1e-8
