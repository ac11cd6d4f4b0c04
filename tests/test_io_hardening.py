"""Every bad-input class -> exit 2 and one line naming the key and the valid values; nothing half-written."""
# ruff: noqa: E501  (a table of inputs and the messages they must give reads best one case a line)

import copy
import json

import pytest

from wb_ocp.cli import main
from wb_ocp.errors import ProblemError, SolutionFileError
from wb_ocp.io import load_solution, loads_problem, solution_from_dict

GOOD = """
[plant]
kind = "wire-bonder-linear"
inertia_factor = 1.6
[move]
name = "clamp"
unit = "deg"
start = 0.0
end = 6.6
torque_limit = 1.6949
[front_end]
kind = "bang-bang"
robust = 0
"""


def bad(old: str, new: str) -> str:
    assert old in GOOD
    return GOOD.replace(old, new)


# (document, text the one-line message must contain)
TOML_CASES = {
    "unknown key": (bad("[move]", "[move]\nspeed = 1"), "[move] unknown key 'speed'; valid keys: drive_rate_hz, end"),
    "unknown table": (GOOD + "\n[extras]\na = 1\n", "unknown key 'extras'; valid keys: cycle"),
    "wrong type": (bad("torque_limit = 1.6949", 'torque_limit = "big"'), "move.torque_limit: expected a number"),
    "bool for number": (bad("torque_limit = 1.6949", "torque_limit = true"), "move.torque_limit: expected a number"),
    "nan": (bad("torque_limit = 1.6949", "torque_limit = nan"), "move.torque_limit: must be finite"),
    "inf": (bad("end = 6.6", "end = inf"), "move.end: must be finite"),
    "negative limit": (bad("torque_limit = 1.6949", "torque_limit = -1.0"), "move.torque_limit: must be > 0"),
    "zero limit": (bad("torque_limit = 1.6949", "torque_limit = 0"), "move.torque_limit: must be > 0"),
    "zero vibration limit": (bad("torque_limit = 1.6949", "vibration_limit = 0.0"), "move.vibration_limit: must be"),
    # Source: SPEC 2, crank operating range -30 ... 120 deg (Z-limit sensor)
    "angle above 120": (bad("end = 6.6", "end = 120.5"), "move.end: 120.5 deg is outside the operating range [-30, 120]"),
    "angle below -30": (bad("start = 0.0", "start = -30.5"), "move.start: -30.5 deg is outside the operating range"),
    "malformed": (GOOD + "\n[[[\n", "malformed TOML"),
    "unknown front end": (bad('kind = "bang-bang"', 'kind = "x"'), "front_end.kind: unknown value 'x'; valid: bang-bang"),
    "unknown plant": (bad('kind = "wire-bonder-linear"', 'kind = "x"'), "plant.kind: unknown value 'x'; valid: wire-bonder"),
    "unknown unit": (bad('unit = "deg"', 'unit = "grad"'), "move.unit: unknown value 'grad'; valid: deg, rad, m"),
    "front-end option": (bad("robust = 0", "robust = 0\nspeed = 2"), "[front_end] unknown key 'speed'; valid keys: int"),
    "robust range": (bad("robust = 0", "robust = 9"), "front_end.robust: must be an integer in [0, 4]"),
    "robust type": (bad("robust = 0", "robust = 1.5"), "front_end.robust: expected an integer in [0, 4]"),
    "machine parameter": (bad("inertia_factor = 1.6", "J = -1.0"), "plant.J: must be > 0"),
    "plant scale": (bad("inertia_factor = 1.6", "omega_scale = 0"), "plant.omega_scale: must be > 0"),
    "move name type": (bad('name = "clamp"', "name = 3"), "move.name: expected a string"),
    "solver option name": (GOOD + "\n[solver]\noptions = { warp_speed = 1 }\n", "solver.options.warp_speed: ipopt rejects"),
    "solver option type": (GOOD + '\n[solver]\noptions = { mu_init = "x" }\n', "solver.options.mu_init: ipopt"),
    "solver print level": (GOOD + "\n[solver]\nprint_level = 2.5\n", "solver.print_level: expected an integer"),
    "solver name": (GOOD + '\n[solver]\nname = "snopt"\n', "solver.name: unknown solver 'snopt'; valid: ipopt"),
    "intervals": (GOOD + '\n[transcription]\nintervals = "x"\n', "transcription.intervals: expected an integer in [4, 5000]"),
}


