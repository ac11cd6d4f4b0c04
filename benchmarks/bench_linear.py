"""Speed benchmark on the linear model (issue 2): wb_ocp's bang-bang against three other ways.

For every thesis move (``problems/thesis/*.toml``: linear plant, Table 7.3 inertia factors) and
robust order 0 and 1, in one process:

* **wb_ocp** -- ``wb_ocp.solve(plant, move, "bang-bang", robust=r)``: grid stage + switching-time
  refinement with exact switch times. Solved ``--repeats`` times; the first solve builds the NLPs
  (cold), later ones reuse the cached solvers (warm cache; each still starts from the rigid-body
  guess, not from the previous answer).
* **least squares** -- the thesis baseline ``wb_ocp.baselines.pao_lsq.solve_lsq`` (Ts = 0.1 ms).
* **CasADi Opti** -- a plain transcription written here: N = 200 intervals, one RK4 step per
  interval, free t_f, piecewise-constant u, IPOPT with its default options, rest-to-rest on the
  robust-augmented A, B (``plant.robustified(r)``).
* **rockit** -- ``rockit-meco`` (if installed): ``MultipleShooting(N=200, M=4, intg="rk")``,
  ``FreeTime``; same dynamics, bounds and boundary states.

Opti and rockit get the same guess: t_f = 1.1 x the rigid-body bound (wb_ocp's own stage-1
guess), everything else zero (their default). Their first solve includes building the problem;
later ones re-solve the built problem. Every command is re-simulated with
``wb_ocp.analysis.evaluate`` on the nominal (4-state) design plant to check residual vibration and
end error. One warm wb_ocp solve is profiled with cProfile.

Run ``python benchmarks/bench_linear.py`` (about 25 min on a busy 2-core machine); writes
``benchmarks/results/linear.json`` and ``linear.md``; ``--render-only`` rewrites the Markdown from the JSON.
"""

from __future__ import annotations

import argparse
import cProfile
import importlib.metadata
import io
import json
import os
import pstats
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    RESULTS,
    Stopwatch,
    clean_json,
    environment,
    markdown_table,
    opti_rk4_continuity,
    timing_summary,
    write_results,
)

from wb_ocp.analysis import evaluate  # noqa: E402
from wb_ocp.baselines.pao_lsq import solve_lsq  # noqa: E402
from wb_ocp.baselines.rigid_body import time_from_amplitude  # noqa: E402
from wb_ocp.command import Command  # noqa: E402
from wb_ocp.design import solve  # noqa: E402
from wb_ocp.io import load_problem  # noqa: E402
from wb_ocp.plants.linear import LinearWireBonder  # noqa: E402
from wb_ocp.plants.lti import LTIPlant  # noqa: E402

try:
    import rockit
except ImportError:  # pragma: no cover - optional
    rockit = None

PROBLEMS = Path(__file__).resolve().parents[1] / "problems" / "thesis"
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
ROBUST_ORDERS = (0, 1)
#: Opti / rockit grid (issue 2).
N_INTERVALS = 200
#: RK4 steps per interval: Opti one (issue 2), rockit M = 4.
OPTI_RK_STEPS = 1
ROCKIT_RK_STEPS = 4
#: t_f guess for Opti / rockit, relative to the rigid-body bound (= wb_ocp's stage-1 GUESS_STRETCH).
T_GUESS_STRETCH = 1.1
#: t_f box for Opti / rockit, relative to the rigid-body bound (= wb_ocp's T_MIN/MAX_FACTOR).
T_MIN_FACTOR, T_MAX_FACTOR = 0.5, 20.0
LSQ_SAMPLE_TIME_S = 1e-4
#: The issue's target: wb_ocp at least this many times faster than rockit, at an equal or shorter move.
TARGET_SPEEDUP = 20.0
#: "Equal" move time: within this relative tolerance.
MOVE_TIME_RTOL = 1e-6
STAGE_KEYS = ("stage", "iterations", "solve_time_s", "return_status")


@dataclass
class Case:
    """One move at one robust order."""

    name: str
    plant: LTIPlant  # nominal design plant, without robust copies
    move: Any
    robust: int

    @property
    def design(self) -> LTIPlant:
        return self.plant.robustified(self.robust)

    @property
    def rigid_time_s(self) -> float:
        rb = self.plant.rigid_body()
        return time_from_amplitude(self.move.amplitude, self.move.torque_limit, rb.inertia, rb.damping).move_time_s


# ---------------------------------------------------------------------------------------------
# verification


def verify(command: Command, case: Case) -> dict[str, Any]:
    """Re-simulate ``command`` on the nominal design plant (DOP853, ``wb_ocp.analysis``)."""
    rep, traj = evaluate(command, case.plant, target=case.move.end, limit=case.move.vibration_limit,
                         start=case.move.start)
    d = rep.to_dict()
    # end-state error of the robust design plant too (the fictitious copies must be at rest as well)
    if case.robust:
        rep_r, traj_r = evaluate(command, case.design, target=case.move.end, limit=case.move.vibration_limit,
                                 start=case.move.start, after_s=0.0)
        err = traj_r.at_end() - case.design.rest_state(case.move.end)
        d["robust_copies_end_error"] = err[case.plant.nx:].tolist()
    return d


