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
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..kkt import _amax, _amin, complementarity

__all__ = ["QPData", "QPAnswer", "QPBackend", "acceptable", "check_answer", "gather_map",
           "same_pattern", "pattern_key"]


@dataclass(init=False)
class QPData:
    """A convex QP in sqpkit's two-sided form; +-inf for absent bounds. ``P`` and ``C`` are
    dense arrays, or scipy.sparse matrices (CSC, CSR) on the sparse path.

    The bounds are kept stacked, simple bounds first: ``lo = [lb; l]``, ``up = [ub; u]`` (the
    order DAQP takes natively); ``lb, ub, l, u`` are views into them.
    """

    P: Any
    q: np.ndarray
    C: Any
    lo: np.ndarray
    up: np.ndarray

    #: number of variables and of rows (set by the constructors)
    n: int = field(init=False, repr=False, compare=False)
    m: int = field(init=False, repr=False, compare=False)

    def __init__(self, P: Any, q: np.ndarray, C: Any, l: np.ndarray,  # noqa: E741
                 u: np.ndarray, lb: np.ndarray, ub: np.ndarray):
        self.P, self.q, self.C = P, q, C
        self.lo = np.concatenate((lb, l))
        self.up = np.concatenate((ub, u))
        self.n, self.m = q.size, self.lo.size - q.size

    @classmethod
    def stacked(cls, P: Any, q: np.ndarray, C: Any, lo: np.ndarray,
                up: np.ndarray) -> QPData:
        """From stacked bounds ``lo = [lb; l]``, ``up = [ub; u]`` (not copied)."""
        qp = cls.__new__(cls)
        qp.P, qp.q, qp.C, qp.lo, qp.up = P, q, C, lo, up
        qp.n, qp.m = q.size, lo.size - q.size
        return qp

    @property
    def lb(self) -> np.ndarray:
        return self.lo[:self.q.size]

    @property
    def ub(self) -> np.ndarray:
        return self.up[:self.q.size]

    @property
    def l(self) -> np.ndarray:  # noqa: E743
        return self.lo[self.q.size:]

    @property
    def u(self) -> np.ndarray:
        return self.up[self.q.size:]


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
    #: Optional: the multipliers stacked as ``[z; lam]`` when ``z`` and ``lam`` are views of it
    #: (a backend that has them in that order, as DAQP does, saves the check a copy);
    #: :func:`check_answer` sets it to ``[z; lam]`` in every case.
    stacked: np.ndarray | None = None
    #: The backend's certificate that the QP has no feasible point (Clarabel's and PIQP's
    #: ``PrimalInfeasible``): the QP chain then goes to the elastic QP without asking the other
    #: backends for the plain one (each fails on it too, some only after seconds).
    infeasible: bool = False


class QPBackend(abc.ABC):
    """A QP solver sqpkit can call by name.

    Subclasses set ``name`` and implement :meth:`solve`; ``warm_start`` tells whether the
    backend uses the primal/dual guesses it is given.
    """

    name: str = ""
    warm_start: bool = False
    #: whether the backend takes scipy.sparse matrices (the sparse path's QPs)
    sparse_capable: bool = False

    def __init__(self, options: dict[str, Any] | None = None):
        self.options = dict(options or {})
        self.time_limit: float | None = None

    def set_time_limit(self, seconds: float | None) -> None:
        """Bound the next solves to ``seconds`` (None: the backend's own limits only), for
        backends that take a time limit; others are bounded by their iteration limits."""
        self.time_limit = seconds

    @abc.abstractmethod
    def solve(
        self,
        qp: QPData,
        x0: np.ndarray | None = None,
        lam0: np.ndarray | None = None,
        z0: np.ndarray | None = None,
    ) -> QPAnswer:
        """Solve ``qp`` (optionally warm-started); never raise on numerical failure, and never
        modify the arrays of ``qp`` (they may be views of the caller's)."""

    def option_names(self) -> list[str] | None:
        """The settings this backend accepts in ``qp_options`` (None: the library does not say;
        then the options are only checked by one trial solve)."""
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}({self.name!r})"


