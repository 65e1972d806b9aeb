"""Errors the CLI turns into one line and exit code 2 (usage or configuration problems)."""

from __future__ import annotations

from .sim.config import ConfigError
from .sim.faults import FaultError


class UsageError(ValueError):
    """A bad flag, file or combination, phrased as one line naming what is wrong."""


USER_ERRORS = (UsageError, ConfigError, FaultError)
