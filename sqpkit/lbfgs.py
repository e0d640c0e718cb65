"""Limited-memory BFGS for large problems without constraint rows: the compact representation
and the strategy that keeps it.

The matrix is never formed. With the last ``k <= memory`` pairs ``s_i = x_{i+1} - x_i`` and
``y_i`` (the change of the Lagrangian gradient, Powell-damped) as the rows of ``S`` and ``Y``,
the L-BFGS matrix with ``B0 = delta I`` is (Byrd, Nocedal & Schnabel 1994, "Representations of
quasi-Newton matrices and their use in limited memory methods", Math. Prog. 63, eq. 3.5;
Nocedal & Wright 2006, eq. 7.24)::

    B = delta I - W M W^T,   W = [delta S^T, Y^T]  (n x 2k),
    M^{-1} = [[delta S S^T, L], [L^T, -D]]          (2k x 2k)

with ``D = diag(s_i^T y_i)`` and ``L`` the strictly lower triangle of ``S Y^T``. A product
``B v`` costs O(kn); the inverse of a principal submatrix ``B_FF`` (the free variables of a
bound-constrained step) follows from the Sherman-Morrison-Woodbury formula, as in L-BFGS-B
(Byrd, Lu, Nocedal & Zhu 1995, eq. 5.11), in O(k^2 |F|). Memory: O(kn), no n x n array.

The step itself (the bound-constrained QP with this matrix) is :mod:`sqpkit.boxqp`'s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING, Any

import numpy as np
from scipy.linalg import lapack

from .exceptions import InvalidOptionError
from .hessian import POWELL_DAMPING, TINY, HessianStrategy, _Restarts

if TYPE_CHECKING:
    from .derivatives import Evaluator
    from .kkt import KKT
    from .options import SQPOptions
    from .problem import Problem
    from .state import Iterate

__all__ = ["LBFGS", "CompactBFGS", "LBFGS_MEMORY", "LBFGS_MAX_ITER", "LBFGS_STALL_ITER",
           "limited_memory_strategy", "budgets"]

#: Pairs kept (N&W 2006, section 7.2: "values of m between 3 and 20" are typical; 10 is the
#: default of L-BFGS-B, Zhu, Byrd, Lu & Nocedal 1997, and of scipy's L-BFGS-B ``maxcor``).
LBFGS_MEMORY = 10
#: The iteration budget of ``max_iter=None`` on the limited-memory path (between IPOPT's default
#: ``max_iter``, 3000, and SciPy's L-BFGS-B's, 15 000): measured on ``sqpkit.testing.cutest``,
#: the L-BFGS runs that converge take up to ~3400 iterations there (GENROSE 493, FLETCHCR 1000,
#: NONDQUAR 3388, whose minimiser is singular: SciPy's L-BFGS-B, memory 10 and a Wolfe search,
#: takes 3424 to its gtol 1e-6).
LBFGS_MAX_ITER = 10000
#: ``stall_iter=None`` on the limited-memory path: L-BFGS's optimality measure falls unevenly,
#: so 3 iterations without halving it are no evidence of a stall (measured on
#: ``sqpkit.testing.cutest``: with 3 / 10 / 30, 0 / 0 / 3 of FLETCHCR, TRIDIA and BDQRTIC,
#: which stopped SMALL_STEP with the optimality measure at 2-30x ``tol``, pass the KKT test).
LBFGS_STALL_ITER = 30


class CompactBFGS:
    """The compact L-BFGS matrix ``B = delta I - W M W^T`` (see the module docstring), shape
    (n, n) as an operator: ``B @ v``, ``v @ B`` and :meth:`solve_free`; never densified.

    The pairs are held interleaved, ``Z = [s_0; y_0; s_1; y_1; ...]`` (2k x n), with their Gram
    matrix ``G = Z Z^T``; then ``W^T = E Z`` (columns of W reordered alike) with
    ``E = diag(delta, 1, delta, 1, ...)``, and every product is two passes over ``Z``.

    Parameters
    ----------
    delta : float
        The scale of ``B0 = delta I`` (> 0).
    Z : ndarray, shape (2k, n)
        The pairs, oldest first, interleaved (``s_i^T y_i > 0``).
    G : ndarray, shape (2k, 2k)
        ``Z Z^T``.
    """

    __array_ufunc__ = None  # ndarray @ CompactBFGS defers to __rmatmul__

    def __init__(self, delta: float, Z: np.ndarray, G: np.ndarray):
        self.delta, self.Z, self.G = float(delta), Z, G
        self.k = k = Z.shape[0] // 2
        self.shape = (Z.shape[1], Z.shape[1])
        self.E = E = np.ones(2 * k)
        E[::2] = self.delta
        # M^{-1} of N&W eq. (7.24), interleaved: delta S S^T on (even, even), L (pair i > pair
        # j) on (even i, odd j) and its transpose, -D on the odd diagonal
        low, ss = _masks(k)
        Minv = G * (self.delta * ss + low)
        odd = np.arange(1, 2 * k, 2)
        Minv[odd, odd] = -G.diagonal(1)[::2]
        self.Minv = Minv
        self._EE = np.multiply.outer(E, E)
        #: ``E M E`` (so that ``B v = delta v - Z^T (E M E) Z v``), made when first used: the
        #: unconstrained step needs only :meth:`solve_free`'s matrix
        self._eme: np.ndarray | None = None
        #: :meth:`solve_free`'s inner matrix with every variable free (made when first used)
        self._full: np.ndarray | None = None

    @property
    def _EME(self) -> np.ndarray:
        if self._eme is None:
            self._eme = _inverse(self.Minv) * self._EE if self.k else self.Minv
        return self._eme

    def matvec(self, v: np.ndarray) -> np.ndarray:
        """``B v`` in O(kn)."""
        if not self.k:
            return self.delta * v
        return self.delta * v - (self._EME @ (self.Z @ v)) @ self.Z

    def __matmul__(self, v: Any) -> np.ndarray:
        return self.matvec(np.asarray(v, dtype=float))

    def __rmatmul__(self, v: Any) -> np.ndarray:  # (B symmetric)
        return self.matvec(np.asarray(v, dtype=float))

    def diagonal(self) -> np.ndarray:
        """``diag(B)`` in O(k^2 n)."""
        if not self.k:
            return np.full(self.shape[0], self.delta)
        return self.delta - np.einsum("in,ij,jn->n", self.Z, self._EME, self.Z)

    def _inner(self, G: np.ndarray) -> np.ndarray:
        """``E K^{-1} E / delta^2`` with ``K = M^{-1} - E G E / delta`` (``G``: the free
        variables' Gram matrix ``Z_F Z_F^T``)."""
        d, EE = self.delta, self._EE
        return _inverse(self.Minv - G * EE / d) * EE / (d * d)

    def solve_free(self, free: np.ndarray, r: np.ndarray) -> np.ndarray:
        """``B_FF^{-1} r`` for the free variables ``free`` (a boolean mask) and ``r`` of
        length ``free.sum()``: ``(1/delta) r + (1/delta^2) W_F (M^{-1} - W_F^T W_F / delta)^{-1}
        W_F^T r`` (Sherman-Morrison-Woodbury; Byrd, Lu, Nocedal & Zhu 1995, eq. 5.11)."""
        if not self.k:
            return r / self.delta
        nf = int(np.count_nonzero(free))
        if nf == free.size:
            return self.solve(r)
        Z = self.Z[:, free]
        if nf > free.size // 2:  # Z_F Z_F^T = G - Z_A Z_A^T: the smaller side
            Za = self.Z[:, ~free]
            inner = self._inner(self.G - Za @ Za.T)
        else:
            inner = self._inner(Z @ Z.T)
        return r / self.delta + (inner @ (Z @ r)) @ Z

    def solve(self, r: np.ndarray) -> np.ndarray:
        """``B^{-1} r`` (every variable free): the stored Gram matrix, O(k^2) once, O(kn)."""
        if not self.k:
            return r / self.delta
        if self._full is None:
            self._full = self._inner(self.G)
        return r / self.delta + (self._full @ (self.Z @ r)) @ self.Z


def _inverse(A: np.ndarray) -> np.ndarray:
    """The inverse of a small (2k x 2k) matrix by LAPACK's LU (``getrf``/``getri``: a third of
    ``numpy.linalg.inv``'s call overhead at this size), or its pseudo-inverse when it is
    singular (pairs nearly dependent), so a product with it is never NaN or an exception."""
    lu, piv, info = _getrf(A)
    if info == 0:
        inv, info = _getri(lu, piv)
        if info == 0 and _all(_isfinite(inv), axis=None):  # (without ndarray.all's wrapper)
            return inv
    return np.linalg.pinv(A)


_getrf, _getri = lapack.dgetrf, lapack.dgetri
_all, _isfinite = np.logical_and.reduce, np.isfinite

_MASKS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _masks(k: int) -> tuple[np.ndarray, np.ndarray]:
    """0/1 masks of the interleaved ``M^{-1}``: ``L`` (even row of pair i, odd column of pair
    j < i) with its transpose, and the (even, even) ``S S^T`` block."""
    if k not in _MASKS:
        pair = np.arange(2 * k) // 2
        even = np.arange(2 * k) % 2 == 0
        low = (even[:, None] & ~even[None, :] & (pair[:, None] > pair[None, :])).astype(float)
        _MASKS[k] = (low + low.T, (even[:, None] & even[None, :]).astype(float))
    return _MASKS[k]


class LBFGS(_Restarts, HessianStrategy):
    """Limited-memory Powell-damped BFGS in compact form (Byrd, Nocedal & Schnabel 1994) for
    large problems whose only constraints are bounds: memory and work per iteration O(kn).

    The QP's matrix is a :class:`CompactBFGS`; the step is the bound-constrained QP solved by
    :class:`sqpkit.boxqp.BoxQPSolver` (no QP backend receives it). The damping is Powell's
    (N&W Procedure 18.2, as :class:`~sqpkit.BFGS`), so every kept pair has ``s^T y > 0`` and
    ``B`` stays positive definite; ``delta = y^T y / s^T y`` of the newest pair (N&W eq. 7.20,
    the inverse of its ``gamma_k``). The restart rules are those of every quasi-Newton
    strategy (:class:`~sqpkit.BFGS`): a reset forgets the pairs and keeps ``delta``.

    Parameters
    ----------
    memory : int
        Pairs kept (default :data:`LBFGS_MEMORY`).
    damping : float
        Powell's threshold (0.2, N&W eq. 18.15); 0 for the undamped update with skipping.
    """

    def __init__(self, memory: int = LBFGS_MEMORY, damping: float = POWELL_DAMPING):
        if isinstance(memory, bool) or not isinstance(memory, (int, np.integer)) or memory < 1:
            raise InvalidOptionError(f"LBFGS(memory={memory!r}): must be an integer >= 1.")
        if not 0.0 <= damping < 1.0:
            raise InvalidOptionError(f"LBFGS(damping={damping!r}): must be in [0, 1).")
        self.memory, self.damping = int(memory), float(damping)
        self.n_resets = self.n_updates = self.n_damped = self.n_skipped = 0
        self._just_reset = False
        self._short_steps = 0
        self._n = 0
        self.delta = 1.0
        self._first = True
        self._clear()

    def _clear(self) -> None:
        #: the pairs interleaved (rows 2i, 2i+1: s_i, y_i) in a buffer of ``memory`` pairs,
        #: the first ``k`` in use, and their Gram matrix
        self._Z = np.empty((2 * self.memory, self._n))
        self._G = np.empty((2 * self.memory, 2 * self.memory))
        self.k = 0
        self._B: CompactBFGS | None = None

    def initialize(self, n: int, B0: Any = None) -> None:
        """Start with no pairs and ``B0 = I`` (a dense warm-start matrix is not used: the
        pairs are the state)."""
        self._n = n
        self.delta = 1.0
        self._first = True
        self._just_reset = False
        self._short_steps = 0
        self._clear()

    def reset(self) -> None:
        """Forget the pairs, keep the scale ``delta``."""
        self._clear()
        self.n_resets += 1

    def compact(self) -> CompactBFGS:
        """The current matrix."""
        if self._B is None:
            k2 = 2 * self.k
            # (copies: _append shifts the buffers in place, and a matrix handed out, e.g. a
            # Step's B, must stay the one it was)
            self._B = CompactBFGS(self.delta, self._Z[:k2].copy(), self._G[:k2, :k2].copy())
        return self._B

    def matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray) -> Any:
        return self.compact()

    def update_from(self, old: Iterate, new: Iterate, lam: np.ndarray) -> None:
        self.update(new.x - old.x, self.lagrangian_change(old, new, lam))

    def update(self, s: np.ndarray, y: np.ndarray) -> str:
        """Add the pair ``(s, y)``, Powell-damped against the current matrix; returns
        'updated', 'damped' or 'skipped'."""
        if self._first:  # scale B0 = delta I first (N&W eq. 6.20), as the dense BFGS does, so
            # that the first pair is damped against a matrix of the problem's scale
            self._first = False
            sy, yy = float(s @ y), float(y @ y)
            if sy > 0.0 and math.isfinite(yy / sy) and yy > 0.0:
                self.delta = yy / sy
                self._B = None
        Bs = self.compact().matvec(s)
        sBs, sy = float(s @ Bs), float(s @ y)
        if not (math.isfinite(sBs) and math.isfinite(sy)) or sBs <= TINY:
            self.n_skipped += 1
            return "skipped"
        what = "updated"
        if sy < self.damping * sBs:  # N&W eq. (18.14)-(18.15)
            theta = (1.0 - self.damping) * sBs / (sBs - sy)
            y = theta * y + (1.0 - theta) * Bs
            sy = float(s @ y)
            what = "damped"
        yy = float(y @ y)
        if sy <= TINY or not math.isfinite(yy / sy):
            self.n_skipped += 1
            return "skipped"
        self._append(s, y)
        self.delta = yy / sy
        self.n_updates += 1
        self.n_damped += what == "damped"
        return what

    def _append(self, s: np.ndarray, y: np.ndarray) -> None:
        """Add a pair (dropping the oldest beyond ``memory``) and update the Gram matrix by
        two rows and columns: O(kn)."""
        Z, G = self._Z, self._G
        if self.k == self.memory:
            Z[:-2] = Z[2:]
            G[:-2, :-2] = G[2:, 2:]
            self.k -= 1
        k2 = 2 * self.k
        Z[k2], Z[k2 + 1] = s, y
        P = Z[:k2 + 2] @ Z[k2:k2 + 2].T  # (2k + 2, 2)
        G[:k2 + 2, k2:k2 + 2] = P
        G[k2:k2 + 2, :k2 + 2] = P.T
        self.k += 1
        self._B = None

    def warm_matrix(self) -> None:
        return None


