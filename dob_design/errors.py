"""Exception family of dob-design.

Library code raises these; only the CLI catches them and turns them into a one-line message and
an exit code (:data:`EXIT_CODES`): 2 for a bad input, 1 for a solver or engine failure or a
design that cannot be realised (the run happened; it certifies nothing), 3 when the wall-clock
safety cap stopped the run.
"""

__all__ = ["DobDesignError", "InputError", "SolverError", "EngineError", "NotRealisable",
           "WallClockCapExceeded", "EXIT_CODES", "EXIT_OK", "EXIT_NOT_CERTIFIED",
           "EXIT_BAD_INPUT", "EXIT_WALL_CLOCK", "EXIT_ABORTED"]

#: 0: certified (for falsify and verify: nothing refuted)
EXIT_OK = 0
#: 1: ran to the end but not certified (a constant not certified, a design not realisable),
#: failed validation, a violation found, verification failed or a solver failed
EXIT_NOT_CERTIFIED = 1
#: 2: bad input (nothing written)
EXIT_BAD_INPUT = 2
#: 3: the wall-clock safety cap stopped the run (nothing written)
EXIT_WALL_CLOCK = 3
#: 130: interrupted by the user (Ctrl-C)
EXIT_ABORTED = 130
#: the exit codes every command uses, for --help and the README
EXIT_CODES = {EXIT_OK: "certified (falsify, verify: nothing refuted)",
              EXIT_NOT_CERTIFIED: "ran but not certified, not realisable, failed validation, "
                                  "a violation found or verification failed (JSON written)",
              EXIT_BAD_INPUT: "bad input (nothing written)",
              EXIT_WALL_CLOCK: "the wall-clock cap (nothing written)",
              EXIT_ABORTED: "interrupted"}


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

    exit_code = EXIT_NOT_CERTIFIED


class EngineError(DobDesignError, RuntimeError):
    """A process of the engine that computes the tasks died (killed, out of memory)."""

    exit_code = EXIT_NOT_CERTIFIED


class NotRealisable(DobDesignError):
    """The certified design needs an observer bandwidth Gamma/mu* above what hardware runs."""

    exit_code = EXIT_NOT_CERTIFIED


class WallClockCapExceeded(DobDesignError):
    """The wall-clock safety cap ended the run before its work budget was spent."""

    exit_code = EXIT_WALL_CLOCK

    def __init__(self, cap_s: float):
        self.cap_s = cap_s
        super().__init__(f"stopped at the wall-clock cap of {cap_s:g} s before the work budget "
                         "was spent; no certificate (raise --time-budget, or lower the work "
                         "budgets, which changes the certificate)")

    def __reduce__(self):  # raised on a Dask worker, re-raised in the client
        return type(self), (self.cap_s,)
