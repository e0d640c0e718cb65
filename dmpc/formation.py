"""Formation geometry: desired offsets in the leader's heading frame.

Offsets ``d_i = [forward [m], left [m]]`` are expressed in the leader's heading frame, so the
formation turns with the leader: robot i should be at ``p_L + R2(theta_L) d_i`` with heading
``theta_L + phi_i`` (``phi_i`` a heading offset in [rad], zero for the V). The consensus term of
robot i toward neighbour j uses the desired *relative* offset ``d_i - d_j`` rotated by the leader
*reference* heading (:meth:`Formation.relative_offset`).
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .errors import ConfigError

__all__ = ["Formation", "V_OFFSETS"]

V_OFFSETS: tuple[tuple[float, float], ...] = (
    (0.0, 0.0),
    (-1.0, 1.0),
    (-1.0, -1.0),
    (-2.0, 2.0),
    (-2.0, -2.0),
)
"""The default five-robot V in [m] (x forward, y left, leader heading frame), robots 1..5."""


class Formation:
    """Desired offsets of each robot from the leader, in the leader's heading frame.

    Parameters
    ----------
    offsets : array_like, shape (M, 2)
        ``[forward, left]`` offsets in [m]; the leader's row is ``(0, 0)``.
    heading_offsets : array_like, shape (M,), optional
        Desired heading of each robot relative to the leader in [rad] (default zeros).
    """

    def __init__(self, offsets: Sequence[Sequence[float]], heading_offsets=None):
        d = np.array(offsets, dtype=float)
        if d.ndim != 2 or d.shape[1] != 2 or d.shape[0] < 1:
            raise ConfigError(
                "formation.offsets must be a list of [forward, left] pairs in [m]; "
                f"got shape {d.shape}."
            )
        if not np.all(np.isfinite(d)):
            raise ConfigError("formation.offsets must be finite.")
        phi = np.zeros(d.shape[0]) if heading_offsets is None else np.array(heading_offsets, float)
        if phi.shape != (d.shape[0],) or not np.all(np.isfinite(phi)):
            raise ConfigError(
                f"formation.heading_offsets must be {d.shape[0]} finite angles in [rad]; "
                f"got {phi!r}."
            )
        self.offsets = d
        self.heading_offsets = phi

    @classmethod
    def v_shape(cls) -> "Formation":
        """The paper's five-robot V (:data:`V_OFFSETS`)."""
        return cls(V_OFFSETS)

    @property
    def n_robots(self) -> int:
        return self.offsets.shape[0]

    @property
    def offsets3(self) -> np.ndarray:
        """Offsets with the heading offset appended, shape (M, 3) in [m, m, rad]."""
        return np.column_stack((self.offsets, self.heading_offsets))

    def desired_poses(self, leader_pose, leader: int = 0) -> np.ndarray:
        """Where each robot should be, given the leader pose(s):
        ``p_L + R2(theta_L) (d_i - d_leader)``, heading ``theta_L + phi_i - phi_leader``.

        Parameters
        ----------
        leader_pose : array_like, shape (..., 3)
            Leader pose(s) ``[m, m, rad]``.
        leader : int
            0-based index of the leader.

        Returns
        -------
        ndarray, shape (..., M, 3)
        """
        L = np.asarray(leader_pose, dtype=float)[..., None, :]
        c, s = np.cos(L[..., 2]), np.sin(L[..., 2])
        d = self.offsets - self.offsets[leader]
        out = np.empty(L.shape[:-2] + (self.n_robots, 3))
        out[..., 0] = L[..., 0] + c * d[:, 0] - s * d[:, 1]
        out[..., 1] = L[..., 1] + s * d[:, 0] + c * d[:, 1]
        out[..., 2] = L[..., 2] + self.heading_offsets - self.heading_offsets[leader]
        return out

    def desired_rates(self, leader_pose, leader_rate, leader: int = 0) -> np.ndarray:
        """Time derivative of :meth:`desired_poses` (world frame), shape (..., M, 3)."""
        L = np.asarray(leader_pose, dtype=float)[..., None, :]
        V = np.asarray(leader_rate, dtype=float)[..., None, :]
        c, s = np.cos(L[..., 2]), np.sin(L[..., 2])
        d = self.offsets - self.offsets[leader]
        w = V[..., 2]
        out = np.empty(np.broadcast_shapes(L.shape[:-2], V.shape[:-2]) + (self.n_robots, 3))
        out[..., 0] = V[..., 0] + w * (-s * d[:, 0] - c * d[:, 1])
        out[..., 1] = V[..., 1] + w * (c * d[:, 0] - s * d[:, 1])
        out[..., 2] = w
        return out

    def relative_offset(self, i: int, j: int, leader_heading) -> np.ndarray:
        """Desired ``x_i - x_j``: ``[R2(theta_L)(d_i - d_j), phi_i - phi_j]``.

        Parameters
        ----------
        i, j : int
            0-based robot indices.
        leader_heading : array_like, shape (K,)
            Leader *reference* heading in [rad] at each horizon step.

        Returns
        -------
        ndarray, shape (K, 3) in [m, m, rad]
        """
        th = np.asarray(leader_heading, dtype=float)
        dd = self.offsets[i] - self.offsets[j]
        c, s = np.cos(th), np.sin(th)
        out = np.empty(th.shape + (3,))
        out[..., 0] = c * dd[0] - s * dd[1]
        out[..., 1] = s * dd[0] + c * dd[1]
        out[..., 2] = self.heading_offsets[i] - self.heading_offsets[j]
        return out

    def errors(self, states, leader: int = 0, heading=None) -> np.ndarray:
        """Formation position error of every robot w.r.t. the *actual* leader position.

        ``e_i = || p_i - (p_L + R2(psi)(d_i - d_L)) ||`` in [m] (zero for the leader), where the
        frame heading ``psi`` is ``heading`` when given (the simulation passes the leader's
        *reference* heading, the frame the controller builds the V in) or else the leader's
        actual heading.

        Parameters
        ----------
        states : array_like, shape (..., M, 3)
            Robot states ``[m, m, rad]``.
        leader : int
            0-based index of the leader.
        heading : array_like, shape (...), optional
            Heading in [rad] of the formation frame.

        Returns
        -------
        ndarray, shape (..., M)
        """
        X = np.asarray(states, dtype=float)
        L = X[..., leader, :].copy()
        if heading is not None:
            L[..., 2] = heading
        des = self.desired_poses(L, leader)
        return np.linalg.norm(X[..., :2] - des[..., :2], axis=-1)
