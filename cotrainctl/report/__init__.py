"""The report of a sweep: matplotlib figures and Markdown / HTML / CSV assembly.

Public entry points (the CLI's ``report`` command calls these):

* :func:`build_report` — every section of one sweep into a folder;
* :func:`headline_tables` — the tables printed to the terminal;
* :func:`compare` — two sweeps side by side.
"""

from cotrainctl.report.build import FORMATS, ReportFiles, build_report, compare, headline_tables

__all__ = ["FORMATS", "ReportFiles", "build_report", "compare", "headline_tables"]
