"""The view of a certificate that both report templates render (:func:`report_view`): every
table as rows, every number left for the templates' one :func:`~dob_design.report.format.fmt`,
nothing required by the certificate schema filled in with a default."""

from __future__ import annotations

import math

from ..errors import InputError
from ..schema import check_certificate
from .energy_view import energy_view, metric_view
from .rows import bound_entry

__all__ = ["report_view", "constant_rows", "STATUS_HEAD", "LIMIT_TEXT"]

#: How the status reads at the top of page 1.
STATUS_HEAD = {"certified": "Certified", "not certified": "NOT CERTIFIED",
               "not realisable": "NOT REALISABLE", "failed validation": "FAILED VALIDATION"}

#: What limits a theorem's mu* (Design.limit), in words.
LIMIT_TEXT = {"invariance": "invariance of the level set (\u03bc* = \u03bc_inv)",
              "eps": "the tolerance \u03b5"}


def _matrix(a) -> dict:
    """Classify a gain matrix for display: c I, diag(...), or full."""
    if a is None:
        return {"kind": "none"}
    if isinstance(a, (int, float)):
        return {"kind": "scalar", "value": a}
    rows = [list(r) if isinstance(r, (list, tuple)) else [r] for r in a]
    n = len(rows)
    square = all(len(r) == n for r in rows)
    if square and all(rows[i][j] == 0 for i in range(n) for j in range(n) if i != j):
        diag = [rows[i][i] for i in range(n)]
        if all(d == diag[0] for d in diag):
            return {"kind": "scalar", "value": diag[0], "n": n}
        return {"kind": "diag", "values": diag, "n": n}
    return {"kind": "full", "rows": rows}


def _runs_shown(runs: list, limit: int = 12) -> tuple[list, int]:
    """The runs to tabulate: all if few, else the worst ``limit`` by steady-state error plus the
    failed runs and the named plants ("actual", "nominal"), in certificate order."""
    if len(runs) <= limit + 4:
        return runs, 0

    def key(r):
        v = r["steady_state_error"]
        return -math.inf if v is None else v

    worst = set(id(r) for r in sorted(runs, key=key, reverse=True)[:limit])
    named = set(id(r) for r in runs
                if r.get("failed") or r["steady_state_error"] is None
                or not r["label"].startswith(("vertex", "random")))
    shown = [r for r in runs if id(r) in worst or id(r) in named]
    return shown, len(runs) - len(shown)


def _theorem_rows(cert: dict, max_bandwidth) -> list[dict]:
    """Every theorem side by side: mu*, Gamma/mu*, what limits mu* or why there is none."""
    design = cert["design"]["theorem"]
    query = cert["mu_query"] or {}
    rows = []
    for name, t in cert["theorems"].items():
        bw = t["bandwidth_star"]
        if t["mu_star"] is None:
            limit = t["reason"] or "no mu* and no reason recorded"
        else:
            limit = LIMIT_TEXT.get(t["limit"], t["limit"] or "\u2014")
        realisable = None if bw is None or max_bandwidth is None else bw <= max_bandwidth
        rows.append({"name": name, "title": t["title"], "mu_star": t["mu_star"],
                     "bandwidth_star": bw, "limit": limit, "no_design": t["mu_star"] is None,
                     "realisable": realisable, "is_design": name == design,
                     "eps_query": (query.get("eps_guaranteed") or {}).get(name),
                     "reason_query": (query.get("reasons") or {}).get(name)})
    return rows


def _comparisons(cert: dict, validation: dict | None) -> list[dict]:
    """The validation's worst simulated error against each certified bound at its mu."""
    if validation is None:
        return []
    out = []
    for row in validation.get("against_certificates") or []:
        title = (cert["theorems"].get(row["theorem"]) or {}).get("title", row["theorem"])
        out.append({"title": title, "certified": row["certified"], "simulated": row["simulated"],
                    "ratio": row["ratio"], "holds": row["holds"]})
    return out


def _validation_view(cert: dict, validation: dict | None) -> dict | None:
    if validation is None:
        return None
    runs = list(validation["runs_detail"])
    shown, hidden = _runs_shown(runs)
    view = {k: validation.get(k) for k in
            ("mu", "runs", "max_steady_state_error", "within_eps", "worst_run", "failed_runs",
             "t_final", "verdict")}
    lim = validation.get("simulated_limit")
    if lim is not None:
        mu_star = cert["mu_star"] if cert["mu_star"] is not None else validation["mu"]
        lim = dict(lim, ratio=(lim["mu_lo"] / mu_star if lim["mu_lo"] and mu_star else None))
    view.update(simulated_limit=lim, runs_shown=shown, runs_hidden=hidden,
                has_envelope=bool(validation["envelope"]["t"]),
                vertices=validation.get("vertices"),
                comparisons=_comparisons(cert, validation))
    return view


