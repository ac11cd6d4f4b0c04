"""System identification: fit omega, zeta, J, b (and mP, tau, ...) of a plant to a logged move.

The loop a motion engineer runs on a machine: log one move (torque, encoder angle, tip
accelerometer), fit the model, design on the fitted plant (:func:`identify`, ``wb-ocp identify``).
:func:`synthesize_log` makes such a log from any command on any plant, to rehearse the loop.

**The fit** is a multiple-shooting least-squares problem in CasADi over the logged samples:
one shooting node per sample (the node states are decisions), the logged torque held sample by
sample (zero-order hold; the plant's amplifier lag acts on it if the model has one), each
interval integrated by the plant's own RK4 step (:meth:`wb_ocp.plants.base.Plant.discretize`,
with the free parameters carried as constant states), continuity as equality constraints, the
first node at rest at the first logged angle (plus a fitted encoder offset). The residuals are
the logged angle and tip acceleration minus the model's, each divided by its channel's noise
level (given, or estimated: the fit is repeated with the residual RMS of the previous pass as
the noise until it changes by less than 10 %). The free parameters are fitted as log-scales
``p = p_start * exp(s)``, so every decision is O(1) and every parameter stays positive.

**The solver** is IPOPT with a Gauss-Newton Hessian (``J_r' J_r`` of the weighted residuals,
passed as ``hess_lag``; the constraints' curvature is left out, Bock's constrained
Gauss-Newton). Why IPOPT and not ``sqpmethod``: the KKT system of one node per sample is large
and banded, which IPOPT's sparse MUMPS factorisation handles in milliseconds, and IPOPT's
filter line search is robust from a start 5-30 % off; ``sqpmethod`` needs a QP solver
(qpOASES is dense-oriented) for the same structure.

**Uncertainty**: the covariance of the log-scales is ``sigma^2 (J' J)^-1``, where ``J`` is
the Jacobian of the weighted residuals with respect to the free log-scales and the encoder
offset *through the integrated model* (the reduced, single-shooting Jacobian, by the chain rule
of the step Jacobians at the optimum) and ``sigma^2 = |r|^2 / (n_residuals - n_free)`` the
residual variance. Quantised encoder counts held over several samples are not white noise, so
the Newey-West (time-correlation robust, 20-sample Bartlett window) sandwich covariance is
computed too and each parameter's variance is the larger of the two (measured over 20 seeds of
the issue's log on the linear model: J covered 100 % of the time, 75 % with the white-noise
formula alone; see also the coverage columns of ``benchmarks/results/identify.md``, whose scipy
peer uses the white-noise formula). 95 % intervals are
``p exp(+-1.96 sd(s))`` (in log space, so positive); correlations are the normalised covariance.
A parameter is flagged *not identifiable* when its interval is wider than a factor 1.5 either
way, its correlation with another one exceeds 0.99 in magnitude, or the log does not see it at
all (a null direction of ``J' J``: infinite variance).

Plants: ``wire-bonder-nonlinear`` (the parameters become SX symbols of a
:class:`~wb_ocp.params.MachineParams` built without its float validation, and the plant's own
code -- its Lagrangian, kinematics and mode -- gives the symbolic ODE), ``wire-bonder-linear``
(:func:`linear_wire_bonder_ode`, the ODE of :class:`~wb_ocp.plants.linear.LinearWireBonder`
written with symbolic parameters; a test pins it to the plant's matrices), and ``lti`` (entries
``A[i][j]``, ``B[i]`` of the plant's matrices).
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
import re
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .errors import ProblemError, SolveError
from .parallel import native_solver
from .params import THESIS_MACHINE, MachineParams, symbolic_params
from .plants.base import Plant, RigidBody
from .plants.linear import LinearWireBonder, wire_bonder_matrices
from .plants.lti import LTIPlant
from .plants.slider_crank import NonlinearWireBonder

log = logging.getLogger(__name__)

#: default log columns
COLUMNS = ("t_s", "torque_Nm", "theta_rad", "tip_acc_m_s2")
COLUMN_ROLES = ("time", "torque", "theta", "tip")
#: machine parameters that enter each wire-bonder model (everything else is ignored by it)
LINEAR_FIT = ("omega", "zeta", "J", "b", "tau", "gain", "Kk")
NONLINEAR_FIT = ("omega", "zeta", "J", "b", "tau", "mP", "r1", "r2", "l", "g")
DEFAULT_FIT = ("omega", "zeta", "J", "b")
#: z of the two-sided 95 % interval
Z95 = 1.959963984540054
#: an interval wider than this factor either way, or a |correlation| above the next, is "not identifiable"
WIDE_FACTOR = 1.5
CORRELATION_MAX = 0.99
#: RK4 substeps are chosen so that (fastest mode's omega) * h / substeps stays below this
RK4_OMEGA_H = 0.12
#: the fit keeps every parameter within this log-scale of its start value (a factor 100)
LOG_SCALE_MAX = math.log(100.0)
#: an estimated noise level never goes below this fraction of the channel's range: a noise-free
#: (simulated) channel would get weights so large that IPOPT's dual infeasibility stalls on round-off
#: (measured: noise-free encoder-only log, 3e-8 rad fails, 1e-6 rad converges). It is below a 17-bit
#: quantum / sqrt(12) (1.4e-5 rad) for moves under 1.4 rad; give --noise for finer encoders.
NOISE_FLOOR = 1e-5
#: Newey-West bandwidth (samples) of the time-correlation allowance in the intervals
HAC_LAG = 20
#: IPOPT endings that mean "no further progress from here" rather than divergence
STALLED = ("Error_In_Step_Computation", "Search_Direction_Becomes_Too_Small", "Restoration_Failed",
           "Maximum_Iterations_Exceeded")
#: IPOPT's first barrier parameter: the only inequalities are the far bounds on the log-scales
MU_INIT = 1e-5
#: added to the Gauss-Newton Hessian's parameter block (in log-scale units)
HESSIAN_FLOOR = 1e-3
#: default time logged before (rest) and after the move, s
LOG_BEFORE_S = 1e-3
LOG_AFTER_S = 10e-3


# ---------------------------------------------------------------------------------------
# logs


@dataclass(frozen=True)
class MoveLog:
    """A logged move: samples at ``t_s``; ``torque_Nm[k]`` is held on ``[t_k, t_k+1)``.

    Attributes
    ----------
    t_s : (N,) sample times, increasing, s
    torque_Nm : (N,) commanded torque (N*m; N on a force-driven plant)
    theta_rad : (N,) encoder angle (position units of the plant), or ``None``
    tip_acc_m_s2 : (N,) tip accelerometer, m/s^2, or ``None``
    source : where the log came from
    """

    t_s: np.ndarray
    torque_Nm: np.ndarray
    theta_rad: np.ndarray | None = None
    tip_acc_m_s2: np.ndarray | None = None
    source: str = "<log>"
    names: dict[str, str] = field(default_factory=lambda: dict(zip(COLUMN_ROLES, COLUMNS)), compare=False)

    def __post_init__(self) -> None:
        t = np.asarray(self.t_s, float)
        u = np.asarray(self.torque_Nm, float)
        object.__setattr__(self, "t_s", t)
        object.__setattr__(self, "torque_Nm", u)
        n = self.names
        if t.ndim != 1 or t.size < 10:
            raise ProblemError(f"{self.source}: column {n['time']!r}: expected at least 10 samples, got {t.size}")
        chans = [("torque", u)]
        for role, attr in (("theta", "theta_rad"), ("tip", "tip_acc_m_s2")):
            v = getattr(self, attr)
            if v is not None:
                v = np.asarray(v, float)
                object.__setattr__(self, attr, v)
                chans.append((role, v))
        for role, v in [("time", t)] + chans:
            if v.shape != t.shape:
                raise ProblemError(f"{self.source}: column {n[role]!r}: expected {t.size} values, got {v.size}")
            bad = np.flatnonzero(~np.isfinite(v))
            if bad.size:
                raise ProblemError(f"{self.source}: column {n[role]!r}: NaN or inf in data row {bad[0] + 1}")
        dt = np.diff(t)
        if np.any(dt <= 0):
            k = int(np.flatnonzero(dt <= 0)[0])
            raise ProblemError(f"{self.source}: column {n['time']!r}: time must increase, but row {k + 2} "
                               f"({t[k + 1]:g} s) does not follow row {k + 1} ({t[k]:g} s)")
        if self.theta_rad is None and self.tip_acc_m_s2 is None:
            raise ProblemError(f"{self.source}: the log has neither {n['theta']!r} nor {n['tip']!r}: nothing to fit")
        if np.ptp(u) <= 1e-9 * max(np.max(np.abs(u)), 1e-300):
            raise ProblemError(f"{self.source}: column {n['torque']!r}: the torque is constant: nothing to identify")

    @property
    def rate_hz(self) -> float:
        """Median sample rate, Hz."""
        return float(1.0 / np.median(np.diff(self.t_s)))

    def measured(self) -> dict[str, np.ndarray]:
        """The logged channels: ``{"theta": ..., "tip": ...}``, each only if the log has it."""
        return {c: v for c, v in (("theta", self.theta_rad), ("tip", self.tip_acc_m_s2)) if v is not None}

    def truncated(self, n: int) -> "MoveLog":
        """The first ``n`` samples."""
        def cut(v: np.ndarray | None) -> np.ndarray | None:
            return None if v is None else v[:n]

        return MoveLog(self.t_s[:n], self.torque_Nm[:n], cut(self.theta_rad), cut(self.tip_acc_m_s2),
                       self.source, self.names)


def parse_columns(spec: str | dict[str, str] | None) -> dict[str, str]:
    """Column map ``role -> name`` from ``"t_s=time,theta_rad=enc,ignore=current_A"``.

    Keys are the default column names (or the roles time, torque, theta, tip); ``ignore=NAME``
    (repeatable) lets the log carry other columns. Returns the map with ``"ignore"`` as a
    ``;``-joined list.
    """
    names = dict(zip(COLUMN_ROLES, COLUMNS))
    ignore: list[str] = []
    if spec is None or spec == "":
        return {**names, "ignore": ""}
    items = spec.items() if isinstance(spec, dict) else (
        tuple(part.split("=", 1)) if "=" in part else (part, "") for part in spec.split(","))
    for key, value in items:
        key, value = key.strip(), value.strip()
        if not value:
            raise ProblemError(f"--columns: {key}: give the name used in the log, e.g. {key}=NAME")
        if key == "ignore":
            ignore.append(value)
            continue
        if key in COLUMNS:
            role = COLUMN_ROLES[COLUMNS.index(key)]
        elif key in COLUMN_ROLES:
            role = key
        else:
            raise ProblemError(f"--columns: unknown column {key!r}; valid: {', '.join(COLUMNS)}, ignore")
        names[role] = value
    return {**names, "ignore": ";".join(ignore)}


def read_log(path: str | Path, columns: str | dict[str, str] | None = None) -> MoveLog:
    """Read a CSV log (header row, then numbers). ``columns`` maps the default names to the log's.

    The time and torque columns are required, and at least one of encoder and accelerometer;
    a missing or unknown column, a non-numeric cell, NaN, non-increasing time or a constant
    torque is a :class:`ProblemError` naming the column.
    """
    names = parse_columns(columns)
    ignore = set(filter(None, names.pop("ignore").split(";")))
    from .io import read_text

    p = Path(path)
    text = read_text(p, "log", ProblemError)
    rows = [r for r in csv.reader(line for line in text.splitlines() if line.strip() and not line.startswith("#"))]
    if not rows:
        raise ProblemError(f"{p}: empty log")
    header = [h.strip() for h in rows[0]]
    for role, default in zip(COLUMN_ROLES, COLUMNS):
        if role in ("theta", "tip") and names[role] != default and names[role] not in header:
            raise ProblemError(f"{p}: column {names[role]!r} (from --columns) is not in the log; "
                               f"it has: {', '.join(header)}")
    known = set(names.values()) | ignore
    for h in header:
        if h not in known:
            raise ProblemError(f"{p}: unknown column {h!r}; expected {', '.join(names.values())} "
                               "(map other names with --columns NAME=LOGGED, skip one with --columns ignore=LOGGED)")
    data: dict[str, np.ndarray] = {}
    for role in COLUMN_ROLES:
        name = names[role]
        if name not in header:
            if role in ("theta", "tip"):
                continue
            raise ProblemError(f"{p}: missing column {name!r} ({role}); the log has: {', '.join(header)}")
        j = header.index(name)
        vals = []
        for i, r in enumerate(rows[1:], start=2):
            cell = r[j].strip() if j < len(r) else ""
            try:
                vals.append(float(cell))
            except ValueError:
                raise ProblemError(f"{p}: column {name!r}, line {i}: not a number: {cell!r}") from None
        data[role] = np.array(vals)
    return MoveLog(data["time"], data["torque"], data.get("theta"), data.get("tip"), str(p), names)


def write_log(log_: MoveLog, path: str | Path) -> Path:
    """Write a log as CSV (default column names) atomically."""
    from .io import write_atomic

    cols = [(c, getattr(log_, c)) for c in COLUMNS if getattr(log_, c) is not None]  # the names are the fields
    lines = [",".join(c for c, _ in cols)]
    lines += [",".join(f"{v:.12g}" for v in row) for row in zip(*(v for _, v in cols))]
    return write_atomic(path, "\n".join(lines) + "\n")


def synthesize_log(
    command: Any,
    plant: Plant,
    rate_hz: float,
    *,
    start: float | None = None,
    before_s: float = LOG_BEFORE_S,
    after_s: float = LOG_AFTER_S,
    encoder_bits: int | None = None,
    tip_noise_m_s2: float = 0.0,
    seed: int = 0,
) -> MoveLog:
    """A synthetic log of ``command`` (a Command or a solution) played by a drive at ``rate_hz`` on ``plant``.

    The drive plays the command's average over each sample (zero-order hold); the log starts
    ``before_s`` early at rest, holding the start angle with ``plant``'s own hold torque (as a
    servo at rest would), and continues ``after_s`` after the move (default 10 ms, about two
    decay times of the thesis mode: the ringing identifies omega and zeta) under the command's
    ``hold_after``. The truth is simulated by :func:`wb_ocp.analysis.simulate` (scipy DOP853,
    not the fit's RK4). The encoder is quantised to ``2 pi / 2^encoder_bits`` per count
    (``None``: exact), with a seeded
    sub-count phase of the count edges; the accelerometer gets white Gaussian noise of ``tip_noise_m_s2`` RMS.
    """
    from .analysis.drive import period_means
    from .analysis.simulate import simulate
    from .command import Command
    from .validation import nonnegative, positive

    cmd = command if hasattr(command, "knots_s") else command.command
    rate = positive("rate", rate_hz)
    before, after = nonnegative("before_s", before_s), nonnegative("after_s", after_s)
    if start is None:
        move = getattr(command, "move", None)
        start = move.start if move is not None else 0.0
    h = 1.0 / rate
    n_before = int(round(before * rate))
    n_move = int(math.ceil(cmd.duration_s * rate - 1e-9))
    n_after = int(round(after * rate))
    k = np.arange(n_before + n_move + n_after + 1)
    t = k * h
    # the drive plays each sample's mean (wb_ocp.analysis.drive.period_means), after the start hold
    u = np.concatenate([np.full(n_before, plant.hold_input(start)), period_means(cmd, rate, t.size - n_before)])
    table = Command(np.append(t, t[-1] + h), u, "zoh", hold_after=float(u[-1]), hold_before=float(u[0]))
    traj = simulate(table, plant, after_s=0.0, x0=plant.rest_state(start))
    x = np.array([np.interp(t, traj.t, traj.x[:, i]) for i in range(plant.nx)]).T
    tip = np.interp(t, traj.t, traj.tip)
    theta = x[:, plant.position_index]
    rng = np.random.default_rng(seed)
    if encoder_bits is not None:
        if isinstance(encoder_bits, bool) or not isinstance(encoder_bits, int) or not 4 <= encoder_bits <= 40:
            raise ProblemError(f"--encoder-bits: must be an integer in [4, 40], got {encoder_bits!r}")
        q = 2 * math.pi / 2**encoder_bits
        phase = rng.uniform(0.0, q)  # where the counts fall relative to the start angle (seeded)
        theta = np.round((theta + phase) / q) * q - phase
    noise = nonnegative("tip_noise", tip_noise_m_s2)
    tip = tip + noise * rng.standard_normal(tip.size)
    return MoveLog(t, u, theta, tip, source="synthetic")


# ---------------------------------------------------------------------------------------
# symbolic-parameter models (through the plant's own code)


def linear_wire_bonder_ode(plant: LinearWireBonder, P: dict[str, Any], x: Any, u: Any) -> tuple[Any, Any]:
    """``(xdot, tip)`` of ``plant`` (eq. 4.1/6.22) with machine parameters ``P`` (symbols or floats).

    The plant's own matrices (:func:`~wb_ocp.plants.linear.wire_bonder_matrices`, which
    :class:`LinearWireBonder` turns into floats) with symbolic parameters; ``tests/test_identify.py``
    checks that it equals the plant's ``A``, ``B``, ``tip_row`` at numeric values.
    """
    s = plant.scales
    A, B, tip = wire_bonder_matrices(P["omega"] * s["omega_scale"], P["zeta"] * s["zeta_scale"],
                                     P["J"] * plant.inertia_factor * s["inertia_scale"], P["b"] * s["damping_scale"],
                                     P["gain"] * P["Kk"], P["tau"] if plant.amplifier_lag else None)
    return ca.mtimes(ca.vertcat(*(ca.horzcat(*r) for r in A)), x) + ca.vertcat(*B) * u, ca.dot(ca.vertcat(*tip), x)


_LTI_ENTRY = re.compile(r"^(A)\[(\d+)\]\[(\d+)\]$|^(B)\[(\d+)\]$")


def fit_names(plant: Plant) -> tuple[str, ...]:
    """Names of the parameters that can be fitted on ``plant``."""
    if isinstance(plant, NonlinearWireBonder):
        return NONLINEAR_FIT
    if isinstance(plant, LinearWireBonder):
        return LINEAR_FIT
    if type(plant) is LTIPlant:
        return tuple(f"A[{i}][{j}]" for i, j in zip(*np.nonzero(plant.A))) + tuple(
            f"B[{i}]" for i in np.flatnonzero(plant.B))
    raise ProblemError(f"--plant: cannot identify a {plant.kind!r} plant; valid: wire-bonder-nonlinear, "
                       "wire-bonder-linear, lti")


def start_values(plant: Plant, names: tuple[str, ...]) -> np.ndarray:
    """The start plant's values of the parameters ``names``."""
    out = []
    for n in names:
        m = _LTI_ENTRY.match(n)
        if m and isinstance(plant, LTIPlant):
            out.append(plant.A[int(m[2]), int(m[3])] if m[1] else plant.B[int(m[5])])
        else:
            out.append(getattr(plant.params, n))
    return np.array(out, float)


