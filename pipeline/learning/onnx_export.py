"""ONNX export and the files that go beside the models.

- ``fk.onnx`` / ``ik.onnx``: raw values in and out (CONTRACT), normalisation and the sin/cos -> atan2
  conversion inside the graph, dynamic batch axis, inputs named ``joints`` / ``pose``; each file describes
  itself (doc strings with fields, units and frame; ``armpipe.*`` metadata: :func:`self_description`).
- ``fk.card.json`` / ``ik.card.json``: what the model takes and gives (names, units), the data it saw
  (hash, counts), its parameters and its validation figures.
- ``scaler_params.json``: the seed's StandardScaler file (mean, scale, var, n_samples_seen of the raw
  joints over the training rows) for the lab's existing training script and C++ node. The ONNX models do
  not need it; ``scale`` is the blow-up-safe scale (see pipeline.learning.models.safe_scale).
- ``<split>.csv``: a split's accepted rows with the seed's 15 columns, in the seed's order.
"""

from __future__ import annotations

import copy
import hashlib
import io
import warnings
from pathlib import Path
from typing import Any

import numpy as np
import onnx
import pandas as pd
import torch
from torch import nn

from pipeline.errors import DataError
from pipeline.io.atomic import write_bytes_atomic, write_json_atomic, write_text_atomic
from pipeline.io.tables import CAMERA_COLUMNS, JOINT_COLUMNS, POSE_COLUMNS

ONNX_OPSET = 17
SEED_CSV_COLUMNS = (*JOINT_COLUMNS, *POSE_COLUMNS, *CAMERA_COLUMNS)
POSE_FIELDS = ("x", "y", "z", "roll", "pitch", "yaw")
POSE_UNITS = ("m", "m", "m", "rad", "rad", "rad")
MODEL_IO = {
    "fk": {"input": "joints", "output": "pose"},
    "ik": {"input": "pose", "output": "joints"},
}
# ik.onnx's second output (added after CONTRACT's [N, 6] joints, which stay the first): bool [N], true where the
# returned joints' analytic FK misses the requested pose by more than the tolerance (pipeline.learning.ik_refine)
IK_FLAG_OUTPUT = "no_solution"


class Float64Inside(nn.Module):
    """float32 [N, 6] in and out, float64 in between: the graph the ONNX files hold.

    A float32 graph of a 256x4 network differs from torch's float32 by up to ~2e-5 (different
    accumulation order in the matrix products, approximated sigmoids); computed in float64 both
    agree to the final rounding, and a C++ node still feeds and reads float32.
    """

    def __init__(self, module: nn.Module) -> None:
        super().__init__()
        self.inner = copy.deepcopy(module).to("cpu").double().eval()

    def forward(self, x: torch.Tensor) -> torch.Tensor | tuple[torch.Tensor, ...]:
        out = self.inner(x.to(torch.float64))
        if isinstance(out, tuple):  # (values, flags...): the values in float32, the flags as they are
            return (out[0].to(torch.float32), *out[1:])
        return out.to(torch.float32)


def first_output(out: torch.Tensor | tuple[torch.Tensor, ...]) -> torch.Tensor:
    """The [N, 6] values of a module's output (a flagged IK returns (joints, no_solution))."""
    return out[0] if isinstance(out, tuple) else out


def export_onnx(
    module: nn.Module,
    path: str | Path,
    input_name: str,
    output_name: str,
    extra_outputs: tuple[str, ...] = (),
    description: dict[str, Any] | None = None,
) -> Path:
    """Export ``module`` ([N, 6] -> [N, 6], plus ``extra_outputs`` [N] where the module returns a tuple) to ONNX,
    float32 at the ends, dynamic batch axis, atomically; ``description`` (:func:`self_description`) goes into
    the file's doc strings and metadata, so the file alone says what it takes and gives.

    The graph computes in float64 inside (Float64Inside). Uses the TorchScript-based exporter
    (``dynamo=False``): it runs offline and writes the same bytes for the same weights.
    """
    outputs = [output_name, *extra_outputs]
    wrapped = Float64Inside(module)
    example = torch.zeros(2, 6, dtype=torch.float32)
    buffer = io.BytesIO()
    with torch.no_grad(), warnings.catch_warnings():
        warnings.simplefilter("ignore", DeprecationWarning)  # the TorchScript exporter's notice
        torch.onnx.export(
            wrapped,
            (example,),
            buffer,
            input_names=[input_name],
            output_names=outputs,
            dynamic_axes={input_name: {0: "N"}, **{name: {0: "N"} for name in outputs}},
            opset_version=ONNX_OPSET,
            do_constant_folding=True,
            dynamo=False,
        )
    model = onnx.load_from_string(buffer.getvalue())
    changed = _declare_output_shapes(model, output_name)
    if description is not None:
        describe_model(model, description)
        changed = True
    onnx.checker.check_model(model)
    return write_bytes_atomic(path, model.SerializeToString(deterministic=True) if changed else buffer.getvalue())


METADATA_PREFIX = "armpipe."


