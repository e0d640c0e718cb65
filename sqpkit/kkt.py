"""KKT residuals of a point and multipliers (sqpkit's sign convention, see :mod:`sqpkit.result`)."""

from __future__ import annotations

import numpy as np

from .qp.base import _side_residuals

__all__ = ["kkt_residuals", "scaled_violation"]


def scaled_violation(
    c: np.ndarray, cl: np.ndarray, cu: np.ndarray, x: np.ndarray, lb: np.ndarray, ub: np.ndarray
) -> tuple[float, float]:
    """(max violation, max violation relative to ``max(1, |bound|)``) of rows and bounds."""
    worst = 0.0
    worst_rel = 0.0
    for val, lo, up in ((c, cl, cu), (x, lb, ub)):
        if val.size == 0:
            continue
        vl = np.maximum(lo - val, 0.0)
        vu = np.maximum(val - up, 0.0)
        with np.errstate(invalid="ignore"):
            rl = vl / np.maximum(1.0, np.where(np.isfinite(lo), np.abs(lo), 1.0))
            ru = vu / np.maximum(1.0, np.where(np.isfinite(up), np.abs(up), 1.0))
        worst = max(worst, float(np.max(vl)), float(np.max(vu)))
        worst_rel = max(worst_rel, float(np.max(rl)), float(np.max(ru)))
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
        ``complementarity``: max ``|multiplier| * slack`` on the side it acts on, plus any
        multiplier acting on an absent (infinite) side; ``scale``: ``max(1, ||g||_inf)``, by which
        the first and last are divided in ``scaled_stationarity`` and ``scaled_complementarity``.
    """
    r = g - z
    if J.size:
        r = r - J.T @ lam
    stat = float(np.max(np.abs(r), initial=0.0))
    _, comp_c = _side_residuals(lam, c, cl, cu)
    _, comp_x = _side_residuals(z, x, lb, ub)
    comp = max(comp_c, comp_x)
    feas, feas_rel = scaled_violation(c, cl, cu, x, lb, ub)
    scale = max(1.0, float(np.max(np.abs(g), initial=0.0)))
    return {
        "stationarity": stat,
        "feasibility": feas,
        "feasibility_scaled": feas_rel,
        "complementarity": comp,
        "scale": scale,
        "scaled_stationarity": stat / scale,
        "scaled_complementarity": comp / scale,
    }
