"""Exceptions raised by dmpc.

Misuse (a bad configuration, an invalid graph) raises at once with a message that names the
argument; numerical trouble in a local solve never raises: it is reported in the run log and the
robot falls back to its shifted previous plan (see :mod:`dmpc.controller`).
"""

from __future__ import annotations

__all__ = ["DMPCError", "ConfigError", "GraphError"]


class DMPCError(Exception):
    """Base class of every exception dmpc raises on purpose."""


class ConfigError(DMPCError, ValueError):
    """A scenario or controller setting is invalid; the message names the setting."""


class GraphError(ConfigError):
    """The communication graph is invalid (shape, self loop, follower cut off from the leader)."""
