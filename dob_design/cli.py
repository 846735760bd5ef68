"""The ``dob-design`` command line: parse, call the library, render with rich.

Exit codes, the same for every command (:data:`dob_design.errors.EXIT_CODES`): 0 certified
(falsify, verify: nothing refuted); 1 ran to the end but not certified, not realisable, failed
validation, a violation found or verification failed, with the JSON still written; 2 bad input
(one line on stderr, nothing written); 3 the wall-clock cap (nothing written); 130 interrupted.
"""

from __future__ import annotations

import json
import math
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from .errors import (EXIT_ABORTED, EXIT_BAD_INPUT, EXIT_CODES, EXIT_NOT_CERTIFIED, EXIT_OK,
                     DobDesignError, InputError)
from .settings import Settings

#: The defaults the help texts quote (one place: dob_design/settings.py).
_DEFAULTS = Settings()

#: Typer's usage-error base class (Typer vendors click; this finds it without a private import).
_USAGE_ERROR = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")

app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,  # help texts hold [rad], [s], [default: ...] literally
                  help="Design and certify disturbance-observer-based tracking controllers "
                       "for uncertain robot manipulators (Ha & Back).  Exit codes: "
                       + "; ".join(f"{k} {v}" for k, v in EXIT_CODES.items()) + ".")
console = Console()


def _print_version(value: bool) -> None:
    if value:
        from . import __version__

        print(f"dob-design {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_print_version,
                                       is_eager=True, help="print the version and exit")) -> None:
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
    if path is not None and path.is_dir():
        raise InputError(option, f"{path} is a directory; give a file name")
    if path is not None and path.parent.exists() and not path.parent.is_dir():
        raise InputError(option, f"{path.parent} is not a directory")
    if path is not None and not path.parent.exists():
        raise InputError(option, f"directory {path.parent} does not exist")


#: Figure formats ``simulate --plot`` writes (by the file's suffix).
PLOT_FORMATS = ("png", "svg", "pdf")


def _check_plot(path: Optional[Path]) -> None:
    _check_writable("--plot", path)
    if path is not None and path.suffix.lower().lstrip(".") not in PLOT_FORMATS:
        raise InputError("--plot", f"{path} must end in " + ", ".join(
            f".{f}" for f in PLOT_FORMATS) + f" (the figure's format), not "
            f"{path.suffix or 'no suffix'!r}")


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (a temporary file renamed into place)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def _problem_file(option: str, path: Path):
    """Load a problem file given on the command line (errors name the file's key path)."""
    from .problem_file import load_problem

    if not path.exists():
        raise InputError(option, f"{path} does not exist")
    if not path.is_file():
        raise InputError(option, f"{path} is not a file")
    return load_problem(path)


