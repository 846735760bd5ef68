"""Report stage: the tuning report (HTML + PDF) of a certificate dict.

``render_report(cert, out_dir, figures)`` writes ``tuning-report.html`` and
``tuning-report.pdf``; :func:`fmt` is the one number format both documents use.
"""

from .charts import envelope_chart, runs_chart
from .render import HTML_NAME, PDF_NAME, fmt, render_report, report_view

__all__ = ["render_report", "report_view", "fmt", "envelope_chart", "runs_chart", "HTML_NAME",
           "PDF_NAME"]
