"""Exception family of dob-design.

Library code raises these; only the CLI catches them and turns them into a one-line message and
an exit code: 2 for a bad input, a solver failure or a design that cannot be realised, 3 when
the wall-clock safety cap stopped the run.
"""

__all__ = ["DobDesignError", "InputError", "SolverError", "NotRealisable",
           "WallClockCapExceeded"]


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


class NotRealisable(DobDesignError):
    """The certified design needs an observer bandwidth Gamma/mu* above what hardware runs."""


class WallClockCapExceeded(DobDesignError):
    """The wall-clock safety cap ended the run before its work budget was spent."""

    exit_code = 3

    def __init__(self, cap_s: float):
        self.cap_s = cap_s
        super().__init__(f"stopped at the wall-clock cap of {cap_s:g} s before the work budget "
                         "was spent; no certificate (raise --time-budget, or lower the work "
                         "budgets, which changes the certificate)")
