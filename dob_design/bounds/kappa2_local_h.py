"""The local bound K_H >= sup ||H|| of the kappa2 bound (:mod:`dob_design.bounds.kappa2_problem`).

H = D B with B = -M^-1 M_bar = -T^-1, T = M_bar^-1 M = I + sum_j th_j T_j(y) (M affine in theta,
th the offsets from nominal) and D = D0(y) + sum_q th_q D_q(y).  Over a (t, e) box, with Dhat,
That the centres of the affine forms (affine in th) and dD, dT uniform bounds of the rest: on
each sub-box S of the M-parameters (centre T0 = That(th_S)), G = That' T0 + T0' That - T0' T0
<= That' That ((That - T0)'(That - T0) >= 0) is affine in th, so [[k I, Dhat], [Dhat', k G]] >= 0
at the vertices of S x (other parameters) holds on the whole sub-box: ||Dhat z|| <= k ||That z||
there for every z.  With ||T^-1|| = ||M^-1 M_bar|| <= c_MM everywhere,
||H|| <= k (1 + dT c_MM) + dD c_MM.  The vertex inequalities are checked in floating point with a
Rump-type Cholesky test whose shift covers the rounding of forming them (kernel ``k2_hbound`` of
:mod:`dob_design.bounds.kappa2_kernel`).
"""

from __future__ import annotations

import ctypes
import itertools

import casadi as ca
import numpy as np

from ..errors import InputError
from ..rigorous.affine import AffineFunction, box_form_inputs
from ..rigorous.compiled import DOUBLE_P as _dp
from ..rigorous.compiled import INT_P as _ip
from ..rigorous.compiled import as_double_p as _ptr
from ..rigorous.compiled import build_library, split_runs
from .kappa2_kernel import C_HBOUND, specialised
from .kappa2_steps import offset_box

__all__ = ["LocalH", "unique_rows"]



def unique_rows(keys: np.ndarray):
    """``np.unique(keys, axis=0, return_inverse=True)`` for an int64 array (M, k), the same
    rows in the same (lexicographic) order: the rows are packed into one int64 each, column 0
    most significant, when their ranges fit in 62 bits (the packing is then monotone in the
    lexicographic order), otherwise np.unique on the rows."""
    if keys.shape[0]:
        lo = keys.min(axis=0)
        span = keys.max(axis=0) - lo
        bits = [int(x).bit_length() for x in span]
        if sum(bits) <= 62:
            packed = np.zeros(keys.shape[0], dtype=np.int64)
            for j, b in enumerate(bits):
                if b:
                    packed = (packed << b) | (keys[:, j] - lo[j])
            _, first, inv = np.unique(packed, return_index=True, return_inverse=True)
            return keys[first], inv.ravel()
    uk, inv = np.unique(keys, axis=0, return_inverse=True)
    return uk, inv.ravel()


