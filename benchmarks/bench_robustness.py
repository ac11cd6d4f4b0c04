"""Price of robustness (issue 13): bond cycle time against the omega box half-width, per robust method.

For each omega half-width w in WIDTHS (J and b +-10 % throughout) the bond cycle of
``problems/bond_cycle.toml`` (nonlinear plant with the amplifier lag, 20 kHz drive rate) is designed by

* **robust order 1** and **robust order 2** (SPEC 3.2; one design each, whatever w),
* a **scenario list**: the nominal plant and omega x(1 -+ w) share each command, each ending within
  0.8 x the limit (``[robustness] omega_scale``; w = 0: the nominal design, robust order 0),
* the **box design** (:mod:`wb_ocp.robustness`): residual <= 10 m/s^2 over the whole box, by scenario
  exchange,

and judged on an **independent dense grid** over the box (``CHECK_OMEGA`` x ``CHECK_JB`` x ``CHECK_JB``
points, none of them the design's own scenario set or search grid): the worst residual of any move,
the worst grid point re-simulated by scipy (:func:`wb_ocp.analysis.evaluate`, DOP853; the grid itself by
the fixed-step RK4 of :func:`wb_ocp.analysis.worst_case.box_residuals`, or the modal propagation on
the linear model). Both simulate the command the drive plays: the design's command, gravity-compensated for
the *nominal* evaluation plant where the design plant has no gravity (:func:`played`), on the scaled plant;
a scaled plant's own gravity torque (``inertia_scale`` scales it) is not known to the drive. The cycle time
is on the nominal evaluation plant (SPEC 4.2).

Scenario lists are seeded by the robust order 2 design of the same move (a cold scenario design often
stops at IPOPT's iteration limit); box designs run as a problem file's ``[robustness] box`` does (seeded
by their own robust-order design, which bounds the exchange). ``WB_OCP_COMPILE=1`` (compiled step
blocks, one per plant family: ``Plant.parameter_family``) makes the nonlinear run about 4x faster.

``--quick``: the same on the linear model with the Table 7.3 inertias (each move an LP at the drive
rate; a few minutes) -- the nonlinear cycle takes minutes per design. Results are written after every
width, so an interrupted run leaves its finished widths (``"complete": false`` in the JSON).

    python benchmarks/bench_robustness.py [--quick] [--widths 5,2.5,...]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import RESULTS, environment, markdown_table, write_results  # noqa: E402

from wb_ocp import Box, load_problem  # noqa: E402
from wb_ocp.analysis import evaluate  # noqa: E402
from wb_ocp.analysis.worst_case import box_residuals  # noqa: E402
from wb_ocp.cycle import evaluate_move, gravity_compensated, solve_cycle  # noqa: E402
from wb_ocp.demo import table_7_3_plants  # noqa: E402
from wb_ocp.ocp.cache import compile_enabled  # noqa: E402

PROBLEMS = Path(__file__).resolve().parent.parent / "problems"
#: omega box half-widths (fractions); J and b are +-JB throughout.
WIDTHS = (0.0, 0.01, 0.025, 0.05, 0.075, 0.10)
JB = 0.10
#: independent check grid per box: omegas x inertias x dampings (odd counts off the search grid's 7 x 3 x 3)
CHECK_OMEGA = 9
CHECK_JB = 4
METHODS = ("robust order 1", "robust order 2", "scenario list", "box")


def box_of(w: float) -> Box:
    """The box of ``problems/bond_cycle_box.toml`` (its budget and exchange options) at omega +-``w``."""
    base = load_problem(PROBLEMS / "bond_cycle_box.toml").robustness
    return dataclasses.replace(base, omega_scale=(1 - w, 1 + w) if w > 0 else None,
                               inertia_scale=(1 - JB, 1 + JB), damping_scale=(1 - JB, 1 + JB))


def check_grid(w: float) -> list[dict[str, float]]:
    om = np.linspace(1 - w, 1 + w, CHECK_OMEGA) if w > 0 else [1.0]
    jb = np.linspace(1 - JB, 1 + JB, CHECK_JB)
    return [dict(omega_scale=float(a), inertia_scale=float(b), damping_scale=float(c))
            for a, b, c in itertools.product(om, jb, jb)]


def relabel(sol: Any) -> Any:
    """A robust-order design as the seed of a robust-order-0 scenario design (its samples / arcs; its node states
    without the robust copies, which follow the plant's own states, so that it is a consistent solution: the
    worker processes of ``--workers 2`` receive it as a solution file's dict, which checks the state count)."""
    from wb_ocp.plants import from_spec

    spec = {**sol.plant_spec, "robust_order": 0}
    nx = from_spec(spec).nx
    return sol.replace(plant_spec=spec, scenario_specs=[], node_states=np.asarray(sol.node_states)[:, :nx])


def played(sol: Any, design_plant: Any, nominal: Any, scales: dict[str, float]) -> float:
    """Residual (scipy DOP853, the full settling window) of what the drive plays -- ``sol``'s command
    gravity-compensated for the ``nominal`` evaluation plant, as the check grid simulates it -- on ``nominal``
    scaled by ``scales``. (``evaluate_move`` on the scaled plant would compensate for the scaled plant's own
    gravity torque, which the drive does not know: on the box cycle's descent 10.04 m/s^2 against 9.96.)"""
    cmd = gravity_compensated(sol, design_plant, nominal)
    rep, _ = evaluate(cmd, nominal.scaled(**scales), target=sol.move.end, limit=sol.move.vibration_limit,
                      start=sol.move.start)
    return rep.residual_vibration_m_s2


def judge(res: Any, w: float, own_plant: bool = False) -> dict[str, Any]:
    """Worst residual of the cycle's moves over the check grid of the box of half-width ``w``, on the
    cycle's evaluation plant (``own_plant``: each move on its own design plant, the linear model)."""
    grid = check_grid(w)
    worst, worst_at, worst_move, worst_ev = -1.0, None, None, None
    t0 = time.perf_counter()
    for m in res.moves:
        ev = m.design_plant if own_plant else res.evaluation_plant
        # the gravity-compensated command, as the cycle judges it
        cmd = gravity_compensated(m.solution, m.design_plant, ev)
        r = box_residuals(cmd, ev, grid, start=m.solution.move.start)
        i = int(np.argmax(r))
        if r[i] > worst:
            worst, worst_at, worst_move, worst_ev = float(r[i]), grid[i], m, ev
    # the worst grid point re-simulated by scipy (DOP853), the full settling window
    scipy = played(worst_move.solution, worst_move.design_plant, worst_ev, worst_at)
    limit = res.moves[0].solution.move.vibration_limit
    return {"worst_residual_m_s2": worst, "worst_point": worst_at, "worst_move": worst_move.name,
            "worst_residual_scipy_m_s2": scipy,
            "within_limit": bool(max(worst, scipy) <= limit),
            "grid_points": len(grid), "check_time_s": time.perf_counter() - t0}


def summary(res: Any) -> dict[str, Any]:
    d = {"cycle_time_s": res.cycle_time_s, "move_times_s": [m.move_time_s for m in res.moves],
         "nominal_worst_residual_m_s2": res.worst_residual_m_s2, "solve_time_s": res.solve_time_s,
         "status": [m.solution.status for m in res.moves]}
    boxes = [m.solution.checks.get("box") for m in res.moves]
    if all(boxes):
        d["box"] = [{k: b[k] for k in ("n_scenarios", "exchanges", "worst_point", "worst_residual_m_s2")}
                    for b in boxes]
    return d


def run(quick: bool, widths: list[float], progress: bool = True, workers: int = 1) -> dict[str, Any]:
    prob = load_problem(PROBLEMS / "bond_cycle.toml")
    kw: dict[str, Any] = {"workers": workers}
    if quick:  # the linear model, one Table 7.3 inertia per move, judged on itself
        prob = dataclasses.replace(prob, evaluation_plant=None)
        kw["plants"] = table_7_3_plants()
    data: dict[str, Any] = {"quick": quick, "problem": "problems/bond_cycle.toml",
                            "design_plant": "linear, Table 7.3" if quick else prob.plant.name,
                            "drive_rate_hz": prob.move.drive_rate_hz, "jb_half_width": JB,
                            "check_grid": [CHECK_OMEGA, CHECK_JB, CHECK_JB], "environment": environment(),
                            "compiled_blocks": compile_enabled(),
                            "points": [], "complete": False}
    t_all = time.perf_counter()

    def log(msg: str) -> None:
        if progress:
            print(f"[{time.perf_counter() - t_all:7.1f} s] {msg}", file=sys.stderr, flush=True)

    fixed = {}
    for r in (1, 2):
        fixed[r] = solve_cycle(prob, robust=r, scenarios=[], **kw)
        log(f"robust order {r}: {fixed[r].cycle_time_s * 1e3:.2f} ms")
        data["fixed_designs_done"] = r  # an interrupted run keeps these: judged at every width
        data.setdefault("partial_points", [])
        for w in widths:
            data["partial_points"].append({"omega_half_width": w, f"robust order {r}":
                                           {**summary(fixed[r]), **judge(fixed[r], w, quick)}})
        write(data)
    data.pop("partial_points", None)
    seeds = [relabel(m.solution) for m in fixed[2].moves]
    for w in widths:
        point: dict[str, Any] = {"omega_half_width": w}
        for r in (1, 2):
            point[f"robust order {r}"] = {**summary(fixed[r]), **judge(fixed[r], w, quick)}
        try:
            scen = [{"omega_scale": 1 - w}, {"omega_scale": 1 + w}] if w > 0 else []
            res = solve_cycle(prob, robust=0, scenarios=scen, warm_start=None if not scen else seeds, **kw)
            point["scenario list"] = {**summary(res), **judge(res, w, quick), "scenarios": scen}
        except Exception as exc:  # a failed design is a result of the benchmark too
            point["scenario list"] = {"error": f"{type(exc).__name__}: {exc}"}
        log(f"w={w:g}: scenario list {point['scenario list'].get('cycle_time_s', float('nan')) * 1e3:.2f} ms")
        try:
            # no warm start: the box design's own path (the robust-order seed searched over the box bounds
            # the exchange), as `wb-ocp cycle problems/bond_cycle_box.toml` runs it
            res = solve_cycle(prob, robust=0, scenarios=[], robustness=box_of(w), **kw)
            point["box"] = {**summary(res), **judge(res, w, quick)}
        except Exception as exc:
            point["box"] = {"error": f"{type(exc).__name__}: {exc}"}
        log(f"w={w:g}: box {point['box'].get('cycle_time_s', float('nan')) * 1e3:.2f} ms")
        data["points"].append(point)
        data.pop("partial_points", None)
        data["wall_time_s"] = time.perf_counter() - t_all
        write(data)
    data["complete"] = True
    data["wall_time_s"] = time.perf_counter() - t_all
    write(data)
    return data


def judge_saved(directory: Path, w: float) -> dict[str, Any]:
    """Judge a saved cycle (``wb-ocp cycle problems/bond_cycle_box.toml --out DIR``) over the box of
    half-width ``w``: the check grid (as for the designs here) and, independently, every point of a
    9 x 3 x 3 grid simulated by scipy (DOP853, the full settling window) for every move."""
    from wb_ocp import load_solution
    from wb_ocp.cycle import CycleMove, CycleResult

    prob = load_problem(PROBLEMS / "bond_cycle_box.toml")
    ev = prob.evaluation_plant
    moves = []
    for i, mv in enumerate(prob.cycle.moves, 1):
        sol = load_solution(directory / f"{i}_{mv.name}.json")
        rep, _ = evaluate_move(sol, prob.plant, ev)
        moves.append(CycleMove(i, sol, rep, prob.plant))
    res = CycleResult(prob.cycle, moves, ev, "bang-bang", 0)
    out = {**summary(res), **judge(res, w), "solutions": str(directory)}
    grid = [dict(omega_scale=a, inertia_scale=b, damping_scale=c) for a, b, c in itertools.product(
        np.linspace(1 - w, 1 + w, 9), (1 - JB, 1.0, 1 + JB), (1 - JB, 1.0, 1 + JB))]
    worst = []
    for m in res.moves:
        r = [played(m.solution, m.design_plant, ev, p) for p in grid]
        worst.append({"move": m.name, "worst_residual_scipy_m_s2": max(r), "at": grid[int(np.argmax(r))]})
    out["scipy_9x3x3"] = worst
    out["within_limit_scipy_9x3x3"] = bool(max(x["worst_residual_scipy_m_s2"] for x in worst) <= 10.0)
    return out


def stops(data: dict[str, Any], method: str) -> str:
    """The first half-width at which ``method`` no longer meets the limit over the box."""
    for p in sorted(data["points"], key=lambda p: p["omega_half_width"]):
        d = p[method]
        if "error" in d:
            return f"fails to solve at omega +-{100 * p['omega_half_width']:g} %"
        if not d["within_limit"]:
            return (f"exceeds the limit from omega +-{100 * p['omega_half_width']:g} % "
                    f"({d['worst_residual_m_s2']:.1f} m/s^2)")
    done = max((p["omega_half_width"] for p in data["points"]), default=0.0)
    return f"within the limit up to omega +-{100 * done:g} % (the widest run)"


def markdown(data: dict[str, Any]) -> str:
    name = "robustness_quick" if data["quick"] else "robustness"
    rows = []
    for p in sorted(data["points"], key=lambda p: p["omega_half_width"]):
        row = [f"+-{100 * p['omega_half_width']:g} %"]
        for m in METHODS:
            d = p[m]
            if "error" in d:
                row.append("failed")
                continue
            ok = "" if d["within_limit"] else " **over**"
            row.append(f"{d['cycle_time_s'] * 1e3:.2f} / {d['worst_residual_m_s2']:.1f}{ok}")
        rows.append(row)
    state = "complete" if data["complete"] else "**partial: interrupted; the widths listed are the finished ones**"
    load = data["environment"].get("load_average_1_5_15")
    text = [f"# Price of robustness{' (quick: linear model)' if data['quick'] else ''}", "",
            f"Generated by `python benchmarks/bench_robustness.py{' --quick' if data['quick'] else ''}`"
            f" ({state}, wall time {data.get('wall_time_s', 0):.0f} s, load average {load}"
            f"{', compiled step blocks (`WB_OCP_COMPILE=1`)' if data.get('compiled_blocks') else ''}).",
            "", f"Bond cycle (`{data['problem']}`), design plant {data['design_plant']}, drive rate "
            f"{data['drive_rate_hz']:g} Hz. Box: omega +- the half-width, J and b +-{100 * data['jb_half_width']:g} %. "
            "Each cell: cycle time (ms) / worst residual (m/s^2) over an independent "
            f"{' x '.join(str(n) for n in data['check_grid'])} grid over the box (omega x J x b; the worst point "
            "re-simulated by scipy). Limit 10 m/s^2; **over** = the method does not meet it over that box.", "",
            markdown_table(["omega half-width", *METHODS], rows), "", "Where each method stops meeting the limit:", ""]
    text += [f"- {m}: {stops(data, m)}" for m in METHODS]
    text += ["", "Box designs (per move: scenarios used, exchanges):", ""]
    for p in sorted(data["points"], key=lambda p: p["omega_half_width"]):
        b = p["box"]
        if "box" in b:
            text.append(f"- +-{100 * p['omega_half_width']:g} %: " + ", ".join(
                f"{x['n_scenarios']} sc./{x['exchanges']} ex." for x in b["box"]))
    by_width = sorted(data["points"], key=lambda p: p["omega_half_width"])
    failures = [(p["omega_half_width"], m, p[m]["error"]) for p in by_width for m in METHODS if "error" in p[m]]
    if failures:
        text += ["", "Failed designs (never reported as a result):", ""]
        text += [f"- +-{100 * w:g} %, {m}: {err}" for w, m, err in failures]
    if data.get("partial_points"):
        text += ["", "**Partial run** -- designs finished before the run was stopped, judged over each box:", ""]
        prow = []
        for p in data["partial_points"]:
            for m, d in p.items():
                if m != "omega_half_width":
                    prow.append([f"+-{100 * p['omega_half_width']:g} %", m, f"{d['cycle_time_s'] * 1e3:.2f}",
                                 f"{d['worst_residual_m_s2']:.1f}", f"{d['worst_residual_scipy_m_s2']:.1f}",
                                 "yes" if d["within_limit"] else "**no**"])
        text += [markdown_table(["omega half-width", "method", "cycle (ms)", "worst residual (grid)",
                                 "worst point, scipy", "within limit"], prow)]
    if data.get("box_cycle_file"):
        b = data["box_cycle_file"]
        text += ["", "`problems/bond_cycle_box.toml` (the box design at omega +-5 %, saved by `wb-ocp cycle ... "
                 f"--out`, judged here): cycle {b['cycle_time_s'] * 1e3:.2f} ms, moves "
                 + ", ".join(f"{t * 1e3:.2f}" for t in b["move_times_s"]) + " ms; worst residual over the "
                 f"check grid {b['worst_residual_m_s2']:.2f} m/s^2 ({b['worst_move']}), scipy at that point "
                 f"{b['worst_residual_scipy_m_s2']:.2f}; scipy on a 9 x 3 x 3 grid per move: "
                 + ", ".join(f"{x['move']} {x['worst_residual_scipy_m_s2']:.2f}" for x in b["scipy_9x3x3"])
                 + f" m/s^2 ({'all within' if b['within_limit_scipy_9x3x3'] else '**not all within**'} the limit)."]
        if "box" in b:
            text.append("Per move: " + ", ".join(f"{x['n_scenarios']} scenarios/{x['exchanges']} exchanges"
                                                  for x in b["box"]) + ".")
    text += ["", f"Figure: `{name}.png`.", ""]
    return "\n".join(text)


def figure(data: dict[str, Any], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    pts = sorted(data["points"], key=lambda p: p["omega_half_width"])
    for m, mk in zip(METHODS, "os^D"):
        xs = [100 * p["omega_half_width"] for p in pts if "error" not in p[m]]
        ct = [p[m]["cycle_time_s"] * 1e3 for p in pts if "error" not in p[m]]
        wr = [p[m]["worst_residual_m_s2"] for p in pts if "error" not in p[m]]
        ok = [p[m]["within_limit"] for p in pts if "error" not in p[m]]
        line, = a1.plot(xs, ct, "-", label=m)
        a1.scatter([x for x, o in zip(xs, ok) if o], [c for c, o in zip(ct, ok) if o], marker=mk,
                   color=line.get_color())
        a1.scatter([x for x, o in zip(xs, ok) if not o], [c for c, o in zip(ct, ok) if not o], marker=mk,
                   facecolors="none", edgecolors=line.get_color())
        a2.semilogy(xs, np.maximum(wr, 1e-2), "-" + mk, label=m, color=line.get_color())
    a2.axhline(10.0, color="k", ls="--", lw=1, label="limit 10 m/s^2")
    a1.set_xlabel("omega box half-width (%), J and b +-10 %")
    a1.set_ylabel("cycle time (ms)")
    a1.set_title("cycle time (hollow: over the limit somewhere in the box)")
    a2.set_xlabel("omega box half-width (%)")
    a2.set_ylabel("worst residual over the box (m/s^2)")
    a1.legend(fontsize=8)
    a2.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, dpi=110)
    plt.close(fig)
    tmp.replace(path)


def write(data: dict[str, Any]) -> None:
    name = "robustness_quick" if data["quick"] else "robustness"
    write_results(name, data, markdown(data))
    figure(data, RESULTS / f"{name}.png")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="linear model, Table 7.3 inertias (minutes, not hours)")
    ap.add_argument("--widths", help="comma-separated omega half-widths in percent (default 0,1,2.5,5,7.5,10)")
    ap.add_argument("--quiet", action="store_true")
    ap.add_argument("--workers", type=int, default=1, help="processes designing a cycle's moves (default 1)")
    ap.add_argument("--judge", metavar="DIR", help="only judge the saved box cycle in DIR (problems/"
                    "bond_cycle_box.toml's solutions) over omega +-5 %% and add it to the results")
    args = ap.parse_args(argv)
    if args.judge:
        import json

        path = RESULTS / "robustness.json"
        data = json.loads(path.read_text()) if path.exists() else {
            "quick": False, "problem": "problems/bond_cycle.toml", "design_plant": "nonlinear + lag",
            "drive_rate_hz": 20000.0, "jb_half_width": JB, "check_grid": [CHECK_OMEGA, CHECK_JB, CHECK_JB],
            "environment": environment(), "points": [], "complete": False}
        data["box_cycle_file"] = judge_saved(Path(args.judge), 0.05)
        write(data)
        print(markdown(data))
        return 0
    widths = [float(x) / 100 for x in args.widths.split(",")] if args.widths else list(WIDTHS)
    data = run(args.quick, widths, progress=not args.quiet, workers=args.workers)
    print(markdown(data))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
