"""File safety (issue 12, items 6-9): what a problem file or a command line may make wb_ocp write.

Each test is a reproducer from the issue (a FIFO as ``--out``, a traversal name, an IPOPT file
option, ``--out`` equal to the input, 0600 outputs) and the clean behaviour: one ``ProblemError``
line (exit 2) before any work, and nothing written or replaced. FIFOs and links are made in
``tmp_path``; no real device is touched.
"""

from __future__ import annotations

import json
import os
import re
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from wb_ocp.cli import main
from wb_ocp.errors import ProblemError
from wb_ocp.io import loads_problem, write_atomic
from wb_ocp.ocp.problem import Cycle, Move, SolverOptions

ROOT = Path(__file__).resolve().parents[1]

# The textbook double integrator (problems/double_integrator.toml): t_f = 2 s, one switch at 1 s
# (Kirk 1970, Example 5.4-1); it solves in well under a second.
DOUBLE_INTEGRATOR = (ROOT / "problems" / "double_integrator.toml").read_text()
# the same solved by the IPOPT stages (the LTI fast path runs no IPOPT, so it would print no IPOPT log)
IPOPT_DOUBLE_INTEGRATOR = DOUBLE_INTEGRATOR.replace('kind = "bang-bang"', 'kind = "bang-bang"\nlti_fast = false')
BOND_CYCLE = (ROOT / "problems" / "bond_cycle.toml").read_text()


def _one_error_line(capsys: pytest.CaptureFixture) -> str:
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1, err
    return err[0]


@pytest.fixture
def problem(tmp_path: Path) -> Path:
    p = tmp_path / "p.toml"
    p.write_text(DOUBLE_INTEGRATOR)
    return p


# -- item 6: devices, FIFOs, symlinks --------------------------------------------------


def test_write_atomic_refuses_a_fifo_and_leaves_it(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    with pytest.raises(ProblemError, match=r"cannot write: a FIFO \(named pipe\); give a regular file"):
        write_atomic(fifo, "text")
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)  # not replaced by a regular file
    assert sorted(p.name for p in tmp_path.iterdir()) == ["pipe"]  # no temporary file left


def test_cli_out_onto_a_fifo_is_refused_before_solving(problem: Path, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture) -> None:
    fifo = tmp_path / "out.json"
    os.mkfifo(fifo)
    assert main(["solve", str(problem), "--out", str(fifo), "--json"]) == 2
    line = _one_error_line(capsys)
    assert line.startswith("wb-ocp: error: --out: ") and "FIFO" in line
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode)


def test_symlink_is_written_through_to_its_regular_target(tmp_path: Path) -> None:
    target = tmp_path / "real.txt"
    target.write_text("old\n")
    link = tmp_path / "link.txt"
    link.symlink_to(target)
    write_atomic(link, "new\n")
    assert link.is_symlink() and os.readlink(link) == str(target)  # the link stays
    assert target.read_text() == "new\n"


def test_symlink_to_a_fifo_or_nowhere_is_refused(tmp_path: Path) -> None:
    fifo = tmp_path / "pipe"
    os.mkfifo(fifo)
    to_fifo = tmp_path / "to_fifo"
    to_fifo.symlink_to(fifo)
    with pytest.raises(ProblemError, match="a symbolic link to a FIFO"):
        write_atomic(to_fifo, "x")
    dangling = tmp_path / "dangling"
    dangling.symlink_to(tmp_path / "missing" / "file")
    with pytest.raises(ProblemError, match="a symbolic link to a missing file"):
        write_atomic(dangling, "x")
    assert not (tmp_path / "missing").exists()
    assert stat.S_ISFIFO(os.lstat(fifo).st_mode) and to_fifo.is_symlink() and dangling.is_symlink()


