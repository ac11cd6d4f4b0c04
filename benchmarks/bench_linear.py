"""Speed benchmark on the linear model (issue 11 item 1): wb_ocp's bang-bang against the strongest
formulations a competent CasADi/SciPy user writes, in one interleaved run.

For every thesis move (``problems/thesis/*.toml``: linear plant, Table 7.3 inertia factors) and
robust order 0 and 1 (the design plant ``plant.robustified(r)``):

* **wb_ocp** -- ``wb_ocp.solve(plant, move, "bang-bang", robust=r)`` (exact switch times).
* **condensed SX nlpsol** -- written here, no wb_ocp code: w = [T, u_1..u_N] (N = 200), the states
  eliminated by the exact zero-order-hold recursion x_{k+1} = Phi(T/N) x_k + Gamma(T/N) u_k, with
  Phi, Gamma from the matrix exponential of [[A, B], [0, 0]] written in SX (Taylor order 13 with
  scaling and squaring, exact to rounding for T in the box), states scaled by their size along the
  rigid-body guess, u by Tm, T by the rigid-body time; guess T = 1.1 x rigid-body time, u = the
  rigid-body bang-bang; IPOPT (mumps), tol 1e-10 and the adaptive barrier (wb_ocp's own settings).
* **HiGHS LP + Brent** -- for a fixed T the smallest peak |u| that lands exactly at rest is a linear
  program (``scipy.optimize.linprog(method="highs")``) over the same exact ZOH grid; the minimum
  time is the root of peak(T) = Tm, found by ``scipy.optimize.brentq`` (xtol 1e-13 T).
* **rockit** (``rockit-meco``, the ``bench`` extra) -- ``MultipleShooting(N=200, M=1, intg="rk",
  expand=True)``, ``FreeTime``, IPOPT ``expand=True``, the same scaling, guess and tolerances.
* **least squares** (labelled extra: the thesis baseline ``wb_ocp.baselines.pao_lsq``, Ts = 0.1 ms;
  its move time is quantised to a sample, so it is not a peer at equal accuracy).

Each (case, method) runs in a fresh process per round (``_common.interleaved``): cold = build +
first solve (imports and library loading excluded), warm = median of ``--warm`` re-solves of the
built problem from the same guess. Every command is re-simulated with ``wb_ocp.analysis.evaluate``
(scipy DOP853) on the nominal 4-state plant (residual vibration, end error, peak torque) and on
the robust design plant (end error of the fictitious copies). One cold and one warm wb_ocp solve
are profiled with cProfile.

Run ``python benchmarks/bench_linear.py`` (all moves, 5 rounds) or ``--quick`` (descent to first
bond, 3 rounds); ``--render-only`` rewrites ``linear.md`` from ``linear.json``. The wb_ocp under
test is whatever ``import wb_ocp`` gives: ``PYTHONPATH=/path/to/checkout python benchmarks/...``.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import (  # noqa: E402
    RESULTS,
    Outcome,
    claim_markdown,
    environment,
    fmt_ratio,
    fmt_s,
    interleaved,
    last_logged,
    markdown_table,
    profile_markdown,
    profile_top,
    ratio,
    runs_from_log,
    stage_markdown,
    summarise_runs,
    time_cold_warm,
    worker_entry,
    write_results,
)

PROBLEMS = Path(__file__).resolve().parents[1] / "problems" / "thesis"
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
ROBUST_ORDERS = (0, 1)
N_INTERVALS = 200
#: The peers' IPOPT settings = wb_ocp's (SolverOptions: tol 1e-10, adaptive barrier).
IPOPT_TOL = 1e-10
IPOPT_OPTS = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": IPOPT_TOL,
              "ipopt.mu_strategy": "adaptive"}
#: Guess and box of T for the peers, relative to the rigid-body time (a true lower bound: the motor
#: does not feel the tip in this model).
T_GUESS, T_LO, T_HI = 1.1, 0.9, 3.0
LSQ_SAMPLE_TIME_S = 1e-4
METHODS = ("wb_ocp", "nlpsol", "lp", "rockit", "lsq")
LABELS = {"wb_ocp": "wb_ocp bang-bang", "nlpsol": "condensed SX nlpsol (exact ZOH)",
          "lp": "HiGHS min-peak LP + Brent", "rockit": "rockit MS expand=True",
          "lsq": "extra: least squares Ts=0.1 ms (thesis)"}
PEERS = ("nlpsol", "lp", "rockit")
TARGET = 5.0


# ---------------------------------------------------------------------------------------------
# the case and its numbers (plant matrices, boundary states, rigid-body time)


class Case:
    """One thesis move at one robust order; only plant matrices and states are taken from wb_ocp."""

    def __init__(self, move: str, robust: int) -> None:
        from wb_ocp.baselines.rigid_body import time_from_amplitude
        from wb_ocp.io import load_problem

        prob = load_problem(PROBLEMS / f"{move}.toml")
        self.name, self.robust, self.plant, self.move = move, robust, prob.plant, prob.move
        self.design = prob.plant.robustified(robust)
        rb = prob.plant.rigid_body()
        self.t_rig = time_from_amplitude(prob.move.amplitude, prob.move.torque_limit, rb.inertia,
                                         rb.damping).move_time_s
        self.Tm = prob.move.torque_limit
        self.x0 = np.asarray(self.design.rest_state(prob.move.start), float)
        self.xf = np.asarray(self.design.rest_state(prob.move.end), float)
        self.sign = float(np.sign(prob.move.end - prob.move.start))


def zoh(A: np.ndarray, B: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Exact ZOH ``(Phi, Gamma)`` over ``h`` by scipy's matrix exponential (the peers' own)."""
    from scipy.linalg import expm

    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = A, B.ravel()
    E = expm(M * h)
    return E[:n, :n], E[:n, n]


