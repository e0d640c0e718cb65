"""The problem sets of the bench, as :class:`NLP` objects every runner understands.

* ``hs`` - the Hock-Schittkowski problems of :mod:`sqpkit.testing`, known optima.
* ``dmpc`` - the local NLPs of the default DMPC scenario (``dmpc.ScenarioConfig()``, the circle),
  recorded from closed-loop runs at horizons 5, 10, 20, 40 (:func:`record_closed_loop`) and
  replayed per robot in step order, so that a warm start is what it is in MPC: the previous step's
  result of the same solver. The reference optimum of each recorded problem is a tight IPOPT solve
  (exact Hessian, from the recorded initial guess and from the recording run's answer; the best
  feasible one).
* ``scaled`` - the same formation problem with more robots and longer horizons
  (:func:`scaled_config`), recorded and replayed the same way, to show how the cost grows.

An :class:`NLP` always carries analytic derivatives; a runner in a finite-difference mode simply
does not pass them. Every NLP's starting point is inside its bounds (the bench clips the
literature's starting points once, so that every solver starts from the same point).
"""

from __future__ import annotations

import hashlib
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, Optional

import numpy as np

__all__ = [
    "NLP",
    "ConBlock",
    "hs_names",
    "hs_nlp",
    "violation",
    "kkt_residual",
    "relative_error",
    "is_success",
    "SUCCESS_RTOL",
    "SUCCESS_VIOL",
    "default_scenario",
    "scaled_config",
    "record_closed_loop",
    "Recording",
    "dmpc_nlp",
    "source_hash",
]

#: The shared success criterion: ``|f - f*| / max(1, |f*|) <= SUCCESS_RTOL`` ...
SUCCESS_RTOL = 1e-6
#: ... and largest constraint or bound violation ``<= SUCCESS_VIOL``.
SUCCESS_VIOL = 1e-6
#: A constraint or bound counts as active in the KKT residual when within this (times
#: ``max(1, |bound|)``) of its bound.
ACTIVE_TOL = 1e-6


@dataclass
class ConBlock:
    """One constraint block ``fun(x) = 0`` (``'eq'``) or ``fun(x) >= 0`` (``'ineq'``)."""

    kind: str
    fun: Callable[[np.ndarray], np.ndarray]
    jac: Callable[[np.ndarray], np.ndarray]
    hess: Optional[Callable[[np.ndarray, np.ndarray], np.ndarray]] = None


@dataclass
class NLP:
    """A nonlinear program as the runners see it.

    Attributes
    ----------
    name : str
        Unique within its set (``'hs071'``, ``'dmpc-h10-r2/k013'``).
    n : int
    x0 : ndarray, shape (n,)
        Starting point, inside the bounds.
    fun, grad : callable
        Objective and its analytic gradient.
    hess : callable or None
        Objective Hessian: exact (``hess_kind='exact'``) or Gauss-Newton (``'gn'``).
    hess_kind : str or None
        What ``hess`` and the blocks' ``hess`` are: ``'exact'``, ``'gn'`` or None.
    lb, ub : ndarray, shape (n,)
    cons : list of ConBlock
    f_star : float
        Known (``hs``) or reference (``dmpc``, ``scaled``) optimal value.
    f_local : tuple of float
        Values of known local minimisers (reported, not counted as success).
    casadi : callable or None
        ``casadi() -> (key, builder, args)``: ``builder()`` makes the (parametric) CasADi NLP
        ``(nlp_dict, extras)`` shared by every problem with the same ``key``; ``args`` are this
        problem's call arguments ``x0, p, lbx, ubx, lbg, ubg``.
    meta : dict
        Sizes and origin, copied into every record.
    """

    name: str
    n: int
    x0: np.ndarray
    fun: Callable[[np.ndarray], float]
    grad: Callable[[np.ndarray], np.ndarray]
    lb: np.ndarray
    ub: np.ndarray
    cons: list[ConBlock] = field(default_factory=list)
    hess: Optional[Callable[[np.ndarray], np.ndarray]] = None
    hess_kind: Optional[str] = None
    f_star: float = float("nan")
    f_local: tuple = ()
    casadi: Optional[Callable[[], tuple]] = None
    meta: dict = field(default_factory=dict)

    @property
    def m(self) -> int:
        return int(sum(np.asarray(b.fun(self.x0)).size for b in self.cons))

    @property
    def has_bounds(self) -> bool:
        return bool(np.isfinite(self.lb).any() or np.isfinite(self.ub).any())


