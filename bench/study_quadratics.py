"""The quadratics target of issue 12: quasi-Newton at scale on a diagonal quadratic,
unconstrained and bound-constrained, sqpkit against SLSQP (and L-BFGS-B, the natural peer with
bounds), value and gradient only.

The problems (``n`` variables, ``x0 = 0``)::

    f(x) = 1/2 sum_i d_i (x_i - c_i)^2,   d_i = 10^(2 i / (n - 1))   (eigenvalues 1 ... 100)

unconstrained with ``c_i = 1``; bound-constrained with ``c_i = 2 sin(0.7 i + 0.3)`` and
``-1 <= x <= 1`` (about half the bounds active at the solution). Known optimum: ``x* =
clip(c, lb, ub)``. Configurations: sqpkit's default (``hessian='bfgs'``, ``limited_memory=
'auto'``: compact L-BFGS from n = 100, :mod:`sqpkit.lbfgs`), sqpkit's dense BFGS
(``limited_memory=False``, the behaviour before; up to ``--dense-max-n``), SLSQP and L-BFGS-B
(scipy defaults; SLSQP's ``maxiter`` raised to 1000 so that its default 100 does not end a run
early), each at n = 100, 300, 1000, 3000, and sqpkit's default alone at n = 10^5. Every solve
runs once per round, rounds interleaved over all configurations; a configuration whose first
solve took longer than ``--slow`` seconds runs in the first round only (its median is then of
one solve, said in the table). SLSQP's solves stop at ``--cap`` seconds (a callback raising
StopIteration, checked once per SLSQP iteration): such a run is reported as capped, with the
time it took. Per solve: wall and process CPU time, status, iterations, gradient evaluations,
the final ``||x - x*||_inf`` and projected-gradient norm ``||x - P(x - grad f)||_inf``
(the same first-order measure for every solver), and the time ratio to SLSQP.
"""

from __future__ import annotations

import math
import time
from typing import Any, Optional, Sequence

import numpy as np

from . import study

SIZES = (100, 300, 1000, 3000)
BIG = 100_000
KINDS = ("unconstrained", "bounds")
SOLVERS = ("sqpkit", "sqpkit-dense", "SLSQP", "L-BFGS-B")


def problem(n: int, kind: str) -> dict[str, Any]:
    """The quadratic of the module docstring: fun, jac, bounds, x0, x*."""
    i = np.arange(n)
    d = 10.0 ** (2.0 * i / max(n - 1, 1))
    bounded = kind == "bounds"
    c = 2.0 * np.sin(0.7 * i + 0.3) if bounded else np.ones(n)
    lb, ub = (-np.ones(n), np.ones(n)) if bounded else (np.full(n, -np.inf), np.full(n, np.inf))

    def fun(x: np.ndarray) -> float:
        r = x - c
        return 0.5 * float(d @ (r * r))

    def jac(x: np.ndarray) -> np.ndarray:
        return d * (x - c)

    return {"fun": fun, "jac": jac, "lb": lb, "ub": ub, "x0": np.zeros(n),
            "xstar": np.clip(c, lb, ub), "bounded": bounded}


def _solve(solver: str, n: int, kind: str, cap: float) -> dict[str, Any]:
    import scipy.optimize as so

    import sqpkit

    p = problem(n, kind)
    bounds = so.Bounds(p["lb"], p["ub"]) if p["bounded"] else None
    t0, c0 = time.perf_counter(), time.process_time()
    capped = False
    if solver.startswith("sqpkit"):
        opts = {"limited_memory": False} if solver == "sqpkit-dense" else {}
        r = sqpkit.minimize(p["fun"], p["x0"], jac=p["jac"], bounds=bounds, options=opts)
        status, nit, njev = r.status.name, int(r.nit), int(r.njev)
        extra = {"path": ",".join(r.qp_solvers)}
    else:
        def stop(*_: Any) -> None:
            if time.perf_counter() - t0 > cap:
                raise StopIteration
        opts = {"maxiter": 1000} if solver == "SLSQP" else {}
        r = so.minimize(p["fun"], p["x0"], jac=p["jac"], bounds=bounds, method=solver,
                        options=opts, callback=stop if solver == "SLSQP" else None)
        capped = solver == "SLSQP" and time.perf_counter() - t0 > cap and not r.success
        status = "CAPPED" if capped else ("SUCCESS" if r.success else f"status {r.status}")
        nit, njev, extra = int(r.nit), int(getattr(r, "njev", 0) or 0), {}
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    x = np.asarray(r.x)
    g = p["jac"](x)
    pg = float(np.max(np.abs(x - np.clip(x - g, p["lb"], p["ub"]))))
    return {"solver": solver, "n": n, "kind": kind, "wall": wall, "cpu": cpu,
            "status": status, "nit": nit, "njev": njev, "capped": capped,
            "xerr": float(np.max(np.abs(x - p["xstar"]))), "pgrad": pg, **extra}


def configurations(quick: bool, dense_max_n: int, big: bool) -> list[tuple[str, Any]]:
    sizes = (100,) if quick else SIZES
    out = []
    for kind in KINDS:
        for n in sizes:
            for s in SOLVERS:
                if s == "sqpkit-dense" and n > dense_max_n:
                    continue
                out.append((f"{kind} n={n} {s}", (s, n, kind)))
        if big and not quick:
            out.append((f"{kind} n={BIG} sqpkit", ("sqpkit", BIG, kind)))
    return out


