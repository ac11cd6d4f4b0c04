"""Open-loop simulation of any command on any plant, independent of the OCP's integrator.

scipy's ``solve_ivp`` (DOP853, explicit Runge-Kutta of order 8 with error control) with
``rtol = 1e-10`` and ``atol = 1e-12`` per state scaled by the state's magnitude, restarted
at every command breakpoint so the input is smooth on each piece. The OCP uses the exact
matrix exponential (LTI) or fixed-step RK4 (nonlinear); this one shares neither.

One exception, for time: a zero-order-hold command on a **stiff** LTI plant (its fastest mode
turns more than :data:`STIFF_RADIANS` radians over the simulated span, e.g. a two-mass plant at
``omega_n = 1e5`` rad/s over a 0.4 s move: DOP853's stability limit would take 4.5 million
right-hand sides, 40 s) is propagated exactly on the output grid:
:func:`~wb_ocp.plants.expm.zoh_discretize` (scipy's Pade ``expm`` of the balanced augmented matrix,
in the plant's own coordinates) of one output step, applied step by step. A continuous design's arcs
use a Taylor-series exponential in block-modal coordinates, so the two share no code; a drive-rate
design on an LTI plant is built from the same ``zoh_discretize``, so there this checks the samples,
holds and end state the drive plays, not the discretisation. ``Trajectory.method`` says which ran.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..command import Command
from ..errors import ProblemError
from ..plants.base import Plant

RTOL = 1e-10
ATOL = 1e-12
#: Output samples per period of the fastest flexible mode (peak error of |a| < 0.2 %).
SAMPLES_PER_PERIOD = 64
#: The window after the move is at most this many periods of its slowest-decaying mode (an undamped
#: mode never decays below 1 %: its residual is the same in every period).
MAX_WINDOW_PERIODS = 200
#: At most this many output samples per simulation: a plant whose fastest mode rings a million times
#: in the window is sampled more coarsely instead of exhausting memory.
MAX_SAMPLES = 200_000
#: A zero-order-hold command on an LTI plant whose fastest mode turns more than this (radians: 2000
#: periods) over the simulated span is propagated exactly (see the module's docstring).
STIFF_RADIANS = 2 * math.pi * 2000


@dataclass
class Trajectory:
    """Sampled simulation.

    Attributes
    ----------
    t : (M,) times, s
    x : (M, nx) states
    u : (M,) input
    tip : (M,) tip acceleration, m/s^2
    move_end_s : end of the command (s)
    plant : the simulated plant
    method : ``"DOP853"`` (scipy's adaptive Runge-Kutta) or ``"exact zoh"`` (stiff LTI plants)
    """

    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    tip: np.ndarray
    move_end_s: float
    plant: Plant
    method: str = "DOP853"

    @property
    def position(self) -> np.ndarray:
        return self.x[:, self.plant.position_index]

    def at_end(self) -> np.ndarray:
        """State at the end of the move."""
        i = int(np.searchsorted(self.t, self.move_end_s - 1e-15))
        return self.x[min(i, len(self.t) - 1)]


def default_window_s(plant: Plant, move_time_s: float) -> float:
    """Time after the move to simulate: long enough for a mode ringing at 800 m/s^2 to decay
    below 1 % (``ln(100)/(zeta omega)``), but at most ``MAX_WINDOW_PERIODS`` of its periods (an
    undamped mode, ``zeta = 0``, never decays); at least 10 periods and one move time."""
    modes = [(w, z) for w, z in plant.flexible_modes() if w > 0]
    if not modes:
        return 2.0 * move_time_s
    w, z = min(modes, key=lambda m: m[0] * m[1])
    period = 2 * math.pi / w
    decay = math.log(100.0) / (z * w) if z * w > 0 else math.inf
    return max(min(decay, MAX_WINDOW_PERIODS * period), 10 * period, move_time_s)


def simulate(
    command: Any,
    plant: Plant,
    *,
    after_s: float | None = None,
    x0: np.ndarray | None = None,
    start: float | None = None,
    rtol: float = RTOL,
    atol: float = ATOL,
) -> Trajectory:
    """Simulate ``command`` (a :class:`Command` or anything with ``.command``) on ``plant``.

    Parameters
    ----------
    command : Command, Solution, or baseline result with a ``command`` attribute
    plant : the evaluation plant (any :class:`Plant`)
    after_s : time simulated after the end of the move (default :func:`default_window_s`)
    x0 : initial state; default the plant's rest state at ``start``
    start : start position; default the command's solution move start if known, else 0

    Returns
    -------
    Trajectory
    """
    cmd: Command = command if isinstance(command, Command) else getattr(command, "command", None)
    if not isinstance(cmd, Command):
        raise ProblemError(f"command: expected a Command or a solution, got {type(command).__name__}")
    if x0 is None:
        move = getattr(command, "move", None)
        if start is None:
            start = move.start if move is not None else 0.0
            x0 = _given_start_state(plant, move, start)
        if x0 is None:
            x0 = plant.rest_state(start)
    x0 = np.asarray(x0, float)
    if x0.shape != (plant.nx,):
        raise ProblemError(f"x0: expected {plant.nx} states, got {x0.shape}")
    T = cmd.duration_s
    after = default_window_s(plant, T) if after_s is None else float(after_s)
    modes = plant.flexible_modes()
    w_max = max((m[0] for m in modes), default=2 * math.pi / max(T, 1e-9) * 20)
    dt_out = max(2 * math.pi / w_max / SAMPLES_PER_PERIOD, (T + after) / MAX_SAMPLES)

    if plant.is_lti:
        A, B = plant.A, plant.B

        def rhs(t: float, x: np.ndarray, u: float) -> np.ndarray:
            return A @ x + B * u

        def jac(t: float, x: np.ndarray, u: float) -> np.ndarray:
            return A
    else:
        f = plant.ode_numeric  # the plant's CasADi ODE through its buffer (not the OCP's RK4)

        def rhs(t: float, x: np.ndarray, u: float) -> np.ndarray:
            return f(x, u)

        jac = None  # noqa: F841

    knots = np.unique(np.concatenate([cmd.breakpoints_s, [T + after]]))
    exact = plant.is_lti and cmd.hold == "zoh" and w_max * (T + after) > STIFF_RADIANS
    scale = np.maximum(np.abs(x0), 1.0)
    ts, xs = [np.array([0.0])], [x0[None]]
    x = x0
    steps = _ExactSteps(plant) if exact else None
    for a, b in zip(knots[:-1], knots[1:]):
        if b - a <= 0:
            continue
        if steps is not None:
            t_piece, x_piece = steps.piece(x, float(cmd.torque(np.array([0.5 * (a + b)]))[0]), a, b, dt_out)
            x = x_piece[-1]
            ts.append(t_piece)
            xs.append(x_piece)
            continue
        if cmd.hold == "zoh" or a >= T:
            u_const = float(cmd.torque(np.array([0.5 * (a + b)]))[0])

            def fun(t: float, x: np.ndarray, u=u_const) -> np.ndarray:
                return rhs(t, x, u)
        else:
            def fun(t: float, x: np.ndarray) -> np.ndarray:
                return rhs(t, x, float(cmd.torque(np.array([t]))[0]))

        n = max(2, int(math.ceil((b - a) / dt_out)) + 1)
        t_eval = np.linspace(a, b, n)
        from scipy.integrate import solve_ivp  # lazy: ~0.4 s to import (issue 11 item 4)

        sol = solve_ivp(fun, (a, b), x, method="DOP853", t_eval=t_eval, rtol=rtol, atol=atol * scale)
        if not sol.success:
            raise ProblemError(f"simulation failed at t = {a:g} s: {sol.message}")
        x = sol.y[:, -1]
        ts.append(sol.t[1:])
        xs.append(sol.y.T[1:])
    t = np.concatenate(ts)
    X = np.vstack(xs)
    # the input is evaluated left-continuous at the exact knots so the end of the move uses
    # the hold value only after the end
    u = cmd.torque(t)
    tip = _tip(plant, X, u)
    return Trajectory(t, X, u, tip, T, plant, "exact zoh" if exact else "DOP853")


class _ExactSteps:
    """Exact zero-order-hold propagation by the plant's own discretisation
    (:meth:`~wb_ocp.plants.lti.LTIPlant.exact_step`), one ``(Phi, Gamma)`` per distinct step length."""

    def __init__(self, plant: Plant) -> None:
        self.plant = plant
        self.n = plant.nx
        self._cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def step(self, h: float) -> tuple[np.ndarray, np.ndarray]:
        if h not in self._cache:
            self._cache[h] = self.plant.exact_step(h)
        return self._cache[h]

    def piece(self, x: np.ndarray, u: float, a: float, b: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """The samples after ``a`` of the piece ``[a, b]`` with constant input ``u``: the output grid of the
        DOP853 path (``linspace(a, b, n)``, steps at most ``dt``), one exact step at a time."""
        n = max(2, int(math.ceil((b - a) / dt)) + 1)
        t = np.linspace(a, b, n)
        Phi, Gam = self.step((b - a) / (n - 1))
        g = Gam * u
        out = np.empty((n - 1, self.n))
        for i in range(n - 1):
            x = Phi @ x + g
            out[i] = x
        return t[1:], out


def _given_start_state(plant: Plant, move: Any, start: float) -> np.ndarray | None:
    """The move's own ``start_state`` (a move that starts in motion), padded with the rest state's robust
    copies; None when the move starts at rest."""
    given = getattr(move, "start_state", None)
    if given is None:
        return None
    g = np.asarray(given, float)
    if g.size > plant.nx:
        raise ProblemError(f"move.start_state: {g.size} values for a plant of {plant.nx} states")
    return np.concatenate([g, plant.rest_state(start)[g.size:]]) if g.size < plant.nx else g


def _tip(plant: Plant, X: np.ndarray, u: np.ndarray) -> np.ndarray:
    if plant.is_lti:
        return X @ plant.tip_row + plant.tip_feedthrough * u
    f = plant.tip_acceleration.map(X.shape[0])
    return np.asarray(f(X.T, u[None, :])).ravel()
