"""``armpipe inspect``: what a recording holds (topics, types, counts, rates, time spans) and what is wrong
with it (missing topics, zero, repeated or backward header stamps, gaps, undecodable messages, images
whose size does not fit their data, joint states that lack robot joints or hold NaN, damage).

Header stamps are read by decoding the messages of topics whose type starts with a std_msgs/Header, with
rosbags' deserialiser on a memoryview: image data stays a view into the serialized buffer, so decoding an
Image costs microseconds next to the milliseconds its chunk's decompression takes (measured in
bench/bench_read.py). The content checks stay as cheap: image sizes are checked without touching the
pixels, joint names are matched once per distinct name list. Topics of types without a definition are
counted from log times without decoding.
"""

from __future__ import annotations

from array import array
from contextlib import suppress
from dataclasses import dataclass, field
from pathlib import Path
from types import SimpleNamespace
from typing import Any, Protocol

import numpy as np

from pipeline.errors import ConfigError, DecodeError
from pipeline.params import REQUIRED_TOPIC_ROLES, Params, params_from_dict
from pipeline.readers import open_recording, recording_name, recording_size
from pipeline.readers._base import NS_PER_S, Recording
from pipeline.readers.messages import header_stamp_ns, image_to_array
from pipeline.textsafe import safe_text

PROJECT_ROOT = Path(__file__).resolve().parents[2]  # the default params' robot path is relative to it
GAP_FACTOR = 5.0  # a step longer than this many median periods is a gap
IMAGE = "sensor_msgs/msg/Image"
JOINT_STATE = "sensor_msgs/msg/JointState"
MAX_NAME_LISTS = 64  # distinct JointState name lists whose joint index is kept
OPTIONAL_TOPIC_ROLES = ("deprojected", "tf_static")
EXPECTED_TYPES: dict[str, tuple[str, ...]] = {
    "joint_states": ("sensor_msgs/msg/JointState",),
    "color": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "depth": ("sensor_msgs/msg/Image", "sensor_msgs/msg/CompressedImage"),
    "camera_info": ("sensor_msgs/msg/CameraInfo",),
    "deprojected": ("geometry_msgs/msg/PointStamped",),
    "tf_static": ("tf2_msgs/msg/TFMessage",),
}


@dataclass
class _TopicStats:
    log_ns: array = field(default_factory=lambda: array("q"))
    stamp_ns: array = field(default_factory=lambda: array("q"))
    decode_failures: int = 0
    first_failure: str = ""


class _ContentCheck(Protocol):
    """Looks at each decoded message of one topic; says what was wrong with them at the end."""

    def __call__(self, msg: Any) -> None: ...

    def problems(self, topic: str) -> list[str]: ...


@dataclass
class _Tally:
    """Messages with one kind of defect: how many, and the first one's reason."""

    count: int = 0
    first: str = ""

    def add(self, reason: str) -> None:
        self.count += 1
        self.first = self.first or reason


def _byte_count(data: Any) -> int:
    return int(data.nbytes) if isinstance(data, np.ndarray) else len(data)


class _ImageSizeCheck:
    """sensor_msgs/Image messages whose encoding, step or data size do not fit their width and height.

    ``image_to_array`` is the judge. Its checks come before any pixel work, so an image whose data is
    shorter than step x height is handed to it whole (it raises at once); any other image is handed over
    as its first row only, which checks the encoding and step against the width at the cost of one row.
    """

    def __init__(self) -> None:
        self.checked = 0
        self.unreadable = _Tally()

    def __call__(self, msg: Any) -> None:
        self.checked += 1
        height, step = int(msg.height), int(msg.step)
        try:
            if _byte_count(msg.data) < step * height:
                image_to_array(msg)
            elif height:
                try:
                    image_to_array(_first_row(msg, step))
                except DecodeError:
                    image_to_array(msg)  # the same check fails, now with the image's own size in its reason
        except DecodeError as err:
            self.unreadable.add(str(err))

    def problems(self, topic: str) -> list[str]:
        if not self.unreadable.count:
            return []
        return [
            f"topic {topic}: {self.unreadable.count} of {self.checked} images cannot be read as pixels "
            f"(first: {self.unreadable.first})"
        ]


