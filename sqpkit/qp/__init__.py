"""QP subproblems: backends by name, answer checks, fallback, elastic mode."""

from .base import QPAnswer, QPBackend, QPData, acceptable, check_answer
from .registry import DEFAULT_BACKEND, FALLBACK_ORDER, available_backends, make_backend
from .subproblem import QPSubproblemSolver, SubproblemResult

__all__ = [
    "QPData",
    "QPAnswer",
    "QPBackend",
    "check_answer",
    "acceptable",
    "available_backends",
    "make_backend",
    "DEFAULT_BACKEND",
    "FALLBACK_ORDER",
    "QPSubproblemSolver",
    "SubproblemResult",
]
