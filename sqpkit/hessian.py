"""Hessian approximations of the Lagrangian: one small interface, three strategies.

* :class:`BFGS` - Powell-damped BFGS (Nocedal & Wright 2006, Procedure 18.2), positive definite
  by construction.
* :class:`SR1` - symmetric rank-one with the skipping rule of N&W eq. (6.26); may be indefinite,
  so the matrix handed to the QP is made positive definite by :func:`convexify`.
* ``'exact'`` - the user's Hessian of the Lagrangian, made safe for the QP by :func:`convexify`
  (eigenvalues modified only where they are below ``delta``, so a positive definite Hessian is
  used as is and fast local convergence is kept).
"""

from __future__ import annotations

import abc
import math
from typing import Literal

import numpy as np
from scipy.linalg.lapack import dpotrf

from .kkt import _amax

__all__ = ["HessianApproximation", "BFGS", "SR1", "convexify"]

#: Powell's damping threshold: keep s^T r >= 0.2 s^T B s (N&W eq. 18.15).
POWELL_DAMPING = 0.2
#: SR1 skipping rule: skip unless |s^T (y - B s)| >= r ||s|| ||y - B s|| (N&W eq. 6.26).
SR1_SKIP = 1e-8
#: Curvatures s^T B s, s^T y at or below this are treated as zero (the update would overflow).
TINY = 1e-280
#: Smallest eigenvalue allowed in the QP's Hessian, relative to its largest one (and absolute).
CONVEXIFY_REL = 1e-8
CONVEXIFY_ABS = 1e-10


def convexify(H: np.ndarray, rel: float = CONVEXIFY_REL, abs_: float = CONVEXIFY_ABS) -> np.ndarray:
    """Return a symmetric positive definite matrix close to ``H``.

    Eigenvalues below ``delta = max(abs_, rel * max|eig|)`` are replaced by ``max(|eig|, delta)``
    (the absolute-value modification, N&W section 3.4); when ``H`` is already positive definite
    beyond ``delta`` it is returned unchanged (a Cholesky test avoids the eigendecomposition).
    """
    H = np.asarray(H, dtype=float)
    H = H + H.T
    H *= 0.5
    diag = H.diagonal()
    delta = max(abs_, rel * float(_amax(np.abs(diag)))) if H.size else abs_
    shifted = H.copy()
    shifted.flat[:: H.shape[0] + 1] -= delta
    # Cholesky factorisation (LAPACK's potrf, as np.linalg.cholesky, read by its info flag):
    # info == 0 means positive definite beyond delta
    if dpotrf(shifted, lower=1, clean=0, overwrite_a=1)[1] == 0:
        return H
    w, V = np.linalg.eigh(H)
    delta = max(abs_, rel * float(np.max(np.abs(w))))
    w = np.maximum(np.abs(w), delta)
    return (V * w) @ V.T


