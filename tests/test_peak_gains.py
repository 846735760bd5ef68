"""Certified peak-to-peak gains of the nominal error loop against independent integrals."""

import math

import numpy as np
import pytest
from scipy.integrate import quad
from scipy.linalg import expm

from dob_design.lyapunov import error_lyapunov, peak_gains


def test_decoupled_loop_matches_the_closed_forms():
    """Kp = Kd = 2 I: H1 = exp(-t) sin t I, H2 = exp(-t)(cos t - sin t) I."""
    g = peak_gains(error_lyapunov(2 * np.eye(2), 2 * np.eye(2)))
    gamma1 = 1 / math.tanh(math.pi / 2) / 2  # integral of exp(-t) |sin t|
    gamma2 = quad(lambda t: math.exp(-t) * abs(math.cos(t) - math.sin(t)), 0, 80,
                  limit=2000, points=[math.pi / 4 + k * math.pi for k in range(25)])[0]
    assert gamma1 <= g.gamma1 <= gamma1 * (1 + 5e-4)
    assert gamma2 <= g.gamma2 <= gamma2 * (1 + 5e-4)
    assert g.tail <= 1e-10 and g.quadrature > 0


def test_coupled_gains_bound_an_independent_quadrature():
    """Non-diagonal Kp, Kd: the certified gains lie above a fine independent quadrature of
    ||H_i(t)|| (expm at each point) and within 0.1 % of it."""
    Kp = np.array([[4.0, 1.0], [1.0, 3.0]])
    Kd = np.array([[3.0, 0.5], [0.5, 2.5]])
    ly = error_lyapunov(Kp, Kd)
    g = peak_gains(ly)
    A = ly.A_e
    B = np.vstack([np.zeros((2, 2)), np.eye(2)])

    def norm_h(t, rows):
        return np.linalg.norm((expm(A * t) @ B)[rows], 2)

    ref = [quad(norm_h, 0, 40, args=(slice(r, r + 2),), limit=500)[0] for r in (0, 2)]
    assert ref[0] <= g.gamma1 <= ref[0] * 1.001
    assert ref[1] <= g.gamma2 <= ref[1] * 1.001


def test_a_coarser_grid_gives_a_larger_but_still_valid_bound():
    ly = error_lyapunov(2 * np.eye(2), 2 * np.eye(2))
    fine, coarse = peak_gains(ly, step=2e-4), peak_gains(ly, step=2e-2)
    assert coarse.gamma1 > fine.gamma1 and coarse.gamma2 > fine.gamma2
    assert coarse.quadrature > fine.quadrature
    assert fine.gamma1 == pytest.approx(0.5451657, rel=5e-4)
