# qa/summary.json (and the gate stage's data/gate_summary.json): typed records, pipeline/io/summary.py.
# Each record lists its fields with the Python type of its value (None allowed where `when` says it may be
# absent). `when: ok`: only in a read recording's entry (a failed one holds path, ok, error, frames, counts,
# problems); `when: calibrated`: only when a calibration was applied; `when: moved`: only when the calibration found a camera move; `when: neighbours`: only when the gate's neighbour check ran; `when: second_light`: only when the gate checked a second light against the calibrated references. Reading a file whose summary_version is
# not this version fails with one line naming the file. A test keeps this file and the dataclasses the same.
name: summary
version: 1
root: BatchSummary
records:
  BatchSummary:
    doc: "the whole file; also holds summary_version"
    fields:
      - {name: armpipe_version, type: "str", doc: "armpipe that wrote it"}
      - {name: params, type: "Mapping[str, Any]", doc: "the params sections the run used (topics camera sync gate split detect depth)"}
      - {name: recordings, type: "Mapping[str, RecordingSummary]", doc: "recording stem -> its entry, sorted"}
      - {name: totals, type: "Totals", doc: "over every recording"}
      - {name: split_balance, type: "Mapping[str, Any]", doc: "pipeline.split.trajectories.split_balance ({} without samples)"}
      - {name: metrics, type: "Mapping[str, Any]", doc: "evaluation figures (null: no model trained)"}
      - {name: problems, type: "tuple[str, ...]", doc: "every recording's problems as 'recording: problem', then the batch's"}
      - {name: calibration, type: "Mapping[str, Any]", when: calibrated, doc: "what the run used of its calibration, what stayed nominal and why (docs/calibration.md)"}
  Totals:
    fields:
      - {name: recordings, type: "int", doc: "recordings in the batch, failed ones included"}
      - {name: failed, type: "int", doc: "recordings that could not be used"}
      - {name: frames, type: "int", doc: "rows of samples.parquet"}
      - {name: counts, type: "Mapping[str, int]", doc: "rows per status, every status listed"}
      - {name: accepted_fraction, type: "float", doc: "accepted / frames (0 without frames)"}
  RecordingSummary:
    fields:
      - {name: path, type: "str", doc: "the recording as given (relative where it could be)"}
      - {name: ok, type: "bool", doc: "false: it could not be used (see error)"}
      - {name: error, type: "str", doc: "the one-line reason it failed (null when ok)"}
      - {name: frames, type: "int", doc: "its rows of samples.parquet"}
      - {name: counts, type: "Mapping[str, int]", doc: "its rows per status, every status listed"}
      - {name: problems, type: "tuple[str, ...]", doc: "what the readers, locate and sync found (a failed one: its error)"}
      - {name: format, type: "str", when: ok, doc: "mcap-ros2, mcap-ros1, bag, rosbag2-..."}
      - {name: truncated, type: "bool", when: ok, doc: "the file ended early (what came before it was read)"}
      - {name: inventory, type: "Inventory", when: ok, doc: "what the file holds"}
      - {name: camera, type: "Camera", when: ok, doc: "intrinsics and the camera pose used"}
      - {name: sync, type: "Sync", when: ok, doc: "latency and stamp figures"}
      - {name: detection, type: "Detection", when: ok, doc: "LED detection figures"}
      - {name: online_vs_offline_mm, type: "Stats", when: ok, doc: "distance to the online node's LED position"}
      - {name: rmse_mm, type: "Stats", when: ok, doc: "RMSE FK vs camera of the frames that have both"}
      - {name: rmse_accepted_mm, type: "Stats", when: ok, doc: "RMSE of the accepted frames"}
      - {name: calibration_applied, type: "CalibrationApplied", when: calibrated, doc: "what the gate took from a calibration"}
  Inventory:
    fields:
      - {name: format, type: "str", doc: "container format"}
      - {name: size_bytes, type: "int", doc: "bytes on disk"}
      - {name: duration_s, type: "float", doc: "first to last color stamp"}
      - {name: topics, type: "tuple[Topic, ...]", doc: "by name"}
  Topic:
    fields:
      - {name: name, type: "str", doc: "topic name"}
      - {name: type, type: "str", doc: "message type, ROS 2 form"}
      - {name: count, type: "int", doc: "messages"}
      - {name: median_rate_hz, type: "float", doc: "by header stamp (null: not read or one message)"}
  Camera:
    fields:
      - {name: width, type: "int", doc: "px"}
      - {name: height, type: "int", doc: "px"}
      - {name: K, type: "list[list[float]]", doc: "3x3 intrinsics"}
      - {name: D, type: "list[float]", doc: "distortion coefficients"}
      - {name: distortion_model, type: "str", doc: "plumb_bob, ..."}
      - {name: frame_id, type: "str", doc: "optical frame"}
      - {name: optical2world, type: "list[list[float]]", doc: "4x4, the pose locate used"}
      - {name: source, type: "str", doc: "tf_static | params | calibrated"}
  Sync:
    fields:
      - {name: latency_ms, type: "Mapping[str, Latency]", doc: "role -> log time - header stamp"}
      - {name: joint_samples, type: "int", doc: "joint_states samples"}
      - {name: joint_gaps, type: "int", doc: "gaps longer than 5x the median period"}
      - {name: longest_joint_gap_s, type: "float", doc: "s"}
      - {name: method, type: "str", doc: "sync.method"}
      - {name: camera_time_offset_s, type: "float", doc: "the offset the joints were taken with"}
      - {name: duplicate_stamps, type: "Mapping[str, int]", doc: "per role"}
      - {name: backward_stamps, type: "Mapping[str, int]", doc: "per role"}
      - {name: zero_stamps, type: "Mapping[str, int]", doc: "per role"}
      - {name: depth_paired, type: "int", doc: "color frames with a depth frame"}
      - {name: depth_missing, type: "int", doc: "color frames without one"}
      - {name: frames_without_joints, type: "int", doc: "color frames past sync.max_joint_gap_s"}
  Latency:
    fields:
      - {name: n, type: "int", doc: "messages with a header stamp"}
      - {name: median, type: "float", when: n, doc: "ms; absent when n is 0"}
      - {name: p95, type: "float", when: n, doc: "ms"}
      - {name: max, type: "float", when: n, doc: "ms"}
      - {name: min, type: "float", when: n, doc: "ms"}
      - {name: hist, type: "Histogram", when: n, doc: "20 bins"}
  Histogram:
    fields:
      - {name: edges, type: "list[float]", doc: "bin edges (one more than counts)"}
      - {name: counts, type: "list[int]", doc: "per bin"}
  Detection:
    fields:
      - {name: found_rate, type: "float", doc: "share of frames with an LED"}
      - {name: confidence_median, type: "float", doc: "over found frames (null: none)"}
      - {name: confidence_hist, type: "Histogram", doc: "of led_confidence, 20 bins over [0, 1]"}
      - {name: camera_transform_source, type: "str", doc: "where the pose came from (none: no depth at any LED)"}
      - {name: window_half_px, type: "int", doc: "depth window kept by ingest"}
      - {name: occluded_frames, type: "int", doc: "marked led_occluded"}
      - {name: static_false_led_frames, type: "int", doc: "a static red spot replaced or dropped"}
      - {name: jump_frames, type: "int", doc: "marked led_jump"}
      - {name: expected_checked_frames, type: "int", doc: "frames checked against where the FK hint expects the LED (0: no second light seen)"}
      - {name: second_light_swapped_frames, type: "int", doc: "the runner-up taken: the detector's choice was another light"}
      - {name: second_light_ambiguous_frames, type: "int", doc: "led_not_found: two lights where the LED is expected, or no telling"}
      - {name: off_expected_frames, type: "int", doc: "led_not_found: no light where the LED is expected"}
      - {name: calibrated_checked_frames, type: "int", when: second_light, doc: "frames checked against where the calibrated FK through the calibrated camera puts the LED (only with a second light, a calibrated arm and camera)"}
      - {name: calibrated_swapped_frames, type: "int", when: second_light, doc: "the other light taken: locate's choice was not the one there"}
      - {name: calibrated_recovered_frames, type: "int", when: second_light, doc: "a light taken where locate had none (its first-pass check had dropped the frame)"}
      - {name: calibrated_ambiguous_frames, type: "int", when: second_light, doc: "led_not_found: two lights there"}
      - {name: calibrated_off_expected_frames, type: "int", when: second_light, doc: "led_not_found: a light found, none there (this arm's LED not among the two)"}
  Stats:
    fields:
      - {name: n, type: "int", doc: "finite values"}
      - {name: median, type: "float", when: n, doc: "absent when n is 0"}
      - {name: p95, type: "float", when: n, doc: "absent when n is 0"}
      - {name: max, type: "float", when: n, doc: "absent when n is 0"}
      - {name: mean, type: "float", when: n, doc: "absent when n is 0"}
  CalibrationApplied:
    fields:
      - {name: camera_source, type: "str", doc: "the camera pose the gate used"}
      - {name: camera_time_offset_s, type: "float", doc: "the time offset the joints were taken with"}
      - {name: gate_model, type: "str", doc: "nominal | calibrated"}
      - {name: arm, type: "str", doc: "the arm the gate and labels used: calibrated | nominal (pinned, or a fallback)"}
      - {name: gate_allow_rmse_m, type: "float", doc: "the RMSE threshold the gate used (gate.allow_rmse auto resolved)"}
      - {name: neighbour_allow_rmse_m, type: "float", when: neighbours, doc: "the neighbour check's threshold: a residual (camera - FK) off its neighbours' median by more RMSE is rmse_above_gate (off_neighbours); absent when the check did not run (nominal arm, gate.neighbour_check false)"}
      - {name: off_neighbours_frames, type: "int", when: neighbours, doc: "frames within gate_allow_rmse_m that the neighbour check rejected; absent when it did not run"}
      - {name: camera_moves, type: "tuple[CameraMoveApplied, ...]", when: moved, doc: "the camera moves found in this recording (or at its start); absent when the batch's camera did not move"}
      - {name: camera_segments, type: "tuple[CameraSegmentApplied, ...]", when: moved, doc: "the camera poses that saw this recording's frames, in time order; absent when the camera did not move"}
  CameraMoveApplied:
    doc: "a step of the camera pose (pipeline/calibration/moves.py)"
    fields:
      - {name: time_s, type: "float", doc: "s after the recording's first frame (0: before it)"}
      - {name: stamp_ns, type: "int", doc: "header stamp of the first frame the new pose saw"}
      - {name: shift_mm, type: "float", doc: "median distance by which the pose before would misplace the LED around the move"}
      - {name: step_mm, type: "float", doc: "translation of the new camera_link pose relative to the one before"}
      - {name: step_deg, type: "float", doc: "rotation angle of that step"}
  CameraSegmentApplied:
    doc: "one camera pose and this recording's frames it saw"
    fields:
      - {name: index, type: "int", doc: "the batch's segment number (0: before the first move)"}
      - {name: frames, type: "int", doc: "this recording's frames in it"}
      - {name: first_stamp_ns, type: "int", doc: "where it starts in this recording (null: before it)"}
      - {name: world_to_camera_link, type: "Mapping[str, Any]", doc: "its pose {xyz, rpy} (params' camera.world_to_camera_link convention)"}
      - {name: used, type: "bool", doc: "the gate took these frames through it (camera.source calibrated)"}
