"""IK that reaches the pose: Levenberg-Marquardt on the analytic FK from several starts, inside ik.onnx.

A network alone lands a few millimetres from the requested pose, and on the wrong IK branch for many
poses (elbow or wrist flipped, joint 1 at its +-2.6 rad limit behind the base); local steps from a guess on
the wrong branch stop at a joint limit centimetres away. ``RefinedIk`` therefore refines the network's guess
and, for the poses that guess does not reach, ``K`` fixed joint configurations spread over the joint box
(``workspace_seeds``) in one batched pass, and returns per pose the candidate with the smallest weighted
pose error. Each seed's joint 1 is first turned so that its flange (link 6's origin) lies at the target
flange's azimuth about joint 1's axis (exact for any arm: turning joint 1 turns the flange about that
axis), which halves the share of poses no seed reaches. All of it is plain tensor ops, so it is part of
the exported graph (input [N, 6] pose -> [N, 6] joints, as CONTRACT says); each step loop is an ONNX
``Loop`` (a TorchScript function), so the graph's size and the export time do not grow with the steps,
and the seeds run on a compacted sub-batch (NonZero / Gather / ScatterND), so a batch of poses the
guess reaches costs one candidate per pose.

One step, for the 6x6 geometric Jacobian ``J`` (rows: position in m, orientation in rad times
``rotation_weight_m``) and the pose error ``e`` (position difference; orientation as
``0.5 * sum_k r_k x r*_k`` of the rotation columns)::

    dq = J^T (J J^T + (lambda + |e|^2 / 2) I)^-1 e,   q' = clamp(q + dq, lower, upper)

kept only where it lowers ``|e|`` (then ``lambda`` shrinks tenfold, else it grows tenfold and ``q``
stays): Levenberg-Marquardt with Sugihara's error-dependent damping, so no step makes a candidate worse
and one near a solution converges quadratically.

The 6x6 solve is Gauss-Jordan elimination written out (``J J^T + mu I`` is symmetric positive definite,
so no pivoting), because ONNX has no linear-solve operator. The link transforms of all six joints are one
affine expression in (cos, sin) of the joint angles with precomputed constant matrices, and the chain is six
matrix products, so a step is about 150 ONNX nodes. Near a singularity the damping bounds the step; the
clamp keeps the joints within their limits (a target outside them is met as closely as the clamped steps
allow).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from pipeline.geometry.robot import N_JOINTS, Robot
from pipeline.learning.models import IkNet, rotation_from_rpy

DEFAULT_STEPS = 16
DEFAULT_SEEDS = 16
DEFAULT_DAMPING = 1e-3
# Orientation rows are scaled by this (m/rad): 1 deg of orientation error weighs like 1.7 mm.
DEFAULT_ROTATION_WEIGHT_M = 0.1
# Seeds are drawn from the joint box shrunk by this fraction of each range at both ends (a seed on a limit
# starts clamped and converges worse).
SEED_INSET = 0.1
# Candidates whose weighted squared pose errors differ by less than this (m^2: (1 um)^2) count as equal.
TIE_M2 = 1e-12


def _script(fn: Callable) -> Callable:
    """torch.jit.script without its deprecation notice: a scripted loop is what the TorchScript-based ONNX
    exporter (pipeline.learning.onnx_export, ``dynamo=False``) turns into an ONNX Loop."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)
        return torch.jit.script(fn)


