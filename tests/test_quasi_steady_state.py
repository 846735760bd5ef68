"""The symbolic quasi-steady state against closed forms, finite differences and the loop."""

import casadi as ca
import numpy as np
import pytest

from dob_design.problem import paper_problem
from dob_design.quasi_steady_state import derive


@pytest.fixture(scope="module")
def qss():
    return derive(paper_problem(gamma=np.array([[170.0, 20.0], [20.0, 120.0]])))


def random_point(qss, rng):
    model = qss.problem.model
    lo, hi = model.theta_box.T
    return (rng.uniform(0, 40), rng.normal(size=4) * 0.5, rng.normal(size=2),
            lo + (hi - lo) * rng.random(6))


def val(f, *args):
    return np.array(f(*args)).ravel()


def test_fast_dynamics_do_not_depend_on_mu(qss, rng):
    # F was obtained by cancelling 1/mu terms; rebuild mu * d/dt eta at other mu from the loop.
    from dob_design.controller import SimplifiedDOB
    from dob_design.quasi_steady_state import loop_symbols

    p = qss.problem
    xi = ca.SX.sym("xi", 2)
    syms, x = loop_symbols(p, qss.e, xi)
    F = ca.Function("F", [qss.t, qss.e, qss.eta, qss.theta], [qss.F])
    for mu in (1e-3, 0.1, 7.0):
        law = SimplifiedDOB(Kp=p.Kp, Kd=p.Kd, mu=mu, gamma=p.gamma).law(syms)
        ddq = ca.solve(x["M"], law.tau + x["tau_d"] - x["N"])
        expr = ca.substitute(mu * law.xc_dot - ca.mtimes(p.gamma, ddq), xi,
                             qss.eta + ca.mtimes(p.gamma, x["dq"]) / mu)
        Fmu = ca.Function("Fmu", [qss.t, qss.e, qss.eta, qss.theta], [expr])
        for _ in range(5):
            t, e, eta, th = random_point(qss, rng)
            a, b = val(F, t, e, eta, th), val(Fmu, t, e, eta, th)
            np.testing.assert_allclose(a, b, rtol=1e-6, atol=1e-6 * (1 + np.abs(a).max()))


def test_closed_form_24_matches_derivation(qss, rng):
    f1, f2 = qss.function("eta_star"), qss.function("eta_star_closed")
    for _ in range(50):
        t, e, eta, th = random_point(qss, rng)
        np.testing.assert_allclose(val(f1, t, e, eta, th), val(f2, t, e, eta, th),
                                   rtol=1e-10, atol=1e-10)


def test_eta_star_is_the_equilibrium(qss, rng):
    F = qss.function("F")
    es = qss.function("eta_star")
    for _ in range(20):
        t, e, eta, th = random_point(qss, rng)
        assert np.abs(val(F, t, e, val(es, t, e, eta, th), th)).max() < 1e-9


def test_nominal_loop_recovered_at_eta_tilde_zero(qss, rng):
    f = qss.function("e_dot")
    Kp, Kd = qss.problem.Kp, qss.problem.Kd
    for _ in range(50):
        t, e, eta, th = random_point(qss, rng)
        ed = val(f, t, e, np.zeros(2), th)
        np.testing.assert_allclose(ed[:2], e[2:], atol=1e-12)
        np.testing.assert_allclose(ed[2:], -Kp @ e[:2] - Kd @ e[2:], atol=1e-9)


def test_eta_star_dot_matches_finite_difference_along_loop(qss, rng):
    es, ed, fd = (qss.function(k) for k in ("eta_star_closed", "e_dot", "eta_star_dot"))
    h = 1e-6
    for _ in range(20):
        t, e, eta, th = random_point(qss, rng)
        edot = val(ed, t, e, eta, th)
        num = (val(es, t + h, e + h * edot, eta, th) - val(es, t - h, e - h * edot, eta, th)) / (2 * h)
        np.testing.assert_allclose(val(fd, t, e, eta, th), num, rtol=1e-5, atol=1e-5)


def test_structure_g_plus_H_eta_tilde(qss, rng):
    fd, g, H = (qss.function(k) for k in ("eta_star_dot", "g", "H"))
    for _ in range(20):
        t, e, eta, th = random_point(qss, rng)
        Hm = np.array(H(t, e, eta, th))
        np.testing.assert_allclose(val(fd, t, e, eta, th), val(g, t, e, eta, th) + Hm @ eta,
                                   rtol=1e-9, atol=1e-9)
    assert not ca.depends_on(ca.jacobian(qss.g, qss.theta), qss.theta)


def test_matches_independent_numpy_eta_star(rng):
    import reference_numpy as ref

    q = derive(paper_problem())
    f = q.function("eta_star_closed")
    for _ in range(20):
        t, e, eta, th = random_point(q, rng)
        qr, dqr, _, _ = ref.qr(t)
        want = ref.eta_star(t, qr - e[:2], dqr - e[2:], th=th)
        np.testing.assert_allclose(val(f, t, e, eta, th), want, rtol=1e-9, atol=1e-9)
