"""Report stage: the tuning report (HTML + PDF) of a certificate dict.

``render_report(cert, out_dir, figures)`` writes ``tuning-report.html`` and
``tuning-report.pdf``; :func:`fmt` is the one number format both documents use;
:func:`eps_mu_chart` draws the central chart (certified eps against mu, every theorem).
"""

from .charts import envelope_chart, eps_mu_chart, runs_chart
from .format import fmt
from .render import HTML_NAME, PDF_NAME, render_report
from .view import report_view

__all__ = ["render_report", "report_view", "fmt", "eps_mu_chart", "envelope_chart", "runs_chart",
           "HTML_NAME", "PDF_NAME"]
