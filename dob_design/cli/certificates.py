"""The commands that read a saved certificate: ``report`` (HTML and PDF), ``export`` (C99 and
Python controller step) and ``verify`` (independent re-check)."""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ..errors import EXIT_NOT_CERTIFIED, EXIT_OK, InputError
from .common import (SCHEDULER_HELP, WORKERS_HELP, check_writable, console, fmt_cell,
                     implementation_options, load_problem_option, write_json)


def read_certificate(option: str, path: Path) -> dict:
    """A certificate file, checked against the versioned JSON Schema (dob_design/schema/): one
    line naming ``option`` and the first offending key."""
    from ..schema import check_certificate

    if not path.is_file():
        raise InputError(option, f"{path} is not a file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(option, f"{path} is not valid JSON ({exc})") from None
    check_certificate(data, option, str(path))
    return data


def load_certificate(path: Path, problem) -> dict:
    """A certificate file for falsify (checked against its schema and the problem)."""
    data = read_certificate("--certificate", path)
    _same_problem(problem, data)
    if data["controller"] != "simplified":
        raise InputError("--certificate", "falsify checks certificates of the simplified DOB")
    return data



def report(
    certificate: Path = typer.Argument(..., help="a certificate written by tune --json"),
    out: Path = typer.Option(Path("reports"), help="directory for the HTML and PDF report"),
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="the problem file the certificate was made from (for the "
        "simulation figures) [default: the paper's example for its certificates]"),
):
    """Write the tuning report (HTML and PDF) of a saved certificate."""
    from ..problem import paper_problem

    data = read_certificate("CERTIFICATE", certificate)
    if out.exists() and not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a directory")
    if problem_path is not None:
        problem = load_problem_option("--problem", problem_path)
        _same_problem(problem, data)
        problem = problem.with_(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    elif data["problem"]["name"] == "paper-2dof":
        problem = paper_problem(eps=data["eps"], gamma=data["gamma"])
    else:
        problem = None
        console.print("no simulation figures: pass --problem FILE with the certificate's "
                      "problem file to draw them", style="yellow", markup=False)
    write_report(problem, data, out)


def export(
    certificate: Path = typer.Argument(..., help="a certificate written by tune --json"),
    out: Path = typer.Option(..., "--out", help="directory for the C99 and Python files"),
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="the problem file the certificate was made from [default: "
        "the paper's example for its certificates]"),
    mu: Optional[float] = typer.Option(
        None, help="filter constant [default: the recommended mu of the certificate's "
        "implementation section, else mu*]", show_default=False),
    rate: Optional[float] = typer.Option(
        None, help="control rate [Hz] [default: the problem's]", show_default=False),
    check: bool = typer.Option(False, "--check", help="compile with the system C compiler "
                               "(in a temporary directory) and compare with the Python step"),
):
    """Write the certified design's controller step (computed torque + simplified DOB,
    forward Euler at the control rate) as C99 source and header, an example main and a
    plain-Python module."""
    from ..implementation.export import check_export, export_controller
    from ..problem import paper_problem

    data = read_certificate("CERTIFICATE", certificate)
    if data["controller"] != "simplified":
        raise InputError("CERTIFICATE", "export writes the simplified DOB; this certificate "
                         "is of the full form")
    if out.exists() and not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a directory")
    if problem_path is not None:
        problem = load_problem_option("--problem", problem_path)
        _same_problem(problem, data)
    elif data["problem"]["name"] == "paper-2dof":
        problem = paper_problem()
    else:
        raise InputError("--problem", "give the problem file of this certificate (its model "
                         "is not stored in the certificate)")
    problem = problem.with_(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    problem = implementation_options(problem, rate, None, None, None)
    imp = data.get("implementation") or {}
    if mu is None:
        mu = imp.get("recommended_mu") or data["mu_star"]
        if mu is None:
            raise InputError("--mu", "the certificate certifies no mu*; give --mu")
    elif not (math.isfinite(mu) and mu > 0):
        raise InputError("--mu", f"must be a positive number, got {mu:g}")
    window = (imp.get("window") or {}).get("window")
    if data["mu_star"] is not None and mu > data["mu_star"]:
        console.print(f"warning: mu = {mu:g} is above the certified mu* = {data['mu_star']:g}",
                      style="yellow", markup=False)
    elif window is not None and not window[0] <= mu <= window[1]:
        console.print(f"warning: mu = {mu:g} lies outside the design window [{window[0]:.4g}, "
                      f"{window[1]:.4g}]", style="yellow", markup=False)
    impl = problem.implementation
    res = export_controller(problem, mu, impl.rate, out, limits=impl.torque_limits,
                            about=f"certificate {certificate.name}: {data['verdict']}")
    console.print(f"wrote {', '.join(res['files'])}", markup=False, highlight=False,
                  soft_wrap=True)
    console.print(f"build: cc -std=c99 -O2 -o example {out}/example_main.c "
                  f"{out}/dob_controller.c {out}/dob_step.c -lm", markup=False,
                  highlight=False, soft_wrap=True)
    if check:
        c = check_export(problem, out, mu, impl.rate, limits=impl.torque_limits)
        console.print(f"check ({c['compiler']}, -std=c99 -Wall -Werror): {c['points']} seeded "
                      f"points, max relative difference C {c['max_relative_difference_c']:.3g}, "
                      f"Python {c['max_relative_difference_python']:.3g}; closed loop "
                      f"{c['closed_loop_seconds']:g} s at {impl.rate:g} Hz, max state "
                      f"difference {c['closed_loop_max_difference']:.3g}: "
                      + ("passed" if c["passed"] else "FAILED"), markup=False,
                      highlight=False, soft_wrap=True)
        if not c["passed"]:
            raise typer.Exit(1)


def write_report(problem, data: dict, out: Path) -> None:
    """Figures (when there is a problem to simulate), then the HTML and the PDF, with the
    stage shown on stderr (a terminal only); the paths written are printed."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from ..report import render_report

    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True,
                  disable=not sys.stderr.isatty()) as bar:
        task = bar.add_task("report", total=None)

        def progress(stage: str) -> None:
            bar.update(task, description=f"report: {stage}")

        figures = None if problem is None else _report_figures(problem, data, progress)
        progress("HTML and PDF")
        paths = render_report(data, out, figures=figures)
    console.print(f"wrote {paths['html']} and {paths['pdf']}", markup=False, highlight=False)


def _same_problem(problem, data: dict) -> None:
    """Refuse a problem file that does not describe the certificate's model and box."""
    model = problem.model
    try:
        same = (list(model.theta_names) == list(data["theta_names"])
                and np.allclose(model.theta_nominal, data["theta_nominal"], rtol=1e-12, atol=0)
                and np.allclose(model.theta_box, data["theta_box"], rtol=1e-12, atol=0))
    except (KeyError, TypeError, ValueError):
        same = False
    if not same:
        raise InputError("--problem", "the file describes another model or parameter box than "
                         "the certificate")


def _report_figures(problem, data, progress=lambda stage: None) -> dict:
    """Figures for the report: the central eps-mu chart with the worst simulated error over the
    box at a grid of mu (every problem); the paper's Figs. 4-8 and the Gamma-mu chart for the
    paper's example; for any other problem the DOB at the certified mu against computed torque
    alone."""
    from ..figures import eps_mu_figure
    from ..problem_file import is_paper_example

    figs = {}
    progress("the eps-mu chart (simulations over the box)")
    central = eps_mu_figure(problem, data)
    if central is not None:
        figs["eps_mu"] = central
    if problem.name == "paper-2dof" and is_paper_example(problem):
        from ..figures import gamma_mu_figure, paper_figures

        progress("the paper's Figs. 4-8")
        paper, _ = paper_figures(problem)
        figs.update(paper)
        if any(t.get("mu_star") is not None for t in data["theorems"].values()):
            progress("the Gamma-mu chart (simulations on a grid)")
            figs["gamma_mu"] = gamma_mu_figure(problem, data)
        return figs
    progress("the design and computed torque simulated")
    figs.update(_problem_figures(problem, data))
    return figs


def _problem_figures(problem, data) -> dict:
    """The DOB of the certificate's form at mu* (else the mu* its theorem found, else the queried
    mu) and computed torque alone, on the actual plant with the problem's disturbance; nothing
    when there is no mu to show."""
    from .. import simulate_paper
    from ..figures import simulation_figure

    found = (data["theorems"].get(data["design"]["theorem"] or "") or {}).get("mu_star")
    mu = next((m for m in (data["mu_star"], found, (data.get("mu_query") or {}).get("mu"))
               if m is not None), None)
    if mu is None:
        return {}
    dist = problem.disturbance.name
    if data["controller"] == "full" and data.get("alpha"):
        from ..simulation import simulate

        alpha = data["alpha"]
        ctrl = problem.controller("dob-full", mu=mu,
                                  gamma_zeta=np.asarray(alpha["gamma_zeta"], dtype=float),
                                  gamma_chi=np.asarray(alpha["gamma_chi"], dtype=float))
        dob = simulate(problem.closed_loop(ctrl), plant="actual", q0=problem.q0,
                       dq0=problem.dq0)
        name = "Full DOB"
    else:
        dob = simulate_paper("dob", plant="actual", disturbance=dist, mu=mu, problem=problem)
        name = "Simplified DOB"
    ctc = simulate_paper("ctc", plant="actual", disturbance=dist, problem=problem)
    return {"dob_actual": simulation_figure(dob, f"{name} at mu = {mu:.4g} s, actual plant, "
                                                 f"{dist} disturbance"),
            "ctc_actual": simulation_figure(ctc, f"Computed torque alone, actual plant, {dist} "
                                                 "disturbance")}


def verify(
    certificate: Path = typer.Argument(..., help="a certificate written by tune --json (its "
                                       "proof file next to it)"),
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="the problem file the certificate was made from [default: the "
        "paper's example for its certificates]"),
    fraction: float = typer.Option(1.0, help="check this seeded share of every constant's "
                                   "leaves (a partial check)"),
    seed: int = typer.Option(0, help="seed of the share checked with --fraction"),
    time_budget: Optional[float] = typer.Option(
        None, help="wall-clock cap in seconds (exit code 3)", show_default=False),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the outcome as JSON"),
    workers: Optional[int] = typer.Option(None, help=WORKERS_HELP, show_default=False),
    scheduler: Optional[str] = typer.Option(None, help=SCHEDULER_HELP, show_default=False),
):
    """Re-check a certificate with evaluators independent of tune's: every leaf of every
    branch and bound, and the chain of scalars to mu*.  Exit code 0: every constant
    confirmed; 1: one is not (named on stderr); 2: bad input; 3: the wall-clock cap."""
    from ..verify import run

    check_writable("--json", json_path)
    res = run(certificate, problem_path, workers=workers, scheduler=scheduler,
              fraction=fraction, seed=seed, time_budget=time_budget)
    partial = res.partial
    table = Table(title=("PARTIAL CHECK: " if partial else "") + f"verify {certificate}"
                  + (f" ({fraction:g} of the leaves, seed {seed})" if partial else ""))
    for col in ("constant", "certified", "leaves checked", "bound confirmed", "extra boxes",
                "time [s]", "verdict"):
        table.add_column(col)
    for c in res.constants:
        table.add_row(c.name, fmt_cell(c.certified), f"{c.checked} of {c.leaves}",
                      fmt_cell(c.bound), str(c.extra_boxes), f"{c.time_s:.1f}",
                      "confirmed" if c.confirmed else f"NOT CONFIRMED: {c.reason}")
    console.print(table)
    chain = Table(title="chain of scalars (arb ball arithmetic)")
    for col in ("link", "certificate", "recomputed", "verdict"):
        chain.add_column(col)
    for c in res.chain:
        # a link checked as a whole (a matrix proof, a curve) has no single recomputed number
        chain.add_row(c["name"], fmt_cell(c["certificate"]) if not isinstance(c["certificate"], list)
                      else ", ".join(fmt_cell(x) for x in c["certificate"]),
                      "-" if c["recomputed"] is None else fmt_cell(c["recomputed"]),
                      "confirmed" if c["confirmed"] else f"NOT CONFIRMED: {c['reason']}")
    console.print(chain)
    for c in res.skipped:
        console.print(f"not re-checked: {c['name']} ({c['reason']})", style="yellow",
                      markup=False, highlight=False)
    if json_path is not None:
        write_json(json_path, res.to_json())
    if not res.ok:
        print(f"dob-design: verification failed: {', '.join(res.failed)} not confirmed",
              file=sys.stderr)
        console.print("VERIFICATION FAILED", style="bold red")
        return EXIT_NOT_CERTIFIED
    console.print("PARTIAL CHECK PASSED (not a full verification): every checked leaf and the "
                  "chain confirmed" if partial else
                  f"VERIFIED: every constant and the chain to mu* confirmed in {res.time_s:.1f} s",
                  style="bold yellow" if partial else "bold green")
    return EXIT_OK


