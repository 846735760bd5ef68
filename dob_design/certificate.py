"""Stage 7 of the pipeline: from the problem to a certified design by Theorem 2.

``certify(problem)`` derives the quasi-steady state, solves the Lyapunov equation, picks the
level set from the initial condition, bounds kappa1, kappa2, kappa3 (sampled and certified), and
applies Theorem 2 to get eps_bar and mu*. The design is called certified only when every constant
is certified; then it is validated by simulation and audited against the paper's numbers.
"""

from __future__ import annotations

import math
import platform
import time
from dataclasses import dataclass, field
from importlib import metadata

import numpy as np

from .audit import paper_audit
from .bounds.lmi import assumption1_lmi
from .bounds import (Bound, delta_eta_bound, inertia_ratio_norm_bound, kappa1_bound,
                     kappa2_bound, kappa3_bound)
from .bounds.constants import theorem1_kappa3_bound, vertex_norm_bound
from .budget import wall_clock_cap
from .errors import InputError
from .lyapunov import ErrorLyapunov, error_lyapunov, level_set_l
from .problem import Problem, level_set_in_joint_ranges
from .quasi_steady_state import derive, derive_full
from .settings import Settings
from .theorem1 import choose_alpha, condition18, initial_psi_bounds, theorem1_kappa2_bound
from .theorems import TheoremResult, theorem2_design, theorem2_eps_for_mu
from .validation import validate

__all__ = ["Certificate", "certify", "SCHEMA"]

SCHEMA = "dob-design certificate 2"


def _versions() -> dict:
    out = {"python": platform.python_version()}
    for pkg in ("dob-design", "casadi", "numpy", "scipy", "cvxpy", "clarabel"):
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def _utc_now() -> str:
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


def _consistent(bound: Bound) -> Bound:
    """Withdraw a certified value that lies on the wrong side of an attained one."""
    if bound.certified is None:
        return bound
    if not math.isfinite(bound.certified):
        bound.reason = (f"the enclosure is unbounded ({bound.certified}) after "
                        f"{bound.details.get('boxes', '?')} boxes: the work budget did not "
                        "suffice")
        bound.certified = None
        return bound
    if not math.isfinite(bound.sampled):
        bound.reason = "no value was attained at a feasible point, so nothing checks the bound"
        bound.certified = None
        return bound
    wrong = (bound.certified < bound.sampled if bound.kind == "max"
             else bound.certified > bound.sampled)
    if wrong:
        bound.reason = (f"certified value {bound.certified:.6g} is not an enclosure of the "
                        f"attained value {bound.sampled:.6g}")
        bound.certified = None
    return bound


