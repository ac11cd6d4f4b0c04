"""S-curve against bang-bang and the ramped sinusoid (issue 12 item 5).

For each thesis move (``problems/thesis/*.toml``, linear model with the Table 7.3 inertia; and
``problems/nonlinear/<move>.toml``, the slider-crank) at robust order 0, 1 and 2, in one run:

* ``bang-bang`` -- the time-optimal lower bound (same plant, robust order);
* ``ramped-sinusoid`` -- and the largest torque rate |du/dt| of its command (its "jerk");
* ``s-curve`` -- the default (``structure = "bang-bang"``, no rate limit);
* ``s-curve same rate`` -- ``torque_rate_limit`` = the ramped sinusoid's own peak rate (the same jerk);
* ``s-curve two-pulse`` -- the classic two-pulse S-curve (the default before issue 12 item 5).

Every S-curve is re-simulated by scipy DOP853 on its design plant (``wb_ocp.analysis.evaluate``, not
the OCP's integrator); the table gives move times, the status, the command's peak |u| and |du/dt|
and the residual vibration. A second table sweeps the rate limit on the robust ascent to clamp
(linear) against the first-order prediction ``t_bb + Tm / R`` (the two end ramps of ``Tm`` cost
half their length each; the interior ramps, centred on the switches, cost nothing to first order).

    python benchmarks/bench_s_curve.py                        # both plants: benchmarks/results/s_curve.*
    python benchmarks/bench_s_curve.py --plant linear         # one plant (merged into the saved JSON)
    python benchmarks/bench_s_curve.py --moves ascent_clamp --orders 2 --plant nonlinear
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from _common import RESULTS, environment, markdown_table, write_results  # noqa: E402

from wb_ocp.analysis import evaluate  # noqa: E402
from wb_ocp.design import solve_problem  # noqa: E402
from wb_ocp.errors import WbOcpError  # noqa: E402
from wb_ocp.front_ends.s_curve import command_checks  # noqa: E402
from wb_ocp.io import load_problem  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
MOVES = ["descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset"]
ORDERS = (0, 1, 2)
PLANTS = {"linear": "thesis", "nonlinear": "nonlinear"}
#: Rate limits of the sweep, N*m/s.
SWEEP_RATES = (1e3, 3e3, 1e4, 3e4, 1e5, 1e6, 1e7)
#: Relative slack of "no longer than" (the solvers' own tolerance).
SLACK = 1e-6


def _design(prob: Any, front_end: str, robust: int, **options: Any) -> dict[str, Any]:
    t0 = time.perf_counter()
    try:
        sol = solve_problem(prob, front_end=front_end, robust=robust, front_end_options=options)
    except WbOcpError as exc:
        return {"status": f"failed: {exc}", "move_time_s": float("nan"), "solve_time_s": time.perf_counter() - t0}
    wall = time.perf_counter() - t0
    rep, _ = evaluate(sol, prob.plant)
    chk = command_checks(sol.command, prob.move.design_torque_limit, options.get("torque_rate_limit"))
    return {"status": sol.status, "move_time_s": sol.move_time_s, "iterations": sol.iterations, "solve_time_s": wall,
            "peak_torque_Nm": chk["torque"]["peak_Nm"], "peak_rate_Nm_s": chk["torque_rate"]["peak_Nm_s"],
            "residual_m_s2": rep.residual_vibration_m_s2, "end_position_error": rep.end_position_error,
            "within_limit": bool(rep.residual_vibration_m_s2 <= prob.move.vibration_limit),
            "rate_ok": chk["torque_rate"]["ok"]}


def run_plant(plant: str, moves: list[str], orders: tuple[int, ...], two_pulse: bool) -> dict[str, Any]:
    """Rows ``"<move> r=<order>"`` of one plant; each is merged into the saved results as soon as it is done."""
    rows: dict[str, Any] = {}
    for r in orders:
        for name in moves:
            prob = load_problem(ROOT / "problems" / PLANTS[plant] / f"{name}.toml")
            row: dict[str, Any] = {"bang-bang": _design(prob, "bang-bang", r),
                                   "ramped-sinusoid": _design(prob, "ramped-sinusoid", r),
                                   "s-curve": _design(prob, "s-curve", r)}
            rs_rate = row["ramped-sinusoid"].get("peak_rate_Nm_s")
            if rs_rate:
                row["s-curve same rate"] = _design(prob, "s-curve", r, torque_rate_limit=float(rs_rate))
            if two_pulse:
                row["s-curve two-pulse"] = _design(prob, "s-curve", r, structure="two-pulse")
            rows[f"{name} r={r}"] = row
            save({plant: {f"{name} r={r}": row}})
            times = "  ".join(f"{k} {v['move_time_s'] * 1e3:.4f}" for k, v in row.items())
            print(f"{plant:9s} {name:20s} r={r} {times}", file=sys.stderr, flush=True)
    return rows


def save(rows: dict[str, dict[str, Any]] | None = None, swept: dict[str, Any] | None = None) -> str:
    """Merge ``{plant: {row: ...}}`` and the sweep into ``benchmarks/results/s_curve.{json,md}`` (runs of one
    plant or order each may go side by side); returns the Markdown."""
    path = RESULTS / "s_curve.json"
    data = json.loads(path.read_text()) if path.exists() else {"plants": {}}
    for plant, new in (rows or {}).items():
        data["plants"].setdefault(plant, {}).update(new)
        done = data["plants"][plant]
        data["plants"][plant] = {f"{m} r={r}": done[f"{m} r={r}"] for m in MOVES for r in range(5)
                                 if f"{m} r={r}" in done}
    if swept is not None:
        data["sweep"] = swept
    data["environment"] = environment()
    md = markdown(data)
    write_results("s_curve", data, md)
    return md


def sweep() -> dict[str, Any]:
    """Rate-limit sweep on the robust (r = 1) ascent to clamp, linear model."""
    prob = load_problem(ROOT / "problems" / "thesis" / "ascent_clamp.toml")
    bb = _design(prob, "bang-bang", 1)
    Tm = prob.move.design_torque_limit
    out = []
    for R in SWEEP_RATES:
        d = _design(prob, "s-curve", 1, torque_rate_limit=R)
        gap = d["move_time_s"] - bb["move_time_s"]
        out.append({"rate_Nm_s": R, **d, "gap_s": gap, "first_order_gap_s": Tm / R, "gap_ratio": gap / (Tm / R)})
        print(f"sweep R={R:g}: {d['move_time_s'] * 1e3:.5f} ms gap {gap * 1e6:.3f} us (Tm/R {Tm / R * 1e6:.3f} us)",
              file=sys.stderr, flush=True)
    return {"move": "ascent_clamp", "robust": 1, "bang_bang_move_time_s": bb["move_time_s"], "rows": out}


def _ms(v: Any) -> str:
    v = float(v)
    return f"{v * 1e3:.4f}" if np.isfinite(v) else "failed"


def _verdict(sc: dict[str, Any], rs: dict[str, Any]) -> str:
    t, tr = float(sc["move_time_s"]), float(rs["move_time_s"])
    if not np.isfinite(t):
        return "FAILED"
    if not np.isfinite(tr):
        return "yes (ramped sinusoid failed)"
    return "yes" if t <= tr * (1 + SLACK) else "NO"


def markdown(data: dict[str, Any]) -> str:
    lines = ["# S-curve against bang-bang and the ramped sinusoid (issue 12 item 5)", "",
             "Move times in ms; every command re-simulated by scipy DOP853 on its design plant. `s-curve` is the "
             "default (`structure = \"bang-bang\"`: the bang-bang's arcs with ramps, no rate limit); `same rate` "
             "is the S-curve with `torque_rate_limit` set to the ramped sinusoid's own peak |du/dt| (the same "
             "jerk); `two-pulse` is the classic two-pulse S-curve (the default before). `<= RS` says whether the "
             "S-curve is no longer than the ramped sinusoid (relative slack 1e-6). "
             f"Generated by `python benchmarks/bench_s_curve.py` on {data['environment']['date_utc']}.", ""]
    for plant, rows in data["plants"].items():
        lines += [f"## {plant} plant", ""]
        hdr = ["move", "bang-bang", "ramped sinusoid", "RS peak rate N*m/s", "s-curve", "status", "<= RS",
               "same rate", "status", "<= RS", "two-pulse", "max residual m/s^2"]
        body = []
        for key, row in rows.items():
            sc, rs, bb = row["s-curve"], row["ramped-sinusoid"], row["bang-bang"]
            same = row.get("s-curve same rate", {"move_time_s": float("nan"), "status": "-"})
            two = row.get("s-curve two-pulse", {"move_time_s": float("nan")})
            res = [float(v.get("residual_m_s2", np.nan)) for k, v in row.items() if k.startswith("s-curve")]
            rs_rate = float(rs.get("peak_rate_Nm_s", np.nan))
            body.append([key, _ms(bb["move_time_s"]), _ms(rs["move_time_s"]), f"{rs_rate:.4g}",
                         _ms(sc["move_time_s"]), sc["status"], _verdict(sc, rs), _ms(same["move_time_s"]),
                         same["status"], _verdict(same, rs) if "s-curve same rate" in row else "-",
                         _ms(two["move_time_s"]), f"{np.nanmax(res):.3g}" if res else "-"])
        lines += [markdown_table(hdr, body)]
    sw = data.get("sweep")
    if sw:
        lines += [f"## Rate-limit sweep: {sw['move']}, robust order {sw['robust']}, linear model "
                  f"(bang-bang {sw['bang_bang_move_time_s'] * 1e3:.5f} ms)", "",
                  "The gap to the bang-bang time against the first-order prediction Tm / R.", ""]
        body = [[f"{r['rate_Nm_s']:g}", f"{r['move_time_s'] * 1e3:.5f}", r["status"], f"{r['gap_s'] * 1e6:.3f}",
                 f"{r['first_order_gap_s'] * 1e6:.3f}", f"{r['gap_ratio']:.4f}", f"{r['peak_rate_Nm_s']:.6g}",
                 f"{r['peak_torque_Nm']:.5f}"] for r in sw["rows"]]
        lines += [markdown_table(["R N*m/s", "s-curve ms", "status", "gap us", "Tm/R us", "gap / (Tm/R)",
                                  "peak |du/dt|", "peak |u| N*m"], body)]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plant", choices=("linear", "nonlinear", "both"), default="both")
    ap.add_argument("--moves", nargs="+", default=MOVES, choices=MOVES)
    ap.add_argument("--orders", nargs="+", type=int, default=list(ORDERS))
    ap.add_argument("--no-two-pulse", action="store_true", help="skip the classic two-pulse column")
    ap.add_argument("--no-sweep", action="store_true", help="skip the rate-limit sweep")
    args = ap.parse_args(argv)
    for plant in (("linear", "nonlinear") if args.plant == "both" else (args.plant,)):
        run_plant(plant, args.moves, tuple(args.orders), not args.no_two_pulse)
    md = save(swept=None if args.no_sweep else sweep())
    print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
