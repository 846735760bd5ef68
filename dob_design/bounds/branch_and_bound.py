"""Vectorised best-first branch and bound for a certified maximum over a box.

The caller supplies two functions of a batch of boxes (arrays shaped (d, N)):

* ``upper(lo, hi) -> ub``: a sound upper bound of the objective over each box (-inf for a box
  outside the feasible set);
* ``attained(lo, hi) -> (values, points)``: the objective at one feasible point of each box (a
  value actually attained, -inf if none) and that point (array (k, N)).

The certified maximum is ``max(best attained, max ub over the boxes left)``; boxes whose upper
bound falls below the best attained value are discarded, which never loses the maximum.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

__all__ = ["maximize", "BranchAndBoundResult"]


@dataclass
class BranchAndBoundResult:
    """Outcome of :func:`maximize`.

    ``upper`` is the certified upper bound; ``best``/``best_point`` the largest value attained;
    ``gap = (upper - best) / |best|``; ``converged`` whether the target gap was reached in time.
    """

    upper: float
    best: float
    best_point: np.ndarray
    gap: float
    boxes: int
    iterations: int
    converged: bool
    time_s: float


def _gap(upper, best):
    """(upper - best) / |best|; objectives may be negative (a minimum is maximised negated)."""
    if best != 0:
        return (upper - best) / abs(best)
    return np.inf if upper > best else 0.0


def maximize(upper, attained, lo, hi, rtol=0.01, time_budget=10.0, batch=1024,
             split=None, max_boxes=2_000_000, initial_splits=None,
             progress=None, scale=None) -> BranchAndBoundResult:
    """Certified maximum of an objective over the box ``[lo, hi]``.

    Parameters
    ----------
    upper, attained : callable
        See the module docstring.
    lo, hi : array_like, shape (d,)
    rtol : float
        Stop when ``upper - best <= rtol |best|``.
    time_budget : float
        Wall-clock seconds; on expiry the bound reached so far is returned (``converged`` False).
    batch : int
        Boxes split per iteration (the most promising ones).
    split : array_like of bool, shape (d,), optional
        Dimensions that may be split (others are kept whole); all by default.
    initial_splits : array_like of int, shape (d,), optional
        Uniform number of cells per dimension to start from.
    scale : array_like, shape (d,), optional
        Sensitivity of the objective to each variable; the box is split along the dimension
        with the largest ``scale * width`` (relative width when omitted).
    progress : callable, optional
        Called after every iteration with (elapsed s, current upper bound, best, boxes alive).
    """
    start = time.perf_counter()
    lo = np.asarray(lo, dtype=float)
    hi = np.asarray(hi, dtype=float)
    d = lo.size
    width0 = np.where(hi > lo, hi - lo, 1.0)
    weight = 1.0 / width0 if scale is None else np.asarray(scale, dtype=float)
    mask = np.ones(d, bool) if split is None else np.asarray(split, bool)
    mask &= hi > lo
    if initial_splits is not None:
        cells = [np.linspace(lo[i], hi[i], int(k) + 1) if mask[i] else np.array([lo[i], hi[i]])
                 for i, k in enumerate(initial_splits)]
        grids = np.meshgrid(*[c[:-1] for c in cells], indexing="ij")
        grids_hi = np.meshgrid(*[c[1:] for c in cells], indexing="ij")
        L = np.stack([g.ravel() for g in grids])
        H = np.stack([g.ravel() for g in grids_hi])
    else:
        L, H = lo[:, None].copy(), hi[:, None].copy()
    ub = upper(L, H)
    vals, pts = attained(L, H)
    k = int(np.argmax(vals))
    best, best_pt = float(vals[k]), pts[:, k].copy()
    iterations = 0
    total = L.shape[1]
    converged = False
    while True:
        keep = ub > best
        L, H, ub = L[:, keep], H[:, keep], ub[keep]
        U = max(best, float(ub.max())) if ub.size else best
        if _gap(U, best) <= rtol or ub.size == 0:
            converged = True
            break
        if time.perf_counter() - start > time_budget or total > max_boxes or not mask.any():
            break
        iterations += 1
        m = min(batch, ub.size)
        idx = np.argpartition(-ub, m - 1)[:m] if m < ub.size else np.arange(ub.size)
        rest = np.ones(ub.size, bool)
        rest[idx] = False
        Ls, Hs = L[:, idx], H[:, idx]
        rel = np.where(mask[:, None], (Hs - Ls) * weight[:, None], -1.0)
        dim = np.argmax(rel, axis=0)
        cols = np.arange(m)
        mid = 0.5 * (Ls[dim, cols] + Hs[dim, cols])
        L1, H1 = Ls.copy(), Hs.copy()
        H1[dim, cols] = mid
        L2, H2 = Ls.copy(), Hs.copy()
        L2[dim, cols] = mid
        Lc, Hc = np.concatenate([L1, L2], axis=1), np.concatenate([H1, H2], axis=1)
        ubc = upper(Lc, Hc)
        vals, pts = attained(Lc, Hc)
        k = int(np.argmax(vals))
        if vals[k] > best:
            best, best_pt = float(vals[k]), pts[:, k].copy()
        L = np.concatenate([L[:, rest], Lc], axis=1)
        H = np.concatenate([H[:, rest], Hc], axis=1)
        ub = np.concatenate([ub[rest], ubc])
        total += 2 * m
        if progress is not None:
            progress(time.perf_counter() - start, max(best, float(ub.max())), best, ub.size)
    U = max(best, float(ub.max())) if ub.size else best
    return BranchAndBoundResult(upper=U, best=best, best_point=best_pt, gap=_gap(U, best),
                                boxes=total, iterations=iterations, converged=converged,
                                time_s=time.perf_counter() - start)
