"""``wb-ocp demo``: the bond cycle on the thesis machine, designed the thesis's way and in the loop."""

from __future__ import annotations

import argparse

from .common import add_command, add_drive_rate, add_output, drive_rate_of, print_json, show_progress, stdout


def register(sub: argparse._SubParsersAction) -> None:
    p = add_command(sub, "demo", "design the bond cycle on the thesis machine: thesis way vs in the loop", __doc__,
                    ("wb-ocp demo", "wb-ocp demo --fast --no-box --out-dir /tmp/demo --json",
                     "wb-ocp demo --drive-rate 10000 --workers 1"))
    p.add_argument("--out-dir", default="wb_ocp_demo", metavar="DIR", help="folder for figures and solutions")
    p.add_argument("--fast", action="store_true", help="coarser transcription (quick check; same code path)")
    p.add_argument("--workers", type=int, default=2, metavar="N",
                   help="processes designing the box cycle's moves (the other cycles: threads)")
    p.add_argument("--box", action=argparse.BooleanOptionalAction, default=True,
                   help="also design the cycle robust over a parameter box (problems/bond_cycle_box.toml; "
                   "about as long again) and show it when faster than robust order 2 (default: on)")
    add_drive_rate(p)
    add_output(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from ..demo import run_demo

    result = run_demo(args.out_dir, progress=show_progress(args), fast=args.fast, workers=args.workers,
                      drive_rate_hz=drive_rate_of(args), box=args.box)
    if args.json:
        print_json(result["json"])
    elif not args.quiet:
        print(result["text"], file=stdout())
    return 0
