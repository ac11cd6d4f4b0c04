"""Switching-time refinement on non-LTI plants without IPOPT: Newton on the KKT conditions of the arcs.

The refinement NLP of stage 2 (:meth:`BangBang._solve_arcs`) on a non-LTI plant is: arc durations
``d_j`` (signs fixed), ``nodes_per_segment`` shooting nodes per arc with ``substeps`` RK4 steps
each, continuity, the end state, ``min sum(d)``. Its node states are determined by the durations
(the RK4 chain from the start state), so the same optimum solves

    min sum(d)  s.t.  r(d) = (x_N(d) - x_end) / x_scale = 0,

with ``x_N(d)`` the *same* ``K * nodes_per_segment * substeps`` RK4 steps (step ``d_j / (m * S)``
on arc j): single shooting through the transcription's own discretisation. Newton runs on its
KKT conditions ``[1 + J^T nu, r] = 0`` (``J = dr/dz``, ``z = d / T_ref``): exact ``J`` by the chain
rule over the steps' Jacobians (one mapped SX Function per arc), the Hessian of ``nu^T r`` by
differences of exact Jacobians (along the ``K - nx`` null-space directions of ``J``, the only part a step
uses, or along the ``K`` durations where that is cheaper: :data:`NULL_SPACE_HESSIAN`; then symmetric rank-one
updates after every step,
a fresh one where a step fails: it only steers Newton, the converged point is checked on the exact KKT
residual); steps are halved until the KKT residual or an l1 merit decreases (:data:`MERIT_FACTOR`). With
``K == nx`` the system ``r(d) = 0`` is square.

Why: on the nonlinear descent (48 RK4 steps per arc) one IPOPT iteration of the mapped MX graph
costs 25-40 ms, almost all of it Hessian and Jacobian evaluation of the mapped RK4 graph (issue 11);
one chain with its Jacobian is a few ms (one call per arc of a Function that accumulates the arc's
sensitivities with its states, chained in numpy; the RK4 step is compiled to C by default and kept on disk, once per
parameter family, so every machine and scenario of a structure shares one file: :func:`family_step`, about 3x
faster than CasADi's virtual machine), and the stage needs no solver build.

The continuity multipliers follow from ``nu`` (``mu_k = -(dx_N/dx_{k+1})^T nu``, IPOPT's convention),
so the switching-function check (:func:`~.switching.nonlinear_switching_on_intervals`) runs on the
result as on IPOPT's. Bounds are not handled: an arc that shrinks to zero (or, short, is stepped below zero:
:data:`SLIVER_ARC`) or a node outside the position range is a :class:`~wb_ocp.errors.SolveError` (the caller merges
arcs, or falls back to IPOPT).
"""

from __future__ import annotations

import time
from collections import OrderedDict
from typing import Any

import casadi as ca
import numpy as np

from ...errors import SolveError
from ...numeric import Buffered, suffix_products
from ...ocp.cache import CACHE, compiled_function, structure_key
from ...ocp.transcription import NLPResult
from ...plants.base import Plant
from .switching import rk4_substep

