"""The tuning report: a certificate dict -> ``tuning-report.html`` + ``tuning-report.pdf``.

Both documents are rendered by Jinja2 from the same view of the certificate (:func:`report_view`)
and print every number through the same :func:`fmt`, so the HTML, the PDF and the JSON agree to
the last printed digit. The HTML is one self-contained file (CSS inline, figures as base64 SVG
``data:`` URIs, PNG for heavy ones, no link to anything outside the file); the PDF is compiled
in-process by the ``typst`` package with fonts that ship with typst and matplotlib, so it needs no
system packages.

Typst templates are rendered with Jinja2 too: every ``{{ ... }}`` is escaped for Typst markup by
:func:`typst_escape` unless it is a :class:`TypstRaw` (markup built on purpose).
"""

from __future__ import annotations

import functools
import os
import shutil
import tempfile
from pathlib import Path

from ..errors import DobDesignError, InputError
from .format import fmt, fmt_gap, fmt_seconds, fmt_vector
from .images import chart_image, data_uri, figure_image, html_width
from .view import report_view

__all__ = ["render_report", "typst_escape", "TypstRaw", "HTML_NAME", "PDF_NAME",
           "FIGURE_CAPTIONS", "template_environments"]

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
                "line. Grey scale: simulated steady-state error on the actual plant. Dash-dotted "
                "(when the validation computed it): the simulated limit of the loop, the largest "
                "\u03bc at which every seeded worst-case run meets \u03b5 (bisection on "
                "simulation at the problem's \u0393, scaled like the certified lines; evidence, "
                "not certified), with its distance to the certified \u03bc*.",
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

PAPER_FIGURES = ("fig4", "fig5", "fig6", "fig7", "fig8")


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
    # the inertia-metric certificate (theorems.energy)
    "s_minus": ("<i>s</i><sub>\u2212</sub>", "$s_-$"),
    "s_plus": ("<i>s</i><sub>+</sub>", "$s_+$"),
    "lambda_min_Mbar": ("min \u03bb<sub>min</sub>(<i>M\u0304</i>)", "$min lambda_min (macron(M))$"),
    "m_minus": ("<i>m</i><sub>\u2212</sub>", "$m_-$"),
    "beta": ("\u03b2", "$beta$"),
    "b_E": ("<i>b</i><sub>E</sub>", "$b_E$"),
    "kappa1_E": ("\u03ba<sub>1,E</sub>", "$kappa_(1,E)$"),
    "kappa2_E": ("\u03ba<sub>2,E</sub>", "$kappa_(2,E)$"),
    "kappa3_E": ("\u03ba<sub>3,E</sub>", "$kappa_(3,E)$"),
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


def _caller_image(fig) -> tuple:
    return (*figure_image(fig), html_width(fig))


def _figure_list(figures: dict, cert: dict) -> list[dict]:
    """Figures in report order, each with key, caption, section and its image (format, bytes,
    HTML width): each figure drawn once, the certificate's own charts once per content."""
    items = []
    # the central chart: the caller's (with simulated points), else drawn from the certificate
    if "eps_mu" in figures:
        items.append({"key": "eps_mu", "image": _caller_image(figures["eps_mu"]),
                      "section": "eps_mu", "caption": FIGURE_CAPTIONS["eps_mu"]})
    else:
        image = chart_image("eps_mu", cert)
        if image is not None:
            items.append({"key": "eps_mu", "image": image, "section": "eps_mu",
                          "caption": EPS_MU_CERT_ONLY})
    for key in PAPER_FIGURES:
        if key in figures:
            items.append({"key": key, "image": _caller_image(figures[key]), "section": "paper",
                          "caption": FIGURE_CAPTIONS[key]})
    for key, fig in figures.items():
        if key not in PAPER_FIGURES and key not in ("gamma_mu", "eps_mu"):
            items.append({"key": key, "image": _caller_image(fig), "section": "other",
                          "caption": FIGURE_CAPTIONS.get(key, key)})
    env = chart_image("envelope", cert)
    if env is not None:
        items.append({"key": "envelope", "image": env, "section": "envelope",
                      "caption": "Envelope of the validation runs: the largest tracking error "
                                 "\u2016q_r(t) \u2212 q(t)\u2016 over all runs at each time, against "
                                 "\u03b5 (dashed) and the certified bounds at this \u03bc "
                                 "(dotted)."})
    runs = chart_image("runs", cert)
    if runs is not None:
        items.append({"key": "runs", "image": runs, "section": "runs",
                      "caption": "Steady-state error (max of \u2016q_r \u2212 q\u2016 over the "
                                 "second half of the run) of each validation run, against "
                                 "\u03b5 (dashed) and the certified bounds at this \u03bc "
                                 "(dotted)."})
    camp = (cert.get("validation") or {}).get("campaign")
    if camp and camp.get("steady_errors"):
        items.append({"key": "falsification", "image": chart_image("falsification", cert),
                      "section": "falsification", "caption": FALSIFICATION_CAPTION.format(
                          n=camp["certified_class"]["runs"], m=camp["exploratory"]["runs"])})
    if "gamma_mu" in figures:
        items.append({"key": "gamma_mu", "image": _caller_image(figures["gamma_mu"]),
                      "section": "gamma_mu", "caption": FIGURE_CAPTIONS["gamma_mu"]})
    return items


# ------------------------------------------------------------------------------ rendering
@functools.lru_cache(maxsize=1)
def template_environments():
    """The Jinja2 environments of the HTML and the Typst template (escaping, number filters),
    made once per process: an environment keeps its compiled templates, and compiling the two
    templates costs more than rendering them."""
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
        drawn once each, as SVG (as PNG when the SVG would be heavy), inlined in the HTML as a
        base64 ``data:`` URI and embedded in the PDF. The caller keeps ownership (they are not
        closed).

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
    html_env, typ_env = template_environments()

    items = _figure_list(figures, cert)
    stage = Path(tempfile.mkdtemp(prefix=".tuning-report-", dir=stage_parent))
    try:
        build = stage / "typst"
        build.mkdir()
        for item in items:
            kind, data, width = item.pop("image")
            item["file"] = f"{item['key']}.{kind}"
            (build / item["file"]).write_bytes(data)
            item["data_uri"], item["width"] = data_uri(kind, data), width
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
