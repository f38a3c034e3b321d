"""Avoidance parts: the tau_o of (5). One implementation a module, registered by name."""

from __future__ import annotations

from .base import Avoidance, NoAvoidance

REGISTRY: dict[str, type[Avoidance]] = {"none": NoAvoidance}


def register(cls: type[Avoidance]) -> type[Avoidance]:
    """Class decorator: make an avoidance method available under ``cls.name``."""
    REGISTRY[cls.name] = cls
    return cls


def choices() -> list[str]:
    """Registered avoidance names."""
    return sorted(REGISTRY)


from . import gradient_flow  # noqa: E402,F401  (registers "gradient-flow")
from . import potential_field  # noqa: E402,F401  (registers "potential-field")
from . import null_space  # noqa: E402,F401  (registers "null-space")
from . import cbf_qp  # noqa: E402,F401  (registers "cbf-qp")

__all__ = ["Avoidance", "NoAvoidance", "REGISTRY", "register", "choices"]
