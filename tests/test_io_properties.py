"""Property-based tests of both loaders: whatever the input, only ProblemError; valid moves round-trip."""

import json
import math

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wb_ocp import Command, Move, Solution
from wb_ocp.errors import ProblemError, SolutionFileError
from wb_ocp.front_ends.bang_bang import BangBangDecision
from wb_ocp.io import loads_problem, parse_problem, solution_from_dict, solution_to_dict
from wb_ocp.plants import LinearWireBonder

SETTINGS = settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.too_slow])

BASE = {
    "plant": {"kind": "wire-bonder-linear", "inertia_factor": 1.6},
    "move": {"name": "m", "unit": "deg", "start": 0.0, "end": 6.6, "torque_limit": 1.6949},
    "front_end": {"kind": "bang-bang", "robust": 1},
}
BASE_TEXT = """title = "t"
[plant]
kind = "wire-bonder-linear"
inertia_factor = 1.6
[move]
unit = "deg"
start = 0.0
end = 6.6
torque_limit = 1.6949
[front_end]
kind = "bang-bang"
robust = 1
[transcription]
intervals = 100
"""
SECTIONS = ["plant", "move", "front_end", "transcription", "solver", "robustness", "evaluation", "cycle", "bogus"]
KEYS = ["kind", "inertia_factor", "omega", "zeta", "J", "b", "omega_scale", "amplifier_lag", "A", "B",
        "tip_acceleration", "start", "end", "unit", "torque_limit", "vibration_limit", "vibration_budget",
        "terminal_velocity", "start_state", "end_state", "name", "robust", "intervals", "refine",
        "nodes_per_segment", "substeps", "tol", "max_iter", "print_level", "options", "waypoints", "names",
        "dwell_total", "combine", "zeta_scale", "plant", "bogus", "theta_min_deg", "r2"]

scalars = st.one_of(
    st.none(), st.booleans(), st.integers(-10**6, 10**6), st.integers(), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=12), st.sampled_from(["deg", "rad", "m", "lti", "two-mass", "wire-bonder-nonlinear", "each",
                                           "product", "ipopt", "fatrop", "bang-bang"]),
)
values = st.recursive(scalars, lambda inner: st.one_of(st.lists(inner, max_size=5),
                                                      st.dictionaries(st.sampled_from(KEYS), inner, max_size=4)),
                      max_leaves=12)


def only_problem_errors(fn, *args):
    try:
        fn(*args)
    except ProblemError as exc:
        assert str(exc) and "\n" not in str(exc).strip()


@SETTINGS
@given(st.lists(st.tuples(st.sampled_from(SECTIONS), st.sampled_from(KEYS), values, st.booleans()), max_size=4))
def test_mutated_problem_documents_raise_only_problem_error(mutations):
    doc = json.loads(json.dumps(BASE))
    for section, key, value, delete in mutations:
        table = doc.setdefault(section, {})
        if not isinstance(table, dict):
            doc[section] = value
            continue
        if delete:
            table.pop(key, None)
        else:
            table[key] = value
    only_problem_errors(parse_problem, doc)


@SETTINGS
@given(st.lists(st.tuples(st.integers(0, len(BASE_TEXT)), st.integers(0, 4), st.text(max_size=4)), max_size=4))
def test_mutated_problem_text_raises_only_problem_error(edits):
    text = BASE_TEXT
    for pos, cut, insert in edits:
        pos = min(pos, len(text))
        text = text[:pos] + insert + text[pos + cut:]
    only_problem_errors(loads_problem, text)


@SETTINGS
@given(st.dictionaries(st.sampled_from(SECTIONS), st.dictionaries(st.sampled_from(KEYS), values, max_size=5),
                       max_size=5))
def test_random_problem_documents_raise_only_problem_error(doc):
    only_problem_errors(parse_problem, doc)


# -- solution files --------------------------------------------------------------------

PLANT = LinearWireBonder(inertia_factor=1.6)
# Valid angles only: no subnormals, and moves of at least 1e-3 deg (a 5e-324 deg "move" is 0 rad: no move).
DEG = st.floats(-30.0, 120.0, allow_nan=False, allow_subnormal=False)
MIN_MOVE_DEG = 1e-3