@app.command()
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
    from . import simulate_paper
    from .problem import paper_problem

    from .model.manipulator import check_inertia_positive
    from .simulation import check_duration

    _check_writable("--json", json_path)
    _check_plot(plot)
    check_duration(t_final, field="--t-final")
    problem = paper_problem() if problem_path is None else _problem_file("--problem",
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
        from .figures import simulation_figure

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


class ExampleName(str, Enum):
    paper_2dof = "paper-2dof"
    planar_3link = "planar-3link"
    planar_3link_vertical = "planar-3link-vertical"
    ur5 = "ur5"
    panda = "panda"


@app.command()
def init(
    path: Path = typer.Argument(..., help="where to write the problem file (TOML)"),
    example: ExampleName = typer.Option("paper-2dof", help="which commented template to write"),
    force: bool = typer.Option(False, "--force", help="overwrite an existing file"),
):
    """Write a commented problem-file template (default: the paper's Section 4 example)."""
    from .problem_file import example_toml

    if path.exists() and (path.is_dir() or not force):
        raise InputError("PATH", f"{path} is a directory" if path.is_dir() else
                         f"{path} exists; pass --force to overwrite it")
    _check_writable("PATH", path)
    text = example_toml(example.value)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(text, encoding="utf-8")
    tmp.replace(path)
    console.print(f"wrote {path} ({example.value}); edit it, then run "
                  f"`dob-design check {path}`", markup=False, highlight=False)


@app.command()
def check(path: Path = typer.Argument(..., help="a problem file (TOML)")):
    """Validate a problem file and say what it describes."""
    from .problem_file import describe

    problem = _problem_file("PATH", path)
    console.print(describe(problem), markup=False, highlight=False, soft_wrap=True)
    console.print(f"{path}: ok", style="bold green", markup=False, highlight=False)


class FormName(str, Enum):
    simplified = "simplified"
    full = "full"


class TheoremName(str, Enum):
    sharp = "sharp"
    direction = "direction"
    energy = "energy"
    theorem2 = "theorem2"
    theorem1 = "theorem1"


def _fmt(x) -> str:
    """The report's number format (:func:`dob_design.report.format.fmt`); None: not certified."""
    from .report.format import fmt

    return "not certified" if x is None else fmt(x)


def _constants_table(data: dict) -> Table:
    """Every constant in the report's order and formats (the same rows as its table)."""
    from .display import CONSTANT_LABELS
    from .report.render import constant_rows, fmt_gap

    title = ("Constants (simplified DOB)" if data.get("controller") != "full"
             else f"Constants of Theorem 1 (full DOB, alpha = {data['alpha']['alpha']:.4g})")
    table = Table(title=title)
    for col in ("constant", "sampled", "certified", "rel. gap", "method"):
        table.add_column(col, justify="left" if col in ("constant", "method") else "right",
                         overflow="fold", max_width=60 if col == "method" else None)
    for row in constant_rows(data):
        method = (row["method"] if row["certified"] is not None
                  else f"NOT CERTIFIED: {row['reason']}")
        if row["search"]:
            method += f" ({row['search']})"
        table.add_row(CONSTANT_LABELS.get(row["name"], row["name"]), _fmt(row["sampled"]),
                      _fmt(row["certified"]), fmt_gap(row["gap"]), method)
    return table


def _mu_statement(data: dict) -> tuple[str, str]:
    """One plain sentence: is the queried mu certified for the eps asked?  (text, style)"""
    q, eps = data["mu_query"], data["eps"]
    titles = {k: d["title"] for k, d in data["theorems"].items()}
    given = {k: v for k, v in q["eps_guaranteed"].items() if v is not None}
    if q["certified_for_eps"]:
        best = min(given, key=given.get)
        return (f"mu = {q['mu']:g} IS certified for eps = {eps:g}: {titles[best]} guarantees "
                f"limsup ||q_r - q|| <= {_fmt(given[best])} for every plant in the box.",
                "bold green")
    if given:
        best = min(given, key=given.get)
        why = (f"the best guarantee at this mu is eps = {_fmt(given[best])} "
               f"({titles[best]}), above the eps asked")
    else:
        why = "no theorem guarantees any eps at this mu (" + "; ".join(
            f"{titles[k]}: {r}" for k, r in q["reasons"].items() if r) + ")"
    return f"mu = {q['mu']:g} is NOT certified for eps = {eps:g}: {why}.", "bold red"


def _theorems_table(data: dict) -> Table:
    """Every theorem that applies, side by side: its mu*, Gamma/mu* and what limits it."""
    table = Table(title="Theorems (the design is the one certifying the largest mu)")
    for col in ("theorem", "mu*", "Gamma/mu* [rad/s]", "limited by"):
        table.add_column(col, justify="left" if col in ("theorem", "limited by") else "right",
                         overflow="fold", max_width=50 if col == "limited by" else None)
    chosen = data["design"]["theorem"]
    for name, d in data["theorems"].items():
        mark = " (design)" if name == chosen and d["mu_star"] is not None else ""
        table.add_row(d["title"] + mark, _fmt(d["mu_star"]), _fmt(d["bandwidth_star"]),
                      d["limit"] if d["mu_star"] is not None else f"none: {d['reason']}")
    return table


def _gain_over_mu(gamma, mu_star) -> tuple[str, str]:
    """The certified observer bandwidth Gamma/mu*: label and value (per joint if diagonal)."""
    g = np.asarray(gamma, dtype=float)
    if np.array_equal(g, g[0, 0] * np.eye(g.shape[0])):
        label, values = "Gamma/mu* [1/s]", [g[0, 0]]
    elif np.array_equal(g, np.diag(np.diag(g))):
        label, values = "diag(Gamma)/mu* [1/s]", np.diag(g)
    else:
        label, values = "eig(Gamma)/mu* [1/s]", np.linalg.eigvalsh(g)
    if mu_star is None:
        return label, _fmt(None)
    return label, ", ".join(_fmt(float(v / mu_star)) for v in values)


def _uncertifiable(cert) -> str | None:
    """Why no mu can satisfy Theorem 2 with these constants, or None (kappa3 > 0 is needed)."""
    k3 = cert.kappa3
    if math.isfinite(k3.sampled) and k3.sampled <= 0:
        return (f"kappa3 <= 0 is attained ({k3.sampled:.4g}: Gamma M^-1 M_bar is not positive "
                "definite somewhere in the parameter box)")
    if cert.theorem is not None and cert.theorem.mu_star is None:
        return cert.theorem.reason
    return None


WORKERS_HELP = ("run the work on a Dask LocalCluster of this many worker processes (the "
                "certificate is the same) [default: in this process]")
SCHEDULER_HELP = "run the work on the existing Dask cluster at this address (tcp://host:8786)"


@app.command()
def tune(
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="a problem file (dob-design init writes one) [default: the "
        "paper's example]"),
    eps: Optional[float] = typer.Option(
        None, help="tracking tolerance eps [rad] of limsup ||q_r - q|| [default: the "
        "problem's, 0.1 for the paper]", show_default=False),
    gamma: Optional[float] = typer.Option(
        None, help="observer gain Gamma (scalar: Gamma I) [default: the problem's, 170 for the "
        "paper]", show_default=False),
    form: FormName = typer.Option("simplified", "--form",
                                  help="DOB form to certify: the simplified DOB (21)-(22) or "
                                  "the full DOB (7), (10), (12) (simulate's --controller names "
                                  "the controller to simulate)"),
    theorem: Optional[TheoremName] = typer.Option(
        None, help="design by this theorem only [default: every theorem that applies; the "
        "one certifying the largest mu is the design]", show_default=False),
    samples: Optional[int] = typer.Option(
        None, help="random samples per constant [default: the file's settings, else "
        f"{_DEFAULTS.samples}]",
        show_default=False),
    seed: Optional[int] = typer.Option(
        None, help=f"seed of every random choice [default: the file's, else {_DEFAULTS.seed}]",
        show_default=False),
    time_budget: Optional[float] = typer.Option(
        None, help="wall-clock safety cap in seconds: hitting it stops the run with exit code "
        f"3, it never changes the certificate [default: the file's, else "
        f"{_DEFAULTS.wall_clock_cap_s:g}]",
        show_default=False),
    kappa2_boxes: Optional[int] = typer.Option(
        None, help="work budget of the kappa2 branch and bound in boxes [default: the "
        f"file's, else {_DEFAULTS.kappa2_boxes}]", show_default=False),
    random_plants: Optional[int] = typer.Option(
        None, help="random plants in the validation besides the box vertices [default: the "
        f"file's, else {_DEFAULTS.random_plants}]", show_default=False),
    validation_runs: Optional[int] = typer.Option(
        None, help="runs of the validation's falsification campaign [default: the file's, "
        f"else {_DEFAULTS.validation_runs}]", show_default=False),
    audit: bool = typer.Option(
        False, "--audit", help="give Theorem 2's own kappa2 (the audited reference) the full "
        f"kappa2 budget [default: at most {_DEFAULTS.theorem2_kappa2_boxes} boxes]"),
    mu: Optional[float] = typer.Option(None, help="report the eps guaranteed for this mu"),
    validate_runs: bool = typer.Option(True, "--validate/--no-validate",
                                       help="simulate the design over the box"),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the certificate"),
    report: Optional[Path] = typer.Option(None, help="write an HTML and PDF report here"),
    workers: Optional[int] = typer.Option(None, help=WORKERS_HELP, show_default=False),
    scheduler: Optional[str] = typer.Option(None, help=SCHEDULER_HELP, show_default=False),
    rate: Optional[float] = typer.Option(
        None, help="control rate [Hz] [default: the problem's implementation.rate]",
        show_default=False),
    q_error: Optional[str] = typer.Option(
        None, help="bound of |q - q_meas| [rad], one value or one per joint (comma-separated)",
        show_default=False),
    dq_error: Optional[str] = typer.Option(
        None, help="bound of |dq - dq_meas| [rad/s], one value or one per joint",
        show_default=False),
    torque_limits: Optional[str] = typer.Option(
        None, help="torque limits [N m], one value or one per joint", show_default=False),
    sampled_runs: Optional[int] = typer.Option(
        None, help="sampled-data runs at the recommended mu [default: the file's, else "
        f"{_DEFAULTS.sampled_runs}; none with --no-validate]", show_default=False),
    torque_boxes: Optional[int] = typer.Option(
        None, help="work budget of the torque-peak branch and bound per joint (boxes) "
        f"[default: the file's, else {_DEFAULTS.torque_boxes}, at most the kappa2 budget]",
        show_default=False),
    implementation: bool = typer.Option(
        True, "--implementation/--no-implementation", help="report the design window, the "
        "certified torque peak and sampled-data runs (simplified DOB)"),
):
    """Certify mu* for the paper's example or a problem file: every theorem that applies to
    the DOB form (sharp and Theorem 2 for the simplified DOB, Theorem 1 for the full one)."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .certificate import certify
    from .engine import Engine
    from .problem import paper_problem
    from .settings import Settings

    # the certificate may go into the report's directory, which tune creates
    json_in_report = (json_path is not None and report is not None
                      and json_path.parent.resolve() == report.resolve())
    if not json_in_report:
        _check_writable("--json", json_path)
    if report is not None and report.exists() and not report.is_dir():
        raise InputError("--report", f"{report} exists and is not a directory")
    if json_in_report and not report.exists():
        _check_writable("--report", report)
    if random_plants is not None and random_plants < 0:
        raise InputError("--random-plants", f"must be >= 0, got {random_plants}")
    problem = paper_problem() if problem_path is None else _problem_file("--problem",
                                                                          problem_path)
    overrides = {k: v for k, v in (("eps", eps), ("gamma", gamma)) if v is not None}
    if overrides:  # only options given explicitly override the problem
        problem = problem.with_(**overrides)
    given = {"samples": samples, "seed": seed, "wall_clock_cap_s": time_budget,
             "random_plants": random_plants, "kappa2_boxes": kappa2_boxes,
             "validation_runs": validation_runs}
    options = {"samples": "--samples", "seed": "--seed", "wall_clock_cap_s": "--time-budget",
               "random_plants": "--random-plants", "kappa2_boxes": "--kappa2-boxes",
               "validation_runs": "--validation-runs"}
    settings = Settings(**problem.settings)
    for key, value in given.items():
        if value is not None:
            try:
                settings = settings.replace(**{key: value})
            except InputError as exc:
                raise InputError(options[key], exc.problem) from None
    if audit:
        settings = settings.replace(theorem2_kappa2_boxes=None)
    problem = _implementation_options(problem, rate, q_error, dq_error, torque_limits)
    if sampled_runs is None:
        sampled_runs = settings.sampled_runs if validate_runs else 0
    if torque_boxes is None:
        torque_boxes = min(settings.torque_boxes, settings.kappa2_boxes)
    if sampled_runs < 0:
        raise InputError("--sampled-runs", f"must be >= 0, got {sampled_runs}")
    if torque_boxes < 1:
        raise InputError("--torque-boxes", f"must be >= 1, got {torque_boxes}")
    impl_opts = ({"runs": sampled_runs, "torque_boxes": torque_boxes,
                  "t_final": settings.sampled_t_final}
                 if implementation and form.value == "simplified" else False)
    command = "dob-design " + " ".join(sys.argv[1:]) if sys.argv else "dob-design tune"
    with Progress(SpinnerColumn(), TextColumn("{task.description}"), TimeElapsedColumn(),
                  console=Console(stderr=True), transient=True,
                  disable=not sys.stderr.isatty()) as bar:
        task = bar.add_task("starting", total=None)
        with Engine.start(workers, scheduler) as engine:
            cert = certify(problem, settings=settings, mu=mu, validate_design=validate_runs,
                           progress=lambda name: bar.update(task, description=name),
                           command=command, form=form.value,
                           theorem=None if theorem is None else theorem.value, engine=engine,
                           implementation=impl_opts)
    if cert.status == "not realisable":
        outcome = cert.verdict.rstrip(".") + "; raise eps or Gamma, or narrow the uncertainty"
    elif not cert.certified and _uncertifiable(cert) is not None:
        outcome = (f"no mu certifies eps = {problem.eps:g} for this problem: "
                   f"{_uncertifiable(cert)}; narrow the uncertainty or change Gamma")
    else:
        outcome = cert.verdict.rstrip(".")
    data = cert.to_json()
    console.print(_constants_table(data))
    summary = Table(title=f"Design ({problem.name})", show_header=False)
    summary.add_column("quantity")
    summary.add_column("value", justify="right")
    lev = data["level_set"]
    for label, value in (("delta_e", lev["delta_e"]), ("l", lev["l"]),
                         ("lambda", data["lambda"]), ("eps", data["eps"]),
                         (f"eps_bar ({data['theorem']})", data["eps_bar"]),
                         (f"mu* ({data['design']['title'] or 'design'})", data["mu_star"])):
        summary.add_row(label, _fmt(value))
    summary.add_row(*_gain_over_mu(problem.gamma, data["mu_star"]))
    sharp = data["theorems"].get("sharp") or {}
    if sharp.get("w") is not None:
        inv = sharp["invariance"]
        summary.add_row("level set (sharp)", f"Omega_w, w = {sharp['w']:g}, l_w = "
                        f"{_fmt(sharp['l_w'])}, kappa2_w = {_fmt(sharp['kappa2_w'])}")
        summary.add_row("mu_inv (sharp)", f"{_fmt(sharp['mu_invariance'])} by the "
                        f"{inv['decided']} test (Young: {_fmt(inv['young'])}, direct: "
                        f"{_fmt(inv['direct'])})")
        st = sharp.get("settling_time")
        if st is not None:
            summary.add_row("settling time (sharp)", f"||q_r - q|| <= eps after "
                            f"{_fmt(st['T'])} s at mu = {_fmt(st['mu'])} "
                            f"({st['fraction']:g} mu*)")
    direction = data["theorems"].get("direction") or {}
    split = direction.get("split_at_mu_star")
    if split is not None:
        summary.add_row("eps at mu* (sharp, direction-aware)",
                        f"{_fmt(direction['eps_at_mu_star'])} (sharp: "
                        f"{_fmt(direction['eps_sharp_at_mu_star'])}; K = {_fmt(split['K'])}, "
                        f"nu_inf = {_fmt(split['nu_inf'])})")
    if data["mu_query"] is not None:
        q = data["mu_query"]
        for name, eps_t in q["eps_guaranteed"].items():
            title = data["theorems"][name]["title"]
            summary.add_row(f"eps guaranteed at mu = {q['mu']:g} ({title})",
                            _fmt(eps_t) if eps_t is not None
                            else f"none ({q['reasons'][name]})")
        summary.add_row(f"mu = {q['mu']:g} certified for eps = {data['eps']:g}",
                        "yes" if q["certified_for_eps"] else "NO")
    for val in (data["validation"], (data["mu_query"] or {}).get("validation")):
        if val is None:
            continue
        summary.add_row(f"validation at mu = {val['mu']:.4g}",
                        f"{val['runs']} runs, worst steady-state error "
                        f"{_fmt(val['max_steady_state_error'])} ({val['verdict']})")
        for v in val.get("against_certificates", []):
            title = data["theorems"][v["theorem"]]["title"]
            summary.add_row(f"  certified by {title}",
                            f"{_fmt(v['certified'])}: "
                            + (f"{v['ratio']:.3g} x the simulated error" if v["holds"]
                               else "BELOW THE SIMULATED ERROR: failed certificate"))
    summary.add_row("wall time", f"{data['timings']['total']:.1f} s")
    console.print(summary)
    console.print(_theorems_table(data))
    if data.get("implementation") is not None:
        _print_implementation(data["implementation"])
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
    if data["mu_query"] is not None:
        text, mu_style = _mu_statement(data)
        console.print(text, style=mu_style, markup=False, highlight=False)
    if json_path is not None:
        if json_in_report:
            report.mkdir(exist_ok=True)
        data["proof"] = cert.write_proof(json_path)  # the partitions, for dob-design verify
        write_json(json_path, data)
        console.print(f"wrote {json_path} and {data['proof']['file']}", markup=False,
                      highlight=False)
    if report is not None:
        _write_report(problem, data, report)
    if not data["certified"]:
        print(f"dob-design: {data['status']}: {outcome}", file=sys.stderr)
        return EXIT_NOT_CERTIFIED
    return EXIT_OK


def _joint_values(option: str, text: Optional[str], n: int):
    if text is None:
        return None
    try:
        vals = [float(v) for v in text.replace(";", ",").split(",")]
    except ValueError:
        raise InputError(option, f"expected one number or {n} comma-separated numbers, got "
                         f"{text!r}") from None
    if len(vals) not in (1, n):
        raise InputError(option, f"expected one number or {n} (one per joint), got {text!r}")
    if not all(math.isfinite(v) and v > 0 for v in vals):
        raise InputError(option, f"must be positive finite numbers, got {text!r}")
    return vals[0] if len(vals) == 1 else vals


def _implementation_options(problem, rate, q_error, dq_error, torque_limits):
    """The problem with the implementation options of tune applied (each given option
    replaces the file's value; a new rate re-derives encoder bounds)."""
    from dataclasses import replace

    n = problem.model.n
    given = {"q_error": _joint_values("--q-error", q_error, n),
             "dq_error": _joint_values("--dq-error", dq_error, n),
             "torque_limits": _joint_values("--torque-limits", torque_limits, n)}
    if rate is not None and not (math.isfinite(rate) and rate > 0):
        raise InputError("--rate", f"must be a positive number of Hz, got {rate:g}")
    if rate is None and all(v is None for v in given.values()):
        return problem
    impl = problem.implementation
    changes = {k: v for k, v in given.items() if v is not None}
    if rate is not None:
        changes["rate"] = rate
    if impl.counts is not None:   # encoder-derived bounds follow the new values
        if "q_error" in changes or "dq_error" in changes:
            changes.update(counts=None, differentiation=None)   # explicit bounds replace them
        else:
            changes.update(q_error=None, dq_error=None)
    try:
        return problem.with_(implementation=replace(impl, **changes))
    except InputError as exc:
        option = "--" + exc.field.split(".")[-1].replace("_", "-")
        raise InputError(option, exc.problem) from None


def _print_implementation(imp: dict) -> None:
    """The implementation section of tune's output: window, torque peak, sampled-data runs."""
    t = Table(title="Implementation (from the certificate to the robot)", show_header=False)
    t.add_column("quantity")
    t.add_column("value")
    st, w = imp["stated"], imp["window"]
    t.add_row("control rate", "continuous time (none stated)" if st["rate"] is None
              else f"{st['rate']:g} Hz (T = {_fmt(w['period'])} s)")
    t.add_row("discretisation", w["discretisation"])
    t.add_row("rule", w["rule"])
    if w["rate"] is not None:
        t.add_row("mu_stab / mu_min", f"{_fmt(w['mu_stab'])} / {_fmt(w['mu_min'])}")
        t.add_row("design window [mu_min, mu*]",
                  "EMPTY: " + (w["reason"] or "") if w["empty"] else
                  f"[{_fmt(w['window'][0])}, {_fmt(w['window'][1])}]")
    if imp["recommended_mu"] is not None:
        extra = ("" if w.get("eps_at_recommended") is None else
                 f" (certified ultimate bound {_fmt(w['eps_at_recommended'])} rad, continuous "
                 "time)")
        t.add_row("recommended mu", _fmt(imp["recommended_mu"]) + extra)
    tp = imp["torque_peak"]
    for r in tp.get("joints", []):
        lim = "" if r["limit"] is None else (
            f" / limit {r['limit']:g}: " + ("within" if r["within_limit"] else "EXCEEDS"))
        t.add_row(f"torque peak joint {r['joint']} [N m]",
                  f"certified {_fmt(r['certified'])}, sampled {_fmt(r['sampled'])}{lim}")
    if tp.get("reason"):
        t.add_row("torque peak", tp["reason"])
    nt = imp.get("noise_torque")
    if nt is not None:
        t.add_row("noise torque [N m] (estimate)", ", ".join(_fmt(v) for v in nt["estimate"]))
    sd = imp.get("sampled_data")
    if sd is not None:
        bound = ("" if sd["certified_bound"] is None else
                 f"; certified bound (continuous time) {_fmt(sd['certified_bound'])}")
        t.add_row(f"sampled-data runs at mu = {sd['mu']:.4g} (simulated)",
                  f"{sd['runs']} runs, worst steady error {_fmt(sd['max_steady_state_error'])} "
                  f"rad ({sd['worst_run']}){bound}; largest torque "
                  + ", ".join(_fmt(v) for v in sd["max_torque"]))
    for a in imp["assumptions"]:
        t.add_row("assumed", a)
    console.print(t)
    console.print(imp["verdict"], style="bold green" if imp["deployable"] else "bold yellow",
                  markup=False, highlight=False)


@app.command()
def falsify(
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="a problem file [default: the paper's example]"),
    mu: Optional[float] = typer.Option(
        None, help="filter constant mu to falsify [default: the certificate's mu*]",
        show_default=False),
    runs: int = typer.Option(1000, help="runs of the certified class (vertices, random "
                             "plants, starts in the level set, time offsets)"),
    explore: Optional[int] = typer.Option(
        None, help="exploratory runs: independent disturbance phases and amplitudes, outside "
        "the certified class, never a failed certificate [default: a tenth of --runs]",
        show_default=False),
    seed: Optional[int] = typer.Option(None, help="seed [default: the file's, else 0]",
                                       show_default=False),
    certificate: Optional[Path] = typer.Option(
        None, help="a certificate of tune --mu MU --json (else it is computed)"),
    json_path: Optional[Path] = typer.Option(None, "--json", help="write the campaign as JSON"),
    plot: Optional[Path] = typer.Option(None, help="write the histogram (PNG, SVG or PDF)"),
    workers: Optional[int] = typer.Option(None, help=WORKERS_HELP, show_default=False),
    scheduler: Optional[str] = typer.Option(None, help=SCHEDULER_HELP, show_default=False),
):
    """Try to break a certificate: seeded closed loops over the box, the level set and t0."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn

    from .certificate import certify
    from .engine import Engine
    from .falsify import campaign
    from .problem import paper_problem
    from .settings import Settings

    _check_writable("--json", json_path)
    _check_writable("--plot", plot)
    problem = paper_problem() if problem_path is None else _problem_file("--problem",
                                                                          problem_path)
    settings = Settings(**problem.settings)
    if seed is not None:
        try:
            settings = settings.replace(seed=seed)
        except InputError as exc:
            raise InputError("--seed", exc.problem) from None
    if mu is not None and not (math.isfinite(mu) and mu > 0):
        raise InputError("--mu", f"must be a positive number, got {mu!r}")
    data = _load_certificate(certificate, problem) if certificate is not None else None
    if data is not None:  # the loop the certificate is about (tune may override eps, Gamma)
        problem = problem.with_(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    with Engine.start(workers, scheduler) as engine:
        if data is None:
            with Console(stderr=True).status("certificate"):
                data = certify(problem, settings=settings, mu=mu, validate_design=False,
                               engine=engine).to_json()
        mu = data["mu_star"] if mu is None else mu
        if mu is None:
            raise InputError("--mu", "the certificate has no mu*; give --mu")
        q = data.get("mu_query") or {}
        if q.get("mu") == mu:
            bounds = q["eps_guaranteed"]
        elif mu == data["mu_star"]:  # the design theorem keeps eps up to its mu*
            bounds = {data["design"]["theorem"]: data["eps"]}
        else:
            raise InputError("--certificate", f"it holds the bounds at mu = {q.get('mu')} and "
                             f"mu* = {data['mu_star']}, not at {mu:g}; run tune --mu {mu:g}")
        with Progress(TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                      console=Console(stderr=True), transient=True,
                      disable=not sys.stderr.isatty()) as bar:
            task = bar.add_task("runs", total=None)
            weighted = [(t["w"], t["l_w"]) for t in data["theorems"].values()
                        if t.get("w") not in (None, 1.0) and t.get("l_w") is not None]
            out = campaign(problem, mu, data["P_e"], data["level_set"]["l"], bounds, runs=runs,
                           explore=explore, seed=settings.seed, engine=engine,
                           max_steps=settings.validation_max_steps, weighted=weighted,
                           progress=lambda k, n, w: bar.update(
                               task, completed=k, total=n,
                               description=f"runs (worst steady error so far {w:.4g})"))
        out["computation"] = engine.computation()
    for v in out["violations"]:
        r = v["run"]
        console.print(f"FAILED CERTIFICATE ({v['theorem']}): run '{r['label']}', theta "
                      f"{_fmt_list(r['theta'])}, t0 = {r['t0']:.4g} s, steady error "
                      f"{v['simulated']:.6g} > certified {v['certified']:.6g}", style="bold red",
                      markup=False, highlight=False)
    table = Table(title=f"Falsification of {problem.name} at mu = {mu:.4g} "
                        f"({out['computation']['engine']}, {out['time_s']:.1f} s)")
    for col in ("group", "runs", "failed", "worst steady error", "worst transient"):
        table.add_column(col)
    groups = (("certified class", out["certified_class"]),
              ("exploratory (cannot fail)", out["exploratory"]))
    for name, g in groups:
        ws, wt = g["worst_steady"], g["worst_transient"]
        table.add_row(name, str(g["runs"]), str(g["failed_runs"]),
                      _fmt(ws and ws["steady_state_error"]), _fmt(wt and wt["max_error"]))
    console.print(table)
    for name, g in groups:
        for what, key in (("worst steady error", "worst_steady"),
                          ("worst transient", "worst_transient")):
            if g[key] is not None:
                console.print(f"{name}, {what}: {_run_text(g[key])}", markup=False,
                              highlight=False)
    for name, b in out["bounds"].items():
        ratio = out["certified_class"].get("ratios", {}).get(name)
        console.print(f"certified by {name}: {_fmt(b)}" + (
            f" = {ratio:.3g} x the worst steady error" if ratio is not None else ""),
            markup=False, highlight=False)
    console.print(out["verdict"], style="bold green" if out["holds"] else "bold red",
                  markup=False, highlight=False)
    if json_path is not None:
        write_json(json_path, out)
    if plot is not None:
        from .figures import falsification_histogram

        falsification_histogram(out).savefig(plot, dpi=120)
    return EXIT_NOT_CERTIFIED if out["violations"] else EXIT_OK


def _fmt_list(v) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def _run_text(r) -> str:
    """The plant, start and disturbance of a run, short."""
    if r is None:
        return ""
    dist = ("the stated disturbance" if r["phases"] is None else
            "disturbance phases " + _fmt_list(r["phases"]) + ", amplitude factors "
            + _fmt_list(r["scales"]))
    return (f"{r['label']} (theta {_fmt_list(r['theta'])}, q0 {_fmt_list(r['q0'])}, dq0 "
            f"{_fmt_list(r['dq0'])}), t0 = {r['t0']:.4g} s, {dist}")


def _read_certificate(option: str, path: Path) -> dict:
    """A certificate file, checked against the versioned JSON Schema (dob_design/schema/): one
    line naming ``option`` and the first offending key."""
    from .schema import check_certificate

    if not path.is_file():
        raise InputError(option, f"{path} is not a file")
    try:
        data = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise InputError(option, f"{path} is not valid JSON ({exc})") from None
    check_certificate(data, option, str(path))
    return data


def _load_certificate(path: Path, problem) -> dict:
    """A certificate file for falsify (checked against its schema and the problem)."""
    data = _read_certificate("--certificate", path)
    _same_problem(problem, data)
    if data["controller"] != "simplified":
        raise InputError("--certificate", "falsify checks certificates of the simplified DOB")
    return data


@app.command()
def report(
    certificate: Path = typer.Argument(..., help="a certificate written by tune --json"),
    out: Path = typer.Option(Path("reports"), help="directory for the HTML and PDF report"),
    problem_path: Optional[Path] = typer.Option(
        None, "--problem", help="the problem file the certificate was made from (for the "
        "simulation figures) [default: the paper's example for its certificates]"),
):
    """Write the tuning report (HTML and PDF) of a saved certificate."""
    from .problem import paper_problem

    data = _read_certificate("CERTIFICATE", certificate)
    if out.exists() and not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a directory")
    if problem_path is not None:
        problem = _problem_file("--problem", problem_path)
        _same_problem(problem, data)
        problem = problem.with_(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    elif data["problem"]["name"] == "paper-2dof":
        problem = paper_problem(eps=data["eps"], gamma=data["gamma"])
    else:
        problem = None
        console.print("no simulation figures: pass --problem FILE with the certificate's "
                      "problem file to draw them", style="yellow", markup=False)
    _write_report(problem, data, out)


@app.command()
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
    from .implementation.export import check_export, export_controller
    from .problem import paper_problem

    data = _read_certificate("CERTIFICATE", certificate)
    if data["controller"] != "simplified":
        raise InputError("CERTIFICATE", "export writes the simplified DOB; this certificate "
                         "is of the full form")
    if out.exists() and not out.is_dir():
        raise InputError("--out", f"{out} exists and is not a directory")
    if problem_path is not None:
        problem = _problem_file("--problem", problem_path)
        _same_problem(problem, data)
    elif data["problem"]["name"] == "paper-2dof":
        problem = paper_problem()
    else:
        raise InputError("--problem", "give the problem file of this certificate (its model "
                         "is not stored in the certificate)")
    problem = problem.with_(eps=data["eps"], gamma=np.asarray(data["gamma"], dtype=float))
    problem = _implementation_options(problem, rate, None, None, None)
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


def _write_report(problem, data: dict, out: Path) -> None:
    """Figures (when there is a problem to simulate), then the HTML and the PDF, with the
    stage shown on stderr (a terminal only); the paths written are printed."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from .report import render_report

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
    from .figures import eps_mu_figure
    from .problem_file import is_paper_example

    figs = {}
    progress("the eps-mu chart (simulations over the box)")
    central = eps_mu_figure(problem, data)
    if central is not None:
        figs["eps_mu"] = central
    if problem.name == "paper-2dof" and is_paper_example(problem):
        from .figures import gamma_mu_figure, paper_figures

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
    from . import simulate_paper
    from .figures import simulation_figure

    found = (data["theorems"].get(data["design"]["theorem"] or "") or {}).get("mu_star")
    mu = next((m for m in (data["mu_star"], found, (data.get("mu_query") or {}).get("mu"))
               if m is not None), None)
    if mu is None:
        return {}
    dist = problem.disturbance.name
    if data["controller"] == "full" and data.get("alpha"):
        from .simulation import simulate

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


