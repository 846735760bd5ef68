"""Figures of the paper's Section 4 (Figs. 4-8) from fresh simulations.

pyplot is imported lazily with the Agg backend; nothing here calls ``plt.show()``.
"""

from __future__ import annotations

from .problem import Problem, paper_problem

__all__ = ["simulation_figure", "paper_figures", "PAPER_FIGURE_RUNS"]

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
    result.plot(ax=ax2, what="error")
    ax2.set_yscale("log")
    if title:
        ax1.set_title(title)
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
                                  f"Fig. 6: proposed DOB (mu = {mu:g}), actual plant"),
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

    kappa1 and kappa2 do not depend on a scalar Gamma and kappa3 is proportional to it, so
    mu*(Gamma) = mu*(Gamma_0) Gamma / Gamma_0: the certified region lies below that line.
    """
    import numpy as np

    plt = _pyplot()
    gamma0 = float(problem.gamma[0, 0])
    gammas = np.logspace(1, 3.5, 60) if gammas is None else np.asarray(gammas)
    bandwidths = np.logspace(0, 9.5, 24) if bandwidths is None else np.asarray(bandwidths)
    errs, _ = bandwidth_sweep(problem, bandwidths)
    mus = np.logspace(-9, 0, 120)
    G, MU = np.meshgrid(gammas, mus)
    err = np.exp(np.interp(np.log(G / MU), np.log(bandwidths), np.log(errs)))
    fig, ax = plt.subplots(figsize=(7, 4.2), constrained_layout=True)
    mesh = ax.pcolormesh(G, MU, np.log10(err), shading="auto", cmap="viridis")
    fig.colorbar(mesh, ax=ax, label=r"simulated steady-state error, $\log_{10}$ rad")
    ax.contour(G, MU, err, levels=[problem.eps], colors="white", linestyles="--")
    mu_star = cert["mu_star"]
    ax.plot(gammas, mu_star * gammas / gamma0, "r-", lw=2,
            label=r"certified $\mu^*(\Gamma)$ (Theorem 2)")
    ax.plot([], [], "w--", label=f"simulated error = eps = {problem.eps:g}")
    ax.plot([gamma0], [1e-3], "k*", ms=10, label=r"paper: $\Gamma$ = 170, $\mu$ = 0.001")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel(r"$\Gamma$ (scalar gain, $\Gamma I$)")
    ax.set_ylabel(r"$\mu$")
    ax.set_title(r"Certified region (below the red line) and simulated error; the loop depends "
                 r"on $\Gamma/\mu$ only", fontsize="medium")
    ax.legend(loc="lower right", fontsize="small")
    return fig