# ---------------------------------------------------------------------- measurements
def violation(nlp: NLP, x: np.ndarray) -> float:
    """Largest constraint or bound violation at ``x`` (absolute, as in the success criterion)."""
    x = np.asarray(x, dtype=float)
    worst = float(max(np.max(nlp.lb - x, initial=0.0), np.max(x - nlp.ub, initial=0.0)))
    for b in nlp.cons:
        c = np.atleast_1d(np.asarray(b.fun(x), dtype=float))
        if c.size:
            v = np.abs(c) if b.kind == "eq" else np.maximum(0.0, -c)
            worst = max(worst, float(np.max(v)))
    return worst if math.isfinite(worst) else float("inf")


def kkt_residual(nlp: NLP, x: np.ndarray) -> float:
    """Scaled stationarity residual at ``x``, the same measure for every solver.

    ``min ||grad f - J_A^T lam - z||_inf / max(1, ||grad f||_inf)`` over multipliers of the
    correct sign (sqpkit's convention: ``lam >= 0`` on active ``'ineq'`` rows, free on equalities,
    ``z >= 0`` at active lower and ``<= 0`` at active upper bounds), found by bounded least
    squares; active means within ``ACTIVE_TOL * max(1, |bound|)``. Solver-reported multipliers
    are not used, so solvers that report none are measured the same way.
    """
    from scipy.optimize import lsq_linear

    x = np.asarray(x, dtype=float)
    try:
        g = np.asarray(nlp.grad(x), dtype=float).ravel()
        cols, lo, hi = [], [], []
        for b in nlp.cons:
            c = np.atleast_1d(np.asarray(b.fun(x), dtype=float))
            if not c.size:
                continue
            J = np.atleast_2d(np.asarray(b.jac(x), dtype=float)).reshape(c.size, -1)
            if b.kind == "eq":
                rows = np.arange(c.size)
                lo_b, hi_b = -np.inf, np.inf
            else:
                rows = np.flatnonzero(c <= ACTIVE_TOL)
                lo_b, hi_b = 0.0, np.inf
            for i in rows:
                cols.append(J[i])
                lo.append(lo_b)
                hi.append(hi_b)
        n = nlp.n
        for i in range(n):
            if np.isfinite(nlp.lb[i]) and x[i] - nlp.lb[i] <= ACTIVE_TOL * max(1.0, abs(nlp.lb[i])):
                cols.append(np.eye(n)[i])
                lo.append(0.0)
                hi.append(np.inf)
            elif np.isfinite(nlp.ub[i]) and nlp.ub[i] - x[i] <= ACTIVE_TOL * max(1.0,
                                                                                  abs(nlp.ub[i])):
                cols.append(np.eye(n)[i])
                lo.append(-np.inf)
                hi.append(0.0)
        if not np.all(np.isfinite(g)):
            return float("inf")
        if cols:
            A = np.array(cols).T
            sol = lsq_linear(A, g, bounds=(np.array(lo), np.array(hi)), method="bvls",
                             lsmr_tol=None)
            r = g - A @ sol.x
        else:
            r = g
        return float(np.max(np.abs(r), initial=0.0) / max(1.0, float(np.max(np.abs(g),
                                                                              initial=0.0))))
    except Exception:  # a solver returned a point where the functions are undefined
        return float("inf")


def relative_error(f: float, f_star: float) -> float:
    """``|f - f*| / max(1, |f*|)`` (inf when either is not finite)."""
    if not (math.isfinite(f) and math.isfinite(f_star)):
        return float("inf")
    return abs(f - f_star) / max(1.0, abs(f_star))


def is_success(rel_err: float, viol: float) -> bool:
    """The shared criterion: relative objective error and violation both within ``1e-6``."""
    return bool(rel_err <= SUCCESS_RTOL and viol <= SUCCESS_VIOL)


# ---------------------------------------------------------------------- Hock-Schittkowski
def hs_names() -> list[str]:
    """Names of the Hock-Schittkowski problems of the catalogue, sorted."""
    from sqpkit import testing

    return sorted(p.name for p in testing.hs_problems())


