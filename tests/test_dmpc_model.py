"""Kinematic model (eqs. 4 and 14), its Jacobians and the closed-form rollout."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dmpc.model import (
    continuous_dynamics,
    discrete_step,
    jacobians,
    rollout,
    rollout_sensitivity,
    rotation,
    wrap_angle,
)

finite = st.floats(-3.0, 3.0, allow_nan=False)
TS = 0.1


def _fd_jac(f, x, h=1e-6):
    x = np.asarray(x, dtype=float)
    cols = [(f(x + h * e) - f(x - h * e)) / (2 * h) for e in np.eye(x.size)]
    return np.stack(cols, axis=-1)


def test_continuous_model_is_eq4():
    x = np.array([1.0, -2.0, np.pi / 2])
    u = np.array([1.0, 0.5, 0.3])
    # heading +y: body x maps to world +y, body y to world -x
    np.testing.assert_allclose(continuous_dynamics(x, u), [-0.5, 1.0, 0.3], atol=1e-15)
    np.testing.assert_allclose(rotation(np.pi / 2) @ u, continuous_dynamics(x, u), atol=1e-15)


def test_discrete_model_is_eq14():
    x = np.array([0.2, 0.1, 0.7])
    u = np.array([0.4, -0.3, 1.1])
    np.testing.assert_allclose(discrete_step(x, u, TS), x + TS * rotation(x[2]) @ u)


def test_model_is_vectorised():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(4, 5, 3))
    U = rng.normal(size=(4, 5, 3))
    out = discrete_step(X, U, TS)
    assert out.shape == (4, 5, 3)
    np.testing.assert_allclose(out[2, 3], discrete_step(X[2, 3], U[2, 3], TS))


@settings(max_examples=50, deadline=None)
@given(st.lists(finite, min_size=6, max_size=6))
def test_jacobians_match_finite_differences(v):
    x, u = np.array(v[:3]), np.array(v[3:])
    A, B = jacobians(x, u, TS)
    np.testing.assert_allclose(A, _fd_jac(lambda z: discrete_step(z, u, TS), x), atol=1e-8)
    np.testing.assert_allclose(B, _fd_jac(lambda w: discrete_step(x, w, TS), u), atol=1e-8)


def test_rollout_equals_recursion_and_keeps_heading_continuous():
    rng = np.random.default_rng(1)
    x0 = np.array([0.5, -0.5, 3.0])
    U = rng.uniform(-1.5, 1.5, size=(20, 3))
    U[:, 2] = 2.0  # spin: the heading passes pi and must not be wrapped
    X = rollout(x0, U, TS)
    ref = [x0]
    for u in U:
        ref.append(discrete_step(ref[-1], u, TS))
    np.testing.assert_allclose(X, np.array(ref), atol=1e-13)
    assert X[-1, 2] == pytest.approx(3.0 + 20 * TS * 2.0)


@settings(max_examples=25, deadline=None)
@given(st.integers(1, 15), st.integers(0, 2**32 - 1))
def test_rollout_sensitivity_matches_finite_differences(Np, seed):
    rng = np.random.default_rng(seed)
    x0 = rng.normal(size=3)
    U = rng.uniform(-1.5, 1.5, size=(Np, 3))
    S = rollout_sensitivity(x0, U, TS)
    Sf = _fd_jac(lambda v: rollout(x0, v.reshape(Np, 3), TS), U.ravel())
    assert S.shape == (Np + 1, 3, 3 * Np)
    np.testing.assert_allclose(S, Sf, atol=1e-8)


@given(st.floats(-1e3, 1e3, allow_nan=False))
def test_wrap_angle_range(a):
    w = wrap_angle(a)
    assert -np.pi <= w < np.pi
    assert np.isclose(np.cos(w), np.cos(a), atol=1e-9)
    assert np.isclose(np.sin(w), np.sin(a), atol=1e-9)
