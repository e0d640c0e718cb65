"""Classic problems outside the Hock-Schittkowski set, and hand-made pathological ones.

Rosenbrock (2-D and the extended form), Beale, Powell's singular function, the Maratos problem,
infeasible problems and degenerate problems (LICQ failing, no strict complementarity).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .catalogue import TestProblem, register

__all__: list[str] = []

_MGH = "Moré, Garbow & Hillstrom (1981), ACM TOMS 7(1), problem {}"
_HANDMADE = "hand-made for sqpkit (optimum derived analytically)"


def _classic(name: str, x0: Any, f: Any, f_star: float, tags: tuple[str, ...] = (),
             **kw: Any) -> TestProblem:
    """Register a problem tagged ``'classic'``."""
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    return register(TestProblem(name=name, n=x0.size, x0=x0, f=f, f_star=f_star,
                                tags=frozenset({"classic", *tags}), **kw))


def _extended_rosenbrock(x: Any, ops: Any) -> Any:
    # 'n' is implied by the indices used: the caller's x has 10 entries.
    return sum(100 * (x[2 * i + 1] - x[2 * i] ** 2) ** 2 + (1 - x[2 * i]) ** 2 for i in range(5))


_classic("rosenbrock", [-1.2, 1], lambda x, ops: 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2,
         f_star=0.0, x_star=[1, 1], source=_MGH.format(1), tags=("nonconvex",))
_classic("rosenbrock_ext10", [-1.2, 1] * 5, _extended_rosenbrock,
         f_star=0.0, x_star=np.ones(10), source=_MGH.format(21) + ", n = 10",
         tags=("nonconvex",))
_classic("beale", [1, 1],
         lambda x, ops: sum((y - x[0] * (1 - x[1] ** i)) ** 2
                            for i, y in ((1, 1.5), (2, 2.25), (3, 2.625))),
         f_star=0.0, x_star=[3, 0.5], source=_MGH.format(5), tags=("nonconvex",))
_classic("powell_singular", [3, -1, 0, 1],
         lambda x, ops: ((x[0] + 10 * x[1]) ** 2 + 5 * (x[2] - x[3]) ** 2
                         + (x[1] - 2 * x[2]) ** 4 + 10 * (x[0] - x[3]) ** 4),
         f_star=0.0, x_star=[0, 0, 0, 0], source=_MGH.format(13),
         notes="Singular Hessian at x*: Newton-type methods converge only linearly.")

# Maratos: full SQP steps increase both f and the violation near x*, unless a second-order
# correction or a non-monotone rule is used.  grad f(x*) = (3, 0) = 3/2 * grad c(x*).
_classic("maratos", [0.8, 0.6],
         lambda x, ops: 2 * (x[0] ** 2 + x[1] ** 2 - 1) - x[0],
         eq=lambda x, ops: [x[0] ** 2 + x[1] ** 2 - 1],
         f_star=-1.0, x_star=[1, 0], lam_star={"eq": [1.5]}, tags=("maratos",),
         source="Nocedal & Wright, Numerical Optimization (2006), Example 15.4")

# Infeasible: the disk x1^2 + x2^2 <= 1 and the half-plane x1 >= 2 do not meet; a solver must
# report failure (ideally at a stationary point of the violation, on the x1 axis).
_classic("infeasible_disk", [0.5, 0.5], lambda x, ops: x[0] + x[1],
         ineq=lambda x, ops: [1 - x[0] ** 2 - x[1] ** 2, x[0] - 2],
         f_star=float("nan"), feasible=False, tags=("infeasible",), source=_HANDMADE)
# Infeasible equalities: the line x1 + x2 = 3 misses the unit circle (distance 3/sqrt 2 > 1).
_classic("infeasible_circle_line", [1, 0], lambda x, ops: x[0] ** 2 + 2 * x[1] ** 2,
         eq=lambda x, ops: [x[0] ** 2 + x[1] ** 2 - 1, x[0] + x[1] - 3],
         f_star=float("nan"), feasible=False, tags=("infeasible",), source=_HANDMADE)

# Degenerate: the same equality twice (rank-deficient Jacobian everywhere; LICQ and MFCQ fail,
# the multipliers are not unique: any lam with lam1 + 2 lam2 = 1).
_classic("degenerate_duplicate_eq", [2, -1], lambda x, ops: x[0] ** 2 + x[1] ** 2,
         eq=lambda x, ops: [x[0] + x[1] - 1, 2 * x[0] + 2 * x[1] - 2],
         f_star=0.5, x_star=[0.5, 0.5], tags=("degenerate", "linear"), source=_HANDMADE)
# Degenerate: two active inequalities with parallel gradients (0, 1) at x* = 0 (LICQ fails,
# MFCQ holds); multipliers any (lam1, lam2) >= 0 with lam1 + lam2 = 1.
_classic("degenerate_parallel_ineq", [1, 2], lambda x, ops: x[0] ** 2 + x[1],
         ineq=lambda x, ops: [x[1], x[1] - x[0] ** 2],
         f_star=0.0, x_star=[0, 0], tags=("degenerate",), source=_HANDMADE)
# Degenerate: no strict complementarity.  The inequality 1 - x1 >= 0 and the bound x2 >= 0 are
# active at x* = (1, 0) with zero multipliers (the unconstrained minimizer lies on them).
_classic("degenerate_weakly_active", [-1, 2], lambda x, ops: (x[0] - 1) ** 2 + x[1] ** 2,
         ineq=lambda x, ops: [1 - x[0]], lb=[-np.inf, 0],
         f_star=0.0, x_star=[1, 0], lam_star={"ineq": [0.0], "z": [0.0, 0.0]},
         tags=("degenerate", "linear"), source=_HANDMADE)
