"""DMPC under communication impairments, and the cost of running it over Zenoh (issue 14).

    python -m bench study comms [--scenario circle] [--delays 0,1,2,3,4,5]
        [--losses 0,0.1,0.2,0.3,0.4,0.5] [--rounds 3] [--realtime-duration S]
        [--out bench/results/comms.md]

1. **Impairment grid**: formation RMS (mean over the followers, after the transient) and the
   minimum inter-robot distance against a fixed delay of 0-5 steps and a loss probability of
   0-50 % on every link, on the default scenario (noise on, seed 0). The runs use the in-process
   transport with the seeded impairment model; a lockstep run over Zenoh with the same model is
   equal to it bit for bit (tests/test_dmpc_transport_zenoh.py), so the grid holds for Zenoh.
2. **Latency**: the age of every prediction at the recorder (receive minus send time, same
   clock) on the loopback interface, p50/p95, in lockstep and in real time.
3. **Cost per step**: wall-clock seconds per control step of the whole fleet, in-process against
   five robot processes over Zenoh in lockstep, in interleaved rounds (medians).
4. **Real time**: the five robots on their own clocks at Ts = 0.1 s; missed deadlines counted.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

import bench  # noqa: F401  (pins the BLAS/OpenMP threads, as for every study)
import dmpc
from dmpc.impairments import Impairments
from dmpc.transport.base import CommsOptions

__all__ = ["cost_per_step", "grid", "main", "real_time"]


def _floats(text: str) -> list[float]:
    try:
        return [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not a comma-separated list of numbers") from None


def _scenario(name: str, duration: float | None = None, **changes) -> dmpc.ScenarioConfig:
    cfg = dmpc.load_scenario(name, **changes)
    return cfg.replace(duration=duration) if duration is not None else cfg


def grid(scenario: str, delays: list[float], losses: list[float], noise: bool = True,
         duration: float | None = None) -> list[dict]:
    """One in-process run per (delay [steps], loss) on ``scenario``."""
    rows = []
    for d in delays:
        for p in losses:
            cfg = _scenario(scenario, duration, **{"noise.enabled": noise})
            imp = Impairments(delay=d * cfg.Ts, loss=p)
            t = time.perf_counter()
            res = dmpc.run(cfg, impairments=imp)
            m = res.metrics
            c = m.get("comms", {})
            after = res.time >= min(cfg.metrics_skip, res.time[-1])
            rows.append({"delay_steps": d, "loss": p,
                         "formation_rms_mm": 1e3 * statistics.mean(m["formation_rms"].values()),
                         "formation_max_mm": 1e3 * max(m["formation_max"].values()),
                         "min_distance_m": m["min_distance"],
                         "min_distance_time_s": m.get("min_distance_time_s"),
                         "min_distance_after_m": float(res.min_distance[after].min()),
                         "failures": m["failures"],
                         "stale_uses": c.get("stale_uses", 0),
                         "age_p95_s": c.get("message_age_s", {}).get("p95", 0.0)})
            rows[-1]["noise"] = noise
            rms = rows[-1]["formation_rms_mm"]
            print(f"noise {noise}, delay {d:g} steps, loss {p:.0%}: rms {rms:.2f} mm,"
                  f" min distance after the transient {rows[-1]['min_distance_after_m']:.3f} m"
                  f" ({time.perf_counter() - t:.1f} s)",
                  flush=True)
    return rows


def cost_per_step(scenario: str, repeats: int, duration: float | None = None) -> dict:
    """Fleet wall time per step: in-process and Zenoh lockstep, interleaved rounds."""
    from dmpc.fleet import run_fleet

    cfg = _scenario(scenario, duration)
    out: dict = {"in-process": [], "zenoh": [], "latency_p50_ms": [], "latency_p95_ms": [],
                 "equal": []}
    for r in range(repeats):
        # (the robot processes solve alone: the in-process run with one solve per robot)
        ref = dmpc.run(cfg.replace(**{"solver.batch": False}))
        out["in-process"].append(ref.wall_time / cfg.steps)
        res = run_fleet(cfg, None, CommsOptions(), Impairments(), plots=False)
        out["zenoh"].append(res.wall_time / cfg.steps)
        lat = res.metrics["comms"]["latency_ms"]
        out["latency_p50_ms"].append(lat["p50"])
        out["latency_p95_ms"].append(lat["p95"])
        out["equal"].append(bool(np.array_equal(res.states, ref.states)
                                 and np.array_equal(res.inputs, ref.inputs)))
        print(f"round {r + 1}: in-process {1e3 * out['in-process'][-1]:.2f} ms/step, zenoh "
              f"{1e3 * out['zenoh'][-1]:.2f} ms/step, equal {out['equal'][-1]}", flush=True)
    return out


def real_time(scenario: str, duration: float | None) -> dict:
    """One real-time fleet run (own clocks at Ts); its comms metrics."""
    from dmpc.fleet import run_fleet

    cfg = dmpc.load_scenario(scenario)
    if duration is not None:
        cfg = cfg.replace(duration=duration)
    res = run_fleet(cfg, None, CommsOptions(mode="real-time"), Impairments(), plots=False)
    m = res.metrics
    c = m["comms"]
    print(f"real time {scenario}: {c['missed_deadlines']} missed deadlines, latency "
          f"{c['latency_ms']}, rms {1e3 * statistics.mean(m['formation_rms'].values()):.2f} mm",
          flush=True)
    return {"scenario": scenario, "steps": cfg.steps, "robot_steps": cfg.steps * cfg.n_robots,
            "missed_deadlines": c["missed_deadlines"], "latency_ms": c["latency_ms"],
            "message_age_s": c["message_age_s"], "stale_uses": c["stale_uses"],
            "step_wall_ms": c["step_wall_ms"], "missing": c["robot_steps_missing"],
            "formation_rms_mm": 1e3 * statistics.mean(m["formation_rms"].values()),
            "min_distance_m": m["min_distance"], "failures": m["failures"]}


def figure(grids: list, path: Path, d_safe: float) -> None:
    """Formation RMS and minimum distance against delay, one line per loss; one row of panels
    per ``(title, rows)`` in ``grids``."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(grids), 2, figsize=(10, 3.8 * len(grids)), squeeze=False)
    for (title, rows), ax in zip(grids, axes):
        for p in sorted({r["loss"] for r in rows}):
            sel = sorted((r for r in rows if r["loss"] == p), key=lambda r: r["delay_steps"])
            d = [r["delay_steps"] for r in sel]
            ax[0].plot(d, [r["formation_rms_mm"] for r in sel], "o-", label=f"loss {p:.0%}")
            ax[1].plot(d, [r["min_distance_after_m"] for r in sel], "o-",
                       label=f"loss {p:.0%}")
        ax[0].set_ylabel("formation RMS, mean of followers [mm]")
        ax[0].set_title(title, fontsize=10)
        ax[1].axhline(d_safe, color="k", ls="--", lw=1, label="d_safe")
        ax[1].set_ylabel("min inter-robot distance after 5 s [m]")
        ax[1].set_ylim(0, None)
        for a in ax:
            a.set_xlabel("delay [steps of Ts = 0.1 s]")
            a.grid(alpha=0.3)
            a.legend(fontsize=7)
    fig.suptitle("DMPC under message delay and loss on every link (seeded), default scenario")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _table(rows: list[dict], delays: list, losses: list) -> list[str]:
    cell = {(r["delay_steps"], r["loss"]): r for r in rows}
    out = ["| delay [steps] | " + " | ".join(f"loss {p:.0%}" for p in losses) + " |",
           "|---|" + "---|" * len(losses)]
    for d in delays:
        out.append(f"| {d:g} | " + " | ".join(
            f"{cell[(d, p)]['formation_rms_mm']:.2f} / "
            f"{cell[(d, p)]['min_distance_after_m']:.3f}"
            for p in losses) + " |")
    return out


