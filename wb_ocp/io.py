"""Files: TOML problem files, JSON solution files (versioned schema, no pickle), CSV export.

Every writer is atomic (write to a temporary file beside the target, then rename), so a
failed or interrupted run never leaves a half-written file.
"""

from __future__ import annotations

import itertools
import json
import math
import os
import re
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .command import Command
from .errors import ProblemError, SolutionFileError
from .ocp.problem import SCENARIO_KEYS, Cycle, Move, Problem, SolverOptions
from .ocp.transcription import MultipleShooting
from .params import THESIS_MACHINE, MachineParams
from .plants import PLANT_KINDS, LinearWireBonder, LTIPlant, NonlinearWireBonder, Plant, TwoMassPlant
from .plants.linear import SCALE_KEYS
from .solution import Solution
from .validation import choice, finite, integer, no_unknown_keys, positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SOLUTION_SCHEMA = "wb_ocp.solution"
SOLUTION_VERSION = 1
UNITS = ("deg", "rad", "m")
FRONT_END_KINDS_HINT = ("bang-bang", "ramped-sinusoid", "s-curve")
PARAM_KEYS = tuple(f for f in MachineParams.__dataclass_fields__)

# ---------------------------------------------------------------------------------------
# atomic writing


def write_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path."""
    path = Path(path)
    try:
        if path.is_dir():
            raise IsADirectoryError(21, "is a directory")
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    except OSError as exc:
        raise ProblemError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException as exc:
        if os.path.exists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ProblemError(f"{path}: cannot write: {exc.strerror or exc}") from None
        raise
    return path


# ---------------------------------------------------------------------------------------
# TOML problem files


def _table(doc: dict, key: str, required: bool = False) -> dict:
    v = doc.get(key)
    if v is None:
        if required:
            raise ProblemError(f"[{key}]: missing table")
        return {}
    if not isinstance(v, dict):
        raise ProblemError(f"[{key}]: expected a table, got {type(v).__name__}")
    return v


def _bool(key: str, v: Any) -> bool:
    if not isinstance(v, bool):
        raise ProblemError(f"{key}: expected true or false, got {v!r}")
    return v


def parse_plant(t: dict, section: str = "plant") -> Plant:
    """Build a plant from a ``[plant]`` table."""
    kind = choice(f"{section}.kind", t.get("kind", "wire-bonder-linear"), PLANT_KINDS)
    if kind in ("wire-bonder-linear", "wire-bonder-nonlinear"):
        valid = {"kind", "inertia_factor", "amplifier_lag", *PARAM_KEYS, *SCALE_KEYS}
        if kind == "wire-bonder-nonlinear":
            valid.discard("inertia_factor")
        no_unknown_keys(section, t, valid)
        overrides = {k: finite(f"{section}.{k}", t[k]) for k in PARAM_KEYS if k in t}
        try:
            params = THESIS_MACHINE.replace(**overrides) if overrides else THESIS_MACHINE
        except ProblemError as exc:
            raise ProblemError(f"{section}.{exc}") from None
        scales = {k: positive(f"{section}.{k}", t[k]) for k in SCALE_KEYS if k in t}
        lag = _bool(f"{section}.amplifier_lag", t.get("amplifier_lag", False))
        if kind == "wire-bonder-linear":
            f = positive(f"{section}.inertia_factor", t.get("inertia_factor", 1.6))
            return LinearWireBonder(params, f, lag, **scales)
        return NonlinearWireBonder(params, lag, **scales)
    if kind == "two-mass":
        no_unknown_keys(section, t, {"kind", *TwoMassPlant.PARAMETERS})
        return TwoMassPlant(**{k: finite(f"{section}.{k}", t[k]) for k in TwoMassPlant.PARAMETERS if k in t})
    no_unknown_keys(section, t, {"kind", "A", "B", "tip_acceleration", "tip_feedthrough", "position_index",
                                 "flexible_output", "state_names", "name", "position_unit"})
    for k in ("A", "B", "tip_acceleration"):
        if k not in t:
            raise ProblemError(f"{section}.{k}: required for kind = \"lti\"")
    return LTIPlant(
        t["A"], t["B"], t["tip_acceleration"], finite(f"{section}.tip_feedthrough", t.get("tip_feedthrough", 0.0)),
        t.get("position_index", 0), flexible_output=t.get("flexible_output"),
        state_names=tuple(t["state_names"]) if "state_names" in t else None, name=t.get("name", "lti"),
        position_unit=choice(f"{section}.position_unit", t.get("position_unit", "m"), ("m", "rad")),
    )


def _to_rad(unit: str, v: float) -> float:
    return math.radians(v) if unit == "deg" else v


MOVE_KEYS = {"name", "start", "end", "unit", "start_state", "end_state", "torque_limit", "vibration_limit",
             "vibration_budget", "terminal_velocity", "drive_rate_hz", "torque_reserve"}


def parse_move(t: dict, plant: Plant) -> Move:
    """Build a move from a ``[move]`` table; angles in ``unit`` (deg converted to rad)."""
    no_unknown_keys("move", t, MOVE_KEYS)
    default_unit = "rad" if plant.position_unit == "rad" else "m"
    unit = choice("move.unit", t.get("unit", default_unit), UNITS)
    if (unit == "m") != (plant.position_unit == "m"):
        raise ProblemError(f"move.unit: {unit!r} does not fit a plant positioned in {plant.position_unit}")
    states = {}
    for k in ("start_state", "end_state"):
        if k in t:
            v = t[k]
            if not isinstance(v, list):
                raise ProblemError(f"move.{k}: expected a list of {plant.nx} numbers")
            if len(v) != plant.nx:
                raise ProblemError(f"move.{k}: expected {plant.nx} values, got {len(v)}")
            states[k] = tuple(finite(f"move.{k}[{i}]", x) for i, x in enumerate(v))
    pi = plant.position_index
    if "start" in t:
        start = _to_rad(unit, finite("move.start", t["start"]))
    elif "start_state" in states:
        start = states["start_state"][pi]
    else:
        raise ProblemError("move.start: required (or move.start_state)")
    if "end" in t:
        end = _to_rad(unit, finite("move.end", t["end"]))
    elif "end_state" in states:
        end = states["end_state"][pi]
    else:
        raise ProblemError("move.end: required (or move.end_state)")
    tv = t.get("terminal_velocity")
    kw: dict[str, Any] = {}
    for k in ("torque_limit", "vibration_limit", "vibration_budget", "drive_rate_hz"):
        if k in t:
            kw[k] = positive(f"move.{k}", t[k])
    if "torque_reserve" in t:
        kw["torque_reserve"] = finite("move.torque_reserve", t["torque_reserve"])
    if tv is not None:
        kw["terminal_velocity"] = _to_rad(unit, finite("move.terminal_velocity", tv))
    name = t.get("name", "")
    if not isinstance(name, str):
        raise ProblemError(f"move.name: expected a string, got {type(name).__name__} {name!r}")
    check_position_in(plant, start, "move.start", unit)
    check_position_in(plant, end, "move.end", unit)
    return Move(start=start, end=end, name=name, **kw, **states)


def check_position_in(plant: Plant, position: float, key: str, unit: str) -> None:
    """``plant.check_position`` with the message in the file's ``unit`` (deg stays deg)."""
    if unit != "deg":
        plant.check_position(position, key)
        return
    rng = plant.position_range()
    if rng is not None and not rng[0] - 1e-12 <= position <= rng[1] + 1e-12:
        raise ProblemError(f"{key}: {math.degrees(position):g} deg is outside the operating range "
                           f"[{math.degrees(rng[0]):g}, {math.degrees(rng[1]):g}] deg")


