"""``sqpkit.minimize``: scipy.optimize.minimize's signature, methods' option names, constraints.

A call written for ``scipy.optimize.minimize(..., method='SLSQP')`` or ``method='trust-constr'``
runs when only the function's module changes: the positional order is scipy's
(``fun, x0, args, method, jac, hess, hessp, bounds, constraints, tol, callback, options``), and
each method's option names are translated to sqpkit's options by the tables below
(:data:`SLSQP_OPTIONS`, :data:`TRUST_CONSTR_OPTIONS`). Every translation is stated next to the
name; where sqpkit has no exact equivalent a :class:`ScipyOptionWarning` says what it does instead.
No scipy name is accepted with another meaning than scipy gives it. The remaining differences
are listed in docs/switching-from-scipy.md.
"""

from __future__ import annotations

import difflib
import re
import warnings
from dataclasses import dataclass
from typing import Any, Callable

import numpy as np

from .exceptions import ProblemDefinitionError
from .hessian import HessianApproximation
from .problem import Problem
from .result import SQPResult
from .solver import SQP, InvalidOptionError, SQPOptions

__all__ = [
    "minimize",
    "ScipyOptionWarning",
    "SLSQP_OPTIONS",
    "TRUST_CONSTR_OPTIONS",
    "METHODS",
    "solve_options",
    "as_hessian_spec",
]



class ScipyOptionWarning(UserWarning):
    """A scipy option was translated to an sqpkit option that is close to, but not exactly, the
    same test (the message says what sqpkit does instead), or has no effect in sqpkit."""


#: ``method`` values: None and 'sqp' take sqpkit's own option names; 'slsqp' and 'trust-constr'
#: (any case) take that scipy method's option names, translated below.
METHODS = (None, "sqp", "slsqp", "trust-constr")

#: scipy methods that are not SQP: asking for them from sqpkit is an error.
OTHER_SCIPY_METHODS = (
    "nelder-mead", "powell", "cg", "bfgs", "newton-cg", "l-bfgs-b", "tnc", "cobyla", "cobyqa",
    "dogleg", "trust-ncg", "trust-exact", "trust-krylov",
)


@dataclass(frozen=True)
class OptionMap:
    """How one scipy option becomes sqpkit options.

    ``target`` is the sqpkit option it sets (None: handled by :func:`minimize` itself, or no
    effect); ``exact`` is False when sqpkit's test differs, and ``note`` then says how (it is the
    text of the warning).
    """

    target: str | None
    exact: bool
    doc: str
    note: str = ""


#: SLSQP's options (scipy.optimize.minimize(method='SLSQP')) and what each does here.
SLSQP_OPTIONS: dict[str, OptionMap] = {
    "maxiter": OptionMap("max_iter", True, "iteration limit (SLSQP's default 100, sqpkit's "
                                           "200; 10000 on its limited-memory path)."),
    "ftol": OptionMap(
        "tol", False,
        "SLSQP's accuracy goal: sqpkit's KKT tolerance `tol` (and `constraint_tol` when tighter "
        "than sqpkit's default 1e-8).",
        "SLSQP's `ftol` is mapped to sqpkit's scaled KKT tolerance `tol` (stationarity and "
        "complementarity relative to max(1, ||grad f||); `constraint_tol` = min(ftol, 1e-8)); "
        "sqpkit does not stop on a small change of f, so success means a checked KKT point. "
        "sqpkit's own stall test is the option `stall_ftol`.",
    ),
    "eps": OptionMap(
        "finite_diff_rel_step", False,
        "finite-difference step: sqpkit's relative step `finite_diff_rel_step`.",
        "SLSQP's `eps` is an absolute step; sqpkit's `finite_diff_rel_step` uses "
        "eps * max(1, |x_j|) (the same step where |x_j| <= 1), only for finite-difference "
        "derivatives.",
    ),
    "disp": OptionMap(None, True, "print the final message (with iprint >= 2 also the iteration "
                      "table), as SLSQP; False: silent whatever iprint says."),
    "iprint": OptionMap(None, True, "with disp=True: 1 prints the final message, >= 2 also one "
                        "line per iteration (sqpkit's `verbose`); <= 0 silent."),
    "finite_diff_rel_step": OptionMap("finite_diff_rel_step", True,
                                      "relative finite-difference step (the same rule)."),
    "workers": OptionMap(None, False, "parallel finite differences.",
                         "`workers` has no effect: sqpkit evaluates finite differences serially."),
}