#: ``limited_memory='auto'`` takes L-BFGS from this many variables (measured by ``python -m
#: bench study quadratics``: below it the dense BFGS step costs under 2 ms and its
#: iterations are fewer; the test catalogue (n <= 15) and the default DMPC problem (n = 30)
#: stay on the dense path).
LBFGS_AUTO_MIN_N = 100


def limited_memory_strategy(spec: Any, opt: SQPOptions, problem: Problem,
                            warm_B: Any = None, qp_explicit: bool = False) -> LBFGS | None:
    """The :class:`LBFGS` strategy of a solve, or None for the others: an :class:`LBFGS`
    instance, or ``hessian='bfgs'`` under option ``limited_memory`` (True; or 'auto' with
    ``n >= LBFGS_AUTO_MIN_N`` unless ``sparse=True`` was asked for, which keeps its
    partitioned BFGS, or the warm start carries an n x n matrix ``warm_B``, which keeps the
    dense BFGS it came from, or a ``qp_solver`` was chosen (``qp_explicit``), whose QPs the
    user asked for) on a problem without constraint rows."""
    import copy

    if isinstance(spec, LBFGS):
        chosen: LBFGS | None = copy.deepcopy(spec)
    elif spec in ("bfgs", None) and (opt.limited_memory is True or (
            opt.limited_memory == "auto" and opt.sparse is not True and warm_B is None
            and not qp_explicit and problem.n >= LBFGS_AUTO_MIN_N and not problem.blocks)):
        chosen = LBFGS(opt.lbfgs_memory)
    else:
        return None
    if problem.blocks:
        raise InvalidOptionError(
            "the limited-memory BFGS path (hessian=sqpkit.LBFGS(...) or limited_memory=True) "
            f"takes only bounds; this problem has {len(problem.blocks)} constraint blocks. Use "
            "hessian='bfgs' with limited_memory=False, or the sparse path (sparse=True).")
    return chosen


