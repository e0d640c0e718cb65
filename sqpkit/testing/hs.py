"""Hock-Schittkowski test problems.

W. Hock and K. Schittkowski, *Test Examples for Nonlinear Programming Codes*, Lecture Notes in
Economics and Mathematical Systems 187, Springer, 1981.  Indices below are 0-based (the book's
``x_1`` is ``x[0]``).  Inequalities are written ``>= 0``; the book's two-sided constraints are two
rows.  Starting points are the book's (several lie outside the bounds: solvers must project).

Where the book prints ``x*`` to a few digits, ``x_star`` and ``f_star`` were refined with IPOPT
(tolerance 1e-14) from the book's point; ``f_star`` then agrees with the published value to 1e-7
relative or better (differences are explained in ``notes``), ``x_star`` may differ from a printed
``x*`` in its last digits where the printed point is inaccurate.
"""

from __future__ import annotations

from math import asin, log, pi, sqrt
from typing import Any

import numpy as np

from .catalogue import INF, TestProblem, register

__all__: list[str] = []

_SOURCE = "Hock & Schittkowski (1981), problem {}"


def _hs(number: int, x0: Any, f: Any, f_star: float, x_star: Any = None,
        tags: tuple[str, ...] = (), notes: str = "", **kw: Any) -> TestProblem:
    """Register ``hs<number>`` (zero-padded to three digits)."""
    x0 = np.atleast_1d(np.asarray(x0, dtype=float))
    return register(TestProblem(
        name=f"hs{number:03d}", n=x0.size, x0=x0, f=f, f_star=f_star, x_star=x_star,
        tags=frozenset({"hs", *tags}), source=_SOURCE.format(number), notes=notes, **kw))


def _rosenbrock(x: Any, ops: Any) -> Any:
    return 100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2


def _two_sided(lo: float, expr: Any, hi: float) -> list[Any]:
    """``lo <= expr <= hi`` as two ``>= 0`` rows."""
    return [expr - lo, hi - expr]


_NOT_UNIQUE = "x_star is None: the minimizer is not unique ({})."

# ---------------------------------------------------------------- problems 1-24: n = 2
_hs(1, [-2, 1], _rosenbrock, lb=[-INF, -1.5], f_star=0.0, x_star=[1, 1])
_hs(2, [-2, 1], _rosenbrock, lb=[-INF, 1.5],
    f_star=0.0504261878936, x_star=[1.22437074874, 1.5], x_local=[[-1.221026242107, 1.5]],
    notes="From x0 solvers usually reach the local minimizer (-1.2210262, 1.5), f = 4.941229 "
          "(both values are listed in CUTEst's HS2).")
_hs(3, [10, 1], lambda x, ops: x[1] + 1e-5 * (x[1] - x[0]) ** 2, lb=[-INF, 0],
    f_star=0.0, x_star=[0, 0])
_hs(4, [1.125, 0.125], lambda x, ops: (x[0] + 1) ** 3 / 3 + x[1], lb=[1, 0],
    f_star=8 / 3, x_star=[1, 0])
_hs(5, [0, 0],
    lambda x, ops: ops.sin(x[0] + x[1]) + (x[0] - x[1]) ** 2 - 1.5 * x[0] + 2.5 * x[1] + 1,
    lb=[-1.5, -3], ub=[4, 3],
    f_star=-sqrt(3) / 2 - pi / 3, x_star=[0.5 - pi / 3, -0.5 - pi / 3])
_hs(6, [-1.2, 1], lambda x, ops: (1 - x[0]) ** 2,
    eq=lambda x, ops: [10 * (x[1] - x[0] ** 2)],
    f_star=0.0, x_star=[1, 1])
_hs(7, [2, 2], lambda x, ops: ops.log(1 + x[0] ** 2) - x[1],
    eq=lambda x, ops: [(1 + x[0] ** 2) ** 2 + x[1] ** 2 - 4],
    f_star=-sqrt(3), x_star=[0, sqrt(3)], lam_star={"eq": [-1 / (2 * sqrt(3))]})
_hs(8, [2, 1], lambda x, ops: -1.0,
    eq=lambda x, ops: [x[0] ** 2 + x[1] ** 2 - 25, x[0] * x[1] - 9],
    f_star=-1.0, x_opt=[(sqrt(43) + sqrt(7)) / 2, (sqrt(43) - sqrt(7)) / 2],
    notes=_NOT_UNIQUE.format("constant objective, four feasible points"))
_hs(9, [0, 0], lambda x, ops: ops.sin(pi * x[0] / 12) * ops.cos(pi * x[1] / 16),
    eq=lambda x, ops: [4 * x[0] - 3 * x[1]],
    f_star=-0.5, x_opt=[-3, -4], tags=("linear", "nonconvex"),
    notes=_NOT_UNIQUE.format("x* = (12k - 3, 16k - 4) for every integer k"))
_hs(10, [-10, 10], lambda x, ops: x[0] - x[1],
    ineq=lambda x, ops: [-3 * x[0] ** 2 + 2 * x[0] * x[1] - x[1] ** 2 + 1],
    f_star=-1.0, x_star=[0, 1])
_hs(11, [4.9, 0.1], lambda x, ops: (x[0] - 5) ** 2 + x[1] ** 2 - 25,
    ineq=lambda x, ops: [x[1] - x[0] ** 2],
    f_star=-8.49846422315, x_star=[1.23477282505, 1.52466392949])
_hs(12, [0, 0],
    lambda x, ops: 0.5 * x[0] ** 2 + x[1] ** 2 - x[0] * x[1] - 7 * x[0] - 7 * x[1],
    ineq=lambda x, ops: [25 - 4 * x[0] ** 2 - x[1] ** 2],
    f_star=-30.0, x_star=[2, 3], lam_star={"ineq": [0.5]})
