"""The front-end interface: a control parameterisation of the minimum-time OCP, as a complete plugin.

A front end is one module with one :class:`FrontEnd` subclass that declares everything about it:

* ``name`` -- its registry name (TOML ``[front_end] kind``, ``--front-end``);
* ``Options`` -- a frozen dataclass of its options, each an :func:`option` with a help text; the TOML
  parser, the CLI help and :meth:`FrontEnd.options` all read it, and it validates on construction;
* ``Decision`` -- a frozen :class:`~wb_ocp.solution.Decision` subclass: its decision values, how they
  are stored in files and checked against the command;
* :meth:`FrontEnd.design` -- the OCP of a :class:`~wb_ocp.ocp.context.DesignContext` with this
  parameterisation, returning a :class:`FrontEndResult` (the orchestrator, :mod:`wb_ocp.design`,
  turns it into the immutable :class:`~wb_ocp.solution.Solution`);
* :meth:`FrontEnd.seed` -- what of a previous solution (a warm start) it can start from;
* :meth:`FrontEnd.resolve` -- optionally, a fast re-solve of a nearby move (bang-bang: Newton).

Register it with one line in :mod:`wb_ocp.front_ends` (or :func:`~wb_ocp.front_ends.register`).
"""

from __future__ import annotations

import dataclasses
from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..solution import Decision, RawDecision

if TYPE_CHECKING:
    from ..ocp.context import DesignContext
    from ..ocp.problem import Move
    from ..plants.base import Plant
    from ..solution import Solution


def option(default: Any, help: str) -> Any:
    """A front-end option: its default and a one-line help text (read by ``--help`` and the docs)."""
    return field(default=default, metadata={"help": help})


@dataclass(frozen=True)
class NoOptions:
    """A front end without options."""


@dataclass(frozen=True)
class FrontEndResult:
    """What a front end's design returns; the orchestrator adds plant, move, stats and problem.

    Attributes
    ----------
    status : "optimal", "grid", "newton", or the solver's return status
    command : the designed command
    decision : the front end's typed decision values
    node_times_s, node_states : (K+1,), (K+1, nx) node trajectory of the nominal scenario
    checks : optimality checks
    stats : statistics the front end measured itself (a re-solve without the NLP); the orchestrator
        otherwise records the NLP stages
    """

    status: str
    command: Command
    decision: Decision
    node_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    node_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    checks: dict[str, Any] = field(default_factory=dict)
    stats: dict[str, Any] = field(default_factory=dict)


class FrontEnd(ABC):
    """Base class of the control parameterisations (bang-bang, ramped sinusoid, S-curve, ...)."""

    #: registry name, as in TOML ``[front_end] kind`` and ``--front-end``
    name: ClassVar[str] = ""
    #: the options dataclass (fields made with :func:`option`; ``__post_init__`` validates)
    Options: ClassVar[type] = NoOptions
    #: the decision dataclass (a :class:`~wb_ocp.solution.Decision` subclass)
    Decision: ClassVar[type[Decision]] = RawDecision
    #: whether it designs on a drive's sample grid (``move.drive_rate_hz``); others refuse such a move
    samples_on_grid: ClassVar[bool] = False

    def __init__(self, **options: Any) -> None:
        valid = [f.name for f in dataclasses.fields(self.Options)]
        unknown = sorted(set(options) - set(valid))
        if unknown:
            raise ProblemError(f"front_end: unknown option {unknown[0]!r} for {self.name!r}; "
                               f"valid: {', '.join(valid) or 'none'}")
        self.opts = self.Options(**options)

    def __getattr__(self, name: str) -> Any:
        # options read as attributes (self.harmonics): the Options dataclass is their one home
        opts = self.__dict__.get("opts")
        if opts is not None and name in opts.__dataclass_fields__:
            return getattr(opts, name)
        raise AttributeError(f"{type(self).__name__!r} has no attribute {name!r}")

    @classmethod
    def option_help(cls) -> list[tuple[str, Any, str]]:
        """``(name, default, help)`` of every option."""
        return [(f.name, f.default, f.metadata.get("help", "")) for f in dataclasses.fields(cls.Options)]

    @abstractmethod
    def design(self, ctx: "DesignContext") -> FrontEndResult:
        """Solve the minimum-time OCP of ``ctx`` with this parameterisation."""

    def seed(self, ctx: "DesignContext", warm: "Solution") -> Any:
        """The start this front end takes from a previous solution ``warm`` (the same front end, a move
        in the same direction), or ``None`` if it cannot use it. The default uses nothing."""
        return None

    def resolve(self, solution: "Solution", plant: "Plant", move: "Move") -> FrontEndResult:
        """Re-solve ``solution`` for a nearby plant and/or move without the NLP (optional)."""
        raise ProblemError(f"resolve: the {self.name!r} front end has no fast re-solve; "
                           "use solve(..., warm_start=solution)")

    def options(self) -> dict[str, Any]:
        """JSON-able options that rebuild this front end (``kind`` excluded)."""
        return {k: v for k, v in dataclasses.asdict(self.opts).items() if v is not None}

    def __repr__(self) -> str:
        opts = ", ".join(f"{k}={v!r}" for k, v in self.options().items())
        return f"{type(self).__name__}({opts})"
