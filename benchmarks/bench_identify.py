"""Identification: fit time and accuracy against log length and noise level (issue 14).

The machine is the issue's: omega x1.04, zeta x1.3, J x1.07, b x0.9 of the thesis defaults, with the
amplifier lag. Two model structures, each logged on the move it would run:

* **linear** (``LinearWireBonder``, 1.08 J, with the lag): the thesis descent to first bond, a robust-1
  bang-bang designed on the defaults;
* **nonlinear** (slider-crank with the lag): ascent to clamp 6.6 -> 30.3 deg, bang-bang on the defaults.

Each log is synthesised by :func:`wb_ocp.identification.synthesize_log` (scipy DOP853 truth, 20 kHz,
1 ms at rest before the move) and fitted from the defaults with ``fit = omega, zeta, J, b``. Varied:
the time logged after the move (log length), the noise (accelerometer RMS; encoder bits) and, once,
the start (omega x0.8 and x1.2 of the defaults, i.e. 23 % and 13 % from the truth), over
several seeds (each seed draws the accelerometer noise and where the encoder counts fall). Reported:
median fit time (whole ``identify()`` call, NLP build included, and IPOPT's part), the worst relative
error per parameter over the seeds, and how often the 95 % intervals held the truth.

Peers, in the same run: ``scipy.optimize.least_squares`` (trust-region reflective, finite-difference
Jacobian) on single shooting, the same log-scaled parameters, start, weights (the fit's noise levels)
and residuals, the same unknowns (log-scales and the encoder offset at the first sample), with
``sigma^2 (J'J)^-1`` intervals. Linear: the exact zero-order-hold step
(``scipy.linalg.expm``) -- the strongest plain-scipy formulation we could write for an LTI plant.
Nonlinear: the fit's own RK4 step rolled out by a CasADi ``mapaccum`` (so only the formulation differs:
single shooting + finite differences vs multiple shooting + exact Gauss-Newton).

    python benchmarks/bench_identify.py [--seeds 5] [--quick]

writes ``benchmarks/results/identify.{json,md}``.
"""

from __future__ import annotations

import argparse
import math
import os
import statistics
import sys
import time
from pathlib import Path

os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")  # tiny matrices: BLAS threads only contend
sys.path.insert(0, str(Path(__file__).resolve().parent))

import numpy as np  # noqa: E402
from _common import environment, markdown_table, write_results  # noqa: E402
from scipy.linalg import expm  # noqa: E402
from scipy.optimize import least_squares  # noqa: E402

import wb_ocp  # noqa: E402
from wb_ocp.identification import identify, linear_wire_bonder_ode, synthesize_log  # noqa: E402

NAMES = ("omega", "zeta", "J", "b")
FACTORS = np.array([1.04, 1.3, 1.07, 0.9])
RATE_HZ = 20000.0
START_OMEGA = (0.8, 1.2)


def cases():
    P = wb_ocp.THESIS_MACHINE
    lin = wb_ocp.LinearWireBonder(inertia_factor=1.08, amplifier_lag=True)
    lin_truth = lin.scaled(omega_scale=1.04, zeta_scale=1.3, inertia_scale=1.07, damping_scale=0.9)
    lin_sol = wb_ocp.solve(lin, wb_ocp.Move(0.5288, 0.0), "bang-bang", robust=1)
    nl = wb_ocp.NonlinearWireBonder(amplifier_lag=True)
    tp = P.replace(omega=P.omega * 1.04, zeta=P.zeta * 1.3, J=P.J * 1.07, b=P.b * 0.9, mP=P.mP)
    nl_truth = wb_ocp.NonlinearWireBonder(tp, amplifier_lag=True)
    nl_sol = wb_ocp.solve(nl, wb_ocp.Move(math.radians(6.6), math.radians(30.3)), "bang-bang")
    truth = np.array([P.omega, P.zeta, P.J, P.b]) * FACTORS
    return {"linear": (lin, lin_truth, lin_sol, truth), "nonlinear": (nl, nl_truth, nl_sol, truth)}


