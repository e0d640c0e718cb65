"""The default DMPC scenario in closed loop, once per solver configuration (side by side).

Each configuration becomes a local-solver factory for ``dmpc.Simulation`` (its injectable solve
function): sqpkit through dmpc's own ``SqpkitLocalSolver`` (any QP backend, BFGS or
Gauss-Newton, analytic or forward-difference gradients), SLSQP through dmpc's
``SlsqpLocalSolver`` (forward differences as in the paper, or the same analytic gradient), and
IPOPT / CasADi sqpmethod through :class:`CasadiLocalSolver`, one parametric CasADi solver per
robot built once and warm-started from the previous step.
"""

from __future__ import annotations

import math
import time
from types import SimpleNamespace
from typing import Any, Optional

import numpy as np

from .solvers import CasadiRunner, Settings, SolverSpec

__all__ = ["CasadiLocalSolver", "solver_factory", "closed_loop_config", "run_closed_loop"]


#: Solvers of the ``tuned`` configurations, shared by the robots of one structure and kept for
#: the life of the process: built (and JIT-compiled) once per run, before the timed solves.
_BUILT: dict[SolverSpec, dict] = {}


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
    structure : dict, optional
        ``horizon``, ``Ts``, ``weights``, ``n_neighbours``, ``d_safe`` of the robot's problems.
        With a ``tuned`` spec, one solver per number of collision-row slots (0 to
        ``len(others)``) is built here, outside the timed solves, and each step uses the
        smallest that holds its rows (the fewest rows the step needs; ``rows_used`` counts
        them); otherwise one solver with a slot per other robot is built at the first solve.
    """

    def __init__(self, spec: SolverSpec, others: tuple, collision: str, penalty_weight: float,
                 max_iter: int = 100, structure: Optional[dict] = None):
        # no time limit, as dmpc's default solvers (a limit makes runs timing-dependent); a tuned
        # sqpmethod then runs without the Python iteration callback that enforces one
        self.runner = CasadiRunner(spec, Settings(max_iter=max_iter,
                                                  time_limit=math.inf if spec.tuned else 1e9))
        self.others = tuple(others)
        self.collision = collision
        self.penalty_weight = penalty_weight
        self.rows_used: list[int] = []
        self.templates: dict[int, Any] = {}
        if spec.tuned:
            from .casadi_dmpc import template

            if structure is None:
                raise ValueError("a tuned CasADi configuration needs the robot's `structure`")
            self.runner.cache = _BUILT.setdefault(spec, {})
            for slots in range(len(self.others) + 1 if collision != "off" else 1):
                tpl = template(structure["horizon"], structure["Ts"], structure["weights"],
                               structure["n_neighbours"], slots, structure["d_safe"],
                               collision, penalty_weight)
                self.templates[slots] = tpl
                self.runner.build(*self._entry(tpl))

    @staticmethod
    def _entry(tpl: Any) -> tuple:
        return (("dmpc", id(tpl)),
                lambda: (tpl.nlp(), {"gn_hess_lag": tpl.gauss_newton_hess_lag}))

    def solve(self, lp: Any, warm_start: Any = None) -> Any:
        """Solve ``lp`` (a ``dmpc.LocalProblem``) from ``lp.x0``; ``warm_start`` is ignored:
        the runner keeps the previous step's multipliers itself."""
        from .casadi_dmpc import slots_needed, template_for
        from .problems import NLP

        if self.templates:  # the smallest prebuilt structure holding this step's rows
            tpl = self.templates[slots_needed(lp.collision_steps)]
        else:  # one slot per other robot: every selection of collision rows fits
            tpl = template_for(lp, len(self.others), self.collision, self.penalty_weight)
        key, builder = self._entry(tpl)
        self.rows_used.append(tpl.m if self.collision == "constraint" else tpl.n_rows)

        def casadi() -> tuple:
            return key, builder, tpl.parameters(lp)

        nlp = NLP(name="", n=lp.n, x0=lp.x0, fun=lp.cost.fun, grad=lp.cost.jac, lb=lp.lb,
                  ub=lp.ub, casadi=casadi)
        out, _ = self.runner.solve(nlp, self.runner.prepare(nlp))
        counts = out.counts or {}
        return SimpleNamespace(x=out.x, success=out.solver_success, status=out.status,
                               message=out.status, nit=out.nit, nfev=counts.get("nfev", 0),
                               ngev=counts.get("ngev", 0),
                               time={"eval": out.t_eval, "qp": out.t_qp})


