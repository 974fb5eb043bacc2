"""Calibration from the recordings: camera extrinsics, camera-to-joint time offsets and the arm's DH.

Why: the gate compares the camera's LED with FK of a *nominal* robot seen through a *launch-file*
camera pose at joints interpolated at a *late* header stamp. All three are wrong in a real lab, so the
gate measures the miscalibration instead of the detection. This module estimates them from the frames
the pipeline already has (an LED found, valid depth, joints) by robust nonlinear least squares.

Model (one observation per frame ``i`` of recording ``r``)::

    p_optical_i = optical2world^-1 . base2world . links(q_r(stamp_i - offset_r); DH) . tool

- ``optical2world`` is the camera pose being fitted (6 dof, a right perturbation of the initial pose);
  the observation is the pipeline's camera-derived LED mapped back through the pose it used, i.e. the
  LED in the optical frame as the depth camera measured it;
- ``offset_r`` (s): header stamp = sense time + offset, so the joints of a frame are the raw joint
  samples linearly interpolated at ``stamp - offset``;
- DH: per joint ``offset`` (zero offset), ``a``, ``alpha``, ``d`` and the tool (LED) translation.

Residuals are ``predicted - observed`` (m, optical frame) under a robust loss (``soft_l1`` by default,
scale ``f_scale_m``): a wrong detection costs about linearly, so a few percent of outliers do not pull
the fit. Parameters that no data can separate (joint 1's zero offset and ``d1`` against the camera
pose, ``d`` of parallel joints, the base against the camera, ``d6``/``offset6`` against the tool, ...)
are found from the data by a pivoted QR of the scaled Jacobian (with the camera and the time offsets
projected out first, so the camera is always the one kept) and fixed at their nominal values; the rest
carry a weak Gaussian prior towards nominal (``prior_length_m``, ``prior_angle_rad``) so a nearly
unobservable direction stays near nominal instead of wandering. Standard deviations come from the
Gauss-Newton covariance at the solution. The Jacobian is analytic (one FK pass gives every joint frame),
so 10k frames calibrate in a few seconds.

Validation: frames of held-out trajectories (a seeded, status-independent choice of whole trajectories)
are never fitted; per-axis residuals and RMSE before (nominal robot, initial pose, initial offsets) and
after are reported on them.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import logging
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import yaml
from numpy.typing import NDArray

from pipeline.calibration.adopt import MIN_HOLDOUT_FRAMES
from pipeline.errors import ConfigError, DataError
from pipeline.geometry.kinematics import link_transforms
from pipeline.geometry.robot import N_JOINTS, Robot, load_robot, robot_from_dict
from pipeline.geometry.transforms import (
    FloatArray,
    invert_transform,
    optical2link_transform,
    rpy_from_matrix,
    skew,
    transform_from_xyz_rpy,
)
from pipeline.io.atomic import write_json_atomic, write_text_atomic
from pipeline.io.frame import as_frame, notnull
from pipeline.io.tables import CAMERA_COLUMNS
from pipeline.params import CalibrateParams, SplitParams
from pipeline.split.groups import unique_in_order
from pipeline.split.trajectories import stable_unit
from pipeline.stats import stats_of

CALIBRATION_DIR = "calibration"
ROBOT_FILE = "robot.yaml"
JSON_FILE = "calibration.json"
log = logging.getLogger(__name__)

FORMAT_VERSION = 1
DH_FIELDS = ("offset", "a", "alpha", "d")  # order of the per-joint kinematic parameters
_DH_COLUMN = {"a": 0, "alpha": 1, "d": 2, "offset": 3}  # column in Robot.dh_table()
_GROUP_OF_FIELD = {"offset": "joint_offset", "a": "a", "alpha": "alpha", "d": "d"}
CAMERA_NAMES = ("camera.rx", "camera.ry", "camera.rz", "camera.tx", "camera.ty", "camera.tz")
BASE_NAMES = ("base.x", "base.y", "base.z", "base.rx", "base.ry", "base.rz")
TOOL_NAMES = ("tool.x", "tool.y", "tool.z")
# Statuses whose frames carry an LED, valid depth and joints (the calibration's point is to use
# rmse_above_gate frames too: most are good detections on a mis-modelled arm).
USABLE_STATUSES = ("rmse_above_gate", "accepted")
# Typical parameter magnitudes (for the Jacobian's scaling, SVD and QR): 1 cm, 10 mrad, 10 ms.
_TYPICAL = {"length": 0.01, "angle": 0.01, "time": 0.01}
# A QR diagonal below this share of the largest marks a parameter the data cannot separate.
UNOBSERVABLE_RTOL = 1e-6
# Frames the trust-region iterations run on before the polish on all fitted frames.
SOLVE_SAMPLE_FRAMES = 1500
POLISH_NFEV = 6
# Frames per block when the Jacobian is evaluated: its temporaries (the link frames, d/dx in the world; about
# 6 kB a frame) then stay a few MB whatever the batch's length. Every frame's derivatives are the same
# arithmetic in a block as in one pass, so the fit does not change by a bit.
JACOBIAN_BLOCK_FRAMES = 1024
# Frames of pseudo-trajectories when no trajectory ids are given.
BLOCK_S = 2.0


# ---------------------------------------------------------------------------------------------- params


# ---------------------------------------------------------------------------------------------- inputs


@dataclass(frozen=True)
class RecordingObservations:
    """One recording's LED observations and raw joint samples.

    ``led_world_m`` is the camera-derived LED in the world as the pipeline computed it (NaN rows: no
    LED / depth), through ``optical2world``; optical-frame points are recovered with its inverse.
    ``joints`` are the raw joint samples in chain order at ``joint_stamp_ns`` (sorted).
    ``usable`` (optional) marks frames allowed in the fit (e.g. by status); NaN rows are never used.
    ``weight`` (optional) multiplies each frame's residual (``dwells.calibrate_weights``: 1 / its dwell's
    measured spread, relative; pipeline.split.dwells.frame_weights); None: every frame weighs 1.
    """

    recording: str
    frame_stamp_ns: NDArray[np.int64] = field(repr=False)
    led_world_m: FloatArray = field(repr=False)
    optical2world: FloatArray = field(repr=False)
    joint_stamp_ns: NDArray[np.int64] = field(repr=False)
    joints: FloatArray = field(repr=False)
    trajectory_id: NDArray[np.int64] | None = field(default=None, repr=False)
    usable: NDArray[np.bool_] | None = field(default=None, repr=False)
    weight: FloatArray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        n = len(self.frame_stamp_ns)
        problems = []
        if np.shape(self.led_world_m) != (n, 3):
            problems.append(f"led_world_m must have shape [{n}, 3], got {np.shape(self.led_world_m)}")
        if np.shape(self.optical2world) != (4, 4):
            problems.append("optical2world must be a 4x4 transform")
        m = len(self.joint_stamp_ns)
        if np.shape(self.joints) != (m, N_JOINTS):
            problems.append(f"joints must have shape [{m}, {N_JOINTS}], got {np.shape(self.joints)}")
        elif m < 2:
            problems.append("needs at least two joint samples")
        elif np.any(np.diff(np.asarray(self.joint_stamp_ns)) < 0):
            problems.append("joint_stamp_ns must be sorted")
        elif not np.isfinite(np.asarray(self.joints, dtype=np.float64)).all():
            problems.append("joints must be finite (drop samples without positions)")
        for name in ("trajectory_id", "usable", "weight"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                problems.append(f"{name} must have one entry per frame ({n})")
        if problems:
            raise DataError(f"calibration input for recording {self.recording!r}: " + "; ".join(problems))

    @property
    def led_optical_m(self) -> FloatArray:
        """The LED in the optical frame the pipeline's depth measured it in [N, 3]."""
        w2o = invert_transform(np.asarray(self.optical2world, dtype=np.float64))
        return np.asarray(self.led_world_m, dtype=np.float64) @ w2o[:3, :3].T + w2o[:3, 3]


