"""The real-time speed targets at Np = 10, side by side (issue: real-time speed, item 1): the
default DMPC scenario in closed loop with each local solver, repeated, interleaved.

    python bench/targets.py [--repeats 3] [--duration S] [--out bench/results/targets.md]

Every configuration runs the same seeded closed loop (noise on) ``--repeats`` times; the rounds
are interleaved (config A, B, C, ..., then A, B, C, ... again) so that the load of this shared
machine spreads over all of them alike. Per run: the median and p95 of the per robot-step solve
time (solve call only, problem building excluded); reported: the median over the runs, each
configuration's ratio to sqpkit's median in the same run set, formation RMS (mean over followers,
after the transient), SQP iterations and fallbacks. Stopping rules are the scenario's
(``solver.tol`` = 1e-6 for sqpkit's scaled KKT test and SLSQP's ``ftol``) and bench/README.md's
for IPOPT and sqpmethod; none is loosened for speed.
"""

from __future__ import annotations

import argparse
import platform
import statistics
import time

from bench.environment import describe, pin_threads

pin_threads(1)  # before NumPy is imported (by dmpc and the solvers)

#: (label, bench configuration name); the first is the reference of the ratios.
CONFIGS = [
    ("sqpkit, DAQP, BFGS, warm (default)", "sqpkit-daqp-an-bfgs-warm"),
    ("sqpkit, DAQP, Gauss-Newton, warm", "sqpkit-daqp-an-gn-warm"),
    ("sqpkit, DAQP, exact Hessian (Newton), warm", "sqpkit-daqp-an-exact-warm"),
    ("SLSQP, forward differences (paper)", "slsqp-fd"),
    ("SLSQP, same analytic gradient", "slsqp-an"),
    ("CasADi sqpmethod, Gauss-Newton, qrqp, parametric, warm", "sqpmethod-gn-warm"),
    ("IPOPT, exact Hessian, parametric, warm", "ipopt-exact-warm"),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--duration", type=float, default=None,
                    help="simulated time [s] (default: the scenario's)")
    ap.add_argument("--out", default="bench/results/targets.md")
    args = ap.parse_args()

    import dmpc

    from bench.closed_loop import run_closed_loop
    from bench.summary import write_markdown
    from bench.solvers import all_specs, casadi_available

    specs = all_specs()
    configs = [(lab, specs[name]) for lab, name in CONFIGS
               if specs[name].family not in ("ipopt", "sqpmethod") or casadi_available()]
    cfg = dmpc.load_scenario("circle")
    if args.duration is not None:
        cfg = cfg.replace(duration=args.duration)
    payload = {"config": cfg.to_dict()}
    runs: dict[str, list[dict]] = {lab: [] for lab, _ in configs}
    t0 = time.perf_counter()
    for r in range(args.repeats):
        for lab, spec in configs:
            rec = run_closed_loop(spec, payload)
            runs[lab].append(rec)
            print(f"round {r + 1}: {lab}: {1e3 * rec['t_solve_median']:.3f} ms median, "
                  f"RMS {1e3 * rec['formation_rms']:.2f} mm", flush=True)
    wall = time.perf_counter() - t0
    med = statistics.median
    rows = []
    for lab, spec in configs:
        rr = runs[lab]
        rows.append((lab, spec.name, med(x["t_solve_median"] for x in rr),
                     med(x["t_solve_p95"] for x in rr), [x["t_solve_median"] for x in rr],
                     med(x["formation_rms"] for x in rr), med(x["nit_mean"] for x in rr),
                     max(x["failures"] for x in rr)))
    ref = rows[0]
    env = describe()
    vers = env["packages"]
    mach = env["machine"]
    lines = [
        "# Real-time targets at Np = 10: the default scenario in closed loop, side by side",
        "",
        f"* **Command:** `python bench/targets.py --repeats {args.repeats}"
        + (f" --duration {args.duration}" if args.duration is not None else "") + "`"
        f" ({time.strftime('%Y-%m-%d')}, {wall / 60:.1f} min)",
        f"* **Machine:** {mach['cpu'] or platform.processor()} ({mach['cpu_logical']} logical "
        f"CPUs, {mach['memory_gb']} GB; shared and noisy), Python {env['python']['version']}, "
        f"BLAS threads pinned to 1, git `{((env['git'] or {}).get('commit') or '?')[:12]}`",
        "* **Versions:** " + ", ".join(f"{k} {vers[k]}" for k in
                                       ("sqpkit", "numpy", "scipy", "daqp", "casadi") if k in vers),
        f"* **Scenario:** `circle` (5 robots, Np = {cfg.horizon}, {cfg.duration:.0f} s, "
        f"{round(cfg.duration / cfg.Ts)} steps x 5 robots per run, noise on, seed "
        f"{cfg.seed}); {args.repeats} runs per configuration, rounds interleaved",
        "* **Stopping rules:** sqpkit `tol=1e-6` (scaled KKT), `constraint_tol=1e-8`; SLSQP "
        "`ftol=1e-6`; IPOPT `tol=1e-8`; sqpmethod `tol_pr=tol_du=1e-8` (none loosened for speed)",
        "",
        "Per robot-step solve time: median over the runs of each run's median (and p95); "
        "'x sqpkit' = that median / sqpkit default's.",
        "",
        "| configuration | solve median [ms] | p95 [ms] | x sqpkit | run medians [ms] | "
        "formation RMS [mm] | vs sqpkit RMS | SQP it. (mean) | fallbacks |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for lab, name, tm, tp, each, rms, nit, fails in rows:
        lines.append(
            f"| {lab} (`{name}`) | {1e3 * tm:.3f} | {1e3 * tp:.3f} | {tm / ref[2]:.2f} | "
            + ", ".join(f"{1e3 * t:.3f}" for t in each)
            + f" | {1e3 * rms:.2f} | {100 * (rms / ref[5] - 1):+.1f} % | {nit:.2f} | {fails} |")
    write_markdown(args.out, lines)


if __name__ == "__main__":
    main()
