"""Aggregations of a run's records (no plotting): counts, shifted geometric means, performance
profiles, per robot-step statistics, log-log slopes, markdown tables.

Conventions (stated in the report):

* success: the shared criterion of :func:`bench.problems.is_success`;
* shifted geometric mean of times: ``exp(mean(log(t + s))) - s`` with ``s = SGM_SHIFT`` over
  every problem, failed runs at their measured time;
* time ratio to the baseline: median over the problems both solved of ``t / t_baseline``;
* performance profiles (Dolan & More 2002): ``rho_s(tau)`` = share of problems with
  ``t_ps <= tau min_s t_ps``, failures never count.
"""

from __future__ import annotations

import math
from collections import defaultdict
from typing import Any, Callable, Iterable, Optional

import numpy as np

__all__ = [
    "write_markdown",
    "SGM_SHIFT",
    "BASELINE",
    "sgm",
    "by_solver",
    "solver_table",
    "hs_headline",
    "performance_profile",
    "step_stats",
    "loglog_slope",
    "scaling_series",
    "qp_backend_table",
    "closed_loop_table",
    "dmpc_headline",
    "markdown_table",
    "fmt",
]

#: Shift of the shifted geometric mean of times, in [s].
SGM_SHIFT = 1e-3
#: The baseline of the time ratios (present in every set).
BASELINE = "slsqp-an"


def fmt(v: Any, digits: int = 3) -> str:
    """Compact number formatting for tables ('-' for missing)."""
    if v is None:
        return "-"
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, int):
        return str(v)
    if isinstance(v, float):
        if not math.isfinite(v):
            return "-"
        if v == 0:
            return "0"
        if abs(v) >= 1000 or abs(v) < 1e-3:
            return f"{v:.{digits - 1}e}"
        return f"{v:.{digits}g}"
    return str(v)


