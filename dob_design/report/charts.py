"""Charts drawn from certificate data: the certified eps against mu of every theorem (the
report's central chart, optionally with simulated points), the validation envelope and the
steady-state error of each validation run, against eps and the certified bounds.

Each function returns a matplotlib Figure, or None when the certificate has no data for it. With
``ax=None`` the figure is a bare :class:`matplotlib.figure.Figure` (Agg canvas, not registered
with pyplot, so nothing needs closing and nothing is ever shown); with ``ax`` it draws there.
The simulations behind the eps-mu chart are run by :func:`dob_design.figures.eps_mu_simulation`;
this module never simulates.
"""

from __future__ import annotations

import math

__all__ = ["eps_mu_chart", "envelope_chart", "runs_chart", "realisable_mu"]

LINE = "#2b5d8a"
EPS = "#a23b2c"
MUTED = "#8a96a3"
FIGSIZE = (7.0, 2.6)
#: One colour per theorem, the same in every chart.
THEOREM_COLORS = {"sharp": "#2b5d8a", "direction": "#2a9d8f", "theorem2": "#c4661f",
                  "theorem1": "#5f8a3a"}
OTHER_COLORS = ("#7b4f9d", "#8c564b", "#b5838d")
SIMULATED = "#1f2a33"
UNREALISABLE = "#c9d0d6"


def _axes(ax, figsize=FIGSIZE):
    if ax is not None:
        return ax.figure, ax
    from matplotlib.figure import Figure

    fig = Figure(figsize=figsize, layout="constrained")
    fig._dob_own = True  # the legend may go below the axes
    return fig, fig.add_subplot()


def _fmt(x) -> str:
    from .format import fmt

    return fmt(x)


def theorem_color(name: str, order: int = 0) -> str:
    return THEOREM_COLORS.get(name, OTHER_COLORS[order % len(OTHER_COLORS)])


def _title(cert: dict, name: str) -> str:
    return ((cert.get("theorems") or {}).get(name) or {}).get("title") or name


def _positive(x) -> bool:
    return x is not None and math.isfinite(x) and x > 0


def realisable_mu(cert: dict) -> float | None:
    """The smallest realisable mu: lambda_max(Gamma) / max_bandwidth (None when unknown)."""
    import numpy as np

    bw = (cert.get("reproducibility") or {}).get("max_bandwidth")
    gamma = cert.get("gamma")
    if not _positive(bw) or gamma is None:
        return None
    g = np.atleast_2d(np.asarray(gamma, dtype=float))
    lam = float(np.linalg.eigvalsh((g + g.T) / 2)[-1])
    return lam / bw if lam > 0 else None


def _loglog_at(pts, x):
    """y at x on the polyline ``pts`` [(x, y), ...] in log-log coordinates (None outside)."""
    pts = sorted(pts)
    for (x0, y0), (x1, y1) in zip(pts, pts[1:]):
        if x0 <= x <= x1:
            if x1 == x0:
                return y0
            f = (math.log(x) - math.log(x0)) / (math.log(x1) - math.log(x0))
            return math.exp(math.log(y0) + f * (math.log(y1) - math.log(y0)))
    if pts and math.isclose(x, pts[-1][0], rel_tol=1e-9):
        return pts[-1][1]
    return None


def _style(ax):
    ax.grid(True, which="major", color="#dde3e8", linewidth=0.6)
    ax.grid(True, which="minor", color="#eef1f4", linewidth=0.4)
    ax.set_axisbelow(True)
    for side in ("top", "right"):
        ax.spines[side].set_visible(False)
    ax.tick_params(labelsize=8)


def _eps_line(ax, eps):
    if eps is not None:
        ax.axhline(eps, color=EPS, linestyle="--", linewidth=1.1, label=f"\u03b5 = {_fmt(eps)} rad")


def _bound_lines(ax, cert):
    """The certified ultimate bounds at the validation's mu (one dotted line per theorem)."""
    values = []
    rows = (cert.get("validation") or {}).get("against_certificates") or []
    for k, row in enumerate(rows):
        if _positive(row.get("certified")):
            ax.axhline(row["certified"], color=theorem_color(row["theorem"], k), linestyle=":",
                       linewidth=1.3, label=f"certified by {_title(cert, row['theorem'])}: "
                                            f"{_fmt(row['certified'])} rad")
            values.append(row["certified"])
    return values


def _legend_below(ax, ncol=3):
    """Below the axes when the chart owns its figure (constrained layout makes room), else
    inside the axes where it covers least."""
    fig = ax.figure
    if getattr(fig, "_dob_own", False):
        handles, labels = ax.get_legend_handles_labels()
        fig.legend(handles, labels, fontsize=7.5, frameon=False, loc="outside lower center",
                   ncol=ncol, handlelength=2.2, columnspacing=1.4)
    else:
        ax.legend(fontsize=7, loc="best", framealpha=0.85)