def parametric_model(plant: Plant, names: tuple[str, ...], p: ca.SX, x: ca.SX, u: ca.SX) -> tuple[ca.SX, ca.SX]:
    """``(xdot, tip)`` of ``plant`` as SX expressions of ``x, u`` and the parameters ``p`` (named ``names``)."""
    if isinstance(plant, NonlinearWireBonder):
        params = symbolic_params(plant.params, {n: p[i] for i, n in enumerate(names)})
        model = NonlinearWireBonder(params, plant.amplifier_lag, **plant.scales)
        return model.ode_expr(x, u), model.tip_expr(x, u)
    if isinstance(plant, LinearWireBonder):
        P = {**plant.params.to_dict(), **{n: p[i] for i, n in enumerate(names)}}
        return linear_wire_bonder_ode(plant, P, x, u)
    A, B = _with_entries(ca.SX(ca.DM(plant.A)), ca.SX(ca.DM(plant.B)), names, [p[i] for i in range(len(names))])
    return ca.mtimes(A, x) + B * u, plant.tip_expr(x, u)


def _with_entries(A: Any, B: Any, names: tuple[str, ...], values: Any) -> tuple[Any, Any]:
    """``A``, ``B`` (numpy or SX, changed in place) with the entries ``names`` (``A[i][j]``, ``B[i]``) set."""
    for n, v in zip(names, values):
        m = _LTI_ENTRY.match(n)
        if m[1]:
            A[int(m[2]), int(m[3])] = v
        else:
            B[int(m[5])] = v
    return A, B


