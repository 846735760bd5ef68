"""The direction-aware ultimate bound (docs/method.md section 6): each identity and inequality
against an independent evaluation of the exact closed loop (tests/reference_numpy.py, finite
differences along its vector field), the certified bounds against dense sampling, and the
final bound against simulation."""

import json
from pathlib import Path

import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.second_order import QUANTITIES, SecondOrder, s_rho_box
from dob_design.quasi_steady_state import derive
from dob_design.simulation import simulate
from dob_design.theorems.direction import DirectionConstants, eps_direction, split_at
from dob_design.theorems.sharp import SharpConstants, eps_sharp

import reference_numpy as ref

GAMMA = 170.0
KP = KD = 2.0 * np.eye(2)


@pytest.fixture(scope="module")
def qss():
    return derive(dd.paper_problem(eps=0.1))


@pytest.fixture(scope="module")
def second(qss):
    return SecondOrder(qss, 40.0)


def _state(rng, mu, th):
    """A seeded state (t, q, dq, xi) near the reference with a moderate observer error."""
    t = rng.uniform(0, 40)
    r, dr, _, _ = ref.qr(t)
    q, dq = r - rng.normal(scale=0.05, size=2), dr - rng.normal(scale=0.05, size=2)
    eta = ref.eta_star(t, q, dq, th=th) + rng.normal(scale=0.2, size=2)
    return t, np.concatenate([q, dq, eta + GAMMA * dq / mu])


def _along(phi, t, x, f, h):
    """d/ds phi(t + s, x + s f) at s = 0 (five-point central difference)."""
    c = [1 / 12, -2 / 3, 2 / 3, -1 / 12]
    return sum(ck * phi(t + s * h, x + s * h * f) for ck, s in zip(c, (-2, -1, 1, 2))) / h


def _np_terms(t, x, th, mu):
    """Independent numpy values at a state: f = x', eta, eta~, eta', u, R."""
    kw = dict(th=th, mu=mu, Gamma=GAMMA)
    f = ref.rhs_dob(t, x, **kw)
    q, dq, xi = x[:2], x[2:4], x[4:]
    eta = xi - GAMMA * dq / mu
    tilde = eta - ref.eta_star(t, q, dq, th=th)
    eta_dot = f[4:] - GAMMA * f[2:4] / mu
    r, dr, ddr, _ = ref.qr(t)
    e1, e2 = r - q, dr - dq
    u = (ddr - f[2:4]) + KP @ e1 + KD @ e2          # e2' = -Kp e1 - Kd e2 + u
    R = np.linalg.solve(ref.M2(q, th), ref.M2(q, ref.THETA_NOMINAL))
    return dict(f=f, eta=eta, tilde=tilde, eta_dot=eta_dot, u=u, R=R, e=np.r_[e1, e2])


def test_the_error_loop_input_is_mu_gamma_inverse_eta_dot():
    """u = -R eta~ = mu Gamma^-1 eta' at seeded states of the exact loop (numpy only)."""
    rng = np.random.default_rng(11)
    for k in range(20):
        th = ref.THETA_MIN + (ref.THETA_MAX - ref.THETA_MIN) * rng.random(6)
        mu = 10.0 ** rng.uniform(-3, 0)
        t, x = _state(rng, mu, th)
        v = _np_terms(t, x, th, mu)
        scale = np.abs(v["u"]).max() + 1e-12
        assert np.allclose(v["u"], -v["R"] @ v["tilde"], atol=1e-9 * scale + 1e-10)
        assert np.allclose(v["u"], mu * v["eta_dot"] / GAMMA, atol=1e-7 * scale + 1e-9)


