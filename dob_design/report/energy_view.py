"""The inertia-metric certificate in the report (``theorems.energy``; docs/method.md, "The
inertia-metric certificate"; dob_design/theorems/energy.py), from the certificate JSON alone:
which metric of the observer error decided the design and why, mu* in each metric, and the
energy theorem's constants, its kappa2_E bound (frame or torque form) and K_E(rho) rows.

Every number is left for the templates' :func:`~dob_design.report.format.fmt`; a value the
certificate does not hold is None with the reason it gives, so the templates print "not
certified" and that reason, never a blank or a number of their own.
"""

from __future__ import annotations

import re

from ..energy_evidence import K_E_key
from .rows import bound_entry

__all__ = ["metric_view", "energy_view"]

#: How the report names each metric of the observer error (design.metric).
METRIC_NAMES = {"euclidean": "Euclidean", "inertia": "inertia"}

NO_REASON = "no certified value and no reason recorded"


def metric_view(cert: dict, rows: dict) -> dict | None:
    """The two metrics of the observer error side by side and the one that decided.

    ``rows`` are the theorem rows of the report by name (their limit text, bandwidth and
    realisability). mu* of each metric is the one the design recorded
    (``mu_star_euclidean``, ``mu_star_inertia`` on the design's theorem), else the theorems'
    own: the largest of the Euclidean ones (every theorem but ``energy``) and the energy
    theorem's. None when the certificate has no inertia-metric theorem.
    """
    theorems = cert["theorems"]
    if "energy" not in theorems:
        return None
    design = cert["design"]
    recorded = theorems.get(design["theorem"]) or {}
    euclid = [n for n, t in theorems.items() if n != "energy" and t["mu_star"] is not None]
    best = max(euclid, key=lambda n: theorems[n]["mu_star"], default=None)
    # with no certified Euclidean mu*, the reason of the first Euclidean theorem says why
    shown = best or next((n for n in theorems if n != "energy"), None)
    out = []
    for metric, name, key in (("euclidean", shown, "mu_star_euclidean"),
                              ("inertia", "energy", "mu_star_inertia")):
        row = rows.get(name) or {}
        own = None if name is None else theorems[name]["mu_star"]
        mu = recorded[key] if key in recorded else own
        out.append({"metric": metric, "name": METRIC_NAMES[metric],
                    "title": row.get("title", "no theorem"), "mu_star": mu,
                    "bandwidth_star": row.get("bandwidth_star") if mu == own else None,
                    "limit": row.get("limit", "no theorem in this metric"),
                    "no_design": mu is None, "decided": design.get("metric") == metric})
    decided = design.get("metric")
    return {"rows": out, "metric": decided,
            "name": METRIC_NAMES.get(decided, decided) if decided else None,
            "reason": design.get("metric_reason") or "no reason recorded for the metric"}


def _value(certified, reason, sampled=None, gap=None, search="") -> dict:
    """A derived constant of the theorem as a row like :func:`bound_entry`'s."""
    return {"sampled": sampled, "certified": certified, "gap": gap,
            "reason": None if certified is not None else (reason or NO_REASON),
            "search": search, "method": None}


def _entry(raw, name: str, reason: str | None) -> dict:
    """A bound of the record, or a not-certified row when the record has none."""
    if not isinstance(raw, dict):
        return _value(None, reason)
    e = bound_entry(raw, name)
    if e["certified"] is None:
        e["reason"] = e["reason"] or reason or NO_REASON
    return e


def _kappa2_form(bound: dict, setting) -> dict:
    """The form of the kappa2_E bound (cholesky: the metric itself through a Cholesky factor of
    M_bar(q); frame: a constant frame of the metric; torque: the drift and size of Z = M_bar
    eta*) with its parts; under ``both`` (or a Cholesky bound the frame form replaced) the
    forms' values."""
    forms = bound.get("forms")
    form = bound.get("form", "frame")  # the frame form records no "form" of its own
    out = {"form": form, "setting": setting,
           "forms": [{"form": k, "certified": v} for k, v in (forms or {}).items()]}
    if form == "torque":
        out.update({k: {"sampled": (bound.get(k) or {}).get("sampled"),
                        "certified": (bound.get(k) or {}).get("certified")}
                    for k in ("drift", "size")})
        out.update(beta=bound.get("beta"), g_min=bound.get("g_min"))
        return out
    # the Cholesky and frame forms: the branch and bound of the transformed problem
    inner = bound.get("inner") or {}
    out.update(inner_sampled=inner.get("sampled"), inner_certified=inner.get("certified"))
    if form != "cholesky":
        out.update(g_min=bound.get("g_min"), g_max=bound.get("g_max"), f=bound.get("f"))
    return out


