"""COPS 3.0 at growing mesh sizes (and the dmpc local problem against the horizon Np, in the
multiple-shooting form ``dmpc`` and the condensed form ``dmpc-condensed``): sqpkit on its sparse
path beside IPOPT, blocksqp, fatrop, trust-constr and SLSQP.

Peers, set up as their experts would (tolerances stated in the result file):

* sqpkit: ``SQP(hessian=Exact(correction='inertia'), sparse=True)`` on the public
  ``sqpkit.Problem`` (sparse exact Jacobian and Hessians from :mod:`sqpkit.testing.cops`; the
  sparse path's default QP backend, PIQP when installed; ``sqpkit-clarabel``: Clarabel),
  ``tol`` 1e-6 (its default) and ``constraint_tol`` 1e-8;
* IPOPT (exact Hessian, MUMPS, through CasADi), ``tol`` 1e-8;
* CasADi's ``blocksqp`` (exact Hessian, ``schur=False``: the wheel has no HSL ``ma27`` for its
  Schur path) and ``fatrop`` (structure detection; it accepts only explicit stage-wise
  dynamics ``x+ = F(x, u)``, so the trapezoidal COPS forms are recorded as errors of its
  interface), ``opttol`` 1e-8 / its defaults;
* SciPy's ``trust-constr`` (sparse Jacobians, sparse exact Hessians, ``gtol`` 1e-8) and
  ``SLSQP`` (dense, gradients and Jacobians given, ``ftol`` 1e-10) up to ``--slsqp-max-n``.

Every run is a fresh subprocess (a crash, a time-out or a memory blow-up is recorded, not
fatal): it builds the problem (derivative functions compiled once, outside the timed solve),
resets the peak resident set (``/proc/self/clear_refs``), solves, and reports the wall time of
the solve, iterations, evaluations, the peak resident-set growth during the solve (C/C++
allocations included) and the objective. Runs are interleaved over ``--rounds`` rounds
(:func:`bench.study.interleaved`) and summarised by medians; a failed run is not repeated, and
a peer that timed out (or took over a quarter of the time-out) skips the larger sizes. The
objective error is relative to the report's value where the report has one at that size (to
its digits) and otherwise to a tight IPOPT solve (tol 1e-11) at the same size.

Writes the markdown (tables per problem, fitted log-log slopes of time against n and of memory
against nnz), the raw runs next to it as ``.json`` and the scaling figure as ``.png``.

Examples::

    python -m bench study large --scale small --rounds 3
    python -m bench study large --problems chain,torsion --sizes 50,100,200 --peers ipopt,sqpkit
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

#: Peers; ``sqpkit`` takes the sparse path's default QP backend (PIQP when installed, with its
#: structure reuse), ``sqpkit-clarabel`` Clarabel (the default without the ``piqp`` extra).
PEERS = ("ipopt", "blocksqp", "fatrop", "trust-constr", "slsqp", "sqpkit", "sqpkit-clarabel")

#: Mesh sizes per problem and scale (``nh``, or ``nx = ny`` on the grids; ``dmpc`` is Np).
SCALES: dict[str, dict[str, list[int]]] = {
    "tiny": {"chain": [25, 50], "robot": [25, 50], "steering": [25, 50], "rocket": [25, 50],
             "glider": [25, 50],
             "catmix": [10, 20], "torsion": [10, 15], "bearing": [10, 15], "minsurf": [10, 15],
             "dmpc": [10, 20]},
    "small": {"chain": [50, 100, 200, 400], "robot": [50, 100, 200, 400],
              "steering": [50, 100, 200, 400], "rocket": [50, 100, 200, 400],
              "glider": [50, 100, 200, 400],
              "catmix": [25, 50, 100, 200], "torsion": [10, 20, 30, 50],
              "bearing": [10, 20, 30, 50], "minsurf": [10, 20, 30, 50],
              "dmpc": [10, 25, 50, 100, 200], "dmpc-condensed": [10, 25, 50, 100, 200]},
    # the committed run (bench/results/large.md): each problem across n ~ 10^3, in one hour
    "report": {"chain": [100, 400, 1600], "robot": [50, 200], "steering": [50, 200, 800],
               "rocket": [50, 400], "glider": [50, 100], "catmix": [25, 100],
               "torsion": [20, 50, 100], "bearing": [20, 50, 100], "minsurf": [20, 50]},
    "medium": {"chain": [200, 800, 3200], "robot": [200, 800, 2000],
               "steering": [200, 800, 3200], "rocket": [400, 1600, 3200],
               "glider": [100, 400, 800],
               "catmix": [100, 400, 800], "torsion": [50, 100, 150],
               "bearing": [50, 100, 150], "minsurf": [50, 75, 100], "dmpc": [50, 200, 800]},
}

_IPOPT_QUIET = {"ipopt.print_level": 0, "print_time": 0, "ipopt.sb": "yes"}


# ---------------------------------------------------------------------- the worker side
def _peak_reset() -> None:
    try:
        with open("/proc/self/clear_refs", "w") as fh:
            fh.write("5")
    except OSError:
        pass


def _status_kb(key: str) -> Optional[int]:
    try:
        with open("/proc/self/status") as fh:
            for line in fh:
                if line.startswith(key + ":"):
                    return int(line.split()[1])
    except OSError:
        return None
    return None


class _DmpcProblem:
    """The dmpc local problem in multiple-shooting form at horizon Np (a default-scenario
    follower step replayed at a longer horizon), with the interface of a COPS problem."""

    def __init__(self, Np: int):
        import numpy as np

        from dmpc.problem import build_local_problem
        from dmpc.shooting import shooting_problem

        Ts = 0.1
        t = np.arange(Np + 1) * Ts
        ref = np.stack([1.5 * np.cos(0.2 * t) - 1.5, 1.5 * np.sin(0.2 * t), 0.2 * t + np.pi / 2],
                       axis=1)
        w = {"Q": np.diag([10.0, 10, 1]), "Qc": np.eye(3), "R": 0.1 * np.eye(3),
             "Qf": np.diag([100.0, 100, 10])}
        pred = ref[None] + np.array([0.5, -0.3, 0.0])
        offs = np.broadcast_to(np.array([-0.5, 0.3, 0.0]), (1, Np + 1, 3))
        lp = build_local_problem(0, [0.2, -0.1, 1.4], np.zeros((Np, 3)), ref, Ts=Ts, weights=w,
                                 lower=[-1.5, -1.5, -2.0], upper=[1.5, 1.5, 2.0],
                                 neighbours=[1], neighbour_predictions=pred,
                                 consensus_offsets=offs, hessian="exact")
        self.sh = sh = shooting_problem(lp)
        self.name, self.size, self.n, self.m = "dmpc", Np, sh.n, sh.m_dyn
        self.x0, self.f_ref = sh.x0, None

    def sqpkit_problem(self) -> Any:
        return self.sh.sqpkit_problem()

    def casadi_nlp(self) -> Any:
        return self.sh.casadi_nlp()

    def scipy_kwargs(self, hess: bool = True) -> dict[str, Any]:
        cons = self.sh.constraints()
        if not hess:
            from scipy.optimize import NonlinearConstraint

            cons = [NonlinearConstraint(c.fun, c.lb, c.ub, jac=c.jac) for c in cons]
        kw = {"fun": self.sh.fun, "x0": self.sh.x0.copy(), "jac": self.sh.grad,
              "bounds": self.sh.bounds(), "constraints": cons}
        if hess:
            kw["hess"] = self.sh.hess
        return kw

    def fun(self, x: Any) -> float:
        return self.sh.fun(x)

    def violation(self, x: Any) -> float:
        import numpy as np

        v = np.abs(self.sh.dynamics(x)).max()
        return float(max(v, np.max(np.maximum(self.sh.lb - x, 0)),
                         np.max(np.maximum(x - self.sh.ub, 0))))

    def nnz(self) -> dict[str, int]:
        J = self.sh.dynamics_jac(self.sh.x0)
        H = self.sh.hess(self.sh.x0) + self.sh.dynamics_hess(self.sh.x0, self.sh.x0[:self.m] + 1)
        return {"jac": int(J.nnz), "hess": int(H.nnz)}


class _DmpcCondensed(_DmpcProblem):
    """The same dmpc local problem in the condensed form (inputs only, dense exact Hessian);
    sqpkit and the SciPy methods only (it has no CasADi form)."""

    def __init__(self, Np: int):
        super().__init__(Np)
        self.lp = lp = self.sh.lp
        self.name, self.n, self.m, self.x0 = "dmpc-condensed", lp.n, 0, lp.x0

    def sqpkit_problem(self) -> Any:
        return self.lp.problem

    def casadi_nlp(self) -> Any:
        raise NotImplementedError("the condensed dmpc problem has no CasADi form")

    def scipy_kwargs(self, hess: bool = True) -> dict[str, Any]:
        kw = self.lp.scipy_kwargs()
        if hess:
            kw["hess"] = self.lp.cost.hess
        return kw

    def fun(self, x: Any) -> float:
        return self.lp.cost.fun(x)

    def violation(self, x: Any) -> float:
        import numpy as np

        return float(max(np.max(np.maximum(self.lp.lb - x, 0)),
                         np.max(np.maximum(x - self.lp.ub, 0))))

    def nnz(self) -> dict[str, int]:
        return {"jac": 0, "hess": int(self.n * self.n)}


def _load(name: str, size: int) -> Any:
    if name == "dmpc":
        return _DmpcProblem(size)
    if name == "dmpc-condensed":
        return _DmpcCondensed(size)
    from sqpkit.testing import cops

    return cops.build(name, size)


def _casadi_solve(p: Any, plugin: str, opts: dict[str, Any]) -> dict[str, Any]:
    import casadi as ca
    import numpy as np

    nlp, args = p.casadi_nlp()
    if plugin == "fatrop":
        opts = {**opts, "equality": [bool(lo == up) for lo, up in zip(args["lbg"], args["ubg"])]}
    t0 = time.perf_counter()
    solver = ca.nlpsol("s", plugin, nlp, opts)
    setup = time.perf_counter() - t0
    _peak_reset()
    rss0 = _status_kb("VmRSS")
    t0 = time.perf_counter()
    res = solver(**args)
    wall = time.perf_counter() - t0
    st = solver.stats()
    x = np.array(res["x"]).ravel()
    return {"setup": setup, "time": wall, "rss0": rss0, "fun": float(res["f"]), "x": x,
            "status": str(st.get("return_status", st.get("unified_return_status"))),
            "success": bool(st.get("success")), "nit": st.get("iter_count"),
            "nfev": st.get("n_call_nlp_f", st.get("n_call_nlp_fg")),
            "nhev": st.get("n_call_nlp_hess_l")}


def _scipy_solve(p: Any, method: str, max_iter: int) -> dict[str, Any]:
    import warnings

    import numpy as np
    from scipy.optimize import minimize

    kw = p.scipy_kwargs(hess=method == "trust-constr")
    opts: dict[str, Any] = {"maxiter": max_iter}
    if method == "trust-constr":
        opts.update(gtol=1e-8, xtol=1e-12)
        extra = {}
    else:
        extra = {"tol": 1e-10}
        kw.pop("hess", None)
    _peak_reset()
    rss0 = _status_kb("VmRSS")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        r = minimize(method=method, options=opts, **extra, **kw)
    wall = time.perf_counter() - t0
    return {"setup": 0.0, "time": wall, "rss0": rss0, "fun": float(r.fun),
            "x": np.asarray(r.x), "status": f"{r.status}: {str(r.message)[:60]}",
            "success": bool(r.success), "nit": int(getattr(r, "nit", 0) or 0),
            "nfev": int(getattr(r, "nfev", 0) or 0), "nhev": getattr(r, "nhev", None)}


def _sqpkit_solve(p: Any, max_iter: int, max_time: float,
                  qp_solver: Optional[str] = None) -> dict[str, Any]:
    import warnings

    import numpy as np

    import sqpkit

    problem = p.sqpkit_problem()
    solver = sqpkit.SQP(qp_solver=qp_solver, hessian=sqpkit.Exact(correction="inertia"),
                        sparse=True, max_iter=max_iter, max_time=max_time)
    _peak_reset()
    rss0 = _status_kb("VmRSS")
    t0 = time.perf_counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # minsurf's x0 is outside its bounds
        r = solver.solve(problem, np.array(p.x0))
    wall = time.perf_counter() - t0
    return {"setup": 0.0, "time": wall, "rss0": rss0, "fun": float(r.fun), "x": np.asarray(r.x),
            "status": r.status.name, "success": bool(r.success), "nit": int(r.nit),
            "nfev": int(r.nfev), "nhev": int(getattr(r, "nhev", 0) or 0),
            "qp": ",".join(sorted(r.qp_solvers))}


def worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One run (in this process): ``spec`` = ``{name, size, peer, max_iter, max_time}``."""
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    t0 = time.perf_counter()
    p = _load(spec["name"], spec["size"])
    nnz = p.nnz()  # (compiles the derivative functions, outside the timed solve)
    build = time.perf_counter() - t0
    peer = spec["peer"]
    if peer in ("ipopt", "ref"):
        out = _casadi_solve(p, "ipopt", {**_IPOPT_QUIET, "ipopt.max_iter": spec["max_iter"],
                                         "ipopt.tol": 1e-11 if peer == "ref" else 1e-8,
                                         "ipopt.linear_solver": "mumps"})
    elif peer == "blocksqp":
        out = _casadi_solve(p, "blocksqp", {"schur": False, "print_header": False,
                                            "print_iteration": False, "print_time": 0,
                                            "max_iter": spec["max_iter"],
                                            "hess_update": 2, "opttol": 1e-8})
    elif peer == "fatrop":
        out = _casadi_solve(p, "fatrop", {"structure_detection": "auto", "print_time": 0,
                                          "fatrop.print_level": 0})
    elif peer in ("trust-constr", "slsqp"):
        out = _scipy_solve(p, "trust-constr" if peer == "trust-constr" else "SLSQP",
                           spec["max_iter"])
    elif peer in ("sqpkit", "sqpkit-clarabel"):
        out = _sqpkit_solve(p, spec["max_iter"], spec["max_time"],
                            "clarabel" if peer == "sqpkit-clarabel" else None)
    else:
        raise ValueError(f"unknown peer {peer!r}; choose from {PEERS}")
    hwm = _status_kb("VmHWM")
    x = out.pop("x")
    rss0 = out.pop("rss0")
    out.update(name=p.name, size=p.size, n=int(p.n), m=int(p.m), peer=peer, build=build,
               peak_mb=(hwm - rss0) / 1024 if hwm is not None and rss0 is not None else None,
               maxcv=float(p.violation(x)), **{f"nnz_{k}": v for k, v in nnz.items()})
    return out


