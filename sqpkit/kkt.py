"""KKT residuals of a point and multipliers (sqpkit's sign convention, see :mod:`sqpkit.result`)."""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

__all__ = ["KKT", "KKTMeasure", "kkt_residuals", "scaled_violation", "complementarity"]

# The reductions without ``np.max``'s Python-level wrapper (they run every iteration; the
# solver, the QP check and BFGS use them too). Measured: on the default DMPC closed loop
# (cProfile, 146 000 calls) the wrapper costs about 5 % of the solver's own time, so the
# direct ufunc reductions stay.
_amax = np.maximum.reduce
_amin = np.minimum.reduce
_all, _isfinite = np.logical_and.reduce, np.isfinite


def complementarity(mult: np.ndarray, s_lo: np.ndarray, s_up: np.ndarray,
                    finite: bool = False) -> float:
    """``max_i |mult_i * slack_i|``, the slack taken on the side the multiplier acts on:
    ``s_lo`` where ``mult_i > 0``, ``s_up`` otherwise (either sign convention of the slacks);
    a multiplier acting on an infinite side (a sign error) counts whole (slack 1).

    ``finite``: the caller expects every slack finite (its bounds are): the products are then
    taken without looking for infinite slacks first, and looked for only when the largest is
    not finite (an infinite slack makes its product inf or NaN); the same value either way."""
    slack = np.where(mult > 0.0, s_lo, s_up)
    if finite:
        slack *= mult
        worst = float(_amax(np.abs(slack, out=slack)))
        if worst < math.inf:
            return worst
        slack = np.where(mult > 0.0, s_lo, s_up)
    slack[np.isinf(slack)] = 1.0
    slack *= mult
    return float(_amax(np.abs(slack, out=slack)))