def _K_rows(t: dict, reason: str | None) -> list[dict]:
    """K_E(rho) by rho: the certified values the theorem used (``K_E``) with their searches
    (``K_E_levels``, keyed as the evidence keys them), and the grid values the record holds
    without a certified value."""
    w = t.get("w")
    levels = t.get("K_E_levels") or {}
    rows, used = [], set()
    for k in t.get("K_E") or []:
        key = None if w is None else K_E_key(k["rho"], w)
        used.add(key)
        e = _entry(levels.get(key), key, reason)
        e.update(rho=k["rho"], certified=k.get("certified"))
        if e["certified"] is None:
            e["reason"] = e["reason"] or k.get("reason") or reason or NO_REASON
        rows.append(e)
    for key, raw in levels.items():
        if key in used or raw.get("certified") is not None:
            continue
        m = re.match(r"K_E\(([^,]+),", key)
        e = _entry(raw, key, reason)
        e["rho"] = float(m.group(1)) if m else None
        rows.append(e)
    return sorted(rows, key=lambda r: (r["rho"] is None, r["rho"] or 0.0))


def energy_view(cert: dict, rows: dict) -> dict | None:
    """The inertia-metric theorem's section of the report; None without one.

    ``applied`` is false when the certificate records only why the theorem did not apply
    (no constants): the templates then show the reason alone.
    """
    t = cert["theorems"].get("energy")
    if t is None:
        return None
    row = rows.get("energy") or {}
    reason = t["reason"]
    view = {"title": t["title"], "mu_star": t["mu_star"], "no_design": t["mu_star"] is None,
            "limit": row.get("limit"),
            "reason": reason if t["mu_star"] is not None else (reason or NO_REASON),
            "bandwidth_star": t["bandwidth_star"], "realisable": row.get("realisable"),
            "is_design": row.get("is_design", False),
            "applied": any(k in t for k in ("kappa3_E", "structural", "kappa2_E_bound"))}
    if not view["applied"]:
        return view
    st = t.get("structural") or {}
    st_ok = st.get("certified") is True
    st_reason = st.get("reason") or reason
    lmin = t.get("lambda_min_Mbar")
    beta = t.get("beta_bound")
    k2 = t.get("kappa2_E_bound")
    a1 = t.get("assumption_1") or {}
    c = {
        "s_minus": _value(st.get("s_minus") if st_ok else None, st_reason,
                          st.get("s_minus_sampled")),
        "s_plus": _value(st.get("s_plus") if st_ok else None, st_reason,
                         st.get("s_plus_sampled")),
        "lambda_min_Mbar": _entry(lmin, "lambda_min_Mbar", reason),
        "m_minus": _value(a1.get("m_minus"), reason),
        "beta": _entry(beta, "beta", reason),
        "b_E": _value(t.get("b_E"), reason),
        "kappa1_E": _value(t.get("kappa1_E"), reason),
        "kappa3_E": _value(t.get("kappa3_E"), reason),
        "kappa2_E": _entry(k2, "kappa2_E", reason),
    }
    depends = ((lmin or {}).get("joints") or {}).get("depends")
    settling = [{"fraction": r.get("fraction"), "mu": r.get("mu"), "T": r.get("T"),
                 "reason": None if r.get("T") is not None
                 else (r.get("reason") or reason or NO_REASON)}
                for r in t.get("settling_times") or []]
    invariance = t.get("invariance") or {}
    view.update({
        "c": c, "structural_method": st.get("method"),
        "lambda_min_method": (lmin or {}).get("method"),
        "beta_method": (beta or {}).get("method"),
        "kappa2_method": (k2 or {}).get("method"),
        "domain": [{"joint": i + 1, "lo": r[0], "hi": r[1]}
                   for i, r in enumerate(t.get("domain") or [])],
        "depends": ", ".join(f"q{j}" for j in depends) if depends else None,
        "rates": t.get("rates") or (beta or {}).get("rates"),
        "w": t.get("w"), "l_w": t.get("l_w"), "gamma1": t.get("gamma1"),
        "gamma2": t.get("gamma2"), "lambda_max_Mbar_q0": t.get("lambda_max_Mbar_q0"),
        "kappa2_form": _kappa2_form(k2 or {}, cert["reproducibility"].get("kappa2_E_form")),
        "mu_invariance": t.get("mu_invariance"),
        "invariance_test": t.get("invariance_test"),
        "bisections": invariance.get("bisections"),
        "invariance_boxes": invariance.get("boxes"),
        "eps_at_mu_star": t.get("eps_at_mu_star"), "settling": settling,
        "K": _K_rows(t, reason)})
    return view
