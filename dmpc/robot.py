"""One robot as one process: ``dmpc robot --id I [--config FILE] [--connect ENDPOINT]``.

The process runs robot ``I``'s controller (the same :class:`~dmpc.controller.RobotController`
as the in-process simulation) and its own plant simulation with its own seeded noise (the
robot's streams of the run's ``SeedSequence``, so a lockstep run equals the in-process run bit
for bit); on a real robot the plant would be the robot. It talks to the others over Zenoh
(:mod:`dmpc.transport.zenoh_transport`):

1. it says *hello* every 0.1 s until the recorder sends *start* (the wall-clock time ``t0`` of
   step 0; a restarted robot gets a *resume* with the step to join at and its last state);
2. per step ``k`` it publishes its prediction (state and predicted trajectory under its shifted
   plan), reads the others' (``lockstep``: it waits until it has step ``k`` from every robot it
   needs, or that robot is lost - silent for ``lost_timeout``; ``real-time``: at
   ``t0 + k Ts`` it waits at most ``window Ts`` and uses the newest it has, age-shifted),
   solves, applies the input to its plant and reports the step to the recorder;
3. after the last step it says *bye* and exits.

A robot whose process dies is seen by the others as silent: they stop waiting for it after
``lost_timeout`` and keep away from its last prediction by the stale rule of
:func:`dmpc.transport.base.exchange_data`.
"""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from typing import Any

import numpy as np

from .config import ScenarioConfig
from .impairments import ImpairmentModel, Impairments
from .model import discrete_step
from .transport import messages as wire
from .transport.base import CommsOptions, Mailbox, exchange_data
from .transport.zenoh_transport import ZenohSession, ZenohTransport, key

__all__ = ["RESUME_SPAWN_KEY", "run_robot"]

#: Noise streams of a robot resumed at step k: SeedSequence(seed, spawn_key=(0x2E, i, k)).
RESUME_SPAWN_KEY = 0x2E


def _check_config(cfg: ScenarioConfig) -> None:
    """What a robot process cannot run: the Gauss-Seidel exchange, a batched solve
    (ConfigError naming the option and the fix)."""
    from .errors import ConfigError

    if cfg.controller.exchange != "synchronous":
        raise ConfigError("the Zenoh transport runs the synchronous exchange only; set "
                          "controller.exchange = 'synchronous'.")
    if cfg.solver.batch:
        raise ConfigError("a robot process solves its own local problem: solver.batch needs "
                          "the in-process run; set solver.batch = false.")


class _Start:
    def __init__(self) -> None:
        self.event = threading.Event()
        self.t0 = 0.0
        self.k0 = 0
        self.state: np.ndarray | None = None


