"""Stage 7 of the pipeline: from the problem to a certified design.

``certify(problem)`` gathers the evidence (:mod:`dob_design.evidence`: the Lyapunov quantities,
the level set and every constant, sampled and certified, each computed once), asks every theorem
that applies (:mod:`dob_design.theorems`: the sharp certificate and Theorem 2 for the simplified
DOB, Theorem 1 for the full DOB) for its mu*, and takes as the design the theorem that certifies
the largest mu.  A design needing more than the realisable bandwidth is "not realisable".  The
design is then validated by simulation against every certified bound (a run above one is a
failed certificate) and, for the paper's example, audited against the published numbers.
"""

from __future__ import annotations

import copy
import json
import platform
from dataclasses import dataclass, field
from enum import Enum
from importlib import metadata
from pathlib import Path

import numpy as np

from .audit import paper_audit
from .bounds import Bound
from .budget import wall_clock_cap
from .errors import InputError
from .evidence import Evidence
from .lyapunov import ErrorLyapunov
from .problem import Problem
from .settings import Settings
from .theorems import TheoremResult
from .theorems.base import Design
from .theorems.energy import Energy
from .theorems.direction import Direction
from .theorems.sharp import Sharp
from .theorems.theorem1 import Theorem1
from .theorems.theorem2 import Theorem2
from .engine import Engine
from .falsify import SIMULATION_FLOOR, campaign
from .validation import boundary_starts, loop_limit, validate

__all__ = ["Certificate", "Status", "certify", "SCHEMA", "SIMULATION_FLOOR"]

SCHEMA = "dob-design certificate 2"


#: the packages a certificate names, each with the distributions that may provide it (cvxpy
#: is installed as cvxpy-base, without bundled solvers)
_VERSIONED = {"dob-design": ("dob-design",), "casadi": ("casadi",), "numpy": ("numpy",),
              "scipy": ("scipy",), "cvxpy": ("cvxpy-base", "cvxpy"), "clarabel": ("clarabel",),
              "python-flint": ("python-flint",)}


def _versions() -> dict:
    """The versions of Python and of the packages that compute a certificate (a package that
    is not installed is left out)."""
    out = {"python": platform.python_version()}
    for name, dists in _VERSIONED.items():
        for dist in dists:
            try:
                out[name] = metadata.version(dist)
                break
            except metadata.PackageNotFoundError:
                continue
    return out


def _utc_now() -> str:
    from datetime import datetime, timezone

    return datetime.now(timezone.utc).strftime("%Y-%m-%dT%H:%M:%SZ")


class Status(str, Enum):
    """The outcome of :func:`certify`; its value is the certificate's JSON ``status``.

    A ``str`` enum: ``Status.CERTIFIED == "certified"`` holds, and it prints as its value.
    """

    CERTIFIED = "certified"
    NOT_CERTIFIED = "not certified"
    NOT_REALISABLE = "not realisable"
    FAILED_VALIDATION = "failed validation"

    __str__ = str.__str__
    __format__ = str.__format__