def self_description(
    kind: str, io: dict[str, Any], robot_name: str, labels: dict[str, Any], data: dict[str, Any], **extra: Any
) -> dict[str, Any]:
    """What an exported model says about itself (doc strings and ``armpipe.*`` metadata): its inputs and outputs
    with fields, units and frame (``io``: :func:`io_description`), the arm, the labels and the training data's
    hashes; the model card beside it (``<kind>.card.json``) holds the rest. No paths or times: the same
    training writes the same bytes."""
    from pipeline import __version__

    def field_text(entry: dict[str, Any]) -> str:
        fields = entry.get("fields")
        if not fields:
            shape = "[" + ", ".join(str(d) for d in entry["shape"]) + "]"
            return f"{entry['dtype']} {shape}: {entry.get('meaning', '')}".rstrip(": ")
        named = ", ".join(f"{f} ({u})" for f, u in zip(fields, entry["units"], strict=True))
        where = f", {entry['frame']} frame, {entry['orientation']}" if "frame" in entry else ""
        order = f", {entry['order']} order" if "order" in entry else ""
        return f"{entry['dtype']} [N, {len(fields)}]: {named}{order}{where}"

    purpose = {"fk": "forward kinematics (joints -> pose)", "ik": "inverse kinematics (pose -> joints)"}[kind]
    ins, outs = io["inputs"], io["outputs"]
    doc = (
        f"armpipe {kind} model of the arm {robot_name}: {purpose}. "
        + " ".join(f"Input '{e['name']}': {field_text(e)}." for e in ins)
        + " "
        + " ".join(f"Output '{e['name']}': {field_text(e)}." for e in outs)
        + " Raw values in and out: any normalisation is inside the graph."
        + f" Labels: position {labels.get('position')}, orientation {labels.get('orientation')}"
        + f" (label source {data.get('label_source')}). Model card: {kind}.card.json."
    )
    metadata = {
        "version": __version__,
        "model": kind,
        "robot": robot_name,
        "io": io,
        "labels": labels,
        "label_source": data.get("label_source"),
        "train_rows": data.get("train_rows"),
        "synthetic_rows": data.get("synthetic_rows"),
        "train_hash": data.get("train_hash"),
        "val_hash": data.get("val_hash"),
        "card": f"{kind}.card.json",
        **extra,
    }
    return {
        "doc": doc,
        "values": {e["name"]: field_text(e) for e in (*ins, *outs)},
        "metadata": metadata,
    }


def describe_model(model: onnx.ModelProto, description: dict[str, Any]) -> None:
    """Write :func:`self_description` into ``model``: model and graph doc strings, each input's and output's
    doc string, and one ``armpipe.<key>`` metadata entry per key (JSON text for anything not a string)."""
    import json

    model.doc_string = description["doc"]
    model.graph.doc_string = description["doc"]
    for value in (*model.graph.input, *model.graph.output):
        value.doc_string = description["values"].get(value.name, "")
    del model.metadata_props[:]
    for key, value in description["metadata"].items():
        entry = model.metadata_props.add()
        entry.key = METADATA_PREFIX + key
        entry.value = value if isinstance(value, str) else json.dumps(value, sort_keys=True)


def model_description(path_or_model: str | Path | onnx.ModelProto) -> dict[str, Any]:
    """The ``armpipe.*`` metadata of an exported model, JSON values decoded ({} for a file without any)."""
    import json

    model = path_or_model if isinstance(path_or_model, onnx.ModelProto) else onnx.load(str(path_or_model))
    out: dict[str, Any] = {}
    for entry in model.metadata_props:
        if entry.key.startswith(METADATA_PREFIX):
            key = entry.key[len(METADATA_PREFIX) :]
            try:
                out[key] = json.loads(entry.value)
            except ValueError:
                out[key] = entry.value
    return out


def _declare_output_shapes(model: onnx.ModelProto, output_name: str) -> bool:
    """Declare the CONTRACT's output shapes, [N, 6] for ``output_name`` and [N] for the rest, where the exporter
    left a dimension symbolic (the refined IK's joints came out as [N, "Castjoints_dim_1"]): a C++ node that
    sizes its buffers from the model's declared shapes reads 6, not -1. True when something was changed."""
    changed = False
    for out in model.graph.output:
        dims = out.type.tensor_type.shape.dim
        for dim in dims[1:] if out.name == output_name else ():
            if dim.dim_value != 6:
                dim.Clear()
                dim.dim_value = 6
                changed = True
    return changed


def onnx_session(path: str | Path):
    """An onnxruntime CPU session with one thread (deterministic, what a small C++ node would run)."""
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = 1
    options.inter_op_num_threads = 1
    options.log_severity_level = 3
    return ort.InferenceSession(str(path), sess_options=options, providers=["CPUExecutionProvider"])


def run_onnx_outputs(path_or_session: Any, values: np.ndarray) -> dict[str, np.ndarray]:
    """Every output of a [N, 6] -> [N, 6] (+ flags) model on float64 or float32 input, by name, as the graph
    gives them (float32 values; ik.onnx's ``no_solution`` bool)."""
    session = onnx_session(path_or_session) if isinstance(path_or_session, str | Path) else path_or_session
    name = session.get_inputs()[0].name
    x = np.ascontiguousarray(np.asarray(values, dtype=np.float32))
    if x.ndim != 2 or x.shape[1] != 6:
        raise DataError(f"model input must have shape [N, 6], got {x.shape}")
    return dict(zip([o.name for o in session.get_outputs()], session.run(None, {name: x}), strict=True))


