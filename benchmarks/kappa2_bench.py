"""Benchmark of the kappa2 bound on the paper's example, on work budgets.

Prints, per box budget (250k, 500k, 1M by default): boxes evaluated, wall time of the branch
and bound, boxes/s, CPU seconds of the whole bound (all threads, sampling and IPOPT included)
and boxes per CPU second, sampled and certified kappa2 and the gap reached (the search stops early at
the gap target ``--rtol``, default 0.03); then the cost per box of each kernel of the box bound
(affine forms of g and D, local bound of ||H||, vertex kernel; C and numpy) in CPU
microseconds of one thread (the least of several repetitions: a loaded machine inflates wall
times, far less the least CPU time), on 16,384 boxes the last branch and bound evaluated.

    .venv/bin/python benchmarks/kappa2_bench.py [boxes ...] [--rtol=0.03] [--numpy]

Set DOB_DESIGN_THREADS=1 to measure one thread (the certified values do not change).
"""

import sys
import time

import numpy as np

from dob_design.bounds import inertia_ratio_norm_bound, kappa2_bound
from dob_design.bounds import kappa2 as K2
from dob_design.lyapunov import error_lyapunov
from dob_design.problem import paper_problem
from dob_design.rigorous.affine import box_form_inputs
from dob_design.quasi_steady_state import derive

L_PAPER = 2.735927708164806  # the tool's level set for this example


def main(argv):
    use_c = "--numpy" not in argv
    rtol = next((float(a.split("=", 1)[1]) for a in argv if a.startswith("--rtol=")), 0.03)
    budgets = [int(float(a)) for a in argv if not a.startswith("--")] or [250_000, 500_000,
                                                                          1_000_000]
    p = paper_problem()
    qss = derive(p)
    lyap = error_lyapunov(p.Kp, p.Kd)
    c = inertia_ratio_norm_bound(p.model, np.random.default_rng(0))
    print(f"||M^-1 M_bar||: sampled {c.sampled:.6g} certified {c.certified:.6g}")
    print(f"{'budget':>9} {'boxes':>9} {'B&B s':>7} {'boxes/s':>9} {'CPU s':>7} "
          f"{'boxes/CPU s':>11} {'sampled':>9} {'certified':>10} {'gap':>8} {'conv':>5}")
    seen = []

    def keep(upper):  # the boxes the search evaluates (for the per-kernel costs below)
        def recorded(L, H):
            seen.append((L.copy(), H.copy()))
            return upper(L, H)
        return recorded

    for nb in budgets:
        seen.clear()
        cpu = time.process_time()
        k = kappa2_bound(qss, lyap, L_PAPER, 40.0, c, np.random.default_rng(0), max_boxes=nb,
                         rtol=rtol, use_c=use_c, _upper_hook=keep)
        cpu = time.process_time() - cpu
        d = k.details
        gap = k.certified / k.sampled - 1 if k.certified is not None else float("nan")
        print(f"{nb:9d} {d['boxes']:9d} {d['branch_and_bound_s']:7.1f} {d['boxes_per_s']:9.0f} "
              f"{cpu:7.1f} {d['boxes'] / cpu:11.0f} "
              f"{k.sampled:9.4f} {k.certified if k.certified is not None else float('nan'):10.4f}"
              f" {gap:8.4f} {str(d['converged']):>5}", flush=True)
    prob = K2.Kappa2Problem(qss, lyap, L_PAPER, 40.0, c.certified, use_c=use_c)
    t, e, _, _ = prob.samples(np.random.default_rng(0), 100000)
    prob.calibrate_local_h(np.concatenate([t[None, :256], e[:, :256]]))
    prob.calibrate_splits(np.concatenate([t[None, :256], e[:, :256]]))
    prob.grid_cells = np.array(K2.initial_splits(prob), dtype=float)
    # the boxes of the search itself (not the starting grid), contracted and feasible
    Ls = np.concatenate([b[0] for b in seen[1:]], axis=1)
    Hs = np.concatenate([b[1] for b in seen[1:]], axis=1)
    pick = np.sort(np.random.default_rng(1).choice(Ls.shape[1], min(16384, Ls.shape[1]),
                                                   replace=False))
    L, H, ok = prob.contract(Ls[:, pick], Hs[:, pick])
    C, R = box_form_inputs(L, H)
    wc, gw, whi = prob._geometry(L, H, C, R)
    idx = np.flatnonzero(ok & (whi >= 0))
    C, R, wc, gw, whi = C[:, idx], R[:, idx], wc[idx], gw[:, idx], whi[idx]
    N = idx.size

    def per_box(f, reps=5):
        """Least CPU microseconds per box of ``f`` over ``reps`` runs (after one warm-up)."""
        f()
        best = np.inf
        for _ in range(reps):
            t0 = time.process_time()
            f()
            best = min(best, time.process_time() - t0)
        return best / N * 1e6

    print(f"per-kernel cost on {N} boxes of the search (CPU us/box, one thread; "
          f"DOB_DESIGN_THREADS=1 for the pool's share):")
    if prob.compiled:
        gf, df = prob.g_aa.raw(C, R), prob.d_aa.raw(C, R)
        rows = [("affine forms of g (C)", lambda: prob.g_aa.raw(C, R)),
                ("affine forms of D (C)", lambda: prob.d_aa.raw(C, R))]
        KH = np.full(N, np.inf)
        if prob.local_h is not None:
            KH = prob.local_h.bound(C, R, df) * prob.radius_scale
            rows.append(("local bound of ||H|| (C, one box)",
                         lambda: prob.local_h.bound(C, R, df)))
        g_raw = prob.g_aa.raw
        rows.append(("vertex kernel (C, forms given)", lambda: prob._vertex_bound_c(
            C, R, KH, wc, gw, whi, dforms=df)))
        for name, f in rows:
            if name.startswith("vertex"):
                prob.g_aa.raw = lambda C_, R_: gf
            try:
                us = per_box(f)
            finally:
                prob.g_aa.raw = g_raw
            print(f"  {name:34s} {us:7.2f} us/box  {1e6 / us:>10,.0f} boxes/s")
    for name, numpy in (("C", False), ("numpy", True)):
        if name == "C" and not prob.compiled:
            continue
        Lb, Hb = Ls[:, pick], Hs[:, pick]

        def whole():  # every box its own local bound of ||H|| (no cached ancestor)
            if prob.local_h is not None:
                prob.local_h.cache.clear()
            return prob.upper(Lb, Hb, numpy=numpy, scores=True)
        us = per_box(whole, reps=1 if numpy else 5)
        print(f"  {'box bound, all of it (' + name + ', no cache)':34s} {us:7.2f} us/box  "
              f"{1e6 / us:>10,.0f} boxes/s")


if __name__ == "__main__":
    main(sys.argv[1:])
