"""Reports of runs: tables in the paper's layout, plots, comparisons across runs."""

from .compare import compare_runs, load_run
from .tables import markdown_report

__all__ = ["markdown_report", "compare_runs", "load_run"]
