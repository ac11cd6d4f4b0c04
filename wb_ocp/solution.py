"""The result of a design: a command you can evaluate, with the data that made it.

A :class:`Solution` owns its command (:class:`~wb_ocp.command.Command`), the design plant's
spec, the move, the front end and its typed decision values (:class:`Decision`), the design
transcription's node trajectories and the solver statistics. It is immutable: the orchestrator
(:mod:`wb_ocp.design`) builds it once. It is what solution files hold (:mod:`wb_ocp.io`), what
warm starts read, and what simulation, plots and export take.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .command import Command
from .errors import ProblemError
from .ocp.problem import Move
from .plants import from_spec

# -- typed decisions ----------------------------------------------------------------------

#: Field kinds of a decision (``metadata={"kind": ...}`` on each dataclass field).
_KINDS = ("float", "int", "str", "bool", "floats", "ints", "table", "any")


def decision_field(kind: str, default: Any = dataclasses.MISSING, optional: bool = False, help: str = "") -> Any:
    """A :class:`Decision` dataclass field: its JSON ``kind`` (one of ``_KINDS``), and whether it is
    ``optional`` (omitted from files when ``None``)."""
    if kind not in _KINDS:
        raise ValueError(f"decision field kind {kind!r}; valid: {_KINDS}")
    if optional and default is dataclasses.MISSING:
        default = None
    return field(default=default, metadata={"kind": kind, "optional": optional, "help": help})


def _convert(key: str, kind: str, v: Any) -> Any:
    def num(x: Any, integer: bool = False) -> Any:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or not math.isfinite(x):
            raise ProblemError(f"decision.{key}: expected {'an integer' if integer else 'a finite number'}, got {x!r}")
        if integer and int(x) != x:
            raise ProblemError(f"decision.{key}: expected an integer, got {x!r}")
        return int(x) if integer else float(x)

    if kind in ("float", "int"):
        return num(v, kind == "int")
    if kind in ("floats", "ints"):
        if not isinstance(v, (list, tuple)):
            raise ProblemError(f"decision.{key}: expected a list of numbers, got {type(v).__name__}")
        return tuple(num(x, kind == "ints") for x in v)
    if kind == "table":
        if not isinstance(v, dict):
            raise ProblemError(f"decision.{key}: expected a table, got {type(v).__name__}")
        return dict(v)
    expected = {"str": (str, "a string"), "bool": (bool, "true or false")}.get(kind)
    if expected is not None and not isinstance(v, expected[0]):
        raise ProblemError(f"decision.{key}: expected {expected[1]}, got {v!r}")
    return v


def _jsonable(v: Any) -> Any:
    if isinstance(v, tuple):
        return [_jsonable(x) for x in v]
    if isinstance(v, dict):
        return {k: _jsonable(x) for k, x in v.items()}
    return v


@dataclass(frozen=True)
class Decision:
    """A front end's decision values, typed: each front end declares a frozen dataclass subclass
    whose fields are :func:`decision_field` s, and checks them against its command in :meth:`validate`.

    :meth:`to_dict` and :meth:`from_dict` are the solution-file form; a decision also reads like the
    mapping it is stored as (``decision["signs"]``, ``decision.get("grid")``).
    """

    def to_dict(self) -> dict[str, Any]:
        out = {}
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            if v is None and f.metadata.get("optional"):
                continue
            out[f.name] = _jsonable(v)
        return out

    @classmethod
    def from_dict(cls, d: Any, command: Command | None = None) -> "Decision":
        """Validate a stored decision (types, unknown keys, consistency with ``command``)."""
        if not isinstance(d, dict):
            raise ProblemError(f"decision: expected a table, got {type(d).__name__}")
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ProblemError(f"decision: unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(fields))}")
        kw = {}
        for name, f in fields.items():
            if name in d:
                v = d[name]
                nullable = f.metadata.get("optional") or f.default is None
                kw[name] = None if v is None and nullable else _convert(name, f.metadata["kind"], v)
            elif f.default is dataclasses.MISSING and f.default_factory is dataclasses.MISSING:
                raise ProblemError(f"decision: missing key {name!r}")
        dec = cls(**kw)
        if command is not None:
            dec.validate(command)
        return dec

    def validate(self, command: Command) -> None:
        """Raise :class:`ProblemError` if the decision does not describe ``command``."""

    @staticmethod
    def check_duration(key: str, value: float, command: Command, what: str = "") -> None:
        """Raise unless ``value`` (s) is the command's duration (to 1e-9 relative), naming ``decision.key``."""
        if abs(value - command.duration_s) > 1e-9 * max(command.duration_s, 1e-300):
            raise ProblemError(f"decision.{key}: {what}{value:.12g} s does not match the command's duration "
                               f"{command.duration_s:.12g} s")

    def summary(self, command: Command) -> dict[str, Any]:
        """Front-end keys of a solution's summary (the README's ``--json`` keys: ``switch_times_s`` for bang-bang)."""
        return {"switch_times_s": []}

    def __getitem__(self, key: str) -> Any:
        return self.to_dict()[key]

    def get(self, key: str, default: Any = None) -> Any:
        return self.to_dict().get(key, default)

    def __contains__(self, key: str) -> bool:  # without it, ``in`` would iterate with integer keys
        return key in self.to_dict()


@dataclass(frozen=True)
class RawDecision(Decision):
    """Decision values of a front end that declares none: a plain table, kept as it is."""

    values: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return dict(self.values)

    @classmethod
    def from_dict(cls, d: Any, command: Command | None = None) -> "RawDecision":
        if not isinstance(d, dict):
            raise ProblemError(f"decision: expected a table, got {type(d).__name__}")
        return cls(dict(d))


