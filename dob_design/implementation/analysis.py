"""The certificate's ``implementation`` section: window, torque peak, sampled-data runs.

:func:`implementation_section` reads a certificate (its JSON) and the problem it was made from
and returns what the robot needs to know: the stated rate, errors and limits (or what the
design assumes without them), the design window [mu_min, mu*] of the discretised observer and
the recommended mu (:mod:`.window`), the certified torque peak over the design's invariant
level set against the limits (:mod:`.torque`), and sampled-data runs at the recommended mu
with noise and saturation (:mod:`.sampled`, simulated, never certified).
"""

from __future__ import annotations

import math
import time

import numpy as np

from ..falsify import level_set_point
from .sampled import sampled_runs
from .torque import noise_feedthrough, torque_peak
from .window import design_window

__all__ = ["implementation_section", "design_level_set", "sampled_cases"]


def design_level_set(data: dict) -> tuple[float, float, str, str] | None:
    """(w, l_w, name, metric) of the invariant level set of the certificate's design: the sharp
    theorem's Omega_w, the inertia-metric theorem's Omega_E (||eta~|| in the M_bar(q) metric),
    or Omega_l (w = 1) for Theorem 2; None for other designs."""
    theorem = data["design"]["theorem"]
    t = data["theorems"].get(theorem) or {}
    if theorem in ("sharp", "energy") and t.get("w") is not None and t.get("l_w") is not None:
        if theorem == "sharp":
            return float(t["w"]), float(t["l_w"]), f"Omega_w (w = {t['w']:g})", "euclidean"
        return float(t["w"]), float(t["l_w"]), f"Omega_E (w = {t['w']:g})", "inertia"
    if theorem == "theorem2":
        return 1.0, float(data["level_set"]["l"]), "Omega_l", "euclidean"
    return None


def eta_star_at(problem, t: float, e: np.ndarray, theta: np.ndarray) -> np.ndarray:
    """eta* = (M_bar^-1 M - I) v + M_bar^-1 (N - tau_d) (24)/(26) at time t, error e, plant
    theta."""
    m, n = problem.model, problem.model.n
    qr, dqr, ddqr = problem.reference(t)[:3]
    q, dq = qr - e[:n], dqr - e[n:]
    v = ddqr + problem.Kp @ e[:n] + problem.Kd @ e[n:]
    M = np.array(m.M(q, theta))
    Mb = np.array(m.M(q, m.theta_nominal))
    N = np.array(m.N(q, dq, theta)).ravel()
    tau_d = np.asarray(problem.disturbance(t)[0], dtype=float).ravel()
    return np.linalg.solve(Mb, M @ v + N - tau_d) - v


def sampled_cases(problem, data: dict, runs: int, seed: int = 0) -> list[dict]:
    """The validation's plants and starts, ``runs`` of them: the actual and nominal plants
    from the problem's start, the two extreme box vertices, then seeded starts on the boundary
    of the design's level set (each at a seeded box vertex, the observer at eta* + eta~)."""
    m = problem.model
    vertices = m.box_vertices()
    cases = [{"label": "actual", "theta": m.theta_actual, "q0": problem.q0, "dq0": problem.dq0},
             {"label": "nominal", "theta": m.theta_nominal, "q0": problem.q0,
              "dq0": problem.dq0},
             {"label": "vertex 0", "theta": vertices[0], "q0": problem.q0, "dq0": problem.dq0},
             {"label": f"vertex {len(vertices) - 1}", "theta": vertices[-1], "q0": problem.q0,
              "dq0": problem.dq0}]
    ls = design_level_set(data)
    if ls is not None:
        w, l_w, _, metric = ls
        n = m.n
        P, l = np.asarray(data["P_e"], dtype=float), float(data["level_set"]["l"])
        rng = np.random.default_rng([seed, 5])
        qr = problem.reference(0.0)
        for k in range(max(0, runs - len(cases))):
            e, eta_t = level_set_point(rng.normal(size=3 * n), P, l,
                                       weighted=[(w, l_w)] if w != 1.0 and metric ==
                                       "euclidean" else ())
            for _ in range(20 if metric == "inertia" else 0):   # into Omega_E as well
                Mb = np.array(m.M(qr[0] - e[:n], m.theta_nominal))
                v_e = (e @ P @ e + 0.5 * w * eta_t @ Mb @ eta_t) / l_w
                if v_e <= 1:
                    break
                e, eta_t = (x / math.sqrt(v_e) * (1 - 1e-9) for x in (e, eta_t))
            theta = vertices[rng.integers(len(vertices))]
            cases.append({"label": f"boundary start {k}", "theta": theta,
                          "q0": qr[0] - e[:n], "dq0": qr[1] - e[n:],
                          "eta0": eta_star_at(problem, 0.0, e, theta) + eta_t})
    return cases[:runs]


