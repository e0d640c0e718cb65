"""QP-backend table of the README: every installed backend alone (no fallback) on the feasible
problems of ``sqpkit.testing``, analytic gradients, BFGS; median wall time of ``--repeats`` runs.

    python bench/backend_table.py [--repeats 3] [--out bench/results/backends.txt]

Solved = SUCCESS status, objective within 1e-6 (relative) of the known optimum (or a known local
optimum for the multimodal problems) and violation <= 1e-6.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
import warnings
from pathlib import Path

os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

import numpy as np  # noqa: E402

import sqpkit  # noqa: E402
from sqpkit.testing import PROBLEMS  # noqa: E402


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--out", default="bench/results/backends.txt")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    problems = [p for p in PROBLEMS.values() if p.feasible]
    lines = [
        f"# sqpkit {sqpkit.__version__}, {cpu_name()}, {os.cpu_count()} cores, "
        f"Python {platform.python_version()}, numpy {np.__version__}",
        f"# {len(problems)} feasible catalogue problems, analytic gradients, BFGS, no fallback, "
        f"median of {args.repeats} runs",
        "| backend | solved | total time [s] | median per problem [ms] | not solved |",
        "|---|---|---|---|---|",
    ]
    for backend in sqpkit.available_backends():
        solved, times, missed = 0, [], []
        for p in problems:
            kw = p.scipy_kwargs(jac="analytic")
            runs = []
            for _ in range(args.repeats):
                t0 = time.perf_counter()
                res = sqpkit.minimize(**kw, qp_solver=backend, options={"qp_fallback": None})
                runs.append(time.perf_counter() - t0)
            times.append(float(np.median(runs)))
            ok = res.success and p.is_optimal_value(res.fun, local=True) and \
                p.violation(res.x) <= 1e-6
            solved += ok
            if not ok:
                missed.append(p.name)
        lines.append(f"| {backend} | {solved}/{len(problems)} | {sum(times):.2f} | "
                     f"{1e3 * float(np.median(times)):.2f} | {', '.join(missed)} |")
        print(lines[-1], flush=True)
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    Path(args.out).write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
