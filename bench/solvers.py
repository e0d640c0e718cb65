"""Solver configurations and one small runner class per solver family.

A :class:`SolverSpec` names a configuration (``sqpkit-daqp-an-bfgs-warm``: sqpkit, QP backend
DAQP, analytic gradients, damped BFGS, warm-started along a sequence). A runner solves one
:class:`~bench.problems.NLP` and returns the solver's raw outcome; :func:`measure` turns it into a
record with the bench's own measurements (objective, violation and KKT residual recomputed at the
returned point, the same for every solver).

Stopping rules (stated in the report):

* sqpkit: ``tol=1e-6`` (scaled KKT), ``constraint_tol=1e-8``, ``max_iter`` (default 200),
  ``max_time`` = the time limit.
* SLSQP: ``ftol=1e-8``, ``maxiter=max_iter`` (its best on ``hs`` among 1e-6, 1e-8, 1e-10, 1e-12:
  most problems solved, none stopped by the iteration limit).
* trust-constr: ``gtol=1e-10``, ``xtol=1e-12``, ``barrier_tol=1e-10`` (tighter than scipy's
  1e-8 defaults, with which it stops at 1e-4 objective errors on bound-constrained problems),
  ``maxiter=5 max_iter``,
  stopped by its callback at the time limit.
* IPOPT: ``tol=1e-8``, ``max_iter=3000``, ``max_wall_time`` = the time limit.
* sqpmethod (qrqp): ``tol_pr=tol_du=1e-8``, ``max_iter=max_iter``, stopped at the time limit
  by an iteration callback (it has no time-limit option).

Evaluation counts and the evaluation time of the Python-callable solvers (sqpkit, SLSQP,
trust-constr) are measured by wrapping the problem's functions (finite-difference calls
included); IPOPT and sqpmethod evaluate CasADi expressions and report their own counts and times.
"""

from __future__ import annotations

import math
import sys
import time
import warnings
from collections import Counter
from dataclasses import asdict, dataclass
from fnmatch import fnmatch
from typing import Any, Callable, Optional

import numpy as np

from .problems import NLP, is_success, kkt_residual, relative_error, violation

__all__ = [
    "SolverSpec",
    "Settings",
    "make_runner",
    "measure",
    "sqpkit_grid",
    "external_specs",
    "select_specs",
    "casadi_available",
    "TOLERANCES",
    "TIMING_FIELDS",
]

#: Stopping rules per family, as printed in the report.
TOLERANCES = {
    "sqpkit": "tol=1e-6 (scaled KKT), constraint_tol=1e-8, max_iter={max_iter}, max_time={tl} s",
    "slsqp": "ftol=1e-8 (its best on hs of 1e-6..1e-12), maxiter={max_iter}",
    "trust-constr": "gtol=1e-10, xtol=1e-12, barrier_tol=1e-10, maxiter={max_iter5}, "
                    "stopped at {tl} s",
    "ipopt": "tol=1e-8, max_iter=3000, max_wall_time={tl} s (exact derivatives by CasADi AD)",
    "sqpmethod": "qpsol=qrqp, tol_pr=tol_du=1e-8, max_iter={max_iter}, stopped at {tl} s by an "
                 "iteration callback (CasADi AD)",
}

#: Stopping rules of the ``tuned`` CasADi configurations, matched to sqpkit's ``tol=1e-6``
#: (stationarity) and ``constraint_tol=1e-8`` (violation).
TUNED_TOLERANCES = {
    "ipopt": "tol=1e-6, constr_viol_tol=1e-8 (scaled NLP error; sqpkit: tol=1e-6, "
             "constraint_tol=1e-8), max_iter=3000, warm start (mu_init=1e-5, bound pushes 1e-9)",
    "sqpmethod": "tol_du=1e-6 (dual infeasibility, max-norm), tol_pr=1e-8 (primal, max-norm); "
                 "QP solvers at their default (exact) tolerances, osqp at eps_abs=eps_rel=1e-9 "
                 "(no polishing: it prints to stdout)",
}

#: Options of each sqpmethod QP solver (``tuned`` configurations); hpipm gets its dense
#: one-stage layout (``N=1``) at build time.
QPSOL_OPTIONS: dict[str, dict[str, Any]] = {
    "qrqp": {"print_iter": False, "print_header": False, "print_info": False},
    "qpoases": {"printLevel": "none", "sparse": False},
    "hpipm": {"hpipm": {"mode": "speed"}},
    "osqp": {"osqp": {"verbose": False, "eps_abs": 1e-9, "eps_rel": 1e-9, "polish": False,
                      "max_iter": 20000}, "warm_start_primal": True},
    "daqp": {},
}

