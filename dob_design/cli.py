"""The ``dob-design`` command line: parse, call the library, render with rich.

Every :class:`~dob_design.errors.DobDesignError` and every usage error becomes one line on stderr
and exit code 2; nothing is written when an input is rejected.
"""

from __future__ import annotations

import json
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console
from rich.table import Table

from .errors import DobDesignError, InputError

#: Typer's usage-error base class (Typer vendors click; this finds it without a private import).
_USAGE_ERROR = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  help="Design and certify disturbance-observer-based tracking controllers "
                       "for uncertain robot manipulators (Ha & Back).")
console = Console()


@app.callback()
def _root() -> None:
    """Design and certify DOB tracking controllers (Ha & Back)."""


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


def _check_writable(option: str, path: Optional[Path]) -> None:
    if path is not None and path.parent.exists() and not path.parent.is_dir():
        raise InputError(option, f"{path.parent} is not a directory")
    if path is not None and not path.parent.exists():
        raise InputError(option, f"directory {path.parent} does not exist")


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (a temporary file renamed into place)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


@app.command()
def simulate(
    controller: ControllerName = typer.Option("dob", help="dob is the simplified form (21)-(22)"),
    plant: str = typer.Option("actual", help="'nominal', 'actual' or comma-separated theta"),
    disturbance: DisturbanceName = typer.Option("sinusoid"),
    mu: float = typer.Option(1e-3, help="filter constant mu (DOB, Ohnishi)"),
    gamma: float = typer.Option(170.0, help="observer gain Gamma (scalar: Gamma I)"),
    c: float = typer.Option(500.0, help="gain of Chen's NDOB"),
    t_final: float = typer.Option(40.0, help="final time [s]"),
    rtol: float = typer.Option(1e-8, help="integrator relative tolerance"),
    atol: float = typer.Option(1e-10, help="integrator absolute tolerance"),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the summary as JSON"),
    plot: Optional[Path] = typer.Option(None, help="write a figure (PNG, SVG or PDF)"),
):
    """Simulate one closed loop on the paper's 2-DOF example."""
    from . import simulate_paper

    _check_writable("--json", json_path)
    _check_writable("--plot", plot)
    result = simulate_paper(controller.value, plant=_parse_plant(plant),
                            disturbance=disturbance.value, mu=mu, gamma=gamma, c=c,
                            t_final=t_final, rtol=rtol, atol=atol)
    summary = result.to_json()
    summary["plant"] = plant
    table = Table(title=f"{controller.value} on the {plant} plant, {disturbance.value} disturbance")
    table.add_column("quantity")
    table.add_column("value", justify="right")
    for key in ("max_error", "steady_state_error", "max_estimation_error", "max_torque"):
        table.add_row(key, f"{summary[key]:.4g}")
    st = summary["integrator"]
    table.add_row("integrator", f"{st['solver']}, {st.get('nsteps', '?')} steps, "
                                f"{1e3 * st['wall_time_s']:.1f} ms")
    console.print(table)
    if json_path is not None:
        write_json(json_path, summary)
    if plot is not None:
        from .figures import simulation_figure

        fig = simulation_figure(result)
        fig.savefig(plot, dpi=120)


class FormName(str, Enum):
    simplified = "simplified"
    full = "full"


def _fmt(x) -> str:
    if x is None:
        return "not certified"
    if isinstance(x, float) and (abs(x) >= 1e4 or (x != 0 and abs(x) < 1e-3)):
        return f"{x:.4e}"
    return f"{x:.6g}" if isinstance(x, float) else str(x)


def _constants_table(data: dict) -> Table:
    table = Table(title="Constants of Theorem 2 (simplified DOB)")
    for col in ("constant", "sampled", "certified", "gap", "method"):
        table.add_column(col, justify="left" if col in ("constant", "method") else "right",
                         overflow="fold", max_width=60 if col == "method" else None)
    for name in ("kappa1", "kappa2", "kappa3"):
        b = data[name]
        gap = "-" if b["gap"] is None else f"{100 * b['gap']:.2f} %"
        method = b["method"] if b["certified"] is not None else f"NOT CERTIFIED: {b['reason']}"
        table.add_row(name, _fmt(b["sampled"]), _fmt(b["certified"]), gap, method)
    d_eta = data["level_set"]["delta_eta"]
    table.add_row("delta_eta", _fmt(d_eta["sampled"]), _fmt(d_eta["certified"]), "-",
                  d_eta["method"])
    return table


