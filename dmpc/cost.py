"""The local DMPC cost (paper eqs. 13, 16, 22), its adjoint gradient and Gauss-Newton Hessian,
and the collision-avoidance constraint, all evaluated through the closed-form rollout.

Decision variable: the input sequence ``U = [u(0), ..., u(Np-1)]`` flattened row-major,
``x = U.ravel()`` of length ``n = 3 Np`` (``u = [vx [m/s], vy [m/s], omega [rad/s]]``).

The cost is a sum of squares::

    J(U) = sum_t sum_{k=0}^{Np} e_tk^T W_tk e_tk  +  sum_{k=0}^{Np-1} u_k^T R u_k  (+ penalty)

with ``e_tk = x(k) - g_tk`` (heading component wrapped to [-pi, pi)) for a list of *terms* t:
the tracking term (targets ``x_ref(k)``, weights ``Q`` for k < Np and ``Qf`` at k = Np) and one
consensus term per neighbour j (targets ``x_hat_j(k) + offset_ij(k)``, weight ``Qc`` for k < Np,
zero at k = Np). ``x(0)`` is fixed, so its terms are constants, kept so the value equals eq. (13).

Everything is vectorised over the horizon and over the terms; the rollout is cached so that the
value, gradient, constraint and Hessian calls at the same ``x`` share it.
"""

from __future__ import annotations

from typing import Optional

import numpy as np

from .model import rollout, rollout_sensitivity

__all__ = ["Rollout", "LocalCost", "CollisionConstraint"]


def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


class _Eval:
    """Cached quantities at one point ``x``."""

    __slots__ = ("U", "X", "c", "s", "S")

    def __init__(self, U, X):
        self.U = U
        self.X = X
        th = X[:-1, 2]
        self.c = np.cos(th)
        self.s = np.sin(th)
        self.S = None


class Rollout:
    """Cached closed-form rollout ``x(k)`` of one robot from ``x0`` under the inputs ``x``.

    Parameters
    ----------
    x0 : array_like, shape (3,)
        Current state ``[m, m, rad]``.
    Ts : float
        Sampling time in [s].
    Np : int
        Horizon length in steps.
    sensitivity : {'analytic', 'fd'}
        How :meth:`sensitivity` is computed: closed form (default) or forward differences of
        the rollout (used with ``gradient='fd'`` so that no analytic derivative is involved).
    fd_step : float
        Forward-difference step in [input units] for ``sensitivity='fd'``.
    """

    def __init__(self, x0, Ts: float, Np: int, sensitivity: str = "analytic", fd_step: float = 1e-7):
        self.x0 = np.array(x0, dtype=float)
        self.Ts = float(Ts)
        self.Np = int(Np)
        self.n = 3 * self.Np
        self.sensitivity_mode = sensitivity
        self.fd_step = fd_step
        self._key: Optional[bytes] = None
        self._ev: Optional[_Eval] = None
        self.n_rollouts = 0

    def at(self, x) -> _Eval:
        """Rollout at ``x`` (cached: recomputed only when ``x`` changes)."""
        x = np.asarray(x, dtype=float)
        key = x.tobytes()
        if key != self._key:
            U = x.reshape(self.Np, 3).copy()
            self._ev = _Eval(U, rollout(self.x0, U, self.Ts))
            self._key = key
            self.n_rollouts += 1
        return self._ev  # type: ignore[return-value]

    def states(self, x) -> np.ndarray:
        """Predicted states, shape (Np + 1, 3)."""
        return self.at(x).X

    def sensitivity(self, x) -> np.ndarray:
        """``dX/dx``, shape (Np + 1, 3, n) (see :func:`dmpc.model.rollout_sensitivity`)."""
        ev = self.at(x)
        if ev.S is None:
            if self.sensitivity_mode == "fd":
                h = self.fd_step
                base = ev.X
                S = np.empty((self.Np + 1, 3, self.n))
                xf = np.asarray(x, dtype=float).copy()
                for j in range(self.n):
                    xj = xf[j]
                    xf[j] = xj + h
                    S[:, :, j] = (rollout(self.x0, xf.reshape(self.Np, 3), self.Ts) - base) / h
                    xf[j] = xj
                ev.S = S
            else:
                ev.S = rollout_sensitivity(self.x0, ev.U, self.Ts, ev.X)
        return ev.S


