"""Nonlinear-plant benchmark (issue 3): wb_ocp's bang-bang on the slider-crank versus a plain Opti
transcription, and the thesis's open-loop finding.

For every move of the bond cycle of SPEC 4.2 (``problems/nonlinear/*.toml``: 30.3 -> 0, 0 -> 16.5,
16.5 -> 0, 0 -> 6.6, 6.6 -> 30.3 degrees) and robust order 0 and 1, in one process:

* **wb_ocp** -- ``wb_ocp.solve(NonlinearWireBonder(), move, "bang-bang", robust=r)`` with the problem
  files' transcription (100-interval grid stage, then switching-time refinement with 12 shooting
  nodes x 4 RK4 substeps per arc, mapped CasADi Functions). Solved ``--repeats`` times: the first
  solve builds the NLPs (cold, the solver cache is cleared before each case), later ones reuse the
  cached solvers (warm; each still starts from the rigid-body guess).
* **Opti** -- a plain CasADi Opti transcription written here: N = 200 intervals, RK4 with two
  substeps per interval, the equation of motion written by hand (eq. 4.25 with J1 of eq. 4.15, the
  slider-crank derivatives by hand, not by the Lagrange helper), free t_f, piecewise-constant u,
  rest-to-rest (robust copies included), IPOPT with its default options. Guess: t_f = 1.1 x the
  rigid-body bound (wb_ocp's own stage-1 guess), states interpolated linearly between the
  boundary states, u = 0. The first solve includes building the problem; later ones re-solve it.

Every command is re-simulated with ``wb_ocp.analysis.evaluate`` (scipy DOP853) on the nominal
nonlinear plant. Then the multi-scenario robust design (``descent_first_bond_robust.toml``,
omega x 0.95, 1, 1.05) is solved and evaluated at each scenario.

The open-loop finding (thesis ch. 7): for each move, the robust (r = 1) bang-bang designed by the
thesis's method -- on the linear model with the Table 7.3 inertia factor of that move -- and the
one designed on the nonlinear plant are both evaluated on the nonlinear plant: residual vibration,
end error and settling time.

Run ``python benchmarks/bench_nonlinear.py`` (writes ``benchmarks/results/nonlinear.json`` and
``nonlinear.md``). Opti is the slow part (2-7 min per nominal case on a loaded 2-core box; on the
robust r = 1 cases it did not converge in 24 min), so the committed results come from split runs:
``--moves ... --robust-orders ... --opti-repeats 1 [--opti-max-wall S] --checkpoint F --cases-only``
in parallel, then ``--merge F1 F2 ...`` (the invocations are recorded in the results).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import clean_json, environment, markdown_table, opti_rk4_continuity, timing_summary, write_results  # noqa: E402

from wb_ocp.analysis import evaluate  # noqa: E402
from wb_ocp.baselines.rigid_body import time_from_amplitude  # noqa: E402
from wb_ocp.command import Command  # noqa: E402
from wb_ocp.design import solve, solve_problem  # noqa: E402
from wb_ocp.io import load_problem, write_atomic  # noqa: E402
from wb_ocp.ocp.cache import CACHE  # noqa: E402
from wb_ocp.plants import LinearWireBonder, NonlinearWireBonder  # noqa: E402

PROBLEMS = Path(__file__).resolve().parents[1] / "problems" / "nonlinear"
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
#: Thesis Table 7.3 inertia factors of the linear design model, per move (SPEC 3.1).
THESIS_INERTIA_FACTOR = {"descent_first_bond": 1.08, "ascent_loop": 1.15, "descent_second_bond": 1.15,
                         "ascent_clamp": 1.6, "rise_reset": 1.5}
ROBUST_ORDERS = (0, 1)
#: Opti grid and RK4 substeps (issue 3).
N_INTERVALS = 200
OPTI_RK_STEPS = 2
#: t_f guess and box for Opti, relative to the rigid-body bound (= wb_ocp's stage-1 guess and box).
T_GUESS_STRETCH = 1.1
T_MIN_FACTOR, T_MAX_FACTOR = 0.5, 20.0
#: The issue's target: wb_ocp at least this many times faster than Opti, at an equal or shorter move.
TARGET_SPEEDUP = 3.0
#: Optional cap on the Opti baseline's IPOPT wall time (``--opti-max-wall``).
OPTI_MAX_WALL_S: float | None = None
STAGE_KEYS = ("stage", "iterations", "solve_time_s", "return_status")


# ---------------------------------------------------------------------------------------------
# the hand-written equation of motion of the Opti baseline


def hand_written_ode(plant: NonlinearWireBonder, robust: int):
    """``f(x, u)`` of the slider-crank with its series mode and ``robust`` copies, written out by hand.

    J1(th) thdd + 1/2 J1'(th) thd^2 + b thd - mP g x_P'(th) = u (eq. 4.25, U = -mP g x_P), with
    x_P = r1 cos th + r2 cos phi, sin phi = (r1 sin th + l)/r2 (eq. 4.4, 4.5),
    x_P' = -r1 sin(th + phi)/cos phi, J1 = J + mP x_P'^2 (eq. 4.15), J1' = 2 mP x_P' x_P''.
    """
    p = plant.params
    J, mP, b, g = plant.J_eff, plant.mP_eff, plant.b_eff, p.g
    r1, r2, l = p.r1, p.r2, p.l
    w, z = plant.omega_eff, plant.zeta_eff

    def f(x: Any, u: Any) -> Any:
        th, thd = x[0], x[1]
        phi = ca.asin((r1 * ca.sin(th) + l) / r2)
        dphi = r1 * ca.cos(th) / (r2 * ca.cos(phi))
        xP = r1 * ca.cos(th) + r2 * ca.cos(phi)
        dxP = -r1 * ca.sin(th + phi) / ca.cos(phi)
        ddxP = -r1 * (ca.cos(th + phi) * (1 + dphi) * ca.cos(phi) + ca.sin(th + phi) * ca.sin(phi) * dphi) \
            / ca.cos(phi) ** 2
        J1 = J + mP * dxP**2
        dJ1 = 2 * mP * dxP * ddxP
        thdd = (u - 0.5 * dJ1 * thd**2 - b * thd + mP * g * dxP) / J1
        rates = [thd, thdd, x[3], w**2 * (xP - x[2]) - 2 * z * w * x[3]]
        drive = x[2]
        for i in range(robust):
            j = 4 + 2 * i
            rates += [x[j + 1], w**2 * (drive - x[j]) - 2 * z * w * x[j + 1]]
            drive = x[j]
        return ca.vertcat(*rates)

    return f


def check_hand_written(plant: NonlinearWireBonder, robust: int, samples: int = 20) -> float:
    """Largest relative difference between the hand-written ODE and the Lagrange-derived one."""
    design = plant.robustified(robust)
    f = hand_written_ode(plant, robust)
    rng = np.random.default_rng(3)
    worst = 0.0
    for _ in range(samples):
        x = design.rest_state(rng.uniform(-0.4, 1.5))
        x = x + rng.normal(size=x.size) * np.r_[0.0, 300.0, 1e-4, 0.3, [1e-4, 0.3] * robust]
        u = rng.uniform(-1.7, 1.7)
        a = np.array(f(ca.DM(x), u)).ravel()
        e = np.array(design.ode(x, u)).ravel()
        worst = max(worst, float(np.max(np.abs(a - e) / np.maximum(np.abs(e), 1.0))))
    return worst


# ---------------------------------------------------------------------------------------------
# methods


def rigid_time_s(plant: NonlinearWireBonder, move: Any) -> float:
    rb = plant.rigid_body()
    return time_from_amplitude(move.amplitude, move.torque_limit, rb.inertia, rb.damping).move_time_s


def verify(command: Any, plant: NonlinearWireBonder, move: Any) -> dict[str, Any]:
    """Evaluate on the nominal nonlinear plant with scipy DOP853 (not the OCP's integrator)."""
    rep, _ = evaluate(command, plant, target=move.end, limit=move.vibration_limit, start=move.start)
    return rep.to_dict()


def run_wb_ocp(prob: Any, robust: int, repeats: int) -> dict[str, Any]:
    CACHE.clear()
    runs, sol = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve(prob.plant, prob.move, "bang-bang", robust=robust, transcription=prob.transcription)
        wall = time.perf_counter() - t0
        st = sol.stats
        runs.append({"wall_s": wall, "iterations": st["iterations"], "nlp_time_s": st["nlp_time_s"],
                     "build_time_s": st["build_time_s"], "status": sol.status,
                     "stages": [{k: s[k] for k in STAGE_KEYS} for s in st["stages"]]})
    return {"status": sol.status, "move_time_s": sol.move_time_s, "switch_times_s": sol.switch_times_s,
            "iterations": sol.iterations, "timing": timing_summary([r["wall_s"] for r in runs]), "runs": runs,
            "command": sol.command, "solution": sol}


def build_opti(plant: NonlinearWireBonder, move: Any, robust: int) -> tuple[ca.Opti, Any, Any]:
    """Plain Opti transcription: N intervals, RK4 two substeps each, free t_f, zoh u, default IPOPT."""
    design = plant.robustified(robust)
    f = hand_written_ode(plant, robust)
    x0, xf = design.rest_state(move.start), design.rest_state(move.end)
    Tm = move.torque_limit
    t_rig = rigid_time_s(plant, move)
    N = N_INTERVALS
    lo, hi = plant.position_range()
    opti = ca.Opti()
    T = opti.variable()
    X = opti.variable(design.nx, N + 1)
    U = opti.variable(1, N)
    opti_rk4_continuity(opti, f, X, U, T, N, OPTI_RK_STEPS)
    opti.subject_to(opti.bounded(-Tm, U, Tm))
    opti.subject_to(opti.bounded(lo, X[0, :], hi))
    opti.subject_to(X[:, 0] == x0)
    opti.subject_to(X[:, N] == xf)
    opti.subject_to(opti.bounded(T_MIN_FACTOR * t_rig, T, T_MAX_FACTOR * t_rig))
    opti.minimize(T)
    opti.set_initial(T, T_GUESS_STRETCH * t_rig)
    opti.set_initial(X, np.linspace(x0, xf, N + 1).T)
    ipopt = {"print_level": 0, "sb": "yes"}
    if OPTI_MAX_WALL_S is not None:  # a harness limit, recorded in the results; IPOPT otherwise default
        ipopt["max_wall_time"] = OPTI_MAX_WALL_S
    opti.solver("ipopt", {"print_time": 0}, ipopt)
    return opti, T, U


def run_opti(plant: NonlinearWireBonder, move: Any, robust: int, repeats: int) -> dict[str, Any]:
    times, runs, sol = [], [], None
    opti = T = U = None
    for i in range(repeats):
        t0 = time.perf_counter()
        if i == 0:
            opti, T, U = build_opti(plant, move, robust)
        try:
            sol = opti.solve()
            st = sol.stats()
        except RuntimeError as exc:  # IPOPT did not converge: record it, keep the benchmark going
            sol = None
            st = dict(opti.stats())
            st["return_status"] = f"{st.get('return_status', 'failed')}: {str(exc).splitlines()[-1][:80]}"
        times.append(time.perf_counter() - t0)
        runs.append({"iterations": int(st.get("iter_count", -1)), "return_status": str(st.get("return_status")),
                     "success": bool(st.get("success", False))})
    out: dict[str, Any] = {"timing": timing_summary(times), "runs": runs, "iterations": runs[0]["iterations"],
                           "status": runs[-1]["return_status"], "move_time_s": None}
    if sol is not None:
        t_f = float(sol.value(T))
        u = np.atleast_1d(sol.value(U)).ravel()
        out["move_time_s"] = t_f
        out["command"] = Command(np.linspace(0.0, t_f, N_INTERVALS + 1), u, "zoh", plant.hold_input(move.end),
                                 plant.hold_input(move.start), label=f"Opti N={N_INTERVALS} RK4x{OPTI_RK_STEPS}")
    return out


# ---------------------------------------------------------------------------------------------
# open-loop finding and robust scenarios


def open_loop_finding(prob: Any, nonlinear_sol: Any) -> dict[str, Any]:
    """Linear-designed robust bang-bang (thesis method) vs the nonlinear-designed one, on the nonlinear plant."""
    name = prob.move.name
    linear = LinearWireBonder(inertia_factor=THESIS_INERTIA_FACTOR[name])
    lin_sol = solve(linear, prob.move, "bang-bang", robust=1)
    plant = prob.plant
    return {
        "inertia_factor": THESIS_INERTIA_FACTOR[name],
        "linear_design": {"move_time_s": lin_sol.move_time_s, **verify(lin_sol, plant, prob.move)},
        "nonlinear_design": {"move_time_s": nonlinear_sol.move_time_s, **verify(nonlinear_sol, plant, prob.move)},
    }


def robust_scenarios(repeats: int) -> dict[str, Any]:
    prob = load_problem(PROBLEMS / "descent_first_bond_robust.toml")
    CACHE.clear()
    times, sol = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        sol = solve_problem(prob)
        times.append(time.perf_counter() - t0)
    evals = {}
    for w in (0.95, 0.975, 1.0, 1.025, 1.05):
        evals[f"{w:g}"] = verify(sol, prob.plant.scaled(omega_scale=w), prob.move)
    nominal_r1 = solve(prob.plant, prob.move.replace(name="descent_first_bond"), robust=1,
                       transcription=prob.transcription)
    return {
        "scenarios": [dict(s) for s in prob.scenarios], "vibration_budget_m_s2": sol.move.vibration_budget,
        "move_time_s": sol.move_time_s, "iterations": sol.iterations, "status": sol.status,
        "timing": timing_summary(times), "evaluation_by_omega_scale": evals,
        "robust_r1_for_comparison": {
            "move_time_s": nominal_r1.move_time_s,
            "evaluation_by_omega_scale": {f"{w:g}": verify(nominal_r1, prob.plant.scaled(omega_scale=w), prob.move)
                                          for w in (0.95, 1.0, 1.05)},
        },
    }


# ---------------------------------------------------------------------------------------------
# output


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.4f}"