def scaled_violation(
    c: np.ndarray, cl: np.ndarray, cu: np.ndarray, x: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """(max violation, max violation relative to ``max(1, |bound|)``) of rows and bounds."""
    k = KKT(cl, cu, lb, ub)
    v = np.concatenate((x, c))
    return k.violation(k.lo - v, k.up - v)


class KKTMeasure(NamedTuple):
    """The KKT residuals of a point and its multipliers (all in the max-norm).

    Attributes
    ----------
    stationarity : float
        ``||grad f - J^T lam - z||_inf``.
    feasibility : float
        Largest violation of a constraint row or bound (= the result's ``maxcv``).
    feasibility_scaled : float
        Largest violation relative to ``max(1, |bound|)`` (tested against ``constraint_tol``).
    complementarity : float
        Largest ``|multiplier| * slack`` on the side the multiplier acts on (a multiplier
        acting on an absent side, a sign error, counts whole).
    scale : float
        ``max(1, ||grad f||_inf)``, the scale of the two tests below.
    scaled_stationarity, scaled_complementarity : float
        ``stationarity / scale`` and ``complementarity / scale`` (tested against ``tol``).

    An immutable named tuple; read-only mapping access (``k["stationarity"]``, ``dict(k)``,
    ``"stationarity" in k``) is kept for code written against the earlier dict.
    """

    stationarity: float
    feasibility: float
    feasibility_scaled: float
    complementarity: float
    scale: float
    scaled_stationarity: float
    scaled_complementarity: float

    @property
    def optimality(self) -> float:
        """``max(scaled_stationarity, scaled_complementarity)``."""
        return max(self.scaled_stationarity, self.scaled_complementarity)

    def holds(self, tol: float, constraint_tol: float) -> bool:
        """The KKT test: scaled stationarity and complementarity ``<= tol``, scaled violation
        ``<= constraint_tol``."""
        return (self.scaled_stationarity <= tol and self.scaled_complementarity <= tol
                and self.feasibility_scaled <= constraint_tol)

    # -- mapping access (compatibility with the earlier dict) -------------------------------
    def __getitem__(self, key: Any) -> Any:  # type: ignore[override]  # (str keys too)
        if isinstance(key, str):
            if key not in self._fields:
                raise KeyError(key)
            return getattr(self, key)
        return tuple.__getitem__(self, key)

    def keys(self) -> list[str]:
        return list(self._fields)

    def items(self) -> list[tuple[str, float]]:
        return list(zip(self._fields, self))

    def __contains__(self, key: object) -> bool:  # type: ignore[override]  # (field names)
        return key in self._fields

    def as_dict(self) -> dict[str, float]:
        return dict(self._asdict())





class KKT:
    """KKT residuals for fixed bounds ``cl <= c(x) <= cu``, ``lb <= x <= ub``.

    Bounds and rows are stacked once (``v = [x; c]``, ``lo = [lb; cl]``, ``up = [ub; cu]``,
    the order of the QP's bounds), so that each evaluation is a handful of vector operations
    (it runs every SQP iteration).
    """

    def __init__(self, cl: np.ndarray, cu: np.ndarray, lb: np.ndarray, ub: np.ndarray):
        self.m = cl.size
        self.lo = np.concatenate((lb, cl))
        self.up = np.concatenate((ub, cu))
        self._scales: tuple[np.ndarray, np.ndarray] | None = None  # (made when first needed)
        #: every bound finite (then so are the slacks of a finite point: see complementarity)
        self.finite = bool(_all(_isfinite(self.lo))) and bool(_all(_isfinite(self.up)))

    @property
    def scales(self) -> tuple[np.ndarray, np.ndarray]:
        """``max(1, |bound|)`` of the lower and upper bounds (1 where infinite)."""
        if self._scales is None:
            lo, up = (np.where(np.isfinite(b), np.maximum(1.0, np.abs(b)), 1.0)
                      for b in (self.lo, self.up))
            self._scales = (lo, up)
        return self._scales

    def violation(self, dlo: np.ndarray, dup: np.ndarray) -> tuple[float, float]:
        """(max violation, max relative violation) from ``dlo = lo - v`` and ``dup = up - v``."""
        worst = max(float(_amax(dlo)), -float(_amin(dup)), 0.0)
        if worst == 0.0:
            return 0.0, 0.0
        lo_scale, up_scale = self.scales
        rel = max(float(_amax(dlo / lo_scale)), -float(_amin(dup / up_scale)), 0.0)
        return worst, rel

    def __call__(self, g: np.ndarray, J: np.ndarray, c: np.ndarray, x: np.ndarray,
                 lam: np.ndarray, z: np.ndarray) -> KKTMeasure:
        v = np.concatenate((x, c)) if self.m else x
        return self.at(g, J, lam, z, self.lo - v, self.up - v)

    def at(self, g: np.ndarray, J: np.ndarray, lam: np.ndarray, z: np.ndarray,
           dlo: np.ndarray, dup: np.ndarray, mult: np.ndarray | None = None) -> KKTMeasure:
        """The residuals from the step bounds ``dlo = lo - v``, ``dup = up - v`` at ``v = [x; c]``
        (the bounds of the SQP's QP, which the solver forms anyway); ``mult`` is ``[z; lam]``
        when the caller has it stacked."""
        r = g - z
        if self.m:
            r -= J.T.dot(lam)  # (as ``@``, without the matmul ufunc's dispatch)
            if mult is None:
                mult = np.concatenate((z, lam))
        else:
            mult = z
        comp = complementarity(mult, dlo, dup, self.finite)
        stat = float(_amax(np.abs(r, out=r)))
        feas, feas_rel = self.violation(dlo, dup)
        scale = max(1.0, float(_amax(np.abs(g))))
        return KKTMeasure(stat, feas, feas_rel, comp, scale, stat / scale, comp / scale)


def kkt_residuals(
    g: np.ndarray,
    J: np.ndarray,
    c: np.ndarray,
    cl: np.ndarray,
    cu: np.ndarray,
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
    lam: np.ndarray,
    z: np.ndarray,
) -> KKTMeasure:
    """KKT residuals at ``x`` with multipliers ``lam`` (rows) and ``z`` (bounds).

    Returns
    -------
    KKTMeasure
        ``stationarity``: ``||g - J^T lam - z||_inf``; ``feasibility``: max violation;
        ``feasibility_scaled``: max violation relative to ``max(1, |bound|)``;
        ``complementarity``: max ``|multiplier| * slack`` on the side it acts on (a multiplier
        acting on an absent side counts whole); ``scale``: ``max(1, ||g||_inf)``, by which the
        stationarity and complementarity are divided in ``scaled_stationarity`` and
        ``scaled_complementarity``.
    """
    return KKT(cl, cu, lb, ub)(g, J, c, x, lam, z)


def __getattr__(name: str) -> object:  # refine_multipliers moved to sqpkit.multipliers
    if name in ("refine_multipliers", "ACTIVE_TOL"):
        from . import multipliers

        return getattr(multipliers, name)
    raise AttributeError(f"module 'sqpkit.kkt' has no attribute {name!r}")