#: Tolerances of the converged point (the IPOPT stage's own tolerance is 1e-10).
END_TOL = 1e-12
KKT_TOL = 1e-10
MAX_ITER = 30
#: Relative step of the Hessian's differences of exact Jacobians.
FD_STEP = 1e-7
#: An arc shorter than this fraction of the move after a Newton step, and shrinking, is dropped there (a
#: ``zero_arc`` error: the caller merges its neighbours and refines again) instead of being followed to
#: zero. On the bond cycle's rise to reset (robust order 2, lag) two of 11 arcs went 1e-3 -> 4e-6 -> 1e-4 ->
#: 4e-9 of the move in 29 chains (0.6 s) before the merge; the 9 arcs then took 3 chains. The shortest
#: arc of an optimum on the thesis moves is ~1e-3 of the move; 1e-5 of a 8 ms move is 80 ns.
VANISHING_ARC = 1e-5
#: An arc shorter than this fraction of the move that a full KKT step takes to zero or below is dropped at once (a
#: ``zero_arc`` error, as :data:`VANISHING_ARC`'s), on a refinement without a warm start's Hessian: the step's
#: quadratic model puts the bound ``d_j >= 0`` in its active set, as an active-set SQP would, where the line search
#: instead halved the step and followed the arc down over many chains (the switching-function check puts back an arc
#: the optimum needs). Measured with ``bench_arc_newton.py --random 40 --nodes 6`` against not dropping: arc evaluations
#: on the 20 thesis designs cold 2278 -> 2055, warm 1350 -> 1344, with 6 nodes per arc cold 4158 -> 3847, warm
#: 1882 -> 1678, the 40 random moves unchanged (2794), the same move times (to 5e-16) and the same runs in the grid
#: stage; the robust bond cycle (``problems/bond_cycle.toml``) 591 -> 450 (its rise to reset: 11 arcs, two of them
#: ~1e-3 of the move, dropped after 2 chains instead of 12). With 0.03 a thesis design ended in the grid stage;
#: 0.003 gave about the same counts. A warm start's arcs are a nearby optimum's: its short arcs stay (one was
#: stepped through zero on its first step from the move 0.5 deg away, and IPOPT took 1.6 s to refine the 13 arcs).
SLIVER_ARC = 1e-2
#: With more arcs than end conditions a damped step is also accepted where it decreases the l1 merit
#: ``sum(z) + mu |r|_1`` enough (Armijo, :data:`ARMIJO`; ``mu = MERIT_FACTOR max |nu|``, an exact penalty, and
#: only along a descent direction of it), not only where the KKT residual decreases: the KKT residual rejects
#: good steps far from the optimum. Measured on the five nonlinear thesis moves at r = 1, 2, without and with the
#: lag (20 designs), arc evaluations cold from the linear seed 3940 -> 3154, warm from the move 0.5 deg longer
#: 2629 -> 1727 (the lagged robust descent 676 -> 156), the same optima to 5e-14; 0 turns it off.
MERIT_FACTOR = 2.0
ARMIJO = 1e-4
#: Arc evaluations an :class:`ArcChain` remembers (:meth:`ArcChain._arc`; the base point's arcs must outlive
#: a difference Hessian's ``K (K + 1) / 2`` new ones: 1024 covers ``K <= 40``).
ARC_MEMO = 1024
#: The first (and a fresh) difference Hessian along the null space of ``J`` where that takes fewer arc
#: evaluations than along every duration. The KKT step's durations depend on the Hessian ``H`` only through
#: ``H Z`` (``Z`` an orthonormal null-space basis of ``J``, ``Y`` of its row space: with ``dz = Y a + Z b``,
#: ``J Y a = -r`` and ``Z^T H Z b = -Z^T (g + H Y a)``), so ``m = K - rank J`` differences along ``Z``'s columns
#: (``m K`` arc evaluations: every arc changes) give the same step as ``K`` along the durations (``K (K + 1) / 2``
#: with the memo); ``Y^T H Y`` is set to 0 (the rank-one updates start from it: 0 took fewer evaluations than
#: ``I`` or ``10 I``). Measured on the 20 nonlinear thesis designs (five moves, r = 1, 2, with and without the lag)
#: against along every duration: arc evaluations cold 3072 -> 2278, warm from the move 0.5 deg further
#: 1783 -> 1350, 40 seeded random moves cold 3072 -> 2794, the same optima to 8e-14; with 6 nodes per arc warm
#: 2140 -> 1882 but cold 3826 -> 4158, where the descent to first bond at r = 1 now drops a needed arc and ends in
#: the grid stage (0.60 s instead of 0.11 s, the same move: ``bench_arc_newton.py --random 40 --nodes 6``; no
#: longer since :data:`SKIP_INDEFINITE`).
#: False: along every duration.
NULL_SPACE_HESSIAN = True
#: A full step shorter than this fraction of every arc is taken as the last one: its point is evaluated by
#: :meth:`ArcChain.run` (every step's data, which the result needs anyway: node states, costates, switching
#: function) instead of :meth:`ArcChain.end`, so a converged refinement's final chain is not run twice. Where the
#: point does not converge Newton goes on (the run cost ~1 ms more than an end chain in CasADi's virtual machine,
#: 0.5 ms compiled). On the 20 nonlinear thesis designs the last step's relative length was ~1e-9 (the one before
#: 1e-8 to 1e-6).
FINAL_STEP = 1e-8
#: A rank-one update that makes the Hessian indefinite on the null space of the new ``J``, where the Hessian before
#: it was positive definite, is skipped (the old one kept): an indefinite reduced Hessian makes the KKT step a
#: saddle step, which the line search then halves over many chains. Measured with ``bench_arc_newton.py --random 40
#: --nodes 6`` against updating always: arc evaluations with 6 nodes per arc cold 3303 -> 2933 (the descent to first
#: bond at r = 1 no longer ends in the grid stage: 0.65 -> 0.14 s, the same move), warm 1395 -> 1227, the 40 random
#: moves 2333 -> 2285, the 20 thesis designs warm 1090 -> 1090 but cold 1706 -> 1960 (the lagged rise to reset at
#: r = 2, which ends in the grid stage either way, 411 -> 665), the robust bond cycle 392 -> 392, every move time
#: equal to 5e-14. Skipping every update that is indefinite there, also where the Hessian before it was, did worse
#: (thesis warm 1114, 6 nodes cold 2993).
SKIP_INDEFINITE = True


