"""``wb-ocp sensitivity SOLUTION``: residual vibration of a saved command under plant-parameter errors.

The percentage residual vibration (100 x max |tip acceleration| after the move / max during it)
is computed over a range of actual / model values of omega or zeta; the insensitivity is the width
of the range where it stays below 1 % (and 5, 10, 15, 20 %). ``--json`` prints these numbers;
``--curve`` adds the curve itself (two arrays of ``--points`` numbers each).
"""

from __future__ import annotations

import argparse
import time

from ..errors import ProblemError
from ..io import load_solution
from .common import add_command, add_output, check_output_paths, print_json, print_table, solution_plant


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "sensitivity", "percentage residual vibration vs omega or zeta error; insensitivity",
                    __doc__, ("wb-ocp sensitivity descent.json --range 0.8:1.2 --plot sens.png",
                              "wb-ocp sensitivity descent.json --parameter zeta --json",
                              "wb-ocp sensitivity descent.json --points 200 --json --curve > curve.json"))
    p.add_argument("solution", help="solution file (JSON)")
    p.add_argument("--parameter", default="omega", choices=("omega", "zeta"),
                   help="swept parameter, as actual / model (default omega)")
    p.add_argument("--range", metavar="LO:HI",
                   help="sweep range of actual / model (default 0.7:1.3 omega, 0.25:4 zeta)")
    p.add_argument("--points", type=int, metavar="N", help="number of points (default 1000; 41 on the nonlinear plant)")
    p.add_argument("--plant", default="design", help="evaluation plant: design (default) | linear | nonlinear")
    p.add_argument("--plot", metavar="FILE", help="save the curve (PNG/PDF/SVG)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--curve", action="store_true", help="--json: include the curve arrays ratio and "
                   "percentage_residual (one number per point; left out by default)")
    g.add_argument("--no-curve", action="store_true", help=argparse.SUPPRESS)  # the default now; kept for old scripts
    add_output(p)
    p.set_defaults(func=run)


def parse_range(text: str | None) -> tuple[float, float] | None:
    """``"LO:HI"`` -> ``(LO, HI)``; ``None`` passes through."""
    if text is None:
        return None
    try:
        lo, hi = (float(v) for v in text.split(":"))
    except ValueError:
        raise ProblemError(f"--range: expected LO:HI (e.g. 0.8:1.2), got {text!r}") from None
    return lo, hi


def run(args: argparse.Namespace) -> int:
    from ..analysis.sensitivity import sensitivity_curve

    check_output_paths(args)
    sol = load_solution(args.solution)
    rng = parse_range(args.range)
    plant = solution_plant(sol, args.plant)
    t0 = time.perf_counter()
    curve = sensitivity_curve(sol, plant, args.parameter, rng, args.points)
    elapsed = time.perf_counter() - t0
    if args.plot:
        curve.plot(args.plot, label=f"{sol.front_end} ({sol.move.name or 'move'})")
    out = {"front_end": sol.front_end, "move": sol.move.name, "move_time_s": sol.move_time_s,
           "evaluation_plant": plant.spec().get("kind"), **curve.to_dict(curve=args.curve),
           "elapsed_s": elapsed}
    if args.json:
        print_json(out)
    elif not args.quiet:
        print_table([
            ("command", f"{sol.front_end}, {sol.move_time_s * 1e3:.4f} ms"),
            ("swept", f"{args.parameter} actual/model {curve.ratio[0]:g} .. {curve.ratio[-1]:g}, "
                      f"{curve.ratio.size} points"),
            ("insensitivity (1 %)", f"{curve.insensitivity_1pct:.4f}"),
            *[(f"width at {k} %", f"{v:.4f}") for k, v in curve.by_level().items()],
            ("time", f"{elapsed:.3f} s ({curve.method})"),
        ])
    return 0
