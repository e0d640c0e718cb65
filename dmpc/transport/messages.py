"""The wire format of dmpc: a fixed header followed by float64 arrays (never pickle).

Every message is ``HEADER + payload``, all little-endian:

======  =======  ==========================================================================
offset  type     field
======  =======  ==========================================================================
0       4 bytes  magic ``b"DMPC"``
4       uint16   layout version (:data:`VERSION`, currently 2)
6       uint16   kind: 1 prediction, 2 report, 3 hello, 4 start, 5 bye
8       uint16   robot (0-based; 0xFFFF for the recorder)
10      uint16   ``n``: rows of the predicted trajectory (``Np + 1``), or the payload's
                 number of float64 values for the other kinds
12      uint32   flags (bit 0: the sender's solve fell back to its shifted plan)
16      int64    control step ``k``
24      float64  send time, seconds since the Unix epoch (``time.time()`` of the sender)
32      ...      payload: ``float64`` values, count fixed by the kind and ``n``
======  =======  ==========================================================================

Payloads (float64):

* **prediction** (kind 1): the current state ``x(k)`` (3 values), then the predicted
  trajectory ``n x 3`` row-major (``x̂(k) ... x̂(k + Np)``); ``3 + 3 n`` values.
* **report** (kind 2, robot -> recorder, one per step): :data:`REPORT_FIELDS` followed by the
  ages [s] of the predictions of robots ``0 .. M-1`` used at this step (NaN: not used);
  ``n = len(REPORT_FIELDS) + M`` values.
* **hello** / **bye** (3, 5): ``[Np, M, crc]``, a robot's horizon, robot count and the CRC-32
  of its configuration (:func:`config_crc`), so the recorder refuses a robot configured
  differently.
* **start** (4, recorder -> robots): ``[t0, Ts]``: the wall-clock time of step 0 and the period.

:func:`decode` checks magic, version, kind, the exact size for the kind and that every value is
finite (NaN is allowed only in the ages of a report); anything else raises
:class:`MessageError` with a ``reason`` (``'short'``, ``'magic'``, ``'version'``, ``'kind'``,
``'size'``, ``'non-finite'``), which the transports count and drop.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

import numpy as np

__all__ = [
    "HEADER",
    "HEADER_SIZE",
    "KINDS",
    "MAGIC",
    "REPORT_FIELDS",
    "STATUS_NAMES",
    "VERSION",
    "Message",
    "MessageError",
    "decode",
    "encode",
    "prediction",
    "report",
]

MAGIC = b"DMPC"
VERSION = 2
HEADER = struct.Struct("<4sHHHHIqd")
HEADER_SIZE = HEADER.size  # 32
PREDICTION, REPORT, HELLO, START, BYE = 1, 2, 3, 4, 5
KINDS = {PREDICTION: "prediction", REPORT: "report", HELLO: "hello", START: "start", BYE: "bye"}
RECORDER_ID = 0xFFFF
FLAG_FALLBACK = 1

#: The fixed leading values of a report payload (then one age per robot).
REPORT_FIELDS = (
    "x", "y", "theta",                   # state x(k) at the step's start
    "vx", "vy", "omega",                 # commanded input u(k)
    "vx_applied", "vy_applied", "omega_applied",  # with actuator noise
    "x_next", "y_next", "theta_next",    # x(k + 1) of the robot's plant
    "solve_time", "build_time", "nit", "nfev", "collision_rows", "status", "fallback",
    "deadline_missed", "step_wall_time", "dropped",
    "stale_uses",                        # robots' predictions used beyond max_age steps
)
#: Solver statuses by code (``report.status``); unknown names are sent as ``len(STATUS_NAMES)``.
STATUS_NAMES = ("SUCCESS", "MAX_ITER", "MAX_TIME", "SMALL_STEP", "LINESEARCH_FAILED",
                "QP_FAILED", "INFEASIBLE", "CALLBACK_STOP", "NUMERICAL_ERROR", "EXCEPTION",
                "LOST")
MAX_ROWS = 10_000


class MessageError(ValueError):
    """A received message that is not a valid dmpc message (``reason`` names why)."""

    def __init__(self, reason: str, detail: str):
        super().__init__(f"{reason}: {detail}")
        self.reason = reason


@dataclass(frozen=True)
class Message:
    """A decoded message.

    Attributes
    ----------
    kind : int
        :data:`PREDICTION`, :data:`REPORT`, :data:`HELLO`, :data:`START` or :data:`BYE`.
    robot : int
        Sender (0-based; :data:`RECORDER_ID` for the recorder).
    step : int
        Control step.
    send_time : float
        Sender's ``time.time()`` [s].
    data : ndarray of float64
        The payload (see the module docstring).
    rows : int
        Header field ``n``.
    flags : int
    """

    kind: int
    robot: int
    step: int
    send_time: float
    data: np.ndarray
    rows: int = 0
    flags: int = 0

    @property
    def state(self) -> np.ndarray:
        """Prediction: the sender's state ``x(k)``, shape (3,)."""
        return self.data[:3]

    @property
    def trajectory(self) -> np.ndarray:
        """Prediction: the predicted states, shape (n, 3)."""
        return self.data[3:].reshape(self.rows, 3)


