"""What a drive does with a design: exported tables and the servo loop at the drive rate (issue 10).

Two measurements on the five thesis moves (linear model, Tables 7.1/7.3):

* **Export of the continuous robust (order 1) designs** at 5, 10, 20, 50, 100 kHz, each table
  played back as the drive plays it (row k held on [k Ts, (k+1) Ts)) on the nominal design plant:
  the point-sampled table (what ``export`` wrote before issue 10) against the impulse-preserving
  one (each row = the command's mean over its period; ``wb_ocp.analysis.drive``).
* **Servo loop** (``wb_ocp.analysis.servo``) at 10 and 20 kHz for a command exact on that grid
  (the thesis's discrete least squares, section 6.3.1, at Ts = 1/rate) designed within
  ``(1 - reserve) Tm`` for reserve 0, 5, 10 %: on the design plant with an exact angle, with a
  17-bit encoder and one sample of delay, and on a 10 % heavier axis.

    python benchmarks/bench_drive_table.py

writes ``benchmarks/results/drive_table.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path
from typing import Any

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")

sys.path.insert(0, str(Path(__file__).resolve().parent))
ROOT = Path(__file__).resolve().parent.parent
MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]
EXPORT_RATES = [5000.0, 10000.0, 20000.0, 50000.0, 100000.0]
SERVO_RATES = [10000.0, 20000.0]
RESERVES = [0.0, 0.05, 0.1]
SERVO_CASES = [("exact angle", {}, {}), ("17-bit, 1 delay", {"encoder_bits": 17, "delay_samples": 1}, {}),
               ("J +10 %", {}, {"inertia_scale": 1.1})]


def export_rows(name: str) -> list[dict[str, Any]]:
    import numpy as np

    from wb_ocp.analysis.drive import DriveTable, drive_table, play_table
    from wb_ocp.design import solve_problem
    from wb_ocp.io import load_problem

    prob = load_problem(ROOT / "problems" / "thesis" / f"{name}.toml")
    sol = solve_problem(prob)
    out = []
    for rate in EXPORT_RATES:
        table = drive_table(sol, rate)
        v = play_table(table, sol)
        point = DriveTable(rate, sol.command.torque(np.arange(table.rows) / rate), table.hold_after,
                           table.hold_before, True)
        p = play_table(point, sol)
        out.append({"move": name, "rate_hz": rate, "design_move_time_s": sol.move_time_s, "rows": table.rows,
                    "impulse": v.to_dict(), "point": p.to_dict()})
    return out


def servo_rows(name: str) -> list[dict[str, Any]]:
    from wb_ocp.analysis.servo import simulate_servo
    from wb_ocp.baselines.pao_lsq import solve_lsq
    from wb_ocp.io import load_problem
    from wb_ocp.plants import from_spec
    from wb_ocp.solution import Solution

    prob = load_problem(ROOT / "problems" / "thesis" / f"{name}.toml")
    out = []
    for rate in SERVO_RATES:
        for reserve in RESERVES:
            move = prob.move.replace(drive_rate_hz=rate, torque_reserve=reserve)
            lsq = solve_lsq(prob.plant, move.start, move.end, move.design_torque_limit, 1.0 / rate)
            sol = Solution("optimal", lsq.command, move, prob.plant.spec(), "pao-lsq")
            for label, kw, scales in SERVO_CASES:
                plant = from_spec({**sol.plant_spec, **scales})
                rep, _, _ = simulate_servo(sol, plant, rate, **kw)
                out.append({"move": name, "rate_hz": rate, "reserve": reserve, "case": label,
                            "move_time_s": lsq.move_time_s, **rep.to_dict()})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--name", default="drive_table")
    args = ap.parse_args(argv)
    from _common import environment, markdown_table, write_results

    export, servo = [], []
    for name in MOVES:
        print(f"{name} ...", file=sys.stderr, flush=True)
        export += export_rows(name)
        servo += servo_rows(name)

    def g(v: float) -> str:
        return f"{v:.3g}" if math.isfinite(v) else str(v)

    erows = [[r["move"], f"{r['rate_hz'] / 1e3:g}", r["rows"], g(r["point"]["residual_vibration_m_s2"]),
              g(r["point"]["end_velocity"]), g(r["impulse"]["residual_vibration_m_s2"]),
              g(r["impulse"]["end_velocity"]), g(r["impulse"]["end_position_error"]),
              "yes" if r["impulse"]["within_limit"] else "**no**"] for r in export]
    srows = [[r["move"], f"{r['rate_hz'] / 1e3:g}", f"{100 * r['reserve']:g}", f"{1e3 * r['move_time_s']:.2f}",
              r["case"], g(r["residual_vibration_m_s2"]), f"{100 * r['saturated_fraction']:.3g}",
              g(r["peak_pd_torque_Nm"]), g(r["rms_pd_torque_Nm"]), "yes" if r["within_limit"] else "**no**"]
             for r in servo]
    env = environment()
    md = ("# From a design to a drive: exported tables and the servo loop\n\n"
          f"`python benchmarks/bench_drive_table.py` ({env['date_utc']}). Limit 10 m/s^2 (SPEC 4).\n\n"
          "## Export of the continuous robust (r = 1) designs, played as the drive plays them\n\n"
          "Nominal design plant (linear model, no robust copies), scipy DOP853. *point*: row k = u(k Ts) (the "
          "export before issue 10); *impulse*: row k = mean of u over [k Ts, (k+1) Ts) (now). Velocities in rad/s, "
          "end error in rad; within = residual <= 10 m/s^2 and |end error| <= 1e-4 x amplitude.\n\n"
          + markdown_table(["move", "kHz", "rows", "point: residual (m/s^2)", "point: end speed",
                            "impulse: residual (m/s^2)", "impulse: end speed", "impulse: end error", "within"],
                           erows)
          + "\n## Servo loop at the drive rate (command exact on the grid: discrete least squares)\n\n"
          "PD critically damped at 100 Hz, the table as feedforward, saturation at the full Tm = 1.6949 N*m; the "
          "design keeps `reserve` of Tm out. Saturated = % of the move's samples where the demand exceeds Tm. "
          "within = residual <= 10 m/s^2 and no saturated sample.\n\n"
          + markdown_table(["move", "kHz", "reserve (%)", "move (ms)", "case", "residual (m/s^2)", "saturated (%)",
                            "PD peak (N*m)", "PD rms (N*m)", "within"], srows)
          + "\nThe feedback torque is not shaped: on the heavier axis it excites the flexible mode even where "
          "nothing saturates, so the reserve removes the saturation but not all of the ringing; robustness to "
          "model errors is the design's job (robust order, parameter box), not the PD's.\n")
    j, m = write_results(args.name, {"environment": env, "export": export, "servo": servo}, md)
    print(md)
    print(f"wrote {j} and {m}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
