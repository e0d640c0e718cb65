"""Command line: ``dmpc run`` (also ``python -m dmpc run``).

Examples
--------
The main job (both scenarios of the paper, one sub-folder each)::

    dmpc run --scenario all --out results

One scenario, Gauss-Newton Hessian, no noise, with an animation::

    dmpc run --scenario circle --hessian gauss-newton --no-noise --gif --out results

Exit status (for scripts):

* 0: every run was safe and its local solves converged (up to ``--max-failure-share``);
* 2: a configuration or set-up error, found before any run starts (the message names the
  setting: a bad value, an output folder that is not writable, figures asked for without
  matplotlib);
* 3: a run was unsafe: some pair of robots came closer than ``d_safe``;
* 4: a run was safe, but more than ``--max-failure-share`` of its local solves failed, or a
  local solver raised.

The end of each run prints its safety and health (unsafe samples, failed solves, solver
exceptions, QP fallback backends, a run too short for the metrics window).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import sys
import tempfile
from pathlib import Path
from typing import Optional, Sequence

from .config import GRADIENTS, HESSIANS, SCENARIOS, ScenarioConfig, load_config, load_scenario
from .errors import ConfigError

__all__ = ["main", "build_parser", "configs_from_args", "EXIT_OK", "EXIT_CONFIG", "EXIT_UNSAFE",
           "EXIT_FAILED_SOLVES"]

#: Exit statuses of ``dmpc run`` (see the module docstring).
EXIT_OK, EXIT_CONFIG, EXIT_UNSAFE, EXIT_FAILED_SOLVES = 0, 2, 3, 4


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="dmpc",
        description="Leader-follower DMPC of omnidirectional robots solved with SQP (sqpkit).",
    )
    sub = p.add_subparsers(dest="command", required=True)
    r = sub.add_parser("run", help="run one or all scenarios, write metrics, logs and figures",
                       description="Run the closed-loop DMPC simulation(s) and write "
                       "metrics.json, log.npz, log.csv, config.json and PNG figures into "
                       "OUT/<scenario>/.")
    r.add_argument("--scenario", default="all",
                   help=f"{' | '.join(SCENARIOS)} | all (default: all)")
    r.add_argument("--config", type=Path, metavar="FILE.toml",
                   help="TOML file merged on top of the scenario (same layout as "
                   "dmpc/scenarios/circle.toml; every key optional)")
    r.add_argument("--horizon", type=int, metavar="NP", help="prediction horizon Np [steps]")
    r.add_argument("--duration", type=float, metavar="S", help="simulated time [s]")
    r.add_argument("--qp-solver", metavar="NAME", help="sqpkit QP backend (default: sqpkit's)")
    r.add_argument("--hessian", metavar="NAME",
                   help=f"{' | '.join(HESSIANS)} (default: bfgs, as in the paper)")
    r.add_argument("--gradient", metavar="NAME",
                   help=f"{' | '.join(GRADIENTS)} (default: analytic adjoint; fd = eq. 25)")
    r.add_argument("--exchange", metavar="ORDER", help="synchronous | gauss-seidel")
    r.add_argument("--collision", metavar="MODE", help="constraint | penalty | off")
    r.add_argument("--max-iter", type=int, metavar="N", help="SQP iteration limit per solve")
    r.add_argument("--tol", type=float, help="SQP KKT tolerance")
    r.add_argument("--max-time", type=float, metavar="S", help="time budget per local solve [s]")
    r.add_argument("--real-time", action="store_true",
                   help="apply budget-limited solves (with --max-iter / --max-time), as in the "
                        "real-time iteration")
    r.add_argument("--batch", action=argparse.BooleanOptionalAction, default=None,
                   help="--batch: solve the robots' local problems of each step together as one "
                        "batched SQP, an error where it cannot run; --no-batch: one solve per "
                        "robot (solver.batch; default: batched wherever the settings allow it)")
    r.add_argument("--no-noise", action="store_true", help="switch the Gaussian noise off")
    r.add_argument("--seed", type=int, help="seed of the run's SeedSequence")
    r.add_argument("--out", type=Path, default=Path("results"), metavar="DIR",
                   help="output folder (default: results)")
    r.add_argument("--gif", action="store_true", help="also write animation.gif")
    r.add_argument("--no-plots", action="store_true", help="skip the figures")
    r.add_argument("--no-progress", action="store_true", help="no progress bar")
    r.add_argument("--max-failure-share", type=float, default=0.0, metavar="F",
                   help="share of failed local solves (0-1) above which the exit status is 4 "
                        "(default 0: any failed solve)")
    from .fleet import add_comms_arguments, add_robot_parser

    add_comms_arguments(r)  # --transport, --mode, impairments, stale rule (dmpc/fleet.py)
    add_robot_parser(sub)  # dmpc robot --id I [--config FILE] [--connect ENDPOINT]
    s = sub.add_parser("show", help="print the effective configuration as JSON")
    for a in ("--scenario", "--config", "--horizon", "--duration", "--hessian", "--gradient",
              "--seed"):
        kw: dict = {"type": Path} if a == "--config" else {}
        if a in ("--horizon", "--seed"):
            kw = {"type": int}
        if a == "--duration":
            kw = {"type": float}
        s.add_argument(a, default="circle" if a == "--scenario" else None, **kw)
    s.add_argument("--no-noise", action="store_true")
    return p


def configs_from_args(args: argparse.Namespace) -> list[ScenarioConfig]:
    """The scenario configurations selected by parsed command-line arguments.

    Raises
    ------
    ConfigError
        On an unknown scenario or an invalid setting.
    """
    names = list(SCENARIOS) if args.scenario == "all" else [args.scenario]
    changes: dict = {}
    if getattr(args, "horizon", None) is not None:
        changes["horizon"] = args.horizon
    if getattr(args, "duration", None) is not None:
        changes["duration"] = args.duration
    if getattr(args, "seed", None) is not None:
        changes["seed"] = args.seed
    if getattr(args, "no_noise", False):
        changes["noise.enabled"] = False
    if getattr(args, "real_time", False):
        changes["solver.real_time"] = True
    if getattr(args, "batch", None) is not None:
        changes["solver.batch"] = args.batch
    for opt, key in (("qp_solver", "solver.qp_solver"), ("hessian", "solver.hessian"),
                     ("gradient", "solver.gradient"), ("max_iter", "solver.max_iter"),
                     ("tol", "solver.tol"), ("max_time", "solver.max_time"),
                     ("exchange", "controller.exchange"),
                     ("collision", "controller.collision")):
        v = getattr(args, opt, None)
        if v is not None:
            changes[key] = v
    cfgs = []
    for name in names:
        cfg = load_scenario(name)
        if args.config is not None:
            cfg = load_config(args.config, base=cfg)
        if changes:
            cfg = cfg.replace(**changes)
        cfgs.append(cfg)
    return cfgs


def _mm(v: Optional[float], fmt: str) -> str:
    return "n/a" if v is None else format(1e3 * v, fmt)


def _summary_line(m: dict) -> str:
    vals = [v for v in m["formation_rms"].values() if v is not None]
    worst = max(vals) if vals else None
    dmin = "n/a" if m["min_distance"] is None else f"{m['min_distance']:.3f}"
    st = m["solve_time_ms"]
    return (f"{m['scenario']:>8}: formation rms <= {_mm(worst, '7.2f')} mm, leader tracking rms "
            f"{_mm(m['tracking_rms_leader'], '6.2f')} mm, min distance {dmin} m, "
            f"solve {st['median'] or 0:.2f} ms median / {st['p95'] or 0:.2f}"
            f" ms p95, {m['failures']} failures, {m['wall_time_s']:.1f} s")


def check_output_folder(out: Path, names: Sequence[str]) -> None:
    """Before any run: ``out`` can be created and written, and every ``out/<name>`` stays in it.

    Raises
    ------
    ConfigError
    """
    try:
        out.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out, prefix=".dmpc-write-test-"):
            pass
    except OSError as exc:
        raise ConfigError(f"--out {str(out)!r} is not a writable folder: {exc}") from None
    root = out.resolve()
    for name in names:
        target = (out / name).resolve()
        if target.parent != root:
            raise ConfigError(
                f"scenario name {name!r} would write outside --out {str(out)!r} ({target}).")
        if target.exists() and not os.access(target, os.W_OK):
            raise ConfigError(f"--out: {str(target)!r} exists and is not writable.")


def check_plotting(args: argparse.Namespace) -> None:
    """Before any run: figures (the default, and ``--gif``) need the ``dmpc`` extra."""
    if args.no_plots:
        if args.gif:
            raise ConfigError("--gif is an animation figure: it cannot go with --no-plots.")
        return
    if importlib.util.find_spec("matplotlib") is None:
        raise ConfigError(
            "figures need matplotlib, which is not installed: pip install \"sqpkit[dmpc]\" "
            "(or run with --no-plots).")


def check_progress(args: argparse.Namespace) -> None:
    """The progress bar needs tqdm (the ``dmpc`` extra): say so and run without it."""
    if not args.no_progress and importlib.util.find_spec("tqdm") is None:
        print("dmpc: note: no progress bar: tqdm is not installed (pip install "
              "\"sqpkit[dmpc]\"); use --no-progress to silence this.", file=sys.stderr)
        args.no_progress = True


def run_exit_status(metrics: dict, max_failure_share: float) -> int:
    """The exit status a run's metrics call for (see the module docstring)."""
    if not metrics["safety"]["safe"]:
        return EXIT_UNSAFE
    h = metrics["health"]
    if h["solver_exceptions"] or h["failure_share"] > max_failure_share:
        return EXIT_FAILED_SOLVES
    return EXIT_OK