def rigid_guess(case: Case, N: int) -> np.ndarray:
    """u / Tm of the rigid-body bang-bang on the grid: +sign for the first half, -sign after."""
    return np.where(np.arange(N) < N / 2, case.sign, -case.sign)


def scaled_model(case: Case, N: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(Az, Bz, S)``: x = S z, u = Tm v; S = the largest |x_i| along the rigid-body guess."""
    A, B = case.design.A, np.asarray(case.design.B, float).ravel()
    P, G = zoh(A, B, T_GUESS * case.t_rig / N)
    x, peak = case.x0.copy(), np.abs(case.x0)
    for v in rigid_guess(case, N):
        x = P @ x + G * case.Tm * v
        peak = np.maximum(peak, np.abs(x))
    S = np.maximum(peak, 1e-6 * peak.max())
    return A * S[None, :] / S[:, None], B * case.Tm / S, S


# ---------------------------------------------------------------------------------------------
# methods: each make_X(case, N) builds and returns a solver () -> Outcome


def grid_command(T: float, u: np.ndarray, label: str) -> Any:
    from wb_ocp.command import Command

    return Command(np.linspace(0.0, T, len(u) + 1), np.asarray(u, float), "zoh", 0.0, 0.0, label=label)


def make_wb_ocp(case: Case, N: int, transcription: Any = None) -> Callable[[], Outcome]:
    from wb_ocp.design import solve

    def run() -> Outcome:
        sol = solve(case.plant, case.move, "bang-bang", robust=case.robust, transcription=transcription)
        st = sol.stats
        return Outcome(sol.move_time_s, sol.command, sol.iterations, sol.status,
                       {"nlp_time_s": st.get("nlp_time_s"), "build_time_s": st.get("build_time_s"),
                        "stages": [{k: s.get(k) for k in ("stage", "iterations", "solve_time_s")}
                                   for s in st.get("stages", [])]})
    return run


def sx_expm(M: np.ndarray, h: Any, h_max: float) -> Any:
    """expm(M h) in SX for symbolic h <= h_max: Taylor order 13 after s squarings, |M h|/2^s <= 1/2."""
    import casadi as ca

    s = max(0, math.ceil(math.log2(max(np.linalg.norm(M * h_max, 1), 1e-300) / 0.5)))
    Mh = ca.SX(ca.DM(M)) * (h / 2**s)
    E = term = ca.SX.eye(M.shape[0])
    for k in range(1, 14):
        term = ca.mtimes(term, Mh) / k
        E = E + term
    for _ in range(s):
        E = ca.mtimes(E, E)
    return E


def make_nlpsol(case: Case, N: int) -> Callable[[], Outcome]:
    """Condensed SX nlpsol: w = [T/t_rig, u/Tm], exact ZOH recursion, IPOPT."""
    import casadi as ca

    Az, Bz, S = scaled_model(case, N)
    n = Az.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n], M[:n, n] = Az, Bz
    tau, v = ca.SX.sym("tau"), ca.SX.sym("v", N)
    E = sx_expm(M, tau * case.t_rig / N, T_HI * case.t_rig / N)
    Phi, G = E[:n, :n], E[:n, n]
    z = ca.SX(ca.DM(case.x0 / S))
    for k in range(N):
        z = ca.mtimes(Phi, z) + G * v[k]
    solver = ca.nlpsol("condensed", "ipopt", {"x": ca.vertcat(tau, v), "f": tau, "g": z - case.xf / S}, IPOPT_OPTS)
    w0 = np.r_[T_GUESS, rigid_guess(case, N)]
    lbx, ubx = np.r_[T_LO, -np.ones(N)], np.r_[T_HI, np.ones(N)]

    def run() -> Outcome:
        sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        st = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        T = float(w[0]) * case.t_rig
        return Outcome(T, grid_command(T, w[1:] * case.Tm, "condensed nlpsol"), int(st["iter_count"]),
                       str(st["return_status"]))
    return run


def make_lp(case: Case, N: int) -> Callable[[], Outcome]:
    """Min-peak LP on the exact ZOH grid (HiGHS) + Brent root of peak(T) = 1 (scaled)."""
    import scipy.sparse as sp
    from scipy.optimize import brentq, linprog

    Az, Bz, S = scaled_model(case, N)
    z0, zf = case.x0 / S, case.xf / S
    n = Az.shape[0]
    one = np.ones((N, 1))
    A_ub = sp.vstack([sp.hstack([sp.eye(N), -one]), sp.hstack([-sp.eye(N), -one])]).tocsc()
    b_ub = np.zeros(2 * N)
    c = np.r_[np.zeros(N), 1.0]
    bounds = [(None, None)] * N + [(0, None)]

    def peak(T: float) -> tuple[float, np.ndarray, int]:
        P, G = zoh(Az, Bz, T / N)
        C = np.empty((n, N))
        col = G
        for k in range(N - 1, -1, -1):
            C[:, k] = col
            col = P @ col
        rhs = zf - np.linalg.matrix_power(P, N) @ z0
        res = linprog(c, A_ub=A_ub, b_ub=b_ub, A_eq=np.c_[C, np.zeros(n)], b_eq=rhs, bounds=bounds, method="highs")
        return float(res.x[-1]), res.x[:N], int(getattr(res, "nit", 0))

    def run() -> Outcome:
        calls = [0]

        def f(T: float) -> float:
            calls[0] += 1
            return peak(T)[0] - 1.0

        lo, hi = T_LO * case.t_rig, 1.5 * case.t_rig
        while f(hi) > 0 and hi < T_HI * case.t_rig:
            hi *= 1.5
        T = brentq(f, lo, hi, xtol=1e-13 * case.t_rig, rtol=1e-12)
        pk, v, _ = peak(T)
        return Outcome(T, grid_command(T, v * case.Tm, "HiGHS LP + Brent"), calls[0] + 1, "converged",
                       {"lp_solves": calls[0] + 1, "peak_over_Tm": pk})
    return run


def make_rockit(case: Case, N: int) -> Callable[[], Outcome]:
    """rockit MultipleShooting(N, M=1, rk, expand=True), FreeTime, scaled, rigid-body guess."""
    import casadi as ca
    import rockit

    _, _, S = scaled_model(case, N)
    ocp = rockit.Ocp(T=rockit.FreeTime(T_GUESS * case.t_rig))
    x = ocp.state(case.design.nx, scale=ca.DM(S))
    u = ocp.control(scale=case.Tm)
    ocp.set_der(x, ca.mtimes(ca.DM(case.design.A), x) + ca.DM(np.asarray(case.design.B, float).reshape(-1, 1)) * u)
    ocp.subject_to(-case.Tm <= (u <= case.Tm))
    ocp.subject_to(ocp.at_t0(x) == case.x0)
    ocp.subject_to(ocp.at_tf(x) == case.xf)
    ocp.subject_to(T_LO * case.t_rig <= (ocp.T <= T_HI * case.t_rig))
    ocp.add_objective(ocp.T / case.t_rig)
    ocp.set_initial(u, ca.if_else(ocp.t < ocp.T / 2, case.sign * case.Tm, -case.sign * case.Tm))
    ocp.solver("ipopt", {**IPOPT_OPTS, "expand": True})
    ocp.method(rockit.MultipleShooting(N=N, M=1, intg="rk", expand=True))

    def run() -> Outcome:
        sol = ocp.solve()
        T = float(sol.value(ocp.T))
        _, us = sol.sample(u, grid="control")
        st = sol.stats
        return Outcome(T, grid_command(T, np.asarray(us).ravel()[:N], "rockit"), int(st["iter_count"]),
                       str(st["return_status"]))
    return run


def make_lsq(case: Case, N: int) -> Callable[[], Outcome]:
    from wb_ocp.baselines.pao_lsq import solve_lsq

    def run() -> Outcome:
        res = solve_lsq(case.design, case.move.start, case.move.end, case.Tm, LSQ_SAMPLE_TIME_S)
        return Outcome(res.move_time_s, res.command, res.iterations, "optimal", {"samples": res.samples})
    return run


MAKERS = {"wb_ocp": make_wb_ocp, "nlpsol": make_nlpsol, "lp": make_lp, "rockit": make_rockit, "lsq": make_lsq}


def verify(command: Any, case: Case) -> dict[str, Any]:
    """Re-simulate on the nominal plant (DOP853) and on the robust design plant (copies at rest?)."""
    from wb_ocp.analysis import evaluate

    rep, _ = evaluate(command, case.plant, target=case.move.end, limit=case.move.vibration_limit,
                      start=case.move.start)
    d = {k: v for k, v in rep.to_dict().items() if isinstance(v, (int, float))}
    if case.robust:
        _, traj = evaluate(command, case.design, target=case.move.end, limit=case.move.vibration_limit,
                           start=case.move.start, after_s=0.0)
        err = (traj.at_end() - case.xf) / np.maximum(np.abs(case.xf), 1.0)
        d["robust_copies_end_error"] = float(np.max(np.abs(err[case.plant.nx:])))
    return d


# ---------------------------------------------------------------------------------------------
# worker (one fresh process)


def run_worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One (case, method) cold + warm solves; ``spec`` keys: method, move, robust, warm, verify, N,
    intervals / nodes_per_segment (wb_ocp's transcription, for the scaling study)."""
    case = Case(spec["move"], int(spec["robust"]))
    N = int(spec.get("N", N_INTERVALS))
    method = spec["method"]
    if method == "profile":
        return profile_worker(case)
    kw: dict[str, Any] = {}
    if method == "wb_ocp" and ("intervals" in spec or "nodes_per_segment" in spec):
        from wb_ocp.ocp.transcription import MultipleShooting

        kw["transcription"] = MultipleShooting(**{k: int(spec[k]) for k in ("intervals", "nodes_per_segment")
                                                  if k in spec})
    try:
        out, cold, warm = time_cold_warm(lambda: MAKERS[method](case, N, **kw), int(spec.get("warm", 2)))
    except Exception as exc:  # a failed solve is a result
        return {"status": f"failed: {type(exc).__name__}: {str(exc)[:200]}", "failed": True}
    res = {"cold_s": cold, "warm_s": warm, "move_time_s": out.move_time_s, "iterations": out.iterations,
           "status": out.status, "extra": out.extra}
    if spec.get("verify") and out.command is not None:
        res["verify"] = verify(out.command, case)
    return res


def profile_worker(case: Case) -> dict[str, Any]:
    run = make_wb_ocp(case, N_INTERVALS)
    cold = profile_top(run)
    warm = profile_top(run)
    return {"status": "ok", "case": f"{case.name} r={case.robust}", "cold": cold, "warm": warm}


# ---------------------------------------------------------------------------------------------
# driver and output


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, run_worker):
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="descent_first_bond only, 3 rounds, rockit 1 (a few minutes)")
    ap.add_argument("--rounds", type=int, help="interleaved rounds (default 5, quick 3)")
    ap.add_argument("--warm", type=int, default=3, help="warm re-solves per process")
    ap.add_argument("--moves", nargs="*", choices=MOVES)
    ap.add_argument("--robust", nargs="*", type=int, default=list(ROBUST_ORDERS))
    ap.add_argument("--methods", nargs="*", default=list(METHODS), choices=METHODS)
    ap.add_argument("--rockit-rounds", type=int, default=2, help="rounds for rockit (its build takes ~10 s)")
    ap.add_argument("--name", default="linear")
    ap.add_argument("--from-runlog", action="store_true",
                    help="rebuild the results from the workers' run log (an interrupted run) instead of solving")
    ap.add_argument("--render-only", action="store_true", help="rewrite <name>.md from <name>.json")
    args = ap.parse_args(argv)
    if args.render_only:
        data = json.loads((RESULTS / f"{args.name}.json").read_text())
        print("wrote", *write_results(args.name, data, markdown(data)))
        return 0
    moves = args.moves or (["descent_first_bond"] if args.quick else list(MOVES))
    rounds = args.rounds or (3 if args.quick else 5)
    if args.quick:
        args.rockit_rounds = 1
    t_start = time.perf_counter()
    groups, keys = [], []
    for m in moves:
        for r in args.robust:
            groups.append([{"method": k, "move": m, "robust": r, "warm": args.warm, "label": f"{m} r={r} {k}",
                            **({"rounds": min(rounds, args.rockit_rounds)} if k == "rockit" else {})}
                           for k in args.methods])
            keys.append((m, r))

    def log(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    env = environment()
    runs = runs_from_log(Path(__file__), groups, rounds) if args.from_runlog else interleaved(
        Path(__file__), groups, rounds, log=log)
    cases = []
    for (m, r), g, rr in zip(keys, groups, runs):
        row: dict[str, Any] = {"move": m, "robust": r, "methods": {}}
        for spec, runs_ in zip(g, rr):
            row["methods"][spec["method"]] = {**summarise_runs(runs_), "runs": runs_}
        cases.append(row)
    prof_case = (moves[0], max(args.robust))
    log(f"profiling wb_ocp on {prof_case} ...")
    from _common import spawn_worker

    profile = (last_logged(Path(__file__), "profile") if args.from_runlog
               else spawn_worker(Path(__file__), {"method": "profile", "move": prof_case[0], "robust": prof_case[1],
                                                  "label": "profile"}, 900))
    data = {
        "benchmark": "linear", "environment": env, "load_average_end": environment().get("load_average_1_5_15"),
        "rounds": rounds, "warm": args.warm, "quick": args.quick, "N_intervals": N_INTERVALS,
        "rockit_version": _version("rockit-meco"),
        "rockit_rounds": min(rounds, args.rockit_rounds), "invocation": "python benchmarks/bench_linear.py "
        + " ".join(argv), "cases": cases, "profile": profile, "wall_time_s": time.perf_counter() - t_start,
    }
    data["summary"] = summarise(cases)
    print("wrote", *write_results(args.name, data, markdown(data)))
    return 0


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def best_peer(row: dict[str, Any], key: str) -> tuple[str | None, float | None]:
    """The fastest converged peer (``key`` = cold_median_s / warm_median_s) of a case."""
    best = (None, None)
    for k in PEERS:
        m = row["methods"].get(k)
        if not m or m.get(key) is None or not str(m.get("status", "")).lower().startswith(("solve_succeeded",
                                                                                             "converged")):
            continue
        if best[1] is None or m[key] < best[1]:
            best = (k, m[key])
    return best


def summarise(cases: list[dict[str, Any]]) -> dict[str, Any]:
    out = []
    for row in cases:
        w = row["methods"].get("wb_ocp", {})
        bc, tc = best_peer(row, "cold_median_s")
        bw, tw = best_peer(row, "warm_median_s")
        out.append({"move": row["move"], "robust": row["robust"], "best_cold_peer": bc,
                    "speedup_cold_vs_best": ratio(tc, w.get("cold_median_s")), "best_warm_peer": bw,
                    "speedup_warm_vs_best": ratio(tw, w.get("warm_median_s"))})
    cold = [c["speedup_cold_vs_best"] for c in out if c["speedup_cold_vs_best"]]
    warm = [c["speedup_warm_vs_best"] for c in out if c["speedup_warm_vs_best"]]
    return {"per_case": out, "speedup_cold_min": min(cold) if cold else None,
            "speedup_cold_max": max(cold) if cold else None,
            "speedup_warm_min": min(warm) if warm else None, "speedup_warm_max": max(warm) if warm else None,
            "target": TARGET, "target_met_cold": bool(cold) and min(cold) >= TARGET}


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.4f}"