@dataclass(repr=False)
class Certificate:
    """A design for a problem, with its evidence and every theorem's verdict (:meth:`to_json`).

    ``status`` is a :class:`Status` (certified, not certified, not realisable, failed
    validation); ``design`` the chosen theorem's :class:`~dob_design.theorems.base.Design`,
    ``designs`` all of them by name; ``constants`` every certified constant by name.

    A certificate read back by :meth:`from_json` has no ``problem`` and no ``lyapunov``
    (a file holds their numbers, not the model); its :meth:`to_json` returns the data read.
    """

    problem: Problem | None
    lyapunov: ErrorLyapunov | None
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
    status: Status = Status.NOT_CERTIFIED
    bandwidth: float | None = None
    designs: dict = field(default_factory=dict)
    design: Design | None = None
    #: the JSON a certificate was read from (None for a fresh one)
    source: dict | None = None
    computation: dict | None = None
    #: the implementation section (dob_design.implementation.analysis), when computed
    implementation: dict | None = None
    #: every branch and bound's partition by constant name (:mod:`dob_design.proof`; not in
    #: to_json: written to the proof file by :meth:`write_proof`)
    partitions: dict = field(default_factory=dict, repr=False)
    #: the ``proof`` entry of the JSON (set by :meth:`write_proof`, or read from a file)
    proof: dict | None = None

    def __setattr__(self, name, value):
        # the status is always a Status, however it is set ("certified" or Status.CERTIFIED)
        if name == "status":
            try:
                value = Status(value)
            except ValueError:
                raise InputError("status", f"must be one of "
                                 f"{', '.join(s.value for s in Status)}, got {value!r}") from None
        object.__setattr__(self, name, value)

    @property
    def mu_star(self) -> float | None:
        """mu* of the design (the theorem that certifies the largest mu)."""
        return None if self.design is None else self.design.mu_star

    @property
    def eps(self) -> float:
        return self.problem.eps if self.source is None else self.source["eps"]

    @property
    def constants(self) -> dict:
        """Every constant by its certificate key: kappa1, ||M^-1 M_bar|| (``norm_Minv_Mbar``),
        kappa2, kappa3, delta_eta, and alpha1, alpha2 of Theorem 1 (full form)."""
        out = {"kappa1": self.kappa1, "norm_Minv_Mbar": self.inertia_ratio,
               "kappa2": self.kappa2, "kappa3": self.kappa3, "delta_eta": self.delta_eta}
        for key in ("alpha1", "alpha2"):
            if isinstance((self.alpha or {}).get(key), dict):
                out[key] = Bound.from_json(key, self.alpha[key])
        return out

    @classmethod
    def from_json(cls, data) -> "Certificate":
        """A certificate from :meth:`to_json` data: a dict, JSON text or a path to a file.

        The data is checked against the versioned JSON Schema
        (``dob_design/schema/certificate-2.json``) first.

        Raises
        ------
        InputError
            Not JSON, or not a certificate of the current schema (the message names the
            first offending key).
        """
        from .schema import check_certificate

        name = None
        if isinstance(data, Path):
            name = str(data)
            if not data.is_file():
                raise InputError("certificate", f"{data} is not a file")
            data = data.read_text(encoding="utf-8")
        if isinstance(data, (str, bytes)):
            try:
                data = json.loads(data)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                raise InputError("certificate", f"{name or 'the text'} is not valid JSON "
                                 f"({exc})") from None
        check_certificate(data, "certificate", name)
        data = copy.deepcopy(data)
        designs = {k: Design(k, d["title"], d["mu_star"], d["limit"], d["reason"],
                             {x: y for x, y in d.items()
                              if x not in ("title", "mu_star", "limit", "reason")})
                   for k, d in data["theorems"].items()}
        th = None
        if data["eps_bar"] is not None:
            paper = designs.get("theorem2") or designs.get("theorem1")
            th = TheoremResult(data["eps_bar1"], data["eps_bar2"], data["eps_bar"],
                               None if paper is None else paper.mu_star, data["eps"],
                               None if paper is None else paper.reason)
        level = data["level_set"]
        repro = {k: v for k, v in data["reproducibility"].items() if k != "versions"}
        return cls(None, None, level["delta_e"], Bound.from_json("delta_eta", level["delta_eta"]),
                   level["l"], Bound.from_json("kappa1", data["kappa1"]),
                   Bound.from_json("kappa2", data["kappa2"]),
                   Bound.from_json("kappa3", data["kappa3"]),
                   Bound.from_json("norm_Minv_Mbar", data["norm_Minv_Mbar"]), th,
                   data["certified"], data["verdict"], repro, dict(data["timings"]),
                   assumption1=data["assumption_1"], form=data["controller"],
                   alpha=data["alpha"], mu_query=data["mu_query"],
                   validation=data["validation"], audit=data["paper_audit"],
                   status=data["status"], bandwidth=data["bandwidth_found"], designs=designs,
                   design=designs.get(data["design"]["theorem"]), source=data,
                   computation=data.get("computation"),
                   implementation=data.get("implementation"), proof=data.get("proof"))

    def __repr__(self) -> str:
        from .display import certificate_repr

        return certificate_repr(self)

    def _repr_html_(self) -> str:
        from .display import certificate_html

        return certificate_html(self)

    def to_json(self) -> dict:
        """The certificate as JSON-ready data (schema ``dob-design certificate 2``)."""
        if self.source is not None:
            return copy.deepcopy(self.source)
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
            "design": {"theorem": None if self.design is None else self.design.theorem,
                       "title": None if self.design is None else self.design.title,
                       "mu_star": self.mu_star if self.certified else None,
                       "bandwidth_star": self.bandwidth if self.certified else None,
                       "limit": None if self.design is None else self.design.limit,
                       "metric": None if self.design is None
                       else self.design.details.get("metric"),
                       "metric_reason": None if self.design is None
                       else self.design.details.get("metric_reason")},
            "theorems": {k: d.to_json() for k, d in self.designs.items()},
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
            "certified": self.certified, "status": self.status.value, "verdict": self.verdict,
            "equations": ["(4) computed torque", "(21)-(22) simplified DOB",
                          "(23) closed loop in (e, eta)", "(24)/(26) eta* (repaired)",
                          "(25) V = e' P_e e + eta~' eta~ / 2", "Theorem 2",
                          "Assumption 1 (m- I <= M <= m+ I)"],
            "created": _utc_now(),
            "mu_query": self.mu_query, "validation": self.validation,
            "paper_audit": self.audit, "timings": self.timings,
            "reproducibility": {"versions": _versions(), **self.settings},
            "computation": self.computation,
            "implementation": self.implementation,
            "proof": self.proof,
        }

    def write_proof(self, json_path) -> dict:
        """Write the partitions of every branch and bound next to the certificate
        ``json_path`` (``c.proof.npz`` for ``c.json``, :mod:`dob_design.proof`) and record the
        file in the JSON's ``proof`` entry; returns that entry."""
        from .proof import write_proof

        self.proof = write_proof(self.partitions, Path(json_path))
        if self.source is not None:
            self.source["proof"] = self.proof
        return self.proof


