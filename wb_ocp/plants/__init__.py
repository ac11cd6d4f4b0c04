"""Plant models: the Plant interface, LTI plants, the linear and nonlinear wire bonder.

:func:`from_spec` rebuilds any plant from the dict its ``spec()`` returns (solution files).
"""

from __future__ import annotations

from typing import Any

from ..errors import ProblemError
from ..validation import integer
from .base import Plant, RigidBody
from .lagrangian import LagrangianSystem
from .linear import LinearWireBonder
from .lti import MAX_ROBUST_ORDER, LTIPlant, TwoMassPlant
from .slider_crank import NonlinearWireBonder

#: The plant registry ``{kind: class}``: problem files (``[plant] kind``) and solution files (plant
#: specs) both build plants through it. A new plant kind is one module plus one line here (or
#: :func:`register_plant`): a :class:`Plant` subclass with ``from_spec`` and ``from_table``.
PLANTS: dict[str, type[Plant]] = {
    cls.kind: cls for cls in (LinearWireBonder, NonlinearWireBonder, LTIPlant, TwoMassPlant)
}


def register_plant(cls: type[Plant]) -> type[Plant]:
    """Register a plant class under its ``kind`` (usable as a decorator)."""
    PLANTS[cls.kind] = cls
    return cls


def plant_class(kind: Any, key: str = "plant.kind", what: str = "value") -> type[Plant]:
    """The registered class of ``kind``; an unknown kind is a :class:`ProblemError` naming the valid ones."""
    if not isinstance(kind, str) or kind not in PLANTS:
        raise ProblemError(f"{key}: unknown {what} {kind!r}; valid: {', '.join(PLANTS)}")
    return PLANTS[kind]


def from_spec(spec: dict[str, Any]) -> Plant:
    """Rebuild a plant from ``plant.spec()``; a malformed spec is a :class:`ProblemError`."""
    if not isinstance(spec, dict) or "kind" not in spec:
        raise ProblemError("plant spec: expected a table with a 'kind' key")
    cls = plant_class(spec["kind"], what="kind")
    try:
        plant = cls.from_spec(spec)
        robust = integer("robust_order", spec.get("robust_order", 0), 0, MAX_ROBUST_ORDER)
    except KeyError as exc:
        raise ProblemError(f"plant spec ({cls.kind}): missing key {exc.args[0]!r}") from None
    except (TypeError, ValueError) as exc:
        raise ProblemError(f"plant spec ({cls.kind}): {exc}") from None
    return plant.robustified(robust)


def from_table(table: dict[str, Any], section: str = "plant") -> Plant:
    """Build a plant from a TOML ``[plant]`` table (default kind: the linear wire bonder)."""
    return plant_class(table.get("kind", LinearWireBonder.kind), f"{section}.kind").from_table(table, section)


def convert(plant: Plant, kind: str, start: float | None = None, end: float | None = None) -> Plant:
    """The same machine as a plant of another kind (CLI ``--plant linear|nonlinear``).

    Nonlinear -> linear is :meth:`~NonlinearWireBonder.linear_model`: the inertia averaged over ``[start, end]`` (or
    over the whole operating range without a move); linear -> nonlinear keeps the machine
    parameters (the inertia factor is then replaced by the geometry). Scales and the
    amplifier lag carry over.
    """
    aliases = {"linear": "wire-bonder-linear", "nonlinear": "wire-bonder-nonlinear"}
    kind = aliases.get(kind, kind)
    if kind == plant.kind:
        return plant
    if kind not in ("wire-bonder-linear", "wire-bonder-nonlinear") or not isinstance(
            plant, (LinearWireBonder, NonlinearWireBonder)):
        raise ProblemError(f"plant: cannot convert a {plant.kind!r} plant to {kind!r}; valid: linear, nonlinear "
                           "(wire-bonder plants only)")
    if kind == "wire-bonder-nonlinear":
        return NonlinearWireBonder(plant.params, plant.amplifier_lag, **plant.scales)
    if start is None or end is None:
        start, end = plant.position_range()
    return plant.linear_model(start, end)


__all__ = [
    "Plant", "RigidBody", "LTIPlant", "TwoMassPlant", "LinearWireBonder", "NonlinearWireBonder",
    "LagrangianSystem", "from_spec", "from_table", "convert", "PLANTS", "register_plant",
    "plant_class",
]
