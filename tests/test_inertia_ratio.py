"""Tests of dob_design.bounds.inertia_ratio: the enclosures of R = M^-1 M_bar, T = M_bar^-1 M and
of the singular values of M_bar^-1 M Q, checked against independent numpy evaluations at seeded
random points (box corners and parameter vertices included), and the constants built on them
(kappa1, kappa3, ||M^-1 M_bar||) against brute-force grids.

The reference values come from the model's compiled ``M(q, theta)`` and ``np.linalg``, not from
the code under test (whose ``values`` are checked against them first).
"""

import itertools

import casadi as ca
import numpy as np
import pytest

from dob_design.bounds.constants import inertia_ratio_norm_bound, kappa1_bound, kappa3_bound
from dob_design.bounds.inertia_ratio import AffineInRatio, RatioEnclosure, RatioSingularValues
from dob_design.lyapunov import error_lyapunov
from dob_design.model import paper_two_link
from dob_design.model.planar import planar_chain
from dob_design.quasi_steady_state import derive

PLANAR_LINKS = ([3.0, 2.0, 1.0], [0.4, 0.35, 0.25], [0.2, 0.175, 0.125], [0.06, 0.035, 0.02])

FRACS = (1e-3, 1e-2, 0.05, 0.2, 0.5)   # relative half widths of the random boxes
WIDE_Q_FRACS = (1e-3, 1e-2)            # ... in q of the boxes spanning the whole parameter box
SMALL_FRAC = 1e-3
# Tolerances, measured and set with a margin of about 1.5 to 4 (the numbers in brackets are
# those of the seeds below; 50 boxes per case with seed 1: max D / max |X0| up to 6.4e-3):
# boxes of relative half width 1e-3: max D / max |X0| [1.7e-3 .. 5.1e-3], median of
# D / (largest deviation seen) [1.01 .. 1.49], AffineInRatio width / max |mid| [2.1e-3 ..
# 6.0e-3], lower_sq / sampled min sigma_min^2 [0.89 (planar, random Q) .. 0.99];
# narrow-q boxes spanning the parameter box: max D / largest deviation [1.006 .. 1.62].
SMALL_REL_D = 0.02
SMALL_OVERESTIMATE = 2.5
WIDE_OVERESTIMATE = 2.5
SMALL_SV_RATIO = 0.8
SMALL_REL_INTERVAL = 0.02


@pytest.fixture(scope="module")
def models():
    return {"paper": paper_two_link(),
            "planar3": planar_chain(*PLANAR_LINKS, uncertainty=0.05)}


# ----------------------------------------------------------------------------------------------
# independent numpy evaluation
# ----------------------------------------------------------------------------------------------


def M_batch(model, q, theta):
    """M(q_k, theta_k) for q (N, n), theta (N, p) through the model's compiled function
    -> (N, n, n)."""
    N, n = q.shape[0], model.n
    out = np.array(model.M.map(N)(q.T, theta.T))  # (n, N n): [M_1 M_2 ...]
    return out.reshape(n, N, n).transpose(1, 0, 2)


def to_q_theta(model, labels, X, offsets=False):
    """Points X (d, N) in the coordinates ``labels`` -> q (N, n) (unused angles 0) and
    theta (N, p) (unused parameters nominal); theta coordinates are absolute values or, with
    ``offsets``, offsets from the nominal values."""
    N = X.shape[1]
    q = np.zeros((N, model.n))
    th = np.tile(model.theta_nominal, (N, 1))
    for row, (kind, i) in enumerate(labels):
        if kind == "q":
            q[:, i] = X[row]
        else:
            th[:, i] = model.theta_nominal[i] + X[row] if offsets else X[row]
    return q, th


def free_parameters_numeric(model, rng):
    """Parameters with a box of nonzero width that change M (found by perturbing them)."""
    q = rng.uniform(-np.pi, np.pi, (8, model.n))
    base = M_batch(model, q, np.tile(model.theta_nominal, (8, 1)))
    out = []
    for j in range(model.n_theta):
        lo, hi = model.theta_box[j]
        if lo == hi:
            continue
        th = np.tile(model.theta_nominal, (8, 1))
        th[:, j] = hi
        if np.abs(M_batch(model, q, th) - base).max() > 1e-12:
            out.append(j)
    return out