def _falsify(validation: dict, mu: float, theorems, ev, conditions) -> list[dict]:
    """Each theorem's certified ultimate bound at mu against the worst simulated steady error
    (max of ||q_r - q|| over the second half of every run, the campaign's certified-class runs
    included).  A bound is broken when the simulation exceeds it by more than the simulation's
    accuracy, SIMULATION_FLOOR."""
    out = []
    sims = [validation["max_steady_state_error"]]
    worst = ((validation.get("campaign") or {}).get("certified_class") or {}).get("worst_steady")
    if worst is not None:
        sims.append(worst["steady_state_error"])
    sims = [v for v in sims if v is not None]
    if not sims or conditions:
        return out
    sim = max(sims)
    for t in theorems:
        eps_t, _ = t.guarantee(ev, mu)
        if eps_t is not None:
            out.append({"theorem": t.name, "certified": eps_t, "simulated": sim,
                        "ratio": eps_t / sim if sim > 0 else None,
                        "holds": sim <= eps_t + SIMULATION_FLOOR,
                        "below_simulation_accuracy": eps_t < SIMULATION_FLOOR})
    return out


def _weighted_sets(designs: dict) -> list:
    """The weighted level sets (w, l_w) of the theorems (the sharp theorem's Omega_w), which
    the campaign's starts must lie in besides Omega_l."""
    out = []
    for d in designs.values():
        w, lw = d.details.get("w"), d.details.get("l_w")
        if w is not None and lw is not None and w != 1.0:
            out.append((float(w), float(lw)))
    return out


