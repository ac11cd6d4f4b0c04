"""Speed benchmark on the nonlinear slider-crank (issue 11 item 1): wb_ocp's bang-bang against the
strongest transcriptions a competent CasADi user writes, in one interleaved run.

Moves: the bond cycle of SPEC 4.2 (``problems/nonlinear/*.toml``; the descent 30.3 -> 0 deg first),
robust order 0 and 1 (the design plant ``plant.robustified(r)``). Methods:

* **wb_ocp** -- ``wb_ocp.solve(plant, move, "bang-bang", robust=r, transcription=<the file's>)``.
* **Opti, mapped SX RK4** -- written here, no wb_ocp code except the plant's ODE expression
  (``plant.ode_expr``, passed through ``casadi.cse``) and its rest/moving states: N = 200
  intervals, the RK4 step over one interval as one SX ``Function`` on scaled states, ``.map(N)``-ed
  in the Opti graph; free T (scaled by the rigid-body time), u scaled by Tm, the position range;
  guess = the rigid-body bang-bang (T = 1.05 x the rigid-body time at the move's effective
  inertia, states = the plant's quasi-steady states along the rigid-body motion, u = +-Tm);
  IPOPT (mumps) with wb_ocp's tol 1e-10 and adaptive barrier.
* **nlpsol, mapped SX RK4** -- the same NLP handed to ``casadi.nlpsol`` directly (no Opti layer).
  Neither is expanded: expanding the mapped graph to SX was measured 9x slower cold (37.6 s against
  4.2 s on the descent, building the SX Hessian of the inlined RK4 steps), and 2 RK4 substeps per
  interval 1.6-2x slower; rockit below is the expanded formulation.
* **rockit** -- ``MultipleShooting(N=200, M=1, intg="rk", expand=True)``, IPOPT ``expand=True``,
  the same scaling, guess, bounds and tolerances.

Each (case, method) runs in a fresh process per round (``_common.interleaved``): cold = build +
first solve (imports and library loading excluded), warm = median of re-solves of the built
problem from the same guess. Every command is re-simulated with ``wb_ocp.analysis.evaluate`` (scipy
DOP853, not the transcriptions' RK4) on the nominal nonlinear plant: move time, residual, end
error, peak torque. One cold and one warm wb_ocp solve are profiled with cProfile.

Run ``python benchmarks/bench_nonlinear.py`` (all five moves, 5 rounds) or ``--quick`` (the
descent, 3 rounds); ``--render-only`` rewrites the Markdown. The wb_ocp under test is whatever
``import wb_ocp`` gives (``PYTHONPATH=/path/to/checkout``).
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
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
    spawn_worker,
    stage_markdown,
    summarise_runs,
    time_cold_warm,
    worker_entry,
    write_results,
)

PROBLEMS = Path(__file__).resolve().parents[1] / "problems" / "nonlinear"
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
ROBUST_ORDERS = (0, 1)
N_INTERVALS = 200
RK_STEPS = 1
IPOPT_OPTS = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes", "ipopt.tol": 1e-10,
              "ipopt.mu_strategy": "adaptive", "ipopt.max_iter": 3000}
#: Guess and box of T, relative to the rigid-body time (guess: at the effective inertia; box: at
#: the smallest inertia J, a lower bound up to the < 1 % gravity torque).
T_GUESS, T_LO, T_HI = 1.05, 0.8, 3.0
METHODS = ("wb_ocp", "opti", "nlpsol", "rockit")
PEERS = ("opti", "nlpsol", "rockit")
LABELS = {"wb_ocp": "wb_ocp bang-bang", "opti": "Opti, mapped SX RK4", "nlpsol": "nlpsol, mapped SX RK4",
          "rockit": "rockit MS expand=True"}
TARGET = 3.0


class NLCase:
    """A move on a (nonlinear) plant at a robust order; the peers use only its ODE and states."""

    def __init__(self, plant: Any, move: Any, robust: int, transcription: Any = None, name: str = "") -> None:
        from wb_ocp.baselines.rigid_body import time_from_amplitude

        self.plant, self.move, self.robust, self.transcription = plant, move, robust, transcription
        self.name = name or move.name
        self.design = plant.robustified(robust)
        self.Tm = float(move.torque_limit)
        rb = plant.rigid_body()
        self.t_lb = time_from_amplitude(move.amplitude, self.Tm, rb.inertia, rb.damping).move_time_s
        J_eff = plant.effective_inertia(move.start, move.end) if hasattr(plant, "effective_inertia") else rb.inertia
        self.t_rig = time_from_amplitude(move.amplitude, self.Tm, J_eff, rb.damping).move_time_s
        self.x0 = np.asarray(self.design.rest_state(move.start), float)
        self.xf = np.asarray(self.design.rest_state(move.end), float)
        self.sign = float(np.sign(move.end - move.start))

    @classmethod
    def from_file(cls, move: str, robust: int) -> "NLCase":
        from wb_ocp.io import load_problem

        prob = load_problem(PROBLEMS / f"{move}.toml")
        return cls(prob.plant, prob.move, robust, prob.transcription, move)


# ---------------------------------------------------------------------------------------------
# the peers' shared pieces: rigid-body guess, scales, the RK4 step as one SX Function


def rigid_guess(case: NLCase, N: int) -> tuple[float, np.ndarray, np.ndarray]:
    """``(T, X (N+1, nx), u (N,))``: the rigid-body bang-bang at the effective inertia, states =
    the plant's quasi-steady states along it (``moving_state``), u = +-Tm."""
    T = T_GUESS * case.t_rig
    t = np.linspace(0.0, T, N + 1)
    a = 4.0 * (case.move.end - case.move.start) / T**2
    th = np.where(t <= T / 2, case.move.start + a * t**2 / 2, case.move.end - a * (T - t) ** 2 / 2)
    thd = np.where(t <= T / 2, a * t, a * (T - t))
    X = np.array([case.design.moving_state(q, v) for q, v in zip(th, thd)])
    X[0], X[-1] = case.x0, case.xf
    u = np.where(np.arange(N) < N / 2, case.sign, -case.sign) * case.Tm
    return T, X, u


