"""Short text and HTML summaries of the objects a user meets: Problem, Bound and Certificate.

``repr`` gives one line; ``_repr_html_`` a small table for notebooks.  Numbers print through the
report's one number format and one gap format (:func:`dob_design.report.format.fmt`,
:func:`~dob_design.report.format.fmt_gap`), so a notebook, the CLI and the report show the
same digits.
"""

from __future__ import annotations

from html import escape

import numpy as np

from .report.format import fmt, fmt_gap

__all__ = ["problem_repr", "problem_html", "bound_repr", "bound_html", "certificate_repr",
           "certificate_html", "gain_text", "CONSTANT_LABELS"]

#: Plain-text names of the constants (CLI tables and reprs).
CONSTANT_LABELS = {"kappa1": "kappa1", "norm_Minv_Mbar": "||M^-1 M_bar||", "kappa2": "kappa2",
                   "kappa3": "kappa3", "delta_eta": "delta_eta", "alpha1": "alpha1",
                   "alpha2": "alpha2"}


def gain_text(a) -> str:
    """A gain matrix in a few characters: ``170 I``, ``diag(1, 2)`` or ``full 3x3``."""
    a = np.asarray(a, dtype=float)
    n = a.shape[0]
    if np.array_equal(a, a[0, 0] * np.eye(n)):
        return f"{fmt(float(a[0, 0]))} I"
    if np.array_equal(a, np.diag(np.diag(a))):
        return "diag(" + ", ".join(fmt(float(v)) for v in np.diag(a)) + ")"
    return f"full {n}x{n}"


def _problem_items(p) -> list[tuple[str, str]]:
    m = p.model
    return [("model", f"{m.name} (n = {m.n}, {len(m.theta_names)} parameters)"),
            ("eps", f"{fmt(p.eps)} rad"), ("Kp", gain_text(p.Kp)), ("Kd", gain_text(p.Kd)),
            ("Gamma", gain_text(p.gamma)), ("observer_init", p.observer_init),
            ("reference", p.reference.name), ("disturbance", p.disturbance.name)]


def problem_repr(p) -> str:
    items = ", ".join(f"{k}={v}" for k, v in _problem_items(p)[1:5])
    return f"Problem({p.name!r}, {p.model.name}, n={p.model.n}, {items})"


def _table(title: str, rows) -> str:
    body = "".join(f"<tr><th style='text-align:left'>{escape(str(k))}</th>"
                   f"<td style='text-align:left'>{escape(str(v))}</td></tr>" for k, v in rows)
    return f"<table><caption style='text-align:left'><b>{escape(title)}</b></caption>" \
           f"{body}</table>"


def problem_html(p) -> str:
    return _table(f"Problem {p.name}", _problem_items(p))


def _certified_text(b) -> str:
    return fmt(b.certified) if b.certified is not None else f"NOT CERTIFIED ({b.reason})"


def bound_repr(b) -> str:
    return (f"Bound({CONSTANT_LABELS.get(b.name, b.name)}, {b.kind}: sampled {fmt(b.sampled)}, "
            f"certified {_certified_text(b)}, gap {fmt_gap(b.gap)})")


def bound_html(b) -> str:
    return _table(f"{CONSTANT_LABELS.get(b.name, b.name)} ({b.kind})",
                  [("sampled", fmt(b.sampled)), ("certified", _certified_text(b)),
                   ("gap", fmt_gap(b.gap)), ("method", b.method)])


def _problem_name(c) -> str:
    return c.problem.name if c.problem is not None else c.source["problem"]["name"]


def certificate_repr(c) -> str:
    mu = "none" if c.mu_star is None else f"{fmt(c.mu_star)} ({c.design.title})"
    return (f"Certificate({c.status.value}, {_problem_name(c)}, eps={fmt(c.eps)}, "
            f"mu*={mu})")


def certificate_html(c) -> str:
    rows = [("status", c.status.value), ("problem", _problem_name(c)), ("eps", fmt(c.eps)),
            ("design", "none" if c.design is None else c.design.title),
            ("mu*", fmt(c.mu_star))]
    rows += [(CONSTANT_LABELS.get(k, k), f"{_certified_text(b)} (sampled {fmt(b.sampled)}, "
                                        f"gap {fmt_gap(b.gap)})")
             for k, b in c.constants.items()]
    rows.append(("verdict", c.verdict))
    return _table("Certificate", rows)
