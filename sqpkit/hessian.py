"""Hessian strategies of the Lagrangian: one small interface, three strategies.

Every strategy (:class:`HessianStrategy`) makes the QP's matrix at an iterate, updates itself
after a step, and states its restart rules; the loop asks it and never tests which it is.

* :class:`BFGS` - Powell-damped BFGS (Nocedal & Wright 2006, Procedure 18.2), positive definite
  by construction.
* :class:`SR1` - symmetric rank-one with the skipping rule of N&W eq. (6.26); may be indefinite,
  so the matrix handed to the QP is made positive definite by :func:`convexify`.
* :class:`Exact` (``hessian='exact'``) - the user's Hessian of the Lagrangian, made safe for
  the QP by :func:`convexify` (eigenvalues modified only where they are below ``delta``, so a
  positive definite Hessian is used as is and fast local convergence is kept).
"""

from __future__ import annotations

import abc
import copy
import math
from typing import TYPE_CHECKING, Any, Literal

import numpy as np
import scipy.sparse as sp
from scipy.linalg.lapack import dpotrf

from .exceptions import InvalidOptionError
from .kkt import _amax

if TYPE_CHECKING:
    from .derivatives import Evaluator
    from .state import Iterate

__all__ = ["HessianStrategy", "HessianApproximation", "BFGS", "SR1", "Exact", "BlockBFGS",
           "convexify", "make_hessian", "structure_blocks"]

#: Powell's damping threshold: keep s^T r >= 0.2 s^T B s (N&W eq. 18.15).
POWELL_DAMPING = 0.2
#: SR1 skipping rule: skip unless |s^T (y - B s)| >= r ||s|| ||y - B s|| (N&W eq. 6.26).
SR1_SKIP = 1e-8
#: Curvatures s^T B s, s^T y at or below this are treated as zero (the update would overflow).
TINY = 1e-280
#: Smallest eigenvalue allowed in the QP's Hessian, relative to its largest one (and absolute).
CONVEXIFY_REL = 1e-8
CONVEXIFY_ABS = 1e-10
#: Restart rule (ours, after SLSQP's and NLPQL's restart of B when the line search stalls):
#: the quasi-Newton matrix is reset to its diagonal after RESET_AFTER consecutive steps shorter
#: than RESET_ALPHA, and once when the line search fails.
RESET_ALPHA = 1e-3
RESET_AFTER = 5
#: Floor of the diagonal kept by a reset, relative to its largest entry (and absolute): keeps
#: the reset matrix positive definite and its condition number below 1e8.
RESET_FLOOR_REL = 1e-8
RESET_FLOOR_ABS = 1e-12
#: A Hessian without any curvature (every entry zero: a linear objective at zero multipliers,
#: as at the first iterate of a cold start) is handed to the QP as :func:`convexify` makes it,
#: the floor ``CONVEXIFY_ABS * I``: the LP step, right where the constraints bound it. Where they
#: do not, that step is ~1e10 long and the line search fails along it (CATENARY's first step);
#: then the zero Hessian's matrix becomes ``ZERO_SHIFT_FIRST * I`` (IPOPT's first ``delta_w``,
#: Wächter & Biegler 2006, section 3.1), at least ZERO_SHIFT_GROWTH times the shift that failed
#: (the sparse path's corrections give a zero Hessian 1e-3 * I), and the iterate is tried again,
#: the shift times ZERO_SHIFT_GROWTH after each further failure, at most ZERO_SHIFT_TRIES times in
#: a solve; the shift is kept for the solve's later zero Hessians (ours, after SLSQP's restart of
#: its matrix when the line search fails).
ZERO_SHIFT_FIRST = 1e-4
ZERO_SHIFT_GROWTH = 100.0
ZERO_SHIFT_TRIES = 8
#: The sparse inertia correction of a problem whose QPs are all equality-only
#: (:func:`_equality_only`): the augmentation ``rho`` without the general bound
#: :data:`sqpkit.sparse.AUGMENT_RHO_MAX` (only the ratio schedule's,
#: :data:`sqpkit.sparse.AUGMENT_MAX`), and the positive-definiteness test's smallest pivot at
#: EQUALITY_PIVOT_TOL (about 45 rounding units) times the largest diagonal entry, not
#: :data:`sqpkit.sparse.PIVOT_TOL` (1e-12). Both general values protect the interior-point and
#: active-set backends, which fail on larger rho or nearly singular matrices (the robot arm);
#: an equality-only QP is solved through its KKT matrix (:class:`sqpkit.qp.kkt_.EqualityKKT`),
#: whose solution is the same for every rho (the linear term cancels the augmentation on the
#: rows) and whose answer is checked. By Finsler's lemma the rho that makes ``H + rho A^T A``
#: positive definite grows as the reduced Hessian's smallest eigenvalue falls, which it does
#: with the mesh; then the reduced pivots (of that eigenvalue's size) fall below 1e-12 rho.
#: Measured on the hanging chain (ratio schedule, ||H||_inf = 6e-4 to 8e-5): with the general
#: values a shift of 1e-3 to 8e-2 ||H|| at every iteration, linear convergence, and SUCCESS
#: 9.1e-6 (nh = 1600), 3.5e-5 (3200) above IPOPT's optimum; with these, Newton steps and
#: 3.7e-10, 5.7e-11, 4.9e-10 (1600, 3200, 6400; 1e-13 left 2.3e-7 at 3200).
EQUALITY_RHO_MAX = math.inf
EQUALITY_PIVOT_TOL = 1e-14
#: A quasi-Newton matrix with a diagonal entry above this has diverged (ours: SNOPT's
#: "Unbounded step size" 1e18 as the scale of nonsense): it is restarted from the identity
#: before it reaches the QP backend.
QN_DIVERGED = 1e18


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