def hs_nlp(name: str) -> NLP:
    """The catalogue problem ``name`` as an :class:`NLP` (exact derivatives from CasADi)."""
    from sqpkit import testing

    p = testing.get(name)
    x0 = np.clip(np.array(p.x0, dtype=float), p.lb, p.ub)
    cons = []
    for kind, m in (("eq", p.m_eq), ("ineq", p.m_ineq)):
        if m:
            cons.append(ConBlock(
                kind,
                fun=getattr(p, kind + "_values"),
                jac=(lambda x, _k=kind: p.jacobian(_k, x)),
                hess=(lambda x, v, _k=kind: p.constraint_hessian(_k, x, v)),
            ))

    def casadi() -> tuple:
        def builder() -> tuple:
            nlp, _ = p.casadi_nlp()
            return nlp, {}

        _, args = p.casadi_nlp()
        args = dict(args)
        args["x0"] = x0.copy()
        args["p"] = np.zeros(0)
        return ("hs", name), builder, args

    return NLP(
        name=name, n=p.n, x0=x0, fun=p.objective, grad=p.gradient, hess=p.hessian,
        hess_kind="exact", lb=np.array(p.lb), ub=np.array(p.ub), cons=cons, f_star=p.f_star,
        f_local=tuple(p.f_local), casadi=casadi,
        meta={"n": p.n, "m_eq": p.m_eq, "m_ineq": p.m_ineq},
    )


# ---------------------------------------------------------------------- DMPC
def default_scenario(**changes: Any) -> Any:
    """The default DMPC scenario (``dmpc.ScenarioConfig()``: the paper's circle), changed."""
    import dmpc

    cfg = dmpc.ScenarioConfig()
    return cfg.replace(**changes) if changes else cfg


def scaled_config(n_robots: int, horizon: int, duration: float) -> Any:
    """The default scenario with ``n_robots`` robots in a V (1 m rows, as the paper's five) and
    a chain graph (robot i listens to robot i-2, robots 2 and 3 to the leader, as a21, a31, a42,
    a53 of the paper), horizon ``horizon`` steps, ``duration`` seconds."""
    base = default_scenario()
    offsets, initial, edges = [], [], []
    init5 = base.formation.initial_offsets
    for i in range(n_robots):
        rank = (i + 1) // 2
        side = 1.0 if i % 2 else -1.0
        offsets.append([-float(rank), side * rank] if i else [0.0, 0.0])
        initial.append(list(init5[i % len(init5)]) if i else [0.0, 0.0, 0.0])
        if i:
            edges.append([i + 1, max(1, i - 1)])  # 1-based (receiver, sender)
    return base.replace(**{
        "name": f"scaled-m{n_robots}-h{horizon}",
        "horizon": horizon,
        "duration": duration,
        "formation.offsets": offsets,
        "formation.initial_offsets": initial,
        "graph.edges": edges,
    })


def source_hash() -> str:
    """Hash of the sources a recording depends on (sqpkit, dmpc, and the bench modules that
    record and compute reference optima): recordings are cached under it."""
    root = Path(__file__).resolve().parent.parent
    h = hashlib.sha256()
    for pkg in ("sqpkit", "dmpc", "bench"):
        files = sorted((root / pkg).rglob("*.py")) if pkg != "bench" else [
            root / "bench" / "problems.py", root / "bench" / "casadi_dmpc.py"]
        for f in files:
            h.update(f.relative_to(root).as_posix().encode())
            h.update(f.read_bytes())
        for f in sorted((root / pkg).rglob("*.toml")):
            h.update(f.read_bytes())
    return h.hexdigest()[:16]


#: Fields of a ``dmpc.LocalProblem`` kept per recorded step.
_STEP_FIELDS = ("x_init", "x0", "reference", "neighbour_predictions", "consensus_offsets",
                "collision_robots", "collision_steps", "collision_positions", "d_safe")


