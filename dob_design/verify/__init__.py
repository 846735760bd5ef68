"""``dob-design verify``: re-check a certificate with evaluators independent of tune's.

The certificate (``tune --json c.json``) and its proof file (:mod:`dob_design.proof`) hold, for
every constant found by branch and bound, the split tree of the search and the bound claimed
on each leaf.  :func:`verify`

1. re-derives the problem (the paper's example from the certificate's numbers, or the problem
   file given) and checks it against what the certificate states (gains, box, ranges, P_e);
2. per constant, rebuilds the starting grid of the root box, replays the splits (the leaves then
   cover the root box by construction), checks that the stored leaves are exactly the nodes
   never split, and bounds the objective on every leaf with its own evaluator: kappa2, kappa2_w
   and K(rho) by the Taylor forms and the local bound of ||H|| of
   :mod:`dob_design.verify.kappa2`, kappa1,
   ||M^-1 M_bar|| and kappa3 by ball arithmetic over the model's expression graph
   (:mod:`dob_design.verify.matrix`), the direction-aware bound's second-order norms by the
   Taylor forms of :mod:`dob_design.verify.second_order`; a leaf its enclosure cannot close is
   split further (a
   work budget per leaf).  A constant is confirmed when every leaf's bound is at most the
   certified value;
3. recomputes the chain of scalars to mu* (level sets, gamma1 and gamma2, invariance, K(rho)
   iteration, eps curve) in arb ball arithmetic from the confirmed constants
   (:mod:`dob_design.verify.chain`), and the direction-aware bound's (||Gamma||,
   ||Gamma^-1||, its eps at mu*, at the queried mu and on its curve;
   :mod:`dob_design.verify.direction`), and compares them with the certificate;
4. lists what it does not re-check (the inertia-metric theorem, the simulations, the derived
   design quantities) in ``skipped``.

``fraction < 1`` checks a seeded share of every constant's leaves: a partial check, never
reported as a full verification.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..budget import check_wall_clock, wall_clock_cap
from ..errors import InputError

__all__ = ["verify", "VerifyResult", "replay", "refine"]


@dataclass
class ConstantCheck:
    """The outcome for one constant."""

    name: str
    certified: float | None
    kind: str                        # "max" or "min"
    leaves: int = 0
    checked: int = 0
    extra_boxes: int = 0
    bound: float | None = None       # the bound the checked leaves confirm
    confirmed: bool = False
    reason: str | None = None
    time_s: float = 0.0

    def to_json(self) -> dict:
        return dict(self.__dict__)


@dataclass
class VerifyResult:
    constants: list = field(default_factory=list)
    chain: list = field(default_factory=list)
    fraction: float = 1.0
    seed: int = 0
    time_s: float = 0.0
    #: constants in the proof file that belong to theorems verify does not re-check
    skipped: list = field(default_factory=list)

    @property
    def partial(self) -> bool:
        return self.fraction < 1.0

    @property
    def failed(self) -> list[str]:
        return ([c.name for c in self.constants if not c.confirmed]
                + [c["name"] for c in self.chain if not c["confirmed"]])

    @property
    def ok(self) -> bool:
        return not self.failed

    def to_json(self) -> dict:
        return {"status": ("verification failed" if not self.ok else
                           "partial check passed" if self.partial else "verified"),
                "partial": self.partial, "fraction": self.fraction, "seed": self.seed,
                "failed": self.failed, "constants": [c.to_json() for c in self.constants],
                "chain": self.chain, "skipped": self.skipped, "time_s": self.time_s}


# -- the partition -----------------------------------------------------------------------------

def _grid(lo, hi, grid):
    """The starting grid: cells of [lo, hi], ``grid[i]`` per dimension, last fastest (rebuilt
    here; only its covering of [lo, hi] matters, which holds by construction)."""
    cells = []
    for a, b, k in zip(lo, hi, grid):
        if b > a:
            e = np.linspace(a, b, int(k) + 1)
            e[0], e[-1] = a, b
        else:
            e = np.array([a, b])
        cells.append(e)
    lo_g = np.meshgrid(*[c[:-1] for c in cells], indexing="ij")
    hi_g = np.meshgrid(*[c[1:] for c in cells], indexing="ij")
    return np.stack([g.ravel() for g in lo_g]), np.stack([g.ravel() for g in hi_g])


def replay(L0, H0, part: dict):
    """The leaf boxes of one stored sub-domain: the splits replayed on its starting boxes.

    Returns (L, H) of the leaves (in the order of ``part["leaves"]``) or raises
    :class:`InputError` when the tree is not a valid split tree (a node cut twice, a parent
    not yet made, a dimension out of range) or the stored leaves are not exactly the nodes
    never split (a leaf missing or extra: the leaves would not cover the sub-domain).
    """
    roots = int(part["roots"])
    if roots != L0.shape[1]:
        raise InputError("proof", f"{roots} starting boxes stored, {L0.shape[1]} in the grid")
    parents = np.asarray(part["parents"], dtype=np.int64)
    dims = np.asarray(part["dims"], dtype=np.int64)
    S = parents.size
    total = roots + 2 * S
    d = L0.shape[0]
    if dims.size != S or (S and (dims.min() < 0 or dims.max() >= d)):
        raise InputError("proof", "a split dimension is out of range")
    if S and (parents.min() < 0 or np.any(parents >= roots + 2 * np.arange(S))):
        raise InputError("proof", "a split cuts a node that does not exist yet")
    if np.unique(parents).size != S:
        raise InputError("proof", "a node is split twice")
    L = np.empty((d, total))
    H = np.empty((d, total))
    L[:, :roots], H[:, :roots] = L0, H0
    k0 = 0
    while k0 < S:
        # a run of splits whose parents all exist before the run starts
        cm = np.maximum.accumulate(parents[k0:])
        stop = np.flatnonzero(cm >= roots + 2 * k0)
        k1 = k0 + (int(stop[0]) if stop.size else S - k0)
        k1 = max(k1, k0 + 1)
        ks = np.arange(k0, k1)
        p, dm = parents[ks], dims[ks]
        lo, hi = L[:, p], H[:, p]
        cols = np.arange(ks.size)
        mid = 0.5 * (lo[dm, cols] + hi[dm, cols])
        a, b = roots + 2 * ks, roots + 2 * ks + 1
        L[:, a], H[:, a] = lo, hi
        H[dm, a] = mid
        L[:, b], H[:, b] = lo, hi
        L[dm, b] = mid
        k0 = k1
    split = np.zeros(total, bool)
    split[parents] = True
    expect = np.flatnonzero(~split)
    leaves = np.asarray(part["leaves"], dtype=np.int64)
    if leaves.size != expect.size or not np.array_equal(np.sort(leaves), expect):
        missing = np.setdiff1d(expect, leaves).size
        extra = np.setdiff1d(leaves, expect).size
        raise InputError("proof", f"the stored leaves do not cover the sub-domain ({missing} "
                         f"missing, {extra} not leaves)")
    return L[:, leaves], H[:, leaves]


def refine(bound, L, H, target: float, width, max_extra: int, kind: str = "max"):
    """Bound every box and split further the boxes whose bound exceeds ``target`` (``kind``
    "max"; for "min" below it), along the dimension of largest width / ``width``, until
    confirmed or ``max_extra`` more boxes are spent.  Returns (the bound reached over all the
    boxes: max for "max", min for "min"; extra boxes evaluated; boxes left unconfirmed)."""
    sign = 1.0 if kind == "max" else -1.0
    width = np.asarray(width, float)
    vals = sign * bound(L, H)
    good = vals <= sign * target
    worst_ok = float(vals[good].max()) if good.any() else -math.inf
    L, H, vals = L[:, ~good], H[:, ~good], vals[~good]
    extra = 0
    while L.shape[1] and extra < max_extra:
        check_wall_clock()
        m = min(L.shape[1], max(1, (max_extra - extra) // 2), 4096)
        Ls, Hs = L[:, :m], H[:, :m]
        rel = (Hs - Ls) / width[:, None]
        dm = np.argmax(rel, axis=0)
        cols = np.arange(m)
        mid = 0.5 * (Ls[dm, cols] + Hs[dm, cols])
        L1, H1, L2, H2 = Ls.copy(), Hs.copy(), Ls.copy(), Hs.copy()
        H1[dm, cols] = mid
        L2[dm, cols] = mid
        Lc, Hc = np.concatenate([L1, L2], axis=1), np.concatenate([H1, H2], axis=1)
        vc = sign * bound(Lc, Hc)
        extra += 2 * m
        ok = vc <= sign * target
        if ok.any():
            worst_ok = max(worst_ok, float(vc[ok].max()))
        L = np.concatenate([L[:, m:], Lc[:, ~ok]], axis=1)
        H = np.concatenate([H[:, m:], Hc[:, ~ok]], axis=1)
        vals = np.concatenate([vals[m:], vc[~ok]])
    reached = max(worst_ok, float(vals.max())) if vals.size else worst_ok
    return sign * reached, extra, int(L.shape[1])


# -- the tasks ---------------------------------------------------------------------------------

def _checker(task):
    """The evaluator of one constant (rebuilt once per process and content)."""
    from ..engine import problem_from_bytes, worker_cache
    import hashlib

    meta = task["meta"]
    digest = hashlib.sha256(task["problem"]).hexdigest()
    # a second-order norm's checker depends on its quantity only (every rho shares it)
    key = (("verify", digest, "second_order", meta["quantity"])
           if meta["objective"] == "second_order" else
           ("verify", digest, task["name"], json.dumps(meta, sort_keys=True)))

    def build():
        problem = problem_from_bytes(task["problem"])
        if meta["objective"] in ("kappa2", "second_order"):
            from ..quasi_steady_state import derive

            # re-derived once per process and problem, shared by its checkers
            qss = worker_cache(("verify", digest, "derive"), lambda: derive(problem))
        if meta["objective"] == "kappa2":
            from .kappa2 import Kappa2Checker

            return Kappa2Checker.for_partition(qss, task["P"], meta, task["seed"])
        if meta["objective"] == "second_order":
            from .second_order import SecondOrderChecker

            return SecondOrderChecker(qss, meta["quantity"])
        from .matrix import MatrixChecker

        return MatrixChecker(problem, task["name"], meta, task["P"])
    return worker_cache(key, build)


def _leaf_task(task) -> dict:
    """Bound one chunk of one constant's leaves (plain data in and out)."""
    t0 = time.perf_counter()
    check_wall_clock()
    chk = _checker(task)
    target = task["target"]
    fn = ((lambda L, H: chk.bound(L, H, target=target)) if chk.kind == "max" else chk.bound)
    bound, extra, left = refine(fn, task["L"], task["H"], target, task["width"],
                                task["max_extra"], chk.kind)
    return {"bound": bound, "extra": extra, "left": left, "n": int(task["L"].shape[1]),
            "time_s": time.perf_counter() - t0, "identity": getattr(chk, "identity", None)}


