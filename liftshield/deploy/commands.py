"""The deploy package's `liftshield` commands: the secured site (site_commands.py) and the model
registry with its promotion gate (registry_commands.py)."""

from __future__ import annotations

from . import registry_commands, site_commands


def register(sub) -> None:
    site_commands.register(sub)
    registry_commands.register(sub)
