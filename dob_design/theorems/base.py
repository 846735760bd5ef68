"""One interface for every theorem: the constants it needs, its conditions, its design rule
(mu* for eps) and its guarantee (eps for mu).

A theorem reads certified constants from a store (anything with ``get(name) -> Bound`` and the
Lyapunov quantities, see :class:`dob_design.certificate.Evidence`), so a constant that several
theorems need is computed once.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

__all__ = ["Theorem", "Design"]


@dataclass
class Design:
    """A theorem's verdict for one problem.

    ``mu_star`` is the certified design (None when the theorem certifies nothing); ``limit``
    says what bounds it ("invariance", "eps", ...); ``reason`` why there is no design;
    ``details`` the theorem's own numbers (eps_bar, the weight w, the K(rho) table, ...).
    """

    theorem: str
    title: str
    mu_star: float | None
    limit: str | None = None
    reason: str | None = None
    details: dict = field(default_factory=dict)

    def to_json(self) -> dict:
        return {"title": self.title, "mu_star": self.mu_star, "limit": self.limit,
                "reason": self.reason, **self.details}


class Theorem(ABC):
    """A sufficient condition that turns certified constants into mu* for a tolerance eps."""

    #: key in the certificate ("theorem2", "theorem1", "sharp")
    name: str = ""
    #: how the report and the CLI call it
    title: str = ""
    #: controller form it applies to ("simplified" or "full")
    form: str = "simplified"
    #: names of the constants it needs (keys of the evidence store)
    needs: tuple = ()

    def missing(self, evidence) -> list[str]:
        """The needed constants that are not certified, as "name (reason)"."""
        out = []
        for name in self.needs:
            b = evidence.get(name)
            if b.certified is None:
                out.append(f"{name} ({b.reason})")
        return out

    @abstractmethod
    def design(self, evidence, eps: float) -> Design:
        """mu* for the tolerance eps (a Design with mu_star None and a reason if none)."""

    @abstractmethod
    def guarantee(self, evidence, mu: float) -> tuple[float | None, str | None]:
        """The eps this theorem guarantees at mu, or (None, why not)."""
