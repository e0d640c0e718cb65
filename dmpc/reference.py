"""Predefined leader paths of section 4: a sinusoid and a circle.

A reference is a smooth function of time ``t`` in [s] returning the pose ``[x [m], y [m],
theta [rad]]`` with the heading along the path tangent (continuous, never wrapped), and its time
derivative ``[xdot [m/s], ydot [m/s], thetadot [rad/s]]`` in the world frame. Both are vectorised
over ``t``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import ConfigError

__all__ = ["Reference", "SineReference", "CircleReference", "body_velocity", "make_reference"]


class Reference:
    """Interface of a leader path: :meth:`pose` and :meth:`velocity` of time ``t`` in [s]."""

    name = "reference"

    def pose(self, t) -> np.ndarray:  # pragma: no cover - interface
        """Pose at times ``t`` (shape (...)): ndarray (..., 3) in [m, m, rad]."""
        raise NotImplementedError

    def velocity(self, t) -> np.ndarray:  # pragma: no cover - interface
        """World-frame rate at times ``t``: ndarray (..., 3) in [m/s, m/s, rad/s]."""
        raise NotImplementedError


@dataclass(frozen=True)
class SineReference(Reference):
    """``x = speed * t``, ``y = amplitude * sin(frequency * t)``, heading along the tangent.

    Parameters
    ----------
    speed : float
        Forward speed along x in [m/s] (default 0.5).
    amplitude : float
        Lateral amplitude in [m] (default 2).
    frequency : float
        Angular frequency of the sinusoid in [rad/s] (default 0.25).
    """

    speed: float = 0.5
    amplitude: float = 2.0
    frequency: float = 0.25
    name = "sine"

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ConfigError(f"reference.speed must be > 0 [m/s]; got {self.speed!r}.")
        if not self.frequency >= 0:
            raise ConfigError(f"reference.frequency must be >= 0 [rad/s]; got {self.frequency!r}.")

    def pose(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        v, A, w = self.speed, self.amplitude, self.frequency
        dy = A * w * np.cos(w * t)
        return np.stack((v * t, A * np.sin(w * t), np.arctan2(dy, v)), axis=-1)

    def velocity(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        v, A, w = self.speed, self.amplitude, self.frequency
        dy = A * w * np.cos(w * t)
        ddy = -A * w * w * np.sin(w * t)
        dth = v * ddy / (v * v + dy * dy)
        return np.stack((np.full_like(t, v), dy, dth), axis=-1)


@dataclass(frozen=True)
class CircleReference(Reference):
    """A circle travelled at constant speed, starting at ``start`` with heading ``heading``.

    Parameters
    ----------
    radius : float
        Radius in [m] (default 5).
    speed : float
        Speed along the circle in [m/s] (default 0.5).
    start : tuple of float
        Start position in [m] (default the origin).
    heading : float
        Initial heading in [rad] (default 0, i.e. +x).
    direction : str
        ``'ccw'`` (counter-clockwise, default) or ``'cw'``.
    """

    radius: float = 5.0
    speed: float = 0.5
    start: tuple[float, float] = (0.0, 0.0)
    heading: float = 0.0
    direction: str = "ccw"
    name = "circle"

    def __post_init__(self) -> None:
        if not self.radius > 0:
            raise ConfigError(f"reference.radius must be > 0 [m]; got {self.radius!r}.")
        if not self.speed > 0:
            raise ConfigError(f"reference.speed must be > 0 [m/s]; got {self.speed!r}.")
        if self.direction not in ("ccw", "cw"):
            raise ConfigError(
                f"reference.direction={self.direction!r}; use 'ccw' or 'cw'."
            )
        object.__setattr__(self, "start", tuple(float(v) for v in self.start))

    @property
    def _sigma(self) -> float:
        return 1.0 if self.direction == "ccw" else -1.0

    @property
    def center(self) -> np.ndarray:
        """Centre of the circle in [m], shape (2,)."""
        s, r, th0 = self._sigma, self.radius, self.heading
        return np.asarray(self.start) + s * r * np.array([-np.sin(th0), np.cos(th0)])

    def pose(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        s, r = self._sigma, self.radius
        th = self.heading + s * self.speed / r * t
        c = self.center
        return np.stack((c[0] + s * r * np.sin(th), c[1] - s * r * np.cos(th), th), axis=-1)

    def velocity(self, t) -> np.ndarray:
        t = np.asarray(t, dtype=float)
        s, r, v = self._sigma, self.radius, self.speed
        th = self.heading + s * v / r * t
        return np.stack((v * np.cos(th), v * np.sin(th), np.full_like(t, s * v / r)), axis=-1)


def body_velocity(pose, rate) -> np.ndarray:
    """Express a world-frame rate in the body frame of ``pose``: the feed-forward input.

    Parameters
    ----------
    pose : array_like, shape (..., 3)
        ``[x [m], y [m], theta [rad]]``.
    rate : array_like, shape (..., 3)
        ``[xdot [m/s], ydot [m/s], thetadot [rad/s]]`` in the world frame.

    Returns
    -------
    ndarray, shape (..., 3)
        ``[vx [m/s], vy [m/s], omega [rad/s]]`` in the robot frame.
    """
    pose = np.asarray(pose, dtype=float)
    rate = np.asarray(rate, dtype=float)
    c, s = np.cos(pose[..., 2]), np.sin(pose[..., 2])
    return np.stack(
        (c * rate[..., 0] + s * rate[..., 1], -s * rate[..., 0] + c * rate[..., 1], rate[..., 2]),
        axis=-1,
    )


_KINDS = {"sine": SineReference, "circle": CircleReference}


def make_reference(kind: str, **params) -> Reference:
    """Build a reference by name (``'sine'`` or ``'circle'``) with its parameters.

    Raises
    ------
    ConfigError
        If ``kind`` is unknown or a parameter is not accepted by that path.
    """
    try:
        cls = _KINDS[kind]
    except KeyError:
        raise ConfigError(
            f"reference.kind={kind!r} is unknown; choose one of {sorted(_KINDS)}."
        ) from None
    import dataclasses

    valid = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(params) - valid)
    if unknown:
        raise ConfigError(
            f"unknown key(s) {unknown} for reference.kind={kind!r}; valid keys: {sorted(valid)}."
        )
    return cls(**params)
