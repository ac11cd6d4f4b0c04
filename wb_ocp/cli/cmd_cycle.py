"""``wb-ocp cycle PROBLEM``: design every move of a bond cycle and report the cycle time.

Cycle time = sum of move times + sum of settling times (on the evaluation plant) + dwell.
Each move's solution file is written into ``--out DIR`` as ``<index>_<name>.json``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from .common import (
    add_command,
    add_output,
    add_problem_overrides,
    fmt_ms,
    print_json,
    print_table,
    problem_with_overrides,
)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "cycle", "design a bond cycle (all moves) and its cycle time", __doc__, (
        "wb-ocp cycle problems/bond_cycle.toml --out cycle_solutions/ --plot cycle.png",
        "wb-ocp cycle problems/bond_cycle.toml --plant linear --json > cycle.json",
        "wb-ocp cycle problems/bond_cycle.toml --warm-start cycle_solutions/ --quiet"))
    p.add_argument("problem", help="TOML problem file with a [cycle] table")
    add_problem_overrides(p)
    p.add_argument("--out", metavar="DIR", help="write each move's solution file into DIR")
    p.add_argument("--plot", metavar="FILE", help="save a figure of each move's torque and tip acceleration, one "
                   "column per move (PNG/PDF/SVG)")
    p.add_argument("--threads", type=int, metavar="N", help="moves designed at once, in threads of this process "
                   "(default: one per core for bang-bang moves without a box or scenarios, else 1; the designs are "
                   "the same)")
    p.add_argument("--workers", metavar="N", help="moves designed at once in N worker processes, or 'auto' (a pool "
                   "only on idle cores, for non-LTI moves); default 1: this process, --threads. A box cycle gains from "
                   "processes, not threads (problems/bond_cycle_box.toml, compiled: 10-12 s in two processes, "
                   "15 s in one)")
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..cycle import solve_cycle
    from ..errors import ProblemError
    from ..parallel import progress_bar
    from ..robustness import format_point
    from .common import check_output_paths, show_progress

    # --out is a folder here: check --plot as the other commands do, and that --out is not a file
    check_output_paths(argparse.Namespace(plot=args.plot))
    if args.threads is not None and args.threads < 1:
        raise ProblemError(f"--threads: must be an integer >= 1, got {args.threads}")
    workers: int | str = 1
    if args.workers is not None:
        if args.workers != "auto" and not (args.workers.isdigit() and 1 <= int(args.workers) <= 64):
            raise ProblemError(f"--workers: must be an integer in 1..64 or 'auto', got {args.workers!r}")
        workers = args.workers if args.workers == "auto" else int(args.workers)
        if args.threads is not None and args.threads > 1 and workers != 1:
            raise ProblemError("--workers and --threads: give one of them (threads run inside one process)")
    if args.out and Path(args.out).exists() and not Path(args.out).is_dir():
        raise ProblemError(f"--out: {args.out} is a file; give a folder for the move solution files")
    t0 = time.perf_counter()
    prob = problem_with_overrides(args)
    if prob.cycle is None:
        raise ProblemError(f"{args.problem}: [cycle]: missing table (use 'wb-ocp solve' for a single move)")
    if args.out:  # each move's file <index>_<name>.json: not an input, not a device (names are plain stems)
        for i, m in enumerate(prob.cycle.moves, 1):
            name = f"{i}_{m.name or f'move{i}'}.json"  # CycleMove.file_name
            check_output_paths(argparse.Namespace(out=str(Path(args.out) / name), problem=args.problem,
                                                  plant_file=args.plant_file))
    n = len(prob.cycle.moves)
    bar = progress_bar(n, "cycle", disable=not show_progress(args))

    def on_move(i: int, total: int, cm) -> None:
        bar.set_postfix_str(f"{cm.name} {cm.move_time_s * 1e3:.3f} ms")
        bar.update(1)

    plants = None
    if args.plant:  # per-move conversion: the linear model takes each move's averaged inertia
        from ..cycle import cycle_plants
        from ..io import load_problem

        plants = cycle_plants(load_problem(args.problem, args.plant_file).plant, prob.cycle, args.plant)
    try:
        result = solve_cycle(prob, plants=plants, warm_start=args.warm_start, progress=on_move, workers=workers,
                             threads="auto" if args.threads is None else args.threads)
    finally:
        bar.close()
    result.solve_time_s = time.perf_counter() - t0
    if args.out:
        result.save(args.out)
    if args.plot:
        from ..plotting import plot_trajectories

        plot_trajectories(result.trajectories(), args.plot, limit=prob.cycle.moves[0].vibration_limit,
                          layout="columns",
                          title=f"cycle {result.cycle_time_s * 1e3:.2f} ms on {result.evaluation_plant.name}")
    out = result.to_dict()
    if args.json:
        print_json(out)
    elif not args.quiet:
        print_table([
            *[(f"{m['index']} {m['move']}", f"{fmt_ms(m['move_time_s'])}, residual {m['residual_vibration_m_s2']:.3g}"
               f" m/s^2, settling {fmt_ms(m['settling_time_s'])}") for m in out["moves"]],
            ("moves", fmt_ms(out["move_time_total_s"])),
            ("settling", fmt_ms(out["settling_time_total_s"])),
            ("dwell", fmt_ms(out["dwell_total_s"])),
            ("cycle time", f"{fmt_ms(out['cycle_time_s'])} on {out['evaluation_plant']}"),
            *[(f"{m['index']} box", f"worst {m['box']['worst_residual_m_s2']:.3g} m/s^2 at "
               f"{format_point(m['box']['worst_point'])}; {m['box']['n_scenarios']} scenarios, "
               f"{m['box']['exchanges']} exchanges") for m in out["moves"] if m.get("box")],
        ])
    return 0
