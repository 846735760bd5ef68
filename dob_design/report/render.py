"""The tuning report: a certificate dict -> ``tuning-report.html`` + ``tuning-report.pdf``.

Both documents are rendered by Jinja2 from the same view of the certificate (:func:`report_view`)
and print every number through the same :func:`fmt`, so the HTML, the PDF and the JSON agree to
the last printed digit. The HTML is one self-contained file (CSS inline, figures as base64 PNG
``data:`` URIs, no link to anything outside the file); the PDF is compiled in-process by the
``typst`` package with fonts that ship with typst and matplotlib, so it needs no system packages.

Typst templates are rendered with Jinja2 too: every ``{{ ... }}`` is escaped for Typst markup by
:func:`typst_escape` unless it is a :class:`TypstRaw` (markup built on purpose).
"""

from __future__ import annotations

import base64
import io
import math
import os
import shutil
import tempfile
from pathlib import Path

from ..errors import DobDesignError, InputError
from .format import fmt, fmt_gap, fmt_seconds, fmt_vector
from ..schema import check_certificate

__all__ = ["render_report", "report_view", "fmt", "fmt_gap", "constant_rows", "typst_escape", "TypstRaw", "HTML_NAME",
           "PDF_NAME", "FIGURE_CAPTIONS"]

HTML_NAME = "tuning-report.html"
PDF_NAME = "tuning-report.pdf"

TEMPLATES = Path(__file__).with_name("templates")

#: Caption of the falsification histogram (dob_design.falsify): {n} and {m} are the run counts.
FALSIFICATION_CAPTION = ("Falsification campaign: steady-state error of {n} seeded runs of the "
                         "certified class (box vertices and random plants, starts on and inside "
                         "the level set, time offsets of the reference and the disturbance) and "
                         "of {m} exploratory runs (independent disturbance phases and amplitudes: "
                         "outside the class the certificate covers, they cannot fail it), "
                         "against every certified bound at this \u03bc (dashed).")

#: Captions of the figures a caller may pass, by key; other keys are shown under their own name.
FIGURE_CAPTIONS = {
    "fig4": "Fig. 4 (paper): response of the nominal closed loop, computed torque (4) on the "
            "nominal plant without disturbance.",
    "fig5": "Fig. 5 (paper): computed torque (4) alone on the actual plant with disturbance.",
    "fig6": "Fig. 6 (paper): the proposed DOB controller recovers the nominal performance.",
    "fig7": "Fig. 7 (paper): disturbance estimation error, proposed DOB against Chen's NDOB; "
            "constant (top) and sinusoidal (bottom) disturbance, nominal plant.",
    "fig8": "Fig. 8 (paper): tracking error of both controllers with disturbance and "
            "uncertainty.",
    "gamma_mu": "The \u0393\u2013\u03bc design chart. For a scalar \u0393 = \u03b3I the simplified loop "
                "(23) depends on \u03b3/\u03bc only, so a certified \u03bc* is a certified "
                "bandwidth \u03b3/\u03bc* in rad/s; each theorem certifies the region below its "
                "line. Grey scale: simulated steady-state error on the actual plant.",
    "eps_mu": "Certified \u03b5 against \u03bc: the ultimate bound of \u2016q_r \u2212 q\u2016 that "
              "each theorem guarantees for every plant in the box (no curve where it guarantees "
              "nothing), the worst simulated steady-state error over the box at a grid of \u03bc "
              "(box vertices, a seeded subset beyond 16, and the actual and nominal plants; "
              "errors near 1e-7 rad reach the integrator's tolerance), \u03b5 (dashed), the "
              "design \u03bc* and the realisable limit \u03bc = \u03bb_max(\u0393) / "
              "max_bandwidth: left of it (shaded) the observer bandwidth is not realisable.",
}
#: Caption of the eps-mu chart when it is drawn from the certificate alone (no simulation).
EPS_MU_CERT_ONLY = ("Certified \u03b5 against \u03bc: the ultimate bound of \u2016q_r \u2212 q\u2016 "
                    "that each theorem guarantees for every plant in the box, \u03b5 (dashed), the "
                    "design \u03bc* and the realisable limit \u03bc = \u03bb_max(\u0393) / "
                    "max_bandwidth (left of it, shaded: not realisable). No simulated points: the "
                    "report was made without the problem's simulations.")

