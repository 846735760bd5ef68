"""The per-box enclosure of kappa2_E on the UR5 example, measured: how large a (t, e) box may be
for the box bound of the inertia metric's kappa2 problem (bounds/metric_kappa2.py) to be finite,
and how close it is there to the values attained on the box.

Seeded boxes (``--boxes`` per size, 40 by default) about feasible points of Omega_E (w = 1/64,
the example's settings), widths as fractions of the root box of the kappa2 search (t: one
period; e: the box of e' P_e e <= l_w).  Per size: the fraction of boxes with a finite bound,
and the median over those of

    ratio = (the box's contribution to the certified kappa2_E) / (the largest value of
            ||d/dt eta*||_{M_bar(q)} attained at seeded points of the box)

(the contribution is the inner bound times the frame's scale; the attained value at a point
(t, e) is the maximum over the parameter vertices of ||g + H eta~||_{M_bar} over the eta~ of
Omega_E, taken at its best candidates: eta~ along H' g and along the top singular vector of H,
both in the metric, so the ratio errs upward).  The frame and the certified constants come from
the evidence of the example (about 3 minutes; ``--cache PATH`` keeps them).

Run: python benchmarks/ur5_box_enclosure.py [--variant NAME] [--boxes N] [--cache PATH] [--axes]
(``--axes``: also one axis at a time at full width, the others small; ``--frozen 5``: M, C, G,
N evaluated at q_6 = 0, a measurement of what eliminating joint 6 would give, not a bound)
variants: ``global`` (the former K = b_E sqrt(g_max) ||B D||, with the same solves),
``metric`` (K = ||B D A|| / s_minus, :func:`~dob_design.bounds.metric_kappa2.frame_problem`),
``torque`` (the torque form, :mod:`~dob_design.bounds.metric_torque`: (drift + beta size) /
g_min^1/2 per box), ``torque-h`` (its drift's H term alone: the ratio is then that of the H
term's bound to the whole attained value, a measure of how its enclosure grows).
"""

import os
import pickle
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from common import option as _option

W = 1.0 / 64
SIZES = [(0.0, 0.0), (1e-5, 1e-3), (1e-5, 1e-2), (1e-5, 3e-2), (1e-5, 1e-1), (1e-3, 1e-2),
         (1e-3, 1e-1), (2e-2, 2e-3), (2e-2, 2e-2), (1e-1, 1e-1)]


def example_problem():
    from dob_design.problem_file import example_toml, load_problem

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "ur5.toml"
        path.write_text(example_toml("ur5"), encoding="utf-8")
        return load_problem(path)


def frame_data(problem, cache):
    """The frame and the certified constants of the example at w = 1/64 (cached)."""
    if cache and os.path.exists(cache):
        with open(cache, "rb") as fh:
            data = pickle.load(fh)
        if "beta" in data:
            return data
    from dob_design.evidence import Evidence
    from dob_design.settings import Settings

    ev = Evidence(problem, Settings(**problem.settings).replace(wall_clock_cap_s=None))
    fr = ev.energy_frame(W)
    out = dict(l=ev.energy_level(W), period=float(ev.period), P=ev.lyapunov.P_e, frame=fr,
               b_E=ev.energy_b(W), b_E_sampled=ev.energy_b(W, sampled=True),
               s_minus=ev.structural["s_minus"], s_plus=ev.structural["s_plus"],
               beta=ev.energy_beta(W).certified)
    if cache:
        with open(cache, "wb") as fh:
            pickle.dump(out, fh)
    return out


def true_values(qss, problem, P, l, t, e):
    """max over the parameter vertices and (candidates of) the eta~ of Omega_E of
    ||g + H eta~||_{M_bar(q)} at points (t, e) (columns); -inf outside e' P e <= l."""
    model, n = problem.model, problem.model.n
    N = t.size
    quad = np.einsum("iN,ij,jN->N", e, P, e)
    ok = quad <= l
    r = np.sqrt(np.maximum(0.0, 2 * (l - quad)) / W)
    q = np.stack([problem.reference(float(s))[0] for s in t], axis=1) - e[:n]
    Mb = np.array(model.M.map(N)(q, np.repeat(model.theta_nominal[:, None], N, 1)))
    Mb = Mb.reshape(n, N, n).transpose(1, 0, 2)
    Lc = np.linalg.cholesky(Mb)                      # M_bar = Lc Lc'
    best = np.full(N, -np.inf)
    gf, Hf = qss.function("g").map(N), qss.function("H").map(N)
    for v in problem.model.box_vertices():
        th = np.repeat(np.asarray(v, dtype=float)[:, None], N, 1)
        g = np.array(gf(t.reshape(1, -1), e, np.zeros((n, N)), th))
        H = np.array(Hf(t.reshape(1, -1), e, np.zeros((n, N)), th)).reshape(n, N, n)
        H = H.transpose(1, 0, 2)
        a = np.einsum("Nji,jN->Ni", Lc, g)           # Lc' g: ||g||_{M_bar} = ||a||
        # eta~ = Lc^-T z, ||eta~||_{M_bar} = ||z||: Hz = Lc' H Lc^-T
        Hz = np.einsum("Nji,Njk->Nik", Lc, H)
        Hz = np.linalg.solve(Lc, Hz.transpose(0, 2, 1)).transpose(0, 2, 1)
        U, S, Vt = np.linalg.svd(Hz)
        cands = [np.einsum("Nji,Nj->Ni", Hz, a), Vt[:, 0, :], -Vt[:, 0, :]]
        for z in cands:
            z = z / np.maximum(np.linalg.norm(z, axis=1, keepdims=True), 1e-300) * r[:, None]
            val = np.linalg.norm(a + np.einsum("Nij,Nj->Ni", Hz, z), axis=1)
            best = np.maximum(best, val)
    return np.where(ok, best, -np.inf)


