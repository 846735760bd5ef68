"""dob-design verify: a certificate re-checked by evaluators independent of tune's."""

import io
import json
import shutil

import casadi as ca
import numpy as np
import pytest

import dob_design as dd
from dob_design.bounds.interval import IntervalFunction
from dob_design.cli import main
from dob_design.proof import read_proof
from dob_design.rigorous.ball_sx import BallFunction, ball, box_ball
from dob_design.verify import verify

SMALL = dd.Settings(samples=500, matrix_samples=500, kappa2_boxes=20_000, K_boxes=2000,
                    K_samples=500, kappa1_rtol=0.05, norm_rtol=0.05, kappa1_boxes=12_000,
                    norm_boxes=12_000, kappa3_boxes=8000, validation_runs=0, random_plants=1,
                    boundary_starts=0, weight=0.125)


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("verify")
    cert = dd.certify(dd.paper_problem(eps=0.5), settings=SMALL, validate_design=False,
                      theorem="sharp")
    assert cert.status == "certified", cert.verdict
    data = cert.to_json()
    data["proof"] = cert.write_proof(d / "c.json")
    (d / "c.json").write_text(json.dumps(data))
    return d


def _copy(cert_dir, tmp_path, edit=None):
    shutil.copy(cert_dir / "c.proof.npz", tmp_path / "c.proof.npz")
    data = json.loads((cert_dir / "c.json").read_text())
    if edit is not None:
        edit(data, tmp_path)
    (tmp_path / "c.json").write_text(json.dumps(data))
    return tmp_path / "c.json"


def test_verify_confirms_kappa2_and_the_chain(cert_dir):
    res = verify(cert_dir / "c.json", only={"kappa2"})
    (k2,) = res.constants
    assert k2.confirmed and k2.checked == k2.leaves > 0
    assert k2.bound <= k2.certified
    linked = ("l (Omega_l)", "l_w (Omega_w)", "lambda_min, lambda_max of P_e", "delta_eta",
              "Lyapunov inequality, lambda")
    assert {c["name"] for c in res.chain if c["confirmed"]} >= set(linked)


def test_partial_check_passes_and_says_so(cert_dir, capsys, tmp_path):
    out = tmp_path / "v.json"
    rc = main(["verify", str(cert_dir / "c.json"), "--fraction", "0.02", "--seed", "1",
               "--json", str(out)])
    text = capsys.readouterr().out
    assert rc == 0
    assert "PARTIAL CHECK" in text and "VERIFIED" not in text
    v = json.loads(out.read_text())
    assert v["partial"] and v["status"] == "partial check passed"
    assert all(c["confirmed"] for c in v["constants"]) and len(v["constants"]) >= 6


def test_lowered_kappa2_is_refuted(cert_dir, tmp_path):
    def edit(data, _):
        data["kappa2"]["certified"] *= 0.99
    res = verify(_copy(cert_dir, tmp_path, edit), only={"kappa2"})
    assert "kappa2" in res.failed


def test_raised_mu_star_is_refuted(cert_dir, tmp_path, capsys):
    def edit(data, _):
        data["theorems"]["sharp"]["mu_star"] *= 1.05
        data["mu_star"] = data["theorems"]["sharp"]["mu_star"]
    path = _copy(cert_dir, tmp_path, edit)
    res = verify(path, fraction=0.01)
    assert any(f.startswith("mu* (sharp)") for f in res.failed)


def test_a_removed_leaf_is_refuted(cert_dir, tmp_path):
    import hashlib

    def edit(data, tmp):
        with np.load(tmp / "c.proof.npz") as z:
            arrays = {k: z[k] for k in z.files}
        arrays["kappa2/0/leaves"] = arrays["kappa2/0/leaves"][1:]
        arrays["kappa2/0/claims"] = arrays["kappa2/0/claims"][1:]
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        (tmp / "c.proof.npz").write_bytes(buf.getvalue())
        data["proof"]["sha256"] = hashlib.sha256(buf.getvalue()).hexdigest()
    res = verify(_copy(cert_dir, tmp_path, edit), only={"kappa2"})
    (k2,) = res.constants
    assert not k2.confirmed and "cover" in k2.reason


