"""Batched local solves: the robots' local problems of one step solved together as one NLP.

With the synchronous exchange every robot's local problem at step k uses only what the others
sent at step k (their predictions under the shifted plans), never what another robot computes
at step k: the problems of one step are independent. :class:`BatchSolver` solves them together
as **one** ``sqpkit.Problem`` (``solver.batch``: the in-process simulation's default where
the settings allow it, see :func:`batch_obstacle`):

* variables: the stacked local variables ``x = [x_1; ...; x_R]`` (``R`` robots, ``3 Np`` each);
* objective: the sum of the local costs; gradient: the stacked local gradients;
* constraints: the local collision rows stacked (block-diagonal Jacobian), bounds stacked;
* Hessian: block diagonal. With ``solver.hessian`` ``'bfgs'`` or ``'sr1'`` one quasi-Newton
  matrix per robot (:class:`BlockQuasiNewton`; BFGS blocks of one size are kept as one
  (R, b, b) array and updated together), each updated with its robot's part of the step and
  of the change in the Lagrangian gradient, which (the Jacobian being block diagonal) is the
  robot's own: the quasi-Newton model of each robot is the one its own solve would build. With
  ``'exact'`` or ``'gauss-newton'`` each robot's own second derivatives
  (:class:`BlockHessian`, evaluated for all robots at once), each block made positive
  definite on its own as sqpkit does a robot's matrix;
* the QP: separable, solved block by block by DAQP (:class:`BlockQP`);

So sqpkit's per-iteration and per-solve Python overhead is paid once per step instead of once
per robot. What is shared is the SQP's globalisation: one line-search step length, one merit
penalty, one iteration count for the batch; the iterates therefore differ from the per-robot
solves', the solutions agree to the KKT tolerance.

Honesty rules:

* **Per-robot KKT test.** A batch that ends ``SUCCESS`` passed the KKT test of the stacked
  problem, whose scale is the largest robot gradient. Each robot's part is therefore tested
  again on its own (the residuals of :func:`sqpkit.kkt_residuals` at its own point, with its
  own multipliers, reduced per robot, :meth:`BatchProblem.robot_kkts`; against the same ``tol``
  and ``constraint_tol``), exactly the test its own solve would pass.
* **Fallback.** A robot whose part fails that test (or all of them, when the batch fails or
  raises) is solved again on its own by its robot's local solver, from the same initial guess
  and warm start it would have had; counted per robot (``SimulationResult.batch_fallback``,
  ``metrics['batch']``) and never silent. In real-time mode a batch that stops on its
  iteration budget hands each robot its part, as a per-robot solve would (the controller
  applies it if it is feasible).
* **Timing.** The batch solve's time is shared out equally among its robots (the per
  robot-step time of the log); a robot solved again on its own adds its own solve's time.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Optional, Sequence

import daqp
import numpy as np
import sqpkit
from sqpkit.hessian import (CONVEXIFY_ABS, CONVEXIFY_REL, POWELL_DAMPING, QN_DIVERGED,
                             RESET_ALPHA, RESET_FLOOR_ABS, RESET_FLOOR_REL, TINY, _Restarts,
                             convexify)
from sqpkit.qp import QPAnswer, QPData
from sqpkit.qp.daqp_ import DAQP_INF, SENSE_EQUALITY, DaqpBackend

from .cost import _lower, _qmax
from .errors import ConfigError
from .model import _mask
from .problem import LocalProblem, _box

__all__ = ["BlockQuasiNewton", "BlockHessian", "BlockQP", "BatchProblem", "BatchSolver",
           "RobotPart", "BATCH_HESSIANS", "check_batch_options", "batch_obstacle"]

#: dmpc Hessian choices a batch runs: quasi-Newton (one matrix per robot, BlockQuasiNewton) or
#: each robot's own second derivatives (BlockHessian).
QUASI_NEWTON = ("bfgs", "sr1")
BATCH_HESSIANS = QUASI_NEWTON + ("gauss-newton", "exact")


def check_batch_options(solver: Any, exchange: str) -> None:
    """Raise :class:`~dmpc.errors.ConfigError` if ``solver.batch = true`` cannot run with
    these settings (``solver``: a :class:`~dmpc.config.SolverConfig`; ``exchange``:
    ``controller.exchange``). Each message names the option and the fix."""
    if solver.batch is not True:
        return
    why = batch_obstacle(solver, exchange)
    if why is not None:
        raise ConfigError(why)


def batch_obstacle(solver: Any, exchange: str) -> Optional[str]:
    """Why the local problems of one step cannot be solved as one batch with these settings
    (the message :func:`check_batch_options` raises), or None when they can."""
    if exchange != "synchronous":
        return (
            f"solver.batch = true needs controller.exchange = 'synchronous' (got {exchange!r}): "
            "with the Gauss-Seidel exchange a robot's problem depends on the fresh prediction of "
            "the robots solved before it in the same step, so the problems of one step are not "
            "independent. Set solver.batch = false, or controller.exchange = 'synchronous'.")
    if solver.formulation != "condensed":
        return (
            "solver.batch = true solves the condensed local problems; set solver.formulation = "
            f"'condensed' (got {solver.formulation!r}) or solver.batch = false.")
    if solver.hessian not in BATCH_HESSIANS:
        return (
            f"solver.batch = true runs one Hessian block per robot, one of "
            f"{list(BATCH_HESSIANS)}; got solver.hessian = {solver.hessian!r}. Set "
            "solver.hessian = 'bfgs' or solver.batch = false.")
    if solver.gradient != "analytic":
        return (
            "solver.batch = true needs solver.gradient = 'analytic' (forward differences of the "
            f"stacked problem would cost every robot's function per variable of all robots); got "
            f"{solver.gradient!r}. Set solver.gradient = 'analytic' or solver.batch = false.")
    if solver.max_time is not None:
        return (
            "solver.batch = true does not take solver.max_time (a time budget is per local "
            "solve, and a batch is several); give solver.max_iter for real-time mode, or set "
            "solver.batch = false.")
    return None


# ---------------------------------------------------------------------------- the Hessian
#: the reductions and products of the hot loops without their Python-level wrappers (the same
#: computations: ``np.einsum``'s C routine, ``ndarray.any`` / ``all``'s ufunc reductions)
_any, _all = np.logical_or.reduce, np.logical_and.reduce
try:
    from numpy._core.multiarray import c_einsum as _einsum  # (NumPy >= 2)
except ImportError:  # pragma: no cover - another NumPy layout
    _einsum = np.einsum

class Handoff:
    """The last block-diagonal matrix a batch's Hessian strategy made, with its blocks (an
    (R, b, b) array): :class:`BlockQP` solves a QP whose matrix *is* that matrix with these
    blocks instead of cutting them out of it again (any other matrix: cut out)."""

    def __init__(self) -> None:
        self.P: Optional[np.ndarray] = None
        self.blocks: Optional[np.ndarray] = None
        #: the warm-start matrix of the next solve and its blocks (BatchSolver.warm_start)
        self.warm: Optional[np.ndarray] = None
        self.warm_blocks: Optional[np.ndarray] = None
        #: arrays reused from solve to solve (the stacked BFGS's QP matrices, by shape)
        self.buffers: dict = {}

    def give(self, P: np.ndarray, blocks: np.ndarray) -> None:
        self.P, self.blocks = P, blocks

    def blocks_of(self, P: Any) -> Optional[np.ndarray]:
        """The blocks of ``P`` if it is the last matrix given, else None."""
        return self.blocks if P is self.P and self.P is not None else None

    def give_warm(self, B: np.ndarray, blocks: np.ndarray) -> None:
        self.warm, self.warm_blocks = B, blocks

    def warm_blocks_of(self, B: Any) -> Optional[np.ndarray]:
        """The blocks of the warm-start matrix ``B`` if it is the one given, else None."""
        return self.warm_blocks if B is self.warm and B is not None else None


class BlockQuasiNewton(sqpkit.HessianStrategy):
    """Block-diagonal quasi-Newton Hessian (dense), one ``sqpkit.BFGS`` (or ``sqpkit.SR1``)
    matrix per block of consecutive variables (a robot's), for sqpkit's dense path.

    Each block keeps the rules of its own strategy (first-step scaling, Powell damping or SR1
    skipping, the divergence restart); the restarts the line search asks for (a failed search,
    repeated short steps) are applied to every block, as the search is shared. A warm-start
    matrix ``B0`` gives each block its diagonal block; a block of ``B0`` that is all zeros
    starts from sqpkit's scaled identity instead (what a robot without a previous result and
    ``solver.quasi_newton_init = 'identity'`` starts from).

    (``sqpkit.BlockBFGS`` is the same idea for sqpkit's sparse path: it hands the QP a sparse
    matrix, which the dense backends, DAQP among them, do not take.)

    Parameters
    ----------
    sizes : sequence of int
        Block sizes, in variable order (their sum is the problem's ``n``).
    kind : {'bfgs', 'sr1'}
        The quasi-Newton update of every block.
    """

    exact = False

    def __init__(self, sizes: Sequence[int], kind: str = "bfgs"):
        if kind not in QUASI_NEWTON:
            raise ValueError(f"kind={kind!r}; choose one of {list(QUASI_NEWTON)}.")
        self.sizes = tuple(int(b) for b in sizes)
        if not self.sizes or min(self.sizes) < 1:
            raise ValueError(f"sizes must be positive block sizes; got {sizes!r}.")
        self.kind = kind
        ends = np.cumsum(self.sizes)
        self.slices = [slice(int(e - b), int(e)) for b, e in zip(self.sizes, ends)]
        self.n = int(ends[-1])
        self.blocks: list[Any] = []
        #: where the QP (BlockQP) finds the blocks of the matrix it is given
        self.handoff = Handoff()
        self._stacked = self.kind == "bfgs" and len(set(self.sizes)) == 1

    def _new_block(self) -> Any:
        return sqpkit.BFGS() if self.kind == "bfgs" else sqpkit.SR1()

    def __deepcopy__(self, memo: dict) -> "BlockQuasiNewton":
        # sqpkit copies the strategy for every solve (sqpkit.hessian.make_hessian); the blocks
        # of the last solve are rebuilt by initialize(), so they are not copied, and the rest
        # (sizes, kind, slices, n: never modified; the handoff: shared) is taken as it is
        new = object.__new__(type(self))
        new.__dict__.update(self.__dict__)
        new.blocks = []
        return new

    @property
    def stacked(self) -> bool:
        """Whether the blocks are kept as one (R, b, b) array and updated together
        (:class:`_StackedBFGS`: BFGS with blocks of one size), else one sqpkit matrix each."""
        return self._stacked

    def initialize(self, n: int, B0: Optional[np.ndarray] = None) -> None:
        if n != self.n:
            raise ValueError(f"BlockQuasiNewton has blocks for n = {self.n}; the problem has "
                             f"n = {n}.")
        if self.stacked:
            self.blocks = [_StackedBFGS(len(self.sizes), self.sizes[0], B0,
                                        self.handoff.warm_blocks_of(B0), self.handoff.buffers)]
            return
        self.blocks = []
        for sl in self.slices:
            blk = self._new_block()
            b0 = None if B0 is None else np.asarray(B0[sl, sl], dtype=float)
            blk.initialize(sl.stop - sl.start, None if b0 is None or not b0.any() else b0)
            self.blocks.append(blk)

    def block_matrices(self) -> Optional[np.ndarray]:
        """The blocks as one (R, b, b) array (the stacked BFGS), else None."""
        if self.stacked and self.blocks:
            return self.blocks[0].B
        return None

    def matrix(self, ev: Any, it: Any, lam: np.ndarray) -> Optional[np.ndarray]:
        if self.stacked:
            P = self.blocks[0].matrix()
            self.handoff.give(P, self.blocks[0].B)
            return P
        B = np.zeros((self.n, self.n))
        for sl, blk in zip(self.slices, self.blocks):
            Bk = blk.matrix(ev, it, lam)  # (restarts a diverged block itself)
            if Bk is None:
                return None
            B[sl, sl] = Bk
        return B

    def update_from(self, old: Any, new: Any, lam: np.ndarray) -> None:
        # the change of the Lagrangian gradient at the new multipliers (block-diagonal J: each
        # block's part is its robot's own)
        y = self.lagrangian_change(old, new, lam)
        s = new.x - old.x
        if self.stacked:
            self.blocks[0].update(s, y)
            return
        for sl, blk in zip(self.slices, self.blocks):
            blk.update(s[sl], y[sl])

    def restart_after_failed_search(self, all_nonfinite: bool) -> bool:
        return any([blk.restart_after_failed_search(all_nonfinite) for blk in self.blocks])

    def note_step(self, alpha: float) -> None:
        for blk in self.blocks:
            blk.note_step(alpha)

    def expects_restart(self, alpha: float) -> bool:
        return any(blk.expects_restart(alpha) for blk in self.blocks)

    def warm_matrix(self) -> Optional[np.ndarray]:
        if not self.blocks:
            return None
        if self.stacked:
            return self.blocks[0].fresh_matrix()
        B = np.zeros((self.n, self.n))
        for sl, blk in zip(self.slices, self.blocks):
            B[sl, sl] = blk.B
        return B


class _StackedBFGS(_Restarts):
    """``R`` blocks of size ``b``, each the Powell-damped BFGS matrix of ``sqpkit.BFGS`` with
    its rules (first-step scaling of a block started from the identity, damping, skipping, the
    overflow guard, the divergence restart, the restarts of the line search), kept as one
    (R, b, b) array and updated together: the arithmetic of ``sqpkit.BFGS.update`` per block,
    in a few stacked products instead of a Python loop over the blocks."""

    def __init__(self, R: int, b: int, B0: Optional[np.ndarray],
                 blocks: Optional[np.ndarray] = None, buffers: Optional[dict] = None):
        """``blocks``: the blocks of ``B0`` when the caller has them, shape (R, b, b);
        ``buffers``: where the QP matrices' two buffers are kept from one solve to the next
        (their blocks off the diagonal stay zero)."""
        self.R, self.b = R, b
        self.damping = POWELL_DAMPING
        self.resets = np.zeros(R, dtype=int)
        self.n_resets = 0
        self._just_reset = False
        self._short_steps = 0
        # what depends on (R, b) only, kept in ``buffers`` from one solve to the next: the
        # matrices handed to the QP (two buffers used in turn, whose blocks off the diagonal
        # stay zero: the QP of an iteration is done with its matrix when the next iteration
        # asks for one), the scratch of the update, the identity and the indices
        pool = {} if buffers is None else buffers
        kept = pool.get((R, b))
        if kept is None:
            kept = pool[(R, b)] = (np.zeros((R, b, R, b)), np.zeros((R, b, R, b)),
                                   np.empty((R, b, b)), np.eye(b), np.arange(R), np.arange(b))
        out0, out1 = kept[0], kept[1]
        self._tmp: np.ndarray = kept[2]
        self._eye: np.ndarray = kept[3]
        self._ar: np.ndarray = kept[4]
        self._di: np.ndarray = kept[5]
        self._out: list[np.ndarray] = [out0, out1]
        self._turn = 0
        if B0 is not None:
            if blocks is None:
                blocks = B0.reshape(R, b, R, b)[self._ar, :, self._ar, :]  # (R, b, b) copy
            warm: np.ndarray = _any(blocks.reshape(R, -1), axis=1)
        else:
            warm = np.zeros(R, dtype=bool)
        if _all(warm):
            assert blocks is not None
            self.B = np.array(blocks, dtype=float)
            self.first = np.zeros(R, dtype=bool)
        else:
            self.B = np.empty((R, b, b))
            if blocks is not None:
                self.B[warm] = blocks[warm]
            self.first = ~warm
            self.B[self.first] = self._eye
        self._any_first = bool(_any(self.first))

    def matrix(self) -> np.ndarray:
        """The block-diagonal matrix, dense (n, n); a diverged block starts again from the
        identity first (``sqpkit.HessianApproximation.matrix``)."""
        self._restart_diverged()
        R, b = self.R, self.b
        out = self._out[self._turn]
        self._turn = 1 - self._turn
        out[self._ar, :, self._ar, :] = self.B
        return out.reshape(R * b, R * b)

    def fresh_matrix(self) -> np.ndarray:
        """:meth:`matrix` in a new array (one the caller keeps)."""
        self._restart_diverged()
        R, b = self.R, self.b
        out = np.zeros((R, b, R, b))
        out[self._ar, :, self._ar, :] = self.B
        return out.reshape(R * b, R * b)

    def _restart_diverged(self) -> None:
        """A diverged block starts again from the identity."""
        bad = ~(np.maximum.reduce(self.diagonal(), axis=1) <= QN_DIVERGED)  # (NaN too)
        if _any(bad):
            self.B[bad] = self._eye
            self.first[bad] = True
            self._any_first = True
            self.resets[bad] += 1

    def reset(self) -> None:
        """Every block back to its floored diagonal (``sqpkit.HessianApproximation.reset``)."""
        d = np.abs(self.diagonal())
        floor = np.maximum(RESET_FLOOR_REL * d.max(axis=1), RESET_FLOOR_ABS)
        self.B[...] = 0.0
        self.B[:, self._di, self._di] = np.maximum(d, floor[:, None])
        self.resets += 1
        self.n_resets = int(self.resets.min())

    def expects_restart(self, alpha: float) -> bool:
        return alpha < RESET_ALPHA and bool((self.resets == 0).any())

    def update(self, s: np.ndarray, y: np.ndarray) -> None:
        """``sqpkit.BFGS.update`` of every block with its part of ``s`` and ``y``."""
        R, b = self.R, self.b
        S, Y = s.reshape(R, b), y.reshape(R, b)
        B = self.B
        sy = _einsum("kb,kb->k", S, Y)
        if self._any_first:  # N&W eq. (6.20): the identity of a block rescaled before its first
            f = self.first   # update
            yy = _einsum("kb,kb->k", Y, Y)
            sc = f & (sy > 0) & (yy > 0)
            if _any(sc):
                B[sc] = (yy[sc] / sy[sc])[:, None, None] * self._eye
            self.first = np.zeros(R, dtype=bool)
            self._any_first = False
        BS = _einsum("kij,kj->ki", B, S)
        sBs = _einsum("kb,kb->k", S, BS)
        # (no np.errstate: every division and root below is of a positive number)
        ok = np.isfinite(sBs) & np.isfinite(sy) & (sBs > TINY)
        damp = ok & (sy < self.damping * sBs)
        if _any(damp):
            theta = np.where(damp, (1.0 - self.damping) * sBs / np.where(damp, sBs - sy, 1.0),
                             1.0)
            Y = theta[:, None] * Y + (1.0 - theta)[:, None] * BS
            sy = _einsum("kb,kb->k", S, Y)
        ok &= sy > TINY
        if not _any(ok):
            return
        BSn = BS / np.sqrt(np.where(ok, sBs, 1.0))[:, None]
        Yn = Y / np.sqrt(np.where(ok, sy, 1.0))[:, None]
        # |B_ij| <= max diag B: every updated entry stays finite (sqpkit.BFGS's guard)
        ok &= np.isfinite(np.maximum.reduce(self.diagonal(), axis=1)
                          + _einsum("kb,kb->k", BSn, BSn) + _einsum("kb,kb->k", Yn, Yn))
        if _all(ok):
            tmp = self._tmp
            np.multiply(BSn[:, :, None], BSn[:, None, :], out=tmp)
            B -= tmp
            np.multiply(Yn[:, :, None], Yn[:, None, :], out=tmp)
            B += tmp
        elif _any(ok):
            B[ok] += Yn[ok, :, None] * Yn[ok, None, :] - BSn[ok, :, None] * BSn[ok, None, :]

    def diagonal(self) -> np.ndarray:
        """The blocks' diagonals, shape (R, b) (a view)."""
        return self.B.reshape(self.R, -1)[:, ::self.b + 1]


class BlockHessian(sqpkit.HessianStrategy):
    """Block-diagonal Hessian of the Lagrangian from the robots' own second derivatives: each
    block the exact Hessian of its robot's Lagrangian (``'exact'``) or its Gauss-Newton matrix
    (``'gauss-newton'``: no rollout or row curvature), each made positive definite on its own
    by ``sqpkit.hessian.convexify`` (what sqpkit's ``hessian='exact'`` does to a robot's own
    matrix), evaluated for all robots at once (:meth:`_Stacked.hess_blocks`), or robot by
    robot with each problem's functions when the problems do not stack.

    The strategy reads the problem of the current solve from ``holder.problem`` (a
    :class:`BatchProblem`, set by :class:`BatchSolver` before each solve); it keeps no state
    across iterations, so sqpkit's per-solve copy is the strategy itself.
    """

    exact = False  # (sqpkit's exact path would ask the stacked problem for its Hessian)

    def __init__(self, holder: Any, kind: str = "exact"):
        if kind not in ("exact", "gauss-newton"):
            raise ValueError(f"kind={kind!r}; choose 'exact' or 'gauss-newton'.")
        self.holder = holder
        self.kind = kind
        self.handoff = Handoff()

    def __deepcopy__(self, memo: dict) -> "BlockHessian":
        return self

    def initialize(self, n: int, B0: Optional[np.ndarray] = None) -> None:
        return None

    def blocks(self, x: np.ndarray, lam: np.ndarray) -> np.ndarray:
        """The robots' matrices at ``x``, ``lam`` before convexification, shape (R, b, b)."""
        bp = self.holder.problem
        exact = self.kind == "exact"
        if bp.stacked is not None:
            return bp.stacked.hess_blocks(x, lam, exact)
        out = []
        for lp, sl, rs in zip(bp.lps, bp.slices, bp.row_slices):
            if not exact:
                out.append(lp.cost.hess_gn(x[sl]))
                continue
            H = lp.cost.hess(x[sl])
            if lp.collision is not None and lam[rs].any():
                H = H + lp.collision.hess(x[sl], -lam[rs])
            out.append(H)
        return np.stack(out)

    def matrix(self, ev: Any, it: Any, lam: np.ndarray) -> Optional[np.ndarray]:
        Hs = self.blocks(it.x, lam)
        # (a finite sum: every entry finite; else the entry-wise test decides)
        if not math.isfinite(float(Hs.sum())) and not np.isfinite(Hs).all():
            return None
        R, b = Hs.shape[0], Hs.shape[1]
        Hs = Hs + Hs.transpose(0, 2, 1)
        Hs *= 0.5
        # convexify's test of every block at once (its Cholesky test with its shift delta; the
        # diagonals as strided views); a block that fails it is modified by convexify itself
        delta = np.maximum(CONVEXIFY_ABS,
                           CONVEXIFY_REL * np.abs(Hs.reshape(R, -1)[:, ::b + 1]).max(axis=1))
        shifted = Hs.copy()
        shifted.reshape(R, -1)[:, ::b + 1] -= delta[:, None]
        try:
            np.linalg.cholesky(shifted)
        except np.linalg.LinAlgError:
            Hs = np.stack([convexify(H) for H in Hs])
        out = np.zeros((R, b, R, b))
        ar = np.arange(R)
        out[ar, :, ar, :] = Hs
        P = out.reshape(R * b, R * b)
        self.handoff.give(P, Hs)
        return P


# ---------------------------------------------------------------------------- the QP
class BlockQP(sqpkit.QPBackend):
    """A QP backend that solves a block-separable QP block by block with another backend.

    The batch's QP subproblem is separable: its Hessian and its constraint Jacobian are block
    diagonal over the robots and the bounds are per variable, so it is the robots' own QPs side
    by side, and solving each on its own (with its part of the dual warm start) gives the same
    solution at a fraction of the cost of one dense QP of all the variables (a dense QP solver's
    work grows with the cube of its size). A QP of any other shape (sqpkit's elastic QP, with
    its extra variables) goes to the inner backend whole. Answers are stacked in sqpkit's
    convention; sqpkit checks them as any backend's.

    Parameters
    ----------
    inner : str or None
        The sqpkit backend that solves each block (None: sqpkit's default, DAQP).
    """

    def __init__(self, inner: Optional[str] = None):
        super().__init__()
        self.inner = sqpkit.qp.make_backend(sqpkit.DEFAULT_BACKEND if inner is None else inner)
        self.name = self.inner.name
        self.warm_start = self.inner.warm_start
        self.slices: list[slice] = []
        self.row_slices: list[slice] = []
        self.n = self.m = 0
        self.whole = 0  # QPs solved whole (another shape: the elastic QP)
        self._blocks_key: Optional[tuple] = None
        #: the Hessian strategy's last matrix and its blocks (set by BatchSolver)
        self.handoff = Handoff()

    def set_blocks(self, slices: Sequence[slice], row_slices: Sequence[slice]) -> None:
        """The blocks of the next QPs: each block's variables and rows."""
        key = tuple((sl.start, sl.stop, rs.start, rs.stop) for sl, rs in zip(slices, row_slices))
        if key == self._blocks_key:
            return
        self._blocks_key = key
        self.slices, self.row_slices = list(slices), list(row_slices)
        self.n = self.slices[-1].stop if self.slices else 0
        self.m = self.row_slices[-1].stop if self.row_slices else 0
        # each block's entries of the stacked [bounds; rows] vectors (DAQP's order) and of the
        # stacked result vectors (the block's variables, then its rows)
        self._take = [np.concatenate((np.arange(sl.start, sl.stop),
                                      np.arange(self.n + rs.start, self.n + rs.stop)))
                      for sl, rs in zip(self.slices, self.row_slices)]
        self._sense = [np.zeros(t.size, dtype=np.intc) for t in self._take]
        # a block without rows: its entries of the stacked vectors are its variables' (a slice,
        # whose views DAQP takes as they are), its row Jacobian empty
        self._take_of: list[Any] = [sl if rs.stop == rs.start else t
                                    for sl, rs, t in zip(self.slices, self.row_slices, self._take)]
        self._no_rows = [np.zeros((0, sl.stop - sl.start)) for sl in self.slices]

    def set_time_limit(self, seconds: Optional[float]) -> None:
        super().set_time_limit(seconds)
        self.inner.set_time_limit(seconds)

    def solve(self, qp: Any, x0: Any = None, lam0: Any = None, z0: Any = None) -> Any:
        n, m = qp.n, qp.m
        if n != self.n or m != self.m or not self.slices:
            self.whole += 1
            return self.inner.solve(qp, x0, lam0, z0)
        if isinstance(self.inner, DaqpBackend):
            return self._solve_daqp(qp, lam0, z0)
        x, lam, z = np.empty(n), np.empty(m), np.empty(n)
        seconds = 0.0
        for sl, rs in zip(self.slices, self.row_slices):
            rows = slice(n + rs.start, n + rs.stop)
            sub = QPData.stacked(qp.P[sl, sl], qp.q[sl], qp.C[rs, sl],
                                 np.concatenate((qp.lo[sl], qp.lo[rows])),
                                 np.concatenate((qp.up[sl], qp.up[rows])))
            ans = self.inner.solve(sub, None if x0 is None else x0[sl],
                                   None if lam0 is None else lam0[rs],
                                   None if z0 is None else z0[sl])
            seconds += ans.solve_time
            if not ans.found or ans.x is None or ans.lam is None or ans.z is None:
                return QPAnswer(False, backend=self.name, solve_time=seconds,
                                extras={"block": sl, **ans.extras})
            x[sl], lam[rs], z[sl] = ans.x, ans.lam, ans.z
        return QPAnswer(True, x=x, lam=lam, z=z, backend=self.name, solve_time=seconds)

    def _solve_daqp(self, qp: Any, lam0: Any, z0: Any) -> Any:
        """The blocks solved by ``daqp.solve`` itself, with the data, conventions and warm
        start of sqpkit's DAQP backend (:class:`sqpkit.qp.daqp_.DaqpBackend`: two-sided rows,
        bounds first, ``-lam_d`` the multipliers), without building a QP object per block."""
        n, m = qp.n, qp.m
        bu = np.minimum(qp.up, DAQP_INF)
        bl = np.maximum(qp.lo, -DAQP_INF)
        eq = qp.lo[n:] == qp.up[n:]
        any_eq = bool(_any(eq))
        warm = lam0 is not None and z0 is not None and lam0.shape == (m,) and z0.shape == (n,)
        dual = -np.concatenate((z0, lam0)) if warm else None
        opts = self.inner.options
        x = np.empty(n)
        mult = np.empty(n + m)  # [z; lam] = -lam_d, stacked as sqpkit's check reads them
        P, C, q = qp.P, qp.C, qp.q
        given = self.handoff.blocks_of(P)
        t0 = time.perf_counter()
        for i, (sl, rs) in enumerate(zip(self.slices, self.row_slices)):
            b = sl.stop - sl.start
            take = self._take_of[i]
            sense = self._sense[i].copy()  # (DAQP may write its working set into it)
            if any_eq:
                sense[b:][eq[rs]] = SENSE_EQUALITY
            if dual is None:
                kw = opts
            elif opts:
                kw = {**opts, "dual_start": dual[take]}
            else:
                kw = {"dual_start": dual[take]}
            try:
                H = np.ascontiguousarray(P[sl, sl]) if given is None else given[i]
                Ci = self._no_rows[i] if rs.stop == rs.start else np.ascontiguousarray(C[rs, sl])
                xb, _, flag, info = daqp.solve(H, q[sl], Ci, bu[take], bl[take], sense, **kw)
            except Exception as err:  # noqa: BLE001 - a backend failure is a status
                return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                                extras={"block": sl, "error": f"{type(err).__name__}: {err}"})
            if flag <= 0:
                return QPAnswer(False, backend=self.name, solve_time=time.perf_counter() - t0,
                                extras={"block": sl, "exitflag": flag})
            lam_d = info["lam"]
            x[sl] = xb
            np.negative(lam_d[:b], out=mult[sl])
            if b < lam_d.size:
                np.negative(lam_d[b:], out=mult[n + rs.start:n + rs.stop])
        return QPAnswer(True, x=x, lam=mult[n:], z=mult[:n], backend=self.name,
                        solve_time=time.perf_counter() - t0, stacked=mult)