def _family(plant: Plant) -> tuple[str, Plant, tuple]:
    """``(structure key, runs, extra)``: the plant whose Functions the arc chain builds, ``plant``'s parameter family
    (:meth:`~wb_ocp.plants.base.Plant.parameter_family`; ``extra``: the plant's values, those Functions' last input),
    so one built and compiled Function serves every machine, scale and scenario of that structure; a plant without a
    family builds its own (``extra`` empty)."""
    fam = plant.parameter_family()
    spec, runs, extra = (plant.spec(), plant, ()) if fam is None else (fam[0], fam[1], (fam[2],))
    return structure_key(spec, "arc-chain"), runs, extra


def family_step(plant: Plant) -> tuple[ca.Function, tuple]:
    """``(step, extra)``: the RK4 step ``(x, u, h, *extra) -> (x1, A, b, B)`` (:func:`~.switching.rk4_substep`) of
    ``plant``'s family (:func:`_family`), compiled to C and kept on disk by default
    (:func:`~wb_ocp.ocp.cache.compiled_function` ``eager``: ~0.3 s once per structure on a machine;
    ``WB_OCP_COMPILE=0``, ``WB_OCP_CACHE_DIR=off`` or no C compiler: CasADi's virtual machine)."""
    key, runs, extra = _family(plant)
    step = CACHE.get(("arc-step", key), lambda: compiled_function(rk4_substep(runs, key), key, "-O2", eager=True))
    return step, extra


def _arc_function(plant: Plant, steps: int) -> ca.Function:
    """``(x0, u, h, *extra) -> (X, A, b, B)`` of ``steps`` RK4 steps of length ``h`` (``Function.mapaccum`` of
    :func:`family_step`), every output dense (for :class:`~wb_ocp.numeric.Buffered`: ``A`` holds the steps'
    ``dx1/dx`` side by side)."""
    key, _, extra = _family(plant)

    def build() -> ca.Function:
        F = family_step(plant)[0].mapaccum("arc", steps)
        ins = [ca.MX.sym("x0", plant.nx), ca.MX.sym("u"), ca.MX.sym("h")] + [ca.MX.sym("p", e.size) for e in extra]
        return ca.Function("arc_steps", ins, [ca.densify(v) for v in F(*ins)])

    return CACHE.get(("arc_chain", key, steps), build)