#: Just-in-time compilation options of the ``jit`` configurations.
JIT_OPTIONS: dict[str, Any] = {"jit": True, "compiler": "shell",
                               "jit_options": {"flags": ["-O3"], "verbose": False}}

#: Record fields that depend on timing (left out when comparing executors).
TIMING_FIELDS = ("t_total", "t_eval", "t_qp", "t_build", "t_runs", "worker", "t_item")


@dataclass(frozen=True)
class Settings:
    """Budgets shared by every solver of a run."""

    max_iter: int = 200
    time_limit: float = 10.0


@dataclass(frozen=True)
class SolverSpec:
    """One solver configuration.

    Attributes
    ----------
    name : str
        Unique name, e.g. ``'sqpkit-daqp-an-bfgs'``, ``'slsqp-fd'``, ``'ipopt-exact-warm'``.
    family : str
        ``'sqpkit'``, ``'slsqp'``, ``'trust-constr'``, ``'ipopt'``, ``'sqpmethod'``.
    gradient : str
        ``'analytic'`` or ``'2-point'`` (forward differences by the solver).
    hessian : str
        ``'bfgs'`` (quasi-Newton of the solver), ``'exact'``, ``'gn'`` (Gauss-Newton, the DMPC
        problems), ``'lbfgs'`` (IPOPT/sqpmethod limited memory).
    qp : str or None
        sqpkit QP backend.
    warm : bool
        Warm-started from the previous step along a sequence (sqpkit: Hessian and multipliers;
        IPOPT and sqpmethod: multipliers). On single problems (``hs``) only cold ones run.
    tuned : bool
        IPOPT / sqpmethod set up as an expert CasADi user would for the DMPC closed loop
        (:data:`TUNED_TOLERANCES`: stopping rules matched to sqpkit's; the fewest collision rows
        each step needs, see ``bench.closed_loop.CasadiLocalSolver``). ``qp`` then names
        sqpmethod's QP solver (``qrqp``, ``qpoases``, ``hpipm``, ``osqp``, ``daqp``).
    jit : bool
        CasADi functions compiled just in time (``jit=True``, ``compiler='shell'``, gcc
        ``-O3``), once per solver structure, before the timed solves.
    batch : bool
        sqpkit in the DMPC closed loop: the robots' local problems of one step solved together
        as one batched NLP (``solver.batch``, :mod:`dmpc.batch`); per robot-step times are the
        batch's shared equally among its robots.
    """

    name: str
    family: str
    gradient: str = "analytic"
    hessian: str = "bfgs"
    qp: Optional[str] = None
    warm: bool = False
    tuned: bool = False
    jit: bool = False
    batch: bool = False

    def applies(self, nlp_hess_kind: Optional[str], sequence: bool) -> bool:
        """Whether this configuration runs on a problem (second-order modes need the matching
        Hessian; warm starts need a sequence)."""
        if self.warm and not sequence:
            return False
        if self.hessian in ("exact", "gn") and self.family in ("sqpkit", "trust-constr"):
            return nlp_hess_kind == self.hessian
        if self.family == "sqpmethod" and self.hessian == "gn":
            return nlp_hess_kind == "gn"
        if self.family == "sqpmethod" and self.hessian == "exact":
            return nlp_hess_kind == "exact"
        return True

    def describe(self) -> dict[str, Any]:
        return asdict(self)


def casadi_available() -> bool:
    try:
        import casadi  # noqa: F401
    except ImportError:
        return False
    return True


def _name(family: str, qp: Optional[str], gradient: str, hessian: str, warm: bool) -> str:
    parts = [family] + ([qp] if qp else []) + [{"analytic": "an", "2-point": "fd"}[gradient],
                                              hessian]
    return "-".join(parts) + ("-warm" if warm else "")