def _sharp_view(cert: dict) -> dict | None:
    t = cert["theorems"].get("sharp")
    if t is None or "gamma1" not in t:
        return None
    return {"title": t["title"], "w": t.get("w"), "gamma1": t.get("gamma1"),
            "gamma2": t.get("gamma2"), "b": t.get("b"), "kappa2_w": t.get("kappa2_w"),
            "l_w": t.get("l_w"), "mu_invariance": t.get("mu_invariance"),
            "invariance_test": t.get("invariance_test"), "eps_at_mu_star": t.get("eps_at_mu_star"),
            "mu_star": t["mu_star"],
            "settling": [r for r in (t.get("settling_times") or []) if r.get("T") is not None],
            "K": [{"rho": k.get("rho"), "sampled": k.get("sampled"),
                   "certified": k.get("certified"), "l_rho": k.get("l_rho")}
                  for k in (t.get("K") or [])]}


#: The second-order norms of the direction-aware bound, as the report names them.
SECOND_ORDER_NAMES = (("eta_star_dot", "\u2016d\u03b7*/dt\u2016"), ("Rdot", "\u2016R\u2032\u2016_F"),
                      ("J", "\u2016J\u2016"), ("H", "\u2016H\u2016_F"))


def _direction_view(cert: dict) -> dict | None:
    """The direction-aware bound (docs/method.md section 6): a certified bound on the sharp
    certificate's invariant set, beside the sharp one; its second-order norms per rho."""
    t = cert["theorems"].get("direction")
    if t is None or "gamma_norm" not in t:
        return None
    query = (cert["mu_query"] or {})
    rows = []
    for r in t.get("second_order") or []:
        rows.append({"rho": r["rho"], "cells": [
            {"sampled": (r.get(k) or {}).get("sampled"),
             "certified": (r.get(k) or {}).get("certified")} for k, _ in SECOND_ORDER_NAMES]})
    split = t.get("split_at_mu_star") or {}
    return {"title": t["title"], "mu_star": t["mu_star"],
            "eps_at_mu_star": t.get("eps_at_mu_star"),
            "eps_sharp_at_mu_star": t.get("eps_sharp_at_mu_star"),
            "gamma_norm": t.get("gamma_norm"), "gamma_inv_norm": t.get("gamma_inv_norm"),
            "nu_inf": split.get("nu_inf"), "u_inf": split.get("u_inf"),
            "query_mu": query.get("mu"),
            "query_eps": (query.get("eps_guaranteed") or {}).get("direction"),
            "query_eps_sharp": (query.get("eps_guaranteed") or {}).get("sharp"),
            "names": [n for _, n in SECOND_ORDER_NAMES], "rows": rows,
            "note": t.get("settling_time_note")}


def constant_rows(cert: dict) -> list[dict]:
    """Every constant of a certificate, in the one order the report and the CLI print them:
    kappa1, ||M^-1 M_bar|| (it enters kappa2 through d/dt eta*), kappa2, kappa3, delta_eta,
    and alpha1, alpha2 of Theorem 1 (full form)."""
    rows = [bound_entry(cert[k], k) for k in ("kappa1", "norm_Minv_Mbar", "kappa2", "kappa3")]
    rows.append(bound_entry(cert["level_set"]["delta_eta"], "delta_eta"))
    if cert["alpha"] is not None:
        rows += [bound_entry(cert["alpha"][k], k) for k in ("alpha1", "alpha2")]
    return rows


