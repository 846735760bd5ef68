"""Interval arithmetic over SX functions: moved to the domain-free layer,
:mod:`dob_design.rigorous.interval` (the evaluator, the centred form, eigenvalue bounds of
interval matrices) and :mod:`dob_design.rigorous.interval_ops` (the operations); this name
stays for existing imports."""

from ..rigorous.interval import (SUPPORTED_OPS, CentredForm, Instruction,
                                 IntervalFunction, decode, eig_lower, enclose, weyl_lower)

__all__ = ["IntervalFunction", "CentredForm", "enclose", "SUPPORTED_OPS",
           "Instruction", "decode", "eig_lower", "weyl_lower"]
