"""The boundary-rate invariance test (dob_design.bounds.boundary_rate) against the independent
numpy closed loop of tests/reference_numpy.py: the identity for V_w', the sphere bound, the box
bound at seeded points, and the certified mu against the sampled limit."""

import dataclasses

import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.boundary_rate import BoundaryRate, boundary_rate_mu
from dob_design.lyapunov import error_lyapunov
from dob_design.quasi_steady_state import derive
from dob_design.theorems.sharp import SharpConstants

import reference_numpy as rn

# the paper's example at the sharp theorem's weight and level (reports/certificate.json)
W, L_W, KAPPA3, C_MM = 0.125, 0.4842010835748369, 86.72169471518757, 2.174027581422171
GAMMA = 170.0 * np.eye(2)


@pytest.fixture(scope="module")
def br():
    problem = dd.paper_problem(eps=0.1)
    qss = dataclasses.replace(derive(problem), fast_weight=W)
    return BoundaryRate(qss, error_lyapunov(problem.Kp, problem.Kd), L_W, 40.0, KAPPA3, C_MM,
                        max_boxes=20_000)


def vdot_reference(t, e, et, th, mu, P):
    """V_w' = 2 e' P_e e' + w eta~' (eta' - d/dt eta*) along the numpy closed loop (21)-(22)
    at one state: eta = eta*(t, e, theta) + eta~, xi = eta + Gamma dq / mu; d/dt eta* by
    central differences along (1, e')."""
    def state(tt, ee):
        qr, dqr, ddqr, _ = rn.qr(tt)
        return qr - ee[:2], dqr - ee[2:], ddqr

    q, dq, ddqr = state(t, e)
    star = rn.eta_star(t, q, dq, th=th)
    x = np.concatenate([q, dq, star + et + GAMMA @ dq / mu])
    xd = rn.rhs_dob(t, x, th=th, mu=mu, Gamma=GAMMA)
    ed = np.concatenate([rn.qr(t)[1] - dq, ddqr - xd[2:4]])
    eta_dot = xd[4:6] - GAMMA @ xd[2:4] / mu
    h = 1e-5
    (qp, dqp, _), (qm, dqm, _) = state(t + h, e + h * ed), state(t - h, e - h * ed)
    star_dot = (rn.eta_star(t + h, qp, dqp, th=th) - rn.eta_star(t - h, qm, dqm, th=th)) / (2 * h)
    return 2 * e @ P @ ed + W * et @ (eta_dot - star_dot)


def boundary_points(br, rng, L, H, count):
    """Seeded (t, e, theta) in the box [L, H] with e' P_e e < l_w (theta: box vertices and
    interior points) and their c = ||eta~|| on the boundary."""
    P = br.P
    t = rng.uniform(L[0], H[0], count)
    e = rng.uniform(L[1:, None], H[1:, None], (4, count))
    q = np.einsum("iN,ij,jN->N", e, P, e)
    keep = q < L_W
    lo, hi = br.k2.theta_lo, br.k2.theta_hi
    th = lo[:, None] + (hi - lo)[:, None] * rng.random((lo.size, count))
    vert = rng.random(count) < 0.6
    th[:, vert] = br.V[:, rng.integers(br.V.shape[1], size=vert.sum())]
    c = np.sqrt(np.maximum(2 * (L_W - q) / W, 0.0))
    return t[keep], e[:, keep], th[:, keep], c[keep]


def directions(br, t, e, th, c, rng, k=6):
    """Unit directions of eta~: the worst one of the quadratic in eta~ at mu = 1 (from a fine
    angle grid) and random ones."""
    ang = np.concatenate([[0.0], rng.uniform(0, 2 * np.pi, k - 1)])
    best, top = -np.inf, 0.0
    for a in np.linspace(0, 2 * np.pi, 73)[:-1]:
        u = np.array([np.cos(a), np.sin(a)])
        v = vdot_reference(t, e, c * u, th, 1.0, br.P)
        if v > best:
            best, top = v, a
    ang[0] = top
    return np.stack([np.cos(ang), np.sin(ang)], axis=1)


def test_vdot_identity_against_the_numpy_closed_loop(br):
    """V_w' = -||e||^2 + eta~' b - (w/mu) eta~' Gamma R eta~ - w eta~' H eta~ with b = 2 B' P_e e
    - w g, at seeded states and two values of mu."""
    rng = np.random.default_rng(3)
    t, e, th, c = boundary_points(br, rng, br.lo, br.hi, 40)
    assert t.size >= 8
    n = 2
    g, H, B = br.pieces(t[None], e, np.zeros((n, t.size)), th)
    from dob_design.bounds.arrays import map_stack
    H, B = map_stack(H, n, n), map_stack(B, n, n)
    for k in range(t.size):
        et = rng.normal(size=2)
        b = 2 * B[k].T @ (br.P @ e[:, k])[2:] - W * g[:, k]
        for mu in (0.3, 2.0):
            formula = (-e[:, k] @ e[:, k] + et @ b - (W / mu) * et @ GAMMA @ (-B[k]) @ et
                       - W * et @ H[k] @ et)
            ref = vdot_reference(t[k], e[:, k], et, th[:, k], mu, br.P)
            assert formula == pytest.approx(ref, rel=1e-6, abs=1e-6 * (1 + abs(ref)))