def _size(kind: int, n: int) -> int:
    if kind == PREDICTION:
        return 3 + 3 * n
    return n


def encode(kind: int, robot: int, step: int, send_time: float, data: np.ndarray,
           rows: int | None = None, flags: int = 0) -> bytes:
    """Bytes of one message (see the module docstring)."""
    if kind not in KINDS:
        raise ValueError(f"kind={kind!r}; use one of {sorted(KINDS)}.")
    a = np.ascontiguousarray(data, dtype="<f8").ravel()
    n = int(rows if rows is not None else a.size)
    if a.size != _size(kind, n):
        raise ValueError(f"payload of {a.size} values does not fit kind {KINDS[kind]} "
                         f"with n={n} (expected {_size(kind, n)}).")
    return HEADER.pack(MAGIC, VERSION, kind, robot, n, flags, int(step), float(send_time)) \
        + a.tobytes()


def prediction(robot: int, step: int, send_time: float, state: np.ndarray,
               trajectory: np.ndarray, fallback: bool = False) -> bytes:
    """Encode a prediction message."""
    traj = np.asarray(trajectory, dtype=float)
    return encode(PREDICTION, robot, step, send_time,
                  np.concatenate([np.asarray(state, dtype=float).ravel(), traj.ravel()]),
                  rows=traj.shape[0], flags=FLAG_FALLBACK if fallback else 0)


def report(robot: int, step: int, send_time: float, values: dict, ages: np.ndarray) -> bytes:
    """Encode a report: ``values`` keyed by :data:`REPORT_FIELDS` (vectors for x/u groups)."""
    data = np.empty(len(REPORT_FIELDS) + len(ages))
    data[:len(REPORT_FIELDS)] = [values[f] for f in REPORT_FIELDS]
    data[len(REPORT_FIELDS):] = ages
    return encode(REPORT, robot, step, send_time, data)


def decode(buf: bytes, n_robots: int | None = None, rows: int | None = None) -> Message:
    """Parse and validate one message.

    Parameters
    ----------
    buf : bytes
    n_robots : int, optional
        When given, the robot id must be below it (or be the recorder's) and a report must
        carry exactly ``n_robots`` ages.
    rows : int, optional
        When given, a prediction must have exactly this many rows (``Np + 1``).

    Raises
    ------
    MessageError
    """
    if len(buf) < HEADER_SIZE:
        raise MessageError("short", f"{len(buf)} bytes, the header alone is {HEADER_SIZE}")
    magic, version, kind, robot, n, flags, step, send_time = HEADER.unpack_from(buf)
    if magic != MAGIC:
        raise MessageError("magic", f"starts with {magic!r}, not {MAGIC!r}")
    if version != VERSION:
        raise MessageError("version", f"layout version {version}, this build reads {VERSION}")
    if kind not in KINDS:
        raise MessageError("kind", f"unknown kind {kind}")
    if n > MAX_ROWS or (rows is not None and kind == PREDICTION and n != rows):
        raise MessageError("size", f"n={n} rows (expected {rows})")
    if n_robots is not None and robot != RECORDER_ID and robot >= n_robots:
        raise MessageError("size", f"robot {robot} of {n_robots}")
    if n_robots is not None and kind == REPORT and n != len(REPORT_FIELDS) + n_robots:
        raise MessageError("size", f"report of {n} values for {n_robots} robots")
    expected = HEADER_SIZE + 8 * _size(kind, n)
    if len(buf) != expected:
        raise MessageError("size", f"{len(buf)} bytes, expected {expected}")
    data = np.frombuffer(buf, dtype="<f8", offset=HEADER_SIZE).astype(float)
    head = data[:len(REPORT_FIELDS)] if kind == REPORT else data
    if not (np.all(np.isfinite(head)) and np.isfinite(send_time)):
        raise MessageError("non-finite", "NaN or inf in the payload or the send time")
    if kind == REPORT and np.any(np.isinf(data)):
        raise MessageError("non-finite", "inf in the ages of a report")
    return Message(kind, robot, int(step), float(send_time), data, rows=n, flags=flags)


def config_crc(cfg: Any) -> int:
    """CRC-32 of a configuration's canonical JSON (``cfg.to_dict()``, sorted keys)."""
    import json
    import zlib

    text = json.dumps(cfg.to_dict(), sort_keys=True)
    return zlib.crc32(text.encode())


def status_code(name: str) -> int:
    """Code of a solver status name in :data:`STATUS_NAMES` (unknown: ``len(STATUS_NAMES)``)."""
    try:
        return STATUS_NAMES.index(name)
    except ValueError:
        return len(STATUS_NAMES)


def status_name(code: float) -> str:
    c = int(code)
    return STATUS_NAMES[c] if 0 <= c < len(STATUS_NAMES) else "OTHER"
