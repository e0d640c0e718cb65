"""sqpkit: Sequential Quadratic Programming with pluggable QP backends.

Solves ``min f(x)`` subject to equality, inequality (scipy's ``'ineq'``: ``fun(x) >= 0``),
two-sided and bound constraints, with a scipy-compatible :func:`minimize` and a reusable
:class:`SQP` solver for repeated solves (model predictive control).
"""

from __future__ import annotations

from .exceptions import BackendNotFoundError, ProblemDefinitionError, SQPError, UserFunctionError
from .hessian import (BFGS, SR1, BlockBFGS, Exact, HessianApproximation, HessianStrategy,
                      convexify)
from .kkt import KKTMeasure, kkt_residuals
from .lbfgs import LBFGS
from .options import InvalidOptionError, SQPOptions
from .problem import Problem
from .qp import DEFAULT_BACKEND, QPBackend, available_backends
from .result import SQPResult, Status
from .scipy_compat import ScipyOptionWarning, minimize
from .solver import SQP, SQPState
from .state import WarmStart

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "minimize",
    "Problem",
    "SQP",
    "SQPOptions",
    "SQPResult",
    "SQPState",
    "WarmStart",
    "Status",
    "BFGS",
    "SR1",
    "Exact",
    "BlockBFGS",
    "LBFGS",
    "HessianStrategy",
    "HessianApproximation",
    "convexify",
    "kkt_residuals",
    "KKTMeasure",
    "available_backends",
    "DEFAULT_BACKEND",
    "QPBackend",
    "SQPError",
    "ProblemDefinitionError",
    "UserFunctionError",
    "BackendNotFoundError",
    "InvalidOptionError",
    "ScipyOptionWarning",
]
