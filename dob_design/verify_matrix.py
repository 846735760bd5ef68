"""The checker's own bounds of kappa1, ||M^-1 M_bar|| and kappa3 over boxes of (q, theta).

Ball arithmetic (python-flint's arb) over the model's expression graph
(:class:`~dob_design.rigorous.ball_sx.BallFunction`), independent of tune's evaluators for
these constants (the centred forms and preconditioned residuals of
:mod:`dob_design.bounds.inertia_ratio`, Rohn's theorem in floating point): per box, the
matrix is evaluated on the balls of its variables, then

* kappa1, ||M^-1 M_bar|| (leaf objective sigma_min(N), N = M_bar^-1 M Q): sigma_min(N)^2 =
  lambda_min(N' N);
* kappa3 (leaf objective lambda_min(S), S = sym(Gamma M^-1 M_bar), theta at a box vertex):

with lambda_min of a 2 x 2 ball matrix in closed form ((a + d)/2 - sqrt(((a - d)/2)^2 + b^2))
and Gershgorin's bound otherwise.  Variables the leaves do not list are checked not to appear.
"""

from __future__ import annotations

import casadi as ca
import flint
import numpy as np

from .errors import InputError
from .rigorous.ball_sx import BallFunction, box_ball, ball

__all__ = ["MatrixChecker"]


def _lambda_min(S) -> "flint.arb":  # noqa: F821
    n = len(S)
    if n == 2:
        a, b, d = S[0][0], (S[0][1] + S[1][0]) / 2, S[1][1]
        h = (a - d) / 2
        x = h * h + b * b
        # an upper bound of sqrt(x): x may reach below 0 as a ball, never as a number
        return (a + d) / 2 - flint.arb(x.upper()).sqrt()
    return min((S[i][i] - sum(abs(S[i][j]) for j in range(n) if j != i) for i in range(n)),
               key=lambda x: float(x.lower()))


