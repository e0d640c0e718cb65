"""Multiple-shooting form of the local DMPC problem (states as variables, eq. (14) as equality
constraints), with a banded sparse Jacobian and a sparse exact Hessian.

:func:`shooting_problem` takes the condensed :class:`dmpc.problem.LocalProblem` (built by
:func:`dmpc.problem.build_local_problem` from the scenario's weights and bounds) and writes the
same optimisation problem over ``z = [u(0), x(1), u(1), x(2), ..., u(Np-1), x(Np)]`` (stage-wise,
``z[6k:6k+3] = u(k)``, ``z[6k+3:6k+6] = x(k+1)``, n = 6 Np):

    min  sum_t sum_k e_tk^T W_tk e_tk + sum_k u_k^T R u_k  (+ collision penalty)
    s.t. x(k+1) - x(k) - Ts R(theta_k) u(k) = 0,   k = 0..Np-1   (eq. 14; x(0) is the state)
         ||p(k) - p_hat_j(k)||^2 - d_safe^2 >= 0   (the condensed form's collision rows)
         lower <= u(k) <= upper                    (eq. 23)

with the same terms, targets, weights (``e_tk``'s heading wrapped to [-pi, pi)), collision rows
and penalty as the condensed form, so the two have the same minimisers (in the inputs).  The
cost Hessian is block diagonal (``2 sum_t W_tk`` per state, ``R + R^T`` per input); the dynamics
couple only consecutive stages (a banded Jacobian, at most 5 nonzeros per row); the
collision rows touch one position each.  Every array is built vectorised over the horizon, with
sparsity patterns fixed at construction (no n x n array anywhere).

:class:`ShootingLocalSolver` is a drop-in local solver for :class:`dmpc.controller.RobotController`
(``solver.formulation = 'shooting'`` in the scenario): it solves the shooting form with sqpkit
and returns the inputs, so the controller, the log and the closed loop are unchanged.
"""

from __future__ import annotations

from typing import Any, Optional

import numpy as np
import scipy.sparse as sp

from sqpkit.hessian import HessianStrategy

from .config import FORMULATIONS
from .model import wrap_angle
from .problem import LocalProblem

__all__ = ["ShootingProblem", "ShootingPatterns", "shooting_problem", "ShootingLocalSolver",
           "ShootingHessian", "convexify_blocks", "FORMULATIONS"]

_TWO_PI = 2.0 * np.pi
#: QP backends of the shooting form by preference when none is named (ours, measured per
#: robot-step at Np = 200: PIQP with structure reuse fastest, then OSQP, Clarabel).
SHOOTING_QP_ORDER = ("piqp", "osqp", "clarabel")
#: Settings of those backends for the shooting form (on top of sqpkit's, tolerances unchanged):
#: PIQP keeps its Ruiz scaling on an update (the QPs of one pattern differ little) - measured
#: on the Np = 200 closed loop: the same PIQP iterations, about 7 % less CPU per robot-step.
SHOOTING_QP_OPTIONS: dict[str, dict[str, Any]] = {"piqp": {"preconditioner_reuse_on_update": True}}


class _Layout:
    """A fixed sparsity pattern given as COO ``(rows, cols)`` in the order the values are
    computed, turned once into compressed (CSR or CSC) index arrays and the permutation that
    puts values into them: each matrix is then one gather and no sort (no duplicates allowed)."""

    def __init__(self, rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int], fmt: str):
        nnz = rows.size
        tag = sp.coo_matrix((np.arange(1, nnz + 1, dtype=float), (rows, cols)), shape=shape)
        M = tag.tocsr() if fmt == "csr" else tag.tocsc()
        M.sort_indices()
        if M.nnz != nnz:
            raise ValueError("a fixed pattern must not repeat an entry")
        self.perm = M.data.astype(np.int64) - 1
        self.indices, self.indptr = M.indices.copy(), M.indptr.copy()
        self.shape, self.cls = shape, (sp.csr_matrix if fmt == "csr" else sp.csc_matrix)

    def matrix(self, values: np.ndarray) -> Any:
        """The matrix with ``values`` in the COO order of construction."""
        return self.cls((values[self.perm], self.indices, self.indptr), shape=self.shape)


