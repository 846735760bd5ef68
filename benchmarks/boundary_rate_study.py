"""Sampled study of V_w' on the boundary of Omega_w for the paper's example (seeded), and the
certified boundary-rate bound at a box budget (dob_design/bounds/boundary_rate.py).

    .venv/bin/python benchmarks/boundary_rate_study.py [--points 200000] [--boxes 0]

Prints (a) the mu at which the exact V_w' (max over sampled boundary points and eta~
directions) first reaches 0, (b) the mu of the pointwise sphere bound with lambda_max(-sym H)
and with ||H||, (c) the same with the parts of ||b|| and of the box bound's decoupling, and
with ``--boxes N`` the certified mu of the branch and bound within N boxes.  At fixed (t, e,
theta, eta~) V_w' = P - Q / mu with Q = w eta~' Gamma R eta~ > 0, so the exact threshold is
the largest P / Q.  Figures of one run (seed 1, 200,000 points): (a) 19.7, (b) 6.96 and 6.03,
(c) 2 B' P_e e alone 11.0, w g alone 12.0, ||2 B' P_e e|| + w ||g|| 4.75, with ||R|| ||(P_e e)_2||
and ||H|| per point 4.28, with c_MM for ||R|| 3.19, and c_MM ||D|| for ||H|| 2.61 (the samples
of this script give 5-25 % other figures: they lie on other points).
"""

from __future__ import annotations

import argparse
import dataclasses
import time

import numpy as np

import dob_design as dd
from dob_design.bounds.arrays import map_stack
from dob_design.bounds.boundary_rate import BoundaryRate, boundary_rate_mu
from dob_design.lyapunov import error_lyapunov
from dob_design.quasi_steady_state import derive

# the sharp theorem's weight, level and certified constants (reports/certificate.json)
W, L_W, KAPPA3, C_MM = 0.125, 0.4842010835748369, 86.72169471518757, 2.174027581422171


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--boxes", type=int, default=0)
    args = ap.parse_args()
    problem = dd.paper_problem(eps=0.1)
    br = BoundaryRate(dataclasses.replace(derive(problem), fast_weight=W),
                      error_lyapunov(problem.Kp, problem.Kd), L_W, 40.0, KAPPA3, C_MM,
                      max_boxes=args.boxes or None)
    rng = np.random.default_rng(1)
    n, N, P = 2, args.points, br.P
    t, e = br.samples(rng, N)
    lo, hi = br.k2.theta_lo, br.k2.theta_hi
    th = lo[:, None] + (hi - lo)[:, None] * rng.random((lo.size, N))
    vert = rng.random(N) < 0.8
    th[:, vert] = br.V[:, rng.integers(br.V.shape[1], size=vert.sum())]
    g, H, B = br.pieces(t[None], e, np.zeros((n, N)), th)
    H, B = map_stack(H, n, n), map_stack(B, n, n)
    R = -B
    S = np.einsum("ij,Njk->Nik", np.asarray(problem.gamma), R)
    Pe2 = (P @ e)[n:]
    b1 = 2 * np.einsum("Nji,jN->iN", B, Pe2)         # 2 B' P_e e
    b = b1 - W * g
    a2 = (e**2).sum(axis=0)
    c2 = 2 * (L_W - np.einsum("iN,ij,jN->N", e, P, e)) / W
    ok = c2 > 1e-12
    c = np.sqrt(np.maximum(c2, 0.0))
    ang = np.linspace(0, 2 * np.pi, 721)[:-1]
    U = np.stack([np.cos(ang), np.sin(ang)])
    worst = -np.inf
    for s in range(0, N, 20_000):
        k = slice(s, min(N, s + 20_000))
        num = (-a2[k, None] + c[k, None] * (b[:, k].T @ U)
               - W * c2[k, None] * np.einsum("iK,Nij,jK->NK", U, H[k], U))
        den = W * c2[k, None] * np.einsum("iK,Nij,jK->NK", U, S[k], U)
        worst = max(worst, float(np.where(ok[k, None], num / den, -np.inf).max()))
    print(f"(a) exact V_w' at {N} boundary points x 720 directions: first 0 at mu = "
          f"{1 / worst:.4g}")
    hs = np.linalg.eigvalsh(-0.5 * (H + H.transpose(0, 2, 1)))[:, -1]
    hn = np.linalg.norm(H, ord=2, axis=(1, 2))
    nR = np.linalg.norm(R, ord=2, axis=(1, 2))
    nD = hn * 0 + np.linalg.norm(np.einsum("Nij,Njk->Nik", H, np.linalg.inv(B)), ord=2,
                                 axis=(1, 2))       # ||D||, H = D B

    def mu_of(lin, h):
        phi = np.where(ok, (-a2 + c * lin) / (W * KAPPA3 * np.where(ok, c2, 1.0)) + h / KAPPA3,
                       -np.inf)
        return 1 / phi.max()
    nb, ng, nb1 = (np.linalg.norm(x, axis=0) for x in (b, W * g, b1))
    print(f"(b) sphere bound: lambda_max(-sym H) mu = {mu_of(nb, hs):.4g}, ||H|| "
          f"{mu_of(nb, hn):.4g}")
    print("(c) parts (with ||H||): b = 2 B' P_e e only", f"{mu_of(nb1, hn):.4g};",
          f"b = w g only {mu_of(ng, hn):.4g}; ||2 B' P_e e|| + w ||g|| "
          f"{mu_of(nb1 + ng, hn):.4g}; without the H term {mu_of(nb, 0 * hn):.4g}")
    pn = np.linalg.norm(Pe2, axis=0)
    print("    the box bound's decoupling: 2 ||R|| ||(P_e e)_2|| + w ||g||, ||H||",
          f"{mu_of(2 * nR * pn + ng, hn):.4g}; with c_MM for ||R||",
          f"{mu_of(2 * C_MM * pn + ng, hn):.4g}; and c_MM ||D|| for ||H||",
          f"{mu_of(2 * C_MM * pn + ng, C_MM * nD):.4g}")
    if args.boxes:
        start = time.process_time()
        res = boundary_rate_mu(br, np.random.default_rng(0), max_boxes=args.boxes)
        print(f"certified: mu = {res.mu:.4g} (sup phi <= {res.phi_upper:.4g}, attained "
              f"{res.phi_sampled:.4g}) in {res.boxes} boxes, {time.process_time() - start:.0f} "
              f"s CPU, converged: {res.converged}")


if __name__ == "__main__":
    main()
