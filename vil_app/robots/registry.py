"""The robot registry: name -> robot class (``ROBOTS.get("armar-de-sim")()``)."""

from __future__ import annotations

from vil_app.registry import Registry

ROBOTS: Registry[type] = Registry("robot")