#: trust-constr's options (scipy.optimize.minimize(method='trust-constr')) and what each does.
TRUST_CONSTR_OPTIONS: dict[str, OptionMap] = {
    "maxiter": OptionMap("max_iter", True, "iteration limit (trust-constr's default 1000)."),
    "gtol": OptionMap(
        "tol", False,
        "Lagrangian gradient and constraint violation tolerance: sqpkit's `tol` and "
        "`constraint_tol`.",
        "trust-constr's `gtol` is mapped to sqpkit's `tol` and `constraint_tol`, which sqpkit "
        "applies scaled (stationarity relative to max(1, ||grad f||), violation relative to "
        "max(1, |bound|)) together with a complementarity test.",
    ),
    "xtol": OptionMap(
        "xtol", False,
        "step tolerance: sqpkit's `xtol`.",
        "trust-constr's `xtol` bounds the trust radius; sqpkit has no trust region and uses it "
        "as its step test ||d||_inf <= xtol (1 + ||x||_inf), after which the KKT test decides "
        "success.",
    ),
    "barrier_tol": OptionMap(None, False, "interior-point barrier threshold.",
                             "`barrier_tol` has no effect: sqpkit is an active-set SQP method "
                             "(no barrier parameter); `tol` covers complementarity."),
    "sparse_jacobian": OptionMap(None, False, "sparse Jacobian format.",
                                 "`sparse_jacobian` has no effect: sqpkit converts Jacobians to "
                                 "dense arrays."),
    "initial_tr_radius": OptionMap(None, False, "initial trust radius.",
                                   "`initial_tr_radius` has no effect: sqpkit globalises with a "
                                   "line search, not a trust region."),
    "initial_constr_penalty": OptionMap(
        "penalty", False, "initial merit penalty: sqpkit's `penalty`.",
        "`initial_constr_penalty` sets the initial penalty of sqpkit's l1 merit function "
        "(trust-constr's merit function is not the l1 one).",
    ),
    "initial_barrier_parameter": OptionMap(None, False, "initial barrier parameter.",
                                           "`initial_barrier_parameter` has no effect: sqpkit "
                                           "has no barrier."),
    "initial_barrier_tolerance": OptionMap(None, False, "initial barrier tolerance.",
                                           "`initial_barrier_tolerance` has no effect: sqpkit "
                                           "has no barrier."),
    "factorization_method": OptionMap(None, False, "projection factorisation.",
                                      "`factorization_method` has no effect: sqpkit's QP "
                                      "backend solves the subproblem."),
    "verbose": OptionMap(None, True, "0 silent, 1 the final message, 2 and 3 also one line per "
                         "iteration (sqpkit's `verbose`; 3 prints what 2 prints)."),
    "disp": OptionMap(None, True, "True with verbose=0 means verbose=1, as in scipy."),
    "finite_diff_rel_step": OptionMap("finite_diff_rel_step", True,
                                      "relative finite-difference step (the same rule)."),
    "workers": OptionMap(None, False, "parallel finite differences.",
                         "`workers` has no effect: sqpkit evaluates finite differences serially."),
}

_DIALECTS = {"slsqp": SLSQP_OPTIONS, "trust-constr": TRUST_CONSTR_OPTIONS}

#: sqpkit option names in result messages, and the scipy name the caller used for them.
_MESSAGE_NAMES = {
    "slsqp": {"max_iter": "maxiter", "tol": "ftol"},
    "trust-constr": {"max_iter": "maxiter", "tol": "gtol"},
}


def _in_callers_names(message: str, method: str | None) -> str:
    """``message`` with the backticked sqpkit option names the caller knows by ``method``'s
    names (`max_iter` -> `maxiter` for SLSQP, ...)."""
    names = _MESSAGE_NAMES.get(method or "")
    if not names:
        return message
    return re.sub(r"`([a-z_]+)`", lambda mo: f"`{names.get(mo.group(1), mo.group(1))}`", message)


