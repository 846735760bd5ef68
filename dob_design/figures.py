"""Figures from fresh simulations: the paper's Section 4 (Figs. 4-8), the Gamma-mu chart and
the simulated points of the report's central eps-mu chart.

pyplot is imported lazily with the Agg backend; nothing here calls ``plt.show()``. The eps-mu
chart itself is drawn by :func:`dob_design.report.charts.eps_mu_chart` (the one place it is
drawn); :func:`eps_mu_simulation` supplies its simulated points.
"""

from __future__ import annotations

import math

import numpy as np

from .problem import Problem, paper_problem

__all__ = ["simulation_figure", "paper_figures", "PAPER_FIGURE_RUNS", "eps_mu_grid",
           "eps_mu_simulation", "eps_mu_figure", "gamma_mu_figure", "bandwidth_sweep",
           "falsification_histogram"]

#: Simulated points of the eps-mu chart, box vertices simulated at each (seeded subset beyond).
EPS_MU_POINTS = 7
EPS_MU_VERTICES = 16

#: The runs behind Figs. 4-8: key -> (controller, plant, disturbance).
PAPER_FIGURE_RUNS = {
    "ctc_nominal": ("ctc", "nominal", "none"),
    "ctc_actual": ("ctc", "actual", "sinusoid"),
    "dob_actual": ("dob", "actual", "sinusoid"),
    "ndob_actual": ("ndob", "actual", "sinusoid"),
    "dob_nominal_constant": ("dob", "nominal", "constant"),
    "ndob_nominal_constant": ("ndob", "nominal", "constant"),
    "dob_nominal_sinusoid": ("dob", "nominal", "sinusoid"),
    "ndob_nominal_sinusoid": ("ndob", "nominal", "sinusoid"),
}


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def simulation_figure(result, title=None):
    """Joint angles against the reference, and the tracking error, of one simulation."""
    plt = _pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
    result.plot(ax=ax1, what="q")
    ax1.set_xlabel("")
    # the legend above the axes, in one row: inside it covers the curves
    handles, labels = ax1.get_legend_handles_labels()
    if ax1.get_legend() is not None:
        ax1.get_legend().remove()
    ax1.legend(handles, labels, loc="lower center", bbox_to_anchor=(0.5, 1.0),
               ncol=max(1, len(labels)), fontsize="small", frameon=False)
    result.plot(ax=ax2, what="error")
    ax2.set_yscale("log")
    if title:
        fig.suptitle(title)
    return fig


def paper_figures(problem: Problem | None = None, mu: float = 1e-3, c: float = 500.0,
                  t_final: float = 40.0):
    """Simulate the runs of Figs. 4-8 and draw them.

    Returns
    -------
    figures : dict
        ``fig4`` ... ``fig8`` -> matplotlib Figure.
    results : dict
        :data:`PAPER_FIGURE_RUNS` key -> SimulationResult.
    """
    from . import simulate_paper

    problem = paper_problem() if problem is None else problem
    plt = _pyplot()
    results = {key: simulate_paper(ctrl, plant=plant, disturbance=dist, mu=mu, c=c,
                                   t_final=t_final, problem=problem)
               for key, (ctrl, plant, dist) in PAPER_FIGURE_RUNS.items()}
    figs = {
        "fig4": simulation_figure(results["ctc_nominal"],
                                  "Fig. 4: nominal closed loop (computed torque, no disturbance)"),
        "fig5": simulation_figure(results["ctc_actual"],
                                  "Fig. 5: computed torque, actual plant, sinusoidal disturbance"),
        "fig6": simulation_figure(results["dob_actual"],
                                  f"Fig. 6: proposed DOB (mu = {mu:g} s), actual plant"),
    }
    fig7, axes = plt.subplots(2, 1, figsize=(7, 5), sharex=True, constrained_layout=True)
    for ax, dist in zip(axes, ("constant", "sinusoid")):
        for ctrl, label in (("ndob", f"NDOB (c = {c:g})"), ("dob", "proposed DOB")):
            r = results[f"{ctrl}_nominal_{dist}"]
            import numpy as np

            ax.plot(r.t, np.linalg.norm(r.d_hat - r.d, axis=0), label=label)
        ax.set_yscale("log")
        ax.set_ylabel(r"$\|\hat d - d\|$ [N m]")
        ax.set_title(f"{dist} disturbance, no uncertainty", fontsize="medium")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize="small")
    axes[-1].set_xlabel("t [s]")
    fig7.suptitle("Fig. 7: disturbance estimation error")
    figs["fig7"] = fig7
    fig8, ax = plt.subplots(figsize=(7, 3.2), constrained_layout=True)
    results["ndob_actual"].plot(ax=ax, label=f"NDOB (c = {c:g})")
    results["dob_actual"].plot(ax=ax, label="proposed DOB")
    ax.set_yscale("log")
    ax.set_title("Fig. 8: tracking error with uncertainty and disturbance")
    figs["fig8"] = fig8
    return figs, results