def check_answer(qp: QPData, ans: QPAnswer) -> QPAnswer:
    """Fill in the residuals of ``ans`` from the QP data; mark non-finite answers not found.

    Primal residual: the largest bound violation; dual residual: ``||P x + q - C^T lam - z||``;
    complementarity: the largest ``|multiplier| * slack`` on the side the multiplier acts on (a
    positive one on the lower side, a negative one on the upper side; one acting on an infinite
    side, a sign error, counts as ``|multiplier|``); all in the max-norm. Missing multipliers
    are taken as zero (which then shows in the dual residual).
    """
    n, m = qp.n, qp.m
    x = ans.x
    if not ans.found or x is None or x.shape != (n,):
        ans.found = False
        return ans
    lam = ans.lam if ans.lam is not None and ans.lam.shape == (m,) else np.zeros(m)
    z = ans.z if ans.z is not None and ans.z.shape == (n,) else np.zeros(n)
    ans.lam, ans.z = lam, z
    # (ndarray.dot: the product of ``@`` without the matmul ufunc's dispatch; a non-finite x
    # makes the residuals non-finite: tested below)
    r = qp.P.dot(x)
    r += qp.q
    r -= z
    if m:
        r -= qp.C.T.dot(lam)
    dual = float(_amax(np.abs(r, out=r)))
    vals = np.concatenate((x, qp.C.dot(x))) if m else x
    st = ans.stacked
    mult = st if st is not None and st.size == n + m and z.base is st and lam.base is st \
        else (np.concatenate((z, lam)) if m else z)
    ans.stacked = mult  # (now always [z; lam], for the caller's KKT test)
    s_lo = vals - qp.lo
    s_up = qp.up - vals
    prim = -min(float(_amin(s_lo)), float(_amin(s_up)), 0.0)
    comp = complementarity(mult, s_lo, s_up)
    if not (math.isfinite(dual) and math.isfinite(comp) and math.isfinite(prim)):
        ans.found = False
        return ans
    ans.primal_residual, ans.complementarity, ans.dual_residual = prim, comp, dual
    return ans


def acceptable(qp: QPData, ans: QPAnswer, tol: float) -> bool:
    """Whether ``ans`` solves ``qp`` to the relative tolerance ``tol`` (checked from the data).

    Each residual of :func:`check_answer` is compared with ``tol`` times the size of what it
    balances: the primal one with ``1 + ||x||``, the dual one with ``1 +`` the largest of
    ``|q|, |P x|, |C^T lam|, |z|``, the complementarity with ``(1 + ||x||)(1 + ||mult||)``.
    """
    check_answer(qp, ans)
    if not ans.found:
        return False
    prim, dual, comp = ans.primal_residual, ans.dual_residual, ans.complementarity
    if prim <= tol and dual <= tol and comp <= tol:  # every scale is >= 1
        return True
    x, lam, z = ans.x, ans.lam, ans.z
    assert x is not None and lam is not None and z is not None  # (check_answer set them)
    xs = 1.0 + float(np.abs(x).max())
    ms = 1.0 + max(float(np.abs(z).max()), float(np.abs(lam).max(initial=0.0)))
    ds = 1.0 + float(np.abs(np.concatenate((qp.q, qp.P @ x, qp.C.T @ lam, z))).max())
    return prim <= tol * xs and dual <= tol * ds and comp <= tol * ms * xs


def gather_map(parts: list[Any], derive: Any) -> tuple[np.ndarray, np.ndarray, np.ndarray, tuple]:
    """How a matrix derived from the sparse matrices ``parts`` by selecting, stacking or
    transposing their entries (``derive(*parts')``, never summing two) takes its data from them:
    the derived matrix's CSC ``(perm, indices, indptr, shape)``, its data being
    ``np.concatenate([M.data for M in parts])[perm]`` (sorted indices).

    The structure-reusing backends compute it once per pattern, after which each QP's matrix
    is one gather (no sparse slicing, no sort); entries are tagged, so explicit zeros are kept.
    """
    import scipy.sparse as sp

    tagged, start = [], 1
    for M in parts:
        tags = np.arange(start, start + M.nnz, dtype=float)
        tagged.append(type(M)((tags, M.indices, M.indptr), shape=M.shape))
        start += M.nnz
    D = sp.csc_matrix(derive(*tagged))
    D.sort_indices()
    return D.data.astype(np.int64) - 1, D.indices.copy(), D.indptr.copy(), D.shape
def same_pattern(M: Any, key: Any) -> bool:
    """Whether the sparse ``M`` has the pattern ``key = (shape, indptr, indices)``."""
    return key is not None and M.shape == key[0] and np.array_equal(M.indptr, key[1]) \
        and np.array_equal(M.indices, key[2])


def pattern_key(M: Any) -> tuple:
    """``(shape, indptr, indices)`` of the sparse ``M`` (copies), for :func:`same_pattern`."""
    return (M.shape, M.indptr.copy(), M.indices.copy())