def sqpkit_grid(backends: Optional[list[str]] = None, gradients=("analytic", "2-point"),
                hessians=("bfgs", "exact", "gn"), warm=(False, True)) -> list[SolverSpec]:
    """sqpkit x QP backend x gradient x Hessian x cold/warm (second-order only with analytic)."""
    import sqpkit

    out = []
    for qp in backends if backends is not None else sqpkit.available_backends():
        for grad in gradients:
            for hess in hessians:
                if hess in ("exact", "gn") and grad != "analytic":
                    continue
                for w in warm:
                    out.append(SolverSpec(_name("sqpkit", qp, grad, hess, w), "sqpkit", grad,
                                          hess, qp, w))
    return out


#: Peers that run through CasADi, and what to install for them.
CASADI_PEERS = ("ipopt", "sqpmethod", "blocksqp", "fatrop")
CASADI_HINT = 'pip install "sqpkit[bench]" (or: pip install casadi)'


def check_peers(patterns: str | None) -> str | None:
    """Before any work starts: None when CasADi is installed; else, when ``patterns`` (the
    ``--solvers`` globs) name a CasADi peer, :class:`SystemExit` (2) saying what to install,
    and otherwise the note to print: those peers are left out, so nothing is compared with
    them as if they had run."""
    if casadi_available():
        return None
    pats = [p.strip() for p in (patterns or "").split(",") if p.strip()]
    asked = [p for p in pats if any(fnmatch(peer, p.split("-", 1)[0]) or
                                    p.startswith(peer) for peer in CASADI_PEERS)]
    if asked:
        print(f"error: --solvers {','.join(asked)} needs CasADi, which is not installed: "
              f"{CASADI_HINT}", file=sys.stderr)
        raise SystemExit(2)
    return ("note: CasADi is not installed, so IPOPT and CasADi's sqpmethod are not in this "
            f"run and no comparison with them is reported ({CASADI_HINT}).")


def external_specs() -> list[SolverSpec]:
    """SLSQP, trust-constr, IPOPT and sqpmethod configurations (CasADi ones if installed)."""
    out = [
        SolverSpec("slsqp-an", "slsqp", "analytic"),
        SolverSpec("slsqp-fd", "slsqp", "2-point"),
        SolverSpec("trust-constr-an-bfgs", "trust-constr", "analytic", "bfgs"),
        SolverSpec("trust-constr-fd-bfgs", "trust-constr", "2-point", "bfgs"),
        SolverSpec("trust-constr-an-exact", "trust-constr", "analytic", "exact"),
    ]
    if casadi_available():
        out += [
            SolverSpec("ipopt-exact", "ipopt", "analytic", "exact"),
            SolverSpec("ipopt-exact-warm", "ipopt", "analytic", "exact", warm=True),
            SolverSpec("ipopt-lbfgs", "ipopt", "analytic", "lbfgs"),
            SolverSpec("sqpmethod-exact", "sqpmethod", "analytic", "exact"),
            SolverSpec("sqpmethod-gn", "sqpmethod", "analytic", "gn"),
            SolverSpec("sqpmethod-gn-warm", "sqpmethod", "analytic", "gn", warm=True),
            SolverSpec("sqpmethod-lbfgs", "sqpmethod", "analytic", "lbfgs"),
        ]
    return out


def all_specs() -> dict[str, SolverSpec]:
    return {s.name: s for s in sqpkit_grid() + external_specs()}


def select_specs(patterns: str | list[str] | None, specs: list[SolverSpec]) -> list[SolverSpec]:
    """Specs whose name matches one of the comma-separated glob ``patterns`` (None: all)."""
    if patterns is None:
        return list(specs)
    pats = patterns.split(",") if isinstance(patterns, str) else list(patterns)
    pats = [p.strip() for p in pats if p.strip()]
    return [s for s in specs if any(fnmatch(s.name, p) for p in pats)]


# ---------------------------------------------------------------------- metering
class _Meter:
    """Counts and times the calls of the problem's functions."""

    def __init__(self) -> None:
        self.time = 0.0
        self.counts: Counter = Counter()

    def wrap(self, fn: Optional[Callable[..., Any]], key: str) -> Any:
        if fn is None:
            return None

        def metered(*args: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args)
            finally:
                self.time += time.perf_counter() - t0
                self.counts[key] += 1

        return metered


@dataclass
class Outcome:
    """What a runner returns: the point and the solver's own view of the run."""

    x: np.ndarray
    status: str
    solver_success: bool
    nit: int = 0
    nqp: Optional[int] = None
    qp_other: Optional[int] = None
    t_qp: Optional[float] = None
    t_eval: Optional[float] = None
    counts: Optional[dict] = None
    message: str = ""