def ratio_numpy(model, q, theta, inverse):
    """R = M^-1 M_bar ("M") or T = M_bar^-1 M ("M_bar") by np.linalg.solve -> (N, n, n)."""
    M = M_batch(model, q, theta)
    Mb = M_batch(model, q, np.tile(model.theta_nominal, (q.shape[0], 1)))
    return np.linalg.solve(M, Mb) if inverse == "M" else np.linalg.solve(Mb, M)


# ----------------------------------------------------------------------------------------------
# random boxes and points
# ----------------------------------------------------------------------------------------------


def random_boxes(rng, lo, hi, fracs, per_frac):
    """``per_frac`` boxes for every relative half width in ``fracs``: random centres in the
    domain, half widths frac * width * U(0.5, 1) per coordinate, clipped to [lo, hi].
    Returns L, H (d, B) and the frac of every box (B,)."""
    Ls, Hs, fs = [], [], []
    w = hi - lo
    for f in fracs:
        c = lo[:, None] + w[:, None] * rng.random((lo.size, per_frac))
        h = f * w[:, None] * rng.uniform(0.5, 1.0, (lo.size, per_frac))
        Ls.append(np.maximum(lo[:, None], c - h))
        Hs.append(np.minimum(hi[:, None], c + h))
        fs += [f] * per_frac
    return np.hstack(Ls), np.hstack(Hs), np.array(fs)


def box_points(rng, L, H, interior, max_corners=64):
    """Points of every box (d, B): its corners (at most ``max_corners``, random ones beyond
    that), its centre and ``interior`` uniform points -> (d, B, P)."""
    d, B = L.shape
    if 2**d <= max_corners:
        corners = np.array(list(itertools.product((0.0, 1.0), repeat=d))).T  # (d, 2^d)
    else:
        corners = (rng.random((d, max_corners)) < 0.5).astype(float)
        corners[:, 0], corners[:, 1] = 0.0, 1.0
    u = np.concatenate([np.broadcast_to(corners[:, None], (d, B, corners.shape[1])),
                        np.full((d, B, 1), 0.5), rng.random((d, B, interior))], axis=2)
    P = L[:, :, None] + u * (H - L)[:, :, None]
    return np.clip(P, L[:, :, None], H[:, :, None])


def assert_within(what, seed, L, H, P, V, X0, D):
    """|V - X0| <= D wherever D is finite, for values V (B, P, r, c) at points P (d, B, P) of
    boxes [L, H] and an enclosure X0, D (B, r, c); reports the first violation exactly."""
    dev = np.abs(V - X0[:, None])
    bad = np.isfinite(D)[:, None] & ~(dev <= D[:, None])
    if bad.any():
        b, p, i, j = np.argwhere(bad)[0]
        raise AssertionError(
            f"{what}, seed {seed}: enclosure violated in box {b} L={L[:, b].tolist()!r} "
            f"H={H[:, b].tolist()!r} at point x={P[:, b, p].tolist()!r}, entry ({i}, {j}): "
            f"value {V[b, p, i, j]!r}, X0 {X0[b, i, j]!r}, |dev| {dev[b, p, i, j]!r} > "
            f"D {D[b, i, j]!r}; {int(bad.sum())} violations in all")


def assert_interval(what, seed, L, H, P, V, lo, hi):
    """lo <= V <= hi for values V (B, P, r, c) at the points P (d, B, P) of boxes [L, H]."""
    bad = ~((lo[:, None] <= V) & (V <= hi[:, None]))
    if bad.any():
        b, p, i, j = np.argwhere(bad)[0]
        raise AssertionError(
            f"{what}, seed {seed}: interval violated in box {b} L={L[:, b].tolist()!r} "
            f"H={H[:, b].tolist()!r} at x={P[:, b, p].tolist()!r}, entry ({i}, {j}): value "
            f"{V[b, p, i, j]!r} not in [{lo[b, i, j]!r}, {hi[b, i, j]!r}]; "
            f"{int(bad.sum())} violations in all")



# ----------------------------------------------------------------------------------------------
# 1. RatioEnclosure
# ----------------------------------------------------------------------------------------------


