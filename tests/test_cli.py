"""The command line: outputs, JSON, and one-line errors with exit code 2 and nothing written."""

import json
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
    for key in ("controller", "plant", "disturbance", "mu", "gamma", "t_final", "max_error",
                "steady_state_error", "max_estimation_error", "max_torque", "integrator"):
        assert key in data
    assert data["steady_state_error"] < 1e-4 and data["integrator"]["nsteps"] > 0


@pytest.mark.parametrize("args, field", [
    (["simulate", "--mu", "0"], "mu"),
    (["simulate", "--mu", "-1e-3"], "mu"),
    (["simulate", "--gamma", "-5"], "gamma"),
    (["simulate", "--controller", "pid"], "--controller"),
    (["simulate", "--plant", "1,2,3"], "plant"),
    (["simulate", "--t-final", "-2"], "t_final"),
    (["tune", "--eps", "0"], "eps"),
    (["tune", "--eps", "-0.1"], "eps"),
    (["tune", "--gamma", "0"], "gamma"),
    (["tune", "--mu", "-1"], "mu"),
    (["tune", "--controller", "half"], "--controller"),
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
def test_tune_writes_a_certificate(tmp_path, capsys):
    path = tmp_path / "cert.json"
    code, out, _ = run(["tune", "--eps", "0.1", "--time-budget", "3", "--samples", "5000",
                        "--mu", "1e-3", "--json", str(path)], capsys)
    assert code == 0 and "Paper audit" in out
    cert = json.loads(path.read_text())
    assert cert["certified"] is True and cert["mu_star"] > 0
    for k in ("kappa1", "kappa2", "kappa3"):
        assert cert[k]["certified"] is not None
    assert cert["kappa1"]["certified"] >= cert["kappa1"]["sampled"]
    assert cert["kappa2"]["certified"] >= cert["kappa2"]["sampled"]
    assert cert["kappa3"]["certified"] <= cert["kappa3"]["sampled"]
    assert cert["eps_bar"] == min(cert["eps_bar1"], cert["eps_bar2"])
    v = cert["validation"]
    assert v["vertices"] == {"total": 64, "simulated": 64, "selection": "all"}
    # 64 vertices, actual, nominal, 16 random plants and the 4 worst cases of the bounds
    assert v["within_eps"] and v["runs"] == 66 + 16 + 4 and v["max_steady_state_error"] < 0.1
    assert cert["mu_query"]["mu"] == 1e-3
    audit = {i["name"]: i["valid"] for i in cert["paper_audit"]["items"]}
    assert audit["kappa1"] is True and audit["kappa2"] is False and audit["kappa3"] is False
    assert len(cert["level_set"]["delta_eta"]) > 0 and cert["theta_names"][0] == "a1"
    assert len(cert["kappa2"]["worst_case"]["e"]) == 4


@pytest.mark.slow
def test_tune_full_form_by_theorem1(tmp_path, capsys):
    path = tmp_path / "cert.json"
    code, out, _ = run(["tune", "--controller", "full", "--time-budget", "6", "--samples",
                        "5000", "--no-validate", "--json", str(path)], capsys)
    assert code == 0 and "Theorem 1" in out
    cert = json.loads(path.read_text())
    assert cert["controller"] == "full" and cert["theorem"] == "Theorem 1"
    assert cert["alpha"]["alpha"] > 0 and cert["paper_audit"] is None
    for k in ("kappa1", "kappa2"):
        assert cert[k]["certified"] is None or cert[k]["certified"] >= cert[k]["sampled"]
    assert cert["kappa3"]["certified"] is None or cert["kappa3"]["certified"] <= cert["kappa3"]["sampled"]
    if cert["certified"]:
        assert cert["mu_star"] > 1e-4  # Theorem 1's weighted V certifies a far larger mu*