# ---------------------------------------------------------------------- runners
class Runner:
    """Base: ``solve(nlp) -> (Outcome, meter)``; keeps warm-start state along a sequence."""

    def __init__(self, spec: SolverSpec, settings: Settings):
        self.spec = spec
        self.settings = settings
        self.prev: Any = None
        self.t_build = 0.0

    def reset(self) -> None:
        """Forget the warm-start state (a new sequence)."""
        self.prev = None

    def prepare(self, nlp: NLP) -> Any:
        """Untimed set-up of one solve (CasADi: the solver, built once per structure, and the
        call arguments)."""
        return None

    def solve(self, nlp: NLP, prepared: Any = None) -> tuple[Outcome, _Meter]:
        meter = _Meter()
        return self._solve(nlp, meter, prepared), meter

    def _solve(self, nlp: NLP, meter: _Meter, prepared: Any) -> Outcome:  # pragma: no cover
        raise NotImplementedError

    @property
    def analytic(self) -> bool:
        return self.spec.gradient == "analytic"


class SqpkitRunner(Runner):
    """``sqpkit.SQP`` (persistent), a fresh ``sqpkit.Problem`` per solve (as dmpc does)."""

    def __init__(self, spec: SolverSpec, settings: Settings):
        super().__init__(spec, settings)
        import sqpkit

        self.sqpkit = sqpkit
        self.second = spec.hessian in ("exact", "gn")
        self.sqp = sqpkit.SQP(qp_solver=spec.qp, hessian="exact" if self.second else "bfgs",
                              tol=1e-6, max_iter=settings.max_iter,
                              max_time=settings.time_limit)

    def _solve(self, nlp: NLP, meter: _Meter, prepared: Any) -> Outcome:
        from scipy.optimize import Bounds

        an = self.analytic
        cons = []
        for b in nlp.cons:
            d: dict[str, Any] = {"type": b.kind, "fun": meter.wrap(b.fun, "ncev"),
                                 "jac": meter.wrap(b.jac, "njev") if an else "2-point"}
            if self.second:
                d["hess"] = meter.wrap(b.hess, "nhev")
            cons.append(d)
        problem = self.sqpkit.Problem(
            meter.wrap(nlp.fun, "nfev"), nlp.n,
            jac=meter.wrap(nlp.grad, "ngev") if an else "2-point",
            hess=meter.wrap(nlp.hess, "nhev") if self.second else None,
            bounds=Bounds(nlp.lb, nlp.ub) if nlp.has_bounds else None, constraints=cons)
        warm = self.prev if self.spec.warm else None
        res = self.sqp.solve(problem, nlp.x0, warm_start=warm)
        self.prev = res if res.success else None  # dmpc's policy: no warm start after a failure
        served = Counter(res.get("qp_solvers", {}))
        return Outcome(
            x=np.asarray(res.x, dtype=float), status=res.status.name,
            solver_success=bool(res.success), nit=int(res.nit), nqp=int(res.nqp),
            qp_other=int(sum(served.values()) - served.get(self.spec.qp, 0)),
            t_qp=float(res.time["qp"]), message=str(res.message)[:200],
        )


class SlsqpRunner(Runner):
    """``scipy.optimize.minimize(method='SLSQP')``; 2-point: SLSQP's own forward differences."""

    def _solve(self, nlp: NLP, meter: _Meter, prepared: Any) -> Outcome:
        from scipy.optimize import Bounds, minimize

        an = self.analytic
        cons = []
        for b in nlp.cons:
            d: dict[str, Any] = {"type": b.kind, "fun": meter.wrap(b.fun, "ncev")}
            if an:
                d["jac"] = meter.wrap(b.jac, "njev")
            cons.append(d)
        r = minimize(meter.wrap(nlp.fun, "nfev"), nlp.x0, method="SLSQP",
                     jac=meter.wrap(nlp.grad, "ngev") if an else None,
                     bounds=Bounds(nlp.lb, nlp.ub) if nlp.has_bounds else None,
                     constraints=cons, options={"ftol": 1e-8, "maxiter": self.settings.max_iter})
        return Outcome(x=np.asarray(r.x, dtype=float), status=f"slsqp:{r.status}",
                       solver_success=bool(r.success), nit=int(r.get("nit", 0)),
                       message=str(r.message)[:200])


