"""The tuning report: HTML and PDF from a certificate dict (dob_design/report/).

The certificate is hand-made test data (tests/data/example_certificate.json); the figures are
small stand-ins. Every key number is checked in both documents as formatted by ``fmt``.
"""

import copy
import json
from html.parser import HTMLParser
from pathlib import Path

import pytest

from dob_design.errors import DobDesignError, InputError
from dob_design.report import envelope_chart, fmt, render_report, runs_chart
from dob_design.report import render as render_module

DATA = Path(__file__).parent / "data" / "example_certificate.json"


def _figure(title):
    from matplotlib.figure import Figure

    fig = Figure(figsize=(4, 2.5), layout="constrained")
    ax = fig.add_subplot()
    ax.plot([0, 1, 2, 3], [0, 1, 0, 1])
    ax.set_title(title)
    return fig


@pytest.fixture(scope="module")
def example():
    return json.loads(DATA.read_text())


@pytest.fixture
def cert(example):
    return copy.deepcopy(example)


@pytest.fixture(scope="module")
def figures():
    return {"fig4": _figure("stand-in for Fig. 4"), "gamma_mu": _figure("stand-in Gamma-mu")}


def _not_certified(cert):
    """The example as the engine would write it when kappa2 has no enclosure."""
    cert["certified"] = False
    cert["verdict"] = ("Not certified: kappa2 has no enclosure within the time budget, so no "
                       "mu* follows for eps = 0.1.")
    cert["kappa2"].update(certified=None, gap=None,
                          reason="time budget exhausted after 65536 boxes (upper bound not closed)")
    for key in ("eps_bar", "eps_bar1", "eps_bar2", "mu_star", "bandwidth_star"):
        cert[key] = None
    cert["mu_query"] = None
    for item in cert["paper_audit"]["items"]:
        if item["name"] in ("kappa2", "eps_bar", "mu_star"):
            item.update(certified=None, valid=None, note="no certified value to compare with")
    return cert


def _pdf_pages(path):
    from pypdf import PdfReader

    return [page.extract_text() for page in PdfReader(str(path)).pages]


class _Images(HTMLParser):
    def __init__(self):
        super().__init__()
        self.sources, self.tags = [], set()

    def handle_starttag(self, tag, attrs):
        self.tags.add(tag)
        if tag == "img":
            self.sources.append(dict(attrs).get("src", ""))


def _key_numbers(cert):
    return {"mu_star": fmt(cert["mu_star"]), "eps_bar": fmt(cert["eps_bar"]),
            **{k: fmt(cert[k]["certified"]) for k in ("kappa1", "kappa2", "kappa3")}}


@pytest.fixture(scope="module")
def rendered(example, figures, tmp_path_factory):
    out = tmp_path_factory.mktemp("report") / "out"
    paths = render_report(copy.deepcopy(example), out, figures=figures)
    return out, paths


# ---------------------------------------------------------------------------------------- fmt
@pytest.mark.parametrize("x, text", [
    (232.8147, "232.8"), (1.861304, "1.861"), (0.0001208332, "1.208e-4"), (3.3744e-7, "3.374e-7"),
    (1406897.58, "1.407e6"), (5e-6, "5e-6"), (0.001, "0.001"), (9.9996e-4, "0.001"),
    (9.9994e-4, "9.999e-4"), (9999.7, "1e4"), (40.0, "40"), (0.0, "0"), (-2.5e-5, "-2.5e-5"),
    (66, "66"), (None, "\u2014"), (True, "yes"), (float("inf"), "inf")])
def test_fmt(x, text):
    assert fmt(x) == text


def test_fmt_numpy_scalars():
    import numpy as np

    assert fmt(np.int64(20000)) == "20000" and fmt(np.float64(232.8147)) == "232.8"


def test_fmt_keeps_four_significant_digits(rng):
    for x in 10.0 ** rng.uniform(-9, 9, 200):
        assert abs(float(fmt(x)) - x) <= 5e-4 * x


# ------------------------------------------------------------------------------ certified
def test_render_returns_both_paths(rendered):
    out, paths = rendered
    assert paths == {"html": out / "tuning-report.html", "pdf": out / "tuning-report.pdf"}
    assert paths["html"].stat().st_size > 0 and paths["pdf"].read_bytes().startswith(b"%PDF")
    assert sorted(p.name for p in out.iterdir()) == ["tuning-report.html", "tuning-report.pdf"]
    assert not [p for p in out.parent.iterdir() if p.name.startswith(".tuning-report-")]


