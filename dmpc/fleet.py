"""``dmpc run --transport zenoh`` (the fleet as processes plus a recorder) and ``dmpc robot``.

:func:`run_fleet` starts the :class:`~dmpc.recorder.Recorder` (the Zenoh router, listening on
``tcp/127.0.0.1:PORT``, a free port unless ``--listen`` says otherwise), launches one
``python -m dmpc robot`` process per robot connected to it (``--no-spawn``: none, the robots
are started elsewhere, e.g. one per machine), waits for their hello, starts them, collects their
reports and writes the run's folder. On Ctrl-C or SIGTERM it terminates every robot process it
started (SIGTERM, then SIGKILL after 3 s) and exits with 130 / 143; a robot also exits on its
own when its launcher is gone.
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

from .config import ScenarioConfig, config_from_dict
from .errors import ConfigError
from .impairments import Impairments, parse_link_down
from .transport.base import MODES, CommsOptions

__all__ = [
    "add_comms_arguments",
    "add_robot_parser",
    "comms_from_args",
    "free_port",
    "impairments_from_args",
    "robot_main",
    "run_fleet",
]


_D = CommsOptions()  # the defaults of the command-line options


class _Stop(Exception):
    def __init__(self, signum: int):
        super().__init__(signum)
        self.signum = signum


def add_comms_arguments(p: argparse.ArgumentParser, transport: bool = True) -> None:
    """Transport, timing mode, stale rule and impairment options (``run`` and ``robot``)."""
    g = p.add_argument_group("communication")
    if transport:
        g.add_argument("--transport", default="in-process", choices=("in-process", "zenoh"),
                       help="in-process (default: one Python loop) | zenoh (one process per "
                       "robot plus a recorder; needs the zenoh extra)")
        g.add_argument("--listen", metavar="ENDPOINT",
                       help="zenoh: the recorder's endpoint (default tcp/127.0.0.1:<free port>)")
        g.add_argument("--no-spawn", action="store_true",
                       help="zenoh: start no robot process; wait for `dmpc robot` ones")
    g.add_argument("--mode", default=None, choices=MODES,
                   help="zenoh timing: lockstep (default; equals the in-process run) | "
                   "real-time (own clock at Ts, newest predictions, age-shifted)")
    g.add_argument("--delay", type=float, default=0.0, metavar="S",
                   help="fixed delay per message [s]")
    g.add_argument("--jitter", type=float, default=0.0, metavar="S",
                   help="extra delay uniform in [0, S) [s]")
    g.add_argument("--loss", type=float, default=0.0, metavar="P",
                   help="loss probability per message")
    g.add_argument("--link-down", action="append", metavar="S:R:T0:T1",
                   help="link sender->receiver (1-based, 0 = all) down in [T0, T1) s; repeatable")
    g.add_argument("--max-age", type=int, default=_D.max_age, metavar="STEPS",
                   help="predictions older than this are stale (default 5)")
    g.add_argument("--stale-margin", type=float, default=_D.stale_margin, metavar="M",
                   help="collision radius added for stale predictions [m] (default 0.1)")
    g.add_argument("--lost-timeout", type=float, default=_D.lost_timeout, metavar="S",
                   help="a robot silent this long is lost (default 2 s)")
    g.add_argument("--window", type=float, default=_D.window, metavar="FRAC",
                   help="real-time: wait at most FRAC*Ts for same-step predictions (0.3)")


def comms_from_args(args: argparse.Namespace) -> CommsOptions:
    return CommsOptions(mode=args.mode or "lockstep", max_age=args.max_age,
                        stale_margin=args.stale_margin, lost_timeout=args.lost_timeout,
                        window=args.window)


def impairments_from_args(args: argparse.Namespace) -> Impairments:
    return Impairments(delay=args.delay, jitter=args.jitter, loss=args.loss,
                       link_down=parse_link_down(args.link_down))


def free_port() -> int:
    """A free TCP port on 127.0.0.1 (bound and released)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _terminate(procs: list, grace: float = 3.0) -> None:
    for p in procs:
        if p.poll() is None:
            p.terminate()
    end = time.time() + grace
    for p in procs:
        try:
            p.wait(max(end - time.time(), 0.01))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def _check_fleet_config(cfg: ScenarioConfig) -> None:
    """What the Zenoh transport cannot run (ConfigError naming the option and the fix)."""
    if cfg.controller.exchange != "synchronous":
        raise ConfigError("--transport zenoh runs the synchronous exchange only; drop "
                          "--exchange gauss-seidel.")
    if cfg.solver.batch:
        raise ConfigError("--transport zenoh runs every robot's solve in its own process: "
                          "solver.batch (one solve for all robots of a step) needs the "
                          "in-process run; drop --batch (or set solver.batch = false).")


