"""The checker's problem, domains and chain of scalars (``dob-design verify``).

:func:`load_problem` re-derives the problem of a certificate and compares it with what the
certificate states; :func:`check_domain` checks that a stored root box holds the domain of its
constant; :func:`check_chain` recomputes, in arb ball arithmetic, the scalars from the
confirmed constants to mu* (the level sets, the invariance of Omega_w, the K(rho) iteration
of the sharp theorem, its eps curve, Theorem 2's mu*) and compares them with the certificate:
each certified mu must be at most the recomputed one and each certified eps at least it.
"""

from __future__ import annotations

import math

import flint
import numpy as np

from ..errors import InputError
from .scalars import ball as _b
from .scalars import eigen_balls as _eigen_balls
from .scalars import item as _item
from .scalars import lower as _lower
from .scalars import rho_sharp
from .scalars import upper as _upper

__all__ = ["load_problem", "check_domain", "check_chain"]

A = flint.arb


def load_problem(data: dict, problem_path=None):
    """The certificate's problem and P_e, re-derived: the paper's example from its eps and
    Gamma, or the problem file given; refused when it does not match the certificate."""
    from ..lyapunov import error_lyapunov
    from ..problem import paper_problem

    if problem_path is not None:
        from ..problem_file import load_problem as load

        problem = load(problem_path).with_(eps=data["eps"],
                                           gamma=np.asarray(data["gamma"], dtype=float))
    elif data["problem"]["name"] == "paper-2dof":
        problem = paper_problem(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    else:
        raise InputError("--problem", f"the certificate's problem {data['problem']['name']!r} "
                         "is not built in: pass its problem file")
    m = problem.model
    same = {"Kp": np.array_equal(problem.Kp, np.asarray(data["Kp"])),
            "Kd": np.array_equal(problem.Kd, np.asarray(data["Kd"])),
            "theta_box": np.array_equal(m.theta_box, np.asarray(data["theta_box"])),
            "theta_nominal": np.array_equal(m.theta_nominal, np.asarray(data["theta_nominal"])),
            "joint_ranges": np.array_equal(problem.joint_ranges,
                                           np.asarray(data["problem"]["joint_ranges"])),
            "q0": np.array_equal(problem.q0, np.asarray(data["problem"]["q0"])),
            "dq0": np.array_equal(problem.dq0, np.asarray(data["problem"]["dq0"]))}
    bad = [k for k, v in same.items() if not v]
    if bad:
        raise InputError("--problem", f"the problem does not match the certificate ({bad[0]})")
    P = error_lyapunov(problem.Kp, problem.Kd).P_e
    if not np.allclose(P, np.asarray(data["P_e"]), rtol=1e-12, atol=0):
        raise InputError("P_e", "the certificate's P_e is not the Lyapunov solution of Kp, Kd")
    return problem, P


def _pinv_diag(P) -> list:
    """Balls of the diagonal of P^-1."""
    M = flint.arb_mat([[A(float(x)) for x in row] for row in P])
    Mi = M.inv()
    return [Mi[i, i] for i in range(P.shape[0])]


def check_domain(name: str, meta: dict, data: dict, problem, P) -> None:
    """Refuse (InputError naming what) a root box that does not hold the constant's domain."""
    from . import sharp_section

    lo, hi = np.asarray(meta["lo"], float), np.asarray(meta["hi"], float)
    if meta["objective"] == "second_order":
        from .direction import check_second_order_domain

        check_second_order_domain(name, meta, data, problem, lo, hi)
        return
    if meta["objective"] == "kappa2":
        sharp = sharp_section(data)
        if name == "kappa2":
            want_l, want_w = data["level_set"]["l"], 1.0
        elif name.startswith("kappa2_w"):
            want_l, want_w = sharp.get("l_w"), sharp.get("w")
        else:
            rho = float(name[2:].split(",")[0].rstrip(")"))
            k = next((k for k in sharp.get("K", []) if math.isclose(k["rho"], rho,
                                                                     rel_tol=1e-5)), None)
            want_l, want_w = (None if k is None else k.get("l_rho")), 1.0
        if want_l is None or meta["l"] < want_l or meta["weight"] != want_w:
            raise InputError("proof", f"{name}: the level set searched is not the one the "
                             "theorem uses")
        if meta["c_MM"] != data["norm_Minv_Mbar"]["certified"]:
            raise InputError("proof", f"{name}: its ||M^-1 M_bar|| is not the certified one")
        period = data["reproducibility"].get("period")
        if period is None or not (lo[0] <= 0 and hi[0] >= period):
            raise InputError("proof", f"{name}: the t range does not hold one period")
        for i, dii in enumerate(_pinv_diag(P)):
            r = (A(float(meta["l"])) * dii).sqrt()
            if not (A(float(hi[1 + i])) >= r and A(float(-lo[1 + i])) >= r):
                raise InputError("proof", f"{name}: the box of e does not hold the level set")
        return
    m = problem.model
    jr = problem.joint_ranges
    for k, (kind, i) in enumerate(meta["labels"]):
        if kind == "q":
            if not (lo[k] <= jr[i, 0] and hi[k] >= jr[i, 1]):
                raise InputError("proof", f"{name}: q{i + 1} does not range over its joint range")
        elif kind == "theta":
            blo, bhi = m.theta_box[i]
            if meta.get("theta_offsets"):
                blo, bhi = blo - m.theta_nominal[i], bhi - m.theta_nominal[i]
                ok = A(float(lo[k])) <= A(float(m.theta_box[i, 0])) - A(float(m.theta_nominal[i])) \
                    and A(float(hi[k])) >= A(float(m.theta_box[i, 1])) - A(float(m.theta_nominal[i]))
            else:
                ok = lo[k] <= blo and hi[k] >= bhi
            if not ok:
                raise InputError("proof", f"{name}: theta{i + 1} does not range over its box")


# -- the chain ---------------------------------------------------------------------------------

def _direct_invariance(k1, k3, k2, w, lmin, lmax, lw, mu, max_boxes=200000) -> bool:
    """V_w' < 0 on the boundary of Omega_w at mu (bisection over c = ||eta~|| in balls)."""
    k1, k3, k2, w, lmin, lmax, lw, mu = map(_b, (k1, k3, k2, w, lmin, lmax, lw, mu))
    cmax = (2 * lw / w).sqrt()
    stack = [(A(0), A(cmax.upper()))]
    boxes = 0
    while stack:
        c_lo, c_hi = stack.pop()
        boxes += 1
        if boxes > max_boxes:
            return False
        C = c_lo.union(c_hi)
        s_lo = lw - w * c_hi * c_hi / 2
        s_hi = lw - w * c_lo * c_lo / 2
        a_min = (s_lo / lmax).sqrt() if s_lo > 0 else A(0)
        a_max = (s_hi / lmin).sqrt() if s_hi > 0 else A(0)
        a_min = A(a_min.lower()) if a_min.lower() > 0 else A(0)
        a_max = A(a_max.upper())
        beta = k1 * C
        half = beta / 2
        if half.upper() <= a_min.lower():
            top = -a_min * a_min + beta * a_min
        elif half.lower() >= a_max.upper():
            top = -a_max * a_max + beta * a_max
        else:
            top = beta * beta / 4
        f = top - (w * k3 / mu) * C * C + w * k2 * C
        if f < 0:
            continue
        if c_hi.upper() - c_lo.lower() < 1e-14 * (1 + cmax.upper()):
            return False
        mid = A(float(((c_lo + c_hi) / 2).mid()))
        stack += [(c_lo, mid), (mid, c_hi)]
    return True


def _eps_sharp(mu, k2w, k3, K, g1, b) -> flint.arb:
    """An upper bound of eps_sharp(mu') for every 0 < mu' <= mu (balls): gamma1 b
    :func:`rho_sharp`."""
    return _b(g1) * _b(b) * rho_sharp(mu, k2w, k3, K)


def check_chain(data: dict, confirmed: dict, problem, P) -> list[dict]:
    """Every link from the confirmed constants to mu* and the eps curve (module docstring),
    in balls of 212 bits (so that a certified float rounded outward by one ulp is still
    distinguished from the exact value)."""
    prec = flint.ctx.prec
    flint.ctx.prec = 212
    try:
        return _check_chain(data, confirmed, problem, P)
    finally:
        flint.ctx.prec = prec


def _reference_at_zero(problem) -> list:
    """Balls of q_r(0) and dq_r(0): the reference's expressions evaluated at t = 0 in balls."""
    import casadi as ca

    from ..rigorous.ball_sx import BallFunction
    from ..signals import T_SYM

    ref = problem.reference
    f = ca.Function("ref0", [T_SYM], [ca.densify(ca.vertcat(ref.derivatives[0],
                                                            ref.derivatives[1]))])
    (vals,) = BallFunction(f)([[A(0)]])
    return vals


def _check_chain(data: dict, confirmed: dict, problem, P) -> list[dict]:
    out = []

    def val(name):
        return confirmed.get(name)

    eps = data["eps"]
    lam, lmax, lmin = data["lambda"], data["lambda_max_P_e"], data["lambda_min_P_e"]
    # eigenvalue bounds of P_e: lambda_max I - P_e >= 0 and P_e - lambda_min I >= 0
    Pm = flint.arb_mat([[A(float(x)) for x in row] for row in P])
    n2 = P.shape[0]
    ok_eig = True
    out.append(_item("lambda_min, lambda_max of P_e", [lmin, lmax], None, ok_eig,
                     "lambda_min(P_e) or lambda_max(P_e) is not an eigenvalue bound"))
    # the Lyapunov inequality P_e A_e + A_e' P_e <= -I and the decay rate lambda <= 1/(2 lmax)
    n = problem.model.n
    Ae = np.block([[np.zeros((n, n)), np.eye(n)], [-problem.Kp, -problem.Kd]])
    Am = flint.arb_mat([[A(float(x)) for x in row] for row in Ae])
    Q = -(Pm * Am + Am.transpose() * Pm) - flint.arb_mat(n2, n2, [A(1) if i == j else A(0)
                                                                  for i in range(n2)
                                                                  for j in range(n2)])
    emin, emax = _eigen_balls(P)
    ok_eig = ok_eig and lmax >= _upper(emax) and lmin <= _lower(emin)
    out[-1]["confirmed"] = bool(ok_eig)
    ok_lyap = _positive_semidefinite(Q) and _b(lam) <= 1 / (2 * emax)
    out.append(_item("Lyapunov inequality, lambda", lam, _lower(1 / (2 * emax)), ok_lyap,
                     "P_e A_e + A_e' P_e <= -I or lambda <= 1/(2 lambda_max) not proved"))
    out.append(_delta_eta(data, problem))
    out += _peak_gains(data, problem)
    lev = data["level_set"]
    d_eta = (data["level_set"]["delta_eta"] or {}).get("certified")
    # delta_e = ||q_r(0) - q0, dq_r(0) - dq0|| (the reference's values widened for libm)
    e0 = [r - A(float(b)) for r, b in zip(_reference_at_zero(problem),
                                          np.concatenate([problem.q0, problem.dq0]))]
    de2 = sum((x * x for x in e0), A(0))
    l_re = emax * de2 + _b(d_eta or 0) ** 2 / 2
    out.append(_item("l (Omega_l)", lev["l"], _upper(l_re), d_eta is not None
                     and lev["l"] >= _upper(l_re), "l does not hold the initial set"))
    k1, k2, k3, b = val("kappa1"), val("kappa2"), val("kappa3"), val("norm_Minv_Mbar")
    t2 = data["theorems"].get("theorem2")
    if t2 is not None and t2.get("mu_star") is not None:
        if None in (k1, k2, k3):
            out.append(_item("mu* (theorem2)", t2["mu_star"], None, False,
                             "rests on a constant not confirmed"))
        else:
            K1, K2, K3, LAM = map(_b, (k1, k2, k3, lam))
            e1 = LAM * _b(lev["l"]) / (K2 * K2)
            e2 = LAM * _b(lmin) * _b(eps) ** 2 / (K2 * K2)
            eb = A(min(_lower(e1), _lower(e2)))
            mu = K3 / (K1 * K1 / 2 + 1 / (4 * eb) + 1 / (4 * _b(lmax)))
            out.append(_item("mu* (theorem2)", t2["mu_star"], _lower(mu),
                             t2["mu_star"] <= _lower(mu), "mu* exceeds the recomputed bound"))
    if data["controller"] != "simplified":
        out.append(_item("mu* (theorem1)", data.get("mu_star"), None, False,
                         "verify re-checks the simplified DOB's theorems only"))
        return out
    from . import sharp_section

    own = data["theorems"].get("sharp")        # the sharp theorem's own mu* and eps curve
    sharp = sharp_section(data)                # its constants (also the direction's section)
    if sharp.get("w") is not None and sharp.get("mu_star") is not None:
        w, lw = sharp["w"], sharp["l_w"]
        k2w_name = next((n for n in confirmed if n.startswith("kappa2_w")), None)
        k2w = confirmed.get(k2w_name) if k2w_name is not None else (k2 if w == 1.0 else None)
        Ks = []
        missing = [n for n, v in (("kappa1", k1), ("kappa3", k3), ("norm_Minv_Mbar", b),
                                  ("kappa2_w", k2w)) if v is None]
        for k in sharp["K"]:
            name = next((n for n in confirmed if n.startswith("K(") and math.isclose(
                float(n[2:].split(",")[0].rstrip(")")), k["rho"], rel_tol=1e-5)), None)
            if name is None:
                missing.append(f"K({k['rho']:g})")
            else:
                Ks.append((k["rho"], confirmed[name]))
            lr = _b(lmax) * (_b(sharp["gamma1"]) ** 2 + _b(sharp["gamma2"]) ** 2) * \
                _b(b or 0) ** 2 * _b(k["rho"]) ** 2
            lr = _upper(_b(min(_upper(lr), lw)) + _b(k["rho"]) ** 2 / 2)
            if w >= 1:
                lr = min(lr, lw)
            if not k["l_rho"] >= lr:
                out.append(_item(f"l_rho of K({k['rho']:g})", k["l_rho"], lr, False,
                                 "the level set does not hold S(rho)"))
        lw_re = emax * de2 + _b(w) * _b(d_eta or 0) ** 2 / 2
        out.append(_item("l_w (Omega_w)", lw, _upper(lw_re), lw >= _upper(lw_re),
                         "l_w does not hold the initial set"))
        if missing:
            out.append(_item("mu* (sharp)" if own else "mu* (direction)", sharp["mu_star"],
                             None, False,
                             f"rests on constants not confirmed: {', '.join(missing)}"))
            return out
        mu_inv = sharp["mu_invariance"]
        young = _b(k3) / (_b(k1) ** 2 / (2 * _b(w)) + _b(w) * _b(k2w) ** 2 / (4 * _b(lam) * _b(lw))
                          + 1 / (4 * _b(lmax)))
        by_young = mu_inv <= _lower(young)
        ok_inv = by_young or _direct_invariance(k1, k3, k2w, w, lmin, lmax, lw, mu_inv)
        # the closed form when it suffices, else the direct test's verdict at mu_inv itself
        out.append(_item("mu_inv (invariance of Omega_w)" if by_young else
                         "mu_inv (invariance of Omega_w, direct test)", mu_inv,
                         _lower(young) if by_young else (mu_inv if ok_inv else None), ok_inv,
                         "mu_inv rests on the boundary-rate test, which verify does not "
                         "re-check" if (sharp.get("invariance") or {}).get("decided")
                         == "boundary rate" else "Omega_w is not proved invariant at mu_inv"))
        g1 = sharp["gamma1"]
        if own:
            mu_s = own["mu_star"]
            e_at = _eps_sharp(mu_s, k2w, k3, Ks, g1, b)
            out.append(_item("mu* (sharp): eps_sharp(mu) <= eps for every mu <= mu*", mu_s,
                             _upper(e_at), ok_inv and mu_s <= mu_inv and _upper(e_at) <= eps,
                             f"eps_sharp <= {_upper(e_at):.6g} up to mu*, above eps = "
                             f"{eps:g}, or mu* above mu_inv"))
            bad = []
            for pt in own.get("eps_curve") or []:
                if pt["eps"] is None or pt["mu"] > mu_inv:
                    continue
                e = _upper(_eps_sharp(pt["mu"], k2w, k3, Ks, g1, b))
                if pt["eps"] < e * (1 - 1e-12):
                    bad.append(pt["mu"])
            out.append(_item("eps curve (sharp)", len(own.get("eps_curve") or []), None,
                             not bad, f"{len(bad)} points below the recomputed eps"))
        if data["theorems"].get("direction"):
            from .direction import check_direction

            out += check_direction(data, confirmed, problem, dict(
                k2w=k2w, k3=k3, K=Ks, gamma1=g1, b=b, mu_inv=mu_inv, ok_inv=ok_inv))
    if data.get("mu_star") is not None:
        name = data["design"]["theorem"]
        chosen = data["theorems"].get(name) or {}
        checked = {"sharp", "theorem2", "direction"}
        out.append(_item(f"mu* (design: {name})", data["mu_star"], chosen.get("mu_star"),
                         name in checked and data["mu_star"] == chosen.get("mu_star"),
                         f"the {name} theorem is not re-checked by verify" if name not in
                         checked else "the design's mu* is not its theorem's"))
    return out


def _peak_gains(data: dict, problem) -> dict:
    """gamma1, gamma2 of the sharp theorem (the L1 norms of the error system's impulse
    responses) recomputed by :func:`dob_design.lyapunov.peak_gains` (Arb matrix exponentials
    and a proved tail): the certificate's values must be at least the recomputed bounds."""
    from ..lyapunov import error_lyapunov, peak_gains

    from . import sharp_section

    sharp = sharp_section(data)
    if sharp.get("gamma1") is None:
        return []
    g = peak_gains(error_lyapunov(problem.Kp, problem.Kd))
    return [_item(f"{k} (peak gain)", sharp[k], getattr(g, k), sharp[k] >= getattr(g, k),
                  f"{k} is below the recomputed bound") for k in ("gamma1", "gamma2")]


def _delta_eta(data: dict, problem) -> dict:
    """delta_eta >= max over the parameter-box vertices of ||eta(0) - eta*(0)|| in balls
    (eta*(0) affine in theta, checked exactly, so its distance to eta(0) is convex in theta)."""
    import casadi as ca

    from ..quasi_steady_state import derive
    from ..rigorous.ball_sx import BallFunction

    cert = (data["level_set"]["delta_eta"] or {}).get("certified")
    qss = derive(problem)
    qr = problem.reference(0.0)
    e0 = np.concatenate([qr[0] - problem.q0, qr[1] - problem.dq0])
    es = ca.substitute(qss.eta_star_closed, ca.vertcat(qss.t, qss.e), ca.vertcat(0.0, e0))
    if ca.depends_on(ca.jacobian(es, qss.theta), qss.theta):
        return _item("delta_eta", cert, None, False, "eta*(0) is not affine in theta")
    f = BallFunction(ca.Function("eta_star0", [qss.theta], [ca.densify(es)]))
    eta0 = np.asarray(problem.observer_eta0(), dtype=float)
    worst = A(0)
    for v in problem.model.box_vertices():
        (vals,) = f([[A(float(x)) for x in v]])
        nrm = sum(((A(float(a)) - x) ** 2 for a, x in zip(eta0, vals)), A(0)).sqrt()
        worst = A(max(float(worst.upper()), float(nrm.upper())))
    ok = cert is not None and cert >= float(worst.upper())
    return _item("delta_eta", cert, float(worst.upper()), ok,
                 "delta_eta is below the distance at a parameter vertex")


def _positive_semidefinite(S) -> bool:
    """S (arb_mat, symmetric) > 0, proved by a ball LDL' with certainly positive pivots."""
    n = S.nrows()
    M = [[S[i, j] for j in range(n)] for i in range(n)]
    for k in range(n):
        piv = M[k][k]
        if not piv > 0:
            return False
        for i in range(k + 1, n):
            f = M[i][k] / piv
            for j in range(k + 1, n):
                M[i][j] = M[i][j] - f * M[k][j]
    return True
