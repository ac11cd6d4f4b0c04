"""Small checks shared by every dataclass and loader: one place for the error wording."""

from __future__ import annotations

import math
from typing import Any

from .errors import ProblemError


def finite(key: str, value: Any) -> float:
    """Return ``value`` as a float, or raise naming ``key`` if it is not a finite number."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ProblemError(f"{key}: expected a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ProblemError(f"{key}: must be finite, got {value!r}")
    return v


def boolean(key: str, value: Any) -> bool:
    """``value`` if it is ``true``/``false``; a string such as ``"false"`` is an error, not truthy."""
    if not isinstance(value, bool):
        raise ProblemError(f"{key}: expected true or false, got {value!r}")
    return value


def positive(key: str, value: Any) -> float:
    v = finite(key, value)
    if v <= 0.0:
        raise ProblemError(f"{key}: must be > 0, got {value!r}")
    return v


def nonnegative(key: str, value: Any) -> float:
    v = finite(key, value)
    if v < 0.0:
        raise ProblemError(f"{key}: must be >= 0, got {value!r}")
    return v


def in_range(key: str, value: Any, lo: float, hi: float) -> float:
    v = finite(key, value)
    if not lo <= v <= hi:
        raise ProblemError(f"{key}: must be in [{lo:g}, {hi:g}], got {value!r}")
    return v


def integer(key: str, value: Any, lo: int, hi: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        raise ProblemError(f"{key}: expected an integer in [{lo}, {hi}], got {value!r}")
    if not lo <= value <= hi:
        raise ProblemError(f"{key}: must be an integer in [{lo}, {hi}], got {value!r}")
    return int(value)


def choice(key: str, value: Any, valid: tuple[str, ...] | list[str]) -> str:
    if not isinstance(value, str) or value not in valid:
        raise ProblemError(f"{key}: unknown value {value!r}; valid: {', '.join(valid)}")
    return value


def no_unknown_keys(section: str, table: dict, valid: set[str] | tuple[str, ...]) -> None:
    unknown = sorted(set(table) - set(valid))
    if unknown:
        where = f"[{section}] " if section else ""
        raise ProblemError(
            f"{where}unknown key {unknown[0]!r}; valid keys: {', '.join(sorted(valid))}"
        )


#: Longest name accepted as a file-name stem (UTF-8 bytes; file systems allow 255 with the suffix).
MAX_STEM_BYTES = 200


def file_stem(key: str, value: Any, allow_empty: bool = False) -> str:
    """``value`` if it is a plain file-name stem: a string without path separators (``/``, ``\\``),
    ``..``, NUL or other control characters, not ``.``, at most :data:`MAX_STEM_BYTES` bytes; empty
    only if ``allow_empty``. Names that become file names (cycle moves) are checked with it, so a
    problem file cannot write outside the output folder."""
    if not isinstance(value, str):
        raise ProblemError(f"{key}: expected a string, got {type(value).__name__} {value!r}")
    if not value:
        if allow_empty:
            return value
        raise ProblemError(f"{key}: must not be empty")
    bad = next((c for c in value if ord(c) < 32 or ord(c) == 127), None)
    if bad is not None:
        raise ProblemError(f"{key}: control character {bad!r} in {value!r}; give a plain file-name stem")
    for sep in ("/", "\\"):
        if sep in value:
            raise ProblemError(f"{key}: path separator {sep!r} in {value!r}; give a plain file-name stem")
    if ".." in value or value == ".":
        raise ProblemError(f"{key}: {value!r} contains '..' or is '.'; give a plain file-name stem")
    if len(value.encode("utf-8", "surrogatepass")) > MAX_STEM_BYTES:
        raise ProblemError(f"{key}: longer than {MAX_STEM_BYTES} bytes ({value[:20]!r}...)")
    return value
