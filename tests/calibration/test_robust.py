"""Robust kernels: IRLS weights are ρ'(r)/r of the costs."""

from __future__ import annotations

import numpy as np
import pytest

from toolkit.calibration import robust


@pytest.mark.parametrize("kernel", ["none", "cauchy", "huber"])
def test_weights_are_derivative_over_r(kernel):
    r = np.linspace(0.001, 0.5, 200)
    h = 1e-7
    drho = (robust.cost(r + h, kernel, 0.05) - robust.cost(r - h, kernel, 0.05)) / (2 * h)
    np.testing.assert_allclose(robust.weights(r, kernel, 0.05), drho / r, rtol=1e-5, atol=1e-8)


def test_kernel_shapes():
    r = np.array([0.0, 0.05, 1.0])
    assert robust.weights(r, "cauchy", 0.05).tolist() == pytest.approx([1.0, 0.5, 1 / 401])
    assert robust.weights(r, "huber", 0.05).tolist() == pytest.approx([1.0, 1.0, 0.05])
    with pytest.raises(ValueError):
        robust.weights(r, "tukey", 1.0)
