"""Control parameterisations of the minimum-time OCP, interchangeable by name.

The registry :data:`FRONT_ENDS` ``{name: class}``: a new front end is one module (a
:class:`~wb_ocp.front_ends.base.FrontEnd` subclass with its ``Options`` and ``Decision``) plus one
line here, or :func:`register`. Problem files, solution files, the CLI and the orchestrator all
ask this registry; nothing else names a front end.
"""

from __future__ import annotations

from typing import Any

from ..errors import ProblemError
from .bang_bang import BangBang
from .base import FrontEnd, FrontEndResult
from .ramped_sinusoid import RampedSinusoid
from .s_curve import SCurve

FRONT_ENDS: dict[str, type[FrontEnd]] = {
    BangBang.name: BangBang, RampedSinusoid.name: RampedSinusoid, SCurve.name: SCurve,
}


def register(cls: type[FrontEnd]) -> type[FrontEnd]:
    """Register a front-end class under its ``name``."""
    FRONT_ENDS[cls.name] = cls
    return cls


def get_front_end(front_end: Any, **options: Any) -> FrontEnd:
    """A front end from a name (with options) or an instance (options must then be empty)."""
    if isinstance(front_end, FrontEnd):
        if options:
            raise ProblemError("front_end: options cannot be given with a front-end instance")
        return front_end
    return front_end_class(front_end)(**options)


def front_end_class(name: Any, key: str = "front_end") -> type[FrontEnd]:
    """The registered class of ``name``; an unknown name is a :class:`ProblemError` listing the valid ones."""
    if not isinstance(name, str) or name not in FRONT_ENDS:
        raise ProblemError(f"{key}: unknown front end {name!r}; valid: {', '.join(sorted(FRONT_ENDS))}")
    return FRONT_ENDS[name]


__all__ = ["FrontEnd", "FrontEndResult", "BangBang", "RampedSinusoid", "SCurve", "FRONT_ENDS", "get_front_end",
           "front_end_class", "register"]