# -- the solution ---------------------------------------------------------------------------


@dataclass(frozen=True)
class Sample:
    """A solution sampled at times ``t`` (M,): input ``u`` (M,), states ``x`` (M, nx) of the nominal
    design scenario, its ``position`` (M,) and ``tip_acceleration`` (M,) (m/s^2)."""

    t: np.ndarray
    u: np.ndarray
    x: np.ndarray
    position: np.ndarray
    tip_acceleration: np.ndarray


@dataclass(frozen=True)
class Solution:
    """A designed command and how it was obtained (immutable).

    Attributes
    ----------
    status : "optimal" (converged), "grid" (switch refinement failed; grid result kept),
        "newton" (re-solved by Newton steps), or the solver's return status
    command : the input command (torque, N*m; force, N)
    move : the move that was designed
    plant_spec : spec of the nominal design plant (robust copies included)
    scenario_specs : specs of every design scenario (the nominal one first)
    front_end : front-end name
    front_end_options : options that rebuild the front end
    decision : the front end's typed decision values (:class:`Decision`; a plain table is wrapped)
    node_times_s : (K+1,) shooting-node times of the design transcription
    node_states : (K+1, nx) node states of the nominal scenario
    stats : solver statistics: iterations, solve_time_s, return_status, stages, build_time_s
    checks : optimality checks (e.g. the bang-bang switching function)
    problem : how it was asked for (robust order, scenarios, transcription, solver)
    """

    status: str
    command: Command
    move: Move
    plant_spec: dict[str, Any]
    front_end: str
    front_end_options: dict[str, Any] = field(default_factory=dict)
    decision: Decision = field(default_factory=RawDecision)
    node_times_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    node_states: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    scenario_specs: list[dict[str, Any]] = field(default_factory=list)
    stats: dict[str, Any] = field(default_factory=dict)
    checks: dict[str, Any] = field(default_factory=dict)
    problem: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if isinstance(self.decision, dict):
            object.__setattr__(self, "decision", RawDecision(dict(self.decision)))
        if not isinstance(self.decision, Decision):
            raise ProblemError(f"decision: expected a Decision or a table, got {type(self.decision).__name__}")
        object.__setattr__(self, "node_times_s", np.asarray(self.node_times_s, float))
        object.__setattr__(self, "node_states", np.asarray(self.node_states, float))

    def replace(self, **changes: Any) -> "Solution":
        """A copy with fields replaced (the solution itself never changes)."""
        return dataclasses.replace(self, **changes)

    @property
    def move_time_s(self) -> float:
        return self.command.duration_s

    @property
    def peak_torque_Nm(self) -> float:
        return self.command.peak()

    @property
    def switch_times_s(self) -> list[float]:
        return [float(t) for t in self.command.switch_times()]

    @property
    def iterations(self) -> int:
        return int(self.stats.get("iterations", -1))

    @property
    def solve_time_s(self) -> float:
        return float(self.stats.get("solve_time_s", float("nan")))

    def torque(self, t: Any) -> np.ndarray:
        """Command at times ``t`` (s)."""
        return self.command.torque(t)

    def design_plant(self):
        """Rebuild the nominal design plant from its spec."""
        return from_spec(self.plant_spec)

    def sample(self, t: Any) -> Sample:
        """Input, states and outputs of the nominal design scenario at times ``t`` (s, within the move).

        Each time is reached from the shooting node before it by the design plant's own step
        (exact for LTI plants, the transcription's RK4 otherwise) under the command, so at the nodes
        it returns the design's node states and between them what the design transcription implies.
        """
        t = np.atleast_1d(np.asarray(t, float))
        if self.node_times_s.size < 2:
            raise ProblemError("sample: the solution has no node trajectory")
        T = self.move_time_s
        if np.any((t < 0) | (t > T * (1 + 1e-12))):
            raise ProblemError(f"sample: times must lie in [0, {T:g}] s (the move)")
        plant = self.design_plant()
        substeps = int(self.problem.get("transcription", {}).get("substeps", 4))
        F = plant.discretize(self.command.hold, substeps, 2.0 ** math.ceil(math.log2(max(T, 1e-12))))
        tk = self.node_times_s
        idx = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.size - 2)
        X = np.empty((t.size, plant.nx))
        for i, (ti, k) in enumerate(zip(t, idx)):
            h = ti - tk[k]
            if h <= 0.0:
                X[i] = self.node_states[k]
                continue
            u0 = float(self.command.torque(np.array([tk[k]]))[0])
            u1 = float(self.command.torque(np.array([min(ti, np.nextafter(T, 0))]))[0])
            X[i] = np.asarray(F(self.node_states[k], u0, u1, h)).ravel()
        u = self.command.torque(t)
        tip = np.asarray(plant.tip_acceleration.map(t.size)(X.T, u[None, :])).ravel()
        return Sample(t, u, X, X[:, plant.position_index], tip)

    def summary(self) -> dict[str, Any]:
        """The report keys (README, Tutorial: CLI, ``--json``) that need no simulation."""
        return {
            "status": self.status,
            "move": self.move.name,
            "move_time_s": self.move_time_s,
            **self.decision.summary(self.command),
            "peak_torque_Nm": self.peak_torque_Nm,
            "solve_time_s": self.solve_time_s,
            "iterations": self.iterations,
            "front_end": self.front_end,
            "plant": self.plant_spec.get("kind", "?"),
            "robust_order": int(self.plant_spec.get("robust_order", 0)),
            "drive_rate_hz": self.move.drive_rate_hz,
            # a design at a drive rate is one zero-order-hold piece per sample
            "samples": int(self.command.values.size) if self.move.drive_rate_hz is not None else None,
        }
