"""Parameter families (issue 13, "scenario sub-NLPs share one built solver: parameters, not rebuilds").

The slider crank at any omega/zeta/J/b scales is one family: its plant with the scales as SX symbols
(``Plant.parameter_family``). The sampled NLP's per-step derivative blocks are built (and, when enabled,
compiled) once per family and take a scenario's scales as a parameter.

Source of the expected numbers: the blocks of each scaled plant built on their own (``_step_blocks`` of
the numeric plant, the construction the family replaced) and that plant's own RK4 step; the same
floating-point operations in another order, so they agree to rounding (1e-12 relative).
"""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wb_ocp.front_ends.bang_bang import sampled as S
from wb_ocp.front_ends.bang_bang import sampled_nlp as SN
from wb_ocp.ocp import cache
from wb_ocp.params import MachineParams
from wb_ocp.plants import LinearWireBonder, NonlinearWireBonder
from wb_ocp.plants.linear import SCALE_KEYS
from wb_ocp.plants.slider_crank import FAMILY_PARAMS

RATE = 20000.0
SCALES = [dict(omega_scale=0.95), dict(omega_scale=1.05, inertia_scale=0.9, damping_scale=1.1),
          dict(zeta_scale=1.2, inertia_scale=1.1, damping_scale=0.9)]
#: Another machine (a fitted one, say): every parameter the equations use moved by a few per cent.
OTHER = MachineParams(omega=4000.0, zeta=0.04, J=3.5e-5, b=1.6e-3, tau=1 / 2000, r1=0.0052, r2=0.038, l=0.031,
                      g=9.80, mP=0.118)


@pytest.fixture(autouse=True)
def no_compiling(tmp_path, monkeypatch):
    monkeypatch.setenv(cache.CACHE_DIR_ENV, str(tmp_path / "wb_cache"))
    monkeypatch.delenv(cache.COMPILE_ENV, raising=False)


def _point(plant, rng):
    x = plant.rest_state(0.3) + 1e-3 * rng.standard_normal(plant.nx)
    s = np.abs(x) + 0.1
    return np.r_[x / s, 0.4], s, rng.standard_normal(plant.nx), rng.standard_normal(plant.nx)


@pytest.mark.parametrize("lag,robust", [(True, 0), (False, 2)])
def test_family_blocks_equal_each_scaled_plants_own_blocks(lag, robust):
    base = NonlinearWireBonder(amplifier_lag=lag).robustified(robust)
    other = NonlinearWireBonder(OTHER, amplifier_lag=lag).robustified(robust)
    sub, h = S._substeps(RATE), 1.0 / RATE
    rng = np.random.default_rng(7)
    shared = None
    for i, plant in enumerate([base.scaled(**sc) for sc in SCALES] + [other, other.scaled(**SCALES[1])]):
        C, Jb, Hb, theta = SN.step_blocks(plant, sub, h)
        np.testing.assert_array_equal(theta, [getattr(plant.params, k) for k in FAMILY_PARAMS] +
                                      [plant.scales[k] for k in SCALE_KEYS])
        # one built block set for every scenario of the family
        shared = shared or (C, Jb, Hb)
        assert (C, Jb, Hb) == shared
        C0, J0, H0 = SN._step_blocks(plant, sub, h, f"own-{lag}-{robust}-{i}")
        z, s, lam, x1 = _point(plant, rng)
        for a, b in [(C(z, x1, s, 1.69, theta), C0(z, x1, s, 1.69)), (Jb(z, s, 1.69, theta), J0(z, s, 1.69)),
                     (Hb(z, s, 1.69, theta, lam), H0(z, s, 1.69, lam))]:
            a, b = np.array(a), np.array(b)
            assert np.abs(a - b).max() <= 1e-12 * max(np.abs(b).max(), 1.0)
        # the family's RK4 step takes the values as its last input: the plant's own step
        spec, family, values = plant.parameter_family()
        x = plant.rest_state(0.2) + 1e-4
        np.testing.assert_allclose(np.array(family.discretize("zoh", sub, h)(x, 0.5, 0.5, h, values)),
                                   np.array(plant.discretize("zoh", sub, h)(x, 0.5, 0.5, h)), rtol=1e-13, atol=0)
        assert "omega_scale" not in spec and "params" not in spec and spec["robust_order"] == robust