def scipy_peer(log, plant, noise):
    """Single-shooting least squares with the exact ZOH step (scipy), same residuals and weights."""
    import casadi as ca

    x, u = ca.SX.sym("x", plant.nx), ca.SX.sym("u")
    P0 = plant.params.to_dict()
    p0 = np.array([P0[n] for n in NAMES])
    N = log.t_s.size
    h = float(np.median(np.diff(log.t_s)))
    nx = plant.nx

    def matrices(p):
        P = {**P0, **dict(zip(NAMES, p))}
        xdot, tip = linear_wire_bonder_ode(plant, P, x, u)
        f = ca.Function("f", [x, u], [ca.jacobian(xdot, x), ca.jacobian(xdot, u), ca.jacobian(tip, x)])
        A, B, C = (np.array(v) for v in f(np.zeros(nx), 0.0))
        return A, B.ravel(), C.ravel()

    th0 = float(log.theta_rad[0])
    dx0 = plant.rest_state(th0 + 1e-6) - plant.rest_state(th0 - 1e-6)
    dx0 /= 2e-6

    def residuals(z):  # z = [log-scales, encoder offset at the first sample] (the fit's unknowns)
        s, d = z[:4], z[4]
        x0 = plant.rest_state(th0) + dx0 * d
        A, B, C = matrices(p0 * np.exp(s))
        M = np.zeros((nx + 1, nx + 1))
        M[:nx, :nx], M[:nx, nx] = A, B
        E = expm(M * h)
        Phi, G = E[:nx, :nx], E[:nx, nx]
        X = np.empty((N, nx))
        X[0] = x0
        for k in range(N - 1):
            X[k + 1] = Phi @ X[k] + G * log.torque_Nm[k]
        return np.concatenate([(X[:, 0] - log.theta_rad) / noise["theta"], (X @ C - log.tip_acc_m_s2) / noise["tip"]])

    t0 = time.perf_counter()
    out = least_squares(residuals, np.zeros(5), method="trf", x_scale=np.array([1, 1, 1, 1, 1e-5]), xtol=1e-12,
                        ftol=1e-12, gtol=1e-12)
    wall = time.perf_counter() - t0
    r, J = out.fun, out.jac
    s2 = float(r @ r) / (r.size - 5)
    sd = np.sqrt(np.diag(s2 * np.linalg.pinv(J.T @ J)))[:4]
    est = p0 * np.exp(out.x[:4])
    return est, np.column_stack([est * np.exp(-1.96 * sd), est * np.exp(1.96 * sd)]), wall, int(out.nfev)


