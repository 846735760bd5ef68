"""Charts drawn from certificate data alone (no simulation): the validation envelope and the
steady-state error of each validation run, both against eps.

Each function returns a matplotlib Figure, or None when the certificate has no data for it. With
``ax=None`` the figure is a bare :class:`matplotlib.figure.Figure` (Agg canvas, not registered
with pyplot, so nothing needs closing and nothing is ever shown); with ``ax`` it draws there.
"""

from __future__ import annotations

import math

__all__ = ["envelope_chart", "runs_chart"]

LINE = "#2b5d8a"
EPS = "#a23b2c"
MUTED = "#8a96a3"
FIGSIZE = (7.0, 2.6)


def _axes(ax):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=FIGSIZE, layout="constrained")
    return fig, fig.add_subplot()


def _style(ax):
    ax.grid(True, which="major", color="#dde3e8", linewidth=0.6)
    ax.grid(True, which="minor", color="#eef1f4", linewidth=0.4)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.tick_params(labelsize=8)


def _legend(ax):
    """Above the axes, right-aligned: the curves fill the plot area on a log scale."""
    ax.legend(fontsize=8, frameon=False, loc="lower right", bbox_to_anchor=(1.0, 1.0), ncol=3,
              borderaxespad=0.2)


def _eps_line(ax, eps):
    if eps is not None:
        ax.axhline(eps, color=EPS, linestyle="--", linewidth=1.1, label=f"eps = {eps:.4g}")


def envelope_chart(cert: dict, ax=None):
    """max over validation runs of ||q_r(t) - q(t)|| against t, with eps; log y.

    Uses ``cert["validation"]["envelope"]`` (``t`` and ``max_error``); None if absent.
    """
    envelope = ((cert.get("validation") or {}).get("envelope") or {})
    t, err = envelope.get("t"), envelope.get("max_error")
    if not t or not err or len(t) != len(err):
        return None
    pairs = [(ti, ei) for ti, ei in zip(t, err)
             if ti is not None and ei is not None and ei > 0 and math.isfinite(ei)]
    if not pairs:
        return None
    fig, ax = _axes(ax)
    ax.plot([p[0] for p in pairs], [p[1] for p in pairs], color=LINE, linewidth=1.2,
            label="max error over runs")
    _eps_line(ax, cert.get("eps"))
    ax.set_yscale("log")
    ax.set_xlim(pairs[0][0], pairs[-1][0])
    ax.set_xlabel("t [s]", fontsize=9)
    ax.set_ylabel("||q_r - q|| [rad]", fontsize=9)
    _style(ax)
    _legend(ax)
    return fig


def runs_chart(cert: dict, ax=None):
    """Steady-state error of every validation run (in certificate order) with eps; log y.

    Uses ``cert["validation"]["runs_detail"]``; None if it has fewer than two runs.
    """
    runs = (cert.get("validation") or {}).get("runs_detail") or []
    points = [(i, r.get("steady_state_error"), str(r.get("label", i)))
              for i, r in enumerate(runs)]
    points = [p for p in points if p[1] is not None and p[1] > 0 and math.isfinite(p[1])]
    if len(points) < 2:
        return None
    fig, ax = _axes(ax)
    vertex = [p for p in points if p[2].startswith("vertex")]
    random = [p for p in points if p[2].startswith("random")]
    named = [p for p in points if not p[2].startswith(("vertex", "random"))]
    if vertex:
        ax.scatter([p[0] for p in vertex], [p[1] for p in vertex], s=12, color=MUTED,
                   label="box vertices", zorder=3)
    if random:
        ax.scatter([p[0] for p in random], [p[1] for p in random], s=14, marker="^",
                   color="#9bb7cf", label="random plants", zorder=3)
    middle = sorted(p[1] for p in named)[len(named) // 2] if named else 0.0
    for p in named:
        ax.scatter([p[0]], [p[1]], s=22, color=LINE, zorder=4)
        # named plants are usually neighbours (runs 0 and 1): the upper label goes above
        ax.annotate(p[2], (p[0], p[1]), xytext=(5, 4 if p[1] >= middle else -10),
                    textcoords="offset points", fontsize=7, color=LINE)
    _eps_line(ax, cert.get("eps"))
    ax.set_yscale("log")
    ax.set_xlabel("validation run", fontsize=9)
    ax.set_ylabel("steady-state error [rad]", fontsize=9)
    _style(ax)
    _legend(ax)
    return fig
