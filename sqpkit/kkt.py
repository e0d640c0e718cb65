"""KKT residuals of a point and multipliers (sqpkit's sign convention, see :mod:`sqpkit.result`)."""

from __future__ import annotations

import numpy as np

__all__ = ["KKT", "kkt_residuals", "scaled_violation", "refine_multipliers", "complementarity"]

# The reductions without ``ndarray.max``'s Python-level wrapper (these run every iteration;
# the solver, the QP check and BFGS use them too).
_amax = np.maximum.reduce
_amin = np.minimum.reduce


def complementarity(mult: np.ndarray, s_lo: np.ndarray, s_up: np.ndarray) -> float:
    """``max_i |mult_i * slack_i|``, the slack taken on the side the multiplier acts on:
    ``s_lo`` where ``mult_i > 0``, ``s_up`` otherwise (either sign convention of the slacks);
    a multiplier acting on an infinite side (a sign error) counts whole (slack 1)."""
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

    @property
    def scales(self) -> tuple[np.ndarray, np.ndarray]:
        """``max(1, |bound|)`` of the lower and upper bounds (1 where infinite)."""
        if self._scales is None:
            self._scales = tuple(  # type: ignore[assignment]
                np.where(np.isfinite(b), np.maximum(1.0, np.abs(b)), 1.0) for b in (self.lo, self.up))
        return self._scales  # type: ignore[return-value]

    def violation(self, dlo: np.ndarray, dup: np.ndarray) -> tuple[float, float]:
        """(max violation, max relative violation) from ``dlo = lo - v`` and ``dup = up - v``."""
        worst = max(float(_amax(dlo)), -float(_amin(dup)), 0.0)
        if worst == 0.0:
            return 0.0, 0.0
        lo_scale, up_scale = self.scales
        rel = max(float(_amax(dlo / lo_scale)), -float(_amin(dup / up_scale)), 0.0)
        return worst, rel

    def __call__(self, g: np.ndarray, J: np.ndarray, c: np.ndarray, x: np.ndarray,
                 lam: np.ndarray, z: np.ndarray) -> dict[str, float]:
        v = np.concatenate((x, c)) if self.m else x
        return self.at(g, J, lam, z, self.lo - v, self.up - v)

    def at(self, g: np.ndarray, J: np.ndarray, lam: np.ndarray, z: np.ndarray,
           dlo: np.ndarray, dup: np.ndarray, mult: np.ndarray | None = None) -> dict[str, float]:
        """The residuals from the step bounds ``dlo = lo - v``, ``dup = up - v`` at ``v = [x; c]``
        (the bounds of the SQP's QP, which the solver forms anyway); ``mult`` is ``[z; lam]``
        when the caller has it stacked."""
        r = g - z
        if self.m:
            r -= J.T @ lam
            if mult is None:
                mult = np.concatenate((z, lam))
        else:
            mult = z
        comp = complementarity(mult, dlo, dup)
        stat = float(_amax(np.abs(r)))
        feas, feas_rel = self.violation(dlo, dup)
        scale = max(1.0, float(_amax(np.abs(g))))
        return {
            "stationarity": stat,
            "feasibility": feas,
            "feasibility_scaled": feas_rel,
            "complementarity": comp,
            "scale": scale,
            "scaled_stationarity": stat / scale,
            "scaled_complementarity": comp / scale,
        }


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
) -> dict[str, float]:
    """KKT residuals at ``x`` with multipliers ``lam`` (rows) and ``z`` (bounds).

    Returns
    -------
    dict
        ``stationarity``: ``||g - J^T lam - z||_inf``; ``feasibility``: max violation;
        ``feasibility_scaled``: max violation relative to ``max(1, |bound|)``;
        ``complementarity``: max ``|multiplier| * slack`` on the side it acts on (a multiplier
        acting on an absent side counts whole); ``scale``: ``max(1, ||g||_inf)``, by which the
        stationarity and complementarity are divided in ``scaled_stationarity`` and
        ``scaled_complementarity``.
    """
    return KKT(cl, cu, lb, ub)(g, J, c, x, lam, z)


#: Rows and bounds within this relative distance of a side count as active when refining.
ACTIVE_TOL = 1e-6


def refine_multipliers(
    g: np.ndarray,
    J: np.ndarray,
    c: np.ndarray,
    cl: np.ndarray,
    cu: np.ndarray,
    x: np.ndarray,
    lb: np.ndarray,
    ub: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares multipliers on the active set at ``x``, with the right signs.

    Solves ``min ||J_A^T lam_A + z_A - g||`` with ``lam >= 0`` on active lower sides and
    ``<= 0`` on active upper sides (bounded least squares, scipy's ``lsq_linear``). Used when the
    QP's multipliers (from an inexact QP backend, or one iteration old) do not verify the KKT
    conditions at a point that has stopped moving.
    """
    from scipy.optimize import lsq_linear

    n = x.size
    cols, lo, hi, where = [], [], [], []

    def add(rows_val, lo_b, up_b, kind, vecs):
        for i in range(rows_val.size):
            eq = lo_b[i] == up_b[i]
            near_lo = np.isfinite(lo_b[i]) and rows_val[i] - lo_b[i] <= ACTIVE_TOL * max(
                1.0, abs(lo_b[i]))
            near_up = np.isfinite(up_b[i]) and up_b[i] - rows_val[i] <= ACTIVE_TOL * max(
                1.0, abs(up_b[i]))
            if not (eq or near_lo or near_up):
                continue
            cols.append(vecs(i))
            lo.append(-np.inf if (eq or near_up) else 0.0)
            hi.append(np.inf if (eq or near_lo) else 0.0)
            where.append((kind, i))

    add(c, cl, cu, "row", lambda i: J[i])
    eye = np.eye(n)
    add(x, lb, ub, "bound", lambda i: eye[i])
    lam = np.zeros(c.size)
    z = np.zeros(n)
    if not cols:
        return lam, z
    A = np.array(cols).T
    sol = lsq_linear(A, g, bounds=(np.array(lo), np.array(hi)), method="bvls")
    for (kind, i), v in zip(where, sol.x):
        (lam if kind == "row" else z)[i] = v
    return lam, z
