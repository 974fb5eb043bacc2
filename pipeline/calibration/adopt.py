"""What a run takes from a calibration, and what it keeps at nominal and why (docs/calibration.md).

A fit is used only where the batch supports it: the held-out trajectories (never fitted) must be numerous
enough to judge it and fit better than the nominal references, and the fitted parameters must be
well-conditioned. Otherwise the run falls back to the nominal references for what could not be estimated
(the arm alone, or the arm, the camera and the clock offsets) and says which and why in one line. The
automatic gate (``gate.allow_rmse: auto``) is derived here from the held-out residuals.
"""

from __future__ import annotations

import json
import logging
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from pipeline.params import NOMINAL_ALLOW_RMSE_M, RESIDUAL_GATE_FLOOR_M

log = logging.getLogger(__name__)

# gate.allow_rmse auto = max(AUTO_GATE_SIGMAS * sigma, AUTO_GATE_P95_FACTOR * p95, AUTO_GATE_FLOOR_M), at most the
# nominal 25 mm; sigma is the robust scale (1.4826 x median |component|) of the held-out residuals after
# calibration, p95 the larger 95th percentile of the gate's RMSE on the held-out and on the fitted frames, each
# frame's taken as the running median over its 9 neighbours (fit.py: _local_rmse_mm): a servo that sits off its
# reading for a whole dwell puts good frames 5-6 mm off the model, beyond 5 sigma of the rest, while a wrong
# detection, alone among its neighbours, does not widen it (the neighbour check rejects it)
AUTO_GATE_SIGMAS = 5.0
AUTO_GATE_P95_FACTOR = 2.6  # = 1.5 x sqrt(3): 1.5 x the p95 of the residual distance
AUTO_GATE_FLOOR_M = RESIDUAL_GATE_FLOOR_M
MIN_HOLDOUT_FRAMES = 20  # fewer held-out frames: the fit cannot be judged, so it is not used
MAX_CONDITION_FITTED = 1e6  # the fitted parameters' condition number (scaled Jacobian) above this: ill-conditioned
# held-out residual median above GENERALISE_RATIO x the fitted frames' + GENERALISE_SLACK_MM: an overfit
GENERALISE_RATIO = 3.0
GENERALISE_SLACK_MM = 0.5
# ... is still used when its held-out median is at most this share of the nominal references' on the same frames:
# under the simulator's default physics (servos sitting off their readings per dwell, gravity sag) a 20 s session's
# fit misses its held-out trajectories by 2.5-16 mm against 35-54 mm for nominal (ratios 0.07-0.37) and its labels
# are 0.8-3.4 mm from the LED against 4.6-11 mm at nominal; a static or tiny session (15-20 mm against 30) is not
OVERFIT_MIN_GAIN = 0.5
KINEMATIC_GROUPS = ("joint_offset", "a", "alpha", "d", "tool")
# The detected LED spanning less than this share of the nominal arm's FK over the batch: the detections do not
# follow the arm (a static light taken for the LED: tests/foreign_scenes.py's LED-off session was otherwise
# "calibrated" by shrinking the upper arm and forearm until FK stayed on a glint, and every frame was accepted)
MIN_DETECTION_SPREAD = 0.5


def _mm(value: Any) -> str:
    return "n/a" if value is None else f"{float(value):.2f} mm"