#: How the status reads at the top of page 1.
STATUS_HEAD = {"certified": "Certified", "not certified": "NOT CERTIFIED",
               "not realisable": "NOT REALISABLE", "failed validation": "FAILED VALIDATION"}

#: What limits a theorem's mu* (Design.limit), in words.
LIMIT_TEXT = {"invariance": "invariance of the level set (\u03bc* = \u03bc_inv)",
              "eps": "the tolerance \u03b5"}
PAPER_FIGURES = ("fig4", "fig5", "fig6", "fig7", "fig8")


PNG_DPI = 150
SVG_MAX_BYTES = 600_000


# ------------------------------------------------------------------------------ formatting
# ------------------------------------------------------------------------------ escaping
class TypstRaw(str):
    """Typst markup that the Typst template must not escape."""


_TYPST_SPECIAL = set("\\#*_`$<>@[]~/-+=.:'\"!%&()^{}|,;?")


def typst_escape(text) -> str:
    """Escape ``text`` so Typst markup prints it literally.

    Every ASCII punctuation character gets a backslash (Typst accepts ``\\`` before any
    character), which also stops smart quotes, ``--`` dashes, list markers at a line start and
    automatic links; line breaks become spaces.
    """
    out = []
    for ch in str(text):
        if ch in _TYPST_SPECIAL:
            out.append("\\" + ch)
        elif ch in "\r\n\t":
            out.append(" ")
        else:
            out.append(ch)
    return "".join(out)


def typst_string(text) -> TypstRaw:
    """A Typst string literal (for code-mode arguments such as image paths)."""
    body = str(text).replace("\\", "\\\\").replace('"', '\\"')
    body = body.replace("\n", "\\n").replace("\r", "\\r").replace("\t", "\\t")
    return TypstRaw(f'"{body}"')


def _typst_finalize(value):
    if value is None:
        return typst_escape(fmt(None))
    if isinstance(value, TypstRaw):
        return value
    return typst_escape(value)


def _html_finalize(value):
    """Escape as HTML and break every ``://`` so no text field becomes a web address."""
    from markupsafe import Markup, escape

    if value is None:
        return fmt(None)
    if isinstance(value, Markup):
        return value
    return Markup(str(escape(value)).replace("://", ":&#47;&#47;"))


# Symbols of the paper by name: (HTML, Typst math).
SYMBOLS = {
    "kappa1": ("\u03ba<sub>1</sub>", "$kappa_1$"),
    "kappa2": ("\u03ba<sub>2</sub>", "$kappa_2$"),
    "kappa3": ("\u03ba<sub>3</sub>", "$kappa_3$"),
    "alpha": ("\u03b1", "$alpha$"),
    "alpha0": ("\u03b1<sub>0</sub>", "$alpha_0$"),
    "alpha1": ("\u03b1<sub>1</sub>", "$alpha_1$"),
    "alpha2": ("\u03b1<sub>2</sub>", "$alpha_2$"),
    "delta_e": ("\u03b4<sub>e</sub>", "$delta_e$"),
    "delta_eta": ("\u03b4<sub>\u03b7</sub>", "$delta_eta$"),
    "l": ("<i>l</i>", "$l$"),
    "lambda": ("\u03bb", "$lambda$"),
    "lambda_max_P_e": ("\u03bb<sub>max</sub>(<i>P</i><sub>e</sub>)",
                       "$lambda_max (P_e)$"),
    "lambda_min_P_e": ("\u03bb<sub>min</sub>(<i>P</i><sub>e</sub>)",
                       "$lambda_min (P_e)$"),
    "eps": ("\u03b5", "$epsilon$"),
    "eps_bar": ("\u03b5\u0304", "$macron(epsilon)$"),
    "eps_bar1": ("\u03b5\u0304<sub>1</sub>", "$macron(epsilon)_1$"),
    "eps_bar2": ("\u03b5\u0304<sub>2</sub>", "$macron(epsilon)_2$"),
    "mu_star": ("\u03bc*", "$mu^*$"),
    "mu": ("\u03bc", "$mu$"),
    "bandwidth_star": ("\u0393/\u03bc*", "$Gamma slash mu^*$"),
    "q": ("<i>q</i>", "$q$"),
    "theta": ("\u03b8", "$theta$"),
    "t": ("<i>t</i>", "$t$"),
    "e": ("<i>e</i>", "$e$"),
    "eta_tilde": ("\u03b7\u0303", "$tilde(eta)$"),
    "dq": ("<i>q\u0307</i>", "$dot(q)$"),
    "norm_Minv_Mbar": ("\u2016<i>M</i><sup>\u22121</sup><i>M\u0304</i>\u2016",
                       "$norm(M^(-1) macron(M))$"),
}