@app.command()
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
    from .verify import run

    _check_writable("--json", json_path)
    res = run(certificate, problem_path, workers=workers, scheduler=scheduler,
              fraction=fraction, seed=seed, time_budget=time_budget)
    partial = res.partial
    table = Table(title=("PARTIAL CHECK: " if partial else "") + f"verify {certificate}"
                  + (f" ({fraction:g} of the leaves, seed {seed})" if partial else ""))
    for col in ("constant", "certified", "leaves checked", "bound confirmed", "extra boxes",
                "time [s]", "verdict"):
        table.add_column(col)
    for c in res.constants:
        table.add_row(c.name, _fmt(c.certified), f"{c.checked} of {c.leaves}",
                      _fmt(c.bound), str(c.extra_boxes), f"{c.time_s:.1f}",
                      "confirmed" if c.confirmed else f"NOT CONFIRMED: {c.reason}")
    console.print(table)
    chain = Table(title="chain of scalars (arb ball arithmetic)")
    for col in ("link", "certificate", "recomputed", "verdict"):
        chain.add_column(col)
    for c in res.chain:
        chain.add_row(c["name"], _fmt(c["certificate"]) if not isinstance(c["certificate"], list)
                      else ", ".join(_fmt(x) for x in c["certificate"]), _fmt(c["recomputed"]),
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


def main(argv=None) -> int:
    """Entry point of the console script; returns the exit code."""
    try:
        result = app(args=argv, prog_name="dob-design", standalone_mode=False)
    except typer.Exit as exc:
        return exc.exit_code
    except (typer.Abort, KeyboardInterrupt):
        print("dob-design: interrupted", file=sys.stderr)
        return EXIT_ABORTED
    except DobDesignError as exc:
        print(f"dob-design: error: {exc}", file=sys.stderr)
        return getattr(exc, "exit_code", EXIT_BAD_INPUT)
    except _USAGE_ERROR as exc:
        print(f"dob-design: error: {' '.join(exc.format_message().split())}", file=sys.stderr)
        return EXIT_BAD_INPUT
    return result if isinstance(result, int) else EXIT_OK


if __name__ == "__main__":
    sys.exit(main())
