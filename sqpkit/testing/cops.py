"""Large sparse nonlinear programs from COPS 3.0, parametrised by mesh size.

Dolan, Moré and Munson, "Benchmarking Optimization Software with COPS 3.0", Argonne National
Laboratory, ANL/MCS-TM-273 (2004).  Each problem is written once, *vectorised over the mesh*, as
functions of ``(x, ops)`` (:data:`NUMPY_VOPS` evaluates with NumPy, :func:`casadi_vops` builds a
CasADi SX graph), in the same spirit as the rest of :mod:`sqpkit.testing`.  From the symbolic
form CasADi gives exact *sparse* derivatives: the objective gradient, the constraint Jacobian
(``scipy.sparse.csr_matrix``), the objective Hessian and the constraints' ``hess(x, v)``
(``scipy.sparse.csc_matrix``), each with a fixed sparsity pattern computed once.  Values are
NumPy (no CasADi call); derivatives are one call of a compiled CasADi function written straight
into a preallocated nonzero buffer (no Python loop over mesh points anywhere).  Measured on the
2-core bench machine under load: building the four derivative functions (once per instance,
lazily) takes 0.4 s at n = 10^4 (chain) and 7 to 41 s at n ~ 10^5 (chain 7 s, rocket 8 s,
robot 21 s, minsurf 41 s); one evaluation of gradient, Jacobian and both Hessians then takes
2 to 75 ms at n ~ 10^5, against 0.1 to 10 ms for the NumPy values.  (CasADi's ``cse`` option is
left off: it made the build quadratic, 7 s at n = 10^4.)

Problems (:data:`PROBLEMS`; ``build(name, size)``):

=========  ===========================  ==========================  ==================
name       COPS 3.0 section             size argument               variables n
=========  ===========================  ==========================  ==================
chain      4  Hanging chain             ``nh`` intervals            ``4 (nh + 1)``
robot      8  Robot arm                 ``nh``                      ``9 (nh + 1) + 1``
steering   9  Particle steering         ``nh``                      ``5 (nh + 1) + 1``
rocket     10 Goddard rocket            ``nh``                      ``4 (nh + 1) + 1``
glider     11 Hang glider               ``nh``                      ``5 (nh + 1) + 1``
catmix     14 Catalyst mixing           ``nh`` collocation elems    ``23 nh + 2``
torsion    15 Elastic-plastic torsion   ``nx = ny`` interior nodes  ``nx ny``
bearing    16 Journal bearing           ``nx = ny``                 ``nx ny``
minsurf    17 Minimal surface           ``nx = ny``                 ``nx ny``
=========  ===========================  ==========================  ==================

Formulations follow the report's AMPL models as transcribed (and reviewed against each other)
in the public JuMP and ExaModels ports of COPS, ``MadNLP/COPSBenchmark.jl``
(``ext/COPSBenchmarkJuMP/*.jl``, constants in ``src/*.jl``).  Two deliberate differences, both
leaving the optimum unchanged: on the PDE problems (torsion, bearing, minsurf) the boundary nodes,
which the models fix by constraints or by equal bounds, are eliminated (the variables are the
interior nodes); and the optimal-control problems store the mesh *stage-wise* (all variables of
mesh point k together, free final time last), so that Jacobians and Hessians are banded.

Reference values
----------------
:data:`REFERENCE` holds the objective values of the COPS 3.0 report (in this module's sign:
the maximisation problems rocket and glider are negated) at one mesh size per problem, as quoted
with their mesh sizes in ``test/runtests.jl`` of COPSBenchmark.jl ("Reference values from
http://www.mcs.anl.gov/~more/cops/cops3.pdf"; chain's size there is the number of variables,
800, i.e. nh = 200).  They carry 5 or 6 significant digits, truncated, so agreement is checked
to the digits given (:meth:`LargeProblem.matches_reference`); IPOPT at tol 1e-10 reproduces all
of them but robot's (9.1413955 at nh = 200 against the report's 9.14138, 1.7e-6 relative).  The
full per-size tables of the report (nh = 100, 200, 400, 800 and the 25..100 grids) were not
available to us as text; at other sizes the bench compares with IPOPT's value.

Examples
--------
>>> from sqpkit.testing import cops
>>> p = cops.build("chain", 50)                   # doctest: +SKIP
>>> p.n, p.m, p.jac(p.x0).nnz                     # doctest: +SKIP
(204, 155, ...)
>>> problem = p.sqpkit_problem()                  # doctest: +SKIP
"""

from __future__ import annotations

import math
import threading
import types
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ._interfaces import SolverInterfaces
from .catalogue import _import_casadi

__all__ = [
    "LargeProblem",
    "NUMPY_VOPS",
    "PROBLEMS",
    "REFERENCE",
    "build",
    "casadi_vops",
    "names",
]

INF = np.inf


# ---------------------------------------------------------------------- vectorised ops
def _np_cols(x: np.ndarray, rows: int, k: int) -> list[np.ndarray]:
    M = x.reshape(rows, k)
    return [M[:, j] for j in range(k)]


