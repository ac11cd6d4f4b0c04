"""The plant interface every model implements, and the generic parts they share.

A plant is a single-input ODE ``xdot = f(x, u)`` with a *position* state (the coordinate a
move is specified in), a *tip acceleration* output (the vibration the spec limits), rest
states, and a discretisation the multiple-shooting transcription calls. CasADi Functions
with named inputs/outputs are the contract: they are built once per plant object.
"""

from __future__ import annotations

import math
from abc import ABC, abstractmethod
from collections import OrderedDict
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np

from ..errors import ProblemError

HOLDS = ("zoh", "foh")
#: Scaled plants a plant keeps (:meth:`Plant.scaled`), least recently used out.
SCALED_MEMO = 512
#: Modes with a damping ratio below this count as flexible (lightly damped).
FLEXIBLE_DAMPING_MAX = 0.3


@dataclass(frozen=True)
class RigidBody:
    """Rigid-body approximation ``inertia * qdd + damping * qd = u`` of a plant (SI units)."""

    inertia: float
    damping: float


class Plant(ABC):
    """Abstract single-input plant.

    Subclasses set ``kind``, ``name``, ``state_names``, ``position_index``, ``position_unit``
    (``"rad"`` or ``"m"``), ``input_unit`` (``"N*m"`` or ``"N"``) and implement :meth:`ode_expr`,
    :meth:`tip_expr`, :meth:`rest_state`, :meth:`spec`, :meth:`rigid_body`, and the registry's
    constructors :meth:`from_spec` and :meth:`from_table`. What a plant can do beyond that it
    declares by overriding the capabilities below (``is_lti`` / :meth:`exact_step`,
    :meth:`flexible_modes`, :meth:`inverse_dynamics`, :attr:`input_lag_s`, ...): callers ask
    the plant, they never test its class.
    """

    kind: str = "plant"
    name: str = "plant"
    state_names: tuple[str, ...] = ()
    position_index: int = 0
    position_unit: str = "rad"
    input_unit: str = "N*m"
    #: number of fictitious robust copies of the flexible modes appended to the state
    robust_order: int = 0
    #: ``True`` when the ODE is ``A x + B u`` with constant ``A``, ``B`` (:meth:`exact_step` exists)
    is_lti: bool = False
    #: ``True`` when the flexible modes (robust copies included) are driven by the rigid body and never act back on
    #: it, so that scaling their ``omega`` or ``zeta`` leaves the rigid motion unchanged (the wire bonders' series
    #: mode): a budget design's omega/zeta scenarios then land on the target with the nominal one, and their rigid
    #: end rows, the nominal's again, are left out (:class:`~wb_ocp.ocp.constraints.EndWithinBudget`)
    series_modes: bool = False

    @property
    def nx(self) -> int:
        return len(self.state_names)

    # --- to implement -------------------------------------------------------------
    @abstractmethod
    def ode_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Symbolic state derivative, shape ``(nx, 1)``."""

    @abstractmethod
    def tip_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        """Symbolic tip acceleration, m/s^2 (scalar)."""

    @abstractmethod
    def rest_state(self, position: float) -> np.ndarray:
        """State ``(nx,)`` at rest at ``position`` (with the hold input applied)."""

    @abstractmethod
    def spec(self) -> dict[str, Any]:
        """JSON-able description from which :func:`wb_ocp.plants.from_spec` rebuilds the plant."""

    @abstractmethod
    def rigid_body(self) -> RigidBody:
        """Rigid-body approximation, used for lower bounds, guesses and scaling."""

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> "Plant":
        """Rebuild the nominal plant (no robust copies) from :meth:`spec` (registry: :mod:`wb_ocp.plants`)."""
        raise ProblemError(f"plant kind {cls.kind!r}: cannot be rebuilt from a spec")

    @classmethod
    def from_table(cls, table: dict[str, Any], section: str = "plant") -> "Plant":
        """Build the plant from a TOML ``[plant]`` table (keys checked, errors name ``section.key``)."""
        raise ProblemError(f"{section}.kind: plant kind {cls.kind!r} cannot be read from a problem file")

    # --- optional (capabilities with a generic default) ---------------------------
    @property
    def input_lag_s(self) -> float:
        """Time constant (s) of a first-order lag between the command and the acting input (0: none)."""
        return 0.0

    def with_amplifier_lag(self) -> "Plant":
        """The same plant with its amplifier lag in the loop (an evaluation plant)."""
        raise ProblemError(f"plant kind {self.kind!r} has no amplifier-lag model")

    def flexible_modes(self) -> list[tuple[float, float]]:
        """``(omega_n rad/s, zeta)`` of the lightly damped modes, sorted (generic: linearised at rest
        in the middle of the operating range; robust copies repeat a mode and are not listed twice)."""
        rng = self.position_range()
        p0 = 0.0 if rng is None else min(max(0.0, rng[0]), rng[1])
        A = self.linearization(self.rest_state(p0))[0]
        modes = set()
        for lam in np.linalg.eigvals(A):
            if lam.imag > 1e-9 and -lam.real / abs(lam) < FLEXIBLE_DAMPING_MAX:
                modes.add((round(abs(lam), 6), round(-lam.real / abs(lam), 9)))
        return sorted(modes)

    def inverse_dynamics(self, position: Any, velocity: Any, acceleration: Any) -> Any:
        """Input that makes the position follow a motion (numpy or CasADi): the rigid body
        ``inertia * qdd + damping * qd`` unless the plant knows better (computed torque)."""
        rb = self.rigid_body()
        return rb.inertia * acceleration + rb.damping * velocity

    def linear_model(self, start: float, end: float) -> "Plant | None":
        """An LTI model of this plant for a move from ``start`` to ``end`` (a seed for its designs), or
        ``None`` if it has none. LTI plants are their own."""
        return self if self.is_lti else None

    def computed_torque_model(self) -> "Plant | None":
        """The nominal nonlinear model whose inverse dynamics make a computed-torque feedforward for
        this machine, or ``None`` (then the feedforward is the rigid body's)."""
        return None

    def exact_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold ``(Phi, Gamma)`` over a step ``dt`` (LTI plants only)."""
        raise ProblemError(f"plant kind {self.kind!r} is not LTI: it has no exact discretisation")

    def linearization(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """``(A, tip row, n_physical)`` linearised at state ``x`` under its hold input.

        ``n_physical`` counts the states before the fictitious robust copies.
        """
        x = np.asarray(x, float)
        u = self.hold_input(float(x[self.position_index]))
        A = np.array(self.ode_jacobian(x, u)[0])
        xs = ca.SX.sym("x", self.nx)
        c = np.array(ca.Function("c", [xs], [ca.jacobian(self.tip_expr(xs, u), xs)])(x)).ravel()
        return A, c, self.nx - 2 * self.robust_order

    def hold_input(self, position: float) -> float:
        """Input that holds the plant at rest at ``position`` (gravity torque; 0 if none)."""
        return 0.0

    def rigid_motion_expr(self, x: ca.SX) -> ca.SX | None:
        """The state of the plant moving rigidly through the position and velocity of state ``x`` (SX symbol):
        every flexible mode riding undeflected on its drive, the lagged input at its hold value.

        ``None`` (the default): that state is affine in ``x`` (every LTI plant), so the linearisation at
        the target sees a rigid offset exactly. Plants with a curved rest manifold override it (the
        slider crank: ``x_P(theta)``); :func:`wb_ocp.ocp.constraints.rigid_offset_curvature` uses it.
        """
        return None

    def moving_state(self, position: float, velocity: float) -> np.ndarray:
        """State passing ``position`` in steady motion at ``velocity`` (terminal-velocity moves)."""
        raise ProblemError(f"move.terminal_velocity: not supported on plant kind {self.kind!r}")

    def moving_input(self, position: float, velocity: float) -> float:
        """Input that keeps the steady motion of :meth:`moving_state` going."""
        raise ProblemError(f"move.terminal_velocity: not supported on plant kind {self.kind!r}")

    def position_range(self) -> tuple[float, float] | None:
        """Allowed range of the position state, or ``None`` if unbounded."""
        return None

    def robustified(self, order: int) -> "Plant":
        """Plant with ``order`` extra copies of each flexible mode in series (thesis section 6.4, eq. 6.26)."""
        if order == 0:
            return self
        raise ProblemError(f"robust: plant kind {self.kind!r} has no robust augmentation")

    def design_plant(self, order: int) -> "Plant":
        """:meth:`robustified` of this plant object, made once per ``order`` and kept: every design of this
        plant at that order shares it, and with it the Functions and steady states it has built (a new robust
        copy per solve rebuilt its ODE Function, ~1.6 ms, and its rest states, ~0.4 ms, every time)."""
        made = self.__dict__.setdefault("_design_plants", {})
        if order not in made:
            made[order] = self.robustified(order)
        return made[order]

    def scaled(self, **scales: float) -> "Plant":
        """Plant with parameters scaled (omega_scale, zeta_scale, inertia_scale, damping_scale), made once per
        scales and kept (the last :data:`SCALED_MEMO` of them): the box search and the scenario designs ask for
        the same scaled plants again and again (the box cycle: 3227 calls, 377 distinct), and each is a new plant
        with its own built Functions and rest states. Treat the result as read-only, as :meth:`design_plant`'s."""
        key = tuple(sorted(scales.items()))
        memo = self.__dict__.setdefault("_scaled_memo", OrderedDict())
        plant = memo.get(key)
        if plant is None:
            plant = memo[key] = self._scaled(**scales)
            if len(memo) > SCALED_MEMO:
                memo.popitem(last=False)
        else:
            memo.move_to_end(key)
        return plant

    def _scaled(self, **scales: float) -> "Plant":
        """:meth:`scaled`'s new plant (plant kinds with scales override this)."""
        if all(v == 1.0 for v in scales.values()):
            return self
        raise ProblemError(f"robustness: plant kind {self.kind!r} does not support parameter scales")

    #: The SX symbols of a plant whose numbers (machine parameters and scales) are symbolic (the family plant of
    #: :meth:`parameter_family`), else None. Such a plant's step Functions (:meth:`discretize`) take them as a last
    #: input (named ``params``).
    family_symbols: ca.SX | None = None

    def parameter_family(self) -> tuple[dict[str, Any], "Plant", np.ndarray] | None:
        """``(family spec, family plant, values)``: the plants that differ from this one only in their numbers
        (machine parameters and the scales of :meth:`scaled`) share the family spec; the family plant has those
        numbers as SX symbols (:attr:`family_symbols`), and ``values`` are this plant's, in their order. One built
        (or compiled) Function of the family then serves every machine and every scenario of a robust design,
        the values passed as parameters (:func:`wb_ocp.front_ends.bang_bang.sampled_nlp.step_blocks`, the arc
        Newton's RK4 step, the worst-case search). ``None`` (the default): the plant kind has no family; each
        plant is its own structure."""
        return None

    def check_position(self, position: float, key: str = "position", deg: bool = False) -> None:
        """Raise unless ``position`` is in the operating range; ``deg``: say it in degrees (as a file gave it)."""
        rng = self.position_range()
        if rng is not None and not rng[0] - 1e-12 <= position <= rng[1] + 1e-12:
            f, unit = (math.degrees, "deg") if deg else (float, self.position_unit)
            raise ProblemError(f"{key}: {f(position):g} {unit} is outside the operating range "
                               f"[{f(rng[0]):g}, {f(rng[1]):g}] {unit}")

    # --- CasADi Functions (built once per plant object) ---------------------------
    def _xu_function(self, name: str, outputs: Any, names: list[str]) -> ca.Function:
        """``(x, u) -> outputs(x, u)`` as a named CasADi Function (``(x, u, params)`` for a plant with
        :attr:`family_symbols`)."""
        x, u = ca.SX.sym("x", self.nx), ca.SX.sym("u")
        ins, in_names = [x, u], ["x", "u"]
        if self.family_symbols is not None:
            ins, in_names = ins + [self.family_symbols], in_names + ["params"]
        return ca.Function(name, ins, outputs(x, u), in_names, names)

    @cached_property
    def ode(self) -> ca.Function:
        return self._xu_function("ode", lambda x, u: [self.ode_expr(x, u)], ["xdot"])

    @cached_property
    def ode_numeric(self) -> Any:
        """:attr:`ode` for numbers in Python loops (an integrator's right-hand side): ``(x, u) -> xdot`` as a
        float array, through CasADi's buffer interface (:class:`wb_ocp.numeric.Buffered`, ~40x less overhead)."""
        from ..numeric import Buffered

        return Buffered(self.ode)

    @cached_property
    def tip_acceleration(self) -> ca.Function:
        return self._xu_function("tip", lambda x, u: [self.tip_expr(x, u)], ["a_tip"])

    @cached_property
    def ode_jacobian(self) -> ca.Function:
        def jacobians(x: ca.SX, u: ca.SX) -> list[ca.SX]:
            f = self.ode_expr(x, u)
            return [ca.jacobian(f, x), ca.jacobian(f, u)]

        return self._xu_function("ode_jac", jacobians, ["A", "B"])

    def discretize(self, hold: str = "zoh", substeps: int = 4, h_max: float = 1.0) -> ca.Function:
        """Step Function ``F(x0, u0, u1, h) -> x1`` over one interval of length ``h``.

        ``hold="zoh"`` applies ``u0`` throughout; ``"foh"`` ramps linearly from ``u0`` to ``u1``.
        The generic version is classic RK4 with ``substeps`` steps (an SX Function; the
        transcription calls it on every shooting node at once through ``Function.map``, see
        :class:`~wb_ocp.ocp.transcription.MultipleShooting` for the measured choice of RK4
        and of this graph); LTI plants are integrated exactly by the transcription instead.
        """
        # the plant's ODE Function inlined (as fast to evaluate as ode_expr, ~100x faster to build: a slider
        # crank's ode_expr re-derives the crank's acceleration, ~1 ms a call, 16 calls a step)
        extra = [] if self.family_symbols is None else [self.family_symbols]

        def rk4(x: ca.SX, u0: ca.SX, u1: ca.SX, h: ca.SX) -> ca.SX:
            def u_at(s: Any) -> Any:  # s in [0, 1] across the interval
                return u0 if hold == "zoh" else u0 + (u1 - u0) * s

            return self._rk4(x, u_at, h, substeps, extra)[0]

        return self.step_function(hold, rk4)

    def step_tangent(self, x: ca.SX, u: ca.SX, h: Any, dx: ca.SX, du: ca.SX, dh: ca.SX, substeps: int = 1,
                     h_max: float = 1.0, scales: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
        """``(x1, dx1)``: :meth:`discretize`'s zero-order-hold step from ``x`` under ``u`` over ``h`` (the same
        operations) and its directional derivative along the tangents ``dx`` (``nx x m``), ``du`` and ``dh``
        (``1 x m``). Here (``substeps`` classic RK4 steps of ``h / substeps``) by the chain rule through the
        stages with the ODE's own sparse Jacobian (:attr:`ode_jacobian`), ``dk = f_x dz + f_u du``: fewer
        operations than differentiating the step's graph with ``ca.jacobian`` (on the robust slider crank with
        the lag, nx = 9, the arc Newton's sensitivity step has ~2430 instructions instead of 4044, a drive-rate
        sample's Jacobian block 3567 instead of 6505). ``scales``: a parameter family's symbols (its Functions'
        last input, :attr:`family_symbols`); ``h_max``: as :meth:`discretize`'s (a plant with an exact step uses it)."""
        return self._rk4(x, lambda s: u, h, substeps, [] if scales is None else [scales], (dx, du, dh))

    def _rk4(self, x: ca.SX, u_at: Any, h: Any, substeps: int, extra: list, tangent: tuple | None = None) -> tuple:
        """``substeps`` classic RK4 steps over ``h`` with the input ``u_at(s)`` at the fraction ``s`` of the
        interval, and with ``tangent = (dx, du, dh)`` (zero-order hold: ``du`` the constant input's tangent) their
        directional derivative by the chain rule through the stages, ``dk = f_x dz + f_u du``:
        ``(x1, dx1 or None)``. The one RK4 of :meth:`discretize` and :meth:`step_tangent`."""
        dt = h / substeps
        dx, du, dh = tangent if tangent is not None else (None, None, None)
        ddt = None if tangent is None else dh / substeps
        for i in range(substeps):
            fractions = (i / substeps, (i + 0.5) / substeps, (i + 0.5) / substeps, (i + 1) / substeps)
            k, dk = [], []
            z, dz = x, dx
            for j, c in enumerate((0.5, 0.5, 1.0, None)):  # the stages: k_j at z_j = x + c_(j-1) dt k_(j-1)
                uj = u_at(fractions[j])
                k.append(self.ode(z, uj, *extra))
                if tangent is not None:
                    fx, fu = self.ode_jacobian(z, uj, *extra)
                    dk.append(ca.mtimes(fx, dz) + ca.mtimes(fu, du))
                if c is not None:
                    z = x + (dt / 2 if c == 0.5 else dt) * k[-1]
                    if tangent is not None:
                        dz = dx + c * (ca.mtimes(k[-1], ddt) + dt * dk[-1])
            ks = k[0] + 2 * k[1] + 2 * k[2] + k[3]
            x = x + dt / 6 * ks
            if tangent is not None:
                dx = dx + ca.mtimes(ks, ddt) / 6 + dt / 6 * (dk[0] + 2 * dk[1] + 2 * dk[2] + dk[3])
        return x, dx

    def step_function(self, hold: str, step: Any) -> ca.Function:
        """``F(x0, u0, u1, h) -> x1 = step(x0, u0, u1, h)`` (SX) for a ``hold`` of :data:`HOLDS`
        (``F(x0, u0, u1, h, params)`` for a plant with :attr:`family_symbols`)."""
        if hold not in HOLDS:
            raise ProblemError(f"hold: unknown value {hold!r}; valid: {', '.join(HOLDS)}")
        x0, u0, u1, h = ca.SX.sym("x0", self.nx), ca.SX.sym("u0"), ca.SX.sym("u1"), ca.SX.sym("h")
        ins, names = [x0, u0, u1, h], ["x0", "u0", "u1", "h"]
        if self.family_symbols is not None:  # a parameter family's plant: its numbers are an input
            ins, names = ins + [self.family_symbols], names + ["params"]
        return ca.Function("F", ins, [step(x0, u0, u1, h)], names, ["x1"])

    def __repr__(self) -> str:
        return f"<{type(self).__name__} {self.name!r} nx={self.nx}>"
