"""The options of an SQP solve: every tolerance and budget of ours, validated on construction.

Algorithmic constants that are not meant to be tuned per problem live next to the phase that
uses them (``merit.py``, ``linesearch.py``, ``hessian.py``, ``qp/step.py``, ``termination.py``),
each named and cited.
"""

from __future__ import annotations

import difflib
import numbers
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from .exceptions import InvalidOptionError

__all__ = ["SQPOptions", "InvalidOptionError", "INFINITE_BOUND", "DEFAULT_MAX_ITER",
           "DEFAULT_STALL_ITER"]

#: Bounds of at least this magnitude are infinite (IPOPT's ``nlp_lower_bound_inf`` /
#: ``nlp_upper_bound_inf`` default, -1e19 / 1e19): such values are "no bound" in the data of
#: many modelling tools, and a finite 1e50 handed to a QP backend wrecks its scaling.
INFINITE_BOUND = 1e19
#: ``sparse='auto'`` takes the sparse path from this many variables (ours: below it the dense
#: path's per-iteration cost is well under a millisecond).
SPARSE_AUTO_MIN_N = 500

#: Options renamed since an earlier release: old name -> new name.
RENAMED = {"ftol": "stall_ftol"}
#: The iteration budget of ``max_iter=None`` on the dense and sparse paths.
DEFAULT_MAX_ITER = 200
#: ``stall_iter=None`` on the dense and sparse paths.
DEFAULT_STALL_ITER = 3


def _is_real(v: Any) -> bool:
    return isinstance(v, numbers.Real) and not isinstance(v, bool)


