"""The SQP on the whole problem catalogue: every installed QP backend x derivative mode x
Hessian mode, asserting the known optimum, the multipliers and the KKT conditions.

Known failures are listed in KNOWN, one exact key each with the reason; they run as strict
xfails, so that a fix fails the suite (remove the key) as a new failure does.
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import sqpkit
from sqpkit import Status
from sqpkit.testing import PROBLEMS

from conftest import BACKENDS

FEASIBLE = [name for name, p in PROBLEMS.items() if p.feasible]
INFEASIBLE = [name for name, p in PROBLEMS.items() if not p.feasible]
MODES = [(j, h) for h in ("bfgs", "exact") for j in ("analytic", "2-point", "3-point")]

# Reasons of the known failures (one place each, keys below).
_R0 = ("objective flat to 1e-5: KKT at tol 1e-6 holds 1.1e-8 above f* = 0, outside the test's "
      "1e-8 absolute band")
_R1 = ("degenerate (constraint parallel to an active bound): interior-point steps stall 1.5e-6 "
      "above f*")
_R2 = ("from x0 the SQP stops at a non-minimising KKT point (f = -4), as SLSQP does")
_R3 = ("forward differences and inexact ADMM steps: the line search fails near the optimum")
_R4 = ("forward differences and inexact interior-point steps: the line search fails near the "
      "optimum")
_R5 = ("singular minimiser with forward differences: stalls at violation 2e-6")
_R6 = ("exact Hessian reaches a non-minimising KKT point (f = 0)")
_R7 = ("forward differences and SCS's inexact steps: the line search fails")
_R8 = ("exact Hessian: badly scaled (x ~ 1e4), stalls infeasible")
_R9 = ("interior-point multipliers of a degenerate linearisation are huge and drive the penalty "
      "up; SQP stalls")
_R10 = ("singular minimiser, forward differences and inexact QP steps: the line search fails")

#: Known failures, each an exact (problem, jac, hessian, backend) key with its reason. Every one
#: still runs, as a strict xfail: a fix shows up as an unexpected pass (a failure of the suite)
#: and a new failure as a failure. Re-check this list whenever the algorithm changes.
KNOWN: dict[tuple[str, str, str, str], str] = {
    ('hs003', '2-point', 'bfgs', 'highs'): _R0,
    ('hs003', '2-point', 'exact', 'highs'): _R0,
    ('hs003', '3-point', 'bfgs', 'highs'): _R0,
    ('hs003', '3-point', 'exact', 'highs'): _R0,
    ('hs003', 'analytic', 'bfgs', 'highs'): _R0,
    ('hs003', 'analytic', 'exact', 'highs'): _R0,
    ('hs030', '2-point', 'exact', 'piqp'): _R1,
    ('hs030', '3-point', 'exact', 'piqp'): _R1,
    ('hs030', 'analytic', 'exact', 'piqp'): _R1,
    ('hs033', '2-point', 'bfgs', 'daqp'): _R2,
    ('hs033', '2-point', 'bfgs', 'ecos'): _R2,
    ('hs033', '2-point', 'bfgs', 'highs'): _R2,
    ('hs033', '2-point', 'bfgs', 'osqp'): _R2,
    ('hs033', '2-point', 'bfgs', 'qpalm'): _R2,
    ('hs033', '2-point', 'bfgs', 'quadprog'): _R2,
    ('hs033', '2-point', 'bfgs', 'scs'): _R2,
    ('hs033', '2-point', 'exact', 'daqp'): _R2,
    ('hs033', '2-point', 'exact', 'highs'): _R2,
    ('hs033', '2-point', 'exact', 'osqp'): _R2,
    ('hs033', '2-point', 'exact', 'qpalm'): _R2,
    ('hs033', '2-point', 'exact', 'quadprog'): _R2,
    ('hs033', '2-point', 'exact', 'scs'): _R2,
    ('hs033', '3-point', 'bfgs', 'daqp'): _R2,
    ('hs033', '3-point', 'bfgs', 'ecos'): _R2,
    ('hs033', '3-point', 'bfgs', 'highs'): _R2,
    ('hs033', '3-point', 'bfgs', 'osqp'): _R2,
    ('hs033', '3-point', 'bfgs', 'qpalm'): _R2,
    ('hs033', '3-point', 'bfgs', 'quadprog'): _R2,
    ('hs033', '3-point', 'bfgs', 'scs'): _R2,
    ('hs033', '3-point', 'exact', 'highs'): _R2,
    ('hs033', '3-point', 'exact', 'osqp'): _R2,
    ('hs033', '3-point', 'exact', 'scs'): _R2,
    ('hs033', 'analytic', 'bfgs', 'daqp'): _R2,
    ('hs033', 'analytic', 'bfgs', 'ecos'): _R2,
    ('hs033', 'analytic', 'bfgs', 'highs'): _R2,
    ('hs033', 'analytic', 'bfgs', 'osqp'): _R2,
    ('hs033', 'analytic', 'bfgs', 'qpalm'): _R2,
    ('hs033', 'analytic', 'bfgs', 'quadprog'): _R2,
    ('hs033', 'analytic', 'bfgs', 'scs'): _R2,
    ('hs033', 'analytic', 'exact', 'daqp'): _R2,
    ('hs033', 'analytic', 'exact', 'highs'): _R2,
    ('hs033', 'analytic', 'exact', 'osqp'): _R2,
    ('hs033', 'analytic', 'exact', 'qpalm'): _R2,
    ('hs033', 'analytic', 'exact', 'quadprog'): _R2,
    ('hs033', 'analytic', 'exact', 'scs'): _R2,
    ('hs046', '2-point', 'exact', 'clarabel'): _R5,
    ('hs046', '2-point', 'exact', 'cvxopt'): _R5,
    ('hs046', '2-point', 'exact', 'daqp'): _R5,
    ('hs046', '2-point', 'exact', 'ecos'): _R5,
    ('hs046', '2-point', 'exact', 'highs'): _R5,
    ('hs046', '2-point', 'exact', 'osqp'): _R5,
    ('hs046', '2-point', 'exact', 'piqp'): _R5,
    ('hs046', '2-point', 'exact', 'qpalm'): _R5,
    ('hs046', '2-point', 'exact', 'quadprog'): _R5,
    ('hs046', '2-point', 'exact', 'scs'): _R5,
    ('hs056', 'analytic', 'exact', 'piqp'): _R6,
    ('hs104', '2-point', 'exact', 'scs'): _R7,
    ('hs106', '2-point', 'exact', 'clarabel'): _R8,
    ('hs106', '2-point', 'exact', 'cvxopt'): _R8,
    ('hs106', '2-point', 'exact', 'daqp'): _R8,
    ('hs106', '2-point', 'exact', 'ecos'): _R8,
    ('hs106', '2-point', 'exact', 'highs'): _R8,
    ('hs106', '2-point', 'exact', 'osqp'): _R8,
    ('hs106', '2-point', 'exact', 'piqp'): _R8,
    ('hs106', '2-point', 'exact', 'qpalm'): _R8,
    ('hs106', '2-point', 'exact', 'quadprog'): _R8,
    ('hs106', '2-point', 'exact', 'scs'): _R8,
    ('hs106', '3-point', 'exact', 'clarabel'): _R8,
    ('hs106', '3-point', 'exact', 'cvxopt'): _R8,
    ('hs106', '3-point', 'exact', 'daqp'): _R8,
    ('hs106', '3-point', 'exact', 'ecos'): _R8,
    ('hs106', '3-point', 'exact', 'highs'): _R8,
    ('hs106', '3-point', 'exact', 'osqp'): _R8,
    ('hs106', '3-point', 'exact', 'piqp'): _R8,
    ('hs106', '3-point', 'exact', 'qpalm'): _R8,
    ('hs106', '3-point', 'exact', 'quadprog'): _R8,
    ('hs106', '3-point', 'exact', 'scs'): _R8,
    ('hs106', 'analytic', 'exact', 'clarabel'): _R8,
    ('hs106', 'analytic', 'exact', 'cvxopt'): _R8,
    ('hs106', 'analytic', 'exact', 'daqp'): _R8,
    ('hs106', 'analytic', 'exact', 'ecos'): _R8,
    ('hs106', 'analytic', 'exact', 'highs'): _R8,
    ('hs106', 'analytic', 'exact', 'osqp'): _R8,
    ('hs106', 'analytic', 'exact', 'piqp'): _R8,
    ('hs106', 'analytic', 'exact', 'qpalm'): _R8,
    ('hs106', 'analytic', 'exact', 'quadprog'): _R8,
    ('hs106', 'analytic', 'exact', 'scs'): _R8,
    ('hs108', '2-point', 'bfgs', 'clarabel'): _R9,
    ('hs108', '3-point', 'bfgs', 'clarabel'): _R9,
    ('hs108', 'analytic', 'bfgs', 'clarabel'): _R9,
}

_R11 = ("which KKT point the exact-Hessian iteration reaches on hs056 (the minimiser f* = -3.456, "
        "the non-minimising one at f = 0, or neither within max_iter: ~120 iterations) depends on "
        "the CPU's floating-point kernels")
_R12 = ("forward differences and inexact QP steps near the optimum: whether the line search "
        "fails depends on the CPU's floating-point kernels")

#: Outcomes that differ between machines with the same code and the same packages: seen to pass
#: on one and fail on the other of an Intel Xeon (the machine KNOWN was made on) and an AMD EPYC
#: (2026-12-18), with identical iterates before and after every change on each machine. They run
#: as non-strict xfails, like UNSTABLE; every other key stays strict.
CPU_DEPENDENT: dict[tuple[str, str, str, str], str] = {
    ('hs056', '2-point', 'exact', 'daqp'): _R11,
    ('hs056', 'analytic', 'exact', 'daqp'): _R11,
    ('hs056', '3-point', 'exact', 'ecos'): _R11,
    ('hs056', '3-point', 'exact', 'highs'): _R11,
    ('hs056', '3-point', 'exact', 'qpalm'): _R11,
    ('hs056', '2-point', 'exact', 'clarabel'): _R11,
    ('hs056', '3-point', 'exact', 'cvxopt'): _R11,
    ('hs056', 'analytic', 'exact', 'quadprog'): _R11,
    ('hs056', '3-point', 'exact', 'quadprog'): _R11,
    ('hs038', '2-point', 'bfgs', 'osqp'): _R12,
    ('hs038', '2-point', 'bfgs', 'piqp'): _R12,
}

#: proxqp's answers depend on the memory layout of its inputs (the same solve from the same
#: start differs in the last digits from one process to another, and changed status with the
#: `history` option on or off), so its pass/fail near a tolerance is not reproducible: these
#: cases run as non-strict xfails (an XPASS is reported, not failed).
UNSTABLE: dict[tuple[str, str, str, str], str] = {
    ('hs026', '2-point', 'exact', 'proxqp'): _R10,
    ('hs033', '2-point', 'bfgs', 'proxqp'): _R2,
    ('hs033', '2-point', 'exact', 'proxqp'): _R2,
    ('hs033', '3-point', 'bfgs', 'proxqp'): _R2,
    ('hs033', 'analytic', 'bfgs', 'proxqp'): _R2,
    ('hs033', 'analytic', 'exact', 'proxqp'): _R2,
    ('hs033', '3-point', 'exact', 'proxqp'): _R2,
    ('hs046', '2-point', 'exact', 'proxqp'): _R5,
    ('hs056', 'analytic', 'exact', 'proxqp'): _R6,
    ('hs106', '2-point', 'exact', 'proxqp'): _R8,
    ('hs106', '3-point', 'exact', 'proxqp'): _R8,
    ('hs106', 'analytic', 'exact', 'proxqp'): _R8,
    ('hs056', '2-point', 'exact', 'proxqp'): _R6,
    ('hs056', '3-point', 'exact', 'proxqp'): _R6,
    ('hs035', '3-point', 'bfgs', 'proxqp'): ("forward differences and proxqp's inexact steps: "
                                             "the line search fails near the optimum"),
}


#: Singular minimisers (zero curvature along some direction): x is determined only to a root of
#: the objective's accuracy, and convergence is linear, so the stall test may end the run.
SINGULAR = {"powell_singular", "hs026", "hs046", "hs049"}


def _cases():
    for name in FEASIBLE:
        for backend in BACKENDS:
            for jac, hess in MODES:
                key = (name, jac, hess, backend)
                marks = []
                if key in KNOWN:
                    marks = [pytest.mark.xfail(strict=True, reason=KNOWN[key])]
                elif key in UNSTABLE or key in CPU_DEPENDENT:
                    reason = UNSTABLE.get(key) or CPU_DEPENDENT[key]
                    marks = [pytest.mark.xfail(strict=False, reason=reason)]
                yield pytest.param(*key, marks=marks, id="-".join(key))


def _solve(p, jac, hess, backend):
    kw = p.scipy_kwargs(jac=jac, hess=hess == "exact", fd_strings=jac != "analytic")
    if hess != "exact":
        kw["hess"] = hess
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # x0 outside the bounds, on purpose
        return sqpkit.minimize(**kw, qp_solver=backend)


def _check(p, res, jac):
    fd = jac != "analytic"
    lenient = fd or "degenerate" in p.tags or p.name in SINGULAR
    ok_status = (Status.SUCCESS, Status.SMALL_STEP) if lenient else (Status.SUCCESS,)
    if "degenerate" in p.tags or p.name in SINGULAR:  # LICQ may fail at the point: said so
        ok_status += (Status.DEGENERATE,)
    assert res.status in ok_status, f"{p.name}: {res.status.name} {res.message}"
    assert p.violation(res.x) <= 1e-6, f"{p.name}: violation {p.violation(res.x):.2e}"
    assert p.is_optimal_value(res.fun, rtol=1e-6, local=True), (
        f"{p.name}: f = {res.fun!r}, f* = {p.f_star!r}")
    # KKT, recomputed here from the catalogue's exact derivatives and the returned multipliers
    g = p.gradient(res.x)
    r = g - res.bound_multipliers
    kinds = [k for k, m in (("eq", p.m_eq), ("ineq", p.m_ineq)) if m]
    for kind, lam in zip(kinds, res.multipliers):
        r = r - p.jacobian(kind, res.x).T @ lam
        if kind == "ineq":
            assert np.all(lam >= -1e-6), f"{p.name}: negative inequality multiplier {lam.min()}"
    scale = max(1.0, float(np.max(np.abs(g))))
    if res.status is Status.SUCCESS:
        assert np.max(np.abs(r)) <= (1e-3 if fd else 1e-5) * scale, (
            f"{p.name}: stationarity {np.max(np.abs(r)):.2e}")
    if p.x_star is not None and not ({"multimodal", "degenerate"} & p.tags) \
            and p.name not in SINGULAR:
        np.testing.assert_allclose(res.x, p.x_star, atol=1e-3 * (1 + np.abs(p.x_star).max()))
    if (p.lam_star and not fd and res.status is Status.SUCCESS and "degenerate" not in p.tags
            and "multimodal" not in p.tags):
        for kind, lam in zip(kinds, res.multipliers):
            if kind in p.lam_star:
                np.testing.assert_allclose(lam, p.lam_star[kind], rtol=1e-3, atol=1e-4)
        if "z" in p.lam_star:
            np.testing.assert_allclose(res.bound_multipliers, p.lam_star["z"], rtol=1e-3,
                                       atol=1e-4)


@pytest.mark.parametrize("name, jac, hess, backend", list(_cases()))
def test_every_backend(name, jac, hess, backend):
    p = PROBLEMS[name]
    _check(p, _solve(p, jac, hess, backend), jac)


def test_known_failure_keys_exist():
    """Every key names a catalogue problem, a mode and a backend (no stale or wildcard keys)."""
    for name, jac, hess, backend in [*KNOWN, *UNSTABLE, *CPU_DEPENDENT]:
        assert name in FEASIBLE and (jac, hess) in MODES and isinstance(backend, str)
    assert not (set(KNOWN) & set(CPU_DEPENDENT)) and not (set(UNSTABLE) & set(CPU_DEPENDENT))


@pytest.mark.parametrize("name", INFEASIBLE)
def test_infeasible_problems_end_infeasible(name):
    p = PROBLEMS[name]
    res = _solve(p, "analytic", "bfgs", None)
    assert res.status is Status.INFEASIBLE and not res.success
    assert p.violation(res.x) > 1e-3


def test_maratos_converges_superlinearly_with_second_order_correction():
    p = PROBLEMS["maratos"]
    kw = p.scipy_kwargs(jac="analytic", hess=True)
    res = sqpkit.minimize(**kw, options={"history": True})
    assert res.success and res.nit <= 8
    assert any(h["soc"] for h in res.history)  # the correction was needed and used
    assert res.multipliers[0] == pytest.approx([1.5], abs=1e-8)
    no_soc = sqpkit.minimize(**kw, options={"second_order_correction": False, "history": True})
    assert no_soc.nit > res.nit  # Maratos effect without it: short steps
