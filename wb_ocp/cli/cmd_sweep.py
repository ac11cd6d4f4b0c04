"""``wb-ocp sweep PROBLEM --param NAME=START:STOP:COUNT``: one solve per parameter value, in parallel.

Neighbouring values warm-start each other (the values are cut into one contiguous chunk per
worker). Local process pool by default; ``--scheduler ADDRESS`` runs on a Dask distributed
cluster (``pip install 'wb-ocp[dask]'``). Sweepable: omega_scale, zeta_scale, inertia_scale,
damping_scale, start, end (in the problem's [move] unit), torque_limit. Exit 1 if any value failed.
"""

from __future__ import annotations

import argparse
import json

from .common import (
    add_command,
    add_drive_rate,
    add_output,
    add_plant_file,
    check_output_paths,
    drive_rate_of,
    fmt_ms,
    print_json,
    print_table,
    show_progress,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "sweep", "solve a move for a range of one parameter (process pool or Dask)", __doc__, (
        "wb-ocp sweep problems/thesis/ascent_clamp.toml --param omega_scale=0.95:1.05:5 --workers 2 --json",
        "wb-ocp sweep problems/thesis/ascent_clamp.toml --param torque_limit=1.5:1.7:5 --plot sweep.png",
        "wb-ocp sweep problems/thesis/ascent_clamp.toml --param end=5:15:11 --scheduler tcp://127.0.0.1:8786"))
    p.add_argument("problem", help="TOML problem file (a single [move])")
    p.add_argument("--param", required=True, metavar="NAME=START:STOP:COUNT",
                   help="parameter and evenly spaced values, e.g. omega_scale=0.9:1.1:5")
    p.add_argument("--workers", type=int, metavar="N", help="parallel chains (default: CPU count)")
    p.add_argument("--scheduler", metavar="ADDRESS", help="Dask scheduler address, e.g. tcp://127.0.0.1:8786")
    p.add_argument("--out", metavar="FILE", help="write the results (JSON) when the sweep is complete")
    p.add_argument("--plot", metavar="FILE", help="save move time and residual vibration vs the parameter")
    add_drive_rate(p)
    add_plant_file(p)
    add_output(p)
    p.set_defaults(func=run)


def sweep_axis_label(name: str, position_unit: str | None, input_unit: str) -> str:
    """The swept parameter with its unit: scales are actual / model, start/end in the [move] unit, the
    input limit in the plant's input unit (N·m, or N for a force-driven plant)."""
    if name.endswith("_scale"):
        return f"{name} (actual / model)"
    if name in ("start", "end") and position_unit:
        return f"{name} ({position_unit})"
    if name == "torque_limit":
        return f"torque_limit ({'N·m' if input_unit == 'N*m' else input_unit})"
    return name


def run(args: argparse.Namespace) -> int:
    from ..errors import ProblemError
    from ..sweep import parse_param, sweep

    check_output_paths(args)
    name, values = parse_param(args.param)
    if args.workers is not None and args.workers < 1:
        raise ProblemError(f"--workers: must be an integer >= 1, got {args.workers}")
    result = sweep(args.problem, name, values, workers=args.workers, scheduler=args.scheduler,
                   progress=show_progress(args), drive_rate_hz=drive_rate_of(args),
                   plant_file=args.plant_file)
    if args.out:
        from ..io import write_atomic

        write_atomic(args.out, json.dumps(result, indent=1, default=float) + "\n")
    if args.plot:
        from ..plotting import plot_curves
        from ..sweep import sweep_curves

        x, curves = sweep_curves(result)
        from ..io import load_problem

        label = sweep_axis_label(name, result.get("unit"), load_problem(args.problem, args.plant_file).plant.input_unit)
        plot_curves(x, curves, args.plot, xlabel=label, ylabel="move time (ms)",
                    title=f"sweep of {name}")
    if args.json:
        print_json(result)
    elif not args.quiet:
        rows = [(f"{name} = {r['value']:g}", f"{r.get('status')}: " + (
            fmt_ms(r["move_time_s"]) + f", residual {r['residual_vibration_m_s2']:.3g} m/s^2"
            if r.get("status") != "failed" else r.get("error", ""))) for r in result["results"]]
        print_table(rows + [("wall time", f"{result['wall_time_s']:.2f} s on {result['workers']} workers")])
    return 1 if result["failed"] else 0
