"""bench: the solver comparison bench of sqpkit (problem sets x solver configurations).

Run ``python -m bench run`` (or ``sqpkit-bench run``) to measure, ``python -m bench report`` to
write the markdown report and figures; see ``bench/README.md``.

Importing this package pins the BLAS/OpenMP thread pools to one thread (environment variables,
effective when set before NumPy is first imported, as with ``python -m bench``, and in every
worker process the bench starts); see :func:`bench.environment.pin_threads`.
"""

from __future__ import annotations

from .environment import pin_threads

pin_threads()

__version__ = "0.1.0"

__all__ = ["__version__", "pin_threads"]
