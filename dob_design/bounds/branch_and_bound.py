"""Vectorised best-first branch and bound for a certified maximum over a box.

The caller supplies two functions of a batch of boxes (arrays shaped (d, N)):

* ``upper(lo, hi) -> ub``: a sound upper bound of the objective over each box (-inf for a box
  outside the feasible set);
* ``attained(lo, hi) -> (values, points)``: the objective at one feasible point of each box (a
  value actually attained, -inf if none) and that point (array (k, N)).

The certified maximum is ``max(best attained, max ub over the boxes left)``; boxes whose upper
bound falls below the best attained value are discarded, which never loses the maximum.  A NaN
upper bound counts as +inf (the box is kept and split, never pruned).

The search stops when the gap tolerance is reached or when the work budget (a number of boxes)
is spent, never on wall-clock time: the boxes are processed in a fixed order, so the result
depends on the objective, the box and the budgets only.  The wall-clock safety cap of
:mod:`dob_design.budget` is checked once per iteration and ends the run with an exception,
never with a different bound.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from ..budget import check_wall_clock

__all__ = ["maximize", "BranchAndBoundResult", "grid_boxes"]


@dataclass
class BranchAndBoundResult:
    """Outcome of :func:`maximize`.

    ``upper`` is the certified upper bound; ``best``/``best_point`` the largest value attained;
    ``gap = (upper - best) / |best|``; ``converged`` whether the target gap was reached within
    the work budget ``max_boxes``; ``time_s`` is informative only.
    """

    upper: float
    best: float
    best_point: np.ndarray
    gap: float
    boxes: int
    iterations: int
    converged: bool
    time_s: float
    max_boxes: int = 0
    #: the partition (:func:`partition_record`), when ``maximize(record=True)``
    partition: dict | None = None

    def note(self) -> str | None:
        """None when converged, else why the search stopped (for the certificate)."""
        if self.converged:
            return None
        return f"work budget of {self.max_boxes} boxes spent at gap {self.gap:.3g}"


def _gap(upper, best):
    """(upper - best) / |best|; objectives may be negative (a minimum is maximised negated)."""
    if best != 0:
        return (upper - best) / abs(best)
    return np.inf if upper > best else 0.0


def _evaluate(upper, L, H):
    """upper(L, H) -> (ub, scores or None); an upper returning a tuple supplies split scores."""
    out = upper(L, H)
    if isinstance(out, tuple):
        ub, sc = out
        sc = None if sc is None else np.asarray(sc, float)
    else:
        ub, sc = out, None
    ub = np.asarray(ub, dtype=float)
    return np.where(np.isnan(ub), np.inf, ub), sc


def _attained(attained, L, H):
    """attained(L, H) with NaN values (no feasible point found) read as -inf."""
    vals, pts = attained(L, H)
    vals = np.asarray(vals, dtype=float)
    return np.where(np.isnan(vals), -np.inf, vals), pts


def grid_boxes(lo, hi, splits):
    """The uniform grid of ``splits[i]`` cells per dimension over ``[lo, hi]``: arrays (d, N)
    of the cells' lower and upper corners, the last dimension varying fastest.  Neighbours
    share their exact edges; the outer edges are lo and hi themselves.  A grid may also cut
    dimensions that are not split later (e.g. a discrete index, one cell per value)."""
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    cells = [np.linspace(lo[i], hi[i], int(k) + 1) if hi[i] > lo[i] else np.array([lo[i], hi[i]])
             for i, k in enumerate(splits)]
    grids = np.meshgrid(*[c[:-1] for c in cells], indexing="ij")
    grids_hi = np.meshgrid(*[c[1:] for c in cells], indexing="ij")
    return np.stack([g.ravel() for g in grids]), np.stack([g.ravel() for g in grids_hi])


def maximize(upper, attained, lo, hi, rtol=0.01, max_boxes=1_000_000, batch=1024,
             split=None, initial_splits=None,
             progress=None, scale=None, level_factor=0.7,
             attain_fraction=1.0, incumbent=None, boxes=None,
             record=False) -> BranchAndBoundResult:
    """Certified maximum of an objective over the box ``[lo, hi]``.

    Parameters
    ----------
    upper, attained : callable
        See the module docstring.  ``upper`` may also return ``(ub, scores)`` with scores
        shaped (d, N): the box is then split along its dimension of largest score (e.g. the
        contribution of each dimension to the overestimation), instead of ``scale * width``.
    lo, hi : array_like, shape (d,)
    rtol : float
        Stop when ``upper - best <= rtol |best|``.
    max_boxes : int
        Work budget: no iteration starts once this many boxes have been evaluated; the bound
        reached so far is then returned (``converged`` False).
    batch : int
        Boxes split per iteration (the most promising ones).
    split : array_like of bool, shape (d,), optional
        Dimensions that may be split (others keep their cells of the starting grid); all by
        default.
    initial_splits : array_like of int, shape (d,), optional
        Uniform number of cells per dimension to start from.
    scale : array_like, shape (d,), optional
        Sensitivity of the objective to each variable; without split scores the box is split
        along the dimension with the largest ``scale * width`` (relative width when omitted).
    progress : callable, optional
        Called after every iteration with (elapsed s, current upper bound, best, boxes alive).
    level_factor : float
        Boxes are refined level by level: only boxes with an upper bound above the level
        ``best + gap`` are kept in the (best-first) working set, the others wait in a pool, and
        the level's gap shrinks by this factor whenever the working set empties.  Every
        iteration then costs O(batch) instead of O(boxes alive).
    attain_fraction : float
        Share of the new boxes (those of largest upper bound) at which ``attained`` is called.
    incumbent : (float, array), optional
        A value attained at a known feasible point (e.g. the best of a sampling run) and that
        point: boxes are pruned against it from the start.
    boxes : (L, H), optional
        The starting boxes themselves (arrays (d, N) inside ``[lo, hi]``), e.g. one sub-domain
        of a :func:`grid_boxes` grid; they replace ``initial_splits``.
    record : bool
        Keep the partition (the split tree and every leaf's bound) in the result's
        ``partition`` (:func:`partition_record`), for an independent checker
        (:mod:`dob_design.verify`).  Bookkeeping only: the search is the same.

    The bound returned is always ``max(best attained, max ub over all boxes kept)``, boxes
    being discarded only when their upper bound is at most the best attained value.
    """
    start = time.perf_counter()
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    d = lo.size
    width0 = np.where(hi > lo, hi - lo, 1.0)
    weight = 1.0 / width0 if scale is None else np.asarray(scale, dtype=float)
    mask = np.ones(d, bool) if split is None else np.asarray(split, bool)
    mask &= hi > lo
    if boxes is not None:
        L, H = (np.array(b, dtype=float) for b in boxes)
    elif initial_splits is not None:
        L, H = grid_boxes(lo, hi, initial_splits)
    else:
        L, H = lo[:, None].copy(), hi[:, None].copy()

    def split_dims(Ls, Hs, sc):
        if sc is not None:
            rel = np.where(mask[:, None] & (Hs > Ls), sc, -np.inf)
            bad = ~np.isfinite(rel).any(axis=0) | (rel.max(axis=0) <= 0)
            dim = np.argmax(rel, axis=0)
            if bad.any():
                fb = np.where(mask[:, None], (Hs - Ls) * weight[:, None], -1.0)
                dim[bad] = np.argmax(fb[:, bad], axis=0)
            return dim.astype(np.int8 if d < 127 else np.int64)
        rel = np.where(mask[:, None], (Hs - Ls) * weight[:, None], -1.0)
        return np.argmax(rel, axis=0).astype(np.int8 if d < 127 else np.int64)

    ub, sc = _evaluate(upper, L, H)
    dim = split_dims(L, H, sc)
    roots = L.shape[1]
    # the split tree: node ids 0..roots-1 are the starting boxes; the k-th split (in order)
    # makes the nodes roots + 2k (lower half) and roots + 2k + 1 (upper half)
    nid = np.arange(roots, dtype=np.int64)
    tree = {"parents": [], "dims": [], "ub": [ub.copy()]} if record else None
    vals, pts = _attained(attained, L, H)
    k = int(np.argmax(vals))
    best, best_pt = float(vals[k]), pts[:, k].copy()
    if incumbent is not None and incumbent[0] > best:
        best, best_pt = float(incumbent[0]), np.asarray(incumbent[1], dtype=float).copy()
    iterations = 0
    total = L.shape[1]
    converged = False
    # working set (ub > level) and pool (best < ub <= level)
    pool = []  # list of (L, H, ub, dim)

    pool_max = [-np.inf]  # max ub in the pool (always <= level)

    def current_upper(ub_act):
        m = max(best, pool_max[0])
        if ub_act.size:
            m = max(m, float(ub_act.max()))
        return m

    finite = ub[np.isfinite(ub)]
    U0 = max(best, float(finite.max())) if finite.size else best  # infinite bounds never pool
    scale_b = abs(best) if best != 0 else 1.0
    level_gap = max(0.5 * (U0 - best), rtol * scale_b)
    level = best + level_gap
    while True:
        keep = ub > best
        L, H, ub, dim, nid = L[:, keep], H[:, keep], ub[keep], dim[keep], nid[keep]
        low = ub <= level
        if low.any():
            pool.append((L[:, low], H[:, low], ub[low], dim[low], nid[low]))
            pool_max[0] = max(pool_max[0], float(ub[low].max()))
            L, H, ub, dim, nid = L[:, ~low], H[:, ~low], ub[~low], dim[~low], nid[~low]
        if ub.size == 0:
            U = current_upper(ub)
            if _gap(U, best) <= rtol:
                converged = True
                break
            if total >= max_boxes:
                break
            check_wall_clock()
            # lower the level: bring back the pool boxes above it
            level_gap = max(level_gap * level_factor, 0.5 * rtol * scale_b)
            level = best + level_gap
            Ls, Hs, us, ds, ns = [], [], [], [], []
            newpool = []
            for P in pool:
                sel = P[2] > best
                if not sel.any():
                    continue
                up = sel & (P[2] > level)
                if up.any():
                    Ls.append(P[0][:, up]); Hs.append(P[1][:, up])
                    us.append(P[2][up]); ds.append(P[3][up]); ns.append(P[4][up])
                rest = sel & ~up
                if rest.any():
                    newpool.append((P[0][:, rest], P[1][:, rest], P[2][rest], P[3][rest],
                                    P[4][rest]))
            pool = newpool
            pool_max[0] = max((float(P[2].max()) for P in pool), default=-np.inf)
            if Ls:
                L, H = np.concatenate(Ls, axis=1), np.concatenate(Hs, axis=1)
                ub, dim, nid = np.concatenate(us), np.concatenate(ds), np.concatenate(ns)
            if len(pool) > 64:  # consolidate
                pool = [tuple(np.concatenate([P[j] for P in pool], axis=1 if j < 2 else 0)
                              for j in range(5))]
            continue
        if total >= max_boxes or not mask.any():
            break
        check_wall_clock()
        iterations += 1
        m = min(batch, ub.size)
        idx = np.argpartition(-ub, m - 1)[:m] if m < ub.size else np.arange(ub.size)
        rest = np.ones(ub.size, bool)
        rest[idx] = False
        Ls, Hs, ds = L[:, idx], H[:, idx], dim[idx].astype(np.int64)
        cols = np.arange(m)
        mid = 0.5 * (Ls[ds, cols] + Hs[ds, cols])
        L1, H1 = Ls.copy(), Hs.copy()
        H1[ds, cols] = mid
        L2, H2 = Ls.copy(), Hs.copy()
        L2[ds, cols] = mid
        Lc, Hc = np.concatenate([L1, L2], axis=1), np.concatenate([H1, H2], axis=1)
        ubc, scc = _evaluate(upper, Lc, Hc)
        # a child lies inside its parent: the parent's bound holds for it too
        ubc = np.minimum(ubc, np.concatenate([ub[idx], ub[idx]]))
        first = total  # the nodes made so far: the next split's children follow them
        kids = first + 2 * np.arange(m, dtype=np.int64)
        nidc = np.concatenate([kids, kids + 1])
        if record:
            tree["parents"].append(nid[idx])
            tree["dims"].append(ds.astype(np.int8))
            u = np.empty(2 * m)
            u[0::2], u[1::2] = ubc[:m], ubc[m:]
            tree["ub"].append(u)
        dimc = split_dims(Lc, Hc, scc)
        if attain_fraction < 1.0:
            na = max(1, int(np.ceil(attain_fraction * ubc.size)))
            sel = np.argpartition(-ubc, na - 1)[:na] if na < ubc.size else np.arange(ubc.size)
            vals, pts = _attained(attained, Lc[:, sel], Hc[:, sel])
        else:
            vals, pts = _attained(attained, Lc, Hc)
        k = int(np.argmax(vals))
        if vals[k] > best:
            best, best_pt = float(vals[k]), pts[:, k].copy()
        L = np.concatenate([L[:, rest], Lc], axis=1)
        H = np.concatenate([H[:, rest], Hc], axis=1)
        ub = np.concatenate([ub[rest], ubc])
        dim = np.concatenate([dim[rest], dimc])
        nid = np.concatenate([nid[rest], nidc])
        total += 2 * m
        U = current_upper(ub)
        if progress is not None:
            progress(time.perf_counter() - start, U, best, ub.size)
        if _gap(U, best) <= rtol:  # the target is met now: no need to empty the working set
            converged = True
            break
    U = current_upper(ub)
    return BranchAndBoundResult(upper=U, best=best, best_point=best_pt, gap=_gap(U, best),
                                boxes=total, iterations=iterations, converged=converged,
                                time_s=time.perf_counter() - start, max_boxes=int(max_boxes),
                                partition=None if tree is None else
                                partition_record(roots, tree))


def partition_record(roots: int, tree: dict) -> dict:
    """The partition of one branch and bound in compact form.

    ``roots`` starting boxes (node ids 0..roots-1); ``parents[k]`` the node cut by the k-th
    split, along dimension ``dims[k]`` at the midpoint ``(lo + hi) / 2``, into the nodes
    ``roots + 2k`` (lower half) and ``roots + 2k + 1``; ``leaves`` the nodes never split
    (ascending) and ``claims`` the upper bound of the objective each was given (float32
    rounded up; -inf: proved outside the feasible set).  The leaves cover the starting boxes.
    """
    parents = (np.concatenate(tree["parents"]) if tree["parents"]
               else np.zeros(0, np.int64)).astype(np.int32)
    dims = np.concatenate(tree["dims"]) if tree["dims"] else np.zeros(0, np.int8)
    ub = np.concatenate(tree["ub"])
    split = np.zeros(ub.size, bool)
    split[parents] = True
    leaves = np.flatnonzero(~split).astype(np.int32)
    c = ub[leaves].astype(np.float32)
    c = np.where(c.astype(float) < ub[leaves], np.nextafter(c, np.float32(np.inf)), c)
    return {"roots": int(roots), "parents": parents, "dims": dims, "leaves": leaves,
            "claims": c.astype(np.float32)}