@pytest.mark.parametrize("case", sorted(TOML_CASES))
def test_toml_bad_input_names_the_key(case):
    text, message = TOML_CASES[case]
    with pytest.raises(ProblemError) as exc:
        loads_problem(text)
    assert message in str(exc.value)
    assert "\n" not in str(exc.value)


@pytest.mark.parametrize("case", ["unknown key", "nan", "angle above 120", "malformed", "solver option name"])
def test_cli_toml_exit_2_one_line_nothing_written(case, tmp_path, capsys):
    text, message = TOML_CASES[case]
    prob = tmp_path / "p.toml"
    prob.write_text(text)
    out = tmp_path / "sol.json"
    assert main(["solve", str(prob), "--json", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0] and "Traceback" not in err[0]
    assert not out.exists() and list(tmp_path.iterdir()) == [prob]


def test_failing_solve_writes_no_file(tmp_path, capsys):
    prob = tmp_path / "p.toml"
    # IPOPT stops after one iteration: a solver failure (the IPOPT stages: the LTI fast path runs no IPOPT)
    prob.write_text(GOOD.replace("robust = 0", "robust = 0\nlti_fast = false") + "\n[solver]\nmax_iter = 1\n")
    out, plot = tmp_path / "sol.json", tmp_path / "fig.png"
    assert main(["solve", str(prob), "--out", str(out), "--plot", str(plot)]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("wb-ocp: solver failed")
    assert not out.exists() and not plot.exists() and list(tmp_path.iterdir()) == [prob]


# -- solution files --------------------------------------------------------------------


@pytest.fixture(scope="module")
def good_solution(tmp_path_factory):
    d = tmp_path_factory.mktemp("hard")
    prob = d / "p.toml"
    prob.write_text(GOOD)
    out = d / "good.json"
    assert main(["solve", str(prob), "--quiet", "--out", str(out)]) == 0
    return json.loads(out.read_text())


def _mut(doc, path, value=None, delete=False):
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value(node[path[-1]]) if callable(value) else value
    return d


SOLUTION_CASES = {
    "wrong version": (("version",), 2, "version: expected 1, got 2"),
    "wrong schema": (("schema",), "other", "schema: expected 'wb_ocp.solution'"),
    "missing key": (("command",), None, "missing key 'command'"),
    "unknown key": (("extra",), 1, "unknown key 'extra'; valid keys: schema"),
    "state count": (("trajectory", "node_states"), lambda v: [r[:3] for r in v], "3 states, the plant"),
    "node count": (("trajectory", "node_times_s"), lambda v: v[:-1], "node times but"),
    "robust mismatch": (("plant", "robust_order"), 1, "states, the plant has 6"),
    "nan in command": (("command", "values"), lambda v: [float("nan")] + v[1:], "knots and values must be finite"),
    "wrong type": (("move", "torque_limit"), "x", "move.torque_limit: expected a number"),
    "unknown move key": (("move", "speed"), 1, "move: unknown key 'speed'"),
    "unknown plant": (("plant", "kind"), "warp", "plant.kind: unknown kind 'warp'"),
    "unknown front end": (("front_end", "kind"), "warp", "front_end.kind: unknown front end 'warp'"),
    "angle out of range": (("move", "end"), 3.0, "move.end: 3 rad is outside the operating range"),
    "decision vs command": (("decision", "durations_s"), lambda v: [2 * v[0]] + v[1:], "does not match the command"),
    "table type": (("stats",), [1], "stats: expected a table"),
}


@pytest.mark.parametrize("case", sorted(SOLUTION_CASES))
def test_solution_file_errors_name_what_is_wrong(case, good_solution, tmp_path, capsys):
    path, value, message = SOLUTION_CASES[case]
    doc = _mut(good_solution, path, value, delete=value is None)
    with pytest.raises(SolutionFileError) as exc:
        solution_from_dict(doc, "f.json")
    assert message in str(exc.value)
    f = tmp_path / "bad.json"
    f.write_text(json.dumps(doc))
    csv = tmp_path / "x.csv"
    assert main(["export", str(f), "--csv", str(csv), "--rate", "1000"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0]
    assert not csv.exists()


@pytest.mark.parametrize("raw, message", [
    ("", "corrupt JSON"), ('{"schema": ', "corrupt JSON"), ("[1, 2]", "expected a JSON object"), ("\udcff", "cannot read")])
def test_corrupt_solution_files(raw, message, tmp_path):
    f = tmp_path / "bad.json"
    f.write_bytes(raw.encode("utf-8", "surrogateescape"))
    with pytest.raises(SolutionFileError, match=message):
        load_solution(f)
    with pytest.raises(SolutionFileError, match="no such solution file"):
        load_solution(tmp_path / "missing.json")


def test_bad_warm_start_file_exit_2(good_solution, tmp_path, capsys):
    prob = tmp_path / "p.toml"
    prob.write_text(GOOD)
    f = tmp_path / "ws.json"
    f.write_text(json.dumps(_mut(good_solution, ("version",), 99)))
    assert main(["solve", str(prob), "--warm-start", str(f), "--out", str(tmp_path / "o.json")]) == 2
    assert "version: expected 1, got 99" in capsys.readouterr().err
    assert not (tmp_path / "o.json").exists()


# -- CLI arguments ---------------------------------------------------------------------

CLI_CASES = [
    (["export", "{sol}", "--csv", "{d}/x.csv", "--rate", "abc"], "argument --rate: invalid float value"),
    (["export", "{sol}", "--csv", "{d}/x.csv", "--rate", "-1"], "--rate: must be a positive number"),
    (["export", "{sol}", "--csv", "{d}/x.csv", "--rate", "nan"], "--rate: must be a positive number"),
    (["export", "{sol}", "--csv", "{d}", "--rate", "1000"], "--csv: "),  # refused before work (issue 12 item 9)
    (["solve", "{prob}", "--robust", "7"], "--robust: must be an integer in [0, 4]"),
    (["solve", "{prob}", "--plant", "quantum"], "--plant: unknown plant 'quantum'; valid: linear, nonlinear"),
    (["solve", "{prob}", "--front-end", "warp"], "--front-end: unknown front end 'warp'; valid: bang-bang"),
    (["solve", "{prob}", "--out", "{d}"], "--out: "),
    (["solve", "{prob}", "--plot", "{d}/fig.xyz"], "--plot: unknown figure format 'xyz'"),
    (["simulate", "{sol}", "--omega-scale", "inf"], "--omega-scale: must be a positive number"),
    (["solve", "{d}/nothing.toml"], "no such problem file"),
    (["sweep", "{prob}", "--param", "warp=1:2:3"], "--param: unknown parameter 'warp'; valid: omega_scale"),
    (["sweep", "{prob}", "--param", "omega_scale=1:2"], "expected START:STOP:COUNT"),
    (["sweep", "{prob}", "--param", "omega_scale=0.9:1.1:3", "--workers", "0"], "--workers: must be an integer >= 1"),
    (["sweep", "{prob}", "--param", "end=100:130:3"], "130 deg is outside the operating range [-30, 120] deg"),
    (["sweep", "{prob}", "--param", "torque_limit=0:1:3"], "--param torque_limit=0: must be > 0"),
    (["warp"], "invalid choice: 'warp'"),
]


@pytest.mark.parametrize("argv, message", CLI_CASES)
def test_cli_arguments_exit_2_one_line(argv, message, good_solution, tmp_path, capsys):
    prob = tmp_path / "p.toml"
    prob.write_text(GOOD)
    sol = tmp_path / "s.json"
    sol.write_text(json.dumps(good_solution))
    args = [a.format(d=tmp_path, prob=prob, sol=sol) for a in argv]
    try:
        rc = main(args)
    except SystemExit as exc:  # argparse's own errors (exit 2, one line)
        rc = exc.code
    assert rc == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and message in err[0], err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.toml", "s.json"]  # nothing written