@app.command()
def tune(
    eps: float = typer.Option(0.1, help="tracking tolerance eps [rad] of limsup ||q_r - q||"),
    gamma: float = typer.Option(170.0, help="observer gain Gamma (scalar: Gamma I)"),
    controller: FormName = typer.Option("simplified", help="DOB form to certify"),
    samples: int = typer.Option(100000, help="random samples per constant"),
    seed: int = typer.Option(0, help="seed of every random choice"),
    time_budget: float = typer.Option(30.0, help="seconds for the kappa2 branch and bound"),
    mu: Optional[float] = typer.Option(None, help="report the eps guaranteed for this mu"),
    validate_runs: bool = typer.Option(True, "--validate/--no-validate",
                                       help="simulate the design over the box"),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the certificate"),
    report: Optional[Path] = typer.Option(None, help="write an HTML and PDF report here"),
):
    """Certify mu* for the paper's example by Theorem 2 (simplified DOB)."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .certificate import certify
    from .problem import paper_problem

    _check_writable("--json", json_path)
    if report is not None and report.exists() and not report.is_dir():
        raise InputError("--report", f"{report} exists and is not a directory")
    if controller is FormName.full:
        raise InputError("--controller", "certification of the full form (Theorem 1) is not "
                         "implemented yet; use --controller simplified")
    problem = paper_problem(eps=eps, gamma=gamma)
    command = "dob-design " + " ".join(sys.argv[1:]) if sys.argv else "dob-design tune"
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True) as bar:
        task = bar.add_task("starting", total=None)
        cert = certify(problem, seed=seed, samples=samples, time_budget=time_budget, mu=mu,
                       validate_design=validate_runs,
                       progress=lambda name: bar.update(task, description=name),
                       command=command)
    data = cert.to_json()
    console.print(_constants_table(data))
    summary = Table(title="Design", show_header=False)
    summary.add_column("quantity")
    summary.add_column("value", justify="right")
    lev = data["level_set"]
    for label, value in (("delta_e", lev["delta_e"]), ("l", lev["l"]),
                         ("lambda", data["lambda"]), ("eps", data["eps"]),
                         ("eps_bar", data["eps_bar"]), ("mu*", data["mu_star"]),
                         ("Gamma/mu* [1/s]", data["bandwidth_star"])):
        summary.add_row(label, _fmt(value))
    if data["mu_query"] is not None:
        q = data["mu_query"]
        summary.add_row(f"eps guaranteed at mu = {q['mu']:g}",
                        _fmt(q["eps_guaranteed"]) if q["eps_guaranteed"] is not None
                        else f"none ({q['reason']})")
    val = data["validation"]
    if val is not None:
        summary.add_row("validation", f"{val['runs']} runs at mu = {val['mu']:.4g}, worst "
                        f"steady-state error {_fmt(val['max_steady_state_error'])} "
                        f"({'within' if val['within_eps'] else 'NOT within'} eps)")
    summary.add_row("wall time", f"{data['timings']['total']:.1f} s")
    console.print(summary)
    audit = data["paper_audit"]
    if audit is not None:
        at = Table(title="Paper audit (Ha & Back, Section 4)")
        for col in ("published", "value", "verdict"):
            at.add_column(col)
        for item in audit["items"]:
            mark = {True: "valid", False: "NOT valid", None: "undetermined"}[item["valid"]]
            at.add_row(item["name"], f"{item['published']:g}", f"{mark}: {item['note']}")
        at.add_row("eps from the paper's numbers", f"{audit['eps_from_paper_numbers']:.4g}", "")
        at.add_row("mu* from the paper's numbers", f"{audit['mu_star_from_paper_numbers']:.4g}",
                   "")
        console.print(at)
    style = "bold green" if data["certified"] else "bold red"
    console.print(data["verdict"], style=style)
    if json_path is not None:
        write_json(json_path, data)
    if report is not None:
        from .report import render_report

        render_report(data, report, figures=_report_figures(problem, data))


@app.command()
def report(
    certificate: Path = typer.Argument(..., help="a certificate written by tune --json"),
    out: Path = typer.Option(Path("reports"), help="directory for the HTML and PDF report"),
):
    """Write the tuning report (HTML and PDF) of a saved certificate."""
    from .certificate import SCHEMA
    from .problem import paper_problem
    from .report import render_report

    if not certificate.is_file():
        raise InputError("CERTIFICATE", f"{certificate} is not a file")
    try:
        data = json.loads(certificate.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError("CERTIFICATE", f"{certificate} is not valid JSON ({exc})") from None
    if not isinstance(data, dict) or data.get("schema") != SCHEMA:
        raise InputError("CERTIFICATE", f"{certificate} is not a {SCHEMA!r} file")
    if out.exists() and not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a directory")
    problem = paper_problem(eps=data["eps"], gamma=data["gamma"])
    paths = render_report(data, out, figures=_report_figures(problem, data))
    console.print(f"wrote {paths['html']} and {paths['pdf']}")


def _report_figures(problem, data) -> dict:
    """Figures for the report: the paper's Figs. 4-8 and the Gamma-mu chart."""
    from .figures import gamma_mu_figure, paper_figures

    figs, _ = paper_figures(problem)
    if data["mu_star"] is not None:
        figs["gamma_mu"] = gamma_mu_figure(problem, data)
    return figs


def main(argv=None) -> int:
    """Entry point of the console script; returns the exit code."""
    try:
        result = app(args=argv, prog_name="dob-design", standalone_mode=False)
    except typer.Exit as exc:
        return exc.exit_code
    except typer.Abort:
        print("dob-design: aborted", file=sys.stderr)
        return 1
    except DobDesignError as exc:
        print(f"dob-design: error: {exc}", file=sys.stderr)
        return 2
    except _USAGE_ERROR as exc:
        print(f"dob-design: error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        return 2
    return result if isinstance(result, int) else 0


if __name__ == "__main__":
    sys.exit(main())
