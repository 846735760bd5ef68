"""The second-order forms of the rigorous layer (dob_design/rigorous/affine.py
``segment_forms``) against the function itself at seeded points: every point of a box lies in
its form, and the remainder is of third order in the width where an affine form's is of
second order."""

import casadi as ca
import numpy as np

from dob_design.rigorous.affine import AffineFunction, box_form_inputs, segment_forms


def _functions():
    x = ca.SX.sym("x", 3)
    f = ca.vertcat(ca.sin(x[0]) * ca.cos(x[1] - x[2]) + x[0] * x[1] ** 2,
                   ca.cos(x[0] + x[1]) * ca.sin(x[2]) / (2 + ca.sin(x[1])),
                   ca.sqrt(3 + ca.cos(x[0] * x[2])))
    J = ca.densify(ca.vertcat(*[ca.jacobian(f, x[i]) for i in range(3)]))  # block i: df/dx_i
    value = AffineFunction(ca.Function("f", [x], [f]), use_c=False)
    jac = AffineFunction(ca.Function("J", [x], [J]), use_c=False)
    return ca.Function("fx", [x], [f]), value, jac


def test_every_point_of_the_box_lies_in_its_second_order_form():
    fx, value, jac = _functions()
    rng = np.random.default_rng(4)
    for h in (1e-3, 0.05, 0.3):
        C0 = rng.uniform(-2, 2, (3, 30))
        C, R = box_form_inputs(C0 - h, C0 + h)
        f0, lin, quad, rem = segment_forms(value, jac, C, R)
        assert np.all(np.isfinite(rem)) and np.all(rem >= 0)
        for j in range(C.shape[1]):
            eps = rng.uniform(-1, 1, (3, 300))
            eps[:, :8] = np.sign(eps[:, :8])                      # vertices
            y = np.array(fx.map(300)(C[:, j:j + 1] + R[:, j:j + 1] * eps))
            form = (f0[:, j:j + 1] + lin[:, :, j] @ eps
                    + np.einsum("mik,iN,kN->mN", quad[:, :, :, j], eps, eps))
            assert np.all(np.abs(y - form) <= rem[:, j:j + 1])


def test_the_remainder_is_of_third_order_and_below_the_affine_forms():
    _, value, jac = _functions()
    C0 = np.random.default_rng(5).uniform(-2, 2, (3, 50))
    rems, affine = [], []
    for h in (0.04, 0.02):
        C, R = box_form_inputs(C0 - h, C0 + h)
        rems.append(segment_forms(value, jac, C, R)[3])
        affine.append(value.forms(C, R)[2])
    assert np.median(rems[1] / affine[1]) < 0.2   # 0.069 measured (0.14 at h = 0.04)
    ratio = np.median(rems[0] / rems[1])          # 8 for a third-order term
    assert 6 < ratio < 10, ratio
    assert np.median(affine[0] / affine[1]) < 4.5  # the affine form's: second order
