"""IK that reaches the pose: the network's guess, then damped least-squares steps on the analytic FK.

A network alone lands a few millimetres from the requested pose (more behind the base, where the arm
switches IK branches). ``RefinedIk`` wraps a trained ``IkNet`` and runs ``steps`` Gauss-Newton steps with
Levenberg damping on the robot's modified-DH kinematics (nominal or calibrated), all in plain tensor ops,
so the steps are part of the exported ``ik.onnx`` (input [N, 6] pose -> [N, 6] joints, as CONTRACT says).

One step, for the 6x6 geometric Jacobian ``J`` (rows: position in m, orientation in rad times
``rotation_weight_m``) and the pose error ``e`` (position difference; orientation as
``0.5 * sum_k r_k x r*_k`` of the rotation columns)::

    dq = J^T (J J^T + (lambda + |e|^2 / 2) I)^-1 e,   q' = clamp(q + dq, lower, upper)

kept only where it lowers ``|e|`` (then ``lambda`` shrinks tenfold, else it grows tenfold and ``q``
stays): Levenberg-Marquardt with Sugihara's error-dependent damping, so a poor network guess (behind
the base, a branch switch) is never made worse and a good one converges quadratically.

The 6x6 solve is Gauss-Jordan elimination written out (``J J^T + lambda^2 I`` is symmetric positive
definite, so no pivoting), because ONNX has no linear-solve operator. Near a singularity the damping bounds the step;
the clamp keeps the joints within their limits (a target outside them is met as closely as the
clamped steps allow).
"""

from __future__ import annotations

import math

import torch
from torch import nn

from pipeline.models import IkNet, rotation_from_rpy
from pipeline.robot import N_JOINTS, Robot

DEFAULT_STEPS = 8
DEFAULT_DAMPING = 1e-3
# Orientation rows are scaled by this (m/rad): 1 deg of orientation error weighs like 1.7 mm.
DEFAULT_ROTATION_WEIGHT_M = 0.1