def eps_mu_chart(cert: dict, simulated=None, ax=None):
    """The certified ultimate bound of ||q_r - q|| against mu, one curve per theorem
    (``cert["theorems"][*]["eps_curve"]``), on log-log axes, with eps, the design mu*, the
    realisable limit mu = lambda_max(Gamma) / max_bandwidth (left of it: not realisable) and, when
    given, the worst simulated steady-state error over the box at a grid of mu.

    ``simulated`` is a list of dicts with ``mu``, ``max_steady_state_error``, ``runs`` and
    ``failed_runs`` (as :func:`dob_design.figures.eps_mu_simulation` returns). A top axis shows
    the observer bandwidth lambda_max(Gamma) / mu in rad/s. None when there is nothing to draw.
    """
    theorems = cert.get("theorems") or {}
    design = (cert.get("design") or {}).get("theorem")
    curves = []
    for k, (name, t) in enumerate(theorems.items()):
        pts = [(p["mu"], p["eps"]) for p in (t.get("eps_curve") or [])
               if _positive(p.get("mu")) and _positive(p.get("eps"))]
        if pts:
            curves.append((k, name, t, pts))
    sims = [s for s in (simulated or []) if _positive(s.get("mu"))]
    if not curves and not sims:
        return None
    fig, ax = _axes(ax, figsize=(7.0, 3.9))
    xs, ys = [], []
    for k, name, t, pts in curves:
        label = f"certified by {t.get('title') or name}" + (" (the design)" if name == design
                                                            else "")
        ax.plot([p[0] for p in pts], [p[1] for p in pts], color=theorem_color(name, k),
                linewidth=2.2 if name == design else 1.6, label=label, zorder=3)
        xs += [p[0] for p in pts]
        ys += [p[1] for p in pts]
    # each theorem's own mu*, on its curve (log-log interpolation between the curve's points)
    marked = False
    for k, name, t, pts in curves:
        mu_t = t.get("mu_star")
        if not _positive(mu_t):
            continue
        y = t.get("eps_at_mu_star")
        if not _positive(y):
            y = _loglog_at(pts, mu_t)
        if _positive(y):
            ax.plot([mu_t], [y], "o", color=theorem_color(name, k), markersize=6.5,
                    markeredgecolor="white", markeredgewidth=1.2, zorder=6)
            marked = True
    if marked:
        ax.plot([], [], "o", color=MUTED, markersize=6.5, markeredgecolor="white",
                label="\u03bc* of each theorem")
    ok = [s for s in sims if _positive(s.get("max_steady_state_error"))]
    if ok:
        runs = max(s.get("runs") or 0 for s in ok)
        ax.plot([s["mu"] for s in ok], [s["max_steady_state_error"] for s in ok], "o-",
                color=SIMULATED, markerfacecolor="white", markersize=5, linewidth=0.9,
                label=f"simulated: worst steady-state error over {runs} plants", zorder=4)
        xs += [s["mu"] for s in ok]
        ys += [s["max_steady_state_error"] for s in ok]
    bad = [s for s in sims if s.get("failed_runs")]
    if bad:
        top = max(ys) if ys else 1.0
        ax.plot([s["mu"] for s in bad], [top] * len(bad), "x", color=EPS, markersize=7,
                label="simulation failed for some plant", zorder=5)
    eps = cert.get("eps")
    _eps_line(ax, eps)
    if _positive(eps):
        ys.append(eps)
    # the design mu* (or, if not certified, the mu* the design theorem found)
    mu_d = (cert.get("design") or {}).get("mu_star")
    found = theorems.get(design, {}).get("mu_star") if design else None
    if _positive(mu_d) or _positive(found):
        mu_mark = mu_d if _positive(mu_d) else found
        color = theorem_color(design, list(theorems).index(design) if design in theorems else 0)
        text = "design" if _positive(mu_d) else f"{cert.get('status', 'not certified')}:"
        ax.axvline(mu_mark, color=color, linestyle="--", linewidth=1.1,
                   label=f"{text} \u03bc* = {_fmt(mu_mark)} s ({_title(cert, design)})")
        xs.append(mu_mark)
    lim = ((cert.get("validation") or {}).get("simulated_limit") or {}).get("mu_simulated")
    if _positive(lim):
        # evidence beside the certified mu*: the loop meets eps in simulation up to here
        ax.axvline(lim, color=SIMULATED, linestyle="-.", linewidth=1.1,
                   label=f"simulated limit of the loop: \u03bc = {_fmt(lim)} s (bisection on "
                         "simulation, not certified)")
        xs.append(lim)
    q = cert.get("mu_query")
    if q and _positive(q.get("mu")):
        for k, (name, value) in enumerate((q.get("eps_guaranteed") or {}).items()):
            if _positive(value):
                ax.plot([q["mu"]], [value], "D", color=theorem_color(name, k), markersize=4.5,
                        markeredgecolor="white", zorder=6)
                ys.append(value)
        ax.plot([], [], "D", color=MUTED, markersize=4.5,
                label=f"queried \u03bc = {_fmt(q['mu'])} s")
        xs.append(q["mu"])
    if not xs or not ys:
        return None
    x_lo, x_hi = min(xs) / 2.5, max(xs) * 2.5
    y_lo, y_hi = min(ys) / 4.0, max(ys) * 4.0
    mu_r = realisable_mu(cert)
    bw = (cert.get("reproducibility") or {}).get("max_bandwidth")
    if mu_r is not None:
        if mu_r > x_lo:
            ax.axvspan(x_lo, min(mu_r, x_hi), color=UNREALISABLE, alpha=0.45, linewidth=0,
                       zorder=0, label=f"not realisable: bandwidth above {_fmt(bw)} rad/s")
        if mu_r < x_hi:
            ax.axvline(mu_r, color=MUTED, linewidth=1.0, zorder=1)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(x_lo, x_hi)
    ax.set_ylim(y_lo, y_hi)
    ax.set_xlabel("\u03bc [s]", fontsize=9)
    ax.set_ylabel("lim sup ||q_r \u2212 q|| [rad]", fontsize=9)
    lam = None
    gamma = cert.get("gamma")
    if gamma is not None:
        import numpy as np

        g = np.atleast_2d(np.asarray(gamma, dtype=float))
        lam = float(np.linalg.eigvalsh((g + g.T) / 2)[-1])
    if lam is not None and lam > 0:
        def swap(x):  # mu <-> lambda_max(Gamma) / mu (an involution up to lam)
            x = np.asarray(x, dtype=float)
            return lam / np.where(x > 0, x, np.nan)

        top = ax.secondary_xaxis("top", functions=(swap, swap))
        top.set_xlabel("observer bandwidth \u03bb_max(\u0393) / \u03bc [rad/s]", fontsize=8)
        top.tick_params(labelsize=7.5)
    _style(ax)
    _legend_below(ax, ncol=2)
    return fig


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
    _bound_lines(ax, cert)
    ax.set_yscale("log")
    ax.set_xlim(pairs[0][0], pairs[-1][0])
    ax.set_xlabel("t [s]", fontsize=9)
    ax.set_ylabel("||q_r(t) \u2212 q(t)|| [rad]", fontsize=9)
    _style(ax)
    _legend_below(ax, ncol=3)
    return fig