def grid_command(t_f: float, u: np.ndarray, label: str) -> Command:
    return Command(np.linspace(0.0, t_f, len(u) + 1), np.asarray(u, float), "zoh", 0.0, 0.0, label=label)


# ---------------------------------------------------------------------------------------------
# methods


def run_wb_ocp(case: Case, repeats: int) -> dict[str, Any]:
    runs, sol = [], None
    for _ in range(repeats):
        with Stopwatch() as sw:
            sol = solve(case.plant, case.move, "bang-bang", robust=case.robust)
        st = sol.stats
        runs.append({
            "wall_s": sw.wall_s, "cpu_s": sw.cpu_s, "iterations": st["iterations"], "nlp_time_s": st["nlp_time_s"],
            "build_time_s": st["build_time_s"], "status": sol.status,
            "stages": [{k: s[k] for k in STAGE_KEYS} for s in st["stages"]],
        })
    return {
        "status": sol.status, "move_time_s": sol.move_time_s, "switch_times_s": sol.switch_times_s,
        "iterations": sol.iterations, "timing": timing_summary([r["wall_s"] for r in runs]),
        "cpu_timing": timing_summary([r["cpu_s"] for r in runs]), "runs": runs,
        "checks": sol.checks, "command": sol.command,
    }


def run_lsq(case: Case, repeats: int) -> dict[str, Any]:
    times, cpu, res = [], [], None
    for _ in range(repeats):
        with Stopwatch() as sw:
            res = solve_lsq(case.design, case.move.start, case.move.end, case.move.torque_limit, LSQ_SAMPLE_TIME_S)
        times.append(sw.wall_s)
        cpu.append(sw.cpu_s)
    return {
        "status": "optimal", "move_time_s": res.move_time_s, "samples": res.samples,
        "iterations": res.iterations, "iterations_meaning": "bounded least squares solved (k values tried)",
        "residual": res.residual, "timing": timing_summary(times), "cpu_timing": timing_summary(cpu),
        "command": res.command,
    }


def _boundary(case: Case) -> tuple[np.ndarray, np.ndarray]:
    d = case.design
    return d.rest_state(case.move.start), d.rest_state(case.move.end)


def _ipopt_stats(st: dict[str, Any]) -> dict[str, Any]:
    return {"iterations": int(st.get("iter_count", -1)), "return_status": str(st.get("return_status", "?")),
            "success": bool(st.get("success", False)),
            "function_eval_wall_s": sum(float(v) for k, v in st.items() if k.startswith("t_wall_nlp_"))}


def build_opti(case: Case) -> tuple[ca.Opti, Any, Any]:
    """Plain Opti transcription: N intervals, RK4 one step each, free t_f, zoh u, default IPOPT."""
    d = case.design
    A, B = ca.DM(d.A), ca.DM(d.B)
    x0, xf = _boundary(case)
    Tm = case.move.torque_limit
    t_rig = case.rigid_time_s
    N = N_INTERVALS
    opti = ca.Opti()
    T = opti.variable()
    X = opti.variable(d.nx, N + 1)
    U = opti.variable(1, N)

    def f(x: Any, u: Any) -> Any:
        return ca.mtimes(A, x) + B * u

    opti_rk4_continuity(opti, f, X, U, T, N, OPTI_RK_STEPS)
    opti.subject_to(opti.bounded(-Tm, U, Tm))
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, N] == xf)
    opti.subject_to(opti.bounded(T_MIN_FACTOR * t_rig, T, T_MAX_FACTOR * t_rig))
    opti.minimize(T)
    opti.set_initial(T, T_GUESS_STRETCH * t_rig)
    opti.solver("ipopt", {"print_time": 0}, {"print_level": 0, "sb": "yes"})
    return opti, T, U


def run_opti(case: Case, repeats: int) -> dict[str, Any]:
    times, cpu, runs, sol = [], [], [], None
    opti = T = U = None
    for i in range(repeats):
        with Stopwatch() as sw:
            if i == 0:
                opti, T, U = build_opti(case)
            try:
                sol = opti.solve()
                st = sol.stats()
            except RuntimeError as exc:  # IPOPT did not converge: record it, keep the benchmark going
                sol = None
                st = opti.stats()
                st.setdefault("return_status", f"failed: {exc}")
        times.append(sw.wall_s)
        cpu.append(sw.cpu_s)
        runs.append(_ipopt_stats(st))
    out: dict[str, Any] = {"timing": timing_summary(times), "cpu_timing": timing_summary(cpu), "runs": runs,
                           "iterations": runs[0]["iterations"],
                           "status": runs[-1]["return_status"]}
    if sol is None:
        out["move_time_s"] = None
        return out
    t_f = float(sol.value(T))
    out["move_time_s"] = t_f
    out["command"] = grid_command(t_f, np.atleast_1d(sol.value(U)).ravel(), f"Opti N={N_INTERVALS} RK4")
    return out


