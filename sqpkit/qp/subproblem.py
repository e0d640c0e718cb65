"""The SQP's QP subproblem: build, solve, check, fall back, relax.

At an iterate ``x`` with gradient ``g``, constraint values ``c`` and Jacobian ``J``, the step
``d`` solves (paper eqs. 9-11, two-sided)::

    minimize  g^T d + 1/2 d^T B d   s.t.  cl - c <= J d <= cu - c,   lb - x <= d <= ub - x

When that linearisation is inconsistent (or every backend fails on it), the elastic (l1-relaxed)
QP is solved instead: each row may be violated by ``t_i >= 0`` at a cost ``rho * t_i``, which is
always feasible and, for ``rho`` above the multipliers, exact (the SNOPT elastic mode; Gill,
Murray & Saunders 2005, section 3). ``sum(t)`` is then the l1 violation of the linearisation
after the step.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import scipy.sparse as sp

from ..exceptions import BackendNotFoundError
from .base import QPAnswer, QPBackend, QPData, acceptable
from .kkt_ import EqualityKKT, equality_only
from .registry import (FALLBACK_ORDER, SPARSE_FALLBACK_ORDER, available_backends,
                       make_backend, sparse_backends)

__all__ = ["QPSubproblemSolver", "SubproblemResult"]

#: Quadratic regularisation of the elastic variables, relative to max(1, max diag B), so that
#: backends that need a positive definite P accept the elastic QP.
ELASTIC_REG = 1e-10
#: ... and at least this fraction of the elastic weight rho, which keeps rho / reg <= 1e12 so
#: that active-set backends stay accurate at large weights.
ELASTIC_REG_RHO = 1e-12


@dataclass
class SubproblemResult:
    """Step and multipliers (sqpkit's convention) of one QP subproblem."""

    ok: bool
    d: np.ndarray | None = None
    lam: np.ndarray | None = None
    z: np.ndarray | None = None
    backend: str = ""
    elastic: bool = False
    #: l1 violation of the linearised constraints after the step (0 unless elastic)
    lin_violation: float = 0.0
    time: float = 0.0
    attempts: list[str] = field(default_factory=list)
    #: ``[z; lam]`` stacked (``z`` and ``lam`` may be views of it); set for a plain step (the
    #: QP check stacks them), None for an elastic one
    mult: np.ndarray | None = None
    #: Largest violation of the QP's bounds by ``d`` (0: ``d`` is inside them exactly)
    primal_residual: float = np.inf

    @property
    def fallback(self) -> bool:
        """True when the answer is not the primary backend's plain QP (a fallback backend or
        the elastic QP served)."""
        return self.ok and len(self.attempts) > 1

    @property
    def fallback_reason(self) -> str:
        """Why the attempts before the one that served failed ('' when the first served)."""
        failed = self.attempts[:-1] if self.ok else self.attempts
        return "; ".join(failed)


class _Attempts:
    """The attempts of one subproblem so far: what each backend did, and the time spent."""

    __slots__ = ("attempts", "time", "infeasible")

    def __init__(self) -> None:
        self.attempts: list[str] = []
        self.time = 0.0
        #: a backend certified the plain QP infeasible (then only elastic attempts follow)
        self.infeasible = False


class QPSubproblemSolver:
    """Solves SQP subproblems with a chosen backend and checked fallbacks.

    Parameters
    ----------
    backend : str or QPBackend
        The backend to use first.
    fallback : sequence of str, 'auto' or None
        Backends tried, in order, when an answer fails the check; 'auto' takes the installed
        ones of :data:`~sqpkit.qp.registry.FALLBACK_ORDER`; ``None`` or ``()`` disables fallback.
    options : dict
        Options of the primary backend (passed unchanged).
    check_tol : float
        Relative tolerance of the answer check (primal and dual residual, complementarity).
    time_limit : float, optional
        Most seconds of one backend call (backends that take a time limit).
    sparse : bool
        The sparse path: only backends that take sparse matrices (``'auto'`` fallbacks from
        :data:`~sqpkit.qp.registry.SPARSE_FALLBACK_ORDER`).
    """

    def __init__(
        self,
        backend: str | QPBackend,
        fallback: Sequence[str] | str | None = "auto",
        options: dict[str, Any] | None = None,
        check_tol: float = 1e-6,
        time_limit: float | None = None,
        sparse: bool = False,
    ):
        self.primary = make_backend(backend, options)
        self.time_limit = time_limit
        if sparse and not self.primary.sparse_capable:
            from ..exceptions import InvalidOptionError

            raise InvalidOptionError(
                f"qp_solver={self.primary.name!r} is a dense QP solver; the sparse path needs one "
                f"of {sparse_backends()} (or sparse=False).")
        if fallback == "auto":
            order = SPARSE_FALLBACK_ORDER if sparse else FALLBACK_ORDER
            names = [b for b in order if b in available_backends()]
        elif fallback is None:
            names = []
        elif isinstance(fallback, (str, QPBackend)):
            names = [fallback]
        elif isinstance(fallback, (list, tuple)):
            names = list(fallback)
        else:
            raise BackendNotFoundError(
                fallback, available_backends(),
                "Give 'auto', None, a backend name or a list of names.", argument="qp_fallback")
        self.fallbacks = [make_backend(b, argument="qp_fallback") for b in names
                          if b != self.primary.name]
        if sparse:  # (a dense backend never receives the sparse QP)
            self.fallbacks = [b for b in self.fallbacks if b.sparse_capable]
        # the attempts, by (elastic only, fallbacks on the plain QP): a backend failing on a
        # consistent QP may not fail on it with another backend; then the elastic QP on each
        chain = [self.primary, *self.fallbacks]
        self._plans = {
            (elastic, plain): [*([] if elastic else [(b, False) for b in (
                chain if plain else chain[:1])]), *[(b, True) for b in chain]]
            for elastic in (False, True) for plain in (False, True)}
        self.check_tol = check_tol
        #: the sparse path's equality-only QPs: one KKT factorisation first (:mod:`.kkt_`)
        self._kkt = EqualityKKT() if sparse else None
        self.sparse = sparse

    def _acceptable(self, qp: QPData, ans: QPAnswer) -> bool:
        """Check the answer's residuals against the size of the terms they balance."""
        return acceptable(qp, ans, self.check_tol)

    def solve(
        self,
        B: np.ndarray,
        g: np.ndarray,
        J: np.ndarray,
        lo: np.ndarray,
        up: np.ndarray,
        *,
        rho: float,
        warm: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None,
        elastic: bool = False,
        fallback_plain: bool = True,
        time_left: float = np.inf,
        correction: bool = False,
    ) -> SubproblemResult:
        """Solve the SQP subproblem; returns the first answer that passes the check.

        ``lo, up`` are the stacked bounds of the step ``[d; J d]``: ``[lb - x; cl - c]`` and
        ``[ub - x; cu - c]``. With ``elastic=True`` only the elastic QP is solved; with
        ``fallback_plain=False`` only the primary backend tries the plain QP before the elastic
        one. ``correction=True`` marks the second-order correction's QP, an optional improvement
        of a step: on the sparse path only the primary backend tries it (a fallback there may
        take seconds); the dense path runs its usual chain.
        ``time_left`` [s] bounds the whole chain: each attempt gets at most what is left
        (backends with a time limit), and no attempt starts once it is spent.
        """
        linear = getattr(B, "sqpkit_linear", None)  # (sqpkit.sparse.LINEAR_TERM)
        if linear is not None:
            g = g + linear
        qp = QPData.stacked(B, g, J, lo, up)
        res = _Attempts()
        timed = self.time_limit is not None or time_left < np.inf
        plan = [(self.primary, False)] if correction and self.sparse \
            else self._plans[(elastic, fallback_plain)]
        if self._kkt is not None and not elastic and equality_only(qp):
            plan = [(self._kkt, False), *plan]
        for backend, relaxed in plan:
            if res.infeasible and not relaxed:
                continue
            if timed:
                left = time_left - res.time
                if left <= 0.0:
                    res.attempts.append(f"{backend.name}: not tried (time budget spent)")
                    break
                limit = min(left, self.time_limit) if self.time_limit is not None else left
                backend.set_time_limit(None if limit == np.inf else limit)
            out = (self._try_elastic(backend, qp, rho, res) if relaxed
                   else self._try(backend, qp, warm, res))
            if out is not None:
                return out
        return SubproblemResult(ok=False, time=res.time, attempts=res.attempts)

    def _try(self, backend: QPBackend, qp: QPData, warm: Any, res: _Attempts):
        x0 = lam0 = z0 = None
        if warm is not None and backend.warm_start:
            x0, lam0, z0 = warm
        ans = backend.solve(qp, x0, lam0, z0)
        res.time += ans.solve_time
        if self._acceptable(qp, ans):
            assert ans.x is not None and ans.lam is not None and ans.z is not None
            res.attempts.append(f"{backend.name}: ok")
            return SubproblemResult(True, ans.x, ans.lam, ans.z, backend.name, False, 0.0,
                                    res.time, res.attempts, ans.stacked, ans.primal_residual)
        res.attempts.append(f"{backend.name}: {self._why(ans)}")
        res.infeasible = ans.infeasible
        return None

    def _try_elastic(self, backend: QPBackend, qp: QPData, rho: float, res: _Attempts):
        n, m = qp.n, qp.m
        if m == 0:
            return None
        il = np.flatnonzero(np.isfinite(qp.l))
        iu = np.flatnonzero(np.isfinite(qp.u))
        sparse = sp.issparse(qp.C)
        reg = max(ELASTIC_REG * max(1.0, float(np.max(qp.P.diagonal(), initial=0.0))),
                  ELASTIC_REG_RHO * rho)
        if sparse:  # the same QP, kept sparse
            E = sp.identity(m, format="csr")
            C: Any = sp.vstack([sp.hstack([qp.C[il], E[il]]), sp.hstack([qp.C[iu], -E[iu]])],
                               format="csr")
            P: Any = sp.block_diag((qp.P, reg * sp.identity(m)), format="csc")
        else:
            E = np.eye(m)
            C = np.vstack([
                np.hstack([qp.C[il], E[il]]),
                np.hstack([qp.C[iu], -E[iu]]),
            ])
            P = np.zeros((n + m, n + m))
            # (a sparse matrix with dense rows: a BlockBFGS of the user's on the dense path)
            P[:n, :n] = qp.P.toarray() if sp.issparse(qp.P) else qp.P
            P[n:, n:] = reg * np.eye(m)
        l_el = np.concatenate([qp.l[il], np.full(iu.size, -np.inf)])
        u_el = np.concatenate([np.full(il.size, np.inf), qp.u[iu]])
        q = np.concatenate([qp.q, np.full(m, rho)])
        el = QPData(P=P, q=q, C=C, l=l_el, u=u_el,
                    lb=np.concatenate([qp.lb, np.zeros(m)]),
                    ub=np.concatenate([qp.ub, np.full(m, np.inf)]))
        ans = backend.solve(el)
        res.time += ans.solve_time
        if not self._acceptable(el, ans):
            res.attempts.append(f"{backend.name} (elastic): {self._why(ans)}")
            return None
        assert ans.x is not None and ans.lam is not None and ans.z is not None
        lam = np.zeros(m)
        lam[il] += ans.lam[:il.size]
        lam[iu] += ans.lam[il.size:]
        t = np.maximum(ans.x[n:], 0.0)
        res.attempts.append(f"{backend.name} (elastic): ok")
        return SubproblemResult(True, ans.x[:n], lam, ans.z[:n], backend.name, True,
                                float(np.sum(t)), res.time, res.attempts)

    @staticmethod
    def _why(ans: QPAnswer) -> str:
        if not ans.found:
            return ("infeasible (certificate)" if ans.infeasible else "no solution") + (
                f" ({ans.extras['error']})" if "error" in ans.extras else "")
        return (f"answer failed the check (primal {ans.primal_residual:.1e}, dual "
                f"{ans.dual_residual:.1e}, complementarity {ans.complementarity:.1e})")