class LocalH:
    """K_H >= sup ||H|| over (t, e) boxes and the whole parameter box (module docstring).

    Build with :meth:`build` (None where the bound does not apply); :meth:`bound` per box,
    :meth:`cached` per dyadic ancestor cell of the starting grid.
    """

    #: most vertex inequalities per box (sub-box grid of the M-parameters)
    VERTEX_CAP = 432

    def __init__(self, fn, t_aa, mpar, SC, SV, amax, m, UV, VI, n: int, p: int, c_T: float):
        self.fn, self.t_aa, self.mpar, self.SC, self.SV = fn, t_aa, mpar, SC, SV
        self.amax, self.m, self.UV, self.VI = amax, m, UV, VI
        self.n, self.p, self.c_T = n, p, float(c_T)
        self.cache: dict = {}

    @classmethod
    def build(cls, qss, y, D, c_T: float, cap: int | None = None) -> "LocalH | None":
        """The bound for the quasi-steady state ``qss`` over the (t, e) symbol ``y`` with
        D = d eta*_closed / d e2 (``D``), or None where it does not apply (M not affine in
        theta, H = D (-T^-1) not proved on the expression graph, no compiler)."""
        model = qss.problem.model
        n, p = model.n, model.n_theta
        try:
            q = qss.problem.reference.derivatives[0] - qss.e[:n]
            Mx = ca.densify(model.M(q, qss.theta))
            if ca.depends_on(ca.jacobian(ca.vec(Mx), qss.theta), qss.theta):
                return None
            width = model.theta_box[:, 1] > model.theta_box[:, 0]
            mpar = [j for j in range(p) if width[j] and ca.depends_on(Mx, qss.theta[j])]
            dpar = [j for j in range(p) if width[j] and ca.depends_on(D, qss.theta[j])]
            # parameters of zero width: D and T are evaluated at their (nominal) value
            Mb = ca.substitute(Mx, qss.theta, ca.DM(model.theta_nominal))
            Mbi = ca.inv(Mb) if n <= 3 else ca.solve(Mb, ca.SX.eye(n))
            Tj = [ca.densify(ca.mtimes(Mbi, ca.reshape(ca.jacobian(ca.vec(Mx), qss.theta[j]), n, n)))
                  for j in mpar]
            if not mpar:
                return None
            taug = ca.Function("T_aug", [y], [ca.densify(ca.vertcat(*[ca.vec(T) for T in Tj]))])
            t_aa = AffineFunction(taug, use_c=True)
            if not t_aa.compiled:
                return None
            # H = D (-T^-1) proved on the expression graph (quasi_steady_state.prove_h_factor)
            if not getattr(qss, "h_factor_proved", False):
                return None
        except (InputError, RuntimeError):
            return None
        # sub-box grid of the M-parameters; vertices of the other parameters D depends on
        others = [j for j in dpar if j not in mpar]
        if cap is None:
            cap = cls.VERTEX_CAP
        nv_o = 2 ** len(others)
        m = 1
        while m < 4 and (m + 1) ** len(mpar) * 2 ** len(mpar) * nv_o <= cap:
            m += 1
        # the offsets of the parameter box, rounded outward where the float differences do
        # not contain the exact ones (the vertex inequalities prove the sub-boxes they span)
        vlo, vhi = offset_box(model.theta_box[:, 0], model.theta_box[:, 1], model.theta_nominal)
        edges = [np.linspace(vlo[j], vhi[j], m + 1) for j in mpar]
        edges = [np.concatenate([[vlo[j]], ed[1:-1], [vhi[j]]]) for j, ed in zip(mpar, edges)]
        SC, SV = [], []
        for cell in itertools.product(range(m), repeat=len(mpar)):
            c = np.zeros(p)
            for k, j in enumerate(mpar):
                c[j] = 0.5 * (edges[k][cell[k]] + edges[k][cell[k] + 1])
            SC.append(c)
            verts = []
            for corner in itertools.product((0, 1), repeat=len(mpar) + len(others)):
                v = np.zeros(p)
                for k, j in enumerate(mpar):
                    v[j] = edges[k][cell[k] + corner[k]]
                for k, j in enumerate(others):
                    v[j] = (vlo[j], vhi[j])[corner[len(mpar) + k]]
                verts.append(v)
            SV.append(verts)
        amax = np.maximum(np.abs(vlo), np.abs(vhi))
        amax = amax + amax * 2.0**-50
        # distinct vertices (shared by neighbouring sub-boxes): D and T are formed once each
        SVa = np.ascontiguousarray(SV, dtype=float)
        uid, UV = {}, []
        VI = np.empty(SVa.shape[0] * SVa.shape[1], dtype=np.int32)
        for i, row in enumerate(SVa.reshape(-1, p)):
            key = row.tobytes()
            if key not in uid:
                uid[key] = len(UV)
                UV.append(row)
            VI[i] = uid[key]
        lib = build_library(specialised(C_HBOUND, n=n, p=p, d=1 + 2 * n, pm=len(mpar),
                                        ns=SVa.shape[0], nvs=SVa.shape[1], nu=len(UV)),
                            "k2_hbound")
        if lib is None:
            return None
        fn = lib.k2_hbound
        fn.restype = None
        fn.argtypes = ([ctypes.c_long] + [ctypes.c_int] * 4 + [_dp, _dp, _ip]
                       + [ctypes.c_int] * 2 + [_dp] * 3 + [ctypes.c_double, _dp]
                       + [ctypes.c_int, _dp, _ip])
        return cls(fn, t_aa, np.array(mpar, dtype=np.int32), np.ascontiguousarray(SC, dtype=float),
                   SVa, amax, m, np.ascontiguousarray(UV, dtype=float), VI, n, p, c_T)

    def bound(self, C, R, dforms):
        """K_H >= sup ||H|| over each (t, e) box and the parameter box (inf where not proved);
        ``dforms`` are the raw affine forms of D_aug over the boxes."""
        tforms = self.t_aa.raw(C, R)
        N, d = C.shape[1], C.shape[0]
        KH = np.empty(N)
        nS, nvS = self.SV.shape[:2]

        def run(a, b):
            self.fn(b - a, self.n, self.p, self.mpar.size, d, _ptr(dforms[a:b]),
                    _ptr(tforms[a:b]), self.mpar.ctypes.data_as(_ip), nS, nvS,
                    _ptr(self.SC), _ptr(self.SV), _ptr(self.amax), self.c_T,
                    _ptr(KH[a:b]), self.UV.shape[0], _ptr(self.UV), self.VI.ctypes.data_as(_ip))

        split_runs(run, N)
        return np.where(np.isfinite(KH), KH, np.inf)

    def cached(self, prob, L, H, C, R, dforms):
        """:meth:`bound` of each box's dyadic ancestor cell ``prob.h_levels_up`` levels up in
        every dimension (cells of the starting grid ``prob.grid_cells`` halved), cached by cell:
        the ancestor contains the box, so its bound holds there.  Each cached value is a
        function of its cell alone, so the result does not depend on the evaluation order.
        Boxes that are not dyadic cells of the grid (or point boxes) get their own bound."""
        N = L.shape[1]
        if prob.grid_cells is None or N == 0 or prob.h_levels_up < 0:
            return self.bound(C, R, dforms)
        cw = (prob.hi - prob.lo) / prob.grid_cells
        w = H - L
        own = ~(w > 0).all(axis=0)
        with np.errstate(divide="ignore", invalid="ignore"):
            lev = np.rint(np.log2(cw[:, None] / np.where(w > 0, w, 1.0))).astype(np.int64)
        a = np.maximum(lev - prob.h_levels_up, 0)
        aw = cw[:, None] / np.exp2(a)
        idx = np.floor((0.5 * L + 0.5 * H - prob.lo[:, None]) / aw).astype(np.int64)
        alo = prob.lo[:, None] + idx * aw
        ahi = prob.lo[:, None] + (idx + 1) * aw
        own |= ~((alo <= L) & (H <= ahi)).all(axis=0)
        KH = np.empty(N)
        if own.any():
            KH[own] = self.bound(C[:, own], R[:, own], dforms[own])
        sel = np.flatnonzero(~own)
        if sel.size:
            keys = np.concatenate([a[:, sel], idx[:, sel]]).T
            uk, inv = unique_rows(keys)
            vals = np.empty(uk.shape[0])
            miss = []
            cache = self.cache
            for i, kb in enumerate(map(bytes, uk)):
                v = cache.get(kb)
                if v is None:
                    miss.append(i)
                else:
                    vals[i] = v
            if miss:
                miss = np.array(miss)
                first = np.zeros(uk.shape[0], dtype=np.int64)
                first[inv[::-1]] = sel[::-1]
                src = first[miss]
                Lm, Hm = alo[:, src], ahi[:, src]
                Lm, Hm, _ = prob.contract(Lm, Hm)
                Cm, Rm = box_form_inputs(Lm, Hm)
                vm = self.bound(Cm, Rm, prob.d_aa.raw(Cm, Rm))
                if len(cache) > 4_000_000:
                    cache.clear()
                for i, v in zip(miss, vm):
                    cache[bytes(uk[i])] = float(v)
                vals[miss] = vm
            KH[sel] = vals[inv]
        return KH
