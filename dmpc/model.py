"""Kinematics of an omnidirectional (Mecanum / omni-wheel) mobile robot.

State ``x = [x, y, theta]`` (positions in [m] in the world frame, heading in [rad]); input
``u = [vx, vy, omega]`` with the linear velocities in [m/s] expressed in the robot's own frame and
the angular rate in [rad/s]. The heading is kept continuous (never wrapped) by the model; only
heading *errors* are wrapped to [-pi, pi), see :func:`wrap_angle`.

Continuous model, paper eq. (4)::

    xdot = R(theta) u,   R(theta) = [[cos, -sin, 0], [sin, cos, 0], [0, 0, 1]]

Discrete model (forward Euler), paper eq. (14)::

    x(k+1) = x(k) + Ts R(theta_k) u(k)

The functions accept leading batch dimensions (``x[..., 3]``, ``u[..., 3]``) and are vectorised.
"""

from __future__ import annotations

import numpy as np

__all__ = [
    "STATE_DIM",
    "INPUT_DIM",
    "wrap_angle",
    "rotation",
    "continuous_dynamics",
    "discrete_step",
    "jacobians",
    "rollout",
    "rollout_sensitivity",
]

STATE_DIM = 3
"""Number of states ``[x, y, theta]``."""
INPUT_DIM = 3
"""Number of inputs ``[vx, vy, omega]``."""


def wrap_angle(a):
    """Wrap angles in [rad] to [-pi, pi) (elementwise; scalars and arrays)."""
    return (np.asarray(a) + np.pi) % (2.0 * np.pi) - np.pi


def rotation(theta):
    """Body-to-world matrix R(theta) of eq. (4).

    Parameters
    ----------
    theta : float or ndarray, shape (...)
        Heading in [rad].

    Returns
    -------
    ndarray, shape (..., 3, 3)
    """
    theta = np.asarray(theta, dtype=float)
    c, s = np.cos(theta), np.sin(theta)
    R = np.zeros(theta.shape + (3, 3))
    R[..., 0, 0] = c
    R[..., 0, 1] = -s
    R[..., 1, 0] = s
    R[..., 1, 1] = c
    R[..., 2, 2] = 1.0
    return R


def continuous_dynamics(x, u):
    """Right-hand side of eq. (4): ``xdot = R(theta) u``.

    Parameters
    ----------
    x : array_like, shape (..., 3)
        State ``[x [m], y [m], theta [rad]]``.
    u : array_like, shape (..., 3)
        Input ``[vx [m/s], vy [m/s], omega [rad/s]]`` in the robot frame.

    Returns
    -------
    ndarray, shape (..., 3)
        ``[xdot [m/s], ydot [m/s], thetadot [rad/s]]`` in the world frame.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    c, s = np.cos(x[..., 2]), np.sin(x[..., 2])
    out = np.empty(np.broadcast_shapes(x.shape, u.shape))
    out[..., 0] = c * u[..., 0] - s * u[..., 1]
    out[..., 1] = s * u[..., 0] + c * u[..., 1]
    out[..., 2] = u[..., 2]
    return out


def discrete_step(x, u, Ts):
    """Discrete model eq. (14): ``x(k+1) = x(k) + Ts R(theta_k) u(k)``.

    Parameters
    ----------
    x : array_like, shape (..., 3)
        State at step k (``[m, m, rad]``).
    u : array_like, shape (..., 3)
        Input at step k (``[m/s, m/s, rad/s]``, robot frame).
    Ts : float
        Sampling time in [s].

    Returns
    -------
    ndarray, shape (..., 3)
        State at step k+1.
    """
    return np.asarray(x, dtype=float) + Ts * continuous_dynamics(x, u)


def jacobians(x, u, Ts):
    """Jacobians of the discrete model, ``A_k = df/dx`` and ``B_k = df/du`` (algorithm step 9.2).

    Parameters
    ----------
    x : array_like, shape (3,)
        Linearisation state (``[m, m, rad]``).
    u : array_like, shape (3,)
        Linearisation input (``[m/s, m/s, rad/s]``).
    Ts : float
        Sampling time in [s].

    Returns
    -------
    A : ndarray, shape (3, 3)
        ``I + Ts dR/dtheta u e_3^T``.
    B : ndarray, shape (3, 3)
        ``Ts R(theta)``.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    c, s = np.cos(x[2]), np.sin(x[2])
    A = np.eye(3)
    A[0, 2] = Ts * (-s * u[0] - c * u[1])
    A[1, 2] = Ts * (c * u[0] - s * u[1])
    B = Ts * rotation(x[2])
    return A, B


