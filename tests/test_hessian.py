"""Property tests of the Hessian approximations (hypothesis)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sqpkit import BFGS, SR1, convexify

finite = st.floats(-10, 10, allow_nan=False, allow_infinity=False)


def vectors(n):
    return arrays(np.float64, n, elements=finite)


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 6).flatmap(lambda n: st.tuples(vectors(n), vectors(n), vectors(n * n))))
def test_damped_bfgs_stays_positive_definite(data):
    s, y, M = data
    n = s.size
    if np.linalg.norm(s) < 1e-3:
        return
    M = M.reshape(n, n)
    B0 = M @ M.T + np.eye(n)
    h = BFGS()
    h.initialize(n, B0)
    what = h.update(s, y)  # y arbitrary: s^T y may be negative, damping must keep B > 0
    assert what in ("updated", "damped", "skipped")
    assert np.all(np.linalg.eigvalsh(h.B) > 0)
    np.testing.assert_allclose(h.B, h.B.T, atol=1e-9 * max(1.0, np.abs(h.B).max()))


@settings(max_examples=200, deadline=None)
@given(st.integers(2, 6).flatmap(lambda n: st.tuples(vectors(n), vectors(n * n))))
def test_bfgs_secant_condition_when_curvature_is_positive(data):
    s, M = data
    n = s.size
    if np.linalg.norm(s) < 1e-2:
        return
    M = M.reshape(n, n)
    A = M @ M.T + np.eye(n)  # y = A s has s^T y >= |s|^2 > 0.2 s^T B s for B = I
    y = A @ s
    h = BFGS(init_scale=1.0)
    h.initialize(n)
    if s @ y < 0.2 * s @ s:
        return
    assert h.update(s, y) == "updated"
    np.testing.assert_allclose(h.B @ s, y, rtol=1e-6, atol=1e-8 * np.abs(y).max())


def test_bfgs_damping_is_reported_and_secant_holds_for_damped_y():
    h = BFGS(init_scale=1.0)
    h.initialize(2)
    s = np.array([1.0, 0.0])
    y = np.array([-1.0, 0.5])  # negative curvature
    assert h.update(s, y) == "damped"
    assert np.all(np.linalg.eigvalsh(h.B) > 0)
    # Powell: s^T B+ s = s^T r = 0.2 s^T B s
    assert abs(s @ h.B @ s - 0.2) < 1e-12


@settings(max_examples=100, deadline=None)
@given(st.integers(2, 5).flatmap(lambda n: st.tuples(vectors(n), vectors(n))))
def test_sr1_secant_or_skip(data):
    s, y = data
    n = s.size
    h = SR1(init_scale=1.0)
    h.initialize(n)
    what = h.update(s, y)
    if what == "updated":
        np.testing.assert_allclose(h.B @ s, y, rtol=1e-6, atol=1e-6)
    assert np.all(np.linalg.eigvalsh(h.qp_matrix()) > 0)


@settings(max_examples=100, deadline=None)
@given(st.integers(1, 6).flatmap(lambda n: vectors(n * n)))
def test_convexify_is_positive_definite_and_keeps_pd_matrices(M):
    n = int(round(np.sqrt(M.size)))
    M = M.reshape(n, n)
    H = 0.5 * (M + M.T)
    C = convexify(H)
    assert np.all(np.linalg.eigvalsh(C) > 0)
    P = M @ M.T + np.eye(n)
    np.testing.assert_array_equal(convexify(P), 0.5 * (P + P.T))