@pytest.mark.parametrize("inverse", ["M", "M_bar"])
@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_values_match_numpy(models, name, inverse):
    model = models[name]
    rng = np.random.default_rng(11)
    enc = RatioEnclosure(model, inverse)
    X = enc.lo[:, None] + (enc.hi - enc.lo)[:, None] * rng.random((enc.d, 500))
    q, th = to_q_theta(model, enc.labels, X)
    ref = ratio_numpy(model, q, th, inverse)
    assert np.allclose(enc.values(X), ref, rtol=1e-10, atol=1e-12)
    # at the nominal parameters both ratios are the identity
    Xn = X.copy()
    for row, (kind, i) in enumerate(enc.labels):
        if kind == "theta":
            Xn[row] = model.theta_nominal[i]
    assert np.allclose(enc.values(Xn), np.eye(model.n), atol=1e-12)


def wide_theta_boxes(rng, labels, lo, hi, q_fracs, per_frac):
    """Boxes narrow in q (relative half widths ``q_fracs``) and spanning the whole parameter
    box: what the branch and bound starts from."""
    L, H, frac = random_boxes(rng, lo, hi, q_fracs, per_frac)
    is_q = np.array([kind == "q" for kind, _ in labels])
    L[~is_q], H[~is_q] = lo[~is_q, None], hi[~is_q, None]
    return L, H, frac


def check_tight(what, V, X0, D, small, wide):
    """Usefulness on the boxes of relative half width SMALL_FRAC (``small``) and on the
    narrow-q, whole-parameter-box boxes of q half width SMALL_FRAC (``wide``)."""
    assert np.isfinite(D[small]).all(), what
    scale = np.abs(X0[small]).max(axis=(1, 2))
    rel = D[small].max(axis=(1, 2)) / scale
    assert rel.max() < SMALL_REL_D, (what, rel.max())
    spread = np.abs(V - X0[:, None]).max(axis=1)
    seen = spread[small] > 1e-9 * scale[:, None, None]
    over = np.median(D[small][seen] / spread[small][seen])
    assert over < SMALL_OVERESTIMATE, (what, over)
    if wide is not None and wide.any():
        assert np.isfinite(D[wide]).all(), what
        ratio = (D[wide].max(axis=(1, 2)) / spread[wide].max(axis=(1, 2))).max()
        assert ratio < WIDE_OVERESTIMATE, (what, ratio)


@pytest.mark.parametrize("inverse", ["M", "M_bar"])
@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_enclosure_contains_sampled_values(models, name, inverse):
    model = models[name]
    seed = {"paper": 101, "planar3": 202}[name] + (inverse == "M_bar")
    rng = np.random.default_rng(seed)
    enc = RatioEnclosure(model, inverse)
    L1, H1, frac = random_boxes(rng, enc.lo, enc.hi, FRACS, per_frac=12)
    L2, H2, qfrac = wide_theta_boxes(rng, enc.labels, enc.lo, enc.hi, WIDE_Q_FRACS, per_frac=8)
    L, H = np.hstack([L1, L2]), np.hstack([H1, H2])
    B = L.shape[1]
    small = np.r_[frac == SMALL_FRAC, np.zeros(qfrac.size, bool)]
    wide = np.r_[np.zeros(frac.size, bool), qfrac == SMALL_FRAC]
    X0, D = enc.box(L, H)
    assert X0.shape == D.shape == (B, model.n, model.n)
    assert not np.isnan(D).any() and (D >= 0).all()
    P = box_points(rng, L, H, interior=150)
    d, _, npts = P.shape
    Xflat = P.reshape(d, B * npts)
    q, th = to_q_theta(model, enc.labels, Xflat)
    V = ratio_numpy(model, q, th, inverse).reshape(B, npts, model.n, model.n)
    assert_within(f"RatioEnclosure({name}, {inverse!r})", seed, L, H, P, V, X0, D)
    # the float values of the code under test are inside too
    Vc = enc.values(Xflat).reshape(B, npts, model.n, model.n)
    assert_within(f"RatioEnclosure({name}, {inverse!r}) values", seed, L, H, P, Vc, X0, D)
    # useful, not just infinite
    check_tight(f"RatioEnclosure({name}, {inverse!r})", V, X0, D, small, wide)
    assert np.isfinite(D[:frac.size][frac <= 1e-2]).all()
    # some wide boxes are proved too, so the soundness check above is not only on small ones
    assert np.isfinite(D[:frac.size][frac >= 0.05]).all(axis=(1, 2)).any()