def _check_claims(name: str, claims, kind: str, objective: str, certified: float,
                  scale: float = 1.0) -> None:
    """The proof must be consistent with the certificate: every leaf's claimed bound (the
    search's upper bound of its objective; float32 rounded up) at most the certified value."""
    from ..bounds.constants import sigma_target

    c = np.asarray(claims, dtype=np.float64)
    c = c[np.isfinite(c) | (c > 0)]  # -inf: the leaf is claimed infeasible
    if not c.size:
        return
    if objective in ("kappa2", "second_order"):
        limit, top = certified, float(c.max())
    elif objective == "min_eig":       # claims of the negated minimum
        limit, top = -certified, float(c.max())
    else:                              # claims -sigma_lo; certified scale / sigma rounded up
        limit, top = -sigma_target(certified, scale), float(c.max())
    room = 2.0**-22 * abs(limit) + 1e-300   # float32 rounding of the claims
    if top > limit + room:
        bad = int((c > limit + room).sum())
        raise InputError("proof", f"{bad} leaves claim a bound beyond the certified value "
                         f"(the largest {abs(top):.6g})")


def _inverse_scale(name: str, meta: dict, P, n: int) -> float:
    """The factor of an inverse norm, proved here in ball arithmetic: ``||W Q||`` for kappa1
    (``||W T^-1|| <= ||W Q|| / sigma_min(T Q)``, W = 2 P_e[:, n:]), 1 for ||M^-1 M_bar||."""
    if meta.get("objective") != "inverse_norm" or name != "kappa1":
        return 1.0
    from ..rigorous.balls import ball_matrix, spectral_norm_upper

    W = 2 * np.asarray(P, dtype=float)[:, n:]
    return spectral_norm_upper(ball_matrix(W) * ball_matrix(np.asarray(meta["Q"], dtype=float)))


