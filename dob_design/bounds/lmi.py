"""Assumption 1 certified from the model's own expression of M: vertex LMIs with cvxpy and
Clarabel (re-verified in ball arithmetic) where M is multi-affine in box variables,
interval branch and bound over the joint angles otherwise.

Assumption 1 of the paper asks for constants 0 < m- <= m+ with m- I <= M(q, theta) <= m+ I for
every q in the joint ranges and theta in the parameter box.

* Vertex LMI. Where M depends on q only through c_j = cos q_j and s_j = sin q_j (read off the
  CasADi expression graph of ``model.M_expr``: every use of a joint angle must be the argument of
  a cos or a sin), M is written in z = (those c_j, s_j, the parameters M depends on). Each c_j,
  s_j ranges over the interval enclosure of cos, sin over the joint range (a box relaxation of
  the circle: sound, and exact for a single cos or sin per joint). If M is multi-affine in z
  (checked symbolically: dM/dz_i does not depend on z_i), M over the box is a convex combination
  of its vertex values, so the two LMIs hold on the whole box iff they hold at the vertices. The
  SDP's answer is only a candidate: it is accepted when the solver reports an optimal status and
  the proof holds at every vertex: M(vertex) enclosed by the interval evaluator of
  :mod:`~dob_design.bounds.interval` (exact value inside), then ``sym(M) - m- I`` and
  ``m+ I - sym(M)`` proved positive definite by an LDL' factorisation in ball arithmetic
  (:func:`dob_design.rigorous.balls.is_positive_definite`); anything else is "not certified".
  (The paper's arm: z = (cos q2, a1, a2, a3), 16 vertices.)
* Branch and bound. Otherwise (planar chains in relative angles have cos q2, cos q3,
  cos(q2 + q3), ...), m- = min lambda_min(M) and m+ = max lambda_max(M) are bounded by the
  interval branch and bound of :func:`~dob_design.bounds.constants.matrix_min_eig_bound` over
  the joint angles (Rohn's rule on the centred-form enclosure of M per box). When M is affine in
  theta, lambda_min(M) is concave and lambda_max(M) convex in theta, so the parameter-box
  vertices suffice (enumerated as one more dimension of the branch and bound); otherwise the
  parameters are split too. The sampled extremes (seeded samples and the box centres visited)
  and the gap are reported; m- must be proved > 0 within the work budget ``max_boxes``.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np
from flint import arb_mat

from ..model.joints import joint_ranges as _joint_ranges
from ..rigorous import ball, ball_matrix, is_positive_definite, precision
from ..rigorous.interval_ops import HELPERS
from .interval import IntervalFunction

__all__ = ["assumption1_lmi", "multiaffine_inertia", "trig_form", "verify_vertex_lmi"]


def trig_form(model):
    """M_expr with cos q_j -> c_j and sin q_j -> s_j, or None when M uses a joint angle in any
    other way (e.g. cos(q2 + q3)).

    Returns ``(M(c, s, theta), c, s)`` with c, s symbol vectors of length n (unused ones do not
    appear in the expression).
    """
    n = model.n
    f = ca.Function("M_q_theta", [model.q, model.theta], [ca.densify(model.M_expr)])
    c, s = ca.SX.sym("c", n), ca.SX.sym("s", n)
    work: dict = {}
    out = [ca.SX(0)] * f.nnz_out(0)
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        i, o = f.instruction_input(k), f.instruction_output(k)
        if op == ca.OP_OUTPUT:
            v = work[i[0]]
            if isinstance(v, tuple):
                return None
            out[o[1]] = v
            continue
        if op == ca.OP_INPUT:
            work[o[0]] = ("q", i[1]) if i[0] == 0 else model.theta[i[1]]
            continue
        if op == ca.OP_CONST:
            work[o[0]] = ca.SX(float(f.instruction_constant(k)))
            continue
        args = [work[a] for a in i]
        angle = [a for a in args if isinstance(a, tuple)]
        if angle:
            if op == ca.OP_COS and len(args) == 1:
                work[o[0]] = c[angle[0][1]]
            elif op == ca.OP_SIN and len(args) == 1:
                work[o[0]] = s[angle[0][1]]
            elif op == ca.OP_ASSIGN:
                work[o[0]] = angle[0]
            else:
                return None
        elif op == ca.OP_ASSIGN:
            work[o[0]] = args[0]
        elif len(args) == 1:
            work[o[0]] = ca.SX.unary(op, args[0])
        elif len(args) == 2:
            work[o[0]] = ca.SX.binary(op, args[0], args[1])
        else:
            return None
    return ca.reshape(ca.vertcat(*out), n, n), c, s


def multiaffine_inertia(model, joint_ranges=None):
    """(z symbols, lo, hi, M(z), names) with M multi-affine in z over the box [lo, hi], derived
    from ``model.M_expr`` (see the module docstring), or None for models without such a form.

    The c_j = cos q_j, s_j = sin q_j range over the enclosures of cos, sin over the joint
    ranges (a full turn per joint by default: [-1, 1]).
    """
    form = trig_form(model)
    if form is None:
        return None
    M, c, s = form
    ranges = _joint_ranges(joint_ranges, model.n)
    syms, lo, hi, names = [], [], [], []
    for j in range(model.n):
        for sym, enc, label in ((c[j], HELPERS["_cos"], "cos"), (s[j], HELPERS["_sin"], "sin")):
            if ca.depends_on(M, sym):
                l, h = enc(ranges[j, :1], ranges[j, 1:])
                syms.append(sym); lo.append(float(l[0])); hi.append(float(h[0]))
                names.append(f"{label} q{j + 1}")
    for j in range(model.n_theta):
        if ca.depends_on(M, model.theta[j]):
            syms.append(model.theta[j]); lo.append(model.theta_box[j, 0])
            hi.append(model.theta_box[j, 1]); names.append(model.theta_names[j])
    z = ca.vertcat(*syms) if syms else ca.SX(0, 1)
    # every variable of M must be in z (the q through c, s; the parameters themselves)
    rest = ca.substitute(M, z, ca.DM.zeros(z.numel())) if syms else M
    if ca.depends_on(rest, ca.vertcat(model.q, model.theta, c, s)):
        return None
    if not _is_multiaffine(z, M):
        return None
    return z, np.array(lo, float), np.array(hi, float), M, names


def _is_multiaffine(z, M) -> bool:
    for i in range(z.numel()):
        if ca.depends_on(ca.jacobian(ca.vec(M), z[i]), z[i]):
            return False
    return True


def _not_certified(method, reason, **extra) -> dict:
    return {"certified": False, "m_minus": None, "m_plus": None, "status": None,
            "method": method, "reason": reason, **extra}


def assumption1_lmi(model, solve=None, margin=1e-6, joint_ranges=None, seed=0, samples=20000,
                    rtol=1e-3, max_boxes=400_000, tasks=None) -> dict:
    """Certified m- and m+ of Assumption 1 over the joint ranges and the parameter box.

    By vertex LMIs (cvxpy + Clarabel, re-verified in ball arithmetic) when M is multi-affine in
    (cos q_j, sin q_j, theta), by interval branch and bound otherwise (module docstring).

    Parameters
    ----------
    model : Manipulator
    solve : callable, optional
        ``solve(problem) -> status``; defaults to Clarabel through cvxpy (tests inject failures).
    margin : float
        Relative back-off of the SDP's candidate before the proof (the interior-point solution
        sits on the boundary of the feasible set up to the solver's tolerance); the proof itself
        is exact, so the margin only decides how often a candidate passes it.
    joint_ranges : array_like, shape (n, 2), optional
        ``problem.joint_ranges``; a full turn per joint by default.
    seed, samples, rtol, max_boxes
        Of the branch and bound: seeded samples, target relative gap and work budget (boxes,
        for m- and for m+ each).
    tasks : Tasks, optional
        Where the branch and bound runs (:class:`~dob_design.bounds.parts.Tasks`).

    Returns
    -------
    dict
        ``{"m_minus", "m_plus", "certified", "method", "status", "reason"}`` and
        ``"joint_ranges"``; the branch and bound adds ``"m_minus_sampled"``,
        ``"m_plus_sampled"``, ``"gap_minus"``, ``"gap_plus"``, ``"boxes"``, ``"max_boxes"``,
        ``"converged"``, ``"worst_case"``.
    """
    ranges = _joint_ranges(joint_ranges, model.n)
    form = multiaffine_inertia(model, ranges)
    if form is None:
        out = _assumption1_branch_and_bound(model, ranges, seed, samples, rtol, max_boxes,
                                            tasks)
    else:
        out = _assumption1_vertex_lmi(form, solve, margin)
    out["joint_ranges"] = ranges.tolist()
    return out


def _vertex_balls(z, M, vertices):
    """Ball matrices enclosing sym(M(v)) = (M + M')/2 at each vertex v (the interval evaluator
    on degenerate boxes: the exact real value of M at v lies inside)."""
    n = M.shape[0]
    F = IntervalFunction(ca.Function("M_z", [z], [ca.densify(M)]))
    V = np.array(vertices, dtype=float).T.reshape(z.numel(), len(vertices))
    lo, hi = F([V], [V])[0]
    out = []
    with precision():
        for k in range(len(vertices)):
            # column-major nonzeros of the dense n x n output
            E = [[ball(lo[i + n * j, k]).union(ball(hi[i + n * j, k])) for j in range(n)]
                 for i in range(n)]
            out.append(arb_mat([[(E[i][j] + E[j][i]) / 2 for j in range(n)] for i in range(n)]))
    return out


def verify_vertex_lmi(mats, m_minus: float, m_plus: float) -> bool:
    """Proof that ``m_minus I <= S <= m_plus I`` for every symmetric matrix S in every ball
    matrix of ``mats`` (ball LDL' of ``S - m_minus I`` and ``m_plus I - S``)."""
    if not (np.isfinite(m_minus) and np.isfinite(m_plus)):
        return False
    with precision():
        for S in mats:
            I = ball_matrix(np.eye(S.nrows()))
            if not (is_positive_definite(S - I * ball(m_minus))
                    and is_positive_definite(I * ball(m_plus) - S)):
                return False
    return True


def _assumption1_vertex_lmi(form, solve, margin) -> dict:
    import cvxpy as cp

    z, lo, hi, M, names = form
    f = ca.Function("M_z", [z], [M])
    axes = [np.unique([a, b]) for a, b in zip(lo, hi)]
    vertices = [np.array(v) for v in itertools.product(*axes)]
    mats = [np.array(f(v)) for v in vertices]
    n = mats[0].shape[0]
    m_lo, m_hi = cp.Variable(), cp.Variable()
    cons = []
    for A in mats:
        A = (A + A.T) / 2
        cons += [A - m_lo * np.eye(n) >> 0, m_hi * np.eye(n) - A >> 0]
    prob = cp.Problem(cp.Maximize(m_lo - m_hi), cons)
    run = solve or (lambda pr: (pr.solve(solver=cp.CLARABEL), pr.status)[1])
    try:
        status = run(prob)
    except cp.error.SolverError as exc:
        status = f"solver error: {exc}"
    out = {"method": f"vertex LMI over {len(mats)} vertices of ({', '.join(names)}) "
                     "(M multi-affine), SDP by Clarabel, verified by an LDL' proof in ball "
                     "arithmetic on interval enclosures of the vertex matrices",
           "status": status, "m_minus": None, "m_plus": None, "certified": False, "reason": None}
    if status != cp.OPTIMAL or m_lo.value is None or m_hi.value is None:
        out["reason"] = f"SDP status {status!r}: not certified"
        return out
    # the SDP's optimum lies on the boundary: back off, then prove the candidate exactly
    cand_lo = float(m_lo.value) - margin * max(1.0, abs(float(m_lo.value)))
    cand_hi = float(m_hi.value) + margin * max(1.0, abs(float(m_hi.value)))
    ok = verify_vertex_lmi(_vertex_balls(z, M, vertices), cand_lo, cand_hi)
    if not ok or cand_lo <= 0:
        out["reason"] = ("the SDP candidate failed the ball-arithmetic proof" if not ok
                         else "M is not uniformly positive definite on the box")
        return out
    out.update(m_minus=cand_lo, m_plus=cand_hi, certified=True)
    return out


def _assumption1_branch_and_bound(model, ranges, seed, samples, rtol, max_boxes,
                                  tasks=None) -> dict:
    from .constants import affine_in_theta, matrix_min_eig_bound, ratio_matrix

    vertex = affine_in_theta(model, model.M_expr)
    where = (" over q, at the vertices of the parameter box (M affine in theta: lambda_min(M) "
             "concave, lambda_max(M) convex in theta)" if vertex else " over (q, theta)")
    method = "interval branch and bound" + where
    rng = np.random.default_rng(seed)
    try:
        low, high = (matrix_min_eig_bound(name, ratio_matrix(model, spec), rng, samples, rtol,
                                          max_boxes, vertex_theta=vertex, method=where,
                                          spec=spec, tasks=tasks)
                     for name, spec in (("m_minus", ("M", 1.0, ranges)),
                                        ("m_plus", ("M", -1.0, ranges))))
    except ValueError as exc:  # an operation without an interval extension
        return _not_certified(method, f"M cannot be enclosed: {exc}")
    method = (f"m- = min lambda_min(M), m+ = max lambda_max(M) by {low.method} "
              "(m+ as -min lambda_min(-M))")
    m_minus, m_plus = low.certified, None if high.certified is None else -high.certified
    out = {"method": method,
           "status": "converged" if low.details["converged"] and high.details["converged"]
           else "work budget spent",
           "m_minus": None, "m_plus": None, "certified": False, "reason": None,
           "m_minus_sampled": float(low.sampled), "m_plus_sampled": float(-high.sampled),
           "m_minus_certified": m_minus, "m_plus_certified": m_plus,
           "gap_minus": low.gap, "gap_plus": high.gap,
           "boxes": [low.details["boxes"], high.details["boxes"]], "max_boxes": int(max_boxes),
           "converged": [low.details["converged"], high.details["converged"]],
           "worst_case": {"m_minus": low.worst_case, "m_plus": high.worst_case}}
    finite = (m_minus is not None and m_plus is not None and np.isfinite(m_minus)
              and np.isfinite(m_plus))
    if not finite:
        out["reason"] = (f"no finite enclosure of the eigenvalues of M within the work budget "
                         f"of {max_boxes} boxes")
    elif not (m_minus <= low.sampled and m_plus >= -high.sampled):
        out["reason"] = "the certified values do not enclose the sampled ones"
    elif not m_minus > 0:
        out["reason"] = (f"m- is not proved > 0 within the work budget of {max_boxes} boxes "
                         f"(certified lower bound {m_minus:.4g}, smallest eigenvalue attained "
                         f"{low.sampled:.4g})" if low.sampled > 0 else
                         f"M is not positive definite: lambda_min(M) = {low.sampled:.4g} at "
                         f"q = {low.worst_case.get('q')}, theta = {low.worst_case.get('theta')}")
    else:
        out.update(m_minus=float(m_minus), m_plus=float(m_plus), certified=True)
    return out