class _ParametersAsStates(Plant):
    """``[x; p]`` with ``pdot = 0``: the fit's free parameters carried as constant states, so the
    plant's own step (:meth:`Plant.discretize`, RK4) integrates the parametric model."""

    def __init__(self, f: ca.Function, nx: int, n_p: int) -> None:
        self._f, self._nx, self._np = f, nx, n_p
        self.state_names = tuple(f"x{i}" for i in range(nx)) + tuple(f"p{i}" for i in range(n_p))

    def ode_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:
        return ca.vertcat(self._f(x[: self._nx], u, x[self._nx:]), ca.SX.zeros(self._np))

    def tip_expr(self, x: ca.SX, u: ca.SX) -> ca.SX:  # pragma: no cover - not used
        raise NotImplementedError

    def rest_state(self, position: float) -> np.ndarray:  # pragma: no cover - not used
        raise NotImplementedError

    def spec(self) -> dict[str, Any]:  # pragma: no cover - not used
        return {"kind": "parameters-as-states"}

    def rigid_body(self) -> RigidBody:  # pragma: no cover - not used
        return RigidBody(1.0, 0.0)


def fitted_plant(plant: Plant, names: tuple[str, ...], values: np.ndarray) -> Plant:
    """``plant`` with the parameters ``names`` set to ``values`` (robust copies dropped)."""
    values = [float(v) for v in values]
    if isinstance(plant, (LinearWireBonder, NonlinearWireBonder)):
        changes = dict(zip(names, values))
        changes.setdefault("mP", plant.params.mP)  # fitting J alone keeps the slider mass
        try:
            params = plant.params.replace(**changes)
        except ProblemError as exc:
            raise SolveError(f"the fitted parameters are not a valid machine: {exc}", "invalid_fit") from None
        return type(plant).from_spec({**plant.spec(), "params": params.to_dict()})
    A, B = _with_entries(plant.A.copy(), plant.B.copy(), names, values)
    return LTIPlant(A, B, plant.tip_row, plant.tip_feedthrough, plant.position_index,
                    flexible_output=plant.flexible_output, state_names=plant.state_names, name=plant.name,
                    position_unit=plant.position_unit, input_unit=plant.input_unit)


