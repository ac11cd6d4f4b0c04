"""``wb-ocp export SOLUTION --csv FILE [--rate HZ] [--resample]``: the torque table a drive plays.

CSV header ``t_s,torque_Nm`` (``t_s,force_N`` for a force-driven plant; ``--reference`` adds
``position_ref_<unit>,velocity_ref_<unit>_s``, the design plant's response at ``t_s``). Row k is
``t_k = k/rate`` and the input the drive holds on [t_k, t_k + 1/rate). After the last row
(from rows/rate on) the drive holds ``hold_after``: the gravity torque on the nonlinear plant,
0 on the linear model (printed, and in ``--json``).

A solution designed at a drive rate exports exactly its designed samples at that rate (the
default rate); another ``--rate`` needs ``--resample``. A continuous design, or ``--resample``,
gives an impulse-preserving resample: each row is the mean of the command over its period (the
last row averages the command's tail with ``hold_after``). Every table is played back as the
drive plays it on the nominal design plant (scipy DOP853) and judged itself: ``--json`` prints
rows, rate_hz, hold_after, move_time_s, residual_vibration_m_s2, end_position_error, at_rest,
within_limit. A table outside the limits is still written, with a warning on stderr.
"""

from __future__ import annotations

import argparse
import sys

from ..analysis.drive import DEFAULT_POSITION_TOL, drive_table, play_table
from ..errors import ProblemError
from ..io import export_csv, load_solution
from .common import add_command, check_output_paths, print_json, stdout


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "export", "export a solution's torque table (CSV) for a drive", __doc__, (
        "wb-ocp export d10k.json --csv d10k.csv --json",
        "wb-ocp export clamp_nl.json --csv clamp.csv --rate 20000 --reference",
        "wb-ocp export d10k.json --csv d20k.csv --rate 20000 --resample"))
    p.add_argument("solution", help="solution file (JSON)")
    p.add_argument("--csv", required=True, metavar="FILE", help="output CSV file")
    p.add_argument("--rate", type=float, metavar="HZ",
                   help="drive rate (samples per second); default the solution's design rate")
    p.add_argument("--resample", action="store_true",
                   help="allow a --rate other than the design rate (impulse-preserving resample, re-judged)")
    p.add_argument("--end-tol", type=float, default=DEFAULT_POSITION_TOL, metavar="FRAC",
                   help="end-position tolerance of the verdict, fraction of the move amplitude")
    p.add_argument("--reference", action="store_true", help="add reference position and velocity columns")
    p.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    if args.rate is not None and not (args.rate > 0 and args.rate < float("inf")):
        raise ProblemError(f"--rate: must be a positive number of Hz, got {args.rate}")
    if not (args.end_tol >= 0 and args.end_tol < float("inf")):
        raise ProblemError(f"--end-tol: must be a finite number >= 0, got {args.end_tol}")
    check_output_paths(args, outputs=("csv",))
    sol = load_solution(args.solution)
    table = drive_table(sol, args.rate, resample=args.resample, key="--rate")
    verdict = play_table(table, sol, position_tol=args.end_tol * sol.move.amplitude)
    path = export_csv(sol, args.csv, table=table, reference=args.reference)
    info = {"csv": str(path), **verdict.to_dict(), "hold_torque_after_Nm": table.hold_after,
            "design_move_time_s": sol.move_time_s}
    if not verdict.within_limit:
        print(f"wb-ocp: warning: the table at {table.rate_hz:g} Hz is outside the limits as the drive plays it: "
              f"residual {verdict.residual_vibration_m_s2:.4g} m/s^2 (limit {verdict.vibration_limit_m_s2:g}), "
              f"end error {verdict.end_position_error:.3g} (tolerance {verdict.position_tol:.3g}); "
              + ("design at this drive rate (drive_rate_hz)" if sol.move.drive_rate_hz is None
                 else "export at the design rate"), file=sys.stderr)
    if args.json:
        print_json(info)
    else:
        state = "within the limits" if verdict.within_limit else "OUTSIDE the limits"
        print(f"wrote {table.rows} rows at {table.rate_hz:g} Hz to {path} "
              f"({'resampled' if table.resampled else 'the designed samples'}; {state}: residual "
              f"{verdict.residual_vibration_m_s2:.4g} m/s^2, end error {verdict.end_position_error:.3g}); "
              f"after the last row hold {table.hold_after:.6g}", file=stdout())
    return 0