def test_pdf_holds_key_numbers(rendered, example):
    pages = _pdf_pages(rendered[1]["pdf"])
    text = "\n".join(pages)
    for name, number in _key_numbers(example).items():
        assert number in text, name
    assert "Certified" in pages[0] and fmt(example["mu_star"]) in pages[0]
    assert fmt(example["bandwidth_star"]) in pages[0] and "NOT CERTIFIED" not in text


def test_html_holds_key_numbers_and_is_self_contained(rendered, example, figures):
    html = rendered[1]["html"].read_text(encoding="utf-8")
    for name, number in _key_numbers(example).items():
        assert number in html, name
    assert "http://" not in html and "https://" not in html
    parser = _Images()
    parser.feed(html)
    # the given figures plus the two charts drawn from the certificate
    assert len(parser.sources) == len(figures) + 2
    assert all(src.startswith("data:image/png;base64,") for src in parser.sources)
    assert not parser.tags & {"script", "link", "iframe", "object", "embed"}
    assert "@import" not in html and "url(" not in html


def test_sections_in_order(rendered):
    html = rendered[1]["html"].read_text(encoding="utf-8")
    marks = ["Certified", "The problem", "Parameter box", "The method", "Theorem 2 (simplified",
             "The constants", "Paper audit", "Validation", "chart", "Reproducibility"]
    positions = [html.index(m) for m in marks]
    assert positions == sorted(positions)
    text = "\n".join(_pdf_pages(rendered[1]["pdf"]))
    assert [text.index(m) for m in marks] == sorted(text.index(m) for m in marks)


def test_tables_list_every_parameter_and_stage(rendered, example):
    html = rendered[1]["html"].read_text(encoding="utf-8")
    text = "\n".join(_pdf_pages(rendered[1]["pdf"]))
    for doc in (html, text):
        for name, (lo, hi) in zip(example["theta_names"], example["theta_box"]):
            assert fmt(lo) in doc and fmt(hi) in doc, name
        for stage in example["timings"]:
            assert stage in doc
        assert example["reproducibility"]["command"] in doc


# -------------------------------------------------------------------------- not certified
def test_not_certified_says_so_first(cert, tmp_path):
    cert = _not_certified(cert)
    paths = render_report(cert, tmp_path / "nc")
    pages = _pdf_pages(paths["pdf"])
    assert "NOT CERTIFIED" in pages[0]
    assert "time budget exhausted" in pages[0]
    html = paths["html"].read_text(encoding="utf-8")
    body = html[html.index("<body>"):]
    assert "NOT CERTIFIED" in body[:2000]
    assert body.index("NOT CERTIFIED") < body.index("The problem")
    # null numbers print as "not certified", never as a guess
    assert "not certified" in html and "not certified" in "\n".join(pages)
    assert "Certified</div>" not in html


def test_not_certified_lists_every_missing_constant(cert, tmp_path):
    cert = _not_certified(cert)
    cert["kappa3"].update(certified=None, reason="SDP solver status inaccurate")
    paths = render_report(cert, tmp_path / "nc")
    first = _pdf_pages(paths["pdf"])[0]
    html = paths["html"].read_text(encoding="utf-8")
    for reason in ("time budget exhausted", "SDP solver status inaccurate"):
        assert reason in first and reason in html


# --------------------------------------------------------------------------- out_dir rules
def test_out_dir_is_a_file(cert, tmp_path):
    target = tmp_path / "report"
    target.write_text("not a directory")
    with pytest.raises(InputError) as info:
        render_report(cert, target)
    assert info.value.field == "--report"
    assert target.read_text() == "not a directory"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["report"]


def test_creates_missing_directories_and_overwrites(cert, tmp_path):
    out = tmp_path / "a" / "b"
    render_report(cert, out)
    cert["verdict"] = "second rendering"
    paths = render_report(cert, out)
    assert "second rendering" in paths["html"].read_text(encoding="utf-8")
    assert sorted(p.name for p in out.iterdir()) == ["tuning-report.html", "tuning-report.pdf"]


