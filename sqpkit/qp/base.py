"""QP data, QP answers and the backend interface.

sqpkit's QP form is two-sided::

    minimize 1/2 x^T P x + q^T x   s.t.   l <= C x <= u,   lb <= x <= ub

(equalities are rows with ``l == u``; infinite entries mean no bound), and answers carry
multipliers in sqpkit's convention: ``P x + q = C^T lam + z`` with ``lam_i >= 0`` when the lower
side of row i is active, ``lam_i <= 0`` when its upper side is, and likewise ``z`` for the bounds.
Each backend module converts from its native form and convention at its boundary, and only there.
"""

from __future__ import annotations

import abc
from dataclasses import dataclass, field
from typing import Any

import numpy as np

__all__ = ["QPData", "QPAnswer", "QPBackend", "check_answer"]


@dataclass
class QPData:
    """A convex QP in sqpkit's two-sided form. Dense arrays; +-inf for absent bounds."""

    P: np.ndarray
    q: np.ndarray
    C: np.ndarray
    l: np.ndarray  # noqa: E741
    u: np.ndarray
    lb: np.ndarray
    ub: np.ndarray

    @property
    def n(self) -> int:
        return self.q.size

    @property
    def m(self) -> int:
        return self.l.size


@dataclass
class QPAnswer:
    """A backend's answer, multipliers in sqpkit's convention (see module docstring)."""

    found: bool
    x: np.ndarray | None = None
    lam: np.ndarray | None = None
    z: np.ndarray | None = None
    backend: str = ""
    solve_time: float = 0.0
    extras: dict[str, Any] = field(default_factory=dict)
    #: Residuals computed by :func:`check_answer` from the data (never the backend's own claim).
    primal_residual: float = np.inf
    dual_residual: float = np.inf
    complementarity: float = np.inf


class QPBackend(abc.ABC):
    """A QP solver sqpkit can call by name.

    Subclasses set ``name`` and implement :meth:`solve`; ``warm_start`` tells whether the
    backend uses the primal/dual guesses it is given.
    """

    name: str = ""
    warm_start: bool = False

    def __init__(self, options: dict[str, Any] | None = None):
        self.options = dict(options or {})

    @abc.abstractmethod
    def solve(
        self,
        qp: QPData,
        x0: np.ndarray | None = None,
        lam0: np.ndarray | None = None,
        z0: np.ndarray | None = None,
    ) -> QPAnswer:
        """Solve ``qp`` (optionally warm-started); never raise on numerical failure."""

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def side_residuals(
    mult: np.ndarray, val: np.ndarray, lo: np.ndarray, up: np.ndarray
) -> tuple[float, float]:
    """(primal violation, complementarity) of ``lo <= val <= up`` with signed multipliers.

    A positive multiplier acts on the lower side, a negative one on the upper side; the
    complementarity is ``max |mult_i| * slack_i`` on that side, and a multiplier acting on an
    infinite side (a sign error) counts as ``|mult_i|``.
    """
    if mult.size == 0:
        return 0.0, 0.0
    s_lo = val - lo
    s_up = up - val
    prim = -min(s_lo.min(), s_up.min(), 0.0)
    slack = np.abs(np.where(mult > 0, s_lo, s_up))
    slack[slack == np.inf] = 1.0
    return float(prim), float((np.abs(mult) * slack).max())


def check_answer(qp: QPData, ans: QPAnswer) -> QPAnswer:
    """Fill in the residuals of ``ans`` from the QP data; mark non-finite answers not found.

    Missing multipliers are taken as zero (which then shows in the dual residual). Also sets
    ``ans.extras['dual_scale']``: the largest term the dual residual balances.
    """
    n, m = qp.n, qp.m
    x = ans.x
    if not ans.found or x is None or x.shape != (n,) or not np.isfinite(x).all():
        ans.found = False
        return ans
    lam = ans.lam if ans.lam is not None and ans.lam.shape == (m,) else np.zeros(m)
    z = ans.z if ans.z is not None and ans.z.shape == (n,) else np.zeros(n)
    ans.lam, ans.z = lam, z
    Px = qp.P @ x
    r = Px + qp.q - z
    scale = max(np.abs(qp.q).max(), np.abs(Px).max(), np.abs(z).max())
    if m:
        CTl = qp.C.T @ lam
        r -= CTl
        scale = max(scale, np.abs(CTl).max())
        prim, comp = side_residuals(np.concatenate((lam, z)), np.concatenate((qp.C @ x, x)),
                                    np.concatenate((qp.l, qp.lb)), np.concatenate((qp.u, qp.ub)))
    else:
        prim, comp = side_residuals(z, x, qp.lb, qp.ub)
    dual = np.abs(r).max()
    if not (np.isfinite(dual) and np.isfinite(comp)):
        ans.found = False
        return ans
    ans.primal_residual, ans.complementarity, ans.dual_residual = prim, comp, float(dual)
    ans.extras["dual_scale"] = float(scale)
    return ans