def _cross(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Cross products of [..., 3] tensors, written out (exports to plain ONNX ops)."""
    ax, ay, az = a[..., 0], a[..., 1], a[..., 2]
    bx, by, bz = b[..., 0], b[..., 1], b[..., 2]
    return torch.stack([ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx], dim=-1)


def spd_solve(a: torch.Tensor, b: torch.Tensor, n: int = 6) -> torch.Tensor:
    """x [N, n] with a x = b for symmetric positive definite a [N, n, n], by Gauss-Jordan elimination.

    ONNX has no linear-solve operator. Elimination on the augmented [a | b] needs no pivoting for a
    positive definite matrix, and each of its ``n`` rounds is a handful of whole-matrix ops, so the
    graph stays small (``n`` is a Python int: tracing unrolls the loop).
    """
    m = torch.cat([a, b[:, :, None]], dim=2)  # [N, n, n + 1]
    for k in range(n):
        row = m[:, k : k + 1, :] / m[:, k : k + 1, k : k + 1]  # pivot row, leading 1
        onehot = torch.eye(n, dtype=a.dtype, device=a.device)[:, k : k + 1]
        m = m - (m[:, :, k : k + 1] - onehot) * row  # zero column k elsewhere, row k becomes the pivot row
    return m[:, :, n]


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
        fixed = []
        for a, alpha in zip(dh[:, 0], dh[:, 1], strict=True):
            ca, sa = math.cos(alpha), math.sin(alpha)
            fixed.append([[1.0, 0.0, 0.0, a], [0.0, ca, -sa, 0.0], [0.0, sa, ca, 0.0], [0.0, 0.0, 0.0, 1.0]])
        f32 = torch.float32
        self.register_buffer("fixed", torch.as_tensor(fixed, dtype=f32))  # [6, 4, 4] RotX(alpha) TransX(a)
        self.register_buffer("d", torch.as_tensor(dh[:, 2], dtype=f32))
        self.register_buffer("offset", torch.as_tensor(dh[:, 3], dtype=f32))
        self.register_buffer("base2world", torch.as_tensor(robot.base2world, dtype=f32))
        self.register_buffer("tool2flange", torch.as_tensor(robot.tool2flange, dtype=f32))
        self.register_buffer("lower", torch.as_tensor(robot.lower, dtype=torch.float32))
        self.register_buffer("upper", torch.as_tensor(robot.upper, dtype=torch.float32))

    def frames(self, q: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Joint axes [N, 6, 3] and origins [N, 6, 3], the LED position [N, 3] and rotation [N, 3, 3].

        The chain is kept as columns (x, y, z axes and origin, [N, 3] each): a link's constant part
        RotX(alpha) TransX(a) is one product with a constant 3x4, RotZ(theta) TransZ(d) is written out.
        """
        theta = q + self.offset
        c, s = torch.cos(theta), torch.sin(theta)
        frame = self.base2world[0:3, :] + 0.0 * q[:, 0:1, None]  # [N, 3, 4]: columns x, y, z, origin
        axes, origins = [], []
        for i in range(N_JOINTS):
            fixed = frame @ self.fixed[i]  # RotX(alpha_i) TransX(a_i)
            x, y, z, o = fixed[:, :, 0], fixed[:, :, 1], fixed[:, :, 2], fixed[:, :, 3]
            axes.append(z)
            origins.append(o)
            ci, si = c[:, i : i + 1], s[:, i : i + 1]
            frame = torch.stack([ci * x + si * y, ci * y - si * x, z, o + self.d[i] * z], dim=2)
        end = frame @ self.tool2flange
        return torch.stack(axes, dim=1), torch.stack(origins, dim=1), end[:, :, 3], end[:, :, 0:3]

    def linearise(
        self, q: torch.Tensor, position: torch.Tensor, rotation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Weighted pose error e [N, 6], its squared norm [N, 1] and the Jacobian [N, 6 rows, 6 joints] at q."""
        axes, origins, p_end, r_end = self.frames(q)
        j_pos = _cross(axes, p_end[:, None, :] - origins)  # [N, 6 joints, 3]
        jac = torch.cat([j_pos, axes * self.rotation_weight_m], dim=2).transpose(1, 2)
        e_rot = 0.5 * (
            _cross(r_end[:, :, 0], rotation[:, :, 0])
            + _cross(r_end[:, :, 1], rotation[:, :, 1])
            + _cross(r_end[:, :, 2], rotation[:, :, 2])
        )
        err = torch.cat([position - p_end, e_rot * self.rotation_weight_m], dim=1)
        return err, (err * err).sum(dim=1, keepdim=True), jac

    def forward(self, pose: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        """Levenberg-Marquardt from the guess: a step is kept only where it lowers the pose error (the
        damping then shrinks), else the joints stay and the damping grows, so no step makes a row worse."""
        position, rotation = pose[:, 0:3], rotation_from_rpy(pose[:, 3:6])
        lower, upper = self.lower.to(q.dtype), self.upper.to(q.dtype)
        eye = torch.eye(6, dtype=q.dtype, device=q.device)
        q = torch.minimum(torch.maximum(q, lower), upper)
        err, cost, jac = self.linearise(q, position, rotation)
        lam = torch.zeros_like(cost) + self.damping**2
        for _ in range(self.steps):
            # damping: lam (adaptive) + half the squared error (Sugihara's LM: large far away, ~0 at the pose)
            gram = jac @ jac.transpose(1, 2) + (lam + 0.5 * cost)[:, :, None] * eye
            dq = (jac.transpose(1, 2) @ spd_solve(gram, err, 6)[:, :, None])[:, :, 0]
            q_new = torch.minimum(torch.maximum(q + dq, lower), upper)
            err_new, cost_new, jac_new = self.linearise(q_new, position, rotation)
            better = (cost_new < cost).to(q.dtype)  # [N, 1]
            q = better * q_new + (1.0 - better) * q
            err = better * err_new + (1.0 - better) * err
            jac = better[:, :, None] * jac_new + (1.0 - better[:, :, None]) * jac
            cost = better * cost_new + (1.0 - better) * cost
            lam = torch.clamp(lam * (better * 0.1 + (1.0 - better) * 10.0), min=1e-12, max=1.0)
        return q


class RefinedIk(nn.Module):
    """pose [N, 6] -> joints [N, 6]: the IK network's guess refined by ``DlsRefiner`` (what ik.onnx holds)."""

    def __init__(self, net: IkNet, refiner: DlsRefiner) -> None:
        super().__init__()
        self.net = net
        self.refiner = refiner

    @property
    def config(self):  # the network's NetConfig (cards read it)
        return self.net.config

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        return self.refiner(pose, self.net(pose))