def test_cli_exit_codes(cert_dir, tmp_path, capsys):
    bad = tmp_path / "bad.json"
    bad.write_text("{")
    assert main(["verify", str(bad)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "Traceback" not in err

    def edit(data, _):
        data["theorems"]["sharp"]["mu_star"] *= 1.05
        data["mu_star"] = data["theorems"]["sharp"]["mu_star"]
    rc = main(["verify", str(_copy(cert_dir, tmp_path, edit)), "--fraction", "0.01"])
    err = capsys.readouterr().err
    assert rc == 1 and "mu* (sharp)" in err and err.count("\n") == 1


def test_wall_clock_cap_exits_3(cert_dir, capsys):
    # a cap far below any work: the first check stops the run
    assert main(["verify", str(cert_dir / "c.json"), "--time-budget", "1e-6"]) == 3
    assert capsys.readouterr().err.count("\n") == 1


def test_proof_file_round_trip(cert_dir):
    data = json.loads((cert_dir / "c.json").read_text())
    parts = read_proof(data, cert_dir / "c.json")
    assert {"kappa1", "kappa2", "kappa3", "norm_Minv_Mbar"} <= set(parts)
    for meta in parts.values():
        for sub in meta["parts"]:
            # each split makes two nodes, the leaves are the nodes never split
            assert sub["leaves"].size == sub["roots"] + sub["parents"].size


# -- the ball evaluator against independent truth ----------------------------------------------

def _model_functions():
    p = dd.paper_problem()
    m = p.model
    return m, [ca.Function("M", [m.q, m.theta], [ca.vec(ca.densify(m.M_expr))])]


def test_ball_evaluator_contains_casadi_float_values():
    m, fns = _model_functions()
    rng = np.random.default_rng(0)
    for f in fns:
        bf = BallFunction(f)
        for _ in range(20):
            q = rng.uniform(-np.pi, np.pi, m.n)
            th = rng.uniform(m.theta_box[:, 0], m.theta_box[:, 1])
            (vals,) = bf([[ball(x) for x in q], [ball(x) for x in th]])
            ref = np.array(f(q, th)).ravel()
            for v, r in zip(vals, ref):
                assert float(v.lower()) - 1e-12 * abs(r) <= r <= float(v.upper()) + 1e-12 * abs(r)
                assert float(v.rad()) <= 1e-12 * (1 + abs(r))


def test_ball_and_interval_enclosures_contain_sampled_values():
    from dob_design.quasi_steady_state import derive

    p = dd.paper_problem()
    qss = derive(p)
    y = ca.vertcat(qss.t, qss.e, qss.theta)
    f = ca.Function("g", [y], [ca.densify(qss.g)])
    bf, itv = BallFunction(f), IntervalFunction(f)
    rng = np.random.default_rng(1)
    d = y.numel()
    for _ in range(5):
        c = np.concatenate([[rng.uniform(0, 10)], rng.uniform(-0.2, 0.2, 4),
                            rng.uniform(p.model.theta_box[:, 0], p.model.theta_box[:, 1])])
        r = 1e-3 * (1 + np.abs(c))
        lo, hi = c - r, c + r
        (vals,) = bf([[box_ball(a, b) for a, b in zip(lo, hi)]])
        (il, ih), = itv([lo[:, None]], [hi[:, None]])
        X = lo[:, None] + (hi - lo)[:, None] * rng.random((d, 200))
        S = np.array(f.map(200)(X))
        for k, v in enumerate(vals):
            assert np.all(S[k] >= float(v.lower())) and np.all(S[k] <= float(v.upper()))
            assert np.all(S[k] >= il[k, 0]) and np.all(S[k] <= ih[k, 0])


# -- the kappa2 path against independent truth (dense seeded sampling) -------------------------

def _qss():
    from dob_design.quasi_steady_state import derive

    return derive(dd.paper_problem())


def _boxes(rng, N, scale):
    C = np.vstack([rng.uniform(0, 10, N), rng.uniform(-0.3, 0.3, (4, N))])
    R = np.array([0.2, 0.05, 0.05, 0.2, 0.2])[:, None] * scale * rng.uniform(0.2, 1, (5, N))
    return C - R, C + R


def test_taylor_forms_contain_sampled_values():
    from dob_design.verify.taylor import TaylorFunction

    x = ca.SX.sym("x", 3)
    f = ca.Function("f", [x], [ca.vertcat(ca.sin(x[0]) * x[1] / (2 + ca.cos(x[2])),
                                          (x[0] - x[2]) ** 2 - 3 * x[1] / 7,
                                          ca.cos(x[0] * x[1]) + 1 / (x[2] + 4))])
    tf = TaylorFunction(f)
    rng = np.random.default_rng(3)
    N = 50
    C = rng.uniform(-2, 2, (3, N))
    R = rng.uniform(0.01, 0.8, (3, N))
    (c, A, e), = tf(C, R)
    for _ in range(20):
        eps = rng.uniform(-1, 1, (3, N))
        eps[:, :10] = np.sign(eps[:, :10])          # corners too
        val = np.array(f.map(N)(C + R * eps))
        lin = c + np.einsum("dmN,dN->mN", A, eps)
        assert np.all(np.abs(val - lin) <= e)
    # first order: the remainder shrinks like r^2
    (_, _, e2), = tf(C, R / 16)
    assert np.median(e2 / np.maximum(e, 1e-300)) < 1 / 64


def _sampled_h_norms(qss, L, H, rng, S):
    """||H|| at S seeded points of every box (t, e) x parameter box (half at its vertices)."""
    box = qss.problem.model.theta_box
    N = L.shape[1]
    Hf = ca.Function("H", [qss.t, qss.e, qss.theta], [ca.densify(qss.H)])
    y = L[:, :, None] + (H - L)[:, :, None] * rng.random((5, N, S))
    th = box[:, :1, None] + (box[:, 1:] - box[:, :1])[:, :, None] * rng.random((6, N, S))
    corner = rng.random((1, N, S)) < 0.5
    th = np.where(corner, np.where(rng.random((6, N, S)) < 0.5, box[:, :1, None],
                                   box[:, 1:, None]), th)
    out = np.array(Hf.map(N * S)(y[0].reshape(1, -1), y[1:].reshape(4, -1), th.reshape(6, -1)))
    Hm = out.reshape(2, N * S, 2).transpose(1, 0, 2)          # hcat of 2 x 2 blocks
    return (y, th), np.linalg.norm(Hm, 2, axis=(1, 2)).reshape(N, S).max(axis=1)


def test_local_h_bound_is_never_below_sampled_norms():
    from dob_design.verify.hbound import HBound

    qss = _qss()
    hb = HBound(qss)
    rng = np.random.default_rng(5)
    N, S = 40, 300
    L, H = _boxes(rng, N, 0.5)
    # ||M^-1 M_bar|| over these boxes, sampled with room: the bound takes an upper bound of it
    c_MM = 2.5
    K = hb.bound(L, H, c_MM)
    Ls, Hs = _boxes(np.random.default_rng(6), N, 0.02)
    _, worst_s = _sampled_h_norms(qss, Ls, Hs, rng, S)
    Ks = hb.bound(Ls, Hs, c_MM)
    assert np.all(Ks >= worst_s)
    # on small boxes the loss is that of the sub-boxes of theta (second order in their width)
    assert np.min(Ks / worst_s) < 1.1 and np.median(Ks / worst_s) < 1.4
    (y, th), worst = _sampled_h_norms(qss, L, H, rng, S)
    assert np.all(np.isfinite(K)) and np.all(K >= worst)
    assert np.median(K / worst) < 1.7
    # the c_MM it was given matters only through the spread terms (never below either way)
    Mf = ca.Function("MM", [qss.t, qss.e, qss.theta], [ca.densify(-qss.B)])
    MM = np.array(Mf.map(N * S)(y[0].reshape(1, -1), y[1:].reshape(4, -1), th.reshape(6, -1)))
    Bm = MM.reshape(2, N * S, 2).transpose(1, 0, 2)
    assert np.linalg.norm(Bm, 2, axis=(1, 2)).max() <= c_MM


@pytest.mark.parametrize("local_h", [True, False])
def test_kappa2_leaf_bound_is_never_below_the_sampled_objective(local_h):
    from dob_design.lyapunov import error_lyapunov
    from dob_design.verify.kappa2 import Kappa2Checker

    qss = _qss()
    p = qss.problem
    P = error_lyapunov(p.Kp, p.Kd).P_e
    l, c_MM = 0.05, 2.5
    chk = Kappa2Checker(qss, P, l, 1.0, c_MM)
    assert chk.TG is not None and chk.hb is not None
    if not local_h:
        chk.hb = None           # the path of problems without the local bound: c_MM ||D_v||
    f = qss.function("eta_star_dot")
    rng = np.random.default_rng(7)
    N, S = 30, 400
    # boxes about points of the ellipsoid e' P e <= l
    Lc = np.linalg.cholesky(np.linalg.inv(P))
    u = rng.normal(size=(4, N))
    e = Lc @ (u / np.linalg.norm(u, axis=0)) * np.sqrt(l) * rng.uniform(0.3, 0.95, N)
    C = np.vstack([rng.uniform(0, 10, N), e])
    R = np.array([0.1, 0.01, 0.01, 0.03, 0.03])[:, None] * rng.uniform(0.3, 1, (5, N))
    L, H = C - R, C + R
    b = chk.bound(L, H)
    box = p.model.theta_box
    y = L[:, :, None] + (H - L)[:, :, None] * rng.random((5, N, S))
    ee = y[1:].reshape(4, -1)
    q = np.einsum("iN,ij,jN->N", ee, P, ee)
    rho = np.sqrt(np.maximum(0.0, 2 * (l - q)))
    th = np.where(rng.random((6, N * S)) < 0.5, box[:, :1], box[:, 1:])
    # g and H at every sample, then ||g + H eta|| on the circle ||eta|| = rho (the maximum over
    # the disk of a convex function is on its boundary), 90 directions
    t = y[0].reshape(1, -1)
    g = np.array(f.map(N * S)(t, ee, np.zeros((2, N * S)), th))
    Hf = ca.Function("H", [qss.t, qss.e, qss.theta], [ca.densify(qss.H)])
    Hm = np.array(Hf.map(N * S)(t, ee, th)).reshape(2, N * S, 2).transpose(1, 0, 2)
    phi = np.linspace(0, 2 * np.pi, 90, endpoint=False)
    u = np.stack([np.cos(phi), np.sin(phi)])                               # (2, 90)
    vals = g.T[:, :, None] + rho[:, None, None] * np.einsum("Nij,jk->Nik", Hm, u)
    val = np.linalg.norm(vals, axis=1).max(axis=1)
    val = np.where(q <= l, val, -np.inf).reshape(N, S).max(axis=1)
    assert np.all(np.isfinite(b[np.isfinite(val)]))
    assert np.all(b >= val)
    # useful on these small boxes (the decoupling ||g|| + K rho costs about a fifth)
    assert np.median(b / val) < (1.3 if local_h else 1.6)


def test_contraction_keeps_every_point_of_the_ellipsoid():
    from dob_design.verify.kappa2 import Kappa2Checker

    qss = _qss()
    rng = np.random.default_rng(11)
    A = rng.normal(size=(4, 4))
    P = A @ A.T + 0.5 * np.eye(4)
    l = 0.3
    chk = Kappa2Checker(qss, P, l, 1.0, 2.5)
    N, S = 200, 500
    L, H = _boxes(rng, N, 2.0)
    L2, H2, ok = chk.contract(L, H)
    y = L[:, :, None] + (H - L)[:, :, None] * rng.random((5, N, S))
    e = y[1:]
    inside = np.einsum("iNs,ij,jNs->Ns", e, P, e) <= l
    within = np.all((y >= L2[:, :, None]) & (y <= H2[:, :, None]), axis=0)
    assert np.all(within[inside])
    assert np.all(ok[inside.any(axis=1)])
    assert np.any(~ok) and np.any((H2 - L2) < (H - L))     # it does contract


def test_lowered_gamma1_is_refuted_and_the_rest_is_listed(cert_dir, tmp_path):
    def edit(data, _):
        data["theorems"]["sharp"]["gamma1"] *= 0.99
    res = verify(_copy(cert_dir, tmp_path, edit), only={"kappa2"})
    assert "gamma1 (peak gain)" in res.failed and "gamma2 (peak gain)" not in res.failed
    names = {c["name"] for c in res.skipped}
    assert "design window, torque peaks, bandwidth" in names


# -- the direction-aware bound -----------------------------------------------------------------

@pytest.fixture(scope="module")
def dir_cert(tmp_path_factory):
    d = tmp_path_factory.mktemp("verify_direction")
    cert = dd.certify(dd.paper_problem(eps=0.5), settings=SMALL, validate_design=False,
                      theorem="direction", mu=1e-3)
    assert cert.status == "certified", cert.verdict
    data = cert.to_json()
    # the split term is in use at mu = 1e-3: well below the sharp certificate's bound there
    from dob_design.verify.chain import _eps_sharp

    t = data["theorems"]["direction"]
    sharp = _eps_sharp(1e-3, t["kappa2_w"], data["kappa3"]["certified"],
                       [(k["rho"], k["certified"]) for k in t["K"]], t["gamma1"], t["b"])
    assert data["mu_query"]["eps_guaranteed"]["direction"] < float(sharp.upper()) / 2
    data["proof"] = cert.write_proof(d / "c.json")
    (d / "c.json").write_text(json.dumps(data))
    return d


def _second_order_names(path):
    data = json.loads(path.read_text())
    return sorted(n for n in read_proof(data, path) if n.startswith("direction."))


def _chain(data):
    """The chain recomputed as if every stored constant were confirmed (the leaf checks are
    the tests above and below): isolates the direction-aware chain's arithmetic."""
    from dob_design.verify import _bound_entry
    from dob_design.verify.chain import check_chain, load_problem

    problem, P = load_problem(data)
    names = set(data["proof"]["constants"]) | {"kappa1", "kappa2", "kappa3", "norm_Minv_Mbar"}
    confirmed = {n: _bound_entry(data, n)["certified"] for n in names}
    return {c["name"]: c for c in check_chain(data, confirmed, problem, P)}


def test_verify_rechecks_the_direction_bound(dir_cert):
    path = dir_cert / "c.json"
    names = _second_order_names(path)
    assert {n.split("(")[0] for n in names} == {"direction.eta_star_dot", "direction.Rdot",
                                                "direction.J", "direction.H"}
    res = verify(path, only=set(names))
    assert [c.name for c in res.constants] == names
    for c in res.constants:
        assert c.confirmed and c.checked == c.leaves > 0 and c.bound <= c.certified, c.name
    assert "theorems.direction" not in {s["name"] for s in res.skipped}
    chain = _chain(json.loads(path.read_text()))
    for name in ("||Gamma|| (direction)", "||Gamma^-1|| (direction)", "eps curve (direction)",
                 "eps at mu* (direction)", "eps at mu = 0.001 (direction)",
                 "mu* (direction): eps_direction(mu) <= eps for every mu <= mu*",
                 "mu* (design: direction)"):
        assert chain[name]["confirmed"], chain[name]
    # the recomputed bound at mu = 1e-3 is the certificate's (to rounding), well below sharp's
    q = chain["eps at mu = 0.001 (direction)"]
    assert q["recomputed"] <= q["certificate"] <= q["recomputed"] * (1 + 1e-9)


@pytest.mark.parametrize("edit, failed", [
    (lambda d: d["mu_query"]["eps_guaranteed"].__setitem__(
        "direction", d["mu_query"]["eps_guaranteed"]["direction"] * 0.99),
     "eps at mu = 0.001 (direction)"),
    (lambda d: d["theorems"]["direction"].__setitem__(
        "gamma_inv_norm", d["theorems"]["direction"]["gamma_inv_norm"] * 0.99),
     "||Gamma^-1|| (direction)"),
    (lambda d: d["theorems"]["direction"].__setitem__(
        "eps_at_mu_star", d["theorems"]["direction"]["eps_at_mu_star"] * 0.99),
     "eps at mu* (direction)"),
    (lambda d: [p.__setitem__("eps", p["eps"] * 0.99)
                for p in d["theorems"]["direction"]["eps_curve"][:3]],
     "eps curve (direction)"),
])
def test_a_lowered_direction_bound_is_refuted(dir_cert, edit, failed):
    data = json.loads((dir_cert / "c.json").read_text())
    assert _chain(data)[failed]["confirmed"]
    edit(data)
    assert not _chain(data)[failed]["confirmed"]


@pytest.mark.parametrize("quantity", ["Rdot", "J", "H", "eta_star_dot"])
def test_a_lowered_second_order_norm_is_refuted(dir_cert, tmp_path, quantity):
    name = next(n for n in _second_order_names(dir_cert / "c.json")
                if n.startswith(f"direction.{quantity}("))
    rho = float(name.split("(")[1].rstrip(")"))

    def edit(data, _):
        row = next(r for r in data["theorems"]["direction"]["second_order"] if r["rho"] == rho)
        row[quantity]["certified"] *= 0.99
    res = verify(_copy(dir_cert, tmp_path, edit), only={name})
    (c,) = res.constants
    assert c.name in res.failed and "beyond the certified value" in c.reason


def test_cli_refutes_a_lowered_direction_bound(dir_cert, tmp_path, capsys):
    def edit(data, _):
        data["mu_query"]["eps_guaranteed"]["direction"] *= 0.99
    rc = main(["verify", str(_copy(dir_cert, tmp_path, edit)), "--fraction", "0.02"])
    err = capsys.readouterr().err
    assert rc == 1 and "eps at mu = 0.001 (direction)" in err


def test_second_order_checker_is_never_below_sampled_norms():
    """The checker's bound of each norm over seeded boxes of S(rho) against the norms at seeded
    points inside them (float evaluation of the same expressions)."""
    from dob_design.bounds.second_order import QUANTITIES, SecondOrder, s_rho_box
    from dob_design.quasi_steady_state import derive
    from dob_design.verify.second_order import SecondOrderChecker

    p = dd.paper_problem(eps=0.1)
    so = SecondOrder(derive(p), 40.0, use_c=False)
    lo, hi = s_rho_box(0.05, 0.55, 0.68, 2.43, 2, 40.0, so.theta_box)
    rng = np.random.default_rng(5)
    a = lo[:, None] + (hi - lo)[:, None] * rng.random((lo.size, 64))
    b = np.minimum(a + (hi - lo)[:, None] * rng.random((lo.size, 64)) * 0.05, hi[:, None])
    checked = derive(p)  # verify's own derivation, not the one tune's bounds use
    for q in QUANTITIES:
        ub = SecondOrderChecker(checked, q).bound(a, b)
        for _ in range(20):
            Z = a + (b - a) * rng.random(a.shape)
            vals = np.linalg.norm(so.block(so.values(Z), q), axis=0)
            assert np.all(ub >= vals), q
        assert np.all(np.isfinite(ub))