# ---------------------------------------------------------------------------------------
# the fit


@dataclass
class Identification:
    """Result of :func:`identify`.

    Attributes
    ----------
    names : fitted parameter names
    start : (P,) start values
    estimate : (P,) estimates
    interval95 : (P, 2) 95 % confidence intervals
    std_log : (P,) standard deviation of ``log(p)`` (relative standard error)
    correlation : (P, P) correlation of the estimates
    identifiable : (P,) False when the interval is wide or a correlation is near +-1
    rms : residual RMS per channel (``theta`` rad, ``tip`` m/s^2)
    noise : noise level per channel used as weights (given or estimated)
    theta_offset_rad : fitted encoder offset at the first sample
    plant : the fitted plant
    fitted : (N, 2) model angle and tip acceleration at the samples (NaN for a missing channel)
    status : ``identified``, or ``not_identifiable`` if any parameter is flagged
    solver_status, iterations, passes, warnings
    fit_time_s : wall time of the whole call (building the NLP included); nlp_time_s : IPOPT's part
    """

    names: tuple[str, ...]
    start: np.ndarray
    estimate: np.ndarray
    interval95: np.ndarray
    std_log: np.ndarray
    correlation: np.ndarray
    identifiable: np.ndarray
    rms: dict[str, float]
    noise: dict[str, float]
    theta_offset_rad: float
    plant: Plant
    log: MoveLog
    fitted: np.ndarray
    status: str
    solver_status: str
    iterations: int
    passes: int
    fit_time_s: float
    warnings: list[str]
    nlp_time_s: float = 0.0

    def to_dict(self) -> dict[str, Any]:
        """JSON-able summary (the CLI's ``--json``)."""
        return {
            "status": self.status,
            "plant": self.plant.kind,
            "amplifier_lag": bool(getattr(self.plant, "amplifier_lag", False)),
            "parameters": {
                n: {"estimate": float(e), "start": float(s), "interval95": [float(a), float(b)],
                    "relative_std": float(sd), "identifiable": bool(ok)}
                for n, e, s, (a, b), sd, ok in zip(self.names, self.estimate, self.start, self.interval95,
                                                   self.std_log, self.identifiable)
            },
            "correlation": self.correlation.tolist(),
            "residual_rms": self.rms,
            "noise": self.noise,
            "theta_offset_rad": self.theta_offset_rad,
            "samples": int(self.log.t_s.size),
            "iterations": self.iterations,
            "passes": self.passes,
            "fit_time_s": self.fit_time_s,
            "nlp_time_s": self.nlp_time_s,
            "warnings": self.warnings,
        }

    def plant_table(self) -> dict[str, Any]:
        """The fitted plant as a ``[plant]`` table (the keys of a problem file)."""
        return plant_table(self.plant)

    def to_toml(self) -> str:
        """``[plant]`` TOML text of the fitted plant, with the fit summary as comments."""
        head = [f"# fitted by wb-ocp identify from {self.log.source} ({self.log.t_s.size} samples, "
                f"status {self.status})"]
        for n, e, (a, b), ok in zip(self.names, self.estimate, self.interval95, self.identifiable):
            head.append(f"# {n} = {e:.6g}  (95 %: {a:.6g} .. {b:.6g}){'' if ok else '  NOT IDENTIFIABLE'}")
        return "\n".join(head) + "\n" + toml_table("plant", self.plant_table())


