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
from .bounds.constants import consistent, theorem1_kappa3_bound, vertex_norm_bound
from .bounds.kappa2 import kappa2_bounds, kappa2_sampled
from .bounds.lmi import assumption1_lmi
from .errors import InputError
from .lyapunov import error_lyapunov, level_set_l, peak_gains
from .problem import Problem, level_set_in_joint_ranges
from .quasi_steady_state import derive, derive_full
from .rigorous.rounding import down as _down, up as _up
from .settings import Settings
from .theorems.theorem1 import (choose_alpha, condition18, initial_psi_bounds,
                                theorem1_kappa2_bound)

__all__ = ["Evidence", "consistent"]

#: least work budget of the lambda_min(M_bar) branch and bound (the inertia metric; the UR5
#: example needs about 200,000 boxes of its five joints)
LAMBDA_MBAR_BOXES = 400_000


class Evidence:
    """The constants of one problem, controller form and settings, computed on first use.

    ``get(name)`` returns the :class:`Bound` of ``kappa1``, ``norm_Minv_Mbar``, ``kappa2``,
    ``kappa3`` or ``delta_eta`` (for the full form: those of Theorem 1, plus ``delta_psi1`` and
    ``alpha2``).  ``lyapunov``, ``delta_e``, ``l``, ``period``, ``assumption1`` and
    ``conditions()`` (what every theorem needs besides its constants) are attributes.
    """

    def __init__(self, problem: Problem, settings: Settings, form: str = "simplified",
                 progress=None, gamma_zeta=None, gamma_chi=None, alpha: float | None = None,
                 engine=None):
        self.problem, self.settings, self.form = problem, settings, form
        self.engine = engine  # runs the kappa2 / K(rho) sub-domains (dob_design.engine)
        self.timings: dict = {}
        self._step = progress or (lambda name: None)
        self._bounds: dict = {}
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
        self._step(name)
        t0 = time.perf_counter()
        out = fn(*args, **kw)
        self.timings[name] = self.timings.get(name, 0.0) + time.perf_counter() - t0
        return out

    def rng(self, name: str) -> np.random.Generator:
        """The random stream of one constant: the seed and the constant's name."""
        return np.random.default_rng([self.settings.seed, zlib.crc32(name.encode())])

    def _todo(self, keys, values) -> list:
        """The (key, value) pairs whose bound is not computed yet (each key once)."""
        return [(k, v) for k, v in dict(zip(keys, values)).items() if k not in self._bounds]

    def _once(self, key, make):
        if key not in self._cache:
            self._cache[key] = make()
        return self._cache[key]

    # -- shared pieces ----------------------------------------------------------------------

    @property
    def qss(self):
        return self._once("qss", lambda: self.timed("quasi-steady state", derive, self.problem))

    @property
    def fqss(self):
        return self._once("fqss", lambda: self.timed("quasi-steady state (full)", derive_full,
                                                     self.problem, self._gz, self._gc))

    @property
    def assumption1(self) -> dict:
        s = self.settings
        return self._once("a1", lambda: self.timed(
            "assumption 1", assumption1_lmi, self.problem.model,
            joint_ranges=self.problem.joint_ranges, seed=s.seed))

    @property
    def gains(self):
        """Certified peak-to-peak gains gamma1, gamma2 of the error loop."""
        return self._once("gains", lambda: self.timed("peak gains", peak_gains, self.lyapunov))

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
        jr = self._once(("joints", name, level), lambda: level_set_in_joint_ranges(
            self.problem, self.lyapunov.P_e, level))
        self.joint_checks[name] = {"level": level, **jr}
        return jr

    # -- the constants ----------------------------------------------------------------------

    def get(self, name: str) -> Bound:
        if name not in self._bounds:
            make = {"kappa1": self._kappa1, "norm_Minv_Mbar": self._norm,
                    "delta_eta": self._delta_eta, "kappa3": self._kappa3,
                    "kappa2": self._kappa2, "delta_psi1": self._delta_psi1,
                    "alpha2": self._alpha2}.get(name)
            if make is None:
                raise KeyError(name)
            self._bounds[name] = consistent(make())
        return self._bounds[name]

    def _kappa1(self):
        s = self.settings
        return self.timed("kappa1", kappa1_bound, self.qss, self.lyapunov, self.rng("kappa1"),
                          samples=s.matrix_samples, rtol=s.kappa1_rtol, max_boxes=s.kappa1_boxes)

    def _norm(self):
        s = self.settings
        return self.timed("norm M^-1 M_bar", inertia_ratio_norm_bound, self.problem.model,
                          self.rng("norm_Minv_Mbar"), samples=s.matrix_samples, rtol=s.norm_rtol,
                          max_boxes=s.norm_boxes, joint_ranges=self.problem.joint_ranges)

    def _delta_eta(self):
        if self.form == "full":
            return vertex_norm_bound("delta_eta", self.problem.model, self._psi0()[1],
                                     "psi2(0)")
        return self.timed("delta_eta", delta_eta_bound, self.qss, self.e0,
                          eta0=self.problem.observer_eta0())

    def _psi0(self):
        return self._once("psi0", lambda: initial_psi_bounds(self.fqss, self.e0,
                                                             np.zeros(self.problem.model.n)))

    def _delta_psi1(self):
        return vertex_norm_bound("delta_psi1", self.problem.model, self._psi0()[0], "psi1(0)")

    def _kappa3(self):
        s = self.settings
        if self.form == "full":
            return self.timed("kappa3", theorem1_kappa3_bound, self.fqss, self.alpha,
                              self.rng("kappa3"), samples=s.matrix_samples,
                              max_boxes=s.kappa3_boxes)
        return self.timed("kappa3", kappa3_bound, self.qss, self.rng("kappa3"),
                          samples=s.matrix_samples, rtol=s.kappa3_rtol, max_boxes=s.kappa3_boxes)

    def _alpha2(self):
        s = self.settings
        return kappa3_bound(self.qss, self.rng("alpha2"), samples=s.matrix_samples,
                            gamma=self.fqss.gamma_zeta, rtol=s.kappa3_rtol,
                            max_boxes=s.kappa3_boxes)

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
        return self._kappa2_many(step, [(key, self._kappa2_spec(
            key, qss, level, self.get("norm_Minv_Mbar"), s.samples, s.kappa2_rtol, max_boxes,
            8))], self.engine)[0]

    def _kappa2_spec(self, key: str, qss, level: float, c_MM: Bound, samples: int, rtol: float,
                     max_boxes: int, starts: int) -> dict:
        """The arguments of one kappa2 branch and bound named ``key`` (its own random stream)."""
        s = self.settings
        return dict(qss=qss, lyap=self.lyapunov, l=level, period=self.period, c_MM=c_MM,
                    rng=self.rng(key), samples=samples, starts=starts, rtol=rtol,
                    max_boxes=max_boxes, parts=s.kappa2_parts, part_boxes=s.kappa2_part_boxes)

    def _kappa2_many(self, step: str, items: list, engine, method: str = "") -> list[Bound]:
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
        d_eta = self._value(self.get("delta_eta"))
        return level_set_l(self.lyapunov, self.delta_e, d_eta, w)

    def _weighted_qss(self, w: float):
        return self._once(f"qss_w({w:g})", lambda: dataclasses.replace(self.qss, fast_weight=w))

    def kappa2_w(self, w: float) -> Bound:
        """kappa2_w >= max ||d/dt eta*|| over one period, Omega_w and the box, always with the
        full budget (w = 1: Omega_l, Theorem 2's kappa2 when that had the full budget too)."""
        if w == 1.0 and self.settings.theorem2_kappa2_work == self.settings.kappa2_boxes:
            return self.get("kappa2")
        key = f"kappa2_w({w:g})"
        if key not in self._bounds:
            s = self.settings
            self._bounds[key] = self._kappa2_one("kappa2_w", key, self._weighted_qss(w),
                                                 self.l_w(w), s.kappa2_boxes)
        return self._bounds[key]

    def kappa2_w_sampled(self, w: float) -> float:
        """The largest ||d/dt eta*|| at ``settings.weight_samples`` seeded points of Omega_w (a
        value attained; the level-set weight is chosen on it)."""
        return self._once(f"kappa2_w~({w:g})", lambda: self.timed(
            "weight", kappa2_sampled, self._weighted_qss(w), self.lyapunov, self.l_w(w),
            self.period, self.rng(f"kappa2_w~({w:g})"), self.settings.weight_samples))

    def K_level(self, rho: float, w: float = 1.0) -> float:
        """A level l_rho with S(rho) inside {e' P_e e + ||eta~||^2 / 2 <= l_rho}.

        On S(rho) = Omega_w with ||e1|| <= gamma1 b rho, ||e2|| <= gamma2 b rho and ||eta~|| <=
        rho: e' P_e e <= min(l_w, lambda_max (gamma1^2 + gamma2^2) b^2 rho^2) and ||eta~||^2 / 2
        <= rho^2 / 2; for w >= 1, V <= V_w <= l_w as well."""
        g, b = self.gains, self.get("norm_Minv_Mbar").certified
        l_w = self.l_w(w)
        e_part = self.lyapunov.lambda_max * (g.gamma1**2 + g.gamma2**2) * b**2 * rho**2
        lr = min(l_w, e_part) + 0.5 * rho**2
        if w >= 1.0:
            lr = min(lr, l_w)
        return lr * (1 + 1e-12)

    def K(self, rho: float, w: float = 1.0) -> Bound:
        """K(rho) >= max ||d/dt eta*|| over S(rho), the kappa2 branch and bound over
        {V <= l_rho} (:meth:`K_level`)."""
        return self.K_all([rho], w)[0]

    def K_all(self, rhos, w: float = 1.0) -> list[Bound]:
        """:meth:`K` of every rho of ``rhos``; those not yet computed are certified together
        (their sub-domains one task list: they share the cores)."""
        keys = [f"K({rho:g})" if w == 1.0 else f"K({rho:g}, w={w:g})" for rho in rhos]
        todo = self._todo(keys, rhos)
        if todo:
            s = self.settings
            cmm = self.get("norm_Minv_Mbar")
            if cmm.certified is None:
                for key, _ in todo:
                    self._bounds[key] = Bound(key, "max", math.nan, None, "none", {},
                                              reason="||M^-1 M_bar|| is not certified")
            else:
                items = [(key, self._kappa2_spec(key, self.qss, self.K_level(rho, w), cmm,
                                                 min(s.samples, s.K_samples), s.K_rtol,
                                                 s.K_work, 2)) for key, rho in todo]
                for (key, _), b in zip(items, self._kappa2_many("K(rho)", items, self.engine)):
                    self._bounds[key] = b
        return [self._bounds[key] for key in keys]

    # -- the level set ----------------------------------------------------------------------

    @staticmethod
    def _value(b: Bound) -> float:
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
        return self._once("alpha", choose)[0]

    @property
    def l(self) -> float:
        """The level l of Omega_l (from the certified initial-set bounds where they exist)."""
        def make():
            d_eta = self._value(self.get("delta_eta"))
            if self.form == "full":
                c1 = self._value(self.get("delta_psi1"))
                return (self.lyapunov.lambda_max * self.delta_e**2 + 0.5 * c1**2
                        + 0.5 * self.alpha * d_eta**2) * (1 + 1e-12)
            return level_set_l(self.lyapunov, self.delta_e, d_eta)
        return self._once("l", make)

    def alpha_info(self) -> dict | None:
        """The Theorem 1 weight and its reference quantities (None for the simplified form)."""
        if self.form != "full":
            return None
        fq, alpha = self.fqss, self.alpha
        cmm, a2 = self.get("norm_Minv_Mbar"), self.get("alpha2")
        c18 = condition18(self._value(cmm), self._value(a2), fq.gamma_zeta, fq.gamma_chi)
        return {"alpha": alpha, "alpha1": cmm.to_json(), "alpha2": a2.to_json(),
                "alpha0": alpha * float(np.linalg.norm(fq.gamma_zeta - fq.gamma_chi, 2)),
                "condition18": c18, "delta_psi1": self.get("delta_psi1").to_json(),
                "gamma_zeta": fq.gamma_zeta.tolist(), "gamma_chi": fq.gamma_chi.tolist(),
                "grid": self._cache["alpha"][1],  # the grid rows of the choice
                "note": "kappa3 is certified directly, so (18) is not needed for the "
                        "proof; alpha maximises the mu* of the sampled constants"}

    # -- the inertia-metric theorem (docs/energy.md, dob_design/theorems/energy.py) ---------

    @property
    def structural(self) -> dict:
        """Certified s_minus, s_plus with s_minus M_bar <= M <= s_plus M_bar."""
        from .bounds.structural import structural_bounds

        return self._once("structural", lambda: self.timed(
            "s_minus, s_plus", structural_bounds, self.problem.model,
            joint_ranges=self.problem.joint_ranges, seed=self.settings.seed))

    def _metric_at_q0(self):
        """(sampled, certified upper bound) of lambda_max(M_bar(q0))."""
        from .bounds.metric import NominalMetric

        def make():
            q0 = self.problem.q0
            mf = NominalMetric(self.problem.model, np.stack([q0, q0], axis=1))
            x = mf.lo[:, None]
            return (float(np.linalg.eigvalsh(mf.values(x))[0, -1]),
                    float(mf.lambda_max_upper(x, x)[0]))
        return self._once("metric q0", make)

    def energy_c0(self, sampled: bool = False) -> float:
        """A bound of ||eta~(0)||_{M_bar(q0)}: sqrt(lambda_max(M_bar(q0))) delta_eta."""
        lam = self._metric_at_q0()[0 if sampled else 1]
        d = self.get("delta_eta")
        d = d.sampled if sampled else self._value(d)
        return math.sqrt(lam) * d * (1 + 1e-12)

    def energy_level(self, w: float, sampled: bool = False) -> float:
        """l_w of Omega_E = {e' P_e e + (w/2) ||eta~||_{M_bar}^2 <= l_w}."""
        return level_set_l(self.lyapunov, self.delta_e, self.energy_c0(sampled), w)

    def energy_domain(self, w: float):
        """The joint angles Omega_E can reach, within the joint ranges: ((n, 2) array, None),
        or (None, why) when Omega_E reaches beyond the joint ranges."""
        def make():
            jr = level_set_in_joint_ranges(self.problem, self.lyapunov.P_e, self.energy_level(w))
            if not jr["ok"]:
                return None, jr["reason"]
            from .problem import inverse_diagonal_upper, reference_range

            dom = np.array(self.problem.joint_ranges, dtype=float)
            qr = reference_range(self.problem.reference)
            if qr is None:
                return dom, None
            # q = q_r - e1 with |e1_i| <= sqrt(l_w (P_e^-1)_ii) on Omega_E (rounded outward);
            # a joint range is kept where the reach is wider (periodic M: a full turn suffices)
            diag = inverse_diagonal_upper(np.asarray(self.lyapunov.P_e, dtype=float))
            n = self.problem.model.n
            r = np.sqrt(self.energy_level(w) * diag[:n]) * (1 + 1e-12)
            lo, hi = qr[:, 0] - r, qr[:, 1] + r
            lo, hi = lo - np.abs(lo) * 2.0**-51, hi + np.abs(hi) * 2.0**-51
            ok = np.isfinite(lo) & np.isfinite(hi)
            dom[ok, 0] = np.maximum(dom[ok, 0], lo[ok])
            dom[ok, 1] = np.minimum(dom[ok, 1], hi[ok])
            return dom, None
        return self._once(("energy domain", w), make)

    def energy_rates(self, w: float) -> np.ndarray:
        """|dq_i| <= max |dq_r_i| + max |e2_i| on Omega_E (rounded up)."""
        from .problem import inverse_diagonal_upper

        n = self.problem.model.n
        ref = np.zeros(n)
        for c in self.problem.reference.components:
            ref[c.joint] += abs(c.amplitude) * abs(c.omega)
        diag = inverse_diagonal_upper(np.asarray(self.lyapunov.P_e, dtype=float))[n:]
        e2 = np.sqrt(self.energy_level(w) * diag)
        return (ref + e2) * (1 + 1e-12) + 1e-300

    def energy_metric(self, w: float):
        """(Bound lambda_min(M_bar), None) over the domain of Omega_E, to within half the
        attained value (half of lambda_min costs a factor sqrt(2) in b_E; what matters is that
        it is positive)."""
        from .bounds.metric import metric_eigen_bounds

        dom = self.energy_domain(w)[0]
        return self._once(("energy metric", dom.tobytes()), lambda: (consistent(self.timed(
            "lambda(M_bar)", metric_eigen_bounds, self.problem.model, dom,
            self.rng("lambda_Mbar"), samples=self.settings.matrix_samples // 10,
            max_boxes=max(self.settings.kappa3_boxes, LAMBDA_MBAR_BOXES), maximum=False,
            rtol=0.5)[0]), None))

    def energy_beta(self, w: float) -> Bound:
        from .bounds.metric import beta_bound

        dom = self.energy_domain(w)[0]
        lmin = self.energy_metric(w)[0].certified
        return self._once(("energy beta", dom.tobytes(), w), lambda: consistent(self.timed(
            "beta", beta_bound, self.problem.model, dom, self.energy_rates(w), lmin,
            self.rng("beta"))))

    def _kappa2_E_sampled(self, w: float, lmin: float, samples: int) -> float:
        """max ||d/dt eta*||_{M_bar(q)} at seeded points of Omega_E (values attained)."""
        from .bounds.kappa2 import level_set_samples

        def make():
            p, model = self.problem, self.problem.model
            n = model.n
            t, e, eta, th = level_set_samples(
                self.rng(f"kappa2_E~({w:g})"), samples, float(self.period), self.lyapunov.P_e,
                self.energy_level(w, sampled=True), w, model.theta_box[:, 0],
                model.theta_box[:, 1])
            qr = np.stack([p.reference(float(s))[0] for s in t], axis=1)
            q = qr - e[:n]
            Mb = np.array(model.M.map(samples)(q, np.repeat(model.theta_nominal[:, None],
                                                             samples, axis=1)))
            Mb = Mb.reshape(n, samples, n).transpose(1, 0, 2)
            Lc = np.linalg.cholesky(Mb)
            # eta~ with eta~' M_bar eta~ = ||eta||^2: a point of Omega_E
            eta_m = np.linalg.solve(Lc.transpose(0, 2, 1), eta.T[:, :, None])[:, :, 0].T
            f = np.array(self.qss.function("eta_star_dot").map(samples)(
                t.reshape(1, -1), e, eta_m, th))
            return float(np.sqrt(np.einsum("in,nij,jn->n", f, Mb, f)).max())
        return self._once(("kappa2_E~", w, samples), make)

    def energy_frame(self, w: float) -> dict:
        """The constant frame of the inertia metric over Omega_E's joint angles
        (:func:`~dob_design.bounds.metric_kappa2.metric_frame`)."""
        from .bounds.metric_kappa2 import metric_frame

        dom = self.energy_domain(w)[0]
        return self._once(("energy frame", dom.tobytes()), lambda: self.timed(
            "metric frame", metric_frame, self.problem.model, dom, self.rng("metric frame"),
            samples=self.settings.matrix_samples // 10,
            max_boxes=max(self.settings.kappa3_boxes, LAMBDA_MBAR_BOXES)))

    def _metric_kappa2(self, step: str, items: list, weight: float, w: float) -> list[Bound]:
        """The kappa2 branch and bounds in the inertia metric of ``items`` [(key, level,
        samples, rtol, max_boxes, starts)]: max ||d/dt eta*||_{M_bar} over one period,
        {e' P_e e + (weight/2) ||eta~||_{M_bar}^2 <= level} and the box, in the constant frame
        of :mod:`~dob_design.bounds.metric_kappa2`, on this machine (a local engine, else
        in-process: the frame's problem cannot be rebuilt elsewhere)."""
        from .bounds.metric_kappa2 import frame_bound, frame_problem, metric_kappa2_sampled

        start = time.perf_counter()
        frame = self.energy_frame(w)
        bE = Bound("b_E", "max", self.energy_b(w, sampled=True), self.energy_b(w),
                   "1 / (s_minus sqrt(min lambda_min(M_bar)))", {})
        setup, reason = frame_problem(self.qss, frame, bE, weight)
        specs, attained = [], []
        for key, level, samples, rtol, max_boxes, starts in items:
            spec = self._kappa2_spec(key, None if setup is None else setup[0], level,
                                     None if setup is None else setup[1], samples, rtol,
                                     max_boxes, starts)
            attained.append(metric_kappa2_sampled(self.qss, self.lyapunov.P_e, level,
                                                  self.period, weight, spec["rng"], samples))
            specs.append((key, spec))
        inner = [None] * len(items)
        if setup is not None:
            engine = self.engine if self.engine is not None and self.engine.local else None
            inner = self._kappa2_many(step, specs, engine)
        each = (time.perf_counter() - start) / max(1, len(items))
        out = []
        for (key, _), b, (sampled, pt) in zip(specs, inner, attained):
            k = frame_bound(b, frame, None if setup is None else setup[2], reason, sampled, pt,
                            each if b is None else b.time_s)
            k.name = key
            out.append(consistent(k))
        return out

    def kappa2_E(self, w: float) -> Bound:
        """kappa2_E >= max ||d/dt eta*||_{M_bar} over one period, Omega_E and the box."""
        key = f"kappa2_E({w:g})"
        if key not in self._bounds:
            s = self.settings
            self._bounds[key] = self._metric_kappa2(
                "kappa2_E", [(key, self.energy_level(w), s.samples, s.kappa2_rtol,
                              s.kappa2_boxes, 8)], w, w)[0]
        return self._bounds[key]

    def K_E_level(self, rho: float, w: float) -> float:
        """A level l_rho with S_E(rho) inside {e' P_e e + ||eta~||_{M_bar}^2 / 2 <= l_rho}:
        on S_E(rho), e' P_e e <= min(l_w, lambda_max (gamma1^2 + gamma2^2) b_E^2 rho^2) and
        ||eta~||_{M_bar} <= rho."""
        g, ly = self.gains, self.lyapunov
        b = self.energy_b(w)
        e_part = ly.lambda_max * (g.gamma1**2 + g.gamma2**2) * b**2 * rho**2
        return (min(self.energy_level(w), e_part) + 0.5 * rho**2) * (1 + 1e-12)

    def K_E(self, rho: float, w: float) -> float | None:
        """K_E(rho) >= max ||d/dt eta*||_{M_bar} over S_E(rho) (certified; None if not)."""
        return self.K_E_all([rho], w)[0]

    def K_E_all(self, rhos, w: float) -> list:
        """:meth:`K_E` of every rho of ``rhos``, those not yet computed certified together."""
        keys = [f"K_E({rho:g}, w={w:g})" for rho in rhos]
        todo = self._todo(keys, rhos)
        if todo:
            s = self.settings
            items = [(key, self.K_E_level(rho, w), min(s.samples, s.K_samples), s.K_rtol,
                      s.K_work, 2) for key, rho in todo]
            for (key, _), b in zip(todo, self._metric_kappa2("K_E(rho)", items, 1.0, w)):
                self._bounds[key] = b
        return [self._bounds[key].certified for key in keys]

    def energy_b(self, w: float, sampled: bool = False) -> float:
        """b_E = 1 / (s_minus sqrt(min lambda_min(M_bar)))."""
        st = self.structural
        s_minus = st["s_minus_sampled"] if sampled else st["s_minus"]
        lmin = self._energy_lmin_sampled() if sampled else self.energy_metric(w)[0].certified
        return 1.0 / (s_minus * math.sqrt(lmin)) * (1 + 1e-12)

    def _energy_lmin_sampled(self):
        """Sampled extremes of the eigenvalues of M_bar over the joint ranges (weight choice)."""
        def make():
            model, n, N = self.problem.model, self.problem.model.n, 4000
            r = self.problem.joint_ranges
            Q = self.rng("lambda_Mbar~").uniform(r[:, :1], r[:, 1:], (n, N))
            Mb = np.array(model.M.map(N)(Q, np.repeat(model.theta_nominal[:, None], N, 1)))
            wv = np.linalg.eigvalsh(Mb.reshape(n, N, n).transpose(1, 0, 2))
            return float(wv[:, 0].min()), float(wv[:, -1].max())
        return self._once("lambda_Mbar~", make)[0]

    def energy_missing(self, w: float) -> list[str]:
        """Why the inertia-metric theorem cannot be applied at w, or []."""
        st = self.structural
        if not st["certified"]:
            return [f"s_minus, s_plus ({st['reason']})"]
        dom, why = self.energy_domain(w)
        if dom is None:
            return [f"joint ranges of Omega_E ({why})"]
        lmin = self.energy_metric(w)[0]
        if lmin.certified is None:
            return [f"{lmin.name} ({lmin.reason})"]
        if not lmin.certified > 0:
            return [f"lambda_min(M_bar) is not proved positive (certified {lmin.certified:.4g}, "
                    f"attained {lmin.sampled:.4g}, {lmin.details.get('note')})"]
        beta = self.energy_beta(w)
        if beta.certified is None:
            return [f"beta ({beta.reason})"]
        # the kappa2 branch and bounds behind kappa2_E and K_E use matrix constants that hold
        # over the joint ranges only: each of their level sets must stay inside them
        from .theorems.sharp import rho_grid

        g = self.gains
        sets = [(f"K_E({r:.4g}) level set", self.K_E_level(r, w))
                for r in rho_grid(self.problem.eps, g.gamma1, self.energy_b(w))]
        bad = [f"joint ranges ({name}: {jr['reason']})" for name, level in sets
               for jr in [self.joint_ranges_check(name, level)] if not jr["ok"]]
        if bad:
            return bad
        k2 = self.kappa2_E(w)
        if k2.certified is None:
            return [f"{k2.name} ({k2.reason})"]
        return []

    def energy_constants(self, w: float, sampled: bool = False):
        """The constants of the inertia-metric theorem at w (certified; ``sampled=True``: the
        structural ones certified, the metric ones sampled, for the choice of w only)."""
        from .theorems.energy import EnergyConstants
        from .theorems.sharp import rho_grid

        st, ly, g = self.structural, self.lyapunov, self.gains
        if not st["certified"]:
            return None
        gamma = float(self.problem.gamma[0, 0])
        k3 = _down(gamma / st["s_plus"])  # one correctly rounded division
        W = float(np.linalg.norm(2 * ly.P_e[:, self.problem.model.n:], 2)) * (1 + 1e-10)
        if sampled:
            lmin = self._energy_lmin_sampled()
            b = self.energy_b(w, sampled=True)
            return EnergyConstants(kappa1=W * b, kappa3=k3, beta=0.0,
                                   kappa2=self._kappa2_E_sampled(w, lmin, 2000), b=b,
                                   gamma1=g.gamma1, gamma2=g.gamma2, w=w, lam=ly.lam,
                                   lambda_max=ly.lambda_max, lambda_min=ly.lambda_min,
                                   l_w=self.energy_level(w, sampled=True))

        def make():
            from .rigorous.balls import spectral_norm_upper

            Wc = spectral_norm_upper(2 * ly.P_e[:, self.problem.model.n:])
            b = self.energy_b(w)
            grid = rho_grid(self.problem.eps, g.gamma1, b)
            K = tuple((r, k) for r, k in zip(grid, self.K_E_all(grid, w)) if k is not None)
            return EnergyConstants(kappa1=_up(Wc * b), kappa3=k3,
                                   beta=self.energy_beta(w).certified,
                                   kappa2=self.kappa2_E(w).certified, b=b, gamma1=g.gamma1,
                                   gamma2=g.gamma2, w=w, lam=ly.lam, lambda_max=ly.lambda_max,
                                   lambda_min=ly.lambda_min, l_w=self.energy_level(w), K=K)
        return self._once(("energy constants", w), make)

    def energy_record(self, w: float) -> dict:
        """The inertia-metric constants at w for the certificate (JSON)."""
        lmin = self.energy_metric(w)[0]
        dom = self.energy_domain(w)[0]
        from .rigorous.rounding import down

        m_minus = down(self.structural["s_minus"] * lmin.certified)
        return {"structural": self.structural, "lambda_min_Mbar": lmin.to_json(),
                "assumption_1": {"m_minus": m_minus, "domain": dom.tolist(),
                                 "method": "lambda_min(M) >= s_minus lambda_min(M_bar)"},
                "lambda_max_Mbar_q0": self._metric_at_q0()[1],
                "beta_bound": self.energy_beta(w).to_json(),
                "kappa2_E_bound": self.kappa2_E(w).to_json(),
                "frame": {k: (v.to_json() if isinstance(v, Bound) else v)
                          for k, v in self.energy_frame(w).items() if k not in ("A", "B")},
                "c0": self.energy_c0(), "domain": dom.tolist(),
                "rates": self.energy_rates(w).tolist(),
                "K_E_levels": {k: b.to_json() for k, b in self._bounds.items()
                               if k.startswith("K_E(") and k.endswith(f"w={w:g})")}}