class ShootingPatterns:
    """The sparsity patterns of the shooting form at horizon ``Np`` (they depend on ``Np``
    only): variable indices, the dynamics Jacobian (CSR), the cost Hessian and the dynamics
    Hessian (CSC). Built once and shared by every :class:`ShootingProblem` of that horizon
    (:class:`ShootingLocalSolver` keeps one per horizon), so a control step builds none."""

    def __init__(self, Np: int):
        self.Np = Np
        self.n = n = 6 * Np
        idx = np.arange(n).reshape(Np, 6)
        self.iu = idx[:, :3]  # (Np, 3) input indices
        self.ix = idx[:, 3:]  # (Np, 3) indices of x(k+1)
        k = np.arange(Np)
        r = 3 * k
        # dynamics rows 3k + a:  +I on x(k+1);  -I and the theta column on x(k) (k >= 1);
        # -Ts R(theta_k) on u(k) (columns vx, vy for rows a = 0, 1; omega for row 2)
        rows = [r, r + 1, r + 2]
        cols = [self.ix[:, 0], self.ix[:, 1], self.ix[:, 2]]
        kk = k[1:]
        rows += [3 * kk, 3 * kk + 1, 3 * kk + 2, 3 * kk, 3 * kk + 1]
        cols += [self.ix[kk - 1, 0], self.ix[kk - 1, 1], self.ix[kk - 1, 2],
                 self.ix[kk - 1, 2], self.ix[kk - 1, 2]]
        rows += [r, r, r + 1, r + 1, r + 2]
        cols += [self.iu[:, 0], self.iu[:, 1], self.iu[:, 0], self.iu[:, 1], self.iu[:, 2]]
        self.jac = _Layout(np.concatenate(rows), np.concatenate(cols), (3 * Np, n), "csr")
        # Hessian of the cost: 3x3 blocks on each input and each state
        a, b = np.meshgrid(np.arange(3), np.arange(3), indexing="ij")
        self.hx_r, self.hx_c = self.ix[:, a.ravel()], self.ix[:, b.ravel()]  # (Np, 9)
        self.hu_r, self.hu_c = self.iu[:, a.ravel()], self.iu[:, b.ravel()]
        self.cost_hess = _Layout(np.concatenate([self.hu_r.ravel(), self.hx_r.ravel()]),
                                 np.concatenate([self.hu_c.ravel(), self.hx_c.ravel()]),
                                 (n, n), "csc")
        # Hessian of the dynamics (k >= 1): theta_k with itself, with vx_k and vy_k
        th = self.ix[kk - 1, 2]
        self.dyn_hess = _Layout(np.concatenate([th, th, self.iu[kk, 0], th, self.iu[kk, 1]]),
                                np.concatenate([th, self.iu[kk, 0], th, self.iu[kk, 1], th]),
                                (n, n), "csc")
        # the Hessian of the Lagrangian is block diagonal in the stage blocks [x(k), u(k)]
        # (z[6k-3:6k+3]; 3 x 3 at both ends): kept as (Np + 1, 6, 6) blocks, see hess_blocks
        # (layouts by the blocks' pattern: block_layout)
        self._block_layouts: dict[bytes, tuple[_Layout, np.ndarray]] = {}

    def block_layout(self, mask: np.ndarray) -> tuple[_Layout, np.ndarray]:
        """The layout of the stage blocks' entries where the (6, 6) ``mask`` is set (built on
        first use, then kept), see :meth:`_block_layout`."""
        key = mask.tobytes()
        lay = self._block_layouts.get(key)
        if lay is None:
            lay = self._block_layouts[key] = self._block_layout(mask)
        return lay

    def _block_layout(self, mask: np.ndarray) -> tuple[_Layout, np.ndarray]:
        """The CSC layout of the (Np + 1, 6, 6) stage blocks' entries where ``mask`` is set
        (the padding of the end blocks left out) and their flat indices into the blocks."""
        Np = self.Np
        k, i, j = np.nonzero(np.broadcast_to(mask, (Np + 1, 6, 6)))
        real = ((k > 0) | (i >= 3)) & ((k > 0) | (j >= 3)) & ((k < Np) | (i < 3)) & \
            ((k < Np) | (j < 3))
        k, i, j = k[real], i[real], j[real]
        return (_Layout(6 * k - 3 + i, 6 * k - 3 + j, (self.n, self.n), "csc"),
                36 * k + 6 * i + j)


