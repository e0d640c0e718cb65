"""The default DMPC scenario in closed loop, once per solver configuration (side by side).

Each configuration becomes a local-solver factory for ``dmpc.Simulation`` (its injectable solve
function): sqpkit through dmpc's own ``SqpkitLocalSolver`` (any QP backend, BFGS or
Gauss-Newton, analytic or forward-difference gradients), SLSQP through dmpc's
``SlsqpLocalSolver`` (forward differences as in the paper, or the same analytic gradient), and
IPOPT / CasADi sqpmethod through :class:`CasadiLocalSolver`, one parametric CasADi solver per
robot built once and warm-started from the previous step.
"""

from __future__ import annotations

import time
from types import SimpleNamespace
from typing import Any

import numpy as np

from .solvers import CasadiRunner, Settings, SolverSpec

__all__ = ["CasadiLocalSolver", "solver_factory", "closed_loop_config", "run_closed_loop"]


class CasadiLocalSolver:
    """IPOPT or sqpmethod on one robot's local problems (a ``dmpc`` local solver).

    Parameters
    ----------
    spec : SolverSpec
        An ``ipopt`` or ``sqpmethod`` configuration.
    others : tuple of int
        Robots this robot keeps away from (the candidate collision partners).
    collision : str
        The scenario's collision mode.
    penalty_weight : float
        The scenario's collision penalty weight in [1/m^2].
    max_iter : int
        Iteration limit (sqpmethod).
    """

    def __init__(self, spec: SolverSpec, others: tuple, collision: str, penalty_weight: float,
                 max_iter: int = 100):
        # no time limit, as dmpc's default solvers (a limit makes runs timing-dependent)
        self.runner = CasadiRunner(spec, Settings(max_iter=max_iter, time_limit=1e9))
        self.others = tuple(others)
        self.collision = collision
        self.penalty_weight = penalty_weight

    def solve(self, lp: Any, warm_start: Any = None) -> Any:
        """Solve ``lp`` (a ``dmpc.LocalProblem``) from ``lp.x0``; ``warm_start`` is ignored:
        the runner keeps the previous step's multipliers itself."""
        from .casadi_dmpc import template_for
        from .problems import NLP

        # one slot per other robot: every selection of collision rows fits
        tpl = template_for(lp, len(self.others), self.collision, self.penalty_weight)

        def casadi() -> tuple:
            return (("dmpc", id(tpl)),
                    lambda: (tpl.nlp(), {"gn_hess_lag": tpl.gauss_newton_hess_lag}),
                    tpl.parameters(lp))

        nlp = NLP(name="", n=lp.n, x0=lp.x0, fun=lp.cost.fun, grad=lp.cost.jac, lb=lp.lb,
                  ub=lp.ub, casadi=casadi)
        out, _ = self.runner.solve(nlp, self.runner.prepare(nlp))
        return SimpleNamespace(x=out.x, success=out.solver_success, status=out.status,
                               message=out.status, nit=out.nit,
                               nfev=(out.counts or {}).get("nfev", 0))


class _Cold:
    """A dmpc local solver that ignores the warm start it is offered."""

    def __init__(self, inner: Any):
        self.inner = inner

    def solve(self, lp: Any, warm_start: Any = None) -> Any:
        return self.inner.solve(lp, warm_start=None)


def closed_loop_config(spec: SolverSpec, cfg: Any) -> Any:
    """The scenario with the solver section matching ``spec`` (derivatives of the local
    problem, QP backend)."""
    hessian = {"gn": "gauss-newton", "exact": "exact"}.get(spec.hessian, "bfgs")
    gradient = "fd" if spec.gradient == "2-point" else "analytic"
    changes: dict[str, Any] = {"solver.gradient": gradient}
    if spec.family == "sqpkit":
        changes.update({"solver.hessian": hessian, "solver.qp_solver": spec.qp})
    return cfg.replace(**changes)


def solver_factory(spec: SolverSpec, cfg: Any) -> Any:
    """``factory(robot, cfg) -> local solver`` for ``dmpc.Simulation``."""
    import dmpc

    leader = cfg.build_graph().leader
    M = cfg.n_robots

    def factory(i: int, c: Any) -> Any:
        if spec.family == "sqpkit":
            s = dmpc.make_local_solver(c, "sqpkit")
            return s if spec.warm else _Cold(s)
        if spec.family == "slsqp":
            return dmpc.make_local_solver(c, "slsqp")
        if spec.family in ("ipopt", "sqpmethod"):
            avoids = (i != leader or c.controller.leader_avoids) and \
                c.controller.collision != "off"
            others = tuple(j for j in range(M) if j != i) if avoids else ()
            return CasadiLocalSolver(spec, others, c.controller.collision,
                                     c.controller.penalty_weight, c.solver.max_iter)
        raise ValueError(f"no closed-loop factory for family {spec.family!r}")

    return factory


def run_closed_loop(spec: SolverSpec, payload: dict) -> dict:
    """Run the closed loop of ``payload['config']`` (a ScenarioConfig dict) with ``spec``.

    Returns
    -------
    dict
        A record: per robot-step solve time (``t_solve_median``, ``t_solve_p95``,
        ``t_solve_mean``, ``t_solve_max`` in [s]), SQP iterations, formation RMS (mean over the
        followers, after the transient) and max, leader tracking RMS, minimum distance [m],
        failures (robot-steps that fell back to the shifted plan) and wall time.
    """
    import dmpc

    cfg = closed_loop_config(spec, dmpc.config_from_dict(payload["config"]))
    t0 = time.perf_counter()
    res = dmpc.run(cfg, solver_factory=solver_factory(spec, cfg))
    wall = time.perf_counter() - t0
    m = res.metrics
    st = np.asarray(res.solve_time, dtype=float).ravel()
    it = np.asarray(res.sqp_iterations, dtype=float).ravel()
    f_rms = list(m["formation_rms"].values())
    return {
        "status": "done", "horizon": cfg.horizon, "n_robots": cfg.n_robots,
        "robot_steps": int(st.size),
        "nit_median": float(np.median(it)), "nit_mean": float(np.mean(it)),
        "nit_max": int(np.max(it)),
        "formation_rms": float(np.mean(f_rms)) if f_rms else 0.0,
        "formation_max": float(max(m["formation_max"].values())) if f_rms else 0.0,
        "tracking_rms_leader": float(m["tracking_rms_leader"]),
        "min_distance": float(m["min_distance"]),
        "failures": int(m["failures"]),
        "failures_by_status": dict(m.get("failures_by_status", {})),
        "success": int(m["failures"]) == 0,
        "t_solve_median": float(np.median(st)), "t_solve_p95": float(np.percentile(st, 95)),
        "t_solve_mean": float(np.mean(st)), "t_solve_max": float(np.max(st)),
        "t_total": float(np.sum(st)), "t_wall": wall,
    }