def _table(kind: str, configs: list, runs: dict) -> tuple[list[str], list[str]]:
    lines = [f"## {kind.capitalize()}", "",
             "| n | solver | wall median [s] | CPU median [s] | solves | x SLSQP (wall) | status "
             "| iterations | gradient evals | `||x - x*||_inf` | projected gradient |",
             "|---|---|---|---|---|---|---|---|---|---|---|"]
    verdict = []
    by_n: dict[int, dict[str, tuple[float, list]]] = {}
    for label, (s, n, k) in configs:
        if k != kind:
            continue
        rr = runs[label]
        by_n.setdefault(n, {})[s] = (study.median(r["wall"] for r in rr), rr)
    for n, row in sorted(by_n.items()):
        ref = row.get("SLSQP", (math.nan, []))[0]
        for s, (t, rr) in row.items():
            r0 = rr[-1]
            ratio = "-" if s == "SLSQP" or not math.isfinite(ref) else f"{t / ref:.3f}"
            status = sorted({r["status"] for r in rr})
            lines.append(
                f"| {n} | {s}{' (' + r0['path'] + ')' if r0.get('path') else ''} | {t:.4f} | "
                f"{study.median(r['cpu'] for r in rr):.4f} | {len(rr)} | {ratio} | "
                f"{', '.join(status)} | {r0['nit']} | {r0['njev']} | {r0['xerr']:.1e} | "
                f"{r0['pgrad']:.1e} |")
        if "sqpkit" in row:
            t, rr = row["sqpkit"]
            ok = all(r["status"] == "SUCCESS" for r in rr)
            if "SLSQP" in row:
                capped = any(r["capped"] for r in row["SLSQP"][1])
                faster = t <= ref
                verdict.append(
                    f"* {kind}, n = {n}: sqpkit {t:.4f} s, SLSQP {ref:.4f} s"
                    + (" (capped: SLSQP's true time is longer)" if capped else "")
                    + f" -> {t / ref:.3f}x: " + ("**met**" if ok and faster else "**not met**")
                    + ("" if ok else " (not SUCCESS)"))
            else:
                verdict.append(f"* {kind}, n = {n}: sqpkit {t:.2f} s, "
                               + ("SUCCESS" if ok else "not SUCCESS") + " -> "
                               + ("**met**" if ok and t < 60.0 else "**not met**")
                               + " (target: under a minute)")
    return lines + [""], verdict


def main(argv: Optional[Sequence[str]] = None) -> int:
    ap = study.parser("quadratics", __doc__)
    ap.add_argument("--cap", type=float, default=120.0,
                    help="seconds after which an SLSQP solve is stopped (default 120)")
    ap.add_argument("--slow", type=float, default=30.0,
                    help="a configuration whose first solve takes longer runs once (default 30)")
    ap.add_argument("--dense-max-n", type=int, default=1000,
                    help="largest n of sqpkit's dense BFGS (default 1000)")
    ap.add_argument("--no-big", action="store_true", help=f"skip n = {BIG}")
    args = ap.parse_args(argv)
    study.check_rounds(ap, args)
    rounds = 1 if args.quick else args.rounds
    configs = configurations(args.quick, args.dense_max_n, not args.no_big)
    clock = study.Clock()
    for s in SOLVERS:  # warm-up (imports, first-call costs), untimed
        _solve(s, 100, "bounds", args.cap)
    runs: dict[str, list[dict]] = {label: [] for label, _ in configs}
    for rnd in range(rounds):
        for label, (s, n, kind) in configs:
            if rnd and runs[label] and runs[label][0]["wall"] > args.slow:
                continue
            rec = _solve(s, n, kind, args.cap)
            runs[label].append(rec)
            print(f"round {rnd + 1}/{rounds}: {label}: {rec['wall']:.3f} s, {rec['status']}, "
                  f"{rec['nit']} it", flush=True)
    clock.stop()
    lines = study.header(
        "The quadratics target: quasi-Newton at scale, sqpkit against SLSQP and L-BFGS-B",
        "quadratics", list(argv or []), clock,
        ["**Problems:** `f = 1/2 sum d_i (x_i - c_i)^2`, `d_i = 10^(2i/(n-1))` (condition "
         "100), x0 = 0; unconstrained (`c = 1`) and bounds (`c_i = 2 sin(0.7 i + 0.3)`, "
         "`-1 <= x <= 1`); value and gradient given, no Hessian",
         f"**Rounds:** {rounds} interleaved; a configuration whose first solve took over "
         f"{args.slow:g} s ran once (the `solves` column); SLSQP stopped at {args.cap:g} s "
         "(status CAPPED)",
         "**Stopping rules (defaults, none loosened):** sqpkit `tol=1e-6` on the scaled KKT "
         "stationarity (`||grad f - z||_inf / max(1, ||grad f||_inf)`); SLSQP `ftol=1e-6` "
         "(on the change of f), `maxiter=1000`; L-BFGS-B `pgtol=1e-5`, `factr=1e7`. The last "
         "two columns measure every solver's answer the same way",
         "**sqpkit paths:** `lbfgs-box` = compact L-BFGS with the gradient-projection box QP "
         "(`limited_memory='auto'`, n >= 100); `daqp` = dense BFGS and DAQP "
         "(`limited_memory=False`)"])
    verdict: list[str] = []
    for kind in KINDS:
        tab, v = _table(kind, configs, runs)
        lines += tab
        verdict += v
    lines += ["## The target", "",
              "SUCCESS and no slower than SLSQP (median wall time) at every n from 100 to 3000; "
              f"n = {BIG} under a minute:", ""] + verdict
    study.write(args.out, lines, runs)
    return 0
