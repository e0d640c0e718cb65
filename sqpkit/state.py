"""What one solve carries from iteration to iteration: the iterate and the solver state.

An :class:`Iterate` is everything known about one point (values, derivatives, violation, the
QP's step bounds there); it is immutable and made only by :meth:`Iterate.at`. The
:class:`SolverState` holds the one current iterate with its multipliers and KKT measure, the
Hessian strategy, the merit function and the elastic weight, the previous step, the counters
and the best point seen: the phases of :mod:`sqpkit.solver` read and advance it, and nothing else
keeps a copy of any of it.
"""

from __future__ import annotations

from collections import Counter
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import scipy.sparse as sp

from .kkt import KKT, KKTMeasure
from .merit import L1Merit, l1_violation

if TYPE_CHECKING:
    from .derivatives import Evaluator
    from .hessian import HessianStrategy

__all__ = ["Iterate", "SolverState", "Counters", "WarmStart"]


class Iterate(NamedTuple):
    """One point with everything the iteration needs there: an immutable named tuple (its
    arrays are never modified in place).

    Attributes
    ----------
    x : ndarray, shape (n,)
    f : float
        Objective value.
    g : ndarray, shape (n,)
        Objective gradient.
    c : ndarray, shape (m,)
        Stacked constraint values (bounds ``cl <= c <= cu``).
    J : ndarray or scipy.sparse matrix, shape (m, n)
        Stacked constraint Jacobian (CSR on the sparse path).
    violation : float
        l1 violation of the rows, ``sum max(0, cl - c, c - cu)`` (the merit function's).
    dlo, dup : ndarray, shape (n + m,)
        Bounds of the QP's step ``[d; J d]``: ``[lb - x; cl - c]`` and ``[ub - x; cu - c]``
        (the KKT test reads its slacks from them too).
    """

    x: np.ndarray
    f: float
    g: np.ndarray
    c: np.ndarray
    J: Any
    violation: float
    dlo: np.ndarray
    dup: np.ndarray

    @classmethod
    def at(cls, ev: Evaluator, kkt: KKT, x: np.ndarray, violation: float | None = None) -> Iterate:
        """Evaluate everything at ``x`` (``violation`` if already known for these ``c``)."""
        f, g, c, J = ev.values(x)  # (ev.f(x), ev.grad(x), ev.cons(x), ev.cjac(x))
        xc = np.concatenate((x, c)) if c.size else x
        if violation is None:
            violation = l1_violation(c, ev.cl, ev.cu)
        return cls(x, f, g, c, J, violation, kkt.lo - xc, kkt.up - xc)

    def finite_derivatives(self) -> bool:
        """Whether the gradient and the Jacobian are finite."""
        J = self.J
        return bool(_and(_isfinite(self.g), axis=None)) and bool(_and(_isfinite(
            J if type(J) is np.ndarray else J.data), axis=None))  # (sparse: stored entries)


_and, _isfinite = np.logical_and.reduce, np.isfinite


def _all_finite(a: Any) -> bool:
    """``np.isfinite(a).all()`` without ``ndarray.all``'s Python-level wrapper (the stored
    entries of a sparse matrix)."""
    if type(a) is not np.ndarray and sp.issparse(a):
        a = a.data
    return bool(_and(_isfinite(a), axis=None))


@dataclass
class WarmStart:
    """What seeds a solve: a Hessian approximation, multipliers and a previous step.

    Every field is optional; one whose size does not fit the problem is ignored (in MPC the
    number of constraint rows may change from one solve to the next). ``result.state`` of a
    solve is a ``WarmStart``, and ``SQP.solve(..., warm_start=)`` takes one or a previous
    :class:`~sqpkit.SQPResult`.

    Attributes
    ----------
    B : ndarray or scipy.sparse matrix, shape (n, n), optional
        Initial quasi-Newton matrix (symmetric positive definite), e.g. a Gauss-Newton matrix;
        :class:`~sqpkit.BlockBFGS` takes its diagonal blocks.
    lam : ndarray, shape (m,), optional
        Multipliers of the stacked constraint rows (sqpkit's sign convention).
    z : ndarray, shape (n,), optional
        Multipliers of the bounds.
    d : ndarray, shape (n,), optional
        A previous step: the primal warm start of the first QP.
    """

    B: np.ndarray | None = None
    lam: np.ndarray | None = None
    z: np.ndarray | None = None
    d: np.ndarray | None = None

    def __post_init__(self) -> None:
        from .exceptions import InvalidOptionError

        for name in ("B", "lam", "z", "d"):
            v = getattr(self, name)
            if v is None:
                continue
            if name == "B" and sp.issparse(v):
                if v.ndim != 2 or not _all_finite(v):
                    raise InvalidOptionError("WarmStart.B must be a finite 2-D matrix.")
                continue
            try:
                arr = np.asarray(v, dtype=float)
            except (TypeError, ValueError):
                raise InvalidOptionError(
                    f"WarmStart.{name} must be an array of floats or None; got "
                    f"{type(v).__name__}.") from None
            want = 2 if name == "B" else 1
            if arr.ndim != want or not _all_finite(arr):
                raise InvalidOptionError(
                    f"WarmStart.{name} must be a finite {want}-D array; got shape {arr.shape}"
                    + ("" if _all_finite(arr) else " with non-finite entries") + ".")
            setattr(self, name, arr)

    @classmethod
    def of_solve(cls, B: Any, lam: np.ndarray, z: np.ndarray, d: np.ndarray | None
                 ) -> WarmStart:
        """The warm start a solve hands on (its arrays are finite by construction: not
        checked again)."""
        w = cls.__new__(cls)
        w.B, w.lam, w.z, w.d = B, lam, z, d
        return w

    def sized(self, name: str, shape: tuple[int, ...]) -> np.ndarray | None:
        """The field ``name`` if it has ``shape``, else None."""
        v = getattr(self, name)
        return v if v is not None and v.shape == shape else None


@dataclass(slots=True)
class Counters:
    """Work done in one solve (reported in the result)."""

    nit: int = 0
    nqp: int = 0
    qp_time: float = 0.0
    served: Counter = field(default_factory=Counter)
    last_backend: str = ""
    #: attempts of the last QP subproblem (backend: outcome), for QP_FAILED's message
    qp_attempts: list[str] = field(default_factory=list)
    #: why a fallback backend served, per backend (the first reason seen)
    fallback_reasons: dict[str, str] = field(default_factory=dict)
    #: which test ended the run, where a status has more than one (added to its message)
    reason: str = ""


@dataclass(slots=True)
class SolverState:
    """The state of one solve (see the module docstring).

    ``mult`` is ``[z; lam]`` stacked when the QP answer had it so (saves the KKT test a copy).
    ``best`` is ``(key, iterate, lam, z)`` of the best point seen (see
    :meth:`sqpkit.termination.Termination.record_best`).
    """

    it: Iterate
    lam: np.ndarray
    z: np.ndarray
    hessian: HessianStrategy
    merit: L1Merit
    rho: float
    d_prev: np.ndarray | None = None
    mult: np.ndarray | None = None
    kkt: KKTMeasure | None = None
    inconsistent: bool = False
    counters: Counters = field(default_factory=Counters)
    best: tuple[Any, Iterate, np.ndarray, np.ndarray] | None = None
