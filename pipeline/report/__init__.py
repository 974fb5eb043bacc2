"""The dataset QA report: one self-contained HTML file (qa/report.html) read by whoever signs a dataset off.

Inputs are ``samples`` (samples.parquet as a DataFrame), ``summary`` (qa/summary.json), the contact sheet's
evidence per frame, model metrics, evaluation figures, the ``qa:`` thresholds and, when there is one, the
calibration. Frame-level numbers are computed from ``samples``, the single source of truth; anything absent is
shown as "not available", never guessed. The verdict lists every reason with its figure, threshold and the
section to look at. HTML comes from Jinja2 templates in ``pipeline/templates`` (autoescaped).
"""

from pipeline.report.common import NOT_AVAILABLE
from pipeline.report.contact import (
    CONTACT_SHEET_PER_STATUS,
    crop_from_image,
    select_contact_sheet_frames,
    world_to_pixels,
)
from pipeline.report.page import CSP, build_report, write_report
from pipeline.report.qa import QaParams, Reason
from pipeline.report.sections import SECTIONS

__all__ = [
    "CONTACT_SHEET_PER_STATUS",
    "CSP",
    "NOT_AVAILABLE",
    "SECTIONS",
    "QaParams",
    "Reason",
    "build_report",
    "crop_from_image",
    "select_contact_sheet_frames",
    "world_to_pixels",
    "write_report",
]