# ---------------------------------------------------------------------------- the problem
_NO_INT = np.zeros(0, dtype=int)
_NO_FLOAT = np.zeros(0)
_NO_COMPLEX = np.zeros(0, dtype=complex)
for _a in (_NO_INT, _NO_FLOAT, _NO_COMPLEX):
    _a.setflags(write=False)


class _Stacked:
    """The local costs, collision penalties and collision rows of several robots evaluated
    together, vectorised over the robots: the formulas of :mod:`dmpc.cost` (closed-form
    rollout, adjoint gradient, analytic row Jacobian) on arrays with a leading robot axis, the
    robots' consensus terms padded with zero weights to the largest count. Cached per ``x``."""

    def __init__(self, lps: Sequence[LocalProblem]):
        self.R, self.Np, self.Ts = len(lps), lps[0].horizon, lps[0].Ts
        self.n = 3 * self.Np
        K = self.Np + 1
        T = max(lp.cost.targets.shape[0] for lp in lps)
        self.X0 = np.array([lp.x_init for lp in lps], dtype=float)
        self.z0 = self.X0[:, 0] + 1j * self.X0[:, 1]
        self.tgt = np.zeros((self.R, T, K, 3))
        self.Wd = np.zeros((self.R, T, K, 3))
        for r, lp in enumerate(lps):
            t = lp.cost.targets.shape[0]
            self.tgt[r, :t] = lp.cost.targets
            self.Wd[r, :t] = lp.cost._Wd
        self.Rd2 = 2.0 * np.array([lp.cost._Rdiag for lp in lps], dtype=float)[:, None, :]
        pen = [(r, lp.cost) for r, lp in enumerate(lps) if lp.cost.others is not None]
        if pen:
            cnt = np.array([c.other_steps.size for _, c in pen])
            self.pr = np.repeat(np.array([r for r, _ in pen]), cnt)
            self.pk = np.concatenate([c.other_steps for _, c in pen])
            self.poc = np.concatenate([c._oc for _, c in pen])
            self.pds = np.repeat(np.array([c.d_safe for _, c in pen], dtype=float), cnt)
            self.pw = np.repeat(np.array([c.penalty_weight for _, c in pen], dtype=float), cnt)
        else:
            self.pr = self.pk = np.zeros(0, dtype=int)
            self.poc, self.pds, self.pw = np.zeros(0, complex), np.zeros(0), np.zeros(0)
        col = [(r, lp.collision) for r, lp in enumerate(lps) if lp.collision is not None]
        if col:
            cnt = np.array([c.m for _, c in col])
            self.cr = np.repeat(np.array([r for r, _ in col]), cnt)
            self.ck = np.concatenate([c.steps for _, c in col])
            self.coc = np.concatenate([c._oc for _, c in col])
            self.cds2 = np.repeat(np.array([c._ds2 for _, c in col], dtype=float), cnt)
        else:
            self.cr = self.ck = _NO_INT
            self.coc, self.cds2 = _NO_COMPLEX, _NO_FLOAT
        self.M = _mask(self.Np)
        self.cM = self.M[self.ck]
        self.m = self.cr.size
        self.L = _lower(self.Np)
        self.Q = _qmax(self.Np)
        self._pen: Any = None
        self._wflat: Optional[np.ndarray] = None
        self._hu: Optional[np.ndarray] = None
        self._key: Optional[bytes] = None
        self._g: Optional[np.ndarray] = None

    @property
    def wflat(self) -> np.ndarray:
        """Gauss-Newton weights ``2 sum_terms W``, shape (R, K * 3) (for the Hessians)."""
        if self._wflat is None:
            self._wflat = 2.0 * self.Wd.sum(axis=1).reshape(self.R, -1)
        return self._wflat

    @property
    def hu(self) -> np.ndarray:
        """The effort's diagonal ``2 R``, shape (R, n) (for the Hessians)."""
        if self._hu is None:
            self._hu = np.tile(self.Rd2[:, 0, :], (1, self.Np))
        return self._hu

    @classmethod
    def of(cls, lps: Sequence[LocalProblem]) -> Optional["_Stacked"]:
        """The stacked evaluation of ``lps``, or None when they do not share horizon and
        sampling time or a weight is not diagonal (then each robot's own functions serve)."""
        lp0 = lps[0]
        if any(lp.horizon != lp0.horizon or lp.Ts != lp0.Ts or not lp.cost._diag
               or lp.cost._Rdiag is None for lp in lps):
            return None
        return cls(lps)

    def _at(self, x: np.ndarray) -> None:
        key = x.tobytes()
        if key == self._key:
            return
        R, Np, Ts = self.R, self.Np, self.Ts
        U = np.array(x, dtype=float).reshape(R, Np, 3)
        X = np.empty((R, Np + 1, 3))  # (R, K, 3)
        th = X[:, :, 2]
        th[:, 0] = 0.0
        U[:, :, 2].cumsum(axis=1, out=th[:, 1:])
        th *= Ts
        th += self.X0[:, 2:3]
        E = np.exp(1j * th[:, :-1])
        E *= Ts
        z = np.empty((R, Np + 1), dtype=complex)
        z[:, 0] = 0.0
        (E * U[:, :, :2].view(complex)[:, :, 0]).cumsum(axis=1, out=z[:, 1:])  # (u_x + i u_y)
        z += self.z0[:, None]
        X[:, :, 0] = z.real
        X[:, :, 1] = z.imag
        e = X[:, None] - self.tgt  # (R, T, K, 3)
        h = e[..., 2]
        h += np.pi
        np.mod(h, 2.0 * np.pi, out=h)
        h -= np.pi
        We = self.Wd * e
        f = float(np.vdot(e, We)) + 0.5 * float(np.vdot(U * self.Rd2, U))
        gX = We.sum(axis=1)
        gX *= 2.0
        pen = None
        if self.pr.size:  # the collision penalty
            d = z[self.pr, self.pk] - self.poc
            dist = np.abs(d)
            viol = np.maximum(self.pds - dist, 0.0)
            f += float((self.pw * viol) @ viol)
            act = viol > 0
            if _any(act):
                nrm = d[act] / dist[act]
                g = (-2.0 * self.pw[act]) * viol[act] * nrm
                np.add.at(gX[:, :, 0], (self.pr[act], self.pk[act]), g.real)
                np.add.at(gX[:, :, 1], (self.pr[act], self.pk[act]), g.imag)
                # (robot, step, unit direction, (d_safe - r) / r, weight): for the Hessians
                pen = (self.pr[act], self.pk[act], nrm, viol[act] / dist[act], self.pw[act])
        self._U, self._E, self._z, self._f, self._gX, self._pen = U, E, z, f, gX, pen
        self._g = None
        self._key = key

    def fun(self, x: np.ndarray) -> float:
        self._at(x)
        return self._f

    def jac(self, x: np.ndarray) -> np.ndarray:
        self._at(x)
        if self._g is None:
            gX, z, E, Ts = self._gX, self._z, self._E, self.Ts
            z1 = z[:, 1:]
            # reversed in time, for the adjoint's cumulative sums (A[:, ::-1] of the formulas)
            A = np.empty((self.R, self.Np, 3), dtype=complex)
            gp = A[:, ::-1, 0]
            gp.real = gX[:, 1:, 0]  # gp = gX_x + i gX_y, (R, Np)
            gp.imag = gX[:, 1:, 1]
            np.multiply(np.conj(gp), z1, out=A[:, ::-1, 1])
            A[:, ::-1, 2] = gX[:, 1:, 2]
            C = A.cumsum(axis=1)[:, ::-1]
            cG = np.conj(C[:, :, 0])
            P = cG * E
            out = np.empty((self.R, self.Np, 3))
            out[:, :, 0] = P.real
            np.negative(P.imag, out=out[:, :, 1])
            cG *= z1
            np.subtract(C[:, :, 1], cG, out=cG)
            np.subtract(C[:, :, 2].real, cG.imag, out=out[:, :, 2])
            out[:, :, 2] *= Ts
            out += self.Rd2 * self._U
            self._g = out.reshape(-1)
        return self._g.copy()

    def cons(self, x: np.ndarray) -> np.ndarray:
        self._at(x)
        d = self._z[self.cr, self.ck] - self.coc
        return d.real ** 2 + d.imag ** 2 - self.cds2

    def cons_jac(self, x: np.ndarray) -> np.ndarray:
        self._at(x)
        z, m = self._z, self.m
        zk = z[self.cr, self.ck]
        cd = np.conj(zk - self.coc)[:, None] * self.cM  # (m, Np)
        P = cd * self._E[self.cr]
        Q = cd * (zk[:, None] - z[self.cr, 1:])
        Jr = np.empty((m, self.Np, 3))
        Jr[:, :, 0] = P.real
        Jr[:, :, 1] = -P.imag
        Jr[:, :, 2] = -self.Ts * Q.imag
        Jr *= 2.0
        J = np.zeros((m, self.R, self.n))
        J[np.arange(m), self.cr] = Jr.reshape(m, self.n)
        return J.reshape(m, self.R * self.n)

    def _sensitivity(self) -> np.ndarray:
        """``dX/dU`` of every robot, shape (R, K, 3, n) (:func:`dmpc.model._sensitivity`)."""
        R, Np, Ts = self.R, self.Np, self.Ts
        M, E, z = self.M, self._E, self._z
        S = np.zeros((R, Np + 1, 3, Np, 3))
        P = M * E[:, None, :]
        S[:, :, 0, :, 0] = P.real
        S[:, :, 1, :, 0] = P.imag
        S[:, :, 0, :, 1] = -P.imag
        S[:, :, 1, :, 1] = P.real
        D = (z[:, :, None] - z[:, None, 1:]) * M
        D *= 1j * Ts
        S[:, :, 0, :, 2] = D.real
        S[:, :, 1, :, 2] = D.imag
        S[:, :, 2, :, 2] = Ts * M
        return S.reshape(R, Np + 1, 3, self.n)

    def hess_blocks(self, x: np.ndarray, lam: np.ndarray, exact: bool = True) -> np.ndarray:
        """Every robot's Hessian of its Lagrangian at ``x`` with its row multipliers ``lam``
        (sqpkit's convention: ``hess f - sum lam_i hess c_i``), shape (R, n, n): the formulas
        of :meth:`dmpc.cost.LocalCost.hess` and :meth:`dmpc.cost.CollisionConstraint.hess`
        (``exact``), or of :meth:`dmpc.cost.LocalCost.hess_gn` and no row curvature (Gauss-
        Newton, ``exact=False``), on arrays with a leading robot axis."""
        self._at(x)
        R, Np, Ts, n = self.R, self.Np, self.Ts, self.n
        S = self._sensitivity()
        S2 = S.reshape(R, -1, n)
        H = np.matmul(S2.transpose(0, 2, 1), self.wflat[:, :, None] * S2)  # Gauss-Newton
        H.reshape(R, -1)[:, ::n + 1] += self.hu  # (the diagonals, as a strided view)
        pen = self._pen
        if pen is not None:
            r, k, nrm, sv, w = pen
            Sk = S[r, k]  # (a, 3, n)
            Jr = nrm.real[:, None] * Sk[:, 0] + nrm.imag[:, None] * Sk[:, 1]
            np.add.at(H, r, (2.0 * w)[:, None, None] * (Jr[:, :, None] * Jr[:, None, :]))
            if exact:
                Jt = -nrm.imag[:, None] * Sk[:, 0] + nrm.real[:, None] * Sk[:, 1]
                np.add.at(H, r, (-2.0 * w * sv)[:, None, None] * (Jt[:, :, None] * Jt[:, None, :]))
        if not exact:
            return H
        z, E = self._z, self._E
        g = self._gX[:, 1:, 0] + 1j * self._gX[:, 1:, 1]  # (R, Np)
        v = -lam if self.m else lam
        rows = np.flatnonzero(v) if self.m else np.zeros(0, dtype=int)
        if rows.size:  # rows' curvature with v = -lam: its rollout part joins the cost's
            cr, ck, vr = self.cr[rows], self.ck[rows], v[rows]
            g = g.copy()
            np.add.at(g, (cr, ck - 1), (2.0 * vr) * (z[cr, ck] - self.coc[rows]))
            Sp = S[cr, ck, :2, :]  # (a, 2, n)
            np.add.at(H, cr, np.matmul(((2.0 * vr)[:, None, None] * Sp).transpose(0, 2, 1), Sp))
        # the curvature of the rollout weighted by the position gradient (cost._rollout_curvature)
        A = np.empty((R, Np, 2), dtype=complex)
        A[:, :, 0] = g
        A[:, :, 1] = np.conj(g) * z[:, 1:]
        C = np.cumsum(A[:, ::-1], axis=1)[:, ::-1]
        cG = np.conj(C[:, :, 0])
        P = cG * E
        om = (-Ts * Ts) * (C[:, :, 1] - cG * z[:, 1:]).real
        Hc = np.zeros((R, Np, 3, Np, 3))
        Hc[:, :, 0, :, 2] = (-Ts * P.imag)[:, :, None] * self.L
        Hc[:, :, 1, :, 2] = (-Ts * P.real)[:, :, None] * self.L
        Hc[:, :, 2, :, 2] = om[:, self.Q]
        Hc2 = Hc.reshape(R, n, n)
        Hc2[:, 2::3, 0::3] = Hc2[:, 0::3, 2::3].transpose(0, 2, 1)
        Hc2[:, 2::3, 1::3] = Hc2[:, 1::3, 2::3].transpose(0, 2, 1)
        H += Hc2
        return H


