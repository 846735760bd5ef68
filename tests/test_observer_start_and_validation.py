"""The observer's start at the nominal estimate and the validation's choice of plants."""

import casadi as ca
import numpy as np
import pytest

from dob_design.bounds import delta_eta_bound
from dob_design.certificate import certify
from dob_design.errors import InputError
from dob_design.model.planar import planar_chain
from dob_design.problem import Problem, paper_problem
from dob_design.quasi_steady_state import derive
from dob_design.signals import sum_of_sinusoids
from dob_design.validation import VALIDATION_VERTICES, validate


def _planar_problem(observer_init="zero", uncertainty=0.05, gravity=9.81):
    model = planar_chain([3.0, 2.0, 1.0], [0.4, 0.35, 0.25], [0.2, 0.175, 0.125],
                         [0.06, 0.035, 0.02], uncertainty=uncertainty, gravity=gravity)
    ref = sum_of_sinusoids("ref", 3, [(j, 0.3, np.pi / 5, 0.0) for j in range(3)], order=3)
    dist = sum_of_sinusoids("dist", 3, [(0, 0.5, np.pi / 10, 0.0)], order=1)
    qr0, dqr0 = ref(0.0)[0], ref(0.0)[1]
    return Problem(model=model, reference=ref, disturbance=dist, Kp=4.0, Kd=4.0, gamma=150.0,
                   q0=qr0 + np.array([0.05, -0.05, 0.1]), dq0=dqr0, eps=0.05, name="arm",
                   observer_init=observer_init)


def test_nominal_start_is_the_nominal_quasi_steady_state():
    # eta*(0) at the nominal parameters is M_bar^-1 (N_bar - tau_d(0)); with tau_d(0) = 0 the
    # nominal start makes eta~(0) vanish for the nominal plant, whatever e(0) is.
    p = _planar_problem("nominal")
    assert np.allclose(p.disturbance(0.0)[0], 0.0)
    qss = derive(p)
    qr = p.reference(0.0)
    e0 = np.concatenate([qr[0] - p.q0, qr[1] - p.dq0])
    eta_star0 = ca.Function("f", [qss.theta], [ca.substitute(
        qss.eta_star_closed, ca.vertcat(qss.t, qss.e), ca.vertcat(0.0, e0))])
    nominal = np.array(eta_star0(p.model.theta_nominal)).ravel()
    assert np.linalg.norm(nominal) > 1.0  # gravity: the paper's start has a large eta~(0)
    np.testing.assert_allclose(p.observer_eta0(), nominal, rtol=1e-10, atol=1e-10)
    # and the controller's integrator starts there: xi(0) = Gamma dq0 / mu + eta0
    mu = 1e-3
    x0 = p.closed_loop(p.controller("dob", mu=mu)).initial_state(p.q0, p.dq0)
    np.testing.assert_allclose(x0[6:], p.gamma @ p.dq0 / mu + p.observer_eta0(), rtol=1e-12)
    # delta_eta shrinks accordingly (vertex enumeration of ||eta(0) - eta*(0)||)
    zero = delta_eta_bound(derive(_planar_problem("zero")), e0)
    start = delta_eta_bound(qss, e0, eta0=p.observer_eta0())
    assert start.certified < 0.5 * zero.certified  # measured: 16.0 against 59.0
    vertices = p.model.box_vertices()
    brute = max(np.linalg.norm(p.observer_eta0() - np.array(eta_star0(v)).ravel())
                for v in vertices)
    assert start.sampled == pytest.approx(brute, rel=1e-12)


def test_observer_start_is_checked():
    with pytest.raises(InputError) as exc:
        _planar_problem("warm")
    assert exc.value.field == "observer_init"
    p = _planar_problem("nominal")
    with pytest.raises(InputError) as exc:
        certify(p, form="full", validate_design=False)
    assert exc.value.field == "controller.observer_init"
    assert np.array_equal(paper_problem().observer_eta0(), np.zeros(2))


def test_validation_keeps_all_vertices_of_a_small_box():
    p = paper_problem()
    v = validate(p, 1e-3, random_plants=1, t_final=2.0,
                 extra_plants=[("worst case of kappa3", p.model.theta_nominal)])
    labels = [r["label"] for r in v["runs_detail"]]
    assert v["vertices"] == {"total": 64, "simulated": 64, "selection": "all"}
    assert labels[:2] == ["actual", "nominal"] and "worst case of kappa3" in labels
    assert v["runs"] == 2 + 64 + 1 + 1


def test_validation_runs_on_forked_processes_give_the_same_summary():
    """The runs as tasks of a local engine of two processes: the same runs, errors and
    envelope, in the same order, as one after the other here."""
    from dob_design.engine import Engine

    p = paper_problem()
    here = validate(p, 0.5, random_plants=3, max_vertices=6, t_final=3.0)
    engine = Engine(processes=2)
    there = validate(p, 0.5, random_plants=3, max_vertices=6, t_final=3.0, engine=engine)
    here.pop("time_s"), there.pop("time_s")
    assert here == there and here["runs"] == 2 + 6 + 3
    assert [t["label"] for t in engine.tasks] == [r["label"] for r in here["runs_detail"]]


def test_validation_subsets_a_large_box_with_both_corners():
    p = _planar_problem(uncertainty=0.05)
    assert len(p.model.box_vertices()) == 512 > VALIDATION_VERTICES
    runs = [validate(p, 1e-2, seed=seed, random_plants=0, t_final=0.5)
            for seed in (0, 0, 1)]
    V = p.model.box_vertices()
    chosen = [[r["theta"] for r in v["runs_detail"] if r["label"].startswith("vertex")]
              for v in runs]
    assert all(len(c) == VALIDATION_VERTICES for c in chosen)
    assert all(runs[k]["vertices"]["simulated"] == VALIDATION_VERTICES for k in range(3))
    for c in chosen:
        assert V[0].tolist() in c and V[-1].tolist() in c            # both extreme corners
        assert len({tuple(t) for t in c}) == VALIDATION_VERTICES     # distinct vertices
    assert chosen[0] == chosen[1] and chosen[0] != chosen[2]          # seeded