def implementation_section(problem, data: dict, seed: int = 0, torque_boxes: int = 100_000,
                           torque_samples: int = 100_000, torque_rtol: float = 0.05,
                           runs: int = 6, t_final: float | None = None, progress=None) -> dict:
    """The ``implementation`` section of a certificate (see the module docstring).

    Parameters
    ----------
    problem : Problem
        The problem the certificate ``data`` was made from (its ``implementation`` is used).
    data : dict
        The certificate (:meth:`~dob_design.certificate.Certificate.to_json`).
    torque_boxes, torque_samples, torque_rtol : int, int, float
        Work budget (boxes per joint), seeded samples and gap target of the torque peak.
    runs : int
        Sampled-data runs (0: none).
    t_final : float, optional
        Length of each run [s] (the validation's by default).
    """
    step = progress or (lambda name: None)
    impl = problem.implementation
    timings = {}
    out = {"stated": impl.to_json(), "assumptions": impl.assumptions()}
    t0 = time.perf_counter()
    window = design_window(data, impl.rate)
    out["window"] = window
    mu = window["recommended_mu"]
    out["recommended_mu"] = mu
    # the torque peak over the design's invariant level set
    ls = design_level_set(data)
    period = data["reproducibility"].get("period")
    if ls is None or data.get("mu_star") is None:
        out["torque_peak"] = {"joints": [], "deployable": None, "reason":
                              "no invariant level set of the design (no mu certified)"}
    else:
        step("torque peak")
        t1 = time.perf_counter()
        w, l_w, name, metric = ls
        out["torque_peak"] = torque_peak(problem, data["P_e"], l_w, w, period,
                                         limits=impl.torque_limits, seed=seed,
                                         samples=torque_samples, rtol=torque_rtol,
                                         max_boxes=torque_boxes, metric=metric)
        out["torque_peak"]["level_set"]["name"] = name
        timings["torque_peak"] = time.perf_counter() - t1
    # measurement errors through (1/mu) Gamma dq: an estimate beside the certified peak
    if data.get("mu_star") is not None and (impl.q_error is not None
                                            or impl.dq_error is not None):
        m = problem.model
        rng = np.random.default_rng([seed, 6])
        qs = rng.uniform(problem.joint_ranges[:, 0], problem.joint_ranges[:, 1],
                         (2000, m.n))
        nb = max(float(np.linalg.norm(np.array(m.M(q, m.theta_nominal)), axis=1).max())
                 for q in qs)
        est = noise_feedthrough(problem, mu if mu is not None else data["mu_star"],
                                impl.q_error, impl.dq_error, nb)
        out["noise_torque"] = {"estimate": est.tolist(), "certified": False,
                               "note": "||row_i M_bar|| (largest of 2000 seeded q) times "
                                       "||Kp q_err + (Kd + Gamma/mu) dq_err|| at the error "
                                       "bounds; first order, not certified"}
    else:
        out["noise_torque"] = None
    # sampled-data runs at the recommended mu (at mu* when the window is empty)
    if mu is None and window["empty"] and data.get("mu_star") is not None:
        mu = data["mu_star"]
        out["sampled_data_note"] = "the window is empty: the runs are at mu*, outside it"
    if impl.rate is None or mu is None or runs <= 0:
        out["sampled_data"] = None
        out["sampled_data_reason"] = ("no control rate stated" if impl.rate is None else
                                      "no recommended mu" if mu is None else "not requested")
    else:
        step("sampled-data runs")
        t1 = time.perf_counter()
        if t_final is None:
            t_final = (data.get("validation") or {}).get("t_final") or 40.0
        bound = window.get("eps_at_recommended")
        if bound is None and mu == data.get("mu_star"):
            bound = data["eps"]
        cases = sampled_cases(problem, data, runs, seed)
        res = sampled_runs(problem, mu, cases, t_final, seed=seed, certified_bound=bound)
        out["sampled_data"] = res
        timings["sampled_data"] = time.perf_counter() - t1
    out["deployable"], out["verdict"] = _verdict(out, problem)
    timings["total"] = time.perf_counter() - t0
    out["timings"] = timings
    out["settings"] = {"seed": seed, "torque_boxes": torque_boxes,
                       "torque_samples": torque_samples, "torque_rtol": torque_rtol,
                       "runs": runs}
    return out