def frozen_joints(problem, joints):
    """The problem with M, C, G, N evaluated at q_j = 0 for the ``joints`` (measurement only:
    equal to the original functions where they do not depend on those joints, which this does
    not prove)."""
    import dataclasses

    import casadi as ca

    m = problem.model
    q0 = ca.vertcat(*[0 if i in joints else m.q[i] for i in range(m.n)])
    sub = {k: ca.substitute(getattr(m, k + "_expr"), m.q, q0) for k in ("M", "C", "G")}
    Nx = ca.substitute(m.N(m.q, m.dq, m.theta), m.q, q0)
    fns = dict(M=ca.Function("M", [m.q, m.theta], [sub["M"]]),
               C=ca.Function("C", [m.q, m.dq, m.theta], [sub["C"]]),
               G=ca.Function("G", [m.q, m.theta], [sub["G"]]),
               N=ca.Function("N", [m.q, m.dq, m.theta], [Nx]))
    model = dataclasses.replace(m, M_expr=sub["M"], C_expr=sub["C"], G_expr=sub["G"], **fns)
    return dataclasses.replace(problem, model=model)


class TorqueBound:
    """The torque form's box bound of kappa2_E (bounds/metric_torque.py): (drift + beta size)
    per box, with the drift's and the size's own Kappa2Problems; ``part`` "h": the drift's H
    term alone (g = 0), the enclosure of A' D_Z A."""

    def __init__(self, qss, data, part=None):
        import dataclasses
        import types

        import casadi as ca

        from dob_design.bounds.kappa2_problem import Kappa2Problem
        from dob_design.bounds.metric_torque import torque_problems

        fr = data["frame"]
        (drift, size), _ = torque_problems(qss, fr["A"], W * fr["g_min"].certified,
                                           data["s_minus"])
        if part == "h":
            n = qss.problem.model.n
            zero = ca.SX.zeros(n, 1) + 0 * drift.t
            drift = dataclasses.replace(drift, g=zero, functions={},
                                        eta_star_dot=ca.mtimes(drift.H, drift.eta_tilde))
        lyap = types.SimpleNamespace(P_e=data["P"])
        self.drift = Kappa2Problem(drift, lyap, data["l"], data["period"], 1 / data["s_minus"])
        self.size = None if part == "h" else Kappa2Problem(size, lyap, data["l"],
                                                            data["period"], 1 / data["s_minus"])
        self.lo, self.hi, self.c_T = self.drift.lo, self.drift.hi, self.drift.c_T
        self.beta = data["beta"]

    def upper(self, L, H):
        ub = self.drift.upper(L, H)
        return ub if self.size is None else ub + self.beta * self.size.upper(L, H)


def build(variant, problem, data):
    """(the Kappa2Problem of the frame, scale, seconds)."""
    from dob_design.bounds import Bound
    from dob_design.bounds.kappa2_problem import Kappa2Problem
    from dob_design.bounds.metric_kappa2 import frame_problem
    from dob_design.quasi_steady_state import derive
    import types

    start = time.perf_counter()
    qss = derive(problem)
    if variant.startswith("torque"):
        prob = TorqueBound(qss, data, part="h" if variant == "torque-h" else None)
        scale = 1 / np.sqrt(data["frame"]["g_min"].certified)
        return qss, prob, scale, time.perf_counter() - start
    bE = Bound("b_E", "max", data["b_E_sampled"], data["b_E"], "", {})
    kw = {} if variant == "global" else {"s_minus": data["s_minus"]}
    (mq, cMM, scale), _ = frame_problem(qss, data["frame"], bE, W, **kw)
    prob = Kappa2Problem(mq, types.SimpleNamespace(P_e=data["P"]), data["l"], data["period"],
                         cMM.certified)
    return qss, prob, scale, time.perf_counter() - start