def run_onnx(path_or_session: Any, values: np.ndarray) -> np.ndarray:
    """Run a [N, 6] -> [N, 6] model on float64 or float32 input; its first output, as float64."""
    return next(iter(run_onnx_outputs(path_or_session, values).values())).astype(np.float64)


def _max_difference(got: np.ndarray, expected: np.ndarray, kind: str) -> float:
    if kind == "ik":
        return float(np.max(np.abs(got - expected)))
    from pipeline.geometry.transforms import matrix_from_rpy

    position = np.abs(got[:, 0:3] - expected[:, 0:3]).max()
    rotation = np.abs(matrix_from_rpy(got[:, 3:6]) - matrix_from_rpy(expected[:, 3:6])).max()
    return float(max(position, rotation))


def onnx_torch_max_difference(
    module: nn.Module, path: str | Path, values: np.ndarray, kind: str, reference: str = "exported"
) -> float:
    """Largest absolute difference between the ONNX model and torch on ``values``.

    ``reference``: ``exported`` compares with the torch module the graph was traced from (float64
    inside, see Float64Inside); ``float32`` with the trained module run in plain float32, which adds
    torch's own float32 rounding. IK: over the joints (rad). FK: over the position (m) and the
    rotation-matrix entries of roll, pitch, yaw; the angles are compared through their rotation because
    near pitch = +-90 deg (and at yaw = +-pi) float32 rounding of one rotation moves roll and yaw far.
    """
    if len(values) == 0:
        return 0.0
    torch_module = Float64Inside(module) if reference == "exported" else module.to("cpu").eval()
    x = torch.as_tensor(np.asarray(values, dtype=np.float32))
    with torch.no_grad():
        expected = first_output(torch_module(x)).numpy().astype(np.float64)
    return _max_difference(run_onnx(path, values), expected, kind)


def file_sha256(path: str | Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def array_sha256(*arrays: np.ndarray) -> str:
    """Hash of arrays' float64 bytes (the data a model was fitted on, independent of file encoding)."""
    h = hashlib.sha256()
    for a in arrays:
        a = np.ascontiguousarray(np.asarray(a, dtype=np.float64))
        h.update(str(a.shape).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def io_description(kind: str, joint_names: tuple[str, ...], flagged: bool = False) -> dict[str, Any]:
    pose = {
        "fields": list(POSE_FIELDS),
        "units": list(POSE_UNITS),
        "frame": "world",
        "orientation": "R = Rz(yaw) Ry(pitch) Rx(roll)",
    }
    joints = {"fields": list(joint_names), "units": ["rad"] * len(joint_names), "order": "chain"}
    names = MODEL_IO[kind]
    described = {"joints": joints, "pose": pose}
    return {
        "inputs": [{"name": names["input"], "dtype": "float32", "shape": ["N", 6], **described[names["input"]]}],
        "outputs": [{"name": names["output"], "dtype": "float32", "shape": ["N", 6], **described[names["output"]]}]
        + (
            [
                {
                    "name": IK_FLAG_OUTPUT,
                    "dtype": "bool",
                    "shape": ["N"],
                    "meaning": "true: the joints returned for this pose miss it by more than ik_tolerance "
                    "(no solution found within tolerance); false: they reach it within the tolerance",
                }
            ]
            if flagged and kind == "ik"
            else []
        ),
    }


def write_model_card(path: str | Path, card: dict[str, Any]) -> Path:
    return write_json_atomic(path, card)


def scaler_params(joints: np.ndarray, floor: float) -> dict[str, Any]:
    """The seed's scaler_params.json content for raw joints [N, 6] (population variance, as sklearn)."""
    from pipeline.learning.models import safe_scale

    joints = np.asarray(joints, dtype=np.float64)
    if len(joints) == 0:
        raise DataError("cannot fit a scaler on zero training rows")
    var = joints.var(axis=0)
    return {
        "mean": joints.mean(axis=0).tolist(),
        "scale": safe_scale(np.sqrt(var), floor).tolist(),
        "var": var.tolist(),
        "n_samples_seen": len(joints),
    }


def write_scaler_params(path: str | Path, joints: np.ndarray, floor: float) -> Path:
    return write_json_atomic(path, scaler_params(joints, floor))


def write_seed_csv(frame: pd.DataFrame, path: str | Path) -> Path:
    """Accepted rows with the seed's 15 columns in its order (header included), atomically."""
    missing = [c for c in SEED_CSV_COLUMNS if c not in frame.columns]
    if missing:
        raise DataError(f"cannot write {path}: rows lack columns {missing}")
    rows = frame[frame["status"] == "accepted"] if "status" in frame.columns else frame
    text = rows[list(SEED_CSV_COLUMNS)].to_csv(index=False, float_format="%.9g", lineterminator="\n")
    return write_text_atomic(path, text)