def _verdict(out: dict, problem) -> tuple[bool | None, str]:
    """Deployable: a non-empty window, every certified torque peak within its limit and the
    sampled-data runs within eps; None (not assessed) when the problem states no rate or no
    limits and nothing failed."""
    w, tp, sd = out["window"], out["torque_peak"], out.get("sampled_data")
    why = []
    if w["empty"]:
        why.append(f"the design window is empty ({w['reason']})")
    for r in tp.get("joints", []):
        if r["limit"] is not None and r["within_limit"] is not True:
            peak = "not bounded" if r["certified"] is None else f"{r['certified']:.4g} N m"
            why.append(f"joint {r['joint']}: certified torque peak {peak} exceeds the limit "
                       f"{r['limit']:g} N m")
    if sd is not None and (sd["failed_runs"] or not sd["within_eps"]):
        why.append("a sampled-data run " + ("failed" if sd["failed_runs"] else
                                             f"ends above eps = {problem.eps:g}"))
    assumed = out["assumptions"]
    tail = ("; the design assumes " + ", ".join(assumed)) if assumed else ""
    if why:
        return False, "Not deployable: " + "; ".join(why) + tail + "."
    impl = problem.implementation
    if impl.rate is None or impl.torque_limits is None:
        # without a rate or limits there is nothing to check the design against
        return None, ("Deployability not assessed: no failure found, but the design assumes "
                      + ", ".join(assumed) + ".")
    return True, ("Deployable at mu = " + (f"{out['recommended_mu']:.4g}" if
                                           out["recommended_mu"] is not None else "?")
                  + (" (window non-empty, torque peaks within the limits, sampled-data runs "
                     "within eps)") + tail + ".")


def report_rows(imp: dict | None) -> dict | None:
    """The implementation section as the report shows it: (label, text) rows of the window,
    the torque peak against the limits and the sampled-data runs, the verdict and how to build
    the exported step."""
    from ..report.format import fmt, fmt_vector

    if imp is None:
        return None
    st, w = imp["stated"], imp["window"]
    rows = [("control rate", "continuous time (none stated)" if st["rate"] is None else
             f"{fmt(st['rate'])} Hz, T = {fmt(w['period'])} s")]
    if st.get("q_error") is not None or st.get("dq_error") is not None:
        rows.append(("measurement errors", f"|q - q_meas| <= {fmt_vector(st['q_error'])} rad, "
                     f"|dq - dq_meas| <= {fmt_vector(st['dq_error'])} rad/s"
                     + (f" (encoders of {fmt_vector(st['counts'])} counts per turn, "
                        f"{st['differentiation']} difference)" if st.get("counts") else "")))
    if st.get("torque_limits") is not None:
        rows.append(("torque limits", f"{fmt_vector(st['torque_limits'])} N m"))
    rows.append(("discretisation", w["discretisation"]))
    rows.append(("stability and accuracy rule", w["rule"]))
    if w["rate"] is not None:
        rows.append(("mu_stab, mu_min", f"{fmt(w['mu_stab'])}, {fmt(w['mu_min'])}"))
        rows.append(("design window [mu_min, mu*]", "empty: " + (w["reason"] or "")
                     if w["empty"] else f"[{fmt(w['window'][0])}, {fmt(w['window'][1])}]"))
    if imp["recommended_mu"] is not None:
        rows.append(("recommended mu", fmt(imp["recommended_mu"]) + (
            "" if w.get("eps_at_recommended") is None else
            f"; certified ultimate bound there {fmt(w['eps_at_recommended'])} rad "
            "(continuous time)")))
    tp = imp["torque_peak"]
    level = (tp.get("level_set") or {}).get("name")
    for r in tp.get("joints", []):
        text = (f"certified {fmt(r['certified'])}, sampled {fmt(r['sampled'])} (gap "
                f"{fmt(100 * r['gap'], 3)} %, {r['boxes']:,} boxes)")
        if r["limit"] is not None:
            text += (f"; limit {fmt(r['limit'])}: " + ("within" if r["within_limit"]
                                                       else "EXCEEDED"))
        rows.append((f"torque peak, joint {r['joint']} [N m]", text))
    if tp.get("reason"):
        rows.append(("torque peak", tp["reason"]))
    elif level:
        rows.append(("torque peak over", f"{level}, one period, the parameter box: {tp['expression']}"))
    if imp.get("noise_torque"):
        rows.append(("measurement noise through Gamma/mu [N m]",
                     fmt_vector(imp["noise_torque"]["estimate"]) + " (estimate, not certified)"))
    sd = imp.get("sampled_data")
    if sd is not None:
        rows.append((f"sampled-data runs at mu = {fmt(sd['mu'])} (simulated)",
                     f"{sd['runs']} runs of {fmt(sd['t_final'])} s, noise: {sd['noise']}, "
                     f"saturation: {'none' if sd['saturation'] is None else 'at the limits'}; "
                     f"worst steady error {fmt(sd['max_steady_state_error'])} rad "
                     f"({sd['worst_run']}), worst transient {fmt(sd['max_error'])} rad, largest "
                     f"torque {fmt_vector(sd['max_torque'])} N m"
                     + ("" if sd["certified_bound"] is None else
                        f"; certified bound (continuous time) {fmt(sd['certified_bound'])} rad")))
    for a in imp["assumptions"]:
        rows.append(("assumed", a))
    return {"rows": [{"label": a, "value": b} for a, b in rows], "verdict": imp["verdict"],
            "deployable": imp["deployable"],
            "build": ["dob-design export CERTIFICATE --out ctrl --check",
                      "cc -std=c99 -O2 -o example ctrl/example_main.c ctrl/dob_controller.c "
                      "ctrl/dob_step.c -lm"]}
