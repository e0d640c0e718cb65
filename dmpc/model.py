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
    recursion of eq. (14). Positions are handled as complex numbers ``z = x + i y`` internally,
    so that ``R2(theta) v = exp(i theta) (vx + i vy)``.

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
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    return _rollout_parts(np.asarray(x0, dtype=float), U, float(Ts))[0]


def _rollout_parts(x0: np.ndarray, U: np.ndarray, Ts: float):
    """Rollout and its by-products: ``X (K, 3)``, ``E = Ts exp(i theta_m) (Np,)``, ``z (K,)``."""
    K = U.shape[0] + 1
    X = np.empty((K, 3))
    th = X[:, 2]
    th[0] = 0.0
    np.cumsum(U[:, 2], out=th[1:])
    th *= Ts
    th += x0[2]
    E = np.exp(1j * th[:-1])
    E *= Ts
    z = np.empty(K, dtype=complex)
    z[0] = 0.0
    np.cumsum(E * (U[:, 0] + 1j * U[:, 1]), out=z[1:])
    z += complex(x0[0], x0[1])
    X[:, 0] = z.real
    X[:, 1] = z.imag
    return X, E, z


_MASKS: dict = {}


def _mask(Np: int) -> np.ndarray:
    """``M[k, m] = 1.0 if m < k`` for k = 0..Np, m = 0..Np-1 (cached per Np)."""
    M = _MASKS.get(Np)
    if M is None:
        M = (np.arange(Np)[None, :] < np.arange(Np + 1)[:, None]).astype(float)
        M.setflags(write=False)
        _MASKS[Np] = M
    return M


def rollout_sensitivity(x0, U, Ts, X=None):
    """Derivative of the rollout with respect to the input sequence, in closed form.

    With ``z = x + i y`` and ``E_m = Ts exp(i theta_m)``: ``dz_k/dvx_m = E_m``,
    ``dz_k/dvy_m = i E_m``, ``dz_k/domega_m = i Ts (z_k - z_{m+1})`` and
    ``dtheta_k/domega_m = Ts``, all for ``m < k`` (zero otherwise).

    Parameters
    ----------
    x0 : array_like, shape (3,)
        Initial state (``[m, m, rad]``).
    U : array_like, shape (Np, 3)
        Input sequence (robot frame).
    Ts : float
        Sampling time in [s].
    X : ignored
        Kept for backward compatibility.

    Returns
    -------
    ndarray, shape (Np + 1, 3, Np * 3)
        ``S[k, a, 3*m + b] = d x_a(k) / d u_b(m)``; zero for ``m >= k``.
    """
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    _, E, z = _rollout_parts(np.asarray(x0, dtype=float), U, float(Ts))
    return _sensitivity(E, z, float(Ts), U.shape[0])


def _sensitivity(E: np.ndarray, z: np.ndarray, Ts: float, Np: int) -> np.ndarray:
    M = _mask(Np)
    S = np.zeros((Np + 1, 3, Np, 3))
    P = M * E
    S[:, 0, :, 0] = P.real
    S[:, 1, :, 0] = P.imag
    S[:, 0, :, 1] = -P.imag
    S[:, 1, :, 1] = P.real
    D = (z[:, None] - z[None, 1:]) * M
    D *= 1j * Ts
    S[:, 0, :, 2] = D.real
    S[:, 1, :, 2] = D.imag
    S[:, 2, :, 2] = Ts * M
    return S.reshape(Np + 1, 3, Np * 3)
