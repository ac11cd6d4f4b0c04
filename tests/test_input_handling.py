"""Issue 12, items 10 and 11: bad input is one clean error naming the key, never a traceback or a silent coercion.

Each case: the reproducer from the issue in, a :class:`ProblemError` (or :class:`SolutionFileError`) naming the
key out; through the CLI (``wb_ocp.cli.main``) exit 2 and exactly one line on stderr, nothing written.
"""

import copy
import json
import math
from pathlib import Path

import pytest

import wb_ocp
from wb_ocp.baselines.rigid_body import amplitude_from_time, switch_fraction, time_from_amplitude
from wb_ocp.cli import main
from wb_ocp.errors import ProblemError, SolutionFileError
from wb_ocp.io import load_solution, loads_problem, solution_from_dict
from wb_ocp.ocp.problem import MIN_AMPLITUDE, Cycle, Move
from wb_ocp.plants import LinearWireBonder, LTIPlant, NonlinearWireBonder, from_spec

ROOT = Path(__file__).resolve().parent.parent
DI = (ROOT / "problems" / "double_integrator.toml").read_text()  # lti plant with state_names, solves in ~0.1 s
WB = """
[plant]
kind = "wire-bonder-linear"
[move]
name = "clamp"
unit = "deg"
start = 0.0
end = 6.6
"""


def edit(text: str, old: str, new: str) -> str:
    assert old in text
    return text.replace(old, new)


def cli_error(argv: list[str], capsys) -> str:
    """Run the CLI; assert exit 2 and one stderr line; return it."""
    capsys.readouterr()
    assert main(argv) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture(scope="module")
def solutions(tmp_path_factory):
    """Solution documents of the double integrator (lti) and of the linear wire bonder."""
    d = tmp_path_factory.mktemp("ih")
    out = {}
    for name, text in (("lti", DI), ("wb", WB)):
        (d / f"{name}.toml").write_text(text)
        assert main(["solve", str(d / f"{name}.toml"), "--quiet", "--out", str(d / f"{name}.json")]) == 0
        out[name] = json.loads((d / f"{name}.json").read_text())
    return out


def write_json(tmp_path: Path, doc: dict, name: str = "bad.json") -> Path:
    f = tmp_path / name
    f.write_text(json.dumps(doc))
    return f


def export_error(tmp_path: Path, sol: Path, capsys) -> str:
    csv = tmp_path / "x.csv"
    line = cli_error(["export", str(sol), "--csv", str(csv), "--rate", "1000"], capsys)
    assert not csv.exists()
    return line


# -- item 10 ----------------------------------------------------------------------------


def test_deeply_nested_json_solution_file(tmp_path, capsys):
    # 100000 nested arrays: json.loads raised RecursionError (a traceback in the CLI)
    f = tmp_path / "deep.json"
    f.write_text("[" * 100_000 + "]" * 100_000)
    with pytest.raises(SolutionFileError, match="nested too deeply"):
        load_solution(f)
    assert "deep.json: corrupt JSON: nested too deeply" in export_error(tmp_path, f, capsys)


def test_deeply_nested_toml_problem_file(tmp_path, capsys):
    text = "x = " + "[" * 100_000 + "]" * 100_000
    with pytest.raises(ProblemError, match="malformed TOML: nested too deeply"):
        loads_problem(text)
    f = tmp_path / "deep.toml"
    f.write_text(text)
    assert "malformed TOML: nested too deeply" in cli_error(["solve", str(f), "--quiet"], capsys)


@pytest.mark.parametrize("value", ["5", '"xy"', "[1, 2]"])
def test_state_names_in_a_plant_table(value, tmp_path, capsys):
    # 5 raised TypeError; "xy" became the names ("x", "y") of a 2-state plant
    text = edit(DI, 'state_names = ["x", "v"]', f"state_names = {value}")
    with pytest.raises(ProblemError, match=r"^plant\.state_names: expected a list of strings"):
        loads_problem(text)
    f = tmp_path / "p.toml"
    f.write_text(text)
    out = tmp_path / "s.json"
    assert "plant.state_names: expected a list of strings" in cli_error(["solve", str(f), "--out", str(out)], capsys)
    assert not out.exists()


@pytest.mark.parametrize("value", [5, "xy"])
def test_state_names_in_a_plant_spec(value, solutions, tmp_path, capsys):
    doc = copy.deepcopy(solutions["lti"])
    assert doc["plant"]["state_names"] == ["x", "v"]
    doc["plant"]["state_names"] = value
    with pytest.raises(SolutionFileError, match="state_names: expected a list of strings"):
        solution_from_dict(doc, "f.json")
    assert "state_names: expected a list of strings" in export_error(tmp_path, write_json(tmp_path, doc), capsys)
    with pytest.raises(ProblemError, match="state_names: expected a list of strings"):
        LTIPlant([[0.0, 1.0], [0.0, 0.0]], [0.0, 1.0], [0.0, 0.0], state_names=value)


