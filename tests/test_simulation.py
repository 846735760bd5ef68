"""Closed-loop simulation against independent truth."""

import numpy as np
import pytest
from scipy.linalg import expm

from dob_design import simulate_paper
from dob_design.closed_loop import ClosedLoop
from dob_design.controller import FullDOB, SimplifiedDOB
from dob_design.errors import InputError
from dob_design.signals import paper_disturbance, paper_reference
from dob_design.simulation import simulate

TIGHT = dict(rtol=1e-10, atol=1e-12)


def test_nominal_ctc_error_is_the_linear_solution():
    r = simulate_paper("ctc", plant="nominal", disturbance="none", t_final=10.0, dt=0.05, **TIGHT)
    Kp = Kd = 2 * np.eye(2)
    A = np.block([[np.zeros((2, 2)), np.eye(2)], [-Kp, -Kd]])
    e0 = r.e[:, 0]
    exact = np.stack([expm(A * t) @ e0 for t in r.t], axis=1)
    np.testing.assert_allclose(r.e, exact, atol=1e-7)


def test_full_and_simplified_dob_agree_when_gammas_are_equal(paper_model):
    ref, dist = paper_reference(), paper_disturbance()
    G = np.array([[170.0, 10.0], [10.0, 120.0]])
    runs = []
    for ctrl in (SimplifiedDOB(mu=1e-2, gamma=G), FullDOB(mu=1e-2, gamma_zeta=G, gamma_chi=G)):
        loop = ClosedLoop.build(paper_model, ctrl, ref, dist)
        runs.append(simulate(loop, t_final=10.0, dt=0.05, **TIGHT))
    a, b = runs
    np.testing.assert_allclose(a.q, b.q, atol=1e-8)
    np.testing.assert_allclose(a.tau, b.tau, atol=1e-5)
    # xi = chi + Gamma zeta / mu ties the two controller states together
    xi = b.xc[2:] + G @ b.xc[:2] / 1e-2
    np.testing.assert_allclose(a.xc, xi, rtol=1e-6, atol=1e-4)


@pytest.mark.parametrize("controller", ["ctc", "dob", "dob-full", "ndob", "ohnishi"])
def test_casadi_cvodes_matches_scipy_radau(controller):
    import reference_numpy as ref

    name = controller.replace("-", "_")
    mu = 1e-2  # Gamma / mu = 1.7e4 keeps the scipy reference affordable
    # scipy's Radau needs 30 times longer for the full DOB once t passes about 2.7 s (15 s
    # against 0.5 s up to 2.5 s), so that run is shorter; the transient is inside either way
    t_final = 2.5 if controller == "dob-full" else 4.0
    ours = simulate_paper(controller, mu=mu, t_final=t_final, dt=0.1, **TIGHT)
    extra = {"outer": "pd"} if name == "ohnishi" else {}  # Fig. 1's loop: tau = J v - d_joint
    theirs = ref.simulate(name, t_final=t_final, mu=mu, gamma=170.0, t_eval=ours.t,
                          rtol=1e-10, atol=1e-12, **extra)
    theirs = {k: np.asarray(v).T if np.ndim(v) == 2 else v for k, v in theirs.items()}
    np.testing.assert_allclose(ours.q, theirs["q"], atol=2e-7)
    np.testing.assert_allclose(ours.dq, theirs["dq"], atol=2e-6)
    np.testing.assert_allclose(ours.tau, theirs["tau"], rtol=1e-5, atol=1e-4)
    np.testing.assert_allclose(ours.d, theirs["d"], rtol=1e-5, atol=1e-4)


def test_ndob_with_exact_model_converges_to_constant_disturbance():
    r = simulate_paper("ndob", plant="nominal", disturbance="constant", t_final=5.0, dt=0.01)
    late = r.t > 1.0
    np.testing.assert_allclose(r.d_hat[:, late], np.array([[5.0], [3.0]]) * np.ones(late.sum()),
                               atol=1e-6)
    assert np.linalg.norm(r.d_hat[:, 0]) == 0.0