def _suggest(name: str, valid: list[str]) -> str:
    close = difflib.get_close_matches(name, valid, n=1, cutoff=0.6)
    return f" Did you mean {close[0]!r}?" if close else ""


def _method_key(method: Any) -> str | None:
    if method is None:
        return None
    if not isinstance(method, str):
        raise InvalidOptionError(
            f"method={method!r}: sqpkit.minimize takes a method name (None, 'SLSQP', "
            "'trust-constr' or 'sqp'); a custom callable method is scipy's, not sqpkit's."
        )
    key = method.lower()
    if key in METHODS:
        return None if key == "sqp" else key
    if key in OTHER_SCIPY_METHODS:
        raise InvalidOptionError(
            f"method={method!r} makes no sense here: sqpkit.minimize always runs its SQP method. "
            "Give method='SLSQP' or 'trust-constr' (their option names are translated), 'sqp' or "
            f"None (sqpkit's option names); for {method!r} itself use scipy.optimize.minimize."
        )
    raise InvalidOptionError(
        f"method={method!r} is unknown; give None, 'sqp', 'SLSQP' or 'trust-constr'."
        + _suggest(key, ["sqp", "slsqp", "trust-constr", *OTHER_SCIPY_METHODS])
    )


def _is_int(v: Any) -> bool:
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool)


def translate_options(method: str | None, options: dict[str, Any] | None,
                      tol: float | None) -> tuple[dict[str, Any], int]:
    """sqpkit options from ``minimize``'s ``options`` and ``tol`` for ``method``.

    Returns the sqpkit options and the print level of the final message (0: none, 1: the
    final message; the iteration table is the ``verbose`` option).

    Raises
    ------
    InvalidOptionError
        On an unknown name (with a "did you mean"), or a scipy name and the sqpkit option it
        maps to given together.
    """
    if options is not None and not isinstance(options, dict):
        raise InvalidOptionError(
            f"options must be a dict of option names to values; got {type(options).__name__}.")
    opts = dict(options or {})
    sqp_names = SQPOptions.names()
    if method is None and "ftol" in opts and "ftol" not in sqp_names:
        raise InvalidOptionError(
            "unknown option 'ftol': it is SLSQP's name (give method='SLSQP' to have it "
            "translated); sqpkit's own stall test is 'stall_ftol'.")
    out: dict[str, Any] = {}
    if method is None:
        for name in opts:
            if name not in sqp_names:
                hint = _suggest(name, sqp_names)
                owner = [m for m, table in (("SLSQP", SLSQP_OPTIONS),
                                            ("trust-constr", TRUST_CONSTR_OPTIONS))
                         if name in table]
                if owner:
                    hint += (f" ({name!r} is an option of method={owner[0]!r}; give that method "
                             "to have it translated.)")
                raise InvalidOptionError(
                    f"unknown option {name!r}.{hint} Valid options: {', '.join(sqp_names)}.")
        out.update(opts)
        if tol is not None:
            out.setdefault("tol", tol)
            out.setdefault("constraint_tol", min(tol, SQPOptions.constraint_tol))
        return out, 0

    table = _DIALECTS[method]
    mname = "SLSQP" if method == "slsqp" else "trust-constr"
    passthrough = [n for n in sqp_names if n not in table]  # sqpkit names that scipy lacks
    for name in opts:
        if name not in table and name not in passthrough:
            raise InvalidOptionError(
                f"unknown option {name!r} for method={mname!r}."
                + _suggest(name, list(table) + passthrough)
                + f" {mname}'s options: {', '.join(table)}; sqpkit's own: "
                + ", ".join(passthrough) + "."
            )
    sq = {k: v for k, v in opts.items() if k not in table}
    sc = {k: v for k, v in opts.items() if k in table}
    for name in sc:
        spec = table[name]
        if spec.target is not None and spec.target in sq:
            raise InvalidOptionError(
                f"options {name!r} ({mname}) and {spec.target!r} (sqpkit) set the same thing; "
                "give one of them.")
        if not spec.exact:
            warnings.warn(spec.note, ScipyOptionWarning, stacklevel=3)
    out.update(sq)
    final = (_from_slsqp if method == "slsqp" else _from_trust_constr)(sc, tol, out)
    return out, final


