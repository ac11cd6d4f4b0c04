"""``wb-ocp``: the command-line front door. No numerics here: every command calls the library.

Exit codes: 0 success, 1 solver failure, 2 bad input (one line on stderr, no traceback).
"""

from __future__ import annotations

import argparse
import contextlib
import ctypes
import io
import logging
import os
import sys
from collections.abc import Iterator

from .. import __version__
from ..errors import ProblemError, SolveError, WbOcpError
from ..threads import blas_threads
from . import commands

EXIT_OK, EXIT_SOLVE, EXIT_INPUT = 0, 1, 2

EPILOG = """exit codes: 0 success, 1 solver failure, 2 bad input (one line on stderr).
results (tables, --json) go to stdout; progress bars (only on a terminal), warnings and solver logs to stderr.
BLAS runs on one thread (wb-ocp's matrices are tiny): set WB_OCP_BLAS_THREADS=N (or off), or
OPENBLAS_NUM_THREADS / OMP_NUM_THREADS yourself, to choose otherwise."""


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2 (argparse's own convention)
        self.exit(EXIT_INPUT, f"wb-ocp: error: {message}\n")


def build_parser() -> argparse.ArgumentParser:
    from .common import HelpFormatter, examples

    parser = _Parser(prog="wb-ocp", description="Time-optimal, low-vibration motion commands for flexible servo axes.",
                     formatter_class=HelpFormatter, epilog=examples(
                         "wb-ocp demo",
                         "wb-ocp solve problems/thesis/descent_first_bond.toml --out descent.json --plot descent.png",
                         "wb-ocp simulate descent.json --plant nonlinear --json",
                         "wb-ocp COMMAND --help") + "\n\n" + EPILOG)
    parser.add_argument("--version", action="version", version=f"wb-ocp {__version__}")
    parser.add_argument("-v", "--verbose", action="store_true", help="log solver stages to stderr")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for register in commands.REGISTRY:
        register(sub)
    return parser


def _flush_native() -> None:
    """Flush the C library's stdout buffer (IPOPT and CasADi write through it)."""
    try:
        ctypes.CDLL(None).fflush(None)
    except (OSError, AttributeError):  # pragma: no cover - no C library handle (e.g. Windows)
        pass


@contextlib.contextmanager
def solver_output_to_stderr() -> Iterator[None]:
    """While a command runs, everything but its results goes to stderr: ``sys.stdout`` (CasADi
    prints IPOPT's log at ``print_level > 0`` through it) and, when stdout is descriptor 1, what
    native code writes there. The results (tables, ``--json``) go to the real stdout through
    :func:`wb_ocp.cli.common.stdout`."""
    from . import common

    real = sys.stdout
    try:
        on_fd1 = real.fileno() == 1
    except (AttributeError, OSError, ValueError, io.UnsupportedOperation):
        on_fd1 = False  # a replaced sys.stdout (a test capture): Python level only
    saved = None
    if on_fd1:
        real.flush()
        _flush_native()
        saved = os.dup(1)
        os.dup2(2, 1)
        real = io.TextIOWrapper(os.fdopen(saved, "wb", closefd=False), encoding=sys.stdout.encoding,
                                errors=sys.stdout.errors, line_buffering=sys.stdout.line_buffering)
    common.STDOUT.append(real)
    try:
        with contextlib.redirect_stdout(sys.stderr):
            yield
    finally:
        common.STDOUT.pop()
        try:
            real.flush()
        finally:
            if saved is not None:
                _flush_native()
                os.dup2(saved, 1)
                os.close(saved)


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr,
                        format="%(levelname)s %(name)s: %(message)s")
    try:
        with solver_output_to_stderr(), blas_threads():  # the BLAS-thread policy of wb_ocp.threads
            return int(args.func(args) or 0)
    except SolveError as exc:
        print(f"wb-ocp: solver failed ({exc.status}): {exc}", file=sys.stderr)
        return EXIT_SOLVE
    except ProblemError as exc:
        print(f"wb-ocp: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except WbOcpError as exc:
        print(f"wb-ocp: error: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except KeyboardInterrupt:
        print("wb-ocp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
