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
import secrets
import stat
import sys
from pathlib import Path
from typing import Any

import numpy as np

from . import __version__
from .command import Command
from .errors import ProblemError, SolutionFileError
from .front_ends import FRONT_ENDS, front_end_class
from .ocp.problem import SCENARIO_KEYS, Cycle, Move, Problem, SolverOptions
from .ocp.transcription import MultipleShooting
from .plants import Plant, from_spec, from_table
from .solution import Solution
from .validation import choice, finite, integer, no_unknown_keys, positive

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover
    import tomli as tomllib

SOLUTION_SCHEMA = "wb_ocp.solution"
SOLUTION_VERSION = 1
UNITS = ("deg", "rad", "m")

# ---------------------------------------------------------------------------------------
# atomic writing


def _kind(mode: int) -> str:
    """What a non-regular file is, in words."""
    for test, name in ((stat.S_ISDIR, "a directory"), (stat.S_ISFIFO, "a FIFO (named pipe)"),
                       (stat.S_ISCHR, "a character device"), (stat.S_ISBLK, "a block device"),
                       (stat.S_ISSOCK, "a socket")):
        if test(mode):
            return name
    return "not a regular file"


def write_target(path: str | os.PathLike) -> tuple[Path, os.stat_result | None]:
    """The file :func:`write_atomic` replaces for ``path``, and its ``stat`` (None if it does not exist).

    A symbolic link is written through: its regular target is replaced, the link stays. Refused with
    :class:`ProblemError` (one line): a directory, a device, a FIFO, a socket (or a link to one), a
    dangling link."""
    path = Path(path)
    try:
        st = os.lstat(path)
    except FileNotFoundError:
        return path, None
    except OSError as exc:
        raise ProblemError(f"{path}: cannot write: {exc.strerror or exc}") from None
    if stat.S_ISLNK(st.st_mode):
        target = Path(os.path.realpath(path))
        try:
            st = os.stat(target)
        except OSError:
            raise ProblemError(f"{path}: cannot write: a symbolic link to a missing file ({target})") from None
        if not stat.S_ISREG(st.st_mode):
            raise ProblemError(f"{path}: cannot write: a symbolic link to {_kind(st.st_mode)} ({target}); "
                               "give a regular file") from None
        return target, st
    if not stat.S_ISREG(st.st_mode):
        raise ProblemError(f"{path}: cannot write: {_kind(st.st_mode)}; give a regular file")
    return path, st