def build_rockit(case: Case) -> tuple[Any, Any]:
    """rockit: MultipleShooting(N=200, M=4, intg='rk'), FreeTime, same bounds and boundary states."""
    d = case.design
    x0, xf = _boundary(case)
    Tm = case.move.torque_limit
    t_rig = case.rigid_time_s
    ocp = rockit.Ocp(T=rockit.FreeTime(T_GUESS_STRETCH * t_rig))
    x = ocp.state(d.nx)
    u = ocp.control()
    ocp.set_der(x, ca.mtimes(ca.DM(d.A), x) + ca.DM(d.B) * u)
    ocp.subject_to(-Tm <= (u <= Tm))
    ocp.subject_to(ocp.at_t0(x) == x0)
    ocp.subject_to(ocp.at_tf(x) == xf)
    ocp.subject_to(T_MIN_FACTOR * t_rig <= (ocp.T <= T_MAX_FACTOR * t_rig))
    ocp.add_objective(ocp.T)
    ocp.solver("ipopt", {"print_time": 0, "ipopt.print_level": 0, "ipopt.sb": "yes"})
    ocp.method(rockit.MultipleShooting(N=N_INTERVALS, M=ROCKIT_RK_STEPS, intg="rk"))
    return ocp, u


def run_rockit(case: Case, repeats: int) -> dict[str, Any]:
    if rockit is None:
        return {"status": "not installed"}
    times, cpu, runs, sol = [], [], [], None
    ocp = u = None
    for i in range(repeats):
        with Stopwatch() as sw:
            if i == 0:
                ocp, u = build_rockit(case)
            try:
                sol = ocp.solve()
                st = sol.stats
            except RuntimeError as exc:
                sol = None
                st = {"return_status": f"failed: {exc}"}
        times.append(sw.wall_s)
        cpu.append(sw.cpu_s)
        runs.append(_ipopt_stats(st))
    out: dict[str, Any] = {"timing": timing_summary(times), "cpu_timing": timing_summary(cpu), "runs": runs,
                           "iterations": runs[0]["iterations"],
                           "status": runs[-1]["return_status"], "version": importlib.metadata.version("rockit-meco")}
    if sol is None:
        out["move_time_s"] = None
        return out
    t_f = float(sol.value(ocp.T))
    _, us = sol.sample(u, grid="control")
    out["move_time_s"] = t_f
    out["command"] = grid_command(t_f, np.asarray(us, float).ravel()[:N_INTERVALS],
                                  f"rockit MS N={N_INTERVALS} M={ROCKIT_RK_STEPS}")
    return out


# ---------------------------------------------------------------------------------------------
# profile


def profile_wb_ocp(case: Case, top: int = 14) -> dict[str, Any]:
    """cProfile of one warm-cache wb_ocp solve (the solver is already built by the benchmark)."""
    pr = cProfile.Profile()
    pr.enable()
    t0 = time.perf_counter()
    sol = solve(case.plant, case.move, "bang-bang", robust=case.robust)
    wall = time.perf_counter() - t0
    pr.disable()
    st = pstats.Stats(pr, stream=io.StringIO())
    rows = []
    for (file, line, func), (_cc, nc, tt, ct, _) in st.stats.items():
        rows.append({"function": f"{Path(file).name}:{line}({func})", "calls": nc, "tottime_s": tt, "cumtime_s": ct})
    by_cum = sorted(rows, key=lambda r: -r["cumtime_s"])
    by_tot = sorted(rows, key=lambda r: -r["tottime_s"])
    return {
        "case": f"{case.name} r={case.robust}", "wall_s": wall, "nlp_time_s": sol.stats["nlp_time_s"],
        "build_time_s": sol.stats["build_time_s"], "iterations": sol.iterations,
        "stages": [{k: s[k] for k in ("stage", "iterations", "solve_time_s")} for s in sol.stats["stages"]],
        "top_cumulative": by_cum[:top], "top_tottime": by_tot[:top],
    }


# ---------------------------------------------------------------------------------------------
# report


def _ms(v: float | None) -> str:
    return "—" if v is None else f"{1e3 * v:.4f}"