class HessianStrategy(abc.ABC):
    """How the QP's matrix ``B`` is made and kept during one solve.

    A strategy object is copied for each solve (:func:`make_hessian`), so it may keep state.
    """

    #: whether the strategy uses the problem's exact Hessian of the Lagrangian
    exact: bool = False

    @abc.abstractmethod
    def initialize(self, n: int, B0: np.ndarray | None = None) -> None:
        """Start a solve of ``n`` variables (``B0``: a warm-start matrix, or None)."""

    @abc.abstractmethod
    def matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray) -> np.ndarray | None:
        """The QP's matrix at ``it`` with row multipliers ``lam`` (positive definite), or None
        when it cannot be formed (a non-finite exact Hessian)."""

    def update_from(self, old: Iterate, new: Iterate, lam: np.ndarray) -> None:
        """After the step ``old -> new``: learn from the change in the Lagrangian gradient at
        the new multipliers ``lam`` (quasi-Newton); nothing for an exact Hessian."""
        return None

    @staticmethod
    def lagrangian_change(old: Iterate, new: Iterate, lam: np.ndarray) -> np.ndarray:
        """``y = grad L(new) - grad L(old)`` at the multipliers ``lam`` (sqpkit's convention,
        ``grad L = g - J^T lam``), in one product: the ``y`` of a quasi-Newton update."""
        return new.g - old.g - (new.J - old.J).T @ lam if lam.size else new.g - old.g

    def restart_after_failed_search(self, all_nonfinite: bool) -> bool:
        """The line search failed: restart and return True if a restart may help (once per
        failure streak); ``all_nonfinite`` says every trial point was non-finite."""
        return False

    def note_step(self, alpha: float) -> None:
        """An accepted step of length ``alpha`` (the short-step restart rule)."""
        return None

    def expects_restart(self, alpha: float) -> bool:
        """Whether a step of length ``alpha`` is put down to a poor matrix that a restart will
        mend (such steps do not count towards the stall test)."""
        return False

    def warm_matrix(self) -> np.ndarray | None:
        """The matrix to hand the next solve (``result.state.B``), or None."""
        return None


