"""The recorder of a fleet run over Zenoh: it is the Zenoh router the robots connect to, starts
them together, collects every robot's per-step report and writes the same ``metrics.json``,
logs and figures as the in-process run (:meth:`~dmpc.simulation.SimulationResult.save`).

It also watches the fleet: a robot that stops reporting for twice ``lost_timeout`` seconds (the
robots themselves stop waiting for a silent peer after ``lost_timeout``) is reported lost
(``metrics.json`` -> ``comms.lost``, from which step); a robot that says *hello* again after
the start is resumed two steps ahead of the slowest running robot, from its last reported
state (a stopped robot: its state is held and its input is zero, status ``LOST``, for the steps
it missed), and reported as rejoined.
"""

from __future__ import annotations

import threading
import time

import numpy as np

from .config import ScenarioConfig
from .impairments import Impairments
from .transport import messages as wire
from .transport.base import CommsOptions
from .transport.zenoh_transport import ZenohSession, key

__all__ = ["Recorder"]

_F = {name: n for n, name in enumerate(wire.REPORT_FIELDS)}


class Recorder:
    """Router session, start barrier and report collection of one run.

    Parameters
    ----------
    cfg : ScenarioConfig
    listen : str
        Zenoh endpoint to listen on (``tcp/127.0.0.1:7447``).
    run : str
        Run id (key prefix).
    comms : CommsOptions
    impairments : Impairments
        Only recorded in the metrics (the robots apply them).
    """

    def __init__(self, cfg: ScenarioConfig, listen: str, run: str,
                 comms: CommsOptions | None = None, impairments: Impairments | None = None):
        from .simulation import Simulation

        self.cfg = cfg
        self.run = run
        self.comms = comms or CommsOptions()
        self.impairments = impairments or Impairments()
        self.sim = Simulation(cfg)
        M, T = cfg.n_robots, cfg.steps
        self.M, self.T = M, T
        self.lock = threading.Condition()
        self.X = np.empty((T + 1, M, 3))
        self.X[0] = self.sim.initial_states
        self.got = np.zeros((T, M), dtype=bool)
        self.rep = np.full((T, M, len(wire.REPORT_FIELDS)), np.nan)
        self.ages = np.full((T, M, M), np.nan)
        self.latency: list[float] = []
        self.hello = np.zeros(M, dtype=bool)
        self.done = np.zeros(M, dtype=bool)
        self.bye = np.zeros(M, dtype=bool)
        self.last_report = np.full(M, -np.inf)  # wall time
        self.last_step = np.full(M, -1)
        self.last_state = self.sim.initial_states.copy()
        self.max_pred_step = -1
        self.started = False
        self.t0 = 0.0
        self.lost: dict[int, dict] = {}
        self.events: list[dict] = []
        self.pending_resume: dict[int, bytes] = {}
        self.ident = np.array([cfg.horizon, M, wire.config_crc(cfg)], float)
        self.mismatch: dict[int, str] = {}
        self.session = ZenohSession("router", listen=[listen], n_robots=M, rows=cfg.horizon + 1)
        self.session.subscribe(key(run, "ctl"), self._on_ctl)
        self.session.subscribe(key(run, "report"), self._on_report)
        self.session.subscribe(key(run, "pred"), self._on_pred)

    # ------------------------------------------------------------------ callbacks
    def _on_ctl(self, msg: wire.Message, now: float) -> None:
        i = msg.robot
        if i == wire.RECORDER_ID:
            return
        with self.lock:
            if msg.kind == wire.HELLO:
                if msg.data.shape != self.ident.shape or np.any(msg.data != self.ident):
                    self.mismatch[i] = (f"robot {i + 1} runs another configuration (horizon, "
                                        f"robots, config CRC-32 {msg.data.tolist()} against "
                                        f"{self.ident.tolist()})")
                    self.lock.notify_all()
                    return
                self.hello[i] = True
                if self.started:
                    if self.last_step[i] < 0:  # a late hello of the start: start it again
                        self._send_start()
                    else:  # a restarted robot: resume it just ahead of the fleet
                        if i not in self.pending_resume:
                            run = [j for j in range(self.M) if j != i and not self.done[j]
                                   and j not in self.lost]  # the leader may be done already
                            base = min(self.last_step[j] for j in run) if run \
                                else self.last_step[i]
                            k = int(min(max(base + 2, self.last_step[i] + 1), self.T - 1))
                            x = self.last_state[i]
                            self.pending_resume[i] = wire.encode(
                                wire.START, i, k, time.time(),
                                np.array([self.t0, self.cfg.Ts, k, x[0], x[1], x[2]]))
                            self.done[i] = False
                        self.session.put(key(self.run, "ctl", "rec"), self.pending_resume[i])
            elif msg.kind == wire.BYE:  # done once its last report is in (another thread)
                self.bye[i] = True
            self.lock.notify_all()

    def _on_pred(self, msg: wire.Message, now: float) -> None:
        if msg.kind != wire.PREDICTION:
            return
        with self.lock:
            if len(self.latency) < 200_000:
                self.latency.append(now - msg.send_time)
            self.max_pred_step = max(self.max_pred_step, msg.step)

    def _on_report(self, msg: wire.Message, now: float) -> None:
        if msg.kind != wire.REPORT or not 0 <= msg.step < self.T:
            return
        i, k = msg.robot, msg.step
        nf = len(wire.REPORT_FIELDS)
        with self.lock:
            self.rep[k, i] = msg.data[:nf]
            self.ages[k, i] = msg.data[nf:]
            self.got[k, i] = True
            self.last_report[i] = now
            self.last_step[i] = max(self.last_step[i], k)
            self.last_state[i] = msg.data[_F["x_next"]:_F["x_next"] + 3]
            self.pending_resume.pop(i, None)
            if i in self.lost:
                ev = self.lost.pop(i)
                ev["rejoined_at_step"] = k
            if k == self.T - 1:
                self.done[i] = True
            self.lock.notify_all()

    def _send_start(self) -> None:
        self.session.put(key(self.run, "ctl", "rec"), wire.encode(
            wire.START, wire.RECORDER_ID, 0, time.time(), np.array([self.t0, self.cfg.Ts])))

    # ------------------------------------------------------------------ the run
    def wait_for_robots(self, timeout: float, alive=lambda: True) -> bool:
        """Until every robot said hello (True) or ``timeout`` [s] / ``alive()`` false."""
        end = time.time() + timeout
        with self.lock:
            while not self.hello.all():
                if time.time() > end or not alive() or self.mismatch:
                    return False
                self.lock.wait(0.1)
        return True

    def start(self, lead: float = 0.2) -> None:
        """Send *start*: step 0 is at ``now + lead`` seconds (real-time mode)."""
        with self.lock:
            self.t0 = time.time() + lead
            self.started = True
            self._send_start()

    def collect(self, timeout: float, alive=lambda: True, progress=None) -> float:
        """Until every robot is done (or lost and silent); returns the wall time [s]."""
        # robots wait up to lost_timeout for a dead peer before they go on: the recorder waits
        # longer before it calls a silent robot lost
        lost_timeout = 2.0 * self.comms.lost_timeout
        t_start = time.time()
        end = t_start + timeout
        shown = 0
        with self.lock:
            self.last_report[:] = t_start
            while True:
                now = time.time()
                for i in range(self.M):
                    if not self.done[i] and i not in self.lost \
                            and now - self.last_report[i] > lost_timeout \
                            and i not in self.pending_resume:
                        ev = {"robot": i + 1, "lost_at_step": int(self.last_step[i] + 1)}
                        self.lost[i] = ev
                        self.events.append(ev)
                if self.last_step.min() < 2 and not self.got.any() \
                        and now - t_start < 2 * lost_timeout:
                    self._send_start()  # robots that missed the start
                active = [i for i in range(self.M) if not self.done[i] and i not in self.lost]
                if not active or now > end or not alive():
                    break
                if progress is not None:
                    s = int(self.got.all(axis=1).sum())
                    if s > shown:
                        progress.update(s - shown)
                        shown = s
                self.lock.wait(0.1)
        return time.time() - t_start

    def result(self, wall: float, transport_info: dict | None = None):
        """The :class:`~dmpc.simulation.SimulationResult` of what was reported."""
        cfg, M, T = self.cfg, self.M, self.T
        with self.lock:
            rep, got, ages = self.rep.copy(), self.got.copy(), self.ages.copy()
        X = self.X.copy()
        U = np.zeros((T, M, 3))
        Uap = np.zeros((T, M, 3))
        status = np.empty((T, M), dtype=object)
        for k in range(T):
            for i in range(M):
                r = rep[k, i]
                if got[k, i]:
                    U[k, i] = r[_F["vx"]:_F["vx"] + 3]
                    Uap[k, i] = r[_F["vx_applied"]:_F["vx_applied"] + 3]
                    X[k + 1, i] = r[_F["x_next"]:_F["x_next"] + 3]
                    status[k, i] = wire.status_name(r[_F["status"]])
                else:  # lost: a stopped robot
                    X[k + 1, i] = X[k, i]
                    status[k, i] = "LOST"

        def col(name: str, dtype=float) -> np.ndarray:
            return np.where(got, np.nan_to_num(rep[..., _F[name]]), 0).astype(dtype)

        missed = col("deadline_missed", int)
        step_wall = rep[..., _F["step_wall_time"]][got]
        from .simulation import age_stats, make_rngs

        lat = np.asarray(self.latency)
        comms = {
            "transport": "zenoh", "mode": self.comms.mode, **(transport_info or {}),
            "impairments": self.impairments.to_dict(), "max_age_steps": self.comms.max_age,
            "lost_timeout_s": self.comms.lost_timeout,
            "robot_steps_reported": int(got.sum()), "robot_steps_missing": int((~got).sum()),
            "missed_deadlines": int(missed.sum()),
            "missed_deadlines_per_robot": {str(i + 1): int(missed[:, i].sum()) for i in range(M)},
            "stale_uses": int(col("stale_uses").sum()),
            "dropped_messages": {"recorder": dict(self.session.dropped),
                                 "robots": int(np.nanmax(rep[..., _F["dropped"]], axis=0,
                                                         initial=0).sum())
                                 if got.any() else 0},
            "latency_ms": {"p50": float(np.percentile(lat, 50) * 1e3) if lat.size else None,
                           "p95": float(np.percentile(lat, 95) * 1e3) if lat.size else None,
                           "n": int(lat.size)},
            "step_wall_ms": {"median": float(np.median(step_wall) * 1e3) if step_wall.size
                             else None},
            "lost": self.events,
            **age_stats(ages),
        }
        fallback = np.where(got, rep[..., _F["fallback"]] > 0.5, True)
        return self.sim.result_from_arrays(
            X, U, Uap, col("solve_time"), col("build_time"), col("nit", int), col("nfev", int),
            col("collision_rows", int), status, fallback, wall, make_rngs(cfg.seed, M)[2],
            message_age=ages, comms=comms)

    def close(self) -> None:
        self.session.close()