def _run(args: argparse.Namespace) -> int:
    from .fleet import comms_from_args, fleet_main, impairments_from_args
    from .simulation import Simulation

    if not 0.0 <= args.max_failure_share <= 1.0:
        raise ConfigError(f"--max-failure-share must be in [0, 1]; got {args.max_failure_share}.")
    cfgs = configs_from_args(args)
    check_output_folder(args.out, [c.name for c in cfgs])
    check_plotting(args)
    check_progress(args)
    if args.transport == "zenoh":
        return fleet_main(args, cfgs)
    if args.mode is not None:
        raise ConfigError("--mode applies to --transport zenoh; the in-process run is the "
                          "synchronous (lockstep) algorithm.")
    imp, comms = impairments_from_args(args), comms_from_args(args)
    try:  # sqpkit raises ValueError subclasses on a bad backend name or option
        sims = [Simulation(cfg, impairments=imp, comms=comms) for cfg in cfgs]
    except ValueError as exc:
        raise ConfigError(str(exc)) from None
    summary = {}
    for sim in sims:
        cfg = sim.cfg
        res = sim.run(progress=False if args.no_progress else cfg.name)
        out = res.save(args.out / cfg.name, plots=not args.no_plots, gif=args.gif)
        summary[cfg.name] = res.metrics
        report_run(res.metrics, out)
    return finish_runs(summary, args.out, args.max_failure_share)