def _theta_series(t: float, Tm: float, J: float, b: float) -> float:
    """Eq. 6.13/6.14 for small ``a = b t / J``, written independently: ``2 x - 1 = 2 ln(cosh(a/2)) / a`` and
    ``ln cosh h = h^2/2 - h^4/12 + h^6/45``, so ``theta = Tm t^2 / (4 J) (1 - a^2/24 + a^4/360)`` (error a^6)."""
    a = b * t / J
    return Tm * t**2 / (4 * J) * (1 - a**2 / 24 + a**4 / 360)


@pytest.mark.parametrize("amplitude", [1e-6, 1e-7, 3e-8, 1e-8, 1e-10, 1e-12])
def test_tiny_rigid_body_move_has_its_time(amplitude):
    # brentq raised "f(a) and f(b) must have different signs" for 1e-7, 3e-8, 1e-8 and 1e-12 rad: eq. 6.14 as
    # Tm t (2x - 1)/b loses digits to cancellation (2x - 1 ~ a/4 with a ~ 1e-4) and the bracket's ends had one sign.
    plant = LinearWireBonder()
    rb = plant.rigid_body()
    Tm = 1.6949  # SPEC torque limit, N*m
    r = time_from_amplitude(amplitude, Tm, rb.inertia, rb.damping)
    assert r.amplitude == pytest.approx(amplitude, rel=1e-12, abs=0)
    assert _theta_series(r.move_time_s, Tm, rb.inertia, rb.damping) == pytest.approx(amplitude, rel=1e-13, abs=0)
    a = rb.damping * r.move_time_s / rb.inertia
    assert r.switch_fraction - 0.5 == pytest.approx(a / 8 - a**3 / 192, rel=1e-9)  # x = 1/2 + ln(cosh(a/2))/a
    assert r.move_time_s >= 2 * math.sqrt(amplitude * rb.inertia / Tm)  # the undamped time is a lower bound


@pytest.mark.parametrize("a", [1e-3, 0.3, 0.999, 1.001, 3.0])
def test_rigid_body_formula_unchanged_where_it_was_accurate(a):
    # the closed forms of eq. 6.13/6.14 as written in the thesis (no cancellation for a of order 1)
    J, b, Tm = 2.0, 0.5, 1.5
    t = a * J / b
    x = 1 + math.log((1 + math.exp(-a)) / 2) / a
    assert switch_fraction(t, J, b) == pytest.approx(x, rel=1e-13 / min(a, 1))
    theta = Tm * t * (2 * x - 1) / b
    assert amplitude_from_time(t, Tm, J, b).amplitude == pytest.approx(theta, rel=1e-12 / min(a, 1) ** 2)


def test_move_below_the_smallest_amplitude_is_refused(tmp_path, capsys):
    assert MIN_AMPLITUDE == 1e-8  # 100 x IPOPT's default end-state tolerance 1e-10 (wb_ocp.ocp.problem)
    with pytest.raises(ProblemError, match=r"^move\.end: .* below the smallest valid amplitude 1e-08"):
        Move(0.0, 5e-9)
    Move(0.0, MIN_AMPLITUDE)  # the smallest valid move itself is accepted
    f = tmp_path / "tiny.toml"
    f.write_text(edit(WB, 'unit = "deg"\nstart = 0.0\nend = 6.6', 'unit = "rad"\nstart = 0.0\nend = 1e-10'))
    assert "smallest valid amplitude 1e-08" in cli_error(["solve", str(f)], capsys)


