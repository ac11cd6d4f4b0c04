"""``wb-ocp demo``: the user's main job on the built-in thesis machine.

Designs the bond cycle of ``problems/bond_cycle.toml`` (thesis section 3.1.1, Tables 7.6, 7.7) two
ways and judges both on the nonlinear plant with the amplifier lag:

1. **the thesis's way**: robust (order 1) bang-bang on the linear model, one Table 7.3 inertia
   factor per move (1.08, 1.15, 1.15, 1.6, 1.5), no amplifier lag, no gravity (evaluated with
   the gravity torque added along the planned angle, :func:`wb_ocp.cycle.gravity_compensated`);
2. **in the loop**: bang-bang on the nonlinear slider-crank plant with the amplifier lag, robust
   order 2 (insensitive to omega errors; checked over omega +-5 %), as the problem file says.

A third row, **robust over a box** (``problems/bond_cycle_box.toml``: the same machine, every move within
the limit over omega +-5 %, J +-10 %, b +-10 % by scenario exchange, :mod:`wb_ocp.robustness`), is shown
when its cycle is shorter than robust order 2's (``box=False``, ``wb-ocp demo --no-box``: not designed).
The demo compiles the drive-rate NLP's derivative blocks to C (:func:`wb_ocp.ocp.cache.compiling_by_default`:
once per machine, a few seconds per plant family; the box exchange runs ~4x faster) unless
``WB_OCP_COMPILE`` is set.

It prints the cycle times beside the thesis's Table 7.6/7.7 and saves the solutions and
figures (torque profiles, tip acceleration with the 10 m/s^2 band, a cycle timeline) into a
folder. ``fast=True`` uses a coarser transcription (the CI test; same code path).

Both designs are made for a drive: on its sample grid at ``drive_rate_hz`` (default
:data:`DEFAULT_DRIVE_RATE_HZ`, 20 kHz, unless the problem file's ``[move] drive_rate_hz`` says
otherwise; :mod:`wb_ocp.front_ends.bang_bang.sampled`). The table gives the cycle time at that rate and the cost of
sampling: the sum of the sampled move times minus the sum of the continuous optima that seeded them.
The "servo" columns run each design in the discrete 2-DOF servo loop at the same rate on the
evaluation plant (:func:`wb_ocp.analysis.servo.simulate_servo`: PD at the default bandwidth, a
:data:`SERVO_ENCODER_BITS`-bit encoder, one sample of computation delay): the worst residual over the
moves and the largest share of a move during which the loop saturated.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

from .cycle import CycleResult, cycle_time_on, evaluate_cycle, solve_cycle
from .io import load_problem
from .ocp.cache import compiling_by_default
from .ocp.transcription import MultipleShooting
from .parallel import progress_bar
from .plants import LinearWireBonder

#: Thesis cycle times, Table 7.6/7.7 (ms).
THESIS_CYCLE_MS = {"current command": 285.6, "torque-optimised": 216.6, "bang-bang (robust, linear model)": 191.9,
                   "ramped sinusoid": 203.9}
#: Thesis Table 7.3 inertia factors of the five moves, in cycle order.
TABLE_7_3_FILES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
#: Coarser transcription of ``fast`` mode.
FAST_TRANSCRIPTION = MultipleShooting(intervals=60, nodes_per_segment=8, substeps=3)
#: Drive sample rate of the demo's designs when the problem file has none (Hz; 10-20 kHz is typical:
#: README, "From a design to a drive").
DEFAULT_DRIVE_RATE_HZ = 20000.0
#: omega errors the robustness column checks.
OMEGA_CHECK = (0.95, 1.05)
#: Encoder of the servo-loop columns (counts per revolution 2^bits).
SERVO_ENCODER_BITS = 17


def problem_dir() -> Path:
    """The shipped problem files (repository checkout)."""
    return Path(__file__).resolve().parent.parent / "problems"


def thesis_problem_dir() -> Path:
    """The shipped thesis move files (Table 7.1 / 7.3)."""
    return problem_dir() / "thesis"


def table_7_3_plants() -> list[LinearWireBonder]:
    """The linear design model of each cycle move with its Table 7.3 inertia factor (from the thesis files)."""
    return [load_problem(thesis_problem_dir() / f"{name}.toml").plant for name in TABLE_7_3_FILES]


def _omega_worst(res: CycleResult) -> tuple[float, float]:
    """Worst residual (m/s^2) and worst cycle time (s) over omega +-5 % on the evaluation plant."""
    worst_res, worst_cycle = res.worst_residual_m_s2, res.cycle_time_s
    for s in OMEGA_CHECK:
        reps = evaluate_cycle(res, res.evaluation_plant.scaled(omega_scale=s))
        worst_res = max(worst_res, max(r.residual_vibration_m_s2 for r in reps))
        worst_cycle = max(worst_cycle, cycle_time_on(res, reps))
    return worst_res, worst_cycle


def _servo_worst(res: CycleResult, rate: float) -> tuple[float, float]:
    """Worst residual (m/s^2) and largest saturated share of a move in the servo loop at ``rate``."""
    from .analysis.servo import simulate_servo

    reps = [simulate_servo(m.solution, res.evaluation_plant, rate, encoder_bits=SERVO_ENCODER_BITS,
                           delay_samples=1)[0] for m in res.moves]
    return max(r.residual_vibration_m_s2 for r in reps), max(r.saturated_fraction for r in reps)


def run_demo(out_dir: str | Path = "wb_ocp_demo", progress: bool = True, fast: bool = False,
             workers: int = 2, drive_rate_hz: float | None = None, box: bool = True) -> dict[str, Any]:
    """Design the bond cycle the thesis's way and in the loop; returns ``{"text", "json"}``.

    ``box``: also design ``problems/bond_cycle_box.toml`` (robust over a parameter box; exchanges of
    nonlinear scenario designs, about as long as the rest of the demo) and show it when it is faster than
    robust order 2.

    ``drive_rate_hz``: the drive's sample rate the moves are designed for (default: the problem
    file's ``[move] drive_rate_hz``, else :data:`DEFAULT_DRIVE_RATE_HZ`).

    ``workers``: processes designing the box cycle's moves (mostly IPOPT, which runs one at a time in a
    process); the other two cycles design their moves in threads (:mod:`wb_ocp.parallel`: no pool to start).
    """
    from .plotting import plot_cycle_timeline, plot_move_grid

    t0 = time.perf_counter()
    out = Path(out_dir)
    prob = load_problem(problem_dir() / "bond_cycle.toml")
    if fast:
        prob = dataclasses.replace(prob, transcription=FAST_TRANSCRIPTION)
    rate = float(drive_rate_hz or prob.move.drive_rate_hz or DEFAULT_DRIVE_RATE_HZ)
    prob = dataclasses.replace(prob, cycle=dataclasses.replace(
        prob.cycle, moves=tuple(m.replace(drive_rate_hz=rate) for m in prob.cycle.moves)))
    ev = prob.evaluation_plant
    with_box = bool(box)
    bar = progress_bar((3 if with_box else 2) * len(prob.cycle.moves), "demo: designing moves", disable=not progress)
    tick = (lambda k, n, cm: bar.update(1)) if progress else None
    designs: dict[str, CycleResult] = {}
    try:
        with compiling_by_default():
            designs["thesis way: linear model, Table 7.3, robust 1"] = solve_cycle(
                prob, plants=table_7_3_plants(), robust=1, scenarios=[], transcription=MultipleShooting(),
                progress=tick)
            designs[f"in the loop: nonlinear + lag, robust {prob.robust}"] = solve_cycle(prob, progress=tick)
            if with_box:
                boxed = _box_design(rate, workers, tick)
                order2 = designs[f"in the loop: nonlinear + lag, robust {prob.robust}"]
                if boxed.cycle_time_s < order2.cycle_time_s:
                    designs["in the loop: nonlinear + lag, robust over a box"] = boxed
    finally:
        bar.close()
    rows = []
    for label, res in designs.items():
        worst_res, worst_cycle = _omega_worst(res)
        servo_res, servo_sat = _servo_worst(res, rate)
        folder = out / ("thesis_way" if label.startswith("thesis") else "in_the_box" if label.endswith("box")
                        else "in_the_loop")
        res.save(folder)
        continuous = sum(m.solution.decision.get("continuous", {}).get("move_time_s", m.move_time_s)
                         for m in res.moves)
        d = res.to_dict()
        rows.append({"design": label, **d, "worst_residual_omega_5pct_m_s2": worst_res,
                     "worst_cycle_time_omega_5pct_s": worst_cycle, "solutions": str(folder), "drive_rate_hz": rate,
                     "continuous_move_time_total_s": continuous,
                     "sampling_cost_s": d["move_time_total_s"] - continuous,
                     "servo_worst_residual_m_s2": servo_res, "servo_saturated_fraction": servo_sat})
    limit = prob.cycle.moves[0].vibration_limit
    figures = [out / "torque_and_tip_acceleration.png", out / "cycle_timeline.png"]
    plot_move_grid({k: r.trajectories() for k, r in designs.items()}, figures[0], limit=limit,
                   title=f"bond cycle on {ev.name}")
    plot_cycle_timeline({k: r.timeline() for k, r in designs.items()}, figures[1],
                        title=f"bond cycle on {ev.name} (dwell {prob.cycle.dwell_total_s * 1e3:g} ms)")
    wall = time.perf_counter() - t0
    text = _table(rows, ev.name, limit, rate) + f"\nfigures and solutions in {out}/ ({wall:.1f} s)"
    return {"text": text, "json": {"designs": rows, "thesis_cycle_ms": THESIS_CYCLE_MS, "out_dir": str(out),
                                   "drive_rate_hz": rate,
                                   "figures": [str(f) for f in figures],
                                   "wall_time_s": wall, "fast": fast}}


def _box_design(rate: float, workers: int, tick: Any) -> CycleResult:
    """``problems/bond_cycle_box.toml`` at the demo's drive rate: every move robust over its box."""
    prob = load_problem(problem_dir() / "bond_cycle_box.toml")
    prob = dataclasses.replace(prob, cycle=dataclasses.replace(
        prob.cycle, moves=tuple(m.replace(drive_rate_hz=rate) for m in prob.cycle.moves)))
    return solve_cycle(prob, workers=workers, progress=tick)


