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


def plot_solution(sol: Any, path: Any = None, plant: Any = None, traj: Any = None) -> Any:
    """Torque and tip acceleration of a solution, with the vibration-limit band.

    ``traj`` is a :class:`~wb_ocp.analysis.Trajectory`; if omitted it is simulated on ``plant``
    (default: the nominal design plant) by :mod:`wb_ocp.analysis`.
    """
    if traj is None:
        from .analysis.report import nominal_plant
        from .analysis.simulate import simulate

        traj = simulate(sol, plant or nominal_plant(sol))
    return plot_trajectories([(sol.move.name or sol.front_end, sol.command, traj)], path,
                             limit=sol.move.vibration_limit, title=f"{sol.front_end}: {sol.move_time_s * 1e3:.3f} ms")


def plot_trajectories(items: list[tuple[str, Any, Any]], path: Any = None, limit: float | None = None,
                      title: str = "") -> Any:
    """Torque (top) and tip acceleration (bottom) of several ``(label, command, trajectory)``."""
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
    for label, cmd, traj in items:
        t_ms = traj.t * 1e3
        ax1.plot(t_ms, traj.u, label=label, drawstyle="steps-post" if cmd.hold == "zoh" else "default")
        ax2.plot(t_ms, traj.tip, lw=0.8, label=label)
        ax2.axvline(cmd.duration_s * 1e3, color="0.6", lw=0.6, ls=":")
    if limit is not None:
        ax2.axhspan(-limit, limit, color="tab:green", alpha=0.15, label=f"+-{limit:g} m/s^2")
    ax1.set_ylabel("input")
    ax2.set_ylabel("tip acceleration (m/s^2)")
    ax2.set_xlabel("time (ms)")
    ax1.legend(fontsize=8)
    ax1.set_title(title)
    ax1.grid(alpha=0.3)
    ax2.grid(alpha=0.3)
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
            ax2.axhspan(-limit, limit, color="tab:green", alpha=0.2, label=f"+-{limit:g} m/s^2")
            ax2.set_ylim(-8 * limit, 8 * limit)
        ax1.set_title(label, fontsize=9)
        ax1.set_ylabel("torque (N*m)")
        ax2.set_ylabel("tip acceleration (m/s^2), zoomed")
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