@dataclass
class Certificate:
    """A Theorem 2 design for a problem, with its evidence. See :meth:`to_json`."""

    problem: Problem
    lyapunov: ErrorLyapunov
    delta_e: float
    delta_eta: Bound
    l: float
    kappa1: Bound
    kappa2: Bound
    kappa3: Bound
    inertia_ratio: Bound
    theorem: TheoremResult | None
    certified: bool
    verdict: str
    settings: dict
    timings: dict = field(default_factory=dict)
    assumption1: dict | None = None
    form: str = "simplified"
    alpha: dict | None = None
    extra: float = 1.0
    mu_query: dict | None = None
    validation: dict | None = None
    audit: dict | None = None
    status: str = "not certified"
    bandwidth: float | None = None

    @property
    def mu_star(self) -> float | None:
        return None if self.theorem is None else self.theorem.mu_star

    @property
    def constants(self) -> dict:
        return {"kappa1": self.kappa1, "kappa2": self.kappa2, "kappa3": self.kappa3}

    def to_json(self) -> dict:
        """The certificate as JSON-ready data (schema ``dob-design certificate 2``)."""
        p, m, ly = self.problem, self.problem.model, self.lyapunov
        th = self.theorem
        gamma = p.gamma
        return {
            "schema": SCHEMA,
            "problem": {"name": p.name, "model": m.name, "description": m.description,
                        "n": m.n, "reference": p.reference.describe("rad"),
                        "disturbance": p.disturbance.describe("N m"),
                        "period": self.settings.get("period"),
                        "q0": p.q0.tolist(), "dq0": p.dq0.tolist(),
                        "observer_init": p.observer_init,
                        "joint_ranges": p.joint_ranges.tolist(),
                        "eta0": p.observer_eta0().tolist()},
            "controller": self.form,
            "theorem": "Theorem 2" if self.form == "simplified" else "Theorem 1",
            "eps": p.eps,
            "Kp": p.Kp.tolist(), "Kd": p.Kd.tolist(), "gamma": gamma.tolist(),
            "theta_names": list(m.theta_names), "theta_nominal": m.theta_nominal.tolist(),
            "theta_box": m.theta_box.tolist(), "theta_actual": m.theta_actual.tolist(),
            "P_e": ly.P_e.tolist(), "lambda": ly.lam, "lambda_max_P_e": ly.lambda_max,
            "lambda_min_P_e": ly.lambda_min, "lyapunov_residual": ly.residual,
            "level_set": {"l": self.l, "delta_e": self.delta_e,
                          "delta_eta": self.delta_eta.to_json()},
            "kappa1": self.kappa1.to_json(), "kappa2": self.kappa2.to_json(),
            "kappa3": self.kappa3.to_json(),
            "norm_Minv_Mbar": self.inertia_ratio.to_json(),
            "assumption_1": self.assumption1,
            "alpha": self.alpha,
            "eps_bar": None if th is None else th.eps_bar,
            "eps_bar1": None if th is None else th.eps_bar1,
            "eps_bar2": None if th is None else th.eps_bar2,
            "mu_star": self.mu_star if self.certified else None,
            "bandwidth_star": self.bandwidth if self.certified else None,
            "mu_star_found": self.mu_star, "bandwidth_found": self.bandwidth,
            "certified": self.certified, "status": self.status, "verdict": self.verdict,
            "equations": ["(4) computed torque", "(21)-(22) simplified DOB",
                          "(23) closed loop in (e, eta)", "(24)/(26) eta* (repaired)",
                          "(25) V = e' P_e e + eta~' eta~ / 2", "Theorem 2",
                          "Assumption 1 (m- I <= M <= m+ I)"],
            "created": _utc_now(),
            "mu_query": self.mu_query, "validation": self.validation,
            "paper_audit": self.audit, "timings": self.timings,
            "reproducibility": {"versions": _versions(), **self.settings},
        }


def certify(problem: Problem, settings: Settings | None = None, mu: float | None = None,
            validate_design: bool = True, audit: bool | None = None, progress=None,
            command: str | None = None, form: str = "simplified", gamma_zeta=None,
            gamma_chi=None, alpha: float | None = None) -> Certificate:
    """Certify the simplified DOB of ``problem`` by Theorem 2, or the full DOB by Theorem 1.

    Parameters
    ----------
    problem : Problem
    settings : Settings, optional
        Work budgets, gap tolerances, sampling counts, seed, the realisable bandwidth and the
        wall-clock safety cap (:class:`~dob_design.settings.Settings`; its defaults when
        omitted).  The certified numbers depend on the problem and these settings only.
    mu : float, optional
        Also report the eps that Theorem 2 guarantees for this mu (and validate at it).
    progress : callable, optional
        ``progress(stage_name)`` before each stage.
    form : "simplified" or "full"
        Theorem 2 (simplified DOB (21)-(22), Gamma) or Theorem 1 (full DOB (7), (10), (12) with
        ``gamma_zeta`` and ``gamma_chi``, both the problem's Gamma by default).
    alpha : float, optional
        Weight of the Theorem 1 Lyapunov function (chosen on a grid when omitted).

    Raises
    ------
    WallClockCapExceeded
        When ``settings.wall_clock_cap_s`` passes before the work is done (no certificate).
    """
    s = Settings() if settings is None else settings
    if not isinstance(s, Settings):
        raise InputError("settings", f"must be a dob_design.Settings, got {type(s).__name__}")
    if form not in ("simplified", "full"):
        raise InputError("controller", f"unknown form {form!r}; use 'simplified' or 'full'")
    if form == "full" and problem.observer_init != "zero":
        raise InputError("controller.observer_init", "a start at the nominal estimate is "
                         "implemented for the simplified DOB only; use \"zero\" with the full form")
    if mu is not None and not (np.isfinite(mu) and mu > 0):
        raise InputError("mu", f"must be a positive number, got {mu!r}")
    with wall_clock_cap(s.wall_clock_cap_s):
        return _certify(problem, s, mu, validate_design, audit, progress, command, form,
                        gamma_zeta, gamma_chi, alpha)