def run_fleet(cfg: ScenarioConfig, out: Path | None, comms: CommsOptions,
              impairments: Impairments, listen: str | None = None, spawn: bool = True,
              plots: bool = True, gif: bool = False, progress: Any = False,
              start_timeout: float = 120.0, run_timeout: float | None = None,
              procs_out: list | None = None, recorder_out: list | None = None,
              run_id: str | None = None):
    """Run ``cfg`` as a fleet of robot processes over Zenoh; returns the SimulationResult.

    Parameters
    ----------
    procs_out, recorder_out : list, optional
        Receive the ``subprocess.Popen`` of every robot started and the
        :class:`~dmpc.recorder.Recorder` (to watch or fault a run from a test).
    run_id : str, optional
        Key prefix of the run (default: made from the pid and the clock).
    """
    from .recorder import Recorder
    from .transport.zenoh_transport import zenoh_available

    if not zenoh_available():
        raise ConfigError("--transport zenoh needs the 'eclipse-zenoh' package: "
                          "pip install \"sqpkit[zenoh]\".")
    _check_fleet_config(cfg)
    endpoint = listen or f"tcp/127.0.0.1:{free_port()}"
    connect = endpoint.replace("0.0.0.0", "127.0.0.1")
    if run_id is None:  # robots started by hand use `dmpc robot`'s default run id
        run_id = f"r{os.getpid()}x{time.time_ns() % 10**9}" if spawn else "dmpc"
    procs: list = procs_out if procs_out is not None else []
    tmp = tempfile.TemporaryDirectory(prefix="dmpc-fleet-")
    main_thread = threading.current_thread() is threading.main_thread()
    old = {s: signal.getsignal(s) for s in (signal.SIGINT, signal.SIGTERM)} if main_thread \
        else {}  # signal handlers can only be set from the main thread

    def handler(signum: int, frame: Any) -> None:
        raise _Stop(signum)

    for s in old:
        signal.signal(s, handler)
    rec = None
    bar = None
    try:
        rec = Recorder(cfg, endpoint, run_id, comms, impairments)
        if recorder_out is not None:
            recorder_out.append(rec)
        cfg_file = Path(tmp.name) / "config.json"
        cfg_file.write_text(json.dumps(cfg.to_dict()))
        logs = Path(tmp.name) if out is None else Path(out)
        logs.mkdir(parents=True, exist_ok=True)
        if spawn:
            for i in range(cfg.n_robots):
                cmd = [sys.executable, "-m", "dmpc", "robot", "--id", str(i + 1),
                       "--config", str(cfg_file), "--connect", connect, "--run-id", run_id,
                       "--parent-pid", str(os.getpid()), *comms.args(), *impairments.args()]
                with open(logs / f"robot_{i + 1}.log", "w") as log:
                    procs.append(subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT,
                                                  stdin=subprocess.DEVNULL))
        else:
            print(f"dmpc: recorder listening on {endpoint} (run id {run_id}); start the robots "
                  f"with: dmpc robot --id I --config FILE --connect {connect} --run-id {run_id}",
                  flush=True)

        def alive() -> bool:
            return not spawn or any(p.poll() is None for p in procs)

        if not rec.wait_for_robots(start_timeout, alive):
            if rec.mismatch:
                raise ConfigError("; ".join(rec.mismatch.values()) + ": start every robot with "
                                  "the same --scenario / --config as the recorder.")
            missing = [i + 1 for i in range(cfg.n_robots) if not rec.hello[i]]
            raise ConfigError(f"robots {missing} did not connect to {endpoint} within "
                              f"{start_timeout:g} s (see robot_*.log).")
        if progress:
            try:
                from tqdm import tqdm

                bar = tqdm(total=cfg.steps, desc=str(progress), unit="step")
            except ImportError:  # pragma: no cover
                bar = None
        rec.start()
        limit = run_timeout if run_timeout is not None else \
            60.0 + cfg.steps * max(cfg.Ts, 0.05) * 5
        wall = rec.collect(limit, alive, progress=bar)
        for p in procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:
                pass
        res = rec.result(wall, {"endpoint": endpoint, "robot_processes": len(procs),
                                "exit_codes": [p.poll() for p in procs]})
        if out is not None:
            res.save(out, plots=plots, gif=gif)
        return res
    finally:
        if bar is not None:
            bar.close()
        _terminate(procs)
        if rec is not None:
            rec.close()
        tmp.cleanup()
        for s, h in old.items():
            signal.signal(s, h)


