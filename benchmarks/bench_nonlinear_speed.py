"""Nonlinear move speed (issue 11): wb_ocp's bang-bang on the slider-crank against a mapped-SX Opti peer.

The move: descent to first bond on the nonlinear plant (SPEC 4.2, 30.3 -> 0 deg), robust order 0 and 1.

* **wb_ocp** -- ``wb_ocp.solve(NonlinearWireBonder(), move, "bang-bang", robust=r)`` with the default
  nonlinear transcription (12 shooting nodes x 4 RK4 substeps per arc; the switch times exact for it).
* **Opti (mapped SX)** -- the peer a competent CasADi user writes: ``casadi.Opti`` with N = 200
  intervals of piecewise-constant torque and free ``t_f``; one RK4 step per interval (the plant's
  own SX equation of motion, common subexpressions eliminated) is one SX ``Function`` ``.map``-ed over
  the 200 intervals; states scaled by their magnitude; a rigid-body guess (bang-bang at the rigid
  switch fraction over 1.1 x the rigid-body bound, states propagated through the same step); start
  and end at rest (robust copies included), crank range, IPOPT/mumps with the same ``tol`` (1e-10)
  and ``mu_strategy`` as wb_ocp. 200 RK4 steps over the move, as many as wb_ocp's 4 arcs x 48
  (2 RK4 substeps per interval made it 1.6-2x slower; ``expand=True`` 9x slower, ``BENCH_OPTI_EXPAND``).

Cold = a fresh process's build + first solve (import excluded); every method runs in its own
subprocess, the rounds interleaved (wb_ocp, Opti, wb_ocp, Opti, ...), medians over rounds. Warm = a
second solve of the same move in the same process (wb_ocp: built solvers cached; Opti: ``opti.solve()``
again from its guess). Nearby = wb_ocp with ``warm_start=`` the solution of the same move ending 0.5 deg
lower (the front end's seed path: Newton on the arcs, no IPOPT). Ratios are peer / wb_ocp, same run.

Every command is re-simulated by ``wb_ocp.analysis.evaluate`` (scipy DOP853, not the designs' RK4) on
the nominal plant: residual vibration and end error.

Run ``python benchmarks/bench_nonlinear_speed.py [--rounds 5]`` (writes
``benchmarks/results/nonlinear_speed.{json,md}``).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import environment, markdown_table, write_results  # noqa: E402

START_DEG, END_DEG = 30.3, 0.0
NEARBY_END_DEG = -0.5
N_OPTI = 200
OPTI_RK_STEPS = 1
T_GUESS_STRETCH = 1.1
TOL = 1e-10
TARGET_SPEEDUP = 3.0
#: expand the mapped MX graph to SX for IPOPT (``BENCH_OPTI_EXPAND=1``): measured 9x slower cold (37.6 s against
#: 4.2 s, building the SX Hessian of 400 inlined RK4 steps), so the peer keeps the mapped MX graph
EXPAND = os.environ.get("BENCH_OPTI_EXPAND", "0") == "1"


def _evaluate(cmd: Any, robust: int) -> dict[str, float]:
    from wb_ocp.analysis import evaluate
    from wb_ocp.plants import NonlinearWireBonder

    rep, _ = evaluate(cmd, NonlinearWireBonder(), target=math.radians(END_DEG), limit=10.0,
                      start=math.radians(START_DEG))
    return {"residual_m_s2": rep.residual_vibration_m_s2, "end_error_rad": rep.end_position_error}


def run_wb_ocp(robust: int) -> dict[str, Any]:
    import wb_ocp
    from wb_ocp.plants import NonlinearWireBonder

    plant = NonlinearWireBonder()
    move = wb_ocp.Move(math.radians(START_DEG), math.radians(END_DEG))
    t0 = time.perf_counter()
    sol = wb_ocp.solve(plant, move, "bang-bang", robust=robust)
    cold = time.perf_counter() - t0
    t0 = time.perf_counter()
    wb_ocp.solve(plant, move, "bang-bang", robust=robust)
    warm = time.perf_counter() - t0
    near = wb_ocp.solve(plant, move.replace(end=math.radians(NEARBY_END_DEG)), "bang-bang", robust=robust)
    t0 = time.perf_counter()
    again = wb_ocp.solve(plant, move, "bang-bang", robust=robust, warm_start=near)
    nearby = time.perf_counter() - t0
    return {"cold_s": cold, "warm_s": warm, "nearby_s": nearby, "move_time_s": sol.move_time_s,
            "nearby_move_time_s": again.move_time_s, "status": sol.status,
            "switches": len(sol.command.switch_times()),
            "sign_agreement": sol.checks.get("switching_function", {}).get("sign_agreement"),
            "stages": [s["stage"] for s in sol.stats["stages"]], **_evaluate(sol.command, robust)}


def build_opti(robust: int) -> tuple[Any, Any, dict[str, Any]]:
    """The mapped-SX Opti peer (module docstring). Returns ``(opti, variables, info)``."""
    import casadi as ca
    import numpy as np

    from wb_ocp.baselines.rigid_body import time_from_amplitude
    from wb_ocp.plants import NonlinearWireBonder

    plant = NonlinearWireBonder().robustified(robust)
    nx, N = plant.nx, N_OPTI
    th0, th1 = math.radians(START_DEG), math.radians(END_DEG)
    x0, xf = plant.rest_state(th0), plant.rest_state(th1)
    Tm = 1.6949
    rb = plant.rigid_body()
    rigid = time_from_amplitude(abs(th1 - th0), Tm, rb.inertia, rb.damping)
    x, u, h = ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("h")
    f = ca.Function("f", [x, u], [ca.cse(plant.ode_expr(x, u))])
    xk, dt = x, h / OPTI_RK_STEPS
    for _ in range(OPTI_RK_STEPS):
        k1 = f(xk, u)
        k2 = f(xk + dt / 2 * k1, u)
        k3 = f(xk + dt / 2 * k2, u)
        k4 = f(xk + dt * k3, u)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    step = ca.Function("step", [x, u, h], [ca.cse(xk)])
    # rigid-body guess, states propagated through the same step
    tf0 = T_GUESS_STRETCH * rigid.move_time_s
    direction = np.sign(th1 - th0)
    tc = (np.arange(N) + 0.5) / N * tf0
    u0 = np.where(tc < rigid.switch_fraction * tf0, direction, -direction) * Tm
    X0 = [x0]
    for k in range(N):
        X0.append(np.array(step(X0[-1], u0[k], tf0 / N)).ravel())
    X0 = np.array(X0).T
    xs = np.maximum(np.abs(np.hstack([X0, x0[:, None], xf[:, None]])).max(axis=1), 1e-9)
    opti = ca.Opti()
    Xt = opti.variable(nx, N + 1)
    U = opti.variable(1, N)
    Tt = opti.variable()
    X = ca.diag(xs) @ Xt
    T = Tt * tf0
    F = step.map(N)
    opti.subject_to((X[:, 1:] - F(X[:, :-1], U, T / N)) / ca.repmat(xs, 1, N) == 0)
    opti.subject_to(Xt[:, 0] == x0 / xs)
    opti.subject_to(Xt[:, N] == xf / xs)
    opti.subject_to(opti.bounded(-Tm, U, Tm))
    opti.subject_to(opti.bounded(0.5 * rigid.move_time_s / tf0, Tt, 20.0))
    lo, hi = plant.position_range()
    opti.subject_to(opti.bounded(lo / xs[0], Xt[0, 1:N], hi / xs[0]))
    opti.minimize(Tt)
    opti.set_initial(Xt, X0 / xs[:, None])
    opti.set_initial(U, u0)
    opti.set_initial(Tt, 1.0)
    ipopt = {"print_level": 0, "sb": "yes", "tol": TOL, "constr_viol_tol": TOL, "mu_strategy": "adaptive",
             "max_iter": 3000}
    opti.solver("ipopt", {"print_time": 0, "expand": EXPAND}, ipopt)
    return opti, (U, T), {"tf0": tf0}


def run_opti(robust: int) -> dict[str, Any]:
    import numpy as np

    from wb_ocp.command import Command

    t0 = time.perf_counter()
    opti, (U, T), _ = build_opti(robust)
    sol = opti.solve()
    cold = time.perf_counter() - t0
    iters = int(sol.stats()["iter_count"])
    tf = float(sol.value(T))
    u = np.asarray(sol.value(U), float).ravel()
    t0 = time.perf_counter()
    opti.solve()
    warm = time.perf_counter() - t0
    from wb_ocp.plants import NonlinearWireBonder

    hold = NonlinearWireBonder().hold_input(math.radians(END_DEG))
    cmd = Command(np.linspace(0.0, tf, u.size + 1), u, "zoh", hold, NonlinearWireBonder().hold_input(
        math.radians(START_DEG)))
    return {"cold_s": cold, "warm_s": warm, "move_time_s": tf, "iterations": iters,
            "status": sol.stats()["return_status"], **_evaluate(cmd, robust)}


METHODS = {"wb_ocp": run_wb_ocp, "wb_ocp_compiled": run_wb_ocp, "opti_mapped_sx": run_opti, "wb_ocp_base": run_wb_ocp}
#: ``wb_ocp_base``: the same wb_ocp calls on another checkout (``BENCH_BASE_PYTHONPATH``, e.g. the commit
#: before issue 11's nonlinear work): the before/after ratio in the same run
#: ``wb_ocp_compiled``: the arc Newton's RK4 step compiled to C (``WB_OCP_COMPILE=1``), loaded from a disk
#: cache (a temporary folder) that one priming run (reported as ``first_compile``) filled


def child(method: str, robust: int) -> None:
    import wb_ocp  # noqa: F401  (import outside the timing, as the issue's cold)

    print(json.dumps(METHODS[method](robust)))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--robust", type=int, nargs="*", default=[0, 1])
    ap.add_argument("--child", nargs=2, metavar=("METHOD", "R"), help=argparse.SUPPRESS)
    ap.add_argument("--name", default="nonlinear_speed")
    ap.add_argument("--methods", nargs="*", default=["wb_ocp", "wb_ocp_compiled", "opti_mapped_sx"],
                    help="also wb_ocp_base (with BENCH_BASE_PYTHONPATH set)")
    args = ap.parse_args()
    if args.child:
        child(args.child[0], int(args.child[1]))
        return
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "1", "WB_OCP_COMPILE": "0"}
    import tempfile

    compile_dir = tempfile.mkdtemp(prefix="wb_ocp_compiled_")
    env_c = {**env, "WB_OCP_COMPILE": "1", "WB_OCP_CACHE_DIR": compile_dir}

    def run(m: str, r: int) -> dict[str, Any]:
        e = env_c if m == "wb_ocp_compiled" else env
        if m == "wb_ocp_base":
            e = {**env, "PYTHONPATH": os.environ["BENCH_BASE_PYTHONPATH"]}
        out = subprocess.run([sys.executable, __file__, "--child", m, str(r)], capture_output=True, text=True,
                             env=e, check=True)
        return json.loads(out.stdout.strip().splitlines()[-1])

    first_compile = ({f"r={r}": run("wb_ocp_compiled", r)["cold_s"] for r in args.robust}
                     if "wb_ocp_compiled" in args.methods else {})
    runs: dict[str, list[dict[str, Any]]] = {}
    for rnd in range(args.rounds):
        for r in args.robust:
            for m in args.methods:
                res = run(m, r)
                runs.setdefault(f"{m} r={r}", []).append(res)
                print(f"round {rnd} {m} r={r}: cold {res['cold_s']:.3f} s, T {res['move_time_s'] * 1e3:.5f} ms",
                      flush=True)
    summary: dict[str, Any] = {}
    rows = []
    for r in args.robust:
        o = runs[f"opti_mapped_sx r={r}"]
        med_o = {key: statistics.median(x[key] for x in o) for key in ("cold_s", "warm_s")}
        summary[f"r={r}"] = {"opti": med_o, "first_compile_cold_s": first_compile.get(f"r={r}")}
        for m in [m for m in args.methods if m.startswith("wb_ocp")]:
            w = runs[f"{m} r={r}"]
            med = {key: statistics.median(x[key] for x in w) for key in ("cold_s", "warm_s", "nearby_s")}
            t_w, t_o = w[0]["move_time_s"], o[0]["move_time_s"]
            summary[f"r={r}"][m] = {**med, "cold_ratio": med_o["cold_s"] / med["cold_s"],
                                    "warm_ratio": med_o["warm_s"] / med["warm_s"], "move_time_s": t_w,
                                    "no_longer_than_opti": t_w <= t_o}
            rows.append([f"r={r}", m, f"{med['cold_s'] * 1e3:.0f}", f"{med_o['cold_s'] * 1e3:.0f}",
                         f"{med_o['cold_s'] / med['cold_s']:.2f}x", f"{med['warm_s'] * 1e3:.0f}",
                         f"{med_o['warm_s'] * 1e3:.0f}", f"{med['nearby_s'] * 1e3:.0f}", f"{t_w * 1e3:.6f}",
                         f"{t_o * 1e3:.6f}", f"{w[0]['residual_m_s2']:.3g} / {o[0]['residual_m_s2']:.3g}",
                         " + ".join(w[0]["stages"])])
    md = ["# Nonlinear move speed: wb_ocp vs a mapped-SX Opti peer (issue 11)", "",
          f"Descent to first bond on the nonlinear plant ({START_DEG} -> {END_DEG} deg). {args.rounds} interleaved "
          "rounds of fresh processes, medians; cold = build + first solve (import excluded); ratio = Opti / wb_ocp; "
          f"target >= {TARGET_SPEEDUP:g}x cold with a move no longer than the peer's. Residual: scipy DOP853 "
          "re-simulation on the nominal plant (m/s^2).", "",
          markdown_table(["robust", "method", "cold ms", "Opti cold ms", "cold ratio", "warm ms", "Opti warm ms",
                          "nearby ms", "T ms", "Opti T ms", "residual wb/Opti", "wb_ocp stages"], rows),
          *(["", "First run of `wb_ocp_compiled` with an empty disk cache (compiles the RK4 step): " + ", ".join(
              f"{k} {v:.2f} s" for k, v in first_compile.items()) + "."] if first_compile else []),
          "", f"Load average at the end (1, 5, 15 min, 2 cores): {environment().get('load_average_1_5_15')}: "
          "absolute times scale with it, the interleaved ratios much less.",
          "", "`" + " ".join(["python", "benchmarks/bench_nonlinear_speed.py", *sys.argv[1:]]) + "`", ""]
    import shutil

    shutil.rmtree(compile_dir, ignore_errors=True)
    write_results(args.name, {"environment": environment(), "summary": summary, "runs": runs,
                              "command": " ".join(sys.argv)}, "\n".join(md))
    print("\n".join(md))


if __name__ == "__main__":
    main()
