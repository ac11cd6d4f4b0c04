"""Open-loop simulation of any command on any plant, independent of the OCP's integrator.

Dormand and Prince's 8th-order Runge-Kutta method (DOP853, scipy's tableau) with ``rtol = 1e-10`` and
``atol = 1e-12`` per state scaled by the state's magnitude, restarted at every command breakpoint so the
input is smooth on each piece. The OCP uses the exact matrix exponential (LTI) or fixed-step RK4
(nonlinear); this one shares neither.

It runs in two ways, and ``Trajectory.method`` says which:

* ``"DOP853 grid"`` (tried first): one DOP853 step per output interval, every step of the whole
  simulation evaluated in one CasADi call (:func:`_grid_step`, a ``mapaccum`` of the step built from the
  plant's ODE; ~10 us a step on the slider crank, against ~0.1 ms a step through ``solve_ivp`` in Python).
  The result is kept only if **every** step passes the acceptance test scipy's adaptive DOP853 applies to
  its own steps (its error norm, from the embedded 5th- and 3rd-order estimates, below 1 with the same
  ``rtol`` and ``atol``): each step's local error is then within the tolerance the adaptive run would have
  allowed (the bond cycle's largest error norm is ~0.006);
* ``"DOP853"``: scipy's adaptive ``solve_ivp(method="DOP853")``, one call per piece, when a grid step
  fails that test (or the plant's ODE takes extra inputs).

The output grid is the same in both (every piece ``linspace``-d at steps of at most ``dt_out``).

One exception, for time: a zero-order-hold command on a **stiff** LTI plant (its fastest mode
turns more than :data:`STIFF_RADIANS` radians over the simulated span, e.g. a two-mass plant at
``omega_n = 1e5`` rad/s over a 0.4 s move: DOP853's stability limit would take 4.5 million
right-hand sides, 40 s) is propagated exactly on the output grid:
:func:`~wb_ocp.plants.expm.zoh_discretize` (scipy's Pade ``expm`` of the balanced augmented matrix,
in the plant's own coordinates) of one output step, applied step by step. A continuous design's arcs
use a Taylor-series exponential in block-modal coordinates, so the two share no code; a drive-rate
design on an LTI plant is built from the same ``zoh_discretize``, so there this checks the samples,
holds and end state the drive plays, not the discretisation. ``Trajectory.method`` is then ``"exact zoh"``.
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
    method : ``"DOP853 grid"`` (one checked step per output interval), ``"DOP853"`` (scipy's adaptive
        Runge-Kutta) or ``"exact zoh"`` (stiff LTI plants): see the module's docstring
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

    knots = np.unique(np.concatenate([cmd.breakpoints_s, [T + after]]))
    # the output grid: every piece linspace-d at steps of at most dt_out
    pieces = [(float(a), float(b), max(2, int(math.ceil((b - a) / dt_out)) + 1))
              for a, b in zip(knots[:-1], knots[1:]) if b - a > 0]
    exact = plant.is_lti and cmd.hold == "zoh" and w_max * (T + after) > STIFF_RADIANS
    scale = np.maximum(np.abs(x0), 1.0)
    if exact:
        t, X, method = *_exact_pieces(plant, cmd, pieces, x0, dt_out), "exact zoh"
    else:
        grid = _grid_dop853(plant, cmd, pieces, x0, rtol, atol * scale)
        if grid is not None:
            t, X, method = *grid, "DOP853 grid"
        else:
            t, X, method = *_adaptive_pieces(plant, cmd, pieces, x0, rtol, atol * scale), "DOP853"
    # the input is evaluated left-continuous at the exact knots so the end of the move uses
    # the hold value only after the end
    u = cmd.torque(t)
    tip = _tip(plant, X, u)
    return Trajectory(t, X, u, tip, T, plant, method)


def _exact_pieces(plant: Plant, cmd: Command, pieces: list[tuple[float, float, int]], x0: np.ndarray,
                  dt_out: float) -> tuple[np.ndarray, np.ndarray]:
    steps = _ExactSteps(plant)
    ts, xs = [np.array([0.0])], [x0[None]]
    x = x0
    for a, b, _ in pieces:
        t_piece, x_piece = steps.piece(x, float(cmd.torque(np.array([0.5 * (a + b)]))[0]), a, b, dt_out)
        x = x_piece[-1]
        ts.append(t_piece)
        xs.append(x_piece)
    return np.concatenate(ts), np.vstack(xs)


def _adaptive_pieces(plant: Plant, cmd: Command, pieces: list[tuple[float, float, int]], x0: np.ndarray,
                     rtol: float, atol: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's adaptive DOP853, one ``solve_ivp`` per piece, output at each piece's ``linspace``."""
    from scipy.integrate import solve_ivp  # lazy: ~0.4 s to import (issue 11 item 4)

    if plant.is_lti:
        A, B = plant.A, plant.B

        def rhs(t: float, x: np.ndarray, u: float) -> np.ndarray:
            return A @ x + B * u
    else:
        f = plant.ode_numeric  # the plant's CasADi ODE through its buffer (not the OCP's RK4)

        def rhs(t: float, x: np.ndarray, u: float) -> np.ndarray:
            return f(x, u)

    T = cmd.duration_s
    ts, xs = [np.array([0.0])], [x0[None]]
    x = x0
    for a, b, n in pieces:
        if cmd.hold == "zoh" or a >= T:
            u_const = float(cmd.torque(np.array([0.5 * (a + b)]))[0])

            def fun(t: float, x: np.ndarray, u=u_const) -> np.ndarray:
                return rhs(t, x, u)
        else:
            def fun(t: float, x: np.ndarray) -> np.ndarray:
                return rhs(t, x, float(cmd.torque(np.array([t]))[0]))

        sol = solve_ivp(fun, (a, b), x, method="DOP853", t_eval=np.linspace(a, b, n), rtol=rtol, atol=atol)
        if not sol.success:
            raise ProblemError(f"simulation failed at t = {a:g} s: {sol.message}")
        x = sol.y[:, -1]
        ts.append(sol.t[1:])
        xs.append(sol.y.T[1:])
    return np.concatenate(ts), np.vstack(xs)


