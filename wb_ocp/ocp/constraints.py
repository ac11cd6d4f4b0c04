"""Path and terminal constraints of the minimum-time OCP, as objects the transcription takes.

Each constraint touches the NLP in one or both of two ways: **bounds** on the shooting-node states
(numeric, set at every solve from the move's data: cheap, and they keep one built solver for every
move) and **expressions** (symbolic rows ``lb <= g <= ub``, built once with the transcription).
:func:`end_constraints` chooses the list a design needs:

* :class:`FixedStart` -- the first node is the start state (always);
* :class:`FixedEnd` -- the last node is the end state: at rest (robust copies included; the hold
  torque on the nonlinear plant) or in steady motion for a terminal-velocity move;
* :class:`EndWithinBudget` -- instead of :class:`FixedEnd`: the residual vibration left at the end
  is at most the budget (``move.vibration_budget``; several scenarios sharing one command);
* :class:`PositionRange` -- interior nodes inside the plant's operating range (the crank's).

The input limit ``|u| <= Tm (1 - torque_reserve)`` is the front end's (its decisions are the inputs,
bounded by the ``limit`` parameter, which is ``move.design_torque_limit``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..plants.base import Plant


class Constraint:
    """Base class: no bounds, no expressions. ``key`` enters the solver's structure key."""

    key: str = ""

    def node_bounds(self, lo: np.ndarray, hi: np.ndarray, plant: Plant, x_start: np.ndarray,
                    x_end: np.ndarray) -> None:
        """Tighten the node-state bounds ``lo``, ``hi`` ``(n_nodes + 1, nx)`` of one scenario in place."""

    def expressions(self, plant: Plant, s: int, X: Any, x_end: Any, budget: Any) -> tuple[Any, list, list] | None:
        """Rows ``(g, lb, ub)`` for scenario ``s`` with node states ``X`` (nx, n_nodes + 1), the end-state
        parameter ``x_end`` and the ``budget`` parameter (SX or MX), or ``None``."""
        return None


class FixedStart(Constraint):
    key = "start"

    def node_bounds(self, lo, hi, plant, x_start, x_end):
        lo[0] = hi[0] = x_start


class FixedEnd(Constraint):
    key = "end"

    def node_bounds(self, lo, hi, plant, x_start, x_end):
        lo[-1] = hi[-1] = x_end


class PositionRange(Constraint):
    key = "range"

    def node_bounds(self, lo, hi, plant, x_start, x_end):
        rng = plant.position_range()
        if rng is not None:
            pi = plant.position_index
            lo[1:-1, pi] = np.maximum(lo[1:-1, pi], rng[0])
            hi[1:-1, pi] = np.minimum(hi[1:-1, pi], rng[1])


def modal_rows(A: np.ndarray, c: np.ndarray, n: int) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """The end-error rows of a vibration budget on the first ``n`` states of ``xdot = A x``, tip row ``c``.

    ``real``: the left-eigenvector row ``w_k`` of each non-oscillatory mode (``w_k d`` must vanish);
    ``complex``: ``2 (c v_k) w_k`` of each lightly damped mode, whose modulus on ``d`` is the mode's
    tip-acceleration amplitude (the initial amplitude of the free response, which then decays).
    """
    lam, V = np.linalg.eig(A[:n, :n])
    W = np.linalg.inv(V)
    real, cplx = [], []
    for k, lk in enumerate(lam):
        if abs(lk.imag) < 1e-9 * max(1.0, abs(lk)):
            real.append(W[k])
        elif lk.imag > 0:
            cplx.append(2.0 * (c[:n] @ V[:, k]) * W[k])
    return real, cplx


def real_tip_rows(A: np.ndarray, c: np.ndarray, n: int) -> list[np.ndarray]:
    """``(c v_k) w_k`` of each non-oscillatory mode of ``xdot = A x`` (first ``n`` states, tip row ``c``):
    its tip-acceleration contribution to the free response from the end error ``d`` (real)."""
    lam, V = np.linalg.eig(A[:n, :n])
    W = np.linalg.inv(V)
    return [np.real((c[:n] @ V[:, k]) * W[k]) for k, lk in enumerate(lam)
            if abs(lk.imag) < 1e-9 * max(1.0, abs(lk))]


#: Free-response samples of a free-rigid scenario's budget rows: periods of the slowest lightly damped
#: mode after the end, and samples per period (the sampled peak is within 1 - cos(pi/48) = 0.2 % of the
#: continuous one, which the margin :data:`FREE_RESPONSE_MARGIN` covers).
FREE_RESPONSE_PERIODS = 1.5
FREE_RESPONSE_PER_PERIOD = 48
FREE_RESPONSE_MARGIN = 1.0 - 2.2e-3


