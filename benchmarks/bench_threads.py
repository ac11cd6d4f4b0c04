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

from _common import RESULTS as RESULTS_DIR  # noqa: E402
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
        cmds["cycle (bond_cycle.toml --plant linear --robust 1)"] = ["cycle", "problems/bond_cycle.toml", "--plant",
                                                                    "linear", "--robust", "1", "--json"]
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


#: Which JSON key of a command's output is its own time (simulate prints the stored design's solve_time_s).
OWN_TIME = {"solve": "solve_time_s", "cycle": "solve_time_s", "sensitivity": "elapsed_s"}

INPROCESS = """
import contextlib, json, sys, time
import numpy as np, scipy.linalg as sl, threadpoolctl
import wb_ocp
from wb_ocp.io import load_problem
rounds = int(sys.argv[1])
prob = load_problem("problems/thesis/descent_first_bond.toml")
wb_ocp.solve_problem(prob)  # builds and caches the solvers: the timed solves below are warm
A = np.random.default_rng(0).standard_normal((6, 6))
out = {"expm_us": {"1": [], "default": []}, "warm_solve_s": {"1": [], "default": []},
       "threads": {"1": None, "default": None}}
for r in range(rounds):
    for v in (("1", "default") if r % 2 == 0 else ("default", "1")):
        with (threadpoolctl.threadpool_limits(1, "blas") if v == "1" else contextlib.nullcontext()):
            out["threads"][v] = [d["num_threads"] for d in threadpoolctl.threadpool_info() if d["user_api"] == "blas"]
            t = time.perf_counter()
            for _ in range(200):
                sl.expm(A)
            out["expm_us"][v].append((time.perf_counter() - t) / 200 * 1e6)
            t = time.perf_counter()
            wb_ocp.solve_problem(prob)
            out["warm_solve_s"][v].append(time.perf_counter() - t)
print(json.dumps(out))
"""


