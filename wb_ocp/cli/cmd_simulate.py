"""``wb-ocp simulate SOLUTION``: evaluate a saved command on a plant."""

from __future__ import annotations

import argparse
import sys

from ..analysis.report import nominal_plant, solution_report
from ..analysis.vibration import DEFAULT_POSITION_TOL, check_evaluation_plant
from ..errors import ProblemError
from ..io import load_solution
from .common import add_command, add_output, check_output_paths, fmt_ms, print_json, print_table, solution_plant


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "simulate", "simulate a saved solution on a plant", __doc__, (
        "wb-ocp simulate descent.json --plant nonlinear --omega-scale 1.05 --json",
        "wb-ocp simulate descent.json --closed-loop --feedforward nonlinear",
        "wb-ocp simulate descent.json --closed-loop --servo-rate 20000 --encoder-bits 17 --delay-samples 1",
        "wb-ocp simulate descent.json --plant-file problems/machines/rehearsal.toml --log move.csv --tip-noise 0.5"))
    p.add_argument("solution", help="solution file (JSON)")
    p.add_argument("--plant", help="evaluation plant: design (default) | linear | nonlinear")
    p.add_argument("--plant-file", metavar="FILE", help="evaluation plant from a TOML [plant] table (e.g. a fitted or "
                   "rehearsal machine); --plant, --amplifier-lag and the scales then apply to it")
    p.add_argument("--amplifier-lag", action="store_true", help="add the amplifier lag to the evaluation plant")
    for k in ("omega", "zeta", "inertia", "damping"):
        p.add_argument(f"--{k}-scale", type=float, default=1.0, metavar="S", help=f"scale the plant's {k}")
    p.add_argument("--end-tol", type=float, default=DEFAULT_POSITION_TOL, metavar="FRAC",
                   help="end-position tolerance of the verdict (within_limit, at_rest), fraction of the move "
                        f"amplitude (default {DEFAULT_POSITION_TOL:g}, as export)")
    p.add_argument("--closed-loop", action="store_true", help="2-DOF closed loop: feedforward + PD on motor angle")
    p.add_argument("--feedforward", default=None, help="closed loop: linear | nonlinear (default) | none; with "
                   "--servo-rate: command (default, the drive table's samples) | none")
    p.add_argument("--gains", default="bandwidth", help="closed-loop PD gains: bandwidth (default) | thesis | "
                   "thesis-7.4 (the thesis's unitless gains, read as N*m/rad and N*m*ms/rad)")
    p.add_argument("--bandwidth", type=float, default=100.0, metavar="HZ", help="PD design bandwidth (default 100 Hz)")
    from .cmd_servo import add_servo_arguments

    add_servo_arguments(p)
    g = p.add_argument_group("synthetic log (rehearse 'wb-ocp identify')")
    g.add_argument("--log", metavar="FILE", help="write a CSV log t_s,torque_Nm,theta_rad,tip_acc_m_s2 of the "
                   "command played by a drive at --rate on this plant (1 ms at rest before, --log-after after)")
    g.add_argument("--rate", type=float, default=20000.0, metavar="HZ", help="log sample rate (default 20000)")
    g.add_argument("--log-after", type=float, default=10.0, metavar="MS",
                   help="time logged after the move (default 10 ms)")
    g.add_argument("--tip-noise", type=float, default=0.0, metavar="M_S2", help="accelerometer noise, RMS m/s^2")
    g.add_argument("--seed", type=int, default=0, help="noise seed (default 0)")
    add_output(p)
    p.set_defaults(func=run)


def evaluation_plant(sol, args: argparse.Namespace):
    plant = solution_plant(sol, args.plant, getattr(args, "plant_file", None))
    if args.amplifier_lag:
        plant = plant.with_amplifier_lag()
    scales = {f"{k}_scale": getattr(args, f"{k}_scale") for k in ("omega", "zeta", "inertia", "damping")}
    for k, v in scales.items():
        if not (v > 0 and v < float("inf")):
            raise ProblemError(f"--{k.replace('_', '-')}: must be a positive number, got {v}")
    plant = plant.scaled(**{k: v for k, v in scales.items() if v != 1.0})
    # rad and m, or another state layout, would mix in every position, error and tolerance
    return check_evaluation_plant(nominal_plant(sol), plant, "--plant-file" if args.plant_file else "--plant")


