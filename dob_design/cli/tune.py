"""``dob-design tune``: certify mu* and print the constants, the design, the theorems, the
implementation and the paper audit."""

from __future__ import annotations

import math
import sys
from enum import Enum
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ..errors import EXIT_NOT_CERTIFIED, EXIT_OK, InputError
from . import certificates
from .common import (DEFAULTS, SCHEDULER_HELP, WORKERS_HELP, check_writable, console,
                     fmt_cell, implementation_options, load_problem_option, write_json)


class FormName(str, Enum):
    simplified = "simplified"
    full = "full"


class TheoremName(str, Enum):
    sharp = "sharp"
    direction = "direction"
    energy = "energy"
    theorem2 = "theorem2"
    theorem1 = "theorem1"



def constants_table(data: dict) -> Table:
    """Every constant in the report's order and formats (the same rows as its table)."""
    from ..display import CONSTANT_LABELS
    from ..report.format import fmt_gap
    from ..report.view import constant_rows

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
        table.add_row(CONSTANT_LABELS.get(row["name"], row["name"]), fmt_cell(row["sampled"]),
                      fmt_cell(row["certified"]), fmt_gap(row["gap"]), method)
    return table


def mu_statement(data: dict) -> tuple[str, str]:
    """One plain sentence: is the queried mu certified for the eps asked?  (text, style)"""
    q, eps = data["mu_query"], data["eps"]
    titles = {k: d["title"] for k, d in data["theorems"].items()}
    given = {k: v for k, v in q["eps_guaranteed"].items() if v is not None}
    if q["certified_for_eps"]:
        best = min(given, key=given.get)
        return (f"mu = {q['mu']:g} IS certified for eps = {eps:g}: {titles[best]} guarantees "
                f"limsup ||q_r - q|| <= {fmt_cell(given[best])} for every plant in the box.",
                "bold green")
    if given:
        best = min(given, key=given.get)
        why = (f"the best guarantee at this mu is eps = {fmt_cell(given[best])} "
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
        table.add_row(d["title"] + mark, fmt_cell(d["mu_star"]), fmt_cell(d["bandwidth_star"]),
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
        return label, fmt_cell(None)
    return label, ", ".join(fmt_cell(float(v / mu_star)) for v in values)


def _uncertifiable(cert) -> str | None:
    """Why no mu can satisfy Theorem 2 with these constants, or None (kappa3 > 0 is needed)."""
    k3 = cert.kappa3
    if math.isfinite(k3.sampled) and k3.sampled <= 0:
        return (f"kappa3 <= 0 is attained ({k3.sampled:.4g}: Gamma M^-1 M_bar is not positive "
                "definite somewhere in the parameter box)")
    if cert.theorem is not None and cert.theorem.mu_star is None:
        return cert.theorem.reason
    return None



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
        f"{DEFAULTS.samples}]",
        show_default=False),
    seed: Optional[int] = typer.Option(
        None, help=f"seed of every random choice [default: the file's, else {DEFAULTS.seed}]",
        show_default=False),
    time_budget: Optional[float] = typer.Option(
        None, help="wall-clock safety cap in seconds: hitting it stops the run with exit code "
        f"3, it never changes the certificate [default: the file's, else "
        f"{DEFAULTS.wall_clock_cap_s:g}]",
        show_default=False),
    kappa2_boxes: Optional[int] = typer.Option(
        None, help="work budget of the kappa2 branch and bound in boxes [default: the "
        f"file's, else {DEFAULTS.kappa2_boxes}]", show_default=False),
    boundary_boxes: Optional[int] = typer.Option(
        None, help="work budget of the sharp theorem's boundary-rate invariance test in boxes "
        f"(0: not run) [default: the file's, else {DEFAULTS.boundary_boxes}]",
        show_default=False),
    random_plants: Optional[int] = typer.Option(
        None, help="random plants in the validation besides the box vertices [default: the "
        f"file's, else {DEFAULTS.random_plants}]", show_default=False),
    validation_runs: Optional[int] = typer.Option(
        None, help="runs of the validation's falsification campaign [default: the file's, "
        f"else {DEFAULTS.validation_runs}]", show_default=False),
    audit: bool = typer.Option(
        False, "--audit", help="give Theorem 2's own kappa2 (the audited reference) the full "
        f"kappa2 budget [default: at most {DEFAULTS.theorem2_kappa2_boxes} boxes]"),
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
        f"{DEFAULTS.sampled_runs}; none with --no-validate]", show_default=False),
    torque_boxes: Optional[int] = typer.Option(
        None, help="work budget of the torque-peak branch and bound per joint (boxes) "
        f"[default: the file's, else {DEFAULTS.torque_boxes}, at most the kappa2 budget]",
        show_default=False),
    implementation: bool = typer.Option(
        True, "--implementation/--no-implementation", help="report the design window, the "
        "certified torque peak and sampled-data runs (simplified DOB)"),
):
    """Certify mu* for the paper's example or a problem file: every theorem that applies to
    the DOB form (sharp and Theorem 2 for the simplified DOB, Theorem 1 for the full one)."""
    from rich.progress import Progress, SpinnerColumn, TextColumn, TimeElapsedColumn

    from ..certificate import certify
    from ..engine import Engine
    from ..problem import paper_problem
    from ..settings import Settings

    # the certificate may go into the report's directory, which tune creates
    json_in_report = (json_path is not None and report is not None
                      and json_path.parent.resolve() == report.resolve())
    if not json_in_report:
        check_writable("--json", json_path)
    if report is not None and report.exists() and not report.is_dir():
        raise InputError("--report", f"{report} exists and is not a directory")
    if json_in_report and not report.exists():
        check_writable("--report", report)
    if random_plants is not None and random_plants < 0:
        raise InputError("--random-plants", f"must be >= 0, got {random_plants}")
    problem = paper_problem() if problem_path is None else load_problem_option("--problem",
                                                                          problem_path)
    overrides = {k: v for k, v in (("eps", eps), ("gamma", gamma)) if v is not None}
    if overrides:  # only options given explicitly override the problem
        problem = problem.with_(**overrides)
    given = {"samples": samples, "seed": seed, "wall_clock_cap_s": time_budget,
             "random_plants": random_plants, "kappa2_boxes": kappa2_boxes,
             "validation_runs": validation_runs, "boundary_boxes": boundary_boxes}
    options = {"samples": "--samples", "seed": "--seed", "wall_clock_cap_s": "--time-budget",
               "random_plants": "--random-plants", "kappa2_boxes": "--kappa2-boxes",
               "validation_runs": "--validation-runs", "boundary_boxes": "--boundary-boxes"}
    settings = Settings(**problem.settings)
    for key, value in given.items():
        if value is not None:
            try:
                settings = settings.replace(**{key: value})
            except InputError as exc:
                raise InputError(options[key], exc.problem) from None
    if audit:
        settings = settings.replace(theorem2_kappa2_boxes=None)
    problem = implementation_options(problem, rate, q_error, dq_error, torque_limits)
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
    console.print(constants_table(data))
    summary = Table(title=f"Design ({problem.name})", show_header=False)
    summary.add_column("quantity")
    summary.add_column("value", justify="right")
    lev = data["level_set"]
    for label, value in (("delta_e", lev["delta_e"]), ("l", lev["l"]),
                         ("lambda", data["lambda"]), ("eps", data["eps"]),
                         (f"eps_bar ({data['theorem']})", data["eps_bar"]),
                         (f"mu* ({data['design']['title'] or 'design'})", data["mu_star"])):
        summary.add_row(label, fmt_cell(value))
    summary.add_row(*_gain_over_mu(problem.gamma, data["mu_star"]))
    sharp = data["theorems"].get("sharp") or {}
    if sharp.get("w") is not None:
        inv = sharp["invariance"]
        summary.add_row("level set (sharp)", f"Omega_w, w = {sharp['w']:g}, l_w = "
                        f"{fmt_cell(sharp['l_w'])}, kappa2_w = {fmt_cell(sharp['kappa2_w'])}")
        summary.add_row("mu_inv (sharp)", f"{fmt_cell(sharp['mu_invariance'])} by the "
                        f"{inv['decided']} test (Young: {fmt_cell(inv['young'])}, direct: "
                        f"{fmt_cell(inv['direct'])}"
                        + ("" if inv.get("boundary") is None else
                           f", boundary rate: {fmt_cell(inv.get('boundary_rate'))} in "
                           f"{inv['boundary']['boxes']} boxes, not re-checked by verify")
                        + ")")
        st = sharp.get("settling_time")
        if st is not None:
            summary.add_row("settling time (sharp)", f"||q_r - q|| <= eps after "
                            f"{fmt_cell(st['T'])} s at mu = {fmt_cell(st['mu'])} "
                            f"({st['fraction']:g} mu*)")
    direction = data["theorems"].get("direction") or {}
    split = direction.get("split_at_mu_star")
    if split is not None:
        summary.add_row("eps at mu* (sharp, direction-aware)",
                        f"{fmt_cell(direction['eps_at_mu_star'])} (sharp: "
                        f"{fmt_cell(direction['eps_sharp_at_mu_star'])}; K = {fmt_cell(split['K'])}, "
                        f"nu_inf = {fmt_cell(split['nu_inf'])})")
    if data["mu_query"] is not None:
        q = data["mu_query"]
        for name, eps_t in q["eps_guaranteed"].items():
            title = data["theorems"][name]["title"]
            summary.add_row(f"eps guaranteed at mu = {q['mu']:g} ({title})",
                            fmt_cell(eps_t) if eps_t is not None
                            else f"none ({q['reasons'][name]})")
        summary.add_row(f"mu = {q['mu']:g} certified for eps = {data['eps']:g}",
                        "yes" if q["certified_for_eps"] else "NO")
    for val in (data["validation"], (data["mu_query"] or {}).get("validation")):
        if val is None:
            continue
        summary.add_row(f"validation at mu = {val['mu']:.4g}",
                        f"{val['runs']} runs, worst steady-state error "
                        f"{fmt_cell(val['max_steady_state_error'])} ({val['verdict']})")
        for v in val.get("against_certificates", []):
            title = data["theorems"][v["theorem"]]["title"]
            summary.add_row(f"  certified by {title}",
                            f"{fmt_cell(v['certified'])}: "
                            + (f"{v['ratio']:.3g} x the simulated error" if v["holds"]
                               else "BELOW THE SIMULATED ERROR: failed certificate"))
    lim = (data["validation"] or {}).get("simulated_limit")
    if lim is not None:
        summary.add_row("simulated limit of the loop (simulated, not certified)",
                        _limit_text(lim, data["mu_star"]))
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
        text, mu_style = mu_statement(data)
        console.print(text, style=mu_style, markup=False, highlight=False)
    if json_path is not None:
        if json_in_report:
            report.mkdir(exist_ok=True)
        data["proof"] = cert.write_proof(json_path)  # the partitions, for dob-design verify
        write_json(json_path, data)
        console.print(f"wrote {json_path} and {data['proof']['file']}", markup=False,
                      highlight=False)
    if report is not None:
        certificates.write_report(problem, data, report)
    if not data["certified"]:
        print(f"dob-design: {data['status']}: {outcome}", file=sys.stderr)
        return EXIT_NOT_CERTIFIED
    return EXIT_OK


