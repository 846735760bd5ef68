"""The paper's 2-DOF arm (Ha & Back, Section 4, Table 1): the embedded default model."""

from __future__ import annotations

import casadi as ca
import numpy as np

from .manipulator import Manipulator

__all__ = ["paper_two_link", "PAPER_TABLE1"]

#: Table 1 of the paper: name -> (min, nominal, max, actual).
PAPER_TABLE1 = {
    "a1": (12.75, 15.0, 17.25, 17.0),
    "a2": (2.55, 3.0, 3.45, 2.65),
    "a3": (4.25, 5.0, 5.75, 4.25),
    "b": (2.975, 3.5, 4.025, 4.0),
    "g1": (5.95, 7.0, 8.05, 6.0),
    "g2": (2.125, 2.5, 2.875, 2.875),
}


def paper_two_link(table: dict | None = None) -> Manipulator:
    """The 2-DOF arm of Section 4 with theta = (a1, a2, a3, b, g1, g2).

    ``M = [[a1 + 2 a2 cos q2, a3 + a2 cos q2], [a3 + a2 cos q2, a3]]``,
    ``C = b sin q2 [[-dq2, -dq1 - dq2], [dq1, 0]]``,
    ``G = [g1 cos q1 + g2 cos(q1 + q2), g2 cos(q1 + q2)]``.

    Parameters
    ----------
    table : dict, optional
        name -> (min, nominal, max, actual); defaults to :data:`PAPER_TABLE1`.
    """
    table = PAPER_TABLE1 if table is None else table
    names = tuple(PAPER_TABLE1)
    q = ca.SX.sym("q", 2)
    dq = ca.SX.sym("dq", 2)
    theta = ca.SX.sym("theta", 6)
    a1, a2, a3, b, g1, g2 = ca.vertsplit(theta)
    c2, s2 = ca.cos(q[1]), ca.sin(q[1])
    M = ca.vertcat(ca.horzcat(a1 + 2 * a2 * c2, a3 + a2 * c2), ca.horzcat(a3 + a2 * c2, a3))
    C = b * s2 * ca.vertcat(ca.horzcat(-dq[1], -dq[0] - dq[1]), ca.horzcat(dq[0], 0))
    G = ca.vertcat(g1 * ca.cos(q[0]) + g2 * ca.cos(q[0] + q[1]), g2 * ca.cos(q[0] + q[1]))
    rows = np.array([table[k] for k in names], dtype=float)
    return Manipulator.from_expressions(
        "paper-2dof", q, dq, theta, M, C, G, names, rows[:, 1], rows[:, [0, 2]], rows[:, 3],
        description="2-DOF arm of Ha & Back, Section 4 (Table 1, about 15 % uncertainty)")