class LocalCost:
    """Sum-of-squares horizon cost of one robot (eqs. 13/22 plus an optional collision penalty).

    Parameters
    ----------
    rollout : Rollout
        The robot's cached rollout.
    targets : ndarray, shape (T, Np + 1, 3)
        Target state of each term at each step ``[m, m, rad]``.
    weights : ndarray, shape (T, Np + 1, 3, 3)
        Symmetric positive semi-definite weight of each term at each step (zero to switch off).
    R : ndarray, shape (3, 3)
        Input weight of the effort term ``u^T R u`` (``[1/(m/s)^2]`` and ``[1/(rad/s)^2]``).
    others : ndarray, shape (m, 2), optional
        Collision penalty: predicted positions of other robots in [m], one per penalty row.
    other_steps : ndarray of int, shape (m,), optional
        Horizon step (1..Np) of each penalty row.
    d_safe : float
        Safety distance in [m] of the penalty.
    penalty_weight : float
        Weight of the penalty ``w * max(0, d_safe - ||p_i(k) - p_j(k)||)^2`` in [1/m^2].
    """

    def __init__(
        self,
        rollout: Rollout,
        targets: np.ndarray,
        weights: np.ndarray,
        R: np.ndarray,
        others: Optional[np.ndarray] = None,
        other_steps: Optional[np.ndarray] = None,
        d_safe: float = 0.0,
        penalty_weight: float = 0.0,
    ):
        self.rollout = rollout
        self.targets = np.asarray(targets, dtype=float)
        self.weights = np.asarray(weights, dtype=float)
        self.R = np.asarray(R, dtype=float)
        self.R2 = self.R + self.R.T
        self.Wsum = self.weights.sum(axis=0)  # (K, 3, 3), Gauss-Newton curvature of the states
        self.n = rollout.n
        self._Hu = np.kron(np.eye(rollout.Np), self.R2)
        if others is None or len(others) == 0 or penalty_weight <= 0:
            self.others = None
        else:
            self.others = np.asarray(others, dtype=float).reshape(-1, 2)
            self.other_steps = np.asarray(other_steps, dtype=int)
        self.d_safe = float(d_safe)
        self.penalty_weight = float(penalty_weight)
        self._gkey: Optional[bytes] = None
        self._gX: Optional[np.ndarray] = None
        self._f = 0.0
        self._pen = None

    # ------------------------------------------------------------------ value
    def _state_terms(self, x):
        """Value of the state terms and ``dJ/dX`` (K, 3) at ``x`` (cached)."""
        key = np.asarray(x, dtype=float).tobytes()
        if key == self._gkey:
            return self._f, self._gX, self._pen
        ev = self.rollout.at(x)
        X = ev.X
        e = X[None, :, :] - self.targets
        e[..., 2] = _wrap(e[..., 2])
        We = np.matmul(self.weights, e[..., None])[..., 0]  # (T, K, 3)
        f = float(np.sum(e * We))
        gX = 2.0 * We.sum(axis=0)
        pen = None
        if self.others is not None:
            k = self.other_steps
            d = X[k, :2] - self.others
            dist = np.sqrt(np.sum(d * d, axis=1))
            viol = np.maximum(self.d_safe - dist, 0.0)
            f += self.penalty_weight * float(viol @ viol)
            act = viol > 0
            if np.any(act):
                safe = np.where(act, dist, 1.0)
                nrm = d / safe[:, None]  # unit direction, (m, 2)
                g = -2.0 * self.penalty_weight * (viol[:, None] * nrm)
                np.add.at(gX[:, :2], k, g)
                pen = (k[act], nrm[act])
        self._f, self._gX, self._pen, self._gkey = f, gX, pen, key
        return f, gX, pen

    def fun(self, x) -> float:
        """Cost ``J(U)`` (dimensionless weighted sum of squares)."""
        f, _, _ = self._state_terms(x)
        U = self.rollout.at(x).U
        return f + float(np.sum((U @ self.R) * U))

    # ------------------------------------------------------------------ gradient (adjoint)
    def jac(self, x) -> np.ndarray:
        """Exact gradient ``dJ/dU`` by the adjoint (reverse accumulation) of the rollout, (n,)."""
        _, gX, _ = self._state_terms(x)
        ev = self.rollout.at(x)
        U, c, s, Ts = ev.U, ev.c, ev.s, self.rollout.Ts
        # Gp[m] = sum_{k >= m+1} dJ/dp_k : the costate of the positions
        Gp = np.cumsum(gX[:0:-1, :2], axis=0)[::-1]
        g = np.empty_like(U)
        g[:, 0] = Ts * (c * Gp[:, 0] + s * Gp[:, 1])
        g[:, 1] = Ts * (-s * Gp[:, 0] + c * Gp[:, 1])
        # total derivative w.r.t. theta_k, k = 1..Np (theta_k moves all later positions)
        Dth = gX[1:, 2].copy()
        qx = -s[1:] * U[1:, 0] - c[1:] * U[1:, 1]
        qy = c[1:] * U[1:, 0] - s[1:] * U[1:, 1]
        Dth[:-1] += Ts * (qx * Gp[1:, 0] + qy * Gp[1:, 1])
        g[:, 2] = Ts * np.cumsum(Dth[::-1])[::-1]
        g += U @ self.R2
        return g.ravel()

    def fun_and_jac(self, x):
        """``(J, dJ/dU)`` in one call (for ``jac=True`` style interfaces)."""
        return self.fun(x), self.jac(x)

    # ------------------------------------------------------------------ Gauss-Newton Hessian
    def hess_gn(self, x) -> np.ndarray:
        """Gauss-Newton Hessian ``2 J_r^T J_r`` of the sum of squares, shape (n, n).

        Exact for the effort term; for the state terms it drops the curvature of the rollout.
        """
        S = self.rollout.sensitivity(x)
        WS = np.matmul(self.Wsum, S)  # (K, 3, n)
        H = np.tensordot(S, WS, axes=([0, 1], [0, 1]))
        H *= 2.0
        H += self._Hu
        if self.others is not None:
            _, _, pen = self._state_terms(x)
            if pen is not None:
                k, nrm = pen
                Jr = np.einsum("ma,man->mn", nrm, S[k, :2, :])
                H += 2.0 * self.penalty_weight * (Jr.T @ Jr)
        return H


