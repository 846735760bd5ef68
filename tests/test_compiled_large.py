"""Large generated sources are built at -O0 (rigorous/compiled.py, LARGE_SOURCE): the forms are
the numpy implementation's at either optimisation level, and the level is part of the key."""

import os

import casadi as ca
import numpy as np
import pytest

from dob_design.rigorous import compiled
from dob_design.rigorous.affine import AffineFunction, box_form_inputs


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cc"
    monkeypatch.setenv("DOB_DESIGN_CACHE", str(d))
    monkeypatch.delenv("DOB_DESIGN_NO_CC", raising=False)
    return d


def test_large_sources_at_O0_give_the_numpy_forms(cache, monkeypatch):
    x = ca.SX.sym("x", 3)
    f = ca.Function("o0_check", [x], [ca.vertcat(ca.sin(x[0]) * x[1] ** 2 / (2 + ca.cos(x[2])),
                                                 ca.sqrt(1 + x[0] ** 2) - x[1] * x[2])])
    rng = np.random.default_rng(4)
    C, R = box_form_inputs(*np.sort(rng.uniform(-1, 1, (2, 3, 64)), axis=0))
    ref = AffineFunction(f, use_c=False).forms(C, R)
    monkeypatch.setattr(compiled, "LARGE_SOURCE", 0)
    assert compiled.flags_for("x")[0] == "-O0"
    aa = AffineFunction(f)
    if not aa.compiled and not os.environ.get("CI"):   # CI has a compiler: fail there
        pytest.skip(f"no C compiler: {compiled.BUILD_LOG.get('aa_o0_check')}")
    assert aa.compiled, compiled.BUILD_LOG.get("aa_o0_check")
    for a, b in zip(aa.forms(C, R), ref):
        assert np.allclose(a, b, rtol=1e-13, atol=1e-15)
    monkeypatch.setattr(compiled, "LARGE_SOURCE", 10**12)
    assert AffineFunction(f).compiled
    assert len(os.listdir(cache)) == 2   # -O0 and -O2 builds are cached apart