def _from_slsqp(sc: dict[str, Any], tol: float | None, out: dict[str, Any]) -> int:
    """SLSQP's options ``sc`` into sqpkit's ``out``; returns the final message's print level."""
    final = 0
    if "maxiter" in sc:
        out["max_iter"] = sc["maxiter"]
    ftol = sc.get("ftol", tol)  # scipy: tol sets ftol
    if ftol is not None:
        out["tol"] = ftol
        if _positive(ftol):
            out.setdefault("constraint_tol", min(ftol, SQPOptions.constraint_tol))
    if "eps" in sc and "finite_diff_rel_step" in sc:
        raise InvalidOptionError(
            "options 'eps' and 'finite_diff_rel_step' both set sqpkit's finite-difference "
            "step; give one of them.")
    for name in ("eps", "finite_diff_rel_step"):
        if name in sc:
            out["finite_diff_rel_step"] = sc[name]
    disp = sc.get("disp", False)
    iprint = sc.get("iprint", 1)
    if not _is_int(iprint):
        raise InvalidOptionError(f"option iprint={iprint!r} must be an integer.")
    if disp:
        final = 1 if iprint >= 1 else 0
        if iprint >= 2:
            out.setdefault("verbose", True)
    return final


def _from_trust_constr(sc: dict[str, Any], tol: float | None, out: dict[str, Any]) -> int:
    """trust-constr's options ``sc`` into sqpkit's ``out``; returns the final message's print
    level."""
    if "maxiter" in sc:
        out["max_iter"] = sc["maxiter"]
    gtol = sc.get("gtol", tol)  # scipy: tol sets gtol (and xtol, barrier_tol: see docs)
    if gtol is not None:
        out["tol"] = gtol
        out.setdefault("constraint_tol", gtol)
    if "xtol" in sc:
        out["xtol"] = sc["xtol"]
    if "initial_constr_penalty" in sc:
        out["penalty"] = sc["initial_constr_penalty"]
    if "finite_diff_rel_step" in sc:
        out["finite_diff_rel_step"] = sc["finite_diff_rel_step"]
    verbose = sc.get("verbose", 0)
    if not _is_int(verbose):
        raise InvalidOptionError(f"option verbose={verbose!r} must be an integer 0-3.")
    if sc.get("disp", False) and verbose == 0:
        verbose = 1
    final = 1 if verbose >= 1 else 0
    if verbose >= 2:
        out.setdefault("verbose", True)
    return final


def _positive(v: Any) -> bool:
    try:
        return bool(v > 0)
    except TypeError:
        return False


def solve_options(options: dict[str, Any] | None, tol: float | None) -> dict[str, Any]:
    """Merge ``minimize``'s ``tol`` into its ``options`` (sqpkit's names, ``method=None``): it
    sets ``tol``, and ``constraint_tol`` when tighter than the default, unless the options set
    them."""
    return translate_options(None, options, tol)[0]


def as_hessian_spec(hess: Any) -> tuple[Any, Callable[..., Any] | None]:
    """Split ``minimize``'s ``hess`` into (SQP's hessian spec, Problem's objective Hessian)."""
    if callable(hess) and not isinstance(hess, HessianApproximation):
        return "exact", hess
    if hess is None:
        return "bfgs", None
    if isinstance(hess, str) and hess.lower() in ("bfgs", "sr1"):
        return hess.lower(), None
    if isinstance(hess, HessianApproximation):
        return hess, None
    from scipy.optimize import BFGS as ScipyBFGS
    from scipy.optimize import SR1 as ScipySR1

    if isinstance(hess, ScipyBFGS):
        return "bfgs", None
    if isinstance(hess, ScipySR1):
        return "sr1", None
    if isinstance(hess, str) and hess in ("2-point", "3-point", "cs"):
        raise InvalidOptionError(
            f"hess={hess!r}: sqpkit has no finite-difference Hessians; give hess=None (damped "
            "BFGS, the default), scipy.optimize.BFGS() / SR1(), 'bfgs', 'sr1', or a callable "
            "Hessian of the objective.")
    raise InvalidOptionError(
        f"hess={hess!r} is not understood; give a callable Hessian of the objective, "
        "'bfgs', 'sr1', scipy.optimize.BFGS() / SR1(), or an instance of sqpkit.BFGS / "
        "sqpkit.SR1."
    )