def markdown_table(headers: list[str], rows: Iterable[Iterable[Any]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(fmt(v) if not isinstance(v, str) else v for v in r)
                     + " |")
    return "\n".join(lines)


def sgm(values: Iterable[float], shift: float = SGM_SHIFT) -> float:
    """Shifted geometric mean ``exp(mean(log(v + shift))) - shift`` (nan when empty)."""
    v = np.array([x for x in values if x is not None and math.isfinite(x)], dtype=float)
    if not v.size:
        return float("nan")
    return float(np.exp(np.mean(np.log(v + shift))) - shift)


def by_solver(records: list[dict], set_name: str) -> dict[str, list[dict]]:
    out: dict[str, list[dict]] = defaultdict(list)
    for r in records:
        if r.get("set") == set_name:
            out[r["solver"]].append(r)
    return dict(out)


def _evals(r: dict) -> float:
    return float((r.get("nfev") or 0) + (r.get("ngev") or 0))


def solver_table(records: list[dict], set_name: str, baseline: str = BASELINE
                 ) -> list[dict[str, Any]]:
    """Per solver: solved / total, success rate, SGM time, median time ratio to the baseline,
    median evaluations and iterations, median KKT residual of the solved runs."""
    groups = by_solver(records, set_name)
    base = {r["problem"]: r for r in groups.get(baseline, [])}
    rows = []
    for name in sorted(groups):
        rs = groups[name]
        solved = [r for r in rs if r["success"]]
        ratios = [r["t_total"] / base[r["problem"]]["t_total"] for r in solved
                  if r["problem"] in base and base[r["problem"]]["success"]
                  and base[r["problem"]]["t_total"]]
        rows.append({
            "solver": name, "family": rs[0]["family"], "qp": rs[0].get("qp"),
            "gradient": rs[0]["gradient"], "hessian": rs[0]["hessian"], "warm": rs[0]["warm"],
            "solved": len(solved), "total": len(rs), "rate": len(solved) / max(1, len(rs)),
            "solved_local": sum(bool(r.get("success_local")) for r in rs),
            "sgm_time": sgm(r["t_total"] for r in rs),
            "median_time": float(np.median([r["t_total"] for r in rs])),
            "p95_time": float(np.percentile([r["t_total"] for r in rs], 95)),
            "ratio": float(np.median(ratios)) if ratios else float("nan"),
            "evals": float(np.median([_evals(r) for r in rs])),
            "evals_total": int(sum(_evals(r) for r in rs)),
            "nfev_total": int(sum(r.get("nfev") or 0 for r in rs)),
            "nit": float(np.median([r["nit"] for r in rs])),
            "kkt": float(np.median([r["kkt"] for r in solved if r.get("kkt") is not None]))
            if solved else float("nan"),
            "t_eval_share": float(np.sum([r.get("t_eval") or 0 for r in rs])
                                  / max(1e-12, np.sum([r["t_total"] for r in rs]))),
            "qp_failed": sum(r["status"] == "QP_FAILED" for r in rs),
            "exceptions": sum(r["status"] == "EXCEPTION" for r in rs),
            "qp_other": int(sum(r.get("qp_other") or 0 for r in rs)),
            "nqp": int(sum(r.get("nqp") or 0 for r in rs)),
        })
    return rows


def hs_headline(records: list[dict], backend: Optional[str] = None) -> list[list[Any]]:
    """The sqpkit-vs-SLSQP statement on ``hs``: for analytic and 2-point gradients, solved
    counts and evaluations of sqpkit (default backend, damped BFGS) and SLSQP."""
    if backend is None:
        try:
            import sqpkit

            backend = sqpkit.DEFAULT_BACKEND
        except ImportError:  # pragma: no cover
            backend = "daqp"
    table = {r["solver"]: r for r in solver_table(records, "hs")}
    rows = []
    for grad, tag in (("analytic", "an"), ("2-point", "fd")):
        sq, sl = table.get(f"sqpkit-{backend}-{tag}-bfgs"), table.get(f"slsqp-{tag}")
        if sq is None or sl is None:
            continue
        rows.append([grad, f"{sq['solved']}/{sq['total']}", f"{sl['solved']}/{sl['total']}",
                     sq["nfev_total"], sl["nfev_total"], sq["evals_total"], sl["evals_total"],
                     "yes" if sq["solved"] >= sl["solved"] else "NO"])
    return rows


HS_HEADLINE_HEADERS = ["gradients", "sqpkit solved", "SLSQP solved", "sqpkit nfev",
                       "SLSQP nfev", "sqpkit f+g evals", "SLSQP f+g evals",
                       "sqpkit >= SLSQP"]


def performance_profile(records: list[dict], set_name: str, solvers: list[str],
                        metric: Callable[[dict], float]) -> tuple[np.ndarray, dict]:
    """Dolan-More profile: ``(taus, {solver: rho(taus)})`` over the problems of ``set_name``
    that every one of ``solvers`` ran."""
    table: dict[str, dict[str, float]] = defaultdict(dict)
    for r in records:
        if r.get("set") == set_name and r["solver"] in solvers:
            v = metric(r) if r["success"] else math.inf
            table[r["problem"]][r["solver"]] = v if v > 0 else 1e-12
    present = {s for p in table.values() for s in p}
    problems = sorted(p for p in table if present <= set(table[p]))
    ratios = {s: [] for s in solvers}
    for p in problems:
        best = min(table[p].values(), default=math.inf)
        for s in solvers:
            v = table[p].get(s, math.inf)
            ratios[s].append(v / best if math.isfinite(best) and math.isfinite(v) else math.inf)
    finite = [x for s in solvers for x in ratios[s] if math.isfinite(x)]
    top = max(finite, default=2.0)
    taus = np.logspace(0, math.log10(max(top, 1.01)) + 0.05, 200)
    rho = {s: np.array([np.mean([x <= t for x in ratios[s]]) if ratios[s] else 0.0
                        for t in taus]) for s in solvers}
    return taus, rho


def step_stats(records: list[dict], set_name: str) -> dict[tuple, dict[str, float]]:
    """Per (solver, n_robots, horizon): median and p95 time per robot-step, success rate,
    median iterations."""
    groups: dict[tuple, list[dict]] = defaultdict(list)
    for r in records:
        if r.get("set") == set_name:
            groups[(r["solver"], r.get("meta_n_robots"), r.get("meta_horizon"))].append(r)
    out = {}
    for key, rs in groups.items():
        t = np.array([r["t_total"] for r in rs])
        out[key] = {"median": float(np.median(t)), "p95": float(np.percentile(t, 95)),
                    "rate": float(np.mean([r["success"] for r in rs])),
                    "nit": float(np.median([r["nit"] for r in rs])),
                    "solver_success": float(np.mean([r["solver_success"] for r in rs])),
                    "count": len(rs)}
    return out


def loglog_slope(xs: Iterable[float], ys: Iterable[float]) -> float:
    """Least-squares slope of ``log y`` against ``log x`` (nan with fewer than two points)."""
    pts = [(x, y) for x, y in zip(xs, ys) if x and y and x > 0 and y > 0]
    if len(pts) < 2:
        return float("nan")
    lx, ly = np.log([p[0] for p in pts]), np.log([p[1] for p in pts])
    return float(np.polyfit(lx, ly, 1)[0])


def scaling_series(records: list[dict]) -> dict[str, Any]:
    """Median per robot-step time against the horizon (5 robots) and against the robot count
    (horizon 10), per solver: ``{'horizon': {solver: [(H, t)]}, 'robots': {solver: [(M, t)]},
    'horizon_set': name}``. The horizon series comes from one set only (``scaled`` when it has
    two horizons or more at 5 robots, else ``dmpc``), never mixing recordings."""
    sets = {name: step_stats(records, name) for name in ("dmpc", "scaled")}

    def horizons(stats: dict) -> dict[str, dict[int, float]]:
        out: dict[str, dict[int, float]] = defaultdict(dict)
        for (solver, M, H), v in stats.items():
            if M == 5 and H is not None:
                out[solver][H] = v["median"]
        return out

    hz_scaled = horizons(sets["scaled"])
    use_scaled = any(len(d) > 1 for d in hz_scaled.values())
    hz = hz_scaled if use_scaled else horizons(sets["dmpc"])
    rb: dict[str, dict[int, float]] = defaultdict(dict)
    for (solver, M, H), v in sets["scaled"].items():
        if H == 10 and M is not None:
            rb[solver][M] = v["median"]
    return {"horizon": {s: sorted(d.items()) for s, d in hz.items() if len(d) > 1},
            "robots": {s: sorted(d.items()) for s, d in rb.items() if len(d) > 1},
            "horizon_set": "scaled" if use_scaled else "dmpc"}


def qp_backend_table(records: list[dict]) -> list[list[Any]]:
    """Per QP backend (sqpkit, analytic gradients, damped BFGS): on ``hs`` solved count, SGM
    time, median KKT residual, QP failures and fallback share; on ``dmpc`` median per-step time
    cold and warm, the warm/cold time ratio and median iterations cold and warm."""
    def grid(r: dict) -> bool:
        return (r.get("family") == "sqpkit" and r.get("gradient") == "analytic"
                and r.get("hessian") == "bfgs")

    hs = {r["qp"]: r for r in solver_table(records, "hs") if grid(r)}
    # DMPC: only the problems every backend ran, cold and warm, so the columns compare
    dm_recs = [r for r in records if r.get("set") == "dmpc" and grid(r)]
    by_cfg: dict[str, set] = defaultdict(set)
    for r in dm_recs:
        by_cfg[r["solver"]].add(r["problem"])
    common = set.intersection(*by_cfg.values()) if by_cfg else set()
    dm = {(r["qp"], r["warm"]): r for r in solver_table(
        [r for r in dm_recs if r["problem"] in common], "dmpc")}
    rows = []
    for qp in sorted(set(hs) | {q for q, _ in dm}):
        h = hs.get(qp)
        cold, warm = dm.get((qp, False)), dm.get((qp, True))
        rows.append([
            qp,
            f"{h['solved']}/{h['total']}" if h else "-",
            1e3 * h["sgm_time"] if h else None,
            h["kkt"] if h else None,
            (h["qp_failed"] + h["exceptions"]) if h else None,
            (h["qp_other"] / max(1, h["nqp"])) if h else None,
            f"{cold['solved']}/{cold['total']}" if cold else "-",
            1e3 * cold["median_time"] if cold else None,
            1e3 * warm["median_time"] if warm else None,
            (warm["median_time"] / cold["median_time"]) if cold and warm else None,
            cold["nit"] if cold else None,
            warm["nit"] if warm else None,
        ])
    return rows


QP_HEADERS = ["backend", "HS solved", "HS SGM ms", "HS median KKT", "HS QP failures",
              "HS fallback share", "DMPC solved (cold)", "DMPC median ms cold",
              "DMPC median ms warm", "warm/cold time", "iters cold", "iters warm"]


def closed_loop_table(records: list[dict], baseline: str = "slsqp-fd") -> list[list[Any]]:
    """Per solver: per robot-step solve time median and p95 [ms], ratio of the median to the
    paper's set-up (SLSQP, forward differences), SQP iterations, formation RMS, failures."""
    rs = sorted((r for r in records if r.get("set") == "closed-loop"), key=lambda r: r["solver"])
    base = next((r for r in rs if r["solver"] == baseline), None)
    rows = []
    for r in rs:
        rows.append([
            r["solver"], 1e3 * r["t_solve_median"], 1e3 * r["t_solve_p95"],
            (r["t_solve_median"] / base["t_solve_median"]) if base else None,
            r["nit_median"], r["nit_mean"], r["formation_rms"], r["formation_max"],
            r["min_distance"], r["failures"], r["robot_steps"],
        ])
    return rows


def dmpc_headline(records: list[dict], backend: Optional[str] = None) -> list[list[Any]]:
    """sqpkit (analytic, default backend, warm as dmpc runs it) vs SLSQP with forward
    differences (the paper) vs SLSQP with the analytic gradient, in the closed loop."""
    if backend is None:
        try:
            import sqpkit

            backend = sqpkit.DEFAULT_BACKEND
        except ImportError:  # pragma: no cover
            backend = "daqp"
    rs = {r["solver"]: r for r in records if r.get("set") == "closed-loop"}
    rows = []
    for name, label in ((f"sqpkit-{backend}-an-bfgs-warm", "sqpkit, analytic gradients"),
                        ("slsqp-fd", "SLSQP, forward differences (paper)"),
                        ("slsqp-an", "SLSQP, analytic gradient")):
        r = rs.get(name)
        if r is not None:
            rows.append([f"{label} (`{name}`)", 1e3 * r["t_solve_median"],
                         1e3 * r["t_solve_p95"], r["nit_median"], r["formation_rms"],
                         r["failures"]])
    return rows if len(rows) > 1 else []


DMPC_HEADLINE_HEADERS = ["solver", "median ms", "p95 ms", "SQP iters median",
                         "formation RMS [m]", "failures"]

CLOSED_HEADERS = ["solver", "median ms", "p95 ms", "median / SLSQP-fd", "SQP iters median",
                  "SQP iters mean", "formation RMS [m]", "formation max [m]", "min distance [m]",
                  "failures", "robot-steps"]


def write_markdown(path: str, lines: list[str]) -> str:
    """Write ``lines`` (one markdown document) to ``path``, creating its folder, and print it;
    returns the text (the stand-alone measurement scripts end with this)."""
    import os

    text = "\n".join(lines) + "\n"
    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    with open(path, "w") as fh:
        fh.write(text)
    print(text)
    return text
