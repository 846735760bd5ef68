"""Arithmetic of the sharp certificate (dob_design.theorems.sharp) against hand computations."""

import dataclasses
import math

import pytest

from dob_design.theorems.sharp import SharpConstants, eps_sharp, mu_invariance, mu_star_sharp, \
    rho_limit

# the paper's example with the sampled figures of the derivation (kappa2 ~ 80, K(rho) table)
LAM = 0.379826
LMAX = 1 / (2 * LAM)
PAPER = SharpConstants(kappa1=1.952, kappa3=86.74, kappa2_w=80.0, b=2.165, gamma1=0.54517,
                       gamma2=0.67392, w=1.0, lam=LAM, lambda_max=LMAX, l_w=2.736,
                       K=((1e-3, 3.36), (1e-2, 3.35), (0.1, 3.8), (1.0, 26.0)))


def test_mu_invariance_is_theorem2_first_condition_at_w_1():
    mu = mu_invariance(1.952, 86.74, 80.0, 1.0, LAM, LMAX, 2.736)
    eps_bar1 = LAM * 2.736 / 80.0**2
    by_hand = 86.74 / (1.952**2 / 2 + 1 / (4 * eps_bar1) + 1 / (4 * LMAX))
    assert mu == pytest.approx(by_hand, rel=1e-11) and mu < by_hand
    assert mu == pytest.approx(0.0563, rel=2e-3)
    assert mu_invariance(1.952, 0.0, 80.0, 1.0, LAM, LMAX, 2.736) is None


def test_fixed_point_uses_the_grid_value_strictly_above():
    mu = 1e-3
    rho, trace = rho_limit(mu, PAPER)
    rho1 = mu * 80.0 / 86.74                # 9.2e-4: next grid value above is 1e-3 -> K = 3.36,
    assert trace[0] == pytest.approx(rho1, rel=1e-11)  # lowered to K(1e-2) = 3.35 (monotone)
    assert PAPER.K_monotone[0] == (1e-3, 3.35)
    assert rho == pytest.approx(mu * 3.35 / 86.74, rel=1e-11)
    assert eps_sharp(mu, PAPER) == pytest.approx(0.54517 * 2.165 * mu * 3.35 / 86.74, rel=1e-11)
    assert eps_sharp(mu, PAPER) == pytest.approx(4.6e-5, rel=0.01)
    # a rho exactly on a grid point is covered by the next one up, never by itself
    c = dataclasses.replace(PAPER, K=((rho1, 1.0), (1.0, 26.0)))
    assert rho_limit(mu, c)[1][0] == pytest.approx(rho1, rel=1e-11)
    assert c.K_above(rho1 * (1 + 1e-12)) == 26.0


def test_eps_sharp_is_undefined_above_invariance():
    # (monotonicity in mu: test_bisection_is_sound_when_the_certified_K_is_not_monotone_in_rho)
    assert eps_sharp(PAPER.mu_inv, PAPER) is not None
    assert eps_sharp(PAPER.mu_inv * 1.01, PAPER) is None


def test_design_is_limited_by_invariance_for_a_loose_eps_and_by_eps_for_a_tight_one():
    mu, why = mu_star_sharp(0.1, PAPER)
    assert why == "invariance" and mu == PAPER.mu_inv
    mu, why = mu_star_sharp(1e-6, PAPER)
    assert why == "eps" and mu < PAPER.mu_inv
    assert eps_sharp(mu, PAPER) <= 1e-6
    assert eps_sharp(mu * (1 + 1e-9), PAPER) > 1e-6 * (1 - 1e-6)
    # with the constant K above the smallest grid point the design is linear: eps = g1 b mu K / k3
    assert mu == pytest.approx(1e-6 / (0.54517 * 2.165 * 3.35 / 86.74), rel=1e-6)
    assert math.isfinite(mu)


# -- end to end on the paper's example, small work budgets --------------------------------------

import numpy as np  # noqa: E402

import dob_design as dd  # noqa: E402
from dob_design.bounds import Bound  # noqa: E402
from dob_design.evidence import Evidence  # noqa: E402

SMALL = dd.Settings(samples=3000, matrix_samples=3000, kappa1_boxes=20_000, norm_boxes=20_000,
                    kappa2_boxes=40_000, K_boxes=2000, K_samples=3000, kappa2_starts=1,
                    K_starts=1, weight_samples=2000, random_plants=2, validation_runs=10,
                    limit_steps=3, limit_runs=2)