def synthetic_solution(start_deg: float, end_deg: float, limit: float, durations: list[float]) -> Solution:
    """A bang-bang solution object (not solved: the loaders do not care) with consistent fields."""
    move = Move(math.radians(start_deg), math.radians(end_deg), torque_limit=limit, name="random")
    signs = [1 if i % 2 == 0 else -1 for i in range(len(durations))]
    knots = np.concatenate([[0.0], np.cumsum(durations)])
    cmd = Command(knots, np.array(signs, float) * limit, "zoh", 0.0, 0.0, label="random")
    states = np.outer(np.linspace(move.start, move.end, len(durations) + 1), [1.0, 0.0, 1.0, 0.0])
    return Solution(status="optimal", command=cmd, move=move, plant_spec=PLANT.spec(), front_end="bang-bang",
                    front_end_options={"refine": True},
                    decision=BangBangDecision(signs=tuple(signs), durations_s=tuple(float(d) for d in durations)),
                    node_times_s=knots, node_states=states, scenario_specs=[PLANT.spec()],
                    stats={"iterations": 3, "solve_time_s": 0.01}, checks={}, problem={"robust": 0})


moves = st.tuples(DEG, DEG, st.floats(1e-3, 1e3), st.lists(st.floats(1e-6, 1e-2), min_size=1, max_size=8)).filter(
    lambda m: abs(m[0] - m[1]) >= MIN_MOVE_DEG)


@SETTINGS
@given(moves)
def test_random_valid_solutions_round_trip_exactly(m):
    sol = synthetic_solution(*m)
    text = json.dumps(solution_to_dict(sol), indent=1)
    back = solution_from_dict(json.loads(text), "mem")
    assert json.dumps(solution_to_dict(back), indent=1) == text
    assert back.move == sol.move
    np.testing.assert_array_equal(back.command.knots_s, sol.command.knots_s)


@SETTINGS
@given(moves)
def test_random_valid_moves_round_trip_through_toml(m):
    start, end, limit, _ = m
    text = BASE_TEXT.replace("start = 0.0", f"start = {start!r}").replace("end = 6.6", f"end = {end!r}").replace(
        "torque_limit = 1.6949", f"torque_limit = {limit!r}")
    move = loads_problem(text).move
    assert move.start == math.radians(start) and move.end == math.radians(end) and move.torque_limit == limit
    assert Move.from_dict(json.loads(json.dumps(move.to_dict()))) == move


PATHS = [("version",), ("schema",), ("status",), ("move",), ("move", "start"), ("move", "end"),
         ("move", "torque_limit"), ("move", "start_state"), ("plant",), ("plant", "kind"), ("plant", "params"),
         ("plant", "robust_order"), ("plant", "inertia_factor"), ("scenarios",), ("front_end",),
         ("front_end", "kind"), ("front_end", "options"), ("decision",), ("decision", "signs"),
         ("decision", "durations_s"), ("command",), ("command", "knots_s"), ("command", "values"),
         ("command", "hold"), ("command", "hold_after"), ("trajectory",), ("trajectory", "node_states"),
         ("trajectory", "node_times_s"), ("stats",), ("extra",), ("plant", "params", "omega")]


@SETTINGS
@given(moves, st.lists(st.tuples(st.sampled_from(PATHS), values, st.booleans()), min_size=1, max_size=3))
def test_mutated_solution_files_raise_only_solution_file_error(m, mutations):
    doc = json.loads(json.dumps(solution_to_dict(synthetic_solution(*m))))
    for path, value, delete in mutations:
        node = doc
        for k in path[:-1]:
            node = node.get(k) if isinstance(node, dict) else None
        if not isinstance(node, dict):
            continue
        if delete:
            node.pop(path[-1], None)
        else:
            node[path[-1]] = value
    try:
        solution_from_dict(doc, "mutated.json")
    except SolutionFileError as exc:
        assert str(exc).startswith("mutated.json: ") and "\n" not in str(exc)
