"""Exports of a run directory (``armpipe run --out DIR``) for other tools: a LeRobotDataset and a Foxglove MCAP.

Both re-read the color frames from the run's recordings (qa/summary.json keeps their paths). Their heavy
dependencies are imported only when an export runs: ``pip install 'armpipe[export]'`` for Foxglove and PyAV,
``bash scripts/install_lerobot.sh`` for LeRobot.
"""

from pipeline.exporters._run import ExportError, Run, load_run

__all__ = ["ExportError", "Run", "load_run"]