def run_robot(cfg: ScenarioConfig, robot: int, connect: str, run: str = "dmpc",
              comms: CommsOptions | None = None, impairments: Impairments | None = None,
              parent_pid: int | None = None, start_timeout: float = 120.0) -> int:
    """Run robot ``robot`` (0-based) until the end of the scenario; returns an exit status.

    Parameters
    ----------
    cfg : ScenarioConfig
    robot : int
        0-based robot index.
    connect : str
        Zenoh endpoint of the recorder's router (``tcp/127.0.0.1:7447``).
    run : str
        Run id (key prefix) shared by the fleet and the recorder.
    comms : CommsOptions
    impairments : Impairments
        Applied to what this robot receives (seeded per link, like the in-process run).
    parent_pid : int, optional
        Exit when this process is no longer the parent (the launcher died).
    start_timeout : float
        Seconds to wait for the recorder (connection and start).

    Returns
    -------
    int
        0 after the last step, 3 when no recorder answered within ``start_timeout``, 130 when
        stopped (SIGINT, SIGTERM, or the launcher gone).
    """
    from .simulation import Simulation, make_rngs

    comms = comms or CommsOptions()
    impairments = impairments or Impairments()
    _check_config(cfg)
    M, Np, Ts, T = cfg.n_robots, cfg.horizon, cfg.Ts, cfg.steps
    if not 0 <= robot < M:
        from .errors import ConfigError

        raise ConfigError(f"--id must be in 1..{M}; got {robot + 1}.")
    sim = Simulation(cfg)
    ctrl = sim.controllers[robot]
    needed = set(sim.graph.neighbours(robot))
    if ctrl.avoid:
        needed |= {j for j in range(M) if j != robot}
    needed_list = sorted(needed)
    noise = cfg.noise
    s_std = np.array(noise.state_std) if noise.enabled else np.zeros(3)
    u_std = np.array(noise.input_std) if noise.enabled else np.zeros(3)
    s_rngs, u_rngs, _ = make_rngs(cfg.seed, M)
    s_rng, u_rng = s_rngs[robot], u_rngs[robot]
    model = ImpairmentModel(impairments, M, Ts, cfg.seed, T + 1) if impairments.active else None

    deadline = time.time() + start_timeout
    while True:  # the recorder may not be up yet: retry until the start timeout
        try:
            session = ZenohSession("client", connect=[connect], n_robots=M, rows=Np + 1)
            break
        except Exception as exc:  # noqa: BLE001 - zenoh.ZError: no router at the endpoint
            if time.time() > deadline or (parent_pid is not None and os.getppid() != parent_pid):
                print(f"dmpc robot: error: cannot connect to {connect} within {start_timeout:g} s"
                      f" ({exc}); start `dmpc run --transport zenoh` first.", file=sys.stderr)
                return 3
            time.sleep(0.5)
    box = Mailbox(robot, M, model)
    transport = ZenohTransport(session, run, robot, box)
    start = _Start()

    def on_ctl(msg: wire.Message, now: float) -> None:
        if msg.kind != wire.START or start.event.is_set():
            return
        if msg.robot not in (wire.RECORDER_ID, robot):
            return
        start.t0 = float(msg.data[0])
        if msg.robot == robot and msg.rows >= 6:  # resume: [t0, Ts, k, x, y, theta]
            start.k0 = int(msg.data[2])
            start.state = msg.data[3:6].copy()
        start.event.set()

    session.subscribe(key(run, "ctl", "rec"), on_ctl)
    stop = {"flag": False}

    def on_term(signum: int, frame: Any) -> None:
        stop["flag"] = True

    signal.signal(signal.SIGTERM, on_term)

    def parent_gone() -> bool:
        return stop["flag"] or (parent_pid is not None and os.getppid() != parent_pid)

    ident = np.array([Np, M, wire.config_crc(cfg)], float)
    hello = wire.encode(wire.HELLO, robot, 0, time.time(), ident)
    try:
        while not start.event.wait(0.1):
            if parent_gone():
                return 130
            if time.time() > deadline:
                print(f"dmpc robot: error: no start from the recorder at {connect} within "
                      f"{start_timeout:g} s (is --run-id {run} its run id?).", file=sys.stderr)
                return 3
            session.put(key(run, "ctl", robot), hello)
        k0 = start.k0
        x = sim.initial_states[robot].copy() if start.state is None else start.state
        if k0 > 0:  # resumed: a stopped robot, fresh noise streams for the rest of the run
            ctrl.plan = np.zeros((Np, 3))
            ss = np.random.SeedSequence(cfg.seed, spawn_key=(RESUME_SPAWN_KEY, robot, k0))
            a, b = ss.spawn(2)
            s_rng, u_rng = np.random.default_rng(a), np.random.default_rng(b)
        box.last_heard[:] = time.time()
        times = np.arange(T + 1) * Ts
        for k in range(k0, T):
            if parent_gone():
                return 130
            t = times[k]
            if comms.mode == "real-time":
                wait = start.t0 + k * Ts - time.time()
                if wait > 0:
                    time.sleep(wait)
            t_step = time.time()
            if k % 64 == 0:
                box.discard_before(k)
            L, refs = sim.references_at(t)
            pred = ctrl.predict(x)
            transport.publish(wire.prediction(robot, k, time.time(), x, pred))
            if comms.mode == "lockstep":
                _wait_lockstep(box, needed_list, k, comms.lost_timeout, parent_gone)
            else:
                _wait_window(box, needed_list, k, start.t0 + (k + comms.window) * Ts,
                             parent_gone)
            now = time.time()
            views: list = [None] * M
            ages = np.full(M, np.nan)
            sent = np.full(M, np.nan)
            for j in needed_list:
                got = box.view_step(j, k) if comms.mode == "lockstep" else \
                    box.view_time(j, k, now)
                if got is not None:
                    views[j] = (got[0].trajectory, got[1])
                    sent[j] = got[0].send_time
            data, extra, used = exchange_data(robot, views, sim._pairs[robot], ctrl.avoid,
                                              sim.formation, L[:, 2], comms)
            out = ctrl.step(x, refs[robot], extra_margin=extra, **data)
            for j in range(M):
                if np.isfinite(used[j]):
                    ages[j] = used[j] * Ts if comms.mode == "lockstep" else now - sent[j]
            u_ap = out.u + u_std * u_rng.standard_normal(3)
            x_next = discrete_step(x, u_ap, Ts) + s_std * s_rng.standard_normal(3)
            t_end = time.time()
            missed = comms.mode == "real-time" and t_end > start.t0 + (k + 1) * Ts
            vals = {"solve_time": out.solve_time, "build_time": out.build_time,
                    "nit": out.nit, "nfev": out.nfev, "collision_rows": out.n_collision_rows,
                    "status": wire.status_code(out.status), "fallback": float(out.fallback),
                    "deadline_missed": float(missed), "step_wall_time": t_end - t_step,
                    "dropped": float(sum(session.dropped.values())),
                    # judged by step age, as the robot judged them (``ages`` are wall ages
                    # in real-time mode)
                    "stale_uses": float(np.sum(used > comms.max_age))}
            for n, v in zip(("x", "y", "theta"), x):
                vals[n] = v
            for n, v in zip(("vx", "vy", "omega"), out.u):
                vals[n] = v
            for n, v in zip(("vx_applied", "vy_applied", "omega_applied"), u_ap):
                vals[n] = v
            for n, v in zip(("x_next", "y_next", "theta_next"), x_next):
                vals[n] = v
            session.put(key(run, "report", robot), wire.report(robot, k, time.time(), vals, ages))
            x = x_next
        session.put(key(run, "ctl", robot),
                    wire.encode(wire.BYE, robot, T, time.time(), ident))
        time.sleep(0.05)
        return 0
    except KeyboardInterrupt:
        return 130
    finally:
        transport.close()


def _wait_lockstep(box: Mailbox, needed: list, k: int, lost_timeout: float, gone) -> None:
    """Until every needed robot has sent step ``k`` or is silent for ``lost_timeout``."""
    with box.cond:
        while True:
            now = time.time()
            if all(box.has_step(j, k) or now - box.last_heard[j] > lost_timeout
                   for j in needed):
                return
            if gone():
                return
            box.cond.wait(0.05)


def _wait_window(box: Mailbox, needed: list, k: int, until: float, gone) -> None:
    """Until every needed robot has sent step ``k`` or the wall clock reaches ``until``."""
    with box.cond:
        while True:
            left = until - time.time()
            if left <= 0 or gone() or all(box.has_step(j, k) for j in needed):
                return
            box.cond.wait(min(left, 0.05))
