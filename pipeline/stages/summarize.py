"""A recording's entry in qa/summary.json, from its stage results (counts come from the samples themselves)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pandas as pd

from pipeline.io.store import camera_to_json
from pipeline.io.tables import STATUSES
from pipeline.records import IngestResult, LocateResult
from pipeline.stats import stats_mm


def status_counts(status: pd.Series) -> dict[str, int]:
    """Rows per status, every status of the CONTRACT listed (0 when absent), in its order; one pass over the
    column (six comparisons of a string column cost more than the rest of a recording's summary)."""
    values, counts = np.unique(status.dropna().astype(str).to_numpy(dtype=object), return_counts=True)
    found = dict(zip(values.tolist(), counts.tolist(), strict=True))
    return {s: int(found.get(s, 0)) for s in STATUSES}


def stamp_problems(sync_fig: dict[str, Any], topics: dict[str, str]) -> list[str]:
    """One line per stream whose header stamps had to be repaired (what sync did about it included)."""
    lines = []
    what = {
        "duplicate_stamps": "{n} duplicate header stamps ({fix})",
        "backward_stamps": "{n} header stamps go backwards in log order (ordered by header stamp)",
        "zero_stamps": "{n} zero header stamps ({fix})",
    }
    fixes = {
        "duplicate_stamps": {"color": "each frame keeps its row", "default": "the first logged is used"},
        "zero_stamps": {"color": "kept, they cannot be synced", "default": "those samples are skipped"},
    }
    for key, template in what.items():
        for role, n in sorted(sync_fig.get(key, {}).items()):
            if n:
                fix = fixes.get(key, {}).get(role, fixes.get(key, {}).get("default", ""))
                lines.append(f"topic {topics.get(role, role)} ({role}): " + template.format(n=n, fix=fix))
    return lines


def recording_summary(
    ing: IngestResult,
    samples: pd.DataFrame,
    sync_fig: dict[str, Any],
    located: LocateResult,
    topics: dict[str, str] | None = None,
) -> dict[str, Any]:
    """The recording's entry in qa/summary.json."""
    counts = status_counts(samples["status"])
    topic_lat = {role: ing.latency[role] for role in ("joint_states", "color", "depth") if role in ing.latency}
    accepted = samples["status"] == "accepted"
    camera = None
    if ing.camera is not None:
        camera = {
            **camera_to_json(ing.camera),
            "optical2world": np.asarray(located.optical2world).tolist(),
            "source": located.camera_source,
        }
    return {
        "path": ing.path,
        "format": ing.format,
        "ok": True,
        "error": None,
        "truncated": ing.truncated,
        "inventory": dict(ing.inventory),
        "frames": len(samples),
        "counts": counts,
        "camera": camera,
        "sync": {"latency_ms": topic_lat, **sync_fig},
        "detection": located.figures,
        "online_vs_offline_mm": stats_mm(samples["online_distance_m"].to_numpy(np.float64)),
        "rmse_mm": stats_mm(samples["rmse"].to_numpy(np.float64)),
        "rmse_accepted_mm": stats_mm(samples.loc[accepted, "rmse"].to_numpy(np.float64)),
        "problems": list(ing.problems) + list(located.problems) + stamp_problems(sync_fig, topics or {}),
    }
