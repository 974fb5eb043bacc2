"""FK and IK networks (PyTorch) whose ``forward`` is exactly what goes into the ONNX graphs.

Both take and return raw values (CONTRACT: joints in rad, pose as x, y, z in m and roll, pitch, yaw in
rad with R = Rz(yaw) Ry(pitch) Rx(roll)); every normalisation step lives inside the modules as buffers.

Two architectures:

- ``seed``: the seed's Keras regressor, 6-128-64-6 ReLU on standardised raw inputs, linear raw outputs
  (roll, pitch, yaw regressed directly, so a yaw near +-pi is an average of +pi and -pi). Kept as baseline.
- ``default``: wrap-free inputs and outputs. FK sees sin/cos of the joints and predicts the position
  (standardised) plus the first two columns of the rotation matrix (the continuous "6D" rotation form);
  Gram-Schmidt and an atan2 extraction in the graph give roll, pitch, yaw. IK sees the standardised position
  and the nine rotation-matrix entries built from roll, pitch, yaw in the graph, predicts joints as a
  fraction of each joint's range and clamps them to the joint limits on export.

``TorchKinematics`` is a differentiable copy of pipeline.geometry.kinematics (modified DH), used to train IK on
FK(IK(pose)) against the pose, which is indifferent to which of the arm's IK branches the network picks.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from pipeline.errors import ConfigError
from pipeline.geometry.robot import N_JOINTS, Robot
from pipeline.geometry.transforms import FloatArray

ARCHITECTURES = ("default", "seed")
ACTIVATIONS: dict[str, type[nn.Module]] = {"relu": nn.ReLU, "silu": nn.SiLU, "gelu": nn.GELU, "tanh": nn.Tanh}
SEED_HIDDEN = (128, 64)


@dataclass(frozen=True)
class NetConfig:
    """Shape of one network: architecture, hidden widths and activation."""

    architecture: str = "default"
    hidden: tuple[int, ...] = (256, 256, 256, 256)
    activation: str = "silu"

    def __post_init__(self) -> None:
        if self.architecture not in ARCHITECTURES:
            raise ConfigError(f"unknown architecture {self.architecture!r} (known: {', '.join(ARCHITECTURES)})")
        if self.activation not in ACTIVATIONS:
            raise ConfigError(f"unknown activation {self.activation!r} (known: {', '.join(ACTIVATIONS)})")
        if not self.hidden or any(int(w) < 1 for w in self.hidden):
            raise ConfigError(f"hidden layer widths must be positive integers, got {list(self.hidden)}")

    @classmethod
    def seed(cls) -> NetConfig:
        return cls(architecture="seed", hidden=SEED_HIDDEN, activation="relu")


def safe_scale(std: FloatArray, floor: float | FloatArray) -> FloatArray:
    """Standard deviations made safe to divide by: ``sqrt(std^2 + floor^2)``.

    A (near-)constant training feature then gets scale ~``floor`` instead of ~0 (the seed's joint_6 scale
    was 4e-19, which turns any new value into ~1e18), so an input that moves by ``d`` at inference moves
    the network's input by at most ``d / floor``.
    """
    std = np.asarray(std, dtype=np.float64)
    return np.sqrt(std**2 + np.asarray(floor, dtype=np.float64) ** 2)


def mlp(n_in: int, hidden: tuple[int, ...], n_out: int, activation: str) -> nn.Sequential:
    layers: list[nn.Module] = []
    width = n_in
    for h in hidden:
        layers += [nn.Linear(width, int(h)), ACTIVATIONS[activation]()]
        width = int(h)
    layers.append(nn.Linear(width, n_out))
    return nn.Sequential(*layers)


def _buffer(values: FloatArray) -> torch.Tensor:
    return torch.as_tensor(np.asarray(values, dtype=np.float32))


# --- rotation helpers (torch, batch-first, exportable to ONNX with plain ops) ---------------------------


def rotation_from_rpy(rpy: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [N, 3, 3] from roll, pitch, yaw [N, 3] (R = Rz Ry Rx), as pipeline.geometry.transforms."""
    cr, cp, cy = torch.cos(rpy[:, 0]), torch.cos(rpy[:, 1]), torch.cos(rpy[:, 2])
    sr, sp, sy = torch.sin(rpy[:, 0]), torch.sin(rpy[:, 1]), torch.sin(rpy[:, 2])
    rows = [
        torch.stack([cy * cp, cy * sp * sr - sy * cr, cy * sp * cr + sy * sr], dim=1),
        torch.stack([sy * cp, sy * sp * sr + cy * cr, sy * sp * cr - cy * sr], dim=1),
        torch.stack([-sp, cp * sr, cp * cr], dim=1),
    ]
    return torch.stack(rows, dim=1)


