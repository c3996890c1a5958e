"""Errors raised by the SITL swarm.

``sitl_sim`` shares no code with ``gcs_loc`` (``docs/contracts.md`` §2), so it has its own two
classes: a bad configuration or argument is a :class:`SitlConfigError` (a ``ValueError``: the
CLI exits 2), anything that stops a running swarm is a :class:`SitlRuntimeError` (exit 1).
"""

from __future__ import annotations

__all__ = ["SitlError", "SitlConfigError", "SitlRuntimeError"]


class SitlError(Exception):
    """Base of the SITL swarm's errors."""


class SitlConfigError(SitlError, ValueError):
    """A configuration value, scenario file or command-line argument is invalid."""


class SitlRuntimeError(SitlError, RuntimeError):
    """The swarm could not start (e.g. a port is taken) or its loop thread failed."""
