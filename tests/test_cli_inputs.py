"""Command-line mistakes get one line and exit code 2 before any work, and leave no file (nor a
``.tmp``) behind; the constants table and the gap are printed as the report prints them; --mu
says plainly whether that mu is certified."""

import io
import json
from pathlib import Path

import pytest
from rich.console import Console

import dob_design
import dob_design.certificate
from dob_design import cli
from dob_design.cli import main
from dob_design.report.format import fmt_gap
from dob_design.report.view import constant_rows, report_view

EXAMPLE = Path(__file__).with_name("data") / "example_certificate.json"


def run(args, capsys):
    code = main([str(a) for a in args])
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.fixture
def no_work(monkeypatch):
    """Any simulation or certification is a failure: the checks must come first."""
    def refuse(*args, **kwargs):
        raise AssertionError("work started before the input was checked")

    monkeypatch.setattr(dob_design, "simulate_paper", refuse)
    monkeypatch.setattr(dob_design.certificate, "certify", refuse)
    monkeypatch.setattr(cli.certificates, "write_report", refuse)


def one_line(err: str, field: str) -> None:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    assert lines[0].startswith(f"dob-design: error: {field}: "), lines[0]


@pytest.mark.parametrize("args, field", [
    (["--plot", "out.xyz"], "--plot"),
    (["--plot", "figure"], "--plot"),          # no suffix: never a silent figure.png
    (["--plot", "{dir}"], "--plot"),
    (["--json", "{dir}"], "--json"),
    (["--t-final", "1e9"], "--t-final"),     # would need 745 GiB of output
    (["--t-final", "nan"], "--t-final"),
    (["--plant", "-1.9,0.5,0.23,0.25,37,8.1"], "--plant"),  # a1 < 0: a negative mass
    (["--plant", "1,2"], "plant"),
])
def test_simulate_mistakes(args, field, tmp_path, capsys, no_work, monkeypatch):
    sub = tmp_path / "sub"
    sub.mkdir()
    monkeypatch.chdir(tmp_path)
    args = [a.replace("{dir}", str(sub)) for a in args]
    code, out, err = run(["simulate", *args, "--json", "sim.json"] if "--json" not in args
                         else ["simulate", *args, "--plot", "fig.png"], capsys)
    assert code == 2
    one_line(err, field)
    assert sorted(p.name for p in tmp_path.rglob("*")) == ["sub"]  # nothing written


def test_simulate_prints_what_it_wrote(tmp_path, capsys):
    fig, js = tmp_path / "run.svg", tmp_path / "run.json"
    code, out, _ = run(["simulate", "--t-final", "2", "--plot", fig, "--json", js], capsys)
    assert code == 0 and f"wrote {fig}" in out and f"wrote {js}" in out
    assert fig.read_text().lstrip().startswith("<?xml") and json.loads(js.read_text())
    assert not list(tmp_path.glob("*.tmp"))


@pytest.mark.parametrize("case", ["json-dir", "json-missing-dir", "report-file", "eps"])
def test_tune_mistakes_before_any_work(case, tmp_path, capsys, no_work):
    (tmp_path / "d").mkdir()
    (tmp_path / "file").write_text("x")
    args, field = {
        "json-dir": (["--json", tmp_path / "d"], "--json"),
        "json-missing-dir": (["--json", tmp_path / "none" / "c.json"], "--json"),
        "report-file": (["--report", tmp_path / "file"], "--report"),
        "eps": (["--eps", "-1", "--json", tmp_path / "c.json"], "eps"),
    }[case]
    code, _, err = run(["tune", *args], capsys)
    assert code == 2
    one_line(err, field)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d", "file"]
    assert (tmp_path / "file").read_text() == "x" and not list((tmp_path / "d").iterdir())


def test_report_out_that_is_a_file(tmp_path, capsys, no_work):
    out = tmp_path / "out"
    out.write_text("x")
    code, _, err = run(["report", EXAMPLE, "--out", out], capsys)
    assert code == 2
    one_line(err, "--out")
    assert out.read_text() == "x" and sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def _table_text(table) -> str:
    buf = io.StringIO()
    Console(file=buf, width=250, color_system=None).print(table)
    return buf.getvalue()


def test_constants_table_has_every_constant_in_the_report_format():
    data = json.loads(EXAMPLE.read_text())
    text = _table_text(cli.tune.constants_table(data))
    rows = constant_rows(data)
    assert [r["name"] for r in rows] == ["kappa1", "norm_Minv_Mbar", "kappa2", "kappa3",
                                         "delta_eta"]
    view = report_view(data)
    assert [c["name"] for c in view["constants"]] == [r["name"] for r in rows]
    for r, label in zip(rows, ("kappa1", "||M^-1 M_bar||", "kappa2", "kappa3", "delta_eta")):
        line = next(ln for ln in text.splitlines() if f" {label} " in ln)
        # the gap as the report prints it, recomputed from the certificate's own numbers
        gap = abs(r["certified"] - r["sampled"]) / abs(r["sampled"])
        assert r["gap"] == pytest.approx(gap, rel=1e-9, abs=1e-15)
        assert fmt_gap(r["gap"]) in line and fmt_gap(r["gap"]).endswith(" %")
    assert fmt_gap(0.03127) == "3.13 %" and fmt_gap(None) == "\u2014"


def test_mu_statement_says_plainly_whether_mu_is_certified():
    data = json.loads(EXAMPLE.read_text())
    q = data["mu_query"]
    text, _ = cli.tune.mu_statement(data)
    best = min(v for v in q["eps_guaranteed"].values() if v is not None)
    assert (best <= data["eps"]) == q["certified_for_eps"]
    word = "IS certified" if q["certified_for_eps"] else "is NOT certified"
    assert text.startswith(f"mu = {q['mu']:g} {word} for eps = {data['eps']:g}")
    # the same query against a tolerance below every guarantee: not certified, and why
    tight = dict(data, eps=best / 2, mu_query=dict(q, certified_for_eps=False))
    text, style = cli.tune.mu_statement(tight)
    assert "is NOT certified" in text and "best guarantee" in text and style == "bold red"
    none = dict(data, mu_query=dict(q, certified_for_eps=False,
                                    eps_guaranteed={k: None for k in q["eps_guaranteed"]},
                                    reasons={k: "mu above mu_inv" for k in q["reasons"]}))
    assert "no theorem guarantees any eps" in cli.tune.mu_statement(none)[0]


def test_tune_help_quotes_the_settings_defaults(capsys):
    from dob_design.settings import Settings

    code, out, _ = run(["tune", "--help"], capsys)
    text = " ".join(out.split())
    s = Settings()
    assert code == 0
    for option, value in (("--samples", s.samples), ("--seed", s.seed),
                          ("--kappa2-boxes", s.kappa2_boxes),
                          ("--random-plants", s.random_plants),
                          ("--time-budget", f"{s.wall_clock_cap_s:g}")):
        entry = text.split(f" {option} ", 1)[1].split(" --", 1)[0]
        assert entry.endswith(f"else {value}]"), entry
    assert "[rad]" in out and "[default: the problem's" in out