def parse_scenarios(t: dict) -> tuple[dict[str, float], ...]:
    """``[robustness]``: lists of scales; ``combine = "each"`` (one parameter at a time,
    default) or ``"product"`` (every combination). The nominal plant is always included."""
    if not t:
        return ()
    no_unknown_keys("robustness", t, {*SCENARIO_KEYS, "combine"})
    combine = choice("robustness.combine", t.get("combine", "each"), ("each", "product"))
    lists: dict[str, list[float]] = {}
    for k in SCENARIO_KEYS:
        if k in t:
            v = t[k]
            if not isinstance(v, list) or not v:
                raise ProblemError(f"robustness.{k}: expected a non-empty list of positive scales, got {v!r}")
            lists[k] = [positive(f"robustness.{k}[{i}]", x) for i, x in enumerate(v)]
            for x in lists[k]:
                if not 0.5 <= x <= 2.0:
                    raise ProblemError(f"robustness.{k}: scale {x:g} outside the valid range [0.5, 2]")
    if not lists:
        raise ProblemError(f"[robustness]: give at least one of {', '.join(SCENARIO_KEYS)}")
    out: list[dict[str, float]] = []
    if combine == "product":
        keys = list(lists)
        for combo in itertools.product(*(lists[k] for k in keys)):
            out.append(dict(zip(keys, combo)))
    else:
        for k, vals in lists.items():
            out += [{k: x} for x in vals]
    seen, unique = set(), []
    for sc in out:
        key = tuple(sorted((k, v) for k, v in sc.items() if v != 1.0))
        if key and key not in seen:
            seen.add(key)
            unique.append(dict(key))
    return tuple(unique)