@dataclass
class Recording:
    """The local problems of one closed-loop run, per robot and step.

    Attributes
    ----------
    name : str
        ``'dmpc-h10'``, ``'scaled-m20-h10'``.
    scenario : dict
        What the problems need that does not change between steps: ``Ts``, ``weights``,
        ``lower``, ``upper``, ``d_safe``, ``collision``, ``penalty_weight``,
        ``activation_margin``, ``horizon``, ``n_robots``, ``leader``, ``neighbours`` (per robot),
        ``avoids`` (per robot).
    steps : list of list of dict
        ``steps[robot][k]``: the fields of :data:`_STEP_FIELDS`, the recording solver's answer
        ``x_rec`` and ``success_rec``, and the reference optimum ``f_ref``.
    """

    name: str
    scenario: dict
    steps: list

    def sequence(self, robot: int) -> list[dict]:
        return self.steps[robot]


class _RecordingSolver:
    """Wraps the scenario's own local solver and keeps every local problem it is given."""

    def __init__(self, inner: Any, sink: list):
        self.inner = inner
        self.sink = sink

    def solve(self, lp: Any, warm_start: Any = None) -> Any:
        res = self.inner.solve(lp, warm_start=warm_start)
        step = {k: np.array(getattr(lp, k)) for k in _STEP_FIELDS}
        x = np.asarray(getattr(res, "x", np.full(lp.n, np.nan)), dtype=float)
        step["x_rec"] = x.copy()
        step["success_rec"] = bool(getattr(res, "success", False))
        self.sink.append(step)
        return res


def record_closed_loop(name: str, cfg: Any, reference_optimum: bool = True) -> Recording:
    """Run the closed loop of ``cfg`` with its own solver settings and record every local problem.

    Parameters
    ----------
    name : str
        Name of the recording.
    cfg : dmpc.ScenarioConfig
    reference_optimum : bool
        Compute ``f_ref`` of every step (tight IPOPT solves; needs CasADi, else sqpkit with a
        tight tolerance).
    """
    import dmpc

    M = cfg.n_robots
    sinks: list[list] = [[] for _ in range(M)]

    def factory(i: int, c: Any) -> Any:
        return _RecordingSolver(dmpc.make_local_solver(c), sinks[i])

    sim = dmpc.Simulation(cfg, solver_factory=factory)
    sim.run()
    graph = cfg.build_graph()
    leader = graph.leader
    scenario = {
        "Ts": cfg.Ts,
        "weights": {k: np.array(v) for k, v in cfg.weights.matrices().items()},
        "lower": np.array(cfg.bounds.lower),
        "upper": np.array(cfg.bounds.upper),
        "d_safe": cfg.d_safe,  # the scenario's; each step keeps the d_safe of its local problem
        "collision": cfg.controller.collision,
        "penalty_weight": cfg.controller.penalty_weight,
        "activation_margin": cfg.controller.activation_margin,
        "horizon": cfg.horizon,
        "n_robots": M,
        "leader": leader,
        "neighbours": [tuple(int(j) for j in graph.neighbours(i)) for i in range(M)],
        "avoids": [bool((i != leader or cfg.controller.leader_avoids)
                        and cfg.controller.collision != "off") for i in range(M)],
        "config": cfg.to_dict(),
    }
    rec = Recording(name=name, scenario=scenario, steps=sinks)
    if reference_optimum:
        _reference_optima(rec)
    return rec


def _others(scenario: dict, robot: int) -> tuple:
    if not scenario["avoids"][robot]:
        return ()
    return tuple(j for j in range(scenario["n_robots"]) if j != robot)


def local_problem(scenario: dict, robot: int, step: dict, hessian: str = "gauss-newton") -> Any:
    """Rebuild a recorded local problem with ``dmpc.build_local_problem`` (analytic gradient).

    The recorded collision rows are reproduced exactly: the other robots' predictions are given
    only at the recorded (robot, step) pairs and placed far away elsewhere, so dmpc's activation
    radius selects the same rows in the same order.
    """
    import dmpc

    Np = scenario["horizon"]
    others_ids = _others(scenario, robot)
    others = None
    if others_ids:
        slot = {j: r for r, j in enumerate(others_ids)}
        others = np.tile(np.asarray(step["x_init"][:2]) + 1e6, (len(others_ids), Np + 1, 1))
        for j, k, q in zip(step["collision_robots"], step["collision_steps"],
                           step["collision_positions"]):
            others[slot[int(j)], int(k)] = q
    nb = scenario["neighbours"][robot]
    lp = dmpc.build_local_problem(
        robot, step["x_init"], np.asarray(step["x0"]).reshape(Np, 3), step["reference"],
        Ts=scenario["Ts"], weights=scenario["weights"], lower=scenario["lower"],
        upper=scenario["upper"], neighbours=nb,
        neighbour_predictions=step["neighbour_predictions"] if nb else None,
        consensus_offsets=step["consensus_offsets"] if nb else None,
        others=others, other_robots=list(others_ids) if others_ids else None,
        d_safe=float(step["d_safe"]), collision=scenario["collision"],
        penalty_weight=scenario["penalty_weight"],
        activation_margin=scenario["activation_margin"], gradient="analytic", hessian=hessian,
    )
    if not (np.array_equal(lp.collision_steps, step["collision_steps"])
            and np.array_equal(lp.collision_robots, step["collision_robots"])):
        raise RuntimeError("the rebuilt local problem does not have the recorded collision rows")
    return lp