@pytest.fixture(scope="module")
def small_certificate(paper_tune):
    """The certificate of the paper's example (eps = 0.1) with the budgets of SMALL and a query
    at mu = 1e-3: the suite's shared ``dob-design tune`` (tests/conftest.py), as written."""
    data = paper_tune["certificate"]
    assert paper_tune["code"] == 0 and data["eps"] == 0.1, paper_tune["err"]
    # its settings are SMALL's (beyond them only the implementation section's budgets)
    record = data["reproducibility"]
    assert {k: record[k] for k in SMALL.field_names()} == \
        {**SMALL.to_json(), "torque_boxes": 20_000, "sampled_t_final": 10.0}
    return data


def test_sharp_design_beats_theorem2_and_holds_in_simulation(small_certificate):
    data = small_certificate
    sharp, t2 = data["theorems"]["sharp"], data["theorems"]["theorem2"]
    assert data["design"]["theorem"] == "sharp" and data["status"] == "certified"
    assert sharp["mu_star"] > 100 * t2["mu_star"]
    assert sharp["mu_star"] <= sharp["mu_invariance"]
    assert sharp["limit"] == ("invariance" if sharp["mu_star"] == sharp["mu_invariance"] else "eps")
    # the weight was searched, and the invariance test that decided is the larger of the two
    inv = sharp["invariance"]
    assert sharp["w"] in [r["w"] for r in sharp["weight_search"]]
    assert sharp["mu_invariance"] == max(inv["young"], inv["direct"] or 0)
    assert inv["decided"] == ("direct" if (inv["direct"] or 0) > inv["young"] else "young")
    # K is certified above what is attained, and nondecreasing along the grid
    Ks = [k["certified"] for k in sharp["K"]]
    assert all(k["certified"] >= k["sampled"] for k in sharp["K"])
    assert all(a <= b * (1 + 1e-9) for a, b in zip(Ks, Ks[1:]))
    assert Ks[-1] <= data["kappa2"]["certified"]
    # every certified bound lies above the simulated errors, at mu* and at mu = 1e-3
    for val in (data["validation"], data["mu_query"]["validation"]):
        checks = {v["theorem"]: v for v in val["against_certificates"]}
        assert checks and all(v["holds"] and v["ratio"] > 1 for v in checks.values())
    at_1e3 = {v["theorem"]: v for v in data["mu_query"]["validation"]["against_certificates"]}
    assert at_1e3["sharp"]["ratio"] < 30  # within a small factor of reality
    assert data["mu_query"]["eps_guaranteed"]["sharp"] < 1e-3 * data["mu_query"]["eps_guaranteed"]["theorem2"]


def test_simulated_limit_lies_above_mu_star_and_brackets_the_loop(small_certificate):
    """The simulated limit of the loop (evidence, never certified) falsifies nothing: it lies
    above the certified mu*.  Its bracket is re-checked by independent simulations: the same
    bisection on two plants from the problem's start, then those plants simulated again at
    both ends (every run meets eps at mu_lo, one misses it at mu_hi)."""
    from dob_design.simulation import simulate
    from dob_design.validation import simulated_limit

    data = small_certificate
    lim = data["validation"]["simulated_limit"]
    assert lim["label"] == "simulated" and lim["bracketed"]
    assert data["mu_star"] <= lim["mu_lo"] < lim["mu_hi"]
    by_mu = {e["mu"]: e for e in lim["evaluations"]}
    assert by_mu[lim["mu_lo"]]["meets_eps"] and not by_mu[lim["mu_hi"]]["meets_eps"]
    assert len(lim["evaluations"]) <= 1 + 5 + lim["steps"] and lim["runs"] == 2
    # the bisection itself, on two plants of the box from the problem's start
    problem = dd.paper_problem(eps=0.1)
    plants = [("actual", problem.model.theta_actual),
              ("upper corner", problem.model.theta_box[:, 1])]

    def cases_at(mu):
        loop = problem.closed_loop(problem.controller("dob", mu=mu))
        return [(label, th, loop, problem.q0, problem.dq0) for label, th in plants]

    own = simulated_limit(problem, data["mu_star"], cases_at, steps=2, t_final=40.0)
    assert own["bracketed"] and data["mu_star"] <= own["mu_lo"] < own["mu_hi"]

    def worst(mu):
        loop = problem.closed_loop(problem.controller("dob", mu=mu))
        return max(simulate(loop, t_final=40.0, plant=th, rtol=1e-8, atol=1e-10,
                            dt=0.01).summary()["steady_state_error"] for _, th in plants)

    assert worst(own["mu_lo"]) <= problem.eps < worst(own["mu_hi"])
    # the tune summary's line says where the limit lies and that it is simulated
    from dob_design.cli.tune import _limit_text
    from dob_design.report.format import fmt

    text = _limit_text(lim, data["mu_star"])
    assert fmt(lim["mu_lo"]) in text and fmt(lim["mu_hi"]) in text and "x the certified" in text


