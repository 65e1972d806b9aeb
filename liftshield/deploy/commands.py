"""The deploy package's `liftshield` commands: the secured site (site_commands.py) and the model
registry with its promotion gate (registry_commands.py), and deploying to live buildings
(deploy_commands.py: the controller's --registry, `liftshield deploy`)."""

from __future__ import annotations

from . import deploy_commands, registry_commands, site_commands


def register(sub) -> None:
    site_commands.register(sub)
    registry_commands.register(sub)
    deploy_commands.register(sub)
    if "controller" in sub.choices:  # its deployment flags (--registry): deploy/ wraps controller/
        deploy_commands.extend_controller(sub)