def rotation_from_6d(six: torch.Tensor) -> torch.Tensor:
    """Rotation matrices [N, 3, 3] from two (unnormalised) columns [N, 6] by Gram-Schmidt."""
    a1, a2 = six[:, 0:3], six[:, 3:6]
    b1 = a1 / torch.sqrt((a1 * a1).sum(dim=1, keepdim=True) + 1e-12)
    a2 = a2 - (b1 * a2).sum(dim=1, keepdim=True) * b1
    b2 = a2 / torch.sqrt((a2 * a2).sum(dim=1, keepdim=True) + 1e-12)
    b3 = torch.linalg.cross(b1, b2, dim=1)
    return torch.stack([b1, b2, b3], dim=2)


def rpy_from_rotation(r: torch.Tensor) -> torch.Tensor:
    """Roll, pitch, yaw [N, 3] from rotations [N, 3, 3]: the seed's regular branch.

    The seed's pitch = +-pi/2 branch needs R00 = R10 = 0 exactly (1e-9 in pipeline.geometry.transforms), which a
    network output never hits; at such a pose atan2(0, 0) = 0 here gives yaw 0 as the seed does.
    """
    pitch = torch.atan2(-r[:, 2, 0], torch.sqrt(r[:, 0, 0] ** 2 + r[:, 1, 0] ** 2))
    yaw = torch.atan2(r[:, 1, 0], r[:, 0, 0])
    roll = torch.atan2(r[:, 2, 1], r[:, 2, 2])
    return torch.stack([roll, pitch, yaw], dim=1)


class TorchKinematics(nn.Module):
    """Differentiable modified-DH forward kinematics of one robot: joints [N, 6] -> tool2world [N, 4, 4]."""

    def __init__(self, robot: Robot) -> None:
        super().__init__()
        dh = robot.dh_table()
        self.register_buffer("a", _buffer(dh[:, 0]))
        self.register_buffer("d", _buffer(dh[:, 2]))
        self.register_buffer("offset", _buffer(dh[:, 3]))
        self.register_buffer("cos_alpha", _buffer(np.cos(dh[:, 1])))
        self.register_buffer("sin_alpha", _buffer(np.sin(dh[:, 1])))
        self.register_buffer("base2world", _buffer(robot.base2world))
        self.register_buffer("tool2flange", _buffer(robot.tool2flange))

    def forward(self, q: torch.Tensor) -> torch.Tensor:
        n = q.shape[0]
        theta = q + self.offset
        ct, st = torch.cos(theta), torch.sin(theta)
        zeros, ones = torch.zeros_like(ct[:, 0]), torch.ones_like(ct[:, 0])
        out = self.base2world.expand(n, 4, 4)
        for i in range(N_JOINTS):
            ca, sa, a, d = self.cos_alpha[i], self.sin_alpha[i], self.a[i], self.d[i]
            c, s = ct[:, i], st[:, i]
            link = torch.stack(
                [
                    torch.stack([c, -s, zeros, zeros + a], dim=1),
                    torch.stack([s * ca, c * ca, zeros - sa, zeros - sa * d], dim=1),
                    torch.stack([s * sa, c * sa, zeros + ca, zeros + ca * d], dim=1),
                    torch.stack([zeros, zeros, zeros, ones], dim=1),
                ],
                dim=1,
            )
            out = out @ link
        return out @ self.tool2flange


