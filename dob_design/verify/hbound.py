"""The checker's local bound of sup ||H|| over a (t, e) box and the whole parameter box.

d/dt eta* = g + H eta~ (Theorem 2) with ``H = D B``, ``D = d eta*/d e2`` affine in theta and
``B = -M^-1 M_bar = -T^-1``, ``T = M_bar^-1 M = I + sum_j th_j T_j(y)`` (th the offsets of theta
from its nominal value; M affine in theta).  The factorisation is the structural proof
``h_factor_proved`` of :mod:`dob_design.quasi_steady_state`; the affine structure is checked
here on the expression graph.  Written here, independent of tune's evaluators (affine forms
and the generated C of :mod:`dob_design.bounds.kappa2`): the verifier's Taylor forms and
closed forms in interval arithmetic rounded outward (:mod:`dob_design.rigorous.rounding`).

Per box Y of y = (t, e) with centre c (radii r):

1. at the centre, for every sub-box S of the parameters M depends on (``cells`` per parameter,
   times the whole range of the parameters only D depends on), with any fixed matrix T0:
   ``T' T >= G = T0' T + T' T0 - T0' T0`` ((T - T0)'(T - T0) >= 0), G affine in th.  The
   matrix ``[[k I, D], [D', k G]]`` is affine in th, so it is positive semidefinite on S as soon
   as it is at the vertices of S, i.e. ``k^2 >= lambda_max(D_v' D_v, G_v)`` (the largest
   generalised eigenvalue, G_v > 0); then ``D' D <= k^2 G <= k^2 T' T`` on S, so
   ``||D(c, th) T(c, th)^-1|| <= k``.  For n = 2 the eigenvalue has the closed form
   ``(b + sqrt(b^2 - 4 det G det A)) / (2 det G)``, ``A = D' D``,
   ``b = a11 g22 + a22 g11 - 2 a12 g12``, evaluated in interval arithmetic.  k_c = max over S;
2. the rest of the box by first-order Taylor forms of the blocks D_q, T_j
   (:mod:`dob_design.verify.taylor`): ``D(y, th) = D_c(th) + dD``, ``T(y, th) = T_c(th) + dT``
   with D_c, T_c the forms' centres (affine in th, the matrices of step 1) and
   ``|dD| <= sum_i |A_i(th)| + e(th)`` entrywise over the box and the parameter box (the same
   for T), so
   ``D T^-1 = D_c T_c^-1 (I - dT T^-1) + dD T^-1`` and, with ``||T^-1|| = ||M^-1 M_bar|| <= c_MM``
   (the certificate's norm_Minv_Mbar, re-checked by verify),

       sup over Y x Theta of ||H|| <= k_c (1 + ||dT|| c_MM) + ||dD|| c_MM.

The loss is second order in the sub-box widths (the term (T - T0)'(T - T0)) and first order
in the radii r of Y.
"""

from __future__ import annotations

import itertools

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..rigorous.rounding import down_array as dn, up_array as up, up_nonneg
from .taylor import TaylorFunction

__all__ = ["HBound"]


def _mul(al, ah, bl, bh):
    """Interval product rounded outward (NaN from 0 * inf: the whole line)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p1, p2, p3, p4 = al * bl, al * bh, ah * bl, ah * bh
        lo = np.minimum(np.minimum(p1, p2), np.minimum(p3, p4))
        hi = np.maximum(np.maximum(p1, p2), np.maximum(p3, p4))
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return dn(lo), up(hi)


def _mulc(c, bl, bh):
    """[b] times the exact float c (arrays broadcast)."""
    with np.errstate(invalid="ignore", over="ignore"):
        p, q = c * bl, c * bh
    lo, hi = np.minimum(p, q), np.maximum(p, q)
    lo = np.where(np.isnan(lo), -np.inf, lo)
    hi = np.where(np.isnan(hi), np.inf, hi)
    return dn(lo), up(hi)


def _add(a, b):
    with np.errstate(invalid="ignore"):
        lo, hi = a[0] + b[0], a[1] + b[1]
    return dn(np.where(np.isnan(lo), -np.inf, lo)), up(np.where(np.isnan(hi), np.inf, hi))


def _sub(a, b):
    return _add(a, (-b[1], -b[0]))


def _sq(al, ah):
    lo = np.where((al <= 0) & (ah >= 0), 0.0, np.minimum(al * al, ah * ah))
    return np.maximum(dn(lo), 0.0), up(np.maximum(al * al, ah * ah))


def _mag(lo, hi):
    return np.maximum(np.abs(lo), np.abs(hi))


def _sqrt_up(x):
    return up(np.sqrt(up(np.maximum(x, 0.0))))


def _norm2_nonneg(Z):
    """Upper bound of ||X||_2 over every X with |X| <= Z entrywise (Z >= 0, (..., n, n)):
    ||X||_2 <= || |X| ||_2 <= ||Z||_2 (Perron-Frobenius), ||Z||_2^2 the largest eigenvalue of
    Z' Z in closed form for n = 2 (rounded up; it grows with every entry of the nonnegative
    Z' Z, so upper bounds of the entries suffice), the Frobenius norm otherwise."""
    F = up((Z * Z).sum(axis=(-1, -2)) * (1 + 2.0**-48))
    frob = _sqrt_up(F)
    if Z.shape[-1] != 2:
        return np.where(np.isfinite(frob), frob, np.inf)
    a = up(Z[..., 0, 0] ** 2 + Z[..., 1, 0] ** 2)
    d = up(Z[..., 0, 1] ** 2 + Z[..., 1, 1] ** 2)
    b = up(Z[..., 0, 0] * Z[..., 0, 1] + Z[..., 1, 0] * Z[..., 1, 1])
    h = 0.5 * (a + d)
    ad = up(np.abs(a - d))
    rad = _sqrt_up(up(up(0.25 * up(ad * ad)) + up(b * b)))
    lam = up(up(h * (1 + 2.0**-50)) + rad)
    out = np.minimum(frob, _sqrt_up(lam))
    return np.where(np.isfinite(out), out, np.inf)