class Exact(HessianStrategy):
    """The problem's exact Hessian of the Lagrangian, made positive definite for the QP by
    :func:`convexify` (left untouched where it already is: Newton steps near a strict local
    minimum)."""

    exact = True

    #: How the sparse path makes the Hessian positive definite: 'classic' (equality rows,
    #: then a shift of about max|diag H|: :func:`~sqpkit.sparse.convexify_sparse_classic`) or
    #: 'inertia' (active rows with their linear term, IPOPT-like small shifts, least-squares
    #: first multipliers: :class:`~sqpkit.sparse.InertiaCorrection`).
    CORRECTIONS = ("classic", "inertia")

    def __init__(self, correction: str = "classic") -> None:
        if correction not in self.CORRECTIONS:
            raise InvalidOptionError(
                f"Exact(correction={correction!r}): choose from {self.CORRECTIONS}.")
        self.correction = correction
        self._correction: Any = None  # (the sparse path's InertiaCorrection, made per solve)
        self.zero_shift = 0.0  # (0: none yet; see ZERO_SHIFT_FIRST)
        self.n_zero_restarts = 0
        self._zero_used = 0.0  # (the shift of the last matrix when its Hessian was zero, else 0)

    def initialize(self, n: int, B0: np.ndarray | None = None) -> None:
        self._correction = None
        self.zero_shift = 0.0
        self.n_zero_restarts = 0
        self._zero_used = 0.0

    def matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray) -> Any:
        H = ev.hess_lagrangian(it.x, lam)
        zero = _no_curvature(H)
        M = self._matrix(ev, it, lam, H, zero)
        # (a scalar, no reference: the matrices' lifetimes are as without it)
        self._zero_used = float(np.max(M.diagonal(), initial=0.0)) if zero and M is not None \
            else 0.0
        return M

    def _matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray, H: Any, zero: bool) -> Any:
        if sp.issparse(H):  # the sparse path: convexified without densifying
            if self.zero_shift and zero:
                return self.zero_shift * sp.identity(H.shape[0], format="csc")
            return self._sparse_matrix(ev, it, lam, H)
        if not np.logical_and.reduce(np.isfinite(H), axis=None):
            return None
        if self.zero_shift and zero:
            return self.zero_shift * np.eye(H.shape[0])
        return convexify(H)

    def restart_after_failed_search(self, all_nonfinite: bool) -> bool:
        """A failed search along the step of a Hessian without curvature: raise its shift
        (:data:`ZERO_SHIFT_FIRST`) and try the iterate again; any other failure stands."""
        used, self._zero_used = self._zero_used, 0.0  # (the matrix was used * I)
        if not used or self.n_zero_restarts >= ZERO_SHIFT_TRIES:
            return False
        self.zero_shift = max(ZERO_SHIFT_FIRST, ZERO_SHIFT_GROWTH * used)
        self.n_zero_restarts += 1
        return True

    def _sparse_matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray, H: Any) -> Any:
        """The sparse path: the Hessian (at least-squares multipliers on a cold start's first
        iterate, :func:`~sqpkit.multipliers.first_multipliers`) made positive definite by the
        solve's :class:`~sqpkit.sparse.InertiaCorrection`."""
        from . import sparse as _sparse
        from .multipliers import first_multipliers

        if self.correction == "classic":
            if not np.logical_and.reduce(np.isfinite(H.data), axis=None):
                return None
            eq = ev.cl == ev.cu
            return _sparse.convexify_sparse_classic(H, it.J[eq] if eq.any() else None)
        again = False
        if self._correction is None:  # the first iterate (of a cold start: zero lam)
            self._correction = _sparse.InertiaCorrection(
                EQUALITY_RHO_MAX, EQUALITY_PIVOT_TOL) if _equality_only(ev) \
                else _sparse.InertiaCorrection()
            if lam.size and not lam.any():
                lam = first_multipliers(it.g, it.J, it.dlo, it.dup)
                again = bool(lam.any())
        if again:
            H = ev.hess_lagrangian(it.x, lam)
        if not np.logical_and.reduce(np.isfinite(H.data), axis=None):
            return None
        return self._correction(H, *_sparse.active_rows(it.J, it.dlo, it.dup, lam))

    def note_step(self, alpha: float) -> None:
        if self._correction is not None:  # (the sparse path)
            self._correction.note_step(alpha)


