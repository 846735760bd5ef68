"""The ``dob-design`` command line: parse, call the library, render with rich.

Exit codes, the same for every command (:data:`dob_design.errors.EXIT_CODES`): 0 certified
(falsify, verify: nothing refuted); 1 ran to the end but not certified, not realisable, failed
validation, a violation found or verification failed, with the JSON still written; 2 bad input
(one line on stderr, nothing written); 3 the wall-clock cap (nothing written); 130 interrupted.
"""

from __future__ import annotations

import sys

import typer

from ..errors import EXIT_ABORTED, EXIT_BAD_INPUT, EXIT_OK, DobDesignError
from . import certificates, falsify, problem_files, simulate, tune
from .common import app
from .problem_files import ExampleName

# the commands in the order of --help
for _command in (simulate.simulate, problem_files.init, problem_files.check, tune.tune,
                 falsify.falsify, certificates.report, certificates.export, certificates.verify):
    app.command()(_command)

__all__ = ["app", "main", "ExampleName"]

#: Typer's usage-error base class (Typer vendors click; this finds it without a private import).
_USAGE_ERROR = next(c for c in typer.BadParameter.__mro__ if c.__name__ == "UsageError")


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
