"""Middle sizes (100 < n <= 2000): CUTEst problems written from their formulations
(:mod:`sqpkit.testing.cutest`), sqpkit with the exact Hessian and with its quasi-Newton default
beside IPOPT, SciPy's SLSQP and trust-constr (issue 12, "Middle sizes" target).

Peers, each as an expert would run it (tolerances stated in the result file):

* ``sqpkit-exact``: ``sqpkit.minimize`` with the problem's exact sparse Hessians (objective
  ``hess`` and the constraints' ``hess(x, v)``); ``sqpkit-bfgs``: the same call without them
  (sqpkit's quasi-Newton default: dense BFGS, L-BFGS for bound/unconstrained problems with
  n >= 100, the partitioned BFGS on the sparse path). Both with sqpkit's *default* options
  (``max_iter`` 200, 10000 on the limited-memory path, ``tol`` 1e-6, ``constraint_tol`` 1e-8,
  ``sparse='auto'``); only
  ``max_time`` is set (the run's time-out less 5 s) so that a run that would be killed
  returns its iterate and status instead; ``sqpkit-exact-tol1e-8``: ``sqpkit-exact`` with
  ``tol`` 1e-8, IPOPT's tolerance (the matched setting: sqpkit's default 1e-6 stops a flat
  problem such as BDEXP where its objective is still 1e-5 above the optimum, as IPOPT would at
  its tolerance 1e-6), every other option at its default;
* ``ipopt``: IPOPT (MUMPS) through CasADi on a CasADi SX graph of the *same* formulation
  (``CutestProblem.casadi_nlp``), so IPOPT gets exact Hessians by AD (a CasADi ``Callback``
  over the NumPy functions would leave IPOPT with limited-memory Hessians only, not how an
  expert runs IPOPT); ``tol`` 1e-8, ``max_iter`` 3000; ``ipopt-lbfgs``: the same with
  ``hessian_approximation = limited-memory``, IPOPT as it runs when given no Hessian, the peer
  of ``sqpkit-bfgs``;
* ``slsqp``: SciPy's SLSQP (gradients and Jacobians given; ``ftol`` 1e-10, ``maxiter`` 3000)
  up to ``--slsqp-max-n``;
* ``trust-constr``: SciPy's trust-constr with the exact sparse Hessians (``gtol`` 1e-8,
  ``xtol`` 1e-12, ``maxiter`` 3000).

"Solved" = the solver's own success flag AND ``|f - f_ref| <= 1e-6 max(1, |f_ref|)`` AND the
largest bound/constraint violation <= 1e-6. ``f_ref`` is the problem's known optimal value
(closed form or the SIF file's SOLTN, see the module docstring of ``sqpkit.testing.cutest``)
where it has one, else a tight IPOPT solve (``tol`` 1e-12, ``bound_relax_factor`` 0, so that
its point is feasible) of the same instance; the tight
IPOPT value is recorded beside every known value as a check of the formulation.

Every run is a fresh subprocess with a time-out (default 60 s); runs are interleaved over
``--rounds`` rounds and timings reported as medians (a failed run is not repeated).

Examples::

    python -m bench study midsize --rounds 1
    python -m bench study midsize --problems HAGER1,DTOC3 --peers ipopt,sqpkit-exact
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path
from typing import Any, Optional, Sequence

from . import study

ROOT = study.REPO_ROOT

PEERS = ("sqpkit-exact", "sqpkit-exact-tol1e-8", "sqpkit-bfgs", "ipopt", "ipopt-lbfgs",
         "slsqp", "trust-constr")
#: sqpkit's configurations: peer -> (exact Hessian given, options beyond the defaults).
SQPKIT_PEERS: dict[str, tuple[bool, dict[str, Any]]] = {
    "sqpkit-exact": (True, {}), "sqpkit-exact-tol1e-8": (True, {"tol": 1e-8}),
    "sqpkit-bfgs": (False, {})}
#: The IPOPT configuration each sqpkit mode is held against: the exact Hessian against IPOPT's
#: exact Hessian, the quasi-Newton default (no Hessian given) against IPOPT's limited-memory
#: quasi-Newton, which is what IPOPT does when it is given no Hessian.
IPOPT_PEER = {"sqpkit-exact": "ipopt", "sqpkit-exact-tol1e-8": "ipopt",
              "sqpkit-bfgs": "ipopt-lbfgs"}
#: The --quick run: three tiny problems (one per kind), in-process.
QUICK = {"ARWHEAD": 12, "BDEXP": 12, "HAGER1": 10}
SOLVED_FTOL = 1e-6
SOLVED_CVTOL = 1e-6
_IPOPT_QUIET = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes",
                "ipopt.linear_solver": "mumps"}


# ---------------------------------------------------------------------- the worker side
def _sqpkit(p: Any, exact: bool, max_time: float, options: dict[str, Any]) -> dict[str, Any]:
    import warnings

    import numpy as np

    import sqpkit

    kw = p.scipy_kwargs(hess=exact)
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        r = sqpkit.minimize(**kw, options={"max_time": max_time, "history": True, **options})
    wall = time.perf_counter() - t0
    status = getattr(r.status, "name", r.status)
    return {"time": wall, "fun": float(r.fun), "x": np.asarray(r.x),
            "status": str(status)[:80], "success": bool(r.success),
            "nit": int(r.nit), "nfev": int(getattr(r, "nfev", 0) or 0),
            "njev": int(getattr(r, "njev", 0) or 0),
            "qp": ",".join(sorted(r.qp_solvers)), "diag": diagnosis(r.history or [])}


def diagnosis(hist: list[dict[str, Any]]) -> str:
    """One line on a sqpkit run from its per-iteration history: step lengths (alpha), the
    optimality measure (first, best, last), feasibility, penalty, elastic QPs and SOCs."""
    if not hist:
        return "no iteration"
    a = [h["alpha"] for h in hist]
    tail = a[-20:]
    opt = [h["optimality"] for h in hist]
    last = hist[-1]
    return (f"alpha median {statistics.median(a):.2g} (last {len(tail)}: {sum(x < 1 for x in tail)}"
            f" < 1, min {min(tail):.1g}); optimality {opt[0]:.1e} -> best {min(opt):.1e} -> last "
            f"{opt[-1]:.1e}; maxcv {last['maxcv']:.0e}; step {last['step_norm']:.1e}; penalty "
            f"{last['penalty']:.2g}; elastic {sum(bool(h['elastic']) for h in hist)}, soc "
            f"{sum(bool(h['soc']) for h in hist)}")


def _ipopt(p: Any, tol: float, max_iter: int, extra: dict[str, Any]) -> dict[str, Any]:
    import casadi as ca
    import numpy as np

    nlp, args = p.casadi_nlp()
    t0 = time.perf_counter()
    solver = ca.nlpsol("s", "ipopt", nlp, {**_IPOPT_QUIET, "ipopt.tol": tol,
                                           "ipopt.max_iter": max_iter, **extra})
    setup = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = solver(**args)
    wall = time.perf_counter() - t0
    st = solver.stats()
    return {"time": wall, "setup": setup, "fun": float(res["f"]),
            "x": np.array(res["x"]).ravel(), "status": str(st.get("return_status")),
            "success": bool(st.get("success")), "nit": st.get("iter_count"),
            "nfev": st.get("n_call_nlp_f"), "njev": st.get("n_call_nlp_grad_f")}


def _scipy(p: Any, method: str, max_iter: int) -> dict[str, Any]:
    import warnings

    import numpy as np
    from scipy.optimize import minimize

    kw = p.scipy_kwargs(hess=method == "trust-constr")
    extra: dict[str, Any] = {}
    opts: dict[str, Any] = {"maxiter": max_iter}
    if method == "trust-constr":
        opts.update(gtol=1e-8, xtol=1e-12)
    else:
        extra["tol"] = 1e-10
        if kw["constraints"]:  # SLSQP densifies: give it a dense Jacobian
            con = kw["constraints"][0]
            kw["constraints"] = [_dense_constraint(con)]
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = minimize(method=method, options=opts, **extra, **kw)
    wall = time.perf_counter() - t0
    return {"time": wall, "fun": float(r.fun), "x": np.asarray(r.x),
            "status": f"{r.status}: {str(r.message)[:60]}", "success": bool(r.success),
            "nit": int(getattr(r, "nit", 0) or 0), "nfev": int(getattr(r, "nfev", 0) or 0),
            "njev": int(getattr(r, "njev", 0) or 0)}


def _dense_constraint(con: Any) -> Any:
    from scipy.optimize import NonlinearConstraint

    return NonlinearConstraint(con.fun, con.lb, con.ub, jac=lambda x: con.jac(x).toarray())


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One run (in this process): ``spec`` = ``{name, size, peer, max_time, max_iter}``."""
    from sqpkit.testing import cutest

    os.environ.setdefault("OMP_NUM_THREADS", "1")
    p = cutest.build(spec["name"], spec["size"])
    peer = spec["peer"]
    if peer in SQPKIT_PEERS:
        exact, options = SQPKIT_PEERS[peer]
        out = _sqpkit(p, exact, spec["max_time"], options)
    elif peer in ("ipopt", "ref", "ipopt-lbfgs"):
        extra: dict[str, Any] = {"ipopt.bound_relax_factor": 0.0} if peer == "ref" else {}
        if peer == "ipopt-lbfgs":  # IPOPT given no Hessian: its L-BFGS (6 pairs, its default)
            extra["ipopt.hessian_approximation"] = "limited-memory"
        out = _ipopt(p, 1e-12 if peer == "ref" else 1e-8, spec["max_iter"], extra)
    elif peer in ("slsqp", "trust-constr"):
        out = _scipy(p, "SLSQP" if peer == "slsqp" else "trust-constr", spec["max_iter"])
    else:
        raise ValueError(f"unknown peer {peer!r}; choose from {PEERS}")
    x = out.pop("x")
    out.update(name=p.name, size=p.size, n=int(p.n), m=int(p.m), kind=p.kind, peer=peer,
               maxcv=float(p.violation(x)), f_known=p.f_ref, ref_source=p.ref_source)
    return out