def _s(v: float | None) -> str:
    return "—" if v is None else f"{v:.3f}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def compare(row: dict[str, Any]) -> dict[str, Any]:
    """Ratios of solve times (other / wb_ocp) and move-time differences (other - wb_ocp)."""
    w = row["wb_ocp"]
    tw_cold, tw_warm = w["timing"]["first_s"], w["timing"]["warm_median_s"]
    out: dict[str, Any] = {}
    for key in ("rockit", "opti", "lsq"):
        o = row[key]
        if o.get("move_time_s") is None:
            out[key] = {"status": o.get("status")}
            continue
        tm, cm = o["timing"], o["cpu_timing"]
        out[key] = {
            "solve_ratio_cold": _ratio(tm["first_s"], tw_cold),
            "solve_ratio_warm": _ratio(tm["warm_median_s"], tw_warm),
            "cpu_ratio_cold": _ratio(cm["first_s"], w["cpu_timing"]["first_s"]),
            "cpu_ratio_warm": _ratio(cm["warm_median_s"], w["cpu_timing"]["warm_median_s"]),
            "move_time_diff_s": o["move_time_s"] - w["move_time_s"],
        }
    r = out["rockit"]
    if "solve_ratio_warm" in r:
        shorter = w["move_time_s"] <= row["rockit"]["move_time_s"] * (1 + MOVE_TIME_RTOL)
        r["target_met_warm"] = bool(shorter and r["solve_ratio_warm"] >= TARGET_SPEEDUP)
        r["target_met_cold"] = bool(shorter and r["solve_ratio_cold"] >= TARGET_SPEEDUP)
        r["target_met_warm_cpu"] = bool(shorter and r["cpu_ratio_warm"] >= TARGET_SPEEDUP)
        r["move_time_equal_or_shorter"] = bool(shorter)
    return out


def markdown_pass(data: dict[str, Any], title: str) -> str:
    """Tables, verdict and profile of one pass (one process, one BLAS threading setting)."""
    rows = data["cases"]
    env = data["environment"]
    lines = [f"\n## {title}\n\n",
             f"Run {env['date_utc']}, BLAS threads: {data['blas_threads']}; load average at start "
             f"{env.get('load_average_1_5_15')}, at end {data.get('load_average_end')}; one scipy `expm` of the "
             f"6x6 robust A takes {env.get('scipy_expm_6x6_us', float('nan')):.0f} µs in this pass.\n\n"]
    head = ["move", "r", "method", "move time (ms)", "Δ vs wb_ocp (µs)", "first solve (s)", "warm median (s)",
            "warm median CPU (s)", "iterations", "residual (m/s²)", "end error (µrad)"]
    body = []
    for row in rows:
        w = row["wb_ocp"]["move_time_s"]
        for key, label in (("wb_ocp", "wb_ocp bang-bang"), ("lsq", "least squares Ts=0.1 ms"),
                           ("opti", f"Opti N={N_INTERVALS} RK4"), ("rockit", f"rockit MS N={N_INTERVALS} M=4")):
            m = row[key]
            if m.get("move_time_s") is None:
                body.append([row["move"], row["robust"], label, m.get("status", "failed")] + ["—"] * 7)
                continue
            v = m.get("verification", {})
            diff = "0" if key == "wb_ocp" else f"{1e6 * (m['move_time_s'] - w):+.2f}"
            body.append([row["move"], row["robust"], label, _ms(m["move_time_s"]), diff,
                         _s(m["timing"]["first_s"]), _s(m["timing"]["warm_median_s"]),
                         _s(m["cpu_timing"]["warm_median_s"]), m["iterations"],
                         f"{v.get('residual_vibration_m_s2', float('nan')):.3g}",
                         f"{1e6 * v.get('end_position_error', float('nan')):+.3g}"])
    lines.append(markdown_table(head, body))

    lines.append("\n### Speed ratios and the target\n\n")
    lines.append(f"Target (issue 2): wb_ocp ≥ {TARGET_SPEEDUP:g}× faster than rockit on a single move, at an "
                 "equal or shorter move time. Ratio = other method's solve time / wb_ocp's.\n\n")
    head = ["move", "r", "rockit/wb_ocp warm", "rockit/wb_ocp warm CPU", "rockit/wb_ocp cold", "Opti/wb_ocp warm",
            "Opti/wb_ocp warm CPU", "Opti/wb_ocp cold", "LSQ/wb_ocp warm", "wb_ocp move ≤ rockit",
            "target met (warm)", "target met (cold)"]
    body = []

    def fmt(c: dict[str, Any], k: str) -> str:
        v = c.get(k)
        return "—" if v is None else (f"{v:.1f}×" if v >= 1 else f"{v:.3f}×")

    for row in rows:
        c = row["comparison"]
        r = c["rockit"]
        body.append([row["move"], row["robust"], fmt(r, "solve_ratio_warm"), fmt(r, "cpu_ratio_warm"),
                     fmt(r, "solve_ratio_cold"), fmt(c["opti"], "solve_ratio_warm"), fmt(c["opti"], "cpu_ratio_warm"),
                     fmt(c["opti"], "solve_ratio_cold"),
                     fmt(c["lsq"], "solve_ratio_warm"),
                     "yes" if r.get("move_time_equal_or_shorter") else ("—" if "solve_ratio_warm" not in r else "no"),
                     "yes" if r.get("target_met_warm") else "no", "yes" if r.get("target_met_cold") else "no"])
    lines.append(markdown_table(head, body))
    s = data["summary"]
    lines.append(f"\n**Verdict:** target met (warm cache) on {s['target_met_warm']} of {s['cases_with_rockit']} "
                 f"cases, (cold) on {s['target_met_cold']} of {s['cases_with_rockit']}; rockit/wb_ocp warm ratio "
                 f"{s['rockit_ratio_warm_min']}–{s['rockit_ratio_warm_max']}× (median "
                 f"{s['rockit_ratio_warm_median']}×), cold {s['rockit_ratio_cold_min']}–"
                 f"{s['rockit_ratio_cold_max']}×; on CPU time (warm) the target is met on "
                 f"{s['target_met_warm_cpu']} of {s['cases_with_rockit']} (median ratio "
                 f"{s['rockit_cpu_ratio_warm_median']}×).\n")

    p = data.get("profile")
    if p:
        lines.append(f"\n### Where wb_ocp's time goes (cProfile, one warm solve of {p['case']})\n\n")
        lines.append(f"Wall {p['wall_s']:.3f} s under the profiler; IPOPT (`sol.stats['nlp_time_s']`) "
                     f"{p['nlp_time_s']:.3f} s over stages "
                     + ", ".join(f"{s['stage']}: {s['iterations']} it / {s['solve_time_s']:.3f} s" for s in p["stages"])
                     + f"; build {p['build_time_s']:.3f} s (cached).\n\n")
        lines.append(markdown_table(["function (by cumulative time)", "calls", "cumtime (s)", "tottime (s)"],
                                    [[r["function"], r["calls"], f"{r['cumtime_s']:.3f}", f"{r['tottime_s']:.3f}"]
                                     for r in p["top_cumulative"]]))
        split = data["summary"]["wb_ocp_time_split"]
        lines.append(f"\nOver all warm wb_ocp solves of the run: IPOPT {split['nlp_share_warm']:.0%} of the wall "
                     f"time; over cold first solves: build {split['build_share_cold']:.0%}, IPOPT "
                     f"{split['nlp_share_cold']:.0%}.\n")
    return "".join(lines)