def test_a_wrong_constant_is_caught_by_the_simulation(monkeypatch):
    """K(rho) far below the truth gives a bound the simulation exceeds: failed validation."""
    def wrong_K(self, rhos, w=1.0):
        return [Bound(f"K({rho:g})", "max", 0.0, 1e-3, "injected", {}) for rho in rhos]

    # every K(rho) the theorem reads (Evidence.K reads K_all): none is computed
    monkeypatch.setattr(Evidence, "K_all", wrong_K)
    # the small preset with the weight its search chooses (given), one IPOPT start for kappa2
    # and 8,000 boxes for kappa1 and ||M^-1 M_bar|| (certified, looser: a design to validate
    # is all the test needs); the validation's runs over the box vertices, the actual and
    # nominal plants and the worst cases of the bounds only (no campaign, starts or limit)
    settings = dd.Settings.small(weight=0.125, kappa2_starts=1, random_plants=0,
                                 validation_runs=0, boundary_starts=0, limit_steps=0,
                                 kappa1_boxes=8000, norm_boxes=8000)
    cert = dd.certify(dd.paper_problem(eps=0.1), settings=settings, theorem="sharp")
    assert cert.status == "failed validation" and not cert.certified
    assert "FAILED VALIDATION" in cert.verdict
    checks = cert.validation["against_certificates"]
    assert any(not v["holds"] for v in checks)
    assert cert.validation["runs"] == 64 + 2 + 4
    assert np.isfinite(cert.validation["max_steady_state_error"])


def test_invariance_of_omega_w_holds_pointwise_on_the_loop(small_certificate):
    """V_w' < 0 on the boundary of Omega_w at mu_inv, checked on the exact closed-loop vector
    field at seeded boundary points (t, e, eta~, box vertex): V_w' = A + B / mu with
    A = 2 e' P_e e' - w eta~' d/dt eta*, B = w eta~' F (F = mu d/dt eta).  The sampled critical
    mu min(-B / A) must lie above the certified one; it is finite, so the check has teeth."""
    data = small_certificate
    sharp = data["theorems"]["sharp"]
    w, l_w, mu_inv = sharp["w"], sharp["l_w"], sharp["mu_invariance"]
    problem = dd.paper_problem(eps=0.1)
    ev = Evidence(problem, SMALL)
    P, n, N = ev.lyapunov.P_e, problem.model.n, 30_000
    es, edot, esd, F = (ev.qss.function(k).map(N) for k in
                        ("eta_star_closed", "e_dot", "eta_star_dot", "F"))
    rng = np.random.default_rng(3)
    t = rng.uniform(0, ev.period, N)[None]
    e, et = rng.normal(size=(2 * n, N)), rng.normal(size=(n, N))
    share = rng.random(N)                      # the part of l_w in e' P_e e
    e *= np.sqrt(share * l_w / np.einsum("in,ij,jn->n", e, P, e))
    et *= np.sqrt(2 * (1 - share) * l_w / w) / np.linalg.norm(et, axis=0)
    V = problem.model.box_vertices()
    th = V[rng.integers(len(V), size=N)].T
    star = np.array(es(t, e, np.zeros((n, N)), th))
    A = (2 * np.einsum("in,ij,jn->n", e, P, np.array(edot(t, e, et, th)))
         - w * (et * np.array(esd(t, e, et, th))).sum(axis=0))
    B = w * (et * np.array(F(t, e, star + et, th))).sum(axis=0)
    assert np.all(B < 0)                       # the observer damps eta~ at every point
    crit = np.where(A > 0, -B / np.where(A > 0, A, 1.0), np.inf)
    assert np.isfinite(crit).any()
    assert crit.min() > mu_inv