def scipy_peer_rk4(log, plant, noise):
    """Nonlinear peer: single shooting with the same RK4 step as the fit (a CasADi ``mapaccum`` over the
    samples, parameters as inputs), ``least_squares`` (TRF, finite differences) on the same residuals."""
    import casadi as ca

    from wb_ocp.identification import _Fit

    fit = _Fit(log, plant, NAMES, None, 0.0, 1, 1e-8)  # only for its step Function and start state
    nx, n_p, N = fit.nx, len(NAMES), log.t_s.size
    xa, u, h = ca.SX.sym("xa", nx + n_p), ca.SX.sym("u"), ca.SX.sym("h")
    step = ca.Function("step", [xa, ca.vertcat(u, h)], [fit.F(xa, u, u, h)])
    sim = step.mapaccum("sim", N - 1)
    tip = fit.tip_f.map(N)
    p0 = fit.p0
    UH = np.vstack([log.torque_Nm[:-1], np.diff(log.t_s)])

    def residuals(z):  # z = [log-scales, encoder offset at the first sample] (the fit's unknowns)
        p = p0 * np.exp(z[:n_p])
        x0 = np.concatenate([fit.r0 + fit.dr0 * z[n_p], p])
        X = np.hstack([x0[:, None], np.asarray(sim(x0, UH))])
        a = np.asarray(tip(X[:nx], log.torque_Nm[None, :], X[nx:])).ravel()
        return np.concatenate([(X[0] - log.theta_rad) / noise["theta"], (a - log.tip_acc_m_s2) / noise["tip"]])

    t0 = time.perf_counter()
    out = least_squares(residuals, np.zeros(n_p + 1), method="trf", x_scale=np.append(np.ones(n_p), 1e-5),
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    wall = time.perf_counter() - t0
    r, J = out.fun, out.jac
    s2 = float(r @ r) / (r.size - n_p - 1)
    sd = np.sqrt(np.diag(s2 * np.linalg.pinv(J.T @ J)))[:n_p]
    est = p0 * np.exp(out.x[:n_p])
    return est, np.column_stack([est * np.exp(-1.96 * sd), est * np.exp(1.96 * sd)]), wall, int(out.nfev)


def run(seeds: int, quick: bool) -> dict:
    cs = cases()
    after_ms = (2.0, 5.0, 10.0, 20.0) if not quick else (2.0, 10.0)
    noises = [(17, 0.5), (17, 0.1), (17, 2.0), (14, 0.5), (20, 0.5)] if not quick else [(17, 0.5), (14, 2.0)]
    rows = []
    for structure, (plant, truth_plant, sol, truth) in cs.items():
        n_seeds = seeds if structure == "linear" else max(2, seeds // 2)
        grid = [(a, 17, 0.5, 1.0) for a in after_ms] + [(10.0, b, t, 1.0) for b, t in noises if (b, t) != (17, 0.5)]
        grid += [(10.0, 17, 0.5, f) for f in START_OMEGA]  # starts further off: omega x0.8, x1.2 of the defaults
        for after, bits, tip_noise, start_factor in grid:
            P = plant.params
            start = plant if start_factor == 1.0 else type(plant)(
                P.replace(omega=P.omega * start_factor, mP=P.mP),
                *((plant.inertia_factor,) if structure == "linear" else ()), amplifier_lag=True)
            times, nlps, errs, cover, samples, peer = [], [], [], [], 0, []
            for seed in range(n_seeds):
                log = synthesize_log(sol, truth_plant, RATE_HZ, after_s=after * 1e-3, encoder_bits=bits,
                                     tip_noise_m_s2=tip_noise, seed=100 + seed)
                samples = log.t_s.size
                res = identify(log, start, NAMES)
                times.append(res.fit_time_s)
                nlps.append(res.nlp_time_s)
                errs.append(np.abs(res.estimate / truth - 1))
                cover.append((res.interval95[:, 0] <= truth) & (truth <= res.interval95[:, 1]))
                peer_fn = scipy_peer if structure == "linear" else scipy_peer_rk4
                est, ci, wall, nfev = peer_fn(log, start, res.noise)
                peer.append((wall, np.abs(est / truth - 1), (ci[:, 0] <= truth) & (truth <= ci[:, 1]), nfev))
            row = {
                "structure": structure, "after_ms": after, "encoder_bits": bits, "tip_noise_m_s2": tip_noise,
                "start_omega_factor": start_factor, "samples": samples, "seeds": n_seeds,
                "fit_time_median_s": statistics.median(times),
                "nlp_time_median_s": statistics.median(nlps),
                "max_rel_error": dict(zip(NAMES, np.max(errs, axis=0))),
                "coverage95": dict(zip(NAMES, np.mean(cover, axis=0))),
            }
            if peer:
                row["scipy_peer"] = {
                    "fit_time_median_s": statistics.median(p[0] for p in peer),
                    "max_rel_error": dict(zip(NAMES, np.max([p[1] for p in peer], axis=0))),
                    "coverage95": dict(zip(NAMES, np.mean([p[2] for p in peer], axis=0))),
                    "function_evaluations_median": statistics.median(p[3] for p in peer),
                }
                row["speedup_vs_scipy"] = row["scipy_peer"]["fit_time_median_s"] / row["fit_time_median_s"]
            rows.append(row)
            print(structure, after, bits, tip_noise, start_factor, f"{row['fit_time_median_s']:.2f} s",
                  {k: f"{v:.2e}" for k, v in row["max_rel_error"].items()}, flush=True)
    return {"environment": environment(), "truth_factors": dict(zip(NAMES, FACTORS)), "rate_hz": RATE_HZ,
            "rows": rows}


def markdown(data: dict) -> str:
    def pct(v: float) -> str:
        return f"{100 * v:.3g}"

    head = ["model", "start ω / default", "after move (ms)", "encoder bits", "tip noise (m/s²)", "samples", "seeds",
            "fit time (s)", "IPOPT (s)", "max err ω / ζ / J / b (%)", "95 % coverage ω / ζ / J / b",
            "scipy peer time (s)", "scipy max err ω / ζ / J / b (%)", "scipy coverage", "speed-up"]
    body = []
    for r in data["rows"]:
        e, c = r["max_rel_error"], r["coverage95"]
        peer = r.get("scipy_peer")
        body.append([
            r["structure"], f"{r['start_omega_factor']:g}", f"{r['after_ms']:g}", r["encoder_bits"],
            f"{r['tip_noise_m_s2']:g}", r["samples"],
            r["seeds"],
            f"{r['fit_time_median_s']:.2f}", f"{r['nlp_time_median_s']:.2f}",
            " / ".join(pct(e[n]) for n in NAMES), " / ".join(f"{c[n]:.2f}" for n in NAMES),
            f"{peer['fit_time_median_s']:.2f}" if peer else "-",
            " / ".join(pct(peer["max_rel_error"][n]) for n in NAMES) if peer else "-",
            " / ".join(f"{peer['coverage95'][n]:.2f}" for n in NAMES) if peer else "-",
            f"{r['speedup_vs_scipy']:.2f}x" if peer else "-",
        ])
    env = data["environment"]
    return (
        "# Identification: fit time and accuracy vs log length and noise\n\n"
        "Truth: thesis defaults with omega x1.04, zeta x1.3, J x1.07, b x0.9, amplifier lag; 20 kHz log, "
        "1 ms at rest before the move. Fit omega, zeta, J, b from the defaults "
        "(`wb_ocp.identify`, multiple shooting, IPOPT Gauss-Newton). Linear: thesis descent, robust-1 "
        "design; nonlinear: slider-crank clamp ascent 6.6 -> 30.3 deg. Max error and coverage are over "
        "the seeds. Issue tolerances: omega 0.2 %, J 1 %, zeta and b 10 %.\n\n"
        "scipy peer: `least_squares` (TRF, finite differences) on single shooting -- linear: the exact ZOH "
        "step (scipy expm); nonlinear: the fit's own RK4 step by a CasADi mapaccum -- same residuals, "
        "weights, unknowns (with the encoder offset) and start; speed-up = peer time / wb_ocp time "
        "(same run).\n\n"
        + markdown_table(head, body)
        + f"\n{env['date_utc']}, {env['processor']}, {env['cpu_count']} CPUs, load {env.get('load_average_1_5_15')}, "
        f"CasADi {env['casadi']}.\n\n`python benchmarks/bench_identify.py`\n"
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="a smaller grid (smoke test)")
    a = ap.parse_args()
    data = run(a.seeds, a.quick)
    j, m = write_results("identify", data, markdown(data))
    print(f"wrote {j} and {m}")


if __name__ == "__main__":
    main()