def workspace_seeds(robot: Robot, k: int, seed: int = 0, corners: bool = True) -> np.ndarray:
    """``k`` fixed joint configurations [k, 6] spread over the joint box (each joint's range inset by
    ``SEED_INSET`` at both ends): first up to 8 corners of (joint 2, joint 3) at 15 % / 85 % of their ranges
    with joint 5 at 30 % / 70 % (the arm folded back over itself, where a seed from the middle stops at a
    limit), then a seeded Latin hypercube (each joint's range covered in ``k - 8`` strata); without ``corners``
    the Latin hypercube alone (``k`` strata: the retry seeds, see RefinedIk)."""
    if k < 0:
        raise ValueError("k must be >= 0")
    lower, upper = np.asarray(robot.lower, dtype=np.float64), np.asarray(robot.upper, dtype=np.float64)
    span = upper - lower
    corners = np.array([[0.5, a, b, 0.5, c, 0.5] for a in (0.15, 0.85) for b in (0.15, 0.85) for c in (0.3, 0.7)])[
        : min(k, 8) if corners else 0
    ]
    n_lhs = k - len(corners)
    rng = np.random.default_rng([seed, 11])
    strata = np.stack([rng.permutation(n_lhs) for _ in range(N_JOINTS)], axis=1).reshape(n_lhs, N_JOINTS)
    u = SEED_INSET + (1.0 - 2.0 * SEED_INSET) * (strata + rng.uniform(0.0, 1.0, (n_lhs, N_JOINTS))) / max(n_lhs, 1)
    return lower + span * np.vstack([corners.reshape(-1, N_JOINTS), u])


def _link_constants(robot: Robot) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """B0, Bc, Bs [6, 4, 4] with link_i(theta) = B0_i + cos(theta) Bc_i + sin(theta) Bs_i (modified DH:
    RotX(alpha) TransX(a) RotZ(theta) TransZ(d), affine in cos and sin of theta)."""
    b0, bc, bs = (np.zeros((N_JOINTS, 4, 4)) for _ in range(3))
    for i, (a, alpha, d, _) in enumerate(robot.dh_table()):
        ca, sa = np.cos(alpha), np.sin(alpha)
        fixed = np.array([[1.0, 0.0, 0.0, a], [0.0, ca, -sa, 0.0], [0.0, sa, ca, 0.0], [0.0, 0.0, 0.0, 1.0]])
        c0 = np.zeros((4, 4))
        c0[2, 2], c0[2, 3], c0[3, 3] = 1.0, d, 1.0
        cc = np.zeros((4, 4))
        cc[0, 0] = cc[1, 1] = 1.0
        cs = np.zeros((4, 4))
        cs[0, 1], cs[1, 0] = -1.0, 1.0
        b0[i], bc[i], bs[i] = fixed @ c0, fixed @ cc, fixed @ cs
    return b0, bc, bs


@_script
def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Cross products over the last axis (size 3), as two gathers each (exports to plain ONNX ops)."""
    i1 = torch.tensor([1, 2, 0], dtype=torch.long, device=a.device)
    i2 = torch.tensor([2, 0, 1], dtype=torch.long, device=a.device)
    return torch.index_select(a, -1, i1) * torch.index_select(b, -1, i2) - torch.index_select(
        a, -1, i2
    ) * torch.index_select(b, -1, i1)


@_script
def _gauss_jordan_round(m: torch.Tensor, onehot: torch.Tensor, k: int) -> torch.Tensor:
    row = m[:, k : k + 1, :] / m[:, k : k + 1, k : k + 1]  # pivot row, leading 1
    return m - (m[:, :, k : k + 1] - onehot) * row  # zero column k elsewhere, row k becomes the pivot row


# x [N, 6] with a x = b for symmetric positive definite a [N, 6, 6], by Gauss-Jordan elimination on [a | b]
# (no pivoting needed for a positive definite matrix; ONNX has no linear-solve operator). ``eye``: 6x6 identity.
@_script
def _spd_solve6(a: torch.Tensor, b: torch.Tensor, eye: torch.Tensor) -> torch.Tensor:
    m = torch.cat([a, b[:, :, None]], dim=2)  # [N, 6, 7]
    m = _gauss_jordan_round(m, eye[:, 0:1], 0)
    m = _gauss_jordan_round(m, eye[:, 1:2], 1)
    m = _gauss_jordan_round(m, eye[:, 2:3], 2)
    m = _gauss_jordan_round(m, eye[:, 3:4], 3)
    m = _gauss_jordan_round(m, eye[:, 4:5], 4)
    m = _gauss_jordan_round(m, eye[:, 5:6], 5)
    return m[:, :, 6]


@_script
def _frames(
    q: torch.Tensor,
    offset: torch.Tensor,
    b0: torch.Tensor,
    bc: torch.Tensor,
    bs: torch.Tensor,
    base: torch.Tensor,
    tool: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Joint axes [N, 6, 3], points on them [N, 6, 3] and the tool frame [N, 4, 4] at joints q [N, 6].

    Joint i turns about the z axis of frame i, whose origin lies on that axis (RotZ TransZ keep both)."""
    theta = q + offset
    links = b0 + torch.cos(theta)[:, :, None, None] * bc + torch.sin(theta)[:, :, None, None] * bs
    f1 = base @ links[:, 0]
    f2 = f1 @ links[:, 1]
    f3 = f2 @ links[:, 2]
    f4 = f3 @ links[:, 3]
    f5 = f4 @ links[:, 4]
    f6 = f5 @ links[:, 5]
    frames = torch.stack([f1, f2, f3, f4, f5, f6], dim=1)
    return frames[:, :, 0:3, 2], frames[:, :, 0:3, 3], f6 @ tool