# ---------------------------------------------------------------------- the driver side
def _run(spec: dict[str, Any], timeout: float) -> dict[str, Any]:
    return study.run_worker("bench.study_large", spec, timeout)


def _applies(peer: str, name: str, n: int, args: argparse.Namespace) -> Optional[str]:
    """None if ``peer`` runs on this instance, else why not."""
    limits = {"slsqp": args.slsqp_max_n, "sqpkit": args.sqpkit_max_n,
              "sqpkit-clarabel": args.sqpkit_max_n,
              "trust-constr": args.trust_max_n, "blocksqp": args.blocksqp_max_n}
    if peer in limits and n > limits[peer]:
        return f"n > {limits[peer]}"
    if name == "dmpc-condensed" and peer in ("ipopt", "blocksqp", "fatrop"):
        return "no CasADi form (the rollout is NumPy)"
    return None


def _fit(points: list[tuple[float, float]]) -> Optional[float]:
    pts = [(math.log(a), math.log(b)) for a, b in points if a and b and a > 0 and b > 0]
    if len(pts) < 2:
        return None
    mx = statistics.fmean(p[0] for p in pts)
    my = statistics.fmean(p[1] for p in pts)
    sxx = sum((p[0] - mx) ** 2 for p in pts)
    return sum((p[0] - mx) * (p[1] - my) for p in pts) / sxx if sxx > 0 else None


