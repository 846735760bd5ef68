"""Rigorous bounds: interval arithmetic and enclosures of model expressions."""
