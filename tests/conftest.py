"""Shared fixtures: every installed QP backend, so that one parametrised suite covers them all."""

from __future__ import annotations

import os

import pytest

os.environ.setdefault("MPLBACKEND", "Agg")

import sqpkit  # noqa: E402

#: Every QP backend installed here (the suite picks up new ones automatically).
BACKENDS = sqpkit.available_backends()


@pytest.fixture(params=BACKENDS)
def backend(request: pytest.FixtureRequest) -> str:
    return request.param
