"""The drive table of a solution and its own verdict (README "From a design to a drive"). Numerics only.

A drive plays a table of ``N`` rows at a fixed rate ``r`` (period ``Ts = 1/r``): row ``k`` is
held on ``[k Ts, (k+1) Ts)``; from ``N Ts`` on the drive holds ``hold_after`` (the gravity hold
torque on the nonlinear plant, 0 on the linear model), and before ``t = 0`` ``hold_before``.

* **At the design rate** (a solution designed with ``drive_rate_hz``, exported at that rate) the
  rows are exactly the designed samples: ``N`` = the design's samples, nothing recomputed.
* **At any other rate, or for a continuous design**, the rows are an impulse-preserving resample:
  row ``k`` is the mean of the command over ``[k Ts, (k+1) Ts)``, the exact integral of the
  piecewise zero-/first-order-hold command divided by ``Ts`` (not a point value). The command
  is extended by ``hold_after`` beyond its end, so ``N = ceil(T r)`` and the last row averages
  the command's tail with ``hold_after`` over the last period; the table's move time is
  ``N Ts >= T``. Hence ``sum(rows) Ts = int_0^{N Ts} u dt`` exactly (up to rounding).

:func:`play_table` plays the table back as the drive does (a zero-order-hold
:class:`~wb_ocp.command.Command` on the rows, then ``hold_after``) on a plant with
:func:`wb_ocp.analysis.evaluate` (scipy DOP853, not the design's integrator) and returns the
table's own verdict.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..plants.base import Plant
from .report import nominal_plant
from .vibration import DEFAULT_POSITION_TOL, DEFAULT_VELOCITY_TOL, end_tolerances, end_verdict, evaluate  # noqa: F401

#: Fewest and most rows a drive table may have.
MIN_ROWS = 3
MAX_ROWS = 10_000_000
#: Two rates closer than this (relative) are the same rate.
RATE_RTOL = 1e-9


@dataclass(frozen=True)
class DriveTable:
    """A drive's torque table.

    Attributes
    ----------
    rate_hz : the drive's sample rate ``r`` (Hz); row ``k`` is held on ``[k/r, (k+1)/r)``
    values : (N,) rows (plant input units)
    hold_after : input the drive holds from ``N / r`` on
    hold_before : input before ``t = 0``
    resampled : ``False`` if the rows are exactly the designed samples
    design_rate_hz : the solution's design rate (``None`` for a continuous design)
    """

    rate_hz: float
    values: np.ndarray
    hold_after: float
    hold_before: float
    resampled: bool
    design_rate_hz: float | None = None

    @property
    def rows(self) -> int:
        return int(self.values.size)

    @property
    def times_s(self) -> np.ndarray:
        """(N,) start of each row's hold period, ``k / rate``."""
        return np.arange(self.rows) / self.rate_hz

    @property
    def move_time_s(self) -> float:
        return self.rows / self.rate_hz

    def command(self) -> Command:
        """The table as the drive plays it: a zero-order-hold :class:`Command`."""
        return Command(np.arange(self.rows + 1) / self.rate_hz, self.values, "zoh", hold_after=self.hold_after,
                       hold_before=self.hold_before, label=f"drive table at {self.rate_hz:g} Hz")


def check_rate(rate_hz: Any, key: str = "rate") -> float:
    """``rate_hz`` as a positive finite float, or :class:`ProblemError` naming ``key``."""
    if isinstance(rate_hz, bool) or not isinstance(rate_hz, (int, float)) or not (0 < rate_hz < math.inf):
        raise ProblemError(f"{key}: must be a positive number of Hz, got {rate_hz!r}")
    return float(rate_hz)


def same_rate(a: float, b: float) -> bool:
    return abs(a - b) <= RATE_RTOL * max(abs(a), abs(b))


def row_count(duration_s: float, rate_hz: float, key: str = "rate") -> int:
    """``ceil(T r)`` (a product within 1e-12 (relative) of an integer counts as that integer), bounded to
    ``[MIN_ROWS, MAX_ROWS]`` with a :class:`ProblemError` naming ``key``."""
    x = duration_s * rate_hz
    n = int(round(x)) if abs(x - round(x)) <= 1e-12 * max(1.0, x) else int(math.ceil(x))
    if n < MIN_ROWS:
        raise ProblemError(f"{key}: {rate_hz:g} Hz gives {n} sample(s) for a {duration_s * 1e3:.4g} ms move; "
                           f"need at least {MIN_ROWS} (a rate >= {MIN_ROWS / duration_s:.4g} Hz)")
    if n > MAX_ROWS:
        raise ProblemError(f"{key}: {rate_hz:g} Hz gives {n} rows for a {duration_s * 1e3:.4g} ms move; "
                           f"at most {MAX_ROWS} (a rate <= {MAX_ROWS / duration_s:.4g} Hz)")
    return n