@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_basis_blocks(models, name):
    model = models[name]
    seed = 303
    rng = np.random.default_rng(seed)
    enc = RatioEnclosure(model, "basis")
    n = model.n
    free = free_parameters_numeric(model, rng)
    assert [kind for kind, _ in enc.labels] == ["q"] * enc.d
    assert enc.cols == n * len(free)
    X = enc.lo[:, None] + (enc.hi - enc.lo)[:, None] * rng.random((enc.d, 400))
    N = X.shape[1]
    q, _ = to_q_theta(model, enc.labels, X)
    nom = np.tile(model.theta_nominal, (N, 1))
    Mb = M_batch(model, q, nom)
    Bs = enc.values(X)                                       # (N, n, n k)
    # block j = M_bar^-1 dM/dtheta_j (M is affine in theta: an exact unit difference)
    for b, j in enumerate(free):
        th = nom.copy()
        th[:, j] += 1.0
        ref = np.linalg.solve(Mb, M_batch(model, q, th) - Mb)
        assert np.allclose(Bs[:, :, b * n:(b + 1) * n], ref, rtol=1e-9, atol=1e-9)
    # I + sum_j (theta_j - nominal_j) B_j = M_bar^-1 M at random parameters of the box
    lo, hi = model.theta_box.T
    th = lo + (hi - lo) * rng.random((N, lo.size))
    th[: N // 2] = np.where(rng.random((N // 2, lo.size)) < 0.5, lo, hi)   # vertices
    Tm = np.eye(n) + sum((th[:, j] - model.theta_nominal[j])[:, None, None]
                         * Bs[:, :, b * n:(b + 1) * n] for b, j in enumerate(free))
    assert np.allclose(Tm, ratio_numpy(model, q, th, "M_bar"), rtol=1e-10, atol=1e-12)
    # the enclosure of the basis over q boxes
    L, H, frac = random_boxes(rng, enc.lo, enc.hi, FRACS, per_frac=12)
    X0, D = enc.box(L, H)
    P = box_points(rng, L, H, interior=150)
    B, npts = L.shape[1], P.shape[2]
    V = enc.values(P.reshape(enc.d, -1)).reshape(B, npts, n, enc.cols)
    assert_within(f"RatioEnclosure({name}, 'basis')", seed, L, H, P, V, X0, D)
    check_tight(f"RatioEnclosure({name}, 'basis')", V, X0, D, frac == SMALL_FRAC, None)
    assert np.isfinite(D[frac <= 1e-2]).all()


def test_inverse_argument_checked(models):
    with pytest.raises(ValueError, match="inverse"):
        RatioEnclosure(models["paper"], "Minv")


# ----------------------------------------------------------------------------------------------
# 2. AffineInRatio
# ----------------------------------------------------------------------------------------------


def _gamma(n, rng):
    """A symmetric positive definite, non-diagonal Gamma."""
    A = rng.normal(size=(n, n))
    return A @ A.T + n * np.eye(n)


@pytest.mark.parametrize("which", ["R", "sym_gamma_R", "T"])
@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_affine_in_ratio_interval(models, name, which):
    model = models[name]
    seed = 404 + ["R", "sym_gamma_R", "T"].index(which)
    rng = np.random.default_rng(seed)
    n = model.n
    G = _gamma(n, rng)
    Gd = ca.DM(G)
    if which == "sym_gamma_R":
        build = lambda R: (ca.mtimes(Gd, R) + ca.mtimes(Gd, R).T) / 2
    else:
        build = lambda R: R
    inverse = "M_bar" if which == "T" else "M"
    mf = AffineInRatio(model, build, which, inverse=inverse)
    assert (mf.rows, mf.cols) == (n, n)
    L, H, frac = random_boxes(rng, mf.lo, mf.hi, FRACS, per_frac=10)
    lo, hi = mf.interval(L, H)
    assert not np.isnan(lo).any() and not np.isnan(hi).any() and (lo <= hi).all()
    P = box_points(rng, L, H, interior=120)
    B, npts = L.shape[1], P.shape[2]
    q, th = to_q_theta(model, mf.labels, P.reshape(mf.lo.size, -1))
    Rn = ratio_numpy(model, q, th, inverse)
    ref = (G @ Rn + (G @ Rn).transpose(0, 2, 1)) / 2 if which == "sym_gamma_R" else Rn
    V = mf.values(P.reshape(mf.lo.size, -1))
    assert np.allclose(V, ref, rtol=1e-10, atol=1e-10 * np.abs(ref).max())
    assert_interval(f"AffineInRatio({name}, {which})", seed, L, H, P,
                    ref.reshape(B, npts, n, n), lo, hi)
    small = frac == SMALL_FRAC
    assert np.isfinite(lo[small]).all() and np.isfinite(hi[small]).all()
    rel = ((hi[small] - lo[small]).max(axis=(1, 2))
           / np.abs((hi[small] + lo[small]) / 2).max(axis=(1, 2)))
    assert rel.max() < SMALL_REL_INTERVAL, rel.max()
    # the point helper puts the coordinates where they belong
    x = P[:, 0, -1]
    pt = mf.point(x)
    qq, tt = to_q_theta(model, mf.labels, x[:, None])
    assert np.allclose(pt["q"], qq[0]) and np.allclose(pt["theta"], tt[0])


def test_affine_in_ratio_rejects_nonaffine(models):
    with pytest.raises(ValueError, match="not affine"):
        AffineInRatio(models["paper"], lambda R: ca.mtimes(R, R), "RR")


# ----------------------------------------------------------------------------------------------
# 3. RatioSingularValues
# ----------------------------------------------------------------------------------------------


def _random_Q(n, rng):
    """A random well-conditioned (condition number <= 4) non-symmetric matrix."""
    U, _ = np.linalg.qr(rng.normal(size=(n, n)))
    W, _ = np.linalg.qr(rng.normal(size=(n, n)))
    return U @ np.diag(rng.uniform(0.5, 2.0, n)) @ W


def _sv_points(rng, sv, L, H, n_q):
    """For every box (d, B): all 2^k parameter vertices times (the q corners, the q centre and
    n_q random q), plus as many uniform interior points -> (d, B, P)."""
    dq, k = sv.dq, sv.k
    d, B = L.shape
    qc = np.array(list(itertools.product((0.0, 1.0), repeat=dq))).T           # (dq, 2^dq)
    uq = np.concatenate([np.broadcast_to(qc[:, None], (dq, B, qc.shape[1])),
                         np.full((dq, B, 1), 0.5), rng.random((dq, B, n_q))], axis=2)
    tv = np.array(list(itertools.product((0.0, 1.0), repeat=k))).T            # (k, 2^k)
    nq, nv = uq.shape[2], tv.shape[1]
    u = np.empty((d, B, nq * nv))
    u[:dq] = np.repeat(uq, nv, axis=2)
    u[dq:] = np.tile(np.broadcast_to(tv[:, None], (k, B, nv)), (1, 1, nq))
    u = np.concatenate([u, rng.random((d, B, nq * nv))], axis=2)
    return L[:, :, None] + u * (H - L)[:, :, None]


def _sigma_min_sq_numpy(model, sv, Q, X):
    q, th = to_q_theta(model, sv.labels, X, offsets=True)
    Nm = ratio_numpy(model, q, th, "M_bar") @ Q
    return np.linalg.svd(Nm, compute_uv=False)[:, -1] ** 2, Nm


@pytest.mark.parametrize("which_Q", ["identity", "random"])
@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_singular_value_lower_bound(models, name, which_Q):
    model = models[name]
    seed = 505 + 10 * (name == "planar3") + (which_Q == "random")
    rng = np.random.default_rng(seed)
    n = model.n
    Q = np.eye(n) if which_Q == "identity" else _random_Q(n, rng)
    sv = RatioSingularValues(model, Q)
    free = free_parameters_numeric(model, rng)
    assert sv.free == free and sv.k == len(free)
    # the parameter coordinates are offsets from the nominal values (the box, rounded outward)
    nom = model.theta_nominal[free]
    assert (sv.lo[sv.dq:] <= model.theta_box[free, 0] - nom).all()
    assert (sv.hi[sv.dq:] >= model.theta_box[free, 1] - nom).all()
    assert np.allclose(sv.lo[sv.dq:], model.theta_box[free, 0] - nom, rtol=1e-12, atol=0)
    assert np.allclose(sv.hi[sv.dq:], model.theta_box[free, 1] - nom, rtol=1e-12, atol=0)
    fracs = FRACS
    L1, H1, frac = random_boxes(rng, sv.lo, sv.hi, fracs, per_frac=8)
    L2, H2, _ = wide_theta_boxes(rng, sv.labels, sv.lo, sv.hi, WIDE_Q_FRACS, per_frac=4)
    L, H = np.hstack([L1, L2]), np.hstack([H1, H2])
    small = np.r_[frac == SMALL_FRAC, np.zeros(L2.shape[1], bool)]
    lb = sv.lower_sq(L, H)
    assert lb.shape == (L.shape[1],) and not np.isnan(lb).any()
    P = _sv_points(rng, sv, L, H, n_q=12 if name == "paper" else 4)
    B, npts = L.shape[1], P.shape[2]
    Xflat = P.reshape(sv.lo.size, -1)
    s2, Nm = _sigma_min_sq_numpy(model, sv, Q, Xflat)
    # the float values of the code under test at every 7th point (every box, every vertex:
    # 7 is prime to the points of a box; all of them cost the planar arm seconds)
    some = np.arange(0, Xflat.shape[1], 7)
    assert np.allclose(sv.values(Xflat[:, some]), Nm[some], rtol=1e-10, atol=1e-12)
    smin = s2.reshape(B, npts).min(axis=1)
    bad = ~(lb <= smin)
    if bad.any():
        b = int(np.flatnonzero(bad)[0])
        p = int(np.argmin(s2.reshape(B, npts)[b]))
        raise AssertionError(
            f"RatioSingularValues({name}, Q={which_Q}), seed {seed}: lower_sq {lb[b]!r} > "
            f"sigma_min^2 {s2.reshape(B, npts)[b, p]!r} in box {b} L={L[:, b].tolist()!r} "
            f"H={H[:, b].tolist()!r} at x={P[:, b, p].tolist()!r}")
    assert (lb[small] > 0).all()
    assert (lb[small] >= SMALL_SV_RATIO * smin[small]).all(), (lb[small] / smin[small]).min()


# A box of the planar arm where the "basis" enclosure proves nothing (D = inf on its q part)
# and the root box: lower_sq must return -inf there, without spoiling a good box in the same
# batch (Rohn's rule once met inf/NaN radii and raised LinAlgError).
UNPROVED_L = [-1.0400234080705613, 0.6919010833883901, -0.009000000000000011, -0.0213690076806574,
         -0.017500000000000022, -0.004812500000000013, -0.023103075918215376,
         -0.005130291546606446, -0.0015734440491717914]
UNPROVED_H = [-0.42370249835601276, 1.290165332692907, -0.008224975425906837, -0.007664658548299607,
         -0.016059725345238994, -0.004206053471153088, -0.016113469614379556,
         -0.004288587127254259, -0.0013854590553854921]


@pytest.mark.parametrize("box", ["reported", "root"])
def test_singular_value_unproved_box_gives_minus_inf(models, box):
    model = models["planar3"]
    sv = RatioSingularValues(model, np.eye(model.n))
    if box == "reported":
        L, H = np.array(UNPROVED_L)[:, None], np.array(UNPROVED_H)[:, None]
    else:
        L, H = sv.lo[:, None], sv.hi[:, None]
    assert sv.basis.first_order(L[: sv.dq], H[: sv.dq])[3].tolist() == [False]  # unproved
    P = _sv_points(np.random.default_rng(3), sv, L, H, n_q=4)
    s2, _ = _sigma_min_sq_numpy(model, sv, np.eye(model.n), P.reshape(sv.lo.size, -1))
    # a good box next to it must not be spoilt either
    c = (L + H) / 2
    Lg, Hg = np.hstack([L, c - 1e-4 * (H - L)]), np.hstack([H, c + 1e-4 * (H - L)])
    lb = sv.lower_sq(Lg, Hg)
    assert not np.isnan(lb).any()
    assert lb[0] <= s2.min()
    assert lb[1] > 0


def test_singular_value_whole_domain_is_sound(models):
    """The root box of the paper model (wide in q: the bound may be -inf but never above)."""
    model = models["paper"]
    sv = RatioSingularValues(model, np.eye(model.n))
    q2 = np.linspace(-np.pi, np.pi, 721)
    V = model.box_vertices()
    th = np.repeat(V, q2.size, axis=0)
    q = np.zeros((th.shape[0], 2))
    q[:, 1] = np.tile(q2, V.shape[0])
    M = M_batch(model, q, th)
    Mb = M_batch(model, q, np.tile(model.theta_nominal, (q.shape[0], 1)))
    smin2 = np.linalg.svd(np.linalg.solve(Mb, M), compute_uv=False)[:, -1].min() ** 2
    assert sv.lower_sq(sv.lo[:, None], sv.hi[:, None])[0] <= smin2


@pytest.mark.parametrize("name", ["paper", "planar3"])
def test_singular_values_point_round_trip(models, name):
    model = models[name]
    rng = np.random.default_rng(606)
    sv = RatioSingularValues(model, np.eye(model.n))
    X = sv.lo[:, None] + (sv.hi - sv.lo)[:, None] * rng.random((sv.lo.size, 50))
    X[sv.dq:, :10] = np.where(rng.random((sv.k, 10)) < 0.5, sv.lo[sv.dq:, None],
                              sv.hi[sv.dq:, None])               # (rounded-out) vertices
    for x in X.T:
        pt = sv.point(x)
        q, th = np.array(pt["q"]), np.array(pt["theta"])
        assert (th >= model.theta_box[:, 0]).all() and (th <= model.theta_box[:, 1]).all()
        back = np.array([q[i] if kind == "q" else th[i] - model.theta_nominal[i]
                         for kind, i in sv.labels])
        assert np.allclose(back, x, rtol=0, atol=1e-12)
        fixed = [j for j in range(model.n_theta) if j not in sv.free]
        assert np.array_equal(th[fixed], model.theta_nominal[fixed])
        # the point is where the value was taken
        Mq = np.array(model.M(q, th))
        Mb = np.array(model.M(q, model.theta_nominal))
        assert np.allclose(sv.values(x[:, None])[0], np.linalg.solve(Mb, Mq), atol=1e-9)


# ----------------------------------------------------------------------------------------------
# 4. the constants of the paper's problem against brute force
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def paper_setup():
    from dob_design.problem import paper_problem

    p = paper_problem()
    return p, derive(p), error_lyapunov(p.Kp, p.Kd)


@pytest.fixture(scope="module")
def paper_grid(paper_setup):
    """R = M^-1 M_bar on a grid of q2 (q1 does not enter) times the 64 parameter vertices."""
    p = paper_setup[0]
    model = p.model
    q2 = np.linspace(-np.pi, np.pi, 4001)   # includes q2 = 0
    V = model.box_vertices()
    assert V.shape == (64, 6)
    th = np.repeat(V, q2.size, axis=0)
    q = np.zeros((th.shape[0], 2))
    q[:, 1] = np.tile(q2, V.shape[0])
    return ratio_numpy(model, q, th, "M")


def _check_norm_against_grid(b, model, W, grid):
    """A max ||W R|| bound against the brute-force grid of R: certified, tight, attained."""
    grid_max = np.linalg.norm(W @ grid, 2, axis=(1, 2)).max()
    assert b.certified is not None and b.certified >= b.sampled
    assert b.gap < 0.01
    assert b.certified >= grid_max
    assert abs(b.sampled - grid_max) <= 1e-3 * grid_max
    # the reported worst case attains the sampled value
    wc = b.worst_case
    R = np.linalg.solve(np.array(model.M(wc["q"], wc["theta"])),
                        np.array(model.M(wc["q"], model.theta_nominal)))
    assert np.isclose(np.linalg.norm(W @ R, 2), b.sampled, rtol=1e-9)


def test_paper_norm_bound(paper_setup, paper_grid):
    p = paper_setup[0]
    b = inertia_ratio_norm_bound(p.model, np.random.default_rng(7), samples=20000)
    _check_norm_against_grid(b, p.model, np.eye(p.model.n), paper_grid)


def test_paper_kappa1(paper_setup, paper_grid):
    p, qss, lyap = paper_setup
    b = kappa1_bound(qss, lyap, np.random.default_rng(8), samples=20000)
    _check_norm_against_grid(b, p.model, 2 * lyap.P_e[:, p.model.n:], paper_grid)


def test_paper_kappa3(paper_setup, paper_grid):
    p, qss, _ = paper_setup
    b = kappa3_bound(qss, np.random.default_rng(9), samples=20000)
    G = np.asarray(p.gamma, float)
    assert G.shape == (2, 2)
    S = G @ paper_grid
    grid_min = np.linalg.eigvalsh((S + S.transpose(0, 2, 1)) / 2)[:, 0].min()
    assert b.certified is not None and b.certified <= b.sampled
    assert b.gap < 0.01
    assert b.certified <= grid_min
    assert b.sampled <= grid_min * (1 + 1e-3)


# ----------------------------------------------------------------------------------------------
# 5. the 3-link planar arm (5 % box)
# ----------------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def planar_qss(models):
    from pathlib import Path

    import dob_design
    from dob_design.problem_file import load_problem

    path = Path(dob_design.__file__).parent / "problems" / "planar-3link.toml"
    p = load_problem(path).with_(model=models["planar3"])
    return p, derive(p)


def _random_box_points(model, rng, count):
    lo, hi = model.theta_box.T
    th = lo + (hi - lo) * rng.random((count, lo.size))
    th[: count // 2] = np.where(rng.random((count // 2, lo.size)) < 0.5, lo, hi)[: count // 2]
    q = rng.uniform(-np.pi, np.pi, (count, model.n))
    return q, th


def test_planar_kappa3(planar_qss):
    p, qss = planar_qss
    model = p.model
    b = kappa3_bound(qss, np.random.default_rng(10), samples=20000, max_boxes=70_000)
    # what a work budget of 70000 boxes reaches, far from converged (measured: certified
    # -466.16 against the attained 64.82; 30000 boxes leave it at -inf, 50000 reach -1102,
    # 100000 -169.2, 200000 24.0 and 400000 61.5)
    assert b.certified is not None and np.isfinite(b.certified)
    assert not b.details["converged"]
    assert b.certified <= b.sampled
    assert b.certified >= -500.0
    G = np.asarray(p.gamma, float)
    G = np.diag(G) if G.ndim == 1 else G
    wc = b.worst_case
    R = np.linalg.solve(np.array(model.M(wc["q"], wc["theta"])),
                        np.array(model.M(wc["q"], model.theta_nominal)))
    assert np.isclose(np.linalg.eigvalsh((G @ R + (G @ R).T) / 2)[0], b.sampled, rtol=1e-9)
    q, th = _random_box_points(model, np.random.default_rng(12), 20000)
    S = G @ ratio_numpy(model, q, th, "M")
    vals = np.linalg.eigvalsh((S + S.transpose(0, 2, 1)) / 2)[:, 0]
    assert vals.min() >= b.certified
    assert vals.min() >= b.sampled * (1 - 0.02)   # the sampled minimum is near the true one


def test_planar_norm_bound(models):
    model = models["planar3"]
    b = inertia_ratio_norm_bound(model, np.random.default_rng(13), samples=20000,
                                 max_boxes=6_000)
    assert b.certified is not None, b.reason
    assert b.certified >= b.sampled
    # what 6000 boxes reach (measured: certified 3.1627 against the attained 1.5831, gap
    # 99.8 %; the starting grid of 4096 cells certifies nothing, 5000 boxes reach 4.36,
    # 10000 reach 2.66)
    assert not b.details["converged"]
    assert b.gap <= 1.05 and b.certified <= 3.3
    q, th = _random_box_points(model, np.random.default_rng(14), 20000)
    norms = np.linalg.norm(ratio_numpy(model, q, th, "M"), 2, axis=(1, 2))
    assert norms.max() <= b.certified
    assert norms.max() <= b.sampled * (1 + 0.02)
    wc = b.worst_case
    R = np.linalg.solve(np.array(model.M(wc["q"], wc["theta"])),
                        np.array(model.M(wc["q"], model.theta_nominal)))
    assert np.isclose(np.linalg.norm(R, 2), b.sampled, rtol=1e-9)


# ----------------------------------------------------------------------------------------------
# 6. the planar chain's M does not depend on the base angle
# ----------------------------------------------------------------------------------------------


def test_planar_M_independent_of_q1(models):
    model = models["planar3"]
    assert not ca.depends_on(model.M_expr, model.q[0])
    assert ca.depends_on(model.M_expr, model.q[1]) and ca.depends_on(model.M_expr, model.q[2])
    rng = np.random.default_rng(15)
    q, th = _random_box_points(model, rng, 200)
    q1 = q.copy()
    q1[:, 0] = rng.uniform(-np.pi, np.pi, 200)
    assert np.allclose(M_batch(model, q, th), M_batch(model, q1, th), rtol=1e-13, atol=1e-15)
    q2 = q.copy()
    q2[:, 1] += 0.3
    assert not np.allclose(M_batch(model, q, th), M_batch(model, q2, th))
    # and so the enclosures have no q1 coordinate
    assert ("q", 0) not in RatioEnclosure(model, "M").labels
    assert RatioEnclosure(model, "M").labels[:2] == [("q", 1), ("q", 2)]