# --- FK --------------------------------------------------------------------------------------------------


class FkNet(nn.Module):
    """joints [N, 6] (rad, raw) -> pose [N, 6] (x, y, z m; roll, pitch, yaw rad), world frame.

    With ``base`` (a robot; default architecture only) the network is a residual on that robot's analytic FK:
    the head is the analytic pose (standardised position, first two rotation columns) plus the MLP's output,
    whose last layer starts at zero, so an untrained net is exactly the analytic FK and training learns only
    what the labels add to it (camera-measured positions; nothing for FK labels of the same robot).
    """

    def __init__(
        self,
        config: NetConfig,
        feature_mean: FloatArray,
        feature_scale: FloatArray,
        target_mean: FloatArray,
        target_scale: FloatArray,
        base: Robot | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        n_features = 6 if config.architecture == "seed" else 12
        n_head = 6 if config.architecture == "seed" else 9
        if np.shape(feature_mean) != (n_features,) or np.shape(feature_scale) != (n_features,):
            raise ValueError(f"feature normalisation must have shape [{n_features}]")
        n_scaled = 6 if config.architecture == "seed" else 3  # default: only the position is standardised
        if np.shape(target_mean) != (n_scaled,) or np.shape(target_scale) != (n_scaled,):
            raise ValueError(f"target normalisation must have shape [{n_scaled}]")
        self.register_buffer("feature_mean", _buffer(feature_mean))
        self.register_buffer("feature_scale", _buffer(feature_scale))
        self.register_buffer("target_mean", _buffer(target_mean))
        self.register_buffer("target_scale", _buffer(target_scale))
        self.net = mlp(n_features, config.hidden, n_head, config.activation)
        if base is not None and config.architecture == "seed":
            raise ValueError("the seed architecture has no analytic base")
        self.base = TorchKinematics(base) if base is not None else None
        if self.base is not None:  # residual: the untrained net is the analytic FK
            last = self.net[-1]
            assert isinstance(last, nn.Linear)
            nn.init.zeros_(last.weight)
            nn.init.zeros_(last.bias)

    @property
    def residual(self) -> bool:
        return self.base is not None

    @staticmethod
    def features(q: torch.Tensor, architecture: str) -> torch.Tensor:
        if architecture == "seed":
            return q
        return torch.cat([torch.sin(q), torch.cos(q)], dim=1)

    def base_head(self, q: torch.Tensor) -> torch.Tensor:
        """The analytic FK as a head: standardised position and the first two rotation columns."""
        assert self.base is not None
        t = self.base(q)
        position = (t[:, 0:3, 3] - self.target_mean) / self.target_scale
        return torch.cat([position, t[:, 0:3, 0], t[:, 0:3, 1]], dim=1)

    def head(self, q: torch.Tensor) -> torch.Tensor:
        """The network's normalised output (what the training loss compares)."""
        x = (self.features(q, self.config.architecture) - self.feature_mean) / self.feature_scale
        out = self.net(x)
        return out if self.base is None else out + self.base_head(q)

    def pose_from_head(self, head: torch.Tensor) -> torch.Tensor:
        if self.config.architecture == "seed":
            return head * self.target_scale + self.target_mean
        position = head[:, 0:3] * self.target_scale + self.target_mean
        # atan2 in float32: onnxruntime has no float64 Atan (the graph computes the rest in float64)
        rpy = rpy_from_rotation(rotation_from_6d(head[:, 3:9]).to(torch.float32)).to(head.dtype)
        return torch.cat([position, rpy], dim=1)

    def forward(self, joints: torch.Tensor) -> torch.Tensor:
        return self.pose_from_head(self.head(joints))


def fk_targets(pose: FloatArray, architecture: str) -> FloatArray:
    """Un-normalised training targets from poses [N, 6]: the pose itself (seed) or position + 6D rotation."""
    pose = np.asarray(pose, dtype=np.float64)
    if architecture == "seed":
        return pose
    from pipeline.geometry.transforms import matrix_from_rpy

    r = matrix_from_rpy(pose[:, 3:6])
    return np.concatenate([pose[:, 0:3], r[:, :, 0], r[:, :, 1]], axis=1)


# --- IK --------------------------------------------------------------------------------------------------


class IkNet(nn.Module):
    """pose [N, 6] (x, y, z m; roll, pitch, yaw rad) -> joints [N, 6] (rad), within the joint limits."""

    def __init__(
        self,
        config: NetConfig,
        feature_mean: FloatArray,
        feature_scale: FloatArray,
        joint_lower: FloatArray,
        joint_upper: FloatArray,
        joint_mean: FloatArray | None = None,
        joint_scale: FloatArray | None = None,
    ) -> None:
        super().__init__()
        self.config = config
        n_features = 6 if config.architecture == "seed" else 12
        if np.shape(feature_mean) != (n_features,) or np.shape(feature_scale) != (n_features,):
            raise ValueError(f"feature normalisation must have shape [{n_features}]")
        lower, upper = np.asarray(joint_lower, np.float64), np.asarray(joint_upper, np.float64)
        if joint_mean is None or joint_scale is None:  # default: a fraction of each joint's range
            joint_mean, joint_scale = (upper + lower) / 2, np.maximum((upper - lower) / 2, 1e-3)
        self.register_buffer("feature_mean", _buffer(feature_mean))
        self.register_buffer("feature_scale", _buffer(feature_scale))
        self.register_buffer("joint_mean", _buffer(joint_mean))
        self.register_buffer("joint_scale", _buffer(joint_scale))
        self.register_buffer("joint_lower", _buffer(lower))
        self.register_buffer("joint_upper", _buffer(upper))
        self.net = mlp(n_features, config.hidden, N_JOINTS, config.activation)

    @staticmethod
    def features(pose: torch.Tensor, architecture: str) -> torch.Tensor:
        if architecture == "seed":
            return pose
        r = rotation_from_rpy(pose[:, 3:6]).reshape(-1, 9)
        return torch.cat([pose[:, 0:3], r], dim=1)

    def head(self, pose: torch.Tensor) -> torch.Tensor:
        x = (self.features(pose, self.config.architecture) - self.feature_mean) / self.feature_scale
        return self.net(x)

    def joints_from_head(self, head: torch.Tensor) -> torch.Tensor:
        return head * self.joint_scale + self.joint_mean

    def forward(self, pose: torch.Tensor) -> torch.Tensor:
        q = self.joints_from_head(self.head(pose))
        if self.config.architecture == "seed":
            return q
        return torch.minimum(torch.maximum(q, self.joint_lower), self.joint_upper)


def ik_features_numpy(pose: FloatArray, architecture: str) -> FloatArray:
    """The IK network's un-normalised input features, in numpy (to fit the normalisation)."""
    pose = np.asarray(pose, dtype=np.float64)
    if architecture == "seed":
        return pose
    from pipeline.geometry.transforms import matrix_from_rpy

    return np.concatenate([pose[:, 0:3], matrix_from_rpy(pose[:, 3:6]).reshape(-1, 9)], axis=1)


def fk_features_numpy(q: FloatArray, architecture: str) -> FloatArray:
    q = np.asarray(q, dtype=np.float64)
    if architecture == "seed":
        return q
    return np.concatenate([np.sin(q), np.cos(q)], axis=1)


def n_parameters(module: nn.Module) -> int:
    return int(sum(p.numel() for p in module.parameters()))
