"""Certified bounds of the second-order terms of the observer error (the direction-aware
ultimate bound, docs/method.md section 6).

Along the closed loop (23) the observer state obeys mu eta' = -Gamma R eta~ exactly
(R = M^-1 M_bar), so the error loop's input is u = -R eta~ = mu Gamma^-1 eta'.  With
nu = eta~' = eta' - d/dt eta*,

    mu nu' = -(Gamma R + mu H) nu - Phi,      Phi = Gamma R' eta~ + mu J,

where d/dt eta* = g + H eta~ (:mod:`dob_design.quasi_steady_state`), R' = dR/dt along the loop
and J = d/dt (d/dt eta*) along the loop with eta~ held fixed (the part of the second derivative
of eta* that does not go through nu):

    J = d_t (g + H eta~) + d_e (g + H eta~) e',    e' = A_e e + [0; -R eta~].

This module builds those expressions from the project's own graph of the loop and bounds, over
the box that contains S(rho) = Omega_w with ||e1|| <= gamma1 b rho, ||e2|| <= gamma2 b rho and
||eta~|| <= rho (every t of one period, every theta of the box):

* ``Rdot``:  ||R'||_F (so ||R' eta~|| <= ||R'||_F rho);
* ``J``:     ||J||_2;
* ``H``:     ||H||_F (so lambda_min(sym(Gamma R + mu H)) >= kappa3 - mu ||H||);
* ``eta_star_dot``: ||d/dt eta*||_2 (a second bound of K(rho), over the box of S(rho)).

Each bound is a branch and bound (:func:`dob_design.bounds.branch_and_bound.maximize`) over
(t, e, eta~, theta) with affine arithmetic (:class:`~dob_design.bounds.affine.AffineFunction`,
first-order forms with rigorous remainders, outward rounding): per box, every component k of
the output lies in c_k + lin_k . eps +- err_k with eps in [-1, 1]^d, so |x_k| <= |c_k| +
sum |lin_k| + err_k (rounded up), and the norm is at most the rounded-up root of the sum of
squares of these magnitudes.  The sampled value is the largest norm at the boxes' centres (a
value attained on the box, which contains S(rho): never a bound).
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from ..quasi_steady_state import QuasiSteadyState
from ..rigorous.rounding import up, up_nonneg
from ..signals import PERIOD_MARGIN
from .affine import AffineFunction, box_form_inputs
from .branch_and_bound import maximize

__all__ = ["SecondOrder", "second_order_expressions", "s_rho_box", "QUANTITIES"]

#: the bounded quantities, in the order of the stacked output
QUANTITIES = ("Rdot", "J", "H", "eta_star_dot")
#: starting cells along t of every branch and bound (the signals vary over one period)
T_CELLS = 200


def second_order_expressions(qss: QuasiSteadyState) -> dict:
    """The SX expressions of R = M^-1 M_bar, R' (along the loop), J, H and d/dt eta* in the
    symbols (t, e, eta~, theta) of ``qss``; ``J`` and ``Rdot`` hold eta~ fixed (section 6)."""
    t, e = qss.t, qss.e
    sd = qss.eta_star_dot
    e_dot = qss.e_dot  # the loop's own e' with eta = eta* + eta~ (affine in eta~)
    J = ca.jacobian(sd, t) + ca.mtimes(ca.jacobian(sd, e), e_dot)
    R = -qss.B
    Rv = ca.vec(R)
    Rdot = ca.jacobian(Rv, t) + ca.mtimes(ca.jacobian(Rv, e), e_dot)
    return {"R": R, "Rdot": ca.reshape(Rdot, R.shape), "J": J, "H": qss.H,
            "eta_star_dot": sd}


def s_rho_box(rho: float, gamma1: float, gamma2: float, b: float, n: int, period: float,
              theta_box: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A box of (t, e1, e2, eta~, theta) that contains one period x S(rho) x the parameter box:
    |e1_i| <= gamma1 b rho, |e2_i| <= gamma2 b rho, |eta~_i| <= rho (each rounded up), t over
    one period widened by the signals' margin."""
    r1 = up(up(gamma1 * b) * rho)
    r2 = up(up(gamma2 * b) * rho)
    T = up(period * (1.0 + PERIOD_MARGIN)) if period > 0 else 0.0
    lo = np.r_[0.0, [-r1] * n, [-r2] * n, [-rho] * n, theta_box[:, 0]]
    hi = np.r_[T, [r1] * n, [r2] * n, [rho] * n, theta_box[:, 1]]
    return lo, hi