# ---------------------------------------------------------------------- the driver side
def _run(spec: dict[str, Any], timeout: float, inprocess: bool) -> dict[str, Any]:
    t0 = time.perf_counter()
    if inprocess:
        try:
            return {**spec, **worker(spec), "elapsed": time.perf_counter() - t0}
        except Exception as exc:  # recorded like a crashed subprocess
            return {**spec, "status": f"ERROR: {type(exc).__name__}: {str(exc)[:140]}",
                    "success": False, "time": None, "elapsed": time.perf_counter() - t0}
    return study.run_worker("bench.study_midsize", spec, timeout)


def rel_err(fun: Optional[float], ref: Optional[float]) -> Optional[float]:
    """``|f - ref| / max(1, |ref|)`` (None when either is missing or f is not finite)."""
    if fun is None or ref is None or not math.isfinite(fun):
        return None
    return abs(fun - ref) / max(1.0, abs(ref))


def solved(rec: dict[str, Any], ref: Optional[float]) -> bool:
    """The study's "solved": own success flag, objective and feasibility (module docstring)."""
    err = rel_err(rec.get("fun"), ref)
    return bool(rec.get("success")) and err is not None and err <= SOLVED_FTOL \
        and (rec.get("maxcv") is not None and rec["maxcv"] <= SOLVED_CVTOL)


