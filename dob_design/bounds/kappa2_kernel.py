"""C source of the kappa2 vertex-bound kernel (see :class:`dob_design.bounds.kappa2_problem.Kappa2Problem`)."""

__all__ = ["specialised", "C_BOUND", "C_HBOUND"]


def specialised(source: str, **sizes: int) -> str:
    """``source`` built for one problem's sizes: ``#define K2_<NAME> value`` for each of
    ``sizes`` (the kernels then take them as compile-time constants, so the compiler unrolls
    the short loops over joints, box dimensions and vertices; the floating-point operations
    and their order are the same, hence the same bounds).  A kernel called with other sizes
    returns +inf bounds (never a wrong one)."""
    head = "".join(f"#define K2_{k.upper()} {int(v)}\n" for k, v in sorted(sizes.items()))
    return '#pragma GCC optimize ("O3")\n' + head + source


#: C source of the vertex-bound kernel (built per problem by :func:`specialised` and compiled by
#: :class:`~dob_design.bounds.kappa2_problem.Kappa2Problem` on first use)
C_BOUND = r"""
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
  /* (above 2^-400 so that F2 * F2 and the allowance do not underflow) */
  if (n == 2 && F2 > 0x1p-400) {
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
/* The corners are visited in Gray-code order, u = c + L s updated by one step +-2 l_j per
   corner.  A running sum of k steps errs by up to k u (|c_i| + sum_j |l_ij|) (u = 2^-53, each
   partial sum bounded by that magnitude), and 2^d steps at d = 12 would exceed the slack SL of
   e_v (2^-42 (mag + |c| + |l|_1) >= 2^12 u (|c| + |l|_1), which also covers the combination
   over the parameters).  Every RS corners u and lw are therefore formed afresh from c, the
   signs s (+-1, exact products) and L: no chain is longer than d + RS - 1 <= 75 additions. */
#define RS 64
static inline void resync(int n, int d, const double *s, const double *cv, const double *lv,
                          const double *g, double *u, double *lw) {
  if (lw) { double w = 0; for (int j = 0; j < d; j++) w += s[j] * g[j]; *lw = w; }
  if (u) for (int i = 0; i < n; i++) { double a = cv[i]; for (int j = 0; j < d; j++) a += s[j] * lv[i * MAXD + j]; u[i] = a; }
}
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
    if (((gi + 1) & (RS - 1)) == 0) resync(n, d, s, cv, lv, g, u, &lw);
  }
  return vmax;
}
/* The same bound as a straightforward loop over the vertices (at_vertex, corner_max per vertex
   and tangent point), computed with the same floating-point operations in the same order per
   box, with the work shared where it provably gives the same numbers:
   * the vertex combinations are accumulated over a prefix tree of the parameter vertices
     (nodes: distinct prefixes V[0..q, v], parent first; the sums at_vertex forms run over q in
     order, so a vertex's sum is its leaf's sum);
   * the corner norms sqrt(ss) and the corner values lw of the tangent term do not depend on the
     tangent point: they are computed once per vertex (on first use) and per box;
   * a tangent point is abandoned as soon as one vertex shows that its bound cannot be below
     the best one so far (the bound only grows with more vertices and is then discarded). */
#define MAXC (1L << MAXD)
#ifdef __SSE2__
#include <emmintrin.h>
#endif
/* x[i] = sqrt(x[i]), i < nc (nc even): two at a time with SSE2 (IEEE sqrt is correctly
   rounded, so the same values as sqrt(); without the errno test that keeps sqrt() scalar) */
static inline void sqrt_all(double *x, long nc) {
#ifdef __SSE2__
  for (long i = 0; i + 2 <= nc; i += 2) _mm_storeu_pd(x + i, _mm_sqrt_pd(_mm_loadu_pd(x + i)));
  if (nc & 1) x[nc - 1] = sqrt(x[nc - 1]);
#else
  for (long i = 0; i < nc; i++) x[i] = sqrt(x[i]);
#endif
}
static void tree_rows(const double *f, int m0, int p, int d, int nnode, const int *par,
                      const int *lev, const double *X, const double *AX, int nv,
                      const int *leaf, int i, double *node, double *c, double *l, int lstride,
                      double *e, double *lsum) {
  /* node layout: [cc, mag, ee, l_0 .. l_{d-1}] */
  int NF = d + 2, W = d + 3;
  const double *f0 = f + i * NF;
  double *r = node;
  r[0] = f0[0]; r[1] = fabs(f0[0]); r[2] = f0[d + 1];
  for (int j = 0; j < d; j++) { r[3 + j] = f0[1 + j]; r[1] += fabs(f0[1 + j]); }
  for (int k = 1; k < nnode; k++) {
    const double *P = node + par[k] * W;
    double *z = node + k * W;
    const double *fq = f + (m0 + lev[k] * m0 + i) * NF;
    double x = X[k];
    double cc = P[0] + fq[0] * x, mag = P[1] + fabs(fq[0] * x), ee = P[2] + fq[d + 1] * AX[k];
    for (int j = 0; j < d; j++) { z[3 + j] = P[3 + j] + fq[1 + j] * x; mag += fabs(fq[1 + j] * x); }
    z[0] = cc; z[1] = mag; z[2] = ee;
  }
  for (int v = 0; v < nv; v++) {
    const double *z = node + leaf[v] * W;
    double ls = 0;
    for (int j = 0; j < d; j++) { l[v * lstride + j] = z[3 + j]; ls += fabs(z[3 + j]); }
    c[v] = z[0]; lsum[v] = ls;
    e[v] = ru(z[2] + SL * (z[1] + fabs(z[0]) + ls));
  }
}
void k2_vertex_bound(long N, int n, int p, int d, int nv, const double *forms,
                     const double *dforms, const double *V, const double *absV,
                     const double *KH, double cMM, const double *wc, const double *gw,
                     const double *whi, double *ub, double *score,
                     int nnode, const int *par, const int *lev, const double *X,
                     const double *AX, const int *leaf) {
#ifdef K2_N
  /* built for one problem's sizes (compile-time constants: the same operations, unrolled);
     other sizes bound nothing */
  if (n != K2_N || p != K2_P || d != K2_D || nv != K2_NV || nnode != K2_NNODE) {
    for (long k = 0; k < N; k++) { ub[k] = INFINITY; for (int j = 0; j < d; j++) score[k * d + j] = 0.0; }
    return;
  }
  n = K2_N; p = K2_P; d = K2_D; nv = K2_NV; nnode = K2_NNODE;
#endif
  int m = n * (p + 1), md = n * n * (p + 1), nn = n * n;
  long nc = 1L << d;
  (void)V; (void)absV;
  double *CV = malloc(sizeof(double) * nv * MAXN), *LV = malloc(sizeof(double) * nv * MAXN * MAXD);
  double *EV = malloc(sizeof(double) * nv), *KA = malloc(sizeof(double) * nv);
  double *CS = malloc(sizeof(double) * nv), *QB = malloc(sizeof(double) * nv);
  double *KV = malloc(sizeof(double) * nv), *CN = malloc(sizeof(double) * nv);
  double *LT = malloc(sizeof(double) * nv);
  double *NODE = malloc(sizeof(double) * nnode * (d + 3));
  double *RC = malloc(sizeof(double) * nv * MAXN * MAXN), *RE = malloc(sizeof(double) * nv * MAXN * MAXN);
  double *RL = malloc(sizeof(double) * nv * MAXN * MAXN), *LTMP = malloc(sizeof(double) * nv * MAXD);
  double *RLS = malloc(sizeof(double) * nv * MAXN * MAXN);
  double *SQ = malloc(sizeof(double) * nv * MAXC), *LWC = malloc(sizeof(double) * MAXC);
  char *HAVE = malloc(nv);
  double *SQM = malloc(sizeof(double) * nv), LWM = INFINITY;
  for (long k = 0; k < N; k++) {
    const double *f = forms + k * (long)m * (d + 2);
    const double *fd = dforms + k * (long)md * (d + 2);
    const double *g = gw + k * d;
    double *sc = score + k * d;
    for (int j = 0; j < d; j++) sc[j] = 0.0;
    if (!(whi[k] >= 0.0)) { ub[k] = -INFINITY; continue; }
    double ubest = INFINITY; int nw = whi[k] > 0 ? NW : 1;
    double lwabs = 0; for (int j = 0; j < d; j++) lwabs += fabs(g[j]);
    int bad = 0;
    /* per-vertex data, independent of the tangent point: rows of g (RC, LV, RE) */
    for (int i = 0; i < n; i++)
      tree_rows(f, n, p, d, nnode, par, lev, X, AX, nv, leaf, i, NODE, RC + i * nv,
                LV + i * MAXD, MAXN * MAXD, RE + i * nv, RLS + i * nv);
    for (int v = 0; v < nv; v++) {
      double *cv = CV + v * MAXN, ev2 = 0, cn = 0;
      for (int i = 0; i < n; i++) {
        double e = RE[i * nv + v];
        cv[i] = RC[i * nv + v];
        ev2 += e * e; cn += cv[i] * cv[i];
      }
      EV[v] = ev2; CN[v] = cn;
    }
    for (int v = 0; v < nv; v++) {
      const double *lv = LV + v * MAXN * MAXD;
      double ltri = 0;
      for (int j = 0; j < d; j++) {
        double ss = 0; for (int i = 0; i < n; i++) ss += lv[i * MAXD + j] * lv[i * MAXD + j];
        ltri += sqrt(ss);
      }
      LT[v] = ltri;
    }
    /* rows of D */
    for (int i = 0; i < nn; i++)
      tree_rows(fd, nn, p, d, nnode, par, lev, X, AX, nv, leaf, i, NODE, RC + i * nv, LTMP, 0,
                RE + i * nv, RL + i * nv);
    for (int v = 0; v < nv; v++) {
      double Dc[MAXN * MAXN], sp2 = 0;
      for (int i = 0; i < nn; i++) {
        double e = RE[i * nv + v], ls = RL[i * nv + v];
        Dc[i] = RC[i * nv + v];
        sp2 += (ls + e) * (ls + e);
      }
      double Kv = ru(cMM * ru(spec_up(Dc, n) + ru(sqrt(ru(sp2)))));
      if (KH[k] < Kv) Kv = KH[k];
      KV[v] = Kv; EV[v] = ru(sqrt(ru(EV[v])));
      CN[v] = ru(sqrt(CN[v])); LT[v] = ru(LT[v]) * (1 + 0x1p-40);
      double chk = CN[v] + LT[v] + EV[v] + Kv;
      if (!(chk == chk) || chk == INFINITY) { bad = 1; break; }
    }
    if (bad) { ub[k] = INFINITY; continue; }
    memset(HAVE, 0, nv);
    {
      /* corner values of the tangent term (the same for every vertex) */
      double lw = 0, s[MAXD];
      for (int j = 0; j < d; j++) { s[j] = -1.0; lw -= g[j]; }
      for (long gi = 0; gi < nc; gi++) {
        LWC[gi] = lw;
        if (gi + 1 == nc) break;
        int j = __builtin_ctzl((unsigned long)(gi + 1));
        s[j] = -s[j];
        lw += 2.0 * s[j] * g[j];
        if (((gi + 1) & (RS - 1)) == 0) resync(n, d, s, NULL, NULL, g, NULL, &lw);
      }
      double mx = -INFINITY; int nan = 0;
      for (long gi = 0; gi < nc; gi++) { if (LWC[gi] > mx) mx = LWC[gi]; nan |= !(LWC[gi] == LWC[gi]); }
      LWM = nan ? INFINITY : mx;
    }
    for (int iw = 0; iw < nw; iw++) {
    /* tangent points of sqrt: any w0 > 0 gives a valid bound, the smallest is kept */
    double w0 = iw == 0 ? fmin(fmax(wc[k], whi[k] / 16.0), whi[k]) : whi[k] * WF[iw];
    /* a tangent point that underflowed to 0 while rho may be positive: w0 = whi instead */
    if (!(w0 > 0) && whi[k] > 0) w0 = whi[k];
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
    double best = -INFINITY; int bestv = -1, lost = 0;
    for (int t = -1; t < nv; t++) {
      int v = t < 0 ? first : t;
      if (t == first) continue;
      if (QB[v] <= best) continue;
      double *sqv = SQ + (long)v * MAXC;
      if (!HAVE[v]) {
        /* ss at the corners, in the Gray-code order of corner_max (HAVE 1); the corner norms
           sqrt(ss) only when needed (HAVE 2) */
        const double *cv = CV + v * MAXN, *lv = LV + v * MAXN * MAXD;
        /* the steps 2 s_j l_ij are +-2 l_ij, exact: u[i] + tw or u[i] - tw is the same sum;
           the max and the NaN test are taken on the way (the max of a set in any order) */
        double u[MAXN], s[MAXD], tw[MAXD][MAXN];
        for (int i = 0; i < n; i++) { u[i] = cv[i]; for (int j = 0; j < d; j++) u[i] -= lv[i * MAXD + j]; }
        for (int j = 0; j < d; j++) { s[j] = -1.0; for (int i = 0; i < n; i++) tw[j][i] = 2.0 * lv[i * MAXD + j]; }
        double mx = -INFINITY; int nan = 0;
        for (long gi = 0; gi < nc; gi++) {
          double ss = 0; for (int i = 0; i < n; i++) ss += u[i] * u[i];
          sqv[gi] = ss;
          if (ss > mx) mx = ss;
          nan |= !(ss == ss);
          if (gi + 1 == nc) break;
          int j = __builtin_ctzl((unsigned long)(gi + 1));
          s[j] = -s[j];
          if (s[j] > 0) { for (int i = 0; i < n; i++) u[i] += tw[j][i]; }
          else { for (int i = 0; i < n; i++) u[i] -= tw[j][i]; }
          if (((gi + 1) & (RS - 1)) == 0) resync(n, d, s, cv, lv, NULL, u, NULL);
        }
        /* sqrt is correctly rounded, hence monotone: sqrt(max ss) = max sqrt(ss) */
        SQM[v] = nan ? INFINITY : sqrt(mx);
        HAVE[v] = 1;
      }
      if (KA[v] >= 0.0) {
        /* every corner value is fl(sqrt(ss) + fl(kap lw)) <= fl(SQM + fl(kap LWM)) (rounding
           is monotone, kap >= 0), so this vertex cannot raise best when that bound cannot */
        double vb = ru(SQM[v] + KA[v] * LWM) + CS[v];
        if (vb <= best) continue;
      }
      if (HAVE[v] == 1) {
        sqrt_all(sqv, nc);
        HAVE[v] = 2;
      }
      double kap = KA[v], vmax;
      {
        /* max over the corners, NaN skipped, in four independent chains: the maximum of a set
           does not depend on the order (only the sign of a zero maximum could, and ru()
           below maps both zeros to the same value) */
        double m0 = -INFINITY, m1 = -INFINITY, m2 = -INFINITY, m3 = -INFINITY;
        long gi = 0;
        for (; gi + 4 <= nc; gi += 4) {
          double a0 = sqv[gi] + kap * LWC[gi], a1 = sqv[gi + 1] + kap * LWC[gi + 1];
          double a2 = sqv[gi + 2] + kap * LWC[gi + 2], a3 = sqv[gi + 3] + kap * LWC[gi + 3];
          m0 = a0 > m0 ? a0 : m0; m1 = a1 > m1 ? a1 : m1;
          m2 = a2 > m2 ? a2 : m2; m3 = a3 > m3 ? a3 : m3;
        }
        for (; gi < nc; gi++) { double a = sqv[gi] + kap * LWC[gi]; m0 = a > m0 ? a : m0; }
        m0 = m1 > m0 ? m1 : m0; m2 = m3 > m2 ? m3 : m2;
        vmax = m2 > m0 ? m2 : m0;
        /* a NaN corner (skipped by the comparisons above) leaves SQM or LWM infinite: then
           this vertex bounds nothing */
        if (!(SQM[v] < INFINITY) || !(LWM < INFINITY)) vmax = INFINITY;
      }
      double val = ru(vmax) + CS[v];
      /* an undefined value discards this tangent point (the others are valid bounds) */
      if (!(val == val)) { lost = 1; break; }
      if (val > best) {
        best = val; bestv = v;
        /* the final bound of this tangent point is >= ru(best (1 + 2^-40)): if that is not
           below the best bound so far, the tangent point is discarded anyway */
        if (!(ru(best * (1.0 + 0x1p-40)) < ubest)) { lost = 1; break; }
      }
    }
    if (lost) continue;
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
  free(NODE); free(RC); free(RE); free(RL); free(LTMP); free(RLS); free(SQ); free(LWC); free(HAVE); free(SQM);
}
"""