def _arc_sensitivity(plant: Plant, steps: int) -> ca.Function:
    """``(x0, Phi0, w0, u, h, *extra) -> (X, Phi, w)`` over ``steps`` RK4 steps, accumulating the arc's transition
    ``Phi = dx/dx0`` and ``w = dx/dd`` (``h = d / steps``) with the states: an arc's end state and
    derivatives in one call, no per-step work in Python (the family's, as :func:`family_step`)."""
    key, runs, extra = _family(plant)

    def build() -> ca.Function:
        nx = plant.nx
        x, Phi, w = ca.SX.sym("x", nx), ca.SX.sym("Phi", nx, nx), ca.SX.sym("w", nx)
        u, h = ca.SX.sym("u"), ca.SX.sym("h")
        p = [ca.SX.sym("p", e.size) for e in extra]
        x1, A, b, _ = rk4_substep(runs, key)(x, u, h, *p)
        outs = [x1, ca.mtimes(A, Phi), ca.mtimes(A, w) + b / steps]
        sens = ca.Function("rk4_sensitivity", [x, Phi, w, u, h, *p], ca.cse(outs))  # jointly: 30 % fewer than each
        skey = structure_key(key, steps, "arc-sensitivity")
        return compiled_function(sens, skey, "-O2", eager=True).mapaccum("arc_sensitivity", steps, 3)

    return CACHE.get(("arc_sensitivity", key, steps), build)


def _arc_end(plant: Plant, steps: int) -> ca.Function:
    """``(x0, u, h, *extra) -> (x, Phi, w, peak)`` at the end of one arc of ``steps`` RK4 steps of length
    ``h = d / steps`` under ``u``: its end state, transition ``dx/dx0``, ``w = dx/dd`` and the largest ``|x|`` per
    state over its steps. One call per arc; the chain rule over the arcs is in numpy (:meth:`ArcChain.end`), so a
    new number of arcs builds nothing (an MX graph of the K arc calls was ~40 ms to build per arc count)."""
    key, _, extra = _family(plant)

    def build() -> ca.Function:
        nx = plant.nx
        G = _arc_sensitivity(plant, steps)
        x0, u, h = ca.MX.sym("x0", nx), ca.MX.sym("u"), ca.MX.sym("h")
        p = [ca.MX.sym("p", e.size) for e in extra]
        X, Phi, w = G(x0, ca.DM.eye(nx), ca.DM.zeros(nx), u, h, *p)
        return ca.Function("arc_end", [x0, u, h, *p], [X[:, -1], Phi[:, -nx:], w[:, -1], _row_max(X)])

    return CACHE.get(("arc_end", key, steps), build)


