"""Generic LTI plants, their robust augmentation (thesis eq. 6.26) and the two-mass example (thesis section 6.6)."""

from __future__ import annotations

import functools
from typing import Any

import casadi as ca
import numpy as np
from scipy.linalg import matrix_balance

from ..errors import ProblemError
from ..validation import choice, finite, integer, no_unknown_keys, nonnegative, positive
from .base import FLEXIBLE_DAMPING_MAX, Plant, RigidBody
from .expm import expm_function, hold_matrix, zoh_discretize

MAX_ROBUST_ORDER = 4


def _matrix(key: str, value: Any, rows: int | None = None, cols: int | None = None) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise ProblemError(f"{key}: expected a matrix of numbers, got {value!r}") from None
    if a.ndim == 1 and cols == 1:
        a = a.reshape(-1, 1)
    if a.ndim != 2 or (rows is not None and a.shape[0] != rows) or (cols is not None and a.shape[1] != cols):
        raise ProblemError(f"{key}: expected shape ({rows or 'n'}, {cols or 'n'}), got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ProblemError(f"{key}: entries must be finite")
    return a


def _names(key: str, value: Any) -> tuple[str, ...]:
    """``value`` as a tuple of names: a list of strings (a string is not split into its letters)."""
    if not isinstance(value, (list, tuple)) or not all(isinstance(v, str) for v in value):
        raise ProblemError(f"{key}: expected a list of strings (one name per state), got {value!r}")
    return tuple(value)


#: Relative tolerance of the modal tests: an eigenvalue's imaginary part below it (times the largest
#: eigenvalue) is real, a damping ratio below it is zero.
MODE_TOL = 1e-6
#: PBH: a mode is uncontrollable when ``sigma_min([A - lam I, B])`` is below this, relative (balanced).
PBH_TOL = 1e-9


def _balanced(A: np.ndarray, B: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``(T^-1 A T, T^-1 B)`` with the diagonal ``T`` of LAPACK's balancing of ``[[A, B], [0, 0]]``."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A
    if B is not None:
        M[:n, n] = B
    Mb = matrix_balance(M, permute=False, separate=False)[0]
    return Mb[:n, :n], Mb[:n, n]


def balanced_eigvals(A: np.ndarray) -> np.ndarray:
    """Eigenvalues of ``A`` after balancing (omega^2 entries otherwise cost digits); read-only."""
    A = np.ascontiguousarray(A, dtype=float)
    return _balanced_eigvals(A.tobytes(), A.shape[0])


@functools.lru_cache(maxsize=256)
def _balanced_eigvals(a: bytes, n: int) -> np.ndarray:
    """:func:`balanced_eigvals` of the matrix with bytes ``a`` (cached: a warm re-solve asks again)."""
    ev = np.linalg.eigvals(_balanced(np.frombuffer(a, dtype=float).reshape(n, n))[0])
    ev.setflags(write=False)
    return ev


def lam_max(A: np.ndarray) -> float:
    """Largest eigenvalue magnitude of ``A`` (1 if all vanish)."""
    m = float(np.abs(balanced_eigvals(A)).max(initial=0.0))
    return m if m > 0 else 1.0


#: Eigenvalue clusters whose magnitudes differ by more than this factor get blocks of their own in
#: :func:`block_modal_transform`.
CLUSTER_GAP = 10.0


def block_modal_transform(A: np.ndarray, gap: float = CLUSTER_GAP) -> np.ndarray:
    """``V`` with ``V^-1 A V`` block diagonal: one block per cluster of eigenvalue magnitudes (slowest
    first), clusters split where consecutive magnitudes differ by more than ``gap``.

    In these coordinates a stiff mode is states of its own, whose magnitudes can be scaled, instead of
    the difference of two rigid-body positions (``x2 - x1`` of a two-mass plant at ``omega_n = 1e5``
    is 1e-9 of ``x1``: the digits a solver needs are gone in the original coordinates). Built from
    LAPACK's balancing, an ordered real Schur form per split and a Sylvester equation that decouples
    the blocks (the block diagonalisation of Bavely and Stewart); ``V`` is the identity when the
    spectrum is one cluster.
    """
    A = np.ascontiguousarray(A, dtype=float)
    return _block_modal_transform(A.tobytes(), A.shape[0], float(gap))


@functools.lru_cache(maxsize=64)
def _block_modal_transform(a: bytes, n: int, gap: float) -> np.ndarray:
    """:func:`block_modal_transform` of the matrix with bytes ``a`` (cached: ~0.5 ms a call, and a warm
    re-solve of the same plant needs it again); the result is read-only."""
    from scipy.linalg import schur, solve_sylvester

    A = np.frombuffer(a, dtype=float).reshape(n, n)
    Ab, D = matrix_balance(A, permute=False)
    V = np.array(D, float)
    mags = np.sort(np.abs(np.linalg.eigvals(Ab)))
    floor = 1e-9 * max(float(mags.max(initial=0.0)), 1e-300)
    cuts = [float(np.sqrt(max(a, floor) * b)) for a, b in zip(mags[:-1], mags[1:]) if b > gap * max(a, floor)]
    start = 0
    for cut in cuts:
        sub = Ab[start:, start:]
        T, Q, k = schur(sub, output="real", sort=lambda re, im, c=cut: np.hypot(re, im) < c)
        if k == 0 or k == sub.shape[0]:
            continue
        # [[I, X], [0, I]] decouples T when T11 X - X T22 = -T12
        X = solve_sylvester(T[:k, :k], -T[k:, k:], -T[:k, k:])
        W = np.eye(sub.shape[0])
        W[:k, k:] = X
        S = np.eye(n)
        S[start:, start:] = Q @ W
        V = V @ S
        Ab = np.linalg.solve(S, Ab @ S)
        start += k
    V.setflags(write=False)
    return V


def pbh_uncontrollable(A: np.ndarray, B: np.ndarray) -> complex | None:
    """An eigenvalue of ``A`` that ``B`` cannot reach (Popov-Belevitch-Hautus), or None.

    Scale-free: on the balanced pair, with the input column scaled to ``||A||``, the mode ``lam`` is
    uncontrollable when ``sigma_min([A - lam I, B]) < PBH_TOL * max(||A||, |lam|)``; a controllable mode
    of a plant with ``omega_n`` from 0.01 to 1e8 rad/s stays above 1e-3 of it, an uncontrollable one is at
    round-off (1e-16).
    """
    n = A.shape[0]
    Ab, Bb = _balanced(A, B)
    nb = np.linalg.norm(Bb)
    lams = np.linalg.eigvals(Ab)
    if nb == 0:
        return complex(lams[0])
    scale = np.linalg.norm(Ab, 2)
    scale = scale if scale > 0 else 1.0
    Bs = (Bb / nb * scale)[:, None]
    for lam in lams:
        sv = np.linalg.svd(np.hstack([Ab - lam * np.eye(n), Bs]), compute_uv=False)[-1]
        if sv < PBH_TOL * max(scale, abs(lam)):
            return complex(lam)
    return None


class LTIPlant(Plant):
    """``xdot = A x + B u``, tip acceleration ``a = tip_row @ x + tip_feedthrough * u``.

    Parameters
    ----------
    A : (nx, nx) array
    B : (nx,) or (nx, 1) array
    tip_row : (nx,) array, tip acceleration output row (m/s^2 per state unit)
    position_index : index of the state a move is specified in
    flexible_output : (nx,) array driving the robust copies (the flexible coordinate the
        modes act on, e.g. the tip position); defaults to the position state
    rigid : rigid-body approximation; estimated from the low-frequency response if omitted
    """

    kind = "lti"
    is_lti = True
    #: keys of a ``[plant]`` table of this kind besides ``kind``
    TABLE_KEYS = ("A", "B", "tip_acceleration", "tip_feedthrough", "position_index", "flexible_output",
                  "state_names", "name", "position_unit")

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> "LTIPlant":
        return cls(spec["A"], spec["B"], spec["tip_acceleration"], spec.get("tip_feedthrough", 0.0),
                   spec.get("position_index", 0), flexible_output=spec.get("flexible_output"),
                   state_names=spec.get("state_names") or None,
                   name=spec.get("name", "lti"), position_unit=spec.get("position_unit", "m"))

    @classmethod
    def from_table(cls, t: dict[str, Any], section: str = "plant") -> "LTIPlant":
        no_unknown_keys(section, t, {"kind", *cls.TABLE_KEYS})
        for k in ("A", "B", "tip_acceleration"):
            if k not in t:
                raise ProblemError(f"{section}.{k}: required for kind = \"lti\"")
        finite(f"{section}.tip_feedthrough", t.get("tip_feedthrough", 0.0))
        choice(f"{section}.position_unit", t.get("position_unit", "m"), ("m", "rad"))
        if "state_names" in t:
            _names(f"{section}.state_names", t["state_names"])
        return cls.from_spec(t)

    def __init__(
        self,
        A: Any,
        B: Any,
        tip_row: Any,
        tip_feedthrough: float = 0.0,
        position_index: int = 0,
        *,
        flexible_output: Any = None,
        state_names: tuple[str, ...] | None = None,
        name: str = "lti",
        position_unit: str = "m",
        input_unit: str = "N",
        rigid: RigidBody | None = None,
    ) -> None:
        self.A = _matrix("A", A)
        n = self.A.shape[0]
        if self.A.shape != (n, n):
            raise ProblemError(f"A: must be square, got shape {self.A.shape}")
        self.B = _matrix("B", B, n, 1)[:, 0]
        self.tip_row = _matrix("tip_acceleration", np.atleast_2d(tip_row), 1, n)[0]
        self.tip_feedthrough = finite("tip_feedthrough", tip_feedthrough)
        self.position_index = integer("position_index", position_index, 0, n - 1)
        fo = np.eye(n)[self.position_index] if flexible_output is None else flexible_output
        self.flexible_output = _matrix("flexible_output", np.atleast_2d(fo), 1, n)[0]
        self.state_names = _names("state_names", state_names) if state_names else tuple(f"x{i}" for i in range(n))
        if len(self.state_names) != n:
            raise ProblemError(f"state_names: expected {n} names, got {len(self.state_names)}")
        self.name = name
        self.position_unit = position_unit
        self.input_unit = input_unit
        self._rigid = rigid
        self._functions: dict[Any, ca.Function] = {}
        self.base: LTIPlant = self
        lam = pbh_uncontrollable(self.A, self.B)
        if lam is not None:
            raise ProblemError(f"A, B: the mode at eigenvalue {lam:.4g} is not controllable from the input")

    # --- Plant interface ---------------------------------------------------------
    def ode_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.mtimes(ca.DM(self.A), x) + ca.DM(self.B) * u

    def tip_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.mtimes(ca.DM(self.tip_row).T, x) + self.tip_feedthrough * u

    def rest_state(self, position: float) -> np.ndarray:
        return self._steady(position)[0]

    def hold_input(self, position: float) -> float:
        return self._steady(position)[1]

    def moving_state(self, position: float, velocity: float) -> np.ndarray:
        return self._steady(position, velocity)[0]

    def moving_input(self, position: float, velocity: float) -> float:
        return self._steady(position, velocity)[1]

    def _steady(self, position: float, velocity: float | None = None) -> tuple[np.ndarray, float]:
        """State and input at rest at ``position`` or, with a ``velocity``, in steady motion through it:
        ``A x + B u = xdot``, ``x[pos] = position`` with ``xdot = 0`` or ``velocity * dx_rest/dposition``
        (solved once per ``(position, velocity)`` and plant object; a copy of the state is returned)."""
        key = (float(position), None if velocity is None else float(velocity))
        known = self.__dict__.setdefault("_steady_states", {})
        if key not in known:
            known[key] = self._solve_steady(position, velocity)
        x, u = known[key]
        return x.copy(), u

    def _solve_steady(self, position: float, velocity: float | None) -> tuple[np.ndarray, float]:
        n = self.nx
        M = np.zeros((n + 1, n + 1))
        M[:n, :n] = self.A
        M[:n, n] = self.B
        M[n, self.position_index] = 1.0
        xdot = np.zeros(n) if velocity is None else velocity * (self.rest_state(1.0) - self.rest_state(0.0))
        rhs = np.concatenate([xdot, [position]])
        rows = np.maximum(np.abs(M).max(axis=1), 1e-300)  # row scaling: omega^2 entries
        Ms, rs = M / rows[:, None], rhs / rows
        sol = np.linalg.lstsq(Ms, rs, rcond=None)[0]
        if np.linalg.norm(Ms @ sol - rs) > 1e-9 * max(1.0, abs(position), abs(velocity or 0.0)):
            if velocity is None:
                raise ProblemError(f"position: the plant cannot rest at {position:g}")
            raise ProblemError(f"move.terminal_velocity: the plant cannot move steadily at {velocity:g}")
        if velocity is None:
            sol[np.abs(sol) < 1e-12 * max(np.abs(sol).max(), 1e-300)] = 0.0  # lstsq round-off
        return sol[:n], float(sol[n])

    def rigid_body(self) -> RigidBody:
        if self._rigid is not None:
            return self._rigid
        # 1/(s G(s)) ~ inertia * s + damping near s = 0 (G: input -> position)
        eig = np.abs(np.linalg.eigvals(self.A))
        scale = eig[eig > 1e-9].min() if np.any(eig > 1e-9) else 1.0
        e = np.eye(self.nx)[self.position_index]

        def inv_vel(s: float) -> float:
            g = e @ np.linalg.solve(s * np.eye(self.nx) - self.A, self.B)
            return 1.0 / (s * g)

        s1, s2 = 1e-4 * scale, 2e-4 * scale
        inertia = (inv_vel(s2) - inv_vel(s1)) / (s2 - s1)
        damping = max(inv_vel(s1) - inertia * s1, 0.0)
        if damping > 0 and abs(inertia) * scale <= 1e-9 * damping:
            inertia = 0.0  # a first-order rigid body, damping * qd = u (an integrator)
        if not (inertia > 0 or (inertia == 0 and damping > 0)):
            raise ProblemError("A, B: no rigid-body mode found at the position state")
        return RigidBody(float(inertia), float(damping))

    def spec(self) -> dict[str, Any]:
        b = self.base
        return {
            "kind": "lti",
            "A": b.A.tolist(),
            "B": b.B.tolist(),
            "tip_acceleration": b.tip_row.tolist(),
            "tip_feedthrough": b.tip_feedthrough,
            "position_index": b.position_index,
            "flexible_output": b.flexible_output.tolist(),
            "state_names": list(b.state_names),
            "name": b.name,
            "position_unit": b.position_unit,
            "robust_order": self.robust_order,
        }

    # --- modes and robust copies --------------------------------------------------
    def flexible_modes(self) -> list[tuple[float, float]]:
        """``(omega_n rad/s, zeta)`` of the lightly damped complex modes of the base plant."""
        cached = self.base.__dict__.get("_flexible_modes")
        if cached is not None:  # computed once per base plant (make_context asks on every solve)
            return list(cached)
        modes = []
        top = lam_max(self.base.A)
        for lam in balanced_eigvals(self.base.A):
            if lam.imag > MODE_TOL * top:  # a double zero splits into +-1e-8 j
                wn = abs(lam)
                z = -lam.real / wn
                if abs(z) < MODE_TOL:  # round-off of an undamped mode (it gave zeta = +-1e-17)
                    z = 0.0
                if z < FLEXIBLE_DAMPING_MAX:
                    modes.append((float(wn), float(z)))
        self.base.__dict__["_flexible_modes"] = tuple(sorted(modes))
        return sorted(modes)

    def robustified(self, order: int) -> "LTIPlant":
        order = integer("robust", order, 0, MAX_ROBUST_ORDER)
        base = self.base
        if order == 0:
            return base
        modes = base.flexible_modes()
        if not modes:
            raise ProblemError("robust: the plant has no lightly damped mode to make robust")
        n0 = base.nx
        n = n0 + 2 * order * len(modes)
        A = np.zeros((n, n))
        A[:n0, :n0] = base.A
        names = list(base.state_names)
        i = n0
        for k, (wn, z) in enumerate(modes):
            drive = np.zeros(n)
            drive[:n0] = base.flexible_output
            for r in range(order):
                # zdd = wn^2 (drive . x - z) - 2 zeta wn zd  (one more copy of the mode in series)
                A[i, i + 1] = 1.0
                A[i + 1, :] += wn**2 * drive
                A[i + 1, i] -= wn**2
                A[i + 1, i + 1] -= 2 * z * wn
                names += [f"mode{k}_copy{r + 1}", f"mode{k}_copy{r + 1}_rate"]
                drive = np.zeros(n)
                drive[i] = 1.0
                i += 2
        B = np.concatenate([base.B, np.zeros(n - n0)])
        tip = np.concatenate([base.tip_row, np.zeros(n - n0)])
        fo = np.concatenate([base.flexible_output, np.zeros(n - n0)])
        plant = type(self).__new__(type(self))
        plant.__dict__.update(base.__dict__)
        for key in ("ode", "ode_numeric", "tip_acceleration", "ode_jacobian", "_steady_states", "_design_plants"):
            plant.__dict__.pop(key, None)  # the base's built Functions and memos are not the copy's
        plant._functions = {}
        plant.A, plant.B, plant.tip_row, plant.flexible_output = A, B, tip, fo
        plant.state_names = tuple(names)
        plant.robust_order = order
        plant.base = base
        return plant

    # --- exact discretisation -----------------------------------------------------
    def exact_step(self, dt: float) -> tuple[np.ndarray, np.ndarray]:
        """Exact zero-order-hold ``(Phi, Gamma)`` over ``dt`` (numeric, :func:`~wb_ocp.plants.expm.zoh_discretize`)."""
        return zoh_discretize(self.A, self.B, dt)

    def exact_step_function(self, h_max: float) -> ca.Function:
        """``h -> (Phi, G0, G1)`` symbolic in the step, exact to ~1e-14 for ``h <= h_max``:
        ``x(h) = Phi x0 + G0 u0 + G1 (u1 - u0) / h`` (zero- or first-order hold)."""
        key = ("exact_step", float(h_max))
        if key not in self._functions:
            n = self.nx
            E = expm_function(hold_matrix(self.A, self.B, foh=True), h_max)
            h = ca.SX.sym("h")
            Eh = E(h)
            self._functions[key] = ca.Function("exact_step", [h], [Eh[:n, :n], Eh[:n, n], Eh[:n, n + 1]],
                                               ["h"], ["Phi", "G0", "G1"])
        return self._functions[key]

    def discretize(self, hold: str = "zoh", substeps: int = 1, h_max: float = 1.0) -> ca.Function:
        """Exact step ``F(x0, u0, u1, h) -> x1`` for piecewise-constant or -linear input.

        ``substeps`` is ignored: the step is the exact matrix-exponential solution,
        valid to ~1e-14 relative for ``h <= h_max``.
        """
        def exact(x0: ca.SX, u0: ca.SX, u1: ca.SX, h: ca.SX) -> ca.SX:
            Phi, G0, G1 = self.exact_step_function(h_max)(h)
            x1 = ca.mtimes(Phi, x0) + G0 * u0
            return x1 + G1 * (u1 - u0) / h if hold == "foh" else x1

        return self.step_function(hold, exact)

    def step_tangent(self, x: ca.SX, u: ca.SX, h: Any, dx: ca.SX, du: ca.SX, dh: ca.SX, substeps: int = 1,
                     h_max: float = 1.0, scales: ca.SX | None = None) -> tuple[ca.SX, ca.SX]:
        """The exact zero-order-hold step ``x1 = Phi x + G0 u`` (:meth:`discretize`) and its tangent:
        ``d x1 = Phi dx + G0 du + (A x1 + B u) dh`` (``d/dh exp(M h) = M exp(M h)``)."""
        Phi, G0, _ = self.exact_step_function(h_max)(h)
        x1 = ca.mtimes(Phi, x) + G0 * u
        return x1, ca.mtimes(Phi, dx) + ca.mtimes(G0, du) + ca.mtimes(ca.mtimes(ca.DM(self.A), x1) + ca.DM(self.B) * u,
                                                                       dh)

    def linearization(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        return self.A, self.tip_row, self.base.nx


class TwoMassPlant(LTIPlant):
    """Two-mass example of thesis section 6.6 (force on M1, damper b to ground on M1).

    The spring ``k`` and damper ``c`` between the masses are set from the flexible mode's
    ``omega_n`` and ``zeta``: the relative coordinate ``x2 - x1`` has the reduced mass
    ``mu = m1 m2 / (m1 + m2)``, so ``omega_n^2 = k (1/m1 + 1/m2)`` gives ``k = mu omega_n^2`` and
    ``c = 2 zeta omega_n mu`` (k = 1e4 N/m, c = 10 N*s/m by default, thesis 6.6). The damper ``b``
    to ground adds about ``b (m2/(m1+m2))^2 / (2 mu omega_n)`` to the mode's damping ratio.
    State ``[x1, v1, x2, v2]`` (m, m/s); position = x2; tip acceleration = acceleration of M2.
    """

    kind = "two-mass"
    PARAMETERS = ("m1", "m2", "b", "omega_n", "zeta")

    @classmethod
    def from_spec(cls, spec: dict[str, Any]) -> "TwoMassPlant":
        return cls(**{k: spec[k] for k in cls.PARAMETERS if k in spec})

    @classmethod
    def from_table(cls, t: dict[str, Any], section: str = "plant") -> "TwoMassPlant":
        no_unknown_keys(section, t, {"kind", *cls.PARAMETERS})
        return cls(**{k: finite(f"{section}.{k}", t[k]) for k in cls.PARAMETERS if k in t})

    def __init__(self, m1: float = 2.0, m2: float = 2.0, b: float = 0.5,
                 omega_n: float = 100.0, zeta: float = 0.05) -> None:
        m1, m2 = positive("m1", m1), positive("m2", m2)
        b, omega_n, zeta = nonnegative("b", b), positive("omega_n", omega_n), positive("zeta", zeta)
        self.parameters = {"m1": m1, "m2": m2, "b": b, "omega_n": omega_n, "zeta": zeta}
        mu = m1 * m2 / (m1 + m2)  # reduced mass of the relative coordinate
        k = mu * omega_n**2
        c = 2 * zeta * omega_n * mu
        A = [
            [0, 1, 0, 0],
            [-k / m1, -(b + c) / m1, k / m1, c / m1],
            [0, 0, 0, 1],
            [k / m2, c / m2, -k / m2, -c / m2],
        ]
        super().__init__(
            A, [0, 1 / m1, 0, 0], [k / m2, c / m2, -k / m2, -c / m2], 0.0, position_index=2,
            flexible_output=[0, 0, 1, 0], state_names=("x1", "v1", "x2", "v2"), name="two-mass",
            position_unit="m", input_unit="N", rigid=RigidBody(m1 + m2, b),
        )

    def spec(self) -> dict[str, Any]:
        return {"kind": "two-mass", **self.parameters, "robust_order": self.robust_order}