def plant_table(plant: Plant) -> dict[str, Any]:
    """``[plant]`` table from which :func:`wb_ocp.plants.from_table` rebuilds ``plant``."""
    if isinstance(plant, (LinearWireBonder, NonlinearWireBonder)):
        t: dict[str, Any] = {"kind": plant.kind, "amplifier_lag": plant.amplifier_lag}
        if isinstance(plant, LinearWireBonder):
            t["inertia_factor"] = plant.inertia_factor
        for k, v in plant.params.to_dict().items():
            if v != getattr(THESIS_MACHINE, k) or k in ("omega", "zeta", "J", "b", "tau", "mP"):
                t[k] = v
        t.update({k: v for k, v in plant.scales.items() if v != 1.0})
        return t
    if type(plant) is LTIPlant:  # its spec holds exactly the table's keys, and the robust order
        return {k: v for k, v in plant.spec().items() if k != "robust_order"}
    raise ProblemError(f"plant kind {plant.kind!r}: no [plant] table writer")


def _toml_value(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(float(v)) if isinstance(v, float) else str(v)
    if isinstance(v, str):
        return '"' + v.replace("\\", "\\\\").replace('"', '\\"') + '"'
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ProblemError(f"cannot write {v!r} to TOML")


def toml_table(name: str, table: dict[str, Any]) -> str:
    """A flat TOML table (numbers, booleans, strings, arrays)."""
    return f"[{name}]\n" + "".join(f"{k} = {_toml_value(v)}\n" for k, v in table.items())


def _check_fit(plant: Plant, fit: Any) -> tuple[str, ...]:
    valid = fit_names(plant)
    if isinstance(fit, str):
        fit = [f.strip() for f in fit.split(",") if f.strip()]
    names = tuple(fit)
    if not names:
        raise ProblemError("--fit: give at least one parameter")
    for n in names:
        if n not in valid:
            allp = {f.name for f in dataclasses.fields(MachineParams)}
            why = (f"does not enter the {plant.kind!r} model" if n in allp else "unknown parameter")
            raise ProblemError(f"--fit: {n!r}: {why}; valid: {', '.join(valid)}")
    if len(set(names)) != len(names):
        raise ProblemError(f"--fit: a parameter is listed twice: {', '.join(names)}")
    if "tau" in names and not getattr(plant, "amplifier_lag", True):
        raise ProblemError("--fit: 'tau' needs the amplifier lag in the model (--amplifier-lag)")
    return names


def _parse_noise(noise: Any, channels: list[str]) -> dict[str, float] | None:
    if noise is None or noise == "":
        return None
    from .validation import positive

    if isinstance(noise, str):
        items = {}
        for part in noise.split(","):
            if "=" not in part:
                raise ProblemError(f"--noise: expected theta=VALUE,tip=VALUE, got {part!r}")
            k, v = part.split("=", 1)
            try:
                items[k.strip()] = float(v)
            except ValueError:
                raise ProblemError(f"--noise: {k.strip()}: not a number: {v!r}") from None
        noise = items
    out = {}
    for k, v in noise.items():
        if k not in ("theta", "tip"):
            raise ProblemError(f"--noise: unknown channel {k!r}; valid: theta, tip")
        out[k] = positive(f"--noise {k}", v)
    missing = [c for c in channels if c not in out]
    if missing:
        raise ProblemError(f"--noise: give every logged channel; missing {', '.join(missing)}")
    return out


def _difference_noise(v: np.ndarray) -> float:
    """Robust white-noise level of a sampled smooth signal: MAD of its third differences.

    A third difference of white noise has variance 20 sigma^2; the median ignores switches.
    Only the first pass's weight: later passes use the fit's residual RMS.
    """
    d = np.diff(v, 3)
    mad = float(np.median(np.abs(d - np.median(d)))) / 0.6745
    return max(mad / math.sqrt(20.0), NOISE_FLOOR * max(float(np.ptp(v)), 1e-300))


class _Fit:
    """The multiple-shooting least-squares NLP for one log and one model structure (built once)."""

    def __init__(self, log_: MoveLog, plant: Plant, names: tuple[str, ...], substeps: int | None,
                 theta0: float, max_iter: int, tol: float) -> None:
        self.log, self.plant, self.names = log_, plant, names
        self.p0 = start_values(plant, names)
        if np.any(self.p0 == 0):
            bad = names[int(np.flatnonzero(self.p0 == 0)[0])]
            raise ProblemError(f"--fit: {bad!r} is 0 in the start plant; a log-scale fit needs a nonzero start")
        nx, n_p, N = plant.nx, len(names), log_.t_s.size
        self.nx, self.np_, self.N = nx, n_p, N
        h = np.diff(log_.t_s)
        self.h = h
        modes = [m[0] for m in plant.flexible_modes()]
        w_fast = max(modes + [1.0 / getattr(plant.params, "tau", 1.0) if getattr(plant, "amplifier_lag", False)
                              else 0.0] + [1e-9])
        self.substeps = substeps or max(1, int(math.ceil(w_fast * 1.3 * float(h.max()) / RK4_OMEGA_H)))
        x, u, p = ca.SX.sym("x", nx), ca.SX.sym("u"), ca.SX.sym("p", n_p)
        xdot, tip = parametric_model(plant, names, p, x, u)
        f = ca.Function("f", [x, u, p], [xdot])
        self.tip_f = ca.Function("tip", [x, u, p], [tip])
        aug = _ParametersAsStates(f, nx, n_p)
        F = aug.discretize("zoh", self.substeps)
        xa = ca.SX.sym("xa", nx + n_p)
        ua, ha = ca.SX.sym("u"), ca.SX.sym("h")
        step = F(xa, ua, ua, ha)
        self.step_jac = ca.Function("step_jac", [xa, ua, ha], [step, ca.jacobian(step, xa)]).map(N - 1)
        ta = self.tip_f(xa[:nx], ua, xa[nx:])
        self.tip_jac = ca.Function("tip_jac", [xa, ua], [ta, ca.jacobian(ta, xa)]).map(N)
        self.F = F
        # first node: at rest at the first angle (+ offset d), acting torque = the logged torque
        if log_.theta_rad is not None:
            theta0 = float(log_.theta_rad[0])
        self.theta0 = theta0
        r0 = plant.rest_state(theta0)
        eps = 1e-6
        self.dr0 = (plant.rest_state(theta0 + eps) - plant.rest_state(theta0 - eps)) / (2 * eps)
        if "torque_acting" in plant.state_names:
            i = plant.state_names.index("torque_acting")
            r0[i] = log_.torque_Nm[0]
            self.dr0[i] = 0.0
        self.r0 = r0
        self.fit_offset = log_.theta_rad is not None
        # start trajectory (start parameters) -> state scaling and initial guess
        X = np.zeros((N, nx))
        X[0] = r0
        Ffun = F.map(1)
        for k in range(N - 1):
            X[k + 1] = np.asarray(Ffun(np.concatenate([X[k], self.p0]), log_.torque_Nm[k], log_.torque_Nm[k],
                                       h[k])).ravel()[:nx]
        if not np.all(np.isfinite(X)):
            raise SolveError("the start model diverges on this log", "start_diverged")
        self.X_start = X
        self.D = np.maximum(np.abs(X).max(axis=0), 1e-6 * max(np.abs(X).max(), 1e-12))
        self._build(max_iter, tol)

    def _build(self, max_iter: int, tol: float) -> None:
        nx, n_p, N, log_ = self.nx, self.np_, self.N, self.log
        n_off = 1 if self.fit_offset else 0
        s = ca.MX.sym("s", n_p)
        d = ca.MX.sym("d", n_off)
        Z = ca.MX.sym("Z", nx, N - 1)  # scaled node states 1..N-1
        w_theta = ca.MX.sym("w_theta")
        w_tip = ca.MX.sym("w_tip")
        self.w = ca.vertcat(s, d, ca.vec(Z))
        p = ca.DM(self.p0) * ca.exp(s)
        D = ca.DM(self.D)
        x0 = ca.DM(self.r0) + (ca.DM(self.dr0) * d if n_off else 0)
        X = ca.horzcat(x0, ca.diag(D) @ Z)  # (nx, N)
        U = ca.DM(log_.torque_Nm).T
        Fm = self.F.map(N - 1)
        Xa = ca.vertcat(X[:, : N - 1], ca.repmat(p, 1, N - 1))
        X1 = Fm(Xa, U[:, : N - 1], U[:, : N - 1], ca.DM(self.h).T)[:nx, :]
        g = ca.vec((X1 - X[:, 1:]) / ca.repmat(D, 1, N - 1))
        res = []
        pos = self.plant.position_index
        if log_.theta_rad is not None:
            res.append((X[pos, :].T - ca.DM(log_.theta_rad)) * w_theta)
        if log_.tip_acc_m_s2 is not None:
            tipm = self.tip_f.map(N)(X, U, ca.repmat(p, 1, N))
            res.append((tipm.T - ca.DM(log_.tip_acc_m_s2)) * w_tip)
        r = ca.vertcat(*res)
        weights = ca.vertcat(w_theta, w_tip)
        Jr = ca.jacobian(r, self.w)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", g.shape[0])
        # Levenberg-style floor on the parameter block: a direction the log does not see (a product of two
        # parameters) keeps a well-posed step instead of drifting; 1e-3 is far below the curvature
        # 1/sd(s)^2 > 25 of any parameter known to better than a factor 1.2
        reg = ca.diag(ca.vertcat(ca.DM.ones(n_p) * HESSIAN_FLOOR, ca.DM.zeros(self.w.shape[0] - n_p)))
        H = ca.Function("nlp_hess_l", [self.w, weights, lam_f, lam_g],
                        [ca.triu(lam_f * (ca.mtimes(Jr.T, Jr) + reg) / r.shape[0])],
                        ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        # the mean square (not the sum): gradients stay O(1) whatever the log length and noise weights
        n_r = r.shape[0]
        nlp = {"x": self.w, "p": weights, "f": 0.5 * ca.sumsqr(r) / n_r, "g": g}
        # MX, not expanded: expanding to SX makes the constraint Jacobian 4x cheaper per iteration but
        # costs more to build than a whole fit (measured on the thesis descent: 0.8 s -> 1.8 s)
        opts = {"hess_lag": H, "print_time": False,
                "ipopt": {"print_level": 0, "sb": "yes", "max_iter": max_iter, "tol": tol,
                          "mu_strategy": "adaptive", "linear_solver": "mumps", "mu_init": MU_INIT,
                          # the dual infeasibility of the mean-square objective stalls near 1e-9 on round-off
                          "acceptable_tol": 1e-7, "acceptable_iter": 3}}
        with native_solver():
            self.solver = ca.nlpsol("identify", "ipopt", nlp, opts)
        self.X_fun = ca.Function("X", [self.w], [X])
        self.n_off = n_off
        self.nlp_time_s = 0.0

    def initial_guess(self) -> np.ndarray:
        return np.concatenate([np.zeros(self.np_ + self.n_off), (self.X_start[1:] / self.D).ravel()])

    def solve(self, w0: np.ndarray, noise: dict[str, float]) -> tuple[np.ndarray, str, int]:
        weights = [1.0 / noise.get("theta", 1.0), 1.0 / noise.get("tip", 1.0)]
        lbx = np.full(w0.size, -np.inf)
        ubx = np.full(w0.size, np.inf)
        lbx[: self.np_], ubx[: self.np_] = -LOG_SCALE_MAX, LOG_SCALE_MAX
        t0 = time.perf_counter()
        with native_solver():  # one IPOPT at a time per process; stats() is the last call's
            sol = self.solver(x0=np.clip(w0, lbx, ubx), p=weights, lbg=0, ubg=0, lbx=lbx, ubx=ubx)
            st = self.solver.stats()
        self.nlp_time_s += time.perf_counter() - t0
        return np.asarray(sol["x"]).ravel(), st["return_status"], int(st["iter_count"])

    def channel_residuals(self, w: np.ndarray) -> dict[str, np.ndarray]:
        X = np.asarray(self.X_fun(w))
        out = {}
        if self.log.theta_rad is not None:
            out["theta"] = X[self.plant.position_index] - self.log.theta_rad
        if self.log.tip_acc_m_s2 is not None:
            p = self.p0 * np.exp(w[: self.np_])
            tip = np.asarray(self.tip_f.map(self.N)(X, self.log.torque_Nm[None, :], np.tile(p[:, None], self.N)))
            out["tip"] = tip.ravel() - self.log.tip_acc_m_s2
        return out

    def reduced_jacobian(self, w: np.ndarray, noise: dict[str, float]) -> np.ndarray:
        """Jacobian of the weighted residuals w.r.t. ``[s, d]`` through the integrated model."""
        nx, n_p, N = self.nx, self.np_, self.N
        X = np.asarray(self.X_fun(w))
        p = self.p0 * np.exp(w[:n_p])
        Xa = np.vstack([X, np.tile(p[:, None], N)])
        U = self.log.torque_Nm[None, :]
        _, Phi = self.step_jac(Xa[:, : N - 1], U[:, : N - 1], self.h[None, :])
        Phi = np.asarray(Phi).reshape(nx + n_p, N - 1, nx + n_p).transpose(1, 0, 2)
        n_t = n_p + self.n_off
        S = np.zeros((N, nx + n_p, n_t))
        S[0, nx:, :n_p] = np.diag(p)
        if self.n_off:
            S[0, :nx, n_p] = self.dr0
        for k in range(N - 1):
            S[k + 1] = Phi[k] @ S[k]
        rows = []
        if self.log.theta_rad is not None:
            rows.append(S[:, self.plant.position_index, :] / noise["theta"])
        if self.log.tip_acc_m_s2 is not None:
            _, G = self.tip_jac(Xa, U)
            G = np.asarray(G).reshape(1, N, nx + n_p)[0]
            rows.append(np.einsum("kj,kjt->kt", G, S) / noise["tip"])
        return np.vstack(rows)


def _covariance(J: np.ndarray, s2: float) -> np.ndarray:
    """``s2 (J' J)^-1``; a direction the residuals do not see gives infinite variance (not 0) to
    every parameter with a share in it, the others keep their (pseudo-inverse) variance."""
    n = J.shape[1]
    c = np.linalg.norm(J, axis=0)
    c = np.where(c > 1e-12 * max(float(c.max()), 1e-300), c, 0.0)
    seen = c > 0
    cov = np.zeros((n, n))
    idx = np.flatnonzero(seen)
    if idx.size:
        Jn = J[:, idx] / c[idx]
        lam, V = np.linalg.eigh(Jn.T @ Jn)
        ok = lam > 1e-12 * lam.max()
        C = (V[:, ok] / lam[ok]) @ V[:, ok].T
        cov[np.ix_(idx, idx)] = s2 * C / np.outer(c[idx], c[idx])
        blind = np.zeros(n, bool)
        blind[idx] = np.any(np.abs(V[:, ~ok]) > 1e-3, axis=1) if (~ok).any() else False
        seen &= ~blind
    cov[~seen, :] = cov[:, ~seen] = 0.0
    cov[~seen, ~seen] = np.inf
    return cov


def _sandwich(J: np.ndarray, r: np.ndarray, A_inv: np.ndarray, sizes: list[int], lag: int) -> np.ndarray:
    """Newey-West covariance ``A^-1 S A^-1``: ``S`` sums the score products ``g_k g_l'`` (``g_k = J_k r_k``)
    of each channel up to ``lag`` samples apart, Bartlett-weighted; it allows for residuals that are
    correlated in time (an encoder count held over several samples)."""
    n = J.shape[1]
    ok = np.isfinite(np.diag(A_inv))
    Ai = np.where(np.isfinite(A_inv), A_inv, 0.0)
    S = np.zeros((n, n))
    start = 0
    for m in sizes:
        g = J[start:start + m] * r[start:start + m, None]
        start += m
        S += g.T @ g
        for ell in range(1, min(lag, m - 1) + 1):
            G = g[ell:].T @ g[:-ell]
            S += (1.0 - ell / (lag + 1.0)) * (G + G.T)
    cov = Ai @ S @ Ai
    cov[~ok, :] = cov[:, ~ok] = 0.0
    cov[~ok, ~ok] = np.inf
    return cov


def identify(
    log_: MoveLog | str | Path,
    plant: Plant | None = None,
    fit: Any = DEFAULT_FIT,
    *,
    noise: Any = None,
    columns: Any = None,
    theta0: float = 0.0,
    substeps: int | None = None,
    max_iter: int = 100,
    tol: float = 1e-8,
    max_passes: int = 4,
) -> Identification:
    """Fit the parameters ``fit`` of ``plant`` to a logged move.

    Parameters
    ----------
    log_ : a :class:`MoveLog` or the path of a CSV log (``columns`` maps its column names)
    plant : model structure and start values (default: the thesis machine,
        :class:`~wb_ocp.NonlinearWireBonder` without the lag); robust copies are dropped
    fit : names of the free parameters (``"omega,zeta,J,b"`` or a list); see :func:`fit_names`.
        They are :class:`~wb_ocp.params.MachineParams` fields (``J`` is the motor + cam inertia; the
        linear model's ``inertia_factor`` and any scales of ``plant`` stay and multiply them)
    noise : ``{"theta": rad, "tip": m/s^2}`` (or ``"theta=..,tip=.."``) RMS noise per channel;
        ``None`` estimates it (repeated fits weighted by the previous residual RMS)
    theta0 : start angle for a log without an encoder, rad
    substeps : RK4 substeps per sample (default from the fastest mode)

    Returns
    -------
    Identification
    """
    t_start = time.perf_counter()
    if not isinstance(log_, MoveLog):
        log_ = read_log(log_, columns)
    if plant is None:
        plant = NonlinearWireBonder()
    if getattr(plant, "robust_order", 0):
        from .plants import from_spec

        plant = from_spec({**plant.spec(), "robust_order": 0})
    names = _check_fit(plant, fit)
    given = _parse_noise(noise, list(log_.measured()))
    from .validation import integer

    if substeps is not None:
        substeps = integer("substeps", substeps, 1, 64)
    fitter = _Fit(log_, plant, names, substeps, theta0, max_iter, tol)
    w = fitter.initial_guess()
    if given is not None:
        sigma = dict(given)
    else:
        sigma = {}
        if log_.theta_rad is not None:
            sigma["theta"] = _difference_noise(log_.theta_rad)
            if log_.t_s.size and np.ptp(log_.theta_rad) > 0:  # encoder quantum: at least q/sqrt(12)
                steps = np.abs(np.diff(log_.theta_rad))
                steps = steps[steps > 0]
                if steps.size:
                    sigma["theta"] = max(sigma["theta"], float(steps.min()) / math.sqrt(12))
        if log_.tip_acc_m_s2 is not None:
            sigma["tip"] = _difference_noise(log_.tip_acc_m_s2)
    floor = {c: NOISE_FLOOR * max(float(np.ptp(v)), 1e-300) for c, v in log_.measured().items()}
    passes, iterations, status = 0, 0, "unknown"
    while True:
        passes += 1
        w_prev = w
        w, status, it = fitter.solve(w, sigma)
        iterations += it
        stalled = passes > 1 and status in STALLED
        if stalled:
            # a re-weighting pass started at the previous optimum and stalled on round-off (a noise-free
            # channel at its noise floor): that optimum stands, the new weights only enter the intervals
            w, status = w_prev, "Solve_Succeeded"
        elif status not in ("Solve_Succeeded", "Solved_To_Acceptable_Level"):
            raise SolveError(f"identification did not converge ({status}) after {iterations} iterations; "
                             "try a start closer to the machine (--plant-file) or fewer --fit parameters", status)
        res = fitter.channel_residuals(w)
        rms = {c: float(np.sqrt(np.mean(v**2))) for c, v in res.items()}
        if stalled or given is not None or passes >= max_passes:
            break
        new = {c: max(rms[c], floor[c]) for c in rms}
        change = max(abs(math.log(new[c] / sigma[c])) for c in new)
        sigma = new
        if change < math.log(1.1):
            break
    n_p = len(names)
    Jred = fitter.reduced_jacobian(w, sigma)
    r_w = np.concatenate([res[c] / sigma[c] for c in res])
    dof = max(r_w.size - Jred.shape[1], 1)
    s2 = float(r_w @ r_w) / dof
    cov = _covariance(Jred, s2)
    sizes = [res[c].size for c in res]
    cov_hac = _sandwich(Jred, r_w, cov / s2, sizes, HAC_LAG)
    # the larger of the two per parameter: quantisation and model error are not white
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.sqrt(np.maximum(np.diag(cov_hac), np.diag(cov)) / np.where(np.diag(cov) > 0, np.diag(cov), 1.0))
        scale = np.where(np.isfinite(scale), scale, 1.0)
        cov = cov * np.outer(scale, scale)
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))[:n_p]
    with np.errstate(invalid="ignore", divide="ignore"):
        corr = cov[:n_p, :n_p] / np.outer(sd, sd)
    blind = ~np.isfinite(sd)
    corr[blind, :] = corr[:, blind] = np.nan  # a parameter the log does not see has no correlation
    np.fill_diagonal(corr, 1.0)
    est = fitter.p0 * np.exp(w[:n_p])
    interval = np.sort(np.column_stack([est * np.exp(-Z95 * sd), est * np.exp(Z95 * sd)]), axis=1)  # sign kept
    identifiable = np.ones(n_p, bool)
    warnings = []
    for i, n in enumerate(names):
        wide = not Z95 * sd[i] <= math.log(WIDE_FACTOR)
        if abs(w[i]) > LOG_SCALE_MAX - 1e-6:
            warnings.append(f"{n} ran to the fit's bound (a factor 100 from its start value)")
            wide = True
        others = [j for j in range(n_p) if j != i and np.isfinite(corr[i, j]) and abs(corr[i, j]) > CORRELATION_MAX]
        if wide or others:
            identifiable[i] = False
            why = [f"95 % interval {interval[i, 0]:.4g} .. {interval[i, 1]:.4g}"] if wide else []
            why += [f"correlation {corr[i, j]:+.3f} with {names[j]}" for j in others]
            warnings.append(f"{n} is not identifiable from this log ({'; '.join(why)})")
    for msg in warnings:
        log.info(msg)
    fitted = np.full((fitter.N, 2), np.nan)
    for j, c in enumerate(("theta", "tip")):
        if c in res:
            fitted[:, j] = log_.measured()[c] + res[c]
    return Identification(
        names=names, start=fitter.p0, estimate=est, interval95=interval, std_log=sd, correlation=corr,
        identifiable=identifiable, rms=rms, noise=sigma,
        theta_offset_rad=float(w[n_p]) if fitter.n_off else 0.0,
        plant=fitted_plant(plant, names, est), log=log_, fitted=fitted,
        status="identified" if identifiable.all() else "not_identifiable", solver_status=status, iterations=iterations,
        passes=passes, fit_time_s=time.perf_counter() - t_start, warnings=warnings, nlp_time_s=fitter.nlp_time_s,
    )