def _g(v: Any) -> str:
    return "-" if v is None else f"{v:.3g}"


def markdown(data: dict[str, Any]) -> str:
    env = data["environment"]
    md = [
        "# Linear-model speed: wb_ocp vs the strongest peers (issue 11)\n",
        f"Generated by `{data['invocation'].strip()}` on {env['date_utc']} ({env['cpu_count']} CPUs, "
        f"python {env['python']}, casadi {env['casadi']}, scipy {env['scipy']}, rockit {data['rockit_version']}; "
        f"wb_ocp {env['wb_ocp']}); load average {env.get('load_average_1_5_15')} at start, "
        f"{data.get('load_average_end')} at the end; {data['rounds']} interleaved rounds, "
        f"{data['warm']} warm re-solves per process; wall time {data['wall_time_s'] / 60:.0f} min.\n",
        claim_markdown(data["cases"], data["summary"], PEERS),
        "**Read the ratios, not the absolute times.** The machine (2 cores) was shared with six other "
        "engineers' jobs, so absolute times are inflated and noisy; every ratio compares methods measured "
        "in the same interleaved rounds (one fresh process per method and round, methods of a case run "
        "back to back in rotating order), medians over the rounds.\n",
        "*cold* = build + first solve in a fresh process (imports and the loading of the IPOPT/HiGHS "
        "libraries excluded, for every method alike); *warm* = median of re-solves of the built problem "
        "from the same guess (wb_ocp: its cached solvers). Residual = largest |tip acceleration| after the "
        "move when the command is re-simulated independently (scipy DOP853, `wb_ocp.analysis.evaluate`) "
        "on the nominal plant; limit 10 m/s². End error = motor angle at the end of the move minus the "
        "target; copies = largest end error of the robust copies on the design plant (relative).\n",
    ]
    head = ["move", "r", "method", "move time (ms)", "Δ vs wb_ocp (µs)", "cold (s)", "warm (s)", "iterations",
            "status", "residual (m/s²)", "end error (rad)", "peak |u| (N·m)", "copies"]
    rows = []
    for c in data["cases"]:
        w = c["methods"].get("wb_ocp", {})
        for k, m in c["methods"].items():
            v = m.get("verify") or {}
            dt = None if m.get("move_time_s") is None or w.get("move_time_s") is None \
                else (m["move_time_s"] - w["move_time_s"]) * 1e6
            rows.append([c["move"], c["robust"], LABELS[k], _ms(m.get("move_time_s")),
                         "-" if dt is None else f"{dt:+.2f}", fmt_s(m.get("cold_median_s")),
                         fmt_s(m.get("warm_median_s")), m.get("iterations", "-"), str(m.get("status"))[:40],
                         _g(v.get("residual_vibration_m_s2")), _g(v.get("end_position_error")),
                         _g(v.get("peak_torque_Nm")), _g(v.get("robust_copies_end_error"))])
    md += ["## Every method\n", markdown_table(head, rows)]
    rrows = []
    for c in data["cases"]:
        w = c["methods"].get("wb_ocp", {})
        cells = [c["move"], c["robust"]]
        for k in PEERS:
            m = c["methods"].get(k, {})
            cells += [fmt_ratio(ratio(m.get("cold_median_s"), w.get("cold_median_s"))),
                      fmt_ratio(ratio(m.get("warm_median_s"), w.get("warm_median_s")))]
        rrows.append(cells)
    rhead = ["move", "r"] + [f"{LABELS[k].split(' (')[0]} {t}" for k in PEERS for t in ("cold", "warm")]
    s = data["summary"]
    md += ["\n## Speed ratios (peer time / wb_ocp time; > 1 means wb_ocp is faster)\n", markdown_table(rhead, rrows),
           f"\nAgainst the fastest converged peer of each case: cold {fmt_ratio(s['speedup_cold_min'])} to "
           f"{fmt_ratio(s['speedup_cold_max'])}, warm {fmt_ratio(s['speedup_warm_min'])} to "
           f"{fmt_ratio(s['speedup_warm_max'])}. Target (issue 11): ≥ {s['target']:g}× cold against the best "
           f"peer -- {'met' if s['target_met_cold'] else 'not met'}.\n"]
    st = stage_markdown(data["cases"])
    if st:
        md += ["\n## Where wb_ocp's time goes\n", st]
    p = data.get("profile") or {}
    if p.get("cold"):
        md += [f"\n## Profile of wb_ocp ({p['case']})\n",
               f"Cold solve in a fresh process, {p['cold']['wall_s']:.3f} s under cProfile:\n",
               profile_markdown(p["cold"]), f"\nWarm re-solve, {p['warm']['wall_s']:.3f} s:\n",
               profile_markdown(p["warm"])]
    md += ["\n## Notes\n", f"- rockit ran {data.get('rockit_rounds', 2)} round(s) per case (the others "
           f"{data['rounds']}): its cold build takes 5-30 s here.\n", *[f"- {n}\n" for n in NOTES]]
    return "\n".join(md) + "\n"


