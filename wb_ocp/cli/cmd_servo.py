"""``wb-ocp simulate SOL --closed-loop --servo-rate HZ``: the discrete servo loop (options of
``simulate``; the numerics are :mod:`wb_ocp.analysis.servo`). No numerics here."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import ProblemError
from .common import fmt_ms, print_json, print_table

SERVO_OPTIONS = ("servo_rate", "ki", "encoder_bits", "delay_samples")


def add_servo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--servo-rate", type=float, metavar="HZ",
                   help="closed loop in discrete time at this rate: PD (PID with --ki) on the sampled motor angle, "
                        "the drive table as feedforward, saturation at the full torque_limit")
    p.add_argument("--ki", type=float, metavar="KI", help="servo loop: integral gain, N*m/(rad*s) (default 0: PD)")
    p.add_argument("--encoder-bits", type=int, metavar="N",
                   help="encoder with 2^N counts per revolution (servo loop, and the angle of a --log)")
    p.add_argument("--delay-samples", type=int, metavar="D", help="servo loop: 0 (default) or 1 sample of "
                   "computation delay on the feedback")


def reject_servo_without_closed_loop(args: argparse.Namespace) -> None:
    for k in SERVO_OPTIONS:
        if getattr(args, k, None) is not None:
            raise ProblemError(f"--{k.replace('_', '-')}: needs --closed-loop")


def check_servo_arguments(args: argparse.Namespace) -> bool:
    """True if the discrete servo loop was asked for; servo-only options without ``--servo-rate``
    are refused. Their values are checked by :func:`~wb_ocp.analysis.servo.simulate_servo` (see :func:`run_servo`)."""
    if args.servo_rate is None:
        for k in SERVO_OPTIONS[1:]:
            if getattr(args, k) is not None:
                raise ProblemError(f"--{k.replace('_', '-')}: needs --servo-rate")
        return False
    if args.feedforward not in (None, "command", "none"):
        raise ProblemError(f"--feedforward: {args.feedforward!r} is not a servo-loop feedforward; valid with "
                           "--servo-rate: command (the drive table's samples), none")
    return True


def warn_closed_loop(report: dict[str, Any]) -> None:
    """One warning line on stderr if a closed-loop run rings above the limit or saturates."""
    if report["within_limit"]:
        return
    why = []
    if report["residual_vibration_m_s2"] > report["vibration_limit_m_s2"]:
        why.append(f"residual {report['residual_vibration_m_s2']:.4g} m/s^2 > limit {report['vibration_limit_m_s2']:g}")
    if abs(report["end_position_error"]) > report["position_tol"]:
        why.append(f"end error {report['end_position_error']:.3g} > tolerance {report['position_tol']:.3g}")
    if report["saturated_fraction"] > 0 or report.get("saturated_samples", 0) > 0:
        n = report.get("saturated_samples")
        why.append(f"the actuator saturates ({100 * report['saturated_fraction']:.3g} % of the move"
                   + (f", {n} servo samples in all)" if n is not None else ")"))
    if report.get("feedforward_saturated_fraction", 0) > 0:
        why.append(f"the feedforward alone exceeds the torque limit during "
                   f"{100 * report['feedforward_saturated_fraction']:.3g} % of the move (peak "
                   f"{report['peak_feedforward_torque_Nm']:.4g} N*m)")
    print(f"wb-ocp: warning: closed loop outside the limits: {'; '.join(why)}", file=sys.stderr)


def check_gains(args: argparse.Namespace) -> None:
    from ..analysis.closed_loop import GAIN_SETS

    if args.gains not in GAIN_SETS:
        raise ProblemError(f"--gains: unknown {args.gains!r}; valid: {', '.join(GAIN_SETS)}")


def print_loop_report(sol: Any, report: Any, args: argparse.Namespace, head: list[tuple[str, str]],
                      saturated: str) -> int:
    """Warn, then print a closed-loop report (continuous or servo) as JSON or as a table under ``head``."""
    cl = report.to_dict()
    warn_closed_loop(cl)
    if args.json:
        print_json({**sol.summary(), **cl, "plant": sol.summary()["plant"], "evaluation_plant": cl["plant"],
                    "closed_loop": True})
    elif not args.quiet:
        print_table([
            *head,
            ("residual vibration", f"{report.residual_vibration_m_s2:.4g} m/s^2 ({report.percentage_residual:.3g} %)"),
            ("settling time", fmt_ms(report.settling_time_s)),
            ("tracking error", f"max {report.max_tracking_error_rad:.3g} rad, "
                               f"end {report.end_tracking_error_rad:.3g} rad"),
            ("PD effort", f"peak {report.peak_pd_torque_Nm:.4g} N*m, rms {report.rms_pd_torque_Nm:.4g} N*m"),
            ("saturated", saturated),
            ("end error", f"{report.end_position_error:.3g} (tolerance {report.position_tol:.3g}), end velocity "
                          f"{report.end_velocity:.3g}/s (tolerance {report.velocity_tol:.3g}/s)"),
            ("at rest", "yes" if report.at_rest else "NO"),
            ("within limit", "yes" if report.within_limit else "NO"),
        ])
    return 0


def run_servo(sol: Any, plant: Any, args: argparse.Namespace) -> int:
    from ..analysis.servo import simulate_servo

    check_gains(args)
    try:
        report, _, _ = simulate_servo(sol, plant, args.servo_rate, gains=args.gains, bandwidth_hz=args.bandwidth,
                                      ki=args.ki or 0.0, encoder_bits=args.encoder_bits,
                                      delay_samples=args.delay_samples or 0, feedforward=args.feedforward or "command",
                                      position_tol=args.end_tol * sol.move.amplitude)
    except ProblemError as exc:  # the servo options' errors name the CLI option
        key, _, rest = str(exc).partition(":")
        if key in SERVO_OPTIONS:
            raise ProblemError(f"--{key.replace('_', '-')}:{rest}") from None
        raise
    enc = f"{report.encoder_bits}-bit encoder" if report.encoder_bits else "exact angle"
    return print_loop_report(sol, report, args, [
        ("plant", f"{plant.name}, servo loop at {report.servo_rate_hz:g} Hz, {report.feedforward} feedforward"
                  + (" (resampled table)" if report.feedforward_resampled else "")),
        ("controller", f"KP {report.kp_Nm_rad:.4g} N*m/rad, KD {report.kd_Nm_s_rad:.4g} N*m*s/rad, "
                       f"KI {report.ki_Nm_rad_s:.4g} N*m/(rad*s) ({report.gains}); {enc}, "
                       f"{report.delay_samples} sample(s) delay"),
        ("torque", f"limit {report.torque_limit_Nm:.5g} N*m, design {report.design_torque_limit_Nm:.5g} N*m, "
                   f"peak {report.peak_torque_Nm:.5g} N*m"),
    ], f"{100 * report.saturated_fraction:.3g} % of the move ({report.saturated_samples} samples)")
