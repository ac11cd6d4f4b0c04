"""Issue 12 items 13 and 14: the BLAS-thread policy, and plots and texts a user reads.

The numbers asserted come from the behaviour the issue asks for (stdout is one JSON object, help
texts carry no rST markup, axis labels carry units, the move fills the figure) or from an
independent computation in the test (the textbook double integrator: t_f = 2 s, Kirk 1970, Ex. 5.4-1).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

import wb_ocp
from wb_ocp.cli import build_parser, main
from wb_ocp.cli.common import HelpFormatter, plain_text, show_progress
from wb_ocp.errors import ProblemError
from wb_ocp.threads import USER_VARIABLES, VARIABLE, policy_threads

ROOT = Path(__file__).resolve().parent.parent
PROBLEMS = ROOT / "problems"

TINY_CYCLE = """\
title = "tiny cycle"
[plant]
kind = "wire-bonder-linear"
[move]
torque_limit = 1.6949
vibration_limit = 10.0
[cycle]
unit = "deg"
waypoints = [0.0, 5.0, 0.0]
names = ["up", "down"]
dwell_total = 10.0
[front_end]
kind = "bang-bang"
robust = 0
"""


def clean_env(**extra: str) -> dict[str, str]:
    """The environment of a user who set no BLAS variable (the suite itself sets OPENBLAS_NUM_THREADS)."""
    env = {k: v for k, v in os.environ.items() if k not in USER_VARIABLES and k != VARIABLE}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


# ---------------------------------------------------------------- item 13: BLAS threads


@pytest.mark.parametrize("environ, expected", [
    ({}, 1),                                        # nobody chose: one thread
    ({"OPENBLAS_NUM_THREADS": "4"}, None),          # the user chose: leave BLAS alone
    ({"OMP_NUM_THREADS": "2"}, None),
    ({"MKL_NUM_THREADS": "3"}, None),
    ({VARIABLE: "3"}, 3),                           # wb_ocp's own setting wins
    ({VARIABLE: "3", "OPENBLAS_NUM_THREADS": "8"}, 3),
    ({VARIABLE: "off"}, None),
    ({VARIABLE: " OFF "}, None),
])
def test_policy(environ, expected):
    assert policy_threads(environ) == expected


@pytest.mark.parametrize("bad", ["-1", "two", "1.5"])
def test_policy_bad_setting_names_the_variable(bad):
    with pytest.raises(ProblemError, match=VARIABLE):
        policy_threads({VARIABLE: bad})


def test_cli_bad_setting_is_one_line_exit_2(capsys, monkeypatch):
    monkeypatch.setenv(VARIABLE, "many")
    assert main(["solve", str(PROBLEMS / "double_integrator.toml"), "--json"]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and VARIABLE in err


PROBE = textwrap.dedent("""
    import json, threadpoolctl
    import numpy  # numpy's OpenBLAS is loaded; scipy's not yet
    from wb_ocp.threads import blas_threads, blas_thread_counts
    threadpoolctl.threadpool_limits(2)  # what a 2-core machine gives by default, on any machine
    out = {"before": [d["threads"] for d in blas_thread_counts()]}
    with blas_threads() as n:
        import scipy.linalg  # loaded inside: takes the limit too (OPENBLAS_NUM_THREADS for the body)
        out["n"] = n
        out["inside"] = [d["threads"] for d in blas_thread_counts()]
        with blas_threads() as m:  # nested: the same limit
            out["nested"] = m
    out["after"] = {d["path"]: d["threads"] for d in blas_thread_counts()}
    out["numpy_lib"] = [d["path"] for d in blas_thread_counts() if "numpy" in d["path"]]

    # the solve path: what BLAS the front end sees while it designs
    from wb_ocp.front_ends import FRONT_ENDS
    cls = FRONT_ENDS["bang-bang"]
    orig = cls.design
    seen = []
    def design(self, ctx):
        seen.append([d["threads"] for d in blas_thread_counts()])
        return orig(self, ctx)
    cls.design = design
    from wb_ocp.io import load_problem
    threadpoolctl.threadpool_limits(2)
    sol = wb_ocp_solve = __import__("wb_ocp").solve_problem(load_problem({problem!r}))
    out["solve_seen"] = seen
    out["solve_after"] = [d["threads"] for d in blas_thread_counts()]
    out["t_f"] = sol.move_time_s
    print(json.dumps(out))