def _references(plan: list[tuple[str, int]], args: argparse.Namespace
                ) -> dict[str, dict[str, Any]]:
    refs: dict[str, dict[str, Any]] = {}
    for name, size in plan:
        r = _run({"name": name, "size": size, "peer": "ref", "max_iter": args.max_iter,
                  "max_time": args.timeout}, args.timeout, args.inprocess)
        ip = r.get("fun") if r.get("success") else None
        known = r.get("f_known")
        refs[name] = {"size": size, "n": r.get("n"), "m": r.get("m"), "kind": r.get("kind"),
                      "known": known, "source": r.get("ref_source"), "ipopt": ip,
                      "ipopt_status": r.get("status"), "ipopt_maxcv": r.get("maxcv"),
                      "value": known if known is not None else ip}
        print(f"ref {name} {size}: n={r.get('n')} known={known} ipopt={ip} "
              f"({r.get('status')})", flush=True)
    return refs


def _plan(ap: argparse.ArgumentParser, args: argparse.Namespace) -> list[tuple[str, int]]:
    from sqpkit.testing import cutest

    if args.quick:
        args.problems = args.problems or ",".join(QUICK)
        args.rounds = 1
        args.inprocess = True
    names = args.problems.split(",") if args.problems else cutest.names()
    bad = [n for n in names if n not in cutest.PROBLEMS]
    if bad:
        ap.error(f"unknown problems {bad}; choose from {cutest.names()}")
    args.peers = args.peers.split(",")
    badp = [p for p in args.peers if p not in PEERS]
    if badp:
        ap.error(f"unknown peers {badp}; choose from {list(PEERS)}")
    return [(n, QUICK.get(n, cutest.PROBLEMS[n][2]) if args.quick else cutest.PROBLEMS[n][1])
            for n in names]


