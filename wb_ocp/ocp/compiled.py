"""Small SX Functions compiled to C once and kept on disk (issue 11: "JIT or codegen, cached on disk by structure").

:func:`compiled` generates C for a CasADi SX Function, compiles it with the system's C compiler and
loads it with ``casadi.external``; the shared library is kept under a key made of the Function's
own serialisation (so a change of plant, robust order or CasADi version is another file), so a fresh
process loads it in about a millisecond instead of compiling again. Used for the RK4 step with its
Jacobians that the nonlinear arc Newton (:mod:`wb_ocp.front_ends.bang_bang.arc_newton`) evaluates
thousands of times per solve: compiled (``-O2``) it runs about 6x faster than CasADi's SX virtual
machine (0.11 ms against 0.69 ms for 48 steps of the robust plant, measured 2026-12-15 on the CI box).

Opt-in: ``WB_OCP_COMPILE=1`` in the environment. Off by default because every plant structure
(robust order, lag, each parameter scale of a sweep) is its own library, and compiling one costs
0.7-1.5 s (5 s on a loaded 2-core box), more than the nonlinear move it speeds up; worth it when
the same plant designs many moves (a cycle, repeated runs). Everything falls back to the
uncompiled Function: not enabled, no compiler, or a failed compile. The folder is ``WB_OCP_CACHE_DIR`` or
``$XDG_CACHE_HOME/wb_ocp/compiled`` (default ``~/.cache/wb_ocp/compiled``); files are written to a
temporary name and renamed, so concurrent processes never load half a library.
"""

from __future__ import annotations

import hashlib
import logging
import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import casadi as ca

log = logging.getLogger(__name__)

#: Compiler flags (``-O2``: 6x the SX virtual machine; ``-O1`` compiled faster but ran 4x slower than ``-O2``).
FLAGS = ("-O2", "-shared", "-fPIC")
_MEMO: dict[str, ca.Function] = {}


def cache_dir() -> Path:
    """The folder of the compiled libraries (module docstring)."""
    if os.environ.get("WB_OCP_CACHE_DIR"):
        return Path(os.environ["WB_OCP_CACHE_DIR"])
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "wb_ocp" / "compiled"


def _compiler() -> str | None:
    if os.environ.get("WB_OCP_COMPILE", "0") != "1":
        return None
    return shutil.which(os.environ.get("CC", "cc")) or shutil.which("gcc")


def compiled(fn: ca.Function) -> ca.Function:
    """``fn`` compiled to C and loaded from the disk cache (built on first use), or ``fn`` itself if that fails."""
    cc = _compiler()
    if cc is None or not fn.is_a("SXFunction"):
        return fn
    key = hashlib.sha1((ca.__version__ + " ".join(FLAGS) + fn.serialize()).encode()).hexdigest()[:20]
    if key in _MEMO:
        return _MEMO[key]
    folder = cache_dir()
    name = f"{fn.name()}_{key}"
    lib = folder / f"{name}.so"
    try:
        if not lib.exists():
            folder.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=folder) as tmp:
                fn_named = ca.Function(name, fn.sx_in(), fn.call(fn.sx_in()), fn.name_in(), fn.name_out())
                gen = ca.CodeGenerator(f"{name}.c", {"with_header": False})
                gen.add(fn_named)
                gen.generate(tmp + os.sep)
                src = Path(tmp) / f"{name}.c"
                out = Path(tmp) / f"{name}.so"
                subprocess.run([cc, *FLAGS, str(src), "-o", str(out)], check=True, capture_output=True, timeout=120)
                os.replace(out, lib)
        ext = ca.external(name, str(lib))
    except (OSError, RuntimeError, subprocess.SubprocessError) as exc:
        log.info("compiling %s failed (%s): using CasADi's virtual machine", fn.name(), exc)
        return fn
    _MEMO[key] = ext
    return ext
