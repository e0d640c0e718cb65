"""Counted, cached evaluation of the objective, the constraints and their derivatives.

Derivatives are a user callable, ``True`` (objective only: ``fun`` returns ``(f, g)``), or
finite differences: ``'2-point'`` (forward, the paper's eq. 25) or ``'3-point'`` (central).
Every finite-difference point stays inside the bounds: a step that would leave the box is taken
the other way (one-sided three-point formula for '3-point'), as user functions may be undefined
outside it.
"""

from __future__ import annotations

import time
from typing import Any, Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import LinearOperator

from .exceptions import ProblemDefinitionError, UserFunctionError
from .problem import Problem

__all__ = ["Evaluator", "fd_jacobian"]

EPS = np.finfo(float).eps
#: Relative steps: sqrt(eps) for forward and eps**(1/3) for central differences, the choices that
#: balance truncation and rounding error (Nocedal & Wright 2006, eqs. 8.6 and 8.9).
REL_STEP = {"2-point": EPS**0.5, "3-point": EPS ** (1.0 / 3.0)}


def fd_jacobian(
    fun: Callable[[np.ndarray], np.ndarray],
    x: np.ndarray,
    f0: np.ndarray,
    method: str,
    lb: np.ndarray,
    ub: np.ndarray,
    rel_step: float | None = None,
) -> np.ndarray:
    """Finite-difference Jacobian of a vector function, evaluated only inside ``[lb, ub]``.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> ndarray (m,)``.
    x : ndarray, shape (n,)
        Point, inside the bounds.
    f0 : ndarray, shape (m,)
        ``fun(x)``, already known.
    method : {'2-point', '3-point'}
    lb, ub : ndarray, shape (n,)
        Bounds that every evaluation point respects.
    rel_step : float, optional
        Relative step; defaults to :data:`REL_STEP`.

    Returns
    -------
    ndarray, shape (m, n)
    """
    n = x.size
    J = np.empty((f0.size, n))
    rel = REL_STEP[method] if rel_step is None else rel_step
    xt = x.copy()
    for j in range(n):
        h = rel * max(1.0, abs(x[j]))
        room_up = ub[j] - x[j]
        room_dn = x[j] - lb[j]
        if method == "3-point" and room_up >= h and room_dn >= h:
            xt[j] = x[j] + h
            fp = fun(xt)
            xt[j] = x[j] - h
            fm = fun(xt)
            J[:, j] = (fp - fm) / (2.0 * h)
        elif method == "3-point" and max(room_up, room_dn) >= 2.0 * h:
            s = h if room_up >= 2.0 * h else -h  # one-sided three-point formula
            xt[j] = x[j] + s
            f1 = fun(xt)
            xt[j] = x[j] + 2.0 * s
            f2 = fun(xt)
            J[:, j] = (-3.0 * f0 + 4.0 * f1 - f2) / (2.0 * s)
        else:
            if room_up >= h:
                s = h
            elif room_dn >= h:
                s = -h
            else:  # box narrower than the step: use the larger room
                s = room_up if room_up >= room_dn else -room_dn
                if s == 0.0:
                    J[:, j] = 0.0
                    continue
            xt[j] = x[j] + s
            J[:, j] = (fun(xt) - f0) / s
        xt[j] = x[j]
    return J


def _any_huge(arrays: tuple[np.ndarray, ...], big: float) -> bool:
    """Whether an entry of ``arrays`` is finite with magnitude ``>= big`` (one pass over all:
    the common answer is no)."""
    a = np.abs(np.concatenate(arrays))
    return bool(np.maximum.reduce(np.where(a < np.inf, a, 0.0), initial=0.0) >= big)


def _infinite(b: np.ndarray, big: float) -> np.ndarray:
    """``b`` with entries of magnitude ``>= big`` made infinite (same sign); ``b`` itself when
    there are none."""
    if b.size == 0:
        return b
    a = np.abs(b)
    if np.maximum.reduce(a) < big:  # (the common case: no huge and no infinite bound)
        return b
    huge = (a >= big) & (a < np.inf)
    if not np.logical_or.reduce(huge):
        return b
    return np.where(huge, np.copysign(np.inf, b), b)


def _shown(v: Any) -> str:
    r = repr(v)
    return r if len(r) <= 80 else r[:77] + "..."


