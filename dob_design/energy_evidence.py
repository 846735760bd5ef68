"""The evidence of the inertia-metric theorem (docs/energy.md, :mod:`dob_design.theorems.energy`).

:class:`EnergyEvidence` is the part of :class:`~dob_design.evidence.Evidence` that certifies the
constants of Omega_E = {e' P_e e + (w/2) ||eta~||_{M_bar}^2 <= l_w}: the structural bounds
s_minus M_bar <= M <= s_plus M_bar, lambda_min(M_bar) over the joint angles Omega_E reaches,
beta, and the kappa2 branch and bounds in the inertia metric (kappa2_E, K_E(rho)).  It reads the
shared pieces of the evidence (``problem``, ``settings``, ``lyapunov``, ``qss``, ``gains``,
``once``, ``timed``, ``rng``, ``bounds``, ``kappa2_spec``, ``kappa2_many``) and is never used on
its own.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from .bounds import Bound
from .bounds.constants import consistent
from .lyapunov import level_set_l, rho_level_l
from .problem import level_set_in_joint_ranges
from .rigorous.rounding import down as _down, down_array, up as _up, up_array

__all__ = ["EnergyEvidence", "K_E_key"]


def K_E_key(rho: float, w: float) -> str:
    """The name of the K_E(rho) search at weight w (the evidence's key and the record's)."""
    return f"K_E({rho:g}, w={w:g})"


class EnergyEvidence:
    """The inertia-metric constants of an :class:`~dob_design.evidence.Evidence`, computed on
    first use (a base class of it: the methods below are the evidence's own)."""

    @property
    def structural(self) -> dict:
        """Certified s_minus, s_plus with s_minus M_bar <= M <= s_plus M_bar."""
        from .bounds.structural import structural_bounds

        return self.once("structural", lambda: self.timed(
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
        return self.once("metric q0", make)

    def energy_c0(self, sampled: bool = False) -> float:
        """A bound of ||eta~(0)||_{M_bar(q0)}: sqrt(lambda_max(M_bar(q0))) delta_eta."""
        lam = self._metric_at_q0()[0 if sampled else 1]
        d = self.get("delta_eta")
        d = d.sampled if sampled else self.value_of(d)
        return _up(_up(math.sqrt(lam)) * d)

    def energy_level(self, w: float, sampled: bool = False) -> float:
        """l_w of Omega_E = {e' P_e e + (w/2) ||eta~||_{M_bar}^2 <= l_w}."""
        return level_set_l(self.lyapunov, self.delta_e, self.energy_c0(sampled), w)

    def _error_reach(self, level: float) -> np.ndarray:
        """|e_i| <= sqrt(level (P_e^-1)_ii) on {e' P_e e <= level} (rounded up), (2n,)."""
        from .problem import inverse_diagonal_upper

        diag = inverse_diagonal_upper(np.asarray(self.lyapunov.P_e, dtype=float))
        return up_array(np.sqrt(up_array(level * diag)))

    def reach(self, level: float):
        """The joint angles and rates {e' P_e e <= level} reaches along the reference, without
        the joint ranges: ((n, 2) angles, or None when the reference has no range
        (:func:`~dob_design.problem.reference_range`); (n,) rates |dq_i| <= max |dq_r_i| +
        max |e2_i|, max |dq_r_i| summed over the reference's sinusoids)."""
        from .problem import reference_range

        qr = reference_range(self.problem.reference)
        n = self.problem.model.n
        r = self._error_reach(level)
        dom = None if qr is None else np.stack(
            [down_array(qr[:, 0] - r[:n]), up_array(qr[:, 1] + r[:n])], axis=1)
        ref = np.zeros(n)
        for c in self.problem.reference.components:
            ref[c.joint] = _up(ref[c.joint] + _up(abs(c.amplitude) * abs(c.omega)))
        return dom, up_array(ref + r[n:]) + 1e-300

    def energy_domain(self, w: float):
        """The joint angles Omega_E can reach, within the joint ranges: ((n, 2) array, None),
        or (None, why) when Omega_E reaches beyond the joint ranges."""
        def make():
            jr = level_set_in_joint_ranges(self.problem, self.lyapunov.P_e, self.energy_level(w))
            if not jr["ok"]:
                return None, jr["reason"]
            dom = np.array(self.problem.joint_ranges, dtype=float)
            reach = self.reach(self.energy_level(w))[0]
            if reach is None:
                return dom, None
            # q = q_r - e1 with |e1_i| <= sqrt(l_w (P_e^-1)_ii) on Omega_E (rounded outward);
            # a joint range is kept where the reach is wider (periodic M: a full turn suffices)
            lo, hi = reach[:, 0], reach[:, 1]
            ok = np.isfinite(lo) & np.isfinite(hi)
            dom[ok, 0] = np.maximum(dom[ok, 0], lo[ok])
            dom[ok, 1] = np.minimum(dom[ok, 1], hi[ok])
            return dom, None
        return self.once(("energy domain", w), make)

    def energy_rates(self, w: float) -> np.ndarray:
        """|dq_i| <= max |dq_r_i| + max |e2_i| on Omega_E (rounded up)."""
        return self.reach(self.energy_level(w))[1]

    def energy_metric(self, w: float):
        """(Bound lambda_min(M_bar), None) over the domain of Omega_E, to within half the
        attained value (half of lambda_min costs a factor sqrt(2) in b_E; what matters is that
        it is positive)."""
        from .bounds.metric import metric_eigen_bounds

        dom = self.energy_domain(w)[0]
        return self.once(("energy metric", dom.tobytes()), lambda: (consistent(self.timed(
            "lambda(M_bar)", metric_eigen_bounds, self.problem.model, dom,
            self.rng("lambda_Mbar"), samples=self.settings.matrix_samples // 10,
            max_boxes=max(self.settings.kappa3_boxes, self.settings.metric_boxes), maximum=False,
            rtol=0.5, tasks=self.tasks)[0]), None))

    def energy_beta(self, w: float) -> Bound:
        from .bounds.metric import beta_bound

        dom = self.energy_domain(w)[0]
        lmin = self.energy_metric(w)[0].certified
        return self.once(("energy beta", dom.tobytes(), w), lambda: consistent(self.timed(
            "beta", beta_bound, self.problem.model, dom, self.energy_rates(w), lmin,
            self.rng("beta"), rtol=self.settings.beta_rtol,
            max_boxes=self.settings.beta_boxes, tasks=self.tasks)))

    def _kappa2_E_sampled(self, w: float, samples: int) -> float:
        """max ||d/dt eta*||_{M_bar(q)} at seeded points of Omega_E (values attained)."""
        from .bounds.metric_kappa2 import metric_kappa2_sampled

        def make():
            return metric_kappa2_sampled(self.qss, self.lyapunov.P_e,
                                         self.energy_level(w, sampled=True), self.period, w,
                                         self.rng(f"kappa2_E~({w:g})"), samples)[0]
        return self.once(("kappa2_E~", w, samples), make)

    def energy_frame(self, w: float) -> dict:
        """The constant frame of the inertia metric over Omega_E's joint angles
        (:func:`~dob_design.bounds.metric_kappa2.metric_frame`)."""
        from .bounds.metric_kappa2 import metric_frame

        dom = self.energy_domain(w)[0]
        return self.once(("energy frame", dom.tobytes()), lambda: self.timed(
            "metric frame", metric_frame, self.problem.model, dom, self.rng("metric frame"),
            samples=self.settings.matrix_samples // 10,
            max_boxes=max(self.settings.kappa3_boxes, self.settings.metric_boxes),
            tasks=self.tasks))

    def kappa2_E_form(self, max_boxes: int | None = None) -> str:
        """The form of an inertia-metric kappa2 bound with the work budget ``max_boxes``:
        ``settings.kappa2_E_form``, with ``auto`` up to three joints the Cholesky form
        (:mod:`~dob_design.bounds.metric_cholesky`) from CHOLESKY_BOXES boxes on and the frame
        form below (its pivots' enclosures are loose on the wide boxes of a small search), and
        the torque form above three joints (:mod:`~dob_design.bounds.metric_torque`)."""
        from .bounds.metric_cholesky import CHOLESKY_BOXES

        form = self.settings.kappa2_E_form
        if form == "auto":
            if self.problem.model.n > 3:
                return "torque"
            return ("cholesky" if max_boxes is None or max_boxes >= CHOLESKY_BOXES
                    else "frame")
        return form

    def _metric_kappa2(self, step: str, items: list, weight: float, w: float) -> list[Bound]:
        """The kappa2 branch and bounds in the inertia metric of ``items`` [(key, level,
        samples, rtol, max_boxes, starts)]: max ||d/dt eta*||_{M_bar} over one period,
        {e' P_e e + (weight/2) ||eta~||_{M_bar}^2 <= level} and the box, by the form(s) of
        :meth:`kappa2_E_form` for each item's budget (``both``: the smaller certified value of
        the frame and torque forms), on this evidence's engine (a cluster's tasks rebuild the
        problems from the frame's A, B, s_minus and the part, or the Cholesky form's s_minus)."""
        from .bounds.metric_kappa2 import metric_kappa2_sampled

        start = time.perf_counter()
        frame = self.energy_frame(w)
        # the attained values from each item's own stream, which the frame form's search then
        # continues (as it always has: the same certificate as before the torque form)
        streams = [self.rng(it[0]) for it in items]
        attained = [metric_kappa2_sampled(self.qss, self.lyapunov.P_e, level, self.period,
                                          weight, rng, samples)
                    for (_, level, samples, *_), rng in zip(items, streams)]
        forms = [self.kappa2_E_form(it[4]) for it in items]
        found: list = [None] * len(items)
        for form in dict.fromkeys(forms):
            idx = [i for i, f in enumerate(forms) if f == form]
            its, att, st = ([x[i] for i in idx] for x in (items, attained, streams))
            each_form = []
            if form == "cholesky":
                each_form.append(self._cholesky_kappa2(step, its, weight, w, frame, att, st))
            if form in ("frame", "both"):
                each_form.append(self._frame_kappa2(step, its, weight, w, frame, att, st))
            if form in ("torque", "both"):
                each_form.append(self._torque_kappa2(step, its, weight, w, frame, att))
            for i, bounds in zip(idx, zip(*each_form)):
                found[i] = bounds
        each = (time.perf_counter() - start) / max(1, len(items))
        out = []
        for key, bounds in zip((it[0] for it in items), found):
            ok = [b for b in bounds if b.certified is not None]
            k = min(ok, key=lambda b: b.certified) if ok else bounds[0]
            if len(bounds) > 1:
                k.details["forms"] = {b.details.get("form", "frame"): b.certified
                                      for b in bounds}
            k.name = key
            k.time_s = sum(b.time_s for b in bounds) or each
            out.append(consistent(k))
        return out

    def _cholesky_kappa2(self, step, items, weight, w, frame, attained,
                         streams) -> list[Bound]:
        """The Cholesky form (:mod:`~dob_design.bounds.metric_cholesky`) of every item: the
        kappa2 branch and bound of its majorant problem, c_MM = 1 / s_minus, level-set weight
        ``weight`` (a cluster's tasks rebuild the problem from s_minus). Under ``auto``, a
        bound its search leaves uncertified (a pivot not enclosed positive) is the frame
        form's (its own random stream: the attained value stays the item's)."""
        from .bounds.metric_cholesky import CHOLESKY_PROOF, cholesky_qss

        start = time.perf_counter()
        s_minus = self.structural["s_minus"]
        out_reason = None
        if s_minus is None or not s_minus > 0:
            out_reason = f"the Cholesky form needs s_minus > 0, got {s_minus}"
        elif not getattr(self.qss, "k_factor_proved", False):
            out_reason = "H = D (-M^-1 M_bar) is not proved on this loop's graph"
        inner = [None] * len(items)
        if out_reason is None:
            mq = cholesky_qss(self.qss, weight, s_minus)
            cMM = Bound("1 / s_minus", "max", 1.0 / s_minus, _up(1.0 / s_minus), "", {})
            specs = []
            for (key, level, samples, rtol, max_boxes, starts), rng in zip(items, streams):
                spec = self.kappa2_spec(key, mq, level, cMM, samples, rtol, max_boxes, starts)
                spec["frame"], spec["rng"] = ("cholesky", s_minus), rng
                specs.append((key, spec))
            inner = self.kappa2_many(step, specs, self.engine)
        each = (time.perf_counter() - start) / max(1, len(items))
        out = []
        for b, (sampled, pt) in zip(inner, attained):
            base = dict(name="kappa2_E", kind="max", sampled=sampled, worst_case=pt,
                        time_s=each if b is None else b.time_s)
            if b is None:
                out.append(Bound(**base, certified=None, method="", reason=out_reason))
                continue
            out.append(Bound(**base, certified=b.certified,
                             method=f"in the inertia metric itself ({CHOLESKY_PROOF}): the "
                                    "kappa2 branch and bound of ||L' g|| + (||L' D L^-T|| / "
                                    "s_minus) ||y||: " + b.method,
                             reason=b.reason,
                             details={**b.details, "form": "cholesky",
                                      "inner": {"sampled": b.sampled,
                                                "certified": b.certified}}))
        miss = [i for i, b in enumerate(inner) if b is not None and b.certified is None]
        if miss and self.settings.kappa2_E_form == "auto":
            redo = self._frame_kappa2(step, [items[i] for i in miss], weight, w, frame,
                                      [attained[i] for i in miss],
                                      [self.rng(f"{items[i][0]} frame") for i in miss])
            for i, b in zip(miss, redo):
                b.details["forms"] = {"cholesky": None, "frame": b.certified}
                b.details["cholesky_reason"] = out[i].reason  # kept beside the frame's bound
                out[i] = b
        return out

    def _frame_kappa2(self, step, items, weight, w, frame, attained, streams) -> list[Bound]:
        """The frame form (:mod:`~dob_design.bounds.metric_kappa2`) of every item."""
        from .bounds.metric_kappa2 import MAJORANT, frame_bound, frame_problem

        start = time.perf_counter()
        bE = Bound("b_E", "max", self.energy_b(w, sampled=True), self.energy_b(w),
                   "1 / (s_minus sqrt(min lambda_min(M_bar)))", {})
        setup, reason = frame_problem(self.qss, frame, bE, weight,
                                      s_minus=self.structural["s_minus"])
        # what a cluster's task rebuilds the frame's problem from: A, B and the s_minus of the
        # majorant problem (None where frame_problem fell back to the global c_MM)
        majorant = setup is not None and setup[1].name == MAJORANT
        rebuild = (frame["A"], frame["B"], self.structural["s_minus"] if majorant else None)
        specs = []
        for (key, level, samples, rtol, max_boxes, starts), rng in zip(items, streams):
            spec = self.kappa2_spec(key, None if setup is None else setup[0], level,
                                     None if setup is None else setup[1], samples, rtol,
                                     max_boxes, starts)
            spec["frame"], spec["rng"] = rebuild, rng
            specs.append((key, spec))
        inner = [None] * len(items)
        if setup is not None:
            inner = self.kappa2_many(step, specs, self.engine)
        each = (time.perf_counter() - start) / max(1, len(items))
        return [frame_bound(b, frame, None if setup is None else setup[2], reason, sampled, pt,
                            each if b is None else b.time_s,
                            *(() if setup is None else (setup[1].name,)))
                for b, (sampled, pt) in zip(inner, attained)]

    def _torque_kappa2(self, step, items, weight, w, frame, attained) -> list[Bound]:
        """The torque form (:mod:`~dob_design.bounds.metric_torque`) of every item: its drift
        and size searches as one task list."""
        from .bounds.metric_torque import TORQUE_PROBLEMS, torque_bound, torque_problems

        start = time.perf_counter()
        s_minus = self.structural["s_minus"]
        gmin = frame["g_min"].certified
        beta = self.energy_beta(w)
        setup, reason = (None, f"the metric frame: g_min = {gmin}, s_minus = {s_minus}")
        cap = None
        if gmin is not None and gmin > 0 and s_minus is not None and s_minus > 0:
            cap = self.torque_rate_cap(frame["A"], max(it[1] for it in items))
            setup, reason = torque_problems(self.qss, frame["A"], _down(weight * gmin), s_minus,
                                            d_cap=cap.certified)
        specs = []
        if setup is not None:
            cMM = Bound("1 / s_minus", "max", 1.0 / s_minus, _up(1.0 / s_minus), "", {})
            for key, level, samples, rtol, max_boxes, starts in items:
                for part, q in zip(TORQUE_PROBLEMS, setup):
                    spec = self.kappa2_spec(f"{key} {part}", q, level, cMM, samples, rtol,
                                            max_boxes, starts)
                    spec["frame"] = (frame["A"], frame["B"], s_minus, part, cap.certified)
                    specs.append((f"{key} {part}", spec))
        inner = self.kappa2_many(step, specs, self.engine) if specs else []
        each = (time.perf_counter() - start) / max(1, len(items))
        out = []
        for i, (sampled, pt) in enumerate(attained):
            drift, size = (inner[2 * i], inner[2 * i + 1]) if inner else (None, None)
            out.append(torque_bound(drift, size, beta, frame, reason, sampled, pt,
                                    each if drift is None else drift.time_s + size.time_s,
                                    cap=cap))
        return out

    def torque_rate_cap(self, A: np.ndarray, level: float) -> Bound:
        """The certified cap of ||A' D_Z A|| over the joint angles and rates {e' P_e e <=
        level} reaches along the reference and the parameter box
        (:mod:`~dob_design.bounds.torque_rate`): the torque form's drift takes
        min(its box bound, the cap) for ||D|| on every box."""
        from .bounds.torque_rate import torque_rate_bound

        def make():
            dom, rates = self.reach(level)
            if dom is None:
                return Bound("D_Z cap", "max", np.nan, None, "", {},
                             reason="the reference has no range of joint angles")
            s = self.settings
            return consistent(self.timed(
                "D_Z cap", torque_rate_bound, self.qss, A, dom, rates, self.rng("D_Z cap"),
                rtol=s.torque_rate_rtol, max_boxes=s.torque_rate_boxes, tasks=self.tasks))
        return self.once(("torque rate cap", np.asarray(A).tobytes(), level), make)

    def kappa2_E(self, w: float) -> Bound:
        """kappa2_E >= max ||d/dt eta*||_{M_bar} over one period, Omega_E and the box."""
        key = f"kappa2_E({w:g})"
        if key not in self.bounds:
            s = self.settings
            self.bounds[key] = self._metric_kappa2(
                "kappa2_E", [(key, self.energy_level(w), s.samples, s.kappa2_rtol,
                              s.kappa2_boxes, s.kappa2_starts)], w, w)[0]
        return self.bounds[key]

    def K_E_level(self, rho: float, w: float) -> float:
        """A level l_rho with S_E(rho) inside {e' P_e e + ||eta~||_{M_bar}^2 / 2 <= l_rho}:
        on S_E(rho), e' P_e e <= min(l_w, lambda_max (gamma1^2 + gamma2^2) b_E^2 rho^2) and
        ||eta~||_{M_bar} <= rho."""
        g, ly = self.gains, self.lyapunov
        b = self.energy_b(w)
        return rho_level_l(ly, g, b, rho, self.energy_level(w))

    def K_E(self, rho: float, w: float) -> float | None:
        """K_E(rho) >= max ||d/dt eta*||_{M_bar} over S_E(rho) (certified; None if not)."""
        return self.K_E_all([rho], w)[0]

    def K_E_all(self, rhos, w: float) -> list:
        """:meth:`K_E` of every rho of ``rhos``, those not yet computed certified together."""
        keys = [K_E_key(rho, w) for rho in rhos]
        todo = self.pending(keys, rhos)
        if todo:
            s = self.settings
            items = [(key, self.K_E_level(rho, w), min(s.samples, s.K_samples), s.K_rtol,
                      s.K_work, s.K_starts) for key, rho in todo]
            for (key, _), b in zip(todo, self._metric_kappa2("K_E(rho)", items, 1.0, w)):
                self.bounds[key] = b
        return [self.bounds[key].certified for key in keys]

    def energy_b(self, w: float, sampled: bool = False) -> float:
        """b_E = 1 / (s_minus sqrt(min lambda_min(M_bar)))."""
        st = self.structural
        s_minus = st["s_minus_sampled"] if sampled else st["s_minus"]
        lmin = self._energy_lmin_sampled() if sampled else self.energy_metric(w)[0].certified
        return _up(1.0 / _down(s_minus * _down(math.sqrt(lmin))))

    def _energy_lmin_sampled(self):
        """Sampled extremes of the eigenvalues of M_bar over the joint ranges (weight choice)."""
        def make():
            model, n, N = self.problem.model, self.problem.model.n, 4000
            r = self.problem.joint_ranges
            Q = self.rng("lambda_Mbar~").uniform(r[:, :1], r[:, 1:], (n, N))
            Mb = np.array(model.M.map(N)(Q, np.repeat(model.theta_nominal[:, None], N, 1)))
            wv = np.linalg.eigvalsh(Mb.reshape(n, N, n).transpose(1, 0, 2))
            return float(wv[:, 0].min()), float(wv[:, -1].max())
        return self.once("lambda_Mbar~", make)[0]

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
        # over the joint ranges only: each of their level sets must stay inside them (the
        # grid's extension above 3 rho_eps needs kappa2_E: its sets are checked after it)
        from .theorems.sharp import rho_grid

        def outside(grid):
            sets = [(f"K_E({r:.4g}) level set", self.K_E_level(r, w)) for r in grid]
            return [f"joint ranges ({name}: {jr['reason']})" for name, level in sets
                    for jr in [self.joint_ranges_check(name, level)] if not jr["ok"]]

        base = rho_grid(self.problem.eps, self.gains.gamma1, self.energy_b(w))
        bad = outside(base)
        if bad:
            return bad
        k2 = self.kappa2_E(w)
        if k2.certified is None:
            return [f"{k2.name} ({k2.reason})"]
        return outside([r for r in self.energy_grid(w) if r not in base])

    def energy_grid(self, w: float) -> tuple:
        """The rho grid of K_E(rho): the sharp theorem's :func:`~dob_design.theorems.sharp.
        rho_grid`; with ``settings.K_E_extend`` extended (as the sharp theorem's, by factors
        RHO_STEP_E) up to rho_1 = mu_inv kappa2_E / (kappa3_E - mu_inv beta / 2) when that lies
        above 3 rho_eps, so that the shrinking sets can start at every mu the invariance test
        proves."""
        from .rigorous.balls import ball, upper
        from .theorems.energy import RHO_STEP_E
        from .theorems.sharp import rho_grid

        def make():
            if not self.settings.K_E_extend:
                return rho_grid(self.problem.eps, self.gains.gamma1, self.energy_b(w))
            c = self._energy_base(w)
            mu = c.mu_inv
            top = (None if mu is None or not c.rate(mu) > 0 else
                   upper(ball(mu) * ball(c.kappa2) / ball(c.rate(mu))))
            return rho_grid(self.problem.eps, self.gains.gamma1, c.b, top, step=RHO_STEP_E)
        return self.once(("energy grid", w), make)

    def energy_constants(self, w: float, sampled: bool = False):
        """The constants of the inertia-metric theorem at w (certified; ``sampled=True``: the
        structural ones certified, the metric ones sampled, for the choice of w only)."""
        from .theorems.energy import EnergyConstants

        ly, g = self.lyapunov, self.gains
        if not self.structural["certified"]:
            return None
        if sampled:
            W = float(np.linalg.norm(2 * ly.P_e[:, self.problem.model.n:], 2)) * (1 + 1e-10)
            b = self.energy_b(w, sampled=True)
            return EnergyConstants(kappa1=W * b, kappa3=self.energy_kappa3(), beta=0.0,
                                   kappa2=self._kappa2_E_sampled(
                                       w, self.settings.weight_samples // 10), b=b,
                                   gamma1=g.gamma1, gamma2=g.gamma2, w=w, lam=ly.lam,
                                   lambda_max=ly.lambda_max, lambda_min=ly.lambda_min,
                                   l_w=self.energy_level(w, sampled=True),
                                   direct_boxes=self.settings.direct_boxes)

        def make():
            base = self._energy_base(w)
            grid = self.energy_grid(w)
            K = tuple((r, k) for r, k in zip(grid, self.K_E_all(grid, w)) if k is not None)
            c = dataclasses.replace(base, K=K)
            c.__dict__["_inv"] = base.invariance  # the invariance test does not read K
            return c
        return self.once(("energy constants", w), make)

    def energy_kappa3(self) -> float:
        """kappa3_E = gamma / s_plus, rounded down (one correctly rounded division): the
        observer's rate in the inertia metric."""
        return _down(float(self.problem.gamma[0, 0]) / self.structural["s_plus"])

    def _energy_base(self, w: float):
        """The certified constants of the inertia-metric theorem at w but K_E (what its
        invariance test reads)."""
        from .rigorous.balls import spectral_norm_upper
        from .theorems.energy import EnergyConstants

        def make():
            ly, g = self.lyapunov, self.gains
            Wc = spectral_norm_upper(2 * ly.P_e[:, self.problem.model.n:])
            b = self.energy_b(w)
            return EnergyConstants(kappa1=_up(Wc * b), kappa3=self.energy_kappa3(),
                                   beta=self.energy_beta(w).certified,
                                   kappa2=self.kappa2_E(w).certified, b=b, gamma1=g.gamma1,
                                   gamma2=g.gamma2, w=w, lam=ly.lam, lambda_max=ly.lambda_max,
                                   lambda_min=ly.lambda_min, l_w=self.energy_level(w),
                                   direct_boxes=self.settings.direct_boxes)
        return self.once(("energy base", w), make)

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
                "K_E_levels": {k: b.to_json() for k, b in self.bounds.items()
                               if k.startswith("K_E(") and k.endswith(f"w={w:g})")}}