def report_view(cert: dict) -> dict:
    """The certificate as the templates see it: tables as rows.

    ``cert`` must follow the certificate schema (``dob_design/schema/certificate-2.json``);
    nothing it requires is filled in with a default, so a certificate of another version or
    one with a key missing is refused, never rendered with guessed values.

    Raises
    ------
    InputError
        ``cert`` does not follow the schema (the message names the first offending key), or
        it says certified without a mu*.
    """
    check_certificate(cert)
    if cert["certified"] and cert["mu_star"] is None:
        # a report must never claim a guarantee without its number
        raise InputError("certificate", "'certified' is true but 'mu_star' is null")

    problem = dict(cert["problem"])
    controller = cert["controller"]
    theorem = 1 if controller == "full" else 2

    names = cert["theta_names"]
    box = cert["theta_box"]
    nominal = cert["theta_nominal"]
    actual = cert["theta_actual"]
    params = []
    for i, name in enumerate(names):
        bounds = box[i] if i < len(box) else None
        lo, hi = bounds if isinstance(bounds, (list, tuple)) and len(bounds) == 2 else (None, None)
        params.append({"name": name, "min": lo, "max": hi,
                       "nominal": nominal[i] if i < len(nominal) else None,
                       "actual": actual[i] if i < len(actual) else None})

    constants = constant_rows(cert)
    alpha = cert["alpha"]
    alpha_view = None if alpha is None else {"alpha": alpha["alpha"], "alpha0": alpha["alpha0"]}
    level = cert["level_set"]
    delta_eta = next(c for c in constants if c["name"] == "delta_eta")
    level_view = {"l": level["l"], "delta_e": level["delta_e"], "delta_eta": delta_eta}

    # Every constant whose certified value is missing, with its reason (the NOT CERTIFIED list).
    missing = []
    for c in constants:
        if c["certified"] is None:
            missing.append({"name": c["name"],
                            "reason": c["reason"] or "no certified value and no reason recorded"})

    validation_view = _validation_view(cert, cert["validation"])
    query = cert["mu_query"]
    query_validation = _validation_view(cert, (query or {}).get("validation"))
    status = cert["status"]
    max_bandwidth = cert["reproducibility"].get("max_bandwidth")
    theorem_rows = _theorem_rows(cert, max_bandwidth)
    design = dict(cert["design"])
    by_name = {r["name"]: r for r in theorem_rows}
    # the mu* the design's theorem found (also when not certified: shown, never as a guarantee)
    design["found"] = (by_name.get(design["theorem"]) or {}).get("mu_star")
    paper = next((r for r in theorem_rows if r["name"] in ("theorem2", "theorem1")), None)
    broken = [dict(c, mu=v["mu"]) for v in (validation_view, query_validation) if v
              for c in v["comparisons"] if c["holds"] is False]

    audit = cert["paper_audit"]
    if audit is not None:
        items = []
        for item in audit["items"]:
            items.append({"name": item["name"], "published": item["published"],
                          "sampled": item.get("sampled"),
                          "certified": item.get("certified", item.get("tool")),
                          "valid": item["valid"], "note": item["note"]})
        audit_view = {"items": items,
                      "published": dict(audit["published"]),
                      "eps_from_paper_numbers": audit["eps_from_paper_numbers"],
                      "mu_star_from_paper_numbers": audit["mu_star_from_paper_numbers"],
                      "mu_star_theorem2_from_paper_kappas":
                          audit["mu_star_theorem2_from_paper_kappas"],
                      "eps_guaranteed_at_paper_mu": audit["eps_guaranteed_at_paper_mu"],
                      "notes": [str(n) for n in audit["notes"]]}
    else:
        audit_view = None

    timings = cert["timings"]
    timing_rows = [{"stage": k, "seconds": v} for k, v in timings.items() if k != "total"]
    total = timings.get("total")
    if total is None and timing_rows:
        total = sum(r["seconds"] for r in timing_rows)
    repro = dict(cert["reproducibility"])
    repro["work_budgets"] = ", ".join(
        f"{name} {repro[f'{name}_boxes']} boxes at gap {repro[f'{name}_rtol']:g}"
        for name in ("kappa1", "norm", "kappa3", "kappa2"))

    gamma = _matrix(cert["gamma"])
    return {
        "title": "DOB tuning report",
        "subtitle": problem["name"] or problem["model"] or "design problem",
        "certified": cert["certified"],
        "status": status,
        "status_head": STATUS_HEAD.get(status, str(status).upper()),
        "failed": status == "failed validation",
        "design": design,
        "theorems": theorem_rows,
        "paper_theorem": paper,
        "sharp": _sharp_view(cert),
        "direction": _direction_view(cert),
        "metric": metric_view(cert, by_name),
        "energy": energy_view(cert, by_name),
        "max_bandwidth": max_bandwidth,
        "broken": broken,
        "query_validation": query_validation,
        "query_has_reasons": any(r["reason_query"] for r in theorem_rows),
        "verdict": cert["verdict"],
        "missing": missing,
        "eps": cert["eps"],
        "mu_star": cert["mu_star"],
        "bandwidth_star": cert["bandwidth_star"],
        "gamma_scalar": gamma["kind"] == "scalar",
        "controller": controller,
        "theorem": theorem,
        "problem": problem,
        "is_paper_model": problem["model"] == "paper-2dof",
        "params": params,
        "Kp": _matrix(cert["Kp"]),
        "Kd": _matrix(cert["Kd"]),
        "gamma": gamma,
        "P_e": _matrix(cert["P_e"]),
        "lambda": cert["lambda"],
        "lambda_max_P_e": cert["lambda_max_P_e"],
        "lambda_min_P_e": cert["lambda_min_P_e"],
        "lyapunov_residual": cert["lyapunov_residual"],
        "level": level_view,
        "constants": constants,
        "alpha": alpha_view,
        "eps_bar": cert["eps_bar"],
        "eps_bar1": cert["eps_bar1"],
        "eps_bar2": cert["eps_bar2"],
        "mu_query": cert["mu_query"],
        "validation": validation_view,
        "audit": audit_view,
        "timings": timing_rows,
        "timings_total": total,
        "repro": repro,
        "schema": cert["schema"],
        "implementation": _implementation_view(cert),
    }


def _implementation_view(cert: dict) -> dict | None:
    """The certificate's implementation section (optional) as rows."""
    from ..implementation.analysis import report_rows

    return report_rows(cert.get("implementation"))