def observations_from_samples(
    samples: Any,
    joint_streams: Mapping[str, tuple[np.ndarray, np.ndarray]],
    optical2world: Mapping[str, np.ndarray] | np.ndarray,
    split: SplitParams | None = None,
    weights: np.ndarray | None = None,
) -> tuple[RecordingObservations, ...]:
    """Observations per recording from a samples table (schemas/samples.yaml) plus raw joints.

    ``joint_streams``: recording -> (stamp_ns [M], joints [M, 6] chain order). ``optical2world``: one
    4x4 for all recordings or recording -> 4x4 (the pose the samples' depth_3D_* were computed with).
    Frames with status ``rmse_above_gate`` or ``accepted`` and finite depth_3D_* are usable (status
    only filters detections; the hold-out never looks at it). ``trajectory_id`` comes from the table,
    else from pipeline.split.trajectories.assign_trajectories when ``split`` is given, else 2 s blocks.
    ``weights``: one residual weight per row of ``samples`` (None: all 1; see RecordingObservations.weight).
    """
    samples = as_frame(samples)  # a Frame (a user's DataFrame taken column by column)
    needed = ("recording", "stamp_ns", "status", *CAMERA_COLUMNS)
    missing = [c for c in needed if c not in samples.columns]
    if missing:
        raise DataError(f"samples lack columns {missing} needed for calibration")
    trajectory = None
    if "trajectory_id" in samples.columns and notnull(samples["trajectory_id"]).all():
        trajectory = np.asarray(np.ma.getdata(samples["trajectory_id"]), dtype=np.int64)
    elif split is not None:
        from pipeline.split.trajectories import assign_trajectories

        trajectory = np.asarray(assign_trajectories(samples, split), dtype=np.int64)
    out = []
    recordings = np.array([str(r) for r in np.asarray(samples["recording"], dtype=object).tolist()], dtype=object)
    for recording in unique_in_order(recordings):
        if recording not in joint_streams:
            raise DataError(f"no raw joint samples given for recording {recording!r}")
        rows = np.flatnonzero(recordings == recording)
        rows = rows[np.argsort(np.asarray(samples["stamp_ns"], dtype=np.int64)[rows], kind="stable")]
        part = samples.take(rows)
        pose = optical2world[recording] if isinstance(optical2world, Mapping) else optical2world
        stamps, joints = joint_streams[recording]
        order = np.argsort(np.asarray(stamps, dtype=np.int64), kind="stable")
        out.append(
            RecordingObservations(
                recording=str(recording),
                frame_stamp_ns=np.asarray(part["stamp_ns"], dtype=np.int64),
                led_world_m=part.values(CAMERA_COLUMNS, np.float64),
                optical2world=np.asarray(pose, dtype=np.float64),
                joint_stamp_ns=np.asarray(stamps, dtype=np.int64)[order],
                joints=np.asarray(joints, dtype=np.float64)[order],
                trajectory_id=trajectory[rows] if trajectory is not None else None,
                usable=np.isin(np.asarray(part["status"], dtype=object), np.asarray(USABLE_STATUSES, dtype=object)),
                weight=np.asarray(weights, dtype=np.float64)[rows] if weights is not None else None,
            )
        )
    return tuple(out)


# ---------------------------------------------------------------------------------------------- results


@dataclass(frozen=True)
class ParameterEstimate:
    """One parameter: nominal and estimated value with its std (0 when fixed) and how it was treated."""

    name: str
    nominal: float
    value: float
    std: float
    treatment: str  # fitted | fixed (unobservable) | fixed (not fitted) | fixed (too little motion)
    unit: str


@dataclass(frozen=True)
class Calibration:
    """What a calibration found. ``robot`` is the calibrated arm; ``camera_link2world`` the fitted pose."""

    robot: Robot
    camera_link2world: FloatArray = field(repr=False)
    camera_link2world_initial: FloatArray = field(repr=False)
    camera_time_offset_s: Mapping[str, float] = field(default_factory=dict)
    parameters: tuple[ParameterEstimate, ...] = ()
    observability: Mapping[str, Any] = field(default_factory=dict, repr=False)
    holdout: Mapping[str, Any] = field(default_factory=dict, repr=False)
    fitted: Mapping[str, Any] = field(default_factory=dict, repr=False)
    offset_curves: Mapping[str, Any] = field(default_factory=dict, repr=False)
    fit: Mapping[str, Any] = field(default_factory=dict, repr=False)
    data_hash: str = ""
    nominal_robot: str = ""
    adopted: Mapping[str, Any] = field(default_factory=dict, repr=False)  # what a run uses (calibration/adopt.py)
    # pipeline.calibration.moves.CameraMoves when the camera moved (one pose per segment), else None
    camera_moves: Any = field(default=None, repr=False)

    @property
    def optical2world(self) -> FloatArray:
        return self.camera_link2world @ optical2link_transform()

    def parameter(self, name: str) -> ParameterEstimate:
        for p in self.parameters:
            if p.name == name:
                return p
        raise KeyError(name)

    def world_to_camera_link(self) -> dict[str, list[float]]:
        """``{xyz, rpy}`` of camera_link in the world: params' ``camera.world_to_camera_link`` convention."""
        return _pose_dict(self.camera_link2world)


def _pose_dict(t: FloatArray) -> dict[str, list[float]]:
    return {"xyz": [float(v) for v in t[:3, 3]], "rpy": [float(v) for v in rpy_from_matrix(t[:3, :3])]}


# ---------------------------------------------------------------------------------------------- the model


@dataclass
class _Layout:
    """Names, nominal values, units and typical sizes of the candidate parameters, in vector order."""

    names: list[str]
    nominal: FloatArray
    units: list[str]
    typical: FloatArray
    n_recordings: int

    @property
    def camera(self) -> slice:
        return slice(0, 6)

    @property
    def kinematic(self) -> slice:
        return slice(6, 6 + 4 * N_JOINTS + 3 + 6)

    @property
    def time(self) -> slice:
        return slice(self.kinematic.stop, self.kinematic.stop + self.n_recordings)


def _layout(robot: Robot, recordings: Sequence[str], initial_offsets: FloatArray) -> _Layout:
    dh = robot.dh_table()
    names, nominal, units, typical = [], [], [], []

    def add(name: str, value: float, unit: str, kind: str) -> None:
        names.append(name)
        nominal.append(value)
        units.append(unit)
        typical.append(_TYPICAL[kind])

    for name in CAMERA_NAMES:
        add(name, 0.0, "rad" if name[-2] == "r" else "m", "angle" if name[-2] == "r" else "length")
    for j in range(N_JOINTS):
        for fld in DH_FIELDS:
            angle = fld in ("offset", "alpha")
            add(
                f"{robot.joints[j].name}.{fld}",
                float(dh[j, _DH_COLUMN[fld]]),
                "rad" if angle else "m",
                "angle" if angle else "length",
            )
    for i, name in enumerate(TOOL_NAMES):
        add(name, float(robot.tool2flange[i, 3]), "m", "length")
    for name in BASE_NAMES:
        angle = name[-2] == "r"
        add(name, 0.0, "rad" if angle else "m", "angle" if angle else "length")
    for rec, off in zip(recordings, initial_offsets, strict=True):
        add(f"time_offset.{rec}", float(off), "s", "time")
    return _Layout(names, np.array(nominal), units, np.array(typical), len(recordings))


