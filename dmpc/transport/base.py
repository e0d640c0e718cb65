"""The transport seam: what a robot publishes, what it reads back, and how it uses old news.

A robot publishes its prediction (robot, step, send time, current state, predicted trajectory)
and reads, for every robot it listens to, the newest prediction it has with its age. A
:class:`Mailbox` per receiving robot holds what arrived and applies the seeded
:class:`~dmpc.impairments.ImpairmentModel` (loss, delay, link down) on reading, so every
transport (in-process, Zenoh) shares the same rules:

* **step-based** reading (:meth:`Mailbox.view_step`, the in-process simulation and ``lockstep``):
  at step ``k`` the newest message of step ``s <= k`` not lost and with
  ``s + delay_steps <= k``; its age is ``k - s`` steps;
* **time-based** reading (:meth:`Mailbox.view_time`, ``real-time``): the newest message not lost
  whose arrival time plus its delay is past; its age is ``k - s`` steps on the common step grid
  (all robots count steps from the same start time), and its age in seconds (now minus the send
  time) is logged.

**Age shift and the stale rule** (:func:`exchange_data`). A prediction of step ``s`` used at
step ``k`` is shifted by ``a = k - s`` rows: row ``r`` is the sent row ``r + a``; rows past the
sent horizon continue at the last predicted velocity. A prediction older than ``max_age`` steps
is **stale**: its consensus term is dropped (the robot keeps tracking its own slot), and for
collision avoidance the robot keeps away from both the shifted prediction held at its last row
and the sender's last known state held still, with the radius widened by ``stale_margin`` [m].
A robot from which nothing was ever received is neither followed nor avoided.
"""

from __future__ import annotations

import bisect
import math
import threading
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from ..errors import ConfigError
from ..impairments import ImpairmentModel
from .messages import Message

__all__ = [
    "MODES",
    "CommsOptions",
    "InProcessTransport",
    "Mailbox",
    "Transport",
    "exchange_data",
    "shift_prediction",
]

MODES = ("lockstep", "real-time")


@dataclass(frozen=True)
class CommsOptions:
    """How robots use what they receive.

    Attributes
    ----------
    mode : {'lockstep', 'real-time'}
        ``lockstep``: a robot solves step k once it has every input of step k (or the sender
        is lost); ``real-time``: on its own clock at Ts with the newest predictions it has.
    max_age : int
        Predictions older than this many steps are stale (see the module docstring).
    stale_margin : float
        Radius added to the collision rows of stale robots [m].
    lost_timeout : float
        A robot silent for this long [s] is treated as lost (lockstep stops waiting for it).
    window : float
        Real-time: fraction of Ts a robot waits at the start of a period for the predictions
        of the same step before it solves with what it has.
    """

    mode: str = "lockstep"
    max_age: int = 5
    stale_margin: float = 0.1
    lost_timeout: float = 2.0
    window: float = 0.3

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"mode={self.mode!r} is not valid; choose one of {list(MODES)}.")
        if isinstance(self.max_age, bool) or not isinstance(self.max_age, int) \
                or self.max_age < 0:
            raise ConfigError(f"max_age must be an integer >= 0 [steps]; got {self.max_age!r}.")
        for name, lo, hi in (("stale_margin", 0.0, math.inf), ("lost_timeout", 1e-3, math.inf),
                             ("window", 0.0, 0.9)):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and math.isfinite(v) and lo <= v <= hi):
                raise ConfigError(f"{name} must be a finite number in [{lo}, {hi}]; got {v!r}.")

    def args(self) -> list[str]:
        return [f"--mode={self.mode}", f"--max-age={self.max_age}",
                f"--stale-margin={self.stale_margin!r}", f"--lost-timeout={self.lost_timeout!r}",
                f"--window={self.window!r}"]


def shift_prediction(traj: np.ndarray, age: int) -> np.ndarray:
    """A prediction of step ``s`` re-based to step ``s + age`` (rows past its end continue at
    the last predicted velocity), shape unchanged."""
    if age <= 0:
        return traj
    n = traj.shape[0]
    vel = traj[-1] - traj[-2] if n > 1 else np.zeros_like(traj[-1])
    idx = np.arange(n) + age
    out = traj[np.minimum(idx, n - 1)].copy()
    beyond = idx - (n - 1)
    mask = beyond > 0
    out[mask] += beyond[mask, None] * vel
    return out


def _held(traj: np.ndarray, age: int) -> np.ndarray:
    n = traj.shape[0]
    return traj[np.minimum(np.arange(n) + age, n - 1)]


