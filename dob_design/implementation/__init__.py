"""From the certificate to the robot: control rate, measurement errors, torque limits.

:mod:`.spec` holds what the problem states (:class:`Implementation`); :mod:`.window` the
design window of the discretised observer, :mod:`.torque` the certified torque peak,
:mod:`.sampled` the sampled-data simulation and :mod:`.export` the generated controller step.
Only :mod:`.spec` is imported here (the problem imports it; the others import the problem).
"""

from .spec import DIFFERENTIATION, Implementation

__all__ = ["Implementation", "DIFFERENTIATION"]
