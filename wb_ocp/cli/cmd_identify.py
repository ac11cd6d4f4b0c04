"""``wb-ocp identify LOG.csv``: fit the plant's omega, zeta, J, b (or any machine parameter) to a logged move.

The log is a CSV with columns ``t_s, torque_Nm, theta_rad, tip_acc_m_s2`` (``--columns`` maps
other names; the encoder or the accelerometer may be missing). It starts at rest, holding its
first angle. ``--out fitted.toml`` writes a ``[plant]`` table that every command taking a
problem file accepts as ``--plant-file fitted.toml``.
"""

from __future__ import annotations

import argparse
import math
import sys

from .common import add_command, add_output, check_output_paths, print_json, print_table

PLANT_CHOICES = {"wire-bonder-nonlinear": "wire-bonder-nonlinear", "nonlinear": "wire-bonder-nonlinear",
                 "wire-bonder-linear": "wire-bonder-linear", "linear": "wire-bonder-linear", "lti": "lti"}


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "identify", "fit the plant's parameters to a logged move", __doc__, (
        "wb-ocp identify move.csv --out fitted.toml --plot fit.png",
        "wb-ocp identify move.csv --plant wire-bonder-linear --inertia-factor 1.08 --amplifier-lag --json",
        "wb-ocp identify log.csv --columns t_s=time,theta_rad=enc --fit omega,zeta,J,b,tau --amplifier-lag"))
    p.add_argument("log", help="CSV log of one move")
    p.add_argument("--plant", help="model structure: wire-bonder-nonlinear (default) | wire-bonder-linear | lti "
                   "(default: the kind of --plant-file)")
    p.add_argument("--plant-file", metavar="FILE", help="start values: a TOML file with a [plant] table "
                   "(default: the thesis machine)")
    p.add_argument("--amplifier-lag", action="store_true", help="the model includes the amplifier lag 1/(tau s + 1)")
    p.add_argument("--inertia-factor", type=float, metavar="F",
                   help="linear model: J_eff / J (default 1.6 or the file's)")
    p.add_argument("--fit", default="omega,zeta,J,b", metavar="NAMES",
                   help="free parameters, comma-separated (default omega,zeta,J,b; also mP, tau, ...; "
                        "lti: A[i][j], B[i])")
    p.add_argument("--columns", metavar="MAP", help="column names of the log, e.g. t_s=time,theta_rad=enc")
    p.add_argument("--noise", metavar="theta=RAD,tip=M_S2", help="RMS noise per channel (default: estimated)")
    p.add_argument("--start-angle", type=float, metavar="DEG", default=0.0,
                   help="start angle (deg) for a log without an encoder")
    p.add_argument("--out", metavar="FILE", help="write the fitted [plant] table (TOML)")
    p.add_argument("--plot", metavar="FILE", help="figure: measured vs fitted, both channels, and the residuals")
    add_output(p)
    p.set_defaults(func=run)


def start_plant(args: argparse.Namespace):
    """The model structure and start values from ``--plant``, ``--plant-file``, ``--amplifier-lag``."""
    from ..errors import ProblemError
    from ..io import read_plant_file
    from ..plants import LinearWireBonder, NonlinearWireBonder

    plant = read_plant_file(args.plant_file) if args.plant_file else None
    kind = None
    if args.plant:
        if args.plant not in PLANT_CHOICES:
            raise ProblemError(f"--plant: unknown plant {args.plant!r}; valid: wire-bonder-nonlinear, "
                               "wire-bonder-linear, lti")
        kind = PLANT_CHOICES[args.plant]
    if plant is None:
        if kind == "lti":
            raise ProblemError("--plant lti: give the start matrices with --plant-file (a [plant] table of kind lti)")
        plant = LinearWireBonder() if kind == "wire-bonder-linear" else NonlinearWireBonder()
    elif kind is not None and kind != plant.kind:
        from ..plants import convert

        plant = convert(plant, kind)
    if args.inertia_factor is not None:
        if not isinstance(plant, LinearWireBonder):
            raise ProblemError("--inertia-factor: only for the linear model (--plant wire-bonder-linear)")
        plant = LinearWireBonder(plant.params, args.inertia_factor, plant.amplifier_lag, **plant.scales)
    if args.amplifier_lag:
        plant = plant.with_amplifier_lag()
    return plant


def run(args: argparse.Namespace) -> int:
    from ..identification import identify, read_log
    from ..io import write_atomic

    check_output_paths(args)
    log = read_log(args.log, args.columns)
    plant = start_plant(args)
    if not math.isfinite(args.start_angle):
        from ..errors import ProblemError

        raise ProblemError(f"--start-angle: must be finite, got {args.start_angle}")
    result = identify(log, plant, args.fit, noise=args.noise, theta0=math.radians(args.start_angle))
    if args.plot:
        from ..plotting import plot_identification

        plot_identification(result.log.t_s, result.log.theta_rad, result.log.tip_acc_m_s2, result.fitted, args.plot,
                            title=f"identify {', '.join(result.names)} on {result.plant.name}")
    if args.out:
        write_atomic(args.out, result.to_toml())
    for w in result.warnings:
        print(f"wb-ocp: warning: {w}", file=sys.stderr)
    if args.json:
        print_json(result.to_dict())
    elif not args.quiet:
        rows = [("plant", f"{result.plant.name} ({log.t_s.size} samples at {log.rate_hz:.0f} Hz)"),
                ("status", f"{result.status} ({result.iterations} Gauss-Newton iterations, {result.passes} passes, "
                           f"{result.fit_time_s:.2f} s)")]
        for n, e, s, (a, b), ok in zip(result.names, result.estimate, result.start, result.interval95,
                                       result.identifiable):
            rows.append((n, f"{e:.6g}  (x{e / s:.4f} of start; 95 %: {a:.6g} .. {b:.6g})"
                            + ("" if ok else "  NOT IDENTIFIABLE")))
        for c, v in result.rms.items():
            unit = "rad" if c == "theta" else "m/s^2"
            rows.append((f"residual rms {c}", f"{v:.3g} {unit} (noise {result.noise[c]:.3g})"))
        print_table(rows)
    return 0
