"""Matplotlib figures only: every number plotted is computed elsewhere and passed in.

Headless (Agg) by default; each function returns the Figure and saves it if given a path.
"""

from __future__ import annotations

from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402


def _save(fig: Any, path: Any) -> Any:
    if path:
        from pathlib import Path

        Path(path).parent.mkdir(parents=True, exist_ok=True)
        fig.savefig(path, dpi=120, bbox_inches="tight")
        plt.close(fig)
    return fig


#: Time shown after the end of a move, as a fraction of its duration (the residual vibration is there).
AFTER_MOVE_FRACTION = 0.35
#: Half-height of the zoomed tip-acceleration panel, in vibration limits (at least; more if it rings more).
ZOOM_LIMITS = 4.0

_UNIT_NAMES = {"N*m": "N·m", "N": "N"}


def input_label(unit: str) -> str:
    """The input axis label of a plant's input unit: ``torque (N·m)`` or ``force (N)``."""
    return f"{'force' if unit == 'N' else 'torque'} ({_UNIT_NAMES.get(unit, unit)})"


def _time_scale(duration_s: float) -> tuple[float, str]:
    """Milliseconds for moves under a second (the wire bonder's), seconds for longer ones."""
    return (1e3, "ms") if duration_s < 1.0 else (1.0, "s")


def _limit_lines(ax: Any, limit: float, band: bool) -> None:
    """The +-limit band and its edges as dashed lines: visible at any y scale."""
    if band:
        ax.axhspan(-limit, limit, color="tab:green", alpha=0.25, lw=0, label=f"±{limit:g} m/s² limit")
    for y in (-limit, limit):
        ax.axhline(y, color="tab:green", lw=0.9, ls="--")


def view_end_s(items: list[tuple[str, Any, Any]], limit: float | None) -> float:
    """End of the time axis of ``items`` (s): :data:`AFTER_MOVE_FRACTION` of the longest move after its
    end, or later if a move is still above ``limit`` then (to 10 % past its last sample above it)."""
    end = max(float(cmd.duration_s) for _, cmd, _ in items) * (1 + AFTER_MOVE_FRACTION)
    if limit is not None:
        for _, cmd, traj in items:
            above = np.flatnonzero((traj.t > cmd.duration_s) & (np.abs(traj.tip) > limit))
            if above.size:
                end = max(end, float(traj.t[above[-1]]) * 1.1)
    return min(end, max(float(traj.t[-1]) for _, _, traj in items))


def _draw_moves(axes: Any, items: list[tuple[str, Any, Any]], limit: float | None, legend: bool) -> None:
    """Input, tip acceleration and the zoomed tip acceleration of ``items`` on three axes."""
    ax_u, ax_tip, ax_zoom = axes
    dur = max(float(cmd.duration_s) for _, cmd, _ in items)
    k, unit = _time_scale(dur)
    t_end = view_end_s(items, limit)
    after_peak = 0.0
    for label, cmd, traj in items:
        t = traj.t * k
        ax_u.plot(t, traj.u, lw=1.0, label=label, drawstyle="steps-post" if cmd.hold == "zoh" else "default")
        ax_tip.plot(t, traj.tip, lw=0.8, label=label)
        ax_zoom.plot(t, traj.tip, lw=0.8, label=label)
        after = (traj.t >= cmd.duration_s) & (traj.t <= t_end)
        if after.any():
            after_peak = max(after_peak, float(abs(traj.tip[after]).max()))
        for ax in axes:
            ax.axvline(cmd.duration_s * k, color="0.5", lw=0.7, ls=":", label="_end")
    if limit is not None:
        _limit_lines(ax_tip, limit, band=False)
        _limit_lines(ax_zoom, limit, band=True)
        half = max(ZOOM_LIMITS * limit, 1.15 * after_peak)
        ax_zoom.set_ylim(-half, half)
    ax_u.set_xlim(0.0, t_end * k)
    ax_u.set_ylabel(input_label(items[0][2].plant.input_unit))
    ax_tip.set_ylabel("tip acceleration (m/s²)")
    ax_zoom.set_ylabel("tip acc., zoomed (m/s²)")
    ax_zoom.set_xlabel(f"time from move start ({unit})")
    for ax in axes:
        ax.grid(alpha=0.3)
    if legend:
        handles, labels = ax_u.get_legend_handles_labels()
        end = plt.Line2D([], [], color="0.5", lw=0.7, ls=":")
        ax_u.legend(handles + [end], labels + ["end of move"], fontsize=8)
        if limit is not None:
            ax_zoom.legend(handles=[ax_zoom.patches[0]], fontsize=8, loc="upper right")


