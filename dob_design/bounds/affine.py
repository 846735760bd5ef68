"""Affine arithmetic over SX functions: moved to the domain-free layer,
:mod:`dob_design.rigorous.affine`; this name stays for existing imports."""

from ..rigorous.affine import AffineFunction, box_form_inputs, instructions

__all__ = ["AffineFunction", "box_form_inputs", "instructions"]