class HessianApproximation(abc.ABC):
    """A quasi-Newton approximation ``B`` of the Hessian of the Lagrangian.

    Subclasses implement :meth:`_update`; :meth:`update` handles the first-step scaling.

    Parameters
    ----------
    init_scale : float or 'auto'
        ``B0 = init_scale * I``; 'auto' rescales ``B0`` before the first update with
        ``y^T y / y^T s`` (N&W eq. 6.20).
    """

    def __init__(self, init_scale: float | Literal["auto"] = "auto"):
        if init_scale != "auto" and not (isinstance(init_scale, (int, float)) and init_scale > 0):
            raise ValueError(f"init_scale must be 'auto' or a positive float; got {init_scale!r}.")
        self.init_scale = init_scale
        self.B: np.ndarray = np.zeros((0, 0))
        self._first = True
        self.n_updates = 0
        self.n_skipped = 0
        self.n_damped = 0
        self.n_resets = 0

    def initialize(self, n: int, B0: np.ndarray | None = None) -> None:
        """Start from ``B0`` (a warm start) or from the scaled identity."""
        if B0 is not None and B0.shape == (n, n):
            self.B = np.array(B0, dtype=float)
            self._first = False
        else:
            s = 1.0 if self.init_scale == "auto" else float(self.init_scale)
            self.B = s * np.eye(n)
            self._first = True

    def reset(self) -> None:
        """Forget the accumulated curvature but keep each variable's scale: ``B = diag(B)``
        (floored), the restart SLSQP and NLPQL make when the line search stalls."""
        d = np.abs(np.diag(self.B))
        floor = max(1e-8 * float(d.max(initial=0.0)), 1e-12)
        self.B = np.diag(np.maximum(d, floor))
        self.n_resets += 1

    def update(self, s: np.ndarray, y: np.ndarray) -> str:
        """Update ``B`` with the step ``s = x+ - x`` and ``y = grad L(x+) - grad L(x)``.

        Returns a one-word description: 'updated', 'damped' or 'skipped'.
        """
        if self._first:
            sy = float(s @ y)
            if self.init_scale == "auto" and sy > 0:
                yy = float(y @ y)
                if yy > 0:
                    self.B = (yy / sy) * np.eye(s.size)
            self._first = False
        B_old = None if self.guards_overflow else self.B
        what = self._update(s, y)
        if B_old is not None and what != "skipped" and not np.isfinite(self.B).all():
            self.B = B_old  # overflow on a tiny step
            what = "skipped"
        if what == "skipped":
            self.n_skipped += 1
        else:
            self.n_updates += 1
            if what == "damped":
                self.n_damped += 1
        return what

    #: Whether ``_update`` itself leaves ``B`` untouched when the update would overflow; if not,
    #: :meth:`update` checks the new ``B`` and restores the old one (so ``_update`` of such a
    #: subclass must assign a new array rather than modify ``B`` in place).
    guards_overflow: bool = False

    @abc.abstractmethod
    def _update(self, s: np.ndarray, y: np.ndarray) -> str: ...

    def qp_matrix(self) -> np.ndarray:
        """The matrix handed to the QP (positive definite)."""
        return self.B


class BFGS(HessianApproximation):
    """Powell-damped BFGS update (N&W Procedure 18.2); ``B`` stays positive definite.

    Parameters
    ----------
    damping : float
        Powell's threshold (0.2 in N&W eq. 18.15). Set 0 for the undamped update with skipping.
    """

    def __init__(self, init_scale: float | Literal["auto"] = "auto", damping: float = POWELL_DAMPING):
        super().__init__(init_scale)
        if not 0.0 <= damping < 1.0:
            raise ValueError(f"damping must be in [0, 1); got {damping!r}.")
        self.damping = damping

    guards_overflow = True

    def _update(self, s: np.ndarray, y: np.ndarray) -> str:
        B = self.B
        Bs = B @ s
        sBs = float(s @ Bs)
        sy = float(s @ y)
        if not (math.isfinite(sBs) and math.isfinite(sy)) or sBs <= TINY:  # y = NaN: sy = NaN
            return "skipped"
        what = "updated"
        if sy < self.damping * sBs:
            theta = (1.0 - self.damping) * sBs / (sBs - sy)
            y = theta * y + (1.0 - theta) * Bs
            sy = float(s @ y)
            what = "damped"
        if sy <= TINY:
            return "skipped"
        Bs_n = Bs / math.sqrt(sBs)
        y_n = y / math.sqrt(sy)
        # |B_ij| <= max diag B (positive definite), so every updated entry stays below this
        if not math.isfinite(float(_amax(B.diagonal())) + float(Bs_n @ Bs_n) + float(y_n @ y_n)):
            return "skipped"  # overflow on a tiny step
        # in place (B is owned: initialize() and reset() make fresh arrays)
        B -= np.multiply.outer(Bs_n, Bs_n)
        B += np.multiply.outer(y_n, y_n)
        return what


class SR1(HessianApproximation):
    """Symmetric rank-one update with skipping (N&W eq. 6.24-6.26); may be indefinite.

    The QP receives :func:`convexify` of ``B``.
    """

    def __init__(self, init_scale: float | Literal["auto"] = "auto", skip: float = SR1_SKIP):
        super().__init__(init_scale)
        if not skip >= 0.0:
            raise ValueError(f"skip must be >= 0; got {skip!r}.")
        self.skip = skip

    def _update(self, s: np.ndarray, y: np.ndarray) -> str:
        r = y - self.B @ s
        rs = float(r @ s)
        if not np.isfinite(rs) or abs(rs) < self.skip * np.linalg.norm(s) * np.linalg.norm(r) or rs == 0:
            return "skipped"
        if not math.isfinite(float(r @ r) / rs):
            return "skipped"  # overflow on a tiny step
        self.B = self.B + np.outer(r, r) / rs
        return "updated"

    def qp_matrix(self) -> np.ndarray:
        return convexify(self.B)
