"""Recording readers: one interface over MCAP (ROS 2 CDR or ROS 1 messages), ROS 1 bags and rosbag2
directories (sqlite3 or MCAP storage, one or more files).

    with open_recording(path) as rec:
        for message in rec.messages(["/left_arm/joint_states"]):
            ...
"""

from pipeline.readers._base import RecordingReader
from pipeline.readers._open import (
    check_unique_names,
    find_recordings,
    open_recording,
    recording_name,
    recording_size,
)

__all__ = [
    "RecordingReader",
    "check_unique_names",
    "find_recordings",
    "open_recording",
    "recording_name",
    "recording_size",
]