_hs(14, [2, 2], lambda x, ops: (x[0] - 2) ** 2 + (x[1] - 1) ** 2,
    eq=lambda x, ops: [x[0] - 2 * x[1] + 1],
    ineq=lambda x, ops: [1 - x[0] ** 2 / 4 - x[1] ** 2],
    f_star=9 - 23 * sqrt(7) / 8, x_star=[(sqrt(7) - 1) / 2, (sqrt(7) + 1) / 4])
_hs(15, [-2, 1], _rosenbrock,
    ineq=lambda x, ops: [x[0] * x[1] - 1, x[0] + x[1] ** 2], ub=[0.5, INF],
    f_star=306.5, x_star=[0.5, 2], tags=("nonconvex",))
_hs(16, [-2, 1], _rosenbrock,
    ineq=lambda x, ops: [x[0] + x[1] ** 2, x[0] ** 2 + x[1]], lb=[-0.5, -INF], ub=[0.5, 1],
    f_star=0.25, x_star=[0.5, 0.25], tags=("nonconvex",), x_local=[[-0.5, sqrt(0.5)]],
    notes="x0 projected on the bounds lies near the local minimizer (-0.5, 1/sqrt(2)), "
          "f = 58.5 - 25 sqrt(2), which SLSQP reaches.")
_hs(17, [-2, 1], _rosenbrock,
    ineq=lambda x, ops: [x[1] ** 2 - x[0], x[0] ** 2 - x[1]], lb=[-0.5, -INF], ub=[0.5, 1],
    f_star=1.0, x_star=[0, 0], tags=("nonconvex",))
_hs(18, [2, 2], lambda x, ops: 0.01 * x[0] ** 2 + x[1] ** 2,
    ineq=lambda x, ops: [x[0] * x[1] - 25, x[0] ** 2 + x[1] ** 2 - 25], lb=[2, 0], ub=[50, 50],
    f_star=5.0, x_star=[sqrt(250), sqrt(2.5)])
_hs(19, [20.1, 5.84], lambda x, ops: (x[0] - 10) ** 3 + (x[1] - 20) ** 3,
    ineq=lambda x, ops: [(x[0] - 5) ** 2 + (x[1] - 5) ** 2 - 100,
                         82.81 - (x[1] - 5) ** 2 - (x[0] - 6) ** 2],
    lb=[13, 0], ub=[100, 100],
    f_star=4.095 ** 3 + (-15 - sqrt(17.280975)) ** 3, x_star=[14.095, 5 - sqrt(17.280975)])
_hs(20, [-2, 1], _rosenbrock,
    ineq=lambda x, ops: [x[0] + x[1] ** 2, x[0] ** 2 + x[1], x[0] ** 2 + x[1] ** 2 - 1],
    lb=[-0.5, -INF], ub=[0.5, INF],
    f_star=81.5 - 25 * sqrt(3), x_star=[0.5, sqrt(3) / 2], tags=("nonconvex",),
    x_local=[[-0.5, sqrt(3) / 2]],
    notes="x0 projected on the bounds lies in the basin of the local minimizer "
          "(-0.5, sqrt(3)/2), f = 83.5 - 25 sqrt(3).")
_hs(21, [-1, -1], lambda x, ops: 0.01 * x[0] ** 2 + x[1] ** 2 - 100,
    ineq=lambda x, ops: [10 * x[0] - x[1] - 10], lb=[2, -50], ub=[50, 50],
    f_star=-99.96, x_star=[2, 0], tags=("linear",))
_hs(22, [2, 2], lambda x, ops: (x[0] - 2) ** 2 + (x[1] - 1) ** 2,
    ineq=lambda x, ops: [2 - x[0] - x[1], x[1] - x[0] ** 2],
    f_star=1.0, x_star=[1, 1])
_hs(23, [3, 1], lambda x, ops: x[0] ** 2 + x[1] ** 2,
    ineq=lambda x, ops: [x[0] + x[1] - 1, x[0] ** 2 + x[1] ** 2 - 1,
                         9 * x[0] ** 2 + x[1] ** 2 - 9, x[0] ** 2 - x[1], x[1] ** 2 - x[0]],
    lb=[-50, -50], ub=[50, 50],
    f_star=2.0, x_star=[1, 1])
_hs(24, [1, 0.5], lambda x, ops: ((x[0] - 3) ** 2 - 9) * x[1] ** 3 / (27 * sqrt(3)),
    ineq=lambda x, ops: [x[0] / sqrt(3) - x[1], x[0] + sqrt(3) * x[1],
                         6 - x[0] - sqrt(3) * x[1]],
    lb=[0, 0], f_star=-1.0, x_star=[3, sqrt(3)], tags=("linear",))