def test_sphere_bound_and_box_bound_against_the_closed_loop(br):
    """At seeded boundary points: V_w' <= w kappa3 c^2 (phi - 1/mu) (the numpy closed loop), and
    the box bound of each small box around a seeded point is at least phi at seeded points of
    the box; at mu just below 1 / (box bound), V_w' < 0 at every seeded boundary point of the
    box, in every direction tried."""
    rng = np.random.default_rng(5)
    t, e = br.samples(rng, 3000)
    vals, th = br.best_vertex(t, e, k=2)
    # point boxes: where the bound is closest to phi
    pts = np.concatenate([t[None], e])
    assert np.all(br.upper(pts, pts) >= vals)
    top = np.argsort(-vals)[:6]
    width = br.hi - br.lo
    checked = 0
    for k, rel in zip(top, (1e-4, 1e-3, 1e-3, 3e-3, 1e-2, 1e-2)):
        C = np.concatenate([[t[k]], e[:, k]])
        L, H = C - rel * width, C + rel * width
        ub = br.upper(L[:, None], H[:, None])[0]
        assert ub >= vals[k]
        ts, es, ths, cs = boundary_points(br, rng, L, H, 60)
        phis = br.point_values(ts, es, ths)
        assert np.all(phis <= ub)
        assert np.isfinite(ub) and ub > 0
        mu = 0.999 / ub
        for j in range(0, ts.size, 6):
            if cs[j] <= 0:
                continue
            for u in directions(br, ts[j], es[:, j], ths[:, j], cs[j], rng, k=3):
                v = vdot_reference(ts[j], es[:, j], cs[j] * u, ths[:, j], mu, br.P)
                assert v <= W * KAPPA3 * cs[j] ** 2 * (phis[j] - 1 / mu) + 1e-9
                assert v < 0
                checked += 1
    assert checked > 30


def test_certified_mu_lies_below_the_sampled_limit(br):
    """The certified mu (a small budget) is at most 1 / (the largest phi attained) and at most
    the mu at which the exact V_w' of the numpy closed loop first reaches 0 at seeded
    boundary points (V_w' = A - Q / mu, Q > 0: the limit Q / A)."""
    res = boundary_rate_mu(br, np.random.default_rng(0), samples=2000, max_boxes=20_000)
    assert res.mu is not None and res.phi_upper >= res.phi_sampled > 0
    assert res.mu * res.phi_upper < 1
    rng = np.random.default_rng(11)
    t, e, th, c = boundary_points(br, rng, br.lo, br.hi, 200)
    limit = np.inf
    for j in range(0, t.size, 4):
        for u in directions(br, t[j], e[:, j], th[:, j], c[j], rng, k=2):
            v1 = vdot_reference(t[j], e[:, j], c[j] * u, th[:, j], 1.0, br.P)
            v2 = vdot_reference(t[j], e[:, j], c[j] * u, th[:, j], 0.5, br.P)
            Q = v1 - v2                 # V(1) - V(1/2) = Q (2 - 1)
            A = v1 + Q
            assert Q > 0
            if A > 0:
                limit = min(limit, Q / A)
    assert np.isfinite(limit) and res.mu <= limit


PAPER = SharpConstants(kappa1=1.9596, kappa3=86.72, kappa2_w=26.72, b=2.174, gamma1=0.54517,
                       gamma2=0.67392, w=0.125, lam=0.379826, lambda_max=1.316391,
                       l_w=L_W, K=((1e-2, 3.4), (1.0, 26.0)), lambda_min=0.308609)


def test_the_larger_invariance_mu_decides():
    base = PAPER.invariance
    assert base["decided"] == "direct" and base["boundary_rate"] is None
    up = dataclasses.replace(PAPER, boundary={"mu": 2 * base["mu"]}).invariance
    assert up["decided"] == "boundary rate" and up["mu"] == 2 * base["mu"]
    assert up["direct"] == base["direct"] and up["young"] == base["young"]
    low = dataclasses.replace(PAPER, boundary={"mu": 0.5 * base["mu"]}).invariance
    assert low["decided"] == "direct" and low["mu"] == base["mu"]
    assert low["boundary_rate"] == 0.5 * base["mu"]


def test_evidence_runs_the_test_at_the_certified_constants_only_when_asked():
    from dob_design.errors import InputError
    from dob_design.evidence import Evidence
    from dob_design.settings import Settings

    with pytest.raises(InputError, match="boundary_boxes"):
        Settings(boundary_boxes=-1)
    problem = dd.paper_problem(eps=0.1)
    assert Evidence(problem, Settings.small()).boundary_rate(W) is None   # off by default
    ev = Evidence(problem, Settings.small(boundary_boxes=20_000, boundary_samples=500))
    rec = ev.boundary_rate(W)
    assert rec["w"] == W and rec["verified_by_verify"] is False
    assert rec["boxes"] >= 20_000 and rec["mu"] is not None
    assert rec["mu"] * rec["phi_upper"] < 1 and rec["phi_upper"] >= rec["phi_sampled"]
    assert ev.boundary_rate(W) is rec                                     # computed once


def test_the_rho_grid_reaches_above_rho_1_of_the_invariant_mu():
    from dob_design.theorems.sharp import RHO_NEAR_EPS, RHO_STEP, rho_grid
    base = rho_grid(0.1, 0.545, 2.174)
    r = 0.1 / (0.545 * 2.174)
    assert rho_grid(0.1, 0.545, 2.174, rho_top=0.5 * r) == base      # inside: unchanged
    top = 1.4 * RHO_NEAR_EPS[-1] * r
    ext = rho_grid(0.1, 0.545, 2.174, rho_top=top)
    extra = [x for x in ext if x not in base]
    assert extra and max(extra) > top and sorted(extra)[-2] <= top  # the first one above it
    assert all(b / a == pytest.approx(RHO_STEP) for a, b in zip([RHO_NEAR_EPS[-2] * r]
                                                                + extra, extra))
    assert min(extra) < RHO_NEAR_EPS[-1] * r       # the gap below 3 rho_eps is filled too