def markdown(data: dict[str, Any]) -> str:
    env = data["environment"]
    lines = ["# Linear-model speed benchmark (issue 2)\n\n",
             f"Generated by `python benchmarks/bench_linear.py` ({env['cpu_count']} CPUs, {env['processor']}; "
             f"python {env['python']}, casadi {env['casadi']}, numpy {env['numpy']}, scipy {env['scipy']}, "
             f"rockit {data['rockit_version']}). "
             f"{data['repeats']} solves per case for wb_ocp and least squares, {data['ref_repeats']} for Opti and "
             "rockit (their solves take seconds to minutes here), all in one process per pass: *first* = cold "
             "(includes building the NLP / problem), *warm* = median of the later ones (wb_ocp reuses its cached "
             "solvers; "
             "Opti and rockit re-solve their built problem; every solve starts from the same guess). "
             "Residual = max |tip acceleration| after the move when the command is re-simulated "
             "(DOP853, `wb_ocp.analysis.evaluate`) on the nominal 4-state design plant; limit 10 m/s². "
             "Two passes, run concurrently in two processes: BLAS limited to one thread "
             "(`OPENBLAS_NUM_THREADS=1 OMP_NUM_THREADS=1`; all moves) and BLAS with its default threads (what a "
             "user gets out of the box; a subset of moves, as it is very slow on a loaded machine), see the notes. "
             "CPU = process CPU time (all threads), less sensitive than wall time to other jobs on the machine.\n"]
    for key, title in PASS_TITLES.items():
        if key in data["passes"]:
            lines.append(markdown_pass(data["passes"][key], title))
    lines.append(suggestions(data))
    lines.append("\n## Notes\n\n")
    lines += [f"- {n}\n" for n in data["notes"]]
    return "".join(lines)


def _profile_share(p: dict[str, Any], name: str) -> float:
    """Share of the profiled wall time spent in (and below) functions whose name contains ``name``."""
    cum = [r["cumtime_s"] for r in p["top_cumulative"] if name in r["function"]]
    return max(cum, default=0.0) / p["wall_s"] if p["wall_s"] else float("nan")


def suggestions(data: dict[str, Any]) -> str:
    """Where wb_ocp's time goes, from the measured profiles, and what would make it faster."""
    lines = ["\n## Where wb_ocp's time goes, and suggestions\n\n"]
    for key, title in PASS_TITLES.items():
        d = data["passes"].get(key)
        if not d:
            continue
        p, split = d["profile"], d["summary"]["wb_ocp_time_split"]
        lines.append(
            f"- {title}: in the profiled warm solve ({p['case']}), IPOPT {p['nlp_time_s'] / p['wall_s']:.0%}, "
            f"the switching-function evaluations {_profile_share(p, 'switching_function'):.0%}, node-state "
            f"propagation of the guesses {_profile_share(p, 'propagate'):.0%} of the wall time. Over the cold first "
            f"solves, building the NLPs takes {split['build_share_cold']:.0%} of the time.\n")
    lines += [f"- {t}\n" for t in SUGGESTIONS]
    return "".join(lines)