def _first_row(msg: Any, step: int) -> SimpleNamespace:
    return SimpleNamespace(
        height=1, width=msg.width, step=step, encoding=msg.encoding, is_bigendian=msg.is_bigendian, data=msg.data[:step]
    )


class _JointValueCheck:
    """sensor_msgs/JointState samples that lack one of the robot's joints (by name), have fewer positions
    than names, or hold NaN or infinite positions for the robot's joints (other joints are not looked at)."""

    def __init__(self, joint_names: tuple[str, ...]) -> None:
        self.joint_names = joint_names
        self.checked = 0
        self.lacking = _Tally()
        self.short = _Tally()
        self.non_finite = 0
        self.non_finite_by_joint = np.zeros(len(joint_names), dtype=np.int64)
        self._index: dict[tuple[str, ...], np.ndarray | str] = {}  # name list -> robot joints' positions, or why not

    def _index_of(self, names: tuple[str, ...]) -> np.ndarray | str:
        index = self._index.get(names)
        if index is None:
            position_of = {name: i for i, name in enumerate(names)}
            missing = [name for name in self.joint_names if name not in position_of]
            if missing:
                index = f"lacks {', '.join(missing)} (it has {', '.join(names) or 'no joints'})"
            else:
                index = np.array([position_of[name] for name in self.joint_names], dtype=np.intp)
            if len(self._index) >= MAX_NAME_LISTS:
                self._index.clear()
            self._index[names] = index
        return index

    def __call__(self, msg: Any) -> None:
        self.checked += 1
        names = tuple(msg.name)
        index = self._index_of(names)
        if isinstance(index, str):
            self.lacking.add(index)
            return
        positions = np.asarray(msg.position, dtype=np.float64)
        if positions.shape[0] < len(names):
            self.short.add(f"{len(names)} names, {positions.shape[0]} positions")
            return
        bad = ~np.isfinite(positions[index])
        if bad.any():
            self.non_finite += 1
            self.non_finite_by_joint += bad

    def problems(self, topic: str) -> list[str]:
        problems = []
        of = f"of {self.checked} samples"
        if self.lacking.count:
            problems.append(f"topic {topic}: {self.lacking.count} {of} lack robot joints (first: {self.lacking.first})")
        if self.short.count:
            problems.append(
                f"topic {topic}: {self.short.count} {of} have fewer positions than names (first: {self.short.first})"
            )
        if self.non_finite:
            joints = ", ".join(
                f"{name}: {n}" for name, n in zip(self.joint_names, self.non_finite_by_joint.tolist(), strict=True) if n
            )
            problems.append(f"topic {topic}: {self.non_finite} {of} have NaN or infinite positions ({joints})")
        return problems


def _robot_joint_names(params: Params) -> tuple[tuple[str, ...] | None, list[str]]:
    """The robot's joint names, or None and a note when its file cannot be loaded."""
    try:
        return params.load_robot().joint_names, []
    except ConfigError as err:
        return None, [f"note: joint names are not checked: {err}"]


def _content_checks(
    params: Params, infos: dict[str, Any], joint_names: tuple[str, ...] | None
) -> dict[str, _ContentCheck]:
    checks: dict[str, _ContentCheck] = {
        name: _ImageSizeCheck() for name, info in infos.items() if info.msgtype == IMAGE
    }
    joint_topic = params.topics.get("joint_states")
    if joint_names is not None and joint_topic in infos and infos[joint_topic].msgtype == JOINT_STATE:
        checks[joint_topic] = _JointValueCheck(joint_names)
    return checks


def _median_period_ns(times: np.ndarray) -> float | None:
    steps = np.diff(times)
    steps = steps[steps > 0]
    return float(np.median(steps)) if steps.size else None