def _rel_err(fun: Optional[float], ref: Optional[float]) -> Optional[float]:
    if fun is None or ref is None or not math.isfinite(fun):
        return None
    return abs(fun - ref) / max(abs(ref), 1e-12)


def notes(args: argparse.Namespace, done: Optional[int] = None) -> list[str]:
    """The settings of a run, for the result file's header (``done``: rounds completed)."""
    done = args.rounds if done is None else done
    return [
        f"**Rounds:** medians over {done} interleaved round(s)"
        + (f" (of {args.rounds} asked; the file is rewritten after each)"
           if done < args.rounds else "") + " (a failed run is not "
        "repeated), each run a fresh process; time-out "
        f"{args.timeout:.0f} s a run (larger sizes skipped for a peer after a time-out or a "
        "solve over a quarter of it).",
        f"**Limits:** iterations {args.max_iter} (sqpkit {args.sqpkit_max_iter}); SLSQP up to "
        f"n = {args.slsqp_max_n}, blocksqp up to {args.blocksqp_max_n}, sqpkit up to "
        f"{args.sqpkit_max_n}, trust-constr up to {args.trust_max_n}.",
        "**Tolerances:** sqpkit tol 1e-6, constraint_tol 1e-8 (its defaults), exact Hessian "
        "(Exact(correction='inertia')), "
        "sparse path; IPOPT tol 1e-8 (MUMPS); blocksqp opttol 1e-8; fatrop its defaults; "
        "trust-constr gtol 1e-8, xtol 1e-12; SLSQP ftol 1e-10. `ok` is each solver's own "
        "success flag.",
        "**Columns:** time = wall time of the solve only (problem set-up and derivative "
        "compilation excluded; CasADi's `nlpsol` construction is `setup`); peak = growth of "
        "the resident set during the solve [MB]; error = |f - f_ref| / |f_ref| with f_ref "
        "the report's value at that size (marked R; 5-6 truncated digits, so errors below "
        "~1e-6 are not resolved) or a tight IPOPT solve (tol 1e-11).",
    ]