def parse_cycle(t: dict, plant: Plant, move_t: dict) -> Cycle:
    """``[cycle]``: waypoints (in ``unit``), names, ``dwell_total`` (ms); limits from ``[move]``."""
    no_unknown_keys("cycle", t, {"waypoints", "unit", "names", "dwell_total"})
    no_unknown_keys("move", move_t, {"torque_limit", "vibration_limit", "vibration_budget", "drive_rate_hz",
                                     "torque_reserve"})
    unit = choice("cycle.unit", t.get("unit", "deg"), UNITS)
    wp = t.get("waypoints")
    if not isinstance(wp, list):
        raise ProblemError("cycle.waypoints: expected a list of positions")
    wp = [_to_rad(unit, finite(f"cycle.waypoints[{i}]", w)) for i, w in enumerate(wp)]
    for i, w in enumerate(wp):
        check_position_in(plant, w, f"cycle.waypoints[{i}]", unit)
    names = t.get("names")
    if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
        raise ProblemError("cycle.names: expected a list of strings")
    dwell_ms = positive("cycle.dwell_total", t.get("dwell_total", 160.8)) if "dwell_total" in t else 160.8
    limits = ("torque_limit", "vibration_limit", "vibration_budget", "drive_rate_hz")
    kw: dict[str, Any] = {k: positive(f"move.{k}", move_t[k]) for k in limits if k in move_t}
    if "torque_reserve" in move_t:
        kw["torque_reserve"] = finite("move.torque_reserve", move_t["torque_reserve"])
    template = Move(0.0, 1.0, **kw)
    return Cycle.build(wp, names, dwell_ms * 1e-3, template)


FRONT_END_COMMON = {"kind", "robust"}


def parse_front_end(t: dict) -> tuple[str, dict[str, Any], int]:
    from .front_ends import FRONT_ENDS

    kind = choice("front_end.kind", t.get("kind", "bang-bang"), sorted(FRONT_ENDS))
    robust = integer("front_end.robust", t.get("robust", 0), 0, 4)
    options = {k: v for k, v in t.items() if k not in FRONT_END_COMMON}
    valid = _init_keys(FRONT_ENDS[kind])
    if valid is not None:
        no_unknown_keys("front_end", t, FRONT_END_COMMON | valid)
    # let the front end validate its options now, naming the key
    from .front_ends import get_front_end

    get_front_end(kind, **options)
    return kind, options, robust


def parse_transcription(t: dict) -> MultipleShooting:
    no_unknown_keys("transcription", t, {"intervals", "nodes_per_segment", "substeps"})
    return MultipleShooting(**t)


def _init_keys(cls: type) -> set[str] | None:
    """Keyword names of ``cls.__init__`` (None if it takes ``**kwargs``)."""
    import inspect

    params = inspect.signature(cls.__init__).parameters.values()
    if any(p.kind is p.VAR_KEYWORD for p in params):
        return None
    return {p.name for p in params if p.name != "self" and p.kind is not p.VAR_POSITIONAL}