def _np_embed(x: np.ndarray, nx: int, ny: int, boundary: np.ndarray) -> np.ndarray:
    G = np.array(boundary, dtype=float, copy=True)
    G[1:-1, 1:-1] = x.reshape(nx, ny)
    return G


#: Vectorised elementary functions for NumPy evaluation: the elementwise ``sin, cos, exp,
#: sqrt, log``; ``sum`` (of every entry), ``concat`` (a list of 1-D vectors into one),
#: ``cols(x, rows, k)`` (the k columns of ``x`` read as a row-major (rows, k) matrix) and
#: ``embed(x, nx, ny, boundary)`` (the interior ``x`` (row-major nx x ny) inside the constant
#: boundary of a (nx + 2, ny + 2) grid).
NUMPY_VOPS = types.SimpleNamespace(
    sin=np.sin, cos=np.cos, exp=np.exp, sqrt=np.sqrt, log=np.log,
    sum=np.sum, concat=lambda parts: np.concatenate([np.atleast_1d(p) for p in parts]),
    cols=_np_cols, embed=_np_embed,
)


def casadi_vops() -> types.SimpleNamespace:
    """The same namespace as :data:`NUMPY_VOPS` for CasADi ``SX`` (imports CasADi)."""
    ca = _import_casadi()

    def cols(x: Any, rows: int, k: int) -> list[Any]:
        M = ca.reshape(x, k, rows)  # column-major: column r of M is row r of the row-major view
        return [M[j, :].T for j in range(k)]

    def embed(x: Any, nx: int, ny: int, boundary: np.ndarray) -> Any:
        B = np.asarray(boundary, dtype=float)
        inner = ca.reshape(x, ny, nx).T
        mid = ca.horzcat(ca.DM(B[1:-1, :1]), inner, ca.DM(B[1:-1, -1:]))
        return ca.vertcat(ca.DM(B[:1, :]), mid, ca.DM(B[-1:, :]))

    return types.SimpleNamespace(
        sin=ca.sin, cos=ca.cos, exp=ca.exp, sqrt=ca.sqrt, log=ca.log,
        sum=lambda M: ca.sum1(ca.sum2(M)), concat=lambda parts: ca.vertcat(*parts),
        cols=cols, embed=embed,
    )


# ---------------------------------------------------------------------- the problem class
ObjFun = Callable[[Any, Any], Any]

_LOCK = threading.Lock()


class _Compiled:
    """One CasADi function evaluated into a preallocated buffer (its output's nonzeros)."""

    def __init__(self, fun: Any):
        self.fun = fun
        sp = fun.sparsity_out(0)
        self.shape = (sp.size1(), sp.size2())
        self.indptr = np.array(sp.colind(), dtype=np.int64)
        self.indices = np.array(sp.row(), dtype=np.int64)
        self.nnz = int(sp.nnz())
        self._lock = threading.Lock()
        # CasADi reads the inputs from, and writes the output into, these arrays (no copies)
        self._buf, self._eval = fun.buffer()
        out: Any = np.zeros(self.nnz)  # (numpy arrays are buffers; the stubs do not say so)
        self._out = out
        self._args: list[Any] = [np.zeros(fun.nnz_in(i)) for i in range(fun.n_in())]
        for i, a in enumerate(self._args):
            self._buf.set_arg(i, memoryview(a))
        self._buf.set_res(0, memoryview(out))

    def values(self, *args: np.ndarray) -> np.ndarray:
        """The output's nonzeros (column-major), a fresh array."""
        with self._lock:
            for a, v in zip(self._args, args):
                a[:] = v
            self._eval()
            return self._out.copy()

    def csc(self, *args: np.ndarray) -> Any:
        import scipy.sparse as sp

        return sp.csc_matrix((self.values(*args), self.indices, self.indptr), shape=self.shape)

    def pattern(self) -> Any:
        import scipy.sparse as sp

        return sp.csc_matrix((np.ones(self.nnz), self.indices, self.indptr), shape=self.shape)


