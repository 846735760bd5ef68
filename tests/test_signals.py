"""Signals: symbolic derivatives against finite differences, periods, bounds."""

import numpy as np
import pytest

from dob_design.signals import (common_period, constant_disturbance, paper_disturbance,
                                paper_reference, sum_of_sinusoids)


@pytest.mark.parametrize("signal", [paper_reference(), paper_disturbance()])
def test_derivatives_match_finite_differences(signal, rng):
    h = 1e-5
    for t in rng.uniform(0, 40, 20):
        vals = signal(t)
        for k in range(1, signal.order + 1):
            fd = (signal(t + h)[k - 1] - signal(t - h)[k - 1]) / (2 * h)
            np.testing.assert_allclose(vals[k], fd, atol=1e-6 * (1 + np.abs(fd).max()))


def test_paper_signals_values():
    qr, dqr, ddqr, d3 = paper_reference()(0.0)
    np.testing.assert_allclose(qr, [0.0, np.pi / 12 + np.pi / 6])
    np.testing.assert_allclose(dqr, [np.pi / 6 * np.pi / 5, 0.0], atol=1e-15)
    tau, dtau = paper_disturbance()(1.0)
    np.testing.assert_allclose(tau, [1.5 * np.sin(np.pi / 20) + 2.0, -1.5], atol=1e-12)


def test_periods():
    assert paper_reference().period == pytest.approx(10.0)
    assert paper_disturbance().period == pytest.approx(40.0)
    assert common_period([np.pi / 5, np.pi / 20, np.pi / 2, np.pi]) == pytest.approx(40.0)
    assert common_period([1.0, np.sqrt(2)]) is None
    assert constant_disturbance().period == 0.0


def test_period_is_a_period(rng):
    s = paper_disturbance()
    for t in rng.uniform(0, 40, 10):
        np.testing.assert_allclose(s(t)[0], s(t + s.period)[0], atol=1e-10)


def test_amplitude_bounds_hold(rng):
    s = sum_of_sinusoids("x", 2, [(0, 1.0, 2.0), (0, 0.5, 3.0, 0.3), (1, 2.0, 1.0)],
                        offset=[0.1, -0.2])
    bounds = s.amplitude_bounds()
    vals = s.evaluate(rng.uniform(0, 100, 500))
    for k, v in enumerate(vals):
        assert np.linalg.norm(v, axis=0).max() <= bounds[k] + 1e-12