#: Steps per call of the grid integrator's ``mapaccum`` (the last call is padded with steps of length 0).
GRID_CHUNK = 256


def _grid_step(ode: Any) -> Any:
    """``mapaccum`` over :data:`GRID_CHUNK` DOP853 steps of ``ode(x, u)``: ``(x0, U[13 x CH], h[1 x CH], atol,
    rtol) -> (X[nx x CH], error_norm[1 x CH])``; ``U`` holds the input at the step's 12 stages and at its
    end (the error estimate's extra evaluation), ``error_norm`` is scipy's ``_estimate_error_norm`` of the
    step (accepted there when below 1). Cached by the serialised ODE (another plant object of the same
    spec shares it)."""
    from ..ocp.cache import CACHE, structure_key

    return CACHE.get(("dop853-grid", structure_key(ode.serialize())), lambda: _build_grid_step(ode))


def _build_grid_step(ode: Any) -> Any:
    import casadi as ca
    from scipy.integrate._ivp import dop853_coefficients as d  # the tableau only (no solve_ivp)

    from ..ocp.cache import compiled_function

    n, S = ode.size1_in(0), d.N_STAGES
    A, B, E3, E5 = d.A[:S, :S], d.B, d.E3, d.E5
    x, U, h = ca.SX.sym("x", n), ca.SX.sym("U", S + 1), ca.SX.sym("h")
    atol, rtol = ca.SX.sym("atol", n), ca.SX.sym("rtol")

    def comb(w: np.ndarray, K: list[Any]) -> Any:
        return sum((float(c) * k for c, k in zip(w, K) if c != 0.0), ca.SX.zeros(n))

    K = [ode(x, U[0])]
    for s in range(1, S):
        K.append(ode(x + h * comb(A[s, :s], K), U[s]))
    x_new = x + h * comb(B, K)
    K.append(ode(x_new, U[S]))
    sc = atol + ca.fmax(ca.fabs(x), ca.fabs(x_new)) * rtol
    e5, e3 = ca.sumsqr(comb(E5, K) / sc), ca.sumsqr(comb(E3, K) / sc)
    # scipy: |h| e5 / sqrt((e5 + 0.01 e3) n), and 0 when both are 0 (the tiny constant keeps that case finite)
    err = ca.fabs(h) * e5 / ca.sqrt((e5 + 0.01 * e3) * n + 1e-300)
    step = ca.Function("dop853_step", [x, U, h, atol, rtol], ca.cse([x_new, err]))  # cse: ~6 % fewer operations
    # compiled to C where enabled (WB_OCP_COMPILE, kept on disk), else CasADi's SX virtual machine
    return compiled_function(step, optimise="-O2").mapaccum("dop853_grid", GRID_CHUNK, [0], [0])


def _grid_dop853(plant: Plant, cmd: Command, pieces: list[tuple[float, float, int]], x0: np.ndarray,
                 rtol: float, atol: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """One DOP853 step per output interval (see the module's docstring); None if any step fails scipy's
    acceptance test (or the plant's ODE is not ``(x, u) -> xdot`` with a scalar input)."""
    ode = plant.ode
    if ode.n_in() != 2 or ode.numel_in(1) != 1:
        return None
    from scipy.integrate._ivp import dop853_coefficients as d

    t = np.concatenate([[0.0]] + [np.linspace(a, b, n)[1:] for a, b, n in pieces])
    piece_end = np.concatenate([np.full(n - 1, b) for a, b, n in pieces])
    h = np.diff(t)
    c = np.concatenate([d.C[:d.N_STAGES], [1.0]])
    # the input at each stage, inside the stage's piece (its end belongs to the next piece)
    stage_t = np.minimum(t[:-1, None] + c[None, :] * h[:, None], np.nextafter(piece_end, -np.inf)[:, None])
    U = cmd.torque(stage_t)
    acc = _grid_step(ode)
    M, CH = h.size, GRID_CHUNK
    X = np.empty((M, plant.nx))
    x = x0
    for k in range(0, M, CH):
        m = min(CH, M - k)
        Uc, hc = np.zeros((CH, c.size)), np.zeros(CH)
        Uc[:m], hc[:m] = U[k:k + m], h[k:k + m]
        xs, err = acc(x, Uc.T, hc[None, :], atol, rtol)
        xs, err = np.asarray(xs), np.asarray(err).ravel()[:m]
        if not (np.all(err < 1.0) and np.all(np.isfinite(xs))):
            return None
        X[k:k + m] = xs[:, :m].T
        x = X[k + m - 1]
    return t, np.vstack([x0[None], X])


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
