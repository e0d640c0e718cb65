"""Middle-size CUTEst problems (100 < n <= 2000), written from their published formulations.

The CUTEst library itself cannot be built here (no Fortran compiler, so no ``pycutest``), so
each problem is written again from the mathematical formulation stated in its SIF file or in
the literature it cites, vectorised in NumPy: the objective and constraints once as functions of
``(x, ops)`` (:data:`NUMPY_OPS` evaluates them with NumPy; :func:`casadi_ops` builds a CasADi
SX graph of the *same* formula, which is how IPOPT gets exact Hessians in the bench), and
hand-written analytic derivatives: the gradient, the sparse constraint Jacobian
(``scipy.sparse.csr_matrix``), the sparse objective Hessian and the constraints' ``hess(x, v)``
(``scipy.sparse.csc_matrix``).  The derivatives are assembled from *element* functions (the
partially separable structure of the SIF files): each element lists the variables it uses and
its gradient and Hessian on them, vectorised over all elements.  ``tests/test_cutest_midsize.py``
checks every derivative against SciPy finite differences and the CasADi graph.

Problems (:data:`PROBLEMS`; ``build(name, size)``; ``size`` is the SIF parameter named in the
table, the bench's instance is ``default``):

===========  ============  ==========  =========  ==============================================
name         kind          parameter   default n  reference value
===========  ============  ==========  =========  ==============================================
ARWHEAD      unconstr.     n           500        0 (x = (1, .., 1, 0))
BDQRTIC      unconstr.     n           500        tight IPOPT
BROYDN3D     unconstr.     n           500        0 (zero residual)
SROSENBR     unconstr.     n           500        0 (x = 1)
GENROSE      unconstr.     n           200        1 (x = 1)
FLETCHCR     unconstr.     n           200        0 (x = 1)
TRIDIA       unconstr.     n           300        0 (zero residual)
NONDQUAR     unconstr.     n           200        0 (x = 0)
WOODS        unconstr.     n           400        0 (x = 1)
CHAINWOO     unconstr.     n           400        1 (x = 1)
DIXMAANA     unconstr.     n = 3m      300        1 (x = 0)
DIXMAANB     unconstr.     n = 3m      300        1 (x = 0)
BDEXP        bounds        n           500        tight IPOPT
CVXBQP1      bounds        n           500        0.045 n (n + 1) / 2 (x = lower bounds)
TORSION      bounds        p (grid)    400        tight IPOPT
OBSTCL       bounds        p (grid)    400        tight IPOPT
JNLBRNG      bounds        p (grid)    400        tight IPOPT
HAGER1       equality      N           1001       SIF SOLTN(500) 0.88079714798
DTOC3        equality      N           299        exact (KKT solve of the QP)
DTOC3L       equality      N           1499       exact (KKT solve of the QP)
LUKVLE1      equality      n           500        0 (x = 1, SIF SOLTN 0.0; global)
LUKVLI1      inequality    n           500        0 (x = 1; global)
CVXQP1       equality      n           1000       tight IPOPT (SIF: 1.08751D+06, 6 digits)
CVXQP2       equality      n           500        tight IPOPT
CVXQP3       equality      n           500        tight IPOPT
POWELL20     inequality    n           500        exact (closed form)
CATENARY     equality      N (links)   303        tight IPOPT
===========  ============  ==========  =========  ==============================================

Sources and fidelity
--------------------
HAGER1, DTOC3, LUKVLE1 and CVXQP1 (hence CVXQP2/3 and CVXBQP1, which differ in the number of
constraints only / have none) were checked against the SIF-derived Python of the public
S2MPJ project (``GrattonToint/S2MPJ``, ``python_problems/*.py``: group scalings, index maps,
start points and the ``SOLTN`` lines quoted above; none of its code is used).  The others follow
the formulations of their SIF headers and sources as we know them (Conn, Gould and Toint's
CUTE collection; Lukšan and Vlček, TR 767, 1999; Dixon and Maany, 1988; Moré, Garbow and
Hillstrom, 1981); where we could not confirm a constant against a SIF file the problem is
marked ``-type`` in its notes (TORSION, OBSTCL, JNLBRNG, CATENARY are MINPACK-2 / COPS-style
5-point discretisations written by us, not CUTEst's exact finite-element forms) and its
reference value is a tight IPOPT solve of *this* formulation (``f_ref`` None here; the bench
computes it).  Where the optimum is known in closed form for this formulation (a zero residual,
a vertex of the bounds, a QP's KKT solve) it is given exactly.  DTOC3L is DTOC3 at N = 500 (a
second size); DTOC3's SIF SOLUTION values are not accurate beyond N = 10 (see its
``ref_source``), so its reference is the exact QP optimum.  LUKVLE1 and LUKVLI1 are nonconvex:
their reference is the global value 0 (at x = 1), and from the standard start IPOPT and sqpkit
may stop at other KKT points (LUKVLE1: f = 6.2324586 at every n we tried).

Examples
--------
>>> from sqpkit.testing import cutest
>>> p = cutest.build("HAGER1", 10)
>>> p.n, p.m, round(p.f_ref, 6)
(21, 10, 0.880972)
>>> kw = p.scipy_kwargs()                          # fun, x0, jac, hess, bounds, constraints
"""

from __future__ import annotations

import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ._interfaces import SolverInterfaces
from .catalogue import _import_casadi

__all__ = ["CutestProblem", "NUMPY_OPS", "PROBLEMS", "build", "casadi_ops", "names"]

INF = np.inf

# An element group: (idx (N, k) int, gradient (N, k), Hessian (N, k, k) or None); constraint
# groups carry the row of each element first: (rows (N,), idx, gradient, Hessian or None).
Elem = tuple[np.ndarray, np.ndarray, "np.ndarray | None"]
CElem = tuple[np.ndarray, np.ndarray, np.ndarray, "np.ndarray | None"]


def _np_interleave(parts: list[np.ndarray]) -> np.ndarray:
    return np.stack([np.asarray(p, dtype=float) for p in parts], axis=1).ravel()


#: Elementwise ``sin, cos, exp, sqrt``; ``sum`` (of all entries); ``concat`` (1-D parts into
#: one); ``interleave`` (equal-length parts p, q, .. into p0, q0, .., p1, q1, ..).
NUMPY_OPS = types.SimpleNamespace(
    sin=np.sin, cos=np.cos, exp=np.exp, sqrt=np.sqrt, sum=np.sum,
    concat=lambda parts: np.concatenate([np.atleast_1d(p) for p in parts]),
    interleave=_np_interleave,
)


def casadi_ops() -> types.SimpleNamespace:
    """The namespace of :data:`NUMPY_OPS` for CasADi ``SX`` column vectors (imports CasADi)."""
    ca = _import_casadi()

    def interleave(parts: list[Any]) -> Any:
        return ca.reshape(ca.horzcat(*parts).T, -1, 1)

    return types.SimpleNamespace(
        sin=ca.sin, cos=ca.cos, exp=ca.exp, sqrt=ca.sqrt, sum=ca.sum1,
        concat=lambda parts: ca.vertcat(*parts), interleave=interleave)


# ---------------------------------------------------------------------- element assembly
def _grad(n: int, elems: list[Elem]) -> np.ndarray:
    g = np.zeros(n)
    for idx, ge, _ in elems:
        g += np.bincount(idx.ravel(), weights=ge.ravel(), minlength=n)
    return g