def _sym_html(name):
    from markupsafe import Markup, escape

    if name in SYMBOLS:
        return Markup(SYMBOLS[name][0])
    return escape(name)


def _sym_typst(name):
    if name in SYMBOLS:
        return TypstRaw(SYMBOLS[name][1])
    return typst_escape(name)


# ------------------------------------------------------------------------------ view model
def _entry(raw: dict, name: str) -> dict:
    """A constant entry of the certificate (schema ``$defs/bound``) for the templates."""
    wc = raw["worst_case"]
    point = []
    if isinstance(wc, dict):
        for key, value in wc.items():
            point.append({"name": key, "text": fmt_vector(value)})
    elif wc is not None:
        point.append({"name": "", "text": fmt_vector(wc)})
    # How the enclosure was found: boxes and convergence of a branch and bound, when recorded.
    search = []
    if raw.get("boxes") is not None:
        search.append(f"{fmt(raw['boxes'])} boxes")
    if raw.get("converged") is False:
        search.append("stopped before convergence" + (f" ({raw['note']})" if raw.get("note")
                                                       else ""))
    elif raw.get("note"):
        search.append(str(raw["note"]))
    return {"name": name, "sampled": raw["sampled"], "certified": raw["certified"],
            "method": raw["method"], "gap": raw["gap"], "reason": raw["reason"],
            "time_s": raw["time_s"], "worst_case": point, "search": "; ".join(search)}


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
    view.update(runs_shown=shown, runs_hidden=hidden,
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


def constant_rows(cert: dict) -> list[dict]:
    """Every constant of a certificate, in the one order the report and the CLI print them:
    kappa1, ||M^-1 M_bar|| (it enters kappa2 through d/dt eta*), kappa2, kappa3, delta_eta,
    and alpha1, alpha2 of Theorem 1 (full form)."""
    rows = [_entry(cert[k], k) for k in ("kappa1", "norm_Minv_Mbar", "kappa2", "kappa3")]
    rows.append(_entry(cert["level_set"]["delta_eta"], "delta_eta"))
    if cert["alpha"] is not None:
        rows += [_entry(cert["alpha"][k], k) for k in ("alpha1", "alpha2")]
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


# ------------------------------------------------------------------------------ figures
def _check_figures(figures) -> dict:
    if figures is None:
        return {}
    if not isinstance(figures, dict):
        raise InputError("figures", "expected a dict of name -> matplotlib Figure")
    for name, fig in figures.items():
        if not hasattr(fig, "savefig"):
            raise InputError("figures", f"{name!r} is not a matplotlib Figure")
    return dict(figures)


def _png_bytes(fig) -> bytes:
    buf = io.BytesIO()
    # Software=None drops matplotlib's default PNG metadata, which names its web site.
    fig.savefig(buf, format="png", dpi=PNG_DPI, metadata={"Software": None})
    return buf.getvalue()


def _pdf_image(fig, key: str, png: bytes, build: Path) -> str:
    """Write the figure for typst: SVG (vector, sharp in print) unless that is heavy (meshes,
    many markers), then the PNG already made for the HTML. Returns the file name."""
    buf = io.BytesIO()
    fig.savefig(buf, format="svg", metadata={"Date": None})
    if buf.tell() <= SVG_MAX_BYTES:
        name, data = f"{key}.svg", buf.getvalue()
    else:
        name, data = f"{key}.png", png
    (build / name).write_bytes(data)
    return name


def _figure_list(figures: dict, cert: dict) -> list[dict]:
    """Figures in report order, each with key, caption and section."""
    from . import charts

    items = []
    # the central chart: the caller's (with simulated points), else drawn from the certificate
    if "eps_mu" in figures:
        items.append({"key": "eps_mu", "fig": figures["eps_mu"], "section": "eps_mu",
                      "caption": FIGURE_CAPTIONS["eps_mu"]})
    else:
        fig = charts.eps_mu_chart(cert)
        if fig is not None:
            items.append({"key": "eps_mu", "fig": fig, "section": "eps_mu",
                          "caption": EPS_MU_CERT_ONLY})
    for key in PAPER_FIGURES:
        if key in figures:
            items.append({"key": key, "fig": figures[key], "section": "paper",
                          "caption": FIGURE_CAPTIONS[key]})
    for key, fig in figures.items():
        if key not in PAPER_FIGURES and key not in ("gamma_mu", "eps_mu"):
            items.append({"key": key, "fig": fig, "section": "other",
                          "caption": FIGURE_CAPTIONS.get(key, key)})
    env = charts.envelope_chart(cert)
    if env is not None:
        items.append({"key": "envelope", "fig": env, "section": "envelope",
                      "caption": "Envelope of the validation runs: the largest tracking error "
                                 "\u2016q_r(t) \u2212 q(t)\u2016 over all runs at each time, against "
                                 "\u03b5 (dashed) and the certified bounds at this \u03bc "
                                 "(dotted)."})
    runs = charts.runs_chart(cert)
    if runs is not None:
        items.append({"key": "runs", "fig": runs, "section": "runs",
                      "caption": "Steady-state error (max of \u2016q_r \u2212 q\u2016 over the "
                                 "second half of the run) of each validation run, against "
                                 "\u03b5 (dashed) and the certified bounds at this \u03bc "
                                 "(dotted)."})
    camp = (cert.get("validation") or {}).get("campaign")
    if camp and camp.get("steady_errors"):
        from ..figures import falsification_histogram

        items.append({"key": "falsification", "fig": falsification_histogram(camp),
                      "section": "falsification", "caption": FALSIFICATION_CAPTION.format(
                          n=camp["certified_class"]["runs"], m=camp["exploratory"]["runs"])})
    if "gamma_mu" in figures:
        items.append({"key": "gamma_mu", "fig": figures["gamma_mu"], "section": "gamma_mu",
                      "caption": FIGURE_CAPTIONS["gamma_mu"]})
    return items


# ------------------------------------------------------------------------------ rendering
def _environments():
    import jinja2

    loader = jinja2.FileSystemLoader(str(TEMPLATES))
    common = dict(loader=loader, undefined=jinja2.StrictUndefined, trim_blocks=True,
                  lstrip_blocks=True, keep_trailing_newline=True)
    html = jinja2.Environment(autoescape=True, finalize=_html_finalize, **common)
    html.filters.update(fmt=fmt, gap=fmt_gap, vec=fmt_vector, secs=fmt_seconds, sym=_sym_html)
    typ = jinja2.Environment(autoescape=False, finalize=_typst_finalize, **common)
    typ.filters.update(fmt=fmt, gap=fmt_gap, vec=fmt_vector, secs=fmt_seconds, sym=_sym_typst,
                       tstr=typst_string, raw=TypstRaw)
    return html, typ


def _font_paths() -> list[str]:
    """DejaVu Sans ships with matplotlib: the PDF then looks the same on every machine."""
    import matplotlib

    return [os.path.join(matplotlib.get_data_path(), "fonts", "ttf")]


def _typst_message(err) -> str:
    """One line from a typst error: the first message and where it is."""
    message = getattr(err, "message", None) or str(err)
    where = ""
    for line in (getattr(err, "diagnostic", "") or "").splitlines():
        line = line.strip()
        if line.startswith("\u250c\u2500"):  # "┌─ path/report.typ:81:49"
            where = " at " + line[2:].strip().replace("\\", "/").rsplit("/", 1)[-1]
            break
    return f"typst could not compile the report: {message.splitlines()[0]}{where}"


def _compile_pdf(typ_path: Path, pdf_path: Path, root: Path) -> None:
    import typst

    try:
        typst.compile(str(typ_path), output=str(pdf_path), root=str(root),
                      font_paths=_font_paths(), ignore_system_fonts=True)
    except typst.TypstError as err:
        raise DobDesignError(_typst_message(err)) from None


def _prepare_out_dir(out_dir) -> tuple[Path, Path]:
    """Validate ``out_dir``; return it and the existing directory to stage the files in."""
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise InputError("--report", f"{out_dir} exists and is not a directory")
    for name in (HTML_NAME, PDF_NAME):
        if (out_dir / name).is_dir():
            raise InputError("--report", f"{out_dir / name} is a directory")
    # Stage next to out_dir (same file system, so the final moves are renames); if its parent
    # does not exist yet, in the nearest ancestor that does.
    stage_parent = out_dir.absolute().parent
    while not stage_parent.exists():
        stage_parent = stage_parent.parent
    if not stage_parent.is_dir():
        raise InputError("--report", f"{stage_parent} is not a directory")
    return out_dir, stage_parent


def render_report(cert: dict, out_dir, figures: dict | None = None) -> dict:
    """Write ``out_dir/tuning-report.html`` and ``out_dir/tuning-report.pdf``.

    Both files are rendered into a temporary directory beside ``out_dir`` and moved into place
    only when both are complete, so a failure leaves no half-written report.

    Parameters
    ----------
    cert : dict
        A certificate (schema "dob-design certificate 2", checked against
        ``dob_design/schema/certificate-2.json``); null numbers print as "not certified" or an
        em dash, never as a guess.
    out_dir : path
        Directory for the two files; created if missing.
    figures : dict, optional
        name -> matplotlib Figure: ``eps_mu`` (the central chart with simulated points,
        :func:`dob_design.figures.eps_mu_figure`; drawn from the certificate alone when
        missing), ``fig4`` ... ``fig8`` (the paper's Figs. 4-8), ``gamma_mu`` (the Gamma-mu
        chart) and any others (shown with their name as caption). They are
        inlined in the HTML as base64 PNG and embedded in the PDF as SVG (as the PNG when the
        SVG would be heavy). The caller keeps ownership (they are not closed).

    Returns
    -------
    dict
        ``{"html": Path, "pdf": Path}``.

    Raises
    ------
    InputError
        ``out_dir`` is a file (field ``--report``), ``cert`` does not follow the schema (one
        line naming the first offending key) or ``figures`` are malformed.
    DobDesignError
        typst failed to compile the PDF.
    """
    out_dir, stage_parent = _prepare_out_dir(out_dir)
    view = report_view(cert)
    figures = _check_figures(figures)
    html_env, typ_env = _environments()

    items = _figure_list(figures, cert)
    stage = Path(tempfile.mkdtemp(prefix=".tuning-report-", dir=stage_parent))
    try:
        build = stage / "typst"
        build.mkdir()
        for item in items:
            png = _png_bytes(item["fig"])
            item["data_uri"] = "data:image/png;base64," + base64.b64encode(png).decode("ascii")
            item["file"] = _pdf_image(item["fig"], item["key"], png, build)
            del item["fig"]
        fig_by_section = {}
        for item in items:
            fig_by_section.setdefault(item["section"], []).append(item)

        html = html_env.get_template("report.html.j2").render(v=view, figs=fig_by_section)
        if "http://" in html or "https://" in html:
            raise DobDesignError("the HTML report would contain a web address; refusing to "
                                 "write it (check the certificate's text fields)")
        (stage / HTML_NAME).write_text(html, encoding="utf-8")

        typ_src = typ_env.get_template("report.typ.j2").render(v=view, figs=fig_by_section)
        typ_path = build / "report.typ"
        typ_path.write_text(typ_src, encoding="utf-8")
        _compile_pdf(typ_path, stage / PDF_NAME, build)

        out_dir.mkdir(parents=True, exist_ok=True)
        paths = {}
        for key, name in (("pdf", PDF_NAME), ("html", HTML_NAME)):
            os.replace(stage / name, out_dir / name)
            paths[key] = out_dir / name
        return {"html": paths["html"], "pdf": paths["pdf"]}
    finally:
        shutil.rmtree(stage, ignore_errors=True)