def report_run(metrics: dict, out: Path, extra: Sequence[str] = ()) -> None:
    """Print one run's summary, safety and health (either transport)."""
    from .metrics import run_health

    print(_summary_line(metrics))
    for line in extra:
        print(f"          {line}")
    print(f"          -> {out}")
    problems = run_health(metrics)
    for line in problems:
        print(f"          {line}")
    if not problems:
        print("          safe: every pair kept d_safe; every local solve converged")


def finish_runs(summary: dict, out: Path, max_failure_share: float) -> int:
    """Write ``summary.json`` (strict JSON) for several runs; the exit status of them all:
    unsafe (3) before failed solves (4) before ok (0)."""
    if len(summary) > 1:
        (out / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False)
                                          + "\n")
    codes = [run_exit_status(m, max_failure_share) for m in summary.values()]
    return min((c for c in codes if c != EXIT_OK), default=EXIT_OK)


def _show(args: argparse.Namespace) -> int:
    args.qp_solver = None
    cfgs = configs_from_args(args)
    print(json.dumps([c.to_dict() for c in cfgs] if len(cfgs) > 1 else cfgs[0].to_dict(),
                     indent=2))
    return 0


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Entry point of the ``dmpc`` console script; returns the exit status."""
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        if args.command == "run":
            return _run(args)
        if args.command == "robot":
            from .fleet import robot_main

            return robot_main(args)
        return _show(args)
    except ConfigError as exc:
        print(f"dmpc: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