def scales(X: np.ndarray) -> np.ndarray:
    """Per-state scale: the largest |x_i| along the guess (floored)."""
    S = np.max(np.abs(X), axis=0)
    return np.where(S > 1e-12, S, 1.0)


def rk4_step(case: NLCase, S: np.ndarray, steps: int = RK_STEPS) -> Any:
    """``F(z, v, h) -> z+``: ``steps`` RK4 steps of the plant ODE on scaled states z = x/S, u = Tm v."""
    import casadi as ca

    nx = case.design.nx
    xs, us = ca.SX.sym("x", nx), ca.SX.sym("u")
    f = ca.Function("f", [xs, us], [ca.cse(case.design.ode_expr(xs, us))])
    z, v, h = ca.SX.sym("z", nx), ca.SX.sym("v"), ca.SX.sym("h")
    Sd = ca.DM(S)
    x, u, dt = Sd * z, case.Tm * v, h / steps
    for _ in range(steps):
        k1 = f(x, u)
        k2 = f(x + dt / 2 * k1, u)
        k3 = f(x + dt / 2 * k2, u)
        k4 = f(x + dt * k3, u)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("F", [z, v, h], [ca.cse(x / Sd)])


def grid_command(case: NLCase, T: float, u: np.ndarray, label: str) -> Any:
    from wb_ocp.command import Command

    return Command(np.linspace(0.0, T, len(u) + 1), np.asarray(u, float).ravel(), "zoh",
                   case.plant.hold_input(case.move.end), case.plant.hold_input(case.move.start), label=label)


def _nlp_pieces(case: NLCase, N: int) -> dict[str, Any]:
    T0, X0, u0 = rigid_guess(case, N)
    S = scales(X0)
    lo, hi = case.plant.position_range()
    return {"T0": T0, "Z0": (X0 / S).T, "v0": u0 / case.Tm, "S": S, "F": rk4_step(case, S).map(N),
            "pos": ((lo - 1e-9) / S[0], (hi + 1e-9) / S[0])}