def free_response_rows(A: np.ndarray, c: np.ndarray, n: int) -> np.ndarray | None:
    """Rows ``c e^(A t_k)`` (first ``n`` states) at the sample times ``t_k`` of :data:`FREE_RESPONSE_PERIODS`
    periods of the slowest lightly damped mode: the tip acceleration of the free response from the end
    error ``d`` at ``t_k`` is ``rows @ d``. Bounding each sample bounds the residual exactly (to the sampling),
    where the sum of the modes' amplitudes (:func:`modal_rows`, :func:`real_tip_rows`) adds a coasting
    crank's tip acceleration to the mode's peak as if they were in phase at every instant. ``None``
    without a lightly damped mode (no period to sample over)."""
    from scipy.linalg import expm

    lam = np.linalg.eigvals(A[:n, :n])
    w = [abs(lk.imag) for lk in lam if abs(lk.imag) >= 1e-9 * max(1.0, abs(lk))]
    if not w:
        return None
    T = 2 * np.pi / min(w)
    k = int(np.ceil(FREE_RESPONSE_PERIODS * FREE_RESPONSE_PER_PERIOD))
    step = expm(A[:n, :n] * (FREE_RESPONSE_PERIODS * T / k))
    rows, r = [], np.asarray(c[:n], float)
    for _ in range(k + 1):
        rows.append(r)
        r = r @ step
    return np.array(rows)


def rigid_offset_curvature(plant: Any, x: Any, target: np.ndarray) -> Any:
    """The part of the end error ``x - target`` that the curvature of the plant's rigid motion makes.

    A scenario that need not land on the target (an inertia or damping error) ends at another angle,
    still turning. Its end error holds the rigid state there, ``M(x) - M(target)`` (``M``:
    :meth:`~wb_ocp.plants.base.Plant.rigid_motion_expr`, the modes riding on the slider), of which the
    linearisation at the target sees only the tangent ``M'(target) (x - target)``. On the slider crank the
    rest (the curvature of ``x_P(theta)``: 1e-5 m at a 0.05 rad offset; ``x_P'(theta)`` changing under a
    crank still turning at 3.5 rad/s: 2e-3 m/s) reads, through the linearised tip row, as 10-200 m/s^2
    of vibration that is not there. This returns ``M(x) - M(target) - M'(target) (x - target)``, to be
    subtracted from the end error; ``0`` when ``M`` is affine (``None``, LTI plants). ``x``: SX or MX.
    """
    xs = ca.SX.sym("x", plant.nx)
    M = plant.rigid_motion_expr(xs)
    if M is None:
        return 0.0
    t = np.asarray(target, float)
    fM = ca.Function("rigid_motion", [xs], [M])
    m_t = fM(t)
    dm_t = ca.Function("rigid_motion_jac", [xs], [ca.jacobian(M, xs)])(t)
    return fM(x) - m_t - ca.mtimes(dm_t, x - ca.DM(t))


