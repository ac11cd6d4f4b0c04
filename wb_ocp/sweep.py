"""Parameter sweeps: one solve per value of a plant or move parameter, in parallel.

The values are cut into contiguous chunks, one per worker; inside a chunk each solve is
warm-started from its neighbour's solution (``solve(..., warm_start=...)``), so a chunk
walks along the parameter like a continuation. The chains run on a local process pool
(the process pool of :mod:`wb_ocp.parallel`)
or, given a scheduler address, on a Dask distributed cluster (optional extra
``wb-ocp[dask]``). Workers receive the problem as TOML text and pass solutions on as
solution-file dicts (:func:`wb_ocp.io.solution_to_dict`): nothing is pickled but plain data.

Sweepable names (:data:`SWEEP_PARAMS`): the plant scales ``omega_scale``, ``zeta_scale``,
``inertia_scale``, ``damping_scale`` (applied to the design plant and, if the problem has
one, to its evaluation plant: the machine itself differs), the move's ``start`` and ``end``
(in the problem's ``[move] unit``) and its ``torque_limit``.
"""

from __future__ import annotations

import dataclasses
import math
import os
import time
from collections.abc import Callable
from concurrent.futures import FIRST_COMPLETED, wait
from pathlib import Path
from typing import Any

import numpy as np

from .errors import ProblemError, WbOcpError
from .ocp.problem import SCENARIO_KEYS, Problem
from .parallel import process_pool, progress_bar

SWEEP_PARAMS = (*SCENARIO_KEYS, "start", "end", "torque_limit")
MAX_VALUES = 10000


def parse_param(text: str) -> tuple[str, np.ndarray]:
    """``"NAME=START:STOP:COUNT"`` -> ``(name, values)`` (``COUNT`` evenly spaced values, ends included)."""
    if not isinstance(text, str) or "=" not in text:
        raise ProblemError(f"--param: expected NAME=START:STOP:COUNT, got {text!r}; "
                           f"valid names: {', '.join(SWEEP_PARAMS)}")
    name, rng = text.split("=", 1)
    name = name.strip()
    check_name(name)
    parts = rng.split(":")
    if len(parts) != 3:
        raise ProblemError(f"--param {name}: expected START:STOP:COUNT, got {rng!r}")
    try:
        start, stop = float(parts[0]), float(parts[1])
        count = int(parts[2])
    except ValueError:
        raise ProblemError(f"--param {name}: START and STOP must be numbers, COUNT an integer; got {rng!r}") from None
    if not (math.isfinite(start) and math.isfinite(stop)):
        raise ProblemError(f"--param {name}: START and STOP must be finite, got {rng!r}")
    if not 1 <= count <= MAX_VALUES:
        raise ProblemError(f"--param {name}: COUNT must be an integer in [1, {MAX_VALUES}], got {count}")
    return name, np.linspace(start, stop, count)


def check_name(name: str) -> str:
    if name not in SWEEP_PARAMS:
        raise ProblemError(f"--param: unknown parameter {name!r}; valid: {', '.join(SWEEP_PARAMS)}")
    return name


def problem_unit(text: str, problem: Problem) -> str:
    """The ``[move] unit`` of a problem file (what ``start``/``end`` values are given in)."""
    from .io import tomllib

    try:
        move = tomllib.loads(text).get("move", {})
    except tomllib.TOMLDecodeError:
        move = {}
    unit = move.get("unit") if isinstance(move, dict) else None
    return unit if isinstance(unit, str) else ("m" if problem.plant.position_unit == "m" else "rad")


def apply_value(problem: Problem, name: str, value: float, unit: str = "rad") -> Problem:
    """``problem`` with parameter ``name`` set to ``value`` (scales multiply the plant's)."""
    from .validation import finite, positive

    check_name(name)
    key = f"--param {name}={value:g}"
    if name in SCENARIO_KEYS:
        v = positive(key, value)
        plant = problem.plant.scaled(**{name: v})
        ev = problem.evaluation_plant.scaled(**{name: v}) if problem.evaluation_plant is not None else None
        return dataclasses.replace(problem, plant=plant, evaluation_plant=ev)
    if name == "torque_limit":
        return dataclasses.replace(problem, move=problem.move.replace(torque_limit=positive(key, value)))
    v = finite(key, value)
    v = math.radians(v) if unit == "deg" else v
    problem.plant.check_position(v, key, unit == "deg")
    changes: dict[str, Any] = {name: v}
    full = getattr(problem.move, f"{name}_state")
    if full is not None:  # a full state vector given: move its position entry too
        st = list(full)
        st[problem.plant.position_index] = v
        changes[f"{name}_state"] = tuple(st)
    try:
        move = problem.move.replace(**changes)
    except ProblemError as exc:
        raise ProblemError(f"{key}: {exc}") from None
    return dataclasses.replace(problem, move=move)