def make_opti(case: NLCase, N: int) -> Callable[[], Outcome]:
    import casadi as ca

    p = _nlp_pieces(case, N)
    S, nx = p["S"], case.design.nx
    opti = ca.Opti()
    tau, Z, V = opti.variable(), opti.variable(nx, N + 1), opti.variable(1, N)
    opti.subject_to(Z[:, 1:] == p["F"](Z[:, :-1], V, tau * case.t_lb / N))
    opti.subject_to(opti.bounded(-1, V, 1))
    opti.subject_to(opti.bounded(p["pos"][0], Z[0, :], p["pos"][1]))
    opti.subject_to(Z[:, 0] == case.x0 / S)
    opti.subject_to(Z[:, N] == case.xf / S)
    opti.subject_to(opti.bounded(T_LO, tau, T_HI))
    opti.minimize(tau)
    opti.solver("ipopt", {k: v for k, v in IPOPT_OPTS.items() if not k.startswith("ipopt.")},
                {k[6:]: v for k, v in IPOPT_OPTS.items() if k.startswith("ipopt.")})

    def run() -> Outcome:
        opti.set_initial(tau, p["T0"] / case.t_lb)
        opti.set_initial(Z, p["Z0"])
        opti.set_initial(V, p["v0"])
        try:
            sol = opti.solve()
        except RuntimeError:
            st = opti.stats()
            return Outcome(None, None, int(st.get("iter_count", -1)), str(st.get("return_status", "failed")))
        st = sol.stats()
        T = float(sol.value(tau)) * case.t_lb
        return Outcome(T, grid_command(case, T, np.atleast_1d(sol.value(V)) * case.Tm, "Opti"),
                       int(st["iter_count"]), str(st["return_status"]))
    return run


def make_nlpsol(case: NLCase, N: int) -> Callable[[], Outcome]:
    import casadi as ca

    p = _nlp_pieces(case, N)
    S, nx = p["S"], case.design.nx
    tau, Z, V = ca.MX.sym("tau"), ca.MX.sym("Z", nx, N + 1), ca.MX.sym("V", 1, N)
    g = ca.vec(Z[:, 1:] - p["F"](Z[:, :-1], V, tau * case.t_lb / N))
    w = ca.vertcat(tau, ca.vec(Z), ca.vec(V))
    solver = ca.nlpsol("peer", "ipopt", {"x": w, "f": tau, "g": g}, IPOPT_OPTS)
    zlb, zub = -np.inf * np.ones((nx, N + 1)), np.inf * np.ones((nx, N + 1))
    zlb[0, :], zub[0, :] = p["pos"]
    zlb[:, 0] = zub[:, 0] = case.x0 / S
    zlb[:, N] = zub[:, N] = case.xf / S
    lbx = np.r_[T_LO, zlb.ravel(order="F"), -np.ones(N)]
    ubx = np.r_[T_HI, zub.ravel(order="F"), np.ones(N)]
    w0 = np.r_[p["T0"] / case.t_lb, p["Z0"].ravel(order="F"), p["v0"]]

    def run() -> Outcome:
        sol = solver(x0=w0, lbx=lbx, ubx=ubx, lbg=0, ubg=0)
        st = solver.stats()
        wv = np.asarray(sol["x"]).ravel()
        T = float(wv[0]) * case.t_lb
        ok = bool(st.get("success"))
        return Outcome(T if ok else None, grid_command(case, T, wv[-N:] * case.Tm, "nlpsol") if ok else None,
                       int(st["iter_count"]), str(st["return_status"]))
    return run