@dataclass
class EndWithinBudget(Constraint):
    """Residual vibration at most the budget; ``targets`` are the numeric end states per scenario
    (the non-LTI plants are linearised there, so they are part of the structure). ``free_rigid[s]``:
    scenario ``s`` (an inertia or damping error) need not land on the target (one command cannot land
    plants of other inertia at the same angle; the servo loop holds the position): its non-oscillatory
    modes are left free and their tip-acceleration contributions (:func:`real_tip_rows`: a crank still
    coasting accelerates the tip) count with the mode's: its free response from the end error is sampled
    (:func:`free_response_rows`) and every sample bounded by the budget, which is the residual itself
    (the sum of the amplitudes would add the coasting crank's tip acceleration to the mode's peak as if
    they were in phase at every instant); its end error is taken
    relative to the rest manifold's tangent at the target (:func:`rigid_offset_curvature`), so that the
    angle it ends at is not read as vibration."""

    targets: list[np.ndarray]
    free_rigid: tuple[bool, ...] = ()
    #: per scenario: its rigid body lands with the nominal's (an omega/zeta scenario of a plant with
    #: :attr:`~wb_ocp.plants.base.Plant.series_modes`), so its rows that must vanish are the nominal's again and
    #: are left out: repeated, they made the constraint Jacobian rank-deficient, and IPOPT on the 10 arcs of the
    #: nonlinear descent over omega x 0.95 / 1 / 1.05 stopped "acceptable" after 41 iterations (3000 without
    #: converging with OpenBLAS's Prescott kernels) where it now converges in 16
    implied_rigid: tuple[bool, ...] = ()
    key: str = "budget"

    def __post_init__(self) -> None:
        if any(self.free_rigid):
            self.key = "budget-free" + "".join("1" if f else "0" for f in self.free_rigid)
        if any(self.implied_rigid):
            self.key += "-implied" + "".join("1" if f else "0" for f in self.implied_rigid)

    def _parts(self, plant, s, X, x_end) -> dict[str, Any]:
        """The end error's pieces: ``{"response": tip rows}`` of a free-rigid scenario with a sampled free
        response, else ``{"zero": rows that must vanish, "terms": (re, im) of each amplitude term}``
        (``im`` None for a coasting crank's real tip contribution)."""
        A, c, n = plant.linearization(self.targets[s])
        free = s < len(self.free_rigid) and self.free_rigid[s]
        d = X[:, -1] - x_end
        if free:
            d = d - rigid_offset_curvature(plant, X[:, -1], self.targets[s])
            rows = free_response_rows(A, c, n)
            if rows is not None:  # the free response sampled: |tip(t_k)| <= budget, both signs (linear rows)
                return {"response": ca.mtimes(ca.DM(rows), d[:n]) / FREE_RESPONSE_MARGIN}
        d = d[:n]
        real, cplx = modal_rows(A, c, n)
        if free or (s < len(self.implied_rigid) and self.implied_rigid[s]):
            real = []
        zero = [ca.mtimes(ca.DM(np.real(r) / max(np.abs(r).max(), 1e-300)).T, d) for r in real]
        terms = [(ca.mtimes(ca.DM(np.real(co)).T, d), ca.mtimes(ca.DM(np.imag(co)).T, d)) for co in cplx]
        terms += [(ca.mtimes(ca.DM(r).T, d), None) for r in (real_tip_rows(A, c, n) if free else [])]
        return {"zero": zero, "terms": terms}

    def expressions(self, plant, s, X, x_end, budget):
        """End conditions allowing a residual vibration up to ``budget`` (m/s^2).

        Linearise the plant at the target (``targets[s]``, numeric) and decompose the end-state
        error ``d = X[:, -1] - x_end`` on its eigenvectors (:func:`modal_rows`): non-oscillatory
        modes (the rigid body) must vanish; each lightly damped mode's tip-acceleration amplitude
        is bounded, summed over modes (conservative for several). Fictitious robust copies are
        left free: a budget replaces exact rest. A free-rigid scenario instead bounds its sampled
        linearised free response, both signs (:func:`free_response_rows`; linear rows).
        """
        parts = self._parts(plant, s, X, x_end)
        if "response" in parts:
            return _response_rows(parts["response"], budget)
        g = list(parts["zero"])
        amp = 0
        for re, im in parts["terms"]:
            amp = amp + ca.sqrt(re**2 + (0 if im is None else im**2) + 1e-12)
        n_zero = len(g)
        g.append(amp - budget)
        return ca.vertcat(*g), [0.0] * n_zero + [-np.inf], [0.0] * (n_zero + 1)

    def polygon_expressions(self, plant, s, X, x_end, budget, sides: int):
        """:meth:`expressions` with the amplitude circle replaced by the inscribed regular polygon of ``sides``
        sides (``Re(e^{-i phi} z) <= cos(pi / sides) budget``; a real tip term: ``|r d| <= budget``): rows
        linear in the end error, conservative by at most ``1 - cos(pi / sides)`` of the budget. Only where
        one term carries the amplitude (a sum over several needs their split as variables); else None."""
        parts = self._parts(plant, s, X, x_end)
        if "response" in parts:
            return _response_rows(parts["response"], budget)
        if len(parts["terms"]) != 1:
            return None
        re, im = parts["terms"][0]
        if im is None:
            amp = [re - budget, -re - budget]
        else:
            sides_dir, inset = inscribed_polygon(sides)  # every side in one product (not an expression per side)
            amp = [ca.mtimes(ca.DM(sides_dir), ca.vertcat(re, im)) - inset * budget]
        n_zero, n_amp = len(parts["zero"]), 2 if im is None else sides
        return ca.vertcat(*parts["zero"], *amp), [0.0] * n_zero + [-np.inf] * n_amp, [0.0] * (n_zero + n_amp)


def inscribed_polygon(sides: int) -> tuple[np.ndarray, float]:
    """``(D, c)``: the regular polygon of ``sides`` sides inscribed in the unit circle as the half-planes
    ``D[k] . (Re z, Im z) <= c`` (``D[k] = (cos phi_k, sin phi_k)``, ``phi_k = 2 pi k / sides``,
    ``c = cos(pi / sides)``): ``|z| <= a`` replaced by ``Re(e^{-i phi_k} z) <= c a``, conservative by at most
    ``1 - c`` of ``a``. The one geometry of the budget's polygon rows (:meth:`EndWithinBudget.polygon_expressions`,
    the drive-rate LP's ``sampled._LTIGrid``)."""
    phis = 2 * np.pi * np.arange(sides) / sides
    return np.column_stack([np.cos(phis), np.sin(phis)]), float(np.cos(np.pi / sides))


def _response_rows(tip: Any, budget: float) -> tuple[Any, list[float], list[float]]:
    """``|tip_k| <= budget`` as rows ``tip - budget <= 0``, ``-tip - budget <= 0``."""
    g = ca.vertcat(tip - budget, -tip - budget)
    return g, [-np.inf] * g.shape[0], [0.0] * g.shape[0]


def end_constraints(budget_targets: list[np.ndarray] | None, free_rigid: tuple[bool, ...] = (),
                    implied_rigid: tuple[bool, ...] = ()) -> list[Constraint]:
    """The constraint list of a design: rest/steady end, or the budget when ``budget_targets`` are given
    (``free_rigid``, ``implied_rigid``: see :class:`EndWithinBudget`)."""
    end: Constraint = (EndWithinBudget(budget_targets, tuple(free_rigid), tuple(implied_rigid))
                       if budget_targets is not None else FixedEnd())
    return [FixedStart(), end, PositionRange()]