@dataclass(eq=False)
class LargeProblem(SolverInterfaces):
    """``min f(x)  s.t.  cl <= c(x) <= cu,  lb <= x <= ub`` with sparse exact derivatives.

    Parameters
    ----------
    name : str
        Problem name (``'chain'``, ...).
    size : int
        The mesh parameter (``nh``, or ``nx = ny`` on the PDE problems).
    n : int
        Number of variables.
    x0, lb, ub : ndarray
        Start (the report's) and bounds (``+-inf`` when absent).
    f : callable
        ``f(x, ops)`` vectorised objective (``ops`` is :data:`NUMPY_VOPS` or
        :func:`casadi_vops`).
    c : callable or None
        ``c(x, ops)`` vectorised constraint vector.
    cl, cu : ndarray
        Constraint bounds; equality rows have ``cl == cu``.
    f_ref : float or None
        The report's optimal value at this size (:data:`REFERENCE`), None if it has none.
    ref_digits : int
        Significant digits of ``f_ref``.
    source, notes : str
    """

    name: str
    size: int
    n: int
    x0: np.ndarray
    lb: np.ndarray
    ub: np.ndarray
    f: ObjFun
    c: ObjFun | None
    cl: np.ndarray
    cu: np.ndarray
    f_ref: float | None = None
    ref_digits: int = 0
    source: str = ""
    notes: str = ""
    _cache: dict = field(default_factory=dict, repr=False)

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

    # ------------------------------------------------------------------ sizes and values
    @property
    def m(self) -> int:
        """Number of constraint rows (equalities and inequalities, bounds excluded)."""
        return int(self.cl.size)

    @property
    def m_eq(self) -> int:
        """Number of equality rows (``cl == cu``)."""
        return int(np.count_nonzero(self.cl == self.cu))

    def fun(self, x: Any) -> float:
        """Objective value (NumPy)."""
        return float(self.f(np.asarray(x, dtype=float), NUMPY_VOPS))

    def cons(self, x: Any) -> np.ndarray:
        """Constraint values ``(m,)`` (NumPy)."""
        if self.c is None:
            return np.zeros(0)
        return np.asarray(self.c(np.asarray(x, dtype=float), NUMPY_VOPS), dtype=float).ravel()

    def matches_reference(self, value: float) -> bool:
        """Whether ``value`` agrees with the report's value to the digits the report gives.

        The report's values are truncated, not rounded (IPOPT's optima at tol 1e-10 are, e.g.,
        1.0128366 and -0.048055692 where the report has 1.01283 and -4.80556e-2), so ``value``
        matches when it lies between ``f_ref`` and ``f_ref`` plus one unit of its last digit,
        away from zero (a relative width of 1e-5 to 1e-6 for six digits).
        """
        if self.f_ref is None:
            raise ValueError(f"{self.name} at size {self.size} has no reference value; "
                             f"reference sizes: {sorted(REFERENCE.get(self.name, {}))}")
        ulp = 10.0 ** (math.floor(math.log10(abs(self.f_ref))) - self.ref_digits + 1)
        excess = (value - self.f_ref) * math.copysign(1.0, self.f_ref)
        slack = 1e-12 * abs(self.f_ref)
        return -slack <= excess < ulp + slack

    # ------------------------------------------------------------------ CasADi pieces
    def symbolic(self) -> tuple[Any, Any, Any]:
        """``(x, f, c)`` as CasADi SX (``c`` a column, maybe empty)."""
        ca = _import_casadi()
        ops = casadi_vops()
        x = ca.SX.sym("x", self.n)
        f = ca.SX(self.f(x, ops))
        c = ca.SX(self.c(x, ops)) if self.c is not None else ca.SX(0, 1)
        return x, f, c

    def _functions(self) -> dict[str, Any]:
        funcs = self._cache.get("funcs")
        if funcs is None:
            with _LOCK:
                funcs = self._cache.get("funcs")
                if funcs is None:
                    funcs = self._build()
                    self._cache["funcs"] = funcs
        return funcs

    def _build(self) -> dict[str, Any]:
        ca = _import_casadi()
        x, f, c = self.symbolic()
        v = ca.SX.sym("v", c.shape[0])
        grad = ca.gradient(f, x)
        jac = ca.jacobian(c, x)
        Hf = ca.hessian(f, x)[0]
        Hc = ca.hessian(ca.dot(v, c), x)[0]
        opts: dict[str, Any] = {}
        return {
            "grad": _Compiled(ca.Function("cops_grad", [x], [ca.densify(grad)], opts)),
            "jac": _Compiled(ca.Function("cops_jac", [x], [jac], opts)),
            "hess_f": _Compiled(ca.Function("cops_hess_f", [x], [Hf], opts)),
            "hess_c": _Compiled(ca.Function("cops_hess_c", [x, v], [Hc], opts)),
        }

    def grad(self, x: Any) -> np.ndarray:
        """Exact objective gradient ``(n,)``."""
        return self._functions()["grad"].values(np.asarray(x, dtype=float))

    def jac(self, x: Any) -> Any:
        """Exact constraint Jacobian ``(m, n)``, ``scipy.sparse.csr_matrix``."""
        return self._functions()["jac"].csc(np.asarray(x, dtype=float)).tocsr()

    def hess(self, x: Any) -> Any:
        """Exact objective Hessian ``(n, n)``, ``scipy.sparse.csc_matrix`` (both triangles)."""
        return self._functions()["hess_f"].csc(np.asarray(x, dtype=float))

    def cons_hess(self, x: Any, v: Any) -> Any:
        """``sum_i v_i hess c_i(x)`` ``(n, n)``, ``scipy.sparse.csc_matrix`` (scipy's
        ``NonlinearConstraint.hess(x, v)`` convention)."""
        return self._functions()["hess_c"].csc(np.asarray(x, dtype=float),
                                               np.asarray(v, dtype=float))

    def lagrangian_hess(self, x: Any, v: Any, sigma: float = 1.0) -> Any:
        """``sigma hess f(x) + sum_i v_i hess c_i(x)``, ``scipy.sparse.csc_matrix``."""
        return (sigma * self.hess(x) + self.cons_hess(x, v)).tocsc()

    @property
    def jac_sparsity(self) -> Any:
        """The Jacobian's sparsity pattern (``csr_matrix`` of ones), e.g. for
        ``scipy.optimize.approx_derivative(..., sparsity=...)`` (column grouping)."""
        return self._functions()["jac"].pattern().tocsr()

    @property
    def hess_sparsity(self) -> Any:
        """Sparsity pattern of the Lagrangian's Hessian (``csc_matrix`` of ones)."""
        F = self._functions()
        P = F["hess_f"].pattern() + F["hess_c"].pattern()
        P.data[:] = 1.0
        return P.tocsc()

    def nnz(self) -> dict[str, int]:
        """Nonzeros of the Jacobian and of the Lagrangian's Hessian (both triangles)."""
        return {"jac": int(self._functions()["jac"].nnz), "hess": int(self.hess_sparsity.nnz)}

    # ------------------------------------------------------------------ solver interfaces
    def bounds(self) -> Any:
        """``scipy.optimize.Bounds`` (``lb``, ``ub``)."""
        from scipy.optimize import Bounds

        return Bounds(np.array(self.lb), np.array(self.ub))

    def sqpkit_problem(self, hess: bool = True) -> Any:
        """A ``sqpkit.Problem`` (public API: gradient, sparse Jacobian, exact sparse Hessians
        when ``hess``; without it the SQP's quasi-Newton update is used)."""
        import sqpkit

        cons = [self.nonlinear_constraint(hess=hess)] if self.m else []
        return sqpkit.Problem(self.fun, self.n, jac=self.grad, hess=self.hess if hess else None,
                              bounds=self.bounds(), constraints=cons)

    def casadi_nlp(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """The problem for ``casadi.nlpsol``: ``({'x', 'f', 'g'}, {lbx, ubx, lbg, ubg, x0})``."""
        x, f, c = self.symbolic()
        return {"x": x, "f": f, "g": c}, self.casadi_bounds()


# ---------------------------------------------------------------------- problem builders
def _eq(m: int, value: Any = 0.0) -> tuple[np.ndarray, np.ndarray]:
    v = np.broadcast_to(np.asarray(value, dtype=float), (m,))
    return v.copy(), v.copy()


def _trap(y: Any, dy: Any, h: Any) -> Any:
    """Trapezoidal defects ``y[k+1] - y[k] - h/2 (dy[k] + dy[k+1])`` (vectorised)."""
    return y[1:] - y[:-1] - 0.5 * h * (dy[:-1] + dy[1:])


_JULIA = "MadNLP/COPSBenchmark.jl, ext/COPSBenchmarkJuMP/{}.jl (from the COPS 3.0 AMPL models)"


def chain(nh: int) -> LargeProblem:
    """Hanging chain (COPS 3.0 section 4): the shape of a chain of length L = 4 hung between
    heights a = 1 and b = 3 with least potential energy, as a control problem in t in [0, 1]:
    ``x1' = u``, ``x2' = x1 sqrt(1 + u^2)`` (energy), ``x3' = sqrt(1 + u^2)`` (length),
    trapezoidal rule on nh intervals; minimise ``x2(1)``.  Stage k holds ``(u, x1, x2, x3)``.
    """
    L, a, b, tmin = 4.0, 1.0, 3.0, 0.25
    h = 1.0 / nh
    K = nh + 1

    def split(x: Any, ops: Any) -> list[Any]:
        return ops.cols(x, K, 4)

    def f(x: Any, ops: Any) -> Any:
        return x[4 * nh + 2]  # x2 at the last stage

    def c(x: Any, ops: Any) -> Any:
        u, x1, x2, x3 = split(x, ops)
        s = ops.sqrt(1 + u * u)
        return ops.concat([_trap(x1, u, h), _trap(x2, x1 * s, h), _trap(x3, s, h),
                           x1[0:1], x1[nh:K], x2[0:1], x3[0:1], x3[nh:K]])

    t = np.arange(K) * h
    u0 = 4 * abs(b - a) * (t - tmin)
    x10 = 4 * abs(b - a) * t * (0.5 * t - tmin) + a
    x0 = np.column_stack([u0, x10, x10 * u0, L * t]).ravel()
    cl = np.concatenate([np.zeros(3 * nh), [a, b, 0.0, 0.0, L]])
    return LargeProblem("chain", nh, 4 * K, x0, np.full(4 * K, -INF), np.full(4 * K, INF), f,
                        c, cl, cl.copy(), source=_JULIA.format("chain"),
                        notes="Start as in COPSBenchmark.jl (at t_k = k/nh, k = 0..nh) except "
                              "the length state, started on the straight line x3 = L t (from "
                              "their start x3 = u IPOPT does not converge at nh = 800).")


def steering(nh: int) -> LargeProblem:
    """Particle steering (COPS 3.0 section 9): steer a particle under thrust a = 100 along
    angle u to height 5 with velocity (45, 0) in least time; trapezoidal rule on nh intervals.
    Stage k holds ``(u, x1, x2, x3, x4)``; the final time ``tf`` is the last variable."""
    acc = 100.0
    K = nh + 1
    n = 5 * K + 1

    def f(x: Any, ops: Any) -> Any:
        return x[n - 1]

    def c(x: Any, ops: Any) -> Any:
        u, x1, x2, x3, x4 = ops.cols(x[:5 * K], K, 5)
        h = x[n - 1] / nh
        return ops.concat([_trap(x1, x3, h), _trap(x2, x4, h), _trap(x3, acc * ops.cos(u), h),
                           _trap(x4, acc * ops.sin(u), h),
                           x1[0:1], x2[0:1], x3[0:1], x4[0:1], x2[nh:K], x3[nh:K], x4[nh:K]])

    t = np.arange(K) / nh
    z = np.zeros(K)
    x0 = np.concatenate([np.column_stack([z, z, 5 * t, 45 * t, z]).ravel(), [1.0]])
    lb = np.concatenate([np.tile([-np.pi / 2, -INF, -INF, -INF, -INF], K), [0.0]])
    ub = np.concatenate([np.tile([np.pi / 2, INF, INF, INF, INF], K), [INF]])
    cl = np.concatenate([np.zeros(4 * nh + 4), [5.0, 45.0, 0.0]])
    return LargeProblem("steering", nh, n, x0, lb, ub, f, c, cl, cl.copy(),
                        source=_JULIA.format("steering"))


def rocket(nh: int) -> LargeProblem:
    """Goddard rocket (COPS 3.0 section 10): maximise the final altitude of a vertically
    launched rocket under drag and inverse-square gravity, thrust 0 <= T <= 3.5, final mass
    0.6; trapezoidal rule on nh intervals of free length ``step``.  Written as minimising
    ``-h(tf)`` (the reference is negated accordingly).  Stage k holds ``(h, v, m, T)``."""
    h0, v0, m0, g0 = 1.0, 0.0, 1.0, 1.0
    hc, vc, mc, Tc = 500.0, 620.0, 0.6, 3.5
    cc = 0.5 * math.sqrt(g0 * h0)
    mf = mc * m0
    Dc = 0.5 * vc * m0 / g0
    Tmax = Tc * m0 * g0
    K = nh + 1
    n = 4 * K + 1

    def f(x: Any, ops: Any) -> Any:
        return -x[4 * nh]

    def c(x: Any, ops: Any) -> Any:
        hh, v, m, T = ops.cols(x[:4 * K], K, 4)
        step = x[n - 1]
        D = Dc * v * v * ops.exp(-hc * (hh - h0)) / h0
        g = g0 * (h0 / hh) ** 2
        dv = (T - D - m * g) / m
        dm = -T / cc
        return ops.concat([_trap(hh, v, step), _trap(v, dv, step), _trap(m, dm, step),
                           hh[0:1], v[0:1], m[0:1], m[nh:K]])

    t = np.arange(K) / nh
    x0 = np.concatenate([np.column_stack([np.ones(K), t * (1 - t), (mf - m0) * t + m0,
                                          np.full(K, Tmax / 2)]).ravel(), [1.0 / nh]])
    lb = np.concatenate([np.tile([1.0, 0.0, mf, 0.0], K), [0.0]])
    ub = np.concatenate([np.tile([INF, INF, m0, Tmax], K), [INF]])
    cl = np.concatenate([np.zeros(3 * nh), [h0, v0, m0, mf]])
    return LargeProblem("rocket", nh, n, x0, lb, ub, f, c, cl, cl.copy(),
                        source=_JULIA.format("rocket"))


def robot(nh: int) -> LargeProblem:
    """Robot arm (COPS 3.0 section 8): move a rotating arm of length L = 5 between two
    positions in least time with bounded controls; trapezoidal rule on nh intervals.  Stage k
    holds ``(rho, theta, phi, rho', theta', phi', u_rho, u_theta, u_phi)``; ``tf`` is last."""
    L = 5.0
    K = nh + 1
    n = 9 * K + 1

    def f(x: Any, ops: Any) -> Any:
        return x[n - 1]

    def c(x: Any, ops: Any) -> Any:
        rho, the, phi, rd, td, pd, ur, ut, up = ops.cols(x[:9 * K], K, 9)
        step = x[n - 1] / nh
        inertia = ((L - rho) ** 3 + rho ** 3) / 3.0
        s = ops.sin(phi)
        I_the = inertia * s * s
        return ops.concat([
            _trap(rho, rd, step), _trap(phi, pd, step), _trap(the, td, step),
            _trap(rd, ur / L, step), _trap(td, ut / I_the, step), _trap(pd, up / inertia, step),
            rho[0:1], the[0:1], phi[0:1], rho[nh:K], the[nh:K], phi[nh:K],
            rd[0:1], td[0:1], pd[0:1], rd[nh:K], td[nh:K], pd[nh:K]])

    t = np.arange(K) / nh
    z = np.zeros(K)
    stage = np.column_stack([np.full(K, 4.5), 2 * np.pi / 3 * t ** 2, np.full(K, np.pi / 4), z,
                             4 * np.pi / 3 * t, z, z, z, z])
    x0 = np.concatenate([stage.ravel(), [1.0]])
    lb = np.concatenate([np.tile([0, -np.pi, 0, -INF, -INF, -INF, -1, -1, -1], K), [0.0]])
    ub = np.concatenate([np.tile([L, np.pi, np.pi, INF, INF, INF, 1, 1, 1], K), [INF]])
    cl = np.concatenate([np.zeros(6 * nh),
                         [4.5, 0, np.pi / 4, 4.5, 2 * np.pi / 3, np.pi / 4, 0, 0, 0, 0, 0, 0]])
    return LargeProblem("robot", nh, n, x0, lb, ub, f, c, cl, cl.copy(),
                        source=_JULIA.format("robot"),
                        notes="Start as in COPSBenchmark.jl but at t_k = k/nh, k = 0..nh.")


def glider(nh: int) -> LargeProblem:
    """Hang glider (COPS 3.0 section 11): the lift coefficient 0 <= cL <= 1.4 that carries a
    hang glider farthest through a thermal updraft, from (0, 1000) to height 900 with given
    velocities; trapezoidal rule on nh intervals of free final time.  Written as minimising
    ``-x(tf)`` (the reference is in that sign).  Stage k holds ``(x, y, vx, vy, cL)``;
    ``tf`` is last."""
    x0_, y0_, yf_, vx0_, vy0_ = 0.0, 1000.0, 900.0, 13.23, -1.288
    uc, r0, mass, g = 2.5, 100.0, 100.0, 9.81
    cd0, cd1, S, rho, cLmax = 0.034, 0.069662, 14.0, 1.13, 1.4
    K = nh + 1
    n = 5 * K + 1

    def f(x: Any, ops: Any) -> Any:
        return -x[5 * nh]

    def c(x: Any, ops: Any) -> Any:
        px, py, vx, vy, cL = ops.cols(x[:5 * K], K, 5)
        step = x[n - 1] / nh
        r = (px / r0 - 2.5) ** 2
        u = uc * (1 - r) * ops.exp(-r)
        w = vy - u
        v = ops.sqrt(vx * vx + w * w)
        D = 0.5 * (cd0 + cd1 * cL * cL) * rho * S * v * v
        L = 0.5 * cL * rho * S * v * v
        ax = (-L * (w / v) - D * (vx / v)) / mass
        ay = (L * (vx / v) - D * (w / v)) / mass - g
        return ops.concat([_trap(px, vx, step), _trap(py, vy, step), _trap(vx, ax, step),
                           _trap(vy, ay, step), px[0:1], py[0:1], py[nh:K], vx[0:1],
                           vx[nh:K], vy[0:1], vy[nh:K]])

    t = np.arange(K) / nh
    stage = np.column_stack([x0_ + vx0_ * t, y0_ + t * (yf_ - y0_), np.full(K, vx0_),
                             np.full(K, vy0_), np.full(K, cLmax / 2)])
    x0 = np.concatenate([stage.ravel(), [1.0]])
    lb = np.concatenate([np.tile([0.0, -INF, 0.0, -INF, 0.0], K), [0.0]])
    ub = np.concatenate([np.tile([INF, INF, INF, INF, cLmax], K), [INF]])
    cl = np.concatenate([np.zeros(4 * nh), [x0_, y0_, yf_, vx0_, vx0_, vy0_, vy0_]])
    return LargeProblem("glider", nh, n, x0, lb, ub, f, c, cl, cl.copy(),
                        source=_JULIA.format("glider"),
                        notes="Start as in COPSBenchmark.jl (t_f = 1, far from the optimum "
                              "near 100).")


_RHO = np.array([0.11270166537926, 0.5, 0.88729833462074])  # Gauss-Legendre points on [0, 1]


def catmix(nh: int) -> LargeProblem:
    """Catalyst mixing (COPS 3.0 section 14): the mixing policy u(t) in [0, 1] of two catalysts
    that maximises the yield of a reaction A -> B -> C; collocation at the 3 Gauss points on nh
    elements (monomial basis, as in the report).  Element i holds
    ``(u[3], v[2], w[3, 2], pp[3, 2], Dpp[3, 2])`` (23 variables); ``ppf[2]`` is last."""
    nc, ne, tf = 3, 2, 1.0
    h = tf / nh
    S = 23
    n = S * nh + 2
    fact = np.array([math.factorial(j) for j in range(nc + 1)], dtype=float)
    # pp = v + h sum_j w_j rho_k^j / j!;  Dpp = sum_j w_j rho_k^(j-1) / (j-1)!
    Apos = np.array([[rk ** j / fact[j] for j in range(1, nc + 1)] for rk in _RHO])
    Ader = np.array([[rk ** (j - 1) / fact[j - 1] for j in range(1, nc + 1)] for rk in _RHO])
    wend = 1.0 / fact[1:]

    def parts(x: Any, ops: Any) -> dict[str, Any]:
        C = ops.cols(x[:S * nh], nh, S)
        return {"u": C[0:3], "v": C[3:5], "w": [C[5:8], C[8:11]],  # w[s][j]
                "pp": [C[11:14], C[14:17]], "Dpp": [C[17:20], C[20:23]]}  # [s][k]

    def f(x: Any, ops: Any) -> Any:
        return -1.0 + x[n - 2] + x[n - 1]

    def c(x: Any, ops: Any) -> Any:
        P = parts(x, ops)
        u, v, w, pp, Dpp = P["u"], P["v"], P["w"], P["pp"], P["Dpp"]
        rows = []
        for s in range(ne):
            for k in range(nc):
                rows.append(pp[s][k] - v[s] - h * sum(Apos[k, j] * w[s][j] for j in range(nc)))
        for s in range(ne):
            for k in range(nc):
                rows.append(Dpp[s][k] - sum(Ader[k, j] * w[s][j] for j in range(nc)))
        for s in range(ne):
            end = v[s] + h * sum(wend[j] * w[s][j] for j in range(nc))  # (nh,)
            rows.append(x[n - 2 + s:n - 1 + s] - end[nh - 1:nh])  # ppf
            rows.append(end[:nh - 1] - v[s][1:])  # continuity
        for k in range(nc):
            p1, p2 = pp[0][k], pp[1][k]
            rows.append(Dpp[0][k] - u[k] * (10.0 * p2 - p1))
            rows.append(Dpp[1][k] - (u[k] * (p1 - 10.0 * p2) - (1 - u[k]) * p2))
        rows += [v[0][0:1], v[1][0:1]]
        return ops.concat(rows)

    start = np.zeros((nh, S))
    start[:, 3] = 1.0  # v[:, 0] = mod(1, 2) = 1, v[:, 1] = mod(2, 2) = 0
    start[:, 11:14] = 1.0  # pp[:, :, 0] = 1
    x0 = np.concatenate([start.ravel(), [1.0, 0.0]])
    lb = np.full(n, -INF)
    ub = np.full(n, INF)
    lbm = lb[:S * nh].reshape(nh, S)
    ubm = ub[:S * nh].reshape(nh, S)
    lbm[:, :3], ubm[:, :3] = 0.0, 1.0
    m = 12 * nh + 2 * nh + 6 * nh + 2
    cl = np.zeros(m)
    cl[-2:] = [1.0, 0.0]
    return LargeProblem("catmix", nh, n, x0, lb, ub, f, c, cl, cl.copy(),
                        source=_JULIA.format("catmix"),
                        notes="alpha = 0 (no smoothing term), as in the report.")


def _grid_sums(G: Any) -> dict[str, Any]:
    """Forward/backward differences of a (nx + 2, ny + 2) grid on the lower and upper
    triangles of each cell, and the cell corners they use."""
    return {"dxl": G[1:, :-1] - G[:-1, :-1], "dyl": G[:-1, 1:] - G[:-1, :-1],
            "dxu": G[1:, 1:] - G[:-1, 1:], "dyu": G[1:, 1:] - G[1:, :-1]}


def torsion(nx: int) -> LargeProblem:
    """Elastic-plastic torsion (COPS 3.0 section 15) on the unit square, c = 5, piecewise
    linear elements on a uniform triangulation with nx = ny interior nodes per side:
    ``min  area ((quad_lower + quad_upper)/2 - c (lin_lower + lin_upper)/3)``
    s.t. ``|v| <= dist(node, boundary)`` (the boundary nodes are zero and eliminated)."""
    ny = nx
    cval = 5.0
    hx, hy = 1.0 / (nx + 1), 1.0 / (ny + 1)
    area = 0.5 * hx * hy
    i = np.arange(nx + 2)
    j = np.arange(ny + 2)
    D = np.minimum(np.minimum(i, nx - i + 1)[:, None] * hx, np.minimum(j, ny - j + 1)[None, :] * hy)
    zero = np.zeros((nx + 2, ny + 2))

    def f(x: Any, ops: Any) -> Any:
        G = ops.embed(x, nx, ny, zero)
        d = _grid_sums(G)
        quad = ops.sum((d["dxl"] / hx) ** 2 + (d["dyl"] / hy) ** 2
                       + (d["dxu"] / hx) ** 2 + (d["dyu"] / hy) ** 2)
        lin = ops.sum(G[1:, :-1] + G[:-1, :-1] + G[:-1, 1:] + G[1:, 1:] + G[:-1, 1:] + G[1:, :-1])
        return area * (quad / 2.0 - cval * lin / 3.0)

    Di = D[1:-1, 1:-1].ravel()
    return LargeProblem("torsion", nx, nx * ny, Di.copy(), -Di, Di.copy(), f, None, np.zeros(0),
                        np.zeros(0), source=_JULIA.format("torsion"),
                        notes="Bound-constrained convex quadratic; x0 = the upper bound.")


def bearing(nx: int) -> LargeProblem:
    """Journal bearing (COPS 3.0 section 16): pressure v >= 0 in a lubricated bearing on
    (0, 2 pi) x (0, 2 b), b = 10, eccentricity e = 0.1, piecewise linear elements with nx = ny
    interior nodes per side; the boundary nodes are zero and eliminated."""
    ny = nx
    b, e = 10.0, 0.1
    hx, hy = 2 * np.pi / (nx + 1), 2 * b / (ny + 1)
    xi = np.arange(nx + 2) * hx
    wq = (1.0 + e * np.cos(xi)) ** 3
    # the quadrature weights of the report's model (its upper-triangle weight is
    # 2 wq[i] + 2 wq[i-1]: with the symmetric wq[i] + 2 wq[i-1] the optimum at nx = 50 is
    # -0.18049, not the report's -0.15482, which the report's weight reproduces)
    wl = (wq[:-1] + 2 * wq[1:])[:, None]  # lower triangles: cells i = 0..nx
    wu = (2 * wq[1:] + 2 * wq[:-1])[:, None]  # upper triangles: cells i = 1..nx+1
    lin = np.broadcast_to((e * np.sin(xi))[1:-1, None], (nx, ny)).ravel()
    zero = np.zeros((nx + 2, ny + 2))

    def f(x: Any, ops: Any) -> Any:
        G = ops.embed(x, nx, ny, zero)
        d = _grid_sums(G)
        ql = wl * ((d["dxl"] / hx) ** 2 + (d["dyl"] / hy) ** 2)
        qu = wu * ((d["dxu"] / hx) ** 2 + (d["dyu"] / hy) ** 2)
        return 0.5 * (hx * hy / 6.0) * ops.sum(ql + qu) - hx * hy * ops.sum(lin * x)

    x0 = np.broadcast_to(np.maximum(np.sin(xi), 0.0)[1:-1, None], (nx, ny)).ravel().copy()
    n = nx * ny
    return LargeProblem("bearing", nx, n, x0, np.zeros(n), np.full(n, INF), f, None, np.zeros(0),
                        np.zeros(0), source=_JULIA.format("bearing"),
                        notes="Bound-constrained convex quadratic.")


def minsurf(nx: int) -> LargeProblem:
    """Minimal surface with obstacle (COPS 3.0 section 17) on the unit square: least area
    with ``v = 1 - (2 x - 1)^2`` on the edges y = 0, 1, zero on x = 0, 1, ``v >= 0``, and
    ``v >= 1`` over the obstacle [0.25, 0.75]^2 (node index range as in the report); nx = ny
    interior nodes per side, boundary eliminated."""
    ny = nx
    hx, hy = 1.0 / (nx + 1), 1.0 / (ny + 1)
    area = 0.5 * hx * hy
    xm = np.arange(nx + 2) * hx
    B = np.zeros((nx + 2, ny + 2))
    B[:, 0] = B[:, -1] = 1 - (2 * xm - 1) ** 2

    def f(x: Any, ops: Any) -> Any:
        G = ops.embed(x, nx, ny, B)
        d = _grid_sums(G)
        return area * ops.sum(ops.sqrt(1 + (d["dxl"] / hx) ** 2 + (d["dyl"] / hy) ** 2)
                              + ops.sqrt(1 + (d["dxu"] / hx) ** 2 + (d["dyu"] / hy) ** 2))

    lb = np.zeros((nx + 2, ny + 2))
    i0, i1 = int(math.floor(0.25 / hx)), int(math.ceil(0.75 / hx))
    j0, j1 = int(math.floor(0.25 / hy)), int(math.ceil(0.75 / hy))
    lb[i0:i1 + 1, j0:j1 + 1] = 1.0
    x0 = np.broadcast_to((1 - (2 * xm - 1) ** 2)[1:-1, None], (nx, ny)).ravel().copy()
    n = nx * ny
    return LargeProblem("minsurf", nx, n, x0, lb[1:-1, 1:-1].ravel(), np.full(n, INF), f, None,
                        np.zeros(0), np.zeros(0), source=_JULIA.format("minsurf"),
                        notes="x0 violates the obstacle bound (as in the report); solvers "
                              "project it.")


#: Builders by name.
PROBLEMS: dict[str, Callable[[int], LargeProblem]] = {
    "chain": chain, "robot": robot, "steering": steering, "rocket": rocket, "glider": glider,
    "catmix": catmix,
    "torsion": torsion, "bearing": bearing, "minsurf": minsurf,
}

#: The report's optimal values ``{name: {size: (value, significant digits)}}`` (see the module
#: docstring for where they are quoted from).  rocket and glider are negated (this module
#: minimises).
REFERENCE: dict[str, dict[int, tuple[float, int]]] = {
    "chain": {200: (5.06891, 6)},  # quoted as n = 800 variables, i.e. nh = 200
    "robot": {200: (9.14138, 6)},
    "steering": {200: (5.54577e-1, 6)},
    "rocket": {400: (-1.01283, 6)},
    "glider": {100: (-1.25505e3, 6)},
    "catmix": {100: (-4.80556e-2, 6)},
    "torsion": {50: (-4.18087e-1, 6)},
    "bearing": {50: (-1.5482e-1, 5)},
    "minsurf": {50: (2.51488, 6)},
}


def names() -> list[str]:
    """Names of the problems, in the report's order."""
    return list(PROBLEMS)


def build(name: str, size: int) -> LargeProblem:
    """The problem ``name`` at mesh size ``size`` (``nh``, or ``nx = ny``)."""
    try:
        builder = PROBLEMS[name]
    except KeyError:
        raise KeyError(f"no COPS problem {name!r}; choose from {names()}") from None
    if isinstance(size, bool) or not isinstance(size, (int, np.integer)) or size < 2:
        raise ValueError(f"size must be an integer >= 2 (mesh intervals or nodes per side); "
                         f"got {size!r}")
    p = builder(int(size))
    ref = REFERENCE.get(name, {}).get(int(size))
    if ref is not None:
        p.f_ref, p.ref_digits = ref
    return p