def test_scales_change_the_step_and_plants_without_a_family_keep_their_own_blocks():
    base = NonlinearWireBonder(amplifier_lag=True)
    sub, h = S._substeps(RATE), 1.0 / RATE
    C, _, _, t_nom = SN.step_blocks(base, sub, h)
    _, _, _, t_w = SN.step_blocks(base.scaled(omega_scale=1.05), sub, h)
    z, s, _, x1 = _point(base, np.random.default_rng(3))
    assert float(ca.norm_inf(C(z, x1, s, 1.69, t_nom) - C(z, x1, s, 1.69, t_w))) > 1e-6
    lin = LinearWireBonder()
    assert lin.parameter_family() is None
    blocks = SN.step_blocks(lin, sub, h)
    assert blocks[3] is None and blocks[0].n_in() == 4
    assert SN.step_blocks(lin.scaled(omega_scale=1.05), sub, h)[0] is not blocks[0]


def test_free_response_rows_are_the_linearised_free_response():
    # the rows bound a free-rigid scenario's residual sample by sample: tip(t_k) = rows_k @ d for the
    # linearised plant at the target; the reference is scipy's DOP853 on x' = A x from d (another integrator)
    from scipy.integrate import solve_ivp

    from wb_ocp.ocp.constraints import FREE_RESPONSE_PER_PERIOD, FREE_RESPONSE_PERIODS, free_response_rows

    plant = NonlinearWireBonder(amplifier_lag=True).scaled(inertia_scale=0.9)
    target = plant.rest_state(0.0)
    A, c, n = plant.linearization(target)
    rows = free_response_rows(A, c, n)
    w = min(abs(np.linalg.eigvals(A[:n, :n]).imag[np.abs(np.linalg.eigvals(A[:n, :n]).imag) > 1]))
    T = FREE_RESPONSE_PERIODS * 2 * np.pi / w
    k = rows.shape[0] - 1
    assert k == int(np.ceil(FREE_RESPONSE_PERIODS * FREE_RESPONSE_PER_PERIOD))
    d = np.array([0.05, 3.5, 1e-4, -0.02, 0.01])[:n]  # a crank 0.05 rad off, still turning, the mode ringing
    t = np.linspace(0.0, T, k + 1)
    sol = solve_ivp(lambda _, x: A[:n, :n] @ x, (0, T), d, t_eval=t, method="DOP853", rtol=1e-11, atol=1e-14)
    ref = c[:n] @ sol.y
    np.testing.assert_allclose(rows @ d, ref, rtol=0, atol=1e-7 * np.abs(ref).max())


