"""Physics: the plant and its delayed loop, delay profiles, operator inputs, and the MuJoCo device loop."""

from __future__ import annotations

from typing import Any

__all__ = ["mass_matrix"]


def __getattr__(name: str) -> Any:
    """``mass_matrix`` (``devices3.mass_matrix``: a device model's joint-space inertia), imported on first use so
    that importing a light module of this package does not import MuJoCo."""
    if name == "mass_matrix":
        from testbed.physics.devices3 import mass_matrix

        return mass_matrix
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