def _hess_from_hessp(hessp: Callable[..., Any], n: int) -> Callable[..., Any]:
    """The objective Hessian assembled from ``n`` Hessian-vector products ``hessp(x, e_j)``."""
    if not callable(hessp):
        raise InvalidOptionError(
            f"hessp={hessp!r} must be a callable hessp(x, p, *args) -> (n,) or None.")
    eye = np.eye(n)

    def hess(x: np.ndarray, *args: Any) -> np.ndarray:
        cols = []
        for j in range(n):
            v = hessp(x, eye[j], *args)
            try:
                col = np.asarray(v, dtype=float).reshape(n)
            except (TypeError, ValueError):
                raise ProblemDefinitionError(
                    f"hessp returned {type(v).__name__} {np.shape(v)}; it must return the "
                    f"product, a real array of shape ({n},).") from None
            cols.append(col)
        H = np.column_stack(cols)
        return 0.5 * (H + H.T)

    return hess


def _constraint_hessian_gaps(problem: Problem) -> list[str]:
    return [b.name for b in problem.blocks if b.hess is None and b.linear is None]


def minimize(
    fun: Callable[..., Any],
    x0: Any,
    args: tuple = (),
    method: str | None = None,
    jac: Any = None,
    hess: Any = None,
    hessp: Callable[..., Any] | None = None,
    bounds: Any = None,
    constraints: Any = (),
    tol: float | None = None,
    callback: Callable[..., Any] | None = None,
    options: dict[str, Any] | None = None,
    *,
    qp_solver: Any = None,
) -> SQPResult:
    """Minimise ``fun`` by SQP, with scipy.optimize.minimize's signature.

    Parameters
    ----------
    fun : callable
        ``fun(x, *args) -> float`` (or ``(float, grad)`` when ``jac=True``).
    x0 : array_like, shape (n,)
        Starting point (moved inside the bounds, with a warning, if outside).
    args : tuple
        Extra arguments of ``fun``, ``jac``, ``hess`` and ``hessp``.
    method : None, 'sqp', 'SLSQP' or 'trust-constr'
        Always sqpkit's SQP; the name selects the option names ``options`` uses: sqpkit's own
        (None, 'sqp') or that scipy method's, translated (:data:`SLSQP_OPTIONS`,
        :data:`TRUST_CONSTR_OPTIONS`). scipy's other methods raise :class:`InvalidOptionError`.
    jac : callable, True, False, '2-point', '3-point' or None
        Gradient; None or False mean '2-point' forward differences (kept inside the bounds).
    hess : callable, 'bfgs', 'sr1', scipy's BFGS()/SR1(), sqpkit.BFGS/SR1 instance, or None
        A callable is the exact Hessian of the objective; the constraints' curvature then comes
        from each nonlinear constraint's ``hess(x, v)``. When a nonlinear constraint has none
        (scipy's default ``hess=BFGS()``), the whole Lagrangian Hessian is approximated by
        damped BFGS instead, with a :class:`ScipyOptionWarning` (sqpkit needs one Hessian of
        the Lagrangian, not pieces).
    hessp : callable, optional
        ``hessp(x, p, *args)``, the objective Hessian times ``p``; used (when ``hess`` is None)
        to assemble the Hessian from ``n`` products per iteration.
    bounds : scipy.optimize.Bounds or sequence of (lo, hi)
    constraints : dict, LinearConstraint, NonlinearConstraint, or a list or tuple of them
    tol : float, optional
        As in scipy: for 'SLSQP' it is ``ftol``, for 'trust-constr' ``gtol``; otherwise it sets
        ``tol`` (and ``constraint_tol`` if tighter than its default).
    callback : callable, optional
        ``callback(intermediate_result)`` or ``callback(xk)``; StopIteration ends the run.
    options : dict, optional
        Option names of ``method`` (see above); unknown names raise
        :class:`InvalidOptionError` with a "did you mean".
    qp_solver : str or QPBackend, optional (keyword only)
        QP backend (default ``'daqp'``); see :func:`sqpkit.available_backends`.

    Returns
    -------
    SQPResult
        ``success`` only when the scaled KKT test passed; see :class:`SQPResult`.

    Examples
    --------
    >>> import sqpkit
    >>> res = sqpkit.minimize(lambda x: (x[0] - 1) ** 2 + (x[1] - 2.5) ** 2, [2, 0],
    ...     constraints=[{"type": "ineq", "fun": lambda x: x[0] - 2 * x[1] + 2}],
    ...     bounds=[(0, None), (0, None)])
    >>> bool(res.success), np.round(res.x, 4).tolist()
    (True, [1.4, 1.7])
    """
    mkey = _method_key(method)
    if tol is not None and not _positive(tol):
        raise InvalidOptionError(f"tol={tol!r} must be a positive number or None.")
    opts, final = translate_options(mkey, options, tol)
    hessian, obj_hess = as_hessian_spec(hess)
    x0_arr = _x0_array(x0)
    n = int(x0_arr.size)
    if obj_hess is None and hessp is not None and hess is None:
        obj_hess, hessian = _hess_from_hessp(hessp, n), "exact"
    if not isinstance(args, tuple):
        args = (args,)
    problem = Problem(fun, n, jac=False if jac is False else jac, hess=obj_hess, bounds=bounds,
                      constraints=constraints, args=args)
    if hessian == "exact":
        hessian = _whole_lagrangian_or_bfgs(problem, "hess" if hess is not None else "hessp")
    solver = _solver(qp_solver, hessian, opts, mkey, method, options)
    res = solver.solve(problem, x0_arr, callback=callback)
    res.message = _in_callers_names(res.message, mkey)
    if final:
        _print_final(res, bool(opts.get("verbose")))
    return res