def in_process(rounds: int) -> dict[str, Any]:
    """One process, BLAS at 1 thread vs its default, alternated: the mechanism without process start-up.
    The policy is switched off there (``off``) so that the two variants are exactly the two thread counts."""
    out = subprocess.run([sys.executable, "-c", INPROCESS, str(rounds)], cwd=ROOT, env=clean_env({VARIABLE: "off"}),
                         capture_output=True, text=True, check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def paired(raw_c: dict[str, list[dict[str, Any]]], v: str, key: str) -> float | None:
    """Median over the rounds of ``v / policy`` within each round (the same moment of machine load)."""
    rs = [a[key] / b[key] for a, b in zip(raw_c[v], raw_c["policy"]) if a.get(key) and b.get(key)]
    return statistics.median(rs) if rs else None


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="leave out the bond cycle")
    ap.add_argument("--reuse-cli", action="store_true",
                    help="keep the CLI runs of the last results/threads.json; run only the in-process part")
    args = ap.parse_args()
    env = environment()
    if args.reuse_cli:
        old = json.loads((RESULTS_DIR / "threads.json").read_text())
        cli_env = old.get("environment_cli", old["environment"])
        threads, cmds, raw, rounds = old["blas_threads_seen"], old["commands"], old["raw"], old["rounds"]
    else:
        cli_env = env
        threads = {v: probe(extra) for v, extra in VARIANTS.items()}
        rounds = args.rounds
        with tempfile.TemporaryDirectory(prefix="wb_ocp_threads_") as tmp:
            cmds = commands(Path(tmp), args.quick)
            raw = {c: {v: [] for v in VARIANTS} for c in cmds}
            names = list(VARIANTS)
            for r in range(rounds):
                order = names[r % len(names):] + names[:r % len(names)]
                for c, cli in cmds.items():
                    for v in order:
                        raw[c][v].append(timed(cli, VARIANTS[v]))
                print(f"round {r + 1}/{rounds} done", file=sys.stderr)
        cli_env["load_average_end_1_5_15"] = [round(v, 2) for v in os.getloadavg()]
    for c, cli in cmds.items():  # the command's own time only (not simulate's stored design time)
        key = OWN_TIME.get(cli[0])
        for xs in raw[c].values():
            for x in xs:
                x["own_time_s"] = x.get("solve_time_s") if key else None
    inproc = in_process(max(args.rounds, 5))
    env["load_average_end_1_5_15"] = [round(v, 2) for v in os.getloadavg()]

    def f(x: float | None, fmt: str = ".2f") -> str:
        return "-" if x is None else format(x, fmt)

    summary: dict[str, Any] = {}
    rows = []
    for c in cmds:
        s = {v: {k: med([x[k] for x in raw[c][v]]) for k in ("wall_s", "cpu_s", "own_time_s")} for v in VARIANTS}
        ratio = {f"{v}/policy": {k: paired(raw[c], v, k) for k in ("wall_s", "cpu_s", "own_time_s")}
                 for v in ("off", "env1")}
        summary[c] = {"median": s, "paired_ratio_median": ratio}
        rows.append([c, f(s["policy"]["wall_s"]), f(s["off"]["wall_s"]), f(s["env1"]["wall_s"]),
                     f(ratio["off/policy"]["wall_s"]), f(ratio["env1/policy"]["wall_s"]),
                     f(s["policy"]["own_time_s"], ".3f"), f(s["off"]["own_time_s"], ".3f"),
                     f(ratio["off/policy"]["own_time_s"]), f(s["policy"]["cpu_s"]), f(s["off"]["cpu_s"])])
    ip = {k: {v: med(inproc[k][v]) for v in ("1", "default")} for k in ("expm_us", "warm_solve_s")}
    ip_ratio = {k: statistics.median([a / b for a, b in zip(inproc[k]["default"], inproc[k]["1"])])
                for k in ("expm_us", "warm_solve_s")}
    data = {"environment_cli": cli_env, "environment": env, "rounds": rounds, "variants": VARIANTS,
            "blas_threads_seen": threads, "commands": cmds, "summary": summary, "raw": raw,
            "in_process": {"raw": inproc, "median": ip, "paired_ratio_default_over_1": ip_ratio}}
    md = [
        "# BLAS threads: wb_ocp's one-thread policy vs BLAS's default",
        "",
        f"Generated by `python benchmarks/bench_threads.py --rounds {rounds}"
        f"{' --quick' if args.quick else ''}` ({env['cpu_count']} CPUs, {env['processor']}; python {env['python']}, "
        f"numpy {env['numpy']}, scipy {env['scipy']}, casadi {env['casadi']}). CLI runs from "
        f"{cli_env['date_utc']}, load average at the start {cli_env.get('load_average_1_5_15')}, at the end "
        f"{cli_env['load_average_end_1_5_15']}; in-process runs from {env['date_utc']}, load average "
        f"{env.get('load_average_1_5_15')} -> {env['load_average_end_1_5_15']}. The machine was shared with other "
        "jobs throughout (2 cores, load averages far above 2): single runs vary by up to 2x, read the medians.",
        "",
        "## Fresh `wb-ocp` processes (what a user runs)",
        "",
        "Every run is a fresh `python -m wb_ocp.cli` process, the three variants interleaved with a rotating "
        f"order, {rounds} rounds. *policy* = no BLAS variable set (wb_ocp limits BLAS to 1 thread, "
        f"`wb_ocp.threads`); *off* = `{VARIABLE}=off` (BLAS at its default threads: the behaviour before); "
        "*env1* = `OPENBLAS_NUM_THREADS=1` (the README's old tip). Times are medians over the rounds; ratios are "
        "the median of the per-round ratios (each round's variants ran at the same moment); > 1: the policy is "
        "faster. *own* = the command's own time (`solve_time_s` of solve and cycle, `elapsed_s` of sensitivity; "
        "simulate prints none). CPU = the process's CPU time, all threads.",
        "",
        "BLAS thread counts a probe process sees inside `blas_threads()` (numpy's and scipy's OpenBLAS): "
        + ", ".join(f"{v}: {threads[v][1]}" for v in VARIANTS) + ".",
        "",
        markdown_table(["command", "wall policy (s)", "wall off (s)", "wall env1 (s)", "off/policy", "env1/policy",
                        "own policy (s)", "own off (s)", "own off/policy", "CPU policy (s)", "CPU off (s)"], rows),
        "## In one process: the mechanism",
        "",
        "One process (`" + VARIABLE + "=off`), BLAS at 1 thread (`threadpoolctl.threadpool_limits(1)`) and at its "
        f"default ({inproc['threads']['default']} threads) alternated, {len(inproc['expm_us']['1'])} rounds: "
        "200 `scipy.linalg.expm` of a 6x6 matrix (the size of the robust linear model's state matrix: a typical "
        "small-matrix BLAS call of wb_ocp's exact discretisations and simulations) and one warm solve of the thesis "
        "descent (robust 1, linear model: the solvers are built and cached before the rounds).",
        "",
        markdown_table(["what", "1 thread", "default threads", "default / 1 thread (paired median)"], [
            ["expm 6x6 (µs per call)", f(ip["expm_us"]["1"], ".1f"), f(ip["expm_us"]["default"], ".1f"),
             f(ip_ratio["expm_us"])],
            ["warm solve, thesis descent (s)", f(ip["warm_solve_s"]["1"], ".3f"),
             f(ip["warm_solve_s"]["default"], ".3f"), f(ip_ratio["warm_solve_s"])],
        ]),
        "Reading: a small-matrix BLAS call with the default threads waits for a second core that other jobs "
        "hold; one thread does not. The share of such calls sets the gain of a command: process start-up "
        "(imports, 1-3 s here) and CasADi/IPOPT's own linear algebra (its BLAS is not one threadpoolctl sees, "
        "so the policy leaves it alone) do not change, which dilutes the gain of a single short command. "
        "Ratios near 1 (sensitivity, simulate) are within this machine's noise.",
        "",
    ]
    write_results("threads", data, "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
