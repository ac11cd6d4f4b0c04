"""``wb-ocp solve PROBLEM``: design one move."""

from __future__ import annotations

import argparse
import sys

from ..analysis.report import solution_report
from ..io import save_solution
from .common import (
    add_command,
    add_output,
    add_problem_overrides,
    check_output_paths,
    fmt_ms,
    print_json,
    print_table,
    problem_with_overrides,
    warm_start_of,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "solve", "design the minimum-time command of a move", __doc__, (
        "wb-ocp solve problems/thesis/descent_first_bond.toml --out descent.json --plot descent.png",
        "wb-ocp solve problems/nonlinear/ascent_clamp.toml --robust 0 --json",
        "wb-ocp solve problems/thesis/descent_first_bond.toml --drive-rate 10000 --out d10k.json"))
    p.add_argument("problem", help="TOML problem file")
    add_problem_overrides(p)
    p.add_argument("--out", metavar="FILE", help="write the solution file (JSON; the input of simulate, export, "
                   "sensitivity)")
    p.add_argument("--plot", metavar="FILE", help="save a figure of the input and the tip acceleration with the "
                   "limit band, on the evaluation plant (PNG/PDF/SVG)")
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..design import solve_problem

    check_output_paths(args)
    prob = problem_with_overrides(args)
    sol = solve_problem(prob, warm_start=warm_start_of(args))
    if str(sol.stats.get("warm_start", "")).startswith("ignored"):
        print(f"wb-ocp: warning: --warm-start {sol.stats['warm_start']}", file=sys.stderr)
    report = solution_report(sol, prob.evaluation_plant)
    if args.out:
        save_solution(sol, args.out)
    if args.plot:
        from ..plotting import plot_solution

        plot_solution(sol, args.plot, plant=prob.evaluation_plant)
    box = sol.checks.get("box")
    if box:  # robust over a parameter box (wb_ocp.robustness)
        from ..robustness import box_summary, format_point

        report["box"] = box_summary(sol)
    if args.json:
        print_json(report)
    elif not args.quiet:
        print_table([
            ("move", f"{prob.move.name or '-'} ({prob.move.start:g} -> {prob.move.end:g} {prob.plant.position_unit})"),
            ("front end", f"{sol.front_end} (robust {prob.robust}) on {report['plant']}"),
            ("status", sol.status),
            ("move time", fmt_ms(sol.move_time_s)),
            *([("drive rate", f"{report['drive_rate_hz']:g} Hz, {report['samples']} samples of "
                              f"{1e6 / report['drive_rate_hz']:g} us")] if report.get("samples") else []),
            ("switch times", ", ".join(f"{t * 1e3:.4f}" for t in report["switch_times_s"]) + " ms"
             if report["switch_times_s"] else "-"),
            ("peak torque", f"{sol.peak_torque_Nm:.4f}"),
            ("residual vibration", f"{report['residual_vibration_m_s2']:.3g} m/s^2 on {report['evaluation_plant']}"),
            ("solve time", f"{sol.solve_time_s:.3f} s, {sol.iterations} iterations"),
            *([("box", f"worst {box['worst_residual_m_s2']:.3g} m/s^2 <= {box['budget_m_s2']:g} at "
                       f"{format_point(box['worst_point'])}; {box['n_scenarios']} scenarios, "
                       f"{box['exchanges']} exchanges")] if box else []),
        ])
    return 0