class MatrixChecker:
    """Leaf bounds of one matrix constant (module docstring); ``kind`` is "min" (the leaf
    objective, sigma_min or lambda_min, is bounded from below)."""

    kind = "min"

    def __init__(self, problem, name: str, meta: dict, P):
        model, n = problem.model, problem.model.n
        self.meta, self.n = meta, n
        labels = [tuple(lb) for lb in meta["labels"]]
        q = [ca.SX(0)] * n
        th = [ca.SX(float(x)) for x in model.theta_nominal]
        syms = []
        for kind, i in labels:
            s = ca.SX.sym(f"{kind}{i}")
            if kind == "q":
                q[i] = s
                syms.append(s)
            elif kind == "theta":
                th[i] = (float(model.theta_nominal[i]) + s) if meta.get("theta_offsets") else s
                syms.append(s)
        self.vertex = bool(labels) and labels[-1][0] == "vertex"
        vs = None
        if self.vertex:
            self.V = np.asarray(meta["vertices"], dtype=float)
            vd = list(meta["vertex_dims"])
            box = model.theta_box
            want = [np.array([box[j, 0], box[j, 1]]) for j in vd]
            grid = np.stack([g.ravel() for g in np.meshgrid(*want, indexing="ij")])
            if grid.shape != self.V.shape or not np.array_equal(grid, self.V):
                raise InputError("proof", f"{name}: the vertices are not the parameter box's")
            vs = ca.SX.sym("v", len(vd))
            for k, j in enumerate(vd):
                th[j] = vs[k]
        qv, tv = ca.vertcat(*q), ca.vertcat(*th)
        M = ca.densify(model.M(qv, tv))
        Mb = ca.densify(model.M(qv, ca.DM(model.theta_nominal)))
        free_syms = ca.vertcat(*syms) if syms else ca.SX(0, 1)
        # every variable M depends on must be a leaf variable (or a vertex parameter)
        known = ca.vertcat(free_syms, vs) if self.vertex else free_syms
        Mx = model.M(model.q, model.theta)
        # the vertex and tangent arguments need M affine in theta (checked exactly)
        if ca.depends_on(ca.jacobian(ca.vec(ca.densify(Mx)), model.theta), model.theta):
            raise InputError("proof", f"{name}: M is not affine in theta")
        for i in range(n):
            if ca.depends_on(Mx, model.q[i]) and ("q", i) not in labels:
                raise InputError("proof", f"{name}: M depends on q{i + 1}, not a variable")
        for j in range(model.n_theta):
            if (ca.depends_on(Mx, model.theta[j]) and ("theta", j) not in labels
                    and not (self.vertex and j in list(meta["vertex_dims"]))):
                raise InputError("proof", f"{name}: M depends on theta{j + 1}, not a variable")
        if meta["objective"] == "inverse_norm":
            Q = ca.DM(np.asarray(meta["Q"], dtype=float))
            out = ca.mtimes(ca.solve(Mb, M), Q)
        elif name == "kappa3":
            G = ca.DM(problem.gamma)
            GR = ca.mtimes(G, ca.solve(M, Mb))
            out = (GR + GR.T) / 2
        else:
            raise InputError("proof", f"{name}: no checker for this constant")
        self.rows, self.cols = out.shape
        self.fn = BallFunction(ca.Function(f"check_{name}", [known], [ca.vec(ca.densify(out))]))
        self.affine = None
        if meta["objective"] == "inverse_norm" and meta.get("theta_offsets"):
            # N = N0(q) + sum_j s_j N_j(q) exactly (M affine in theta): one ball evaluation
            # of N0 and the N_j per leaf, combined at the vertices in balls
            pos = [k for k, (kind, _) in enumerate(labels) if kind == "theta"]
            qpos = [k for k, (kind, _) in enumerate(labels) if kind != "theta"]
            s_th = [syms[k] for k in pos]
            zero = ca.substitute(out, ca.vertcat(*s_th), ca.DM.zeros(len(s_th)))
            parts = [ca.vec(ca.densify(zero))] + [
                ca.vec(ca.densify(ca.jacobian(ca.vec(out), s))) for s in s_th]
            qs = ca.vertcat(*[syms[k] for k in qpos]) if qpos else ca.SX(0, 1)
            self.affine = (BallFunction(ca.Function(f"check_{name}_affine", [qs],
                                                    [ca.vertcat(*parts)])), pos, qpos)
        self.n_free = len(syms)

    def _tangent(self, lo, hi) -> float:
        """sigma_min(N)^2 >= min over the vertices v of the leaf's parameter box of
        lambda_min(N_c' N_v + N_v' N_c - N_c' N_c) (N affine in theta, N'N minus this tangent
        is (N - N_c)'(N - N_c) >= 0, and lambda_min of the affine tangent is concave), with
        N_c at the box centre; q stays a ball."""
        import itertools

        fn, th, qpos = self.affine
        r, c = self.rows, self.cols
        (vals,) = fn([[box_ball(lo[k], hi[k]) for k in qpos]])
        rc = r * c
        blocks = [vals[b * rc:(b + 1) * rc] for b in range(len(th) + 1)]

        def mat(s):  # N at the parameter offsets s (balls), q over its ball
            v = list(blocks[0])
            for sj, blk in zip(s, blocks[1:]):
                v = [a + sj * x for a, x in zip(v, blk)]
            return [[v[j * r + i] for j in range(c)] for i in range(r)]

        Nc = mat([ball(0.5 * lo[k] + 0.5 * hi[k]) for k in th])  # any point of the box will do
        low = np.inf
        for corner in itertools.product((0, 1), repeat=len(th)):
            Nv = mat([ball((lo[k], hi[k])[side]) for k, side in zip(th, corner)])
            S = [[sum((Nc[k][i] * Nv[k][j] + Nv[k][i] * Nc[k][j] - Nc[k][i] * Nc[k][j]
                       for k in range(r)), ball(0.0)) for j in range(c)] for i in range(c)]
            lam = float(_lambda_min(S).lower())
            low = min(low, lam if np.isfinite(lam) else -np.inf)
        return float(flint.arb(low).sqrt().lower()) if low > 0 else 0.0

    def _one(self, lo, hi) -> float:
        if self.meta["objective"] == "inverse_norm" and self.meta.get("theta_offsets"):
            return self._tangent(lo, hi)
        xs = [box_ball(a, b) for a, b in zip(lo[:self.n_free], hi[:self.n_free])]
        if self.vertex:
            k = int(np.floor(lo[-1]))
            if not (0 <= k < self.V.shape[1]) or hi[-1] > k + 1:
                return -np.inf
            xs += [ball(x) for x in self.V[:, k]]
        (vals,) = self.fn([xs])
        r, c = self.rows, self.cols
        Mt = [[vals[j * r + i] for j in range(c)] for i in range(r)]
        if self.meta["objective"] == "inverse_norm":
            S = [[sum((Mt[k][i] * Mt[k][j] for k in range(r)), ball(0.0)) for j in range(c)]
                 for i in range(c)]
            lam = _lambda_min(S)
            low = float(lam.lower())
            return float(lam.sqrt().lower()) if low > 0 else 0.0
        lam = _lambda_min(Mt)
        low = float(lam.lower())
        return low if np.isfinite(low) else -np.inf

    def bound(self, L, H) -> np.ndarray:
        return np.array([self._one(L[:, k], H[:, k]) for k in range(L.shape[1])])