def test_typst_error_is_one_line_and_writes_nothing(cert, tmp_path, monkeypatch):
    monkeypatch.setattr(render_module, "typst_escape", str)  # let markup through unescaped
    cert["verdict"] = "#no_such_function()"
    with pytest.raises(DobDesignError) as info:
        render_report(cert, tmp_path / "out")
    message = str(info.value)
    assert "\n" not in message and message.startswith("typst could not compile")
    assert list(tmp_path.iterdir()) == []


def test_text_fields_are_escaped(cert, tmp_path):
    cert["verdict"] = "a*b_c #x $y$ <z> @w [v] -- 1/2 see http://example.org & more"
    paths = render_report(cert, tmp_path / "out")
    first = _pdf_pages(paths["pdf"])[0]
    assert "a*b_c #x $y$ <z> @w [v] -- 1/2" in first
    html = paths["html"].read_text(encoding="utf-8")
    assert "a*b_c #x $y$ &lt;z&gt; @w [v] -- 1/2" in html and "http://" not in html


def test_bad_input(cert, tmp_path):
    with pytest.raises(InputError):
        render_report(cert, tmp_path / "out", figures={"fig4": "not a figure"})
    with pytest.raises(InputError):
        render_report({"schema": "something else 2", "certified": True}, tmp_path / "out")
    with pytest.raises(InputError, match="mu_star"):
        render_report(dict(cert, mu_star=None), tmp_path / "out")
    assert list(tmp_path.iterdir()) == []


# -------------------------------------------------------------------------------- charts
def test_envelope_chart(example):
    fig = envelope_chart(example)
    ax = fig.axes[0]
    assert ax.get_yscale() == "log"
    eps_lines = [ln for ln in ax.get_lines() if set(ln.get_ydata()) == {example["eps"]}]
    assert len(eps_lines) == 1
    env = example["validation"]["envelope"]
    assert list(ax.get_lines()[0].get_ydata()) == env["max_error"]
    assert envelope_chart({"validation": None}) is None


def test_runs_chart(example):
    fig = runs_chart(example)
    assert fig.axes[0].get_yscale() == "log"
    assert runs_chart({}) is None


def test_engine_variants(cert, tmp_path):
    """Keys the engine may write differently: an audit "tool" column, no tolerance for a queried
    mu, a failed validation run, timings without a total."""
    for item in cert["paper_audit"]["items"]:
        item["tool"] = item.pop("certified")
    cert["paper_audit"]["items"][0]["tool"] = 3.752
    cert["mu_query"] = {"mu": 0.01, "eps_guaranteed": None, "reason": "mu above every mu*"}
    cert["validation"]["runs_detail"][3].update(steady_state_error=None, max_error=None,
                                                failed="cvodes: too much work")
    cert["validation"]["failed_runs"] = 1
    del cert["timings"]["total"]
    paths = render_report(cert, tmp_path / "out")
    for doc in ("\n".join(_pdf_pages(paths["pdf"])), paths["html"].read_text(encoding="utf-8")):
        assert "3.752" in doc and "mu above every mu*" in doc and "1 failed" in doc
        total = sum(cert["timings"].values())
        assert f"{fmt(total, 3)} s" in doc


def test_full_form_and_other_model(cert, tmp_path):
    """Theorem 1 wording and alpha entries; a model without the paper's equations."""
    cert["controller"] = "full"
    cert["problem"].update(model="planar-3", name="planar-3",
                           description="3-link planar chain from the Lagrangian")
    entry = {"sampled": 1.2, "certified": 1.25, "method": "vertex LMI", "gap": 0.04,
             "reason": None, "worst_case": {"q": [0, 1.0]}, "time_s": 0.5}
    cert["alpha"] = {"alpha": 7.5, "alpha0": 0.0, "alpha1": entry,
                     "alpha2": dict(entry, certified=None, reason="LMI infeasible")}
    paths = render_report(cert, tmp_path / "out")
    text = "\n".join(_pdf_pages(paths["pdf"]))
    html = paths["html"].read_text(encoding="utf-8")
    for doc in (text, html):
        assert "Theorem 1" in doc and "3-link planar chain" in doc
        assert "7.5" in doc and "1.25" in doc and "LMI infeasible" in doc
        assert "2-DOF arm" not in doc  # the paper's M, C, G are not shown