def make_rockit(case: NLCase, N: int) -> Callable[[], Outcome]:
    import casadi as ca
    import rockit

    T0, X0, u0 = rigid_guess(case, N)
    S = scales(X0)
    xs, us = ca.SX.sym("x", case.design.nx), ca.SX.sym("u")
    f = ca.Function("f", [xs, us], [ca.cse(case.design.ode_expr(xs, us))])
    lo, hi = case.plant.position_range()
    ocp = rockit.Ocp(T=rockit.FreeTime(T0))
    x = ocp.state(case.design.nx, scale=ca.DM(S))
    u = ocp.control(scale=case.Tm)
    ocp.set_der(x, f(x, u))
    ocp.subject_to(-case.Tm <= (u <= case.Tm))
    ocp.subject_to(lo - 1e-9 <= (x[0] <= hi + 1e-9))
    ocp.subject_to(ocp.at_t0(x) == case.x0)
    ocp.subject_to(ocp.at_tf(x) == case.xf)
    ocp.subject_to(T_LO * case.t_lb <= (ocp.T <= T_HI * case.t_lb))
    ocp.add_objective(ocp.T / case.t_lb)
    ocp.method(rockit.MultipleShooting(N=N, M=1, intg="rk", expand=True))
    ocp.set_initial(u, ca.if_else(ocp.t < ocp.T / 2, case.sign * case.Tm, -case.sign * case.Tm))
    ocp.set_initial(x, ca.DM(X0.T[:, :N + 1]))
    ocp.solver("ipopt", {**IPOPT_OPTS, "expand": True})

    def run() -> Outcome:
        try:
            sol = ocp.solve()
        except RuntimeError as exc:
            return Outcome(None, None, None, f"failed: {str(exc)[:80]}")
        T = float(sol.value(ocp.T))
        _, uu = sol.sample(u, grid="control")
        return Outcome(T, grid_command(case, T, np.asarray(uu).ravel()[:N], "rockit"), int(sol.stats["iter_count"]),
                       str(sol.stats["return_status"]))
    return run


def make_wb_ocp(case: NLCase, N: int, transcription: Any = None) -> Callable[[], Outcome]:
    from wb_ocp.design import solve

    tr = transcription or case.transcription

    def run() -> Outcome:
        sol = solve(case.plant, case.move, "bang-bang", robust=case.robust, transcription=tr)
        st = sol.stats
        return Outcome(sol.move_time_s, sol.command, sol.iterations, sol.status,
                       {"nlp_time_s": st.get("nlp_time_s"), "build_time_s": st.get("build_time_s"),
                        "stages": [{k: s.get(k) for k in ("stage", "iterations", "solve_time_s")}
                                   for s in st.get("stages", [])]})
    return run


MAKERS = {"wb_ocp": make_wb_ocp, "opti": make_opti, "nlpsol": make_nlpsol, "rockit": make_rockit}


def verify(command: Any, case: NLCase) -> dict[str, Any]:
    """Re-simulate on the nominal plant with scipy DOP853 (not the transcriptions' RK4)."""
    from wb_ocp.analysis import evaluate

    rep, _ = evaluate(command, case.plant, target=case.move.end, limit=case.move.vibration_limit,
                      start=case.move.start)
    return {k: v for k, v in rep.to_dict().items() if isinstance(v, (int, float))}


def run_case(case: NLCase, method: str, spec: dict[str, Any]) -> dict[str, Any]:
    """Cold + warm solves of one method on one case, verified if ``spec["verify"]``."""
    N = int(spec.get("N", N_INTERVALS))
    kw: dict[str, Any] = {}
    if method == "wb_ocp" and any(k in spec for k in ("intervals", "nodes_per_segment", "substeps")):
        import dataclasses

        from wb_ocp.ocp.transcription import MultipleShooting

        base = case.transcription or MultipleShooting(nodes_per_segment=12, substeps=4)
        kw["transcription"] = dataclasses.replace(base, **{k: int(spec[k]) for k in
                                                         ("intervals", "nodes_per_segment", "substeps") if k in spec})
    try:
        out, cold, warm = time_cold_warm(lambda: MAKERS[method](case, N, **kw), int(spec.get("warm", 2)))
    except Exception as exc:  # a failed solve is a result
        return {"status": f"failed: {type(exc).__name__}: {str(exc)[:200]}", "failed": True}
    res = {"cold_s": cold, "warm_s": warm, "move_time_s": out.move_time_s, "iterations": out.iterations,
           "status": out.status, "extra": out.extra}
    if spec.get("verify") and out.command is not None:
        res["verify"] = verify(out.command, case)
    return res