#: Markers of the named validation plants (label prefix -> marker, colour, legend text).
NAMED_PLANTS = (("actual", "*", "#1f2a33", "actual plant"),
                ("nominal", "D", "#2b5d8a", "nominal plant"),
                ("worst case", "s", "#c4661f", "worst cases of the bounds"))


def runs_chart(cert: dict, ax=None):
    """Steady-state error of every validation run (in certificate order) with eps and the
    certified bounds at the validation's mu; log y. Named plants (actual, nominal, the worst cases
    of the bounds) get their own markers in the legend, not text labels (which pile up).

    Uses ``cert["validation"]["runs_detail"]``; None if it has fewer than two runs.
    """
    runs = (cert.get("validation") or {}).get("runs_detail") or []
    points = [(i, r.get("steady_state_error"), str(r.get("label", i)))
              for i, r in enumerate(runs)]
    points = [p for p in points if _positive(p[1])]
    if len(points) < 2:
        return None
    fig, ax = _axes(ax, figsize=(7.0, 2.9))
    groups = [("vertex", "o", MUTED, "box vertices", 12),
              ("random", "^", "#9bb7cf", "random plants", 14)]
    groups += [(prefix, m, c, text, 34 if m == "*" else 20) for prefix, m, c, text in NAMED_PLANTS]
    done = set()
    for prefix, marker, color, text, size in groups:
        pts = [p for p in points if p[2].startswith(prefix) and p[0] not in done]
        if pts:
            ax.scatter([p[0] for p in pts], [p[1] for p in pts], s=size, marker=marker,
                       color=color, label=text, zorder=4 if prefix in ("vertex", "random") else 5)
            done.update(p[0] for p in pts)
    rest = [p for p in points if p[0] not in done]
    if rest:
        ax.scatter([p[0] for p in rest], [p[1] for p in rest], s=18, marker="P", color="#7b4f9d",
                   label="other plants", zorder=5)
    eps = cert.get("eps")
    _eps_line(ax, eps)
    values = [p[1] for p in points] + _bound_lines(ax, cert) + ([eps] if _positive(eps) else [])
    ax.set_yscale("log")
    ax.set_ylim(min(values) / 3.0, max(values) * 3.0)
    ax.set_xlim(-1.5, len(runs) + 0.5)
    ax.set_xlabel("validation run (index in the certificate)", fontsize=9)
    ax.set_ylabel("steady-state error [rad]", fontsize=9)
    _style(ax)
    _legend_below(ax, ncol=4)
    return fig