#: K_H >= sup ||H|| = sup ||D T^-1|| over a (t, e) box and the whole parameter box, with
#: T = M_bar^-1 M = I + sum_j th_j T_j (th offsets from nominal) and D = D0 + sum_q th_q D_q, both
#: given as affine forms over the (t, e) box (see :mod:`dob_design.bounds.kappa2_local_h` for the argument).
C_HBOUND = r"""
#include <math.h>
#include <string.h>
#define MAXN 8
static const double RU = 1.0 + 0x1p-46, TA = 1e-300, E48 = 0x1p-48;
static inline double ru(double x) { return x * RU + TA; }
/* Cholesky of the symmetric n x n matrix A (row-major) into L; 0 if not positive (with
   full 0, only that answer: the last diagonal entry, whose sqrt decides nothing, is left) */
static int chol_to(const double *A, double *L, int n, int full) {
  for (int i = 0; i < n; i++)
    for (int j = 0; j <= i; j++) {
      double s = A[i * n + j];
      for (int k = 0; k < j; k++) s -= L[i * n + k] * L[j * n + k];
      if (i == j) {
        if (!(s > 0)) return 0;
        if (!full && i == n - 1) return 1;
        L[i * n + i] = sqrt(s);
      }
      else L[i * n + j] = s / L[j * n + j];
    }
  return 1;
}
static int chol(const double *A, double *L, int n) { return chol_to(A, L, n, 1); }
/* smallest k (approximately) with k^2 G >= D' D, given A = D' D: n = 2 closed form, else
   ||D L^-T||_F */
static double k_estimate_a(const double *D, const double *Ain, const double *G, int n) {
  double A[MAXN * MAXN];
  for (int i = 0; i < n * n; i++) A[i] = Ain[i];
  if (n == 2) {
    double dg = G[0] * G[3] - G[1] * G[2], da = A[0] * A[3] - A[1] * A[2];
    if (!(dg > 0)) return INFINITY;
    double b = A[0] * G[3] + A[3] * G[0] - 2 * A[1] * G[1];
    double disc = fmax(0.0, b * b - 4 * dg * fmax(0.0, da));
    return sqrt(fmax(0.0, (b + sqrt(disc)) / (2 * dg)));
  }
  double L[MAXN * MAXN];
  if (!chol(G, L, n)) return INFINITY;
  double F = 0;
  for (int r = 0; r < n; r++) {
    double w[MAXN];
    for (int j = 0; j < n; j++) {
      double s = D[r * n + j];
      for (int k = 0; k < j; k++) s -= w[k] * L[j * n + k];
      w[j] = s / L[j * n + j]; F += w[j] * w[j];
    }
  }
  return sqrt(F);
}
/* verified: 1 if k^2 Gs - A >= 0 for the exact values of the float inputs (A = D' D, Mg its
   magnitudes sum_r |D_ri D_rj|), where Gs = G - eG I (Rump-type test: floating Cholesky of
   X - alpha I succeeds, alpha covering the error of forming X and of the Cholesky itself) */
static int verify_a(const double *A, const double *Mg, const double *G, double eG, double k, int n) {
  double X[MAXN * MAXN], L[MAXN * MAXN], k2 = k * k, mag2 = 0, tr = 0;
  for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
    double s = A[i * n + j], m = Mg[i * n + j];
    double g = G[i * n + j] - (i == j ? eG : 0.0);
    X[i * n + j] = k2 * g - s;
    double mm = k2 * (fabs(G[i * n + j]) + (i == j ? eG : 0.0)) + m;
    mag2 += mm * mm; if (i == j) tr += mm;
  }
  double alpha = ru(0x1p-44 * (n + 1) * (tr + sqrt(mag2))) + 1e-280;
  for (int i = 0; i < n; i++) X[i * n + i] -= alpha;
  return chol_to(X, L, n, 0);
}
/* one vertex: D (row-major n x n), T (row-major), G = T' T0 + T0' T - T0' T0 (symmetrised), with
   the error bounds eD (Frobenius, of D) and eG (2-norm, of G) of their computation */
#include <stdlib.h>
/* The vertices SV of the sub-boxes are shared between neighbouring sub-boxes: D, T and their
   error terms at a vertex depend on the vertex alone and are computed once per distinct vertex
   (UV, nU rows; VI maps (s, iv) to its row), with the same operations as per (s, iv). */
void k2_hbound(long N, int n, int p, int pm, int d, const double *dforms, const double *tforms,
               const int *mpar, int nS, int nvS, const double *SC, const double *SV,
               const double *amax, double cT, double *KH, int nU, const double *UV,
               const int *VI) {
#ifdef K2_N
  if (n != K2_N || p != K2_P || d != K2_D || pm != K2_PM || nS != K2_NS || nvS != K2_NVS
      || nU != K2_NU) {
    for (long k = 0; k < N; k++) KH[k] = INFINITY;
    return;
  }
  n = K2_N; p = K2_P; d = K2_D; pm = K2_PM; nS = K2_NS; nvS = K2_NVS; nU = K2_NU;
#endif
  int NF = d + 2, nn = n * n;
  /* a vertex value c_0 + sum_q th_q c_q (q < p for D, < pm for T) errs by at most (p + 1) u
     times its magnitudes cm (p products, p additions, each partial bounded by cm): 2^-48
     covers p <= 31, beyond the factor grows with p (the same numbers up to p = 30) */
  const double ED = fmax(E48, (p + 2) * 0x1p-53), ET = fmax(E48, (pm + 2) * 0x1p-53);
  (void)SV;
  double *UD = malloc(sizeof(double) * (nU * nn + 1)), *UT = malloc(sizeof(double) * (nU * nn + 1));
  double *UA = malloc(sizeof(double) * (nU * nn + 1)), *UM = malloc(sizeof(double) * (nU * nn + 1));
  double *UE = malloc(sizeof(double) * (nU + 1));
  for (long k = 0; k < N; k++) {
    const double *fd = dforms + k * (long)(nn * (p + 1)) * NF;
    const double *ft = tforms + k * (long)(nn * pm) * NF;
    double dD2 = 0, dT2 = 0, cD2 = 0;
    for (int i = 0; i < nn; i++) {
      double s = 0, cm = fabs(fd[i * NF]);
      for (int j = 0; j < d; j++) s += fabs(fd[i * NF + 1 + j]);
      s += fd[i * NF + d + 1];
      for (int q = 0; q < p; q++) {
        const double *f = fd + ((q + 1) * nn + i) * NF; double t = 0;
        for (int j = 0; j < d; j++) t += fabs(f[1 + j]);
        s += amax[q] * (t + f[d + 1]); cm += amax[q] * fabs(f[0]);
      }
      s = ru(s + ED * cm); dD2 += s * s; cD2 += cm * cm;
      double st = 0, tm = (i % (n + 1) == 0) ? 1.0 : 0.0;
      for (int q = 0; q < pm; q++) {
        const double *f = ft + (q * nn + i) * NF; double t = 0;
        for (int j = 0; j < d; j++) t += fabs(f[1 + j]);
        st += amax[mpar[q]] * (t + f[d + 1]); tm += amax[mpar[q]] * fabs(f[0]);
      }
      st = ru(st + ET * tm); dT2 += st * st;
    }
    double dD = ru(sqrt(ru(dD2))), dT = ru(sqrt(ru(dT2)));
    if (!(dD < INFINITY) || !(dT < INFINITY)) { KH[k] = INFINITY; continue; }
    for (int u = 0; u < nU; u++) {
      const double *th = UV + (long)u * p;
      double *D = UD + u * nn, *T = UT + u * nn, *A = UA + u * nn, *Mg = UM + u * nn, eT2 = 0;
      for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
        int e = j * n + i;
        double v = fd[e * NF];
        for (int q = 0; q < p; q++) v += th[q] * fd[((q + 1) * nn + e) * NF];
        D[i * n + j] = v;
        double t = (i == j) ? 1.0 : 0.0, tm = fabs(t);
        for (int q = 0; q < pm; q++) { double c = th[mpar[q]] * ft[(q * nn + e) * NF]; t += c; tm += fabs(c); }
        T[i * n + j] = t; eT2 += (ET * tm) * (ET * tm);
      }
      UE[u] = eT2;
      for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
        double s = 0, m = 0;
        for (int r = 0; r < n; r++) { s += D[r * n + i] * D[r * n + j]; m += fabs(D[r * n + i] * D[r * n + j]); }
        A[i * n + j] = s; Mg[i * n + j] = m;
      }
    }
    double kmax = 0; int bad = 0;
    for (int s = 0; s < nS && !bad; s++) {
      const double *th0 = SC + (long)s * p;
      double T0[MAXN * MAXN], T0a = 0;
      for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
        int e = j * n + i;
        double v = (i == j) ? 1.0 : 0.0;
        for (int q = 0; q < pm; q++) v += th0[mpar[q]] * ft[(q * nn + e) * NF];
        T0[i * n + j] = v; T0a += v * v;
      }
      T0a = sqrt(T0a);
      for (int iv = 0; iv < nvS && !bad; iv++) {
        int u = VI[s * nvS + iv];
        const double *D = UD + u * nn, *T = UT + u * nn;
        double G[MAXN * MAXN], eT2 = UE[u], gm2 = 0;
        for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
          double a = 0, b = 0, c = 0, m = 0;
          for (int r = 0; r < n; r++) {
            a += T[r * n + i] * T0[r * n + j]; b += T0[r * n + i] * T[r * n + j];
            c += T0[r * n + i] * T0[r * n + j];
            m += fabs(T[r * n + i] * T0[r * n + j]) + fabs(T0[r * n + i] * T[r * n + j])
                 + fabs(T0[r * n + i] * T0[r * n + j]);
          }
          G[i * n + j] = a + b - c; gm2 += m * m;
        }
        for (int i = 0; i < n; i++) for (int j = 0; j < i; j++)
          G[i * n + j] = G[j * n + i] = 0.5 * (G[i * n + j] + G[j * n + i]);
        double kv = k_estimate_a(D, UA + u * nn, G, n);
        kv = ru(kv * (1.0 + 0x1p-20)) + 1e-300;
        double eG = ru(2.0 * ru(T0a * 1.0000001) * ru(sqrt(eT2)) + E48 * sqrt(gm2)) + 1e-300;
        if (!(kv < INFINITY) || !verify_a(UA + u * nn, UM + u * nn, G, eG, kv, n)) { bad = 1; break; }
        if (kv > kmax) kmax = kv;
      }
    }
    double kfin = kmax;
    (void)cD2;
    if (bad) { KH[k] = INFINITY; continue; }
    KH[k] = ru(ru(kfin * ru(1.0 + ru(dT * cT)) + ru(dD * cT)) * (1.0 + 0x1p-40));
  }
  free(UD); free(UT); free(UA); free(UM); free(UE);
}
"""