def test_regular_file_is_replaced_atomically_after_fsync(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    path = tmp_path / "out.txt"
    path.write_text("old\n")
    inode = os.stat(path).st_ino
    events: list[str] = []
    real_fsync, real_replace = os.fsync, os.replace

    def fsync(fd: int) -> None:
        events.append("fsync-dir" if stat.S_ISDIR(os.fstat(fd).st_mode) else "fsync-file")
        real_fsync(fd)

    def replace(a, b) -> None:
        events.append("replace")
        real_replace(a, b)

    monkeypatch.setattr(os, "fsync", fsync)
    monkeypatch.setattr(os, "replace", replace)
    write_atomic(path, "new\n")
    assert events == ["fsync-file", "replace", "fsync-dir"]
    assert path.read_text() == "new\n" and os.stat(path).st_ino != inode  # a new file renamed over it
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.txt"]


# -- item 7: names that become file names ----------------------------------------------

BAD_NAMES = ["a/../../../escaped", "/tmp/absolute", "..", "a..b", ".", "", "a\x00b", "a\nb", "a\\b", "tab\tname"]


def _cycle_with_names(names: list[str]) -> str:
    text, n = re.subn(r"(?m)^names = \[.*\]$", lambda _: "names = " + json.dumps(names), BOND_CYCLE)
    assert n == 1
    return text


@pytest.mark.parametrize("bad", BAD_NAMES)
def test_cycle_names_must_be_plain_file_stems(bad: str) -> None:
    names = ["descent_first_bond", bad, "descent_second_bond", "ascent_clamp", "rise_reset"]
    with pytest.raises(ProblemError, match=r"^cycle\.names\[1\]: "):
        loads_problem(_cycle_with_names(names))
    with pytest.raises(ProblemError, match=r"^cycle\.names\[0\]: "):
        Cycle.build([0.0, 0.1, 0.0], [bad, "back"])


def test_good_cycle_names_still_load() -> None:
    names = ["descent_first_bond", "ascent loop", "descent.second", "ascent-clamp", "rise_reset"]
    prob = loads_problem(_cycle_with_names(names))
    assert [m.name for m in prob.cycle.moves] == names


@pytest.mark.parametrize("bad", [b for b in BAD_NAMES if b])  # an empty [move] name is allowed (unnamed)
def test_move_name_must_be_a_plain_file_stem(bad: str) -> None:
    with pytest.raises(ProblemError, match=r"^move\.name: "):
        Move(0.0, 1.0, name=bad)
    text = DOUBLE_INTEGRATOR.replace('name = "double_integrator"', f"name = {json.dumps(bad)}")
    assert text != DOUBLE_INTEGRATOR
    with pytest.raises(ProblemError, match=r"^move\.name: "):
        loads_problem(text)


def test_cli_cycle_traversal_name_exits_2_before_solving(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    work = tmp_path / "work"
    work.mkdir()
    prob = work / "cycle.toml"
    prob.write_text(_cycle_with_names(["a/../../../escaped", "b", "c", "d", "e"]))
    out = work / "out"
    assert main(["cycle", str(prob), "--out", str(out), "--json"]) == 2
    assert _one_error_line(capsys).startswith("wb-ocp: error: cycle.names[0]: path separator '/'")
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["cycle.toml", "work"]  # nothing written anywhere


# -- item 8: [solver] options ------------------------------------------------------------

FILE_OPTIONS = ["output_file", "option_file_name", "file_print_level", "file_append", "hsllib", "pardisolib",
                "ipopt.output_file", "print_options_documentation"]


@pytest.mark.parametrize("key", FILE_OPTIONS)
def test_solver_file_options_are_refused_naming_the_key(key: str, tmp_path: Path) -> None:
    target = tmp_path / "written_by_ipopt.txt"
    value = 5 if key == "file_print_level" else ("yes" if key in ("file_append", "print_options_documentation")
                                                 else str(target))
    text = DOUBLE_INTEGRATOR + f"\n[solver]\noptions = {{ {json.dumps(key)} = {json.dumps(value)} }}\n"
    with pytest.raises(ProblemError, match=rf"^solver\.options\.{re.escape(key)}: refused: IPOPT file options"):
        loads_problem(text)
    with pytest.raises(ProblemError, match=rf"^solver\.options\.{re.escape(key)}: refused"):
        SolverOptions(options={key: value})
    assert not target.exists()


def test_solver_options_validate_at_construction() -> None:
    """In Python too: what used to surface later as a bare CasADi RuntimeError is a ProblemError now."""
    cases = [
        (dict(options={"warp_speed": 1}), r"^solver\.options\.warp_speed: ipopt rejects 1"),
        (dict(options={"mu_init": "x"}), r"^solver\.options\.mu_init: ipopt rejects 'x'"),
        (dict(options={"mu_init": [1]}), r"^solver\.options\.mu_init: expected a number, string or boolean"),
        (dict(options={"other.mu_init": 0.1}), r"^solver\.options\.other\.mu_init: not an IPOPT option name"),
        (dict(options=5), r"^solver\.options: expected a table"),
        (dict(print_level=2.5), r"^solver\.print_level: expected an integer in \[0, 12\]"),
        (dict(print_level=13), r"^solver\.print_level: must be an integer in \[0, 12\]"),
        (dict(max_iter=True), r"^solver\.max_iter: must be an integer >= 1"),
        (dict(name="snopt"), r"^solver\.name: unknown solver 'snopt'"),
    ]
    for kwargs, message in cases:
        with pytest.raises(ProblemError, match=message):
            SolverOptions(**kwargs)
    ok = SolverOptions(options={"mu_init": 0.1, "ipopt.acceptable_iter": 5}, print_level=3)
    assert ok.options == {"mu_init": 0.1, "ipopt.acceptable_iter": 5}


def test_ipopt_log_goes_to_stderr_and_json_stays_clean(tmp_path: Path) -> None:
    """``print_level = 5`` with ``--json``: stdout is one JSON object (t_f = 2 s, Kirk 1970), the
    IPOPT log is on stderr. A subprocess, so stdout is file descriptor 1 as for a user."""
    prob = tmp_path / "p.toml"
    prob.write_text(IPOPT_DOUBLE_INTEGRATOR + "\n[solver]\nprint_level = 5\n")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "PYTHONPATH": str(ROOT)}
    run = subprocess.run([sys.executable, "-m", "wb_ocp.cli", "solve", str(prob), "--json"], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 0, run.stderr[-2000:]
    out = json.loads(run.stdout)  # the whole of stdout: nothing of IPOPT's log
    assert out["status"] == "optimal" and out["move_time_s"] == pytest.approx(2.0, rel=1e-6)
    assert "Ipopt" in run.stderr and "iter" in run.stderr


def test_ipopt_log_in_process_goes_to_stderr(problem: Path, capsys: pytest.CaptureFixture) -> None:
    problem.write_text(IPOPT_DOUBLE_INTEGRATOR + "\n[solver]\nprint_level = 5\n")
    assert main(["solve", str(problem), "--json"]) == 0
    cap = capsys.readouterr()
    assert json.loads(cap.out)["move_time_s"] == pytest.approx(2.0, rel=1e-6)
    assert "Ipopt" in cap.err


# -- item 9: modes and out == in --------------------------------------------------------


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_new_files_honour_the_umask(tmp_path: Path, umask: int, mode: int) -> None:
    old = os.umask(umask)
    try:
        path = write_atomic(tmp_path / "new.txt", "x\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(path).st_mode) == mode  # 0o666 & ~umask, as open() would give


def test_replaced_file_keeps_its_mode(tmp_path: Path) -> None:
    path = tmp_path / "kept.txt"
    path.write_text("old\n")
    os.chmod(path, 0o640)
    old = os.umask(0o077)
    try:
        write_atomic(path, "new\n")
    finally:
        os.umask(old)
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o640 and path.read_text() == "new\n"


def _argv(tmp_path: Path, problem: Path, case: str) -> tuple[list[str], Path, str]:
    sol = tmp_path / "s.json"
    sol.write_text("{}\n")  # never read: the refusal comes first
    log = tmp_path / "log.csv"
    log.write_text("t_s,torque_Nm\n")
    link = tmp_path / "alias.toml"
    link.symlink_to(problem)
    hard = tmp_path / "hard.toml"
    os.link(problem, hard)
    in_problem = "--out: .* is also the input problem"
    return {
        "solve --out p.toml": (["solve", str(problem), "--out", str(problem)], problem, in_problem),
        "solve --out alias": (["solve", str(problem), "--out", str(link)], problem, in_problem),
        "solve --out hard link": (["solve", str(problem), "--out", str(hard)], problem,
                                  "--out: .* is also the input problem"),
        "solve --out ./../": (["solve", str(problem), "--out", str(tmp_path / "x" / ".." / "p.toml")], problem,
                              "--out: .* is also the input problem"),
        "solve --warm-start": (["solve", str(problem), "--warm-start", str(sol), "--out", str(sol)], sol,
                               "--out: .* is also the input --warm-start"),
        "solve --plant-file": (["solve", str(problem), "--plant-file", str(log), "--out", str(log)], log,
                               "--out: .* is also the input --plant-file"),
        "export --csv": (["export", str(sol), "--csv", str(sol)], sol, "--csv: .* is also the input solution"),
        "simulate --log": (["simulate", str(sol), "--log", str(sol)], sol, "--log: .* is also the input solution"),
        "identify --out": (["identify", str(log), "--out", str(log)], log, "--out: .* is also the input log"),
        "sweep --out": (["sweep", str(problem), "--param", "omega_scale=0.9:1.1:3", "--out", str(problem)], problem,
                        "--out: .* is also the input problem"),
    }[case]


@pytest.mark.parametrize("case", ["solve --out p.toml", "solve --out alias", "solve --out hard link",
                                  "solve --out ./../", "solve --warm-start", "solve --plant-file", "export --csv",
                                  "simulate --log", "identify --out", "sweep --out"])
def test_output_that_is_an_input_is_refused_before_work(tmp_path: Path, problem: Path, case: str,
                                                        capsys: pytest.CaptureFixture) -> None:
    (tmp_path / "x").mkdir()
    argv, victim, message = _argv(tmp_path, problem, case)
    before = victim.read_bytes()
    assert main(argv) == 2
    line = _one_error_line(capsys)
    assert re.search(message, line), line
    assert victim.read_bytes() == before


def test_cycle_out_file_that_is_the_problem_is_refused(tmp_path: Path, capsys: pytest.CaptureFixture) -> None:
    out = tmp_path / "out"
    out.mkdir()
    prob = out / "1_descent_first_bond.json"  # the file the cycle would write for move 1
    prob.write_text(BOND_CYCLE)
    assert main(["cycle", str(prob), "--out", str(out), "--json"]) == 2
    assert "is also the input problem" in _one_error_line(capsys)
    assert prob.read_text() == BOND_CYCLE
