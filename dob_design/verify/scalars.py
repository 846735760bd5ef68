"""Ball scalars of the checker's chain (``dob-design verify``): arb balls of floats, their
outward ends, the eigenvalue balls of a symmetric matrix, the sharp theorem's K(rho)
iteration, and the record of one checked link."""

from __future__ import annotations

import flint

__all__ = ["ball", "upper", "lower", "item", "eigen_balls", "rho_sharp"]

A = flint.arb


def ball(x) -> flint.arb:
    """The exact ball of the float x."""
    return A(float(x))


def item(name, cert, recomputed, ok, reason=None) -> dict:
    """One link of the chain: the certificate's value, the recomputed one, confirmed or why not."""
    return {"name": name, "certificate": cert, "recomputed": recomputed, "confirmed": bool(ok),
            "reason": None if ok else reason}


def upper(x: flint.arb) -> float:
    """The ball's upper end (a float at or above every point of it)."""
    return float(x.upper())


def lower(x: flint.arb) -> float:
    """The ball's lower end."""
    return float(x.lower())


def rho_sharp(mu, k2w, k3, K) -> flint.arb:
    """An upper bound of rho_inf(mu') for every 0 < mu' <= mu (balls): the K(rho) iteration
    from rho_1 = mu kappa2_w / kappa3 on the monotone envelope K_env(rho) = min(kappa2_w,
    min{K(r): grid r > rho}) (every grid value above rho bounds max ||d/dt eta*|| over S(rho),
    whose sets grow with rho).  The iteration is nondecreasing in mu and in rho, so its value
    at mu bounds it at every smaller mu."""
    mu, k2w, k3 = map(ball, (mu, k2w, k3))
    rho = A((mu * k2w / k3).upper())
    for _ in range(400):
        above = [ball(k) for r, k in K if r > rho.upper()]
        kk = k2w
        for k in above:
            if k < kk:
                kk = k
        nxt = mu * kk / k3
        if not nxt.upper() < rho.upper():
            break
        rho = A(nxt.upper())
    return rho


def eigen_balls(P):
    """Balls of the smallest and largest eigenvalue of the symmetric P (arb; repeated eigenvalues allowed)."""
    M = flint.acb_mat([[flint.acb(float(x)) for x in row] for row in P])
    ev = sorted((e.real for e in M.eig(multiple=True)), key=lambda x: float(x.mid()))
    return ev[0], ev[-1]
