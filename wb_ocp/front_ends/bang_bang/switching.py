"""Arc structures and Pontryagin's switching function of bang-bang commands.

``sigma(t) = sum_s B_s^T lambda_s(t)``, with the costates propagated from the NLP's continuity
multipliers: the minimum-time input is ``u = Tm sign(sigma)`` and ``sigma`` vanishes at each switch.
LTI scenarios propagate the costate exactly (matrix exponentials); non-LTI scenarios (the nonlinear
slider-crank) through the transcription's own RK4 steps, ``sigma = (dF/du)^T lambda / h`` per step
(:func:`nonlinear_switching_on_intervals`): the discrete switching function of the NLP itself.
"""

from __future__ import annotations

import functools
import math
from typing import Any

import casadi as ca
import numpy as np

from ...command import Command
from ...ocp.cache import CACHE, structure_key
from ...ocp.transcription import NLPResult
from ...plants.base import Plant
from ...plants.expm import balanced_for_stack, expm_stack

#: Grid values within this fraction of the limit count as saturated.
SATURATED = 1e-3


def arcs_from_grid(u: np.ndarray, h: float, limit: float) -> tuple[list[int], np.ndarray]:
    """Arcs ``(signs, durations)`` of a grid input.

    Saturated intervals join the arc of their sign. An interval with an intermediate value
    holds a switch (or a short arc the grid cannot resolve): it is split into a part of the
    preceding sign and a part of the opposite sign with the same impulse, so a short arc
    hidden in one interval survives into the refinement.
    """
    u = np.clip(np.asarray(u, float) / limit, -1.0, 1.0)
    signs: list[int] = []
    durs: list[float] = []
    prev = 1 if u[0] >= 0 else -1
    for v in u:
        if abs(v) >= 1.0 - SATURATED:
            signs.append(1 if v > 0 else -1)
            durs.append(h)
        else:
            # fraction f of sign prev and (1 - f) of -prev with prev*f - prev*(1-f) = v
            f = (1.0 + prev * v) / 2.0
            signs += [prev, -prev]
            durs += [f * h, (1.0 - f) * h]
        prev = signs[-1]
    return merge_arcs(signs, np.array(durs))


def merge_arcs(signs: list[int], durations: np.ndarray) -> tuple[list[int], np.ndarray]:
    """Merge neighbouring arcs of equal sign."""
    out_s: list[int] = []
    out_d: list[float] = []
    for s, d in zip(signs, durations):
        if out_s and out_s[-1] == s:
            out_d[-1] += float(d)
        else:
            out_s.append(int(s))
            out_d.append(float(d))
    return out_s, np.array(out_d)