def solve_value(text: str, source: str, name: str, value: float, unit: str,
                warm: dict[str, Any] | None, drive_rate_hz: float | None = None
                ) -> tuple[dict[str, Any], dict[str, Any] | None]:
    """Worker task: solve one value; returns ``(report, solution dict or None)``.

    ``drive_rate_hz`` overrides ``[move] drive_rate_hz`` (a design on the drive's sample grid).

    A failed solve gives a report with ``status`` ``"failed"`` and the ``error``; the chain
    then continues cold.
    """
    from .analysis.report import solution_report
    from .design import solve_problem
    from .io import loads_problem, solution_from_dict, solution_to_dict

    prob = apply_value(loads_problem(text, source), name, value, unit)
    ws = solution_from_dict(warm, "warm start") if warm else None
    entry: dict[str, Any] = {"param": name, "value": float(value)}
    t0 = time.perf_counter()
    try:
        move = prob.move if drive_rate_hz is None else prob.move.replace(drive_rate_hz=drive_rate_hz)
        sol = solve_problem(prob, warm_start=ws, move=move)
    except WbOcpError as exc:
        entry.update({"status": "failed", "error": str(exc), "solve_time_s": time.perf_counter() - t0})
        return entry, None
    entry.update(solution_report(sol, prob.evaluation_plant))
    entry["warm_started"] = ws is not None
    entry["worker_pid"] = os.getpid()
    return entry, solution_to_dict(sol)


def chunks(n: int, workers: int) -> list[list[int]]:
    """Contiguous index chunks, as even as possible, one per worker."""
    workers = max(1, min(workers, n))
    bounds = np.linspace(0, n, workers + 1).round().astype(int)
    return [list(range(a, b)) for a, b in zip(bounds[:-1], bounds[1:]) if b > a]


def sweep(
    problem: str | os.PathLike,
    param: str,
    values: Any = None,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    progress: bool | Callable[[int, int], None] = False,
    unit: str | None = None,
    drive_rate_hz: float | None = None,
    plant_file: str | Path | None = None,
) -> dict[str, Any]:
    """Solve ``problem`` (a TOML problem file) for every value of ``param``.

    Parameters
    ----------
    problem : path of a TOML problem file
    param : a name of :data:`SWEEP_PARAMS`, or ``"NAME=START:STOP:COUNT"`` (then ``values`` is None)
    values : the values (``start``/``end`` in the problem's ``[move] unit`` unless ``unit`` is given)
    workers : parallel chains (default: the CPU count, at most one per value); 1 runs in this process
    scheduler : address of a Dask distributed scheduler (``"tcp://host:8786"``) to run the chains on
    progress : ``True`` for a tqdm bar on stderr, or a callable ``(done, total)``
    drive_rate_hz : design every value on the drive's sample grid at this rate (overrides ``[move] drive_rate_hz``)
    plant_file : a TOML file whose ``[plant]`` table replaces the problem's (``wb-ocp identify --out``)

    Returns
    -------
    dict with ``param``, ``values``, ``results`` (one ``solve --json`` report per value, in order, plus
    ``param``, ``value``, ``warm_started``), ``failed`` (count), ``workers``, ``scheduler``, ``wall_time_s``.
    """
    from .io import load_problem, loads_problem

    wall = time.perf_counter()
    path = Path(problem)
    load_problem(path, plant_file)  # errors name the file and key
    text = path.read_text(encoding="utf-8")
    if plant_file is not None:
        from .io import replace_plant_table

        text = replace_plant_table(text, plant_file, str(path))
    prob = loads_problem(text, str(path))
    if values is None:
        param, values = parse_param(param)
    check_name(param)
    vals = np.atleast_1d(np.asarray(values, dtype=float))
    if vals.ndim != 1 or vals.size == 0 or vals.size > MAX_VALUES:
        raise ProblemError(f"--param {param}: expected 1 to {MAX_VALUES} values")
    unit = unit or problem_unit(text, prob)
    if prob.cycle is not None:
        raise ProblemError(f"{path}: sweep takes a single-move problem ([move]), not a [cycle]")
    if drive_rate_hz is not None:
        prob.move.replace(drive_rate_hz=drive_rate_hz)  # validated here, before any work
    for v in vals:  # validate every value before any work starts
        apply_value(prob, param, float(v), unit)
    n = vals.size
    if workers is None:
        workers = min(os.cpu_count() or 1, n)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ProblemError(f"--workers: must be an integer >= 1, got {workers!r}")
    groups = chunks(n, workers)
    results: list[dict[str, Any] | None] = [None] * n
    bar, report = _progress(progress, n)
    args = (text, str(path), param)
    try:
        if scheduler is not None:
            _run_dask(scheduler, groups, vals, args, unit, results, report, drive_rate_hz)
        elif len(groups) == 1:
            warm = None
            for i in groups[0]:
                results[i], warm = solve_value(*args, float(vals[i]), unit, warm, drive_rate_hz)
                report()
        else:
            _run_pool(len(groups), groups, vals, args, unit, results, report, drive_rate_hz)
    finally:
        if bar is not None:
            bar.close()
    out = [r for r in results if r is not None]
    return {
        "param": param, "unit": unit if param in ("start", "end") else None, "values": [float(v) for v in vals],
        "results": out, "failed": sum(1 for r in out if r.get("status") == "failed"),
        "workers": len(groups), "scheduler": scheduler, "wall_time_s": time.perf_counter() - wall,
    }