def rejection(fit: Mapping[str, Any]) -> str | None:
    """Why a fit (calibration_to_dict's content) must not be used, or None when it may."""
    hold = fit.get("holdout") or {}
    n_hold = int((hold.get("after") or {}).get("frames", 0) or 0)
    if n_hold < MIN_HOLDOUT_FRAMES:
        return (
            f"only {n_hold} held-out frames to validate it ({MIN_HOLDOUT_FRAMES} needed): "
            "record longer sessions (20 s or more) with several moves"
        )
    cond = float((fit.get("observability") or {}).get("condition_number_fitted", 0.0) or 0.0)
    if not cond < MAX_CONDITION_FITTED:
        return (
            f"the fit is ill-conditioned (condition number {cond:.3g} > {MAX_CONDITION_FITTED:.0e}): "
            "record moves of every joint over more of its range"
        )
    fitted = ((fit.get("fitted") or {}).get("after") or {}).get("distance_mm", {}).get("median")
    held = (hold.get("after") or {}).get("distance_mm", {}).get("median")
    before = (hold.get("before") or {}).get("distance_mm", {}).get("median")
    after = held
    overfit = (
        fitted is not None and held is not None and float(held) > GENERALISE_RATIO * float(fitted) + GENERALISE_SLACK_MM
    )
    if overfit and (before is None or float(held) > OVERFIT_MIN_GAIN * float(before)):
        return (
            f"it does not generalise (held-out residual median {_mm(held)} against {_mm(fitted)} on the fitted "
            f"frames, nominal {_mm(before)}: too little motion or spread): record moves over more of the workspace"
        )
    if before is None or after is None or not float(after) < float(before):
        return (
            f"its held-out residual median {_mm(after)} is no better than nominal {_mm(before)}: "
            "check the detections in qa/report.html or record more motion"
        )
    return None


def static_detections(spread: tuple[float, float] | None) -> str | None:
    """The fallback line when the detections do not follow the arm (fit.detection_spread: the detected LED's
    spread against the nominal FK's), else None."""
    if spread is None or spread[1] <= 0.0 or spread[0] >= MIN_DETECTION_SPREAD * spread[1]:
        return None
    return (
        f"calibration not used: the detections do not follow the arm (the LED they found spans "
        f"{spread[0] * 1000:.0f} mm where the arm's FK spans {spread[1] * 1000:.0f} mm); check them in "
        "qa/report.html (a static light taken for the LED?)"
    )


def auto_gate(fit: Mapping[str, Any], arm_calibrated: bool) -> dict[str, Any]:
    """``gate.allow_rmse: auto``: the rule, its inputs and the threshold (metres)."""
    if not arm_calibrated:
        return {
            "allow_rmse_m": NOMINAL_ALLOW_RMSE_M,
            "rule": f"nominal arm: the CONTRACT's {NOMINAL_ALLOW_RMSE_M * 1000:g} mm",
        }
    held = (fit.get("holdout") or {}).get("after") or {}
    sigma_mm = float(held.get("robust_sigma_mm", 0.0) or 0.0)
    fitted = (fit.get("fitted") or {}).get("after") or {}
    p95_mm = max(float((s.get("gate_rmse_local_mm") or {}).get("p95", 0.0) or 0.0) for s in (held, fitted))
    value = min(
        max(AUTO_GATE_SIGMAS * sigma_mm / 1000.0, AUTO_GATE_P95_FACTOR * p95_mm / 1000.0, AUTO_GATE_FLOOR_M),
        NOMINAL_ALLOW_RMSE_M,
    )
    return {
        "allow_rmse_m": value,
        "rule": (
            f"max({AUTO_GATE_SIGMAS:g} x robust sigma of the held-out residuals ({sigma_mm:.3f} mm), "
            f"{AUTO_GATE_P95_FACTOR:g} x the p95 of the held-out and fitted frames' RMSE, a 9-frame running median "
            f"({p95_mm:.3f} mm), "
            f"{AUTO_GATE_FLOOR_M * 1000:g} mm), at most {NOMINAL_ALLOW_RMSE_M * 1000:g} mm"
        ),
        "robust_sigma_m": sigma_mm / 1000.0,
        "sigmas": AUTO_GATE_SIGMAS,
        "p95_rmse_m": p95_mm / 1000.0,
        "p95_factor": AUTO_GATE_P95_FACTOR,
        "floor_m": AUTO_GATE_FLOOR_M,
    }