def _bad_return(which: str, v: Any, expected: str) -> ProblemDefinitionError:
    return ProblemDefinitionError(
        f"{which} returned {type(v).__name__} {_shown(v)}; {expected}.")


def _real_array(v: Any, which: str, expected: str) -> np.ndarray:
    """``v`` as a float array; None, complex, boolean and non-numeric returns raise, naming the
    function and what it returned (the slow path: the common float64 arrays never get here)."""
    if v is None:
        raise _bad_return(which, v, expected)
    if sp.issparse(v):
        v = v.toarray()
    elif isinstance(v, LinearOperator):
        v = v.matmat(np.eye(v.shape[1]))
    try:
        a = np.asarray(v)
    except (TypeError, ValueError):  # ragged nested sequences
        raise _bad_return(which, v, expected) from None
    kind = a.dtype.kind
    if kind not in "iuf":
        what = {"c": "complex values", "b": "booleans"}.get(kind, "non-numeric values")
        raise _bad_return(which, v, f"{expected} (got {what})")
    return a.astype(float, copy=False)


#: the evaluation timer (looked up once)
_clock = time.perf_counter


def _key(x: np.ndarray) -> bytes:
    """Cache key of a point: its bytes. Every point the solver passes is a float64 array of
    shape (n,), so equal bytes mean an equal point (-0.0 and 0.0 differ: a re-evaluation, never
    a wrong value); comparing bytes is far cheaper than ``np.array_equal`` at SQP's sizes."""
    return x.tobytes()


def _scalar(f: Any, which: str) -> float:
    """A user function's scalar return as a float (numpy scalars and 1-element arrays too)."""
    if isinstance(f, float):  # also numpy's float64
        return float(f)
    if isinstance(f, (int, np.integer)) and not isinstance(f, (bool, np.bool_)):
        return float(f)
    a = _real_array(f, which, "it must return a real number")
    if a.size != 1:
        raise ProblemDefinitionError(
            f"{which} must return a scalar; it returned an array of shape {a.shape}.")
    return float(a.reshape(()))


