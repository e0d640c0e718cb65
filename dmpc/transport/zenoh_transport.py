"""Zenoh transport (extra ``zenoh``: ``pip install "sqpkit[zenoh]"``, package ``eclipse-zenoh``).

Topology: the recorder (``dmpc run --transport zenoh``) opens a Zenoh session in **router**
mode listening on one endpoint (``tcp/127.0.0.1:PORT`` on one machine); every robot
(``dmpc robot``) opens a **client** session connected to it. Multicast scouting is off, so
nothing is discovered or sent outside the configured endpoints.

Key expressions, for a run id ``RUN``::

    dmpc/RUN/pred/I      predictions of robot I (0-based), to every robot and the recorder
    dmpc/RUN/report/I    robot I's per-step report, to the recorder
    dmpc/RUN/ctl/I       hello / bye of robot I
    dmpc/RUN/ctl/rec     start (and resume) from the recorder

Payloads are the bytes of :mod:`dmpc.transport.messages`; a payload that does not decode is
dropped and counted in :attr:`ZenohSession.dropped` by reason, never raised. Publications use
``CongestionControl.BLOCK`` on a reliable link, so in lockstep nothing is lost that the
impairment model did not drop.
"""

from __future__ import annotations

import contextlib
import json
import threading
import time
from collections import Counter
from collections.abc import Callable
from typing import Any

from .base import Mailbox
from .messages import PREDICTION, Message, MessageError, decode

__all__ = ["ZenohSession", "ZenohTransport", "key", "zenoh_available"]


def zenoh_available() -> bool:
    """Whether the ``zenoh`` package (``eclipse-zenoh``) imports."""
    try:
        import zenoh  # noqa: F401
    except ImportError:
        return False
    return True


def _import_zenoh() -> Any:
    try:
        import zenoh
    except ImportError:
        raise ImportError(
            "the Zenoh transport needs the 'eclipse-zenoh' package: pip install "
            "\"sqpkit[zenoh]\" (or pip install eclipse-zenoh).") from None
    return zenoh


def key(run: str, kind: str, who: Any = "*") -> str:
    """Key expression ``dmpc/RUN/KIND/WHO``."""
    return f"dmpc/{run}/{kind}/{who}"


class ZenohSession:
    """One Zenoh session with decode-and-count subscriptions.

    Parameters
    ----------
    mode : {'client', 'peer', 'router'}
    connect, listen : list of str
        Zenoh endpoints (``tcp/127.0.0.1:7447``).
    n_robots, rows : int
        For validating received messages (:func:`~dmpc.transport.messages.decode`).
    """

    def __init__(self, mode: str, connect: list | None = None, listen: list | None = None,
                 n_robots: int | None = None, rows: int | None = None):
        zenoh = _import_zenoh()
        self._z = zenoh
        conf = zenoh.Config()
        conf.insert_json5("mode", json.dumps(mode))
        conf.insert_json5("scouting/multicast/enabled", "false")
        if connect:
            conf.insert_json5("connect/endpoints", json.dumps(list(connect)))
        if listen:
            conf.insert_json5("listen/endpoints", json.dumps(list(listen)))
        self.session = zenoh.open(conf)
        self.n_robots = n_robots
        self.rows = rows
        self.dropped: Counter = Counter()
        self._lock = threading.Lock()
        self._subs: list = []
        self._pubs: dict[str, Any] = {}
        self.closed = False

    def subscribe(self, key_expr: str, on_message: Callable[[Message, float], None]) -> None:
        """Call ``on_message(message, receive_time)`` for every valid message on ``key_expr``
        (from Zenoh's thread); invalid payloads are counted in :attr:`dropped`."""

        def cb(sample: Any) -> None:
            now = time.time()
            try:
                msg = decode(sample.payload.to_bytes(), self.n_robots, self.rows)
            except MessageError as exc:
                with self._lock:
                    self.dropped[exc.reason] += 1
                return
            except Exception:  # noqa: BLE001 - whatever a foreign payload raises: count it
                with self._lock:
                    self.dropped["other"] += 1
                return
            try:
                on_message(msg, now)
            except Exception:  # noqa: BLE001 - a handler bug must not kill Zenoh's thread
                with self._lock:
                    self.dropped["handler"] += 1

        self._subs.append(self.session.declare_subscriber(key_expr, cb))

    def put(self, key_expr: str, payload: bytes) -> None:
        """Publish ``payload`` on ``key_expr`` (reliable, blocking on congestion)."""
        if self.closed:
            return
        pub = self._pubs.get(key_expr)
        if pub is None:
            pub = self.session.declare_publisher(
                key_expr, congestion_control=self._z.CongestionControl.BLOCK)
            self._pubs[key_expr] = pub
        pub.put(payload)

    def close(self) -> None:
        if self.closed:
            return
        self.closed = True
        for s in self._subs:
            with contextlib.suppress(Exception):  # closing anyway
                s.undeclare()
        self.session.close()


class ZenohTransport:
    """The prediction exchange of one robot over a :class:`ZenohSession`.

    Parameters
    ----------
    session : ZenohSession
    run : str
        Run id (the key prefix).
    robot : int
        0-based robot.
    mailbox : Mailbox
        Where received predictions go.
    """

    def __init__(self, session: ZenohSession, run: str, robot: int, mailbox: Mailbox):
        self.session = session
        self.run = run
        self.robot = robot
        self.box = mailbox
        session.subscribe(key(run, "pred"), self._on_prediction)

    def _on_prediction(self, msg: Message, now: float) -> None:
        if msg.kind != PREDICTION or msg.robot == self.robot:
            return
        self.box.put(msg, now)

    def publish(self, payload: bytes) -> None:
        self.session.put(key(self.run, "pred", self.robot), payload)

    def mailbox(self, robot: int) -> Mailbox:
        return self.box

    def close(self) -> None:
        self.session.close()
