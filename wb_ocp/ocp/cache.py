"""The one cache of built solvers and compiled CasADi Functions.

Building an NLP solver or a Newton Function costs 10-1000x its solve, so everything built for a
*structure* (plant spec, front-end schedule, grid, end condition, solver settings; never the move's
numbers, which enter as parameters and bounds) is kept here, least recently used first out.
Keys are tuples ``(namespace, structure key)``: ``"nlp"`` for multiple-shooting transcriptions,
``"stepper"`` for numeric plant steps, ``"newton"`` for the bang-bang re-solve Functions.
Per-object memos (a plant's own exact-step Function) live on the object instead.
The cache is per process: worker processes of a cycle or sweep build their own
(see :mod:`wb_ocp.parallel`).

On disk (:func:`saved_function`, :func:`compiled_function`): CasADi Functions saved (``Function.save``)
or compiled to shared libraries (C code generation: by default for the small ones that compile in well under a
second, the arc Newton's RK4 step of each parameter family; the large ones opt-in by ``WB_OCP_COMPILE=1``;
``WB_OCP_COMPILE=0`` none) once per machine,
in ``WB_OCP_CACHE_DIR`` (default ``$XDG_CACHE_HOME/wb_ocp`` or ``~/.cache/wb_ocp``; ``off`` disables
it), in a folder per CasADi and wb_ocp version (:func:`version_tag`: a new version never loads an old
file), written atomically (a temporary file renamed into place, so concurrent writers are safe).
Measured: a saved ``nlpsol`` loads no faster than it builds (0.12 vs 0.11 s), so only compiled code is
worth keeping; the sampled NLP's compiled step blocks evaluate ~8x faster than the virtual machine.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import threading
from collections import OrderedDict
from collections.abc import Callable, Hashable, Iterator
from typing import Any

#: Entries kept (a transcription of the robust nonlinear descent holds ~10 MB).
CACHE_SIZE = 64


class Cache:
    """LRU cache ``key -> built object``, with hit and miss counts; safe to share between threads (a cycle's
    moves designed in threads, :mod:`wb_ocp.parallel`): one object per key, the first one stored."""

    def __init__(self, size: int = CACHE_SIZE) -> None:
        self.size = size
        self._d: OrderedDict[Hashable, Any] = OrderedDict()
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(self, key: Hashable, build: Callable[[], Any]) -> Any:
        """The object under ``key``, built by ``build()`` on first use. The build runs outside the lock (builds
        nest: a solver's build gets its Functions from the cache); two threads that miss the same key both build,
        and both get the object stored first."""
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                self.hits += 1
                return self._d[key]
            self.misses += 1
        obj = build()
        with self._lock:
            if key in self._d:
                self._d.move_to_end(key)
                return self._d[key]
            self._d[key] = obj
            if len(self._d) > self.size:
                self._d.popitem(last=False)
        return obj

    def __contains__(self, key: Hashable) -> bool:
        with self._lock:
            return key in self._d

    def __len__(self) -> int:
        with self._lock:
            return len(self._d)

    def clear(self) -> None:
        with self._lock:
            self._d.clear()


#: The process-wide cache.
CACHE = Cache()


def structure_key(*parts: Any) -> str:
    """A stable digest of JSON-able ``parts`` (plant specs, names, sizes, settings)."""
    return hashlib.sha1(json.dumps(parts, sort_keys=True, default=str).encode()).hexdigest()


# ---------------------------------------------------------------------------------------
# on disk: CasADi Functions saved or compiled once per machine, reused by every later process

#: Folder of the on-disk cache (default: ``$XDG_CACHE_HOME/wb_ocp`` or ``~/.cache/wb_ocp``); ``off`` or
#: an empty value disables it.
CACHE_DIR_ENV = "WB_OCP_CACHE_DIR"
#: ``1`` compiles the Functions that :func:`compiled_function` is given (C code generation and the C
#: compiler of :data:`CC_ENV`, default ``cc``) on a cache miss; unset, only the ``eager`` ones (the arc Newton's
#: RK4 step: 0.2-0.5 s once per parameter family, then ~3x faster than the virtual machine); ``0``, none. A
#: Function not compiled is used compiled where it is already on disk. Compiling the sample-step derivatives of
#: the robust lagged slider crank takes 10-40 s once (they then evaluate ~8x faster than CasADi's virtual
#: machine), which a first run should not pay unasked.
COMPILE_ENV = "WB_OCP_COMPILE"
CC_ENV = "WB_OCP_CC"
#: C compiler flags; the optimisation level is the caller's (:func:`compiled_function`): ``-O1`` for the
#: large sample-step derivative blocks (~2x quicker to compile than ``-O2``, as fast to run), ``-O2`` for the
#: small RK4 step of the arc Newton (``-O1`` ran it 4x slower).
CFLAGS = ("-shared", "-fPIC")
#: What the cached files depend on: a new CasADi or wb_ocp version uses a new folder (old ones are left).
DISK_COUNTS = {"loaded": 0, "built": 0, "compiled": 0, "failed": 0}


def version_tag() -> str:
    """The cache folder's name: the CasADi and wb_ocp versions the files were made by."""
    import casadi as ca

    from .. import __version__

    return f"casadi-{ca.__version__}_wb_ocp-{__version__}"


def disk_cache_dir() -> Any:
    """The on-disk cache folder of this CasADi and wb_ocp version (a ``pathlib.Path``), or None if disabled."""
    import os
    from pathlib import Path

    env = os.environ.get(CACHE_DIR_ENV)
    if env is not None and env.strip().lower() in ("", "off", "0", "none"):
        return None
    base = Path(env) if env else Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "wb_ocp"
    return base / version_tag()


def _atomic_target(path: Any, write: Callable[[str], None]) -> None:
    """``write(tmp)`` into a fresh temporary file next to ``path``, then rename it onto ``path`` (atomic:
    a reader or a concurrent writer sees no file or a whole one; the last complete writer wins)."""
    import os
    import tempfile

    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.unlink(tmp)


def saved_function(key: str, build: Callable[[], Any]) -> Any:
    """The CasADi Function ``build()`` makes, saved on disk under ``key`` (``Function.save``) and loaded by
    later processes (``Function.load``) instead of being rebuilt. A file that does not load is rebuilt."""
    import casadi as ca

    d = disk_cache_dir()
    if d is None:
        return build()
    path = d / f"{key}.casadi"
    if path.exists():
        try:
            f = ca.Function.load(str(path))
            DISK_COUNTS["loaded"] += 1
            return f
        except Exception:  # a file of another build or a damaged one: make it again
            DISK_COUNTS["failed"] += 1
    f = build()
    DISK_COUNTS["built"] += 1
    try:
        _atomic_target(path, lambda tmp: f.save(tmp))
    except OSError:  # a read-only cache folder: work without it
        DISK_COUNTS["failed"] += 1
    return f


def compile_enabled(eager: bool = False) -> bool:
    """Whether a Function missing on disk is compiled: :data:`COMPILE_ENV` set on; for an ``eager`` caller (a small
    Function, compiled in well under a second: :func:`compiled_function`) also where it is unset (``0`` keeps
    CasADi's virtual machine either way)."""
    import os

    v = os.environ.get(COMPILE_ENV, "").strip().lower()
    return v in ("1", "true", "yes", "on") or (eager and v == "")


@contextlib.contextmanager
def compiling_by_default() -> Iterator[None]:
    """Inside the block, compile (:data:`COMPILE_ENV` ``= 1``) unless the user set :data:`COMPILE_ENV`
    (either way: ``WB_OCP_COMPILE=0`` keeps the virtual machine). Worker processes started inside the
    block inherit it. Without a C compiler nothing is compiled (:func:`compiled_function` falls back)."""
    import os

    if os.environ.get(COMPILE_ENV) is not None:
        yield
        return
    os.environ[COMPILE_ENV] = "1"
    try:
        yield
    finally:
        os.environ.pop(COMPILE_ENV, None)


def compiled_function(f: Any, key: str | None = None, optimise: str = "-O1", eager: bool = False) -> Any:
    """``f`` compiled to a shared library in the on-disk cache (CasADi C code generation), loaded by
    ``casadi.external``; ``f`` itself when there is no compiled copy and compiling is not enabled
    (:func:`compile_enabled`; ``eager``: also when :data:`COMPILE_ENV` is unset, for a Function that compiles in
    well under a second, the arc Newton's RK4 step) or fails. ``key`` defaults to a digest of ``f``'s own
    serialisation (another plant, robust order or CasADi version is another file). Kept per process in
    :data:`CACHE`."""
    if disk_cache_dir() is None:  # nothing on disk to load or keep: f itself (its serialisation, the key, is ~5 ms)
        return f
    if key is None:
        key = structure_key(f.serialize(), optimise)
    return CACHE.get(("compiled", key, optimise), lambda: _compiled(f, key, optimise, eager))


def _compiled(f: Any, key: str, optimise: str = "-O1", eager: bool = False) -> Any:
    import os
    import shutil
    import subprocess
    import tempfile
    from pathlib import Path

    import casadi as ca

    d = disk_cache_dir()
    if d is None:
        return f
    name = f"wb_{key[:16]}"
    so = d / f"{name}.so"
    if so.exists():
        try:
            g = ca.external(name, str(so))
            DISK_COUNTS["loaded"] += 1
            return g
        except Exception:
            DISK_COUNTS["failed"] += 1
    if not compile_enabled(eager) or not f.is_a("SXFunction"):
        return f
    cc = os.environ.get(CC_ENV) or "cc"
    if shutil.which(cc) is None:
        return f
    try:
        with tempfile.TemporaryDirectory() as tmpd:
            g = ca.Function(name, f.sx_in(), f.call(f.sx_in()), f.name_in(), f.name_out())  # renamed
            cg = ca.CodeGenerator(f"{name}.c", {"with_header": False})
            cg.add(g)
            cg.generate(tmpd + os.sep)
            src = Path(tmpd) / f"{name}.c"
            _atomic_target(so, lambda tmp: subprocess.run([cc, optimise, *CFLAGS, str(src), "-o", tmp], check=True,
                                                          capture_output=True))
        DISK_COUNTS["compiled"] += 1
        return ca.external(name, str(so))
    except (OSError, subprocess.CalledProcessError, RuntimeError):
        DISK_COUNTS["failed"] += 1
        return f