def run_worker(spec: dict[str, Any]) -> dict[str, Any]:
    """One (case, method) in a fresh process; ``spec``: method, move, robust, warm, verify[, N, intervals,
    nodes_per_segment, substeps]."""
    case = NLCase.from_file(spec["move"], int(spec["robust"]))
    if spec["method"] == "profile":
        run = make_wb_ocp(case, N_INTERVALS)
        return {"status": "ok", "case": f"{case.name} r={case.robust}", "cold": profile_top(run),
                "warm": profile_top(run)}
    return run_case(case, spec["method"], spec)


# ---------------------------------------------------------------------------------------------
# driver and output


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if worker_entry(argv, run_worker):
        return 0
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="the descent only, 3 rounds, rockit 1 (a few minutes)")
    ap.add_argument("--rounds", type=int, help="interleaved rounds (default 5, quick 3)")
    ap.add_argument("--warm", type=int, default=2, help="warm re-solves per process")
    ap.add_argument("--moves", nargs="*", choices=MOVES)
    ap.add_argument("--robust", nargs="*", type=int, default=list(ROBUST_ORDERS))
    ap.add_argument("--methods", nargs="*", default=list(METHODS), choices=METHODS)
    ap.add_argument("--rockit-rounds", type=int, default=2, help="rounds for rockit (slow to build)")
    ap.add_argument("--rockit-moves", nargs="*", default=["descent_first_bond"], choices=MOVES,
                    help="moves rockit runs on (its cold build takes ~30 s on the loaded machine)")
    ap.add_argument("--name", default="nonlinear")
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
                           for k in args.methods if k != "rockit" or m in args.rockit_moves])
            keys.append((m, r))

    def log(s: str) -> None:
        print(s, file=sys.stderr, flush=True)

    env = environment()
    runs = runs_from_log(Path(__file__), groups, rounds) if args.from_runlog else interleaved(
        Path(__file__), groups, rounds, log=log)
    cases = []
    for (m, r), g, rr in zip(keys, groups, runs):
        cases.append({"move": m, "robust": r, "methods": {s["method"]: {**summarise_runs(x), "runs": x}
                                                          for s, x in zip(g, rr)}})
    prof = (moves[0], max(args.robust))
    log(f"profiling wb_ocp on {prof} ...")
    profile = (last_logged(Path(__file__), "profile") if args.from_runlog
               else spawn_worker(Path(__file__), {"method": "profile", "move": prof[0], "robust": prof[1],
                                                  "label": "profile"}, 900))
    data = {"benchmark": "nonlinear", "environment": env, "load_average_end": environment().get("load_average_1_5_15"),
            "rounds": rounds, "warm": args.warm, "quick": args.quick, "N_intervals": N_INTERVALS,
            "rk_steps_per_interval": RK_STEPS, "rockit_version": _version("rockit-meco"),
            "rockit_moves": args.rockit_moves, "rockit_rounds": min(rounds, args.rockit_rounds),
            "invocation": "python benchmarks/bench_nonlinear.py " + " ".join(argv), "cases": cases,
            "profile": profile, "wall_time_s": time.perf_counter() - t_start}
    data["summary"] = summarise(cases)
    print("wrote", *write_results(args.name, data, markdown(data)))
    return 0


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def converged(m: dict[str, Any]) -> bool:
    return m.get("move_time_s") is not None and str(m.get("status", "")).lower().startswith(
        ("solve_succeeded", "solved_to_acceptable", "optimal", "converged"))


def best_peer(row: dict[str, Any], key: str, peers: tuple[str, ...] = PEERS) -> tuple[str | None, float | None]:
    """The fastest converged peer of a case (``key`` = cold_median_s or warm_median_s)."""
    best: tuple[str | None, float | None] = (None, None)
    for k in peers:
        m = row["methods"].get(k)
        if m and converged(m) and m.get(key) is not None and (best[1] is None or m[key] < best[1]):
            best = (k, m[key])
    return best


