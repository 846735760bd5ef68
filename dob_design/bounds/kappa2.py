"""kappa2 = max ||d/dt eta*|| over one period, Omega_l and the parameter box (Theorem 2).

Sampled by seeded vectorised sampling biased to the boundary V = l and the box vertices, then
multi-start IPOPT; certified by branch and bound over (t, e) with affine arithmetic (first-order
Taylor forms with rigorous remainders) of the structured objective below, evaluated by C code
generated from the CasADi instruction lists and compiled at run time (numpy fallback).
"""

from __future__ import annotations

import ctypes
import hashlib
import itertools
import math
import os
import shutil
import subprocess
import tempfile
import time

import casadi as ca
import numpy as np

from ..errors import InputError
from ..lyapunov import ErrorLyapunov
from ..quasi_steady_state import QuasiSteadyState
from ..signals import PERIOD_MARGIN
from .branch_and_bound import maximize
from .arrays import _batched, _mapped, _stack
from .constants import MARGIN, Bound
from .interval import _OP_NAMES, CentredForm, IntervalFunction

__all__ = ["kappa2_bound"]

# ----------------------------------------------------------------------------------------------
# Affine arithmetic (first-order Taylor forms with a rigorous remainder) over SX instruction lists
# ----------------------------------------------------------------------------------------------
#
# Over a box y = c + diag(r) eps, eps in [-1, 1]^d, every intermediate x of the straight-line code
# is enclosed by a form  x in x0 + sum_j x_j eps_j + [-xe, xe]  (xe >= 0), valid for every point of
# the box (the same eps for all intermediates, so correlations through the inputs are kept).
# Products and nonlinear functions push their second-order terms into xe (Lagrange remainders),
# so on small boxes the linear part is the exact first-order expansion and xe = O(r^2).
#
# Soundness model (as in interval.py): IEEE double with round-to-nearest, no FMA contraction.
# Every operation adds a bound of its own rounding error to xe: a result of k correctly rounded
# operations errs by at most k 2^-53 relative per term, covered by the 2^-52 / 2^-50 multiples of
# the magnitudes below; nonnegative sums of a few dozen terms are rounded up by the factor
# (1 + 2^-46) plus 1e-300 (absolute, subnormal range).  libm sin/cos are assumed accurate to a
# relative 4e-15 plus 1e-300 (the margin interval.py uses).  Overflow or an undefined operation
# (division by a form containing zero, sqrt of a negative range) makes xe infinite or NaN; the
# bound of that box is then +inf (nothing certified there).

_U2 = 2.0**-52
_U8 = 2.0**-50
_RU = 1.0 + 2.0**-46
_TA = 1e-300
_LREL = 4e-15
_LABS = 1e-300

#: CasADi op codes the affine evaluator translates.
_AA_OPS = {ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST, ca.OP_ASSIGN, ca.OP_ADD, ca.OP_SUB,
           ca.OP_MUL, ca.OP_DIV, ca.OP_NEG, ca.OP_TWICE, ca.OP_SQ, ca.OP_INV, ca.OP_SIN,
           ca.OP_COS, ca.OP_SQRT}


def _ru(x):
    return x * _RU + _TA


