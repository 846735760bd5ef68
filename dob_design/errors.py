"""Exception family of dob-design.

Library code raises these; only the CLI catches them and turns them into a one-line message and
exit code 2.
"""

__all__ = ["DobDesignError", "InputError", "SolverError"]


class DobDesignError(Exception):
    """Base class of every error dob-design raises on purpose."""


class InputError(DobDesignError, ValueError):
    """A user-supplied value is invalid. The message names the field and what is wrong."""

    def __init__(self, field: str, problem: str):
        self.field = field
        self.problem = problem
        super().__init__(f"{field}: {problem}")


class SolverError(DobDesignError, RuntimeError):
    """A numerical solver (integrator, SDP, NLP) failed or returned an inaccurate status."""
