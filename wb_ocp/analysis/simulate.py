"""Open-loop simulation of any command on any plant, independent of the OCP's integrator.

Dormand and Prince's 8th-order Runge-Kutta method (DOP853, scipy's tableau) with ``rtol = 1e-10`` and
``atol = 1e-12`` per state scaled by the state's magnitude, restarted at every command breakpoint so the
input is smooth on each piece. The OCP uses the exact matrix exponential (LTI) or fixed-step RK4
(nonlinear); this one shares neither.

It runs in two ways, and ``Trajectory.method`` says which:

* ``"DOP853 grid"`` (tried first): DOP853 with its steps planned ahead on the output grid, evaluated
  :data:`GRID_CHUNK` steps per CasADi call (:func:`_grid_step`, a ``mapaccum`` of the step built from the
  plant's ODE; ~17 us a step on the slider crank, against ~0.1 ms a step through ``solve_ivp`` in Python).
  A step spans up to :data:`GRID_STRIDE` output intervals, never a piece boundary; the samples inside it
  come from DOP853's own 7th-order dense output (scipy's ``Dop853DenseOutput``, what ``solve_ivp`` returns
  at ``t_eval``). The result is kept only if **every** step passes the acceptance test scipy's adaptive
  DOP853 applies to its own steps (its error norm, from the embedded 5th- and 3rd-order estimates, below 1
  with the same ``rtol`` and ``atol``): each step's local error is then within the tolerance the adaptive
  run would have allowed. After a failed step its segment (the move, or the window after it) goes on at
  one output interval per step; a failure there too falls back to scipy. On the bond cycle every step of
  the long ones passes (one step per 20 kHz sample in the move, 16 output intervals, ~0.4 ms, after it;
  largest error norm ~0.05; scipy's adaptive run takes ~0.6 ms steps after the move): 270 steps instead
  of 2000 a move (one per output interval), the same trajectory to 2e-11 of each state's range;
* ``"DOP853"``: scipy's adaptive ``solve_ivp(method="DOP853")``, one call per piece, when a grid step of
  one output interval fails that test (or the plant's ODE takes extra inputs).

The output grid is the same in both (:class:`_OutputGrid`: every piece ``linspace``-d at steps of at most
``dt_out``).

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
    method : ``"DOP853 grid"`` (checked steps planned on the output grid), ``"DOP853"`` (scipy's adaptive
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

    grid = _OutputGrid.of(np.unique(np.concatenate([cmd.breakpoints_s, [T + after]])), dt_out)
    exact = plant.is_lti and cmd.hold == "zoh" and w_max * (T + after) > STIFF_RADIANS
    scale = np.maximum(np.abs(x0), 1.0)
    if exact:
        X, method = _exact_pieces(plant, cmd, grid, x0), "exact zoh"
    else:
        X, method = _grid_dop853(plant, cmd, grid, x0, rtol, atol * scale), "DOP853 grid"
        if X is None:
            X, method = _adaptive_pieces(plant, cmd, grid, x0, rtol, atol * scale), "DOP853"
    t = grid.t
    # the input is evaluated left-continuous at the exact knots so the end of the move uses
    # the hold value only after the end
    u = cmd.torque(t)
    tip = _tip(plant, X, u)
    return Trajectory(t, X, u, tip, T, plant, method)


def _exact_pieces(plant: Plant, cmd: Command, grid: _OutputGrid, x0: np.ndarray) -> np.ndarray:
    steps = _ExactSteps(plant)
    X = np.empty((grid.t.size, plant.nx))
    X[0] = x = x0
    for lo, (a, b, n) in zip(grid.first, grid.pieces()):
        X[lo + 1:lo + n] = x_piece = steps.piece(x, float(cmd.torque(np.array([0.5 * (a + b)]))[0]), (b - a) / (n - 1),
                                                 n - 1)
        x = x_piece[-1]
    return X


def _adaptive_pieces(plant: Plant, cmd: Command, grid: _OutputGrid, x0: np.ndarray, rtol: float,
                     atol: np.ndarray) -> np.ndarray:
    """scipy's adaptive DOP853, one ``solve_ivp`` per piece, output at the piece's samples."""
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
    X = np.empty((grid.t.size, plant.nx))
    X[0] = x = x0
    for lo, (a, b, n) in zip(grid.first, grid.pieces()):
        if cmd.hold == "zoh" or a >= T:
            u_const = float(cmd.torque(np.array([0.5 * (a + b)]))[0])

            def fun(t: float, x: np.ndarray, u=u_const) -> np.ndarray:
                return rhs(t, x, u)
        else:
            def fun(t: float, x: np.ndarray) -> np.ndarray:
                return rhs(t, x, float(cmd.torque(np.array([t]))[0]))

        sol = solve_ivp(fun, (a, b), x, method="DOP853", t_eval=grid.t[lo:lo + n], rtol=rtol, atol=atol)
        if not sol.success:
            raise ProblemError(f"simulation failed at t = {a:g} s: {sol.message}")
        X[lo + 1:lo + n] = sol.y.T[1:]
        x = sol.y[:, -1]
    return X


#: Steps per call of the grid integrator's ``mapaccum``: :data:`GRID_CHUNK` while as many remain, then
#: :data:`GRID_CHUNK_SMALL` (the last call padded with steps of length 0: at most 15 wasted steps a segment).
GRID_CHUNK = 64
GRID_CHUNK_SMALL = 16
#: Output intervals per grid step tried first (at most; a piece of fewer intervals is one step): the samples
#: in between come from DOP853's dense output. After a step fails the acceptance test, the rest of its
#: segment (the move, or the window after it) takes one step per output interval.
GRID_STRIDE = 16


def _grid_step(ode: Any) -> dict[int, Any]:
    """``{CH: mapaccum}`` over ``CH`` (:data:`GRID_CHUNK`, :data:`GRID_CHUNK_SMALL`; 1: the step itself) DOP853 steps of
    ``ode(x, u)``: ``(x0, U[16 x CH], h[1 x CH], atol, rtol) -> (X[nx x CH], error_norm[1 x CH], F[7 nx x CH])``;
    ``U`` holds the input at the step's 12 stages, at its end (the error estimate's extra evaluation) and at
    the dense output's 3 extra stages, ``error_norm`` is scipy's ``_estimate_error_norm`` of the step
    (accepted there when below 1) and ``F`` the coefficients of its dense output (scipy's
    ``Dop853DenseOutput``: :func:`_dense`). Cached by the serialised ODE (another plant object of the same
    spec shares it)."""
    from ..ocp.cache import CACHE, structure_key

    return CACHE.get(("dop853-grid", structure_key(ode.serialize())), lambda: _build_grid_step(ode))


def _build_grid_step(ode: Any) -> Any:
    import casadi as ca
    from scipy.integrate._ivp import dop853_coefficients as d  # the tableau only (no solve_ivp)

    from ..ocp.cache import compiled_function

    n, S, SX = ode.size1_in(0), d.N_STAGES, d.N_STAGES_EXTENDED
    A, B, E3, E5, D = d.A, d.B, d.E3, d.E5, d.D
    x, U, h = ca.SX.sym("x", n), ca.SX.sym("U", SX), ca.SX.sym("h")
    atol, rtol = ca.SX.sym("atol", n), ca.SX.sym("rtol")

    def comb(w: np.ndarray, K: list[Any]) -> Any:  # sum_i w_i K_i as one product (5x faster to build than a sum)
        i = [j for j in range(len(K)) if w[j] != 0.0]
        return ca.mtimes(ca.horzcat(*[K[j] for j in i]), ca.DM(w[i]))

    K = [ode(x, U[0])]
    for s in range(1, S):
        K.append(ode(x + h * comb(A[s, :s], K), U[s]))
    x_new = x + h * comb(B, K)
    K.append(ode(x_new, U[S]))
    sc = atol + ca.fmax(ca.fabs(x), ca.fabs(x_new)) * rtol
    e5, e3 = ca.sumsqr(comb(E5, K) / sc), ca.sumsqr(comb(E3, K) / sc)
    # scipy: |h| e5 / sqrt((e5 + 0.01 e3) n), and 0 when both are 0 (the tiny constant keeps that case finite)
    err = ca.fabs(h) * e5 / ca.sqrt((e5 + 0.01 * e3) * n + 1e-300)
    # the dense output (scipy's DOP853._dense_output_impl): three more stages, then 7 coefficient vectors
    for s in range(S + 1, SX):
        K.append(ode(x + h * comb(A[s, :s], K), U[s]))
    dy = x_new - x
    F = [dy, h * K[0] - dy, 2 * dy - h * (K[S] + K[0])] + [h * comb(D[i], K) for i in range(D.shape[0])]
    # (no cse: 5 % fewer operations, the same speed, 3x the build time)
    step = ca.Function("dop853_step", [x, U, h, atol, rtol], [x_new, err, ca.vertcat(*F)])
    # compiled to C where enabled (WB_OCP_COMPILE, kept on disk), else CasADi's SX virtual machine
    step = compiled_function(step, optimise="-O2")
    return {1: step, **{ch: step.mapaccum("dop853_grid", ch, [0], [0]) for ch in (GRID_CHUNK, GRID_CHUNK_SMALL)}}


def _dense(F: np.ndarray, x_start: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """scipy's ``Dop853DenseOutput`` at the fractions ``theta`` (M,) of the steps whose start states are
    ``x_start`` (M, nx) and coefficients ``F`` (M, 7, nx)."""
    y = np.zeros_like(x_start)
    th = theta[:, None]
    for i in range(F.shape[1]):
        y += F[:, F.shape[1] - 1 - i]
        y *= th if i % 2 == 0 else 1.0 - th
    return y + x_start


def _grid_dop853(plant: Plant, cmd: Command, grid: _OutputGrid, x0: np.ndarray, rtol: float,
                 atol: np.ndarray) -> np.ndarray | None:
    """DOP853 on the output grid with steps planned ahead (see the module's docstring); None if a step of one
    output interval fails scipy's acceptance test (or the plant's ODE is not ``(x, u) -> xdot`` with a
    scalar input)."""
    ode = plant.ode
    if ode.n_in() != 2 or ode.numel_in(1) != 1:
        return None
    acc = _grid_step(ode)
    t = grid.t
    X = np.empty((t.size, plant.nx))
    X[0] = x0
    # the segments, as sample index ranges: the move's pieces, and the window's
    in_move = int(np.count_nonzero(grid.a < cmd.duration_s))
    split = int(grid.first[in_move]) if in_move < grid.a.size else t.size - 1
    for lo, hi in ((0, split), (split, t.size - 1)):
        if hi > lo and not _grid_segment(acc, cmd, grid, X, lo, hi, rtol, atol):
            return None
    return X


def _grid_segment(acc: Any, cmd: Command, grid: _OutputGrid, X: np.ndarray, lo: int, hi: int, rtol: float,
                  atol: np.ndarray) -> bool:
    """Fill ``X[lo + 1 : hi + 1]`` (``X[lo]`` given): steps of up to :data:`GRID_STRIDE` output intervals
    inside each piece until one fails the acceptance test, then one interval per step; False if one of those
    fails too."""
    from scipy.integrate._ivp import dop853_coefficients as d

    c = d.C[:d.N_STAGES_EXTENDED]
    t, stride, nx = grid.t, GRID_STRIDE, X.shape[1]
    piece_end = grid.b[grid.piece]  # per output interval
    while lo < hi:
        # steps from sample lo: each ends at a sample, at most `stride` intervals after its start, in its piece
        ends = _step_ends(lo, hi, stride, grid.first)
        starts = np.concatenate([[lo], ends[:-1]])
        done = k = 0
        while k < ends.size:
            CH = GRID_CHUNK if ends.size - k >= GRID_CHUNK else GRID_CHUNK_SMALL
            s0, s1 = starts[k:k + CH], ends[k:k + CH]
            m = s1.size
            h = t[s1] - t[s0]
            # the input at each stage, inside the step's piece (its end belongs to the next piece)
            stage_t = np.minimum(t[s0, None] + c[None, :] * h[:, None], np.nextafter(piece_end[s0], -np.inf)[:, None])
            Uc, hc = np.zeros((CH, c.size)), np.zeros(CH)
            Uc[:m], hc[:m] = cmd.torque(stage_t), h
            xs, err, F = acc[CH](X[s0[0]], Uc.T, hc[None, :], atol, rtol)
            xs, err = np.asarray(xs)[:, :m].T, np.asarray(err).ravel()[:m]
            bad = ~((err < 1.0) & np.all(np.isfinite(xs), axis=1))
            ok = int(np.argmax(bad)) if bad.any() else m
            X[s1[:ok]] = xs[:ok]
            # the samples inside the accepted steps: DOP853's dense output
            span = s1[:ok] - s0[:ok]
            if np.any(span > 1):
                j = np.repeat(np.arange(ok), span - 1)
                idx = s0[j] + _within(span - 1) + 1
                Fk = np.asarray(F)[:, :m].T.reshape(m, -1, nx)
                X[idx] = _dense(Fk[j], X[s0[j]], (t[idx] - t[s0[j]]) / h[j])
            done = k + ok
            if ok < m:
                break
            k += m
        if done == ends.size:
            return True
        if stride == 1:
            return False
        lo, stride = int(starts[done]), 1
    return True


def _step_ends(lo: int, hi: int, stride: int, first: np.ndarray) -> np.ndarray:
    """The end samples of steps from sample ``lo`` to ``hi``: at most ``stride`` output intervals each, none
    across a piece boundary (``first``: each piece's first sample index, its start)."""
    bounds = np.concatenate([[lo], first[(first > lo) & (first < hi)], [hi]])
    a, b = bounds[:-1], bounds[1:]
    count = -(-(b - a) // stride)
    return np.minimum(np.repeat(a, count) + stride * (_within(count) + 1), np.repeat(b, count))


def _within(count: np.ndarray) -> np.ndarray:
    """``0, 1, .., count[0] - 1, 0, 1, .., count[1] - 1, ...``"""
    return np.arange(int(count.sum())) - np.repeat(np.cumsum(count) - count, count)


@dataclass
class _OutputGrid:
    """The output samples: every piece ``[a, b]`` between the command's breakpoints (and the window's end)
    ``np.linspace``-d at steps of at most ``dt_out`` (the same numbers, vectorised), the pieces' shared ends
    once. ``first[i]`` is the index of piece ``i``'s start sample, ``piece[j]`` the piece of interval ``j``
    (samples ``j`` to ``j + 1``)."""

    a: np.ndarray
    b: np.ndarray
    n: np.ndarray
    t: np.ndarray
    first: np.ndarray
    piece: np.ndarray

    @classmethod
    def of(cls, knots: np.ndarray, dt_out: float) -> _OutputGrid:
        keep = np.diff(knots) > 0
        a, b = knots[:-1][keep], knots[1:][keep]
        n = np.maximum(2, np.ceil((b - a) / dt_out).astype(int) + 1)
        first = np.concatenate([[0], np.cumsum(n - 1)[:-1]])
        piece = np.repeat(np.arange(a.size), n - 1)
        # np.linspace(a, b, n): k * ((b - a) / (n - 1)) + a, its last sample b itself
        t = (_within(n - 1) + 1) * ((b - a) / (n - 1))[piece] + a[piece]
        t[first + n - 2] = b
        return cls(a, b, n, np.concatenate([[0.0], t]), first, piece)

    def pieces(self) -> Any:
        return zip(self.a.tolist(), self.b.tolist(), self.n.tolist())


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

    def piece(self, x: np.ndarray, u: float, h: float, m: int) -> np.ndarray:
        """``m`` exact steps of length ``h`` from ``x`` with constant input ``u``: the states after each."""
        Phi, Gam = self.step(h)
        g = Gam * u
        out = np.empty((m, self.n))
        for i in range(m):
            x = Phi @ x + g
            out[i] = x
        return out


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


#: Output samples per call of the tip acceleration on non-LTI plants (one mapped Function per plant, cached).
TIP_CHUNK = 512


def _tip(plant: Plant, X: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The tip acceleration at the samples ``X (N, nx)``, ``u (N,)``. Non-LTI plants: :data:`TIP_CHUNK` samples a
    call of one mapped Function through its buffer (the last chunk padded with its last sample), not a new
    ``map(N)`` and a DM conversion per simulation (~3 ms a bond-cycle move before)."""
    if plant.is_lti:
        return X @ plant.tip_row + plant.tip_feedthrough * u
    from ..numeric import Buffered
    from ..ocp.cache import CACHE, structure_key

    f = CACHE.get(("tip-map", structure_key(plant.spec()), TIP_CHUNK),
                  lambda: Buffered(plant.tip_acceleration.map(TIP_CHUNK)))
    N = X.shape[0]
    out = np.empty(N)
    for a in range(0, N, TIP_CHUNK):
        b = min(a + TIP_CHUNK, N)
        idx = np.minimum(np.arange(a, a + TIP_CHUNK), b - 1)  # pad with the chunk's last sample
        out[a:b] = f(X[idx].T, u[idx][None, :])[: b - a]
    return out