def _aa_add(a, b):
    c = a[0] + b[0]
    lin = a[1] + b[1]
    e = _ru(a[2] + b[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_sub(a, b):
    c = a[0] - b[0]
    lin = a[1] - b[1]
    e = _ru(a[2] + b[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_neg(a):
    return -a[0], -a[1], a[2]


def _aa_twice(a):
    return 2.0 * a[0], 2.0 * a[1], 2.0 * a[2]


def _aa_mulc(a, k):
    c = a[0] * k
    lin = a[1] * k
    e = _ru(abs(k) * a[2] + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_divc(a, k):
    c = a[0] / k
    lin = a[1] / k
    e = _ru(a[2] / abs(k) + _U2 * (np.abs(c) + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_mul(a, b):
    sa = np.abs(a[1]).sum(axis=0)
    sb = np.abs(b[1]).sum(axis=0)
    aa, ab = np.abs(a[0]), np.abs(b[0])
    c = a[0] * b[0]
    lin = a[0] * b[1] + b[0] * a[1]
    e = _ru(aa * b[2] + ab * a[2] + (sa + a[2]) * (sb + b[2])
            + _U2 * (np.abs(c) + aa * sb + ab * sa))
    return c, lin, e


def _aa_sq(a):
    R = np.abs(a[1]).sum(axis=0) + a[2]
    h = 0.5 * R * R
    c = a[0] * a[0] + h
    lin = (2.0 * a[0]) * a[1]
    e = _ru(2.0 * np.abs(a[0]) * a[2] + h + _U2 * (np.abs(c) + h + np.abs(lin).sum(axis=0)))
    return c, lin, e


def _aa_inv(a):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    m = np.abs(x0) - R
    m = m - np.abs(m) * _U8 - _TA  # rounded down: min |x| over the form
    bad = ~(m > 0)
    s = 1.0 / x0
    k = -(s * s)
    rem = _ru(R * R / (x0 * x0 * np.where(bad, 1.0, m)))
    remh = 0.5 * rem
    c = s + np.sign(x0) * remh
    lin = k * a[1]
    ak = np.abs(k)
    e = _ru(ak * a[2] + remh + _U8 * (np.abs(s) + np.abs(c) + remh + ak * (sa + a[2])))
    e = np.where(bad, np.inf, e)
    return c, lin, e


def _aa_sqrt(a):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    m = x0 - R
    m = m - np.abs(m) * _U8 - _TA
    bad = ~(m > 0)
    s = np.sqrt(np.where(bad, 1.0, x0))
    k = 0.5 / s
    # sqrt(x) = sqrt(x0) + (x - x0) / (2 sqrt(x0)) - (x - x0)^2 / (8 xi^1.5), xi >= m
    mm = np.where(bad, 1.0, m)
    rem = _ru(R * R / (8.0 * mm * np.sqrt(mm)))
    remh = 0.5 * rem
    c = s - remh
    lin = k * a[1]
    e = _ru(k * a[2] + remh + _U8 * (s + np.abs(c) + remh + k * (sa + a[2])))
    e = np.where(bad, np.inf, e)
    return c, lin, e


def _aa_trig(a, cosine):
    x0 = a[0]
    sa = np.abs(a[1]).sum(axis=0)
    R = _ru(sa + a[2])
    s0, c0 = np.sin(x0), np.cos(x0)
    if cosine:  # cos x = cos x0 - sin x0 (x - x0) - cos(xi) (x - x0)^2 / 2
        v0, d0 = c0, -s0
    else:       # sin x = sin x0 + cos x0 (x - x0) - sin(xi) (x - x0)^2 / 2
        v0, d0 = s0, c0
    M2 = np.minimum(1.0, np.abs(v0) + R + 2 * _LREL)
    rem = _ru(0.5 * R * R * M2)
    lin = d0 * a[1]
    ad = np.abs(d0)
    e = _ru(ad * a[2] + rem + _LREL * np.abs(v0) + _LABS
            + (_LREL * ad + _LABS) * (sa + a[2]) + _U2 * np.abs(lin).sum(axis=0))
    wide = ~(sa * (1 + _U2) + e <= 2.0)  # the form is wider than [-1, 1]: use that instead
    if wide.any():
        v0 = np.where(wide, 0.0, v0)
        lin = np.where(wide, 0.0, lin)
        e = np.where(wide, 1.0, e)
    return v0, lin, e


def _instructions(f: ca.Function):
    """Decode the instruction list; MUL/DIV by a known constant become mulc/divc, x*x sq."""
    ops = []
    consts: dict[int, float] = {}
    for k in range(f.n_instructions()):
        op = f.instruction_id(k)
        if op not in _AA_OPS:
            raise InputError("f", f"affine arithmetic: unsupported CasADi operation "
                                  f"{_OP_NAMES.get(op, op)} in '{f.name()}'")
        i = list(f.instruction_input(k))
        o = list(f.instruction_output(k))
        if op == ca.OP_OUTPUT:
            ops.append(("out", o[0], o[1], i[0]))
            continue
        w = o[0]
        if op == ca.OP_INPUT:
            ops.append(("in", w, i[0], i[1]))
            consts.pop(w, None)
            continue
        if op == ca.OP_CONST:
            c = float(f.instruction_constant(k))
            ops.append(("const", w, c))
            consts[w] = c
            continue
        if op == ca.OP_ASSIGN:
            ops.append(("copy", w, i[0]))
            if i[0] in consts:
                consts[w] = consts[i[0]]
            else:
                consts.pop(w, None)
            continue
        a = i[0]
        b = i[1] if len(i) > 1 else None
        ca_, cb = consts.get(a), consts.get(b) if b is not None else None
        fin = lambda v: v is not None and math.isfinite(v) and v != 0.0  # noqa: E731
        if op == ca.OP_MUL and a == b:
            ops.append(("sq", w, a))
        elif op == ca.OP_MUL and fin(cb):
            ops.append(("mulc", w, a, cb))
        elif op == ca.OP_MUL and fin(ca_):
            ops.append(("mulc", w, b, ca_))
        elif op == ca.OP_DIV and fin(cb):
            ops.append(("divc", w, a, cb))
        else:
            name = {ca.OP_ADD: "add", ca.OP_SUB: "sub", ca.OP_MUL: "mul", ca.OP_DIV: "div",
                    ca.OP_NEG: "neg", ca.OP_TWICE: "twice", ca.OP_SQ: "sq", ca.OP_INV: "inv",
                    ca.OP_SIN: "sin", ca.OP_COS: "cos", ca.OP_SQRT: "sqrt"}[op]
            ops.append((name, w, a) + ((b,) if b is not None and name in
                                       ("add", "sub", "mul", "div") else ()))
        consts.pop(w, None)
    return ops


_C_HELPERS = r"""
#include <math.h>
#include <string.h>
#define NF (D + 2)
static const double U2 = 0x1p-52, U8 = 0x1p-50, RU = 1.0 + 0x1p-46, TA = 1e-300;
static const double LREL = 4e-15, LABS = 1e-300;
static inline double ru(double x) { return x * RU + TA; }
static inline double slin(const double *a) { double s = 0; for (int i = 0; i < D; i++) s += fabs(a[1 + i]); return s; }
static inline void aa_add(double *z, const double *a, const double *b) {
  double t[NF]; t[0] = a[0] + b[0]; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] + b[i]; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] + b[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_sub(double *z, const double *a, const double *b) {
  double t[NF]; t[0] = a[0] - b[0]; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] - b[i]; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] + b[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_neg(double *z, const double *a) {
  double t[NF]; for (int i = 0; i <= D; i++) t[i] = -a[i]; t[D + 1] = a[D + 1]; memcpy(z, t, sizeof t); }
static inline void aa_twice(double *z, const double *a) {
  double t[NF]; for (int i = 0; i < NF; i++) t[i] = 2.0 * a[i]; memcpy(z, t, sizeof t); }
static inline void aa_mulc(double *z, const double *a, double k) {
  double t[NF]; t[0] = a[0] * k; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] * k; s += fabs(t[i]); }
  t[D + 1] = ru(fabs(k) * a[D + 1] + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_divc(double *z, const double *a, double k) {
  double t[NF]; t[0] = a[0] / k; double s = 0;
  for (int i = 1; i <= D; i++) { t[i] = a[i] / k; s += fabs(t[i]); }
  t[D + 1] = ru(a[D + 1] / fabs(k) + U2 * (fabs(t[0]) + s)); memcpy(z, t, sizeof t); }
static inline void aa_mul(double *z, const double *a, const double *b) {
  double t[NF]; double sa = slin(a), sb = slin(b), aa = fabs(a[0]), ab = fabs(b[0]);
  t[0] = a[0] * b[0];
  for (int i = 1; i <= D; i++) t[i] = a[0] * b[i] + b[0] * a[i];
  t[D + 1] = ru(aa * b[D + 1] + ab * a[D + 1] + (sa + a[D + 1]) * (sb + b[D + 1])
                + U2 * (fabs(t[0]) + aa * sb + ab * sa));
  memcpy(z, t, sizeof t); }
static inline void aa_sq(double *z, const double *a) {
  double t[NF]; double R = slin(a) + a[D + 1]; double h = 0.5 * R * R, s = 0;
  t[0] = a[0] * a[0] + h;
  for (int i = 1; i <= D; i++) { t[i] = (2.0 * a[0]) * a[i]; s += fabs(t[i]); }
  t[D + 1] = ru(2.0 * fabs(a[0]) * a[D + 1] + h + U2 * (fabs(t[0]) + h + s));
  memcpy(z, t, sizeof t); }
static inline void aa_inv(double *z, const double *a) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double m = fabs(x0) - R; m = m - fabs(m) * U8 - TA;
  int bad = !(m > 0);
  double s = 1.0 / x0, k = -(s * s);
  double rem = ru(R * R / (x0 * x0 * (bad ? 1.0 : m))), remh = 0.5 * rem;
  t[0] = s + (x0 > 0 ? remh : -remh);
  for (int i = 1; i <= D; i++) t[i] = k * a[i];
  double ak = fabs(k);
  t[D + 1] = ru(ak * a[D + 1] + remh + U8 * (fabs(s) + fabs(t[0]) + remh + ak * (sa + a[D + 1])));
  if (bad) t[D + 1] = INFINITY;
  memcpy(z, t, sizeof t); }
static inline void aa_div(double *z, const double *a, const double *b) {
  double t[NF]; aa_inv(t, b); aa_mul(z, a, t); }
static inline void aa_sqrt(double *z, const double *a) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double m = x0 - R; m = m - fabs(m) * U8 - TA;
  int bad = !(m > 0);
  double s = sqrt(bad ? 1.0 : x0), k = 0.5 / s, mm = bad ? 1.0 : m;
  double rem = ru(R * R / (8.0 * mm * sqrt(mm))), remh = 0.5 * rem;
  t[0] = s - remh;
  for (int i = 1; i <= D; i++) t[i] = k * a[i];
  t[D + 1] = ru(k * a[D + 1] + remh + U8 * (s + fabs(t[0]) + remh + k * (sa + a[D + 1])));
  if (bad) t[D + 1] = INFINITY;
  memcpy(z, t, sizeof t); }
static inline void aa_trig(double *z, const double *a, int cosine) {
  double t[NF]; double x0 = a[0], sa = slin(a), R = ru(sa + a[D + 1]);
  double s0 = sin(x0), c0 = cos(x0);
  double v0 = cosine ? c0 : s0, d0 = cosine ? -s0 : c0;
  double M2 = fmin(1.0, fabs(v0) + R + 2 * LREL);
  double rem = ru(0.5 * R * R * M2), s = 0, ad = fabs(d0);
  t[0] = v0;
  for (int i = 1; i <= D; i++) { t[i] = d0 * a[i]; s += fabs(t[i]); }
  t[D + 1] = ru(ad * a[D + 1] + rem + LREL * fabs(v0) + LABS + (LREL * ad + LABS) * (sa + a[D + 1])
                + U2 * s);
  if (!(sa * (1 + U2) + t[D + 1] <= 2.0)) { for (int i = 0; i <= D; i++) t[i] = 0.0; t[D + 1] = 1.0; }
  memcpy(z, t, sizeof t); }
"""


def _c_source(ops, name, d, sz_w, n_out):
    """Straight-line C for one SX function: forms of the outputs over N boxes.

    ``C``, ``R``: (d, N) centres and radii (column k is box k); ``out``: (N, n_out, d + 2).
    """
    lines = [f"#define D {d}", _C_HELPERS,
             f"void {name}(long N, const double *C, const double *R, double *out) {{",
             f"  double w[{max(1, sz_w)}][NF];",
             "  for (long k = 0; k < N; k++) {",
             f"    double *o = out + k * {n_out} * NF;"]
    for op in ops:
        kind, w = op[0], op[1]
        if kind == "out":
            lines.append(f"    memcpy(o + {op[2]} * NF, w[{op[3]}], sizeof w[0]);")
        elif kind == "in":
            j = op[3]
            lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][0] = C[{j} * N + k]; "
                         f"w[{w}][{1 + j}] = R[{j} * N + k];")
        elif kind == "const":
            c = op[2]
            if math.isfinite(c):
                lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][0] = {c!r};")
            else:
                lines.append(f"    memset(w[{w}], 0, sizeof w[0]); w[{w}][D + 1] = INFINITY;")
        elif kind == "copy":
            lines.append(f"    memcpy(w[{w}], w[{op[2]}], sizeof w[0]);")
        elif kind in ("mulc", "divc"):
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}], {op[3]!r});")
        elif kind in ("add", "sub", "mul", "div"):
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}], w[{op[3]}]);")
        elif kind in ("sin", "cos"):
            lines.append(f"    aa_trig(w[{w}], w[{op[2]}], {1 if kind == 'cos' else 0});")
        else:
            lines.append(f"    aa_{kind}(w[{w}], w[{op[2]}]);")
    lines += ["  }", "}"]
    return "\n".join(lines) + "\n"