def test_observer_acceleration_matches_the_exact_loop(second):
    """mu nu' = -(Gamma R + mu H) nu - Gamma R' eta~ - mu J, nu = eta~': nu and nu' by finite
    differences of the numpy loop along its own vector field, R', J, H from the package's graph
    (second_order_expressions); seeded states, random plants of the box, several mu."""
    rng = np.random.default_rng(5)
    for k in range(8):
        th = ref.THETA_MIN + (ref.THETA_MAX - ref.THETA_MIN) * rng.random(6)
        mu = rng.uniform(0.2, 1.0)
        t, x = _state(rng, mu, th)
        kw = dict(th=th, mu=mu, Gamma=GAMMA)

        def tilde(s, y):
            return (y[4:] - GAMMA * y[2:4] / mu) - ref.eta_star(s, y[:2], y[2:4], th=th)

        def nu(s, y):
            return _along(tilde, s, y, ref.rhs_dob(s, y, **kw), 1e-4)

        f = ref.rhs_dob(t, x, **kw)
        v = _np_terms(t, x, th, mu)
        nu0 = nu(t, x)
        nu_dot = _along(nu, t, x, f, 2e-3)
        z = np.r_[t, v["e"], v["tilde"], th][:, None]
        V = second.values(z)
        Rdot = second.block(V, "Rdot").reshape(2, 2, order="F")
        H = second.block(V, "H").reshape(2, 2, order="F")
        J = second.block(V, "J").ravel()
        rhs = -(GAMMA * v["R"] + mu * H) @ nu0 - GAMMA * Rdot @ v["tilde"] - mu * J
        scale = np.abs(GAMMA * v["R"] @ nu0).max() + np.abs(mu * nu_dot).max()
        # the finite differences agree to ~1e-11 relative; the terms with R' and J are at
        # least 1e-6 of the scale here, so an error in either would show
        assert np.abs(GAMMA * Rdot @ v["tilde"]).max() > 1e-7 * scale
        assert np.abs(mu * J).max() > 1e-6 * scale
        assert np.allclose(mu * nu_dot, rhs, rtol=0, atol=1e-9 * scale), (k, mu * nu_dot, rhs)
        # d/dt eta* of the package equals the numpy derivative along the loop
        star = lambda s, y: ref.eta_star(s, y[:2], y[2:4], th=th)  # noqa: E731
        sd = second.block(V, "eta_star_dot").ravel()
        assert np.allclose(sd, _along(star, t, x, f, 1e-4), rtol=1e-6, atol=1e-7)


def test_bounds_lie_above_dense_sampling_of_the_box(second):
    """Each certified norm over the box of S(rho) exceeds its largest value at 20,000 seeded
    points of the box (float evaluation of the graph), and the sampled value is attained."""
    rho = 1e-2
    out = second.bounds(rho, 0.5452, 0.6740, 2.18, rtol=0.05, max_boxes=1500)
    lo, hi = s_rho_box(rho, 0.5452, 0.6740, 2.18, 2, 40.0, second.theta_box)
    rng = np.random.default_rng(2)
    Z = lo[:, None] + (hi - lo)[:, None] * rng.random((lo.size, 20_000))
    corner = rng.random((6, 20_000)) < 0.5     # half the points at parameter-box vertices
    vert = rng.random(20_000) < 0.5
    Z[-6:, vert] = np.where(corner, lo[-6:, None], hi[-6:, None])[:, vert]
    V = second.values(Z)
    for name in QUANTITIES:
        sampled = np.linalg.norm(second.block(V, name), axis=0).max()
        assert out[name]["certified"] is not None
        assert out[name]["certified"] >= sampled, name
        assert out[name]["certified"] >= out[name]["sampled"] > 0
    # a norm bound that is far from the truth would make the theorem useless: K within 10 %
    assert out["eta_star_dot"]["certified"] <= 1.1 * out["eta_star_dot"]["sampled"]


def _constants(second):
    data = json.loads((Path(__file__).parent / "data" / "example_certificate.json").read_text())
    sc = SharpConstants.from_certificate(data)
    rows = []
    for rho in sorted({k[0] for k in sc.K}):
        b = second.bounds(rho, sc.gamma1, sc.gamma2, sc.b, rtol=0.05, max_boxes=600)
        rows.append((rho, *(b[k]["certified"] for k in ("eta_star_dot", "Rdot", "J", "H"))))
    G = GAMMA * np.eye(2)  # ||Gamma||_2 and ||Gamma^-1||_2 (numpy; the package encloses them)
    return DirectionConstants(sc, tuple(rows), float(np.linalg.norm(G, 2)),
                              float(np.linalg.norm(np.linalg.inv(G), 2)))


