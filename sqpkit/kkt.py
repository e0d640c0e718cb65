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