def _objective_target(name: str, meta: dict, certified: float, scale: float = 1.0):
    """(kind, target on the leaf objective) of a constant: the objective is the constant
    itself for kappa2 (max) and kappa3 (min); scale / sigma_min for the inverse norms, whose
    leaf objective is sigma_min (min), certified = scale / sigma_lo rounded up."""
    from ..bounds.constants import sigma_target

    if meta["objective"] in ("kappa2", "second_order"):
        return "max", certified
    if meta["objective"] == "min_eig":
        return "min", certified
    return "min", sigma_target(certified, scale)


def _bound_entry(data: dict, name: str):
    """The certificate's entry of constant ``name`` (a Bound's JSON)."""
    if name in ("kappa1", "kappa2", "kappa3", "norm_Minv_Mbar"):
        return data[name]
    if name.startswith("direction."):
        quantity, rho = name[len("direction."):].rstrip(")").split("(")
        for row in (data["theorems"].get("direction") or {}).get("second_order") or []:
            if row["rho"] == float(rho):
                return {"certified": row[quantity]["certified"], "kind": "max"}
        return None
    sharp = sharp_section(data)
    if name.startswith("kappa2_w"):
        return sharp.get("kappa2_w_bound")
    if name.startswith("K("):
        rho = float(name[2:].split(",")[0].rstrip(")"))
        for k in sharp.get("K", []):
            if math.isclose(k["rho"], rho, rel_tol=1e-5):
                return {"certified": k["certified"], "kind": "max"}
    return None