def test_direction_bound_is_monotone_below_sharp_and_above_simulation(second):
    """eps_direction is nondecreasing in mu, never above eps_sharp, at least 3x below it at
    mu = 1e-3, and above the simulated steady error of the loop at mu = 1e-3 (actual plant and
    two box vertices)."""
    c = _constants(second)
    mus = np.geomspace(1e-5, c.sharp.mu_inv, 40)
    eps = [eps_direction(m, c) for m in mus]
    assert all(a <= b for a, b in zip(eps, eps[1:]))
    assert all(e <= eps_sharp(m, c.sharp) for e, m in zip(eps, mus))
    assert eps_direction(1.1 * c.sharp.mu_inv, c) is None
    mu = 1e-3
    sp = split_at(mu, c)
    assert sp is not None and sp["nu_inf"] < 0.01 * sp["K"]   # the remainder is second order
    bound = eps_direction(mu, c)
    assert 3 * bound < eps_sharp(mu, c.sharp)
    problem = dd.paper_problem(eps=0.1)
    loop = problem.closed_loop(problem.controller("dob", mu=mu))
    worst = 0.0
    for plant in ("actual", ref.THETA_MIN, ref.THETA_MAX):
        res = simulate(loop, t_final=40.0, plant=plant, dt=0.01)
        late = res.t >= 20.0
        err = np.linalg.norm(res.e[:2, late], axis=0).max()
        worst = max(worst, err)
    assert 0 < worst <= bound
    assert bound <= 6 * worst          # close to the loop (the target is 5x)


def test_no_bound_where_the_nu_dynamics_are_not_proved_contracting(second):
    c = _constants(second)
    big = DirectionConstants(c.sharp, tuple((r[0], r[1], r[2], r[3], 1e9) for r in c.rows),
                             c.gamma_norm, c.gamma_inv_norm)
    mu = 1e-3
    assert split_at(mu, big) is None
    assert eps_direction(mu, big) == eps_sharp(mu, c.sharp)


def test_three_link_example_gets_a_direction_section_verify_confirms(tmp_path):
    """End to end on the planar 3-link example (``init --example planar-3link``) with small
    budgets: the direction-aware section is produced (mu*, its eps at mu* below the sharp
    certificate's, a bound at a queried mu below mu*), every second-order norm it certifies is
    confirmed leaf by leaf by ``verify``'s own evaluator, and a norm it could not bound says
    why."""
    from dob_design.problem_file import load_problem
    from dob_design.problem_file.reader import example_toml
    from dob_design.verify import verify

    path = tmp_path / "planar-3link.toml"
    path.write_text(example_toml("planar-3link"))
    problem = load_problem(path)
    # one IPOPT start for kappa2 and each K(rho): the same mu* and eps as the default starts
    s = dd.Settings(samples=300, matrix_samples=300, kappa2_boxes=5000, K_boxes=300,
                    K_samples=300, kappa1_rtol=0.05, norm_rtol=0.05, kappa1_boxes=12_000,
                    norm_boxes=12_000, kappa3_boxes=8000, validation_runs=0, random_plants=1,
                    boundary_starts=0, weight=0.125, max_bandwidth=1e9, kappa2_starts=1,
                    K_starts=1)
    cert = dd.certify(problem, settings=s, validate_design=False, theorem="direction",
                      mu=5e-6)
    data = cert.to_json()
    d = data["theorems"]["direction"]
    assert d["mu_star"] is not None and d["mu_star"] > 5e-6, d["reason"]
    assert d["eps_at_mu_star"] <= d["eps_sharp_at_mu_star"] <= problem.eps
    q = data["mu_query"]["eps_guaranteed"]["direction"]
    assert q is not None and q < d["eps_at_mu_star"]
    rows = d["second_order"]
    assert rows[0]["H"]["certified"] is not None
    for r in rows:
        for k in ("eta_star_dot", "Rdot", "J", "H"):
            e = r[k]
            assert (e["certified"] is None) == (e["reason"] is not None)
            assert e["certified"] is None or e["certified"] >= e["sampled"]
    data["proof"] = cert.write_proof(tmp_path / "c.json")
    (tmp_path / "c.json").write_text(json.dumps(data))
    names = {n for n in data["proof"]["constants"] if n.startswith("direction.")}
    assert len(names) == sum(r[k]["certified"] is not None for r in rows
                             for k in ("eta_star_dot", "Rdot", "J", "H"))
    res = verify(tmp_path / "c.json", problem_path=path, only=names)
    assert len(res.constants) == len(names) and all(c.confirmed for c in res.constants)
