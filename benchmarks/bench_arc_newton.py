"""Work of the nonlinear arc Newton (issue 11): arc evaluations and chains on the 20 nonlinear thesis designs.

The arc Newton (``wb_ocp/front_ends/bang_bang/arc_newton.py``) spends its time in CasADi evaluations of the
arcs' RK4 steps with their Jacobians: one evaluation per arc (:class:`ArcChain`'s ``arc``), ``K`` of them per
chain (``ArcChain.end``). Their counts do not depend on the machine's speed, so they compare two versions of
the code exactly where timings on a shared host cannot. For the five moves of ``problems/nonlinear/*.toml``
at robust orders 1 and 2, without and with the amplifier lag (20 designs), this counts

* **cold**: ``solve(plant, move, robust=r, transcription=<the file's>)`` (the linear-model seed, the arc Newton,
  its structure repairs, and where those fail the grid stage);
* **warm**: the same move warm-started from the move ending 0.5 deg further (stretched arcs and that solution's
  Lagrangian Hessian),

with the wall time of each (for orientation only) and the move times; ``--random N`` adds ``N`` cold designs of
seeded random moves (0.5-30 deg, at least 3 deg long, r = 1 or 2, lag or not: valid inputs only, the same draws in
every run); ``--nodes K ...`` the 20 again with ``K`` shooting nodes per arc (the files' 12: other RK4 chains, other
paths through the Newton's line search). A run that ends in the grid stage (IPOPT on the grid after the arcs
failed) is marked ``(grid)``: its IPOPT time is not in the arc counts, so the totals per group give the wall time
and how many did. ``--baseline ROOT`` runs the same in another checkout (``git archive <commit> | tar -x -C ROOT``)
and compares the move times. Each tree runs in a fresh process. Run::

    python benchmarks/bench_arc_newton.py [--baseline ROOT] [--random N] [--nodes K ...] [--name arc_newton]

Writes ``benchmarks/results/<name>.json`` and ``<name>.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
MOVES = ("descent_first_bond", "ascent_loop", "descent_second_bond", "ascent_clamp", "rise_reset")
NEARBY_DEG = 0.5


def random_moves(n: int) -> list[tuple[float, float, int, bool]]:
    """``n`` seeded random designs ``(start_deg, end_deg, robust, lag)``."""
    import numpy as np

    rng = np.random.default_rng(11)
    out = []
    for _ in range(n):
        a, b = (float(v) for v in rng.uniform(0.5, 30.0, 2))
        if abs(a - b) < 3.0:
            b = a + 5.0 if a < 20.0 else a - 5.0
        out.append((a, b, int(rng.integers(1, 3)), bool(rng.integers(0, 2))))
    return out


def worker(n_random: int = 0, nodes: tuple[int, ...] = ()) -> dict[str, Any]:
    """The 20 designs (and ``n_random`` random ones) in this process (the wb_ocp on ``sys.path``), counting arc
    evaluations and chains; ``nodes``: the 20 again with these shooting nodes per arc (the files': 12)."""
    import dataclasses

    import wb_ocp.front_ends.bang_bang.arc_newton as an
    from wb_ocp.design import solve
    from wb_ocp.io import load_problem
    from wb_ocp.ocp.problem import Move
    from wb_ocp.plants import from_spec

    counts = {"arcs": 0, "chains": 0, "runs": 0}
    init, end, run_all = an.ArcChain.__init__, an.ArcChain.end, an.ArcChain.run

    def counted_init(self, *a, **k):
        init(self, *a, **k)
        arc = self.arc

        def call(*args):
            counts["arcs"] += 1
            return arc(*args)

        self.arc = call

    def counted_end(self, *a, **k):
        counts["chains"] += 1
        return end(self, *a, **k)

    def counted_run(self, *a, **k):
        counts["runs"] += 1
        return run_all(self, *a, **k)

    an.ArcChain.__init__, an.ArcChain.end, an.ArcChain.run = counted_init, counted_end, counted_run

    def run(*args, **kwargs):
        counts.update(arcs=0, chains=0, runs=0)
        t = time.perf_counter()
        sol = solve(*args, **kwargs)
        return sol, {"arc_evaluations": counts["arcs"], "chains": counts["chains"], "runs": counts["runs"],
                     "wall_s": time.perf_counter() - t,
                     "move_time_s": sol.move_time_s, "status": sol.status,
                     "grid_stage": any("grid" in s["stage"] for s in sol.stats["stages"])}

    rows = {}
    for k in (None, *nodes):
        for name in MOVES:
            prob = load_problem(ROOT / "problems" / "nonlinear" / f"{name}.toml")
            move, tr = prob.move, prob.transcription
            if k is not None:
                tr = dataclasses.replace(tr, nodes_per_segment=k)
            near = move.replace(end=move.end + math.copysign(math.radians(NEARBY_DEG), move.end - move.start))
            for r in (1, 2):
                for lag in (False, True):
                    plant = from_spec({**prob.plant.spec(), "amplifier_lag": lag})
                    _, cold = run(plant, move, robust=r, transcription=tr)
                    seed = solve(plant, near, robust=r, transcription=tr)
                    _, warm = run(plant, move, robust=r, transcription=tr, warm_start=seed)
                    key = f"{name} r={r} lag={'yes' if lag else 'no'}" + ("" if k is None else f" nodes={k}")
                    rows[key] = {"cold": cold, "warm": warm}
                    print(f"{key}: cold {cold['arc_evaluations']} arcs, warm {warm['arc_evaluations']}",
                          file=sys.stderr, flush=True)
    base = load_problem(ROOT / "problems" / "nonlinear" / "descent_first_bond.toml")
    for a, b, r, lag in random_moves(n_random):
        plant = from_spec({**base.plant.spec(), "amplifier_lag": lag})
        move = Move(math.radians(a), math.radians(b), torque_limit=base.move.torque_limit,
                    vibration_limit=base.move.vibration_limit)
        _, cold = run(plant, move, robust=r, transcription=base.transcription)
        rows[f"random {a:.2f} -> {b:.2f} deg r={r} lag={'yes' if lag else 'no'}"] = {"cold": cold}
    return rows


def spawn(tree: Path, n_random: int, nodes: tuple[int, ...] = ()) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(tree), "OPENBLAS_NUM_THREADS": "1", "WB_OCP_CACHE_DIR": "off"}
    env.pop("WB_OCP_COMPILE", None)
    p = subprocess.run([sys.executable, str(Path(__file__).resolve()), "--worker", "--random", str(n_random),
                        *(["--nodes", *map(str, nodes)] if nodes else [])],
                       env=env, capture_output=True, text=True, check=True, cwd=str(tree))
    return json.loads(p.stdout.strip().splitlines()[-1])


