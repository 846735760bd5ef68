"""Array layout of batched CasADi evaluations, shared by the bounds.

CasADi returns the values of ``f.map(N)`` side by side (an (r, c N) matrix) and a vectorised
(column-major) matrix as a column; the bounds work on stacks (N, r, c).
"""

from __future__ import annotations

import casadi as ca
import numpy as np

__all__ = ["batched", "unvec", "map_stack", "vec_batch"]


def batched(f: ca.Function, cache: dict):
    """Evaluate ``f`` column-wise on arrays (k, N) through a cached ``f.map(N)``."""
    def run(*args):
        N = args[0].shape[1]
        if N not in cache:
            cache[N] = f.map(N)
        out = cache[N](*args)
        return [np.array(o) for o in out] if isinstance(out, (list, tuple)) else [np.array(out)]
    return run


def unvec(flat: np.ndarray, rows: int, cols: int | None = None) -> np.ndarray:
    """(rows*cols, N) column-major nonzeros -> (N, rows, cols) (cols = rows by default)."""
    cols = rows if cols is None else cols
    return flat.reshape(cols, rows, -1).transpose(2, 1, 0)


def map_stack(flat: np.ndarray, rows: int, cols: int) -> np.ndarray:
    """casadi map output (rows, cols*N) -> (N, rows, cols)."""
    return flat.reshape(rows, -1, cols).transpose(1, 0, 2)


def vec_batch(A: np.ndarray) -> np.ndarray:
    """(N, r, c) -> (r*c, N) column-major vec of each matrix (the inverse of :func:`unvec`)."""
    N, r, c = A.shape
    return A.transpose(0, 2, 1).reshape(N, r * c).T