NOTES = [
    "wb_ocp's move time is the exact bang-bang optimum (switch times not quantised to a grid, the end exactly "
    "at rest on the design model). The peers work on a uniform 200-interval grid: a switch falls inside an "
    "interval, so their move time is 0.5-1 µs longer; this is the price of the grid, not a solver failure.",
    "The condensed nlpsol and the LP integrate exactly (matrix exponential); rockit integrates by RK4 "
    "(M = 1 step per interval, omega h ~ 0.15), so its end state is at rest for the RK4 model only.",
    "Equal settings: IPOPT tol 1e-10 and the adaptive barrier strategy for wb_ocp, the nlpsol peer and rockit; "
    "Brent's xtol 1e-13 x T for the LP peer. The peers have a scaled formulation (T by the rigid-body time, "
    "u by Tm, states by their size along the guess), the rigid-body bang-bang as guess and a T box "
    "[0.9, 3] x rigid-body time.",
    "The least-squares baseline (thesis) is a labelled extra: its move time is quantised to Ts = 0.1 ms, "
    "so it is up to one sample longer and not a peer at equal accuracy.",
    "The old strawman peers (rockit without `expand`, an unscaled Opti with u = 0 guess) are gone: the "
    "'27-650x vs rockit' claim they supported does not hold against rockit with `expand=True`.",
    "Cold times: every process loads the IPOPT plugin and HiGHS on a trivial problem before the clock "
    "starts (library loading is import, excluded for every method alike). If wb_ocp keeps an on-disk cache "
    "of built solvers, a fresh process may use it: that is what a user's second CLI call gets.",
]


if __name__ == "__main__":
    raise SystemExit(main())
