"""Regression tests for defects found in review (one test each, behaviour asserted)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.optimize import Bounds, LinearConstraint, rosen, rosen_der, rosen_hess

import sqpkit
from sqpkit import Status

F2 = lambda x: (x[0] - 1) ** 2 + (x[1] - 1) ** 2  # noqa: E731
G2 = lambda x: 2 * (x - 1)  # noqa: E731


def test_infeasible_problem_is_detected_quickly_with_bounded_penalty():
    cons = [{"type": "ineq", "fun": lambda x: 1 - x[0] ** 2 - x[1] ** 2},
            {"type": "ineq", "fun": lambda x: x[0] + x[1] - 3}]
    res = sqpkit.minimize(F2, [0.5, 0.1], jac=G2, constraints=cons)
    assert res.status is Status.INFEASIBLE
    assert res.penalty <= 1e11 and res.nit <= 30 and res.time["qp"] < 0.5


def test_inconsistent_linear_constraints_end_infeasible_not_qp_failed():
    cons = [{"type": "ineq", "fun": lambda x: x[0] + x[1] - 2},
            {"type": "ineq", "fun": lambda x: 1 - x[0] - x[1]}]
    res = sqpkit.minimize(F2, [0.5, 0.1], jac=G2, constraints=cons,
                          options={"qp_fallback": None})
    assert res.status is Status.INFEASIBLE


def test_trial_points_never_leave_the_box_by_rounding():
    ub = 1.906995778961303

    def f(x):
        if x[0] > ub:
            raise ValueError("outside")
        return -10 * x[0]

    res = sqpkit.minimize(f, [0.303194829291645], jac=lambda x: np.array([-10.0]),
                          bounds=[(0, ub)])
    assert res.success and res.x[0] == ub


def test_transposed_jacobian_is_rejected_not_reshaped():
    fq = lambda x: (x[0] - 1) ** 2 + (x[1] - 2) ** 2 + (x[2] - 3) ** 2  # noqa: E731
    con = {"type": "ineq", "fun": lambda x: np.array([1 - x[0] - x[1], 2 - x[2]]),
           "jac": lambda x: np.array([[-1, -1, 0], [0, 0, -1.0]]).T}
    with pytest.raises(sqpkit.ProblemDefinitionError, match=r"expected \(2, 3\)"):
        sqpkit.minimize(fq, [0, 0, 0], constraints=con)


def test_fixed_variable_with_finite_differences_reports_nan_derivative():
    f = lambda x: (x[0] - 1) ** 2 + (x[1] - 2) ** 2 + x[0] * x[1]  # noqa: E731
    res = sqpkit.minimize(f, [0.3, 0], bounds=[(0.3, 0.3), (None, None)],
                          constraints={"type": "ineq", "fun": lambda x: 1.5 - x[0] - x[1]})
    assert res.success
    assert np.isnan(res.jac[0]) and np.isnan(res.bound_multipliers[0])
    assert res.jac[1] == pytest.approx(-1.3, abs=1e-6)


def test_nonfinite_exact_hessian_at_x0_is_an_error():
    with pytest.raises(sqpkit.ProblemDefinitionError, match="hess"):
        sqpkit.minimize(rosen, [-1.2, 1], jac=rosen_der, hess=lambda x: np.full((2, 2), np.nan))


@pytest.mark.parametrize("cb", [lambda: None, lambda x, state: None])
def test_callback_with_wrong_signature_is_rejected(cb):
    with pytest.raises(sqpkit.ProblemDefinitionError, match="callback"):
        sqpkit.minimize(rosen, [-1.2, 1], jac=rosen_der, callback=cb)


def test_callback_that_raises_is_wrapped():
    with pytest.raises(sqpkit.UserFunctionError, match="callback raised ZeroDivisionError"):
        sqpkit.minimize(rosen, [-1.2, 1], jac=rosen_der, callback=lambda x: 1 / 0)


def test_dict_constraint_hess_receives_args():
    con = {"type": "ineq", "fun": lambda x, a: a - x @ x, "jac": lambda x, a: -2 * x,
           "hess": lambda x, v, a: -2 * v[0] * np.eye(2), "args": (1.0,)}
    res = sqpkit.minimize(rosen, [0.0, 0.0], jac=rosen_der, hess=rosen_hess, constraints=con)
    assert res.success and res.x @ res.x == pytest.approx(1.0, abs=1e-7)


def test_numpy_scalar_options_are_accepted():
    res = sqpkit.minimize(rosen, [-1.2, 1], jac=rosen_der,
                          options={"tol": np.float32(1e-6), "max_time": np.float64(5.0)})
    assert res.success


@pytest.mark.parametrize("kwargs, match", [
    (dict(bounds=Bounds([0, 0, 0], [1, 1, 1])), "Bounds.lb"),
    (dict(bounds=[("a", 1), (0, 1)]), r"bounds\[0\]"),
    (dict(x0=["a", "b"]), "x0"),
    (dict(x0=[]), "x0"),
    (dict(constraints=LinearConstraint([[1, 1]], np.inf, np.inf)), "wrong infinity"),
])
def test_more_bad_inputs_name_the_argument(kwargs, match):
    args = dict(fun=F2, x0=[0.5, 0.5])
    args.update(kwargs)
    with pytest.raises(sqpkit.ProblemDefinitionError, match=match):
        sqpkit.minimize(**args)


# -- review of the faster iteration (stacked QP bounds, shared arrays, reused KKT measure) -------

def test_qpsolvers_backend_cannot_modify_the_sqp_step_bounds(monkeypatch):
    import qpsolvers

    from sqpkit.qp import QPData, make_backend

    real = qpsolvers.solve_problem

    def vandal(problem, **kwargs):  # as qpsolvers' hpipm wrapper does with infinite bounds
        for arr in (problem.lb, problem.ub, problem.h):
            if arr is not None:
                arr[np.isinf(arr)] = 0.0
        return real(problem, **kwargs)

    monkeypatch.setattr(qpsolvers, "solve_problem", vandal)
    lo = np.array([-np.inf, -1.0, -np.inf])
    up = np.array([1.0, np.inf, 2.0])
    qp = QPData.stacked(np.eye(2), np.array([1.0, -1.0]), np.array([[1.0, 1.0]]), lo, up)
    before = (lo.copy(), up.copy())
    make_backend("clarabel").solve(qp)
    np.testing.assert_array_equal(lo, before[0])
    np.testing.assert_array_equal(up, before[1])


def _complementarity_by_definition(mult, s_lo, s_up):
    """max |mult_i| * slack on the side mult_i acts on, 1 on an absent side (a loop)."""
    worst = 0.0
    for mu, lo, up in zip(mult, s_lo, s_up):
        slack = lo if mu > 0 else up
        worst = max(worst, abs(mu) * (1.0 if np.isinf(slack) else abs(slack)))
    return worst


@settings(max_examples=200, deadline=None)
@given(st.lists(st.tuples(st.sampled_from([-2.0, -1e-9, 0.0, 1e-9, 3.0]),
                          st.sampled_from([-np.inf, -1.0, 0.0]),
                          st.sampled_from([0.0, 2.0, np.inf])), min_size=1, max_size=12))
def test_kkt_complementarity_matches_its_definition(rows):
    # each entry: a multiplier, a lower and an upper bound of v = 0 (slacks lo - v, up - v);
    # zero multipliers on absent sides count 0, sign errors (non-zero on an absent side) whole
    from sqpkit.kkt import KKT, complementarity

    mult, lo, up = (np.array(col) for col in zip(*rows))
    assert complementarity(mult, lo, up) == _complementarity_by_definition(mult, lo, up)
    n = 1  # the first entry is a bound, the rest rows: the stacked multipliers give the same
    kkt = KKT(lo[n:], up[n:], lo[:n], up[:n])
    g, J = np.zeros(n), np.zeros((mult.size - n, n))
    k_split = kkt.at(g, J, mult[n:], mult[:n], lo, up)
    k_stacked = kkt.at(g, J, mult[n:], mult[:n], lo, up, mult)
    assert k_split == k_stacked
    assert k_split["complementarity"] == _complementarity_by_definition(mult, lo, up)


def test_scaled_violation_of_rows_and_bounds():
    from sqpkit.kkt import scaled_violation

    # row 2.0 above its upper bound 1.0 (relative to max(1, 1)); x = -3 below lb = -2 by 1 (/ 2)
    worst, rel = scaled_violation(np.array([2.0]), np.array([0.0]), np.array([1.0]),
                                  np.array([-3.0]), np.array([-2.0]), np.array([np.inf]))
    assert (worst, rel) == (1.0, 1.0)
    assert scaled_violation(np.array([0.5]), np.array([0.0]), np.array([1.0]),
                            np.array([-3.0]), np.array([-4.0]), np.array([np.inf])) == (0.0, 0.0)
    assert scaled_violation(np.zeros(0), np.zeros(0), np.zeros(0), np.array([-6.0]),
                            np.array([-2.0]), np.array([np.inf])) == (4.0, 2.0)


@pytest.mark.parametrize("name", ["hs012", "hs031", "hs033", "hs061", "hs063", "hs064"])
def test_a_block_bfgs_on_the_dense_path_solves_instead_of_raising(name):
    """A user's BlockBFGS (a sparse matrix) on the dense path: its elastic QP used to raise
    ValueError while building its dense matrix (these six problems take an elastic step)."""
    import warnings

    from sqpkit.testing.catalogue import get

    import sqpkit.testing.hs  # noqa: F401  (registers the HS problems)

    p = get(name)
    kw = p.scipy_kwargs()
    prob = sqpkit.Problem(kw["fun"], p.n, jac=kw.get("jac"), bounds=kw.get("bounds"),
                          constraints=kw.get("constraints", []))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        res = sqpkit.SQP(hessian=sqpkit.BlockBFGS(), sparse=False).solve(prob, kw["x0"])
    assert res.status is sqpkit.Status.SUCCESS
    assert res.fun == pytest.approx(p.f_star, rel=1e-8, abs=1e-8)
