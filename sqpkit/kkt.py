"""KKT residuals of a point and multipliers (sqpkit's sign convention, see :mod:`sqpkit.result`)."""

from __future__ import annotations

import numpy as np

from .qp.base import _side_residuals

__all__ = ["kkt_residuals", "scaled_violation"]


def scaled_violation(
    c: np.ndarray, cl: np.ndarray, cu: np.ndarray, x: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """(max violation, max violation relative to ``max(1, |bound|)``) of rows and bounds."""
    worst = worst_rel = 0.0
    for val, lo, up in ((c, cl, cu), (x, lb, ub)):
        if val.size == 0:
            continue
        v_lo = lo - val
        v_up = val - up
        viol = np.maximum(v_lo, v_up)
        if float(np.max(viol)) <= 0.0:
            continue
        bound = np.where(v_lo > v_up, np.abs(lo), np.abs(up))
        worst = max(worst, float(np.max(viol)))
        worst_rel = max(worst_rel, float(np.max(viol / np.maximum(bound, 1.0))))
    return worst, worst_rel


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
    r = g - z
    if J.size:
        r -= J.T @ lam
    stat = float(np.max(np.abs(r)))
    _, comp_c = _side_residuals(lam, c, cl, cu)
    _, comp_x = _side_residuals(z, x, lb, ub)
    comp = max(comp_c, comp_x)
    feas, feas_rel = scaled_violation(c, cl, cu, x, lb, ub)
    scale = max(1.0, float(np.max(np.abs(g))))
    return {
        "stationarity": stat,
        "feasibility": feas,
        "feasibility_scaled": feas_rel,
        "complementarity": comp,
        "scale": scale,
        "scaled_stationarity": stat / scale,
        "scaled_complementarity": comp / scale,
    }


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
