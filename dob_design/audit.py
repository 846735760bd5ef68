"""The paper audit: are the published constants of Section 4 valid bounds, and what follows.

Ha & Back report kappa1' = 3.1, kappa2' = 49.7, kappa3' = 232.8, eps_bar = 5e-6 and mu* = 0.001
for eps = 0.1. Each is judged against what the tool sampled (a value attained: a published bound
below it is false) and certified (a true bound: a published bound beyond it is valid); in between
the verdict is undetermined.
"""

from __future__ import annotations

import math

from .theorems import theorem2_design, theorem2_eps_for_mu

__all__ = ["PAPER_PUBLISHED", "paper_audit"]

PAPER_PUBLISHED = {"kappa1": 3.1, "kappa2": 49.7, "kappa3": 232.8, "eps_bar": 5e-6,
                   "mu_star": 1e-3}


def _judge_max(published, sampled, certified):
    if published < sampled:
        return False, f"below the attained value {sampled:.4g}: not an upper bound"
    if certified is not None and published >= certified:
        return True, f"at least the certified bound {certified:.4g}"
    return None, "between the attained value and the certified bound"


def _judge_min(published, sampled, certified):
    if published > sampled:
        return False, f"above the attained value {sampled:.4g}: not a lower bound"
    if certified is not None and published <= certified:
        return True, f"at most the certified bound {certified:.4g}"
    return None, "between the certified bound and the attained value"


def paper_audit(cert) -> dict:
    """Judge the published numbers against a :class:`~dob_design.certificate.Certificate`."""
    pub = PAPER_PUBLISHED
    k1, k2, k3 = cert.kappa1, cert.kappa2, cert.kappa3
    ly, l, eps = cert.lyapunov, cert.l, cert.problem.eps
    items = []
    for name, bound, judge in (("kappa1", k1, _judge_max), ("kappa2", k2, _judge_max),
                               ("kappa3", k3, _judge_min)):
        valid, note = judge(pub[name], bound.sampled, bound.certified)
        items.append({"name": name, "published": pub[name], "sampled": bound.sampled,
                      "certified": bound.certified, "valid": valid, "note": note})
    # eps_bar must not exceed min(eps_bar1, eps_bar2), which decreases with kappa2.
    optimistic = theorem2_design(k1.sampled, k2.sampled, k3.sampled, ly.lam, ly.lambda_max,
                                 ly.lambda_min, l, eps)
    sound = cert.theorem
    if pub["eps_bar"] > optimistic.eps_bar:
        v, note = False, (f"exceeds min(eps_bar1, eps_bar2) = {optimistic.eps_bar:.4g} even with "
                          "the attained kappa2")
    elif sound is not None and pub["eps_bar"] <= sound.eps_bar:
        v, note = True, f"at most the certified eps_bar {sound.eps_bar:.4g}"
    else:
        v, note = None, (f"between the certified eps_bar {sound.eps_bar:.4g} and the attained "
                         f"{optimistic.eps_bar:.4g}" if sound is not None and sound.eps_bar
                         is not None else "no certified eps_bar to compare with")
    items.append({"name": "eps_bar", "published": pub["eps_bar"], "sampled": optimistic.eps_bar,
                  "certified": None if sound is None else sound.eps_bar, "valid": v,
                  "note": note})
    # mu* = 0.001 is certified iff it is below the tool's certified mu*; it is beyond any proof
    # by Theorem 2 if it exceeds the mu* that even the attained (optimistic) constants give.
    mu_pub = pub["mu_star"]
    mu_opt = optimistic.mu_star
    mu_cert = None if sound is None else sound.mu_star
    if mu_opt is not None and mu_pub > mu_opt:
        v, note = False, (f"above {mu_opt:.4g}, the mu* that even the attained constants give: "
                          "Theorem 2 cannot certify it")
    elif mu_cert is not None and mu_pub <= mu_cert:
        v, note = True, f"below the certified mu* {mu_cert:.4g}"
    else:
        v, note = None, (f"between the certified mu* {mu_cert:.4g} and the attained "
                         f"{mu_opt:.4g}" if mu_cert is not None and mu_opt is not None
                         else "no certified mu* to compare with")
    items.append({"name": "mu_star", "published": mu_pub, "sampled": mu_opt,
                  "certified": mu_cert, "valid": v, "note": note})
    from_paper = theorem2_design(pub["kappa1"], pub["kappa2"], pub["kappa3"], ly.lam,
                                 ly.lambda_max, ly.lambda_min, l, eps)
    eps_paper = (pub["eps_bar"] * pub["kappa2"] ** 2 / (ly.lam * ly.lambda_min)) ** 0.5
    mu_paper = pub["kappa3"] / (pub["kappa1"] ** 2 / 2 + 1 / (4 * pub["eps_bar"])
                                + 1 / (4 * ly.lambda_max))
    at_mu = None
    if all(b.certified is not None for b in (k1, k2, k3)):
        at_mu = theorem2_eps_for_mu(mu_pub, k1.certified, k2.certified, k3.certified, ly.lam,
                                    ly.lambda_max, ly.lambda_min, l).eps_guaranteed
    return {
        "published": dict(pub),
        "items": items,
        "eps_from_paper_numbers": eps_paper,
        "mu_star_from_paper_numbers": mu_paper,
        "mu_star_theorem2_from_paper_kappas": from_paper.mu_star,
        "eps_guaranteed_at_paper_mu": at_mu if at_mu is not None and math.isfinite(at_mu)
        else None,
        "notes": [
            "Table 1 has b != a2, so dM/dt = C + C' (Remark 1) does not hold for the paper's own "
            "parameters; the tool differentiates eta* symbolically instead.",
            "kappa3 is computed from the symmetric part of Gamma M^-1 M_bar (docs/method.md, section 5); at the "
            "nominal plant Gamma M^-1 M_bar = 170 I, so no valid kappa3 exceeds 170.",
        ],
    }