def sharp_section(data: dict) -> dict:
    """The section holding the sharp certificate's constants (w, l_w, kappa2_w, K(rho)): the
    sharp theorem's, else the direction-aware bound's (built on the same constants)."""
    th = data["theorems"]
    return th.get("sharp") or th.get("direction") or {}


def _not_rechecked(data: dict) -> list[dict]:
    """What the certificate states beyond the chain verify re-checks (listed, never silent)."""
    out = []
    energy = data["theorems"].get("energy")
    if isinstance(energy, dict) and energy.get("mu_star") is not None:
        used = (data.get("design") or {}).get("metric")
        out.append({"name": "theorems.energy", "reason": "the inertia-metric theorem's chain "
                    f"(mu* {energy['mu_star']:.6g}; the design uses the {used} metric)"})
    if data.get("validation"):
        out.append({"name": "validation", "reason": "the sampled-data simulation runs "
                    "(evidence, not part of the proof)"})
    out.append({"name": "design window, torque peaks, bandwidth", "reason": "derived "
                "quantities reported beside the certificate, not recomputed"})
    return out


def verify(cert_path: Path, problem_path: Path | None = None, engine=None, fraction: float = 1.0,
           seed: int = 0, chunk: int = 20000, max_extra_per_leaf: int = 64,
           progress=None, only=None) -> VerifyResult:
    """Re-check the certificate ``cert_path`` (module docstring); see :class:`VerifyResult`.

    ``only`` (names) restricts the leaf checks to these constants (the others are reported
    not confirmed): for tests and quick looks.

    Raises
    ------
    InputError
        Unreadable certificate or proof file, schema mismatch, or a problem that does not match.
    """
    from ..engine import Engine
    from ..proof import read_proof
    from ..schema import check_certificate
    from .chain import check_chain, load_problem

    t_start = time.perf_counter()
    if not (0 < fraction <= 1):
        raise InputError("--fraction", f"must be in (0, 1], got {fraction!r}")
    cert_path = Path(cert_path)
    if not cert_path.is_file():
        raise InputError("CERTIFICATE", f"{cert_path} is not a file")
    try:
        data = json.loads(cert_path.read_text(encoding="utf-8"))
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError("CERTIFICATE", f"{cert_path} is not valid JSON ({exc})") from None
    check_certificate(data, "CERTIFICATE", str(cert_path))
    parts = read_proof(data, cert_path)
    problem, P = load_problem(data, problem_path)
    engine = Engine() if engine is None else engine
    pbytes = engine.problem_bytes(problem)
    out = VerifyResult(fraction=float(fraction), seed=int(seed))
    rng = np.random.default_rng([int(seed), 20260])
    expected = [n for n in ("kappa1", "norm_Minv_Mbar", "kappa3", "kappa2") if
                (data.get(n) or {}).get("certified") is not None]
    for n in expected:
        if n not in parts and (only is None or n in only):
            out.constants.append(ConstantCheck(n, data[n]["certified"], data[n]["kind"],
                                               reason="no partition in the proof file"))
    for name, meta in parts.items():
        t0 = time.perf_counter()
        if only is not None and name not in only:
            continue
        if name.startswith(("K_E(", "kappa2_E(")):
            out.skipped.append({"name": name, "reason": "a constant of the inertia-metric "
                                "theorem, which verify does not re-check"})
            continue
        entry = _bound_entry(data, name)
        if entry is None or entry.get("certified") is None:
            out.constants.append(ConstantCheck(name, None, "max", reason="the certificate "
                                               "states no certified value for it"))
            continue
        certified = float(entry["certified"])
        scale = _inverse_scale(name, meta, P, problem.model.n)
        kind, target = _objective_target(name, meta, certified, scale)
        chk = ConstantCheck(name, certified, entry["kind"])
        out.constants.append(chk)
        if progress:
            progress(f"verify {name}")
        try:
            L0, H0 = _grid(np.asarray(meta["lo"]), np.asarray(meta["hi"]), meta["grid"])
            cover = np.zeros(L0.shape[1], int)
            tasks = []
            small = {k: v for k, v in meta.items() if k != "parts"}  # the arrays stay here
            width = (np.asarray(meta["hi"]) - np.asarray(meta["lo"])) / np.asarray(meta["grid"])
            width = np.where(width > 0, width, 1.0)
            for part in meta["parts"]:
                a, b = part["cols"]
                cover[a:b] += 1
                L, H = replay(L0[:, a:b], H0[:, a:b], part)
                chk.leaves += L.shape[1]
                _check_claims(name, part["claims"], kind, meta["objective"], certified, scale)
                if fraction < 1:
                    sel = rng.random(L.shape[1]) < fraction
                    L, H = L[:, sel], H[:, sel]
                for s in range(0, L.shape[1], chunk):
                    tasks.append({"name": name, "meta": small, "problem": pbytes, "P": P,
                                  "seed": int(data["reproducibility"].get("seed", 0)),
                                  "L": L[:, s:s + chunk], "H": H[:, s:s + chunk],
                                  "target": target, "width": width,
                                  "max_extra": max_extra_per_leaf * min(chunk, L.shape[1] - s)})
            if not np.all(cover == 1):
                raise InputError("proof", "the sub-domains do not cover the starting grid once")
            from .chain import check_domain

            check_domain(name, meta, data, problem, P)
            _checker(tasks[0]) if tasks else None  # refuse a partition it cannot read here
        except InputError as exc:
            chk.reason = exc.problem
            chk.time_s = time.perf_counter() - t0
            continue
        res = engine.map(_leaf_task, tasks, group=f"verify {name}",
                         labels=[f"verify {name} chunk {i}" for i in range(len(tasks))])
        chk.checked = sum(r["n"] for r in res)
        chk.extra_boxes = sum(r["extra"] for r in res)
        left = sum(r["left"] for r in res)
        bounds = [r["bound"] for r in res if r["n"]]
        reached = (max(bounds) if kind == "max" else min(bounds)) if bounds else None
        if reached is not None and meta["objective"] == "inverse_norm":
            from ..bounds.constants import inverse_norm_from_sigma

            reached = inverse_norm_from_sigma(reached, scale) if reached > 0 else math.inf
        chk.bound = reached
        ident = next((r["identity"] for r in res if r.get("identity")), None)
        if left:
            chk.reason = (f"{left} leaves not closed below the certified value "
                          f"{certified:.6g} (bound reached {reached:.6g})")
        elif ident is not None and not ident["holds"]:
            chk.reason = (f"the structure H = D (-M^-1 M_bar) the bound uses fails at a point "
                          f"(residual {ident['max_residual']:.3g})")
        else:
            chk.confirmed = True
        chk.time_s = time.perf_counter() - t0
    confirmed = {c.name: c.certified for c in out.constants if c.confirmed}
    out.chain = check_chain(data, confirmed, problem, P)
    out.skipped += _not_rechecked(data)
    out.time_s = time.perf_counter() - t_start
    return out


def run(cert_path, problem_path=None, workers=None, scheduler=None, fraction=1.0, seed=0,
        time_budget=None, progress=None) -> VerifyResult:
    """:func:`verify` on an engine of ``workers`` processes (or a scheduler), under the
    wall-clock cap ``time_budget`` (:mod:`dob_design.budget`)."""
    from ..engine import Engine

    with wall_clock_cap(time_budget):
        with Engine.start(workers, scheduler) as engine:
            return verify(cert_path, problem_path, engine=engine, fraction=fraction, seed=seed,
                          progress=progress)
