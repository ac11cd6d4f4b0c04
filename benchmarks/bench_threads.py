"""BLAS threads: the same ``wb-ocp`` commands with wb_ocp's one-thread policy and without it.

Every run is a fresh process (``python -m wb_ocp.cli ...``), as a user runs the CLI. Three variants,
interleaved (the order rotates every round, so a change of machine load hits all of them alike):

* ``policy``: no BLAS variable set -- what a user gets now (:mod:`wb_ocp.threads`: 1 BLAS thread);
* ``off``: ``WB_OCP_BLAS_THREADS=off`` -- BLAS at its own default (one thread per core), i.e. before;
* ``env1``: ``OPENBLAS_NUM_THREADS=1`` -- the README's old tip, the reference the policy should match.

Reported per command and variant: the median wall time of the process, its CPU time (all threads,
from ``wait4``) and the in-process ``solve_time_s`` where the command prints one; ratios
``off / policy`` (> 1: the policy is faster) and ``env1 / policy``. The load average at the start
and the end is recorded: the machine may be shared.

Run: ``python benchmarks/bench_threads.py [--rounds 5] [--quick]``; writes ``benchmarks/results/threads.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from _common import environment, markdown_table, write_results  # noqa: E402

from wb_ocp.threads import USER_VARIABLES, VARIABLE  # noqa: E402

VARIANTS: dict[str, dict[str, str]] = {
    "policy": {},
    "off": {VARIABLE: "off"},
    "env1": {"OPENBLAS_NUM_THREADS": "1"},
}

PROBE = ("from wb_ocp.threads import blas_threads, blas_thread_counts\nimport numpy, scipy.linalg, json\n"
         "with blas_threads() as n:\n    print(json.dumps([n, [d['threads'] for d in blas_thread_counts()]]))\n")


def commands(tmp: Path, quick: bool) -> dict[str, list[str]]:
    """The measured commands (CLI arguments); a solution file for the evaluation commands is made first."""
    sol = tmp / "descent_linear.json"
    run_cli(["solve", str(ROOT / "problems/thesis/descent_first_bond.toml"), "--out", str(sol), "--quiet"], {})
    cmds = {
        "solve linear (thesis descent_first_bond, robust 1)": ["solve", "problems/thesis/descent_first_bond.toml",
                                                              "--json"],
        "solve nonlinear (descent_first_bond)": ["solve", "problems/nonlinear/descent_first_bond.toml", "--json"],
        "sensitivity (linear, 1000 points)": ["sensitivity", str(sol), "--json"],
        "simulate --closed-loop (nonlinear plant)": ["simulate", str(sol), "--plant", "nonlinear", "--closed-loop",
                                                     "--json"],
    }
    if not quick:
        cmds["cycle (bond_cycle.toml, 5 moves)"] = ["cycle", "problems/bond_cycle.toml", "--json"]
    return cmds


def clean_env(extra: dict[str, str]) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in USER_VARIABLES and k != VARIABLE}
    env["PYTHONPATH"] = str(ROOT)
    env.update(extra)
    return env


def run_cli(args: list[str], extra: dict[str, str]) -> dict[str, Any]:
    """One fresh ``python -m wb_ocp.cli`` process: wall and CPU time, and its JSON's solve_time_s."""
    t0 = time.perf_counter()
    proc = subprocess.Popen([sys.executable, "-m", "wb_ocp.cli", *args], cwd=ROOT, env=clean_env(extra),
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    out, err = proc.communicate()
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise SystemExit(f"wb-ocp {' '.join(args)} failed ({proc.returncode}): {err.strip()[-500:]}")
    solve_time = None
    if out.strip().startswith("{"):
        d = json.loads(out)
        solve_time = d.get("solve_time_s", d.get("elapsed_s"))
    return {"wall_s": wall, "solve_time_s": solve_time}


def timed(args: list[str], extra: dict[str, str]) -> dict[str, Any]:
    import resource

    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    r = run_cli(args, extra)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    r["cpu_s"] = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return r


def probe(extra: dict[str, str]) -> Any:
    out = subprocess.run([sys.executable, "-c", PROBE], cwd=ROOT, env=clean_env(extra), capture_output=True,
                         text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def med(xs: list[Any]) -> float | None:
    xs = [x for x in xs if x is not None]
    return statistics.median(xs) if xs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="leave out the bond cycle")
    args = ap.parse_args()
    env = environment()
    threads = {v: probe(extra) for v, extra in VARIANTS.items()}
    with tempfile.TemporaryDirectory(prefix="wb_ocp_threads_") as tmp:
        cmds = commands(Path(tmp), args.quick)
        raw: dict[str, dict[str, list[dict[str, Any]]]] = {c: {v: [] for v in VARIANTS} for c in cmds}
        names = list(VARIANTS)
        for r in range(args.rounds):
            order = names[r % len(names):] + names[:r % len(names)]
            for c, cli in cmds.items():
                for v in order:
                    raw[c][v].append(timed(cli, VARIANTS[v]))
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    env["load_average_end_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    summary: dict[str, Any] = {}
    rows = []
    for c in cmds:
        s = {v: {k: med([x[k] for x in raw[c][v]]) for k in ("wall_s", "cpu_s", "solve_time_s")} for v in VARIANTS}
        ratio = {f"{v}/policy": {k: (s[v][k] / s["policy"][k] if s[v][k] and s["policy"][k] else None)
                                 for k in ("wall_s", "cpu_s", "solve_time_s")} for v in ("off", "env1")}
        summary[c] = {"median": s, "ratio": ratio}

        def f(x: float | None, fmt: str = ".2f") -> str:
            return "-" if x is None else format(x, fmt)

        rows.append([c, f(s["policy"]["wall_s"]), f(s["off"]["wall_s"]), f(s["env1"]["wall_s"]),
                     f(ratio["off/policy"]["wall_s"]), f(ratio["env1/policy"]["wall_s"]),
                     f(s["policy"]["solve_time_s"], ".3f"), f(s["off"]["solve_time_s"], ".3f"),
                     f(ratio["off/policy"]["solve_time_s"]), f(s["policy"]["cpu_s"]), f(s["off"]["cpu_s"])])
    data = {"environment": env, "rounds": args.rounds, "variants": VARIANTS, "blas_threads_seen": threads,
            "commands": cmds, "summary": summary, "raw": raw}
    md = [
        "# BLAS threads: wb_ocp's one-thread policy vs BLAS's default",
        "",
        f"Generated by `python benchmarks/bench_threads.py --rounds {args.rounds}"
        f"{' --quick' if args.quick else ''}` on {env['date_utc']} ({env['cpu_count']} CPUs, "
        f"{env['processor']}; python {env['python']}, numpy {env['numpy']}, scipy {env['scipy']}, "
        f"casadi {env['casadi']}). Load average at the start {env.get('load_average_1_5_15')}, "
        f"at the end {env['load_average_end_1_5_15']}.",
        "",
        "Each cell is the median of the rounds; every run is a fresh `python -m wb_ocp.cli` process, the "
        "variants interleaved with a rotating order. *policy* = no BLAS variable set (wb_ocp limits BLAS to "
        f"1 thread, `wb_ocp.threads`); *off* = `{VARIABLE}=off` (BLAS at its default threads: the behaviour "
        "before); *env1* = `OPENBLAS_NUM_THREADS=1` (the README's old tip). Ratio > 1: the policy is faster. "
        "*solve* = the command's own `solve_time_s` (the sensitivity command: `elapsed_s`; none for simulate). "
        "CPU = the process's CPU time, all threads.",
        "",
        "BLAS thread counts a probe process sees inside `blas_threads()` (numpy's and scipy's OpenBLAS): "
        + ", ".join(f"{v}: {threads[v][1]}" for v in VARIANTS) + ".",
        "",
        markdown_table(["command", "wall policy (s)", "wall off (s)", "wall env1 (s)", "off/policy", "env1/policy",
                        "solve policy (s)", "solve off (s)", "solve off/policy", "CPU policy (s)", "CPU off (s)"],
                       rows),
    ]
    write_results("threads", data, "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