def period_means(command: Command, rate_hz: float, rows: int) -> np.ndarray:
    """(rows,) mean of ``command`` (extended by ``hold_after``) over each ``[k Ts, (k+1) Ts)``.

    Exact for piecewise-constant and piecewise-linear commands: the union of the sample grid
    and the command's knots cuts time into sub-intervals on which the command is linear, where
    the midpoint rule is exact; each row sums its sub-intervals (no cumulative differences).
    """
    grid = np.arange(rows + 1) / rate_hz
    knots = command.knots_s[(command.knots_s > 0) & (command.knots_s < grid[-1])]
    cuts = np.unique(np.concatenate([grid, knots]))
    a, b = cuts[:-1], cuts[1:]
    h = b - a
    mid = 0.5 * (a + b)
    piece = command.torque(mid) * h
    row = np.clip(np.searchsorted(grid, mid, side="right") - 1, 0, rows - 1)
    return np.bincount(row, weights=piece, minlength=rows) * rate_hz


def design_samples(sol: Any) -> np.ndarray | None:
    """The designed samples of a solution designed at a drive rate, or ``None``.

    ``None`` if ``sol.move.drive_rate_hz`` is unset or the command is not a zero-order hold on
    exactly ``arange(N+1) / drive_rate_hz``.
    """
    rate = sol.move.drive_rate_hz
    cmd = sol.command
    if rate is None or cmd.hold != "zoh":
        return None
    n = cmd.values.size
    grid = np.arange(n + 1) / rate
    if not np.allclose(cmd.knots_s, grid, rtol=0.0, atol=1e-9 / rate):
        return None
    return cmd.values.copy()


def drive_table(sol: Any, rate_hz: float | None = None, *, resample: bool = False, key: str = "rate") -> DriveTable:
    """The table a drive at ``rate_hz`` plays for solution ``sol``.

    Parameters
    ----------
    sol : a :class:`~wb_ocp.solution.Solution` (anything with ``.command`` and ``.move``)
    rate_hz : drive rate (Hz); default the solution's design rate ``sol.move.drive_rate_hz``
    resample : allow a rate other than the design rate of a sampled design (impulse-preserving
        resample); a continuous design is always resampled
    key : name used in error messages (``"--rate"`` from the CLI)

    Raises
    ------
    ProblemError
        A rate that is not a positive finite number, gives fewer than ``MIN_ROWS`` or more than
        ``MAX_ROWS`` rows, is missing for a continuous design, or differs from the design rate
        without ``resample`` (the message names both rates).
    """
    cmd = sol.command
    design_rate = sol.move.drive_rate_hz
    if rate_hz is None:
        if design_rate is None:
            raise ProblemError(f"{key}: required for a continuous design (the solution has no drive_rate_hz)")
        rate_hz = design_rate
    rate = check_rate(rate_hz, key)
    samples = design_samples(sol)
    if samples is not None and same_rate(rate, design_rate):
        row_count(cmd.duration_s, design_rate, key)
        return DriveTable(float(design_rate), samples, float(cmd.hold_after), float(cmd.hold_before), False,
                          float(design_rate))
    if design_rate is not None and not same_rate(rate, design_rate) and not resample:
        raise ProblemError(f"{key}: {rate:g} Hz differs from the solution's design rate {design_rate:g} Hz; "
                           f"export at {design_rate:g} Hz, or add --resample to resample the table and judge it")
    n = row_count(cmd.duration_s, rate, key)
    return DriveTable(rate, period_means(cmd, rate, n), float(cmd.hold_after), float(cmd.hold_before), True,
                      None if design_rate is None else float(design_rate))


@dataclass
class TableVerdict:
    """What a drive table does on a plant (SI units; positions in the plant's units).

    ``within_limit``: residual <= ``vibration_limit_m_s2`` and ``|end_position_error| <=
    position_tol``; ``at_rest``: that, and ``|end_velocity| <= velocity_tol``. The end is the
    table's end ``rows / rate_hz``.
    """

    rows: int
    rate_hz: float
    hold_after: float
    move_time_s: float
    residual_vibration_m_s2: float
    end_position_error: float
    end_velocity: float
    settling_time_s: float
    at_rest: bool
    within_limit: bool
    vibration_limit_m_s2: float
    position_tol: float
    velocity_tol: float
    resampled: bool
    design_rate_hz: float | None
    plant: str

    def to_dict(self) -> dict[str, Any]:
        from dataclasses import asdict

        return asdict(self)