def _timing_problems(topic: str, stats: _TopicStats, start_ns: int) -> list[str]:
    problems = []
    stamps = np.frombuffer(stats.stamp_ns, dtype=np.int64)
    if stamps.size:
        zero = int(np.count_nonzero(stamps == 0))
        if zero:
            problems.append(f"topic {topic}: {zero} of {stamps.size} messages have a zero header stamp")
        valid = stamps[stamps != 0]
        duplicates = valid.size - np.unique(valid).size
        if duplicates:
            problems.append(
                f"topic {topic}: {duplicates} of {stamps.size} messages repeat an earlier header stamp "
                "(duplicate stamps)"
            )
        steps = np.diff(valid)
        backward = steps[steps < 0]
        if backward.size:
            problems.append(
                f"topic {topic}: header stamp goes backwards {backward.size} times "
                f"(largest step back {-backward.min() / NS_PER_S:.3f} s)"
            )
        series, clock = valid, "header stamp"
    else:
        series, clock = np.frombuffer(stats.log_ns, dtype=np.int64), "log time"
    period = _median_period_ns(series)
    if period is not None and series.size > 2:
        steps = np.diff(series)
        gaps = np.flatnonzero(steps > GAP_FACTOR * period)
        if gaps.size:
            longest = gaps[np.argmax(steps[gaps])]
            problems.append(
                f"topic {topic}: {gaps.size} gaps longer than {GAP_FACTOR:g}x the median period of "
                f"{period / 1e6:.1f} ms (longest {steps[longest] / NS_PER_S:.2f} s, after {clock} "
                f"{(series[longest] - start_ns) / NS_PER_S:.2f} s)"
            )
    if stats.decode_failures:
        problems.append(
            f"topic {topic}: {stats.decode_failures} messages cannot be decoded (first: {stats.first_failure})"
        )
    return problems


def _expected_topic_problems(params: Params, topics: dict[str, dict[str, Any]]) -> list[str]:
    problems = []
    for role in (*REQUIRED_TOPIC_ROLES, *OPTIONAL_TOPIC_ROLES):
        name = params.topics.get(role)
        if not name:
            continue
        required = role in REQUIRED_TOPIC_ROLES
        topic = topics.get(name)
        if topic is None:
            if required:
                problems.append(f"missing required topic {name} ({role})")
            elif role == "tf_static":
                problems.append(
                    f"note: optional topic {name} ({role}) is not in the recording: "
                    "camera.world_to_camera_link from the params is used"
                )
            else:
                problems.append(f"note: optional topic {name} ({role}) is not in the recording")
            continue
        if topic["count"] == 0:
            problems.append(f"{'required' if required else 'note: optional'} topic {name} ({role}) has no messages")
        if topic["type"] not in EXPECTED_TYPES[role]:
            problems.append(
                f"topic {name} ({role}) has type {topic['type']}, expected {' or '.join(EXPECTED_TYPES[role])}"
            )
    return problems