class Evaluator:
    """Evaluates a :class:`Problem` with counting, caching at the last point, and shape checks.

    The constraint blocks are stacked into ``c(x)`` with bounds ``cl <= c(x) <= cu``; sizes are
    probed at ``x0`` (that evaluation is counted and cached). Cache keys are the arrays passed
    in, by value; the returned arrays must not be modified in place.
    """

    def __init__(self, problem: Problem, x0: np.ndarray, rel_step: float | None = None,
                 infinite_bound: float = np.inf, sparse: bool = False):
        self.problem = problem
        #: the sparse path: Jacobians (CSR) and Hessians (CSC) kept sparse, never densified
        self.sparse = sparse
        self._user_sparse: bool | None = None  # (see user_sparse: found when first asked)
        self._groups: dict[int, tuple[sp.csc_matrix, np.ndarray]] = {}
        self.n = problem.n
        self.lb, self.ub = problem.lb, problem.ub  # (made infinite below where huge)
        self.rel_step = rel_step
        self.nfev = self.njev = self.nhev = self.ncev = self.ncjev = 0
        self.time = 0.0
        self._fx: bytes | None = None  # cache keys (see _key)
        self._f = 0.0
        self._g: np.ndarray | None = None
        self._gx: bytes | None = None
        self._cx: bytes | None = None
        self._c: np.ndarray = np.zeros(0)
        self._Jx: bytes | None = None
        self._J: np.ndarray = np.zeros((0, self.n))
        self._J_empty: sp.csr_matrix | None = None
        # probe the blocks' sizes at x0
        sizes: list[int] = []
        los: list[np.ndarray] = []
        ups: list[np.ndarray] = []
        vals = []
        for b in problem.blocks:
            v = self._call_block(b, x0)
            sizes.append(v.size)
            vals.append(v)
            for bound, name, store in ((b.lo, "lb", los), (b.up, "ub", ups)):
                arr = np.asarray(bound, dtype=float)
                try:
                    store.append(np.full(v.size, float(arr)) if arr.ndim == 0 else
                                 np.broadcast_to(arr, (v.size,)).astype(float))
                except ValueError:
                    raise ProblemDefinitionError(
                        f"{b.name}: {name} has shape {arr.shape} but the constraint returns "
                        f"{v.size} values; give a scalar or an array of length {v.size}."
                    ) from None
        self.sizes = sizes
        self.slices = []
        start = 0
        for s in sizes:
            self.slices.append(slice(start, start + s))
            start += s
        self.m = start
        self.cl = np.concatenate(los) if los else np.zeros(0)
        self.cu = np.concatenate(ups) if ups else np.zeros(0)
        bounds = (self.lb, self.ub, self.cl, self.cu)
        if infinite_bound < np.inf and _any_huge(bounds, infinite_bound):
            self.lb, self.ub, self.cl, self.cu = (_infinite(b, infinite_bound) for b in bounds)
        # lb > ub, NaN (the comparison fails), or a bound at the wrong infinity
        bad = ~(self.cl <= self.cu) | (self.cl == np.inf) | (self.cu == -np.inf)
        if np.logical_or.reduce(bad):
            i = int(np.flatnonzero(bad)[0])
            raise ProblemDefinitionError(
                f"constraint bounds: lb={self.cl[i]}, ub={self.cu[i]} at stacked row {i} "
                "(lb > ub, NaN, or a bound at the wrong infinity); fix the block's lb/ub."
            )
        self.x0 = x0
        self._cx = _key(x0)
        self._c = np.concatenate(vals) if vals else np.zeros(0)
        self.ncev += 1

    @property
    def user_sparse(self) -> bool:
        """Whether a user function handed back a scipy.sparse matrix, or a block has a
        pattern."""
        if self._user_sparse is None:
            self._user_sparse = any(sp.issparse(b.linear) or b.sparsity is not None
                                    for b in self.problem.blocks)
        return self._user_sparse

    @user_sparse.setter
    def user_sparse(self, value: bool) -> None:
        self._user_sparse = value

    # -- raw calls with error wrapping ------------------------------------------------------
    def call_user(self, which: str, fn: Callable[..., Any], x: np.ndarray, *args: Any) -> Any:
        """``fn(copy of x, *args)``, timed, an exception re-raised as UserFunctionError."""
        return self._user(which, fn, x, *args)

    def _user(self, which: str, fn: Callable[..., Any], x: np.ndarray, *args: Any) -> Any:
        t0 = _clock()
        try:
            return fn(x.copy(), *args)
        except (KeyboardInterrupt, SystemExit, StopIteration):
            raise
        except Exception as err:  # noqa: BLE001 - re-raised with context
            raise UserFunctionError(which, x, err) from err
        finally:
            self.time += _clock() - t0

    def _call_block(self, b: Any, x: np.ndarray) -> np.ndarray:
        out = self._user(f"{b.name}.fun", b.fun, x, *b.args)
        if type(out) is np.ndarray and out.dtype == np.float64 and out.ndim == 1:
            return out  # the common case
        v = np.atleast_1d(_real_array(out, f"{b.name}.fun", "it must return a real 1-D array "
                                      "(or a number)"))
        if v.ndim != 1:
            raise ProblemDefinitionError(
                f"{b.name}.fun returned an array of shape {v.shape}; it must return a 1-D array."
            )
        return v

    # -- objective ---------------------------------------------------------------------------
    def _eval_fun(self, x: np.ndarray, key: bytes) -> None:
        p = self.problem
        out = self._user("fun", p.fun, x, *p.args)
        self.nfev += 1
        if p.jac is True:
            try:
                f, g = out
            except (TypeError, ValueError):
                raise _bad_return("fun", out, "jac=True means fun returns a pair (f, grad)"
                                  ) from None
            self._g = self._check_grad(g, "fun (gradient part)")
            self._gx = key
            self.njev += 1
        else:
            f = out
        self._f = float(f) if isinstance(f, float) else _scalar(f, "fun")  # (np.float64 too)
        self._fx = key

    def _check_grad(self, g: Any, which: str) -> np.ndarray:
        if type(g) is np.ndarray and g.shape == (self.n,) and g.dtype == np.float64:
            return g.copy()  # user functions may hand out a buffer they reuse
        g = _real_array(g, which, f"the gradient must be a real array of shape ({self.n},)")
        g = g.reshape(-1).copy() if g.size == self.n else g
        if g.shape != (self.n,):
            raise ProblemDefinitionError(
                f"{which} returned shape {np.shape(g)}; the gradient must have shape ({self.n},)."
            )
        return g

    def f(self, x: np.ndarray) -> float:
        """Objective value (cached at the last point)."""
        key = _key(x)
        if key != self._fx:
            self._eval_fun(x, key)
        return self._f

    def grad(self, x: np.ndarray) -> np.ndarray:
        """Objective gradient, shape (n,)."""
        key = _key(x)
        if key == self._gx:
            return self._g  # type: ignore[return-value]
        p = self.problem
        if p.jac is True:
            self._eval_fun(x, key)
        elif callable(p.jac):
            self._g = self._check_grad(self._user("jac", p.jac, x, *p.args), "jac")
            self.njev += 1
        else:
            f0 = self.f(x)

            def fvec(z: np.ndarray) -> np.ndarray:
                self.nfev += 1
                return np.array([_scalar(self._user("fun", p.fun, z, *p.args), "fun")])

            self._g = fd_jacobian(fvec, x, np.array([f0]), p.jac, self.lb, self.ub,
                                  self.rel_step)[0]
        self._gx = key
        return self._g  # type: ignore[return-value]

    def values(self, x: np.ndarray) -> tuple[float, np.ndarray, np.ndarray, Any]:
        """``(f(x), grad(x), cons(x), cjac(x))``, evaluated in that order, the cache key of
        ``x`` made once (each value is the one of its own method)."""
        key = _key(x)
        if key != self._fx:
            self._eval_fun(x, key)
        f = self._f
        g = self._g if key == self._gx else self.grad(x)
        c = self._c if key == self._cx else self.cons(x)
        J = self._J if key == self._Jx else self.cjac(x)
        return f, g, c, J  # type: ignore[return-value]  # (g: set by grad)

    # -- constraints -------------------------------------------------------------------------
    def cons(self, x: np.ndarray) -> np.ndarray:
        """Stacked constraint values, shape (m,)."""
        key = _key(x)
        if key == self._cx:
            return self._c
        if self.m:
            vals = [self._call_block(b, x) for b in self.problem.blocks]
            for v, s, b in zip(vals, self.sizes, self.problem.blocks):
                if v.size != s:
                    raise ProblemDefinitionError(
                        f"{b.name}.fun returned {v.size} values here but {s} at x0; the number "
                        "of constraints must not change."
                    )
            # (a copy: user functions may hand out a buffer they reuse)
            self._c = vals[0].copy() if len(vals) == 1 else np.concatenate(vals)
        self.ncev += 1
        self._cx = key
        return self._c

    def use_sparse(self, sparse: bool) -> None:
        """Switch between the dense and the sparse path (forgets the cached Jacobian)."""
        if sparse != self.sparse:
            self.sparse = sparse
            self._Jx = None

    def cjac(self, x: np.ndarray) -> Any:
        """Stacked constraint Jacobian, shape (m, n): a dense array, or CSR on the sparse path."""
        key = _key(x)
        if key == self._Jx:
            return self._J
        if self.sparse:
            self._J = self._cjac_sparse(x)
            self._Jx = key
            return self._J
        J = np.empty((self.m, self.n))
        c = None  # (the values at x, for finite differences)
        for b, sl, s in zip(self.problem.blocks, self.slices, self.sizes):
            if b.linear is not None:
                J[sl] = b.linear.toarray() if sp.issparse(b.linear) else b.linear
            elif callable(b.jac):
                Jb = self._user(f"{b.name}.jac", b.jac, x, *b.args)
                if type(Jb) is not np.ndarray or Jb.dtype != np.float64:
                    if sp.issparse(Jb):
                        self.user_sparse = True
                    Jb = _real_array(Jb, f"{b.name}.jac",
                                     f"it must return a real ({s}, {self.n}) matrix")
                if Jb.shape != (s, self.n):
                    # only the unambiguous flat forms: one row (n,), or one variable (s,)
                    if Jb.ndim == 1 and ((s == 1 and Jb.size == self.n) or
                                         (self.n == 1 and Jb.size == s)):
                        Jb = Jb.reshape(s, self.n)
                    else:
                        raise ProblemDefinitionError(
                            f"{b.name}.jac returned shape {Jb.shape}; expected ({s}, {self.n})."
                        )
                self.ncjev += 1
                J[sl] = Jb
            else:
                if c is None:
                    c = self.cons(x)
                J[sl] = fd_jacobian(self._counted_block(b), x, c[sl], b.jac, self.lb, self.ub,
                                    self.rel_step)
        self._J = J
        self._Jx = key
        return J

    def _counted_block(self, b: Any) -> Callable[[np.ndarray], np.ndarray]:
        """Block ``b``'s values as a function for finite differences, each call counted."""

        def cvec(z: np.ndarray) -> np.ndarray:
            self.ncev += 1
            return self._call_block(b, z)

        return cvec

    def _cjac_sparse(self, x: np.ndarray) -> sp.csr_matrix:
        from .sparse import as_sparse, fd_jacobian_grouped, group_columns

        c = self.cons(x)
        parts = []
        for k, (b, sl, s) in enumerate(zip(self.problem.blocks, self.slices, self.sizes)):
            shape = (s, self.n)
            if b.linear is not None:
                parts.append(as_sparse(b.linear, shape, f"{b.name}.A"))
            elif callable(b.jac):
                Jb = self._user(f"{b.name}.jac", b.jac, x, *b.args)
                self.user_sparse = self.user_sparse or sp.issparse(Jb)
                parts.append(as_sparse(Jb, shape, f"{b.name}.jac"))
                self.ncjev += 1
            else:
                cvec = self._counted_block(b)
                rel = REL_STEP[b.jac] if self.rel_step is None else self.rel_step
                if b.sparsity is not None:  # grouped differences on the pattern
                    if k not in self._groups:
                        pattern = sp.csc_matrix(as_sparse(b.sparsity, shape,
                                                          f"{b.name} sparsity") != 0)
                        self._groups[k] = (pattern, group_columns(pattern))
                    pattern, groups = self._groups[k]
                    parts.append(fd_jacobian_grouped(cvec, x, c[sl], b.jac, self.lb, self.ub,
                                                     pattern, groups, rel))
                else:  # no pattern: one evaluation per column (dense work, sparse storage)
                    parts.append(sp.csr_matrix(fd_jacobian(cvec, x, c[sl], b.jac, self.lb,
                                                           self.ub, self.rel_step)))
        if not parts:  # (no rows: one empty matrix per solve, never modified)
            if self._J_empty is None:
                self._J_empty = sp.csr_matrix((0, self.n))
            return self._J_empty
        if len(parts) == 1:  # (a copy: a user's matrix may be refilled in place by the next
            return parts[0].copy()  # call; 2-3x cheaper than vstack of one block)
        return sp.vstack(parts, format="csr")

    # -- Hessian of the Lagrangian -----------------------------------------------------------
    def hess_lagrangian(self, x: np.ndarray, lam: np.ndarray) -> Any:
        """``hess f(x) - sum_i lam_i hess c_i(x)``, shape (n, n) (sqpkit's sign convention), as
        the user's functions return it: :func:`sqpkit.hessian.convexify` symmetrises it. CSC on
        the sparse path."""
        p = self.problem
        if self.sparse:
            from .sparse import as_sparse

            shape = (self.n, self.n)
            assert p.hess is not None  # (the exact strategy needs it: checked at the start)
            H = as_sparse(self._user("hess", p.hess, x, *p.args), shape, "hess")
            for b, sl in zip(p.blocks, self.slices):
                if b.linear is None and b.hess is not None:
                    v = -lam[sl]
                    if v.any():
                        H = H + as_sparse(self._user(f"{b.name}.hess", b.hess, x, v, *b.args),
                                          shape, f"{b.name}.hess")
            self.nhev += 1
            return H.tocsc()
        H = self._as_matrix(self._user("hess", p.hess, x, *p.args), "hess")  # type: ignore[arg-type]
        for b, sl in zip(p.blocks, self.slices):
            if b.linear is None and b.hess is not None:
                v = -lam[sl]
                if v.any():
                    H = H + self._as_matrix(
                        self._user(f"{b.name}.hess", b.hess, x, v, *b.args), f"{b.name}.hess"
                    )
        self.nhev += 1
        return H

    def _as_matrix(self, H: Any, which: str) -> np.ndarray:
        if type(H) is np.ndarray and H.dtype == np.float64 and H.shape == (self.n, self.n):
            return H  # the common case
        if sp.issparse(H):
            self.user_sparse = True
        H = _real_array(H, which, f"it must return a real ({self.n}, {self.n}) matrix")
        if H.shape != (self.n, self.n):
            raise ProblemDefinitionError(
                f"{which} returned shape {H.shape}; expected ({self.n}, {self.n})."
            )
        return H