_C_BOUND = r"""
#include <math.h>
#include <string.h>
#define MAXN 8
#define MAXD 12
static const double RU = 1.0 + 0x1p-46, TA = 1e-300, SL = 0x1p-42;
static inline double ru(double x) { return x * RU + TA; }
/* upper bound of the spectral norm of an n x n matrix (column-major): 2x2 closed form with a
   rounding allowance, Frobenius norm otherwise */
static double spec_up(const double *A, int n) {
  double F2 = 0; for (int i = 0; i < n * n; i++) F2 += A[i] * A[i];
  if (n == 2) {
    double det = A[0] * A[3] - A[1] * A[2];
    double disc = fmax(0.0, F2 * F2 - 4.0 * det * det) + 16 * 0x1p-53 * F2 * F2;
    double s2 = fmin(F2, 0.5 * (F2 + sqrt(disc)));
    return ru(sqrt(ru(s2)));
  }
  return ru(sqrt(ru(F2)));
}
/* combine the affine forms of an affine-in-theta quantity at parameter vertex v:
   rows i of block 0 plus sum_q V[q, v] * rows i of block q + 1 (m0 rows per block) */
static void at_vertex(const double *f, int m0, int p, int d, int nv, int v, const double *V,
                      const double *absV, int i, double *c, double *l, double *e, double *lsum) {
  int NF = d + 2;
  const double *f0 = f + i * NF;
  double cc = f0[0], mag = fabs(f0[0]), ee = f0[d + 1];
  for (int j = 0; j < d; j++) { l[j] = f0[1 + j]; mag += fabs(f0[1 + j]); }
  for (int q = 0; q < p; q++) {
    const double *fq = f + (m0 + q * m0 + i) * NF;
    double x = V[q * nv + v];
    cc += fq[0] * x; mag += fabs(fq[0] * x); ee += fq[d + 1] * absV[q * nv + v];
    for (int j = 0; j < d; j++) { l[j] += fq[1 + j] * x; mag += fabs(fq[1 + j] * x); }
  }
  double ls = 0; for (int j = 0; j < d; j++) ls += fabs(l[j]);
  *c = cc; *lsum = ls;
  *e = ru(ee + SL * (mag + fabs(cc) + ls));
}
/* Per box: max over parameter vertices v and over the corners of the eps box of
   ||c_v + L_v eps|| + ||e_v|| + kap_v (wc + gw . eps) + K_v sqrt(w0) / 2 (see _Kappa2Problem),
   K_v = min(KH, cMM * sup_box ||D_v||).  Vertices are visited from the most promising one
   (largest value at eps = 0) and skipped when a triangle-inequality bound cannot beat the best. */
#include <stdlib.h>
#define NW 5
static const double WF[NW] = {0.0, 1.0, 0.25, 0.0625, 0.015625};
static double corner_max(int n, int d, const double *cv, const double *lv, const double *g,
                         double kap) {
  double u[MAXN], s[MAXD], lw = 0;
  for (int i = 0; i < n; i++) { u[i] = cv[i]; for (int j = 0; j < d; j++) u[i] -= lv[i * MAXD + j]; }
  for (int j = 0; j < d; j++) { s[j] = -1.0; lw -= g[j]; }
  double vmax = -INFINITY;
  long nc = 1L << d;
  for (long gi = 0; gi < nc; gi++) {
    double ss = 0; for (int i = 0; i < n; i++) ss += u[i] * u[i];
    double val = sqrt(ss) + kap * lw;
    if (val > vmax) vmax = val;
    if (gi + 1 == nc) break;
    int j = __builtin_ctzl((unsigned long)(gi + 1));
    s[j] = -s[j];
    for (int i = 0; i < n; i++) u[i] += 2.0 * s[j] * lv[i * MAXD + j];
    lw += 2.0 * s[j] * g[j];
  }
  return vmax;
}
void k2_vertex_bound(long N, int n, int p, int d, int nv, const double *forms,
                     const double *dforms, const double *V, const double *absV,
                     const double *KH, double cMM, const double *wc, const double *gw,
                     const double *whi, double *ub, double *score) {
  int NF = d + 2, m = n * (p + 1), md = n * n * (p + 1), nn = n * n;
  double *CV = malloc(sizeof(double) * nv * MAXN), *LV = malloc(sizeof(double) * nv * MAXN * MAXD);
  double *EV = malloc(sizeof(double) * nv), *KA = malloc(sizeof(double) * nv);
  double *CS = malloc(sizeof(double) * nv), *QB = malloc(sizeof(double) * nv);
  double *KV = malloc(sizeof(double) * nv), *CN = malloc(sizeof(double) * nv);
  double *LT = malloc(sizeof(double) * nv);
  for (long k = 0; k < N; k++) {
    const double *f = forms + k * (long)m * NF;
    const double *fd = dforms + k * (long)md * NF;
    const double *g = gw + k * d;
    double *sc = score + k * d;
    for (int j = 0; j < d; j++) sc[j] = 0.0;
    if (!(whi[k] >= 0.0)) { ub[k] = -INFINITY; continue; }
    double ubest = INFINITY; int nw = whi[k] > 0 ? NW : 1;
    double lwabs = 0; for (int j = 0; j < d; j++) lwabs += fabs(g[j]);
    int bad = 0;
    /* per-vertex data, independent of the tangent point */
    for (int v = 0; v < nv && !bad; v++) {
      double *cv = CV + v * MAXN, *lv = LV + v * MAXN * MAXD, ev2 = 0, ltri = 0, cn = 0;
      for (int i = 0; i < n; i++) {
        double e, ls;
        at_vertex(f, n, p, d, nv, v, V, absV, i, &cv[i], lv + i * MAXD, &e, &ls);
        ev2 += e * e; cn += cv[i] * cv[i];
      }
      for (int j = 0; j < d; j++) {
        double ss = 0; for (int i = 0; i < n; i++) ss += lv[i * MAXD + j] * lv[i * MAXD + j];
        ltri += sqrt(ss);
      }
      double Dc[MAXN * MAXN], sp2 = 0, ltmp[MAXD];
      for (int i = 0; i < nn; i++) {
        double e, ls;
        at_vertex(fd, nn, p, d, nv, v, V, absV, i, &Dc[i], ltmp, &e, &ls);
        sp2 += (ls + e) * (ls + e);
      }
      double Kv = ru(cMM * ru(spec_up(Dc, n) + ru(sqrt(ru(sp2)))));
      if (KH[k] < Kv) Kv = KH[k];
      KV[v] = Kv; EV[v] = ru(sqrt(ru(ev2)));
      CN[v] = ru(sqrt(cn)); LT[v] = ru(ltri) * (1 + 0x1p-40);
      double chk = CN[v] + LT[v] + EV[v] + Kv;
      if (!(chk == chk) || chk == INFINITY) bad = 1;
    }
    if (bad) { ub[k] = INFINITY; continue; }
    for (int iw = 0; iw < nw; iw++) {
    /* tangent points of sqrt: any w0 > 0 gives a valid bound, the smallest is kept */
    double w0 = iw == 0 ? fmin(fmax(wc[k], whi[k] / 16.0), whi[k]) : whi[k] * WF[iw];
    double sq = sqrt(w0);
    int first = -1; double firstval = -INFINITY;
    for (int v = 0; v < nv; v++) {
      double Kv = KV[v];
      double kap = w0 > 0 ? ru(Kv / (2.0 * sq)) : 0.0, cst = w0 > 0 ? ru(Kv * sq * 0.5) : 0.0;
      double wslack = kap * SL * (fabs(wc[k]) + lwabs);
      KA[v] = kap; CS[v] = EV[v] + kap * wc[k] + wslack + cst;
      QB[v] = ru(CN[v] + LT[v]) + kap * lwabs + CS[v];
      double cval = CN[v] + CS[v];
      if (cval > firstval) { firstval = cval; first = v; }
    }
    if (first < 0) { ubest = INFINITY; break; }
    double best = -INFINITY; int bestv = -1;
    for (int t = -1; t < nv; t++) {
      int v = t < 0 ? first : t;
      if (t == first) continue;
      if (QB[v] <= best) continue;
      double val = ru(corner_max(n, d, CV + v * MAXN, LV + v * MAXN * MAXD, g, KA[v])) + CS[v];
      if (val > best) { best = val; bestv = v; }
    }
    if (!(best == best)) { ubest = INFINITY; break; }
    best = ru(best * (1.0 + 0x1p-40));
    if (!(best < ubest)) continue;
    ubest = best;
    if (bestv >= 0) {
      /* split heuristic: first-order change of the objective along j and curvature of the
         norm (the caller adds the affine-arithmetic remainder growth per dimension) */
      const double *bc = CV + bestv * MAXN, *bl = LV + bestv * MAXN * MAXD;
      double cn = 0;
      for (int i = 0; i < n; i++) cn += bc[i] * bc[i];
      cn = sqrt(cn) + 1e-300;
      for (int j = 0; j < d; j++) {
        double ss = 0, dg = 0;
        for (int i = 0; i < n; i++) { ss += bl[i * MAXD + j] * bl[i * MAXD + j]; dg += bc[i] * bl[i * MAXD + j]; }
        sc[j] = fabs(dg / cn + KA[bestv] * g[j]) + ss / cn;
      }
    }
    }
    ub[k] = ubest;
  }
  free(CV); free(LV); free(EV); free(KA); free(CS); free(QB); free(KV); free(CN); free(LT);
}
"""

_CFLAGS = ["-O2", "-std=gnu11", "-shared", "-fPIC", "-ffp-contract=off", "-fno-fast-math",
           "-fno-unsafe-math-optimizations"]
_LIBS: dict = {}


def _compiler():
    if os.environ.get("DOB_DESIGN_NO_CC"):
        return None
    return shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")


