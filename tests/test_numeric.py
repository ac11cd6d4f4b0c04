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
