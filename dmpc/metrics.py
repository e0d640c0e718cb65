"""Metrics of a run (what ``metrics.json`` holds).

Formation and tracking metrics leave out the transient (``metrics_skip`` seconds, default 5;
a run shorter than that is measured at its last sample); distances, solve times and iteration
counts cover the whole run. Lengths in [m], times in the
unit named by the key (``_ms``, ``_s``).
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

import sqpkit

__all__ = ["compute_metrics", "METRIC_KEYS", "strict_json", "run_health"]

METRIC_KEYS = (
    "scenario", "horizon", "steps", "formation_rms", "formation_max", "tracking_rms_leader",
    "min_distance", "solve_time_ms", "sqp_iterations", "failures", "wall_time_s",
)
"""Keys every ``metrics.json`` has (more are added)."""


def _stats(a: np.ndarray, keys=("median", "p95", "max")) -> dict[str, float]:
    a = np.asarray(a, dtype=float).ravel()
    if a.size == 0:
        return {k: float("nan") for k in keys}
    f: dict[str, Callable[[np.ndarray], Any]] = {
        "median": np.median, "mean": np.mean, "max": np.max, "min": np.min,
        "p95": lambda v: np.percentile(v, 95)}
    return {k: float(f[k](a)) for k in keys}


def strict_json(v: Any) -> Any:
    """``v`` with every non-finite float replaced by None, so that ``json.dumps(...,
    allow_nan=False)`` writes strict JSON (no ``Infinity`` or ``NaN`` tokens)."""
    if isinstance(v, dict):
        return {k: strict_json(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [strict_json(x) for x in v]
    if isinstance(v, (float, np.floating)):
        return float(v) if np.isfinite(v) else None
    return v


def run_health(m: dict) -> list[str]:
    """What went wrong in a run, one line each (empty: safe and every local solve converged)."""
    out = []
    s = m.get("safety", {})
    if not s.get("safe", True):
        out.append(f"UNSAFE: {s['samples_below_d_safe']} sample(s) with a pair closer than "
                   f"d_safe = {m['d_safe']} m (min {m['min_distance']:.3f} m, robots "
                   f"{m['min_distance_pair']} at t = {m['min_distance_time_s']:.1f} s)")
    h = m.get("health", {})
    if h.get("failed_solves"):
        out.append(f"FAILED SOLVES: {h['failed_solves']} of {h['solves']} local solves "
                   f"({100 * h['failure_share']:.2f} %) fell back to the shifted plan; by "
                   f"status: {m['failures_by_status']}")
    if h.get("solver_exceptions"):
        out.append(f"SOLVER EXCEPTIONS: {h['solver_exceptions']} local solve(s) raised; first: "
                   f"{h['first_exception']}")
    b = m.get("batch")
    if b and b.get("solved_again"):
        out.append(f"BATCH FALLBACK: {b['solved_again']} of {b['robot_steps']} robot-steps "
                   "failed their own KKT test in the batched solve and were solved again on "
                   f"their own; by robot: {b['solved_again_by_robot']}")
    if h.get("qp_fallback_backends"):
        out.append(f"QP FALLBACK: backends other than the configured one served "
                   f"{h['qp_fallback_backends']}")
    w = m.get("metrics_window", {})
    if not w.get("complete", True):
        out.append(f"SHORT RUN: {w['note']}")
    return out


def compute_metrics(result: Any) -> dict:
    """Metrics dict of a :class:`~dmpc.simulation.SimulationResult`.

    Keys
    ----
    scenario, horizon, steps, n_robots, Ts_s, duration_s, seed, noise, hessian, gradient,
    qp_solver, collision, exchange :
        What was run.
    formation_rms, formation_max : dict robot -> [m]
        Per follower (robots numbered from 1), after the transient: distance from the robot's
        slot in the V placed at the actual leader position, oriented by the leader's reference
        heading (see :class:`~dmpc.simulation.SimulationResult`).
    formation_rms_actual_heading : dict robot -> [m]
        The same with the V oriented by the leader's actual heading.
    formation_final_max : [m]
        Largest follower formation error at the final sample.
    tracking_rms_leader, tracking_max_leader : [m]
        Leader position error w.r.t. its reference, after the transient.
    min_distance : [m]
        Over all pairs and all samples; ``min_distance_pair`` and ``min_distance_time_s`` say
        where; ``d_safe`` repeats the requirement.
    solve_time_ms : {median, p95, max, mean}
        Local SQP solve time per robot-step, all robots and steps.
    step_time_ms : {median, p95, max}
        Problem build + solve per robot-step.
    sqp_iterations : {median, max, mean}
    failures : int
        Robot-steps that fell back to the shifted previous plan; ``failures_by_status`` counts
        them per solver status.
    wall_time_s : float
        Whole run.
    metrics_window : {from_s, to_s, samples, complete, note}
        The window of the formation and tracking metrics; ``complete`` is false (and ``note``
        says so) when the run is not longer than ``metrics_skip``: those metrics are then taken
        at the last sample only.
    safety : {safe, samples_below_d_safe, first_below_d_safe_s}
        Whether every pair kept ``d_safe`` at every sample.
    health : {solves, failed_solves, failure_share, solver_exceptions, first_exception,
              qp_fallback_backends}
        Local solves that failed (fell back to the shifted plan), that raised, and QP backends
        that served other than the configured one.

    Non-finite values (no pair with one robot, no samples) are written as null.
    """
    cfg = result.config
    t = result.time
    M = result.n_robots
    lead = result.leader
    # after the transient; a run shorter than the transient keeps its last sample, and says so
    complete = float(t[-1]) > cfg.metrics_skip + 1e-9 or cfg.metrics_skip == 0.0
    after = t >= min(cfg.metrics_skip, float(t[-1])) - 1e-9
    fe = result.formation_error[after]
    fea = result.formation_error_actual_heading[after]
    followers = [i for i in range(M) if i != lead]
    f_rms = {str(i + 1): float(np.sqrt(np.mean(fe[:, i] ** 2))) for i in followers}
    f_max = {str(i + 1): float(np.max(fe[:, i])) for i in followers}
    te = result.tracking_error[after, lead]
    dm = result.min_distance
    kmin = int(np.argmin(dm)) if dm.size else 0
    X = result.states[kmin]
    pair = None
    if M > 1:
        iu, ju = np.triu_indices(M, 1)
        dd = np.linalg.norm(X[iu, :2] - X[ju, :2], axis=-1)
        p = int(np.argmin(dd))
        pair = [int(iu[p]) + 1, int(ju[p]) + 1]
    fb = result.fallback
    statuses: Any
    counts: Any
    statuses, counts = np.unique(result.status[fb], return_counts=True) if fb.any() else ([], [])
    step_time = result.solve_time + result.build_time
    below = dm < cfg.d_safe
    status = np.asarray(result.status)
    n_exc = int(np.sum(status == "EXCEPTION"))
    first_exc = next((f"t = {mm['time']:.1f} s, robot {mm['robot']}: {mm['message']}"
                      for mm in result.messages if mm.get("status") == "EXCEPTION"), None)
    served = {str(k): int(v) for k, v in getattr(result, "qp_solvers", {}).items()}
    configured = cfg.solver.qp_solver or sqpkit.DEFAULT_BACKEND
    solves = int(fb.size)
    metrics = {
        "scenario": cfg.name,
        "horizon": cfg.horizon,
        "steps": int(result.steps),
        "n_robots": M,
        "Ts_s": cfg.Ts,
        "duration_s": float(t[-1]),
        "seed": cfg.seed,
        "seed_entropy": int(result.seed_entropy),
        "noise": bool(cfg.noise.enabled),
        "hessian": cfg.solver.hessian,
        "gradient": cfg.solver.gradient,
        "qp_solver": cfg.solver.qp_solver or "default",
        "qp_solvers_used": {str(k): int(v) for k, v in getattr(result, "qp_solvers", {}).items()},
        "collision": cfg.controller.collision,
        "exchange": cfg.controller.exchange,
        "metrics_skip_s": cfg.metrics_skip,
        "formation_rms": f_rms,
        "formation_max": f_max,
        "formation_rms_mean": float(np.mean(list(f_rms.values()))) if f_rms else 0.0,
        "formation_final_max": float(np.max(result.formation_error[-1])),
        "formation_rms_actual_heading": {
            str(i + 1): float(np.sqrt(np.mean(fea[:, i] ** 2))) for i in followers
        },
        "tracking_rms_leader": float(np.sqrt(np.mean(te**2))),
        "tracking_max_leader": float(np.max(te)),
        "min_distance": float(dm.min()) if dm.size else float("inf"),
        "min_distance_pair": pair,
        "min_distance_time_s": float(t[kmin]),
        "d_safe": cfg.d_safe,
        "solve_time_ms": _stats(1e3 * result.solve_time, ("median", "p95", "max", "mean")),
        "step_time_ms": _stats(1e3 * step_time),
        "sqp_iterations": {
            "median": float(np.median(result.sqp_iterations)),
            "max": int(np.max(result.sqp_iterations)),
            "mean": float(np.mean(result.sqp_iterations)),
        },
        "failures": int(fb.sum()),
        "failures_by_status": {str(s): int(c) for s, c in zip(statuses, counts)},
        "collision_rows": {
            "mean": float(np.mean(result.collision_rows)),
            "max": int(np.max(result.collision_rows)),
        },
        "wall_time_s": float(result.wall_time),
        "metrics_window": {
            "from_s": float(t[after][0]), "to_s": float(t[-1]), "samples": int(after.sum()),
            "complete": bool(complete),
            "note": None if complete else (
                f"the run ({float(t[-1]):g} s) is not longer than metrics_skip = "
                f"{cfg.metrics_skip:g} s: formation and tracking metrics are taken at the last "
                "sample only"),
        },
        "safety": {
            "safe": not bool(below.any()),
            "samples_below_d_safe": int(below.sum()),
            "first_below_d_safe_s": float(t[int(np.argmax(below))]) if below.any() else None,
        },
        "health": {
            "solves": solves,
            "failed_solves": int(fb.sum()),
            "failure_share": float(fb.sum()) / solves if solves else 0.0,
            "solver_exceptions": n_exc,
            "first_exception": first_exc,
            "qp_fallback_backends": {k: v for k, v in served.items() if k != configured},
        },
    }
    if getattr(result, "batch_fallback", None) is not None:
        metrics["batch"] = _batch_metrics(result.batch_fallback)
    return strict_json(metrics)


def _batch_metrics(refit: np.ndarray) -> dict:
    """``metrics['batch']`` of a run with ``solver.batch``: the robot-steps (T, M) whose part of
    the batched solve failed its own KKT test and that were solved again on their own."""
    return {"robot_steps": int(refit.size), "solved_again": int(np.sum(refit)),
            "solved_again_share": float(np.mean(refit)) if refit.size else 0.0,
            "solved_again_by_robot": {str(i + 1): int(np.sum(refit[:, i]))
                                      for i in range(refit.shape[1])}}