def axis_sizes(d, base=(1e-5, 1e-2), wide=1.0):
    """One axis at a time at ``wide`` of the root box, the others at ``base`` (t, e)."""
    out = []
    for j in range(d):
        frac = np.array([base[0]] + [base[1]] * (d - 1))
        frac[j] = wide
        out.append((f"axis {j} ({'t' if j == 0 else ('e1' if j <= (d - 1) // 2 else 'e2')}"
                    f"[{(j - 1) % ((d - 1) // 2) + 1 if j else ''}])", frac))
    return out


def measure(qss, problem, prob, scale, data, boxes, per_box, seed=0, sizes=None):
    partial = getattr(prob, "size", True) is None  # torque-h: a part of the bound only
    from dob_design.bounds.kappa2_problem import level_set_samples

    rng = np.random.default_rng(seed)
    model = problem.model
    t, e, _, _ = level_set_samples(rng, boxes, data["period"], data["P"], data["l"], W,
                                   model.theta_box[:, 0], model.theta_box[:, 1])
    C = np.concatenate([t[None], e])
    width = prob.hi - prob.lo
    rows = []
    if sizes is None:
        sizes = [((ft, fe), np.array([ft] + [fe] * (C.shape[0] - 1))) for ft, fe in SIZES]
    for label, frac in sizes:
        Lb = np.maximum(C - 0.5 * (frac * width)[:, None], prob.lo[:, None])
        Hb = np.minimum(C + 0.5 * (frac * width)[:, None], prob.hi[:, None])
        t0 = time.process_time()
        ub = prob.upper(Lb, Hb)
        cpu = time.process_time() - t0
        u = rng.random((boxes, per_box, C.shape[0]))
        u[:, 0] = 0.5
        pts = Lb.T[:, None, :] + u * (Hb - Lb).T[:, None, :]
        pts = pts.reshape(-1, C.shape[0]).T
        vals = true_values(qss, problem, data["P"], data["l"], pts[0], pts[1:])
        att = vals.reshape(boxes, per_box).max(axis=1)
        fin = np.isfinite(ub) & (att > 0)
        ratio = scale * ub[fin] / att[fin]
        if partial is False and (ratio < 1 - 1e-9).any():
            print(f"  !! a bound below an attained value at size {label}: min ratio "
                  f"{ratio.min():.6g}")
        rows.append((label, float(np.isfinite(ub).mean()),
                     float(np.median(ratio)) if ratio.size else np.nan,
                     float(np.median(scale * ub[fin])) if ratio.size else np.nan,
                     cpu / boxes * 1e3))
    return rows


def main():
    args = sys.argv[1:]
    variant = _option(args, "--variant", "metric")
    boxes = int(_option(args, "--boxes", "40"))
    per_box = int(_option(args, "--points", "32"))
    cache = _option(args, "--cache", None)
    axes = "--axes" in args
    problem = example_problem()
    data = frame_data(problem, cache)
    frozen = _option(args, "--frozen", None)
    if frozen is not None:
        problem = frozen_joints(problem, [int(j) for j in frozen.split(",")])
    qss, prob, scale, secs = build(variant, problem, data)
    print(f"UR5 kappa2_E box enclosure, variant {variant}: frame G in "
          f"[{data['frame']['g_min'].certified:.4g}, {data['frame']['g_max'].certified:.4g}], "
          f"scale {scale:.4g}, c_MM {prob.c_T:.4g}; set-up {secs:.0f} s; {boxes} boxes a size, "
          f"{per_box} points a box")
    print("| t width | e width | finite | median ratio | median bound | ms a box |")
    print("|---|---|---|---|---|---|")
    for (ft, fe), fin, ratio, med, ms in measure(qss, problem, prob, scale, data, boxes,
                                                 per_box):
        print(f"| {ft:g} | {fe:g} | {fin:.2f} | {ratio:.4g} | {med:.4g} | {ms:.1f} |")
    if axes:
        print("one axis at full width, t at 1e-5, the other e axes at 1e-2:")
        print("| axis | finite | median ratio | median bound |")
        print("|---|---|---|---|")
        for lab, fin, ratio, med, _ in measure(qss, problem, prob, scale, data, boxes, per_box,
                                               sizes=axis_sizes(prob.lo.size)):
            print(f"| {lab} | {fin:.2f} | {ratio:.4g} | {med:.4g} |")


if __name__ == "__main__":
    main()