def rollout(x0, U, Ts):
    """Predicted states over the horizon, in closed form (no Python loop).

    With ``theta_k = theta_0 + Ts * sum_{m<k} omega_m`` the positions are a cumulative sum,
    ``p_k = p_0 + Ts * sum_{m<k} R2(theta_m) v_m`` (R2 the planar rotation), which is exactly the
    recursion of eq. (14).

    Parameters
    ----------
    x0 : array_like, shape (3,)
        Initial state (``[m, m, rad]``).
    U : array_like, shape (Np, 3)
        Input sequence (``[m/s, m/s, rad/s]`` per row, robot frame).
    Ts : float
        Sampling time in [s].

    Returns
    -------
    ndarray, shape (Np + 1, 3)
        States ``x(0) = x0, x(1), ..., x(Np)``.
    """
    x0 = np.asarray(x0, dtype=float)
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    Np = U.shape[0]
    X = np.empty((Np + 1, 3))
    X[0] = x0
    np.cumsum(U[:, 2], out=X[1:, 2])
    X[1:, 2] *= Ts
    X[1:, 2] += x0[2]
    th = X[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    np.cumsum(c * U[:, 0] - s * U[:, 1], out=X[1:, 0])
    np.cumsum(s * U[:, 0] + c * U[:, 1], out=X[1:, 1])
    X[1:, :2] *= Ts
    X[1:, :2] += x0[:2]
    return X


def rollout_sensitivity(x0, U, Ts, X=None):
    """Derivative of the rollout with respect to the input sequence, in closed form.

    Parameters
    ----------
    x0 : array_like, shape (3,)
        Initial state (``[m, m, rad]``).
    U : array_like, shape (Np, 3)
        Input sequence (robot frame).
    Ts : float
        Sampling time in [s].
    X : ndarray, shape (Np + 1, 3), optional
        The rollout, if already computed.

    Returns
    -------
    ndarray, shape (Np + 1, 3, Np * 3)
        ``S[k, a, 3*m + b] = d x_a(k) / d u_b(m)``; zero for ``m >= k``.
    """
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    Np = U.shape[0]
    if X is None:
        X = rollout(x0, U, Ts)
    th = X[:-1, 2]
    c, s = np.cos(th), np.sin(th)
    # q_m = dR2/dtheta(theta_m) v_m, and its cumulative sum Qcum_k = sum_{l<k} q_l
    q = np.stack((-s * U[:, 0] - c * U[:, 1], c * U[:, 0] - s * U[:, 1]), axis=1)
    Qcum = np.zeros((Np + 1, 2))
    np.cumsum(q, axis=0, out=Qcum[1:])
    mask = np.arange(Np)[None, :] < np.arange(Np + 1)[:, None]  # (k, m): m < k
    S = np.zeros((Np + 1, 3, Np, 3))
    R2 = np.stack((np.stack((c, -s), axis=1), np.stack((s, c), axis=1)), axis=1)  # (m, a, b)
    S[:, :2, :, :2] = Ts * mask[:, None, :, None] * R2.transpose(1, 0, 2)[None]
    # dp_k / domega_m = Ts^2 (Qcum_k - Qcum_{m+1}) for m < k
    dpw = Ts * Ts * (Qcum[:, None, :] - Qcum[None, 1:, :]) * mask[:, :, None]  # (k, m, a)
    S[:, :2, :, 2] = dpw.transpose(0, 2, 1)
    S[:, 2, :, 2] = Ts * mask
    return S.reshape(Np + 1, 3, Np * 3)