def _s(v: float | None) -> str:
    return "-" if v is None else f"{v:.2f}"


def _ratio(a: float | None, b: float | None) -> float | None:
    return None if a is None or b is None or b <= 0 else a / b


def markdown(data: dict[str, Any]) -> str:
    rows = []
    for r in data["cases"]:
        w, o = r["wb_ocp"], r["opti"]
        rows.append([
            r["move"], r["robust"], _ms(w["move_time_s"]),
            _ms(o["move_time_s"]) if o["move_time_s"] is not None else f"failed ({o['status'].split(':')[0]})",
            _s(w["timing"]["first_s"]), _s(o["timing"]["first_s"]),
            _s(w["timing"]["warm_median_s"]), _s(o["timing"]["warm_median_s"]),
            w["iterations"], o["iterations"],
            f"{r['speedup_cold']:.1f}" if r["speedup_cold"] else "-",
            f"{r['speedup_warm']:.1f}" if r["speedup_warm"] else "-",
            f"{w['verify']['residual_vibration_m_s2']:.3g}",
            f"{o['verify']['residual_vibration_m_s2']:.3g}" if o.get("verify") else "-",
        ])
    head = ["move", "r", "wb_ocp t_f ms", "Opti t_f ms", "wb_ocp cold s", "Opti cold s", "wb_ocp warm s",
            "Opti warm s", "wb_ocp it", "Opti it", "speedup cold", "speedup warm", "wb_ocp residual m/s^2",
            "Opti residual m/s^2"]
    s = data["summary"]
    cold = [c for c in data["cases"] if c["speedup_cold"]]
    md = ["# Nonlinear plant: wb_ocp bang-bang vs a plain CasADi Opti transcription\n",
          f"Run {data['environment']['date_utc']}, {data['environment']['cpu_count']} CPUs, load "
          f"{data['environment'].get('load_average_1_5_15')} (other jobs were running: absolute times are "
          f"inflated), CasADi {data['environment']['casadi']}; "
          + "; ".join(f"`{c}`" for c in data["invocations"]) + ".\n",
          "Cold = first solve including building the NLP (wb_ocp: solver cache cleared before each case); warm = "
          "median of the later solves (wb_ocp: cached solvers; Opti: re-solving the built problem). Residuals: "
          "scipy DOP853 re-simulation on the nominal nonlinear plant (limit 10 m/s^2).\n",
          markdown_table(head, rows),
          f"\nSpeed-up (Opti time / wb_ocp time): cold median {s['speedup_cold_median']:.1f}x (min "
          f"{s['speedup_cold_min']:.1f}x)"
          + (f", warm median {s['speedup_warm_median']:.1f}x (min {s['speedup_warm_min']:.1f}x)"
             if math.isfinite(s["speedup_warm_median"]) else " (Opti solved once per case: no warm timing)")
          + "; wb_ocp's move is never longer than Opti's: "
          f"{s['never_longer']}. Target >= {TARGET_SPEEDUP:g}x with no longer move: "
          f"{'met' if s['target_met'] else 'NOT met'} (over the {len(cold)} cases where Opti converged; "
          f"Opti failed on {s['opti_failures']}"
          + (", its IPOPT capped in wall time by `--opti-max-wall` in the runs above"
             if any("--opti-max-wall" in c for c in data["invocations"]) else "") + ").\n",
          f"\nHand-written Opti ODE vs the Lagrange-derived plant: max relative difference "
          f"{data['hand_written_check']:.1e} at random states.\n"]
    rb = data["robust_scenarios"]
    md.append("\n## Multi-scenario robust design (descent to first bond, omega x 0.95, 1, 1.05)\n")
    md.append(f"One command shared by the three plants, each ending within the budget "
              f"{rb['vibration_budget_m_s2']:g} m/s^2: move {_ms(rb['move_time_s'])} ms, {rb['iterations']} "
              f"iterations, cold {_s(rb['timing']['first_s'])} s. Residual on the nonlinear plant by omega scale "
              "(scenario values and in between), against the r = 1 robust bang-bang "
              f"({_ms(rb['robust_r1_for_comparison']['move_time_s'])} ms):\n\n")
    rows = []
    for k, v in rb["evaluation_by_omega_scale"].items():
        r1 = rb["robust_r1_for_comparison"]["evaluation_by_omega_scale"].get(k)
        rows.append([k, f"{v['residual_vibration_m_s2']:.3g}",
                     f"{r1['residual_vibration_m_s2']:.3g}" if r1 else "-"])
    md.append(markdown_table(["omega scale", "scenario design residual m/s^2", "r = 1 design residual m/s^2"], rows))
    md.append("\n## Open-loop finding: linear-designed vs nonlinear-designed robust bang-bang on the nonlinear plant\n")
    md.append("Thesis method: robust (r = 1) bang-bang on the linear model with the move's Table 7.3 inertia factor; "
              "nonlinear design: robust (r = 1) bang-bang on the slider-crank. Both simulated open loop on the "
              "nominal nonlinear plant (DOP853). The linear design holds 0 torque after the move (its model has no "
              "gravity); end error = crank angle at the end of the move minus the target.\n\n")
    rows = []
    for r in data["open_loop"]:
        lin, nl = r["linear_design"], r["nonlinear_design"]
        rows.append([r["move"], r["inertia_factor"], _ms(lin["move_time_s"]), f"{lin['residual_vibration_m_s2']:.3g}",
                     f"{lin['end_position_error']:.2e}", _ms(lin["settling_time_s"]), _ms(nl["move_time_s"]),
                     f"{nl['residual_vibration_m_s2']:.3g}", f"{nl['end_position_error']:.2e}",
                     _ms(nl["settling_time_s"])])
    md.append(markdown_table(["move", "J factor", "linear t_f ms", "linear residual m/s^2", "linear end error rad",
                              "linear settling ms", "nonlinear t_f ms", "nonlinear residual m/s^2",
                              "nonlinear end error rad", "nonlinear settling ms"], rows))
    return "".join(md)