def _grid(lo, hi, m):
    """Float edges of ``m`` cells of [lo, hi] (ends exact)."""
    e = np.linspace(lo, hi, m + 1)
    e[0], e[-1] = lo, hi
    return e


class HBound:
    """K_H >= sup ||H(y, theta)|| over (t, e) boxes and the whole parameter box (module
    docstring); ``cells`` sub-boxes per parameter M depends on.

    Raises
    ------
    SolverError
        When the structure the bound relies on does not hold for this problem (H = D B not
        proved, M or D not affine in theta) or n != 2 (no closed form here).
    """

    def __init__(self, qss, cells: int = 2):
        model, n = qss.problem.model, qss.problem.model.n
        if n != 2:
            raise SolverError("verify: the local bound of ||H|| is written for n = 2")
        if not getattr(qss, "h_factor_proved", False):
            raise SolverError("verify: H = D (-M^-1 M_bar) is not proved for this problem")
        y = ca.vertcat(qss.t, qss.e)
        th = qss.theta
        q = qss.problem.reference.derivatives[0] - qss.e[:n]
        Mx = ca.densify(model.M(q, th))
        D = ca.densify(ca.jacobian(qss.eta_star_closed, qss.e)[:, n:])
        if (ca.depends_on(ca.jacobian(ca.vec(Mx), th), th)
                or ca.depends_on(ca.jacobian(ca.vec(D), th), th)):
            raise SolverError("verify: M or D is not affine in theta")
        box = model.theta_box
        # every parameter whose range is not the nominal value alone
        wide = (box[:, 1] > box[:, 0]) | (box[:, 0] != model.theta_nominal)
        nom = ca.DM(model.theta_nominal)
        mpar = [j for j in range(model.n_theta) if wide[j] and ca.depends_on(Mx, th[j])]
        dpar = [j for j in range(model.n_theta)
                if wide[j] and ca.depends_on(D, th[j]) and j not in mpar]
        hpar = mpar + dpar
        self.n, self.km, self.kd = n, len(mpar), len(dpar)
        Mb = ca.substitute(Mx, th, nom)
        Mbi = ca.inv(Mb)
        blocks = [ca.substitute(D, th, nom)]
        blocks += [ca.substitute(ca.reshape(ca.jacobian(ca.vec(D), th[j]), n, n), th, nom)
                   for j in hpar]
        blocks += [ca.substitute(ca.mtimes(Mbi, ca.reshape(ca.jacobian(ca.vec(Mx), th[j]), n, n)),
                                 th, nom) for j in mpar]
        z = ca.densify(ca.vertcat(*[ca.vec(b) for b in blocks]))
        self.nb = len(blocks)
        self.TZ = TaylorFunction(ca.Function("h_coef", [y], [z]))
        self.d = y.numel()
        off_lo = dn(box[hpar, 0] - model.theta_nominal[hpar])
        off_hi = up(box[hpar, 1] - model.theta_nominal[hpar])
        self.off_lo, self.off_hi = off_lo, off_hi
        # grid points of the M-parameters (cells per parameter) times the ends of the others;
        # every sub-box: its vertex indices into the points and its centre
        edges = [_grid(off_lo[i], off_hi[i], cells) for i in range(self.km)]
        edges += [np.array([off_lo[i], off_hi[i]]) for i in range(self.km, len(hpar))]
        shape = [e.size for e in edges]
        pts = np.array(list(itertools.product(*edges))).reshape(-1, len(hpar))
        self.points = pts                                          # (P, k) offsets
        index = np.arange(pts.shape[0]).reshape(shape) if pts.size else np.zeros(0, int)
        cells_idx, centres = [], []
        for cell in itertools.product(range(cells), repeat=self.km):
            corner = [v for v in itertools.product((0, 1), repeat=len(hpar))]
            ids = [index[tuple(c + s for c, s in zip(cell, cv[:self.km])) + tuple(cv[self.km:])]
                   for cv in corner]
            cells_idx.append(ids)
            centres.append([0.5 * (edges[i][cell[i]] + edges[i][cell[i] + 1])
                            for i in range(self.km)])
        self.cell_vertices = np.array(cells_idx)                   # (nS, 2^k)
        self.cell_centres = np.array(centres).reshape(len(cells_idx), self.km)

    def _mats(self, X):
        """Column-major blocks (nb n^2, N) -> (N, nb, n, n) (row, column last)."""
        n = self.n
        Y = X.reshape(self.nb, n, n, -1)                            # [block, col, row, N]
        return np.transpose(Y, (3, 0, 2, 1))

    def _at(self, cl, ch, offsets, first, count, base=None):
        """Intervals of base + sum_j offsets[..., j] X_{first + j} (X the blocks; offsets
        exact floats (P, count)): arrays (N, P, n, n)."""
        lo = np.zeros(cl.shape[:1] + (offsets.shape[0],) + cl.shape[2:]) if base is None else \
            np.broadcast_to(base[0][:, None], cl.shape[:1] + (offsets.shape[0],) + cl.shape[2:])
        hi = np.zeros_like(lo) if base is None else \
            np.broadcast_to(base[1][:, None], lo.shape)
        acc = (lo, hi)
        for j in range(count):
            c = offsets[:, j][None, :, None, None]
            acc = _add(acc, _mulc(c, cl[:, None, first + j], ch[:, None, first + j]))
        return acc

    def centre_bound(self, zl, zh) -> np.ndarray:
        """k_c >= sup over the parameter box of ||D(th) T(th)^-1|| for D = D_0 + sum th_j D_j,
        T = I + sum th_j T_j with the coefficient blocks in the intervals [zl, zh]
        ((nb n^2, N), column-major blocks as :attr:`Z` returns them)."""
        n, km, kd = self.n, self.km, self.kd
        k = km + kd
        cl, ch = self._mats(zl), self._mats(zh)                    # (N, nb, n, n)
        N = cl.shape[0]
        P = self.points
        Dv = self._at(cl, ch, P, 1, k, base=(cl[:, 0], ch[:, 0]))      # (N, P, n, n)
        eye = np.broadcast_to(np.eye(n), (N, n, n))
        Tv = self._at(cl, ch, P[:, :km], 1 + k, km, base=(eye, eye))
        # A = D' D at every point (symmetric: a11, a12, a22)
        def col_dot(X, i, j):
            acc = None
            for r in range(n):
                t = (_sq(X[0][..., r, i], X[1][..., r, i]) if i == j else
                     _mul(X[0][..., r, i], X[1][..., r, i], X[0][..., r, j], X[1][..., r, j]))
                acc = t if acc is None else _add(acc, t)
            return acc
        a11, a12, a22 = col_dot(Dv, 0, 0), col_dot(Dv, 0, 1), col_dot(Dv, 1, 1)
        detA = _sub(_mul(*a11, *a22), _sq(*a12))
        mid_T = 0.5 * cl[:, 1 + k:] + 0.5 * ch[:, 1 + k:]              # (N, km, n, n)
        CV = self.cell_vertices                                         # (nS, V)
        # T0 per sub-box: any fixed matrix (float; its choice only affects the tightness)
        T0 = np.eye(n) + np.einsum("sj,Njab->Nsab", self.cell_centres, mid_T)
        T0 = T0[:, :, None]                                             # (N, nS, 1, n, n)
        Tl, Th = Tv[0][:, CV], Tv[1][:, CV]                             # (N, nS, V, n, n)

        def g(i, j):
            """G = T0' T + T' T0 - T0' T0, entry (i, j):
            sum_r T0_ri T_rj + T_ri T0_rj - T0_ri T0_rj."""
            acc = None
            for r in range(n):
                t = _add(_mulc(T0[..., r, i], Tl[..., r, j], Th[..., r, j]),
                         _mulc(T0[..., r, j], Tl[..., r, i], Th[..., r, i]))
                c = T0[..., r, i] * T0[..., r, j]
                t = _sub(t, (dn(c), up(c)))
                acc = t if acc is None else _add(acc, t)
            return acc
        g11, g12, g22 = g(0, 0), g(0, 1), g(1, 1)                      # (N, nS, V)
        detG = _sub(_mul(*g11, *g22), _sq(*g12))
        A11 = (a11[0][:, CV], a11[1][:, CV])
        A12 = (a12[0][:, CV], a12[1][:, CV])
        A22 = (a22[0][:, CV], a22[1][:, CV])
        b = _sub(_add(_mul(*A11, *g22), _mul(*A22, *g11)), _mulc(2.0, *_mul(*A12, *g12)))
        dA_lo = np.maximum(detA[0][:, CV], 0.0)
        q_lo = np.maximum(dn(4.0 * dn(detG[0] * dA_lo)), 0.0)
        bm = _mag(*b)
        disc = up(up(bm * bm) - q_lo)
        with np.errstate(divide="ignore", invalid="ignore"):
            lv = up(up(bm + _sqrt_up(disc)) / dn(2.0 * detG[0]))
        ok = (g11[0] > 0) & (detG[0] > 0) & np.isfinite(lv)
        lv = np.where(ok, np.maximum(lv, 0.0), np.inf)
        lam = lv.max(axis=2)                                           # (N, nS)
        kc = _sqrt_up(lam.max(axis=1))
        return np.where(np.isfinite(kc), kc, np.inf)

    def spread(self, C, R):
        """The coefficient blocks at the centres (float matrices, the exact affine functions of
        th that step 1 bounds) and entrywise bounds ||dD||, ||dT|| of the rest over the boxes
        C + R eps and the parameter box, from the first-order Taylor forms of the blocks:
        ``|Z(y) - c| <= sum_i |A_i| + e`` per block, combined over th in the box."""
        n, km, kd = self.n, self.km, self.kd
        k = km + kd
        (c, A, e), = self.TZ(C, R)                                     # (m, N), (d, m, N)
        N = C.shape[1]
        d = A.shape[0]
        om = 0.5 * self.off_lo + 0.5 * self.off_hi
        orad = up(np.maximum(self.off_hi - om, om - self.off_lo))
        A = A.reshape(d, self.nb, n * n, N)
        e = e.reshape(self.nb, n * n, N)
        def part(first, count, base):
            lin = A[:, 0] if base else np.zeros_like(A[:, 0])
            rest = e[0].copy() if base else np.zeros_like(e[0])
            lin = lin.copy()
            for j in range(count):
                lin = lin + om[j] * A[:, first + j]
                rest = rest + orad[j] * np.abs(A[:, first + j]).sum(axis=0) \
                    + (abs(om[j]) + orad[j]) * e[first + j]
            tot = np.abs(lin).sum(axis=0) + rest
            # the products and sums above: 3 (d + 2 k) operations on nonnegative terms or
            # relative errors of the terms, covered by a factor
            scale = np.abs(A[:, 0]).sum(axis=0) if base else 0.0
            for j in range(count):
                scale = scale + (abs(om[j]) + orad[j]) * np.abs(A[:, first + j]).sum(axis=0)
            tot = up_nonneg(tot + (3 * (d + 2 * count) + 4) * 2.0**-52 * scale,
                            3 * (d + 2 * count) + 4)
            Z = tot.reshape(n, n, N)                                  # [col, row, N]
            return np.transpose(Z, (2, 1, 0))
        dD = _norm2_nonneg(part(1, k, True))
        dT = _norm2_nonneg(part(1 + k, km, False))
        return c, dD, dT

    def bound(self, L, H, c_MM: float) -> np.ndarray:
        """K_H over each box [L, H] ((d, N) arrays), ``c_MM`` >= sup ||M^-1 M_bar|| over them and
        the parameter box; inf where not proved."""
        L = np.asarray(L, float)
        H = np.asarray(H, float)
        if L.shape[1] == 0:
            return np.zeros(0)
        C = np.minimum(np.maximum(0.5 * L + 0.5 * H, L), H)
        R = up(np.maximum(H - C, C - L))
        c, dD, dT = self.spread(C, R)
        kc = self.centre_bound(c, c)
        K = up(up(kc * up(1.0 + up(dT * c_MM))) + up(dD * c_MM))
        return np.where(np.isfinite(K), K, np.inf)