""")


def run_probe(**extra: str) -> dict:
    code = PROBE.replace("{problem!r}", repr(str(PROBLEMS / "double_integrator.toml")))
    res = subprocess.run([sys.executable, "-c", code], env=clean_env(**extra), capture_output=True, text=True,
                         timeout=300, cwd=ROOT)
    assert res.returncode == 0, res.stderr[-2000:]
    return json.loads(res.stdout.strip().splitlines()[-1])


def test_blas_limited_inside_and_restored_after():
    out = run_probe()
    assert out["before"] == [2]
    assert out["n"] == 1 and out["nested"] == 1
    assert len(out["inside"]) >= 2 and set(out["inside"]) == {1}  # numpy's and the lazily loaded scipy's
    # the library loaded before is restored; the one loaded inside keeps the limit (documented)
    assert out["after"][out["numpy_lib"][0]] == 2
    # wb_ocp.solve runs its front end on one BLAS thread and restores the count after
    assert out["solve_seen"] and all(set(s) == {1} for s in out["solve_seen"])
    assert set(out["solve_after"]) == {2}
    assert out["t_f"] == pytest.approx(2.0, abs=1e-6)  # Kirk 1970, Example 5.4-1


def test_blas_left_alone_when_the_user_chose():
    out = run_probe(OPENBLAS_NUM_THREADS="2")
    assert out["n"] is None and out["nested"] is None
    assert all(set(s) == {2} for s in out["solve_seen"])  # the user's choice holds in the solve too


def test_blas_own_setting():
    out = run_probe(**{VARIABLE: "2"})
    assert out["n"] == 2 and set(out["inside"]) == {2}


# ---------------------------------------------------------------- item 14: progress bars


@pytest.fixture(scope="module")
def tiny_cycle(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("polish") / "tiny_cycle.toml"
    path.write_text(TINY_CYCLE)
    return path


def _run_with_stderr_tty(args: list[str]) -> tuple[int, str, str]:
    """Run ``wb-ocp ARGS`` with stderr on a pseudo-terminal and stdout on a pipe."""
    import fcntl
    import pty
    import struct
    import termios

    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 100, 0, 0))  # a new pty is 0 columns wide
    proc = subprocess.Popen([sys.executable, "-m", "wb_ocp.cli", *args], stdout=subprocess.PIPE, stderr=slave,
                            env=clean_env(OPENBLAS_NUM_THREADS="1"), cwd=ROOT)
    os.close(slave)
    err = b""
    while True:
        try:
            chunk = os.read(master, 4096)
        except OSError:  # EIO: the child closed the terminal
            break
        if not chunk:
            break
        err += chunk
    out = proc.stdout.read().decode()
    proc.wait(timeout=300)
    os.close(master)
    return proc.returncode, out, err.decode(errors="replace")


def test_cycle_json_progress_on_a_terminal_only(tiny_cycle):
    # stderr a terminal: the bar is drawn there, stdout is still exactly one JSON object
    rc, out, err = _run_with_stderr_tty(["cycle", str(tiny_cycle), "--json"])
    assert rc == 0, err
    d = json.loads(out)
    assert [m["move"] for m in d["moves"]] == ["up", "down"]
    # tqdm always draws its first state, "cycle:   0%|...| 0/2"; later refreshes depend on timing
    # (mininterval), so they are not asserted
    assert "cycle:" in err and "0/2" in err
    # stderr not a terminal (a log, CI): no bar at all, stdout the same JSON object
    res = subprocess.run([sys.executable, "-m", "wb_ocp.cli", "cycle", str(tiny_cycle), "--json"],
                         env=clean_env(OPENBLAS_NUM_THREADS="1"), capture_output=True, text=True, timeout=300,
                         cwd=ROOT)
    assert res.returncode == 0, res.stderr
    assert json.loads(res.stdout)["cycle_time_s"] == pytest.approx(d["cycle_time_s"], rel=1e-9)
    assert "%|" not in res.stderr and "2/2" not in res.stderr


def test_show_progress(monkeypatch):
    class Tty:
        def __init__(self, tty):
            self.tty = tty

        def isatty(self):
            return self.tty

        def write(self, s):
            return len(s)

    monkeypatch.setattr(sys, "stderr", Tty(True))
    assert show_progress(argparse.Namespace(json=True, quiet=False))  # --json: the bar is on stderr anyway
    assert not show_progress(argparse.Namespace(json=False, quiet=True))
    monkeypatch.setattr(sys, "stderr", Tty(False))
    assert not show_progress(argparse.Namespace(json=False, quiet=False))


# ---------------------------------------------------------------- item 14: help texts


def _subparsers() -> dict[str, argparse.ArgumentParser]:
    parser = build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return {"": parser, **sub.choices}


@pytest.mark.parametrize("name", list(_subparsers()))
def test_help_is_plain_text_with_examples_and_defaults(name):
    p = _subparsers()[name]
    text = p.format_help()
    assert "``" not in text and not re.search(r":(func|mod|class|data|meth):`", text), name
    assert "examples:" in text and re.search(r"^  wb-ocp \w", text, re.M), name
    fmt = HelpFormatter(p.prog)
    for action in p._actions:
        d = action.default
        if action.option_strings and not (d is None or d is False or d == argparse.SUPPRESS) and action.help \
                and action.help != argparse.SUPPRESS:
            assert "default" in fmt._get_help_string(action), (name, action.option_strings)


def test_plain_text():
    assert plain_text("``wb-ocp x``: see :func:`~wb_ocp.cycle.solve_cycle` and :mod:`wb_ocp.io`, **now**") == \
        "wb-ocp x: see solve_cycle and wb_ocp.io, now"


# ---------------------------------------------------------------- item 14: sensitivity --json


@pytest.fixture(scope="module")
def linear_solution(tmp_path_factory) -> Path:
    sol = wb_ocp.solve(wb_ocp.LinearWireBonder(inertia_factor=1.6), wb_ocp.Move(0.1151, 0.0), "bang-bang")
    path = tmp_path_factory.mktemp("polish") / "clamp.json"
    wb_ocp.save_solution(sol, path)
    return path


def test_sensitivity_json_small_by_default_arrays_opt_in(linear_solution, capsys):
    assert main(["sensitivity", str(linear_solution), "--json"]) == 0
    small = capsys.readouterr().out
    d = json.loads(small)
    assert "ratio" not in d and "percentage_residual" not in d
    assert d["points"] == 1000 and len(small) < 2000  # the summary, not 2 x 1000 numbers
    assert main(["sensitivity", str(linear_solution), "--json", "--curve"]) == 0
    big = capsys.readouterr().out
    c = json.loads(big)
    assert len(c["ratio"]) == len(c["percentage_residual"]) == 1000 and len(big) > 20_000
    # the summary and the arrays agree: the nominal value is the curve at ratio 1 (the design rests: ~0 %)
    assert np.interp(1.0, c["ratio"], c["percentage_residual"]) == pytest.approx(c["nominal_percentage_residual"],
                                                                                 abs=1e-9)
    assert {k: v for k, v in c.items() if k not in ("ratio", "percentage_residual", "elapsed_s")} == \
        {k: v for k, v in d.items() if k != "elapsed_s"}
    # the old flag still works (the default now)
    assert main(["sensitivity", str(linear_solution), "--json", "--no-curve"]) == 0
    assert "ratio" not in json.loads(capsys.readouterr().out)


# ---------------------------------------------------------------- item 14: figures


def test_move_figure_units_width_and_band(linear_solution):
    from wb_ocp.plotting import AFTER_MOVE_FRACTION, plot_solution

    sol = wb_ocp.load_solution(linear_solution)
    fig = plot_solution(sol)
    ax_u, ax_tip, ax_zoom = fig.axes
    assert ax_u.get_ylabel() == "torque (N·m)"
    assert "(m/s²)" in ax_tip.get_ylabel() and "(m/s²)" in ax_zoom.get_ylabel()
    assert ax_zoom.get_xlabel() == "time from move start (ms)"
    # the move takes 1 / (1 + 0.35) = 74 % of the width (it was ~20 %: the whole settling window)
    t_ms = sol.move_time_s * 1e3
    assert ax_u.get_xlim() == pytest.approx((0.0, t_ms * (1 + AFTER_MOVE_FRACTION)))
    assert t_ms / ax_u.get_xlim()[1] > 0.7
    # the +-10 m/s^2 band is a quarter of the zoomed axis (the design rests: residual << limit)
    lo, hi = ax_zoom.get_ylim()
    assert (lo, hi) == pytest.approx((-40.0, 40.0))
    # and dashed limit lines at +-limit on the full-scale axis, where the band would be a hairline
    ys = sorted(round(line.get_ydata()[0], 9) for line in ax_tip.lines if line.get_linestyle() == "--")
    assert ys == [-10.0, 10.0]


def test_move_figure_extends_while_the_tip_rings(linear_solution):
    """On a plant 20 % off in omega the non-robust command rings above the limit well after the move:
    the axis runs to 10 % past its last sample above the limit (the settling is what a user looks for)."""
    from wb_ocp.analysis.report import nominal_plant
    from wb_ocp.analysis.simulate import simulate
    from wb_ocp.plotting import plot_solution

    sol = wb_ocp.load_solution(linear_solution)
    traj = simulate(sol, nominal_plant(sol).scaled(omega_scale=0.8))
    above = traj.t[(traj.t > sol.move_time_s) & (np.abs(traj.tip) > sol.move.vibration_limit)]
    assert above.size and above[-1] > 1.35 * sol.move_time_s  # it rings past the default view
    fig = plot_solution(sol, traj=traj)
    assert fig.axes[0].get_xlim()[1] == pytest.approx(min(1.1 * above[-1], traj.t[-1]) * 1e3, rel=1e-9)
    lo, hi = fig.axes[2].get_ylim()  # the zoom grows to show the ringing, the band stays drawn
    after = (traj.t >= sol.move_time_s) & (traj.t <= 1.1 * above[-1])
    assert hi == pytest.approx(max(40.0, 1.15 * np.abs(traj.tip[after]).max()), rel=1e-9)


def test_force_input_axis_in_newton():
    from wb_ocp.plotting import plot_solution

    sol = wb_ocp.solve_problem(wb_ocp.load_problem(PROBLEMS / "double_integrator.toml"))
    fig = plot_solution(sol)
    assert fig.axes[0].get_ylabel() == "force (N)"
    # a move of seconds (t_f = 2 s, Kirk 1970, Ex. 5.4-1) on a time axis in s, not 2000 ms
    assert fig.axes[2].get_xlabel() == "time from move start (s)"
    assert fig.axes[0].get_xlim() == pytest.approx((0.0, 2.0 * 1.35), rel=1e-6)


def test_cycle_plot_one_column_per_move(tiny_cycle, tmp_path, capsys):
    png = tmp_path / "cycle.png"
    assert main(["cycle", str(tiny_cycle), "--json", "--plot", str(png)]) == 0
    d = json.loads(capsys.readouterr().out)
    assert png.stat().st_size > 10_000
    from wb_ocp.cycle import solve_cycle
    from wb_ocp.plotting import AFTER_MOVE_FRACTION, plot_trajectories

    res = solve_cycle(wb_ocp.load_problem(tiny_cycle))
    fig = plot_trajectories(res.trajectories(), limit=10.0, layout="columns")
    axes = np.array(fig.axes).reshape(3, 2)
    for col, m in enumerate(d["moves"]):  # each move on its own time axis from its start
        assert axes[0, col].get_xlim() == pytest.approx((0.0, m["move_time_s"] * 1e3 * (1 + AFTER_MOVE_FRACTION)),
                                                        rel=1e-6)
        assert m["move"] in axes[0, col].get_title()
    with pytest.raises(ValueError, match="layout"):
        plot_trajectories(res.trajectories(), layout="grid")


# ---------------------------------------------------------------- item 14: demo columns, docstrings


def test_demo_table_columns_have_units():
    from wb_ocp.demo import _table

    row = {"design": "d", "cycle_time_s": 0.19580, "move_time_total_s": 0.035, "settling_time_total_s": 0.00737,
           "sampling_cost_s": 0.000153, "worst_residual_m_s2": 2.5, "worst_residual_omega_5pct_m_s2": 7.44,
           "servo_worst_residual_m_s2": 9.25, "servo_saturated_fraction": 0.507, "moves": []}
    lines = _table([row], "plant", 10.0, 20000.0).splitlines()
    i = next(k for k, line in enumerate(lines) if line.split()[:2] == ["design", "cycle"])
    head, units, _, data = lines[i:i + 4]
    assert units.split() == ["(ms)"] * 4 + ["(m/s^2)"] * 3 + ["(%)"]
    assert data.split()[1:] == ["195.80", "35.00", "7.37", "+0.153", "2.50", "7.44", "9.25", "50.7"]
    # each number ends where its unit ends (right-aligned columns under their titles)
    ends = lambda line: [m.end() for m in re.finditer(r"\S+", line)]  # noqa: E731
    assert ends(data)[1:] == ends(units)
    assert ends(head)[-1] == ends(units)[-1]


#: Docstrings that still cite SPEC.md sections (not shipped to users), in files other engineers own this
#: session; the lead replaces them after merging (the texts are in the polish report). No other may cite it.
SPEC_PENDING: set[str] = set()  # every docstring now cites the thesis or the README


def test_no_docstring_cites_the_unshipped_spec():
    citing = {str(p.relative_to(ROOT)) for p in (ROOT / "wb_ocp").rglob("*.py")
              if re.search(r"\bSPEC\s+\d", p.read_text(encoding="utf-8"))}
    assert citing <= SPEC_PENDING, sorted(citing - SPEC_PENDING)


def test_export_csv_as_its_docstring_says(tmp_path):
    """export_csv's docstring: header names, row k at k/rate, no row at the end of the move,
    rows = ceil(T rate) when resampled, hold_after from rows/rate on."""
    from wb_ocp.analysis.drive import drive_table
    from wb_ocp.io import export_csv

    plant = wb_ocp.NonlinearWireBonder()
    sol = wb_ocp.solve(plant, wb_ocp.Move(math.radians(6.6), math.radians(0.0)), "bang-bang")
    rate = 20000.0
    path = export_csv(sol, tmp_path / "t.csv", rate, reference=True, resample=True)
    lines = path.read_text().splitlines()
    assert lines[0] == "t_s,torque_Nm,position_ref_rad,velocity_ref_rad_s"
    rows = np.array([[float(v) for v in line.split(",")] for line in lines[1:]])
    n = math.ceil(sol.move_time_s * rate)
    assert rows.shape == (n, 4)
    assert rows[:, 0] == pytest.approx(np.arange(n) / rate, abs=1e-15)
    assert rows[-1, 0] < sol.move_time_s <= n / rate
    table = drive_table(sol, rate, resample=True)
    assert table.hold_after == pytest.approx(sol.command.hold_after)
    assert table.hold_after == pytest.approx(plant.hold_input(0.0), rel=1e-9)  # gravity torque at the end


def test_sweep_plot_axis_units(tmp_path, capsys):
    from wb_ocp.cli.cmd_sweep import sweep_axis_label

    assert sweep_axis_label("omega_scale", None, "N*m") == "omega_scale (actual / model)"
    assert sweep_axis_label("end", "deg", "N*m") == "end (deg)"
    assert sweep_axis_label("torque_limit", None, "N*m") == "torque_limit (N·m)"
    assert sweep_axis_label("torque_limit", None, "N") == "torque_limit (N)"
    png = tmp_path / "sweep.png"
    assert main(["sweep", str(PROBLEMS / "double_integrator.toml"), "--param", "torque_limit=1:4:2", "--workers", "1",
                 "--plot", str(png), "--json"]) == 0
    d = json.loads(capsys.readouterr().out)
    # double integrator from rest at x = 1 to rest at 0 with |u| <= U: t_f = 2 sqrt(1 / U) (Kirk 1970, Ex. 5.4-1)
    assert [r["move_time_s"] for r in d["results"]] == pytest.approx([2.0, 1.0], abs=1e-6)
    assert png.stat().st_size > 10_000
