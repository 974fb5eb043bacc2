"""The ``qa:`` parameters (the thresholds behind the report's verdict) and :class:`Reason`.

The checks (pipeline.report.checks.qa_reasons) return :class:`Reason` records, which name what was measured,
the threshold it broke (with its params key) and the report section to look at, so the verdict reads
"accepted share 62.4 % < 70 % (qa.min_accepted_share): see Status counts" rather than a bare NEEDS ATTENTION.
"""

from __future__ import annotations

from dataclasses import dataclass

# The thresholds are a params section like the others (defaults written once, in pipeline.params).
from pipeline.params import QaParams


@dataclass(frozen=True)
class Reason:
    """One reason the dataset needs attention: what was found, the figure against its threshold, where to look."""

    message: str
    figure: str = ""  # the measured figure, e.g. "62.4 %"
    threshold: str = ""  # e.g. ">= 70 % (qa.min_accepted_share)"
    section: str = ""  # a report section id
    advice: str = ""  # what to do, e.g. "calibrate"


__all__ = ["QaParams", "Reason"]