def summarise(runs: list[dict[str, Any]], refs: dict[tuple[str, int], dict[str, Any]],
              args: argparse.Namespace) -> list[str]:
    """The tables, slopes and reference values (markdown lines, after the header)."""
    from sqpkit.testing import cops

    groups: dict[tuple[str, int, str], list[dict[str, Any]]] = {}
    for r in runs:
        groups.setdefault((r["name"], r["size"], r["peer"]), []).append(r)
    lines: list[str] = []
    slopes: list[str] = []
    for name in dict.fromkeys(r["name"] for r in runs):
        sizes = sorted({r["size"] for r in runs if r["name"] == name})
        lines += [f"## {name}", "",
                  "| size | n | m | nnz(J) | nnz(H) | peer | ok | status | time [s] | setup [s] "
                  "| iter | f evals | peak [MB] | error | maxcv |",
                  "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
        for size in sizes:
            ref = refs.get((name, size), {})
            for peer in args.peers:
                rs = groups.get((name, size, peer))
                if not rs:
                    continue
                r0 = rs[0]
                if r0.get("skipped"):
                    lines.append(f"| {size} | {r0.get('n', '')} | | | | {peer} | | skipped: "
                                 f"{r0['skipped']} | | | | | | | |")
                    continue
                ok = [r for r in rs if r.get("time") is not None]

                def med(key: str, ok: list = ok) -> Any:
                    vals = [r[key] for r in ok if r.get(key) is not None]
                    return statistics.median(vals) if vals else None

                def fmt(v: Any, spec: str = ".3g") -> str:
                    return "" if v is None else format(v, spec)

                base = ok[0] if ok else r0
                err = _rel_err(med("fun"), ref.get("value"))
                mark = " R" if ref.get("report") else ""
                lines.append(
                    f"| {size} | {base.get('n', '')} | {base.get('m', '')} | "
                    f"{base.get('nnz_jac', '')} | {base.get('nnz_hess', '')} | {peer} | "
                    f"{'yes' if base.get('success') else 'no'} | {base.get('status', '')} | "
                    f"{fmt(med('time'))} | {fmt(med('setup'))} | {fmt(med('nit'), '')} | "
                    f"{fmt(med('nfev'), '')} | {fmt(med('peak_mb'), '.1f')} | "
                    f"{fmt(err, '.1e')}{mark if err is not None else ''} | "
                    f"{fmt(med('maxcv'), '.0e')} |")
        lines.append("")
        for peer in args.peers:
            pts_t, pts_m = [], []
            for size in sizes:
                ok = [r for r in groups.get((name, size, peer), []) if r.get("time")
                      and r.get("success")]
                if ok:
                    pts_t.append((ok[0]["n"], statistics.median(r["time"] for r in ok)))
                    mems = [r["peak_mb"] for r in ok if r.get("peak_mb")]
                    if mems:
                        pts_m.append((ok[0]["nnz_jac"] + ok[0]["nnz_hess"],
                                      statistics.median(mems)))
            st, sm = _fit(pts_t), _fit(pts_m)
            if st is not None or sm is not None:
                slopes.append(f"| {name} | {peer} | {len(pts_t)} | "
                              f"{'' if st is None else f'{st:.2f}'} | "
                              f"{'' if sm is None else f'{sm:.2f}'} |")
    lines += ["## Fitted slopes (log-log, successful runs only)", "",
              "Time against n; peak memory against nnz(J) + nnz(H).  Small sizes are dominated "
              "by fixed costs (slopes below 1 mean that, not sub-linear algorithms).", "",
              "| problem | peer | sizes | time slope | memory slope |", "|---|---|---|---|---|",
              *slopes, ""]
    lines += ["## Reference values", "",
              "Report values (COPS 3.0, as quoted in COPSBenchmark.jl's tests; see "
              "`sqpkit.testing.cops.REFERENCE`): "
              + ", ".join(f"{k} {list(v)[0]}: {list(v.values())[0][0]}"
                          for k, v in cops.REFERENCE.items()) + ".", ""]
    for (name, size), ref in sorted(refs.items()):
        if ref.get("ipopt") is not None:
            lines.append(f"- {name} {size}: tight IPOPT {ref['ipopt']:.12g} "
                         f"({ref.get('ipopt_status')})"
                         + (f", report {ref['value']}" if ref.get("report") else ""))
    return lines


def figure(runs: list[dict[str, Any]], path: Path, peers: list[str]) -> None:
    """Time against n (log-log) per problem, one line per peer."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(dict.fromkeys(r["name"] for r in runs))
    cols = 3
    rows = math.ceil(len(names) / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.3 * rows), squeeze=False)
    for ax, name in zip(axes.flat, names):
        for peer in peers:
            pts: dict[int, list[float]] = {}
            for r in runs:
                if r["name"] == name and r["peer"] == peer and r.get("time") and r.get("success"):
                    pts.setdefault(r["n"], []).append(r["time"])
            if not pts:
                continue
            ns = sorted(pts)
            ts = [statistics.median(pts[n]) for n in ns]
            s = _fit(list(zip(ns, ts)))
            ax.loglog(ns, ts, "o-", color=f"C{PEERS.index(peer)}",  # one colour per peer
                      label=peer + (f" ({s:.2f})" if s is not None else ""))
        ax.set_title(name)
        ax.set_xlabel("n")
        ax.set_ylabel("solve time [s]")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    for ax in list(axes.flat)[len(names):]:
        ax.axis("off")
    fig.suptitle("Solve time against n (successful runs; fitted log-log slope in brackets)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _closed_loop(spec: dict[str, Any]) -> dict[str, Any]:
    """One closed loop of the default circle scenario (noise off) at horizon ``spec['Np']`` in
    ``spec['form']``: the per robot-step time (solve and problem building) and its spread."""
    import numpy as np

    import dmpc

    kw: dict[str, Any] = {"noise.enabled": False, "solver.formulation": spec["form"]}
    if spec["form"] == "shooting":
        kw.update({"solver.hessian": "exact", "solver.gradient": "analytic"})
    cfg = dmpc.load_scenario("circle", duration=spec["duration"], horizon=spec["Np"], **kw)
    t0 = time.perf_counter()
    res = dmpc.run(cfg)
    wall = time.perf_counter() - t0
    step = (res.solve_time + res.build_time)[1:]  # (the first step has no warm start)
    return {**spec, "median_ms": 1e3 * float(np.median(step)),
            "p95_ms": 1e3 * float(np.percentile(step, 95)),
            "nit": float(np.median(res.sqp_iterations)), "failures": int(res.metrics["failures"]),
            "wall_s": wall}


def closed_loop_main(args: argparse.Namespace, argv: Sequence[str]) -> int:
    """``--closed-loop``: the per robot-step time against Np, multiple shooting beside the
    condensed form, in interleaved rounds."""
    nps = [int(x) for x in args.closed_loop.split(",")]
    forms = ("shooting", "condensed")
    duration = 0.5 if args.quick else args.duration
    configs = [(f"{form} Np={Np}", {"form": form, "Np": Np, "duration": duration})
               for Np in nps for form in forms
               if form == "shooting" or Np <= args.condensed_max_np]
    clock = study.Clock()
    runs = study.interleaved(configs, args.rounds, _closed_loop,
                             lambda r: f"{r['median_ms']:.2f} ms, {r['nit']} it")
    clock.stop()
    lines = study.header("dmpc at long horizons: per robot-step time against Np", "large",
                         list(argv), clock, [
                             f"**Runs:** the default circle scenario (5 robots, noise off), "
                             f"{duration:g} s ({int(round(duration / 0.1))} steps) per run, "
                             "default solver settings of each formulation (condensed: DAQP, "
                             "BFGS; shooting: sqpkit's sparse path, exact Hessian, "
                             "`dmpc.shooting.SHOOTING_QP_ORDER`); time per robot-step = "
                             "solve + problem building, first step (cold) excluded; medians "
                             f"over {args.rounds} interleaved rounds."])
    lines += ["| Np | form | median [ms] | p95 [ms] | SQP iterations | failures |",
              "|---|---|---|---|---|---|"]
    fits = {}
    for form in forms:
        pts = []
        for Np in nps:
            rr = runs.get(f"{form} Np={Np}")
            if rr is None:
                lines.append(f"| {Np} | {form} | not run (Np > --condensed-max-np "
                             f"{args.condensed_max_np}) | | | |")
                continue
            med = study.median(r["median_ms"] for r in rr)
            pts.append((Np, med))
            lines.append(f"| {Np} | {form} | {med:.2f} | "
                         f"{study.median(r['p95_ms'] for r in rr):.2f} | "
                         f"{study.median(r['nit'] for r in rr):g} | "
                         f"{max(r['failures'] for r in rr)} |")
        fits[form] = _fit(pts)
    lines += ["", "Fitted log-log slope of the median per robot-step time in Np: "
              + ", ".join(f"{f} {'' if v is None else f'{v:.2f}'}" for f, v in fits.items())
              + "."]
    study.write(args.out, lines, runs)
    return 0


def build_parser() -> argparse.ArgumentParser:
    ap = study.parser("large", __doc__, rounds=3)
    ap.add_argument("--closed-loop", metavar="NPS", default=None,
                    help="instead of the COPS set: the dmpc closed loop at these horizons "
                    "(comma-separated, e.g. 10,25,50,100,200), shooting beside condensed")
    ap.add_argument("--condensed-max-np", type=int, default=100, metavar="NP",
                    help="largest horizon of the condensed form with --closed-loop (default "
                    "100: at Np = 200 a condensed robot-step takes seconds)")
    ap.add_argument("--duration", type=float, default=3.0,
                    help="closed-loop length [s] per run with --closed-loop (default 3)")
    ap.add_argument("--scale", choices=sorted(SCALES), default="small",
                    help="preset mesh sizes per problem (default small)")
    ap.add_argument("--problems", default=None,
                    help="comma-separated problems (default: all of the scale's)")
    ap.add_argument("--sizes", default=None,
                    help="comma-separated sizes for every chosen problem (overrides --scale)")
    ap.add_argument("--peers", default=",".join(PEERS),
                    help=f"comma-separated peers among {','.join(PEERS)}")
    ap.add_argument("--timeout", type=float, default=300.0, help="per run [s] (default 300)")
    ap.add_argument("--max-iter", type=int, default=3000,
                    help="iteration limit of the peers (default 3000)")
    ap.add_argument("--sqpkit-max-iter", type=int, default=500,
                    help="sqpkit's iteration limit (default 500)")
    ap.add_argument("--sqpkit-max-n", type=int, default=200_000, help="default 200000")
    ap.add_argument("--slsqp-max-n", type=int, default=1200, help="default 1200")
    ap.add_argument("--trust-max-n", type=int, default=20000, help="default 20000")
    ap.add_argument("--blocksqp-max-n", type=int, default=5000, help="default 5000")
    return ap


def _plan(ap: argparse.ArgumentParser, args: argparse.Namespace) -> list[tuple[str, int]]:
    if args.quick:  # every code path in seconds: two tiny problems, three peers
        args.problems = args.problems or "steering,dmpc"
        args.sizes = args.sizes or "6"
        args.peers = "ipopt,sqpkit,slsqp" if args.peers == ",".join(PEERS) else args.peers
        args.timeout = min(args.timeout, 60.0)
        args.rounds = 1
    scale = SCALES[args.scale]
    names = args.problems.split(",") if args.problems else list(scale)
    unknown = [n for n in names if n not in SCALES["small"]]
    if unknown:
        ap.error(f"unknown problems {unknown}; choose from {list(SCALES['small'])}")
    args.peers = args.peers.split(",")
    bad = [p for p in args.peers if p not in PEERS]
    if bad:
        ap.error(f"unknown peers {bad}; choose from {list(PEERS)}")
    return [(name, size) for name in names
            for size in ([int(x) for x in args.sizes.split(",")] if args.sizes
                         else scale[name])]


def _references(plan: list[tuple[str, int]], args: argparse.Namespace
                ) -> dict[tuple[str, int], dict[str, Any]]:
    """The report's value per instance (where it has one) and a tight IPOPT solve."""
    from sqpkit.testing import cops

    refs: dict[tuple[str, int], dict[str, Any]] = {}
    for name, size in plan:
        rep = cops.REFERENCE.get(name, {}).get(size)
        ref_name = "dmpc" if name == "dmpc-condensed" else name  # the same optimum
        r = _run({"name": ref_name, "size": size, "peer": "ref", "max_iter": args.max_iter,
                  "max_time": args.timeout}, args.timeout)
        ip = r.get("fun") if r.get("success") else None
        n_inst = r.get("n") if name != "dmpc-condensed" else 3 * size
        refs[(name, size)] = {"value": rep[0] if rep else ip, "report": rep is not None,
                              "ipopt": ip, "ipopt_status": r.get("status"), "n": n_inst}
        print(f"ref {name} {size}: n={r.get('n')} ipopt={ip} ({r.get('status')})", flush=True)
    return refs


def _runner(refs: dict[tuple[str, int], dict[str, Any]], args: argparse.Namespace,
            runs: list[dict[str, Any]]) -> Any:
    """One run of a spec, or the reason it is skipped (recorded once), appended to ``runs``."""
    done: dict[tuple[str, int, str], list[dict[str, Any]]] = {}

    def run(spec: dict[str, Any]) -> dict[str, Any]:
        name, size, peer = spec["name"], spec["size"], spec["peer"]
        prev = done.setdefault((name, size, peer), [])
        n = refs[(name, size)].get("n") or 0
        why = _applies(peer, name, n, args)
        if why is None and prev and not prev[0].get("success"):
            return {**spec, "n": n, "repeat": "not repeated (failed)"}
        if why is None:
            slow = [r for r in runs if (r["name"], r["peer"]) == (name, peer)
                    and r["size"] < size and (str(r.get("status", "")).startswith("TIMEOUT")
                                              or (r.get("time") or 0) > args.timeout / 4)]
            if slow:
                why = f"slow at size {slow[0]['size']}"
        if why is not None:
            rec = {**spec, "n": n, "skipped": why}
            if prev:
                return {**rec, "repeat": "skipped"}
        else:
            rec = _run(spec, args.timeout)
        prev.append(rec)
        runs.append(rec)
        return rec

    return run


def _show(r: dict[str, Any]) -> str:
    if r.get("repeat"):
        return str(r["repeat"])
    if r.get("skipped"):
        return f"skipped: {r['skipped']}"
    t = r.get("time")
    return f"{r.get('status')} t={'' if t is None else f'{t:.3g}'} f={r.get('fun')}"


def main(argv: Optional[Sequence[str]] = None) -> int:
    """Run the study (see the module docstring); returns the exit status."""
    ap = build_parser()
    args = ap.parse_args(list(argv) if argv is not None else None)
    study.check_rounds(ap, args)
    if args.closed_loop:
        return closed_loop_main(args, list(argv or []))
    plan = _plan(ap, args)
    clock = study.Clock()
    refs = _references(plan, args)
    runs: list[dict[str, Any]] = []
    configs = []
    for name, size in plan:
        for peer in args.peers:
            configs.append((f"{name} {size} {peer}", {
                "name": name, "size": size, "peer": peer,
                "max_iter": args.sqpkit_max_iter if peer.startswith("sqpkit") else args.max_iter,
                "max_time": max(1.0, args.timeout - 10)}))
    run = _runner(refs, args, runs)
    out = Path(args.out)
    for rnd in range(args.rounds):  # (written after every round: an interrupted run keeps its)
        print(f"round {rnd + 1}/{args.rounds}", flush=True)
        study.interleaved(configs, 1, run, _show)
        clock.stop()
        lines = study.header("Large-scale study: COPS 3.0 and the dmpc local problem", "large",
                             list(argv or []), clock, notes(args, rnd + 1))
        lines += summarise(runs, refs, args)
        study.write(out, lines, {"refs": {f"{k[0]}:{k[1]}": v for k, v in refs.items()},
                                 "runs": runs, "rounds_done": rnd + 1})
        figure(runs, out.with_suffix(".png"), args.peers)
    print(f"wrote {out}, {out.with_suffix('.json').name}, {out.with_suffix('.png').name}")
    return 0


if __name__ == "__main__":
    sys.exit(study.worker_main("large", worker, sys.argv[1:]))