# ---------------------------------------------------------------- problems 26-37: n = 3
_hs(26, [-2.6, 2, 2], lambda x, ops: (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 4,
    eq=lambda x, ops: [(1 + x[1] ** 2) * x[0] + x[2] ** 4 - 3],
    f_star=0.0, x_opt=[1, 1, 1],
    notes=_NOT_UNIQUE.format("x = (t, t, t) with t^4 + t^3 + t = 3: t = 1 (the book's x*) "
                             "and t = -1.8105"))
_hs(27, [2, 2, 2], lambda x, ops: 0.01 * (x[0] - 1) ** 2 + (x[1] - x[0] ** 2) ** 2,
    eq=lambda x, ops: [x[0] + x[2] ** 2 + 1],
    f_star=0.04, x_star=[-1, 1, 0])
_hs(28, [-4, 1, 1], lambda x, ops: (x[0] + x[1]) ** 2 + (x[1] + x[2]) ** 2,
    eq=lambda x, ops: [x[0] + 2 * x[1] + 3 * x[2] - 1],
    f_star=0.0, x_star=[0.5, -0.5, 0.5], tags=("linear",))
_hs(29, [1, 1, 1], lambda x, ops: -x[0] * x[1] * x[2],
    ineq=lambda x, ops: [48 - x[0] ** 2 - 2 * x[1] ** 2 - 4 * x[2] ** 2],
    f_star=-16 * sqrt(2), x_opt=[4, 2 * sqrt(2), 2],
    notes=_NOT_UNIQUE.format("x* = (4, 2 sqrt 2, 2) up to the signs of two components"))
_hs(30, [1, 1, 1], lambda x, ops: x[0] ** 2 + x[1] ** 2 + x[2] ** 2,
    ineq=lambda x, ops: [x[0] ** 2 + x[1] ** 2 - 1], lb=[1, -10, -10], ub=[10, 10, 10],
    f_star=1.0, x_star=[1, 0, 0], tags=("degenerate",),
    notes="The inequality and the bound x1 >= 1 are both active at x* with parallel "
          "gradients (LICQ fails).")
_hs(31, [1, 1, 1], lambda x, ops: 9 * x[0] ** 2 + x[1] ** 2 + 9 * x[2] ** 2,
    ineq=lambda x, ops: [x[0] * x[1] - 1], lb=[-10, 1, -10], ub=[10, 10, 1],
    f_star=6.0, x_star=[1 / sqrt(3), sqrt(3), 0])
_hs(32, [0.1, 0.7, 0.2], lambda x, ops: (x[0] + 3 * x[1] + x[2]) ** 2 + 4 * (x[0] - x[1]) ** 2,
    eq=lambda x, ops: [1 - x[0] - x[1] - x[2]],
    ineq=lambda x, ops: [6 * x[1] + 4 * x[2] - x[0] ** 3 - 3], lb=[0, 0, 0],
    f_star=1.0, x_star=[0, 0, 1])
_hs(33, [0, 0, 3], lambda x, ops: (x[0] - 1) * (x[0] - 2) * (x[0] - 3) + x[2],
    ineq=lambda x, ops: [x[2] ** 2 - x[0] ** 2 - x[1] ** 2, x[0] ** 2 + x[1] ** 2 + x[2] ** 2 - 4],
    lb=[0, 0, 0], ub=[INF, INF, 5],
    f_star=sqrt(2) - 6, x_star=[0, sqrt(2), sqrt(2)], tags=("nonconvex",))
_hs(34, [0, 1.05, 2.9], lambda x, ops: -x[0],
    ineq=lambda x, ops: [x[1] - ops.exp(x[0]), x[2] - ops.exp(x[1])],
    lb=[0, 0, 0], ub=[100, 100, 10],
    f_star=-log(log(10)), x_star=[log(log(10)), log(10), 10])
_hs(35, [0.5, 0.5, 0.5],
    lambda x, ops: (9 - 8 * x[0] - 6 * x[1] - 4 * x[2] + 2 * x[0] ** 2 + 2 * x[1] ** 2
                    + x[2] ** 2 + 2 * x[0] * x[1] + 2 * x[0] * x[2]),
    ineq=lambda x, ops: [3 - x[0] - x[1] - 2 * x[2]], lb=[0, 0, 0],
    f_star=1 / 9, x_star=[4 / 3, 7 / 9, 4 / 9], tags=("linear",),
    lam_star={"ineq": [2 / 9], "z": [0, 0, 0]})
_hs(36, [10, 10, 10], lambda x, ops: -x[0] * x[1] * x[2],
    ineq=lambda x, ops: [72 - x[0] - 2 * x[1] - 2 * x[2]], lb=[0, 0, 0], ub=[20, 11, 42],
    f_star=-3300.0, x_star=[20, 11, 15], tags=("linear",))
_hs(37, [10, 10, 10], lambda x, ops: -x[0] * x[1] * x[2],
    ineq=lambda x, ops: [72 - x[0] - 2 * x[1] - 2 * x[2], x[0] + 2 * x[1] + 2 * x[2]],
    lb=[0, 0, 0], ub=[42, 42, 42],
    f_star=-3456.0, x_star=[24, 12, 12], tags=("linear",))

# ---------------------------------------------------------------- problems 38-44: n = 4
_hs(38, [-3, -1, -3, -1],
    lambda x, ops: (100 * (x[1] - x[0] ** 2) ** 2 + (1 - x[0]) ** 2
                    + 90 * (x[3] - x[2] ** 2) ** 2 + (1 - x[2]) ** 2
                    + 10.1 * ((x[1] - 1) ** 2 + (x[3] - 1) ** 2) + 19.8 * (x[1] - 1) * (x[3] - 1)),
    lb=-10, ub=10, f_star=0.0, x_star=[1, 1, 1, 1])
_hs(39, [2, 2, 2, 2], lambda x, ops: -x[0],
    eq=lambda x, ops: [x[1] - x[0] ** 3 - x[2] ** 2, x[0] ** 2 - x[1] - x[3] ** 2],
    f_star=-1.0, x_star=[1, 1, 0, 0])
_hs(40, [0.8, 0.8, 0.8, 0.8], lambda x, ops: -x[0] * x[1] * x[2] * x[3],
    eq=lambda x, ops: [x[0] ** 3 + x[1] ** 2 - 1, x[0] ** 2 * x[3] - x[2], x[3] ** 2 - x[1]],
    f_star=-0.25, x_opt=[2 ** (-1 / 3), 2 ** (-1 / 2), 2 ** (-11 / 12), 2 ** (-1 / 4)],
    notes=_NOT_UNIQUE.format("x* = (2^(-1/3), 2^(-1/2), +-2^(-11/12), +-2^(-1/4))"))
_hs(41, [2, 2, 2, 2], lambda x, ops: 2 - x[0] * x[1] * x[2],
    eq=lambda x, ops: [x[0] + 2 * x[1] + 2 * x[2] - x[3]], lb=0, ub=[1, 1, 1, 2],
    f_star=52 / 27, x_star=[2 / 3, 1 / 3, 1 / 3, 2], tags=("linear",))
_hs(42, [1, 1, 1, 1],
    lambda x, ops: (x[0] - 1) ** 2 + (x[1] - 2) ** 2 + (x[2] - 3) ** 2 + (x[3] - 4) ** 2,
    eq=lambda x, ops: [x[0] - 2, x[2] ** 2 + x[3] ** 2 - 2],
    f_star=28 - 10 * sqrt(2), x_star=[2, 2, 0.6 * sqrt(2), 0.8 * sqrt(2)])
_hs(43, [0, 0, 0, 0],
    lambda x, ops: (x[0] ** 2 + x[1] ** 2 + 2 * x[2] ** 2 + x[3] ** 2
                    - 5 * x[0] - 5 * x[1] - 21 * x[2] + 7 * x[3]),
    ineq=lambda x, ops: [
        8 - x[0] ** 2 - x[1] ** 2 - x[2] ** 2 - x[3] ** 2 - x[0] + x[1] - x[2] + x[3],
        10 - x[0] ** 2 - 2 * x[1] ** 2 - x[2] ** 2 - 2 * x[3] ** 2 + x[0] + x[3],
        5 - 2 * x[0] ** 2 - x[1] ** 2 - x[2] ** 2 - 2 * x[0] + x[1] + x[3]],
    f_star=-44.0, x_star=[0, 1, 2, -1], lam_star={"ineq": [1, 0, 2]},
    notes="Rosen-Suzuki problem.")
_hs(44, [0, 0, 0, 0],
    lambda x, ops: (x[0] - x[1] - x[2] - x[0] * x[2] + x[0] * x[3] + x[1] * x[2]
                    - x[1] * x[3]),
    ineq=lambda x, ops: [8 - x[0] - 2 * x[1], 12 - 4 * x[0] - x[1], 12 - 3 * x[0] - 4 * x[1],
                         8 - 2 * x[2] - x[3], 8 - x[2] - 2 * x[3], 5 - x[2] - x[3]],
    lb=0, f_star=-15.0, x_star=[0, 3, 0, 4], tags=("linear", "nonconvex"),
    x_local=[[3, 0, 4, 0]],
    notes="Indefinite bilinear objective with several local minimizers; from x0 IPOPT reaches "
          "(3, 0, 4, 0), f = -13.")

# ---------------------------------------------------------------- problems 45-56: n = 5..7
_hs(45, [2, 2, 2, 2, 2], lambda x, ops: 2 - x[0] * x[1] * x[2] * x[3] * x[4] / 120,
    lb=0, ub=[1, 2, 3, 4, 5], f_star=1.0, x_star=[1, 2, 3, 4, 5])
_hs(46, [sqrt(2) / 2, 1.75, 0.5, 2, 2],
    lambda x, ops: ((x[0] - x[1]) ** 2 + (x[2] - 1) ** 2 + (x[3] - 1) ** 4
                    + (x[4] - 1) ** 6),
    eq=lambda x, ops: [x[0] ** 2 * x[3] + ops.sin(x[3] - x[4]) - 1,
                       x[1] + x[2] ** 4 * x[3] ** 2 - 2],
    f_star=0.0, x_star=[1, 1, 1, 1, 1])
_hs(47, [2, sqrt(2), -1, 2 - sqrt(2), 0.5],
    lambda x, ops: ((x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 3 + (x[2] - x[3]) ** 4
                    + (x[3] - x[4]) ** 4),
    eq=lambda x, ops: [x[0] + x[1] ** 2 + x[2] ** 3 - 3, x[1] - x[2] ** 2 + x[3] - 1,
                       x[0] * x[4] - 1],
    f_star=0.0, x_star=[1, 1, 1, 1, 1])
_hs(48, [3, 5, -3, 2, -2],
    lambda x, ops: (x[0] - 1) ** 2 + (x[1] - x[2]) ** 2 + (x[3] - x[4]) ** 2,
    eq=lambda x, ops: [x[0] + x[1] + x[2] + x[3] + x[4] - 5, x[2] - 2 * (x[3] + x[4]) + 3],
    f_star=0.0, x_star=[1, 1, 1, 1, 1], tags=("linear",))
_hs(49, [10, 7, 2, -3, 0.8],
    lambda x, ops: ((x[0] - x[1]) ** 2 + (x[2] - 1) ** 2 + (x[3] - 1) ** 4
                    + (x[4] - 1) ** 6),
    eq=lambda x, ops: [x[0] + x[1] + x[2] + 4 * x[3] - 7, x[2] + 5 * x[4] - 6],
    f_star=0.0, x_star=[1, 1, 1, 1, 1], tags=("linear",))
_hs(50, [35, -31, 11, 5, -5],
    lambda x, ops: ((x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 2 + (x[2] - x[3]) ** 4
                    + (x[3] - x[4]) ** 2),
    eq=lambda x, ops: [x[i] + 2 * x[i + 1] + 3 * x[i + 2] - 6 for i in range(3)],
    f_star=0.0, x_star=[1, 1, 1, 1, 1], tags=("linear",))


def _hs5x_f(a: float) -> Any:
    """Objective of problems 51, 53 (``a = 1``) and 52 (``a = 4``)."""
    def f(x: Any, ops: Any) -> Any:
        return (a * x[0] - x[1]) ** 2 + (x[1] + x[2] - 2) ** 2 + (x[3] - 1) ** 2 + (x[4] - 1) ** 2
    return f


def _hs52_eq(x: Any, ops: Any) -> list[Any]:
    return [x[0] + 3 * x[1], x[2] + x[3] - 2 * x[4], x[1] - x[4]]


_hs(51, [2.5, 0.5, 2, -1, 0.5], _hs5x_f(1),
    eq=lambda x, ops: [x[0] + 3 * x[1] - 4, x[2] + x[3] - 2 * x[4], x[1] - x[4]],
    f_star=0.0, x_star=[1, 1, 1, 1, 1], tags=("linear",))


_hs(52, [2, 2, 2, 2, 2], _hs5x_f(4), eq=_hs52_eq, f_star=1859 / 349,
    x_star=np.array([-33, 11, 180, -158, 11]) / 349, tags=("linear",))
_hs(53, [2, 2, 2, 2, 2], _hs5x_f(1), eq=_hs52_eq, lb=-10, ub=10, f_star=176 / 43,
    x_star=np.array([-33, 11, 27, -5, 11]) / 43, tags=("linear",))
_hs(55, [1, 2, 0, 0, 0, 2], lambda x, ops: x[0] + 2 * x[1] + 4 * x[4] + ops.exp(x[0] * x[3]),
    eq=lambda x, ops: [x[0] + 2 * x[1] + 5 * x[4] - 6, x[0] + x[1] + x[2] - 3,
                       x[3] + x[4] + x[5] - 2, x[0] + x[3] - 1, x[1] + x[4] - 2,
                       x[2] + x[5] - 2],
    lb=0, ub=[1, INF, INF, 1, INF, INF],
    f_star=19 / 3, x_star=[0, 4 / 3, 5 / 3, 1, 2 / 3, 1 / 3], tags=("linear", "degenerate"),
    x_local=[[1, 5 / 3, 1 / 3, 0, 1 / 3, 5 / 3]],
    notes="The six linear equalities have rank 5 (rows 2+3 = rows 4+5+6): LICQ fails "
          "everywhere.  The feasible set is a segment whose other end, "
          "(1, 5/3, 1/3, 0, 1/3, 5/3) with f = 20/3, is a local minimizer reached from x0.")
_hs(56, [1, 1, 1, asin(sqrt(1 / 4.2)), asin(sqrt(1 / 4.2)), asin(sqrt(1 / 4.2)),
         asin(sqrt(5 / 7.2))],
    lambda x, ops: -x[0] * x[1] * x[2],
    eq=lambda x, ops: [x[0] - 4.2 * ops.sin(x[3]) ** 2, x[1] - 4.2 * ops.sin(x[4]) ** 2,
                       x[2] - 4.2 * ops.sin(x[5]) ** 2,
                       x[0] + 2 * x[1] + 2 * x[2] - 7.2 * ops.sin(x[6]) ** 2],
    f_star=-3.456,
    x_opt=[2.4, 1.2, 1.2, asin(sqrt(4 / 7)), asin(sqrt(2 / 7)), asin(sqrt(2 / 7)), pi / 2],
    notes=_NOT_UNIQUE.format("the angles x4..x7 are determined up to sign and period"))

# ---------------------------------------------------------------- problems 60-83
_hs(60, [2, 2, 2], lambda x, ops: (x[0] - 1) ** 2 + (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 4,
    eq=lambda x, ops: [x[0] * (1 + x[1] ** 2) + x[2] ** 4 - 4 - 3 * sqrt(2)],
    lb=-10, ub=10, f_star=0.0325682002551,
    x_star=[1.10485901973, 1.19667418229, 1.53526226033])
_hs(61, [0, 0, 0],
    lambda x, ops: 4 * x[0] ** 2 + 2 * x[1] ** 2 + 2 * x[2] ** 2 - 33 * x[0] + 16 * x[1]
    - 24 * x[2],
    eq=lambda x, ops: [3 * x[0] - 2 * x[1] ** 2 - 7, 4 * x[0] - x[2] ** 2 - 11],
    f_star=-143.646142198, x_star=[5.32677013556, -2.11899863222, 3.21046422535])


def _hs62_f(x: Any, ops: Any) -> Any:
    a, b, c = x[0] + x[1] + x[2] + 0.03, x[1] + x[2] + 0.03, x[2] + 0.03
    return -32.174 * (255 * ops.log(a / (0.09 * x[0] + x[1] + x[2] + 0.03))
                      + 280 * ops.log(b / (0.07 * x[1] + x[2] + 0.03))
                      + 290 * ops.log(c / (0.13 * x[2] + 0.03)))


_hs(62, [0.7, 0.2, 0.1], _hs62_f, eq=lambda x, ops: [x[0] + x[1] + x[2] - 1], lb=0, ub=1,
    f_star=-26272.5144873, x_star=[0.617812690813, 0.32820222312, 0.0539850860676],
    tags=("linear",))
_hs(63, [2, 2, 2],
    lambda x, ops: 1000 - x[0] ** 2 - 2 * x[1] ** 2 - x[2] ** 2 - x[0] * x[1] - x[0] * x[2],
    eq=lambda x, ops: [8 * x[0] + 14 * x[1] + 7 * x[2] - 56,
                       x[0] ** 2 + x[1] ** 2 + x[2] ** 2 - 25],
    lb=0, f_star=961.715172130, x_star=[3.51212134187, 0.216987941515, 3.55217115483])
_hs(64, [1, 1, 1],
    lambda x, ops: (5 * x[0] + 50000 / x[0] + 20 * x[1] + 72000 / x[1] + 10 * x[2]
                    + 144000 / x[2]),
    ineq=lambda x, ops: [1 - 4 / x[0] - 32 / x[1] - 120 / x[2]], lb=1e-5,
    f_star=6299.84242792, x_star=[108.734704911, 85.1262127909, 204.324596613])
_hs(65, [-5, 5, 0],
    lambda x, ops: (x[0] - x[1]) ** 2 + (x[0] + x[1] - 10) ** 2 / 9 + (x[2] - 5) ** 2,
    ineq=lambda x, ops: [48 - x[0] ** 2 - x[1] ** 2 - x[2] ** 2],
    lb=[-4.5, -4.5, -5], ub=[4.5, 4.5, 5],
    f_star=0.953528856805, x_star=[3.65046172521, 3.65046172521, 4.62041755532])
_hs(66, [0, 1.05, 2.9], lambda x, ops: 0.2 * x[2] - 0.8 * x[0],
    ineq=lambda x, ops: [x[1] - ops.exp(x[0]), x[2] - ops.exp(x[1])],
    lb=0, ub=[100, 100, 10],
    f_star=0.518163274182, x_star=[0.184126487923, 1.2021678732, 3.3273223226])
_hs(71, [1, 5, 5, 1], lambda x, ops: x[0] * x[3] * (x[0] + x[1] + x[2]) + x[2],
    eq=lambda x, ops: [x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2 - 40],
    ineq=lambda x, ops: [x[0] * x[1] * x[2] * x[3] - 25], lb=1, ub=5,
    f_star=17.0140172892, x_star=[1, 4.74299963726, 3.82114998418, 1.37940829317],
    lam_star={"eq": [-0.1614685668], "ineq": [0.5522936601], "z": [1.0878712287, 0, 0, 0]})
_hs(72, [1, 1, 1, 1], lambda x, ops: 1 + x[0] + x[1] + x[2] + x[3],
    ineq=lambda x, ops: [0.0401 - 4 / x[0] - 2.25 / x[1] - 1 / x[2] - 0.25 / x[3],
                         0.010085 - 0.16 / x[0] - 0.36 / x[1] - 0.64 / x[2] - 0.64 / x[3]],
    lb=0.001, ub=[4e5, 3e5, 2e5, 1e5],
    f_star=727.679357790, x_star=[193.407427272, 179.547076032, 185.018063358, 168.706791127])
_hs(73, [1, 1, 1, 1], lambda x, ops: 24.55 * x[0] + 26.75 * x[1] + 39 * x[2] + 40.5 * x[3],
    eq=lambda x, ops: [x[0] + x[1] + x[2] + x[3] - 1],
    ineq=lambda x, ops: [
        2.3 * x[0] + 5.6 * x[1] + 11.1 * x[2] + 1.3 * x[3] - 5,
        12 * x[0] + 11.9 * x[1] + 41.8 * x[2] + 52.1 * x[3] - 21
        - 1.645 * ops.sqrt(0.28 * x[0] ** 2 + 0.19 * x[1] ** 2 + 20.5 * x[2] ** 2
                           + 0.62 * x[3] ** 2)],
    lb=0, f_star=29.8943781591, x_star=[0.635521568635, 0, 0.312701880752, 0.0517765506134])


def _hs74_75(number: int, a: float, f_star: float, x_star: list[float], notes: str = "") -> None:
    """Problems 74 and 75: they differ only in the bound ``a`` on ``x3, x4`` and ``x4 - x3``."""
    def eq(x: Any, ops: Any) -> list[Any]:
        return [1000 * ops.sin(-x[2] - 0.25) + 1000 * ops.sin(-x[3] - 0.25) + 894.8 - x[0],
                1000 * ops.sin(x[2] - 0.25) + 1000 * ops.sin(x[2] - x[3] - 0.25) + 894.8 - x[1],
                1000 * ops.sin(x[3] - 0.25) + 1000 * ops.sin(x[3] - x[2] - 0.25) + 1294.8]

    _hs(number, [0, 0, 0, 0],
        lambda x, ops: 3 * x[0] + 1e-6 * x[0] ** 3 + 2 * x[1] + 2e-6 / 3 * x[1] ** 3,
        eq=eq, ineq=lambda x, ops: _two_sided(-a, x[3] - x[2], a),
        lb=[0, 0, -a, -a], ub=[1200, 1200, a, a], f_star=f_star, x_star=x_star, notes=notes)


_hs74_75(74, 0.55, 5126.49810960,
         [679.945319851, 1026.06713261, 0.118876364493, -0.396233553203])
_hs74_75(75, 0.48, 5174.41269538,
         [776.159026586, 925.195138469, 0.0511089285384, -0.428891071462],
         notes="Schittkowski's files list f* = 5174.41288686; the refined point is feasible to "
               "1e-13 with the slightly lower value 5174.41269538 (3.7e-8 relative).")
_hs(76, [0.5, 0.5, 0.5, 0.5],
    lambda x, ops: (x[0] ** 2 + 0.5 * x[1] ** 2 + x[2] ** 2 + 0.5 * x[3] ** 2 - x[0] * x[2]
                    + x[2] * x[3] - x[0] - 3 * x[1] + x[2] - x[3]),
    ineq=lambda x, ops: [5 - x[0] - 2 * x[1] - x[2] - x[3], 4 - 3 * x[0] - x[1] - 2 * x[2] + x[3],
                         x[1] + 4 * x[2] - 1.5],
    lb=0, f_star=-103 / 22, x_star=[3 / 11, 23 / 11, 0, 6 / 11], tags=("linear",))
_hs(77, [2, 2, 2, 2, 2],
    lambda x, ops: ((x[0] - 1) ** 2 + (x[0] - x[1]) ** 2 + (x[2] - 1) ** 2 + (x[3] - 1) ** 4
                    + (x[4] - 1) ** 6),
    eq=lambda x, ops: [x[0] ** 2 * x[3] + ops.sin(x[3] - x[4]) - 2 * sqrt(2),
                       x[1] + x[2] ** 4 * x[3] ** 2 - 8 - sqrt(2)],
    f_star=0.241505128790,
    x_star=[1.16617218971, 1.1821113888, 1.38025704315, 1.50603627362, 0.610920196043])


def _hs78_eq(x: Any, ops: Any) -> list[Any]:
    return [x[0] ** 2 + x[1] ** 2 + x[2] ** 2 + x[3] ** 2 + x[4] ** 2 - 10,
            x[1] * x[2] - 5 * x[3] * x[4], x[0] ** 3 + x[1] ** 3 + 1]


_X78 = [-1.71714357039, 1.59570969018, 1.82724575293, -0.763643078184, -0.763643078184]
_hs(78, [-2, 1.5, 2, -1, -1], lambda x, ops: x[0] * x[1] * x[2] * x[3] * x[4], eq=_hs78_eq,
    f_star=-2.91970040896, x_star=_X78)
_hs(79, [2, 2, 2, 2, 2],
    lambda x, ops: ((x[0] - 1) ** 2 + (x[0] - x[1]) ** 2 + (x[1] - x[2]) ** 2
                    + (x[2] - x[3]) ** 4 + (x[3] - x[4]) ** 4),
    eq=lambda x, ops: [x[0] + x[1] ** 2 + x[2] ** 3 - 2 - 3 * sqrt(2),
                       x[1] - x[2] ** 2 + x[3] + 2 - 2 * sqrt(2), x[0] * x[4] - 2],
    f_star=0.0787768208711,
    x_star=[1.19112745631, 1.36260316496, 1.47281793151, 1.63501661917, 1.67908143617])
_B80 = np.array([2.3, 2.3, 3.2, 3.2, 3.2])
_hs(80, [-2, 2, 2, -1, -1], lambda x, ops: ops.exp(x[0] * x[1] * x[2] * x[3] * x[4]),
    eq=_hs78_eq, lb=-_B80, ub=_B80, f_star=0.0539498477703, x_star=_X78)
_hs(81, [-2, 2, 2, -1, -1],
    lambda x, ops: (ops.exp(x[0] * x[1] * x[2] * x[3] * x[4])
                    - 0.5 * (x[0] ** 3 + x[1] ** 3 + 1) ** 2),
    eq=_hs78_eq, lb=-_B80, ub=_B80, f_star=0.0539498477703, x_star=_X78)


def _hs83_ineq(x: Any, ops: Any) -> list[Any]:
    g1 = 85.334407 + 0.0056858 * x[1] * x[4] + 0.0006262 * x[0] * x[3] - 0.0022053 * x[2] * x[4]
    g2 = 80.51249 + 0.0071317 * x[1] * x[4] + 0.0029955 * x[0] * x[1] + 0.0021813 * x[2] ** 2
    g3 = 9.300961 + 0.0047026 * x[2] * x[4] + 0.0012547 * x[0] * x[2] + 0.0019085 * x[2] * x[3]
    return [*_two_sided(0, g1, 92), *_two_sided(90, g2, 110), *_two_sided(20, g3, 25)]


_hs(83, [78, 33, 27, 27, 27],
    lambda x, ops: 5.3578547 * x[2] ** 2 + 0.8356891 * x[0] * x[4] + 37.293239 * x[0] - 40792.141,
    ineq=_hs83_ineq, lb=[78, 33, 27, 27, 27], ub=[102, 45, 45, 45, 45],
    f_star=-30665.5386718, x_star=[78, 33, 29.9952560257, 45, 36.7758129058],
    notes="Colville's problem 3 / Himmelblau's problem 11.")

# ---------------------------------------------------------------- problems 100-118
_hs(100, [1, 2, 0, 4, 0, 1, 1],
    lambda x, ops: ((x[0] - 10) ** 2 + 5 * (x[1] - 12) ** 2 + x[2] ** 4 + 3 * (x[3] - 11) ** 2
                    + 10 * x[4] ** 6 + 7 * x[5] ** 2 + x[6] ** 4 - 4 * x[5] * x[6] - 10 * x[5]
                    - 8 * x[6]),
    ineq=lambda x, ops: [
        127 - 2 * x[0] ** 2 - 3 * x[1] ** 4 - x[2] - 4 * x[3] ** 2 - 5 * x[4],
        282 - 7 * x[0] - 3 * x[1] - 10 * x[2] ** 2 - x[3] + x[4],
        196 - 23 * x[0] - x[1] ** 2 - 6 * x[5] ** 2 + 8 * x[6],
        -4 * x[0] ** 2 - x[1] ** 2 + 3 * x[0] * x[1] - 2 * x[2] ** 2 - 5 * x[5] + 11 * x[6]],
    f_star=680.630057374,
    x_star=[2.33049937288, 1.9513723729, -0.477541392389, 4.36572623366, -0.624486970527,
            1.03813101861, 1.59422671161])


def _hs104_f(x: Any, ops: Any) -> Any:
    return 0.4 * (x[0] / x[6]) ** 0.67 + 0.4 * (x[1] / x[7]) ** 0.67 + 10 - x[0] - x[1]


def _hs104_ineq(x: Any, ops: Any) -> list[Any]:
    return [1 - 0.0588 * x[4] * x[6] - 0.1 * x[0],
            1 - 0.0588 * x[5] * x[7] - 0.1 * x[0] - 0.1 * x[1],
            1 - 4 * x[2] / x[4] - 2 / (x[2] ** 0.71 * x[4]) - 0.0588 * x[6] / x[2] ** 1.3,
            1 - 4 * x[3] / x[5] - 2 / (x[3] ** 0.71 * x[5]) - 0.0588 * x[7] / x[3] ** 1.3,
            *_two_sided(1, _hs104_f(x, ops), 4.2)]


_hs(104, [6, 3, 0.4, 0.2, 6, 6, 1, 0.5], _hs104_f, ineq=_hs104_ineq, lb=0.1, ub=10,
    f_star=3.95116344010,
    x_star=[6.46511402837, 2.23270864799, 0.667397491287, 0.5957564229, 5.93267567791,
            5.52723456498, 1.0133220089, 0.400668229126])
_hs(106, [5000, 5000, 5000, 200, 350, 150, 225, 425], lambda x, ops: x[0] + x[1] + x[2],
    ineq=lambda x, ops: [
        1 - 0.0025 * (x[3] + x[5]), 1 - 0.0025 * (x[4] + x[6] - x[3]), 1 - 0.01 * (x[7] - x[4]),
        x[0] * x[5] - 833.33252 * x[3] - 100 * x[0] + 83333.333,
        x[1] * x[6] - 1250 * x[4] - x[1] * x[3] + 1250 * x[3],
        x[2] * x[7] - 1250000 - x[2] * x[4] + 2500 * x[4]],
    lb=[100, 1000, 1000, 10, 10, 10, 10, 10], ub=[10000, 10000, 10000, 1000, 1000, 1000, 1000,
                                                  1000],
    f_star=7049.24802053,
    x_star=[579.306684425, 1359.97066805, 5109.97066805, 182.017699581, 295.601173278,
            217.982300419, 286.416526303, 395.601173278],
    notes="Badly scaled.  Some listings quote f* = 7049.3309, from an inaccurate solution; the "
          "minimum of the problem as stated is 7049.24802 (Schittkowski's later collections, "
          "CUTEst, and the CEC 2006 problem g10).")


def _hs108_ineq(x: Any, ops: Any) -> list[Any]:
    return [1 - x[2] ** 2 - x[3] ** 2, 1 - x[8] ** 2, 1 - x[4] ** 2 - x[5] ** 2,
            1 - x[0] ** 2 - (x[1] - x[8]) ** 2, 1 - (x[0] - x[4]) ** 2 - (x[1] - x[5]) ** 2,
            1 - (x[0] - x[6]) ** 2 - (x[1] - x[7]) ** 2,
            1 - (x[2] - x[4]) ** 2 - (x[3] - x[5]) ** 2,
            1 - (x[2] - x[6]) ** 2 - (x[3] - x[7]) ** 2, 1 - x[6] ** 2 - (x[7] - x[8]) ** 2,
            x[0] * x[3] - x[1] * x[2], x[2] * x[8], -x[4] * x[8], x[4] * x[7] - x[5] * x[6]]


_hs(108, np.ones(9),
    lambda x, ops: -0.5 * (x[0] * x[3] - x[1] * x[2] + x[2] * x[8] - x[4] * x[8] + x[4] * x[7]
                           - x[5] * x[6]),
    ineq=_hs108_ineq, lb=[-INF] * 8 + [0],
    f_star=-sqrt(3) / 2, tags=("nonconvex",),
    x_local=[[0.5, 0.4023506962676, 0.3437714530257, 0.9390533467725, -0.3437714530257,
              0.9390533467725, -0.5, 0.4023506962676, 1.0]],
    x_opt=[0.8841292, 0.4672425, 0.03742076, 0.9992996, 0.8841292, 0.4672424, 0.03742076,
           0.9992996, 0],
    notes=_NOT_UNIQUE.format("the largest hexagon of diameter 1: any rotation/reflection") +
    "  x_opt is the book's x* (7 digits).  From x0 IPOPT reaches a local minimizer with "
    "f = -0.6749814429.")


def _hs110_f(x: Any, ops: Any) -> Any:
    prod = x[0]
    for i in range(1, 10):
        prod = prod * x[i]
    return sum(ops.log(x[i] - 2) ** 2 + ops.log(10 - x[i]) ** 2 for i in range(10)) - prod ** 0.2


_hs(110, np.full(10, 9.0), _hs110_f, lb=2.001, ub=9.999,
    f_star=-45.7784697074, x_star=np.full(10, 9.35026583307))


def _hs113_f(x: Any, ops: Any) -> Any:
    return (x[0] ** 2 + x[1] ** 2 + x[0] * x[1] - 14 * x[0] - 16 * x[1] + (x[2] - 10) ** 2
            + 4 * (x[3] - 5) ** 2 + (x[4] - 3) ** 2 + 2 * (x[5] - 1) ** 2 + 5 * x[6] ** 2
            + 7 * (x[7] - 11) ** 2 + 2 * (x[8] - 10) ** 2 + (x[9] - 7) ** 2 + 45)


def _hs113_ineq(x: Any, ops: Any) -> list[Any]:
    return [105 - 4 * x[0] - 5 * x[1] + 3 * x[6] - 9 * x[7],
            -10 * x[0] + 8 * x[1] + 17 * x[6] - 2 * x[7],
            8 * x[0] - 2 * x[1] - 5 * x[8] + 2 * x[9] + 12,
            -3 * (x[0] - 2) ** 2 - 4 * (x[1] - 3) ** 2 - 2 * x[2] ** 2 + 7 * x[3] + 120,
            -5 * x[0] ** 2 - 8 * x[1] - (x[2] - 6) ** 2 + 2 * x[3] + 40,
            -0.5 * (x[0] - 8) ** 2 - 2 * (x[1] - 4) ** 2 - 3 * x[4] ** 2 + x[5] + 30,
            -x[0] ** 2 - 2 * (x[1] - 2) ** 2 + 2 * x[0] * x[1] - 14 * x[4] + 6 * x[5],
            3 * x[0] - 6 * x[1] - 12 * (x[8] - 8) ** 2 + 7 * x[9]]


_hs(113, [2, 3, 5, 5, 1, 2, 7, 3, 6, 10], _hs113_f, ineq=_hs113_ineq,
    f_star=24.3062090682,
    x_star=[2.17199637126, 2.3636829737, 8.77392573848, 5.09598448795, 0.990654764964,
            1.43057397894, 1.32164420816, 9.82872580789, 8.2800916701, 8.37592666392])


def _hs118_f(x: Any, ops: Any) -> Any:
    return sum(2.3 * x[3 * k] + 1e-4 * x[3 * k] ** 2 + 1.7 * x[3 * k + 1]
               + 1e-4 * x[3 * k + 1] ** 2 + 2.2 * x[3 * k + 2] + 1.5e-4 * x[3 * k + 2] ** 2
               for k in range(5))


def _hs118_ineq(x: Any, ops: Any) -> list[Any]:
    rows = []
    for j in range(1, 5):  # ramping limits between consecutive periods
        for i, hi in enumerate((6, 7, 6)):
            rows += _two_sided(-7, x[3 * j + i] - x[3 * j + i - 3], hi)
    demand = (60, 50, 70, 85, 100)
    rows += [x[3 * k] + x[3 * k + 1] + x[3 * k + 2] - demand[k] for k in range(5)]
    return rows


_hs(118, [20, 55, 15] + [20, 60, 20] * 4, _hs118_f, ineq=_hs118_ineq,
    lb=[8, 43, 3] + [0] * 12, ub=[21, 57, 16] + [90, 120, 60] * 4,
    f_star=664.82045, x_star=[8, 49, 3, 1, 56, 0, 1, 63, 6, 3, 70, 12, 5, 77, 18],
    tags=("linear",))