def _equality_only(ev: Evaluator) -> bool:
    """Whether every row of the problem is an equality and no variable has a finite bound:
    then every QP of the sparse path is equality-only and is solved through its KKT matrix
    (:class:`sqpkit.qp.kkt_.EqualityKKT`), which the size of the augmentation does not harm."""
    return ev.cl.size > 0 and bool(np.all(ev.cl == ev.cu)) and not np.isfinite(ev.lb).any() \
        and not np.isfinite(ev.ub).any()


def _no_curvature(H: Any) -> bool:
    """Whether the (dense or sparse) Hessian ``H`` has no nonzero entry (a dense one: its
    diagonal first, O(n), where a Hessian with curvature nearly always shows it)."""
    if sp.issparse(H):
        return not H.data.any()
    return not H.diagonal().any() and not H.any()


class _Restarts:
    """The quasi-Newton restart rules (RESET_ALPHA, RESET_AFTER), shared by every quasi-Newton
    strategy: the matrix is reset (:meth:`reset`) once when the line search fails, since a poor
    matrix is the usual cause, and after RESET_AFTER consecutive short steps."""

    n_resets: int
    _just_reset: bool
    _short_steps: int

    def reset(self) -> None:  # pragma: no cover - every strategy defines it
        raise NotImplementedError

    def restart_after_failed_search(self, all_nonfinite: bool) -> bool:
        if self._just_reset or all_nonfinite:
            return False
        self.reset()
        self._just_reset = True
        return True

    def note_step(self, alpha: float) -> None:
        self._just_reset = False
        self._short_steps = self._short_steps + 1 if alpha < RESET_ALPHA else 0
        if self._short_steps >= RESET_AFTER:
            self.reset()
            self._short_steps = 0

    def expects_restart(self, alpha: float) -> bool:
        return alpha < RESET_ALPHA and self.n_resets == 0



class HessianApproximation(_Restarts, HessianStrategy):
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
        self._just_reset = False
        self._short_steps = 0

    def initialize(self, n: int, B0: np.ndarray | None = None) -> None:
        """Start from ``B0`` (a warm start) or from the scaled identity."""
        if B0 is not None and B0.shape == (n, n):
            self.B = np.array(B0, dtype=float)
            self._first = False
        else:
            s = 1.0 if self.init_scale == "auto" else float(self.init_scale)
            self.B = s * np.eye(n)
            self._first = True
        self._just_reset = False
        self._short_steps = 0

    def reset(self) -> None:
        """Forget the accumulated curvature but keep each variable's scale: ``B = diag(B)``
        (floored), the restart SLSQP and NLPQL make when the line search stalls."""
        d = np.abs(np.diag(self.B))
        floor = max(RESET_FLOOR_REL * float(d.max(initial=0.0)), RESET_FLOOR_ABS)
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

    # -- the strategy interface --------------------------------------------------------------
    def matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray) -> np.ndarray | None:
        if not float(_amax(self.B.diagonal(), initial=0.0)) <= QN_DIVERGED:  # (NaN too)
            self.initialize(self.B.shape[0])
            self.n_resets += 1
        return self.qp_matrix()

    def update_from(self, old: Iterate, new: Iterate, lam: np.ndarray) -> None:
        self.update(new.x - old.x, self.lagrangian_change(old, new, lam))

    def warm_matrix(self) -> np.ndarray | None:
        return self.B.copy()


class BFGS(HessianApproximation):
    """Powell-damped BFGS update (N&W Procedure 18.2); ``B`` stays positive definite.

    Parameters
    ----------
    damping : float
        Powell's threshold (0.2 in N&W eq. 18.15). Set 0 for the undamped update with skipping.
    """

    def __init__(self, init_scale: float | Literal["auto"] = "auto",
                 damping: float = POWELL_DAMPING):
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
        if not np.isfinite(rs) or rs == 0 or \
                abs(rs) < self.skip * np.linalg.norm(s) * np.linalg.norm(r):
            return "skipped"
        if not math.isfinite(float(r @ r) / rs):
            return "skipped"  # overflow on a tiny step
        self.B = self.B + np.outer(r, r) / rs
        return "updated"

    def qp_matrix(self) -> np.ndarray:
        return convexify(self.B)