def plot_solution(sol: Any, path: Any = None, plant: Any = None, traj: Any = None) -> Any:
    """Input, tip acceleration and the zoomed tip acceleration with the vibration-limit band of a
    solution, from its start to :data:`AFTER_MOVE_FRACTION` of its duration after its end.

    ``traj`` is a :class:`~wb_ocp.analysis.Trajectory`; if omitted it is simulated on ``plant``
    (default: the nominal design plant) by :mod:`wb_ocp.analysis`.
    """
    if traj is None:
        from .analysis.report import nominal_plant
        from .analysis.simulate import simulate

        traj = simulate(sol, plant or nominal_plant(sol))
    return plot_trajectories([(sol.move.name or sol.front_end, sol.command, traj)], path,
                             limit=sol.move.vibration_limit,
                             title=f"{sol.front_end}: {sol.move_time_s * 1e3:.3f} ms on {traj.plant.name}")


def plot_trajectories(items: list[tuple[str, Any, Any]], path: Any = None, limit: float | None = None,
                      title: str = "", layout: str = "overlay") -> Any:
    """Input (top, in the plant's unit), tip acceleration (middle) and the tip acceleration zoomed to
    the +-``limit`` band (bottom) of ``(label, command, trajectory)`` items.

    ``layout="overlay"``: all items on one time axis from their start (variants of one move);
    ``"columns"``: one column per item, each on its own time axis (the moves of a cycle). Every
    axis ends :data:`AFTER_MOVE_FRACTION` of the (longest) move after its end.
    """
    if layout not in ("overlay", "columns"):
        raise ValueError(f"layout: unknown {layout!r}; valid: overlay, columns")
    groups = [[it] for it in items] if layout == "columns" else [list(items)]
    n = len(groups)
    fig, axes = plt.subplots(3, n, figsize=(8 if n == 1 else 3.3 * n, 7.5), sharex="col", squeeze=False,
                             sharey="row" if layout == "columns" else False)
    for col, group in enumerate(groups):
        _draw_moves(axes[:, col], group, limit, legend=(layout == "overlay"))
        if layout == "columns":
            label, cmd, _ = group[0]
            axes[0, col].set_title(f"{label}\n{cmd.duration_s * 1e3:.3f} ms", fontsize=9)
            if col:
                for ax in axes[:, col]:
                    ax.set_ylabel("")
    if layout == "columns":
        if title:
            fig.suptitle(title)
    else:
        axes[0, 0].set_title(title)
    fig.tight_layout()
    return _save(fig, path)


def plot_curves(x: np.ndarray, curves: dict[str, np.ndarray], path: Any = None, xlabel: str = "", ylabel: str = "",
                hlines: tuple[float, ...] = (), title: str = "", logy: bool = False) -> Any:
    """Generic line plot of named curves over ``x`` (sensitivity curves and the like)."""
    fig, ax = plt.subplots(figsize=(7, 4))
    for label, y in curves.items():
        ax.plot(x, y, label=label)
    for h in hlines:
        ax.axhline(h, color="0.5", lw=0.7, ls="--")
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, path)


