"""LMI certificates with cvxpy and Clarabel, verified afterwards with numpy eigenvalues.

Assumption 1 of the paper asks for constants 0 < m- <= m+ with m- I <= M(q, theta) <= m+ I. When
M is multi-affine in a vector z of box variables (for the paper's arm z = (cos q2, a1, a2, a3):
affine in each separately), M over the box is a convex combination of its vertex values, so the
two LMIs hold on the whole box iff they hold at the vertices. The SDP's answer is only a
candidate: it is accepted when the solver reports an optimal status and numpy's eigenvalues of
every vertex matrix confirm it with a margin; anything else is "not certified".
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

__all__ = ["assumption1_lmi", "multiaffine_inertia"]


def multiaffine_inertia(model):
    """(z symbols, lo, hi, M(z)) with M multi-affine in z, or None for models without one.

    For the paper's arm, M depends on q only through c2 = cos q2 in [-1, 1].
    """
    if model.name != "paper-2dof":
        return None
    c = ca.SX.sym("c2")
    a1, a2, a3 = model.theta[0], model.theta[1], model.theta[2]
    M = ca.vertcat(ca.horzcat(a1 + 2 * a2 * c, a3 + a2 * c), ca.horzcat(a3 + a2 * c, a3))
    z = ca.vertcat(c, a1, a2, a3)
    lo = np.concatenate([[-1.0], model.theta_box[:3, 0]])
    hi = np.concatenate([[1.0], model.theta_box[:3, 1]])
    return z, lo, hi, M


def _is_multiaffine(z, M) -> bool:
    for i in range(z.numel()):
        if ca.depends_on(ca.jacobian(ca.vec(M), z[i]), z[i]):
            return False
    return True


def assumption1_lmi(model, solve=None, margin=1e-6) -> dict:
    """Certified m- and m+ of Assumption 1 by vertex LMIs (cvxpy + Clarabel), numpy-verified.

    Parameters
    ----------
    model : Manipulator
    solve : callable, optional
        ``solve(problem) -> status``; defaults to Clarabel through cvxpy (tests inject failures).
    margin : float
        Relative back-off of the SDP's candidate before the eigenvalue check (the interior-point
        solution sits on the boundary of the feasible set up to the solver's tolerance).

    Returns
    -------
    dict
        ``{"m_minus", "m_plus", "certified", "method", "status", "reason"}``.
    """
    import cvxpy as cp

    form = multiaffine_inertia(model)
    if form is None:
        return {"certified": False, "m_minus": None, "m_plus": None, "status": None,
                "method": "vertex LMI", "reason": "no multi-affine form of M for this model"}
    z, lo, hi, M = form
    if not _is_multiaffine(z, M):
        return {"certified": False, "m_minus": None, "m_plus": None, "status": None,
                "method": "vertex LMI", "reason": "M is not multi-affine in the box variables"}
    f = ca.Function("M_z", [z], [M])
    vertices = [np.array(v) for v in itertools.product(*zip(lo, hi))]
    mats = [np.array(f(v)) for v in vertices]
    n = mats[0].shape[0]
    m_lo, m_hi = cp.Variable(), cp.Variable()
    cons = []
    for A in mats:
        cons += [A - m_lo * np.eye(n) >> 0, m_hi * np.eye(n) - A >> 0]
    prob = cp.Problem(cp.Maximize(m_lo - m_hi), cons)
    run = solve or (lambda pr: (pr.solve(solver=cp.CLARABEL), pr.status)[1])
    try:
        status = run(prob)
    except cp.error.SolverError as exc:
        status = f"solver error: {exc}"
    out = {"method": f"vertex LMI over {len(mats)} vertices of (cos q2, a1, a2, a3) "
                     "(M multi-affine), SDP by Clarabel, verified by numpy eigenvalues",
           "status": status, "m_minus": None, "m_plus": None, "certified": False, "reason": None}
    if status != cp.OPTIMAL or m_lo.value is None:
        out["reason"] = f"SDP status {status!r}: not certified"
        return out
    # Verify the candidate independently of the solver, with a margin against rounding.
    cand_lo = float(m_lo.value) - margin * max(1.0, abs(float(m_lo.value)))
    cand_hi = float(m_hi.value) + margin * max(1.0, abs(float(m_hi.value)))
    ok = all(np.linalg.eigvalsh(A - cand_lo * np.eye(n))[0] >= 0 and
             np.linalg.eigvalsh(cand_hi * np.eye(n) - A)[0] >= 0 for A in mats)
    if not ok or cand_lo <= 0:
        out["reason"] = ("the SDP candidate failed the eigenvalue check" if not ok
                         else "M is not uniformly positive definite on the box")
        return out
    out.update(m_minus=cand_lo, m_plus=cand_hi, certified=True)
    return out