class BlockBFGS(_Restarts, HessianStrategy):
    """Partitioned (block-diagonal) Powell-damped BFGS for large sparse problems: one small
    dense BFGS matrix per block of variables, updated with that block's part of the step and of
    the change in the Lagrangian gradient (the approach of blockSQP: Janka, Kirches, Sager and
    Wächter 2016, "An SR1/BFGS SQP algorithm for nonconvex nonlinear programs with
    block-diagonal Hessian matrix", Math. Prog. Comp. 8; exact where the Hessian of the
    Lagrangian is block diagonal, as in multiple-shooting optimal control).

    The QP receives the block-diagonal matrix in sparse (CSC) form: memory ``sum b_k^2``.

    Parameters
    ----------
    blocks : int, sequence of index arrays, 'structure' or None
        A block size (consecutive variables), the blocks themselves (a partition of
        ``range(n)``), or 'structure' / None (the default): blocks from the constraint
        Jacobian's pattern (see :func:`structure_blocks`), decided when the solve starts. The
        sparse path's ``hessian='bfgs'`` is ``BlockBFGS(DEFAULT_BLOCK)``, one variable per
        block, a diagonal BFGS (each variable's own secant curvature, exact for a separable
        Lagrangian; measured better than the Jacobian's blocks on the bench's problems whose
        Hessian is not given, see :data:`DEFAULT_BLOCK`).
    damping : float
        Powell's threshold (as :class:`BFGS`).
    """

    def __init__(self, blocks: Any = None, damping: float = POWELL_DAMPING):
        if not 0.0 <= damping < 1.0:
            raise InvalidOptionError(f"damping must be in [0, 1); got {damping!r}.")
        if isinstance(blocks, str):
            if blocks != "structure":
                raise InvalidOptionError(
                    f"blocks={blocks!r}: give a block size, the blocks, 'structure' or None.")
            blocks = None
        self._detect = blocks is None  # (None and 'structure': the Jacobian's blocks)
        if blocks is not None and not isinstance(blocks, (int, np.integer)):
            blocks = [np.asarray(b, dtype=np.int64).reshape(-1) for b in blocks]
        elif isinstance(blocks, (int, np.integer)) and blocks < 1:
            raise InvalidOptionError(f"blocks={blocks!r}: a block size must be >= 1.")
        self.blocks = blocks
        self.damping = damping
        self.n_resets = 0
        self._groups: list[tuple[np.ndarray, np.ndarray]] = []  # (index (k, b), matrices (k,b,b))
        self._just_reset = False
        self._short_steps = 0
        self._first = True
        self._n = 0
        self.detected: list[np.ndarray] | None = None

    def use_structure(self, J: Any, n: int) -> None:
        """Blocks from the constraint Jacobian ``J`` (:func:`structure_blocks`) when none were
        given (``blocks=None`` or ``'structure'``)."""
        if self._detect:
            self.detected = structure_blocks(J, n)

    # -- set-up -------------------------------------------------------------------------------
    def initialize(self, n: int, B0: np.ndarray | None = None) -> None:
        self._n = n
        parts = self._partition(n)
        by_size: dict[int, list[np.ndarray]] = {}
        for p in parts:
            by_size.setdefault(p.size, []).append(p)
        self._groups = []
        warm = B0 is not None and B0.shape == (n, n)
        Bw = sp.csr_matrix(B0) if warm else None
        for b, ps in sorted(by_size.items()):
            idx = np.stack(ps)
            if Bw is not None:  # the warm start's diagonal blocks
                mats = np.stack([Bw[p][:, p].toarray() for p in ps])
            else:
                mats = np.broadcast_to(np.eye(b), (idx.shape[0], b, b)).copy()
            self._groups.append((idx, mats))
        self._first = not warm
        self._just_reset = False
        self._short_steps = 0

    def _partition(self, n: int) -> list[np.ndarray]:
        blocks = self.blocks if self.blocks is not None else getattr(self, "detected", None)
        if blocks is None:
            blocks = 1
        if isinstance(blocks, (int, np.integer)):
            return [np.arange(i, min(i + int(blocks), n)) for i in range(0, n, int(blocks))]
        seen = np.concatenate(blocks) if blocks else np.zeros(0, dtype=np.int64)
        if seen.size != n or not np.array_equal(np.sort(seen), np.arange(n)):
            raise InvalidOptionError(
                "BlockBFGS(blocks=...) must be a partition of range(n): every variable in "
                f"exactly one block (n = {n}).")
        return list(blocks)

    # -- the strategy ---------------------------------------------------------------------------
    def matrix(self, ev: Evaluator, it: Iterate, lam: np.ndarray) -> Any:
        for _, mats in self._groups:
            b = mats.shape[1]
            diag = mats[:, np.arange(b), np.arange(b)]
            if not float(np.abs(diag).max(initial=0.0)) <= QN_DIVERGED:  # (NaN too)
                self.initialize(self._n)
                self.n_resets += 1
                break
        return self._assemble()

    def _assemble(self) -> sp.csc_matrix:
        """The block-diagonal matrix, CSC."""
        rows, cols, vals = [], [], []
        for idx, mats in self._groups:
            b = idx.shape[1]
            rows.append(np.repeat(idx, b, axis=1).reshape(-1))
            cols.append(np.tile(idx, (1, b)).reshape(-1))
            vals.append(mats.reshape(-1))
        n = self._n
        if not rows:
            return sp.csc_matrix((n, n))
        return sp.csc_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(n, n))

    def update_from(self, old: Iterate, new: Iterate, lam: np.ndarray) -> None:
        y = self.lagrangian_change(old, new, lam)
        s = new.x - old.x
        first = self._first
        self._first = False
        # a block whose step is at rounding level against the whole step (a variable held at
        # a bound by an interior-point QP moves by ~1e-14) carries no curvature: its y is the
        # other blocks' coupling, and y/s would reach 1e15-1e18 (CUTEst CVXQP3)
        still = BLOCK_STEP_REL * float(np.max(np.abs(s), initial=0.0))
        for idx, mats in self._groups:
            S, Y = s[idx], y[idx]  # (k, b)
            sy = np.einsum("kb,kb->k", S, Y)
            moved = np.abs(S).max(axis=1) > still
            if first:  # N&W eq. (6.20) per block
                yy = np.einsum("kb,kb->k", Y, Y)
                scale = np.where((sy > 0) & (yy > 0) & moved,
                                 yy / np.where(sy > 0, sy, 1.0), 1.0)
                mats *= scale[:, None, None]
            BS = np.einsum("kij,kj->ki", mats, S)
            sBs = np.einsum("kb,kb->k", S, BS)
            ok = np.isfinite(sBs) & np.isfinite(sy) & (sBs > TINY) & moved
            damp = ok & (sy < self.damping * sBs)
            theta = np.where(damp, (1.0 - self.damping) * sBs / np.where(damp, sBs - sy, 1.0), 1.0)
            R = theta[:, None] * Y + (1.0 - theta)[:, None] * BS
            sr = np.einsum("kb,kb->k", S, R)
            ok &= sr > TINY
            if not ok.any():
                continue
            BSn = BS[ok] / np.sqrt(sBs[ok])[:, None]
            Rn = R[ok] / np.sqrt(sr[ok])[:, None]
            upd = mats[ok] - np.einsum("ki,kj->kij", BSn, BSn) + np.einsum("ki,kj->kij", Rn, Rn)
            good = np.all(np.isfinite(upd), axis=(1, 2))
            sel = np.flatnonzero(ok)[good]
            mats[sel] = upd[good]

    def reset(self) -> None:
        """Each block back to its diagonal (floored), as :meth:`HessianApproximation.reset`."""
        for _, mats in self._groups:
            b = mats.shape[1]
            d = np.abs(mats[:, np.arange(b), np.arange(b)])
            floor = np.maximum(RESET_FLOOR_REL * d.max(axis=1, initial=0.0), RESET_FLOOR_ABS)
            mats[...] = 0.0
            mats[:, np.arange(b), np.arange(b)] = np.maximum(d, floor[:, None])
        self.n_resets += 1

    def warm_matrix(self) -> Any:
        return None if not self._groups else self._assemble()


