"""The registry of QP backends: name -> factory, filled only with what is installed.

Adding a backend family: write one module with a :class:`~sqpkit.qp.base.QPBackend` subclass and
add one line to :func:`_discover`.
"""

from __future__ import annotations

import difflib
import importlib.util
from typing import Any, Callable

import numpy as np

from ..exceptions import BackendNotFoundError, InvalidOptionError
from .base import QPBackend, QPData

__all__ = ["available_backends", "make_backend", "check_options", "sparse_backends",
           "DEFAULT_BACKEND", "DEFAULT_SPARSE_BACKEND", "FALLBACK_ORDER", "SPARSE_FALLBACK_ORDER"]

#: Default QP backend, chosen by measurement on the test catalogue and the DMPC problems
#: (see README, "Choosing a QP backend").
DEFAULT_BACKEND = "daqp"
#: Backends tried, in order, when the chosen one fails or returns an answer that fails the check:
#: by measured robustness, then speed, on the 87 feasible catalogue problems (README's backend
#: table, bench/results/backends.txt: daqp 86 solved in 0.26 s, piqp 86 in 0.37 s, quadprog 85
#: in 0.44 s, clarabel 82 in 1.43 s, osqp 79 in 1.56 s, proxqp 81 in 10.75 s: the slowest per
#: call, so last).
FALLBACK_ORDER = ("daqp", "piqp", "quadprog", "clarabel", "osqp", "proxqp")

#: The sparse path's default backend and fallbacks (sparse-matrix solvers; ours, measured on
#: the COPS set of sqpkit.testing: bench/results/large.md). PIQP first when installed
#: (``sqpkit[piqp]``; its sparse solver kept and updated while the QPs' pattern stays,
#: :mod:`sqpkit.qp.piqp_`): on the COPS problems sqpkit solves (chain, robot, steering,
#: torsion, bearing, minsurf at n = 100-10 000) it took the same or fewer SQP iterations than
#: Clarabel and 1.3-2x less time per solve; else Clarabel, a core dependency. ProxQP last:
#: where Clarabel and PIQP fail, one ProxQP call took 2-15 s at n = 1 152-1 810 (COPS catmix,
#: robot arm), OSQP (time-limited) 0.03-0.1 s. (Equality-only QPs go to one KKT factorisation
#: first: :mod:`sqpkit.qp.kkt_`.)
DEFAULT_SPARSE_BACKEND = "piqp" if importlib.util.find_spec("piqp") is not None else "clarabel"
SPARSE_FALLBACK_ORDER = ("piqp", "clarabel", "osqp", "proxqp")

_FACTORIES: dict[str, Callable[..., QPBackend]] = {}


def sparse_backends() -> list[str]:
    """Names of the installed QP backends that take sparse matrices (the sparse path's)."""
    import qpsolvers

    return sorted(set(available_backends()) & set(qpsolvers.sparse_solvers))


def _discover() -> None:
    from . import qpsolvers_

    for name in qpsolvers_.available():
        _FACTORIES[name] = lambda options=None, _n=name: qpsolvers_.QpsolversBackend(_n, options)
    if "piqp" in _FACTORIES:  # sparse QPs directly, with structure reuse (dense ones unchanged)
        from . import piqp_

        _FACTORIES["piqp"] = piqp_.PiqpBackend
    if "osqp" in _FACTORIES:  # likewise (osqp.OSQP's update)
        from . import osqp_

        _FACTORIES["osqp"] = osqp_.OsqpBackend
    if "proxqp" in _FACTORIES:  # likewise (proxqp.sparse.QP's update)
        from . import proxqp_

        _FACTORIES["proxqp"] = proxqp_.ProxqpBackend
    try:
        from . import daqp_

        _FACTORIES["daqp"] = daqp_.DaqpBackend  # direct, persistent call (fast path)
    except ImportError:
        pass


def available_backends() -> list[str]:
    """Names of the QP backends installed here, sorted."""
    if not _FACTORIES:
        _discover()
    return sorted(_FACTORIES)


def _trial_qp() -> QPData:
    """min 1/2 (x0^2 + x1^2) - x0 s.t. x0 + x1 <= 1, 0 <= x <= 2: a QP every backend solves."""
    return QPData(np.eye(2), np.array([-1.0, 0.0]), np.ones((1, 2)), np.array([-np.inf]),
                  np.array([1.0]), np.zeros(2), np.full(2, 2.0))


def check_options(backend: QPBackend, options: dict[str, Any]) -> None:
    """Check ``qp_options`` against the backend's settings before any solve.

    Unknown names raise (with a "did you mean" and the list of settings); then one trial solve of
    a tiny QP with the options catches values the backend rejects (an exception inside it),
    so a bad option can never turn into a silent fallback to another backend.
    """
    if not isinstance(options, dict):
        raise InvalidOptionError(
            f"qp_options must be a dict of {backend.name}'s settings; got "
            f"{type(options).__name__}.")
    valid = backend.option_names()
    if valid is not None:
        for key in options:
            if key not in valid:
                close = difflib.get_close_matches(str(key), valid, n=1, cutoff=0.6)
                hint = f" Did you mean {close[0]!r}?" if close else ""
                raise InvalidOptionError(
                    f"qp_options: {key!r} is not a setting of the {backend.name!r} QP backend."
                    f"{hint} Its settings: {', '.join(sorted(valid)) or '(none)'}.")
    ans = backend.solve(_trial_qp())
    if not ans.found and "error" in ans.extras:
        raise InvalidOptionError(
            f"qp_options={options!r} are rejected by the {backend.name!r} QP backend: "
            f"{ans.extras['error']}")


def make_backend(name: Any, options: dict[str, Any] | None = None,
                 argument: str = "qp_solver") -> QPBackend:
    """Instantiate the backend called ``name`` with backend ``options`` (checked, see
    :func:`check_options`).

    Parameters
    ----------
    name : str or QPBackend
    options : dict, optional
        Settings of that backend (``qp_options``).
    argument : str
        The option that named the backend, for error messages (``'qp_solver'`` or
        ``'qp_fallback'``).

    Raises
    ------
    BackendNotFoundError
        If ``name`` is not installed; the message lists the installed backends.
    InvalidOptionError
        If ``options`` holds a name that is not a setting of the backend, or a value it rejects.
    """
    if isinstance(name, QPBackend):
        if options:
            raise InvalidOptionError(
                f"qp_options cannot be applied to the QPBackend instance {name!r} given as "
                f"{argument}; pass the settings to its constructor instead.")
        return name
    names = available_backends()
    if not isinstance(name, str) or name not in _FACTORIES:
        raise BackendNotFoundError(
            name,
            names,
            "Install more with `pip install sqpkit[all]` or `pip install sqpkit[<name>]` "
            "(extras: quadprog, piqp, highs, qpalm, cvxopt, scs, ecos).",
            argument=argument,
        )
    backend = _FACTORIES[name](options)
    if options:
        check_options(backend, options)
    return backend