def certify(problem: Problem, settings: Settings | None = None, mu: float | None = None,
            validate_design: bool = True, audit: bool | None = None, progress=None,
            command: str | None = None, form: str = "simplified", gamma_zeta=None,
            gamma_chi=None, alpha: float | None = None, theorem: str | None = None,
            engine: Engine | None = None, implementation: dict | bool = False) -> Certificate:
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
    theorem : str, optional
        Design by this theorem only ("theorem2", "theorem1"); by default every theorem that
        applies to the form is asked and the one certifying the largest mu is the design.
    engine : Engine, optional
        Where the kappa2 / K(rho) sub-domains and the campaign's runs are computed
        (:class:`~dob_design.engine.Engine`; in this process by default).  The certificate
        is the same on every engine; its ``computation`` field records how it was computed.
    implementation : bool or dict
        Also compute the ``implementation`` section (design window at the control rate,
        certified torque peak, sampled-data runs: :func:`dob_design.implementation.analysis.
        implementation_section`, a dict gives its keyword arguments); simplified DOB only.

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
        engine = Engine() if engine is None else engine
        first = len(engine.tasks)
        cert = _certify(problem, s, mu, validate_design, audit, progress, command, form,
                        gamma_zeta, gamma_chi, alpha, theorem, engine)
        record = engine.computation()
        record["task_list"] = record["task_list"][first:]
        cert.computation = record
        if implementation and form == "simplified":
            from .implementation.analysis import implementation_section

            opts = implementation if isinstance(implementation, dict) else {}
            opts = {"seed": s.seed, "runs": s.sampled_runs, "t_final": s.sampled_t_final,
                    "torque_boxes": min(s.torque_boxes, s.kappa2_boxes), **opts}
            if progress is not None:
                opts.setdefault("progress", progress)
            cert.implementation = implementation_section(problem, cert.to_json(), **opts)
            cert.timings["implementation"] = cert.implementation["timings"]["total"]
        return cert


def metric_choice(designs: dict, chosen: Design) -> dict | None:
    """Which metric of the observer error decided the design (the Euclidean one of the sharp
    theorem and Theorem 2, or the inertia metric ||eta~||_{M_bar(q)}) and why; None when the
    inertia-metric theorem was not asked."""
    energy = designs.get("energy")
    if energy is None:
        return None
    euclid = [d for k, d in designs.items() if k != "energy" and d.mu_star is not None]
    e_mu = max((d.mu_star for d in euclid), default=None)
    i_mu = energy.mu_star
    if chosen.mu_star is None:
        return {"metric": None, "metric_reason": "Neither metric certifies a design (inertia "
                f"metric: {energy.reason})."}
    metric = "inertia" if chosen.theorem == "energy" else "euclidean"
    show = lambda m: "not certified" if m is None else f"mu* = {m:.4g}"  # noqa: E731
    why = (f"Metric: {metric} ({'inertia' if metric == 'inertia' else 'Euclidean'} metric "
           f"{show(i_mu if metric == 'inertia' else e_mu)} against the "
           f"{'Euclidean' if metric == 'inertia' else 'inertia'} metric's "
           f"{show(e_mu if metric == 'inertia' else i_mu)}"
           + (f": {energy.reason}" if i_mu is None and energy.reason else "") + ").")
    return {"metric": metric, "metric_reason": why,
            "mu_star_euclidean": e_mu, "mu_star_inertia": i_mu}


#: The theorems dob-design knows, by controller form (one module each in dob_design/theorems).
THEOREMS = {"simplified": (Sharp(), Direction(), Energy(), Theorem2()), "full": (Theorem1(),)}