def insert_missing_arcs(plants: list[Plant], res: NLPResult, signs: list[int], durations: np.ndarray,
                        samples_per_arc: int = 200,
                        sigma: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[list[int], np.ndarray] | None:
    """Arcs with an opposite-sign arc inserted where the switching function disagrees with u.

    ``sigma = (t, sigma)`` if already known (non-LTI plants: :func:`nonlinear_switching_on_intervals`),
    else the LTI switching function is computed. Returns ``None`` when ``sign(sigma) == sign(u)``
    everywhere inside the arcs (an extremal).
    """
    knots = np.concatenate([[0.0], np.cumsum(durations)])
    t_all, sig_all = sigma if sigma is not None else switching_function_on_intervals(plants, res, samples_per_arc)
    out_s: list[int] = []
    out_d: list[float] = []
    changed = False
    for j, (a, b) in enumerate(zip(knots[:-1], knots[1:])):
        inside = (t_all > a) & (t_all < b)
        t, sig = t_all[inside], sig_all[inside]
        scale = max(np.abs(sig).max(), 1e-300)
        bad = (np.sign(sig) != signs[j]) & (np.abs(sig) > 1e-6 * scale)
        # disagreement right at the arc ends is the switch itself; look inside
        bad[:2] = bad[-2:] = False
        if not bad.any():
            out_s.append(signs[j])
            out_d.append(b - a)
            continue
        idx = np.flatnonzero(bad)
        t0, t1 = t[idx[0]], t[idx[-1]]
        out_s += [signs[j], -signs[j], signs[j]]
        out_d += [t0 - a, max(t1 - t0, (b - a) / samples_per_arc), b - t1]
        changed = True
    if not changed:
        return None
    return merge_arcs(out_s, np.array(out_d))


def switching_function_on_intervals(plants: list[Plant], res: NLPResult,
                                    samples: int) -> tuple[np.ndarray, np.ndarray]:
    """Pontryagin switching function ``sigma(t) = sum_s B_s^T lambda_s(t)`` on every shooting interval.

    On interval k, ``lambda_s(t) = exp(A^T (t_{k+1} - t)) mu_k`` with ``mu_k`` the multiplier of
    the k-th continuity constraint (IPOPT convention ``L = f + mu^T g``, ``g = x_{k+1} - F(x_k)``),
    for which the minimum-time input is ``u = Tm sign(sigma)``; summing over scenarios gives
    the switching function of the shared command. Each interval is sampled at ``samples + 2``
    evenly spaced times, both ends included, by powers of one matrix exponential per interval (all
    intervals' in one :func:`~wb_ocp.plants.expm.expm_stack`, not one per sample), its powers by doubling
    (``B^T E^j`` for ``j < 2m`` from ``j < m`` times ``E^m``: ~log2(n) stacked products). Returns
    ``(t, sigma)``, sorted by time; an interior knot appears twice (the limits from either side).
    """
    tk = np.asarray(res.node_times, float)
    K, n = len(tk) - 1, samples + 2
    dt = np.diff(tk) / (n - 1)  # per interval
    sig = np.zeros((K, n))
    for s, pl in enumerate(plants):  # batched over the intervals: one stacked exponential
        step = _costate_steps(pl.A, dt)  # lambda one sample earlier = step @ lambda
        lam = np.array([res.lam_dyn[s][k] for k in range(K)], float)
        R = np.broadcast_to(np.asarray(pl.B, float).ravel(), (K, 1, pl.nx))  # rows B^T step^j, j = 0, 1, ...
        P = step  # step^m, m = the rows so far
        while R.shape[1] < n:
            R = np.concatenate([R, R @ P], axis=1)
            P = P @ P
        sig += np.einsum("kjn,kn->kj", R[:, :n], lam)[:, ::-1]  # j steps back from t_{k+1}
    t = tk[:-1, None] + dt[:, None] * np.arange(n)[None]
    return t.ravel(), sig.ravel()


@functools.lru_cache(maxsize=64)
def _balanced_transpose(A: bytes, n: int) -> tuple[np.ndarray, float, np.ndarray]:
    """:func:`~wb_ocp.plants.expm.balanced_for_stack` of ``A^T`` (the ``n x n`` matrix with these bytes), once
    per matrix."""
    return balanced_for_stack(np.frombuffer(A, float).reshape(n, n).T)


def _costate_steps(A: np.ndarray, dt: np.ndarray) -> np.ndarray:
    """``exp(A^T dt_k)`` of every interval's sample step, ``(K, n, n)`` (:func:`~wb_ocp.plants.expm.expm_stack`
    of the balanced transpose)."""
    Ab, norm1, ratio = _balanced_transpose(np.ascontiguousarray(A, float).tobytes(), A.shape[0])
    return expm_stack(Ab, dt, norm1) * ratio


#: Samples of sigma per period of the plants' fastest mode: a sign change of sigma inside an arc lasting
#: many periods (a stiff mode, hundreds of periods per move) is seen, not stepped over.
SAMPLES_PER_PERIOD = 8
#: Upper bound of the samples per shooting interval (memory and time of the check).
MAX_SAMPLES_PER_INTERVAL = 4000


@functools.lru_cache(maxsize=64)
def _fastest_rate(A: bytes, n: int) -> float:
    """Largest ``|eigenvalue|`` of the ``n x n`` matrix with these bytes (rad/s), once per matrix."""
    return float(np.abs(np.linalg.eigvals(np.frombuffer(A, float).reshape(n, n))).max(initial=0.0))


def _samples_per_interval(plants: list[Plant], res: NLPResult, base: int) -> int:
    """``base``, or more where the longest interval spans many periods of the fastest mode (LTI plants)."""
    w = max(_fastest_rate(np.ascontiguousarray(p.A, float).tobytes(), p.nx) for p in plants)
    h = float(np.diff(res.node_times).max(initial=0.0))
    need = math.ceil(SAMPLES_PER_PERIOD * h * w / (2 * math.pi))
    return int(min(max(base, need), MAX_SAMPLES_PER_INTERVAL))


def switching_function_check(plants: list[Plant], res: NLPResult, cmd: Command, m: int,
                             samples_per_arc: int = 40,
                             sigma: tuple[np.ndarray, np.ndarray] | None = None) -> dict[str, Any]:
    """Check the arcs against the switching function.

    Returns the largest ``|sigma|`` at the switches relative to ``max |sigma|``
    (``sigma_at_switches``; 0 for an exact switch) and the fraction of arc-interior samples
    where ``sign(sigma) == sign(u)`` (``sign_agreement``; 1 for an extremal). ``sigma = (t, sigma)``
    if already known (non-LTI plants), else the LTI switching function is computed.
    """
    knots = cmd.knots_s
    t, sig = sigma if sigma is not None else switching_function_on_intervals(
        plants, res, _samples_per_interval(plants, res, max(samples_per_arc // m, 4)))
    abs_sig = np.abs(sig)
    scale = max(abs_sig.max(), 1e-300)
    sw = knots[1:-1]
    # sigma at a switch: both one-sided limits (the samples that coincide with the knot; a sample at every knot)
    at_knot = np.abs(t[:, None] - sw[None, :]) <= 1e-12 * max(cmd.duration_s, 1e-300)
    at_sw = np.where(at_knot, abs_sig[:, None], 0.0).max(axis=0) / scale if sw.size else np.zeros(0)
    # exclude samples next to the switches, where sigma is ~0 by construction: within 2 % of the move, or of
    # the sample's own arc if that is shorter (a short arc, e.g. the end correction of a stiff mode, is
    # checked too; with the move's 2 % alone it was never looked at)
    after = np.searchsorted(knots, t, side="right")
    arc = np.clip(after - 1, 0, knots.size - 2)
    margin = np.minimum(0.02 * cmd.duration_s, 0.02 * np.diff(knots)[arc])
    # the nearest knot is the one before or the one after the sample (knots are sorted)
    gap = np.minimum(np.abs(t - knots[np.clip(after - 1, 0, knots.size - 1)]),
                     np.abs(knots[np.clip(after, 0, knots.size - 1)] - t))
    near = gap < margin
    u = cmd.torque(t)
    agree = np.sign(sig[~near]) == np.sign(u[~near])
    return {
        "sigma_at_switches": float(at_sw.max()) if at_sw.size else 0.0,
        "sign_agreement": float(agree.mean()) if agree.size else 1.0,
        "switches": int(sw.size),
    }


# -- non-LTI plants: the costate through the transcription's own RK4 steps ---------------------------
def rk4_substep(plant: Plant, key: str | None = None) -> ca.Function:
    """``(x, u, h) -> (x1, A, b, B)`` of one classic RK4 step of length ``h`` under a constant ``u``.

    ``A = dx1/dx``, ``b = dx1/dh`` and ``B = df/du`` at ``x`` (for ``sigma = B^T lambda``).
    ``substeps`` of these are exactly one shooting interval of the transcription (``h = h_k / substeps``):
    ``x1`` is :meth:`~wb_ocp.plants.base.Plant.discretize`'s step, ``A`` and ``b`` its tangents
    (:meth:`~wb_ocp.plants.base.Plant.step_tangent`). SX with common subexpressions eliminated; cached per
    plant spec (or ``key``). A parameter family's plant (:attr:`~wb_ocp.plants.base.Plant.family_symbols`) takes
    its values as a last input, ``params``.
    """
    def build() -> ca.Function:
        n = plant.nx
        x, u, h = ca.SX.sym("x", n), ca.SX.sym("u"), ca.SX.sym("h")
        p = [] if plant.family_symbols is None else [plant.family_symbols]
        x1, T = plant.step_tangent(x, u, h, ca.horzcat(ca.SX.eye(n), ca.SX(n, 1)), ca.SX(1, n + 1),
                                  ca.horzcat(ca.SX(1, n), ca.SX(1, 1) + 1), scales=p[0] if p else None)
        B = plant.ode_jacobian(x, u, *p)[1]
        return ca.Function("rk4_substep", [x, u, h, *p], ca.cse([x1, T[:, :n], T[:, n], B]),
                           ["x", "u", "h", "params"][:3 + len(p)], ["x1", "A", "b", "B"])

    return CACHE.get(("rk4_substep", key or structure_key(plant.spec())), build)


def nonlinear_switching_on_intervals(plants: list[Plant], res: NLPResult, u: np.ndarray,
                                     substeps: int) -> tuple[np.ndarray, np.ndarray]:
    """Switching function ``sigma(t) = sum_s (df/du)^T lambda_s(t)`` of non-LTI scenarios on every interval.

    ``u`` (n_nodes,) is the input on each shooting interval (bang-bang: constant on it) and ``substeps``
    the transcription's RK4 steps per interval. On interval k the costate at its end is the
    continuity multiplier ``mu_k`` (IPOPT convention, as for LTI plants) and is propagated back
    through the RK4 steps, ``lambda_i = A_i^T lambda_{i+1}`` (``A_i = dx_{i+1}/dx_i`` of step i): the
    adjoint of the discretised dynamics, so this is the NLP's own switching function, and
    ``lambda`` at the start of interval k equals ``mu_{k-1}`` at a KKT point. Samples at the RK4 step
    boundaries, both interval ends included (an interior knot appears twice). Returns
    ``(t, sigma)`` sorted by time.
    """
    tk = np.asarray(res.node_times, float)
    n = tk.size - 1
    hs = np.diff(tk) / substeps
    u = np.asarray(u, float).reshape(1, n)
    sig = np.zeros((n, substeps + 1))
    for s, pl in enumerate(plants):
        F = rk4_substep(pl).map(n)
        nx = pl.nx
        x = np.asarray(res.x[s][:-1], float).T  # (nx, n): node states, start of each interval
        As, Bs = [], []
        for _ in range(substeps):
            x1, A, _, B = F(x, u, hs[None])
            As.append(np.array(A).reshape(nx, n, nx).transpose(1, 0, 2))  # (n, nx, nx): A_k
            Bs.append(np.array(B).T)
            x = np.array(x1)
        Bs.append(np.array(F(x, u, hs[None])[3]).T)  # B at the interval ends
        lam = np.asarray(res.lam_dyn[s], float)  # (n, nx)
        sig[:, substeps] += np.einsum("ki,ki->k", Bs[substeps], lam)
        for i in range(substeps - 1, -1, -1):
            lam = np.einsum("kij,ki->kj", As[i], lam)
            sig[:, i] += np.einsum("ki,ki->k", Bs[i], lam)
    t = tk[:-1, None] + hs[:, None] * np.arange(substeps + 1)[None]
    return t.ravel(), sig.ravel()
