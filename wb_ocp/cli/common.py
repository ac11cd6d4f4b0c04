"""Shared CLI plumbing: problem overrides, output, progress. No numerics."""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import re
import sys
from typing import Any

from ..errors import ProblemError
from ..io import load_problem, load_solution
from ..ocp.problem import Problem

_ROLE = re.compile(r":(?:func|mod|class|data|meth|attr|obj):`(~?)([^`]+)`")
_LITERAL = re.compile(r"``(.+?)``", re.S)
_STRONG = re.compile(r"\*\*(.+?)\*\*", re.S)


def plain_text(text: str | None) -> str:
    """A docstring as terminal text: ``literal`` and **strong** lose their markup, Sphinx roles
    (:func:`~wb_ocp.x.f`) become the name (the last part with ``~``)."""
    if not text:
        return ""
    text = _ROLE.sub(lambda m: m.group(2).rsplit(".", 1)[-1] if m.group(1) else m.group(2), text)
    return _STRONG.sub(r"\1", _LITERAL.sub(r"\1", text)).strip()


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Descriptions and epilogs as written (paragraphs, example lines); every option with a default
    other than None/False says it, unless its help already names its default."""

    def _get_help_string(self, action: argparse.Action) -> str:
        text = action.help or ""
        d = action.default
        if action.option_strings and not (d is None or d is False or d == argparse.SUPPRESS) and "default" not in text:
            text += " (default: %(default)s)"
        return text


def examples(*lines: str) -> str:
    """An ``--help`` epilog of example command lines."""
    return "examples:\n" + "\n".join(f"  {line}" for line in lines)


def add_command(sub: argparse._SubParsersAction, name: str, help: str, doc: str | None,
                example_lines: tuple[str, ...] = ()) -> argparse.ArgumentParser:
    """A subcommand's parser: ``help`` in the command list, the module docstring ``doc`` as plain text,
    the examples below the options, the defaults shown (:class:`HelpFormatter`)."""
    return sub.add_parser(name, help=help, description=plain_text(doc),
                          epilog=examples(*example_lines) if example_lines else None, formatter_class=HelpFormatter)


def front_end_help() -> str:
    """The registered front ends and their declared options, for an ``--help`` epilog."""
    from ..front_ends import FRONT_ENDS

    lines = ["front ends and their [front_end] options (name = default: meaning):"]
    for name, cls in FRONT_ENDS.items():
        lines.append(f"  {name}")
        lines += [f"    {k} = {d!r}: {h}" for k, d, h in cls.option_help()]
    return "\n".join(lines)


def add_problem_overrides(p: argparse.ArgumentParser) -> None:
    from ..front_ends import FRONT_ENDS

    p.add_argument("--front-end", help=f"{' | '.join(FRONT_ENDS)} (default: the problem's [front_end] kind; "
                   "options below)")
    p.epilog = "\n\n".join(e for e in (p.epilog, front_end_help()) if e)
    p.formatter_class = HelpFormatter
    p.add_argument("--robust", type=int, metavar="N", help="robust order: extra copies of the flexible mode, 0-4 "
                   "(default: the problem's [front_end] robust)")
    p.add_argument("--plant", help="design plant: linear | nonlinear (default: the problem's [plant] kind)")
    p.add_argument("--warm-start", metavar="FILE", help="seed the solve from a saved solution file (cycle: a "
                   "folder of them)")
    add_drive_rate(p)
    add_plant_file(p)


def add_drive_rate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--drive-rate", type=float, metavar="HZ",
                   help="design on the drive's sample grid at HZ (sampled-data minimum time; default: the "
                        "problem's [move] drive_rate_hz)")


def drive_rate_of(args: argparse.Namespace) -> float | None:
    """``--drive-rate`` checked (> 0, finite), or None."""
    rate = getattr(args, "drive_rate", None)
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise ProblemError(f"--drive-rate: must be a positive number of Hz, got {rate:g}")
    return rate

def add_plant_file(p: argparse.ArgumentParser) -> None:
    p.add_argument("--plant-file", metavar="FILE", help="TOML file whose [plant] table replaces the problem's "
                   "(e.g. the fitted plant of 'wb-ocp identify --out'; default: the problem's [plant])")


def solution_plant(sol: Any, kind: str | None, plant_file: str | None = None) -> Any:
    """A saved solution's evaluation plant: its nominal design plant (or ``--plant-file``'s), converted by
    ``--plant design | linear | nonlinear``."""
    from ..analysis.report import nominal_plant
    from ..io import read_plant_file
    from ..plants import convert

    plant = read_plant_file(plant_file) if plant_file else nominal_plant(sol)
    if kind and kind != "design":
        if kind not in ("linear", "nonlinear"):
            raise ProblemError(f"--plant: unknown plant {kind!r}; valid: design, linear, nonlinear")
        plant = convert(plant, kind, sol.move.start, sol.move.end)
    return plant


def add_output(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print one JSON object on stdout (progress, warnings and "
                   "solver logs go to stderr)")
    p.add_argument("--quiet", "-q", action="store_true", help="no progress bar or table (warnings still on stderr)")


def show_progress(args: argparse.Namespace) -> bool:
    """Whether a long command shows its progress bar: on stderr, only when stderr is a terminal and
    without ``--quiet`` (also with ``--json``: the bar never touches stdout)."""
    if getattr(args, "quiet", False):
        return False
    try:
        return bool(sys.stderr.isatty())
    except (AttributeError, ValueError, OSError):
        return False


def problem_with_overrides(args: argparse.Namespace) -> Problem:
    """Load the problem file and apply ``--front-end``, ``--robust``, ``--plant``, ``--drive-rate``."""
    from ..plants import convert

    prob = load_problem(args.problem, getattr(args, "plant_file", None))
    changes: dict[str, Any] = {}
    if getattr(args, "front_end", None):
        from ..front_ends import front_end_class

        front_end_class(args.front_end, "--front-end")
        if args.front_end != prob.front_end:
            changes["front_end"] = args.front_end
            changes["front_end_options"] = {}
    if getattr(args, "robust", None) is not None:
        if not 0 <= args.robust <= 4:
            raise ProblemError(f"--robust: must be an integer in [0, 4], got {args.robust}")
        changes["robust"] = args.robust
    if getattr(args, "plant", None):
        if args.plant not in ("linear", "nonlinear"):
            raise ProblemError(f"--plant: unknown plant {args.plant!r}; valid: linear, nonlinear")
        plant = convert(prob.plant, args.plant, prob.move.start, prob.move.end)
        changes["plant"] = plant  # solve() fits the transcription to the plant (default_transcription)
    rate = drive_rate_of(args)
    if rate is not None:
        changes["move"] = prob.move.replace(drive_rate_hz=rate)
        if prob.cycle is not None:
            changes["cycle"] = dataclasses.replace(
                prob.cycle, moves=tuple(m.replace(drive_rate_hz=rate) for m in prob.cycle.moves))
    return dataclasses.replace(prob, **changes) if changes else prob


#: Options naming input files, with how :func:`check_output_paths` names them (positionals bare).
INPUT_OPTIONS = ("problem", "solution", "log", "warm_start", "plant_file")


def _label(opt: str) -> str:
    return opt if opt in ("problem", "solution", "log") else "--" + opt.replace("_", "-")


def same_file(a: str | os.PathLike, b: str | os.PathLike) -> bool:
    """Whether two paths name one file: equal once resolved (links, ``..``), or one inode (hard links)."""
    from pathlib import Path

    if Path(a).resolve() == Path(b).resolve():
        return True
    try:
        return os.path.samefile(a, b)
    except OSError:
        return False


def check_output_paths(args: argparse.Namespace, outputs: tuple[str, ...] = ("out", "csv", "plot"),
                       inputs: tuple[str, ...] = INPUT_OPTIONS) -> None:
    """Reject unusable output paths (``outputs``: ``--out``/``--csv``/``--plot`` by default) before any
    work, so a long solve never ends in a traceback or destroys a file: a folder, a device, FIFO or
    socket (:func:`wb_ocp.io.write_target`), a figure format matplotlib cannot write, and an output
    that is also one of the ``inputs`` (``solve p.toml --out p.toml``: compared resolved, hard links
    included), naming both."""
    from pathlib import Path

    from ..io import write_target

    for opt in outputs:
        path = getattr(args, opt, None)
        if not path:
            continue
        label = "--" + opt.replace("_", "-")
        if Path(path).is_dir():
            raise ProblemError(f"{label}: {path} is a folder; give a file name")
        try:
            write_target(path)
        except ProblemError as exc:
            raise ProblemError(f"{label}: {exc}") from None
        for inp in inputs:
            src = getattr(args, inp, None)
            if inp != opt and isinstance(src, (str, os.PathLike)) and src and same_file(path, src):
                raise ProblemError(f"{label}: {path} is also the input {_label(inp)} ({src}); "
                                   "write the output to another file")
    plot = getattr(args, "plot", None) if "plot" in outputs else None
    if plot:
        from matplotlib.figure import Figure

        formats = sorted(Figure().canvas.get_supported_filetypes())
        ext = Path(plot).suffix.lstrip(".").lower()
        if ext not in formats:
            raise ProblemError(f"--plot: unknown figure format {ext!r} of {plot}; valid: {', '.join(formats)}")


def warm_start_of(args: argparse.Namespace) -> Any:
    return load_solution(args.warm_start) if getattr(args, "warm_start", None) else None


def _clean(o: Any) -> Any:
    if isinstance(o, float) and not math.isfinite(o):
        return None if math.isnan(o) else ("inf" if o > 0 else "-inf")
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    return o


#: The real stdout while :func:`wb_ocp.cli.main` sends everything else (solver logs) to stderr.
STDOUT: list[Any] = []


def stdout() -> Any:
    """Where a command's results go: the real stdout (``sys.stdout`` is stderr while a command runs)."""
    return STDOUT[-1] if STDOUT else sys.stdout


def print_json(obj: dict[str, Any]) -> None:
    stdout().write(json.dumps(_clean(obj), default=float) + "\n")


def print_table(rows: list[tuple[str, str]]) -> None:
    w = max(len(k) for k, _ in rows)
    for k, v in rows:
        print(f"{k:<{w}}  {v}", file=stdout())


def fmt_ms(t: float) -> str:
    return f"{t * 1e3:.4f} ms" if math.isfinite(t) else "not settled"