def _certify(problem, s: Settings, mu, validate_design, audit, progress, command, form,
             gamma_zeta, gamma_chi, alpha, theorem=None, engine=None) -> Certificate:
    ev = Evidence(problem, s, form, progress=progress, gamma_zeta=gamma_zeta,
                  gamma_chi=gamma_chi, alpha=alpha, engine=engine)
    theorems = THEOREMS[form]
    if theorem is not None:
        theorems = tuple(t for t in theorems if t.name == theorem)
        if not theorems:
            known = ", ".join(t.name for t in THEOREMS[form])
            raise InputError("--theorem", f"{theorem!r} does not apply to the {form} DOB; "
                             f"use {known}")
    # every constant any applicable theorem needs, computed once (each has its own random
    # stream, so the order only sets the order of the timings)
    for name in ("kappa1", "norm_Minv_Mbar", "delta_eta", "kappa3", "kappa2"):
        if any(name in t.needs for t in theorems):
            ev.get(name)
    conditions = ev.conditions()
    designs = {}
    for t in theorems:
        # the inertia-metric theorem proves positivity of M itself on its domain
        # (lambda_min(M) >= s_minus lambda_min(M_bar) > 0): Assumption 1 is not its condition
        cond = [c for c in conditions if not (t.name == "energy"
                                              and c.startswith("Assumption 1"))]
        if cond:
            designs[t.name] = Design(t.name, t.title, None, reason="; ".join(cond))
        else:
            designs[t.name] = t.design(ev, problem.eps)
    # each theorem's certified eps over a common log grid of mu (the report's central chart)
    if not conditions:
        tops = [d.details.get("mu_invariance") or d.mu_star for d in designs.values()]
        tops = [m for m in tops if m]
        if tops:
            grid = np.geomspace(max(tops) * 1e-6, max(tops), 25)
            for t in theorems:
                designs[t.name].details["eps_curve"] = [
                    {"mu": float(m), "eps": t.guarantee(ev, float(m))[0]} for m in grid]
    # the design: the theorem that certifies the largest mu
    chosen = max(designs.values(), key=lambda d: -1.0 if d.mu_star is None else d.mu_star)
    gamma_max = float(np.linalg.eigvalsh(problem.gamma)[-1])
    for d in designs.values():
        d.details["bandwidth_star"] = None if d.mu_star is None else gamma_max / d.mu_star
    certified = chosen.mu_star is not None
    bandwidth = chosen.details["bandwidth_star"]
    status = Status.CERTIFIED if certified else Status.NOT_CERTIFIED
    name = chosen.title
    if certified and not bandwidth <= s.max_bandwidth:
        status = Status.NOT_REALISABLE
        certified = False
        verdict = (f"Not realisable: {name} certifies mu* = {chosen.mu_star:.4g}, an observer "
                   f"bandwidth Gamma/mu* = {bandwidth:.3g} rad/s above the realisable "
                   f"{s.max_bandwidth:.3g} rad/s (setting max_bandwidth).")
    elif certified:
        verdict = (f"Certified by {name}: every 0 < mu < mu* = {chosen.mu_star:.4g} keeps "
                   f"limsup ||q_r - q|| <= eps = {problem.eps:g} for every plant in the box.")
    else:
        verdict = f"Not certified: {chosen.reason}."
    metric = metric_choice(designs, chosen)
    if metric is not None:
        chosen.details.update(metric)
        verdict = f"{verdict} {metric['metric_reason']}"
    paper = designs.get("theorem2") or designs.get("theorem1")
    th = None
    if paper is not None and paper.details.get("eps_bar") is not None:
        th = TheoremResult(paper.details["eps_bar1"], paper.details["eps_bar2"],
                           paper.details["eps_bar"], paper.mu_star, problem.eps, paper.reason)
    settings = {**s.to_json(), "period": ev.period, "command": command}
    cert = Certificate(problem, ev.lyapunov, ev.delta_e, ev.get("delta_eta"), ev.l,
                       ev.get("kappa1"), ev.get("kappa2"), ev.get("kappa3"),
                       ev.get("norm_Minv_Mbar"), th, certified, verdict, settings, ev.timings,
                       assumption1=ev.assumption1, form=form, alpha=ev.alpha_info(),
                       extra=max(1.0, ev.alpha) if form == "full" else 1.0, status=status,
                       bandwidth=bandwidth,
                       designs=designs, design=chosen)
    if mu is not None:
        by, why = {}, {}
        for t in theorems:
            by[t.name], why[t.name] = (None, designs[t.name].reason) if conditions else \
                t.guarantee(ev, mu)
        finite = [v for v in by.values() if v is not None]
        best = min(finite) if finite else None
        cert.mu_query = {"mu": mu, "eps_guaranteed": by, "reasons": why, "eps": best,
                         "certified_for_eps": best is not None and best <= problem.eps,
                         "reason": None if finite else "; ".join(
                             f"{k}: {v}" for k, v in why.items() if v)}
    if audit is None:
        audit = problem.name == "paper-2dof" and form == "simplified"
    if audit:
        cert.audit = ev.timed("paper audit", paper_audit, cert)
    if validate_design and status != "not realisable":
        worst = [(f"worst case of {b.name}", b.worst_case["theta"])
                 for b in (cert.kappa1, cert.kappa2, cert.kappa3, cert.inertia_ratio)
                 if "theta" in (b.worst_case or {})]

        def run(mu_val):
            ctrl = (problem.controller("dob", mu=mu_val) if form == "simplified" else
                    problem.controller("dob-full", mu=mu_val, gamma_zeta=cert.alpha["gamma_zeta"],
                                       gamma_chi=cert.alpha["gamma_chi"]))
            starts = (boundary_starts(ev, mu_val, s.boundary_starts, _weighted_sets(designs))
                      if form == "simplified" else [])
            out = ev.timed("validation", validate, problem, mu_val, seed=s.seed,
                        random_plants=s.random_plants, controller=ctrl, extra_plants=worst,
                        max_steps=s.validation_max_steps, starts=starts, engine=engine)
            if form == "simplified" and s.validation_runs and not conditions:
                bounds = {t.name: t.guarantee(ev, mu_val)[0] for t in theorems}
                out["campaign"] = ev.timed(
                    "validation campaign", campaign, problem, mu_val, ev.lyapunov.P_e, ev.l,
                    bounds, runs=s.validation_runs, seed=s.seed, engine=engine, qss=ev.qss,
                    t_final=out["t_final"], max_steps=s.validation_max_steps,
                    weighted=_weighted_sets(designs))
                out["campaign"].pop("runs_detail")
            out["against_certificates"] = _falsify(out, mu_val, theorems, ev, conditions)
            return out

        if certified:
            cert.validation = run(chosen.mu_star)
            if form == "simplified" and s.limit_steps and s.limit_runs and not conditions:
                cert.validation["simulated_limit"] = ev.timed(
                    "simulated limit", loop_limit, ev, chosen.mu_star, worst,
                    _weighted_sets(designs), cert.validation["t_final"], engine)
        if mu is not None:
            if cert.validation is None:
                cert.validation = run(mu)
            else:
                cert.mu_query["validation"] = run(mu)
        broken = [f"{v['theorem']} at mu = {val['mu']:.4g}: simulated {v['simulated']:.4g} > "
                  f"certified {v['certified']:.4g}"
                  for val in (cert.validation, (cert.mu_query or {}).get("validation"))
                  if val is not None for v in val["against_certificates"] if not v["holds"]]
        if broken:
            cert.status, cert.certified = "failed validation", False
            cert.verdict = ("FAILED VALIDATION: a simulated run exceeds a certified bound ("
                            + "; ".join(broken) + "): the certificate is wrong.")
    cert.partitions = {name: b.partition for name, b in ev.bounds.items()
                       if b.partition is not None and b.certified is not None}
    for t in theorems:
        # the direction-aware bound's second-order norms (when its design computed them)
        if hasattr(t, "partitions") and designs[t.name].details.get("second_order"):
            cert.partitions.update(t.partitions(ev))
    ev.timings["total"] = sum(ev.timings.values())
    return cert