#: layouts a BatchSolver keeps (one per distinct sizes, row counts and bounds)
_LAYOUTS_KEPT = 64


class _Layout:
    """Where each robot's variables and rows are in the stacked problem, the stacked bounds and
    what the per-robot KKT test needs of them (read-only arrays)."""

    def __init__(self, sizes: Sequence[int], rows: Sequence[int], lb: np.ndarray,
                 ub: np.ndarray):
        ends = np.cumsum(sizes)
        self.n = int(ends[-1])
        self.slices = [slice(int(e - b), int(e)) for b, e in zip(sizes, ends)]
        rends = np.cumsum(rows)
        self.m = int(rends[-1])
        self.row_slices = [slice(int(e - r), int(e)) for r, e in zip(rows, rends)]
        self.lb, self.ub = lb, ub
        # for the per-robot KKT test: max(1, |bound|) (1 where infinite), each row's robot
        self.lb_scale, self.ub_scale = (np.where(np.isfinite(v), np.maximum(1.0, np.abs(v)),
                                                 1.0) for v in (lb, ub))
        self.row_owner = np.repeat(np.arange(len(sizes)), rows)
        self.equal = len(set(sizes)) == 1
        self.starts = np.array([sl.start for sl in self.slices])
        for a in (lb, ub, self.lb_scale, self.ub_scale, self.row_owner, self.starts):
            a.setflags(write=False)
        self.box = _box(lb, ub)