def _table(rows: list[dict[str, Any]], plant: str, limit: float, rate: float) -> str:
    lines = [f"bond cycle (5 moves + 160.8 ms dwell), judged on {plant}; limit {limit:g} m/s^2",
             f"designed at the drive rate {rate / 1e3:g} kHz (each move a whole number of samples; default 20 kHz)",
             "cycle = moves + settle (time above the limit after each move) + dwell; sampling = sum of move times "
             "minus the continuous optima's;",
             "worst res = largest residual tip acceleration over the moves (w. omega+-5%: also at omega x 0.95, "
             "x 1.05); servo = the same designs",
             f"in the discrete servo loop at {rate / 1e3:g} kHz ({SERVO_ENCODER_BITS}-bit encoder, 1 sample delay): "
             "its worst residual, and the largest share of a move it saturated", ""]
    # (title, unit, width) of the columns after the design's name; the unit line sits under the titles
    cols = (("cycle", "(ms)", 9), ("moves", "(ms)", 8), ("settle", "(ms)", 8), ("sampling", "(ms)", 9),
            ("worst res", "(m/s^2)", 11), ("w. omega+-5%", "(m/s^2)", 14), ("servo res", "(m/s^2)", 11),
            ("servo sat", "(%)", 10))
    head = f"{'design':<50}" + "".join(f"{t:>{w}}" for t, _, w in cols)
    units = f"{'':<50}" + "".join(f"{u:>{w}}" for _, u, w in cols)
    lines += [head, units, "-" * len(head)]
    for r in rows:
        lines.append(f"{r['design']:<50}{r['cycle_time_s'] * 1e3:>9.2f}{r['move_time_total_s'] * 1e3:>8.2f}"
                     f"{r['settling_time_total_s'] * 1e3:>8.2f}{r['sampling_cost_s'] * 1e3:>+9.3f}"
                     f"{r['worst_residual_m_s2']:>11.2f}{r['worst_residual_omega_5pct_m_s2']:>14.2f}"
                     f"{r['servo_worst_residual_m_s2']:>11.2f}{100 * r['servo_saturated_fraction']:>10.1f}")
    lines.append("")
    lines.append("thesis, Table 7.6/7.7 (its linear model):")
    lines += [f"  {k:<48}{v:>9.1f}" for k, v in THESIS_CYCLE_MS.items()]
    lines.append("")
    for r in rows:
        lines.append(f"{r['design'].split(':')[0]} move times (ms): "
                     + ", ".join(f"{m['move_time_s'] * 1e3:.3f}" for m in r["moves"]))
    return "\n".join(lines)