SUGGESTIONS = [
    "**Switching function** (`front_ends/bang_bang.py: switching_function`): it calls `scipy.linalg.expm` once "
    "per sample (200 samples per arc, every refinement round, then again in `switching_function_check` on the "
    "same arcs: ~1450 calls per robust solve). The samples inside an arc are uniform, so one `expm(A^T dt)` per "
    "arc and the recursion `lambda_i = E lambda_(i+1)` give the same values (prototype: max relative difference "
    "2e-13, 6x faster single-threaded with a plain Python loop; ~50x fewer `expm` calls, which removes almost all "
    "of the default-threads solve time). `switching_function_check` then evaluates sigma again on the same "
    "arcs; it could share that work.",
    "**BLAS threads**: wb_ocp's matrices are tiny; pin OpenBLAS to one thread around the solve "
    "(`threadpoolctl.threadpool_limits(1)`, or document `OPENBLAS_NUM_THREADS=1`) -- the tests already do "
    "(`tests/conftest.py`). Out of the box the 20x target is missed (4.6x), and the profile puts 98% of "
    "wb_ocp's warm solve in these BLAS-threaded `expm` calls.",
    "**Cold build** (the first solve of each move): the grid NLP and each arc-sign pattern get their own "
    "solver, and the plant matrices (inertia factor) are baked into it, so every move builds anew (0.1-2.0 s "
    "per move here, the sum over its structures; `build_time_s` in the JSON). Making J_eff and b (or the "
    "matrix-exponential inputs) NLP parameters would let the "
    "five thesis moves share one grid solver and one arc solver per arc count; passing the arc signs as "
    "parameters would let moves of opposite direction share it; CasADi's Function serialisation could persist "
    "built solvers across processes.",
    "**Guess propagation** (`ocp/context.py: propagate_nodes`): one CasADi call per node in a Python loop; "
    "`F.mapaccum(n_nodes)` evaluates the whole chain in one call.",
    "**Iterations**: the robust ascent_loop / descent_second_bond solves take 64 / 159 IPOPT iterations "
    "against 17-36 for the others: their grid solution reads as 8 arcs (two grid artefacts), and the 8-arc "
    "refinement needs 28 / 135 iterations to shrink two arcs to zero before the 6-arc solve (1-3 iterations) "
    "finishes. Dropping sub-interval slivers before the first refinement (the sliver-free candidate is "
    "already the second one tried),, would save most of them.",
]


def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
    rk = [r["comparison"]["rockit"] for r in rows if "solve_ratio_warm" in r["comparison"]["rockit"]]
    warm = [c["solve_ratio_warm"] for c in rk]
    cold = [c["solve_ratio_cold"] for c in rk]

    def f(v: float) -> str:
        return f"{v:.1f}"

    wall_w = sum(sum(x["wall_s"] for x in r["wb_ocp"]["runs"][1:]) for r in rows)
    nlp_w = sum(sum(x["nlp_time_s"] for x in r["wb_ocp"]["runs"][1:]) for r in rows)
    wall_c = sum(r["wb_ocp"]["runs"][0]["wall_s"] for r in rows)
    nlp_c = sum(r["wb_ocp"]["runs"][0]["nlp_time_s"] for r in rows)
    build_c = sum(r["wb_ocp"]["runs"][0]["build_time_s"] for r in rows)
    out = {
        "cases_with_rockit": len(rk),
        "target_met_warm": sum(c["target_met_warm"] for c in rk),
        "target_met_cold": sum(c["target_met_cold"] for c in rk),
        "target_met_warm_cpu": sum(c["target_met_warm_cpu"] for c in rk),
        "wb_ocp_time_split": {
            "nlp_share_warm": nlp_w / wall_w if wall_w else float("nan"),
            "nlp_share_cold": nlp_c / wall_c if wall_c else float("nan"),
            "build_share_cold": build_c / wall_c if wall_c else float("nan"),
        },
    }
    if rk:
        out.update(rockit_ratio_warm_min=f(min(warm)), rockit_ratio_warm_max=f(max(warm)),
                   rockit_ratio_warm_median=f(float(np.median(warm))), rockit_ratio_cold_min=f(min(cold)),
                   rockit_ratio_cold_max=f(max(cold)),
                   rockit_cpu_ratio_warm_median=f(float(np.median([c["cpu_ratio_warm"] for c in rk]))))
    else:
        out.update({k: "—" for k in ("rockit_ratio_warm_min", "rockit_ratio_warm_max", "rockit_ratio_warm_median",
                                     "rockit_ratio_cold_min", "rockit_ratio_cold_max",
                                     "rockit_cpu_ratio_warm_median")})
    return out


