"""wb_ocp.numeric.Buffered: CasADi Functions called through their buffer give what a plain call gives.

Source of the expected numbers: the same Function called the usual way (``f(x, u)``, DM results)."""

from __future__ import annotations

import casadi as ca
import numpy as np
import pytest

from wb_ocp.numeric import Buffered
from wb_ocp.plants import NonlinearWireBonder


def test_plant_ode_through_the_buffer_equals_the_plain_call_bit_for_bit():
    plant = NonlinearWireBonder(amplifier_lag=True)
    f = plant.ode_numeric
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u = rng.normal(size=plant.nx), float(rng.normal())
        got = f(x, u)
        want = np.array(plant.ode(x, u)).ravel()
        assert got.dtype == float and got.shape == (plant.nx,)
        assert np.array_equal(got, want)
    # the result is a copy: a later call does not change an earlier result
    a = f(np.ones(plant.nx), 0.5)
    a0 = a.copy()
    f(np.zeros(plant.nx), -0.5)
    assert np.array_equal(a, a0)


def test_matrix_inputs_and_outputs_are_column_major_and_arguments_are_counted():
    X = ca.SX.sym("X", 2, 3)
    y = ca.SX.sym("y", 3)
    fn = ca.Function("f", [X, y], [X @ y, X.T * 2.0])
    b = Buffered(fn)
    Xv, yv = np.arange(6.0).reshape(2, 3), np.array([1.0, -2.0, 0.5])
    out = b(Xv, yv)
    assert isinstance(out, list) and len(out) == 2
    np.testing.assert_array_equal(out[0], Xv @ yv)
    np.testing.assert_array_equal(out[1].reshape(3, 2, order="F"), Xv.T * 2.0)
    with pytest.raises(TypeError, match="expected 2 arguments"):
        b(Xv)


def test_design_plants_and_steady_states_are_made_once_and_never_shared_with_a_copy():
    """``Plant.design_plant`` keeps one robust copy per order on the plant object, and an LTI plant keeps its
    rest states per position; a robust copy (made from the base's attributes) must not inherit either. Source:
    a fresh plant's own solve of ``A x + B u = 0`` at the same position."""
    from wb_ocp.plants import LinearWireBonder, NonlinearWireBonder

    base = LinearWireBonder()
    x_base = base.rest_state(0.2)
    assert base.design_plant(1) is base.design_plant(1) and base.design_plant(2) is not base.design_plant(1)
    r1 = base.design_plant(1)
    x1 = r1.rest_state(0.2)  # 6 states, not the base's remembered 4
    fresh = LinearWireBonder().robustified(1)
    assert x1.shape == (fresh.nx,) and x_base.shape == (base.nx,)
    np.testing.assert_array_equal(x1, fresh.rest_state(0.2))
    u = r1.hold_input(0.2)
    size = np.abs(r1.A) @ np.abs(x1) + np.abs(r1.B) * abs(u)  # each row's terms (omega^2 entries)
    assert np.all(np.abs(r1.A @ x1 + r1.B * u) <= 1e-12 * np.maximum(size, 1e-300))
    x1[0] = 99.0  # a caller changing the returned state does not change the memo
    assert r1.rest_state(0.2)[0] != 99.0
    nl = NonlinearWireBonder(amplifier_lag=True)
    assert nl.design_plant(2) is nl.design_plant(2) and nl.design_plant(2).nx == nl.robustified(2).nx
