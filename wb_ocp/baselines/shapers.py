"""Classic input shapers (ZV, ZVD, EI) convolved with the rigid-body bang-bang (thesis section 2.2).

A shaper is a train of impulses ``sum_i A_i delta(t - t_i)`` with ``sum_i A_i = 1`` and
``A_i > 0``; convolving a command with it cancels the residual vibration of a mode
``(omega_n, zeta)``. With ``omega_d = omega_n sqrt(1 - zeta^2)``, ``T_d = 2 pi / omega_d``,
``K = exp(-zeta pi / sqrt(1 - zeta^2))`` (ZV, ZVD: Singer & Seering, "Preshaping command inputs to
reduce system vibration", J. Dyn. Sys. Meas. Control 112 (1990) 76-82):

- ZV:  ``A = [1, K] / (1 + K)``, ``t = [0, T_d/2]`` -- zero vibration at the model mode;
- ZVD: ``A = [1, 2K, K^2] / (1 + K)^2``, ``t = [0, T_d/2, T_d]`` -- also zero derivative in omega;
- EI (extra insensitive, vibration tolerance ``V``, default 5 %):
  ``A = [(1 + V)/4, (1 - V)/2 K, (1 + V)/4 K^2] / sum``, ``t = [0, T_d/2, T_d]``.
  For ``zeta = 0`` these are the EI amplitudes of Singhose, Seering & Singer, "Residual
  vibration reduction using vector diagrams to generate shaped inputs", J. Mech. Des. 116 (1994)
  654-659 (vibration ``V`` at the model frequency, zero at two frequencies either side of it).
  For ``zeta > 0`` the ``K`` weights are the ZVD's damping correction, a common approximation
  (not Singhose's exact damped EI, which needs a numerical solve or his curve fits): the
  vibration at the model frequency becomes ``V K^2 / sum`` (4.5 % for ``V`` = 5 % at the wire
  bonder's zeta = 0.032).

Several flexible modes are handled by convolving one shaper per mode. The rigid-body part of the
shaped command stays rest-to-rest (every shifted copy of a rest-to-rest command is rest-to-rest,
and the amplitudes sum to one), the peak ``|u|`` stays ``<= Tm`` (positive amplitudes summing to
one), and the move is longer than the rigid bang-bang by the shaper's duration.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..validation import finite, in_range, positive
from .rigid_body import move_ends, time_from_amplitude

SHAPERS = ("zv", "zvd", "ei")
#: Default EI vibration tolerance (fraction of the unshaped vibration at the model frequency).
DEFAULT_VIBRATION_TOLERANCE = 0.05


def shaper_impulses(
    shaper: str, omega_n: float, zeta: float, vibration_tolerance: float = DEFAULT_VIBRATION_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Impulse amplitudes and times of one shaper for a mode.

    Parameters
    ----------
    shaper : ``"zv"``, ``"zvd"`` or ``"ei"``
    omega_n : natural frequency, rad/s
    zeta : damping ratio, ``0 <= zeta < 1``
    vibration_tolerance : EI tolerance ``V`` (fraction, ``0 <= V < 1``)

    Returns
    -------
    amplitudes : (m,) positive, summing to 1
    times_s : (m,) increasing, starting at 0
    """
    if not isinstance(shaper, str) or shaper.lower() not in SHAPERS:
        raise ProblemError(f"shaper: unknown value {shaper!r}; valid: {', '.join(SHAPERS)}")
    shaper = shaper.lower()
    wn = positive("omega_n", omega_n)
    z = finite("zeta", zeta)
    if not 0.0 <= z < 1.0:
        raise ProblemError(f"zeta: must be in [0, 1), got {zeta!r}")
    V = in_range("vibration_tolerance", vibration_tolerance, 0.0, 0.999)
    root = math.sqrt(1.0 - z * z)
    K = math.exp(-z * math.pi / root)
    Td = 2.0 * math.pi / (wn * root)
    if shaper == "zv":
        A = np.array([1.0, K])
        t = np.array([0.0, Td / 2])
    elif shaper == "zvd":
        A = np.array([1.0, 2 * K, K * K])
        t = np.array([0.0, Td / 2, Td])
    else:
        A = np.array([(1 + V) / 4, (1 - V) / 2 * K, (1 + V) / 4 * K * K])
        t = np.array([0.0, Td / 2, Td])
    return A / A.sum(), t


