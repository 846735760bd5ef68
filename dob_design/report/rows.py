"""Rows shared by the report's view modules (:mod:`.view`, :mod:`.energy_view`): a certified
bound of the certificate (schema ``$defs/bound``) as one table row."""

from __future__ import annotations

from .format import fmt, fmt_vector

__all__ = ["bound_entry"]


def bound_entry(raw: dict, name: str) -> dict:
    """A constant entry of the certificate (schema ``$defs/bound``) for the templates."""
    wc = raw["worst_case"]
    point = []
    if isinstance(wc, dict):
        for key, value in wc.items():
            point.append({"name": key, "text": fmt_vector(value)})
    elif wc is not None:
        point.append({"name": "", "text": fmt_vector(wc)})
    # How the enclosure was found: boxes and convergence of a branch and bound, when recorded.
    search = []
    if raw.get("boxes") is not None:
        search.append(f"{fmt(raw['boxes'])} boxes")
    if raw.get("converged") is False:
        search.append("stopped before convergence" + (f" ({raw['note']})" if raw.get("note")
                                                       else ""))
    elif raw.get("note"):
        search.append(str(raw["note"]))
    return {"name": name, "sampled": raw["sampled"], "certified": raw["certified"],
            "method": raw["method"], "gap": raw["gap"], "reason": raw["reason"],
            "time_s": raw["time_s"], "worst_case": point, "search": "; ".join(search)}