class _Split:
    """A dmpc local solver that keeps, per solve, the process CPU time of the solve (robust to
    other processes taking the CPU on a shared machine, unlike wall time) and the time the inner
    solver spent in user functions and in its QP solver (sqpkit: ``SQPResult.time``; CasADi:
    its own statistics). ``log`` gets ``(cpu, eval or None, qp or None)`` per solve."""

    def __init__(self, inner: Any, log: list):
        self.inner = inner
        self.log = log

    def solve(self, lp: Any, warm_start: Any = None) -> Any:
        c0 = time.process_time()
        res = self.inner.solve(lp, warm_start=warm_start)
        cpu = time.process_time() - c0
        t = getattr(res, "time", None)
        ev = qp = None
        if isinstance(t, dict) and t.get("eval") is not None:
            ev = float(t["eval"])
            qp = float(t["qp"]) if t.get("qp") is not None else None
        self.log.append((cpu, ev, qp))
        return res


class _BatchSplit:
    """Wraps a ``dmpc.batch.BatchSolver``: per batched solve, the process CPU time and the
    time in user functions and in the QP solver, shared equally among the batch's robots,
    go to ``log`` once per robot (as :class:`_Split` logs a robot's own solve)."""

    def __init__(self, inner: Any, log: list):
        self.inner = inner
        self.log = log

    def solve(self, lps: Any, prev: Any) -> Any:
        c0 = time.process_time()
        out = self.inner.solve(lps, prev)
        cpu = time.process_time() - c0
        t = self.inner.last_time or {}
        r = max(len(lps), 1)
        ev = float(t["eval"]) / r if t.get("eval") is not None else None
        qp = float(t["qp"]) / r if t.get("qp") is not None else None
        self.log.extend([(cpu / r, ev, qp)] * r)
        return out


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
        if spec.batch:
            changes["solver.batch"] = True
    return cfg.replace(**changes)


def solver_factory(spec: SolverSpec, cfg: Any, made: Optional[list] = None,
                   split: Optional[list] = None) -> Any:
    """``factory(robot, cfg) -> local solver`` for ``dmpc.Simulation``; the CasADi local
    solvers it makes are appended to ``made`` (for their row counts), and with a ``split``
    list every solver appends ``(evaluation time, QP time)`` of each solve to it."""
    made = [] if made is None else made
    inner = _factory(spec, cfg, made)
    if split is None:
        return inner
    return lambda i, c: _Split(inner(i, c), split)


def _factory(spec: SolverSpec, cfg: Any, made: list) -> Any:
    import dmpc

    graph = cfg.build_graph()
    leader = graph.leader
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
            structure = {"horizon": c.horizon, "Ts": c.Ts, "weights": c.weights.matrices(),
                         "n_neighbours": len(graph.neighbours(i)),
                         "d_safe": c.d_safe + c.controller.safety_margin}
            solver = CasadiLocalSolver(spec, others, c.controller.collision,
                                       c.controller.penalty_weight, c.solver.max_iter, structure)
            made.append(solver)
            return solver
        raise ValueError(f"no closed-loop factory for family {spec.family!r}")

    return factory


def _median_or_none(values: list) -> Optional[float]:
    """Median of ``values`` when every one is known (None otherwise)."""
    return float(np.median(values)) if values and all(v is not None for v in values) else None


def run_closed_loop(spec: SolverSpec, payload: dict) -> dict:
    """Run the closed loop of ``payload['config']`` (a ScenarioConfig dict) with ``spec``.

    Returns
    -------
    dict
        A record: per robot-step solve time (``t_solve_median``, ``t_solve_p95``,
        ``t_solve_mean``, ``t_solve_max`` in [s]), SQP iterations, formation RMS (mean over the
        followers, after the transient) and max, leader tracking RMS, minimum distance [m],
        failures (robot-steps that fell back to the shifted plan), wall time, objective
        evaluations per robot-step (``nfev_mean``, as each solver counts them), dmpc's
        collision rows per robot-step (``rows_mean``) and, for CasADi, the rows (or penalty
        terms) of the structure solved (``solver_rows_mean``).
    """
    import dmpc

    cfg = closed_loop_config(spec, dmpc.config_from_dict(payload["config"]))
    made: list = []
    split: list = []
    t0 = time.perf_counter()
    sim = dmpc.Simulation(cfg, solver_factory=solver_factory(spec, cfg, made, split))
    if sim.batch is not None:  # solver.batch: the batched solves, timed the same way
        sim.batch = _BatchSplit(sim.batch, split)  # type: ignore[assignment]
    res = sim.run()
    wall = time.perf_counter() - t0
    rows = [r for s in made for r in s.rows_used]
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
        "t_total": float(np.sum(st)), "t_wall": wall,  # per robot-step times: wall clock
        "nfev_mean": float(np.mean(res.nfev)),
        "rows_mean": float(np.mean(res.collision_rows)),
        "solver_rows_mean": float(np.mean(rows)) if rows else None,
        "t_cpu_median": float(np.median([c for c, _, _ in split])),
        "t_cpu_p95": float(np.percentile([c for c, _, _ in split], 95)),
        "t_eval_median": _median_or_none([e for _, e, _ in split]),
        "t_qp_median": _median_or_none([q for _, _, q in split]),
        "batch_solved_again": int(np.sum(res.batch_fallback))
        if res.batch_fallback is not None else None,
    }
