"""Real-time mode of the DMPC (issue: real-time speed, item 5): one or k SQP iterations per step,
or a per-solve time budget, against full convergence, on the default scenarios.

    python bench/realtime.py [--scenario circle] [--repeats 3] [--out bench/results/realtime.md]

Each configuration runs the same seeded closed loop (noise on), in interleaved rounds; reported:
formation RMS (mean over followers, after the transient), per robot-step solve time (median and
p95, medians over repeats), SQP iterations, fallbacks. The closed-loop error of a budget run is
compared with the fully converged run of the same seed.
"""

from __future__ import annotations

import argparse
import os
import statistics

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import dmpc  # noqa: E402

from bench.summary import write_markdown  # noqa: E402

CONFIGS = [
    ("full convergence (tol 1e-6)", {}),
    ("full convergence, exact Hessian (Newton)", {"solver.hessian": "exact"}),
    ("real-time, 1 iteration", {"solver.max_iter": 1, "solver.real_time": True}),
    ("real-time, 2 iterations", {"solver.max_iter": 2, "solver.real_time": True}),
    ("real-time, 3 iterations", {"solver.max_iter": 3, "solver.real_time": True}),
    ("real-time, 1 iteration, Gauss-Newton",
     {"solver.max_iter": 1, "solver.real_time": True, "solver.hessian": "gauss-newton"}),
    ("real-time, 1 iteration, exact Hessian (Newton)",
     {"solver.max_iter": 1, "solver.real_time": True, "solver.hessian": "exact"}),
    ("time budget 0.5 ms", {"solver.max_time": 5e-4, "solver.real_time": True}),
]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenario", default="circle")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench/results/realtime.md")
    args = ap.parse_args()
    all_runs: dict[str, list[dict]] = {label: [] for label, _ in CONFIGS}
    for r in range(args.repeats):  # interleaved rounds: a busy spell hits every configuration
        for label, changes in CONFIGS:
            all_runs[label].append(dmpc.run(dmpc.load_scenario(args.scenario, **changes)).metrics)
            print(f"round {r + 1}: {label}", flush=True)
    rows = []
    for label, _ in CONFIGS:
        runs = all_runs[label]
        m = runs[0]
        med = statistics.median(r["solve_time_ms"]["median"] for r in runs)
        p95 = statistics.median(r["solve_time_ms"]["p95"] for r in runs)
        rms = statistics.mean(m["formation_rms"].values())
        rows.append((label, rms, max(m["formation_max"].values()), med, p95,
                     m["sqp_iterations"]["mean"], m["failures"], m["min_distance"]))
        print(rows[-1], flush=True)
    base = rows[0][1]
    lines = [
        f"# Real-time mode, scenario `{args.scenario}` (noise on, seed 0), "
        f"median of {args.repeats} interleaved runs for times",
        "",
        "| configuration | formation RMS [mm] | vs full | formation max [mm] | solve median [ms] "
        "| solve p95 [ms] | SQP it. (mean) | fallbacks | min distance [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for label, rms, mx, med, p95, it, fails, dmin in rows:
        lines.append(f"| {label} | {1e3 * rms:.2f} | {100 * (rms / base - 1):+.1f} % | "
                     f"{1e3 * mx:.1f} | {med:.3f} | {p95:.3f} | {it:.2f} | {fails} | {dmin:.3f} |")
    write_markdown(args.out, lines)


if __name__ == "__main__":
    main()