def bandwidth_sweep(problem: Problem, bandwidths, t_final: float = 40.0, plant="actual"):
    """Simulated steady-state error and peak torque of the simplified DOB against Gamma/mu.

    For a scalar Gamma the simplified loop depends on Gamma/mu only (eqs. (21)-(22) contain
    Gamma and mu only as Gamma/mu), so one simulation per bandwidth covers the (Gamma, mu) plane.
    """
    import numpy as np

    from . import simulate_paper

    gamma0 = float(problem.gamma[0, 0])
    errs, torques = [], []
    for bw in bandwidths:
        r = simulate_paper("dob", plant=plant, mu=gamma0 / bw, t_final=t_final, problem=problem)
        s = r.summary()
        errs.append(s["steady_state_error"])
        torques.append(s["max_torque"])
    return np.array(errs), np.array(torques)


def gamma_mu_figure(problem: Problem, cert: dict, gammas=None, bandwidths=None):
    """The certified region of the (Gamma, mu) plane against the simulated steady-state error.

    kappa1, kappa2 and K(rho) do not depend on a scalar Gamma and kappa3 is proportional to it,
    so every theorem's mu*(Gamma) = mu*(Gamma_0) Gamma / Gamma_0: its certified region lies below
    that line. Bandwidths Gamma/mu above the realisable ``max_bandwidth`` are shaded.
    """
    from matplotlib import patheffects

    from .report.charts import THEOREM_COLORS, theorem_color
    from .report.format import fmt

    plt = _pyplot()
    gamma0 = float(problem.gamma[0, 0])
    gammas = np.logspace(1, 3.5, 60) if gammas is None else np.asarray(gammas)
    bandwidths = np.logspace(0, 9.5, 24) if bandwidths is None else np.asarray(bandwidths)
    errs, _ = bandwidth_sweep(problem, bandwidths)
    lim = ((cert.get("validation") or {}).get("simulated_limit") or {}).get("mu_simulated")
    # mu up to 1 s, or up to the simulated limit of the loop at Gamma_0 when it lies above
    top = 0.0 if not (lim and lim > 0) else max(0.0, math.ceil(math.log10(lim)) + 0.5)
    mus = np.logspace(-9, top, 120 + int(12 * top))
    G, MU = np.meshgrid(gammas, mus)
    err = np.exp(np.interp(np.log(G / MU), np.log(bandwidths), np.log(errs)))
    fig, ax = plt.subplots(figsize=(7, 4.4), constrained_layout=True)
    # grey scale: the theorems' coloured lines stay legible on it
    mesh = ax.pcolormesh(G, MU, np.log10(err), shading="auto", cmap="Greys")
    fig.colorbar(mesh, ax=ax, label=r"simulated steady-state error, $\log_{10}$ [rad]")
    outline = [patheffects.withStroke(linewidth=3.2, foreground="white")]
    if err.min() < problem.eps < err.max():
        cs = ax.contour(G, MU, err, levels=[problem.eps], colors="#a23b2c", linestyles="--",
                        linewidths=1.6)
        cs.set_path_effects(outline)
        ax.plot([], [], "--", color="#a23b2c", lw=1.6, path_effects=outline,
                label=f"simulated error = $\\varepsilon$ = {problem.eps:g} rad")
    else:  # no contour to draw: say so instead of listing a line that is not there
        where = "below" if err.max() <= problem.eps else "above"
        ax.text(0.02, 0.97, f"simulated error {where} $\\varepsilon$ = {problem.eps:g} rad "
                "everywhere on this chart", transform=ax.transAxes, va="top", fontsize=8,
                bbox=dict(boxstyle="round,pad=0.3", facecolor="white", edgecolor="#8a96a3",
                          alpha=0.92))
    design = (cert.get("design") or {}).get("theorem")
    drawn = False
    for k, (name, t) in enumerate((cert.get("theorems") or {}).items()):
        mu_t = t.get("mu_star")
        if mu_t is None:
            continue
        line = mu_t * gammas / gamma0
        if not (line.max() >= mus[0] and line.min() <= mus[-1]):
            continue  # outside the chart: not listed either
        ax.plot(gammas, line, "-", color=theorem_color(name, k), lw=2.4 if name == design else 1.8,
                path_effects=[patheffects.withStroke(linewidth=4, foreground="white")],
                label=rf"certified $\mu^*(\Gamma)$, {t.get('title') or name}"
                      + (" (design)" if name == design else ""))
        drawn = True
    if not drawn and cert.get("mu_star") is not None:
        ax.plot(gammas, cert["mu_star"] * gammas / gamma0, "-", color=THEOREM_COLORS["sharp"],
                lw=2, label=r"certified $\mu^*(\Gamma)$")
    # the simulated limit of the loop (bisection on simulation at Gamma_0): the loop depends
    # on Gamma/mu only, so it scales like the certified lines; evidence, never certified
    if lim is not None and lim > 0:
        from .report.charts import SIMULATED

        ax.plot(gammas, lim * gammas / gamma0, "-.", color=SIMULATED, lw=1.6,
                path_effects=[patheffects.withStroke(linewidth=3.5, foreground="white")],
                label=rf"simulated limit of the loop, $\mu$ = {fmt(lim)} s at $\Gamma$ = "
                      f"{fmt(gamma0)} (bisection on simulation, not certified)")
        ax.plot([gamma0], [lim], "o", color=SIMULATED, ms=5.5, markerfacecolor="white")
        mu_d = cert.get("mu_star")
        if mu_d:
            ax.annotate("", xy=(gamma0, lim), xytext=(gamma0, mu_d),
                        arrowprops=dict(arrowstyle="<->", color=SIMULATED, lw=0.9))
            ax.text(gamma0 * 1.12, math.sqrt(lim * mu_d), f"{lim / mu_d:.3g}\u00d7",
                    fontsize=8, va="center", color=SIMULATED, path_effects=outline)
    bw = (cert.get("reproducibility") or {}).get("max_bandwidth")
    if bw:
        ax.fill_between(gammas, mus[0], np.clip(gammas / bw, mus[0], mus[-1]),
                        facecolor="#e3d9c6", alpha=0.75, linewidth=0, hatch="////",
                        edgecolor="#a08f6e",
                        label=rf"not realisable: $\Gamma/\mu$ > {fmt(bw)} rad/s")
    ax.plot([gamma0], [1e-3], "*", color="#a23b2c", ms=12, markeredgecolor="white",
            label=r"paper: $\Gamma$ = 170, $\mu$ = 0.001 s")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(gammas[0], gammas[-1])
    ax.set_ylim(mus[0], mus[-1])
    ax.set_xlabel(r"$\Gamma$ [$-$] (scalar gain, $\Gamma I$)")
    ax.set_ylabel(r"$\mu$ [s]")
    ax.set_title(r"Certified regions (below the lines) and simulated error; the loop depends "
                 r"on $\Gamma/\mu$ only", fontsize="medium")
    ax.legend(loc="lower right", fontsize="small", framealpha=0.92)
    return fig


