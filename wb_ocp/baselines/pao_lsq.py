"""Thesis baseline: discrete least-squares minimum-time command (thesis section 6.3.1, eq. 6.23, 6.24).

After Pao: discretise the plant with a zero-order hold at sample time ``Ts``
(``Phi = exp(A Ts)``, ``Gamma = int_0^Ts exp(A s) ds B``) and drive the *error state*
``e = x - x_f`` to zero in ``k`` samples:

    phi(U) = Phi^k e_0 + C U,   C = [Phi^(k-1) Gamma, ..., Phi Gamma, Gamma]     (6.23)
    min 1/2 ||phi(U)||^2   subject to  -Tm <= u_i <= Tm                          (6.24)

The minimum-time ``k`` is the smallest one with a zero residual, so the move time is
quantised to ``Ts``. The bounded least squares is :func:`scipy.optimize.lsq_linear`
(BVLS, an active-set method that returns an exact zero residual when one exists).

Conditioning (the thesis non-dimensionalised the model for it, eq. 6.22): here the rows of
``phi`` are divided by a per-state scale -- the largest excursion of each error state while the
plant follows the rigid-body bang-bang -- so an angle error of 0.5 rad and a rate error of
100 rad/s weigh alike, and the inputs are scaled by ``Tm``. The residual is the 2-norm of the
scaled final error; "zero" means below ``tol``.

Feasibility is monotone in ``k`` for a rest-to-rest move (holding the start input for one more
sample at the start keeps a feasible command feasible), so the search starts at the rigid-body
bound ``t_rigid / Ts`` (the plant cannot beat its rigid body), grows the step geometrically until
a feasible ``k`` is found and then bisects.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import lsq_linear

from ..command import Command
from ..errors import InfeasibleMoveError, ProblemError
from ..plants.expm import zoh_discretize  # noqa: F401  (re-exported: the thesis's discretisation)
from ..validation import positive
from .rigid_body import move_ends, time_from_amplitude

#: Default sample time (s) -- the thesis's 0.1 ms.
DEFAULT_SAMPLE_TIME_S = 1e-4
#: Default residual tolerance: scaled 2-norm of the final error state (1 = one full excursion).
DEFAULT_TOL = 1e-6


@dataclass(frozen=True)
class LsqResult:
    """Result of :func:`solve_lsq`.

    Attributes
    ----------
    move_time_s : ``samples * sample_time_s``
    samples : minimum number of samples ``k`` with a zero residual
    sample_time_s : zero-order-hold sample time ``Ts``
    command : zero-order-hold :class:`Command`, ``k`` pieces of length ``Ts``
    residual : scaled 2-norm of the final error state at ``k`` (dimensionless)
    solve_time_s : wall time of the whole search (s)
    iterations : number of ``k`` values tried (one bounded least squares each)
    rigid_time_s : rigid-body lower bound of the move time (eq. 6.13, 6.14)
    state_scale : (nx,) row scale used for the residual (plant state units)
    end_error : (nx,) unscaled final error ``x_k - x_f`` of the discrete model
    residuals : ``{k: residual}`` of every ``k`` tried
    """

    move_time_s: float
    samples: int
    sample_time_s: float
    command: Command
    residual: float
    solve_time_s: float
    iterations: int
    rigid_time_s: float
    state_scale: np.ndarray
    end_error: np.ndarray
    residuals: dict[int, float] = field(default_factory=dict, compare=False)


def _state_scale(Phi: np.ndarray, Gamma: np.ndarray, e0: np.ndarray, rigid_cmd: Command, Ts: float) -> np.ndarray:
    """Largest excursion of each error state while the plant follows the rigid bang-bang.

    The bang-bang's switch is not on the sample grid; each sample gets the input averaged over
    it, which is accurate enough for a scale.
    """
    sub = 8
    k = max(1, math.ceil(rigid_cmd.duration_s / Ts))
    t = (np.arange(k * sub) + 0.5) * Ts / sub
    u = rigid_cmd.torque(t).reshape(k, sub).mean(axis=1)
    e = e0.copy()
    peak = np.abs(e0).copy()
    for ui in u:
        e = Phi @ e + Gamma * ui
        peak = np.maximum(peak, np.abs(e))
    floor = 1e-9 * float(peak.max()) if peak.max() > 0 else 1.0
    return np.maximum(peak, floor)


def solve_lsq(
    plant: Any,
    start: float,
    end: float,
    torque_limit: float,
    sample_time_s: float = DEFAULT_SAMPLE_TIME_S,
    tol: float = DEFAULT_TOL,
    *,
    state_scale: Any = None,
    max_samples: int | None = None,
) -> LsqResult:
    """Minimum-time bounded least-squares command of an LTI plant (thesis eq. 6.23, 6.24).

    Parameters
    ----------
    plant : :class:`~wb_ocp.plants.lti.LTIPlant` (robust-augmented plants included)
    start, end : positions in the plant's position units; rest states via ``plant.rest_state``
    torque_limit : input bound ``Tm`` (plant input units)
    sample_time_s : zero-order-hold sample time ``Ts`` (s)
    tol : largest scaled final-error 2-norm counted as zero
    state_scale : (nx,) override of the per-state residual scale
    max_samples : give up beyond this many samples (default ``20 * k_rigid + 100``)

    Returns
    -------
    LsqResult

    Raises
    ------
    ProblemError
        Bad arguments or a plant that is not LTI.
    InfeasibleMoveError
        No zero-residual ``k`` up to ``max_samples``.
    """
    if not plant.is_lti:
        raise ProblemError(f"plant: the least-squares baseline needs an LTI plant, got kind {plant.kind!r}")
    start, end = move_ends(plant, start, end)
    Tm = positive("torque_limit", torque_limit)
    Ts = positive("sample_time_s", sample_time_s)
    tol = positive("tol", tol)
    t_start = time.perf_counter()

    n = plant.nx
    x0, xf = plant.rest_state(start), plant.rest_state(end)
    u0, uf = plant.hold_input(start), plant.hold_input(end)
    # Error coordinates e = x - x_f, v = u - u_f: e' = A e + B v, and the bounds shift by u_f.
    e0 = x0 - xf
    lb, ub = (-Tm - uf) / Tm, (Tm - uf) / Tm
    if not lb < 0.0 < ub or abs(u0) > Tm:
        raise ProblemError(f"torque_limit: {Tm:g} does not exceed the hold inputs {u0:g}, {uf:g}")

    rigid = plant.rigid_body()
    bb = time_from_amplitude(end - start, Tm, rigid.inertia, rigid.damping)
    Phi, Gamma = plant.exact_step(Ts)

    if state_scale is None:
        scale = _state_scale(Phi, Gamma, e0, bb.command(np.sign(end - start)), Ts)
    else:
        scale = np.asarray(state_scale, float).ravel()
        if scale.shape != (n,) or not np.all(np.isfinite(scale)) or np.any(scale <= 0):
            raise ProblemError(f"state_scale: expected {n} positive finite numbers")

    k_rigid = max(1, int(math.floor(bb.move_time_s / Ts * (1 + 1e-12))))
    if max_samples is None:
        max_samples = 20 * k_rigid + 100
    if isinstance(max_samples, bool) or not isinstance(max_samples, int) or max_samples < 1:
        raise ProblemError(f"max_samples: expected a positive integer, got {max_samples!r}")

    # Columns Phi^j Gamma (j = 0, 1, ...) and powers Phi^k e0, grown on demand.
    cols: list[np.ndarray] = [Gamma / scale]
    free: list[np.ndarray] = [e0 / scale]  # Phi^k e0, scaled; index k
    Phi_s = Phi  # Phi applied to unscaled vectors

    def grow(k: int) -> None:
        while len(cols) < k:
            cols.append((Phi_s @ (cols[-1] * scale)) / scale)
        while len(free) <= k:
            free.append((Phi_s @ (free[-1] * scale)) / scale)

    solutions: dict[int, tuple[float, np.ndarray]] = {}

    def residual(k: int) -> float:
        if k in solutions:
            return solutions[k][0]
        grow(k)
        # C = [Phi^(k-1) Gamma ... Gamma]: sample 0 acts longest
        C = np.column_stack(cols[:k][::-1]) * Tm
        rhs = -free[k]
        sol = lsq_linear(C, rhs, bounds=(lb, ub), method="bvls", tol=1e-13, max_iter=20 * k + 100)
        r = float(np.linalg.norm(C @ sol.x - rhs))
        solutions[k] = (r, sol.x)
        return r

    def feasible(k: int) -> bool:
        return k >= 1 and residual(k) <= tol

    if feasible(k_rigid):
        hi, step = k_rigid, 1
        while True:
            cand = hi - step
            if cand < 1:
                lo = 0
                break
            if feasible(cand):
                hi, step = cand, 2 * step
            else:
                lo = cand
                break
    else:
        lo, step = k_rigid, 1
        while True:
            cand = min(lo + step, max_samples)
            if feasible(cand):
                hi = cand
                break
            if cand >= max_samples:
                raise InfeasibleMoveError(
                    f"max_samples: no zero-residual command within {max_samples} samples "
                    f"({max_samples * Ts:g} s); best residual {solutions[cand][0]:.3g} > tol {tol:g}"
                )
            lo, step = cand, 2 * step
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if feasible(mid):
            hi = mid
        else:
            lo = mid

    r, v = solutions[hi]
    u = v * Tm + uf
    e = e0.copy()
    for ui in u:
        e = Phi @ e + Gamma * (ui - uf)
    command = Command(
        np.arange(hi + 1) * Ts, u, "zoh", hold_after=float(uf), hold_before=float(u0),
        label=f"least squares (Ts = {Ts * 1e3:g} ms)",
        meta={"method": "pao-lsq", "sample_time_s": Ts, "samples": hi, "residual": r},
    )
    return LsqResult(
        move_time_s=hi * Ts, samples=hi, sample_time_s=Ts, command=command, residual=r,
        solve_time_s=time.perf_counter() - t_start, iterations=len(solutions), rigid_time_s=bb.move_time_s,
        state_scale=scale, end_error=e, residuals={k: s[0] for k, s in sorted(solutions.items())},
    )