def summarise(cases: list[dict[str, Any]]) -> dict[str, Any]:
    per = []
    for row in cases:
        w = row["methods"].get("wb_ocp", {})
        bc, tc = best_peer(row, "cold_median_s")
        bw, tw = best_peer(row, "warm_median_s")
        pk = row["methods"].get(bc or "", {})
        per.append({"move": row["move"], "robust": row["robust"], "best_cold_peer": bc,
                    "speedup_cold_vs_best": ratio(tc, w.get("cold_median_s")), "best_warm_peer": bw,
                    "speedup_warm_vs_best": ratio(tw, w.get("warm_median_s")),
                    "wb_ocp_not_longer": None if not pk or w.get("move_time_s") is None
                    else bool(w["move_time_s"] <= pk["move_time_s"] * (1 + 1e-9))})
    cold = [c["speedup_cold_vs_best"] for c in per if c["speedup_cold_vs_best"]]
    warm = [c["speedup_warm_vs_best"] for c in per if c["speedup_warm_vs_best"]]
    return {"per_case": per, "speedup_cold_min": min(cold) if cold else None,
            "speedup_cold_max": max(cold) if cold else None, "speedup_warm_min": min(warm) if warm else None,
            "speedup_warm_max": max(warm) if warm else None, "target": TARGET,
            "target_met_cold": bool(cold) and min(cold) >= TARGET}


def _ms(v: float | None) -> str:
    return "-" if v is None else f"{v * 1e3:.4f}"


def _g(v: Any) -> str:
    return "-" if v is None else f"{v:.3g}"


def method_rows(cases: list[dict[str, Any]], labels: dict[str, str]) -> list[list[Any]]:
    rows = []
    for c in cases:
        w = c["methods"].get("wb_ocp", {})
        for k, m in c["methods"].items():
            v = m.get("verify") or {}
            dt = None if m.get("move_time_s") is None or w.get("move_time_s") is None \
                else (m["move_time_s"] - w["move_time_s"]) * 1e6
            rows.append([c["move"], c["robust"], labels.get(k, k), _ms(m.get("move_time_s")),
                         "-" if dt is None else f"{dt:+.2f}", fmt_s(m.get("cold_median_s")),
                         fmt_s(m.get("warm_median_s")), m.get("iterations", "-"), str(m.get("status"))[:40],
                         _g(v.get("residual_vibration_m_s2")), _g(v.get("end_position_error")),
                         _g(v.get("peak_torque_Nm"))])
    return rows


METHOD_HEAD = ["move", "r", "method", "move time (ms)", "Δ vs wb_ocp (µs)", "cold (s)", "warm (s)", "iterations",
               "status", "residual (m/s²)", "end error (rad)", "peak |u| (N·m)"]

PROTOCOL = (
    "**Read the ratios, not the absolute times.** The machine (2 cores) was shared with six other "
    "engineers' jobs, so absolute times are inflated and noisy; every ratio compares methods measured "
    "in the same interleaved rounds (one fresh process per method and round, the methods of a case back "
    "to back in rotating order), medians over the rounds. *cold* = build + first solve in a fresh process "
    "(imports and the loading of the IPOPT/HiGHS libraries excluded, for every method alike); *warm* = "
    "median of re-solves of the built problem from the same guess (wb_ocp: its cached solvers). Residual = "
    "largest |tip acceleration| after the move, re-simulated independently (scipy DOP853, "
    "`wb_ocp.analysis.evaluate`) on the nominal plant; limit 10 m/s². End error = motor angle at the end "
    "of the move minus the target.\n")


