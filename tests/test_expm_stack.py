"""wb_ocp.plants.expm.expm_stack, the batched matrix exponential of the LTI arcs and the switching function,
against scipy.linalg.expm (Pade 13 with scaling and squaring: an independent algorithm)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.linalg import expm

from wb_ocp.plants.expm import expm_stack


@pytest.mark.parametrize("n", [2, 5, 11])
def test_expm_stack_equals_scipy_on_random_matrices_and_steps(n) -> None:
    # random matrices (eigenvalues with both signs of real part), steps from 1e-6 to 3 in units of 1/|M|_1:
    # from no squaring to a dozen. Tolerance: the Taylor truncation is 0.5^13 / 13! ~ 2e-14 of the scaled
    # norm; the squarings amplify rounding to ~1e-12 of the largest entry at 12 squarings
    rng = np.random.default_rng(n)
    for _ in range(5):
        M = rng.normal(size=(n, n))
        d = np.concatenate([[0.0], 10.0 ** rng.uniform(-6, 0.5, 7)]) / np.abs(M).sum(axis=0).max()
        got = expm_stack(M, d)
        assert got.shape == (d.size, n, n)
        for E, dj in zip(got, d):
            want = expm(M * dj)
            np.testing.assert_allclose(E, want, rtol=0, atol=1e-12 * np.abs(want).max())


def test_expm_stack_of_a_lightly_damped_oscillator_is_the_closed_form() -> None:
    # x'' + 2 z w x' + w^2 x = 0 at 660 Hz, z = 0.02, over 0 .. 5 periods: exp(A t) in closed form
    # (x(t) = e^(-z w t) (cos(wd t) + z w / wd sin(wd t)) from x = 1, x' = 0: the (0, 0) entry, also that of
    # exp(A^T t)). Unbalanced, the w^2 entry sets the squarings (up to 19 here) and their rounding: 1e-10; balanced
    # as the switching function's costate steps are (switching._costate_steps): 1e-12
    from wb_ocp.front_ends.bang_bang.switching import _costate_steps

    w, z = 2 * np.pi * 660.0, 0.02
    A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    wd = w * np.sqrt(1 - z * z)
    t = np.linspace(0.0, 5 / 660.0, 23)
    x = np.exp(-z * w * t) * (np.cos(wd * t) + z * w / wd * np.sin(wd * t))
    np.testing.assert_allclose(expm_stack(A, t)[:, 0, 0], x, rtol=0, atol=1e-10)
    np.testing.assert_allclose(_costate_steps(A, t)[:, 0, 0], x, rtol=0, atol=1e-12)
