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
