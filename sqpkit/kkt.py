"""KKT residuals of a point and multipliers (sqpkit's sign convention, see :mod:`sqpkit.result`)."""

from __future__ import annotations

import numpy as np

__all__ = ["KKT", "kkt_residuals", "scaled_violation", "refine_multipliers"]


def scaled_violation(
    c: np.ndarray, cl: np.ndarray, cu: np.ndarray, x: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """(max violation, max violation relative to ``max(1, |bound|)``) of rows and bounds."""
    k = KKT(cl, cu, lb, ub)
    v = np.concatenate((c, x))
    return k.violation(v - k.lo, k.up - v)


class KKT:
    """KKT residuals for fixed bounds ``cl <= c(x) <= cu``, ``lb <= x <= ub``.

    Rows and bounds are stacked once, so that each evaluation is a handful of vector operations
    (it runs every SQP iteration).
    """

    def __init__(self, cl: np.ndarray, cu: np.ndarray, lb: np.ndarray, ub: np.ndarray):
        self.m = cl.size
        self.lo = np.concatenate((cl, lb))
        self.up = np.concatenate((cu, ub))
        self.lo_scale = np.where(np.isfinite(self.lo), np.maximum(1.0, np.abs(self.lo)), 1.0)
        self.up_scale = np.where(np.isfinite(self.up), np.maximum(1.0, np.abs(self.up)), 1.0)

    def violation(self, s_lo: np.ndarray, s_up: np.ndarray) -> tuple[float, float]:
        worst = -min(s_lo.min(), s_up.min(), 0.0)
        if worst == 0.0:
            return 0.0, 0.0
        rel = -min((s_lo / self.lo_scale).min(), (s_up / self.up_scale).min(), 0.0)
        return float(worst), float(rel)

    def __call__(self, g: np.ndarray, J: np.ndarray, c: np.ndarray, x: np.ndarray,
                 lam: np.ndarray, z: np.ndarray) -> dict[str, float]:
        r = g - z
        if self.m:
            r -= J.T @ lam
            v = np.concatenate((c, x))
            mult = np.concatenate((lam, z))
        else:
            v, mult = x, z
        s_lo = v - self.lo
        s_up = self.up - v
        slack = np.abs(np.where(mult > 0, s_lo, s_up))
        slack[slack == np.inf] = 1.0
        comp = float((np.abs(mult) * slack).max())
        stat = float(np.abs(r).max())
        feas, feas_rel = self.violation(s_lo, s_up)
        scale = max(1.0, float(np.abs(g).max()))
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