class BatchProblem:
    """The stacked NLP of several robots' local problems (see the module docstring).

    Parameters
    ----------
    lps : sequence of LocalProblem
        The robots' problems of one step (condensed, analytic gradient).
    stacked : bool
        Evaluate the robots' functions together, vectorised over the robots
        (:class:`_Stacked`; the same functions, summed in another order), where their structure
        allows it (default); False: robot by robot with each problem's own functions.
    layouts : dict, optional
        Where the layout of the stacked problem (slices, bounds and their scales) is kept from
        one batch to the next, by sizes, row counts and bounds (BatchSolver's).

    Attributes
    ----------
    slices : list of slice
        Each robot's variables in the stacked ``x``.
    row_slices : list of slice
        Each robot's collision rows in the stacked constraint (empty slice: none).
    problem : sqpkit.Problem
        The stacked problem.
    x0, lb, ub : ndarray, shape (n,)
    """

    def __init__(self, lps: Sequence[LocalProblem], stacked: bool = True,
                 layouts: Optional[dict] = None):
        self.lps = list(lps)
        sizes = tuple(lp.n for lp in self.lps)
        rows = tuple(lp.collision.m if lp.collision is not None else 0 for lp in self.lps)
        lb = np.concatenate([lp.lb for lp in self.lps])
        ub = np.concatenate([lp.ub for lp in self.lps])
        # what depends only on the sizes, the row counts and the bounds (the same from one step
        # to the next in a closed loop): kept in ``layouts`` when given (BatchSolver's)
        key = (sizes, rows, lb.tobytes(), ub.tobytes())
        lay = layouts.get(key) if layouts is not None else None
        if lay is None:
            lay = _Layout(sizes, rows, lb, ub)
            if layouts is not None:
                if len(layouts) >= _LAYOUTS_KEPT:
                    layouts.clear()
                layouts[key] = lay
        self.n, self.m = lay.n, lay.m
        self.slices, self.row_slices = lay.slices, lay.row_slices
        self.lb, self.ub = lay.lb, lay.ub
        self._lb_scale, self._ub_scale = lay.lb_scale, lay.ub_scale
        self._row_owner, self._equal, self._starts = lay.row_owner, lay.equal, lay.starts
        self._with_rows = [(i, lp) for i, lp in enumerate(self.lps) if lp.collision is not None]
        #: the robots' functions evaluated together (NumPy over the robots), when they share
        #: horizon, sampling time and diagonal weights; else robot by robot
        self.stacked = _Stacked.of(self.lps) if stacked else None
        self.x0 = np.concatenate([lp.x0 for lp in self.lps])
        cons = []
        if self.m:
            cons = [{"type": "ineq", "fun": self.cons, "jac": self.cons_jac}]
        self.problem = sqpkit.Problem(self.fun, self.n, jac=self.jac, bounds=lay.box,
                                      constraints=cons)

    def fun(self, x: np.ndarray) -> float:
        """Sum of the local costs."""
        if self.stacked is not None:
            return self.stacked.fun(x)
        return float(sum(lp.cost.fun(x[sl]) for lp, sl in zip(self.lps, self.slices)))

    def jac(self, x: np.ndarray) -> np.ndarray:
        """Stacked local gradients, shape (n,)."""
        if self.stacked is not None:
            return self.stacked.jac(x)
        return np.concatenate([lp.cost.jac(x[sl]) for lp, sl in zip(self.lps, self.slices)])

    def cons(self, x: np.ndarray) -> np.ndarray:
        """Stacked collision rows, shape (m,) (``>= 0`` feasible)."""
        if self.stacked is not None:
            return self.stacked.cons(x)
        parts = [lp.collision.fun(x[self.slices[i]])  # type: ignore[union-attr]  # (has rows)
                 for i, lp in self._with_rows]
        return np.concatenate(parts)

    def cons_jac(self, x: np.ndarray) -> np.ndarray:
        """Block-diagonal Jacobian of the stacked rows, shape (m, n)."""
        if self.stacked is not None:
            return self.stacked.cons_jac(x)
        J = np.zeros((self.m, self.n))
        for i, lp in self._with_rows:
            sl = self.slices[i]
            coll = lp.collision
            assert coll is not None  # (_with_rows: the robots with rows)
            J[self.row_slices[i], sl] = coll.jac(x[sl])
        return J

    def robot_kkts(self, x: np.ndarray, lam: np.ndarray, z: np.ndarray) -> list:
        """Every robot's own KKT residuals (``sqpkit.KKTMeasure``) at the stacked point ``x``
        with the stacked multipliers ``lam`` (rows) and ``z`` (bounds): the functions are
        evaluated once for all robots and each robot's part measured on its own, by the
        formulas of ``sqpkit.kkt_residuals`` (rows ``c >= 0``) reduced per robot over its
        variables and its rows (:meth:`robot_kkts_each` is the same one robot at a time)."""
        g = self.jac(x)
        R = len(self.lps)
        r = g - z
        dlo, dup = self.lb - x, self.ub - x
        slack = np.where(z > 0.0, dlo, dup)
        slack[np.isinf(slack)] = 1.0
        comp = self._per_robot(np.abs(slack * z))
        stat = self._per_robot(np.abs(r if not self.m else r - self.cons_jac(x).T @ lam))
        worst = np.maximum(self._per_robot(dlo), self._per_robot(-dup))
        rel_lo, rel_up = dlo / self._lb_scale, dup / self._ub_scale
        rel = np.maximum(self._per_robot(rel_lo), self._per_robot(-rel_up))
        if self.m:  # rows c >= 0: lower side 0 (scale 1), no upper side
            c = self.cons(x)
            own = self._row_owner
            cslack = np.where(lam > 0.0, -c, 1.0)  # (an upper-side multiplier: counted whole)
            np.maximum.at(comp, own, np.abs(cslack * lam))
            np.maximum.at(worst, own, -c)
            np.maximum.at(rel, own, -c)
        worst = np.maximum(worst, 0.0)
        rel = np.where(worst == 0.0, 0.0, np.maximum(rel, 0.0))
        scale = np.maximum(1.0, self._per_robot(np.abs(g)))
        return [sqpkit.KKTMeasure(float(stat[i]), float(worst[i]), float(rel[i]),
                                  float(comp[i]), float(scale[i]), float(stat[i] / scale[i]),
                                  float(comp[i] / scale[i])) for i in range(R)]

    def _per_robot(self, v: np.ndarray) -> np.ndarray:
        """The largest entry of each robot's variables in ``v`` (shape (n,)), shape (R,)."""
        if self._equal:
            return np.maximum.reduce(v.reshape(len(self.lps), -1), axis=1)
        return np.maximum.reduceat(v, self._starts)

    def robot_kkts_each(self, x: np.ndarray, lam: np.ndarray, z: np.ndarray) -> list:
        """:meth:`robot_kkts` by ``sqpkit.kkt_residuals`` on each robot's own part."""
        g = self.jac(x)
        c = self.cons(x) if self.m else np.zeros(0)
        J = self.cons_jac(x) if self.m else np.zeros((0, self.n))
        out = []
        for lp, sl, rs in zip(self.lps, self.slices, self.row_slices):
            ci = c[rs]
            out.append(sqpkit.kkt_residuals(g[sl], J[rs, sl], ci, np.zeros(ci.size),
                                            np.full(ci.size, np.inf), x[sl], lp.lb, lp.ub,
                                            lam[rs], z[sl]))
        return out

    def robot_kkt(self, i: int, x: np.ndarray, lam: np.ndarray, z: np.ndarray) -> Any:
        """Robot ``i``'s own KKT residuals (``sqpkit.KKTMeasure``) at its part ``x`` of a
        solution, with its multipliers ``lam`` (its rows) and ``z`` (its bounds)."""
        lp = self.lps[i]
        g = lp.cost.jac(x)
        if lp.collision is not None:
            c, J = lp.collision.fun(x), lp.collision.jac(x)
        else:
            c, J = np.zeros(0), np.zeros((0, lp.n))
        return sqpkit.kkt_residuals(g, J, c, np.zeros(c.size), np.full(c.size, np.inf), x,
                                    lp.lb, lp.ub, lam, z)


