"""``dob-design simulate``: one closed loop on the paper's example or a problem file."""

from __future__ import annotations

from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.table import Table

from ..errors import InputError
from .common import check_writable, console, load_problem_option, write_json


class ControllerName(str, Enum):
    ctc = "ctc"
    dob = "dob"
    dob_full = "dob-full"
    ndob = "ndob"
    ohnishi = "ohnishi"


class DisturbanceName(str, Enum):
    none = "none"
    constant = "constant"
    sinusoid = "sinusoid"



def _parse_plant(text: str):
    if text in ("nominal", "actual"):
        return text
    try:
        return [float(v) for v in text.replace(";", ",").split(",")]
    except ValueError:
        raise InputError("--plant", "use 'nominal', 'actual' or comma-separated parameter "
                         f"values, got {text!r}") from None



#: Figure formats ``simulate --plot`` writes (by the file's suffix).
PLOT_FORMATS = ("png", "svg", "pdf")


def _check_plot(path: Optional[Path]) -> None:
    check_writable("--plot", path)
    if path is not None and path.suffix.lower().lstrip(".") not in PLOT_FORMATS:
        raise InputError("--plot", f"{path} must end in " + ", ".join(
            f".{f}" for f in PLOT_FORMATS) + f" (the figure's format), not "
            f"{path.suffix or 'no suffix'!r}")



def simulate(
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="a problem file (dob-design init writes one) [default: the "
        "paper's example]"),
    controller: ControllerName = typer.Option("dob", help="dob is the simplified form (21)-(22)"),
    plant: str = typer.Option("actual", help="'nominal', 'actual' or comma-separated theta"),
    disturbance: Optional[DisturbanceName] = typer.Option(
        None, help="[default: the problem file's, else sinusoid]", show_default=False),
    mu: float = typer.Option(1e-3, help="filter constant mu (DOB, Ohnishi)"),
    gamma: Optional[float] = typer.Option(
        None, help="observer gain Gamma (scalar: Gamma I) [default: the problem's, 170 for the "
        "paper]", show_default=False),
    c: float = typer.Option(500.0, help="gain of Chen's NDOB"),
    t_final: float = typer.Option(40.0, help="final time [s]"),
    rtol: float = typer.Option(1e-8, help="integrator relative tolerance"),
    atol: float = typer.Option(1e-10, help="integrator absolute tolerance"),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary as JSON"),
    plot: Optional[Path] = typer.Option(None, help="write a figure (PNG, SVG or PDF)"),
):
    """Simulate one closed loop on the paper's 2-DOF example or a problem file."""
    from .. import simulate_paper
    from ..problem import paper_problem

    from ..model.manipulator import check_inertia_positive
    from ..simulation import check_duration

    check_writable("--json", json_path)
    _check_plot(plot)
    check_duration(t_final, field="--t-final")
    problem = paper_problem() if problem_path is None else load_problem_option("--problem",
                                                                          problem_path)
    theta = problem.model.parameters(_parse_plant(plant))
    try:
        check_inertia_positive(problem.model, plant=theta)
    except InputError as exc:
        raise InputError("--plant", f"{plant}: {exc.problem}") from None
    if disturbance is not None:
        dist_name = disturbance.value
    else:
        dist_name = problem.disturbance.name if problem_path is not None else "sinusoid"
    result = simulate_paper(controller.value, plant=theta, disturbance=dist_name,
                            mu=mu, gamma=gamma, c=c, t_final=t_final, rtol=rtol, atol=atol,
                            problem=problem)
    summary = result.to_json()
    summary["plant"] = plant
    summary["problem"] = problem.name
    table = Table(title=f"{controller.value} on the {plant} plant of {problem.name}, "
                        f"{dist_name} disturbance")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key in ("max_error", "steady_state_error", "max_estimation_error", "max_torque"):
        table.add_row(key, f"{summary[key]:.4g}")
    st = summary["integrator"]
    table.add_row("integrator", f"{st['solver']}, {st.get('nsteps', '?')} steps, "
                                f"{1e3 * st['wall_time_s']:.1f} ms")
    console.print(table)
    written = []
    if plot is not None:
        from ..figures import simulation_figure

        tmp = plot.with_name(plot.name + ".tmp")
        try:
            simulation_figure(result).savefig(tmp, dpi=120,
                                              format=plot.suffix.lower().lstrip("."))
            tmp.replace(plot)
        finally:
            tmp.unlink(missing_ok=True)
        written.append(plot)
    if json_path is not None:
        write_json(json_path, summary)
        written.append(json_path)
    for path in written:
        console.print(f"wrote {path}", markup=False, highlight=False, soft_wrap=True)