#: A block of :class:`BlockBFGS` is updated only when its step exceeds this fraction of the
#: whole step's max-norm (sqrt of the machine epsilon: below it the block's s is rounding).
BLOCK_STEP_REL = 1.4901161193847656e-08

#: Largest block :func:`structure_blocks` makes (ours: keeps a block's dense BFGS matrix small).
BLOCK_MAX = 64
#: The block size of the sparse path's ``hessian='bfgs'`` (``BlockBFGS(DEFAULT_BLOCK)``): 1, a
#: diagonal Powell-damped BFGS. Measured (sqpkit-bfgs, sparse path, default options) against
#: the Jacobian's blocks (``blocks='structure'``, at most BLOCK_MAX = 64): CUTEst (bench study
#: midsize) CVXQP2 SUCCESS in 39 iterations (was MAX_ITER 200), HAGER1 7 (31), DTOC3 2 (5),
#: CVXQP1 38 in 1.5 s (31 in 15.8 s), CVXQP3 19 in 0.4 s (20 in 3.1 s); COPS at nh = 50
#: robot 16 iterations (141), steering SUCCESS in 23 (MAX_ITER). A dense block learns one
#: secant direction per step, b^2 entries in all; a diagonal learns each variable's curvature
#: from every step (exact for a separable Lagrangian, as in these problems' objectives).
DEFAULT_BLOCK = 1