def main(argv: list[str] | None = None) -> int:
    global N_INTERVALS, OPTI_MAX_WALL_S
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3, help="solves per method and case (first is cold)")
    ap.add_argument("--opti-repeats", type=int, help="solves of the Opti baseline per case (default --repeats)")
    ap.add_argument("--opti-max-wall", type=float, help="cap on IPOPT's wall time for Opti, s (default: none)")
    ap.add_argument("--robust-orders", nargs="*", type=int, default=list(ROBUST_ORDERS), choices=ROBUST_ORDERS)
    ap.add_argument("--moves", nargs="*", default=list(MOVES), choices=MOVES)
    ap.add_argument("--opti-intervals", type=int, default=N_INTERVALS, help="Opti grid (the issue's is 200)")
    ap.add_argument("--checkpoint", help="write the cases so far to this JSON file after every case")
    ap.add_argument("--cases-only", action="store_true", help="stop after the cases (with --checkpoint)")
    ap.add_argument("--merge", nargs="+", metavar="CHECKPOINT",
                    help="skip the cases: merge checkpoints of --cases-only runs, then the robust design")
    args = ap.parse_args(argv)
    N_INTERVALS = args.opti_intervals
    OPTI_MAX_WALL_S = args.opti_max_wall
    cases, open_loop = [], []
    invocations = ["python benchmarks/bench_nonlinear.py " + " ".join(sys.argv[1:] if argv is None else argv)]
    check = max(check_hand_written(NonlinearWireBonder(), r) for r in ROBUST_ORDERS)
    if args.merge:
        for f in args.merge:
            with open(f, encoding="utf-8") as fh:
                d = json.load(fh)
            cases += d["cases"]
            open_loop += d["open_loop"]
            invocations = d.get("invocations", []) + invocations
        cases = list({(c["move"], c["robust"]): c for c in reversed(cases)}.values())  # first run of a case wins
        open_loop = list({c["move"]: c for c in reversed(open_loop)}.values())
        cases.sort(key=lambda c: (MOVES.index(c["move"]), c["robust"]))
        for c in cases:  # a speed-up means something only against a converged Opti solve
            if c["not_longer"] is None:
                c["speedup_cold"] = c["speedup_warm"] = None
        open_loop.sort(key=lambda c: MOVES.index(c["move"]))
        args.moves = []
    for name in args.moves:
        prob = load_problem(PROBLEMS / f"{name}.toml")
        for r in args.robust_orders:
            print(f"{name} r={r} ...", file=sys.stderr, flush=True)
            w = run_wb_ocp(prob, r, args.repeats)
            o = run_opti(prob.plant, prob.move, r, args.opti_repeats or args.repeats)
            w["verify"] = verify(w["command"], prob.plant, prob.move)
            if "command" in o:
                o["verify"] = verify(o["command"], prob.plant, prob.move)
            if r == 1:
                open_loop.append({"move": name, **open_loop_finding(prob, w["solution"])})
            wt, ot = w["timing"], o["timing"]
            row = {"move": name, "robust": r, "wb_ocp": w, "opti": o,
                   "speedup_cold": _ratio(ot["first_s"], wt["first_s"]),
                   "speedup_warm": _ratio(ot["warm_median_s"], wt["warm_median_s"]),
                   "not_longer": None if o["move_time_s"] is None
                   else bool(w["move_time_s"] <= o["move_time_s"] * (1 + 1e-6))}
            cases.append(row)
            if args.checkpoint:
                strip = [{**c, "wb_ocp": {k: v for k, v in c["wb_ocp"].items() if k not in ("command", "solution")},
                          "opti": {k: v for k, v in c["opti"].items() if k != "command"}} for c in cases]
                write_atomic(args.checkpoint, json.dumps(clean_json({"cases": strip, "open_loop": open_loop,
                                                                          "invocations": invocations})))
    if args.cases_only:
        return 0
    print("robust scenarios ...", file=sys.stderr, flush=True)
    rb = robust_scenarios(args.repeats)
    cold = [c["speedup_cold"] for c in cases if c["speedup_cold"]]
    warm = [c["speedup_warm"] for c in cases if c["speedup_warm"]]
    summary = {
        "speedup_cold_median": float(np.median(cold)), "speedup_cold_min": float(min(cold)),
        "speedup_warm_median": float(np.median(warm)) if warm else math.nan,
        "speedup_warm_min": float(min(warm)) if warm else math.nan,
        "never_longer": all(c["not_longer"] for c in cases if c["not_longer"] is not None),
        "opti_failures": sum(c["not_longer"] is None for c in cases),
    }
    summary["target_met"] = bool(summary["never_longer"] and summary["speedup_cold_min"] >= TARGET_SPEEDUP)
    for c in cases:
        for k in ("command", "solution"):
            c["wb_ocp"].pop(k, None)
            c["opti"].pop(k, None)
    data = {"environment": environment(), "repeats": args.repeats, "invocations": invocations,
            "opti_intervals": N_INTERVALS, "opti_max_wall_s": OPTI_MAX_WALL_S,
            "opti_rk_substeps": OPTI_RK_STEPS, "hand_written_check": check,
            "cases": cases, "summary": summary, "robust_scenarios": rb, "open_loop": open_loop}
    j, m = write_results("nonlinear", clean_json(data), markdown(data))
    print(f"wrote {j} and {m}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
