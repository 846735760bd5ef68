"""The compiled evaluators: private per-user cache, reported compile failures, and the same
handling of undefined values (NaN) on the generated-C and numpy paths."""

import os
import stat

import casadi as ca
import numpy as np
import pytest

from dob_design.rigorous import compiled
from dob_design.rigorous.affine import AffineFunction, box_form_inputs
from dob_design.bounds.kappa2 import evaluator_note

SOURCE = "double dob_test_{tag}(double x) {{ return x + {k}; }}\n"


@pytest.fixture
def cache(tmp_path, monkeypatch):
    d = tmp_path / "cc"
    monkeypatch.setenv("DOB_DESIGN_CACHE", str(d))
    monkeypatch.delenv("DOB_DESIGN_NO_CC", raising=False)
    return d


def _source(tag, k=1):
    return SOURCE.format(tag=tag, k=k)


def _libraries(cache):
    """The libraries in the cache (beside them: their build locks)."""
    return sorted(n for n in os.listdir(cache) if n.endswith(".so"))


def test_cache_is_private_and_keyed_by_content(cache):
    lib = compiled.build_library(_source("a"), "dob_test_a")
    assert lib is not None and compiled.BUILD_LOG["dob_test_a"] == "compiled"
    st = os.stat(cache)
    assert stat.S_IMODE(st.st_mode) == 0o700 and st.st_uid == os.getuid()
    names = _libraries(cache)
    assert len(names) == 1 and names[0].startswith("dob_test_a_") and names[0].endswith(".so")
    # another source, and the same source under other flags, get other files
    compiled.build_library(_source("a", 2), "dob_test_a")
    assert len(_libraries(cache)) == 2


def test_flags_are_part_of_the_key(cache, monkeypatch):
    compiled.build_library(_source("f"), "dob_test_f")
    monkeypatch.setattr(compiled, "CFLAGS", compiled.CFLAGS + ["-DDOB_TEST_FLAG"])
    compiled.build_library(_source("f"), "dob_test_f")
    assert len(_libraries(cache)) == 2


@pytest.mark.parametrize("mode", [0o777, 0o755, 0o770])
def test_open_cache_directory_is_refused(cache, mode):
    cache.mkdir(mode=0o700)
    os.chmod(cache, mode)
    lib = compiled.build_library(_source(f"m{mode:o}"), f"dob_test_m{mode:o}")
    assert lib is None
    assert "not private" in compiled.BUILD_LOG[f"dob_test_m{mode:o}"] or \
        "mode" in compiled.BUILD_LOG[f"dob_test_m{mode:o}"]


def test_symlinked_cache_directory_is_refused(tmp_path, monkeypatch):
    real = tmp_path / "real"
    real.mkdir(mode=0o700)
    link = tmp_path / "link"
    link.symlink_to(real)
    monkeypatch.setenv("DOB_DESIGN_CACHE", str(link))
    assert compiled.build_library(_source("s"), "dob_test_s") is None
    assert "symbolic link" in compiled.BUILD_LOG["dob_test_s"]


def test_planted_library_with_open_mode_is_not_loaded(cache):
    compiled.build_library(_source("p"), "dob_test_p")
    (so,) = [cache / n for n in _libraries(cache)]
    os.chmod(so, 0o777)
    compiled.LOADED.clear()
    assert compiled.build_library(_source("p"), "dob_test_p") is None
    assert "mode" in compiled.BUILD_LOG["dob_test_p"]


def test_processes_that_need_one_library_at_once_build_it_once(cache, tmp_path, monkeypatch):
    """Two processes ask for the same new library at the same moment, through a compiler that
    takes a second: one compiles it, the other waits on its build lock and loads it."""
    import multiprocessing
    import shutil

    gcc = shutil.which("gcc") or shutil.which("cc")
    if gcc is None and not os.environ.get("CI"):
        pytest.skip("no C compiler")
    slow = tmp_path / "slow-cc"
    slow.write_text(f"#!/bin/sh\nsleep 1\nexec {gcc} \"$@\"\n")
    slow.chmod(0o700)
    monkeypatch.setenv("CC", str(slow))
    source = _source("lock")

    def build(queue):
        compiled.build_library(source, "dob_test_lock")
        queue.put(compiled.BUILD_LOG["dob_test_lock"])

    ctx = multiprocessing.get_context("fork")
    queue = ctx.Queue()
    procs = [ctx.Process(target=build, args=(queue,)) for _ in range(2)]
    for p in procs:
        p.start()
    for p in procs:
        p.join(60)
    assert sorted(queue.get(timeout=5) for _ in procs) == ["cached", "compiled"]
    assert len(_libraries(cache)) == 1


def test_compile_failure_is_reported(cache):
    assert compiled.build_library("this is not C;\n", "dob_test_bad") is None
    msg = compiled.BUILD_LOG["dob_test_bad"]
    assert msg.startswith("numpy fallback: compile failed")
    assert "compile failed" in evaluator_note(False)
    assert evaluator_note(True) == "generated C"


def test_no_compiler_is_reported(cache, monkeypatch):
    monkeypatch.setenv("DOB_DESIGN_NO_CC", "1")
    assert compiled.build_library(_source("n"), "dob_test_n") is None
    assert "no C compiler" in compiled.BUILD_LOG["dob_test_n"]


def test_undefined_values_are_unbounded_on_both_paths():
    """sqrt and 1/x of a box that reaches below zero: no NaN leaves either evaluator path, the
    form of such a box is 0 +- inf on both, and defined boxes agree."""
    x = ca.SX.sym("x", 2)
    f = ca.Function("nan_paths", [x], [ca.vertcat(ca.sqrt(x[0]) * x[1], 1 / x[0], x[0] * x[1])])
    af = AffineFunction(f)
    assert af.compiled  # CI has a C compiler: the generated-C path must be exercised
    L = np.array([[-1.0, 0.5], [0.0, 0.0]])
    H = np.array([[1.0, 1.0], [1.0, 1.0]])
    C, R = box_form_inputs(L, H)
    c_c, lin_c, e_c = af.forms(C, R)
    c_n, lin_n, e_n = af.forms(C, R, numpy=True)
    for a in (c_c, lin_c, e_c):
        assert not np.isnan(a).any()
    assert np.isinf(e_c[:2, 0]).all() and np.isinf(e_n[:2, 0]).all()
    assert (c_c[:2, 0] == 0).all() and (lin_c[:2, :, 0] == 0).all()
    np.testing.assert_allclose(c_c, c_n, rtol=1e-14, atol=0)
    np.testing.assert_allclose(e_c, e_n, rtol=1e-10, atol=1e-300)


# Large generated sources are built at -O0 (rigorous/compiled.py, LARGE_SOURCE): the forms are
# the numpy implementation's at either optimisation level, and the level is part of the key.
def test_large_sources_at_O0_give_the_numpy_forms(cache, monkeypatch):
    x = ca.SX.sym("x", 3)
    f = ca.Function("o0_check", [x], [ca.vertcat(ca.sin(x[0]) * x[1] ** 2 / (2 + ca.cos(x[2])),
                                                 ca.sqrt(1 + x[0] ** 2) - x[1] * x[2])])
    rng = np.random.default_rng(4)
    C, R = box_form_inputs(*np.sort(rng.uniform(-1, 1, (2, 3, 64)), axis=0))
    ref = AffineFunction(f, use_c=False).forms(C, R)
    assert [compiled.flags_for("x" * n)[0] for n in (10, 200_001, 1_000_001)] == \
        ["-O2", "-O1", "-O0"]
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
    assert len(_libraries(cache)) == 2   # -O0 and -O2 builds are cached apart