class TrustConstrRunner(Runner):
    """``scipy.optimize.minimize(method='trust-constr')`` with scipy's BFGS or the exact Hessian."""

    def _solve(self, nlp: NLP, meter: _Meter, prepared: Any) -> Outcome:
        from scipy.optimize import BFGS, Bounds, NonlinearConstraint, minimize

        an = self.analytic
        exact = self.spec.hessian in ("exact", "gn")
        cons = []
        for b in nlp.cons:
            m = np.atleast_1d(b.fun(nlp.x0)).size
            hi = 0.0 if b.kind == "eq" else np.inf
            cons.append(NonlinearConstraint(
                meter.wrap(b.fun, "ncev"), np.zeros(m), np.full(m, hi),
                jac=meter.wrap(b.jac, "njev") if an else "2-point",
                hess=meter.wrap(b.hess, "nhev") if exact else BFGS()))
        t0 = time.perf_counter()
        limit = self.settings.time_limit

        def callback(xk: Any, state: Any = None) -> bool:
            return time.perf_counter() - t0 > limit

        r = minimize(meter.wrap(nlp.fun, "nfev"), nlp.x0, method="trust-constr",
                     jac=meter.wrap(nlp.grad, "ngev") if an else "2-point",
                     hess=meter.wrap(nlp.hess, "nhev") if exact else BFGS(),
                     bounds=Bounds(nlp.lb, nlp.ub) if nlp.has_bounds else None,
                     constraints=cons, callback=callback,
                     options={"gtol": 1e-10, "xtol": 1e-12, "barrier_tol": 1e-10,
                              "maxiter": 5 * self.settings.max_iter})
        return Outcome(x=np.asarray(r.x, dtype=float), status=f"trust-constr:{r.status}",
                       solver_success=bool(r.success), nit=int(r.get("nit", 0)),
                       message=str(r.message)[:200])


_IPOPT_COUNTS = {"nfev": "n_call_nlp_f", "ngev": "n_call_nlp_grad_f", "ncev": "n_call_nlp_g",
                 "njev": "n_call_nlp_jac_g", "nhev": "n_call_nlp_hess_l"}
_SQPMETHOD_COUNTS = {"nfev": "n_call_nlp_fg", "ngev": "n_call_nlp_jac_fg",
                     "ncev": "n_call_nlp_fg", "njev": "n_call_nlp_jac_fg",
                     "nhev": "n_call_nlp_hess_l"}