def play_table(table: DriveTable, sol: Any, plant: Plant | None = None, *,
               position_tol: float | None = None, velocity_tol: float | None = None,
               after_s: float | None = None) -> TableVerdict:
    """Play ``table`` as the drive does on ``plant`` and judge it against ``sol.move``.

    Parameters
    ----------
    table : from :func:`drive_table`
    sol : the solution (its move gives start, end and the vibration limit)
    plant : evaluation plant; default the solution's nominal design plant (no robust copies)
    position_tol : end-position tolerance (plant position units); default
        ``DEFAULT_POSITION_TOL * |end - start|``
    velocity_tol : end-velocity tolerance of ``at_rest``; default
        ``DEFAULT_VELOCITY_TOL * |end - start| / move_time``
    after_s : window simulated after the table (default: :func:`wb_ocp.analysis.simulate`'s)
    """
    plant = plant if plant is not None else nominal_plant(sol)
    move = sol.move
    ptol, vtol = end_tolerances(move, table.move_time_s, position_tol, velocity_tol)
    rep, _ = evaluate(table.command(), plant, target=move.end, limit=move.vibration_limit, start=move.start,
                      after_s=after_s)
    within, at_rest = end_verdict(rep.residual_vibration_m_s2, rep.end_position_error, rep.end_velocity,
                                  move.vibration_limit, ptol, vtol)
    return TableVerdict(
        rows=table.rows, rate_hz=table.rate_hz, hold_after=table.hold_after, move_time_s=table.move_time_s,
        residual_vibration_m_s2=rep.residual_vibration_m_s2, end_position_error=rep.end_position_error,
        end_velocity=rep.end_velocity, settling_time_s=rep.settling_time_s,
        at_rest=at_rest, within_limit=within,
        vibration_limit_m_s2=float(move.vibration_limit), position_tol=ptol, velocity_tol=vtol,
        resampled=table.resampled, design_rate_hz=table.design_rate_hz, plant=rep.plant,
    )


def reference_at(sol: Any, times_s: np.ndarray, plant: Plant | None = None) -> np.ndarray:
    """(len(times_s), nx) states of the design plant (default nominal, no robust copies) driven by
    the designed command ``sol.command``, exactly at ``times_s`` (>= 0, increasing).

    The command is re-knotted at ``times_s`` (same function, more pieces) so that the one
    integrator helper :func:`wb_ocp.analysis.simulate` restarts, and reports, at each of them.
    """
    from .simulate import simulate

    plant = plant if plant is not None else nominal_plant(sol)
    times = np.asarray(times_s, float)
    if times.ndim != 1 or times.size == 0 or times[0] < 0 or np.any(np.diff(times) <= 0):
        raise ProblemError("times_s: expected increasing times >= 0")
    cmd = sol.command
    end = max(float(times[-1]), cmd.duration_s)
    T = cmd.duration_s
    if cmd.hold == "zoh":
        # a command knot within rounding of a sample time is that sample time (no sliver pieces)
        tol = 1e-12 * max(end, 1e-300)
        j = np.clip(np.searchsorted(times, cmd.knots_s), 1, times.size - 1) if times.size > 1 else None
        if j is not None:
            near = np.minimum(np.abs(cmd.knots_s - times[j - 1]), np.abs(cmd.knots_s - times[j])) <= tol
        else:
            near = np.abs(cmd.knots_s - times[0]) <= tol
        keep = cmd.knots_s[~near]
        knots = np.unique(np.concatenate([[0.0], keep, times] + ([[end]] if end - times[-1] > tol else [])))
        values = cmd.torque(0.5 * (knots[:-1] + knots[1:])) if knots.size > 1 else np.array([])
        hold = "zoh"
    else:
        inner = np.unique(np.concatenate([cmd.knots_s, times[times < T]]))
        after = np.unique(np.concatenate([[T], times[times > T], [end]]))
        knots = np.concatenate([inner, after])
        values = np.concatenate([cmd.torque(inner[:-1]), [cmd.values[-1]], np.full(after.size, cmd.hold_after)])
        hold = "foh"
    if knots.size < 2:
        knots = np.array([0.0, max(end, 1e-12)])
        values = np.full(1 if hold == "zoh" else 2, cmd.torque(np.array([0.0]))[0])
    ext = Command(knots, values, hold, hold_after=cmd.hold_after, hold_before=cmd.hold_before)
    traj = simulate(ext, plant, after_s=0.0, start=sol.move.start)
    idx = np.searchsorted(traj.t, times - 1e-15 * max(end, 1.0))
    idx = np.clip(idx, 0, traj.t.size - 1)
    if np.max(np.abs(traj.t[idx] - times)) > 1e-12 * max(end, 1.0):
        raise ProblemError("reference: internal error, sample times not on the simulation grid")
    return traj.x[idx]