class CollisionConstraint:
    """Rows ``||p_i(k) - p_hat_j(k)||^2 - d_safe^2 >= 0`` over (other robot j, step k) pairs.

    Parameters
    ----------
    rollout : Rollout
        The robot's cached rollout.
    others : ndarray, shape (m, 2)
        Predicted position of the other robot of each row, in [m].
    steps : ndarray of int, shape (m,)
        Horizon step (1..Np) of each row.
    d_safe : float
        Safety distance in [m].
    robots : ndarray of int, shape (m,), optional
        0-based index of the other robot of each row (for inspection only).
    """

    def __init__(self, rollout: Rollout, others, steps, d_safe: float, robots=None):
        self.rollout = rollout
        self.others = np.asarray(others, dtype=float).reshape(-1, 2)
        self.steps = np.asarray(steps, dtype=int)
        self.d_safe = float(d_safe)
        self.robots = None if robots is None else np.asarray(robots, dtype=int)
        self.m = self.steps.size

    def fun(self, x) -> np.ndarray:
        """Constraint values in [m^2], shape (m,); feasible when ``>= 0``."""
        d = self.rollout.at(x).X[self.steps, :2] - self.others
        return np.sum(d * d, axis=1) - self.d_safe**2

    def jac(self, x) -> np.ndarray:
        """Analytic Jacobian through the rollout, shape (m, n)."""
        d = self.rollout.at(x).X[self.steps, :2] - self.others
        S = self.rollout.sensitivity(x)[self.steps, :2, :]
        return 2.0 * np.einsum("ma,man->mn", d, S)

    def hess_zero(self, x, v) -> np.ndarray:
        """Zero constraint curvature (Gauss-Newton ignores it), shape (n, n)."""
        return np.zeros((self.rollout.n, self.rollout.n))

    def distances(self, x) -> np.ndarray:
        """Predicted distances of the rows in [m], shape (m,)."""
        d = self.rollout.at(x).X[self.steps, :2] - self.others
        return np.sqrt(np.sum(d * d, axis=1))