def dmpc_nlp(name: str, scenario: dict, robot: int, step: dict,
             slots: Optional[int] = None) -> NLP:
    """A recorded local problem as an :class:`NLP` (objective Hessian: Gauss-Newton).

    ``slots``: collision rows per horizon step of the CasADi form (default: one per robot it
    keeps away from, which always fits; see :class:`bench.casadi_dmpc.LocalNLPTemplate`).
    """
    lp = local_problem(scenario, robot, step)
    cons = []
    if lp.collision is not None:
        cons.append(ConBlock("ineq", lp.collision.fun, lp.collision.jac, lp.collision.hess_zero))
    others = _others(scenario, robot)

    def casadi() -> tuple:
        from .casadi_dmpc import template_for

        n_slots = len(others) if slots is None else min(int(slots), len(others))
        tpl = template_for(lp, n_slots, scenario["collision"], scenario["penalty_weight"])

        def builder() -> tuple:
            return tpl.nlp(), {"gn_hess_lag": tpl.gauss_newton_hess_lag}

        key = ("dmpc", id(tpl))
        return key, builder, tpl.parameters(lp)

    return NLP(
        name=name, n=lp.n, x0=np.array(lp.x0), fun=lp.cost.fun, grad=lp.cost.jac,
        hess=lp.cost.hess_gn, hess_kind="gn", lb=np.array(lp.lb), ub=np.array(lp.ub), cons=cons,
        f_star=float(step.get("f_ref", float("nan"))), casadi=casadi,
        meta={"n": lp.n, "m_ineq": int(lp.collision_steps.size), "robot": robot,
              "horizon": scenario["horizon"], "n_robots": scenario["n_robots"]},
    )


def _reference_optima(rec: Recording) -> None:
    """``f_ref`` of every recorded step: the best feasible of tight solves from two starts."""
    try:
        import casadi as ca
    except ImportError:  # pragma: no cover - casadi is in the bench extra
        ca = None
    sc = rec.scenario
    solvers: dict = {}
    for robot, seq in enumerate(rec.steps):
        for k, step in enumerate(seq):
            nlp = dmpc_nlp(f"{rec.name}-r{robot}/k{k:03d}", sc, robot, step)
            starts = [nlp.x0]
            if np.all(np.isfinite(step["x_rec"])):
                starts.append(np.clip(step["x_rec"], nlp.lb, nlp.ub))
            best = float("inf")
            for x0 in starts:
                if ca is not None:
                    key, builder, args = nlp.casadi()
                    if key not in solvers:
                        nlp_dict, _ = builder()
                        solvers[key] = ca.nlpsol("ref", "ipopt", nlp_dict, {
                            "print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                            "ipopt.tol": 1e-12, "ipopt.max_iter": 3000})
                    a = {k: args[k] for k in ("p", "lbx", "ubx", "lbg", "ubg")}
                    a["x0"] = x0
                    x = solvers[key](**a)["x"].full().ravel()
                else:  # pragma: no cover
                    import sqpkit

                    x = sqpkit.minimize(nlp.fun, x0, jac=nlp.grad, bounds=list(zip(nlp.lb, nlp.ub)),
                                        constraints=[{"type": b.kind, "fun": b.fun, "jac": b.jac}
                                                     for b in nlp.cons], tol=1e-10).x
                x = np.clip(x, nlp.lb, nlp.ub)
                if violation(nlp, x) <= 1e-9:
                    best = min(best, float(nlp.fun(x)))
            step["f_ref"] = best if math.isfinite(best) else float("nan")