class CasadiRunner(Runner):
    """IPOPT or sqpmethod through ``casadi.nlpsol``, built ONCE per problem structure.

    For the DMPC problems the structure is a parametric NLP (parameters: current state, targets,
    the other robots' predicted positions and the row switches), so one solver serves every step
    of a robot's sequence; a warm start passes the previous step's multipliers (and, for IPOPT,
    ``warm_start_init_point``).
    """

    def __init__(self, spec: SolverSpec, settings: Settings):
        super().__init__(spec, settings)
        import casadi

        self.ca = casadi
        self.cache: dict = {}

    def _options(self, extras: dict) -> dict:
        o = self._base_options(extras)
        if self.spec.jit:
            o.update(JIT_OPTIONS)
        return o

    def _base_options(self, extras: dict) -> dict:
        s, spec = self.settings, self.spec
        if spec.family == "ipopt" and spec.tuned:
            return {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                    "ipopt.tol": 1e-6, "ipopt.constr_viol_tol": 1e-8, "ipopt.max_iter": 3000,
                    "ipopt.max_wall_time": min(float(s.time_limit), 1e20), "error_on_fail": False,
                    "show_eval_warnings": False, "ipopt.warm_start_init_point": "yes",
                    "ipopt.warm_start_bound_push": 1e-9,
                    "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.mu_init": 1e-5}
        if spec.family == "sqpmethod" and spec.tuned:
            qp = spec.qp or "qrqp"
            qo = dict(QPSOL_OPTIONS[qp])
            if qp == "hpipm":  # one dense stage: every variable a control of stage 0
                n, m = extras["size"]
                qo.update({"N": 1, "nx": [0, 0], "nu": [n, 0], "ng": [m, 0]})
            t: dict[str, Any] = {
                "qpsol": qp, "qpsol_options": {**qo, "error_on_fail": False},
                "print_header": False, "print_iteration": False, "print_status": False,
                "print_time": False, "error_on_fail": False, "show_eval_warnings": False,
                "max_iter": int(s.max_iter), "tol_pr": 1e-8, "tol_du": 1e-6}
            if spec.hessian == "gn":
                t["hess_lag"] = extras["gn_hess_lag"](JIT_OPTIONS if spec.jit else {})
            elif spec.hessian == "exact":
                t["convexify_strategy"] = "regularize"
            return t
        if spec.family == "ipopt":
            o: dict[str, Any] = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                                 "ipopt.tol": 1e-8, "ipopt.max_iter": 3000,
                                 "ipopt.max_wall_time": float(s.time_limit),
                                 "error_on_fail": False, "show_eval_warnings": False}
            if spec.hessian == "lbfgs":
                o["ipopt.hessian_approximation"] = "limited-memory"
            if spec.warm:
                o.update({"ipopt.warm_start_init_point": "yes",
                          "ipopt.warm_start_bound_push": 1e-9,
                          "ipopt.warm_start_mult_bound_push": 1e-9, "ipopt.mu_init": 1e-5})
            return o
        o = {"qpsol": "qrqp",
             "qpsol_options": {"print_iter": False, "print_header": False, "print_info": False,
                               "error_on_fail": False},
             "print_header": False, "print_iteration": False, "print_status": False,
             "print_time": False, "error_on_fail": False, "show_eval_warnings": False,
             "max_iter": int(s.max_iter),
             "tol_pr": 1e-8, "tol_du": 1e-8}
        if spec.hessian == "lbfgs":
            o["hessian_approximation"] = "limited-memory"
        elif spec.hessian == "exact":
            o["convexify_strategy"] = "regularize"
        elif spec.hessian == "gn":
            o["hess_lag"] = extras["gn_hess_lag"]({})
        return o

    def prepare(self, nlp: NLP) -> tuple[Any, dict]:
        key, builder, args = nlp.casadi()
        return self.build(key, builder), args

    def build(self, key: Any, builder: Callable[[], tuple]) -> tuple[Any, Any]:
        """The solver of one structure (built on first use, then cached under ``key``)."""
        entry = self.cache.get(key)
        if entry is None:
            t0 = time.perf_counter()
            nlp_dict, extras = builder()
            extras = {**extras, "size": (nlp_dict["x"].numel(), nlp_dict["g"].numel())}
            opts = self._options(extras)
            deadline = None
            # (the tuned closed loop has no time limit: no Python iteration callback either)
            if self.spec.family == "sqpmethod" and not (self.spec.tuned and
                                                         math.isinf(self.settings.time_limit)):
                deadline = _deadline_callback(nlp_dict["x"].numel(), nlp_dict["g"].numel(),
                                              nlp_dict["p"].numel() if "p" in nlp_dict else 0)
                opts["iteration_callback"] = deadline
            entry = (self.ca.nlpsol("bench", self.spec.family, nlp_dict, opts), deadline)
            self.t_build += time.perf_counter() - t0
            self.cache[key] = entry
        return entry

    def _solve(self, nlp: NLP, meter: _Meter, prepared: Any) -> Outcome:
        (solver, deadline), args = prepared
        call = {k: args[k] for k in ("x0", "p", "lbx", "ubx", "lbg", "ubg")}
        if deadline is not None:
            deadline.deadline = time.perf_counter() + self.settings.time_limit
        if self.spec.warm and self.prev is not None:
            shapes = (call["lbg"].shape, call["x0"].shape)
            if self.prev[0] == shapes:
                call["lam_x0"], call["lam_g0"] = self.prev[1], self.prev[2]
            elif self.spec.tuned and self.prev[0][1] == shapes[1]:  # other rows: lam_x only
                call["lam_x0"] = self.prev[1]
        r = solver(**call)
        st = solver.stats()
        x = r["x"].full().ravel()
        ok = bool(st.get("success", False))
        self.prev = ((call["lbg"].shape, call["x0"].shape), r["lam_x"].full().ravel(),
                     r["lam_g"].full().ravel()) if ok else None
        names = _IPOPT_COUNTS if self.spec.family == "ipopt" else _SQPMETHOD_COUNTS
        counts = {k: int(st.get(v, 0)) for k, v in names.items()}
        t_eval = float(sum(v for k, v in st.items() if k.startswith("t_wall_nlp_")))
        t_qp = float(st["t_wall_QP"]) if "t_wall_QP" in st else None
        nqp = int(st["n_call_QP"]) if "n_call_QP" in st else None
        return Outcome(x=x, status=str(st.get("return_status", "")), solver_success=ok,
                       nit=int(st.get("iter_count", 0)), nqp=nqp, t_qp=t_qp, t_eval=t_eval,
                       counts=counts)