def adoption(
    fit: Mapping[str, Any] | None,
    groups: Sequence[str],
    recordings: Sequence[str],
    rejected: Sequence[str],
) -> dict[str, Any]:
    """What the run uses: ``fit`` (calibration_to_dict's content) fitted with ``groups``, or None (nothing
    usable); ``rejected``: one line per attempt that was not used."""
    fallbacks = list(rejected)
    treatments = {p["name"]: p["treatment"] for p in (fit or {}).get("parameters", [])}
    camera = fit is not None and "camera" in groups
    arm = fit is not None and any(g in groups for g in KINEMATIC_GROUPS)
    offsets: dict[str, str] = {}
    for rec in recordings:
        treatment = treatments.get(f"time_offset.{rec}", "fixed (not fitted)")
        offsets[rec] = "calibrated" if fit is not None and treatment == "fitted" else "nominal"
        if fit is not None and treatment.startswith("fixed (too little motion"):
            why = treatment[len("fixed (") : -1]
            kept = float((fit.get("camera_time_offset_s") or {}).get(rec, 0.0)) * 1000.0
            fallbacks.append(
                f"{rec}: camera time offset kept at {kept:+.1f} ms ({why} with the LED at >= 2 cm/s, "
                "calibrate.min_moving_frames needed): record the arm moving"
            )
    if fit is not None and not camera:
        fallbacks.append("camera pose kept from /tf_static (or params): not fitted")
    if camera and arm and all(v == "calibrated" for v in offsets.values()):
        status = "calibrated"
    elif camera or arm or any(v == "calibrated" for v in offsets.values()):
        status = "partly calibrated"
    else:
        status = "nominal"
    gate = auto_gate(fit or {}, arm)
    return {
        "status": status,
        "camera": "calibrated" if camera else "nominal",
        "arm": "calibrated" if arm else "nominal",
        "time_offsets": offsets,
        "fallbacks": fallbacks,
        "gate": gate,
    }


def _numbered_gate(gate: Any, adopted: Mapping[str, Any]) -> dict[str, Any]:
    """The gate a number for ``gate.allow_rmse`` gives (pipeline.params.allow_rmse_m): against the calibrated arm
    with ``gate.bound_by_residuals``, the tighter of the number and the automatic bound."""
    from pipeline.params import allow_rmse_m

    number = float(gate.allow_rmse)
    auto = adopted.get("gate") or {}
    auto_m = auto.get("allow_rmse_m") if adopted.get("arm") == "calibrated" else None
    value = allow_rmse_m(gate, auto_m)
    if auto_m is None or not gate.bound_by_residuals:
        return {"allow_rmse_m": number, "rule": "gate.allow_rmse (a number)"}
    return {
        **auto,
        "allow_rmse_m": value,
        "rule": (
            f"the tighter of gate.allow_rmse ({number * 1000:g} mm) and the residuals' bound "
            f"({float(auto_m) * 1000:.2f} mm: {auto.get('rule', 'auto')}); gate.bound_by_residuals"
        ),
    }