def convolve_impulses(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """Convolution of two impulse trains ``(amplitudes, times)``; coincident times are merged."""
    amp = np.outer(a[0], b[0]).ravel()
    t = np.add.outer(a[1], b[1]).ravel()
    order = np.argsort(t, kind="stable")
    amp, t = amp[order], t[order]
    keep_t, keep_a = [t[0]], [amp[0]]
    scale = max(float(t[-1]), 1e-300)
    for ti, ai in zip(t[1:], amp[1:], strict=True):
        if ti - keep_t[-1] <= 1e-12 * scale:
            keep_a[-1] += ai
        else:
            keep_t.append(ti)
            keep_a.append(ai)
    return np.array(keep_a), np.array(keep_t)


def plant_shaper(
    plant: Any, shaper: str, vibration_tolerance: float = DEFAULT_VIBRATION_TOLERANCE
) -> tuple[np.ndarray, np.ndarray]:
    """Shaper for every flexible mode of ``plant`` (``plant.flexible_modes()``), convolved."""
    modes = plant.flexible_modes()
    if not modes:
        raise ProblemError("plant: has no lightly damped flexible mode to shape for")
    train = (np.array([1.0]), np.array([0.0]))
    for wn, z in modes:
        train = convolve_impulses(train, shaper_impulses(shaper, wn, z, vibration_tolerance))
    return train


def shape_command(command: Command, impulses: tuple[np.ndarray, np.ndarray], label: str = "") -> Command:
    """Zero-order-hold command convolved with an impulse train (exact, no resampling)."""
    if command.hold != "zoh":
        raise ProblemError("command: only zero-order-hold commands can be shaped exactly")
    amp, times = impulses
    knots = np.add.outer(times, command.knots_s).ravel()
    knots = np.unique(knots)
    scale = max(float(knots[-1]), 1e-300)
    knots = knots[np.concatenate([[True], np.diff(knots) > 1e-12 * scale])]
    mid = 0.5 * (knots[:-1] + knots[1:])
    values = sum(a * _within(command, mid - ti) for a, ti in zip(amp, times, strict=True))
    return Command(
        knots - knots[0], np.asarray(values, float), "zoh", hold_after=command.hold_after,
        hold_before=command.hold_before, label=label or command.label,
        meta={**command.meta, "shaper_amplitudes": amp.tolist(), "shaper_times_s": times.tolist()},
    )


def _within(command: Command, t: np.ndarray) -> np.ndarray:
    """Command value at ``t`` counting only the move itself (0 outside ``[0, duration)``)."""
    u = command.torque(t)
    return np.where((t >= 0) & (t < command.duration_s), u, 0.0)


def shaped_bang_bang(
    plant: Any,
    start: float,
    end: float,
    torque_limit: float,
    shaper: str = "zv",
    vibration_tolerance: float = DEFAULT_VIBRATION_TOLERANCE,
) -> Command:
    """Rigid-body bang-bang (eq. 6.13, 6.14) convolved with a ZV, ZVD or EI shaper.

    Parameters
    ----------
    plant : plant with ``rigid_body()`` and ``flexible_modes()`` (e.g. an LTIPlant)
    start, end : positions (plant position units); the torque sign follows ``end - start``
    torque_limit : peak input ``Tm``
    shaper : ``"zv"``, ``"zvd"`` or ``"ei"``
    vibration_tolerance : EI tolerance ``V``

    Returns
    -------
    Command
        Zero-order hold; duration = rigid time + shaper duration; ``meta`` holds both.
    """
    if not isinstance(shaper, str) or shaper.lower() not in SHAPERS:
        raise ProblemError(f"shaper: unknown value {shaper!r}; valid: {', '.join(SHAPERS)}")
    start, end = move_ends(plant, start, end)
    Tm = positive("torque_limit", torque_limit)
    rigid = plant.rigid_body()
    bb = time_from_amplitude(end - start, Tm, rigid.inertia, rigid.damping)
    impulses = plant_shaper(plant, shaper, vibration_tolerance)
    cmd = shape_command(bb.command(np.sign(end - start)), impulses, label=f"{shaper.upper()}-shaped bang-bang")
    meta = {
        **cmd.meta, "method": f"shaped-bang-bang-{shaper.lower()}", "rigid_time_s": bb.move_time_s,
        "shaper_duration_s": float(impulses[1][-1]),
    }
    return Command(cmd.knots_s, cmd.values, "zoh", cmd.hold_after, cmd.hold_before, cmd.label, meta)