def _build_library(source: str, tag: str):
    """Compile ``source`` into a shared library (cached by content hash) and load it.

    None when no C compiler is available, compilation fails, or DOB_DESIGN_NO_CC is set; the
    callers then use the numpy implementation of the same arithmetic.
    """
    cc = _compiler()
    if cc is None:
        return None
    key = hashlib.sha256("\0".join([source, cc, *_CFLAGS]).encode()).hexdigest()[:20]
    if key in _LIBS:
        return _LIBS[key]
    base = os.environ.get("DOB_DESIGN_CACHE") or os.path.join(
        tempfile.gettempdir(), f"dob_design_cc_{os.getuid() if hasattr(os, 'getuid') else 0}")
    lib = None
    try:
        os.makedirs(base, exist_ok=True)
        so = os.path.join(base, f"{tag}_{key}.so")
        if not os.path.exists(so):
            with tempfile.TemporaryDirectory(dir=base) as tmp:
                src = os.path.join(tmp, f"{tag}.c")
                with open(src, "w") as fh:
                    fh.write(source)
                out = os.path.join(tmp, f"{tag}.so")
                subprocess.run([cc, *_CFLAGS, src, "-o", out, "-lm"], check=True,
                               capture_output=True, timeout=300)
                os.replace(out, so)
        lib = ctypes.CDLL(so)
    except (OSError, subprocess.SubprocessError):
        lib = None
    _LIBS[key] = lib
    return lib


_dp = ctypes.POINTER(ctypes.c_double)


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_dp)


def _box_form_inputs(L, H):
    """Centres and radii with [L, H] inside [C - R, C + R] in exact arithmetic."""
    C = 0.5 * L + 0.5 * H
    C = np.minimum(np.maximum(C, L), H)
    R = np.maximum(C - L, H - C)
    R = R + R * _U8 + _TA
    return C, R


