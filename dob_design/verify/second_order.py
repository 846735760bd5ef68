"""The checker of the direction-aware bound's second-order norms (``dob-design verify``).

Tune bounds ||R'||_F, ||J||_2, ||H||_F and ||d/dt eta*||_2 over the box of S(rho)
(:mod:`dob_design.bounds.second_order`, docs/method.md section 6) by a branch and bound with
tune's affine evaluator (generated C).  Here every leaf of the stored partition is bounded
again with the checker's own first-order Taylor forms (:class:`~dob_design.verify.taylor.
TaylorFunction`, numpy, every rounding bounded): per box each component x_k lies in
c_k + A_k . eps +- e_k, so |x_k| <= |c_k| + sum |A_k| + e_k and the norm is at most the
rounded-up root of the sum of the squared magnitudes.  The expressions are rebuilt from the
problem (:func:`~dob_design.bounds.second_order.second_order_expressions` on the re-derived
quasi-steady state); only the graph is shared with tune, never the arithmetic.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..bounds.second_order import QUANTITIES, second_order_expressions
from ..errors import InputError
from ..rigorous.rounding import up_nonneg

__all__ = ["SecondOrderChecker"]


class SecondOrderChecker:
    """The upper bound of one second-order norm on boxes of (t, e, eta~, theta).

    Parameters
    ----------
    qss : QuasiSteadyState
        ``derive(problem)`` of the certificate's re-derived problem.
    quantity : str
        One of :data:`~dob_design.bounds.second_order.QUANTITIES`.
    """

    kind = "max"

    def __init__(self, qss, quantity: str):
        from .taylor import TaylorFunction

        if quantity not in QUANTITIES:
            raise InputError("proof", f"unknown second-order quantity {quantity!r}")
        z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
        out = ca.vec(ca.densify(second_order_expressions(qss)[quantity]))
        self.taylor = TaylorFunction(ca.Function("second_order_check", [z], [out]))
        self.size = out.numel()

    def bound(self, L, H, target: float | None = None, chunk: int = 2048) -> np.ndarray:
        """Upper bounds of the norm over each box [L[:, j], H[:, j]] (inf where the forms do
        not close); ``target`` is unused (no contraction applies)."""
        L, H = np.asarray(L, float), np.asarray(H, float)
        out = np.empty(L.shape[1])
        d = L.shape[0]
        for s in range(0, L.shape[1], chunk):
            lo, hi = L[:, s:s + chunk], H[:, s:s + chunk]
            # the box as centre + radius eps, rounded outward so that it holds [lo, hi]
            C = 0.5 * (lo + hi)
            R = up_nonneg(np.maximum(hi - C, C - lo), 1)
            c, A, e = self.taylor(C, R)[0]
            mag = up_nonneg(np.abs(c) + np.abs(A).sum(axis=0) + e, d + 2)
            sq = up_nonneg((mag * mag).sum(axis=0), 2 * self.size)
            b = up_nonneg(np.sqrt(sq), 1)
            out[s:s + chunk] = np.where(np.isfinite(b), b, np.inf)
        return out