def _coo_blocks(idx: np.ndarray, H: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    k = idx.shape[1]
    return (np.repeat(idx, k, axis=1).ravel(), np.tile(idx, (1, k)).ravel(), H.ravel())


def _sym_matrix(n: int, blocks: list[tuple[np.ndarray, np.ndarray]]) -> Any:
    rows, cols, vals = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], [np.zeros(0)]
    for idx, H in blocks:
        r, c, v = _coo_blocks(idx, H)
        rows.append(r)
        cols.append(c)
        vals.append(v)
    M = sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(n, n))
    return M.tocsc()  # (duplicates summed)


def _ls(idx: np.ndarray, r: np.ndarray, dr: np.ndarray, d2r: np.ndarray | None = None) -> Elem:
    """The element of ``r^2`` from a residual ``r`` with gradient ``dr`` and Hessian ``d2r``."""
    H = 2.0 * dr[:, :, None] * dr[:, None, :]
    if d2r is not None:
        H = H + 2.0 * r[:, None, None] * d2r
    return idx, 2.0 * r[:, None] * dr, H


def _i(*cols: Any) -> np.ndarray:
    return np.stack([np.asarray(c, dtype=np.int64) for c in cols], axis=1)


def _z(N: int, k: int) -> np.ndarray:
    return np.zeros((N, k, k))


# ---------------------------------------------------------------------- the problem class
ObjFun = Callable[[Any, Any], Any]