def _group(key: str) -> str:
    """The designs' group of a row: the 20 thesis designs, the same with other nodes per arc, or the random ones."""
    return "random moves" if key.startswith("random") else key.split(" ")[-1] if "nodes=" in key else "thesis"


def _chains(d: dict[str, Any]) -> str:
    """A row's chains and runs, ``"30 + 1"`` (files written before runs were counted: the chains alone)."""
    return f"{d['chains']} + {d['runs']}" if "runs" in d else str(d["chains"])


def markdown(data: dict[str, Any]) -> str:
    env, cur, base = data["environment"], data["current"], data.get("baseline")
    lines = ["# Arc Newton work on the nonlinear thesis designs (issue 11)", "",
             f"Run: `{data['command']}` on {env['date_utc']} ({env['cpu_count']} cores, CasADi {env['casadi']}), "
             "CasADi's virtual machine, no disk cache. Counts are exact (they do not depend on the host); wall "
             "times are for orientation. Cold = `solve` from nothing (the linear-model seed, the arc Newton, its "
             f"repairs, where those fail the grid stage: `grid`); warm = from the move ending {NEARBY_DEG} deg "
             "further. An arc evaluation = one move arc's RK4 steps with their Jacobians; a chain = all arcs once "
             "(`ArcChain.end`); `+ n` = the runs (`ArcChain.run`: every step's data, ~1.3x a chain in the virtual "
             "machine), one per refinement that converges.", ""]
    head = "| design | cold arcs | cold chains | cold s | warm arcs | warm chains | warm s | status |"
    sep = "|---|---|---|---|---|---|---|---|"
    if base:
        head = head[:-len(" status |")] + (" baseline cold arcs (chains) | baseline warm arcs (chains) | "
                                           "move time vs baseline | status |")
        sep += "---|---|---|"
    lines += [head, sep]
    totals: dict[str, dict[str, dict[str, float]]] = {}

    def add(group: str, which: str, c: dict[str, Any], w: dict[str, Any] | None) -> None:
        t = totals.setdefault(group, {}).setdefault(which, dict.fromkeys(
            ("designs", "cold", "warm", "cold_s", "warm_s", "grid"), 0.0))
        t["designs"] += 1
        t["cold"] += c["arc_evaluations"]
        t["cold_s"] += c["wall_s"]
        t["grid"] += bool(c.get("grid_stage")) + bool(w and w.get("grid_stage"))
        if w:
            t["warm"] += w["arc_evaluations"]
            t["warm_s"] += w["wall_s"]

    def grid(d: dict[str, Any]) -> str:
        return " (grid)" if d.get("grid_stage") else ""

    for key, row in cur.items():
        c, w = row["cold"], row.get("warm")
        rand = w is None
        add(_group(key), "current", c, w)
        cells = [key, f"{c['arc_evaluations']}{grid(c)}", _chains(c), f"{c['wall_s']:.3f}"]
        cells += ["-", "-", "-"] if rand else [f"{w['arc_evaluations']}{grid(w)}", _chains(w), f"{w['wall_s']:.3f}"]
        if base:
            b = base[key]
            add(_group(key), "baseline", b["cold"], b.get("warm"))
            dt = abs(c["move_time_s"] / b["cold"]["move_time_s"] - 1)
            if not rand:
                dt = max(dt, abs(w["move_time_s"] / b["warm"]["move_time_s"] - 1))
            cells += [f"{b['cold']['arc_evaluations']}{grid(b['cold'])} ({_chains(b['cold'])})",
                      "-" if rand else f"{b['warm']['arc_evaluations']}{grid(b['warm'])} ({_chains(b['warm'])})",
                      f"{dt:.1e}"]
        cells.append(c["status"] if rand else f"{c['status']} / {w['status']}")
        lines.append("| " + " | ".join(str(x) for x in cells) + " |")
    lines += ["", "Totals per group (arc evaluations, wall seconds, runs that ended in the grid stage, cold and warm):",
              "",
              "| group | code | designs | cold arcs | warm arcs | cold s | warm s | grid stage |",
              "|---|---|---|---|---|---|---|---|"]
    for group, by in totals.items():
        for which, t in by.items():
            name = "this tree" if which == "current" else f"baseline `{data['baseline_root']}`"
            lines.append(f"| {group} | {name} | {int(t['designs'])} | {int(t['cold'])} | "
                         f"{int(t['warm']) if group != 'random moves' else '-'} | {t['cold_s']:.2f} | "
                         f"{t['warm_s']:.2f} | {int(t['grid'])} |")
    return "\n".join(lines) + "\n"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--baseline", metavar="ROOT", help="also count with the wb_ocp of ROOT")
    ap.add_argument("--random", type=int, default=0, metavar="N", help="also N seeded random moves, cold")
    ap.add_argument("--nodes", type=int, nargs="*", default=[], metavar="K",
                    help="also the 20 designs with K shooting nodes per arc (the files' 12)")
    ap.add_argument("--name", default="arc_newton")
    a = ap.parse_args()
    if a.worker:
        print(json.dumps(worker(a.random, tuple(a.nodes))))
        return 0
    sys.path.insert(0, str(HERE))
    from _common import environment, write_results

    nodes = tuple(a.nodes)
    data: dict[str, Any] = {"environment": environment(), "current": spawn(ROOT, a.random, nodes),
                            "command": "python benchmarks/bench_arc_newton.py"
                                       + (" --baseline ROOT" if a.baseline else "")
                                       + (f" --random {a.random}" if a.random else "")
                                       + (f" --nodes {' '.join(map(str, nodes))}" if nodes else "")
                                       + (f" --name {a.name}" if a.name != "arc_newton" else "")}
    if a.baseline:
        data["baseline_root"] = a.baseline
        data["baseline"] = spawn(Path(a.baseline).resolve(), a.random, nodes)
    j, md = write_results(a.name, data, markdown(data))
    print(f"wrote {j} and {md}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
