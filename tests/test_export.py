"""The exported controller step: C99 (CasADi code generation) and plain Python."""

from __future__ import annotations

import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from dob_design.cli import main
from dob_design.implementation.export import FILES, check_export, export_controller
from dob_design.implementation.step import step_function
from dob_design.problem import paper_problem

CC = shutil.which("cc") or shutil.which("gcc")
# a C compiler is part of CI's machine (CI=1): there a missing one fails instead of skipping
needs_cc = pytest.mark.skipif(CC is None and not os.environ.get("CI"),
                              reason="no C compiler on this system")
MU, RATE, LIMITS = 0.54, 1000.0, [150.0, 60.0]


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    out = tmp_path_factory.mktemp("ctrl")
    export_controller(paper_problem(), MU, RATE, out, limits=LIMITS)
    return out


def test_step_is_euler_of_the_continuous_law():
    """Unsaturated, tau is the simplified DOB's torque (22) of controller.py and xi_next - xi is
    T times its xi' (21): forward Euler of the law the certificate is about."""
    p = paper_problem(implementation=None)
    T = 1e-3
    f = step_function(p, MU, T)
    loop = p.closed_loop(p.controller("dob", mu=MU))
    rng = np.random.default_rng(5)
    for _ in range(20):
        t = rng.uniform(0, 40)
        x = np.concatenate([rng.uniform(-3, 3, 2), rng.normal(size=2), 10 * rng.normal(size=2)])
        qr, dqr, ddqr = p.reference(t)[:3]
        tau, xin = (np.array(v).ravel() for v in f(x[4:], x[:2], x[2:4], qr, dqr, ddqr))
        tau_law = np.array(loop.outputs(t, x, p.model.theta_actual)[2]).ravel()
        xdot = np.array(loop.rhs(t, x, p.model.theta_actual)).ravel()[4:]
        np.testing.assert_allclose(tau, tau_law, rtol=1e-10, atol=1e-9)
        np.testing.assert_allclose((xin - x[4:]) / T, xdot, rtol=1e-8, atol=1e-6)


def test_saturated_step_clips_and_feeds_the_applied_torque(exported):
    p = paper_problem()
    f = step_function(p, MU, 1e-3, [1.0, 1.0])
    g = step_function(p, MU, 1e-3)
    args = (np.array([50.0, -50.0]), np.array([0.1, 0.2]), np.zeros(2), np.zeros(2),
            np.zeros(2), np.zeros(2))
    tau, xin = (np.array(v).ravel() for v in f(*args))
    tau_free, xin_free = (np.array(v).ravel() for v in g(*args))
    np.testing.assert_array_equal(tau, np.clip(tau_free, -1, 1))
    M = np.array(p.model.M(args[1], p.model.theta_nominal))
    np.testing.assert_allclose(xin - xin_free, 1e-3 / MU * 170 * np.linalg.solve(M, tau - tau_free),
                               rtol=1e-12, atol=1e-9)


def test_files_and_a_numpy_only_python_module(exported):
    for name in FILES:
        assert (exported / name).is_file()
    src = (exported / "dob_controller.py").read_text()
    imports = {line.split()[1] for line in src.splitlines() if line.startswith(("import ",
                                                                               "from "))}
    assert imports == {"math", "numpy"}
    c = (exported / "dob_step.c").read_text() + (exported / "dob_controller.c").read_text()
    assert "malloc" not in c and "#include <math.h>" in c
    assert "dob_controller_step(const double xi[DOB_N]" in (exported / "dob_controller.h"
                                                            ).read_text()


@needs_cc
def test_c99_compiles_without_warnings(exported, tmp_path):
    for src in exported.glob("*.c"):
        r = subprocess.run([CC, "-std=c99", "-Wall", "-Werror", "-c", str(src), "-o",
                            str(tmp_path / (src.stem + ".o"))], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr


@needs_cc
def test_check_compares_c_and_python(exported):
    res = check_export(paper_problem(), exported, MU, RATE, limits=LIMITS, points=100,
                       t_final=0.5)
    assert res["passed"], res
    assert res["max_relative_difference_c"] <= 1e-12
    assert res["max_relative_difference_python"] <= 1e-12
    assert res["closed_loop_max_difference"] <= 1e-9
    assert res["example_output"].startswith("tau[0] = ")


@needs_cc
def test_check_fails_on_a_changed_step(exported, tmp_path):
    bad = tmp_path / "bad"
    shutil.copytree(exported, bad)
    src = (bad / "dob_step.c").read_text()
    # change the nominal a1 = 15 in the generated code: the check must see it
    assert "=15.;" in src
    (bad / "dob_step.c").write_text(src.replace("=15.;", "=15.000001;", 1))
    res = check_export(paper_problem(), bad, MU, RATE, limits=LIMITS, points=20, t_final=0.2)
    assert not res["passed"] and res["max_relative_difference_c"] > 1e-9


@needs_cc
def test_export_command_check_leaves_the_cwd_alone(tmp_path, monkeypatch, capsys):
    cert = Path(__file__).parent / "data" / "example_certificate.json"
    monkeypatch.chdir(tmp_path)
    code = main(["export", str(cert), "--out", "ctrl", "--check"])
    out = capsys.readouterr().out
    assert code == 0 and "passed" in out, out
    assert sorted(p.name for p in tmp_path.iterdir()) == ["ctrl"]
    assert sorted(p.name for p in (tmp_path / "ctrl").iterdir()) == sorted(FILES)


def test_export_errors_are_one_line(tmp_path, capsys):
    cert = Path(__file__).parent / "data" / "example_certificate.json"
    (tmp_path / "file").write_text("x")
    assert main(["export", str(cert), "--out", str(tmp_path / "file")]) == 2
    assert main(["export", str(cert), "--out", str(tmp_path / "c"), "--mu", "-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 2 and all(e.startswith("dob-design: error: --") for e in err)
