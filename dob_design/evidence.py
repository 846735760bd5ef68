"""The evidence of a certificate: every constant a theorem needs, computed once, on first use.

:class:`Evidence` is what the theorems of :mod:`dob_design.theorems` read.  Each constant is a
:class:`~dob_design.bounds.Bound` (sampled and certified); a constant that several theorems
need is computed once.  Every constant draws its random numbers from a stream of its own
(seeded by the settings' seed and the constant's name), so the certificate does not depend on
which theorem asked first.
"""

from __future__ import annotations

import dataclasses
import math
import time
import zlib

import numpy as np

from .bounds import (Bound, delta_eta_bound, inertia_ratio_norm_bound, kappa1_bound,
                     kappa3_bound)
from .bounds.boundary_rate import BoundaryRate, boundary_rate_mu
from .bounds.constants import consistent, theorem1_kappa3_bound, vertex_norm_bound
from .bounds.kappa2 import kappa2_bounds, kappa2_sampled
from .bounds.lmi import assumption1_lmi
from .energy_evidence import EnergyEvidence
from .errors import InputError
from .lyapunov import error_lyapunov, level_set_l, peak_gains, rho_level_l
from .problem import Problem, level_set_in_joint_ranges
from .quasi_steady_state import derive, derive_full
from .rigorous.compiled import memo
from .rigorous.rounding import up as _up, up_sum
from .settings import Settings
from .theorems.theorem1 import (choose_alpha, condition18, initial_psi_bounds,
                                theorem1_kappa2_bound)

__all__ = ["Evidence", "consistent"]

#: :func:`~dob_design.lyapunov.peak_gains` by what it reads of the error loop (A_e and the
#: proved bounds of lambda(P_e)): the same proof for every problem with the same gains Kp, Kd
#: (about a second of Arb arithmetic), done once per process (verify recomputes it by itself)
_GAINS: dict = {}