def _runner(refs: dict[str, dict[str, Any]], args: argparse.Namespace,
            runs: list[dict[str, Any]]) -> Any:
    done: dict[tuple[str, str], list[dict[str, Any]]] = {}

    def run(spec: dict[str, Any]) -> dict[str, Any]:
        name, peer = spec["name"], spec["peer"]
        prev = done.setdefault((name, peer), [])
        n = refs[name].get("n") or 0
        if peer == "slsqp" and n > args.slsqp_max_n:
            rec = {**spec, "n": n, "skipped": f"n > {args.slsqp_max_n}"}
            if not prev:
                prev.append(rec)
                runs.append(rec)
            return rec
        if prev and not prev[0].get("success"):
            return {**spec, "repeat": "not repeated (failed)"}
        rec = _run(spec, args.timeout, args.inprocess)
        rec["solved"] = solved(rec, refs[name]["value"])
        prev.append(rec)
        runs.append(rec)
        return rec

    return run


def _show(r: dict[str, Any]) -> str:
    if r.get("repeat") or r.get("skipped"):
        return str(r.get("repeat") or f"skipped: {r['skipped']}")
    t = r.get("time")
    return (f"{r.get('status')} nit={r.get('nit')} t={'' if t is None else f'{t:.3g}'} "
            f"f={r.get('fun')} solved={r.get('solved')}")


def _fmt(v: Any, spec: str = ".3g") -> str:
    return "" if v is None else format(v, spec)