def _right_jacobian_so3(omega: FloatArray) -> FloatArray:
    theta = float(np.linalg.norm(omega))
    k = skew(omega)
    if theta < 1e-8:
        return np.eye(3) - 0.5 * k
    return np.eye(3) - (1 - math.cos(theta)) / theta**2 * k + (theta - math.sin(theta)) / theta**3 * (k @ k)


class _Problem:
    """Frames to fit (or score), the raw joint streams, and the model with its analytic Jacobian."""

    def __init__(
        self,
        robot: Robot,
        obs: Sequence[RecordingObservations],
        masks: Sequence[NDArray[np.bool_]],
        optical2world_initial: FloatArray,
    ) -> None:
        self.robot = robot
        self.o2w0 = optical2world_initial
        self.w2o0 = invert_transform(optical2world_initial)
        self.streams = []
        obs_opt, rec_index, t_query, weight = [], [], [], []
        for r, (o, mask) in enumerate(zip(obs, masks, strict=True)):
            ones = np.ones(int(mask.sum()))
            weight.append(np.asarray(o.weight, dtype=np.float64)[mask] if o.weight is not None else ones)
            t0 = int(o.joint_stamp_ns[0])
            self.streams.append(((o.joint_stamp_ns - t0) * 1e-9, np.asarray(o.joints, dtype=np.float64)))
            obs_opt.append(o.led_optical_m[mask])
            t_query.append((o.frame_stamp_ns[mask] - t0) * 1e-9)
            rec_index.append(np.full(int(mask.sum()), r))
        self.obs = np.concatenate(obs_opt) if obs_opt else np.zeros((0, 3))
        self.t = np.concatenate(t_query) if t_query else np.zeros(0)
        self.rec = np.concatenate(rec_index).astype(np.int64) if rec_index else np.zeros(0, np.int64)
        self.w = np.concatenate(weight) if weight else np.zeros(0)  # residual weight per frame (fit only)
        self.n = len(self.obs)

    def joints(self, offsets: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Joints [N, 6] at stamp - offset (linear interpolation) and their rates [N, 6] (rad/s)."""
        q = np.empty((self.n, N_JOINTS))
        qd = np.empty((self.n, N_JOINTS))
        for r, (ts, js) in enumerate(self.streams):
            sel = self.rec == r
            tq = self.t[sel] - offsets[r]
            k = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 2)
            span = ts[k + 1] - ts[k]
            slope = (js[k + 1] - js[k]) / np.where(span > 0, span, 1.0)[:, None]
            q[sel] = js[k] + slope * (tq - ts[k])[:, None]
            qd[sel] = slope
        return q, qd

    def predict(self, x: FloatArray, layout: _Layout, jacobian: bool = False) -> tuple[FloatArray, FloatArray | None]:
        """Predicted LED [N, 3] in the (fitted) optical frame and, optionally, d/dx [N, 3, P] (all params),
        the Jacobian evaluated JACOBIAN_BLOCK_FRAMES frames at a time."""
        if not jacobian or self.n <= JACOBIAN_BLOCK_FRAMES:
            return self._predict(x, layout, jacobian)
        pred = np.empty((self.n, 3))
        jac = np.empty((self.n, 3, len(x)))
        for start in range(0, self.n, JACOBIAN_BLOCK_FRAMES):
            part = slice(start, min(start + JACOBIAN_BLOCK_FRAMES, self.n))
            pred[part], jac[part] = _subproblem(self, part)._predict(x, layout, True)
        return pred, jac

    def _predict(self, x: FloatArray, layout: _Layout, jacobian: bool) -> tuple[FloatArray, FloatArray | None]:
        from scipy.spatial.transform import Rotation  # here, not at the top: a run that fits nothing never pays scipy

        kin = x[layout.kinematic]
        dh = np.zeros((N_JOINTS, 4))
        per_joint = kin[: 4 * N_JOINTS].reshape(N_JOINTS, 4)
        for k, fld in enumerate(DH_FIELDS):
            dh[:, _DH_COLUMN[fld]] = per_joint[:, k]
        tool = kin[4 * N_JOINTS : 4 * N_JOINTS + 3]
        base_delta = kin[4 * N_JOINTS + 3 :]
        base = self.robot.base2world.copy()
        base[:3, 3] += base_delta[:3]
        base[:3, :3] = Rotation.from_rotvec(base_delta[3:]).as_matrix() @ base[:3, :3]
        offsets = x[layout.time]
        q, qd = self.joints(offsets)
        links = link_transforms(dh, q)
        n = self.n
        acc = np.broadcast_to(base, (n, 4, 4))
        ca, sa = np.cos(dh[:, 1]), np.sin(dh[:, 1])
        if not jacobian:  # the fast path: the chain only
            for i in range(N_JOINTS):
                acc = acc @ links[:, i]
        else:
            pre = np.empty((n, N_JOINTS, 4, 4))  # frame before link i's RotX TransX
            axis_frame = np.empty((n, N_JOINTS, 4, 4))  # frame of joint i's rotation (after RotX TransX)
            for i in range(N_JOINTS):
                pre[:, i] = acc
                fixed = np.eye(4)
                fixed[1, 1], fixed[1, 2], fixed[2, 1], fixed[2, 2] = ca[i], -sa[i], sa[i], ca[i]
                fixed[0, 3] = dh[i, 0]
                axis_frame[:, i] = acc @ fixed
                acc = acc @ links[:, i]
        led_w = acc[:, :3, :3] @ tool + acc[:, :3, 3]
        cam_rot = Rotation.from_rotvec(x[0:3]).as_matrix()
        cam_t = x[3:6]
        u = led_w @ self.w2o0[:3, :3].T + self.w2o0[:3, 3]  # in the initial optical frame
        w = u - cam_t
        pred = w @ cam_rot  # R^T w, row-wise
        if not jacobian:
            return pred, None
        p = len(x)
        jac_w = np.zeros((n, 3, p))  # d led_world / d param (kinematic and time), world frame
        ks = layout.kinematic.start
        x_axis, z_axis = pre[:, :, :3, 0], axis_frame[:, :, :3, 2]
        o_pre, o_axis = pre[:, :, :3, 3], axis_frame[:, :, :3, 3]
        lever_axis = led_w[:, None, :] - o_axis
        joint_cols = np.cross(z_axis, lever_axis)  # [N, 6, 3] d led / d theta_i
        for i in range(N_JOINTS):
            col = ks + 4 * i
            jac_w[:, :, col + 0] = joint_cols[:, i]  # offset
            jac_w[:, :, col + 1] = x_axis[:, i]  # a
            jac_w[:, :, col + 2] = np.cross(x_axis[:, i], led_w - o_pre[:, i])  # alpha
            jac_w[:, :, col + 3] = z_axis[:, i]  # d
        tcol = ks + 4 * N_JOINTS
        jac_w[:, :, tcol : tcol + 3] = acc[:, :3, :3]
        bcol = tcol + 3
        jac_w[:, :, bcol : bcol + 3] = np.eye(3)
        jac_w[:, :, bcol + 3 : bcol + 6] = -skew(led_w - base[:3, 3])
        dled_dt = -np.einsum("nij,nj->ni", joint_cols.transpose(0, 2, 1), qd)
        for r in range(layout.n_recordings):
            sel = self.rec == r
            jac_w[sel, :, layout.time.start + r] = dled_dt[sel]
        # world -> fitted optical: R^T W0
        to_opt = cam_rot.T @ self.w2o0[:3, :3]
        jac = np.einsum("ij,njp->nip", to_opt, jac_w)
        jac[:, :, 3:6] = -cam_rot.T
        jac[:, :, 0:3] = skew(pred) @ _right_jacobian_so3(x[0:3])
        return pred, jac


def _loss_rho(z: FloatArray, loss: str) -> FloatArray:
    """scipy's rho(z) for z = (r / f_scale)^2."""
    if loss == "linear":
        return z
    if loss == "soft_l1":
        return 2.0 * (np.sqrt(1.0 + z) - 1.0)
    if loss == "huber":
        return np.where(z <= 1.0, z, 2.0 * np.sqrt(z) - 1.0)
    if loss == "cauchy":
        return np.log1p(z)
    return np.arctan(z)


# ---------------------------------------------------------------------------------------------- fitting


def frame_masks(
    obs: Sequence[RecordingObservations], params: CalibrateParams
) -> tuple[list[NDArray[np.bool_]], list[NDArray[np.bool_]], list[NDArray[np.int64]]]:
    """Usable frames per recording, which of them are held out (whole trajectories, never fitted; scored after),
    and the trajectory ids used."""
    usable_all, holdout_all, traj_all = [], [], []
    margin_s = params.max_time_offset_s
    for o in obs:
        led = np.asarray(o.led_world_m)
        ok = np.isfinite(led).all(axis=1)
        if o.usable is not None:
            ok &= np.asarray(o.usable, dtype=bool)
        js = np.asarray(o.joint_stamp_ns)
        t = np.asarray(o.frame_stamp_ns)
        lo = np.searchsorted(js, t - int(margin_s * 1e9), side="right") - 1
        hi = np.searchsorted(js, t + int(margin_s * 1e9), side="left")
        inside = (lo >= 0) & (hi < len(js))
        big = np.r_[0, np.cumsum(np.diff(js) > params.max_joint_gap_s * 1e9)]
        lo_c, hi_c = np.clip(lo, 0, len(js) - 1), np.clip(hi, 0, len(js) - 1)
        ok &= inside & (big[hi_c] - big[lo_c] == 0)
        if o.trajectory_id is not None:
            traj = np.asarray(o.trajectory_id, dtype=np.int64)
        else:
            traj = ((t - t[0]) // int(BLOCK_S * 1e9)).astype(np.int64) if len(t) else np.zeros(0, np.int64)
        units = {int(k): stable_unit("calibrate-holdout", params.seed, o.recording, int(k)) for k in np.unique(traj)}
        unit = np.array([units[int(k)] for k in traj]) if len(traj) else np.zeros(0)
        usable_all.append(ok)
        holdout_all.append(unit < params.holdout_fraction)
        traj_all.append(traj)
    if params.holdout_fraction > 0:
        _hold_out_enough(obs, params, usable_all, holdout_all, traj_all)
    return usable_all, holdout_all, traj_all


def _hold_out_enough(
    obs: Sequence[RecordingObservations],
    params: CalibrateParams,
    usable_all: list[NDArray[np.bool_]],
    holdout_all: list[NDArray[np.bool_]],
    traj_all: list[NDArray[np.int64]],
) -> None:
    """More held-out trajectories where the seeded draw gave fewer than MIN_HOLDOUT_FRAMES usable frames: the
    next ones in the same seeded order, while the hold-out stays under half of the usable frames (and one
    trajectory at least when there are two). A 20 s session holds some 10-15 trajectories, so a 20 % draw can
    fall short by chance, and a fit without 20 held-out frames to judge it is not used (pipeline.calibration.
    adopt), which left a whole session at nominal for one missing frame."""
    candidates = []
    for r, (o, traj, u) in enumerate(zip(obs, traj_all, usable_all, strict=True)):
        for k in np.unique(traj[u & ~holdout_all[r]]):
            value = stable_unit("calibrate-holdout", params.seed, o.recording, int(k))
            candidates.append((value, r, int(k), int((u & (traj == k)).sum())))
    held = sum(int((h & u).sum()) for h, u in zip(holdout_all, usable_all, strict=True))
    usable = sum(int(u.sum()) for u in usable_all)
    n_traj = sum(len(np.unique(t[u])) for t, u in zip(traj_all, usable_all, strict=True))
    for _, r, k, frames in sorted(candidates):
        if held >= MIN_HOLDOUT_FRAMES:
            break
        if held > 0 and 2 * (held + frames) > usable:
            break
        if held == 0 and n_traj < 2:
            break
        holdout_all[r] = holdout_all[r] | (traj_all[r] == k)
        held += frames


def _subsample(masks: list[NDArray[np.bool_]], limit: int) -> list[NDArray[np.bool_]]:
    total = sum(int(m.sum()) for m in masks)
    if total <= limit:
        return masks
    keep = limit / total
    out = []
    for m in masks:
        idx = np.flatnonzero(m)
        pick = idx[np.unique(np.floor(np.arange(0, len(idx), 1.0 / keep)).astype(np.int64))]
        sub = np.zeros_like(m)
        sub[pick[pick < len(m)]] = True
        out.append(sub)
    return out


LOCAL_FRAMES = 9  # the running median's window, frames: a wrong detection is alone, a servo that sits off is a dwell


def _local_rmse_mm(res: FloatArray, recording: NDArray[np.int64]) -> FloatArray:
    """Each frame's gate RMSE (mm), as the running median over LOCAL_FRAMES neighbouring frames of its recording
    (in time order): what persists over a stretch of frames (an arm error, a servo sitting off its reading for a
    dwell) and not what one frame alone shows (a wrong detection)."""
    rmse = np.sqrt((res**2).sum(axis=1) / 3.0) * 1000.0
    out = np.empty_like(rmse)
    half = LOCAL_FRAMES // 2
    for r in np.unique(recording):
        rows = np.flatnonzero(recording == r)
        padded = np.pad(rmse[rows], half, mode="edge")
        out[rows] = np.median(np.lib.stride_tricks.sliding_window_view(padded, LOCAL_FRAMES), axis=1)
    return out


def _residual_stats(res: FloatArray, axes: tuple[str, ...] = ("x", "y", "z")) -> dict[str, Any]:
    """Per-axis mean/std/RMSE (mm), distance median/p95 (mm) and the gate's RMSE median (mm)."""
    if len(res) == 0:
        return {"frames": 0}
    mm = res * 1000.0
    dist = np.linalg.norm(mm, axis=1)
    rmse = np.sqrt((mm**2).sum(axis=1) / 3.0)
    return {
        "frames": len(res),
        "per_axis_mm": {
            a: {
                "mean": float(mm[:, i].mean()),
                "std": float(mm[:, i].std()),
                "rmse": float(np.sqrt((mm[:, i] ** 2).mean())),
                "median": float(np.median(mm[:, i])),
            }
            for i, a in enumerate(axes)
        },
        "distance_mm": stats_of(dist, ("median", "p95", "mean")),
        "gate_rmse_mm": stats_of(rmse, ("median", "p95")),
        "overall_rmse_mm": float(np.sqrt((mm**2).mean())),
        "robust_sigma_mm": float(1.4826 * np.median(np.abs(mm))),  # about zero, x y z pooled (the auto gate's)
    }


def _observability(
    jac: FloatArray, layout: _Layout, candidates: NDArray[np.int64], keep_always: NDArray[np.int64]
) -> tuple[dict[str, Any], NDArray[np.int64]]:
    """SVD figures of the scaled Jacobian and the kinematic parameters to fix (pivoted QR).

    Columns are scaled by typical magnitudes, so a singular value is metres of LED motion per typical
    parameter change. The camera and time offsets (``keep_always``) are projected out before the QR, so
    a kinematic parameter confounded with the camera is the one fixed.
    """
    from scipy.linalg import qr

    scaled = jac * layout.typical[None, :]
    cols = np.r_[keep_always, candidates]
    sub = scaled[:, cols]
    _, s_all, vt = np.linalg.svd(sub, full_matrices=False)
    s = s_all
    tol = UNOBSERVABLE_RTOL * s_all[0]
    null = vt[s_all < tol]
    combos = []
    for v in null:
        order = np.argsort(-np.abs(v))
        terms = [(float(v[k]), layout.names[cols[k]]) for k in order if abs(v[k]) > 0.15][:6]
        sign = 1.0 if terms and terms[0][0] > 0 else -1.0
        combos.append(" + ".join(f"{sign * c:+.2f}*{name}" for c, name in terms).replace("+ -", "- "))
    # project the always-kept columns out, then pivot among the kinematic candidates
    a = scaled[:, keep_always]
    qa, _ = np.linalg.qr(a)
    rest = scaled[:, candidates] - qa @ (qa.T @ scaled[:, candidates])
    _, r, piv = qr(rest, mode="economic", pivoting=True)
    diag = np.abs(np.diag(r))
    ref = max(float(np.linalg.svd(a, compute_uv=False)[0]), float(diag[0]) if len(diag) else 0.0)
    fixed = candidates[piv[diag < UNOBSERVABLE_RTOL * ref]] if len(diag) else candidates[:0]
    kept_cols = np.r_[keep_always, np.setdiff1d(candidates, fixed)]
    s_kept = np.linalg.svd(scaled[:, kept_cols], compute_uv=False)
    figures = {
        "parameters": [layout.names[c] for c in cols],
        "singular_values_m": [float(v) for v in s],
        "condition_number_all": float(s[0] / max(s[-1], 1e-300)),
        "condition_number_fitted": float(s_kept[0] / max(s_kept[-1], 1e-300)),
        "unobservable_combinations": combos,
        "fixed_unobservable": [layout.names[c] for c in fixed],
        "weakest_fitted": _weakest(scaled[:, kept_cols], [layout.names[c] for c in kept_cols]),
    }
    return figures, fixed


def _weakest(scaled: FloatArray, names: list[str]) -> list[dict[str, Any]]:
    """The three weakest fitted directions: singular value and the parameters that make them."""
    _, s, vt = np.linalg.svd(scaled, full_matrices=False)
    out = []
    for k in range(len(s) - 1, max(len(s) - 4, -1), -1):
        v = vt[k]
        order = np.argsort(-np.abs(v))[:4]
        out.append({"singular_value_m": float(s[k]), "combination": {names[i]: round(float(v[i]), 3) for i in order}})
    return out


def calibrate(
    observations: Sequence[RecordingObservations],
    robot: Robot,
    params: CalibrateParams | None = None,
    *,
    camera_link2world_initial: FloatArray | None = None,
    initial_time_offset_s: float | Mapping[str, float] = 0.0,
) -> Calibration:
    """Estimate camera extrinsics, per-recording time offsets and the arm's DH from LED observations.

    BLAS runs on one thread here: the matrices are small (tens of columns), and OpenBLAS's threads on a
    busy 2-core machine made each SVD 13x slower (0.87 s vs 0.066 s for 4500 x 40).

    ``camera_link2world_initial``: the starting pose (default: the first recording's optical2world, i.e.
    /tf_static or params as the samples were computed). ``initial_time_offset_s``: the offsets used
    before calibration (``sync.camera_time_offset_s``), a number or per recording.
    """
    with contextlib.ExitStack() as blas:
        return _calibrate(observations, robot, params, camera_link2world_initial, initial_time_offset_s, blas)


def _calibrate(
    observations: Sequence[RecordingObservations],
    robot: Robot,
    params: CalibrateParams | None,
    camera_link2world_initial: FloatArray | None,
    initial_time_offset_s: float | Mapping[str, float],
    blas: contextlib.ExitStack,
) -> Calibration:
    params = params or CalibrateParams()
    start = time.perf_counter()
    obs = tuple(observations)
    if not obs:
        raise DataError("calibration needs at least one recording")
    names = [o.recording for o in obs]
    if len(set(names)) != len(names):
        raise DataError("calibration recordings must have unique names")
    if camera_link2world_initial is None:
        o2w0 = np.asarray(obs[0].optical2world, dtype=np.float64)
    else:
        o2w0 = np.asarray(camera_link2world_initial, dtype=np.float64) @ optical2link_transform()
    init_off = np.array(
        [
            float(initial_time_offset_s.get(n, 0.0))
            if isinstance(initial_time_offset_s, Mapping)
            else float(initial_time_offset_s)
            for n in names
        ]
    )
    usable, holdout, _traj = frame_masks(obs, params)
    fit_masks = _subsample([u & ~h for u, h in zip(usable, holdout, strict=True)], params.max_frames)
    hold_masks = [u & h for u, h in zip(usable, holdout, strict=True)]
    n_fit = sum(int(m.sum()) for m in fit_masks)
    if n_fit < 20:
        raise DataError(f"calibration needs at least 20 usable frames outside the hold-out, found {n_fit}")
    # one BLAS thread from here on (see calibrate); threadpoolctl imported and its limits set only past the
    # checks above (~15-40 ms of start-up, scanning the loaded libraries), which a short recording fails
    from threadpoolctl import threadpool_limits

    blas.enter_context(threadpool_limits(limits=1, user_api="blas"))
    layout = _layout(robot, names, init_off)
    fit_problem = _Problem(robot, obs, fit_masks, o2w0)
    x0 = layout.nominal.copy()

    # which parameters the data can separate (at nominal), and which groups are asked for
    candidates = []
    for j, spec in enumerate(robot.joints):
        for k, fld in enumerate(DH_FIELDS):
            if _GROUP_OF_FIELD[fld] in params.fit:
                candidates.append(layout.kinematic.start + 4 * j + k)
        del spec
    if "tool" in params.fit:
        candidates += [layout.kinematic.start + 4 * N_JOINTS + i for i in range(3)]
    base_cols = np.arange(layout.kinematic.start + 4 * N_JOINTS + 3, layout.kinematic.stop)
    candidates_arr = np.r_[np.array(candidates, dtype=np.int64), base_cols]
    # time offsets: fitted where the LED moves enough
    _, jac0 = fit_problem.predict(x0, layout, jacobian=True)
    assert jac0 is not None
    time_free, time_treatment = [], {}
    for r, name in enumerate(names):
        speed = np.linalg.norm(jac0[fit_problem.rec == r, :, layout.time.start + r], axis=1)
        moving = int((speed >= 0.02).sum())
        if "time_offset" not in params.fit:
            time_treatment[name] = "fixed (not fitted)"
        elif moving < params.min_moving_frames:
            time_treatment[name] = f"fixed (too little motion: {moving} moving frames)"
        else:
            time_free.append(layout.time.start + r)
            time_treatment[name] = "fitted"
    camera_cols = np.arange(6) if "camera" in params.fit else np.zeros(0, np.int64)
    keep_always = np.r_[camera_cols, np.array(time_free, dtype=np.int64)].astype(np.int64)
    rows = jac0.reshape(-1, jac0.shape[-1])
    if len(rows) > 4500:
        rows = rows[np.linspace(0, len(rows) - 1, 4500).astype(np.int64)]
    figures, fixed = _observability(rows, layout, candidates_arr, keep_always)
    kin_free = np.setdiff1d(np.array(candidates, dtype=np.int64), fixed)
    free = np.r_[camera_cols, kin_free, np.array(time_free, dtype=np.int64)].astype(np.int64)

    prior_std = np.where(np.array(layout.units) == "m", params.prior_length_m, params.prior_angle_rad)
    prior_idx = kin_free
    bounds_lo = np.full(len(layout.names), -np.inf)
    bounds_hi = np.full(len(layout.names), np.inf)
    bounds_lo[layout.time] = -params.max_time_offset_s
    bounds_hi[layout.time] = params.max_time_offset_s

    def solve(
        problem: _Problem,
        x_start: FloatArray,
        cols: NDArray[np.int64],
        f_scale: float,
        use_prior: bool,
        nfev: int,
        loss: str = params.loss,
    ) -> tuple[FloatArray, Any]:
        x_full = x_start.copy()
        prior_rows = np.flatnonzero(np.isin(cols, prior_idx)) if use_prior else np.zeros(0, np.int64)

        def unpack(z: FloatArray) -> FloatArray:
            out = x_full.copy()
            out[cols] = z
            return out

        def fun(z: FloatArray) -> FloatArray:
            xf = unpack(z)
            pred, _ = problem.predict(xf, layout)
            r = ((pred - problem.obs) * problem.w[:, None]).ravel()
            prior = (z[prior_rows] - layout.nominal[cols[prior_rows]]) / prior_std[cols[prior_rows]]
            return np.r_[r, prior * params.f_scale_m]

        def jac(z: FloatArray) -> FloatArray:
            xf = unpack(z)
            _, j = problem.predict(xf, layout, jacobian=True)
            assert j is not None
            j *= problem.w[:, None, None]  # in place: this Jacobian is the polish's largest array
            n_rows = j.shape[0] * j.shape[1]
            out = np.zeros((n_rows + len(prior_rows), len(cols)))
            out[:n_rows] = j.reshape(n_rows, j.shape[-1])[:, cols]
            del j
            out[n_rows + np.arange(len(prior_rows)), prior_rows] = params.f_scale_m / prior_std[cols[prior_rows]]
            return out

        z0 = np.clip(x_full[cols], bounds_lo[cols] + 1e-12, bounds_hi[cols] - 1e-12)
        from scipy.optimize import least_squares  # here: scipy.optimize is ~0.15 s of start-up a short run skips

        result = least_squares(
            fun,
            z0,
            jac=jac,
            bounds=(bounds_lo[cols], bounds_hi[cols]),
            loss=loss,
            f_scale=f_scale,
            x_scale=layout.typical[cols],
            max_nfev=nfev,
            method="trf",
        )
        return unpack(result.x), result

    # An exact trust-region step costs an SVD of the tall Jacobian: iterate on an even subsample of the
    # fitted frames, then polish on all of them (a few steps from a converged start).
    sample = _subproblem(fit_problem, _even(fit_problem.n, SOLVE_SAMPLE_FRAMES))
    x = x0.copy()
    stages = []
    if len(camera_cols):  # stage 1: the camera alone, loosely robust (the arm may be cm off)
        x, res = solve(sample, x, camera_cols, 10.0 * params.f_scale_m, False, params.max_nfev, "soft_l1")
        stages.append({"stage": "camera", "frames": sample.n, "nfev": int(res.nfev), "cost": float(res.cost)})
    # stage 2: each recording's offset from a scan (the cost is not convex over +-100 ms)
    for col in time_free:
        r = col - layout.time.start
        curve = _offset_scan(fit_problem, layout, x, r, params)
        if curve["cost"]:
            x[col] = curve["offsets_s"][int(np.argmin(curve["cost"]))]
    # stage 3: everything asked for, robustly, with the priors; then the polish on every fitted frame
    if sample.n < fit_problem.n:
        x, res = solve(sample, x, free, params.f_scale_m, True, params.max_nfev)
        stages.append({"stage": "all", "frames": sample.n, "nfev": int(res.nfev), "cost": float(res.cost)})
    polish = POLISH_NFEV if sample.n < fit_problem.n else params.max_nfev
    x, res = solve(fit_problem, x, free, params.f_scale_m, True, polish)
    stages.append({"stage": "all", "frames": fit_problem.n, "nfev": int(res.nfev), "cost": float(res.cost)})

    # standard deviations from the Gauss-Newton covariance of the robust problem
    jr = res.jac
    dof = max(len(res.fun) - len(free), 1)
    sigma2 = 2.0 * float(res.cost) / dof
    try:
        cov = np.linalg.pinv(jr.T @ jr) * sigma2
        std_free = np.sqrt(np.clip(np.diag(cov), 0.0, None))
    except np.linalg.LinAlgError:
        std_free = np.full(len(free), np.nan)
    std = np.zeros(len(layout.names))
    std[free] = std_free

    estimates = []
    fixed_set = {int(c) for c in fixed}
    for c, name in enumerate(layout.names):
        if c in free:
            treatment = "fitted"
        elif c in fixed_set:
            treatment = "fixed (unobservable)"
        elif layout.time.start <= c < layout.time.stop:
            treatment = time_treatment[names[c - layout.time.start]]
        elif c in base_cols:
            treatment = "fixed (unobservable)"
        else:
            treatment = "fixed (not fitted)"
        estimates.append(
            ParameterEstimate(name, float(layout.nominal[c]), float(x[c]), float(std[c]), treatment, layout.units[c])
        )

    calibrated = _robot_from_vector(robot, x, layout)
    o2w = o2w0.copy()
    from scipy.spatial.transform import Rotation  # lazily, as in _Problem.predict

    o2w[:3, :3] = o2w0[:3, :3] @ Rotation.from_rotvec(x[0:3]).as_matrix()
    o2w[:3, 3] = o2w0[:3, :3] @ x[3:6] + o2w0[:3, 3]
    link2world = o2w @ invert_transform(optical2link_transform())
    link2world0 = o2w0 @ invert_transform(optical2link_transform())

    # residuals: fitted frames and held-out trajectories, before and after
    x_before = x0.copy()
    curves = {names[r]: _offset_scan(fit_problem, layout, x, r, params) for r in range(len(names))}
    hold_problem = _Problem(robot, obs, hold_masks, o2w0)
    scored = {}
    for label, problem in (("fitted", fit_problem), ("holdout", hold_problem)):
        if problem.n == 0:
            scored[label] = {"before": {"frames": 0}, "after": {"frames": 0}}
            continue
        before = problem.predict(x_before, layout)[0] - problem.obs
        after = problem.predict(x, layout)[0] - problem.obs
        inlier = np.linalg.norm(after, axis=1) < 5.0 * params.f_scale_m
        after_stats = _residual_stats(after)
        after_stats["gate_rmse_local_mm"] = stats_of(_local_rmse_mm(after, problem.rec), ("median", "p95"))
        scored[label] = {
            "frame": "optical (x right, y down, z forward), fitted camera pose; residual = predicted - measured",
            "before": _residual_stats(before),
            "after": after_stats,
            "after_inliers": _residual_stats(after[inlier]),
            "inlier_fraction": float(inlier.mean()),
        }
    fit_info = {
        "loss": params.loss,
        "f_scale_m": params.f_scale_m,
        "groups": list(params.fit),
        "frames_usable": int(sum(int(u.sum()) for u in usable)),
        "frames_fitted": n_fit,
        "frames_held_out": int(sum(int(m.sum()) for m in hold_masks)),
        "trajectories_held_out": int(sum(len(np.unique(t[m])) for t, m in zip(_traj, hold_masks, strict=True))),
        "holdout_fraction": params.holdout_fraction,
        "seed": params.seed,
        "stages": stages,
        "free_parameters": [layout.names[c] for c in free],
        "residual_sigma_m": math.sqrt(sigma2) if sigma2 > 0 else 0.0,
    }
    # the time is logged, not written: the same inputs give the same calibration.json byte for byte
    log.info("calibration fit: %d frames, %.3f s", n_fit, time.perf_counter() - start)
    return Calibration(
        robot=calibrated,
        camera_link2world=link2world,
        camera_link2world_initial=link2world0,
        camera_time_offset_s={n: float(x[layout.time.start + r]) for r, n in enumerate(names)},
        parameters=tuple(estimates),
        observability=figures,
        holdout=scored["holdout"],
        fitted=scored["fitted"],
        offset_curves=curves,
        fit=fit_info,
        data_hash=_data_hash(obs, params),
        nominal_robot=_robot_source(robot),
    )


def nominal_calibration(
    robot: Robot,
    optical2world: FloatArray,
    recordings: Sequence[str],
    initial_time_offset_s: float,
    diagnostics: Calibration | None = None,
    adopted: Mapping[str, Any] | None = None,
) -> Calibration:
    """The nominal references as a calibration (what a run falls back to): the nominal arm, the recordings'
    camera pose, the initial offsets; ``diagnostics``: a fit that was not used, whose residuals, observability
    and curves are kept for the report (its parameters are listed at nominal)."""
    link2world = np.asarray(optical2world, dtype=np.float64) @ invert_transform(optical2link_transform())
    unused = "nominal (calibration not used)"
    parameters = tuple(
        dataclasses.replace(p, value=p.nominal, std=0.0, treatment=unused)
        for p in (diagnostics.parameters if diagnostics is not None else ())
    )
    d = diagnostics
    return Calibration(
        robot=robot,
        camera_link2world=link2world,
        camera_link2world_initial=link2world,
        camera_time_offset_s={n: float(initial_time_offset_s) for n in recordings},
        parameters=parameters,
        observability=d.observability if d is not None else {},
        holdout=d.holdout if d is not None else {},
        fitted=d.fitted if d is not None else {},
        offset_curves=d.offset_curves if d is not None else {},
        fit=d.fit if d is not None else {},
        data_hash=d.data_hash if d is not None else "",
        nominal_robot=_robot_source(robot),
        adopted=dict(adopted or {}),
    )


def _offset_scan(problem: _Problem, layout: _Layout, x: FloatArray, r: int, params: CalibrateParams) -> dict:
    """Recording r's robust cost (mean rho over its moving frames) and inlier RMSE (mm) against its offset.

    Only frames whose LED moves at >= 2 cm/s are scored (a still frame's residual does not depend on the
    offset). Coarse grid (5 steps) over +-max_time_offset_s, then every step within 6 steps of its minimum.
    """
    col = layout.time.start + r
    sel = problem.rec == r
    if sel.any():
        _, jac = _subproblem(problem, sel).predict(x, layout, jacobian=True)
        assert jac is not None
        sel[np.flatnonzero(sel)[np.linalg.norm(jac[:, :, col], axis=1) < 0.02]] = False
    sub = _subproblem(problem, sel)
    step = params.time_offset_step_s
    n_steps = round(params.max_time_offset_s / step)
    grid = np.arange(-n_steps, n_steps + 1)
    if sub.n == 0:
        return {"offsets_s": [], "cost": [], "inlier_rmse_mm": [], "moving_frames": 0}
    scores: dict[int, tuple[float, float]] = {}
    trial = x.copy()

    def score(k: int) -> None:
        if k in scores:
            return
        trial[col] = k * step
        res = sub.predict(trial, layout)[0] - sub.obs
        cost = float(_loss_rho((res / params.f_scale_m) ** 2, params.loss).mean())
        inl = np.linalg.norm(res, axis=1) < 5.0 * params.f_scale_m
        rmse = float(np.sqrt((res[inl] ** 2).mean()) * 1000.0) if inl.any() else float("nan")
        scores[k] = (cost, rmse)

    for k in grid[::5]:
        score(int(k))
    if grid[-1] not in scores:
        score(int(grid[-1]))
    best = min(scores, key=lambda k: scores[k][0])
    for k in range(max(best - 6, int(grid[0])), min(best + 6, int(grid[-1])) + 1):
        score(k)
    keys = sorted(scores)
    return {
        "offsets_s": [k * step for k in keys],
        "cost": [scores[k][0] for k in keys],
        "inlier_rmse_mm": [scores[k][1] for k in keys],
        "moving_frames": sub.n,
    }


def _even(n: int, limit: int) -> NDArray[np.bool_]:
    """A mask of at most ``limit`` evenly spaced rows of ``n``."""
    mask = np.zeros(n, dtype=bool)
    mask[np.unique(np.linspace(0, n - 1, min(n, limit)).round().astype(np.int64))] = True
    return mask


def _subproblem(problem: _Problem, sel: NDArray[np.bool_] | slice) -> _Problem:
    """The frames ``sel`` (a mask, or a slice: then views) of ``problem``."""
    sub = _Problem.__new__(_Problem)
    sub.robot, sub.o2w0, sub.w2o0, sub.streams = problem.robot, problem.o2w0, problem.w2o0, problem.streams
    sub.obs, sub.t, sub.rec, sub.w = problem.obs[sel], problem.t[sel], problem.rec[sel], problem.w[sel]
    sub.n = len(sub.obs)
    return sub


def _robot_from_vector(robot: Robot, x: FloatArray, layout: _Layout) -> Robot:
    kin = x[layout.kinematic]
    per_joint = kin[: 4 * N_JOINTS].reshape(N_JOINTS, 4)
    joints = tuple(
        dataclasses.replace(spec, **{fld: float(per_joint[j, k]) for k, fld in enumerate(DH_FIELDS)})
        for j, spec in enumerate(robot.joints)
    )
    tool = robot.tool2flange.copy()
    tool[:3, 3] = kin[4 * N_JOINTS : 4 * N_JOINTS + 3]
    return dataclasses.replace(robot, joints=joints, tool2flange=tool, source=None)


def _data_hash(obs: Sequence[RecordingObservations], params: CalibrateParams) -> str:
    h = hashlib.sha256()
    h.update(json.dumps(dataclasses.asdict(params), sort_keys=True, default=list).encode())
    for o in obs:
        h.update(o.recording.encode())
        for a in (o.frame_stamp_ns, o.led_world_m, o.optical2world, o.joint_stamp_ns, o.joints):
            arr = np.ascontiguousarray(np.asarray(a))
            h.update(str(arr.shape).encode())
            h.update(arr.tobytes())
        for a in (o.trajectory_id, o.usable, o.weight):
            if a is not None:
                h.update(np.ascontiguousarray(np.asarray(a)).tobytes())
    return h.hexdigest()


# ---------------------------------------------------------------------------------------------- files


# calibration.json's first words to a reader who has only the file
ABOUT = (
    "armpipe calibration (docs/calibration.md) estimated from the recordings whose data_hash is given: "
    "world_to_camera_link is the camera_link pose in the world frame (xyz metres, rpy radians, R = Rz(yaw) "
    "Ry(pitch) Rx(roll)), as params' camera.world_to_camera_link; camera_time_offset_s per recording stem in "
    "seconds (time_offset_convention); robot_file is the calibrated arm beside this file (the robot format); "
    "parameters: every estimate with its unit, nominal value and standard deviation; holdout and fitted: "
    "residuals in mm before and after, on held-out trajectories never fitted and on the fitted frames; adopted: "
    "what a run takes from this file and what stays nominal, and why; camera_moves (only when the camera moved): "
    "each move's recording, time_s after its first frame, shift_mm at the LED, the pose step, kind (dwell: a step "
    "while the arm held still, motion: a jump while it moved, between: a shift between dwells) with the "
    "statistic and the threshold it passed, and each segment's pose. world_to_camera_link is the camera of the "
    "first recording by name; a recording whose /tf_static places the camera elsewhere is seen through it "
    "moved as that /tf_static says."
)


def calibration_to_dict(cal: Calibration) -> dict[str, Any]:
    """calibration.json's content (finite numbers only; NaN becomes null)."""
    moves = {} if cal.camera_moves is None else {"camera_moves": cal.camera_moves.to_dict()}
    return _finite(
        {
            "format_version": FORMAT_VERSION,
            "about": ABOUT,
            "world_to_camera_link": cal.world_to_camera_link(),
            "world_to_camera_link_initial": _pose_dict(cal.camera_link2world_initial),
            "camera_time_offset_s": dict(cal.camera_time_offset_s),
            "time_offset_convention": "header stamp = sense time + offset; joints are taken at stamp - offset",
            "robot_file": ROBOT_FILE,
            "nominal_robot": cal.nominal_robot,
            "parameters": [dataclasses.asdict(p) for p in cal.parameters],
            "observability": dict(cal.observability),
            "holdout": dict(cal.holdout),
            "fitted": dict(cal.fitted),
            "time_offset_curves": dict(cal.offset_curves),
            "fit": dict(cal.fit),
            "data_hash": cal.data_hash,
            "adopted": dict(cal.adopted),
            **moves,
        }
    )


def _finite(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    if isinstance(obj, float | np.floating):
        return float(obj) if math.isfinite(float(obj)) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def detection_spread(
    observations: Sequence[RecordingObservations], robot: Robot, params: CalibrateParams
) -> tuple[float, float] | None:
    """How far the detected LED and the nominal arm's FK at the same frames spread over the batch (m: the root of
    the summed per-axis variances of the usable frames, joints at the stamps); None without two usable frames.
    The two describe one motion, so they agree to about 20 % (1.02-1.23 on the simulator's sessions, 30 mm of arm
    error included); a static light taken for the LED spans almost nothing while the arm sweeps."""
    from pipeline.geometry.kinematics import tool2world

    usable, _, _ = frame_masks(tuple(observations), params)
    measured, predicted = [], []
    for o, u in zip(observations, usable, strict=True):
        q = joints_at_stamps(np.asarray(o.frame_stamp_ns)[u], o.joint_stamp_ns, o.joints)
        ok = np.isfinite(q).all(axis=1)
        if ok.any():
            measured.append(np.asarray(o.led_world_m, dtype=np.float64)[u][ok])
            predicted.append(tool2world(robot, q[ok])[:, :3, 3])
    if sum(len(m) for m in measured) < 2:
        return None

    def spread(points: list[FloatArray]) -> float:
        return float(np.sqrt(np.var(np.concatenate(points), axis=0).sum()))

    return spread(measured), spread(predicted)


def joints_at_stamps(
    frame_stamp_ns: np.ndarray, joint_stamp_ns: np.ndarray, joints: np.ndarray, time_offset_s: float = 0.0
) -> FloatArray:
    """Raw joint samples [M, 6] linearly interpolated at ``stamp - time_offset_s`` (NaN outside them)."""
    ts = np.asarray(joint_stamp_ns, dtype=np.int64)
    js = np.asarray(joints, dtype=np.float64)
    tq = np.asarray(frame_stamp_ns, dtype=np.int64) - round(time_offset_s * 1e9)
    k = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, len(ts) - 2)
    span = (ts[k + 1] - ts[k]).astype(np.float64)
    w = np.divide((tq - ts[k]).astype(np.float64), span, out=np.zeros(len(tq)), where=span > 0)
    out = js[k] + (js[k + 1] - js[k]) * w[:, None]
    out[(tq < ts[0]) | (tq > ts[-1])] = np.nan
    return out


def _robot_source(robot: Robot) -> str:
    """The nominal robot file as calibration.json names it: relative to the working directory where it lies
    below it (the same bytes from every checkout of a project), else its full path; its name without a file."""
    if robot.source is None:
        return robot.name
    path = Path(robot.source).resolve()
    try:
        return path.relative_to(Path.cwd().resolve()).as_posix()
    except ValueError:
        return str(path)


def write_calibration(cal: Calibration, out_dir: str | Path) -> Path:
    """Write ``out_dir/calibration/robot.yaml`` and ``calibration.json`` atomically; returns the folder."""
    folder = Path(out_dir) / CALIBRATION_DIR
    robot_dict = cal.robot.to_dict()
    robot_dict["joints"] = [{k: (float(v) if k != "name" else v) for k, v in j.items()} for j in robot_dict["joints"]]
    source = cal.nominal_robot or "the nominal robot"
    header = f"# Calibrated by armpipe calibrate from {source} (data {cal.data_hash[:12]})\n"
    write_text_atomic(folder / ROBOT_FILE, header + yaml.safe_dump(robot_dict, sort_keys=False))
    write_json_atomic(folder / JSON_FILE, calibration_to_dict(cal))
    return folder


def load_calibration(directory: str | Path) -> Calibration:
    """Read a calibration written by write_calibration (``directory`` or its ``calibration/`` folder)."""
    folder = Path(directory)
    if not (folder / JSON_FILE).exists() and (folder / CALIBRATION_DIR / JSON_FILE).exists():
        folder = folder / CALIBRATION_DIR
    path = folder / JSON_FILE
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except OSError as err:
        raise ConfigError(f"cannot read calibration ({err.strerror or err})", path=path) from err
    except json.JSONDecodeError as err:
        raise ConfigError(f"calibration file is not valid JSON ({err.msg})", path=path) from err
    if not isinstance(data, dict) or data.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"not an armpipe calibration (format_version {FORMAT_VERSION} expected)", path=path)
    try:
        w2c, w2c0 = data["world_to_camera_link"], data.get("world_to_camera_link_initial", data["world_to_camera_link"])
        link2world = transform_from_xyz_rpy(w2c["xyz"], w2c["rpy"])
        link2world0 = transform_from_xyz_rpy(w2c0["xyz"], w2c0["rpy"])
        offsets = {str(k): float(v) for k, v in data["camera_time_offset_s"].items()}
        estimates = tuple(
            ParameterEstimate(
                name=str(p["name"]),
                nominal=float(p["nominal"]),
                value=float(p["value"]),
                std=float(p["std"]) if p.get("std") is not None else float("nan"),
                treatment=str(p["treatment"]),
                unit=str(p["unit"]),
            )
            for p in data.get("parameters", [])
        )
    except (KeyError, TypeError, ValueError) as err:
        raise ConfigError(f"calibration file is missing or has a bad field ({err})", path=path) from err
    robot = load_robot(folder / data.get("robot_file", ROBOT_FILE))
    camera_moves = None
    if data.get("camera_moves") is not None:
        from pipeline.calibration.moves import CameraMoves

        try:
            camera_moves = CameraMoves.from_dict(data["camera_moves"])
        except (KeyError, TypeError, ValueError) as err:
            raise ConfigError(f"calibration file has a bad camera_moves entry ({err})", path=path) from err
    return Calibration(
        robot=robot,
        camera_link2world=link2world,
        camera_link2world_initial=link2world0,
        camera_time_offset_s=offsets,
        parameters=estimates,
        observability=data.get("observability", {}),
        holdout=data.get("holdout", {}),
        fitted=data.get("fitted", {}),
        offset_curves=data.get("time_offset_curves", {}),
        fit=data.get("fit", {}),
        data_hash=str(data.get("data_hash", "")),
        nominal_robot=str(data.get("nominal_robot", "")),
        adopted=data.get("adopted", {}),
        camera_moves=camera_moves,
    )


def robot_from_calibration(directory: str | Path) -> Robot:
    """The calibrated robot of a calibration folder (``gate.model: calibrated``, ``train.label_source``)."""
    folder = Path(directory)
    path = folder / ROBOT_FILE if (folder / ROBOT_FILE).exists() else folder / CALIBRATION_DIR / ROBOT_FILE
    return load_robot(path)


__all__ = [
    "CALIBRATION_DIR",
    "CalibrateParams",
    "Calibration",
    "ParameterEstimate",
    "RecordingObservations",
    "calibrate",
    "calibration_to_dict",
    "load_calibration",
    "nominal_calibration",
    "observations_from_samples",
    "robot_from_calibration",
    "robot_from_dict",
    "write_calibration",
]