def parse_solver(t: dict) -> SolverOptions:
    no_unknown_keys("solver", t, {"name", "tol", "max_iter", "print_level", "options"})
    opts = t.get("options", {})
    if not isinstance(opts, dict):
        raise ProblemError("solver.options: expected a table of solver options")
    if "print_level" in t:
        integer("solver.print_level", t["print_level"], 0, 12)
    solver = SolverOptions(**{k: v for k, v in t.items() if k != "options"}, options=opts)
    check_solver_options(solver.name, opts)
    return solver


def check_solver_options(name: str, options: dict[str, Any]) -> None:
    """Let the NLP solver reject unknown or mistyped options now, one by one, naming the key
    (on a one-variable problem: nothing of the real NLP is built)."""
    import casadi as ca

    x = ca.SX.sym("x")
    for k, v in options.items():
        if isinstance(v, (dict, list)) or v is None:
            raise ProblemError(f"solver.options.{k}: expected a number, string or boolean, got {v!r}")
        key = k if "." in k or name != "ipopt" else f"ipopt.{k}"
        try:
            ca.nlpsol("check", name, {"x": x, "f": x**2}, {key: v, "print_time": 0, f"{name}.print_level": 0})
        except RuntimeError as exc:
            detail = str(exc).strip().splitlines()[-1].split(": ", 1)[-1].strip()
            raise ProblemError(f"solver.options.{k}: {name} rejects {v!r}: {detail}") from None


TOP_KEYS = {"plant", "move", "front_end", "transcription", "solver", "robustness", "evaluation", "cycle", "title"}


def parse_problem(doc: dict, source: str = "") -> Problem:
    """Build a :class:`Problem` from a parsed TOML document."""
    if not isinstance(doc, dict):
        raise ProblemError("problem: expected a TOML table")
    no_unknown_keys("", doc, TOP_KEYS)
    plant = parse_plant(_table(doc, "plant"))
    cycle_t = _table(doc, "cycle")
    cycle = None
    if cycle_t:
        cycle = parse_cycle(cycle_t, plant, _table(doc, "move"))
        move = cycle.moves[0]
    else:
        move = parse_move(_table(doc, "move", required=True), plant)
    kind, options, robust = parse_front_end(_table(doc, "front_end"))
    transcription = parse_transcription(_table(doc, "transcription"))
    solver = parse_solver(_table(doc, "solver"))
    scenarios = parse_scenarios(_table(doc, "robustness"))
    ev = _table(doc, "evaluation")
    evaluation_plant = None
    if ev:
        no_unknown_keys("evaluation", ev, {"plant"})
        evaluation_plant = parse_plant(_table(ev, "plant"), "evaluation.plant")
    return Problem(plant=plant, move=move, front_end=kind, front_end_options=options, robust=robust,
                   scenarios=scenarios, transcription=transcription, solver=solver,
                   evaluation_plant=evaluation_plant, cycle=cycle, source=source)


def _read_text(p: Path, what: str, error: type[ProblemError]) -> str:
    """A problem or solution file's text; a missing or unreadable file is ``error`` in one line."""
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: cannot read: {exc}") from None


def load_problem(path: str | os.PathLike, plant_file: str | os.PathLike | None = None) -> Problem:
    """Load a TOML problem file (SPEC 7); errors name the key.

    ``plant_file``: a TOML file whose ``[plant]`` table replaces the problem's (e.g. the
    fitted plant of ``wb-ocp identify --out``), see :func:`replace_plant_table`.
    """
    p = Path(path)
    text = _read_text(p, "problem", ProblemError)
    if plant_file is not None:
        text = replace_plant_table(text, plant_file, str(p))
    return loads_problem(text, str(p))


_PLANT_HEADER = re.compile(r"^\s*\[\s*plant\s*\]")
_ANY_HEADER = re.compile(r"^\s*\[")


def _plant_section(lines: list[str]) -> tuple[int, int] | None:
    """Line range ``[a, b)`` of the ``[plant]`` table (its header up to the next table header)."""
    for a, line in enumerate(lines):
        if _PLANT_HEADER.match(line):
            b = a + 1
            while b < len(lines) and not _ANY_HEADER.match(lines[b]):
                b += 1
            return a, b
    return None