def _deadline_callback(nx: int, ng: int, np_: int) -> Any:
    """A CasADi ``iteration_callback`` that stops a solve at ``cb.deadline`` (perf_counter
    seconds): sqpmethod has no time-limit option of its own."""
    import casadi as ca

    class Deadline(ca.Callback):
        def __init__(self) -> None:
            ca.Callback.__init__(self)
            self.deadline = math.inf
            self.construct("bench_deadline", {})

        def get_n_in(self) -> int:
            return ca.nlpsol_n_out()

        def get_n_out(self) -> int:
            return 1

        def get_name_in(self, i: int) -> str:
            return ca.nlpsol_out(i)

        def get_name_out(self, i: int) -> str:
            return "ret"

        def get_sparsity_in(self, i: int) -> Any:
            name = ca.nlpsol_out(i)
            size = {"f": 1, "x": nx, "lam_x": nx, "g": ng, "lam_g": ng, "lam_p": np_}.get(name)
            return ca.Sparsity.dense(size) if size is not None else ca.Sparsity(0, 0)

        def eval(self, arg: Any) -> list:
            return [1 if time.perf_counter() > self.deadline else 0]

    return Deadline()


_RUNNERS = {"sqpkit": SqpkitRunner, "slsqp": SlsqpRunner, "trust-constr": TrustConstrRunner,
            "ipopt": CasadiRunner, "sqpmethod": CasadiRunner}


def make_runner(spec: SolverSpec, settings: Settings) -> Runner:
    """A fresh runner for ``spec``."""
    return _RUNNERS[spec.family](spec, settings)


# ---------------------------------------------------------------------- one measured solve
def _finite(v: float) -> Optional[float]:
    return float(v) if v is not None and math.isfinite(v) else None


def measure(runner: Runner, nlp: NLP) -> dict[str, Any]:
    """Solve ``nlp`` once with ``runner`` and return the record (timings in seconds)."""
    spec = runner.spec
    t0: Optional[float] = None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            prepared = runner.prepare(nlp)
            t0 = time.perf_counter()
            with np.errstate(all="ignore"):
                out, meter = runner.solve(nlp, prepared)
        error = None
    except Exception as exc:  # a crash is a failed run, recorded with its message
        t0 = time.perf_counter() if t0 is None else t0
        out = Outcome(x=np.full(nlp.n, np.nan), status="EXCEPTION", solver_success=False,
                      message=f"{type(exc).__name__}: {exc}"[:300])
        meter = _Meter()
        runner.reset()
        error = out.message
    t_total = time.perf_counter() - t0
    x = out.x
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        with np.errstate(all="ignore"):
            if x.shape == (nlp.n,) and np.all(np.isfinite(x)):
                try:
                    f = float(nlp.fun(x))
                except Exception:
                    f = float("nan")
                viol = violation(nlp, x)
                kkt = kkt_residual(nlp, x)
            else:
                f, viol, kkt = float("nan"), float("inf"), float("inf")
    rel = relative_error(f, nlp.f_star)
    rel_local = min([rel] + [relative_error(f, v) for v in nlp.f_local])
    counts = out.counts if out.counts is not None else {
        k: int(meter.counts.get(k, 0)) for k in ("nfev", "ngev", "ncev", "njev", "nhev")}
    t_eval = out.t_eval if out.t_eval is not None else meter.time
    return {
        "solver": spec.name, "family": spec.family, "qp": spec.qp, "gradient": spec.gradient,
        "hessian": spec.hessian, "warm": spec.warm,
        "n": nlp.n, "m": nlp.m,
        "status": out.status, "solver_success": bool(out.solver_success),
        "success": is_success(rel, viol), "success_local": is_success(rel_local, viol),
        "f": _finite(f), "f_star": _finite(nlp.f_star), "rel_err": _finite(rel),
        "viol": _finite(viol), "kkt": _finite(kkt),
        "nit": int(out.nit), **counts, "nqp": out.nqp, "qp_other": out.qp_other,
        "error": error,
        "t_total": t_total, "t_eval": float(t_eval), "t_qp": out.t_qp,
    }
