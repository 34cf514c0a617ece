"""The user-facing layer of mjx-hexa: run reports, the gains export, and what the CLI adds on top."""

from .export import FORMATS, export_gains, gains_document, load_gains, physical_gains
from .report import REPORT_NAME, LiveReport, StudyProgress, render_report, write_report
from .rundir import LearnRun, NotARunError, Study, read_run

__all__ = [n for n in dir() if not n.startswith("_")]