def read_plant_file(path: str | os.PathLike) -> Plant:
    """The plant of a TOML file's ``[plant]`` table (``wb-ocp identify --out``); errors name file and key."""
    p = Path(path)
    doc = _plant_file_doc(p)
    try:
        return parse_plant(doc["plant"])
    except ProblemError as exc:
        raise ProblemError(f"{p}: {exc}") from None


def _plant_file_doc(p: Path) -> dict:
    text = _read_text(p, "plant", ProblemError)
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{p}: malformed TOML: {exc}") from None
    if not isinstance(doc.get("plant"), dict):
        raise ProblemError(f"{p}: [plant]: missing table")
    return doc


def replace_plant_table(problem_text: str, plant_file: str | os.PathLike, source: str = "<problem>") -> str:
    """Problem-file text with its ``[plant]`` table replaced by the one of ``plant_file``.

    Works on the text (so a sweep's workers get one self-contained problem), then checks by
    parsing that the result holds exactly the plant file's ``[plant]`` and the rest of the problem.
    """
    pf = Path(plant_file)
    pdoc = _plant_file_doc(pf)
    read_plant_file(pf)  # a bad plant file is reported against its own name
    try:
        original = tomllib.loads(problem_text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{source}: malformed TOML: {exc}") from None
    plines = _read_text(pf, "plant", ProblemError).splitlines()
    section = _plant_section(plines)
    if section is None:
        raise ProblemError(f"{pf}: [plant]: write it as a [plant] table header with its keys")
    a, b = section
    lines = problem_text.splitlines()
    rng = _plant_section(lines)
    if rng is not None:
        lines = lines[: rng[0]] + lines[rng[1]:]
    text = "\n".join(lines + [""] + plines[a:b]) + "\n"
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError:
        doc = None
    expected = {**original, "plant": pdoc["plant"]}
    if doc != expected:
        raise ProblemError(f"{source}: cannot replace its [plant] table by {pf} (write [plant] as one table, "
                           "not as dotted keys or inline)")
    return text


def loads_problem(text: str, source: str = "<string>") -> Problem:
    try:
        doc = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{source}: malformed TOML: {exc}") from None
    return parse_problem(doc, source)


# ---------------------------------------------------------------------------------------
# solution files


def _json_default(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, (np.floating, np.integer)):
        return o.item()
    if isinstance(o, np.bool_):
        return bool(o)
    raise TypeError(f"not JSON-able: {type(o).__name__}")


def solution_to_dict(sol: Solution) -> dict[str, Any]:
    return {
        "schema": SOLUTION_SCHEMA,
        "version": SOLUTION_VERSION,
        "created_by": f"wb_ocp {__version__}",
        "status": sol.status,
        "move": sol.move.to_dict(),
        "plant": sol.plant_spec,
        "scenarios": sol.scenario_specs,
        "front_end": {"kind": sol.front_end, "options": sol.front_end_options},
        "decision": sol.decision,
        "command": sol.command.to_dict(),
        "trajectory": {"node_times_s": np.asarray(sol.node_times_s).tolist(),
                       "node_states": np.asarray(sol.node_states).tolist()},
        "stats": sol.stats,
        "checks": sol.checks,
        "problem": sol.problem,
        "summary": sol.summary(),
    }


#: Top-level keys of a solution file (version 1); a key outside this set is an error.
SOLUTION_KEYS = ("schema", "version", "created_by", "status", "move", "plant", "scenarios", "front_end", "decision",
                 "command", "trajectory", "stats", "checks", "problem", "summary")
SOLUTION_REQUIRED = ("schema", "version", "status", "move", "plant", "front_end", "command")


def _expect(source: str, key: str, value: Any, kind: type | tuple[type, ...], what: str) -> Any:
    if not isinstance(value, kind):
        raise SolutionFileError(f"{source}: {key}: expected {what}, got {type(value).__name__}")
    return value


def _float_array(source: str, key: str, value: Any, ndim: int) -> np.ndarray:
    try:
        a = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        raise SolutionFileError(f"{source}: {key}: expected a {ndim}-d array of numbers") from None
    if a.size == 0:
        return a.reshape((0,) * ndim)
    if a.ndim != ndim:
        raise SolutionFileError(f"{source}: {key}: expected a {ndim}-d array of numbers, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise SolutionFileError(f"{source}: {key}: entries must be finite numbers")
    return a


def solution_from_dict(d: Any, source: str = "<dict>") -> Solution:
    """Validate and rebuild a :class:`Solution`; errors (:class:`SolutionFileError`) name what is wrong.

    Checked: schema name and version, required and unknown keys, the types of every table, the move
    (finite values, inside the plant's operating range), the plant spec, the command, the front-end
    name, the decision values against the command (bang-bang arcs) and the trajectory shapes against
    the plant's state count.
    """
    from .front_ends import FRONT_ENDS
    from .plants import from_spec

    if not isinstance(d, dict):
        raise SolutionFileError(f"{source}: not a wb_ocp solution (expected a JSON object)")
    if d.get("schema") != SOLUTION_SCHEMA:
        raise SolutionFileError(f"{source}: schema: expected {SOLUTION_SCHEMA!r}, got {d.get('schema')!r}")
    version = d.get("version")
    if isinstance(version, bool) or version != SOLUTION_VERSION:
        raise SolutionFileError(f"{source}: version: expected {SOLUTION_VERSION}, got {version!r} "
                                "(written by another wb_ocp version)")
    for k in SOLUTION_REQUIRED:
        if k not in d:
            raise SolutionFileError(f"{source}: missing key {k!r}")
    unknown = sorted(set(d) - set(SOLUTION_KEYS))
    if unknown:
        raise SolutionFileError(f"{source}: unknown key {unknown[0]!r}; valid keys: {', '.join(SOLUTION_KEYS)}")
    _expect(source, "status", d["status"], str, "a string")
    for k in ("move", "plant", "front_end", "command"):
        _expect(source, k, d[k], dict, "a table")
    for k in ("decision", "trajectory", "stats", "checks", "problem", "summary"):
        if k in d:
            _expect(source, k, d[k], dict, "a table")
    if "scenarios" in d:
        _expect(source, "scenarios", d["scenarios"], list, "a list of plant specs")
    fe = d["front_end"]
    no_keys = sorted(set(fe) - {"kind", "options"})
    if no_keys:
        raise SolutionFileError(f"{source}: front_end: unknown key {no_keys[0]!r}; valid keys: kind, options")
    if not isinstance(fe.get("kind"), str) or fe["kind"] not in FRONT_ENDS:
        raise SolutionFileError(f"{source}: front_end.kind: unknown front end {fe.get('kind')!r}; "
                                f"valid: {', '.join(sorted(FRONT_ENDS))}")
    _expect(source, "front_end.options", fe.get("options", {}), dict, "a table")
    move_fields = set(Move.__dataclass_fields__)
    bad = sorted(set(d["move"]) - move_fields)
    if bad:
        raise SolutionFileError(f"{source}: move: unknown key {bad[0]!r}; valid keys: {', '.join(sorted(move_fields))}")
    traj = d.get("trajectory", {})
    bad = sorted(set(traj) - {"node_times_s", "node_states"})
    if bad:
        raise SolutionFileError(f"{source}: trajectory: unknown key {bad[0]!r}; valid keys: node_states, node_times_s")
    try:
        plant = from_spec(d["plant"])
        scenarios = [from_spec(sc) for sc in d.get("scenarios", [])]
        move = Move.from_dict(d["move"])
        plant.check_position(move.start, "move.start")
        plant.check_position(move.end, "move.end")
        cmd = Command.from_dict(d["command"])
    except ProblemError as exc:
        raise SolutionFileError(f"{source}: {exc}") from None
    except (KeyError, TypeError, ValueError) as exc:
        raise SolutionFileError(f"{source}: malformed solution ({type(exc).__name__}: {exc})") from None
    for i, sc in enumerate(scenarios):
        if sc.nx != plant.nx:
            raise SolutionFileError(f"{source}: scenarios[{i}]: {sc.nx} states, the plant has {plant.nx}")
    node_states = _float_array(source, "trajectory.node_states", traj.get("node_states", []), 2)
    node_times = _float_array(source, "trajectory.node_times_s", traj.get("node_times_s", []), 1)
    if node_states.size and node_states.shape[1] != plant.nx:
        raise SolutionFileError(f"{source}: trajectory.node_states: {node_states.shape[1]} states, "
                                f"the plant ({plant.kind}, robust order {plant.robust_order}) has {plant.nx}")
    if node_states.shape[0] != node_times.shape[0]:
        raise SolutionFileError(f"{source}: trajectory: {node_times.shape[0]} node times but "
                                f"{node_states.shape[0]} node states")
    if np.any(np.diff(node_times) < 0):
        raise SolutionFileError(f"{source}: trajectory.node_times_s: must not decrease")
    decision = dict(d.get("decision", {}))
    if "signs" in decision or "durations_s" in decision:
        signs = _float_array(source, "decision.signs", decision.get("signs", []), 1)
        durs = _float_array(source, "decision.durations_s", decision.get("durations_s", []), 1)
        if signs.size != durs.size or not np.all(np.isin(signs, (-1.0, 1.0))) or np.any(durs < 0):
            raise SolutionFileError(f"{source}: decision: expected as many signs (+1/-1) as arc durations (>= 0), "
                                    f"got {signs.size} signs and {durs.size} durations")
        if abs(durs.sum() - cmd.duration_s) > 1e-9 * max(cmd.duration_s, 1e-300):
            raise SolutionFileError(f"{source}: decision.durations_s: sum {durs.sum():.12g} s does not match the "
                                    f"command's duration {cmd.duration_s:.12g} s")
    return Solution(
        status=d["status"], command=cmd, move=move, plant_spec=d["plant"], front_end=str(fe["kind"]),
        front_end_options=dict(fe.get("options", {})), decision=decision,
        node_times_s=node_times, node_states=node_states.reshape(-1, plant.nx) if node_states.size else
        np.zeros((0, plant.nx)), scenario_specs=list(d.get("scenarios", [])), stats=dict(d.get("stats", {})),
        checks=dict(d.get("checks", {})), problem=dict(d.get("problem", {})),
    )


def save_solution(sol: Solution, path: str | os.PathLike) -> Path:
    """Write a solution file (JSON, atomic)."""
    text = json.dumps(solution_to_dict(sol), indent=1, default=_json_default, allow_nan=True)
    return write_atomic(path, text + "\n")


def load_solution(path: str | os.PathLike) -> Solution:
    p = Path(path)
    text = _read_text(p, "solution", SolutionFileError)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SolutionFileError(f"{p}: corrupt JSON: {exc}") from None
    return solution_from_dict(d, str(p))


# ---------------------------------------------------------------------------------------
# drive export


def export_csv(sol: Solution, path: str | os.PathLike, rate_hz: float, reference: bool = False) -> Path:
    """Torque table at the servo rate: header ``t_s,torque_Nm`` then zero-order-hold samples
    from t = 0 to the end of the move (the last row is the end of the move, where the drive
    switches to the hold torque -- the gravity torque on the nonlinear plant, 0 on the linear).

    ``reference=True`` adds ``theta_ref`` and ``theta_dot_ref`` columns: the design plant's
    response to the command (position units of the plant).
    """
    rate = positive("rate", rate_hz)
    t, u = sol.command.sampled(rate)
    cols = ["t_s", "torque_Nm" if sol.command.label != "force" else "force_N"]
    rows = [t, u]
    if reference:
        from .analysis import simulate
        from .plants import from_spec

        plant = from_spec({**sol.plant_spec, "robust_order": 0})
        traj = simulate(sol, plant, after_s=0.0)
        pi = plant.position_index
        unit = plant.position_unit
        rows += [np.interp(t, traj.t, traj.x[:, pi]), np.interp(t, traj.t, traj.x[:, pi + 1])]
        cols += [f"position_ref_{unit}", f"velocity_ref_{unit}_s"]
    lines = [",".join(cols)] + [",".join(f"{v:.12g}" for v in r) for r in zip(*rows)]
    return write_atomic(path, "\n".join(lines) + "\n")