def sweep_curves(result: dict[str, Any]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(values, {"move time (ms)": ...})`` of a sweep result for :func:`wb_ocp.plotting.plot_curves`
    (failed values are NaN, leaving gaps)."""
    x = np.array([r["value"] for r in result["results"]], float)
    t = np.array([r["move_time_s"] * 1e3 if r.get("status") != "failed" else np.nan for r in result["results"]])
    return x, {"move time (ms)": t}


def _progress(progress: Any, n: int) -> tuple[Any, Callable[[], None]]:
    done = [0]
    if callable(progress):
        def report() -> None:
            done[0] += 1
            progress(done[0], n)

        return None, report
    if progress:
        bar = progress_bar(n, "sweep")
        return bar, lambda: bar.update(1)
    return None, lambda: None


def _run_pool(n_workers: int, groups: list[list[int]], vals: np.ndarray, args: tuple, unit: str,
              results: list, report: Callable[[], None], drive_rate_hz: float | None = None) -> None:
    with process_pool(n_workers) as ex:
        pos = [0] * len(groups)
        running = {ex.submit(solve_value, *args, float(vals[g[0]]), unit, None, drive_rate_hz): c
                   for c, g in enumerate(groups)}
        while running:
            finished, _ = wait(running, return_when=FIRST_COMPLETED)
            for fut in finished:
                c = running.pop(fut)
                entry, sol = fut.result()
                results[groups[c][pos[c]]] = entry
                report()
                pos[c] += 1
                if pos[c] < len(groups[c]):  # the chain's next value, warm-started from this one
                    nxt = ex.submit(solve_value, *args, float(vals[groups[c][pos[c]]]), unit, sol, drive_rate_hz)
                    running[nxt] = c


def _run_dask(address: str, groups: list[list[int]], vals: np.ndarray, args: tuple, unit: str,
              results: list, report: Callable[[], None], drive_rate_hz: float | None = None) -> None:
    try:
        from distributed import Client, as_completed
    except ImportError:
        raise ProblemError("--scheduler: Dask distributed is not installed; pip install 'wb-ocp[dask]'") from None
    if not isinstance(address, str) or not address:
        raise ProblemError(f"--scheduler: expected a scheduler address such as tcp://127.0.0.1:8786, got {address!r}")
    import logging

    quiet = logging.getLogger("distributed")
    level = quiet.level
    quiet.setLevel(logging.CRITICAL)  # its connection retries would print several lines
    try:
        client = Client(address, timeout=10)
    except (OSError, TimeoutError, ValueError) as exc:
        raise ProblemError(f"--scheduler: cannot connect to {address!r}: {exc}") from None
    finally:
        quiet.setLevel(level)
    try:
        index: dict[Any, int] = {}
        futures, keep = [], []
        for g in groups:
            prev = None
            for i in g:
                # the previous value's solution dict (element 1) seeds this one; Dask resolves it on the worker
                warm = client.submit(_second, prev, pure=False) if prev is not None else None
                prev = client.submit(solve_value, *args, float(vals[i]), unit, warm, drive_rate_hz, pure=False)
                index[prev.key] = i
                futures.append(prev)
                keep.append(warm)
        for fut in as_completed(futures):
            entry, _ = fut.result()
            results[index[fut.key]] = entry
            report()
    finally:
        client.close()


def _second(pair: tuple[Any, Any]) -> Any:
    return pair[1]


__all__ = ["sweep", "parse_param", "apply_value", "solve_value", "chunks", "sweep_curves", "SWEEP_PARAMS"]