class Mailbox:
    """What one receiving robot got from every other robot (thread-safe).

    Parameters
    ----------
    receiver : int
        0-based robot that reads this mailbox.
    n_robots : int
    impairments : ImpairmentModel, optional
    keep : int
        Steps of history kept behind the receiver's step (see :meth:`discard_before`).
    """

    def __init__(self, receiver: int, n_robots: int,
                 impairments: ImpairmentModel | None = None, keep: int = 256):
        self.receiver = receiver
        self.M = n_robots
        self.imp = impairments
        self.keep = keep
        self._msgs: list[dict[int, tuple[Message, float]]] = [{} for _ in range(n_robots)]
        self._steps: list[list[int]] = [[] for _ in range(n_robots)]  # sorted keys of _msgs
        self.last_heard = np.full(n_robots, -np.inf)  # arrival time of the newest message
        self.newest_step = np.full(n_robots, -1, dtype=np.int64)
        self.cond = threading.Condition()

    def put(self, msg: Message, recv_time: float) -> None:
        """Store a prediction that arrived at ``recv_time`` (replaces one of the same step)."""
        j = msg.robot
        if j == self.receiver or not 0 <= j < self.M:
            return
        with self.cond:
            box = self._msgs[j]
            if msg.step not in box:
                bisect.insort(self._steps[j], msg.step)
            box[msg.step] = (msg, recv_time)
            self.last_heard[j] = max(self.last_heard[j], recv_time)
            self.newest_step[j] = max(self.newest_step[j], msg.step)
            self.cond.notify_all()

    def discard_before(self, k: int) -> None:
        """Forget messages of steps before ``k - keep`` except each sender's newest of them (the
        receiver calls it as its step ``k`` advances; a sender running ahead is never cut)."""
        floor = k - self.keep
        with self.cond:
            for box, steps in zip(self._msgs, self._steps):
                n = bisect.bisect_left(steps, floor) - 1  # keep the newest before the floor
                for s in steps[:max(n, 0)]:
                    del box[s]
                del steps[:max(n, 0)]

    def has_step(self, sender: int, step: int) -> bool:
        """Whether a message of ``step`` or later from ``sender`` arrived."""
        return bool(self.newest_step[sender] >= step)

    def view_step(self, sender: int, k: int) -> tuple[Message, int] | None:
        """Step-based reading at step ``k``: (message, age in steps) or None."""
        imp = self.imp
        with self.cond:
            box, steps = self._msgs[sender], self._steps[sender]
            for n in range(bisect.bisect_right(steps, k) - 1, -1, -1):
                s = steps[n]
                if imp is not None and (imp.lost(sender, self.receiver, s)
                                        or s + imp.delay_steps(sender, self.receiver, s) > k):
                    continue
                return box[s][0], k - s
        return None

    def view_time(self, sender: int, k: int, now: float) -> tuple[Message, int] | None:
        """Time-based reading at step ``k``, wall time ``now``: (message, age in steps)."""
        imp = self.imp
        with self.cond:
            box, steps = self._msgs[sender], self._steps[sender]
            for n in range(bisect.bisect_right(steps, k) - 1, -1, -1):
                s = steps[n]
                msg, recv = box[s]
                if imp is not None and (imp.lost(sender, self.receiver, s)
                                        or recv + imp.delay(sender, self.receiver, s) > now):
                    continue
                return msg, k - s
        return None


def exchange_data(i: int, views: list, neighbours, avoid: bool, formation: Any,
                  leader_heading: np.ndarray, opts: CommsOptions | None = None
                  ) -> tuple[dict, float, np.ndarray]:
    """The neighbour data of robot ``i``'s local problem from what it has received.

    Parameters
    ----------
    i : int
    views : list
        Per robot ``j``: ``(trajectory (Np + 1, 3), age in steps)`` or None (nothing received).
    neighbours : sequence of int
        Robots ``i`` listens to along the graph.
    avoid : bool
        Whether robot ``i`` carries collision avoidance (then it avoids every robot it has).
    formation : Formation
    leader_heading : ndarray, shape (Np + 1,)
        The leader's reference heading over the horizon (orients the consensus offsets).
    opts : CommsOptions, optional

    Returns
    -------
    data : dict
        Keyword arguments of :meth:`~dmpc.controller.RobotController.step`.
    extra_margin : float
        Radius to add to the collision rows (``stale_margin`` when a stale robot is avoided).
    ages : ndarray, shape (M,)
        Age in steps of the prediction used from each robot (NaN: not used).
    """
    opts = opts or CommsOptions()
    max_age = opts.max_age
    M = len(views)
    ages = np.full(M, np.nan)
    data: dict[str, Any] = {}
    nb = []
    for j in neighbours:
        v = views[j]
        if v is not None and v[1] <= max_age:
            nb.append(j)
    if nb:
        data["neighbours"] = tuple(nb)
        data["neighbour_predictions"] = np.stack([shift_prediction(*views[j]) for j in nb])
        data["consensus_offsets"] = np.stack(
            [formation.relative_offset(i, j, leader_heading) for j in nb])
        for j in nb:
            ages[j] = views[j][1]
    extra = 0.0
    if avoid:
        others, ids = [], []
        for j in range(M):
            v = views[j]
            if j == i or v is None:
                continue
            traj, age = v
            ages[j] = age
            if age <= max_age:
                others.append(shift_prediction(traj, age))
                ids.append(j)
            else:  # stale: its prediction held at the end, and its last known state held still
                others.append(_held(traj, age))
                others.append(np.repeat(traj[:1], traj.shape[0], axis=0))
                ids += [j, j]
                extra = opts.stale_margin
        if others:
            data["others"] = np.stack(others)
            data["other_robots"] = ids
    return data, extra, ages


class Transport(Protocol):
    """What a robot needs from a transport."""

    def publish(self, msg: Message) -> None:  # pragma: no cover - protocol
        """Send one prediction to every other robot."""

    def mailbox(self, robot: int) -> Mailbox:  # pragma: no cover - protocol
        """Where the predictions for ``robot`` arrive."""

    def close(self) -> None:  # pragma: no cover - protocol
        ...


class InProcessTransport:
    """Delivers every published prediction to every other robot's mailbox at once (no copy,
    no serialisation); the impairments apply on reading.

    Parameters
    ----------
    n_robots : int
    impairments : ImpairmentModel, optional
    """

    def __init__(self, n_robots: int, impairments: ImpairmentModel | None = None):
        self.M = n_robots
        self.boxes = [Mailbox(i, n_robots, impairments) for i in range(n_robots)]

    def publish(self, msg: Message) -> None:
        for box in self.boxes:
            box.put(msg, msg.send_time)

    def mailbox(self, robot: int) -> Mailbox:
        return self.boxes[robot]

    def close(self) -> None:
        pass
