"""C source of the kappa2 vertex-bound kernel (see :class:`dob_design.bounds.kappa2._Kappa2Problem`)."""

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


#: K_H >= sup ||H|| = sup ||D T^-1|| over a (t, e) box and the whole parameter box, with
#: T = M_bar^-1 M = I + sum_j th_j T_j (th offsets from nominal) and D = D0 + sum_q th_q D_q, both
#: given as affine forms over the (t, e) box (see _Kappa2Problem.h_bound for the argument).
_C_HBOUND = r"""
#include <math.h>
#include <string.h>
#define MAXN 8
static const double RU = 1.0 + 0x1p-46, TA = 1e-300, E48 = 0x1p-48;
static inline double ru(double x) { return x * RU + TA; }
/* Cholesky of the symmetric n x n matrix A (row-major) into L; 0 if not positive */
static int chol(const double *A, double *L, int n) {
  for (int i = 0; i < n; i++)
    for (int j = 0; j <= i; j++) {
      double s = A[i * n + j];
      for (int k = 0; k < j; k++) s -= L[i * n + k] * L[j * n + k];
      if (i == j) { if (!(s > 0)) return 0; L[i * n + i] = sqrt(s); }
      else L[i * n + j] = s / L[j * n + j];
    }
  return 1;
}
/* smallest k (approximately) with k^2 G >= D' D: n = 2 closed form, else ||D L^-T||_F */
static double k_estimate(const double *D, const double *G, int n) {
  double A[MAXN * MAXN];
  for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
    double s = 0; for (int r = 0; r < n; r++) s += D[r * n + i] * D[r * n + j]; A[i * n + j] = s; }
  if (n == 2) {
    double dg = G[0] * G[3] - G[1] * G[2], da = A[0] * A[3] - A[1] * A[2];
    if (!(dg > 0)) return INFINITY;
    double b = A[0] * G[3] + A[3] * G[0] - 2 * A[1] * G[1];
    double disc = fmax(0.0, b * b - 4 * dg * fmax(0.0, da));
    return sqrt(fmax(0.0, (b + sqrt(disc)) / (2 * dg)));
  }
  double L[MAXN * MAXN];
  if (!chol(G, L, n)) return INFINITY;
  /* W = D L^-T: solve W L' = D row by row (forward substitution) */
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
/* verified: 1 if k^2 Gs - D' D >= 0 for the exact values of the float inputs, where
   Gs = G - eG I (Rump-type test: floating Cholesky of X - alpha I succeeds, alpha covering the
   error of forming X and of the Cholesky itself) */
static int verify(const double *D, const double *G, double eG, double k, int n) {
  double X[MAXN * MAXN], L[MAXN * MAXN], k2 = k * k, mag2 = 0, tr = 0;
  for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
    double s = 0, m = 0;
    for (int r = 0; r < n; r++) { s += D[r * n + i] * D[r * n + j]; m += fabs(D[r * n + i] * D[r * n + j]); }
    double g = G[i * n + j] - (i == j ? eG : 0.0);
    X[i * n + j] = k2 * g - s;
    double mm = k2 * (fabs(G[i * n + j]) + (i == j ? eG : 0.0)) + m;
    mag2 += mm * mm; if (i == j) tr += mm;
  }
  double alpha = ru(0x1p-44 * (n + 1) * (tr + sqrt(mag2))) + 1e-280;
  for (int i = 0; i < n; i++) X[i * n + i] -= alpha;
  return chol(X, L, n);
}
/* one vertex: D (row-major n x n), T (row-major), G = T' T0 + T0' T - T0' T0 (symmetrised), with
   the error bounds eD (Frobenius, of D) and eG (2-norm, of G) of their computation */
void k2_hbound(long N, int n, int p, int pm, int d, const double *dforms, const double *tforms,
               const int *mpar, int nS, int nvS, const double *SC, const double *SV,
               const double *amax, double cT, double *KH) {
  int NF = d + 2, nn = n * n;
  for (long k = 0; k < N; k++) {
    const double *fd = dforms + k * (long)(nn * (p + 1)) * NF;
    const double *ft = tforms + k * (long)(nn * pm) * NF;
    /* uniform bounds of the (t, e)-variation: |D - Dhat| <= sD, |T - That| <= sT entrywise,
       plus the float error of the vertex combinations (magnitudes times 2^-48) */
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
      s = ru(s + E48 * cm); dD2 += s * s; cD2 += cm * cm;
      double st = 0, tm = (i % (n + 1) == 0) ? 1.0 : 0.0;
      for (int q = 0; q < pm; q++) {
        const double *f = ft + (q * nn + i) * NF; double t = 0;
        for (int j = 0; j < d; j++) t += fabs(f[1 + j]);
        st += amax[mpar[q]] * (t + f[d + 1]); tm += amax[mpar[q]] * fabs(f[0]);
      }
      st = ru(st + E48 * tm); dT2 += st * st;
    }
    double dD = ru(sqrt(ru(dD2))), dT = ru(sqrt(ru(dT2)));
    if (!(dD < INFINITY) || !(dT < INFINITY)) { KH[k] = INFINITY; continue; }
    double kmax = 0; int bad = 0;
    /* every vertex is verified with its own (inflated) estimate k_v; the LMI at a vertex then
       holds for every k >= k_v (G_v >= D_v' D_v / k_v^2 >= 0), so for their maximum */
    for (int s = 0; s < nS && !bad; s++) {
      const double *th0 = SC + (long)s * p;
      double T0[MAXN * MAXN], T0a = 0;
      for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
        int e = j * n + i; /* column-major storage of the forms */
        double v = (i == j) ? 1.0 : 0.0;
        for (int q = 0; q < pm; q++) v += th0[mpar[q]] * ft[(q * nn + e) * NF];
        T0[i * n + j] = v; T0a += v * v;
      }
      T0a = sqrt(T0a);
      for (int iv = 0; iv < nvS && !bad; iv++) {
        const double *th = SV + ((long)s * nvS + iv) * p;
        double D[MAXN * MAXN], T[MAXN * MAXN], G[MAXN * MAXN], eT2 = 0, gm2 = 0;
        for (int i = 0; i < n; i++) for (int j = 0; j < n; j++) {
          int e = j * n + i;
          double v = fd[e * NF];
          for (int q = 0; q < p; q++) v += th[q] * fd[((q + 1) * nn + e) * NF];
          D[i * n + j] = v;
          double t = (i == j) ? 1.0 : 0.0, tm = fabs(t);
          for (int q = 0; q < pm; q++) { double c = th[mpar[q]] * ft[(q * nn + e) * NF]; t += c; tm += fabs(c); }
          T[i * n + j] = t; eT2 += (E48 * tm) * (E48 * tm);
        }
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
        /* the exact G is symmetric; both computed entries are within the error bound of it */
        for (int i = 0; i < n; i++) for (int j = 0; j < i; j++)
          G[i * n + j] = G[j * n + i] = 0.5 * (G[i * n + j] + G[j * n + i]);
        double kv = k_estimate(D, G, n);
        kv = ru(kv * (1.0 + 0x1p-20)) + 1e-300;
        /* ||G computed - G exact|| <= 2 ||T0|| ||T computed - T exact|| + rounding of the
           products */
        double eG = ru(2.0 * ru(T0a * 1.0000001) * ru(sqrt(eT2)) + E48 * sqrt(gm2)) + 1e-300;
        if (!(kv < INFINITY) || !verify(D, G, eG, kv, n)) { bad = 1; break; }
        if (kv > kmax) kmax = kv;
      }
    }
    double kfin = kmax;
    (void)cD2;
    if (bad) { KH[k] = INFINITY; continue; }
    /* ||T^-1|| = ||M^-1 M_bar|| <= cT everywhere (certified globally): ||D T^-1 x|| <=
       ||Dhat z|| + dD ||z|| with z = T^-1 x, ||Dhat z|| <= k ||That z|| <= k (||x|| + dT ||z||) */
    KH[k] = ru(ru(kfin * ru(1.0 + ru(dT * cT)) + ru(dD * cT)) * (1.0 + 0x1p-40));
  }
}
"""
