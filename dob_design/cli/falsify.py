"""``dob-design falsify``: seeded closed loops that try to break a certificate."""

from __future__ import annotations

import math
import sys
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from rich.console import Console
from rich.table import Table

from ..errors import EXIT_NOT_CERTIFIED, EXIT_OK, InputError
from .certificates import load_certificate
from .common import (SCHEDULER_HELP, WORKERS_HELP, check_writable, console, fmt_cell,
                     load_problem_option, write_json)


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

    from ..certificate import certify
    from ..engine import Engine
    from ..falsify import campaign
    from ..problem import paper_problem
    from ..settings import Settings

    check_writable("--json", json_path)
    check_writable("--plot", plot)
    problem = paper_problem() if problem_path is None else load_problem_option("--problem",
                                                                          problem_path)
    settings = Settings(**problem.settings)
    if seed is not None:
        try:
            settings = settings.replace(seed=seed)
        except InputError as exc:
            raise InputError("--seed", exc.problem) from None
    if mu is not None and not (math.isfinite(mu) and mu > 0):
        raise InputError("--mu", f"must be a positive number, got {mu!r}")
    data = load_certificate(certificate, problem) if certificate is not None else None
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
                      fmt_cell(ws and ws["steady_state_error"]), fmt_cell(wt and wt["max_error"]))
    console.print(table)
    for name, g in groups:
        for what, key in (("worst steady error", "worst_steady"),
                          ("worst transient", "worst_transient")):
            if g[key] is not None:
                console.print(f"{name}, {what}: {_run_text(g[key])}", markup=False,
                              highlight=False)
    for name, b in out["bounds"].items():
        ratio = out["certified_class"].get("ratios", {}).get(name)
        console.print(f"certified by {name}: {fmt_cell(b)}" + (
            f" = {ratio:.3g} x the worst steady error" if ratio is not None else ""),
            markup=False, highlight=False)
    console.print(out["verdict"], style="bold green" if out["holds"] else "bold red",
                  markup=False, highlight=False)
    if json_path is not None:
        write_json(json_path, out)
    if plot is not None:
        from ..figures import falsification_histogram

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