def eps_mu_grid(cert: dict, points: int = EPS_MU_POINTS) -> np.ndarray:
    """The mu at which the eps-mu chart is simulated: ``points`` log-spaced values over the
    range of the certified curves, from the realisable limit lambda_max(Gamma) / max_bandwidth
    on (below it no design is realisable, and the simulated error meets the integrator's
    tolerance floor), or over the top three decades when nothing in the range is realisable.
    Empty when the certificate has no curve."""
    from .report.charts import realisable_mu

    mus = [p["mu"] for t in (cert.get("theorems") or {}).values()
           for p in (t.get("eps_curve") or []) if p.get("mu")]
    if not mus:
        return np.array([])
    lo, hi = min(mus), max(mus)
    mu_r = realisable_mu(cert)
    lo = max(lo, mu_r) if mu_r is not None and mu_r < hi else max(lo, hi * 1e-3)
    return np.geomspace(lo, hi, points) if hi > lo else np.array([hi])


def eps_mu_simulation(problem: Problem, cert: dict, mus=None, points: int = EPS_MU_POINTS,
                      max_vertices: int = EPS_MU_VERTICES, progress=None) -> list[dict]:
    """The worst simulated steady-state error over the box at each mu of ``mus`` (default
    :func:`eps_mu_grid`): :func:`dob_design.validation.validate` with the box vertices (all up
    to ``max_vertices``, else the seeded subset of the validation, seed of the certificate), the
    actual and the nominal plant, no random plants; the controller form of the certificate.

    Returns a list of dicts: ``mu``, ``max_steady_state_error``, ``worst_run``, ``runs``,
    ``failed_runs``, ``time_s``.
    """
    from .validation import validate

    repro = cert.get("reproducibility") or {}
    mus = eps_mu_grid(cert, points) if mus is None else np.asarray(mus, dtype=float)
    alpha = cert.get("alpha") or {}
    out = []
    for k, mu in enumerate(mus):
        mu = float(mu)
        if cert.get("controller") == "full" and alpha.get("gamma_zeta") is not None:
            ctrl = problem.controller("dob-full", mu=mu,
                                      gamma_zeta=np.asarray(alpha["gamma_zeta"], dtype=float),
                                      gamma_chi=np.asarray(alpha["gamma_chi"], dtype=float))
        else:
            ctrl = problem.controller("dob", mu=mu)
        v = validate(problem, mu, seed=repro.get("seed", 0), random_plants=0,
                     max_vertices=max_vertices, controller=ctrl, envelope_points=2,
                     max_steps=repro.get("validation_max_steps", 200_000))
        out.append({"mu": mu, "max_steady_state_error": v["max_steady_state_error"],
                    "worst_run": v["worst_run"], "runs": v["runs"],
                    "failed_runs": v["failed_runs"], "time_s": v["time_s"]})
        if progress is not None:
            progress(k + 1, len(mus))
    return out