def _print_implementation(imp: dict) -> None:
    """The implementation section of tune's output: window, torque peak, sampled-data runs."""
    t = Table(title="Implementation (from the certificate to the robot)", show_header=False)
    t.add_column("quantity")
    t.add_column("value")
    st, w = imp["stated"], imp["window"]
    t.add_row("control rate", "continuous time (none stated)" if st["rate"] is None
              else f"{st['rate']:g} Hz (T = {fmt_cell(w['period'])} s)")
    t.add_row("discretisation", w["discretisation"])
    t.add_row("rule", w["rule"])
    if w["rate"] is not None:
        t.add_row("mu_stab / mu_min", f"{fmt_cell(w['mu_stab'])} / {fmt_cell(w['mu_min'])}")
        t.add_row("design window [mu_min, mu*]",
                  "EMPTY: " + (w["reason"] or "") if w["empty"] else
                  f"[{fmt_cell(w['window'][0])}, {fmt_cell(w['window'][1])}]")
    if imp["recommended_mu"] is not None:
        extra = ("" if w.get("eps_at_recommended") is None else
                 f" (certified ultimate bound {fmt_cell(w['eps_at_recommended'])} rad, continuous "
                 "time)")
        t.add_row("recommended mu", fmt_cell(imp["recommended_mu"]) + extra)
    tp = imp["torque_peak"]
    for r in tp.get("joints", []):
        lim = "" if r["limit"] is None else (
            f" / limit {r['limit']:g}: " + ("within" if r["within_limit"] else "EXCEEDS"))
        t.add_row(f"torque peak joint {r['joint']} [N m]",
                  f"certified {fmt_cell(r['certified'])}, sampled {fmt_cell(r['sampled'])}{lim}")
    if tp.get("reason"):
        t.add_row("torque peak", tp["reason"])
    nt = imp.get("noise_torque")
    if nt is not None:
        t.add_row("noise torque [N m] (estimate)", ", ".join(fmt_cell(v) for v in nt["estimate"]))
    sd = imp.get("sampled_data")
    if sd is not None:
        bound = ("" if sd["certified_bound"] is None else
                 f"; certified bound (continuous time) {fmt_cell(sd['certified_bound'])}")
        t.add_row(f"sampled-data runs at mu = {sd['mu']:.4g} (simulated)",
                  f"{sd['runs']} runs, worst steady error {fmt_cell(sd['max_steady_state_error'])} "
                  f"rad ({sd['worst_run']}){bound}; largest torque "
                  + ", ".join(fmt_cell(v) for v in sd["max_torque"]))
    for a in imp["assumptions"]:
        t.add_row("assumed", a)
    console.print(t)
    console.print(imp["verdict"], style="bold green" if imp["deployable"] else "bold yellow",
                  markup=False, highlight=False)


def _limit_text(lim: dict, mu_star) -> str:
    """The simulated limit of the loop in one line (evidence beside the certified mu*)."""
    if lim["mu_simulated"] is None:
        return (f"the loop misses eps in simulation at mu* = {fmt_cell(lim['mu_hi'])}: the "
                "certificate is falsified")
    where = (f"between {fmt_cell(lim['mu_lo'])} and {fmt_cell(lim['mu_hi'])}" if lim["bracketed"]
             else f"above {fmt_cell(lim['mu_lo'])} (no run missed eps)")
    ratio = f"; {lim['mu_lo'] / mu_star:.3g} x the certified mu*" if mu_star else ""
    return (f"mu {where} ({lim['runs']} seeded worst-case runs per mu, {lim['steps']} bisection "
            f"steps){ratio}")