def plot_cycle_timeline(timelines: dict[str, list[tuple[str, str, float, float]]], path: Any = None,
                        title: str = "") -> Any:
    """Horizontal timeline of bond cycles: one row per design.

    ``timelines`` maps a design label to its segments ``(name, kind, start_s, duration_s)`` with
    ``kind`` one of ``"move"``, ``"settle"``, ``"dwell"`` (see :meth:`wb_ocp.cycle.CycleResult.timeline`).
    """
    colours = {"move": "tab:blue", "settle": "tab:red", "dwell": "0.8"}
    fig, ax = plt.subplots(figsize=(10, 0.9 + 0.7 * len(timelines)))
    labels = list(timelines)
    for row, label in enumerate(labels):
        for name, kind, start, dur in timelines[label]:
            ax.barh(row, dur * 1e3, left=start * 1e3, color=colours.get(kind, "tab:gray"), edgecolor="k", lw=0.4)
            if kind == "move":
                ax.text((start + dur / 2) * 1e3, row, name.split(" ")[0], ha="center", va="center", fontsize=7,
                        color="w")
        end = max(s + d for _, _, s, d in timelines[label])
        ax.text(end * 1e3 + 1, row, f"{end * 1e3:.1f} ms", va="center", fontsize=8)
    ax.set_yticks(range(len(labels)), labels)
    ax.invert_yaxis()
    ax.set_xlabel("time in the cycle (ms)")
    handles = [plt.Rectangle((0, 0), 1, 1, color=c) for c in colours.values()]
    ax.legend(handles, ["move", "settling (> limit)", "dwell"], fontsize=8, loc="upper center", ncol=3,
              bbox_to_anchor=(0.5, -0.3))
    ax.set_xlim(0, 1.1 * ax.get_xlim()[1])
    ax.set_title(title)
    ax.grid(axis="x", alpha=0.3)
    return _save(fig, path)


def plot_move_grid(designs: dict[str, list[tuple[str, Any, Any]]], path: Any = None, limit: float | None = None,
                   title: str = "") -> Any:
    """Torque (top row) and tip acceleration (bottom row, with the +-limit band) of each design's moves.

    ``designs`` maps a design label to ``(label, command, trajectory)`` items, one per move.
    """
    n = max(len(designs), 1)
    fig, axes = plt.subplots(2, n, figsize=(5.5 * n, 6), sharex="col", squeeze=False)
    for col, (label, items) in enumerate(designs.items()):
        ax1, ax2 = axes[0, col], axes[1, col]
        for name, cmd, traj in items:
            t_ms = traj.t * 1e3
            ax1.plot(t_ms, traj.u, lw=0.9, label=name, drawstyle="steps-post" if cmd.hold == "zoh" else "default")
            ax2.plot(t_ms, traj.tip, lw=0.7, label=name)
        if limit is not None:
            _limit_lines(ax2, limit, band=True)
            ax2.set_ylim(-8 * limit, 8 * limit)
        if items:
            ax1.set_xlim(0.0, view_end_s(items, limit) * 1e3)
        ax1.set_title(label, fontsize=9)
        ax1.set_ylabel(input_label(items[0][2].plant.input_unit) if items else "input")
        ax2.set_ylabel("tip acceleration (m/s²), zoomed")
        ax2.set_xlabel("time from move start (ms)")
        ax1.grid(alpha=0.3)
        ax2.grid(alpha=0.3)
        ax1.legend(fontsize=7)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def plot_identification(t: np.ndarray, theta: np.ndarray | None, tip: np.ndarray | None, fitted: np.ndarray,
                        path: Any = None, title: str = "") -> Any:
    """Measured against fitted angle and tip acceleration, and the residuals (``wb-ocp identify --plot``).

    ``fitted`` is ``(N, 2)``: the model's angle and tip acceleration at the samples ``t`` (s).
    """
    chans = [(name, unit, meas, fitted[:, j]) for j, (name, unit, meas) in
             enumerate((("angle", "rad", theta), ("tip acceleration", "m/s^2", tip))) if meas is not None]
    fig, axes = plt.subplots(2, len(chans), figsize=(6.5 * len(chans), 6), sharex=True, squeeze=False)
    for j, (name, unit, meas, fit) in enumerate(chans):
        ax = axes[0, j]
        ax.plot(t * 1e3, meas, ".", ms=2, color="0.5", label="measured")
        ax.plot(t * 1e3, fit, "-", lw=1, color="C0", label="fitted")
        ax.set_ylabel(f"{name} ({unit})")
        ax.legend(loc="best", fontsize=8)
        ax.grid(alpha=0.3)
        ax = axes[1, j]
        ax.plot(t * 1e3, meas - fit, ".", ms=2, color="C3")
        ax.set_ylabel(f"residual ({unit})")
        ax.set_xlabel("time (ms)")
        ax.grid(alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    return _save(fig, path)
