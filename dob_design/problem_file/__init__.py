"""Problem files: a whole design problem as one commented TOML file.

A problem file states the model (the paper's 2-DOF parametrisation with its own numbers, a
planar n-link chain from link masses, lengths, centres of mass and inertias, or an arm read from
a URDF file with an uncertain payload and link scales), the uncertainty box
and the "actual" plant for validation, the gains Kp, Kd and Gamma, the reference and the
disturbance (sums of sinusoids plus constants), the initial condition, eps and the certification
settings. ``dob-design init`` writes the commented template :func:`default_toml` (the paper's
Section 4 example); loading it gives the same problem as :func:`~dob_design.problem.paper_problem`.

Every rejected input raises :class:`~dob_design.errors.InputError` whose field is the key path in
the file (``model.links.masses[1]``), so the CLI answers each mistake with one line.

Numbers may be written as TOML numbers or as short arithmetic in ``pi`` (``"pi/6"``,
``"-pi/2"``, ``"2*pi/5"``); nothing else is evaluated.

The structure of the file (tables, keys, kinds of values) is declared in
``dob_design/schema/problem-file-1.json`` and checked first (:mod:`.document`); the values are
then read (:mod:`.reader`: ranges, counts per joint, positive definiteness) and described
(:mod:`.describe`).
"""

from .describe import describe, is_paper_example
from .document import check_document, problem_file_schema
from .reader import EXAMPLES, default_toml, example_toml, load_problem, problem_from_dict

__all__ = ["load_problem", "problem_from_dict", "default_toml", "example_toml", "EXAMPLES",
           "describe", "is_paper_example", "check_document", "problem_file_schema"]