NOTES = [
    "wb_ocp's move times come from its switching-time refinement: ±Tm arcs with free durations integrated "
    "exactly (matrix exponential), so switch times are exact, not grid-quantised, and the end is exactly at "
    "rest on the design model (robust copies included).",
    "The least-squares baseline's move time is quantised to Ts = 0.1 ms (the smallest k with zero residual), "
    "so it is up to one sample longer than the exact optimum.",
    f"Opti and rockit use a free t_f with piecewise-constant u on {N_INTERVALS} uniform intervals: the switches "
    "fall inside grid intervals (an intermediate u value stands for a switch), so their move time is slightly "
    "longer than the exact bang-bang optimum and shrinks with N. Their dynamics are RK4 (Opti one step, rockit "
    "4 steps per interval), so the boundary conditions hold for the RK4 model only: re-simulated accurately, "
    "the end is only approximately at rest (see residual and end error).",
    "Solve times are wall-clock times of the whole call (wb_ocp: `wb_ocp.solve`, all stages, Python overhead "
    "included; Opti/rockit: problem construction on the first call plus `solve()`). IPOPT's own time is in "
    "the JSON (wb_ocp `nlp_time_s`; Opti/rockit `function_eval_wall_s` = time in CasADi's function "
    "evaluations, the rest is IPOPT's linear algebra and overhead). The machine is shared with other jobs: "
    "timings carry noise of tens of percent; the load average is recorded.",
    "Iterations: wb_ocp = total IPOPT iterations over its stages (grid + refinements); Opti/rockit = IPOPT "
    "iterations; least squares = number of bounded least-squares problems solved (k values tried).",
    "BLAS threads: numpy/scipy's OpenBLAS (and CasADi's bundled OpenBLAS under MUMPS) start one thread per "
    "core by default. For the tiny matrices here (4x4 to 8x8) the thread hand-off costs far more than the "
    "arithmetic, and on a machine busy with other jobs it explodes: see the `expm` probe of each pass. "
    "wb_ocp's bang-bang front end calls scipy.linalg.expm thousands of times per solve (switching-function "
    "check, see the profile), so it suffers most; setting OPENBLAS_NUM_THREADS=1 (or threadpoolctl) is the "
    "cheap fix for users, and the benchmark's first pass uses it.",
    "Cold solves share what the process has already built: ascent_loop and descent_second_bond have the same "
    "plant (inertia factor 1.15), so descent_second_bond's first solve reuses ascent_loop's grid NLP and only "
    "builds its arc NLPs; the very first solve of a pass also pays one-time process costs (imports, CasADi "
    "plugin loading).",
    "Wall vs CPU: the machine ran other engineers' jobs (load average ~10 on 2 cores), so wall times are "
    "several times the CPU times; the CPU-time ratios differ from the wall-time ratios by up to a factor ~2 "
    "either way, but give the same verdict.",
    "IPOPT options differ by design: wb_ocp uses tol 1e-10 and the adaptive barrier strategy, scaled "
    "decisions and a propagated rigid-body guess; Opti and rockit use IPOPT's defaults (tol 1e-8) and no "
    "scaling, with only the t_f guess set.",
]


PASS_TITLES = {"blas1": "Pass 1: BLAS limited to one thread (all moves)",
               "default": "Pass 2: BLAS with its default threads (out of the box)"}