# ---------------------------------------------------------------------------- dmpc robot
def add_robot_parser(sub: Any) -> argparse.ArgumentParser:
    """The ``dmpc robot`` subcommand."""
    r = sub.add_parser("robot", help="run one robot (controller + its plant) over Zenoh",
                       description="Run robot I's controller and its own plant simulation as "
                       "one process, exchanging predictions over Zenoh with the robots and the "
                       "recorder of `dmpc run --transport zenoh` (see dmpc/README.md).")
    r.add_argument("--id", type=int, required=True, metavar="I", help="robot, 1-based")
    r.add_argument("--config", type=Path, metavar="FILE",
                   help="TOML merged on top of --scenario, or a config.json written by a run; "
                   "the options below change it as in dmpc run (the recorder checks that every "
                   "robot runs its configuration)")
    r.add_argument("--scenario", default="circle", help="base scenario (default: circle)")
    r.add_argument("--horizon", type=int, metavar="NP", help="prediction horizon Np [steps]")
    r.add_argument("--duration", type=float, metavar="S", help="simulated time [s]")
    r.add_argument("--seed", type=int, help="seed of the run's SeedSequence")
    r.add_argument("--no-noise", action="store_true", help="switch the Gaussian noise off")
    for opt, text in (("--qp-solver", "sqpkit QP backend"), ("--hessian", "Hessian choice"),
                      ("--gradient", "gradient choice"), ("--collision", "collision mode")):
        r.add_argument(opt, metavar="NAME", help=f"{text} (as in dmpc run)")
    r.add_argument("--max-iter", type=int, metavar="N", help="SQP iteration limit per solve")
    r.add_argument("--tol", type=float, help="SQP KKT tolerance")
    r.add_argument("--connect", default="tcp/127.0.0.1:7447", metavar="ENDPOINT",
                   help="the recorder's Zenoh endpoint (default tcp/127.0.0.1:7447)")
    r.add_argument("--run-id", default="dmpc", help="run id printed by the recorder")
    r.add_argument("--parent-pid", type=int, help=argparse.SUPPRESS)
    r.add_argument("--start-timeout", type=float, default=120.0, metavar="S",
                   help="seconds to wait for the recorder's start (default 120)")
    add_comms_arguments(r, transport=False)
    return r


def robot_config(args: argparse.Namespace) -> ScenarioConfig:
    if args.config is not None and Path(args.config).suffix == ".json":
        try:
            data = json.loads(Path(args.config).read_text())
        except (OSError, ValueError) as exc:
            raise ConfigError(f"--config {str(args.config)!r}: {exc}") from None
        return config_from_dict(data)
    from .cli import configs_from_args

    if args.scenario == "all":
        raise ConfigError("dmpc robot runs one scenario; give --scenario sine or circle.")
    return configs_from_args(args)[0]


def robot_main(args: argparse.Namespace) -> int:
    """``dmpc robot``: returns the exit status."""
    from .robot import run_robot
    from .transport.zenoh_transport import zenoh_available

    if not zenoh_available():
        raise ConfigError("dmpc robot needs the 'eclipse-zenoh' package: "
                          "pip install \"sqpkit[zenoh]\".")
    cfg = robot_config(args)
    return run_robot(cfg, args.id - 1, args.connect, args.run_id, comms_from_args(args),
                     impairments_from_args(args), parent_pid=args.parent_pid,
                     start_timeout=args.start_timeout)


def fleet_main(args: argparse.Namespace, cfgs: list) -> int:
    """``dmpc run --transport zenoh``: every selected scenario as a fleet run."""
    from .cli import finish_runs, report_run

    comms, imp = comms_from_args(args), impairments_from_args(args)
    summary = {}
    try:
        for cfg in cfgs:
            res = run_fleet(cfg, args.out / cfg.name, comms, imp, listen=args.listen,
                            spawn=not args.no_spawn, plots=not args.no_plots, gif=args.gif,
                            progress=False if args.no_progress else cfg.name)
            m = res.metrics
            summary[cfg.name] = m
            c = m["comms"]
            report_run(m, args.out / cfg.name, [
                f"zenoh {c['mode']}: {c['robot_steps_missing']} robot-steps missing, "
                f"{c['missed_deadlines']} missed deadlines, lost {c['lost']}, latency p50 "
                f"{c['latency_ms']['p50']} ms"])
    except _Stop as stop:
        print(f"dmpc: stopped by signal {stop.signum}; robot processes terminated",
              file=sys.stderr)
        return 128 + stop.signum
    return finish_runs(summary, args.out, args.max_failure_share)