def test_dob_error_approaches_nominal_loop_as_mu_decreases():
    nominal = simulate_paper("ctc", plant="nominal", disturbance="none", t_final=20.0, dt=0.02)
    gaps = []
    for mu in (1e-1, 1e-2, 1e-3, 1e-4):
        r = simulate_paper("dob", mu=mu, t_final=20.0, dt=0.02)
        gaps.append(np.abs(r.q - nominal.q).max())
    assert all(b < a / 5 for a, b in zip(gaps, gaps[1:])), gaps
    assert gaps[-1] < 1e-4


def test_paper_qualitative_claims():
    ctc = simulate_paper("ctc").summary()
    dob = simulate_paper("dob").summary()
    ndob = simulate_paper("ndob").summary()
    nominal = simulate_paper("ctc", plant="nominal", disturbance="none").summary()
    assert ctc["steady_state_error"] > 0.1  # Fig. 5: computed torque alone degrades
    assert dob["steady_state_error"] < 1e-4  # Fig. 6: DOB almost recovers the nominal loop
    assert dob["max_error"] == pytest.approx(nominal["max_error"], rel=1e-3)
    assert dob["steady_state_error"] < ndob["steady_state_error"] / 100  # Fig. 8
    assert dob["max_estimation_error"] < ndob["max_estimation_error"] / 100


def test_constant_disturbance_is_rejected_by_dob():
    r = simulate_paper("dob", plant="nominal", disturbance="constant", t_final=10.0)
    assert r.summary()["max_estimation_error"] < 1e-4


@pytest.mark.parametrize("bad, field", [(dict(mu=0.0), "mu"), (dict(mu=-1e-3), "mu"),
                                        (dict(gamma=-1.0), "gamma"), (dict(c=0.0), "c")])
def test_bad_controller_options(bad, field):
    ctrl = "ndob" if field == "c" else "dob"
    with pytest.raises(InputError, match=f"^{field}:"):
        simulate_paper(ctrl, **bad)


def test_bad_plant_and_time():
    with pytest.raises(InputError, match="^plant:"):
        simulate_paper("dob", plant=[1.0, 2.0, 3.0])
    with pytest.raises(InputError, match="^t_final:"):
        simulate_paper("dob", t_final=-1.0)


def test_signals_read_on_demand_are_the_loop_outputs():
    """The signals a result evaluates when first read (the error alone from the reference on
    the grid, the others from the mapped outputs), against the loop's own ``outputs`` called
    at every grid point: bit for bit, in either order of reading; a loop rebuilt for another
    observer start shares the compiled integrators and gives the same run; a pickled result
    carries every signal."""
    import pickle

    from dob_design import paper_problem

    p = paper_problem()
    loop = p.closed_loop(p.controller("dob", mu=1e-3))
    theta = p.model.theta_actual
    first = simulate(loop, t_final=3.0, plant=theta, max_steps=100_000)
    e_first = first.e                      # the error alone, before the other signals
    outs = [np.array(o) for o in loop.outputs.map(first.t.size)(first.t.reshape(1, -1),
                                                                  np.vstack([first.q, first.dq,
                                                                             first.xc]),
                                                                  theta)]
    assert np.array_equal(e_first, outs[1])
    second = simulate(loop, t_final=3.0, plant=theta, max_steps=100_000)
    tau = second.tau                       # every signal, then the error
    for name, ref in zip(("qr", "e", "tau", "d_hat", "d", "tau_d"), outs):
        assert np.array_equal(getattr(second, name), ref), name
    assert np.array_equal(tau, outs[2])
    assert second.error_summary() == {k: first.summary()[k]
                                      for k in ("max_error", "steady_state_error")}
    again = p.closed_loop(p.controller("dob", mu=1e-3, eta0=np.zeros(2)))
    assert again._cache is loop._cache     # the same functions: the same compiled integrators
    third = simulate(again, t_final=3.0, plant=theta, max_steps=100_000)
    assert np.array_equal(third.q, first.q) and np.array_equal(third.e, e_first)
    other = p.closed_loop(p.controller("dob", mu=2e-3))
    assert other._cache is not loop._cache
    back = pickle.loads(pickle.dumps(first))
    assert back.signals is None and np.array_equal(back.d_hat, outs[3])