def write_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` to ``path`` atomically; returns the path.

    The text goes to a new temporary file beside the target, is flushed to disk (``fsync``) and
    renamed over the target (then the folder is synced, where the system allows it): a reader sees
    the old file or the new one, never half of it. A new file gets the usual ``0666 & ~umask``
    mode; a replaced file keeps its mode. A symbolic link is written through (its regular target
    is replaced; the link stays). A directory, device, FIFO or socket (or a link to one) is refused
    with :class:`ProblemError`, never replaced by a regular file.
    """
    path = Path(path)
    target, st = write_target(path)
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
        for _ in range(100):
            tmp = target.parent / f".{target.name}.{secrets.token_hex(4)}.tmp"
            try:  # the kernel applies the umask to 0o666, as for any new file
                fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_CLOEXEC", 0), 0o666)
                break
            except FileExistsError:
                continue
        else:  # pragma: no cover
            raise FileExistsError(17, "no free temporary file name")
    except OSError as exc:
        raise ProblemError(f"{path}: cannot write: {exc.strerror or exc}") from None
    try:
        with os.fdopen(fd, "w", encoding="utf-8", newline="") as f:
            if st is not None:
                os.chmod(f.fileno(), stat.S_IMODE(st.st_mode))
            f.write(text)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, target)
    except BaseException as exc:
        if os.path.lexists(tmp):
            os.unlink(tmp)
        if isinstance(exc, OSError):
            raise ProblemError(f"{path}: cannot write: {exc.strerror or exc}") from None
        raise
    try:
        dfd = os.open(target.parent, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:  # pragma: no cover - e.g. a system without directory handles
        return path
    try:
        os.fsync(dfd)
    except OSError:  # pragma: no cover
        pass
    finally:
        os.close(dfd)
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


def _to_rad(unit: str, v: float) -> float:
    return math.radians(v) if unit == "deg" else v


#: Limits of a ``[move]`` table (and of a cycle's template): positive numbers, plus ``torque_reserve``.
LIMIT_KEYS = ("torque_limit", "vibration_limit", "vibration_budget", "drive_rate_hz")
MOVE_KEYS = {"name", "start", "end", "unit", "start_state", "end_state", "terminal_velocity", "torque_reserve",
             *LIMIT_KEYS}


def _limits(t: dict) -> dict[str, Any]:
    """The limits given in a ``[move]`` table, checked."""
    kw: dict[str, Any] = {k: positive(f"move.{k}", t[k]) for k in LIMIT_KEYS if k in t}
    if "torque_reserve" in t:
        kw["torque_reserve"] = finite("move.torque_reserve", t["torque_reserve"])
    return kw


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
    ends = {}
    for k in ("start", "end"):
        if k in t:
            ends[k] = _to_rad(unit, finite(f"move.{k}", t[k]))
        elif f"{k}_state" in states:
            ends[k] = states[f"{k}_state"][plant.position_index]
        else:
            raise ProblemError(f"move.{k}: required (or move.{k}_state)")
    tv = t.get("terminal_velocity")
    kw = _limits(t)
    if tv is not None:
        kw["terminal_velocity"] = _to_rad(unit, finite("move.terminal_velocity", tv))
    name = t.get("name", "")
    if not isinstance(name, str):
        raise ProblemError(f"move.name: expected a string, got {type(name).__name__} {name!r}")
    for k, v in ends.items():
        plant.check_position(v, f"move.{k}", unit == "deg")
    return Move(name=name, **ends, **kw, **states)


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
    if combine == "product":
        out = [dict(zip(lists, combo)) for combo in itertools.product(*lists.values())]
    else:
        out = [{k: x} for k, vals in lists.items() for x in vals]
    # scales of 1 are the nominal plant (always included): drop them, then repeated scenarios
    unique = dict.fromkeys(tuple(sorted((k, v) for k, v in sc.items() if v != 1.0)) for sc in out)
    return tuple(dict(key) for key in unique if key)


def parse_cycle(t: dict, plant: Plant, move_t: dict) -> Cycle:
    """``[cycle]``: waypoints (in ``unit``), names, ``dwell_total`` (ms); limits from ``[move]``."""
    no_unknown_keys("cycle", t, {"waypoints", "unit", "names", "dwell_total"})
    no_unknown_keys("move", move_t, {*LIMIT_KEYS, "torque_reserve"})
    unit = choice("cycle.unit", t.get("unit", "deg"), UNITS)
    wp = t.get("waypoints")
    if not isinstance(wp, list):
        raise ProblemError("cycle.waypoints: expected a list of positions")
    wp = [_to_rad(unit, finite(f"cycle.waypoints[{i}]", w)) for i, w in enumerate(wp)]
    for i, w in enumerate(wp):
        plant.check_position(w, f"cycle.waypoints[{i}]", unit == "deg")
    names = t.get("names")
    if names is not None and (not isinstance(names, list) or not all(isinstance(n, str) for n in names)):
        raise ProblemError("cycle.names: expected a list of strings")
    dwell_ms = positive("cycle.dwell_total", t.get("dwell_total", 160.8)) if "dwell_total" in t else 160.8
    return Cycle.build(wp, names, dwell_ms * 1e-3, Move(0.0, 1.0, **_limits(move_t)))


FRONT_END_COMMON = {"kind", "robust"}


def parse_front_end(t: dict) -> tuple[str, dict[str, Any], int]:
    """``[front_end]``: ``kind`` (the registry's names), ``robust`` and the front end's declared options."""
    kind = choice("front_end.kind", t.get("kind", "bang-bang"), sorted(FRONT_ENDS))
    robust = integer("front_end.robust", t.get("robust", 0), 0, 4)
    options = {k: v for k, v in t.items() if k not in FRONT_END_COMMON}
    cls = FRONT_ENDS[kind]
    no_unknown_keys("front_end", t, FRONT_END_COMMON | {name for name, _, _ in cls.option_help()})
    cls(**options)  # the options dataclass validates now, naming the key
    return kind, options, robust


def parse_transcription(t: dict) -> MultipleShooting:
    no_unknown_keys("transcription", t, {"intervals", "nodes_per_segment", "substeps"})
    return MultipleShooting(**t)


def parse_solver(t: dict) -> SolverOptions:
    """``[solver]``: ``name``, ``tol``, ``max_iter``, ``print_level`` and ``options`` (the solver's
    own; file options refused), checked by :class:`SolverOptions`."""
    no_unknown_keys("solver", t, {"name", "tol", "max_iter", "print_level", "options"})
    opts = t.get("options", {})
    if not isinstance(opts, dict):
        raise ProblemError("solver.options: expected a table of solver options")
    return SolverOptions(**{k: v for k, v in t.items() if k != "options"}, options=opts)


TOP_KEYS = {"plant", "move", "front_end", "transcription", "solver", "robustness", "evaluation", "cycle", "title"}


def parse_problem(doc: dict, source: str = "") -> Problem:
    """Build a :class:`Problem` from a parsed TOML document."""
    if not isinstance(doc, dict):
        raise ProblemError("problem: expected a TOML table")
    no_unknown_keys("", doc, TOP_KEYS)
    if "title" in doc and not isinstance(doc["title"], str):
        raise ProblemError(f"title: expected a string, got {type(doc['title']).__name__} {doc['title']!r}")
    plant = from_table(_table(doc, "plant"))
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
    robustness_t = _table(doc, "robustness")
    robustness = None
    if "box" in robustness_t:  # [robustness] box = {omega_scale = [lo, hi], ...}: robust over the whole box
        from .ocp.box import Box

        robustness, scenarios = Box.from_table(robustness_t), ()
    else:
        scenarios = parse_scenarios(robustness_t)
    ev = _table(doc, "evaluation")
    evaluation_plant = None
    if ev:
        no_unknown_keys("evaluation", ev, {"plant"})
        evaluation_plant = from_table(_table(ev, "plant"), "evaluation.plant")
        from .analysis.vibration import check_evaluation_plant

        check_evaluation_plant(plant, evaluation_plant, "evaluation.plant")  # refused at load, before solving
    return Problem(plant=plant, move=move, front_end=kind, front_end_options=options, robust=robust,
                   scenarios=scenarios, robustness=robustness, transcription=transcription, solver=solver,
                   evaluation_plant=evaluation_plant, cycle=cycle, source=source)


def read_text(p: Path, what: str, error: type[ProblemError]) -> str:
    """A problem, solution or log file's text; a missing or unreadable file is ``error`` in one line."""
    try:
        return p.read_text(encoding="utf-8")
    except FileNotFoundError:
        raise error(f"{p}: no such {what} file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise error(f"{p}: cannot read: {exc}") from None


def load_problem(path: str | os.PathLike, plant_file: str | os.PathLike | None = None) -> Problem:
    """Load a TOML problem file (README "Problem files"); errors name the key.

    ``plant_file``: a TOML file whose ``[plant]`` table replaces the problem's (e.g. the
    fitted plant of ``wb-ocp identify --out``), see :func:`replace_plant_table`.
    """
    p = Path(path)
    text = read_text(p, "problem", ProblemError)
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
        return from_table(doc["plant"])
    except ProblemError as exc:
        raise ProblemError(f"{p}: {exc}") from None


def _plant_file_doc(p: Path) -> dict:
    text = read_text(p, "plant", ProblemError)
    doc = _toml_loads(text, str(p))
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
    plines = read_text(pf, "plant", ProblemError).splitlines()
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


def _toml_loads(text: str, source: str) -> dict:
    """``tomllib.loads``; malformed or too deeply nested TOML is a one-line :class:`ProblemError`."""
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProblemError(f"{source}: malformed TOML: {exc}") from None
    except RecursionError:
        raise ProblemError(f"{source}: malformed TOML: nested too deeply") from None


def loads_problem(text: str, source: str = "<string>") -> Problem:
    """Parse a TOML problem (the text of a problem file); errors name the key."""
    if not isinstance(text, str):
        raise ProblemError(f"{source}: expected the TOML text as a string, got {type(text).__name__} "
                           "(use load_problem for a path)")
    return parse_problem(_toml_loads(text, source), source)


# ---------------------------------------------------------------------------------------
# solution files


def _json_default(o: Any) -> Any:
    if isinstance(o, (np.ndarray, np.generic)):  # arrays to lists, numpy scalars to Python ones
        return o.tolist()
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
        "decision": sol.decision.to_dict(),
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


def _no_unknown(source: str, where: str, table: dict, valid: tuple[str, ...]) -> None:
    bad = sorted(set(table) - set(valid))
    if bad:
        raise SolutionFileError(f"{source}: {where}unknown key {bad[0]!r}; valid keys: {', '.join(valid)}")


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
    _no_unknown(source, "", d, SOLUTION_KEYS)
    _expect(source, "status", d["status"], str, "a string")
    for k in ("move", "plant", "front_end", "command", "decision", "trajectory", "stats", "checks", "problem",
              "summary"):
        if k in d:
            _expect(source, k, d[k], dict, "a table")
    if "scenarios" in d:
        _expect(source, "scenarios", d["scenarios"], list, "a list of plant specs")
    fe = d["front_end"]
    _no_unknown(source, "front_end: ", fe, ("kind", "options"))
    try:
        fe_class = front_end_class(fe.get("kind"), "front_end.kind")
    except ProblemError as exc:
        raise SolutionFileError(f"{source}: {exc}") from None
    _expect(source, "front_end.options", fe.get("options", {}), dict, "a table")
    _no_unknown(source, "move: ", d["move"], tuple(sorted(Move.__dataclass_fields__)))
    traj = d.get("trajectory", {})
    _no_unknown(source, "trajectory: ", traj, ("node_states", "node_times_s"))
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
    try:
        decision = fe_class.Decision.from_dict(d.get("decision", {}), cmd)
    except ProblemError as exc:
        raise SolutionFileError(f"{source}: {exc}") from None
    rate = decision.get("drive_rate_hz")
    if rate is not None and rate != move.drive_rate_hz:
        raise SolutionFileError(f"{source}: decision.drive_rate_hz: {rate!r} does not match move.drive_rate_hz "
                                f"{move.drive_rate_hz!r}")
    if cmd.peak() > move.torque_limit * (1 + 1e-9):
        raise SolutionFileError(f"{source}: command.values: peak {cmd.peak():.6g} exceeds move.torque_limit "
                                f"{move.torque_limit:g}")
    return Solution(
        status=d["status"], command=cmd, move=move, plant_spec=d["plant"], front_end=str(fe["kind"]),
        front_end_options=dict(fe.get("options", {})), decision=decision, node_times_s=node_times,
        node_states=node_states.reshape(-1, plant.nx), scenario_specs=list(d.get("scenarios", [])),
        stats=dict(d.get("stats", {})), checks=dict(d.get("checks", {})), problem=dict(d.get("problem", {})),
    )


def save_solution(sol: Solution, path: str | os.PathLike) -> Path:
    """Write a solution file (JSON, atomic)."""
    text = json.dumps(solution_to_dict(sol), indent=1, default=_json_default, allow_nan=True)
    return write_atomic(path, text + "\n")


def load_solution(path: str | os.PathLike) -> Solution:
    p = Path(path)
    text = read_text(p, "solution", SolutionFileError)
    try:
        d = json.loads(text)
    except json.JSONDecodeError as exc:
        raise SolutionFileError(f"{p}: corrupt JSON: {exc}") from None
    except RecursionError:
        raise SolutionFileError(f"{p}: corrupt JSON: nested too deeply") from None
    try:
        return solution_from_dict(d, str(p))
    except RecursionError:
        raise SolutionFileError(f"{p}: malformed solution: nested too deeply") from None


# ---------------------------------------------------------------------------------------
# drive export


def export_csv(sol: Solution, path: str | os.PathLike, rate_hz: float | None = None, reference: bool = False,
               *, resample: bool = False, table: Any = None) -> Path:
    """Write a drive's torque table as CSV (atomic) and return the path.

    Header ``t_s,torque_Nm`` (``t_s,force_N`` for a plant whose input is in N), then one row per
    sample, full precision: row ``k`` is ``t_k = k / rate`` and the input the drive holds on
    ``[t_k, t_k + 1/rate)``. There is no row at or after the end of the move: the last row is
    ``k = rows - 1``, and from ``rows / rate`` on the drive holds ``table.hold_after`` (the gravity
    torque on the nonlinear plant, 0 on the linear model). A resampled table has
    ``rows = ceil(move_time * rate)``; its last row is the mean over its period of the command's
    tail and ``hold_after``.

    The rows are ``table`` if given, else :func:`wb_ocp.analysis.drive.drive_table` of ``sol``
    at ``rate_hz`` (default the design rate): exactly the designed samples at the design rate,
    else the impulse-preserving resample (``resample=True`` is needed for a sampled design at
    another rate). ``reference=True`` adds the columns ``position_ref_<unit>`` and
    ``velocity_ref_<unit>_s`` (``<unit>`` the plant's position unit, ``rad`` or ``m``): the nominal
    design plant's response to the designed command at ``t_k``.
    """
    from .analysis.drive import drive_table, reference_at
    from .analysis.report import nominal_plant

    if table is None:
        table = drive_table(sol, rate_hz, resample=resample)
    plant = nominal_plant(sol)
    t = table.times_s
    cols = ["t_s", "force_N" if plant.input_unit == "N" else "torque_Nm"]
    rows = [t, table.values]
    if reference:
        x = reference_at(sol, t, plant)
        pi = plant.position_index
        unit = plant.position_unit
        rows += [x[:, pi], x[:, pi + 1]]
        cols += [f"position_ref_{unit}", f"velocity_ref_{unit}_s"]
    lines = [",".join(cols)] + [",".join(repr(float(v)) for v in r) for r in zip(*rows)]
    return write_atomic(path, "\n".join(lines) + "\n")