def summarise(runs: list[dict[str, Any]], refs: dict[str, dict[str, Any]],
              peers: list[str]) -> list[str]:
    """Summary counts, the per-problem table, the failures list and the references."""
    groups: dict[tuple[str, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["name"], r["peer"]), []).append(r)
    kinds = ("unconstrained", "bounds", "constrained")
    counts = {p: {k: 0 for k in kinds} for p in peers}
    tot = {k: sum(1 for v in refs.values() if v.get("kind") == k) for k in kinds}
    for (name, peer), rs in groups.items():
        if peer in counts and rs[0].get("solved"):
            counts[peer][refs[name]["kind"]] += 1
    lines = ["## Solve counts", "",
             f"Solved = own success flag AND |f - f_ref| <= {SOLVED_FTOL:g} max(1, |f_ref|) AND "
             f"max violation <= {SOLVED_CVTOL:g}.", "",
             "| solver | all | " + " | ".join(kinds) + " |", "|---|---|---|---|---|",
             f"| (problems) | {sum(tot.values())} | " + " | ".join(str(tot[k]) for k in kinds)
             + " |"]
    for p in peers:
        lines.append(f"| {p} | {sum(counts[p].values())} | "
                     + " | ".join(str(counts[p][k]) for k in kinds) + " |")
    lines += ["", "**Summary:** " + ", ".join(f"{p} {sum(counts[p].values())}/"
                                              f"{sum(tot.values())}" for p in peers), ""]
    lines += ["## Runs", "",
              "| problem | n | m | kind | solver | solved | ok | status | iter | f evals | "
              "time [s] | error | maxcv |", "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, ref in refs.items():
        for p in peers:
            rs = groups.get((name, p))
            if not rs:
                continue
            r0 = rs[0]
            if r0.get("skipped"):
                lines.append(f"| {name} | {ref['n']} | {ref['m']} | {ref['kind']} | {p} | | | "
                             f"skipped: {r0['skipped']} | | | | | |")
                continue
            times = [r["time"] for r in rs if r.get("time") is not None]
            err = rel_err(r0.get("fun"), ref["value"])
            lines.append(
                f"| {name} | {ref['n']} | {ref['m']} | {ref['kind']} | {p} | "
                f"{'**yes**' if r0.get('solved') else 'no'} | "
                f"{'yes' if r0.get('success') else 'no'} | {r0.get('status', '')} | "
                f"{_fmt(r0.get('nit'), '')} | {_fmt(r0.get('nfev'), '')} | "
                f"{_fmt(statistics.median(times) if times else None)} | {_fmt(err, '.1e')} | "
                f"{_fmt(r0.get('maxcv'), '.0e')} |")
    lines += ["", "## sqpkit fails where IPOPT solves", "",
              "(sqpkit-exact and sqpkit-exact-tol1e-8 against IPOPT with the exact Hessian, "
              "sqpkit-bfgs against IPOPT's "
              "limited-memory quasi-Newton where it ran, else its exact Hessian)", ""]
    for name in refs:
        for p in SQPKIT_PEERS:
            ip = (groups.get((name, IPOPT_PEER[p])) or groups.get((name, "ipopt")) or [{}])[0]
            r = groups.get((name, p), [None])[0]
            if r is not None and ip.get("solved") and not r.get("solved"):
                lines.append(f"- {name} ({p}): {r.get('status')}, {r.get('nit')} iterations, "
                             f"error {_fmt(rel_err(r.get('fun'), refs[name]['value']), '.1e')}, "
                             f"maxcv {_fmt(r.get('maxcv'), '.0e')}; QP {r.get('qp', '')}; "
                             f"{r.get('diag', '')}")
    lines += ["", "## Reference values", "",
              "The reference f_ref is the known value where there is one, else the tight "
              "IPOPT value (tol 1e-12, bound_relax_factor 0).", "",
              "| problem | n | known f* | source | tight IPOPT | its maxcv | IPOPT status |",
              "|---|---|---|---|---|---|---|"]
    for name, ref in refs.items():
        lines.append(f"| {name} | {ref['n']} | {_fmt(ref['known'], '.12g')} | "
                     f"{ref.get('source', '')} | {_fmt(ref['ipopt'], '.12g')} | "
                     f"{_fmt(ref.get('ipopt_maxcv'), '.0e')} | {ref.get('ipopt_status')} |")
    return lines


def notes(args: argparse.Namespace, done: int) -> list[str]:
    return [
        f"**Rounds:** {done} of {args.rounds} interleaved; time = median over the rounds "
        "(wall time of the solve only; IPOPT's `nlpsol` construction excluded); each run a "
        f"fresh process{' (in-process: --quick)' if args.inprocess else ''}, time-out "
        f"{args.timeout:.0f} s; a failed run is not repeated.",
        f"**Settings:** sqpkit default options (max_iter: 200, 10000 on the limited-memory path; "
        f"tol 1e-6, constraint_tol 1e-8, "
        f"sparse 'auto'; max_time {args.timeout - 5:.0f} s; `sqpkit-exact-tol1e-8`: tol 1e-8, "
        f"IPOPT's); IPOPT tol 1e-8, max_iter "
        f"{args.max_iter}, MUMPS, exact Hessian (CasADi AD of the same formulation), and "
        f"`ipopt-lbfgs` with `hessian_approximation = limited-memory`; SLSQP ftol "
        f"1e-10, maxiter {args.max_iter}, up to n = {args.slsqp_max_n}; trust-constr gtol 1e-8, "
        f"xtol 1e-12, maxiter {args.max_iter}, exact sparse Hessians.",
    ]


def build_parser() -> argparse.ArgumentParser:
    ap = study.parser("midsize", __doc__, rounds=1)
    ap.add_argument("--problems", default=None, help="comma-separated (default: all)")
    ap.add_argument("--peers", default=",".join(PEERS),
                    help=f"comma-separated among {','.join(PEERS)}")
    ap.add_argument("--timeout", type=float, default=60.0, help="per run [s] (default 60)")
    ap.add_argument("--max-iter", type=int, default=3000,
                    help="iteration limit of IPOPT, SLSQP and trust-constr (default 3000)")
    ap.add_argument("--slsqp-max-n", type=int, default=1000, help="default 1000")
    ap.add_argument("--inprocess", action="store_true",
                    help="run in this process (no time-out guard; --quick sets it)")
    return ap


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the study (see the module docstring); returns the exit status."""
    ap = build_parser()
    args = ap.parse_args(list(argv) if argv is not None else None)
    study.check_rounds(ap, args)
    plan = _plan(ap, args)
    clock = study.Clock()
    refs = _references(plan, args)
    runs: list[dict[str, Any]] = []
    configs = [(f"{name} {peer}", {"name": name, "size": size, "peer": peer,
                                   "max_iter": args.max_iter,
                                   "max_time": max(1.0, args.timeout - 5)})
               for name, size in plan for peer in args.peers]
    run = _runner(refs, args, runs)
    out = Path(args.out)
    for rnd in range(args.rounds):
        print(f"round {rnd + 1}/{args.rounds}", flush=True)
        study.interleaved(configs, 1, run, _show)
        clock.stop()
        lines = study.header("Middle sizes: CUTEst problems (100 < n <= 2000)", "midsize",
                             list(argv or []), clock, notes(args, rnd + 1))
        lines += summarise(runs, refs, args.peers)
        study.write(out, lines, {"refs": refs, "runs": runs, "rounds_done": rnd + 1})
    print(f"wrote {out} and {out.with_suffix('.json').name}")
    return 0


if __name__ == "__main__":
    sys.exit(study.worker_main("midsize", worker, sys.argv[1:]))
