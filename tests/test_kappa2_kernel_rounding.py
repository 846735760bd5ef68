"""The C vertex kernel k2_vertex_bound at its largest box dimension (d = 12, 4,096 corners in
Gray-code order), fed hand-made affine forms, against exact (mpmath) values of the quantity it
bounds at seeded corners and interior points: ||c_v + L_v eps + r|| + K_v sqrt(wc + gw . eps)
(|r| <= e_v, K_v = c_MM ||D_v||), including forms whose centre dominates the slopes (the
corner sums' rounding) and a tangent term larger than the rest."""

import ctypes

import mpmath
import numpy as np
import pytest

from dob_design.bounds.kappa2_kernel import C_BOUND
from dob_design.rigorous.compiled import DOUBLE_P as _dp
from dob_design.rigorous.compiled import INT_P as _ip
from dob_design.rigorous.compiled import as_double_p as _ptr
from dob_design.rigorous.compiled import build_library

mpmath.mp.prec = 160
MP = mpmath.mpf


def _kernel():
    lib = build_library(C_BOUND, "k2_bound_rounding_test")
    if lib is None:
        pytest.fail("no C compiler: the kernel must be tested")
    fn = lib.k2_vertex_bound
    fn.restype = None
    fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp] * 5 + [ctypes.c_double]
                   + [_dp] * 5 + [ctypes.c_int, _ip, _ip, _dp, _dp, _ip])
    return fn


def _tree(V):
    # the prefix tree of the vertices for p = 1: root, then one node per vertex
    nv = V.shape[1]
    par = np.zeros(1 + nv, dtype=np.int32)
    lev = np.array([-1] + [0] * nv, dtype=np.int32)
    X = np.concatenate([[0.0], V[0]])
    return par, lev, X, np.abs(X), np.arange(1, 1 + nv, dtype=np.int32)


@pytest.mark.parametrize("case", ["centre", "tangent", "random"])
def test_vertex_kernel_bounds_exact_values_at_d12(case):
    rng = np.random.default_rng({"centre": 1, "tangent": 2, "random": 3}[case])
    n, p, d, N = 2, 1, 12, 3
    V = np.array([[-0.3, 0.3]])
    nv = V.shape[1]
    m, md = n * (p + 1), n * n * (p + 1)
    forms = np.zeros((N, m, d + 2))
    forms[:, :, 0] = rng.normal(size=(N, m)) * (1e3 if case == "centre" else 1.0)
    forms[:, :, 1:d + 1] = rng.normal(size=(N, m, d)) * (1e-3 if case == "centre" else 0.1)
    forms[:, :, d + 1] = np.abs(rng.normal(size=(N, m))) * 1e-9
    dforms = np.zeros((N, md, d + 2))
    dforms[:, :, 0] = rng.normal(size=(N, md))          # D: constant over the box
    cMM = 1.7
    wc = np.full(N, 1e-3 if case == "tangent" else 0.5)
    gw = rng.normal(size=(N, d)) * (1.0 if case == "tangent" else 0.01)
    whi = wc + np.abs(gw).sum(axis=1)
    KH = np.full(N, np.inf)
    ub = np.empty(N)
    sc = np.empty((N, d))
    par, lev, X, AX, leaf = _tree(V)
    _kernel()(N, n, p, d, nv, _ptr(forms), _ptr(dforms), _ptr(V), _ptr(np.abs(V)), _ptr(KH), cMM,
              _ptr(wc), _ptr(gw), _ptr(whi), _ptr(ub), _ptr(sc), par.size, par.ctypes.data_as(_ip),
              lev.ctypes.data_as(_ip), _ptr(X), _ptr(AX), leaf.ctypes.data_as(_ip))
    assert np.all(np.isfinite(ub))
    corners = [np.array([(k >> j) & 1 for j in range(d)]) * 2.0 - 1.0 for k in
               rng.choice(1 << d, 200, replace=False)]
    inner = [rng.uniform(-1, 1, d) for _ in range(40)]
    for k in range(N):
        f = forms[k]
        for v in range(nv):
            x = MP(float(V[0, v]))
            c = [MP(float(f[i, 0])) + x * MP(float(f[n + i, 0])) for i in range(n)]
            L = [[MP(float(f[i, 1 + j])) + x * MP(float(f[n + i, 1 + j])) for j in range(d)]
                 for i in range(n)]
            e = [MP(float(f[i, d + 1])) + abs(x) * MP(float(f[n + i, d + 1])) for i in range(n)]
            Dm = [[MP(float(dforms[k, jj * n + ii, 0])) + x * MP(float(dforms[k, n * n + jj * n + ii, 0]))
                   for jj in range(n)] for ii in range(n)]
            Kex = MP(cMM) * mpmath.sqrt(max(mpmath.eig(mpmath.matrix(Dm).T * mpmath.matrix(Dm))[0]).real)
            for eps in corners + inner:
                u = [c[i] + mpmath.fsum(L[i][j] * MP(float(eps[j])) for j in range(d)) for i in range(n)]
                u = [ui + (e[i] if ui >= 0 else -e[i]) for i, ui in enumerate(u)]
                w = MP(float(wc[k])) + mpmath.fsum(MP(float(gw[k, j])) * MP(float(eps[j]))
                                                   for j in range(d))
                val = mpmath.sqrt(mpmath.fsum(t * t for t in u)) + Kex * mpmath.sqrt(max(w, 0))
                assert MP(float(ub[k])) >= val, (k, v)
