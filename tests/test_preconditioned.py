"""The preconditioned quasi-steady state (quasi_steady_state.preconditioned_solve): the same
functions as CasADi's own solves, checked at seeded points against the unpreconditioned
derivation (an independent expression graph of the same values)."""

from pathlib import Path

import casadi as ca
import numpy as np
import pytest

import dob_design
from dob_design.quasi_steady_state import derive


def _problems():
    from dob_design.problem import paper_problem
    from dob_design.problem_file import load_problem

    yield paper_problem()
    yield load_problem(Path(dob_design.__file__).parent / "problems" / "planar-3link.toml")


@pytest.mark.parametrize("k", [0, 1])
def test_preconditioned_derivation_has_the_same_values(k):
    p = list(_problems())[k]
    n = p.model.n
    rng = np.random.default_rng(31 + k)
    A = np.linalg.inv(np.linalg.cholesky(np.array(p.model.M(np.zeros(n),
                                                             p.model.theta_nominal))).T)
    A = A @ (np.eye(n) + 0.1 * rng.normal(size=(n, n)))      # any invertible A
    plain, pre = derive(p), derive(p, precondition=A)
    lo, hi = p.model.theta_box[:, 0], p.model.theta_box[:, 1]
    for name in ("eta_star_dot", "g", "H", "eta_star_closed", "B"):
        args = [plain.t, plain.e, plain.eta_tilde, plain.theta]
        f0 = ca.Function("f0", args, [getattr(plain, name)])
        f1 = ca.Function("f1", [pre.t, pre.e, pre.eta_tilde, pre.theta], [getattr(pre, name)])
        for _ in range(20):
            x = [rng.uniform(0, 10), rng.normal(size=2 * n) * 0.3, rng.normal(size=n),
                 lo + (hi - lo) * rng.random(lo.size)]
            v0, v1 = np.array(f0(*x)), np.array(f1(*x))
            assert np.allclose(v0, v1, rtol=1e-8, atol=1e-9 * (1 + np.abs(v0).max())), name


def test_ldl_solve_against_numpy():
    """The written-out LDL' solve (quasi_steady_state.ldl_solve) against numpy's solve at
    seeded symmetric matrices (positive definite and indefinite ones with nonzero leading
    minors), and free of square roots (the reason it replaces CasADi's QR)."""
    from dob_design.quasi_steady_state import ldl_solve

    rng = np.random.default_rng(41)
    for n in (1, 3, 6):
        S0, b = ca.SX.sym("S", n, n), ca.SX.sym("b", n, 2)
        f = ca.Function("f", [S0, b], [ldl_solve((S0 + S0.T) / 2, b)])
        ops = {f.instruction_id(k) for k in range(f.n_instructions())}
        assert ca.OP_SQRT not in ops
        for k in range(20):
            X = rng.normal(size=(n, n))
            X = X @ X.T + 0.1 * np.eye(n) if k % 2 else X + X.T
            B = rng.normal(size=(n, 2))
            ref = np.linalg.solve(X, B)
            assert np.allclose(np.array(f(X, B)), ref, rtol=1e-7,
                               atol=1e-9 * np.linalg.cond(X) * np.abs(ref).max())