class ShootingProblem:
    """The multiple-shooting local problem built from a condensed :class:`LocalProblem`.

    Attributes
    ----------
    lp : LocalProblem
        The condensed problem it was built from (data shared, not copied).
    Np, n, m_dyn, m_col : int
        Horizon, variables (6 Np), dynamics rows (3 Np) and collision rows.
    x0, lb, ub : ndarray, shape (n,)
        Initial guess (the condensed guess and its rollout: feasible), bounds (inputs bounded
        by eq. (23), states free).
    """

    def __init__(self, lp: LocalProblem, patterns: Optional[ShootingPatterns] = None):
        if lp.collision_mode not in ("constraint", "penalty", "off"):
            raise ValueError(f"collision_mode={lp.collision_mode!r} is not understood")
        self.lp = lp
        Np = self.Np = lp.horizon
        self.n = 6 * Np
        self.Ts = lp.Ts
        self.x_init = np.asarray(lp.x_init, dtype=float)
        st = lp.cost.structure
        self.targets = lp.cost.targets[:, 1:, :]  # (T, Np, 3): the variable states
        self.W = st.W[:, 1:]  # (T, Np, 3, 3)
        e0 = self.x_init - lp.cost.targets[:, 0, :]
        e0[:, 2] = wrap_angle(e0[:, 2])
        self.const = float(np.einsum("ti,tij,tj->", e0, st.W[:, 0], e0))  # the k = 0 terms
        self.R = st.R
        self.R2 = st.R2
        self.Wsum2 = 2.0 * st.Wsum[1:]  # (Np, 3, 3)
        if patterns is None or patterns.Np != Np:
            patterns = ShootingPatterns(Np)
        self.patterns = pt = patterns
        self.iu, self.ix = pt.iu, pt.ix
        self.lb = np.full(self.n, -np.inf)
        self.ub = np.full(self.n, np.inf)
        self.lb[self.iu] = lp.lb.reshape(Np, 3)
        self.ub[self.iu] = lp.ub.reshape(Np, 3)
        U0 = lp.x0.reshape(Np, 3)
        X0 = lp.rollout.states(lp.x0)
        z0 = np.empty((Np, 6))
        z0[:, :3] = U0
        z0[:, 3:] = X0[1:]
        self.x0 = z0.ravel()
        self.m_dyn = 3 * Np
        self._cost_hess_values = np.concatenate([
            np.broadcast_to(self.R2.ravel(), (Np, 9)).ravel(), self.Wsum2.reshape(Np, 9).ravel()])
        # collision rows (constraint or penalty) on the positions x(k), k = steps >= 1
        self.col_steps = np.asarray(lp.collision_steps, dtype=int)
        self.col_pos = np.asarray(lp.collision_positions, dtype=float).reshape(-1, 2)
        self.m_col = self.col_steps.size if lp.collision_mode == "constraint" else 0
        self.penalty = lp.collision_mode == "penalty" and self.col_steps.size > 0
        self.d_safe = float(lp.d_safe)
        self.w_pen = float(lp.cost.penalty_weight)
        self._mask: Optional[np.ndarray] = None
        self._col_cols = np.stack([self.ix[self.col_steps - 1, 0],
                                   self.ix[self.col_steps - 1, 1]], axis=1)  # (m, 2)

    # ------------------------------------------------------------------ pieces
    def split(self, z: Any) -> tuple[np.ndarray, np.ndarray]:
        """``(U (Np, 3), X (Np + 1, 3))`` of a decision vector (``X[0]`` the current state)."""
        Z = np.asarray(z, dtype=float).reshape(self.Np, 6)
        X = np.empty((self.Np + 1, 3))
        X[0] = self.x_init
        X[1:] = Z[:, 3:]
        return Z[:, :3], X

    def inputs(self, z: Any) -> np.ndarray:
        """The input part of ``z`` flattened, shape (3 Np,) (the condensed decision vector)."""
        return np.asarray(z, dtype=float).reshape(self.Np, 6)[:, :3].ravel()

    def _errors(self, X: np.ndarray) -> np.ndarray:
        e = X[None, 1:, :] - self.targets  # (T, Np, 3)
        e[..., 2] = wrap_angle(e[..., 2])
        return e

    def _pen_terms(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        d = X[self.col_steps, :2] - self.col_pos  # (m, 2)
        dist = np.sqrt(np.sum(d * d, axis=1))
        viol = np.maximum(self.d_safe - dist, 0.0)
        return d, dist, viol

    def fun(self, z: Any) -> float:
        """The cost, equal to the condensed form's at the same inputs (on the dynamics)."""
        U, X = self.split(z)
        e = self._errors(X)
        We = np.einsum("tkij,tkj->tki", self.W, e)
        f = self.const + float(np.vdot(e, We)) + float(np.vdot(U @ self.R, U))
        if self.penalty:
            _, _, viol = self._pen_terms(X)
            f += self.w_pen * float(viol @ viol)
        return f

    def grad(self, z: Any) -> np.ndarray:
        """Exact gradient, shape (n,)."""
        U, X = self.split(z)
        e = self._errors(X)
        gX = 2.0 * np.einsum("tkij,tkj->ki", self.W, e)  # (Np, 3) (W symmetric)
        if self.penalty:
            d, dist, viol = self._pen_terms(X)
            act = viol > 0
            g = np.zeros_like(d)
            g[act] = (-2.0 * self.w_pen) * (viol[act] / dist[act])[:, None] * d[act]
            np.add.at(gX[:, :2], self.col_steps - 1, g)
        out = np.empty((self.Np, 6))
        out[:, :3] = U @ self.R2
        out[:, 3:] = gX
        return out.ravel()

    def hess(self, z: Any) -> sp.csc_matrix:
        """Exact cost Hessian (block diagonal), ``scipy.sparse.csc_matrix``."""
        pt = self.patterns
        if self.penalty:
            _, X = self.split(z)
            d, dist, viol = self._pen_terms(X)
            act = viol > 0
            if np.any(act):
                # d2/dp2 of w (d_safe - r)^2: 2 w (n n^T - (d_safe - r)/r (I - n n^T))
                nv = d[act] / dist[act, None]
                s = viol[act] / dist[act]
                nn = nv[:, :, None] * nv[:, None, :]
                blk = 2.0 * self.w_pen * (nn - s[:, None, None] * (np.eye(2) - nn))
                c = self._col_cols[act]
                rows = [pt.hu_r.ravel(), pt.hx_r.ravel(), np.repeat(c, 2, axis=1).ravel()]
                cols = [pt.hu_c.ravel(), pt.hx_c.ravel(), np.tile(c, (1, 2)).ravel()]
                data = [self._cost_hess_values, blk.ravel()]
                return sp.csc_matrix((np.concatenate(data),
                                      (np.concatenate(rows), np.concatenate(cols))),
                                     shape=(self.n, self.n))
        return pt.cost_hess.matrix(self._cost_hess_values)

    def lagrangian_blocks(self, z: Any, lam: Any) -> np.ndarray:
        """The Hessian of the Lagrangian ``hess f - sum_i lam_i hess c_i`` (sqpkit's sign
        convention; ``lam`` stacks the dynamics rows, then the collision rows) as its stage
        blocks, shape (Np + 1, 6, 6): block k is ``[x(k), u(k)]`` = ``z[6k-3:6k+3]`` (block 0
        holds u(0) in ``[3:, 3:]``, block Np holds x(Np) in ``[:3, :3]``; the rest is zero).
        The matrix is block diagonal in them: every term couples a state only with itself or
        with the input of its own stage."""
        Np = self.Np
        lam = np.asarray(lam, dtype=float)
        Hb = np.zeros((Np + 1, 6, 6))
        Hb[:Np, 3:, 3:] = self.R2
        Hb[1:, :3, :3] = self.Wsum2
        U, X = self.split(z)
        if self.penalty:
            d, dist, viol = self._pen_terms(X)
            act = viol > 0
            if np.any(act):
                nv = d[act] / dist[act, None]
                sc = viol[act] / dist[act]
                nn = nv[:, :, None] * nv[:, None, :]
                blk = 2.0 * self.w_pen * (nn - sc[:, None, None] * (np.eye(2) - nn))
                np.add.at(Hb[:, :2, :2], self.col_steps[act], blk)
        if Np > 1:  # the dynamics (v = -lam): theta_k with itself, vx_k and vy_k, k >= 1
            V = lam[:self.m_dyn].reshape(Np, 3)[1:]
            c, s = self._trig(X)
            c, s, u0, u1 = c[1:], s[1:], U[1:, 0], U[1:, 1]
            Ts = self.Ts
            Hb[1:Np, 2, 2] -= Ts * (V[:, 0] * (c * u0 - s * u1) + V[:, 1] * (s * u0 + c * u1))
            t0 = Ts * (V[:, 1] * c - V[:, 0] * s)
            t1 = -Ts * (V[:, 0] * c + V[:, 1] * s)
            Hb[1:Np, 2, 3] = Hb[1:Np, 3, 2] = t0
            Hb[1:Np, 2, 4] = Hb[1:Np, 4, 2] = t1
        if self.m_col:  # -lam_i 2 I on each collision row's position
            v2 = -2.0 * lam[self.m_dyn:self.m_dyn + self.m_col]
            np.add.at(Hb[:, 0, 0], self.col_steps, v2)
            np.add.at(Hb[:, 1, 1], self.col_steps, v2)
        return Hb

    def block_mask(self) -> np.ndarray:
        """The (6, 6) pattern of the stage blocks: every entry the Lagrangian can have here
        (the weights' nonzeros, the dynamics' theta_k with vx_k and vy_k, the positions'
        diagonal and, with the penalty, their coupling), whatever the point and multipliers."""
        mask = np.eye(6, dtype=bool)
        mask[3:, 3:] |= self.R2 != 0
        mask[:3, :3] |= np.any(self.Wsum2 != 0, axis=0)
        mask[2, 3:5] = mask[3:5, 2] = True
        if self.penalty:
            mask[0, 1] = mask[1, 0] = True
        return mask | mask.T

    def block_matrix(self, Hb: np.ndarray, full: bool = False) -> sp.csc_matrix:
        """The CSC matrix of stage blocks ``Hb`` (:meth:`lagrangian_blocks`) on a fixed
        pattern: :meth:`block_mask`'s (explicit zeros kept, so the pattern does not change with
        the point or the multipliers), or whole 6 x 6 blocks when ``full``."""
        if self._mask is None:
            self._mask = self.block_mask()
        lay, flat = self.patterns.block_layout(np.ones((6, 6), dtype=bool) if full
                                               else self._mask)
        return lay.matrix(Hb.reshape(-1)[flat])

    # dynamics -------------------------------------------------------------
    def _trig(self, X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        th = X[:-1, 2]
        return np.cos(th), np.sin(th)

    def dynamics(self, z: Any) -> np.ndarray:
        """Defects of eq. (14), shape (3 Np,): ``x(k+1) - x(k) - Ts R(theta_k) u(k)``."""
        U, X = self.split(z)
        c, s = self._trig(X)
        out = X[1:] - X[:-1]
        Ts = self.Ts
        out[:, 0] -= Ts * (c * U[:, 0] - s * U[:, 1])
        out[:, 1] -= Ts * (s * U[:, 0] + c * U[:, 1])
        out[:, 2] -= Ts * U[:, 2]
        return out.ravel()

    def dynamics_jac(self, z: Any) -> sp.csr_matrix:
        """Banded Jacobian of :meth:`dynamics`, ``scipy.sparse.csr_matrix`` (3 Np, n)."""
        U, X = self.split(z)
        c, s = self._trig(X)
        Ts = self.Ts
        Np = self.Np
        one = np.ones(Np)
        m1 = -np.ones(Np - 1)
        dth0 = Ts * (s * U[:, 0] + c * U[:, 1])  # d(row 0)/dtheta_k
        dth1 = -Ts * (c * U[:, 0] - s * U[:, 1])  # d(row 1)/dtheta_k
        data = np.concatenate([one, one, one, m1, m1, m1, dth0[1:], dth1[1:],
                               -Ts * c, Ts * s, -Ts * s, -Ts * c, -Ts * one])
        return self.patterns.jac.matrix(data)

    def dynamics_hess(self, z: Any, v: Any) -> sp.csc_matrix:
        """``sum_i v_i hess(dynamics_i)``, ``scipy.sparse.csc_matrix`` (only theta_k with
        theta_k, vx_k, vy_k for k >= 1: eq. (14) is linear in the inputs and in x, y)."""
        U, X = self.split(z)
        c, s = self._trig(X)
        V = np.asarray(v, dtype=float).reshape(self.Np, 3)
        Ts = self.Ts
        k = slice(1, None)
        v0, v1 = V[k, 0], V[k, 1]
        c, s, u0, u1 = c[k], s[k], U[k, 0], U[k, 1]
        tt = -Ts * (v0 * (-c * u0 + s * u1) + v1 * (-s * u0 - c * u1))
        t0 = -Ts * (-v0 * s + v1 * c)
        t1 = -Ts * (-v0 * c - v1 * s)
        data = np.concatenate([tt, t0, t0, t1, t1])
        return self.patterns.dyn_hess.matrix(data)

    # collision rows -------------------------------------------------------
    def collision(self, z: Any) -> np.ndarray:
        """Collision rows ``||p(k) - p_hat_j(k)||^2 - d_safe^2`` (feasible when >= 0)."""
        _, X = self.split(z)
        d = X[self.col_steps, :2] - self.col_pos
        return np.sum(d * d, axis=1) - self.d_safe ** 2

    def collision_jac(self, z: Any) -> sp.csr_matrix:
        """Jacobian of :meth:`collision` (two nonzeros a row), ``csr_matrix``."""
        _, X = self.split(z)
        d = 2.0 * (X[self.col_steps, :2] - self.col_pos)
        # (two entries a row, in increasing column order: the CSR arrays directly)
        return sp.csr_matrix((d.ravel(), self._col_cols.ravel(),
                              np.arange(0, 2 * self.m_col + 1, 2)), shape=(self.m_col, self.n))

    def collision_hess(self, z: Any, v: Any) -> sp.csc_matrix:
        """``sum_i v_i hess(collision_i)`` = ``2 v_i`` on each row's position diagonal."""
        v2 = np.repeat(2.0 * np.asarray(v, dtype=float), 2)
        c = self._col_cols.ravel()
        return sp.csc_matrix((v2, (c, c)), shape=(self.n, self.n))

    # ------------------------------------------------------------------ interfaces
    def constraints(self) -> list[Any]:
        """``NonlinearConstraint`` blocks: the dynamics (``== 0``) and, when present, the
        collision rows (``>= 0``), each with its sparse Jacobian and ``hess(x, v)``."""
        from scipy.optimize import NonlinearConstraint

        cons = [NonlinearConstraint(self.dynamics, 0.0, 0.0, jac=self.dynamics_jac,
                                    hess=self.dynamics_hess)]
        if self.m_col:
            cons.append(NonlinearConstraint(self.collision, 0.0, np.inf, jac=self.collision_jac,
                                            hess=self.collision_hess))
        return cons

    def rows(self, z: Any) -> np.ndarray:
        """The dynamics' defects and then the collision rows, stacked (one constraint block)."""
        if not self.m_col:
            return self.dynamics(z)
        return np.concatenate((self.dynamics(z), self.collision(z)))

    def rows_jac(self, z: Any) -> sp.csr_matrix:
        """Jacobian of :meth:`rows` (CSR): the banded dynamics rows and then the collision
        rows (two entries each), their CSR arrays concatenated (no stacking of matrices)."""
        J = self.dynamics_jac(z)
        if not self.m_col:
            return J
        _, X = self.split(z)
        d = 2.0 * (X[self.col_steps, :2] - self.col_pos)
        nnz = J.indptr[-1]
        return sp.csr_matrix((np.concatenate((J.data, d.ravel())),
                              np.concatenate((J.indices, self._col_cols.ravel())),
                              np.concatenate((J.indptr, nnz + np.arange(2, 2 * self.m_col + 1,
                                                                        2)))),
                             shape=(self.m_dyn + self.m_col, self.n))

    def rows_hess(self, z: Any, v: Any) -> sp.csc_matrix:
        """``sum_i v_i hess(rows_i)`` (CSC)."""
        v = np.asarray(v, dtype=float)
        H = self.dynamics_hess(z, v[:self.m_dyn])
        return H + self.collision_hess(z, v[self.m_dyn:]) if self.m_col else H

    def bounds(self) -> Any:
        """``scipy.optimize.Bounds`` (inputs bounded, states free)."""
        from scipy.optimize import Bounds

        return Bounds(self.lb.copy(), self.ub.copy())

    def sqpkit_problem(self) -> Any:
        """The ``sqpkit.Problem`` (exact gradient, sparse Jacobians, exact sparse Hessians)."""
        import sqpkit

        from scipy.optimize import NonlinearConstraint

        lo = np.zeros(self.m_dyn + self.m_col)
        up = lo.copy()
        up[self.m_dyn:] = np.inf
        # (one block: the dynamics rows (== 0), then the collision rows (>= 0))
        rows = NonlinearConstraint(self.rows, lo, up, jac=self.rows_jac, hess=self.rows_hess)
        return sqpkit.Problem(self.fun, self.n, jac=self.grad, hess=self.hess,
                              bounds=self.bounds(), constraints=[rows])

    def casadi_nlp(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The same problem as a CasADi NLP (written independently, symbolically, for IPOPT and
        as a check of the hand-written derivatives): ``({'x', 'f', 'g'}, {lbx, ubx, ...})``."""
        import casadi as ca

        Np = self.Np
        z = ca.SX.sym("z", self.n)
        Z = ca.reshape(z, 6, Np).T  # (Np, 6), row k = stage k
        U = Z[:, :3]
        X = ca.vertcat(ca.DM(self.x_init).T, Z[:, 3:])  # (Np + 1, 3)
        f = ca.SX(self.const)
        for t in range(self.targets.shape[0]):
            E = X[1:, :] - ca.DM(self.targets[t])
            h = E[:, 2] + np.pi
            E = ca.horzcat(E[:, :2], h - _TWO_PI * ca.floor(h / _TWO_PI) - np.pi)
            for k in range(Np):
                e = E[k, :].T
                f += ca.mtimes([e.T, ca.DM(self.W[t, k]), e])
        for k in range(Np):
            f += ca.mtimes([U[k, :], ca.DM(self.R), U[k, :].T])
        th = X[:-1, 2]
        dyn = ca.horzcat(
            X[1:, 0] - X[:-1, 0] - self.Ts * (ca.cos(th) * U[:, 0] - ca.sin(th) * U[:, 1]),
            X[1:, 1] - X[:-1, 1] - self.Ts * (ca.sin(th) * U[:, 0] + ca.cos(th) * U[:, 1]),
            X[1:, 2] - X[:-1, 2] - self.Ts * U[:, 2])
        g = [ca.reshape(dyn.T, -1, 1)]
        lbg = [np.zeros(self.m_dyn)]
        ubg = [np.zeros(self.m_dyn)]
        rows = []
        for k, o in zip(self.col_steps, self.col_pos):
            dx, dy = X[int(k), 0] - o[0], X[int(k), 1] - o[1]
            rows.append(dx * dx + dy * dy - self.d_safe ** 2)
        if self.penalty:
            for r in rows:
                viol = ca.fmax(self.d_safe - ca.sqrt(r + self.d_safe ** 2), 0)
                f += self.w_pen * viol * viol
        elif self.m_col:
            g.append(ca.vertcat(*rows))
            lbg.append(np.zeros(self.m_col))
            ubg.append(np.full(self.m_col, np.inf))
        args = {"lbx": self.lb.copy(), "ubx": self.ub.copy(), "lbg": np.concatenate(lbg),
                "ubg": np.concatenate(ubg), "x0": self.x0.copy()}
        return {"x": z, "f": f, "g": ca.vertcat(*g)}, args


def convexify_blocks(Hb: np.ndarray) -> tuple[np.ndarray, bool]:
    """sqpkit's convexification of a dense Hessian (:func:`sqpkit.hessian.convexify`: the
    absolute-value eigenvalue modification, eigenvalues below ``delta = max(CONVEXIFY_ABS,
    CONVEXIFY_REL max|eig|)`` replaced by ``max(|eig|, delta)``) applied to the block diagonal
    matrix of the stage blocks ``Hb`` (:meth:`ShootingProblem.lagrangian_blocks`): its
    eigenvalues are the blocks', so this is the same modification of the whole matrix, done in
    one batched eigendecomposition of 6 x 6 blocks. Returns the blocks (symmetrised, unchanged
    where already positive definite beyond ``delta``) and whether any was modified."""
    from sqpkit.hessian import CONVEXIFY_ABS, CONVEXIFY_REL

    H = 0.5 * (Hb + Hb.transpose(0, 2, 1))
    # the end blocks' padding: the largest diagonal entry (an eigenvalue in range, decoupled)
    scale = float(np.abs(np.diagonal(H, axis1=1, axis2=2)).max())
    H[0, :3, :3] = H[-1, 3:, 3:] = (scale if scale > 0 else 1.0) * np.eye(3)
    # positive definite beyond delta: one batched Cholesky factorisation (as convexify's test)
    delta = max(CONVEXIFY_ABS, CONVEXIFY_REL * scale)
    try:
        np.linalg.cholesky(H - delta * np.eye(6))
        return H, False
    except np.linalg.LinAlgError:
        pass
    w = np.linalg.eigvalsh(H)
    delta = max(CONVEXIFY_ABS, CONVEXIFY_REL * float(np.abs(w).max()))
    bad = w.min(axis=1) <= delta
    if not bad.any():
        return H, False
    wb, V = np.linalg.eigh(H[bad])
    H[bad] = (V * np.maximum(np.abs(wb), delta)[:, None, :]) @ V.transpose(0, 2, 1)
    return H, True


class ShootingHessian(HessianStrategy):
    """The exact Hessian of the Lagrangian of a :class:`ShootingProblem`, assembled from its
    stage blocks (:meth:`ShootingProblem.lagrangian_blocks`) on a fixed sparsity pattern and
    convexified block by block (:func:`convexify_blocks`), for ``sqpkit.SQP(hessian=...)``.

    sqpkit's generic sparse route (the sum of the user's sparse Hessians, then an LU
    factorisation as positive-definiteness test) builds and factorises a matrix this one
    assembles with one batched 6 x 6 eigenvalue computation; and its pattern changes with the
    multipliers (a zero block is dropped), which makes the QP backend set up afresh, where this
    one's pattern is the same at every iteration and every control step. ``problem`` is the
    shooting problem being solved (set by :class:`ShootingLocalSolver` before each solve; the
    strategy keeps nothing else, so sqpkit's per-solve copy shares it)."""

    exact = True

    def __init__(self) -> None:
        self.problem: Optional[ShootingProblem] = None
        self.sqpkit_problem: Any = None
        self.n_modified = 0

    def __deepcopy__(self, memo: dict) -> ShootingHessian:
        return self  # (no state of its own; the problem is shared, not copied)

    def initialize(self, n: int, B0: Any = None) -> None:
        sh = self.problem
        if sh is None or sh.n != n:
            raise ValueError("ShootingHessian.problem must be the ShootingProblem being solved")

    def matrix(self, ev: Any, it: Any, lam: np.ndarray) -> Any:
        sh = self.problem
        if sh is None or ev.problem is not self.sqpkit_problem:
            raise ValueError("ShootingHessian.problem is not the problem being solved")
        Hb = sh.lagrangian_blocks(it.x, lam)
        ev.nhev += 1
        if not np.isfinite(Hb).all():
            return None
        H, modified = convexify_blocks(Hb)
        self.n_modified += modified
        return sh.block_matrix(H, full=modified)


def shooting_problem(lp: LocalProblem,
                     patterns: Optional[ShootingPatterns] = None) -> ShootingProblem:
    """The multiple-shooting form of the condensed local problem ``lp`` (``patterns``: the
    :class:`ShootingPatterns` of its horizon, built here when not given)."""
    return ShootingProblem(lp, patterns)


class _InputsResult:
    """A shooting solve seen as a condensed one: ``x`` is the inputs; the rest is sqpkit's
    (``shooting`` is the :class:`ShootingProblem` solved, for the next warm start)."""

    def __init__(self, raw: Any, x: np.ndarray, shooting: Optional[ShootingProblem] = None):
        self.raw = raw
        self.x = x
        self.shooting = shooting

    def __getattr__(self, name: str) -> Any:
        return getattr(self.raw, name)


def shifted_warm_start(sh: ShootingProblem, previous: Any) -> Any:
    """A ``sqpkit.WarmStart`` for ``sh`` from the previous control step's shooting solve
    (``previous``: the :class:`ShootingLocalSolver` result), its multipliers shifted by one
    stage as the controller shifts the plan: stage k of the new horizon is stage k + 1 of the
    old one (the last stage repeated); a collision row takes the multiplier of the old row of
    the same robot one step later (0 for a new row). None when there is nothing to shift."""
    import sqpkit

    old = getattr(previous, "shooting", None)
    raw = getattr(previous, "raw", None)
    state = getattr(raw, "state", None) if raw is not None else None
    if old is None or state is None or old.Np != sh.Np or state.lam is None or state.z is None \
            or state.lam.shape != (old.m_dyn + old.m_col,) or state.z.shape != (old.n,):
        return None
    Np = sh.Np
    L = state.lam[:old.m_dyn].reshape(Np, 3)
    lam = np.zeros(sh.m_dyn + sh.m_col)
    lam[:sh.m_dyn - 3] = L[1:].ravel()
    lam[sh.m_dyn - 3:sh.m_dyn] = L[-1]
    if sh.m_col and old.m_col:
        key_old = old.lp.collision_robots * (Np + 2) + old.col_steps
        key_new = sh.lp.collision_robots * (Np + 2) + sh.col_steps + 1
        order = np.argsort(key_old, kind="stable")
        pos = np.minimum(np.searchsorted(key_old[order], key_new), key_old.size - 1)
        hit = key_old[order][pos] == key_new
        lam[sh.m_dyn:][hit] = state.lam[old.m_dyn:][order[pos[hit]]]
    Z = state.z.reshape(Np, 6)
    z = np.concatenate([Z[1:], Z[-1:]]).ravel()
    return sqpkit.WarmStart(lam=lam, z=z)


class ShootingLocalSolver:
    """A persistent ``sqpkit.SQP`` (exact Hessian, sparse path) on the multiple-shooting form.

    The controller hands it the condensed :class:`LocalProblem`; it builds the shooting form,
    solves it, and returns a result whose ``x`` is the input sequence (3 Np) and whose other
    fields (``success``, ``status``, ``nit``, ``maxcv`` ...) are sqpkit's.  The previous
    shooting result warm-starts the next solve with its multipliers shifted by one stage
    (:func:`shifted_warm_start`; the primal guess is the controller's shifted plan and its
    rollout).  The sparsity patterns are built once per horizon (:class:`ShootingPatterns`),
    not per step; the QP's Hessian is the exact one assembled on a fixed pattern
    (:class:`ShootingHessian`), so the QPs keep one pattern from iteration to iteration and
    from step to step (while the collision rows stay the same), which a backend with structure
    reuse (PIQP's ``update``, :mod:`sqpkit.qp.piqp_`) exploits.

    Parameters
    ----------
    qp_solver : str or None
        sqpkit QP backend; None takes :data:`SHOOTING_QP_ORDER`'s first installed one
        (measured: ``bench/results/large_dmpc.md``).
    tol, max_iter, max_time
        As for :class:`dmpc.controller.SqpkitLocalSolver`.
    options : dict, optional
        Further ``sqpkit.SQP`` options (``sparse`` defaults to True: the form is sparse at
        every horizon; ``hessian`` defaults to a :class:`ShootingHessian`).
    """

    def __init__(self, qp_solver: Optional[str] = None, tol: float = 1e-6, max_iter: int = 100,
                 max_time: Optional[float] = None, options: Optional[dict] = None):
        import sqpkit

        if qp_solver is None:
            have = sqpkit.available_backends()
            qp_solver = next((b for b in SHOOTING_QP_ORDER if b in have), None)
        self.hessian = ShootingHessian()
        opts = {"sparse": True, "hessian": self.hessian, **(options or {})}
        if "qp_options" not in opts and qp_solver in SHOOTING_QP_OPTIONS:
            opts["qp_options"] = dict(SHOOTING_QP_OPTIONS[qp_solver])
        opts.update(tol=tol, max_iter=max_iter, max_time=max_time)
        self._sqpkit = sqpkit
        self.sqp = sqpkit.SQP(qp_solver=qp_solver, **opts)
        # a budget spent before the first iteration takes one iteration, the rule of
        # dmpc.controller.SqpkitLocalSolver (the real-time iteration's minimum)
        self._one_step = None if max_time is None else \
            sqpkit.SQP(qp_solver=qp_solver, **{**opts, "max_iter": 1, "max_time": None})
        self._patterns: dict[int, ShootingPatterns] = {}

    def patterns(self, Np: int) -> ShootingPatterns:
        """The patterns of horizon ``Np`` (built on first use, then kept)."""
        pt = self._patterns.get(Np)
        if pt is None:
            pt = self._patterns[Np] = ShootingPatterns(Np)
        return pt

    def solve(self, lp: LocalProblem, warm_start: Any = None) -> Any:
        """Solve the shooting form of ``lp`` from the shifted plan and its rollout."""
        sh = shooting_problem(lp, self.patterns(lp.horizon))
        problem = sh.sqpkit_problem()
        self.hessian.problem, self.hessian.sqpkit_problem = sh, problem
        warm = shifted_warm_start(sh, warm_start)
        raw = self.sqp.solve(problem, sh.x0, warm_start=warm)
        if self._one_step is not None and raw.nit == 0 and \
                raw.status is self._sqpkit.Status.MAX_TIME:
            raw = self._one_step.solve(problem, sh.x0, warm_start=warm)
        return _InputsResult(raw, sh.inputs(raw.x), sh)