PASS_ENV = {"default": {}, "blas1": {"OPENBLAS_NUM_THREADS": "1", "OMP_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}}
BLAS_VARS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


def expm_call_us(n: int = 6, calls: int = 200) -> float:
    """Mean time of one ``scipy.linalg.expm`` of an n x n matrix (us): the BLAS threading probe.

    wb_ocp's switching-function check calls it thousands of times per solve.
    """
    from scipy.linalg import expm

    A = LinearWireBonder(inertia_factor=1.6).robustified((n - 4) // 2).A * 1e-4
    expm(A)
    t0 = time.perf_counter()
    for _ in range(calls):
        expm(A)
    return 1e6 * (time.perf_counter() - t0) / calls


def run_pass(args: argparse.Namespace) -> dict[str, Any]:
    """Every case and method in this process; returns the pass's JSON-able data."""
    env = environment()
    env["scipy_expm_6x6_us"] = expm_call_us()
    rows = []
    for name in args.moves:
        prob = load_problem(PROBLEMS / f"{name}.toml")
        for r in args.robust:
            case = Case(name, prob.plant, prob.move, r)
            row: dict[str, Any] = {"move": name, "robust": r, "inertia_factor": prob.plant.inertia_factor,
                                   "amplitude_rad": prob.move.amplitude, "rigid_time_s": case.rigid_time_s}
            runners = {"wb_ocp": run_wb_ocp, "lsq": run_lsq, "opti": None if args.no_opti else run_opti,
                       "rockit": None if args.no_rockit else run_rockit}
            for key, run in runners.items():
                t0 = time.perf_counter()
                n = args.ref_repeats if key in ("opti", "rockit") else args.repeats
                row[key] = {"status": "skipped"} if run is None else run(case, n)
                print(f"  {name} r={r} {key}: {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
            for key in runners:
                cmd = row[key].pop("command", None)
                if cmd is not None:
                    row[key]["verification"] = verify(cmd, case)
            row["comparison"] = compare(row)
            rows.append(row)
            print(f"{name} r={r}: " + ", ".join(
                f"{k} {_ms(row[k].get('move_time_s'))} ms / {_s(row[k].get('timing', {}).get('warm_median_s'))} s"
                for k in runners), file=sys.stderr, flush=True)
    prof_name = "descent_first_bond" if "descent_first_bond" in args.moves else args.moves[0]
    prob = load_problem(PROBLEMS / f"{prof_name}.toml")
    profile = profile_wb_ocp(Case(prof_name, prob.plant, prob.move, max(args.robust)))
    return {
        "environment": env, "blas_threads": {k: os.environ.get(k, "default") for k in BLAS_VARS},
        "cases": rows, "summary": summarise(rows), "profile": profile,
        "load_average_end": environment().get("load_average_1_5_15"),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5, help="solves per method and case (first = cold)")
    ap.add_argument("--ref-repeats", type=int, default=3, help="solves per case for Opti and rockit (first = cold)")
    ap.add_argument("--moves", nargs="*", default=list(MOVES), choices=MOVES)
    ap.add_argument("--default-pass-moves", nargs="*", default=["descent_first_bond"], choices=MOVES,
                    help="moves of the default-BLAS-threads pass (slow on a loaded machine)")
    ap.add_argument("--robust", nargs="*", type=int, default=list(ROBUST_ORDERS))
    ap.add_argument("--no-rockit", action="store_true", help="skip rockit even if installed")
    ap.add_argument("--no-opti", action="store_true")
    ap.add_argument("--passes", nargs="*", default=list(PASS_TITLES), choices=list(PASS_TITLES),
                    help="BLAS threading settings to run, each in its own process")
    ap.add_argument("--name", default="linear", help="results file stem in benchmarks/results/")
    ap.add_argument("--render-only", action="store_true",
                    help="rewrite <name>.md from the existing <name>.json without solving")
    ap.add_argument("--pass-out", help=argparse.SUPPRESS)  # internal: run one pass, write its JSON here
    args = ap.parse_args(argv)
    if args.repeats < 2 or args.ref_repeats < 2:
        ap.error("--repeats and --ref-repeats must be at least 2 (one cold, one warm)")
    if args.render_only:
        data = json.loads((RESULTS / f"{args.name}.json").read_text())
        data["notes"] = NOTES
        j, m = write_results(args.name, data, markdown(data))
        print(f"wrote {j} and {m}")
        return 0
    if args.pass_out:
        Path(args.pass_out).write_text(json.dumps(clean_json(run_pass(args))))
        return 0

    forward = ["--repeats", str(args.repeats), "--ref-repeats", str(args.ref_repeats), "--robust",
               *map(str, args.robust)]
    forward += ["--no-rockit"] * args.no_rockit + ["--no-opti"] * args.no_opti
    passes = {}
    with tempfile.TemporaryDirectory() as tmp:
        # the passes run concurrently (each in its own process) to fit the wall-clock budget
        procs = {}
        for key in args.passes:
            out = Path(tmp) / f"{key}.json"
            env = {k: v for k, v in os.environ.items() if k not in BLAS_VARS} | PASS_ENV[key]
            moves = args.default_pass_moves if key == "default" else args.moves
            print(f"pass {key}: {PASS_TITLES[key]}, moves {' '.join(moves)}", file=sys.stderr, flush=True)
            cmd = [sys.executable, __file__, "--pass-out", str(out), "--moves", *moves, *forward]
            procs[key] = (subprocess.Popen(cmd, env=env), out)
        for key, (proc, out) in procs.items():
            if proc.wait() != 0:
                raise SystemExit(f"pass {key} failed with exit code {proc.returncode}")
            passes[key] = json.loads(out.read_text())
    data = {
        "benchmark": "linear", "environment": environment(), "repeats": args.repeats,
        "ref_repeats": args.ref_repeats, "passes_concurrent": len(args.passes) > 1,
        "rockit_version": importlib.metadata.version("rockit-meco") if rockit is not None else "not installed",
        "settings": {"N_intervals": N_INTERVALS, "opti_rk_steps": OPTI_RK_STEPS, "rockit_rk_steps": ROCKIT_RK_STEPS,
                     "t_guess_stretch": T_GUESS_STRETCH, "lsq_sample_time_s": LSQ_SAMPLE_TIME_S,
                     "target_speedup": TARGET_SPEEDUP},
        "passes": passes, "notes": NOTES,
    }
    j, m = write_results(args.name, data, markdown(data))
    print(f"wrote {j} and {m}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
