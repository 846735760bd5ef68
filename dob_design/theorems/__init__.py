"""The theorems that turn certified constants into a design: one module per theorem.

* :mod:`.theorem2`: Theorem 2 of the paper (simplified DOB), and the arithmetic Theorem 1 shares;
* :mod:`.sharp`: the sharp certificate, an ultimate bound linear in mu (docs/method.md);
* :mod:`.direction`: the sharp certificate's direction-aware bound (u = mu Gamma^-1 eta').
"""

from .theorem2 import TheoremResult, theorem2_design, theorem2_eps_for_mu

__all__ = ["TheoremResult", "theorem2_design", "theorem2_eps_for_mu"]