class SecondOrder:
    """The certified bounds of :data:`QUANTITIES` over S(rho) for one problem.

    Parameters
    ----------
    qss : QuasiSteadyState
        The simplified DOB's quasi-steady state (its graph of the loop).
    period : float
        The period of the signals (0: time-invariant).
    use_c : bool
        Generated C for the affine evaluator (numpy otherwise; the same arithmetic).
    """

    def __init__(self, qss: QuasiSteadyState, period: float, use_c: bool = True):
        n = qss.problem.model.n
        self.n, self.period = n, float(period)
        self.theta_box = np.asarray(qss.problem.model.theta_box, dtype=float)
        ex = second_order_expressions(qss)
        z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
        outs = [ca.vec(ca.densify(ex[k])) for k in QUANTITIES]
        self.sizes = [o.numel() for o in outs]
        self.offsets = np.cumsum([0] + self.sizes)
        self.function = ca.Function("second_order", [z], [ca.vertcat(*outs)])
        # one evaluator per quantity: each branch and bound evaluates only its own output
        self.parts = {k: ca.Function(f"second_order_{k}", [z], [o])
                      for k, o in zip(QUANTITIES, outs)}
        self.affine = {k: AffineFunction(f, use_c=use_c) for k, f in self.parts.items()}
        self._maps: dict = {}

    def values(self, Z: np.ndarray) -> np.ndarray:
        """The stacked outputs at points Z (d, N), float evaluation (not a bound)."""
        N = Z.shape[1]
        if N not in self._maps:
            self._maps[N] = self.function.map(N)
        return np.array(self._maps[N](Z))

    def block(self, V: np.ndarray, name: str) -> np.ndarray:
        k = QUANTITIES.index(name)
        return V[self.offsets[k]:self.offsets[k + 1]]

    def _upper(self, name: str, lo: np.ndarray, hi: np.ndarray):
        k = QUANTITIES.index(name)
        width0 = np.where(hi > lo, hi - lo, np.inf)[:, None]
        m = self.sizes[k]
        affine = self.affine[name]

        def upper(L, H):
            C, R = box_form_inputs(L, H)
            c, lin, err = affine.forms(C, R)
            d = lin.shape[1]
            # nonnegative sums of d + 2, then 2 (b - a), terms, and one sqrt: up_nonneg
            mag = up_nonneg(np.abs(c) + np.abs(lin).sum(axis=1) + err, d + 2)
            sq = up_nonneg((mag * mag).sum(axis=0), 2 * m)
            out = up_nonneg(np.sqrt(sq), 1)
            # split where the linear part of the forms weighs most in the norm (halving a
            # dimension halves its column of lin); not part of the bound
            # and, for the remainder, where the box is widest relative to the domain
            rel = (H - L) / width0
            rel = rel / np.maximum(rel.sum(axis=0), 1e-300)
            with np.errstate(invalid="ignore", over="ignore"):   # inf * 0 where unbounded
                score = (np.einsum("kn,kdn->dn", mag, np.abs(lin))
                         + (mag * err).sum(axis=0) * rel)
            return np.where(np.isfinite(out), out, np.inf), np.where(np.isfinite(score), score,
                                                                      0.0)

        return upper

    def _attained(self, name: str):
        def attained(L, H):
            Z = 0.5 * (L + H)
            key = (name, Z.shape[1])
            if key not in self._maps:
                self._maps[key] = self.parts[name].map(Z.shape[1])
            V = np.array(self._maps[key](Z))
            return np.linalg.norm(V, axis=0), Z

        return attained

    def bound(self, name: str, lo: np.ndarray, hi: np.ndarray, rtol: float,
              max_boxes: int) -> dict:
        """The certified maximum of the norm of ``name`` over the box [lo, hi]:
        {"certified", "sampled", "boxes", "converged", "gap", "worst_case", "partition"};
        certified is None when the bound is not finite.  ``partition`` is the search's split
        tree (:func:`~dob_design.bounds.branch_and_bound.partition_record`, one sub-domain of
        the starting grid ``grid`` of [lo, hi]) for ``dob-design verify``."""
        splits = np.ones(lo.size, dtype=int)
        if hi[0] > lo[0]:
            splits[0] = T_CELLS
        r = maximize(self._upper(name, lo, hi), self._attained(name), lo, hi, rtol=rtol,
                     max_boxes=max_boxes, batch=256, initial_splits=splits, record=True)
        cert = float(r.upper) if math.isfinite(r.upper) else None
        partition = {"objective": "second_order", "quantity": name, "lo": lo.copy(),
                     "hi": hi.copy(), "grid": splits.tolist(),
                     "parts": [{"cols": [0, int(np.prod(splits))], **r.partition}]}
        return {"certified": cert, "sampled": float(r.best), "boxes": int(r.boxes),
                "converged": bool(r.converged), "gap": float(r.gap),
                "worst_case": [float(x) for x in r.best_point],
                "reason": None if cert is not None else "the affine bound is not finite",
                "partition": partition}

    def bounds(self, rho: float, gamma1: float, gamma2: float, b: float, rtol: float,
               max_boxes: int, rtol_second: float = 0.5) -> dict:
        """Every quantity over the box of S(rho) (:func:`s_rho_box`): d/dt eta* with ``rtol``,
        the second-order terms (which enter the bound multiplied by rho or mu) with the looser
        ``rtol_second``."""
        lo, hi = s_rho_box(rho, gamma1, gamma2, b, self.n, self.period, self.theta_box)
        out = {}
        for name in QUANTITIES:
            tol = rtol if name == "eta_star_dot" else rtol_second
            out[name] = self.bound(name, lo, hi, tol, max_boxes)
            out[name]["partition"].update(rho=float(rho), gamma1=float(gamma1),
                                          gamma2=float(gamma2), b=float(b),
                                          period=self.period)
        return out