@dataclass(eq=False)
class CutestProblem(SolverInterfaces):
    """``min f(x)  s.t.  cl <= c(x) <= cu,  lb <= x <= ub`` with analytic sparse derivatives.

    ``f(x, ops)`` / ``c(x, ops)`` are the formulation (NumPy or CasADi SX through ``ops``);
    ``obj_elems(x)`` / ``con_elems(x)`` the element derivatives the gradient, Jacobian and
    Hessians are assembled from.  ``f_ref`` is the known optimal value (None: none published or
    derivable; the bench compares with a tight IPOPT solve); ``ref_source`` says where it is
    from.  ``kind`` is ``'unconstrained'``, ``'bounds'`` or ``'constrained'``.
    """

    name: str
    size: int
    n: int
    x0: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    f: ObjFun
    obj_elems: Callable[[np.ndarray], list[Elem]]
    c: ObjFun | None = None
    con_elems: Callable[[np.ndarray], list[CElem]] | None = None
    cl: np.ndarray = field(default_factory=lambda: np.zeros(0))
    cu: np.ndarray = field(default_factory=lambda: np.zeros(0))
    f_ref: float | None = None
    ref_source: str = ""
    kind: str = "unconstrained"
    source: str = ""
    notes: str = ""

    def __post_init__(self) -> None:
        for key in ("x0", "lb", "ub", "cl", "cu"):
            arr = np.array(getattr(self, key), dtype=float)
            arr.setflags(write=False)
            setattr(self, key, arr)
        if self.x0.shape != (self.n,) or self.lb.shape != (self.n,) or self.ub.shape != (self.n,):
            raise ValueError(f"{self.name}: x0/lb/ub must have shape ({self.n},)")
        m = self.cons(self.x0).size
        if self.cl.shape != (m,) or self.cu.shape != (m,):
            raise ValueError(f"{self.name}: cl/cu must have shape ({m},) like c(x0)")

    # ------------------------------------------------------------------ values
    @property
    def m(self) -> int:
        """Number of constraint rows (bounds excluded)."""
        return int(self.cl.size)

    def fun(self, x: Any) -> float:
        """Objective value."""
        return float(self.f(np.asarray(x, dtype=float), NUMPY_OPS))

    def cons(self, x: Any) -> np.ndarray:
        """Constraint values ``(m,)``."""
        if self.c is None:
            return np.zeros(0)
        return np.asarray(self.c(np.asarray(x, dtype=float), NUMPY_OPS), dtype=float).ravel()

    # ------------------------------------------------------------------ derivatives
    def grad(self, x: Any) -> np.ndarray:
        """Objective gradient ``(n,)``."""
        return _grad(self.n, self.obj_elems(np.asarray(x, dtype=float)))

    def hess(self, x: Any) -> Any:
        """Objective Hessian ``(n, n)``, ``csc_matrix`` (both triangles)."""
        els = self.obj_elems(np.asarray(x, dtype=float))
        return _sym_matrix(self.n, [(idx, H) for idx, _, H in els if H is not None])

    def jac(self, x: Any) -> Any:
        """Constraint Jacobian ``(m, n)``, ``csr_matrix``."""
        rows, cols, vals = [np.zeros(0, dtype=np.int64)], [np.zeros(0, dtype=np.int64)], \
            [np.zeros(0)]
        for r, idx, g, _ in (self.con_elems(np.asarray(x, dtype=float))
                             if self.con_elems else []):
            rows.append(np.repeat(r, idx.shape[1]))
            cols.append(idx.ravel())
            vals.append(g.ravel())
        return sp.coo_matrix((np.concatenate(vals), (np.concatenate(rows),
                                                     np.concatenate(cols))),
                             shape=(self.m, self.n)).tocsr()

    def cons_hess(self, x: Any, v: Any) -> Any:
        """``sum_i v_i hess c_i(x)``, ``csc_matrix`` (scipy's ``hess(x, v)`` convention)."""
        v = np.asarray(v, dtype=float)
        blocks = [(idx, v[r][:, None, None] * H) for r, idx, _, H in
                  (self.con_elems(np.asarray(x, dtype=float)) if self.con_elems else [])
                  if H is not None]
        return _sym_matrix(self.n, blocks)

    def lagrangian_hess(self, x: Any, v: Any, sigma: float = 1.0) -> Any:
        """``sigma hess f(x) + sum_i v_i hess c_i(x)``, ``csc_matrix``."""
        return (sigma * self.hess(x) + self.cons_hess(x, v)).tocsc()

    def nnz(self) -> dict[str, int]:
        """Nonzeros of the Jacobian and of the Lagrangian Hessian at ``x0`` (both triangles;
        multipliers one)."""
        H = self.lagrangian_hess(self.x0, np.ones(self.m))
        return {"jac": int(self.jac(self.x0).nnz), "hess": int(H.nnz)}

    # ------------------------------------------------------------------ solver interfaces
    def bounds(self) -> Any:
        """``scipy.optimize.Bounds`` or None when no variable is bounded."""
        from scipy.optimize import Bounds

        if np.all(np.isinf(self.lb)) and np.all(np.isinf(self.ub)):
            return None
        return Bounds(np.array(self.lb), np.array(self.ub))

    def casadi_nlp(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The same formulation for ``casadi.nlpsol``: ``({'x', 'f', 'g'}, {lbx, ubx, lbg,
        ubg, x0})`` (CasADi SX; its AD gives IPOPT the exact Hessian)."""
        ca = _import_casadi()
        ops = casadi_ops()
        x = ca.SX.sym("x", self.n)
        f = ca.SX(self.f(x, ops))
        g = ca.SX(self.c(x, ops)) if self.c is not None else ca.SX(0, 1)
        return {"x": x, "f": f, "g": g}, self.casadi_bounds()


def _free(n: int) -> tuple[np.ndarray, np.ndarray]:
    return np.full(n, -INF), np.full(n, INF)


# ---------------------------------------------------------------------- unconstrained
def arwhead(n: int) -> CutestProblem:
    """ARWHEAD: ``sum_{i<n} (x_i^2 + x_n^2)^2 - 4 x_i + 3`` (arrow-head Hessian); x0 = 1."""
    i = np.arange(n - 1)
    last = np.full(n - 1, n - 1)

    def f(x: Any, ops: Any) -> Any:
        q = x[i] ** 2 + x[n - 1] ** 2
        return ops.sum(q * q - 4 * x[i] + 3)

    def el(x: np.ndarray) -> list[Elem]:
        a, z = x[:-1], x[-1]
        q = a * a + z * z
        g = np.stack([4 * q * a - 4, 4 * q * z], axis=1)
        H = np.empty((n - 1, 2, 2))
        H[:, 0, 0] = 4 * q + 8 * a * a
        H[:, 0, 1] = H[:, 1, 0] = 8 * a * z
        H[:, 1, 1] = 4 * q + 8 * z * z
        return [(_i(i, last), g, H)]

    return CutestProblem("ARWHEAD", n, n, np.ones(n), *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: x = (1, .., 1, 0)",
                         source="Conn, Gould, Lescrenier and Toint, 1987 (CUTE)")


def bdqrtic(n: int) -> CutestProblem:
    """BDQRTIC: ``sum_{i<=n-4} (3 - 4 x_i)^2 + (x_i^2 + 2 x_{i+1}^2 + 3 x_{i+2}^2 + 4 x_{i+3}^2
    + 5 x_n^2)^2``; x0 = 1."""
    i = np.arange(n - 4)
    idx = _i(i, i + 1, i + 2, i + 3, np.full(n - 4, n - 1))
    w = np.array([1.0, 2, 3, 4, 5])

    def f(x: Any, ops: Any) -> Any:
        s = (x[i] ** 2 + 2 * x[i + 1] ** 2 + 3 * x[i + 2] ** 2 + 4 * x[i + 3] ** 2
             + 5 * x[n - 1] ** 2)
        return ops.sum((3 - 4 * x[i]) ** 2 + s * s)

    def el(x: np.ndarray) -> list[Elem]:
        X = x[idx]
        s = X ** 2 @ w
        ds = 2 * w * X
        d2s = np.broadcast_to(np.diag(2 * w), (len(i), 5, 5))
        r = 3 - 4 * x[i]
        dr = np.zeros((len(i), 5))
        dr[:, 0] = -4
        return [_ls(idx, s, ds, d2s), _ls(idx, r, dr)]

    return CutestProblem("BDQRTIC", n, n, np.ones(n), *_free(n), f, el, f_ref=None,
                         ref_source="tight IPOPT (SIF: 1.98101D+03 at n = 500, 6 digits)",
                         source="Conn, Gould, Lescrenier and Toint, 1987 (CUTE)")


def broydn3d(n: int) -> CutestProblem:
    """BROYDN3D: Broyden tridiagonal, ``sum_i ((3 - 2 x_i) x_i - x_{i-1} - 2 x_{i+1} + 1)^2``
    (x_0 = x_{n+1} = 0); x0 = -1."""
    i = np.arange(n)
    lo, hi = np.maximum(i - 1, 0), np.minimum(i + 1, n - 1)
    mlo, mhi = (i > 0).astype(float), (i < n - 1).astype(float)

    def f(x: Any, ops: Any) -> Any:
        r = (3 - 2 * x) * x - mlo * x[lo] - 2 * mhi * x[hi] + 1
        return ops.sum(r * r)

    def el(x: np.ndarray) -> list[Elem]:
        r = (3 - 2 * x) * x - mlo * x[lo] - 2 * mhi * x[hi] + 1
        dr = np.stack([3 - 4 * x, -mlo, -2 * mhi], axis=1)
        d2 = _z(n, 3)
        d2[:, 0, 0] = -4
        return [_ls(_i(i, lo, hi), r, dr, d2)]

    return CutestProblem("BROYDN3D", n, n, -np.ones(n), *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: a zero residual", source="Broyden, 1965; MGH 30")


def _rosen_pairs(a: np.ndarray, b: np.ndarray, n: int, scale_b: float = 1.0
                 ) -> tuple[Callable[[Any], Any], Callable[[np.ndarray], list[Elem]]]:
    """Residuals ``10 (x_b - x_a^2)`` and ``(1 - x_{one})`` helpers of the Rosenbrock family."""
    N = len(a)

    def res(x: Any) -> Any:
        return 10 * (x[b] - x[a] ** 2)

    def el(x: np.ndarray) -> list[Elem]:
        d2 = _z(N, 2)
        d2[:, 0, 0] = -20
        dr = np.stack([-20 * x[a], np.full(N, 10.0)], axis=1)
        return [_ls(_i(a, b), 10 * (x[b] - x[a] ** 2), dr, d2)]

    return res, el


def _lin(idx1: np.ndarray, coef: float, shift: float) -> Callable[[np.ndarray], list[Elem]]:
    """Element of ``(coef x_idx + shift)^2``."""
    def el(x: np.ndarray) -> list[Elem]:
        r = coef * x[idx1] + shift
        return [_ls(idx1[:, None], r, np.full((len(idx1), 1), coef))]
    return el


def srosenbr(n: int) -> CutestProblem:
    """SROSENBR: separable Rosenbrock over pairs; x0 = (-1.2, 1, -1.2, 1, ..)."""
    a, b = np.arange(0, n, 2), np.arange(1, n, 2)
    res, el1 = _rosen_pairs(a, b, n)
    el2 = _lin(a, -1.0, 1.0)

    def f(x: Any, ops: Any) -> Any:
        return ops.sum(res(x) ** 2 + (1 - x[a]) ** 2)

    x0 = np.where(np.arange(n) % 2 == 0, -1.2, 1.0)
    return CutestProblem("SROSENBR", n, n, x0, *_free(n), f, lambda x: el1(x) + el2(x),
                         f_ref=0.0, ref_source="exact: x = 1", source="MGH 21 (CUTE)")


def genrose(n: int) -> CutestProblem:
    """GENROSE: ``1 + sum_{i>1} 100 (x_i - x_{i-1}^2)^2 + (x_i - 1)^2``; x0_i = i / (n + 1)."""
    a, b = np.arange(n - 1), np.arange(1, n)
    res, el1 = _rosen_pairs(a, b, n)
    el2 = _lin(b, 1.0, -1.0)

    def f(x: Any, ops: Any) -> Any:
        return 1 + ops.sum(res(x) ** 2 + (x[b] - 1) ** 2)

    x0 = np.arange(1, n + 1) / (n + 1)
    return CutestProblem("GENROSE", n, n, x0, *_free(n), f, lambda x: el1(x) + el2(x),
                         f_ref=1.0, ref_source="exact: x = 1", source="Moré 1990 (CUTE)")


def fletchcr(n: int) -> CutestProblem:
    """FLETCHCR: ``sum_i 100 (x_{i+1} - x_i + 1 - x_i^2)^2``; x0 = 0."""
    a, b = np.arange(n - 1), np.arange(1, n)

    def f(x: Any, ops: Any) -> Any:
        return ops.sum(100 * (x[b] - x[a] + 1 - x[a] ** 2) ** 2)

    def el(x: np.ndarray) -> list[Elem]:
        r = 10 * (x[b] - x[a] + 1 - x[a] ** 2)
        dr = np.stack([10 * (-1 - 2 * x[a]), np.full(n - 1, 10.0)], axis=1)
        d2 = _z(n - 1, 2)
        d2[:, 0, 0] = -20
        return [_ls(_i(a, b), r, dr, d2)]

    return CutestProblem("FLETCHCR", n, n, np.zeros(n), *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: x = 1", source="Fletcher, 1965 (CUTE)")


def tridia(n: int) -> CutestProblem:
    """TRIDIA: ``(x_1 - 1)^2 + sum_{i>1} i (2 x_i - x_{i-1})^2``; x0 = 1."""
    a, b = np.arange(n - 1), np.arange(1, n)
    w = np.sqrt(np.arange(2, n + 1, dtype=float))

    def f(x: Any, ops: Any) -> Any:
        return (x[0] - 1) ** 2 + ops.sum((w * (2 * x[b] - x[a])) ** 2)

    def el(x: np.ndarray) -> list[Elem]:
        r = w * (2 * x[b] - x[a])
        dr = np.stack([-w, 2 * w], axis=1)
        return [_ls(_i(a, b), r, dr)] + _lin(np.array([0]), 1.0, -1.0)(x)

    return CutestProblem("TRIDIA", n, n, np.ones(n), *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: a zero residual", source="Buckley, 1989 (CUTE)")


def nondquar(n: int) -> CutestProblem:
    """NONDQUAR: ``(x_1 - x_2)^2 + (x_{n-1} - x_n)^2 + sum_{i<=n-2} (x_i + x_{i+1} + x_n)^4``
    (singular Hessian at the solution); x0 = (1, -1, 1, -1, ..)."""
    i = np.arange(n - 2)
    idx = _i(i, i + 1, np.full(n - 2, n - 1))

    def f(x: Any, ops: Any) -> Any:
        s = x[i] + x[i + 1] + x[n - 1]
        return (x[0] - x[1]) ** 2 + (x[n - 2] - x[n - 1]) ** 2 + ops.sum(s ** 4)

    def el(x: np.ndarray) -> list[Elem]:
        s = x[i] + x[i + 1] + x[-1]
        g = np.repeat((4 * s ** 3)[:, None], 3, axis=1)
        H = np.broadcast_to((12 * s ** 2)[:, None, None], (n - 2, 3, 3)).copy()
        pair = _i([0, n - 2], [1, n - 1])
        r = x[pair[:, 0]] - x[pair[:, 1]]
        return [(idx, g, H), _ls(pair, r, np.tile([1.0, -1.0], (2, 1)))]

    x0 = np.where(np.arange(n) % 2 == 0, 1.0, -1.0)
    return CutestProblem("NONDQUAR", n, n, x0, *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: x = 0", source="Conn, Gould, Lescrenier and "
                         "Toint, 1987 (CUTE)", notes="Singular at the solution: slow for all.")


def _wood_res(a: np.ndarray, b: np.ndarray, c: np.ndarray, d: np.ndarray, w1: float,
              w2: float) -> tuple[Callable[[Any, Any], Any], Callable[[np.ndarray], list[Elem]]]:
    """The Wood terms on (a, b, c, d): 100 (b - a^2)^2 + (1 - a)^2 + 90 (d - c^2)^2 + (1 - c)^2
    + w1 (b + d - 2)^2 + w2 (b - d)^2."""
    N = len(a)
    s90 = np.sqrt(90.0)

    def f(x: Any, ops: Any) -> Any:
        return ops.sum(100 * (x[b] - x[a] ** 2) ** 2 + (1 - x[a]) ** 2
                       + 90 * (x[d] - x[c] ** 2) ** 2 + (1 - x[c]) ** 2
                       + w1 * (x[b] + x[d] - 2) ** 2 + w2 * (x[b] - x[d]) ** 2)

    def el(x: np.ndarray) -> list[Elem]:
        out = _rosen_pairs(a, b, 0)[1](x) + _lin(a, -1.0, 1.0)(x) + _lin(c, -1.0, 1.0)(x)
        d2 = _z(N, 2)
        d2[:, 0, 0] = -2 * s90
        out.append(_ls(_i(c, d), s90 * (x[d] - x[c] ** 2),
                       np.stack([-2 * s90 * x[c], np.full(N, s90)], axis=1), d2))
        r1, r2 = np.sqrt(w1) * (x[b] + x[d] - 2), np.sqrt(w2) * (x[b] - x[d])
        out.append(_ls(_i(b, d), r1, np.tile(np.sqrt(w1) * np.array([1.0, 1.0]), (N, 1))))
        out.append(_ls(_i(b, d), r2, np.tile(np.sqrt(w2) * np.array([1.0, -1.0]), (N, 1))))
        return out

    return f, el


def woods(n: int) -> CutestProblem:
    """WOODS: n/4 separate Wood functions (MGH 14, with ``10.1 ((x2-1)^2 + (x4-1)^2) + 19.8
    (x2-1)(x4-1)`` written as ``10 (x2 + x4 - 2)^2 + 0.1 (x2 - x4)^2``); x0 = (-3, -1, ..)."""
    k = np.arange(0, n, 4)
    f, el = _wood_res(k, k + 1, k + 2, k + 3, 10.0, 0.1)
    x0 = np.where(np.arange(n) % 2 == 0, -3.0, -1.0)
    return CutestProblem("WOODS", n, n, x0, *_free(n), f, el, f_ref=0.0,
                         ref_source="exact: x = 1", source="MGH 14 (CUTE)")


def chainwoo(n: int) -> CutestProblem:
    """CHAINWOO: ``1 + sum`` of overlapping Wood functions on ``(x_{2k-1}, .., x_{2k+2})``,
    k = 1..n/2-1; x0 = (-3, -1, -3, -1, ..)."""
    k = np.arange(0, n - 2, 2)
    f0, el = _wood_res(k, k + 1, k + 2, k + 3, 10.0, 0.1)

    def f(x: Any, ops: Any) -> Any:
        return 1 + f0(x, ops)

    x0 = np.where(np.arange(n) % 2 == 0, -3.0, -1.0)
    return CutestProblem("CHAINWOO", n, n, x0, *_free(n), f, el, f_ref=1.0,
                         ref_source="exact: x = 1 (every residual zero)",
                         source="Conn, Gould, Lescrenier and Toint, 1987 (CUTE)")


def _dixmaan(name: str, n: int, beta: float, gamma: float, delta: float) -> CutestProblem:
    """Dixon-Maany, alpha = 1, all exponents 0: ``1 + sum x_i^2 + beta sum x_i^2 (x_{i+1} +
    x_{i+1}^2)^2 + gamma sum_{i<=2m} x_i^2 x_{i+m}^4 + delta sum_{i<=m} x_i x_{i+2m}``."""
    if n % 3:
        raise ValueError(f"{name}: n must be a multiple of 3; got {n}")
    m = n // 3
    p2, q2 = np.arange(n - 1), np.arange(1, n)
    p3, q3 = np.arange(2 * m), np.arange(m, 3 * m)
    p4, q4 = np.arange(m), np.arange(2 * m, 3 * m)

    def f(x: Any, ops: Any) -> Any:
        u = x[q2] + x[q2] ** 2
        return (1 + ops.sum(x ** 2) + beta * ops.sum(x[p2] ** 2 * u ** 2)
                + gamma * ops.sum(x[p3] ** 2 * x[q3] ** 4) + delta * ops.sum(x[p4] * x[q4]))

    def el(x: np.ndarray) -> list[Elem]:
        out: list[Elem] = [(np.arange(n)[:, None], 2 * x[:, None],
                            np.full((n, 1, 1), 2.0))]
        p, q = x[p2], x[q2]
        u, du = q + q * q, 1 + 2 * q
        H = np.empty((n - 1, 2, 2))
        H[:, 0, 0] = 2 * beta * u * u
        H[:, 0, 1] = H[:, 1, 0] = 4 * beta * p * u * du
        H[:, 1, 1] = 2 * beta * p * p * (du * du + 2 * u)
        out.append((_i(p2, q2), np.stack([2 * beta * p * u * u, 2 * beta * p * p * u * du], 1), H))
        p, q = x[p3], x[q3]
        H = np.empty((2 * m, 2, 2))
        H[:, 0, 0] = 2 * gamma * q ** 4
        H[:, 0, 1] = H[:, 1, 0] = 8 * gamma * p * q ** 3
        H[:, 1, 1] = 12 * gamma * p * p * q * q
        out.append((_i(p3, q3), np.stack([2 * gamma * p * q ** 4, 4 * gamma * p * p * q ** 3],
                                         1), H))
        H = np.zeros((m, 2, 2))
        H[:, 0, 1] = H[:, 1, 0] = delta
        out.append((_i(p4, q4), delta * np.stack([x[q4], x[p4]], 1), H))
        return out

    return CutestProblem(name, n, n, np.full(n, 2.0), *_free(n), f, el, f_ref=1.0,
                         ref_source="exact: x = 0 (quadratic part positive definite, the rest "
                         ">= 0)", source="Dixon and Maany, 1988 (CUTE)")


def dixmaana(n: int) -> CutestProblem:
    """DIXMAANA: Dixon-Maany with beta = 0, gamma = delta = 0.125; x0 = 2."""
    return _dixmaan("DIXMAANA", n, 0.0, 0.125, 0.125)


def dixmaanb(n: int) -> CutestProblem:
    """DIXMAANB: Dixon-Maany with beta = gamma = delta = 0.0625; x0 = 2."""
    return _dixmaan("DIXMAANB", n, 0.0625, 0.0625, 0.0625)


# ---------------------------------------------------------------------- bound-constrained
def bdexp(n: int) -> CutestProblem:
    """BDEXP: ``sum_{i<=n-2} (x_i + x_{i+1}) exp(-x_{i+2} (x_i + x_{i+1}))``, ``x >= 0``;
    x0 = 1."""
    i = np.arange(n - 2)
    idx = _i(i, i + 1, i + 2)

    def f(x: Any, ops: Any) -> Any:
        s = x[i] + x[i + 1]
        return ops.sum(s * ops.exp(-x[i + 2] * s))

    def el(x: np.ndarray) -> list[Elem]:
        s, z = x[i] + x[i + 1], x[i + 2]
        E = np.exp(-z * s)
        ts, tz = E * (1 - s * z), -s * s * E
        tss, tsz, tzz = z * E * (s * z - 2), -s * E * (2 - s * z), s ** 3 * E
        H = np.empty((n - 2, 3, 3))
        H[:, :2, :2] = tss[:, None, None]
        H[:, :2, 2] = H[:, 2, :2] = tsz[:, None]
        H[:, 2, 2] = tzz
        return [(idx, np.stack([ts, ts, tz], 1), H)]

    return CutestProblem("BDEXP", n, n, np.ones(n), np.zeros(n), np.full(n, INF), f, el,
                         kind="bounds", ref_source="tight IPOPT",
                         source="Conn, Gould and Toint, 1988 (CUTE)")


def _cvx_terms(n: int) -> tuple[np.ndarray, np.ndarray]:
    i = np.arange(n)
    return _i(i, (2 * i + 1) % n, (3 * i + 2) % n), 0.5 * (i + 1.0)


def _cvx_f(n: int) -> tuple[ObjFun, Callable[[np.ndarray], list[Elem]]]:
    """``sum_i (i/2) (x_i + x_{(2i-1) mod n + 1} + x_{(3i-1) mod n + 1})^2`` (1-based)."""
    idx, w = _cvx_terms(n)
    sw = np.sqrt(w)

    def f(x: Any, ops: Any) -> Any:
        s = x[idx[:, 0]] + x[idx[:, 1]] + x[idx[:, 2]]
        return ops.sum(w * s * s)

    def el(x: np.ndarray) -> list[Elem]:
        r = sw * x[idx].sum(axis=1)
        return [_ls(idx, r, np.repeat(sw[:, None], 3, axis=1))]

    return f, el


def cvxbqp1(n: int) -> CutestProblem:
    """CVXBQP1: the CVXQP objective with ``0.1 <= x <= 10`` only; x0 = 0.5."""
    f, el = _cvx_f(n)
    return CutestProblem("CVXBQP1", n, n, np.full(n, 0.5), np.full(n, 0.1), np.full(n, 10.0),
                         f, el, f_ref=0.045 * n * (n + 1) / 2, kind="bounds",
                         ref_source="exact: x = 0.1 (the gradient is positive there; convex)",
                         source="Gould, 1995 (CUTE)")


def _grid(p: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interior p x p grid (row-major): horizontal and vertical interior edges, and the number
    of boundary neighbours of every node."""
    k = np.arange(p * p).reshape(p, p)
    hor = (k[:, :-1].ravel(), k[:, 1:].ravel())
    ver = (k[:-1, :].ravel(), k[1:, :].ravel())
    nb = np.zeros((p, p))
    nb[0, :] += 1
    nb[-1, :] += 1
    nb[:, 0] += 1
    nb[:, -1] += 1
    return np.concatenate([hor[0], ver[0]]), np.concatenate([hor[1], ver[1]]), nb.ravel(), k


def _energy(name: str, p: int, w_edge: np.ndarray, w_bnd: np.ndarray, load: np.ndarray,
            lb: np.ndarray, ub: np.ndarray, x0: np.ndarray, notes: str, source: str
            ) -> CutestProblem:
    """``0.5 sum_edges w_e (v_a - v_b)^2 + 0.5 sum_i w_bnd_i v_i^2 - sum_i load_i v_i`` (the
    5-point Dirichlet energy, zero boundary values) under bounds."""
    A, B, _, _ = _grid(p)
    n = p * p
    se = np.sqrt(0.5 * w_edge)
    sb = np.sqrt(0.5 * w_bnd)

    def f(x: Any, ops: Any) -> Any:
        return (ops.sum(0.5 * w_edge * (x[A] - x[B]) ** 2) + ops.sum(0.5 * w_bnd * x ** 2)
                - ops.sum(load * x))

    def el(x: np.ndarray) -> list[Elem]:
        ii = np.arange(n)
        out = [_ls(_i(A, B), se * (x[A] - x[B]), np.stack([se, -se], 1)),
               _ls(ii[:, None], sb * x, sb[:, None])]
        out.append((ii[:, None], -load[:, None], None))
        return out

    return CutestProblem(name, p, n, x0, lb, ub, f, el, kind="bounds",
                         ref_source="tight IPOPT", source=source, notes=notes)


def torsion(p: int) -> CutestProblem:
    """TORSION-type: elastic-plastic torsion, ``min 0.5 |grad v|^2 - c v`` on the unit square,
    c = 5, ``|v| <= dist(., boundary)``, 5-point differences on a p x p interior grid;
    x0 = dist."""
    h = 1.0 / (p + 1)
    A, _, nb, k = _grid(p)
    r, c = np.divmod(np.arange(p * p), p)
    dist = h * np.minimum(np.minimum(r + 1, c + 1), np.minimum(p - r, p - c))
    return _energy("TORSION", p, np.ones(A.size), nb, np.full(p * p, 5.0 * h * h), -dist, dist,
                   dist.copy(), "MINPACK-2 dtorsfg / COPS 15 / CUTEst TORSION1 form, written as "
                   "the 5-point energy (not CUTEst's exact triangle quadrature)",
                   "Averick, Carter, Moré and Xue, MINPACK-2, 1992")


def obstcl(p: int) -> CutestProblem:
    """OBSTCL-type: obstacle problem, ``min 0.5 |grad v|^2 - v`` on the unit square with
    ``(sin(9.2 pi x) sin(9.3 pi y))^3 <= v <= (sin(9.2 pi x) sin(9.3 pi y))^2 + 0.02``,
    5-point differences; x0 = max(lower, 0)."""
    h = 1.0 / (p + 1)
    A, _, nb, _ = _grid(p)
    r, c = np.divmod(np.arange(p * p), p)
    s = np.sin(9.2 * np.pi * (c + 1) * h) * np.sin(9.3 * np.pi * (r + 1) * h)
    lo, up = s ** 3, s ** 2 + 0.02
    return _energy("OBSTCL", p, np.ones(A.size), nb, np.full(p * p, h * h), lo, up,
                   np.maximum(lo, 0.0), "MINPACK-2 dobsfg's obstacles (CUTEst OBSTCLAE family), "
                   "5-point energy", "Averick, Carter, Moré and Xue, MINPACK-2, 1992")


def jnlbrng(p: int) -> CutestProblem:
    """JNLBRNG-type: journal bearing, ``min 0.5 w_q |grad v|^2 - w_l v`` on [0, 2 pi] x [0, 2 b]
    (b = 10, eccentricity 0.1, ``w_q = (1 + 0.1 cos x)^3``, ``w_l = 0.1 sin x``), ``v >= 0``,
    5-point differences (edge weights at edge midpoints); x0 = max(sin x, 0)."""
    ecc, b = 0.1, 10.0
    hx, hy = 2 * np.pi / (p + 1), 2 * b / (p + 1)
    k = np.arange(p * p).reshape(p, p)  # rows: y, columns: x

    def wq(xc: np.ndarray) -> np.ndarray:
        return (1 + ecc * np.cos(xc)) ** 3

    xs = (np.arange(p) + 1) * hx
    # horizontal edges (x direction): between columns j, j+1 at x = (j + 1.5) hx
    wh = np.broadcast_to(wq((np.arange(p - 1) + 1.5) * hx) * hy / hx, (p, p - 1)).ravel()
    wv = np.broadcast_to(wq(xs) * hx / hy, (p - 1, p)).ravel()
    w_edge = np.concatenate([wh, wv])
    wb = np.zeros((p, p))
    wb[:, 0] += wq(np.full(p, 0.5 * hx)) * hy / hx
    wb[:, -1] += wq(np.full(p, (p + 0.5) * hx)) * hy / hx
    wb[0, :] += wq(xs) * hx / hy
    wb[-1, :] += wq(xs) * hx / hy
    load = np.broadcast_to(ecc * np.sin(xs) * hx * hy, (p, p)).ravel()
    n = p * p
    x0 = np.broadcast_to(np.maximum(np.sin(xs), 0.0), (p, p)).ravel()
    del k
    return _energy("JNLBRNG", p, w_edge, wb.ravel(), load, np.zeros(n), np.full(n, INF),
                   x0.copy(), "MINPACK-2 djbofg / COPS 16 / CUTEst JNLBRNG1 data, 5-point "
                   "energy", "Averick, Carter, Moré and Xue, MINPACK-2, 1992")


# ---------------------------------------------------------------------- constrained
def hager1(N: int) -> CutestProblem:
    """HAGER1: ``min 0.5 x_N^2 + (1 / (2N)) sum u_i^2`` s.t. ``(N - 1/2) x_i - (N + 1/2)
    x_{i-1} - u_i = 0``, ``x_0 = 1`` (fixed by bounds); variables ``(x_0..x_N, u_1..u_N)``;
    x0 = 0 but x_0 = 1."""
    n = 2 * N + 1
    i = np.arange(1, N + 1)
    u = N + i

    def f(x: Any, ops: Any) -> Any:
        return 0.5 * x[N] ** 2 + ops.sum(x[u] ** 2) / (2 * N)

    def c(x: Any, ops: Any) -> Any:
        return (N - 0.5) * x[i] - (N + 0.5) * x[i - 1] - x[u]

    def el(x: np.ndarray) -> list[Elem]:
        return [(np.array([[N]]), np.array([[x[N]]]), np.ones((1, 1, 1))),
                (u[:, None], x[u][:, None] / N, np.full((N, 1, 1), 1.0 / N))]

    def cel(x: np.ndarray) -> list[CElem]:
        g = np.tile([N - 0.5, -(N + 0.5), -1.0], (N, 1))
        return [(i - 1, _i(i, i - 1, u), g, None)]

    lb, ub = _free(n)
    lb[0] = ub[0] = 1.0
    x0 = np.zeros(n)
    x0[0] = 1.0
    sol = {10: 0.88097222455, 50: 0.88080408397, 100: 0.88079882866, 500: 0.88079714798,
           1000: 0.88079709548, 5000: 0.88079708841}
    return CutestProblem("HAGER1", N, n, x0, lb, ub, f, el, c, cel, np.zeros(N), np.zeros(N),
                         f_ref=sol.get(N), ref_source=f"SIF SOLTN({N})" if N in sol else
                         "tight IPOPT", kind="constrained", source="Hager, SIAM J. Numer. Anal. "
                         "27(4), 1990, problem P1 (CUTE HAGER1)")


def dtoc3(N: int, name: str = "DTOC3") -> CutestProblem:
    """DTOC3: ``min sum_{t<N} (S/2) (2 y1_{t+1}^2 + y2_{t+1}^2 + 6 u_t^2)`` (S = 1/N) s.t.
    ``y1_{t+1} = y1_t + S y2_t``, ``y2_{t+1} = y2_t - S y1_t + S u_t``, ``y_1 = (15, 5)`` (fixed
    by bounds); variables ``(u_1..u_{N-1}, y1_1, y2_1, .., y1_N, y2_N)``; x0 = 0 but y_1."""
    S = 1.0 / N
    n = 3 * N - 1
    t = np.arange(N - 1)  # t = 1..N-1 (0-based)
    U = t
    Y1 = (N - 1) + 2 * np.arange(N)
    Y2 = Y1 + 1

    def f(x: Any, ops: Any) -> Any:
        return 0.5 * S * ops.sum(2 * x[Y1[1:]] ** 2 + x[Y2[1:]] ** 2 + 6 * x[U] ** 2)

    def c(x: Any, ops: Any) -> Any:
        return ops.interleave([x[Y1[:-1]] + S * x[Y2[:-1]] - x[Y1[1:]],
                               x[Y2[:-1]] - S * x[Y1[:-1]] + S * x[U] - x[Y2[1:]]])

    def el(x: np.ndarray) -> list[Elem]:
        out: list[Elem] = []
        for idx, w in ((Y1[1:], 2.0), (Y2[1:], 1.0), (U, 6.0)):
            out.append((idx[:, None], (S * w * x[idx])[:, None], np.full((N - 1, 1, 1), S * w)))
        return out

    def cel(x: np.ndarray) -> list[CElem]:
        g1 = np.tile([1.0, S, -1.0], (N - 1, 1))
        g2 = np.tile([1.0, -S, S, -1.0], (N - 1, 1))
        return [(2 * t, _i(Y1[:-1], Y2[:-1], Y1[1:]), g1, None),
                (2 * t + 1, _i(Y2[:-1], Y1[:-1], U, Y2[1:]), g2, None)]

    lb, ub = _free(n)
    lb[Y1[0]] = ub[Y1[0]] = 15.0
    lb[Y2[0]] = ub[Y2[0]] = 5.0
    x0 = np.zeros(n)
    x0[Y1[0]], x0[Y2[0]] = 15.0, 5.0
    sol = {10: 224.590381002, 50: 233.278523083, 100: 234.286202920, 500: 235.084407947,
           1000: 235.182824435}
    m = 2 * (N - 1)
    p = CutestProblem(name, N, n, x0, lb, ub, f, el, c, cel, np.zeros(m), np.zeros(m),
                      kind="constrained", source="Coleman and Liao, 1992, problem 3 (CUTE "
                      "DTOC3)", notes="A convex equality-constrained QP.")
    p.f_ref = _equality_qp_optimum(p)
    p.ref_source = ("exact: one sparse KKT solve of the QP"
                    + (f" (SIF SOLUTION({N}) {sol[N]}: agrees to 4e-9 at N = 10, but is "
                       "off by 8e-7 / 6e-6 / 2e-7 relative at N = 50 / 100 / 500)"
                       if N in sol else ""))
    return p


def _equality_qp_optimum(p: CutestProblem) -> float:
    """The optimum of an equality-constrained convex QP whose only bounds fix variables
    (``lb == ub``): one sparse KKT solve."""
    from scipy.sparse.linalg import spsolve

    fixed = np.flatnonzero(p.lb == p.ub)
    x = np.zeros(p.n)
    E = sp.csr_matrix((np.ones(fixed.size), (np.arange(fixed.size), fixed)),
                      shape=(fixed.size, p.n))
    K = sp.bmat([[p.hess(x), p.jac(x).T, E.T], [p.jac(x), None, None], [E, None, None]],
                format="csc")
    sol = spsolve(K, np.concatenate([-p.grad(x), -p.cons(x), p.lb[fixed]]))
    return p.fun(sol[:p.n])


def dtoc3l(N: int) -> CutestProblem:
    """DTOC3 at a larger N (the bench's second size)."""
    return dtoc3(N, "DTOC3L")


def _lukvl(name: str, n: int, ineq: bool) -> CutestProblem:
    """Lukšan-Vlček 5.1: chained Rosenbrock ``sum 100 (x_i^2 - x_{i+1})^2 + (x_i - 1)^2`` with
    ``3 x_{k+1}^3 + 2 x_{k+2} - 5 + sin(x_{k+1} - x_{k+2}) sin(x_{k+1} + x_{k+2}) + 4 x_{k+1}
    - x_k exp(x_k - x_{k+1}) - 3 = 0`` (or ``<= 0``), k = 1..n-2; x0 = (-1.2, 1, ..)."""
    a, b = np.arange(n - 1), np.arange(1, n)
    k = np.arange(n - 2)
    res, rel = _rosen_pairs(a, b, n)

    def f(x: Any, ops: Any) -> Any:
        return ops.sum(res(x) ** 2 + (x[a] - 1) ** 2)

    def c(x: Any, ops: Any) -> Any:
        p, q, r = x[k], x[k + 1], x[k + 2]
        return (3 * q ** 3 + 2 * r - 5 + ops.sin(q - r) * ops.sin(q + r) + 4 * q
                - p * ops.exp(p - q) - 3)

    def cel(x: np.ndarray) -> list[CElem]:
        p, q, r = x[k], x[k + 1], x[k + 2]
        E = np.exp(p - q)
        # sin(q - r) sin(q + r) = (cos 2r - cos 2q) / 2
        g = np.stack([-(1 + p) * E, 9 * q * q + np.sin(2 * q) + p * E + 4,
                      2 - np.sin(2 * r)], 1)
        H = np.zeros((n - 2, 3, 3))
        H[:, 0, 0] = -(2 + p) * E
        H[:, 0, 1] = H[:, 1, 0] = (1 + p) * E
        H[:, 1, 1] = 18 * q + 2 * np.cos(2 * q) - p * E
        H[:, 2, 2] = -2 * np.cos(2 * r)
        return [(k, _i(k, k + 1, k + 2), g, H)]

    x0 = np.where(np.arange(n) % 2 == 0, -1.2, 1.0)
    m = n - 2
    cl = np.full(m, -INF) if ineq else np.zeros(m)
    return CutestProblem(name, n, n, x0, *_free(n), f,
                         lambda x: rel(x) + _lin(a, 1.0, -1.0)(x), c, cel, cl, np.zeros(m),
                         f_ref=0.0, ref_source="exact: x = 1 is feasible and f >= 0"
                         + ("" if ineq else " (SIF SOLTN 0.0)"), kind="constrained",
                         source="Lukšan and Vlček, TR 767, 1999, problem 5.1 (CUTEst "
                         + ("LUKVLI1: the constraints as <= 0)" if ineq else "LUKVLE1)"))


def lukvle1(n: int) -> CutestProblem:
    """LUKVLE1 (equality constraints)."""
    return _lukvl("LUKVLE1", n, False)


def lukvli1(n: int) -> CutestProblem:
    """LUKVLI1 (the same constraints as inequalities ``<= 0``)."""
    return _lukvl("LUKVLI1", n, True)


def _cvxqp(name: str, n: int, m: int, f_ref_note: str) -> CutestProblem:
    """CVXQP: the CVXBQP1 objective, ``0.1 <= x <= 10``, and m linear equalities
    ``x_i + 2 x_{(4i-1) mod n + 1} + 3 x_{(5i-1) mod n + 1} = 6`` (1-based); x0 = 0.5."""
    f, el = _cvx_f(n)
    i = np.arange(m)
    idx = _i(i, (4 * i + 3) % n, (5 * i + 4) % n)

    def c(x: Any, ops: Any) -> Any:
        return x[idx[:, 0]] + 2 * x[idx[:, 1]] + 3 * x[idx[:, 2]]

    def cel(x: np.ndarray) -> list[CElem]:
        return [(i, idx, np.tile([1.0, 2.0, 3.0], (m, 1)), None)]

    return CutestProblem(name, n, n, np.full(n, 0.5), np.full(n, 0.1), np.full(n, 10.0), f, el,
                         c, cel, np.full(m, 6.0), np.full(m, 6.0), f_ref=None,
                         ref_source=f"tight IPOPT{f_ref_note}", kind="constrained",
                         source="Gould, 1995 (CUTE " + name + ")")


def cvxqp1(n: int) -> CutestProblem:
    """CVXQP1: m = n / 2 equalities."""
    return _cvxqp("CVXQP1", n, n // 2, " (SIF: 1.08751D+06 at n = 1000, 6 digits)"
                  if n == 1000 else "")


def cvxqp2(n: int) -> CutestProblem:
    """CVXQP2: m = n / 4 equalities."""
    return _cvxqp("CVXQP2", n, n // 4, "")


def cvxqp3(n: int) -> CutestProblem:
    """CVXQP3: m = 3 n / 4 equalities."""
    return _cvxqp("CVXQP3", n, 3 * n // 4, "")


def powell20(n: int) -> CutestProblem:
    """POWELL20: ``min 0.5 sum x_i^2`` s.t. ``x_{k+1} - x_k >= -0.5 + (-1)^k k`` (k = 1..n-1) and
    ``x_1 - x_n >= n - 0.5`` (n even: the constraints sum to an equality, so every one is
    active and they are linearly dependent); x0 = 0."""
    if n % 2:
        raise ValueError(f"POWELL20: n must be even; got {n}")
    k = np.arange(1, n)
    bk = -0.5 + np.where(k % 2 == 0, 1.0, -1.0) * k

    def f(x: Any, ops: Any) -> Any:
        return 0.5 * ops.sum(x ** 2)

    def c(x: Any, ops: Any) -> Any:
        return ops.concat([x[k] - x[k - 1], x[0:1] - x[n - 1:n]])

    def el(x: np.ndarray) -> list[Elem]:
        return [(np.arange(n)[:, None], x[:, None], np.ones((n, 1, 1)))]

    def cel(x: np.ndarray) -> list[CElem]:
        return [(k - 1, _i(k, k - 1), np.tile([1.0, -1.0], (n - 1, 1)), None),
                (np.array([n - 1]), np.array([[0, n - 1]]), np.array([[1.0, -1.0]]), None)]

    cl = np.concatenate([bk, [n - 0.5]])
    # every constraint active: x = s - mean(s) with s the partial sums of the bounds b_k
    s = np.concatenate([[0.0], np.cumsum(bk)])
    f_ref = 0.5 * float(np.sum((s - s.mean()) ** 2))
    return CutestProblem("POWELL20", n, n, np.zeros(n), *_free(n), f, el, c, cel, cl,
                         np.full(n, INF), kind="constrained", f_ref=f_ref,
                         ref_source="exact: the feasible set is the line x = s + t 1 (all "
                         "constraints active), minimised at t = -mean(s)",
                         source="Powell, 'On the quadratic programming algorithm of Goldfarb "
                         "and Idnani', 1985 (CUTE POWELL20)")


def catenary(N: int) -> CutestProblem:
    """CATENARY-type: a chain of N links of length L = 1.5 / N between (0, 0, 0) and (1, 0, 0)
    (end points fixed by bounds), ``min sum_i z_i`` (potential energy, unit weights) s.t.
    ``|p_{i+1} - p_i|^2 = L^2``; variables ``(x, y, z)`` of the N + 1 points; x0: the straight
    line, z = 0."""
    n = 3 * (N + 1)
    L2 = (1.5 / N) ** 2
    i = np.arange(N)
    P = np.arange(N + 1) * 3
    Z = P + 2

    def f(x: Any, ops: Any) -> Any:
        return ops.sum(x[Z])

    def c(x: Any, ops: Any) -> Any:
        d = [x[P[1:] + j] - x[P[:-1] + j] for j in range(3)]
        return d[0] ** 2 + d[1] ** 2 + d[2] ** 2

    def el(x: np.ndarray) -> list[Elem]:
        return [(Z[:, None], np.ones((N + 1, 1)), None)]

    def cel(x: np.ndarray) -> list[CElem]:
        idx = np.concatenate([np.stack([P[:-1] + j, P[1:] + j], 1) for j in range(3)], 1)
        d = x[idx[:, 1::2]] - x[idx[:, 0::2]]  # (N, 3)
        g = np.empty((N, 6))
        g[:, 0::2], g[:, 1::2] = -2 * d, 2 * d
        H = np.zeros((N, 6, 6))
        blk = np.array([[2.0, -2.0], [-2.0, 2.0]])
        for j in range(3):
            H[:, 2 * j:2 * j + 2, 2 * j:2 * j + 2] = blk
        return [(i, idx, g, H)]

    lb, ub = _free(n)
    lb[0:3] = ub[0:3] = 0.0
    lb[3 * N:3 * N + 3] = ub[3 * N:3 * N + 3] = [1.0, 0.0, 0.0]
    x0 = np.zeros(n)
    x0[P] = np.arange(N + 1) / N
    return CutestProblem("CATENARY", N, n, x0, lb, ub, f, el, c, cel, np.full(N, L2),
                         np.full(N, L2), kind="constrained", ref_source="tight IPOPT",
                         source="CUTE CATENARY (Toint), written as a unit-weight chain",
                         notes="Nonconvex equalities; y stays 0 by symmetry.")


# ---------------------------------------------------------------------- registry
#: name -> (builder, the bench's size, a small size for the tests)
PROBLEMS: dict[str, tuple[Callable[[int], CutestProblem], int, int]] = {
    "ARWHEAD": (arwhead, 500, 12),
    "BDQRTIC": (bdqrtic, 500, 12),
    "BROYDN3D": (broydn3d, 500, 12),
    "SROSENBR": (srosenbr, 500, 12),
    "GENROSE": (genrose, 200, 12),
    "FLETCHCR": (fletchcr, 200, 12),
    "TRIDIA": (tridia, 300, 12),
    "NONDQUAR": (nondquar, 200, 12),
    "WOODS": (woods, 400, 12),
    "CHAINWOO": (chainwoo, 400, 12),
    "DIXMAANA": (dixmaana, 300, 12),
    "DIXMAANB": (dixmaanb, 300, 12),
    "BDEXP": (bdexp, 500, 12),
    "CVXBQP1": (cvxbqp1, 500, 12),
    "TORSION": (torsion, 20, 4),
    "OBSTCL": (obstcl, 20, 4),
    "JNLBRNG": (jnlbrng, 20, 4),
    "HAGER1": (hager1, 500, 10),
    "DTOC3": (dtoc3, 100, 10),
    "DTOC3L": (dtoc3l, 500, 10),
    "LUKVLE1": (lukvle1, 500, 12),
    "LUKVLI1": (lukvli1, 500, 12),
    "CVXQP1": (cvxqp1, 1000, 12),
    "CVXQP2": (cvxqp2, 500, 12),
    "CVXQP3": (cvxqp3, 500, 12),
    "POWELL20": (powell20, 500, 12),
    "CATENARY": (catenary, 100, 6),
}


def names() -> list[str]:
    """The problem names, in :data:`PROBLEMS` order."""
    return list(PROBLEMS)


def build(name: str, size: int | None = None) -> CutestProblem:
    """Problem ``name`` at SIF parameter ``size`` (default: the bench's size)."""
    try:
        builder, default, _ = PROBLEMS[name]
    except KeyError:
        raise KeyError(f"unknown problem {name!r}; choose from {names()}") from None
    return builder(default if size is None else int(size))
