"""Constant memory over long closed-loop runs (issue: real-time speed, item 4): peak RSS of a
1 000-step and a 10 000-step run of the default circle scenario, each in a fresh process.

    python bench/memory.py [--steps 1000 10000] [--out bench/results/memory.md]

The per-step log grows linearly by design (about 0.3 kB per step for five robots); anything
beyond that would be a leak. The log size is reported next to the RSS.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from bench.summary import write_markdown

CHILD = r"""
import json, resource, sys, time
import dmpc
steps = int(sys.argv[1])
cfg = dmpc.load_scenario("circle", duration=steps * 0.1, **{"noise.enabled": True})
t0 = time.perf_counter()
res = dmpc.run(cfg)
wall = time.perf_counter() - t0
log_bytes = sum(v.nbytes for v in vars(res).values() if hasattr(v, "nbytes"))
print(json.dumps({"steps": res.metrics["steps"], "peak_rss_mb": resource.getrusage(
    resource.RUSAGE_SELF).ru_maxrss / 1024.0, "log_mb": log_bytes / 2**20, "wall_s": wall,
    "failures": res.metrics["failures"]}))
"""


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="+", default=[1000, 10000])
    ap.add_argument("--out", default="bench/results/memory.md")
    args = ap.parse_args()
    env = dict(os.environ, OMP_NUM_THREADS="1", OPENBLAS_NUM_THREADS="1")
    rows = []
    for steps in args.steps:
        out = subprocess.run([sys.executable, "-c", CHILD, str(steps)], env=env, check=True,
                             capture_output=True, text=True).stdout.strip().splitlines()[-1]
        rows.append(json.loads(out))
        print(rows[-1], flush=True)
    lines = ["# Peak RSS of long closed-loop runs (circle, 5 robots, noise on)", "",
             "| steps | peak RSS [MB] | of which the log [MB] | wall time [s] | fallbacks |",
             "|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['steps']} | {r['peak_rss_mb']:.1f} | {r['log_mb']:.1f} | "
                     f"{r['wall_s']:.1f} | {r['failures']} |")
    if len(rows) >= 2:
        d_rss = rows[-1]["peak_rss_mb"] - rows[0]["peak_rss_mb"]
        d_log = rows[-1]["log_mb"] - rows[0]["log_mb"]
        lines += ["", f"Growth from {rows[0]['steps']} to {rows[-1]['steps']} steps: "
                      f"{d_rss:.1f} MB RSS for {d_log:.1f} MB more log."]
    write_markdown(args.out, lines)


if __name__ == "__main__":
    main()