def _certify(problem, s: Settings, mu, validate_design, audit, progress, command, form,
             gamma_zeta, gamma_chi, alpha) -> Certificate:
    rng = np.random.default_rng(s.seed)
    timings: dict = {}
    step = progress or (lambda name: None)

    def timed(name, fn, *args, **kw):
        step(name)
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        timings[name] = time.perf_counter() - t0
        return out

    ly = timed("lyapunov", error_lyapunov, problem.Kp, problem.Kd)
    qr = problem.reference(0.0)
    e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
    delta_e = float(np.linalg.norm(e0))
    period = problem.closed_loop(problem.controller("ctc")).period
    a1 = timed("assumption 1", assumption1_lmi, problem.model,
               joint_ranges=problem.joint_ranges, seed=s.seed)
    qss = timed("quasi-steady state", derive, problem)
    ms = s.matrix_samples
    k1 = _consistent(timed("kappa1", kappa1_bound, qss, ly, rng, samples=ms,
                           rtol=s.kappa1_rtol, max_boxes=s.kappa1_boxes))
    cmm = _consistent(timed("norm M^-1 M_bar", inertia_ratio_norm_bound, problem.model, rng,
                            samples=ms, rtol=s.norm_rtol, max_boxes=s.norm_boxes,
                            joint_ranges=problem.joint_ranges))
    alpha_info = None
    if form == "simplified":
        d_eta = _consistent(timed("delta_eta", delta_eta_bound, qss, e0,
                                  eta0=problem.observer_eta0()))
        l = level_set_l(ly, delta_e, d_eta.certified if d_eta.certified is not None
                        else d_eta.sampled)
        k3 = _consistent(timed("kappa3", kappa3_bound, qss, rng, samples=ms,
                               rtol=s.kappa3_rtol, max_boxes=s.kappa3_boxes))
        extra = 1.0
    else:
        fq = timed("quasi-steady state (full)", derive_full, problem, gamma_zeta, gamma_chi)
        p1, p2 = initial_psi_bounds(fq, e0, np.zeros(problem.model.n))
        d_psi1 = _consistent(vertex_norm_bound("delta_psi1", problem.model, p1, "psi1(0)"))
        d_eta = _consistent(vertex_norm_bound("delta_eta", problem.model, p2, "psi2(0)"))
        grid_rows = None
        if alpha is None:
            alpha, grid_rows = timed("alpha", choose_alpha, fq, ly, k1.sampled, delta_e,
                                     d_psi1.sampled, d_eta.sampled, period, rng)
            if alpha is None:
                alpha = 1.0
        elif not (np.isfinite(alpha) and alpha > 0):
            raise InputError("alpha", f"must be a positive number, got {alpha!r}")
        c1 = d_psi1.certified if d_psi1.certified is not None else d_psi1.sampled
        c2 = d_eta.certified if d_eta.certified is not None else d_eta.sampled
        l = ly.lambda_max * delta_e**2 + 0.5 * c1**2 + 0.5 * alpha * c2**2
        k3 = _consistent(timed("kappa3", theorem1_kappa3_bound, fq, alpha, rng,
                               samples=ms, max_boxes=s.kappa3_boxes))
        a2 = _consistent(kappa3_bound(qss, rng, samples=ms, gamma=fq.gamma_zeta,
                                      rtol=s.kappa3_rtol, max_boxes=s.kappa3_boxes))
        extra = max(1.0, alpha)
        c18 = condition18(cmm.certified or cmm.sampled, a2.certified or a2.sampled,
                          fq.gamma_zeta, fq.gamma_chi)
        alpha_info = {"alpha": alpha, "alpha1": cmm.to_json(), "alpha2": a2.to_json(),
                      "alpha0": alpha * float(np.linalg.norm(fq.gamma_zeta - fq.gamma_chi, 2)),
                      "condition18": c18, "delta_psi1": d_psi1.to_json(),
                      "gamma_zeta": fq.gamma_zeta.tolist(), "gamma_chi": fq.gamma_chi.tolist(),
                      "grid": grid_rows,
                      "note": "kappa3 is certified directly, so (18) is not needed for the "
                              "proof; alpha maximises the mu* of the sampled constants"}
    if form == "simplified":
        k2 = _consistent(timed("kappa2", kappa2_bound, qss, ly, l, period, cmm, rng,
                               samples=s.samples, rtol=s.kappa2_rtol,
                               max_boxes=s.kappa2_boxes))
    else:
        k2 = _consistent(timed("kappa2", theorem1_kappa2_bound, fq, alpha, ly, l, period, cmm,
                               rng, s.samples, s.kappa2_boxes, rtol=s.kappa2_rtol))
    consts = {"delta_eta": d_eta, "kappa1": k1, "kappa2": k2, "kappa3": k3}
    missing = [f"{k} ({b.reason})" for k, b in consts.items() if b.certified is None]
    if not a1["certified"]:
        missing.append(f"Assumption 1 ({a1['reason']})")
    # the constants and Assumption 1 hold over the joint ranges: the level set must stay inside
    a1["level_set_in_joint_ranges"] = level_set_in_joint_ranges(problem, ly.P_e, l)
    if not a1["level_set_in_joint_ranges"]["ok"]:
        missing.append(f"joint ranges ({a1['level_set_in_joint_ranges']['reason']})")
    theorem = None
    if not missing:
        theorem = theorem2_design(k1.certified, k2.certified, k3.certified, ly.lam,
                                  ly.lambda_max, ly.lambda_min, l, problem.eps, extra=extra)
    certified = theorem is not None and theorem.mu_star is not None
    name = "Theorem 2" if form == "simplified" else "Theorem 1"
    bandwidth = (None if not certified
                 else float(np.linalg.eigvalsh(problem.gamma)[-1]) / theorem.mu_star)
    status = "certified" if certified else "not certified"
    if certified and not bandwidth <= s.max_bandwidth:
        status = "not realisable"
        certified = False
        verdict = (f"Not realisable: {name} certifies mu* = {theorem.mu_star:.4g}, an observer "
                   f"bandwidth Gamma/mu* = {bandwidth:.3g} rad/s above the realisable "
                   f"{s.max_bandwidth:.3g} rad/s (setting max_bandwidth).")
    elif certified:
        verdict = (f"Certified by {name}: every 0 < mu < mu* = {theorem.mu_star:.4g} keeps "
                   f"limsup ||q_r - q|| <= eps = {problem.eps:g} for every plant in the box.")
    elif missing:
        verdict = "Not certified: " + "; ".join(missing) + "."
    else:
        verdict = f"Not certified: {theorem.reason}."
    settings = {**s.to_json(), "period": period, "command": command}
    cert = Certificate(problem, ly, delta_e, d_eta, l, k1, k2, k3, cmm, theorem, certified,
                       verdict, settings, timings, assumption1=a1, form=form,
                       alpha=alpha_info, extra=extra, status=status, bandwidth=bandwidth)
    if mu is not None:
        if all(b.certified is not None for b in (k1, k2, k3)):
            q = theorem2_eps_for_mu(mu, k1.certified, k2.certified, k3.certified, ly.lam,
                                    ly.lambda_max, ly.lambda_min, l, extra=extra)
            cert.mu_query = {"mu": mu, "eps_guaranteed": q.eps_guaranteed
                             if math.isfinite(q.eps_guaranteed) else None,
                             "eps_bar": q.eps_bar, "reason": q.reason}
        else:
            cert.mu_query = {"mu": mu, "eps_guaranteed": None,
                             "reason": "the constants are not all certified"}
    if audit is None:
        audit = problem.name == "paper-2dof" and form == "simplified"
    if audit:
        cert.audit = timed("paper audit", paper_audit, cert)
    if validate_design and status != "not realisable":
        mu_val = mu if mu is not None else (theorem.mu_star if certified else None)
        if mu_val is not None:
            ctrl = (problem.controller("dob", mu=mu_val) if form == "simplified" else
                    problem.controller("dob-full", mu=mu_val, gamma_zeta=alpha_info["gamma_zeta"],
                                       gamma_chi=alpha_info["gamma_chi"]))
            worst = [(f"worst case of {b.name}", b.worst_case["theta"])
                     for b in (k1, k2, k3, cmm) if "theta" in (b.worst_case or {})]
            cert.validation = timed("validation", validate, problem, mu_val, seed=s.seed,
                                    random_plants=s.random_plants, controller=ctrl,
                                    extra_plants=worst, max_steps=s.validation_max_steps)
    timings["total"] = sum(timings.values())
    return cert