def main(argv: list[str] | None = None) -> int:
    from bench.study import Clock, check_rounds, header, parser, write

    ap = parser("comms", __doc__, rounds=3)
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--delays", type=_floats, default=[0, 1, 2, 3, 4, 5],
                    help="delays in steps (comma-separated)")
    ap.add_argument("--losses", type=_floats, default=[0, 0.1, 0.2, 0.3, 0.4, 0.5],
                    help="loss probabilities (comma-separated)")
    ap.add_argument("--duration", type=float, default=None, metavar="S",
                    help="shorten every run (default: the scenario's duration)")
    ap.add_argument("--realtime-duration", type=float, default=None, metavar="S",
                    help="shorten the real-time runs (default: --duration)")
    ap.add_argument("--no-noise-grid", action=argparse.BooleanOptionalAction, default=True,
                    help="also the grid without noise (default: yes)")
    args = ap.parse_args(argv)
    check_rounds(ap, args)
    if args.quick:  # a tiny run of every code path, for the test suite
        args.delays, args.losses, args.rounds = [0, 2], [0, 0.5], 1
        args.duration, args.no_noise_grid = 1.0, False
    clock = Clock()
    from bench.environment import describe

    env = describe(["python", "-m", "bench", "study", "comms", *(argv if argv is not None
                                                        else sys.argv[1:])])
    try:
        from importlib.metadata import version

        env["packages"]["eclipse-zenoh"] = version("eclipse-zenoh")
    except Exception:  # noqa: BLE001 - recorded as absent
        env["packages"]["eclipse-zenoh"] = None
    dur, rt_dur = args.duration, args.realtime_duration
    rows = grid(args.scenario, args.delays, args.losses, noise=True, duration=dur)
    quiet = grid(args.scenario, args.delays, args.losses, noise=False, duration=dur) \
        if args.no_noise_grid else []
    cost = cost_per_step(args.scenario, args.rounds, dur)
    rt = [real_time(s, rt_dur if rt_dur is not None else dur) for s in dmpc.SCENARIOS]
    d_safe = dmpc.load_scenario(args.scenario).d_safe
    png = args.out.with_suffix(".png")
    args.out.parent.mkdir(parents=True, exist_ok=True)
    figure([("noise on", rows)] + ([("noise off", quiet)] if quiet else []), png, d_safe)
    records = {"environment": env, "grid": rows, "grid_no_noise": quiet, "cost": cost,
               "real_time": rt}

    losses = sorted({r["loss"] for r in rows})
    delays = sorted({r["delay_steps"] for r in rows})
    pk = env["packages"]
    clock.stop()
    lines = header("DMPC over real processes: impairments, latency, cost", "comms",
                   list(argv if argv is not None else sys.argv[1:]), clock,
                   notes=[f"eclipse-zenoh {pk.get('eclipse-zenoh')}; all endpoints on "
                          "127.0.0.1"])
    lines += [
        f"## Formation RMS and minimum distance against delay and loss ({args.scenario}, noise "
        "on, seed 0)", "",
        f"![impairments]({png.name})", "",
        "Every link (sender -> receiver) drops each prediction with the given probability and "
        "delays the rest by a fixed number of steps (seeded model, `dmpc/impairments.py`). A "
        "robot uses the newest prediction it has, shifted by its age; older than 5 steps it "
        "is stale: no consensus term, collision avoidance against it with a 0.1 m wider "
        "radius. Formation RMS in mm (mean over the 4 followers, after 5 s) / minimum "
        "distance over all pairs after 5 s in m (d_safe 0.5):", "",
    ]
    lines += _table(rows, delays, losses)
    if quiet:
        lines += ["", "The same without noise (the noise's 22 mm hide what the exchange adds; "
                  "the followers also know the leader's reference, so their tracking term "
                  "keeps them near their slots when the consensus term weakens):", ""]
        lines += _table(quiet, delays, losses)
    whole = {(round(r["min_distance_m"], 4), r["min_distance_time_s"]) for r in rows + quiet}
    if len(whole) == 1:
        (dm, tm), = whole
        lines += ["", f"Over the whole run the minimum distance is {dm:.3f} m at t = {tm} s in "
                  "every cell: the initial placement, before any message matters."]
    else:
        lines += ["", "Whole-run minimum distances (including the start) are in the JSON."]
    fails = sum(r["failures"] for r in rows + quiet)
    stale = max(r["stale_uses"] for r in rows + quiet)
    lines += ["", f"Failures (fallbacks) over the whole grid: {fails}; most stale uses in one "
              f"run: {stale}.", ""]
    ip = statistics.median(cost["in-process"]) * 1e3
    zn = statistics.median(cost["zenoh"]) * 1e3
    lines += [
        "## Latency and wall-clock cost per step (loopback)", "",
        f"{args.rounds} interleaved rounds of the full {args.scenario} scenario "
        f"({_scenario(args.scenario, dur).steps} steps, 5 robots); medians over rounds.", "",
        "| | value |", "|---|---|",
        f"| fleet wall time per step, in-process (one loop) | {ip:.2f} ms |",
        f"| fleet wall time per step, Zenoh lockstep (5 robot processes + recorder) | "
        f"{zn:.2f} ms ({zn / ip:.2f}x) |",
        f"| prediction latency at the recorder, lockstep, p50 / p95 | "
        f"{statistics.median(cost['latency_p50_ms']):.3f} / "
        f"{statistics.median(cost['latency_p95_ms']):.3f} ms |",
        f"| Zenoh lockstep run equal to in-process (states and inputs, bit for bit) | "
        f"{sum(cost['equal'])} of {len(cost['equal'])} rounds |",
        "", "In lockstep the latency includes the time a message waits in a busy 2-core "
        "machine's run queue (6 processes); see the real-time runs below for an idle "
        "exchange.", "",
        "## Real time: every robot on its own clock at Ts = 0.1 s", "",
        "| scenario | robot-steps | missed deadlines | latency p50 / p95 [ms] | used age "
        "median / p95 / max [ms] | robot step wall median [ms] | formation RMS [mm] | min "
        "distance [m] | failures |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rt:
        a = r["message_age_s"]
        lines.append(
            f"| {r['scenario']} | {r['robot_steps'] - r['missing']} of {r['robot_steps']} | "
            f"{r['missed_deadlines']} | {r['latency_ms']['p50']:.3f} / "
            f"{r['latency_ms']['p95']:.3f} | {1e3 * a['median']:.2f} / {1e3 * a['p95']:.2f} / "
            f"{1e3 * a['max']:.2f} | {r['step_wall_ms']['median']:.2f} | "
            f"{r['formation_rms_mm']:.2f} | {r['min_distance_m']:.3f} | {r['failures']} |")
    lines += ["", "A deadline is missed when a robot's step (publish, wait at most 0.3 Ts for the "
              "same step's predictions, solve, apply) ends after the start of its next period.",
              f"Raw numbers and the full environment: [{args.out.with_suffix('.json').name}]"
              f"({args.out.with_suffix('.json').name})."]
    write(args.out, lines, records)
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