# ---------------------------------------------------------------------------- the solver
@dataclass
class RobotPart:
    """One robot's part of a batched solve: what the controller needs of a local result.

    ``success`` is the robot's own KKT test; ``state`` a ``sqpkit.WarmStart`` with the
    robot's block of the quasi-Newton matrix, its multipliers and its part of the last step (the
    next step's warm start, batched or on its own); ``nit``, ``nfev`` are the batch's (each
    robot's functions were evaluated that often).
    """

    x: np.ndarray
    success: bool
    status: Any
    message: str
    nit: int
    nfev: int
    maxcv: float
    kkt: Any
    state: Any
    qp_solvers: Any = None


class BatchSolver:
    """One ``sqpkit.SQP`` that solves the local problems of one step together.

    Parameters
    ----------
    cfg : ScenarioConfig
        The scenario (``solver`` section: QP backend, tolerance, iteration limit, Hessian).
    sizes : sequence of int
        Variables per robot of the batch (``3 Np`` each).
    """

    def __init__(self, cfg: Any, sizes: Sequence[int]):
        s = cfg.solver
        self.cfg = cfg
        self.sizes = tuple(sizes)
        self.tol = s.tol
        #: the problem of the current batched solve (read by a BlockHessian)
        self.problem: Optional[BatchProblem] = None
        self.hessian: BlockQuasiNewton | BlockHessian = (
            BlockQuasiNewton(self.sizes, s.hessian) if s.hessian in QUASI_NEWTON
            else BlockHessian(self, s.hessian))
        self.qp = BlockQP(s.qp_solver)
        self.qp.handoff = self.hessian.handoff
        self.sqp = sqpkit.SQP(qp_solver=self.qp, hessian=self.hessian, tol=s.tol,
                              max_iter=s.max_iter)
        self.constraint_tol = self.sqp.options.constraint_tol
        self.real_time = s.real_time
        self.quasi_newton_init = s.quasi_newton_init
        self.batches = 0
        self.batch_failures = 0
        self._layouts: dict = {}
        #: ``SQPResult.time`` of the last batched solve (None before one, or when it raised)
        self.last_time: Optional[dict] = None

    def warm_start(self, lps: Sequence[LocalProblem], prev: Sequence[Any]) -> Any:
        """The stacked warm start from each robot's previous answer (``prev[i]``: a result with
        a ``state``, or None): its quasi-Newton block (without one, the Gauss-Newton matrix at
        its initial guess, or the identity start with ``quasi_newton_init = 'identity'``),
        multipliers where their size fits its rows (else zeros), bound multipliers and step."""
        n = sum(lp.n for lp in lps)
        qn = isinstance(self.hessian, BlockQuasiNewton)  # (a BlockHessian takes no matrix)
        B = np.zeros((n, n)) if qn else None
        # the blocks of B, when the robots' blocks are of one size (the stacked BFGS reads them)
        sizes = {lp.n for lp in lps}
        W = np.zeros((len(lps), lps[0].n, lps[0].n)) if qn and len(sizes) == 1 else None
        lam, z, d = [], [], []
        o = 0
        for r, (lp, p) in enumerate(zip(lps, prev)):
            sl = slice(o, o + lp.n)
            o += lp.n
            st = getattr(p, "state", None) if p is not None else None
            m = lp.collision.m if lp.collision is not None else 0
            Bi = st.sized("B", (lp.n, lp.n)) if st is not None and qn else None
            if B is None:
                pass
            elif W is not None:
                if Bi is not None:
                    W[r] = Bi
                elif self.quasi_newton_init == "gauss-newton":
                    W[r] = lp.cost.hess_gn(lp.x0)
            elif Bi is not None:
                B[sl, sl] = Bi
            elif self.quasi_newton_init == "gauss-newton":
                B[sl, sl] = lp.cost.hess_gn(lp.x0)
            li = st.sized("lam", (m,)) if st is not None else None
            zi = st.sized("z", (lp.n,)) if st is not None else None
            di = st.sized("d", (lp.n,)) if st is not None else None
            lam.append(np.zeros(m) if li is None else li)
            z.append(np.zeros(lp.n) if zi is None else zi)
            d.append(np.zeros(lp.n) if di is None else di)
        lam_a, z_a, d_a = np.concatenate(lam), np.concatenate(z), np.concatenate(d)
        # (the parts come from the robots' previous solves, finite by construction, and from
        # Gauss-Newton matrices: tested at once, the full test of WarmStart when one is not)
        if W is not None:
            assert B is not None
            R, b = W.shape[0], W.shape[1]
            ar = np.arange(R)
            B.reshape(R, b, R, b)[ar, :, ar, :] = W
            self.hessian.handoff.give_warm(B, W)
        if not (_all(np.isfinite(lam_a)) and _all(np.isfinite(z_a)) and _all(np.isfinite(d_a))
                and (B is None or _all(np.isfinite(B if W is None else W), axis=None))):
            return sqpkit.WarmStart(B=B, lam=lam_a, z=z_a, d=d_a)  # (raises, naming the field)
        return sqpkit.WarmStart.of_solve(B, lam_a, z_a, d_a)

    def solve(self, lps: Sequence[LocalProblem], prev: Sequence[Any]
              ) -> tuple[list[Optional[RobotPart]], Optional[BaseException], float]:
        """Solve the problems ``lps`` together, warm-started from ``prev``.

        Returns
        -------
        parts : list of RobotPart or None
            Each robot's part; None where it must be solved again on its own (its part failed
            its own KKT test, or the batch failed without a usable part).
        error : Exception or None
            What the batch raised (then every part is None).
        seconds : float
            Wall time of the batched solve (building the stacked problem included).
        """
        t0 = time.perf_counter()
        self.batches += 1
        self.last_time = None
        try:
            bp = self.problem = BatchProblem(lps, layouts=self._layouts)
            self.qp.set_blocks(bp.slices, bp.row_slices)
            res = self.sqp.solve(bp.problem, bp.x0, warm_start=self.warm_start(lps, prev))
            self.last_time = dict(res.time)
            parts = self._split(bp, res)
        except Exception as exc:  # a failed batch falls back per robot, counted
            self.batch_failures += 1
            return [None] * len(lps), exc, time.perf_counter() - t0
        if not res.success:
            self.batch_failures += 1
        return parts, None, time.perf_counter() - t0

    @staticmethod
    def _robot_copies(bp: BatchProblem, x: np.ndarray, z: np.ndarray, d: Optional[np.ndarray],
                      B: Optional[np.ndarray]) -> tuple[list, list, list, list]:
        """Each robot's own copy of its part of ``x``, ``z``, ``d`` and its diagonal block of
        ``B`` (None where ``d`` or ``B`` is None): with blocks of one size one copy of each
        array for all robots, each robot's part a disjoint row of it."""
        R = len(bp.slices)
        if bp._equal:
            b = bp.slices[0].stop
            xs, zs = list(x.reshape(R, b).copy()), list(z.reshape(R, b).copy())
            ds = [None] * R if d is None else list(d.reshape(R, b).copy())
            Bs = [None] * R if B is None else \
                list(B.reshape(R, b, R, b)[np.arange(R), :, np.arange(R), :])  # (a copy)
            return xs, zs, ds, Bs
        sls = bp.slices
        return ([x[sl].copy() for sl in sls], [z[sl].copy() for sl in sls],
                [None if d is None else d[sl].copy() for sl in sls],
                [None if B is None else B[sl, sl].copy() for sl in sls])

    def _split(self, bp: BatchProblem, res: Any) -> list[Optional[RobotPart]]:
        """Each robot's part of ``res``, tested on its own (None: to be solved again)."""
        lam_all = res.multipliers[0] if bp.m else np.zeros(0)
        B = res.state.B
        d = res.state.d
        budget = self.real_time and res.status in (sqpkit.Status.MAX_ITER,)
        parts: list[Optional[RobotPart]] = []
        kkts = bp.robot_kkts(res.x, lam_all, res.bound_multipliers)
        xs, zs, ds, Bs = self._robot_copies(bp, res.x, res.bound_multipliers, d, B)
        nit, nfev = int(res.nit), int(res.nfev)
        for i, kkt in enumerate(kkts):
            # the robot's own test decides (a KKT point of its problem whatever the batch's
            # status: the batch's best point with the multipliers returned with it)
            ok = bool(kkt.holds(self.tol, self.constraint_tol))
            if not ok and not budget:
                parts.append(None)
                continue
            state = sqpkit.WarmStart.of_solve(Bs[i], lam_all[bp.row_slices[i]].copy(), zs[i],
                                              ds[i])
            status = sqpkit.Status.SUCCESS if ok else res.status
            parts.append(RobotPart(x=xs[i], success=ok, status=status,
                                   message=status.message, nit=nit, nfev=nfev,
                                   maxcv=float(kkt.feasibility), kkt=kkt, state=state,
                                   qp_solvers=res.qp_solvers))
        return parts
