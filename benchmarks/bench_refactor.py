"""Speed of the architecture refactor (issue 9): the same solves on the code before it and on main.

The code before the refactor is checked out into a temporary git worktree (``--before``, default
the commit before it); each round runs one fresh process per side (``PYTHONPATH`` pointing at that
side's tree), interleaved, so both see the same machine load. A process solves each case twice:
``cold`` is the first solve (building the NLPs, Python import excluded), ``warm`` the second (cached
solvers, the rigid-body start again). Medians over ``--rounds``; the table gives after / before.

Run ``python benchmarks/bench_refactor.py`` (about 5 min); writes ``benchmarks/results/refactor.{json,md}``.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from _common import environment, markdown_table, write_results  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
BEFORE = "b00b134"  # main before the refactor (tests made deterministic; nothing else changed)

CASES = ["linear descent r=0", "linear descent r=1", "linear clamp s-curve", "linear clamp ramped-sinusoid",
         "nonlinear clamp r=0", "newton resolve (linear r=1)"]


def worker() -> None:
    """Run every case twice in this process and print ``{case: [cold_s, warm_s, move_time_s]}``."""
    import math

    import wb_ocp

    print(f"wb_ocp from {wb_ocp.__file__}", file=sys.stderr)
    lin = wb_ocp.LinearWireBonder(inertia_factor=1.08)
    clamp = wb_ocp.LinearWireBonder(inertia_factor=1.6)
    descent = wb_ocp.Move(0.5288, 0.0)
    up = wb_ocp.Move(0.0, 0.1151)
    nl_move = wb_ocp.Move(0.0, math.radians(6.6))

    def newton(sol: Any) -> Any:
        fn = getattr(wb_ocp, "resolve", None)
        if fn is None:  # before the refactor
            from wb_ocp.warm import newton_resolve as fn
        return fn(sol, lin.scaled(omega_scale=1.02), descent.replace(end=0.0175))

    base = wb_ocp.solve(lin, descent, "bang-bang", robust=1)
    runs = {
        "linear descent r=0": lambda: wb_ocp.solve(lin, descent, "bang-bang"),
        "linear descent r=1": lambda: wb_ocp.solve(lin, descent, "bang-bang", robust=1),
        "linear clamp s-curve": lambda: wb_ocp.solve(clamp, up, "s-curve"),
        "linear clamp ramped-sinusoid": lambda: wb_ocp.solve(clamp, up, "ramped-sinusoid"),
        "nonlinear clamp r=0": lambda: wb_ocp.solve(wb_ocp.NonlinearWireBonder(), nl_move, "bang-bang"),
        "newton resolve (linear r=1)": lambda: newton(base),
    }
    out = {}
    for name in CASES:
        times = []
        for _ in range(2):
            t0 = time.perf_counter()
            sol = runs[name]()
            times.append(time.perf_counter() - t0)
        out[name] = [times[0], times[1], float(sol.move_time_s)]
    print(json.dumps(out))


def run_side(tree: Path) -> dict[str, list[float]]:
    env = dict(os.environ, PYTHONPATH=str(tree), OPENBLAS_NUM_THREADS="1")
    out = subprocess.run([sys.executable, __file__, "--worker"], env=env, capture_output=True, text=True,
                         check=True, cwd=tree)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--before", default=BEFORE, help="git revision of the code before the refactor")
    ap.add_argument("--after", help="git revision of the code after it (default: this working tree)")
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker()
        return
    tmp = Path(tempfile.mkdtemp(prefix="wb_ocp_before_"))
    subprocess.run(["git", "worktree", "add", "--detach", str(tmp / "tree"), args.before], cwd=ROOT, check=True,
                   capture_output=True)
    after = ROOT
    if args.after:
        after = tmp / "after"
        subprocess.run(["git", "worktree", "add", "--detach", str(after), args.after], cwd=ROOT, check=True,
                       capture_output=True)
    try:
        raw: dict[str, list[dict[str, list[float]]]] = {"before": [], "after": []}
        for r in range(args.rounds):
            for side, tree in (("before", tmp / "tree"), ("after", after)) if r % 2 == 0 else \
                    (("after", after), ("before", tmp / "tree")):
                raw[side].append(run_side(tree))
            print(f"round {r + 1}/{args.rounds} done", file=sys.stderr)
    finally:
        for tree in {tmp / "tree", after} - {ROOT}:
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT, capture_output=True)
    rows, results = [], {}
    for case in CASES:
        med = {side: np.median(np.array([run[case] for run in raw[side]]), axis=0) for side in raw}
        results[case] = {side: {"cold_s": float(m[0]), "warm_s": float(m[1]), "move_time_s": float(m[2])}
                         for side, m in med.items()}
        b, a = med["before"], med["after"]
        rows.append([case, f"{b[0] * 1e3:.0f}", f"{a[0] * 1e3:.0f}", f"{a[0] / b[0]:.2f}", f"{b[1] * 1e3:.1f}",
                     f"{a[1] * 1e3:.1f}", f"{a[1] / b[1]:.2f}", f"{(a[2] - b[2]) / b[2]:+.1e}"])
    md = ["# Speed of the architecture refactor (issue 9)", "",
          f"Before = `{args.before}` (main before the refactor), after = `{args.after or 'this tree'}`; "
          f"{args.rounds} interleaved rounds "
          "of one fresh process per side, medians. Cold = first solve in the process (NLP build included, import "
          "excluded), warm = second solve (cached solvers). Ratios after / before: below 1 is faster.", "",
          markdown_table(["case", "cold before ms", "cold after ms", "cold ratio", "warm before ms", "warm after ms",
                          "warm ratio", "move time change"], rows), "",
          "`python benchmarks/bench_refactor.py`"]
    write_results("refactor", {"environment": environment(), "rounds": args.rounds, "before": args.before,
                               "results": results, "raw": raw}, "\n".join(md) + "\n")


if __name__ == "__main__":
    main()
