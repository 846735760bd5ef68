"""The command line: outputs, JSON, and exit codes by outcome: 1 (JSON written) for a design
that is not certified or not realisable, 2 with one line and nothing written for a bad input or
a certificate that does not follow its schema, 3 when the wall-clock safety cap stops a run.
Runs are sized by work budgets (boxes, samples), never by seconds, and assert what those budgets
reach; the cap's tests drive its clock."""

import json
import re
import subprocess
import sys

import pytest

from dob_design.cli import main


def run(args, capsys):
    code = main(args)
    out = capsys.readouterr()
    return code, out.out, out.err


def test_simulate_json(tmp_path, capsys):
    path = tmp_path / "out.json"
    code, out, _ = run(["simulate", "--controller", "dob", "--plant", "actual", "--disturbance",
                        "sinusoid", "--json", str(path)], capsys)
    assert code == 0 and "steady_state_error" in out
    data = json.loads(path.read_text())
    assert (data["controller"], data["plant"], data["disturbance"]) == ("dob", "actual",
                                                                        "sinusoid")
    assert data["mu"] == 1e-3 and data["gamma"] == [[170.0, 0.0], [0.0, 170.0]]
    assert data["t_final"] > 0 and data["integrator"]["nsteps"] > 0
    # the paper's Fig. 4: the DOB keeps the error small; the transient is larger than the steady
    assert 0 < data["steady_state_error"] < 1e-4
    assert data["max_error"] >= data["steady_state_error"]
    assert 0 < data["max_estimation_error"] < 10 and 1 < data["max_torque"] < 1e3


@pytest.mark.parametrize("args, field", [
    (["simulate", "--mu", "0"], "mu"),
    (["simulate", "--mu", "-1e-3"], "mu"),
    (["simulate", "--gamma", "-5"], "gamma"),
    (["simulate", "--controller", "pid"], "--controller"),
    (["simulate", "--plant", "1,2,3"], "plant"),
    (["simulate", "--t-final", "-2"], "--t-final"),
    (["tune", "--eps", "0"], "eps"),
    (["tune", "--eps", "-0.1"], "eps"),
    (["tune", "--gamma", "0"], "gamma"),
    (["tune", "--mu", "-1"], "mu"),
    (["tune", "--form", "half"], "--form"),
])
def test_bad_input_is_one_line_exit_2(args, field, tmp_path, capsys):
    path = tmp_path / "x.json"
    code, _, err = run(args + ["--json", str(path)], capsys)
    assert code == 2
    lines = err.strip().splitlines()
    assert len(lines) == 1 and field in lines[0] and "Traceback" not in err
    assert not path.exists()


def test_unwritable_json_directory(capsys):
    code, _, err = run(["simulate", "--json", "/nonexistent/dir/out.json"], capsys)
    assert code == 2 and "--json" in err