def markdown(data: dict[str, Any]) -> str:
    env = data["environment"]
    md = ["# Nonlinear-plant speed: wb_ocp vs the strongest peers (issue 11)\n",
          f"Generated by `{data['invocation'].strip()}` on {env['date_utc']} ({env['cpu_count']} CPUs, python "
          f"{env['python']}, casadi {env['casadi']}, rockit {data['rockit_version']}; wb_ocp {env['wb_ocp']}); "
          f"load average {env.get('load_average_1_5_15')} at start, {data.get('load_average_end')} at the end; "
          f"{data['rounds']} interleaved rounds, {data['warm']} warm re-solves per process; wall time "
          f"{data['wall_time_s'] / 60:.0f} min.\n", claim_markdown(data["cases"], data["summary"], PEERS), PROTOCOL,
          "## Every method\n", markdown_table(METHOD_HEAD, method_rows(data["cases"], LABELS))]
    rrows = []
    for c in data["cases"]:
        w = c["methods"].get("wb_ocp", {})
        cells = [c["move"], c["robust"]]
        for k in PEERS:
            m = c["methods"].get(k, {})
            cells += [fmt_ratio(ratio(m.get("cold_median_s"), w.get("cold_median_s"))),
                      fmt_ratio(ratio(m.get("warm_median_s"), w.get("warm_median_s")))]
        rrows.append(cells)
    s = data["summary"]
    md += ["\n## Speed ratios (peer time / wb_ocp time; > 1 means wb_ocp is faster)\n",
           markdown_table(["move", "r"] + [f"{LABELS[k]} {t}" for k in PEERS for t in ("cold", "warm")], rrows),
           f"\nAgainst the fastest converged peer of each case: cold {fmt_ratio(s['speedup_cold_min'])} to "
           f"{fmt_ratio(s['speedup_cold_max'])}, warm {fmt_ratio(s['speedup_warm_min'])} to "
           f"{fmt_ratio(s['speedup_warm_max'])}. Target (issue 11): ≥ {s['target']:g}× cold against the best "
           f"peer, with no longer move -- {'met' if s['target_met_cold'] else 'not met'}.\n"]
    st = stage_markdown(data["cases"])
    if st:
        md += ["\n## Where wb_ocp's time goes\n", st]
    p = data.get("profile") or {}
    if p.get("cold"):
        md += [f"\n## Profile of wb_ocp ({p['case']})\n",
               f"Cold solve in a fresh process, {p['cold']['wall_s']:.3f} s under cProfile:\n",
               profile_markdown(p["cold"]), f"\nWarm re-solve, {p['warm']['wall_s']:.3f} s:\n",
               profile_markdown(p["warm"])]
    md += ["\n## Notes\n", f"- rockit ran on {', '.join(data.get('rockit_moves') or [])} only, "
           f"{data.get('rockit_rounds', 2)} round(s): its cold build (expanding the 200-interval graph) takes tens of "
           "seconds here, far behind the other peers.\n", *[f"- {n}\n" for n in NOTES]]
    return "\n".join(md) + "\n"


NOTES = [
    "wb_ocp's move time is the exact bang-bang optimum of its transcription (free arc durations, 12 shooting "
    "nodes x 4 RK4 substeps per arc); the peers work on a uniform 200-interval grid with one RK4 step per "
    "interval, so their switches fall inside grid intervals (slightly longer moves) and their end state is "
    "at rest for their RK4 model only: the DOP853 residual and end error show what that costs.",
    "Equal settings: IPOPT tol 1e-10 and the adaptive barrier for every method; the peers are scaled (T by "
    "the rigid-body time, u by Tm, every state by its size along the guess) and start from the rigid-body "
    "bang-bang with the plant's quasi-steady states along it.",
    "The peers' ODE is the plant's own expression (`plant.ode_expr`) after `casadi.cse`; nothing else of "
    "wb_ocp (no transcription, no front end) is used by them.",
    "The old strawman peer (an unscaled Opti with the equation of motion inlined 1600 times in MX and a "
    "u = 0 guess, 140-700 s per solve) is gone: the '25-90x vs plain Opti' claim it supported does not "
    "hold against the mapped-SX transcriptions here.",
    "The previous version of this file also reported two non-speed results, the open-loop finding "
    "(linear-designed vs nonlinear-designed robust bang-bang on the slider-crank) and the omega-scenario "
    "design; they are not re-run here (`git show 4b519f6:benchmarks/results/nonlinear.md`); the same "
    "finding on the whole cycle is in `cycle.md` (quality part).",
]


if __name__ == "__main__":
    raise SystemExit(main())