class _AffineFunction:
    """Affine-arithmetic enclosure of an SX function of one dense input over boxes.

    ``forms(L, H)`` returns ``(c, lin, e)`` shaped (m, N), (m, d, N), (m, N): every output k at
    every point ``C + R eps`` of box j lies in ``c[k, j] + lin[k, :, j] @ eps +- e[k, j]``, with
    ``C, R = _box_form_inputs(L, H)``.  Generated C when a compiler is available (``compiled``),
    otherwise the numpy implementation of the same operations.
    """

    def __init__(self, f: ca.Function, use_c: bool = True, threads: int = 2):
        if f.n_in() != 1 or f.n_out() != 1 or not f.sparsity_in(0).is_dense():
            raise InputError("f", "affine evaluation needs one dense input and one output")
        self.name = f.name()
        self.ops = _instructions(f)
        self.d, self.m, self.sz_w = f.nnz_in(0), f.nnz_out(0), f.sz_w()
        self.threads = max(1, int(threads))
        self._fn = None
        if use_c:
            cname = "aa_" + "".join(ch if ch.isalnum() else "_" for ch in self.name)
            lib = _build_library(_c_source(self.ops, cname, self.d, self.sz_w, self.m), cname)
            if lib is not None:
                fn = getattr(lib, cname)
                fn.restype = None
                fn.argtypes = [ctypes.c_long, _dp, _dp, _dp]
                self._fn = fn

    @property
    def compiled(self) -> bool:
        return self._fn is not None

    def raw(self, C, R) -> np.ndarray:
        """Forms as one array (N, m, d + 2): [c, lin..., e] (compiled path only)."""
        C = np.ascontiguousarray(C, dtype=float)
        R = np.ascontiguousarray(R, dtype=float)
        N = C.shape[1]
        out = np.empty((N, self.m, self.d + 2))
        if N == 0:
            return out
        chunks = np.array_split(np.arange(N), min(self.threads, max(1, N // 256)))
        if len(chunks) == 1:
            self._fn(N, _ptr(C), _ptr(R), _ptr(out))
            return out

        def run(idx):
            Cs = np.ascontiguousarray(C[:, idx])
            Rs = np.ascontiguousarray(R[:, idx])
            o = np.empty((idx.size, self.m, self.d + 2))
            self._fn(idx.size, _ptr(Cs), _ptr(Rs), _ptr(o))
            return o

        return np.concatenate(list(_pool().map(run, chunks)), axis=0)

    def forms(self, C, R, numpy: bool = False):
        if self._fn is not None and not numpy:
            out = self.raw(C, R)
            return (out[:, :, 0].T.copy(), out[:, :, 1:-1].transpose(1, 2, 0).copy(),
                    out[:, :, -1].T.copy())
        return self.forms_numpy(C, R)

    def forms_numpy(self, C, R):
        C = np.asarray(C, dtype=float)
        R = np.asarray(R, dtype=float)
        d, N = self.d, C.shape[1]
        w: dict = {}
        zero_l = np.zeros((d, N))
        zero = np.zeros(N)
        outs = [None] * self.m
        with np.errstate(all="ignore"):
            for op in self.ops:
                kind, s = op[0], op[1]
                if kind == "out":
                    outs[op[2]] = w[op[3]]
                elif kind == "in":
                    lin = np.zeros((d, N))
                    lin[op[3]] = R[op[3]]
                    w[s] = (C[op[3]].copy(), lin, zero)
                elif kind == "const":
                    c = op[2]
                    if math.isfinite(c):
                        w[s] = (np.full(N, c), zero_l, zero)
                    else:
                        w[s] = (zero, zero_l, np.full(N, np.inf))
                elif kind == "copy":
                    w[s] = w[op[2]]
                elif kind == "add":
                    w[s] = _aa_add(w[op[2]], w[op[3]])
                elif kind == "sub":
                    w[s] = _aa_sub(w[op[2]], w[op[3]])
                elif kind == "mul":
                    w[s] = _aa_mul(w[op[2]], w[op[3]])
                elif kind == "div":
                    w[s] = _aa_mul(w[op[2]], _aa_inv(w[op[3]]))
                elif kind == "mulc":
                    w[s] = _aa_mulc(w[op[2]], op[3])
                elif kind == "divc":
                    w[s] = _aa_divc(w[op[2]], op[3])
                elif kind == "neg":
                    w[s] = _aa_neg(w[op[2]])
                elif kind == "twice":
                    w[s] = _aa_twice(w[op[2]])
                elif kind == "sq":
                    w[s] = _aa_sq(w[op[2]])
                elif kind == "inv":
                    w[s] = _aa_inv(w[op[2]])
                elif kind == "sqrt":
                    w[s] = _aa_sqrt(w[op[2]])
                elif kind == "sin":
                    w[s] = _aa_trig(w[op[2]], False)
                elif kind == "cos":
                    w[s] = _aa_trig(w[op[2]], True)
                else:  # pragma: no cover - _instructions only emits the kinds above
                    raise InputError("f", f"internal: unknown affine op {kind}")
        c = np.stack([o[0] for o in outs])
        lin = np.stack([o[1] for o in outs])
        e = np.stack([o[2] for o in outs])
        bad = ~np.isfinite(c) | ~np.isfinite(lin).all(axis=1) | ~(e < np.inf)
        e = np.where(bad, np.inf, e)
        return np.where(bad, 0.0, c), np.where(bad[:, None], 0.0, lin), e


_POOL = None


def _pool():
    global _POOL
    if _POOL is None:
        from concurrent.futures import ThreadPoolExecutor
        _POOL = ThreadPoolExecutor(max_workers=max(1, min(4, os.cpu_count() or 1)))
    return _POOL


def _spectral_upper(A: np.ndarray) -> np.ndarray:
    """Upper bound of ||A||_2 for a stack (..., n, n): closed form for 2x2 (with a rounding
    allowance), Frobenius norm otherwise."""
    F2 = (A * A).sum(axis=(-2, -1))
    if A.shape[-1] == 2 and A.shape[-2] == 2:
        det = A[..., 0, 0] * A[..., 1, 1] - A[..., 0, 1] * A[..., 1, 0]
        disc = np.maximum(0.0, F2 * F2 - 4.0 * det * det) + 16 * 2.0**-53 * F2 * F2
        s2 = np.minimum(F2, 0.5 * (F2 + np.sqrt(disc)))
        return np.sqrt(s2 * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA
    return np.sqrt(F2 * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA


def _feasible_e(e: np.ndarray, P: np.ndarray, l: float):
    """Scale points e (2n, N) into e' P e <= l; return them and rho = sqrt(2 (l - e' P e))."""
    quad = np.einsum("iN,ij,jN->N", e, P, e)
    s = np.where(quad > l, np.sqrt(l / np.maximum(quad, 1e-300)), 1.0) * (1 - 1e-12)
    e = e * s
    quad = quad * s**2
    return e, np.sqrt(np.maximum(0.0, 2 * (l - quad)))


class _Kappa2Problem:
    """kappa2 = max ||d/dt eta*|| over t in one period, (e, eta~) in Omega_l, theta in the box.

    Structure used for the bound (exact, checked symbolically): d/dt eta* = g + H eta~ with
    g = g0(t, e) + G1(t, e) (theta - theta_nom) affine in theta.  On the eta~ disk of radius
    rho(e) = sqrt(w(e)), w = 2 (l - e' P_e e):

        ||g + H eta~|| <= max_v ||g_v(y)|| + K rho(e),   K >= sup ||H|| over the (t, e) box and
                                                          the whole parameter box,

    v the parameter-box vertices (||g|| is convex in theta).  Per (t, e) box [C - R, C + R],
    y = C + R eps:

    * affine arithmetic gives g_v(y) in c_v + L_v eps +- e_v (first-order Taylor form with a
      rigorous remainder, :class:`_AffineFunction` over the instruction list of g_aug = (g0, G1));
    * rho = sqrt(w) <= sqrt(w0)/2 + w / (2 sqrt(w0)) for any w0 > 0 (tangent of the concave
      sqrt), and w(C + R eps) <= w(C) + grad w(C) . R eps (w is concave), so
      ``||g_v|| + K rho <= ||c_v + L_v eps|| + ||e_v|| + kap (w(C) + gw . eps) + K sqrt(w0)/2``,
      kap = K / (2 sqrt(w0)): a convex function of eps, maximised exactly at the corners of the
      eps box.  The tangent removes the decoupling of ||g|| (largest on V = l) and rho (largest
      inside); the bound is exact to first order where w(y) = w0;
    * K per vertex: ||H eta~|| = ||D (-M^-1 M_bar) eta~|| <= c_MM ||D(theta)|| rho with D affine
      in theta, so ||g(theta)|| + c_MM ||D(theta)|| rho is convex in theta and the vertices
      suffice; sup over the box of ||D_v|| from the affine forms of D_aug.  (Optionally, with
      ``use_h_aa``, also K <= affine-arithmetic bound of ||H|| over the parameter box; it is
      looser here, the remainder of M^-1 over the 15 % box is large.)
    * per box the tangent point w0 is taken from {clip(w(C)), whi, whi/4, whi/16, whi/64}
      (whi >= w on the box) and the smallest bound kept; boxes are first contracted to the
      ellipsoid e' P_e e <= l (:meth:`contract`), children never exceed their parent's bound.

    Remaining overestimation: ~2 % at a point (||D B|| <= ||D|| ||B||), growing ~ r^2 with the
    box radius r, mostly in t and in the second joint's position error (see calibrate_splits).

    The former centred-form bound (:meth:`upper_centred`) is kept as the fallback for
    instruction lists the affine evaluator does not translate.
    """

    def __init__(self, qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period: float,
                 c_MM: float, use_c: bool = True, use_h_aa: bool = False):
        model, n = qss.problem.model, qss.problem.model.n
        self.n, self.p, self.l, self.P, self.period = n, model.n_theta, l, lyap.P_e, period
        self.theta_lo, self.theta_hi = model.theta_box[:, 0], model.theta_box[:, 1]
        self.theta_mid = (self.theta_lo + self.theta_hi) / 2 - model.theta_nominal
        self.theta_rad = (self.theta_hi - self.theta_lo) / 2
        y = ca.vertcat(qss.t, qss.e)
        # Expand around the nominal parameters: g = g(theta_nom) + G1 (theta - theta_nom); the
        # large, cancelling parts of g(0) and G1 theta never meet in interval arithmetic.
        th_nom = ca.DM(model.theta_nominal)
        g0 = ca.substitute(qss.g, qss.theta, th_nom)
        G1 = ca.jacobian(qss.g, qss.theta)
        self.affine = not ca.depends_on(G1, qss.theta)
        gaug = ca.Function("g_aug", [y], [ca.densify(ca.vertcat(g0, ca.vec(G1)))])
        z = ca.vertcat(y, qss.theta)
        Hf = ca.Function("H", [z], [ca.densify(qss.H)])
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:])
        D0 = ca.substitute(D, qss.theta, th_nom)
        DG = ca.jacobian(ca.vec(D), qss.theta)
        self.affine = self.affine and not ca.depends_on(DG, qss.theta)
        self._daug = ca.Function("D_aug", [y], [ca.densify(ca.vertcat(ca.vec(D0), ca.vec(DG)))])
        self._gaug = gaug
        # Level set V = e' P e + weight |eta~|^2 / 2: the eta~ radius is sqrt(w / weight), so the
        # bounds on ||H|| are scaled by 1 / sqrt(weight) (weight 1 for Theorem 2).
        self.weight = float(getattr(qss, "fast_weight", 1.0))
        self.radius_scale = 1.0 / np.sqrt(self.weight)
        self.c_MM = float(c_MM) * self.radius_scale
        ee = ca.SX.sym("e", 2 * n)
        self.quad_enc = IntervalFunction(ca.Function("quad", [ee], [ca.bilin(self.P, ee, ee)]))
        self.g_exact = _batched(gaug, {})
        self.H_exact = _batched(Hf, {})
        self.f_exact = _batched(qss.function("eta_star_dot"), {})
        self.V = model.box_vertices().T - model.theta_nominal[:, None]  # offsets, (p, nv)
        self.absV = np.abs(self.V)
        self.theta_nominal = model.theta_nominal
        Pinv = np.linalg.inv(self.P)
        # the root box holds the ellipsoid e' P e <= l (|e_i| <= sqrt(l (P^-1)_ii), rounded out
        # with room for the error of the computed inverse) and one period of t, widened by the
        # stated margin of signals.PERIOD_MARGIN
        ebox = np.sqrt(l * np.diag(Pinv)) * (1 + 1e-9)
        self.lo = np.concatenate([[0.0], -ebox])
        self.hi = np.concatenate([[period * (1 + PERIOD_MARGIN)], ebox])
        self.f_sym = (qss.function("eta_star_dot"), qss)
        self.Pabs = np.abs(self.P)
        # affine-arithmetic machinery
        self.method = "affine"
        self.h_aa = None
        try:
            self.g_aa = _AffineFunction(gaug, use_c=use_c)
            self.d_aa = _AffineFunction(self._daug, use_c=use_c)
            if use_h_aa:
                hdep = [j for j in range(self.p) if ca.depends_on(qss.H, qss.theta[j])]
                self.h_dep = np.array(hdep, dtype=int)
                zh = ca.vertcat(y, *[qss.theta[j] for j in hdep]) if hdep else y
                self.h_aa = _AffineFunction(ca.Function("H_box", [zh], [ca.densify(qss.H)]),
                                            use_c=use_c)
        except InputError:
            self.method = "centred"
        if self.method == "centred":
            self.g_enc = CentredForm(gaug)
            self.D_enc = CentredForm(self._daug)
        self._bound_fn = None
        if use_c and self.method == "affine" and self.g_aa.compiled and self.d_aa.compiled:
            lib = _build_library(_C_BOUND, "k2_bound")
            if lib is not None and n <= 8 and 1 + 2 * n <= 12:
                fn = lib.k2_vertex_bound
                fn.restype = None
                fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp] * 5
                               + [ctypes.c_double] + [_dp] * 5)
                self._bound_fn = fn
        self.numpy_only = False
        self.split_curvature = None

    # -- the bound ------------------------------------------------------------------------------

    @property
    def compiled(self) -> bool:
        return self.method == "affine" and self._bound_fn is not None

    def _geometry(self, L, H, C, R):
        """qlo <= e' P e on the box, w(C), gw (w(C + R eps) <= w(C) + gw . eps), whi >= w."""
        l = self.l
        N = L.shape[1]
        (qlo_i, _), = self.quad_enc([L[1:]], [H[1:]])
        ec, er = C[1:], R[1:]
        Pe = self.P @ ec
        qc = np.einsum("iN,iN->N", ec, Pe)
        mag = np.einsum("iN,ij,jN->N", np.abs(ec), self.Pabs, np.abs(ec))
        gq = 2 * np.abs(Pe) * er  # |grad q| R
        # convex q: q(C + d) >= q(C) + grad q . d  (tangent plane)
        qlo_t = qc - gq.sum(axis=0) - 2.0**-44 * (mag + gq.sum(axis=0) + l) - _TA
        qlo = np.maximum(np.maximum(qlo_i.ravel(), qlo_t), 0.0)
        wc = 2 * (l - qc)
        wc = wc + 2.0**-44 * (l + mag) * 2 + _TA
        gw = np.zeros((1 + 2 * self.n, N))
        gw[1:] = -4 * Pe * er
        wc = wc + 2.0**-44 * np.abs(gw).sum(axis=0)
        whi = 2 * (l - qlo)
        whi = whi + np.abs(whi) * 2.0**-50
        whi = np.where(qlo <= l, np.maximum(whi, 0.0), -1.0)
        return wc, gw, whi

    def contract(self, L, H, passes=2):
        """Shrink (t, e) boxes to a box containing their part of e' P e <= l.

        Per error coordinate i, with b = sum_{k != i} P_ik e_k in [b_lo, b_hi] and the rest of the
        quadratic form >= r_lo = lambda_min(P_{-i,-i}) ||e_{-i}||^2_min, a feasible e_i satisfies
        P_ii x^2 + 2 x b + r_lo <= l for some b, so (when l >= r_lo) x lies between the outer
        roots (-b_hi - sqrt(b_hi^2 + P_ii (l - r_lo))) / P_ii and
        (-b_lo + sqrt(b_lo^2 + P_ii (l - r_lo))) / P_ii.
        Returns the contracted boxes and a mask of boxes that may contain a feasible point.
        """
        L = L.copy()
        H = H.copy()
        P, l = self.P, self.l
        m = P.shape[0]
        ok = np.ones(L.shape[1], bool)
        if not hasattr(self, "_lam_sub"):
            self._lam_sub = np.array([
                max(0.0, np.linalg.eigvalsh(np.delete(np.delete(P, i, 0), i, 1))[0]
                    * (1 - 1e-9) - 1e-12 * np.abs(P).max()) for i in range(m)])
        with np.errstate(invalid="ignore"):
            for _ in range(passes):
                for i in range(m):
                    lo, hi = L[1:], H[1:]
                    others = [k for k in range(m) if k != i]
                    Pi = P[i, others][:, None]
                    blo = np.where(Pi >= 0, Pi * lo[others], Pi * hi[others]).sum(axis=0)
                    bhi = np.where(Pi >= 0, Pi * hi[others], Pi * lo[others]).sum(axis=0)
                    mig = np.maximum(np.maximum(lo[others], -hi[others]), 0.0)
                    rlo = self._lam_sub[i] * (mig**2).sum(axis=0) * (1 - 1e-12)
                    cc = P[i, i] * (l - rlo)
                    # with l >= r_lo the two outer roots bracket 0 and bound every feasible x
                    # (x >= 0: x b_lo <= x b;  x <= 0: x b_hi <= x b); otherwise no contraction
                    good = cc >= 0
                    cc = np.maximum(cc, 0.0)
                    sp = np.sqrt(blo**2 + cc)
                    sm = np.sqrt(bhi**2 + cc)
                    xp = (-blo + sp) / P[i, i]
                    xm = (-bhi - sm) / P[i, i]
                    slack = 1e-12 * (np.abs(blo) + np.abs(bhi) + sp + sm + 1.0) / P[i, i]
                    xp = xp + slack
                    xm = xm - slack
                    L[1 + i] = np.where(good, np.maximum(L[1 + i], xm), L[1 + i])
                    H[1 + i] = np.where(good, np.minimum(H[1 + i], xp), H[1 + i])
                    bad = L[1 + i] > H[1 + i]
                    ok &= ~bad
                    H[1 + i] = np.where(bad, L[1 + i], H[1 + i])
        return L, H, ok

    def _K(self, C, R, numpy=False):
        """K >= sup ||H|| over the (t, e) boxes and the whole parameter box."""
        n, N = self.n, C.shape[1]
        dh = self.h_dep.size
        tc = (self.theta_lo + self.theta_hi)[self.h_dep] / 2
        tr = (self.theta_hi - self.theta_lo)[self.h_dep] / 2
        tr = tr + tr * _U8 + _TA
        Cz = np.concatenate([C, np.repeat(tc[:, None], N, axis=1)])
        Rz = np.concatenate([R, np.repeat(tr[:, None], N, axis=1)])
        c, lin, e = self.h_aa.forms(Cz, Rz, numpy=numpy)      # (n*n, N), (n*n, dz, N)
        dy = C.shape[0]
        spread = np.abs(lin[:, :dy]).sum(axis=1) + e
        lt = lin[:, dy:]                                        # (n*n, dh, N)
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=dh))).T  # (dh, nc)
        Mc = c[:, None, :] + np.einsum("kjN,jc->kcN", lt, corners)  # (n*n, nc, N)
        spread = spread + 2.0**-44 * (np.abs(c) + np.abs(lt).sum(axis=1))
        A = Mc.reshape(n, n, -1, N).transpose(3, 2, 1, 0)       # column-major -> (N, nc, n, n)
        s = _spectral_upper(A).max(axis=1)
        Ey = np.sqrt((spread**2).sum(axis=0) * (1 + 2.0**-46)) * (1 + 2.0**-46) + _TA
        K = (s + Ey) * (1 + 2.0**-46)
        return np.where(np.isfinite(K), K, np.inf)

    def upper(self, L, H, numpy=False, scores=False):
        """Sound upper bound of kappa2 over each (t, e) box (-inf if outside e' P e <= l)."""
        if self.method != "affine":
            ub = self.upper_centred(L, H)
            return (ub, None) if scores else ub
        L = np.asarray(L, dtype=float)
        H = np.asarray(H, dtype=float)
        N = L.shape[1]
        L, H, ok = self.contract(L, H)
        C, R = _box_form_inputs(L, H)
        wc, gw, whi = self._geometry(L, H, C, R)
        feas = (whi >= 0) & ok
        ub = np.full(N, -np.inf)
        sc = np.zeros((L.shape[0], N))
        idx = np.flatnonzero(feas)
        if idx.size:
            Cf, Rf = C[:, idx], R[:, idx]
            numpy = numpy or self.numpy_only
            KH = (self._K(Cf, Rf, numpy=numpy) * self.radius_scale if self.h_aa is not None
                  else np.full(idx.size, np.inf))
            if self._bound_fn is not None and not numpy:
                ubf, scf = self._vertex_bound_c(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx])
            else:
                ubf, scf = self._vertex_bound_numpy(Cf, Rf, KH, wc[idx], gw[:, idx], whi[idx])
            ub[idx] = ubf
            sc[:, idx] = scf
        ub = np.where(np.isnan(ub), np.inf, ub)
        ub = np.where(ub > 0, ub * (1 + MARGIN), ub)
        if scores and self.split_curvature is not None:
            sc = 0.5 * sc + 0.75 * self.split_curvature[:, None] * R**2
        return (ub, sc) if scores else ub

    def calibrate_splits(self, centres: np.ndarray, frac: float = 0.01):
        """Per-dimension growth of the bound with the box radius (second-order part), measured
        at a few feasible centres (d, k): a_j with ub(r e_j) - ub(0) ~ alpha_j r + a_j r^2.
        Only steers the choice of the split dimension (no effect on soundness)."""
        d, k = centres.shape
        r0 = frac * (self.hi - self.lo)
        self.split_curvature = None
        pts = [centres]
        for fac in (1.0, 2.0):
            for j in range(d):
                R = np.zeros((d, k))
                R[j] = fac * r0[j]
                pts.append((centres - R, centres + R))
        u0 = self.upper(centres, centres)
        a = np.zeros(d)
        for j in range(d):
            R1 = np.zeros((d, k)); R1[j] = r0[j]
            u1 = self.upper(centres - R1, centres + R1)
            u2 = self.upper(centres - 2 * R1, centres + 2 * R1)
            ok = np.isfinite(u0) & np.isfinite(u1) & np.isfinite(u2)
            if ok.any():
                a[j] = max(0.0, float(np.median((u2[ok] - 2 * u1[ok] + u0[ok])
                                                / (2 * r0[j] ** 2))))
        self.split_curvature = a
        return a

    def _vertex_bound_c(self, C, R, KH, wc, gw, whi):
        forms = self.g_aa.raw(C, R)
        dforms = self.d_aa.raw(C, R)
        N = C.shape[1]
        d = C.shape[0]
        V = np.ascontiguousarray(self.V)
        aV = np.ascontiguousarray(self.absV)
        KH = np.ascontiguousarray(KH, dtype=float)
        wc = np.ascontiguousarray(wc)
        gwT = np.ascontiguousarray(gw.T)
        whi = np.ascontiguousarray(whi)
        ub = np.empty(N)
        sc = np.empty((N, d))
        nv = V.shape[1]

        def run(sl):
            a, b = sl
            self._bound_fn(b - a, self.n, self.p, d, nv, _ptr(forms[a:b]), _ptr(dforms[a:b]),
                           _ptr(V), _ptr(aV), _ptr(KH[a:b]), self.c_MM, _ptr(wc[a:b]),
                           _ptr(gwT[a:b]), _ptr(whi[a:b]), _ptr(ub[a:b]), _ptr(sc[a:b]))

        parts = min(2, max(1, N // 256))
        cuts = np.linspace(0, N, parts + 1).astype(int)
        sls = [(int(cuts[i]), int(cuts[i + 1])) for i in range(parts)]
        if parts == 1:
            run(sls[0])
        else:
            list(_pool().map(run, sls))
        return ub, sc.T

    def _at_vertices(self, c, lin, e, m0):
        """Affine forms of an affine-in-theta quantity (blocks of m0 rows: value at nominal,
        then one block per parameter) at every parameter vertex: c (m0, nv, k),
        lin (m0, nv, d, k), e (m0, nv, k) (rounding of the combination included in e)."""
        p, V, aV = self.p, self.V, self.absV
        c0, cG = c[:m0], c[m0:].reshape(p, m0, -1)
        l0, lG = lin[:m0], lin[m0:].reshape((p, m0) + lin.shape[1:])
        e0, eG = e[:m0], e[m0:].reshape(p, m0, -1)
        cv = c0[:, None] + np.einsum("pik,pv->ivk", cG, V)
        lv = l0[:, None] + np.einsum("pijk,pv->ivjk", lG, V)
        mag = (np.abs(c0)[:, None] + np.einsum("pik,pv->ivk", np.abs(cG), aV)
               + np.abs(l0).sum(axis=1)[:, None]
               + np.einsum("pik,pv->ivk", np.abs(lG).sum(axis=2), aV))
        lsum = np.abs(lv).sum(axis=2)
        ev = e0[:, None] + np.einsum("pik,pv->ivk", eG, aV)
        ev = _ru(ev + 2.0**-42 * (mag + np.abs(cv) + lsum))
        return cv, lv, ev, lsum

    def _vertex_bound_numpy(self, C, R, KH, wc, gw, whi, chunk=256):
        n = self.n
        c, lin, e = self.g_aa.forms(C, R, numpy=True)     # (m, N), (m, d, N), (m, N)
        dc, dlin, de = self.d_aa.forms(C, R, numpy=True)
        N, d = C.shape[1], C.shape[0]
        ub = np.empty(N)
        sc = np.zeros((d, N))
        corners = np.array(list(itertools.product((-1.0, 1.0), repeat=d))).T  # (d, nc)
        SL = 2.0**-42
        for a in range(0, N, chunk):
            s = slice(a, min(N, a + chunk))
            cv, lv, ev, _ = self._at_vertices(c[:, s], lin[:, :, s], e[:, s], n)
            Ev = _ru(np.sqrt(_ru((ev**2).sum(axis=0))))                      # (nv, k)
            Dc, _, Dev, Dls = self._at_vertices(dc[:, s], dlin[:, :, s], de[:, s], n * n)
            A = Dc.reshape(n, n, Dc.shape[1], -1).transpose(3, 2, 1, 0)      # (k, nv, n, n)
            sp = _ru(np.sqrt(_ru(((Dls + Dev) ** 2).sum(axis=0))))           # (nv, k)
            Kv = _ru(self.c_MM * _ru(_spectral_upper(A).T + sp))            # (nv, k)
            Kv = np.minimum(Kv, KH[s][None, :])
            ubs = np.full(best_shape := (min(N, a + chunk) - a,), np.inf)
            scs = np.zeros((d, best_shape[0]))
            for fw in (None, 1.0, 0.25, 0.0625, 0.015625):
                if fw is None:
                    w0 = np.minimum(np.maximum(wc[s], whi[s] / 16.0), whi[s])
                else:
                    w0 = np.where(whi[s] > 0, whi[s] * fw, 0.0)
                sq = np.sqrt(w0)
                with np.errstate(divide="ignore", invalid="ignore"):
                    kap = np.where(w0 > 0, _ru(Kv / (2.0 * sq)), 0.0)            # (nv, k)
                cst = np.where(w0 > 0, _ru(Kv * sq * 0.5), 0.0)
                g = gw[:, s]
                lwabs = np.abs(g).sum(axis=0)
                wslack = kap * SL * (np.abs(wc[s]) + lwabs)
                u = cv[:, :, None] + np.einsum("ivjk,jc->ivck", lv, corners)    # (n, nv, nc, k)
                nrm = np.sqrt((u**2).sum(axis=0))                                # (nv, nc, k)
                lw = np.einsum("jk,jc->ck", g, corners)                          # (nc, k)
                vmax = (nrm + kap[:, None, :] * lw[None]).max(axis=1)            # (nv, k)
                tot = _ru(vmax) + Ev + kap * wc[s] + wslack + cst
                best = tot.max(axis=0)
                bv = tot.argmax(axis=0)
                cols = np.arange(best.size)
                lb = lv[:, bv, :, cols]                                          # (k, n, d)
                cb = cv[:, bv, cols].T                                           # (k, n)
                cn = np.sqrt((cb**2).sum(axis=1)) + 1e-300
                ss = (lb**2).sum(axis=1)                                         # (k, d)
                dg = np.einsum("kn,knd->kd", cb, lb) / cn[:, None]
                scb = np.abs(dg + kap[bv, cols][:, None] * g.T) + ss / cn[:, None]
                sc[:, s] = scb.T
                out = _ru(best * (1.0 + 2.0**-40))
                out[np.isnan(out)] = np.inf
                better = out < ubs
                ubs = np.where(better, out, ubs)
                scs[:, better] = scb.T[:, better]
            ub[s] = ubs
            sc[:, s] = scs
        ub = np.where(whi >= 0, ub, -np.inf)
        sc[~np.isfinite(sc)] = 0.0
        return ub, sc

    def upper_centred(self, L, H):
        """The centred-form bound (fallback): ||g|| + c_MM || |D| || rho, decoupled."""
        n, p = self.n, self.p
        N = L.shape[1]
        (qlo, _), = self.quad_enc([L[1:]], [H[1:]])
        qlo = qlo.ravel()
        feasible = qlo <= self.l
        rho = np.sqrt(2 * np.maximum(0.0, self.l - qlo))
        glo, ghi = self.g_enc.box(L, H)
        mid, rad = (glo + ghi) / 2, (ghi - glo) / 2
        mid0, rad0 = mid[:n], rad[:n]
        midG = mid[n:].reshape(p, n, N).transpose(1, 0, 2)
        radG = rad[n:].reshape(p, n, N).transpose(1, 0, 2)
        m_v = mid0[:, None, :] + np.einsum("ipN,pv->ivN", midG, self.V)
        r_v = rad0[:, None, :] + np.einsum("ipN,pv->ivN", radG, np.abs(self.V))
        ub_g = (np.sqrt((m_v**2).sum(axis=0)) + np.sqrt((r_v**2).sum(axis=0))).max(axis=0)
        dlo, dhi = self.D_enc.box(L, H)
        dmid, drad = (dlo + dhi) / 2, (dhi - dlo) / 2
        nn = n * n
        DGm = dmid[nn:].reshape(p, nn, N)
        DGr = drad[nn:].reshape(p, nn, N)
        centre = dmid[:nn] + np.einsum("pkN,p->kN", DGm, self.theta_mid)
        spread = np.einsum("pkN,p->kN", np.abs(DGm), self.theta_rad) \
            + drad[:nn] + np.einsum("pkN,p->kN", DGr, np.abs(self.theta_mid) + self.theta_rad)
        Dabs = _stack(np.abs(centre) + spread, n, n)
        ok = np.isfinite(Dabs).all(axis=(1, 2)) & np.isfinite(ub_g)
        ub_h = np.full(N, np.inf)
        ub_h[ok] = np.linalg.norm(Dabs[ok], ord=2, axis=(1, 2)) * self.c_MM
        ub = (ub_g + ub_h * rho) * (1 + MARGIN)
        ub[~ok] = np.inf
        ub[~feasible] = -np.inf
        return ub

    def point_values(self, t, e, eta, theta):
        """Exact ||d/dt eta*|| at points (arrays with N columns)."""
        (f,) = self.f_exact(t.reshape(1, -1), e, eta, theta)
        return np.sqrt((f**2).sum(axis=0))

    def attained(self, L, H):
        n, p = self.n, self.p
        C = (L + H) / 2
        t = C[:1]
        e, rho = _feasible_e(C[1:], self.P, self.l)
        rho = rho * self.radius_scale
        y = np.concatenate([t, e])
        (ga,) = self.g_exact(y)
        N = y.shape[1]
        g_v = ga[:n, None, :] + np.einsum("ipN,pv->ivN", ga[n:].reshape(p, n, N)
                                          .transpose(1, 0, 2), self.V)
        best_v = np.argmax((g_v**2).sum(axis=0), axis=0)
        theta = self.V[:, best_v] + self.theta_nominal[:, None]
        cols = np.arange(N)
        g = g_v[:, best_v, cols]
        (Hm,) = self.H_exact(np.concatenate([y, theta]))
        Hm = _mapped(Hm, n, n)
        u = np.einsum("Nji,jN->iN", Hm, g)
        norm = np.sqrt((u**2).sum(axis=0))
        u = np.where(norm > 0, u / np.where(norm > 0, norm, 1.0), np.eye(n)[:, :1])
        eta = u * rho
        vals = self.point_values(t, e, eta, theta)
        return vals, np.concatenate([t, e, eta, theta])

    def samples(self, rng, count):
        """Seeded points of the domain: biased to the boundary V = l and to box vertices."""
        n, p = self.n, self.p
        t = rng.uniform(0, self.period, count) if self.period > 0 else np.zeros(count)
        Lc = np.linalg.cholesky(np.linalg.inv(self.P))
        u = rng.normal(size=(2 * n, count))
        u /= np.linalg.norm(u, axis=0)
        s = np.where(rng.random(count) < 0.3, 1.0, rng.random(count))  # share of l in e' P e
        e = Lc @ u * np.sqrt(s * self.l)
        w = rng.normal(size=(n, count))
        w /= np.linalg.norm(w, axis=0)
        eta = w * np.sqrt(2 * np.maximum(0.0, (1 - s) * self.l) / self.weight)
        theta = self.theta_lo[:, None] + (self.theta_hi - self.theta_lo)[:, None] * rng.random(
            (p, count))
        vert = rng.random(count) < 0.7
        corner = rng.random((p, count)) < 0.5
        theta[:, vert] = np.where(corner, self.theta_lo[:, None], self.theta_hi[:, None])[:, vert]
        e, _ = _feasible_e(e, self.P, self.l)
        return t, e, eta * (1 - 1e-12), theta

    def polish(self, starts):
        """Multi-start IPOPT: maximise ||d/dt eta*||^2 subject to V <= l and the boxes."""
        f, qss = self.f_sym
        n = self.n
        z = ca.vertcat(qss.t, qss.e, qss.eta_tilde, qss.theta)
        obj = ca.sumsqr(qss.eta_star_dot)
        cons = ca.bilin(self.P, qss.e, qss.e) + 0.5 * self.weight * ca.sumsqr(qss.eta_tilde)
        solver = ca.nlpsol("kappa2_polish", "ipopt", {"x": z, "f": -obj, "g": cons},
                           {"ipopt.print_level": 0, "print_time": False, "ipopt.sb": "yes",
                            "ipopt.max_iter": 200, "ipopt.tol": 1e-10})
        big = 1e6
        lbx = np.concatenate([[0.0], -big * np.ones(3 * n), self.theta_lo])
        ubx = np.concatenate([[self.period], big * np.ones(3 * n), self.theta_hi])
        best, best_pt = -np.inf, None
        for x0 in starts.T:
            try:
                sol = solver(x0=x0, lbx=lbx, ubx=ubx, lbg=-np.inf, ubg=self.l)
            except RuntimeError:
                continue
            x = np.clip(np.array(sol["x"]).ravel(), lbx, ubx)
            t, e, eta, th = x[:1], x[1:1 + 2 * n], x[1 + 2 * n:1 + 3 * n], x[1 + 3 * n:]
            V = e @ self.P @ e + 0.5 * self.weight * eta @ eta
            if V > self.l:  # pull back inside Omega_l so the value is attained at a feasible point
                s = np.sqrt(self.l / V) * (1 - 1e-12)
                e, eta = e * s, eta * s
            val = self.point_values(t, e[:, None], eta[:, None], th[:, None])[0]
            if val > best:
                best, best_pt = val, np.concatenate([t, e, eta, th])
        return best, best_pt

    def sensitivity(self, t, e, eta, theta) -> np.ndarray:
        """Typical |d f / d y| per branching variable y = (t, e), from sample points."""
        f, qss = self.f_sym
        y = ca.vertcat(qss.t, qss.e)
        J = ca.jacobian(qss.eta_star_dot, y)
        Jf = _batched(ca.Function("sens", [qss.t, qss.e, qss.eta_tilde, qss.theta], [J]), {})
        (Jv,) = Jf(t.reshape(1, -1), e, eta, theta)
        Jv = _mapped(Jv, self.n, 1 + 2 * self.n)
        return np.percentile(np.linalg.norm(Jv, axis=1), 90, axis=0) + 1e-12

    def worst_case(self, pt) -> dict:
        n = self.n
        return {"t": float(pt[0]), "e": pt[1:1 + 2 * n].tolist(),
                "eta_tilde": pt[1 + 2 * n:1 + 3 * n].tolist(), "theta": pt[1 + 3 * n:].tolist()}


def kappa2_bound(qss: QuasiSteadyState, lyap: ErrorLyapunov, l: float, period, c_MM: Bound,
                 rng, samples=100000, starts=8, rtol=0.03, max_boxes=4_000_000,
                 batch=8192, use_c=True, attain_fraction=0.25, _upper_hook=None) -> Bound:
    """kappa2 = max ||d/dt eta*|| over one period of t, Omega_l and the parameter box.

    ``c_MM`` is the certified bound of ||M^-1 M_bar|| (:func:`inertia_ratio_norm_bound`).
    ``use_c`` False forces the numpy implementation of the affine arithmetic (same bound).
    ``_upper_hook`` (testing only) wraps the box bound, e.g. to check that a broken bound is
    caught by the consistency checks (certified None with a reason).
    """
    start = time.perf_counter()
    if period is None:
        return Bound("kappa2", "max", np.nan, None, "none", {}, reason="the reference and the "
                     "disturbance share no period, so t cannot be reduced to a bounded interval")
    if c_MM.certified is None:
        return Bound("kappa2", "max", np.nan, None, "none", {},
                     reason="||M^-1 M_bar|| could not be certified")
    prob = _Kappa2Problem(qss, lyap, l, float(period), c_MM.certified, use_c=use_c)
    t, e, eta, theta = prob.samples(rng, samples)
    vals = prob.point_values(t, e, eta, theta)
    top = np.argsort(vals)[-starts:]
    starts_x = np.concatenate([t[None, top], e[:, top], eta[:, top], theta[:, top]])
    best_s, best_pt = float(vals[top[-1]]), starts_x[:, -1]
    t_sample = time.perf_counter() - start
    polished, polished_pt = prob.polish(starts_x)
    if polished > best_s:
        best_s, best_pt = polished, polished_pt
    t_polish = time.perf_counter() - start - t_sample
    if not prob.affine:
        return Bound("kappa2", "max", best_s, None, "sampling and IPOPT only",
                     prob.worst_case(best_pt), reason="d/dt eta* is not affine in theta for "
                     "this model; the structured bound does not apply",
                     time_s=time.perf_counter() - start)
    n = prob.n
    if prob.method == "affine":
        # split steering calibrated at random feasible points (the samples are seeded)
        prob.calibrate_splits(np.concatenate([t[None, :256], e[:, :256]]))

        def upper(L, H):
            return prob.upper(L, H, scores=True)
        scale = None
    else:
        upper = prob.upper
        scale = prob.sensitivity(t[top], e[:, top], eta[:, top], theta[:, top])
    if _upper_hook is not None:
        upper = _upper_hook(upper)
    res = maximize(upper, prob.attained, prob.lo, prob.hi, rtol=rtol, max_boxes=max_boxes,
                   batch=batch, split=np.ones(prob.lo.size, bool),
                   initial_splits=initial_splits(prob), scale=scale,
                   attain_fraction=attain_fraction)
    if res.best > best_s:
        best_s, best_pt = res.best, res.best_point
        polished, polished_pt = prob.polish(best_pt[:, None])  # refine the branch-and-bound point
        if polished > best_s:
            best_s, best_pt = polished, polished_pt
    details = {"boxes": res.boxes, "max_boxes": res.max_boxes, "converged": res.converged,
               "note": res.note(),
               "samples": samples, "ipopt_starts": starts, "sampling_s": t_sample,
               "polish_s": t_polish, "branch_and_bound_s": res.time_s,
               "boxes_per_s": res.boxes / max(res.time_s, 1e-9), "bound": prob.method,
               "compiled": prob.compiled}
    # Consistency checks: the box bound must dominate every value actually attained.  (i) At
    # the best points found (their (t, e) as point boxes) and (ii) the branch-and-bound result
    # against the sampled maximum.  A failure means a bug, never a bound: report no certificate.
    pts = [best_pt] + [starts_x[:, k] for k in range(starts_x.shape[1])]
    Y = np.stack([q[:1 + 2 * n] for q in pts], axis=1)
    Vals = np.array([prob.point_values(q[:1], q[1:1 + 2 * n, None], q[1 + 2 * n:1 + 3 * n, None],
                                       q[1 + 3 * n:, None])[0] for q in pts])
    Yb = np.clip(Y, prob.lo[:, None], prob.hi[:, None])
    ubp = upper(Yb, Yb)
    ubp = ubp[0] if isinstance(ubp, tuple) else ubp
    reason = None
    if not np.all(ubp >= Vals * (1 - 1e-12)):
        k = int(np.argmin(ubp - Vals))
        reason = (f"consistency check failed: the box bound {ubp[k]:.6g} at a sampled point is "
                  f"below the value {Vals[k]:.6g} attained there (bug in the bound)")
    elif res.upper < best_s * (1 - 1e-12):
        reason = (f"consistency check failed: the branch-and-bound upper bound {res.upper:.6g} "
                  f"is below the sampled value {best_s:.6g} (bug in the bound)")
    method = ("branch and bound over (t, e): affine arithmetic (first-order Taylor forms with "
              "rigorous remainders, generated C" + (")" if prob.compiled else " / numpy)")
              + " of ||g|| + K rho on the parameter-box vertices, tangent bound of rho = "
              "sqrt(2 (l - e' P_e e)), boxes contracted to e' P_e e <= l "
              "(d/dt eta* = g + H eta~, g affine in theta, K >= ||H||)"
              if prob.method == "affine" else
              "interval branch and bound over (t, e) (centred form, boxes outside "
              "e' P_e e <= l discarded), closed-form maximum over the eta~ disk and the "
              "parameter-box vertices (d/dt eta* = g + H eta~, g affine in theta)")
    if reason is not None:
        return Bound("kappa2", "max", best_s, None, method, prob.worst_case(best_pt),
                     reason=reason, time_s=time.perf_counter() - start, details=details)
    certified = max(res.upper, best_s)
    return Bound("kappa2", "max", best_s, certified, method, prob.worst_case(best_pt),
                 time_s=time.perf_counter() - start, details=details)


def initial_splits(prob: _Kappa2Problem, cells_per_second=1.0, total=10240):
    """Starting grid for kappa2 (the root box is far too wide for affine arithmetic to say
    anything): the period cut into one-second cells, each error axis into the most cells of
    4, 3, 2 that keep the grid within ``total`` cells, and the time cells then multiplied (up to
    4 times) while the grid stays within ``total``: [40, 4, 4, 4, 4] for the paper's arm,
    [80, 2, ..., 2] for a 3-link arm over a 20 s period (measured there: kappa2 certified 111
    in 30 s, against 542 from [20, 4, ..., 4])."""
    t_cells = max(1, int(np.ceil(prob.period * cells_per_second)))
    m = 2 * prob.n
    per_axis = next((k for k in (4, 3) if t_cells * k**m <= total), 2)
    t_cells *= int(np.clip(total // (t_cells * per_axis**m), 1, 4))
    return [t_cells] + [per_axis] * m
