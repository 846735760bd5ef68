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

SMALL = dd.Settings(samples=1000, matrix_samples=1000, kappa2_boxes=20_000, K_boxes=2000,
                    kappa1_rtol=0.05, norm_rtol=0.05, validation_runs=0, random_plants=1,
                    boundary_starts=0, weight=0.125)


@pytest.fixture(scope="module")
def cert_dir(tmp_path_factory):
    d = tmp_path_factory.mktemp("verify")
    cert = dd.certify(dd.paper_problem(eps=0.5), settings=SMALL, validate_design=False)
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
    assert all(c["confirmed"] for c in res.chain if c["name"] in ("l (Omega_l)", "l_w (Omega_w)",
                                                                 "lambda_min, lambda_max of P_e"))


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
