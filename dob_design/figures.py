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