@pytest.mark.parametrize("kind", ["nonlinear, lag, r=2", "nonlinear, r=0", "linear, lag, r=1"])
def test_jacobian_block_equals_casadi_ad_of_the_continuity_residual(kind):
    # the block Jb = d c / d z is built from the step's tangents (Plant.step_tangent: on the slider crank the chain
    # rule through the RK4 stages with the ODE's own Jacobian, on the linear plant the exact step's); source:
    # CasADi's AD (ca.jacobian) of the residual C itself, of the family and of a scaled plant's own blocks, at a
    # point off rest; to rounding (1e-12 relative)
    if kind.startswith("linear"):
        plant = LinearWireBonder(amplifier_lag=True).robustified(1)
    else:
        plant = NonlinearWireBonder(amplifier_lag="lag" in kind).robustified(int(kind[-1])).scaled(**SCALES[1])
    sub, h = S._substeps(RATE), 1.0 / RATE
    rng = np.random.default_rng(11)
    blocks = [(lambda b: (b[0], b[1], b[3]))(SN.step_blocks(plant, sub, h))]
    if plant.parameter_family() is not None:
        blocks.append((lambda b: (b[0], b[1], None))(SN._step_blocks(plant, sub, h, f"own-ad-{kind}")))
    for C, Jb, theta in blocks:
        z, s, _, x1 = _point(plant, rng)
        zs, xs, ss, Ls = (ca.SX.sym(n, k) for n, k in (("z", plant.nx + 1), ("x1", plant.nx), ("s", plant.nx),
                                                        ("L", 1)))
        th = [] if theta is None else [ca.DM(theta)]
        ad = ca.Function("ad", [zs, xs, ss, Ls], [ca.jacobian(C(zs, xs, ss, Ls, *th), zs)])
        want = np.array(ad(z, x1, s, 1.69))
        got = np.array(Jb(z, s, 1.69, *([] if theta is None else [theta])))
        assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()


def test_the_arc_newtons_rk4_step_is_compiled_once_per_family_and_equals_each_plants_own_step(monkeypatch):
    # issue 11: the arc Newton's RK4 step compiles by default (small: well under a second), once per parameter
    # family, so another machine or a scaled plant reuses the file. Source: each plant's own step in CasADi's
    # virtual machine (rk4_substep of the numeric plant, the construction before the family), its arc chained
    # step by step in numpy (x, dx/dx0, dx/dd): another evaluation order and another loop, agreeing to rounding.
    import shutil

    from wb_ocp.front_ends.bang_bang import arc_newton as an
    from wb_ocp.front_ends.bang_bang.switching import rk4_substep

    if shutil.which("cc") is None:
        pytest.skip("no C compiler")
    fresh = cache.Cache()
    monkeypatch.setattr(cache, "CACHE", fresh)
    monkeypatch.setattr(an, "CACHE", fresh)
    base = NonlinearWireBonder().robustified(1)
    plants = [base, NonlinearWireBonder(OTHER).robustified(1), base.scaled(**SCALES[1])]
    compiled0 = cache.DISK_COUNTS["compiled"]
    steps, u, d = 48, 1.6949, 1.3e-3
    for plant in plants:
        step, extra = an.family_step(plant)
        assert step.is_a("External") and len(extra) == 1
        x0 = plant.rest_state(0.4)
        x1, Phi, w, peak = an.ArcChain(plant, [1], u, 12, 4).arc(x0, u, d / steps, *extra)
        own = rk4_substep(plant)
        x, P, dw, top = x0.copy(), np.eye(plant.nx), np.zeros(plant.nx), np.zeros(plant.nx)  # peak: after steps
        for _ in range(steps):
            xn, A, b, _ = (np.array(v, float) for v in own(x, u, d / steps))
            x, P, dw = xn.ravel(), A @ P, A @ dw + b.ravel() / steps
            top = np.maximum(top, np.abs(x))
        for got, want in ((x1, x), (Phi, P.ravel(order="F")), (w, dw), (peak, top)):
            assert np.abs(got - want).max() <= 1e-12 * np.abs(want).max()
    # one step and one sensitivity step compiled for the three plants (another machine, a scale: the same family)
    assert cache.DISK_COUNTS["compiled"] - compiled0 == 2
    assert len(list(cache.disk_cache_dir().glob("*.so"))) == 2
    # WB_OCP_COMPILE=0: CasADi's virtual machine (nothing on disk loads: another cache folder)
    monkeypatch.setenv(cache.CACHE_DIR_ENV, str(cache.disk_cache_dir().parent.parent / "other"))
    monkeypatch.setenv(cache.COMPILE_ENV, "0")
    off = cache.Cache()
    monkeypatch.setattr(cache, "CACHE", off)
    monkeypatch.setattr(an, "CACHE", off)
    assert not an.family_step(base)[0].is_a("External")