def _x0_array(x0: Any) -> np.ndarray:
    try:
        x0_arr = np.asarray(x0, dtype=float)
    except (TypeError, ValueError):
        raise ProblemDefinitionError(f"x0 must be a 1-D array of floats; got {x0!r}.") from None
    if x0_arr.ndim > 1 or x0_arr.size == 0:
        raise ProblemDefinitionError(
            f"x0 must be a non-empty 1-D array; got shape {x0_arr.shape}.")
    return x0_arr


def _whole_lagrangian_or_bfgs(problem: Problem, given: str) -> str:
    """'exact' when every nonlinear constraint has a Hessian; else 'bfgs', with the warning."""
    gaps = _constraint_hessian_gaps(problem)
    if not gaps:
        return "exact"
    warnings.warn(
        f"{given} is the objective's Hessian, but {', '.join(gaps)} give(s) no Hessian "
        "callable (scipy's default for a NonlinearConstraint is hess=BFGS(); a dict "
        "constraint has none): sqpkit needs the Hessian of the whole Lagrangian, so it "
        f"approximates all of it by damped BFGS and does not use {given}. Give each "
        "nonlinear constraint hess(x, v) to use exact Hessians.",
        ScipyOptionWarning, stacklevel=3)
    return "bfgs"


def _solver(qp_solver: Any, hessian: Any, opts: dict[str, Any], mkey: str | None,
            method: str | None, options: dict[str, Any] | None) -> SQP:
    """The SQP solver; a bad translated option's error names the scipy option it came from."""
    try:
        return SQP(qp_solver=qp_solver, hessian=hessian, **opts)
    except InvalidOptionError as err:
        if mkey is None:
            raise
        table = _DIALECTS[mkey]
        mapped = [f"{k!r} -> {table[k].target!r}" for k in (options or {})
                  if k in table and table[k].target is not None]
        if not mapped:
            raise
        raise InvalidOptionError(
            f"{err} (translated from method={method!r}'s options: {', '.join(mapped)})"
        ) from None


def _print_final(res: SQPResult, verbose: bool) -> None:
    """scipy's ``disp`` summary."""
    if not verbose:  # (the iteration table ends with the same line)
        print(f"{res.status.name}: {res.message}")
    print(f"    f = {res.fun:.10g}, nit = {res.nit}, nfev = {res.nfev}, njev = {res.njev}, "
          f"maxcv = {res.maxcv:.3g}")
