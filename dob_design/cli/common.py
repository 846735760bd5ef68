"""What every command of the ``dob-design`` command line shares: the Typer app, the console,
the checks of output paths and problem files, the number format of the tables and the
implementation options of ``tune`` and ``export``."""

from __future__ import annotations

import json
import math
from pathlib import Path
from typing import Optional

import typer
from rich.console import Console

from ..errors import EXIT_CODES, InputError
from ..settings import Settings

#: The defaults the help texts quote (one place: dob_design/settings.py).
DEFAULTS = Settings()


app = typer.Typer(add_completion=False, no_args_is_help=True, pretty_exceptions_enable=False,
                  rich_markup_mode=None,  # help texts hold [rad], [s], [default: ...] literally
                  help="Design and certify disturbance-observer-based tracking controllers "
                       "for uncertain robot manipulators (Ha & Back).  Exit codes: "
                       + "; ".join(f"{k} {v}" for k, v in EXIT_CODES.items()) + ".")
console = Console()

def _print_version(value: bool) -> None:
    if value:
        from .. import __version__

        print(f"dob-design {__version__}")
        raise typer.Exit()


@app.callback()
def _root(version: bool = typer.Option(False, "--version", callback=_print_version,
                                       is_eager=True, help="print the version and exit")) -> None:
    """Design and certify DOB tracking controllers (Ha & Back)."""


def check_writable(option: str, path: Optional[Path]) -> None:
    if path is not None and path.is_dir():
        raise InputError(option, f"{path} is a directory; give a file name")
    if path is not None and path.parent.exists() and not path.parent.is_dir():
        raise InputError(option, f"{path.parent} is not a directory")
    if path is not None and not path.parent.exists():
        raise InputError(option, f"directory {path.parent} does not exist")


def write_json(path: Path, data: dict) -> None:
    """Write JSON atomically (a temporary file renamed into place)."""
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    tmp.replace(path)


def load_problem_option(option: str, path: Path):
    """Load a problem file given on the command line (errors name the file's key path)."""
    from ..problem_file import load_problem

    if not path.exists():
        raise InputError(option, f"{path} does not exist")
    if not path.is_file():
        raise InputError(option, f"{path} is not a file")
    return load_problem(path)


def fmt_cell(x) -> str:
    """The report's number format (:func:`dob_design.report.format.fmt`); None: not certified."""
    from ..report.format import fmt

    return "not certified" if x is None else fmt(x)


WORKERS_HELP = ("run the work on a Dask LocalCluster of this many worker processes (the "
                "certificate is the same) [default: in this process]")
SCHEDULER_HELP = "run the work on the existing Dask cluster at this address (tcp://host:8786)"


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


def implementation_options(problem, rate, q_error, dq_error, torque_limits):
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
