"""Model identities: M = M' > 0, dM/dt - 2C skew, generic Lagrangian path against closed forms."""

import casadi as ca
import numpy as np
import pytest

from dob_design.errors import InputError
from dob_design.model import inertial_parameters, paper_two_link, planar_chain


def random_theta(model, rng):
    lo, hi = model.theta_box.T
    return lo + (hi - lo) * rng.random(model.n_theta)


def three_link():
    return planar_chain([2.0, 1.5, 1.0], [1.0, 0.8, 0.6], [0.5, 0.4, 0.3], [0.2, 0.1, 0.05])


@pytest.mark.parametrize("factory", [paper_two_link, three_link])
def test_inertia_symmetric_positive_definite(factory, rng):
    model = factory()
    for _ in range(200):
        q = rng.uniform(-np.pi, np.pi, model.n)
        M = np.array(model.M(q, random_theta(model, rng)))
        assert np.array_equal(M, M.T)
        assert np.linalg.eigvalsh(M)[0] > 0


def skew_defect(model, q, dq, th, h=1e-6):
    """max |S + S'| with S = dM/dt - 2C; dM/dt by a central difference along dq."""
    Mdot = (np.array(model.M(q + h * dq, th)) - np.array(model.M(q - h * dq, th))) / (2 * h)
    S = Mdot - 2 * np.array(model.C(q, dq, th))
    return np.abs(S + S.T).max() / (1 + np.abs(Mdot).max())


def test_Mdot_minus_2C_is_skew_for_planar_chain(rng):
    model = three_link()
    for _ in range(50):
        q, dq = rng.uniform(-np.pi, np.pi, 3), rng.normal(size=3)
        assert skew_defect(model, q, dq, random_theta(model, rng)) < 1e-7


def test_paper_arm_is_skew_only_when_b_equals_a2(rng):
    # The paper's parametrisation keeps b apart from a2; physically b = a2. Table 1 has
    # b = 3.5 != a2 = 3, so dM/dt = C + C' (Remark 1) fails for the paper's own numbers.
    model = paper_two_link()
    for _ in range(50):
        q, dq = rng.uniform(-np.pi, np.pi, 2), rng.normal(size=2)
        th = random_theta(model, rng)
        th[3] = th[1]
        assert skew_defect(model, q, dq, th) < 1e-7
    q, dq = np.array([0.3, 1.1]), np.array([0.5, -0.7])
    assert skew_defect(model, q, dq, model.theta_nominal) > 0.1


def test_two_link_chain_matches_paper_closed_form(rng):
    m, length, lc, inertia = [2.0, 1.5], [1.0, 0.8], [0.5, 0.4], [0.2, 0.1]
    chain = planar_chain(m, length, lc, inertia)
    paper = paper_two_link()
    m1, h1, J1, m2, h2, J2 = inertial_parameters(m, lc, inertia)
    l1, g = length[0], 9.81
    mapped = [J1 + J2 + m2 * l1**2, l1 * h2, J2, l1 * h2, g * (h1 + m2 * l1), g * h2]
    for _ in range(50):
        q = rng.uniform(-np.pi, np.pi, 2)
        dq = rng.normal(size=2)
        th = chain.theta_nominal
        for f_chain, f_paper, args in ((chain.M, paper.M, (q,)), (chain.C, paper.C, (q, dq)),
                                       (chain.G, paper.G, (q,))):
            np.testing.assert_allclose(np.array(f_chain(*args, th)),
                                       np.array(f_paper(*args, mapped)), rtol=1e-12, atol=1e-12)


def test_planar_chain_matches_numpy_reference(rng):
    from reference_numpy import planar_C, planar_G, planar_M

    m, length, lc, inertia = [2.0, 1.5, 1.0], [1.0, 0.8, 0.6], [0.5, 0.4, 0.3], [0.2, 0.1, 0.05]
    chain = planar_chain(m, length, lc, inertia)
    th = chain.theta_nominal
    for _ in range(30):
        q = rng.uniform(-np.pi, np.pi, 3)
        dq = rng.normal(size=3)
        np.testing.assert_allclose(np.array(chain.M(q, th)), planar_M(q, m, length, lc, inertia),
                                   rtol=1e-10, atol=1e-12)
        np.testing.assert_allclose(np.array(chain.G(q, th)).ravel(),
                                   planar_G(q, m, length, lc, inertia), rtol=1e-10, atol=1e-10)
        np.testing.assert_allclose(np.array(chain.C(q, dq, th)),
                                   planar_C(q, dq, m, length, lc, inertia), rtol=1e-6, atol=1e-6)


def test_planar_dynamics_linear_in_theta():
    model = three_link()
    for expr in (model.M_expr, model.N_expr()):
        hess = ca.jacobian(ca.jacobian(ca.vec(expr), model.theta), model.theta)
        assert hess.nnz() == 0 or float(ca.norm_inf(ca.evalf(hess))) == 0.0


def test_box_vertices_and_parameters(paper_model):
    V = paper_model.box_vertices()
    assert V.shape == (64, 6)
    assert np.all(V.min(axis=0) == paper_model.theta_box[:, 0])
    np.testing.assert_array_equal(paper_model.parameters("actual"), [17, 2.65, 4.25, 4, 6, 2.875])
    with pytest.raises(InputError, match="plant"):
        paper_model.parameters([1.0, 2.0])


def test_bad_box_is_rejected(paper_model):
    box = paper_model.theta_box.copy()
    box[0] = [15.5, 16.0]  # nominal 15 outside
    with pytest.raises(InputError, match=r"theta_nominal\.a1"):
        paper_model.with_box(box)
    box[0] = [16.0, 15.0]
    with pytest.raises(InputError, match="min 16 is greater than max 15"):
        paper_model.with_box(box)


def test_planar_chain_rejects_nonpositive_mass():
    with pytest.raises(InputError, match="masses"):
        planar_chain([1.0, -1.0], [1, 1], [0.5, 0.5], [0.1, 0.1])