def test_python_m_entry_point():
    r = subprocess.run([sys.executable, "-m", "dob_design", "simulate", "--mu", "0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.count("\n") == 1 and "mu" in r.stderr


@pytest.mark.slow
def test_tune_writes_a_certificate(paper_tune):
    # the suite's shared tune of the paper's example (tests/conftest.py): small work budgets
    # from its problem file's [settings] and the options; eps = 0.1
    code, out, cert = paper_tune["code"], paper_tune["out"], paper_tune["certificate"]
    assert code == 0 and "Paper audit" in out, paper_tune["err"]
    assert cert["certified"] is True and cert["status"] == "certified"
    assert cert["reproducibility"]["command"] == "dob-design " + " ".join(paper_tune["args"])
    # the design is the sharp theorem's, far above Theorem 2's (what this budget reaches,
    # measured: Theorem 2 mu* = 3.8715e-6, Gamma/mu* = 4.391e7 rad/s)
    t2 = cert["theorems"]["theorem2"]
    assert t2["mu_star"] >= 3.6e-6 and t2["bandwidth_star"] <= 4.7e7
    assert cert["design"]["theorem"] == "sharp" and cert["design"]["mu_star"] == cert["mu_star"]
    assert cert["mu_star"] == cert["theorems"]["sharp"]["mu_star"] > 100 * t2["mu_star"]
    assert cert["mu_star_found"] == cert["mu_star"]
    assert cert["bandwidth_star"] == pytest.approx(170.0 / cert["mu_star"], rel=1e-12)
    # the options override the problem file's [settings], which give the other budgets
    repro = cert["reproducibility"]
    assert (repro["kappa2_boxes"], repro["samples"], repro["random_plants"],
            repro["validation_runs"]) == (40000, 3000, 2, 10)
    assert (repro["matrix_samples"], repro["K_boxes"], repro["limit_runs"]) == (3000, 2000, 2)
    assert cert["kappa2"]["max_boxes"] == 40000 and cert["kappa2"]["converged"] is False
    for k in ("kappa1", "kappa2", "kappa3"):
        assert cert[k]["certified"] is not None
    assert cert["kappa1"]["certified"] >= cert["kappa1"]["sampled"]
    assert cert["kappa2"]["certified"] >= cert["kappa2"]["sampled"]
    assert cert["kappa3"]["certified"] <= cert["kappa3"]["sampled"]
    assert cert["eps_bar"] == min(cert["eps_bar1"], cert["eps_bar2"])
    v = cert["validation"]
    assert v["vertices"] == {"total": 64, "simulated": 64, "selection": "all"}
    # 64 vertices, actual, nominal, 2 random plants, the 4 worst cases of the bounds and 8
    # starts on the boundary of the level set
    assert v["within_eps"] and v["runs"] == 66 + 2 + 4 + 8 and v["starts"] == 8
    assert v["max_steady_state_error"] < 0.1
    boundary = [r for r in v["runs_detail"] if r["label"].startswith("boundary start")]
    assert len(boundary) == 8 and all(r["steady_state_error"] is not None for r in boundary)
    assert v["mu"] == cert["mu_star"] and all(c["holds"] for c in v["against_certificates"])
    q = cert["mu_query"]
    assert q["mu"] == 1e-3 and q["validation"]["mu"] == 1e-3 and q["certified_for_eps"]
    assert q["eps_guaranteed"]["sharp"] < 1e-3 * q["eps_guaranteed"]["theorem2"]
    assert q["eps_guaranteed"]["sharp"] < 1e-3
    assert "certified by sharp" in out and "Theorems" in out
    audit = {i["name"]: i["valid"] for i in cert["paper_audit"]["items"]}
    assert audit["kappa1"] is True and audit["kappa2"] is False and audit["kappa3"] is False
    assert len(cert["level_set"]["delta_eta"]) > 0 and cert["theta_names"][0] == "a1"
    assert len(cert["kappa2"]["worst_case"]["e"]) == 4
    # the proof file beside the certificate
    assert cert["proof"]["file"] == "cert.proof.npz"
    assert (paper_tune["dir"] / "cert.proof.npz").is_file()


@pytest.mark.slow
def test_tune_full_form_by_theorem1(tmp_path, capsys):
    from conftest import paper_problem_file

    path = tmp_path / "cert.json"
    # the paper's problem file with small budgets of the matrix constants
    problem = paper_problem_file(tmp_path / "paper.toml", kappa1_boxes=20_000,
                                 norm_boxes=20_000, kappa3_boxes=60_000)
    code, out, _ = run(["tune", "--problem", str(problem), "--form", "full", "--kappa2-boxes",
                        "20000", "--samples", "5000", "--no-validate", "--json", str(path)],
                       capsys)
    assert code == 0 and "Theorem 1" in out
    cert = json.loads(path.read_text())
    assert cert["controller"] == "full" and cert["theorem"] == "Theorem 1"
    assert cert["alpha"]["alpha"] > 0 and cert["paper_audit"] is None
    for k in ("kappa1", "kappa2"):
        assert cert[k]["certified"] is not None and cert[k]["certified"] >= cert[k]["sampled"]
    assert cert["kappa3"]["certified"] is not None
    assert cert["kappa3"]["certified"] <= cert["kappa3"]["sampled"]
    # Theorem 1's weighted V certifies a far larger mu* than Theorem 2 (2.9e-5 with 200000
    # kappa2 boxes): what this budget reaches (measured: mu* = 1.0702e-3, alpha = 0.01778)
    assert cert["certified"] is True and cert["status"] == "certified", cert["verdict"]
    assert cert["mu_star"] >= 1.05e-3
    assert cert["alpha"]["alpha"] == pytest.approx(0.01778279410038923, rel=1e-9)


# ------------------------------------------------------------------------------ refusals
def _one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in err, err
    return lines[0]


@pytest.mark.slow
def test_a_design_beyond_the_realisable_bandwidth_is_not_certified(tmp_path, capsys):
    from dob_design.settings import SMALL

    from conftest import paper_problem_file

    cert, report = tmp_path / "cert.json", tmp_path / "report"
    # the paper's problem file with the budgets of Settings.small() (a few seconds), the weight
    # its search chooses (no search), one IPOPT start per kappa2 search and a realisable
    # bandwidth below what its design needs (Gamma/mu* = 923 rad/s at eps = 0.1); the sharp
    # theorem alone (the design's theorem with every theorem at these budgets)
    problem = paper_problem_file(tmp_path / "paper.toml", **SMALL, weight=0.125,
                                 kappa2_starts=1, K_starts=1, max_bandwidth=100.0)
    code, out, err = run(["tune", "--problem", str(problem), "--theorem", "sharp",
                          "--no-validate", "--no-implementation", "--json", str(cert),
                          "--report", str(report)], capsys)
    line = _one_line(err)
    assert code == 1 and line.startswith("dob-design: not realisable: ")
    # the mu* found is named, with the bandwidth it would need and the setting it exceeds
    m = re.search(r"mu\* = ([0-9.]+(?:e[-+]?[0-9]+)?).*Gamma/mu\* = ([0-9.]+(?:e[-+]?[0-9]+)?)"
                  r" rad/s above the realisable 100 rad/s", line)
    assert m, line
    mu_star, bandwidth = float(m.group(1)), float(m.group(2))
    assert 0 < mu_star and bandwidth > 100.0
    assert bandwidth == pytest.approx(170.0 / mu_star, rel=5e-3)  # printed to 3-4 digits
    # the run happened: its certificate is written and says why it certifies nothing
    data = json.loads(cert.read_text())
    assert data["status"] == "not realisable" and data["certified"] is False
    assert data["mu_star"] is None and (report / "tuning-report.html").exists()
    assert data["reproducibility"]["max_bandwidth"] == 100.0
    assert data["mu_star_found"] == pytest.approx(mu_star, rel=1e-3)


@pytest.fixture
def fast_clock(monkeypatch):
    """A clock that advances 1000 s per reading: the wall-clock cap is passed at its first
    check, whatever the speed of the machine (the test does not depend on timing)."""
    import itertools

    import dob_design.budget

    ticks = itertools.count()
    monkeypatch.setattr(dob_design.budget, "clock", lambda: 1000.0 * next(ticks))


def test_the_wall_clock_cap_stops_the_run_with_exit_3(tmp_path, capsys, fast_clock):
    cert, report = tmp_path / "cert.json", tmp_path / "report"
    code, out, err = run(["tune", "--time-budget", "0.5", "--json", str(cert), "--report",
                          str(report)], capsys)
    line = _one_line(err)
    assert code == 3 and "stopped at the wall-clock cap of 0.5 s" in line
    assert not cert.exists() and not report.exists()
    assert list(tmp_path.iterdir()) == []


def test_tune_json_into_a_directory_is_refused_before_any_work(tmp_path, capsys, monkeypatch):
    import dob_design.certificate

    def no_work(*args, **kwargs):
        raise AssertionError("certify was called")

    monkeypatch.setattr(dob_design.certificate, "certify", no_work)
    target = tmp_path / "existing"
    target.mkdir()
    code, out, err = run(["tune", "--json", str(target)], capsys)
    line = _one_line(err)
    assert code == 2 and line.startswith("dob-design: error: --json: ") and "is a directory" in line
    assert list(tmp_path.iterdir()) == [target] and list(target.iterdir()) == []


@pytest.mark.parametrize("option, value", [("--kappa2-boxes", "0"), ("--kappa2-boxes", "-5"),
                                           ("--time-budget", "0"), ("--time-budget", "-1"),
                                           ("--samples", "10")])
def test_bad_budgets_are_one_line_naming_the_option(option, value, tmp_path, capsys):
    path = tmp_path / "x.json"
    code, _, err = run(["tune", option, value, "--json", str(path)], capsys)
    line = _one_line(err)
    assert code == 2 and option in line
    assert not path.exists()


# ------------------------------------------------------------------ reading certificates
def _write(path, data):
    path.write_text(json.dumps(data))
    return path


@pytest.mark.parametrize("path", [("kappa1",), ("status",), ("kappa2", "certified"),
                                  ("problem", "name"), ("reproducibility", "seed")])
def test_report_refuses_a_certificate_with_a_key_removed(path, fresh_certificate, tmp_path,
                                                         capsys):
    data = json.loads(json.dumps(fresh_certificate))
    parent = data
    for key in path[:-1]:
        parent = parent[key]
    del parent[path[-1]]
    cert, out = _write(tmp_path / "cert.json", data), tmp_path / "out"
    code, _, err = run(["report", str(cert), "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and line.startswith("dob-design: error: CERTIFICATE: ")
    assert f"{'.'.join(path)}: missing" in line and str(cert) in line
    assert not out.exists()


def test_report_refuses_the_old_schema(fresh_certificate, tmp_path, capsys):
    data = json.loads(json.dumps(fresh_certificate))
    data["schema"] = "dob-design certificate 1"
    cert, out = _write(tmp_path / "cert.json", data), tmp_path / "out"
    code, _, err = run(["report", str(cert), "--out", str(out)], capsys)
    line = _one_line(err)
    assert code == 2 and "CERTIFICATE" in line and "'dob-design certificate 1'" in line
    assert not out.exists()
    # and the stale hand-made fixture of schema 1 that tests used to render
    old = {"schema": "dob-design certificate 1", "certified": True, "mu_star": 1e-5}
    code, _, err = run(["report", str(_write(tmp_path / "old.json", old)), "--out", str(out)],
                       capsys)
    assert code == 2 and "certificate 1" in _one_line(err) and not out.exists()


def test_report_refuses_what_is_not_a_certificate(tmp_path, capsys):
    out = tmp_path / "out"
    for text in ("[1, 2]", '{"schema": "something else"}', "{not json"):
        path = tmp_path / "x.json"
        path.write_text(text)
        code, _, err = run(["report", str(path), "--out", str(out)], capsys)
        assert code == 2 and "CERTIFICATE" in _one_line(err)
    assert not out.exists()


def test_json_inside_an_existing_report_directory_is_accepted(tmp_path, capsys, fast_clock):
    """--json DIR/cert.json --report DIR with DIR present passes the checks (the run then
    stops at the wall-clock cap: exit 3, nothing written)."""
    out_dir = tmp_path / "out"
    out_dir.mkdir()
    code, _, err = run(["tune", "--time-budget", "0.5", "--json", str(out_dir / "cert.json"),
                        "--report", str(out_dir)], capsys)
    assert code == 3 and "wall-clock cap" in _one_line(err)
    assert list(out_dir.iterdir()) == []