def inspect_recording(path: str | Path, params: Params | None = None) -> dict[str, Any]:
    """A JSON-able description of one recording and the problems found in it.

    Keys: recording, path, format, size_bytes, truncated, topics (name, type, count, median_rate_hz,
    first/last_stamp_ns (None without a header), first/last_log_ns (None without messages)), problems.
    Expected topics come from ``params.topics``, JointState names are checked against ``params``' robot
    (the defaults, with the project's default robot, when None). RecordingError when the path cannot be
    opened as a recording; damage inside one is reported in problems, not raised.
    """
    params = params if params is not None else params_from_dict({}, base_dir=PROJECT_ROOT)
    joint_names, notes = _robot_joint_names(params)
    path = Path(path)
    with open_recording(path) as rec:
        if not isinstance(rec, Recording):
            raise TypeError(f"inspect needs pipeline.readers' Recording, got {type(rec).__name__}")
        infos = rec.topics()
        stats = {name: _TopicStats() for name in infos}
        decoders = {}
        for name in infos:
            if rec.has_header(name):
                with suppress(DecodeError):  # undecodable types are counted from log times only
                    decoders[name] = rec.decoder(name)
        checks = _content_checks(params, infos, joint_names)
        for topic, log_time, data in rec.raw_messages():
            topic_stats = stats.setdefault(topic, _TopicStats())
            topic_stats.log_ns.append(log_time)
            decode = decoders.get(topic)
            if decode is None:
                continue
            try:
                msg = decode(data)
            except Exception as err:  # the deserialiser on a damaged or mismatching payload: counted, reported below
                topic_stats.decode_failures += 1
                topic_stats.first_failure = topic_stats.first_failure or (str(err).splitlines() or [""])[0]
                continue
            stamp = header_stamp_ns(msg)
            if stamp is not None:
                topic_stats.stamp_ns.append(stamp)
            check = checks.get(topic)
            if check is not None:
                check(msg)
        problems = list(rec.problems)
        fmt, truncated = rec.format, rec.truncated

    firsts = [s.log_ns[0] for s in stats.values() if s.log_ns]
    start_ns = min(firsts) if firsts else 0
    topics: list[dict[str, Any]] = []
    for name in sorted(stats):
        topic_stats = stats[name]
        series = topic_stats.stamp_ns if len(topic_stats.stamp_ns) >= 2 else topic_stats.log_ns
        period = _median_period_ns(np.frombuffer(series, dtype=np.int64)) if len(series) >= 2 else None
        topics.append(
            {
                "name": name,
                "type": infos[name].msgtype if name in infos else "",
                "count": len(topic_stats.log_ns),
                "median_rate_hz": round(NS_PER_S / period, 3) if period else None,
                "first_stamp_ns": int(topic_stats.stamp_ns[0]) if topic_stats.stamp_ns else None,
                "last_stamp_ns": int(topic_stats.stamp_ns[-1]) if topic_stats.stamp_ns else None,
                "first_log_ns": int(topic_stats.log_ns[0]) if topic_stats.log_ns else None,
                "last_log_ns": int(topic_stats.log_ns[-1]) if topic_stats.log_ns else None,
            }
        )
        problems += _timing_problems(name, topic_stats, start_ns)
        if name in checks:
            problems += checks[name].problems(name)
    problems += _expected_topic_problems(params, {topic["name"]: topic for topic in topics})
    problems += notes
    return {
        "recording": recording_name(path),
        "path": str(path),
        "format": fmt,
        "size_bytes": recording_size(path),
        "truncated": truncated,
        "topics": topics,
        "problems": problems,
    }


def _human_bytes(size: int) -> str:
    value = float(size)
    for unit in ("B", "kB", "MB", "GB"):
        if value < 1000 or unit == "GB":
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1000
    return f"{value:.1f} GB"


def _span(first: int | None, last: int | None, start_ns: int) -> str:
    if first is None or last is None:
        return "-"
    return f"{(first - start_ns) / NS_PER_S:.2f}-{(last - start_ns) / NS_PER_S:.2f}"


def format_inspect(report: dict[str, Any]) -> str:
    """The report as a terminal table (times in seconds from the recording's first log time)."""
    topics = report["topics"]
    firsts = [t["first_log_ns"] for t in topics if t["first_log_ns"] is not None]
    lasts = [t["last_log_ns"] for t in topics if t["last_log_ns"] is not None]
    start_ns = min(firsts) if firsts else 0
    lines = [
        f"{safe_text(report['recording'])}  {report['format']}  {_human_bytes(report['size_bytes'])}  "
        f"{safe_text(report['path'])}",
    ]
    if firsts:
        lines.append(
            f"log time span {(max(lasts) - start_ns) / NS_PER_S:.2f} s, {sum(t['count'] for t in topics)} messages"
        )
    header = ("topic", "type", "count", "rate Hz", "header stamps s", "log times s")
    rows = [
        (
            safe_text(t["name"]),  # names from the recording: no escapes or line breaks reach the terminal
            safe_text(t["type"]),
            str(t["count"]),
            f"{t['median_rate_hz']:.2f}" if t["median_rate_hz"] else "-",
            _span(t["first_stamp_ns"], t["last_stamp_ns"], start_ns),
            _span(t["first_log_ns"], t["last_log_ns"], start_ns),
        )
        for t in topics
    ]
    widths = [max(len(row[i]) for row in [header, *rows]) for i in range(len(header))]
    right = {2, 3}
    for row in [header, *rows]:
        cells = [cell.rjust(widths[i]) if i in right else cell.ljust(widths[i]) for i, cell in enumerate(row)]
        lines.append("  ".join(cells).rstrip())
    if report["truncated"]:
        lines.append("TRUNCATED OR DAMAGED: part of the recording cannot be read")
    if report["problems"]:
        lines.append("problems:")
        lines += [f"  - {safe_text(problem)}" for problem in report["problems"]]
    else:
        lines.append("no problems found")
    return "\n".join(lines)