def run(args: argparse.Namespace) -> int:
    if args.log:  # before any work: not a folder or device, not an input
        check_output_paths(args, outputs=("log",), inputs=("solution", "plant_file"))
    sol = load_solution(args.solution)
    plant = evaluation_plant(sol, args)
    if args.log:  # --encoder-bits quantises the logged angle here
        return _run_log(sol, plant, args)
    if not args.closed_loop:
        from .cmd_servo import reject_servo_without_closed_loop

        reject_servo_without_closed_loop(args)
    if not (args.end_tol >= 0 and args.end_tol < float("inf")):
        raise ProblemError(f"--end-tol: must be a finite number >= 0, got {args.end_tol}")
    if args.closed_loop:
        return _run_closed_loop(sol, plant, args)
    report = solution_report(sol, plant, position_tol=args.end_tol * sol.move.amplitude)
    if not report["within_limit"]:
        print(f"wb-ocp: warning: the command is outside the limits on {plant.name}: residual "
              f"{report['residual_vibration_m_s2']:.4g} m/s^2 (limit {report['vibration_limit_m_s2']:g}), end error "
              f"{report['end_position_error']:.3g} {plant.position_unit} (tolerance {report['position_tol']:.3g}); "
              f"the design's status ({report['design_status']}) is on its design plant", file=sys.stderr)
    if args.json:
        print_json(report)
    elif not args.quiet:
        print_table([
            ("plant", plant.name),
            ("move time", fmt_ms(sol.move_time_s)),
            ("residual vibration",
             f"{report['residual_vibration_m_s2']:.4g} m/s^2 ({report['percentage_residual']:.3g} %)"),
            ("settling time", fmt_ms(report["settling_time_s"])),
            ("end error", f"{report['end_position_error']:.3g} {plant.position_unit} "
                          f"(tolerance {report['position_tol']:.3g})"),
            ("at rest", "yes" if report["at_rest"] else "NO"),
            ("within limit", "yes" if report["within_limit"] else "NO"),
            ("design status", str(report["design_status"])),
        ])
    return 0


def _run_closed_loop(sol, plant, args: argparse.Namespace) -> int:
    from ..analysis.closed_loop import FEEDFORWARDS, simulate_closed_loop
    from .cmd_servo import check_gains, check_servo_arguments, print_loop_report, run_servo

    if check_servo_arguments(args):
        return run_servo(sol, plant, args)
    args.feedforward = args.feedforward or "nonlinear"
    if args.feedforward not in FEEDFORWARDS:
        raise ProblemError(f"--feedforward: unknown {args.feedforward!r}; valid: {', '.join(FEEDFORWARDS)}")
    check_gains(args)
    report, traj, signals = simulate_closed_loop(sol, plant, args.feedforward, args.gains, args.bandwidth,
                                                 position_tol=args.end_tol * sol.move.amplitude)
    return print_loop_report(sol, report, args, [
        ("plant", f"{plant.name}, closed loop, {args.feedforward} feedforward"),
        ("PD gains", f"KP {report.kp_Nm_rad:.4g} N*m/rad, KD {report.kd_Nm_s_rad:.4g} N*m*s/rad ({report.gains})"),
        ("feedforward", f"peak {report.peak_feedforward_torque_Nm:.4g} N*m (limit {sol.move.torque_limit:.5g} N*m)"),
    ], f"{100 * report.saturated_fraction:.3g} % of the move (the feedforward alone beyond the limit: "
       f"{100 * report.feedforward_saturated_fraction:.3g} %)")


def _run_log(sol, plant, args: argparse.Namespace) -> int:
    from ..identification import synthesize_log, write_log
    if args.closed_loop:
        raise ProblemError("--log: logs the open-loop command; drop --closed-loop")
    if not 0 <= args.log_after < float("inf"):
        raise ProblemError(f"--log-after: must be >= 0 ms, got {args.log_after}")
    log = synthesize_log(sol, plant, args.rate, after_s=args.log_after * 1e-3, encoder_bits=args.encoder_bits,
                         tip_noise_m_s2=args.tip_noise, seed=args.seed)
    write_log(log, args.log)
    out = {"status": "ok", "log": str(args.log), "samples": int(log.t_s.size), "rate_hz": float(args.rate),
           "plant": plant.spec(), "encoder_bits": args.encoder_bits, "tip_noise_m_s2": args.tip_noise,
           "seed": args.seed}
    if args.json:
        print_json(out)
    elif not args.quiet:
        print_table([("log", f"{args.log}: {log.t_s.size} samples at {args.rate:g} Hz"), ("plant", plant.name)])
    return 0
