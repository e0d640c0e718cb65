"""A catalogue of nonlinear programs with known optima, for tests and benchmarks.

Hock-Schittkowski problems (tag ``'hs'``), classic ones (Rosenbrock, Maratos, ...), infeasible
and degenerate ones.  Each :class:`TestProblem` gives scipy-style callables
(:meth:`TestProblem.scipy_kwargs`, exact derivatives via CasADi) and a CasADi NLP
(:meth:`TestProblem.casadi_nlp`).  Importing this package does not import CasADi, nor any other
part of sqpkit.  :mod:`sqpkit.testing.cutest` holds middle-size CUTEst problems (100 < n <= 2000)
written from their formulations, with analytic sparse derivatives.

Examples
--------
>>> from sqpkit import testing
>>> p = testing.get("hs071")
>>> kw = p.scipy_kwargs(jac="analytic")            # doctest: +SKIP
>>> sorted(q.name for q in testing.select("equality", exclude="inequality"))[:3]
['degenerate_duplicate_eq', 'hs006', 'hs007']
"""

from __future__ import annotations

from . import classic, cutest, hs  # noqa: F401  (registers the problems; cutest: its own set)
from .catalogue import (
    DERIVED_TAGS,
    INF,
    KNOWN_TAGS,
    NUMPY_OPS,
    PROBLEMS,
    STRUCTURE_TAGS,
    TestProblem,
    casadi_ops,
    get,
    hs_problems,
    register,
    select,
)

__all__ = [
    "DERIVED_TAGS",
    "INF",
    "KNOWN_TAGS",
    "NUMPY_OPS",
    "PROBLEMS",
    "STRUCTURE_TAGS",
    "TestProblem",
    "casadi_ops",
    "cutest",
    "get",
    "hs_problems",
    "register",
    "select",
]
