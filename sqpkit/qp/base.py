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


def _side_residuals(
    mult: np.ndarray, val: np.ndarray, lo: np.ndarray, up: np.ndarray
) -> tuple[float, float]:
    """(primal violation, complementarity incl. wrong signs) of ``lo <= val <= up``."""
    prim = float(np.max(np.maximum(lo - val, val - up), initial=0.0))
    pos = mult > 0
    neg = mult < 0
    # a multiplier pushing on an infinite side is a sign error: count it whole
    slack_lo = np.where(np.isfinite(lo), val - lo, np.inf)
    slack_up = np.where(np.isfinite(up), up - val, np.inf)
    comp_lo = np.where(pos, mult * np.minimum(np.abs(slack_lo), 1e300), 0.0)
    comp_up = np.where(neg, -mult * np.minimum(np.abs(slack_up), 1e300), 0.0)
    wrong = np.where(pos & ~np.isfinite(lo), mult, 0.0) + np.where(neg & ~np.isfinite(up), -mult, 0.0)
    comp = float(
        max(
            np.max(np.where(np.isfinite(slack_lo), comp_lo, 0.0), initial=0.0),
            np.max(np.where(np.isfinite(slack_up), comp_up, 0.0), initial=0.0),
            np.max(wrong, initial=0.0),
        )
    )
    return prim, comp


def check_answer(qp: QPData, ans: QPAnswer) -> QPAnswer:
    """Fill in the residuals of ``ans`` from the QP data; mark non-finite answers not found.

    Missing multipliers are taken as zero (which then shows in the dual residual).
    """
    if not ans.found or ans.x is None or ans.x.shape != (qp.n,) or not np.all(np.isfinite(ans.x)):
        ans.found = False
        return ans
    x = ans.x
    lam = ans.lam if ans.lam is not None and ans.lam.shape == (qp.m,) else np.zeros(qp.m)
    z = ans.z if ans.z is not None and ans.z.shape == (qp.n,) else np.zeros(qp.n)
    if not (np.all(np.isfinite(lam)) and np.all(np.isfinite(z))):
        ans.found = False
        return ans
    ans.lam, ans.z = lam, z
    Cx = qp.C @ x
    p1, c1 = _side_residuals(lam, Cx, qp.l, qp.u)
    p2, c2 = _side_residuals(z, x, qp.lb, qp.ub)
    ans.primal_residual = max(p1, p2)
    ans.complementarity = max(c1, c2)
    ans.dual_residual = float(np.max(np.abs(qp.P @ x + qp.q - qp.C.T @ lam - z), initial=0.0))
    return ans