def summary_block(cal: Mapping[str, Any], params: Any = None) -> dict[str, Any]:
    """qa/summary.json's ``calibration``: what was used, before/after per axis on the held-out trajectories,
    the time offsets, what stayed nominal and why, and whether the labels are fit to train on. ``params``
    (pipeline.params.Params): a switch pinned there (camera.source, sync.camera_time_offset_s, gate.model)
    overrides what the calibration offered."""
    adopted = dict(cal.get("adopted") or {})
    if params is not None:
        if params.camera.source != "calibrated":
            adopted["camera"] = f"{params.camera.source} (camera.source)"
        if params.sync.camera_time_offset_s != "calibrated":
            adopted["time_offsets"] = {k: "sync.camera_time_offset_s" for k in adopted.get("time_offsets", {})}
        if params.gate.model != "calibrated" and adopted.get("arm") == "calibrated":
            adopted["arm"] = "nominal (gate.model)"
            adopted["gate"] = auto_gate({}, False)
        if not isinstance(params.gate.allow_rmse, str):
            adopted["gate"] = _numbered_gate(params.gate, adopted)
    hold = cal.get("holdout") or {}

    def axes(stats: Mapping[str, Any]) -> dict[str, Any]:
        per_axis = stats.get("per_axis_mm") or {}
        return {
            "frames": int(stats.get("frames", 0) or 0),
            "per_axis_mm": {a: {k: per_axis[a].get(k) for k in ("mean", "std")} for a in per_axis},
            "distance_median_mm": (stats.get("distance_mm") or {}).get("median"),
        }

    before, after = axes(hold.get("before") or {}), axes(hold.get("after") or {})
    status = adopted.get("status", "nominal")
    fallbacks = list(adopted.get("fallbacks") or [])
    if adopted.get("arm") == "calibrated":
        fit_ok, fit_why = True, f"labels from the calibrated arm (held-out median {_mm(after['distance_median_mm'])})"
    else:
        fit_ok = False
        fit_why = "labels from the nominal arm, not validated against the camera: " + (
            fallbacks[0] if fallbacks else "no calibration"
        )
    line = f"calibration: {status}"
    if adopted.get("arm") == "calibrated":
        line += (
            f" (held-out residual median {_mm(before['distance_median_mm'])} -> {_mm(after['distance_median_mm'])}, "
            f"gate {float(adopted['gate']['allow_rmse_m']) * 1000:.2f} mm)"
        )
    if fallbacks:
        line += "; " + "; ".join(fallbacks)
    moves = _camera_moves_block(cal.get("camera_moves"))
    if moves:
        line += "; " + "; ".join(moves["lines"])
    return {
        "status": status,
        "camera": adopted.get("camera", "nominal"),
        "arm": adopted.get("arm", "nominal"),
        "time_offsets": adopted.get("time_offsets", {}),
        "camera_time_offset_s": dict(cal.get("camera_time_offset_s") or {}),
        "world_to_camera_link": cal.get("world_to_camera_link"),
        "fallbacks": fallbacks,
        "gate": adopted.get("gate", {}),
        "holdout_before": before,
        "holdout_after": after,
        "fit_to_train": {"ok": fit_ok, "why": fit_why},
        "line": line,
        **({"camera_moves": moves} if moves else {}),
    }


def _camera_moves_block(moves: Any) -> dict[str, Any]:
    """The summary's ``camera_moves`` (calibration.json's, pipeline/calibration/moves.py): each move's recording,
    time and size, each segment's span and pose, and one line per move; {} when the camera did not move."""
    if not isinstance(moves, Mapping) or not moves.get("moves"):
        return {}
    keys = ("recording", "time_s", "stamp_ns", "shift_mm", "step_mm", "step_deg", "statistic", "threshold", "kind")
    lines = [
        f"camera moved in {m['recording']} at {m['time_s']:.2f} s (LED shift {m['shift_mm']:.1f} mm, pose step "
        f"{m['step_mm']:.1f} mm / {m['step_deg']:.2f} deg): a camera pose per segment (the gate's with camera.source "
        "calibrated)"
        for m in moves["moves"]
    ]
    return {
        "moves": [{k: m.get(k) for k in keys} for m in moves["moves"]],
        "segments": list(moves.get("segments") or []),
        "lines": lines,
    }


def summary_from_dir(calibration_dir: Path, params: Any = None) -> dict[str, Any] | None:
    """:func:`summary_block` of ``calibration_dir/calibration.json`` (None without one)."""
    path = Path(calibration_dir) / "calibration.json"
    if not path.is_file():
        return None
    cal = json.loads(path.read_text(encoding="utf-8"))
    return summary_block(cal, params) if isinstance(cal, dict) and "adopted" in cal else None


def add_summary(summary: Any, calibration_dir: Path, params: Any = None) -> Any:
    """The batch summary (pipeline.io.summary.BatchSummary) with its ``calibration`` from ``calibration_dir``
    (both `armpipe run` and the DVC report stage); each fallback is logged (the console prints the block's
    line after the run's table)."""
    import dataclasses

    block = summary_from_dir(calibration_dir, params)
    if block is None:
        return summary
    for line in block["fallbacks"]:
        log.info("calibration: %s", line)
    return dataclasses.replace(summary, calibration=block)


__all__ = ["add_summary", "adoption", "auto_gate", "rejection", "summary_block", "summary_from_dir"]
