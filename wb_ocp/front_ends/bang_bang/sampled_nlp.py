"""The sampled-data NLP of a non-LTI plant with block-structured exact derivatives (README "From a design to a drive").

The problem of :func:`wb_ocp.front_ends.bang_bang.sampled._nlp_solve`, for one sample count ``N``:

    min  sum_k (v_k - v_(k-1))^2          (v_(-1), v_N: the hold inputs before and after, scaled)
    s.t. (F(s * x_k, L v_k) - s * x_(k+1)) / s = 0    k = 0..N-1, every scenario (RK4 sample step F)
         x_0 = x_start / s,   end condition on x_N (rest, or the vibration budget; an inertia or
                              damping scenario's rigid body free, its tip contribution in the budget)
         -1 <= v_k <= 1,      the crank's operating range on the position row

with ``v = u / L`` and states scaled by ``s``. Each continuity constraint touches only
``z_k = (x_k, v_k)`` nonlinearly, so its Jacobian is one dense ``nx x (nx + 1)`` block per step and the
Hessian of the Lagrangian one dense ``(nx + 1)^2`` block per step. Both blocks are SX Functions of
one step, evaluated over all steps by ``Function.map`` and scattered into the sparse matrices by a
constant 0/1 matrix (``jac_g`` and ``hess_lag`` of CasADi's IPOPT interface). CasADi's own
derivatives of the same ``Opti`` graph colour the whole mapped graph and cost 40-60 ms per Hessian
at ``N = 175`` on the robust lagged slider crank (9 states); ``expand=True`` evaluates faster but
takes ~12 s to build. The NLP is the same; simple bounds go to IPOPT as bounds.

A built solver depends on the plants, ``N``, the rate, the substeps, the end mode (the budget's
linearisation point) and the IPOPT settings; the move's numbers (scales, boundary states, hold
inputs, the limit) are parameters, so it is cached (:mod:`wb_ocp.ocp.cache`) and reused.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any

import casadi as ca
import numpy as np
import scipy.sparse as sp

from ...ocp.cache import CACHE, compiled_function, structure_key
from ...ocp.constraints import EndWithinBudget
from ...parallel import native_solver

#: IPOPT options of a re-solve from the same problem's optimum (start there, not pushed into the interior;
#: the values of :data:`wb_ocp.front_ends.bang_bang.WARM_START_IPOPT`).
WARM_IPOPT = {"warm_start_init_point": "yes", "mu_init": 1e-6, "warm_start_bound_push": 1e-9,
              "warm_start_mult_bound_push": 1e-9}


@dataclass
class _Layout:
    nv: int          # N samples
    xoff: list[int]  # offset of each scenario's scaled node states (nx * (N + 1), node-major)
    goff: list[int]  # offset of each scenario's continuity rows (nx * N, step-major)
    soff: list[int]  # offset of each scenario's start rows (nx)
    eoff: list[int]  # offset of each scenario's end rows
    ne: list[int]    # end rows per scenario
    n_w: int
    n_g: int


def _scatter(rows: np.ndarray, cols: np.ndarray, shape: tuple[int, int]) -> tuple[ca.Sparsity, ca.DM]:
    """Sparsity of the entries ``(rows, cols)`` (duplicates summed) and the 0/1 matrix taking the value
    vector (one value per entry, in order) to the nonzeros (column-major)."""
    n = rows.size
    M = sp.coo_matrix((np.ones(n), (rows, cols)), shape=shape).tocsc()
    M.sum_duplicates()
    M.sort_indices()
    spars = ca.Sparsity(shape[0], shape[1], M.indptr.tolist(), M.indices.tolist())
    # the nonzero index of each entry
    lin = cols.astype(np.int64) * shape[0] + rows
    nz_lin = np.repeat(np.arange(shape[1]), np.diff(M.indptr)) * shape[0] + M.indices
    nz_of = np.searchsorted(nz_lin, lin)
    S = sp.coo_matrix((np.ones(n), (nz_of, np.arange(n))), shape=(nz_lin.size, n)).tocsc()
    S.sort_indices()
    return spars, ca.DM(ca.Sparsity(S.shape[0], S.shape[1], S.indptr.tolist(), S.indices.tolist()), S.data)


def _z_index(k: np.ndarray, a: np.ndarray, nx: int, xoff: int) -> np.ndarray:
    """Index in ``w`` of entry ``a`` of ``z_k = (x_k, v_k)`` (``a < nx``: the scaled state, ``a = nx``: the sample)."""
    return np.where(a < nx, xoff + k * nx + np.minimum(a, nx - 1), k)


class SampledNLP:
    """The IPOPT solver of one ``(plants, N, rate)`` structure; :meth:`solve` per move."""

    def __init__(self, scenarios: list[Any], N: int, rate: float, substeps: int, end_targets: list | None,
                 budget: float | None, tol: float, max_iter: int, warm: bool = False,
                 free_rigid: tuple[bool, ...] = ()) -> None:
        t0 = time.perf_counter()
        self.N = N
        h = 1.0 / rate
        nxs = [p.nx for p in scenarios]
        xoff, goff, soff, eoff, ne = [], [], [], [], []
        w = N
        for nx in nxs:
            xoff.append(w)
            w += nx * (N + 1)
        g = 0
        for nx in nxs:
            goff.append(g)
            g += nx * N
        for nx in nxs:
            soff.append(g)
            g += nx
        # parameters: per scenario the scale s (nx); then vb, va, limit
        poff, q = [], 0
        for nx in nxs:
            poff.append(q)
            q += nx
        n_p = q + 3
        P = ca.MX.sym("p", n_p)
        vb, va, L = P[q], P[q + 1], P[q + 2]
        W = ca.MX.sym("w", w)
        V = W[:N].T
        ends, end_funcs = [], []
        for j, p in enumerate(scenarios):
            E, EJ, EH, lb, ub = end_rows(p, None if budget is None else end_targets[j],
                                         j < len(free_rigid) and free_rigid[j], budget)
            end_funcs.append((E, EJ, EH))
            eoff.append(g)
            ne.append(E.size1_out(0))
            g += E.size1_out(0)
            ends.append((lb, ub))
        self.lay = _Layout(N, xoff, goff, soff, eoff, ne, w, g)
        self.ends = ends

        # --- per-step SX Functions: constraint, Jacobian block, upper Hessian block
        g_cont, g_start, g_end, per_scenario = [], [], [], []
        for j, (p, nx) in enumerate(zip(scenarios, nxs)):
            C, Jb, Hb, theta = step_blocks(p, substeps, h)
            Xs = ca.reshape(W[xoff[j]:xoff[j] + nx * (N + 1)], nx, N + 1)
            Z = ca.vertcat(Xs[:, :-1], V)
            Sj = ca.repmat(P[poff[j]:poff[j] + nx], 1, N)
            Lr = ca.repmat(L, 1, N)
            Th = [] if theta is None else [ca.repmat(ca.DM(theta), 1, N)]  # the scenario's scales
            g_cont.append(ca.vec(C.map(N)(Z, Xs[:, 1:], Sj, Lr, *Th)))
            g_start.append(Xs[:, 0])
            E, EJ, EH = end_funcs[j]
            g_end.append(E(Xs[:, N], P[poff[j]:poff[j] + nx]))
            per_scenario.append((nx, Xs, Z, Sj, Lr, Th, Jb, Hb, EJ, EH, P[poff[j]:poff[j] + nx]))
        G = ca.vertcat(*g_cont, *g_start, *g_end)
        self._g = ca.Function("nlp_g", [W, P], [G], ["x", "p"], ["g"])
        # objective: sum of squared steps
        f = ca.sumsqr(ca.horzcat(V[0] - vb, V[1:] - V[:-1], va - V[-1]))
        nlp = {"x": W, "p": P, "f": f, "g": G}

        def make_solver() -> ca.Function:
            jac_g, hess = self._derivatives(W, P, G, per_scenario)
            with native_solver():
                return ca.nlpsol("sampled_nlp", "ipopt", nlp, {
                    "print_time": False, "error_on_fail": False, "jac_g": jac_g, "hess_lag": hess,
                    "ipopt": {"print_level": 0, "tol": tol, "max_iter": max_iter, "sb": "yes",
                              **(WARM_IPOPT if warm else {})}})

        # the derivatives and IPOPT are built on the first solve (a same-problem warm start that already
        # holds needs neither: :meth:`violation` evaluates the constraints only)
        self._make_solver = make_solver
        self.nxs = nxs
        self.n_p = n_p
        self.ranges = [(p.position_index, p.position_range()) for p in scenarios]
        self.build_time_s = time.perf_counter() - t0

    def _derivatives(self, W: ca.MX, P: ca.MX, G: ca.MX, per_scenario: list[tuple]) -> tuple[ca.Function, ca.Function]:
        """``jac_g`` and ``hess_lag`` of the NLP from the step blocks (the module's docstring)."""
        lay, N = self.lay, self.N
        xoff, goff, soff, eoff, ne = lay.xoff, lay.goff, lay.soff, lay.eoff, lay.ne
        jac_vals, jac_r, jac_c = [], [], []
        hes_vals, hes_r, hes_c = [], [], []
        LG = ca.MX.sym("lam_g", lay.n_g)
        LF = ca.MX.sym("lam_f")
        for j, (nx, Xs, Z, Sj, Lr, Th, Jb, Hb, EJ, EH, Pj) in enumerate(per_scenario):
            # Jacobian: dense blocks of the steps, -I on x_(k+1), I on the start, the end block
            jac_vals.append(ca.vec(Jb.map(N)(Z, Sj, Lr, *Th)))
            k, i, a = np.meshgrid(np.arange(N), np.arange(nx), np.arange(nx + 1), indexing="ij")
            # per step, column-major nx x (nx+1): index order (a, i) with i fastest
            k, i, a = (np.transpose(t, (0, 2, 1)).ravel() for t in (k, i, a))
            jac_r.append(goff[j] + k * nx + i)
            jac_c.append(_z_index(k, a, nx, xoff[j]))
            kk, ii = np.meshgrid(np.arange(N), np.arange(nx), indexing="ij")
            jac_vals.append(ca.DM.ones(N * nx) * -1)
            jac_r.append(goff[j] + kk.ravel() * nx + ii.ravel())
            jac_c.append(xoff[j] + (kk.ravel() + 1) * nx + ii.ravel())
            jac_vals.append(ca.DM.ones(nx))
            jac_r.append(soff[j] + np.arange(nx))
            jac_c.append(xoff[j] + np.arange(nx))
            jac_vals.append(ca.vec(EJ(Xs[:, N], Pj)))
            ee, xx = np.meshgrid(np.arange(ne[j]), np.arange(nx), indexing="ij")
            ee, xx = ee.T.ravel(), xx.T.ravel()  # column-major
            jac_r.append(eoff[j] + ee)
            jac_c.append(xoff[j] + N * nx + xx)
            # Hessian: upper blocks of lam_k' c_k over z_k, and of the end rows over x_N
            Lam = ca.reshape(LG[goff[j]:goff[j] + nx * N], nx, N)
            hes_vals.append(ca.vec(Hb.map(N)(Z, Sj, Lr, *Th, Lam)))
            k, a, b = np.meshgrid(np.arange(N), np.arange(nx + 1), np.arange(nx + 1), indexing="ij")
            k, a, b = (np.transpose(t, (0, 2, 1)).ravel() for t in (k, a, b))  # column-major (b slow)
            ra, cb = _z_index(k, a, nx, xoff[j]), _z_index(k, b, nx, xoff[j])  # the block's lower half is zero
            hes_r.append(np.minimum(ra, cb))
            hes_c.append(np.maximum(ra, cb))
            hes_vals.append(ca.vec(EH(Xs[:, N], Pj, LG[eoff[j]:eoff[j] + ne[j]])))
            a2, b2 = np.meshgrid(np.arange(nx), np.arange(nx), indexing="ij")
            a2, b2 = a2.T.ravel(), b2.T.ravel()
            hes_r.append(xoff[j] + N * nx + np.minimum(a2, b2))
            hes_c.append(xoff[j] + N * nx + np.maximum(a2, b2))
        # the objective's Hessian: 2 D'D (tridiagonal)
        kd = np.arange(N)
        hes_vals.append(LF * 4.0 * ca.DM.ones(N))
        hes_r.append(kd)
        hes_c.append(kd)
        if N > 1:
            hes_vals.append(LF * -2.0 * ca.DM.ones(N - 1))
            hes_r.append(kd[:-1])
            hes_c.append(kd[1:])
        jsp, jS = _scatter(np.concatenate(jac_r), np.concatenate(jac_c), (lay.n_g, lay.n_w))
        J = ca.MX(jsp, ca.mtimes(jS, ca.vertcat(*jac_vals)))
        hsp, hS = _scatter(np.concatenate(hes_r), np.concatenate(hes_c), (lay.n_w, lay.n_w))
        H = ca.MX(hsp, ca.mtimes(hS, ca.vertcat(*hes_vals)))
        jac_g = ca.Function("nlp_jac_g", [W, P], [G, J], ["x", "p"], ["g", "jac_g_x"])
        hess = ca.Function("nlp_hess_l", [W, P, LF, LG], [H], ["x", "p", "lam_f", "lam_g"], ["hess_gamma_x_x"])
        return jac_g, hess

    def solve(self, v0: np.ndarray, x0s: list[np.ndarray], scales: list[np.ndarray], starts: list[np.ndarray],
              targets: list[np.ndarray], vb: float, va: float, limit: float) -> dict[str, Any]:
        """Solve from ``v0`` (scaled samples) and scaled node guesses ``x0s`` (``(N + 1, nx)`` each)."""
        w0, p, lbx, ubx, lbg, ubg = self._arrays(v0, x0s, scales, starts, targets, vb, va, limit)
        solver = self.solver
        with native_solver():  # one IPOPT at a time per process; stats() is the last call's
            out = solver(x0=w0, p=p, lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
            st = solver.stats()
        return {**self._split(np.array(out["x"]).ravel()), "return_status": st.get("return_status"),
                "iterations": st.get("iter_count", 0)}

    @cached_property
    def solver(self) -> ca.Function:
        """The IPOPT solver with the block derivatives (built on first use; its build time is added to
        :attr:`build_time_s`)."""
        t0 = time.perf_counter()
        solver = self._make_solver()
        self.build_time_s += time.perf_counter() - t0
        return solver

    def violation(self, v0: np.ndarray, x0s: list[np.ndarray], scales: list[np.ndarray], starts: list[np.ndarray],
                  targets: list[np.ndarray], vb: float, va: float, limit: float) -> float:
        """Largest violation of the constraints and bounds (scaled, as IPOPT sees them) at the point the
        arguments of :meth:`solve` give, without solving."""
        w0, p, lbx, ubx, lbg, ubg = self._arrays(v0, x0s, scales, starts, targets, vb, va, limit)
        g = np.array(self._g(w0, p)).ravel()
        return float(max(np.max(lbg - g, initial=0.0), np.max(g - ubg, initial=0.0),
                         np.max(lbx - w0, initial=0.0), np.max(w0 - ubx, initial=0.0)))

    def _split(self, x: np.ndarray) -> dict[str, Any]:
        lay, N = self.lay, self.N
        return {"v": x[:N], "X": [x[lay.xoff[j]:lay.xoff[j] + nx * (N + 1)].reshape(N + 1, nx)
                                  for j, nx in enumerate(self.nxs)]}

    def _arrays(self, v0: np.ndarray, x0s: list[np.ndarray], scales: list[np.ndarray], starts: list[np.ndarray],
                targets: list[np.ndarray], vb: float, va: float, limit: float) -> tuple[np.ndarray, ...]:
        """``(w0, p, lbx, ubx, lbg, ubg)`` of IPOPT for one move."""
        lay, N = self.lay, self.N
        w0 = np.zeros(lay.n_w)
        lbx, ubx = np.full(lay.n_w, -np.inf), np.full(lay.n_w, np.inf)
        w0[:N] = v0
        lbx[:N], ubx[:N] = -1.0, 1.0
        lbg, ubg = np.zeros(lay.n_g), np.zeros(lay.n_g)
        p = np.zeros(self.n_p)
        q = 0
        for j, nx in enumerate(self.nxs):
            s = scales[j]
            p[q:q + nx] = s
            q += nx
            w0[lay.xoff[j]:lay.xoff[j] + nx * (N + 1)] = np.asarray(x0s[j]).ravel()
            lbg[lay.soff[j]:lay.soff[j] + nx] = ubg[lay.soff[j]:lay.soff[j] + nx] = starts[j] / s
            lb, ub = self.ends[j]
            e = slice(lay.eoff[j], lay.eoff[j] + lay.ne[j])
            if lb is None:
                lbg[e] = ubg[e] = targets[j] / s
            else:
                lbg[e], ubg[e] = lb, ub
            pi, rng = self.ranges[j]
            if rng is not None:
                idx = lay.xoff[j] + np.arange(N + 1) * nx + pi
                lbx[idx], ubx[idx] = rng[0] / s[pi], rng[1] / s[pi]
        p[q:q + 3] = vb, va, limit
        return w0, p, lbx, ubx, lbg, ubg


def end_rows(p: Any, target: np.ndarray | None, free_rigid: bool, budget: float | None,
             polygon: int | None = None) -> tuple[Any, ...] | None:
    """The end rows of one scenario on its scaled end state ``xs`` (``x_N = s * xs``): ``(E, EJ, EH, lb, ub)``,
    ``E(xs, s)`` the rows, ``EJ`` their dense Jacobian in ``xs``, ``EH(xs, s, lam)`` the upper Hessian of
    ``lam' E``. At rest (``budget`` None) the rows are ``xs`` itself, ``lb = ub = None`` (the bounds are the
    move's ``x_end / s``); with a budget, :class:`~wb_ocp.ocp.constraints.EndWithinBudget` linearised at
    ``target`` (``free_rigid``: an inertia or damping scenario), its amplitude rows divided by the budget, with
    their bounds; ``polygon``: the amplitude circle as its inscribed polygon of that many sides
    (:meth:`~wb_ocp.ocp.constraints.EndWithinBudget.polygon_expressions`; None where that does not apply).
    Cached by the plant, target and budget (the NLP of every ``N`` and :mod:`.sequential` share them)."""
    def build() -> tuple[Any, ...] | None:
        nx = p.nx
        xs, sj = ca.SX.sym("xN", nx), ca.SX.sym("s", nx)
        if budget is None:
            e, lb, ub = xs, None, None
        else:
            con = EndWithinBudget([np.asarray(target, float)], (bool(free_rigid),))
            args = (p, 0, ca.diag(sj) @ xs, ca.DM(target), budget)
            rows = con.expressions(*args) if polygon is None else con.polygon_expressions(*args, polygon)
            if rows is None:
                return None
            ge, lb, ub = rows
            e = ge / ca.DM([1.0 if lb[i] == ub[i] else budget for i in range(ge.shape[0])])  # amplitudes per budget
        lam = ca.SX.sym("lam", e.shape[0])
        E = ca.Function("end", [xs, sj], [e])
        EJ = ca.Function("end_jac", [xs, sj], [ca.densify(ca.jacobian(e, xs))])
        EH = ca.Function("end_hess", [xs, sj, lam], [ca.densify(ca.triu(ca.hessian(ca.dot(lam, e), xs)[0]))])
        return E, EJ, EH, lb, ub

    key = structure_key(p.spec(), budget, None if budget is None else np.round(target, 12).tolist(), bool(free_rigid),
                        polygon)
    return CACHE.get(("sampled-end-rows", key), build)


def step_blocks(p: Any, substeps: int, h: float) -> tuple[Any, Any, Any, np.ndarray | None]:
    """SX Functions of one sample step of ``p`` on scaled states: the continuity residual ``c(z, x1, s, L)``,
    its dense Jacobian block over ``z = (x, v)`` and the upper Hessian block of ``lam' c``, and the
    family values they take as a last input (or ``None``).

    A plant with a parameter family (:meth:`~wb_ocp.plants.base.Plant.parameter_family`: the slider crank) gets
    the family's blocks, ``c(z, x1, s, L, params)`` etc., built once per family and cached (compiled once
    when enabled, :func:`wb_ocp.ocp.cache.compiled_function`): every machine, every scenario of a robust or
    box design, every move and every exchange shares them, its parameters and scales passed as inputs.
    Otherwise the blocks are the plant's own (cached per plant)."""
    fam = p.parameter_family()
    if fam is None:
        pk = structure_key(p.spec(), substeps, h, "sampled-step-blocks")
        return (*CACHE.get(("sampled-step-blocks", pk), lambda: _step_blocks(p, substeps, h, pk)), None)
    spec, family, values = fam
    pk = structure_key(spec, substeps, h, "sampled-step-blocks-family")
    return (*CACHE.get(("sampled-step-blocks", pk), lambda: _step_blocks(family, substeps, h, pk)), values)


def _step_blocks(p: Any, substeps: int, h: float, pk: str) -> tuple[Any, Any, Any]:
    nx = p.nx
    F = p.discretize("zoh", substeps, h)
    z, xk1, s, Ls = ca.SX.sym("z", nx + 1), ca.SX.sym("x1", nx), ca.SX.sym("s", nx), ca.SX.sym("L")
    lam = ca.SX.sym("lam", nx)
    theta = [] if p.family_symbols is None else [ca.SX.sym("params", p.family_symbols.numel())]
    u = Ls * z[nx]
    cz = F(s * z[:nx], u, u, h, *theta) / s  # the nonlinear part; d c / d x1 = -I
    C = ca.Function("c", [z, xk1, s, Ls, *theta], [cz - xk1])
    # d cz / d z by the step's tangents (Plant.step_tangent; on the slider crank 3567 instead of 6505 instructions)
    x1, T = p.step_tangent(s * z[:nx], u, h, ca.horzcat(ca.diag(s), ca.SX(nx, 1)), ca.horzcat(ca.SX(1, nx), Ls),
                           ca.SX(1, nx + 1), substeps, h, theta[0] if theta else None)
    Jb = ca.Function("cj", [z, s, Ls, *theta], ca.cse([ca.densify(T / ca.repmat(s, 1, nx + 1))]))
    Hb = ca.Function("ch", [z, s, Ls, *theta, lam], [ca.densify(ca.triu(ca.hessian(ca.dot(lam, cz), z)[0]))])
    # C stays an SX Function: IPOPT's set-up differentiates it
    Jb, Hb = (compiled_function(fn, structure_key(pk, fn.name())) for fn in (Jb, Hb))
    return C, Jb, Hb


def sampled_nlp(scenarios: list[Any], N: int, rate: float, substeps: int, end_targets: list | None,
                budget: float | None, tol: float, max_iter: int, warm: bool = False,
                free_rigid: tuple[bool, ...] = ()) -> SampledNLP:
    """The cached :class:`SampledNLP` of this structure (built on first use); ``warm``: IPOPT options of a
    re-solve from the same problem's optimum; ``free_rigid``: per scenario, its rigid body need not land on
    the target (an inertia or damping scenario, :class:`~wb_ocp.ocp.constraints.EndWithinBudget`)."""
    free_rigid = tuple(bool(f) for f in free_rigid) if any(free_rigid) else ()
    key = structure_key([p.spec() for p in scenarios], N, rate, substeps, budget,
                        None if budget is None else [np.round(x, 12).tolist() for x in end_targets], tol, max_iter,
                        warm, free_rigid)
    return CACHE.get(("sampled-nlp", key),
                     lambda: SampledNLP(scenarios, N, rate, substeps, end_targets, budget, tol, max_iter, warm,
                                        free_rigid))