def eps_mu_figure(problem: Problem | None, cert: dict, simulated=None, ax=None, **options):
    """The report's central chart: every theorem's certified eps against mu with the worst
    simulated steady-state error over the box (:func:`eps_mu_simulation`, ``options`` go there;
    pass ``simulated`` to reuse points, or ``problem=None`` to draw without simulating).

    Returns the Figure of :func:`dob_design.report.charts.eps_mu_chart` (None when the
    certificate has no curve and nothing was simulated)."""
    from .report.charts import eps_mu_chart

    if simulated is None and problem is not None:
        simulated = eps_mu_simulation(problem, cert, **options)
    return eps_mu_chart(cert, simulated, ax=ax)


def falsification_histogram(campaign: dict, ax=None):
    """Histogram of the steady errors of a falsification campaign
    (:func:`dob_design.falsify.campaign`), the certified class and the exploratory runs, with
    every certified ultimate bound at the campaign's mu marked; returns the figure."""
    if ax is None:
        from matplotlib.figure import Figure   # not in pyplot's registry: nothing to close

        ax = Figure(figsize=(6.4, 3.4), layout="constrained").add_subplot()
    fig = ax.figure
    cert = [v for v in campaign["steady_errors"] if v is not None]
    expl = [v for v in campaign.get("exploratory_steady_errors", []) if v is not None]
    bounds = {k: v for k, v in campaign["bounds"].items() if v is not None}
    # log scale: certified bounds may lie orders of magnitude above the simulated errors
    vals = [v for v in cert + expl + list(bounds.values()) if v > 0] or [1.0]
    bins = np.geomspace(min(vals) / 1.5, max(vals) * 1.5, 60)
    if cert:
        ax.hist(cert, bins=bins, color="tab:blue", alpha=0.8,
                label=f"certified class ({len(cert)} runs)")
    if expl:
        ax.hist(expl, bins=bins, color="tab:orange", alpha=0.5,
                label=f"exploratory, outside the class ({len(expl)} runs)")
    for k, (name, b) in enumerate(sorted(bounds.items())):
        ax.axvline(b, color=f"C{k + 2}", ls="--", lw=1.5, label=f"certified: {name} {b:.4g}")
    ax.set_xlabel(r"steady error $\max_{t \geq T/2} \|q_r - q\|$ [rad]")
    ax.set_xscale("log")
    ax.set_ylabel("runs")
    ax.set_title(f"Falsification at $\\mu$ = {campaign['mu']:.4g}", fontsize="medium")
    ax.legend(fontsize="small")
    ax.grid(True, alpha=0.3)
    return fig