def test_constants_read_back_from_the_json_give_the_same_design(small_certificate):
    data = small_certificate
    sharp = data["theorems"]["sharp"]
    c = SharpConstants.from_certificate(data)
    assert c.mu_inv == sharp["mu_invariance"]
    assert mu_star_sharp(0.1, c)[0] == sharp["mu_star"]
    assert eps_sharp(1e-3, c) == data["mu_query"]["eps_guaranteed"]["sharp"]
    # the attained constants are optimistic: a larger mu, never a smaller one
    assert mu_star_sharp(0.1, SharpConstants.from_certificate(data, attained=True))[0] >= \
        sharp["mu_star"]


def test_settling_time_arithmetic():
    import json
    from dob_design.theorems.sharp import settling_time
    c = dataclasses.replace(PAPER, lambda_min=0.30861, kappa2_w=80.0)
    mu_inv = c.mu_inv
    st = settling_time(0.5 * mu_inv, 0.1, c)
    assert st["T"] is not None and st["T"] > 0 and st["stages"]
    assert [s["t"] for s in st["stages"]] == sorted(s["t"] for s in st["stages"])
    assert settling_time(0.5 * mu_inv, 0.2, c)["T"] < st["T"]     # a looser eps comes sooner
    e_lim = eps_sharp(0.5 * mu_inv, c)
    assert settling_time(0.5 * mu_inv, e_lim, c)["T"] is None     # only in the limit
    assert settling_time(1.01 * mu_inv, 0.1, c)["T"] is None      # not invariant
    json.dumps(st)


def test_settling_time_holds_in_simulation(small_certificate):
    """From starts on the boundary of Omega_w (position errors far above eps), the simulated
    error exceeds eps early and stays below it after the certified settling time."""
    from dob_design.simulation import simulate
    data = small_certificate
    sharp = data["theorems"]["sharp"]
    row = sharp["settling_time"]
    assert row is not None and row["T"] > 0, sharp["settling_times"]
    mu, T, w, l_w = row["mu"], row["T"], sharp["w"], sharp["l_w"]
    problem = dd.paper_problem(eps=0.1)
    ev = Evidence(problem, SMALL)
    P, n = ev.lyapunov.P_e, problem.model.n
    es = ev.qss.function("eta_star_closed")
    rng = np.random.default_rng(7)
    V = problem.model.box_vertices()
    qr = problem.reference(0.0)
    early = []
    for k in range(4):
        e, et = rng.normal(size=2 * n), rng.normal(size=n)
        e *= np.sqrt(0.9 * l_w / (e @ P @ e))                    # most of l_w in the error
        et *= np.sqrt(2 * 0.1 * l_w / w) / np.linalg.norm(et) * (1 - 1e-9)
        th = V[rng.integers(len(V))]
        eta0 = np.array(es(0.0, e, np.zeros(n), th)).ravel() + et
        r = simulate(problem.closed_loop(problem.controller("dob", mu=mu, eta0=eta0)),
                     t_final=T + 10.0, plant=th, q0=qr[0] - e[:n], dq0=qr[1] - e[n:], dt=0.01)
        err = np.linalg.norm(r.e[:n], axis=0)
        early.append(err[r.t <= 1.0].max())
        assert err[r.t >= T].max() <= 0.1
    assert max(early) > 0.1                                       # the check has teeth


def test_bisection_is_sound_when_the_certified_K_is_not_monotone_in_rho():
    """Branch-and-bound values of K need not grow with rho.  eps_sharp must still be
    nondecreasing in mu (K~ = the lower monotone envelope of the grid), so that every mu below
    the design mu* is certified for eps: checked on a dense seeded grid of mu."""
    import numpy as np

    rng = np.random.default_rng(7)
    for trial in range(20):
        rhos = np.sort(10.0 ** rng.uniform(-5, 0, 6))
        Ks = rng.uniform(1.0, 30.0, 6)          # deliberately unordered
        c = dataclasses.replace(PAPER, K=tuple(zip(rhos.tolist(), Ks.tolist())),
                                kappa2_w=40.0)
        ks = [k for _, k in c.K_monotone]
        assert all(a <= b for a, b in zip(ks, ks[1:]))
        assert all(k <= min(Ks[j:].min(), 40.0) for j, k in enumerate(ks))
        mus = np.geomspace(1e-7, c.mu_inv, 400)
        vals = [eps_sharp(m, c) for m in mus]
        assert all(a <= b for a, b in zip(vals, vals[1:])), trial
        eps = float(np.quantile(vals, rng.uniform(0.2, 0.8)))
        mu, _ = mu_star_sharp(eps, c)
        assert max(v for m, v in zip(mus, vals) if m <= mu) <= eps