@_script
def _linearise(
    q: torch.Tensor,
    position: torch.Tensor,
    rotation: torch.Tensor,
    offset: torch.Tensor,
    b0: torch.Tensor,
    bc: torch.Tensor,
    bs: torch.Tensor,
    base: torch.Tensor,
    tool: torch.Tensor,
    w_rot: float,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Weighted pose error e [N, 6], its squared norm [N, 1] and the Jacobian [N, 6 rows, 6 joints] at q."""
    axes, origins, end = _frames(q, offset, b0, bc, bs, base, tool)
    p_end = end[:, 0:3, 3]
    j_pos = _cross(axes, p_end[:, None, :] - origins)  # [N, 6 joints, 3]
    jac = torch.cat([j_pos, axes * w_rot], dim=2).transpose(1, 2)
    # 0.5 * sum_k (column k of the reached rotation) x (column k of the target)
    e_rot = 0.5 * _cross(end[:, 0:3, 0:3].transpose(1, 2), rotation.transpose(1, 2)).sum(dim=1)
    err = torch.cat([position - p_end, e_rot * w_rot], dim=1)
    return err, (err * err).sum(dim=1, keepdim=True), jac


@_script
def _levenberg_marquardt(
    position: torch.Tensor,
    rotation: torch.Tensor,
    q: torch.Tensor,
    lower: torch.Tensor,
    upper: torch.Tensor,
    offset: torch.Tensor,
    b0: torch.Tensor,
    bc: torch.Tensor,
    bs: torch.Tensor,
    base: torch.Tensor,
    tool: torch.Tensor,
    w_rot: float,
    damping: float,
    steps: int,
) -> tuple[torch.Tensor, torch.Tensor]:
    """``steps`` LM steps from q [N, 6] (exported as one ONNX Loop); returns joints and squared errors [N, 1]."""
    eye = torch.eye(6, dtype=q.dtype, device=q.device)
    q = torch.minimum(torch.maximum(q, lower), upper)
    err, cost, jac = _linearise(q, position, rotation, offset, b0, bc, bs, base, tool, w_rot)
    lam = torch.zeros_like(cost) + damping * damping
    for _ in range(steps):
        # damping: lam (adaptive) + half the squared error (Sugihara's LM: large far away, ~0 at the pose)
        gram = jac @ jac.transpose(1, 2) + (lam + 0.5 * cost)[:, :, None] * eye
        dq = (jac.transpose(1, 2) @ _spd_solve6(gram, err, eye)[:, :, None])[:, :, 0]
        q_new = torch.minimum(torch.maximum(q + dq, lower), upper)
        err_new, cost_new, jac_new = _linearise(q_new, position, rotation, offset, b0, bc, bs, base, tool, w_rot)
        better = cost_new < cost  # [N, 1]
        q = torch.where(better, q_new, q)
        err = torch.where(better, err_new, err)
        jac = torch.where(better[:, :, None], jac_new, jac)
        cost = torch.where(better, cost_new, cost)
        lam = torch.clamp(torch.where(better, lam * 0.1, lam * 10.0), min=1e-12, max=1.0)
    return q, cost


class DlsRefiner(nn.Module):
    """``steps`` damped least-squares steps on one robot's FK: (pose [N, 6], joints [N, 6]) -> joints."""

    def __init__(
        self,
        robot: Robot,
        steps: int = DEFAULT_STEPS,
        damping: float = DEFAULT_DAMPING,
        rotation_weight_m: float = DEFAULT_ROTATION_WEIGHT_M,
    ) -> None:
        super().__init__()
        if steps < 0:
            raise ValueError("steps must be >= 0")
        self.steps = int(steps)
        self.damping = float(damping)
        self.rotation_weight_m = float(rotation_weight_m)
        dh = robot.dh_table()
        f64 = torch.float64  # kept in float64: float32 DH constants alone put the tool ~1e-8 m off
        for name, values in zip(("b0", "bc", "bs"), _link_constants(robot), strict=True):
            self.register_buffer(name, torch.as_tensor(values, dtype=f64))
        self.register_buffer("offset", torch.as_tensor(dh[:, 3], dtype=f64))
        self.register_buffer("base2world", torch.as_tensor(robot.base2world, dtype=f64))
        self.register_buffer("tool2flange", torch.as_tensor(robot.tool2flange, dtype=f64))
        self.register_buffer("lower", torch.as_tensor(robot.lower, dtype=f64))
        self.register_buffer("upper", torch.as_tensor(robot.upper, dtype=f64))
        # joint 1 turns about the z axis of base @ RotX(alpha_1) TransX(a_1): its inverse measures azimuths
        a1, alpha1 = dh[0, 0], dh[0, 1]
        ca, sa = np.cos(alpha1), np.sin(alpha1)
        fixed1 = np.array([[1.0, 0.0, 0.0, a1], [0.0, ca, -sa, 0.0], [0.0, sa, ca, 0.0], [0.0, 0.0, 0.0, 1.0]])
        self.register_buffer("joint1_frame_inv", torch.as_tensor(np.linalg.inv(robot.base2world @ fixed1), dtype=f64))
        self.register_buffer("flange_in_tool", torch.as_tensor(np.linalg.inv(robot.tool2flange)[0:3, 3], dtype=f64))

    def _constants(self, dtype: torch.dtype) -> tuple[torch.Tensor, ...]:
        return tuple(t.to(dtype) for t in (self.offset, self.b0, self.bc, self.bs, self.base2world, self.tool2flange))

    def flange_azimuth(self, position: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
        """Azimuth [N] about joint 1's axis of the flange (link 6's origin) of tool poses (position [N, 3],
        rotation [N, 3, 3]); turning joint 1 by x turns it by x whatever the other joints are."""
        inv = self.joint1_frame_inv.to(position.dtype)
        flange = position + (rotation @ self.flange_in_tool.to(position.dtype)[:, None])[:, :, 0]
        local = (inv[0:3, 0:3] @ flange[:, :, None])[:, :, 0] + inv[0:3, 3]
        # atan2 in float32: onnxruntime has no float64 Atan (a start angle needs no more than float32)
        return torch.atan2(local[:, 1].to(torch.float32), local[:, 0].to(torch.float32)).to(position.dtype)

    def frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Joint axes [N, 6, 3], points on them [N, 6, 3], the LED position [N, 3] and rotation [N, 3, 3]."""
        axes, origins, end = _frames(q, *self._constants(q.dtype))
        return axes, origins, end[:, 0:3, 3], end[:, 0:3, 0:3]

    def solve(self, pose: torch.Tensor, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Refined joints [N, 6] and their weighted squared pose errors [N, 1] (m^2, see the module doc)."""
        position, rotation = pose[:, 0:3], rotation_from_rpy(pose[:, 3:6])
        dtype = q.dtype
        return _levenberg_marquardt(
            position,
            rotation,
            q,
            self.lower.to(dtype),
            self.upper.to(dtype),
            *self._constants(dtype),
            self.rotation_weight_m,
            self.damping,
            self.steps,
        )

    def forward(self, pose: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Levenberg-Marquardt from the guess: a step is kept only where it lowers the pose error (the
        damping then shrinks), else the joints stay and the damping grows, so no step makes a row worse."""
        return self.solve(pose, q)[0]


class RefinedIk(nn.Module):
    """pose [N, 6] -> joints [N, 6] (what ik.onnx holds): the IK network's guess refined by ``DlsRefiner``;
    where that leaves a pose more than ``sqrt(TIE_M2)`` off, the fixed ``seeds`` [K, 6] (joint 1 aligned,
    see the module doc) are refined too and the candidate with the smallest weighted pose error is kept
    (the first of equals, the network's guess before the seeds: see ``TIE_M2``)."""

    def __init__(
        self,
        net: IkNet,
        refiner: DlsRefiner,
        seeds: np.ndarray | None = None,
        align_joint1: bool = True,
        retry_seeds: np.ndarray | None = None,
        retry_cost_m2: float = 1e-6,
    ) -> None:
        super().__init__()
        self.net = net
        self.refiner = refiner
        self.align_joint1 = bool(align_joint1)
        seeds = self._check_seeds(seeds)
        retry = self._check_seeds(retry_seeds)
        self.register_buffer("seeds", torch.as_tensor(seeds, dtype=torch.float64))
        self.register_buffer("retry_seeds", torch.as_tensor(retry, dtype=torch.float64))
        self.n_candidates = 1 + len(seeds)
        self.n_retry = len(retry)
        self.retry_cost_m2 = float(retry_cost_m2)
        self.register_buffer("seed_azimuth", self._azimuth(self.seeds))
        self.register_buffer("retry_azimuth", self._azimuth(self.retry_seeds))

    @staticmethod
    def _check_seeds(seeds: np.ndarray | None) -> np.ndarray:
        seeds = np.zeros((0, N_JOINTS)) if seeds is None else np.asarray(seeds, dtype=np.float64)
        if seeds.ndim != 2 or seeds.shape[1] != N_JOINTS:
            raise ValueError(f"seeds must have shape [K, {N_JOINTS}], got {seeds.shape}")
        return seeds

    def _azimuth(self, seeds: torch.Tensor) -> torch.Tensor:
        """Each seed's flange azimuth with joint 1 at 0."""
        with torch.no_grad():
            _, _, p_end, r_end = self.refiner.frames(seeds * torch.tensor([0.0, 1, 1, 1, 1, 1], dtype=torch.float64))
            return self.refiner.flange_azimuth(p_end, r_end)

    @property
    def config(self):  # the network's NetConfig (cards read it)
        return self.net.config

    def _best_of_seeds(
        self,
        pose: torch.Tensor,
        q0: torch.Tensor,
        cost0: torch.Tensor,
        fixed: torch.Tensor,
        fixed_azimuth: torch.Tensor,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Per pose [M] the best of the refined guess (q0, cost0) and the refined ``fixed`` seeds [K, 6] (see the
        class doc): joints [M, 6] and their weighted squared errors [M, 1]."""
        k = fixed.shape[0]
        zeros = 0.0 * q0[:, None, 0:1]  # [M, 1, 1]: broadcasts the fixed seeds over the (dynamic) batch
        seeds = fixed.to(q0.dtype)[None, :, :] + zeros
        if self.align_joint1:  # joint 1 of each seed turned so that its flange lies at the target's azimuth
            azimuth = self.refiner.flange_azimuth(pose[:, 0:3], rotation_from_rpy(pose[:, 3:6]))
            q1 = azimuth[:, None] - fixed_azimuth.to(q0.dtype)[None, :]
            q1 = q1 - 2.0 * torch.pi * torch.round(q1 / (2.0 * torch.pi))  # [-pi, pi], then a turn into the limits
            lower, upper = self.refiner.lower.to(q1.dtype)[0], self.refiner.upper.to(q1.dtype)[0]
            q1 = torch.where(q1 > upper, q1 - 2.0 * torch.pi, q1)
            q1 = torch.where(q1 < lower, q1 + 2.0 * torch.pi, q1)
            seeds = torch.cat([q1[:, :, None], seeds[:, :, 1:]], dim=2)
        poses = (pose[:, None, :] + zeros).expand(-1, k, -1)
        q, cost = self.refiner.solve(poses.reshape(-1, 6), seeds.reshape(-1, 6))
        q = torch.cat([q0[:, None, :], q.reshape(-1, k, 6)], dim=1)
        cost = torch.cat([cost0, cost.reshape(-1, k)], dim=1)
        # the first candidate within TIE_M2 of the smallest error: exact ties (two seeds on one solution,
        # or two solutions) then go by index, not by the last bits of rounding, so torch and onnxruntime agree
        near = (cost <= cost.min(dim=1, keepdim=True)[0] + TIE_M2).to(q.dtype)
        best = torch.argmax(near, dim=1, keepdim=True)  # [M, 1]: argmax gives the first maximum
        onehot = (torch.arange(k + 1, device=pose.device)[None, :] == best).to(q.dtype)
        return (q * onehot[:, :, None]).sum(dim=1), (cost * onehot).sum(dim=1, keepdim=True)

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        """The guess is refined first; only the poses it leaves more than sqrt(TIE_M2) off (weighted) are
        refined from the seeds too, as one compacted sub-batch (NonZero, Gather, ScatterND in the graph); then
        only the poses still more than sqrt(retry_cost_m2) off from the retry seeds, the same way."""
        q0, cost0 = self.refiner.solve(pose, self.net(pose))
        if self.n_candidates == 1 and self.n_retry == 0:
            return q0
        q, cost = q0, cost0
        if self.n_candidates > 1:
            rows = torch.nonzero(cost0[:, 0] > TIE_M2).reshape(-1)  # [M] poses the guess did not reach
            q_rows, cost_rows = self._best_of_seeds(
                pose.index_select(0, rows),
                q0.index_select(0, rows),
                cost0.index_select(0, rows),
                self.seeds,
                self.seed_azimuth,
            )
            q = q0.index_put((rows,), q_rows)
            if self.n_retry == 0:
                return q
            cost = cost0.index_put((rows,), cost_rows)
        # the retry seeds, only for the poses no candidate so far reaches within retry_cost_m2 (a few per mille)
        rows = torch.nonzero(cost[:, 0] > self.retry_cost_m2).reshape(-1)
        q_rows, _ = self._best_of_seeds(
            pose.index_select(0, rows),
            q.index_select(0, rows),
            cost.index_select(0, rows),
            self.retry_seeds,
            self.retry_azimuth,
        )
        return q.index_put((rows,), q_rows)


class ToleranceCheck(nn.Module):
    """(pose [N, 6], joints [N, 6]) -> bool [N]: true where the analytic FK of ``robot`` at the joints misses the
    pose by more than ``position_m`` (Euclidean) or ``orientation_deg`` (geodesic angle), or is not finite."""

    def __init__(self, robot: Robot, position_m: float, orientation_deg: float) -> None:
        super().__init__()
        if not position_m > 0 or not orientation_deg > 0:
            raise ValueError("tolerances must be > 0")
        self.fk = DlsRefiner(robot, 0)
        self.position_m2 = float(position_m) ** 2
        self.min_cos = float(np.cos(np.radians(orientation_deg)))

    def forward(self, pose: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        _, _, position, rotation = self.fk.frames(q)
        distance2 = ((position - pose[:, 0:3]) ** 2).sum(dim=1)
        # cos of the geodesic angle between the rotations: (trace(R^T R*) - 1) / 2
        cos = ((rotation * rotation_from_rpy(pose[:, 3:6])).sum(dim=(1, 2)) - 1.0) / 2.0
        within = (distance2 <= self.position_m2) & (cos >= self.min_cos)  # False for NaN
        return torch.logical_not(within)


class FlaggedIk(nn.Module):
    """pose [N, 6] -> (joints [N, 6], no_solution bool [N]): what ik.onnx holds.

    ``ik`` gives the joints; ``no_solution`` is ``ToleranceCheck`` at those joints rounded to float32 (the
    joints a caller reads from the graph's float32 output), so a caller that recomputes the analytic FK of what
    it received finds exactly the flagged poses beyond the tolerance (up to float64 rounding at the boundary).
    """

    def __init__(self, ik: nn.Module, check: ToleranceCheck) -> None:
        super().__init__()
        self.ik = ik
        self.check = check

    @property
    def config(self):  # the network's NetConfig (cards read it)
        return self.ik.config

    @property
    def net(self) -> IkNet:
        return self.ik.net if isinstance(self.ik, RefinedIk) else self.ik

    def forward(self, pose: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        q = self.ik(pose)
        q_out = q.to(torch.float32).to(q.dtype)
        return q, self.check(pose, q_out)