@dataclass(frozen=True)
class SQPOptions:
    """Options of :class:`~sqpkit.SQP`; every tolerance and budget of ours is here.

    Attributes
    ----------
    tol : float
        Scaled stationarity and complementarity tolerance of the KKT test.
    constraint_tol : float
        Feasibility tolerance, on the violation relative to ``max(1, |bound|)``.
    max_iter : int or None
        Iteration budget per solve. None (the default): :data:`DEFAULT_MAX_ITER` (200), or
        :data:`sqpkit.lbfgs.LBFGS_MAX_ITER` (10000) on the
        limited-memory path, whose iterations are cheap and many (L-BFGS needs several hundred
        on the middle-size CUTEst problems of ``sqpkit.testing.cutest``).
    max_time : float or None
        Wall-clock budget per solve in [s]. No iteration starts that would, at the mean length
        of the iterations so far, end after it; inside an iteration, each QP solve gets at most
        the time left (backends that take a time limit) and the fallback chain stops when the
        budget is spent. The best point found is returned (status MAX_TIME).
    stall_ftol : float
        With ``stall_iter``: the run ends (status SMALL_STEP, after a last KKT test with
        re-estimated multipliers) when, in each of ``stall_iter`` consecutive iterations, the
        merit function decreased by less than ``stall_ftol * max(1, |merit|)`` and the
        optimality measure did not halve its best value. (Not scipy's SLSQP ``ftol``, which
        :func:`sqpkit.minimize` maps separately; this option was called ``ftol`` before 0.2.)
    stall_iter : int or None
        See ``stall_ftol``. None (the default): :data:`DEFAULT_STALL_ITER` (3), or
        :data:`sqpkit.lbfgs.LBFGS_STALL_ITER` (30) on the limited-memory path, whose
        optimality measure falls unevenly (L-BFGS on ``sqpkit.testing.cutest``: with 3, three
        problems stop ``SMALL_STEP`` within 2-30x of ``tol`` that pass the KKT test with 30).
    xtol : float
        The run ends (KKT test with the QP multipliers) when ``||d||_inf <= xtol (1 + ||x||_inf)``.
    penalty : float
        Initial penalty of the l1 merit function.
    armijo : float
        Sufficient-decrease constant c1 of the Armijo condition.
    min_alpha : float
        Smallest step length the line search tries.
    max_trials : int
        Most merit evaluations of one line search (second-order correction included).
    second_order_correction : bool
        Try a second-order correction when the full step is rejected (Maratos effect).
    qp_options : dict or None
        Options of the QP backend, passed to it unchanged.
    qp_fallback : 'auto', sequence of str, or None
        Backends tried when the chosen one fails ('auto': installed ones of
        ``sqpkit.qp.FALLBACK_ORDER``; None: no fallback).
    qp_check_tol : float
        Relative tolerance on the residuals of every QP answer (checked by sqpkit).
    qp_time_limit : float or None
        Most seconds one QP backend call may take (passed to backends that have a time limit;
        also capped by what is left of ``max_time``). None: no limit of its own.
    finite_diff_rel_step : float or None
        Relative finite-difference step; None picks sqrt(eps) ('2-point') or eps**(1/3).
    infinite_bound : float
        Bounds (on variables and constraints) of at least this magnitude are treated as
        infinite; default :data:`INFINITE_BOUND` (1e19, as IPOPT).
    sparse : bool or 'auto'
        The sparse path: Jacobians and Hessians kept as scipy.sparse matrices end to end, the
        QP solved by a sparse backend (default ``'piqp'`` when installed, else ``'clarabel'``),
        quasi-Newton as a diagonal :class:`~sqpkit.BlockBFGS` (``BlockBFGS(1)``); no
        n x n array. ``'auto'`` (default) takes it when
        ``n >= SPARSE_AUTO_MIN_N`` (500) and the problem states its sparsity (a derivative
        returns a scipy.sparse matrix, a ``LinearConstraint`` has a sparse ``A``, or a
        ``NonlinearConstraint`` has a ``finite_diff_jac_sparsity``), unless the chosen
        ``qp_solver`` is a dense one.
    limited_memory : bool or 'auto'
        Limited-memory BFGS (:class:`~sqpkit.LBFGS`, compact form, the bound-constrained
        step solved by gradient projection: :mod:`sqpkit.boxqp`; memory O(n * lbfgs_memory),
        no n x n array) in place of the dense BFGS matrix, for problems whose only
        constraints are bounds. ``'auto'`` (default) takes it with ``hessian='bfgs'`` when the
        problem has no constraint rows and ``n >= LBFGS_AUTO_MIN_N`` (100, see
        :mod:`sqpkit.lbfgs`), unless ``sparse=True`` (which keeps its partitioned BFGS) or
        the warm start carries an n x n matrix ``B`` (which keeps the dense BFGS it came
        from) or a ``qp_solver`` is chosen (whose QPs were asked for); True
        always with ``hessian='bfgs'`` (an error with constraint rows); False never.
    lbfgs_memory : int
        Pairs the limited-memory BFGS keeps (default 10, :data:`sqpkit.lbfgs.LBFGS_MEMORY`).
    verbose : bool
        Print an iteration table.
    history : bool
        Record per-iteration data in ``result.history``.
    """

    tol: float = 1e-6
    constraint_tol: float = 1e-8
    max_iter: int | None = None
    max_time: float | None = None
    stall_ftol: float = 1e-13
    stall_iter: int | None = None
    xtol: float = 1e-12
    penalty: float = 1.0
    armijo: float = 1e-4
    min_alpha: float = 1e-10
    max_trials: int = 60
    second_order_correction: bool = True
    qp_options: dict | None = None
    qp_fallback: Any = "auto"
    qp_check_tol: float = 1e-6
    qp_time_limit: float | None = None
    finite_diff_rel_step: float | None = None
    infinite_bound: float = INFINITE_BOUND
    sparse: Any = "auto"
    limited_memory: Any = "auto"
    lbfgs_memory: int = 10
    verbose: bool = False
    history: bool = False

    def __post_init__(self) -> None:
        positive = ("tol", "constraint_tol", "xtol", "stall_ftol", "penalty", "min_alpha",
                    "qp_check_tol", "infinite_bound")
        for name in positive:
            v = getattr(self, name)
            if not _is_real(v) or not v > 0:
                raise InvalidOptionError(f"option {name}={v!r} must be a positive number.")
        if not _is_real(self.armijo) or not 0 < self.armijo < 0.5:
            raise InvalidOptionError(f"option armijo={self.armijo!r} must be in (0, 0.5).")
        for name, least in (("max_iter", 0), ("stall_iter", 1), ("max_trials", 1),
                            ("lbfgs_memory", 1)):
            v = getattr(self, name)
            if name in ("max_iter", "stall_iter") and v is None:
                continue
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < least:
                raise InvalidOptionError(f"option {name}={v!r} must be an integer >= {least}.")
        for name in ("max_time", "qp_time_limit", "finite_diff_rel_step"):
            v = getattr(self, name)
            if v is not None and not (_is_real(v) and v > 0):
                raise InvalidOptionError(f"option {name}={v!r} must be > 0 or None.")
        if not (isinstance(self.sparse, bool) or _is_auto(self.sparse)):
            raise InvalidOptionError(f"option sparse={self.sparse!r} must be True, False or "
                                     "'auto'.")
        if not (isinstance(self.limited_memory, bool) or _is_auto(self.limited_memory)):
            raise InvalidOptionError(f"option limited_memory={self.limited_memory!r} must be "
                                     "True, False or 'auto'.")
        if self.qp_options is not None and not isinstance(self.qp_options, dict):
            raise InvalidOptionError(
                f"option qp_options={self.qp_options!r} must be a dict of backend settings or "
                "None.")

    @classmethod
    def names(cls) -> list[str]:
        return [f.name for f in fields(cls)]

    @classmethod
    def from_dict(cls, options: dict[str, Any] | None) -> SQPOptions:
        """Options from a dict; an unknown name raises :class:`InvalidOptionError` with the
        nearest valid names."""
        options = dict(options or {})
        valid = cls.names()
        for name in sorted(set(options) - set(valid)):
            if name in RENAMED:
                raise InvalidOptionError(
                    f"option {name!r} is now called {RENAMED[name]!r} (same meaning: sqpkit's "
                    "stall test); rename it.")
            near = difflib.get_close_matches(name, valid, n=3)
            hint = f" Did you mean {' or '.join(repr(n) for n in near)}?" if near else ""
            raise InvalidOptionError(
                f"unknown option {name!r}.{hint} Valid options are: {', '.join(valid)}.")
        return cls(**options)


def _is_auto(v: object) -> bool:
    """Whether an option value is the string 'auto' (not an array that compares equal)."""
    return isinstance(v, str) and v == "auto"