def _null_space(J: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Orthonormal bases ``(Y, Z)`` of the row space and the null space of ``J`` (``nx x K``), by its SVD."""
    _, sv, Vt = np.linalg.svd(J)
    rank = int(np.count_nonzero(sv > 1e-12 * sv[0]))
    return Vt[:rank].T, Vt[rank:].T


def _reduced_positive(H: np.ndarray, J: np.ndarray, Z: np.ndarray | None = None) -> bool:
    """Whether ``H`` is positive definite on the null space of ``J`` (the reduced Hessian ``Z^T H Z``; ``Z``: that
    null space's basis, :func:`_null_space`, if already known)."""
    Z = _null_space(J)[1] if Z is None else Z
    return Z.shape[1] == 0 or float(np.linalg.eigvalsh(Z.T @ H @ Z).min()) > 0.0


def difference_hessian(jacobian: Any, z: np.ndarray, nu: np.ndarray, J: np.ndarray,
                       null_space: bool | None = None) -> np.ndarray:
    """The Hessian of ``nu^T r`` at ``z`` by differences of the exact Jacobians ``jacobian(z') = dr/dz``
    (``J = jacobian(z)``), symmetrised: along the null space of ``J`` where that takes fewer arc evaluations
    (``null_space``, default :data:`NULL_SPACE_HESSIAN`: the same KKT steps, ``Y^T H Y = 0``), else along every
    duration."""
    K = z.size
    g0 = J.T @ nu
    Y, Z = _null_space(J)
    rank, m = Y.shape[1], Z.shape[1]
    if (NULL_SPACE_HESSIAN if null_space is None else null_space) and m * K < K * (K + 1) // 2:
        HZ = np.column_stack([(jacobian(z + FD_STEP * Z[:, i]).T @ nu - g0) / FD_STEP for i in range(m)])
        ZZ, YZ = Z.T @ HZ, Y.T @ HZ
        Q = np.hstack([Y, Z])
        return Q @ np.block([[np.zeros((rank, rank)), YZ], [YZ.T, 0.5 * (ZZ + ZZ.T)]]) @ Q.T
    H = np.column_stack([(jacobian(z + FD_STEP * e).T @ nu - g0) / FD_STEP for e in np.eye(K)])
    return 0.5 * (H + H.T)


def _row_max(X: ca.MX) -> ca.MX:
    """Largest magnitude in each row of ``X``."""
    return ca.vertcat(*[ca.mmax(ca.fabs(X[i, :])) for i in range(X.shape[0])])


class ArcChain:
    """The RK4 chain of a bang-bang arc sequence and its derivatives (one scenario, zero-order hold)."""

    def __init__(self, plant: Plant, signs: list[int], limit: float, nodes_per_segment: int, substeps: int):
        self.plant, self.nx = plant, plant.nx
        self.u = np.asarray(signs, float) * limit
        self.m, self.S = nodes_per_segment, substeps
        self.n = nodes_per_segment * substeps
        self.F = Buffered(_arc_function(plant, self.n))
        self.arc = Buffered(_arc_end(plant, self.n))
        step, self.extra = family_step(plant)  # extra: the family's values, the Functions' last input
        self._B_end = Buffered(step)
        self._memo: OrderedDict[tuple[int, bytes, float], tuple] = OrderedDict()

    def _arc(self, j: int, x: np.ndarray, d: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Arc ``j`` of duration ``d`` from ``x``: ``(x_end, Phi (nx, nx), w, peak)``, remembered (least recently
        used out, :data:`ARC_MEMO` of them) under its inputs: the Hessian's differences perturb one duration
        ``d_j`` at a time, so the arcs before ``j`` are the base point's (``K (K - 1) / 2`` of its ``K^2`` arc
        evaluations; 78 of 169 on the 13 arcs of the robust bond cycle's descent). Read-only results."""
        key = (j, x.tobytes(), d)
        rec = self._memo.get(key)
        if rec is not None:
            self._memo.move_to_end(key)
            return rec
        x1, Phi, w, pk = self.arc(x, self.u[j], d / self.n, *self.extra)
        rec = (x1, Phi.reshape(self.nx, self.nx, order="F"), w, pk)
        self._memo[key] = rec
        if len(self._memo) > ARC_MEMO:
            self._memo.popitem(last=False)
        return rec

    def end(self, d: np.ndarray, x0: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The end state, ``dx_N/dd (nx, K)`` and the largest ``|x|`` per state over every step (one call per
        arc, then the chain rule ``dx_N/dd_j = Phi_K ... Phi_{j+1} w_j`` backwards). An arc whose start state and
        duration are those of an arc evaluated before, bit for bit, is not evaluated again (:meth:`_arc`)."""
        nx, K = self.nx, len(d)
        x = np.asarray(x0, float)
        peak = np.abs(x)
        phis, ws = [], []
        for j in range(K):
            x, Phi, w, pk = self._arc(j, x, float(d[j]))
            phis.append(Phi)
            ws.append(w)
            peak = np.maximum(peak, pk)
        J = np.empty((nx, K))
        P = np.eye(nx)
        for j in range(K - 1, -1, -1):
            J[:, j] = P @ ws[j]
            P = P @ phis[j]
        return x, J, peak

    def run(self, d: np.ndarray, x0: np.ndarray) -> dict[str, Any]:
        """States after every step ``X (K*n + 1, nx)``, the end state, ``dx_N/dd (nx, K)`` and the step data
        (``P``: ``dx_N/dx_{i+1}`` after every step, ``A0`` the first step's ``dx_1/dx_0``, ``B`` = ``df/du`` at every
        step's start and at the end)."""
        n, nx = self.n, self.nx
        x = np.asarray(x0, float)
        X, A, b, B = [x[None]], [], [], []
        for j, dj in enumerate(d):  # the buffers are column-major: a column per step
            Xj, Aj, bj, Bj = self.F(x, self.u[j], dj / n, *self.extra)
            Xj = Xj.reshape(n, nx)
            X.append(Xj)
            A.append(Aj.reshape(n, nx, nx).transpose(0, 2, 1))
            b.append(bj.reshape(n, nx) / n)  # d x_{i+1} / d d_j
            B.append(Bj.reshape(n, nx))
            x = Xj[-1]
        A_all = np.concatenate(A)
        b_all = np.concatenate(b)
        P = suffix_products(A_all)  # P_i = d x_N / d x_{i+1}
        dxd = np.einsum("kij,kj->ki", P, b_all).reshape(len(d), n, nx).sum(axis=1).T
        B_end = self._B_end(x, self.u[-1], 0.0, *self.extra)[3]
        return {"X": np.concatenate(X), "x_end": x, "dx_dd": dxd, "P": P, "A0": A_all[0],
                "B": np.concatenate(B + [B_end[None]])}


def solve_arcs_newton(plant: Plant, signs: list[int], d0: np.ndarray, x0: np.ndarray, x_end: np.ndarray,
                      limit: float, nodes_per_segment: int, substeps: int, x_scale: np.ndarray | None = None,
                      position_range: tuple[float, float] | None = None,
                      hessian0: np.ndarray | None = None) -> tuple[NLPResult, tuple, np.ndarray | None]:
    """The stage-2 optimum of the arcs ``signs`` from durations ``d0`` by Newton (module docstring).

    Returns the :class:`NLPResult` (durations ``p``, node states, continuity multipliers, physical
    units), the switching function ``(t, sigma)`` at every RK4 step boundary (as
    :func:`~.switching.nonlinear_switching_on_intervals`) and, when arcs outnumber the end conditions, the
    Hessian of the Lagrangian ``sum(d) + nu^T (x_N - x_end)`` in the durations (``K x K``, physical units:
    ``nu`` the multiplier with ``1 + J^T nu = 0`` for ``J = dx_N/dd``, independent of the state and time
    scaling; the rank-one-updated one at convergence, from differences along the null space of ``J``: its
    action on the directions the steps use), else None. ``hessian0``: such a Hessian of the same
    arcs from a warm start's solve; the first KKT steps use it instead of the chains of differences (a step
    that fails still gets a fresh difference Hessian), unless it is not positive definite on the null space of
    the first ``J`` (no Hessian at a nearby minimum: it would steer Newton away from one). The linear model's
    closed-form Hessian as ``hessian0`` of a cold refinement was tried and dropped: 3 of 10 nonlinear thesis
    moves at r = 1, 2 faster by 15-25 %, the robust descent r = 1 1.8x slower (its first steps failed). Raises
    :class:`SolveError` when Newton does not converge, an arc shrinks to zero (``return_status = "zero_arc"``)
    or a node leaves the position range.
    """
    wall = time.perf_counter()
    K, nx = len(signs), plant.nx
    if K < nx:
        raise SolveError(f"arc Newton: {K} arcs cannot meet {nx} end conditions", "too_few_arcs")
    chain = ArcChain(plant, signs, limit, nodes_per_segment, substeps)
    d0 = np.asarray(d0, float)
    t_ref = float(d0.sum())
    x0, x_end = np.asarray(x0, float), np.asarray(x_end, float)
    first = chain.end(d0, x0)
    if x_scale is None:  # as the NLP's: the largest magnitude over the guess and the boundaries
        x_scale = np.maximum(first[2], np.maximum(np.abs(x0), np.abs(x_end)))
        x_scale = np.maximum(x_scale, 1e-6 * max(x_scale.max(), 1e-12))
    xs = np.asarray(x_scale, float)

    def resid(z: np.ndarray, out: tuple | None = None) -> tuple[np.ndarray, np.ndarray, None]:
        xe, dxd, _ = chain.end(z * t_ref, x0) if out is None else out
        return (xe - x_end) / xs, dxd * t_ref / xs[:, None], None

    def kkt(z: np.ndarray, nu: np.ndarray, J: np.ndarray, r: np.ndarray) -> np.ndarray:
        return np.concatenate([1.0 + J.T @ nu, r]) if K > nx else r

    z = d0 / t_ref
    r, J, out = resid(z, first)
    nu = np.linalg.lstsq(J.T, -np.ones(K), rcond=None)[0]
    G = kkt(z, nu, J, r)

    def hessian(z: np.ndarray, nu: np.ndarray, J: np.ndarray) -> np.ndarray:
        return difference_hessian(lambda zz: resid(zz)[1], z, nu, J)

    it = 0
    # The Hessian by differences first, then symmetric rank-one updates from the exact Jacobians after every
    # step (damped ones too); where no step decreases the KKT residual or the merit and no arc shrinks to zero, a
    # fresh difference Hessian and the step again, once per such failure. Measured on the five nonlinear
    # thesis moves at r = 1, 2 (cold from the linear seed, and warm from the move 0.5 deg longer), chain calls
    # in all: 417 cold / 286 nearby with a fresh difference Hessian after every damped step (before), 193 / 138
    # with the updates (but the nearby robust descent r = 2 then failed to IPOPT, 1.7 s), 233 / 156 with the
    # updates and this retry (that descent by Newton); a first Hessian along the null space of J only
    # (K - nx chains) was 458 / 136: fewer chains warm, but poor steps cold (the robust ascent to clamp 215
    # chains instead of 18)
    H, exact_h = None, False
    ran: tuple | None = None  # (z, chain.run's data at z) of a last step's point (FINAL_STEP)
    if K > nx and hessian0 is not None:
        h0 = np.asarray(hessian0, float)
        if h0.shape == (K, K) and np.all(np.isfinite(h0)) and _reduced_positive(h0, J):
            H = 0.5 * (h0 + h0.T) * t_ref  # in z = d / T_ref (the z-Lagrangian is the physical one / T_ref)
    while it < MAX_ITER:
        if np.abs(r).max() <= END_TOL and (K == nx or np.abs(G[:K]).max() <= KKT_TOL):
            break
        it += 1
        if K == nx:
            try:
                step = np.linalg.solve(J, r)
            except np.linalg.LinAlgError:
                break
            y, n_z = z, K
        else:
            if H is None:
                H, exact_h = hessian(z, nu, J), True
            M = np.block([[H, J.T], [J, np.zeros((nx, nx))]])
            try:
                step = np.linalg.solve(M, G)
            except np.linalg.LinAlgError:
                break
            y, n_z = np.concatenate([z, nu]), K
        norm = np.abs(G).max()
        through = (z - step[:n_z] <= 0) & (z < SLIVER_ARC * z.sum()) if K > nx and hessian0 is None else None
        if through is not None and through.any():  # a short arc the full step takes below zero: dropped now
            err = SolveError("arc Newton: the step takes a short arc below zero", "zero_arc")
            err.durations = np.where(through, 0.0, z) * t_ref  # type: ignore[attr-defined]
            raise err
        # the l1 merit sum(z) + mu |r|_1 (an exact penalty for mu > |nu|_inf) and its slope along the step
        mu = MERIT_FACTOR * float(np.abs(nu).max(initial=0.0)) if K > nx else 0.0
        phi = z.sum() + mu * np.abs(r).sum()
        slope = -float(step[:n_z].sum()) - mu * np.abs(r).sum()
        last = bool(np.all(np.abs(step[:n_z]) <= FINAL_STEP * z))  # its point is evaluated by run (FINAL_STEP)
        t = 1.0
        for _ in range(12):  # halve the step until the KKT residual or the merit decreases
            yn = y - t * step
            zn = yn[:n_z]
            if np.all(zn > 0):
                if last and t == 1.0:
                    ran = (zn, chain.run(zn * t_ref, x0))
                    rn, Jn, outn = resid(zn, (ran[1]["x_end"], ran[1]["dx_dd"], None))
                else:
                    rn, Jn, outn = resid(zn)
                nun = yn[n_z:] if K > nx else np.linalg.lstsq(Jn.T, -np.ones(K), rcond=None)[0]
                Gn = kkt(zn, nun, Jn, rn)
                if np.all(np.isfinite(Gn)) and (np.abs(Gn).max() < norm or (
                        mu > 0 and slope < 0 and zn.sum() + mu * np.abs(rn).sum() <= phi + ARMIJO * t * slope)):
                    break
            t *= 0.5
        else:
            if np.any(y[:n_z] - step[:n_z] <= 0):
                err = SolveError("arc Newton: an arc shrinks to zero", "zero_arc")
                err.durations = np.where(y[:n_z] - step[:n_z] <= 0, 0.0, z) * t_ref  # type: ignore[attr-defined]
                raise err
            if K > nx and not exact_h:  # a fresh difference Hessian, and this step again
                H, exact_h = hessian(z, nu, J), True
                continue
            break
        vanishing = (zn < VANISHING_ARC * zn.sum()) & (zn < z)
        if K > nx and vanishing.any():  # an arc on its way to zero: dropped now, not after Newton converges
            err = SolveError("arc Newton: an arc shrinks to zero", "zero_arc")
            err.durations = np.where(vanishing, 0.0, zn) * t_ref  # type: ignore[attr-defined]
            raise err
        if K > nx and not (last and t == 1.0):
            # symmetric rank-one update from the exact Jacobians (no extra chains), damped steps too; not on a
            # last step: J there is run's (other rounding), and over a step of ~1e-9 of the arcs the difference of
            # J is rounding (the update made a nearby re-solve's Hessian 7x larger: 11 steps instead of 7)
            sz, yz = zn - z, (Jn - J).T @ nun
            v = yz - H @ sz
            den = float(v @ sz)
            if abs(den) > 1e-8 * np.linalg.norm(sz) * np.linalg.norm(v):
                H_new = H + np.outer(v, v) / den
                Zn = _null_space(Jn)[1] if SKIP_INDEFINITE else None
                if Zn is None or _reduced_positive(H_new, Jn, Zn) or not _reduced_positive(H, Jn, Zn):
                    H, exact_h = H_new, False  # (else: skipped, SKIP_INDEFINITE)
        z, nu, r, J, out, G = zn, nun, rn, Jn, outn, Gn
    if not (np.abs(r).max() <= END_TOL and (K == nx or np.abs(G[:K]).max() <= KKT_TOL)):
        raise SolveError(f"arc Newton: no convergence (end residual {np.abs(r).max():.3g}, "
                         f"stationarity {np.abs(G[:K]).max() if K > nx else 0.0:.3g} after {it} steps)",
                         "newton_failed")
    d = z * t_ref
    # every step's data, once: node states, costates, switching function (a last step's, if Newton ended there)
    out = ran[1] if ran is not None and ran[0] is z else chain.run(d, x0)
    X = out["X"]
    node_idx = np.arange(0, X.shape[0], substeps)
    if position_range is not None:  # interior nodes, as the NLP's bounds
        pos = X[node_idx[1:-1], plant.position_index]
        if pos.min() < position_range[0] - 1e-12 or pos.max() > position_range[1] + 1e-12:
            raise SolveError("arc Newton: the position leaves the operating range", "position_range")
    # continuity multipliers (physical units): mu_k = -(dx_N/dx_{k+1})^T nu_phys at the node ends
    nu_phys = nu / xs
    lam = -np.einsum("kji,j->ki", out["P"], nu_phys)  # (K*n, nx): costate after every step
    node_t = np.concatenate([[0.0], np.cumsum(np.repeat(d / nodes_per_segment, nodes_per_segment))])
    step_t = np.concatenate([[0.0], np.cumsum(np.repeat(d / chain.n, chain.n))])
    # sigma = B(x)^T lambda at every step boundary i = 0..N (lambda_0 one step back from lambda_1)
    lam_b = np.vstack([(out["A0"].T @ lam[0])[None], lam])
    sig_b = np.einsum("ki,ki->k", out["B"], lam_b)
    t_list, s_list = [], []
    for a, e in zip(node_idx[:-1], node_idx[1:]):  # per node interval, both ends (as the NLP's)
        t_list.append(step_t[a:e + 1])
        s_list.append(sig_b[a:e + 1])
    res = NLPResult(p=d, x=[X[node_idx]], node_times=node_t, lam_dyn=[lam[node_idx[1:] - 1]], success=True,
                    return_status="Solve_Succeeded", iterations=it, solve_time_s=time.perf_counter() - wall)
    hess = H / t_ref if K > nx and H is not None else None
    return res, (np.concatenate(t_list), np.concatenate(s_list)), hess