def test_move_of_1e_7_rad_solves(tmp_path, capsys):
    # the reproducer (a 1e-7 rad move) is above the smallest amplitude: it is designed, not refused
    f = tmp_path / "tiny.toml"
    f.write_text(edit(WB, 'unit = "deg"\nstart = 0.0\nend = 6.6', 'unit = "rad"\nstart = 0.0\nend = 1e-7'))
    assert main(["solve", str(f), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    rb = LinearWireBonder().rigid_body()
    t_rigid = time_from_amplitude(1e-7, 1.6949, rb.inertia, rb.damping).move_time_s
    assert out["status"] == "optimal"
    assert out["move_time_s"] > t_rigid  # the rigid-body time is a lower bound of every move time


def test_sensitivity_plot_with_an_unknown_format(solutions, tmp_path, capsys):
    sol = write_json(tmp_path, solutions["wb"], "s.json")
    line = cli_error(["sensitivity", str(sol), "--plot", str(tmp_path / "x.abc")], capsys)
    assert "--plot: unknown figure format 'abc'" in line and "png" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.json"]


@pytest.mark.parametrize("value", ["false", "true", 0, 1, None])
def test_amplifier_lag_in_a_plant_spec_must_be_a_boolean(value, solutions, tmp_path, capsys):
    # "false" was read as True (bool("false")), a 5-state plant against 4-state trajectories
    doc = copy.deepcopy(solutions["wb"])
    assert doc["plant"]["amplifier_lag"] is False
    doc["plant"]["amplifier_lag"] = value
    with pytest.raises(SolutionFileError, match="amplifier_lag: expected true or false"):
        solution_from_dict(doc, "f.json")
    assert "amplifier_lag: expected true or false" in export_error(tmp_path, write_json(tmp_path, doc), capsys)
    for cls in (LinearWireBonder, NonlinearWireBonder):
        spec = {**cls().spec(), "amplifier_lag": value}
        with pytest.raises(ProblemError, match="amplifier_lag: expected true or false"):
            from_spec(spec)
        with pytest.raises(ProblemError, match="amplifier_lag: expected true or false"):
            cls(amplifier_lag=value)


@pytest.mark.parametrize("value", [1.7, "1", True, -1, 5])
def test_robust_order_in_a_plant_spec_must_be_an_integer(value, solutions, tmp_path, capsys):
    # 1.7 was truncated to 1 by int()
    doc = copy.deepcopy(solutions["wb"])
    doc["plant"]["robust_order"] = value
    with pytest.raises(SolutionFileError, match=r"robust_order: (expected|must be) an integer in \[0, 4\]"):
        solution_from_dict(doc, "f.json")
    assert "robust_order" in export_error(tmp_path, write_json(tmp_path, doc), capsys)


def test_plant_spec_scales_must_be_numbers():
    spec = {**LinearWireBonder().spec(), "omega_scale": "1.05"}  # float("1.05") was accepted
    with pytest.raises(ProblemError, match="omega_scale: expected a number"):
        from_spec(spec)


@pytest.mark.parametrize("value", ["5", "true", "[1]"])
def test_title_must_be_a_string(value, tmp_path, capsys):
    text = edit(DI, 'title = "double integrator"', f"title = {value}")
    with pytest.raises(ProblemError, match=r"^title: expected a string"):
        loads_problem(text)
    f = tmp_path / "p.toml"
    f.write_text(text)
    assert "title: expected a string" in cli_error(["solve", str(f)], capsys)


def test_nul_in_a_move_name_is_refused_at_parse_time(solutions, tmp_path, capsys):
    # was raised only after solving, when the name became a file name
    text = edit(DI, 'name = "double_integrator"', 'name = "a\\u0000b"')
    with pytest.raises(ProblemError, match=r"^move\.name: control character '\\x00'"):
        loads_problem(text)
    f = tmp_path / "p.toml"
    f.write_text(text)
    out = tmp_path / "s.json"
    assert "move.name: control character" in cli_error(["solve", str(f), "--out", str(out)], capsys)
    assert not out.exists()
    with pytest.raises(ProblemError, match=r"^cycle\.names\[1\]: control character"):
        Cycle.build([0.0, 0.1, 0.0], ["up", "do\x00wn"])
    doc = copy.deepcopy(solutions["lti"])
    doc["move"]["name"] = "a\x00b"
    with pytest.raises(SolutionFileError, match="move.name: control character"):
        solution_from_dict(doc, "f.json")


# -- item 11: the Python API ----------------------------------------------------------


@pytest.fixture(scope="module")
def di_problem():
    return loads_problem(DI)


@pytest.mark.parametrize("kw, message", [
    ({"transcription": "x"}, "transcription: expected a MultipleShooting, got str"),
    ({"solver": "x"}, "solver: expected a SolverOptions, got str"),
    ({"warm_start": 5}, "warm_start: expected a Solution or a solution file path, got int"),
])
def test_solve_with_a_wrong_type(kw, message, di_problem):
    with pytest.raises(ProblemError, match=message):
        wb_ocp.solve(di_problem.plant, di_problem.move, **kw)


@pytest.mark.parametrize("key, value", [("start_state", 5), ("end_state", "ab"), ("start_state", {"x": 1.0}),
                                        ("end_state", [0.0, "v"])])
def test_move_with_a_wrong_state_type(key, value):
    with pytest.raises(ProblemError, match=rf"^move\.{key}"):
        Move(0.0, 1.0, **{key: value})


def test_move_states_accept_any_sequence_of_numbers():
    import numpy as np

    m = Move(0.0, 1.0, start_state=np.array([0.0, 0.0]), end_state=[1, 0.0])
    assert m.start_state == (0.0, 0.0) and m.end_state == (1.0, 0.0)


@pytest.mark.parametrize("value", [5, None, b"[plant]", Path("p.toml")])
def test_loads_problem_needs_text(value):
    with pytest.raises(ProblemError, match="expected the TOML text as a string"):
        loads_problem(value)
