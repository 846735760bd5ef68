"""Symbolic proofs on CasADi graphs: affinity in a variable, and the structure
d/dt eta* = g + H eta~ with H = D (-M^-1 M_bar) proved for the package's derivations; each proof
is falsified numerically at seeded points, and graphs that are not affine are refused."""

import casadi as ca
import numpy as np
import pytest

from dob_design.problem import paper_problem
from dob_design.quasi_steady_state import prove_h_factor, derive, derive_full
from dob_design.rigorous.symbolic import prove_affine

x, y = ca.SX.sym("x", 2), ca.SX.sym("y", 2)


def test_affine_expressions_are_proved_and_the_identity_holds_numerically(rng):
    f = ca.vertcat(ca.sin(y[0]) * x[0] + x[1] / (1 + y[1] ** 2) + ca.exp(y[0]),
                   ca.sqrt(2 + y[1]) * (x[0] - 3 * x[1]) / ca.cos(y[0]))
    proof = prove_affine(f, x, "f", "x")
    assert proof.proved and "f affine in x" in proof.method
    F = ca.Function("F", [x, y], [f, ca.jacobian(f, x)])
    for _ in range(20):
        xx, yy = rng.normal(size=2) * 10, rng.uniform(-1, 1, 2)
        v, J = (np.array(a) for a in F(xx, yy))
        v0 = np.array(F(np.zeros(2), yy)[0])
        np.testing.assert_allclose(v, v0 + J @ xx[:, None], rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("expr, why", [
    (x[0] * x[1], "depends on x"),
    (y[0] / (x[0] + 2), "depends on x"),
    (ca.fabs(x[0]) + y[0], "non-smooth"),          # derivative sign(x): piecewise
    (ca.floor(x[0]) + x[1], "non-smooth"),         # CasADi's derivative 0: not affine
    (ca.if_else(x[0] > 0, x[0], 2 * x[0]), "non-smooth"),
    ((x[0] + 1) ** 2 - x[0] ** 2 - 2 * x[0], "depends on x"),  # = 1, not structurally: refused
])
def test_graphs_that_are_not_proved_affine_are_refused(expr, why):
    proof = prove_affine(expr, x, "f", "x")
    assert not proof.proved and why in proof.method


def test_a_non_symbolic_variable_is_refused():
    with pytest.raises(ValueError):
        prove_affine(x[0] * y[0], 2 * x)


@pytest.fixture(scope="module")
def qss():
    return derive(paper_problem(gamma=np.array([[170.0, 20.0], [20.0, 120.0]])))


def test_the_simplified_dob_identities_are_proved(qss, rng):
    """The proofs are recorded, and H = D (-M^-1 M_bar) holds at seeded points (numpy)."""
    assert len(qss.proofs) == 3 and qss.h_factor_proved
    n, model = 2, qss.problem.model
    D = ca.jacobian(qss.eta_star_closed, qss.e)[:, n:]
    q = qss.problem.reference.derivatives[0] - qss.e[:n]
    Mx, Mb = model.M(q, qss.theta), model.M(q, ca.DM(model.theta_nominal))
    f = ca.Function("f", [qss.t, qss.e, qss.theta], [qss.H, D, Mx, Mb])
    lo, hi = model.theta_box.T
    for _ in range(20):
        H, Dv, M, M_bar = (np.array(a) for a in f(rng.uniform(0, 40), rng.normal(size=4),
                                                 lo + (hi - lo) * rng.random(6)))
        np.testing.assert_allclose(H, -Dv @ np.linalg.solve(M, M_bar), rtol=1e-10, atol=1e-10)


def test_the_full_dob_blocks_are_proved():
    full = derive_full(paper_problem())
    for which in (0, 1):
        b = full.block(2.0, which)
        assert b.h_factor_proved and any("affine in psi2" in p for p in b.proofs)


def test_a_law_whose_torque_is_not_m_bar_in_the_state_is_not_factored(qss):
    """prove_h_factor refuses tau = 2 M_bar xi (d tau/d xi != M_bar) and e1' depending on eta~."""
    n = 2
    w = ca.SX.sym("w", n)
    q = qss.problem.reference.derivatives[0] - qss.e[:n]
    model = qss.problem.model
    loop = {"M": model.M(q, qss.theta), "M_bar": model.M(q, ca.DM(model.theta_nominal)),
            "N": ca.SX.zeros(n), "tau_d": ca.SX.zeros(n)}
    assert prove_h_factor(ca.mtimes(loop["M_bar"], w), w, loop, qss.e[n:], w)
    assert not prove_h_factor(2 * ca.mtimes(loop["M_bar"], w), w, loop, qss.e[n:], w)
    assert not prove_h_factor(ca.mtimes(loop["M_bar"], w), w, loop, qss.e[n:] + w, w)