def structure_blocks(J: Any, n: int, block_max: int = BLOCK_MAX) -> list[np.ndarray]:
    """Blocks of variables from the constraint Jacobian's pattern: the connected components of
    "appear in the same row", each larger than ``block_max`` cut into consecutive pieces; a
    variable in no row is a block of its own. (A heuristic: give ``BlockBFGS(blocks=...)`` when
    the Hessian's blocks are known, e.g. the stages of an optimal-control problem.)"""
    from scipy.sparse.csgraph import connected_components

    A = sp.csr_matrix(J, dtype=bool) if J is not None and J.shape[0] else sp.csr_matrix((0, n))
    G = (A.T @ A).tocsr()
    _, labels = connected_components(G, directed=False)
    order = np.argsort(labels, kind="stable")
    cuts = np.flatnonzero(np.diff(labels[order])) + 1
    blocks: list[np.ndarray] = []
    for comp in np.split(order, cuts):
        comp = np.sort(comp)
        blocks += [comp[i:i + block_max] for i in range(0, comp.size, block_max)]
    return blocks


def make_hessian(spec: Any, sparse: bool = False) -> HessianStrategy:
    """A fresh strategy for one solve from ``'bfgs'``, ``'sr1'``, ``'exact'`` or an instance
    (copied: a strategy keeps state during a solve). On the sparse path ``'bfgs'`` is the
    partitioned :class:`BlockBFGS`."""
    if isinstance(spec, HessianStrategy):
        if sparse and isinstance(spec, HessianApproximation):
            raise InvalidOptionError(
                f"hessian={spec!r} keeps a dense n x n matrix; the sparse path takes "
                "'exact', 'bfgs' (partitioned: sqpkit.BlockBFGS) or a sqpkit.BlockBFGS(...).")
        return copy.deepcopy(spec)
    if spec in ("bfgs", None):
        return BlockBFGS(DEFAULT_BLOCK) if sparse else BFGS()
    if spec == "sr1":
        if sparse:
            raise InvalidOptionError(
                "hessian='sr1' has no sparse form; on the sparse path use 'exact' or 'bfgs' "
                "(partitioned BFGS), or sparse=False.")
        return SR1()
    if spec == "exact":
        return Exact()
    raise InvalidOptionError(
        f"hessian={spec!r} is not understood; use 'bfgs', 'sr1', 'exact' or an instance of "
        "sqpkit.BFGS / sqpkit.SR1 / sqpkit.Exact."
    )
