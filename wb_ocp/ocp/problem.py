"""What the user asks for: a move (thesis section 6.1) and a problem bundling plant, move and method."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ProblemError
from ..params import THESIS_MACHINE
from ..validation import file_stem, finite, integer, nonnegative, positive
from .solvers import CHECKS, SOLVERS

SCENARIO_KEYS = ("omega_scale", "zeta_scale", "inertia_scale", "damping_scale")
#: Smallest move amplitude ``|end - start|`` (plant position units, rad or m; 0 is allowed for a move between
#: states). The NLP meets the end state to IPOPT's default tolerance ``solver.tol = 1e-10`` in these units,
#: so a move 100 times that is hit to 1 %; below it the NLP fails (measured on the wire bonder: 1e-9 rad
#: solves, 1e-10 rad exceeds the iteration limit, 1e-13 rad is "infeasible").
MIN_AMPLITUDE = 1e-8


@dataclass(frozen=True)
class Move:
    """A point-to-point move of the plant's position coordinate.

    Attributes
    ----------
    start, end : positions in the plant's units (rad for the wire bonder, m for force plants)
    torque_limit : input limit |u| <= torque_limit (N*m, or N for a force-driven plant)
    vibration_limit : residual tip-acceleration limit used to judge the result, m/s^2
    vibration_budget : if set, the design may leave up to this residual tip-acceleration
        amplitude (m/s^2) instead of ending exactly at rest, which shortens the move
    terminal_velocity : if set, arrive moving at this constant velocity (position units/s)
        instead of at rest (the thesis's "search velocity" future work)
    start_state, end_state : full state vectors (for ``lti`` plants); override start/end rest
    name : label used in reports and file names
    drive_rate_hz : if set, the drive's sample rate (Hz): the command is designed piecewise
        constant on the grid ``k / drive_rate_hz`` (zero-order hold, what the drive plays) and the
        move time is a whole number of samples
    torque_reserve : fraction of ``torque_limit`` kept out of the design for the feedback loop
        (``0 <= torque_reserve < 1``); the design uses :attr:`design_torque_limit`
    """

    start: float
    end: float
    torque_limit: float = THESIS_MACHINE.torque_limit
    vibration_limit: float = THESIS_MACHINE.vibration_limit
    vibration_budget: float | None = None
    terminal_velocity: float | None = None
    start_state: tuple[float, ...] | None = None
    end_state: tuple[float, ...] | None = None
    name: str = ""
    drive_rate_hz: float | None = None
    torque_reserve: float = 0.0

    def __post_init__(self) -> None:
        file_stem("move.name", self.name, allow_empty=True)  # it names a cycle's solution file
        finite("move.start", self.start)
        finite("move.end", self.end)
        positive("move.torque_limit", self.torque_limit)
        positive("move.vibration_limit", self.vibration_limit)
        if self.vibration_budget is not None:
            positive("move.vibration_budget", self.vibration_budget)
        if self.terminal_velocity is not None:
            finite("move.terminal_velocity", self.terminal_velocity)
        if self.drive_rate_hz is not None:
            positive("move.drive_rate_hz", self.drive_rate_hz)
        reserve = finite("move.torque_reserve", self.torque_reserve)
        if not 0.0 <= reserve < 1.0:
            raise ProblemError(f"move.torque_reserve: must be in [0, 1), got {self.torque_reserve!r}")
        for key in ("start_state", "end_state"):
            v = getattr(self, key)
            if v is not None and (isinstance(v, (str, bytes, dict)) or not hasattr(v, "__iter__")):
                raise ProblemError(f"move.{key}: expected a list of numbers (one per state), got "
                                   f"{type(v).__name__} {v!r}")
            if v is not None:
                object.__setattr__(self, key, tuple(finite(f"move.{key}[{i}]", x) for i, x in enumerate(v)))
        if self.start == self.end and not self.terminal_velocity and self.start_state == self.end_state:
            raise ProblemError(f"move.end: must differ from move.start (both {self.start:g})")
        if 0.0 < self.amplitude < MIN_AMPLITUDE:
            raise ProblemError(f"move.end: the move |end - start| = {self.amplitude:.3g} is below the smallest valid "
                               f"amplitude {MIN_AMPLITUDE:g} (rad or m; 100 x the solver's end-state tolerance)")

    @property
    def design_torque_limit(self) -> float:
        """The input limit the design may use: ``torque_limit * (1 - torque_reserve)``."""
        return self.torque_limit * (1.0 - self.torque_reserve)

    @property
    def direction(self) -> float:
        return 1.0 if self.end >= self.start else -1.0

    @property
    def amplitude(self) -> float:
        return abs(self.end - self.start)

    def replace(self, **changes: Any) -> "Move":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> "Move":
        return cls(**d)


def validate_scenarios(scenarios: Any) -> tuple[dict[str, float], ...]:
    """Check a list of scenario dicts ``{omega_scale: 1.05, ...}``; returns them frozen-ish."""
    if scenarios is None:
        return ()
    out = []
    for i, sc in enumerate(scenarios):
        if not isinstance(sc, dict):
            raise ProblemError(f"scenarios[{i}]: expected a table of scales, got {sc!r}")
        for k, v in sc.items():
            if k not in SCENARIO_KEYS:
                raise ProblemError(f"scenarios[{i}]: unknown key {k!r}; valid: {', '.join(SCENARIO_KEYS)}")
            positive(f"scenarios[{i}].{k}", v)
        out.append({k: float(v) for k, v in sc.items()})
    return tuple(out)


@dataclass(frozen=True)
class SolverOptions:
    """NLP solver settings: ``name`` from the solver registry (:mod:`wb_ocp.ocp.solvers`; IPOPT),
    ``tol`` its tolerance, ``max_iter`` its iteration cap, ``print_level`` the solver's log (0-12;
    the CLI prints it on stderr), ``options`` extra solver options. Checked at construction
    (:data:`~wb_ocp.ocp.solvers.CHECKS`): IPOPT's file options (``output_file``,
    ``option_file_name``, ...) are refused, the others tried on IPOPT; errors name the key."""

    name: str = "ipopt"
    tol: float = 1e-10
    max_iter: int = 3000
    print_level: int = 0
    options: dict[str, Any] = field(default_factory=dict, hash=False, compare=False)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or self.name not in SOLVERS:
            raise ProblemError(f"solver.name: unknown solver {self.name!r}; valid: {', '.join(SOLVERS)}")
        positive("solver.tol", self.tol)
        if isinstance(self.max_iter, bool) or not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ProblemError(f"solver.max_iter: must be an integer >= 1, got {self.max_iter!r}")
        integer("solver.print_level", self.print_level, 0, 12)
        CHECKS[self.name](self.options)  # file options refused, the rest tried on the solver now


def boundary_states(plant: Any, move: Move) -> tuple[np.ndarray, np.ndarray]:
    """Start and end states of ``move`` on ``plant`` (robust copies included)."""
    x0 = plant.rest_state(move.start)
    if move.terminal_velocity:
        xf = plant.moving_state(move.end, move.terminal_velocity)
    else:
        xf = plant.rest_state(move.end)
    for key, given, default in (("start_state", move.start_state, x0), ("end_state", move.end_state, xf)):
        if given is not None:
            g = np.asarray(given, float)
            nb = len(g)
            if nb not in (plant.nx, default.size) or nb > plant.nx:
                raise ProblemError(f"move.{key}: expected {plant.nx} values, got {nb}")
            if nb < plant.nx:  # robust copies rest at the flexible output
                g = np.concatenate([g, default[nb:]])
            if key == "start_state":
                x0 = g
            else:
                xf = g
    return x0, xf


def end_input(plant: Any, move: Move) -> float:
    """Input after the move: the hold input at the end, or what keeps a terminal-velocity move going."""
    if move.terminal_velocity:
        return plant.moving_input(move.end, move.terminal_velocity)
    return plant.hold_input(move.end)


@dataclass
class Problem:
    """A complete design problem, as a TOML problem file describes it.

    Attributes
    ----------
    plant : nominal design plant (without robust copies; ``robust`` adds them)
    move : the move (for a cycle problem: the first move; see ``cycle``)
    front_end : front-end name; ``front_end_options`` its options
    robust : robust order (thesis eq. 6.26)
    scenarios : extra plant scenarios sharing the command (scale dicts)
    robustness : a :class:`~wb_ocp.ocp.box.Box` (``[robustness] box``): robust over the whole box by
        scenario exchange (:mod:`wb_ocp.robustness`), or ``None``
    transcription, solver : settings
    evaluation_plant : plant the result is judged on (default: the design plant)
    cycle : the bond cycle, if the file has a ``[cycle]`` table
    source : file it was loaded from
    """

    plant: Any
    move: Move
    front_end: str = "bang-bang"
    front_end_options: dict[str, Any] = field(default_factory=dict)
    robust: int = 0
    scenarios: tuple[dict[str, float], ...] = ()
    transcription: Any = None
    robustness: Any = None
    solver: SolverOptions = field(default_factory=SolverOptions)
    evaluation_plant: Any = None
    cycle: Any = None
    source: str = ""


@dataclass(frozen=True)
class Cycle:
    """A closed bond cycle (thesis section 3.1.1, Table 7.7): moves between waypoints plus a fixed dwell.

    Attributes
    ----------
    waypoints : positions in plant units (rad), first == last for a closed cycle
    names : one name per move (``len(waypoints) - 1``)
    dwell_total_s : bonding, X-Y motion and ball forming per cycle (s; thesis 160.8 ms)
    moves : the moves, sharing the template's limits
    """

    waypoints: tuple[float, ...]
    names: tuple[str, ...]
    dwell_total_s: float
    moves: tuple[Move, ...]

    @classmethod
    def build(cls, waypoints: Any, names: Any = None, dwell_total_s: float = 0.1608,
              template: Move | None = None) -> "Cycle":
        wp = tuple(finite(f"cycle.waypoints[{i}]", w) for i, w in enumerate(waypoints))
        if len(wp) < 2:
            raise ProblemError("cycle.waypoints: need at least two waypoints")
        n = len(wp) - 1
        nm = tuple(str(x) for x in names) if names is not None else tuple(f"move{i + 1}" for i in range(n))
        if len(nm) != n:
            raise ProblemError(f"cycle.names: expected {n} names (one per move), got {len(nm)}")
        for i, x in enumerate(nm):  # each becomes the file name <index>_<name>.json under --out
            file_stem(f"cycle.names[{i}]", x)
        nonnegative("cycle.dwell_total", dwell_total_s)
        tmpl = template or Move(0.0, 1.0)
        moves = []
        for i in range(n):
            if wp[i] == wp[i + 1]:
                raise ProblemError(f"cycle.waypoints: move {i + 1} ({nm[i]}) has start = end = {wp[i]:g}")
            moves.append(dataclasses.replace(tmpl, start=wp[i], end=wp[i + 1], name=nm[i],
                                             start_state=None, end_state=None))
        return cls(wp, nm, float(dwell_total_s), tuple(moves))

    @property
    def closed(self) -> bool:
        return abs(self.waypoints[0] - self.waypoints[-1]) < 1e-12