def budgets(opt: SQPOptions, limited: bool) -> tuple[int, int]:
    """``(max_iter, stall_iter)`` of a solve: the options, or where they are None, the path's
    defaults (:data:`LBFGS_MAX_ITER`, :data:`LBFGS_STALL_ITER` on the limited-memory path,
    ``limited``; ``DEFAULT_MAX_ITER``, ``DEFAULT_STALL_ITER`` elsewhere)."""
    from .options import DEFAULT_MAX_ITER, DEFAULT_STALL_ITER

    max_iter = opt.max_iter if opt.max_iter is not None else \
        LBFGS_MAX_ITER if limited else DEFAULT_MAX_ITER
    stall_iter = opt.stall_iter if opt.stall_iter is not None else \
        LBFGS_STALL_ITER if limited else DEFAULT_STALL_ITER
    return int(max_iter), int(stall_iter)


def start(ev: Evaluator, kkt: KKT) -> Iterate:
    """The first iterate on the limited-memory path: evaluated on the evaluator's sparse path
    (every later phase then takes its nnz-following branch: the multiplier re-estimate's
    sparse least squares instead of a dense identity)."""
    from .state import Iterate

    ev.use_sparse(True)
    return Iterate.at(ev, kkt, ev.x0)


def subproblem_solver(opt: SQPOptions) -> Any:
    """The step solver of the limited-memory path (:class:`sqpkit.boxqp.BoxQPSolver`)."""
    from .boxqp import BoxQPSolver

    return BoxQPSolver(opt.qp_check_tol)
