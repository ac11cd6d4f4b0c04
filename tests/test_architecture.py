"""The architecture as a test: the layer order, imports in isolation, and plugins that take one
class plus one registry line (issue 9).

The toy front end and the toy plant are defined here, outside the package, on purpose: if adding
them needed an edit anywhere in ``wb_ocp``, these tests could not be written.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np
import pytest

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "tools"))
import layers  # noqa: E402

import wb_ocp  # noqa: E402
from wb_ocp.command import Command  # noqa: E402
from wb_ocp.front_ends import FRONT_ENDS, register  # noqa: E402
from wb_ocp.front_ends.base import FrontEnd, FrontEndResult, option  # noqa: E402
from wb_ocp.io import load_solution, loads_problem, save_solution  # noqa: E402
from wb_ocp.ocp.transcription import FrontEndNLP, NLPData, Schedule  # noqa: E402
from wb_ocp.plants import PLANTS, register_plant  # noqa: E402
from wb_ocp.plants.base import Plant, RigidBody  # noqa: E402
from wb_ocp.solution import Decision, decision_field  # noqa: E402
from wb_ocp.validation import no_unknown_keys, positive  # noqa: E402


def test_layer_order_holds_for_every_import():
    # tools/layers.py parses every module (module-level and function-level imports)
    assert layers.violations() == []


SUBPACKAGES = ["wb_ocp.plants", "wb_ocp.ocp", "wb_ocp.baselines", "wb_ocp.solution", "wb_ocp.front_ends",
               "wb_ocp.analysis", "wb_ocp.io", "wb_ocp.design", "wb_ocp.cycle", "wb_ocp.cli"]


@pytest.mark.parametrize("name", SUBPACKAGES)
def test_each_subpackage_imports_in_isolation_without_higher_layers(name):
    code = (f"import sys, json; import {name}; "
            "print(json.dumps(sorted(m for m in sys.modules if m.startswith('wb_ocp'))))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    loaded = json.loads(out.stdout)
    mine = layers.layer_of(name)
    higher = [m for m in loaded if layers.layer_of(m) > mine
              and not any(m == t or m.startswith(t + ".") for _, t in layers.EXCEPTIONS)]
    assert name in loaded and higher == []


# -- a toy front end: "coast-bang" (+Tm, coast, -Tm), one class plus one registry line ---------------


@dataclass(frozen=True)
class CoastBangOptions:
    coast_min_s: float = option(0.0, "shortest coast, s")

    def __post_init__(self) -> None:
        if self.coast_min_s < 0:
            raise wb_ocp.ProblemError("front_end.coast_min_s: must be >= 0")


@dataclass(frozen=True)
class CoastBangDecision(Decision):
    durations_s: tuple[float, ...] = decision_field("floats", help="accelerate, coast, brake")

    def validate(self, command: Command) -> None:
        if len(self.durations_s) != 3 or abs(sum(self.durations_s) - command.duration_s) > 1e-9:
            raise wb_ocp.ProblemError("decision.durations_s: three arcs summing to the move time")


class CoastBang(FrontEnd):
    name = "coast-bang"
    Options = CoastBangOptions
    Decision = CoastBangDecision

    def design(self, ctx) -> FrontEndResult:
        levels = ca.DM([1.0, 0.0, -1.0]) * ctx.move.direction
        fe = FrontEndNLP(n_p=3, build=lambda p, limit: Schedule(durations=p, segment_group=[0, 1, 2],
                                                                 u_start=levels * limit, u_end=levels * limit),
                         structure_key=f"coast-bang{ctx.move.direction:+.0f}")
        tr = ctx.transcription_for(fe, 3)
        d0 = np.full(3, ctx.rigid.move_time_s / 3)
        u = np.asarray(levels).ravel() * ctx.limit
        guesses = ctx.propagate(tr, d0, u, u)
        data = NLPData(p0=d0, p_lb=np.array([0.0, self.coast_min_s, 0.0]), p_ub=np.full(3, ctx.t_bounds[1]),
                       p_scale=d0, limit=ctx.limit, x_start=ctx.x_start, x_end=ctx.x_end, x_guess=guesses,
                       x_scale=ctx.state_scale(guesses), t_scale=d0.sum())
        res = ctx.run(tr, data, "coast-bang")
        knots = np.concatenate([[0.0], np.cumsum(res.p)])
        cmd = Command(knots, u, "zoh", ctx.hold_after, ctx.hold_before, label="coast-bang")
        return FrontEndResult("optimal" if res.success else res.return_status, cmd,
                              CoastBangDecision(tuple(float(v) for v in res.p)), res.node_times, res.x[0])


@pytest.fixture
def coast_bang():
    register(CoastBang)  # the one registry line
    yield CoastBang
    FRONT_ENDS.pop(CoastBang.name)


DOUBLE_INTEGRATOR = """
[plant]
kind = "lti"
A = [[0.0, 1.0], [0.0, 0.0]]
B = [0.0, 1.0]
tip_acceleration = [0.0, 0.0]
[move]
unit = "m"
start = 0.0
end = 1.0
torque_limit = 1.0
[front_end]
kind = "coast-bang"
coast_min_s = {coast}
"""


def test_a_toy_front_end_solves_reads_and_round_trips(coast_bang, tmp_path):
    # Source: the double integrator from rest to rest over 1 m with |u| <= 1 takes T = 2 s (Kirk 1970);
    # with a coast of c seconds forced, a (T - c)/2 accelerate/brake pair covers 1 m: a^2 + a c = 1.
    prob = loads_problem(DOUBLE_INTEGRATOR.format(coast=0.0))
    sol = wb_ocp.solve_problem(prob)
    assert sol.front_end == "coast-bang" and sol.move_time_s == pytest.approx(2.0, rel=1e-6)
    c = 0.5
    a = (-c + math.sqrt(c * c + 4.0)) / 2.0
    forced = wb_ocp.solve_problem(loads_problem(DOUBLE_INTEGRATOR.format(coast=c)))
    assert forced.decision.durations_s == pytest.approx((a, c, a), rel=1e-6)
    path = save_solution(forced, tmp_path / "cb.json")
    back = load_solution(path)
    assert isinstance(back.decision, CoastBangDecision) and back.decision == forced.decision
    report, _ = wb_ocp.evaluate(back, prob.plant)
    assert abs(report.end_position_error) < 1e-8
    with pytest.raises(wb_ocp.ProblemError, match="coast_min_s"):
        loads_problem(DOUBLE_INTEGRATOR.format(coast=-1.0))


# -- a toy plant: a point mass (not LTI as far as wb_ocp knows), one class plus one registry line ---------


class PointMass(Plant):
    """``m xdd = u``; the "tip" is the mass itself (its acceleration)."""

    kind = "point-mass"
    state_names = ("x", "v")
    position_unit = "m"
    input_unit = "N"

    def __init__(self, mass: float = 2.0) -> None:
        self.mass = positive("mass", mass)

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> PointMass:
        return cls(spec["mass"])

    @classmethod
    def from_table(cls, t: dict[str, Any], section: str = "plant") -> PointMass:
        no_unknown_keys(section, t, {"kind", "mass"})
        return cls(positive(f"{section}.mass", t.get("mass", 2.0)))

    def ode_expr(self, x, u):
        return ca.vertcat(x[1], u / self.mass)

    def tip_expr(self, x, u):
        return u / self.mass

    def rest_state(self, position: float) -> np.ndarray:
        return np.array([position, 0.0])

    def spec(self) -> dict[str, Any]:
        return {"kind": self.kind, "mass": self.mass, "robust_order": 0}

    def rigid_body(self) -> RigidBody:
        return RigidBody(self.mass, 0.0)


@pytest.fixture
def point_mass():
    register_plant(PointMass)  # the one registry line
    yield PointMass
    PLANTS.pop(PointMass.kind)


def test_a_toy_plant_is_designed_on_from_a_problem_file(point_mass, tmp_path):
    # Source: rest to rest over d with |F| <= Fm on mass m: T = 2 sqrt(d m / Fm), switch at T/2.
    text = DOUBLE_INTEGRATOR.replace(
        'kind = "lti"\nA = [[0.0, 1.0], [0.0, 0.0]]\nB = [0.0, 1.0]\ntip_acceleration = [0.0, 0.0]',
        'kind = "point-mass"\nmass = 2.0').replace('kind = "coast-bang"\ncoast_min_s = {coast}', 'kind = "bang-bang"')
    prob = loads_problem(text)
    assert isinstance(prob.plant, PointMass) and not prob.plant.is_lti  # the nonlinear (RK4) path
    sol = wb_ocp.solve_problem(prob)
    T = 2.0 * math.sqrt(1.0 * 2.0 / 1.0)
    assert sol.move_time_s == pytest.approx(T, rel=1e-6)
    assert sol.switch_times_s == pytest.approx([T / 2], rel=1e-6)
    back = load_solution(save_solution(sol, tmp_path / "pm.json"))
    assert isinstance(back.design_plant(), PointMass) and back.design_plant().mass == 2.0
    # the solution samples its own trajectory: at the switch, half way and at full speed
    s = sol.sample([T / 2])
    assert s.position[0] == pytest.approx(0.5, rel=1e-9) and s.x[0, 1] == pytest.approx(T / 2 / 2.0, rel=1e-9)