class Evidence(EnergyEvidence):
    """The constants of one problem, controller form and settings, computed on first use.

    ``get(name)`` returns the :class:`Bound` of ``kappa1``, ``norm_Minv_Mbar``, ``kappa2``,
    ``kappa3`` or ``delta_eta`` (for the full form: those of Theorem 1, plus ``delta_psi1`` and
    ``alpha2``).  ``lyapunov``, ``delta_e``, ``l``, ``period``, ``assumption1`` and
    ``conditions()`` (what every theorem needs besides its constants) are attributes.  The
    constants of the inertia-metric theorem (``energy_*``, ``kappa2_E``, ``K_E``) come from its
    base class :class:`~dob_design.energy_evidence.EnergyEvidence`.
    """

    def __init__(self, problem: Problem, settings: Settings, form: str = "simplified",
                 progress=None, gamma_zeta=None, gamma_chi=None, alpha: float | None = None,
                 engine=None):
        self.problem, self.settings, self.form = problem, settings, form
        self.engine = engine  # runs the sub-domains of every branch and bound (dob_design.engine)
        self.timings: dict = {}
        self._step = progress or (lambda name: None)
        self.bounds: dict = {}
        self._cache: dict = {}
        self.joint_checks: dict = {}  # level-set name -> joint-range check
        self._gz, self._gc, self._alpha_in = gamma_zeta, gamma_chi, alpha
        if alpha is not None and not (np.isfinite(alpha) and alpha > 0):
            raise InputError("alpha", f"must be a positive number, got {alpha!r}")
        self.lyapunov = self.timed("lyapunov", error_lyapunov, problem.Kp, problem.Kd)
        qr = problem.reference(0.0)
        self.e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
        self.delta_e = float(np.linalg.norm(self.e0))
        self.period = problem.closed_loop(problem.controller("ctc")).period

    # -- bookkeeping -------------------------------------------------------------------------

    def timed(self, name, fn, *args, **kw):
        """``fn(*args, **kw)``, announced to the progress callback as ``name`` and its time
        added to ``timings[name]``."""
        self._step(name)
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        return out

    def rng(self, name: str) -> np.random.Generator:
        """The random stream of one constant: the seed and the constant's name."""
        return np.random.default_rng([self.settings.seed, zlib.crc32(name.encode())])

    def pending(self, keys, values) -> list:
        """The (key, value) pairs whose bound is not computed yet (each key once)."""
        return [(k, v) for k, v in dict(zip(keys, values)).items() if k not in self.bounds]

    def once(self, key, make):
        """``make()`` on the first call with ``key``, the kept value afterwards: every piece a
        theorem needs besides its constants is computed once per evidence."""
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    # -- shared pieces ----------------------------------------------------------------------

    @property
    def tasks(self):
        """Where the matrix and metric branch and bounds run: this evidence's engine, in the
        settings' sub-domains (:class:`~dob_design.bounds.parts.Tasks`)."""
        from .bounds.parts import Tasks

        s = self.settings
        return Tasks(self.engine, s.kappa2_parts, s.kappa2_part_boxes, self.problem)

    @property
    def qss(self):
        return self.once("qss", lambda: self.timed("quasi-steady state", derive, self.problem))

    @property
    def fqss(self):
        return self.once("fqss", lambda: self.timed("quasi-steady state (full)", derive_full,
                                                     self.problem, self._gz, self._gc))

    @property
    def assumption1(self) -> dict:
        s = self.settings
        return self.once("a1", lambda: self.timed(
            "assumption 1", assumption1_lmi, self.problem.model,
            joint_ranges=self.problem.joint_ranges, seed=s.seed, max_boxes=s.lmi_boxes,
            tasks=self.tasks))

    @property
    def gains(self):
        """Certified peak-to-peak gains gamma1, gamma2 of the error loop."""
        ly = self.lyapunov
        key = (ly.A_e.shape, np.asarray(ly.A_e, dtype=float).tobytes(), ly.lambda_max,
               ly.lambda_min)
        return self.once("gains", lambda: self.timed(
            "peak gains", memo, _GAINS, key, lambda: peak_gains(ly)))

    def conditions(self) -> list[str]:
        """Why no theorem may be applied (Assumption 1, the joint ranges), or []."""
        out = []
        a1 = self.assumption1
        if not a1["certified"]:
            out.append(f"Assumption 1 ({a1['reason']})")
        jr = self.joint_ranges_check("Omega_l", self.l)
        a1["level_set_in_joint_ranges"] = jr
        if not jr["ok"]:
            out.append(f"joint ranges ({jr['reason']})")
        return out

    def joint_ranges_check(self, name: str, level: float) -> dict:
        """Whether the level set named ``name``, on which e' P_e e <= ``level``, keeps the loop
        inside the joint ranges over which the matrix constants hold
        (:func:`~dob_design.problem.level_set_in_joint_ranges`); every result is kept in
        ``joint_checks`` for the certificate."""
        jr = self.once(("joints", name, level), lambda: level_set_in_joint_ranges(
            self.problem, self.lyapunov.P_e, level))
        self.joint_checks[name] = {"level": level, **jr}
        return jr

    # -- the constants ----------------------------------------------------------------------

    def get(self, name: str) -> Bound:
        if name not in self.bounds:
            make = {"kappa1": self._kappa1, "norm_Minv_Mbar": self._norm,
                    "delta_eta": self._delta_eta, "kappa3": self._kappa3,
                    "kappa2": self._kappa2, "delta_psi1": self._delta_psi1,
                    "alpha2": self._alpha2}.get(name)
            if make is None:
                raise KeyError(name)
            self.bounds[name] = consistent(make())
        return self.bounds[name]

    def _kappa1(self):
        s = self.settings
        return self.timed("kappa1", kappa1_bound, self.qss, self.lyapunov, self.rng("kappa1"),
                          samples=s.matrix_samples, rtol=s.kappa1_rtol, max_boxes=s.kappa1_boxes,
                          tasks=self.tasks)

    def _norm(self):
        s = self.settings
        return self.timed("norm M^-1 M_bar", inertia_ratio_norm_bound, self.problem.model,
                          self.rng("norm_Minv_Mbar"), samples=s.matrix_samples, rtol=s.norm_rtol,
                          max_boxes=s.norm_boxes, joint_ranges=self.problem.joint_ranges,
                          tasks=self.tasks)

    def _delta_eta(self):
        if self.form == "full":
            return vertex_norm_bound("delta_eta", self.problem.model, self._psi0()[1],
                                     "psi2(0)")
        return self.timed("delta_eta", delta_eta_bound, self.qss, self.e0,
                          eta0=self.problem.observer_eta0())

    def _psi0(self):
        return self.once("psi0", lambda: initial_psi_bounds(self.fqss, self.e0,
                                                             np.zeros(self.problem.model.n)))

    def _delta_psi1(self):
        return vertex_norm_bound("delta_psi1", self.problem.model, self._psi0()[0], "psi1(0)")

    def _kappa3(self):
        s = self.settings
        if self.form == "full":
            return self.timed("kappa3", theorem1_kappa3_bound, self.fqss, self.alpha,
                              self.rng("kappa3"), samples=s.matrix_samples,
                              max_boxes=s.kappa3_boxes, tasks=self.tasks)
        return self.timed("kappa3", kappa3_bound, self.qss, self.rng("kappa3"),
                          samples=s.matrix_samples, rtol=s.kappa3_rtol, max_boxes=s.kappa3_boxes,
                          tasks=self.tasks)

    def _alpha2(self):
        s = self.settings
        return kappa3_bound(self.qss, self.rng("alpha2"), samples=s.matrix_samples,
                            gamma=self.fqss.gamma_zeta, rtol=s.kappa3_rtol,
                            max_boxes=s.kappa3_boxes, tasks=self.tasks)

    def _kappa2(self):
        s = self.settings
        cmm = self.get("norm_Minv_Mbar")
        if self.form == "full":
            return self.timed("kappa2", theorem1_kappa2_bound, self.fqss, self.alpha,
                              self.lyapunov, self.l, self.period, cmm, self.rng("kappa2"),
                              s.samples, s.kappa2_boxes, rtol=s.kappa2_rtol)
        return self._kappa2_one("kappa2", "kappa2", self.qss, self.l, s.theorem2_kappa2_work)

    def _kappa2_one(self, step: str, key: str, qss, level: float, max_boxes: int) -> Bound:
        """The kappa2 branch and bound (simplified DOB) over one period, the level set
        {e' P_e e + (w/2) ||eta~||^2 <= level} (w = ``qss.fast_weight``) and the box, named
        ``key``, with the settings' samples and gap, on this evidence's engine."""
        s = self.settings
        return self.kappa2_many(step, [(key, self.kappa2_spec(
            key, qss, level, self.get("norm_Minv_Mbar"), s.samples, s.kappa2_rtol, max_boxes,
            s.kappa2_starts))], self.engine)[0]

    def kappa2_spec(self, key: str, qss, level: float, c_MM: Bound, samples: int, rtol: float,
                     max_boxes: int, starts: int) -> dict:
        """The arguments of one kappa2 branch and bound named ``key`` (its own random stream)."""
        s = self.settings
        return dict(qss=qss, lyap=self.lyapunov, l=level, period=self.period, c_MM=c_MM,
                    rng=self.rng(key), samples=samples, starts=starts, rtol=rtol,
                    max_boxes=max_boxes, parts=s.kappa2_parts, part_boxes=s.kappa2_part_boxes)

    def kappa2_many(self, step: str, items: list, engine, method: str = "") -> list[Bound]:
        """The kappa2 branch and bounds of ``items`` [(key, spec)], their sub-domains as one
        task list per round (:func:`~dob_design.bounds.kappa2.kappa2_bounds`); each Bound is
        named by its key, ``method`` prefixed to its method, and checked (:func:`consistent`)."""
        out = self.timed(step, kappa2_bounds, [sp for _, sp in items], engine)
        for (key, _), b in zip(items, out):
            b.name = key
            b.method = method + b.method
        return [consistent(b) for b in out]

    # -- the sharp theorem: weighted level sets and shrinking sets ---------------------------

    def l_w(self, w: float) -> float:
        """The level l_w of Omega_w = {e' P_e e + (w/2) ||eta~||^2 <= l_w} that holds the initial
        set (w = 1: Omega_l)."""
        if w == 1.0:
            return self.l
        d_eta = self.value_of(self.get("delta_eta"))
        return level_set_l(self.lyapunov, self.delta_e, d_eta, w)

    def _weighted_qss(self, w: float):
        return self.once(f"qss_w({w:g})", lambda: dataclasses.replace(self.qss, fast_weight=w))

    def kappa2_w(self, w: float) -> Bound:
        """kappa2_w >= max ||d/dt eta*|| over one period, Omega_w and the box, always with the
        full budget (w = 1: Omega_l, Theorem 2's kappa2 when that had the full budget too)."""
        if w == 1.0 and self.settings.theorem2_kappa2_work == self.settings.kappa2_boxes:
            return self.get("kappa2")
        key = f"kappa2_w({w:g})"
        if key not in self.bounds:
            s = self.settings
            self.bounds[key] = self._kappa2_one("kappa2_w", key, self._weighted_qss(w),
                                                 self.l_w(w), s.kappa2_boxes)
        return self.bounds[key]

    def boundary_rate(self, w: float) -> dict | None:
        """The boundary-rate invariance test of Omega_w (:mod:`~dob_design.bounds.boundary_rate`)
        at the certified kappa3 and ||M^-1 M_bar||, as its JSON record; None when it is not
        run (``settings.boundary_boxes`` 0, a constant not certified, no period)."""
        def make():
            s = self.settings
            k3, cmm = self.get("kappa3").certified, self.get("norm_Minv_Mbar").certified
            if s.boundary_boxes <= 0 or k3 is None or cmm is None or self.period is None:
                return None
            br = self.timed("boundary rate", BoundaryRate, self._weighted_qss(w),
                            self.lyapunov, self.l_w(w), float(self.period), k3, cmm,
                            max_boxes=s.boundary_boxes)
            res = self.timed("boundary rate", boundary_rate_mu, br,
                             self.rng(f"boundary_rate({w:g})"), samples=s.boundary_samples,
                             max_boxes=s.boundary_boxes, rtol=s.kappa2_rtol)
            return {"w": w, **res.to_json()}
        return self.once(("boundary rate", w), make)

    def kappa2_w_sampled(self, w: float) -> float:
        """The largest ||d/dt eta*|| at ``settings.weight_samples`` seeded points of Omega_w (a
        value attained; the level-set weight is chosen on it)."""
        return self.once(f"kappa2_w~({w:g})", lambda: self.timed(
            "weight", kappa2_sampled, self._weighted_qss(w), self.lyapunov, self.l_w(w),
            self.period, self.rng(f"kappa2_w~({w:g})"), self.settings.weight_samples))

    def K_level(self, rho: float, w: float = 1.0) -> float:
        """A level l_rho with S(rho) inside {e' P_e e + ||eta~||^2 / 2 <= l_rho}.

        On S(rho) = Omega_w with ||e1|| <= gamma1 b rho, ||e2|| <= gamma2 b rho and ||eta~|| <=
        rho: e' P_e e <= min(l_w, lambda_max (gamma1^2 + gamma2^2) b^2 rho^2) and ||eta~||^2 / 2
        <= rho^2 / 2; for w >= 1, V <= V_w <= l_w as well."""
        g, b = self.gains, self.get("norm_Minv_Mbar").certified
        l_w = self.l_w(w)
        lr = rho_level_l(self.lyapunov, g, b, rho, l_w)
        return min(lr, l_w) if w >= 1.0 else lr

    def K(self, rho: float, w: float = 1.0) -> Bound:
        """K(rho) >= max ||d/dt eta*|| over S(rho), the kappa2 branch and bound over
        {V <= l_rho} (:meth:`K_level`)."""
        return self.K_all([rho], w)[0]

    def K_all(self, rhos, w: float = 1.0) -> list[Bound]:
        """:meth:`K` of every rho of ``rhos``; those not yet computed are certified together
        (their sub-domains one task list: they share the cores)."""
        keys = [f"K({rho:g})" if w == 1.0 else f"K({rho:g}, w={w:g})" for rho in rhos]
        todo = self.pending(keys, rhos)
        if todo:
            s = self.settings
            cmm = self.get("norm_Minv_Mbar")
            if cmm.certified is None:
                for key, _ in todo:
                    self.bounds[key] = Bound(key, "max", math.nan, None, "none", {},
                                              reason="||M^-1 M_bar|| is not certified")
            else:
                items = [(key, self.kappa2_spec(key, self.qss, self.K_level(rho, w), cmm,
                                                 min(s.samples, s.K_samples), s.K_rtol,
                                                 s.K_work, s.K_starts)) for key, rho in todo]
                for (key, _), b in zip(items, self.kappa2_many("K(rho)", items, self.engine)):
                    self.bounds[key] = b
        return [self.bounds[key] for key in keys]

    # -- the level set ----------------------------------------------------------------------

    @staticmethod
    def value_of(b: Bound) -> float:
        """The certified value of ``b``, else the attained one (for choices, never a proof)."""
        return b.certified if b.certified is not None else b.sampled

    @property
    def alpha(self) -> float:
        """The Theorem 1 weight: given, or chosen on a grid from sampled constants."""
        def choose():
            if self._alpha_in is not None:
                return float(self._alpha_in), None
            a, rows = self.timed("alpha", choose_alpha, self.fqss, self.lyapunov,
                                 self.get("kappa1").sampled, self.delta_e,
                                 self.get("delta_psi1").sampled, self.get("delta_eta").sampled,
                                 self.period, self.rng("alpha"))
            return (1.0 if a is None else a), rows
        return self.once("alpha", choose)[0]

    @property
    def l(self) -> float:
        """The level l of Omega_l (from the certified initial-set bounds where they exist)."""
        def make():
            d_eta = self.value_of(self.get("delta_eta"))
            if self.form == "full":
                c1 = self.value_of(self.get("delta_psi1"))
                return up_sum([_up(self.lyapunov.lambda_max * _up(self.delta_e * self.delta_e)),
                               _up(0.5 * _up(c1 * c1)),
                               _up(_up(0.5 * self.alpha) * _up(d_eta * d_eta))])
            return level_set_l(self.lyapunov, self.delta_e, d_eta)
        return self.once("l", make)

    def alpha_info(self) -> dict | None:
        """The Theorem 1 weight and its reference quantities (None for the simplified form)."""
        if self.form != "full":
            return None
        fq, alpha = self.fqss, self.alpha
        cmm, a2 = self.get("norm_Minv_Mbar"), self.get("alpha2")
        c18 = condition18(self.value_of(cmm), self.value_of(a2), fq.gamma_zeta, fq.gamma_chi)
        return {"alpha": alpha, "alpha1": cmm.to_json(), "alpha2": a2.to_json(),
                "alpha0": alpha * float(np.linalg.norm(fq.gamma_zeta - fq.gamma_chi, 2)),
                "condition18": c18, "delta_psi1": self.get("delta_psi1").to_json(),
                "gamma_zeta": fq.gamma_zeta.tolist(), "gamma_chi": fq.gamma_chi.tolist(),
                "grid": self._cache["alpha"][1],  # the grid rows of the choice
                "note": "kappa3 is certified directly, so (18) is not needed for the "
                        "proof; alpha maximises the mu* of the sampled constants"}
